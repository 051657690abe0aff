"""Plots of planned paths (paper fig. 8-13 analogues): 3D tree + path, and 2D projections.

Adapter module: matplotlib with the Agg backend (headless), files only.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Circle, Polygon

from gcs.planning import PlanResult
from gcs.scene import Scene

__all__ = ["plot_plan"]


def _draw_3d(ax: object, scene: Scene, result: PlanResult) -> None:
    o = scene.obstacles
    u, v = np.mgrid[0 : 2 * np.pi : 16j, 0 : np.pi : 9j]
    for c, r in zip(o.sphere_centers, o.sphere_radii, strict=True):
        ax.plot_wireframe(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v),  # type: ignore[attr-defined]
                          c[2] + r * np.cos(v), color="0.25", linewidth=0.3)
    th = np.linspace(0, 2 * np.pi, 24)
    s = np.linspace(0, 1, 6)
    T, S = np.meshgrid(th, s)
    for (bx, by), a, h in zip(o.cone_base_centers, o.cone_base_radii, o.cone_heights,
                              strict=True):
        ax.plot_surface(bx + a * (1 - S) * np.cos(T), by + a * (1 - S) * np.sin(T), h * S,  # type: ignore[attr-defined]
                        color="tab:green", alpha=0.35, linewidth=0)
    for edges in result.trees:
        for e in edges:
            ax.plot([e[0], e[3]], [e[1], e[4]], [e[2], e[5]], color="tab:blue",  # type: ignore[attr-defined]
                    linewidth=0.4, alpha=0.5)
    if result.path.size:
        p = result.path
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:red", linewidth=2.0, marker="o",  # type: ignore[attr-defined]
                markersize=3)
    ax.scatter(*scene.start, color="k", s=20)  # type: ignore[attr-defined]
    ax.scatter(*scene.goal, color="gold", s=60, edgecolors="k")  # type: ignore[attr-defined]
    ax.set_xlim(scene.bounds_min[0], scene.bounds_max[0])  # type: ignore[attr-defined]
    ax.set_ylim(scene.bounds_min[1], scene.bounds_max[1])  # type: ignore[attr-defined]
    ax.set_zlim(scene.bounds_min[2], scene.bounds_max[2])  # type: ignore[attr-defined]
    ax.set_xlabel("X east (m)")  # type: ignore[attr-defined]
    ax.set_ylabel("Y north (m)")  # type: ignore[attr-defined]
    ax.set_zlabel("Z up (m)")  # type: ignore[attr-defined]


def _draw_2d(ax: Axes, scene: Scene, result: PlanResult, i: int, j: int) -> None:
    o = scene.obstacles
    names = "XYZ"
    for c, r in zip(o.sphere_centers, o.sphere_radii, strict=True):
        ax.add_patch(Circle((c[i], c[j]), r, color="0.3", alpha=0.5))
    for (bx, by), a, h in zip(o.cone_base_centers, o.cone_base_radii, o.cone_heights,
                              strict=True):
        if (i, j) == (0, 1):
            ax.add_patch(Circle((bx, by), a, color="tab:green", alpha=0.4))
        else:
            cx = bx if i == 0 else by
            ax.add_patch(Polygon([(cx - a, 0), (cx + a, 0), (cx, h)], color="tab:green",
                                 alpha=0.4))
    for edges in result.trees:
        for e in edges:
            ax.plot([e[i], e[3 + i]], [e[j], e[3 + j]], color="tab:blue", linewidth=0.4,
                    alpha=0.5)
    if result.path.size:
        ax.plot(result.path[:, i], result.path[:, j], color="tab:red", linewidth=2, marker="o",
                markersize=3)
    ax.add_patch(Circle((scene.goal[i], scene.goal[j]), scene.goal_radius, color="gold",
                        alpha=0.8))
    ax.plot(scene.start[i], scene.start[j], "ko", markersize=4)
    ax.set_xlim(scene.bounds_min[i], scene.bounds_max[i])
    ax.set_ylim(scene.bounds_min[j], scene.bounds_max[j])
    ax.set_xlabel(f"{names[i]} (m)")
    ax.set_ylabel(f"{names[j]} (m)")
    ax.set_aspect("equal" if (i, j) == (0, 1) else "auto")


def plot_plan(scene: Scene, result: PlanResult, out: Path, *, title: str = "") -> Path:
    """Write a 2 x 2 figure (3D, XY, XZ, YZ) of the scene, the last tree of each iteration
    (if the result kept them) and the path to ``out`` (PNG). Returns ``out``."""
    fig = plt.figure(figsize=(12, 10))
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    _draw_3d(ax3, scene, result)
    for k, (i, j) in enumerate([(0, 1), (0, 2), (1, 2)]):
        _draw_2d(fig.add_subplot(2, 2, k + 2), scene, result, i, j)
    status = (f"cost {result.cost:.3f}, length {result.length_m:.0f} m, "
              f"{result.time_s * 1e3:.1f} ms" if result.ok else result.status.value)
    fig.suptitle(f"{title}\n{status}")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
