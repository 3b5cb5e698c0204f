"""`cmaml-ros` command line: one entry point, one subcommand per job, grouped by layer
(`world`, `learn`, `ros`); each module registers its own subcommands.

Imports inside the functions, on purpose: `--version` and `--help` load no subcommand."""

from __future__ import annotations

import argparse
import sys

from cmaml_ros.cli.common import CliError

__all__ = ["CliError", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    from cmaml_ros.cli import learn, offline, ros, world

    parser = argparse.ArgumentParser(
        prog="cmaml-ros",
        description="C-MAML on ROS 2: the point-goal world, safe RL and meta-RL tools.",
    )
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("cmaml_ros")
    except PackageNotFoundError:  # run from a source tree that was never installed
        v = "unknown (not installed)"
    parser.add_argument("--version", action="version", version=f"cmaml-ros {v}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for group in (world, learn, offline, ros):
        group.register(sub)
    p = sub.add_parser(
        "reference",
        help="print the reference (every command's flags, every node's parameters), generated "
        "from the code",
    )
    p.add_argument(
        "--write", action="store_true", help="rewrite docs/reference.md and config/*.yaml"
    )
    p.add_argument(
        "--check", action="store_true", help="exit 1 if the committed files differ from the code"
    )
    p.set_defaults(func=_cmd_reference)
    return parser


def _cmd_reference(args) -> int:
    from cmaml_ros import reference

    if args.check:
        stale = reference.stale(build_parser())
        for path in stale:
            print(f"stale: {path} (run `cmaml-ros reference --write`)", file=sys.stderr)
        return 1 if stale else 0
    if args.write:
        for path in reference.write(build_parser()):
            print(f"wrote {path}")
        return 0
    print(reference.render(build_parser()), end="")
    return 0


# The errors that are the user's (a bad argument, file or task): one line and exit 2. Looked
# up only in modules already imported (an error raised from a module means it was), so
# `--version`, `--help` and the graph tools do not pay for importing torch, MuJoCo or rclpy.
_USAGE_ERRORS = (
    ("cmaml_ros.env.config", "ConfigError"),
    ("cmaml_ros.env.tasks", "UnknownTaskError"),
    ("cmaml_ros.env.world", "ActionError"),
    ("cmaml_ros.rl.checkpoint", "CheckpointError"),
    ("cmaml_ros.ros.calls", "ToolError"),
)


def _usage_error(e: BaseException) -> bool:
    if isinstance(e, (CliError, FileExistsError, TimeoutError, ValueError)):
        return True
    for module, name in _USAGE_ERRORS:
        m = sys.modules.get(module)
        if m is not None and isinstance(e, getattr(m, name)):
            return True
    return False


def _stdout_gone() -> bool:
    """Whether this process's own stdout is the pipe whose reader went away."""
    if sys.stdout is not sys.__stdout__ or sys.__stdout__ is None:
        return False  # captured (a test, an embedding program): not ours to redirect
    import select

    try:
        poll = select.poll()  # a pipe's write end polls POLLERR once its reader is gone
        poll.register(sys.__stdout__.fileno(), select.POLLOUT)
        return any(ev & select.POLLERR for _, ev in poll.poll(0))
    except (OSError, ValueError):
        return False


def main(argv: list[str] | None = None) -> int:
    import signal

    # Ctrl-C saves and stops long commands (train, meta-train, finetune) even when this process
    # was started with SIGINT ignored (e.g. `cmd &` from a script): restore Python's handler.
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except BrokenPipeError:
        if not _stdout_gone():
            raise  # another pipe (a worker's, a child's): a real error
        # the reader went away (`cmaml-ros ... | head`): not an error of ours. Python's own
        # advice: point stdout at devnull so the interpreter's final flush does not fail too.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.__stdout__.fileno())
        return 0
    except Exception as e:
        if not _usage_error(e):
            raise
        print(f"cmaml-ros {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"cmaml-ros {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
