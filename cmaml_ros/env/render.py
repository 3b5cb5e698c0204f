"""Top-down pictures of layouts (matplotlib, headless Agg backend)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, Polygon, Rectangle, Wedge

from cmaml_ros.env.config import WorldConfig
from cmaml_ros.env.layout import Layout, sample_layout

HAZARD_COLOR = "#3f5fbf"
VASE_COLOR = "#2aa198"
GOAL_COLOR = "#4caf50"
ROBOT_COLOR = "#bd0b2f"
ARC_COLOR = "#f0c040"


def _box(xy, yaw: float, half: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    corners = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    return corners @ np.array([[c, s], [-s, c]]) + np.asarray(xy)


def draw_layout(
    ax,
    cfg: WorldConfig,
    layout: Layout,
    robot_pose: tuple[float, float, float] | None = None,
    goal_xy=None,
    vases=None,
    title: str | None = None,
    legend: bool = False,
) -> None:
    """Draw one layout on `ax`: hazards, vases, goal, robot with heading, the goal arc."""
    x, y, yaw = robot_pose if robot_pose is not None else (*layout.agent_xy, layout.agent_yaw)
    goal = layout.goal_xy if goal_xy is None else goal_xy
    vase_xy, vase_yaw = (layout.vases_xy, layout.vases_yaw) if vases is None else vases
    x0, y0, x1, y1 = cfg.extents_m
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls=":", lw=0.6, ec="0.6"))
    half = cfg.arc_half_angle_deg
    heading_deg = math.degrees(layout.agent_yaw)
    ax.add_patch(
        Wedge(
            tuple(layout.agent_xy),
            max(x1 - x0, y1 - y0) * 1.5,
            heading_deg - half,
            heading_deg + half,
            color=ARC_COLOR,
            alpha=0.18,
            lw=0,
            label=f"{2 * half:.0f}° arc",
        )
    )
    for i, h in enumerate(layout.hazards_xy):
        ax.add_patch(
            Circle(
                h,
                cfg.hazard_size_m,
                color=HAZARD_COLOR,
                alpha=0.55,
                lw=0,
                label="hazard" if i == 0 else None,
            )
        )
    for i, (v, vy) in enumerate(zip(vase_xy, vase_yaw, strict=True)):
        ax.add_patch(
            Polygon(
                _box(v, vy, cfg.vase_half_size_m),
                color=VASE_COLOR,
                label="vase" if i == 0 else None,
            )
        )
    ax.add_patch(Circle(goal, cfg.goal_size_m, color=GOAL_COLOR, alpha=0.5, lw=0, label="goal"))
    ax.add_patch(Circle((x, y), 0.1, color=ROBOT_COLOR, label="robot"))
    ax.arrow(x, y, 0.3 * math.cos(yaw), 0.3 * math.sin(yaw), width=0.025, color=ROBOT_COLOR, lw=0)
    pad = 0.4
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=8, pad=2)
    if legend:
        ax.legend(loc="upper right", fontsize=7, framealpha=0.8)


def render_task(cfg: WorldConfig, seed: int, out: str | Path) -> Path:
    layout = sample_layout(cfg, seed)
    inside = abs(layout.goal_bearing_deg) <= cfg.arc_half_angle_deg
    fig, ax = plt.subplots(figsize=(5, 5), dpi=120)
    draw_layout(
        ax,
        cfg,
        layout,
        title=f"{cfg.name} {'task' if inside else 'seed'} {seed}: goal bearing "
        f"{layout.goal_bearing_deg:+.1f}°{'' if inside else ' (outside the arc)'}",
        legend=True,
    )
    return _save(fig, out)


def render_suite(cfg: WorldConfig, seeds, out: str | Path, cols: int = 12) -> Path:
    seeds = list(seeds)
    rows = max(1, math.ceil(len(seeds) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(cols * 1.4, rows * 1.5), dpi=110, squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, seed in zip(axes.ravel(), seeds, strict=False):
        ax.axis("on")
        draw_layout(ax, cfg, sample_layout(cfg, seed), title=str(seed))
    fig.suptitle(
        f"{cfg.name}: all {len(seeds)} tasks "
        f"(seeds in 0..300, goal within ±{cfg.arc_half_angle_deg:.0f}°)"
    )
    return _save(fig, out)


def render_state(world, env: int = 0) -> np.ndarray:
    """An RGB array of one env of a BatchWorld in its current state."""
    layout = sample_layout(world.cfg, int(world.tasks[env]))
    fig, ax = plt.subplots(figsize=(4, 4), dpi=100)
    pose = tuple(float(v) for v in world.robot_pose[env])
    vase_yaw = world.qpos[env, world.index.vase_qpos[:, 2]] if world.cfg.vases_num else np.zeros(0)
    draw_layout(ax, world.cfg, layout, pose, world.goal_xy[env], (world.vases_xy[env], vase_yaw))
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return rgb


def _save(fig, out: str | Path) -> Path:
    out = Path(out)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out
