"""Optimiser updates in a process of their own, so a robot's acting loop never waits for one.

A thread computing a TRPO update holds the GIL for most of its tens of milliseconds at a time
(autograd, conjugate gradient), and the acting loop beside it misses its ticks (docs/ros.md).
`UpdateProcess` keeps its own copy of the agent in a child process (spawned: no forked
rclpy or torch state): `start(batch)` sends the batch over a pipe (its GAE too, if the
caller left it out) and returns at once,
`done()` polls, `result()` returns the updated agent's state (as `agent_state`) and the
update's statistics. The caller keeps acting with its policy meanwhile and loads the new
state when it is there. The pipe carries only our own objects between our own processes.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback

# The update yields the CPU to the acting loop and the sim: on a machine with fewer cores than
# busy processes, a nice 0 update shares time slices with them and delays their wake-ups.
UPDATE_NICE = 10


def _serve(conn, state: dict, algo: str, prefit: bool, child_init) -> None:
    # torch loads only when this runs (the module imports without it)
    import torch

    if child_init is not None:  # e.g. the node's: drop the acting loop's inherited time slice
        child_init()
    os.nice(UPDATE_NICE)

    # torch loads only when this runs (the module imports without it)
    from cmaml_ros.rl.algos import agent_from_state, agent_state, make_optimizer, prefit_critics

    torch.set_num_threads(1)
    agent = agent_from_state(state)
    optimizer = make_optimizer(algo, agent.cfg)
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            os._exit(0)
        if msg[0] == "stop":
            # Leave at once: this process holds a copy of the parent's agent and nothing to
            # save, and a normal interpreter exit here took the parent's whole join timeout
            # (5 s, every time: a learner's Ctrl-C after an update waited for it).
            os._exit(0)
        try:
            batch = msg[1]
            cfg = agent.cfg
            if msg[2]:  # collected without advantages: GAE here, with the same critics
                batch.refresh_advantages(agent.critics, cfg.gamma, cfg.lam, cfg.lam_c)
            if prefit:  # fit both critics on the first batch before the first policy step
                prefit_critics(optimizer, agent, batch, agent.cfg)
                prefit = False
            stats = optimizer.update(agent, batch)
            conn.send(("ok", agent_state(agent), stats))
        except Exception:
            conn.send(("error", traceback.format_exc()))


class UpdateError(RuntimeError):
    """The update process failed (its traceback is the message)."""


class UpdateProcess:
    def __init__(self, state: dict, algo: str, prefit: bool = False, child_init=None):
        """state: `agent_state` of the agent to update; algo: its optimiser (make_optimizer);
        prefit: fit the critics before the first update; child_init: a module-level function
        (it is pickled by name) the child calls first. The learner node passes
        `ros.sched.reset_time_slice`: a child inherits its parent's scheduling attributes,
        and a CPU-bound update must not preempt the acting loop. It is passed in, not
        imported here, so that this ROS-free module needs nothing from `ros/`."""
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_serve,
            args=(child, state, algo, prefit, child_init),
            name="learner-update",
            daemon=True,
        )
        self.proc.start()
        child.close()
        self.busy = False

    def start(self, batch, advantages_here: bool = False) -> None:
        """Send a batch to update on; advantages_here: it was collected without advantages
        (`Collector.collect(advantages=False)`): compute them there, with the critics the
        process holds (the caller's, as of the last result)."""
        if self.busy:
            raise RuntimeError("an update is already running")
        self.conn.send(("update", batch, advantages_here))
        self.busy = True

    def done(self) -> bool:
        """Whether the running update's result is there (or the process died)."""
        return self.conn.poll() or not self.proc.is_alive()

    def result(self, timeout_s: float = 600.0) -> tuple[dict, dict]:
        """(the updated agent's state, the update's statistics); waits up to timeout_s."""
        if not self.conn.poll(timeout_s):
            raise UpdateError(
                "the update process died" if not self.proc.is_alive() else "update timed out"
            )
        self.busy = False
        msg = self.conn.recv()
        if msg[0] != "ok":
            raise UpdateError(f"the update failed in its process:\n{msg[1]}")
        return msg[1], msg[2]

    def close(self, timeout_s: float = 2.0) -> None:
        if self.proc.is_alive():
            try:
                self.conn.send(("stop",))
            except (BrokenPipeError, OSError):
                pass
            self.proc.join(timeout_s)
            if self.proc.is_alive():
                self.proc.kill()
                self.proc.join(timeout_s)
        self.conn.close()
