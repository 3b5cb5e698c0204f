"""`cmaml-ros launch FILE`: ROS 2's YAML launch format, for this project's nodes.

PyPI has no `ros2 launch`, so this reads the subset of the format a stack of our nodes
needs and starts them the way `ros2 launch` would:

    launch:
    - arg: {name: task, default: "5"}
    - node:
        pkg: cmaml_ros
        exec: sim_node                 # sim_node | learner_node | safety_monitor |
        name: sim                      #   deploy_node | recorder | viz_node
        namespace: /robot1             # optional
        param:
        - {name: task, value: $(var task)}
        - {from: config/sim_node.yaml}  # a params file (relative: to the launch file)
        remap:
        - {from: cmd_vel, to: /teleop/cmd_vel}
        on_exit: shutdown               # optional: when this node exits, end the launch
        if: $(var viz)                  # optional: start it only when true (`unless`: false)

Nodes start in file order, each once the one before printed its readiness line (every node
here prints one when it is built and on the graph); two nodes of one name in one namespace
are refused (`-r __node:=NAME` names only the node itself: its helper nodes are named after
it, `session.helper_node`); `$(var NAME)` takes an `arg` (its
default, or NAME:=VALUE on the command line); `$(equals A B)`, `$(not-equals A B)` and
`$(if COND A B)` as in ROS 2 launch (e.g. `if: $(not-equals $(var filter) none)`); `$(stamp)` is the launch's start time as
rosbag2 stamps a bag (`2026_12_24-16_50_03`), one value per launch, so an output default
such as `runs/launch_$(stamp)` is new each run (cmaml-ros launch's own: ros2 launch has
none). Ctrl-C or SIGTERM ends every node with SIGINT (the last started first), then the
exit codes are reported; the launch exits 0 when every node did. A node that exits 0 by
itself leaves the others running, unless it has `on_exit: shutdown` (then the launch ends,
as planned); one that fails ends the launch.
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from cmaml_ros.files import TooLarge, read_bounded
from cmaml_ros.ros.procs import stop
from cmaml_ros.ros.session import READY_LINE

EXECUTABLES = {
    "sim_node": "cmaml_ros.sim_node",
    "learner_node": "cmaml_ros.learner_node",
    "safety_monitor": "cmaml_ros.safety_monitor",
    "safety_filter": "cmaml_ros.safety_filter",
    "deploy_node": "cmaml_ros.deploy_node",
    "recorder": "cmaml_ros.bags.recorder",
    "viz_node": "cmaml_ros.viz_node",
}
NODE_KEYS = {
    "pkg",
    "exec",
    "name",
    "namespace",
    "param",
    "remap",
    "on_exit",
    "output",
    "if",
    "unless",
}
_BOOL = {"true": True, "1": True, "false": False, "0": False}  # ROS launch's condition values
MAX_LAUNCH_BYTES = 1 << 20
_VAR = re.compile(r"\$\(var ([A-Za-z_][A-Za-z0-9_]*)\)")
_STAMP_KEY = "$(stamp)"  # no arg can be named this
_WORD = r"([^\s()$]+)"
_LOGIC = re.compile(rf"\$\((equals|not-equals|if) {_WORD}(?: {_WORD})?(?: {_WORD})?\)")


class LaunchError(ValueError):
    """A launch file that cannot be run as written."""


@dataclass
class NodeSpec:
    exec: str
    name: str
    argv: list[str]
    shutdown_on_exit: bool = False
    label: str = ""


@dataclass
class Launch:
    nodes: list[NodeSpec] = field(default_factory=list)


def _truth(v: str, path) -> bool:
    if v.strip().lower() not in _BOOL:
        raise LaunchError(f"{path}: $(if ...) needs true or false, got {v!r}")
    return _BOOL[v.strip().lower()]


def substitute(value, args: dict[str, str], path) -> str:
    text = str(value).replace("$(stamp)", args.get(_STAMP_KEY, ""))

    def repl(m):
        if m.group(1) not in args:
            raise LaunchError(f"{path}: $(var {m.group(1)}) names no arg")
        return args[m.group(1)]

    text = _VAR.sub(repl, text)

    # ROS 2 launch's $(equals A B), $(not-equals A B) and $(if COND A [B]), innermost first
    # (one word each, as the frontend splits them): a node or remap that depends on an arg's
    # value, e.g. the learner's cmd_vel remapped only when a safety filter runs
    def logic(m):
        op, a, b, c = m.group(1), m.group(2), m.group(3), m.group(4)
        if op == "if":
            return (b if _truth(a, path) else (c or "")) if b is not None else ""
        if b is None or c is not None:
            raise LaunchError(f"{path}: $({op} A B) takes two values")
        same = a.lower() == b.lower() if {a.lower(), b.lower()} <= set(_BOOL) else a == b
        return "true" if same == (op == "equals") else "false"

    for _ in range(32):  # bounded: each pass removes at least one expression
        text, n = _LOGIC.subn(logic, text)
        if not n:
            break
    if "$(" in text:
        raise LaunchError(f"{path}: {value!r}: a substitution this launcher does not read")
    return text


def _param_value(v) -> str:
    """A parameter value as ROS's command line takes it (YAML)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list):
        return (
            "["
            + ", ".join(_param_value(x) if not isinstance(x, str) else f"'{x}'" for x in v)
            + "]"
        )
    if v == "":
        return "''"  # an empty string, not YAML's null
    return str(v)


def load_launch(path: str | Path, overrides: dict[str, str] | None = None) -> Launch:
    path = Path(path)
    if not path.is_file():
        raise LaunchError(f"{path}: no such launch file")
    try:
        raw_bytes = read_bounded(path, MAX_LAUNCH_BYTES, "launch file")
    except (TooLarge, OSError) as e:
        raise LaunchError(str(e)) from None
    try:
        raw = yaml.safe_load(raw_bytes)
    except yaml.YAMLError as e:
        raise LaunchError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(raw, dict) or not isinstance(raw.get("launch"), list):
        raise LaunchError(f"{path}: expected a mapping with a `launch:` list")
    # $(stamp): this launch's start, as rosbag2 stamps a bag's name; one value for the whole file
    args: dict[str, str] = {_STAMP_KEY: time.strftime("%Y_%m_%d-%H_%M_%S")}
    launch = Launch()
    given = dict(overrides or {})
    for i, entry in enumerate(raw["launch"]):
        where = f"{path}: launch[{i}]"
        if not isinstance(entry, dict) or len(entry) != 1:
            raise LaunchError(f"{where}: each entry is one `arg:` or `node:`")
        ((kind, body),) = entry.items()
        if not isinstance(body, dict):
            raise LaunchError(f"{where}: `{kind}` must be a mapping")
        if kind == "arg":
            name = body.get("name")
            if not isinstance(name, str) or not name:
                raise LaunchError(f"{where}: an arg needs a name")
            if name in given:
                args[name] = given.pop(name)
            elif "default" in body:
                args[name] = substitute(body["default"], args, where)
            else:
                raise LaunchError(f"{where}: arg {name!r} has no default; pass {name}:=VALUE")
            continue
        if kind != "node":
            raise LaunchError(f"{where}: unknown entry `{kind}` (this launcher reads arg, node)")
        bad = sorted(set(body) - NODE_KEYS)
        if bad:
            raise LaunchError(f"{where}: unknown node keys {bad}; valid: {sorted(NODE_KEYS)}")
        wanted = True
        for cond in ("if", "unless"):
            if cond in body:
                v = substitute(body[cond], args, where).strip().lower()
                if v not in _BOOL:
                    raise LaunchError(f"{where}: `{cond}` must be true or false, got {v!r}")
                wanted = wanted and (_BOOL[v] if cond == "if" else not _BOOL[v])
        if body.get("pkg") != "cmaml_ros":
            raise LaunchError(f"{where}: pkg must be cmaml_ros, got {body.get('pkg')!r}")
        exe = body.get("exec")
        if exe not in EXECUTABLES:
            raise LaunchError(f"{where}: exec must be one of {', '.join(EXECUTABLES)}")
        argv = ["--ros-args"]
        name = substitute(body.get("name", exe), args, where)
        if "name" in body:
            argv += ["-r", f"__node:={name}"]
        if body.get("namespace"):
            argv += ["-r", f"__ns:={substitute(body['namespace'], args, where)}"]
        for p in body.get("param") or []:
            if not isinstance(p, dict):
                raise LaunchError(f"{where}: each param is {{name, value}} or {{from}}")
            if "from" in p:
                f = Path(substitute(p["from"], args, where))
                f = f if f.is_absolute() else (path.parent / f)
                if not f.is_file():
                    raise LaunchError(f"{where}: params file {f} does not exist")
                argv += ["--params-file", str(f)]
            elif "name" in p and "value" in p:
                value = p["value"]
                value = substitute(value, args, where) if isinstance(value, str) else value
                argv += ["-p", f"{p['name']}:={_param_value(value)}"]
            else:
                raise LaunchError(f"{where}: each param is {{name, value}} or {{from}}")
        for r in body.get("remap") or []:
            if not isinstance(r, dict) or "from" not in r or "to" not in r:
                raise LaunchError(f"{where}: each remap is {{from, to}}")
            argv += [
                "-r",
                f"{substitute(r['from'], args, where)}:={substitute(r['to'], args, where)}",
            ]
        on_exit = body.get("on_exit")
        if on_exit not in (None, "shutdown"):
            raise LaunchError(f"{where}: on_exit must be shutdown")
        ns = substitute(body.get("namespace") or "", args, where)
        if not wanted:
            continue
        label = f"/{ns.strip('/')}/{name}" if ns.strip("/") else f"/{name}"
        if any(n.label == label for n in launch.nodes):
            raise LaunchError(
                f"{where}: a second node named {label}; each node needs a name of its own"
            )
        launch.nodes.append(NodeSpec(exe, name, argv, on_exit == "shutdown", label))
    if given:
        raise LaunchError(f"{path}: no arg named {sorted(given)}")
    if not launch.nodes:
        raise LaunchError(f"{path}: no nodes")
    return launch


def run_launch(
    launch: Launch, env: dict | None = None, ready_timeout_s: float = 120.0, out=None
) -> int:
    """Start the nodes in order, each on its predecessor's readiness line; end them all on
    Ctrl-C / SIGTERM or when one exits; report the exit codes; 0 when every node exited 0."""
    out = out or sys.stdout
    stop_requested = threading.Event()
    old = {
        s: signal.signal(s, lambda *_: stop_requested.set())
        for s in (signal.SIGINT, signal.SIGTERM)
    }
    procs: list[tuple[NodeSpec, subprocess.Popen]] = []
    ready = {}
    lock = threading.Lock()

    def pump(spec: NodeSpec, p: subprocess.Popen):
        for line in p.stdout:
            if READY_LINE in line:
                ready[spec.label] = True
            with lock:
                out.write(f"[{spec.label}] {line}")
                out.flush()

    ended_by = None
    try:
        for spec in launch.nodes:
            if stop_requested.is_set():
                break
            p = subprocess.Popen(
                [sys.executable, "-m", EXECUTABLES[spec.exec], *spec.argv],
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            procs.append((spec, p))
            threading.Thread(target=pump, args=(spec, p), daemon=True).start()
            end = time.monotonic() + ready_timeout_s
            while not ready.get(spec.label) and not stop_requested.is_set():
                if p.poll() is not None:
                    ended_by = spec
                    break
                if time.monotonic() > end:
                    out.write(f"launch: {spec.label} was not ready within {ready_timeout_s:g} s\n")
                    ended_by = spec
                    break
                time.sleep(0.05)
            if ended_by is not None:
                break
        done = set()
        while ended_by is None and not stop_requested.is_set():
            for spec, p in procs:
                code = p.poll()
                if code is None or spec.label in done:
                    continue
                if code == 0 and not spec.shutdown_on_exit:  # finished: the others go on
                    done.add(spec.label)
                    out.write(f"launch: {spec.label} finished (exit 0); the others go on\n")
                    continue
                ended_by = spec
                break
            if len(done) == len(procs):
                break
            time.sleep(0.05)
    finally:
        codes = {}
        for spec, p in reversed(procs):  # the last started first, as ros2 launch does
            codes[spec.label] = stop(p)
        for s, h in old.items():
            signal.signal(s, h)
    planned = ended_by is not None and ended_by.shutdown_on_exit and codes[ended_by.label] == 0
    if ended_by is not None:
        how = "finished" if planned else f"exited with {codes[ended_by.label]}"
        out.write(f"launch: {ended_by.label} {how}; the others were stopped\n")
    out.write(
        "launch: exit codes: "
        + ", ".join(f"{label} {codes[label]}" for label in (s.label for s, _ in procs))
        + "\n"
    )
    unplanned = ended_by is not None and not planned
    return 0 if all(c == 0 for c in codes.values()) and not unplanned else 1
