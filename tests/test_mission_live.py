"""Issue 10 item 4's live-mission tests: the demo's 1 + 4 mission (simple environment, seed
0: ``tests/test_demo_mission.py``'s setup, through :func:`gcs.demo.demo_setup`) with the
simulator, five ``swarm-agent run`` processes and ``swarm-gcs run`` as real processes over
loopback MAVLink and Zenoh, and something going wrong mid-flight:

1. one follower's agent is SIGKILLed (a crash: nothing undone, no loiter set);
2. the ground station is SIGKILLed and a new one started with the same config.

Both ``slow`` (~60-90 s each on this 2-core machine). The launcher's own Zenoh session
(the hub) listens to every state, rho, event and mission key; it does not answer the
mission queries (``serve=False``), so what a new ground station finds on the bus is what
the agents hold.
"""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from gcs import launcher as lch
from gcs.demo import demo_setup
from sim_vehicle.link import Home as SimHome
from tests.test_demo_mission import assert_spec6, demo_args

pytestmark = pytest.mark.slow

MISSION_TIMEOUT_S = 90.0
"""The ground station's mission-time limit (the demo test's; the flight takes ~36 s)."""
KILL_AFTER_S = 15.0
"""From the leader first reporting plan 1 to the fault: past the 10 s join, ~20 s before
the leader reaches the target."""
LEASE_S = 10.0
"""Zenoh's default lease: the longest a dead process's liveliness token may outlive it
(a SIGKILL closes its TCP links, so it normally goes at once)."""
GAP_S = 5.0
"""The least time the swarm flies without a ground station."""
ARDUPLANE_GUIDED, ARDUPLANE_RTL = 15, 11
"""ArduPlane's GUIDED and RTL custom modes (AUTOPILOT_FACTS)."""
COMPANION_LOSS_S = 5.0
"""The agents' ``timeouts.companion_loss_s`` (the config's default)."""


def _wait_plan_flown(sw: lch.Swarm, rec: lch.StateRecorder, timeout_s: float = 60.0) -> float:
    """Wait until the leader's rho reports a plan (the mission is in flight); returns the
    monotonic time it did."""
    bus = sw.bus

    def flown() -> bool:
        rec.poll()
        rho = bus.inbox.latest(bus.keys.rho(0))
        return rho is not None and rho.source == "leader" and rho.plan_id >= 1

    lch.wait_until(flown, timeout_s, what="the leader flying plan 1",
                   watch=[sw.sim, *sw.agents.values(), *([sw.gcs] if sw.gcs else [])],
                   poll_s=0.01)
    return time.monotonic()


def _poll_for(rec: lch.StateRecorder, seconds: float, *, also: Any = None) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rec.poll()
        if also is not None:
            also()
        time.sleep(0.01)


def _wait_gcs(sw: lch.Swarm, rec: lch.StateRecorder, timeout_s: float) -> int:
    assert sw.gcs is not None
    end = time.monotonic() + timeout_s
    while sw.gcs.running() and time.monotonic() < end:
        rec.poll()
        time.sleep(0.02)
    assert not sw.gcs.running(), f"the ground station did not end: {sw.gcs.log_tail()}"
    return int(sw.gcs.popen.returncode)


def _mission_end_s(report: dict[str, Any]) -> float:
    """The ground station's ``mission_end`` event's Unix time."""
    ends = [e["time_s"] for e in report["gcs_events"] if e["kind"] == "mission_end"]
    assert ends, [e["kind"] for e in report["gcs_events"]]
    return float(ends[0])


def _nearest_m(rec: lch.StateRecorder, victim: int, t: float,
               p: tuple[float, float, float]) -> float:
    """Distance from ``p`` (at Unix time ``t``) to the nearest other vehicle's state
    closest in time."""
    out = math.inf
    for vid, rows in rec.states.items():
        if vid != victim and rows:
            st = min(rows, key=lambda s: abs(s.time_s - t))
            out = min(out, math.dist(p, st.position_enu_m))
    return out


def _course_deg(vn: float, ve: float) -> float:
    return math.degrees(math.atan2(ve, vn))


def test_follower_agent_killed_mid_flight_is_reported_and_the_rest_reach_the_target(
        tmp_path: Path) -> None:
    """Vehicle 3's agent is SIGKILLed ``KILL_AFTER_S`` after the leader took plan 1.

    Thresholds, a priori:

    - the vehicle itself (read from the simulator over its MAVLink port, as the agent was):
      the agent could not set a safe mode, but it had armed ArduPlane's GCS failsafe on
      its own HEARTBEAT at setup (``timeouts.companion_loss_s`` 5 s: FS_GCS_ENABL 1,
      MAV_GCS_SYSID its system id, FS_LONG_ACTN RTL; ArduPlane's GUIDED heading override
      never times out by itself, AUTOPILOT_FACTS): the plane stays armed in GUIDED until
      the timeout after the agent's last HEARTBEAT (sent at 1 Hz: 4-5 s after the kill),
      then switches to RTL — seen on the 1 Hz HEARTBEAT, so between 3.5 s and 5 + 1 +
      0.5 s after the kill — and stays in RTL, armed, to the end of the 10 s read;
    - its liveliness token is gone within the Zenoh lease (+ 1 s) of the kill, and the
      ground station's record names it: a ``vehicle_lost`` event for vehicle 3 (within
      the lease + 2 s: its 0.1 s tick), never a ``vehicle_back``; no state of it is
      received after the kill (the launcher's session and the record's link stats), and
      every progress line from 1 s (the status's staleness limit) after the event says
      ``heard 4/5``, ``not heard: 3``;
    - the others fly on: every other vehicle's states keep arriving to the end (the last
      within 1 s, the ground station's "not heard" limit, of the mission's end), and the
      mission meets SPEC §6 over the vehicles heard (``assert_spec6``), exit code 0.
    """
    setup = demo_setup(demo_args(tmp_path / "demo", "--timeout", f"{MISSION_TIMEOUT_S:g}"))
    victim = 3
    with lch.launch_swarm(setup.spec, setup.out) as sw:
        bus = sw.bus
        rec = lch.StateRecorder(bus, [v.id for v in setup.spec.config.vehicles])
        t_plan = _wait_plan_flown(sw, rec)
        _poll_for(rec, KILL_AFTER_S - (time.monotonic() - t_plan))
        t_kill_unix = time.time()
        t_kill = time.monotonic()
        code = sw.kill_agent(victim)
        assert code == -signal.SIGKILL
        # the vehicle as the simulator flies it
        mav = mavutil.mavlink_connection(f"tcp:127.0.0.1:{sw.mavlink_port + victim}",
                                         source_system=254, source_component=190)
        modes: list[tuple[float, int, bool]] = []
        courses: list[tuple[float, float]] = []
        token_gone: float | None = None
        ghost: list[tuple[float, tuple[float, float, float]]] = []
        h = setup.spec.config.home
        home = SimHome(lat_deg=h.lat_deg, lon_deg=h.lon_deg, alt_m=h.alt_m)

        def read() -> None:
            nonlocal token_gone
            if token_gone is None and str(victim) not in bus.present():
                token_gone = time.monotonic() - t_kill
            while (m := mav.recv_match(blocking=False)) is not None:
                if m.get_srcSystem() != victim + 1:
                    continue
                if m.get_type() == "HEARTBEAT":
                    armed = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    modes.append((time.monotonic() - t_kill, m.custom_mode, armed))
                elif m.get_type() == "GLOBAL_POSITION_INT":
                    courses.append((time.monotonic() - t_kill, _course_deg(m.vx, m.vy)))
                    ghost.append((time.time(), home.enu(m.lat * 1e-7, m.lon * 1e-7,
                                                       m.alt * 1e-3)))

        try:
            _poll_for(rec, 10.0, also=read)
        finally:
            mav.close()
        code = _wait_gcs(sw, rec, MISSION_TIMEOUT_S + 30.0)
    (setup.out / "live_kill.json").write_text(json.dumps({  # for a look at a failure
        "modes": modes, "courses": courses, "token_gone_s": token_gone,
        "t_kill_unix": t_kill_unix}))
    report = json.loads((setup.record / "report.json").read_text())
    assert code == 0, (report.get("failures"), sw.gcs.log_tail() if sw.gcs else "")
    # the vehicle: GUIDED, then the companion-loss failsafe's RTL, armed throughout
    assert len(modes) >= 8 and modes[-1][0] >= 9.0, modes
    assert all(armed for _, _, armed in modes), modes
    switch = next((t for t, mode, _ in modes if mode != ARDUPLANE_GUIDED), None)
    assert switch is not None, f"still GUIDED 10 s after the kill: {modes}"
    assert 3.5 <= switch <= COMPANION_LOSS_S + 1.5, (switch, modes)
    assert all(mode == ARDUPLANE_GUIDED for t, mode, _ in modes if t < switch), modes
    assert all(mode == ARDUPLANE_RTL for t, mode, _ in modes if t >= switch), modes
    # the bus and the ground station's record
    assert token_gone is not None and token_gone <= LEASE_S + 1.0, token_gone
    lost = [e for e in report["gcs_events"] if e["kind"] == "vehicle_lost"]
    assert [e["vehicle_id"] for e in lost] == [victim], lost
    assert lost[0]["time_s"] - t_kill_unix <= LEASE_S + 2.0
    assert not [e for e in report["gcs_events"] if e["kind"] == "vehicle_back"]
    assert all(s.time_s <= t_kill_unix for s in rec.states[victim])
    assert report["link"][str(victim)]["last_s"] <= t_kill_unix + 0.5  # the record's silence
    # the operator's progress lines name it from then on (and show no figure of its
    # frozen last position)
    log = (setup.out / "gcs.log").read_text().splitlines()
    progress = [line for line in log if line.startswith("t=") and
                float(line[2:].split()[0]) >= lost[0]["t"] + 1.0]  # its state 1 s stale
    assert progress and all("heard 4/5" in line and f"not heard: {victim}" in line
                            for line in progress), progress
    t_end = _mission_end_s(report)
    for vid, rows in rec.states.items():
        if vid != victim:
            assert rows and max(s.time_s for s in rows) >= t_end - 1.0, vid
    assert_spec6(report)
    # a figure, not a bound (nobody knows where the lost vehicle is): how near it passed
    # the others while the simulator flew it on, unseen, for the 10 s read
    near, t_near = min((_nearest_m(rec, victim, t, p), t) for t, p in ghost[::10])
    print(f"live kill: lost vehicle {victim} at least {near:.0f} m from the others in "
          f"the 10 s after the kill ({t_near - t_kill_unix:.1f} s after it), "
          f"{_nearest_m(rec, victim, *ghost[-1]):.0f} m at its end; "
          f"first sample {ghost[0][0] - t_kill_unix:.2f} s after the kill "
          f"{math.dist(ghost[0][1], rec.states[victim][-1].position_enu_m):.0f} m from its "
          f"last state on the bus")
    print(f"live kill: token gone after {token_gone:.2f} s, vehicle_lost after "
          f"{lost[0]['time_s'] - t_kill_unix:.2f} s, vehicle {victim} in RTL (its failsafe) "
          f"{switch:.1f} s after the kill; separation {report['min_separation_m']:.1f} m, "
          f"clearance {report['min_obstacle_clearance_m']}, link {report['link'].get(str(victim))}")



def test_ground_station_restarted_mid_mission_resumes_from_the_bus(tmp_path: Path) -> None:
    """The ground station is SIGKILLed ``KILL_AFTER_S`` after the leader took plan 1 (a
    crash: no end plan, no record); once its liveliness token is gone (within the Zenoh
    lease + 1 s) and at least ``GAP_S`` later, a new ``swarm-gcs run`` with the same config
    and a new ``--out`` is started.

    Thresholds, a priori:

    - meanwhile the agents fly the last plan: every vehicle's states keep arriving (no gap
      over 1 s, the ground station's "not heard" limit; at least 10 states/s, the SPEC's
      setpoint floor, though agents publish at 50 Hz), the leader's rho reports only the
      plan in force at the kill, no plan appears on the bus, and the leader stays healthy
      (its degraded policy starts only ``timeouts.plan_s`` = 30 s after a plan's end);
    - the new ground station picks the mission up from the bus (the agents' holdings: the
      launcher's session does not answer): ``resumed_from_plan_id`` = that plan, a
      ``mission_resumed`` event and no ``mission_start``, every plan it publishes above
      it, its scene's obstacles the bus's at the restart (< 1e-6 m), and neither a plan
      nor an obstacles version below the bus's (the launcher's inbox counts none
      ``older``);
    - the mission completes: exit 0, SPEC §6 over the new ground station's record."""
    setup = demo_setup(demo_args(tmp_path / "demo", "--timeout", f"{MISSION_TIMEOUT_S:g}"))
    out2 = setup.out / "record2"
    with lch.launch_swarm(setup.spec, setup.out) as sw:
        bus = sw.bus
        bus.listen_mission(query_timeout_s=1.0, serve=False)
        ids = [v.id for v in setup.spec.config.vehicles]
        rec = lch.StateRecorder(bus, ids)
        t_plan = _wait_plan_flown(sw, rec)
        _poll_for(rec, KILL_AFTER_S - (time.monotonic() - t_plan))
        assert sw.gcs is not None
        argv = list(sw.gcs.argv)
        argv[argv.index("--out") + 1] = str(out2)
        assert sw.stop_gcs(signal.SIGKILL) == -signal.SIGKILL
        t_kill_unix = time.time()
        t_kill = time.monotonic()
        plan = bus.inbox.latest(bus.keys.plan)
        obstacles = bus.inbox.latest(bus.keys.obstacles)
        assert plan is not None and obstacles is not None
        rhos: set[int] = set()
        plans: set[int] = set()
        health: set[str] = set()
        token_gone: float | None = None

        def watch() -> None:
            nonlocal token_gone
            if token_gone is None and "gcs" not in bus.present():
                token_gone = time.monotonic() - t_kill
            rho = bus.inbox.latest(bus.keys.rho(0))
            if rho is not None and rho.time_s > t_kill_unix:
                rhos.add(rho.plan_id)
            lead = bus.inbox.latest(bus.keys.state(0))
            if lead is not None and lead.time_s > t_kill_unix:
                health.add(lead.health)
            p = bus.inbox.latest(bus.keys.plan)
            plans.add(p.plan_id)

        end = time.monotonic() + LEASE_S + 1.0
        while (token_gone is None or time.monotonic() - t_kill < GAP_S) and \
                time.monotonic() < end:
            rec.poll()
            watch()
            time.sleep(0.01)
        gap_s = time.monotonic() - t_kill
        t_restart_unix = time.time()
        assert token_gone is not None, "the killed ground station's token stayed"
        assert rhos == {plan.plan_id} and plans == {plan.plan_id}, (rhos, plans)
        assert health == {"ok"}, health
        for vid in ids:
            t = sorted(s.time_s for s in rec.states[vid] if s.time_s >= t_kill_unix)
            assert len(t) >= 10.0 * (t_restart_unix - t_kill_unix - 1.0), (vid, len(t))
            assert t[0] - t_kill_unix < 1.0 and t_restart_unix - t[-1] < 1.0, vid
            assert max(b - a for a, b in zip(t, t[1:], strict=False)) < 1.0, vid
        sw.start_gcs(argv)
        code = _wait_gcs(sw, rec, MISSION_TIMEOUT_S + 60.0)
        log2 = sw.gcs.log_tail() if sw.gcs else ""
        older = {k: bus.inbox.stats(k).older for k in (bus.keys.plan, bus.keys.obstacles)}
    assert not (setup.record / "report.json").exists()  # the killed one wrote nothing
    report = json.loads((out2 / "report.json").read_text())
    assert code == 0, (report.get("failures"), log2)
    assert report["resumed_from_plan_id"] == plan.plan_id
    kinds = [e["kind"] for e in report["gcs_events"]]
    assert "mission_resumed" in kinds and "mission_start" not in kinds, kinds
    published = [json.loads(line)["plan"]["plan_id"] for line in
                 (out2 / "plans.jsonl").read_text().splitlines() if line.strip()]
    assert plan.plan_id in published
    new = [p for p in published if p != plan.plan_id]
    assert new and min(new) > plan.plan_id, published
    scene = json.loads((out2 / "scene.json").read_text())
    assert len(scene["spheres"]) == len(obstacles.spheres)
    for got, want in zip(scene["spheres"], obstacles.spheres, strict=True):
        assert math.dist(got["center"], want.center_enu_m) < 1e-6
        assert abs(got["radius"] - want.radius_m) < 1e-6
    assert len(scene["cones"]) == len(obstacles.cones)
    assert older == {bus.keys.plan: 0, bus.keys.obstacles: 0}, older
    assert_spec6(report)
    print(f"live restart: plan {plan.plan_id} obstacles v{obstacles.version} at the kill, "
          f"token gone after {token_gone:.2f} s, restarted after {gap_s:.1f} s; new plans "
          f"{new}; separation {report['min_separation_m']:.1f} m, clearance "
          f"{report['min_obstacle_clearance_m']}, flight {report.get('flight_time_s')}")
