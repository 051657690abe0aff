"""Online replanning (SPEC §5, paper fig. 5): is the remaining path blocked, and a new plan
from the leader's current state whose first segment is flyable from its velocity."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gcs.clearance import segment_clearance
from gcs.planning.errors import PlanningInputError
from gcs.planning.params import PlannerParams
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


def replan(scene: Scene, *, position: FloatArray, velocity: FloatArray,
           params: PlannerParams = _DEFAULT, rng: np.random.Generator,
           clock: Callable[[], float] | None = None,
           algorithm: Algorithm | str = Algorithm.IMPROVED) -> PlanResult:
    """Plan from the leader's current state to the scene's target.

    The new path starts at ``position``; its first segment turns by <= theta_max from
    ``velocity`` (the tree's root carries the velocity direction, so the turn constraint and
    the turn cost (5) apply to theta_1), hence the switch to the new plan is flyable.
    Raises :class:`gcs.planning.errors.PlanningInputError` (or a subclass) for a
    non-finite state or a leader already within r_safe of an obstacle.
    """
    v = np.asarray(velocity, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise PlanningInputError(f"velocity must be 3 finite numbers, got {v.tolist()}",
                                 field="velocity")
    problem = Problem.from_scene(scene, start=position, velocity=v)
    return plan(problem, params, algorithm=algorithm, rng=rng, clock=clock)
