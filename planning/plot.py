"""Plots of a plan like the paper's Fig. 3-4: height map, terrain cost, body path, footholds."""
from __future__ import annotations

import numpy as np

from footfall.hal.types import LEGS, HeightMap, Plan

LEG_COLOURS = ("tab:red", "tab:blue", "tab:orange", "tab:green")


def plot_plan(height_map: HeightMap, cost_map, plan: Plan, path_png, title: str | None = None) -> None:
    """Write a PNG: left the height map, right the terrain cost map; on both the planned body
    path, the body-shift CoG targets and the chosen footholds (one colour per leg).

    ``cost_map`` is a :class:`~footfall.planning.terrain_cost.CostMap`, a plain (nx, ny) array on the
    height map's grid, or None (the cost is then computed here).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if cost_map is None:
        from .terrain_cost import terrain_cost
        cost_map = terrain_cost(height_map)
    cost = getattr(cost_map, "cost", cost_map)
    cost = np.asarray(cost, float)
    x0, x1, y0, y1 = height_map.extent
    r = height_map.resolution / 2
    ext = (x0 - r, x1 + r, y0 - r, y1 + r)
    span_x, span_y = x1 - x0, y1 - y0
    fig, axes = plt.subplots(1, 2, figsize=(min(18, 2 * 1.6 * span_x + 2), 1.6 * span_y + 1.2),
                             constrained_layout=True)
    imgs = [(height_map.heights, "terrain", "height [m]"), (cost, "magma", "terrain cost")]
    feet = [(s.swing_leg, s.stance[s.swing_leg]) for s in plan.states if s.swing_leg is not None]
    shifts = np.array([s.body.position[:2] for s in plan.states if s.swing_leg is None])
    for ax, (img, cmap, label) in zip(axes, imgs):
        vmax = np.nanpercentile(img, 99.5) if label == "terrain cost" else None
        im = ax.imshow(np.asarray(img).T, origin="lower", extent=ext, cmap=cmap, vmax=vmax,
                       interpolation="nearest", aspect="equal")
        fig.colorbar(im, ax=ax, label=label, shrink=0.8)
        if plan.body_path is not None and len(plan.body_path):
            bp = np.asarray(plan.body_path)
            ax.plot(bp[:, 0], bp[:, 1], ":", color="grey", lw=1.5, label="body path")
        if len(shifts):
            ax.plot(shifts[:, 0], shifts[:, 1], ".-", color="white" if cmap == "magma" else "k",
                    ms=3, lw=0.6, label="CoG targets")
        s0 = plan.states[0].stance
        ax.plot(s0[[0, 1, 3, 2, 0], 0], s0[[0, 1, 3, 2, 0], 1], "-", color="grey", lw=1)
        for leg in range(4):
            pts = np.array([f for l, f in feet if l == leg])
            if len(pts):
                ax.plot(pts[:, 0], pts[:, 1], "x", color=LEG_COLOURS[leg], ms=6, mew=1.5, label=LEGS[leg])
        if plan.goal is not None:
            ax.plot(plan.goal[0], plan.goal[1], "*", color="cyan", ms=12, mec="k", label="goal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_xlim(ext[0], ext[1])
        ax.set_ylim(ext[2], ext[3])
    axes[0].legend(loc="upper left", fontsize=7, ncol=4, framealpha=0.7)
    if title:
        fig.suptitle(title)
    fig.savefig(str(path_png), dpi=110)
    plt.close(fig)
