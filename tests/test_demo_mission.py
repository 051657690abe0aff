"""Issue 10's first test: the 1 + 4 mission of ``swarm-gcs demo`` (simulator + five
``swarm-agent run`` processes + ``swarm-gcs run`` over real loopback sockets and Zenoh) in
the simple environment with a fixed seed succeeds by the SPEC §6 criteria, with the
formation held within the slot-error allowance the ground station planned with; and the
launch states the demo boots the simulator in."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from agent.config import parse_config
from gcs import demo
from gcs import launcher as lch
from gcs.mission_config import handover_states, mission_vehicles, slot_error_allowance_m
from tests.sim_fixtures import reap_demo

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
    # on the approach: the same states 10 s of flight earlier along the leader's course
    early = handover_states(cfg, approach_s=10.0)
    shift = 10.0 * table[0, 3] * np.array([math.cos(table[0, 5]), math.sin(table[0, 5]), 0.0])
    assert abs(table[0, 4]) < 1e-12  # level
    np.testing.assert_allclose(early[:, :3], x[:, :3] - shift, atol=1e-9)
    np.testing.assert_allclose(early[:, 3:], x[:, 3:])
    init = lch.sim_init_from_states(cfg, x, mode="CRUISE")
    assert all(v["mode"] == "CRUISE" and v["preset"] == "paper" for v in init["vehicles"])
    assert "mode" not in lch.sim_init_from_states(cfg, x)["vehicles"][0]


def run_demo_process(out: Path, *extra: str, env: str = "simple",
                     seed: int = 0) -> dict[str, object]:
    """``swarm-gcs demo --env ENV --seed SEED`` with ``extra`` as its own process group;
    asserts exit code 0 and that the teardown left none of its processes (by pid); returns
    the record's report."""
    proc = subprocess.Popen(
        lch.python_cmd("gcs", "demo", "--env", env, "--seed", str(seed), "--out", str(out),
                       *extra),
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
        report: dict[str, object] = json.loads((out / "record" / "report.json").read_text())
        return report
    finally:
        reap_demo(proc, pids)


@pytest.mark.slow
def test_demo_simple_seed_0_succeeds_with_the_formation_held(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    report = run_demo_process(out, "--timeout", "90")
    assert_spec6(report)
    # the formation is held: after the 10 s join every follower stayed within the slot
    # error the ground station's track margin allows for its output (safety depends
    # on it), and every agent streamed at >= 10 Hz
    cfg = parse_config(json.loads((out / "mission.json").read_text()))
    assert report["spacing_error_max_m"] <= slot_error_allowance_m(cfg)  # type: ignore[operator]
    assert report["setpoint_rate_min_hz"] >= 10.0  # type: ignore[operator]
    # the vehicles started straight and level in their cruise mode, not loitering
    assert "mode CRUISE" in (out / "agent0.log").read_text()


@pytest.mark.slow
def test_demo_with_obstacles_forced_onto_the_path_replans_and_succeeds(tmp_path: Path) -> None:
    """Issue 10 item 4 over the real processes: the general environment, seed 0,
    ``--block-every 20`` (at 20 s the ground station puts a sphere on the plan ahead of the
    leader, besides SPEC §5's changes every 5 s; at 40 s the rest is too short for
    another). A forced block must block the path in force (the supervisor's note
    ``blocked …``) and the leader be given a new plan to the target because of it (reason
    ``blocked``, or ``retry`` after a first attempt failed and the swarm flew on: not a
    fallback manoeuvre), with an id above 1, flown (the leader reported it); and the
    mission still meets SPEC §6 by the record of what the ground station received (every
    obstacle in force at every instant).

    Not complex 0 (the test before): its block at 20 s lands in a narrow passage (spheres
    0, 10, 12 by the box's east side) where the online planner finds a path in 1 of 6
    2-s tries from the leader's state then (replayed unloaded); the swarm flies on and
    retries, and whether a plan comes before the 1000 m where the supervisor falls back
    depends on the machine's load: it failed in a fresh-clone CI run. general 0's block is
    replanned at the first ask, also with two demos side by side (4 of 4 runs). The
    fallbacks after failed replans are not yet safe for the formation (README Demo
    status)."""
    out = tmp_path / "demo"
    report = run_demo_process(out, "--timeout", "120", "--block-every", "20",
                              env="general", seed=0)
    assert report["block_every_s"] == 20.0
    notes = report["notes"]
    assert isinstance(notes, list)
    plans = report["replans"]
    assert isinstance(plans, list)
    # the re-check found the plan in force blocked: a note when the first ask failed
    # ("blocked 1700 m ahead: flying on") or its plan was held ("blocked: plan 2 for ..."),
    # else the plan asked for then (reason "blocked")
    blocked_at = [float(n.split()[0][2:]) for n in notes
                  if n.startswith("t=") and (" s: blocked " in n or " s: blocked:" in n)]
    blocked_at += [p["t"] for p in plans if p["reason"] == "blocked"]
    assert blocked_at, (notes, plans)
    new = [p for p in plans if p["reason"] in ("blocked", "retry")
           and p["t"] >= min(blocked_at) - 1e-6]
    assert new and all(p["plan_id"] > 1 for p in new), plans
    assert all(p.get("active_t") is not None for p in new), plans  # flown
    assert_spec6(report)
    print(f"forced blocks: blocked at {blocked_at[:3]} s, plans "
          f"{[(p['plan_id'], p['reason']) for p in plans]}, separation "
          f"{report['min_separation_m']:.1f} m, clearance {report['min_obstacle_clearance_m']}")
