name: levers3-validation
question: >-
  The meta-gradient itself, screened as levers-validation is (validation tasks, one
  meta-training seed, noeta-validation's fine-tuning rule): no-eta C-MAML with MAML's
  second-order term through the inner step (`meta_gradient: hessian`), and with it and the
  E-MAML sampling term together (`full`). Does a gradient that sees how theta shapes the
  adaptation make the meta-policy gain from it?
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_lambda: carry
  finetune_rl: {log_std_max: -1.0, lambda_max: 5.0}
  meta_cost_margin: 0.4
tasks: validation
steps: 20
seeds: 1
cost_limit: 5.0
workers: 2
inits:
  noeta-hessian:
    meta_train: cmaml-trpo-lag-noeta
    set: {meta_gradient: hessian}
  noeta-full:
    meta_train: cmaml-trpo-lag-noeta
    set: {meta_gradient: full}
