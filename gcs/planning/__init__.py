"""Path planning for the leader (SPEC §5): one RRT* tree machinery, three samplers.

numpy, with the inner loops compiled by numba (:mod:`gcs.planning.kernels`, each tested
against its numpy reference); randomness and (optionally) a clock are injected. Public API:

- :func:`plan` — one planning round (k iterations) of ``improved`` (algorithm 1),
  ``informed`` (Informed-RRT*) or ``target-bias`` (eq. 4);
- :func:`plan_from_state` (a mission's first plan) and :func:`replan` — plans from the
  leader's (position, velocity) with a straight lead-in; :func:`blocked` — is the
  remaining path blocked;
- :func:`evaluate_path` — the SPEC §5 validity check (with the leg rule and the margin
  when set) and metrics (cost (5), turns, R); :func:`safety_radii` — R of a path against
  a (changed) scene;
- :func:`warm_up` — call at process start: no plan in flight pays for JIT compilation;
- :class:`PlannerParams`, :class:`Problem`, :class:`PlanResult` and the errors.
"""

from gcs.planning.errors import GoalBlockedError, PlanningInputError, StartBlockedError
from gcs.planning.params import PlannerParams
from gcs.planning.path import (
    PathReport,
    edge_cost,
    evaluate_path,
    leg_shortfalls,
    path_clearances,
    safety_radii,
    turn_angles,
)
from gcs.planning.planner import (
    Algorithm,
    IterationStats,
    PlanResult,
    PlanStatus,
    make_sampler,
    plan,
)
from gcs.planning.problem import Problem
from gcs.planning.replan import BlockedReport, blocked, lead_in, plan_from_state, replan
from gcs.planning.warmup import warm_up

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
    "lead_in",
    "leg_shortfalls",
    "make_sampler",
    "path_clearances",
    "plan",
    "plan_from_state",
    "replan",
    "safety_radii",
    "turn_angles",
    "warm_up",
]
