"""Path cost (eq. 5), metrics, and the SPEC §5 validity check shared by every planner."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from gcs.clearance import ObstacleSet, segment_clearance
from gcs.planning import kernels
from gcs.planning.params import PlannerParams
from gcs.planning.problem import Problem
from gcs.scene import Scene

FloatArray = NDArray[np.float64]

__all__ = ["PathReport", "edge_cost", "evaluate_path", "leg_shortfalls", "path_clearances",
           "safety_radii", "turn_angles"]


def edge_cost(length_m: FloatArray, turn_rad: FloatArray, clearance_m: FloatArray,
              l_se_m: float, params: PlannerParams) -> FloatArray:
    """Cost (5) of segments: f_i = w1 l_i/L_se + w2 theta_i/theta_max + w3 max(1 - d_i'/d0, 0)."""
    out: FloatArray = (params.w1 * length_m / l_se_m
                       + params.w2 * turn_rad / params.theta_max_rad
                       + params.w3 * np.maximum(1.0 - clearance_m / params.d0_m, 0.0))
    return out


def turn_angles(path: FloatArray, initial_direction: FloatArray | None) -> FloatArray:
    """(N, 3) path -> (N-1,) turn angle theta_i of each segment against the previous one.

    theta_1 is measured against ``initial_direction`` (a replan) or is 0 (a first plan).
    """
    seg = np.diff(path, axis=0)
    norm = np.linalg.norm(seg, axis=1)
    u = seg / np.maximum(norm, 1e-300)[:, None]
    out = np.zeros(seg.shape[0])
    if seg.shape[0] > 1:
        cos = np.einsum("ij,ij->i", u[:-1], u[1:])
        out[1:] = np.arccos(np.clip(cos, -1.0, 1.0))
    if initial_direction is not None and seg.shape[0] > 0:
        out[0] = math.acos(max(-1.0, min(1.0, float(u[0] @ initial_direction))))
    return out


def leg_shortfalls(path: FloatArray, initial_direction: FloatArray | None,
                   params: PlannerParams) -> FloatArray:
    """(N-1,) how much each leg is shorter than its two fillets need, m (<= 0: flyable).

    Per-vertex leg rule: l_i >= R_t (tan(theta_i / 2) + tan(theta_{i+1} / 2)), where
    theta_i is the turn at the leg's first vertex (against ``initial_direction`` for the
    first leg; 0 without one) and theta_{i+1} the turn at its last vertex (0 at the goal).
    The tree's uniform rule (interior legs >= 2 R_t tan(theta_max / 2), end legs >= R_t
    tan(theta_max / 2)) implies it. With R_t = 0 it is minus the lengths.
    """
    p = np.asarray(path, dtype=np.float64)
    lengths = np.linalg.norm(np.diff(p, axis=0), axis=1)
    turns = turn_angles(p, initial_direction)
    t = params.turn_radius_m * np.tan(0.5 * turns)  # tangent length at each leg's start
    need = t + np.append(t[1:], 0.0)
    out: FloatArray = need - lengths
    return out


def path_clearances(path: FloatArray, obstacles: ObstacleSet, params: PlannerParams, *,
                    reference: bool = False) -> FloatArray:
    """(N-1,) exact clearance d_i of each segment of ``path`` to ``obstacles`` (the ground
    included), certified (value - clearance_tol_m, never above the truth), capped at
    max(R'_safe + track_margin, d0), m: what the validator, cost (5) and the safety radii
    use. ``reference=True``: the numpy :func:`gcs.clearance.segment_clearance`, else the
    kernel :func:`gcs.planning.kernels.segment_clearance_pairs`."""
    p = np.asarray(path, dtype=np.float64)
    tol = params.clearance_tol_m
    top = max(params.r_safe_max_m + params.track_margin_m, params.d0_m)
    if reference:
        clear = segment_clearance(p[:-1], p[1:], obstacles, cap_m=top + tol, tol_m=tol) - tol
    else:
        spheres, cones = obstacles.packed
        clear = kernels.segment_clearance_pairs(np.ascontiguousarray(p[:-1]),
                                                np.ascontiguousarray(p[1:]), spheres, cones,
                                                obstacles.ground, top + tol, tol) - tol
    out: FloatArray = np.minimum(clear, top)
    return out


def safety_radii(path: FloatArray, obstacles: ObstacleSet | Scene,
                 params: PlannerParams) -> FloatArray:
    """(N-1,) safety radius sequence R of ``path`` against ``obstacles`` (or a scene's),
    e.g. after an obstacle moved: R_i = clip(d_i - track_margin_m, r_safe, R'_safe) with
    d_i the exact segment clearance (ground included), the clearance the flown track keeps
    (the guidance stays within track_margin of the polyline). A segment whose d_i is below
    r_safe + track_margin reads r_safe here: check it with :func:`gcs.planning.blocked`."""
    obs = obstacles.obstacles if isinstance(obstacles, Scene) else obstacles
    p = np.asarray(path, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 2 or not np.all(np.isfinite(p)):
        raise ValueError("path must be a finite (N >= 2, 3) array")
    d = path_clearances(p, obs, params)
    out: FloatArray = np.clip(d - params.track_margin_m, params.r_safe_m, params.r_safe_max_m)
    return out


@dataclass(frozen=True, kw_only=True)
class PathReport:
    """Metrics of a path and whether it is valid by SPEC §5."""

    valid: bool
    """True when every check passed."""
    problems: tuple[str, ...]
    """Human-readable reasons when not valid."""
    length_m: float
    """Total length, m."""
    cost: float
    """Cost (5), summed over segments."""
    mean_turn_deg: float
    """Mean turn over the path's turns (theta_1 included only on a replan), degrees."""
    turns_rad: FloatArray
    """(N-1,) turn per segment."""
    clearances_m: FloatArray
    """(N-1,) clearance per segment d_i, ground included, capped at
    max(R'_safe + track_margin, d0) (certified: value - tol)."""
    safety_radii_m: FloatArray
    """(N-1,) safety radius sequence R: clip(d_i - track_margin, r_safe, R'_safe)."""
    leg_shortfall_m: FloatArray = field(default_factory=lambda: np.zeros(0))
    """(N-1,) see :func:`leg_shortfalls` (<= 0 everywhere on a valid path)."""


def _close(a: FloatArray, b: FloatArray) -> bool:
    """np.allclose(a, b, atol=1e-6) for two 3-vectors, without its per-call cost."""
    return all(abs(x - y) <= 1e-6 + 1e-5 * abs(y) for x, y in zip(a.tolist(), b.tolist(),
                                                                  strict=True))


def _is_lead_in(turns: FloatArray, problem: Problem, lengths: FloatArray) -> bool:
    """Whether leg 0 is a lead-in: a problem with an initial direction, leg 0 straight
    along it (turn <= 1e-6 rad) and followed by at least one more leg (a single leg is the
    goal leg, which needs the margin)."""
    return (problem.initial_direction is not None and turns.shape[0] >= 2
            and float(turns[0]) <= 1e-6 and float(lengths[0]) > 0.0)


def evaluate_path(path: FloatArray, problem: Problem, params: PlannerParams, *,
                  reference: bool = False) -> PathReport:
    """Check ``path`` (N, 3) against SPEC §5 and compute its metrics.

    Checks: end points, box, segment length, turns <= theta_max (the first against the
    problem's initial direction), flight-path angles <= max_climb_deg (not for a first leg
    straight along the initial direction), clearance >= r_safe + track_margin from every
    obstacle and the ground (a first leg straight along the initial direction and followed
    by more legs, i.e. a lead-in, needs only r_safe except its last R_t tan(theta_2 / 2),
    the fillet into leg 2; R of every segment, the lead-in's included, is
    clip(d - track_margin, r_safe, R'_safe)), and (with a turn radius) the per-vertex leg
    rule of
    :func:`leg_shortfalls`. Segment clearances are exact (within ``clearance_tol_m``,
    never above the true value):
    :func:`gcs.planning.kernels.segment_clearance_pairs`, or with ``reference=True`` the
    numpy :func:`gcs.clearance.segment_clearance` it is tested against. Either is
    independent of the lower bound the tree uses.
    """
    p = np.asarray(path, dtype=np.float64)
    problems: list[str] = []
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 2:
        empty = np.zeros(0)
        return PathReport(valid=False, problems=("path must be (N >= 2, 3)",), length_m=math.nan,
                          cost=math.nan, mean_turn_deg=math.nan, turns_rad=empty,
                          clearances_m=empty, safety_radii_m=empty)
    if not np.all(np.isfinite(p)):
        problems.append("path has non-finite points")
        p = np.nan_to_num(p)
    if not _close(p[0], problem.start):
        problems.append(f"path starts at {p[0].tolist()}, not at {problem.start.tolist()}")
    if not _close(p[-1], problem.goal):
        problems.append(f"path ends at {p[-1].tolist()}, not at {problem.goal.tolist()}")
    out_of_box = np.nonzero(np.any((p < problem.bounds_min - 1e-9)
                                   | (p > problem.bounds_max + 1e-9), axis=1))[0]
    if out_of_box.size:
        problems.append(f"points {out_of_box.tolist()} are outside the box")
    lengths = np.linalg.norm(np.diff(p, axis=0), axis=1)
    short = np.nonzero(lengths < params.min_segment_m * (1 - 1e-9))[0]
    if short.size:
        problems.append(f"segments {short.tolist()} are shorter than {params.min_segment_m} m")
    turns = turn_angles(p, problem.initial_direction)
    sharp = np.nonzero(turns > params.theta_max_rad + 1e-9)[0]
    if sharp.size:
        problems.append(f"segments {sharp.tolist()} turn more than {params.theta_max_deg} deg: "
                        f"{np.degrees(turns[sharp]).round(2).tolist()}")
    short_legs = leg_shortfalls(p, problem.initial_direction, params)
    unflyable = np.nonzero(short_legs > 1e-6)[0]
    if params.turn_radius_m > 0 and unflyable.size:
        problems.append(f"legs {unflyable.tolist()} are shorter than their fillets need "
                        f"(R_t {params.turn_radius_m} m) by "
                        f"{np.round(short_legs[unflyable], 2).tolist()} m")
    if params.max_climb_deg is not None:
        seg = np.diff(p, axis=0)
        sin_g = np.abs(seg[:, 2]) / np.maximum(lengths, 1e-300)
        steep = sin_g > params.max_climb_sin + 1e-12
        d0 = problem.initial_direction
        if d0 is not None and steep.size and turns[0] <= 1e-6:
            steep[0] = False  # a lead-in along the velocity: what the leader already flies
        if steep.any():
            idx = np.nonzero(steep)[0]
            problems.append(f"legs {idx.tolist()} climb or descend steeper than "
                            f"{params.max_climb_deg} deg: "
                            f"{np.degrees(np.arcsin(np.minimum(sin_g[idx], 1))).round(2).tolist()}")
    clear = path_clearances(p, problem.obstacles, params, reference=reference)
    need = np.full(clear.shape[0], params.required_clearance_m)
    if _is_lead_in(turns, problem, lengths):
        # A lead-in straight along the leader's velocity (a plan from a state, FINDING 4):
        # the leader is already flying it, so its flown error is the straight-line tracking
        # error, not the margin: r_safe. Its last t = R_t tan(theta_2 / 2) (where the fillet
        # into leg 2 starts; the flown track cuts that corner by up to the margin) needs
        # r_safe + margin, as everything from the tree's root on.
        need[0] = params.r_safe_m
        tail = min(float(lengths[0]), params.tangent_m(float(turns[1])))
        if tail > 0.0:
            u0 = (p[1] - p[0]) / lengths[0]
            knee = np.vstack([p[1] - tail * u0, p[1]])
            c_tail = float(path_clearances(knee, problem.obstacles, params,
                                           reference=reference)[0])
            if c_tail < params.required_clearance_m:
                problems.append(f"the lead-in's last {tail:.1f} m (the fillet into leg 1) "
                                f"come within {c_tail:.2f} m of an obstacle or the ground "
                                f"(< r_safe + margin {params.required_clearance_m} m)")
    close = np.nonzero(clear < need)[0]
    if close.size:
        problems.append(f"segments {close.tolist()} come within "
                        f"{np.round(clear[close], 2).tolist()} m of an obstacle or the ground "
                        f"(< {np.round(need[close], 2).tolist()} m: r_safe, + margin after "
                        "a lead-in)")
    cost = float(edge_cost(lengths, turns, clear, problem.straight_length, params).sum())
    counted = turns if problem.initial_direction is not None else turns[1:]
    mean_turn = float(np.degrees(counted.mean())) if counted.size else 0.0
    return PathReport(valid=not problems, problems=tuple(problems), length_m=float(lengths.sum()),
                      cost=cost, mean_turn_deg=mean_turn, turns_rad=turns, clearances_m=clear,
                      safety_radii_m=np.clip(clear - params.track_margin_m, params.r_safe_m,
                                             params.r_safe_max_m),
                      leg_shortfall_m=short_legs)
