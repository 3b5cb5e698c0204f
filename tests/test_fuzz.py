"""Bad bytes survived: a seeded fuzzer on every decoder a message or file reaches.

Each case mutates a valid input (truncation, flipped bytes, inserted or overwritten runs) and
feeds it to the decoder; the outcome must be a result or the decoder's own clear error
(a ValueError subclass with a message), never another exception, a hang or a changed policy.
Our own fuzzer rather than Hypothesis: the cases are seeded and counted, and the mutations are
the byte-level ones a torn file or a bad link produces. Case counts are in the README.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from cmaml_ros.bags.dataset import parse_joint_state, parse_twist_stamped
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import MessageError, action_from_command, decode_step

CASES = 1000


def mutate(data: bytes, rng: np.random.Generator) -> bytes:
    """One random byte-level corruption of `data`."""
    b = bytearray(data)
    op = rng.integers(5)
    if op == 0 or not b:  # torn: cut at a random offset
        return bytes(b[: rng.integers(len(b) + 1)])
    if op == 1:  # a few flipped bytes
        for i in rng.integers(len(b), size=rng.integers(1, 8)):
            b[i] ^= int(rng.integers(1, 256))
        return bytes(b)
    if op == 2:  # random bytes inserted
        i = int(rng.integers(len(b) + 1))
        return bytes(b[:i] + rng.bytes(int(rng.integers(1, 64))) + b[i:])
    if op == 3:  # a run overwritten with 0x00 / 0xFF / random
        i, n = int(rng.integers(len(b))), int(rng.integers(1, 256))
        fill = [b"\0" * n, b"\xff" * n, rng.bytes(n)][int(rng.integers(3))]
        b[i : i + n] = fill[: len(b) - i]
        return bytes(b)
    i, j = sorted(rng.integers(len(b) + 1, size=2))  # a slice removed
    return bytes(b[:i] + b[j:])


def _step_raw() -> bytes:
    from rclpy.serialization import serialize_message

    from cmaml_ros.msgs_py.convert import Frame, step_message, to_time

    cost = dict.fromkeys(C.COST_FIELDS, 0.0)
    f = Frame(np.linspace(-1, 1, 60), 0.5, cost, False, False, 3, 1, 7, False, (0, 0, 0), (0, 0, 0))
    return serialize_message(step_message(f, to_time(123_456_789)))


def test_cdr_step_and_command_parsers_survive_bad_bytes():
    from rclpy.serialization import serialize_message

    from cmaml_ros.msgs_py.convert import command_message

    rng = np.random.default_rng(0)
    raws = [_step_raw(), serialize_message(command_message(5, np.array([0.3, -0.2])))]
    outcomes = {"parsed": 0, "rejected": 0}
    for k in range(2 * CASES):
        raw = mutate(raws[k % 2], rng)
        try:
            if k % 2 == 0:
                view = parse_joint_state(raw)
                try:
                    decode_step(view)  # the validation every step frame goes through
                except MessageError:
                    pass
            else:
                _stamp, a = parse_twist_stamped(raw)
                assert a.shape == (2,)
            outcomes["parsed"] += 1
        except MessageError as e:
            assert str(e)
            outcomes["rejected"] += 1
    assert outcomes["rejected"] > 0 and sum(outcomes.values()) == 2 * CASES, outcomes


def _table_rows(n: int, rng) -> np.ndarray:
    from cmaml_ros.msgs_py.convert import BATCH_ROW, COL_FIELDS, COL_SLOT

    rows = rng.normal(size=(n, BATCH_ROW))
    rows[:, COL_SLOT] = np.arange(n)
    rows[:, COL_FIELDS["episode_step"]] = 3
    return rows


def test_the_table_cdr_codec_is_rclpys_serialization():
    """The lockstep hot path writes and reads step_batch / cmd_batch CDR itself: the bytes it
    writes deserialize (rclpy) to the very message, and it reads what rclpy writes."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import PointCloud2

    from cmaml_ros.msgs_py import convert as cv

    rng = np.random.default_rng(1)
    for n in (1, 2, 3, 7, 16, 64):
        stamp = int(rng.integers(0, 2**60))  # (sec fits an int32)
        rows, acts = _table_rows(n, rng), rng.uniform(-1, 1, (n, 2))
        msg, cmd = cv.step_batch_message(stamp, rows), cv.command_batch_message(stamp, acts)
        assert deserialize_message(cv.step_batch_cdr(stamp, rows), PointCloud2) == msg
        assert deserialize_message(cv.command_batch_cdr(stamp, acts), PointCloud2) == cmd
        got_stamp, got, start = cv.decode_step_batch_cdr(serialize_message(msg), n)
        assert got_stamp == stamp and np.array_equal(got, rows) and not start
        got_stamp, a, problem = cv.actions_from_command_batch_cdr(serialize_message(cmd), n)
        assert got_stamp == stamp and np.array_equal(a, acts) and problem is None
    # another table's bytes, another robot count, big-endian rows: clear errors
    data = cv.command_batch_cdr(5, acts)
    with pytest.raises(MessageError, match="unexpected columns"):
        cv.decode_step_batch_cdr(data, n)
    with pytest.raises(MessageError, match="rows for a sim of"):
        cv.actions_from_command_batch_cdr(data, n + 1)
    msg.is_bigendian = True
    with pytest.raises(MessageError):
        cv.decode_step_batch_cdr(serialize_message(msg), n)


# convert._all_finite sums first (the hot path's one pass): values whose sum overflows, or an
# infinity of each sign, make numpy warn there, and these tests feed it exactly those.
SUM_OVERFLOWS = pytest.mark.filterwarnings(
    "ignore:overflow encountered in reduce:RuntimeWarning",
    "ignore:invalid value encountered in reduce:RuntimeWarning",
)


@SUM_OVERFLOWS
def test_table_readers_tell_huge_finite_values_from_non_finite_ones():
    """The readers' finiteness check takes the sum first: values whose sum overflows are
    still finite (huge commands clamped, not dropped); a NaN or an infinity is not."""
    from cmaml_ros.msgs_py import convert as cv

    huge = np.full((4, 2), 1e308)
    _s, a, problem = cv.actions_from_command_batch_cdr(cv.command_batch_cdr(1, huge), 4)
    assert np.array_equal(a, np.ones((4, 2))) and problem == "huge command values clamped"
    for bad in (np.nan, np.inf, -np.inf):
        acts = huge.copy()
        acts[2, 1] = bad
        _s, a, problem = cv.actions_from_command_batch_cdr(cv.command_batch_cdr(1, acts), 4)
        assert a[2, 1] == 0.0 and problem.startswith("non-finite command values dropped")
    rows = _table_rows(3, np.random.default_rng(3))
    rows[:, cv.COL_OBS] = 1e308
    assert np.array_equal(cv.decode_step_batch_cdr(cv.step_batch_cdr(1, rows), 3)[1], rows)
    rows[1, cv.COL_OBS + 1] = np.nan
    with pytest.raises(MessageError, match="non-finite"):
        cv.decode_step_batch_cdr(cv.step_batch_cdr(1, rows), 3)


@SUM_OVERFLOWS
def test_table_cdr_readers_survive_bad_bytes():
    from cmaml_ros.msgs_py import convert as cv

    rng = np.random.default_rng(2)
    raws = [cv.step_batch_cdr(9, _table_rows(4, rng)), cv.command_batch_cdr(9, np.zeros((4, 2)))]
    outcomes = {"parsed": 0, "rejected": 0}
    for k in range(2 * CASES):
        raw = mutate(raws[k % 2], rng)
        try:
            if k % 2 == 0:
                _s, rows, _start = cv.decode_step_batch_cdr(raw, 4)
                assert rows.shape[1] == cv.BATCH_ROW and np.isfinite(rows).all()
            else:
                _s, a, _p = cv.actions_from_command_batch_cdr(raw, 4)
                assert a.shape == (4, 2) and np.all(np.abs(a) <= 1.0)
            outcomes["parsed"] += 1
        except MessageError as e:
            assert str(e)
            outcomes["rejected"] += 1
    assert outcomes["rejected"] > CASES // 2 and sum(outcomes.values()) == 2 * CASES, outcomes


def test_step_messages_with_bad_contents_are_rejected_not_crashed():
    from sensor_msgs.msg import JointState

    rng = np.random.default_rng(1)
    n = len(C.STEP_MSG_FIELDS)
    rejected = 0
    for _ in range(CASES):
        m = JointState()
        names = list(C.STEP_MSG_FIELDS)
        if rng.random() < 0.3:
            rng.shuffle(names)
        m.name = names[: rng.integers(n + 1)] if rng.random() < 0.3 else names
        values = rng.normal(size=int(rng.integers(n - 2, n + 3)) if rng.random() < 0.3 else n)
        if rng.random() < 0.3:
            values[rng.integers(len(values))] = [np.nan, np.inf, -np.inf][rng.integers(3)]
        m.position = values.tolist()
        try:
            obs, _step, _cost = decode_step(m)
            assert obs.shape == (60,) and np.all(np.isfinite(obs))
        except MessageError:
            rejected += 1
    assert 0 < rejected < CASES


def test_a_step_observation_beyond_float32_is_rejected_not_made_infinite():
    """A value finite as float64 but beyond float32's range was cast to an infinite
    observation (numpy warning "overflow encountered in cast") that passed the validation."""
    from sensor_msgs.msg import JointState

    m = JointState()
    m.name = list(C.STEP_MSG_FIELDS)
    for big in (1e39, -1e300):
        values = np.zeros(len(C.STEP_MSG_FIELDS))
        values[7] = big
        m.position = values.tolist()
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            with pytest.raises(MessageError, match="beyond float32"):
                decode_step(m)
    values[7] = 3e38  # within float32's range: kept
    m.position = values.tolist()
    assert decode_step(m)[0][7] == np.float32(3e38)


def test_commands_of_any_value_give_a_bounded_finite_action():
    from geometry_msgs.msg import TwistStamped

    rng = np.random.default_rng(2)
    specials = [np.nan, np.inf, -np.inf, 1e308, -1e308, 0.0, 5e-324]
    for _ in range(CASES):
        m = TwistStamped()
        m.twist.linear.x, m.twist.angular.z = (
            float(rng.choice(specials)) if rng.random() < 0.5 else float(rng.normal(0, 1e4))
            for _ in range(2)
        )
        a, _problem = action_from_command(m)
        assert a.shape == (2,) and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)


def _fuzz_policy_loads(good, load, rng, accepted_check=None) -> int:
    """Feed CASES mutations of the policy message `good` to `load(target, msg)`: each is
    rejected with a message and the policy untouched, or loads (then `accepted_check`
    runs on the target). Returns how many were rejected."""
    from cmaml_ros.msgs_py.policy_msg import PolicyMessageError
    from cmaml_ros.rl.nets import GaussianPolicy

    target = GaussianPolicy(60, 2)
    before = {k: v.clone() for k, v in target.state_dict().items()}
    rejected = 0
    for _ in range(CASES):
        msg = type(good)()
        msg.data = mutate(bytes(good.data), rng)
        try:
            load(target, msg)  # a mutation that kept the message valid (e.g. a no-op cut)
            if accepted_check is not None:
                accepted_check(target)
            before = {k: v.clone() for k, v in target.state_dict().items()}
        except PolicyMessageError as e:
            assert str(e)
            rejected += 1
            after = target.state_dict()
            assert all(torch.equal(before[k], after[k]) for k in before), "policy untouched"
    return rejected


def test_policy_messages_survive_bad_bytes_and_leave_the_policy_as_it_was():
    from cmaml_ros.msgs_py.policy_msg import encode, load_into
    from cmaml_ros.rl.nets import GaussianPolicy

    rng = np.random.default_rng(3)
    good = encode(GaussianPolicy(60, 2), update=4)
    assert _fuzz_policy_loads(good, load_into, rng) > 0.9 * CASES


def test_checkpoints_survive_bad_bytes(tmp_path):
    from cmaml_ros.rl import checkpoint

    rng = np.random.default_rng(4)
    state = {"agent": {"w": torch.arange(12.0).reshape(3, 4)}, "iteration": 3, "note": "x"}
    base = tmp_path / "good" / "checkpoint"
    checkpoint.save(base, state)
    st, js = checkpoint.paths(base)
    files = {"st": st.read_bytes(), "js": js.read_bytes()}
    rejected = 0
    for k in range(CASES // 2):
        d = tmp_path / f"c{k}"
        d.mkdir()
        which = "st" if k % 2 else "js"
        for name, p in (("st", st), ("js", js)):
            data = mutate(files[name], rng) if name == which else files[name]
            (d / p.name).write_bytes(data)
        try:
            got = checkpoint.load(d / "checkpoint")
            assert isinstance(got, dict)
        except checkpoint.CheckpointError as e:
            assert str(e)
            rejected += 1
    assert rejected > 0


def test_profiles_survive_bad_text(tmp_path):
    from cmaml_ros.meta.profiles import PROFILE_DIR, load_profile

    rng = np.random.default_rng(5)
    text = (PROFILE_DIR / "smoke.yaml").read_bytes()
    rejected = 0
    for k in range(CASES // 2):
        p = tmp_path / f"p{k}.yaml"
        p.write_bytes(mutate(text, rng))
        try:
            load_profile(p)
        except ValueError as e:
            assert str(e)
            rejected += 1
    assert rejected > 0


def _small_bag(path):
    from rclpy.serialization import serialize_message

    from cmaml_ros.bags.mcap_io import BagWriter
    from cmaml_ros.msgs_py.convert import command_message

    w = BagWriter(path, chunk_bytes=4000)
    s = w.add_topic("/step", "sensor_msgs/msg/JointState", [])
    c = w.add_topic("/cmd_vel", "geometry_msgs/msg/TwistStamped", [])
    raw = _step_raw()
    for i in range(40):
        w.write(s, 1_000_000_000 + 2 * i, raw)
        w.write(c, 1_000_000_001 + 2 * i, serialize_message(command_message(i, np.zeros(2))))
    w.close()
    (f,) = path.glob("*.mcap")
    return f


@pytest.mark.timeout(300)
def test_mcap_files_truncated_or_corrupted_anywhere_give_data_or_a_clear_error(tmp_path):
    from cmaml_ros.bags.dataset import iter_episodes
    from cmaml_ros.bags.info import BagError, bag_info
    from cmaml_ros.bags.mcap_io import iter_messages

    rng = np.random.default_rng(6)
    good = _small_bag(tmp_path / "good").read_bytes()
    outcomes = {"read": 0, "error": 0, "short": 0}
    for k in range(CASES // 2):
        d = tmp_path / f"b{k}"
        d.mkdir()
        (d / "b_0.mcap").write_bytes(mutate(good, rng))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # recovery warnings are the expected outcome
                n = sum(1 for _ in iter_messages(d))
                info = bag_info(d)
                list(iter_episodes(d, complete_only=False))
            assert n <= 80 and info["messages"] <= 80, "never more than was written"
            outcomes["read"] += 1
            outcomes["short"] += n < 80
        except BagError as e:
            assert str(e)
            outcomes["error"] += 1
    # Most corruptions are recovered up to the damage (the reader's recovery path), the
    # rest are a clear BagError; none is a crash.
    assert outcomes["read"] + outcomes["error"] == CASES // 2 and outcomes["short"] > 0, outcomes


def test_signed_policy_messages_survive_bad_bytes_and_only_the_intact_one_loads(tmp_path):
    """A trusted deployer's guard: a mutated signed message is refused (the policy untouched),
    or what it loads is exactly what was signed."""
    from cmaml_ros.msgs_py.policy_msg import PolicyGuard, encode, load_into
    from cmaml_ros.rl.nets import GaussianPolicy
    from cmaml_ros.signing import load_signing_key, load_trusted, new_keypair

    key, pub = new_keypair(tmp_path / "k")
    signed = GaussianPolicy(60, 2)
    good = encode(signed, update=4, signer=load_signing_key(key))
    trusted = load_trusted(pub)

    def same_as_signed(target):  # what loads is what was signed
        for k, v in signed.state_dict().items():
            assert torch.equal(target.state_dict()[k], v)

    rejected = _fuzz_policy_loads(
        good,
        lambda target, msg: load_into(target, msg, PolicyGuard(trusted)),  # no replay order
        np.random.default_rng(13),
        same_as_signed,
    )
    assert rejected > 0.95 * CASES


def test_study_files_survive_bad_text(tmp_path):
    from cmaml_ros.studies.study import StudyError, load_study

    text = (
        b"name: tiny\nprofile: smoke\ntasks: validation\nsteps: 2\nseeds: 1\n"
        b"inits:\n  random: {}\n  cmaml: {meta_train: cmaml-trpo-lag, set: {meta_iterations: 1}}\n"
        b"targets:\n  - {init: cmaml, stat: return_vs, vs: random, op: '>', value: 0}\n"
    )
    rng = np.random.default_rng(14)
    rejected = 0
    for k in range(CASES // 2):
        p = tmp_path / f"s{k}.yaml"
        p.write_bytes(mutate(text, rng))
        try:
            load_study(p)
        except StudyError as e:
            assert str(e)
            rejected += 1
    assert rejected > 0


def test_launch_files_survive_bad_text(tmp_path):
    """A mutated launch file is a LaunchError with its reason, or a launch that loads (never
    another exception); a loaded one names only this project's executables."""
    from cmaml_ros.ros.launch import EXECUTABLES, LaunchError, load_launch

    (tmp_path / "p.yaml").write_text("/**/sim:\n  ros__parameters: {task: 3}\n")
    text = (
        b"launch:\n- arg: {name: task, default: '5'}\n- arg: {name: viz, default: 'false'}\n"
        b"- node:\n    pkg: cmaml_ros\n    exec: sim_node\n    name: sim\n    param:\n"
        b"    - {from: p.yaml}\n    - {name: task, value: $(var task)}\n"
        b"- node: {pkg: cmaml_ros, exec: viz_node, name: viz, if: $(var viz)}\n"
        b"- node:\n    pkg: cmaml_ros\n    exec: learner_node\n    remap:\n"
        b"    - {from: cmd_vel, to: /x/cmd_vel}\n    on_exit: shutdown\n"
    )
    rng = np.random.default_rng(15)
    rejected = loaded = 0
    for k in range(CASES // 2):
        p = tmp_path / f"l{k}.launch.yaml"
        p.write_bytes(mutate(text, rng))
        try:
            launch = load_launch(p)
        except LaunchError as e:
            assert str(e)
            rejected += 1
            continue
        loaded += 1
        assert all(n.exec in EXECUTABLES for n in launch.nodes)
    assert rejected > 0 and loaded > 0


def test_the_foxglove_server_survives_bad_client_messages(ros):
    """Garbage text and binary frames, and malformed protocol messages, from a WebSocket client:
    the viz node keeps serving (a fresh client still subscribes and receives)."""
    import json
    import re

    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    _, procs = ros
    procs.wait_ready(
        procs.start("cmaml_ros.sim_node", "--ros-args", "-p", "task:=1", "-p", "mode:=realtime")
    )
    viz = procs.start("cmaml_ros.viz_node", "--ros-args", "-p", "port:=0", "-p", "topics:=['pose']")
    procs.wait_ready(viz)
    out = procs.outputs[viz.pid]
    assert out.wait_for("foxglove server on ws://", 60)
    port = int(re.search(r"ws://[\d.]+:(\d+)", out.text()).group(1))
    url, proto = f"ws://127.0.0.1:{port}", ["foxglove.sdk.v1"]
    rng = np.random.default_rng(16)
    good = json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 1}]}).encode()
    for k in range(60):
        try:
            with connect(url, subprotocols=proto, open_timeout=30, close_timeout=2) as ws:
                bad = mutate(good, rng)
                ws.send(bad if k % 2 else bad.decode("utf-8", "replace"))
                ws.send(bytes(rng.integers(0, 256, size=int(rng.integers(1, 64)), dtype=np.uint8)))
        except (ConnectionClosed, OSError):
            pass  # the server may close a connection that breaks the protocol
        assert viz.poll() is None, out.text()[-2000:]
    with connect(url, subprotocols=proto, open_timeout=30) as ws:
        channels = {}
        while "/pose" not in channels:
            msg = json.loads(ws.recv(timeout=30))
            if msg["op"] == "advertise":
                channels.update({c["topic"]: c["id"] for c in msg["channels"]})
        ws.send(
            json.dumps(
                {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channels["/pose"]}]}
            )
        )
        frame = ws.recv(timeout=60)
        while isinstance(frame, str):
            frame = ws.recv(timeout=60)
        assert frame[0] == 1 and int.from_bytes(frame[1:5], "little") == 7


def test_signed_checkpoints_load_only_intact_under_bad_bytes(tmp_path):
    """Any change to either file or to the signature: refused with a reason, never loaded."""
    from cmaml_ros.rl import checkpoint
    from cmaml_ros.signing import load_signing_key, load_trusted, new_keypair

    rng = np.random.default_rng(5)
    key, pub = new_keypair(tmp_path / "k")
    trusted = load_trusted(pub)
    base = tmp_path / "good" / "init"
    checkpoint.save(base, {"agent": {"w": torch.arange(6.0)}}, signer=load_signing_key(key))
    names = [p.name for p in (*checkpoint.paths(base), checkpoint.sig_path(base))]
    files = {n: (base.parent / n).read_bytes() for n in names}
    loaded = 0
    for k in range(CASES // 2):
        d = tmp_path / f"c{k}"
        d.mkdir()
        which = names[k % 3]
        for n in names:
            data = mutate(files[n], rng) if n == which else files[n]
            (d / n).write_bytes(data)
        changed = (d / which).read_bytes() != files[which]
        try:
            checkpoint.load(d / "init", trusted=trusted)
            loaded += 1
            # Only a signature file changed where the signed JSON does not look (whitespace)
            # may still load; the signed files themselves never load changed.
            assert not changed or which.endswith(".sig"), which
        except checkpoint.CheckpointError as e:
            assert str(e)
    assert loaded < CASES // 2
