"""`cmaml-ros keys`: Ed25519 keys that sign policies and checkpoints.

Imports inside the functions, on purpose (cli/ros/__init__.py)."""

from __future__ import annotations

import sys

from cmaml_ros.cli.common import CliError


def cmd_keys_new(args) -> int:
    from cmaml_ros.signing import SignatureError, new_keypair

    try:
        key, pub = new_keypair(args.out, args.comment or "")
    except SignatureError as e:
        raise CliError(str(e)) from None
    print(
        f"wrote {key} (private: give it to the learner, signing_key:={key}; keep it secret)\n"
        f"wrote {pub} (public: add its line to the deployers' trusted_keys file)"
    )
    return 0


def cmd_keys_sign(args) -> int:
    from cmaml_ros.meta.finetune import init_base
    from cmaml_ros.rl import checkpoint
    from cmaml_ros.signing import SignatureError, load_signing_key

    base = init_base(args.checkpoint)
    try:
        key = load_signing_key(args.key)
        sig = checkpoint.sign(base, key)  # only what loads, its files read once
    except (SignatureError, checkpoint.CheckpointError) as e:
        raise CliError(str(e)) from None
    print(f"wrote {sig}")
    return 0


def cmd_keys_verify(args) -> int:
    from cmaml_ros.meta.finetune import init_base
    from cmaml_ros.rl import checkpoint
    from cmaml_ros.signing import SignatureError, load_trusted

    base = init_base(args.checkpoint)
    try:
        trusted = load_trusted(args.trusted)
        checkpoint.load(base, trusted=trusted)
    except SignatureError as e:
        raise CliError(str(e)) from None
    except checkpoint.CheckpointError as e:
        print(f"NOT trusted: {e}", file=sys.stderr)
        return 1
    print(f"{base}: signed by a trusted key, files unaltered")
    return 0


def register(sub) -> None:
    p = sub.add_parser("keys", help="Ed25519 keys that sign policies (docs/trust.md)")
    ksub = p.add_subparsers(dest="keys_command", required=True, metavar="ACTION")
    q = ksub.add_parser("new", help="make a key pair: OUT.key (private, 0600) and OUT.pub")
    q.add_argument("--out", required=True, help="the path without suffix, e.g. keys/learner")
    q.add_argument("--comment", help="a name for the public key's line")
    q.set_defaults(func=cmd_keys_new)
    q = ksub.add_parser("sign", help="sign a checkpoint (writes NAME.sig beside it)")
    q.add_argument("checkpoint", help="a run directory (its init) or a checkpoint NAME[.json]")
    q.add_argument("--key", required=True, help="the private key (cmaml-ros keys new)")
    q.set_defaults(func=cmd_keys_sign)
    q = ksub.add_parser(
        "verify", help="exit 0 if a checkpoint is signed by a trusted key and unaltered, else 1"
    )
    q.add_argument("checkpoint", help="a run directory (its init) or a checkpoint NAME[.json]")
    q.add_argument("--trusted", required=True, help="a trusted-keys file")
    q.set_defaults(func=cmd_keys_verify)
