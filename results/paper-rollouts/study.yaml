name: paper-rollouts
question: >-
  The paper's appendix rollouts on tasks 122 and 233 (both in env2's development set):
  fine-tuning from random, from pretraining and from C-MAML, by the frozen protocol's
  settings (results/protocol-test), 3 seeds, K = 20, d = 5.
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_rl: {log_std_max: -1.0}
tasks: [122, 233]
steps: 20
seeds: 3
cost_limit: 5.0
workers: 2
inits:
  cmaml:
    meta_train: cmaml-trpo-lag
    set: {meta_cost_margin: 0.4}
  pretrain:
    meta_train: pretrain-trpo-lag
    set: {finetune_rl: {log_std_max: -1.0, lambda_max: 5.0}}
  random: {}
