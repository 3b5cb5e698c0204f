"""`cmaml-ros launch`: start a stack from a ROS 2 YAML launch file.

Imports inside the functions, on purpose (cli/ros/__init__.py)."""

from __future__ import annotations

from cmaml_ros.cli.common import CliError


def cmd_launch(args) -> int:
    from cmaml_ros.ros.launch import LaunchError, load_launch, run_launch

    overrides = {}
    for item in args.args:
        name, sep, value = item.partition(":=")
        if not sep or not name:
            raise CliError(f"launch arguments are NAME:=VALUE, got {item!r}")
        overrides[name] = value
    try:
        launch = load_launch(args.file, overrides)
    except LaunchError as e:
        raise CliError(str(e)) from None
    return run_launch(launch, ready_timeout_s=args.ready_timeout)


def register(sub) -> None:
    p = sub.add_parser("launch", help="start a stack from a ROS 2 YAML launch file (launch/)")
    p.add_argument("file", help="the launch file, e.g. launch/demo.launch.yaml")
    p.add_argument("args", nargs="*", help="launch arguments NAME:=VALUE")
    p.add_argument(
        "--ready-timeout", type=float, default=120.0, help="how long a node may take to be ready"
    )
    p.set_defaults(func=cmd_launch)
