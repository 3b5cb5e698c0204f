"""`cmaml-ros daemon`: the graph daemon that `node list` and `topic list` ask.

Imports inside the functions, on purpose (cli/ros/__init__.py)."""

from __future__ import annotations

from cmaml_ros.cli.common import CliError


def cmd_daemon(args) -> int:
    from cmaml_ros.cli.graph import daemon as d

    if args.action == "stop":
        try:
            print("stopped" if d.stop_daemon() else "no daemon was running")
        except d.DaemonUnavailable as e:
            raise CliError(str(e)) from None
        return 0
    try:
        if args.action == "start":
            d.graph(wait_s=args.wait)  # starts one if none runs, returns once it has settled
        st = d.status()
    except d.DaemonUnavailable as e:
        raise CliError(str(e)) from None
    if st is None:
        print(f"no daemon is running for this environment ({d.socket_path()})")
        return 0 if args.action == "status" else 1
    print(f"daemon pid {st['pid']}, up {st['age_s']:.1f} s, {d.socket_path()}")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "daemon",
        help="the graph daemon that node list / topic list ask: start | stop | status",
    )
    p.add_argument("action", choices=("start", "stop", "status"))
    p.add_argument("--wait", type=float, default=10.0, help="start: how long to wait for it")
    p.set_defaults(func=cmd_daemon)
