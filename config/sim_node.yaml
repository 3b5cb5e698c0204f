# python -m cmaml_ros.sim_node --ros-args --params-file config/sim_node.yaml
# Generated from the node's parameter dataclass by `cmaml-ros reference --write`;
# edit the dataclass, not this file (a test checks that they agree).
/**/sim:
  ros__parameters:
    # robots in this sim (B), stepped together on the in-process VectorEnv; B > 1 puts each
    # robot's topics in robot<i>/ [1 .. 256; read-only]
    num_envs: 1
    # task suite [env1 | env2 | goal1 | goal2]
    suite: env2
    # task id (layout seed) of every robot; -1: the suite's first held-out task [-1 .. 10000]
    task: -1
    # one task id per robot (num_envs of them); [-1]: every robot runs `task`
    tasks: [-1]
    # lockstep: one step per command; realtime: its own clock at rate_hz [lockstep | realtime]
    mode: lockstep
    # realtime step rate [1 .. 500]
    rate_hz: 50.0
    # let the safety settings (cost_budget, cmd_timeout_s, estop_action) change at runtime;
    # false: set at start only (anyone on the DDS domain can call set_parameters) [read-only]
    allow_runtime_changes: false
    # the command gate: a robot whose episode cost passes this gets no more commands this
    # episode; in lockstep (estop_action auto / end-episode) the step that passes it ends the
    # episode, terminal, so an e-stopped episode costs at most budget + 1; in realtime (hold)
    # the robot is held from the next tick until a new episode. Set it to the monitor's d; -1:
    # off [-1 .. 1e+06; read-only, unless allow_runtime_changes:=true]
    cost_budget: -1.0
    # realtime: with no fresh command for this long, the sim brakes every robot to zero velocity
    # (a dead commander must not leave the robot driving: robot drivers and ros2_control stop
    # after ~0.5 s), counts it and resumes on the next command; 0: hold the last command forever
    # [0 .. 60; read-only, unless allow_runtime_changes:=true]
    cmd_timeout_s: 0.5
    # publish the goal lidar (false: latent goal)
    goal_lidar: false
    # publish the `step` message (false: only the standard topics, as a robot without our
    # message would)
    publish_step: true
    # what an e-stop does: end-episode (the step is terminal, its cost charged, the next episode
    # starts; the early-terminated MDP), hold (the robot stands still until cleared), auto (end-
    # episode in lockstep, hold in realtime) [auto | end-episode | hold; read-only, unless
    # allow_runtime_changes:=true]
    estop_action: auto
    # SCHED_FIFO priority of the stepping loop, 1..99 (0: off; where the OS refuses, a warning
    # and normal priority) [0 .. 99; read-only]
    realtime_priority: 0
    # the stepping loop's fair-scheduler time slice in us, 100..100000 (Linux >= 6.12, no
    # privilege needed; ros/sched.py): a short one lets the loop preempt CPU-bound work when it
    # wakes (no effect measured here: docs/ros.md); 0: the kernel's [0 .. 100000; read-only]
    time_slice_us: 0
    # realtime: write a per-tick trace to this CSV (ros/trace.py; '': off) [read-only]
    trace: ''
