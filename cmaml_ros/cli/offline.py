"""`cmaml-ros offline-train`: a policy trained offline on an exported dataset (rl/bc.py).

Imports inside the functions, on purpose: building the parser loads no torch or h5py."""

from __future__ import annotations

import json
from pathlib import Path

from cmaml_ros.cli.common import CliError

ALGOS = ("bc-safe", "bc-all")


def cmd_offline_train(args) -> int:
    from cmaml_ros.rl.bc import BCConfig, BCError, read_dsrl, save_policy, train_bc

    out = Path(args.out)
    if (out / "init.json").exists() and not args.force:
        raise CliError(f"{out} holds a policy already; pass --force to overwrite it")
    cfg = BCConfig(algo=args.algo, epochs=args.epochs, seed=args.seed)
    try:
        data = read_dsrl(args.data)
        d = args.cost_limit
        if d is None:  # the export's d, as the recording's
            d = data["attrs"].get("cost_limit")
            if d is None:
                raise BCError("the dataset names no d (cost_limit): pass --cost-limit")
        cfg.cost_limit = float(d)
        every = max(1, args.epochs // 10)

        def progress(row, n):
            if row["epoch"] % every == 0 or row["epoch"] == n:
                held = row["heldout_mse"]
                held = "n/a" if held is None else f"{held:.4f}"
                print(
                    f"  epoch {row['epoch']}/{n}: nll {row['nll']:.4f}, action mse "
                    f"{row['mse']:.4f}, held-out {held}",
                    flush=True,
                )

        print(f"{cfg.algo} on {args.data} (d = {cfg.cost_limit:g})", flush=True)
        agent, report = train_bc(data, cfg, progress)
    except BCError as e:
        raise CliError(str(e)) from None
    held = report["final"]["heldout_mse"]
    err = report["final"]["mse"] if held is None else held
    if err >= report["constant_mse"] and not args.force:
        raise CliError(
            f"not written: the policy's action error {err:.4f} is no better than predicting the "
            f"data's mean action ({report['constant_mse']:.4f}) (--force writes it anyway)"
        )
    path = save_policy(out, agent, report)
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    print(
        f"kept {report['episodes_kept']} of {report['episodes']} episodes "
        f"({report['steps_kept']:,} steps; their mean return {report['kept_return_mean']:.2f}, "
        f"cost {report['kept_cost_mean']:.1f}); action mse {err:.4f} against "
        f"{report['constant_mse']:.4f} for the mean action"
    )
    print(f"wrote {path} and {out / 'report.json'}; next: cmaml-ros eval --policy {out}")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "offline-train",
        help="train a policy offline on an exported dataset (bag export --format dsrl)",
    )
    p.add_argument("data", help="dataset.hdf5 (or its directory) from `bag export --format dsrl`")
    p.add_argument(
        "--algo",
        default="bc-safe",
        choices=ALGOS,  # rl/bc.ALGOS (which imports torch), equal by test
        help="bc-safe: clone the episodes with cost <= d (OSRL's BC-Safe); bc-all: every episode",
    )
    p.add_argument("--cost-limit", type=float, help="d (default: the dataset's)")
    p.add_argument("--epochs", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="a directory for init.* and report.json")
    p.add_argument("--force", action="store_true")
    p.set_defaults(func=cmd_offline_train)
