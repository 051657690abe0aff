"""Rotating frames and their time derivatives (jets), shared by the formation geometry
and the track-layer kinematics. Pure numpy, batched over a leading axis M.

The direction of a velocity is given by flight-path angle gamma and course chi
(SPEC §2). The frame ``R(gamma, chi) = [X | Y | Z]`` (columns, in G = ENU) is::

    X = [cg cc, cg sc, sg]        along the velocity (O_r's X_r)
    Y = [sc, -cc, 0]              to the right (O_r's Y_r = Z_r x X_r)
    Z = [sg cc, sg sc, -cg]       in the vertical plane of X, pointing down (O_r's Z_r)

so that a point with O_r coordinates ``s = [forward, right, down]`` sits at ``R s``.
``X`` is also the unit velocity of eq. (2): ``v = v_g X``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

_H_FLOOR = 1e-6
"""Smallest horizontal speed (m/s) used in the course derivatives (vertical flight guard)."""


class AngleJet(NamedTuple):
    """gamma and chi with their first and second time derivatives, each (M,)."""

    gamma: FloatArray
    gamma_dot: FloatArray
    gamma_ddot: FloatArray
    chi: FloatArray
    chi_dot: FloatArray
    chi_ddot: FloatArray


class FrameJet(NamedTuple):
    """R, dR/dt, d2R/dt2, each (M, 3, 3), columns X, Y, Z."""

    R: FloatArray
    R_dot: FloatArray
    R_ddot: FloatArray


def angles_from_kinematics(v: FloatArray, a: FloatArray, j: FloatArray) -> AngleJet:
    """Direction angles of velocity ``v`` and their derivatives from ``a = v_dot``, ``j = a_dot``.

    chi = atan2(v_y, v_x), gamma = atan2(v_z, h), h = |v_xy|; differentiated twice.
    All inputs (M, 3).
    """
    vx, vy, vz = v[:, 0], v[:, 1], v[:, 2]
    ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
    jx, jy, jz = j[:, 0], j[:, 1], j[:, 2]
    h2 = np.maximum(vx * vx + vy * vy, _H_FLOOR**2)
    h = np.sqrt(h2)
    chi = np.arctan2(vy, vx)
    cross = vx * ay - vy * ax
    dot_h = vx * ax + vy * ay
    chi_dot = cross / h2
    chi_ddot = (vx * jy - vy * jx) / h2 - 2.0 * cross * dot_h / (h2 * h2)
    h_dot = dot_h / h
    h_ddot = (ax * ax + ay * ay + vx * jx + vy * jy) / h - h_dot * h_dot / h
    s2 = h2 + vz * vz
    num = az * h - vz * h_dot
    num_dot = jz * h - vz * h_ddot
    s2_dot = 2.0 * (dot_h + vz * az)
    gamma = np.arctan2(vz, h)
    gamma_dot = num / s2
    gamma_ddot = (num_dot * s2 - num * s2_dot) / (s2 * s2)
    return AngleJet(gamma, gamma_dot, gamma_ddot, chi, chi_dot, chi_ddot)


def frame_jet(angles: AngleJet) -> FrameJet:
    """``R``, ``R_dot``, ``R_ddot`` of the frame above, by the chain rule in (gamma, chi)::

    R_dot  = R_g g' + R_c c'
    R_ddot = R_gg g'^2 + 2 R_gc g' c' + R_cc c'^2 + R_g g'' + R_c c''

    with the partials (column by column; Y does not depend on gamma, and
    dZ/dgamma = X)::

    X_g  = [-sg cc, -sg sc, cg]   X_c  = [-cg sc, cg cc, 0]   X_gg = -X
    X_gc = [sg sc, -sg cc, 0]     X_cc = [-cg cc, -cg sc, 0]
    Y_c  = [cc, sc, 0]            Y_cc = -Y
    Z_g  = X     Z_c = [-sg sc, sg cc, 0]   Z_gg = X_g   Z_gc = X_c   Z_cc = [-sg cc, -sg sc, 0]
    """
    g, gd, gdd, c, cd, cdd = angles
    cg, sg, cc, sc = np.cos(g), np.sin(g), np.cos(c), np.sin(c)
    m = g.shape[0]
    # P[k] for k = R, R_g, R_c, R_gg, R_gc, R_cc; P[k, :, row, column]
    P = np.zeros((6, m, 3, 3))
    cgcc, cgsc, sgcc, sgsc = cg * cc, cg * sc, sg * cc, sg * sc
    # X (column 0)
    P[0, :, 0, 0], P[0, :, 1, 0], P[0, :, 2, 0] = cgcc, cgsc, sg
    P[1, :, 0, 0], P[1, :, 1, 0], P[1, :, 2, 0] = -sgcc, -sgsc, cg
    P[2, :, 0, 0], P[2, :, 1, 0] = -cgsc, cgcc
    P[3, :, 0, 0], P[3, :, 1, 0], P[3, :, 2, 0] = -cgcc, -cgsc, -sg
    P[4, :, 0, 0], P[4, :, 1, 0] = sgsc, -sgcc
    P[5, :, 0, 0], P[5, :, 1, 0] = -cgcc, -cgsc
    # Y (column 1)
    P[0, :, 0, 1], P[0, :, 1, 1] = sc, -cc
    P[2, :, 0, 1], P[2, :, 1, 1] = cc, sc
    P[5, :, 0, 1], P[5, :, 1, 1] = -sc, cc
    # Z (column 2)
    P[0, :, 0, 2], P[0, :, 1, 2], P[0, :, 2, 2] = sgcc, sgsc, -cg
    P[1, :, :, 2] = P[0, :, :, 0]
    P[2, :, 0, 2], P[2, :, 1, 2] = -sgsc, sgcc
    P[3, :, :, 2] = P[1, :, :, 0]
    P[4, :, :, 2] = P[2, :, :, 0]
    P[5, :, 0, 2], P[5, :, 1, 2] = -sgcc, -sgsc

    gd3, cd3 = gd[:, None, None], cd[:, None, None]
    R_dot = P[1] * gd3 + P[2] * cd3
    R_ddot = (
        P[3] * gd3**2
        + 2.0 * P[4] * gd3 * cd3
        + P[5] * cd3**2
        + P[1] * gdd[:, None, None]
        + P[2] * cdd[:, None, None]
    )
    return FrameJet(P[0], R_dot, R_ddot)


def rotate(R: FloatArray, s: FloatArray) -> FloatArray:
    """``R @ s`` batched: (M, 3, 3) x (M, 3) -> (M, 3)."""
    out: FloatArray = np.einsum("mij,mj->mi", R, s)
    return out
