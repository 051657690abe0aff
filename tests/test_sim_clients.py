"""Real MAVLink clients against ``swarm-sim`` as a subprocess, over real sockets.

MAVSDK-Python flies the PX4 personality (arm, takeoff, offboard velocity); a pymavlink
client flies the ArduPlane personality with the GUIDED_CHANGE commands; MAVProxy reads
the mode and changes it; five vehicles on five endpoints; failsafes; TCP and udpin.
"""

from __future__ import annotations

import asyncio
import math
import socket
import subprocess
import sys
import time
from collections.abc import Callable

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.scenario import PAPER_TABLE_1
from tests.sim_fixtures import NAN, Client, client_block, free_port_block, sim_process, until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

HOME = (47.397742, 8.545594, 488.0)
PX4_HOLD = (4 << 16) | (3 << 24)
PX4_OFFBOARD = 6 << 16
GUIDED, LOITER, RTL = 15, 12, 11


def _time_of_text(received: list[mav.MAVLink_message], text: str, clock: str) -> int:
    """time_boot_ms of the last ``clock`` message received before the STATUSTEXT."""
    t = -1
    for m in received:
        if m.get_type() == clock:
            t = m.time_boot_ms
        elif m.get_type() == "STATUSTEXT" and text in m.text:
            return t
    raise AssertionError(f"no STATUSTEXT with {text!r}")


def _course_deg(m: mav.MAVLink_message) -> float:
    return math.degrees(math.atan2(m.vy, m.vx)) % 360.0  # from north, clockwise (NED)


# ---------------------------------------------------------------------------- MAVSDK


def test_mavsdk_arms_takes_off_and_offboard_position_is_flown() -> None:
    from mavsdk.asyncio.mavsdk import Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
    from mavsdk.component_type import ComponentType

    port = free_port_block(1)

    async def first(gen):  # type: ignore[no-untyped-def]
        async for item in gen:
            return item

    async def fly() -> None:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await mavsdk.first_autopilot(timeout_s=30.0)  # generous: CI may be busy
            assert system is not None
            tel, action, offboard = TelemetryAsync(system), ActionAsync(system), \
                OffboardAsync(system)
            # parked at home, disarmed, on the ground
            pos = await first(tel.subscribe_position())
            assert pos.latitude_deg == pytest.approx(HOME[0], abs=1e-6)
            assert pos.longitude_deg == pytest.approx(HOME[1], abs=1e-6)
            assert pos.relative_altitude_m == pytest.approx(0.0, abs=0.01)
            assert await first(tel.subscribe_armed()) is False
            await action.set_takeoff_altitude(60.0)  # PARAM_SET MIS_TAKEOFF_ALT
            await action.arm()
            assert await until(tel.subscribe_armed(), bool, 5.0) is True
            await action.takeoff()
            # climbs, then holds (AUTO.LOITER) at 60 m
            await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 30.0)
            pos = await first(tel.subscribe_position())
            assert pos.relative_altitude_m == pytest.approx(60.0, abs=3.0)
            vel = await first(tel.subscribe_velocity_ned())
            assert math.hypot(vel.north_m_s, vel.east_m_s) == pytest.approx(100.0, abs=2.0)

            # offboard: PX4 1.15+ fixed-wing flies position setpoints (straight at the point,
            # at trim airspeed), not velocity-only ones; one setpoint is enough to start
            await offboard.set_position_ned(PositionNedYaw(20_000.0, 0.0, -60.0, 0.0))
            await offboard.start()
            await until(tel.subscribe_flight_mode(),
                             lambda m: m == FlightMode.OFFBOARD, 5.0)
            # turning onto north takes at most pi / chi_rate_max = 5.2 s; FW_AIRSPD_TRIM
            await until(tel.subscribe_velocity_ned(),
                             lambda v: abs(v.north_m_s - 100) < 1 and abs(v.east_m_s) < 1, 10.0)
            pos = await first(tel.subscribe_position())
            assert pos.relative_altitude_m == pytest.approx(60.0, abs=3.0)
            await offboard.stop()  # MAVSDK sends DO_SET_MODE AUTO.LOITER
            await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5.0)

    with sim_process(["--vehicles", "1", "--mavlink", f"udpout:127.0.0.1:{port}"]):
        asyncio.run(fly())


# ----------------------------------------------------------------- pymavlink ArduPlane


def _after_ack(received: list[mav.MAVLink_message], command: int) -> int:
    """time_boot_ms of the last GLOBAL_POSITION_INT received before ``command``'s ACK."""
    t = -1
    for m in received:
        if m.get_type() == "GLOBAL_POSITION_INT":
            t = m.time_boot_ms
        elif m.get_type() == "COMMAND_ACK" and m.command == command:
            return t
    raise AssertionError(f"no ACK of {command}")


def test_pymavlink_flies_arduplane_guided_to_course_speed_altitude() -> None:
    with Client() as gcs, sim_process(["--init", "paper", "--vehicles", "1", "--personality",
                                       "ardupilot-plane", "--speedup", "10",
                                       "--mavlink", f"udpout:127.0.0.1:{gcs.port}"]):
        hb = gcs.wait_for("HEARTBEAT")
        assert (hb.autopilot, hb.type, hb.custom_mode) == (
            mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_FIXED_WING, LOITER)
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        # ArduPlane streams its default groups at ~1 Hz from boot (SRx defaults,
        # AUTOPILOT_FACTS: observed on SITL port 5760); 0.5 s wall = 5 s simulated
        assert [m for m in gcs.poll(0.5) if m.get_type() == "GLOBAL_POSITION_INT"]
        gcs.send(mav.MAVLink_request_data_stream_message(1, 1, 0, 20, 1))
        gcs.wait_for("GLOBAL_POSITION_INT")
        # GUIDED_CHANGE_* outside GUIDED -> FAILED
        assert gcs.command_long(43000, 0, 120, 0) == mav.MAV_RESULT_FAILED
        assert gcs.command_long(176, 1, GUIDED, 0) == mav.MAV_RESULT_ACCEPTED
        gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == GUIDED)
        # the refusals of real ArduPlane
        assert gcs.command_int(43000, 0, p1=0, p2=999) == mav.MAV_RESULT_FAILED
        assert gcs.command_int(43000, 0, p1=2, p2=120) == mav.MAV_RESULT_DENIED
        assert gcs.command_int(43002, 0, p1=0, p2=400, p3=10) == mav.MAV_RESULT_DENIED
        assert gcs.command_int(43002, 0, p1=7, p2=90, p3=10) == mav.MAV_RESULT_DENIED
        assert gcs.command_int(43001, 3, z=0.0) == mav.MAV_RESULT_DENIED
        assert gcs.command_int(43001, 1, z=300.0) == mav.MAV_RESULT_DENIED
        # the commands: speed 120 m/s, course 180 deg (south), 300 m relative
        assert gcs.command_int(43000, 0, p1=0, p2=120, p3=0) == mav.MAV_RESULT_ACCEPTED
        gcs.clear()
        gcs.wait_for("GLOBAL_POSITION_INT")  # a clock reading before the ACK
        assert gcs.command_long(43002, 0, 180, 10) == mav.MAV_RESULT_ACCEPTED  # long form
        t_ack = _after_ack(gcs.received, 43002)
        assert gcs.command_int(43001, 3, p3=0, z=300.0) == mav.MAV_RESULT_ACCEPTED
        # while climbing: VFR_HUD groundspeed is the horizontal v cos(gamma), airspeed v
        hud = gcs.wait_for("VFR_HUD", lambda m: m.climb > 5.0, 10)
        assert hud.groundspeed == pytest.approx(math.sqrt(hud.airspeed ** 2 - hud.climb ** 2),
                                                rel=1e-4)
        assert hud.groundspeed < hud.airspeed - 0.05
        # the course over simulated time, from the ACK of CHANGE_HEADING on
        t_end = t_ack + 60_000
        gcs.wait_for("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms > t_end, 30)
        track = sorted({m.time_boot_ms: m for m in gcs.received
                        if m.get_type() == "GLOBAL_POSITION_INT"
                        and t_ack <= m.time_boot_ms <= t_end}.items())
        assert len(track) > 1000  # 20 Hz for 60 s simulated
        times = [t / 1000 for t, _ in track]
        course = [math.radians(_course_deg(m)) for _, m in track]
        speed = [math.hypot(m.vx, m.vy) / 100 for _, m in track]
        # rate-limited turn: |chi_dot| <= a_lat / v all along (a_lat = 10 m/s^2), over
        # every 0.25 s (5 samples: time_boot_ms is truncated to 1 ms, vx, vy to 1 cm/s).
        # track[0] is the last sample before the ACK: up to one 50 ms period of the loiter
        # circle (0.5 rad/s) lies between it and track[1], so the windows start at track[1].
        for k in range(6, len(track)):
            dchi = abs(math.remainder(course[k] - course[k - 5], 2 * math.pi))
            rate = dchi / (times[k] - times[k - 5])
            limit = 10.0 / min(speed[k - 5:k + 1])
            assert rate <= limit * 1.02 + 1e-3, \
                f"turned at {rate:.4f} rad/s > {limit:.4f} at t = {times[k]:.2f} s"
        turned = abs(math.remainder(course[-1] - course[0], 2 * math.pi))
        reached = next(k for k, c in enumerate(course)
                       if abs(math.remainder(c - math.pi, 2 * math.pi)) < math.radians(1.0))
        # and it does reach the target, no faster than the limit allows
        assert times[reached] - times[0] >= (turned - math.radians(1.0)) / (10.0 / 100.0)
        m = track[-1][1]
        assert _course_deg(m) == pytest.approx(180.0, abs=1.0)
        assert all(abs(math.remainder(c - math.pi, 2 * math.pi)) < math.radians(1.0)
                   for c in course[reached:])  # and holds it
        assert math.hypot(m.vx, m.vy) / 100 == pytest.approx(120.0, abs=0.5)
        assert m.relative_alt / 1000 == pytest.approx(300.0, abs=2.0)
        gcs.clear()
        hud = gcs.wait_for("VFR_HUD")
        assert hud.heading == pytest.approx(180, abs=1)
        assert hud.groundspeed == pytest.approx(hud.airspeed, abs=0.05)  # level again
        # CHANGE_ALTITUDE in the terrain frames (10, 11) is relative, as the setpoints
        for frame, z in ((10, 320.0), (11, 340.0)):
            assert gcs.command_int(43001, frame, p3=0, z=z) == mav.MAV_RESULT_ACCEPTED
        gcs.wait_for("GLOBAL_POSITION_INT", lambda m: abs(m.relative_alt / 1000 - 340) < 1, 30)
        # HEADING_TYPE_DEFAULT (2) ends the override: GUIDED loiters again, turning away
        assert gcs.command_int(43002, 0, p1=2, p2=0) == mav.MAV_RESULT_ACCEPTED
        gcs.clear()
        gcs.wait_for("GLOBAL_POSITION_INT",
                     lambda m: not 170 <= _course_deg(m) <= 190, 10)
        gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == GUIDED)
        # the heading override never times out; a mode change ends it
        assert gcs.command_long(176, 1, LOITER) == mav.MAV_RESULT_ACCEPTED
        gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == LOITER)


def test_arduplane_companion_heartbeat_loss_triggers_rtl() -> None:
    # speedup 1 and a heartbeat every 0.1 s: 1.9 s of wall-clock slack against the 2 s
    # FS_LONG_TIMEOUT before a slow test process would trigger the failsafe by mistake
    with Client() as gcs, sim_process(["--init", "paper", "--vehicles", "1", "--personality",
                                       "ardupilot-plane", "--speedup", "1",
                                       "--mavlink", f"udpout:127.0.0.1:{gcs.port}"]):
        gcs.wait_for("HEARTBEAT")
        # FS_GCS_ENABL defaults to 0 (off) and FS_LONG_ACTN to 0 (GUIDED: continue), as
        # on real ArduPlane: switch the failsafe on with RTL as its action
        assert gcs.param_set("FS_GCS_ENABL", 1.0) == 1.0
        assert gcs.param_set("FS_LONG_ACTN", 1.0) == 1.0
        assert gcs.param_set("FS_LONG_TIMEOUT", 9999.0) == 9999.0  # no range checks
        assert gcs.param_set("FS_LONG_TIMEOUT", 2.0) == 2.0
        assert gcs.command_long(176, 1, GUIDED) == mav.MAV_RESULT_ACCEPTED
        gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == GUIDED)
        gcs.clear()
        gcs.send(mav.MAVLink_request_data_stream_message(1, 1, 12, 20, 1))  # SYSTEM_TIME
        for _ in range(30):  # 3 s, longer than the timeout, of heartbeats at 10 Hz
            gcs.heartbeat()
            gcs.poll(0.1)
        assert all(m.custom_mode == GUIDED for m in gcs.received if m.get_type() == "HEARTBEAT"
                   and m.get_srcSystem() == 1)
        gcs.clear()
        gcs.heartbeat()  # the last one
        last = gcs.wait_for("SYSTEM_TIME").time_boot_ms  # within 0.05 s simulated of it
        hb = gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == RTL, 10)
        t_rtl = _time_of_text(gcs.received, "GCS Failsafe On", "SYSTEM_TIME")
        assert 1_800 <= t_rtl - last <= 2_300  # FS_LONG_TIMEOUT = 2 s
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED


# ------------------------------------------------------------------------- MAVProxy


def test_mavproxy_connects_and_reports_and_changes_the_mode(tmp_path) -> None:  # type: ignore[no-untyped-def]
    port = free_port_block(1)
    mavproxy = [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}",
                f"--state-basedir={tmp_path}", "--default-modules=mode,param,cmdlong"]
    with sim_process(["--init", "paper", "--vehicles", "1", "--personality",
                      "ardupilot-plane", "--mavlink", f"udpout:127.0.0.1:{port}"]):
        proc = subprocess.Popen(mavproxy, cwd=tmp_path, stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True)
        try:
            assert proc.stdin is not None and proc.stdout is not None
            lines: list[str] = []
            deadline = time.monotonic() + 40
            for line in proc.stdout:
                lines.append(line)
                if ("Received" in line and "parameters" in line) or \
                        time.monotonic() > deadline:
                    break
            out = "".join(lines)
            assert "online system 1" in out and "Mode LOITER" in out, out
            proc.stdin.write("mode GUIDED\n")
            proc.stdin.flush()
            for line in proc.stdout:
                lines.append(line)
                if "Mode GUIDED" in line or time.monotonic() > deadline:
                    break
            proc.stdin.write("exit\n")
            proc.stdin.close()
            lines.extend(proc.stdout)  # until MAVProxy has exited
            proc.wait(timeout=10)  # MAVProxy exits with 1 on "exit"; not ours to judge
            out = "".join(lines)
            assert "DO_SET_MODE: ACCEPTED" in out and "Mode GUIDED" in out, out
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


# ------------------------------------------------------------------- five vehicles


def test_five_vehicles_on_five_endpoints_each_client_sees_only_its_vehicle() -> None:
    clients = client_block(5)  # bound before the simulator starts sending there
    try:
        with sim_process(["--init", "paper",
                          "--mavlink", f"udpout:127.0.0.1:{clients[0].port}"]):
            for c in clients:
                c.wait_for("GLOBAL_POSITION_INT")
            for c in clients:
                c.poll(0.3)
            for i, c in enumerate(clients):
                systems = {m.get_srcSystem() for m in c.received}
                assert systems == {i + 1}, f"client {i} saw {systems}"
                first = next(m for m in c.received if m.get_type() == "LOCAL_POSITION_NED")
                (e, n, u), v, g, chi = PAPER_TABLE_1[i]
                dt = first.time_boot_ms / 1000
                # table 1 state, advanced by at most dt of flight
                assert math.hypot(first.y - e, first.x - n) <= v * dt + 1.0
                assert -first.z == pytest.approx(u, abs=v * dt + 1.0)
            # a command for vehicle 3 sent on vehicle 1's endpoint is ignored there
            c0 = clients[0]
            c0.send(mav.MAVLink_command_long_message(3, 1, 400, 0, 0, 21196, *[NAN] * 5))
            assert not [m for m in c0.poll(0.5) if m.get_type() == "COMMAND_ACK"]
            # and commands for each vehicle on its own endpoint are answered
            for i, c in enumerate(clients):
                assert c.command_long(512, 148, target=i + 1) == mav.MAV_RESULT_ACCEPTED
                av = c.wait_for("AUTOPILOT_VERSION")
                assert av.get_srcSystem() == i + 1
    finally:
        for c in clients:
            c.close()


# -------------------------------------------------------------- PX4 offboard rules


def _setpoint_at(c: Client, north: float, east: float, down: float) -> None:
    """A LOCAL_NED position setpoint (type_mask 3576: position only)."""
    c.send(mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 3576, north, east, down, 0, 0, 0, 0, 0, 0, 0, 0))


OFFBOARD_SPEEDUP = 0.5
"""Slow motion, so that the 1 s (simulated) COM_OF_LOSS_T is two seconds of wall clock: a
test process that stalls briefly does not trigger the loss by mistake."""
PX4_POSCTL = 3 << 16


def _stream_to(c: Client, point: tuple[float, float, float], sim_s: float,
               until: Callable[[mav.MAVLink_message], bool] | None = None) -> None:
    """Stream the position setpoint at 40 Hz wall for ``sim_s`` simulated seconds, or
    until a received message satisfies ``until`` (then ``sim_s`` is a timeout)."""
    end = time.monotonic() + sim_s / OFFBOARD_SPEEDUP
    while time.monotonic() < end:
        _setpoint_at(c, *point)
        if until is not None and any(until(m) for m in c.poll(0.025)):
            return
        if until is None:
            c.poll(0.025)
    assert until is None, "condition not reached while streaming"


def test_px4_offboard_one_setpoint_enters_and_the_loss_falls_back_to_position() -> None:
    """PX4 1.16 (offboardCheck.cpp, AUTOPILOT_FACTS): armed in the air with no setpoint,
    OFFBOARD is TEMPORARILY_REJECTED; one setpoint younger than COM_OF_LOSS_T makes it
    available; a position setpoint is flown straight at the point; COM_OF_LOSS_T (1 s)
    after the stream stops, "Failsafe activated" and COM_OBL_RC_ACT 0 = Position
    (POSCTL); the fallback clears itself when setpoints return (OFFBOARD again)."""
    with Client() as gcs, sim_process(["--init", "paper", "--vehicles", "1", "--speedup",
                                       str(OFFBOARD_SPEEDUP),
                                       "--mavlink", f"udpout:127.0.0.1:{gcs.port}"]):
        hb = gcs.wait_for("HEARTBEAT")
        assert hb.autopilot == mav.MAV_AUTOPILOT_PX4 and hb.custom_mode == PX4_HOLD
        here = gcs.wait_for("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > 1_500)
        point = (here.x, here.y + 20_000.0, here.z)  # 20 km east, same altitude
        # no setpoint: refused (1.16 first acks ACCEPTED, then commander's verdict)
        assert gcs.command_acks(176, 129, 6, 0) == [mav.MAV_RESULT_ACCEPTED,
                                                    mav.MAV_RESULT_TEMPORARILY_REJECTED]
        # one is enough
        _setpoint_at(gcs, *point)
        assert gcs.command_acks(176, 129, 6, 0, window_s=0.1)[-1:] == [mav.MAV_RESULT_ACCEPTED]
        # flown straight at the point: course 90 deg within pi / chi_rate_max = 5.2 s
        _stream_to(gcs, point, 10.0, lambda m: m.get_type() == "GLOBAL_POSITION_INT"
                   and abs(_course_deg(m) - 90.0) < 0.5)
        _stream_to(gcs, point, 0.5)
        assert [h.custom_mode for h in gcs.received if h.get_type() == "HEARTBEAT"][-1] \
            == PX4_OFFBOARD
        # stop streaming: after COM_OF_LOSS_T = 1 s (simulated) the fallback, Position
        gcs.clear()
        t_last = gcs.wait_for("GLOBAL_POSITION_INT").time_boot_ms
        gcs.wait_for("HEARTBEAT", lambda h: h.custom_mode == PX4_POSCTL, 10)
        t_lost = _time_of_text(gcs.received, "offboard signal lost", "GLOBAL_POSITION_INT")
        assert 900 <= t_lost - t_last <= 1_300
        # setpoints return: OFFBOARD again by itself
        _stream_to(gcs, point, 5.0, lambda m: m.get_type() == "HEARTBEAT"
                   and m.custom_mode == PX4_OFFBOARD)


# ----------------------------------------------------------------- other endpoints


def test_tcpin_endpoint_serves_a_tcp_client() -> None:
    port = free_port_block(2, socket.SOCK_STREAM)
    with sim_process(["--init", "paper", "--vehicles", "2", "--personality",
                      "ardupilot-plane", "--mavlink", f"tcpin:127.0.0.1:{port}"]):
        for i in range(2):
            deadline = time.monotonic() + 5
            while True:
                try:
                    sock = socket.create_connection(("127.0.0.1", port + i), timeout=1)
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.1)
            with sock:
                out = mav.MAVLink(None, srcSystem=255, srcComponent=190)
                sock.sendall(mav.MAVLink_param_request_read_message(
                    i + 1, 1, b"AIRSPEED_CRUISE", -1).pack(out))
                parser = mav.MAVLink(None)
                got = {}
                deadline = time.monotonic() + 5
                while time.monotonic() < deadline and not ("HEARTBEAT" in got and
                                                           "PARAM_VALUE" in got):
                    for m in parser.parse_buffer(sock.recv(4096)) or []:
                        got[m.get_type()] = m
                assert got["HEARTBEAT"].get_srcSystem() == i + 1
                assert got["HEARTBEAT"].custom_mode == LOITER
                assert got["PARAM_VALUE"].param_value == 100.0


def test_udpin_endpoint_answers_the_last_sender() -> None:
    port = free_port_block(1)
    with sim_process(["--vehicles", "1", "--mavlink", f"udpin:127.0.0.1:{port}"]), \
            Client(remote=("127.0.0.1", port)) as gcs:
        time.sleep(0.3)
        assert not gcs.poll(0.3), "udpin must not send before a client has spoken"
        gcs.heartbeat()
        hb = gcs.wait_for("HEARTBEAT")
        assert hb.get_srcSystem() == 1 and not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        ext = gcs.wait_for("EXTENDED_SYS_STATE")
        assert ext.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
        assert gcs.command_long(400, 1) == mav.MAV_RESULT_ACCEPTED
        gcs.wait_for("HEARTBEAT", lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)


def test_udpin_garbage_from_another_socket_does_not_take_the_link() -> None:
    port = free_port_block(1)
    with sim_process(["--init", "paper", "--vehicles", "1", "--mavlink",
                      f"udpin:127.0.0.1:{port}"]), \
            Client(remote=("127.0.0.1", port)) as a, Client(remote=("127.0.0.1", port)) as b:
        a.heartbeat()
        a.wait_for("GLOBAL_POSITION_INT")
        # B sends garbage, a frame with a wrong CRC, a truncated frame, an unknown message
        # id and a valid frame for another system id: none of them is a client speaking
        # to this vehicle, so the link stays with A
        other = mav.MAVLink(None, srcSystem=254, srcComponent=190)
        good = bytes(mav.MAVLink_command_long_message(1, 1, 400, 0, 0, 0, *[NAN] * 5)
                     .pack(other))
        wrong_crc = bytearray(good)
        wrong_crc[-1] ^= 0xFF
        unknown = bytearray(bytes(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
                                  .pack(other)))
        unknown[7:10] = b"\x55\x55\x00"  # msgid 21845: not in the dialect, CRC uncheckable
        for_other = bytes(mav.MAVLink_command_long_message(7, 1, 400, 0, 0, 0, *[NAN] * 5)
                          .pack(other))
        for junk in (b"\x00garbage" * 20, bytes(wrong_crc), good[:12], bytes(unknown),
                     for_other, b"\xfd" + bytes(range(40))):
            for _ in range(20):
                b.send_raw(junk)
                time.sleep(0.005)
        a.clear()
        got = a.poll(1.0)  # 1 s of telemetry after the garbage: all of it still to A
        assert [m for m in got if m.get_type() == "GLOBAL_POSITION_INT"]
        assert not b.poll(0.3), "a socket that sent only garbage got the telemetry"
        # the wrong-CRC disarm command changed nothing
        hb = a.wait_for("HEARTBEAT")
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        # a valid frame from B does take the link (udpin answers the last real sender)
        b.heartbeat()
        b.wait_for("GLOBAL_POSITION_INT")
        a.poll(0.3)
        a.clear()
        assert not [m for m in a.poll(0.5) if m.get_type() == "GLOBAL_POSITION_INT"]


def test_cli_rejects_a_bad_url_with_a_clear_error() -> None:
    proc = subprocess.run([sys.executable, "-m", "sim_vehicle", "--vehicles", "1",
                           "--mavlink", "serial:/dev/null"], capture_output=True, text=True,
                          timeout=30)
    assert proc.returncode == 2
    assert "bad MAVLink URL" in proc.stderr


def test_geodesy_of_global_position_matches_pymap3d() -> None:
    with Client() as gcs, sim_process(["--init", "paper", "--vehicles", "1", "--home",
                                       "10.0,20.0,100.0",
                                       "--mavlink", f"udpout:127.0.0.1:{gcs.port}"]):
        for msg_id in (32, 33):  # both at every step, so their time stamps pair up
            assert gcs.command_long(511, msg_id, 10_000, 0, 0, 0, 0, 0) == \
                mav.MAV_RESULT_ACCEPTED
        gcs.clear()
        lp = gcs.wait_for("LOCAL_POSITION_NED")
        gp = gcs.wait_for("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms == lp.time_boot_ms)
        lat, lon, alt = pymap3d.enu2geodetic(lp.y, lp.x, -lp.z, 10.0, 20.0, 100.0)
        assert gp.lat == pytest.approx(lat * 1e7, abs=1.5)
        assert gp.lon == pytest.approx(lon * 1e7, abs=1.5)
        assert gp.alt == pytest.approx(alt * 1000, abs=2)
        att = gcs.wait_for("ATTITUDE")
        # loitering clockwise: banked right, yaw rate positive
        assert att.roll > 0.1 and att.yawspeed > 0.0


# --------------------------------------------------- message rates, setpoints, attitude


def _rate_hz(received: list[mav.MAVLink_message], kind: str, t_from: int, t_to: int) -> float:
    """Rate of ``kind`` in simulated time (time_boot_ms) within [t_from, t_to]."""
    times = sorted({m.time_boot_ms for m in received if m.get_type() == kind
                    and t_from <= m.time_boot_ms <= t_to})
    assert len(times) >= 5, (kind, times)
    return (len(times) - 1) / ((times[-1] - times[0]) / 1000)


def _interval_us(c: Client, msg_id: int) -> int:
    assert c.command_long(510, msg_id) == mav.MAV_RESULT_ACCEPTED
    return int(c.wait_for("MESSAGE_INTERVAL", lambda m: m.message_id == msg_id).interval_us)


def _sim_ms(c: Client) -> int:
    """Current simulated time, from a requested SYSTEM_TIME (ArduPlane streams nothing
    unasked)."""
    c.send(mav.MAVLink_command_long_message(1, 1, 512, 0, 2, NAN, NAN, NAN, NAN, NAN, NAN))
    return int(c.wait_for("SYSTEM_TIME").time_boot_ms)


def _wait_sim(c: Client, t_ms: int) -> None:
    """Receive until simulated time ``t_ms`` has passed (polled with SYSTEM_TIME)."""
    while _sim_ms(c) < t_ms:
        c.poll(0.1)


def test_arduplane_set_message_interval_rates_stop_and_default_on_the_wire() -> None:
    with Client() as gcs, sim_process(["--init", "paper", "--vehicles", "1", "--personality",
                                       "ardupilot-plane", "--speedup", "10",
                                       "--mavlink", f"udpout:127.0.0.1:{gcs.port}"]):
        gcs.wait_for("HEARTBEAT")
        # the SRx default groups stream at 1 Hz from boot (AUTOPILOT_FACTS); heartbeat 1 s
        assert _interval_us(gcs, 30) == 1_000_000
        assert _interval_us(gcs, 33) == 1_000_000
        assert _interval_us(gcs, 0) == 1_000_000
        assert _interval_us(gcs, 9999) == 0  # a message it cannot send: not available
        # ATTITUDE at 5 Hz, GLOBAL_POSITION_INT at 2 Hz (param3 0: ArduPilot 4.6+ DENIES
        # any other response target, NaN included)
        assert gcs.command_long(511, 30, 200_000, 0, 0, 0, 0, 0) == mav.MAV_RESULT_ACCEPTED
        assert gcs.command_long(511, 33, 500_000, 0, 0, 0, 0, 0) == mav.MAV_RESULT_ACCEPTED
        assert _interval_us(gcs, 30) == 200_000
        assert _interval_us(gcs, 33) == 500_000
        t0 = _sim_ms(gcs)
        _wait_sim(gcs, t0 + 21_000)
        att = _rate_hz(gcs.received, "ATTITUDE", t0 + 500, t0 + 20_500)
        gpi = _rate_hz(gcs.received, "GLOBAL_POSITION_INT", t0 + 500, t0 + 20_500)
        assert att == pytest.approx(5.0, rel=0.2)
        assert gpi == pytest.approx(2.0, rel=0.2)
        # -1 stops ATTITUDE (GLOBAL_POSITION_INT goes on)
        assert gcs.command_long(511, 30, -1, 0, 0, 0, 0, 0) == mav.MAV_RESULT_ACCEPTED
        t_stop = _sim_ms(gcs)
        gcs.clear()
        _wait_sim(gcs, t_stop + 5_000)
        assert not [m for m in gcs.received if m.get_type() == "ATTITUDE"
                    and m.time_boot_ms > t_stop + 100]
        assert _rate_hz(gcs.received, "GLOBAL_POSITION_INT", t_stop + 500,
                        t_stop + 5_000) == pytest.approx(2.0, rel=0.2)
        assert _interval_us(gcs, 30) == -1
        # 0 restores the default: the SRx rate of its group, 1 Hz (not "off")
        assert gcs.command_long(511, 33, 0, 0, 0, 0, 0, 0) == mav.MAV_RESULT_ACCEPTED
        t_def = _sim_ms(gcs)
        gcs.clear()
        _wait_sim(gcs, t_def + 10_600)
        assert _rate_hz(gcs.received, "GLOBAL_POSITION_INT", t_def + 500,
                        t_def + 10_500) == pytest.approx(1.0, rel=0.2)
        assert _interval_us(gcs, 33) == 1_000_000


def test_px4_set_message_interval_zero_restores_the_default_rate() -> None:
    with Client() as gcs, sim_process(["--init", "paper", "--vehicles", "1", "--speedup", "5",
                                       "--mavlink", f"udpout:127.0.0.1:{gcs.port}"]):
        gcs.wait_for("HEARTBEAT")
        # PX4 streams ATTITUDE at 100 Hz by default on the onboard link (14540 + i)
        assert _interval_us(gcs, 30) == 10_000
        assert gcs.command_long(511, 30, 200_000) == mav.MAV_RESULT_ACCEPTED
        assert _interval_us(gcs, 30) == 200_000
        t0 = _sim_ms(gcs)
        _wait_sim(gcs, t0 + 10_500)
        assert _rate_hz(gcs.received, "ATTITUDE", t0 + 300, t0 + 10_300) == \
            pytest.approx(5.0, rel=0.2)
        assert gcs.command_long(511, 30, 0) == mav.MAV_RESULT_ACCEPTED
        assert _interval_us(gcs, 30) == 10_000
        t1 = _sim_ms(gcs)
        gcs.clear()
        _wait_sim(gcs, t1 + 5_500)
        assert _rate_hz(gcs.received, "ATTITUDE", t1 + 300, t1 + 5_300) == \
            pytest.approx(100.0, rel=0.2)


def _stream_global_velocity(c: Client, v_ned: tuple[float, float, float], sim_s: float,
                            speedup: float) -> None:
    """SET_POSITION_TARGET_GLOBAL_INT, velocity only (type_mask 3527), at ~40 Hz wall."""
    end = time.monotonic() + sim_s / speedup
    while time.monotonic() < end:
        c.send(mav.MAVLink_set_position_target_global_int_message(
            0, 1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 3527, 0, 0, 0.0, *v_ned,
            0, 0, 0, 0, 0))
        c.poll(0.025)


def _check_velocity(c: Client, v_ned: tuple[float, float, float], mode: int) -> None:
    """The last velocity received while streaming is the setpoint's; the mode held."""
    lpn = [m for m in c.received if m.get_type() == "LOCAL_POSITION_NED"][-1]
    assert (lpn.vx, lpn.vy, lpn.vz) == pytest.approx(v_ned, abs=1.0)
    modes = {m.custom_mode for m in c.received if m.get_type() == "HEARTBEAT"}
    assert modes == {mode}


def test_px4_set_mode_message_is_acked_and_global_int_velocity_followed_by_1_14() -> None:
    """PX4: the SET_MODE message becomes DO_SET_MODE and is acknowledged (176), once; an
    unknown main mode is ACCEPTED and changes nothing (commander: TRANSITION_NOT_CHANGED).
    PX4 1.14 (``--firmware 1.14``) flies SET_POSITION_TARGET_GLOBAL_INT
    velocity as course and climb (1.15+ fixed-wing does not fly velocity-only at all)."""
    speedup = 2.0
    v_ned = (60.0, -80.0, -4.0)  # 100 m/s (the trim speed) north-west-ish, climbing
    with Client() as gcs, sim_process(["--init", "paper", "--vehicles", "1", "--speedup",
                                       str(speedup), "--firmware", "1.14",
                                       "--mavlink", f"udpout:127.0.0.1:{gcs.port}"]):
        gcs.wait_for("HEARTBEAT")
        assert gcs.command_long(511, 32, 20_000) == mav.MAV_RESULT_ACCEPTED
        gcs.send(mav.MAVLink_set_mode_message(1, 1, 0x7777 << 16))  # no such main mode
        ack = gcs.wait_for("COMMAND_ACK", lambda m: m.command == 176)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        gcs.clear()
        assert gcs.wait_for("HEARTBEAT").custom_mode == PX4_HOLD  # unchanged
        _stream_global_velocity(gcs, v_ned, 0.2, speedup)  # one is enough
        gcs.clear()
        gcs.send(mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                              PX4_OFFBOARD))
        ack = gcs.wait_for("COMMAND_ACK", lambda m: m.command == 176)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert (ack.target_system, ack.target_component) == (255, 190)
        gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == PX4_OFFBOARD)
        gcs.clear()
        _stream_global_velocity(gcs, v_ned, 12.0, speedup)
        _check_velocity(gcs, v_ned, PX4_OFFBOARD)
        gcs.clear()  # a new velocity is followed too: east, level
        _stream_global_velocity(gcs, (0.0, 100.0, 0.0), 12.0, speedup)
        _check_velocity(gcs, (0.0, 100.0, 0.0), PX4_OFFBOARD)


def test_arduplane_set_mode_message_has_no_ack_and_guided_ignores_horizontal_velocity(
        ) -> None:
    """ArduPlane 4.6+: the SET_MODE message changes the mode with no COMMAND_ACK (an
    unknown mode: nothing at all); in GUIDED, SET_POSITION_TARGET_GLOBAL_INT velocity is
    ignored (only the altitude is used, and mask 3527 ignores z): it keeps circling at
    its altitude (GCS_MAVLink_Plane.cpp, AUTOPILOT_FACTS)."""
    speedup = 4.0
    with Client() as gcs, sim_process(["--init", "paper", "--vehicles", "1", "--personality",
                                       "ardupilot-plane", "--speedup", str(speedup),
                                       "--mavlink", f"udpout:127.0.0.1:{gcs.port}"]):
        gcs.wait_for("HEARTBEAT")
        assert gcs.command_long(511, 32, 20_000, 0, 0, 0, 0, 0) == mav.MAV_RESULT_ACCEPTED
        gcs.send(mav.MAVLink_set_mode_message(1, 1, 0x7777))
        gcs.send(mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                              GUIDED))
        gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == GUIDED)
        alt = gcs.wait_for("LOCAL_POSITION_NED").z
        gcs.clear()
        _stream_global_velocity(gcs, (60.0, -80.0, -4.0), 12.0, speedup)
        assert not [m for m in gcs.received if m.get_type() == "COMMAND_ACK"]
        lpn = [m for m in gcs.received if m.get_type() == "LOCAL_POSITION_NED"]
        courses = {round(math.degrees(math.atan2(m.vy, m.vx))) % 360 for m in lpn}
        assert len(courses) > 60  # still turning on its circle
        assert all(abs(m.z - alt) < 2.0 for m in lpn)
        assert {m.custom_mode for m in gcs.received if m.get_type() == "HEARTBEAT"} == {GUIDED}


def test_attitude_and_vfr_hud_agree_with_velocity_and_gps_on_the_wire() -> None:
    """While turning and climbing (PX4 OFFBOARD velocity): ATTITUDE yaw = atan2(vy, vx) and
    pitch = gamma = atan2(-vz, |v_h|) of LOCAL_POSITION_NED at the same instant; VFR_HUD
    groundspeed = GPS_RAW_INT vel = |v_h|, heading = cog, climb = -vz, airspeed = |v|.
    PX4 1.14 (``--firmware 1.14``) flies velocity-only setpoints as course and climb; 1.15+
    fixed-wing does not fly them at all."""
    speedup = 2.0
    with Client() as gcs, sim_process(["--init", "paper", "--vehicles", "1", "--speedup",
                                       str(speedup), "--firmware", "1.14",
                                       "--mavlink", f"udpout:127.0.0.1:{gcs.port}"]):
        gcs.wait_for("HEARTBEAT")
        v_ned = (70.0, -70.0, -8.0)
        # all four at every step (100 Hz): the same instants
        for msg_id in (32, 30, 74, 24):
            assert gcs.command_long(511, msg_id, 10_000) == mav.MAV_RESULT_ACCEPTED
        _stream_global_velocity(gcs, v_ned, 1.5, speedup)
        gcs.clear()
        assert gcs.command_long(176, 129, 6, 0) == mav.MAV_RESULT_ACCEPTED
        _stream_global_velocity(gcs, v_ned, 6.0, speedup)  # turning and climbing
        lpn = {m.time_boot_ms: m for m in gcs.received if m.get_type() == "LOCAL_POSITION_NED"}
        att = {m.time_boot_ms: m for m in gcs.received if m.get_type() == "ATTITUDE"}
        gps = {m.time_usec // 1000: m for m in gcs.received if m.get_type() == "GPS_RAW_INT"}
        common = sorted(set(lpn) & set(att) & set(gps))
        assert len(common) > 200
        yaws = set()
        for t in common:
            p, a, g = lpn[t], att[t], gps[t]
            vh = math.hypot(p.vx, p.vy)
            assert math.remainder(a.yaw - math.atan2(p.vy, p.vx), 2 * math.pi) == \
                pytest.approx(0.0, abs=1e-4), t
            assert a.pitch == pytest.approx(math.atan2(-p.vz, vh), abs=1e-4), t
            assert g.vel / 100 == pytest.approx(vh, abs=0.011)
            cog = math.degrees(math.atan2(p.vy, p.vx)) % 360.0
            assert math.remainder(g.cog / 100 - cog, 360.0) == pytest.approx(0.0, abs=0.011)
            yaws.add(round(math.degrees(a.yaw)))
        assert len(yaws) > 20  # it was turning
        assert any(lpn[t].vz < -1.0 for t in common)  # and climbing
        # VFR_HUD has no time stamp: pair it with the LOCAL_POSITION_NED of its step
        last = None
        pairs = 0
        for m in gcs.received:
            if m.get_type() == "LOCAL_POSITION_NED":
                last = m
            elif m.get_type() == "VFR_HUD" and last is not None:
                vh = math.hypot(last.vx, last.vy)
                assert m.groundspeed == pytest.approx(vh, abs=0.05)
                assert m.airspeed == pytest.approx(math.hypot(vh, last.vz), abs=0.05)
                assert m.climb == pytest.approx(-last.vz, abs=0.05)
                hdg = math.degrees(math.atan2(last.vy, last.vx)) % 360.0
                assert abs(math.remainder(m.heading - hdg, 360.0)) <= 1.5
                pairs += 1
        assert pairs > 200
