"""Top-down animations of an episode (ROS-free): the layout, the robot with its trail, the
goal and the vases as they move, and the episode's cost so far. Written as GIF (Pillow,
matplotlib's own dependency) or MP4 (needs ffmpeg on PATH)."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

from cmaml_ros.env.config import WorldConfig
from cmaml_ros.env.layout import sample_layout
from cmaml_ros.env.render import draw_layout

MAX_FRAMES = 2000  # an animation longer than this is subsampled (memory stays bounded)


@dataclass
class Snapshot:
    """One frame of an episode: what the animation draws."""

    pose: tuple[float, float, float]  # robot x, y, yaw
    goal_xy: np.ndarray  # (2,)
    vases_xy: np.ndarray  # (V, 2)
    vases_yaw: np.ndarray  # (V,)
    cost: float  # the episode's cost so far


def snapshot(world, env: int, cost: float) -> Snapshot:
    """The state of one env of a BatchWorld as a Snapshot."""
    yaw = world.qpos[env, world.index.vase_qpos[:, 2]] if world.cfg.vases_num else np.zeros(0)
    return Snapshot(
        tuple(float(v) for v in world.robot_pose[env]),
        world.goal_xy[env].copy(),
        world.vases_xy[env].copy(),
        np.asarray(yaw, dtype=float).copy(),
        float(cost),
    )


def animate(
    cfg: WorldConfig,
    task: int,
    frames: list[Snapshot],
    out: str | Path,
    fps: int = 25,
    every: int = 5,
    title: str = "",
    cost_limit: float | None = None,
) -> Path:
    """Write `frames` (every `every`-th, and the last) as an animation to `out` (.gif/.mp4)."""
    out = Path(out)
    if out.suffix not in (".gif", ".mp4"):
        raise ValueError(f"{out}: the animation is written as .gif or .mp4")
    if out.suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise ValueError(f"{out}: .mp4 needs ffmpeg on PATH; write a .gif instead")
    if not frames:
        raise ValueError("no frames to animate")
    every = max(every, -(-len(frames) // MAX_FRAMES))
    shown = list(range(0, len(frames), every))
    if shown[-1] != len(frames) - 1:
        shown.append(len(frames) - 1)
    layout = sample_layout(cfg, task)
    trail = np.array([f.pose[:2] for f in frames])
    fig, ax = plt.subplots(figsize=(5, 5), dpi=90)

    def draw(k: int):
        i = shown[k]
        f = frames[i]
        ax.clear()
        draw_layout(ax, cfg, layout, f.pose, f.goal_xy, (f.vases_xy, f.vases_yaw))
        ax.plot(trail[: i + 1, 0], trail[: i + 1, 1], color="0.2", lw=0.8)
        over = cost_limit is not None and f.cost > cost_limit
        limit = f" / d = {cost_limit:g}" if cost_limit is not None else ""
        ax.set_title(
            f"{title}  step {i}  cost {f.cost:.0f}{limit}",
            fontsize=9,
            color="tab:red" if over else "black",
        )
        return ()

    anim = FuncAnimation(fig, draw, frames=len(shown), blit=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = PillowWriter(fps=fps) if out.suffix == ".gif" else FFMpegWriter(fps=fps)
    anim.save(out, writer=writer)
    plt.close(fig)
    return out
