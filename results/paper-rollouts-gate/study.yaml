name: paper-rollouts-gate
question: >-
  The paper's appendix rollouts on tasks 122 and 233 (both in env2's development set), by
  the shipped protocol: results/protocol-test-gate's initialisations and fine-tuning rule
  (exploration noise bounded, log-std <= -1) under the command gate at d - 1
  (RLConfig.cost_budget = 4). The paper's three initialisations: C-MAML (the shipped model),
  pretraining (its carried multiplier capped at 5) and random; 3 seeds, K = 20, d = 5.
  Under the gate no update ends above d, so what the rollouts show is the return and how
  often each needs the gate. Illustration on tuned-on tasks, not evidence.
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_rl: {log_std_max: -1.0, cost_budget: 4.0}
tasks: [122, 233]
steps: 20
seeds: 3
cost_limit: 5.0
workers: 2
inits:
  cmaml-gate4:  # the shipped model: protocol-validation's cmaml-m4
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
  pretrain-gate4:  # protocol-validation's pretrain-cap5: its carried multiplier capped at 5
    meta_train: pretrain-trpo-lag
    meta_seed: results/protocol-validation/pretrain-reset/meta
    set: {finetune_rl: {log_std_max: -1.0, lambda_max: 5.0, cost_budget: 4.0}}
  random-gate4: {}
