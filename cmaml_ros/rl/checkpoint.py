"""Checkpoints: tensors in safetensors, everything else in JSON. Loading never unpickles.

A checkpoint is two files side by side, `NAME.safetensors` and `NAME.json`, written to
temporary names and renamed into place (a crash never leaves half a checkpoint). Nested
state (module and optimiser state dicts) is flattened: every tensor goes to safetensors
under its path, and the JSON holds `{"$tensor": path}` in its place.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

FORMAT = "cmaml-ros-agent"
VERSION = 1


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


def paths(base: str | Path) -> tuple[Path, Path]:
    base = Path(base)
    stem = base.with_suffix("") if base.suffix in (".json", ".safetensors") else base
    return stem.with_suffix(".safetensors"), stem.with_suffix(".json")


def save(base: str | Path, state: dict) -> Path:
    """Write `state` (nested dicts/lists of tensors and JSON values) as a checkpoint."""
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
    os.replace(tmp_st, st_path)
    os.replace(tmp_js, js_path)
    return js_path


def load(base: str | Path) -> dict:
    """Read a checkpoint written by `save`; raise CheckpointError with the reason if it is bad."""
    st_path, js_path = paths(base)
    for p in (js_path, st_path):
        if not p.is_file():
            raise CheckpointError(f"checkpoint file {p} does not exist")
    try:
        meta = json.loads(js_path.read_text())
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
        tensors = load_file(str(st_path))
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{st_path} is corrupt or not a safetensors file: {e}") from None
    return _unflatten(meta["state"], tensors)
