"""Multicopter dynamics for the copter personalities, vectorised over vehicles.

Pure numpy: no clocks, no I/O, no global state. The track model of
:mod:`sim_vehicle.dynamics` cannot hover (its course is undefined at v_g = 0 and it has
no yaw apart from the course), so multicopters get this small model of what a
multicopter's velocity controller does: first-order tracking of a commanded velocity
with acceleration feed-forward, within the speed and acceleration limits of the
autopilot's position controller, and a yaw that is independent of the course.

State of vehicle i, one row of an ``(N, 7)`` float array ``x``::

    x[i] = [r_e, r_n, r_u, v_e, v_n, v_u, psi]

- ``r`` position in G (East-North-Up, metres), ``v`` velocity in G (m/s);
- ``psi`` yaw (heading of the nose) as MAVLink has it: rad from north, clockwise,
  kept in (-pi, pi].

Command of vehicle i, one row of an ``(N, 7)`` array
``u = [v^c_e, v^c_n, v^c_u, a^ff_e, a^ff_n, a^ff_u, psi^c]`` (the autopilot's velocity
target, its acceleration feed-forward and the yaw target).

Equations (per vehicle; h = horizontal components e, n)::

    r_dot   = v
    v^c_h  <- v^c_h min(1, V_xy / |v^c_h|)             horizontal speed limit
    v^c_u  <- clip(v^c_u, -V_dn, V_up)                  climb / sink limits
    a_h     = (v^c_h - v_h) / tau_xy + a^ff_h            first order + feed-forward
    a_u     = (v^c_u - v_u) / tau_z + a^ff_u
    v_dot_h = a_h min(1, A_xy / |a_h|)                   acceleration (tilt) limits
    v_dot_h <- v_dot_h - max(0, v_dot_h . e_v) e_v       at |v_h| >= V_xy, e_v = v_h / |v_h|
    v_dot_u = clip(a_u, -A_z, A_z)
    psi_dot = clip(wrap(psi^c - psi) / tau_yaw, +-Psi_rate)

so a step of the velocity command is followed as ``1 - exp(-t / tau)`` once the
acceleration is below its limit, and a vehicle commanded to zero velocity hovers. V_xy is
also the top speed: a feed-forward can shape the approach to it but not push past it (a
target at V_xy plus a feed-forward along it once flew 18-24 m/s on a 12 m/s copter).
Integrated with classic RK4, the command held over the step (ZOH).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

STATE_DIM = 7
COMMAND_DIM = 7
G_M_S2 = 9.80665
"""Standard gravity, m/s^2 (for the tilt reported as attitude)."""


def wrap_pi(a: FloatArray) -> FloatArray:
    """Angles (rad) wrapped to (-pi, pi]."""
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2.0 * np.pi)
    return np.asarray(np.where(w <= -np.pi, w + 2.0 * np.pi, w), dtype=np.float64)


@dataclass(frozen=True, kw_only=True)
class CopterParams:
    """The simulated multicopter of one vehicle: velocity-loop time constants and limits."""

    tau_xy_s: float = 0.5
    """Horizontal velocity time constant tau_xy, s (1 / the loop bandwidth)."""
    tau_z_s: float = 0.5
    """Vertical velocity time constant tau_z, s."""
    v_xy_max_m_s: float = 12.0
    """Largest horizontal speed V_xy, m/s."""
    v_up_max_m_s: float = 2.5
    """Largest climb rate V_up, m/s."""
    v_down_max_m_s: float = 1.5
    """Largest sink rate V_dn, m/s."""
    a_xy_max_m_s2: float = 2.5
    """Largest horizontal acceleration A_xy, m/s^2."""
    a_z_max_m_s2: float = 2.5
    """Largest vertical acceleration A_z, m/s^2."""
    tau_yaw_s: float = 0.3
    """Yaw time constant, s."""
    yaw_rate_max_rad_s: float = math.radians(90.0)
    """Largest yaw rate, rad/s."""
    pos_gain_per_s: float = 1.0
    """Position loop P gain of position setpoints and position hold, (m/s) / m."""

    def __post_init__(self) -> None:
        values = [getattr(self, f) for f in self.__dataclass_fields__]
        if not all(isinstance(v, int | float) and math.isfinite(v) and v > 0 for v in values):
            raise ValueError(f"copter parameters must be finite and > 0: {self}")


@dataclass(frozen=True)
class CopterFleet:
    """Per-vehicle copter parameters as arrays, for vectorised stepping."""

    tau: FloatArray
    """(N, 3) velocity time constants [tau_xy, tau_xy, tau_z], s."""
    v_xy_max: FloatArray
    v_up_max: FloatArray
    v_down_max: FloatArray
    a_xy_max: FloatArray
    a_z_max: FloatArray
    tau_yaw: FloatArray
    yaw_rate_max: FloatArray

    @classmethod
    def of(cls, params: Sequence[CopterParams]) -> CopterFleet:
        """Stack the parameters of several copters (vehicle order is kept)."""
        if len(params) == 0:
            raise ValueError("a fleet needs at least one vehicle")

        def col(name: str) -> FloatArray:
            return np.array([getattr(p, name) for p in params], dtype=np.float64)

        return cls(
            tau=np.array([[p.tau_xy_s, p.tau_xy_s, p.tau_z_s] for p in params]),
            v_xy_max=col("v_xy_max_m_s"), v_up_max=col("v_up_max_m_s"),
            v_down_max=col("v_down_max_m_s"), a_xy_max=col("a_xy_max_m_s2"),
            a_z_max=col("a_z_max_m_s2"), tau_yaw=col("tau_yaw_s"),
            yaw_rate_max=col("yaw_rate_max_rad_s"))

    @property
    def size(self) -> int:
        return int(self.tau.shape[0])


def _scale_to(vec: FloatArray, limit: FloatArray) -> FloatArray:
    """Rows of ``vec`` (N, 2) scaled down to norm <= ``limit`` (N,)."""
    norm = np.hypot(vec[:, 0], vec[:, 1])
    scale = np.where(norm > limit, limit / np.maximum(norm, 1e-12), 1.0)
    return vec * scale[:, None]


def clip_command(u: FloatArray, fleet: CopterFleet) -> FloatArray:
    """The velocity target within the speed limits; feed-forward and yaw unchanged."""
    out = u.copy()
    out[:, 0:2] = _scale_to(u[:, 0:2], fleet.v_xy_max)
    out[:, 2] = np.clip(u[:, 2], -fleet.v_down_max, fleet.v_up_max)
    return out


def acceleration(x: FloatArray, u: FloatArray, fleet: CopterFleet) -> FloatArray:
    """v_dot (N, 3) for clipped commands: first order + feed-forward within A_xy, A_z."""
    a = (u[:, 0:3] - x[:, 3:6]) / fleet.tau + u[:, 3:6]
    out = np.empty_like(a)
    out[:, 0:2] = _scale_to(a[:, 0:2], fleet.a_xy_max)
    out[:, 2] = np.clip(a[:, 2], -fleet.a_z_max, fleet.a_z_max)
    vh = x[:, 3:5]
    speed = np.linalg.norm(vh, axis=1)
    at_top = speed >= fleet.v_xy_max
    if at_top.any():  # the top speed: no acceleration along the velocity beyond it
        e = vh[at_top] / speed[at_top, None]
        along = np.maximum(np.einsum("ij,ij->i", out[at_top, 0:2], e), 0.0)
        out[at_top, 0:2] -= along[:, None] * e
    return out


def yaw_rate(x: FloatArray, u: FloatArray, fleet: CopterFleet) -> FloatArray:
    """psi_dot (N,): first order towards psi^c, shortest way, within the yaw-rate limit."""
    return np.asarray(np.clip(wrap_pi(u[:, 6] - x[:, 6]) / fleet.tau_yaw,
                              -fleet.yaw_rate_max, fleet.yaw_rate_max), dtype=np.float64)


def derivative(x: FloatArray, u: FloatArray, fleet: CopterFleet) -> FloatArray:
    """State derivative (N, 7) for clipped commands (the equations of the module doc)."""
    dx = np.empty_like(x)
    dx[:, 0:3] = x[:, 3:6]
    dx[:, 3:6] = acceleration(x, u, fleet)
    dx[:, 6] = yaw_rate(x, u, fleet)
    return dx


def validate(x: FloatArray, u: FloatArray, fleet: CopterFleet) -> None:
    """Shapes and finiteness of a step's inputs (a ValueError names the vehicles)."""
    n = fleet.size
    if x.shape != (n, STATE_DIM) or u.shape != (n, COMMAND_DIM):
        raise ValueError(f"expected state ({n}, {STATE_DIM}) and command ({n}, "
                         f"{COMMAND_DIM}), got {x.shape} and {u.shape}")
    bad = ~(np.isfinite(x).all(axis=1) & np.isfinite(u).all(axis=1))
    if bad.any():
        raise ValueError(f"non-finite state or command for vehicles {np.flatnonzero(bad)}")


def step(x: FloatArray, u: FloatArray, fleet: CopterFleet, dt: float) -> FloatArray:
    """Advance all copters by ``dt`` seconds with classic RK4, commands held (ZOH).

    Deterministic; returns a new state with the yaw wrapped to (-pi, pi]."""
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be finite and > 0, got {dt}")
    validate(x, u, fleet)
    uc = clip_command(u, fleet)
    k1 = derivative(x, uc, fleet)
    k2 = derivative(x + 0.5 * dt * k1, uc, fleet)
    k3 = derivative(x + 0.5 * dt * k2, uc, fleet)
    k4 = derivative(x + dt * k3, uc, fleet)
    out = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    out[:, 6] = wrap_pi(out[:, 6])
    return out


def track_state(x: FloatArray, chi_prev: FloatArray) -> FloatArray:
    """(N, 6) track rows [e, n, u, v_g, gamma, chi] of copter states (for telemetry and
    the shared autopilot code): v_g = |v|, gamma = atan2(v_u, |v_h|), chi = atan2(v_n,
    v_e); with no horizontal motion (|v_h| < 1 mm/s) the course is ``chi_prev``."""
    v = x[:, 3:6]
    vh = np.hypot(v[:, 0], v[:, 1])
    out = np.empty((x.shape[0], 6))
    out[:, 0:3] = x[:, 0:3]
    out[:, 3] = np.sqrt(vh * vh + v[:, 2] * v[:, 2])
    out[:, 4] = np.arctan2(v[:, 2], vh)
    out[:, 5] = np.where(vh >= 1e-3, np.arctan2(v[:, 1], v[:, 0]), chi_prev)
    return out


def attitude(x: FloatArray, u: FloatArray, fleet: CopterFleet) -> FloatArray:
    """(N, 5) [roll, pitch, yaw, pitch_rate, yaw_rate] (rad, rad/s; MAVLink conventions):
    the tilt of the thrust vector that produces the acceleration, ``f = a + g e_up``,
    resolved in the yaw frame (forward a_f = a_n cos psi + a_e sin psi, right
    a_r = -a_n sin psi + a_e cos psi): pitch = -atan(a_f / f_u), roll = atan(a_r / f_u)."""
    uc = clip_command(u, fleet)
    a = acceleration(x, uc, fleet)
    psi = x[:, 6]
    c, s = np.cos(psi), np.sin(psi)
    a_f = a[:, 1] * c + a[:, 0] * s
    a_r = -a[:, 1] * s + a[:, 0] * c
    f_u = np.maximum(a[:, 2] + G_M_S2, 0.1)
    out = np.zeros((x.shape[0], 5))
    out[:, 0] = np.arctan2(a_r, f_u)
    out[:, 1] = -np.arctan2(a_f, f_u)
    out[:, 2] = psi
    out[:, 4] = yaw_rate(x, uc, fleet)
    return out
