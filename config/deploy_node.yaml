# python -m cmaml_ros.deploy_node --ros-args --params-file config/deploy_node.yaml
# Generated from the node's parameter dataclass by `cmaml-ros reference --write`;
# edit the dataclass, not this file (a test checks that they agree).
/**/deploy:
  ros__parameters:
    # policy to deploy: a run directory, an init or a checkpoint; or `wander`, a scripted
    # explorer (ahead at a random speed in [0.3, 1], turning at random in [-0.8, 0.8]:
    # env.policies.Wanderer) that meets hazards on every layout, for recording a risk critic's
    # bags
    policy: ''
    # policy:=wander: the seed of its random draws [read-only]
    seed: 0
    # after this many commands the node stops the robot (a zero command) and ends with status 0,
    # as a recording run ends; 0: never [0 .. inf; read-only]
    max_commands: 0
    # the task suite the policy was trained for [env1 | env2 | goal1 | goal2]
    suite: env2
    # the policy sees the goal
    goal_lidar: false
    # a file of trusted Ed25519 public keys (cmaml-ros keys new): the `policy` checkpoint must
    # carry a signature by one of them (cmaml-ros keys sign), and only policy messages one of
    # them signed, newer than the last accepted, are hot-swapped in (refused ones are counted
    # and logged); '': any valid policy on the domain [read-only]
    trusted_keys: ''
    # what the policy observes: the sim's `step` message (step), or the standard sensor topics
    # imu, velocimeter, magnetometer and lidar/* matched by stamp (sensors), as a robot without
    # our message publishes them [step | sensors; read-only]
    observe: step
    # observe:=sensors: a frame's stamps match within this [0 .. 0.999; read-only]
    sensor_tolerance_s: 0.005
    # autostart: activate only once this many subscriptions have matched the command topic (e.g.
    # the sim and a recorder, so that a recording holds the first command), waiting at most 10
    # s, then activating with a warning; 0: at once [0 .. inf; read-only]
    min_subscribers: 0
    # configure and activate at start (as nav2's lifecycle manager autostart does); a policy
    # that does not load then ends the node with exit status 2 [read-only]
    autostart: false
