name: finetune-kl-validation
question: >-
  Issue 45's one fine-tuning rule, chosen for every initialisation together on the
  validation tasks: is a fine-tuning step five times larger (TRPO-Lag at KL 0.05 instead of
  0.01; the multiplier cap 5, noise bound and margin as in noeta-validation) better for every
  family, and does it favour one? The initialisations are noeta-validation's meta-trainings
  (copied in and checked), so each pairs with its run under the KL-0.01 rule there.
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_lambda: carry
  finetune_rl: {log_std_max: -1.0, lambda_max: 5.0, target_kl: 0.05}
tasks: validation
steps: 20
seeds: 1
cost_limit: 5.0
workers: 2
inits:
  noeta-s0:
    family: noeta
    meta_train: cmaml-trpo-lag-noeta
    meta_seed: results/noeta-validation/noeta-s0/meta
    set: {meta_cost_margin: 0.4}
  noeta-s1:
    family: noeta
    meta_train: cmaml-trpo-lag-noeta
    meta_seed: results/noeta-validation/noeta-s1/meta
    set: {meta_cost_margin: 0.4, seed: 1}
  noeta-s2:
    family: noeta
    meta_train: cmaml-trpo-lag-noeta
    meta_seed: results/noeta-validation/noeta-s2/meta
    set: {meta_cost_margin: 0.4, seed: 2}
  pretrain-s0:
    family: pretrain
    meta_train: pretrain-trpo-lag
    meta_seed: results/noeta-validation/pretrain-s0/meta
  pretrain-s1:
    family: pretrain
    meta_train: pretrain-trpo-lag
    meta_seed: results/noeta-validation/pretrain-s1/meta
    set: {seed: 1}
  pretrain-s2:
    family: pretrain
    meta_train: pretrain-trpo-lag
    meta_seed: results/noeta-validation/pretrain-s2/meta
    set: {seed: 2}
  cmaml-s0:
    family: cmaml
    meta_train: cmaml-trpo-lag
    meta_seed: results/noeta-validation/cmaml-s0/meta
    set: {meta_cost_margin: 0.4}
