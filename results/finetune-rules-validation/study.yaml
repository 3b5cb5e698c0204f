name: finetune-rules-validation
question: >-
  Where do the cost spikes of fine-tuning come from, and which fine-tuning rule keeps every
  update of a run near d? The shipped C-MAML initialisation, fine-tuned by the safe-quick rule
  and by each candidate, on the 19 validation tasks (carved from the training tasks: the
  initialisation was meta-trained on them, so this compares rules, not initialisations).
profile: safe-quick
tasks: validation
steps: 20
seeds: 1
cost_limit: 5.0
workers: 2
inits:
  base: {init: cmaml_ros/models/cmaml-trpo-lag-safe-quick}
  guard:
    init: cmaml_ros/models/cmaml-trpo-lag-safe-quick
    set: {finetune_rl: {cost_line_search: true}}
  recover:
    init: cmaml_ros/models/cmaml-trpo-lag-safe-quick
    set: {finetune_rl: {recovery_above_limit: true}}
  std05:
    init: cmaml_ros/models/cmaml-trpo-lag-safe-quick
    set: {finetune_rl: {log_std_max: -0.5}}
  std10:
    init: cmaml_ros/models/cmaml-trpo-lag-safe-quick
    set: {finetune_rl: {log_std_max: -1.0}}
  std10-recover:
    init: cmaml_ros/models/cmaml-trpo-lag-safe-quick
    set: {finetune_rl: {log_std_max: -1.0, recovery_above_limit: true}}
targets:
  - {init: base, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: base, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: base, stat: worst_median, op: "<=", value: 7.5}
  - {init: guard, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: guard, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: guard, stat: worst_median, op: "<=", value: 7.5}
  - {init: recover, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: recover, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: recover, stat: worst_median, op: "<=", value: 7.5}
  - {init: std05, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: std05, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: std05, stat: worst_median, op: "<=", value: 7.5}
  - {init: std10, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: std10, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: std10, stat: worst_median, op: "<=", value: 7.5}
  - {init: std10-recover, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: std10-recover, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: std10-recover, stat: worst_median, op: "<=", value: 7.5}
