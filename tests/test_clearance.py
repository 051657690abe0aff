"""Clearance: exact closed forms against brute force and against python-fcl."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.clearance import (
    ObstacleSet,
    point_clearance,
    point_cone_sdf,
    point_sphere_sdf,
    segment_clearance,
    segment_clearance_lb,
    segment_cone_sdf,
    segment_sphere_sdf,
)
from gcs.clearance_fcl import fcl_objects, point_distance_fcl, segment_distance_fcl
from gcs.planning import kernels
from gcs.scene import make_scene

TOL = 0.01


def _obstacles(seed: int, ground_z: float | None = None) -> ObstacleSet:
    rng = np.random.default_rng(seed)
    return ObstacleSet(
        sphere_centers=rng.uniform([0, 0, 0], [2500, 2500, 800], (6, 3)),
        sphere_radii=rng.uniform(100, 250, 6),
        cone_base_centers=rng.uniform(0, 2500, (5, 2)),
        cone_base_radii=rng.uniform(100, 450, 5),
        cone_heights=rng.uniform(100, 700, 5),
        ground_z=ground_z,
    )


def _ground_of(seed: int) -> float | None:
    """Half the kernel tests run with a ground plane (z = 0 or 40 m), half without."""
    return None if seed % 2 == 0 else 40.0 * (seed // 2)


def _brute_cone_point(p: np.ndarray, bx: float, by: float, a: float, h: float) -> float:
    """Distance to the cone surface by dense sampling of the (rho, z) boundary."""
    rho = float(np.hypot(p[0] - bx, p[1] - by))
    s = np.linspace(0, 1, 50_001)
    slant = np.column_stack([a * (1 - s), h * s])
    base = np.column_stack([a * s, np.zeros_like(s)])
    pts = np.vstack([slant, base])
    d = float(np.min(np.hypot(pts[:, 0] - rho, pts[:, 1] - p[2])))
    inside = p[2] >= 0 and h * rho + a * p[2] <= a * h
    return -d if inside else d


def test_point_sdf_against_brute_force_inside_and_outside() -> None:
    o = _obstacles(1)
    rng = np.random.default_rng(2)
    pts = np.vstack([rng.uniform([0, 0, 0], [2500, 2500, 800], (40, 3)),
                     np.column_stack([o.cone_base_centers + rng.normal(0, 60, (5, 2)),
                                      o.cone_heights * 0.3])])  # some points inside cones
    got = point_cone_sdf(pts, o)
    for i, p in enumerate(pts):
        for c in range(o.n_cones):
            want = _brute_cone_point(p, *o.cone_base_centers[c], o.cone_base_radii[c],
                                     o.cone_heights[c])
            assert got[i, c] == pytest.approx(want, abs=0.02)
    assert np.any(got < 0)  # the inside cases were exercised
    sph = point_sphere_sdf(pts, o.sphere_centers, o.sphere_radii)
    want = np.linalg.norm(pts[:, None] - o.sphere_centers[None], axis=2) - o.sphere_radii
    np.testing.assert_allclose(sph, want, atol=1e-9)


def test_point_distance_matches_fcl_outside() -> None:
    o = _obstacles(3)
    objects = fcl_objects(o)
    rng = np.random.default_rng(4)
    pts = rng.uniform([0, 0, 0], [2500, 2500, 800], (60, 3))
    ours = np.hstack([point_sphere_sdf(pts, o.sphere_centers, o.sphere_radii),
                      point_cone_sdf(pts, o)])
    for i, p in enumerate(pts):
        ref = point_distance_fcl(p, objects)
        outside = ours[i] > 1.0
        np.testing.assert_allclose(ours[i][outside], ref[outside], atol=0.05)


def _brute_segment(a: np.ndarray, b: np.ndarray, o: ObstacleSet) -> np.ndarray:
    t = np.linspace(0, 1, 20_001)[:, None]
    pts = a + t * (b - a)
    return np.hstack([point_sphere_sdf(pts, o.sphere_centers, o.sphere_radii).min(axis=0),
                      point_cone_sdf(pts, o).min(axis=0)])


@pytest.mark.parametrize("seed", range(4))
def test_segment_sdf_against_brute_force(seed: int) -> None:
    o = _obstacles(seed)
    rng = np.random.default_rng(100 + seed)
    a = rng.uniform([0, 0, 0], [2500, 2500, 800], (40, 3))
    b = np.clip(a + rng.normal(0, 500, (40, 3)), [0, 0, 0], [2500, 2500, 800])
    ours = np.hstack([segment_sphere_sdf(a, b, o.sphere_centers, o.sphere_radii),
                      segment_cone_sdf(a, b, o, tol_m=TOL)])
    for i in range(a.shape[0]):
        brute = _brute_segment(a[i], b[i], o)
        step = np.linalg.norm(b[i] - a[i]) / 20_000
        # ours is attained on the segment (>= true min) and within TOL of it; brute force
        # is >= true min by at most half a sampling step.
        assert np.all(ours[i] <= brute + TOL + 1e-9)
        assert np.all(ours[i] >= brute - step - 1e-9)


def test_segment_distance_matches_fcl() -> None:
    s = make_scene("complex", 5)
    o = s.obstacles
    objects = fcl_objects(o)
    rng = np.random.default_rng(6)
    a = rng.uniform(s.bounds_min, s.bounds_max, (40, 3))
    b = np.clip(a + rng.normal(0, 400, (40, 3)), s.bounds_min, s.bounds_max)
    ours = np.hstack([segment_sphere_sdf(a, b, o.sphere_centers, o.sphere_radii),
                      segment_cone_sdf(a, b, o, tol_m=TOL)])
    checked = 0
    for i in range(a.shape[0]):
        ref = segment_distance_fcl(a[i], b[i], objects)
        outside = ours[i] > 1.0
        checked += int(outside.sum())
        np.testing.assert_allclose(ours[i][outside], ref[outside], atol=0.05)
    assert checked > 500


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=6, max_size=6), st.integers(0, 3))
def test_lower_bound_is_below_exact_and_cap_clips(u: list[float], seed: int) -> None:
    o = _obstacles(seed)
    lo, hi = np.array([0, 0, 0.0]), np.array([2500, 2500, 800.0])
    a = lo + np.array(u[:3]) * (hi - lo)
    b = lo + np.array(u[3:]) * (hi - lo)
    exact = segment_clearance(a, b, o, tol_m=TOL)
    lb = segment_clearance_lb(a, b, o)
    assert lb[0] <= exact[0] + 1e-6
    capped = segment_clearance(a, b, o, cap_m=100.0, tol_m=TOL)
    assert capped[0] == pytest.approx(min(exact[0], 100.0), abs=TOL)
    assert segment_clearance_lb(a, b, o, cap_m=100.0)[0] <= min(exact[0], 100.0) + 1e-6


def test_lower_bound_is_usually_exact() -> None:
    s = make_scene("complex", 9)
    rng = np.random.default_rng(9)
    a = rng.uniform(s.bounds_min, s.bounds_max, (500, 3))
    b = rng.uniform(s.bounds_min, s.bounds_max, (500, 3))
    exact = segment_clearance(a, b, s.obstacles, cap_m=200.0, tol_m=TOL)
    lb = segment_clearance_lb(a, b, s.obstacles, cap_m=200.0)
    assert np.all(lb <= exact + 1e-6)
    assert np.mean(exact - lb <= TOL + 1e-9) > 0.8


def test_point_clearance_and_empty_sets() -> None:
    empty = ObstacleSet()
    assert point_clearance(np.zeros(3), empty)[0] == np.inf
    assert segment_clearance(np.zeros(3), np.ones(3), empty, cap_m=5.0)[0] == 5.0
    with pytest.raises(ValueError, match="non-finite"):
        ObstacleSet(sphere_centers=[[np.nan, 0, 0]], sphere_radii=[1.0])
    with pytest.raises(ValueError, match="radii"):
        ObstacleSet(sphere_centers=[[0, 0, 0]], sphere_radii=[1.0, 2.0])


# ------------------------------------------------------ numba kernels vs the numpy forms


def _random_segments(rng: np.random.Generator, m: int) -> tuple[np.ndarray, np.ndarray]:
    a = rng.uniform([0, 0, 0], [2500, 2500, 800], (m, 3))
    b = a + rng.normal(0.0, 500.0, (m, 3))
    b[: m // 10] = a[: m // 10]  # some degenerate segments (points)
    return a, b


@pytest.mark.parametrize("seed", range(4))
def test_kernel_lower_bound_matches_numpy(seed: int) -> None:
    o = _obstacles(seed, _ground_of(seed))
    spheres, cones = o.packed
    a, b = _random_segments(np.random.default_rng(seed), 400)
    for cap in (np.inf, 100.0):
        ref = segment_clearance_lb(a, b, o, cap_m=cap)
        got = kernels.segment_clearance_lb_pairs(a, b, spheres, cones, o.ground, cap, -np.inf)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6)
    # With a floor the kernel may stop early, but only below the floor.
    ref = segment_clearance_lb(a, b, o)
    got = kernels.segment_clearance_lb_pairs(a, b, spheres, cones, o.ground, np.inf, 50.0)
    above = ref >= 50.0
    np.testing.assert_allclose(got[above], ref[above], rtol=0, atol=1e-6)
    assert np.all(got[~above] < 50.0)


@pytest.mark.parametrize("seed", range(4))
def test_kernel_exact_clearance_matches_numpy(seed: int) -> None:
    o = _obstacles(seed, _ground_of(seed))
    spheres, cones = o.packed
    g = o.ground
    a, b = _random_segments(np.random.default_rng(10 + seed), 400)
    ref = segment_clearance(a, b, o, tol_m=TOL)
    got = kernels.segment_clearance_pairs(a, b, spheres, cones, g, np.inf, TOL)
    # Both are attained values within TOL above the true minimum.
    np.testing.assert_allclose(got, ref, rtol=0, atol=TOL + 1e-9)
    capped = kernels.segment_clearance_pairs(a, b, spheres, cones, g, 150.0, TOL)
    np.testing.assert_allclose(capped, np.minimum(ref, 150.0), rtol=0, atol=TOL + 1e-9)
    assert np.all(kernels.segment_clearance_lb_pairs(a, b, spheres, cones, g, np.inf, -np.inf)
                  <= got + 1e-6)


@pytest.mark.parametrize("ground_z", [None, 0.0, 60.0])
def test_kernel_point_clearance_matches_numpy(ground_z: float | None) -> None:
    o = _obstacles(5, ground_z)
    spheres, cones = o.packed
    p = np.random.default_rng(5).uniform([0, 0, -50], [2500, 2500, 800], (500, 3))
    np.testing.assert_allclose(kernels.point_clearance(p, spheres, cones, o.ground),
                               point_clearance(p, o), rtol=0, atol=1e-9)
    e_s, e_c = ObstacleSet().packed
    inf = -np.inf
    assert kernels.point_clearance(p[:2], e_s, e_c, inf).tolist() == [np.inf, np.inf]
    assert kernels.segment_clearance_pairs(p[:2], p[2:4], e_s, e_c, inf, 5.0, TOL).tolist() == [
        5.0, 5.0]


def test_ground_is_an_obstacle_surface() -> None:
    """With a ground plane, clearance is min(obstacle sdf, z - ground_z) for points and the
    dense minimum along segments (exact: the ground distance is linear along a segment)."""
    g = 30.0
    bare = _obstacles(7)
    o = _obstacles(7, g)
    rng = np.random.default_rng(7)
    p = rng.uniform([0, 0, -40], [2500, 2500, 800], (300, 3))
    np.testing.assert_allclose(point_clearance(p, o),
                               np.minimum(point_clearance(p, bare), p[:, 2] - g), atol=1e-9)
    a, b = _random_segments(rng, 60)
    t = np.linspace(0.0, 1.0, 2001)[:, None]
    dense = np.array([point_clearance(x + t * (y - x), o).min() for x, y in zip(a, b,
                                                                               strict=True)])
    exact = segment_clearance(a, b, o, tol_m=TOL)
    lb = segment_clearance_lb(a, b, o)
    # The exact value is attained on the segment; dense sampling of 2001 points over at
    # most ~2 km misses the minimum by at most the half spacing (~0.5 m).
    assert np.all(exact >= dense - 1.0) and np.all(exact <= dense + TOL + 1e-6)
    assert np.all(lb <= exact + 1e-6)
    low = np.minimum(a[:, 2], b[:, 2]) - g
    assert np.all(exact <= low + 1e-9) and np.all(lb <= low + 1e-9)
    # A segment skimming the ground far from everything reads its height above it.
    far = ObstacleSet(ground_z=0.0)
    s = segment_clearance(np.array([[0.0, 0.0, 80.0]]), np.array([[900.0, 0.0, 45.0]]), far)
    assert s[0] == pytest.approx(45.0)
    with pytest.raises(ValueError, match="ground_z"):
        ObstacleSet(ground_z=float("nan"))
