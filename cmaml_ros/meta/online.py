"""On-line fine-tuning, the loop a robot runs: collect a batch, update, checkpoint, log (ROS-free).

`OnlineFinetuner` drives any VectorEnv-like env (the in-process `VectorEnv`, or
`ros.vector_env.RosVectorEnv` over sims): each update collects `steps_per_update` steps per
env slot with the agent's policy, updates the agent (TRPO-Lag / CPO, the optimiser given),
saves the checkpoint and then appends a row to `updates.csv` (so a logged update is always in
a checkpoint). With `act_while_updating`, the env keeps being stepped by the policy that
collected the batch from the end of one collection to the start of the next (a realtime
robot must not hold a stale command; those steps are learned from by no one): the update
runs in a process of its own (`update_in="process"`, `rl.update_process`: it never takes the
GIL from the acting loop) or in a thread, and the checkpoint, the log and the callbacks in a
thread beside the acting loop. Errors of the `retry_on` types (a sim that stopped answering) keep the agent
and start new episodes once the env answers again. `learner_node` is this loop with ROS
around it (publishing the policy and metrics after each update).
"""

from __future__ import annotations

import copy
import csv
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from cmaml_ros.rl.update_process import UpdateProcess

ACTING_SWITCH_S = 0.001  # the GIL switch interval while acting beside an update

UPDATE_FIELDS = [
    "update",
    "env_steps",
    "return",
    "cost",
    "lambda",
    "estops",
    "seconds",
    "acted_during_update",  # realtime sims: steps driven (not learned from) while updating
    "terminated_episodes",  # episodes of this update's batch an e-stop ended (terminal steps)
    "held_steps",  # realtime sims: robot-steps an e-stop held still, left out of the batch
    # steps a safety filter between the learner and the sim replaced the command in (the sim's
    # step rows say what it received; learner/vector_env.py): each costs the learner the
    # config's intervention_cost, as in process (rl/buffer.Collector)
    "interventions",
]
# The columns of earlier learners' logs, appended to as they were (no misaligned rows).
EARLIER_FIELDS = (UPDATE_FIELDS[:-2], UPDATE_FIELDS[:-1])


class OnlineFinetuner:
    def __init__(
        self,
        env,
        agent,
        optimizer,
        out: str | Path,
        steps_per_update: int,
        seed: int = 0,
        prefit: bool = False,
        update_in: str = "process",
        algo: str = "trpo-lag",
        retry_on: tuple[type[BaseException], ...] = (),
        log: Callable[[str], None] = print,
        mode: str = "finetune",
        signer=None,
        update_child_init=None,
    ):
        """signer: an Ed25519 private key; every checkpoint is then signed (NAME.sig).
        update_child_init: what the update process calls first (`UpdateProcess`'s child_init)."""
        if update_in not in ("process", "thread"):
            raise ValueError(f"update_in must be process or thread, got {update_in!r}")
        self.env, self.agent, self.optimizer = env, agent, optimizer
        self.out = Path(out)
        self.steps_per_update, self.seed, self.prefit = int(steps_per_update), int(seed), prefit
        self.update_in, self.algo, self.retry_on, self.log = update_in, algo, retry_on, log
        self.mode, self.signer, self.update_child_init = mode, signer, update_child_init
        self.update, self.env_steps = 0, 0
        self.fresh_at = 0  # the update count when the agent was (re)initialised
        self._acted_before = 0  # acted_during_updates of collectors replaced after a timeout
        self.updater = None  # the UpdateProcess, started at the first update that needs it
        self.collector = None

    # --- checkpoints --------------------------------------------------------------------------
    def save(self) -> None:
        # torch loads only when this runs (the module imports without it)
        from cmaml_ros.rl import checkpoint
        from cmaml_ros.rl.algos import agent_state

        checkpoint.save(
            self.out / "checkpoint",
            {
                "agent": agent_state(self.agent),
                "update": self.update,
                "env_steps": self.env_steps,
                "mode": self.mode,
            },
            signer=self.signer,
        )

    def _csv(self):
        self.out.mkdir(parents=True, exist_ok=True)
        path = self.out / "updates.csv"
        new = not path.exists()
        fields = UPDATE_FIELDS
        if not new:
            with path.open() as f:
                header = f.readline().strip().split(",")
            if header in EARLIER_FIELDS:  # before held_steps or interventions: keep its columns
                fields = header
            elif header != UPDATE_FIELDS:  # another log: never append misaligned rows
                raise ValueError(
                    f"{path} has columns {header}, this learner writes {UPDATE_FIELDS}; "
                    "use a new `out`"
                )
        f = path.open("a", newline="")
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        if new:
            w.writeheader()
        return f, w

    def restart_from(self, agent, optimizer) -> None:
        """Adapt from `agent` again (e.g. the initialisation, on a new task): its critics are
        prefitted at the next update if the rule says so; the update count goes on."""
        if self.updater is not None:  # its copy of the agent would be another agent's
            self.updater.close()
            self.updater = None
        self.agent, self.optimizer, self.fresh_at = agent, optimizer, self.update

    # --- one update ---------------------------------------------------------------------------
    def _update(self, batch, acting: bool) -> dict:
        """Update the agent on `batch`: here, or (acting, update_in "process") in the update
        process, waiting for it (the caller's acting loop drives the robot meanwhile)."""
        prefit = self.prefit and self.update == self.fresh_at
        if acting and self.update_in == "process":
            # torch loads only when this runs (the module imports without it)
            from cmaml_ros.rl.algos import agent_from_state, agent_state

            if self.updater is None:  # its own copy of the agent; it stays in step with ours
                self.updater = UpdateProcess(
                    agent_state(self.agent), self.algo, prefit, self.update_child_init
                )
            self.updater.start(batch, advantages_here=True)
            state, stats = self.updater.result()  # never save or publish a half-updated agent
            self.agent = agent_from_state(state, obs_dim=self.agent.policy.obs_dim)
            return stats
        if self.updater is not None:  # its copy of the agent would go stale: a new one next time
            self.updater.close()
            self.updater = None
        if prefit:
            # torch loads only when this runs (the module imports without it)
            from cmaml_ros.rl.algos import prefit_critics

            prefit_critics(self.optimizer, self.agent, batch, self.agent.cfg)
        return self.optimizer.update(self.agent, batch)

    def _beside_acting(self, work: Callable[[], None], policy) -> None:
        """Run work() in a thread while this thread keeps stepping the env with `policy`
        (learning nothing from those steps): a realtime robot is answered every frame
        through the update, the checkpoint, the log and the callbacks, not only the update.
        The acting loop waits on its wait set most of the time, so the work gets the GIL."""
        out: dict = {}

        def run():
            try:
                work()
            except BaseException as e:  # re-raised in the calling thread
                out["error"] = e

        worker = threading.Thread(target=run, name="learner-update", daemon=True)
        # The acting thread wakes for every frame and needs the GIL at once: a worker in
        # pure Python keeps it up to the switch interval (5 ms by default) before handing over.
        switch = sys.getswitchinterval()
        sys.setswitchinterval(ACTING_SWITCH_S)
        worker.start()
        try:
            self.collector.act_while(policy, worker.is_alive)
        except self.retry_on as e:
            self.log(f"{e} (while updating; the update goes on)")
        finally:
            worker.join()  # never save or publish a half-updated agent
            sys.setswitchinterval(switch)
        if "error" in out:
            raise out["error"]

    @property
    def acted_during_updates(self) -> int:
        """Env steps driven (and learned from by no one) while updating, in all."""
        return self.collector.acted_steps if self.collector is not None else self._acted_before

    # --- the loop -----------------------------------------------------------------------------
    def run(
        self,
        updates: int,
        should_stop: Callable[[], bool] = lambda: False,
        act_while_updating: Callable[[], bool] = lambda: False,
        on_update: Callable[[dict], None] | None = None,
        estops: Callable[[], int] = lambda: 0,
    ) -> None:
        """Update until `updates` (0: until should_stop()); on_update(row) after each one
        (checkpointed and logged by then). Ctrl-C (KeyboardInterrupt) ends the loop; the
        caller saves. With act_while_updating() true, everything between two collections (the
        update, the checkpoint, the log, on_update, asking act_while_updating again) runs
        beside the acting loop."""
        # torch loads only when this runs (the module imports without it)
        from cmaml_ros.rl.buffer import Collector

        f, w = self._csv()
        terminated_before = getattr(self.env, "terminated_episodes", 0)
        acting = act_while_updating()
        try:
            while not should_stop() and (updates == 0 or self.update < updates):
                if self.collector is None:
                    try:  # the collector's first reset starts new episodes in every slot
                        self.collector = Collector(
                            self.env,
                            seed=self.seed + self.update,
                            intervention_cost=self.agent.cfg.intervention_cost,
                        )
                        self.collector.acted_steps = self._acted_before
                    except self.retry_on as e:
                        self.log(f"{e}; retrying")
                        continue
                t0 = time.perf_counter()
                in_process = acting and self.update_in == "process"
                cfg = self.agent.cfg
                try:  # in the update process, GAE is done there: the robot is driven meanwhile
                    batch = self.collector.collect(
                        self.agent.policy,
                        self.agent.critics,
                        self.steps_per_update,
                        cfg.gamma,
                        cfg.lam,
                        cfg.lam_c,
                        advantages=not in_process,
                    )
                except self.retry_on as e:
                    self.log(f"{e}; keeping the agent (update {self.update}), waiting for the sim")
                    self._acted_before = self.acted_during_updates
                    self.collector = None
                    continue
                if batch.n == 0:  # an e-stop held every robot the whole batch
                    self.log(
                        f"every step of this batch was held by an e-stop ({batch.held_steps}); "
                        f"no update (update {self.update} stays)"
                    )
                    self.env_steps += batch.held_steps
                    continue
                acted_before = self.acted_during_updates
                now_terminated = getattr(self.env, "terminated_episodes", 0)
                terminated, terminated_before = now_terminated - terminated_before, now_terminated
                next_acting = [acting]

                def finish(batch=batch, acting=acting, t0=t0, acted_before=acted_before,
                           terminated=terminated, next_acting=next_acting):  # fmt: skip
                    trace = getattr(self.env, "trace", None)  # ros.trace (learner_node)
                    mark = trace.mark if trace is not None else lambda _label: None
                    mark("update_start")
                    stats = self._update(batch, acting)
                    mark("loaded")
                    acted = self.acted_during_updates - acted_before  # while it updated
                    self.update += 1
                    self.env_steps += batch.n + batch.held_steps
                    row = {
                        "update": self.update,
                        "env_steps": self.env_steps,
                        "return": batch.mean_episode_return,
                        "cost": batch.mean_episode_cost,
                        "lambda": stats["lambda_"],
                        "estops": estops(),
                        "seconds": time.perf_counter() - t0,
                        "acted_during_update": acted,
                        "terminated_episodes": terminated,
                        "held_steps": batch.held_steps,
                        "interventions": batch.interventions,
                    }
                    self.save()  # checkpoint first: a logged update is always in a checkpoint
                    w.writerow(row)
                    f.flush()
                    mark("saved")
                    if on_update is not None:
                        on_update(row)
                    mark("published")
                    next_acting[0] = act_while_updating()
                    mark("update_end")

                if acting:  # the robot is driven by the policy that collected the batch
                    policy = self.agent.policy if in_process else copy.deepcopy(self.agent.policy)
                    self._beside_acting(finish, policy)
                else:
                    finish()
                acting = next_acting[0]
        except KeyboardInterrupt:
            pass
        finally:
            f.close()

    def close(self) -> None:
        if self.updater is not None:
            self.updater.close()
            self.updater = None
