"""Pluggable samplers: how X_new is proposed. The three planners differ only here.

- :class:`CentroidBiasSampler` — algorithm 1 step 4 ("else" branch, fig. 4): X_random uniform
  in the ball of radius r around X_center (centroid of the last m nodes), moved towards X_end
  by l = min(L0, |X_end - X_random|).
- :class:`MidpointSampler` — the heuristic branch (probability p0): the point midway across
  the gap between two neighbouring obstacles near X_center, kept only if it leaves
  >= r_safe clearance.
- :class:`UniformBoxSampler`, :class:`EllipsoidSampler` — X_rand for the baselines; the
  ellipsoid (foci X_start, X_end, distance sum L) is Informed-RRT*'s informed set.
- :class:`SteerSampler` — eq. (4): X_new = X_nearest + eps (w e_goal + (1 - w) e_rand)
  (w = 0: the plain RRT* steer used by Informed-RRT*).
- :class:`MixtureSampler` and :class:`EllipsoidRestricted` compose them.

Every sampler draws only from the injected ``rng``. ``propose`` draws ``count`` independent
proposals from the same tree state (NaN rows: failed proposals, counted as samples).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from gcs.clearance import point_clearance
from gcs.planning.params import PlannerParams
from gcs.planning.problem import Problem
from gcs.planning.tree import Tree

FloatArray = NDArray[np.float64]

__all__ = [
    "CentroidBiasSampler",
    "Ellipsoid",
    "EllipsoidRestricted",
    "EllipsoidSampler",
    "MidpointSampler",
    "MixtureSampler",
    "SampleState",
    "Sampler",
    "StallRecovery",
    "SteerSampler",
    "UniformBoxSampler",
    "MidpointTable",
    "midpoint_table",
    "turn_cone_proposals",
    "valid_midpoints",
]


@dataclass(frozen=True, kw_only=True)
class Ellipsoid:
    """Prolate spheroid {x : |x - f1| + |x - f2| <= L} (foci X_start, X_end)."""

    f1: FloatArray
    f2: FloatArray
    L: float

    def contains(self, x: FloatArray) -> bool:
        return float(np.linalg.norm(x - self.f1) + np.linalg.norm(x - self.f2)) <= self.L

    def sample(self, rng: np.random.Generator, count: int) -> FloatArray:
        """(count, 3) uniform samples: unit ball scaled by the semi-axes, rotated onto the
        focal axis."""
        c = float(np.linalg.norm(self.f2 - self.f1))
        a = self.L / 2.0
        b = math.sqrt(max(self.L**2 - c**2, 0.0)) / 2.0
        e1 = (self.f2 - self.f1) / max(c, 1e-300)
        helper = np.array([0.0, 0.0, 1.0]) if abs(e1[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e2 = np.cross(e1, helper)
        e2 /= np.linalg.norm(e2)
        e3 = np.cross(e1, e2)
        v = _unit_balls(rng, count)
        out: FloatArray = ((self.f1 + self.f2) / 2.0 + a * v[:, :1] * e1 + b * v[:, 1:2] * e2
                           + b * v[:, 2:3] * e3)
        return out


@dataclass
class SampleState:
    """Per-iteration state a sampler may read (mutable, owned by one planning iteration)."""

    ellipsoid: Ellipsoid | None
    """The current informed set, or None (target-bias RRT* samples the whole box)."""
    failures: int = 0
    """Consecutive failed samples so far."""
    midpoints: tuple[int, FloatArray] | None = None
    """Cache of the valid midpoints for a tree version (they depend only on X_center)."""
    _pool: list[float] = field(default_factory=list)
    _at: int = 0

    def uniforms(self, rng: np.random.Generator, k: int) -> list[float]:
        """k uniforms in [0, 1) from ``rng``, drawn in blocks (numpy calls are costly on the
        planner's tiny batches; plain floats are not)."""
        if self._at + k > len(self._pool):
            self._pool = rng.random(max(2048, k)).tolist()
            self._at = 0
        out = self._pool[self._at:self._at + k]
        self._at += k
        return out


class Sampler(Protocol):
    """Proposes X_new for the tree: ``count`` independent proposals from the current state,
    as a (count, 3) array with NaN rows for failed proposals."""

    def propose(self, tree: Tree, state: SampleState, rng: np.random.Generator,
                count: int) -> FloatArray: ...


def _unit_balls(rng: np.random.Generator, count: int) -> FloatArray:
    """(count, 3) uniform samples of the unit ball."""
    g = rng.standard_normal((count, 3))
    g /= np.maximum(np.linalg.norm(g, axis=1), 1e-300)[:, None]
    out: FloatArray = g * (rng.random(count) ** (1.0 / 3.0))[:, None]
    return out


def _box_filter(problem: Problem, X: FloatArray) -> FloatArray:
    bad = np.any((X < problem.bounds_min) | (X > problem.bounds_max), axis=1)
    X[bad] = np.nan
    return X


@dataclass(frozen=True, kw_only=True)
class CentroidBiasSampler:
    """Algorithm 1 step 4 (fig. 4): centroid ball of radius r plus target bias L0."""

    params: PlannerParams

    def propose(self, tree: Tree, state: SampleState, rng: np.random.Generator,
                count: int) -> FloatArray:
        p = self.params
        n = tree.n
        stalled = p.stall_limit > 0 and state.failures >= p.stall_limit
        if stalled and n > 1:
            pick = rng.choice(n, size=min(p.m, n), replace=False)  # robustness addition
            cx, cy, cz = tree.pos[pick].mean(axis=0).tolist()
        else:
            cx, cy, cz = tree.pos[max(0, n - p.m):n].mean(axis=0).tolist()  # X_center
        gx, gy, gz = tree.goal_xyz
        (lx, ly, lz), (hx, hy, hz) = tree.box_xyz
        r, L0 = p.r_m, p.L0_m
        nan = math.nan
        rows: list[tuple[float, float, float]] = []
        for _ in range(count):
            while True:  # uniform in the unit ball, by rejection from the cube
                u1, u2, u3 = state.uniforms(rng, 3)
                vx, vy, vz = 2.0 * u1 - 1.0, 2.0 * u2 - 1.0, 2.0 * u3 - 1.0
                if vx * vx + vy * vy + vz * vz <= 1.0:
                    break
            x, y, z = cx + r * vx, cy + r * vy, cz + r * vz  # X_random in the ball (r)
            dx, dy, dz = gx - x, gy - y, gz - z
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            if dist > 1e-9:
                f = min(L0, dist) / dist  # moved towards X_end by l = min(L0, dist) <= L0
                x, y, z = x + f * dx, y + f * dy, z + f * dz
            if lx <= x <= hx and ly <= y <= hy and lz <= z <= hz:
                rows.append((x, y, z))
            else:
                rows.append((nan, nan, nan))
        x_new = np.array(rows)
        if stalled:
            # Robustness addition: half the proposals step L0 from a random node in a random
            # direction within theta_max of its incoming direction, so they always satisfy
            # the turn constraint at that node (e.g. a replan whose velocity points away).
            half = count // 2 + 1 if count > 1 else count
            x_new[:half] = _box_filter(tree.problem, turn_cone_proposals(
                tree, rng, half, p.theta_max_rad, p.L0_m))
        return x_new


def turn_cone_proposals(tree: Tree, rng: np.random.Generator, count: int, theta_max: float,
                        length_m: float) -> FloatArray:
    """(count, 3) points ``length_m`` from random tree nodes, in directions uniformly
    distributed within ``theta_max`` of each node's incoming direction (any direction for
    a root without one)."""
    idx = rng.integers(tree.n, size=count)
    d = tree.dirv[idx].copy()
    free = ~tree.has_dir[idx]
    if free.any():
        g = rng.standard_normal((int(free.sum()), 3))
        d[free] = g / np.maximum(np.linalg.norm(g, axis=1), 1e-300)[:, None]
    helper = np.where(np.abs(d[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e2 = np.cross(d, helper)
    e2 /= np.linalg.norm(e2, axis=1)[:, None]
    e3 = np.cross(d, e2)
    cos_t = 1.0 - rng.random(count) * (1.0 - np.cos(theta_max * 0.999))
    sin_t = np.sqrt(np.maximum(1.0 - cos_t**2, 0.0))
    phi = rng.random(count) * 2.0 * np.pi
    u = (cos_t[:, None] * d + (sin_t * np.cos(phi))[:, None] * e2
         + (sin_t * np.sin(phi))[:, None] * e3)
    out: FloatArray = tree.pos[idx] + length_m * u
    return out


@dataclass(frozen=True, kw_only=True)
class MidpointTable:
    """Gap midpoints of every pair of obstacles, with their clearance (fixed per scene).

    For obstacles with reference centres c1, c2 and radii R1, R2 the midpoint is the point
    on c1 -> c2 halfway across the gap: c1 + u (R1 + (|c2 - c1| - R1 - R2) / 2). A cone's
    reference is the disc of its cross-section at the partner sphere's centre height (at a
    third of the lower cone's height for two cones).
    """

    first: NDArray[np.intp]
    """(K,) index of the first obstacle of each pair (spheres, then cones)."""
    second: NDArray[np.intp]
    """(K,) index of the second obstacle."""
    points: FloatArray
    """(K, 3) midpoints."""
    clear: FloatArray
    """(K,) point clearance of each midpoint, m."""
    centers: FloatArray
    """(S + C, 3) reference centres (cones: base centre at z = h / 3) for the near test."""
    radii: FloatArray
    """(S + C,) reference radii (cones: base radius)."""


def midpoint_table(problem: Problem) -> MidpointTable:
    """Build the :class:`MidpointTable` of ``problem``'s obstacles."""
    o = problem.obstacles
    S, C = o.n_spheres, o.n_cones
    n = S + C
    i, j = np.triu_indices(n, k=1)
    cone_c = np.column_stack([o.cone_base_centers, o.cone_heights / 3.0])
    centers = np.vstack([o.sphere_centers, cone_c])
    radii = np.concatenate([o.sphere_radii, o.cone_base_radii])
    # Reference height of a cone in a pair (spheres come first, so i < j and a cone i
    # means a cone j): the partner sphere's centre z, or a third of the lower cone.
    ci = np.clip(i - S, 0, None)
    cj = np.clip(j - S, 0, None)
    hz = o.cone_heights
    zs = np.concatenate([o.sphere_centers[:, 2], np.full(C, np.nan)])
    hh = np.concatenate([np.full(S, np.inf), hz])
    z_ref = np.where(i < S, zs[i], np.minimum(hh[i], hh[j]) / 3.0)

    def ref(k: NDArray[np.intp], ck: NDArray[np.intp]) -> tuple[FloatArray, FloatArray]:
        is_cone = k >= S
        c = centers[k].copy()
        r = radii[k].copy()
        if C:
            z = np.clip(z_ref, 0.0, hz[ck])
            c[is_cone, 2] = z[is_cone]
            r[is_cone] = (o.cone_base_radii[ck] * (1.0 - z / hz[ck]))[is_cone]
        return c, r

    c1, r1 = ref(i, ci)
    c2, r2 = ref(j, cj)
    v = c2 - c1
    dist = np.maximum(np.linalg.norm(v, axis=1), 1e-9)
    along = r1 + (dist - r1 - r2) / 2.0
    pts = c1 + v * (along / dist)[:, None]
    clear = point_clearance(pts, o) if pts.shape[0] else np.zeros(0)
    return MidpointTable(first=i, second=j, points=pts, clear=clear, centers=centers,
                         radii=radii)


def valid_midpoints(problem: Problem, center: FloatArray, params: PlannerParams,
                    ellipsoid: Ellipsoid | None, *, n_near: int = 6,
                    table: MidpointTable | None = None) -> FloatArray:
    """The gap midpoints between pairs of the ``n_near`` obstacles nearest to ``center`` that
    have clearance >= r_safe and lie in the box and in ``ellipsoid``: what heuristic
    sampling may propose. (K, 3)."""
    t = table if table is not None else midpoint_table(problem)
    if t.points.shape[0] == 0:
        return np.zeros((0, 3))
    surf = np.linalg.norm(t.centers - center, axis=1) - t.radii
    near = np.zeros(surf.shape[0], dtype=bool)
    near[np.argsort(surf)[: max(2, n_near)]] = True
    ok = near[t.first] & near[t.second] & (t.clear >= params.r_safe_m)
    pts = t.points[ok]
    keep = np.all((pts >= problem.bounds_min) & (pts <= problem.bounds_max), axis=1)
    if ellipsoid is not None:
        e = ellipsoid
        keep &= (np.linalg.norm(pts - e.f1, axis=1) + np.linalg.norm(pts - e.f2, axis=1)
                 <= e.L)
    out: FloatArray = pts[keep]
    return out


@dataclass(frozen=True, kw_only=True)
class MidpointSampler:
    """Heuristic sampling: a random valid gap midpoint near X_center (algorithm 1 step 4).

    Only midpoints with clearance >= r_safe, inside the box and inside the current ellipsoid
    are proposed (:func:`valid_midpoints`); NaN rows if there is none. The table of all
    pairwise midpoints is built once per tree (the obstacles do not move during a plan).
    """

    params: PlannerParams
    n_near: int = 6

    def propose(self, tree: Tree, state: SampleState, rng: np.random.Generator,
                count: int) -> FloatArray:
        if state.midpoints is not None and state.midpoints[0] == tree.version:
            valid = state.midpoints[1]
        else:
            if tree.midpoints is None:
                tree.midpoints = midpoint_table(tree.problem)
            n = tree.n
            center = tree.pos[max(0, n - self.params.m):n].mean(axis=0)
            valid = valid_midpoints(tree.problem, center, self.params, state.ellipsoid,
                                    n_near=self.n_near, table=tree.midpoints)
            state.midpoints = (tree.version, valid)
        if valid.shape[0] == 0:
            return np.full((count, 3), np.nan)
        out: FloatArray = valid[rng.integers(valid.shape[0], size=count)]
        return out


@dataclass(frozen=True, kw_only=True)
class MixtureSampler:
    """Each proposal: with probability p0 from ``heuristic``; otherwise (or if it has
    nothing) from ``base``."""

    p0: float
    heuristic: Sampler
    base: Sampler

    def propose(self, tree: Tree, state: SampleState, rng: np.random.Generator,
                count: int) -> FloatArray:
        X = self.base.propose(tree, state, rng, count)
        use = np.array(state.uniforms(rng, count)) <= self.p0
        if use.any():
            H = self.heuristic.propose(tree, state, rng, int(use.sum()))
            got = ~np.isnan(H[:, 0])
            rows = np.nonzero(use)[0][got]
            X[rows] = H[got]
        return X


@dataclass(frozen=True, kw_only=True)
class StallRecovery:
    """Robustness addition: once ``stall_limit`` samples in a row have failed, every other
    proposal comes from ``recovery`` (the improved RRT* uses an informed steer: uniform in
    the ellipsoid, L0 from the nearest node), so a frontier boxed in by obstacles near the
    start can still explore globally, as the baselines do."""

    base: Sampler
    recovery: Sampler
    stall_limit: int

    def propose(self, tree: Tree, state: SampleState, rng: np.random.Generator,
                count: int) -> FloatArray:
        X = self.base.propose(tree, state, rng, count)
        if self.stall_limit > 0 and state.failures >= self.stall_limit:
            rows = np.arange(1, count, 2) if count > 1 else np.arange(1)
            X[rows] = self.recovery.propose(tree, state, rng, rows.size)
        return X


@dataclass(frozen=True, kw_only=True)
class EllipsoidRestricted:
    """Reject proposals outside the current ellipsoid (X_new must lie inside it)."""

    inner: Sampler

    def propose(self, tree: Tree, state: SampleState, rng: np.random.Generator,
                count: int) -> FloatArray:
        X = self.inner.propose(tree, state, rng, count)
        e = state.ellipsoid
        if e is not None:
            ax, ay, az = e.f1.tolist()
            bx, by, bz = e.f2.tolist()
            L = e.L
            for i, (x, y, z) in enumerate(X.tolist()):
                # |x - f1| + |x - f2| <= L (NaN rows compare False and stay NaN)
                if not (math.sqrt((x - ax) ** 2 + (y - ay) ** 2 + (z - az) ** 2)
                        + math.sqrt((x - bx) ** 2 + (y - by) ** 2 + (z - bz) ** 2) <= L):
                    X[i] = np.nan
        return X


@dataclass(frozen=True, kw_only=True)
class UniformBoxSampler:
    """X_rand uniform in the flight box."""

    def propose(self, tree: Tree, state: SampleState, rng: np.random.Generator,
                count: int) -> FloatArray:
        out: FloatArray = rng.uniform(tree.problem.bounds_min, tree.problem.bounds_max,
                                      size=(count, 3))
        return out


@dataclass(frozen=True, kw_only=True)
class EllipsoidSampler:
    """X_rand uniform in the current ellipsoid (outside the box: NaN)."""

    def propose(self, tree: Tree, state: SampleState, rng: np.random.Generator,
                count: int) -> FloatArray:
        if state.ellipsoid is None:
            return UniformBoxSampler().propose(tree, state, rng, count)
        return _box_filter(tree.problem, state.ellipsoid.sample(rng, count))


@dataclass(frozen=True, kw_only=True)
class SteerSampler:
    """Eq. (4): X_new = X_nearest + eps (w e_goal + (1 - w) e_rand); w = 0 is plain RRT*
    (X_new = X_rand when it is closer than eps)."""

    inner: Sampler
    step_m: float
    omega: float

    def propose(self, tree: Tree, state: SampleState, rng: np.random.Generator,
                count: int) -> FloatArray:
        x_rand = self.inner.propose(tree, state, rng, count)
        P = tree.pos[: tree.n]
        d = x_rand[:, None, :] - P[None, :, :]
        i = np.argmin(np.einsum("bij,bij->bi", d, d), axis=1)  # NaN rows pick 0; stay NaN
        near = P[i]
        e_rand = x_rand - near
        n_rand = np.maximum(np.linalg.norm(e_rand, axis=1), 1e-9)
        if self.omega == 0.0:
            x = near + e_rand * np.minimum(1.0, self.step_m / n_rand)[:, None]
        else:
            e_goal = tree.problem.goal - near
            n_goal = np.maximum(np.linalg.norm(e_goal, axis=1), 1e-9)
            direction = (self.omega * e_goal / n_goal[:, None]
                         + (1.0 - self.omega) * e_rand / n_rand[:, None])
            x = near + self.step_m * direction
        return _box_filter(tree.problem, x)
