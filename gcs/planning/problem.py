"""A planning problem: start (and optional current velocity), goal, obstacles, box."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gcs.clearance import ObstacleSet, point_clearance
from gcs.planning.errors import GoalBlockedError, PlanningInputError, StartBlockedError
from gcs.scene import Scene

FloatArray = NDArray[np.float64]

__all__ = ["Problem"]


def _vec(name: str, v: object) -> FloatArray:
    try:
        a = np.array(v, dtype=np.float64).reshape(3)
    except (TypeError, ValueError) as exc:
        raise PlanningInputError(f"{name} must be 3 numbers, got {v!r}", field=name) from exc
    if not np.all(np.isfinite(a)):
        raise PlanningInputError(f"{name} must be finite, got {a.tolist()}", field=name)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, kw_only=True)
class Problem:
    """What to plan. Frame G (ENU), metres.

    ``initial_direction`` is the unit direction of the leader's current velocity on a
    replan (the first segment's turn is measured against it), or None for a first plan
    (theta_1 = 0).
    """

    start: FloatArray
    """(3,) first path point, m."""
    goal: FloatArray
    """(3,) last path point (target centre), m."""
    obstacles: ObstacleSet
    """Spheres and cones."""
    bounds_min: FloatArray
    """(3,) lower box corner, m."""
    bounds_max: FloatArray
    """(3,) upper box corner, m."""
    initial_direction: FloatArray | None = None
    """(3,) unit vector, or None."""

    def __post_init__(self) -> None:
        for name in ("start", "goal", "bounds_min", "bounds_max"):
            object.__setattr__(self, name, _vec(name, getattr(self, name)))
        if not np.all(self.bounds_max > self.bounds_min):
            raise PlanningInputError("bounds_max must exceed bounds_min on every axis",
                                     field="bounds")
        if self.initial_direction is not None:
            d = _vec("initial_direction", self.initial_direction)
            n = float(np.linalg.norm(d))
            if n < 1e-9:
                d = None  # type: ignore[assignment]
            else:
                d = d / n
                d.setflags(write=False)
            object.__setattr__(self, "initial_direction", d)

    @property
    def straight_length(self) -> float:
        """L_se = |X_end - X_start|, m."""
        return float(np.linalg.norm(self.goal - self.start))

    def inside(self, p: FloatArray) -> bool:
        """Whether point ``p`` lies in the box (boundary included)."""
        return bool(np.all(p >= self.bounds_min) and np.all(p <= self.bounds_max))

    def check(self, r_safe_m: float, *, start_clearance_m: float | None = None) -> None:
        """Raise a :class:`PlanningInputError` subclass if this problem cannot be planned:
        start or goal outside the box, or closer than ``r_safe_m`` (the planner passes
        r_safe + track_margin) to an obstacle surface or the ground. ``start_clearance_m``
        (default ``r_safe_m``) is what the start alone needs: a plan from the leader's
        state passes r_safe (the leader may fly anywhere >= r_safe; its tree is rooted at
        the lead-in's end, which needs r_safe + track_margin)."""
        for name in ("start", "goal"):
            p = getattr(self, name)
            if not self.inside(p):
                raise PlanningInputError(f"{name} {p.tolist()} is outside the box "
                                         f"{self.bounds_min.tolist()}..{self.bounds_max.tolist()}",
                                         field=name)
        need_start = r_safe_m if start_clearance_m is None else start_clearance_m
        c_start = float(point_clearance(self.start, self.obstacles)[0])
        if c_start < need_start:
            raise StartBlockedError(
                f"start {self.start.tolist()} is {c_start:.1f} m from an obstacle surface or "
                f"the ground (< required clearance {need_start} m)", clearance_m=c_start,
                r_safe_m=need_start)
        c_goal = float(point_clearance(self.goal, self.obstacles)[0])
        if c_goal < r_safe_m:
            raise GoalBlockedError(
                f"goal {self.goal.tolist()} is {c_goal:.1f} m from an obstacle surface or "
                f"the ground (< required clearance {r_safe_m} m)", clearance_m=c_goal,
                r_safe_m=r_safe_m)
        if self.straight_length < 1e-6 or not math.isfinite(self.straight_length):
            raise PlanningInputError("start and goal coincide", field="goal")

    @classmethod
    def from_scene(cls, scene: Scene, *, start: object | None = None,
                   velocity: object | None = None, goal: object | None = None) -> Problem:
        """The problem of planning in ``scene`` from ``start`` (default: the scene's start)
        with current ``velocity`` (replan) to ``goal`` (default: the target centre)."""
        return cls(start=_vec("start", scene.start if start is None else start),
                   goal=_vec("goal", scene.goal if goal is None else goal),
                   obstacles=scene.obstacles, bounds_min=scene.bounds_min,
                   bounds_max=scene.bounds_max,
                   initial_direction=None if velocity is None else _vec("velocity", velocity))
