"""The graph daemon: one long-lived process that keeps discovering, so `node list` and `topic
list` answer at once and complete (what `ros2 daemon` does for ros2cli).

A fresh process has to discover the graph before it can list it: a second or two, and a graph
that settled early can still miss a participant that answers late (measured in
benchmarks/results/graph_tools.json). The daemon joins the graph once, waits until it has
settled, and from then on holds the graph as DDS keeps it up to date; the tools ask it over a
Unix socket. The first call starts it (`python -m cmaml_ros.cli.graph.daemon`, detached) and
waits for its first settled answer; it leaves after `IDLE_S` without a request, or on
`cmaml-ros daemon stop`. `--no-daemon` (or CMAML_ROS_NO_DAEMON=1) discovers in the calling
process instead, as before.

One daemon per user and per discovery setting (ROS_DOMAIN_ID, the discovery range, static
peers, discovery server, RMW, DDS profile files): the socket's name is a hash of them, in a
directory only this user can open. Requests and answers are single JSON lines, bounded in
size; a request that is not one of ours gets an error line and the connection closes.
Written here because no PyPI package provides a ROS 2 graph daemon (ros2cli's is not on PyPI).
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C during the imports below still exits cleanly
    from cmaml_ros.ros import boot as _boot

    _boot.install()

import contextlib
import fcntl
import hashlib
import json
import os
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

from cmaml_ros.cli.graph.rows import node_names, topic_rows

IDLE_S = 3600.0  # a daemon with no request for this long leaves
MAX_LINE = 1 << 16  # a request line; an answer is bounded by MAX_ANSWER
MAX_ANSWER = 16 << 20
SETTLE_S = 1.5  # the daemon's first discovery: the graph unchanged for this long
FIRST_WAIT_S = 10.0  # ... or at most this long
NODE_NAME = "_cmaml_ros_daemon"
ENV_KEYS = (
    "ROS_DOMAIN_ID",
    "ROS_AUTOMATIC_DISCOVERY_RANGE",
    "ROS_STATIC_PEERS",
    "ROS_LOCALHOST_ONLY",
    "ROS_DISCOVERY_SERVER",
    "ROS_SUPER_CLIENT",
    "RMW_IMPLEMENTATION",
    "FASTRTPS_DEFAULT_PROFILES_FILE",
    "FASTDDS_DEFAULT_PROFILES_FILE",
    "XDG_RUNTIME_DIR",  # (also in the name: a long one puts the socket under /tmp)
)


class DaemonUnavailable(RuntimeError):
    """No daemon answered (the caller discovers by itself)."""


def disabled() -> bool:
    return os.environ.get("CMAML_ROS_NO_DAEMON", "") not in ("", "0")


# A Unix socket's path is at most 107 bytes (sun_path): a runtime directory longer than this
# leaves no room for the socket's name, and /tmp (with the directory in the name's hash) is used.
MAX_BASE = 64


def runtime_dir(env: dict | None = None) -> Path:
    """A directory only this user can open (created 0700; refused if anyone else could):
    under XDG_RUNTIME_DIR, or /tmp when that is unset or too long for a socket path."""
    base = (os.environ if env is None else env).get("XDG_RUNTIME_DIR") or "/tmp"
    if len(base) > MAX_BASE:
        base = "/tmp"
    d = Path(base) / f"cmaml_ros-{os.getuid()}"
    d.mkdir(mode=0o700, exist_ok=True)
    st = d.lstat()
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o077:
        raise DaemonUnavailable(f"{d} is not a private directory of this user")
    return d


def socket_path(env: dict | None = None) -> Path:
    env = os.environ if env is None else env
    key = "\0".join(f"{k}={env.get(k, '')}" for k in ENV_KEYS)
    return runtime_dir(env) / f"graph-{hashlib.sha256(key.encode()).hexdigest()[:16]}.sock"


def listing(kind: str, wait_s: float, use_daemon: bool = True, show: bool = False) -> list[str]:
    """`node list` (show: helper nodes too) or `topic list` (show: the types): from this
    environment's daemon, started if none runs; discovered in this process when the daemon
    is off (use_daemon False, CMAML_ROS_NO_DAEMON) or does not answer. rclpy is imported
    only then: asking the daemon needs no ROS in this process."""
    if use_daemon and not disabled():
        try:
            got = graph(wait_s)
            return (
                node_names(got["nodes"], show)
                if kind == "node"
                else topic_rows(got["topics"], show)
            )
        except DaemonUnavailable:
            pass
    # rclpy loads only when this runs (the module imports without it)
    from cmaml_ros.cli.graph import discovery

    if kind == "node":
        return discovery.node_list(wait_s, show_hidden=show)
    return discovery.topic_list(wait_s, show_types=show)


def _line(obj) -> bytes:
    return json.dumps(obj).encode() + b"\n"


def _read_line(sock: socket.socket, limit: int) -> bytes:
    """One newline-ended message (or what came before the peer closed), at most `limit`
    bytes: the requests and the answers both (ValueError beyond it)."""
    buf = bytearray()
    while not buf.endswith(b"\n"):
        chunk = sock.recv(1 << 16)
        if not chunk:
            break
        buf += chunk
        if len(buf) > limit:
            raise ValueError(f"a message over {limit} bytes")
    return bytes(buf)


def _ask(path: Path, request: dict, timeout_s: float) -> dict:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(str(path))
        s.sendall(_line(request))
        try:
            answer = json.loads(_read_line(s, MAX_ANSWER))
        except ValueError as e:
            raise DaemonUnavailable(f"the daemon's answer is not usable: {e}") from None
    if not isinstance(answer, dict) or "error" in answer:
        raise DaemonUnavailable(
            f"the daemon refused: {answer.get('error') if isinstance(answer, dict) else answer}"
        )
    return answer


def _send(request: dict, timeout_s: float) -> dict | None:
    """This environment's daemon's answer; None when none runs; DaemonUnavailable when one
    is there but does not answer in timeout_s (busy with its first discovery, or stuck)."""
    try:
        return _ask(socket_path(), request, timeout_s)
    except (FileNotFoundError, ConnectionRefusedError):
        return None
    except (OSError, TimeoutError) as e:
        raise DaemonUnavailable(
            f"a daemon is there but did not answer in {timeout_s:g} s: {e}"
        ) from None


def start() -> None:
    """Start a daemon for this environment, detached (a second one started meanwhile leaves)."""
    subprocess.Popen(
        [sys.executable, "-m", "cmaml_ros.cli.graph.daemon"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # a Ctrl-C to the tool does not reach it
        close_fds=True,
    )


def graph(wait_s: float = 10.0, spawn: bool = True) -> dict:
    """{'nodes': [[name, namespace], ...], 'topics': [[name, [types]], ...]} from the daemon,
    starting one if none answers (spawn); DaemonUnavailable if none answers in wait_s."""
    end = time.monotonic() + wait_s
    started = False
    # A settled daemon answers at once; its first answer waits for its start-up and its first
    # discovery (FIRST_WAIT_S at most), which a loaded machine stretches: a generous bound.
    answer_s = max(wait_s, FIRST_WAIT_S) + 30.0
    while (got := _send({"op": "graph"}, answer_s)) is None:
        if not spawn:
            raise DaemonUnavailable("no daemon is running")
        if not started:
            start()
            started = True
        if time.monotonic() >= end:
            raise DaemonUnavailable(f"no daemon answered within {wait_s:g} s")
        time.sleep(0.05)  # polling for the new daemon's socket to accept
    return got


def stop_daemon(timeout_s: float = FIRST_WAIT_S + 10.0) -> bool:
    """Ask this environment's daemon to leave (it may first finish its first discovery);
    False if none was running, DaemonUnavailable if one did not answer."""
    return _send({"op": "stop"}, timeout_s) is not None


def status(timeout_s: float = 5.0) -> dict | None:
    """The daemon's pid and age; None if none runs; DaemonUnavailable if one is there but does
    not answer in timeout_s (busy with its first discovery, or stuck)."""
    return _send({"op": "status"}, timeout_s)


# --- the daemon ------------------------------------------------------------------------------
def _read_request(conn: socket.socket) -> dict:
    req = json.loads(_read_line(conn, MAX_LINE))
    if not isinstance(req, dict) or req.get("op") not in ("graph", "status", "stop"):
        raise ValueError("not a request of ours")
    return req


def serve(idle_s: float = IDLE_S) -> int:
    path = socket_path()
    lock = open(path.with_suffix(".lock"), "w")  # held for the daemon's life: one per socket
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return 0  # another daemon serves this environment
    with contextlib.suppress(FileNotFoundError):
        path.unlink()  # a socket left by a daemon that died (we hold the lock: none runs)
    # The socket first, ROS after: a tool that started this daemon connects at once and waits
    # in the backlog while rclpy loads (seconds on a busy machine), instead of giving up.
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(str(path))
    os.chmod(path, 0o600)
    server.listen(16)
    server.settimeout(0.2)
    # ROS here only: a tool asking the daemon imports none of it (its start-up stays short)
    import rclpy

    # rclpy loads only when this runs (the module imports without it)
    from cmaml_ros.cli.graph.discovery import discover
    from cmaml_ros.ros.session import STOP, close_node, ros_session

    t0 = time.monotonic()
    with ros_session([]):
        node = rclpy.create_node(NODE_NAME)
        settled = False
        last_request = time.monotonic()
        try:
            while not STOP.requested and time.monotonic() - last_request < idle_s:
                try:
                    conn, _ = server.accept()
                except TimeoutError:
                    continue
                last_request = time.monotonic()
                with conn:
                    conn.settimeout(5.0)
                    try:
                        req = _read_request(conn)
                    except (ValueError, OSError) as e:
                        with contextlib.suppress(OSError):
                            conn.sendall(_line({"error": str(e)}))
                        continue
                    if req["op"] == "stop":
                        conn.sendall(_line({"stopping": True}))
                        break
                    if req["op"] == "graph" and not settled:  # the first answer waits for discovery
                        discover(node, FIRST_WAIT_S, settle_s=SETTLE_S)
                        settled = True
                    answer = {
                        "pid": os.getpid(),
                        "age_s": round(time.monotonic() - t0, 3),
                        "settled": settled,
                    }
                    if req["op"] == "graph":
                        answer["nodes"] = [
                            [n, ns]
                            for n, ns in node.get_node_names_and_namespaces()
                            if n != NODE_NAME
                        ]
                        answer["topics"] = [
                            [n, list(t)] for n, t in node.get_topic_names_and_types()
                        ]
                    with contextlib.suppress(OSError):
                        conn.sendall(_line(answer))
        finally:
            server.close()
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
            close_node(node)
    return 0


if __name__ == "__main__":
    from cmaml_ros.ros.session import exit_now

    exit_now(serve())
