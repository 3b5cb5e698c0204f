"""ROS 2 learner: `python -m cmaml_ros.learner_node [--ros-args -p mode:=finetune ...]`.

Modes:
  finetune  on-line adaptation from an initialisation (`init`: a meta-train / pretrain run
            directory or init checkpoint, or `random`) on the sims' current tasks with
            TRPO-Lag or CPO; publishes the new policy parameters after every update.
  meta-train  C-MAML with the inner loops on the sims (a fleet of batched sims).
Both drive the sims in `namespaces` through `RosVectorEnv` (cmd_vel, or cmd_batch to a
batched sim). Deploying a policy (act only, hot-swapping what arrives on `policy`) is the
deploy node's (`deploy/node.py`). The learner publishes its policy (transient-local: late joiners get the
latest) and one metrics message per update, writes `checkpoint.*` and `updates.csv` in `out`, and on
Ctrl-C saves and exits 0. A sim that stops answering gives a clear timeout; the learner
keeps its state and continues (with a new episode) once a sim answers again. Without `out`
it writes to a new `runs/learner_YYYY_MM_DD-HH_MM_SS` each run (rosbag2's naming). Restarted
with the same `out` and `resume:=true`, it resumes from its last checkpoint; without it, an
`out` that holds a checkpoint is refused (a run is never continued by accident). A bad
`init` is a one-line error and exit code 2, before any sim is waited for.
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C during the imports below still exits cleanly
    from cmaml_ros.ros import boot as _boot

    _boot.install()

from pathlib import Path

import rclpy
import torch
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from std_msgs.msg import UInt8MultiArray

from cmaml_ros.env import suite_config, task_suite
from cmaml_ros.files import stamped
from cmaml_ros.learner.counts import FINETUNE_TABLE, LEGEND, MonitorEstops
from cmaml_ros.learner.finetune_action import serve_goals
from cmaml_ros.learner.params import LearnerParams
from cmaml_ros.learner.task_pool import RealtimeProbe, RosTaskPool
from cmaml_ros.learner.vector_env import RosEnvTimeout, RosVectorEnv
from cmaml_ros.meta import learner as core
from cmaml_ros.meta.cmaml import MetaTrainer
from cmaml_ros.meta.online import OnlineFinetuner
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import metrics_message
from cmaml_ros.msgs_py.policy_msg import encode
from cmaml_ros.rl import checkpoint
from cmaml_ros.ros.params import declare
from cmaml_ros.ros.sched import reset_time_slice, schedule_loop
from cmaml_ros.ros.session import STOP, NodeConfigError, ParamServer, exit_now, node_main
from cmaml_ros.ros.trace import open_trace
from cmaml_ros.signing import SignatureError, load_signing_key, load_trusted

DEPLOY_MOVED = (
    "mode:=deploy is the deploy node's now: python -m cmaml_ros.deploy_node --ros-args "
    "-p policy:=PATH -p autostart:=true (observe:=sensors and trusted_keys:= as before; "
    "docs/nodes.md)"
)


class LearnerNode:
    def __init__(self):
        self.node = rclpy.create_node("learner")
        try:
            self.params = p = declare(self.node, LearnerParams)
        except NodeConfigError as e:
            if "mode must be one of" in str(e) and str(e).endswith("got 'deploy'"):
                raise NodeConfigError(DEPLOY_MOVED) from None  # where the former mode went
            raise
        if p.resume and not p.out:
            raise NodeConfigError("resume:=true needs out:=, the run to continue")
        # out:= not given: a new directory per run (rosbag2's timestamp suffix), so a second
        # run never meets the first's checkpoint; `param get /learner out` says which
        self.out = Path(p.out) if p.out else stamped("runs/learner")
        if not p.out:
            p.out = str(self.out)
            self.node.set_parameters([Parameter("out", value=p.out)])
        self.served = ParamServer(self.node)  # param get / set answered while it trains
        self.mode, self.log = p.mode, self.node.get_logger()
        self.log.info(f"out: {self.out}")
        self.obs_dim = suite_config(p.suite, goal_lidar=p.goal_lidar).obs_dim
        try:  # everything that can be refused is, before any sim is waited for
            self.signer = load_signing_key(p.signing_key) if p.signing_key else None
            self.trusted = load_trusted(p.trusted_keys) if p.trusted_keys else None
            if core.check_start(self.out, p.mode, p.resume, p.init, self.trusted):
                self.log.info(f"resume:=true: continuing the run in {self.out}")
            if p.mode == "meta-train":
                core.meta_train_profile(p.profile, p.suite, p.goal_lidar, 1, p.steps_per_update)
            else:
                self._config(1)
        except (SignatureError, core.StartError) as e:
            raise NodeConfigError(str(e)) from None
        self.finetuner = self.probe = self.env = self.pool = None
        self.policy_pub = self.node.create_publisher(UInt8MultiArray, C.POLICY, C.LATCHED_QOS)
        self.metrics_pub = self.node.create_publisher(DiagnosticArray, C.METRICS, C.STATUS_QOS)
        # the safety monitor's e-stops per row, up to the frames seen (learner/counts.py)
        self.estops = MonitorEstops(self.node, self._frames_seen, self.log)
        self.update = 0
        if self.mode == "meta-train":
            self._prepare_meta_train()
            return
        # The agent is built once the sims have said how many robots they have (run()).
        self.env = RosVectorEnv(
            list(p.namespaces),
            p.suite,
            p.goal_lidar,
            p.timeout_s,
            node_name=f"{self.node.get_name()}_env",  # its helper nodes: after its own name
            connect=False,
        )
        self.env.trace = open_trace(p.trace, "learner")

    def _config(self, num_envs: int):
        p = self.params
        return core.finetune_config(
            algo=p.algo,
            cost_limit=p.cost_limit,
            num_envs=num_envs,
            steps_per_update=p.steps_per_update,
            seed=p.seed,
            finetune_profile=p.finetune_profile,
        )

    def publish(self, agent, update: int, row: dict | None = None) -> None:
        """The policy (signed with signing_key) and, after an update, its metrics."""
        self.agent, self.update = agent, update
        self.policy_pub.publish(encode(agent.policy, update, signer=self.signer))
        if row is not None:
            self.metrics_pub.publish(metrics_message(self.node.get_clock().now().to_msg(), row))

    def _count_estops(self) -> int:
        return self.estops()  # this row's: since the previous row, up to the last frame seen

    def _frames_seen(self) -> dict[str, int]:
        """{each sim's step topic: the stamp of the last frame the learner has from it}."""
        topics = [sub.topic_name for sub in self.env.inbox.subs]  # <ns>/step_batch, in order
        return {
            t.removesuffix(C.STEP_BATCH) + C.STEP: int(stamp)
            for t, stamp in zip(topics, self.env.last_stamp, strict=True)
        }

    def run(self) -> int:
        schedule_loop(int(self.params.realtime_priority), int(self.params.time_slice_us), self.log)
        self.out.mkdir(parents=True, exist_ok=True)
        if self.mode == "meta-train":
            return self.meta_train()
        while not self.env.connected:  # the sims' robot counts size the batch
            if STOP.requested:
                return 0
            try:
                self.env.connect()
            except RosEnvTimeout as e:
                self.log.error(f"{e}; retrying")
            except KeyboardInterrupt:  # StopRequested: Ctrl-C while waiting for the sims
                return 0
        return self.finetune()

    # --- meta-train: C-MAML with the inner loops on the sims ------------------------------------
    def _prepare_meta_train(self):
        p = self.params
        self.pool = RosTaskPool(
            list(p.namespaces),
            p.suite,
            p.goal_lidar,
            p.timeout_s,
            discover_s=p.discover_s,
            min_sims=p.min_sims,
            node_name=f"{self.node.get_name()}_meta_env",
            log=self.log,
        )
        try:
            args = (p.suite, p.goal_lidar, self.pool.env.num_envs, p.steps_per_update)
            profile = core.meta_train_profile(p.profile, *args, p.meta_iterations)
        except core.StartError as e:
            self.pool.close()
            raise NodeConfigError(str(e)) from None
        self.out.mkdir(parents=True, exist_ok=True)
        self.trainer = MetaTrainer(p.meta_algo, profile, self.out, float(p.cost_limit), workers=1)
        self.trainer.signer = self.signer  # the init it writes is signed with signing_key
        if (self.out / "checkpoint.json").exists():
            self.trainer.load(checkpoint.load(self.out / "checkpoint"))
            self.log.info(f"resumed meta-training at iteration {self.trainer.iteration}")
        self.agent = self.trainer.agent

    def meta_train(self) -> int:
        t = self.trainer
        print(core.META_TABLE.header(), flush=True)

        def after(row: dict) -> None:
            self.publish(t.agent, t.iteration, row)
            print(core.META_TABLE.row(row), flush=True)

        self.publish(t.agent, t.iteration)
        status = t.train(progress=False, pool=self.pool, on_iteration=after)
        self.log.info(
            f"meta-training {status} at iteration {t.iteration}; checkpoint and init in {self.out}"
        )
        return 0

    # --- finetune: on-line adaptation on the sims -----------------------------------------------
    def finetune(self) -> int:
        p = self.params
        torch.set_num_threads(1)
        cfg, prefit = self._config(self.env.num_envs)
        start = core.finetune_start(self.out, p.init, cfg, self.obs_dim, self.trusted)
        self.log.info(start.note)
        ft = self.finetuner = OnlineFinetuner(
            self.env,
            start.agent,
            start.optimizer,
            self.out,
            int(p.steps_per_update),
            seed=int(p.seed),
            prefit=prefit,
            update_in=p.update_in,
            algo=p.algo,
            retry_on=(RosEnvTimeout,),
            log=self.log.error,
            mode=self.mode,
            signer=self.signer,
            update_child_init=reset_time_slice,  # the loop's short slice is not the update's
        )
        ft.update, ft.env_steps = start.update, start.env_steps  # (resumed from a checkpoint)
        if (
            p.act_during_update == "auto"
        ):  # its clients discover the sims while the first batch comes
            self.probe = RealtimeProbe(self.env.ctl, self.env.namespaces)
        self.publish(ft.agent, ft.update)
        self.estops.start()  # the monitor's e-stops before this run are not this run's
        print(f"{LEGEND}\n{FINETUNE_TABLE.header()}", flush=True)
        steering = core.Steering()

        def acting() -> bool:
            if self.probe is None:
                realtime = p.act_during_update == "true"
            else:
                realtime = self.probe.any_realtime()
                if note := steering.realtime(realtime):
                    self.log.info(note)
            # a filter's interventions are read off lockstep frames only (RosVectorEnv)
            self.env.check_commands = not realtime
            return realtime

        def after(row: dict) -> None:
            if note := steering.tasks([int(t) for t in self.env.tasks], row["update"]):
                self.log.info(note)
            self.publish(ft.agent, ft.update, row)
            print(FINETUNE_TABLE.row(row), flush=True)

        def restart():
            again = core.finetune_start(
                self.out, p.init, cfg, self.obs_dim, self.trusted, resume=False
            )
            self.log.info(again.note)
            return again.agent, again.optimizer

        try:
            if p.action:
                check = task_suite(p.suite).check
                args = (ft, self.env, self.out, cfg.cost_limit, check, restart, acting, after)
                serve_goals(self.node, *args, self._count_estops, self.log)
            else:
                ft.run(int(p.updates), lambda: STOP.requested, acting, after, self._count_estops)
        except ValueError as e:  # an updates.csv of other columns
            raise SystemExit(f"learner_node: {e}") from None
        ft.save()
        self.log.info(f"finetune stopped at update {ft.update}; checkpoint in {self.out}")
        return 0

    def close(self):
        # The last policy and metrics are latched or reliable: let every matched reader
        # acknowledge them before the writers go (bounded, so a dead reader cannot hold us).
        # (1 s in all: Ctrl-C must still end the node promptly)
        for pub in (self.policy_pub, self.metrics_pub):
            if pub.get_subscription_count() and not pub.wait_for_all_acked(Duration(seconds=0.5)):
                self.log.warning(f"{pub.topic_name}: not every reader acknowledged in 0.5 s")
        for part in (self.finetuner, self.pool, self.env):
            if part is not None:
                part.close()
        self.served.close()
        self.node.destroy_node()


def main(argv: list[str] | None = None) -> int:
    return node_main(LearnerNode, argv)


if __name__ == "__main__":
    exit_now(main())
