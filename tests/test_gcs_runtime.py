"""``swarm-gcs run`` (gcs/runtime.py) against real Zenoh sessions on loopback ports from a
free block. The vehicles are simulated by this test (:class:`FakeSwarm`): one bus
announcing their liveliness tokens and publishing their states and the leader's rho at
25 Hz; the leader flies the latest plan it hears at cruise speed along its polyline (from
its projection on a new plan) and answers late joiners' queries from its inbox, as the
leader agent does; the followers sit on their slots at 50 m. The full loop with the
agents and the simulator is the launcher's test (tests/test_swarm.py)."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest

from agent import guidance, wire
from agent.bus import BusConfig, SwarmBus
from agent.config import load_config
from gcs import record as rec
from gcs.mission_config import derive_mission, formation_version, mission_scene, spacing_steps
from gcs.mission_flight import guidance_bound_m, guidance_turn_radius_m
from gcs.offline import leader_frame
from gcs.runtime import (
    EXIT_FAILED,
    EXIT_OK,
    LAUNCH_PUBLISH_S,
    RunOptions,
    exit_distance_m,
    free_ahead_m,
    launch_room_m,
    run_gcs,
)
from tests.sim_fixtures import free_port_block

ROOT = Path(__file__).resolve().parents[1]
CONFIG_PATH = ROOT / "examples" / "paper_swarm.toml"
PAPER = dataclasses.replace(load_config(CONFIG_PATH), vehicles=tuple(
    msgspec.structs.replace(v, output="ardupilot-plane")
    for v in load_config(CONFIG_PATH).vehicles))
"""The example's swarm flying the demo's ``ardupilot-plane`` output: the ground station plans
with the track margin of its followers' measured slot error (20 m; ``px4-plane``'s 60 m
leaves the simple scene without a first plan from the departure)."""
IDS = [PAPER.leader.id] + [v.id for v in PAPER.followers]
START = np.array([50.0, 50.0, 150.0])
"""The leader's launch (the mission scenes keep its departure along +x clear)."""
SPACING_M = 50.0
RATE_HZ = 25.0

OFFLINE_KEYS = {
    "success", "failures", "env", "seed", "mode", "algorithm", "dynamic", "flight_time_s",
    "replans", "min_obstacle_clearance_m", "min_separation_m", "bounds_m",
    "spacing_error_rms_m", "spacing_error_max_m", "obstacle_changes", "radii_refreshes",
    "saturation_counts", "notes", "files",
}
"""report.json keys of the offline mission flight (README "Offline mission flight")."""


def ep(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


@pytest.fixture
def ports() -> Iterator[list[int]]:
    base = free_port_block(4, socket.SOCK_STREAM)
    yield list(range(base, base + 4))


def until(cond: Callable[[], bool], timeout: float, period: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(period)
    return cond()


class FakeSwarm:
    """Simulated vehicles on one bus (module docstring). ``hold_until_plan``: the leader
    stays at START (velocity +x at cruise) until it gets a plan."""

    def __init__(self, port: int, *, ids: list[int] = IDS, hold_until_plan: bool = True,
                 speed: float = 100.0) -> None:
        self.bus = SwarmBus.open(BusConfig(listen=(ep(port),)), PAPER.swarm)
        self.bus.listen_mission(query_timeout_s=1.0)
        self.bus.listen_events()
        for vid in ids:
            self.bus.announce(vid)
        self.ids = ids
        self.hold = hold_until_plan
        self.speed = speed
        self.pos = START.copy()
        self.vel = np.array([speed, 0.0, 0.0])
        self.plan_id = 0
        self.poly: guidance.Polyline | None = None
        self.s = 0.0
        self.seq = 0
        self.taken: list[int] = []
        self.took_at: list[np.ndarray] = []
        """Where the leader was when it took each plan of :attr:`taken`."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        dt = 1.0 / RATE_HZ
        while not self._stop.is_set():
            self._step(dt)
            time.sleep(dt)

    def _step(self, dt: float) -> None:
        plan = self.bus.inbox.latest(self.bus.keys.plan)
        if plan is not None and plan.flyable and plan.plan_id > self.plan_id:
            self.plan_id = plan.plan_id
            self.took_at.append(self.pos.copy())
            self.poly = guidance.Polyline.of(plan.path_array())
            self.s = self.poly.project(self.pos, 0.0, self.poly.length)
            self.taken.append(plan.plan_id)
        if self.poly is not None or not self.hold:
            if self.poly is not None:
                self.s += self.speed * dt
                i = min(self.poly.segment_at(self.s), len(self.poly.dirs) - 1)
                self.pos = self.poly.points[i] + (self.s - self.poly.cum[i]) * self.poly.dirs[i]
                self.vel = self.speed * self.poly.dirs[i]
            else:
                self.pos = self.pos + self.vel * dt
        now = time.time()
        x0 = np.array([*self.pos, self.speed, math.asin(self.vel[2] / self.speed),
                       math.atan2(self.vel[1], self.vel[0])])
        R = leader_frame(x0)
        slots = np.array(PAPER.slots)
        for row, vid in enumerate(IDS):
            if vid not in self.ids:
                continue
            p = self.pos if row == 0 else self.pos + SPACING_M * (R @ slots[row - 1])
            self.bus.publish_state(wire.build(
                wire.VehicleState, vehicle_id=vid, time_s=now, seq=self.seq,
                position_enu_m=p.tolist(), velocity_enu_m_s=self.vel.tolist(),
                acceleration_enu_m_s2=[0.0, 0.0, 0.0], v_g_m_s=self.speed,
                gamma_rad=float(x0[4]), chi_rad=float(x0[5]), mode="OFFBOARD", armed=True,
                setpoint_rate_hz=20.0 if self.plan_id > 0 else None))
        if self.plan_id > 0 and IDS[0] in self.ids:
            self.bus.publish_rho(wire.build(
                wire.LeaderReference, vehicle_id=IDS[0], source="leader", time_s=now,
                leader_time_s=now, seq=self.seq, plan_id=self.plan_id,
                position_enu_m=self.pos.tolist(),
                velocity_enu_m_s=self.vel.tolist(), acceleration_enu_m_s2=[0.0, 0.0, 0.0],
                jerk_enu_m_s3=[0.0, 0.0, 0.0], spacing_m=SPACING_M, spacing_rate_m_s=0.0,
                spacing_accel_m_s2=0.0))
        self.seq += 1

    def event(self, vid: int, kind: str, text: str) -> None:
        self.bus.publish_event(wire.build(wire.Event, source=f"vehicle.{vid}",
                                          time_s=time.time(), seq=self.seq, kind=kind,
                                          severity="warning", text=text, vehicle_id=vid))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.bus.close()


class Monitor:
    """A peer recording every plan, formation and obstacles message put on the bus."""

    def __init__(self, port: int, connect: int) -> None:
        self.plans: list[wire.Plan] = []
        self.formations: list[wire.Formation] = []
        self.obstacles: list[wire.Obstacles] = []
        self.lock = threading.Lock()

        def notify(_key: str, msg: Any) -> None:
            with self.lock:
                if isinstance(msg, wire.Plan):
                    self.plans.append(msg)
                elif isinstance(msg, wire.Formation):
                    self.formations.append(msg)
                elif isinstance(msg, wire.Obstacles):
                    self.obstacles.append(msg)

        self.bus = SwarmBus.open(BusConfig(listen=(ep(port),), connect=(ep(connect),)),
                                 PAPER.swarm, notify=notify)
        self.bus.listen_mission(serve=False)

    def plan_ids(self) -> list[int]:
        with self.lock:
            return [p.plan_id for p in self.plans]

    def close(self) -> None:
        self.bus.close()


class Gcs:
    """``run_gcs`` in a thread, stopped like SIGINT does (its should_stop)."""

    def __init__(self, port: int, connect: list[int], out: Path, **opts: Any) -> None:
        self.stop = threading.Event()
        self.err = io.StringIO()
        self.code: int | None = None
        options = RunOptions(out=out, status="line", plots=opts.pop("plots", False),
                             **{"env": "simple", "seed": 0, "wait_agents_s": 10.0, **opts})
        bus = BusConfig(listen=(ep(port),), connect=tuple(ep(p) for p in connect))

        def main() -> None:
            self.code = run_gcs(PAPER, options, bus_config=bus, should_stop=self.stop.is_set,
                                stream=self.err)

        self.thread = threading.Thread(target=main, daemon=True)
        self.thread.start()

    def finish(self, timeout: float = 20.0) -> int | None:
        self.stop.set()
        self.thread.join(timeout)
        return self.code


# --------------------------------------------------------------------------------- tests


def test_missing_agents_exit_1_naming_them_within_the_wait(ports: list[int],
                                                          tmp_path: Path) -> None:
    """Vehicles 3 and 4 never announce themselves: exit 1 within the wait (1.5 s) plus the
    start-up (session, scene, planner warm-up: a priori < 5 s), naming exactly them."""
    swarm = FakeSwarm(ports[0], ids=IDS[:3])
    try:
        t0 = time.monotonic()
        gcs = Gcs(ports[1], [ports[0]], tmp_path / "rec", wait_agents_s=1.5)
        gcs.thread.join(15.0)
        elapsed = time.monotonic() - t0
    finally:
        swarm.close()
    err = gcs.err.getvalue()
    assert gcs.code == EXIT_FAILED, err
    assert elapsed < 1.5 + 5.0
    assert "missing vehicle(s) id 3 (follower), id 4 (follower)" in err
    assert "id 0" not in err.split("missing")[1].split("(present")[0]
    assert not (tmp_path / "rec" / "report.json").exists()


def test_a_second_ground_station_is_refused(ports: list[int], tmp_path: Path) -> None:
    """Every agent is there but another ground station's ``alive/gcs`` token is too: exit
    1 after the wait (1.5 s + start-up < 5 s), nothing published."""
    swarm = FakeSwarm(ports[0])
    swarm.bus.announce("gcs")
    mon = Monitor(ports[2], ports[0])
    try:
        gcs = Gcs(ports[1], [ports[0]], tmp_path / "rec", wait_agents_s=1.5)
        gcs.thread.join(15.0)
    finally:
        mon.close()
        swarm.close()
    assert gcs.code == EXIT_FAILED
    assert "another ground station is on the bus" in gcs.err.getvalue()
    assert not mon.plans and not mon.obstacles


def test_first_plan_from_the_leaders_state_and_a_higher_formation(ports: list[int],
                                                                  tmp_path: Path) -> None:
    """The leader flies straight on from START (the launch state: already at it, so not
    approaching it) along +x at cruise until it gets a plan (a plane handed over in a
    cruise mode): plan 1 starts on its line, ahead of where the leader took it by no more
    than a launch try's prediction (v (launch_budget_s + LAUNCH_PUBLISH_S): the swarm
    flies on while the first plan is made; never behind it: the leader would have to turn
    back), with its first leg along the velocity (< 1 deg: the lead-in);
    the formation for it has a version above the plan id (so the leader agent does not
    replace it) and the leader's own spacing schedule; obstacles version 0 = the scene."""
    swarm = FakeSwarm(ports[0], hold_until_plan=False)
    mon = Monitor(ports[2], ports[0])
    gcs = Gcs(ports[1], [ports[0]], tmp_path / "rec", dynamic=False)
    try:
        assert until(lambda: bool(mon.plans) and bool(mon.formations) and bool(mon.obstacles),
                     15.0), gcs.err.getvalue()
        plan, form, obst = mon.plans[0], mon.formations[0], mon.obstacles[0]
        assert until(lambda: 1 in swarm.taken, 5.0)
    finally:
        code = gcs.finish()
        mon.close()
        swarm.close()
    assert code == EXIT_OK, gcs.err.getvalue()
    assert plan.plan_id == 1 and plan.reason == "initial"
    path = plan.path_array()
    ahead_m = swarm.speed * (RunOptions(out=tmp_path).launch_budget_s + LAUNCH_PUBLISH_S)
    took = swarm.took_at[0]
    assert abs(path[0][1] - START[1]) < 1e-6 and abs(path[0][2] - START[2]) < 1e-6
    assert 0.0 <= path[0][0] - took[0] <= ahead_m + 1e-6, (path[0], took)
    lead = path[1] - path[0]
    assert math.degrees(math.acos(lead[0] / np.linalg.norm(lead))) < 1.0
    assert form.spacing_plan_id == 1
    assert form.version >= formation_version(1, None) > plan.plan_id
    steps, levels = spacing_steps(PAPER, plan)
    np.testing.assert_allclose(form.spacing_levels_m, levels)
    np.testing.assert_allclose(form.spacing_from_m, steps)
    assert form.follower_ids == tuple(IDS[1:])
    scene = mission_scene("simple", 0, derive_mission(PAPER))
    assert obst.version == 0
    np.testing.assert_allclose([s.center_enu_m for s in obst.spheres],
                               scene.obstacles.sphere_centers)


def first_plan(ports: list[int], tmp_path: Path, pos: np.ndarray,
               ) -> tuple[FakeSwarm, list[wire.Plan], list[wire.Event]]:
    """A static mission whose leader flies east at 100 m/s from ``pos``: the ground
    station's plans until the leader took plan 1, the events meanwhile; it exited 0."""
    swarm = FakeSwarm(ports[0], hold_until_plan=False)
    swarm.pos = pos.copy()
    swarm.vel = np.array([100.0, 0.0, 0.0])
    mon = Monitor(ports[2], ports[0])
    events: list[wire.Event] = []
    gcs = Gcs(ports[1], [ports[0]], tmp_path / "rec", dynamic=False)
    try:
        assert until(lambda: bool(mon.plans) and 1 in swarm.taken, 30.0), gcs.err.getvalue()
        events = swarm.bus.inbox.take_events()
    finally:
        code = gcs.finish()
        mon.close()
        swarm.close()
    assert code == EXIT_OK, gcs.err.getvalue()
    return swarm, list(mon.plans), events


def test_launch_window_waits_for_a_leader_state_inside_the_box(ports: list[int],
                                                               tmp_path: Path) -> None:
    """The leader flies east at 100 m/s from 1200 m west of the box, 100 m above the launch
    state's line (so not approaching the launch state: no plan from it): launch tries plan
    from its state predicted 3.5 s ahead (``launch_budget_s`` + 0.5 s), so none while that
    is outside (x < 0 for the first 8.5 s, longer than the ground station's start even
    under load: a ``launch_wait`` event instead), then plan 1 from a predicted state inside
    the box on its track. (From 500 m west a start slowed to 3.5 s by two demos running
    beside it missed the outside tries.)"""
    swarm, plans, events = first_plan(ports, tmp_path, np.array([-1200.0, 50.0, 250.0]))
    start = plans[0].path_array()[0]
    assert plans[0].plan_id == 1 and 0.0 <= start[0] <= 2500.0
    assert abs(start[1] - 50.0) < 1e-6 and abs(start[2] - 250.0) < 1e-6
    assert any(e.source == "gcs" and e.kind == "launch_wait" for e in events)


def test_launch_room_and_exit_distance() -> None:
    """The launch window's room test: the distance to the box's side along the velocity
    (inf standing still, 0 on the side), and the room a fallback loiter needs."""
    lo, hi = np.zeros(3), np.array([2500.0, 2500.0, 800.0])
    assert exit_distance_m(np.array([50.0, 50, 150]), np.array([100.0, 0, 0]), lo, hi) == \
        pytest.approx(2450.0)
    assert exit_distance_m(np.array([50.0, 50, 150]), np.array([-30.0, -40, 0]), lo, hi) == \
        pytest.approx(62.5)  # 50 m to x = 0 at 0.6 of the speed, to y = 0 at 0.8
    assert exit_distance_m(np.array([50.0, 50, 150]), np.zeros(3), lo, hi) == math.inf
    assert exit_distance_m(np.array([2500.0, 50, 150]), np.array([1.0, 0, 0]), lo, hi) == 0.0
    # the straight ahead's clear length: simple 0's sphere at (200, 615, 795), r 200, seen
    # along +y at its height keeps 50 m until y = 615 - 250 = 365 (the first 20 m sample
    # closer: 380); the ground along a 30-degree dive from 150 m up, 50 m kept above it:
    # 200 m of slant range (the first sample below: 200)
    scene = mission_scene("simple", 0, derive_mission(PAPER))
    assert free_ahead_m(scene, np.array([200.0, 0.0, 795.0]), np.array([0.0, 90.0, 0.0]),
                        50.0, 3000.0) == pytest.approx(380.0)
    dive = np.array([math.cos(math.radians(30)), 0.0, -0.5]) * 100.0
    assert free_ahead_m(scene, np.array([1200.0, 50.0, 150.0]), dive, 0.0, 3000.0,
                        ground_m=50.0) == pytest.approx(220.0)
    assert free_ahead_m(scene, np.array([-10.0, 50.0, 150.0]), np.array([1.0, 0, 0]), 50.0,
                        3000.0) == 0.0  # outside the box: no room
    mission = derive_mission(PAPER)
    params = mission.planner
    assert params is not None
    r = 1.25 * guidance_turn_radius_m(mission.vehicles.guidance)
    assert launch_room_m(mission, params) == pytest.approx(
        r + guidance_bound_m(mission.vehicles.guidance))


def test_a_leader_approaching_the_launch_state_gets_the_plan_from_it(ports: list[int],
                                                                     tmp_path: Path) -> None:
    """The swarm handed over on its approach (``swarm-gcs demo``): the leader flies the
    launch state's course towards it from 800 m before it. Plan 1 is the plan from the
    launch state (the offline first plan: it starts exactly there, first leg along +x),
    published before the leader gets there (it takes it still before the start), not a
    plan from wherever the leader is; no ``launch_wait``."""
    swarm, plans, events = first_plan(ports, tmp_path, START - np.array([800.0, 0.0, 0.0]))
    path = plans[0].path_array()
    np.testing.assert_allclose(path[0], START, atol=1e-6)
    assert swarm.took_at[0][0] < START[0], swarm.took_at
    assert not any(e.kind == "launch_wait" for e in events)


def test_obstacle_change_published_and_blocked_path_replanned(ports: list[int],
                                                              tmp_path: Path) -> None:
    """``block_every_s`` = 2 s puts a sphere onto the plan: a new obstacles version whose
    moved sphere's centre is on plan 1 (< 1 m from its polyline), then a new plan (id 2,
    reason "blocked") that the leader takes, all within 12 s (the first block at 2 s of
    mission time; a replan of the simple scene takes well under a second)."""
    swarm = FakeSwarm(ports[0])
    mon = Monitor(ports[2], ports[0])
    # seed 1: a block that leaves a replan (not every draw does: with seed 0 the 2 s block
    # lands next to the target, no plan keeps the margins, and the supervisor rightly
    # flies a fallback instead)
    gcs = Gcs(ports[1], [ports[0]], tmp_path / "rec", block_every_s=2.0, seed=1)
    try:
        assert until(lambda: any(p.plan_id >= 2 for p in mon.plans), 15.0), \
            gcs.err.getvalue()
        assert until(lambda: 2 in swarm.taken, 5.0)
    finally:
        code = gcs.finish()
        mon.close()
        swarm.close()
    assert code == EXIT_OK, gcs.err.getvalue()
    first, second = mon.plans[0], next(p for p in mon.plans if p.plan_id == 2)
    assert first.plan_id == 1 and second.reason == "blocked"
    o0 = mon.obstacles[0]
    o1 = next(o for o in mon.obstacles if o.version == 1)
    moved = [i for i, (a, b) in enumerate(zip(o0.spheres, o1.spheres, strict=True))
             if a.center_enu_m != b.center_enu_m]
    assert len(moved) == 1
    c = np.array(o1.spheres[moved[0]].center_enu_m)
    assert float(guidance.Polyline.of(first.path_array()).distance(c[None, :])[0]) < 1.0
    # the new plan clears the moved sphere by r_safe (the planner's guarantee)
    new = guidance.Polyline.of(second.path_array())
    assert float(new.distance(c[None, :])[0]) - o1.spheres[moved[0]].radius_m >= 50.0 - 1e-6


def test_record_has_the_offline_keys_latency_link_stats_and_events(ports: list[int],
                                                                   tmp_path: Path) -> None:
    """A 4 s mission (``--timeout``, so it ends unsuccessfully: exit 1) writes the offline
    record's files and keys plus ``state_latency_ms`` (loopback, a priori median < 200 ms),
    per-vehicle link statistics (every vehicle heard at 25 Hz: > 50 states in 4 s), the
    degraded event a vehicle published, the end plan; trajectory.csv has vehicle 0 the
    leader with an empty spacing error; plans.jsonl reads back as wire plans."""
    swarm = FakeSwarm(ports[0])
    out = tmp_path / "rec"
    gcs = Gcs(ports[1], [ports[0]], out, timeout_s=4.0, plots=True)
    try:
        assert until(lambda: 1 in swarm.taken, 15.0), gcs.err.getvalue()
        swarm.event(IDS[2], "degraded", "leader rho stale")
        # an old state of vehicle 1 (a replay from an attacker or a late duplicate): dropped
        old = wire.build(wire.VehicleState, vehicle_id=IDS[1], time_s=time.time() - 60.0,
                         seq=0, position_enu_m=[0.0, 0.0, 100.0],
                         velocity_enu_m_s=[100.0, 0.0, 0.0], acceleration_enu_m_s2=[0.0] * 3,
                         v_g_m_s=100.0, gamma_rad=0.0, chi_rad=0.0)
        for _ in range(3):
            swarm.bus.publish_state(old)
        gcs.thread.join(40.0)
    finally:
        swarm.close()
    assert gcs.code == EXIT_FAILED, gcs.err.getvalue()
    report = json.loads((out / "report.json").read_text())
    assert OFFLINE_KEYS <= set(report)
    assert report["end"]["reason"] == "timeout" and report["end"]["taken"] is True
    assert "leader not in the target sphere" in report["failures"][0]
    lat = report["state_latency_ms"]
    assert 0.0 <= lat["median"] < 200.0 and lat["p99"] >= lat["median"]
    assert set(report["link"]) == {str(v) for v in IDS}
    for v in IDS:
        st = report["link"][str(v)]
        assert st["states_received"] > 50 and st["seq_lost"] <= st["states_received"] // 10
    assert [e["kind"] for e in report["degraded_events"]] == ["degraded"]
    assert report["setpoint_rate_min_hz"] == 20.0  # what the (fake) agents reported
    dropped = report["bus_dropped"][swarm.bus.keys.state(IDS[1])]
    assert dropped["older"] + dropped["replayed"] + dropped["duplicate"] == 3, dropped
    assert report["degraded_events"][0]["vehicle_id"] == IDS[2]
    for name in (*rec.FILES, *rec.ONLINE_FILES, "fig14_flight_3d.png", "fig17_clearance.png",
                 "fig21_spacing_distributed.png"):
        assert (out / name).exists(), name
        assert name in report["files"]
    lines = (out / "trajectory.csv").read_text().splitlines()
    assert tuple(lines[0].split(",")) == rec.TRAJECTORY_COLUMNS
    rows = [r.split(",") for r in lines[1:]]
    assert {r[1] for r in rows} == {"0", "1", "2", "3", "4"}
    assert all(r[-1] == "" for r in rows if r[1] == "0")
    assert all(r[-1] not in ("", "nan") for r in rows if r[1] != "0")
    plans = [rec.read_plan(r) for r in rec.read_jsonl(out / "plans.jsonl")]
    assert [p.plan_id for _, p in plans] == [1, 2] and plans[1][1].reason == "end loiter"
    assert plans[0][0] >= 0.0  # active when the leader first reported it
    # the followers sit on their slots at the spacing their rho says: spacing error ~ 0
    # (interpolated between 25 Hz states of one rigid motion: < 1 m on straight legs)
    assert report["spacing_error_max_m"] is None or report["spacing_error_max_m"] < 5.0
    states = (out / "states.csv").read_text().splitlines()
    assert tuple(states[0].split(",")) == rec.STATE_COLUMNS
    assert len(states) - 1 == sum(report["link"][str(v)]["states_received"] for v in IDS)


def test_restarted_gcs_continues_above_the_highest_plan_id(ports: list[int],
                                                          tmp_path: Path) -> None:
    """A ground station that crashed left plan 7, obstacles version 4 (one sphere moved)
    and formation version 15 on the bus; only the leader still holds them (its inbox
    answers the query). The new ground station picks the mission up: no plan id <= 7 ever
    published by it, its obstacles continue from version 5, its scene is the bus's, and its
    first own plan (forced by a block at 2 s) is 8."""
    swarm = FakeSwarm(ports[0], hold_until_plan=False)
    mission = derive_mission(PAPER)
    scene = mission_scene("simple", 0, mission)
    o = scene.obstacles
    centers = o.sphere_centers.copy()
    centers[0] = [1500.0, 600.0, 500.0]
    old = SwarmBus.open(BusConfig(listen=(ep(ports[3]),), connect=(ep(ports[0]),)),
                        PAPER.swarm)
    path = np.array([START, START + [600, 0, 0], [2400.0, 2400.0, 250.0]])
    msg7 = wire.make_plan(plan_id=7, time_s=3.0, path=path, safety_radii=[200.0, 200.0],
                          algorithm="improved", reason="blocked")
    obst4 = wire.build(wire.Obstacles, version=4, time_s=3.0,
                       spheres=[{"center_enu_m": c.tolist(), "radius_m": float(r)}
                                for c, r in zip(centers, o.sphere_radii, strict=True)],
                       cones=[{"base_center_en_m": b.tolist(), "base_radius_m": float(a),
                               "height_m": float(h)} for b, a, h in
                              zip(o.cone_base_centers, o.cone_base_radii, o.cone_heights,
                                  strict=True)])
    try:
        for _ in range(40):  # until the leader holds them (reliable, once routes exist)
            old.publish_obstacles(obst4)
            old.publish_plan(msg7)
            if 7 in swarm.taken and swarm.bus.inbox.latest(swarm.bus.keys.obstacles):
                break
            time.sleep(0.1)
        assert 7 in swarm.taken
        old.close()  # the crash: only the leader holds the mission now
        mon = Monitor(ports[2], ports[0])
        gcs = Gcs(ports[1], [ports[0]], tmp_path / "rec", block_every_s=2.0)
        try:
            assert until(lambda: any(p.plan_id > 7 for p in mon.plans), 20.0), \
                gcs.err.getvalue()
        finally:
            code = gcs.finish()
            mon.close()
    finally:
        swarm.close()
    assert code == EXIT_OK, gcs.err.getvalue()
    own = [p for p in mon.plans if p != msg7]  # 7 itself: the leader's answer to the query
    assert own and min(p.plan_id for p in own) == 8
    assert all(p.plan_id > 7 for p in own)
    assert all(o.version >= 5 for o in mon.obstacles if o.version != 4)
    report = json.loads((tmp_path / "rec" / "report.json").read_text())
    assert report["resumed_from_plan_id"] == 7
    scene_json = json.loads((tmp_path / "rec" / "scene.json").read_text())
    assert scene_json["spheres"][0]["center"] == [1500.0, 600.0, 500.0]


def test_restart_after_an_end_circle_plans_to_the_target_again(ports: list[int],
                                                              tmp_path: Path) -> None:
    """The bus holds plan 4, the end circle a stopped ground station left the swarm on
    (algorithm ``fallback``): a new ground station plans from the leader's state at once
    (plan 5, within its start-up + one planning round: a priori < 15 s) instead of
    supervising the circle."""
    swarm = FakeSwarm(ports[0], hold_until_plan=False)
    old = SwarmBus.open(BusConfig(listen=(ep(ports[3]),), connect=(ep(ports[0]),)),
                        PAPER.swarm)
    from gcs.mission_flight import loiter_path

    circle = loiter_path(START, np.array([100.0, 0.0, 0.0]), 1.0, 500.0)
    msg4 = wire.make_plan(plan_id=4, time_s=3.0, path=circle,
                          safety_radii=np.full(len(circle) - 1, 200.0), algorithm="fallback",
                          reason="end loiter")
    try:
        for _ in range(40):
            old.publish_plan(msg4)
            if 4 in swarm.taken:
                break
            time.sleep(0.1)
        assert 4 in swarm.taken
        old.close()
        mon = Monitor(ports[2], ports[0])
        gcs = Gcs(ports[1], [ports[0]], tmp_path / "rec", dynamic=False)
        try:
            assert until(lambda: 5 in mon.plan_ids(), 15.0), gcs.err.getvalue()
        finally:
            code = gcs.finish()
            mon.close()
    finally:
        swarm.close()
    assert code == EXIT_OK, gcs.err.getvalue()
    five = next(p for p in mon.plans if p.plan_id == 5)
    assert five.algorithm == "improved" and five.reason == "initial"
    goal = np.array([2400.0, 2400.0, 250.0])
    assert float(np.linalg.norm(five.path_array()[-1] - goal)) <= 100.0
    assert all(p.plan_id >= 4 for p in mon.plans)


def test_sigint_ends_cleanly_with_exit_0_and_a_record(ports: list[int],
                                                     tmp_path: Path) -> None:
    """``swarm-gcs run`` as a process: SIGINT once the first plan is out ends it within
    15 s (a priori: a tick, the end plan's 3 s wait, the record without plots) with exit 0,
    the end plan (a loiter, higher id) published and taken, and the record written."""
    swarm = FakeSwarm(ports[0])
    out = tmp_path / "rec"
    cmd = [sys.executable, "-m", "gcs", "run", "--config", str(CONFIG_PATH), "--env", "simple",
           "--seed", "0", "--zenoh-listen", ep(ports[1]), "--zenoh-connect", ep(ports[0]),
           "--out", str(out), "--no-plots", "--status", "line", "--wait-agents", "20"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert until(lambda: 1 in swarm.taken or proc.poll() is not None, 30.0)
        assert proc.poll() is None, proc.communicate()[1]
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30.0)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        taken = list(swarm.taken)
        swarm.close()
    assert proc.returncode == 0, err
    assert elapsed < 15.0
    report = json.loads((out / "report.json").read_text())
    assert report["end"]["reason"] == "signal"
    assert report["end"]["plan_id"] == taken[-1] > 1
    assert "stopped by the operator" in report["failures"]
    # the end circle near the launch keeps r_safe + the track margin (50 + 16.04 m): the
    # mission scenes keep 166 m around the departure, and the ground is 150 m below
    assert report["end"]["clearance_m"] >= 66.0
    assert "Traceback" not in err


def test_status_snapshot_line_and_screen() -> None:
    """Pure status: a follower 3 m off its slot shows a 3 m spacing error, a vehicle never
    heard shows as such, the line and the rich screen render without a terminal."""
    from rich.console import Console

    from gcs.status import render, snapshot, status_line

    scene = mission_scene("simple", 0, derive_mission(PAPER))
    now = 1000.0
    slots = np.array(PAPER.slots)
    R = leader_frame(np.array([*START, 100.0, 0.0, 0.0]))
    states: list[Any] = []
    for row, vid in enumerate(IDS[:-1]):
        p = START if row == 0 else START + SPACING_M * (R @ slots[row - 1])
        if row == 1:
            p = p + np.array([0.0, 0.0, 3.0])
        states.append(wire.build(
            wire.VehicleState, vehicle_id=vid, time_s=now - 0.01, seq=1,
            position_enu_m=p.tolist(), velocity_enu_m_s=[100.0, 0.0, 0.0],
            acceleration_enu_m_s2=[0.0, 0.0, 0.0], v_g_m_s=100.0, gamma_rad=0.0, chi_rad=0.0,
            mode="OFFBOARD", health="degraded" if row == 2 else "ok"))
    states.append(None)
    rho = wire.build(wire.LeaderReference, vehicle_id=IDS[0], source="leader", time_s=now,
                     leader_time_s=now,
                     seq=1, plan_id=3, position_enu_m=START.tolist(),
                     velocity_enu_m_s=[100.0, 0.0, 0.0], acceleration_enu_m_s2=[0.0, 0.0, 0.0],
                     jerk_enu_m_s3=[0.0, 0.0, 0.0], spacing_m=SPACING_M, spacing_rate_m_s=0.0,
                     spacing_accel_m_s2=0.0)
    s = snapshot(t=12.0, now_s=now, ids=IDS, states=states,
                 rx_s=[now - 0.005] * 4 + [None], stale_s=1.0, rho=rho, slots=slots,
                 scene=scene, plan_id=3, pending_plan_id=None, replans=2, obstacle_changes=4,
                 events=["vehicle.2: degraded"], phase="flying")
    assert s.vehicles[1].spacing_error_m == pytest.approx(3.0, abs=1e-9)
    assert s.vehicles[2].spacing_error_m == pytest.approx(0.0, abs=1e-9)
    assert not s.vehicles[4].heard and s.vehicles[4].health == "-"
    assert s.vehicles[0].clearance_m == pytest.approx(150.0, abs=1e-6)  # the ground
    line = status_line(s)
    assert "plan 3" in line and "heard 4/5" in line and "2:degraded" in line
    console = Console(file=io.StringIO(), width=140)
    console.print(render(s))
    screen = console.file.getvalue()  # type: ignore[attr-defined]
    assert "OFFBOARD" in screen and "degraded" in screen


def test_bad_input_exits_2_with_the_reason(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """A missing config file, a bad Zenoh endpoint, --block-every with --static, and a
    config the ground station cannot model (a custom shape) are refused with exit 2 and the
    reason, before any session is opened."""
    import tomllib

    from agent.config import parse_config
    from gcs.cli import main
    from gcs.mission_config import MissionConfigError, mission_vehicles

    out = str(tmp_path / "rec")
    cases = [
        (["--config", str(tmp_path / "nope.toml")], "cannot read"),
        (["--config", str(CONFIG_PATH), "--zenoh-connect", "127.0.0.1:7447"],
         "is not a Zenoh endpoint"),
        (["--config", str(CONFIG_PATH), "--static", "--block-every", "5"],
         "--block-every needs the dynamic scene"),
    ]
    for args, reason in cases:
        assert main(["run", *args, "--out", out]) == 2
        assert reason in capsys.readouterr().err
    raw = tomllib.loads(CONFIG_PATH.read_text())
    raw["formation"] = {"shape": "custom",
                        "offsets": [[0, -1, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0]]}
    with pytest.raises(MissionConfigError, match="preset shapes"):
        mission_vehicles(parse_config(raw))
    assert not (tmp_path / "rec").exists()


def test_mission_derivation_is_the_leader_agents() -> None:
    """The derived mission flies the leader agent's guidance (guidance_params_for at the
    config's control period: R_t within 0.1 % of 400 m for paper-100), r_safe = 2 d_min,
    R'_safe = 2 d_max, and the paper's table 1 for the 1 + 4 diamond."""
    from agent.roles import guidance_params_for
    from gcs.mission_flight import guidance_turn_radius_m
    from sim_vehicle.dynamics import PAPER_TABLE1

    m = derive_mission(PAPER)
    af = PAPER.leader.airframe_params
    assert m.vehicles.guidance == guidance_params_for(af.to_params(), af.cruise_m_s,
                                                      af.climb_rate_max_m_s, 0.02)
    assert guidance_turn_radius_m(m.vehicles.guidance) == pytest.approx(400.0, rel=1e-3)
    assert (m.vehicles.r_safe_m, m.vehicles.r_safe_max_m) == (50.0, 200.0)
    np.testing.assert_array_equal(m.vehicles.initial, PAPER_TABLE1)
    assert m.planner is not None and m.planner.turn_radius_m == pytest.approx(
        guidance_turn_radius_m(m.vehicles.guidance))
