"""The README's hand-run commands gate at d - 1, as `make demo` and the launch file do
(issue 48, item 5): run as the README writes them, on a task where the gate works hard,
every gated episode ends within d, so the monitor never e-stops and every update's cost is
within d (gated at d, every gated episode cost d + 1 = 6.0)."""

from __future__ import annotations

import csv
import re
import shlex
from pathlib import Path

from cmaml_ros.models import SHIPPED

ROOT = Path(__file__).parents[1]
D = 5.0
TASK = 1145  # the demo's seed-1 task: the shipped policy drives into a vase every ~51 steps


def _readme_commands() -> dict[str, list[str]]:
    """module -> its arguments, as the README's hand-run block writes them."""
    text = (ROOT / "README.md").read_text()
    block = text.split("## Running the nodes by hand", 1)[1].split("```bash", 1)[1]
    block = block.split("```", 1)[0].replace("\\\n", " ")
    out = {}
    for line in block.splitlines():
        m = re.match(r"python -m (\S+) (.*)", line.strip())
        if m:
            out[m.group(1)] = shlex.split(m.group(2))
    return out


def _with(args: list[str], **values) -> list[str]:
    """args with these `-p NAME:=VALUE` replaced (or added)."""
    out = list(args)
    for name, value in values.items():
        at = [i for i, a in enumerate(out) if a.startswith(f"{name}:=")]
        if at:
            out[at[0]] = f"{name}:={value}"
        else:
            out += ["-p", f"{name}:={value}"]
    return out


def test_the_readmes_hand_run_gates_at_d_minus_1_and_every_update_stays_within_d(ros, tmp_path):
    _, procs = ros
    cmds = _readme_commands()
    assert set(cmds) == {"cmaml_ros.sim_node", "cmaml_ros.safety_monitor", "cmaml_ros.learner_node"}
    sim_args = cmds["cmaml_ros.sim_node"]
    assert f"cost_budget:={D - 1}" in sim_args, sim_args  # the gate at d - 1, as make demo
    sim = procs.start("cmaml_ros.sim_node", *_with(sim_args, task=TASK))
    mon = procs.start("cmaml_ros.safety_monitor", *cmds["cmaml_ros.safety_monitor"])
    procs.wait_ready(sim)
    procs.wait_ready(mon)
    out = tmp_path / "learner"
    learner_args = _with(
        cmds["cmaml_ros.learner_node"],
        updates=2,
        steps_per_update=600,
        out=out,
        init=SHIPPED,
        timeout_s=30.0,
    )
    learner = procs.start("cmaml_ros.learner_node", *learner_args)
    assert learner.wait(timeout=600) == 0, procs.output(learner)[-3000:]
    assert procs.stop(mon) == 0
    with (out / "updates.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2
    assert sum(int(r["terminated_episodes"]) for r in rows) >= 2, rows  # the gate ended some
    assert all(float(r["cost"]) <= D for r in rows), [r["cost"] for r in rows]
    # no episode passed d, so the monitor (e-stop when an episode's cost exceeds d) never fired
    assert "E-STOP" not in procs.output(mon), procs.output(mon)[-2000:]
