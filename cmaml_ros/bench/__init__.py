"""`cmaml-ros bench env|train|ros|bag|scale`: each benchmark times its subject against a
baseline run in the same command (figures are ratios or same-run rates, never timed tests):
`core` (the world and safe RL), `ros` (lockstep and realtime through ROS), `bag` (bags and
recording), `scale` (workers and Ray)."""
