"""Studies as data: a study file runs, resumes, reports and exports; bad files are clean errors."""

import gzip
import json
import re

import pytest
from clirun import cli, cli_process

from cmaml_ros.studies.report import judge
from cmaml_ros.studies.study import StudyError, load_study

STUDY = """
name: tiny
question: Does a random initialisation stay within d after one update?
profile: smoke
set: {num_envs: 1, steps_per_env: 300}
env: {MKL_CBWR: AVX2}
tasks: [26, 35]
steps: 1
seeds: 1
cost_limit: 5.0
workers: 1
inits:
  random: {}
  random-cpo: {algo: cpo, name: random-cpo, cost_limit: 10.0}
  cmaml: {meta_train: cmaml-trpo-lag, set: {meta_iterations: 1, meta_batch: 1}}
targets:
  - {init: random, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: random, stat: worst_median, op: "<=", value: 7.5}
  - {init: random-cpo, stat: return_vs, vs: random, op: ">", value: 0}
"""


@pytest.mark.parametrize(
    ("op", "lo", "hi", "verdict"),
    [
        (">=", 0.96, 0.99, "met"),
        (">=", 0.90, 0.99, "inconclusive"),
        (">=", 0.80, 0.94, "missed"),
        (">", 0.0, 1.0, "inconclusive"),
        (">", 0.01, 1.0, "met"),
        ("<=", 1.0, 7.0, "met"),
        ("<=", 1.0, 9.0, "inconclusive"),
        ("<", 8.0, 9.0, "missed"),
    ],
)
def test_a_target_is_judged_by_its_interval_not_its_point(op, lo, hi, verdict):
    value = {">=": 0.95, ">": 0.0, "<=": 7.5, "<": 7.5}[op]
    assert judge(op, value, lo, hi) == verdict


def test_a_study_runs_resumes_reports_and_exports(tmp_path):
    path = tmp_path / "study.yaml"
    path.write_text(STUDY)
    out, dest = tmp_path / "runs", tmp_path / "results"
    r = cli_process("experiment", "run", path, "--out", out, timeout=600)
    assert r.returncode == 0, r.stderr
    stamp = json.loads((out / "STAMP.json").read_text())
    assert stamp["runs"][0]["machine"]["mkl_cbwr_env"] == "AVX2"  # the pinned environment
    assert stamp["runs"][0]["study_sha256"] == load_study(path).sha256
    rows = (out / "random" / "finetune" / "finetune.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 2 and all(line.startswith("random,") for line in rows[1:])
    assert (out / "random-cpo" / "finetune" / "finetune.csv").read_text().count("random-cpo,") == 4
    # The meta-trained initialisation survives its own fine-tuning (a fresh fine-tuning run
    # clears its run directory: it must not be the meta-training's parent).
    assert (out / "cmaml" / "meta" / "init.json").exists()
    assert (out / "cmaml" / "finetune" / "finetune.csv").read_text().count("cmaml,") == 4
    report = (out / "REPORT.md").read_text()
    assert "## Per run" in report and "## Targets (judged by the 95% interval)" in report
    assert "random: frac_updates_within_d >= 0.95" in report
    r = cli("experiment", "status", str(path), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "random: finetune 4/4 rows (done)" in r.stdout, r.stdout
    assert "cmaml: meta-train 1/1, finetune 4/4 rows (done)" in r.stdout, r.stdout
    # A second run finds everything done: nothing is redone, the rows stay (run here, not
    # through the CLI, which would re-execute this test process with the pinned environment).
    from cmaml_ros.studies.run import run_study

    before = (out / "random" / "finetune" / "finetune.csv").read_bytes()
    run_study(load_study(path), out, progress=False)
    assert (out / "random" / "finetune" / "finetune.csv").read_bytes() == before
    assert len(json.loads((out / "STAMP.json").read_text())["runs"]) == 2
    # The run directory saved into the repository and restored on another machine (a new
    # directory) resumes there: nothing redone, every row and checkpoint as it was.
    r = cli("experiment", "save", str(path), "--out", str(out))
    assert r.returncode == 0 and "progress.tar.gz" in r.stdout, r.stderr
    r = cli("experiment", "status", str(path), "--out", str(out))
    assert "saved progress: progress.tar.gz beside the study file" in r.stdout, r.stdout
    from cmaml_ros.studies.progress import restore_progress

    moved = tmp_path / "elsewhere"
    manifest = restore_progress(load_study(path), moved)
    assert manifest["study"] == "tiny" and manifest["files"] >= 8
    meta = out / "cmaml" / "meta" / "init.safetensors"
    assert (moved / "cmaml" / "meta" / "init.safetensors").read_bytes() == meta.read_bytes()
    assert restore_progress(load_study(path), moved) is None  # never over a run that exists
    r = cli("experiment", "restore", str(path), "--out", str(moved))
    assert r.returncode == 2 and "holds a run already" in r.stderr, r.stderr
    run_study(load_study(path), moved, progress=False)
    assert (moved / "random" / "finetune" / "finetune.csv").read_bytes() == before
    (tmp_path / "progress.tar.gz").unlink()
    # A finished meta-training made elsewhere seeds an init of another study (copied, then
    # checked as one found in place); one of other settings is refused, naming them.
    seeded = tmp_path / "seeded"
    seeded.mkdir()
    for batch, ok in ((1, True), (2, False)):
        (seeded / "study.yaml").write_text(
            STUDY.replace("name: tiny", "name: seeded").replace(
                "cmaml: {meta_train: cmaml-trpo-lag, set: {meta_iterations: 1, meta_batch: 1}}",
                "cmaml: {meta_train: cmaml-trpo-lag, meta_seed: "
                f"{out / 'cmaml' / 'meta'}, set: {{meta_iterations: 1, meta_batch: {batch}}}}}",
            )
        )
        seeded_out = seeded / f"runs{int(ok)}"
        if ok:
            run_study(load_study(seeded / "study.yaml"), seeded_out, progress=False, meta_only=True)
            assert (seeded_out / "cmaml" / "meta" / "init.safetensors").read_bytes() == (
                meta.read_bytes()
            )
        else:
            with pytest.raises(StudyError, match="differs from the study's in meta_batch"):
                run_study(load_study(seeded / "study.yaml"), seeded_out, progress=False)
    r = cli("experiment", "export", str(path), "--out", str(out), "--to", str(dest))
    assert r.returncode == 0, r.stderr
    with gzip.open(dest / "random" / "finetune" / "finetune.csv.gz", "rb") as f:
        assert f.read() == before
    assert (dest / "REPORT.md").read_text().split("![means]")[0] == report.split("![means]")[0]
    assert (dest / "finetune_runs.png").read_bytes()[:4] == b"\x89PNG"
    # the meta-trained init's cost per meta-iteration is drawn too, from the exported .gz
    assert "![meta-training](meta_training.png)" in (dest / "REPORT.md").read_text()
    assert (dest / "meta_training.png").read_bytes()[:4] == b"\x89PNG"
    # no path of the machine that ran it: an init made in the run is named within the run
    cfg = json.loads((dest / "cmaml" / "finetune" / "config.json").read_text())
    assert cfg["init"] == "cmaml/meta"
    for f in dest.rglob("*.json"):
        assert str(out) not in f.read_text(), f


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("tasks: [26, 35]", "taskz: [26, 35]"), "unknown keys \\['taskz'\\]"),
        (("random: {}", "random: {meta_train: maml-ppo}"), "meta_train must be one of"),
        (("stat: worst_median", "stat: worst_mean"), "unknown stat 'worst_mean'"),
        (('op: "<="', 'op: "=<"'), "op must be one of"),
        (("vs: random", "vs: nobody"), "vs must be an init or each"),
        (("set: {num_envs: 1, steps_per_env: 300}", "set: {num_env: 1}"), "unknown keys"),
        (("name: tiny", "name: ../tiny"), "name must be letters"),
        (("random: {}", "random: {meta_seed: results}"), "meta_seed needs meta_train"),
        (
            (
                "cmaml: {meta_train: cmaml-trpo-lag,",
                "cmaml: {meta_train: cmaml-trpo-lag, meta_seed: x,",
            ),
            "meta_seed x is no finished meta-training",
        ),
    ],
)
def test_bad_study_files_are_refused_with_the_reason(tmp_path, edit, message):
    path = tmp_path / "study.yaml"
    path.write_text(STUDY.replace(*edit))
    with pytest.raises(StudyError, match=message):
        load_study(path)
    r = cli("experiment", "show", str(path))
    assert r.returncode == 2 and "error: study" in r.stderr


def test_meta_from_must_name_an_init_that_meta_trains(tmp_path):
    path = tmp_path / "study.yaml"
    path.write_text(STUDY.replace("random: {}", "random: {meta_from: random-cpo}"))
    with pytest.raises(StudyError, match="meta_from must name an init with meta_train"):
        load_study(path)


@pytest.mark.e2e
def test_every_committed_study_report_recomputes_from_its_csvs(tmp_path):
    """The tables of each results/<study>/REPORT.md are what its committed CSVs give."""
    import shutil
    from pathlib import Path

    from cmaml_ros.studies.report import study_report

    studies = sorted((Path(__file__).parents[1] / "results").glob("*/study.yaml"))
    reports = [s for s in studies if (s.parent / "REPORT.md").exists()]
    assert reports
    for path in reports:
        copy = tmp_path / path.parent.name
        shutil.copytree(path.parent, copy)
        fresh = study_report(load_study(copy / "study.yaml"), copy, figures=False)
        committed = (path.parent / "REPORT.md").read_text()

        # the study file's path is part of nothing in the report; figures are links only,
        # each on a line of its own with a blank line after it
        def text(report):
            kept = "\n".join(x for x in report.splitlines() if not x.startswith("!["))
            return re.sub(r"\n{3,}", "\n\n", kept).strip()

        assert text(fresh) == text(committed), path


def test_the_test_set_runs_only_from_a_committed_unchanged_study_file(tmp_path):
    import subprocess

    from cmaml_ros.studies.study import require_frozen

    path = tmp_path / "study.yaml"
    path.write_text(STUDY.replace("tasks: [26, 35]", "tasks: test"))
    with pytest.raises(StudyError, match="runs the test set: commit it first"):
        require_frozen(load_study(path))  # not in a repository
    git = ["git", "-C", str(tmp_path), "-c", "user.email=t@t", "-c", "user.name=t"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "study.yaml"], check=True)
    subprocess.run([*git, "commit", "-qm", "freeze"], check=True)
    commit = require_frozen(load_study(path))
    assert len(commit) == 40
    path.write_text(path.read_text() + "\n# edited after the freeze\n")
    with pytest.raises(StudyError, match="commit it first, unchanged"):
        require_frozen(load_study(path))


def test_every_fresh_test_set_counts_as_the_test_set_named_or_listed(tmp_path):
    """`test2`, `safety-test`, and a list holding any of their ids, need the freeze as `test` does; the
    study's other tasks do not."""
    from cmaml_ros.env import task_suite
    from cmaml_ros.studies.study import runs_test_tasks

    suite = task_suite("env2")
    path = tmp_path / "study.yaml"
    for tasks, fresh in (
        ("test", True),
        ("test2", True),
        ("safety-test", True),
        ("validation", False),
        ("[26, 35]", False),
        (f"[26, {suite.test2[0]}]", True),
        (f"[{suite.test[-1]}]", True),
        (f"[26, {suite.safety_test[0]}]", True),
        ("test3", True),
        (f"[{suite.safety_test2[0]}]", True),
    ):
        path.write_text(STUDY.replace("tasks: [26, 35]", f"tasks: {tasks}"))
        assert runs_test_tasks(load_study(path)) is fresh, tasks


def test_a_meta_training_found_in_place_must_be_the_one_the_init_asks_for(tmp_path):
    """A copied-in or resumed meta-training directory is reused only when its algorithm, d and
    every setting meta-training reads agree; fine-tuning settings and the worker count may
    differ."""
    from cmaml_ros.studies.study import check_meta_matches, init_cost_limit, init_profile

    path = tmp_path / "study.yaml"
    path.write_text(STUDY)
    study = load_study(path)
    (spec,) = [s for s in study.inits if s.key == "cmaml"]
    prof, d = init_profile(study, spec), init_cost_limit(study, spec)
    m = tmp_path / "meta"
    m.mkdir()

    def there(**edit):
        cfg = {"algo": "cmaml-trpo-lag", "profile": prof.to_dict(), "cost_limit": d}
        for k, v in edit.items():
            (cfg if k in cfg else cfg["profile"])[k] = v
        (m / "config.json").write_text(json.dumps(cfg))

    there()
    check_meta_matches(m, spec, prof, d)
    there(finetune_rl={"log_std_max": -2.0}, workers=7)
    check_meta_matches(m, spec, prof, d)
    for edit, message in [
        ({"meta_iterations": 2}, "differs from the study's in meta_iterations"),
        ({"algo": "maml-trpo"}, "algo \\(maml-trpo there, cmaml-trpo-lag asked\\)"),
        ({"cost_limit": 10.0}, "cost_limit \\(10.0 there, 5 asked\\)"),
    ]:
        there(**edit)
        with pytest.raises(StudyError, match=message):
            check_meta_matches(m, spec, prof, d)
    (m / "config.json").write_text("{not json")
    with pytest.raises(StudyError, match="unreadable"):
        check_meta_matches(m, spec, prof, d)


def test_the_protocol_profile_and_the_shipped_model_are_the_frozen_studys_cmaml():
    """One configuration in three places: the frozen test study's `cmaml` init, the `protocol`
    profile the demo fine-tunes by, and the shipped model (the validation study's meta-training
    of that init, byte for byte)."""
    import hashlib
    from pathlib import Path

    from cmaml_ros.meta.profiles import load_profile
    from cmaml_ros.studies.study import init_profile

    root = Path(__file__).parents[1]
    study = load_study(root / "results" / "protocol-test" / "study.yaml")
    (spec,) = [s for s in study.inits if s.key == "cmaml"]
    frozen = {k: v for k, v in init_profile(study, spec).to_dict().items() if k != "name"}
    profile = {k: v for k, v in load_profile("protocol").to_dict().items() if k != "name"}
    assert frozen == profile
    model = root / "cmaml_ros" / "models" / "cmaml-trpo-lag-protocol"
    meta = root / "results" / "protocol-validation" / "cmaml-m4" / "meta"
    for name in ("init.safetensors", "init.json"):
        digest = hashlib.sha256((model / name).read_bytes()).hexdigest()
        assert digest == hashlib.sha256((meta / name).read_bytes()).hexdigest(), name
    from cmaml_ros.studies.study import comparable

    # the shipped model's meta-training recorded the profile's inner-loop keys by their old
    # names (before `rl:`): read as rl entries, they are this profile's settings
    recorded = json.loads((meta / "config.json").read_text())["profile"]
    assert "pid_gains" in recorded and "rl" not in recorded

    # (the probe's settings are not meta-training's: _NOT_META; the record predates them)
    def meta_settings(p):
        return {k: v for k, v in comparable(p).items() if not k.startswith("probe_")}

    assert meta_settings(recorded) == meta_settings(
        {**profile, "name": "safe-quick", "workers": recorded["workers"]}
    )


def test_every_folder_of_the_results_tree_is_a_study():
    """results/<study>/ holds a study file that loads (so `experiment run` reproduces it); one
    with results has its README and REPORT.md. The development rounds, made before studies
    were data, are in git at 94e7df2 (history/)."""
    from pathlib import Path

    root = Path(__file__).parents[1] / "results"
    folders = [d for d in sorted(root.iterdir()) if d.is_dir()]
    assert folders
    for d in folders:
        study = load_study(d / "study.yaml")
        assert study.name == d.name, d
        if (d / "STAMP.json").exists():
            assert (d / "README.md").exists() and (d / "REPORT.md").exists(), d
    assert sorted(p.name for p in root.iterdir() if not p.is_dir()) == []
    # and names no path of the machine that made it (a clone has none of them)
    import re

    machine_path = re.compile(r"(?<![\w.~-])/(work|tmp|root|home|Users)/")
    for f in root.rglob("*"):
        if f.is_file() and f.suffix in {".md", ".json", ".yaml", ".txt", ""}:
            assert not machine_path.search(f.read_text(errors="replace")), f


def test_a_reproduction_counts_the_rows_equal_to_the_studys_it_reproduces(tmp_path):
    """protocol-rerun's rows equal protocol-test's in every column; a row changed in one
    column is counted as not equal."""
    import shutil
    from pathlib import Path

    from cmaml_ros.studies.report import study_report

    src = Path(__file__).parents[1] / "results" / "protocol-rerun"
    copy = tmp_path / "protocol-rerun"
    shutil.copytree(src, copy)
    report = study_report(load_study(copy / "study.yaml"), copy, figures=False)
    assert "| cmaml | 63 | 63 | 0 |" in report and "| random | 63 | 63 | 0 |" in report
    path = copy / "cmaml" / "finetune" / "finetune.csv.gz"
    with gzip.open(path, "rt") as f:
        lines = f.read().splitlines()
    cells = lines[5].split(",")
    cells[4] = str(float(cells[4]) + 1e-12)  # one return, in its last digits
    lines[5] = ",".join(cells)
    with gzip.open(path, "wt") as f:
        f.write("\n".join(lines) + "\n")
    report = study_report(load_study(copy / "study.yaml"), copy, figures=False)
    assert "| cmaml | 63 | 62 | 0 |" in report


def test_a_saved_progress_pack_is_checked_before_anything_is_written(tmp_path, monkeypatch):
    import io
    import tarfile

    from cmaml_ros.studies import progress as study_progress
    from cmaml_ros.studies.progress import ProgressError, restore_progress

    monkeypatch.setattr(study_progress, "MAX_BYTES", 1000)
    path = tmp_path / "study.yaml"
    path.write_text(STUDY)
    study = load_study(path)

    def pack(members, manifest_study="tiny"):
        with tarfile.open(tmp_path / "progress.tar.gz", "w:gz") as tar:
            data = json.dumps({"study": manifest_study}).encode()
            info = tarfile.TarInfo("PROGRESS.json")
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
            for info in members:
                tar.addfile(info, io.BytesIO(b"x" * info.size))

    def member(name, size=1, kind=tarfile.REGTYPE, link=""):
        info = tarfile.TarInfo(name)
        info.size, info.type, info.linkname = size, kind, link
        return info

    cases = [
        ([member("ok.csv"), member("../outside.csv")], "tiny", "cannot restore"),
        ([member("a", kind=tarfile.SYMTYPE, link="/etc/passwd")], "tiny", "not plain files"),
        ([member("a.csv")], "other", "study 'other'"),
        ([member("big", size=2000)], "tiny", "MB unpacked"),
    ]
    for members, who, message in cases:
        pack(members, who)
        out = tmp_path / "out"
        with pytest.raises(ProgressError, match=message):
            restore_progress(study, out)
        assert not (tmp_path / "outside.csv").exists()
        assert not any(out.rglob("*")) if out.exists() else True


def test_a_pack_taken_while_the_run_writes_is_taken_again(tmp_path, monkeypatch):
    """A file that changes while it is packed (an appended row, a replaced checkpoint) makes
    the pack be taken again; a run that never holds still is an error, and the earlier pack
    stands."""
    import tarfile

    from cmaml_ros.studies import progress as study_progress

    path = tmp_path / "study.yaml"
    path.write_text(STUDY)
    study = load_study(path)
    out = tmp_path / "runs"
    (out / "random" / "finetune").mkdir(parents=True)
    (out / "STAMP.json").write_text("{}")
    rows = out / "random" / "finetune" / "finetune.csv"
    rows.write_text("init,task\n")
    real = study_progress._pack
    calls = []

    def pack_while_a_row_lands(study, out, tmp, files):
        real(study, out, tmp, files)
        calls.append(1)
        if len(calls) == 1 or always:
            with rows.open("a") as f:
                f.write(f"random,{len(calls)}\n")

    monkeypatch.setattr(study_progress, "_pack", pack_while_a_row_lands)
    always = False
    dest, _ = study_progress.save_progress(study, out)
    assert len(calls) == 2
    with tarfile.open(dest) as tar:
        assert tar.extractfile("random/finetune/finetune.csv").read() == rows.read_bytes()
    saved = dest.read_bytes()
    always = True
    with pytest.raises(study_progress.ProgressError, match="kept changing"):
        study_progress.save_progress(study, out)
    assert dest.read_bytes() == saved and not list(tmp_path.glob("*.tmp"))


def test_a_study_s_status_and_a_configs_checks_load_no_torch(tmp_path):
    """Reading a study file and checking every setting in it (RLConfig.validate, the
    multiplier's numbers included) needs no torch: `experiment status` answers in the time
    of its own work, not torch's import and the first optimiser's (seconds each)."""
    import subprocess
    import sys
    from pathlib import Path

    study = Path(__file__).parents[1] / "results" / "protocol-dev" / "study.yaml"
    probe = (
        "import sys\n"
        "from cmaml_ros.cli import main\n"
        f"rc = main(['experiment', 'status', {str(study)!r}, '--out', {str(tmp_path / 'r')!r}])\n"
        "from cmaml_ros.rl.config import RLConfig\n"
        "RLConfig(lambda_optimizer='pid', lambda_max=3.0).validate()\n"
        "print(rc, 'torch' in sys.modules)\n"
    )
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split("\n")[-2] == "0 False", r.stdout[-2000:]


def test_restricting_a_study_keeps_the_targets_of_the_inits_kept_and_checks_the_keys():
    from pathlib import Path

    from cmaml_ros.studies.study import restrict_study

    study = load_study(Path(__file__).parents[1] / "results" / "protocol-test" / "study.yaml")
    part = restrict_study(study, ["cmaml", "pretrain"])
    assert [i.key for i in part.inits] == ["cmaml", "pretrain"]
    assert part.targets and all(t.init == "cmaml" for t in part.targets)
    # a target against a dropped init goes; one against `each` stays, and meets pretrain alone
    assert {t.vs for t in part.targets} == {None, "each", "pretrain"}
    assert len(part.targets) == len(study.targets) - 1
    assert restrict_study(study, ["random"]).targets == ()
    with pytest.raises(StudyError, match=r"\['nope'\] are not jobs"):
        restrict_study(study, ["cmaml", "nope"])


def test_a_report_of_some_inits_prints_their_tables_and_writes_nothing(tmp_path):
    import shutil
    from pathlib import Path

    src = Path(__file__).parents[1] / "results" / "protocol-rerun"
    copy = tmp_path / "protocol-rerun"
    shutil.copytree(src, copy)
    before = {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()}
    r = cli("experiment", "report", copy / "study.yaml", "--out", copy, "--only", "random")
    assert r.returncode == 0, r.stderr
    assert "| random | 3 |" in r.stdout and "| cmaml |" not in r.stdout, r.stdout
    assert {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()} == before
    r = cli("experiment", "report", copy / "study.yaml", "--out", copy, "--only", "nope")
    assert r.returncode == 2 and "['nope'] are not jobs" in r.stderr


def test_an_experiment_option_given_to_an_action_it_does_not_apply_to_is_refused(tmp_path):
    """`export --only X` would export the whole study, `status --workers 4` would do nothing:
    both are refused before anything is read or written."""
    from pathlib import Path

    study = Path(__file__).parents[1] / "results" / "protocol-rerun" / "study.yaml"
    dest = tmp_path / "export"
    for args, flag in [
        (["export", "--to", dest, "--only", "random"], "--only applies to run and report"),
        (["status", "--workers", "4"], "--workers applies to run"),
        (["report", "--meta-only"], "--meta-only applies to run"),
        (["report", "--to", dest], "--to applies to export, save and restore"),
    ]:
        r = cli("experiment", args[0], study, "--out", tmp_path / "run", *args[1:])
        assert r.returncode == 2 and flag in r.stderr, (args, r.stderr)
    assert not dest.exists() and not (tmp_path / "run").exists()


def test_the_return_minus_randoms_column_finds_the_random_init_by_its_spec_not_its_name():
    """The random initialisation is the init with nothing to start from, whatever its key
    (random-gate4, random-cpo); the committed reports, recomputed by the test above, carry
    the column for it."""
    from pathlib import Path

    from cmaml_ros.studies.report import _random_label

    results = Path(__file__).parents[1] / "results"
    assert _random_label(load_study(results / "protocol-test-gate" / "study.yaml")) == (
        "random-gate4"
    )
    assert _random_label(load_study(results / "protocol-test-cpo" / "study.yaml")) == "random-cpo"
    assert _random_label(load_study(results / "paper-eta" / "study.yaml")) == "random"  # none
    report = (results / "protocol-gate-validation" / "REPORT.md").read_text()
    assert "| 2240 [1002, 3713] | -0.79 [-1.18, -0.39] |" in report  # maml-trpo-gate4's row
