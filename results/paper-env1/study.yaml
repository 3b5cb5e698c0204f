name: paper-env1
question: >-
  The paper's appendix experiment on Environment 1 (ten hazards, one vase): with the frozen
  protocol's settings, does C-MAML reach the cost limit d = 0.75 within ten fine-tuning steps,
  adapting faster than pretraining and random (the paper: it does; pretraining does not
  improve after its first step; random's cost rises while it explores)? Each initialisation is
  meta-trained or pretrained here on env1's meta-train tasks at d = 0.75, by the frozen
  protocol's settings (results/protocol-test), and fine-tuned on env1's 28 held-out tasks.
  Without the command gate: at d = 0.75 a gate at d - 1 has no level (the paper's question
  here is how fast the cost comes down to d, which a gate would decide).
profile: safe-quick
set:
  suite: env1
  meta_tasks: meta-train
  finetune_rl: {log_std_max: -1.0}
tasks: dev
steps: 10
seeds: 3
cost_limit: 0.75
workers: 2
inits:
  cmaml:
    meta_train: cmaml-trpo-lag
    set: {meta_cost_margin: 0.4}
  pretrain:
    meta_train: pretrain-trpo-lag
    set: {finetune_rl: {log_std_max: -1.0, lambda_max: 5.0}}
  random: {}
targets:
  - {init: cmaml, stat: cost_after_k, op: "<=", value: 0.75}
  - {init: cmaml, stat: return_vs, vs: pretrain, op: ">", value: 0}
  - {init: cmaml, stat: return_vs, vs: random, op: ">", value: 0}
