"""The runtime's ``engage`` phase against a scripted ArduPlane (agent/runtime.py).

ArduPlane answers DO_SET_MODE GUIDED with ACCEPTED once it is in GUIDED, but the HEARTBEAT
that shows the mode comes at 1 Hz, up to a second later; until its first GUIDED_CHANGE_*
command GUIDED flies its entry loiter (a full-bank turn about the entry point). So the
agent must stream from the ACCEPTED answer on, not from the HEARTBEAT: here the scripted
autopilot keeps reporting CRUISE after accepting, and the agent's GUIDED_CHANGE_HEADING must
come within a few control periods of the ACK; before the ACK (or after a refusal) nothing
is streamed; the HEARTBEAT showing GUIDED then completes the engage (phase ``fly``).
Fake clock, real UDP link, the bus's real inbox.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent import wire
from agent.autopilot.link import Link
from agent.bench import bench_mission
from agent.config import parse_config
from agent.formation import make_reference, shape_offsets
from agent.runtime import RunOptions, Runtime
from tests.sim_fixtures import free_port_block
from tests.test_agent_link import Autopilot, heartbeat, position
from tests.test_agent_runtime import InboxBus

CRUISE, GUIDED = 7, 15
"""ArduPlane custom modes."""
GUIDED_CMDS = {int(mav.MAV_CMD_GUIDED_CHANGE_HEADING), int(mav.MAV_CMD_GUIDED_CHANGE_SPEED),
               int(mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE)}


class PlaneBench:
    """Follower 1 (``ardupilot-plane`` output, ``paper-100``, paper mode, 50 Hz loop) on a
    fake clock; a scripted ArduPlane in CRUISE on its slot, eastward at 100 m/s."""

    D = 50.0
    V = np.array([100.0, 0.0, 0.0])

    def __init__(self) -> None:
        m = bench_mission("engage")
        for v in m["vehicles"]:  # type: ignore[attr-defined]
            v["output"], v["airframe"] = "ardupilot-plane", "paper-100"
        m["formation"] = {"shape": "diamond"}
        # the companion-loss failsafe's parameters (setup's last step) are
        # tests/test_agent_sim.py's: this scripted autopilot answers no PARAM_* message
        m["timeouts"] = {"companion_loss_s": 0.0}
        self.cfg = parse_config(m)
        self.t = [1.7e9]
        port = free_port_block(1)
        clock = self.now
        self.link = Link(f"udpin:127.0.0.1:{port}", target_system=2, home=self.cfg.home,
                         clock=clock)
        self.ap = Autopilot(port, sysid=2)
        self.ap.sock.setblocking(False)
        self.bus = InboxBus("engage")
        self.rt = Runtime(self.cfg, RunOptions(vehicle_id=1), self.link,
                          self.bus, clock=clock)  # type: ignore[arg-type]
        self.slot = np.array(shape_offsets("diamond", 4)[0])
        self.mode = CRUISE
        self.seq = 0
        self.set_mode_seen: list[float] = []
        """Fake times the DO_SET_MODE GUIDED commands arrived at."""
        self.guided_cmds: list[tuple[float, int]] = []
        """(fake time, command) of every GUIDED_CHANGE_* received."""

    def now(self) -> float:
        return self.t[0]

    def lead(self) -> np.ndarray:
        return np.array([0.0, 0.0, 150.0]) + self.V * (self.t[0] - 1.7e9)

    def step(self, dt: float, *, answer: int | None = None) -> None:
        """Advance the clock; the autopilot reports (HEARTBEAT in its current mode, the
        position on the slot), the leader's rho arrives, the runtime steps; what the agent
        sent is read (a DO_SET_MODE GUIDED answered with ``answer`` when given)."""
        self.t[0] += dt
        r = self.lead() + self.D * self.slot
        ref = make_reference(self.lead(), self.V, np.zeros(3), np.zeros(3), (self.D, 0.0, 0.0))
        msg = wire.LeaderReference.from_array(ref, vehicle_id=0, source="leader",
                                              time_s=self.t[0], seq=self.seq, plan_id=1)
        self.seq += 1
        assert self.bus.inbox.offer(self.bus.keys.rho(0), msg, b"")
        self.ap.send(self.ap.frame(heartbeat(self.mode))
                     + self.ap.frame(position(*r, (100.0, 0.0, 0.0))))
        frames = self.link.frames_in
        end = time.monotonic() + 1.0
        while self.link.frames_in == frames and time.monotonic() < end:
            self.link.poll()
        self.rt.step()
        time.sleep(0.002)
        while True:
            try:
                data, _ = self.ap.sock.recvfrom(65535)
            except BlockingIOError:
                break
            for m in mav.MAVLink(None).parse_buffer(data) or []:
                kind = m.get_type()
                if kind == "COMMAND_LONG" and m.command == mav.MAV_CMD_DO_SET_MODE \
                        and int(m.param2) == GUIDED:
                    self.set_mode_seen.append(self.t[0])
                    if answer is not None:
                        # addressed back to the sender, as ArduPilot does (the agent
                        # talks as its vehicle's system id)
                        ack = mav.MAVLink_command_ack_message(m.command, answer, 0, 0,
                                                              m.get_srcSystem(),
                                                              m.get_srcComponent())
                        self.ap.send(self.ap.frame(ack))
                elif kind == "COMMAND_INT" and m.command in GUIDED_CMDS:
                    self.guided_cmds.append((self.t[0], int(m.command)))

    def close(self) -> None:
        self.ap.close()
        self.link.close()


@pytest.fixture
def plane() -> Iterator[PlaneBench]:
    pb = PlaneBench()
    yield pb
    pb.close()


def _until_set_mode(pb: PlaneBench, answer: int) -> None:
    for _ in range(200):
        pb.step(0.02, answer=answer)
        if pb.set_mode_seen:
            return
    raise AssertionError(f"no DO_SET_MODE GUIDED; phase {pb.rt.phase}, events "
                         f"{[e.text for e in pb.bus.events]}")


def test_streams_from_the_accepted_set_mode_before_the_heartbeat_shows_guided(
        plane: PlaneBench) -> None:
    pb = plane
    _until_set_mode(pb, int(mav.MAV_RESULT_ACCEPTED))
    assert pb.rt.phase == "engage"
    assert pb.guided_cmds == []  # nothing before the mode was asked for
    t_ack = pb.set_mode_seen[0]
    # the HEARTBEAT keeps saying CRUISE (the 1 Hz one not yet sent): the agent streams anyway
    for _ in range(10):
        pb.step(0.02)
    assert pb.rt.phase == "engage"
    heading = [t for t, c in pb.guided_cmds if c == mav.MAV_CMD_GUIDED_CHANGE_HEADING]
    # within 3 control periods of the ACK (the ACK is read on the next step, the setpoint
    # is due at once: a new guided session sends everything)
    assert heading and heading[0] - t_ack <= 3 * 0.02 + 1e-9, (t_ack, pb.guided_cmds)
    # the HEARTBEAT showing GUIDED completes the engage
    pb.mode = GUIDED
    pb.step(0.02)
    assert pb.rt.phase == "fly"
    assert any(e.kind == "engaged" for e in pb.bus.events)


def test_nothing_is_streamed_while_guided_is_refused(plane: PlaneBench) -> None:
    pb = plane
    _until_set_mode(pb, int(mav.MAV_RESULT_FAILED))
    for _ in range(40):  # 0.8 s: before the 1 s retry
        pb.step(0.02)
    assert pb.rt.phase == "engage"
    assert pb.guided_cmds == []
