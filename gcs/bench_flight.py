"""``swarm-gcs bench flight``: fly many seeded missions and prove the safety bounds.

For every environment and seed the mission is planned and flown in each mode
(:func:`gcs.formation_run.fly_missions`, one first plan shared by the modes of a static
mission); each flight's :func:`gcs.mission_flight.mission_report` is kept. The table gives
per environment and mode: success rate, the smallest leader / follower clearance and
separation over all flights, the mean spacing-error RMS, the largest spacing error, and
the replans (mean per flight, and the largest). Failures are listed with their causes.
Progress goes to stderr; ``--json FILE`` writes every report and the table.
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from agent.cliargs import non_negative_int, positive_int
from gcs.formation_run import positive_seconds
from gcs.plan_cli import ALGORITHMS, ENVS

SCHEMA = "swarmlink.bench-flight/1"
MODES = ("paper", "distributed")


def fly_one(env: str, seed: int, modes: tuple[str, ...], algorithm: str,
            dynamic: bool, block_every_s: float | None = None) -> list[dict[str, Any]]:
    """The reports of one scene flown in each mode."""
    from gcs.formation_run import fly_missions, mission_config
    from gcs.mission_flight import mission_report

    cfg = mission_config(algorithm=algorithm, dynamic=dynamic, block_every_s=block_every_s)
    t0 = time.perf_counter()
    _, logs = fly_missions(env, seed, list(modes), cfg)
    wall = (time.perf_counter() - t0) / max(len(logs), 1)
    out = []
    for log in logs:
        r = mission_report(log, cfg, env=env, seed=seed)
        r["wall_time_s"] = wall
        out.append(r)
    return out


def summarize(reports: list[dict[str, Any]]) -> dict[str, Any]:
    """The table cell of a group of flights."""
    n = len(reports)
    rms = [r["spacing_error_rms_m"] for r in reports if r["spacing_error_rms_m"] is not None]
    mx = [r["spacing_error_max_m"] for r in reports if r["spacing_error_max_m"] is not None]
    replans = [len(r["replans"]) - 1 for r in reports]
    return {
        "flights": n,
        "success": sum(bool(r["success"]) for r in reports),
        "success_rate": sum(bool(r["success"]) for r in reports) / n if n else 0.0,
        "min_leader_clearance_m": min(r["min_obstacle_clearance_m"]["leader"] for r in reports),
        "min_follower_clearance_m": min(r["min_obstacle_clearance_m"]["followers"]
                                        for r in reports),
        "min_separation_m": min(r["min_separation_m"] for r in reports),
        "mean_spacing_error_rms_m": sum(rms) / len(rms) if rms else None,
        "max_spacing_error_m": max(mx) if mx else None,
        "mean_replans": sum(replans) / n if n else 0.0,
        "max_replans": max(replans) if replans else 0,
        "mean_flight_time_s": sum(r["flight_time_s"] for r in reports) / n if n else 0.0,
    }


def format_table(cells: dict[str, dict[str, dict[str, Any]]], dynamic: bool,
                 block_every_s: float | None = None) -> str:
    head = ("| env | mode | success | min leader clearance m | min follower clearance m | "
            "min separation m | spacing error RMS m (mean) | max m | replans mean / max |")
    kind = "dynamic" if dynamic else "static"
    if block_every_s is not None:
        kind += f", a sphere onto the path every {block_every_s:g} s"
    lines = [f"scenes: {kind}", head,
             "|" + "---|" * 9]
    for env, by_mode in cells.items():
        for mode, c in by_mode.items():
            rms = "n/a" if c["mean_spacing_error_rms_m"] is None else \
                f"{c['mean_spacing_error_rms_m']:.2f}"
            mx = "n/a" if c["max_spacing_error_m"] is None else f"{c['max_spacing_error_m']:.1f}"
            lines.append(
                f"| {env} | {mode} | {c['success']}/{c['flights']} | "
                f"{c['min_leader_clearance_m']:.1f} | {c['min_follower_clearance_m']:.1f} | "
                f"{c['min_separation_m']:.1f} | {rms} | {mx} | "
                f"{c['mean_replans']:.2f} / {c['max_replans']} |")
    return "\n".join(lines)


def bench_flight_main(args: argparse.Namespace) -> int:
    if args.block_every is not None and not args.dynamic:
        print("swarm-gcs bench flight: --block-every needs --dynamic", file=sys.stderr)
        return 2
    envs: list[str] = args.envs
    modes = tuple(args.modes)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    jobs = [(env, seed) for env in envs for seed in seeds]
    reports: list[dict[str, Any]] = []
    t0 = time.perf_counter()

    def progress(env: str, seed: int, rs: list[dict[str, Any]]) -> None:
        for r in rs:
            status = "ok" if r["success"] else "FAIL: " + "; ".join(r["failures"])
            print(f"[{len(reports):>3}/{len(jobs) * len(modes)}] {env} seed {seed} "
                  f"{r['mode']}: {status}", file=sys.stderr, flush=True)

    if args.jobs > 1:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            futs = [(env, seed, pool.submit(fly_one, env, seed, modes, args.algorithm,
                                            args.dynamic, args.block_every))
                    for env, seed in jobs]
            for env, seed, fut in futs:
                rs = fut.result()
                reports += rs
                progress(env, seed, rs)
    else:
        for env, seed in jobs:
            rs = fly_one(env, seed, modes, args.algorithm, args.dynamic, args.block_every)
            reports += rs
            progress(env, seed, rs)
    cells = {env: {mode: summarize([r for r in reports if r["env"] == env
                                    and r["mode"] == mode]) for mode in modes}
             for env in envs}
    table = format_table(cells, args.dynamic, args.block_every)
    print(table)
    failures = [r for r in reports if not r["success"]]
    for r in failures:
        print(f"failed: {r['env']} seed {r['seed']} {r['mode']}: " + "; ".join(r["failures"]))
    print(f"{len(reports)} flights in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if args.json is not None:
        doc = {"schema": SCHEMA, "dynamic": args.dynamic, "block_every_s": args.block_every,
               "algorithm": args.algorithm,
               "seeds": list(seeds), "table": cells, "flights": reports}
        from gcs.record import write_json

        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, doc)
    return 0


def _jobs(text: str) -> int:
    return positive_int(text)


def register_bench_flight(bench_subparsers: Any) -> argparse.ArgumentParser:
    """Add ``flight`` to the ``bench`` sub-parsers."""
    p: argparse.ArgumentParser = bench_subparsers.add_parser(
        "flight", help="fly N seeded missions per environment and check the safety bounds")
    p.add_argument("--envs", nargs="+", choices=ENVS, default=list(ENVS))
    p.add_argument("--seeds", type=positive_int, default=20, help="seeds per environment")
    p.add_argument("--first-seed", type=non_negative_int, default=0)
    p.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    p.add_argument("--algorithm", choices=ALGORITHMS, default="improved")
    p.add_argument("--dynamic", action="store_true", help="obstacles change in flight")
    p.add_argument("--block-every", type=positive_seconds, default=None, metavar="S",
                   help="with --dynamic (stress): every S s a sphere is put onto the path")
    p.add_argument("--jobs", type=_jobs, default=1, help="worker processes (default 1)")
    p.add_argument("--json", metavar="FILE", default=None)
    p.set_defaults(func=bench_flight_main)
    return p


__all__ = ["bench_flight_main", "fly_one", "format_table", "register_bench_flight", "summarize"]
