"""Track-layer command conversion, SPEC §4 (paper eq. 17-21). Pure numpy, batched.

With V = [v_g, gamma, chi] and the ground-frame acceleration command U = u of law (13)::

    W = [[cg cc, -v sg cc, -v cg sc],
         [cg sc, -v sg sc,  v cg cc],
         [sg,     v cg,     0      ]]          v_dot = W V_dot,  |det W| = v^2 cos(gamma)

    V^c = V + C^-1 W^-1 U,   C = diag(c1, c2, c3)                  (21)

The columns of W are X, v dX/dgamma and v dX/dchi (see :mod:`agent.frames`): the first
two are orthonormal and the third is orthogonal to both with norm v cos(gamma), so::

    W^-1 U = [X . U,  (dX/dgamma . U) / v,  (-sc U_x + cc U_y) / (v cg)]

W is singular at v = 0 and |gamma| = 90 deg: the inverse uses v >= v_floor and
cos(gamma) >= cos(gamma_guard). V^c is then saturated to the airframe's limits: speed band,
|gamma^c| <= gamma_max, and a course step no larger than the turn-rate limit allows
(|c3 (chi^c - chi)| <= chi_rate_max), chi^c wrapped to (-pi, pi].

The airframe model is :class:`sim_vehicle.dynamics.Fleet`: the agent's internal model is the
same eq. (1)-(3) that the simulator flies (SPEC §3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from agent.frames import AngleJet, frame_jet
from sim_vehicle.dynamics import Fleet, w_inverse, wrap_angle

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, kw_only=True)
class SingularityGuard:
    """How close to W's singularities the inverse is allowed to go."""

    v_floor_m_s: float = 1.0
    """Speeds below this are treated as this in W^-1, m/s."""
    gamma_guard_rad: float = math.radians(85.0)
    """|gamma| above this is treated as this in W^-1, rad."""

    def __post_init__(self) -> None:
        if not (self.v_floor_m_s > 0 and 0 < self.gamma_guard_rad < math.pi / 2):
            raise ValueError(f"bad singularity guard {self}")


class TrackCommand(NamedTuple):
    """Saturated track-layer commands and which channels were saturated."""

    vc: FloatArray
    """(M, 3) [v_g^c (m/s), gamma^c (rad), chi^c (rad, (-pi, pi])]."""
    saturated: BoolArray
    """(M, 3) True where the channel [speed, gamma, course] hit a limit."""


def w_matrix(V: FloatArray) -> FloatArray:
    """W of eq. (18) for track states V (M, 3) -> (M, 3, 3)."""
    v, g, c = V[:, 0], V[:, 1], V[:, 2]
    cg, sg, cc, sc = np.cos(g), np.sin(g), np.cos(c), np.sin(c)
    W = np.empty((V.shape[0], 3, 3))
    W[:, 0] = np.stack((cg * cc, -v * sg * cc, -v * cg * sc), -1)
    W[:, 1] = np.stack((cg * sc, -v * sg * sc, v * cg * cc), -1)
    W[:, 2] = np.stack((sg, v * cg, np.zeros_like(v)), -1)
    return W


def w_inverse_apply(V: FloatArray, U: FloatArray, guard: SingularityGuard) -> FloatArray:
    """W^-1 U (closed form above) with the singularity guard; (M, 3), (M, 3) -> (M, 3)."""
    return w_inverse(V, U, v_floor_m_s=guard.v_floor_m_s, gamma_guard_rad=guard.gamma_guard_rad)


def hold_gain(fleet: Fleet, hold_s: float) -> FloatArray:
    """The gains C_eff (N, 3) that (21) divides by when commands are held for ``hold_s``.

    A command held over a period T makes the first-order loop (3) deliver on average
    V_dot = (V^c - V) (1 - exp(-c T)) / T, not c (V^c - V): dividing by
    C_eff = (1 - exp(-c T)) / T instead of C makes the *mean* rate over the period the one
    asked for. ``hold_s = 0`` gives C itself: eq. (21) exactly as published.
    """
    if not (math.isfinite(hold_s) and hold_s >= 0):
        raise ValueError(f"hold_s must be finite and >= 0, got {hold_s}")
    if hold_s == 0.0:
        return fleet.c
    return np.asarray(-np.expm1(-fleet.c * hold_s) / hold_s, dtype=np.float64)


def track_command(
    V: FloatArray,
    U: FloatArray,
    fleet: Fleet,
    guard: SingularityGuard,
    *,
    gain: FloatArray | None = None,
) -> TrackCommand:
    """Eq. (21) and saturation: the command that realises acceleration U at states V.

    ``gain`` replaces C (see :func:`hold_gain`); by default C. Raises ``ValueError`` on
    non-finite input (nothing is computed from it).
    """
    if not (np.isfinite(V).all() and np.isfinite(U).all()):
        raise ValueError("track_command: non-finite state or acceleration command")
    c = fleet.c if gain is None else gain
    dV = w_inverse_apply(V, U, guard) / c  # C^-1 W^-1 U          (21)
    raw_v = V[:, 0] + dV[:, 0]
    raw_g = V[:, 1] + dV[:, 1]
    step_max = fleet.chi_rate_max / fleet.c[:, 2]  # |c3 (chi^c - chi)| <= chi_rate_max
    vc = np.empty_like(V)
    vc[:, 0] = np.clip(raw_v, fleet.v_min, fleet.v_max)
    vc[:, 1] = np.clip(raw_g, -fleet.gamma_max, fleet.gamma_max)
    dchi = np.clip(dV[:, 2], -step_max, step_max)
    vc[:, 2] = wrap_angle(V[:, 2] + dchi)
    saturated = np.stack((vc[:, 0] != raw_v, vc[:, 1] != raw_g, dchi != dV[:, 2]), axis=-1)
    return TrackCommand(vc, saturated)


def kinematic_jet(
    V: FloatArray, V_dot: FloatArray, V_ddot: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Ground-frame velocity, acceleration and jerk of track states with known rates.

    v = v_g X;  a = v_g' X + v_g X';  j = v_g'' X + 2 v_g' X' + v_g X''   (X of eq. 2)
    """
    angles = AngleJet(V[:, 1], V_dot[:, 1], V_ddot[:, 1], V[:, 2], V_dot[:, 2], V_ddot[:, 2])
    frame = frame_jet(angles)
    X, Xd, Xdd = frame.R[:, :, 0], frame.R_dot[:, :, 0], frame.R_ddot[:, :, 0]
    vg, vgd, vgdd = V[:, 0, None], V_dot[:, 0, None], V_ddot[:, 0, None]
    return vg * X, vgd * X + vg * Xd, vgdd * X + 2.0 * vgd * Xd + vg * Xdd
