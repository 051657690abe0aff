"""Numba-compiled inner loops of the planner (``@numba.njit(cache=True)``).

Why: on the planner's small batches the numpy forms cost about 250 calls of 1-3 us per
batch of proposals, whatever the array sizes (see the README's performance note). These
kernels do the same arithmetic as scalar loops, in one call per batch.

Each kernel has a numpy (or plain Python) reference that the tests compare it against:

- :func:`segment_clearance_lb_pairs` / :func:`segment_lb` —
  :func:`gcs.clearance.segment_clearance_lb` (certified lower bound of the segment clearance
  to spheres and cones, capped; the tree's check);
- :func:`segment_clearance_pairs` — :func:`gcs.clearance.segment_clearance` (exact within
  ``tol``; the final path check of :func:`gcs.planning.path.evaluate_path`);
- :func:`point_clearance` — :func:`gcs.clearance.point_clearance`;
- :func:`extend_first` — ``Tree(..., reference=True).extend_first`` and ``try_goal``
  (algorithm 1 steps 5-8: connect-to-all with the turn and clearance constraints, least-cost
  parent by cost (5), rewiring with the children veto, cost propagation, X_end);
- :func:`centroid_proposals` — the centroid ball + target-bias step of
  :class:`gcs.planning.samplers.CentroidBiasSampler` (fig. 4);
- :func:`ellipsoid_samples` — :meth:`gcs.planning.samplers.Ellipsoid.sample`;
- :func:`steer_proposals` — eq. (4) of :class:`gcs.planning.samplers.SteerSampler`;
- :func:`ellipsoid_filter` — :class:`gcs.planning.samplers.EllipsoidRestricted`;
- :func:`valid_midpoints` — :func:`gcs.planning.samplers.valid_midpoints`.

No fastmath and no parallelism: results are deterministic for given inputs.

Compilation is cached next to this module (``__pycache__``); :func:`compile_all` compiles or
loads every kernel (``plan()`` calls it before its clock starts) and :func:`warm_up` times
that (the benchmark reports it separately).

Packed inputs (``ObstacleSet.packed``, built with the obstacle set, and
:func:`pack_params`, once per tree):

- ``spheres`` (S, 4): centre x, y, z, radius, m;
- ``cones`` (C, 8): base centre x, y, base radius a, height h, bounding-sphere centre
  x, y, z and radius (see :class:`gcs.clearance.ObstacleSet`), m;
- ``prm`` (11,): see :data:`PRM_FIELDS`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar, cast

import numba
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from gcs.planning.params import PlannerParams

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

__all__ = [
    "PRM_FIELDS",
    "centroid_proposals",
    "compile_all",
    "count_below",
    "ellipsoid_filter",
    "ellipsoid_samples",
    "extend_first",
    "pack_params",
    "point_clearance",
    "segment_clearance_lb_pairs",
    "segment_clearance_pairs",
    "segment_lb",
    "steer_proposals",
    "valid_midpoints",
    "warm_up",
]

F = TypeVar("F", bound=Callable[..., Any])


def _njit(fn: F) -> F:
    """``numba.njit(cache=True)`` with its type preserved for mypy."""
    return cast(F, numba.njit(cache=True)(fn))


def _njit_inline(fn: F) -> F:
    """As :func:`_njit`, inlined into its callers (small helpers on the hot path)."""
    return cast(F, numba.njit(cache=True, inline="always")(fn))


PRM_FIELDS = ("min_leg_m", "cos_max", "theta_max_rad", "l_se_m", "w1", "w2", "w3",
              "d0_m", "required_clearance_m", "clearance_tol_m", "cap_m", "min_root_leg_m",
              "min_goal_leg_m", "ground_m", "max_climb_sin")
"""Order of the packed parameter vector ``prm``: ``min_leg_m`` is the shortest edge from a
node with a direction (:attr:`PlannerParams.min_interior_leg_m`), ``min_root_leg_m`` from a
root without one and ``min_goal_leg_m`` into X_end (:attr:`PlannerParams.min_end_leg_m`);
``required_clearance_m`` is r_safe + track_margin; ``ground_m`` the ground height (-inf:
none); ``max_climb_sin`` the largest |u_z| of an edge (2: no limit)."""
(_MIN_SEG, _COS_MAX, _THETA, _LSE, _W1, _W2, _W3, _D0, _RSAFE, _TOL, _CAP, _MIN_ROOT,
 _MIN_GOAL, _GROUND, _SIN_CLIMB) = range(15)
_EPS = 1e-12  # as in tree.py: a rewire must lower a cost by more than this


def pack_params(params: PlannerParams, l_se_m: float, cos_max: float,
                cap_m: float, ground: float = -math.inf) -> FloatArray:
    """The ``prm`` vector (order :data:`PRM_FIELDS`)."""
    return np.array([params.min_interior_leg_m, cos_max, params.theta_max_rad, l_se_m,
                     params.w1, params.w2, params.w3, params.d0_m,
                     params.required_clearance_m, params.clearance_tol_m, cap_m,
                     params.min_end_leg_m, params.min_end_leg_m, ground,
                     params.max_climb_sin], dtype=np.float64)


# --------------------------------------------------------------------------- clearance


@_njit
def _point_segment(ax: float, ay: float, az: float, dx: float, dy: float, dz: float,
                   inv_dd: float, cx: float, cy: float, cz: float) -> float:
    """Distance from c to the segment a + t d, t = clip((c - a) . d / |d|^2, 0, 1)."""
    wx, wy, wz = cx - ax, cy - ay, cz - az
    t = (wx * dx + wy * dy + wz * dz) * inv_dd
    t = min(max(t, 0.0), 1.0)
    ex, ey, ez = wx - t * dx, wy - t * dy, wz - t * dz
    return math.sqrt(ex * ex + ey * ey + ez * ez)


@_njit_inline
def _cone_lower_bound(ax: float, ay: float, az: float, dx: float, dy: float, dz: float,
                      inv_dd: float, cone: FloatArray, skip_above: float) -> tuple[float, float]:
    """Certified lower bound of the segment's distance to one cone, and the face minimiser t.

    When the cheap bounds already reach ``skip_above`` they are returned (with t = 0)
    without the face minimisation.

    The max of the bounding sphere, the apex height z_min - h, and the slanted face's
    supporting cone minimised in closed form (raised to the apex distance in the apex's
    polar region). ``cone`` is a row of :attr:`gcs.clearance.ObstacleSet.packed`.
    """
    h = cone[3]
    ca = cone[2]
    lb = _point_segment(ax, ay, az, dx, dy, dz, inv_dd, cone[4], cone[5], cone[6]) - cone[7]
    lb = max(lb, min(az, az + dz) - h)  # the cone lies below z = h
    if lb >= skip_above:
        return lb, 0.0
    A = dx * dx + dy * dy
    Asafe = max(A, 1e-12)
    sgn = 1.0 if dz > 0.0 else (-1.0 if dz < 0.0 else 0.0)
    ox = ax - cone[0]
    oy = ay - cone[1]
    # rho(t)^2 = A t^2 + 2 B t + C; closed-form minimiser of the supporting-cone distance
    B = ox * dx + oy * dy
    Cq = ox * ox + oy * oy
    D = max(Cq - B * B / Asafe, 0.0)
    adz2 = (ca * dz) ** 2
    disc = h * h * A - adz2
    if disc > 1e-12 * (1.0 + A):
        u = -sgn * math.sqrt(adz2 * D * A / disc)
        t = min(max((u - B) / Asafe, 0.0), 1.0)
    else:
        t = 1.0 if dz <= 0.0 else 0.0  # monotone: the lower end point
    rho = math.sqrt(max((A * t + 2.0 * B) * t + Cq, 0.0))
    zt = az + t * dz - h
    lat = (h * rho + ca * zt) / math.hypot(ca, h)
    if lat > 0.0 and h * zt >= ca * rho:  # apex polar region: distance to the apex
        lat = max(lat, _point_segment(ax, ay, az, dx, dy, dz, inv_dd, cone[0], cone[1], h))
    return max(lb, lat), t


@_njit
def segment_lb(ax: float, ay: float, az: float, bx: float, by: float, bz: float,
               spheres: FloatArray, cones: FloatArray, ground: float, cap: float,
               floor: float) -> float:
    """Certified lower bound of the clearance of segment a -> b, min(., cap).

    Same bounds as :func:`gcs.clearance.segment_clearance_lb`: exact for spheres and the
    ground (min(z_a, z_b) - ground; ground = -inf: none); for a cone the max of (bounding
    sphere, apex height z_min - h, the slanted face's supporting cone minimised in closed
    form, raised to the apex distance in the apex's polar region).
    Returns as soon as the value drops below ``floor`` (then it is only known to be below).
    """
    dx, dy, dz = bx - ax, by - ay, bz - az
    dd = dx * dx + dy * dy + dz * dz
    inv_dd = 1.0 / max(dd, 1e-300)
    out: float = min(cap, min(az, bz) - ground)
    if out < floor:
        return out
    for i in range(spheres.shape[0]):
        v = _point_segment(ax, ay, az, dx, dy, dz, inv_dd, spheres[i, 0], spheres[i, 1],
                           spheres[i, 2]) - spheres[i, 3]
        if v < out:
            out = v
            if out < floor:
                return out
    for i in range(cones.shape[0]):
        v, _ = _cone_lower_bound(ax, ay, az, dx, dy, dz, inv_dd, cones[i], out)
        if v < out:
            out = v
            if out < floor:
                return out
    return out


@_njit
def segment_clearance_lb_pairs(a: FloatArray, b: FloatArray, spheres: FloatArray,
                               cones: FloatArray, ground: float, cap: float,
                               floor: float) -> FloatArray:
    """(M, 3), (M, 3) -> (M,): :func:`segment_lb` of every segment a_i -> b_i."""
    m = a.shape[0]
    out = np.empty(m)
    for i in range(m):
        out[i] = segment_lb(a[i, 0], a[i, 1], a[i, 2], b[i, 0], b[i, 1], b[i, 2], spheres,
                            cones, ground, cap, floor)
    return out


@_njit
def _cone_sdf_rz(rho: float, z: float, a: float, h: float) -> float:
    """Signed distance in the (rho, z) half-plane to the triangle (0,0), (a,0), (0,h)."""
    wx = rho - a
    t = min(max((-wx * a + z * h) / (a * a + h * h), 0.0), 1.0)  # slanted edge (-a, h)
    d_slant = math.hypot(wx + t * a, z - t * h)
    d_base = math.hypot(rho - min(rho, a), z)  # base edge (0, 0) - (a, 0)
    dist = min(d_slant, d_base)
    if z >= 0.0 and h * rho + a * z <= a * h:
        return -dist
    return dist


@_njit
def _cone_sdf_at(ax: float, ay: float, az: float, dx: float, dy: float, dz: float, t: float,
                 cone: FloatArray) -> float:
    """Exact sdf of the cone at a + t d."""
    rho = math.hypot(ax + t * dx - cone[0], ay + t * dy - cone[1])
    return _cone_sdf_rz(rho, az + t * dz, cone[2], cone[3])


_GRID = 17  # as gcs.clearance._GRID: points per refinement pass


@_njit
def segment_clearance_exact(ax: float, ay: float, az: float, bx: float, by: float,
                            bz: float, spheres: FloatArray, cones: FloatArray,
                            ground: float, cap: float, tol: float) -> float:
    """min(clearance of segment a -> b, cap), as :func:`gcs.clearance.segment_clearance`.

    The ground (height ``ground``, -inf: none) counts exactly: min(z_a, z_b) - ground.

    Spheres in closed form; a cone's value is attained on the segment (never below the true
    minimum) and within ``tol`` of it: the closed-form lower bound (as :func:`segment_lb`)
    against the sdf at the face minimiser and the apex projection, and where they differ
    by more than ``tol`` the convex minimum is bracketed by grid refinement.
    """
    dx, dy, dz = bx - ax, by - ay, bz - az
    dd = dx * dx + dy * dy + dz * dz
    inv_dd = 1.0 / max(dd, 1e-300)
    out: float = min(cap, min(az, bz) - ground)
    for i in range(spheres.shape[0]):
        v = _point_segment(ax, ay, az, dx, dy, dz, inv_dd, spheres[i, 0], spheres[i, 1],
                           spheres[i, 2]) - spheres[i, 3]
        out = min(out, v)
    seg_len = math.sqrt(dd)
    for i in range(cones.shape[0]):
        h = cones[i, 3]
        lower, t_p = _cone_lower_bound(ax, ay, az, dx, dy, dz, inv_dd, cones[i], cap)
        if lower >= cap:
            continue
        # apex projection
        ta = ((cones[i, 0] - ax) * dx + (cones[i, 1] - ay) * dy + (h - az) * dz) * inv_dd
        ta = min(max(ta, 0.0), 1.0)
        upper = min(_cone_sdf_at(ax, ay, az, dx, dy, dz, t_p, cones[i]),
                    _cone_sdf_at(ax, ay, az, dx, dy, dz, ta, cones[i]))
        value = upper
        if upper - lower > tol and lower < cap:
            # Bracket the convex minimum: after j passes the grid step is
            # (2 / (G - 1))^(j - 1) / (G - 1) of the segment.
            step = 1.0 / (_GRID - 1)
            passes = 1
            while seg_len * step > tol and passes < 40:
                step *= 2.0 / (_GRID - 1)
                passes += 1
            lo_t, hi_t = 0.0, 1.0
            for _ in range(passes):
                w = (hi_t - lo_t) / (_GRID - 1)
                best_t = lo_t
                best_f = math.inf
                for g in range(_GRID):
                    t = lo_t + (hi_t - lo_t) * (g / (_GRID - 1))
                    f = _cone_sdf_at(ax, ay, az, dx, dy, dz, t, cones[i])
                    if f < best_f:
                        best_f = f
                        best_t = t
                value = min(value, best_f)
                lo_t = max(best_t - w, 0.0)
                hi_t = min(best_t + w, 1.0)
        out = min(out, cap if lower >= cap else min(value, cap))
    return out


@_njit
def segment_clearance_pairs(a: FloatArray, b: FloatArray, spheres: FloatArray,
                            cones: FloatArray, ground: float, cap: float,
                            tol: float) -> FloatArray:
    """(M, 3), (M, 3) -> (M,): :func:`segment_clearance_exact` of every segment a_i -> b_i."""
    m = a.shape[0]
    out = np.empty(m)
    for i in range(m):
        out[i] = segment_clearance_exact(a[i, 0], a[i, 1], a[i, 2], b[i, 0], b[i, 1], b[i, 2],
                                         spheres, cones, ground, cap, tol)
    return out


# ------------------------------------------------------------------------------- tree


@_njit
def _edge(prm: FloatArray, length: float, turn: float, clear: float) -> float:
    """f_i of cost (5): w1 l / L_se + w2 theta / theta_max + w3 max(1 - d' / d0, 0)."""
    return float(prm[_W1] * length / prm[_LSE] + prm[_W2] * turn / prm[_THETA]
                 + prm[_W3] * max(1.0 - clear / prm[_D0], 0.0))


@_njit
def _plan_clear(ax: float, ay: float, az: float, bx: float, by: float, bz: float,
                spheres: FloatArray, cones: FloatArray, prm: FloatArray) -> float:
    """Planning clearance: lower bound minus tol, the ground included (values below the
    required clearance r_safe + track_margin: only known invalid)."""
    tol = float(prm[_TOL])
    return segment_lb(ax, ay, az, bx, by, bz, spheres, cones, prm[_GROUND], prm[_CAP],
                      prm[_RSAFE] + tol) - tol


@_njit
def extend_first(X: FloatArray, n: int, pos: FloatArray, dirv: FloatArray,
                 has_dir: BoolArray, parent: IntArray, cost: FloatArray, seg_len: FloatArray,
                 seg_turn: FloatArray, seg_clear: FloatArray, spheres: FloatArray,
                 cones: FloatArray, prm: FloatArray, goal: FloatArray,
                 goal_out: FloatArray) -> int:
    """Algorithm 1 steps 5-8 for the proposals ``X`` (B, 3), tried in order.

    The first proposal with a valid parent becomes node ``n`` (arrays updated in place,
    rewiring and cost propagation included); returns its row, or -1 (tree unchanged).
    Same decisions as the numpy reference ``Tree(..., reference=True).extend_first``.
    Step 8 for the new node: ``goal_out`` = (1 if X_end connects else 0, cost to X_end,
    length, turn at the node, clearance) of the segment node -> X_end.
    """
    min_seg, cos_max, r_safe = prm[_MIN_SEG], prm[_COS_MAX], prm[_RSAFE]
    min_root, sin_climb = prm[_MIN_ROOT], prm[_SIN_CLIMB]
    w1, w2, lse, theta = prm[_W1], prm[_W2], prm[_LSE], prm[_THETA]
    length = np.empty(n)
    U = np.empty((n, 3))
    clear_all = np.empty(n)
    for b in range(X.shape[0]):
        x0, x1, x2 = X[b, 0], X[b, 1], X[b, 2]
        if math.isnan(x0):
            continue
        best = -1
        best_total = math.inf
        best_turn = 0.0
        for j in range(n):
            d0, d1, d2 = x0 - pos[j, 0], x1 - pos[j, 1], x2 - pos[j, 2]
            ln = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            inv = 1.0 / max(ln, 1e-300)
            u0, u1, u2 = d0 * inv, d1 * inv, d2 * inv
            length[j] = ln
            U[j, 0], U[j, 1], U[j, 2] = u0, u1, u2
            clear_all[j] = math.nan
            c_at = dirv[j, 0] * u0 + dirv[j, 1] * u1 + dirv[j, 2] * u2
            # Step 5: turn at the candidate parent <= theta_max (root without direction: free);
            # leg rule: >= 2 R_t tan(theta_max / 2) after a node with a direction (a fillet
            # at both ends), >= R_t tan(theta_max / 2) from a root without one.
            if has_dir[j]:
                if ln < min_seg or not c_at >= cos_max:
                    continue
            elif ln < min_root:
                continue
            if abs(u2) > sin_climb:  # flight-path angle limit
                continue
            turn = math.acos(min(c_at, 1.0)) if has_dir[j] else 0.0
            # Step 6 needs f_start-j + f_j-new; its threat term is >= 0, so a candidate that
            # cannot beat the best even with full clearance needs no clearance check yet.
            partial = cost[j] + w1 * ln / lse + w2 * turn / theta
            if best >= 0 and not partial < best_total:
                continue
            c = _plan_clear(pos[j, 0], pos[j, 1], pos[j, 2], x0, x1, x2, spheres, cones, prm)
            clear_all[j] = c
            if c < r_safe:
                continue
            total = partial + prm[_W3] * max(1.0 - c / prm[_D0], 0.0)
            if total < best_total:
                best_total = total
                best = j
                best_turn = turn
        if best < 0:
            continue
        k = n
        pos[k, 0], pos[k, 1], pos[k, 2] = x0, x1, x2
        dirv[k, 0], dirv[k, 1], dirv[k, 2] = U[best, 0], U[best, 1], U[best, 2]
        has_dir[k] = True
        parent[k] = best
        cost[k] = best_total
        seg_len[k] = length[best]
        seg_turn[k] = best_turn
        seg_clear[k] = clear_all[best]
        _rewire(k, length, U, clear_all, pos, dirv, parent, cost, seg_len, seg_turn,
                seg_clear, spheres, cones, prm)
        _try_goal(k, pos, dirv, cost, spheres, cones, prm, goal, goal_out)
        return b
    return -1


@_njit
def _try_goal(k: int, pos: FloatArray, dirv: FloatArray, cost: FloatArray,
              spheres: FloatArray, cones: FloatArray, prm: FloatArray, goal: FloatArray,
              goal_out: FloatArray) -> None:
    """Step 8: connect X_end to node k (turn at k <= theta_max, clearance >= r_safe +
    track_margin, last leg >= R_t tan(theta_max / 2))."""
    goal_out[0] = 0.0
    dx, dy, dz = goal[0] - pos[k, 0], goal[1] - pos[k, 1], goal[2] - pos[k, 2]
    ln = math.sqrt(dx * dx + dy * dy + dz * dz)
    if ln < prm[_MIN_GOAL]:
        return
    c_t = (dx * dirv[k, 0] + dy * dirv[k, 1] + dz * dirv[k, 2]) / ln
    if c_t < prm[_COS_MAX] or abs(dz / ln) > prm[_SIN_CLIMB]:
        return
    turn = math.acos(max(-1.0, min(1.0, c_t)))
    c = _plan_clear(goal[0], goal[1], goal[2], pos[k, 0], pos[k, 1], pos[k, 2], spheres,
                    cones, prm)
    if c < prm[_RSAFE]:
        return
    goal_out[0] = 1.0
    goal_out[1] = cost[k] + _edge(prm, ln, turn, c)
    goal_out[2] = ln
    goal_out[3] = turn
    goal_out[4] = c


@_njit
def _rewire(k: int, length: FloatArray, U: FloatArray, clear_all: FloatArray,
            pos: FloatArray, dirv: FloatArray, parent: IntArray, cost: FloatArray,
            seg_len: FloatArray, seg_turn: FloatArray, seg_clear: FloatArray,
            spheres: FloatArray, cones: FloatArray, prm: FloatArray) -> None:
    """Step 7: re-parent nodes j < k through the new node k where that lowers their cost;
    veto a j whose children (not rewired themselves) would break theta_max or get dearer.
    The new edge k -> j obeys the interior leg rule (``min_leg_m``); j's edges to its
    children keep their lengths, which obeyed it when they were made."""
    n = k
    if n < 2:
        return
    min_seg, cos_max, r_safe = prm[_MIN_SEG], prm[_COS_MAX], prm[_RSAFE]
    w1, w2, w3, lse, theta, d0 = prm[_W1], prm[_W2], prm[_W3], prm[_LSE], prm[_THETA], prm[_D0]
    dk0, dk1, dk2 = dirv[k, 0], dirv[k, 1], dirv[k, 2]
    ntot = k + 1
    chosen = np.zeros(ntot, dtype=np.bool_)
    new_cost = np.zeros(ntot)
    turn_k = np.zeros(ntot)
    nj = 0
    for j in range(1, n):
        if j == parent[k]:
            continue
        # Segment k -> j has direction -U[j]; turn at k between dirv[k] and -U[j].
        c_k = -(U[j, 0] * dk0 + U[j, 1] * dk1 + U[j, 2] * dk2)
        tk = math.acos(min(max(c_k, -1.0), 1.0))
        base = cost[k] + w1 * length[j] / lse + w2 * tk / theta
        if not (c_k >= cos_max and length[j] >= min_seg and base < cost[j] - _EPS
                and abs(U[j, 2]) <= prm[_SIN_CLIMB]):
            continue
        c = clear_all[j]
        if math.isnan(c):
            c = _plan_clear(pos[j, 0], pos[j, 1], pos[j, 2], pos[k, 0], pos[k, 1], pos[k, 2],
                            spheres, cones, prm)
            clear_all[j] = c
        nc = base + w3 * max(1.0 - c / d0, 0.0)
        if c >= r_safe and nc < cost[j] - _EPS:
            chosen[j] = True
            new_cost[j] = nc
            turn_k[j] = tk
            nj += 1
    if nj == 0:
        return
    kids = np.empty(ntot, dtype=np.intp)
    kid_turn = np.empty(ntot)
    bad_par = np.empty(ntot, dtype=np.intp)
    nkids = 0
    for _ in range(nj + 1):
        nkids = 0
        nbad = 0
        for i in range(1, ntot):
            pp = parent[i]
            if not chosen[pp] or chosen[i]:
                continue
            # The child's turn at pp becomes angle(-U[pp], dirv[i]).
            c_c = -(U[pp, 0] * dirv[i, 0] + U[pp, 1] * dirv[i, 1] + U[pp, 2] * dirv[i, 2])
            kt = math.acos(min(max(c_c, -1.0), 1.0))
            kids[nkids] = i
            kid_turn[nkids] = kt
            nkids += 1
            kc = new_cost[pp] + (w1 * seg_len[i] / lse + w2 * kt / theta
                                 + w3 * max(1.0 - seg_clear[i] / d0, 0.0))
            if c_c < cos_max or kc > cost[i] + _EPS:
                bad_par[nbad] = pp
                nbad += 1
        if nkids == 0 or nbad == 0:
            break
        for q in range(nbad):
            chosen[bad_par[q]] = False
    any_chosen = False
    for j in range(1, n):
        if chosen[j]:
            any_chosen = True
            parent[j] = k
            dirv[j, 0], dirv[j, 1], dirv[j, 2] = -U[j, 0], -U[j, 1], -U[j, 2]
            seg_len[j] = length[j]
            seg_turn[j] = turn_k[j]
            seg_clear[j] = clear_all[j]
            cost[j] = new_cost[j]
    if not any_chosen:
        return
    for q in range(nkids):
        seg_turn[kids[q]] = kid_turn[q]
    _propagate(ntot, parent, cost, seg_len, seg_turn, seg_clear, prm)


@_njit
def _propagate(m: int, parent: IntArray, cost: FloatArray, seg_len: FloatArray,
               seg_turn: FloatArray, seg_clear: FloatArray, prm: FloatArray) -> None:
    """f_start-i = f_start-parent + f_parent-i, swept over nodes 1..m-1 until nothing changes
    (each node's fixed point is the same sum along its branch, whatever the sweep order)."""
    edge = np.empty(m)
    for i in range(1, m):
        edge[i] = _edge(prm, seg_len[i], seg_turn[i], seg_clear[i])
    for _ in range(m):
        changed = False
        for i in range(1, m):
            v = cost[parent[i]] + edge[i]
            if v != cost[i]:
                cost[i] = v
                changed = True
        if not changed:
            break


# ---------------------------------------------------------------------------- samplers


@_njit
def centroid_proposals(pos: FloatArray, members: IntArray, goal: FloatArray, lo: FloatArray,
                       hi: FloatArray, r: float, L0: float, pool: FloatArray, at: int,
                       out: FloatArray) -> int:
    """Fig. 4: fill ``out`` (count, 3) with X_random uniform in the ball of radius r around
    X_center (the mean of ``pos[members]``), moved towards X_end by
    l = min(L0, |X_end - X_random|); outside the box: NaN.

    Uniforms come from ``pool[at:]`` (ball by rejection from the cube). Returns the new
    ``at``, or -1 if the pool ran out (``out`` is then incomplete; refill and retry).
    """
    cx = cy = cz = 0.0
    for q in range(members.shape[0]):
        cx += pos[members[q], 0]
        cy += pos[members[q], 1]
        cz += pos[members[q], 2]
    inv_m = 1.0 / members.shape[0]
    cx, cy, cz = cx * inv_m, cy * inv_m, cz * inv_m
    gx, gy, gz = goal[0], goal[1], goal[2]
    m = pool.shape[0]
    for i in range(out.shape[0]):
        while True:
            if at + 3 > m:
                return -1
            vx = 2.0 * pool[at] - 1.0
            vy = 2.0 * pool[at + 1] - 1.0
            vz = 2.0 * pool[at + 2] - 1.0
            at += 3
            if vx * vx + vy * vy + vz * vz <= 1.0:
                break
        x, y, z = cx + r * vx, cy + r * vy, cz + r * vz  # X_random in the ball (r)
        dx, dy, dz = gx - x, gy - y, gz - z
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        if dist > 1e-9:
            f = min(L0, dist) / dist  # moved towards X_end by l = min(L0, dist) <= L0
            x, y, z = x + f * dx, y + f * dy, z + f * dz
        if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]:
            out[i, 0], out[i, 1], out[i, 2] = x, y, z
        else:
            out[i, 0] = out[i, 1] = out[i, 2] = math.nan
    return at


@_njit
def steer_proposals(x_rand: FloatArray, pos: FloatArray, n: int, goal: FloatArray,
                    step: float, omega: float, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Eq. (4): X_new = X_nearest + eps (w e_goal + (1 - w) e_rand); w = 0: plain steer
    (X_new = X_rand when closer than eps). NaN rows stay NaN; outside the box: NaN."""
    B = x_rand.shape[0]
    out = np.empty((B, 3))
    for b in range(B):
        rx, ry, rz = x_rand[b, 0], x_rand[b, 1], x_rand[b, 2]
        if math.isnan(rx):
            out[b, 0] = out[b, 1] = out[b, 2] = math.nan
            continue
        best = 0
        best_d = math.inf
        for j in range(n):
            ex, ey, ez = rx - pos[j, 0], ry - pos[j, 1], rz - pos[j, 2]
            dd = ex * ex + ey * ey + ez * ez
            if dd < best_d:
                best_d = dd
                best = j
        nx, ny, nz = pos[best, 0], pos[best, 1], pos[best, 2]
        ex, ey, ez = rx - nx, ry - ny, rz - nz
        n_rand = max(math.sqrt(ex * ex + ey * ey + ez * ez), 1e-9)
        if omega == 0.0:
            f = min(1.0, step / n_rand)
            x, y, z = nx + ex * f, ny + ey * f, nz + ez * f
        else:
            qx, qy, qz = goal[0] - nx, goal[1] - ny, goal[2] - nz
            n_goal = max(math.sqrt(qx * qx + qy * qy + qz * qz), 1e-9)
            x = nx + step * (omega * qx / n_goal + (1.0 - omega) * ex / n_rand)
            y = ny + step * (omega * qy / n_goal + (1.0 - omega) * ey / n_rand)
            z = nz + step * (omega * qz / n_goal + (1.0 - omega) * ez / n_rand)
        if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]:
            out[b, 0], out[b, 1], out[b, 2] = x, y, z
        else:
            out[b, 0] = out[b, 1] = out[b, 2] = math.nan
    return out


@_njit
def ellipsoid_samples(g: FloatArray, u: FloatArray, f1: FloatArray, f2: FloatArray, L: float,
                      lo: FloatArray, hi: FloatArray) -> FloatArray:
    """(count, 3) uniform samples of the prolate spheroid |x - f1| + |x - f2| <= L from
    standard normals ``g`` (count, 3) and uniforms ``u`` (count,): the unit-ball point
    g / |g| u^(1/3) scaled by the semi-axes a = L / 2, b = sqrt(L^2 - c^2) / 2 and rotated
    onto the focal axis (c = |f2 - f1|), as :meth:`gcs.planning.samplers.Ellipsoid.sample`.
    Points outside the box [lo, hi] are NaN."""
    ax_x, ax_y, ax_z = f2[0] - f1[0], f2[1] - f1[1], f2[2] - f1[2]
    c = math.sqrt(ax_x * ax_x + ax_y * ax_y + ax_z * ax_z)
    a = L / 2.0
    b = math.sqrt(max(L * L - c * c, 0.0)) / 2.0
    inv_c = 1.0 / max(c, 1e-300)
    e1x, e1y, e1z = ax_x * inv_c, ax_y * inv_c, ax_z * inv_c
    if abs(e1z) < 0.9:  # helper (0, 0, 1)
        e2x, e2y, e2z = e1y, -e1x, 0.0
    else:  # helper (1, 0, 0)
        e2x, e2y, e2z = 0.0, e1z, -e1y
    n2 = math.sqrt(e2x * e2x + e2y * e2y + e2z * e2z)
    e2x, e2y, e2z = e2x / n2, e2y / n2, e2z / n2
    e3x, e3y, e3z = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
    mx, my, mz = (f1[0] + f2[0]) / 2.0, (f1[1] + f2[1]) / 2.0, (f1[2] + f2[2]) / 2.0
    count = g.shape[0]
    out = np.empty((count, 3))
    for i in range(count):
        ng = max(math.sqrt(g[i, 0] ** 2 + g[i, 1] ** 2 + g[i, 2] ** 2), 1e-300)
        s = u[i] ** (1.0 / 3.0) / ng
        v0, v1, v2 = a * g[i, 0] * s, b * g[i, 1] * s, b * g[i, 2] * s
        x = mx + v0 * e1x + v1 * e2x + v2 * e3x
        y = my + v0 * e1y + v1 * e2y + v2 * e3y
        z = mz + v0 * e1z + v1 * e2z + v2 * e3z
        if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]:
            out[i, 0], out[i, 1], out[i, 2] = x, y, z
        else:
            out[i, 0] = out[i, 1] = out[i, 2] = math.nan
    return out


@_njit
def count_below(u: FloatArray, p: float) -> int:
    """Number of entries of ``u`` that are <= p."""
    c = 0
    for i in range(u.shape[0]):
        if u[i] <= p:
            c += 1
    return c


@_njit
def ellipsoid_filter(X: FloatArray, f1: FloatArray, f2: FloatArray, L: float) -> None:
    """In place: rows with |x - f1| + |x - f2| > L (or NaN) become NaN."""
    for i in range(X.shape[0]):
        x, y, z = X[i, 0], X[i, 1], X[i, 2]
        s = (math.sqrt((x - f1[0]) ** 2 + (y - f1[1]) ** 2 + (z - f1[2]) ** 2)
             + math.sqrt((x - f2[0]) ** 2 + (y - f2[1]) ** 2 + (z - f2[2]) ** 2))
        if not s <= L:
            X[i, 0] = X[i, 1] = X[i, 2] = math.nan


@_njit
def point_clearance(points: FloatArray, spheres: FloatArray, cones: FloatArray,
                    ground: float) -> FloatArray:
    """(N, 3) -> (N,) exact signed distance to the nearest obstacle surface, the ground at
    height ``ground`` (-inf: none) included (inf if none), as
    :func:`gcs.clearance.point_clearance`."""
    out = np.full(points.shape[0], math.inf)
    for q in range(points.shape[0]):
        x, y, z = points[q, 0], points[q, 1], points[q, 2]
        v = z - ground
        for i in range(spheres.shape[0]):
            v = min(v, math.sqrt((x - spheres[i, 0]) ** 2 + (y - spheres[i, 1]) ** 2
                                 + (z - spheres[i, 2]) ** 2) - spheres[i, 3])
        for i in range(cones.shape[0]):
            rho = math.hypot(x - cones[i, 0], y - cones[i, 1])
            v = min(v, _cone_sdf_rz(rho, z, cones[i, 2], cones[i, 3]))
        out[q] = v
    return out


@_njit
def valid_midpoints(centers: FloatArray, radii: FloatArray, first: IntArray,
                    second: IntArray, points: FloatArray, clear: FloatArray,
                    center: FloatArray, n_near: int, r_safe: float, lo: FloatArray,
                    hi: FloatArray, f1: FloatArray, f2: FloatArray, L: float) -> FloatArray:
    """As :func:`gcs.planning.samplers.valid_midpoints` on a ``MidpointTable``'s arrays:
    the midpoints of pairs among the ``n_near`` obstacles nearest to ``center`` with
    clearance >= r_safe, inside the box and the ellipsoid (foci f1, f2, sum L; L = inf:
    none). (K, 3)."""
    nob = centers.shape[0]
    surf = np.empty(nob)
    for i in range(nob):
        surf[i] = math.sqrt((centers[i, 0] - center[0]) ** 2 + (centers[i, 1] - center[1]) ** 2
                            + (centers[i, 2] - center[2]) ** 2) - radii[i]
    order = np.argsort(surf)
    near = np.zeros(nob, dtype=np.bool_)
    for q in range(min(max(2, n_near), nob)):
        near[order[q]] = True
    keep = np.zeros(points.shape[0], dtype=np.bool_)
    count = 0
    for q in range(points.shape[0]):
        if not (near[first[q]] and near[second[q]] and clear[q] >= r_safe):
            continue
        x, y, z = points[q, 0], points[q, 1], points[q, 2]
        if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]):
            continue
        s = (math.sqrt((x - f1[0]) ** 2 + (y - f1[1]) ** 2 + (z - f1[2]) ** 2)
             + math.sqrt((x - f2[0]) ** 2 + (y - f2[1]) ** 2 + (z - f2[2]) ** 2))
        if s <= L:
            keep[q] = True
            count += 1
    out = np.empty((count, 3))
    c = 0
    for q in range(points.shape[0]):
        if keep[q]:
            out[c, 0], out[c, 1], out[c, 2] = points[q, 0], points[q, 1], points[q, 2]
            c += 1
    return out


# ------------------------------------------------------------------------------ warm-up


def warm_up(clock: Callable[[], float]) -> float:
    """:func:`compile_all`, timed by ``clock`` (e.g. ``time.perf_counter``): the first-call
    cost, s (compilation with a cold cache, loading with a warm one, ~0 once loaded)."""
    t0 = clock()
    compile_all()
    return clock() - t0


def compile_all() -> None:
    """Compile (or load from the cache) every kernel with the argument types the planner
    uses, by running it on tiny inputs. Idempotent and cheap once done; the planner calls
    it before its clock starts, so compilation never counts against a round's time budget."""
    if all(k.signatures for k in _KERNELS):
        return
    spheres = np.array([[500.0, 500.0, 300.0, 200.0]])
    cones = np.array([[1500.0, 1500.0, 300.0, 400.0, 1500.0, 1500.0, 87.5, 312.5]])
    prm = np.array([1.0, 0.9, 0.43, 3000.0, 1 / 3, 1 / 3, 1 / 3, 100.0, 50.0, 0.05, 100.05,
                    1.0, 1.0, 0.0, 2.0])
    a = np.array([[0.0, 0.0, 100.0]])
    b = np.array([[2000.0, 2000.0, 100.0]])
    segment_clearance_lb_pairs(a, b, spheres, cones, 0.0, math.inf, -math.inf)
    segment_clearance_pairs(a, b, spheres, cones, 0.0, math.inf, 0.01)
    segment_lb(0.0, 0.0, 100.0, 2000.0, 2000.0, 100.0, spheres, cones, 0.0, math.inf,
               -math.inf)
    cap = 4
    pos = np.zeros((cap, 3))
    dirv = np.zeros((cap, 3))
    has_dir = np.zeros(cap, dtype=np.bool_)
    par = np.full(cap, -1, dtype=np.intp)
    cost, seg_len, seg_turn, seg_clear = (np.zeros(cap) for _ in range(4))
    X = np.array([[100.0, 0.0, 100.0], [300.0, 0.0, 100.0], [200.0, 50.0, 100.0]])
    goal = np.array([400.0, 0.0, 100.0])
    for row in range(X.shape[0]):
        extend_first(X[row:row + 1], row + 1, pos, dirv, has_dir, par, cost, seg_len,
                     seg_turn, seg_clear, spheres, cones, prm, goal, np.zeros(5))
    lo, hi = np.zeros(3), np.full(3, 2500.0)
    out = np.empty((2, 3))
    centroid_proposals(pos, np.arange(2), hi, lo, hi, 300.0, 300.0,
                       np.random.default_rng(0).random(64), 0, out)
    count_below(np.random.default_rng(1).random(4), 0.5)
    steer_proposals(out, pos, 2, hi, 300.0, 0.5, lo, hi)
    ellipsoid_filter(out, lo, hi, 5000.0)
    ellipsoid_samples(np.ones((2, 3)), np.full(2, 0.5), lo, hi, 5000.0, lo, hi)
    clear = point_clearance(out, spheres, cones, 0.0)
    idx = np.zeros(2, dtype=np.intp)
    valid_midpoints(spheres[:, :3].copy(), spheres[:, 3].copy(), idx, idx, out, clear, lo, 6,
                    50.0, lo, hi, lo, hi, math.inf)


_KERNELS: tuple[Any, ...] = (segment_lb, segment_clearance_lb_pairs, segment_clearance_pairs,
                             extend_first, centroid_proposals, steer_proposals, count_below,
                             ellipsoid_filter, ellipsoid_samples, point_clearance,
                             valid_midpoints)
"""The kernels called from Python (the others are inlined into them)."""
