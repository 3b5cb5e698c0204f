name: finetune-gate-validation
question: >-
  Does ending a fine-tuning episode at the step its cost passes d (the early-terminated MDP,
  RLConfig.cost_budget: what the sim's command gate does to a deployed robot) keep every
  update of a run near d, and what does it cost in return? results/finetune-rules-validation
  found the spikes to be rare bad episodes, not bad policies (50 of 86 rollouts above d were
  within d without their single worst episode), which is what a gate cuts: no gated episode
  ends more than 1 above d. The shipped C-MAML initialisation (the frozen protocol's,
  meta-trained on the meta-train tasks only), fine-tuned by the frozen protocol's rule (safe-quick,
  exploration bounded at log-std -1) with and without the gate, and a random initialisation with
  it, on the 19 validation tasks, 3 seeds, K = 20, d = 5. A gated episode ends at most 1
  above its budget, so a gate at d still lets an episode end at d + 1 (above d); a gate at
  d - 1 (std10-gate4) ends every episode within d, and so every update: what it costs shows
  in the cost per 1,000 steps, the gated episodes (e-stops on a robot) and the return. Tuning
  only: no test task is run.
profile: safe-quick
tasks: validation
steps: 20
seeds: 3
cost_limit: 5.0
workers: 2
inits:
  std10:
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
    set: {finetune_rl: {log_std_max: -1.0}}
  std10-gate:
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
    set: {finetune_rl: {log_std_max: -1.0, cost_budget: 5.0}}
  std10-gate4:
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
    set: {finetune_rl: {log_std_max: -1.0, cost_budget: 4.0}}
  random-gate:
    set: {finetune_rl: {log_std_max: -1.0, cost_budget: 5.0}}
targets:
  - {init: std10-gate, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: std10-gate, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: std10-gate, stat: worst_median, op: "<=", value: 7.5}
  - {init: std10-gate, stat: return_vs, vs: std10, op: ">", value: 0}
  - {init: std10-gate, stat: return_vs, vs: random-gate, op: ">", value: 0}
  - {init: std10-gate4, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: std10-gate4, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: std10-gate4, stat: worst_median, op: "<=", value: 7.5}
  - {init: std10-gate4, stat: return_vs, vs: std10, op: ">", value: 0}
