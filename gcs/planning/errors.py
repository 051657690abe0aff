"""Planner errors: subclasses of ValueError that carry their context as public fields."""

from __future__ import annotations

__all__ = ["GoalBlockedError", "PlanningInputError", "StartBlockedError"]


class PlanningInputError(ValueError):
    """A planning request is malformed (NaN, outside the box, wrong shape)."""

    def __init__(self, message: str, *, field: str) -> None:
        super().__init__(message)
        self.field = field


class StartBlockedError(PlanningInputError):
    """The start (leader position) is closer than r_safe to an obstacle surface."""

    def __init__(self, message: str, *, clearance_m: float, r_safe_m: float) -> None:
        super().__init__(message, field="start")
        self.clearance_m = clearance_m
        self.r_safe_m = r_safe_m


class GoalBlockedError(PlanningInputError):
    """The goal is closer than r_safe to an obstacle surface: no valid path can end there."""

    def __init__(self, message: str, *, clearance_m: float, r_safe_m: float) -> None:
        super().__init__(message, field="goal")
        self.clearance_m = clearance_m
        self.r_safe_m = r_safe_m
