"""`cmaml-ros topic`: topics on the graph: list, echo, pub, hz.

Imports inside the functions, on purpose (cli/ros/__init__.py)."""

from __future__ import annotations

from cmaml_ros.cli.ros.args import graph_listing_args, yaml_arg


def cmd_topic_list(args) -> int:
    from cmaml_ros.cli.graph.daemon import listing

    print("\n".join(listing("topic", args.wait, not args.no_daemon, show=True)))
    return 0


def cmd_topic_echo(args) -> int:
    from cmaml_ros.cli.graph import tools as clients

    clients.topic_echo(args.topic, count=1 if args.once else args.count, timeout_s=args.timeout)
    return 0


def cmd_topic_pub(args) -> int:
    from cmaml_ros.cli.graph import tools as clients

    times = 1 if args.once else args.times
    n = clients.topic_pub(args.topic, args.type, yaml_arg(args.values), times, args.rate)
    print(f"published {n} message(s) on {args.topic}")
    return 0


def cmd_topic_hz(args) -> int:
    from cmaml_ros.cli.graph import tools as clients

    r = clients.topic_hz(args.topic, window_s=args.window, timeout_s=args.timeout, count=args.count)
    print(f"{r['topic']}: {r['hz']:.1f} Hz over {r['messages']} messages")
    return 0


def register(sub) -> None:
    p = sub.add_parser("topic", help="ROS topics: list | echo TOPIC | hz TOPIC")
    tsub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    q = tsub.add_parser("list", help="topics on the graph, with their types")
    graph_listing_args(q)
    q.set_defaults(func=cmd_topic_list)
    q = tsub.add_parser("echo", help="print a topic's messages in YAML until Ctrl-C")
    q.add_argument("topic")
    q.add_argument("--once", action="store_true", help="print one message and exit")
    q.add_argument("--count", type=int, default=0, help="exit after this many (0: until Ctrl-C)")
    q.add_argument(
        "--timeout", type=float, default=10.0, help="with --once / --count: how long to wait"
    )
    q.set_defaults(func=cmd_topic_echo)
    q = tsub.add_parser("pub", help="publish a message: TOPIC TYPE '{field: value}'")
    q.add_argument("topic")
    q.add_argument("type", help="e.g. std_msgs/msg/Bool")
    q.add_argument("values", nargs="?", help="the fields, in YAML, e.g. '{data: true}'")
    q.add_argument("--once", action="store_true", help="publish once (the default)")
    q.add_argument("--times", type=int, default=1, help="how many (0: until Ctrl-C)")
    q.add_argument("--rate", type=float, default=1.0, help="messages per second")
    q.set_defaults(func=cmd_topic_pub)
    q = tsub.add_parser("hz", help="a topic's message rate")
    q.add_argument("topic")
    q.add_argument("--window", type=float, default=3.0, help="seconds to measure")
    q.add_argument(
        "--count",
        type=int,
        default=0,
        metavar="N",
        help="measure over the first N messages (N >= 2) and exit, instead of --window",
    )
    q.add_argument("--timeout", type=float, default=10.0, help="the most seconds to wait in all")
    q.set_defaults(func=cmd_topic_hz)
