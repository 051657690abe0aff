"""Online replanning (SPEC §5, paper fig. 5): is the remaining path blocked, and a new plan
from the leader's current state whose first segment is flyable from its velocity."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from gcs.clearance import segment_clearance
from gcs.planning.errors import PlanningInputError
from gcs.planning.params import PlannerParams
from gcs.planning.path import evaluate_path
from gcs.planning.planner import Algorithm, PlanResult, plan
from gcs.planning.problem import Problem
from gcs.scene import Scene

FloatArray = NDArray[np.float64]

__all__ = ["BlockedReport", "blocked", "replan"]

_DEFAULT = PlannerParams()


@dataclass(frozen=True, kw_only=True)
class BlockedReport:
    """Result of :func:`blocked`."""

    blocked: bool
    """True when some remaining segment is closer to an obstacle than it may be."""
    segment: int | None
    """Index of the first blocked segment (segment i joins path[i] and path[i + 1])."""
    clearance_m: float
    """Its clearance (certified: value - tol), m; inf when nothing is blocked."""
    required_m: float
    """The clearance it needed, m."""

    def __bool__(self) -> bool:
        return self.blocked


def blocked(path: FloatArray, scene: Scene, from_index: int, spacing: float, *,
            params: PlannerParams = _DEFAULT) -> BlockedReport:
    """Check the remaining path ``path[from_index:]`` against the scene's current obstacles.

    The segment the formation is on (``from_index``) needs clearance >= max(r_safe,
    2 * spacing): with the paper's spacing rule d_FR = R_safe / 2, followers at ``spacing``
    from the leader then keep >= spacing from the obstacle. Later segments need >= r_safe
    (the formation's spacing follows their own safety radius, d_FR <= clearance / 2).
    """
    p = np.asarray(path, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 2 or not np.all(np.isfinite(p)):
        raise PlanningInputError("path must be a finite (N >= 2, 3) array", field="path")
    if not (0 <= from_index < p.shape[0] - 1):
        raise PlanningInputError(f"from_index={from_index} must index a segment of a "
                                 f"{p.shape[0]}-point path", field="from_index")
    if not (math.isfinite(spacing) and spacing >= 0):
        raise PlanningInputError(f"spacing={spacing} must be finite and >= 0", field="spacing")
    tol = params.clearance_tol_m
    seg_a = p[from_index:-1]
    seg_b = p[from_index + 1:]
    need = np.full(seg_a.shape[0], params.r_safe_m)
    need[0] = max(params.r_safe_m, 2.0 * spacing)
    clear = segment_clearance(seg_a, seg_b, scene.obstacles, cap_m=float(need.max()) + tol,
                              tol_m=tol) - tol
    bad = np.nonzero(clear < need)[0]
    if bad.size == 0:
        return BlockedReport(blocked=False, segment=None, clearance_m=math.inf,
                             required_m=float(need[0]))
    i = int(bad[0])
    return BlockedReport(blocked=True, segment=from_index + i, clearance_m=float(clear[i]),
                         required_m=float(need[i]))


_TURN_SEGMENTS_M = (250.0, 150.0, 400.0)
"""Segment lengths tried for a turn-around prefix, m."""
_TURN_CLIMBS_DEG = (0.0, 8.0, -8.0)
"""Flight-path angles tried for a turn-around prefix (level first), deg: with the 0.9
theta_max course step every turn stays within theta_max (23.8 deg for 8 deg at 25)."""
_TURN_DONE_DEG = 60.0
"""A turn-around prefix ends once its course is this close to the goal's bearing, deg."""


def _angle_deg(a: FloatArray, b: FloatArray) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na < 1e-9 or nb < 1e-9:
        return 0.0
    return math.degrees(math.acos(max(-1.0, min(1.0, float(a @ b) / (na * nb)))))


def _turn_prefix(scene: Scene, start: FloatArray, u: FloatArray, side: float, seg_m: float,
                 climb_rad: float, params: PlannerParams) -> FloatArray | None:
    """A turn from ``start`` (unit velocity ``u``) towards the goal's bearing.

    Each segment turns 0.9 theta_max further to ``side`` (+1 left, -1 right) in course, at
    the flight-path angle ``climb_rad``, so every turn, the first one against the velocity
    included, stays within theta_max (for a level or gently climbing velocity; the whole
    path is checked anyway). Returns the waypoints
    (start first) once the course is within 60 degrees of the goal's bearing, or None when
    a segment leaves the box or comes closer than r_safe to an obstacle.
    """
    step = 0.9 * math.radians(params.theta_max_deg)
    heading = math.atan2(float(u[1]), float(u[0]))
    pts = [start]
    tol = params.clearance_tol_m
    for _ in range(int(math.ceil(math.pi / step)) + 1):
        heading += side * step
        cg = math.cos(climb_rad)
        d = np.array([cg * math.cos(heading), cg * math.sin(heading), math.sin(climb_rad)])
        nxt = pts[-1] + seg_m * d
        if np.any(nxt < scene.bounds_min) or np.any(nxt > scene.bounds_max):
            return None
        clear = segment_clearance(pts[-1][None], nxt[None], scene.obstacles,
                                  cap_m=params.r_safe_m + 2 * tol, tol_m=tol)[0] - tol
        if clear < params.r_safe_m:
            return None
        pts.append(nxt)
        to_goal = scene.goal - nxt
        if _angle_deg(d[:2], to_goal[:2]) <= _TURN_DONE_DEG:
            return np.array(pts)
    return None


def _replan_with_turn(scene: Scene, position: FloatArray, v: FloatArray,
                      params: PlannerParams, rng: np.random.Generator,
                      clock: Callable[[], float] | None, algorithm: Algorithm | str,
                      ) -> PlanResult | None:
    """Plan through a turn-around prefix (see :func:`_turn_prefix`): level, then climbing,
    then descending; a few segment lengths; both sides, the shorter way first. The first
    whole path that passes the SPEC §5 check wins."""
    u = v / float(np.linalg.norm(v))
    to_goal = scene.goal - position
    cross = float(u[0] * to_goal[1] - u[1] * to_goal[0])
    sides = (1.0, -1.0) if cross >= 0 else (-1.0, 1.0)  # the shorter way round first
    whole = Problem.from_scene(scene, start=position, velocity=v)
    candidates = [(c, m, s) for c in _TURN_CLIMBS_DEG for m in _TURN_SEGMENTS_M for s in sides]
    for climb_deg, seg_m, side in candidates:
        prefix = _turn_prefix(scene, position, u, side, seg_m, math.radians(climb_deg), params)
        if prefix is None:
            continue
        last = prefix[-1] - prefix[-2]
        try:
            rest = plan(Problem.from_scene(scene, start=prefix[-1], velocity=last),
                        params, algorithm=algorithm, rng=rng, clock=clock)
        except PlanningInputError:
            continue
        if not rest.ok:
            continue
        path = np.vstack([prefix[:-1], rest.path])
        report = evaluate_path(path, whole, params)
        if not report.valid:
            continue
        return replace(rest, path=path, safety_radii=report.safety_radii_m,
                       cost=report.cost, length_m=report.length_m,
                       mean_turn_deg=report.mean_turn_deg,
                       initial_direction=whole.initial_direction, trees=())
    return None


def replan(scene: Scene, *, position: FloatArray, velocity: FloatArray,
           params: PlannerParams = _DEFAULT, rng: np.random.Generator,
           clock: Callable[[], float] | None = None,
           algorithm: Algorithm | str = Algorithm.IMPROVED) -> PlanResult:
    """Plan from the leader's current state to the scene's target.

    The new path starts at ``position``; its first segment turns by <= theta_max from
    ``velocity`` (the tree's root carries the velocity direction, so the turn constraint and
    the turn cost (5) apply to theta_1), hence the switch to the new plan is flyable.

    A leader flying away from the goal (more than 90 degrees off its bearing) cannot be
    turned round by a tree whose every edge may turn only theta_max: then the path starts
    with a level turn-around of segments each turning 0.9 theta_max (both sides, a few
    segment lengths, the shorter way first) and the tree plans on from its end; the whole
    path is re-checked against SPEC §5. Closer to the bearing the tree plans directly and
    the turn-around is the fallback.
    Raises :class:`gcs.planning.errors.PlanningInputError` (or a subclass) for a
    non-finite state or a leader already within r_safe of an obstacle.
    """
    v = np.asarray(velocity, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or float(np.linalg.norm(v)) < 1e-6:
        raise PlanningInputError(f"velocity must be 3 finite numbers, not all zero, got "
                                 f"{v.tolist()}", field="velocity")
    problem = Problem.from_scene(scene, start=position, velocity=v)
    problem.check(params.r_safe_m)
    pos = problem.start
    away = _angle_deg(v[:2], (scene.goal - pos)[:2]) > 90.0
    if away:
        turned = _replan_with_turn(scene, pos, v, params, rng, clock, algorithm)
        if turned is not None:
            return turned
    direct = plan(problem, params, algorithm=algorithm, rng=rng, clock=clock)
    if direct.ok or away:
        return direct
    turned = _replan_with_turn(scene, pos, v, params, rng, clock, algorithm)
    return direct if turned is None else turned
