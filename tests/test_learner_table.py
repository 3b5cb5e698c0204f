"""The learner's printed table counts what its headers say: every count it prints equals the
count of the events it names in the bag of the run (real sim, safety monitor, recorder and
learner processes; each test has its own ROS_DOMAIN_ID on localhost, ends what it starts,
and every wait has a timeout)."""

from __future__ import annotations

import csv

import pytest
from rosproc import recorder_status, session, wait_recorded, wait_until

from cmaml_ros.env import suite_config
from cmaml_ros.msgs_py import contract as C

D = 5.0  # the monitor's d, and the sim's command gate
# The demo's seed-1 task (README): the shipped meta-policy drives into the same vase every
# ~51 steps, so the gate ends an episode every few dozen steps.
TASK = 1145
UPDATES, STEPS = 3, 700


def _table(text: str) -> tuple[str, list[list[float]]]:
    """(header, rows) of the fine-tuning table in a learner's output."""
    lines = text.splitlines()
    at = next(i for i, x in enumerate(lines) if x.split()[:3] == ["update", "env", "steps"])
    rows = []
    for line in lines[at + 1 :]:
        parts = line.split()
        try:
            rows.append([float(x) for x in parts])
        except ValueError:
            continue  # a log line between the rows
    return lines[at], [r for r in rows if len(r) == 7]


def _frames(bag) -> list[tuple[int, dict, dict]]:
    """Every `/step` frame of the bag: (stamp, step fields, cost fields), in stamp order."""
    from cmaml_ros.bags.dataset import parse_joint_state
    from cmaml_ros.bags.mcap_io import iter_messages
    from cmaml_ros.msgs_py.convert import decode_step

    out = []
    for _ch, _t, _pt, raw in iter_messages(bag, lambda ch: ch.topic == "/" + C.STEP):
        m = parse_joint_state(raw)
        _obs, step, cost = decode_step(m)
        out.append((m.stamp_ns, step, cost))
    return sorted(out, key=lambda f: f[0])


def _statuses(bag) -> list[tuple[str, int, int]]:
    """The monitor's `/safety/status` messages: (step topic, e-stops so far, frame stamp)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    from cmaml_ros.bags.mcap_io import iter_messages
    from cmaml_ros.learner.counts import parse_status

    topic = "/" + C.SAFETY_STATUS
    return [
        parse_status(deserialize_message(raw, DiagnosticArray))
        for _ch, _t, _pt, raw in iter_messages(bag, lambda ch: ch.topic == topic)
    ]


def test_the_tally_counts_each_estop_once_from_the_frame_it_was_counted_at():
    """ROS-free: the base is the total before the run; a row waits until the monitor has
    counted the learner's last frame, then takes the increase; a restarted monitor's new
    total is all new; a monitor that counted no frame, or watches another sim, is not
    waited for."""
    from cmaml_ros.learner.counts import EstopTally

    t = EstopTally()
    t.see("/step", 4, 100)  # 4 e-stops before this run
    t.start()
    t.see("/step", 6, 180)
    assert not t.covers({"/step": 200})  # frames 180..200 may hold more
    t.see("/step", 7, 200)
    assert t.covers({"/step": 200}) and t.take() == 3 and t.take() == 0
    t.see("/step", 1, 40)  # the monitor restarted: counts from 0 again
    assert t.covers({"/step": 30}) and t.take() == 1
    t.see("/b/step", 2, -1)
    assert t.covers({"/step": 30, "/b/step": 500}) and t.covers({"/a/step": 10**9})
    assert t.take() == 2  # a monitor first heard from after the start: all its e-stops


# A whole stack (sim, monitor, recorder, learner) and its bag: `make test-e2e`
@pytest.mark.e2e
def test_every_count_the_learners_table_prints_is_the_count_of_its_events_in_the_bag(ros, tmp_path):
    """A hand run gated at d (the README's gates at d - 1, where no episode passes d and
    the monitor counts none), monitor at d, on a task where the gate works hard,
    recorded whole. From the bag's frames alone: an update's batch is the env steps after
    the previous row's `env steps` up to its own; its gated episodes are the terminal frames
    in it; its e-stops are the frames where an episode's cost first passed d (the monitor's
    rule, estop_policy error). The table's `e-stops/update` and `gated/update` equal those
    counts row by row (it printed 2 then 40 e-stops for 39 and 38 gated episodes, a total
    less the oldest status still queued), their sums equal the monitor's E-STOP lines, and
    updates.csv holds the same numbers."""
    import rclpy

    from cmaml_ros.models import SHIPPED as MODEL
    from cmaml_ros.ros.calls import sim_stats

    _, procs = ros
    sim = procs.start(
        "cmaml_ros.sim_node", "--ros-args", "-p", "suite:=env2", "-p", f"task:={TASK}",
        "-p", "mode:=lockstep", "-p", f"cost_budget:={D}",
    )  # fmt: skip
    mon = procs.start(
        "cmaml_ros.safety_monitor", "--ros-args", "-p", f"cost_limit:={D}",
        "-p", "estop_policy:=error",
    )  # fmt: skip
    procs.wait_ready(sim)
    procs.wait_ready(mon)
    bag, out = tmp_path / "bag", tmp_path / "learner"
    rec = procs.start(
        "cmaml_ros.bags.recorder", "--ros-args", "-p", f"out:={bag}", "-p", "discover_s:=0.3",
        "-p", "topics:=['/step','/safety/status']",
    )  # fmt: skip
    with session():
        node = rclpy.create_node("table_check")
        topics = ("/" + C.STEP, "/" + C.SAFETY_STATUS)
        # the recorder reads both before the learner's first step: the bag has every frame
        assert wait_until(
            lambda: all(recorder_status(node, 0.5).get(t, {}).get("matched", 0) for t in topics),
            120,
        ), recorder_status(node, 0.5)
        learner = procs.start(
            "cmaml_ros.learner_node", "--ros-args", "-p", "namespaces:=['']",
            "-p", f"out:={out}", "-p", "suite:=env2", "-p", f"init:={MODEL}",
            "-p", "finetune_profile:=protocol", "-p", f"cost_limit:={D}",
            "-p", f"updates:={UPDATES}", "-p", f"steps_per_update:={STEPS}",
            "-p", "timeout_s:=30.0",
        )  # fmt: skip
        assert learner.wait(timeout=600) == 0, procs.output(learner)[-3000:]
        # The sim is idle now (lockstep): its last frame number is final. The recorder has
        # every frame after the sim's start-up frame (published before it matched).
        last = int(sim_stats(30.0)["frame"])
        wait_recorded(node, {"/" + C.STEP: last - 1}, timeout_s=120)
        node.destroy_node()
    assert procs.stop(rec) == 0
    assert procs.stop(mon) == 0
    log = procs.output(learner)
    header, rows = _table(log)
    assert len(rows) == UPDATES, log[-3000:]
    print(header, *rows, sep="\n")

    frames = _frames(bag)
    dt_ns = suite_config("env2").dt_s * 1e9  # a frame's stamp is its number x dt
    numbers = [round(stamp / dt_ns) for stamp, *_ in frames]
    assert numbers == list(range(2, last + 1)), numbers[:5]  # every frame after start-up
    # Each frame after an env step (episode_step >= 1) is one more env step of the learner;
    # the events, by the env step they came at.
    steps, gated, estops, cost, tripped_at = 0, [], [], {}, []
    for stamp, step, c in frames:
        if int(step["episode_step"]) >= 1:
            steps += 1
        ep = int(step["episode"])
        before = cost.get(ep, 0.0)
        cost[ep] = before + float(c["cost"])
        if before <= D < cost[ep]:
            estops.append(steps)
            tripped_at.append(stamp)
        if step["terminated"] > 0.5:
            gated.append(steps)
    assert steps == int(rows[-1][1]), (steps, rows[-1])  # every env step of the run is here
    assert gated, "the gate ended no episode: nothing was counted"
    done = 0
    for row in rows:
        upto = int(row[1])
        want_estops = sum(done < k <= upto for k in estops)
        want_gated = sum(done < k <= upto for k in gated)
        assert (int(row[5]), int(row[6])) == (want_estops, want_gated), (row, rows, done)
        done = upto
    # Gated at d: every gated episode passed d at its last step, which the monitor counts.
    assert estops == gated
    assert procs.output(mon).count("E-STOP") == len(estops) == sum(int(r[5]) for r in rows)
    # The monitor's statuses say what they count up to: a frame of the bag, on /step, with
    # every e-stop up to that frame; the learner waited for them and never had to give up.
    statuses = _statuses(bag)
    assert statuses and {topic for topic, _t, _s in statuses} == {"/" + C.STEP}
    stamps = {stamp for stamp, *_ in frames} | {round(dt_ns)}  # (+ the start-up frame)
    odd = [s for _topic, _t, s in statuses if s not in stamps and s != -1]
    assert not odd, odd[:5]
    for _topic, total, at in statuses:
        assert total == sum(t <= at for t in tripped_at), (total, at)
    assert "has not reported the last frames" not in log
    # The header says what each count counts; the CSV holds the printed numbers.
    assert header.split()[-2:] == ["e-stops/update", "gated/update"], header
    assert "e-stops/update: the safety monitor's e-stops on this update's frames" in log
    with (out / "updates.csv").open() as f:
        logged = list(csv.DictReader(f))
    assert [(int(r["estops"]), int(r["terminated_episodes"])) for r in logged] == [
        (int(r[5]), int(r[6])) for r in rows
    ]
