"""``swarm-agent run`` with the ``velocity`` output against the simulator's multicopter
personalities (real processes, TCP MAVLink, Zenoh), as tests/test_agent_sim.py does it for
the planes: a follower holds its slot behind a scripted leader, a leader flies a straight
plan, and a killed agent leaves the vehicle as the autopilot's own timeout says (ArduCopter
GUID_TIMEOUT: it stops in GUIDED; PX4: leaves OFFBOARD after COM_OF_LOSS_T); SIGINT leaves
an ArduCopter in LOITER (the ``arducopter`` flavour's safe mode).
"""

from __future__ import annotations

import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from agent import wire
from agent.bus import BusConfig, SwarmBus
from tests.sim_fixtures import sim_process, write_init
from tests.test_agent_sim import (
    Observer,
    _virtual_leader_rho,
    agent_process,
    mission,
    straight_plan,
    tcp_port,
    wait_events,
)

COPTERS = [("ardupilot-copter", 5, "GUIDED"), ("px4-copter", (4 << 16) | (3 << 24),
                                                "OFFBOARD")]
"""(personality, custom_mode of its hold mode, guided mode name)."""
PX4_OFFBOARD = 6 << 16
ARDUCOPTER_GUIDED = 4


class SpeedObserver(Observer):
    """The test's MAVLink client: the mode from HEARTBEAT and the ground speed from
    GLOBAL_POSITION_INT (streamed once the agent asked for it)."""

    def __init__(self, port: int) -> None:
        super().__init__(port)
        self.speed_m_s: float | None = None

    def poll(self, seconds: float = 0.0) -> None:
        end = time.monotonic() + seconds
        while True:
            msg = self.conn.recv_match(type=["HEARTBEAT", "GLOBAL_POSITION_INT"],
                                       blocking=True, timeout=0.05)
            if msg is not None and msg.get_srcSystem() == 1:
                if msg.get_type() == "HEARTBEAT" and msg.type != 18:
                    self.custom_mode = int(msg.custom_mode)
                elif msg.get_type() == "GLOBAL_POSITION_INT":
                    self.speed_m_s = math.hypot(msg.vx, msg.vy) / 100.0
            if time.monotonic() >= end:
                return


@pytest.mark.slow
@pytest.mark.parametrize(("personality", "hold_mode", "guided"), COPTERS)
def test_copter_follower_holds_its_slot_behind_a_scripted_leader(
        tmp_path: Path, personality: str, hold_mode: int, guided: str) -> None:
    """A hovering copter follower (mission id 1, MAVLink system 1) behind a leader that is
    only the rho this test publishes (east at 6 m/s, d_FR = 30 m: the wedge slot 21 m
    behind and 21 m to the right). Bound, stated before the run: within 40 s the slot
    error stays below d / 6 = 5 m for 10 s in a row — a copter flies any speed in its band
    and turns on the spot, so it holds its slot more tightly than the planes' d / 4; the
    remaining error is the velocity loop's lag (tau 0.5 s) against the law's gains."""
    swarm = f"cf{os.getpid()}{personality.replace('-', '')}"
    cfg = mission(tmp_path, swarm=swarm, output="velocity", airframe="copter",
                  leader_sysid=2, follower_sysid=1)
    d = 30.0
    slot = d * np.array([-math.sqrt(0.5), -math.sqrt(0.5), 0.0])
    v = np.array([6.0, 0.0, 0.0])
    start = np.array([0.0, 0.0, 40.0])
    init = write_init(tmp_path / "init.json", [
        {"position_m": start.tolist(), "speed_m_s": 0.0, "airborne": True}])
    port, zport = tcp_port(), tcp_port()
    ep = f"tcp/127.0.0.1:{zport}"
    log = tmp_path / "agent.log"
    with sim_process(["--vehicles", "1", "--mavlink", f"tcpin:127.0.0.1:{port}",
                      "--personality", personality, "--airframe", "copter",
                      "--init", str(init)]), \
            SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus, \
            agent_process(["--id", "1", "--mavlink", f"tcp:127.0.0.1:{port}", "--config",
                           str(cfg), "--zenoh-connect", ep], log):
        bus.listen_events()
        bus.listen_all_vehicles()
        first = bus.inbox.wait(bus.keys.state(1), timeout=20.0)
        assert first is not None, log.read_text()[-2000:]
        # the virtual leader starts where the hovering follower is on its slot
        t0 = time.time()
        r0 = np.array(first.position_enu_m) - slot
        seq = 0
        window: list[float] = []
        errors: list[float] = []
        held = False
        end = time.monotonic() + 40.0

        def fly_one_second() -> list[float]:
            nonlocal seq
            errs = []
            t_end = time.monotonic() + 1.0
            while time.monotonic() < t_end:
                now = time.time()
                bus.publish_rho(_virtual_leader_rho(now, t0, r0, v, d, seq))
                seq += 1
                st = bus.inbox.latest(bus.keys.state(1))
                if st is not None and now - st.time_s < 0.5:
                    lead = r0 + v * (st.time_s - t0)
                    errs.append(float(np.linalg.norm(np.array(st.position_enu_m) - lead
                                                     - slot)))
                time.sleep(0.05)
            return errs

        while time.monotonic() < end and not held:
            errs = fly_one_second()
            window = (window + [max(errs) if errs else math.inf])[-10:]
            errors.extend(errs)
            held = len(window) == 10 and max(window) < d / 6
        assert held, f"slot not held: {window}; {log.read_text()[-2000:]}"
        # and it keeps holding it (the join-up transient is over): 5 s more
        after = [e for _ in range(5) for e in fly_one_second()]
        assert after and max(after) < d / 6, after
        st = bus.inbox.latest(bus.keys.state(1))
        assert st is not None and st.mode == guided, st
        print(f"{personality}: slot error max {max(window):.2f} m over the first 10 s held, "
              f"then max {max(after):.2f} / median {float(np.median(after)):.2f} m")


def _leader(tmp_path: Path, personality: str) -> tuple[Path, Path, str, int, int]:
    swarm = f"cl{os.getpid()}{personality.replace('-', '')}"
    cfg = mission(tmp_path, swarm=swarm, output="velocity", airframe="copter")
    init = write_init(tmp_path / "init.json", [
        {"position_m": [0.0, 0.0, 30.0], "speed_m_s": 0.0, "airborne": True}])
    return cfg, init, swarm, tcp_port(), tcp_port()


@pytest.mark.slow
@pytest.mark.parametrize(("personality", "hold_mode", "guided"), COPTERS)
def test_copter_leader_flies_a_straight_plan_then_is_killed(
        tmp_path: Path, personality: str, hold_mode: int, guided: str) -> None:
    """A hovering copter leader on a plan northwards 60 m east of it and 10 m higher: on
    the line within 5 m, course north within 10 deg, altitude within 2 m, for 5 s, within
    45 s (a copter turns on the spot; the guidance's cross-track loop converges from
    60 m in a few of its time constants at 8 m/s cruise). Then SIGKILL (no safe mode set):

    - ArduCopter stays in GUIDED and stops GUID_TIMEOUT (3 s) after the last setpoint:
      still moving at 2 s, hovering (< 0.5 m/s) by 3 s + the braking time (8 m/s at
      WPNAV_ACCEL 2.5 m/s^2 is 3.2 s, plus 2 tau) + 1 s of telemetry slack = 8 s;
    - PX4 leaves OFFBOARD within COM_OF_LOSS_T (1 s) + one heartbeat period (1 s) +
      0.5 s slack."""
    cfg, init, swarm, port, zport = _leader(tmp_path, personality)
    ep = f"tcp/127.0.0.1:{zport}"
    log = tmp_path / "agent.log"
    with sim_process(["--vehicles", "1", "--mavlink", f"tcpin:127.0.0.1:{port}",
                      "--personality", personality, "--airframe", "copter",
                      "--init", str(init)]), \
            SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus, \
            agent_process(["--id", "0", "--mavlink", f"tcp:127.0.0.1:{port}", "--config",
                           str(cfg), "--zenoh-connect", ep], log) as proc:
        obs = SpeedObserver(port)
        try:
            bus.listen_events()
            bus.listen_all_vehicles()
            bus.publish_plan(straight_plan(1, 60.0, 40.0))
            seen: list[wire.Event] = []
            assert wait_events(bus, {"engaged"}, 20.0, seen) is not None, \
                log.read_text()[-3000:]
            end = time.monotonic() + 45.0
            good_since: float | None = None
            st = None
            while time.monotonic() < end:
                obs.poll(0.2)
                st = bus.inbox.latest(bus.keys.state(0))
                if st is None:
                    continue
                ok = (abs(math.degrees(st.chi_rad) - 90.0) < 10.0
                      and abs(st.position_enu_m[0] - 60.0) < 5.0
                      and abs(st.position_enu_m[2] - 40.0) < 2.0 and st.health == "ok")
                if ok and good_since is None:
                    good_since = time.monotonic()
                elif not ok:
                    good_since = None
                if good_since is not None and time.monotonic() - good_since >= 5.0:
                    break
            else:
                pytest.fail(f"not on the plan within 45 s: last state {st}; "
                            f"{log.read_text()[-2000:]}")
            assert st is not None and st.mode == guided
            obs.poll(1.2)
            assert obs.speed_m_s is not None and obs.speed_m_s > 4.0, obs.speed_m_s
            killed = time.monotonic()
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)
            if personality == "px4-copter":
                while time.monotonic() - killed < 2.5:
                    obs.poll(0.1)
                    if obs.custom_mode != PX4_OFFBOARD:
                        break
                assert obs.custom_mode != PX4_OFFBOARD, "still OFFBOARD 2.5 s after SIGKILL"
                return
            obs.poll(2.0)
            assert obs.speed_m_s > 4.0, f"slowed before GUID_TIMEOUT: {obs.speed_m_s}"
            while time.monotonic() - killed < 8.0 and obs.speed_m_s >= 0.5:
                obs.poll(0.1)
            stopped = time.monotonic() - killed
            assert obs.speed_m_s < 0.5, f"still {obs.speed_m_s} m/s 8 s after SIGKILL"
            assert obs.custom_mode == ARDUCOPTER_GUIDED
            print(f"ArduCopter: hovering {stopped:.1f} s after SIGKILL")
        finally:
            obs.close()


@pytest.mark.slow
def test_arducopter_sigint_leaves_it_hovering_in_loiter(tmp_path: Path) -> None:
    """SIGINT: the agent stops streaming and sets LOITER (the ``arducopter`` flavour's
    safe mode), exit code 0; LOITER brakes to its stopping point: hovering (< 0.5 m/s)
    within 6 s (8 m/s at 2.5 m/s^2 plus the position loop settling)."""
    cfg, init, swarm, port, zport = _leader(tmp_path, "ardupilot-copter")
    ep = f"tcp/127.0.0.1:{zport}"
    log = tmp_path / "agent.log"
    with sim_process(["--vehicles", "1", "--mavlink", f"tcpin:127.0.0.1:{port}",
                      "--personality", "ardupilot-copter", "--airframe", "copter",
                      "--init", str(init)]), \
            SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus, \
            agent_process(["--id", "0", "--mavlink", f"tcp:127.0.0.1:{port}", "--config",
                           str(cfg), "--zenoh-connect", ep], log) as proc:
        obs = SpeedObserver(port)
        try:
            bus.listen_events()
            bus.publish_plan(straight_plan(1, 60.0, 40.0))
            seen: list[wire.Event] = []
            assert wait_events(bus, {"engaged"}, 20.0, seen) is not None, \
                log.read_text()[-3000:]
            obs.poll(8.0)
            assert obs.speed_m_s is not None and obs.speed_m_s > 2.0, obs.speed_m_s
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=15) == 0, log.read_text()[-2000:]
            assert "left in LOITER" in log.read_text()
            sent = time.monotonic()
            while time.monotonic() - sent < 6.0 and obs.speed_m_s >= 0.5:
                obs.poll(0.1)
            assert obs.speed_m_s < 0.5 and obs.custom_mode == 5, (obs.speed_m_s,
                                                                   obs.custom_mode)
        finally:
            obs.close()


@pytest.mark.slow
@pytest.mark.parametrize(("personality", "hold_mode", "guided"), COPTERS)
def test_copter_takeoff_from_the_ground_then_sigterm_holds(
        tmp_path: Path, personality: str, hold_mode: int, guided: str) -> None:
    """A parked, disarmed copter: ``--takeoff 10`` (ArduCopter: GUIDED, arm, NAV_TAKEOFF;
    PX4: NAV_TAKEOFF, arm — the ``arducopter`` / ``px4`` flavours) climbs (2.5 / 1.5 m/s:
    within 20 s), engages the guided mode on the plan; SIGTERM: exit 0, the copter in its
    hold mode (LOITER / AUTO.LOITER)."""
    swarm = f"ct{os.getpid()}{personality.replace('-', '')}"
    cfg = mission(tmp_path, swarm=swarm, output="velocity", airframe="copter")
    port, zport = tcp_port(), tcp_port()
    ep = f"tcp/127.0.0.1:{zport}"
    log = tmp_path / "agent.log"
    with sim_process(["--vehicles", "1", "--mavlink", f"tcpin:127.0.0.1:{port}",
                      "--personality", personality, "--airframe", "copter"]), \
            SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus, \
            agent_process(["--id", "0", "--mavlink", f"tcp:127.0.0.1:{port}", "--config",
                           str(cfg), "--zenoh-connect", ep, "--takeoff", "10"], log) as proc:
        obs = SpeedObserver(port)
        try:
            bus.listen_events()
            bus.listen_all_vehicles()
            bus.publish_plan(straight_plan(1, 30.0, 10.0))
            seen: list[wire.Event] = []
            assert wait_events(bus, {"takeoff_done"}, 20.0, seen) is not None, \
                log.read_text()[-2000:]
            assert wait_events(bus, {"engaged"}, 10.0, seen) is not None, log.read_text()[-2000:]
            st = bus.inbox.wait(bus.keys.state(0), lambda s: s.mode == guided, timeout=5.0)
            assert st is not None and st.armed and st.position_enu_m[2] >= 8.0, st
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=15) == 0, log.read_text()[-2000:]
            obs.poll(2.5)
            assert obs.custom_mode == hold_mode, f"vehicle left in mode {obs.custom_mode}"
        finally:
            obs.close()
