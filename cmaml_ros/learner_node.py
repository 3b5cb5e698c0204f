"""ROS 2 learner: `python -m cmaml_ros.learner_node [--ros-args -p mode:=finetune ...]`.

Modes:
  finetune  on-line adaptation from an initialisation (`init`: a meta-train / pretrain run
            directory or init checkpoint, or `random`) on the sims' current tasks with
            TRPO-Lag or CPO; publishes the new policy parameters after every update.
  meta-train  C-MAML with the inner loops on the sims (a fleet of batched sims).
Both drive the sims in `namespaces` through `RosVectorEnv` (cmd_vel, or cmd_batch to a
batched sim). Deploying a policy (act only, hot-swapping what arrives on `policy`) is the
deploy node's (`deploy_node.py`). The learner publishes its policy (transient-local: late joiners get the
latest) and one metrics message per update, writes `checkpoint.*` and `updates.csv` in `out`, and on
Ctrl-C saves and exits 0. A sim that stops answering gives a clear timeout; the learner
keeps its state and continues (with a new episode) once a sim answers again. Restarted
with the same `out` and `resume:=true`, it resumes from its last checkpoint; without it, an
`out` that holds a checkpoint is refused (a run is never continued by accident). A bad
`init` is a one-line error and exit code 2, before any sim is waited for.
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C during the imports below still exits cleanly
    from cmaml_ros.ros import boot as _boot

    _boot.install()

import time
from pathlib import Path

import rclpy
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.duration import Duration
from std_msgs.msg import UInt8MultiArray

from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.policy_msg import encode
from cmaml_ros.ros.learner_params import LearnerParams
from cmaml_ros.ros.params import declare
from cmaml_ros.ros.session import (
    STOP,
    Inbox,
    NodeConfigError,
    StopRequested,
    exit_now,
    node_main,
)
from cmaml_ros.ros.trace import open_trace
from cmaml_ros.ros.vector_env import RosEnvTimeout, RosVectorEnv
from cmaml_ros.sched import schedule_loop

DEPLOY_MOVED = (
    "mode:=deploy is the deploy node's now: python -m cmaml_ros.deploy_node --ros-args "
    "-p policy:=PATH -p autostart:=true (observe:=sensors and trusted_keys:= as before; "
    "docs/nodes.md)"
)


class LearnerNode:
    def __init__(self):
        self.node = rclpy.create_node("learner")
        try:
            self.params = declare(self.node, LearnerParams)
        except NodeConfigError as e:
            if "mode must be one of" in str(e) and str(e).endswith("got 'deploy'"):
                raise NodeConfigError(DEPLOY_MOVED) from None  # where the former mode went
            raise
        self.mode, self.out = self.params.mode, Path(self.params.out)
        self.log = self.node.get_logger()
        if self.params.act_during_update not in ("auto", "true", "false"):
            raise SystemExit(
                "learner_node: act_during_update must be auto, true or false, got "
                f"{self.params.act_during_update!r}"
            )
        if self.params.update_in not in ("process", "thread"):
            raise SystemExit(
                f"learner_node: update_in must be process or thread, got {self.params.update_in!r}"
            )
        self._load_keys()
        self._check_start()
        self.finetuner = None  # finetune mode: the ROS-free loop (meta/online.py)
        self._mode_clients = None  # per sim: a client of its parameters (_realtime_sims)
        self.policy_pub = self.node.create_publisher(UInt8MultiArray, C.POLICY, C.LATCHED_QOS)
        self.metrics_pub = self.node.create_publisher(DiagnosticArray, C.METRICS, C.STATUS_QOS)
        # E-stops as counted by the safety monitor (its status carries the running total).
        self.estops = 0  # this run's: the monitor's running total less its first reading
        self._estops_base: int | None = None
        self.safety_inbox = Inbox(self.node)
        self.safety_inbox.subscribe("safety", DiagnosticArray, C.SAFETY_STATUS, C.STATUS_QOS)
        self.update, self.env_steps = 0, 0
        if self.mode == "meta-train":
            self._prepare_meta_train()
            return
        # The agent is built once the sims have said how many robots they have (run()).
        self.env = RosVectorEnv(
            list(self.params.namespaces),
            self.params.suite,
            self.params.goal_lidar,
            self.params.timeout_s,
            node_name="learner_env",
            connect=False,
        )
        self.env.trace = open_trace(self.params.trace, "learner")

    def _load_keys(self) -> None:
        from cmaml_ros.signing import SignatureError, load_signing_key, load_trusted

        p = self.params
        try:
            self.signer = load_signing_key(p.signing_key) if p.signing_key else None
            trusted = load_trusted(p.trusted_keys) if p.trusted_keys else None
        except SignatureError as e:
            raise NodeConfigError(str(e)) from None
        self.trusted = trusted  # what `init` must be signed by

    def _check_start(self) -> None:
        """Refuse, before waiting for any sim, what would go wrong later or silently: an `out`
        holding an earlier run without resume:=true, and an `init` that does not load."""
        from cmaml_ros.meta.finetune import load_init
        from cmaml_ros.rl.checkpoint import CheckpointError

        p = self.params
        ck = self.out / "checkpoint.json"
        resuming = False
        if self.mode in ("finetune", "meta-train") and ck.exists():
            if not p.resume:
                raise NodeConfigError(
                    f"out:={self.out} holds the checkpoint of an earlier run; pass "
                    "resume:=true to continue it, or give another out:="
                )
            resuming = True
            self.log.info(f"resume:=true: continuing the run in {self.out}")
        if self.mode == "meta-train" or resuming or p.init == "random":
            return
        try:
            load_init(p.init, trusted=self.trusted)
        except (CheckpointError, OSError, ValueError) as e:
            raise NodeConfigError(f"init:={p.init} does not load: {e}") from None

    @property
    def _num_envs(self) -> int:
        return self.env.num_envs if self.env is not None else 1

    @property
    def _obs_dim(self) -> int:
        from cmaml_ros.env import suite_config

        return suite_config(self.params.suite, goal_lidar=self.params.goal_lidar).obs_dim

    # --- agent and checkpoints ----------------------------------------------------------------
    def _build_agent(self):
        from cmaml_ros.rl import checkpoint
        from cmaml_ros.rl.algos import RLConfig, agent_from_state

        torch.set_num_threads(1)
        p = self.params
        self.prefit = False  # fit both critics on the first batch before the first step
        if p.finetune_profile:
            # The fine-tuning protocol's rule (meta/finetune.py), on these sims' batch size.
            from dataclasses import replace

            from cmaml_ros.meta.finetune import finetune_rl_config
            from cmaml_ros.meta.profiles import load_profile

            try:
                prof = load_profile(p.finetune_profile)
                base = finetune_rl_config(prof, p.algo, float(p.cost_limit))
            except (ValueError, FileNotFoundError) as e:
                raise SystemExit(f"learner_node: finetune_profile: {e}") from None
            self.cfg = replace(
                base,
                num_envs=self._num_envs,
                steps_per_epoch=int(p.steps_per_update) * self._num_envs,
                seed=int(p.seed),
            )
            self.prefit = prof.prefit_critics
        else:
            self.cfg = RLConfig(
                algo=p.algo,
                cost_limit=float(p.cost_limit),
                num_envs=self._num_envs,
                steps_per_epoch=int(p.steps_per_update) * self._num_envs,
                seed=int(p.seed),
            )
        self.cfg.validate()
        self.update, self.env_steps = 0, 0
        ck = self.out / "checkpoint.json"
        if ck.exists():
            state = checkpoint.load(self.out / "checkpoint")
            self.agent = agent_from_state(state["agent"], obs_dim=self._obs_dim)
            self.update, self.env_steps = int(state["update"]), int(state["env_steps"])
            self.log.info(f"resumed from {ck} at update {self.update}")
        else:
            self.agent = self._initial_agent()
        from cmaml_ros.rl.algos import make_optimizer

        self.optimizer = make_optimizer(p.algo, self.agent.cfg)

    def _initial_agent(self):
        """The agent of `init` (a fresh reward critic: a new task) with this node's config."""
        from cmaml_ros.meta.finetune import load_init
        from cmaml_ros.rl.algos import Agent, agent_from_state
        from cmaml_ros.rl.nets import CriticPair

        name, init = load_init(self.params.init, trusted=self.trusted)
        if init is None:
            agent = Agent(self._obs_dim, 2, self.cfg)
        else:
            agent = agent_from_state(init, obs_dim=self._obs_dim, cfg=self.cfg)
            agent.critics.reset(CriticPair.REWARD)
        self.log.info(f"initialised from {name}")
        return agent

    def publish_policy(self):
        self.policy_pub.publish(encode(self.agent.policy, self.update, signer=self.signer))

    def _count_estops(self):
        for _k, m in self.safety_inbox.poll():
            for st in m.status:
                for kv in st.values:
                    if kv.key == "estops" and kv.value.isdigit():
                        total = int(kv.value)
                        if self._estops_base is None:  # the monitor counted these before us
                            self._estops_base = total
                        self.estops = max(self.estops, total - self._estops_base)

    # --- modes ---------------------------------------------------------------------------------
    def run(self) -> int:
        schedule_loop(int(self.params.realtime_priority), int(self.params.time_slice_us), self.log)
        self.out.mkdir(parents=True, exist_ok=True)
        if self.mode == "meta-train":
            return self.meta_train()
        if self.env is not None and not self.env.connected:
            while not self.env.connected:  # the sims' robot counts size the batch
                if STOP.requested:
                    return 0
                try:
                    self.env.connect()
                except RosEnvTimeout as e:
                    self.log.error(f"{e}; retrying")
                except KeyboardInterrupt:  # StopRequested: Ctrl-C while waiting for the sims
                    return 0
            self._build_agent()
        return self.finetune()

    # --- meta-train: C-MAML with the inner loops on the sims ------------------------------------
    def _prepare_meta_train(self):
        from cmaml_ros.meta.cmaml import VARIANTS, MetaTrainer
        from cmaml_ros.meta.profiles import load_profile
        from cmaml_ros.rl import checkpoint
        from cmaml_ros.ros.task_pool import RosTaskPool

        p = self.params
        if p.meta_algo not in VARIANTS:
            raise SystemExit(
                f"learner_node: meta_algo must be one of {', '.join(VARIANTS)}, got {p['meta_algo']!r}"
            )
        self.pool = RosTaskPool(
            list(p.namespaces),
            p.suite,
            bool(p.goal_lidar),
            float(p.timeout_s),
            discover_s=float(p.discover_s),
            node_name="learner_meta_env",
            log=self.log,
        )
        # The profile, with one env slot per sim and the rollout length of steps_per_update.
        overrides = {"suite": p.suite, "goal_lidar": bool(p.goal_lidar), "workers": 1}
        overrides["num_envs"] = self.pool.env.num_envs
        overrides["steps_per_env"] = int(p.steps_per_update)
        if int(p.meta_iterations) > 0:
            overrides["meta_iterations"] = int(p.meta_iterations)
        try:
            profile = load_profile(p.profile, **overrides)
        except (OSError, ValueError, KeyError) as e:
            self.pool.close()
            raise SystemExit(f"learner_node: profile {p['profile']!r}: {e}") from None
        self.out.mkdir(parents=True, exist_ok=True)
        self.trainer = MetaTrainer(p.meta_algo, profile, self.out, float(p.cost_limit), workers=1)
        self.trainer.signer = self.signer  # the init it writes is signed with signing_key
        if (self.out / "checkpoint.json").exists():
            self.trainer.load(checkpoint.load(self.out / "checkpoint"))
            self.log.info(f"resumed meta-training at iteration {self.trainer.iteration}")
        self.agent = self.trainer.agent

    def meta_train(self) -> int:
        t = self.trainer
        print(
            f"{'iter':>5} {'env steps':>10} {'meta R':>7} {'meta C':>7} {'adapt R':>7} "
            f"{'adapt C':>7} {'lambda':>7} {'eta':>7}",
            flush=True,
        )

        def after(row: dict) -> None:
            self.agent, self.update = t.agent, t.iteration
            self.publish_policy()
            self._publish_metrics(row)
            print(
                f"{row['iteration']:>5} {row['env_steps']:>10} {row['meta_return']:>7.2f} "
                f"{row['meta_cost']:>7.1f} {row['adapted_return']:>7.2f} {row['adapted_cost']:>7.1f} "
                f"{row['lambda']:>7.3f} {row['eta']:>7.3f}",
                flush=True,
            )

        self.agent, self.update = t.agent, t.iteration
        self.publish_policy()
        status = t.train(progress=False, pool=self.pool, on_iteration=after)
        self.log.info(
            f"meta-training {status} at iteration {t.iteration}; checkpoint and init in {self.out}"
        )
        return 0

    def _reset_until_sims_answer(self):
        while not STOP.requested:
            try:
                return self.env.reset()
            except RosEnvTimeout as e:
                self.log.error(f"{e}; retrying")
        raise StopRequested

    def finetune(self) -> int:
        from cmaml_ros.meta.online import OnlineFinetuner

        p = self.params
        ft = OnlineFinetuner(
            self.env,
            self.agent,
            self.optimizer,
            self.out,
            int(p.steps_per_update),
            seed=int(p.seed),
            prefit=self.prefit,
            update_in=p.update_in,
            algo=p.algo,
            retry_on=(RosEnvTimeout,),
            log=self.log.error,
            mode=self.mode,
            signer=self.signer,
        )
        ft.update, ft.env_steps = self.update, self.env_steps  # (resumed from a checkpoint)
        if p.act_during_update == "auto":
            self._realtime_sims()  # its clients discover the sims while the first batch comes
        self.finetuner = ft
        self.publish_policy()
        print(
            f"{'update':>6} {'env steps':>10} {'return':>8} {'cost':>7} {'lambda':>7} {'e-stops':>7}",
            flush=True,
        )

        def estops() -> int:
            self._count_estops()
            return self.estops

        seen = {"tasks": None, "realtime": None}

        def acting() -> bool:
            mode = p.act_during_update
            if mode != "auto":
                return mode == "true"
            realtime = self._realtime_sims()
            if seen["realtime"] is not None and realtime != seen["realtime"]:
                self.log.info(
                    "a sim switched to realtime: the robot is driven by the last policy while "
                    "each update runs"
                    if realtime
                    else "the sims are in lockstep again: they wait while each update runs"
                )
            seen["realtime"] = realtime
            return realtime

        def after(row: dict) -> None:
            tasks = [int(t) for t in self.env.tasks] if self.env is not None else []
            if seen["tasks"] is not None and tasks != seen["tasks"]:
                self.log.info(
                    f"the sims' tasks changed {seen['tasks']} -> {tasks} during update "
                    f"{row['update']}: fine-tuning goes on from the current policy, critics "
                    "and multiplier on the new task (start another run, out:=..., for a "
                    "fresh start)"
                )
            seen["tasks"] = tasks
            self.agent, self.update, self.env_steps = ft.agent, ft.update, ft.env_steps
            self.publish_policy()
            self._publish_metrics(row)
            print(
                f"{row['update']:>6} {row['env_steps']:>10} {row['return']:>8.2f} {row['cost']:>7.1f} "
                f"{row['lambda']:>7.3f} {row['estops']:>7}",
                flush=True,
            )

        try:
            if p.action:
                self._serve_goals(ft, acting, after, estops)
            else:
                ft.run(int(p.updates), lambda: STOP.requested, acting, after, estops)
        except ValueError as e:  # an updates.csv of other columns
            raise SystemExit(f"learner_node: {e}") from None
        self.agent = ft.agent
        ft.save()
        self.log.info(f"finetune stopped at update {self.update}; checkpoint in {self.out}")
        return 0

    def _serve_goals(self, ft, acting, after, estops) -> None:
        """Fine-tuning as an action (ros/finetune_action.py): one goal at a time, until Ctrl-C."""
        from cmaml_ros.env import task_suite
        from cmaml_ros.rl.algos import make_optimizer
        from cmaml_ros.ros.finetune_action import FinetuneActionServer
        from cmaml_ros.ros.task_pool import FleetError, set_sims_task

        node = rclpy.create_node("learner_action", namespace=self.node.get_namespace())
        server = FinetuneActionServer(node, task_suite(self.params.suite).check, self.log)
        name = f"{node.get_namespace().rstrip('/')}/{C.FINETUNE_ACTION}"
        self.log.info(f"serving {name} goals (cmaml_ros_interfaces/action/Finetune)")
        checkpoint = str(self.out / "checkpoint.json")
        task_clients: dict = {}
        try:
            while not STOP.requested:
                goal = server.next_goal(0.1)
                if goal is None:
                    continue
                self.log.info(
                    f"goal: {goal.updates} update(s) on task "
                    f"{'as the sims run' if goal.task == -1 else goal.task}"
                    f"{', from the initialisation' if goal.from_init else ''}"
                )
                if goal.from_init:
                    agent = self._initial_agent()
                    ft.restart_from(agent, make_optimizer(self.params.algo, agent.cfg))
                if goal.task != -1:
                    try:
                        set_sims_task(
                            self.env.ctl, self.env.namespaces, goal.task, clients=task_clients
                        )
                    except (RosEnvTimeout, FleetError) as e:
                        self.log.error(f"goal aborted: {e}")
                        server.finish(goal, checkpoint, 0, None, "abort")
                        continue
                    ft.collector = None  # new episodes, on the new task
                start, last = ft.update, []

                def on_update(row, goal=goal, last=last):
                    last.append(row)
                    after(row)
                    server.feedback(goal, row, self.cfg.cost_limit)

                ft.run(
                    start + goal.updates,
                    lambda goal=goal: STOP.requested or goal.cancel_requested,
                    acting,
                    on_update,
                    estops,
                )
                self.agent = ft.agent
                ft.save()
                how = (
                    "abort"
                    if STOP.requested
                    else "canceled"
                    if goal.cancel_requested
                    else "succeed"
                )
                server.finish(goal, checkpoint, ft.update - start, last[-1] if last else None, how)
                self.log.info(f"goal {how} after {ft.update - start} update(s); {checkpoint}")
        finally:
            server.close()
            node.destroy_node()

    def _realtime_sims(self) -> bool:
        """Whether any sim steps on its own clock (asked through its parameter service).

        Asked between collecting and updating, where a realtime robot is not being driven:
        so through clients made once (a new client's discovery can take longer than a tick),
        with a short deadline; a sim that does not answer in time counts as not realtime."""
        from rcl_interfaces.srv import GetParameters

        if self._mode_clients is None:
            self._mode_clients = {
                ns: self.env.ctl.create_client(GetParameters, f"{ns}/sim/get_parameters")
                for ns in self.env.namespaces
            }
        futures = [
            c.call_async(GetParameters.Request(names=["mode"]))
            for c in self._mode_clients.values()
            if c.service_is_ready()
        ]
        end = time.monotonic() + 0.2
        while not all(f.done() for f in futures) and time.monotonic() < end:
            rclpy.spin_once(self.env.ctl, timeout_sec=0.005)
        for f in futures:
            if f.done() and f.result() is not None:
                values = f.result().values
                if values and values[0].string_value == "realtime":
                    return True
        return False

    def _publish_metrics(self, row: dict):
        arr = DiagnosticArray()
        arr.header.stamp = self.node.get_clock().now().to_msg()
        st = DiagnosticStatus(
            level=DiagnosticStatus.OK,
            name="learner",
            message=f"update {row.get('update', row.get('iteration'))}",
        )
        st.values = [KeyValue(key=k, value=f"{v}") for k, v in row.items()]
        arr.status = [st]
        self.metrics_pub.publish(arr)

    def close(self):
        # The last policy and metrics are latched or reliable: let every matched reader
        # acknowledge them before the writers go (bounded, so a dead reader cannot hold us).
        # (1 s in all: Ctrl-C must still end the node promptly)
        for pub in (self.policy_pub, self.metrics_pub):
            if pub.get_subscription_count() and not pub.wait_for_all_acked(Duration(seconds=0.5)):
                self.log.warning(f"{pub.topic_name}: not every reader acknowledged in 0.5 s")
        if self.finetuner is not None:
            self.finetuner.close()
        if self.mode == "meta-train":
            self.pool.close()
        elif self.env is not None:
            self.env.close()
        self.node.destroy_node()


def main(argv: list[str] | None = None) -> int:
    return node_main(LearnerNode, argv)


if __name__ == "__main__":
    exit_now(main())
