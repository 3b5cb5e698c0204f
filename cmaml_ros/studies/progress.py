"""A study's unfinished run directory, saved into the repository and restored from it.

A long study outlives a machine: its run directory (`runs/<study>/`) is outside git, and a
machine that goes away takes it along. `save_progress` packs what the run needs to resume
(every row, metrics file, checkpoint and stamp; not the extracted code of a `commit:` job,
which `git archive` makes again) into `results/<study>/progress.tar.gz`, to be committed.
`experiment run` restores it into a run directory that does not exist yet, and says so.

tarfile (the standard library) does the packing; extraction uses its "data" filter, which
refuses absolute paths, links, devices and members that would land outside the directory,
and the pack is also bounded in members and bytes before anything is written.
"""

from __future__ import annotations

import gzip
import io
import json
import tarfile
import time
from pathlib import Path

PACK_NAME = "progress.tar.gz"
MANIFEST = "PROGRESS.json"
MAX_BYTES = 256 * 2**20  # unpacked; a study's rows and checkpoints are a few MB
MAX_MEMBERS = 20_000
_SKIP_DIRS = {".code"}  # commit: jobs' code, extracted again from git on resume


class ProgressError(ValueError):
    """A pack that cannot be saved or restored, with the reason."""


def pack_path(study) -> Path:
    return Path(study.path).resolve().parent / PACK_NAME


def _files(out: Path) -> list[Path]:
    keep = []
    for p in sorted(out.rglob("*")):
        rel = p.relative_to(out)
        if set(rel.parts) & _SKIP_DIRS or p.is_symlink() or not p.is_file():
            continue
        if p.name.endswith(".tmp"):  # a checkpoint being written; its last whole one is kept
            continue
        keep.append(p)
    return keep


def _state(files: list[Path]) -> list[tuple]:
    out = []
    for p in files:
        try:
            st = p.stat()
            out.append((p, st.st_size, st.st_mtime_ns, st.st_ino))
        except FileNotFoundError:
            out.append((p, None))
    return out


def save_progress(study, out: str | Path, dest: str | Path | None = None) -> tuple[Path, int]:
    """Pack `out` into `dest` (default: beside the study file); returns (path, files)."""
    out = Path(out)
    if not (out / "STAMP.json").exists():
        raise ProgressError(f"{out} is not a study's run directory (no STAMP.json)")
    dest = Path(dest) if dest else pack_path(study)
    # A run may still be going: its files change only by appends and atomic replaces, so a
    # pack during which no file changed is a state the run was in. Otherwise pack again.
    tmp = dest.with_name(dest.name + ".tmp")
    for _attempt in range(5):
        files = _files(out)
        before = _state(files)
        try:
            _pack(study, out, tmp, files)
        except OSError:  # a file replaced or gone under us: a change, as below
            continue
        if _state(files) == before and _files(out) == files:
            tmp.replace(dest)  # the earlier pack stands until this one is whole
            return dest, len(files)
    tmp.unlink(missing_ok=True)
    raise ProgressError(f"{out} kept changing while it was packed: stop or pause the run first")


def _pack(study, out: Path, tmp: Path, files: list[Path]) -> None:
    total = sum(p.stat().st_size for p in files)
    if total > MAX_BYTES or len(files) > MAX_MEMBERS:
        raise ProgressError(
            f"{out}: {len(files)} files, {total / 2**20:.0f} MB: over what a pack may hold "
            f"({MAX_MEMBERS} files, {MAX_BYTES // 2**20} MB)"
        )
    manifest = {
        "study": study.name,
        "study_sha256": study.sha256,
        "saved": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "files": len(files),
        "bytes": total,
    }
    tmp.parent.mkdir(parents=True, exist_ok=True)
    # sorted members, no owners, gzip mtime 0: only what changed in the run changes the pack
    with (
        open(tmp, "wb") as raw,
        gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as gz,
        tarfile.open(fileobj=gz, mode="w", format=tarfile.PAX_FORMAT) as tar,
    ):
        data = (json.dumps(manifest, indent=1) + "\n").encode()
        info = tarfile.TarInfo(MANIFEST)
        info.size = len(data)
        tar.addfile(info, io.BytesIO(data))
        for p in files:
            info = tar.gettarinfo(str(p), arcname=str(p.relative_to(out)))
            info.uid = info.gid = 0
            info.uname = info.gname = ""
            with p.open("rb") as f:
                tar.addfile(info, f)


def restore_progress(study, out: str | Path, src: str | Path | None = None) -> dict | None:
    """Unpack the study's saved progress into `out` when `out` holds no run yet; returns the
    pack's manifest, or None when there is nothing to restore."""
    out = Path(out)
    src = Path(src) if src else pack_path(study)
    if not src.exists() or (out / "STAMP.json").exists():
        return None
    try:
        with tarfile.open(src, mode="r:gz") as tar:
            members = tar.getmembers()
            if len(members) > MAX_MEMBERS + 1:
                raise ProgressError(f"{src}: {len(members)} members, over {MAX_MEMBERS}")
            if sum(m.size for m in members) > MAX_BYTES:
                raise ProgressError(f"{src}: over {MAX_BYTES // 2**20} MB unpacked")
            bad = [m.name for m in members if not (m.isfile() or m.isdir())]
            if bad:
                raise ProgressError(f"{src}: members that are not plain files: {bad[:3]}")
            manifest = _manifest(tar)
            if manifest is None:
                raise ProgressError(f"{src}: no {MANIFEST}: not a study's saved progress")
            if manifest.get("study") != study.name:
                raise ProgressError(
                    f"{src} is study {manifest.get('study')!r}'s progress, not {study.name!r}'s"
                )
            files = [m for m in members if m.name != MANIFEST]
            for m in files:  # every member vetted before the first is written
                tarfile.data_filter(m, str(out.resolve()))
            out.mkdir(parents=True, exist_ok=True)
            tar.extractall(out, members=files, filter="data")
    except (tarfile.TarError, OSError, EOFError, json.JSONDecodeError) as e:
        raise ProgressError(f"{src}: cannot restore it: {e}") from None
    return manifest


def read_manifest(src: str | Path) -> dict | None:
    """A pack's manifest (what it holds, when it was saved), or None if it is not one."""
    try:
        with tarfile.open(src, mode="r:gz") as tar:
            return _manifest(tar)
    except (tarfile.TarError, OSError, EOFError, json.JSONDecodeError):
        return None


def _manifest(tar: tarfile.TarFile) -> dict | None:
    """The manifest member of an open pack (bounded read), or None if it has none."""
    if MANIFEST not in tar.getnames():
        return None
    head = tar.extractfile(MANIFEST)
    manifest = json.loads(head.read(1 << 16)) if head else None
    return manifest if isinstance(manifest, dict) else None
