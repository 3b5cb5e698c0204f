"""Learning: single-task safe RL, meta-training, the fine-tuning protocol, the adaptability
probe, offline critics, evaluation, studies and plots: a verb per file, each with its
`register(sub)`, registered here in the order `cmaml-ros --help` lists them.

Each verb imports what it uses when it runs (imports inside the functions, on purpose): a
tool call or `--version` must not pay for torch, MuJoCo or rclpy it does not need."""

from __future__ import annotations

from cmaml_ros.cli.learn import (
    config,
    eval,
    experiment,
    finetune,
    meta_train,
    plot,
    probe,
    train,
    train_critic,
)

VERBS = (
    train,
    meta_train,
    finetune,
    probe,
    train_critic,
    eval,
    experiment,
    plot,
    config,
)


def register(sub) -> None:
    for verb in VERBS:
        verb.register(sub)
