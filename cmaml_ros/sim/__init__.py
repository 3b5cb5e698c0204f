"""The sim node and its parts: `node` (the ROS node: topics, services, parameters), `params`
(its parameters), `fleet` (the B robots, episodes, e-stops and the cost gate), `fanout`
(every topic a frame goes out on), `loop` (lockstep or realtime stepping) and `realtime`
(the tick clock and command watchdog). Run it with `python -m cmaml_ros.sim_node`."""
