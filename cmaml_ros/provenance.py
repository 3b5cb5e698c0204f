"""What made a result: the machine, its torch CPU kernels, the code's commit, file hashes.

Runs are bitwise reproducible on one machine (across worker counts and resumes: tested), but
torch picks its CPU kernels by instruction set at start (`torch.backends.cpu
.get_cpu_capability()`, overridable with the ATEN_CPU_CAPABILITY environment variable), and
the contact dynamics amplify a last-bit difference within a few hundred steps. So every run
records the machine and the capability it ran with, and `docs/reproducibility.md` says which
results can be compared bit for bit and which only in distribution.
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess
from pathlib import Path

import numpy as np


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> dict:
    """The facts a bitwise comparison of two runs depends on."""
    # MuJoCo loads only when this runs (the module imports without it)
    import mujoco

    # torch loads only when this runs (the module imports without it)
    import torch

    return {
        "cpu": cpu_model(),
        "cpus": os.cpu_count(),
        "arch": platform.machine(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "aten_cpu_capability_env": os.environ.get("ATEN_CPU_CAPABILITY"),
        # MKL (torch's BLAS here) picks its kernels by CPU unless a branch is pinned: on one
        # machine MKL_CBWR=AVX2 and the default give different runs (docs/reproducibility.md).
        "mkl_cbwr_env": os.environ.get("MKL_CBWR"),
        "numpy_disabled_cpu_features_env": os.environ.get("NPY_DISABLE_CPU_FEATURES"),
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
    }


def git_commit(path: str | Path | None = None) -> str | None:
    """The commit of the checkout holding `path` (default: this package), with "+dirty" when
    tracked files differ from it; None outside a git checkout."""
    where = Path(path) if path is not None else Path(__file__).parent
    try:
        head = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "")


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def stamp() -> dict:
    """The block every run's config.json carries: commit and machine."""
    return {"commit": git_commit(), "machine": machine()}
