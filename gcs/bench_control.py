"""Dynamics-step cost beside the control step (``swarm-gcs bench control``)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agent.bench import median_seconds
from sim_vehicle import dynamics


def dynamics_rows(
    sizes: Sequence[int], *, seed: int = 0, repeats: int = 300
) -> list[dict[str, float | int | str]]:
    """Median cost of one RK4 step of N + 1 vehicles (leader and N followers)."""
    rng = np.random.default_rng(seed)
    rows: list[dict[str, float | int | str]] = []
    for n in sizes:
        m = n + 1
        fleet = dynamics.Fleet.uniform(m)
        x = np.zeros((m, 6))
        x[:, :3] = rng.uniform(-500, 500, (m, 3))
        x[:, 3] = rng.uniform(80, 120, m)
        vc = x[:, 3:] + rng.normal(0, 0.05, (m, 3))
        t = median_seconds(
            lambda x=x, vc=vc, fleet=fleet: dynamics.step(x, vc, fleet, 0.01), repeats=repeats
        )
        rows.append(
            {
                "what": "dynamics RK4 step",
                "followers": n,
                "median_us_per_step": t * 1e6,
                "median_us_per_vehicle_step": t * 1e6 / m,
            }
        )
    return rows
