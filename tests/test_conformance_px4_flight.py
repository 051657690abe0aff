"""Conformance, PX4 1.16 fixed-wing flight semantics on the wire (issue 7, items 1, 4-6, 8, 13).

Each test drives the vehicle over MAVLink (pymavlink, the harness of
``tests/conformance.py``) and asserts what real PX4 1.16.2 SITL (SIH plane) answered and
flew — ``AUTOPILOT_FACTS`` = /work/shared/AUTOPILOT_FACTS.md — or what the PX4 source
named in the test says. Against the simulator the vehicle starts airborne with the
``px4-sih-plane`` airframe preset; against a real SITL (``-m real_sitl``) it takes off.
Flight durations are counted on the vehicle's clock (GLOBAL_POSITION_INT.time_boot_ms),
so a slow machine does not shorten them.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from typing import Any

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from tests.conformance import HOME, Target
from tests.conftest import REAL

ACCEPTED, TEMPORARILY_REJECTED, UNSUPPORTED = 0, 1, 3
MASK_POSITION = 0b110111111000  # position only (velocity, acceleration, yaw ignored)
MASK_VELOCITY = 0b110111000111  # velocity only
MASK_POS_VEL = 0b110111000000
SIH = {"preset": "px4-sih-plane"}
ALT_M = 80.0  # flight altitude above home of the tests
FAST = 10.0  # sim speed-up of the longer flights (the vehicle clock is what counts)
OFFBOARD_SPEEDUP = 5.0
"""Sim speed-up of the PX4 offboard flights: COM_OF_LOSS_T (1 s) is then 0.2 s of wall
time, ten times the 0.02 s the stream loop sends at."""
STREAM_WALL_S = 0.02


def _target(factory: Callable[..., Target], kind: str, **vehicle: Any) -> Target:
    if kind == "sim":
        return factory("px4", "sim", speedup=OFFBOARD_SPEEDUP, sim_args=("--link", "gcs"),
                       vehicle={**SIH, **vehicle})
    return factory("px4", kind)


def _enu(m: Any) -> tuple[float, float, float]:
    e, n, _ = pymap3d.geodetic2enu(m.lat / 1e7, m.lon / 1e7, HOME[2], *HOME)
    return float(e), float(n), m.relative_alt / 1000.0


def _speed(m: Any) -> float:
    return math.hypot(m.vx, m.vy) / 100.0


def _course_deg(m: Any) -> float:
    """Course from east towards north (the simulator's chi), from the NED velocity."""
    return math.degrees(math.atan2(m.vx, m.vy))


def _global_sp(t: Target, e: float, n: float, u: float, *, mask: int = MASK_POSITION,
               v_en: tuple[float, float] = (0.0, 0.0)) -> None:
    lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, *HOME)
    t.send(mav.MAVLink_set_position_target_global_int_message(
        0, t.sysid, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask, int(lat * 1e7),
        int(lon * 1e7), u, v_en[1], v_en[0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))


def _local_velocity_sp(t: Target, ve: float, vn: float, vu: float) -> None:
    t.send(mav.MAVLink_set_position_target_local_ned_message(
        0, t.sysid, 1, mav.MAV_FRAME_LOCAL_NED, MASK_VELOCITY, 0.0, 0.0, 0.0, vn, ve, -vu,
        0.0, 0.0, 0.0, 0.0, 0.0))


def _fly(t: Target, sim_s: float, each: Callable[[], None] | None = None,
         every_wall_s: float = 0.05) -> list[Any]:
    """Receive for ``sim_s`` seconds of the vehicle's clock, calling ``each`` every
    ``every_wall_s`` wall seconds; the vehicle's GLOBAL_POSITION_INT messages."""
    first = t.wait_for("GLOBAL_POSITION_INT", fresh=True)
    out = [first]
    deadline = time.monotonic() + t.wall(sim_s, margin_s=30.0)
    next_each = 0.0
    while True:
        if each is not None and time.monotonic() >= next_each:
            each()
            next_each = time.monotonic() + every_wall_s
        out += [m for m in t.poll(0.02) if m.get_type() == "GLOBAL_POSITION_INT"
                and m.get_srcSystem() == t.sysid]
        if out[-1].time_boot_ms - first.time_boot_ms >= sim_s * 1000.0:
            return out
        assert time.monotonic() < deadline, f"the vehicle clock did not advance {sim_s} s"


def _mode(t: Target) -> str | None:
    return t.mode_name(t.heartbeat_msg(fresh=True).custom_mode)


def _last_mode(t: Target) -> str | None:
    """The mode of the last vehicle HEARTBEAT received (no wait: a setpoint stream that
    pauses to wait would trip COM_OF_LOSS_T)."""
    for m in reversed(t.received):
        if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == t.sysid and \
                m.get_srcComponent() == 1:
            return t.mode_name(m.custom_mode)
    return None


def _enter_offboard(t: Target, send: Callable[[], None]) -> None:
    """Stream ``send`` and switch to OFFBOARD (DO_SET_MODE as MAVSDK's ``start()``),
    streaming on until HEARTBEAT shows OFFBOARD."""
    send()
    t.send_command_long(176, *t.do_set_mode_params("OFFBOARD"))
    _fly(t, 2.0, send, STREAM_WALL_S)
    assert _last_mode(t) == "OFFBOARD"


def _int32_bytewise(value: int) -> float:
    return float(struct.unpack("<f", struct.pack("<i", value))[0])


# ---------------------------------------------------------------------------
# item 4: entering OFFBOARD


def test_offboard_is_accepted_while_disarmed_without_setpoints(px4_target: Target) -> None:
    # 1.16.2 SITL: "OFFBOARD while disarmed with no setpoints -> ACCEPTED twice, mode
    # changes" (commander: any mode change while disarmed)
    t = px4_target
    t.wait_armable()
    acks = t.command_acks(176, *t.do_set_mode_params("OFFBOARD"))
    assert acks and all(a == ACCEPTED for a in acks)
    t.heartbeat_msg(lambda m: m.custom_mode == t.custom_mode("OFFBOARD"), t.wall(3.0))


def test_offboard_in_the_air_without_setpoints_is_temporarily_rejected(
        px4_target: Target) -> None:
    # 1.16.2 SITL: "OFFBOARD in the air with no setpoints -> ACCEPTED then
    # TEMPORARILY_REJECTED, mode unchanged"
    t = px4_target
    t.airborne()
    acks = t.command_acks(176, *t.do_set_mode_params("OFFBOARD"))
    assert acks == [ACCEPTED, TEMPORARILY_REJECTED]
    t.sleep(1.0)
    assert _mode(t) == "AUTO.LOITER"


@pytest.mark.parametrize("kind", ["sim", REAL])
def test_one_setpoint_is_enough_to_enter_offboard(target_factory: Callable[..., Target],
                                                  kind: str) -> None:
    # offboardCheck.cpp: available while the last setpoint is younger than COM_OF_LOSS_T;
    # 1.16.2 SITL: "one position setpoint then OFFBOARD -> ACCEPTED twice, OFFBOARD
    # within 3 s" (MAVSDK's example: one set_velocity_ned, then start())
    t = _target(target_factory, kind)
    t.airborne()
    _global_sp(t, 0.0, 300.0, ALT_M)
    acks = t.command_acks(176, *t.do_set_mode_params("OFFBOARD"), window_s=t.wall(0.5, 0.1))
    assert acks and all(a == ACCEPTED for a in acks)
    t.heartbeat_msg(lambda m: m.custom_mode == t.custom_mode("OFFBOARD"), t.wall(3.0))


# ---------------------------------------------------------------------------
# item 1: what PX4 FW flies in OFFBOARD


@pytest.mark.parametrize("kind", ["sim", REAL])
def test_velocity_only_setpoints_are_not_flown(target_factory: Callable[..., Target],
                                               kind: str) -> None:
    # FixedwingPositionControl 1.15/1.16 (upstream issue #26312); 1.16.2 SITL:
    # "velocity-only setpoints in OFFBOARD -> not followed (80 deg off course after 10 s)"
    t = _target(target_factory, kind)
    t.airborne()

    def north() -> None:
        _local_velocity_sp(t, 0.0, 12.0, 0.0)
    _enter_offboard(t, north)
    gps = _fly(t, 20.0, north, STREAM_WALL_S)
    assert _last_mode(t) == "OFFBOARD"
    late = [m for m in gps if m.time_boot_ms - gps[0].time_boot_ms >= 10_000]
    on_course = [abs((_course_deg(m) - 90.0 + 180.0) % 360.0 - 180.0) < 20.0 for m in late]
    # a plane following the setpoint would hold north nearly all the time
    assert sum(on_course) < 0.5 * len(on_course)


@pytest.mark.parametrize("kind", ["sim", REAL])
def test_position_setpoint_is_flown_at_trim_then_circled_tightly(
        target_factory: Callable[..., Target], kind: str) -> None:
    # 1.16.2 SITL: a position setpoint is flown straight at the point at trim airspeed
    # (12-14 m/s for the SIH plane; 11.1 measured) and then circled 8-23 m from it
    t = _target(target_factory, kind)
    t.airborne()
    goal = (250.0, 0.0, ALT_M)

    def send() -> None:
        _global_sp(t, *goal)
    _enter_offboard(t, send)
    gps = _fly(t, 60.0, send, STREAM_WALL_S)
    assert _last_mode(t) == "OFFBOARD"
    t0 = gps[0].time_boot_ms
    cruise = [m for m in gps if 3_000 <= m.time_boot_ms - t0 <= 10_000]
    assert all(10.0 <= _speed(m) <= 15.0 for m in cruise)
    late = [m for m in gps if m.time_boot_ms - t0 >= 40_000]
    dists = [math.hypot(_enu(m)[0] - goal[0], _enu(m)[1] - goal[1]) for m in late]
    assert 8.0 <= min(dists) and max(dists) <= 23.0


@pytest.mark.parametrize("kind", ["sim", REAL])
def test_position_and_velocity_is_a_path_through_the_point_at_trim(
        target_factory: Callable[..., Target], kind: str) -> None:
    # FixedwingPositionControl::control_auto_path: the line through the point tangent to
    # the velocity; AUTOPILOT_FACTS: the path runs at trim airspeed, DO_CHANGE_SPEED has no
    # effect in OFFBOARD (18 asked -> 11.7 m/s flown)
    t = _target(target_factory, kind)
    t.airborne()
    point = (0.0, 150.0, ALT_M)  # an eastbound line 150 m north of home

    def send() -> None:
        _global_sp(t, *point, mask=MASK_POS_VEL, v_en=(25.0, 0.0))
    _enter_offboard(t, send)
    send()
    assert t.command_long(178, 0, 18.0, -1) == ACCEPTED  # always ACCEPTED (navigator)
    gps = _fly(t, 60.0, send, STREAM_WALL_S)
    assert _last_mode(t) == "OFFBOARD"
    late = [m for m in gps if m.time_boot_ms - gps[0].time_boot_ms >= 45_000]
    assert all(abs(_enu(m)[1] - 150.0) < 10.0 for m in late)
    assert all(abs(_course_deg(m)) < 10.0 for m in late)
    assert all(10.0 <= _speed(m) <= 15.0 for m in late)  # neither 25 nor 18 m/s


# ---------------------------------------------------------------------------
# item 5: failsafes


@pytest.mark.parametrize("kind", ["sim", REAL])
def test_offboard_loss_flies_position_mode_and_clears_when_setpoints_return(
        target_factory: Callable[..., Target], kind: str) -> None:
    # 1.16.2 SITL: about 1 s after the stream stops "Failsafe activated", COM_OBL_RC_ACT
    # 0 = Position (POSCTL: straight and level); the fallback clears itself when
    # setpoints return
    t = _target(target_factory, kind)
    t.airborne()
    goal = (0.0, 2000.0, ALT_M)

    def send() -> None:
        _global_sp(t, *goal)
    _enter_offboard(t, send)
    t.heartbeat_msg(lambda m: m.custom_mode == t.custom_mode("POSCTL"), t.wall(3.0))
    gps = _fly(t, 10.0)
    courses = [_course_deg(m) for m in gps[len(gps) // 2:]]
    assert max(courses) - min(courses) < 5.0  # straight
    _fly(t, 2.0, send, STREAM_WALL_S)
    assert _last_mode(t) == "OFFBOARD"


def test_data_link_loss_counts_only_gcs_heartbeats(px4_target: Target) -> None:
    # mavlink_receiver.cpp: only MAV_TYPE_GCS (or own-system) heartbeats feed the
    # data-link check; NAV_DLL_ACT / COM_DL_LOSS_T are INT32 (commander_params.c)
    t = px4_target
    t.airborne()

    def set_int32(name: str, value: int) -> None:
        pv = t.param_set(name, _int32_bytewise(value), mav.MAV_PARAM_TYPE_INT32)
        assert pv is not None and pv.param_type == mav.MAV_PARAM_TYPE_INT32
    set_int32("COM_DL_LOSS_T", 8)
    t.auto_heartbeat = False  # from now on only an onboard computer's heartbeats
    t.heartbeat()  # the last GCS heartbeat: the loss timer runs from here
    set_int32("NAV_DLL_ACT", 2)  # Return

    def companion() -> None:
        t.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                             mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 4))
    _fly(t, 4.0, companion, every_wall_s=0.2)  # + about 1 s until the HEARTBEAT read
    assert _mode(t) == "AUTO.LOITER"
    _fly(t, 6.0, companion, every_wall_s=0.2)
    assert _mode(t) == "AUTO.RTL"


# ---------------------------------------------------------------------------
# items 6, 8, 13: command answers


def test_command_answers_as_px4(px4_target: Target) -> None:
    # 1.16.2 SITL: arm with param1 = 2 -> no ACK; disarm in the air ->
    # TEMPORARILY_REJECTED; commander has no NAV_LOITER_UNLIM handler -> UNSUPPORTED;
    # DO_REPOSITION without MAV_DO_REPOSITION_FLAGS_CHANGE_MODE -> UNSUPPORTED
    t = px4_target
    t.airborne()
    assert t.command_acks(400, 2.0, 0.0) == []
    assert t.command_long(400, 0.0, 0.0) == TEMPORARILY_REJECTED
    assert t.command_long(17) == UNSUPPORTED
    lat, lon, _ = pymap3d.enu2geodetic(500.0, 0.0, 0.0, *HOME)
    assert t.command_int(192, mav.MAV_FRAME_GLOBAL, -1, 0, 0, math.nan, int(lat * 1e7),
                         int(lon * 1e7), HOME[2] + ALT_M) == UNSUPPORTED
    assert t.command_int(192, mav.MAV_FRAME_GLOBAL, -1, 1, 0, math.nan, int(lat * 1e7),
                         int(lon * 1e7), HOME[2] + ALT_M) == ACCEPTED
    t.heartbeat_msg(lambda m: m.custom_mode == t.custom_mode("AUTO.LOITER"), t.wall(2.0))
    assert t.command_long(178, 1, 0.0, -1) == ACCEPTED  # <= 0 resets: still ACCEPTED


# ---------------------------------------------------------------------------
# acceptance of issue 7: MAVSDK's canonical offboard example


def test_mavsdk_canonical_offboard_example_enters_offboard(tmp_path: Any) -> None:
    # MAVSDK-Python examples/offboard_*.py: one set_velocity_ned (or set_position_ned), then
    # offboard.start(); AUTOPILOT_FACTS: this works on PX4 1.16.2 (one setpoint is enough),
    # MAVSDK then re-sends the setpoint at 20 Hz; stop() switches to Hold. A position
    # setpoint is flown, at trim airspeed.
    import asyncio
    import json

    from mavsdk.asyncio.mavsdk import Configuration, Mavsdk
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
    from mavsdk.component_type import ComponentType

    from tests.sim_fixtures import free_port_block, sim_process, until

    port = free_port_block(1)
    init = tmp_path / "init.json"
    init.write_text(json.dumps({"vehicles": [{"position_m": [0, 0, 100], **SIH}]}))

    async def fly() -> None:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await mavsdk.first_autopilot(timeout_s=30.0)
            assert system is not None
            tel, offboard = TelemetryAsync(system), OffboardAsync(system)
            await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10.0)
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await offboard.start()  # no wait between: one setpoint is enough
            await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0)
            await offboard.set_position_ned(PositionNedYaw(0.0, -400.0, -100.0, 0.0))
            await asyncio.sleep(4.0)  # 8 s simulated: turning, then straight at it (west)
            v = await until(tel.subscribe_velocity_ned(),
                            lambda v: v.east_m_s < -10.0 and abs(v.north_m_s) < 3.0, 10.0)
            assert math.hypot(v.north_m_s, v.east_m_s) <= 15.0  # trim (13 m/s), not more
            await offboard.stop()  # MAVSDK sends DO_SET_MODE AUTO.LOITER
            await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5.0)

    with sim_process(["--mavlink", f"udpout:127.0.0.1:{port}", "--init", str(init),
                      "--speedup", "2", "--link", "gcs"]):
        asyncio.run(fly())
