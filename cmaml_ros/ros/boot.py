"""Installed first thing in a node process (before its heavy imports): Ctrl-C or SIGTERM
while the process is still starting exits it at once with status 0 (it holds nothing yet).
`ros.session.ros_session` replaces this with a handler that lets the node shut down cleanly."""

import os
import signal


def _exit_now(_signum, _frame):
    os._exit(0)


def install() -> None:
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, _exit_now)
