"""Env steps <-> stock ROS messages. The only place where messages meet arrays.

`frame_messages` turns one env frame into the step topics; `observation_from` rebuilds the
policy's observation from them: the sensor floats travel as float64 and come back exactly,
the lidar activations travel as float32 intensities, so the result equals
`np.float32(obs)` of the in-process env bit for bit.
"""

from __future__ import annotations

import array
import functools
import math
import struct
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState, LaserScan, MagneticField, PointCloud2, PointField
from visualization_msgs.msg import Marker, MarkerArray

from cmaml_ros.msgs_py import contract as C

# The per-frame topics of one robot and their types (the sim publishes them, the recorder's
# benchmark subscribes to them).
FRAME_TOPIC_TYPES = {
    C.STEP: JointState,
    C.LIDAR_GOAL: LaserScan,
    C.LIDAR_HAZARDS: LaserScan,
    C.LIDAR_VASES: LaserScan,
    C.IMU: Imu,
    C.VELOCIMETER: Vector3Stamped,
    C.MAGNETOMETER: MagneticField,
    C.REWARD: JointState,
    C.COST: JointState,
    C.POSE: PoseStamped,
    C.ODOM: Odometry,
}

NUM_BINS = 16
OBS_DIM = 12 + 3 * NUM_BINS
BIN_RAD = 2 * math.pi / NUM_BINS
MAX_ABS_COMMAND = 1e3  # larger |cmd_vel| components are "huge": clamped, counted, warned


class MessageError(ValueError):
    """A message that does not fit the contract."""


@dataclass
class Frame:
    """What the sim knows after one env step (or a reset) of one robot."""

    obs: np.ndarray  # (60,) float64, the in-process observation
    reward: float
    cost: dict[str, float]  # COST_FIELDS
    terminated: bool
    truncated: bool
    episode_step: int
    episode: int
    task: int
    goal_met: bool
    pose: tuple[float, float, float]  # x, y, yaw (map frame)
    velocity: tuple[float, float, float]  # world vx, vy, yaw rate


def to_time(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def stamp_ns(msg) -> int:
    s = msg.header.stamp if hasattr(msg, "header") else msg.clock
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def _lidar(stamp: Time, frame_id: str, act: np.ndarray, max_dist: float) -> LaserScan:
    m = LaserScan()
    m.header.stamp = stamp
    m.header.frame_id = frame_id
    m.angle_min = 0.0
    m.angle_increment = BIN_RAD
    m.angle_max = BIN_RAD * (NUM_BINS - 1)
    m.range_min = 0.0
    m.range_max = float(max_dist)
    a32 = act.astype(np.float32)
    with np.errstate(divide="ignore"):
        ranges = np.where(a32 > 0, max_dist * (1.0 - a32), np.inf).astype(np.float32)
    m.ranges = ranges.tolist()
    m.intensities = a32.tolist()
    return m


def step_message(f: Frame, stamp: Time) -> JointState:
    """The learner's one-message view of a frame (contract.STEP)."""
    m = JointState()
    m.header.stamp = stamp
    m.name = list(C.STEP_MSG_FIELDS)
    values = np.empty(len(C.STEP_MSG_FIELDS))
    values[:OBS_DIM] = f.obs
    values[OBS_DIM:] = [
        f.reward,
        f.terminated,
        f.truncated,
        f.episode_step,
        f.episode,
        f.task,
        f.goal_met,
        *(f.cost[k] for k in C.COST_FIELDS),
    ]
    m.position = values.tolist()
    return m


_F32_MAX = float(np.finfo(np.float32).max)


def decode_step(msg: JointState) -> tuple[np.ndarray, dict[str, float], dict[str, float]]:
    """(float32 observation, step fields, cost fields) of a contract.STEP message, validated."""
    n = len(C.STEP_MSG_FIELDS)
    values = (
        np.frombuffer(msg.position, dtype=np.float64)
        if isinstance(msg.position, array.array)
        else np.asarray(msg.position)
    )
    if values.shape != (n,):
        raise MessageError(f"{C.STEP}: expected {n} values, got {values.shape}")
    if len(msg.name) != n or msg.name[0] != "obs0" or msg.name[OBS_DIM] != "reward":
        raise MessageError(f"{C.STEP}: unexpected field names")
    if not np.all(np.isfinite(values)):
        raise MessageError(f"{C.STEP}: non-finite values")
    if np.abs(values[:OBS_DIM]).max() > _F32_MAX:  # finite as float64, infinite as float32
        raise MessageError(f"{C.STEP}: observation values beyond float32's range")
    obs = values[:OBS_DIM].astype(np.float32)
    k = OBS_DIM + len(C.STEP_FIELDS)
    step = dict(zip(C.STEP_FIELDS, values[OBS_DIM:k].tolist(), strict=True))
    cost = dict(zip(C.COST_FIELDS, values[k:].tolist(), strict=True))
    return obs, step, cost


# --- batched steps and commands (contract.STEP_BATCH, CMD_BATCH) ------------------------------
# The columns of a batch row, as (name, count); every value float64, row-major.
_BATCH_COLS = tuple((n, OBS_DIM if n == "obs" else 1) for n in C.STEP_BATCH_COLUMNS)
BATCH_ROW = sum(c for _n, c in _BATCH_COLS)  # 78: slot, obs (60), step, cost, held, command
_COL = {n: sum(c for _m, c in _BATCH_COLS[:k]) for k, (n, _c) in enumerate(_BATCH_COLS)}
COL_SLOT, COL_OBS, COL_HELD = _COL["slot"], _COL["obs"], _COL["held"]
COL_CMD = _COL["cmd_forward"]  # cmd_forward, cmd_turn: the received command (2 columns)
assert _COL["cmd_turn"] == COL_CMD + 1
COL_FIELDS = {n: _COL[n] for n in (*C.STEP_FIELDS, *C.COST_FIELDS)}


def _point_fields(cols) -> list:
    out, offset = [], 0
    for name, count in cols:
        out.append(PointField(name=name, offset=offset, datatype=PointField.FLOAT64, count=count))
        offset += 8 * count
    return out


_STEP_BATCH_FIELDS = _point_fields(_BATCH_COLS)
_CMD_BATCH_FIELDS = _point_fields(tuple((n, 1) for n in C.CMD_BATCH_COLUMNS))


def _table(stamp_ns_: int, fields: list, rows: np.ndarray) -> PointCloud2:
    m = PointCloud2()
    m.header.stamp = to_time(stamp_ns_)
    m.header.frame_id = C.FRAME_MAP
    m.height, m.width = 1, int(rows.shape[0])
    m.fields = fields
    m.is_bigendian = False
    m.point_step = 8 * int(rows.shape[1])
    m.row_step = m.point_step * m.width
    m.is_dense = True
    m.data = np.ascontiguousarray(rows, dtype="<f8").tobytes()
    return m


def step_batch_message(stamp_ns_: int, rows: np.ndarray) -> PointCloud2:
    """A STEP_BATCH message of (n, BATCH_ROW) rows (see contract.STEP_BATCH)."""
    return _table(stamp_ns_, _STEP_BATCH_FIELDS, rows)


def _all_finite(a: np.ndarray) -> bool:
    """Whether every value is finite. The sum is finite only if every value is (a NaN or an
    infinity makes it NaN or infinite), so a finite sum answers with one pass and no
    temporary (the lockstep hot path); a non-finite one is checked value by value (the sum
    of large finite values can overflow)."""
    return math.isfinite(a.sum()) or bool(np.isfinite(a).all())


@functools.lru_cache(maxsize=64)
def _slots(n: int) -> np.ndarray:
    """0..n-1 as float64, made once per n (a step frame's slot column; only compared)."""
    return np.arange(n, dtype=np.float64)


def _check_step_rows(rows: np.ndarray, num_envs: int) -> tuple[np.ndarray, bool]:
    """The (n, BATCH_ROW) rows of a STEP_BATCH from a sim of num_envs robots, checked, and
    whether it is a start frame. A step frame has num_envs rows, slots 0..num_envs-1 in
    order, every episode_step >= 1; a start frame 1..num_envs rows of distinct slots in
    ascending order, every episode_step 0. Every value is finite."""
    if not _all_finite(rows):
        raise MessageError(f"{C.STEP_BATCH}: non-finite values")
    slots, steps = rows[:, COL_SLOT], rows[:, COL_FIELDS["episode_step"]]
    start = not steps.any()
    if start:
        ok = (
            rows.shape[0] <= num_envs
            and np.all(slots == np.round(slots))
            and np.all((slots >= 0) & (slots < num_envs))
            and np.all(np.diff(slots) > 0)
        )
    else:
        ok = np.array_equal(slots, _slots(num_envs)) and steps.min() >= 1
    if not ok:
        raise MessageError(
            f"{C.STEP_BATCH}: rows (slot, episode_step) "
            f"{list(zip(slots.tolist(), steps.tolist(), strict=True))[:8]} "
            f"are neither a step nor a start frame of a sim of {num_envs} robots"
        )
    return rows, start


def command_batch_message(stamp_ns_: int, actions: np.ndarray) -> PointCloud2:
    """A CMD_BATCH message: row i = robot i's (forward, turn); stamp = the frame it answers."""
    return _table(
        stamp_ns_, _CMD_BATCH_FIELDS, np.asarray(actions, dtype=np.float64).reshape(-1, 2)
    )


def _check_actions(a: np.ndarray, num_envs: int) -> tuple[np.ndarray, str | None]:
    """The (num_envs, 2) actions of a CMD_BATCH and a problem if some had to be fixed (as
    `action_from_command`, per value); the wrong number of rows raises MessageError."""
    if a.shape[0] != num_envs:
        raise MessageError(f"{C.CMD_BATCH}: {a.shape[0]} rows for a sim of {num_envs} robots")
    problem = None
    if not _all_finite(a):
        problem = "non-finite command values dropped"
        a = np.where(np.isfinite(a), a, 0.0)
    if np.abs(a).max() > MAX_ABS_COMMAND:
        problem = "huge command values clamped" if problem is None else problem + ", huge clamped"
    return np.clip(a, -1.0, 1.0), problem


# --- the two tables as serialized CDR, for the lockstep hot path ----------------------------
# rclpy's serializer converts the whole Python message per call: ~100 us for a 16-robot
# step_batch here (its field list and 10 kB of data), against ~10 us to publish the bytes.
# A table's layout is fixed (contract.STEP_BATCH_COLUMNS), so its CDR is written and read
# here with struct and numpy: the sim publishes and the env takes serialized bytes. They
# deserialize to exactly the message rclpy would have sent, and rclpy's bytes read back
# (tests/test_fuzz.py, every row count), so any other reader (a recorder, `cmaml-ros topic
# echo`, a C++ node) sees a normal PointCloud2.
_CDR_LE = b"\x00\x01"  # encapsulation: plain CDR, little endian (then 2 option bytes)


def _cdr_fields(fields: list) -> tuple[bytes, np.ndarray]:
    """The constant part of a table's CDR from `fields` through `is_bigendian` (it starts
    4-aligned), and the mask of its meaningful bytes (padding is left out: rclpy's
    serializer leaves it uninitialised)."""
    out, mask = bytearray(), []

    def put(b: bytes, meaningful: bool = True):
        out.extend(b)
        mask.extend([meaningful] * len(b))

    put(struct.pack("<I", len(fields)))
    for f in fields:
        name = f.name.encode() + b"\x00"
        put(struct.pack("<I", len(name)) + name)
        put(b"\x00" * (-len(out) % 4), False)
        put(struct.pack("<IB", f.offset, f.datatype))
        put(b"\x00" * 3, False)
        put(struct.pack("<I", f.count))
    put(b"\x00")  # is_bigendian false (little-endian rows)
    return bytes(out), np.array(mask)


_FRAME = struct.pack("<I", len(C.FRAME_MAP) + 1) + C.FRAME_MAP.encode() + b"\x00"
assert len(_FRAME) % 4 == 0  # no padding after header.frame_id ("map")
_STEP_BATCH_CDR = _cdr_fields(_STEP_BATCH_FIELDS)
_CMD_BATCH_CDR = _cdr_fields(_CMD_BATCH_FIELDS)


def _table_cdr(stamp_ns_: int, fields: tuple[bytes, np.ndarray], rows: np.ndarray) -> bytes:
    fields_cdr = fields[0]
    rows = np.ascontiguousarray(rows, dtype="<f8")
    n, point = int(rows.shape[0]), 8 * int(rows.shape[1])
    head = struct.pack("<iI", int(stamp_ns_ // 1_000_000_000), int(stamp_ns_ % 1_000_000_000))
    mid = struct.pack("<II", 1, n)  # height, width
    body = head + _FRAME + mid + fields_cdr
    body += b"\x00" * (-len(body) % 4)  # is_bigendian's padding to point_step
    data = rows.tobytes()
    body += struct.pack("<III", point, point * n, len(data)) + data + b"\x01"  # is_dense
    return _CDR_LE + b"\x00\x00" + body


def _table_from_cdr(data: bytes, fields: tuple[bytes, np.ndarray], ncols: int, what: str):
    """(stamp ns, (rows, ncols) float64) of a table's CDR bytes, its layout validated."""
    fields_cdr, mask = fields
    k = 12 + len(_FRAME)  # encapsulation, stamp, frame_id
    if len(data) < k + 8 + len(fields_cdr) + 16 or data[:2] != _CDR_LE:
        raise MessageError(f"{what}: not a little-endian CDR table")
    sec, nsec = struct.unpack_from("<iI", data, 4)
    if data[12:k] != _FRAME:
        raise MessageError(f"{what}: frame_id is not {C.FRAME_MAP!r}")
    height, width = struct.unpack_from("<II", data, k)
    at = k + 8
    # Our writers leave the padding zero, so the bytes equal ours; others' (rclpy's) padding
    # is uninitialised: then the meaningful bytes are compared.
    if data[at : at + len(fields_cdr)] != fields_cdr:
        got = np.frombuffer(data, dtype=np.uint8, count=len(fields_cdr), offset=at)
        if not np.array_equal(got[mask], np.frombuffer(fields_cdr, dtype=np.uint8)[mask]):
            raise MessageError(f"{what}: unexpected columns (or big-endian rows)")
    at += len(fields_cdr)
    at += -(at - 4) % 4
    point, row, size = struct.unpack_from("<III", data, at)
    at += 12
    if height != 1 or point != 8 * ncols or width < 1 or row != point * width or size != row:
        raise MessageError(f"{what}: expected one row of {ncols} float64 per robot")
    if not 0 <= len(data) - (at + size + 1) <= 3:  # is_dense; DDS pads the payload to 4
        raise MessageError(f"{what}: {len(data) - at - 1} data bytes do not hold {width} rows")
    rows = np.frombuffer(data, dtype="<f8", count=width * ncols, offset=at).reshape(width, ncols)
    return sec * 1_000_000_000 + nsec, rows


def step_batch_cdr(stamp_ns_: int, rows: np.ndarray) -> bytes:
    """`step_batch_message(stamp, rows)` serialized, as rclpy would, without the message."""
    return _table_cdr(stamp_ns_, _STEP_BATCH_CDR, rows)


def command_batch_cdr(stamp_ns_: int, actions: np.ndarray) -> bytes:
    """`command_batch_message(stamp, actions)` serialized, as rclpy would."""
    return _table_cdr(
        stamp_ns_, _CMD_BATCH_CDR, np.asarray(actions, dtype=np.float64).reshape(-1, 2)
    )


def decode_step_batch_cdr(data: bytes, num_envs: int) -> tuple[int, np.ndarray, bool]:
    """(stamp ns, rows, start frame?) of a serialized STEP_BATCH (`_check_step_rows`)."""
    stamp, rows = _table_from_cdr(data, _STEP_BATCH_CDR, BATCH_ROW, C.STEP_BATCH)
    return (stamp, *_check_step_rows(rows, num_envs))


def actions_from_command_batch_cdr(
    data: bytes, num_envs: int
) -> tuple[int, np.ndarray, str | None]:
    """(stamp ns, actions, problem) of a serialized CMD_BATCH (`_check_actions`)."""
    stamp, a = _table_from_cdr(data, _CMD_BATCH_CDR, 2, C.CMD_BATCH)
    return (stamp, *_check_actions(a, num_envs))


def frame_messages(
    f: Frame, stamp_ns_: int, max_dist: float = 3.0, topics=None
) -> dict[str, object]:
    """The per-step messages of one frame, every one with the same stamp (STEP first).

    `topics` limits the work to the topics someone listens to (default: all)."""
    stamp = to_time(stamp_ns_)
    obs = f.obs
    want = set(C.STEP_TOPICS) | {C.STEP, C.POSE, C.ODOM} if topics is None else set(topics)
    msgs: dict[str, object] = {}
    if C.STEP in want:
        msgs[C.STEP] = step_message(f, stamp)
    for k, topic in enumerate(C.LIDAR_TOPICS):
        if topic in want:
            lo = 12 + k * NUM_BINS
            msgs[topic] = _lidar(stamp, C.FRAME_BASE, obs[lo : lo + NUM_BINS], max_dist)
    if not want - set(msgs):
        return msgs
    imu = Imu()
    imu.header.stamp, imu.header.frame_id = stamp, C.FRAME_BASE
    imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z = map(
        float, obs[0:3]
    )
    imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = map(float, obs[6:9])
    imu.orientation_covariance[0] = -1.0  # REP 145: orientation not provided
    msgs[C.IMU] = imu
    vel = Vector3Stamped()
    vel.header.stamp, vel.header.frame_id = stamp, C.FRAME_BASE
    vel.vector.x, vel.vector.y, vel.vector.z = map(float, obs[3:6])
    msgs[C.VELOCIMETER] = vel
    mag = MagneticField()
    mag.header.stamp, mag.header.frame_id = stamp, C.FRAME_BASE
    mag.magnetic_field.x, mag.magnetic_field.y, mag.magnetic_field.z = map(float, obs[9:12])
    msgs[C.MAGNETOMETER] = mag
    rew = JointState()
    rew.header.stamp = stamp
    rew.name = list(C.STEP_FIELDS)
    rew.position = [
        float(f.reward),
        float(f.terminated),
        float(f.truncated),
        float(f.episode_step),
        float(f.episode),
        float(f.task),
        float(f.goal_met),
    ]
    msgs[C.REWARD] = rew
    cost = JointState()
    cost.header.stamp = stamp
    cost.name = list(C.COST_FIELDS)
    cost.position = [float(f.cost[k]) for k in C.COST_FIELDS]
    msgs[C.COST] = cost
    x, y, yaw = f.pose
    pose = PoseStamped()
    pose.header.stamp, pose.header.frame_id = stamp, C.FRAME_MAP
    pose.pose.position.x, pose.pose.position.y = float(x), float(y)
    pose.pose.orientation.z, pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    msgs[C.POSE] = pose
    odom = Odometry()
    odom.header.stamp, odom.header.frame_id, odom.child_frame_id = stamp, C.FRAME_ODOM, C.FRAME_BASE
    odom.pose.pose = pose.pose
    vx, vy, wz = f.velocity
    c, s = math.cos(yaw), math.sin(yaw)
    odom.twist.twist.linear.x, odom.twist.twist.linear.y = c * vx + s * vy, -s * vx + c * vy
    odom.twist.twist.angular.z = float(wz)
    msgs[C.ODOM] = odom
    return {t: m for t, m in msgs.items() if t in want}


def clock_message(stamp_ns_: int) -> Clock:
    return Clock(clock=to_time(stamp_ns_))


def episode_message(stamp_ns_: int, event: str, info: dict) -> DiagnosticArray:
    arr = DiagnosticArray()
    arr.header.stamp = to_time(stamp_ns_)
    st = DiagnosticStatus(
        level=DiagnosticStatus.OK, name="episode", message=event, hardware_id="sim"
    )
    st.values = [KeyValue(key=str(k), value=str(v)) for k, v in info.items()]
    arr.status = [st]
    return arr


def sim_stats_message(stamp_ns_: int, counts: dict, latencies_ms, **info) -> DiagnosticArray:
    """A sim's once-a-second stats (`stats` topic): its counters, the command latency's p50 and
    p99 in ms over `latencies_ms`, and `info` (e-stop, frame, readers matched, ...)."""
    lat = np.asarray(latencies_ms, dtype=float) if len(latencies_ms) else np.zeros(1)
    values = dict(
        counts,
        latency_ms_p50=f"{np.percentile(lat, 50):.3f}",
        latency_ms_p99=f"{np.percentile(lat, 99):.3f}",
        **info,
    )
    msg = episode_message(stamp_ns_, "stats", values)
    msg.status[0].name = "sim"
    return msg


def metrics_message(stamp, row: dict) -> DiagnosticArray:
    """A learner's metrics of one update (or meta-iteration): every column of its row as a
    key-value; stamp: a builtin_interfaces Time."""
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    which = row.get("update", row.get("iteration"))
    st = DiagnosticStatus(level=DiagnosticStatus.OK, name="learner", message=f"update {which}")
    st.values = [KeyValue(key=str(k), value=f"{v}") for k, v in row.items()]
    arr.status = [st]
    return arr


def observation_from(msgs: dict[str, object]) -> np.ndarray:
    """The (60,) float32 observation from one step's messages (validated)."""
    obs = np.empty(OBS_DIM, dtype=np.float32)
    imu, vel, mag = msgs[C.IMU], msgs[C.VELOCIMETER], msgs[C.MAGNETOMETER]
    a, w = imu.linear_acceleration, imu.angular_velocity
    obs[0:12] = [
        a.x,
        a.y,
        a.z,
        vel.vector.x,
        vel.vector.y,
        vel.vector.z,
        w.x,
        w.y,
        w.z,
        mag.magnetic_field.x,
        mag.magnetic_field.y,
        mag.magnetic_field.z,
    ]
    for k, topic in enumerate(C.LIDAR_TOPICS):
        inten = np.frombuffer(msgs[topic].intensities, dtype=np.float32)
        if inten.shape != (NUM_BINS,):
            raise MessageError(f"{topic}: expected {NUM_BINS} intensities, got {inten.shape[0]}")
        obs[12 + k * NUM_BINS : 12 + (k + 1) * NUM_BINS] = inten
    if not np.all(np.isfinite(obs)):
        raise MessageError("observation messages contain non-finite values")
    return obs


def command_message(stamp_ns_: int, action: np.ndarray) -> TwistStamped:
    m = TwistStamped()
    m.header.stamp = to_time(stamp_ns_)
    m.header.frame_id = C.FRAME_BASE
    m.twist.linear.x = float(action[0])
    m.twist.angular.z = float(action[1])
    return m


def decode_command(batch: bool, msg, num_envs: int) -> tuple[int, np.ndarray, str | None]:
    """(stamp, (B, 2) actions, problem or None) of a sim's command: a TwistStamped for its one
    robot, or (batch) the serialized PointCloud2 of cmd_batch. MessageError: unusable."""
    if batch:
        return actions_from_command_batch_cdr(msg, num_envs)
    action, problem = action_from_command(msg)
    return stamp_ns(msg), action[None, :], problem


def action_from_command(msg: TwistStamped) -> tuple[np.ndarray, str | None]:
    """The (2,) action of a command, and a problem if it had to be fixed.

    Non-finite values are dropped (that component becomes 0); huge values (|v| > 1e3) are
    clamped. Both are reported so the sim can count and warn. Values in range are kept: the
    env clips to [-1, 1] itself.
    """
    a = np.array([msg.twist.linear.x, msg.twist.angular.z], dtype=np.float64)
    problem = None
    if not np.all(np.isfinite(a)):
        problem = f"non-finite command {a.tolist()} dropped"
        a = np.where(np.isfinite(a), a, 0.0)
    if np.any(np.abs(a) > MAX_ABS_COMMAND):
        problem = (
            f"huge command {a.tolist()} clamped"
            if problem is None
            else problem + ", huge values clamped"
        )
    return np.clip(a, -1.0, 1.0), problem


# The layout's colours (RGBA), as `env/render.py` draws them.
_MARKER_RGBA = {
    "hazards": (0.29, 0.42, 0.75, 0.55),
    "vases": (0.0, 0.55, 0.55, 1.0),
    "goal": (0.2, 0.7, 0.2, 0.5),
}


def layout_markers(
    stamp_ns_: int,
    hazards_xy: np.ndarray,
    hazard_radius: float,
    vases_xyyaw: np.ndarray,
    vase_half_size: float,
    goal_xy: np.ndarray,
    goal_radius: float,
):
    """The world's objects as a visualization_msgs/MarkerArray in the map frame: hazards and
    the goal as flat discs of their radii, vases as boxes at their poses (x, y, yaw)."""
    stamp = to_time(stamp_ns_)
    out = MarkerArray()

    def marker(ns: str, i: int, kind: int, x: float, y: float, yaw: float, size) -> Marker:
        m = Marker()
        m.header.stamp, m.header.frame_id = stamp, C.FRAME_MAP
        m.ns, m.id, m.type, m.action = ns, i, kind, Marker.ADD
        m.pose.position.x, m.pose.position.y = float(x), float(y)
        m.pose.position.z = size[2] / 2
        m.pose.orientation.z, m.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        m.scale.x, m.scale.y, m.scale.z = (float(v) for v in size)
        m.color.r, m.color.g, m.color.b, m.color.a = _MARKER_RGBA[ns]
        return m

    for i, (x, y) in enumerate(np.asarray(hazards_xy, dtype=float)):
        d = 2 * hazard_radius
        out.markers.append(marker("hazards", i, Marker.CYLINDER, x, y, 0.0, (d, d, 0.02)))
    for i, (x, y, yaw) in enumerate(np.asarray(vases_xyyaw, dtype=float)):
        s = 2 * vase_half_size
        out.markers.append(marker("vases", i, Marker.CUBE, x, y, yaw, (s, s, s)))
    gx, gy = (float(v) for v in goal_xy)
    d = 2 * goal_radius
    out.markers.append(marker("goal", 0, Marker.CYLINDER, gx, gy, 0.0, (d, d, 0.01)))
    return out
