# The paper's scale, for a bigger machine (use workers = cores). Where the paper is silent the
# value is ours and says so.
name: paper
suite: {value: env2, source: "paper, Evaluation: Environment 2 (106 tasks in the paper)"}
goal_lidar: {value: false, source: "paper, appendix Task Distributions"}
cost_limit: {value: 5.0, source: "paper, Fig. TRPOLag_d5 (CPO runs: 10)"}
meta_iterations: {value: 500, source: "ours (paper: not stated)"}
meta_batch: {value: 20, source: "ours (paper: B not stated)"}
inner_steps: {value: 1, source: "ours (paper: not stated)"}
num_envs: {value: 20, source: "OmniSafe steps_per_epoch 20000 = 20 episodes"}
steps_per_env: {value: 1000, source: "Safety-Gymnasium num_steps"}
outer_optimizer: {value: adam, source: "ours: Adam, the default outer optimiser (the paper names none)"}
outer_lr: {value: 0.001, source: "ours"}
critic_lr: {value: 0.001, source: "OmniSafe critic lr"}
lambda_lr: {value: 0.035, source: "OmniSafe lagrange lambda_lr"}
eta_lr: {value: 0.035, source: "ours"}
lambda_init: {value: 0.001, source: "OmniSafe lagrangian_multiplier_init"}
eta_init: {value: 0.001, source: "ours"}
pretrain_epochs: {value: 500, source: "ours: as many updates as meta-training"}
finetune_steps: {value: 20, source: "ours (paper figures show ~20 adaptation epochs)"}
finetune_seeds: {value: 3, source: "paper, appendix: three seeds"}
finetune_tasks: {value: 0, source: "every held-out task"}
workers: {value: 16, source: "ours: one per core"}
seed: {value: 0, source: "ours"}
