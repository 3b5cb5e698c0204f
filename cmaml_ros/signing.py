"""Ed25519 signatures for what moves the robot: policy messages (and checkpoints to ship).

The DDS domain authenticates nobody (docs/trust.md), so a deployer must be able to tell a
policy its operator's learner published from one a stranger did. A learner holding a private
key signs each policy message's header (which carries the SHA-256 of the parameters, so the
signature covers them); a deployer given a file of trusted public keys loads only what one of
them signed. The keys and signatures are the `cryptography` library's; only the file formats
are ours:

- private key: PEM (PKCS#8, unencrypted), written with mode 0600;
- public keys: a text file, one key a line, `ed25519 <base64 of the 32 raw bytes> [comment]`;
  `#` starts a comment. A key's id is the first 16 hex digits of the SHA-256 of its raw bytes.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from cmaml_ros.files import TooLarge, read_bounded

MAX_KEY_FILE_BYTES = 1 << 16


class SignatureError(ValueError):
    """A key file that cannot be used, or a signature that does not verify."""


def _raw(pub: Ed25519PublicKey) -> bytes:
    return pub.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def key_id(pub: Ed25519PublicKey) -> str:
    return hashlib.sha256(_raw(pub)).hexdigest()[:16]


def new_keypair(base: str | Path, comment: str = "") -> tuple[Path, Path]:
    """BASE.key (private, 0600) and BASE.pub (one trusted-keys line); refuses to overwrite."""
    base = Path(base)
    key_path, pub_path = base.with_suffix(".key"), base.with_suffix(".pub")
    for p in (key_path, pub_path):
        if p.exists():
            raise SignatureError(f"{p} exists; refusing to overwrite a key")
    key = Ed25519PrivateKey.generate()
    pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    base.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    pub = key.public_key()
    line = f"ed25519 {base64.b64encode(_raw(pub)).decode()} {comment or key_id(pub)}\n"
    pub_path.write_text(line)
    return key_path, pub_path


def _read_small(path: str | Path, what: str) -> bytes:
    path = Path(path)
    if not path.is_file():
        raise SignatureError(f"{what} {path} does not exist")
    try:
        return read_bounded(path, MAX_KEY_FILE_BYTES, what)
    except (TooLarge, OSError) as e:
        raise SignatureError(str(e)) from None


def load_signing_key(path: str | Path) -> Ed25519PrivateKey:
    data = _read_small(path, "signing key")
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError) as e:
        raise SignatureError(f"{path} is not an unencrypted PEM private key: {e}") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise SignatureError(f"{path} is not an Ed25519 key")
    return key


def load_trusted(path: str | Path) -> dict[str, Ed25519PublicKey]:
    """key id -> public key, from a trusted-keys file (errors name the line)."""
    text = _read_small(path, "trusted keys file").decode("utf-8", errors="replace")
    keys: dict[str, Ed25519PublicKey] = {}
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2 or parts[0] != "ed25519":
            raise SignatureError(f"{path}:{n}: expected 'ed25519 <base64 key> [comment]'")
        try:
            raw = base64.b64decode(parts[1], validate=True)
            pub = Ed25519PublicKey.from_public_bytes(raw)
        except (ValueError, TypeError):
            raise SignatureError(f"{path}:{n}: not a base64 Ed25519 public key") from None
        keys[key_id(pub)] = pub
    if not keys:
        raise SignatureError(f"{path}: no keys")
    return keys


def canonical(header: dict) -> bytes:
    """The signed bytes: the header without its signature, as sorted, compact JSON."""
    body = {k: v for k, v in header.items() if k != "signature"}
    return json.dumps(body, sort_keys=True, separators=(",", ":")).encode()


def sign_header(key: Ed25519PrivateKey, header: dict) -> dict:
    signed = {**header, "key_id": key_id(key.public_key())}
    signed["signature"] = base64.b64encode(key.sign(canonical(signed))).decode()
    return signed


def verify_header(trusted: dict[str, Ed25519PublicKey], header: dict) -> str:
    """The signer's key id, or SignatureError with the reason."""
    sig, kid = header.get("signature"), header.get("key_id")
    if not isinstance(sig, str) or not isinstance(kid, str):
        raise SignatureError("unsigned")
    pub = trusted.get(kid)
    if pub is None:
        raise SignatureError(f"signed by key {kid[:16]!r}, which is not trusted")
    try:
        pub.verify(base64.b64decode(sig, validate=True), canonical(header))
    except (InvalidSignature, ValueError):
        raise SignatureError(f"the signature does not verify for key {kid}") from None
    return kid
