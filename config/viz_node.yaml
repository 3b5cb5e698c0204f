# python -m cmaml_ros.viz_node --ros-args --params-file config/viz_node.yaml
# (the fields of viz_node.VizParams; a test checks that this file lists them)
/**/viz:
  ros__parameters:
    host: 127.0.0.1     # address to bind (127.0.0.1: this machine only; the stream is open)
    port: 8765          # WebSocket port (Foxglove's default; 0: any free port)
    sim_namespace: ""   # the sim to view ('' = root)
    topics: [/tf, /tf_static, pose, odom, lidar/goal, lidar/hazards, lidar/vases, cost, markers, robot_description, estop, safety/status]
    backlog: 1024       # outgoing messages queued per client before the oldest drop
