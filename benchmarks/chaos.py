"""Chaos soak: the full stack under a fault injector, with the figures that say it held.

    .venv/bin/python benchmarks/chaos.py --minutes 30 --out benchmarks/results/chaos.json
    .venv/bin/python benchmarks/chaos.py --quick      # ~2 minutes, short fault intervals

In a private ROS domain on localhost:
- a batched sim (2 robots, realtime, 50 Hz, command gate at d = 5, watchdog 0.5 s) that the
  learner fine-tunes on (realtime, the shipped model and the protocol's rule, every policy
  signed, resuming its own checkpoint after a kill), the safety monitor and the recorder;
- a second sim (`/robot_d`) driven by the deploy node, which hot-swaps only policies signed by
  the learner's key (`trusted_keys`);
- a rogue publisher in this process that sends the deployer policies signed by an untrusted
  key and unsigned ones (their update numbers start at ROGUE_UPDATE, so an accepted one shows).
Every 30-90 s (--quick: 8-15 s) a random node is SIGKILLed and started again, as a launch
file's respawn would (the recorder into a new bag; the deployer configured and activated
again). The figures (JSON): faults and recoveries; learner updates lost per kill (updates
it reported that its resumed checkpoint lacks: at most the one in progress); per recorder
kill, the time between its last recorded message and the kill, after `bag repair`; per
commander kill, when the sim's watchdog braked (its log stamp; bound: cmd_timeout_s plus a
tick after the last command) and when the robot's odometry showed it stopped (< 0.05 m/s:
braking takes the robot's own deceleration on top); untrusted policies accepted (must be
0); RSS growth of the longest-lived process of each node after a warm-up.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from soak import rss_mb  # the soak's reader of /proc/<pid>/status

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "cmaml_ros" / "models" / "cmaml-trpo-lag-protocol"
ROGUE_UPDATE = 900_000
CMD_TIMEOUT_S = 0.5
MOVING = 0.05  # m/s: a robot slower than this has stopped


class Proc:
    """One node: its command, its current process and log, its incarnations."""

    def __init__(self, name: str, argv_fn, env: dict, work: Path):
        self.name, self.argv_fn, self.env, self.work = name, argv_fn, env, work
        self.p: subprocess.Popen | None = None
        self.n = 0
        self.started_at = 0.0
        self.rss: list[tuple[float, float]] = []  # this incarnation's samples
        self.longest: list[tuple[float, float]] = []  # the longest-lived incarnation's

    @property
    def log(self) -> Path:
        return self.work / f"{self.name}.{self.n}.log"

    def start(self) -> None:
        self.n += 1
        f = self.log.open("w")
        self.p = subprocess.Popen(
            [sys.executable, "-m", *self.argv_fn(self.n)],
            env=self.env,
            stdout=f,
            stderr=subprocess.STDOUT,
        )
        self.started_at = time.monotonic()
        self.rss = []

    def ready(self, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if "[cmaml_ros] ready:" in self.log.read_text(errors="replace"):
                return True
            if self.p.poll() is not None:
                return False
            time.sleep(0.2)
        return False

    def kill(self) -> None:
        if len(self.rss) > len(self.longest):
            self.longest = self.rss
        self.p.kill()
        self.p.wait(10)

    def stop(self) -> int | str:
        if len(self.rss) > len(self.longest):
            self.longest = self.rss
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
        try:
            return self.p.wait(20)
        except subprocess.TimeoutExpired:
            self.p.kill()
            return "killed"


class Watch:
    """This process's ROS side: robot speeds (odom), and the rogue policy publisher."""

    def __init__(self, work: Path):
        import rclpy
        import rclpy.executors
        from nav_msgs.msg import Odometry
        from std_msgs.msg import UInt8MultiArray

        from cmaml_ros.msgs_py import contract as C

        self.node = rclpy.create_node("_chaos_watch")
        self.speed = {"robot0": 0.0, "robot_d": 0.0}
        self.seen = {"robot0": 0.0, "robot_d": 0.0}
        self.lock = threading.Lock()
        for key, topic in (("robot0", "/robot0/odom"), ("robot_d", "/robot_d/odom")):
            self.node.create_subscription(
                Odometry, topic, lambda m, k=key: self._odom(k, m), C.STEP_QOS
            )
        self.rogue_pub = self.node.create_publisher(UInt8MultiArray, "/policy", C.LATCHED_QOS)
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

        self.rogue_key = Ed25519PrivateKey.generate()  # trusted by no one
        self.sent = 0
        self.executor = rclpy.executors.SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.running = True
        self.thread.start()

    def _odom(self, key, m) -> None:
        with self.lock:
            self.speed[key] = math.hypot(m.twist.twist.linear.x, m.twist.twist.linear.y)
            self.seen[key] = time.monotonic()

    def _spin(self) -> None:
        while self.running:
            self.executor.spin_once(timeout_sec=0.05)

    def rogue(self) -> None:
        """One forged (untrusted key) and one unsigned policy, both newer than anything."""
        from cmaml_ros.msgs_py.policy_msg import encode
        from cmaml_ros.rl.nets import GaussianPolicy

        pol = GaussianPolicy(60, 2, (64, 64))
        for signer in (self.rogue_key, None):
            self.rogue_pub.publish(encode(pol, ROGUE_UPDATE + self.sent, signer=signer))
            self.sent += 1

    def stopped_after(self, key: str, t0: float, timeout_s: float) -> float | None:
        """Seconds from t0 until `key` moved slower than MOVING (from its odometry; None: it
        never stopped within timeout_s, or its odometry stopped coming)."""
        end = t0 + timeout_s
        while time.monotonic() < end:
            with self.lock:
                speed, seen = self.speed[key], self.seen[key]
            if seen > t0 and speed < MOVING:
                return seen - t0
            time.sleep(0.01)
        return None

    def close(self) -> None:
        self.running = False
        self.thread.join(2)
        self.node.destroy_node()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--quick", action="store_true", help="2 minutes, faults every 8-15 s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/results/chaos.json")
    ap.add_argument("--work", default="", help="keep logs and bags here (default: a temp dir)")
    ap.add_argument(
        "--resummarize",
        metavar="JSON",
        help="recompute a result's figures from its per-fault records",
    )
    args = ap.parse_args()
    if args.resummarize:
        old = json.loads(Path(args.resummarize).read_text())
        new = _summary(
            old["per_fault"],
            old["rss_growth_mb_after_warmup"],
            old["exit_codes"],
            old["minutes"] * 60,
            old["untrusted_policies_sent"],
            old["untrusted_policies_accepted"],
            old["work_dir"],
        )
        Path(args.out).write_text(json.dumps(new, indent=1) + "\n")
        print(json.dumps({k: v for k, v in new.items() if k != "per_fault"}, indent=1))
        return 0 if new["ok"] else 1
    minutes = 2.0 if args.quick else args.minutes
    gap = (8.0, 15.0) if args.quick else (30.0, 90.0)
    warmup_s = 20.0 if args.quick else 120.0
    rng = random.Random(args.seed)
    domain = 150 + os.getpid() % 40
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="cmaml_chaos_"))
    work.mkdir(parents=True, exist_ok=True)

    from cmaml_ros.models import RELEASE_KEYS
    from cmaml_ros.signing import new_keypair

    priv, learner_pub = new_keypair(work / "learner_key", "chaos learner")
    pub = work / "trusted.pub"  # the learner's key and the release key (the shipped model's)
    pub.write_text(learner_pub.read_text() + RELEASE_KEYS.read_text())
    rt = ["-p", "mode:=realtime", "-p", "rate_hz:=50.0", "-p", f"cmd_timeout_s:={CMD_TIMEOUT_S}"]
    procs = {
        "sim": Proc(
            "sim",
            lambda n: ["cmaml_ros.sim_node", "--ros-args", "-p", "num_envs:=2", *rt,
                       "-p", "cost_budget:=5.0"],
            env, work,
        ),
        "monitor": Proc("monitor", lambda n: ["cmaml_ros.safety_monitor"], env, work),
        "recorder": Proc(
            "recorder",
            lambda n: ["cmaml_ros.bags.recorder", "--ros-args", "-p", f"out:={work / f'bag_{n}'}",
                       "-p", "discover_s:=0.5"],
            env, work,
        ),
        "learner": Proc(
            "learner",
            lambda n: ["cmaml_ros.learner_node", "--ros-args", "-p", "mode:=finetune",
                       "-p", "updates:=0", "-p", "steps_per_update:=500",
                       "-p", f"init:={MODEL}", "-p", "finetune_profile:=protocol",
                       "-p", f"signing_key:={priv}", "-p", f"out:={work / 'learner'}",
                       "-p", "resume:=true", "-p", "timeout_s:=30.0"],
            env, work,
        ),
        "sim_d": Proc(
            "sim_d",
            lambda n: ["cmaml_ros.sim_node", "--ros-args", "-r", "__ns:=/robot_d", *rt],
            env, work,
        ),
        "deployer": Proc(
            "deployer",
            lambda n: ["cmaml_ros.deploy_node", "--ros-args", "-r", "__ns:=/robot_d",
                       "-r", "policy:=/policy", "-p", f"policy:={MODEL}",
                       "-p", f"trusted_keys:={pub}"],
            env, work,
        ),
    }  # fmt: skip
    import rclpy

    from cmaml_ros.ros.session import exit_if_stuck, ros_session

    faults: list[dict] = []
    with ros_session([]):
        watch = Watch(work)

        def activate_deployer() -> bool:
            """configure + activate, each by `cmaml-ros lifecycle set` in its own process (as
            an operator or a launch file's event handler would), retried while the new
            incarnation's services are still being discovered."""
            for t in ("configure", "activate"):
                for _attempt in range(3):
                    r = subprocess.run(
                        [sys.executable, "-m", "cmaml_ros.cli", "lifecycle", "set",
                         "/robot_d/deploy", t, "--timeout", "20"],
                        env=env, capture_output=True, text=True, timeout=120,
                    )  # fmt: skip
                    if r.returncode == 0:
                        break
                    print(f"chaos: deployer {t}: {r.stderr.strip()[-300:]}", flush=True)
                else:
                    return False
            return True

        for name in ("sim", "sim_d", "monitor", "recorder", "learner", "deployer"):
            procs[name].start()
            assert procs[name].ready(180), (
                f"{name} never ready: {procs[name].log.read_text()[-2000:]}"
            )
        assert activate_deployer(), "the deployer did not activate"
        t0 = time.monotonic()
        next_fault = t0 + rng.uniform(*gap)
        next_rogue = t0 + 2.0
        next_rss = t0
        while time.monotonic() - t0 < minutes * 60:
            now = time.monotonic()
            if now >= next_rss:
                for p in procs.values():
                    if p.p.poll() is None:
                        p.rss.append((now - p.started_at, rss_mb(p.p.pid)))
                next_rss = now + 5.0
            if now >= next_rogue:
                watch.rogue()
                next_rogue = now + 5.0
            if now >= next_fault:
                faults.append(_fault(rng.choice(sorted(procs)), procs, watch, work,
                                     activate_deployer))  # fmt: skip
                print(f"chaos: {json.dumps(faults[-1])}", flush=True)
                next_fault = time.monotonic() + rng.uniform(*gap)
            for name, p in procs.items():
                if p.p.poll() is not None:  # died without a fault: a finding, then respawned
                    faults.append(
                        {
                            "node": name,
                            "died_by_itself": p.p.returncode,
                            "log_tail": p.log.read_text(errors="replace")[-800:],
                        }
                    )
                    p.start()
                    p.ready(180)
            time.sleep(0.2)
        elapsed = time.monotonic() - t0
        codes = {name: p.stop() for name, p in procs.items()}
        accepted_rogue = _rogue_accepted(work)
        rss = _rss_growth(procs, warmup_s)
        result = _summary(faults, rss, codes, elapsed, watch.sent, accepted_rogue, work)
        print(json.dumps(result, indent=1))
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
        # The result is written before this process's own DDS teardown, which runs right
        # after peers were killed: the moment Fast DDS's teardown deadlock is likeliest
        # (ros/session.exit_if_stuck)
        with exit_if_stuck(10.0):
            watch.close()
            rclpy.shutdown()
    return 0 if result["ok"] else 1


def _learner_updates(work: Path) -> int:
    f = work / "learner" / "updates.csv"
    if not f.exists():
        return 0
    return max(0, len(f.read_text().splitlines()) - 1)


def _fault(name: str, procs: dict, watch: Watch, work: Path, activate_deployer) -> dict:
    p = procs[name]
    rec: dict = {"node": name, "incarnation": p.n}
    before = _learner_updates(work) if name == "learner" else None
    robot = {"learner": "robot0", "deployer": "robot_d"}.get(name)
    with watch.lock:
        moving = watch.speed[robot] if robot else 0.0
    t_kill_wall = time.time()
    t_kill = time.monotonic()
    p.kill()
    if robot:
        rec["speed_at_kill"] = round(moving, 3)
        stopped = watch.stopped_after(robot, t_kill, 10.0)
        rec["moved_after_commander_died_s"] = None if stopped is None else round(stopped, 3)
        sim = procs["sim" if name == "learner" else "sim_d"]
        rec["watchdog_braked_after_s"] = _braked_after(sim.log, t_kill_wall)
    killed_bag = work / f"bag_{p.n}"
    p.start()
    rec["recovered"] = p.ready(180)
    rec["recovery_s"] = round(time.monotonic() - t_kill, 2)
    if name == "recorder":  # repaired after the respawn (the new recorder is not held up)
        rec["bag_gap_s"] = _bag_gap(killed_bag, t_kill_wall)
    if name == "deployer" and rec["recovered"]:
        rec["recovered"] = activate_deployer()
    if name == "learner":
        rec["updates_before_kill"] = before
        m = None
        end = time.monotonic() + 60
        while m is None and time.monotonic() < end:
            m = re.search(r"resumed from .* at update (\d+)", p.log.read_text(errors="replace"))
            if m is None and "fresh run" in p.log.read_text(errors="replace"):
                break
            time.sleep(0.2)
        resumed = int(m.group(1)) if m else 0
        rec["resumed_at_update"] = resumed
        rec["updates_lost"] = max(0, before - resumed)
    return rec


BRAKE = re.compile(r"\[WARN\] \[(\d+\.\d+)\] \[[^\]]*\]: no fresh command for")


def _braked_after(log: Path, t_kill_wall: float) -> float | None:
    """Seconds from the kill to the sim's watchdog line (its ROS log stamp), or None."""
    for m in BRAKE.finditer(log.read_text(errors="replace")):
        if float(m.group(1)) >= t_kill_wall:
            return round(float(m.group(1)) - t_kill_wall, 3)
    return None


def _bag_gap(bag: Path, t_kill_wall: float) -> float | None:
    """Seconds between the killed recorder's last recorded message and the kill, once its bag
    is repaired (`cmaml-ros bag repair`); None if the bag cannot be read."""
    r = subprocess.run(
        [sys.executable, "-m", "cmaml_ros.cli", "bag", "repair", str(bag), "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    if r.returncode != 0:
        return None
    from mcap.reader import make_reader

    last = 0
    for f in sorted(bag.glob("*.mcap")):
        with f.open("rb") as fh:
            for _schema, _channel, message in make_reader(fh).iter_messages():
                last = max(last, message.log_time)
    return round(t_kill_wall - last / 1e9, 3) if last else None


def _rogue_accepted(work: Path) -> int:
    n = 0
    for log in work.glob("deployer.*.log"):
        for m in re.finditer(r"loaded policy update (\d+)", log.read_text(errors="replace")):
            n += int(m.group(1)) >= ROGUE_UPDATE
    return n


def _rss_growth(procs, warmup_s) -> dict:
    rss = {}
    for name, p in procs.items():
        s = [r for t, r in p.longest if t >= warmup_s]
        rss[name] = round(s[-1] - s[0], 1) if len(s) >= 2 else None
    return rss


def _summary(faults, rss, codes, elapsed, sent, accepted, work) -> dict:
    """The figures from the per-fault records (also `--resummarize`: an old JSON again)."""
    kills = [f for f in faults if "recovered" in f]
    # Every commander kill: the sim's watchdog must brake within cmd_timeout_s + a tick,
    # unless it was braking already (no command came before the kill: no new brake line;
    # counted apart, with the robot standing). A robot moving at the kill must stop.
    commander = [f for f in kills if "speed_at_kill" in f]
    driven = [f for f in commander if f["speed_at_kill"] >= MOVING]
    moved = [f.get("moved_after_commander_died_s") for f in driven]
    lost = [f["updates_lost"] for f in kills if "updates_lost" in f]
    gaps = [f["bag_gap_s"] for f in kills if "bag_gap_s" in f]
    never_stopped = sum(m is None for m in moved)
    worst_moved = max((m for m in moved if m is not None), default=None)
    braked = [f.get("watchdog_braked_after_s") for f in commander]
    worst_brake = max((b for b in braked if b is not None), default=None)
    result = {
        "minutes": round(elapsed / 60, 2),
        "faults": len(kills),
        "recoveries": sum(bool(f["recovered"]) for f in kills),
        "recovery_s_max": max((f["recovery_s"] for f in kills), default=None),
        "died_by_itself": [f for f in faults if "died_by_itself" in f],
        "learner_kills": len(lost),
        "learner_updates_lost_max": max(lost, default=None),
        "recorder_kills": len(gaps),
        "bag_gap_s_max": max((g for g in gaps if g is not None), default=None),
        "bags_unreadable": sum(g is None for g in gaps),
        "commander_kills": len(commander),
        "commander_kills_while_moving": len(driven),
        "moved_after_commander_died_s_max": worst_moved,
        "watchdog_braked_after_s_max": worst_brake,
        # no brake line after the kill: the sim was braking already (robot standing) or the
        # watchdog failed (robot moving): the second is a failure
        "watchdog_no_brake_robot_standing": sum(
            f.get("watchdog_braked_after_s") is None and f["speed_at_kill"] < MOVING
            for f in commander
        ),
        "watchdog_never_braked": sum(f.get("watchdog_braked_after_s") is None for f in driven),
        "robot_never_stopped": never_stopped,
        "cmd_timeout_s": CMD_TIMEOUT_S,
        "untrusted_policies_sent": sent,
        "untrusted_policies_accepted": accepted,
        "rss_growth_mb_after_warmup": rss,
        "exit_codes": codes,
        "per_fault": faults,
        "work_dir": str(work),
    }
    tick = 1 / 50
    result["ok"] = bool(
        result["recoveries"] == result["faults"]
        and not result["died_by_itself"]
        and (result["learner_updates_lost_max"] or 0) <= 1
        and result["bags_unreadable"] == 0
        and never_stopped == 0
        and result["watchdog_never_braked"] == 0
        and (worst_brake is None or worst_brake <= CMD_TIMEOUT_S + tick)
        and accepted == 0
    )
    return result


if __name__ == "__main__":
    from cmaml_ros.ros.session import exit_now

    exit_now(main())  # (skips the interpreter's teardown of DDS, as the nodes do)
