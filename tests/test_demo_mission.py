"""Issue 10's first test: the 1 + 4 mission of ``swarm-gcs demo`` (simulator + five
``swarm-agent run`` processes + ``swarm-gcs run`` over real loopback sockets and Zenoh) in
the simple environment with a fixed seed succeeds by the SPEC §6 criteria, with the
formation held within the slot-error allowance the ground station planned with; and the
launch states the demo boots the simulator in."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from agent.config import parse_config
from gcs import demo
from gcs import launcher as lch
from gcs.launcher import pid_alive
from gcs.mission_config import handover_states, mission_vehicles, slot_error_allowance_m

REPO = Path(__file__).resolve().parents[1]


def demo_args(out: Path, *extra: str) -> argparse.Namespace:
    """``swarm-gcs demo``'s parsed arguments for the simple environment, seed 0 (this
    file's mission), with ``extra`` options; through the demo's own parser, so the live
    mission tests (tests/test_mission_live.py) fly exactly the demo's setup."""
    parser = argparse.ArgumentParser()
    demo.register(parser.add_subparsers())
    return parser.parse_args(["demo", "--env", "simple", "--seed", "0", "--out", str(out),
                              *extra])


def assert_spec6(report: dict[str, object]) -> None:
    """SPEC §6 on a ``swarm-gcs run`` record: leader >= 50 m, followers >= 25 m from every
    obstacle in force at every instant, no two vehicles closer than 10 m, the leader in
    the target (over the vehicles the ground station heard)."""
    assert report["success"] is True, report["failures"]
    assert report["reached_target"] is True
    clearance = report["min_obstacle_clearance_m"]
    assert isinstance(clearance, dict)
    assert clearance["leader"] >= 50.0
    assert clearance["followers"] >= 25.0
    assert float(report["min_separation_m"]) >= 10.0  # type: ignore[arg-type]


def test_handover_states_keep_the_departure_and_put_followers_on_slots(tmp_path: Path) -> None:
    cfg = lch.write_mission(tmp_path / "m.json", lch.mission_dict(
        n_followers=4, swarm="t", law_mode="paper", output="ardupilot-plane",
        airframe="paper-100"))
    x = handover_states(cfg)
    table = mission_vehicles(cfg).initial
    assert np.array_equal(x[0], table[0])  # the leader's table-1 launch: the kept-clear departure
    lim = cfg.formation.spacing.to_limits()
    slots = lch.slot_positions(cfg, table[0, :3], float(table[0, 5]),
                               0.5 * (lim.d_min_m + lim.d_max_m))
    assert np.allclose(x[1:, :3], slots)
    assert np.allclose(x[1:, 3:], table[0, 3:])  # the leader's speed and course: parallel
    gaps = [np.linalg.norm(x[i, :3] - x[j, :3]) for i in range(5) for j in range(i)]
    assert min(gaps) >= 10.0  # SPEC §6 separation from the first instant
    init = lch.sim_init_from_states(cfg, x, mode="CRUISE")
    assert all(v["mode"] == "CRUISE" and v["preset"] == "paper" for v in init["vehicles"])
    assert "mode" not in lch.sim_init_from_states(cfg, x)["vehicles"][0]


@pytest.mark.slow
def test_demo_simple_seed_0_succeeds_with_the_formation_held(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.Popen(
        lch.python_cmd("gcs", "demo", "--env", "simple", "--seed", "0", "--out", str(out),
                       "--timeout", "90"),
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    pids: list[int] = []
    try:
        stdout, stderr = proc.communicate(timeout=240)
        for line in stdout.splitlines():
            if line.startswith("swarm-gcs demo: processes "):
                pids = [int(p.split()[1]) for p in
                        line.removeprefix("swarm-gcs demo: processes ").split(", ")]
        assert proc.returncode == 0, (stdout[-3000:], stderr[-2000:])
        assert pids and lch.missing_after_teardown(pids) == []
        report = json.loads((out / "record" / "report.json").read_text())
        assert_spec6(report)
        # the formation is held: after the 10 s join every follower stayed within the slot
        # error the ground station's track margin allows for its output (safety depends
        # on it), and every agent streamed at >= 10 Hz
        cfg = parse_config(json.loads((out / "mission.json").read_text()))
        assert report["spacing_error_max_m"] <= slot_error_allowance_m(cfg)
        assert report["setpoint_rate_min_hz"] >= 10.0
        # the vehicles started straight and level in their cruise mode, not loitering
        assert "mode CRUISE" in (out / "agent0.log").read_text()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)
        for p in pids:
            if pid_alive(p):
                os.kill(p, signal.SIGKILL)

