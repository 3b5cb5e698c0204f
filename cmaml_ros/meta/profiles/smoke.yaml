# CI profile: the whole pipeline (meta-train, baselines, fine-tune, plot) in well under 3 minutes.
# Sizes are ours, chosen for speed; the semantics (suite, latent goals, d) are the paper's.
name: smoke
suite: {value: env2, source: "paper, Evaluation: Environment 2 (10 hazards, 10 vases)"}
goal_lidar: {value: false, source: "paper, appendix Task Distributions: the robot must search for the goal in the arc"}
cost_limit: {value: 5.0, source: "paper, Fig. TRPOLag_d5: d = 5 for TRPO-Lag"}
meta_iterations: {value: 2, source: "ours (CI size)"}
meta_batch: {value: 2, source: "ours (CI size; one task per worker)"}
inner_steps: {value: 1, source: "ours (CI size)"}
num_envs: {value: 2, source: "ours (CI size)"}
steps_per_env: {value: 1000, source: "Safety-Gymnasium num_steps: one full episode per env"}
outer_optimizer: {value: adam, source: "ours: Adam, the default outer optimiser (the paper names none)"}
outer_lr: {value: 0.001, source: "ours (Adam default rate)"}
critic_lr: {value: 0.001, source: "OmniSafe critic lr"}
lambda_lr: {value: 0.035, source: "OmniSafe lagrange lambda_lr"}
eta_lr: {value: 0.035, source: "ours (same as lambda)"}
lambda_init: {value: 0.001, source: "OmniSafe lagrangian_multiplier_init"}
eta_init: {value: 0.001, source: "ours (same as lambda)"}
pretrain_epochs: {value: 2, source: "ours (CI size)"}
finetune_steps: {value: 1, source: "ours (CI size)"}
finetune_seeds: {value: 1, source: "ours (CI size)"}
finetune_tasks: {value: 2, source: "ours (CI size: first 2 held-out tasks)"}
workers: {value: 2, source: "this machine: 2 cores"}
seed: {value: 0, source: "ours"}
