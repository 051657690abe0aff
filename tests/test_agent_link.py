"""The agent's MAVLink link owner (agent/autopilot/link.py) over a real UDP socket: telemetry
into ENU with pymap3d, COMMAND_ACK matching, SET_MESSAGE_INTERVAL's param3, and a storm of
10^5 fuzzed frames that must change nothing."""

from __future__ import annotations

import math
import random
import socket
import time

import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.autopilot.flavours import ArduCopter, ArduPlane, FlavourError, Px4, flavour_for
from agent.autopilot.link import Link, SampleClock
from agent.config import Home
from tests.sim_fixtures import free_port_block

HOME = Home(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)


class Autopilot:
    """A fake autopilot on UDP: packs frames as system ``sysid``, sends them to the link."""

    def __init__(self, port: int, sysid: int = 1) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)
        self.dest = ("127.0.0.1", port)
        self.mav = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)

    def frame(self, msg: mav.MAVLink_message, sysid: int | None = None) -> bytes:
        if sysid is not None:
            packer = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
            return bytes(msg.pack(packer))
        return bytes(msg.pack(self.mav))

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.dest)

    def recv(self) -> list[mav.MAVLink_message]:
        data, _ = self.sock.recvfrom(65535)
        parser = mav.MAVLink(None)
        return [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]

    def close(self) -> None:
        self.sock.close()


def heartbeat(custom_mode: int = 15) -> mav.MAVLink_message:
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                         mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                         | mav.MAV_MODE_FLAG_SAFETY_ARMED, custom_mode,
                                         mav.MAV_STATE_ACTIVE, 3)


def position(e: float, n: float, u: float, v_enu: tuple[float, float, float] = (0, 0, 0)
             ) -> mav.MAVLink_message:
    lat, lon, alt = pymap3d.enu2geodetic(e, n, u, HOME.lat_deg, HOME.lon_deg, HOME.alt_m)
    return mav.MAVLink_global_position_int_message(
        1000, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1e3)),
        int(round(u * 1e3)), int(round(v_enu[1] * 100)), int(round(v_enu[0] * 100)),
        int(round(-v_enu[2] * 100)), 9000)


@pytest.fixture
def pair() -> tuple[Link, Autopilot]:
    port = free_port_block(1)
    link = Link(f"udpin:127.0.0.1:{port}", target_system=1, home=HOME)
    ap = Autopilot(port)
    yield link, ap
    ap.close()
    link.close()


def pump(link: Link, seconds: float = 0.3) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.poll()
        time.sleep(0.01)


def test_telemetry_in_enu_and_heartbeat(pair: tuple[Link, Autopilot]) -> None:
    link, ap = pair
    ap.send(ap.frame(heartbeat(15)) + ap.frame(position(100.0, 200.0, 50.0, (3.0, -4.0, 1.0))))
    pump(link)
    te = link.telemetry
    np.testing.assert_allclose(te.position_enu_m, [100.0, 200.0, 50.0], atol=0.02)  # 1e-7 deg
    np.testing.assert_allclose(te.velocity_enu_m_s, [3.0, -4.0, 1.0], atol=1e-9)
    assert te.relative_alt_m == pytest.approx(50.0)
    assert te.custom_mode == 15 and te.armed and te.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert isinstance(flavour_for(te.autopilot, te.mav_type), ArduPlane)
    # the agent's own heartbeat: an onboard controller, as the vehicle's system, comp 191
    link.heartbeat()
    got = ap.recv()
    hb = [m for m in got if m.get_type() == "HEARTBEAT"][0]
    assert hb.type == mav.MAV_TYPE_ONBOARD_CONTROLLER and hb.autopilot == mav.MAV_AUTOPILOT_INVALID
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 191
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 from the first frame


def test_command_ack_matching_and_message_interval_param3(pair: tuple[Link, Autopilot]) -> None:
    link, ap = pair
    ap.send(ap.frame(heartbeat()))
    pump(link, 0.2)
    pend = link.set_message_interval(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 25.0, timeout_s=1.0)
    sent = [m for m in ap.recv() if m.get_type() == "COMMAND_LONG"][0]
    assert sent.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL
    assert sent.param2 == pytest.approx(40000.0)
    assert sent.param3 == 0.0 and not any(math.isnan(p) for p in (
        sent.param3, sent.param4, sent.param5, sent.param6, sent.param7))  # never NaN
    # an ACK of another command, one from another system: not ours
    ap.send(ap.frame(mav.MAVLink_command_ack_message(mav.MAV_CMD_DO_SET_MODE, 0, 0, 0, 1, 191)))
    ap.send(ap.frame(mav.MAVLink_command_ack_message(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 0,
                                                     1, 191), sysid=7))
    pump(link, 0.2)
    assert pend.result is None
    ap.send(ap.frame(mav.MAVLink_command_ack_message(mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                     mav.MAV_RESULT_IN_PROGRESS, 0, 0, 1, 191)))
    pump(link, 0.2)
    assert pend.result is None  # in progress: keep waiting for the verdict
    ap.send(ap.frame(mav.MAVLink_command_ack_message(mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                     mav.MAV_RESULT_DENIED, 0, 0, 1, 191)))
    pump(link, 0.2)
    assert pend.result == mav.MAV_RESULT_DENIED and not pend.accepted
    assert pend.describe() == "SET_MESSAGE_INTERVAL 33: DENIED"
    late = link.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), label="arm",
                             timeout_s=0.1)
    time.sleep(0.15)
    assert late.expired(time.monotonic()) and late.describe() == "arm: no answer"


def test_flavours_from_heartbeat() -> None:
    assert isinstance(flavour_for(mav.MAV_AUTOPILOT_PX4, mav.MAV_TYPE_FIXED_WING), Px4)
    assert isinstance(flavour_for(mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_QUADROTOR),
                      ArduCopter)
    with pytest.raises(FlavourError):
        flavour_for(mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_GROUND_ROVER)
    with pytest.raises(FlavourError):
        flavour_for(mav.MAV_AUTOPILOT_GENERIC, mav.MAV_TYPE_FIXED_WING)
    px4 = Px4()
    assert px4.modes["OFFBOARD"] == 6 << 16 and px4.modes["AUTO.LOITER"] == (4 << 16) | (3 << 24)
    assert not ArduPlane.guided_times_out and ArduPlane.safe_mode == "LOITER"


def test_arduplane_takeoff_waits_for_the_tkoff_alt_echo(pair: tuple[Link, Autopilot]) -> None:
    """A lost PARAM_SET must not become a takeoff to ArduPlane's default TKOFF_ALT: the
    flavour re-sends it until the PARAM_VALUE echo shows the height, and only then sets
    TAKEOFF (then arms)."""
    link, ap = pair
    ap.send(ap.frame(heartbeat(12)))  # LOITER, the sender's address known to the link
    pump(link, 0.2)
    plane = ArduPlane()

    def step() -> tuple[object, list[mav.MAVLink_message]]:
        out = plane.takeoff_step(link, link.telemetry, altitude_m=80.4, home_alt_amsl_m=0.0,
                                 timeout_s=1.0)
        return out, [m for m in ap.recv() if m.get_type() in ("PARAM_SET", "COMMAND_LONG")]

    for _ in range(2):  # no echo (the frame was lost): the same PARAM_SET again, nothing else
        out, sent = step()
        assert out is None and [m.get_type() for m in sent] == ["PARAM_SET"]
        assert sent[0].param_id == "TKOFF_ALT" and sent[0].param_value == 80.0
        assert sent[0].param_type == mav.MAV_PARAM_TYPE_INT16
    ap.send(ap.frame(mav.MAVLink_param_value_message(b"TKOFF_ALT", 80.0,
                                                     mav.MAV_PARAM_TYPE_INT16, 900, 5)))
    pump(link, 0.2)
    out, sent = step()
    assert out is not None and [m.get_type() for m in sent] == ["COMMAND_LONG"]
    assert sent[0].command == mav.MAV_CMD_DO_SET_MODE and sent[0].param2 == 13.0  # TAKEOFF


def test_fuzzed_frames_change_nothing(pair: tuple[Link, Autopilot]) -> None:
    """10^5 frames: noise, truncated and bit-flipped valid frames (bad CRC), valid
    frames from other systems, and valid frames of the vehicle that carry nothing usable
    (no-fix or out-of-range positions, GCS heartbeats, NaN PARAM_VALUE, stray ACKs,
    ignored types with NaN). The link raises nothing and its state stays bit-identical."""
    link, ap = pair
    link.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 * 1024 * 1024)
    ap.send(ap.frame(heartbeat(15)) + ap.frame(position(10.0, 20.0, 100.0, (20.0, 1.0, 0.0))))
    pump(link)
    te = link.telemetry

    def snapshot() -> tuple[object, ...]:
        return (te.position_enu_m.tobytes(), te.velocity_enu_m_s.tobytes(),
                te.acceleration_enu_m_s2.tobytes(), te.relative_alt_m, te.custom_mode,
                te.base_mode, te.autopilot, te.mav_type, te.airspeed_m_s,
                te.groundspeed_m_s, te.position_t, te.position_sample_t, te.heartbeat_t,
                dict(link.params))

    before = snapshot()
    rng = random.Random(7)
    nan = math.nan
    valid = [ap.frame(m) for m in (heartbeat(12), position(500.0, 500.0, 300.0),
                                   mav.MAVLink_vfr_hud_message(30.0, 30.0, 90, 50, 300.0, 1.0),
                                   mav.MAVLink_param_value_message(b"FW_AIRSPD_TRIM", 15.0, 9,
                                                                   100, 3))]
    harmless = [
        mav.MAVLink_global_position_int_message(1, 0, 0, 0, 0, 0, 0, 0, 0),  # no fix
        mav.MAVLink_global_position_int_message(1, 2_000_000_000, 0, 0, 0, 0, 0, 0, 0),
        mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 3, 0, 3),
        mav.MAVLink_param_value_message(b"FW_AIRSPD_TRIM", nan, 9, 100, 3),
        mav.MAVLink_command_ack_message(mav.MAV_CMD_DO_SET_MODE, 0, 0, 0, 1, 191),
        mav.MAVLink_attitude_message(1, nan, nan, nan, nan, nan, nan),
        mav.MAVLink_vfr_hud_message(nan, nan, 0, 0, nan, nan),
        mav.MAVLink_local_position_ned_message(1, nan, nan, nan, 0, 0, 0),
    ]
    harmless_frames = [ap.frame(m) for m in harmless]

    def parses(data: bytes) -> bool:
        p = mav.MAVLink(None)
        p.robust_parsing = True
        return any(m.get_type() != "BAD_DATA" for m in p.parse_buffer(data) or [])

    # A truncated frame is completed by zeros to its length (as a frame cut short and
    # padded), so it can never be completed into a valid frame by whatever follows; the
    # cut points whose zero padding happens to make a valid frame are left out.
    cuts = [[k for k in range(1, len(f)) if not parses(f[:k] + bytes(len(f) - k))]
            for f in valid]
    no_magic = [b for b in range(256) if b not in (0xFD, 0xFE)]
    sent = intact = 0
    frames_before = link.frames_in
    while sent < 100_000:
        chunk = bytearray()
        for _ in range(50):
            kind = rng.random()
            if kind < 0.3:  # noise without MAVLink start bytes: it cannot begin a frame
                chunk += bytes(rng.choice(no_magic) for _ in range(rng.randrange(1, 60)))
            elif kind < 0.55:
                f = bytearray(rng.choice(valid))
                i = rng.randrange(1, len(f))
                f[i] ^= 1 << rng.randrange(8)
                chunk += f
            elif kind < 0.7:
                j = rng.randrange(len(valid))
                k = rng.choice(cuts[j])
                chunk += valid[j][:k] + bytes(len(valid[j]) - k)
            elif kind < 0.85:
                m = rng.choice((heartbeat(11), position(9e3, 9e3, 9e3)))
                chunk += ap.frame(m, sysid=rng.choice((2, 3, 200, 255)))
                intact += 1
            else:
                chunk += rng.choice(harmless_frames)
                intact += 1
            sent += 1
        ap.send(bytes(chunk))
        link.poll()
    pump(link, 0.5)
    # the storm was read (valid frames decoded: at most a few lost where a flipped length
    # byte swallowed a neighbour), and changed nothing
    assert link.frames_in - frames_before >= 0.9 * intact
    assert snapshot() == before
    assert te.local_ned_m is None
    # and the link still works
    ap.send(ap.frame(position(11.0, 20.0, 100.0)))
    pump(link)
    assert te.position_enu_m[0] == pytest.approx(11.0, abs=0.02)


def test_sample_clock_takes_the_read_delay_out_and_only_that() -> None:
    """Positions stamped every 20 ms by the autopilot, read 0-15 ms late by a loop that
    polls at its own pace: each is valid at its stamp on the link's clock (5 s transport
    offset), not when read. A permanent rise of the latency is absorbed within the window;
    a delivery far later than any read delay is corrected by at most the clamp; a stamp
    that does not advance and a clock that runs fast leave the arrival time."""
    sc = SampleClock(window_s=2.0, max_correction_s=0.25)
    late = [0.0, 0.015, 0.003, 0.012, 0.007, 0.0149]
    for k in range(60):
        boot = 1.0 + 0.02 * k
        assert sc.sample_time(boot, boot + 5.0 + late[k % len(late)]) == \
            pytest.approx(boot + 5.0, abs=1e-9)
    # the transport gets 0.1 s slower for good: corrected as read delay for at most 2 s
    first = None
    for k in range(60, 260):
        boot = 1.0 + 0.02 * k
        got = sc.sample_time(boot, boot + 5.1)
        first = got if first is None else first
    assert first == pytest.approx(1.0 + 0.02 * 60 + 5.0, abs=1e-9)
    assert got == pytest.approx(boot + 5.1, abs=1e-9)
    # one frame stuck 0.6 s: corrected by the clamp only
    assert sc.sample_time(boot + 0.02, boot + 0.02 + 5.7) == \
        pytest.approx(boot + 0.02 + 5.7 - 0.25, abs=1e-9)
    # the stamp does not advance (a repeat, a reboot): valid when read
    assert sc.sample_time(boot + 0.02, boot + 5.9) == pytest.approx(boot + 5.9)
    assert sc.sample_time(0.5, boot + 6.0) == pytest.approx(boot + 6.0)
    # a simulator at speed-up 5: every sample the fastest so far, valid when read
    sc = SampleClock()
    for k in range(50):
        assert sc.sample_time(5 * 0.02 * k, 100.0 + 0.02 * k + (0.01 if k % 2 else 0.0)) \
            == pytest.approx(100.0 + 0.02 * k + (0.01 if k % 2 else 0.0))


def test_position_read_late_is_carried_on_from_its_stamp() -> None:
    """Over a real socket: two positions 20 ms apart by the autopilot's clock, the second
    read 150 ms after it was sent (the agent's loop starved): it is valid 20 ms after the
    first on the link's clock, while its arrival still counts for staleness; the
    acceleration is the velocity change over those 20 ms."""
    port = free_port_block(1)
    now = [10.0]
    link = Link(f"udpin:127.0.0.1:{port}", target_system=1, home=HOME, clock=lambda: now[0])
    ap = Autopilot(port)
    try:
        def at(boot_ms: int, e: float, v_e: float) -> mav.MAVLink_message:
            msg = position(e, 0.0, 50.0, (v_e, 0.0, 0.0))
            msg.time_boot_ms = boot_ms
            return msg

        ap.send(ap.frame(heartbeat(15)) + ap.frame(at(1000, 0.0, 100.0)))
        pump(link)
        ap.send(ap.frame(at(1020, 2.0, 100.2)))
        now[0] = 10.17
        pump(link)
        te = link.telemetry
        assert te.position_t == pytest.approx(10.17)
        assert te.position_sample_t == pytest.approx(10.02, abs=1e-9)
        # the low-pass (k = 0.02 / 0.2) of 0.2 m/s over 0.02 s: 10 m/s^2 -> 1 m/s^2
        assert te.acceleration_enu_m_s2[0] == pytest.approx(1.0, rel=0.01)
    finally:
        ap.close()
        link.close()
