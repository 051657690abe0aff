"""Plans from the leader's state (SPEC §5-§6, paper fig. 5): a mission's first plan and every
replan start from the leader's position and velocity with a straight lead-in, so the switch
to the plan is flyable; and the check whether the remaining path is blocked."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from gcs.clearance import point_clearance, segment_clearance
from gcs.planning.errors import PlanningInputError, StartBlockedError
from gcs.planning.params import PlannerParams
from gcs.planning.path import evaluate_path
from gcs.planning.planner import Algorithm, IterationStats, PlanResult, PlanStatus, plan
from gcs.planning.problem import Problem
from gcs.scene import Scene

FloatArray = NDArray[np.float64]

__all__ = ["BlockedReport", "blocked", "lead_in", "plan_from_state", "replan"]

Clock = Callable[[], float]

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
    2 * spacing) + track_margin: with the paper's spacing rule d_FR = R_safe / 2 and R =
    d - track_margin (the flown track's clearance), followers at ``spacing`` from the
    leader then keep >= spacing from the obstacle. Later segments need >= r_safe +
    track_margin, as when planning (the formation's spacing follows their own safety
    radius). The ground counts as an obstacle surface.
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
    need = np.full(seg_a.shape[0], params.required_clearance_m)
    need[0] = max(params.r_safe_m, 2.0 * spacing) + params.track_margin_m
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
"""Segment lengths tried for a turn-around prefix, m (each raised to the leg rule's
R_t (tan(step / 2) + tan(theta_max / 2)) when a turn radius is set)."""
_TURN_CLIMBS_DEG = (0.0, 8.0, -8.0)
"""Flight-path angles tried for a turn-around prefix (level first), deg: with the 0.9
theta_max course step every turn stays within theta_max (23.8 deg for 8 deg at 25)."""
_TURN_DONE_DEG = 60.0
"""A turn-around prefix ends once its course is this close to the goal's bearing, deg."""
_TURN_STEP = 0.9
"""Course change per turn-around leg, as a fraction of theta_max."""


def _angle_deg(a: FloatArray, b: FloatArray) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na < 1e-9 or nb < 1e-9:
        return 0.0
    return math.degrees(math.acos(max(-1.0, min(1.0, float(a @ b) / (na * nb)))))


def _clear(scene: Scene, a: FloatArray, b: FloatArray, params: PlannerParams,
           need: float | None = None) -> bool:
    """Whether segment a -> b keeps >= ``need`` (default r_safe + track_margin; exact,
    certified as value - tol, ground included)."""
    tol = params.clearance_tol_m
    need = params.required_clearance_m if need is None else need
    c = segment_clearance(a[None], b[None], scene.obstacles, cap_m=need + 2 * tol,
                          tol_m=tol)[0] - tol
    return bool(c >= need)


def _inside(scene: Scene, p: FloatArray) -> bool:
    return bool(np.all(p >= scene.bounds_min) and np.all(p <= scene.bounds_max))


def lead_in(scene: Scene, position: FloatArray, velocity: FloatArray,
            params: PlannerParams = _DEFAULT) -> FloatArray | None:
    """End of the straight lead-in from ``position`` along ``velocity``: position +
    L v / |v| with L = :meth:`PlannerParams.lead_in_m` (|v|) = R_t tan(theta_max / 2) +
    |v| lead_in_latency_s. ``position`` itself when L < min_segment_m (no lead-in: the
    paper's defaults). None when the lead-in leaves the box or is not clear.

    Clear means (FINDING 4 of the flight contract): the lead-in keeps >= r_safe from
    every obstacle and the ground (the leader is already flying it, straight along its
    velocity, so the flown error there is the guidance's straight-line tracking error,
    FLYG measured <= 0.81 m across and 0.44 m vertically, not the margin), except its last
    t = min(L, R_t tan(theta_max / 2)) before the tree's root, where the fillet into the
    first tree edge starts (the flown track cuts that corner by up to the margin): that
    stretch, and the root itself, keep >= r_safe + track_margin like every tree edge.
    So a leader between r_safe and r_safe + track_margin of an obstacle can replan as
    long as its lead-in gets out to r_safe + track_margin before the root."""
    p = np.asarray(position, dtype=np.float64).reshape(3)
    v = np.asarray(velocity, dtype=np.float64).reshape(3)
    speed = float(np.linalg.norm(v))
    length = params.lead_in_m(speed)
    if length < params.min_segment_m:
        return p.copy()
    u = v / speed
    end: FloatArray = p + length * u
    if not _inside(scene, end):
        return None
    tail = min(length, params.tangent_m(params.theta_max_rad))
    knee = end - tail * u
    if tail < length and not _clear(scene, p, knee, params, params.r_safe_m):
        return None
    root_ok = (_clear(scene, knee, end, params) if tail > 0.0 else
               float(point_clearance(end[None], scene.obstacles)[0]) >= params.required_clearance_m)
    if not root_ok:
        return None
    return end


def _turn_prefix(scene: Scene, start: FloatArray, u: FloatArray, side: float, seg_m: float,
                 climb_rad: float, params: PlannerParams,
                 max_legs: int | None = None) -> list[FloatArray]:
    """Turn prefixes from ``start`` (unit velocity ``u``) towards the goal's bearing.

    Each segment turns 0.9 theta_max further to ``side`` (+1 left, -1 right) in course, at
    the flight-path angle ``climb_rad``, so every turn, the first one against the velocity
    included, stays within theta_max (for a level or gently climbing velocity; the whole
    path is checked anyway). Every leg is at least R_t (tan(step / 2) + tan(theta_max / 2))
    long (the leg rule: its fillets at both ends fit, whatever the tree turns at its end),
    so with a turn radius the flown prefix is a chain of R_t arcs. The legs stop at the
    first that leaves the box or comes closer than r_safe + track_margin to an obstacle or
    the ground.

    ``max_legs`` None (a turn-around): the one prefix whose course is first within 60
    degrees of the goal's bearing, or nothing. ``max_legs`` k (the fallback after a failed
    direct plan): every clear prefix of 1..k legs (waypoints, start first), shortest first.
    """
    step = _TURN_STEP * params.theta_max_rad
    seg_m = max(seg_m, params.tangent_m(step) + params.tangent_m(params.theta_max_rad))
    heading = math.atan2(float(u[1]), float(u[0]))
    pts = [start]
    out: list[FloatArray] = []
    legs = int(math.ceil(math.pi / step)) + 1 if max_legs is None else max_legs
    for _ in range(legs):
        heading += side * step
        cg = math.cos(climb_rad)
        d = np.array([cg * math.cos(heading), cg * math.sin(heading), math.sin(climb_rad)])
        nxt = pts[-1] + seg_m * d
        if not _inside(scene, nxt) or not _clear(scene, pts[-1], nxt, params):
            return out
        pts.append(nxt)
        if max_legs is not None:
            out.append(np.array(pts))
            continue
        to_goal = scene.goal - nxt
        if _angle_deg(d[:2], to_goal[:2]) <= _TURN_DONE_DEG:
            return [np.array(pts)]
    return out


_FALLBACK_LEGS = 4
"""Prefixes of 1..4 legs (up to 81 deg of course change at 0.9 theta_max = 22.5 deg) are
tried when the direct plan failed although the goal is ahead (e.g. an obstacle just ahead
that only a sustained, possibly climbing, turn clears)."""
_FALLBACK_SAMPLES = 1500
"""Sample budget of each fallback plan (there are many prefixes to try)."""


class _Round:
    """Bookkeeping of one call of :func:`plan_from_state`: the shared time budget (needs
    the clock) and the samples and time over every :func:`plan` call it makes."""

    def __init__(self, params: PlannerParams, clock: Clock | None) -> None:
        self.params = params
        self.clock = clock
        self.t0 = clock() if clock is not None else 0.0
        self.samples = 0
        self.last: PlanResult | None = None

    def elapsed(self) -> float:
        return self.clock() - self.t0 if self.clock is not None else 0.0

    def budget(self) -> PlannerParams | None:
        """The params for the next :func:`plan` call with the rest of the time budget, or
        None when it is spent."""
        if self.clock is None:
            return self.params
        left = self.params.time_budget_s - self.elapsed()
        if left <= 0:
            return None
        return replace(self.params, time_budget_s=left)

    def plan(self, problem: Problem, rng: np.random.Generator, algorithm: Algorithm | str,
             max_samples_first: int | None = None) -> PlanResult | None:
        prm = self.budget()
        if prm is None:
            return None
        if max_samples_first is not None:
            prm = replace(prm, max_samples_first=max_samples_first)
        try:
            r = plan(problem, prm, algorithm=algorithm, rng=rng, clock=self.clock)
        except PlanningInputError:
            return None
        self.samples += r.samples
        self.last = r
        return r

    def finish(self, result: PlanResult) -> PlanResult:
        return replace(result, time_s=self.elapsed(), samples=self.samples)


def _joined(head: FloatArray, rest: PlanResult, whole: Problem,
            params: PlannerParams) -> PlanResult | None:
    """``head`` (the lead-in and turn-around points, the position first, the tree's root
    last) joined to the tree's path, re-checked against SPEC §5 from the leader's state."""
    path = np.vstack([head[:-1], rest.path])
    report = evaluate_path(path, whole, params)
    if not report.valid:
        return None
    return replace(rest, path=path, safety_radii=report.safety_radii_m, cost=report.cost,
                   length_m=report.length_m, mean_turn_deg=report.mean_turn_deg,
                   initial_direction=whole.initial_direction)


def _with_turn(scene: Scene, head: FloatArray, u: FloatArray, whole: Problem,
               rnd: _Round, rng: np.random.Generator,
               algorithm: Algorithm | str, fallback: bool = False) -> PlanResult | None:
    """Plan through a turn prefix from ``head[-1]`` (see :func:`_turn_prefix`): level, then
    climbing, then descending; a few segment lengths; both sides, the shorter way first;
    as a ``fallback`` every prefix of 1..4 legs with a smaller sample budget. The first
    whole path that passes the SPEC §5 check wins."""
    root = head[-1]
    to_goal = scene.goal - root
    cross = float(u[0] * to_goal[1] - u[1] * to_goal[0])
    sides = (1.0, -1.0) if cross >= 0 else (-1.0, 1.0)  # the shorter way round first
    params = rnd.params
    climbs = [c for c in _TURN_CLIMBS_DEG
              if params.max_climb_deg is None or abs(c) <= params.max_climb_deg]
    candidates = [(c, m, s) for c in climbs for m in _TURN_SEGMENTS_M for s in sides]
    max_legs = _FALLBACK_LEGS if fallback else None
    samples = min(params.max_samples_first, _FALLBACK_SAMPLES) if fallback else None
    for climb_deg, seg_m, side in candidates:
        for prefix in _turn_prefix(scene, root, u, side, seg_m, math.radians(climb_deg),
                                   params, max_legs):
            if rnd.budget() is None:
                return None
            last = prefix[-1] - prefix[-2]
            rest = rnd.plan(Problem.from_scene(scene, start=prefix[-1], velocity=last), rng,
                            algorithm, max_samples_first=samples)
            if rest is None or not rest.ok:
                continue
            joined = _joined(np.vstack([head[:-1], prefix]), rest, whole, params)
            if joined is not None:
                return joined
    return None


def _failed(status: PlanStatus, algorithm: Algorithm | str, params: PlannerParams,
            direction: FloatArray | None) -> PlanResult:
    stats = tuple(IterationStats(samples=0, nodes=0, restarts=0, time_s=0.0, found=False,
                                 cost=math.nan, length_m=math.nan) for _ in range(params.k))
    return PlanResult(status=status, algorithm=Algorithm(algorithm), path=np.zeros((0, 3)),
                      safety_radii=np.zeros(0), iterations=stats, time_s=0.0, samples=0,
                      cost=math.nan, length_m=math.nan, mean_turn_deg=math.nan,
                      initial_direction=direction)


def plan_from_state(scene: Scene, *, position: FloatArray, velocity: FloatArray,
                    params: PlannerParams = _DEFAULT, rng: np.random.Generator,
                    clock: Clock | None = None,
                    algorithm: Algorithm | str = Algorithm.IMPROVED) -> PlanResult:
    """Plan from the leader's current state to the scene's target (a mission's first plan
    and every replan).

    The path starts at ``position`` with a straight lead-in along ``velocity`` (see
    :func:`lead_in`; none with the paper's defaults); the tree is rooted at its end with
    the velocity direction, so the turn constraint and the turn cost (5) apply to the
    first turn, which is flown as a fillet like every other (the lead-in is long enough
    for it). A leader flying away from the goal (more than 90 degrees off its bearing)
    cannot be turned round by a tree whose every edge may turn only theta_max: then the
    path continues with a turn-around (legs each turning 0.9 theta_max, obeying the leg
    rule; both sides, a few leg lengths, level then climbing then descending, the shorter
    way first) and the tree plans on from its end. Closer to the bearing the tree plans
    directly; if that fails, turn prefixes of 1 to 4 such legs are tried before the tree
    (a sustained, possibly climbing turn round an obstacle just ahead). The whole path is
    re-checked against SPEC §5 from the leader's state (turns against the velocity,
    clearance with the margin, the ground, the leg rule, the climb limit).

    Time: ``time_s`` covers the whole call (every :func:`plan` call, the turn-around
    attempts, the checks) and ``samples`` adds up all plan calls; with a ``clock`` the
    calls share one ``time_budget_s``. Status ``lead_in_blocked`` when the lead-in is not
    clear; otherwise the last plan call's failure status.
    Clearance (FINDING 4): the leader may fly anywhere >= r_safe from obstacles (the
    margin is the guidance's flown-track error), so the position and the straight part of
    the lead-in need only r_safe; the lead-in's last R_t tan(theta_max / 2) (the fillet
    into the tree) and everything from the tree's root on (every tree edge, turn-around
    legs, the goal leg) need r_safe + track_margin (see :func:`lead_in`). R of the
    lead-in is clip(d - track_margin, r_safe, R'_safe) like every segment's.
    Raises :class:`gcs.planning.errors.PlanningInputError` (or a subclass) for a
    non-finite or zero velocity, a goal within r_safe + track_margin, or a leader within
    r_safe of an obstacle or the ground (:class:`StartBlockedError`; within r_safe +
    track_margin when there is no lead-in, the tree then being rooted at the position).
    """
    rnd = _Round(params, clock)
    v = np.asarray(velocity, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or float(np.linalg.norm(v)) < 1e-6:
        raise PlanningInputError(f"velocity must be 3 finite numbers, not all zero, got "
                                 f"{v.tolist()}", field="velocity")
    whole = Problem.from_scene(scene, start=position, velocity=v)
    whole.check(params.required_clearance_m, start_clearance_m=params.r_safe_m)
    pos = whole.start
    u = v / float(np.linalg.norm(v))
    if params.lead_in_m(float(np.linalg.norm(v))) < params.min_segment_m:
        # No lead-in: the tree is rooted at the position itself, so it needs r_safe + margin.
        c0 = float(point_clearance(pos[None], scene.obstacles)[0])
        if c0 < params.required_clearance_m:
            raise StartBlockedError(
                f"start {pos.tolist()} is {c0:.1f} m from an obstacle surface or the ground "
                f"(< required clearance {params.required_clearance_m} m: no lead-in, the "
                "tree is rooted at the start)", clearance_m=c0,
                r_safe_m=params.required_clearance_m)
    root = lead_in(scene, pos, v, params)
    if root is None:
        return rnd.finish(_failed(PlanStatus.LEAD_IN_BLOCKED, algorithm, params,
                                  whole.initial_direction))
    head = np.vstack([pos, root]) if float(np.linalg.norm(root - pos)) > 0 else pos[None]
    away = _angle_deg(v[:2], (scene.goal - root)[:2]) > 90.0
    if away:
        turned = _with_turn(scene, head, u, whole, rnd, rng, algorithm)
        if turned is not None:
            return rnd.finish(turned)
    direct = rnd.plan(Problem.from_scene(scene, start=root, velocity=v), rng, algorithm)
    if direct is not None and direct.ok:
        joined = _joined(head, direct, whole, params)
        if joined is not None:
            return rnd.finish(joined)
    if not away:
        turned = _with_turn(scene, head, u, whole, rnd, rng, algorithm, fallback=True)
        if turned is not None:
            return rnd.finish(turned)
    if rnd.last is not None and not rnd.last.ok:
        last = rnd.last
        return rnd.finish(replace(last, initial_direction=whole.initial_direction))
    status = (PlanStatus.TIMEOUT if rnd.budget() is None else
              PlanStatus.INVALID_OUTPUT if rnd.last is not None else
              PlanStatus.BUDGET_EXHAUSTED)
    return rnd.finish(_failed(status, algorithm, params, whole.initial_direction))


def replan(scene: Scene, *, position: FloatArray, velocity: FloatArray,
           params: PlannerParams = _DEFAULT, rng: np.random.Generator,
           clock: Clock | None = None,
           algorithm: Algorithm | str = Algorithm.IMPROVED) -> PlanResult:
    """A replan from the leader's current state: :func:`plan_from_state` (the same lead-in,
    turn-around and checks as a mission's first plan)."""
    return plan_from_state(scene, position=position, velocity=velocity, params=params,
                           rng=rng, clock=clock, algorithm=algorithm)
