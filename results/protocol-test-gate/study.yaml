name: protocol-test-gate
question: >-
  The gated protocol, frozen and run once on fresh layouts: with every fine-tuning episode
  ended, terminal, once its cost passes d - 1 (RLConfig.cost_budget = 4, so no episode and no
  update ends above d), does C-MAML adapt to a higher return and spend less cost than the
  tuned baselines, and how often does each initialisation need the gate (e-stops on a robot)
  and meet hazards (cost per 1,000 steps)? The set is test2: the 114 in-arc env2 layouts of
  seeds 1300-1599, outside every range used before (the first test set, seeds 1000-1299, was
  run once by results/protocol-test and results/protocol-test-cpo, so it is no longer fresh).
  3 seeds each, K = 20, d = 5. Chosen on the validation tasks only:
  results/finetune-gate-validation (the gate at d - 1 is the level that keeps every update
  within d there; at d it ends episodes at d + 1) and results/protocol-gate-validation (the
  four initialisations under it). The initialisations and their fine-tuning rule are
  results/protocol-test's (each family's winner on the validation tasks, meta-trained on the
  75 meta-train tasks only; exploration noise bounded, log-std <= -1); every one gets the
  same gate. C-MAML's is the shipped model (the same weights as protocol-validation's
  cmaml-m4, sha256 in PROVENANCE.json); the others are seeded in from
  results/protocol-validation and checked against their init here.
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_rl: {log_std_max: -1.0, cost_budget: 4.0}
tasks: test2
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
