"""Exact signed distances from points and segments to sphere and cone surfaces (pure numpy).

Frame: ground frame G (ENU, metres). Every distance is *signed*: positive outside the
obstacle (distance to its surface), negative inside (minus the depth to the surface).

Obstacles (SPEC §5):

- sphere: centre ``c`` and radius ``R``;   sdf(p) = |p - c| - R.
- cone: right circular cone standing on z = 0: base centre ``(bx, by)``, base radius ``a``,
  height ``h`` (apex at ``(bx, by, h)``). By rotational symmetry the distance in 3D equals the
  distance in the half-plane (rho, z), rho = horizontal distance to the axis, to the triangle
  (0, 0), (a, 0), (0, h); the surface is its slanted edge plus its base edge (the axis edge
  is interior in 3D).

Segments: a signed-distance function of a convex set is convex, so along a segment
p(t) = a + t (b - a), t in [0, 1], the minimum is unique and found

- for spheres in closed form (projection of the centre onto the segment);
- for cones by a certified bracket: closed-form lower bounds (bounding sphere, the
  apex height, and the slanted face's supporting cone minimised in closed form) against an
  upper bound (the sdf at that face minimiser and at the end points). In the common case
  (closest point on the slanted face) both agree and the answer is exact; otherwise the
  convex minimum is bracketed by grid refinement until the error is below ``tol_m``.

Results are ``min(sdf, cap_m)``: a pair that is certainly farther than ``cap_m`` is not
refined. A planner needs exact values only up to the largest distance it uses
(d0 for the cost, R'_safe for the safety radii).

python-fcl was benchmarked against these closed forms for the planner's batch queries
(:func:`gcs.clearance_fcl.compare_speed`): for 500 segments x 28 obstacles fcl takes about
130 ms (one Python call per pair), the exact numpy forms about 2 ms and the planner's lower
bound (:func:`segment_clearance_lb`) about 0.6-0.8 ms. fcl is kept as an optional module and
used in the tests as an independent reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "ObstacleSet",
    "point_clearance",
    "point_cone_sdf",
    "point_sphere_sdf",
    "segment_clearance",
    "segment_clearance_lb",
    "segment_cone_sdf",
    "segment_sphere_sdf",
]

_GRID = 17  # points per refinement pass (bracket shrinks by 8 per pass)


def _clip01(x: FloatArray) -> FloatArray:
    out: FloatArray = np.minimum(np.maximum(x, 0.0), 1.0)  # np.clip's wrapper is slower
    return out


def _ro(a: FloatArray) -> FloatArray:
    out = np.array(a, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, kw_only=True)
class ObstacleSet:
    """Packed obstacle arrays, read-only. Shapes documented per field."""

    sphere_centers: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    """(S, 3) sphere centres, m, frame G."""
    sphere_radii: FloatArray = field(default_factory=lambda: np.zeros(0))
    """(S,) sphere radii, m, > 0."""
    cone_base_centers: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    """(C, 2) cone base centres (x, y) on z = 0, m."""
    cone_base_radii: FloatArray = field(default_factory=lambda: np.zeros(0))
    """(C,) cone base radii, m, > 0."""
    cone_heights: FloatArray = field(default_factory=lambda: np.zeros(0))
    """(C,) cone heights (apex z), m, > 0."""
    ground_z: float | None = None
    """Height of the ground plane, m, or None for no ground. The ground is an obstacle
    surface like the others (SPEC §5: z >= r_safe): its signed distance is z - ground_z
    (a segment's is min(z_a, z_b) - ground_z, exact). Scenes from
    :func:`gcs.scene.make_scene` set it to the box floor, z = 0, where the cones stand."""

    def __post_init__(self) -> None:
        sc = np.asarray(self.sphere_centers, dtype=np.float64).reshape(-1, 3)
        sr = np.asarray(self.sphere_radii, dtype=np.float64).reshape(-1)
        cb = np.asarray(self.cone_base_centers, dtype=np.float64).reshape(-1, 2)
        ca = np.asarray(self.cone_base_radii, dtype=np.float64).reshape(-1)
        ch = np.asarray(self.cone_heights, dtype=np.float64).reshape(-1)
        if sc.shape[0] != sr.shape[0]:
            raise ValueError(f"{sc.shape[0]} sphere centres but {sr.shape[0]} radii")
        if not (cb.shape[0] == ca.shape[0] == ch.shape[0]):
            raise ValueError(
                f"cone arrays disagree: {cb.shape[0]} centres, {ca.shape[0]} radii, "
                f"{ch.shape[0]} heights"
            )
        for name, arr in (("sphere_centers", sc), ("sphere_radii", sr),
                          ("cone_base_centers", cb), ("cone_base_radii", ca),
                          ("cone_heights", ch)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"ObstacleSet.{name} contains non-finite values")
        if np.any(sr <= 0) or np.any(ca <= 0) or np.any(ch <= 0):
            raise ValueError("obstacle radii and heights must be > 0")
        if self.ground_z is not None:
            g = self.ground_z
            if isinstance(g, bool) or not isinstance(g, int | float) or not math.isfinite(g):
                raise ValueError(f"ObstacleSet.ground_z={g!r} must be a finite number or None")
            object.__setattr__(self, "ground_z", float(g))
        object.__setattr__(self, "sphere_centers", _ro(sc))
        object.__setattr__(self, "sphere_radii", _ro(sr))
        object.__setattr__(self, "cone_base_centers", _ro(cb))
        object.__setattr__(self, "cone_base_radii", _ro(ca))
        object.__setattr__(self, "cone_heights", _ro(ch))
        # Bounding sphere of each cone, on its axis: centre z_c = max((h^2 - a^2) / 2h, 0),
        # radius = max(sqrt(a^2 + z_c^2), h - z_c). Used only as a lower bound.
        zc = np.maximum((ch**2 - ca**2) / (2.0 * ch), 0.0) if ch.size else np.zeros(0)
        rb = np.maximum(np.hypot(ca, zc), ch - zc) if ch.size else np.zeros(0)
        bc = np.column_stack([cb, zc]) if ch.size else np.zeros((0, 3))
        object.__setattr__(self, "_cone_bound_centers", _ro(bc))
        object.__setattr__(self, "_cone_bound_radii", _ro(rb))
        # Spheres, cone bounding spheres and cone apexes (radius 0) stacked: one distance
        # call serves all three.
        apex = np.column_stack([cb, ch]) if ch.size else np.zeros((0, 3))
        object.__setattr__(self, "_stack_centers", _ro(np.vstack([sc, bc, apex])))
        object.__setattr__(self, "_stack_radii",
                           _ro(np.concatenate([sr, rb, np.zeros(ch.size)])))
        # Packed rows for the planner's numba kernels (gcs.planning.kernels): spheres
        # (S, 4) = centre, radius; cones (C, 8) = base centre xy, base radius, height,
        # bounding-sphere centre, bounding-sphere radius. Writable (numba compiles read-only
        # arrays as another type); never modified.
        object.__setattr__(self, "_packed_spheres",
                           np.ascontiguousarray(np.column_stack([sc, sr]).reshape(-1, 4)))
        object.__setattr__(self, "_packed_cones", np.ascontiguousarray(
            np.column_stack([cb, ca, ch, bc.reshape(-1, 3), rb]).reshape(-1, 8)))

    @property
    def n_spheres(self) -> int:
        return int(self.sphere_radii.shape[0])

    @property
    def n_cones(self) -> int:
        return int(self.cone_heights.shape[0])

    @property
    def ground(self) -> float:
        """The ground height as the kernels take it: ``ground_z``, or -inf without ground
        (then z - ground is +inf and never the minimum)."""
        return -math.inf if self.ground_z is None else float(self.ground_z)

    @property
    def cone_bound_centers(self) -> FloatArray:
        """(C, 3) centres of the cones' bounding spheres."""
        out: FloatArray = getattr(self, "_cone_bound_centers")  # noqa: B009
        return out

    @property
    def cone_bound_radii(self) -> FloatArray:
        """(C,) radii of the cones' bounding spheres."""
        out: FloatArray = getattr(self, "_cone_bound_radii")  # noqa: B009
        return out

    @property
    def packed(self) -> tuple[FloatArray, FloatArray]:
        """((S, 4), (C, 8)): the obstacle rows the planner's kernels take (see
        :mod:`gcs.planning.kernels`)."""
        s: FloatArray = getattr(self, "_packed_spheres")  # noqa: B009
        c: FloatArray = getattr(self, "_packed_cones")  # noqa: B009
        return s, c

    @property
    def stacked_spheres(self) -> tuple[FloatArray, FloatArray]:
        """((S + 2C, 3), (S + 2C,)): the spheres, the cones' bounding spheres, and the cone
        apexes as spheres of radius 0."""
        c: FloatArray = getattr(self, "_stack_centers")  # noqa: B009
        r: FloatArray = getattr(self, "_stack_radii")  # noqa: B009
        return c, r


# ---------------------------------------------------------------------------- points


def point_sphere_sdf(points: FloatArray, centers: FloatArray, radii: FloatArray) -> FloatArray:
    """(N, 3) points x (S,) spheres -> (N, S): |p - c| - R."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    diff = p[:, None, :] - np.asarray(centers, dtype=np.float64)[None, :, :]
    out: FloatArray = np.sqrt(np.einsum("nsk,nsk->ns", diff, diff)) - radii[None, :]
    return out


def _cone_sdf_rz(rho: FloatArray, z: FloatArray, a: FloatArray, h: FloatArray) -> FloatArray:
    """Signed distance in the (rho, z) half-plane to the triangle (0,0), (a,0), (0,h)."""
    # Slanted edge from rim (a, 0) to apex (0, h): e = (-a, h).
    wx = rho - a
    s2 = a * a + h * h
    t = _clip01((-wx * a + z * h) / s2)
    d_slant = np.hypot(wx + t * a, z - t * h)
    # Base edge from (0, 0) to (a, 0).
    d_base = np.hypot(rho - np.minimum(rho, a), z)
    inside = (z >= 0.0) & (h * rho + a * z <= a * h)
    dist = np.minimum(d_slant, d_base)
    out: FloatArray = np.where(inside, -dist, dist)
    return out


def point_cone_sdf(points: FloatArray, obstacles: ObstacleSet) -> FloatArray:
    """(N, 3) points x (C,) cones -> (N, C) exact signed distance to the cone surface."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    b = obstacles.cone_base_centers
    rho = np.hypot(p[:, None, 0] - b[None, :, 0], p[:, None, 1] - b[None, :, 1])
    z = np.broadcast_to(p[:, None, 2], rho.shape)
    return _cone_sdf_rz(rho, z, obstacles.cone_base_radii[None, :], obstacles.cone_heights[None, :])


def point_clearance(points: FloatArray, obstacles: ObstacleSet) -> FloatArray:
    """(N, 3) points -> (N,) signed distance to the nearest obstacle surface, the ground
    included when the set has one (inf if none)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.full(p.shape[0], np.inf)
    if obstacles.ground_z is not None:
        out = p[:, 2] - obstacles.ground_z
    if obstacles.n_spheres:
        out = np.minimum(out, point_sphere_sdf(p, obstacles.sphere_centers,
                                               obstacles.sphere_radii).min(axis=1))
    if obstacles.n_cones:
        out = np.minimum(out, point_cone_sdf(p, obstacles).min(axis=1))
    return out


# -------------------------------------------------------------------------- segments


def _as_segments(a: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray]:
    if (type(a) is np.ndarray and type(b) is np.ndarray and a.ndim == 2 and a.shape == b.shape
            and a.dtype == np.float64 and b.dtype == np.float64):
        return a, b  # the planner's fast path
    a2 = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b2 = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    if a2.shape[0] != b2.shape[0]:
        if a2.shape[0] == 1:
            a2 = np.repeat(a2, b2.shape[0], axis=0)
        elif b2.shape[0] == 1:
            b2 = np.repeat(b2, a2.shape[0], axis=0)
        else:
            raise ValueError(f"segment ends do not broadcast: {a2.shape} vs {b2.shape}")
    return a2, b2


def _segment_point_distance(a: FloatArray, d: FloatArray, dd: FloatArray,
                            c: FloatArray) -> FloatArray:
    """(M, 3) starts, (M, 3) directions, (M,) |d|^2, (K, 3) points -> (M, K) distances.

    |c - a - t d|^2 = |w|^2 - 2 t (w . d) + t^2 |d|^2 with w = c - a and
    t = clip((w . d) / |d|^2, 0, 1); the dot products are small matrix products
    (few numpy calls: the cost on small arrays is per call, not per element).
    """
    ct = c.T
    wd = d @ ct - np.einsum("mj,mj->m", a, d)[:, None]
    ww = np.einsum("kj,kj->k", c, c)[None, :] - 2.0 * (a @ ct)
    ww += np.einsum("mj,mj->m", a, a)[:, None]
    t = np.minimum(np.maximum(wd / np.maximum(dd, 1e-300)[:, None], 0.0), 1.0)
    d2 = ww - t * (2.0 * wd - t * dd[:, None])
    out: FloatArray = np.sqrt(np.maximum(d2, 0.0))
    return out


def segment_sphere_sdf(a: FloatArray, b: FloatArray, centers: FloatArray,
                       radii: FloatArray) -> FloatArray:
    """(M,) segments a->b x (S,) spheres -> (M, S) exact min signed distance along the segment.

    min_t |a + t d - c| - R with t* = clip(((c - a) . d) / |d|^2, 0, 1).
    """
    a2, b2 = _as_segments(a, b)
    d = b2 - a2
    dd = np.einsum("mj,mj->m", d, d)
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    return _segment_point_distance(a2, d, dd, c) - np.asarray(radii)[None, :]


def _cone_sdf_along(a: FloatArray, d: FloatArray, t: FloatArray, bx: FloatArray,
                    by: FloatArray, ca: FloatArray, h: FloatArray) -> FloatArray:
    """sdf at p = a + t d; a, d (P, 3); t (P, K); cone params (P,) -> (P, K)."""
    px = a[:, None, 0] + t * d[:, None, 0]
    py = a[:, None, 1] + t * d[:, None, 1]
    pz = a[:, None, 2] + t * d[:, None, 2]
    rho = np.hypot(px - bx[:, None], py - by[:, None])
    return _cone_sdf_rz(rho, pz, ca[:, None], h[:, None])


def segment_cone_sdf(a: FloatArray, b: FloatArray, obstacles: ObstacleSet, *,
                     cap_m: float = math.inf, floor_m: float = -math.inf,
                     tol_m: float = 0.01) -> FloatArray:
    """(M,) segments x (C,) cones -> (M, C): min(min_t sdf(a + t (b - a)), cap_m).

    Exact where the closest point lies on a cone's slanted face or is its apex; elsewhere
    within ``tol_m`` (the reported value is attained at a point of the segment, so it is never
    below the true minimum, and never above it by more than ``tol_m``). A pair already seen
    at or below ``floor_m`` (a planner's r_safe: the segment is invalid anyway) is not refined:
    its value is some attained sdf <= ``floor_m``.
    """
    a2, b2 = _as_segments(a, b)
    M = a2.shape[0]
    C = obstacles.n_cones
    out = np.full((M, C), cap_m)
    if M == 0 or C == 0:
        return out
    d = b2 - a2
    dd = np.einsum("mj,mj->m", d, d)
    bx = obstacles.cone_base_centers[:, 0]
    by = obstacles.cone_base_centers[:, 1]
    ca = obstacles.cone_base_radii
    h = obstacles.cone_heights
    # Lower bounds: bounding sphere; apex height (the cone lies below z = h).
    lb = _segment_point_distance(a2, d, dd, obstacles.cone_bound_centers)
    lb -= obstacles.cone_bound_radii[None, :]
    zmin = np.minimum(a2[:, 2], b2[:, 2])
    np.maximum(lb, zmin[:, None] - h[None, :], out=lb)
    near = lb < cap_m
    if not near.any():
        return out
    mi, ci = np.nonzero(near)
    am, dm = a2[mi], d[mi]
    bxp, byp, cap_, hp = bx[ci], by[ci], ca[ci], h[ci]
    # Lower bound from the slanted face's supporting cone K (apex (0, h), downward), in
    # closed form: sdf >= d_lat everywhere. If the segment stays outside K (d_lat > 0) and
    # d_lat's minimiser lies in the apex's polar region e >= 0, where
    # e = (-a rho + h (z - h)) / sqrt(a^2 + h^2), the distance to K there is |p - apex|, and
    # the minimum over the segment is at least the apex-to-segment distance.
    lat_p, t_p = _cone_lateral_min(am, dm, bxp, byp, cap_, hp)
    apex = np.column_stack([bxp, byp, hp])
    ta = _clip01(np.einsum("pj,pj->p", apex - am, dm) / np.maximum(dd[mi], 1e-300))
    wa = am + ta[:, None] * dm - apex
    apex_dist = np.sqrt(np.einsum("pj,pj->p", wa, wa))
    pl = am + t_p[:, None] * dm
    rho_l = np.hypot(pl[:, 0] - bxp, pl[:, 1] - byp)
    polar = (lat_p > 0.0) & (-cap_ * rho_l + hp * (pl[:, 2] - hp) >= 0.0)
    lat_p = np.where(polar, np.maximum(lat_p, apex_dist), lat_p)
    lower = np.maximum(lb[mi, ci], lat_p)
    cand = np.column_stack([t_p, ta])  # t_p is clipped, so end points are covered
    vals = _cone_sdf_along(am, dm, cand, bxp, byp, cap_, hp)
    upper = vals.min(axis=1)
    value = upper.copy()
    seg_len = np.sqrt(dd[mi])
    todo = (upper - lower > tol_m) & (lower < cap_m) & (upper > floor_m)
    if todo.any():
        value[todo] = _refine(am[todo], dm[todo], seg_len[todo], bxp[todo], byp[todo],
                              cap_[todo], hp[todo], tol_m, upper[todo])
    value = np.where(lower >= cap_m, cap_m, np.minimum(value, cap_m))
    out[mi, ci] = value
    return out


def _cone_lateral_min(a: FloatArray, d: FloatArray, bx: FloatArray, by: FloatArray,
                      ca: FloatArray, h: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Closed-form min over t in [0, 1] of d_lat(t) = (h rho(t) + a z(t) - a h) / sqrt(a^2+h^2).

    Pairs: segment starts ``a`` and directions ``d`` (P, 3), cone parameters (P,).
    d_lat is the signed distance to the supporting cone of the slanted face; sdf >= d_lat
    everywhere, with equality when the closest surface point is on the slanted face.
    rho(t)^2 = A t^2 + 2 B t + C; with u = A t + B, D = C - B^2/A, setting
    d/dt [h sqrt(u^2/A + D) + a dz t] = 0 gives u^2 (h^2 A - a^2 dz^2) = a^2 dz^2 D A.
    If h^2 A <= a^2 dz^2 the function is monotone in t (sign of dz). Returns (bound, t*).
    """
    ox = a[:, 0] - bx
    oy = a[:, 1] - by
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    A = dx * dx + dy * dy
    B = ox * dx + oy * dy
    C = ox * ox + oy * oy
    Asafe = np.maximum(A, 1e-12)
    D = np.maximum(C - B * B / Asafe, 0.0)
    adz2 = (ca * dz) ** 2
    disc = h * h * A - adz2
    shallow = disc > 1e-12 * (1.0 + A)
    # u = -sign(dz) |a dz| sqrt(D A / disc); where not shallow: monotone, end point.
    u = -np.sign(dz) * np.sqrt(adz2 * D * A / np.where(shallow, disc, 1.0))
    t = np.where(shallow, np.minimum(np.maximum((u - B) / Asafe, 0.0), 1.0),
                 (dz <= 0).astype(np.float64))
    rho = np.sqrt(np.maximum((A * t + 2.0 * B) * t + C, 0.0))
    lb: FloatArray = (h * rho + ca * (a[:, 2] + t * dz - h)) / np.hypot(ca, h)
    return lb, t


def _refine(a: FloatArray, d: FloatArray, seg_len: FloatArray, bx: FloatArray,
            by: FloatArray, ca: FloatArray, h: FloatArray, tol_m: float,
            best: FloatArray) -> FloatArray:
    """Bracket the convex minimum of sdf(a + t d) by grid refinement until len * step < tol."""
    P = a.shape[0]
    lo = np.zeros(P)
    hi = np.ones(P)
    frac = np.linspace(0.0, 1.0, _GRID)
    best = best.copy()
    max_len = float(seg_len.max()) if P else 0.0
    # After j passes the grid step is (2 / (G - 1))^(j - 1) / (G - 1) of the segment.
    step = 1.0 / (_GRID - 1)
    passes = 1
    while max_len * step > tol_m and passes < 40:
        step *= 2.0 / (_GRID - 1)
        passes += 1
    for _ in range(passes):
        t = lo[:, None] + (hi - lo)[:, None] * frac[None, :]
        f = _cone_sdf_along(a, d, t, bx, by, ca, h)
        i = f.argmin(axis=1)
        rows = np.arange(P)
        np.minimum(best, f[rows, i], out=best)
        w = (hi - lo) / (_GRID - 1)
        new_lo = np.maximum(t[rows, i] - w, 0.0)
        hi = np.minimum(t[rows, i] + w, 1.0)
        lo = new_lo
    return best


def segment_clearance(a: FloatArray, b: FloatArray, obstacles: ObstacleSet, *,
                      cap_m: float = math.inf, floor_m: float = -math.inf,
                      tol_m: float = 0.01) -> FloatArray:
    """(M,) segments a->b -> (M,) min over all obstacles of the segment's signed distance.

    ``a`` and ``b`` broadcast ((M, 3) with (3,) is fine). Values above ``cap_m`` read
    ``cap_m``; values at or below ``floor_m`` are only known to be there; see
    :func:`segment_cone_sdf` for the accuracy. The ground (if any) counts:
    min(z_a, z_b) - ground_z, exact.
    """
    a2, b2 = _as_segments(a, b)
    out = np.full(a2.shape[0], cap_m)
    if obstacles.ground_z is not None:
        np.minimum(out, np.minimum(a2[:, 2], b2[:, 2]) - obstacles.ground_z, out=out)
    if obstacles.n_spheres:
        s = segment_sphere_sdf(a2, b2, obstacles.sphere_centers, obstacles.sphere_radii)
        np.minimum(out, s.min(axis=1), out=out)
    if obstacles.n_cones:
        np.minimum(out, segment_cone_sdf(a2, b2, obstacles, cap_m=cap_m,
                                         floor_m=floor_m, tol_m=tol_m).min(axis=1), out=out)
    return out


def segment_clearance_lb(a: FloatArray, b: FloatArray, obstacles: ObstacleSet, *,
                         cap_m: float = math.inf) -> FloatArray:
    """(M,) segments a_i -> b_i -> (M,) certified lower bound of the clearance, capped.

    The planner's fast check. Exact for spheres; for cones exact when the closest point is
    on the slanted face or the apex (the common cases), otherwise lower (near the base rim)
    — so a segment accepted with this bound is certainly clear. Values >= ``cap_m`` read
    ``cap_m``. Same bounds as :func:`segment_cone_sdf` (bounding sphere, apex height, the
    slanted face's supporting cone in closed form, the apex's polar region), without the
    refinement, on the whole (M, C) grid: on the planner's small batches the cost is per
    numpy call, not per element. The ground (if any) counts exactly, as in
    :func:`segment_clearance`.
    """
    a2, b2 = _as_segments(a, b)
    M = a2.shape[0]
    d = b2 - a2
    dd = np.einsum("mj,mj->m", d, d)
    centers, radii = obstacles.stacked_spheres
    S = obstacles.n_spheres
    C = obstacles.n_cones
    out = np.full(M, cap_m)
    if obstacles.ground_z is not None:
        np.minimum(out, np.minimum(a2[:, 2], b2[:, 2]) - obstacles.ground_z, out=out)
    if S + C == 0 or M == 0:
        return out
    dist = _segment_point_distance(a2, d, dd, centers) - radii[None, :]
    if S:
        np.minimum(out, dist[:, :S].min(axis=1), out=out)
    if C == 0:
        return out
    h = obstacles.cone_heights
    # Bounding sphere and apex height (the cone lies below z = h).
    lb = np.maximum(dist[:, S:S + C], np.minimum(a2[:, 2], b2[:, 2])[:, None] - h)
    if not (lb < out[:, None]).any():
        np.minimum(out, lb.min(axis=1), out=out)
        return out
    # Slanted face's supporting cone, minimised in closed form (see _cone_lateral_min).
    ca = obstacles.cone_base_radii
    ox = a2[:, 0:1] - obstacles.cone_base_centers[:, 0]
    oy = a2[:, 1:2] - obstacles.cone_base_centers[:, 1]
    dx, dy, dz = d[:, 0:1], d[:, 1:2], d[:, 2:3]
    A = dx * dx + dy * dy  # (M, 1)
    Asafe = np.maximum(A, 1e-12)
    B = ox * dx + oy * dy  # (M, C)
    Cq = ox * ox + oy * oy
    D = np.maximum(Cq - B * B / Asafe, 0.0)
    adz2 = (ca * dz) ** 2
    disc = h * h * A - adz2
    shallow = disc > 1e-12 * (1.0 + A)
    u = -np.sign(dz) * np.sqrt(adz2 * D * A / np.where(shallow, disc, 1.0))
    t = np.where(shallow, np.minimum(np.maximum((u - B) / Asafe, 0.0), 1.0), dz <= 0)
    rho = np.sqrt(np.maximum((A * t + 2.0 * B) * t + Cq, 0.0))
    zt = a2[:, 2:3] + t * dz - h
    lat = (h * rho + ca * zt) / np.hypot(ca, h)
    # Apex polar region (h (z - h) >= a rho at the minimiser, outside the cone): there the
    # distance to the supporting cone is the distance to the apex (see segment_cone_sdf).
    polar = (lat > 0.0) & (h * zt >= ca * rho)
    lat = np.where(polar, np.maximum(lat, dist[:, S + C:]), lat)
    np.minimum(out, np.maximum(lb, lat).min(axis=1), out=out)
    return out
