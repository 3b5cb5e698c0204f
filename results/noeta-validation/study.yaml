name: noeta-validation
question: >-
  Issue 45's decisive experiment, on the 19 validation tasks only: does C-MAML without eta
  (the meta cost critic's multiplier off; the inner loop, the meta lambda and the outer step
  as the shipped C-MAML's) start lower than a multi-task pretrained policy and gain no more
  from adaptation, as C-MAML with eta does? Three meta-training seeds per family (pretrain's
  and C-MAML's seed 0 are protocol-validation's runs with the same settings, copied in and
  checked; no-eta's seed 0 is paper-eta's run made again), every init fine-tuned by one rule: the carried multiplier capped at 5, the
  exploration noise bounded at log-std -1, the fine-tuning margin 0.4, K = 20, d = 5.
  Meta-training keeps each family's tuned recipe (C-MAML margin 0.4, pretrain 0).
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_lambda: carry
  finetune_rl: {log_std_max: -1.0, lambda_max: 5.0}
tasks: validation
steps: 20
seeds: 1
cost_limit: 5.0
workers: 2
inits:
  noeta-s0:  # paper-eta's cmaml-noeta again (its weights were not committed; its metrics were)
    family: noeta
    meta_train: cmaml-trpo-lag-noeta
    set: {meta_cost_margin: 0.4}
  pretrain-s0:  # protocol-validation's pretrain-reset (its pretraining: margin 0, seed 0)
    family: pretrain
    meta_train: pretrain-trpo-lag
    meta_seed: results/protocol-validation/pretrain-reset/meta
  noeta-s1:
    family: noeta
    meta_train: cmaml-trpo-lag-noeta
    set: {meta_cost_margin: 0.4, seed: 1}
  pretrain-s1:
    family: pretrain
    meta_train: pretrain-trpo-lag
    set: {seed: 1}
  noeta-s2:
    family: noeta
    meta_train: cmaml-trpo-lag-noeta
    set: {meta_cost_margin: 0.4, seed: 2}
  pretrain-s2:
    family: pretrain
    meta_train: pretrain-trpo-lag
    set: {seed: 2}
  cmaml-s0:  # protocol-validation's cmaml-m4 (the shipped C-MAML's settings, seed 0)
    family: cmaml
    meta_train: cmaml-trpo-lag
    meta_seed: results/protocol-validation/cmaml-m4/meta
    set: {meta_cost_margin: 0.4}
  cmaml-s1:
    family: cmaml
    meta_train: cmaml-trpo-lag
    set: {meta_cost_margin: 0.4, seed: 1}
  cmaml-s2:
    family: cmaml
    meta_train: cmaml-trpo-lag
    set: {meta_cost_margin: 0.4, seed: 2}
