"""ROS 2 plumbing shared by the nodes, the CLI, the demo, the benchmarks and the tests:
`session` (a node's life: signals, readiness line, inbox, rate-limited logs), `boot` (the
signal handler a node installs before its slow imports), `procs` (starting and ending node
processes in an isolated domain), `clients` (graph, topic and parameter clients: the `ros2`
CLI this project provides), `vector_env` (a vector env over sim topics) and `task_pool`
(C-MAML's inner loops on the sims). Nothing in the ROS-free core (env, rl, meta) imports it."""
