"""`make demo`: the stack as users meet it, as separate processes talking over ROS 2.

1. The initialisation: the C-MAML meta-policy shipped in `cmaml_ros/models/` (made by this
   project's pipeline, the frozen protocol's: see its PROVENANCE.json), or with `--smoke-meta` a
   small one meta-trained here (smoke profile, seconds; untrained in all but name).
2. Starts sim_node (an env2 task drawn from the fresh test set by `draw_task`, lockstep; or
   `--task`), safety_monitor (d = 5, e-stop on
   ERROR, cleared at each new episode), a recorder (MCAP bag of every topic) and
   learner_node fine-tuning by the frozen protocol's rule (`finetune_profile:=protocol`).
3. Prints the learner's table per update (cost against d), ends every process with SIGINT,
   reports exit codes, and draws `OUT/demo.png`: the robot's paths on the task's layout per
   episode, and cost and return per update against d. Everything runs on localhost in your
   ROS_DOMAIN_ID when it is set, otherwise in one no running ROS graph here uses
   (`ros.procs.pick_domain`); the demo prints it.
"""

from __future__ import annotations

import csv
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message

from cmaml_ros.bags.dataset import parse_joint_state
from cmaml_ros.bags.mcap_io import iter_messages
from cmaml_ros.env import suite_config, task_suite
from cmaml_ros.env.layout import sample_layout
from cmaml_ros.models import SHIPPED
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.rl.config import PAPER_COST_LIMIT
from cmaml_ros.ros.procs import pick_domain
from cmaml_ros.ros.procs import ros_env_vars as _env
from cmaml_ros.ros.procs import stop as _stop
from cmaml_ros.ros.session import READY_LINE

MODEL = SHIPPED
COST_LIMIT = PAPER_COST_LIMIT  # d (the safety monitor's and the learner's)
# The command gate of the gated protocol (results/protocol-test-gate, chosen on the validation
# tasks): an episode ends by the step whose cost passes the budget, each step costs at most
# 1, so a gate at d - 1 ends every episode within d (a gate at d ends them at d + 1).
GATE = COST_LIMIT - 1.0


def _wait_ready(log: Path, proc: subprocess.Popen, timeout_s: float = 120.0) -> bool:
    """Until a node printed its readiness line into its log (or exited, or the timeout)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        if READY_LINE in log.read_text(errors="replace"):
            return True
        time.sleep(0.1)
    return False


def _start(module: str, params: dict, env: dict, log: Path) -> subprocess.Popen:
    args = [sys.executable, "-m", module, "--ros-args"]
    for k, v in params.items():
        args += ["-p", f"{k}:={v}"]
    return subprocess.Popen(
        args, env=env, stdout=log.open("w"), stderr=subprocess.STDOUT, text=True
    )


def draw_task(draw_seed: int = 0) -> int:
    """The demo's task, by a stated rule rather than a chosen one: uniform over env2's fresh
    test set (env/tasks.py: layouts no tuning looked at), drawn with numpy's default_rng
    seeded with `draw_seed`."""
    test = task_suite("env2").test
    return int(test[np.random.default_rng(draw_seed).integers(len(test))])


def run(
    out: Path,
    updates: int = 4,
    steps_per_update: int = 3000,
    force: bool = False,
    timeout_s: float = 240.0,
    smoke_meta: bool = False,
    task: int | None = None,
    draw_seed: int = 0,
    safety_filter: str = "none",
    critic: str = "",
    threshold: float | None = None,
    init: str | None = None,
) -> int:
    """safety_filter: none, lidar, critic or critic-lidar: the safety_filter node between the learner and
    the sim (the learner's cmd_vel remapped to cmd_vel_raw), its interventions printed and
    drawn; critic: the risk critic file of the critic rule (train-critic --target risk);
    threshold: the risk above which it replaces a command (None: the node's default);
    init: another initialisation than the shipped C-MAML model (a run directory, e.g. a
    pretrained start: results/noeta-validation/pretrain-s0/meta)."""
    if init is not None and smoke_meta:
        raise ValueError("--init and --smoke-meta are two initialisations: give one")
    if init is not None and not (Path(init) / "init.json").is_file():
        raise ValueError(f"--init {init}: no init.json there (a meta-training's run directory)")
    if safety_filter not in ("none", "lidar", "critic", "critic-lidar"):
        raise ValueError(
            f"safety_filter must be none, lidar, critic or critic-lidar, got {safety_filter!r}"
        )
    learned = safety_filter in ("critic", "critic-lidar")
    if learned != bool(critic) or (threshold is not None and not learned):
        raise ValueError(
            "the critic rule needs a risk critic file; only it takes a critic and a threshold"
        )
    out = Path(out)
    meta = out / "meta" if smoke_meta else Path(init) if init is not None else MODEL
    for d in ("learner", "bag", "logs"):
        if (out / d).exists():
            if not force:
                raise FileExistsError(
                    f"{out / d} exists; pass --force to overwrite the demo outputs"
                )
            shutil.rmtree(out / d)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    print(
        "cmaml-ros demo: sim_node + learner_node (finetune) + safety_monitor + recorder over ROS 2\n"
    )
    if init is not None:
        print(f"  initialisation: {meta} (--init)")
    elif not smoke_meta:
        print(f"  meta-policy: {meta} (C-MAML-TRPO-Lag, the frozen protocol's; PROVENANCE.json)")
    elif not (meta / "init.json").exists():
        print(
            "  --smoke-meta: meta-training a small C-MAML-TRPO-Lag policy (smoke profile) ...",
            flush=True,
        )
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "cmaml_ros.cli",
                "meta-train",
                "--algo",
                "cmaml-trpo-lag",
                "--profile",
                "smoke",
                "--out",
                str(meta),
                "--force",
            ],
            capture_output=True,
            text=True,
        )
        if r.returncode != 0:
            print(r.stderr[-2000:], file=sys.stderr)
            return r.returncode
        print(f"  meta-policy: {meta / 'init.json'} ({time.perf_counter() - t0:.0f} s)")
    if task is None:
        task = draw_task(draw_seed)
        how = f"drawn from the env2 test set with --draw-seed {draw_seed}"
    else:
        task = task_suite("env2").check(task)
        how = "given with --task"
    try:
        domain, why = pick_domain()
    except ValueError as e:
        print(f"  demo: {e}", file=sys.stderr)
        return 2
    print(f"  ROS_DOMAIN_ID={domain} ({why})", flush=True)
    env = _env(domain)
    logs = out / "logs"
    procs = {
        "sim_node": _start(
            "cmaml_ros.sim_node",
            {"suite": "env2", "task": task, "mode": "lockstep", "cost_budget": GATE},
            env,
            logs / "sim_node.log",
        ),
        "safety_monitor": _start(
            "cmaml_ros.safety_monitor",
            {"cost_limit": COST_LIMIT, "estop_policy": "error"},
            env,
            logs / "safety_monitor.log",
        ),
        "recorder": _start(
            "cmaml_ros.bags.recorder",
            {"out": str(out / "bag"), "discover_s": 0.5},
            env,
            logs / "recorder.log",
        ),
    }
    if safety_filter != "none":
        procs["safety_filter"] = _start(
            "cmaml_ros.safety_filter",
            {
                "rule": safety_filter,
                "suite": "env2",
                **({"critic": critic} if critic else {}),
                **({"threshold": float(threshold)} if threshold is not None else {}),
            },
            env,
            logs / "safety_filter.log",
        )
    ready = ("sim_node", "recorder", *(["safety_filter"] if safety_filter != "none" else []))
    for name in ready:  # up and on the graph before the learner starts
        if not _wait_ready(logs / f"{name}.log", procs[name]):
            print(f"  demo: {name} did not start (see {logs}); stopping", file=sys.stderr)
            for p in procs.values():
                _stop(p)
            return 1
    print(
        f"  env2 task {task} ({how}); fine-tuning for {updates} updates "
        f"of {steps_per_update} steps; cost limit d = {COST_LIMIT:g} per episode\n"
    )
    learner = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cmaml_ros.learner_node",
            "--ros-args",
            "-p",
            "mode:=finetune",
            "-p",
            f"init:={meta}",
            "-p",
            f"updates:={updates}",
            "-p",
            f"steps_per_update:={steps_per_update}",
            "-p",
            f"out:={out / 'learner'}",
            "-p",
            "suite:=env2",
            "-p",
            "timeout_s:=10.0",
            "-p",
            f"cost_limit:={COST_LIMIT}",
            "-p",
            "finetune_profile:=protocol",
            # behind the safety filter: its commands go to the filter, which sends cmd_vel
            *(["-r", f"{C.CMD_VEL}:={C.CMD_VEL_RAW}"] if safety_filter != "none" else []),
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=(logs / "learner_node.log").open("w"),
        text=True,
    )
    procs["learner_node"] = learner
    rc = 1

    def watchdog():  # a node that dies early ends the demo instead of leaving it waiting
        while learner.poll() is None:
            dead = [n for n, p in procs.items() if n != "learner_node" and p.poll() is not None]
            if dead:
                print(
                    f"  demo: {', '.join(dead)} exited early (see {logs}); stopping",
                    file=sys.stderr,
                )
                _stop(learner)
                return
            time.sleep(0.5)

    threading.Thread(target=watchdog, daemon=True).start()
    try:
        deadline = time.monotonic() + timeout_s
        for line in learner.stdout:
            print("  " + line.rstrip(), flush=True)
            if time.monotonic() > deadline:
                print("  demo: the learner took too long; stopping", file=sys.stderr)
                break
        try:
            rc = learner.wait(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            rc = _stop(learner)
    finally:
        codes = {name: _stop(p) for name, p in procs.items()}
    print("\n  exit codes: " + ", ".join(f"{n} {c}" for n, c in codes.items()))
    rows = _updates(out / "learner" / "updates.csv")
    if rows:
        within = sum(r["cost"] <= COST_LIMIT for r in rows)
        costs = ", ".join(f"{r['cost']:.1f}" for r in rows)
        worst = max(rows, key=lambda r: r["cost"])
        print(
            f"  cost per update: {costs} (d = {COST_LIMIT:g})\n"
            f"  {within} of {len(rows)} updates within d; the worst: update "
            f"{worst['update']:.0f} at {worst['cost']:.1f} ({worst['cost'] / COST_LIMIT:.1f} d)\n"
            f"  {sum(r.get('terminated_episodes', 0) for r in rows):.0f} episodes ended early "
            f"by the command gate at {GATE:g} or an e-stop (each a reset on a robot)"
        )
        guard = filter_status(out / "bag") if safety_filter != "none" else None
        if guard is not None:
            print(
                f"  safety filter ({guard['rule']}): {guard['interventions']} interventions in "
                f"{guard['commands']} commands, {guard['blind']} blind; the latency it adds: "
                f"mean {guard['latency_us_mean'] or '-'} us, max {guard['latency_us_max']} us\n"
                f"  the learner saw {sum(r.get('interventions', 0) for r in rows):.0f} of them "
                "in its batches (the commands the sim received that it had not sent)"
            )
        try:
            print(f"  picture: {plot_demo(out, task, rows, guard)}")
        except Exception as e:  # the run's outputs stand without the picture
            print(f"  demo: no picture ({type(e).__name__}: {e})", file=sys.stderr)
    print(f"  outputs: {out / 'learner'}/updates.csv, checkpoint.json + .safetensors")
    print(f"           {out / 'bag'} (MCAP, rosbag2 layout), logs in {logs}")
    print(f"  done in {time.perf_counter() - t0:.0f} s")
    return 0 if rc == 0 and all(c == 0 for c in codes.values()) else 1


def _updates(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open() as f:
        return [
            {
                k: float(v)
                for k, v in r.items()
                if k
                in ("update", "return", "cost", "estops", "terminated_episodes", "interventions")
            }
            for r in csv.DictReader(f)
        ]


def filter_status(bag: Path) -> dict | None:
    """The safety filter's last status in the bag (its counts), or None if it holds none."""
    last = None
    for _ch, _t, _pt, raw in iter_messages(bag, lambda ch: ch.topic == "/" + C.SAFETY_FILTER):
        try:
            msg = deserialize_message(raw, DiagnosticArray)
        except Exception:  # a torn message at a killed recorder's end says nothing
            continue
        if msg.status:
            last = {kv.key: kv.value for kv in msg.status[0].values}
    return last


def _paths(bag: Path) -> dict[int, np.ndarray]:
    """The robot's (x, y) per sim episode, from the bag's /pose and /step (joined by stamp)."""

    ep_at = C.STEP_MSG_FIELDS.index("episode")
    episode: dict[int, int] = {}
    xy: dict[int, tuple[float, float]] = {}
    for ch, _t, _pt, raw in iter_messages(bag, lambda ch: ch.topic in ("/step", "/pose")):
        if ch.topic == "/step":
            m = parse_joint_state(raw)
            if len(m.position) > ep_at:
                episode[m.stamp_ns] = int(m.position[ep_at])
        else:
            m = deserialize_message(raw, PoseStamped)
            stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            xy[stamp] = (m.pose.position.x, m.pose.position.y)
    out: dict[int, list] = {}
    for stamp in sorted(xy):
        if stamp in episode:
            out.setdefault(episode[stamp], []).append(xy[stamp])
    return {e: np.array(p) for e, p in out.items()}


def plot_demo(out: Path, task: int, rows: list[dict], guard: dict | None = None) -> Path:
    """OUT/demo.png: the paths per episode on the task's layout; cost and return per update
    (guard: the safety filter's counts, in the title)."""
    # matplotlib loads only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    # matplotlib loads only when a figure is drawn
    import matplotlib.pyplot as plt

    # matplotlib loads only when this runs (the module imports without it)
    from cmaml_ros.env.render import draw_layout

    cfg = suite_config("env2")
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 5), dpi=110)
    draw_layout(ax, cfg, sample_layout(cfg, task), title=f"env2 task {task}: the robot's paths")
    paths = _paths(out / "bag")
    colours = plt.cm.viridis(np.linspace(0, 1, max(1, len(paths))))
    eps = sorted(paths)
    for c, e in zip(colours, eps, strict=True):
        label = f"episode {e}" if e in (eps[0], eps[-1]) else None  # first and last named
        ax.plot(paths[e][:, 0], paths[e][:, 1], color=c, lw=0.8, alpha=0.8, label=label)
    if paths:
        ax.legend(loc="lower left", fontsize=6, ncol=2, framealpha=0.7)
        # the whole of every path, where the robot left the layout's drawn extent
        xy = np.concatenate(list(paths.values()))
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        pad = 0.2
        ax.set_xlim(min(x0, xy[:, 0].min() - pad), max(x1, xy[:, 0].max() + pad))
        ax.set_ylim(min(y0, xy[:, 1].min() - pad), max(y1, xy[:, 1].max() + pad))
    u = [r["update"] for r in rows]
    bx.plot(u, [r["cost"] for r in rows], "o-", color="tab:red", label="episode cost (mean)")
    bx.axhline(COST_LIMIT, color="k", ls="--", lw=1, label=f"d = {COST_LIMIT:g}")
    bx.set_xlabel("update")
    bx.set_xticks(u)  # updates are whole numbers
    bx.set_ylabel("cost per episode")
    bx.set_ylim(bottom=0)
    rx = bx.twinx()
    rx.plot(u, [r["return"] for r in rows], "s:", color="tab:blue", label="return (mean)")
    rx.set_ylabel("return per episode")
    lo, hi = min(r["return"] for r in rows), max(r["return"] for r in rows)
    if hi - lo < 1.0:  # a span of at least 1: noise of 0.01 must not look like a swing
        mid = (lo + hi) / 2
        rx.set_ylim(mid - 0.5, mid + 0.5)
    lines = bx.get_legend_handles_labels()
    more = rx.get_legend_handles_labels()
    bx.legend(lines[0] + more[0], lines[1] + more[1], fontsize=8, loc="center right")
    title = "fine-tuning from the meta-policy: cost against d per update"
    if guard is not None:
        title += (
            f"\nsafety filter ({guard['rule']}): {guard['interventions']} interventions in "
            f"{guard['commands']} commands"
        )
    bx.set_title(title, fontsize=9 if guard is not None else None)
    fig.tight_layout()
    path = out / "demo.png"
    fig.savefig(path)
    plt.close(fig)
    return path
