"""The learner node and its parts: `node` (the ROS node), `params` (its parameters),
`vector_env` (a VectorEnv whose step goes through the sims' topics), `task_pool` (C-MAML's
inner loops on the sims), `finetune_action` (fine-tuning as a ROS 2 action) and `counts` (what
its table counts, the safety monitor's e-stops included). The algorithms themselves are the
ROS-free `meta/` and `rl/`. Run it with `python -m cmaml_ros.learner_node`."""
