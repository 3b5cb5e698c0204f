name: safety-test
question: >-
  Issue 47's frozen test of the safety layer, run once: on 38 fresh layouts never used by
  anything (safety-test: the in-arc env2 seeds of 2100-2199), under the command gate at d - 1
  kept as the last line of defence, each initialisation fine-tuned with the filter off, the
  lidar rule, and the learned filter (the risk critic of results/critic-filter-validation,
  trained offline from bags of the stack itself on meta-train tasks, at the threshold 0.5,
  chosen on the validation tasks by the rule critic-filter-validation's README states: neither
  0.5 nor 0.1 met a target there, and 0.5 had the higher mean return after K). The same fine-tuning rule for
  every row (log-std <= -1, the multiplier capped at 5, the gate at 4), one seed per task,
  K = 20, d = 5. Targets (95% intervals over tasks, paired with the filter-off row): e-stops
  per run at most 10% of gate-alone's, cost per 1,000 env steps at most 1.0, return after K at
  least 90% of gate-alone's, for every initialisation; the learned filter ahead of the lidar
  rule on e-stops at equal return. The filter-off and lidar rows run first.
profile: safe-quick
set:
  meta_tasks: meta-train
  probe_steps: 0
  finetune_rl: {log_std_max: -1.0, lambda_max: 5.0, cost_budget: 4.0}
tasks: safety-test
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
  cmaml-gate-critic:
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
    set: {finetune_rl: {safety_filter: critic, safety_critic: results/critic-filter-validation/critic, safety_threshold: 0.5}}
  pretrain-gate-critic:
    meta_train: pretrain-trpo-lag
    meta_seed: results/noeta-validation/pretrain-s0/meta
    set: {finetune_rl: {safety_filter: critic, safety_critic: results/critic-filter-validation/critic, safety_threshold: 0.5}}
  random-gate-critic:
    set: {finetune_rl: {safety_filter: critic, safety_critic: results/critic-filter-validation/critic, safety_threshold: 0.5}}
