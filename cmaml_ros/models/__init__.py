"""The shipped models (safetensors + JSON, each with PROVENANCE.json and the sha256 of its
weights, checked by a test)."""

from pathlib import Path

# The frozen protocol's C-MAML-TRPO-Lag meta-initialisation (results/protocol-test).
SHIPPED = Path(__file__).parent / "cmaml-trpo-lag-protocol"
