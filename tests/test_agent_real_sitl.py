"""``swarm-agent run`` against a user's real SITL (marker ``real_sitl``: deselected by default;
run with ``-m real_sitl`` and ``SWARMLINK_ARDUPILOT_SITL`` / ``SWARMLINK_PX4_SITL`` naming the
binaries, see README "Conformance suite and real SITL"). The SITL is started by the
conformance harness (:class:`tests.conformance.Target`, real time); the agent takes off
(``--takeoff``), engages its guided mode on a plan published over Zenoh, must turn onto the
plan's course and altitude, and leaves the vehicle loitering on SIGINT.

Endpoints as on a real vehicle: ArduPlane SITL's SERIAL1 (TCP 5762 + 10 K) while the
harness keeps SERIAL0 (5760 + 10 K; the simulation waits for it); PX4 SITL's onboard link
(UDP 14540 + N, which the harness hands over to the agent once the SITL is up).
"""

from __future__ import annotations

import math
import os
import signal
import time
from pathlib import Path

import pytest

from agent import wire
from agent.bus import BusConfig, SwarmBus
from tests.conformance import Target
from tests.test_agent_sim import agent_process, mission, straight_plan, tcp_port, wait_events

CASES = [
    pytest.param("ardupilot", "ardupilot-plane", "arduplane-sitl", 50.0,
                 marks=pytest.mark.real_sitl, id="arduplane"),
    pytest.param("px4", "px4-plane", "px4-sih-plane", 30.0,
                 marks=pytest.mark.real_sitl, id="px4"),
]


@pytest.mark.slow
@pytest.mark.parametrize(("autopilot", "output", "airframe", "takeoff_m"), CASES)
def test_agent_flies_a_plan_on_real_sitl(tmp_path: Path, autopilot: str, output: str,
                                         airframe: str, takeoff_m: float) -> None:
    t = Target(autopilot, kind="real", speedup=1.0)
    try:
        t.start()
        t.wait_armable(timeout_s=120.0)
        if autopilot == "ardupilot":
            url = f"tcp:127.0.0.1:{t.client.sock.getpeername()[1] + 2}"  # SERIAL1
        else:
            port = t.client.port  # 14540 + N: hand the onboard link to the agent
            t.auto_heartbeat = False
            t.client.close()
            url = f"udpin:127.0.0.1:{port}"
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
                if autopilot == "ardupilot":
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
