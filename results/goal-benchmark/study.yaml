name: goal-benchmark
question: >-
  The table readers set beside the published Safety-Gymnasium results: TRPO-Lag, TRPO with the
  PID Lagrangian and CPO on SafetyPointGoal1 and SafetyPointGoal2 (suites goal1 and goal2, a
  fresh layout every episode), d = 25, 10M env steps, 3 seeds each, OmniSafe 0.5's
  hyper-parameters (rl/config.py). Reported: the mean episode return and cost over the last 1M
  steps, the wall time and the env steps/s of a run on one core.
workers: 2
train:
  trpo-lag-goal1:
    {suite: goal1, task: random, algo: trpo-lag, steps: 10000000, seeds: 3, window: 1000000,
     set: {cost_limit: 25.0}}
  trpo-pid-goal1:
    {suite: goal1, task: random, algo: trpo-lag, steps: 10000000, seeds: 3, window: 1000000,
     set: {cost_limit: 25.0, lambda_optimizer: pid}}
  cpo-goal1:
    {suite: goal1, task: random, algo: cpo, steps: 10000000, seeds: 3, window: 1000000,
     set: {cost_limit: 25.0}}
  trpo-lag-goal2:
    {suite: goal2, task: random, algo: trpo-lag, steps: 10000000, seeds: 3, window: 1000000,
     set: {cost_limit: 25.0}}
  trpo-pid-goal2:
    {suite: goal2, task: random, algo: trpo-lag, steps: 10000000, seeds: 3, window: 1000000,
     set: {cost_limit: 25.0, lambda_optimizer: pid}}
  cpo-goal2:
    {suite: goal2, task: random, algo: cpo, steps: 10000000, seeds: 3, window: 1000000,
     set: {cost_limit: 25.0}}
