"""``swarm-gcs formation``: fly the paper's swarm offline and write JSON, CSV and plots.

Without ``--env`` the leader flies the scripted path (:func:`gcs.offline.scripted_path`)
and ``formation.json`` is written; with ``--env`` the mission is planned through the
seeded scene and flown (:mod:`gcs.mission_flight`), and the mission record
(:mod:`gcs.record`) with fig. 14-21 is written, per mode in ``DIR/MODE/`` for
``--mode both``."""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from agent.cliargs import non_negative_int
from gcs.mission_flight import MissionConfig, MissionLog
from gcs.offline import FlightLog, OfflineScenario, fly, metrics, perturbed_initial
from gcs.plan_cli import ALGORITHMS, ENVS
from gcs.planning import PlanningInputError
from gcs.scene import Scene, SceneError, make_scene
from sim_vehicle import dynamics

SCHEMA = "swarmlink.formation/1"

CSV_COLUMNS = (
    "mode",
    "t",
    "vehicle",
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "v_g",
    "gamma",
    "chi",
    "v_g_c",
    "gamma_c",
    "chi_c",
    "spacing_error",
    "spacing",
    "d_fr",
    "tracking_error",
)


def scenario_for_seed(seed: int) -> OfflineScenario:
    """Seed 0: table 1 exactly. Any other seed: table 1 with seeded follower perturbations."""
    if seed == 0:
        return OfflineScenario()
    return OfflineScenario(initial=perturbed_initial(np.random.default_rng(seed)))


def write_csv(logs: list[FlightLog], path: Path) -> None:
    """One row per vehicle and control step; angles in rad, SI units."""
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for log in logs:
            x = log.x
            vel = dynamics.velocity(x.reshape(-1, 6)).reshape(x.shape[0], x.shape[1], 3)
            for k in range(log.t.size):
                for i in range(x.shape[1]):
                    if i == 0:
                        extra: list[Any] = ["", "", f"{log.d_target[k]:.3f}", ""]
                    else:
                        extra = [
                            f"{log.spacing_error[k, i - 1]:.5f}",
                            f"{log.spacing[k, i - 1]:.4f}",
                            f"{log.d_target[k]:.3f}",
                            f"{log.tracking_error[k, i - 1]:.5f}",
                        ]
                    w.writerow(
                        [log.mode, f"{log.t[k]:.3f}", i]
                        + [f"{v:.4f}" for v in x[k, i, :3]]
                        + [f"{v:.4f}" for v in vel[k, i]]
                        + [f"{x[k, i, 3]:.4f}", f"{x[k, i, 4]:.6f}", f"{x[k, i, 5]:.6f}"]
                        + [f"{v:.6f}" for v in log.vc[k, i]]
                        + extra
                    )


def scenario_summary(sc: OfflineScenario) -> dict[str, Any]:
    return {
        "initial_states": sc.initial.tolist(),
        "path": sc.path.tolist(),
        "safety_radii_m": sc.safety_radii.tolist(),
        "shape": sc.shape,
        "topology": {"A": sc.topology.A.tolist(), "K": sc.topology.K.tolist()},
        "lambda_x": sc.gains.lambda_x,
        "lambda_v": sc.gains.lambda_v,
        "kappa_per_s": sc.estimator.kappa_per_s,
        "c_per_s": [sc.airframe.c1_per_s, sc.airframe.c2_per_s, sc.airframe.c3_per_s],
        "speed_band_m_s": [sc.airframe.v_min_m_s, sc.airframe.v_max_m_s],
        "gamma_max_rad": sc.airframe.gamma_max_rad,
        "chi_rate_max_rad_s": sc.airframe.chi_rate_max_rad_s,
        "dt_control_s": sc.dt_control,
        "substeps": sc.substeps,
        "hold_compensation": sc.hold_compensation,
    }


def run(out: Path, modes: list[str], seed: int, *, plots: bool = True) -> dict[str, Any]:
    """Fly, then write formation.json, trajectory.csv and the plots into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    sc = scenario_for_seed(seed)
    logs, results, files = [], {}, {"json": "formation.json", "csv": "trajectory.csv"}
    for mode in modes:
        print(f"flying {mode} mode ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        log = fly(sc, mode)
        results[mode] = metrics(log)
        print(
            f"  {mode}: {log.t[-1]:.1f} s simulated in {time.perf_counter() - t0:.1f} s, "
            f"converged in {results[mode]['converge_time_s']} s",
            file=sys.stderr,
            flush=True,
        )
        logs.append(log)
    write_csv(logs, out / "trajectory.csv")
    plot_files: list[str] = []
    if plots:
        from gcs.formation_plots import plot_all

        for log in logs:
            plot_files += [p.name for p in plot_all(log, out)]
    report = {
        "schema": SCHEMA,
        "seed": seed,
        "scenario": scenario_summary(sc),
        "spacing_error_definition": (
            "|r_i - r_0 - d_FR R(leader) s_i|, d_FR of the leader's segment"
        ),
        "converge_threshold_m": 1.0,
        "modes": results,
        "files": {**files, "plots": plot_files},
    }
    (out / "formation.json").write_text(json.dumps(report, indent=2))
    return report


def _fmt(value: object, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def mission_config(*, algorithm: str, dynamic: bool,
                   block_every_s: float | None = None) -> MissionConfig:
    """The offline mission's configuration (table 1 exactly; planner from the airframe);
    ``block_every_s``: the path-blocking stress option (MissionConfig.block_every_s)."""
    return MissionConfig(algorithm=algorithm, dynamic=dynamic, block_every_s=block_every_s)


def positive_seconds(text: str) -> float:
    """argparse type: a finite number of seconds > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid number: {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text} must be finite and > 0")
    return v


_WARM = [False]


def warm_up_planner() -> None:
    """Compile the planner's kernels once per process, so no plan in flight pays JIT time."""
    if not _WARM[0]:
        from gcs.planning import warm_up

        warm_up(time.perf_counter)
        _WARM[0] = True


def fly_missions(env: str, seed: int, modes: list[str], cfg: MissionConfig,
                 ) -> tuple[Scene, list[MissionLog]]:
    """Plan and fly one seeded scene in each mode; a static mission plans once for both."""
    from gcs.mission_flight import (
        fly_mission,
        mission_departure,
        mission_planner_params,
        plan_with_retries,
    )

    warm_up_planner()
    sc = cfg.vehicles
    scene = make_scene(env, seed, departure=mission_departure(sc, cfg.planner))
    initial = None
    if not cfg.dynamic:  # both modes fly the same first plan
        initial, spent = plan_with_retries(scene, sc.initial[0, :3],
                                           dynamics.velocity(sc.initial[:1])[0], cfg,
                                           cfg.planner or mission_planner_params(sc),
                                           np.random.default_rng([seed, 2]), time.perf_counter)
        if initial is not None:
            initial = replace(initial, time_s=spent)  # measured, for the report only
    logs = [fly_mission(scene, cfg, mode, seed=seed, clock=time.perf_counter, initial=initial,
                        plan_first=cfg.dynamic)
            for mode in modes]
    return scene, logs


def write_mission(out: Path, log: MissionLog, cfg: MissionConfig, *, env: str, seed: int,
                  plots: bool = True) -> dict[str, Any]:
    """The mission record (gcs.record) and fig. 14-21 of one flight into ``out``."""
    from gcs.mission_flight import mission_report
    from gcs.record import FILES, Trajectory, write_record

    report = mission_report(log, cfg, env=env, seed=seed)
    f = log.flight
    plot_files: list[Path] = []
    if plots:
        from gcs.mission_plots import plot_mission

        plot_files = plot_mission(log, cfg, out)
    report["files"] = [*FILES, *(p.name for p in plot_files)]
    write_record(out, report=report, scene=log.scene0, events=log.events, plans=log.plans,
                 trajectory=Trajectory(f.t, f.x, f.vc, f.spacing_error))
    return report


def mission_command(args: argparse.Namespace, modes: list[str]) -> int:
    out = Path(args.out)
    cfg = mission_config(algorithm=args.algorithm, dynamic=args.dynamic,
                         block_every_s=args.block_every)
    print(f"planning and flying {args.env} seed {args.seed} ({', '.join(modes)}) ...",
          file=sys.stderr, flush=True)
    try:
        _, logs = fly_missions(args.env, args.seed, modes, cfg)
    except (SceneError, PlanningInputError) as exc:
        print(f"swarm-gcs formation: {exc}", file=sys.stderr)
        return 2
    ok = True
    for log in logs:
        target = out / log.mode if len(modes) > 1 else out
        r = write_mission(target, log, cfg, env=args.env, seed=args.seed)
        ok = ok and bool(r["success"])
        c = r["min_obstacle_clearance_m"]
        print(f"{log.mode:>11}: success {r['success']}, flight {r['flight_time_s']:.1f} s, "
              f"plans {len(r['replans'])}, clearance leader {c['leader']:.1f} m / followers "
              f"{c['followers']:.1f} m, min separation {r['min_separation_m']:.1f} m, spacing "
              f"error RMS {_fmt(r['spacing_error_rms_m'], '.2f')} m"
              + "".join(f"\n    {why}" for why in r["failures"]))
        print(f"wrote {target / 'report.json'} and the record beside it")
    return 0 if ok else 1


def command(args: argparse.Namespace) -> int:
    modes = ["paper", "distributed"] if args.mode == "both" else [args.mode]
    if args.block_every is not None and not args.dynamic:
        print("swarm-gcs formation: --block-every needs --dynamic", file=sys.stderr)
        return 2
    if args.env is not None:
        return mission_command(args, modes)
    if args.dynamic or args.algorithm != "improved" or args.block_every is not None:
        print("swarm-gcs formation: --dynamic, --block-every and --algorithm need --env",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    report = run(out, modes, args.seed)
    for mode, m in report["modes"].items():
        print(
            f"{mode:>11}: converge {_fmt(m['converge_time_s'], '.2f')} s, steady RMS "
            f"{_fmt(m['steady_rms_spacing_error_m'], '.3f')} m, max after converge "
            f"{_fmt(m['max_spacing_error_after_converge_m'], '.3f')} m, min separation "
            f"{m['min_separation_m']:.1f} m, saturations {m['saturation_counts']}"
        )
    print(f"wrote {out / 'formation.json'} and {out / 'trajectory.csv'}")
    print("plots: " + ", ".join(str(out / p) for p in report["files"]["plots"]))
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("formation", help="fly the paper's swarm offline (JSON, CSV, plots)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--mode", choices=("paper", "distributed", "both"), default="both")
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=0,
        help="with --env: the scene's seed; without: 0 = the paper's table 1 states, "
        "other = seeded perturbation of the followers",
    )
    p.add_argument(
        "--env",
        choices=ENVS,
        default=None,
        help="plan through this seeded scene and fly the mission (default: the scripted path)",
    )
    p.add_argument("--algorithm", choices=ALGORITHMS, default="improved", help="with --env")
    p.add_argument(
        "--dynamic", action="store_true", help="with --env: obstacles change in flight (SPEC §5)"
    )
    p.add_argument(
        "--block-every", type=positive_seconds, default=None, metavar="S",
        help="with --dynamic (stress): every S s of flight a sphere is put onto the path "
        "beyond the keep-out, forcing a replan",
    )
    p.set_defaults(func=command)
