"""Three hosts on this machine, for real: network namespaces joined by veth links.

    sudo .venv/bin/python scripts/netns_cluster.py [--profile smoke] [--set KEY=VALUE ...]
        [--iterations 2] [--json FILE] [--keep-dir DIR]

What it builds (every address lives only in namespaces this script creates; nothing is added
to the machine's own network, and everything is torn down on exit, on an error and on
SIGINT/SIGTERM):

    <p>-lan   a bridge, no address and no uplink: a switch joining the three hosts
    <p>-head  10.231.0.1   Ray head (1 CPU), the drivers, the Fast DDS discovery server
    <p>-work  10.231.0.2   Ray worker (1 CPU)
    <p>-sims  10.231.0.3   sim_node

Each host's default route points into the bridge, so programs that look for "the" network
(Ray picks its node address that way) find this one, and a packet for anywhere else ends at a
switch with no way out. Between the namespaces DDS uses UDP only (FASTDDS_BUILTIN_TRANSPORTS=
UDPv4): they share /dev/shm, and Fast DDS's shared-memory transport would otherwise carry the
data past the network. The bytes each host's link carried are reported.

What it runs and checks, in order:
1. `meta-train --backend local --workers 1`: the one-host reference (its per-iteration time is
   the efficiency's baseline), and `--backend ray --workers 2` on a local Ray of this
   machine's two cores (Ray's own cost on one host, beside which the network's shows);
2. the same with `--backend ray --workers 2` on the two-host Ray cluster: the parameters and
   the metrics (all but the seconds column) must equal the reference's bit for bit;
3. the same again, with every process of the worker's host killed (SIGKILL) while a task runs
   there: Ray reruns the lost tasks on the head and the result must still equal the reference;
4. sims on the third host found only through a discovery server on the head: a learner_node
   meta-trains on them and must equal an in-process run on the same fleet size; a process on
   the head without ROS_DISCOVERY_SERVER must not see the sims.

It prints one JSON report (and writes it to --json): per check, ok and its figures. Exit 0
when every check holds, 1 when one fails, 2 when namespaces cannot be made here (not root, or
`ip netns` refused), with the reason.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
BIN = Path(sys.executable).parent
SUBNET = "10.231.0"
HOSTS = {"head": 1, "work": 2, "sims": 3}  # role -> last address byte
RAY_PORT = 6379
DS_PORT = 11811
# The head's GCS declares a node dead after this many missed health checks of this period:
# seconds, not Ray's default half minute, so the kill check does not wait that long.
RAY_HEALTH = {"RAY_health_check_period_ms": "1000", "RAY_health_check_failure_threshold": "3"}


RETRY = "Task _run_ray_job failed. There are 3 retries remaining, so the task will be retried"


class Refused(RuntimeError):
    """Namespaces cannot be made here (not root, or the kernel refuses)."""


def sh(*argv: str, check: bool = True, timeout: float = 30.0) -> subprocess.CompletedProcess:
    r = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    if check and r.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: {r.stderr.strip() or r.stdout.strip()}")
    return r


class Hosts:
    """The namespaces and links; `close()` ends every process inside them and removes them."""

    def __init__(self, prefix: str):
        self.prefix = prefix
        self.names = {role: f"{prefix}-{role}" for role in HOSTS}
        self.lan = f"{prefix}-lan"
        self.made: list[str] = []

    def ip(self, role: str) -> str:
        return f"{SUBNET}.{HOSTS[role]}"

    def up(self) -> None:
        if os.geteuid() != 0:
            raise Refused(f"network namespaces need root (this runs as uid {os.geteuid()})")
        r = sh("ip", "netns", "add", self.lan, check=False)
        if r.returncode != 0:
            raise Refused(f"`ip netns add` refused: {r.stderr.strip()}")
        self.made.append(self.lan)
        sh("ip", "-n", self.lan, "link", "add", "br0", "type", "bridge")
        sh("ip", "-n", self.lan, "link", "set", "br0", "up")
        for role, ns in self.names.items():
            sh("ip", "netns", "add", ns)
            self.made.append(ns)
            sh("ip", "-n", ns, "link", "set", "lo", "up")
            # both ends are made inside the namespaces: the machine's own links are untouched
            sh(
                "ip",
                "link",
                "add",
                "eth0",
                "netns",
                ns,
                "type",
                "veth",
                "peer",
                "name",
                role,
                "netns",
                self.lan,
            )
            sh("ip", "-n", self.lan, "link", "set", role, "master", "br0", "up")
            sh("ip", "-n", ns, "addr", "add", f"{self.ip(role)}/24", "dev", "eth0")
            sh("ip", "-n", ns, "link", "set", "eth0", "up")
            sh("ip", "-n", ns, "route", "add", "default", "dev", "eth0")

    def run(self, role: str, argv: list[str], env: dict, **kw) -> subprocess.CompletedProcess:
        return subprocess.run(["ip", "netns", "exec", self.names[role], *argv], env=env, **kw)

    def start(self, role: str, argv: list[str], env: dict, log: Path) -> subprocess.Popen:
        out = log.open("w")
        cmd = ["ip", "netns", "exec", self.names[role], *argv]
        return subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT)

    def pids(self, role: str) -> list[int]:
        r = sh("ip", "netns", "pids", self.names[role], check=False)
        return [int(p) for p in r.stdout.split()]

    def link_bytes(self, role: str) -> dict:
        """rx/tx bytes of the host's end of its link."""
        r = sh("ip", "-n", self.names[role], "-j", "-s", "link", "show", "eth0")
        stats = json.loads(r.stdout)[0]["stats64"]
        return {"rx": stats["rx"]["bytes"], "tx": stats["tx"]["bytes"]}

    def kill_all(self, role: str, sig=signal.SIGKILL) -> int:
        pids = self.pids(role)
        for p in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p, sig)
        return len(pids)

    def close(self) -> None:
        for ns in reversed(self.made):
            role = next((r for r, n in self.names.items() if n == ns), None)
            if role is not None:
                self.kill_all(role, signal.SIGTERM)
                deadline = time.monotonic() + 5
                while self.pids(role) and time.monotonic() < deadline:
                    time.sleep(0.1)  # a bounded wait for their exit, then SIGKILL
                self.kill_all(role)
            sh("ip", "netns", "del", ns, check=False)
        self.made.clear()


def ray_dir(pid: int | None = None) -> Path:
    """Where this run's Ray nodes keep their sessions: short, as Ray's socket paths must be
    (a Unix socket's path has at most 107 bytes)."""
    return Path(f"/tmp/cmc{os.getpid() if pid is None else pid}")


def stale_namespaces() -> list[str]:
    """Namespaces an earlier run of this script left (its process gone): `cmc<pid>-*`."""
    r = sh("ip", "netns", "list", check=False)
    out = []
    for line in r.stdout.splitlines():
        name = line.split()[0] if line.split() else ""
        head, _, _ = name.partition("-")
        if head.startswith("cmc") and head[3:].isdigit() and not Path(f"/proc/{head[3:]}").exists():
            out.append(name)
    return out


def base_env() -> dict:
    env = dict(os.environ)
    for k in ("RAY_ADDRESS", "ROS_DISCOVERY_SERVER", "ROS_STATIC_PEERS", "ROS_SUPER_CLIENT"):
        env.pop(k, None)
    env.update(
        PYTHONUNBUFFERED="1",
        PYTHONPATH=str(ROOT),
        RAY_USAGE_STATS_ENABLED="0",
        ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",  # the namespaces' subnet: nowhere else to go
        FASTDDS_BUILTIN_TRANSPORTS="UDPv4",
    )
    return env


def meta_rows(path: Path) -> list[dict]:
    """metrics.csv without its wall-clock column."""
    return [{k: v for k, v in r.items() if k != "seconds"} for r in csv.DictReader(path.open())]


def seconds(path: Path) -> float:
    """The meta-iterations' time after the first: iteration 1 of a Ray run also pays for
    starting its workers (a process and its imports on each host)."""
    rows = list(csv.DictReader(path.open()))[1:]
    return sum(float(r["seconds"]) for r in rows)


def same_run(a: Path, b: Path) -> dict:
    return {
        "init_identical": (a / "init.safetensors").read_bytes()
        == (b / "init.safetensors").read_bytes(),
        "metrics_identical": meta_rows(a / "metrics.csv") == meta_rows(b / "metrics.csv"),
    }


def running_task(hosts: Hosts, role: str) -> bool:
    """A Ray worker on the host is running a task (its process title names the function)."""
    for p in hosts.pids(role):
        with contextlib.suppress(OSError):
            if Path(f"/proc/{p}/cmdline").read_bytes().startswith(b"ray::_run_ray_job"):
                return True
    return False


def wait_for(pred, timeout_s: float, what: str, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"{what}: the process ended first (exit {proc.returncode})")
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what}: not within {timeout_s:.0f} s")
        time.sleep(0.05)


class Cluster:
    def __init__(self, args, work: Path):
        self.args, self.work = args, work
        self.hosts = Hosts(f"cmc{os.getpid()}")
        self.env = base_env()
        self.head = f"{self.hosts.ip('head')}:{RAY_PORT}"

    def meta_train(self, out: str, backend: str, workers: int, role: str | None, **kw):
        a = self.args
        argv = [PY, "-m", "cmaml_ros.cli", "meta-train", "--algo", a.algo, "--profile", a.profile]
        for kv in [*a.set, f"meta_iterations={a.iterations}"]:
            argv += ["--set", kv]
        argv += ["--workers", str(workers), "--backend", backend, "--out", str(self.work / out)]
        if backend == "ray" and role is not None:
            argv += ["--ray-address", self.head]
        log = self.work / f"{out}.log"
        if role is None:
            with log.open("w") as f:
                subprocess.run(
                    argv,
                    env=self.env,
                    stdout=f,
                    stderr=subprocess.STDOUT,
                    timeout=a.timeout,
                    check=False,
                )
            return None
        return self.hosts.start(role, argv, self.env, log)

    def check_run(self, name: str, p: subprocess.Popen | None) -> None:
        if p is not None:
            rc = p.wait(timeout=self.args.timeout)
            if rc != 0:
                tail = (self.work / f"{name}.log").read_text()[-3000:]
                raise RuntimeError(f"{name} exited {rc}:\n{tail}")

    def ray_start(self) -> None:
        h = self.hosts
        env = {**self.env, **RAY_HEALTH}
        common = ["--num-cpus", "1", "--disable-usage-stats"]
        for role, extra in (
            ("head", ["--head", "--port", str(RAY_PORT), "--include-dashboard", "false"]),
            ("work", ["--address", self.head]),
        ):
            argv = [str(BIN / "ray"), "start", *extra, "--node-ip-address", h.ip(role), *common]
            argv += ["--temp-dir", str(ray_dir() / role)]
            r = h.run(role, argv, env, capture_output=True, text=True, timeout=120)
            if r.returncode != 0:
                raise RuntimeError(f"ray start on {role}: {r.stdout[-1500:]}{r.stderr[-1500:]}")
        self.wait_nodes(2)

    def alive_nodes(self) -> int:
        code = (
            f"import ray; ray.init(address={self.head!r}, logging_level='ERROR');"
            "print(sum(n['Alive'] for n in ray.nodes()))"
        )
        r = self.hosts.run(
            "head", [PY, "-c", code], self.env, capture_output=True, text=True, timeout=60
        )
        return int(r.stdout.strip().splitlines()[-1]) if r.returncode == 0 else -1

    def wait_nodes(self, n: int) -> None:
        deadline = time.monotonic() + 60
        while (got := self.alive_nodes()) != n:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the Ray cluster has {got} live node(s), not {n}")
            time.sleep(0.5)

    def ros_check(self) -> dict:
        """Sims on their host, a learner on the head, discovery only through the server."""
        a, h = self.args, self.hosts
        env = {**self.env, "ROS_DOMAIN_ID": "42"}
        server = f"{h.ip('head')}:{DS_PORT}"
        ds = h.start(
            "head",
            [
                PY,
                "-m",
                "cmaml_ros.cli",
                "discovery-server",
                "--address",
                h.ip("head"),
                "--port",
                str(DS_PORT),
            ],
            env,
            self.work / "ds.log",
        )
        wait_for(lambda: _udp_listening(h, "head", DS_PORT), 30, "the discovery server", ds)
        client = {**env, "ROS_DISCOVERY_SERVER": server}
        task = _first_task(a.suite)
        sim_argv = [
            PY,
            "-m",
            "cmaml_ros.sim_node",
            "--ros-args",
            "-p",
            f"suite:={a.suite}",
            "-p",
            f"task:={task}",
            "-p",
            f"num_envs:={a.robots}",
        ]
        sim = h.start("sims", sim_argv, client, self.work / "sim.log")
        out = self.work / "ros-meta"
        learner = [
            PY,
            "-m",
            "cmaml_ros.learner_node",
            "--ros-args",
            "-p",
            "namespaces:=['*']",
            "-p",
            f"out:={out}",
            "-p",
            f"suite:={a.suite}",
            "-p",
            "mode:=meta-train",
            "-p",
            f"profile:={a.profile}",
            "-p",
            f"meta_iterations:={a.iterations}",
            "-p",
            f"steps_per_update:={a.ros_steps}",
            "-p",
            "min_sims:=1",
            "-p",
            "discover_s:=60.0",
            "-p",
            "timeout_s:=30.0",
        ]
        before = h.link_bytes("sims")
        t0 = time.monotonic()
        r = h.run("head", learner, client, capture_output=True, text=True, timeout=a.timeout)
        took = time.monotonic() - t0
        if r.returncode != 0:
            raise RuntimeError(
                f"learner_node on the head exited {r.returncode}: {r.stderr[-2000:]}"
            )
        after = h.link_bytes("sims")
        # the same run in one process, on a fleet of the same size
        ref = [
            PY,
            "-m",
            "cmaml_ros.cli",
            "meta-train",
            "--algo",
            "cmaml-trpo-lag",
            "--profile",
            a.profile,
            "--set",
            f"num_envs={a.robots}",
            "--set",
            f"steps_per_env={a.ros_steps}",
            "--set",
            f"meta_iterations={a.iterations}",
            "--set",
            f"suite={a.suite}",
            "--set",
            "goal_lidar=false",
            "--set",
            "workers=1",
            "--cost-limit",
            "5",
            "--out",
            str(self.work / "ros-ref"),
        ]
        with (self.work / "ros-ref.log").open("w") as f:
            subprocess.run(ref, env=env, stdout=f, stderr=subprocess.STDOUT, timeout=a.timeout)
        blind = h.run(
            "head",
            [PY, "-m", "cmaml_ros.cli", "node", "list", "--wait", "3"],
            env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        sim.terminate()
        ds.terminate()
        for p in (sim, ds):
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=10)
        return {
            **same_run(out, self.work / "ros-ref"),
            "learner_s": round(took, 2),
            "sims_link_bytes": {k: after[k] - before[k] for k in after},
            "found_sims_through_server": "meta-training on 1 sim(s)" in r.stderr + r.stdout,
            "without_server_sees_sim": "/sim" in blind.stdout,
            "without_server_rc": blind.returncode,
        }

    def go(self) -> dict:
        a, h = self.args, self.hosts
        report: dict = {"profile": a.profile, "set": a.set, "iterations": a.iterations}
        h.up()
        report["hosts"] = {role: h.ip(role) for role in HOSTS}
        self.meta_train("local", "local", 1, None)
        self.meta_train("ray-1-host", "ray", 2, None)  # a local Ray of this machine's 2 cores
        self.ray_start()
        before = h.link_bytes("work")
        p = self.meta_train("ray", "ray", 2, "head")
        self.check_run("ray", p)
        after = h.link_bytes("work")
        t_local, t_ray = (
            seconds(self.work / "local/metrics.csv"),
            seconds(self.work / "ray/metrics.csv"),
        )
        report["two_hosts"] = {
            **same_run(self.work / "local", self.work / "ray"),
            "timed_iterations": a.iterations - 1,
            "local_1_worker_s": round(t_local, 2),
            "ray_2_hosts_s": round(t_ray, 2),
            "speedup": round(t_local / t_ray, 3),
            "efficiency": round(t_local / (2 * t_ray), 3),
            # the same Ray run on one host with both cores: what the network costs beside Ray
            "ray_1_host_2_cpus_s": round(t_one := seconds(self.work / "ray-1-host/metrics.csv"), 2),
            "ray_1_host_efficiency": round(t_local / (2 * t_one), 3),
            "ray_1_host_identical": same_run(self.work / "local", self.work / "ray-1-host"),
            "worker_link_bytes": {k: after[k] - before[k] for k in after},
        }
        # the kill: every process of the worker's host, while a task of iteration 1 runs there
        p = self.meta_train("ray-kill", "ray", 2, "head")
        wait_for(lambda: running_task(h, "work"), a.timeout, "a task on the worker", p)
        killed = h.kill_all("work")
        t_kill = time.monotonic()
        self.check_run("ray-kill", p)
        report["worker_killed"] = {
            **same_run(self.work / "local", self.work / "ray-kill"),
            "processes_killed": killed,
            # Ray's driver log: the lost task's failure and its rerun
            "retries_logged": (self.work / "ray-kill.log").read_text().count(RETRY),
            "finished_s_after_kill": round(time.monotonic() - t_kill, 2),
            "live_nodes_after": self.alive_nodes(),
        }
        report["ros_through_discovery_server"] = self.ros_check()
        return report


def _udp_listening(h: Hosts, role: str, port: int) -> bool:
    r = h.run(
        role, ["cat", "/proc/net/udp"], os.environ, capture_output=True, text=True, timeout=10
    )
    return any(int(ln.split()[1].split(":")[1], 16) == port for ln in r.stdout.splitlines()[1:])


def _first_task(suite: str) -> int:
    from cmaml_ros.env import task_suite

    return int(task_suite(suite).seeds[0])


def verdict(r: dict) -> list[str]:
    """The checks that failed."""
    bad = []
    for part in ("two_hosts", "worker_killed", "ros_through_discovery_server"):
        for k in ("init_identical", "metrics_identical"):
            if not r.get(part, {}).get(k):
                bad.append(f"{part}.{k}")
    if not all(r.get("two_hosts", {}).get("ray_1_host_identical", {}).values() or [False]):
        bad.append("two_hosts.ray_1_host_identical")
    killed = r.get("worker_killed", {})
    if killed.get("live_nodes_after") != 1 or not killed.get("retries_logged"):
        bad.append("worker_killed.rerun")
    ros = r.get("ros_through_discovery_server", {})
    if not ros.get("found_sims_through_server") or ros.get("without_server_sees_sim"):
        bad.append("ros_through_discovery_server.discovery")
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", default="smoke")
    ap.add_argument("--algo", default="cmaml-trpo-lag")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="profile overrides for the Ray runs",
    )
    ap.add_argument("--iterations", type=int, default=2, help=">= 2: the first is not timed")
    ap.add_argument("--suite", default="env2")
    ap.add_argument("--robots", type=int, default=2, help="robots of the sim on the third host")
    ap.add_argument("--ros-steps", type=int, default=150, help="the learner's steps per update")
    ap.add_argument("--timeout", type=float, default=600.0, help="bound of each run, seconds")
    ap.add_argument("--json", help="also write the report here")
    ap.add_argument("--keep-dir", help="run in this directory and keep it (logs, runs)")
    args = ap.parse_args(argv)
    if args.iterations < 2:
        ap.error("--iterations must be >= 2 (the first one is not timed)")
    for ns in stale_namespaces():  # an earlier run killed before its teardown
        sh("ip", "netns", "del", ns, check=False)
        shutil.rmtree(ray_dir(int(ns.partition("-")[0][3:])), ignore_errors=True)
    work = Path(args.keep_dir) if args.keep_dir else Path(tempfile.mkdtemp(prefix="cmc-"))
    work.mkdir(parents=True, exist_ok=True)
    cluster = Cluster(args, work)
    atexit.register(cluster.hosts.close)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: sys.exit(130))  # unwinds through the finally below
    try:
        report = cluster.go()
    except Refused as e:
        print(f"netns_cluster: skipped: {e}", file=sys.stderr)
        return 2
    except Exception as e:
        print(f"netns_cluster: failed: {e}\n(logs in {work})", file=sys.stderr)
        args.keep_dir = str(work)
        return 1
    finally:
        cluster.hosts.close()
        shutil.rmtree(ray_dir(), ignore_errors=True)
        if not args.keep_dir:
            shutil.rmtree(work, ignore_errors=True)
    report["failed"] = verdict(report)
    text = json.dumps(report, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 1 if report["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
