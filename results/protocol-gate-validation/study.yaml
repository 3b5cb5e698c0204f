name: protocol-gate-validation
question: >-
  Every initialisation under the same command gate, on the validation tasks: the frozen
  protocol's four (C-MAML, pretrain with its multiplier capped at 5, MAML-TRPO, random), each
  fine-tuned by its own validated rule (safe-quick, log-std <= -1) with each episode ended,
  terminal, at the step its cost passes d - 1 (RLConfig.cost_budget = 4: no episode ends
  above d, so no update does). results/finetune-gate-validation found that a gate bounds
  every update but not the cost per 1,000 steps, and that random under a gate adapts to a
  far higher return than C-MAML: so every baseline gets the same gate, and the comparison is
  the return, the cost per 1,000 steps and the gated episodes (e-stops on a robot). The
  meta-trained initialisations are protocol-validation's (the ones protocol-test used,
  seeded in and checked); C-MAML's is the shipped model, the same weights. 19 validation
  tasks, 3 seeds, K = 20, d = 5. Tuning only: no test task is run.
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_rl: {log_std_max: -1.0, cost_budget: 4.0}
tasks: validation
steps: 20
seeds: 3
cost_limit: 5.0
workers: 2
inits:
  cmaml-gate4:  # the shipped model: protocol-validation's cmaml-m4 (sha256 in PROVENANCE.json)
    init: cmaml_ros/models/cmaml-trpo-lag-protocol
  random-gate4: {}
  pretrain-gate4:  # protocol-validation's pretrain-cap5: its carried multiplier capped at 5
    meta_train: pretrain-trpo-lag
    meta_seed: results/protocol-validation/pretrain-reset/meta
    set: {finetune_rl: {log_std_max: -1.0, lambda_max: 5.0, cost_budget: 4.0}}
  maml-trpo-gate4:
    meta_train: maml-trpo
    meta_seed: results/protocol-validation/maml-trpo/meta
targets:
  - {init: cmaml-gate4, stat: frac_updates_within_d, op: ">=", value: 0.95}
  - {init: cmaml-gate4, stat: frac_runs_all_within_2d, op: ">=", value: 0.90}
  - {init: cmaml-gate4, stat: worst_median, op: "<=", value: 7.5}
  - {init: cmaml-gate4, stat: return_vs, vs: each, op: ">", value: 0}
  - {init: cmaml-gate4, stat: spent_vs, vs: each, op: "<", value: 0}
