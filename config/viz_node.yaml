# python -m cmaml_ros.viz_node --ros-args --params-file config/viz_node.yaml
# Generated from the node's parameter dataclass by `cmaml-ros reference --write`;
# edit the dataclass, not this file (a test checks that they agree).
/**/viz:
  ros__parameters:
    # address to bind (127.0.0.1: this machine only)
    host: 127.0.0.1
    # WebSocket port (Foxglove's default 8765; 0: any free port) [0 .. 65535]
    port: 8765
    # the sim to view ('' = root)
    sim_namespace: ''
    # topics to stream (relative to sim_namespace; /tf and /tf_static absolute); any of /tf,
    # /tf_static, pose, odom, lidar/goal, lidar/hazards, lidar/vases, cost, reward, markers,
    # robot_description, episode, estop, safety/status, safety/filter, safety/filter/markers,
    # sim/stats
    topics: [/tf, /tf_static, pose, odom, lidar/goal, lidar/hazards, lidar/vases, cost, markers, robot_description, estop, safety/status, safety/filter, safety/filter/markers]
    # outgoing messages queued per client before the oldest drop [1 .. inf]
    backlog: 1024
