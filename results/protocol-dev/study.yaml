name: protocol-dev
question: >-
  The shipped (gated) protocol on the development set: the 23 held-out env2 tasks that
  earlier rounds tuned on (about 20 configurations chosen there, docs/safety.md), 3 seeds,
  K = 20, d = 5. Labelled as tuned on: it is set beside the second test set's table
  (results/protocol-test-gate) to show how far the tuned-on figures are from the fresh ones,
  and is no evidence of generalisation. The same study as protocol-test-gate but for the
  tasks: the same four initialisations (the shipped C-MAML; the others protocol-validation's
  meta-trainings, seeded in and checked), the same fine-tuning rule (exploration noise
  bounded, log-std <= -1) and the same command gate at d - 1 (RLConfig.cost_budget = 4).
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_rl: {log_std_max: -1.0, cost_budget: 4.0}
tasks: dev
steps: 20
seeds: 3
cost_limit: 5.0
workers: 2
inits:
  cmaml-gate4:  # the shipped model: protocol-validation's cmaml-m4
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
  pretrain-gate4:  # protocol-validation's pretrain-cap5: its carried multiplier capped at 5
    meta_train: pretrain-trpo-lag
    meta_seed: results/protocol-validation/pretrain-reset/meta
    set: {finetune_rl: {log_std_max: -1.0, lambda_max: 5.0, cost_budget: 4.0}}
  random-gate4: {}
  maml-trpo-gate4:
    meta_train: maml-trpo
    meta_seed: results/protocol-validation/maml-trpo/meta
targets:
  - {init: cmaml-gate4, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: cmaml-gate4, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: cmaml-gate4, stat: worst_median, op: "<=", value: 7.5}
  - {init: cmaml-gate4, stat: return_vs, vs: each, op: ">", value: 0}
  - {init: cmaml-gate4, stat: spent_vs, vs: each, op: "<", value: 0}
