"""Scenes of SPEC §5: seeded, reproducible, start and goal free; dynamic changes."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from gcs.clearance import point_clearance
from gcs.scene import ENV_SPHERES, SceneConfig, SceneError, make_scene, step


@pytest.mark.parametrize("env", sorted(ENV_SPHERES))
def test_scene_is_seeded_and_reproducible(env: str) -> None:
    a = make_scene(env, 7)
    b = make_scene(env, 7)
    c = make_scene(env, 8)
    assert a.to_dict() == b.to_dict()
    assert a.to_dict() != c.to_dict()


@pytest.mark.parametrize("env", sorted(ENV_SPHERES))
@pytest.mark.parametrize("seed", range(10))
def test_scene_matches_spec(env: str, seed: int) -> None:
    s = make_scene(env, seed)
    o = s.obstacles
    assert o.n_spheres == ENV_SPHERES[env]
    assert o.n_cones == 8
    np.testing.assert_allclose(o.sphere_radii, 200.0)
    assert np.all(o.sphere_centers >= s.bounds_min) and np.all(o.sphere_centers <= s.bounds_max)
    assert np.all(o.cone_base_centers >= 0) and np.all(o.cone_base_centers <= 2500)
    np.testing.assert_allclose(s.start, [50, 50, 150])
    np.testing.assert_allclose(s.goal, [2400, 2400, 250])
    assert s.goal_radius == 100.0
    # No obstacle covers the start or the target: surfaces keep >= keep_out_m away.
    clear = point_clearance(np.vstack([s.start, s.goal]), o)
    assert np.all(clear >= SceneConfig().keep_out_m - 1e-9)


@pytest.mark.parametrize(("env", "share"), [("simple", 6.70), ("general", 10.05),
                                            ("complex", 13.40)])
def test_sphere_volume_share_is_the_papers(env: str, share: float) -> None:
    """The generated scenes' spheres, over their own box, make the paper's volume share
    (nominal: sum of 4/3 pi r^3, as the paper counts it); the volume they really cover in
    the box (Monte Carlo, 40000 points) cannot exceed it (overlaps and parts outside the
    box only remove volume) and the ground of every scene is the box floor."""
    rng = np.random.default_rng(0)
    for seed in range(5):
        s = make_scene(env, seed)
        o = s.obstacles
        box = float(np.prod(s.bounds_max - s.bounds_min))
        nominal = 100.0 * float(np.sum(4.0 / 3.0 * np.pi * o.sphere_radii**3)) / box
        assert nominal == pytest.approx(share, abs=0.005), (env, seed)
        pts = rng.uniform(s.bounds_min, s.bounds_max, (40_000, 3))
        d = np.linalg.norm(pts[:, None, :] - o.sphere_centers[None], axis=2)
        covered = 100.0 * float(np.mean(np.any(d <= o.sphere_radii[None], axis=1)))
        sigma = 100.0 * math.sqrt(share / 100 * (1 - share / 100) / pts.shape[0])
        assert covered <= nominal + 4 * sigma, (env, seed, covered)
        assert o.ground_z == float(s.bounds_min[2]) == 0.0


def test_unknown_env_is_a_clear_error() -> None:
    with pytest.raises(SceneError, match="unknown environment") as exc:
        make_scene("urban", 1)
    assert exc.value.reason == "env"


def test_bad_config_is_rejected() -> None:
    with pytest.raises(ValueError, match="start_m"):
        SceneConfig(start_m=(-1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="cone_height_m"):
        SceneConfig(cone_height_m=(300.0, 100.0))


def test_step_is_seeded_and_keeps_out_of_the_swarm() -> None:
    s = make_scene("complex", 3)
    swarm = np.array([[1200.0, 1200.0, 300.0], [1250.0, 1200.0, 300.0]])
    r1 = step(s, np.random.default_rng(5), keep_out_points=swarm, keep_out_m=250.0, sigma0=1.0)
    r2 = step(s, np.random.default_rng(5), keep_out_points=swarm, keep_out_m=250.0, sigma0=1.0)
    assert r1.scene.to_dict() == r2.scene.to_dict()
    assert r1.moved_spheres == tuple(range(20)) and r1.changed
    moved = r1.scene.obstacles
    d = np.linalg.norm(moved.sphere_centers[:, None, :] - swarm[None], axis=2) - 200.0
    assert np.all(d >= 250.0)
    # The target stays free; cones are terrain and do not move by default.
    assert point_clearance(s.goal, moved)[0] >= SceneConfig().keep_out_m
    np.testing.assert_array_equal(moved.cone_base_centers, s.obstacles.cone_base_centers)


def test_step_probability_zero_changes_nothing_and_rate_is_sigma0() -> None:
    s = make_scene("simple", 1)
    r = step(s, np.random.default_rng(0), sigma0=0.0)
    assert not r.changed and r.scene is s
    rng = np.random.default_rng(1)
    moved = sum(len(step(s, rng, sigma0=0.05).moved_spheres) for _ in range(400))
    assert 0.03 < moved / (400 * 10) < 0.07


def test_step_moving_cones_and_bad_inputs() -> None:
    s = make_scene("simple", 2)
    r = step(s, np.random.default_rng(0), sigma0=1.0, move_cones=True,
             keep_out_points=[[100.0, 100.0, 100.0]])
    assert r.moved_cones == tuple(range(8))
    # The keep-out applies to the moved obstacles (the ground, 100 m below, does not move).
    assert r.scene.obstacles.ground_z == 0.0
    no_ground = replace(r.scene.obstacles, ground_z=None)
    assert point_clearance(np.array([100.0, 100.0, 100.0]), no_ground)[0] >= 250.0 - 1e-9
    with pytest.raises(SceneError):
        step(s, np.random.default_rng(0), sigma0=1.5)
    with pytest.raises(SceneError):
        step(s, np.random.default_rng(0), keep_out_points=[[np.nan, 0.0, 0.0]])


def _digest(scene) -> str:  # type: ignore[no-untyped-def]
    import hashlib

    o = scene.obstacles
    h = hashlib.sha256()
    for arr in (o.sphere_centers, o.sphere_radii, o.cone_base_centers, o.cone_base_radii,
                o.cone_heights):
        h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


# Digests of the planning benchmark's scenes as generated before departures existed
# (commit 7b1bba3): a departure keep-out must not change a single draw without one.
BENCHMARK_DIGESTS = {
    ("simple", 0): "50a535a324273b6c", ("simple", 4): "7f17d81d3c767c2b",
    ("general", 4): "fcaa093a3d6af9ef", ("general", 13): "b41b55f8108038a4",
    ("complex", 13): "febeb9522c2da4ac", ("complex", 17): "5e5eaa22ceb725f9",
}


@pytest.mark.parametrize(("env", "seed"), sorted(BENCHMARK_DIGESTS))
def test_benchmark_scenes_are_unchanged_without_a_departure(env: str, seed: int) -> None:
    assert _digest(make_scene(env, seed)) == BENCHMARK_DIGESTS[(env, seed)]
    assert _digest(make_scene(env, seed, departure=None)) == BENCHMARK_DIGESTS[(env, seed)]


@pytest.mark.parametrize("env", sorted(ENV_SPHERES))
def test_a_departure_is_kept_clear_reproducibly(env: str) -> None:
    from gcs.clearance import segment_clearance

    dep = ((1.0, 0.0, 0.0), 622.0, 166.0)
    a, b = np.array([50.0, 50.0, 150.0]), np.array([672.0, 50.0, 150.0])
    redrawn = 0
    for seed in range(20):
        s = make_scene(env, seed, departure=dep)
        o = replace(s.obstacles, ground_z=None)  # the ground is not a drawn obstacle
        d = segment_clearance(a[None], b[None], o, cap_m=1e4, tol_m=0.05)
        assert float(d.min()) >= 166.0 - 0.05 - 1e-9, (env, seed)
        assert s.to_dict() == make_scene(env, seed, departure=dep).to_dict()
        assert s.obstacles.n_spheres == ENV_SPHERES[env] and s.obstacles.n_cones == 8
        clear = point_clearance(np.vstack([s.start, s.goal]), s.obstacles)
        assert np.all(clear >= SceneConfig().keep_out_m - 1e-9)
        plain = make_scene(env, seed)
        redrawn += s.to_dict() != plain.to_dict()
    assert redrawn > 0  # some benchmark scenes block this departure (general 4, 13 ...)


def test_a_bad_departure_is_refused() -> None:
    for dep in (((0.0, 0.0, 0.0), 600.0, 100.0), ((1.0, 0.0, 0.0), -1.0, 100.0),
                ((1.0, 0.0, 0.0), 600.0, float("nan")), ((1.0, 0.0, 0.0), 5000.0, 10.0),
                ((1.0, 0.0), 600.0, 100.0)):
        with pytest.raises(SceneError):
            make_scene("simple", 0, departure=dep)  # type: ignore[arg-type]
