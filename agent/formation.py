"""Formation geometry, SPEC §4: shapes in O_r, smoothed spacing d_FR, offsets delta
with their first and second derivatives. Pure numpy.

The *leader reference* rho is what a follower needs of the leader: a flat float
vector of length :data:`REF_DIM` (batched as (M, REF_DIM))::

    rho = [r (3), v (3), a (3), j (3), d, d_dot, d_ddot]

- ``r, v, a, j``: the leader's position, velocity, acceleration and jerk in G (ENU, m,
  m/s, m/s^2, m/s^3);
- ``d, d_dot, d_ddot``: the formation reference spacing d_FR (m) in force and its
  derivatives (smoothed, see :class:`SpacingProfile`).

Follower i's offset from the leader is ``delta_i = d R(leader) s_i`` with ``s_i`` its unit
slot in O_r (forward, right, down) and ``R`` the frame of :mod:`agent.frames`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from agent.frames import angles_from_kinematics, frame_jet, rotate

FloatArray = npt.NDArray[np.float64]

REF_DIM = 15
R_, V_, A_, J_ = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
D_, DD_, DDD_ = 12, 13, 14

SHAPES = ("diamond", "square", "wedge", "line")
"""Shape presets; ``custom`` offsets are given explicitly."""


class FormationError(ValueError):
    """A formation configuration that cannot be flown."""


def make_reference(
    r: FloatArray, v: FloatArray, a: FloatArray, j: FloatArray, spacing: Sequence[float]
) -> FloatArray:
    """Pack one leader reference rho (REF_DIM,) from its parts."""
    rho = np.empty(REF_DIM)
    rho[R_], rho[V_], rho[A_], rho[J_] = r, v, a, j
    rho[D_], rho[DD_], rho[DDD_] = spacing
    return rho


def shape_offsets(shape: str, n: int) -> FloatArray:
    """Unit slots (n, 3) in O_r (forward, right, down) for a preset shape.

    - ``diamond`` (the paper's default; n = 4): the leader in the middle of a horizontal
      diamond, followers on the left, in front, on the right and behind;
    - ``square`` (n = 4): followers at the corners of a square centred on the leader,
      sides along and across the flight direction;
    - ``wedge`` (any n): a V behind the leader, pairs right/left at 45 degrees, pair k
      at k times the spacing;
    - ``line`` (any n): line abreast, pairs right/left, pair k at k times the spacing.

    The nearest slot is at one spacing unit from the leader.
    """
    if n < 1:
        raise FormationError("a formation needs at least one follower")
    if shape == "diamond":
        _need_four(shape, n)
        return np.array([[0, -1, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0]], dtype=np.float64)
    if shape == "square":
        _need_four(shape, n)
        h = math.sqrt(0.5)
        return np.array([[-h, -h, 0], [h, h, 0], [-h, h, 0], [h, -h, 0]], dtype=np.float64)
    if shape in ("wedge", "line"):
        k = np.arange(n) // 2 + 1.0
        side = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
        out = np.zeros((n, 3))
        if shape == "wedge":
            h = math.sqrt(0.5)
            out[:, 0] = -h * k
            out[:, 1] = h * k * side
        else:
            out[:, 1] = k * side
        return out
    raise FormationError(f"unknown shape {shape!r}; presets are {', '.join(SHAPES)} or custom")


def _need_four(shape: str, n: int) -> None:
    if n != 4:
        raise FormationError(
            f"shape {shape!r} has 4 slots but the swarm has {n} followers; "
            "use 'wedge', 'line' or custom offsets"
        )


def custom_offsets(offsets: Any, n: int) -> FloatArray:
    """Validate custom slots (n, 3) in O_r, in units of the spacing d_FR."""
    try:
        arr = np.array(offsets, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise FormationError(f"custom offsets must be numeric: {exc}") from None
    if arr.shape != (n, 3):
        raise FormationError(f"custom offsets must have shape ({n}, 3), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise FormationError("custom offsets must be finite")
    norms = np.linalg.norm(arr, axis=1)
    if (norms < 1e-6).any():
        raise FormationError("a custom slot may not sit on the leader (zero offset)")
    diff = np.linalg.norm(arr[:, None, :] - arr[None, :, :], axis=-1) + np.eye(n)
    if (diff < 1e-6).any():
        raise FormationError("two followers share a custom slot")
    return arr


class OffsetJet(NamedTuple):
    """delta, delta_dot, delta_ddot in G, each (M, 3)."""

    delta: FloatArray
    delta_dot: FloatArray
    delta_ddot: FloatArray


def offsets_jet(rho: FloatArray, slots: FloatArray) -> OffsetJet:
    """Offsets delta_i = d R s_i and their derivatives, computed (not assumed zero)::

    delta_dot  = d' R s + d R' s
    delta_ddot = d'' R s + 2 d' R' s + d R'' s

    ``rho`` is (REF_DIM,) for one leader reference shared by all followers, or
    (M, REF_DIM) with one (estimated) reference per follower; ``slots`` is (M, 3).
    """
    if rho.ndim == 1:  # one frame for everybody: compute it once
        ref = rho[None, :]
        frame = frame_jet(angles_from_kinematics(ref[:, V_], ref[:, A_], ref[:, J_]))
        Rs, Rds, Rdds = slots @ frame.R[0].T, slots @ frame.R_dot[0].T, slots @ frame.R_ddot[0].T
    else:
        ref = rho
        frame = frame_jet(angles_from_kinematics(ref[:, V_], ref[:, A_], ref[:, J_]))
        Rs = rotate(frame.R, slots)
        Rds = rotate(frame.R_dot, slots)
        Rdds = rotate(frame.R_ddot, slots)
    d, dd, ddd = ref[:, D_, None], ref[:, DD_, None], ref[:, DDD_, None]
    return OffsetJet(d * Rs, dd * Rs + d * Rds, ddd * Rs + 2.0 * dd * Rds + d * Rdds)


@dataclass(frozen=True, kw_only=True)
class SpacingLimits:
    """Bounds on the reference spacing d_FR and on how fast it may change."""

    d_min_m: float = 25.0
    """Smallest spacing (r_safe / 2 with r_safe = 50 m), m."""
    d_max_m: float = 100.0
    """Largest spacing (R'_safe / 2 with R'_safe = 200 m), m."""
    rate_max_m_s: float = 20.0
    """Largest |d_dot| of a change from rest, m/s."""
    accel_max_m_s2: float = 8.0
    """Largest |d_ddot| of a change from rest, m/s^2."""
    min_duration_s: float = 1.0
    """Shortest spacing change, s."""

    def __post_init__(self) -> None:
        vals = (self.d_min_m, self.d_max_m, self.rate_max_m_s, self.accel_max_m_s2)
        if not all(math.isfinite(v) and v > 0 for v in (*vals, self.min_duration_s)):
            raise FormationError(f"spacing limits must be finite and > 0: {self}")
        if self.d_min_m > self.d_max_m:
            raise FormationError("spacing limits need d_min <= d_max")


@dataclass(frozen=True)
class SpacingProfile:
    """A smoothed spacing change: a quintic from (d0, d0', d0'') at t0 to (d1, 0, 0) at t0+T.

    Position, rate and acceleration stay continuous through a retarget, and for a change
    from rest ``|d'| <= rate_max`` and ``|d''| <= accel_max``: a minimum-jerk step of size
    D over T peaks at 1.875 D/T in rate and 5.774 D/T^2 in acceleration.
    """

    t0: float
    duration: float
    target: float
    coeffs: tuple[float, float, float, float, float, float]

    @classmethod
    def constant(cls, d: float, t0: float = 0.0) -> SpacingProfile:
        return cls(t0, 0.0, d, (d, 0.0, 0.0, 0.0, 0.0, 0.0))

    def evaluate(self, t: float) -> tuple[float, float, float]:
        """(d, d_dot, d_ddot) at time t."""
        if not math.isfinite(t):
            raise FormationError(f"spacing profile evaluated at a non-finite time {t}")
        tau = t - self.t0
        if tau >= self.duration:
            return (self.target, 0.0, 0.0)
        tau = max(tau, 0.0)
        c0, c1, c2, c3, c4, c5 = self.coeffs
        d = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        dd = c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5)))
        ddd = 2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5))
        return (d, dd, ddd)

    def retarget(self, t: float, target: float, limits: SpacingLimits) -> SpacingProfile:
        """A new profile from the state at ``t`` to ``target`` (clipped to the limits)."""
        if not math.isfinite(target):
            raise FormationError(f"spacing target must be finite, got {target}")
        d1 = min(max(target, limits.d_min_m), limits.d_max_m)
        d0, v0, a0 = self.evaluate(t)
        delta = d1 - d0
        if abs(delta) < 1e-9 and abs(v0) < 1e-9 and abs(a0) < 1e-9:
            return SpacingProfile.constant(d1, t)
        T = max(
            limits.min_duration_s,
            1.875 * abs(delta) / limits.rate_max_m_s + 2.0 * abs(v0) / limits.accel_max_m_s2,
            math.sqrt(5.774 * abs(delta) / limits.accel_max_m_s2),
        )
        # Quintic with p(0)=d0, p'(0)=v0, p''(0)=a0, p(T)=d1, p'(T)=p''(T)=0.
        c3 = (20 * delta - 12 * v0 * T - 3 * a0 * T**2) / (2 * T**3)
        c4 = (-30 * delta + 16 * v0 * T + 3 * a0 * T**2) / (2 * T**4)
        c5 = (12 * delta - 6 * v0 * T - a0 * T**2) / (2 * T**5)
        return SpacingProfile(t, T, d1, (d0, v0, a0 / 2, c3, c4, c5))
