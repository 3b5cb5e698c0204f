# This 2-core machine: C-MAML-TRPO-Lag, the baselines and the fine-tuning evaluation on env2 in a
# few hours. The paper does not state meta-batch, adaptation steps or rollout sizes; ours are noted.
name: repro
suite: {value: env2, source: "paper, Evaluation: Environment 2"}
goal_lidar: {value: false, source: "paper, appendix Task Distributions: latent goals in the arc"}
cost_limit: {value: 5.0, source: "paper, Fig. TRPOLag_d5"}
meta_iterations: {value: 60, source: "ours: ~10 min of meta-training on 2 cores"}
meta_batch: {value: 4, source: "ours: two tasks per worker"}
inner_steps: {value: 1, source: "ours: FoMAML with one adaptation step (paper: not stated)"}
num_envs: {value: 10, source: "ours: 10 episodes per rollout"}
steps_per_env: {value: 1000, source: "Safety-Gymnasium num_steps"}
outer_optimizer: {value: adam, source: "ours: Adam, the default outer optimiser (the paper names none)"}
outer_lr: {value: 0.001, source: "ours"}
critic_lr: {value: 0.001, source: "OmniSafe critic lr"}
lambda_lr: {value: 0.035, source: "OmniSafe lagrange lambda_lr"}
eta_lr: {value: 0.035, source: "ours (same as lambda)"}
lambda_init: {value: 0.001, source: "OmniSafe lagrangian_multiplier_init"}
eta_init: {value: 0.001, source: "ours"}
pretrain_epochs: {value: 60, source: "ours: the same number of updates as meta-training"}
finetune_steps: {value: 5, source: "ours: K = 5 adaptation steps"}
finetune_seeds: {value: 2, source: "ours (paper: 3 seeds)"}
finetune_tasks: {value: 0, source: "every held-out env2 task"}
workers: {value: 2, source: "this machine: 2 cores"}
seed: {value: 0, source: "ours"}
