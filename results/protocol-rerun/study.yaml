name: protocol-rerun
question: >-
  Does the frozen protocol's fine-tuning reproduce, bit for bit, at a later commit on this
  machine? The protocol-test study's settings and its meta-trained initialisations (copied
  into the run directory; experiment run checks each matches its init), rerun on its first
  three test tasks, seed 0 only: every row should equal results/protocol-test's. A check of
  the code, not an evaluation: no setting is chosen from it.
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_rl: {log_std_max: -1.0}
tasks: [1002, 1010, 1021]
steps: 20
seeds: 1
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
reproduces: results/protocol-test
