"""What several `cmaml-ros` ROS verbs share: their argument helpers.

Imports inside the functions, on purpose (cli/ros/__init__.py)."""

from __future__ import annotations

from cmaml_ros.cli.common import CliError


def yaml_arg(text: str | None):
    import yaml

    if not text:
        return None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise CliError(f"not YAML: {text!r}: {e}") from None


def graph_listing_args(q) -> None:
    """--wait and --no-daemon of `node list` and `topic list`."""
    q.add_argument(
        "--wait",
        type=float,
        default=10.0,
        help="the most discovery may take (s): the graph daemon answers at once once it has "
        "settled; without it discovery ends when the graph has not changed for 0.75 s",
    )
    q.add_argument(
        "--no-daemon",
        action="store_true",
        help="discover in this process instead of asking the graph daemon (also "
        "CMAML_ROS_NO_DAEMON=1)",
    )
