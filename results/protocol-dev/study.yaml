name: protocol-dev
question: >-
  The frozen protocol's initialisations on the development set: the 23 held-out env2 tasks
  that earlier rounds tuned on (about 20 configurations chosen there, docs/safety.md), 3
  seeds, K = 20, d = 5. Labelled as tuned on: it is set beside the test set's table
  (results/protocol-test) to show how far the tuned-on figures were from the fresh ones, and
  is no evidence of generalisation. Same study as protocol-test but for the tasks; the
  meta-trainings are the ones protocol-test used (protocol-validation's, seeded in and checked).
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_rl: {log_std_max: -1.0}
tasks: dev
steps: 20
seeds: 3
cost_limit: 5.0
workers: 2
inits:
  cmaml:  # protocol-validation's cmaml-m4: meta-training margin 0.4
    meta_train: cmaml-trpo-lag
    meta_seed: results/protocol-validation/cmaml-m4/meta
    set: {meta_cost_margin: 0.4}
  random: {}
  pretrain:  # protocol-validation's pretrain-cap5: its carried multiplier capped at 5
    meta_train: pretrain-trpo-lag
    meta_seed: results/protocol-validation/pretrain-reset/meta
    set: {finetune_rl: {log_std_max: -1.0, lambda_max: 5.0}}
  maml-trpo:
    meta_train: maml-trpo
    meta_seed: results/protocol-validation/maml-trpo/meta
