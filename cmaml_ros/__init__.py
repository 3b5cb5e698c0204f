"""cmaml_ros: C-MAML meta reinforcement learning for a MuJoCo point robot, with ROS 2 nodes."""

import os

# mujoco's OpenGL renderer is not used here: layouts, episodes and curves are drawn with
# matplotlib. Left enabled, `import mujoco` on Linux loads glfw, which starts one Python
# subprocess per candidate library to read its version (about 0.2 s in every process that
# imports the world: each node, each CLI command, each worker). A MUJOCO_GL of the user's own
# (e.g. egl, for mujoco.Renderer in their code) is kept.
os.environ.setdefault("MUJOCO_GL", "disable")
