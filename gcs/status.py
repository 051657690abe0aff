"""The operator's live status of ``swarm-gcs run`` (issue 10 item 1).

:func:`snapshot` (pure: numpy, no I/O) condenses what the ground station knows at one
instant into a :class:`Status`: per vehicle its mode, health, the autopilot link quality it
reports, the age and latency of its last state, its clearance to the obstacles in force and
(followers) its spacing error; for the mission the plan flown, replans, obstacle changes
and the progress to the target. :func:`status_line` is the one-line form for logs and
non-interactive runs; :class:`StatusView` shows it, as a one-screen ``rich`` table redrawn
in place when the output is a terminal, else as that line every few seconds. ``rich`` is
imported only here, only by the view (the agent package never needs it).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import IO, Any

import numpy as np
import numpy.typing as npt

from agent import wire
from gcs.clearance import point_clearance
from gcs.offline import leader_frame
from gcs.scene import Scene

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class VehicleStatus:
    """One vehicle's row."""

    vehicle_id: int
    role: str
    """``leader`` or ``follower``."""
    heard: bool
    """A state was received within the staleness limit."""
    mode: str
    """The autopilot's mode as the agent names it ("" before the first state)."""
    health: str
    """The agent's health (``ok``, ``degraded``, ``failsafe``; ``-`` before any state)."""
    link_quality: float | None
    """Share of the autopilot telemetry the agent receives (0-1)."""
    age_s: float | None
    """Time since its last state arrived, s."""
    latency_ms: float | None
    """Receive time - stamp of its last state, ms."""
    clearance_m: float | None
    """Distance to the nearest obstacle surface or the ground in force, m."""
    spacing_error_m: float | None
    """|r_i - r_0 - d R(leader) s_i| at the spacing in force (followers), m."""


@dataclass(frozen=True)
class Status:
    """The mission at one instant."""

    t: float
    """Mission time, s."""
    vehicles: tuple[VehicleStatus, ...]
    plan_id: int | None
    """The plan the leader reports flying."""
    pending_plan_id: int | None
    """A plan published that the leader has not reported yet."""
    replans: int
    """Plans published after the first."""
    obstacle_changes: int
    spacing_m: float | None
    """d_FR in force (the leader's rho)."""
    target_distance_m: float | None
    """Leader to the target sphere's surface, m (0 inside)."""
    progress: float | None
    """1 - target distance / the start's distance (0 at the start, 1 at the target)."""
    min_separation_m: float | None
    """Smallest distance between two vehicles heard, m."""
    events: tuple[str, ...]
    """The latest events, newest last."""
    phase: str
    """``waiting``, ``flying``, ``ending``."""


def snapshot(*, t: float, now_s: float, ids: Sequence[int], states: Sequence[Any],
             rx_s: Sequence[float | None], stale_s: float, rho: wire.LeaderReference | None,
             slots: FloatArray, scene: Scene, plan_id: int | None,
             pending_plan_id: int | None, replans: int, obstacle_changes: int,
             events: Sequence[str], phase: str) -> Status:
    """A :class:`Status` from the latest state per vehicle (``states[i]`` of ``ids[i]``,
    leader first, None if never heard; ``rx_s[i]`` when it arrived on the receiver's
    clock ``now_s``). Positions, hence clearance, spacing error, separation and the
    distance to the target, count only for vehicles heard within ``stale_s``: a lost
    agent's last state would show its vehicle frozen where it was."""
    n = len(ids)
    pos = np.full((n, 3), np.nan)
    heard = np.zeros(n, dtype=bool)
    for i, (st, rx) in enumerate(zip(states, rx_s, strict=True)):
        if st is not None:
            heard[i] = rx is not None and now_s - rx <= stale_s
            if heard[i]:  # a lost vehicle's last position is no figure of now
                pos[i] = st.position_enu_m
    known = ~np.isnan(pos).any(axis=1)
    clear = np.full(n, np.nan)
    if known.any():
        clear[known] = np.minimum(point_clearance(pos[known], scene.obstacles), pos[known, 2])
    err = np.full(n, np.nan)
    lead = states[0] if n else None
    d = None if rho is None else float(rho.spacing_m)
    if lead is not None and d is not None and n > 1:
        x0 = np.array([*lead.position_enu_m, lead.v_g_m_s, lead.gamma_rad, lead.chi_rad])
        R = leader_frame(x0)
        rel = pos[1:] - pos[0]
        err[1:] = np.linalg.norm(rel - d * (np.asarray(slots) @ R.T), axis=1)
    rows = []
    for i, vid in enumerate(ids):
        st, rx = states[i], rx_s[i]
        rows.append(VehicleStatus(
            vehicle_id=int(vid), role="leader" if i == 0 else "follower", heard=bool(heard[i]),
            mode="" if st is None else st.mode, health="-" if st is None else st.health,
            link_quality=None if st is None else float(st.link_quality),
            age_s=None if rx is None else max(now_s - rx, 0.0),
            latency_ms=None if st is None or rx is None else 1e3 * (rx - st.time_s),
            clearance_m=None if math.isnan(clear[i]) else float(clear[i]),
            spacing_error_m=None if math.isnan(err[i]) else float(err[i])))
    target = progress = None
    if known[0]:
        target = max(float(np.linalg.norm(pos[0] - scene.goal)) - scene.goal_radius, 0.0)
        start = max(float(np.linalg.norm(scene.start - scene.goal)) - scene.goal_radius, 1e-9)
        progress = min(max(1.0 - target / start, 0.0), 1.0)
    sep = None
    if known.sum() > 1:
        p = pos[known]
        dist = np.linalg.norm(p[:, None] - p[None], axis=-1)
        sep = float(dist[np.triu_indices(p.shape[0], 1)].min())
    return Status(t=t, vehicles=tuple(rows), plan_id=plan_id, pending_plan_id=pending_plan_id,
                  replans=replans, obstacle_changes=obstacle_changes, spacing_m=d,
                  target_distance_m=target, progress=progress, min_separation_m=sep,
                  events=tuple(events), phase=phase)


def _f(value: float | None, spec: str, none: str = "-") -> str:
    return none if value is None else format(value, spec)


def status_line(s: Status) -> str:
    """One line: time, plan, heard vehicles, worst clearance and spacing error, progress."""
    heard = sum(v.heard for v in s.vehicles)
    clear = [v.clearance_m for v in s.vehicles if v.clearance_m is not None]
    errs = [v.spacing_error_m for v in s.vehicles if v.spacing_error_m is not None]
    bad = [f"{v.vehicle_id}:{v.health}" for v in s.vehicles if v.health not in ("ok", "-")]
    lost = [v.vehicle_id for v in s.vehicles if not v.heard]
    pend = "" if s.pending_plan_id is None else f" (pending {s.pending_plan_id})"
    return (f"t={s.t:6.1f} s {s.phase}: plan {_f(s.plan_id, 'd')}{pend}, replans {s.replans}, "
            f"obstacle changes {s.obstacle_changes}, heard {heard}/{len(s.vehicles)}, "
            f"min clearance {_f(min(clear) if clear else None, '.0f')} m, "
            f"max spacing error {_f(max(errs) if errs else None, '.1f')} m, "
            f"d_FR {_f(s.spacing_m, '.0f')} m, target {_f(s.target_distance_m, '.0f')} m "
            f"({_f(None if s.progress is None else 100 * s.progress, '.0f')} %)"
            + (f", not ok: {' '.join(bad)}" if bad else "")
            + (f", not heard: {' '.join(map(str, lost))}" if lost else ""))


def render(s: Status) -> Any:
    """The one-screen ``rich`` renderable of a status (a table and the latest events)."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    table = Table(title=f"swarm-gcs run — t = {s.t:.1f} s, {s.phase}", expand=False)
    for col in ("id", "role", "mode", "health", "link", "age s", "lat ms", "clear m",
                "err m"):
        table.add_column(col, justify="right" if col not in ("role", "mode", "health")
                         else "left", no_wrap=True)
    for v in s.vehicles:
        style = "" if v.heard and v.health == "ok" else "bold red" if not v.heard else "yellow"
        table.add_row(str(v.vehicle_id), v.role, v.mode or "-", v.health,
                      _f(v.link_quality, ".2f"), _f(v.age_s, ".2f"), _f(v.latency_ms, ".0f"),
                      _f(v.clearance_m, ".0f"), _f(v.spacing_error_m, ".1f"), style=style)
    pend = "" if s.pending_plan_id is None else f" (pending {s.pending_plan_id})"
    summary = Text(
        f"plan {_f(s.plan_id, 'd')}{pend} · replans {s.replans} · obstacle changes "
        f"{s.obstacle_changes} · d_FR {_f(s.spacing_m, '.0f')} m · min separation "
        f"{_f(s.min_separation_m, '.1f')} m · target {_f(s.target_distance_m, '.0f')} m "
        f"({_f(None if s.progress is None else 100 * s.progress, '.0f')} %)")
    events = Text("\n".join(s.events[-6:]) or "no events yet", style="dim")
    return Group(table, summary, events)


class StatusView:
    """Shows statuses: a live ``rich`` screen on a terminal (``mode="rich"``, or ``auto``
    on a TTY), else :func:`status_line` every ``line_period_s`` of mission time (``line``);
    ``none`` shows nothing."""

    def __init__(self, mode: str = "auto", *, stream: IO[str] | None = None,
                 line_period_s: float = 5.0) -> None:
        if mode not in ("auto", "rich", "line", "none"):
            raise ValueError(f"status mode must be auto, rich, line or none, got {mode!r}")
        self.stream = stream or sys.stderr
        if mode == "auto":
            mode = "rich" if getattr(self.stream, "isatty", lambda: False)() else "line"
        self.mode = mode
        self.period = line_period_s
        self._next_line = -math.inf
        self._live: Any = None

    def __enter__(self) -> StatusView:
        if self.mode == "rich":
            from rich.console import Console
            from rich.live import Live

            self._live = Live(console=Console(file=self.stream), auto_refresh=False,
                              transient=False)
            self._live.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None

    def update(self, s: Status, *, force: bool = False) -> None:
        if self.mode == "rich" and self._live is not None:
            self._live.update(render(s), refresh=True)
        elif self.mode == "line" and (force or s.t >= self._next_line):
            self._next_line = s.t + self.period
            print(status_line(s), file=self.stream, flush=True)


__all__ = ["Status", "StatusView", "VehicleStatus", "render", "snapshot", "status_line"]
