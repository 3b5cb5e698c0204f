"""What a person looks at: `eval` (a saved policy's episodes, and an animation) and `render
--bag` (a recorded episode animated from its step, pose and markers messages)."""

import math

import numpy as np
import pytest
from PIL import Image

from cmaml_ros.env import suite_config, task_suite
from cmaml_ros.env.animate import Snapshot, animate
from cmaml_ros.env.layout import sample_layout

TASK = task_suite("env2").heldout[0]


def _frames(n: int, layout) -> list[Snapshot]:
    return [
        Snapshot((0.01 * k, 0.0, 0.1 * k), layout.goal_xy, layout.vases_xy, layout.vases_yaw, k)
        for k in range(n)
    ]


def test_an_animation_has_every_fifth_frame_and_the_last(tmp_path):
    cfg = suite_config("env2")
    out = animate(cfg, TASK, _frames(31, sample_layout(cfg, TASK)), tmp_path / "a.gif")
    with Image.open(out) as im:
        assert im.n_frames == 7 and im.size[0] > 100  # frames 0, 5, ..., 30
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        animate(cfg, TASK, _frames(3, sample_layout(cfg, TASK)), tmp_path / "a.png")


def test_eval_rolls_the_shipped_policy_out_deterministically():
    from cmaml_ros.meta.evaluate import evaluate
    from cmaml_ros.models import SHIPPED as MODEL

    a = evaluate(str(MODEL), "env2", [TASK], episodes=1)
    b = evaluate(str(MODEL), "env2", [TASK], episodes=1)
    (row,) = a["rows"]
    assert row["task"] == TASK and row["length"] == 1000 and math.isfinite(row["return"])
    assert a["rows"] == b["rows"], "the policy mean: the same episode twice"
    with pytest.raises(ValueError, match="not 'random'"):
        evaluate("random", "env2", [TASK])


def _write_bag(path, lay, events: bool):
    """Two 21-frame episodes of TASK on env2; with events, the sim's episode start events
    (which name the suite)."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message

    from cmaml_ros.bags.mcap_io import BagWriter
    from cmaml_ros.msgs_py import contract as C
    from cmaml_ros.msgs_py.convert import (
        Frame,
        episode_message,
        layout_markers,
        step_message,
        to_time,
    )

    w = BagWriter(path)
    ids = {
        t: w.add_topic("/" + t, typ, [])
        for t, typ in (
            (C.STEP, "sensor_msgs/msg/JointState"),
            (C.POSE, "geometry_msgs/msg/PoseStamped"),
            (C.MARKERS, "visualization_msgs/msg/MarkerArray"),
            (C.EPISODE, "diagnostic_msgs/msg/DiagnosticArray"),
        )
    }
    vases = np.column_stack([lay.vases_xy, lay.vases_yaw])
    for episode in (0, 1):
        if events:
            stamp = (episode * 100 + 1) * 20_000_000
            info = {"episode": episode, "task": TASK, "suite": "env2"}
            w.write(ids[C.EPISODE], stamp, serialize_message(episode_message(stamp, "start", info)))
        for k in range(21):
            stamp = (episode * 100 + k + 1) * 20_000_000
            cost = dict.fromkeys(C.COST_FIELDS, 0.0) | {"cost": 1.0}
            f = Frame(
                np.zeros(60),
                0.0,
                cost,
                False,
                k == 20,
                k,
                episode,
                TASK,
                False,
                (0, 0, 0),
                (0, 0, 0),
            )
            w.write(ids[C.STEP], stamp, serialize_message(step_message(f, to_time(stamp))))
            p = PoseStamped()
            p.header.stamp = to_time(stamp)
            p.pose.position.x = 0.01 * k
            w.write(ids[C.POSE], stamp, serialize_message(p))
            if k in (0, 10):  # the goal respawns mid-episode
                goal = lay.goal_xy + (0.5 if k == 10 else 0.0)
                m = layout_markers(stamp, lay.hazards_xy, 0.2, vases, 0.1, goal, 0.3)
                w.write(ids[C.MARKERS], stamp, serialize_message(m))
    w.close()


def test_render_bag_animates_a_recorded_episode_with_its_moving_goal(tmp_path):
    from cmaml_ros.bags.info import BagError
    from cmaml_ros.bags.render import episode_frames, render_episode

    cfg = suite_config("env2")
    lay = sample_layout(cfg, TASK)
    _write_bag(tmp_path / "bag", lay, events=False)
    task, frames = episode_frames(tmp_path / "bag", 1)
    assert task == TASK and len(frames) == 21
    assert [f.pose[0] for f in frames] == pytest.approx([0.01 * k for k in range(21)])
    assert [f.cost for f in frames] == [float(k + 1) for k in range(21)]  # the cost so far
    assert np.allclose(frames[9].goal_xy, lay.goal_xy)  # before the respawn
    assert np.allclose(frames[10].goal_xy, lay.goal_xy + 0.5)  # the goal as it respawned
    out = render_episode(tmp_path / "bag", 1, tmp_path / "ep.gif", suite="env2")
    with Image.open(out) as im:
        assert im.n_frames == 5  # 21 frames: 0, 5, 10, 15, 20
    with pytest.raises(BagError, match=r"no frames of episode 7 .*episodes there: \[0, 1\]"):
        render_episode(tmp_path / "bag", 7, tmp_path / "none.gif", suite="env2")
    with pytest.raises(BagError, match=r"names the suite of episode 1 .*pass --suite"):
        render_episode(tmp_path / "bag", 1, tmp_path / "guess.gif")  # no guess


def test_render_bag_takes_the_suite_from_the_bag_and_refuses_another(tmp_path):
    from cmaml_ros.bags.info import BagError
    from cmaml_ros.bags.render import bag_suite, render_episode

    _write_bag(tmp_path / "bag", sample_layout(suite_config("env2"), TASK), events=True)
    assert bag_suite(tmp_path / "bag", 1) == "env2"
    out = render_episode(tmp_path / "bag", 1, tmp_path / "ep.gif")
    assert out.exists()
    with pytest.raises(BagError, match="ran on suite env2, not --suite env1"):
        render_episode(tmp_path / "bag", 1, tmp_path / "wrong.gif", suite="env1")
