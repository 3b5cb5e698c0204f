"""`cmaml-ros node`: nodes on the graph.

Imports inside the functions, on purpose (cli/ros/__init__.py)."""

from __future__ import annotations

from cmaml_ros.cli.ros.args import graph_listing_args


def cmd_node_list(args) -> int:
    from cmaml_ros.cli.graph.daemon import listing

    print("\n".join(listing("node", args.wait, not args.no_daemon, show=args.all)))
    return 0


def register(sub) -> None:
    p = sub.add_parser("node", help="ROS nodes: list")
    nsub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    q = nsub.add_parser("list", help="nodes on the graph")
    graph_listing_args(q)
    q.add_argument(
        "-a", "--all", action="store_true", help="also helper nodes (names starting with _)"
    )
    q.set_defaults(func=cmd_node_list)
