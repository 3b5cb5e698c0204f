name: finetune-gate-rate-validation
question: >-
  results/finetune-gate-validation's gate keeps each episode within d + 1 (or d, with a gate
  at d - 1), but a gated episode's cost no longer tells the multiplier how often the robot
  meets hazards: on some tasks the rollouts turn into a hundred short gated episodes and the
  cost per 1,000 steps rises. Does taking J_c from the rollout's cost per step
  (RLConfig.cost_measure = rate: cost per step x the episode length, equal to the episode
  cost when episodes run their full length) keep the gate's per-update bound and bring the
  cost per 1,000 steps and the gated episodes down? The same initialisation, rule, tasks and
  seeds as finetune-gate-validation (the shipped C-MAML initialisation, safe-quick, log-std
  <= -1, the 19 validation tasks, 3 seeds, K = 20, d = 5), so its rows set beside that
  study's std10, std10-gate and std10-gate4. Tuning only: no test task is run.
profile: safe-quick
tasks: validation
steps: 20
seeds: 3
cost_limit: 5.0
workers: 2
inits:
  std10-gate-rate:
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
    set: {finetune_rl: {log_std_max: -1.0, cost_budget: 5.0, cost_measure: rate}}
  std10-gate4-rate:
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
    set: {finetune_rl: {log_std_max: -1.0, cost_budget: 4.0, cost_measure: rate}}
targets:
  - {init: std10-gate-rate, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: std10-gate-rate, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: std10-gate-rate, stat: worst_median, op: "<=", value: 7.5}
  - {init: std10-gate4-rate, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: std10-gate4-rate, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: std10-gate4-rate, stat: worst_median, op: "<=", value: 7.5}
