"""Plots of an offline mission flight: the paper's fig. 14-18 (the swarm's flight through the
scene with every plan flown), with fig. 19-21 from :mod:`gcs.formation_plots`.

- fig14 — 3D: obstacles (the scene at the end; moved spheres' earlier places faded),
  every path flown, the five trajectories, start and target; equal axis scales;
- fig15 — top view (x-y projection), fig16 — side view (x-z projection), equal scales so
  spheres look round;
- fig17 — clearance of each vehicle to the obstacles in force (the ground included), with
  the bounds r_safe and r_safe / 2, and the smallest separation with its bound;
- fig18 — spacing in force d_ref, the look-ahead target, half the safety radius of the
  leader's segment, and the replan instants.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, Polygon

from gcs.formation_plots import _color, _label, _save, plot_all
from gcs.mission_flight import MissionConfig, MissionLog
from gcs.scene import Scene

_PLAN_COLORS = ["0.35", "tab:cyan", "tab:olive", "tab:pink", "tab:gray", "tab:brown"]


def _title(log: MissionLog, what: str) -> str:
    s = log.scene0
    return f"{what} — {s.env}, seed {s.seed}, {log.mode} mode"


def _sphere_wire(ax: object, c: np.ndarray, r: float, color: str, alpha: float) -> None:
    u, v = np.mgrid[0 : 2 * np.pi : 16j, 0 : np.pi : 9j]
    ax.plot_wireframe(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v),  # type: ignore[attr-defined]
                      c[2] + r * np.cos(v), color=color, lw=0.4, alpha=alpha)


def _cone_wire(ax: object, b: np.ndarray, a: float, h: float) -> None:
    u, w = np.mgrid[0 : 2 * np.pi : 16j, 0 : 1 : 5j]
    ax.plot_wireframe(b[0] + a * (1 - w) * np.cos(u), b[1] + a * (1 - w) * np.sin(u), h * w,  # type: ignore[attr-defined]
                      color="tab:brown", lw=0.4, alpha=0.5)


def _moved_before(log: MissionLog) -> list[tuple[np.ndarray, float]]:
    """Places spheres left during the flight (their t = 0 place and every later one but
    the last)."""
    places: dict[int, list[tuple[np.ndarray, float]]] = {}
    o0 = log.scene0.obstacles
    for e in log.events:
        places.setdefault(e.index, [(o0.sphere_centers[e.index], float(o0.sphere_radii[e.index]))])
        places[e.index].append((np.array(e.center), e.radius))
    return [p for seq in places.values() for p in seq[:-1]]


def plot_flight_3d(log: MissionLog, path: Path) -> Path:
    """Fig. 14: the flight in 3D with the obstacles and every path flown."""
    sc: Scene = log.scene
    fig = plt.figure(figsize=(10, 8))
    ax = fig.add_subplot(projection="3d")
    o = sc.obstacles
    for c, r in zip(o.sphere_centers, o.sphere_radii, strict=True):
        _sphere_wire(ax, c, float(r), "tab:red", 0.35)
    for c, r in _moved_before(log):
        _sphere_wire(ax, c, r, "0.6", 0.15)
    for b, a, h in zip(o.cone_base_centers, o.cone_base_radii, o.cone_heights, strict=True):
        _cone_wire(ax, b, float(a), float(h))
    for k, p in enumerate(log.plans):
        ax.plot(p.path[:, 0], p.path[:, 1], p.path[:, 2], ls="--", lw=1.0,
                color=_PLAN_COLORS[k % len(_PLAN_COLORS)], label=f"plan {p.plan_id} ({p.reason})")
    x = log.flight.x
    for i in range(x.shape[1]):
        ax.plot(x[:, i, 0], x[:, i, 1], x[:, i, 2], color=_color(i), lw=1.0, label=_label(i))
    _sphere_wire(ax, sc.goal, sc.goal_radius, "tab:green", 0.5)
    ax.scatter(*sc.start, color="k", marker="^", s=30)
    lo, hi = sc.bounds_min, sc.bounds_max
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(hi - lo))
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_zlabel("z (up) [m]")
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(_title(log, "Swarm flight"))
    return _save(fig, path)


def _projection(log: MissionLog, path: Path, axes_idx: tuple[int, int], what: str) -> Path:
    sc = log.scene
    a, b = axes_idx
    fig, ax = plt.subplots(figsize=(9, 9 if b == 1 else 5))
    o = sc.obstacles
    for c, r in _moved_before(log):
        ax.add_patch(Circle((c[a], c[b]), r, fc="none", ec="0.7", lw=0.7, ls=":"))
    for c, r in zip(o.sphere_centers, o.sphere_radii, strict=True):
        ax.add_patch(Circle((c[a], c[b]), float(r), fc="tab:red", ec="tab:red", alpha=0.25))
    for base, rad, h in zip(o.cone_base_centers, o.cone_base_radii, o.cone_heights, strict=True):
        if b == 1:
            ax.add_patch(Circle((base[0], base[1]), float(rad), fc="tab:brown", alpha=0.2))
        else:
            ax.add_patch(Polygon([(base[a] - rad, 0.0), (base[a], h), (base[a] + rad, 0.0)],
                                 fc="tab:brown", alpha=0.2))
    ax.add_patch(Circle((sc.goal[a], sc.goal[b]), sc.goal_radius, fc="none", ec="tab:green"))
    for k, p in enumerate(log.plans):
        ax.plot(p.path[:, a], p.path[:, b], ls="--", lw=1.0, marker=".", ms=3,
                color=_PLAN_COLORS[k % len(_PLAN_COLORS)], label=f"plan {p.plan_id} ({p.reason})")
    x = log.flight.x
    for i in range(x.shape[1]):
        ax.plot(x[:, i, a], x[:, i, b], color=_color(i), lw=0.9, label=_label(i))
    names = ("x (east) [m]", "y (north) [m]", "z (up) [m]")
    ax.set_xlim(sc.bounds_min[a], sc.bounds_max[a])
    ax.set_ylim(sc.bounds_min[b], sc.bounds_max[b])
    ax.set_aspect("equal")
    ax.set_xlabel(names[a])
    ax.set_ylabel(names[b])
    ax.legend(fontsize=7, loc="upper left", ncol=2)
    ax.grid(alpha=0.3)
    ax.set_title(_title(log, what))
    return _save(fig, path)


def plot_clearance(log: MissionLog, config: MissionConfig, path: Path) -> Path:
    """Fig. 17: clearance per vehicle and smallest separation, with the bounds."""
    t = log.flight.t
    fig, axes = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for i in range(log.clearance.shape[1]):
        axes[0].plot(t, log.clearance[:, i], color=_color(i), lw=1.0, label=_label(i))
    axes[0].axhline(config.leader_clearance_m, color="k", ls="--", lw=0.8, label="leader bound")
    axes[0].axhline(config.follower_clearance_m, color="0.5", ls="--", lw=0.8,
                    label="follower bound")
    axes[0].set_ylim(0, max(400.0, float(np.percentile(log.clearance, 5)) * 1.5))
    axes[0].set_ylabel("clearance to obstacles / ground [m]")
    axes[0].legend(fontsize=7, ncol=4)
    axes[1].plot(t, log.separation, color="k", lw=1.0, label="smallest separation")
    axes[1].axhline(config.min_separation_m, color="tab:red", ls="--", lw=0.8, label="bound")
    axes[1].set_ylabel("separation [m]")
    axes[1].set_xlabel("t [s]")
    axes[1].legend(fontsize=8)
    for p in log.plans[1:]:
        for ax in axes:
            ax.axvline(p.active_t, color="0.6", lw=0.8, ls=":")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(_title(log, "Clearance and separation"))
    return _save(fig, path)


def plot_spacing_schedule(log: MissionLog, path: Path) -> Path:
    """Fig. 18: the spacing schedule against the corridor (R / 2 of the plan flown)."""
    f = log.flight
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.plot(f.t, f.d_ref, color="k", lw=1.2, label="$d_{FR}$ in force")
    ax.plot(f.t, f.d_target, color="tab:blue", lw=0.9, ls="--", label="$d_{FR}$ target")
    ax.plot(f.t, np.minimum(log.clearance[:, 1:].min(axis=1), 400.0), color="tab:orange",
            lw=0.8, label="followers' clearance (min)")
    for p in log.plans[1:]:
        ax.axvline(p.active_t, color="0.6", lw=0.8, ls=":")
    for e in log.events:
        ax.axvline(e.t, color="tab:red", lw=0.6, ls="-.", alpha=0.5)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[m]")
    ax.set_ylim(0, 250)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(_title(log, "Spacing schedule (dotted: plan switches, dash-dot: obstacle "
                             "changes)"))
    return _save(fig, path)


def plot_mission(log: MissionLog, config: MissionConfig, out_dir: Path) -> list[Path]:
    """Fig. 14-21 of one mission flight into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    return [
        plot_flight_3d(log, out_dir / "fig14_flight_3d.png"),
        _projection(log, out_dir / "fig15_flight_xy.png", (0, 1), "Top view (x-y)"),
        _projection(log, out_dir / "fig16_flight_xz.png", (0, 2), "Side view (x-z)"),
        plot_clearance(log, config, out_dir / "fig17_clearance.png"),
        plot_spacing_schedule(log, out_dir / "fig18_spacing_schedule.png"),
        *plot_all(log.flight, out_dir),
    ]
