"""The meta-batch's inner loops on sim nodes over ROS: `RosTaskPool`, a pool for `MetaTrainer`.

`MetaTrainer` hands a pool its B `TaskJob`s per meta-iteration (`pool.map(jobs)`); the local
pools run each job on an in-process VectorEnv. This one runs them one after another on the
sims behind topics: it sets every sim's `task` parameter (taking effect at the reset the
inner loop starts with), then runs the unchanged `worker.run_task` on a `RosVectorEnv` with
one env slot per robot (a sim may host many, `num_envs`). So C-MAML trains through ROS
exactly as in-process, with the fleet's robot count in place of the profile's `num_envs`.

A sim that stops answering is dropped from the fleet with a warning and the job is rerun on
the others; with no sim left the pool waits for one to appear (discovery), so a fleet can
also grow back. Sims are found by name: every node called `sim`, whatever its namespace.
"""

from __future__ import annotations

import time
from dataclasses import replace

import rclpy
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters

from cmaml_ros.learner.vector_env import RosEnvTimeout, RosVectorEnv
from cmaml_ros.meta.worker import TaskJob, TaskResult, run_task
from cmaml_ros.ros.calls import ToolError, call_client, call_service
from cmaml_ros.ros.session import STOP, StopRequested, fixed_name_node


class FleetError(RuntimeError):
    """No sim to run on, or a sim refused a task."""


def set_sims_task(
    node, namespaces: list[str], task: int, timeout_s: float = 5.0, clients: dict | None = None
) -> None:
    """Set the `task` parameter of the sims in `namespaces` (each takes it at its next
    reset). RosEnvTimeout for a sim that does not answer, FleetError for one that refuses.
    clients: where to keep a client per sim between calls (a new one first discovers the
    service); None: a client for this call only."""
    value = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=int(task))
    req = SetParameters.Request(parameters=[Parameter(name="task", value=value)])
    for ns in namespaces:
        name = f"{ns}/sim/set_parameters"
        try:
            if clients is None:
                res = call_service(node, SetParameters, name, req, timeout_s)
            else:
                if ns not in clients:
                    clients[ns] = node.create_client(SetParameters, name)
                res = call_client(node, clients[ns], req, timeout_s)
        except ToolError as e:
            raise RosEnvTimeout(ns, ["sim/set_parameters (service)"], timeout_s) from e
        if not res.results[0].successful:
            raise FleetError(f"sim '{ns or '/'}' refused task {task}: {res.results[0].reason}")


def discover_sims(node, wait_s: float = 2.0, enough: int = 0) -> list[str]:
    """Namespaces of the sims (nodes named `sim`) on the graph, sorted: those seen in wait_s,
    or as soon as `enough` (> 0) are seen. A fleet's size is not on the graph, so without
    `enough` the whole wait is spent (a sim that comes later joins at the next discovery)."""
    end = time.monotonic() + wait_s
    found: set[str] = set()
    while True:
        found |= {ns for name, ns in node.get_node_names_and_namespaces() if name == "sim"}
        if time.monotonic() >= end or STOP.requested or (enough > 0 and len(found) >= enough):
            return sorted(found)
        time.sleep(0.1)


class RosTaskPool:
    def __init__(
        self,
        namespaces: list[str] | None,
        suite: str,
        goal_lidar: bool,
        timeout_s: float = 10.0,
        node_name: str = "meta_env",
        log=None,
        discover_s: float = 2.0,
        min_sims: int = 0,
    ):
        """namespaces: the sims to drive; None or ['*']: every sim found on the graph in
        discover_s, or the first min_sims (> 0) found."""
        self.suite, self.goal_lidar, self.timeout_s = suite, goal_lidar, timeout_s
        self.node_name, self.discover_s, self.min_sims = node_name, discover_s, min_sims
        self.log = log
        self.discover = namespaces is None or list(namespaces) == ["*"]
        self.env: RosVectorEnv | None = None
        self.dropped: list[str] = []
        self._open(None if self.discover else list(namespaces))

    # --- the fleet ----------------------------------------------------------------------------
    def _say(self, level: str, text: str) -> None:
        if self.log is None:  # (rclpy wants one severity per call site: one line each)
            return
        if level == "info":
            self.log.info(text)
        elif level == "warning":
            self.log.warning(text)
        else:
            self.log.error(text)

    def _open(self, namespaces: list[str] | None) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None
        while namespaces is None or not namespaces:
            probe = fixed_name_node(f"_{self.node_name}_discovery")
            try:
                namespaces = discover_sims(probe, self.discover_s, self.min_sims)
            finally:
                probe.destroy_node()
            if not namespaces:
                self._say("warning", "no sim node on the graph yet; waiting for one")
                if STOP.requested:
                    raise StopRequested
        self.env = RosVectorEnv(
            namespaces, self.suite, self.goal_lidar, self.timeout_s, node_name=self.node_name
        )
        self._task_clients: dict = {}  # per sim, on env.ctl: kept between jobs
        self._say(
            "info",
            f"meta-training on {len(namespaces)} sim(s), {self.env.num_envs} robot(s): {namespaces}",
        )

    @property
    def namespaces(self) -> list[str]:
        return list(self.env.namespaces) if self.env is not None else []

    def _drop(self, namespace: str, why: str) -> None:
        rest = [ns for ns in self.namespaces if ns != namespace]
        self.dropped.append(namespace)
        self._say(
            "warning",
            f"dropping sim '{namespace or '/'}' from the batch ({why}); {len(rest)} sim(s) left",
        )
        self._open(rest if rest or not self.discover else None)

    def set_task(self, task: int) -> None:
        """Every sim's `task` parameter; takes effect at its next reset."""
        set_sims_task(self.env.ctl, self.namespaces, task, clients=self._task_clients)

    # --- the pool interface -------------------------------------------------------------------
    def map(self, jobs: list[TaskJob]) -> list[TaskResult]:
        results = []
        for job in jobs:
            while True:
                try:
                    self.set_task(job.task)
                    result = run_task(replace(job, num_envs=self.env.num_envs), env=self.env)
                except RosEnvTimeout as e:
                    if len(self.namespaces) > 1 or self.discover:
                        self._drop(e.namespace, f"no answer within {self.timeout_s:.0f} s")
                    else:  # the only sim: keep the meta-state, rerun the job once it answers
                        self._say("error", f"{e}; task {job.task} restarts when the sim answers")
                    continue
                wrong = [
                    ns
                    for k, ns in enumerate(self.namespaces)
                    if (self.env.tasks[self.env.sim_slots(k)] != job.task).any()
                ]
                if wrong:
                    raise FleetError(
                        f"sims {wrong} ran a task other than {job.task}: is something else "
                        "setting their `task` parameter?"
                    )
                results.append(result)
                break
        return results

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None

    terminate = close


class RealtimeProbe:
    """Whether any of the sims steps on its own clock (asked through its parameter service).

    Asked between collecting and updating, where a realtime robot is not being driven: so
    through clients made once (a new client's discovery can take longer than a tick), with a
    short deadline; a sim that does not answer in time counts as not realtime."""

    def __init__(self, node, namespaces: list[str], deadline_s: float = 0.2):
        self.node, self.deadline_s = node, deadline_s
        self.clients = [
            node.create_client(GetParameters, f"{ns}/sim/get_parameters") for ns in namespaces
        ]

    def any_realtime(self) -> bool:
        req = GetParameters.Request(names=["mode"])
        futures = [c.call_async(req) for c in self.clients if c.service_is_ready()]
        end = time.monotonic() + self.deadline_s
        while not all(f.done() for f in futures) and time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.005)
        for f in futures:
            values = f.result().values if f.done() and f.result() is not None else None
            if values and values[0].string_value == "realtime":
                return True
        return False
