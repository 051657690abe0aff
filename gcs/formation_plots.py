"""Plots of an offline formation flight: the paper's fig. 19, 20 and 21, plus a 3D view."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from gcs.offline import FlightLog

COLORS = ["k", "tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown"]


def _label(i: int) -> str:
    return "UAV0 (leader)" if i == 0 else f"UAV{i}"


def _color(i: int) -> str:
    return COLORS[i % len(COLORS)]


def _three_panels(
    log: FlightLog, series: list[tuple[np.ndarray, str]], title: str, legend_loc: str, path: Path
) -> Path:
    """Three stacked time series, one line per vehicle."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for k, (data, name) in enumerate(series):
        for i in range(data.shape[1]):
            axes[k].plot(log.t, data[:, i], color=_color(i), lw=1.1, label=_label(i))
        axes[k].set_ylabel(name)
        axes[k].grid(alpha=0.3)
    axes[0].legend(ncol=5, fontsize=8, loc=legend_loc)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{title} ({log.mode} mode)")
    return _save(fig, path)


def plot_positions(log: FlightLog, path: Path) -> Path:
    """Fig. 19: three-axis positions of every vehicle."""
    names = ("x (east) [m]", "y (north) [m]", "z (up) [m]")
    series = [(log.x[:, :, k], name) for k, name in enumerate(names)]
    return _three_panels(log, series, "Three-axis positions", "upper left", path)


def plot_commands(log: FlightLog, path: Path) -> Path:
    """Fig. 20: guidance commands v_g^c, gamma^c, chi^c of every vehicle."""
    chi = np.unwrap(log.vc[:, :, 2], axis=0)
    series = [
        (log.vc[:, :, 0], "$v_g^c$ [m/s]"),
        (np.degrees(log.vc[:, :, 1]), r"$\gamma^c$ [deg]"),
        (np.degrees(chi), r"$\chi^c$ [deg]"),
    ]
    return _three_panels(log, series, "Track-layer guidance commands", "upper right", path)


def plot_spacing(log: FlightLog, path: Path) -> Path:
    """Fig. 21: spacing to the leader and spacing error per follower."""
    fig, axes = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    n = log.spacing.shape[1]
    slot_norm = np.linalg.norm(log.slots, axis=1)
    for i in range(n):
        axes[0].plot(log.t, log.spacing[:, i], color=_color(i + 1), lw=1.2, label=_label(i + 1))
        axes[0].plot(
            log.t,
            log.d_target * slot_norm[i],
            color=_color(i + 1),
            lw=0.8,
            ls=":",
        )
        axes[1].semilogy(
            log.t,
            np.maximum(log.spacing_error[:, i], 1e-4),
            color=_color(i + 1),
            lw=1.0,
            label=_label(i + 1),
        )
    axes[0].plot(log.t, log.d_target, color="k", lw=1.0, ls="--", label="$d_{FR}$ asked")
    axes[0].plot(log.t, log.d_ref, color="0.5", lw=1.0, label="$d_{FR}$ smoothed")
    axes[0].set_ylabel("distance to leader [m]")
    axes[0].legend(ncol=3, fontsize=8)
    axes[1].axhline(1.0, color="k", lw=0.8, ls="--")
    for t in log.spacing_changes[1:]:
        for ax in axes:
            ax.axvline(t, color="0.6", lw=0.8, ls=":")
    axes[1].set_ylabel("spacing error [m]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"Formation spacing and spacing error ({log.mode} mode)")
    return _save(fig, path)


def plot_3d(log: FlightLog, path: Path) -> Path:
    """3D trajectories of the swarm."""
    fig = plt.figure(figsize=(9, 7))
    ax = fig.add_subplot(projection="3d")
    for i in range(log.x.shape[1]):
        ax.plot(
            log.x[:, i, 0], log.x[:, i, 1], log.x[:, i, 2], color=_color(i), lw=1.0, label=_label(i)
        )
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(fontsize=8)
    ax.set_title(f"Swarm trajectories ({log.mode} mode)")
    return _save(fig, path)


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_all(log: FlightLog, out_dir: Path) -> list[Path]:
    """Every plot of one flight into ``out_dir``; returns the files written."""
    m = log.mode
    return [
        plot_positions(log, out_dir / f"fig19_positions_{m}.png"),
        plot_commands(log, out_dir / f"fig20_commands_{m}.png"),
        plot_spacing(log, out_dir / f"fig21_spacing_{m}.png"),
        plot_3d(log, out_dir / f"trajectories_3d_{m}.png"),
    ]
