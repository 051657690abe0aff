"""Benchmark of the control step: law (13) + conversion (21), per follower count.

Times are medians of many repetitions, measured side by side in one process; this is a
benchmark, not a test (machines here are shared and noisy).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agent import estimator
from agent.formation import REF_DIM, make_reference, shape_offsets
from agent.law import LawGains, local_law, paper_law
from agent.topology import Topology
from agent.track import SingularityGuard, track_command
from sim_vehicle.dynamics import Fleet, velocity

DEFAULT_SIZES = (5, 50, 500)


def median_seconds(fn: Callable[[], object], *, repeats: int, warmup: int = 5) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls (after ``warmup`` calls)."""
    for _ in range(warmup):
        fn()
    samples = np.empty(repeats)
    for k in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples[k] = time.perf_counter() - t0
    return float(np.median(samples))


@dataclass(frozen=True)
class Swarm:
    """A random swarm of N followers around a leader, for benchmarks."""

    topology: Topology
    slots: np.ndarray
    x: np.ndarray
    """(N, 6) follower states."""
    rho: np.ndarray
    """(REF_DIM,) leader reference."""
    fleet: Fleet

    @classmethod
    def random(cls, n: int, rng: np.random.Generator) -> Swarm:
        topo = Topology.chain(n, extra_edges=n, rng=rng)
        slots = shape_offsets("wedge", n) if n != 4 else shape_offsets("diamond", 4)
        x = np.zeros((n, 6))
        x[:, :3] = 60.0 * slots + rng.normal(0.0, 5.0, size=(n, 3))
        x[:, 3] = rng.uniform(80.0, 120.0, n)
        x[:, 4] = rng.uniform(-0.05, 0.05, n)
        x[:, 5] = rng.uniform(-0.3, 0.3, n)
        rho = make_reference(
            np.zeros(3),
            np.array([100.0, 0.0, 0.0]),
            np.array([0.0, 5.0, 0.0]),
            np.array([0.0, 0.0, 0.1]),
            (60.0, 1.0, 0.0),
        )
        return cls(topo, slots, x, rho, Fleet.uniform(n))


def control_rows(
    sizes: Sequence[int] = DEFAULT_SIZES, *, seed: int = 0, repeats: int = 300
) -> list[dict[str, float | int | str]]:
    """Median cost of one control step for all followers, per mode and size."""
    rng = np.random.default_rng(seed)
    gains, guard = LawGains(), SingularityGuard()
    egains = estimator.EstimatorGains()
    rows: list[dict[str, float | int | str]] = []
    for n in sizes:
        sw = Swarm.random(n, rng)
        r, v = sw.x[:, :3], velocity(sw.x)
        est = np.tile(sw.rho, (n, 1)) + rng.normal(0.0, 0.1, size=(n, REF_DIM))

        def paper_step(sw: Swarm = sw, r: np.ndarray = r, v: np.ndarray = v) -> object:
            out = paper_law(r, v, sw.rho, sw.slots, sw.topology, gains)
            return track_command(sw.x[:, 3:], out.u, sw.fleet, guard)

        def distributed_step(
            sw: Swarm = sw, r: np.ndarray = r, v: np.ndarray = v, est: np.ndarray = est
        ) -> object:
            e = estimator.correct(est, est, sw.topology.A, sw.topology.K, sw.rho, egains, 0.02)
            out = local_law(r, v, e, sw.slots, gains)
            estimator.predict(e, 0.02)
            return track_command(sw.x[:, 3:], out.u, sw.fleet, guard)

        for mode, fn in (("paper", paper_step), ("distributed", distributed_step)):
            t = median_seconds(fn, repeats=repeats)
            rows.append(
                {
                    "what": f"law+conversion ({mode})",
                    "followers": n,
                    "median_us_per_step": t * 1e6,
                    "median_us_per_follower_step": t * 1e6 / n,
                }
            )
    return rows


def print_rows(rows: Sequence[dict[str, float | int | str]]) -> None:
    """Print benchmark rows as a table."""
    print(f"{'what':<34} {'N':>6} {'median us/step':>15} {'us/vehicle-step':>16}")
    for row in rows:
        per = row.get("median_us_per_follower_step", row.get("median_us_per_vehicle_step", 0.0))
        print(
            f"{row['what']:<34} {row['followers']:>6} "
            f"{float(row['median_us_per_step']):>15.1f} {float(per):>16.2f}"
        )


def emit(rows: Sequence[dict[str, float | int | str]], json_path: str | None) -> None:
    """Print the table and, when asked, write ``{"control": rows}`` as JSON."""
    print_rows(rows)
    if json_path:
        Path(json_path).write_text(json.dumps({"control": list(rows)}, indent=2))
        print(f"wrote {json_path}")
