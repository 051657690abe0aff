"""Leader-follower consensus formation law, SPEC §4 (paper eq. 6-15, corrected). Pure numpy.

Two modes:

``paper``
    Law (13) exactly as published, stacked over all N followers of a topology::

        p     = r - r^d 1 - delta                        tracking error
        v^d   = r^d' 1 + delta' - lambda_x p             (the paper's (14) is v^d)
        v^d'  = r^d'' 1 + delta'' - lambda_x (v - r^d' 1 - delta')   (its (15) is v^d')
        e_x   = -(L + K) p                               (8)
        e_v   = -(L + K) (v - v^d)                       (9)
        u     = (L + K)^-1 (e_x + lambda_v e_v) + v^d'   (13)

    Because ``(L + K)^-1 e_x = -p``, every follower needs the leader's position, velocity
    and acceleration (and the formation's spacing), and (L + K)^-1 couples all followers:
    the published law is centralised in what it needs to hear.

``distributed``
    Follower i uses only its own state and what its rows of A and K let it hear: each
    follower runs a consensus estimator of the leader reference (:mod:`agent.estimator`)
    and applies the same backstepping law to its estimate, follower by follower::

        u_i = -p_i - lambda_v (v_i - v^d_i) + v^d_i'     with rho_i-hat in place of rho

    which is law (13) row by row once the estimates agree with the leader (then
    ``(L + K)^-1 (e_x + lambda_v e_v) = -p - lambda_v (v - v^d)``).

In both modes the closed loop with the ideal model (r'' = u) has
``e' = -lambda_x e + e_v``, ``e_v' = -e - lambda_v e_v`` and the Lyapunov function (16)
``V = (|e_x|^2 + |e_v|^2) / 2`` decreases: ``V' = -lambda_x |e_x|^2 - lambda_v |e_v|^2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from agent.formation import A_, R_, V_, OffsetJet, offsets_jet
from agent.topology import Topology

FloatArray = npt.NDArray[np.float64]

MODES = ("paper", "distributed")


@dataclass(frozen=True, kw_only=True)
class LawGains:
    """Backstepping gains of eq. (12), the same on the three axes."""

    lambda_x: float = 1.0
    """Position error decay rate lambda_x, 1/s (> 0)."""
    lambda_v: float = 2.0
    """Velocity error decay rate lambda_v, 1/s (> 0)."""

    def __post_init__(self) -> None:
        for name in ("lambda_x", "lambda_v"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")


class LawOutput(NamedTuple):
    """Acceleration commands and the errors behind them."""

    u: FloatArray
    """(M, 3) ground-frame acceleration command, m/s^2."""
    offsets: OffsetJet
    """delta, delta', delta'' used, each (M, 3)."""
    e_x: FloatArray
    """(M, 3) consensus position error (8) (``-p`` in distributed mode)."""
    e_v: FloatArray
    """(M, 3) consensus velocity error (9) (``-(v - v^d)`` in distributed mode)."""


def _check_finite(**arrays: FloatArray) -> None:
    """Refuse non-finite inputs with the name of the offending one (nothing is computed)."""
    for name, arr in arrays.items():
        if not np.isfinite(arr).all():
            raise ValueError(f"consensus law: non-finite {name}")


def _desired(
    r: FloatArray, v: FloatArray, rho: FloatArray, off: OffsetJet, gains: LawGains
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Tracking error p, v^d and v^d' (corrected (14), (15))."""
    rl = rho[..., R_]
    vl = rho[..., V_]
    al = rho[..., A_]
    p = r - rl - off.delta
    v_d = vl + off.delta_dot - gains.lambda_x * p
    v_d_dot = al + off.delta_ddot - gains.lambda_x * (v - vl - off.delta_dot)
    return p, v_d, v_d_dot


def paper_law(
    r: FloatArray,
    v: FloatArray,
    rho: FloatArray,
    slots: FloatArray,
    topology: Topology,
    gains: LawGains,
) -> LawOutput:
    """Law (13) for all N followers: positions/velocities (N, 3), leader reference (REF_DIM,).

    Raises ``ValueError`` naming the input when any is non-finite.
    """
    _check_finite(positions=r, velocities=v, leader_reference=rho)
    off = offsets_jet(rho, slots)
    p, v_d, v_d_dot = _desired(r, v, rho, off, gains)
    e_x = -topology.M @ p  # (8)
    e_v = -topology.M @ (v - v_d)  # (9)
    u = topology.M_inv @ (e_x + gains.lambda_v * e_v) + v_d_dot  # (13)
    return LawOutput(u, off, e_x, e_v)


def local_law(
    r: FloatArray, v: FloatArray, rho_hat: FloatArray, slots: FloatArray, gains: LawGains
) -> LawOutput:
    """Distributed mode: follower by follower with its own leader estimate (M, REF_DIM).

    Raises ``ValueError`` naming the input when any is non-finite.
    """
    _check_finite(positions=r, velocities=v, leader_estimates=rho_hat)
    off = offsets_jet(rho_hat, slots)
    p, v_d, v_d_dot = _desired(r, v, rho_hat, off, gains)
    e_x = -p
    e_v = -(v - v_d)
    u = e_x + gains.lambda_v * e_v + v_d_dot
    return LawOutput(u, off, e_x, e_v)


def lyapunov(e_x: FloatArray, e_v: FloatArray) -> float:
    """V of eq. (16): (|e_x|^2 + |e_v|^2) / 2 summed over followers and axes."""
    return 0.5 * float(np.sum(e_x * e_x) + np.sum(e_v * e_v))
