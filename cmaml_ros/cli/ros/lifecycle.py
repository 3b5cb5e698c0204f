"""`cmaml-ros lifecycle`: managed nodes (the deploy node): get and set their state.

Imports inside the functions, on purpose (cli/ros/__init__.py)."""

from __future__ import annotations


def cmd_lifecycle_get(args) -> int:
    from cmaml_ros.cli.graph import tools as clients

    print(clients.lifecycle_get(args.node, args.timeout))
    return 0


def cmd_lifecycle_set(args) -> int:
    from cmaml_ros.cli.graph import tools as clients

    print(clients.lifecycle_set(args.node, args.transition, args.timeout))
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "lifecycle", help="managed nodes (the deploy node): get NODE | set NODE TRANSITION"
    )
    lsub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    q = lsub.add_parser("get", help="a managed node's state")
    q.add_argument("node", help="full node name, e.g. /deploy")
    q.add_argument("--timeout", type=float, default=5.0)
    q.set_defaults(func=cmd_lifecycle_get)
    q = lsub.add_parser("set", help="trigger a transition")
    q.add_argument("node", help="full node name, e.g. /deploy")
    q.add_argument(
        "transition", choices=["configure", "activate", "deactivate", "cleanup", "shutdown"]
    )
    q.add_argument("--timeout", type=float, default=10.0)
    q.set_defaults(func=cmd_lifecycle_set)
