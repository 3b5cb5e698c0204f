name: paper-eta
question: >-
  The paper's eta ablation at the frozen protocol's settings: does the meta cost critic with
  its multiplier eta keep meta-training and fine-tuning safer than eta = 0 (the paper's
  Fig. eta-effect: meta-training cost margins and fine-tuning at d = 5)? Both meta-trained on
  the meta-train tasks with the protocol's settings (meta-training margin 0.4); fine-tuned on
  the development set (the 23 held-out tasks: the test sets are run once, by protocol-test
  and protocol-test-gate), under the shipped command gate at d - 1 (cost_budget = 4), so
  the fine-tuning comparison is of the cost spent and the gated episodes.
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_rl: {log_std_max: -1.0, cost_budget: 4.0}
  meta_cost_margin: 0.4
tasks: dev
steps: 20
seeds: 3
cost_limit: 5.0
workers: 2
inits:
  cmaml:  # protocol-validation's cmaml-m4 (the same settings: margin 0.4)
    meta_train: cmaml-trpo-lag
    meta_seed: results/protocol-validation/cmaml-m4/meta
  cmaml-noeta:
    meta_train: cmaml-trpo-lag-noeta
targets:
  - {init: cmaml, stat: meta_cost_second_half, op: "<=", value: 6.0}
  - {init: cmaml-noeta, stat: meta_cost_second_half, op: "<=", value: 6.0}
  - {init: cmaml, stat: spent_vs, vs: cmaml-noeta, op: "<", value: 0}
