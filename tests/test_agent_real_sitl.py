"""``swarm-agent run`` against a user's real SITL (marker ``real_sitl``: deselected by default;
run with ``-m real_sitl`` and ``SWARMLINK_ARDUPILOT_SITL`` / ``SWARMLINK_PX4_SITL`` /
``SWARMLINK_ARDUCOPTER_SITL`` naming the binaries, see README "Conformance suite and real
SITL"). The SITL is started by the conformance harness (:class:`tests.conformance.Target`,
real time); the agent takes off (``--takeoff``), engages its guided mode on a plan published
over Zenoh, must turn onto the plan's course and altitude, and leaves the vehicle loitering
on SIGINT.

Endpoints as on a real vehicle: ArduPlane / ArduCopter (``--model +``) SITL's SERIAL1 (TCP
5762 + 10 K) while the harness keeps SERIAL0 (5760 + 10 K; the simulation waits for it);
PX4 SITL's onboard link (UDP 14540 + N, which the harness hands over to the agent once the
SITL is up).
"""

from __future__ import annotations

import math
import os
import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from agent import wire
from agent.bus import BusConfig, SwarmBus
from agent.formation import offsets_jet
from tests.conformance import ARDUPILOT, Target
from tests.test_agent_sim import agent_process, mission, straight_plan, tcp_port, wait_events

CASES = [
    pytest.param("ardupilot", "ardupilot-plane", "arduplane-sitl", 50.0,
                 marks=pytest.mark.real_sitl, id="arduplane"),
    pytest.param("px4", "px4-plane", "px4-sih-plane", 30.0,
                 marks=pytest.mark.real_sitl, id="px4"),
    pytest.param("arducopter", "velocity", "copter", 20.0,
                 marks=pytest.mark.real_sitl, id="arducopter"),
]


def agent_url(t: Target) -> str:
    """Start ``t`` and wait until it is armable; the MAVLink URL its agent connects to."""
    t.start()
    t.wait_armable(timeout_s=120.0)
    if t.autopilot in ARDUPILOT:
        return f"tcp:127.0.0.1:{t.client.sock.getpeername()[1] + 2}"  # SERIAL1
    port = t.client.port  # 14540 + N: hand the onboard link to the agent
    t.auto_heartbeat = False
    t.client.close()
    return f"udpin:127.0.0.1:{port}"


@pytest.mark.slow
@pytest.mark.parametrize(("autopilot", "output", "airframe", "takeoff_m"), CASES)
def test_agent_flies_a_plan_on_real_sitl(tmp_path: Path, autopilot: str, output: str,
                                         airframe: str, takeoff_m: float) -> None:
    t = Target(autopilot, kind="real", speedup=1.0)
    try:
        url = agent_url(t)
        swarm = f"real{os.getpid()}{autopilot}"
        cfg = mission(tmp_path, swarm=swarm, output=output, airframe=airframe,
                      leader_sysid=t.sysid, follower_sysid=250)
        ep = f"tcp/127.0.0.1:{tcp_port()}"
        log = tmp_path / "agent.log"
        alt = takeoff_m + 30.0
        with SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus, \
                agent_process(["--id", "0", "--mavlink", url, "--config", str(cfg),
                               "--zenoh-connect", ep, "--takeoff", f"{takeoff_m:g}"],
                              log) as proc:
            bus.listen_events()
            bus.listen_all_vehicles()
            bus.publish_plan(straight_plan(1, 300.0, alt))
            seen: list[wire.Event] = []
            assert wait_events(bus, {"engaged"}, 180.0, seen) is not None, \
                log.read_text()[-3000:]
            # real autopilots settle more slowly than the simulator (ArduPlane's last 10 deg
            # of a heading change, TECS): 10 deg, 20 m, 5 m for 5 s, within 150 s
            end = time.monotonic() + 150.0
            good_since: float | None = None
            st = None
            while time.monotonic() < end:
                if autopilot in ARDUPILOT:
                    t.poll(0.2)
                else:
                    time.sleep(0.2)
                st = bus.inbox.latest(bus.keys.state(0))
                if st is None:
                    continue
                ok = (abs(math.degrees(st.chi_rad) - 90.0) < 10.0
                      and abs(st.position_enu_m[0] - 300.0) < 20.0
                      and abs(st.position_enu_m[2] - alt) < 5.0)
                good_since = (good_since or time.monotonic()) if ok else None
                if good_since is not None and time.monotonic() - good_since >= 5.0:
                    break
            else:
                pytest.fail(f"not on the plan's track: {st}; {log.read_text()[-2000:]}")
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=20) == 0, log.read_text()[-2000:]
            assert "left in" in log.read_text()
    finally:
        t.close()


def slot_error_m(rho: wire.LeaderReference, state: wire.VehicleState,
                 slot: tuple[float, float, float]) -> float:
    """Distance of the follower from its slot r_L + d R s about the leader's reference, the
    reference predicted to the state's time at its own velocity (rho and state are sampled
    at different instants)."""
    ref = rho.to_array()
    lead = np.asarray(rho.position_enu_m) + np.asarray(rho.velocity_enu_m_s) * (
        state.time_s - rho.time_s)
    offset = offsets_jet(ref, np.asarray([slot], dtype=float)).delta[0]
    return float(np.linalg.norm(np.asarray(state.position_enu_m) - lead - offset))


@pytest.mark.slow
@pytest.mark.parametrize(("autopilot", "output", "airframe", "takeoff_m"), CASES)
def test_leader_and_follower_agents_fly_a_pair_on_real_sitl(
        tmp_path: Path, autopilot: str, output: str, airframe: str, takeoff_m: float) -> None:
    """Two SITL instances (ArduPlane: -I K with ``--sysid`` 1 and 2 on TCP 5760 + 10 K;
    PX4: instances N and N + 1, system ids N + 1 and N + 2), two agents from the ground:
    the leader on a straight plan, the follower in its wedge slot. Slot held within d_FR / 2
    for 10 s in a row within 240 s of both engaging (looser than the simulator's d_FR / 4:
    both vehicles take off from the same home and the follower has to fall back into its
    slot on the real autopilot's slower speed loop), then SIGINT leaves both loitering."""
    lead = Target(autopilot, kind="real", speedup=1.0, sysid=1)
    follow = Target(autopilot, kind="real", speedup=1.0, sysid=2)
    try:
        urls = (agent_url(lead), agent_url(follow))
        assert lead.sysid != follow.sysid, (lead.sysid, follow.sysid)

        def keep_alive(seconds: float) -> None:
            """ArduPilot SITL waits for its SERIAL0 client: keep reading it (PX4's link is
            the agent's: just wait)."""
            if autopilot in ARDUPILOT:
                lead.poll(seconds / 2)
                follow.poll(seconds / 2)
            else:
                time.sleep(seconds)

        fly_pair(tmp_path, urls=urls, sysids=(lead.sysid, follow.sysid), output=output,
                 airframe=airframe, takeoff_m=takeoff_m, keep_alive=keep_alive,
                 swarm=f"realpair{os.getpid()}{autopilot}")
    finally:
        follow.close()
        lead.close()


def fly_pair(tmp_path: Path, *, urls: tuple[str, str], sysids: tuple[int, int], output: str,
             airframe: str, takeoff_m: float, keep_alive: Callable[[float], None],
             swarm: str, within_s: float = 240.0) -> float:
    """Leader and follower agents from the ground on the vehicles at ``urls``; returns the
    seconds from both engaging to the slot held (fails the test otherwise)."""
    cfg = mission(tmp_path, swarm=swarm, output=output, airframe=airframe,
                  leader_sysid=sysids[0], follower_sysid=sysids[1])
    ep = f"tcp/127.0.0.1:{tcp_port()}"
    alt = takeoff_m + 30.0
    logs = [tmp_path / "leader.log", tmp_path / "follower.log"]
    common = ["--config", str(cfg), "--zenoh-connect", ep, "--takeoff", f"{takeoff_m:g}"]
    with SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus, \
            agent_process(["--id", "0", "--mavlink", urls[0], *common], logs[0]) as p0, \
            agent_process(["--id", "1", "--mavlink", urls[1], *common], logs[1]) as p1:
        bus.listen_events()
        bus.listen_all_vehicles()
        bus.listen_mission()
        bus.publish_plan(straight_plan(1, 300.0, alt))
        engaged: set[int] = set()
        end = time.monotonic() + within_s
        while time.monotonic() < end and len(engaged) < 2:
            engaged |= {e.vehicle_id for e in bus.inbox.take_events()
                        if e.kind == "engaged" and e.vehicle_id is not None}
            keep_alive(0.2)
        assert engaged == {0, 1}, [p.read_text()[-2000:] for p in logs]
        formation = bus.inbox.latest(bus.keys.formation)
        assert formation is not None
        slot = formation.slots[0]
        t_engaged = time.monotonic()
        end = t_engaged + within_s
        window: list[float] = []
        while time.monotonic() < end:
            errs = []
            t_end = time.monotonic() + 1.0
            while time.monotonic() < t_end:
                keep_alive(0.1)
                rho = bus.inbox.latest(bus.keys.rho(0))
                st = bus.inbox.latest(bus.keys.state(1))
                if rho is not None and st is not None and time.time() - st.time_s < 0.5:
                    errs.append(slot_error_m(rho, st, slot) / rho.spacing_m)
            window = (window + [max(errs) if errs else math.inf])[-10:]
            if len(window) == 10 and max(window) < 0.5:
                break
        else:
            pytest.fail(f"slot not held (error / d_FR per second: {window}); "
                        f"{logs[1].read_text()[-2000:]}")
        held_s = time.monotonic() - t_engaged
        for p in (p0, p1):
            p.send_signal(signal.SIGINT)
        assert p0.wait(timeout=20) == 0 and p1.wait(timeout=20) == 0, \
            [p.read_text()[-2000:] for p in logs]
        assert all("left in" in p.read_text() for p in logs)
    return held_s
