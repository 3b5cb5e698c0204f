"""The graph tools of `cmaml-ros` (what PyPI lacks of the `ros2` CLI): `tools` (topic, param,
service, interface, lifecycle and action clients), `discovery` (the graph as one process
sees it), `daemon` (one long-lived process that keeps discovering) and `rows` (how nodes and
topics are printed)."""
