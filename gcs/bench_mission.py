"""``swarm-gcs bench mission``: the loopback mission over seeds, and scale runs (issue 10
item 7).

    swarm-gcs bench mission [--envs simple general complex] [--seeds N] [--mode M]
                            [--personality P] [--scale N …] [--scale-seconds S]
                            [--out DIR] [--timeout S] [--json FILE]

**Missions**: for each environment and seed 0..N−1, one ``swarm-gcs demo`` run (simulator +
agents + ground station as processes, real loopback sockets and Zenoh, wall clock), its
``report.json`` read back; per environment the success rate (SPEC §6 as the ground
station's record judges it), the rate of runs that reached the target, the worst
separation and clearance, the median spacing-error RMS, flight time and number of plans
(initial, replans, fallbacks, the end circle), and the
wall time per simulated (flight) second including the launch and the teardown.

**Scale** (``--scale 19 49``): 1 + N copters (``velocity`` output, ``copter`` airframe, a
wedge, every follower hearing the leader, Zenoh clients of a ``swarm-gcs router``) fly a
straight line at a constant spacing for ``--scale-seconds`` after the start
(:func:`gcs.launcher.fly_straight_formation`), measured from the states received over
Zenoh: the lowest and mean setpoint rate the agents report (``setpoint_rate_hz``, the
setpoints sent over the last second; ≥ 10 Hz required), the convergence time and steady
RMS against the foundation bounds (< 1 m within 10 s, RMS < 0.3 m / 0.2 m), the minimum
separation, and the agents' own ``loop_stalled`` / ``telemetry_stale`` events — where real
time breaks on this machine shows there first.

Each run's processes are torn down before the next starts (no overlap: the figures are one
run's load).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agent.cliargs import non_negative_int, positive_int

SCALE_SPACING = {"d_min_m": 15.0, "d_max_m": 60.0, "rate_max_m_s": 3.0, "accel_max_m_s2": 2.0}
"""The copter spacing limits of the 1 + 4 test (no spacing change is flown here)."""
SETPOINT_HZ_MIN = 10.0
"""Issue 9: setpoints never below 10 Hz."""


def register_bench_mission(bench_subparsers: Any) -> argparse.ArgumentParser:
    from gcs.demo import PERSONALITY_OUTPUT
    from gcs.formation_run import positive_seconds
    from gcs.plan_cli import ENVS

    p = bench_subparsers.add_parser("mission", help="the loopback mission over seeds, and "
                                                    "1 + N scale runs (real processes)")
    p.add_argument("--envs", nargs="+", choices=ENVS, default=list(ENVS))
    p.add_argument("--seeds", type=non_negative_int, default=10,
                   help="seeds 0..N-1 per environment (default 10; 0: no missions)")
    p.add_argument("--mode", choices=("paper", "distributed"), default="distributed")
    p.add_argument("--personality", choices=sorted(PERSONALITY_OUTPUT),
                   default="ardupilot-plane",
                   help="the simulator's autopilot personality (default ardupilot-plane, as "
                        "swarm-gcs demo: px4 cannot plan with its 60 m slot-error allowance)")
    p.add_argument("--scale", nargs="*", type=positive_int, default=[], metavar="N",
                   help="followers of each scale run (e.g. 19 49)")
    p.add_argument("--scale-seconds", type=positive_seconds, default=20.0,
                   help="flight after the start of each scale run (default 20 s)")
    p.add_argument("--out", default="out/bench_mission", metavar="DIR")
    p.add_argument("--timeout", type=positive_seconds, default=150.0,
                   help="each mission's time limit (default 150 s)")
    p.add_argument("--block-every", type=positive_seconds, default=None, metavar="S",
                   help="the forced-block stress of every mission (swarm-gcs demo's "
                        "--block-every: a sphere onto the path every S s); default off")
    p.add_argument("--json", default=None, metavar="FILE")
    p.set_defaults(func=bench_mission_main)
    return p


TO_TARGET = ("initial", "blocked", "retry", "resumed", "end loiter")
"""Plan reasons in the record that are not fallback manoeuvres (the end loiter is the
mission's end)."""


def mission_run(out: Path, *, env: str, seed: int, mode: str, personality: str,
                timeout_s: float, block_every_s: float | None = None) -> dict[str, Any]:
    """One ``swarm-gcs demo`` run; its report's figures and the wall time."""
    from gcs.demo import register, run_demo

    parser = argparse.ArgumentParser(prog="swarm-gcs")
    register(parser.add_subparsers())  # the demo's own parser: every option, its default
    args = parser.parse_args(["demo", "--env", env, "--seed", str(seed), "--mode", mode,
                              "--personality", personality, "--out", str(out),
                              "--timeout", f"{timeout_s:g}"]
                             + ([] if block_every_s is None
                                else ["--block-every", f"{block_every_s:g}"]))
    args.quiet = True
    t0 = time.monotonic()
    code = run_demo(args)
    wall = time.monotonic() - t0
    row: dict[str, Any] = {"env": env, "seed": seed, "exit_code": code, "wall_s": wall}
    report = out / "record" / "report.json"
    if report.exists():
        rep = json.loads(report.read_text())
        for key in ("success", "reached_target", "flight_time_s",
                    "min_separation_m", "min_obstacle_clearance_m", "spacing_error_rms_m",
                    "obstacle_changes", "setpoint_rate_min_hz", "failures"):
            row[key] = rep.get(key)
        plans = rep.get("replans")  # the record's list of plans (the initial one first)
        row["plans"] = len(plans) if isinstance(plans, list) else None
        # fallback manoeuvres (loiter, turns, escape, hold) decided instead of a plan to
        # the target; the end loiter is not one
        row["fallbacks"] = (sum(1 for p in plans if p.get("reason") not in TO_TARGET)
                            if isinstance(plans, list) else None)
        if rep.get("flight_time_s"):
            row["wall_s_per_sim_s"] = wall / float(rep["flight_time_s"])
    else:
        row["success"] = False
        row["failures"] = ["no record written"]
    return row


def _clearance(value: Any) -> float | None:
    """The leader's clearance figure of a report (a number or a per-role mapping)."""
    if isinstance(value, dict):
        nums = [v for v in value.values() if isinstance(v, (int, float))]
        return min(nums) if nums else None
    return float(value) if isinstance(value, (int, float)) else None


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per-environment figures of mission rows (pure)."""
    out: dict[str, Any] = {}
    for env in dict.fromkeys(r["env"] for r in rows):
        rs = [r for r in rows if r["env"] == env]

        def med(key: str, rs: list[dict[str, Any]] = rs) -> float | None:
            vals = [float(r[key]) for r in rs if isinstance(r.get(key), (int, float))]
            return statistics.median(vals) if vals else None

        seps = [float(r["min_separation_m"]) for r in rs
                if isinstance(r.get("min_separation_m"), (int, float))]
        clear = [c for c in (_clearance(r.get("min_obstacle_clearance_m")) for r in rs)
                 if c is not None]
        out[env] = {
            "runs": len(rs),
            "success_rate": sum(1 for r in rs if r.get("success") is True) / len(rs),
            "reached_rate": sum(1 for r in rs if r.get("reached_target") is True) / len(rs),
            "min_separation_m": min(seps) if seps else None,
            "min_obstacle_clearance_m": min(clear) if clear else None,
            "spacing_error_rms_m_median": med("spacing_error_rms_m"),
            "flight_time_s_median": med("flight_time_s"),
            "plans_median": med("plans"),
            "fallbacks_total": sum(int(r["fallbacks"]) for r in rs
                                   if isinstance(r.get("fallbacks"), int)),
            "wall_s_per_sim_s_median": med("wall_s_per_sim_s"),
        }
    return out


def scale_run(out: Path, *, followers: int, seconds: float, mode: str) -> dict[str, Any]:
    """One 1 + ``followers`` copter wedge through a router (module docstring)."""
    from gcs import launcher as lch

    row: dict[str, Any] = {"followers": followers, "shape": "wedge", "mode": mode}
    t0 = time.monotonic()
    try:
        f = lch.fly_straight_formation(
            out, law_mode=mode, personality="ardupilot-copter", output="velocity",
            airframe="copter", levels_m=(40.0,), phase_s=(seconds,), spacing=SCALE_SPACING,
            n_followers=followers, shape="wedge", zenoh="router", start_speed_m_s=1.0,
            join_timeout_s=60.0 + followers)
    except lch.LaunchError as exc:
        row.update(ok=False, error=str(exc)[:2000], wall_s=time.monotonic() - t0)
        return row
    rates = [float(s.setpoint_rate_hz) for rows in f.states.states.values() for s in rows
             if getattr(s, "setpoint_rate_hz", None) is not None
             and s.time_s >= f.t0_unix + 1.0]
    m = f.metrics
    kinds: dict[str, int] = {}
    for e in f.events:
        kinds[e.kind] = kinds.get(e.kind, 0) + 1
    rms_bound = 0.2 if mode == "paper" else 0.3
    conv = m["converge_time_s"]
    rms = m["steady_rms_spacing_error_m"]
    row.update(
        ok=True, wall_s=time.monotonic() - t0, join_s=f.join_s,
        setpoint_rate_hz={"min": min(rates) if rates else None,
                          "mean": statistics.fmean(rates) if rates else None,
                          "samples": len(rates)},
        converge_time_s=conv, steady_rms_spacing_error_m=rms,
        min_separation_m=m["min_separation_m"],
        events={k: v for k, v in kinds.items()
                if k in ("loop_stalled", "telemetry_stale", "degraded", "link_lost")},
        setpoint_rate_ok=bool(rates) and min(rates) >= SETPOINT_HZ_MIN,
        bounds_ok=conv is not None and conv < 10.0 and rms is not None and rms < rms_bound
        and m["min_separation_m"] >= 10.0)
    return row


def bench_mission_main(args: argparse.Namespace) -> int:
    root = Path(args.out)
    rows = []
    for env in args.envs:
        for seed in range(args.seeds):
            print(f"bench mission: {env} seed {seed} …", flush=True)
            row = mission_run(root / f"{env}_{seed}", env=env, seed=seed, mode=args.mode,
                              personality=args.personality, timeout_s=args.timeout,
                              block_every_s=args.block_every)
            print(f"  success {row.get('success')}, reached {row.get('reached_target')}, "
                  f"min separation {row.get('min_separation_m')}, wall {row['wall_s']:.0f} s",
                  flush=True)
            rows.append(row)
    scale = []
    for n in args.scale:
        print(f"bench mission: scale 1 + {n} …", flush=True)
        r = scale_run(root / f"scale_{n}", followers=n, seconds=args.scale_seconds,
                      mode=args.mode)
        print(f"  {json.dumps(r)[:400]}", flush=True)
        scale.append(r)
    result = {"missions": summarize(rows) if rows else {}, "runs": rows, "scale": scale,
              "mode": args.mode, "personality": args.personality,
              "block_every_s": args.block_every}
    sys.stdout.write(table(result))
    text = json.dumps(result, indent=1, default=str)
    if args.json:
        Path(args.json).write_text(text)
    else:
        sys.stdout.write(text + "\n")
    return 0


def _f(value: Any, digits: int = 1) -> str:
    return f"{value:.{digits}f}" if isinstance(value, (int, float)) else "–"


def table(result: dict[str, Any]) -> str:
    """The summary as Markdown tables (pure): one row per environment, one per scale run."""
    out = []
    missions = result.get("missions") or {}
    if missions:
        block = result.get("block_every_s")
        out += [f"missions ({result.get('mode')}, {result.get('personality')}"
                + (f", a forced block every {block:g} s" if block else "") + "):", "",
                "| env | runs | success | reached | min separation m | min clearance m | "
                "spacing RMS median m | flight median s | plans median | fallbacks | "
                "wall s / sim s |",
                "|---|---|---|---|---|---|---|---|---|---|---|"]
        for env, m in missions.items():
            out.append(f"| {env} | {m['runs']} | {m['success_rate']:.0%} | "
                       f"{m['reached_rate']:.0%} | {_f(m['min_separation_m'])} | "
                       f"{_f(m['min_obstacle_clearance_m'])} | "
                       f"{_f(m['spacing_error_rms_m_median'], 2)} | "
                       f"{_f(m['flight_time_s_median'])} | {_f(m['plans_median'], 0)} | "
                       f"{m.get('fallbacks_total', '–')} | "
                       f"{_f(m['wall_s_per_sim_s_median'], 2)} |")
        out.append("")
    scale = result.get("scale") or []
    if scale:
        out += ["| 1 + N | setpoint rate min / mean Hz | converged s | steady RMS m | "
                "min separation m | events | bounds |", "|---|---|---|---|---|---|---|"]
        for r in scale:
            rate = r.get("setpoint_rate_hz") or {}
            events = ", ".join(f"{k} {v}" for k, v in (r.get("events") or {}).items()) or "–"
            out.append(f"| 1 + {r['followers']} | {_f(rate.get('min'))} / "
                       f"{_f(rate.get('mean'))} | {_f(r.get('converge_time_s'))} | "
                       f"{_f(r.get('steady_rms_spacing_error_m'), 3)} | "
                       f"{_f(r.get('min_separation_m'))} | {events} | "
                       f"{'ok' if r.get('bounds_ok') else 'broken'} |")
        out.append("")
    return "\n".join(out) + ("\n" if out else "")
