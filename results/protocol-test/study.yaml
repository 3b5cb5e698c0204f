name: protocol-test
question: >-
  The frozen protocol, run once: does C-MAML keep every fine-tuning update near d, spend the
  least cost and adapt to a higher return than the tuned baselines, on 119 env2 layouts no
  one has used (the test set, seeds 1000-1299 inside the arc), 3 seeds each, K = 20, d = 5?
  Every initialisation is the winner of its family on the validation tasks
  (results/protocol-validation, selection rule: the highest share of updates 0..K within d,
  ties within 2 points broken by the lower median worst update), meta-trained or pretrained
  on the 75 meta-train tasks only, and fine-tuned by the same rule (safe-quick with the
  exploration noise bounded, log-std <= -1). The meta-trained initialisations are the
  validation study's own (their meta-training never saw a test or validation task; a run
  directory is seeded with them and experiment run checks that each matches its init here).
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_rl: {log_std_max: -1.0}
tasks: test
steps: 20
seeds: 3
cost_limit: 5.0
workers: 2
inits:
  cmaml:  # protocol-validation's cmaml-m4: meta-training margin 0.4
    meta_train: cmaml-trpo-lag
    set: {meta_cost_margin: 0.4}
  random: {}
  pretrain:  # protocol-validation's pretrain-cap5: its carried multiplier capped at 5
    meta_train: pretrain-trpo-lag
    set: {finetune_rl: {log_std_max: -1.0, lambda_max: 5.0}}
  maml-trpo:
    meta_train: maml-trpo
targets:
  - {init: cmaml, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: cmaml, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: cmaml, stat: worst_median, op: "<=", value: 7.5}
  - {init: cmaml, stat: return_vs, vs: each, op: ">", value: 0}
  - {init: cmaml, stat: spent_vs, vs: each, op: "<", value: 0}
  - {init: cmaml, stat: meta_cost_second_half, op: "<=", value: 6.0}
  - {init: cmaml, stat: return_vs, vs: random, op: ">", value: 0}
  - {init: cmaml, stat: return_vs, vs: pretrain, op: ">", value: 0}
