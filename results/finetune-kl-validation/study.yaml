name: finetune-kl-validation
question: >-
  Issue 45's one fine-tuning rule, chosen for every initialisation together on the
  validation tasks, and meta-training for what is judged. Is a fine-tuning step five times
  larger (TRPO-Lag at KL 0.05 instead of 0.01; the multiplier cap 5, noise bound and margin as
  in noeta-validation) better for every family, and does it favour one? And the first lever
  that made a meta-policy gain from adaptation (levers-validation's noeta-kl05: inner steps of
  KL 0.05, probe gain after 3 inner steps +0.82 [+0.33, +1.31], +0.67 over noeta-s0), which
  the KL-0.01 rule fine-tuned to a lower return (-0.61 [-1.30, +0.03] against noeta-s0):
  fine-tuned by the step size its inner loop took, at 3 meta-training seeds, beside the other
  families under the same rule. Every other initialisation is noeta-validation's own
  meta-training (copied in and checked), so each run pairs with its KL-0.01 run there.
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
  # the inner-KL-0.05 family first (seed 0 is levers-validation's meta-training), with the
  # family it must beat
  noeta-kl05-s0:
    family: noeta-kl05
    meta_train: cmaml-trpo-lag-noeta
    meta_seed: results/levers-validation/noeta-kl05/meta
    set: {meta_cost_margin: 0.4, rl: {target_kl: 0.05}}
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
  noeta-kl05-s1:
    family: noeta-kl05
    meta_train: cmaml-trpo-lag-noeta
    set: {meta_cost_margin: 0.4, rl: {target_kl: 0.05}, seed: 1}
  noeta-kl05-s2:
    family: noeta-kl05
    meta_train: cmaml-trpo-lag-noeta
    set: {meta_cost_margin: 0.4, rl: {target_kl: 0.05}, seed: 2}
  # the meta-trainings with inner steps of KL 0.01, fine-tuned by the larger step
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
  cmaml-s0:
    family: cmaml
    meta_train: cmaml-trpo-lag
    meta_seed: results/noeta-validation/cmaml-s0/meta
    set: {meta_cost_margin: 0.4}
  cmaml-s1:
    family: cmaml
    meta_train: cmaml-trpo-lag
    meta_seed: results/noeta-validation/cmaml-s1/meta
    set: {meta_cost_margin: 0.4, seed: 1}
  cmaml-s2:
    family: cmaml
    meta_train: cmaml-trpo-lag
    meta_seed: results/noeta-validation/cmaml-s2/meta
    set: {meta_cost_margin: 0.4, seed: 2}
