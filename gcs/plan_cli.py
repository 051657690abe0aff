"""CLI adapters for the planner: ``swarm-gcs plan`` and ``swarm-gcs bench plan``.

``gcs/cli.py`` owns the top-level parser and calls :func:`register_plan` and
:func:`register_bench_plan` with its sub-parser objects; each registered parser sets
``func`` to a callable ``(argparse.Namespace) -> int`` (the exit code: 0 success, 1 a
planning failure, 2 bad input). The clock (``time.perf_counter``) is supplied here, at the
edge; the core only receives it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from agent import wire
from agent.cliargs import non_negative_int, positive_int
from gcs.clearance import point_clearance
from gcs.planning import (
    Algorithm,
    PlannerParams,
    PlanningInputError,
    PlanResult,
    Problem,
    kernels,
    path_clearances,
    plan,
    plan_from_state,
    warm_up,
)
from gcs.scene import ENV_SPHERES, Scene, SceneError, make_scene

SCHEMA = wire.schema_of(wire.Plan)  # "swarmlink.plan/2": the bus's plan message
ENVS = tuple(ENV_SPHERES)
ALGORITHMS = tuple(a.value for a in Algorithm)

# Paper's table 2 (k = 3): per env and algorithm, (mean samples per round, mean time per
# round s, max time s, mean turn deg, initial cost, initial length m).
PAPER_TABLE2: dict[str, dict[str, tuple[float, float, float, float, float, float]]] = {
    "simple": {
        "improved": (49.56, 0.1269, 0.2415, 13.61, 9.5531, 3412.72),
        "informed": (244.33, 0.2881, 0.5671, 14.43, 10.1541, 3425.81),
        "target-bias": (134.00, 0.1945, 0.4548, 15.51, 10.8877, 3415.61),
    },
    "general": {
        "improved": (199.29, 0.2363, 0.6304, 16.11, 11.3447, 3432.92),
        "informed": (296.00, 0.3289, 0.8209, 17.13, 12.1749, 3448.35),
        "target-bias": (441.85, 0.4832, 1.3785, 17.33, 12.2169, 3441.27),
    },
    "complex": {
        "improved": (533.36, 0.5888, 1.3909, 14.68, 11.8122, 3466.15),
        "informed": (831.71, 0.8757, 2.1414, 16.96, 12.1686, 3542.27),
        "target-bias": (1685.00, 1.5757, 3.8938, 16.91, 12.0146, 3486.19),
    },
}

__all__ = [
    "ALGORITHMS",
    "ENVS",
    "PAPER_TABLE2",
    "SCHEMA",
    "bench_plan_main",
    "plan_main",
    "plan_to_json",
    "register_bench_plan",
    "register_plan",
]


def _num(x: float) -> float | None:
    """JSON has no NaN/inf: they become null."""
    return float(x) if math.isfinite(x) else None


def plan_to_json(scene: Scene, params: PlannerParams, result: PlanResult, *,
                 plan_id: int = 0, time_s: float = 0.0) -> dict[str, Any]:
    """The plan document of one planning round: the wire's :class:`agent.wire.Plan`
    (the message the ground station publishes), as plain JSON data."""
    msg = wire.make_plan(
        plan_id=plan_id, time_s=time_s, path=result.path, safety_radii=result.safety_radii,
        status=result.status.value, algorithm=result.algorithm.value, cost=result.cost,
        length_m=result.length_m, mean_turn_deg=result.mean_turn_deg,
        planning_time_s=result.time_s, samples=result.samples,
        report=wire.plan_report(scene.to_dict(), params.to_dict(), [
            {"samples": it.samples, "time_s": it.time_s, "cost": it.cost,
             "length_m": it.length_m} for it in result.iterations]))
    doc: dict[str, Any] = json.loads(wire.encode(msg, fmt="json"))
    return doc


def _write_json(doc: object, target: str) -> None:
    text = json.dumps(doc, indent=2, allow_nan=False)
    if target == "-":
        sys.stdout.write(text + "\n")
    else:
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        Path(target).write_text(text + "\n", encoding="utf-8")


def _params(args: argparse.Namespace) -> PlannerParams:
    """PlannerParams from the vehicle flags (defaults: the paper's benchmark, no vehicle)."""
    return PlannerParams(turn_radius_m=args.turn_radius, track_margin_m=args.track_margin,
                         lead_in_latency_s=args.lead_in_latency, max_climb_deg=args.max_climb)


def _state_velocity(args: argparse.Namespace) -> np.ndarray | None:
    """The leader's velocity for ``--heading`` (course from +x, counter-clockwise, level)."""
    if args.heading is None:
        return None
    h = math.radians(args.heading)
    return float(args.speed) * np.array([math.cos(h), math.sin(h), 0.0])


def _plan_once(scene: Scene, params: PlannerParams, algorithm: str, seed: int,
               velocity: np.ndarray | None, keep_trees: bool) -> PlanResult:
    """From the scene's start: a benchmark round (theta_1 = 0) without a velocity, else a
    plan from the leader's state (lead-in, turn-around) as a mission's first plan."""
    rng = np.random.default_rng(seed)
    if velocity is None:
        return plan(Problem.from_scene(scene), params, algorithm=algorithm, rng=rng,
                    clock=time.perf_counter, keep_trees=keep_trees)
    return plan_from_state(scene, position=scene.start, velocity=velocity, params=params,
                           rng=rng, clock=time.perf_counter, algorithm=algorithm)


def plan_main(args: argparse.Namespace) -> int:
    """``swarm-gcs plan``: plan once and report (exit 0 ok, 1 no path, 2 bad input)."""
    try:
        params = _params(args)
        scene = make_scene(args.env, args.seed)
        result = _plan_once(scene, params, args.algorithm, args.seed, _state_velocity(args),
                            args.plot is not None)
    except (SceneError, ValueError) as exc:
        print(f"swarm-gcs plan: {exc}", file=sys.stderr)
        return 2
    summary = (f"{args.algorithm} env={args.env} seed={args.seed} status={result.status.value} "
               f"time={result.time_s * 1e3:.1f} ms samples={result.samples} "
               f"cost={result.cost:.4f} length={result.length_m:.1f} m "
               f"mean_turn={result.mean_turn_deg:.2f} deg segments={max(len(result.path) - 1, 0)}")
    print(summary, file=sys.stderr if args.json == "-" else sys.stdout)
    if args.json is not None:
        _write_json(plan_to_json(scene, params, result), args.json)
    if args.plot is not None:
        from gcs.plan_plots import plot_plan  # matplotlib only when asked

        plot_plan(scene, result, Path(args.plot),
                  title=f"{args.algorithm} — {args.env}, seed {args.seed}")
    return 0 if result.ok else 1


def register_plan(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``plan`` to ``subparsers`` (the object returned by ``add_subparsers``)."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "plan", help="plan the leader's path once in a seeded scene",
        description="Plan once with the improved RRT* (algorithm 1) or a baseline.")
    p.add_argument("--env", choices=ENVS, required=True, help="scene environment")
    p.add_argument("--seed", type=non_negative_int, required=True,
                   help="scene and planner seed (>= 0)")
    p.add_argument("--algorithm", choices=ALGORITHMS, required=True, help="planner")
    p.add_argument("--json", metavar="FILE|-", default=None,
                   help=f"write the {SCHEMA} document to FILE, or to stdout with '-'")
    p.add_argument("--plot", metavar="FILE.png", default=None,
                   help="draw the tree and path (3D and 2D projections)")
    _vehicle_args(p)
    p.set_defaults(func=plan_main)
    return p


def _vehicle_args(p: argparse.ArgumentParser) -> None:
    """The flyability flags shared by ``plan`` and ``bench plan`` (PlannerParams fields)."""
    p.add_argument("--turn-radius", type=float, default=0.0, metavar="M",
                   help="leader turn radius R_t, m: legs >= 2 R_t tan(theta_max/2) "
                        "(0: the paper's benchmark)")
    p.add_argument("--track-margin", type=float, default=0.0, metavar="M",
                   help="guidance track margin, m: clearance >= r_safe + margin, "
                        "R = clip(d - margin, r_safe, R'_safe) (0: paper)")
    p.add_argument("--max-climb", type=float, default=None, metavar="DEG",
                   help="largest leg flight-path angle |gamma|, deg (default: unlimited)")
    p.add_argument("--lead-in-latency", type=float, default=0.0, metavar="S",
                   help="lead-in latency, s (lead-in = R_t tan(theta_max/2) + v * latency)")
    p.add_argument("--heading", type=float, default=None, metavar="DEG",
                   help="plan from the leader's state at the start (course DEG from +x, "
                        "level, --speed), with lead-in and turn-around (default: the "
                        "benchmark's theta_1 = 0)")
    p.add_argument("--speed", type=float, default=100.0, metavar="MPS",
                   help="leader speed for --heading and --uturns, m/s (default 100)")


# ----------------------------------------------------------------------------- bench


def _trial(env: str, seed: int, algorithm: str, params: PlannerParams,
           keep_trees: bool, velocity: np.ndarray | None = None) -> tuple[Scene, PlanResult]:
    scene = make_scene(env, seed)
    return scene, _plan_once(scene, params, algorithm, seed, velocity, keep_trees)


def _path_extras(scene: Scene, params: PlannerParams, result: PlanResult) -> dict[str, float]:
    """Lowest vertex and least exact clearance (ground included) of a found path."""
    if not result.ok:
        return {"min_vertex_z_m": math.nan, "min_clearance_m": math.nan}
    d = path_clearances(result.path, scene.obstacles, params)
    return {"min_vertex_z_m": float(result.path[:, 2].min()), "min_clearance_m": float(d.min())}


def _cell(results: list[PlanResult],
          extras: list[dict[str, float]] | None = None) -> dict[str, float]:
    ok = [r for r in results if r.ok]
    times = [r.time_s for r in results]
    ex = extras or []
    low = [e["min_vertex_z_m"] for e in ex if math.isfinite(e["min_vertex_z_m"])]
    near = [e["min_clearance_m"] for e in ex if math.isfinite(e["min_clearance_m"])]

    def mean(xs: list[float]) -> float:
        return float(np.mean(xs)) if xs else math.nan

    return {
        "trials": float(len(results)),
        "success_rate": len(ok) / len(results) if results else math.nan,
        "mean_samples": mean([float(r.samples) for r in results]),
        "mean_time_s": mean(times),
        "median_time_s": float(np.median(times)) if times else math.nan,
        "max_time_s": float(np.max(times)) if times else math.nan,
        "mean_turn_deg": mean([r.mean_turn_deg for r in ok]),
        "initial_cost": mean([r.cost for r in ok]),
        "initial_length_m": mean([r.length_m for r in ok]),
        "first_iteration_cost": mean([r.first_cost for r in ok]),
        "first_iteration_length_m": mean([r.first_length_m for r in ok]),
        "min_vertex_z_m": float(min(low)) if low else math.nan,
        "min_clearance_m": float(min(near)) if near else math.nan,
    }


def _fmt(x: float, spec: str) -> str:
    return format(x, spec) if math.isfinite(x) else "-"


def format_table(cells: dict[str, dict[str, dict[str, float]]]) -> str:
    """Table 2 with our figures beside the paper's (ours / paper) per cell."""
    head = ("| env | algorithm | samples/round | mean time/round ms | max time ms | "
            "mean turn deg | initial cost | initial length m | success |")
    lines = [head, "|" + "---|" * 9]
    for env, by_alg in cells.items():
        for alg, c in by_alg.items():
            pa = PAPER_TABLE2.get(env, {}).get(alg)
            pp = pa if pa is not None else (math.nan,) * 6
            lines.append(
                f"| {env} | {alg} | {_fmt(c['mean_samples'], '.1f')} / {_fmt(pp[0], '.2f')} "
                f"| {_fmt(c['mean_time_s'] * 1e3, '.1f')} / {_fmt(pp[1] * 1e3, '.1f')} "
                f"| {_fmt(c['max_time_s'] * 1e3, '.1f')} / {_fmt(pp[2] * 1e3, '.1f')} "
                f"| {_fmt(c['mean_turn_deg'], '.2f')} / {_fmt(pp[3], '.2f')} "
                f"| {_fmt(c['initial_cost'], '.4f')} / {_fmt(pp[4], '.4f')} "
                f"| {_fmt(c['initial_length_m'], '.1f')} / {_fmt(pp[5], '.2f')} "
                f"| {_fmt(c['success_rate'] * 100, '.0f')} % |")
    return "\n".join(lines)


def bench_plan_main(args: argparse.Namespace) -> int:
    """``swarm-gcs bench plan``: table 2, ours beside the paper's. Exit 1 if any
    improved-RRT* trial failed."""
    try:
        params = _params(args)
    except ValueError as exc:
        print(f"swarm-gcs bench plan: {exc}", file=sys.stderr)
        return 2
    if args.uturns:
        return _bench_uturns(args, params)
    velocity = _state_velocity(args)
    envs: list[str] = list(args.envs)
    algorithms: list[str] = list(args.algorithms)
    plots = Path(args.plots) if args.plots else None
    cells: dict[str, dict[str, dict[str, float]]] = {}
    trials_out: list[dict[str, Any]] = []
    total = len(envs) * len(algorithms) * args.trials
    done = 0
    # Warm up before timing, as a mission does at process start: the numba kernels' first
    # call (compilation with a cold cache, loading with a warm one) is measured and
    # reported on its own line, then gcs.planning.warm_up plans once per algorithm.
    jit_s = kernels.warm_up(time.perf_counter)
    warm_up(time.perf_counter, params)
    for env in envs:
        cells[env] = {}
        for alg in algorithms:
            results: list[PlanResult] = []
            extras: list[dict[str, float]] = []
            for seed in range(args.trials):
                keep = plots is not None and seed == 0
                try:
                    scene, result = _trial(env, seed, alg, params, keep, velocity)
                except (SceneError, PlanningInputError) as exc:
                    print(f"swarm-gcs bench plan: {env} seed {seed}: {exc}", file=sys.stderr)
                    return 2
                results.append(result)
                extras.append(_path_extras(scene, params, result))
                done += 1
                print(f"[{done}/{total}] {env} {alg} seed={seed} {result.status.value} "
                      f"{result.time_s * 1e3:.1f} ms samples={result.samples} "
                      f"cost={result.cost:.4f}", file=sys.stderr, flush=True)
                trials_out.append({"env": env, "algorithm": alg, "seed": seed,
                                   "status": result.status.value, "time_s": result.time_s,
                                   "samples": result.samples, "cost": _num(result.cost),
                                   "length_m": _num(result.length_m),
                                   "mean_turn_deg": _num(result.mean_turn_deg)})
                if keep and plots is not None:
                    from gcs.plan_plots import plot_plan

                    plot_plan(scene, result, plots / f"plan_{env}_{alg}.png",
                              title=f"{alg} — {env}, seed {seed}")
            cells[env][alg] = _cell(results, extras)
    print(format_table(cells))
    print(f"JIT warm-up (numba kernels, first call, not in the round times): {jit_s:.3f} s")
    if args.json:
        doc = {"schema": "swarmlink.bench-plan/1", "trials": args.trials,
               "jit_warmup_s": jit_s, "heading_deg": args.heading,
               "params": params.to_dict(),
               "cells": {e: {a: {k: _num(v) for k, v in c.items()} for a, c in d.items()}
                         for e, d in cells.items()},
               "paper": PAPER_TABLE2, "runs": trials_out}
        _write_json(doc, args.json)
    failed = any(c["success_rate"] < 1.0 for d in cells.values()
                 for a, c in d.items() if a == Algorithm.IMPROVED.value)
    return 1 if failed else 0


UTURN_SCENES = (("simple", 0), ("general", 1), ("complex", 2))
"""Scenes of the U-turn replan benchmark (``bench plan --uturns``)."""
UTURN_ANGLES_DEG = (0.0, 90.0, 135.0, 180.0)
"""Angles between the leader's velocity and the goal's bearing (alternately left and
right of it), deg."""


def uturn_starts(scene: Scene, count: int, seed: int, clearance_m: float) -> list[np.ndarray]:
    """``count`` positions uniform in x, y in [200, 2000] m, z in [150, 500] m with more
    than ``clearance_m`` (150 m) clearance to every obstacle and the ground."""
    rng = np.random.default_rng(100 + seed)
    out: list[np.ndarray] = []
    while len(out) < count:
        p = rng.uniform([200.0, 200.0, 150.0], [2000.0, 2000.0, 500.0])
        if point_clearance(p[None], scene.obstacles)[0] > clearance_m:
            out.append(p)
    return out


def _bench_uturns(args: argparse.Namespace, params: PlannerParams) -> int:
    """Replans at an angle to the goal: found of N per angle, time mean / max."""
    jit_s = kernels.warm_up(time.perf_counter)
    warm_up(time.perf_counter, params)
    alg = args.algorithms[0]
    rows: list[dict[str, Any]] = []
    print("| scene | " + " | ".join(f"{a:.0f} deg" for a in UTURN_ANGLES_DEG)
          + " | mean time ms | max time ms |")
    print("|---|" + "---|" * (len(UTURN_ANGLES_DEG) + 2))
    for env, seed in UTURN_SCENES:
        scene = make_scene(env, seed)
        starts = uturn_starts(scene, args.trials, seed, 150.0)
        found: list[int] = []
        times: list[float] = []
        for rel in UTURN_ANGLES_DEG:
            n_ok = 0
            for i, pos in enumerate(starts):
                to_goal = scene.goal - pos
                h = math.atan2(to_goal[1], to_goal[0]) + math.radians(rel) * (1 if i % 2 else -1)
                vel = args.speed * np.array([math.cos(h), math.sin(h), 0.0])
                try:
                    r = plan_from_state(scene, position=pos, velocity=vel, params=params,
                                        rng=np.random.default_rng(i), clock=time.perf_counter,
                                        algorithm=alg)
                except PlanningInputError:
                    continue
                n_ok += int(r.ok)
                times.append(r.time_s)
                print(f"{env} seed {seed} {rel:.0f} deg start {i}: {r.status.value} "
                      f"{r.time_s * 1e3:.1f} ms", file=sys.stderr, flush=True)
            found.append(n_ok)
        t_ms = np.array(times) * 1e3
        mean_ms = float(t_ms.mean()) if t_ms.size else math.nan
        max_ms = float(t_ms.max()) if t_ms.size else math.nan
        print(f"| {env} seed {seed} | " + " | ".join(f"{f} / {args.trials}" for f in found)
              + f" | {_fmt(mean_ms, '.1f')} | {_fmt(max_ms, '.1f')} |")
        rows.append({"env": env, "seed": seed, "angles_deg": list(UTURN_ANGLES_DEG),
                     "found": found, "trials": args.trials, "mean_time_s": _num(mean_ms / 1e3),
                     "max_time_s": _num(max_ms / 1e3)})
    print(f"JIT warm-up (numba kernels, first call, not in the times): {jit_s:.3f} s")
    if args.json:
        _write_json({"schema": "swarmlink.bench-uturn/1", "params": params.to_dict(),
                     "algorithm": alg, "rows": rows}, args.json)
    return 0


def register_bench_plan(bench_subparsers: Any) -> argparse.ArgumentParser:
    """Add ``plan`` to the ``bench`` command's sub-parsers."""
    p: argparse.ArgumentParser = bench_subparsers.add_parser(
        "plan", help="table 2: every planner on seeded scenes, beside the paper's figures",
        description="Run every algorithm on N seeded scenes per environment and print "
                    "table 2 (ours / paper).")
    p.add_argument("--trials", type=positive_int, default=20,
                   help="seeded scenes per environment (>= 1)")
    p.add_argument("--envs", nargs="+", choices=ENVS, default=list(ENVS), metavar="ENV",
                   help=f"environments (default: all of {', '.join(ENVS)})")
    p.add_argument("--algorithms", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS),
                   metavar="ALG", help=f"algorithms (default: all of {', '.join(ALGORITHMS)})")
    p.add_argument("--json", metavar="FILE", default=None, help="write all results to FILE")
    p.add_argument("--plots", metavar="DIR", default=None,
                   help="draw fig. 8-13 analogues (tree + path, 3D and 2D) per algorithm")
    p.add_argument("--uturns", action="store_true",
                   help="instead of table 2: replans from --trials random free positions "
                        "per scene (simple 0, general 1, complex 2) with the velocity at "
                        "0 / 90 / 135 / 180 deg to the goal's bearing")
    _vehicle_args(p)
    p.set_defaults(func=bench_plan_main)
    return p
