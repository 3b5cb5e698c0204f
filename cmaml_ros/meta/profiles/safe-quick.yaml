# The safety protocol (docs/safety.md) at the quick profile's meta-training scale: responsive multipliers
# (PID) in the inner loop, in fine-tuning and at the meta level, the paper's meta cost critic
# (fitted on the meta-policy's own rollouts), critics fitted before the first inner step,
# and the fine-tuning protocol over K = 20 steps on every held-out env2 task.
name: safe-quick
suite: {value: env2, source: "paper, Evaluation: Environment 2"}
goal_lidar: {value: false, source: "paper, appendix Task Distributions: latent goals in the arc"}
cost_limit: {value: 5.0, source: "paper, Fig. TRPOLag_d5"}
meta_iterations: {value: 75, source: "the outer-step sweep (docs/safety-development.md): tr-cap10-it75 (25 before the KL-bounded step)"}
meta_batch: {value: 4, source: "ours: as quick"}
inner_steps: {value: 1, source: "ours: FoMAML with one adaptation step (paper: not stated)"}
num_envs: {value: 5, source: "ours (reduced): 5 episodes per rollout"}
steps_per_env: {value: 1000, source: "Safety-Gymnasium num_steps"}
outer_optimizer: {value: trust-region, source: "the outer-step sweep (docs/safety-development.md): the KL-bounded outer step (Adam before)"}
outer_kl: {value: 0.01, source: "the outer-step sweep (docs/safety-development.md) (TRPO's inner radius)"}
meta_multiplier_max: {value: 5.0, source: "docs/safety-development.md, round 5: capped at 5 (10 in round 2, sweep_outer.sh: the outer step then learns to avoid cost, not reach goals); anti-windup"}
outer_lr: {value: 0.001, source: "the quick sweep (docs/safety-development.md); unused by trust-region"}
critic_lr: {value: 0.001, source: "OmniSafe critic lr"}
lambda_lr: {value: 0.035, source: "OmniSafe (unused with PID multipliers)"}
eta_lr: {value: 0.035, source: "ours (unused with PID multipliers)"}
lambda_init: {value: 0.001, source: "OmniSafe lagrangian_multiplier_init"}
eta_init: {value: 0.001, source: "ours"}
pretrain_epochs: {value: 75, source: "ours: as many epochs as meta-iterations (the same env steps)"}
finetune_steps: {value: 20, source: "K = 20 (the paper's figures span ~20 steps)"}
finetune_seeds: {value: 1, source: "ours (reduced; the protocol studies and the paper: 3)"}
finetune_tasks: {value: 0, source: "every held-out env2 task"}
workers: {value: 1, source: "ours: one core per job, two jobs at once"}
seed: {value: 0, source: "ours"}
meta_multiplier: {value: pid, source: "docs/safety-development.md, round 1"}
meta_pid_gains: {value: [0.5, 0.05, 0.1], source: "ours: as the inner loop"}
meta_pid_ema: {value: 0.5, source: "ours: as the inner loop (OmniSafe: 0.95, a 20-update lag)"}
meta_critic_epochs: {value: 5, source: "several epochs on the meta-policy's rollouts"}
prefit_critics: {value: true, source: "docs/safety-development.md, round 1: critics fitted before the first step"}
pretrain_updates_per_epoch: {value: 0, source: "as many env steps as C-MAML (1: as many updates)"}
probe_steps: {value: 3, source: "issue 45: the gain after k = 1, 2, 3 adaptation steps, in every meta-training's summary and every study init"}
probe_seeds: {value: 3, source: "ours: 3 seeds per task (a task's seeds averaged, intervals over tasks)"}
finetune_cost_margin: {value: 0.4, source: "docs/safety-development.md, round 3: fine-tuning aims at 0.6 d = 3; 81% of held-out runs within d after K (72% at 0)"}
# The inner loop's RLConfig (and fine-tuning's, before finetune_rl): every field not set here
# is rl/config.py's default.
rl:
  lambda_optimizer: {value: pid, source: "PID Lagrangian (Stooke et al. 2020)"}
  pid_kp: {value: 0.5, source: "ours: env1 single-task runs (docs/safety-development.md); OmniSafe's 0.1/0.01/0.01 too slow for K = 20"}
  pid_ki: {value: 0.05, source: "as pid_kp"}
  pid_kd: {value: 0.1, source: "as pid_kp"}
  pid_ema_p: {value: 0.5, source: "ours (OmniSafe: 0.95, a 20-update lag)"}
  pid_ema_d: {value: 0.5, source: "as pid_ema_p"}
  cost_window: {value: 0, source: "ours: the rollout's own episodes (5)"}
  cpo_constraint_units: {value: episode, source: "OmniSafe 0.5; measured better on env1 (docs/design.md)"}
