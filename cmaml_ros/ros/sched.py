"""How a control loop asks the OS for the CPU (ROS-free: the nodes and the update process).

- `set_realtime_priority(p)`: SCHED_FIFO for every thread of this process, where the OS
  allows it (CAP_SYS_NICE or an rtprio limit); off by default.
- `set_time_slice(us)`: a short EEVDF time slice for every thread of this process (Linux >=
  6.12; no privilege needed). The fair scheduler lets a waking thread preempt the running one
  when its virtual deadline is earlier, and a short slice makes the deadline early: a loop
  that sleeps most of the time and works well under a millisecond when it wakes then gets the
  CPU at once, not after a CPU-bound process's slice (0.7-3 ms per turn, and several turns
  when two of them share a core: the 5-25 ms wake-ups of the busy traces in docs/ros.md). It does
  not change the loop's share of the CPU, only when it runs. Measured on this project's
  realtime bench (docs/ros.md): no effect shown, so the nodes leave it off by default.
- `schedule_loop(priority, slice_us)`: what a node's loop asks for, SCHED_FIFO first and the
  slice where FIFO is off or refused (the one rule both nodes follow).
- `reset_time_slice()`: the kernel's slice again (the update process: a child inherits its
  parent's scheduling attributes, and a CPU-bound update must not preempt the loop).
- `steal_ms()`: the time a hypervisor has kept this machine's CPUs from it (steal time), so
  far: a stall it causes is outside anything a process here can ask for (the traces in docs/ros.md).

Python's `os` has no sched_setattr (the only call that sets a fair-class slice), so it is
made through libc's syscall() with the kernel's struct sched_attr, written here.
"""

from __future__ import annotations

import ctypes
import functools
import os
import platform
import struct

# (sched_setattr, sched_getattr) system call numbers
_SYSCALLS = {"x86_64": (314, 315), "aarch64": (274, 275)}
# struct sched_attr (SCHED_ATTR_SIZE_VER1): size, policy, flags, nice, priority, runtime
# (a fair thread's slice, ns), deadline, period, util_min, util_max
_ATTR = struct.Struct("IIQiIQQQII")
SLICE_RANGE_US = (100, 100_000)  # what the kernel accepts (it clamps to this range)
# The nodes' default for their loops (time_slice_us): 0, the kernel's
TIME_SLICE_US = 0


def steal_ms() -> float | None:
    """Steal time of all CPUs since boot in ms (Linux /proc/stat, in clock ticks of 10 ms
    here), or None where the kernel does not report it."""
    try:
        with open("/proc/stat", "rb") as f:
            head = f.readline().split()
    except OSError:
        return None
    if len(head) < 9 or head[0] != b"cpu":
        return None
    return int(head[8]) * 1e3 / os.sysconf("SC_CLK_TCK")


def _threads() -> list[int]:
    return [int(t) for t in os.listdir("/proc/self/task")]


@functools.cache  # one libc handle for every call (each thread of a node, at start-up)
def _libc():
    if platform.system() != "Linux" or platform.machine() not in _SYSCALLS:
        raise OSError(f"sched_setattr is not available on {platform.system()} {platform.machine()}")
    return ctypes.CDLL(None, use_errno=True), _SYSCALLS[platform.machine()]


def time_slice_ns(tid: int = 0) -> int:
    """The fair slice in ns a thread (or a process: its main thread) runs at (Linux >= 6.12:
    the one asked for, else the kernel's default; older kernels report 0)."""
    libc, (_set, get) = _libc()
    buf = ctypes.create_string_buffer(_ATTR.size)
    if libc.syscall(get, ctypes.c_int(tid), buf, ctypes.c_uint(_ATTR.size), ctypes.c_uint(0)):
        err = ctypes.get_errno()
        raise OSError(err, f"sched_getattr: {os.strerror(err)}")
    return int(_ATTR.unpack(buf.raw)[5])


def _set_slice(tid: int, slice_ns: int) -> None:
    libc, (set_, _get) = _libc()
    policy = os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK
    if policy != os.SCHED_OTHER:  # SCHED_FIFO (realtime_priority): no slice to set
        return
    nice = os.getpriority(os.PRIO_PROCESS, tid)  # a thread's own nice on Linux: kept
    buf = ctypes.create_string_buffer(
        _ATTR.pack(_ATTR.size, os.SCHED_OTHER, 0, nice, 0, slice_ns, 0, 0, 0, 0), _ATTR.size
    )
    if libc.syscall(set_, ctypes.c_int(tid), buf, ctypes.c_uint(0)):
        err = ctypes.get_errno()
        raise OSError(err, f"sched_setattr: {os.strerror(err)}")


def set_time_slice(slice_us: int, log) -> bool:
    """Every thread of this process (the loop and its DDS threads; threads started later
    inherit it) at a fair-scheduler slice of `slice_us` (0: leave the kernel's). Where the
    kernel refuses or ignores it, say so and go on. Returns whether it is in effect."""
    if slice_us <= 0:
        return False
    lo, hi = SLICE_RANGE_US
    if not lo <= slice_us <= hi:
        raise SystemExit(f"time_slice_us must be 0 (off) or {lo}..{hi}, got {slice_us}")
    try:
        for tid in _threads():
            _set_slice(tid, slice_us * 1000)
        got = time_slice_ns(0)
    except OSError as e:
        log.warning(f"time slice {slice_us} us refused ({e}); the kernel's slice stays")
        return False
    if os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK != os.SCHED_OTHER:
        return False  # under SCHED_FIFO: the slice does not apply
    if got != slice_us * 1000:
        log.warning(
            f"time slice {slice_us} us not taken (the kernel reports {got} ns): a custom "
            "slice needs Linux >= 6.12 (EEVDF); the kernel's slice stays"
        )
        return False
    log.info(f"threads at a {slice_us} us time slice (ros/sched.py)")
    return True


def reset_time_slice() -> None:
    """This process's threads at the kernel's slice (what a child inherited is dropped)."""
    try:
        for tid in _threads():
            _set_slice(tid, 0)
    except OSError:
        pass  # no custom slices here to drop


def set_realtime_priority(priority: int, log) -> bool:
    """Run this process's threads (a control loop and its DDS threads) under SCHED_FIFO at
    `priority` (1..99; 0: leave the normal scheduler), as robot control loops commonly do.
    Children forked afterwards (the update process) get the normal scheduler back
    (SCHED_RESET_ON_FORK). Where the OS refuses, say why and go on at normal priority.
    Returns whether it is in effect."""
    if priority <= 0:
        return False
    if not 1 <= priority <= 99:
        raise SystemExit(f"realtime_priority must be 0 (off) or 1..99, got {priority}")
    try:
        # Every thread of this process: the loop and the DDS threads that receive for it
        # (created at rclpy's init); not the processes started later (the update process).
        for tid in [0, *_threads()]:
            os.sched_setscheduler(
                tid, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority)
            )
    except (PermissionError, OSError) as e:
        log.warning(
            f"realtime priority {priority} refused ({e}): needs CAP_SYS_NICE or an rtprio "
            "limit for this user (e.g. '@ros - rtprio 90' in /etc/security/limits.conf); "
            "running at normal priority"
        )
        return False
    log.info(f"running under SCHED_FIFO at priority {priority}")
    return True


def schedule_loop(priority: int, slice_us: int, log) -> None:
    """A node's loop: SCHED_FIFO at `priority` where asked and allowed, else the time slice
    `slice_us` (0: the kernel's). Both nodes' `realtime_priority` and `time_slice_us`."""
    if not set_realtime_priority(priority, log):
        set_time_slice(slice_us, log)
