"""`cmaml-ros service`: call a service.

Imports inside the functions, on purpose (cli/ros/__init__.py)."""

from __future__ import annotations

from cmaml_ros.cli.ros.args import yaml_arg


def cmd_service_call(args) -> int:
    from cmaml_ros.cli.graph import tools as clients

    res = clients.service_call(args.service, args.type, yaml_arg(args.values), args.timeout)
    print(clients.as_yaml(res))
    return 0


def register(sub) -> None:
    p = sub.add_parser("service", help="call a service: call NAME TYPE ['{field: value}']")
    ssub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    q = ssub.add_parser("call", help="call a service and print its response")
    q.add_argument("service", help="e.g. /reset")
    q.add_argument("type", help="e.g. std_srvs/srv/Trigger")
    q.add_argument("values", nargs="?", help="the request's fields, in YAML")
    q.add_argument("--timeout", type=float, default=10.0)
    q.set_defaults(func=cmd_service_call)
