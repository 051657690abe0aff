"""The leader's path-following guidance (SPEC §4, not detailed in the paper). Pure numpy.

Carrot chasing on a 3D polyline, smoothed so that a formation can follow:

1. The leader's progress s along the path is the arc length of its projection on the
   path, searched only forward of the previous progress (it never runs backwards through
   a corner); past the end the last segment runs on.
2. The carrot is the point a lookahead distance further along; the raw command flies at
   the cruise speed towards it::

       chi_t   = atan2(c_y - r_y, c_x - r_x)
       gamma_t = atan2(c_z - r_z, |c_xy - r_xy|)

3. The command [v_g^c, gamma^c, chi^c] follows the raw one through a critically damped
   second-order filter per channel with rate and acceleration limits::

       y'' = clip(w^2 (y_t - y) - 2 w y', +-acc_max),  |y'| <= rate_max

   so the commands are continuous with continuous, bounded rates: at a corner the
   course rate ramps up instead of jumping, and followers whose offsets rotate with the
   leader are asked for bounded accelerations (delta'' ~ d (chi'' + chi'^2)).
   A new path (a replan) starts from the filter's state, so a switch has no jump either.

The command rate y' is returned too: the leader agent uses it to compute its jerk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import numpy.typing as npt

from sim_vehicle.dynamics import wrap_angle

FloatArray = npt.NDArray[np.float64]


class PathError(ValueError):
    """A path the leader cannot follow."""


@dataclass(frozen=True, kw_only=True)
class GuidanceParams:
    """Leader guidance settings (defaults for the paper's 100 m/s UAVs)."""

    cruise_speed_m_s: float = 100.0
    """Commanded ground speed, m/s (the paper's UAV0 flies at 100 m/s)."""
    lookahead_m: float = 250.0
    """Carrot distance ahead of the leader's projection on the path, m."""
    bandwidth_rad_s: float = 1.5
    """Natural frequency w of the command filter, rad/s."""
    speed_accel_max_m_s2: float = 5.0
    """Largest |v_g^c'|, m/s^2."""
    speed_jerk_max_m_s3: float = 5.0
    """Largest |v_g^c''|, m/s^3."""
    gamma_max_rad: float = math.radians(20.0)
    """Largest |gamma^c| the guidance asks for, rad."""
    gamma_rate_max_rad_s: float = 0.1
    """Largest |gamma^c'|, rad/s."""
    gamma_accel_max_rad_s2: float = 0.1
    """Largest |gamma^c''|, rad/s^2."""
    turn_rate_max_rad_s: float = 0.15
    """Largest |chi^c'|, rad/s (a 667 m radius at 100 m/s)."""
    turn_accel_max_rad_s2: float = 0.15
    """Largest |chi^c''|, rad/s^2."""

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise PathError(f"{name} must be finite and > 0, got {value}")
        if self.gamma_max_rad >= math.pi / 2:
            raise PathError("gamma_max must be below 90 degrees")

    @cached_property
    def rate_max(self) -> FloatArray:
        return np.array(
            [self.speed_accel_max_m_s2, self.gamma_rate_max_rad_s, self.turn_rate_max_rad_s]
        )

    @cached_property
    def accel_max(self) -> FloatArray:
        return np.array(
            [self.speed_jerk_max_m_s3, self.gamma_accel_max_rad_s2, self.turn_accel_max_rad_s2]
        )


@dataclass(frozen=True)
class Polyline:
    """A validated 3D polyline in G (ENU, m) with its arc-length table."""

    points: FloatArray
    """(P, 3) vertices, P >= 2, no zero-length segment."""
    cum: FloatArray
    """(P,) arc length at each vertex, m."""
    dirs: FloatArray
    """(P-1, 3) unit direction of each segment."""

    @classmethod
    def of(cls, points: object) -> Polyline:
        try:
            pts = np.array(points, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise PathError(f"path points must be numeric: {exc}") from None
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
            raise PathError(f"a path needs at least two 3D points, got shape {pts.shape}")
        if not np.isfinite(pts).all():
            raise PathError("path points must be finite")
        seg = np.diff(pts, axis=0)
        lengths = np.linalg.norm(seg, axis=1)
        if (lengths < 1e-6).any():
            raise PathError(f"zero-length segment(s) at {np.flatnonzero(lengths < 1e-6).tolist()}")
        cum = np.concatenate(([0.0], np.cumsum(lengths)))
        return cls(pts, cum, seg / lengths[:, None])

    @property
    def length(self) -> float:
        return float(self.cum[-1])

    def point_at(self, s: float) -> FloatArray:
        """The point at arc length s (past the end: on the last segment's extension)."""
        i = int(np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.dirs) - 1))
        return np.asarray(self.points[i] + (s - self.cum[i]) * self.dirs[i], dtype=np.float64)

    def segment_at(self, s: float) -> int:
        """Index of the segment that holds arc length s."""
        i = int(np.searchsorted(self.cum, s, side="right") - 1)
        return min(max(i, 0), len(self.dirs) - 1)

    def project(self, r: FloatArray, s_from: float, window: float) -> float:
        """Arc length of the point nearest r among those in [s_from, s_from + window]."""
        a = self.points[:-1]
        t = np.einsum("ij,ij->i", r - a, self.dirs)
        seg_len = np.diff(self.cum)
        lo = np.clip(s_from - self.cum[:-1], 0.0, seg_len)
        hi = np.clip(s_from + window - self.cum[:-1], 0.0, seg_len)
        hi[-1] = max(s_from + window - self.cum[-2], 0.0)  # the last segment runs on
        t = np.clip(t, lo, hi)
        valid = hi > lo
        if not valid.any():
            return s_from
        dist = np.linalg.norm(a + t[:, None] * self.dirs - r, axis=1)
        dist[~valid] = np.inf
        i = int(np.argmin(dist))
        return float(max(self.cum[i] + t[i], s_from))


@dataclass(frozen=True)
class GuidanceState:
    """What the guidance remembers between steps."""

    path: Polyline
    progress_m: float
    """Leader's arc-length progress along ``path``, m (never decreases on one path)."""
    cmd: FloatArray
    """(3,) last command [v_g^c, gamma^c, chi^c]."""
    cmd_rate: FloatArray
    """(3,) its rate."""
    t: float
    """Time of the last command, s."""
    plan_id: int = 0
    """Id of the plan being flown."""


def start(
    path: Polyline, r: FloatArray, V: FloatArray, t: float, *, plan_id: int = 0
) -> GuidanceState:
    """Begin following ``path`` from position r and track state V = [v_g, gamma, chi]."""
    if not (np.isfinite(r).all() and np.isfinite(V).all() and math.isfinite(t)):
        raise PathError("guidance needs a finite position, state and time")
    return GuidanceState(
        path,
        path.project(r, 0.0, path.length),
        np.array(V, dtype=np.float64),
        np.zeros(3),
        t,
        plan_id=plan_id,
    )


def switch(state: GuidanceState, path: Polyline, r: FloatArray, plan_id: int) -> GuidanceState:
    """Fly a new path from now on; the command filter carries over, so nothing jumps."""
    if plan_id <= state.plan_id:
        raise PathError(f"plan id {plan_id} is not newer than the current {state.plan_id}")
    return replace(state, path=path, progress_m=path.project(r, 0.0, path.length), plan_id=plan_id)


def command(
    state: GuidanceState, r: FloatArray, t: float, params: GuidanceParams
) -> tuple[FloatArray, FloatArray, GuidanceState]:
    """The leader's command [v_g^c, gamma^c, chi^c], its rate, and the new state at time t."""
    if not (np.isfinite(r).all() and math.isfinite(t)):
        raise PathError("guidance needs a finite position and time")
    dt = t - state.t
    if dt < 0:
        raise PathError(f"time went backwards: {t} < {state.t}")
    s = state.path.project(r, state.progress_m, 2.0 * params.lookahead_m)
    carrot = state.path.point_at(s + params.lookahead_m)
    d = carrot - r
    gamma_t = min(
        max(math.atan2(d[2], math.hypot(d[0], d[1])), -params.gamma_max_rad), params.gamma_max_rad
    )
    target = np.array([params.cruise_speed_m_s, gamma_t, math.atan2(d[1], d[0])])
    y, yd = state.cmd, state.cmd_rate
    err = target - y
    err[2] = float(wrap_angle(err[2]))
    w = params.bandwidth_rad_s
    ydd = np.clip(w * w * err - 2.0 * w * yd, -params.accel_max, params.accel_max)
    yd_new = np.clip(yd + ydd * dt, -params.rate_max, params.rate_max)
    y_new = y + yd_new * dt
    if abs(y_new[1]) > params.gamma_max_rad:  # clamped: the command stops moving
        y_new[1] = math.copysign(params.gamma_max_rad, y_new[1])
        yd_new[1] = 0.0
    y_new[2] = float(wrap_angle(y_new[2]))
    return y_new, yd_new, replace(state, progress_m=s, cmd=y_new, cmd_rate=yd_new, t=t)


def finished(state: GuidanceState) -> bool:
    """True once the leader's progress reached the path's end."""
    return state.progress_m >= state.path.length - 1e-6
