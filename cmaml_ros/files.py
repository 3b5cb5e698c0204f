"""Reading a file a user or the network handed us: never more than a bound into memory.

`Path.read_bytes()` reads whatever is there, a multi-GB file or an endless FIFO alike. Every
reader of user-supplied files (launch, study, profile and key files, checkpoints, bag
metadata) goes through `read_bounded`: the size is checked before reading, and the read
itself stops one byte past the bound, so a file that grows meanwhile is refused too.
"""

from __future__ import annotations

import time
from pathlib import Path


class TooLarge(ValueError):
    """A file larger than its reader's bound."""


def read_bounded(path: str | Path, limit: int, what: str = "file") -> bytes:
    """The bytes of a regular file of at most `limit` bytes; TooLarge (naming `what` and the
    path) otherwise; OSError (FileNotFoundError, IsADirectoryError, ...) as reading raises."""
    path = Path(path)
    if path.exists() and not path.is_file():
        raise TooLarge(f"{what} {path} is not a regular file")
    size = path.stat().st_size
    if size > limit:
        raise TooLarge(f"{what} {path} is {size} bytes, more than its bound of {limit}")
    with path.open("rb") as f:
        data = f.read(limit + 1)
    if len(data) > limit:
        raise TooLarge(f"{what} {path} grew past its bound of {limit} bytes while it was read")
    return data


def stamped(base: str | Path, now: float | None = None) -> Path:
    """A new output path for a run whose `out` was not given: `base` with rosbag2's
    timestamp suffix, `runs/bag` -> `runs/bag_2026_12_24-16_50_03` (local time), and `_2`,
    `_3`, ... after it when a run of that second already took the name. A second run never
    meets the first's outputs; an `out` given explicitly is used as it is (and refused where
    a node refuses an existing one)."""
    name = f"{Path(base)}_{time.strftime('%Y_%m_%d-%H_%M_%S', time.localtime(now))}"
    path, n = Path(name), 1
    while path.exists():
        n += 1
        path = Path(f"{name}_{n}")
    return path
