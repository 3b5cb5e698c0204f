name: repro
question: >-
  The paper's experiment at the repro profile's scale (`make repro`, a few hours on 2 cores):
  meta-train C-MAML-TRPO-Lag, its eta ablation and the baselines on env2's training tasks,
  fine-tune every initialisation and a random one on the held-out tasks, K = 5, 2 seeds.
  Not a tuned protocol: the frozen one is results/protocol-test.
profile: repro
tasks: heldout
steps: 5
seeds: 2
cost_limit: 5.0
workers: 2
inits:
  cmaml-trpo-lag: {meta_train: cmaml-trpo-lag}
  cmaml-trpo-lag-noeta: {meta_train: cmaml-trpo-lag-noeta}
  maml-trpo: {meta_train: maml-trpo}
  pretrain-trpo-lag: {meta_train: pretrain-trpo-lag}
  random: {}
