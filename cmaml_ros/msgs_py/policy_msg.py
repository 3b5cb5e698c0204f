"""Policy parameters <-> std_msgs/UInt8MultiArray (safetensors bytes, versioned, hashed).

Layout of `data`: b"CMAMLPOL" | 4-byte big-endian header length | JSON header | safetensors
bytes. The header holds the format version, the observation and action sizes, the network
sizes, an update counter and the SHA-256 of the safetensors bytes. A receiver checks all of
it, and that every tensor fits its policy and is finite, before it swaps anything in;
safetensors never unpickles.
"""

from __future__ import annotations

import hashlib
import json
import struct

import torch
from safetensors import SafetensorError
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save
from std_msgs.msg import UInt8MultiArray

from cmaml_ros.rl.nets import GaussianPolicy

MAGIC = b"CMAMLPOL"
VERSION = 1
MAX_BYTES = 16 * 1024 * 1024  # refuse anything larger than any policy we make


class PolicyMessageError(ValueError):
    """A policy message that must not be loaded (the old policy is kept)."""


def encode(policy: GaussianPolicy, update: int = 0) -> UInt8MultiArray:
    tensors = {k: v.detach().contiguous().clone() for k, v in policy.state_dict().items()}
    blob = st_save(tensors)
    header = json.dumps(
        {
            "version": VERSION,
            "obs_dim": policy.obs_dim,
            "act_dim": policy.act_dim,
            "hidden": list(policy.hidden),
            "update": int(update),
            "sha256": hashlib.sha256(blob).hexdigest(),
        }
    ).encode()
    msg = UInt8MultiArray()
    msg.data = MAGIC + struct.pack(">I", len(header)) + header + blob
    return msg


def decode(msg: UInt8MultiArray, obs_dim: int, act_dim: int = 2) -> tuple[dict, dict]:
    """(header, state dict) of a policy message, validated; raises PolicyMessageError."""
    data = bytes(msg.data)
    if len(data) > MAX_BYTES:
        raise PolicyMessageError(f"policy message of {len(data)} bytes exceeds {MAX_BYTES}")
    if not data.startswith(MAGIC) or len(data) < len(MAGIC) + 4:
        raise PolicyMessageError("not a cmaml-ros policy message (bad magic)")
    (n,) = struct.unpack(">I", data[len(MAGIC) : len(MAGIC) + 4])
    start = len(MAGIC) + 4
    if n > 4096 or start + n > len(data):
        raise PolicyMessageError(f"bad header length {n}")
    try:
        header = json.loads(data[start : start + n])
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PolicyMessageError(f"unreadable header: {e}") from None
    if not isinstance(header, dict) or header.get("version") != VERSION:
        raise PolicyMessageError(
            f"unsupported policy message version {header.get('version') if isinstance(header, dict) else header!r}"
        )
    if header.get("obs_dim") != obs_dim or header.get("act_dim") != act_dim:
        raise PolicyMessageError(
            f"policy for obs/act size {header.get('obs_dim')}/{header.get('act_dim')}, this node needs {obs_dim}/{act_dim}"
        )
    blob = data[start + n :]
    if hashlib.sha256(blob).hexdigest() != header.get("sha256"):
        raise PolicyMessageError("SHA-256 mismatch: the parameters were corrupted in transit")
    try:
        state = st_load(blob)
    except (SafetensorError, ValueError) as e:
        raise PolicyMessageError(f"bad safetensors payload: {e}") from None
    for k, v in state.items():
        if v.is_floating_point() and not torch.all(torch.isfinite(v)):
            raise PolicyMessageError(f"tensor {k} has non-finite values")
    return header, state


def load_into(policy: GaussianPolicy, msg: UInt8MultiArray) -> dict:
    """Validate and load a policy message into `policy`; on any problem raise and keep it."""
    header, state = decode(msg, policy.obs_dim, policy.act_dim)
    if tuple(header.get("hidden", ())) != tuple(policy.hidden):
        raise PolicyMessageError(
            f"policy hidden sizes {header.get('hidden')} != {list(policy.hidden)}"
        )
    own = policy.state_dict()
    if set(state) != set(own):
        raise PolicyMessageError(f"tensor names differ: {sorted(set(state) ^ set(own))[:4]}")
    for k, v in state.items():
        if v.shape != own[k].shape or v.dtype != own[k].dtype:
            raise PolicyMessageError(
                f"tensor {k}: {v.dtype}{tuple(v.shape)} != {own[k].dtype}{tuple(own[k].shape)}"
            )
    policy.load_state_dict(state)
    return header
