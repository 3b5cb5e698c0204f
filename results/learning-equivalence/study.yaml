name: learning-equivalence
question: >-
  Does training learn as it did before the speed work? The critic fit written out by hand
  (rl/critic_fit.py, bitwise equal to the autograd loop it replaced, which used fused Adam)
  and everything after it, against the code just before it (7ef4969): single-task TRPO-Lag on
  env1 task 1 (the suite's first task), d = 5, 1M env steps, 3 seeds each. Equivalent when the
  paired difference of the final 100k steps' return and cost has an interval around 0.
workers: 2
train:
  before:
    suite: env1
    task: 1
    algo: trpo-lag
    steps: 1000000
    seeds: 3
    set: {cost_limit: 5.0}
    window: 100000
    commit: 7ef4969
  now:
    suite: env1
    task: 1
    algo: trpo-lag
    steps: 1000000
    seeds: 3
    set: {cost_limit: 5.0}
    window: 100000
    vs: before
