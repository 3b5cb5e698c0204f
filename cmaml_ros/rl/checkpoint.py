"""Checkpoints: tensors in safetensors, everything else in JSON. Loading never unpickles.

A checkpoint is two files side by side, `NAME.safetensors` and `NAME.json`, written to
temporary names and renamed into place (a crash never leaves half a checkpoint). Nested
state (module and optimiser state dicts) is flattened: every tensor goes to safetensors
under its path, and the JSON holds `{"$tensor": path}` in its place.

A signed checkpoint has a third file, `NAME.sig`: the SHA-256 of both files, signed with an
Ed25519 key (`cmaml_ros.signing`). `load(base, trusted=keys)` reads each file once (bounded),
checks the signature over the very bytes it then parses, and refuses an unsigned, untrusted
or altered checkpoint with the reason.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load as load_bytes
from safetensors.torch import save_file

from cmaml_ros.files import TooLarge, read_bounded
from cmaml_ros.signing import SignatureError, sign_header, verify_header

FORMAT = "cmaml-ros-agent"
VERSION = 1
SIG_FORMAT = "cmaml-ros-checkpoint-signature"
# An agent here is ~1 MB with its optimiser state; the bound only stops a file that is not one
# from being read whole into memory.
MAX_BYTES = 1 << 28


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupt, foreign or made for another setup."""


def _flatten(obj: Any, path: str, tensors: dict[str, torch.Tensor]) -> Any:
    if isinstance(obj, torch.Tensor):
        tensors[path] = obj.detach().cpu().contiguous().clone()
        return {"$tensor": path}
    if isinstance(obj, dict):
        return {str(k): _flatten(v, f"{path}.{k}", tensors) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_flatten(v, f"{path}.{i}", tensors) for i, v in enumerate(obj)]
    if isinstance(obj, float) and not math.isfinite(obj):
        return {"$float": repr(obj)}
    return obj


def _unflatten(obj: Any, tensors: dict[str, torch.Tensor]) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {"$tensor"}:
            key = obj["$tensor"]
            if key not in tensors:
                raise CheckpointError(
                    f"checkpoint JSON refers to a tensor {key!r} that is not stored"
                )
            return tensors[key]
        if set(obj) == {"$float"}:
            return float(obj["$float"])
        return {k: _unflatten(v, tensors) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_unflatten(v, tensors) for v in obj]
    return obj


def _stem(base: str | Path) -> Path:
    base = Path(base)
    return base.with_suffix("") if base.suffix in (".json", ".safetensors", ".sig") else base


def paths(base: str | Path) -> tuple[Path, Path]:
    stem = _stem(base)
    return stem.with_suffix(".safetensors"), stem.with_suffix(".json")


def sig_path(base: str | Path) -> Path:
    return _stem(base).with_suffix(".sig")


def _digests(st_bytes: bytes, js_bytes: bytes, st_path: Path, js_path: Path) -> dict:
    return {
        st_path.name: hashlib.sha256(st_bytes).hexdigest(),
        js_path.name: hashlib.sha256(js_bytes).hexdigest(),
    }


def _read(path: Path) -> bytes:
    if not path.is_file():
        raise CheckpointError(f"checkpoint file {path} does not exist")
    try:
        return read_bounded(path, MAX_BYTES, "checkpoint file")
    except (TooLarge, OSError) as e:
        raise CheckpointError(str(e)) from None


def sign(base: str | Path, key) -> Path:
    """Sign the checkpoint at `base` with an Ed25519 private key: writes NAME.sig. Only a
    checkpoint that loads is signed, and the signature covers the very bytes that were read
    and parsed (each file is read once: a file replaced meanwhile cannot be signed unseen)."""
    st_path, js_path = paths(base)
    st, js = _read(st_path), _read(js_path)
    _parse(base, st, js)
    header = {"format": SIG_FORMAT, "version": 1, "sha256": _digests(st, js, st_path, js_path)}
    out = sig_path(base)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(sign_header(key, header), indent=1, sort_keys=True) + "\n")
    os.replace(tmp, out)
    return out


def _verify(base: str | Path, trusted: dict, st: bytes, js: bytes) -> str:
    """The signer's key id, or CheckpointError saying why the checkpoint is not trusted."""
    st_path, js_path = paths(base)
    path = sig_path(base)
    if not path.is_file():
        raise CheckpointError(f"{_stem(base)} is unsigned (no {path.name}) and keys are trusted")
    try:
        header = json.loads(_read(path))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path} is not a signature file: {e}") from None
    if not isinstance(header, dict) or header.get("format") != SIG_FORMAT:
        raise CheckpointError(f"{path} is not a cmaml-ros checkpoint signature")
    try:
        kid = verify_header(trusted, header)
    except SignatureError as e:
        raise CheckpointError(f"{path}: {e}") from None
    if header.get("sha256") != _digests(st, js, st_path, js_path):
        raise CheckpointError(f"{_stem(base)} was altered after it was signed (SHA-256 mismatch)")
    return kid


def save(base: str | Path, state: dict, signer=None) -> Path:
    """Write `state` (nested dicts/lists of tensors and JSON values) as a checkpoint, signed
    with `signer` (an Ed25519 private key) when one is given."""
    st_path, js_path = paths(base)
    st_path.parent.mkdir(parents=True, exist_ok=True)
    tensors: dict[str, torch.Tensor] = {}
    meta = {"format": FORMAT, "version": VERSION, "state": _flatten(state, "s", tensors)}
    tmp_st, tmp_js = (
        st_path.with_name(st_path.name + ".tmp"),
        js_path.with_name(js_path.name + ".tmp"),
    )
    save_file(tensors, str(tmp_st))
    tmp_js.write_text(json.dumps(meta, indent=1))
    sig_path(base).unlink(missing_ok=True)  # an older signature would not match the new files
    os.replace(tmp_st, st_path)
    os.replace(tmp_js, js_path)
    if signer is not None:
        sign(base, signer)
    return js_path


def load(base: str | Path, trusted: dict | None = None) -> dict:
    """Read a checkpoint written by `save`; raise CheckpointError with the reason if it is bad.
    With `trusted` (key id -> Ed25519 public key, signing.load_trusted), only a checkpoint
    one of those keys signed loads."""
    st_path, js_path = paths(base)
    js_bytes, st_bytes = _read(js_path), _read(st_path)
    if trusted is not None:
        _verify(base, trusted, st_bytes, js_bytes)
    return _parse(base, st_bytes, js_bytes)


def _parse(base: str | Path, st_bytes: bytes, js_bytes: bytes) -> dict:
    st_path, js_path = paths(base)
    try:
        meta = json.loads(js_bytes)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{js_path} is not a valid checkpoint JSON: {e}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(
            f"{js_path} is not a cmaml-ros checkpoint (format {meta.get('format') if isinstance(meta, dict) else None!r})"
        )
    if meta.get("version") != VERSION:
        raise CheckpointError(
            f"{js_path} has checkpoint version {meta.get('version')}, this code reads {VERSION}"
        )
    try:
        tensors = load_bytes(st_bytes)
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{st_path} is corrupt or not a safetensors file: {e}") from None
    return _unflatten(meta["state"], tensors)
