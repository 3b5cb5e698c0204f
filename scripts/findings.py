"""The tables of docs/findings.md and docs/safety.md, made from the committed results (one
command).

Each table in the page sits between a marker naming what makes it and an end marker:

    <!-- table: families results/noeta-validation -->
    ...
    <!-- end table -->

Kinds: `families STUDY` (the study's family table: meta-training seeds x tasks, two-level
intervals), `probe STUDY` (its adaptability probe per init), `means STUDY` (its means over
tasks), `levers STUDY AGAINST` (each init of STUDY beside its baseline in AGAINST: the init
there with the same meta-training recipe and seed), `filters STUDY [OTHER]` (the safety-filter
comparison of STUDY, with OTHER's rows on the same tasks beside it: filter off, lidar rule,
critic, per initialisation, and the safety layer's targets; `cmaml_ros/studies/filters.py`). `python scripts/findings.py` rewrites every table from the results; `--check` exits 1
naming each table that differs (tests/test_reference.py runs it), so a figure in the page is
always the one its committed CSVs give.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = (ROOT / "docs" / "findings.md", ROOT / "docs" / "safety.md")
BLOCK = re.compile(
    r"(<!-- table: (?P<kind>\w+) (?P<study>\S+)(?: (?P<against>\S+))? -->\n)(?P<body>.*?)"
    r"(<!-- end table -->)",
    re.S,
)


def _values(out: Path, study) -> dict:
    # the study machinery loads torch and matplotlib: only when a table is made
    from cmaml_ros.studies import family as ffamily
    from cmaml_ros.studies.report import _probe_rows, study_rows
    from cmaml_ros.studies.study import init_cost_limit, init_profile

    d = study.cost_limit if study.cost_limit is not None else init_cost_limit(study, study.inits[0])
    values = ffamily.per_task_values(
        study_rows(out, study), d, init_profile(study, study.inits[0]).steps_per_rollout
    )
    ffamily.add_probe_values(values, _probe_rows(study, out))
    return values


def _recipe(spec) -> tuple:
    return spec.meta_train, int((spec.set or {}).get("seed", 0))


def table(kind: str, study_dir: str, against: str | None = None) -> str:
    # the study machinery loads torch and matplotlib: only when a table is made
    from cmaml_ros.studies import family as ffamily
    from cmaml_ros.studies import stats as fstats
    from cmaml_ros.studies.report import _probe_rows, study_rows
    from cmaml_ros.studies.study import init_cost_limit, init_profile, load_study

    out = ROOT / study_dir
    study = load_study(out / "study.yaml")
    rows = study_rows(out, study)
    d = study.cost_limit if study.cost_limit is not None else init_cost_limit(study, study.inits[0])
    if kind == "families":
        families: dict[str, list[str]] = {}
        for spec in study.inits:
            if spec.family:
                families.setdefault(spec.family, []).append(spec.label)
        values = ffamily.per_task_values(
            rows, d, init_profile(study, study.inits[0]).steps_per_rollout
        )
        ffamily.add_probe_values(values, _probe_rows(study, out))
        lines = ffamily.family_tables(values, families)
        return "\n".join(lines[2:]).strip() + "\n"  # without the report's heading
    if kind == "levers":
        if against is None:
            raise ValueError("levers STUDY AGAINST: name the study of the baselines")
        ref = load_study(ROOT / against / "study.yaml")
        values = _values(out, study)
        base = {_recipe(s): s.label for s in ref.inits}
        pairs = [(s.label, f"{against}/{base.get(_recipe(s), '-')}") for s in study.inits]
        for label, by_task in _values(ROOT / against, ref).items():
            values[f"{against}/{label}"] = by_task
        return "\n".join(ffamily.lever_table(values, pairs)).strip() + "\n"
    if kind == "probe":
        from cmaml_ros.meta.probe import gain_stats, probe_table

        return "\n".join(probe_table(gain_stats(_probe_rows(study, out)))).strip() + "\n"
    if kind == "filters":
        from cmaml_ros.studies.filters import comparison_tables

        dirs = [out] + ([ROOT / against] if against else [])
        return "\n".join(comparison_tables(dirs)).strip() + "\n"
    if kind == "means":
        return fstats.summary_table(fstats.finetune_stats(rows, d), d, rows).strip() + "\n"
    raise ValueError(f"unknown table kind {kind!r} (families, probe, means, levers, filters)")


def render(text: str) -> str:
    def one(m: re.Match) -> str:
        return (
            m.group(1) + table(m.group("kind"), m.group("study"), m.group("against")) + m.group(6)
        )

    return BLOCK.sub(one, text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a table differs")
    ap.add_argument(
        "--page",
        action="append",
        help="a page to make (repeatable; default: "
        + ", ".join(str(p.relative_to(ROOT)) for p in PAGES)
        + ")",
    )
    args = ap.parse_args(argv)
    bad = 0
    for page in [Path(p) for p in args.page] if args.page else PAGES:
        bad |= _one(page, args.check)
    return bad


def _one(page: Path, check: bool) -> int:
    text = page.read_text()
    fresh = render(text)
    if check:
        stale = [
            f"{a.group('kind')} {a.group('study')}"
            for a, b in zip(BLOCK.finditer(text), BLOCK.finditer(fresh), strict=True)
            if a.group("body") != b.group("body")
        ]
        if stale:
            print(f"{page}: stale tables: {', '.join(stale)} (run scripts/findings.py)")
            return 1
        return 0
    page.write_text(fresh)
    print(f"wrote {page} ({len(BLOCK.findall(fresh))} tables)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
