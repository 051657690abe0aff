"""Process-start warm-up of the planner, so that no plan in flight pays for compilation."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from gcs.planning import kernels
from gcs.planning.params import PlannerParams
from gcs.planning.planner import Algorithm, plan
from gcs.planning.problem import Problem
from gcs.planning.replan import plan_from_state
from gcs.scene import make_scene

__all__ = ["WARM_UP_SEED", "warm_up"]

WARM_UP_SEED = 10_000
"""Seed of the scene the warm-up plans in (outside the benchmark's 0..N-1)."""


def warm_up(clock: Callable[[], float] | None = None,
            params: PlannerParams | None = None) -> float:
    """Make the planner ready for timed use; call once at process start (the offline
    mission flight, the GCS and the benchmark do). Returns the time it took, s (0 without
    ``clock``).

    It compiles the numba kernels, or loads them from numba's cache next to
    :mod:`gcs.planning.kernels` (about 14 s cold on the 2-core test machine, about 0.5 s
    from the cache), then plans once per algorithm and once from a state (lead-in and
    turn-around code) in a seeded simple scene with ``params`` (default: the paper's), so
    the first timed plan of the process runs at its steady-state speed. Deterministic and
    idempotent; the results are discarded.
    """
    t0 = clock() if clock is not None else 0.0
    p = params if params is not None else PlannerParams()
    kernels.compile_all()
    scene = make_scene("simple", WARM_UP_SEED)
    for alg in Algorithm:
        plan(Problem.from_scene(scene), p, algorithm=alg, rng=np.random.default_rng(0))
    # Flying away from the goal: the lead-in and the turn-around prefix.
    plan_from_state(scene, position=scene.start, velocity=np.array([-60.0, -80.0, 0.0]),
                    params=p, rng=np.random.default_rng(0))
    return clock() - t0 if clock is not None else 0.0
