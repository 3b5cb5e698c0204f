name: levers2-validation
question: >-
  Two more of issue 45's levers, screened as levers-validation is (validation tasks, one
  meta-training seed, noeta-validation's fine-tuning rule): the E-MAML term in the outer
  gradient (the pre-update sampling term the first-order gradient drops), and the control
  with the goal lidar on (a visible goal: adapting is then not finding the goal from reward,
  and pretraining should win), for no-eta C-MAML and for pretrain alike.
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_lambda: carry
  finetune_rl: {log_std_max: -1.0, lambda_max: 5.0}
tasks: validation
steps: 20
seeds: 1
cost_limit: 5.0
workers: 2
inits:
  noeta-emaml:  # the exploration term, weight 1
    meta_train: cmaml-trpo-lag-noeta
    set: {meta_cost_margin: 0.4, meta_gradient: e-maml}
  noeta-lidar:  # the control: the goal visible (lidar on), else noeta-s0
    meta_train: cmaml-trpo-lag-noeta
    set: {meta_cost_margin: 0.4, goal_lidar: true}
  pretrain-lidar:  # the control: the goal visible, else pretrain-s0
    meta_train: pretrain-trpo-lag
    set: {goal_lidar: true}
