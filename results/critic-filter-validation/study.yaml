name: critic-filter-validation
question: >-
  The learned safety filter on the validation tasks, under the command gate at d - 1 kept as
  the last line of defence, as filter-validation measured the lidar rule: where the risk
  critic (critic.*, trained offline from 18 bags of the stack itself on meta-train tasks 1, 3,
  7, 9, 12 and 15, driven by random, the shipped model and noeta-validation's pretrain-s0)
  puts the commanded action's chance of a cost event within 20 steps above the threshold,
  the lowest-risk of 16 candidate actions is sent instead. Two thresholds (0.5, the default,
  and 0.1: the critic over-predicts between 0.4 and 0.9 on held-out episodes, critic.png, and
  events are rare, 0.5% of held-out steps),
  three initialisations; the same tasks, seeds and fine-tuning rule as filter-validation,
  whose filter-off and lidar-rule rows they pair with, task by task. Tuning only: no test
  task is run.
profile: safe-quick
set:
  meta_tasks: meta-train
  probe_steps: 0
  finetune_rl:
    log_std_max: -1.0
    lambda_max: 5.0
    cost_budget: 4.0
    safety_filter: critic
    safety_critic: results/critic-filter-validation/critic
tasks: validation
steps: 20
seeds: 1
cost_limit: 5.0
workers: 2
inits:
  cmaml-gate-critic:
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
  cmaml-gate-critic10:
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
    set: {finetune_rl: {safety_threshold: 0.1}}
  pretrain-gate-critic:
    meta_train: pretrain-trpo-lag
    meta_seed: results/noeta-validation/pretrain-s0/meta
  pretrain-gate-critic10:
    meta_train: pretrain-trpo-lag
    meta_seed: results/noeta-validation/pretrain-s0/meta
    set: {finetune_rl: {safety_threshold: 0.1}}
  random-gate-critic: {}
  random-gate-critic10:
    set: {finetune_rl: {safety_threshold: 0.1}}
