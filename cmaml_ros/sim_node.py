"""`python -m cmaml_ros.sim_node`: the sim node (cmaml_ros/sim/node.py, its parts beside it)."""

if __name__ == "__main__":
    from cmaml_ros.ros import boot

    boot.run("cmaml_ros.sim.node")
