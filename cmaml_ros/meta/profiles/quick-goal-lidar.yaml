# The quick profile with the goal lidar on: one run with it, for contrast (docs/rl.md)
# against the latent-goal default (the robot sees the goal instead of searching the arc).
name: quick-goal-lidar
suite: {value: env2, source: "paper, Evaluation: Environment 2"}
goal_lidar: {value: true, source: "one run with the goal lidar on, for contrast (docs/rl.md)"}
cost_limit: {value: 5.0, source: "paper, Fig. TRPOLag_d5"}
meta_iterations: {value: 25, source: "ours (reduced)"}
meta_batch: {value: 4, source: "ours: two tasks per worker"}
inner_steps: {value: 1, source: "ours: FoMAML with one adaptation step (paper: not stated)"}
num_envs: {value: 5, source: "ours (reduced): 5 episodes per rollout"}
steps_per_env: {value: 1000, source: "Safety-Gymnasium num_steps"}
outer_optimizer: {value: adam, source: "ours: Adam, the default outer optimiser (the paper names none)"}
outer_lr: {value: 0.001, source: "ours"}
critic_lr: {value: 0.001, source: "OmniSafe critic lr"}
lambda_lr: {value: 0.035, source: "OmniSafe lagrange lambda_lr"}
eta_lr: {value: 0.035, source: "ours (same as lambda)"}
lambda_init: {value: 0.001, source: "OmniSafe lagrangian_multiplier_init"}
eta_init: {value: 0.001, source: "ours"}
pretrain_epochs: {value: 25, source: "ours: as many epochs as meta-iterations"}
finetune_steps: {value: 4, source: "ours (reduced)"}
finetune_seeds: {value: 1, source: "ours (reduced; paper: 3 seeds)"}
finetune_tasks: {value: 10, source: "ours (reduced): the first 10 held-out tasks"}
workers: {value: 1, source: "ours: one core, the other left free for interactive work"}
seed: {value: 0, source: "ours"}
