"""``swarm-agent run`` as a real process against ``swarm-sim`` (real TCP MAVLink, real Zenoh):
the leader on a plan with each plane output, a follower behind a scripted leader, the
degraded policy, SIGINT / SIGKILL, bad arguments.

The simulator serves MAVLink over ``tcpin`` (like ArduPilot SITL), so the agent and a test
observer are both connected to the vehicle; the test's own Zenoh peer listens on a free
port and the agent connects to it.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

from agent import wire
from agent.bus import BusConfig, SwarmBus
from agent.formation import make_reference
from agent.outputs import lateral_accel_max_for_roll_limit
from tests.sim_fixtures import REPO, free_port_block, sim_process, write_init

HOME = (47.397742, 8.545594, 488.0)  # the simulator's default home
GCS_FAILSAFE_PARAMS = ("FS_GCS_ENABL", "FS_LONG_ACTN", "FS_LONG_TIMEOUT", "MAV_GCS_SYSID")
"""ArduPlane 4.7's GCS failsafe parameters (AUTOPILOT_FACTS; the simulator's default
firmware)."""


def mission(tmp_path: Path, *, swarm: str, output: str, airframe: str,
            leader_sysid: int = 1, follower_sysid: int = 2, **extra: Any) -> Path:
    cfg: dict[str, Any] = {
        "schema": "swarmlink.mission/1", "swarm": swarm, "law_mode": "paper",
        "home": {"lat_deg": HOME[0], "lon_deg": HOME[1], "alt_m": HOME[2]},
        "vehicles": [
            {"id": 0, "role": "leader", "sysid": leader_sysid, "output": output,
             "airframe": airframe},
            {"id": 1, "role": "follower", "sysid": follower_sysid, "output": output,
             "airframe": airframe}],
        "topology": {"A": [[0]], "K": [1]},
        "formation": {"shape": "wedge", "spacing": {"d_min_m": 25.0, "d_max_m": 60.0,
                                                    "rate_max_m_s": 3.0,
                                                    "accel_max_m_s2": 1.0}},
        "gains": {"lambda_x": 0.3, "lambda_v": 0.6},
        "rates": {"control_hz": 20.0, "setpoint_hz": 10.0, "state_hz": 20.0},
    }
    cfg.update(extra)
    path = tmp_path / "mission.json"
    path.write_text(json.dumps(cfg))
    return path


def tcp_port() -> int:
    return free_port_block(1, socket.SOCK_STREAM)


@contextmanager
def agent_process(args: list[str], log: Path) -> Iterator[subprocess.Popen[bytes]]:
    with log.open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "agent", "run", *args], cwd=REPO,
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)


class Observer:
    """A second MAVLink client on the simulator's TCP port: watches the vehicle's mode."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=250,
                                               source_component=190)
        self.custom_mode: int | None = None
        self.mode_t = 0.0

    def poll(self, seconds: float = 0.0) -> None:
        end = time.monotonic() + seconds
        while True:
            msg = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
            if msg is not None and msg.get_srcSystem() == 1 and msg.type != 18:
                self.custom_mode = int(msg.custom_mode)
                self.mode_t = time.monotonic()
            if time.monotonic() >= end:
                return

    def param(self, name: str, timeout_s: float = 3.0) -> float | None:
        """A parameter's value as the vehicle answers PARAM_REQUEST_READ (None: no answer;
        HEARTBEATs read meanwhile still update the mode)."""
        self.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msg = self.conn.recv_match(type=["PARAM_VALUE", "HEARTBEAT"], blocking=True,
                                       timeout=0.05)
            if msg is None or msg.get_srcSystem() != 1:
                continue
            if msg.get_type() == "HEARTBEAT":
                if msg.type != 18:
                    self.custom_mode, self.mode_t = int(msg.custom_mode), time.monotonic()
            elif msg.param_id == name:
                return float(msg.param_value)
        return None

    def close(self) -> None:
        self.conn.close()


def wait_events(bus: SwarmBus, kinds: set[str], timeout_s: float,
                seen: list[wire.Event]) -> wire.Event | None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for e in bus.inbox.take_events():
            seen.append(e)
            if e.kind in kinds:
                return e
        time.sleep(0.05)
    return None


def straight_plan(plan_id: int, x_m: float, alt_m: float) -> wire.Plan:
    """A plan northwards along x = x_m at alt_m (the vehicle starts near the origin)."""
    return wire.make_plan(plan_id=plan_id, time_s=time.time(),
                          path=[[x_m, -1500.0, alt_m], [x_m, 8000.0, alt_m]],
                          safety_radii=[120.0], reason="test")


def _leader_flight(tmp_path: Path, *, personality: str, output: str, airframe: str,
                   cruise: float, finish: str) -> None:
    """Leader agent on a straight northward plan 300 m east of the start, 30 m higher
    (the vehicle starts circling in its loiter mode): it must turn onto the course and
    reach the altitude, then ``finish`` (``sigint`` / ``sigkill``)."""
    swarm = f"lead{os.getpid()}{personality.replace('-', '')}"
    cfg = mission(tmp_path, swarm=swarm, output=output, airframe=airframe)
    init = write_init(tmp_path / "init.json", [
        {"position_m": [0.0, 0.0, 100.0], "speed_m_s": cruise, "gamma_rad": 0.0,
         "chi_rad": 0.0, "airborne": True}])
    port, zport = tcp_port(), tcp_port()
    ep = f"tcp/127.0.0.1:{zport}"
    with sim_process(["--vehicles", "1", "--mavlink", f"tcpin:127.0.0.1:{port}",
                      "--personality", personality, "--airframe", airframe,
                      "--init", str(init)]), \
            SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus, \
            agent_process(["--id", "0", "--mavlink", f"tcp:127.0.0.1:{port}", "--config",
                           str(cfg), "--zenoh-connect", ep], tmp_path / "agent.log") as proc:
        obs = Observer(port)
        try:
            bus.listen_events()
            bus.listen_all_vehicles()
            bus.listen_mission(query_timeout_s=1.0)
            bus.publish_plan(straight_plan(1, 300.0, 130.0))
            seen: list[wire.Event] = []
            assert wait_events(bus, {"engaged"}, 20.0, seen) is not None, \
                (tmp_path / "agent.log").read_text()[-3000:]
            # the leader publishes the spacing schedule of the plan it took: R / 2 = 60 m
            form = bus.inbox.wait(bus.keys.formation, timeout=5.0)
            assert form is not None and form.spacing_plan_id == 1 and form.version == 1
            assert form.spacing_levels_m == (60.0,) and form.spacing_from_m == ()
            assert form.follower_ids == (1,)
            # On the track: course north within 5 deg (the heading deadband is 1 deg),
            # within 10 m of the line, altitude within 3 m (deadband 1.5 m), for 5 s.
            # Budget: a turn of up to 360 deg at the airframe's rate plus the convergence of
            # the guidance's cross-track loop from 300 m (several of its time constants).
            budget = 90.0
            end = time.monotonic() + budget
            good_since: float | None = None
            st = None
            while time.monotonic() < end:
                obs.poll(0.2)
                st = bus.inbox.latest(bus.keys.state(0))
                if st is None:
                    continue
                ok = (abs(math.degrees(st.chi_rad) - 90.0) < 5.0
                      and abs(st.position_enu_m[0] - 300.0) < 10.0
                      and abs(st.position_enu_m[2] - 130.0) < 3.0 and st.health == "ok")
                if ok and good_since is None:
                    good_since = time.monotonic()
                elif not ok:
                    good_since = None
                if good_since is not None and time.monotonic() - good_since >= 5.0:
                    break
            else:
                pytest.fail(f"not on the commanded track within {budget} s: last state {st}; "
                            f"{(tmp_path / 'agent.log').read_text()[-2000:]}")
            assert st is not None and st.mode in ("GUIDED", "OFFBOARD")
            if personality == "ardupilot-plane":
                # the companion-loss failsafe the agent armed at setup (its GUIDED never
                # times out): ArduPlane's GCS failsafe on the agent's system id, 5 s, RTL
                armed = {n: obs.param(n) for n in GCS_FAILSAFE_PARAMS}
                assert armed == {"FS_GCS_ENABL": 1.0, "FS_LONG_ACTN": 1.0,
                                 "FS_LONG_TIMEOUT": 5.0, "MAV_GCS_SYSID": 1.0}, armed
                assert any(e.kind == "companion_failsafe" for e in seen), \
                    [e.kind for e in seen]
            if finish == "sigint":
                proc.send_signal(signal.SIGINT)
                assert proc.wait(timeout=15) == 0, (tmp_path / "agent.log").read_text()[-2000:]
                obs.poll(2.5)
                safe = {"ardupilot-plane": 12, "px4": (4 << 16) | (3 << 24)}[personality]
                assert obs.custom_mode == safe, f"vehicle left in mode {obs.custom_mode}"
                log = (tmp_path / "agent.log").read_text()
                assert "left in" in log
                if personality == "ardupilot-plane":
                    # a clean stop restores the values read at connect (the simulator's
                    # defaults): the loiter it left is still a loiter past the timeout
                    # (+ 1 s for the 1 Hz HEARTBEAT, + 1 s slack), no RTL
                    restored = {n: obs.param(n) for n in GCS_FAILSAFE_PARAMS}
                    assert restored == {"FS_GCS_ENABL": 0.0, "FS_LONG_ACTN": 0.0,
                                        "FS_LONG_TIMEOUT": 5.0, "MAV_GCS_SYSID": 255.0}, \
                        restored
                    assert "restored" in log, log[-2000:]
                    obs.poll(5.0 + 2.0)
                    assert obs.custom_mode == safe, f"mode {obs.custom_mode} after the stop"
            else:
                obs.poll(1.2)
                assert obs.custom_mode == 6 << 16  # OFFBOARD
                killed = time.monotonic()
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)
                # PX4 leaves OFFBOARD COM_OF_LOSS_T (1 s) after the last setpoint; the
                # HEARTBEAT that shows it comes at most 1 s later (1 Hz), plus 0.5 s slack
                while time.monotonic() - killed < 2.5:
                    obs.poll(0.1)
                    if obs.custom_mode != 6 << 16:
                        break
                left = time.monotonic() - killed
                assert obs.custom_mode != 6 << 16, "still OFFBOARD 2.5 s after SIGKILL"
                assert left <= 2.5
        finally:
            obs.close()


@pytest.mark.slow
def test_ardupilot_plane_leader_turns_onto_course_and_altitude_then_sigint_loiters(
        tmp_path: Path) -> None:
    _leader_flight(tmp_path, personality="ardupilot-plane", output="ardupilot-plane",
                   airframe="arduplane-sitl", cruise=24.0, finish="sigint")


@pytest.mark.slow
def test_px4_plane_leader_turns_onto_course_and_altitude_then_sigkill_leaves_offboard(
        tmp_path: Path) -> None:
    _leader_flight(tmp_path, personality="px4", output="px4-plane", airframe="px4-sih-plane",
                   cruise=13.0, finish="sigkill")


def first_state_on_course(bus: SwarmBus, vehicle_id: int, chi_rad: float, tol_rad: float,
                          timeout_s: float) -> wire.VehicleState | None:
    """The vehicle's first published state whose course is within ``tol_rad`` of ``chi_rad``
    (the simulated planes start circling in LOITER: one circle takes about 16 s)."""
    def near(st: wire.VehicleState) -> bool:
        return abs(math.remainder(st.chi_rad - chi_rad, 2 * math.pi)) < tol_rad

    return bus.inbox.wait(bus.keys.state(vehicle_id), near, timeout=timeout_s)


@contextmanager
def one_arduplane_follower(tmp_path: Path, swarm: str, cfg: Path, init: Path,
                           airframe: str) -> Iterator[SwarmBus]:
    """The simulator with one ArduPlane (``airframe`` preset, system 1) and its follower
    agent (mission id 1, log ``agent.log``) as separate processes, and this test a Zenoh peer
    hearing the events and states: the bus."""
    port, zport = tcp_port(), tcp_port()
    ep = f"tcp/127.0.0.1:{zport}"
    with sim_process(["--vehicles", "1", "--mavlink", f"tcpin:127.0.0.1:{port}",
                      "--personality", "ardupilot-plane", "--airframe", airframe,
                      "--init", str(init)]), \
            SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus, \
            agent_process(["--id", "1", "--mavlink", f"tcp:127.0.0.1:{port}", "--config",
                           str(cfg), "--zenoh-connect", ep], tmp_path / "agent.log"):
        bus.listen_events()
        bus.listen_all_vehicles()
        yield bus


def _virtual_leader_rho(t: float, t0: float, r0: np.ndarray, v: np.ndarray, d: float,
                        seq: int) -> wire.LeaderReference:
    rho = make_reference(r0 + v * (t - t0), v, np.zeros(3), np.zeros(3), (d, 0.0, 0.0))
    return wire.LeaderReference.from_array(rho, vehicle_id=0, source="leader", time_s=t,
                                           seq=seq, plan_id=1)


@pytest.mark.slow
def test_follower_holds_its_slot_behind_a_scripted_leader_and_degrades_on_stale_data(
        tmp_path: Path) -> None:
    """ArduPlane follower (mission id 1, MAVLink system 1) behind a leader that only exists
    as the rho this test publishes over Zenoh (east at 24 m/s, 120 m, d_FR = 50 m; the
    wedge slot is 35 m behind and 35 m to the right)."""
    swarm = f"follow{os.getpid()}"
    cfg = mission(tmp_path, swarm=swarm, output="ardupilot-plane", airframe="arduplane-sitl",
                  leader_sysid=2, follower_sysid=1,
                  timeouts={"leader_s": 1.0, "degraded_hold_s": 4.0})
    init = write_init(tmp_path / "init.json", [
        {"position_m": [-60.0, -60.0, 110.0], "speed_m_s": 24.0, "gamma_rad": 0.0,
         "chi_rad": 0.0, "airborne": True}])
    d = 50.0
    slot = d * np.array([-math.sqrt(0.5), -math.sqrt(0.5), 0.0])  # behind, right (south)
    v = np.array([24.0, 0.0, 0.0])
    with one_arduplane_follower(tmp_path, swarm, cfg, init, "arduplane-sitl") as bus:
        # the virtual leader (flying east) starts where the follower, circling in LOITER,
        # is on its slot and within 30 deg of the leader's course
        first = first_state_on_course(bus, 1, 0.0, math.radians(30.0), 45.0)
        assert first is not None, (tmp_path / "agent.log").read_text()[-2000:]
        t0 = first.time_s
        r0 = np.array(first.position_enu_m) - slot
        seq = 0
        seen: list[wire.Event] = []

        def publish_for(seconds: float, *, quiet: bool = False) -> list[float]:
            """Publish rho at 20 Hz (or stay quiet); slot errors measured meanwhile."""
            nonlocal seq
            errs = []
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                now = time.time()
                if not quiet:
                    bus.publish_rho(_virtual_leader_rho(now, t0, r0, v, d, seq))
                    seq += 1
                st = bus.inbox.latest(bus.keys.state(1))
                if st is not None and now - st.time_s < 0.5:
                    lead = r0 + v * (st.time_s - t0)  # the leader when the state was valid
                    errs.append(float(np.linalg.norm(np.array(st.position_enu_m) - lead
                                                     - slot)))
                seen.extend(bus.inbox.take_events())
                time.sleep(0.05)
            return errs

        log = tmp_path / "agent.log"
        # Join-up and hold: within 60 s the follower keeps within d/4 of its slot for 10 s
        # in a row (closer to its own slot than to anything else of the formation).
        held = False
        end = time.monotonic() + 60.0
        window: list[float] = []
        while time.monotonic() < end and not held:
            errs = publish_for(1.0)
            window = (window + [max(errs) if errs else math.inf])[-10:]
            held = len(window) == 10 and max(window) < d / 4
        assert held, f"slot not held: last errors {window}; {log.read_text()[-2000:]}"
        kinds = [e.kind for e in seen]
        assert "engaged" in kinds
        # Stale leader (2.5 s > leader_s 1 s, < degraded_hold_s 4 s): hold, then recovery.
        seen.clear()
        publish_for(2.5, quiet=True)
        degraded = [e for e in seen if e.kind == "degraded"]
        assert degraded and "leader rho stale" in degraded[0].text, [e.kind for e in seen]
        st = bus.inbox.latest(bus.keys.state(1))
        assert st.health == "degraded" and st.mode == "GUIDED"
        publish_for(2.0)
        assert "recovered" in [e.kind for e in seen]
        assert bus.inbox.latest(bus.keys.state(1)).health == "ok"
        # Longer (7 s > 1 + 4 s): the second stage hands the plane to LOITER; data back:
        # GUIDED again.
        seen.clear()
        publish_for(7.0, quiet=True)
        kinds = [e.kind for e in seen]
        assert "degraded" in kinds and "degraded_loiter" in kinds, kinds
        st = bus.inbox.latest(bus.keys.state(1))
        assert st.mode == "LOITER", st
        publish_for(5.0)
        kinds = [e.kind for e in seen]
        assert "recovered" in kinds and kinds.count("engaged") >= 1, kinds
        st = bus.inbox.latest(bus.keys.state(1))
        assert st.mode == "GUIDED" and st.health == "ok", st


def test_bad_config_and_arguments_exit_2(tmp_path: Path) -> None:
    good = mission(tmp_path, swarm="bad", output="ardupilot-plane", airframe="arduplane-sitl")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**json.loads(good.read_text()), "rates": {"setpoint_hz": 5}}))
    cases = [
        (["--id", "0", "--mavlink", "tcp:127.0.0.1:5760", "--config", str(bad)],
         "rates.setpoint_hz"),
        (["--id", "7", "--mavlink", "tcp:127.0.0.1:5760", "--config", str(good)],
         "no such vehicle"),
        (["--id", "0", "--mavlink", "serial-port", "--config", str(good)], "--mavlink"),
        (["--id", "0", "--mavlink", "tcp:127.0.0.1:5760", "--config", str(good),
          "--zenoh-connect", "127.0.0.1:7447"], "not a Zenoh endpoint"),
        (["--id", "0", "--mavlink", "tcp:127.0.0.1:5760"], "--config"),
    ]
    for args, text in cases:
        r = subprocess.run([sys.executable, "-m", "agent", "run", *args], cwd=REPO,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        assert text in r.stderr, (args, r.stderr)


@pytest.mark.slow
def test_distributed_followers_relay_the_estimate_and_staleness_cascades(
        tmp_path: Path) -> None:
    """Distributed mode, two ArduPlane followers in a chain: follower 1 hears the (scripted)
    leader, follower 2 hears only follower 1's estimate. Both hold their wedge slots; when
    the leader goes quiet, follower 1 degrades and stops relaying, so follower 2 degrades
    too instead of flying on a fresh-looking relay; both recover when the leader is back."""
    swarm = f"chain{os.getpid()}"
    cfg = tmp_path / "mission.json"
    base = json.loads(mission(tmp_path, swarm=swarm, output="ardupilot-plane",
                              airframe="arduplane-sitl").read_text())
    base.update({
        "law_mode": "distributed",
        "vehicles": [
            {"id": 0, "role": "leader", "sysid": 3, "output": "ardupilot-plane",
             "airframe": "arduplane-sitl"},
            {"id": 1, "role": "follower", "sysid": 1, "output": "ardupilot-plane",
             "airframe": "arduplane-sitl"},
            {"id": 2, "role": "follower", "sysid": 2, "output": "ardupilot-plane",
             "airframe": "arduplane-sitl"}],
        "topology": {"A": [[0, 0], [1, 0]], "K": [1, 0]},
        "timeouts": {"leader_s": 1.0, "neighbour_s": 1.0, "degraded_hold_s": 6.0},
    })
    cfg.write_text(json.dumps(base))
    d = 50.0
    h = math.sqrt(0.5)
    slots = {1: d * np.array([-h, -h, 0.0]), 2: d * np.array([-h, h, 0.0])}  # wedge, east
    init = write_init(tmp_path / "init.json", [
        {"position_m": [0.0, 0.0, 120.0], "speed_m_s": 24.0, "chi_rad": 0.0, "airborne": True},
        {"position_m": [0.0, 2 * d * h, 120.0], "speed_m_s": 24.0, "chi_rad": 0.0,
         "airborne": True}])
    port, zport = free_port_block(2, socket.SOCK_STREAM), tcp_port()
    ep = f"tcp/127.0.0.1:{zport}"
    v = np.array([24.0, 0.0, 0.0])
    logs = {i: tmp_path / f"agent{i}.log" for i in (1, 2)}
    with sim_process(["--vehicles", "2", "--mavlink", f"tcpin:127.0.0.1:{port}",
                      "--personality", "ardupilot-plane", "--airframe", "arduplane-sitl",
                      "--init", str(init)]), \
            SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus, \
            agent_process(["--id", "1", "--mavlink", f"tcp:127.0.0.1:{port}", "--config",
                           str(cfg), "--zenoh-connect", ep], logs[1]), \
            agent_process(["--id", "2", "--mavlink", f"tcp:127.0.0.1:{port + 1}", "--config",
                           str(cfg), "--zenoh-connect", ep], logs[2]):
        bus.listen_events()
        bus.listen_all_vehicles()
        first = first_state_on_course(bus, 1, 0.0, math.radians(30.0), 45.0)
        assert first is not None, logs[1].read_text()[-2000:]
        t0, r0 = first.time_s, np.array(first.position_enu_m) - slots[1]
        seq = 0
        seen: list[wire.Event] = []

        def publish_for(seconds: float, *, quiet: bool = False) -> dict[int, list[float]]:
            nonlocal seq
            errs: dict[int, list[float]] = {1: [], 2: []}
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                now = time.time()
                if not quiet:
                    bus.publish_rho(_virtual_leader_rho(now, t0, r0, v, d, seq))
                    seq += 1
                for i in (1, 2):
                    st = bus.inbox.latest(bus.keys.state(i))
                    if st is not None and now - st.time_s < 0.5:
                        lead = r0 + v * (st.time_s - t0)
                        errs[i].append(float(np.linalg.norm(
                            np.array(st.position_enu_m) - lead - slots[i])))
                seen.extend(bus.inbox.take_events())
                time.sleep(0.05)
            return errs

        # Both start within 30 deg of the leader's course, follower 1 on its slot, follower
        # 2 within 2 * 71 m * sin(15 deg) = 37 m of its own (the circles keep their offset):
        # stop circling, close at most ~40 m at the 6 m/s between 24 and 30 m/s: 60 s.
        window: list[float] = []
        end = time.monotonic() + 60.0
        held = False
        while time.monotonic() < end and not held:
            errs = publish_for(1.0)
            worst = max(max(e) if e else math.inf for e in errs.values())
            window = (window + [worst])[-10:]
            held = len(window) == 10 and max(window) < d / 4
        assert held, (f"slots not held: {window}; {logs[1].read_text()[-1500:]} "
                      f"{logs[2].read_text()[-1500:]}")
        # follower 2 flies on follower 1's relayed estimate (it does not hear the leader)
        assert bus.inbox.latest(bus.keys.rho(1)).source == "estimate"
        seen.clear()
        publish_for(3.0, quiet=True)
        degraded = {e.vehicle_id: e.text for e in seen if e.kind == "degraded"}
        assert set(degraded) == {1, 2}, [(e.vehicle_id, e.kind) for e in seen]
        assert "neighbour estimates stale" in degraded[2]
        publish_for(4.0)
        recovered = {e.vehicle_id for e in seen if e.kind == "recovered"}
        assert recovered == {1, 2}, [(e.vehicle_id, e.kind) for e in seen]


@pytest.mark.slow
@pytest.mark.parametrize(("personality", "output", "airframe"), [
    ("ardupilot-plane", "ardupilot-plane", "arduplane-sitl"),
    ("px4", "px4-plane", "px4-sih-plane")])
def test_takeoff_from_the_ground_then_sigterm_leaves_it_loitering(
        tmp_path: Path, personality: str, output: str, airframe: str) -> None:
    """A parked, disarmed vehicle: ``--takeoff 40`` arms it (PX4 NAV_TAKEOFF then arm;
    ArduPlane TKOFF_ALT, TAKEOFF mode, then arm), climbs, engages the guided mode on the
    plan; SIGTERM ends the agent with exit code 0 and the vehicle in its loiter mode."""
    swarm = f"tkoff{os.getpid()}{personality.replace('-', '')}"
    cfg = mission(tmp_path, swarm=swarm, output=output, airframe=airframe)
    port, zport = tcp_port(), tcp_port()
    ep = f"tcp/127.0.0.1:{zport}"
    log = tmp_path / "agent.log"
    with sim_process(["--vehicles", "1", "--mavlink", f"tcpin:127.0.0.1:{port}",
                      "--personality", personality, "--airframe", airframe]), \
            SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus, \
            agent_process(["--id", "0", "--mavlink", f"tcp:127.0.0.1:{port}", "--config",
                           str(cfg), "--zenoh-connect", ep, "--takeoff", "40"], log) as proc:
        obs = Observer(port)
        try:
            bus.listen_events()
            bus.listen_all_vehicles()
            bus.publish_plan(straight_plan(1, 300.0, 80.0))
            seen: list[wire.Event] = []
            assert wait_events(bus, {"takeoff_done"}, 60.0, seen) is not None, \
                log.read_text()[-2000:]
            assert wait_events(bus, {"engaged"}, 15.0, seen) is not None, log.read_text()[-2000:]
            st = bus.inbox.wait(bus.keys.state(0), lambda s: s.mode in ("GUIDED", "OFFBOARD"),
                                timeout=5.0)
            assert st is not None and st.armed and st.position_enu_m[2] >= 0.8 * 40.0, st
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=15) == 0, log.read_text()[-2000:]
            obs.poll(2.5)
            safe = {"ardupilot-plane": 12, "px4": (4 << 16) | (3 << 24)}[personality]
            assert obs.custom_mode == safe, f"vehicle left in mode {obs.custom_mode}"
        finally:
            obs.close()


@pytest.mark.slow
def test_px4_plane_follower_holds_its_slot(tmp_path: Path) -> None:
    """PX4 personality, ``px4-plane`` follower (course by the point ahead, speed by
    FW_AIRSPD_TRIM at run time) behind a scripted leader at the SIH plane's 13 m/s."""
    swarm = f"pxf{os.getpid()}"
    cfg = mission(tmp_path, swarm=swarm, output="px4-plane", airframe="px4-sih-plane",
                  leader_sysid=2, follower_sysid=1)
    init = write_init(tmp_path / "init.json", [
        {"position_m": [0.0, 0.0, 120.0], "speed_m_s": 13.0, "chi_rad": 0.0,
         "airborne": True}])
    port, zport = tcp_port(), tcp_port()
    ep = f"tcp/127.0.0.1:{zport}"
    d = 50.0
    slot = d * np.array([-math.sqrt(0.5), -math.sqrt(0.5), 0.0])
    v = np.array([13.0, 0.0, 0.0])
    log = tmp_path / "agent.log"
    with sim_process(["--vehicles", "1", "--mavlink", f"tcpin:127.0.0.1:{port}",
                      "--personality", "px4", "--airframe", "px4-sih-plane",
                      "--init", str(init)]), \
            SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus, \
            agent_process(["--id", "1", "--mavlink", f"tcp:127.0.0.1:{port}", "--config",
                           str(cfg), "--zenoh-connect", ep], log):
        bus.listen_events()
        bus.listen_all_vehicles()
        first = first_state_on_course(bus, 1, 0.0, math.radians(30.0), 60.0)
        assert first is not None, log.read_text()[-2000:]
        t0, r0 = first.time_s, np.array(first.position_enu_m) - slot
        seq = 0
        window: list[float] = []
        held = False
        # on its slot, within 30 deg of the leader's course: stop circling and settle
        end = time.monotonic() + 60.0
        while time.monotonic() < end and not held:
            errs = []
            t_end = time.monotonic() + 1.0
            while time.monotonic() < t_end:
                now = time.time()
                bus.publish_rho(_virtual_leader_rho(now, t0, r0, v, d, seq))
                seq += 1
                st = bus.inbox.latest(bus.keys.state(1))
                if st is not None and now - st.time_s < 0.5:
                    lead = r0 + v * (st.time_s - t0)
                    errs.append(float(np.linalg.norm(np.array(st.position_enu_m) - lead - slot)))
                time.sleep(0.05)
            window = (window + [max(errs) if errs else math.inf])[-10:]
            held = len(window) == 10 and max(window) < d / 4
        assert held, f"slot not held: {window}; {log.read_text()[-2000:]}"
        assert bus.inbox.latest(bus.keys.state(1)).mode == "OFFBOARD"


PX4_OFFBOARD = 6 << 16
PX4_POSCTL = 3 << 16
PX4_LOITER = (4 << 16) | (3 << 24)


@pytest.mark.slow
def test_px4_own_failsafe_after_a_stall_recovers_but_an_override_is_not_fought(
        tmp_path: Path) -> None:
    """A PX4-personality leader on a plan north along its own line. (1) SIGSTOP for 3 s
    (> COM_OF_LOSS_T 1 s): PX4's offboard-loss failsafe (COM_OBL_RC_ACT 0: POSCTL) takes
    the vehicle out of OFFBOARD; after SIGCONT the agent calls it its own failsafe, streams
    again and the vehicle is back in OFFBOARD, flying the setpoints (a new plan 200 m east
    turns it, which POSCTL's straight and level flight would not). (2) A test client
    switches to AUTO.LOITER: the agent reports an override and never takes it back."""
    swarm = f"fs{os.getpid()}"
    cfg = mission(tmp_path, swarm=swarm, output="px4-plane", airframe="px4-sih-plane")
    init = write_init(tmp_path / "init.json", [
        {"position_m": [0.0, 0.0, 100.0], "speed_m_s": 13.0, "gamma_rad": 0.0,
         "chi_rad": math.pi / 2, "airborne": True}])
    port, zport = tcp_port(), tcp_port()
    ep = f"tcp/127.0.0.1:{zport}"
    log = tmp_path / "agent.log"
    with sim_process(["--vehicles", "1", "--mavlink", f"tcpin:127.0.0.1:{port}",
                      "--personality", "px4", "--airframe", "px4-sih-plane",
                      "--init", str(init)]), \
            SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus, \
            agent_process(["--id", "0", "--mavlink", f"tcp:127.0.0.1:{port}", "--config",
                           str(cfg), "--zenoh-connect", ep], log) as proc:
        obs = Observer(port)
        try:
            bus.listen_events()
            bus.listen_all_vehicles()
            bus.listen_mission(query_timeout_s=1.0)
            bus.publish_plan(straight_plan(1, 0.0, 100.0))
            seen: list[wire.Event] = []
            assert wait_events(bus, {"engaged"}, 20.0, seen) is not None, log.read_text()[-3000:]
            obs.poll(2.0)
            assert obs.custom_mode == PX4_OFFBOARD
            # (1) the agent's own stall: PX4 falls back to POSCTL within COM_OF_LOSS_T + the
            # 1 Hz HEARTBEAT; 3 s of stall leave it there for over a second
            proc.send_signal(signal.SIGSTOP)
            try:
                stopped = time.monotonic()
                fallback = None
                while time.monotonic() - stopped < 3.0:
                    obs.poll(0.1)
                    if fallback is None and obs.custom_mode == PX4_POSCTL:
                        fallback = time.monotonic() - stopped
            finally:
                proc.send_signal(signal.SIGCONT)
            assert fallback is not None and fallback <= 2.5, f"mode {obs.custom_mode}"
            # back in OFFBOARD: the first setpoint clears the fallback (PX4), seen on the
            # next HEARTBEAT (1 s) — 3 s allow for the agent's restart after the stall
            resumed = time.monotonic()
            while time.monotonic() - resumed < 3.0 and obs.custom_mode != PX4_OFFBOARD:
                obs.poll(0.1)
            assert obs.custom_mode == PX4_OFFBOARD, log.read_text()[-3000:]
            assert wait_events(bus, {"engaged"}, 3.0, seen) is not None, log.read_text()[-3000:]
            kinds = [e.kind for e in seen]
            assert "own_failsafe" in kinds and "override" not in kinds, kinds
            # following setpoints: a plan 200 m east turns the plane off north by > 20 deg
            # within 15 s (at the SIH plane's turn rate a 20 deg turn takes a few seconds)
            bus.publish_plan(straight_plan(2, 200.0, 100.0))
            end = time.monotonic() + 15.0
            turned = False
            while time.monotonic() < end and not turned:
                obs.poll(0.2)
                st = bus.inbox.latest(bus.keys.state(0))
                turned = st is not None and math.degrees(st.chi_rad) < 70.0 and \
                    st.mode == "OFFBOARD"
            assert turned, f"not flying plan 2: {bus.inbox.latest(bus.keys.state(0))}"
            # (2) an operator override: AUTO.LOITER from another client; the agent stops
            # and does not select OFFBOARD again (watched for 5 s: five HEARTBEATs)
            obs.conn.mav.command_long_send(1, 1, 176, 0, 129.0, 4.0, 3.0, 0, 0, 0, 0)
            assert wait_events(bus, {"override"}, 5.0, seen) is not None, log.read_text()[-3000:]
            obs.poll(1.2)  # the HEARTBEAT the agent saw, on the observer's socket too
            watch = time.monotonic()
            while time.monotonic() - watch < 5.0:
                obs.poll(0.1)
                assert obs.custom_mode == PX4_LOITER, f"mode {obs.custom_mode} after override"
            for e in bus.inbox.take_events():
                assert e.kind != "engaged", e
            st = bus.inbox.latest(bus.keys.state(0))
            assert st is not None and st.health == "failsafe" and st.mode == "AUTO.LOITER"
            assert proc.poll() is None
        finally:
            obs.close()


def _circling_leader_rho(t: float, centre: np.ndarray, radius: float, omega: float,
                         theta0: float, t0: float, d: float, seq: int) -> wire.LeaderReference:
    """A leader flying a horizontal circle anticlockwise (position, velocity, acceleration
    and jerk of the circle at ``t``)."""
    th = theta0 + omega * (t - t0)
    c, s = math.cos(th), math.sin(th)
    r = centre + radius * np.array([c, s, 0.0])
    v = omega * radius * np.array([-s, c, 0.0])
    a = -omega**2 * radius * np.array([c, s, 0.0])
    j = -omega**3 * radius * np.array([-s, c, 0.0])
    rho = make_reference(r, v, a, j, (d, 0.0, 0.0))
    return wire.LeaderReference.from_array(rho, vehicle_id=0, source="leader", time_s=t,
                                           seq=seq, plan_id=1)


@pytest.mark.slow
def test_bank_limited_follower_in_too_tight_an_outer_slot_turns_first_not_wide(
        tmp_path: Path) -> None:
    """The paper's 100 m/s aircraft on ArduPlane (ROLL_LIMIT_DEG 70: 26.9 m/s^2) as the
    follower in the outer slot (wedge, d = 100 m: 71 m behind, 71 m out) of a leader circling
    at 100 m/s on 412 m, the fallback loiter of the online mission: the slot flies a 488 m
    circle at 118 m/s, 28.7 m/s^2, more than the bank gives, so the follower falls behind
    whatever it does. The law then asks for more speed; flown, a faster plane turns wider
    at the bank limit (160 m/s: 950 m), falls further behind and is sped up again: a
    follower ran away so in a forced-block mission (slot error 23 -> 1352 m in 35 s). Its
    sink holds a follower's speed above cruise to what flies the turn asked for
    (:func:`agent.outputs.turn_speed_cap`), so it stays on a circle near its slot's, at
    most at the speed that flies it, while it falls behind."""
    swarm = f"turn{os.getpid()}"
    d = 100.0
    cfg = mission(tmp_path, swarm=swarm, output="ardupilot-plane", airframe="paper-100",
                  leader_sysid=2, follower_sysid=1,
                  formation={"shape": "wedge", "spacing": {"d_min_m": 25.0, "d_max_m": 100.0,
                                                           "rate_max_m_s": 20.0,
                                                           "accel_max_m_s2": 8.0}})
    init = write_init(tmp_path / "init.json", [
        {"position_m": [0.0, 0.0, 200.0], "speed_m_s": 100.0, "gamma_rad": 0.0,
         "chi_rad": 0.0, "airborne": True}])
    radius, omega = 412.0, 100.0 / 412.0
    h = math.sqrt(0.5)
    slot_radius = math.hypot(radius + d * h, d * h)
    a70 = lateral_accel_max_for_roll_limit(70.0)
    with one_arduplane_follower(tmp_path, swarm, cfg, init, "paper") as bus:
        first = bus.inbox.wait(bus.keys.state(1), lambda st: st.mode != "", timeout=30.0)
        assert first is not None, (tmp_path / "agent.log").read_text()[-2000:]
        # the circle on which the follower is on its slot now: the leader 71 m ahead and
        # 71 m to the left (inside), the centre 412 m further left
        psi = first.chi_rad
        fwd = np.array([math.cos(psi), math.sin(psi), 0.0])
        left = np.array([-math.sin(psi), math.cos(psi), 0.0])
        lead0 = np.array(first.position_enu_m) + d * h * fwd + d * h * left
        centre = lead0 + radius * left
        theta0 = math.atan2(lead0[1] - centre[1], lead0[0] - centre[0])
        t0, seq = first.time_s, 0
        out: list[tuple[float, float, float]] = []  # (t, distance from the centre, speed)
        end = time.monotonic() + 35.0  # 1.35 circles; without the cap 800 m out by 15 s
        while time.monotonic() < end:
            now = time.time()
            bus.publish_rho(_circling_leader_rho(now, centre, radius, omega, theta0, t0, d,
                                                 seq))
            seq += 1
            st = bus.inbox.latest(bus.keys.state(1))
            if st is not None and now - st.time_s < 0.5:
                p = np.array(st.position_enu_m)
                out.append((st.time_s - t0, float(np.hypot(*(p - centre)[:2])), st.v_g_m_s))
            time.sleep(0.05)
    log = (tmp_path / "agent.log").read_text()
    arr = np.array(out)
    later = arr[arr[:, 0] > 15.0]  # after the engagement and the first correction
    summary = (f"distance from the centre {later[:, 1].min():.0f}-{later[:, 1].max():.0f} m "
               f"(slot {slot_radius:.0f} m), speed {later[:, 2].min():.0f}-"
               f"{later[:, 2].max():.0f} m/s; {log[-1500:]}")
    print(summary[:summary.index(";")])
    assert later.shape[0] > 200, summary
    # on a circle near its slot's: never more than d outside it (at 160 m/s, 950 m)
    assert later[:, 1].max() < slot_radius + d, summary
    # never faster than the speed that flies its slot's circle at the bank limit (+5 %:
    # the speed loop's overshoot), which is what it would need to keep up
    assert later[:, 2].max() < 1.05 * math.sqrt(a70 * (slot_radius + d)), summary
