"""`cmaml-ros plot`: figures from fine-tuning and meta-training directories.

Imports inside the functions, on purpose (cli/learn/__init__.py)."""

from __future__ import annotations

from pathlib import Path

from cmaml_ros.cli.common import (
    CliError,
)
from cmaml_ros.cli.learn.args import default_cost_limit


def cmd_plot(args) -> int:
    import json as _json

    from cmaml_ros.meta.cmaml import read_rows
    from cmaml_ros.studies.plots import plot_finetune, plot_meta_training, read_finetune

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ft, meta = [], {}
    for d in map(Path, args.dirs):
        if d.is_file() and d.name.endswith((".csv", ".csv.gz")):
            ft.append(d)  # a fine-tuning CSV itself (e.g. one of a results folder, gzipped)
        elif (d / "finetune.csv").exists():
            ft.append(d / "finetune.csv")
        elif (d / "finetune.csv.gz").exists():
            ft.append(d / "finetune.csv.gz")
        elif (d / "metrics.csv").exists() and (d / "config.json").exists():
            meta[_json.loads((d / "config.json").read_text()).get("algo", d.name)] = read_rows(
                d / "metrics.csv"
            )
        else:
            raise CliError(
                f"{d} is neither a fine-tuning CSV nor a directory holding finetune.csv(.gz) or "
                "a meta-training run"
            )
    args.cost_limit = default_cost_limit(args.cost_limit, [*ft, *args.dirs])
    if ft:
        from cmaml_ros.studies.plots import plot_per_run
        from cmaml_ros.studies.stats import (
            finetune_stats,
            per_run_safety,
            per_run_table,
            spike_sources,
            spike_table,
            summary_table,
        )

        rows = read_finetune(ft)
        print(f"wrote {plot_finetune(rows, args.cost_limit, out / 'finetune.png')}")
        print(f"wrote {plot_per_run(rows, args.cost_limit, out / 'finetune_runs.png')}")
        table = summary_table(finetune_stats(rows, args.cost_limit), args.cost_limit, rows)
        table += "\nPer run:\n\n" + per_run_table(
            per_run_safety(rows, args.cost_limit), args.cost_limit
        )
        table += "\nWhere the rollouts above d come from:\n\n" + spike_table(
            spike_sources(rows, args.cost_limit)
        )
        (out / "finetune_summary.md").write_text(table)
        print(table)
        print(f"wrote {out / 'finetune_summary.md'}")
    if meta:
        print(f"wrote {plot_meta_training(meta, args.cost_limit, out / 'meta_training.png')}")
    return 0


def register(sub) -> None:

    p = sub.add_parser("plot", help="figures from fine-tuning and meta-training directories")
    p.add_argument("dirs", nargs="+")
    p.add_argument(
        "--cost-limit",
        type=float,
        help="d (default: the one the runs were made with, from their config.json; else 5)",
    )
    p.add_argument("--out", default="figures")
    p.set_defaults(func=cmd_plot)
