#!/usr/bin/env python3
"""Remove Fast DDS shared-memory files in /dev/shm that no live process uses.

Killed ROS processes leave `fastrtps_*` segments and `sem.fastrtps_*` semaphores behind; a
blanket `rm` would also pull them from under running nodes (their delivery stops silently),
so only files that no process has open or mapped are removed.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path


def in_use() -> set[str]:
    used: set[str] = set()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            for line in (proc / "maps").read_text().splitlines():
                if "/dev/shm/" in line:
                    used.add(line[line.index("/dev/shm/") :].split(" (deleted)")[0])
            for fd in (proc / "fd").iterdir():
                try:
                    target = os.readlink(fd)
                except OSError:
                    continue
                if target.startswith("/dev/shm/"):
                    used.add(target)
        except OSError:  # the process ended, or is not ours to read
            continue
    return used


def main() -> int:
    shm = Path("/dev/shm")
    if not shm.is_dir():
        return 0
    used = in_use()
    removed = kept = 0
    for f in shm.iterdir():
        if not (f.name.startswith("fastrtps_") or f.name.startswith("sem.fastrtps_")):
            continue
        owner = f  # a port's named semaphore is opened only briefly: it lives with its port
        if f.name.startswith("sem.") and f.name.endswith("_mutex"):
            owner = shm / f.name[len("sem.") : -len("_mutex")]
        if str(f) in used or str(owner) in used:
            kept += 1
            continue
        try:
            f.unlink()
            removed += 1
        except OSError:
            pass
    if removed or kept:
        print(
            f"clean_shm: removed {removed} stale Fast DDS files, kept {kept} in use",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
