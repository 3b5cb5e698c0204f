"""`python -m cmaml_ros.deploy_node`: the deploy node (cmaml_ros/deploy/node.py, its parts beside it)."""

if __name__ == "__main__":
    from cmaml_ros.ros import boot

    boot.run("cmaml_ros.deploy.node")
