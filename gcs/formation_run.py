"""``swarm-gcs formation``: fly the paper's swarm offline and write JSON, CSV and plots."""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from agent.cliargs import non_negative_int
from gcs.offline import FlightLog, OfflineScenario, fly, metrics, perturbed_initial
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


def command(args: argparse.Namespace) -> int:
    modes = ["paper", "distributed"] if args.mode == "both" else [args.mode]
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
        help="0: the paper's table 1 states; other: seeded perturbation of the followers",
    )
    p.set_defaults(func=command)
