"""The `cmaml-ros` command line for tests: in this process (`cli`: argument parsing, error
paths and commands whose process adds nothing), or as a user runs it (`cli_process`: a
subprocess, for exit codes, signals and tracebacks on a real stderr)."""

from __future__ import annotations

import io
import subprocess
import sys
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass


@dataclass
class CliResult:
    returncode: int
    stdout: str
    stderr: str


def cli(*args) -> CliResult:
    """`cmaml-ros ARGS` through `cli.main` here; argparse's usage errors exit 2 as they would."""
    from cmaml_ros.cli import main

    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        try:
            rc = main([str(a) for a in args])
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    return CliResult(rc, out.getvalue(), err.getvalue())


def cli_process(*args, timeout: float = 300, env=None) -> subprocess.CompletedProcess:
    """`python -m cmaml_ros.cli ARGS` as a subprocess; the timeout only catches a hang."""
    return subprocess.run(
        [sys.executable, "-m", "cmaml_ros.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )
