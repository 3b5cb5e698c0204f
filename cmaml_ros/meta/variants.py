"""The meta-learning algorithms by name (no torch: the CLI takes its choices from here)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Variant:
    inner_algo: str
    use_cost: bool  # cost term in the outer Lagrangian (lambda learnt)
    learn_eta: bool


VARIANTS = {
    "cmaml-trpo-lag": Variant("trpo-lag", True, True),
    "cmaml-cpo": Variant("cpo", True, True),
    "cmaml-trpo-lag-noeta": Variant("trpo-lag", True, False),
    "maml-trpo": Variant("trpo", False, False),
}
# Pretraining baselines (not meta-learners): one agent of this inner optimiser over the
# meta-train tasks, tasks mixed per epoch. CPO-pretrain is the CPO family's like-for-like one.
PRETRAIN = {"pretrain-trpo-lag": "trpo-lag", "pretrain-cpo": "cpo"}
META_ALGOS = (*VARIANTS, *PRETRAIN)
