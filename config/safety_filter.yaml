# python -m cmaml_ros.safety_filter --ros-args --params-file config/safety_filter.yaml
# Generated from the node's parameter dataclass by `cmaml-ros reference --write`;
# edit the dataclass, not this file (a test checks that they agree).
/**/safety_filter:
  ros__parameters:
    # lidar: brake and turn away from the nearest hazard or vase ahead; critic: a risk critic
    # from bags; critic-lidar: the critic decides when, the lidar rule's manoeuvre what [lidar |
    # critic | critic-lidar; read-only]
    rule: lidar
    # rule critic: the risk critic file (train-critic --target risk) [read-only]
    critic: ''
    # rule critic: replace a command whose risk is above this [0 .. 1; read-only]
    threshold: 0.5
    # rule critic: replacement commands judged [1 .. 1024; read-only]
    candidates: 16
    # rule critic: the seed of the random candidates [read-only]
    seed: 0
    # rule lidar: how far outside an object's cost radius it acts (m) [0 .. 5; read-only]
    margin_m: 0.4
    # the world of the observations [env1 | env2 | goal1 | goal2; read-only]
    suite: env2
    # whether the observations carry the goal lidar [read-only]
    goal_lidar: false
    # the robot whose commands it filters ('' = root) [read-only]
    sim_namespace: ''
    # the sim's robots: 1 filters cmd_vel_raw -> cmd_vel on step frames; more filters
    # cmd_batch_raw -> cmd_batch on step_batch frames (no markers) [1 .. 4096; read-only]
    num_envs: 1
    # a command whose frame has not come within this long is sent as a stop (s) [0 .. 10]
    obs_timeout_s: 0.5
