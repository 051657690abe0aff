"""Optional python-fcl reference for :mod:`gcs.clearance` (tests and benchmark only).

The planner does not use it: called once per (segment, obstacle) pair from Python, fcl is
far slower than the vectorised closed forms for the planner's batch queries (see
:func:`compare_speed`; numbers in the README's planner section). fcl's Cone is centred on
its axis with the apex at +lz/2; a segment is a Capsule of (almost) zero radius.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import fcl  # type: ignore[import-untyped]
import numpy as np
from numpy.typing import NDArray

from gcs.clearance import ObstacleSet, segment_clearance, segment_clearance_lb

FloatArray = NDArray[np.float64]

__all__ = ["compare_speed", "fcl_objects", "point_distance_fcl", "segment_distance_fcl"]

_EPS_R = 1e-6


def fcl_objects(obstacles: ObstacleSet) -> list[fcl.CollisionObject]:
    """One fcl object per obstacle: spheres first, then cones."""
    out = []
    for c, r in zip(obstacles.sphere_centers, obstacles.sphere_radii, strict=True):
        out.append(fcl.CollisionObject(fcl.Sphere(float(r)), fcl.Transform(np.array(c))))
    for (bx, by), a, h in zip(obstacles.cone_base_centers, obstacles.cone_base_radii,
                              obstacles.cone_heights, strict=True):
        out.append(fcl.CollisionObject(fcl.Cone(float(a), float(h)),
                                       fcl.Transform(np.array([bx, by, h / 2.0]))))
    return out


def _distance(o1: fcl.CollisionObject, o2: fcl.CollisionObject) -> float:
    return float(fcl.distance(o1, o2, fcl.DistanceRequest(), fcl.DistanceResult()))


def point_distance_fcl(p: FloatArray, objects: list[fcl.CollisionObject]) -> FloatArray:
    """Distance from point ``p`` to each object (positive outside only)."""
    probe = fcl.CollisionObject(fcl.Sphere(_EPS_R), fcl.Transform(np.asarray(p, dtype=float)))
    return np.array([_distance(o, probe) + _EPS_R for o in objects])


def _rotation_z_to(u: FloatArray) -> FloatArray:
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, u)
    s = float(np.linalg.norm(v))
    c = float(z @ u)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / s
    out: FloatArray = np.eye(3) + s * k + (1 - c) * (k @ k)
    return out


def segment_distance_fcl(a: FloatArray, b: FloatArray,
                         objects: list[fcl.CollisionObject]) -> FloatArray:
    """Distance from segment a-b to each object (positive outside only)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    d = b - a
    length = float(np.linalg.norm(d))
    cap = fcl.CollisionObject(fcl.Capsule(_EPS_R, length),
                              fcl.Transform(_rotation_z_to(d / length), (a + b) / 2.0))
    return np.array([_distance(o, cap) + _EPS_R for o in objects])


def compare_speed(obstacles: ObstacleSet, a: FloatArray, b: FloatArray, *,
                  clock: Callable[[], float] = time.perf_counter,
                  repeats: int = 5) -> dict[str, float]:
    """Seconds per batch of segments a_i -> b_i for fcl, the exact closed forms, and the
    planner's lower bound."""
    objects = fcl_objects(obstacles)
    t0 = clock()
    for _ in range(repeats):
        for ai, bi in zip(a, b, strict=True):
            segment_distance_fcl(ai, bi, objects)
    t1 = clock()
    for _ in range(repeats):
        segment_clearance(a, b, obstacles, cap_m=100.0)
    t2 = clock()
    for _ in range(repeats):
        segment_clearance_lb(a, b, obstacles, cap_m=100.0)
    t3 = clock()
    return {"fcl_s": (t1 - t0) / repeats, "numpy_exact_s": (t2 - t1) / repeats,
            "numpy_lower_bound_s": (t3 - t2) / repeats}
