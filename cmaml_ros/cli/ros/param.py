"""`cmaml-ros param`: a node's parameters: get, list, describe, set.

Imports inside the functions, on purpose (cli/ros/__init__.py)."""

from __future__ import annotations


def cmd_param_get(args) -> int:
    from cmaml_ros.cli.graph import tools as clients

    print(clients.param_get(args.node, args.name, args.timeout))
    return 0


def cmd_param_list(args) -> int:
    from cmaml_ros.cli.graph import tools as clients

    for name, typ, value, *_ in clients.param_describe(args.node, None, args.timeout):
        print(f"  {name} ({typ}): {value!r}")
    return 0


def cmd_param_describe(args) -> int:
    from cmaml_ros.cli.graph import tools as clients

    names = [args.name] if args.name else None
    for name, typ, value, description, ranges, read_only, constraints in clients.param_describe(
        args.node, names, args.timeout
    ):
        print(f"{name}:\n  type: {typ}\n  value: {value!r}\n  description: {description}")
        if ranges:
            print(f"  range: {ranges}")
        print(f"  read-only: {'yes' if read_only else 'no'}")  # what a `param set` meets
        if constraints:
            print(f"  constraints: {constraints}")
    return 0


def cmd_param_set(args) -> int:
    from cmaml_ros.cli.graph import tools as clients

    print(clients.param_set(args.node, args.name, args.value, args.timeout))
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "param", help="ROS parameters: list | describe NODE [NAME] | get NODE NAME | set ..."
    )
    psub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    for action, func in (("get", cmd_param_get), ("set", cmd_param_set)):
        q = psub.add_parser(action, help=f"{action} a node's parameter")
        q.add_argument("node", help="full node name, e.g. /sim or /robot1/sim")
        q.add_argument("name")
        if action == "set":
            q.add_argument("value", help="parsed as the parameter's current type")
        q.add_argument("--timeout", type=float, default=5.0)
        q.set_defaults(func=func)
    q = psub.add_parser("list", help="a node's parameters with their values")
    q.add_argument("node", help="full node name, e.g. /sim")
    q.add_argument("--timeout", type=float, default=5.0)
    q.set_defaults(func=cmd_param_list)
    q = psub.add_parser(
        "describe", help="a node's parameters: type, value, description, range, read-only"
    )
    q.add_argument("node", help="full node name, e.g. /sim")
    q.add_argument("name", nargs="?", help="one parameter (default: all)")
    q.add_argument("--timeout", type=float, default=5.0)
    q.set_defaults(func=cmd_param_describe)
