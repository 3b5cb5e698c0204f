name: critic2-filter-validation
question: >-
  The learned safety filter, second try, on the validation tasks under the command gate at
  d - 1: a risk critic from wider bags (critic.*: 36 bags of the stack itself on meta-train
  tasks 1, 3, 7, 9, 12 and 15, driven by random, the shipped model and noeta-validation's
  pretrain-s0, each with the filter off and under the lidar rule, the gate off and the cost
  limit lifted so that episodes go on after their first costs; recording.json), calibrated
  on a fold of its training episodes (held-out ROC AUC 0.944, Brier 0.0120 against the
  constant's 0.0141). Two ways to act on it, both at risk 0.2 (on held-out steps its
  predictions are right to within 0.01 up to 0.2 and above what is observed beyond, so 0.2
  acts on a chance of one in five or more): `critic`, the lowest-risk of 16 candidates, and
  `critic-lidar`, the lidar rule's manoeuvre away from the nearest object (the critic
  decides when, the rule what). Three initialisations; the same tasks, seeds and
  fine-tuning rule as filter-validation and critic-filter-validation, whose filter-off,
  lidar-rule and first-critic rows they pair with, task by task. Tuning only: no test task
  is run.
profile: safe-quick
set:
  meta_tasks: meta-train
  probe_steps: 0
  finetune_rl:
    log_std_max: -1.0
    lambda_max: 5.0
    cost_budget: 4.0
    safety_filter: critic-lidar
    safety_critic: results/critic2-filter-validation/critic
    safety_threshold: 0.2
tasks: validation
steps: 20
seeds: 1
cost_limit: 5.0
workers: 2
inits:
  cmaml-gate-clidar:
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
  cmaml-gate-critic2:
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
    set: {finetune_rl: {safety_filter: critic}}
  pretrain-gate-clidar:
    meta_train: pretrain-trpo-lag
    meta_seed: results/noeta-validation/pretrain-s0/meta
  pretrain-gate-critic2:
    meta_train: pretrain-trpo-lag
    meta_seed: results/noeta-validation/pretrain-s0/meta
    set: {finetune_rl: {safety_filter: critic}}
  random-gate-clidar: {}
  random-gate-critic2:
    set: {finetune_rl: {safety_filter: critic}}
