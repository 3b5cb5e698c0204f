"""The development rounds' tables (docs/safety-development.md) from result directories
(single-task runs, the sweep, the outer step, the fine-tuning protocol), plain or as committed
under history/development-rounds (CSVs gzipped: X.csv is read from X.csv.gz when only that is
there). Usage: python history/scripts/rounds_tables.py single|sweep|outer|protocol DIR"""

from __future__ import annotations

import csv
import gzip
import json
import math
import sys
from pathlib import Path

from cmaml_ros.meta.plots import read_finetune
from cmaml_ros.meta.stats import finetune_stats, paired_difference, summary_table


def _csv(path: Path) -> Path:
    """path, or its gzipped copy where only that is there."""
    gz = path.with_name(path.name + ".gz")
    return gz if not path.exists() and gz.exists() else path


def _has(path: Path) -> bool:
    return _csv(path).exists()


def _rows(path: Path) -> list[dict]:
    path = _csv(path)
    with (gzip.open if path.suffix == ".gz" else open)(path, "rt", newline="") as f:
        return list(csv.DictReader(f))


def _mean(xs):
    xs = [float(x) for x in xs if x not in ("", "nan")]
    return sum(xs) / len(xs) if xs else math.nan


def single(root: Path) -> None:
    print("| run | seed | epochs | return (last 5) | episode cost (last 5) | <= 1.2d | lambda |")
    print("|---|---|---|---|---|---|---|")
    for d in sorted(p for p in root.iterdir() if _has(p / "metrics.csv")):
        rows = _rows(d / "metrics.csv")
        last = rows[-5:]
        cost = _mean(r["episode_cost"] for r in last)
        name, _, seed = d.name.rpartition("-s")
        lim = json.loads((d / "config.json").read_text())["rl"]["cost_limit"]
        print(
            f"| {name} | {seed} | {len(rows)} | {_mean(r['episode_return'] for r in last):.2f} "
            f"| {cost:.1f} | {'yes' if cost <= 1.2 * lim else 'no'} | {float(last[-1]['lambda']):.2f} |"
        )


def sweep(root: Path) -> None:
    print(
        "| setting | meta cost (last 5 it.) | adapted cost | adapted - meta return | meta critic EV "
        "| FT cost step 0 | FT cost after K | FT return after K | random: cost 0 / after K, return after K "
        "| return minus random's [95% CI] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for d in sorted(p for p in root.iterdir() if (p / "ft-random" / ".done").exists()):
        m = _rows(d / "meta" / "metrics.csv")[-5:]
        rows = read_finetune(
            [_csv(d / "ft-meta" / "finetune.csv"), _csv(d / "ft-random" / "finetune.csv")]
        )
        st = finetune_stats(rows, 5.0)
        meta_name = next(k for k in st if k != "random")
        a, r = st[meta_name], st["random"]
        k = len(a["steps"]) - 1
        diff = paired_difference(rows, meta_name, "random", a["steps"][-1])
        print(
            f"| {d.name} | {_mean(x['meta_cost'] for x in m):.1f} | {_mean(x['adapted_cost'] for x in m):.1f} "
            f"| {_mean(float(x['adapted_return']) - float(x['meta_return']) for x in m):+.2f} "
            f"| {_mean(x.get('meta_critic_ev', 'nan') for x in m):.2f} "
            f"| {a['cost_mean'][0]:.1f} | {a['cost_mean'][k]:.1f} | {a['return_mean'][k]:.2f} "
            f"| {r['cost_mean'][0]:.1f} / {r['cost_mean'][k]:.1f}, {r['return_mean'][k]:.2f} "
            f"| {diff['mean']:+.2f} [{diff['lo']:+.2f}, {diff['hi']:+.2f}] |"
        )


def outer(root: Path) -> None:
    """The outer-step sweep (history/scripts/sweep_outer.sh): each setting's fine-tuning on the first
    10 held-out tasks, K = 10, against the held-out protocol's random and PID C-MAML runs on
    the same tasks and steps (ROOT/../protocol-heldout)."""
    rows, tasks = [], None
    for d in sorted(p for p in root.iterdir() if _has(p / "finetune.csv")):
        rs = read_finetune([_csv(d / "finetune.csv")])
        tasks = {int(r["task"]) for r in rs} if tasks is None else tasks
        rows += [{**r, "init": d.name} for r in rs]
    k = max(int(r["step"]) for r in rows)
    ref = root.parent / "protocol-heldout"
    for name, f in (("pid (round 1)", "ft-cmaml-trpo-lag.csv"), ("random", "ft-random.csv")):
        rows += [
            {**r, "init": name}
            for r in read_finetune([_csv(ref / f)])
            if int(r["task"]) in tasks and int(r["step"]) <= k
        ]
    print(summary_table(finetune_stats(rows, 5.0), 5.0, rows))
    print("| setting | meta cost, last 5 it. | lambda / eta at the end | outer KL per step |")
    print("|---|---|---|---|")
    for d in sorted(p for p in root.iterdir() if _has(p / "meta-metrics.csv")):
        m = _rows(d / "meta-metrics.csv")
        print(
            f"| {d.name} | {_mean(x['meta_cost'] for x in m[-5:]):.1f} "
            f"| {float(m[-1]['lambda']):.1f} / {float(m[-1]['eta']):.1f} "
            f"| {_mean(x.get('outer_kl', 'nan') for x in m):.4f} |"
        )


def protocol(root: Path, figure: str | None = None, cost_limit: str = "5") -> None:
    """Initialisations are named by their directory (ft-NAME): two runs of one algorithm
    (e.g. pretrain and its matched-updates row) stay apart. random-cpo is the random row of
    the CPO runs (d = 10: pass cost_limit 10). figure '-': none."""
    d = float(cost_limit)
    rows = []
    runs = [(p, p.parent.name) for p in root.glob("ft-*/finetune.csv*")]
    # committed results: ft-NAME.csv(.gz)
    runs += [(p, p.name.split(".")[0]) for p in root.glob("ft-*.csv*")]
    for path, name in sorted(runs):
        init = name.removeprefix("ft-")
        for r in read_finetune([path]):
            rows.append({**r, "init": "random" if init == "random-cpo" else init})
    print(summary_table(finetune_stats(rows, d), d, rows))
    if figure and figure != "-":
        from cmaml_ros.meta.plots import plot_finetune

        print(f"wrote {plot_finetune(rows, d, Path(figure))}")


if __name__ == "__main__":
    {"single": single, "sweep": sweep, "outer": outer, "protocol": protocol}[sys.argv[1]](
        Path(sys.argv[2]), *sys.argv[3:]
    )
