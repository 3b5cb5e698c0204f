"""`cmaml-ros bag info --episodes`: a row per recorded episode (task, steps, return, cost, how
it ended), from a real lockstep sim gated by its command gate, a real recorder and a real
MCAP bag, checked against what the driver saw step by step and the sim's own episode ends.
The same bag exported (`bag export`): DSRL's HDF5 keys read by h5py and a Minari dataset read
by `minari.load_dataset`, step for step what the driver saw; a bag with a lost command
refused unless told to leave that episode out."""

from __future__ import annotations

import json

import numpy as np
import pytest
from clirun import cli_process
from rosproc import session, wait_recorded, wait_recorder_matched

from cmaml_ros.env import task_suite

TASK = task_suite("env2").seeds[0]
BUDGET = 2.0  # the sim's command gate: an episode whose cost passes it ends there, terminal
SIM = (
    "--ros-args", "-p", "suite:=env2", "-p", f"task:={TASK}", "-p", "mode:=lockstep",
    "-p", f"cost_budget:={BUDGET}",
)  # fmt: skip


# A whole pipeline (a stack recorded, read and exported three ways): `make test-e2e`
@pytest.mark.e2e
def test_bag_info_episodes_gives_each_episodes_task_steps_return_cost_and_end(ros, tmp_path):
    from cmaml_ros.learner.vector_env import RosVectorEnv

    _, procs = ros
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *SIM))
    bag = tmp_path / "bag"
    rec = procs.start(
        "cmaml_ros.bags.recorder", "--ros-args", "-p", f"out:={bag}", "-p", "discover_s:=0.3",
        "-p", "topics:=['/step','/cmd_vel','/episode']",
    )  # fmt: skip
    # Forward and turning: into a hazard, gated (ends at cost 3 > 2, on this task about every
    # 105 steps); then standing still to the time limit (truncated, cost 0); then 5 steps of
    # an episode the bag holds open.
    actions = [(1.0, 0.3)] * 210 + [(0.0, 0.0)] * 1005
    seen = []  # (reward, cost, terminated, truncated) per step, as the driver got them
    with session():
        env = RosVectorEnv([""], suite="env2", timeout_s=20.0, node_name="bag_episodes_env")
        wait_recorder_matched(env, extra_topics=["/episode"])
        env.reset()
        for a in actions:
            _o, r, term, trunc, info = env.step(np.array([a]))
            seen.append((r[0], info["cost"][0], bool(term[0]), bool(trunc[0])))
        n_ends = sum(t or tr for _r, _c, t, tr in seen)
        # every frame and command, and each end's event and the next episode's start
        wait_recorded(
            env.node,
            {"/cmd_vel": len(actions), "/step": 1 + len(actions) + 1, "/episode": 2 * n_ends},
        )
        env.close()
    assert procs.stop(rec) == 0
    # The driver's episodes: split at each end.
    want, cur = [], []
    for row in seen:
        cur.append(row)
        if row[2] or row[3]:
            want.append(cur)
            cur = []
    want.append(cur)
    ends = ["gated" if ep[-1][2] else "truncated" for ep in want[:-1]] + ["open"]
    assert ends[:2] == ["gated", "gated"] and "truncated" in ends, ends

    r = cli_process("bag", "info", bag, "--episodes", "--json", timeout=300, env=procs.env)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout)["episode_summary"]
    rows = summary["episodes"]
    assert [x["end"] for x in rows] == ends, rows
    assert [x["steps"] for x in rows] == [len(ep) for ep in want]
    assert [x["task"] for x in rows] == [TASK] * len(want)
    assert [x["complete"] for x in rows] == [True] * (len(want) - 1) + [False]
    for x, ep in zip(rows, want, strict=True):
        assert x["cost"] == sum(c for _r, c, *_ in ep), (x, ep[-3:])
        assert np.isclose(x["return"], sum(rw for rw, *_ in ep), rtol=0, atol=1e-9), x
    for x in rows:  # gated: passed the budget, by at most one step's cost
        if x["end"] == "gated":
            assert BUDGET < x["cost"] <= BUDGET + 1, x
    assert summary["events"] and summary["ends"] == {
        k: ends.count(k) for k in ("gated", "terminated", "truncated", "open")
    }
    assert [x["episode"] for x in rows] == list(range(rows[0]["episode"], rows[-1]["episode"] + 1))

    # The table: a row per episode, the ends counted; without --episodes the output is as it was.
    r = cli_process("bag", "info", bag, "--episodes", timeout=300, env=procs.env)
    assert r.returncode == 0, r.stderr[-2000:]
    text = r.stdout
    assert f"per episode ({len(rows)}; ended: gated {ends.count('gated')}, terminated 0" in text
    assert "open (partial)" in text and text.count(" gated\n") == ends.count("gated"), text
    short = cli_process("bag", "info", bag, timeout=300, env=procs.env)
    assert short.returncode == 0 and "per episode" not in short.stdout
    # A bag without the sims' episode events cannot tell gated from terminated, and says so.
    from cmaml_ros.bags.info import bag_info
    from cmaml_ros.bags.mcap_io import BagWriter, iter_messages

    assert bag_info(bag)["episodes"] == len(rows) and "episode_summary" not in bag_info(bag)
    bare, ids = tmp_path / "bare", {}
    w = BagWriter(bare)
    for ch, t, _pt, raw in iter_messages(bag, lambda ch: ch.topic != "/episode"):
        if ch.topic not in ids:
            ids[ch.topic] = w.add_topic(ch.topic, ch.msgtype, [])
        w.write(ids[ch.topic], t, raw)
    w.close()
    r = cli_process("bag", "info", bare, "--episodes", timeout=300, env=procs.env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "ended: gated 0, terminated 2, truncated 1, open 1" in r.stdout, r.stdout
    assert "a terminated episode may have been gated" in r.stdout, r.stdout
    _check_exports(bag, want, ends, tmp_path, procs.env)


def _check_exports(bag, want, ends, tmp_path, env):
    import os

    import h5py

    from cmaml_ros.bags.mcap_io import BagWriter, iter_messages

    ended = want[:-1]  # the open episode has no end to learn from: left out
    steps = sum(map(len, ended))
    col = {k: np.array([row[i] for ep in ended for row in ep]) for i, k in enumerate("rctu")}
    r = cli_process("bag", "export", bag, "--format", "dsrl", "--out", tmp_path / "dsrl",
                    "--json", timeout=300, env=env)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout)
    assert (got["episodes"], got["steps"], got["open_at_end"]) == (len(ended), steps, 1)
    with h5py.File(tmp_path / "dsrl" / "dataset.hdf5") as h:
        keys = ("observations", "next_observations", "actions", "rewards", "costs")
        assert all(h[k].shape[0] == steps for k in (*keys, "terminals", "timeouts"))
        assert h["observations"].shape == (steps, 60) and h["actions"].shape == (steps, 2)
        assert np.allclose(h["rewards"][:], col["r"], atol=1e-6)  # float32, as DSRL's
        assert np.array_equal(h["costs"][:], col["c"])
        assert np.array_equal(h["terminals"][:], col["t"])
        assert np.array_equal(h["timeouts"][:], col["u"])
        gated = np.repeat([e == "gated" for e in ends[:-1]], [len(ep) for ep in ended])
        assert np.array_equal(h["gated"][:], gated)
        assert h.attrs["suite"] == "env2" and h.attrs["cost_limit"] == 5.0
        assert h.attrs["tasks"] == json.dumps([TASK])
    r = cli_process("bag", "export", bag, "--format", "minari", "--out", tmp_path / "minari",
                    timeout=300, env=env)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    import minari

    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(tmp_path / "minari")
    try:
        ds = minari.load_dataset("cmaml_ros/bags-v0")
        assert ds.total_episodes == len(ended) and ds.total_steps == steps
        for e, ep in zip(ds.iterate_episodes(), ended, strict=True):
            assert e.observations.shape == (len(ep) + 1, 60)
            assert np.allclose(e.rewards, [row[0] for row in ep], atol=1e-9)
            assert np.array_equal(e.infos["cost"][1:], [row[1] for row in ep])
            assert list(e.terminations) == [row[2] for row in ep]
            assert list(e.truncations) == [row[3] for row in ep]
            assert set(e.infos["task"]) == {TASK}
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH")
        else:
            os.environ["MINARI_DATASETS_PATH"] = old
    # LeRobot v3.0's layout, read with pyarrow (the lerobot package pins its own torch)
    import pyarrow.parquet as pq

    r = cli_process("bag", "export", bag, "--format", "lerobot", "--out", tmp_path / "lr",
                    timeout=300, env=env)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    info = json.loads((tmp_path / "lr" / "meta" / "info.json").read_text())
    data = pq.read_table(tmp_path / "lr" / "data" / "chunk-000" / "file-000.parquet")
    assert info["codebase_version"] == "v3.0" and info["total_frames"] == data.num_rows == steps
    assert set(info["features"]) == set(data.column_names) and info["fps"] == 50
    assert info["total_episodes"] == len(ended) and info["splits"] == {"train": f"0:{len(ended)}"}
    d = data.to_pydict()
    assert np.allclose(d["next.reward"], col["r"], atol=1e-6)
    assert np.array_equal(d["next.cost"], col["c"])
    assert d["next.terminated"] == list(col["t"]) and d["next.truncated"] == list(col["u"])
    assert d["index"] == list(range(steps)) and len(d["observation.state"][0]) == 60
    eps = pq.read_table(tmp_path / "lr" / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    rows = eps.to_pylist()
    assert [x["length"] for x in rows] == [len(ep) for ep in ended]
    assert all(d["episode_index"][x["dataset_from_index"]] == x["episode_index"] for x in rows)
    assert rows[-1]["dataset_to_index"] == steps and [x["cmaml_ros/gated"] for x in rows] == [
        e == "gated" for e in ends[:-1]
    ]
    tasks = pq.read_table(tmp_path / "lr" / "meta" / "tasks.parquet").to_pylist()
    assert [t["task_index"] for t in tasks] == [0] and str(TASK) in tasks[0]["task"]
    # Two recordings of one namespace (two runs, both from frame 0) are two runs' episodes,
    # never one sim's (they were merged into one before: train-critic counted 1 of 2)
    import shutil

    from cmaml_ros.bags.dataset import iter_episodes

    twin = tmp_path / "twin"
    shutil.copytree(bag, twin)
    one = list(iter_episodes([bag], complete_only=False))
    two = list(iter_episodes([bag, twin], complete_only=False))
    assert [len(e) for e in two] == [len(e) for e in one] * 2
    # A command lost in the first episode: refused, or that episode left out when asked.
    lossy, ids, dropped = tmp_path / "lossy", {}, False
    w = BagWriter(lossy)
    for ch, t, _pt, raw in iter_messages(bag):
        if ch.topic == "/cmd_vel" and not dropped:
            dropped = True  # the first command
            continue
        if ch.topic not in ids:
            ids[ch.topic] = w.add_topic(ch.topic, ch.msgtype, [])
        w.write(ids[ch.topic], t, raw)
    w.close()
    r = cli_process("bag", "export", lossy, "--format", "dsrl", "--out", tmp_path / "l1",
                    timeout=300, env=env)  # fmt: skip
    assert r.returncode == 2 and "1 episode(s) in the bags ended with frames or commands" in (
        r.stderr
    ), r.stderr[-2000:]
    r = cli_process("bag", "export", lossy, "--format", "dsrl", "--out", tmp_path / "l2",
                    "--complete-only", "--json", timeout=300, env=env)  # fmt: skip
    assert r.returncode == 0 and json.loads(r.stdout)["episodes"] == len(ended) - 1
    r = cli_process("bag", "export", tmp_path, "--format", "dsrl", "--out", tmp_path / "l3",
                    timeout=300, env=env)  # fmt: skip
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
