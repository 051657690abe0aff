"""Conformance, ArduPlane 4.6 / 4.7 GUIDED flight semantics on the wire (issue 7, items 2,
3, 5, 6, 8, 13, 15).

Each test drives the vehicle over MAVLink (pymavlink on TCP, the harness of
``tests/conformance.py``) and asserts what real ArduPlane 4.7 SITL answered and flew —
``AUTOPILOT_FACTS`` = /work/shared/AUTOPILOT_FACTS.md — or what the ArduPilot source
named in the test says (``ArduPlane/GCS_MAVLink_Plane.cpp``, ``ArduPlane/events.cpp``,
``libraries/GCS_MAVLink/GCS_Common.cpp``). Against the simulator the vehicle starts
airborne with the ``arduplane-sitl`` airframe preset; against a real SITL
(``-m real_sitl``) it takes off. Durations are counted on the vehicle's clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from tests.conformance import HOME, Target
from tests.conftest import ARDUPILOT_REAL_FIRMWARE, REAL
from tests.test_conformance_px4_flight import FAST, _course_deg, _enu, _fly, _mode

ACCEPTED, DENIED, UNSUPPORTED, FAILED = 0, 2, 3, 4
MASK_POSITION = 0b110111111000
MASK_VELOCITY = 0b110111000111  # Z_IGNORE set, and other bits
SITL = {"preset": "arduplane-sitl"}


def _target(factory: Callable[..., Target], kind: str, firmware: str | None = None,
            **vehicle: Any) -> Target:
    fw = firmware or ("4.7" if kind == "sim" else ARDUPILOT_REAL_FIRMWARE)
    if kind == "sim":
        return factory("ardupilot", "sim", firmware=fw, speedup=FAST,
                       vehicle={**SITL, **vehicle})
    return factory("ardupilot", kind, firmware=fw)


def _guided(t: Target) -> tuple[float, float, float]:
    """Airborne in GUIDED with GLOBAL_POSITION_INT at 10 Hz; the position then (G)."""
    t.airborne("GUIDED")
    assert t.command_long(511, 33, 100_000, 0) == ACCEPTED  # param3 = 0: never NaN here
    return _enu(t.wait_for("GLOBAL_POSITION_INT", fresh=True))


def _global_sp(t: Target, e: float, n: float, alt: float, mask: int) -> None:
    lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, *HOME)
    t.send(mav.MAVLink_set_position_target_global_int_message(
        0, t.sysid, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask, int(lat * 1e7),
        int(lon * 1e7), alt, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))


def _local_sp(t: Target, frame: int, x: float, y: float, z: float) -> None:
    t.send(mav.MAVLink_set_position_target_local_ned_message(
        0, t.sysid, 1, frame, MASK_POSITION, x, y, z, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))


def _latlon(e: float, n: float) -> tuple[int, int]:
    lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, *HOME)
    return int(lat * 1e7), int(lon * 1e7)


# ---------------------------------------------------------------------------
# items 2, 3: SET_POSITION_TARGET_* in GUIDED


@pytest.mark.parametrize("kind", ["sim", REAL])
def test_guided_flies_no_horizontal_setpoint_only_its_altitude(
        target_factory: Callable[..., Target], kind: str) -> None:
    # handle_set_position_target_global_int: only the altitude is used (4.7: when the
    # mask does not ignore z); handle_set_position_target_local_ned: only frame
    # LOCAL_OFFSET_NED, adding -z to the target altitude; horizontal always ignored
    t = _target(target_factory, kind)
    start = _guided(t)
    alt0 = start[2]
    _global_sp(t, start[0] + 3000.0, start[1], alt0 + 30.0, MASK_POSITION)
    _local_sp(t, mav.MAV_FRAME_LOCAL_NED, 0.0, 3000.0, -(alt0 + 100.0))  # frame 1: ignored
    gps = _fly(t, 40.0)
    far = max(math.hypot(_enu(m)[0] - start[0], _enu(m)[1] - start[1]) for m in gps)
    assert far < 400.0  # still circling the guided point, not 3 km away
    assert gps[-1].relative_alt / 1000.0 == pytest.approx(alt0 + 30.0, abs=3.0)
    _local_sp(t, mav.MAV_FRAME_LOCAL_OFFSET_NED, 500.0, 500.0, -20.0)
    t.wait_for("STATUSTEXT", lambda m: "Change alt to" in m.text, t.wall(2.0))
    gps = _fly(t, 30.0)
    assert gps[-1].relative_alt / 1000.0 == pytest.approx(alt0 + 50.0, abs=3.0)


@pytest.mark.parametrize(("kind", "firmware"), [
    ("sim", "4.6"), ("sim", "4.7"),
    pytest.param("real", ARDUPILOT_REAL_FIRMWARE, marks=pytest.mark.real_sitl, id="real")])
def test_velocity_only_global_setpoint_moves_the_altitude_on_4_6_only(
        target_factory: Callable[..., Target], kind: str, firmware: str) -> None:
    # 4.5/4.6 GCS_MAVLink_Plane.cpp applied the alt field when the mask had any bit but
    # Z_IGNORE set (a velocity-only mask: alt 0 dives to home altitude); 4.7 fixed it
    t = _target(target_factory, kind, firmware)
    start = _guided(t)
    _global_sp(t, start[0], start[1], 30.0, MASK_VELOCITY)
    gps = _fly(t, 40.0)
    expected = {"4.6": 30.0, "4.7": start[2]}[firmware]  # the setpoint's alt / unchanged
    assert abs(start[2] - 30.0) > 20.0  # the two outcomes are told apart
    assert gps[-1].relative_alt / 1000.0 == pytest.approx(expected, abs=3.0)


# ---------------------------------------------------------------------------
# items 6, 15: DO_REPOSITION and the GUIDED_CHANGE_* commands


@pytest.mark.parametrize("kind", ["sim", REAL])
def test_do_reposition_command_int_only_flies_to_the_point_and_loiters(
        target_factory: Callable[..., Target], kind: str) -> None:
    # 4.7 SITL: DO_REPOSITION as COMMAND_LONG -> UNSUPPORTED; COMMAND_INT -> ACCEPTED, the
    # plane turns to the point (handle_command_int_do_reposition: param3 > 0 the loiter
    # radius, param4 != 0 counter-clockwise, the heading override cleared)
    t = _target(target_factory, kind)
    start = _guided(t)
    point = (start[0] + 800.0, start[1] + 300.0)
    lat, lon = _latlon(*point)
    assert t.command_long(192, -1, 1, 120.0, 1.0, lat / 1e7, lon / 1e7, 80.0) == UNSUPPORTED
    assert t.command_long(43002, 0, 0.0, 10.0) == ACCEPTED  # a heading override
    assert t.command_int(192, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -1, 1, 120.0, 1.0,
                         lat, lon, 80.0) == ACCEPTED
    gps = _fly(t, 120.0)
    late = [m for m in gps if m.time_boot_ms - gps[0].time_boot_ms >= 90_000]
    dists = [math.hypot(_enu(m)[0] - point[0], _enu(m)[1] - point[1]) for m in late]
    assert all(90.0 <= d <= 150.0 for d in dists)  # the 120 m circle, not 60 m
    m = late[-1]
    e, n, _ = _enu(m)
    rx, ry = e - point[0], n - point[1]
    assert rx * (m.vx / 100.0) - ry * (m.vy / 100.0) > 0  # (r x v)_up > 0: counter-clockwise
    assert m.relative_alt / 1000.0 == pytest.approx(80.0, abs=3.0)


@pytest.mark.parametrize("kind", ["sim", REAL])
def test_guided_change_heading_turns_90_deg_in_about_8_s_and_p1_2_clears(
        target_factory: Callable[..., Target], kind: str) -> None:
    # 4.7 SITL: GUIDED_CHANGE_HEADING p1 = 0 (course), p3 = 10 -> 90 deg in about 8 s,
    # settling slowly over the last 10 deg; p2 = 400 -> DENIED; p1 = 2 clears -> ACCEPTED
    t = _target(target_factory, kind)
    point = _guided(t)  # the guided point: where GUIDED was entered
    assert t.command_long(43002, 0, 90.0, 10.0) == ACCEPTED  # course east first
    _fly(t, 25.0)
    assert t.command_long(43002, 0, 400.0, 10.0) == DENIED
    assert t.command_long(43002, 0, 180.0, 10.0) == ACCEPTED  # a 90 deg right turn
    gps = _fly(t, 15.0)
    # timed on the vehicle clock from the first sample off the old course (> 2 deg)
    started = [m.time_boot_ms for m in gps if abs(_course_deg(m)) > 2.0]
    done = [m.time_boot_ms for m in gps if abs(_course_deg(m) + 90.0) < 5.0]
    assert started and done and 3_500 <= done[0] - started[0] <= 11_000
    assert t.command_long(43002, 2, math.nan, math.nan) == ACCEPTED
    gps = _fly(t, 40.0)

    def dist(m: Any) -> float:
        e, n, _ = _enu(m)
        return math.hypot(e - point[0], n - point[1])
    # back to the guided point it had (item 14), not a loiter where the override ended:
    # 40 s east then south put it ~600 m away; >= 25 s of the 40 s flown back at >= 20 m/s
    # covers >= 500 m, so it ends within half that distance, circling the point
    assert dist(gps[0]) > 400.0
    assert dist(gps[-1]) < 0.5 * dist(gps[0])
    courses = [_course_deg(m) for m in gps[len(gps) // 2:]]
    assert max(courses) - min(courses) > 45.0  # turning around it, not flying straight


@pytest.mark.parametrize("kind", ["sim", REAL])
def test_guided_change_speed_and_altitude_as_the_sitl_plane(
        target_factory: Callable[..., Target], kind: str) -> None:
    # 4.7 SITL: GUIDED_CHANGE_SPEED p2 = 27 -> ACCEPTED, airspeed 23 -> 27 m/s within about
    # 2 s; p2 = 99 (outside AIRSPEED limits) -> FAILED; GUIDED_CHANGE_ALTITUDE p3 = 0
    # climbs at about 4.8 m/s; cruise 22-27 m/s
    t = _target(target_factory, kind)
    start = _guided(t)
    hud = t.wait_for("VFR_HUD", fresh=True)
    assert 20.0 <= hud.airspeed <= 28.0
    assert t.command_int(43000, 0, 0, 99.0, 0) == FAILED
    assert t.command_int(43000, 0, 0, 27.0, 0) == ACCEPTED
    _fly(t, 4.0)
    assert t.wait_for("VFR_HUD", fresh=True).airspeed == pytest.approx(27.0, abs=1.0)
    assert t.command_int(43001, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, 0, 0, 0, 0, 0, 0,
                         start[2] + 100.0) == ACCEPTED
    gps = _fly(t, 15.0)
    late = [m for m in gps if m.time_boot_ms - gps[0].time_boot_ms >= 5_000]
    climb = (late[-1].relative_alt - late[0].relative_alt) / \
        (late[-1].time_boot_ms - late[0].time_boot_ms)
    assert climb == pytest.approx(4.8, abs=1.0)


# ---------------------------------------------------------------------------
# item 5: the GCS failsafe


@pytest.mark.parametrize("kind", ["sim", REAL])
def test_gcs_failsafe_off_by_default_and_counting_only_the_gcs_sysid(
        target_factory: Callable[..., Target], kind: str) -> None:
    # 4.7 SITL: FS_GCS_ENABL reads 0; GCS_Common.cpp: only heartbeats from MAV_GCS_SYSID
    # (255) reset the failsafe timer; events.cpp: FS_LONG_ACTN 1 in GUIDED -> RTL
    t = _target(target_factory, kind)
    _guided(t)
    pv = t.param_get("FS_GCS_ENABL")
    assert pv is not None and pv.param_value == 0.0

    def onboard_255() -> None:  # system 255, not a GCS type: counts on ArduPilot
        t.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                             mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 4))
    t.auto_heartbeat = False  # from now on only the heartbeats sent below
    onboard_255()
    for name, value in (("FS_LONG_ACTN", 1.0), ("FS_LONG_TIMEOUT", 10.0),
                        ("FS_GCS_ENABL", 1.0)):
        pv = t.param_set(name, value)
        assert pv is not None and pv.param_value == value

    def gcs_200() -> None:  # a GCS of system 200: does not count
        t.client.mav.srcSystem = 200
        try:
            t.heartbeat()
        finally:
            t.client.mav.srcSystem = 255
    _fly(t, 10.0, onboard_255, every_wall_s=0.05)
    assert _mode(t) == "GUIDED"
    _fly(t, 4.0, gcs_200, every_wall_s=0.2)  # + about 1 s until the HEARTBEAT read
    assert _mode(t) == "GUIDED"
    _fly(t, 8.0, gcs_200, every_wall_s=0.2)
    assert _mode(t) == "RTL"


# ---------------------------------------------------------------------------
# items 8, 13: command answers


def test_command_answers_on_the_ground(ardupilot_target: Target) -> None:
    # 4.7 SITL: arm with param1 = 2 -> UNSUPPORTED; DO_SET_MODE to an unknown mode ->
    # FAILED; GUIDED on the ground, disarmed -> ACCEPTED; NAV_TAKEOFF on a plain plane ->
    # FAILED (GCS_MAVLink_Plane.cpp: quadplane only)
    t = ardupilot_target
    t.wait_armable()
    assert t.command_long(400, 2.0, 0.0) == UNSUPPORTED
    assert t.command_long(176, 1, 99, 0) == FAILED
    acks = t.set_mode("GUIDED")  # confirmed from HEARTBEAT
    assert acks and all(a == ACCEPTED for a in acks)
    assert t.command_long(22, 0, 0, 0, math.nan, math.nan, math.nan, 50.0) == FAILED


@pytest.mark.parametrize("kind", ["sim", REAL])
def test_command_answers_in_the_air(target_factory: Callable[..., Target], kind: str) -> None:
    # 4.7 SITL: disarm in the air -> FAILED; handle_command_DO_CHANGE_SPEED: FAILED
    # outside GUIDED/AUTO, in GUIDED airspeed within AIRSPEED_MIN..MAX ACCEPTED
    t = _target(target_factory, kind)
    t.airborne()
    assert t.command_long(400, 0.0, 0.0) == FAILED
    assert t.command_long(178, 0, 25.0, -1) == FAILED  # LOITER
    t.set_mode("GUIDED")
    # handle_command_int_do_reposition: a location Location::sanitize changes is DENIED
    # (lat = lon = 0 "here", relative altitude 0 "this altitude"), the mode stays
    lat, lon = _latlon(500.0, 0.0)
    rel = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert t.command_int(192, rel, -1, 1, 0, 0, 0, 0, 80.0) == DENIED
    assert t.command_int(192, rel, -1, 1, 0, 0, lat, lon, 0.0) == DENIED
    assert t.command_long(178, 0, 25.0, -1) == ACCEPTED
    assert t.command_long(178, 0, 99.0, -1) == FAILED
    assert t.command_long(17) == ACCEPTED  # NAV_LOITER_UNLIM: LOITER
    t.heartbeat_msg(lambda m: m.custom_mode == t.custom_mode("LOITER"), t.wall(2.0))


@pytest.mark.parametrize("kind", ["sim", REAL])
def test_set_attitude_target_rolls_the_plane_in_guided_for_3_s(
        target_factory: Callable[..., Target], kind: str) -> None:
    # GCS_MAVLink_Plane.cpp handle_set_attitude_target (GUIDED only) and
    # ModeGuided::update: a roll from SET_ATTITUDE_TARGET is flown ahead of a heading
    # override while messages come (3 s hold); afterwards the override takes over again
    t = _target(target_factory, kind)
    _guided(t)
    assert t.command_long(43002, 0, 0.0, 10.0) == ACCEPTED  # course north
    _fly(t, 25.0)
    roll = math.radians(30.0)
    q = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]  # roll right, level

    def send() -> None:
        t.send(mav.MAVLink_set_attitude_target_message(0, t.sysid, 1, 0b01000111, q,
                                                       0.0, 0.0, 0.0, 0.5))
    gps = _fly(t, 10.0, send, every_wall_s=0.05)
    turned = (_course_deg(gps[-1]) - _course_deg(gps[len(gps) // 2]) + 180.0) % 360.0 - 180.0
    assert turned < -30.0  # clockwise (right) while the roll is commanded, not north
    gps = _fly(t, 30.0)
    assert abs(_course_deg(gps[-1]) - 90.0) < 10.0  # the heading override again: north
