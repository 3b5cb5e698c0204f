"""`cmaml-ros bag`: MCAP bags: info, repair, record, play, export.

Imports inside the functions, on purpose (cli/ros/__init__.py)."""

from __future__ import annotations

import json
import sys
import time

from cmaml_ros.cli.common import CliError


def _bag_command(args, run, fmt) -> int:
    from cmaml_ros.bags.info import BagError

    try:
        result = run(args.path)
    except BagError as e:
        raise CliError(str(e)) from None
    print(json.dumps(result) if args.json else fmt(result))
    return 0


def cmd_bag_info(args) -> int:
    from cmaml_ros.bags.info import bag_info, format_info

    return _bag_command(args, lambda path: bag_info(path, per_episode=args.episodes), format_info)


def cmd_bag_repair(args) -> int:
    from cmaml_ros.bags.repair import format_repair, repair_bag

    return _bag_command(args, repair_bag, format_repair)


def cmd_bag_export(args) -> int:
    from cmaml_ros.bags.export import ExportError, export
    from cmaml_ros.rl.config import PAPER_COST_LIMIT

    try:
        r = export(
            args.paths,
            args.format,
            args.out,
            PAPER_COST_LIMIT if args.cost_limit is None else args.cost_limit,
            suite=args.suite,
            complete_only=args.complete_only,
            name=args.name,
        )
    except ExportError as e:
        raise CliError(str(e)) from None
    if args.json:
        print(json.dumps(r))
    else:
        c = r["context"]
        left = (
            f", left out: {r['open_at_end']} still running at the end, {r['with_gaps']} with gaps"
            if r["left_out"]
            else ""
        )
        print(
            f"wrote {r['path']} ({r['format']}): {r['episodes']} episodes, {r['steps']:,} steps"
            f"{left}; suite {c['suite']}, d = {c['cost_limit']:g}, tasks {c['tasks']}, gated "
            f"{c['gated_episodes']}; return {c['ref_min_return']:.2f}..{c['ref_max_return']:.2f}"
            f", cost {c['ref_min_cost']:.1f}..{c['ref_max_cost']:.1f}"
        )
    return 0


def cmd_bag_record(args) -> int:
    """The recorder node, in this process's ROS domain: this process becomes the recorder
    (exec), so SIGINT or SIGTERM to its PID, as launch tools, systemd and scripts send, reach
    the recorder itself, which closes the bag (footer, metadata.yaml) and exits 0. (A child
    behind subprocess.call was SIGKILLed on Ctrl-C, leaving a torn bag.)"""
    import os

    params = ["-p", f"out:={args.out}"]
    if args.topics and args.all:
        raise CliError("give topics or --all, not both")
    if args.topics:
        params += ["-p", "topics:=[" + ",".join(f"'{t}'" for t in args.topics) + "]"]
    if args.max_bag_size:
        params += ["-p", f"max_bag_size:={int(args.max_bag_size)}"]
    if args.max_bag_duration:
        params += ["-p", f"max_bag_duration:={float(args.max_bag_duration)}"]
    if args.compression:
        params += ["-p", f"compression:={args.compression}"]
    sys.stdout.flush()
    sys.stderr.flush()
    argv = [sys.executable, "-m", "cmaml_ros.bags.recorder", "--ros-args", *params]
    os.execv(sys.executable, argv)  # does not return


def _bag_play(args) -> int:
    import warnings

    from cmaml_ros.bags.mcap_io import BagError
    from cmaml_ros.bags.play import play
    from cmaml_ros.ros.session import ros_session

    path = args.path
    if args.rate <= 0:
        raise CliError(f"--rate must be > 0, got {args.rate}")
    with warnings.catch_warnings(record=True) as caught, ros_session([]):
        warnings.simplefilter("always")
        t0 = time.monotonic()
        try:
            counts = play(
                [path],
                rate=args.rate,
                as_fast_as_possible=args.as_fast_as_possible,
                topics=args.play_topics,
                clock=not args.no_clock,
                wait_for_subscribers_s=args.wait_for_subscribers,
            )
        except BagError as e:
            raise CliError(str(e)) from None
    from cmaml_ros.bags.mcap_io import BagRecoveryWarning

    for w in caught:
        if issubclass(w.category, BagRecoveryWarning):
            print(f"warning: {w.message}", file=sys.stderr)
    total = sum(counts.values())
    print(
        f"played {total:,} messages on {len(counts)} topics in {time.monotonic() - t0:.1f} s"
        + "".join(f"\n  {t}: {n:,}" for t, n in sorted(counts.items()))
    )
    return 0


def register(sub) -> None:
    p = sub.add_parser("bag", help="MCAP bags: info | repair | record | play | export")
    bsub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    for action, func, what in (
        ("info", cmd_bag_info, "what a bag holds (also a recovered one)"),
        ("repair", cmd_bag_repair, "rewrite a killed recorder's bag as a valid bag"),
    ):
        q = bsub.add_parser(action, help=what)
        q.add_argument("path", help="the bag directory")
        q.add_argument("--json", action="store_true")
        if action == "info":
            q.add_argument(
                "--episodes",
                action="store_true",
                help="also a row per episode: task, steps, return, cost, how it ended "
                "(gated / terminated / truncated / open), from bags.dataset.iter_episodes",
            )
        q.set_defaults(func=func)
    q = bsub.add_parser("record", help="record topics into a new bag (Ctrl-C closes it)")
    q.add_argument("topics", nargs="*", help="topics (default: every topic)")
    q.add_argument("-o", "--out", required=True, help="the new bag directory")
    q.add_argument("--all", action="store_true", help="every topic (the default)")
    q.add_argument("--max-bag-size", type=int, help="split files at this many bytes")
    q.add_argument("--max-bag-duration", type=float, help="split files after S seconds")
    q.add_argument(
        "--compression",
        choices=["none", "zstd", "lz4"],
        help="MCAP chunk compression (default: the recorder's, lz4)",
    )
    q.set_defaults(func=cmd_bag_record)
    q = bsub.add_parser(
        "export",
        help="bags as an offline-RL dataset: DSRL's HDF5 keys or a Minari dataset "
        "(cmaml_ros/bags/export.py)",
    )
    q.add_argument("paths", nargs="+", help="bag directories")
    q.add_argument("--format", required=True, choices=["dsrl", "minari", "lerobot"])
    q.add_argument("--out", required=True, help="a new directory for the dataset")
    q.add_argument("--suite", choices=["env1", "env2", "goal1", "goal2"],
                   help="the world, where the bag does not name it")  # fmt: skip
    q.add_argument("--cost-limit", type=float, help="d, carried in the dataset (default 5)")
    q.add_argument(
        "--complete-only",
        action="store_true",
        help="leave incomplete episodes out (refused otherwise: never a silently short dataset)",
    )
    q.add_argument("--name", default="bags", help="minari: the dataset id's name")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_bag_export)
    q = bsub.add_parser("play", help="publish a bag's messages (with /clock)")
    q.add_argument("path", help="the bag directory")
    q.add_argument("--rate", type=float, default=1.0, help="speed factor")
    q.add_argument("--as-fast-as-possible", action="store_true", help="no waiting between messages")
    q.add_argument("--topics", dest="play_topics", nargs="+", help="only these topics")
    q.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    q.add_argument(
        "--wait-for-subscribers",
        type=float,
        default=0.0,
        metavar="S",
        help="wait up to S s for a subscriber on each topic before its first message",
    )
    q.set_defaults(func=_bag_play)
