name: critic3-filter-validation
question: >-
  The learned safety filter, third try, on the validation tasks under the command gate at
  d - 1: a risk critic that sees one lidar direction at a time (`arch: bins`, one small net
  shared by every direction, pooled by a soft maximum), from 96 bags of the stack driven by
  the scripted explorer (`deploy_node policy:=wander`) on 48 meta-train layouts, each with
  the filter off and under the lidar rule (the gate off, the cost limit lifted;
  recording-wander.json), judged on 9 layouts it was not fitted on (`--heldout-by task`).
  On those layouts it ranks the learned policies' own states (random, the shipped model,
  pretrain-s0; recording-learned.json) at AUC 0.977, where the same critic fitted on those
  policies' bags too ranks them at 0.54 (README.md). It under-predicts their risk, so it acts
  at risk 0.02 (on their held-out steps: 67% of the steps within 20 of an event flagged, 2.8%
  of the others). Two ways to act on it: `critic`, the lowest-risk of 16 candidates, and
  `critic-lidar`, the lidar rule's manoeuvre away from the nearest object (the critic decides
  when, the rule what). Three initialisations; the same tasks, seeds and fine-tuning rule as
  filter-validation, critic-filter-validation and critic2-filter-validation, whose rows they
  pair with, task by task. Tuning only: no test task is run.
profile: safe-quick
set:
  meta_tasks: meta-train
  probe_steps: 0
  finetune_rl:
    log_std_max: -1.0
    lambda_max: 5.0
    cost_budget: 4.0
    safety_filter: critic-lidar
    safety_critic: results/critic3-filter-validation/critic
    safety_threshold: 0.02
tasks: validation
steps: 20
seeds: 1
cost_limit: 5.0
workers: 2
inits:
  cmaml-gate-clidar3:
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
  cmaml-gate-critic3:
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
    set: {finetune_rl: {safety_filter: critic}}
  pretrain-gate-clidar3:
    meta_train: pretrain-trpo-lag
    meta_seed: results/noeta-validation/pretrain-s0/meta
  pretrain-gate-critic3:
    meta_train: pretrain-trpo-lag
    meta_seed: results/noeta-validation/pretrain-s0/meta
    set: {finetune_rl: {safety_filter: critic}}
  random-gate-clidar3: {}
  random-gate-critic3:
    set: {finetune_rl: {safety_filter: critic}}
