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
    assert guard.refused == 5  # every one counted, the corrupt bit flip too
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


def test_a_signed_checkpoint_loads_only_for_its_key_and_only_unaltered(keys, tmp_path):
    import torch

    from cmaml_ros.rl import checkpoint

    ours, trusted, stranger = keys
    state = {"agent": {"w": torch.arange(6.0)}, "algo": "x"}
    checkpoint.save(tmp_path / "init", state)
    with pytest.raises(checkpoint.CheckpointError, match="unsigned"):
        checkpoint.load(tmp_path / "init", trusted=trusted)
    assert torch.equal(checkpoint.load(tmp_path / "init")["agent"]["w"], torch.arange(6.0))
    checkpoint.sign(tmp_path / "init", ours)
    assert torch.equal(
        checkpoint.load(tmp_path / "init.json", trusted=trusted)["agent"]["w"], torch.arange(6.0)
    )
    # Another key's signature over the same files.
    checkpoint.save(tmp_path / "theirs", state, signer=stranger)
    with pytest.raises(checkpoint.CheckpointError, match="not trusted"):
        checkpoint.load(tmp_path / "theirs", trusted=trusted)
    # One bit of the weights, or of the JSON, changed after signing.
    for name in ("init.safetensors", "init.json"):
        checkpoint.save(tmp_path / "init", state, signer=ours)
        data = bytearray((tmp_path / name).read_bytes())
        data[-2] ^= 0x01
        (tmp_path / name).write_bytes(bytes(data))
        with pytest.raises(checkpoint.CheckpointError, match="altered after it was signed"):
            checkpoint.load(tmp_path / "init", trusted=trusted)
    # A signature whose header was edited (its digests swapped for the altered files').
    checkpoint.save(tmp_path / "init", state, signer=ours)
    sig = json.loads((tmp_path / "init.sig").read_text())
    sig["sha256"]["init.json"] = "0" * 64
    (tmp_path / "init.sig").write_text(json.dumps(sig))
    with pytest.raises(checkpoint.CheckpointError, match="does not verify"):
        checkpoint.load(tmp_path / "init", trusted=trusted)
    # Saving unsigned over a signed checkpoint drops the stale signature.
    checkpoint.save(tmp_path / "init", state)
    assert not (tmp_path / "init.sig").exists()
    (tmp_path / "init.sig").write_text("not json")
    with pytest.raises(checkpoint.CheckpointError, match="not a signature file"):
        checkpoint.load(tmp_path / "init", trusted=trusted)
    # What does not load is never signed.
    (tmp_path / "init.sig").unlink()
    (tmp_path / "init.safetensors").write_bytes(b"not weights")
    with pytest.raises(checkpoint.CheckpointError, match="corrupt"):
        checkpoint.sign(tmp_path / "init", ours)
    assert not (tmp_path / "init.sig").exists()


def test_the_shipped_model_is_signed_by_the_committed_release_key():
    from cmaml_ros.meta.finetune import load_init
    from cmaml_ros.models import RELEASE_KEYS, SHIPPED

    name, agent = load_init(str(SHIPPED), trusted=load_trusted(RELEASE_KEYS))
    assert agent is not None and name == "cmaml-trpo-lag"
    prov = json.loads((SHIPPED / "PROVENANCE.json").read_text())
    assert prov["signature"]["file"] == "init.sig"
    assert json.loads((SHIPPED / "init.sig").read_text())["sha256"] == {
        k: prov["sha256"][k] for k in ("init.safetensors", "init.json")
    }


def test_keys_sign_and_verify_from_the_command_line(tmp_path):
    import torch
    from clirun import cli as run_cli

    from cmaml_ros.rl import checkpoint

    key, pub = new_keypair(tmp_path / "k")
    run = tmp_path / "run"
    checkpoint.save(run / "init", {"agent": {"w": torch.ones(2)}})

    def cli(*a):  # in this process: exit codes and messages are main()'s (clirun.py)
        return run_cli("keys", *a)

    r = cli("verify", str(run), "--trusted", str(pub))
    assert r.returncode == 1 and "unsigned" in r.stderr, r.stderr
    r = cli("sign", str(run), "--key", str(key))
    assert r.returncode == 0 and "init.sig" in r.stdout, r.stderr
    r = cli("verify", str(run), "--trusted", str(pub))
    assert r.returncode == 0 and "unaltered" in r.stdout, r.stderr
    r = cli("sign", str(tmp_path / "nothing"), "--key", str(key))
    assert r.returncode == 2 and "does not exist" in r.stderr and "Traceback" not in r.stderr
