name: levers-validation
question: >-
  Issue 45's levers of the meta-objective, screened on the 19 validation tasks at one
  meta-training seed each (seed 0, so each pairs with noeta-validation's noeta-s0 or cmaml-s0,
  the same seed without the lever): does the lever make the meta-policy gain from adaptation
  (the probe) and adapt to a higher return at no more cost (fine-tuning by
  noeta-validation's one rule)? A screen, not a method-level claim: a lever that wins here is
  then run at 3 seeds.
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
  noeta-kl05:  # inner steps of KL 0.05 (5x); fine-tuning keeps its rule (KL 0.01)
    meta_train: cmaml-trpo-lag-noeta
    set:
      rl: {target_kl: 0.05}
      finetune_rl: {log_std_max: -1.0, lambda_max: 5.0, target_kl: 0.01}
  cmaml-stdc:  # cost advantages standardised in the outer Lagrangian and eta gradients
    meta_train: cmaml-trpo-lag
    set: {meta_cost_adv: standardise}
  noeta-metanorm:  # the inner steps keep theta's normaliser (the outer step under it)
    meta_train: cmaml-trpo-lag-noeta
    set: {inner_obs_norm: meta}
  noeta-n3:  # three inner steps (the meta-gradient after the third)
    meta_train: cmaml-trpo-lag-noeta
    set: {inner_steps: 3}
