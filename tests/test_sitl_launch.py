"""Real SITL in the loop (issue 10 item 5): the scene scaling (:mod:`gcs.sitl_scene`, pure)
and the launcher's SITL plumbing (:mod:`gcs.sitl`), the latter with stand-in binaries
(``tests/sitl_standin.py``: the ArduPlane / PX4 SITL command lines, ``swarm-sim`` on the
ports and system id real SITL would use) and, marked ``real_sitl`` (deselected by
default), a short demo with the user's binaries."""

from __future__ import annotations

import numpy as np
import pytest

from agent.config import parse_config
from gcs import launcher as lch
from gcs.clearance import point_clearance
from gcs.mission_config import derive_mission, mission_scene
from gcs.sitl_scene import SceneScaling, scale_factor, scale_point, scale_scene, scaling_for


def _cfg(output: str, airframe: str):  # type: ignore[no-untyped-def]
    return parse_config(lch.mission_dict(n_followers=4, swarm="t", output=output,
                                         airframe=airframe))


def test_paper_airframe_is_the_identity() -> None:
    cfg = _cfg("ardupilot-plane", "paper-100")
    s = scaling_for(cfg)
    assert s.identity
    scene = mission_scene("complex", 0, derive_mission(cfg))
    assert scale_scene(scene, s)[0] is scene


@pytest.mark.parametrize(("output", "airframe", "k_min", "k_max"), [
    # k_turn = R_t / 399.7 m: ArduPlane SITL 300 m -> 0.75; PX4 SIH 89 m -> 0.22 is below
    # k_fit = c / (100 + c_ref) (c ~ 113 m with the px4-plane allowance) ~ 0.5
    ("ardupilot-plane", "arduplane-sitl", 0.74, 0.76),
    ("px4-plane", "px4-sih-plane", 0.45, 0.55),
    ("velocity", "copter", 0.25, 0.35),
])
def test_scale_factor_per_airframe(output: str, airframe: str, k_min: float,
                                   k_max: float) -> None:
    s = scaling_for(_cfg(output, airframe))
    assert k_min < s.k < k_max
    # every sphere keeps at least half its plainly scaled radius (k_fit's definition)
    assert s.k * (200.0 + s.clearance_ref_m) - s.clearance_m >= 0.5 * s.k * 200.0 - 1e-9


def test_configuration_space_is_the_paper_scaled() -> None:
    """sdf'(p') - c = k (sdf(p) - c_ref) for spheres and the ground, and for the cones'
    sides (their rounded tips and base rims are not mapped exactly)."""
    cfg = _cfg("ardupilot-plane", "arduplane-sitl")
    s = scaling_for(cfg)
    scene = mission_scene("complex", 3, derive_mission(cfg))
    scaled, dropped = scale_scene(scene, s)
    assert dropped == 0
    rng = np.random.default_rng(7)
    p = rng.uniform(scene.bounds_min, scene.bounds_max, (4000, 3))
    q = scale_point(p, s)
    o = scene.obstacles
    from gcs.clearance import ObstacleSet

    spheres = ObstacleSet(sphere_centers=o.sphere_centers, sphere_radii=o.sphere_radii,
                          ground_z=o.ground_z)
    o2 = scaled.obstacles
    spheres2 = ObstacleSet(sphere_centers=o2.sphere_centers, sphere_radii=o2.sphere_radii,
                           ground_z=o2.ground_z)
    lhs = point_clearance(q, spheres2) - s.clearance_m
    rhs = s.k * (point_clearance(p, spheres) - s.clearance_ref_m)
    assert np.max(np.abs(lhs - rhs)) < 1e-6
    # cones: points whose nearest point is on the side, 0.1-0.9 of the way up, < 100 m out
    for i in range(o.n_cones):
        one = ObstacleSet(cone_base_centers=o.cone_base_centers[i:i + 1],
                          cone_base_radii=o.cone_base_radii[i:i + 1],
                          cone_heights=o.cone_heights[i:i + 1])
        one2 = ObstacleSet(cone_base_centers=o2.cone_base_centers[i:i + 1],
                           cone_base_radii=o2.cone_base_radii[i:i + 1],
                           cone_heights=o2.cone_heights[i:i + 1])
        a, h = float(o.cone_base_radii[i]), float(o.cone_heights[i])
        t = rng.uniform(0.1, 0.9, 200)
        out = rng.uniform(0.0, 100.0, 200)
        phi = rng.uniform(0.0, 2 * np.pi, 200)
        norm = np.array([h, a]) / np.hypot(a, h)  # outward normal of the side in (r, z)
        r = a * (1 - t) + out * norm[0]
        z = h * t + out * norm[1]
        pc = np.stack([o.cone_base_centers[i, 0] + r * np.cos(phi),
                       o.cone_base_centers[i, 1] + r * np.sin(phi), z], axis=1)
        lhs = point_clearance(scale_point(pc, s), one2) - s.clearance_m
        rhs = s.k * (point_clearance(pc, one) - s.clearance_ref_m)
        assert np.max(np.abs(lhs - rhs)) < 0.01  # the cone distance is solved to ~1 mm
    # start, goal, box
    assert np.allclose(scaled.start, scale_point(scene.start, s))
    assert np.allclose(scaled.goal, s.k * scene.goal + [0, 0, s.dz_m])
    assert scaled.goal_radius == pytest.approx(s.k * scene.goal_radius)
    assert scaled.bounds_min[2] == 0.0
    assert scaled.bounds_max[0] == pytest.approx(2500.0 * s.k)


def test_absolute_clearances_fit_the_scaled_start() -> None:
    """The leader's start keeps the mission's clearance c from every scaled obstacle and
    the ground (it kept c_ref in the paper scene: the map keeps C-clearance >= 0)."""
    for output, airframe in (("ardupilot-plane", "arduplane-sitl"),
                             ("px4-plane", "px4-sih-plane")):
        cfg = _cfg(output, airframe)
        s = scaling_for(cfg)
        scene = mission_scene("complex", 0, derive_mission(cfg))
        scaled, _ = scale_scene(scene, s)
        c0 = float(point_clearance(scene.start[None], scene.obstacles)[0])
        c1 = float(point_clearance(scaled.start[None], scaled.obstacles)[0])
        assert c0 >= s.clearance_ref_m
        assert c1 - s.clearance_m == pytest.approx(s.k * (c0 - s.clearance_ref_m), abs=1e-6)


def test_bad_scaling_input_is_refused() -> None:
    with pytest.raises(ValueError, match="k"):
        SceneScaling(k=0.0, clearance_m=50.0, clearance_ref_m=50.0)
    with pytest.raises(ValueError, match="turn_radius_m"):
        scale_factor(turn_radius_m=float("nan"), turn_radius_ref_m=400.0, clearance_m=50.0,
                     clearance_ref_m=50.0)
    with pytest.raises(ValueError, match="clearances"):
        scale_factor(turn_radius_m=300.0, turn_radius_ref_m=400.0, clearance_m=-1.0,
                     clearance_ref_m=50.0)
