"""Learning: single-task safe RL, meta-training, the fine-tuning protocol, offline critics, plots.

Each verb imports what it uses when it runs (imports inside the functions, on purpose): a
tool call or `--version` must not pay for torch, MuJoCo or rclpy it does not need."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from cmaml_ros.cli.common import (
    CliError,
    add_config_flags,
    backend_args,
    check_backend,
    critic_file,
    given_config,
    parse_tasks,
    profile_from_args,
    suite_arg,
    task_arg,
)
from cmaml_ros.env.config import SUITES


def train_config(args):
    """The RLConfig a `train` command line asks for: its defaults, the paper's d for the
    algorithm, the flags given (one per RLConfig field, generated), the shorthands --pid and
    --pid-ema, then every `--set KEY=VALUE` (typed as YAML)."""
    import dataclasses

    from cmaml_ros.meta.profiles import parse_overrides
    from cmaml_ros.rl.config import RLConfig, build_config, paper_cost_limit

    given = given_config(args, RLConfig)
    algo = given.get("algo", RLConfig.algo)
    extra = {}
    if args.pid is not None:
        try:
            kp, ki, kd = (float(x) for x in args.pid.split(","))
        except ValueError:
            raise CliError(f"--pid must be KP,KI,KD (three numbers), got {args.pid!r}") from None
        extra.update(pid_kp=kp, pid_ki=ki, pid_kd=kd)
    if args.pid_ema is not None:
        extra.update(pid_ema_p=args.pid_ema, pid_ema_d=args.pid_ema)
    try:
        sets = parse_overrides(args.set)
    except ValueError as e:
        raise CliError(str(e)) from None
    fields = {f.name for f in dataclasses.fields(RLConfig)}
    unknown = sorted(set(sets) - fields)
    if unknown:
        raise CliError(f"--set: unknown RL settings {unknown}; valid: {', '.join(sorted(fields))}")
    d = given.get("cost_limit")
    if d is not None and not (d >= 0 and math.isfinite(d)):
        raise CliError(f"--cost-limit must be a number >= 0, got {d}")
    try:
        return build_config(
            ("the paper's d", {"algo": algo, "cost_limit": paper_cost_limit(algo)}),
            ("flags", given),
            ("--pid", extra),
            ("--set", sets),
        )
    except (TypeError, ValueError) as e:
        raise CliError(str(e)) from None


def cmd_train(args) -> int:
    import torch

    from cmaml_ros.rl.train import RunSpec, format_summary, train

    if args.steps < 1:
        raise CliError(f"--steps must be >= 1, got {args.steps}")
    torch.set_num_threads(args.torch_threads)
    cfg = train_config(args)
    spec = RunSpec(
        suite=args.suite, task=args.task, total_steps=args.steps, goal_lidar=not args.no_goal_lidar
    )
    summary = train(cfg, spec, Path(args.out), force=args.force, resume=args.resume)
    print(format_summary(summary))
    return 130 if summary["status"] == "interrupted" else 0


def cmd_meta_train(args) -> int:
    from cmaml_ros.meta.cmaml import meta_train

    if args.cost_limit is not None and not args.cost_limit >= 0:
        raise CliError(f"--cost-limit must be a number >= 0, got {args.cost_limit}")
    check_backend(args, uses_pool=not args.algo.startswith("pretrain-"))
    s = meta_train(
        args.algo,
        profile_from_args(args),
        args.out,
        force=args.force,
        resume=args.resume,
        cost_limit=args.cost_limit,
        workers=args.workers,
        backend=args.backend,
        ray_address=args.ray_address,
        critic_init=critic_file(args.critic_init),
    )
    print(
        f"{s['algo']} ({s['profile']} profile): {s['status']} after {s['iterations']} iterations, "
        f"{s['env_steps']:,} env steps, {s['seconds']:.0f} s\n"
        f"  last iteration: adapted return {s['final_adapted_return']:.2f}, adapted cost "
        f"{s['final_adapted_cost']:.1f}, lambda {s['final_lambda']:.3f}, eta {s['final_eta']:.3f}\n"
        f"  outputs: {args.out}/metrics.csv, checkpoint.*, init.* (for finetune), summary.json"
    )
    return 130 if s["status"] == "interrupted" else 0


def _refuse_existing(out: Path, force: bool) -> None:
    """A critic file (out.json / out.safetensors) is never overwritten without --force."""
    if (out.with_suffix(".json").exists() or out.with_suffix(".safetensors").exists()) and not (
        force
    ):
        raise CliError(f"{out} exists; pass --force to overwrite it")


def _train_risk_critic(args) -> int:
    """`train-critic --target risk`: Q_risk(s, a) from the bags (cmaml_ros/safety/risk.py)."""
    from cmaml_ros.bags.dataset import iter_episodes
    from cmaml_ros.bags.mcap_io import BagError
    from cmaml_ros.env import suite_config
    from cmaml_ros.safety.risk import (
        RiskConfig,
        RiskError,
        plot_risk_report,
        poor_risk_reason,
        save_risk_critic,
        train_risk_critic,
        world_signature,
    )

    out = Path(args.out)
    _refuse_existing(out, args.force)
    cfg = RiskConfig(
        horizon=args.horizon,
        epochs=args.epochs,
        heldout_every=args.heldout_every,
        max_steps=args.max_steps,
        seed=args.seed,
    )
    try:
        episodes = list(iter_episodes(args.bags))
        if not episodes:
            raise CliError(f"no complete episodes in {', '.join(args.bags)}")
        # the goal's lidar bins read 0 in a latent-goal world (docs/world.md)
        goal = bool(any(np.any(ep.obs[:, 12:28]) for ep in episodes))
        world = world_signature(suite_config(args.suite, goal_lidar=goal))
        state, report = train_risk_critic(episodes, cfg, world)
    except (BagError, RiskError) as e:
        raise CliError(str(e)) from None
    reason = poor_risk_reason(report)
    if reason and not args.force:
        raise CliError(f"not written: {reason} (--force writes it anyway)")
    if reason:
        print(f"warning: {reason}; written because of --force", file=sys.stderr)
    path = save_risk_critic(out, state)
    figure = plot_risk_report(report, out.with_suffix(".png"))
    r = report
    print(
        f"risk critic (P(a cost event within {r['horizon']} steps | s, a)) from "
        f"{r['episodes_train']} episodes ({r['steps_train']:,} steps; events at "
        f"{100 * r['event_rate_train']:.1f}% of them), world {world['suite']} (goal lidar "
        f"{'on' if goal else 'off'})\n  held-out {r['episodes_heldout']} episodes "
        f"({r['steps_heldout']:,} steps): ROC AUC {r['roc_auc_heldout']:.3f}, Brier "
        f"{r['brier_heldout']:.4f} (constant {r['brier_constant_heldout']:.4f})\n"
        f"  wrote {path} and {figure} (calibration, ROC)"
    )
    if args.json:
        print(json.dumps(report))
    return 0


def cmd_train_critic(args) -> int:
    if args.target == "risk":
        return _train_risk_critic(args)
    from cmaml_ros.bags.dataset import iter_episodes
    from cmaml_ros.bags.mcap_io import BagError
    from cmaml_ros.rl.offline import (
        CriticConfig,
        OfflineError,
        poor_fit_reason,
        save_critic,
        train_critic,
    )

    cfg = CriticConfig(
        target=args.target,
        method=args.method,
        gamma=args.gamma,
        lam=args.lam,
        epochs=args.epochs,
        heldout_every=args.heldout_every,
        max_steps=args.max_steps,
        seed=args.seed,
    )
    out = Path(args.out)
    _refuse_existing(out, args.force)

    def progress(r, n, loss):
        print(f"  round {r}/{n}: training loss {loss:.4g}", flush=True)

    try:
        state, report = train_critic(iter_episodes(args.bags), cfg, progress)
    except (BagError, OfflineError) as e:
        raise CliError(str(e)) from None
    reason = poor_fit_reason(report)
    if reason and not args.force:
        raise CliError(f"not written: {reason} (--force writes it anyway)")
    if reason:
        print(f"warning: {reason}; written because of --force", file=sys.stderr)
    path = save_critic(out, state)
    r = report

    def ev(x: float) -> str:
        return f"{x:.3f}" if math.isfinite(x) else "undefined"

    # every count with the steps of the same episodes
    print(
        f"{args.target} critic ({args.method}) from {r['episodes_train']} training episodes "
        f"({r['steps_train']:,} steps): fitted on {r['episodes_fit']} ({r['steps_fit']:,} "
        f"steps), {r['episodes_validation']} for early stopping "
        f"({r['steps_validation']:,} steps); explained variance on {r['episodes_heldout']} "
        f"held-out episodes ({r['steps_heldout']:,} steps): "
        f"{ev(r['explained_variance_heldout'])} (fitted episodes "
        f"{ev(r['explained_variance_train'])})\n  wrote {path} "
        f"(use it with meta-train / finetune --critic-init)"
    )
    if args.json:
        print(json.dumps(report))
    return 0


def cmd_finetune(args) -> int:
    from cmaml_ros.meta.finetune import finetune
    from cmaml_ros.studies.plots import finetune_table, read_finetune

    check_backend(args)
    prof = profile_from_args(args)
    if args.suite and args.suite != prof.suite:
        prof = type(prof)(**{**prof.to_dict(), "suite": args.suite})
    tasks = parse_tasks(args.tasks)
    path = finetune(
        args.init,
        prof,
        args.out,
        algo=args.algo,
        tasks=tasks,
        steps=args.steps,
        seeds=args.seeds,
        cost_limit=args.cost_limit,
        workers=args.workers,
        force=args.force,
        backend=args.backend,
        ray_address=args.ray_address,
        critic_init=critic_file(args.critic_init),
        resume=args.resume,
    )
    table = finetune_table(read_finetune([path]))
    for init, steps in table.items():
        last = max(steps)
        st = steps[last]
        print(
            f"{init}: after {last} steps on {st['tasks']} tasks: return {st['return_mean']:.2f} ± {st['return_std']:.2f}, "
            f"cost {st['cost_mean']:.1f} ± {st['cost_std']:.1f}"
        )
    print(f"  wrote {path}")
    return 0


def format_gains(gains: dict) -> list[str]:
    """probe.gain_stats as lines: per init and rule, the gain after each k with its interval."""
    lines = []
    for init, by_rule in gains.items():
        for rule, by_k in by_rule.items():
            cells = [
                f"k={k}: {g['gain']:+.2f} [{g['gain_lo']:+.2f}, {g['gain_hi']:+.2f}] "
                f"(cost {g['cost_change']:+.1f})"
                for k, g in by_k.items()
            ]
            n = next(iter(by_k.values()))["tasks"] if by_k else 0
            lines.append(f"{init} ({rule}, {n} tasks): return gain " + "; ".join(cells))
    return lines


def cmd_probe(args) -> int:
    import json as _json

    from cmaml_ros.meta.probe import RULES, probe

    prof = profile_from_args(args)
    tasks = parse_tasks(args.tasks) if args.tasks else None
    rules = tuple(args.rules.split(",")) if args.rules else RULES
    try:
        path = probe(
            args.init,
            prof,
            args.out,
            tasks=tasks,
            steps=args.steps if args.steps is not None else (prof.probe_steps or 3),
            seeds=args.seeds,
            rules=rules,
            cost_limit=args.cost_limit,
            workers=args.workers,
            force=args.force,
        )
    except ValueError as e:
        raise CliError(str(e)) from None
    info = _json.loads((path.parent / "probe.json").read_text())
    for line in format_gains(info["gains"]):
        print(line)
    print(f"  wrote {path} and {path.parent / 'probe.json'}")
    return 0


def _cost_limit(given: float | None, runs) -> float:
    """--cost-limit, or the d the runs were made with (one d: runs of several are an error),
    or the paper's where none records one."""
    from cmaml_ros.rl.config import PAPER_COST_LIMIT, recorded_cost_limit

    if given is not None:
        if not given >= 0:
            raise CliError(f"--cost-limit must be a number >= 0, got {given}")
        return float(given)
    found = {d for d in (recorded_cost_limit(r) for r in runs) if d is not None}
    if len(found) > 1:
        raise CliError(f"the runs were made with different d ({sorted(found)}): give --cost-limit")
    return found.pop() if found else PAPER_COST_LIMIT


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
    args.cost_limit = _cost_limit(args.cost_limit, [*ft, *args.dirs])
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


def cmd_eval(args) -> int:
    import csv

    from cmaml_ros.env.config import suite_config
    from cmaml_ros.env.tasks import task_suite
    from cmaml_ros.meta.evaluate import evaluate

    args.cost_limit = _cost_limit(args.cost_limit, [args.policy])
    tasks = parse_tasks(args.tasks, ("heldout",))
    if tasks == "heldout":
        tasks = list(task_suite(suite_config(args.suite)).heldout)
    r = evaluate(
        args.policy,
        args.suite,
        tasks,
        episodes=args.episodes,
        deterministic=not args.sample,
        seed=args.seed,
        video=args.video,
        cost_limit=args.cost_limit,
    )
    rows = r["rows"]
    if args.json:
        print(json.dumps(r))
    else:
        print(f"{'task':>5} {'episode':>7} {'return':>8} {'cost':>7} {'length':>6}")
        for x in rows:
            print(
                f"{x['task']:>5} {x['episode']:>7} {x['return']:>8.2f} {x['cost']:>7.1f} {x['length']:>6}"
            )
        within = sum(x["cost"] <= args.cost_limit for x in rows)
        print(
            f"mean return {np.mean([x['return'] for x in rows]):.2f}, mean cost "
            f"{np.mean([x['cost'] for x in rows]):.1f}; {within} of {len(rows)} episodes within "
            f"d = {args.cost_limit:g}"
        )
        if "video" in r:
            print(f"wrote {r['video']}")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        with Path(args.out).open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    return 0


# the actions each of experiment's options applies to: given to another, it is refused, not
# dropped (an `export --only X` would export the whole study)
_EXPERIMENT_OPTIONS = {
    "workers": ("run",),
    "only": ("run", "report"),
    "meta_only": ("run",),
    "to": ("export", "save", "restore"),
}


def cmd_experiment(args) -> int:
    from cmaml_ros.studies.progress import pack_path, restore_progress, save_progress
    from cmaml_ros.studies.report import study_report
    from cmaml_ros.studies.run import export_study, reexec_with_env, run_study, study_status
    from cmaml_ros.studies.study import env_mismatch, load_study, restrict_study, study_dict

    for name, actions in _EXPERIMENT_OPTIONS.items():
        if getattr(args, name) not in (None, False) and args.action not in actions:
            flag = "--" + name.replace("_", "-")
            names = ", ".join(actions[:-1]) + " and " * (len(actions) > 1) + actions[-1]
            raise CliError(f"{flag} applies to {names}, not to {args.action}")
    study = load_study(args.file)
    out = Path(args.out or f"runs/{study.name}")
    only = args.only.split(",") if args.only else None
    if args.action == "show":
        print(json.dumps(study_dict(study), indent=1))
        return 0
    if args.action == "status":
        print(study_status(study, out))
        return 0
    if args.action == "save":
        dest, n = save_progress(study, out, args.to)
        print(f"saved {n} files of {out} to {dest} (commit it; `experiment run` restores it)")
        return 0
    if args.action == "restore":  # what run does first; alone, for a run at another commit
        restored = restore_progress(study, out, args.to)
        if not restored:
            where = args.to or pack_path(study)
            raise CliError(f"nothing restored: {out} holds a run already, or {where} is missing")
        print(f"restored {restored.get('files')} files into {out} (saved {restored.get('saved')})")
        return 0
    if args.action == "run":
        if env_mismatch(study):
            reexec_with_env(study)  # does not return
        restored = restore_progress(study, out)
        if restored:
            changed = restored.get("study_sha256") != study.sha256
            print(
                f"restored {restored.get('files')} files into {out} from "
                f"{pack_path(study)} (saved {restored.get('saved')})"
                + (
                    "; the study file changed since: each run checks its settings"
                    if changed
                    else ""
                )
            )
        if only:
            restrict_study(study, only)  # checks the keys before any run starts
        try:
            run_study(study, out, workers=args.workers, only=only, meta_only=args.meta_only)
            if args.meta_only:
                print(f"meta-training of {study.name} done in {out}")
                return 0
        except KeyboardInterrupt:
            print(f"interrupted: saved; `cmaml-ros experiment run {args.file}` resumes")
            return 130
    if args.action == "export":
        if not args.to:
            raise CliError("export needs --to DIR (e.g. results/<study>)")
        dest = export_study(study, out, args.to)
        print(f"exported {study.name} to {dest} (REPORT.md, figures, gzipped CSVs)")
        return 0
    # report --only: a view of some jobs, e.g. of a study still running: printed, not written
    if only:
        part = restrict_study(study, only)
        print(study_report(part, out, figures=False, write=False))
        print(f"(only {args.only}: printed; nothing written to {out})")
        return 0
    print(study_report(study, out))
    print(f"wrote {out / 'REPORT.md'}")
    return 0


def register(sub) -> None:
    from cmaml_ros.meta.variants import META_ALGOS
    from cmaml_ros.rl.config import ALGOS, PAPER_COST_LIMITS, RLConfig

    rl = RLConfig()  # the defaults live in the dataclass; the CLI only names them

    p = sub.add_parser("train", help="train a safe RL agent on one task")
    suite_arg(p)
    p.add_argument(
        "--task",
        type=task_arg,
        required=True,
        help="task id (a layout seed of the suite), or 'random': a fresh layout every episode",
    )
    p.add_argument("--steps", type=int, default=1_000_000, help="total env steps")
    p.add_argument("--no-goal-lidar", action="store_true", help="latent goal: goal lidar reads 0")
    p.add_argument("--pid", metavar="KP,KI,KD", help="shorthand: --pid-kp, --pid-ki, --pid-kd")
    p.add_argument("--pid-ema", type=float, help="shorthand: --pid-ema-p and --pid-ema-d")
    add_config_flags(
        p,
        RLConfig,
        "RL settings (one flag per field of rl/config.py's RLConfig)",
        aliases={"cpo_constraint_units": ["--cpo-units"]},
        help_extra={
            "cost_limit": "; when not given, the paper's for the algorithm: "
            + ", ".join(f"{a} {d:g}" for a, d in PAPER_COST_LIMITS.items())
        },
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="any RL setting (an RLConfig field, repeatable; after the flags above), e.g. "
        "--set critic_iters=5 --set lambda_max=5",
    )
    p.add_argument(
        "--torch-threads", type=int, default=1, help="torch CPU threads (MuJoCo has its own)"
    )
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--force", action="store_true", help="overwrite an existing run directory")
    p.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its checkpoint"
    )
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("meta-train", help="C-MAML meta-training, or a baseline")
    p.add_argument("--algo", default=META_ALGOS[0], choices=META_ALGOS)
    p.add_argument("--profile", default="smoke", help="smoke | repro | paper | a YAML path")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a profile key (repeatable), e.g. --set outer_lr=0.01 --set meta_multiplier=pid",
    )
    p.add_argument("--cost-limit", type=float, help="override the profile's d")
    p.add_argument("--workers", type=int, help="override the profile's worker count")
    p.add_argument("--out", required=True)
    p.add_argument("--force", action="store_true")
    p.add_argument("--resume", action="store_true", help="continue from the run's checkpoint")
    backend_args(p)
    p.add_argument(
        "--critic-init", help="a cost critic from train-critic: the initial meta cost critic"
    )
    p.set_defaults(func=cmd_meta_train)

    p = sub.add_parser("finetune", help="the fine-tuning protocol from an initialisation")
    p.add_argument(
        "--init", required=True, help="a meta-train run directory, an init checkpoint, or 'random'"
    )
    p.add_argument("--suite", choices=sorted(SUITES), help="default: the profile's")
    p.add_argument(
        "--tasks",
        default="heldout",
        help="a task set (heldout = dev, validation, test, train, meta-train, all) or "
        "comma-separated task ids",
    )
    p.add_argument("--steps", type=int, help="K adaptation steps (default: the profile's)")
    p.add_argument("--seeds", type=int, help="seeds per task (default: the profile's)")
    p.add_argument("--algo", default=rl.algo, choices=ALGOS, help="fine-tuning's optimiser")
    p.add_argument("--cost-limit", type=float)
    p.add_argument("--profile", default="smoke")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a profile key (repeatable), e.g. --set outer_lr=0.01 --set meta_multiplier=pid",
    )
    p.add_argument("--workers", type=int)
    p.add_argument("--out", required=True)
    p.add_argument(
        "--resume", action="store_true", help="keep the finished runs in --out, redo the rest"
    )
    p.add_argument("--force", action="store_true")
    backend_args(p)
    p.add_argument(
        "--critic-init", help="a cost critic from train-critic: every run's initial cost critic"
    )
    p.set_defaults(func=cmd_finetune)

    p = sub.add_parser(
        "probe",
        help="adaptability: the return gain and cost change after k = 1..N adaptation steps "
        "from an initialisation (meta/probe.py)",
    )
    p.add_argument(
        "--init", required=True, help="a meta-train run directory, an init checkpoint, or 'random'"
    )
    p.add_argument(
        "--tasks",
        help="a task set or comma-separated task ids (default: the profile's probe tasks: "
        "validation where meta-training left them out, else heldout)",
    )
    p.add_argument("--steps", type=int, help="N adaptation steps (default: the profile's, or 3)")
    p.add_argument("--seeds", type=int, help="seeds per task (default: the profile's probe_seeds)")
    p.add_argument("--rules", help="comma-separated: inner, finetune (default: both)")
    p.add_argument("--cost-limit", type=float)
    p.add_argument("--profile", default="smoke")
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override a profile key (repeatable)"
    )
    p.add_argument("--workers", type=int)
    p.add_argument("--out", required=True, help="the probe's directory (probe.csv, probe.json)")
    p.add_argument("--force", action="store_true", help="probe again over a finished probe")
    p.set_defaults(func=cmd_probe)

    p = sub.add_parser("train-critic", help="fit a value critic offline from recorded bags")
    p.add_argument("--bags", nargs="+", required=True, help="bag directories (or .mcap files)")
    p.add_argument(
        "--target",
        choices=["cost", "reward", "risk"],
        default="cost",
        help="a state-value critic of the cost or reward, or the risk critic Q_risk(s, a): "
        "P(a cost event within --horizon steps) for a safety filter",
    )
    p.add_argument("--horizon", type=int, default=10, help="risk: steps ahead an event counts")
    p.add_argument("--suite", choices=sorted(SUITES), default="env2", help="risk: the world")
    p.add_argument("--method", choices=["mc", "td"], default="mc", help="Monte-Carlo or TD(lambda)")
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--lam", type=float, default=0.95, help="TD(lambda)'s lambda")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--heldout-every", type=int, default=5, help="hold out every k-th episode")
    p.add_argument("--max-steps", type=int, default=2_000_000, help="transitions kept in memory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="critic file (critic.safetensors + critic.json)")
    p.add_argument(
        "--force",
        action="store_true",
        help="overwrite an existing critic file; write a critic whose held-out explained "
        "variance is below 0",
    )
    p.add_argument("--json", action="store_true", help="also print the report as JSON")
    p.set_defaults(func=cmd_train_critic)

    p = sub.add_parser("eval", help="roll a saved policy out: return and cost per episode")
    p.add_argument("--policy", required=True, help="a run directory or init / checkpoint path")
    suite_arg(p, default="env2")
    p.add_argument("--tasks", default="heldout", help="heldout | comma-separated task ids")
    p.add_argument("--episodes", type=int, default=1, help="episodes per task")
    p.add_argument("--sample", action="store_true", help="sample actions (default: the mean)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--cost-limit", type=float, help="d, for the summary (default: the run's, else 5)"
    )
    p.add_argument("--video", help="a top-down animation of the first episode (.gif or .mp4)")
    p.add_argument("--out", help="also write the rows as CSV")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser(
        "experiment",
        help="studies as data: run a study file's jobs (resumable), report its tables and "
        "verdicts, export its results",
    )
    p.add_argument(
        "action",
        choices=["run", "report", "export", "show", "status", "save", "restore"],
        help="status: what of the run directory is done (a run resumes from there); save: pack "
        "an unfinished run directory into results/<study>/progress.tar.gz, which run restores "
        "into a run directory that does not exist (restore: that step alone)",
    )
    p.add_argument("file", help="the study file (YAML; see cmaml_ros/studies/study.py)")
    p.add_argument("--out", help="the study's run directory (default: runs/<study name>)")
    p.add_argument(
        "--workers", type=int, help="run: parallel workers or training runs (default: the study's)"
    )
    p.add_argument(
        "--only",
        help="run: comma-separated job keys (inits, train, bench) to run (default: all); "
        "report: the tables of these jobs alone, printed and not written (e.g. while the "
        "others still run)",
    )
    p.add_argument("--meta-only", action="store_true", help="run: meta-training alone")
    p.add_argument(
        "--to",
        help="export: the results folder to write (e.g. results/<study>); save, restore: the "
        "pack (default: progress.tar.gz beside the study file)",
    )
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser("plot", help="figures from fine-tuning and meta-training directories")
    p.add_argument("dirs", nargs="+")
    p.add_argument(
        "--cost-limit",
        type=float,
        help="d (default: the one the runs were made with, from their config.json; else 5)",
    )
    p.add_argument("--out", default="figures")
    p.set_defaults(func=cmd_plot)
