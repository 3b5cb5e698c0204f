"""`cmaml-ros interface`: show a message, service or action type.

Imports inside the functions, on purpose (cli/ros/__init__.py)."""

from __future__ import annotations


def cmd_interface_show(args) -> int:
    from cmaml_ros.cli.graph import tools as clients

    print(clients.interface_show(args.type))
    return 0


def register(sub) -> None:
    p = sub.add_parser("interface", help="show a message, service or action type")
    isub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    q = isub.add_parser("show", help="the fields of TYPE, e.g. geometry_msgs/msg/TwistStamped")
    q.add_argument("type")
    q.set_defaults(func=cmd_interface_show)
