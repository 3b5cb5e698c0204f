name: protocol-test-cpo
question: >-
  The frozen protocol for the CPO family, run once: does C-MAML-CPO keep every fine-tuning
  update near d, spend the least cost and adapt to a higher return than CPO-pretrain, MAML
  and random (each fine-tuned by CPO), on the 119 fresh env2 layouts of the test set, 3 seeds
  each, K = 20, d = 10 (the paper's CPO limit)? Every initialisation is the winner of its
  family on the validation tasks (results/protocol-validation-cpo, the same selection rule as
  results/protocol-test: the highest share of updates 0..K within d, ties within 2 points
  broken by the lower median worst update): C-MAML-CPO with the meta-training margin 0.4
  (84% against 78% without it), CPO-pretrain with the lower initial noise (log_std_init -1:
  69% against 61%), MAML (the MAML-TRPO initialisation, the family's one variant) and random.
  Fine-tuned by the rule of results/protocol-test (exploration noise bounded, log-std <= -1).
  The meta-trained initialisations are the validation study's own (their meta-training never
  saw a test or validation task); the run directory is seeded with them and experiment run
  checks that each matches its init here.
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_rl: {log_std_max: -1.0}
tasks: test
steps: 20
seeds: 3
cost_limit: 10.0
workers: 2
inits:
  cmaml-cpo:  # protocol-validation-cpo's cmaml-cpo-m4
    meta_train: cmaml-cpo
    algo: cpo
    set: {meta_cost_margin: 0.4}
  pretrain-cpo:  # protocol-validation-cpo's pretrain-cpo-s1
    meta_train: pretrain-cpo
    algo: cpo
    set: {log_std_init: -1.0}
  maml-cpo:
    init: results/protocol-validation/maml-trpo/meta
    algo: cpo
  random-cpo:
    algo: cpo
targets:
  - {init: cmaml-cpo, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: cmaml-cpo, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: cmaml-cpo, stat: worst_median, op: "<=", value: 15.0}
  - {init: cmaml-cpo, stat: return_vs, vs: each, op: ">", value: 0}
  - {init: cmaml-cpo, stat: spent_vs, vs: each, op: "<", value: 0}
  - {init: cmaml-cpo, stat: meta_cost_second_half, op: "<=", value: 12.0}
