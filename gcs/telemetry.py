"""What the ground station received over the bus during a mission, and the mission record
built from it (issue 10 item 3). Pure: numpy, no sockets, no clocks (receive times come in).

:class:`Telemetry` keeps every :class:`agent.wire.VehicleState` and leader rho as received,
with its receive time, per vehicle. At the end :func:`mission_log` turns it into the offline
flight's :class:`gcs.mission_flight.MissionLog`, so ``report.json``, ``trajectory.csv`` and
fig. 14-21 are written by the same code as the offline record
(:func:`gcs.mission_flight.mission_report`, :func:`gcs.record.write_record`,
:func:`gcs.mission_plots.plot_mission`):

- the time grid is the leader's own state stamps (its ``time_s`` less the mission start
  t0, the agents' Unix clock on one machine); every follower's position and velocity are
  linearly interpolated at those instants from its two bracketing states (so separations
  compare simultaneous positions), not across a gap of more than :data:`MAX_GAP_S` and not
  beyond its last state: a vehicle not heard there is NaN in the trajectory and left out
  of the clearance (inf) and separation at that instant;
- clearance per vehicle and instant against the obstacles in force then (the scene history
  the ground station published), the ground included; separation the smallest distance of
  two vehicles heard;
- spacing error |r_i - r_0 - d_ref R(leader) s_i| with d_ref the spacing in force from the
  leader's rho (``spacing_m``), as the offline flight measures it; d_target the level of the
  published spacing schedule at the leader's progress along the plan it reports flying;
- the track commands are not on the bus: NaN (fig. 20 stays empty); saturations are not
  observable from the ground: none counted.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from agent import guidance, wire
from gcs.clearance import point_clearance
from gcs.mission_flight import MissionLog, ObstacleEvent, PlanRecord
from gcs.offline import FlightLog, leader_frame
from gcs.scene import Scene

FloatArray = npt.NDArray[np.float64]

MAX_GAP_S = 0.5
"""A follower is interpolated between two states at most this far apart, s (10 missed
samples at 20 Hz); across a longer gap it is "not heard"."""


def percentile_stats(values_ms: Sequence[float]) -> dict[str, float | int | None]:
    """{median, p99, max, samples} of a list of milliseconds (None when empty)."""
    a = np.asarray(values_ms, dtype=np.float64)
    if a.size == 0:
        return {"median": None, "p99": None, "max": None, "samples": 0}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "samples": int(a.size)}


@dataclass
class _Stream:
    """Every state of one vehicle as received."""

    rx: list[float] = field(default_factory=list)
    msgs: list[wire.VehicleState] = field(default_factory=list)
    time_s: list[float] = field(default_factory=list)
    seq: list[int] = field(default_factory=list)
    pos: list[tuple[float, float, float]] = field(default_factory=list)
    vel: list[tuple[float, float, float]] = field(default_factory=list)
    link_quality: list[float] = field(default_factory=list)
    setpoint_rate: list[float] = field(default_factory=list)
    """The agent's reported setpoint rates (the states that carry one), Hz."""
    modes: list[tuple[float, str]] = field(default_factory=list)
    """(time_s, mode) at every change of mode."""
    health: list[tuple[float, str]] = field(default_factory=list)
    """(time_s, health) at every change of health."""
    latest: wire.VehicleState | None = None


@dataclass
class _Rho:
    time_s: list[float] = field(default_factory=list)
    plan_id: list[int] = field(default_factory=list)
    spacing_m: list[float] = field(default_factory=list)
    latest: wire.LeaderReference | None = None


class Telemetry:
    """Every state (and the leader's rho) received, per vehicle, with receive times.

    ``vehicle_ids``: the mission's ids, leader first then the followers in topology order
    (row i of the record is ``vehicle_ids[i]``)."""

    def __init__(self, vehicle_ids: Sequence[int]) -> None:
        self.ids = tuple(int(v) for v in vehicle_ids)
        self.row = {v: i for i, v in enumerate(self.ids)}
        self._s: dict[int, _Stream] = {v: _Stream() for v in self.ids}
        self._rho = _Rho()
        self.unknown = 0
        """States from vehicle ids that are not in the mission (ignored)."""

    @property
    def leader_id(self) -> int:
        return self.ids[0]

    def add_state(self, msg: wire.VehicleState, rx_s: float) -> None:
        """A state as received at ``rx_s`` (the receiver's clock, s)."""
        s = self._s.get(msg.vehicle_id)
        if s is None:
            self.unknown += 1
            return
        s.rx.append(rx_s)
        s.msgs.append(msg)
        s.time_s.append(msg.time_s)
        s.seq.append(msg.seq)
        s.pos.append(msg.position_enu_m)
        s.vel.append(msg.velocity_enu_m_s)
        s.link_quality.append(msg.link_quality)
        if msg.setpoint_rate_hz is not None:
            s.setpoint_rate.append(msg.setpoint_rate_hz)
        if not s.modes or s.modes[-1][1] != msg.mode:
            s.modes.append((msg.time_s, msg.mode))
        if not s.health or s.health[-1][1] != msg.health:
            s.health.append((msg.time_s, msg.health))
        if s.latest is None or (msg.time_s, msg.seq) > (s.latest.time_s, s.latest.seq):
            s.latest = msg

    def add_rho(self, msg: wire.LeaderReference) -> None:
        """The leader's own rho (followers' estimates are not recorded)."""
        if msg.vehicle_id != self.leader_id or msg.source != "leader":
            return
        r = self._rho
        if r.latest is not None and (msg.time_s, msg.seq) <= (r.latest.time_s, r.latest.seq):
            return
        r.time_s.append(msg.time_s)
        r.plan_id.append(msg.plan_id)
        r.spacing_m.append(msg.spacing_m)
        r.latest = msg

    def latest(self, vehicle_id: int) -> wire.VehicleState | None:
        return self._s[vehicle_id].latest

    @property
    def leader_rho(self) -> wire.LeaderReference | None:
        return self._rho.latest

    def received(self, vehicle_id: int) -> int:
        return len(self._s[vehicle_id].rx)

    def last_rx(self, vehicle_id: int) -> float | None:
        rx = self._s[vehicle_id].rx
        return rx[-1] if rx else None

    def state_rows(self, t0: float) -> list[list[object]]:
        """Every state received, in arrival order per vehicle, as rows of
        :data:`gcs.record.STATE_COLUMNS`."""
        rows: list[list[object]] = []
        for v in self.ids:
            s = self._s[v]
            for rx, m in zip(s.rx, s.msgs, strict=True):
                rows.append([rx, m.time_s - t0, self.row[v], v, m.time_s, m.seq,
                             *m.position_enu_m, *m.velocity_enu_m_s, m.mode, m.armed,
                             m.health, m.link_quality,
                             "" if m.setpoint_rate_hz is None else m.setpoint_rate_hz,
                             1e3 * (rx - m.time_s)])
        rows.sort(key=lambda r: float(r[0]))  # type: ignore[arg-type]
        return rows

    # ------------------------------------------------------------------ figures

    def latencies_ms(self, vehicle_id: int | None = None) -> list[float]:
        """Receive time - the state's own stamp, ms, of every state (one vehicle's or all)."""
        ids = self.ids if vehicle_id is None else (vehicle_id,)
        out: list[float] = []
        for v in ids:
            s = self._s[v]
            out += [1e3 * (a - b) for a, b in zip(s.rx, s.time_s, strict=True)]
        return out

    def state_latency_ms(self) -> dict[str, float | int | None]:
        """{median, p99, max, samples} of the state latency over every vehicle."""
        return percentile_stats(self.latencies_ms())

    def link_stats(self) -> dict[str, dict[str, object]]:
        """Per vehicle (mission id as text): what arrived and how (README record keys)."""
        out: dict[str, dict[str, object]] = {}
        for v in self.ids:
            s = self._s[v]
            n = len(s.rx)
            entry: dict[str, object] = {"row": self.row[v], "states_received": n}
            if n:
                seq = np.unique(np.asarray(s.seq, dtype=np.int64))
                expected = int(seq[-1] - seq[0] + 1)
                rx = np.asarray(s.rx)
                span = float(rx[-1] - rx[0])
                windows = np.floor(rx - rx[0]).astype(np.int64)
                full = int(math.floor(span))  # complete 1-s windows
                counts = np.bincount(windows, minlength=full + 1)[:full] if full else \
                    np.zeros(0, dtype=np.int64)
                lq = np.asarray(s.link_quality)
                entry.update({
                    "first_s": float(s.time_s[0]), "last_s": float(s.time_s[-1]),
                    "seq_lost": expected - int(seq.size),
                    "loss_ratio": (expected - int(seq.size)) / expected,
                    "state_rate_hz": {"mean": (n - 1) / span if span > 0 else None,
                                      "min": int(counts.min()) if counts.size else None},
                    "max_gap_s": float(np.diff(rx).max()) if n > 1 else None,
                    "latency_ms": percentile_stats(self.latencies_ms(v)),
                    "autopilot_link_quality": {"min": float(lq.min()), "mean": float(lq.mean())},
                    "setpoint_rate_hz": ({"min": float(min(s.setpoint_rate)),
                                          "mean": float(np.mean(s.setpoint_rate)),
                                          "states": len(s.setpoint_rate)}
                                         if s.setpoint_rate else None),
                    "modes": [{"t": t, "mode": m} for t, m in s.modes],
                    "health": [{"t": t, "health": h} for t, h in s.health],
                })
            out[str(v)] = entry
        return out

    def setpoint_rate_min_hz(self) -> float | None:
        """The lowest setpoint rate any agent reported while streaming (each state carries
        its agent's count over the last second), Hz; None if none streamed."""
        rates = [min(s.setpoint_rate) for s in self._s.values() if s.setpoint_rate]
        return float(min(rates)) if rates else None

    # ------------------------------------------------------------------ arrays

    def _sorted(self, v: int) -> tuple[FloatArray, FloatArray]:
        """(times (K,), [pos, vel] (K, 6)) of vehicle v by state time, duplicates dropped."""
        s = self._s[v]
        t = np.asarray(s.time_s, dtype=np.float64)
        y = np.hstack([np.asarray(s.pos, dtype=np.float64).reshape(-1, 3),
                       np.asarray(s.vel, dtype=np.float64).reshape(-1, 3)])
        order = np.argsort(t, kind="stable")
        t, y = t[order], y[order]
        keep = np.concatenate(([True], np.diff(t) > 0)) if t.size else np.zeros(0, bool)
        return t[keep], y[keep]

    def grid(self, t0: float) -> tuple[FloatArray, FloatArray]:
        """(t (T,), y (T, M, 6)): mission time of the leader's states (>= 0) and every
        vehicle's [position, velocity] there (module docstring; NaN where not heard)."""
        tl, yl = self._sorted(self.leader_id)
        keep = tl >= t0
        tl, yl = tl[keep], yl[keep]
        y = np.full((tl.size, len(self.ids), 6), np.nan)
        y[:, 0] = yl
        for i, v in enumerate(self.ids[1:], start=1):
            tf, yf = self._sorted(v)
            if tf.size < 2:
                continue
            k = np.searchsorted(tf, tl, side="right")  # tf[k-1] <= t < tf[k]
            ok = (k >= 1) & (k < tf.size)
            kk = np.clip(k, 1, tf.size - 1)
            a, b = tf[kk - 1], tf[kk]
            ok &= (b - a) <= MAX_GAP_S
            w = ((tl - a) / np.where(b > a, b - a, 1.0))[:, None]
            val = yf[kk - 1] * (1.0 - w) + yf[kk] * w
            exact = np.isin(tl, tf)
            y[ok, i] = val[ok]
            if exact.any():  # a sample at the very last stamp
                j = np.searchsorted(tf, tl[exact])
                y[np.flatnonzero(exact), i] = yf[j]
        return tl - t0, y

    def rho_at(self, t_abs: FloatArray) -> tuple[npt.NDArray[np.int64], FloatArray]:
        """(plan id, spacing in force) of the leader's rho at each instant (the latest rho
        at or before it; the first one before the first)."""
        r = self._rho
        if not r.time_s:
            return np.full(t_abs.size, -1, dtype=np.int64), np.full(t_abs.size, np.nan)
        ts = np.asarray(r.time_s)
        k = np.clip(np.searchsorted(ts, t_abs, side="right") - 1, 0, ts.size - 1)
        return np.asarray(r.plan_id, dtype=np.int64)[k], np.asarray(r.spacing_m)[k]


def _track(vel: FloatArray) -> FloatArray:
    """(..., 3) velocities -> (..., 3) [v_g, gamma, chi] (eq. 2 inverted)."""
    v = np.linalg.norm(vel, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        gamma = np.arcsin(np.clip(vel[..., 2] / np.where(v > 1e-9, v, 1.0), -1.0, 1.0))
    chi = np.arctan2(vel[..., 1], vel[..., 0])
    return np.stack([v, gamma, chi], axis=-1)


SpacingLookup = Callable[[int, float], float]
"""(plan id, leader progress along it m) -> the d_FR level the schedule asks for, m."""


def mission_log(tel: Telemetry, *, t0: float, mode: str, slots: FloatArray,
                scenes: Sequence[tuple[float, Scene]], plans: Sequence[PlanRecord],
                events: Sequence[ObstacleEvent], notes: Sequence[str], radii_refreshes: int,
                reached_t: float | None, spacing_level: SpacingLookup | None = None,
                ) -> MissionLog:
    """The offline :class:`MissionLog` of what was received (module docstring).

    ``scenes``: (mission time from which it is in force, scene), in order, the first at
    t <= 0; ``plans``: every plan published with ``active_t`` when the leader reported it;
    ``spacing_level``: the published schedule's level at a progress (None: d_target =
    d_ref)."""
    t, y = tel.grid(t0)
    T, M = t.shape[0], len(tel.ids)
    n = M - 1
    pos, vel = y[..., :3], y[..., 3:]
    x = np.concatenate([pos, _track(vel)], axis=-1)
    heard: npt.NDArray[np.bool_] = np.asarray(~np.isnan(pos).any(axis=-1), dtype=bool)
    plan_id, d_ref = tel.rho_at(t + t0)

    # clearance against the obstacles in force at each instant (the ground included)
    clear = np.full((T, M), np.inf)
    starts = np.array([s for s, _ in scenes] + [math.inf])
    for k, (_, sc) in enumerate(scenes):
        idx = np.flatnonzero((t >= starts[k]) & (t < starts[k + 1]))
        if k == 0:
            idx = np.flatnonzero(t < starts[1])
        if idx.size == 0:
            continue
        p = pos[idx].reshape(-1, 3)
        ok = heard[idx].reshape(-1)
        c = np.full(p.shape[0], np.inf)
        if ok.any():
            c[ok] = np.minimum(point_clearance(p[ok], sc.obstacles), p[ok, 2])
        clear[idx] = c.reshape(idx.size, M)

    # separation of the vehicles heard; spacing error in the leader's frame at d_ref
    dist = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)
    dist[~(heard[:, :, None] & heard[:, None, :])] = np.inf
    iu = np.triu_indices(M, 1)
    sep = dist[:, iu[0], iu[1]].min(axis=1) if M > 1 else np.full(T, np.inf)
    err = np.full((T, n), np.nan)
    spacing = np.full((T, n), np.nan)
    for k in range(T):
        R = leader_frame(x[k, 0])
        rel = pos[k, 1:] - pos[k, 0]
        err[k] = np.linalg.norm(rel - d_ref[k] * (slots @ R.T), axis=1)
        spacing[k] = np.linalg.norm(rel, axis=1)

    # d_target: the schedule's level at the leader's progress along the plan it reports
    d_target = d_ref.copy()
    if spacing_level is not None:
        paths = {p.plan_id: guidance.Polyline.of(p.path) for p in plans}
        s_prev: dict[int, float] = {}
        for k in range(T):
            pid = int(plan_id[k])
            poly = paths.get(pid)
            if poly is None:
                continue
            s0 = s_prev.get(pid, 0.0)
            s = poly.project(pos[k, 0], s0, 500.0) if s0 else \
                poly.project(pos[k, 0], 0.0, poly.length)
            s_prev[pid] = s
            d_target[k] = spacing_level(pid, s)
    changes = [0.0] + [float(t[k]) for k in range(1, T) if d_target[k] != d_target[k - 1]]
    flight = FlightLog(
        mode=mode, t=t, x=x, vc=np.full((T, M, 3), np.nan), spacing_error=err,
        tracking_error=np.full((T, n), np.nan), spacing=spacing, d_target=d_target,
        d_ref=d_ref, slots=np.asarray(slots, dtype=np.float64), saturation={},
        spacing_changes=tuple(changes))
    return MissionLog(
        mode=mode, flight=flight, scene0=scenes[0][1], scene=scenes[-1][1],
        plans=tuple(plans), events=tuple(events), plan_id=plan_id, clearance=clear,
        separation=sep, reached_t=reached_t, radii_refreshes=radii_refreshes,
        notes=tuple(notes))


def spacing_error_stats(log: MissionLog, join_up_s: float) -> dict[str, float | None]:
    """RMS and max of the spacing error over t >= ``join_up_s`` and the followers heard
    (the offline report's keys, NaN samples of vehicles not heard left out)."""
    f = log.flight
    e = f.spacing_error[f.t >= join_up_s]
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"spacing_error_rms_m": None, "spacing_error_max_m": None}
    return {"spacing_error_rms_m": float(np.sqrt(np.mean(e**2))),
            "spacing_error_max_m": float(e.max())}


__all__ = [
    "MAX_GAP_S",
    "SpacingLookup",
    "Telemetry",
    "mission_log",
    "percentile_stats",
    "spacing_error_stats",
]
