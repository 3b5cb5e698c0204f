"""Fine-tuning as a ROS 2 action: `cmaml_ros_interfaces/action/Finetune` on `finetune`.

The learner (finetune mode, `action:=true`) serves goals one at a time: a goal names a task
(a layout seed of the sims' suite; -1: the task they run) and a number of updates, and may
ask to start from the initialisation again; feedback comes after every update (return, cost
against d, the multiplier, e-stops, held steps); the result names the checkpoint. A cancel
stops after the update in progress, saves, and ends the goal as canceled with its checkpoint.

Threads: the action server lives on a helper node of its own (`_<learner>_action`), spun by
a MultiThreadedExecutor in a background thread (the learner's own node answers its parameters
from another, `session.ParamServer`, and a goal's updates must not wait for a parameter
request, nor a request for an update). Accepted goals go through a bounded queue
to the main thread, which runs the updates; the execute callback waits for its goal's end.
The type is this project's (`scripts/build_interfaces.py` builds it into the venv): the ROS
wheels on PyPI ship no action type that fits.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor

from cmaml_ros.learner.task_pool import FleetError, set_sims_task
from cmaml_ros.learner.vector_env import RosEnvTimeout
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.ros.session import STOP, close_node, helper_node

MAX_UPDATES_PER_GOAL = 100_000


def action_type():
    """The Finetune action class, or a SystemExit saying how to build it."""
    try:
        # guarded: a missing package is a clear error here
        from cmaml_ros_interfaces.action import Finetune
    except ImportError as e:
        raise SystemExit(
            "the Finetune action type (cmaml_ros_interfaces) is not built in this environment: "
            f"run `make venv` or `python scripts/build_interfaces.py` ({e})"
        ) from None
    return Finetune


@dataclass
class Goal:
    """One accepted goal, handed from the executor thread to the learner's main thread."""

    handle: object  # rclpy ServerGoalHandle
    task: int
    updates: int
    from_init: bool
    done: threading.Event = field(default_factory=threading.Event)
    result: object = None

    @property
    def cancel_requested(self) -> bool:
        return bool(self.handle.is_cancel_requested)


class FinetuneActionServer:
    """Serves `finetune` goals; `next_goal(timeout)` gives the main thread the next one."""

    def __init__(self, node, check_task, log):
        """node: a node of its own for the server; check_task(task) raises ValueError for a
        task the sims' suite does not have."""
        self.Finetune = action_type()
        self.node, self.check_task, self.log = node, check_task, log
        self._goals: queue.Queue[Goal] = queue.Queue(maxsize=1)
        self._busy = threading.Lock()  # held from a goal's acceptance to its end
        self._closing = threading.Event()
        group = ReentrantCallbackGroup()
        self.server = ActionServer(
            node,
            self.Finetune,
            C.FINETUNE_ACTION,
            execute_callback=self._execute,
            goal_callback=self._on_goal,
            cancel_callback=lambda _h: CancelResponse.ACCEPT,
            callback_group=group,
        )
        self.executor = MultiThreadedExecutor(num_threads=3)
        self.executor.add_node(node)
        self._thread = threading.Thread(target=self._spin, name="finetune-action", daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._closing.is_set():
            self.executor.spin_once(timeout_sec=0.1)

    # --- executor thread ----------------------------------------------------------------------
    def _on_goal(self, request) -> GoalResponse:
        reason = None
        if not 1 <= int(request.updates) <= MAX_UPDATES_PER_GOAL:
            reason = f"updates must be in 1..{MAX_UPDATES_PER_GOAL}, got {request.updates}"
        elif int(request.task) != -1:
            try:
                self.check_task(int(request.task))
            except ValueError as e:
                reason = str(e)
        if reason is None and not self._busy.acquire(blocking=False):
            reason = "a goal is running (one at a time: cancel it first)"
        if reason is not None:
            self.log.warning(f"finetune goal rejected: {reason}")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _execute(self, handle):
        goal = Goal(
            handle,
            int(handle.request.task),
            int(handle.request.updates),
            bool(handle.request.from_init),
        )
        try:
            self._goals.put_nowait(goal)  # the lock admits one goal: the queue has room
            while not goal.done.wait(0.1):
                if self._closing.is_set():  # the learner is stopping before it got to it
                    handle.abort()
                    return self.Finetune.Result()
            return goal.result
        finally:
            self._busy.release()

    # --- the learner's main thread ------------------------------------------------------------
    def next_goal(self, timeout_s: float) -> Goal | None:
        try:
            return self._goals.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def feedback(self, goal: Goal, row: dict, cost_limit: float) -> None:
        fb = self.Finetune.Feedback(
            update=int(row["update"]),
            env_steps=int(row["env_steps"]),
            episode_return=float(row["return"]),
            episode_cost=float(row["cost"]),
            cost_limit=float(cost_limit),
            lagrange_multiplier=float(row["lambda"]),
            estops=int(row["estops"]),
            held_steps=int(row.get("held_steps", 0)),
        )
        goal.handle.publish_feedback(fb)

    def finish(self, goal: Goal, checkpoint: str, updates_done: int, last: dict | None, how: str):
        """End a goal: how is succeed | canceled | abort (the learner is stopping)."""
        goal.result = self.Finetune.Result(
            checkpoint=checkpoint,
            updates_done=int(updates_done),
            episode_return=float(last["return"]) if last else float("nan"),
            episode_cost=float(last["cost"]) if last else float("nan"),
        )
        getattr(goal.handle, how)()
        goal.done.set()

    def close(self) -> None:
        self._closing.set()
        self._thread.join(timeout=5.0)
        self.server.destroy()
        self.executor.shutdown(timeout_sec=1.0)


def serve_goals(
    owner,
    ft,
    env,
    out: Path,
    cost_limit: float,
    check_task: Callable[[int], None],
    restart: Callable[[], tuple],
    acting: Callable[[], bool],
    after: Callable[[dict], None],
    estops: Callable[[], int],
    log,
) -> None:
    """The learner's action mode: serve `finetune` goals one at a time until Ctrl-C, running
    each goal's updates with the OnlineFinetuner `ft` on `env` (a RosVectorEnv).

    owner: the learner's node (the action is in its namespace, on a helper node named after
    it); restart() -> (agent, optimizer): the initialisation again (a goal's from_init);
    after(row) runs after each update (the learner publishes), then the goal's feedback goes
    out."""
    node = helper_node(owner, "action")  # in the learner's namespace, named after it
    namespace = owner.get_namespace()
    server = FinetuneActionServer(node, check_task, log)
    log.info(
        f"serving {namespace.rstrip('/')}/{C.FINETUNE_ACTION} goals (cmaml_ros_interfaces/action/Finetune)"
    )
    checkpoint = str(Path(out) / "checkpoint.json")
    task_clients: dict = {}
    try:
        while not STOP.requested:
            goal = server.next_goal(0.1)
            if goal is None:
                continue
            on = "as the sims run" if goal.task == -1 else goal.task
            again = ", from the initialisation" if goal.from_init else ""
            log.info(f"goal: {goal.updates} update(s) on task {on}{again}")
            if goal.from_init:
                ft.restart_from(*restart())
            if goal.task != -1:
                try:
                    set_sims_task(env.ctl, env.namespaces, goal.task, clients=task_clients)
                except (RosEnvTimeout, FleetError) as e:
                    log.error(f"goal aborted: {e}")
                    server.finish(goal, checkpoint, 0, None, "abort")
                    continue
                ft.collector = None  # new episodes, on the new task
            start, last = ft.update, []

            def on_update(row, goal=goal, last=last):
                last.append(row)
                after(row)
                server.feedback(goal, row, cost_limit)

            stop = lambda goal=goal: STOP.requested or goal.cancel_requested  # noqa: E731
            ft.run(start + goal.updates, stop, acting, on_update, estops)
            ft.save()
            how = "abort" if STOP.requested else "canceled" if goal.cancel_requested else "succeed"
            server.finish(goal, checkpoint, ft.update - start, last[-1] if last else None, how)
            log.info(f"goal {how} after {ft.update - start} update(s); {checkpoint}")
    finally:
        server.close()
        close_node(node)
