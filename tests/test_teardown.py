"""A teardown that hangs ends the process anyway (`ros.session.exit_if_stuck`, which bounds
every node's close() and the chaos driver's own). The hang is the real shape of Fast DDS's
teardown deadlock: the main thread blocked inside a C call that keeps the GIL."""

import subprocess
import sys

SCRIPT = """
import ctypes
from cmaml_ros.ros.session import exit_if_stuck
libc = ctypes.PyDLL(None)  # PyDLL: the call keeps the GIL, as rclpy's destroy calls do
with exit_if_stuck({limit}):
    print("saved", flush=True)
    libc.sleep({inside})
libc.sleep({after})
print("after", flush=True)
"""


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def _run(limit: float, inside: int, after: int) -> subprocess.CompletedProcess:
    return _python(SCRIPT.format(limit=limit, inside=inside, after=after))


def test_a_teardown_stuck_in_a_call_that_holds_the_gil_exits_with_every_stack():
    r = _run(limit=0.5, inside=600, after=0)  # without the bound: 600 s, past the timeout
    assert r.returncode == 1, r.stderr[-2000:]
    assert "saved" in r.stdout and "after" not in r.stdout
    assert r.stderr.startswith("Timeout (") and "<string>" in r.stderr, r.stderr[-2000:]


def test_a_teardown_that_finishes_disarms_the_bound():
    r = _run(limit=1.0, inside=0, after=3)  # blocked past the limit, outside the block
    assert r.returncode == 0 and "after" in r.stdout, r.stderr[-2000:]
    assert "Timeout" not in r.stderr


def test_an_inner_bound_that_finishes_leaves_the_outer_one_armed():
    code = (
        "import ctypes\n"
        "from cmaml_ros.ros.session import exit_if_stuck\n"
        "libc = ctypes.PyDLL(None)\n"
        "with exit_if_stuck(0.5):\n"
        "    with exit_if_stuck(60.0):\n"  # as a client's close_node inside a node's close
        "        pass\n"
        "    libc.sleep(600)\n"
    )
    r = _python(code)
    assert r.returncode == 1 and r.stderr.startswith("Timeout ("), r.stderr[-2000:]
