"""Scene scaling for real SITL planes (issue 10 item 5; pure numpy).

The scenes of SPEC §5 are sized for the paper's 100 m/s aircraft, whose guidance turns on a
radius R_t = 399.7 m (``paper-100``). A real SITL plane turns tighter and flies slower
(ArduPlane SITL 24 m/s, R_t = 300 m; the PX4 SIH plane 13 m/s, R_t = 89.4 m), so its
scene is the paper's scaled by k. The clearances do **not** scale: r_safe = 2 d_min (50 m:
the leader), R / 2 >= d_min (25 m: the followers), 10 m between vehicles (SPEC §6), plus
the ground station's track margin m (guidance bound + the output's slot-error allowance).
So a plain k-scaling would crowd the scene: the planner sees every obstacle inflated by
c = r_safe + m, the same in metres in a scene k times smaller.

The map chosen here keeps the *planning problem* similar instead: the configuration space
the planner searches (obstacles inflated by c, the ground z >= c) of the scaled scene is the
paper scene's configuration space (inflated by c_ref, the paper mission's own r_safe + m)
scaled by k. With the affine point map

    p' = k p + dz e_z,           dz = c - k c_ref                                (S1)

distances to inflated surfaces scale: sdf'(p') - c = k (sdf(p) - c_ref), exactly for

- spheres: centre' = k centre + dz e_z, radius' = k (R + c_ref) - c;                (S2)
- the ground z = 0: z' - c = k (z - c_ref) is (S1)'s z component;
- cones (base on z = 0, half angle alpha, tan alpha = a / h): same half angle, apex
  raised so that the inflated apexes map, h' + c / sin alpha = k (h + c_ref / sin alpha) + dz,
  a' = h' tan alpha (the inflated cone's side is the cone's side offset by c, its apex
  c / sin alpha higher; exact for the side, not for the rounded tip);               (S3)

the start and goal by (S1), the goal radius by k, the box corners by (S1) with the floor
kept at z = 0. Hence a path the paper aircraft could fly through the paper scene maps to a
path through the scaled scene with the same clearance margins over c, at k times the
turn radius. An obstacle whose scaled size would be <= 0 is dropped (counted).

The factor (:func:`scale_factor`): k = max(k_turn, k_fit), k_turn = R_t(real) / R_t(paper),
and k_fit = c / (R_sphere / 2 + c_ref) the smallest k at which every sphere keeps at least
half its plainly scaled radius (k R / 2 by S2): below it the obstacles shrink to pins inside
their absolute clearances. A plane turning tighter than k_fit needs still flies the larger
scene (only longer). ArduPlane SITL (``arduplane-sitl``, ``ardupilot-plane`` output, c =
78.25 m, c_ref = 85.04 m): k_turn 0.751, k_fit 0.423 -> k = 0.751, dz = 14.4 m, spheres
135.7 m, box 1876 x 1876 x 615 m; PX4 SIH (``px4-sih-plane``, ``px4-plane``, c = 112.9 m,
c_ref = 125.0 m): k_turn 0.224, k_fit 0.502 -> k = 0.502, spheres 50.2 m, box 1254 m;
ArduCopter (``copter``, ``velocity``, c = 52.5 m, c_ref = 66.0 m): k_turn 0.031, k_fit
0.316 -> 0.316, spheres 31.6 m, box 790 m. The paper's own airframe: k = 1, dz = 0, the
identity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from gcs.clearance import ObstacleSet
from gcs.scene import Scene

if TYPE_CHECKING:
    from agent.config import MissionConfig

__all__ = ["SceneScaling", "scale_factor", "scale_point", "scale_scene", "scaling_for"]

PAPER_SPHERE_RADIUS_M = 200.0
"""The sphere radius of the SPEC §5 scenes, m (``SceneConfig.sphere_radius_m``)."""


@dataclass(frozen=True, kw_only=True)
class SceneScaling:
    """The map (S1)-(S3) from a paper scene to a scaled one."""

    k: float
    """Scale factor of lengths (> 0)."""
    clearance_m: float
    """c: the scaled mission's planning clearance r_safe + track margin, m."""
    clearance_ref_m: float
    """c_ref: the paper mission's planning clearance (the same r_safe and output margin with
    the paper's guidance bound), m."""

    def __post_init__(self) -> None:
        for name in ("k", "clearance_m", "clearance_ref_m"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0 or (name == "k" and v <= 0):
                raise ValueError(f"SceneScaling.{name}={v} must be finite and "
                                 f"{'> 0' if name == 'k' else '>= 0'}")

    @property
    def dz_m(self) -> float:
        """The vertical shift dz = c - k c_ref of (S1), m."""
        return self.clearance_m - self.k * self.clearance_ref_m

    @property
    def identity(self) -> bool:
        return self.k == 1.0 and self.dz_m == 0.0


def scale_factor(*, turn_radius_m: float, turn_radius_ref_m: float, clearance_m: float,
                 clearance_ref_m: float,
                 sphere_radius_ref_m: float = PAPER_SPHERE_RADIUS_M) -> float:
    """k = max(R_t / R_t,ref, c / (R_sphere / 2 + c_ref)) (module docstring)."""
    for name, v in (("turn_radius_m", turn_radius_m), ("turn_radius_ref_m", turn_radius_ref_m),
                    ("sphere_radius_ref_m", sphere_radius_ref_m)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name}={v} must be finite and > 0")
    if not (math.isfinite(clearance_m) and math.isfinite(clearance_ref_m)
            and clearance_m >= 0 and clearance_ref_m >= 0):
        raise ValueError(f"clearances must be finite and >= 0, got {clearance_m}, "
                         f"{clearance_ref_m}")
    k_turn = turn_radius_m / turn_radius_ref_m
    k_fit = clearance_m / (0.5 * sphere_radius_ref_m + clearance_ref_m)
    return float(max(k_turn, k_fit))


def scale_point(p: np.ndarray, s: SceneScaling) -> np.ndarray:
    """(S1) for points (..., 3)."""
    q = s.k * np.asarray(p, dtype=np.float64)
    q[..., 2] += s.dz_m
    return q


def scale_scene(scene: Scene, s: SceneScaling) -> tuple[Scene, int]:
    """The scaled scene and how many obstacles were dropped (scaled size <= 0)."""
    if s.identity:
        return scene, 0
    o = scene.obstacles
    c, cr, k = s.clearance_m, s.clearance_ref_m, s.k
    radii = k * (o.sphere_radii + cr) - c                                  # (S2)
    keep_s = radii > 0.0
    centers = scale_point(o.sphere_centers, s)[keep_s]
    h = np.asarray(o.cone_heights, dtype=np.float64)
    a = np.asarray(o.cone_base_radii, dtype=np.float64)
    sin_a = a / np.hypot(a, h)                                             # (S3)
    h2 = k * (h + cr / sin_a) + s.dz_m - c / sin_a
    keep_c = h2 > 0.0
    a2 = h2 * a / h
    obs = ObstacleSet(sphere_centers=centers.reshape(-1, 3),
                      sphere_radii=radii[keep_s],
                      cone_base_centers=(k * np.asarray(o.cone_base_centers))[keep_c]
                      .reshape(-1, 2),
                      cone_base_radii=a2[keep_c], cone_heights=h2[keep_c],
                      ground_z=o.ground_z)
    lo = scale_point(scene.bounds_min, s)
    lo[2] = scene.bounds_min[2] * k
    out = replace(scene, bounds_min=lo, bounds_max=scale_point(scene.bounds_max, s),
                  start=scale_point(scene.start, s), goal=scale_point(scene.goal, s),
                  goal_radius=scene.goal_radius * k, obstacles=obs)
    return out, int((~keep_s).sum() + (~keep_c).sum())


PAPER_AIRFRAME = "paper-100"
"""The airframe preset the scenes are sized for."""


def scaling_for(config: MissionConfig, k: float | None = None) -> SceneScaling:
    """The scaling of an agents' mission config (:class:`agent.config.MissionConfig`):
    k (unless given) from its leader's guidance turn radius against ``paper-100``'s at the
    same control period (:func:`scale_factor`), c = its planner's r_safe + track margin
    (:func:`gcs.mission_config.derive_mission`), c_ref the same with the paper's guidance
    bound. The paper's own airframe with k unset or 1: the identity."""
    from agent.config import AIRFRAME_PRESETS
    from agent.roles import guidance_params_for
    from gcs.mission_config import derive_mission
    from gcs.mission_flight import guidance_bound_m, guidance_turn_radius_m

    mission = derive_mission(config)
    g = mission.vehicles.guidance
    paper = AIRFRAME_PRESETS[PAPER_AIRFRAME]
    g_ref = guidance_params_for(paper.to_params(), paper.cruise_m_s,
                                paper.climb_rate_max_m_s, mission.vehicles.dt_control)
    planner = mission.planner
    assert planner is not None  # derive_mission always sets it
    c = float(planner.r_safe_m) + float(planner.track_margin_m)
    c_ref = c - guidance_bound_m(g) + guidance_bound_m(g_ref)
    r_t, r_ref = guidance_turn_radius_m(g), guidance_turn_radius_m(g_ref)
    if abs(c - c_ref) < 1e-9 and (k == 1.0 or (k is None and abs(r_t - r_ref) < 1e-9)):
        return SceneScaling(k=1.0, clearance_m=c, clearance_ref_m=c)
    if k is not None:
        return SceneScaling(k=k, clearance_m=c, clearance_ref_m=c_ref)
    k = scale_factor(turn_radius_m=r_t, turn_radius_ref_m=r_ref, clearance_m=c,
                     clearance_ref_m=c_ref)
    return SceneScaling(k=k, clearance_m=c, clearance_ref_m=c_ref)
