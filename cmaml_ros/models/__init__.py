"""The shipped models (safetensors + JSON, each with PROVENANCE.json and the sha256 of its
weights, and an Ed25519 signature by the release key, both checked by tests)."""

from pathlib import Path

# The frozen protocol's C-MAML-TRPO-Lag meta-initialisation (results/protocol-test).
SHIPPED = Path(__file__).parent / "cmaml-trpo-lag-protocol"
# The public key that signs the shipped models (a trusted-keys file of one line).
RELEASE_KEYS = Path(__file__).parent / "release.pub"
