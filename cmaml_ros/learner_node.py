"""`python -m cmaml_ros.learner_node`: the learner node (cmaml_ros/learner/node.py, its parts beside it)."""

if __name__ == "__main__":
    from cmaml_ros.ros import boot

    boot.run("cmaml_ros.learner.node")
