"""Installed first thing in a node process (before its heavy imports): Ctrl-C or SIGTERM
while the process is still starting exits it at once with status 0 (it holds nothing yet).
`ros.session.ros_session` replaces this with a handler that lets the node shut down cleanly."""

import importlib
import os
import signal


def _exit_now(_signum, _frame):
    os._exit(0)


def install() -> None:
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, _exit_now)


def run(module: str) -> None:
    """An installed node executable (`ros2 run cmaml_ros sim_node`, or `sim_node` in the venv)
    and `python -m cmaml_ros.sim_node`: `module`'s main, the early signal handler installed
    before its imports."""
    install()
    mod = importlib.import_module(module)
    # rclpy loads only when this runs (the module imports without it)
    from cmaml_ros.ros.session import exit_now

    exit_now(mod.main())


def sim_node() -> None:
    run("cmaml_ros.sim.node")


def learner_node() -> None:
    run("cmaml_ros.learner.node")


def safety_monitor() -> None:
    run("cmaml_ros.safety_monitor")


def safety_filter() -> None:
    run("cmaml_ros.safety_filter")


def deploy_node() -> None:
    run("cmaml_ros.deploy.node")


def viz_node() -> None:
    run("cmaml_ros.viz_node")


def recorder() -> None:
    run("cmaml_ros.bags.recorder")
