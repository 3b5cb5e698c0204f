"""The deploy node and its parts: `node` (a lifecycle node that runs a trained policy),
`params` (its parameters) and `sensors` (the observation from standard sensor topics). Run it
with `python -m cmaml_ros.deploy_node`."""
