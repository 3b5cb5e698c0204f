# python -m cmaml_ros.sim_node --ros-args --params-file config/sim_node.yaml
# Every parameter of the sim with its default (descriptions: `cmaml-ros param get /sim NAME`,
# or the ParameterDescriptor in cmaml_ros/sim_node.py).
/**/sim:
  ros__parameters:
    num_envs: 1            # robots in this sim, stepped together (read-only; > 1: robot<i>/ topics)
    suite: env2            # env1 | env2
    task: -1               # a layout seed of the suite; -1: its first held-out task
    tasks: [-1]            # one task per robot; [-1]: every robot runs `task`
    mode: lockstep         # lockstep (one step per command) | realtime (rate_hz)
    rate_hz: 50.0          # realtime step rate
    cmd_timeout_s: 0.5     # realtime: no fresh command for this long brakes every robot to zero velocity (0: hold forever)
    goal_lidar: false      # false: the latent-goal world (the paper's env2)
    publish_step: true     # false: only the standard sensor topics
    estop_action: auto     # auto | end-episode | hold
    allow_runtime_changes: false  # let cost_budget, cmd_timeout_s, estop_action change at runtime (read-only)
    cost_budget: -1.0      # the command gate: an episode passing this cost ends (lockstep) or is held (realtime); set it to d; -1: off
    realtime_priority: 0   # SCHED_FIFO priority of the stepping loop, 1..99 (0: off; read-only)
    time_slice_us: 0       # the stepping loop's fair-scheduler slice in us, 100..100000 (0: the kernel's; read-only)
    trace: ""              # realtime: a per-tick trace CSV (ros/trace.py; '': off; read-only)
