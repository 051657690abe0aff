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

from gcs.planning import kernels
from gcs.planning.params import PlannerParams
from gcs.planning.problem import Problem
from gcs.planning.tree import Tree

FloatArray = NDArray[np.float64]

__all__ = [
    "CentroidBiasSampler",
    "ClimbFlattened",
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

    def __post_init__(self) -> None:
        # Own writable float64 copies (the kernels take them; read-only arrays would make
        # numba compile a second specialisation).
        object.__setattr__(self, "f1", np.array(self.f1, dtype=np.float64))
        object.__setattr__(self, "f2", np.array(self.f2, dtype=np.float64))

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
    pool: FloatArray = field(default_factory=lambda: np.zeros(0))
    """Uniforms in [0, 1) drawn from ``rng`` in blocks (numpy calls are costly on the
    planner's tiny batches); ``pool[at:]`` are unused."""
    at: int = 0

    def refill(self, rng: np.random.Generator, k: int) -> None:
        """Replace the pool by a fresh block of at least ``k`` uniforms."""
        self.pool = rng.random(max(2048, k))
        self.at = 0

    def uniforms(self, rng: np.random.Generator, k: int) -> FloatArray:
        """k uniforms in [0, 1) from ``rng`` (a view of the pool)."""
        if self.at + k > self.pool.shape[0]:
            self.refill(rng, k)
        out: FloatArray = self.pool[self.at:self.at + k]
        self.at += k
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
            members = rng.choice(n, size=min(p.m, n), replace=False)  # robustness addition
        else:
            members = np.arange(max(0, n - p.m), n)  # X_center: the last m nodes
        x_new = np.empty((count, 3))
        while True:  # X_random in the ball (r), moved towards X_end by l <= L0 (fig. 4)
            at = kernels.centroid_proposals(tree.pos, members, tree.goal, tree.box_min,
                                            tree.box_max, p.r_m, p.L0_m, state.pool,
                                            state.at, x_new)
            if at >= 0:
                state.at = at
                break
            state.refill(rng, 3 * count)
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
    spheres, cones = o.packed
    clear = kernels.point_clearance(pts, spheres, cones, o.ground)  # = clearance.point_clearance
    return MidpointTable(first=i, second=j, points=pts, clear=clear, centers=centers,
                         radii=radii)


def valid_midpoints(problem: Problem, center: FloatArray, params: PlannerParams,
                    ellipsoid: Ellipsoid | None, *, n_near: int = 6,
                    table: MidpointTable | None = None) -> FloatArray:
    """The gap midpoints between pairs of the ``n_near`` obstacles nearest to ``center`` that
    have clearance >= r_safe + track_margin (the ground included) and lie in the box and in
    ``ellipsoid``: what heuristic sampling may propose. (K, 3)."""
    t = table if table is not None else midpoint_table(problem)
    if t.points.shape[0] == 0:
        return np.zeros((0, 3))
    surf = np.linalg.norm(t.centers - center, axis=1) - t.radii
    near = np.zeros(surf.shape[0], dtype=bool)
    near[np.argsort(surf)[: max(2, n_near)]] = True
    ok = near[t.first] & near[t.second] & (t.clear >= params.required_clearance_m)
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

    Only midpoints with clearance >= r_safe + track_margin, inside the box and inside the
    current ellipsoid are proposed (:func:`valid_midpoints`); NaN rows if there is none.
    The table of all pairwise midpoints is built once per tree (the obstacles do not move
    during a plan).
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
            t: MidpointTable = tree.midpoints
            e = state.ellipsoid
            f1, f2, L = (e.f1, e.f2, e.L) if e is not None else (center, center, math.inf)
            # valid_midpoints (the numpy reference) in one kernel call
            valid = kernels.valid_midpoints(t.centers, t.radii, t.first, t.second, t.points,
                                            t.clear, center, self.n_near,
                                            self.params.required_clearance_m, tree.box_min,
                                            tree.box_max, f1, f2, L)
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
        u = state.uniforms(rng, count)
        if kernels.count_below(u, self.p0):
            use = u <= self.p0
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
class ClimbFlattened:
    """Proposals of ``inner`` flattened for a flight-path angle limit (addition to
    algorithm 1 for ``max_climb_deg``): with X_center the centroid of the last m nodes and
    z_ref(x) the height of the line X_center -> X_end at x's horizontal progress along it,
    z <- z_ref + tan(gamma_max) (z - z_ref). A proposal about a step from the frontier then
    lies within about gamma_max of it instead of being rejected as too steep. NaN rows stay
    NaN; heights stay between z and z_ref, so inside the box."""

    inner: Sampler
    factor: float
    """tan(max_climb_deg), at most 1."""
    m: int

    def propose(self, tree: Tree, state: SampleState, rng: np.random.Generator,
                count: int) -> FloatArray:
        X = np.array(self.inner.propose(tree, state, rng, count), dtype=np.float64)
        n = tree.n
        c = tree.pos[max(0, n - self.m):n].mean(axis=0)
        g = tree.goal
        h = g[:2] - c[:2]
        hh = float(h @ h)
        s = np.clip((X[:, :2] - c[:2]) @ h / max(hh, 1e-9), 0.0, 1.0)
        z_ref = c[2] + (g[2] - c[2]) * s
        X[:, 2] = z_ref + self.factor * (X[:, 2] - z_ref)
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
            kernels.ellipsoid_filter(X, e.f1, e.f2, e.L)  # |x - f1| + |x - f2| <= L
        return X


@dataclass(frozen=True, kw_only=True)
class UniformBoxSampler:
    """X_rand uniform in the flight box."""

    def propose(self, tree: Tree, state: SampleState, rng: np.random.Generator,
                count: int) -> FloatArray:
        out: FloatArray = rng.uniform(tree.box_min, tree.box_max,
                                      size=(count, 3))
        return out


@dataclass(frozen=True, kw_only=True)
class EllipsoidSampler:
    """X_rand uniform in the current ellipsoid (outside the box: NaN)."""

    def propose(self, tree: Tree, state: SampleState, rng: np.random.Generator,
                count: int) -> FloatArray:
        e = state.ellipsoid
        if e is None:
            return UniformBoxSampler().propose(tree, state, rng, count)
        # Ellipsoid.sample (same draws, same formula) with the box filter, in one kernel.
        out: FloatArray = kernels.ellipsoid_samples(rng.standard_normal((count, 3)),
                                                    rng.random(count), e.f1, e.f2, e.L,
                                                    tree.box_min, tree.box_max)
        return out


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
        out: FloatArray = kernels.steer_proposals(
            np.ascontiguousarray(x_rand), tree.pos, tree.n, tree.goal, self.step_m,
            self.omega, tree.box_min, tree.box_max)
        return out
