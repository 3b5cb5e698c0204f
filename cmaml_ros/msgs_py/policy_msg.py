"""Policy parameters <-> std_msgs/UInt8MultiArray (safetensors bytes, versioned, hashed).

Layout of `data`: b"CMAMLPOL" | 4-byte big-endian header length | JSON header | safetensors
bytes. The header holds the format version, the observation and action sizes, the network
sizes, an update counter and the SHA-256 of the safetensors bytes. A receiver checks all of
it, and that every tensor fits its policy and is finite, before it swaps anything in;
safetensors never unpickles.

Signed messages (version 2, `encode(..., signer=KEY)`) add the learner's run id, the time
they were issued, the signer's key id and an Ed25519 signature over the header (which holds
the parameters' SHA-256, so the signature covers them; `cmaml_ros/signing.py`). A
`PolicyGuard` with trusted keys refuses unsigned, wrongly signed and replayed messages: one
of the same run whose update is not newer than the last accepted, or of another run issued
before it.
"""

from __future__ import annotations

import hashlib
import json
import struct
import time
import uuid

import torch
from safetensors import SafetensorError
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save
from std_msgs.msg import UInt8MultiArray

from cmaml_ros.rl.nets import GaussianPolicy
from cmaml_ros.signing import SignatureError, sign_header, verify_header

MAGIC = b"CMAMLPOL"
VERSION = 1  # unsigned
SIGNED_VERSION = 2
RUN_ID = uuid.uuid4().hex  # this process's run: signed messages carry it
MAX_BYTES = 16 * 1024 * 1024  # refuse anything larger than any policy we make


class PolicyMessageError(ValueError):
    """A policy message that must not be loaded (the old policy is kept)."""


def encode(policy: GaussianPolicy, update: int = 0, signer=None) -> UInt8MultiArray:
    """signer: an Ed25519 private key (signing.load_signing_key) to sign the message with."""
    tensors = {k: v.detach().contiguous().clone() for k, v in policy.state_dict().items()}
    blob = st_save(tensors)
    fields = {
        "version": VERSION,
        "obs_dim": policy.obs_dim,
        "act_dim": policy.act_dim,
        "hidden": list(policy.hidden),
        "update": int(update),
        "sha256": hashlib.sha256(blob).hexdigest(),
    }
    if signer is not None:
        fields.update(version=SIGNED_VERSION, run_id=RUN_ID, issued_ns=time.time_ns())
        fields = sign_header(signer, fields)
    header = json.dumps(fields).encode()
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
    if not isinstance(header, dict) or header.get("version") not in (VERSION, SIGNED_VERSION):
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


class PolicyGuard:
    """Which policy messages a deployer may load. Without trusted keys, any valid one (the
    behaviour before signing); with them, only signed by a trusted key and newer than the
    last accepted (by run id and update, or by issue time across runs)."""

    def __init__(self, trusted: dict | None = None):
        self.trusted = trusted
        self.last: dict | None = None  # run_id, update, issued_ns of the last accepted
        self.refused = 0  # messages load_into refused with this guard, for any reason

    def check(self, header: dict) -> None:
        if self.trusted is None:
            return

        try:
            verify_header(self.trusted, header)
        except SignatureError as e:
            raise PolicyMessageError(f"refused: {e}") from None
        run, update, issued = header.get("run_id"), header.get("update"), header.get("issued_ns")
        if not isinstance(run, str) or not isinstance(update, int) or not isinstance(issued, int):
            raise PolicyMessageError("refused: a signed header without run_id, update, issued_ns")
        last = self.last
        if last is not None:
            if run == last["run_id"] and update <= last["update"]:
                raise PolicyMessageError(
                    f"refused: replayed (update {update} of run {run[:8]}, not newer than the "
                    f"accepted {last['update']})"
                )
            if run != last["run_id"] and issued <= last["issued_ns"]:
                raise PolicyMessageError(
                    f"refused: replayed (run {run[:8]} issued before the accepted policy)"
                )

    def accept(self, header: dict) -> None:
        if self.trusted is not None:
            self.last = {k: header[k] for k in ("run_id", "update", "issued_ns")}


def load_into(
    policy: GaussianPolicy, msg: UInt8MultiArray, guard: PolicyGuard | None = None
) -> dict:
    """Validate and load a policy message into `policy`; on any problem raise and keep it.
    guard: which messages may be loaded at all (signatures, replays); it counts every message
    refused, whatever the reason (corrupt, for another size, unsigned, replayed, ...)."""
    try:
        header, state = _validated(policy, msg, guard)
    except PolicyMessageError:
        if guard is not None:
            guard.refused += 1
        raise
    policy.load_state_dict(state)
    if guard is not None:
        guard.accept(header)
    return header


def _validated(policy: GaussianPolicy, msg: UInt8MultiArray, guard: PolicyGuard | None):
    """(header, state) of a message `policy` may load; PolicyMessageError otherwise."""
    header, state = decode(msg, policy.obs_dim, policy.act_dim)
    if guard is not None:
        guard.check(header)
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
    return header, state
