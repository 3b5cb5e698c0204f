"""Signed policies: only what a trusted key signed loads, never an older one, never a changed one."""

import json
import struct

import pytest

from cmaml_ros.msgs_py.policy_msg import (
    MAGIC,
    PolicyGuard,
    PolicyMessageError,
    encode,
    load_into,
)
from cmaml_ros.rl.nets import GaussianPolicy
from cmaml_ros.signing import (
    SignatureError,
    load_signing_key,
    load_trusted,
    new_keypair,
)


@pytest.fixture
def keys(tmp_path):
    ours = new_keypair(tmp_path / "learner")
    theirs = new_keypair(tmp_path / "stranger")
    return load_signing_key(ours[0]), load_trusted(ours[1]), load_signing_key(theirs[0])


def _policy(seed=0):
    import torch

    torch.manual_seed(seed)
    return GaussianPolicy(60, 2)


def _header(msg):
    data = bytes(msg.data)
    (n,) = struct.unpack(">I", data[len(MAGIC) : len(MAGIC) + 4])
    return n, json.loads(data[len(MAGIC) + 4 : len(MAGIC) + 4 + n])


def test_a_trusted_signature_loads_and_the_key_file_is_private(keys, tmp_path):
    key, trusted, _ = keys
    assert (tmp_path / "learner.key").stat().st_mode & 0o777 == 0o600
    guard = PolicyGuard(trusted)
    header = load_into(_policy(1), encode(_policy(0), 3, signer=key), guard)
    assert header["update"] == 3 and header["version"] == 2 and guard.refused == 0


def test_unsigned_forged_replayed_and_bit_flipped_policies_are_refused(keys):
    key, trusted, stranger = keys
    guard = PolicyGuard(trusted)
    target = _policy(1)
    load_into(target, encode(_policy(0), 5, signer=key), guard)  # the last accepted
    cases = {
        "unsigned": encode(_policy(2), 6),
        "forged": encode(_policy(2), 6, signer=stranger),
        "replayed": encode(_policy(2), 5, signer=key),
    }
    flipped = encode(_policy(2), 7, signer=key)  # a bit of the parameters changed in transit
    data = bytearray(flipped.data)
    data[-10] ^= 0x01
    flipped.data = bytes(data)
    cases["bit-flipped"] = flipped
    edited = encode(_policy(2), 8, signer=key)  # the header edited: update 8 -> 9
    n, h = _header(edited)
    h["update"] = 9
    new = json.dumps(h).encode()
    blob = bytes(edited.data)[len(MAGIC) + 4 + n :]
    edited.data = MAGIC + struct.pack(">I", len(new)) + new + blob
    cases["header edited"] = edited
    before = {k: v.clone() for k, v in target.state_dict().items()}
    reasons = {}
    for name, msg in cases.items():
        with pytest.raises(PolicyMessageError) as e:
            load_into(target, msg, guard)
        reasons[name] = str(e.value)
    assert "unsigned" in reasons["unsigned"]
    assert "not trusted" in reasons["forged"]
    assert "replayed" in reasons["replayed"]
    assert "SHA-256 mismatch" in reasons["bit-flipped"]
    assert "does not verify" in reasons["header edited"]
    assert guard.refused == 4  # the bit flip fails before the guard: corrupt, not refused
    assert all((target.state_dict()[k] == v).all() for k, v in before.items())  # kept
    load_into(target, encode(_policy(3), 6, signer=key), guard)  # a newer one still loads


def test_without_trusted_keys_any_valid_policy_loads_as_before():
    guard = PolicyGuard(None)
    load_into(_policy(1), encode(_policy(0), 1), guard)
    load_into(_policy(1), encode(_policy(0), 0), guard)  # no order is kept either
    assert guard.refused == 0


def test_bad_key_files_are_clean_errors(tmp_path):
    (tmp_path / "trusted").write_text("ed25519 not-base64!\n")
    with pytest.raises(SignatureError, match="trusted:1: not a base64 Ed25519 public key"):
        load_trusted(tmp_path / "trusted")
    (tmp_path / "empty").write_text("# nobody\n")
    with pytest.raises(SignatureError, match="no keys"):
        load_trusted(tmp_path / "empty")
    (tmp_path / "k.key").write_text("not a key")
    with pytest.raises(SignatureError, match="not an unencrypted PEM private key"):
        load_signing_key(tmp_path / "k.key")
    new_keypair(tmp_path / "a")
    with pytest.raises(SignatureError, match="refusing to overwrite"):
        new_keypair(tmp_path / "a")
