# python -m cmaml_ros.learner_node --ros-args --params-file config/learner_node.yaml
# Every parameter of the learner with its default (cmaml_ros/learner_node.py: LearnerParams).
/**/learner:
  ros__parameters:
    mode: "finetune"  # meta-train | finetune | deploy
    namespaces: [""]  # sim namespaces ('' = root)
    suite: "env2"  # the sims' task suite
    goal_lidar: false  # must match the sims
    init: "random"  # run dir / init checkpoint / random
    algo: "trpo-lag"  # trpo-lag | cpo (finetune)
    cost_limit: 5.0  # d
    steps_per_update: 2000  # env steps per sim per update
    updates: 5  # number of updates; 0 = until Ctrl-C
    action: false  # finetune: serve goals of the Finetune action on `finetune` (task, updates; feedback per update; cancel saves) instead of making `updates` updates at start
    signing_key: ""  # an Ed25519 private key (cmaml-ros keys new) to sign every published policy with
    trusted_keys: ""  # deploy: a file of trusted public keys; only policies they signed, newer than the last accepted, load ('': any valid policy)
    out: "runs/learner"  # checkpoints and logs
    resume: false  # continue the run whose checkpoint is in `out` (false: such an `out` is refused; true without a checkpoint: a fresh run)
    timeout_s: 5.0  # how long to wait for a sim frame
    seed: 0  # sampling seed
    meta_algo: "cmaml-trpo-lag"  # meta-train: cmaml-trpo-lag | cmaml-cpo | cmaml-trpo-lag-noeta | maml-trpo
    profile: "smoke"  # meta-train: profile name or YAML
    finetune_profile: ""  # finetune: adapt by this profile's fine-tuning rule (its multiplier and gains, cost margin, prefit critics), e.g. safe-quick; '' = plain TRPO-Lag settings
    meta_iterations: 0  # meta-train: iterations (0 = the profile's)
    discover_s: 2.0  # namespaces ['*']: how long to look on the graph for nodes named sim
    observe: "step"  # deploy: the observation from the sim's `step` message (step) or from the standard sensor topics imu, velocimeter, magnetometer, lidar/* matched by stamp (sensors)
    sensor_tolerance_s: 0.005  # observe sensors: stamps within this match
    act_during_update: "auto"  # keep driving the sims while an update runs: auto (when a sim is realtime) | true | false
    realtime_priority: 0  # SCHED_FIFO priority of the acting loop, 1..99 (0: off; refused: a warning)
    time_slice_us: 0  # the acting loop's fair-scheduler slice in us, 100..100000 (0: the kernel's; sched.py)
    trace: ""  # write a per-tick trace (frames taken, commands sent, the update) to this CSV
    update_in: "process"  # where an update runs while the sims are driven: process (its own, so it never takes the GIL from the acting loop) | thread
