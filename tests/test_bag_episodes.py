"""`cmaml-ros bag info --episodes`: a row per recorded episode (task, steps, return, cost, how
it ended), from a real lockstep sim gated by its command gate, a real recorder and a real
MCAP bag, checked against what the driver saw step by step and the sim's own episode ends."""

from __future__ import annotations

import json

import numpy as np
from clirun import cli_process
from rosproc import session, wait_recorded, wait_recorder_matched

from cmaml_ros.env import task_suite

TASK = task_suite("env2").seeds[0]
BUDGET = 2.0  # the sim's command gate: an episode whose cost passes it ends there, terminal
SIM = (
    "--ros-args", "-p", "suite:=env2", "-p", f"task:={TASK}", "-p", "mode:=lockstep",
    "-p", f"cost_budget:={BUDGET}",
)  # fmt: skip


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
