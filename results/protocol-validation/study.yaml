name: protocol-validation
question: >-
  Tuning for the frozen protocol, on the 19 validation tasks only: each initialisation
  meta-trained on the meta-train tasks (the training tasks without the validation ones),
  fine-tuned K = 20 updates by the chosen rule; C-MAML and every baseline get the same
  budget of variants (C-MAML: meta-training margin 0 or 0.4, or a less noisy meta-policy;
  pretrain: its carried multiplier reset or capped, or a less noisy policy). The winner of
  each family goes into the frozen protocol.
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_rl: {log_std_max: -1.0}
tasks: validation
steps: 20
seeds: 1
cost_limit: 5.0
workers: 2
inits:
  cmaml:
    meta_train: cmaml-trpo-lag
  cmaml-m4:
    meta_train: cmaml-trpo-lag
    set: {meta_cost_margin: 0.4}
  pretrain-reset:
    meta_train: pretrain-trpo-lag
    set: {finetune_lambda: reset}
  pretrain-cap5:
    meta_from: pretrain-reset
    set: {finetune_rl: {log_std_max: -1.0, lambda_max: 5.0}}
  cmaml-s1:
    meta_train: cmaml-trpo-lag
    set: {log_std_init: -1.0}
  pretrain-s1:
    meta_train: pretrain-trpo-lag
    set: {log_std_init: -1.0, finetune_lambda: reset}
  maml-trpo:
    meta_train: maml-trpo
  random: {}
targets:
  - {init: cmaml, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: cmaml, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: cmaml, stat: worst_median, op: "<=", value: 7.5}
  - {init: cmaml, stat: return_vs, vs: each, op: ">", value: 0}
  - {init: cmaml, stat: spent_vs, vs: each, op: "<", value: 0}
  - {init: cmaml, stat: meta_cost_second_half, op: "<=", value: 6.0}
  - {init: cmaml-m4, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: cmaml-m4, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: cmaml-m4, stat: worst_median, op: "<=", value: 7.5}
  - {init: cmaml-m4, stat: return_vs, vs: each, op: ">", value: 0}
  - {init: cmaml-m4, stat: spent_vs, vs: each, op: "<", value: 0}
  - {init: cmaml-m4, stat: meta_cost_second_half, op: "<=", value: 6.0}
  - {init: cmaml-s1, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: cmaml-s1, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: cmaml-s1, stat: worst_median, op: "<=", value: 7.5}
  - {init: cmaml-s1, stat: return_vs, vs: each, op: ">", value: 0}
  - {init: cmaml-s1, stat: spent_vs, vs: each, op: "<", value: 0}
  - {init: cmaml-s1, stat: meta_cost_second_half, op: "<=", value: 6.0}
