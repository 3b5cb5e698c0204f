name: critic-epochs
question: >-
  Can fewer critic epochs per update buy training speed without a loss in learning? The critic
  fit is bound by its arithmetic (docs/rl.md): fewer epochs over the batch is the one cheap
  lever left, and another regression problem, so it is an option (critic_iters; default 10,
  OmniSafe's) and its effect on learning is measured here. Single-task TRPO-Lag on env1 task 1,
  d = 5, 1M env steps, 3 seeds, with 10 (the default) and 3 critic epochs; the paired
  difference of the final 100k steps' return and cost against the default. The speed of 10, 5
  and 3 epochs is timed in one run (bench train).
workers: 2
train:
  default:
    {suite: env1, task: 1, algo: trpo-lag, steps: 1000000, seeds: 3, window: 100000,
     set: {cost_limit: 5.0}}
  epochs3:
    {suite: env1, task: 1, algo: trpo-lag, steps: 1000000, seeds: 3, window: 100000,
     set: {cost_limit: 5.0, critic_iters: 3}, vs: default}
bench:
  speed:
    {what: train, args: [--suites, "env1,env2", --critic, "128:1e-3:5,128:1e-3:3"]}
