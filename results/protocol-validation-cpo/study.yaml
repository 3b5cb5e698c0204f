name: protocol-validation-cpo
question: >-
  The CPO family's tuning for the frozen protocol, on the 19 validation tasks only, at
  d = 10 (the paper's CPO setting): each initialisation meta-trained (or pretrained) on the
  meta-train tasks with CPO as its inner optimiser and fine-tuned K = 20 CPO updates by the
  chosen rule (exploration noise bounded, log-std <= -1). Each family gets the same budget
  of variants: C-MAML-CPO with meta-training margin 0 or 0.4; CPO-pretrain with the
  meta-policy's noise at its default or lower (log_std_init -1); MAML (the MAML-TRPO init of
  protocol-validation, unconstrained, fine-tuned by CPO); random fine-tuned by CPO.
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_rl: {log_std_max: -1.0}
tasks: validation
steps: 20
seeds: 1
cost_limit: 10.0
workers: 2
inits:
  cmaml-cpo:
    meta_train: cmaml-cpo
    algo: cpo
  cmaml-cpo-m4:
    meta_train: cmaml-cpo
    algo: cpo
    set: {meta_cost_margin: 0.4}
  pretrain-cpo:
    meta_train: pretrain-cpo
    algo: cpo
  pretrain-cpo-s1:
    meta_train: pretrain-cpo
    algo: cpo
    set: {log_std_init: -1.0}
  maml-cpo:
    init: results/protocol-validation/maml-trpo/meta
    algo: cpo
  random-cpo:
    algo: cpo
targets:
  - {init: cmaml-cpo, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: cmaml-cpo, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: cmaml-cpo, stat: worst_median, op: "<=", value: 15.0}
  - {init: cmaml-cpo, stat: return_vs, vs: random-cpo, op: ">", value: 0}
  - {init: cmaml-cpo-m4, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: cmaml-cpo-m4, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: cmaml-cpo-m4, stat: worst_median, op: "<=", value: 15.0}
  - {init: cmaml-cpo-m4, stat: return_vs, vs: random-cpo, op: ">", value: 0}
