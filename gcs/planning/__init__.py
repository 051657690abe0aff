"""Path planning for the leader (SPEC §5): one RRT* tree machinery, three samplers.

numpy, with the inner loops compiled by numba (:mod:`gcs.planning.kernels`, each tested
against its numpy reference); randomness and (optionally) a clock are injected. Public API:

- :func:`plan` — one planning round (k iterations) of ``improved`` (algorithm 1),
  ``informed`` (Informed-RRT*) or ``target-bias`` (eq. 4);
- :func:`blocked` and :func:`replan` — online replanning from (position, velocity);
- :func:`evaluate_path` — the SPEC §5 validity check and metrics (cost (5), turns, R);
- :class:`PlannerParams`, :class:`Problem`, :class:`PlanResult` and the errors.
"""

from gcs.planning.errors import GoalBlockedError, PlanningInputError, StartBlockedError
from gcs.planning.params import PlannerParams
from gcs.planning.path import PathReport, edge_cost, evaluate_path, turn_angles
from gcs.planning.planner import (
    Algorithm,
    IterationStats,
    PlanResult,
    PlanStatus,
    make_sampler,
    plan,
)
from gcs.planning.problem import Problem
from gcs.planning.replan import BlockedReport, blocked, replan

__all__ = [
    "Algorithm",
    "BlockedReport",
    "GoalBlockedError",
    "IterationStats",
    "PathReport",
    "PlanResult",
    "PlanStatus",
    "PlannerParams",
    "PlanningInputError",
    "Problem",
    "StartBlockedError",
    "blocked",
    "edge_cost",
    "evaluate_path",
    "make_sampler",
    "plan",
    "replan",
    "turn_angles",
]
