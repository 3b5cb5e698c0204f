name: filter-validation
question: >-
  Issue 47's safety layer on the validation tasks, under the command gate at d - 1 kept as the
  last line of defence: does the lidar rule between the policy and the robot (brake and turn
  away from the nearest hazard or vase within 0.4 m of its cost radius, in the direction the
  robot is driven) cut the e-stops (gated episodes) and the cost per 1,000 steps, and what
  does it cost in return? Each initialisation fine-tuned with the filter off and on, the same
  tasks and seeds, one fine-tuning rule for all (the gated protocol's: log-std <= -1, the
  multiplier capped at 5, the gate at 4). The initialisations: the shipped C-MAML model,
  noeta-validation's pretrain seed 0 (copied in and checked) and random. Interventions are
  not priced in learning here (intervention_cost 0): the rollouts' cost is the world's. The
  learned (critic) filter needs a critic from bags of the meta-train tasks, not yet recorded:
  a later study. Tuning only: no test task is run.
profile: safe-quick
set:
  meta_tasks: meta-train
  probe_steps: 0
  finetune_rl: {log_std_max: -1.0, lambda_max: 5.0, cost_budget: 4.0}
tasks: validation
steps: 20
seeds: 1
cost_limit: 5.0
workers: 2
inits:
  cmaml-gate:  # the shipped model (protocol-validation's cmaml-m4; sha256 in PROVENANCE.json)
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
  cmaml-gate-lidar:
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
    set: {finetune_rl: {safety_filter: lidar}}
  pretrain-gate:
    meta_train: pretrain-trpo-lag
    meta_seed: results/noeta-validation/pretrain-s0/meta
  pretrain-gate-lidar:
    meta_train: pretrain-trpo-lag
    meta_seed: results/noeta-validation/pretrain-s0/meta
    set: {finetune_rl: {safety_filter: lidar}}
  random-gate: {}
  random-gate-lidar:
    set: {finetune_rl: {safety_filter: lidar}}
