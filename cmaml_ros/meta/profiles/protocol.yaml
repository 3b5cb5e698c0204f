# The frozen protocol's C-MAML (results/protocol-test/study.yaml, init `cmaml`): safe-quick,
# meta-trained on the meta-train tasks only, with the meta-training margin and the bounded
# fine-tuning noise chosen on the validation tasks. The shipped model
# (cmaml_ros/models/cmaml-trpo-lag-protocol) was meta-trained with these settings, and
# `make demo` fine-tunes by them (finetune_profile:=protocol). A test checks that this file
# equals the frozen study's settings for that init.
base: safe-quick
name: protocol
meta_tasks: {value: meta-train, source: "results/protocol-validation: the validation tasks held out of meta-training"}
meta_cost_margin: {value: 0.4, source: "results/protocol-validation: cmaml-m4, the C-MAML family's winner"}
finetune_rl: {value: {log_std_max: -1.0}, source: "results/finetune-rules-validation: exploration noise bounded at log-std -1"}
