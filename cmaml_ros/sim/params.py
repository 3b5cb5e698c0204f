"""The sim node's parameters: one dataclass (declared from its fields; config/sim_node.yaml and
docs/reference.md are generated from it), the checks a change must pass, and what a change
means to an operator. ROS-free but for SetParametersResult's shape: `check` returns the
reason a set of values is refused, or None."""

from __future__ import annotations

from dataclasses import dataclass

from cmaml_ros.env import SUITES, task_suite
from cmaml_ros.ros.params import param, specs
from cmaml_ros.ros.sched import SLICE_RANGE_US, TIME_SLICE_US

MAX_ROBOTS = 256
# Checked at start, and on every change (the others are checked by their declared ranges).
CHECKED = ("suite", "task", "tasks", "mode", "rate_hz", "goal_lidar", "estop_action")
# What a change means, said where an operator steering the sim reads it.
CHANGE_NOTES = {
    "task": "each robot starts it at its next episode",
    "tasks": "each robot starts its task at its next episode",
    "suite": "the world is rebuilt at the next reset",
}


@dataclass
class SimParams:
    """The sim's ROS parameters (declared from these fields; config/sim_node.yaml and
    docs/reference.md are generated from them)."""

    num_envs: int = param(
        1,
        "robots in this sim (B), stepped together on the in-process VectorEnv; B > 1 puts "
        "each robot's topics in robot<i>/",
        lo=1,
        hi=MAX_ROBOTS,
        read_only=True,
    )
    suite: str = param("env2", "task suite", choices=tuple(sorted(SUITES)))
    task: int = param(
        -1,
        "task id (layout seed) of every robot; -1: the suite's first held-out task",
        lo=-1,
        hi=10_000,
    )
    tasks: list = param(
        [-1], "one task id per robot (num_envs of them); [-1]: every robot runs `task`"
    )
    mode: str = param(
        "lockstep",
        "lockstep: one step per command; realtime: its own clock at rate_hz",
        choices=("lockstep", "realtime"),
    )
    rate_hz: float = param(50.0, "realtime step rate", lo=1.0, hi=500.0)
    allow_runtime_changes: bool = param(
        False,
        "let the safety settings (cost_budget, cmd_timeout_s, estop_action) change at "
        "runtime; false: set at start only (anyone on the DDS domain can call "
        "set_parameters)",
        read_only=True,
    )
    cost_budget: float = param(
        -1.0,
        "the command gate: a robot whose episode cost passes this gets no more commands this "
        "episode; in lockstep (estop_action auto / end-episode) the step that passes it ends "
        "the episode, terminal, so an e-stopped episode costs at most budget + 1; in realtime "
        "(hold) the robot is held from the next tick until a new episode. Set it to the "
        "monitor's d; -1: off",
        lo=-1.0,
        hi=1e6,
        safety=True,
    )
    cmd_timeout_s: float = param(
        0.5,
        "realtime: with no fresh command for this long, the sim brakes every robot to zero "
        "velocity (a dead commander must not leave the robot driving: robot drivers and "
        "ros2_control stop after ~0.5 s), counts it and resumes on the next command; 0: hold "
        "the last command forever",
        lo=0.0,
        hi=60.0,
        safety=True,
    )
    goal_lidar: bool = param(False, "publish the goal lidar (false: latent goal)")
    publish_step: bool = param(
        True,
        "publish the `step` message (false: only the standard topics, as a robot without "
        "our message would)",
    )
    estop_action: str = param(
        "auto",
        "what an e-stop does: end-episode (the step is terminal, its cost charged, the next "
        "episode starts; the early-terminated MDP), hold (the robot stands still until "
        "cleared), auto (end-episode in lockstep, hold in realtime)",
        choices=("auto", "end-episode", "hold"),
        safety=True,
    )
    realtime_priority: int = param(
        0,
        "SCHED_FIFO priority of the stepping loop, 1..99 (0: off; where the OS refuses, a "
        "warning and normal priority)",
        lo=0,
        hi=99,
        read_only=True,
    )
    time_slice_us: int = param(
        TIME_SLICE_US,
        "the stepping loop's fair-scheduler time slice in us, 100..100000 (Linux >= 6.12, no "
        "privilege needed; ros/sched.py): a short one lets the loop preempt CPU-bound work when "
        "it wakes (no effect measured here: docs/ros.md); 0: the kernel's",
        lo=0,
        hi=SLICE_RANGE_US[1],
        read_only=True,
    )
    trace: str = param(
        "", "realtime: write a per-tick trace to this CSV (ros/trace.py; '': off)", read_only=True
    )


# Read-only at runtime unless allow_runtime_changes (anyone on the DDS domain can set them):
# cost_budget, cmd_timeout_s, estop_action.
SAFETY_PARAMS = tuple(s.name for s in specs(SimParams) if s.safety)


def change_note(name: str, value) -> str | None:
    if name == "mode":
        if value == "realtime":
            return "stepping on its own clock at rate_hz; a late command holds the last one"
        return "one step per command"
    return CHANGE_NOTES.get(name)


def safety_refusal(names, started: bool, allow_runtime_changes: bool) -> str | None:
    """Why changing `names` now is refused (a safety setting at runtime), or None."""
    if started and not allow_runtime_changes:
        for name in names:
            if name in SAFETY_PARAMS:
                return (
                    f"{name} is a safety setting, read-only at runtime: set it in the params "
                    "file, or start the sim with allow_runtime_changes:=true"
                )
    return None


def check_update(changes: dict, current, started: bool, num_envs: int) -> str | None:
    """Why a set of parameter changes is refused (None: accepted): a safety setting changed
    after start without allow_runtime_changes, or the values it leaves (`current(name)`: a
    parameter's value now) that `check` refuses."""
    allowed = bool(current("allow_runtime_changes"))
    reason = safety_refusal(list(changes), started, allowed)
    if reason is None:
        values = {n: current(n) for n in ("suite", "task", "tasks", "mode", "estop_action")}
        reason = check({**values, **changes}, num_envs)
    return reason


def check(values: dict, num_envs: int) -> str | None:
    """Why these values (suite, task, tasks, mode, estop_action) are refused, or None."""
    if values["suite"] not in SUITES:
        return f"suite must be one of {sorted(SUITES)}"
    if values["mode"] not in ("lockstep", "realtime"):
        return "mode must be lockstep or realtime"
    if values["estop_action"] not in ("auto", "end-episode", "hold"):
        return "estop_action must be auto, end-episode or hold"
    tasks = list(values["tasks"])
    if not all(isinstance(t, int) and not isinstance(t, bool) for t in tasks):
        return "tasks must be integers"
    if tasks != [-1] and len(tasks) != num_envs:
        return f"tasks must name {num_envs} task(s), one per robot, or be [-1]; got {len(tasks)}"
    for task in [values["task"], *tasks]:
        if task != -1:
            try:
                task_suite(values["suite"]).check(task)
            except ValueError as e:
                return str(e)
    return None


def robot_tasks(suite: str, task: int, tasks: list, num_envs: int) -> list[int]:
    """Each robot's task: `tasks` where given, else `task`; -1: the suite's first held-out."""
    t = task_suite(suite).heldout[0] if task == -1 else task
    tasks = [t] * num_envs if list(tasks) == [-1] else list(tasks)
    return [t if x == -1 else int(x) for x in tasks]
