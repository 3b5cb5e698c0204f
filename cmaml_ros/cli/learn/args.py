"""What several `cmaml-ros` learning verbs share.

Imports inside the functions, on purpose (cli/learn/__init__.py)."""

from __future__ import annotations

from cmaml_ros.cli.common import CliError


def default_cost_limit(given: float | None, runs) -> float:
    """--cost-limit, or the d the runs were made with (one d: runs of several are an error),
    or the paper's where none records one."""
    from cmaml_ros.rl.config import PAPER_COST_LIMIT, recorded_cost_limit

    if given is not None:
        if not given >= 0:
            raise CliError(f"--cost-limit must be a number >= 0, got {given}")
        return float(given)
    found = {d for d in (recorded_cost_limit(r) for r in runs) if d is not None}
    if len(found) > 1:
        raise CliError(f"the runs were made with different d ({sorted(found)}): give --cost-limit")
    return found.pop() if found else PAPER_COST_LIMIT
