# python -m cmaml_ros.learner_node --ros-args --params-file config/learner_node.yaml
# Generated from the node's parameter dataclass by `cmaml-ros reference --write`;
# edit the dataclass, not this file (a test checks that they agree).
/**/learner:
  ros__parameters:
    # what the learner does (deploying a policy is the deploy node's: deploy_node) [meta-train |
    # finetune]
    mode: finetune
    # sim namespaces ('' = root)
    namespaces: ['']
    # the sims' task suite
    suite: env2
    # must match the sims
    goal_lidar: false
    # run dir / init checkpoint / random
    init: random
    # finetune: the inner optimiser [trpo-lag | cpo]
    algo: trpo-lag
    # d [0 .. inf]
    cost_limit: 5.0
    # env steps per sim per update [1 .. inf]
    steps_per_update: 2000
    # number of updates; 0 = until Ctrl-C [0 .. inf]
    updates: 5
    # finetune: serve goals of the Finetune action on `finetune` (task, updates; feedback per
    # update; cancel saves) instead of making `updates` updates at start
    action: false
    # an Ed25519 private key (cmaml-ros keys new) to sign every published policy and every
    # checkpoint written with
    signing_key: ''
    # a file of trusted public keys: `init` must carry a signature by one of them ('': any valid
    # checkpoint)
    trusted_keys: ''
    # checkpoints and logs ('': a new runs/learner_YYYY_MM_DD-HH_MM_SS each run, as rosbag2
    # names its bags)
    out: ''
    # continue the run whose checkpoint is in `out` (false: such an `out` is refused; true
    # without a checkpoint: a fresh run; needs `out`)
    resume: false
    # how long to wait for a sim frame
    timeout_s: 5.0
    # sampling seed
    seed: 0
    # meta-train: the algorithm [cmaml-trpo-lag | cmaml-cpo | cmaml-trpo-lag-noeta | maml-trpo]
    meta_algo: cmaml-trpo-lag
    # meta-train: profile name or YAML
    profile: smoke
    # finetune: adapt by this profile's fine-tuning rule (its multiplier and gains, cost margin,
    # prefit critics), e.g. safe-quick; '' = plain TRPO-Lag settings
    finetune_profile: ''
    # meta-train: iterations (0 = the profile's)
    meta_iterations: 0
    # namespaces ['*']: how long to look on the graph for nodes named sim
    discover_s: 2.0
    # namespaces ['*']: stop looking as soon as this many sims are found (0: look for all of
    # discover_s) [0 .. inf]
    min_sims: 0
    # keep driving the sims while an update runs: auto (when a sim is realtime), true, false
    # [auto | true | false]
    act_during_update: auto
    # SCHED_FIFO priority of the acting loop, 1..99 (0: off; refused: a warning) [0 .. 99]
    realtime_priority: 0
    # the acting loop's fair-scheduler time slice in us, 100..100000 (Linux >= 6.12, no
    # privilege needed; the update process keeps the kernel's): the loop may preempt CPU-bound
    # work when it wakes (no effect measured here: docs/ros.md); 0: the kernel's
    time_slice_us: 0
    # write a per-tick trace (frames taken, commands sent, the update) to this CSV
    trace: ''
    # where an update runs while the sims are driven: process (its own, so it never takes the
    # GIL from the acting loop) or thread [process | thread]
    update_in: process
