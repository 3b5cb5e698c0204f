"""Reading a file a user or the network handed us: never more than a bound into memory.

`Path.read_bytes()` reads whatever is there, a multi-GB file or an endless FIFO alike. Every
reader of user-supplied files (launch, study, profile and key files, checkpoints, bag
metadata) goes through `read_bounded`: the size is checked before reading, and the read
itself stops one byte past the bound, so a file that grows meanwhile is refused too.
"""

from __future__ import annotations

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
