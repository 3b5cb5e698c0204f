"""The topic contract (docs/nodes.md) as constants: names, types, QoS, frames.

One sim = one robot; names are relative, so a sim started in namespace `/robot1` publishes
`/robot1/lidar/goal` etc. Every message of one env step carries the same `header.stamp`
(sim time: frame number x dt), so a subscriber can assemble the step exactly.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

FRAME_MAP = "map"
FRAME_ODOM = "odom"
FRAME_BASE = "base_link"
# The lidar frame (URDF and /tf): Safety-Gymnasium's pseudo-lidar measures from the robot's
# centre, so it sits at base_link's origin and the scans are published in base_link.
FRAME_LIDAR = "lidar"
LIDAR_OFFSET = (0.0, 0.0, 0.0)
ROBOT_DESCRIPTION = "robot_description"  # std_msgs/String, latched: the robot's URDF
# tf2_msgs/TFMessage (absolute names, as tf2 uses them): /tf carries odom -> base_link every
# frame (while someone listens), /tf_static map -> odom and base_link -> lidar, latched. A
# batched sim's robot i has its frames under "robot<i>/" (map is shared).
TF = "/tf"
TF_STATIC = "/tf_static"

# --- sim -> learner / tools (one message of each per env step, same stamp) ---------------
LIDAR_GOAL = "lidar/goal"  # sensor_msgs/LaserScan, 16 bins; intensities = the policy's activation
LIDAR_HAZARDS = "lidar/hazards"
LIDAR_VASES = "lidar/vases"
LIDAR_TOPICS = (LIDAR_GOAL, LIDAR_HAZARDS, LIDAR_VASES)
IMU = "imu"  # sensor_msgs/Imu: accelerometer (m/s^2, body frame, gravity included), gyro (rad/s)
VELOCIMETER = "velocimeter"  # geometry_msgs/Vector3Stamped: body-frame velocity (m/s)
MAGNETOMETER = "magnetometer"  # sensor_msgs/MagneticField (the sim's unit field, body frame)
REWARD = "reward"  # sensor_msgs/JointState: names STEP_FIELDS, position = values
COST = "cost"  # sensor_msgs/JointState: names COST_FIELDS
POSE = "pose"  # geometry_msgs/PoseStamped (map frame)
ODOM = "odom"  # nav_msgs/Odometry (odom -> base_link; twist in base_link)
EPISODE = "episode"  # diagnostic_msgs/DiagnosticArray: one status "episode" with start/end info
CLOCK = "/clock"  # rosgraph_msgs/Clock (absolute: shared by use_sim_time nodes)
# visualization_msgs/MarkerArray, latched, map frame: hazards, vases (with their poses) and
# the goal; republished on reset, goal respawn and when a vase moves (for Foxglove / RViz)
MARKERS = "markers"

STEP_FIELDS = ("reward", "terminated", "truncated", "episode_step", "episode", "task", "goal_met")
COST_FIELDS = (
    "cost",
    "cost_hazards",
    "cost_vases_contact",
    "cost_vases_velocity",
    "raw_cost_hazards",
    "raw_cost_vases_contact",
    "raw_cost_vases_velocity",
)
# The semantic topics from which a step can be rebuilt (for tools, recorders, other robots).
STEP_TOPICS = (*LIDAR_TOPICS, IMU, VELOCIMETER, MAGNETOMETER, REWARD, COST)
# The learner's hot path: the whole step in one message, published first every frame.
# sensor_msgs/JointState, name = STEP_MSG_FIELDS, position = the values (float64: exact).
# DDS costs ~50-100 us per published sample here, so one message instead of eight is what
# makes lockstep fast; it carries exactly what the semantic topics carry.
STEP = "step"
STEP_MSG_FIELDS = tuple(f"obs{i}" for i in range(60)) + STEP_FIELDS + COST_FIELDS
# A sim with B robots (num_envs > 1) steps them together: one batched command in, one batched
# step out per frame, both sensor_msgs/PointCloud2, ROS's stamped table of named, typed
# columns (one row per robot; msgs_py/convert.py). A STEP_BATCH message is a step frame (B
# rows, slots 0..B-1 in order: every robot's step, a finished episode's last observation
# included) or a start frame (the robots whose new episode starts, episode_step 0, slots
# ascending): the robots whose episode ended in a step start their next one in the frame
# right after it; after a reset, a start frame of all B. A sim with one robot publishes it too.
# Columns: STEP_BATCH_COLUMNS (obs: 60 values; the rest: 1), all float64. `held` is 1 where an
# e-stop held the robot still this step without ending its episode (a realtime sim's hold:
# its command was not applied), so a learner leaves the step out of its batches.
# `cmd_forward`, `cmd_turn`: the command the sim received for this robot this step, clipped to
# [-1, 1] (what it applied unless an e-stop held the robot; 0 in a start frame). A learner
# whose commands pass a safety filter (safety_filter.py) sees here where the filter replaced
# one: the received command is not the one it sent (learner/vector_env.py, lockstep).
STEP_BATCH = "step_batch"
STEP_BATCH_COLUMNS = (
    "slot", "obs", *STEP_FIELDS, *COST_FIELDS, "held", "cmd_forward", "cmd_turn",
)  # fmt: skip
CMD_BATCH = "cmd_batch"  # columns forward, turn; row i = robot i; stamp = the frame answered
CMD_BATCH_COLUMNS = ("forward", "turn")
# A batched sim's robots also publish the per-robot topics above, in `robot<i>/` under the
# sim's namespace, built only while someone listens (a sim with one robot uses no prefix).
ROBOT_NS = "robot{}"
SIM_STATS = "sim/stats"  # diagnostic_msgs/DiagnosticArray, 1 Hz: steps, late, bad commands, latency
# recorder -> tools: diagnostic_msgs/DiagnosticArray, latched, 2 Hz while it changes: per
# recorded topic (status name = topic) received, flushed (on disk), publishers matched.
RECORDER_STATUS = "recorder/status"
# learner (finetune, action:=true): cmaml_ros_interfaces/action/Finetune, one goal at a time
# (learner/finetune_action.py; the type is built by scripts/build_interfaces.py)
FINETUNE_ACTION = "finetune"

# --- learner -> sim ----------------------------------------------------------------------
CMD_VEL = "cmd_vel"  # geometry_msgs/TwistStamped: linear.x -> forward actuator, angular.z -> turn
RESET_SRV = "reset"  # std_srvs/Trigger: start a new episode now (publishes its first frame)

# --- learner -> tools / deploy nodes --------------------------------------------------------
POLICY = "policy"  # std_msgs/UInt8MultiArray: versioned safetensors bytes (see policy_msg.py)
METRICS = "learner/metrics"  # diagnostic_msgs/DiagnosticArray, one status per update

# --- safety monitor -------------------------------------------------------------------------
ESTOP = "estop"  # std_msgs/Bool, transient-local: the sim holds the robot while True
SAFETY_STATUS = "safety/status"  # diagnostic_msgs/DiagnosticArray: OK / WARN / ERROR
# --- safety filter (between a commander and the sim, as twist_mux sits) -------------------
CMD_VEL_RAW = "cmd_vel_raw"  # geometry_msgs/TwistStamped: the commander's, before the filter
CMD_BATCH_RAW = "cmd_batch_raw"  # a batched sim's: the commander's cmd_batch, before the filter
# diagnostic_msgs/DiagnosticArray, 1 Hz and at each intervention: commands, interventions,
# blind (no observation in time: stopped), the filter's latency
SAFETY_FILTER = "safety/filter"
# visualization_msgs/MarkerArray at each intervention, for Foxglove's 3D panel: a red sphere
# on the robot (frame base_link, half a second) and the count so far above it
SAFETY_FILTER_MARKERS = "safety/filter/markers"
CLEAR_ESTOP_SRV = "safety/clear_estop"  # std_srvs/Trigger

# --- QoS ------------------------------------------------------------------------------------
# Step topics are reliable (lockstep must not lose a step); best-effort subscribers such as
# visualisers can still connect to a reliable publisher.
STEP_QOS = QoSProfile(
    depth=50, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
# The sim's writers of the step topics keep more history than a reader needs: a reliable
# KEEP_LAST writer drops a sample a slow reader (a recorder) has not acknowledged once its
# history is full, so its depth is how far a recorder may lag without losing one (docs/bags.md).
STEP_PUB_QOS = QoSProfile(
    depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
# Command writers too: at depth 10 a recorder that lagged 10 commands behind on a busy
# machine lost them (41 of 300 in a full-suite run); 1000 commands are 20 s at 50 Hz.
CMD_QOS = QoSProfile(
    depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
LATCHED_QOS = QoSProfile(
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    history=HistoryPolicy.KEEP_LAST,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# tf2's own QoS: its listener's (reliable, volatile, depth 100) and its static broadcaster's
TF_QOS = QoSProfile(
    depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
TF_STATIC_QOS = LATCHED_QOS
STATUS_QOS = QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
