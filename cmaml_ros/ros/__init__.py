"""ROS 2 plumbing every node shares (the nodes' own parts are in sim/, learner/, deploy/; the
CLI's graph tools in cli/graph/): `session` (a node's life: signals, readiness line, inbox,
rate-limited logs), `boot` (the signal handler a node installs before its slow imports),
`calls` (service calls with a bound, spinning, the one ToolError), `params` (a node's
parameters as one dataclass), `procs` (starting and ending node processes in an isolated
domain), `sched`, `trace` and `launch`. Nothing in the ROS-free core (env, rl, meta) imports
it."""
