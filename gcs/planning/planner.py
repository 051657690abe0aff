"""Planning rounds (algorithm 1 steps 1-13) for the three algorithms on one machinery.

An *algorithm* is only a choice of sampler (see :mod:`gcs.planning.samplers`):

- ``improved``: EllipsoidRestricted(Mixture(p0, Midpoint, StallRecovery(CentroidBias,
  informed steer))) — algorithm 1 (plus the documented stall recovery);
- ``informed``: Steer(Ellipsoid, eps, w = 0) — Informed-RRT* (ellipsoid from round 1 with
  L = 1.5 L_se, as in the paper's comparison);
- ``target-bias``: Steer(UniformBox, eps, w) — eq. (4), whole-space sampling.

A round runs k iterations; each builds a fresh tree until X_end connects (steps 3-10) and
the next uses L = length of the best path so far (step 11). The best path is kept, so the
cost never gets worse from one iteration to the next. Budgets (samples per iteration and
wall time per round through an injected clock) bound every call; the output path is
re-checked by :func:`gcs.planning.path.evaluate_path` and never returned if invalid.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from gcs.planning import kernels
from gcs.planning.params import PlannerParams
from gcs.planning.path import PathReport, evaluate_path
from gcs.planning.problem import Problem
from gcs.planning.samplers import (
    CentroidBiasSampler,
    ClimbFlattened,
    Ellipsoid,
    EllipsoidRestricted,
    EllipsoidSampler,
    MidpointSampler,
    MixtureSampler,
    Sampler,
    SampleState,
    StallRecovery,
    SteerSampler,
    UniformBoxSampler,
)
from gcs.planning.tree import Tree

FloatArray = NDArray[np.float64]
Clock = Callable[[], float]

__all__ = [
    "Algorithm",
    "IterationStats",
    "PlanResult",
    "PlanStatus",
    "make_sampler",
    "plan",
]


class Algorithm(StrEnum):
    """The three planners of table 2 (CLI names)."""

    IMPROVED = "improved"
    INFORMED = "informed"
    TARGET_BIAS = "target-bias"


class PlanStatus(StrEnum):
    """Outcome of a round."""

    OK = "ok"
    """A valid path was found."""
    BUDGET_EXHAUSTED = "budget_exhausted"
    """No path within the sample budget of the first iteration (goal unreachable or too
    hard for the budget)."""
    TIMEOUT = "timeout"
    """No path within the round's wall-time budget."""
    INVALID_OUTPUT = "invalid_output"
    """A path was built but failed the final SPEC §5 check (a bug guard; never returned)."""
    LEAD_IN_BLOCKED = "lead_in_blocked"
    """A plan from a state: the straight lead-in along the velocity leaves the box, comes
    closer than r_safe to an obstacle or the ground, or its last R_t tan(theta_max / 2)
    (the fillet into the tree, up to the root) closer than r_safe + track_margin (no
    flyable plan starts there; the caller's fallback applies)."""


@dataclass(frozen=True, kw_only=True)
class IterationStats:
    """One of the k iterations of a round."""

    samples: int
    """Samples drawn (proposals, including rejected ones)."""
    nodes: int
    """Nodes added to trees (over restarts)."""
    restarts: int
    """Trees dropped at capacity v_m."""
    time_s: float
    """Wall time, s (0 without a clock)."""
    found: bool
    """Whether this iteration connected X_end."""
    cost: float
    """Cost (5) of the best path after this iteration (nan if none yet)."""
    length_m: float
    """Length of the best path after this iteration, m (nan if none yet)."""


@dataclass(frozen=True, kw_only=True)
class PlanResult:
    """Output of a round: path P, safety radius sequence R, statistics."""

    status: PlanStatus
    algorithm: Algorithm
    path: FloatArray
    """(N, 3) from start to goal; empty (0, 3) unless status is OK."""
    safety_radii: FloatArray
    """(N-1,) per-segment clearance clipped to [r_safe, R'_safe], m."""
    iterations: tuple[IterationStats, ...]
    time_s: float
    samples: int
    cost: float
    length_m: float
    mean_turn_deg: float
    initial_direction: FloatArray | None = None
    first_cost: float = math.nan
    """Cost of the first iteration's path (nan if none)."""
    first_length_m: float = math.nan
    """Length of the first iteration's path, m."""
    trees: tuple[FloatArray, ...] = field(default=())
    """Per iteration, (n, 6) edges [parent xyz, child xyz] of the last tree (for plots)."""

    @property
    def ok(self) -> bool:
        return self.status is PlanStatus.OK


def make_sampler(algorithm: Algorithm | str, params: PlannerParams) -> Sampler:
    """The sampler that makes ``algorithm`` out of the shared tree machinery."""
    alg = Algorithm(algorithm)
    if alg is Algorithm.IMPROVED:
        base: Sampler = StallRecovery(base=CentroidBiasSampler(params=params),
                                      recovery=SteerSampler(inner=EllipsoidSampler(),
                                                            step_m=params.L0_m, omega=0.0),
                                      stall_limit=params.stall_limit)
        if params.max_climb_deg is not None and params.max_climb_deg < 45.0:
            base = ClimbFlattened(inner=base, m=params.m,
                                  factor=math.tan(math.radians(params.max_climb_deg)))
        return EllipsoidRestricted(inner=MixtureSampler(
            p0=params.p0, heuristic=MidpointSampler(params=params), base=base))
    if alg is Algorithm.INFORMED:
        return EllipsoidRestricted(inner=SteerSampler(inner=EllipsoidSampler(),
                                                      step_m=params.step_m, omega=0.0))
    return SteerSampler(inner=UniformBoxSampler(), step_m=params.step_m, omega=params.omega)


@dataclass
class _Found:
    path: FloatArray
    cost: float
    length: float
    report: PathReport | None = None


def _iteration(tree: Tree, sampler: Sampler, state: SampleState, rng: np.random.Generator,
               budget: int, deadline: float, clock: Clock | None, params: PlannerParams
               ) -> tuple[_Found | None, int, int, int, bool]:
    """Steps 3-10: grow until X_end connects. Returns (found, samples, nodes, restarts,
    timed_out).

    Proposals are drawn and checked in batches (see :meth:`Tree.extend_first`); ``samples``
    counts them as if tried one by one: up to and including the accepted one.
    """
    tree.reset()
    samples = nodes = restarts = 0
    batch = params.batch_min
    while samples < budget:
        if clock is not None and clock() > deadline:
            return None, samples, nodes, restarts, True
        count = min(batch, budget - samples)
        if params.stall_limit and state.failures < params.stall_limit:
            count = min(count, params.stall_limit - state.failures)
        X = sampler.propose(tree, state, rng, count)  # step 4
        hit = tree.extend_first(X)  # steps 5-7
        if hit is None:
            samples += count
            state.failures += count
            batch = min(2 * batch, params.batch_max)
            continue
        row, k = hit
        samples += row + 1
        state.failures = 0
        batch = params.batch_min
        nodes += 1
        goal = tree.try_goal(k)  # step 8
        if goal is not None:
            cost, seg_len, _turn, _clear = goal
            path = np.vstack([tree.path_to(k), tree.problem.goal[None, :]])
            return _Found(path=path, cost=cost,
                          length=tree.branch_length(k) + seg_len), samples, nodes, restarts, False
        if tree.full or tree.n >= params.restart_nodes:  # step 9: drop the tree, restart
            tree.reset()
            restarts += 1
    return None, samples, nodes, restarts, False


def _edges(tree: Tree) -> FloatArray:
    n = tree.n
    if n < 2:
        return np.zeros((0, 6))
    out: FloatArray = np.hstack([tree.pos[tree.parent[1:n]], tree.pos[1:n]])
    return out


def plan(problem: Problem, params: PlannerParams, *, algorithm: Algorithm | str,
         rng: np.random.Generator, clock: Clock | None = None,
         keep_trees: bool = False) -> PlanResult:
    """One planning round (k iterations) of ``algorithm``.

    Raises a :class:`gcs.planning.errors.PlanningInputError` for an unplannable request
    (NaN, outside the box, start or goal within r_safe + track_margin of an obstacle or
    the ground). Otherwise returns a :class:`PlanResult`; ``status`` is OK only with a path
    that passed the SPEC §5 check (and the leg rule, with a turn radius).
    ``clock`` (e.g. ``time.perf_counter``) enables wall-time accounting and the time budget.

    ``time_s`` is everything the caller waits for, from entry to return: the problem
    check, loading the numba kernels (~0 once :func:`gcs.planning.warm_up` ran at process
    start; a cold first call compiles for seconds), the sampler and tree set-up, the k
    iterations and the final checks. The time budget starts after the kernels are loaded,
    so a process that skipped the warm-up is slow but does not time out for it.
    """
    t_start = clock() if clock is not None else 0.0
    alg = Algorithm(algorithm)
    problem.check(params.required_clearance_m)
    kernels.compile_all()  # no-op once loaded (warm_up at process start)
    t_loaded = clock() if clock is not None else 0.0
    sampler = make_sampler(alg, params)
    tree = Tree(problem, params)
    deadline = t_loaded + params.time_budget_s
    l_se = problem.straight_length
    L = params.ellipse_factor * l_se  # step 2, round 1
    best: _Found | None = None
    first: _Found | None = None
    stats: list[IterationStats] = []
    trees: list[FloatArray] = []
    total_samples = 0
    status = PlanStatus.OK
    invalid_seen = False
    for _it in range(params.k):  # step 1
        t0 = clock() if clock is not None else 0.0
        use_ellipse = alg is not Algorithm.TARGET_BIAS
        if best is not None and use_ellipse and L <= l_se * (1.0 + 1e-9):
            break  # the straight line: nothing left to shorten
        state = SampleState(ellipsoid=Ellipsoid(f1=problem.start, f2=problem.goal, L=L)
                            if use_ellipse else None)
        budget = params.max_samples_first if best is None else params.max_samples_refine
        found, samples, nodes, restarts, timed_out = _iteration(
            tree, sampler, state, rng, budget, deadline, clock, params)
        total_samples += samples
        if found is not None:
            # Re-score with exact clearances (the tree uses certified lower bounds) and
            # re-check SPEC §5; a path failing the check is never kept (bug guard).
            found.report = evaluate_path(found.path, problem, params)
            if found.report.valid:
                found.cost = found.report.cost
                found.length = found.report.length_m
            else:
                invalid_seen = True
                found = None
        if found is not None:
            if first is None:
                first = found
            if best is None or found.cost < best.cost:
                best = found
        if best is not None:
            L = max(best.length, l_se)  # step 11
        if keep_trees:
            trees.append(_edges(tree))
        t1 = clock() if clock is not None else 0.0
        stats.append(IterationStats(samples=samples, nodes=nodes, restarts=restarts,
                                    time_s=t1 - t0, found=found is not None,
                                    cost=best.cost if best else math.nan,
                                    length_m=best.length if best else math.nan))
        if best is None:
            status = (PlanStatus.INVALID_OUTPUT if invalid_seen else
                      PlanStatus.TIMEOUT if timed_out else PlanStatus.BUDGET_EXHAUSTED)
            break
        if timed_out:
            break
    t_end = clock() if clock is not None else 0.0
    # Iterations not run (the straight line is already optimal, the time budget ran out, or
    # no path was found at all) are reported with 0 samples and the incumbent path (NaN
    # without one), so there are always k.
    while len(stats) < params.k:
        stats.append(IterationStats(samples=0, nodes=0, restarts=0, time_s=0.0, found=False,
                                    cost=best.cost if best else math.nan,
                                    length_m=best.length if best else math.nan))
    empty = np.zeros((0, 3))
    if best is None:
        return PlanResult(status=status, algorithm=alg, path=empty, safety_radii=np.zeros(0),
                          iterations=tuple(stats), time_s=t_end - t_start,
                          samples=total_samples, cost=math.nan, length_m=math.nan,
                          mean_turn_deg=math.nan, initial_direction=problem.initial_direction,
                          trees=tuple(trees))
    report = best.report
    assert report is not None and report.valid
    assert first is not None
    return PlanResult(status=PlanStatus.OK, algorithm=alg, path=best.path,
                      safety_radii=report.safety_radii_m, iterations=tuple(stats),
                      time_s=t_end - t_start, samples=total_samples, cost=report.cost,
                      length_m=report.length_m, mean_turn_deg=report.mean_turn_deg,
                      initial_direction=problem.initial_direction,
                      first_cost=first.cost, first_length_m=first.length,
                      trees=tuple(trees))
