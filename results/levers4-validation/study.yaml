name: levers4-validation
question: >-
  The rest of issue 45's levers, screened as levers-validation is (the 19 validation tasks,
  one meta-training seed each, noeta-validation's fine-tuning rule at KL 0.01): C-MAML's meta
  multipliers by the paper's dual ascent (plain gradient steps, no cap) instead of a PID pinned
  at its cap of 5; MAML-TRPO (a FOMAML-TRPO) given the inner-loop choice that made a
  meta-policy gain from adaptation (inner steps of KL 0.05), beside MAML-TRPO as it was; and
  meta-training long enough to leave the low-return regime (250 meta-iterations, about 10M env
  steps, 3.3x the others) for the KL-0.05 no-eta meta-learner and for pretraining at the same
  budget. A screen, not a method-level claim: a lever that wins here is then run at 3 seeds.
profile: safe-quick
set:
  meta_tasks: meta-train
  finetune_lambda: carry
  finetune_rl: {log_std_max: -1.0, lambda_max: 5.0, target_kl: 0.01}
  meta_cost_margin: 0.4
tasks: validation
steps: 20
seeds: 1
cost_limit: 5.0
workers: 2
inits:
  cmaml-dual:  # the meta lambda and eta by dual ascent (SGD at lambda_lr / eta_lr), uncapped
    meta_train: cmaml-trpo-lag
    set: {meta_multiplier: sgd, meta_multiplier_max: null}
  maml:  # MAML-TRPO (first-order, one inner step of KL 0.01): the baseline of the next
    meta_train: maml-trpo
  maml-kl05:  # MAML-TRPO with inner steps of KL 0.05, as noeta-kl05
    meta_train: maml-trpo
    set: {rl: {target_kl: 0.05}}
  noeta-kl05-long:  # noeta-kl05 meta-trained for 250 iterations (about 10M env steps)
    meta_train: cmaml-trpo-lag-noeta
    set: {rl: {target_kl: 0.05}, meta_iterations: 250}
  pretrain-long:  # pretraining at the same budget (250 epochs)
    meta_train: pretrain-trpo-lag
    set: {pretrain_epochs: 250}
