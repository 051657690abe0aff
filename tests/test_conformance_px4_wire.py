"""Conformance, PX4 1.16 fixed-wing, wire level: scripted exchanges through the harness
(``tests/conformance.py``) against the px4 personality, and against a user's real PX4
SITL with ``-m real_sitl``. Each test names the source (PX4 v1.16
``src/modules/mavlink/mavlink_receiver.cpp``, ``mavlink_main.cpp``,
``mavlink_parameters.cpp``) or the observation (``AUTOPILOT_FACTS.md``) it checks.
"""

from __future__ import annotations

import asyncio
import math
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from tests.conformance import NAN, Target
from tests.sim_fixtures import free_port_block, sim_process, until

pytestmark = pytest.mark.timeout(60)

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
LOITER = (4 << 16) | (3 << 24)
OFFBOARD = 6 << 16
LPN_POSITION_ONLY = 0b110111111000  # x, y, z only (3576)
LPN_VELOCITY_ONLY = 0b110111000111  # vx, vy, vz only (3527)


def _setpoint_local(t: Target, frame: int, mask: int, xyz: tuple[float, float, float] = (
        0.0, 0.0, 0.0), vel: tuple[float, float, float] = (0.0, 0.0, 0.0),
        component: int = 1) -> None:
    t.send(mav.MAVLink_set_position_target_local_ned_message(
        0, t.sysid, component, frame, mask, *xyz, *vel, 0, 0, 0, 0, 0))


def _bytewise_int(value: float) -> int:
    return int(struct.unpack("<i", struct.pack("<f", value))[0])


def _bytewise_float(value: int) -> float:
    return float(struct.unpack("<f", struct.pack("<i", value))[0])


# ---------------------------------------------------------------- commands, addressing


def test_broadcast_commands_are_answered_failed_and_do_nothing(px4_target: Target) -> None:
    """evaluate_target_ok: target_system must be PX4's own id (only 519 / 520 may be
    broadcast); anything else is acknowledged FAILED and not executed."""
    t = px4_target
    t.wait_armable()
    assert t.command_acks(400, 1.0, 0.0, target=0) == [FAILED]
    assert t.command_acks(176, 1.0, 1.0, 0.0, target=0) == [FAILED]  # MANUAL
    hb = t.heartbeat_msg(fresh=True)
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode != 1 << 16
    # the two legacy requests are taken as broadcasts: AUTOPILOT_VERSION comes
    t.clear()
    assert t.command_acks(520, 1.0, target=0) == [ACCEPTED]
    assert [m for m in t.received if m.get_type() == "AUTOPILOT_VERSION"]


def test_broadcast_request_message_gets_no_ack(px4_target: Target) -> None:
    """Observed on PX4 1.16.2 SITL (AUTOPILOT_FACTS): REQUEST_MESSAGE with target_system 0
    gets no COMMAND_ACK (and no AUTOPILOT_VERSION); addressed, it is answered."""
    t = px4_target
    t.start()
    t.clear()
    assert t.command_acks(512, 148.0, target=0, window_s=1.0) == []
    assert not [m for m in t.received if m.get_type() == "AUTOPILOT_VERSION"]
    assert t.command_acks(512, 148.0) == [ACCEPTED]


def test_command_to_another_component_is_failed(px4_target: Target) -> None:
    """evaluate_target_ok: target_component must be the autopilot's (1) or 0 (all)."""
    t = px4_target
    t.wait_armable()
    assert t.command_acks(400, 1.0, 0.0, component=25) == [FAILED]
    assert not t.heartbeat_msg(fresh=True).base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert t.command_acks(512, 148.0, component=0) == [ACCEPTED]


def test_set_mode_message_is_acknowledged_as_do_set_mode(px4_target: Target) -> None:
    """handle_message_set_mode turns SET_MODE into VEHICLE_CMD_DO_SET_MODE, which
    commander acknowledges (command 176); any mode is accepted while disarmed, OFFBOARD
    too (AUTOPILOT_FACTS)."""
    t = px4_target
    t.wait_armable()
    t.clear()
    t.send(mav.MAVLink_set_mode_message(t.sysid, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                        OFFBOARD))
    ack = t.wait_for("COMMAND_ACK", lambda m: m.command == 176)
    assert ack.result == ACCEPTED
    assert (ack.target_system, ack.target_component) == (255, 190)
    t.heartbeat_msg(lambda m: m.custom_mode == OFFBOARD)


def test_arm_disarm_param1_is_rounded_as_commander_does(px4_target: Target) -> None:
    """Commander.cpp: ``arming_action = static_cast<int8_t>(lroundf(cmd.param1))``, so 0.6
    arms and 0.4 disarms; 1.5 rounds to 2: "Unsupported ARM_DISARM param", no ACK (as
    param1 = 2 on 1.16.2 SITL, AUTOPILOT_FACTS)."""
    t = px4_target
    t.wait_armable()
    assert t.command_long(400, 0.6, 0.0) == ACCEPTED
    t.heartbeat_msg(lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, fresh=True)
    assert t.command_acks(400, 1.5, 0.0) == []
    assert t.heartbeat_msg(fresh=True).base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert t.command_long(400, 0.4, 0.0) == ACCEPTED
    t.heartbeat_msg(lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, fresh=True)


def test_do_set_mode_unknown_modes_and_base_modes_as_commander(px4_target: Target) -> None:
    """Commander.cpp VEHICLE_CMD_DO_SET_MODE: an unknown custom main mode leaves the mode
    as it is and is ACCEPTED (TRANSITION_NOT_CHANGED, never DENIED); an AUTO sub mode with
    no case (7) is TEMPORARILY_REJECTED ("Unsupported auto mode"); without the custom
    flag the base-mode flags choose (manual input + stabilize -> STABILIZED)."""
    t = px4_target
    t.wait_armable()
    before = t.heartbeat_msg(fresh=True).custom_mode
    assert t.command_acks(176, 1, 99, 0) == [ACCEPTED, ACCEPTED]
    assert t.command_acks(176, 1, 4, 7) == [ACCEPTED, TEMP_REJECTED]
    assert t.heartbeat_msg(fresh=True).custom_mode == before
    assert t.command_long(176, mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                          | mav.MAV_MODE_FLAG_STABILIZE_ENABLED, 0, 0) == ACCEPTED
    t.heartbeat_msg(lambda m: m.custom_mode == 7 << 16, t.wall(2.0))


@pytest.mark.parametrize("firmware,first", [("1.16", [ACCEPTED]), ("1.15", [])])
def test_do_set_mode_is_answered_twice_on_1_16(target_factory, firmware: str,  # type: ignore[no-untyped-def]
                                               first: list[int]) -> None:
    """1.16.2 SITL (AUTOPILOT_FACTS): DO_SET_MODE gets ACCEPTED at once (mavlink_receiver's
    handler, PR #24704; removed by PR #27343 after 1.16.2), then commander's verdict:
    OFFBOARD in the air with no setpoints -> ACCEPTED, TEMPORARILY_REJECTED; AUTO.LOITER
    -> ACCEPTED twice. 1.15 has no such handler: commander's answer only. The SET_MODE
    message is answered once (commander)."""
    t = target_factory("px4", sim_args=("--firmware", firmware))
    t.airborne()
    assert t.command_acks(176, *t.do_set_mode_params("OFFBOARD")) == first + [TEMP_REJECTED]
    assert t.command_acks(176, *t.do_set_mode_params("AUTO.LOITER")) == first + [ACCEPTED]
    t.clear()
    t.send(mav.MAVLink_set_mode_message(t.sysid, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                        LOITER))
    t.sleep(1.5)
    assert [m.result for m in t.received if m.get_type() == "COMMAND_ACK"] == [ACCEPTED]


# ---------------------------------------------------------------- message intervals


def test_set_message_interval_fails_non_zero_finite_reserved_params(
        px4_target: Target) -> None:
    """PX4 1.16 MAV_CMD_SET_MESSAGE_INTERVAL: params 3, 4 and 7 must be 0 or NaN (NaN is
    what MAVSDK sends: accepted), a non-zero finite value is FAILED."""
    t = px4_target
    t.start()
    assert t.command_long(511, 30, 200_000, 1.0) == FAILED
    assert t.command_long(511, 30, 200_000, NAN, 2.0) == FAILED
    assert t.command_long(511, 30, 200_000, 0, 0, 0, 0, 5.0) == FAILED
    assert t.command_long(511, 30, 200_000) == ACCEPTED  # params 3..7 NaN
    assert t.command_long(511, 30, 200_000, 0, 0, 0, 0, 0) == ACCEPTED


def test_set_message_interval_unknown_message_and_heartbeat_fail(px4_target: Target) -> None:
    """set_message_interval returns PX4_ERROR (-> FAILED) for HEARTBEAT and for a
    message id it has no stream for."""
    t = px4_target
    t.start()
    assert t.command_long(511, 0, 1_000_000, 0, 0, 0, 0, 0) == FAILED
    assert t.command_long(511, 9999, 1_000_000, 0, 0, 0, 0, 0) == FAILED


def test_any_negative_interval_stops_the_stream_and_zero_restores_it(
        px4_target: Target) -> None:
    """set_message_interval: interval < 0 stops the stream (not only -1), 0 restores
    the link's default rate (ATTITUDE 100 Hz on the onboard link)."""
    t = px4_target
    t.start()
    assert t.command_long(511, 30, -5, 0, 0, 0, 0, 0) == ACCEPTED
    assert t.rate_hz("ATTITUDE", 2.0) == 0.0
    assert t.command_long(511, 30, 0, 0, 0, 0, 0, 0) == ACCEPTED
    assert t.rate_hz("ATTITUDE", 2.0) == pytest.approx(100.0, rel=0.2)


@pytest.mark.parametrize("msg_id,kind", [(31, "ATTITUDE_QUATERNION"), (141, "ALTITUDE"),
                                         (147, "BATTERY_STATUS"), (331, "ODOMETRY")])
def test_common_messages_are_sent_before_the_ack(px4_target: Target, msg_id: int,
                                                 kind: str) -> None:
    """handle_request_message_command sends the message, then the ACK ACCEPTED; the same
    order for GET_MESSAGE_INTERVAL (MESSAGE_INTERVAL first). PX4 streams these on the
    onboard link (mavlink_main.cpp), so it can send them."""
    t = px4_target
    t.start()
    for command, reply in ((512, kind), (510, "MESSAGE_INTERVAL")):
        t.poll(0.0)
        start = len(t.received)
        assert t.command_long(command, msg_id) == ACCEPTED
        after = [m.get_type() for m in t.received[start:]]
        ack_at = after.index("COMMAND_ACK")
        assert reply in after[:ack_at], (command, after)


def test_new_messages_agree_with_position_and_attitude(target_factory) -> None:  # type: ignore[no-untyped-def]
    """The messages PX4 streams on the onboard link carry one state: ODOMETRY (LOCAL_NED,
    body-frame velocity) = LOCAL_POSITION_NED position and speed, its quaternion and
    ATTITUDE_QUATERNION = ATTITUDE's Euler angles (ZYX), ALTITUDE relative / AMSL =
    GLOBAL_POSITION_INT. Simulator only: it pairs messages of the same dynamics step."""
    t = target_factory("px4")
    t.airborne()  # loitering: banked, turning
    for msg_id in (30, 31, 32, 33, 141, 331):
        assert t.command_long(511, msg_id, 10_000, 0, 0, 0, 0, 0) == ACCEPTED
    t.sleep(0.5)
    start = len(t.received)
    t.sleep(2.0)

    def by_ms(kind: str) -> dict[int, mav.MAVLink_message]:
        return {int(m.time_boot_ms if hasattr(m, "time_boot_ms") else m.time_usec // 1000): m
                for m in t.received[start:] if m.get_type() == kind}

    att, aq, lpn = by_ms("ATTITUDE"), by_ms("ATTITUDE_QUATERNION"), by_ms("LOCAL_POSITION_NED")
    gpi, alt, odo = by_ms("GLOBAL_POSITION_INT"), by_ms("ALTITUDE"), by_ms("ODOMETRY")
    common = sorted(set(att) & set(aq) & set(lpn) & set(gpi) & set(alt) & set(odo))
    assert len(common) > 50
    for ms in common:
        a, p, o = att[ms], lpn[ms], odo[ms]
        assert (o.x, o.y, o.z) == pytest.approx((p.x, p.y, p.z), abs=1e-3)
        assert math.hypot(o.vx, o.vy, o.vz) == pytest.approx(math.hypot(p.vx, p.vy, p.vz),
                                                             abs=1e-3)
        assert o.frame_id == mav.MAV_FRAME_LOCAL_NED and o.child_frame_id == \
            mav.MAV_FRAME_BODY_FRD
        for q in ((aq[ms].q1, aq[ms].q2, aq[ms].q3, aq[ms].q4), tuple(o.q)):
            assert math.fsum(v * v for v in q) == pytest.approx(1.0, abs=1e-5)  # a rotation
            w, x, y, z = q
            roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
            pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
            yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
            assert (roll, pitch) == pytest.approx((a.roll, a.pitch), abs=1e-4)
            assert math.remainder(yaw - a.yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-4)
        # forward flight: the body-frame velocity points along the nose (x), no sideslip
        assert o.vx > 0.9 * math.hypot(o.vx, o.vy, o.vz)
        assert alt[ms].altitude_relative == pytest.approx(gpi[ms].relative_alt / 1000, abs=2e-3)
        assert alt[ms].altitude_amsl == pytest.approx(gpi[ms].alt / 1000, abs=2e-3)
    assert any(abs(att[ms].roll) > 0.1 for ms in common)  # it was banked: a real check


def test_request_data_stream_is_ignored(px4_target: Target) -> None:
    """PX4 has no REQUEST_DATA_STREAM handler: stopping all streams that way changes
    nothing (only SET_MESSAGE_INTERVAL sets rates)."""
    t = px4_target
    t.send(mav.MAVLink_request_data_stream_message(t.sysid, 1, 0, 0, 0))
    t.sleep(0.5)
    assert t.rate_hz("GLOBAL_POSITION_INT", 2.0) == pytest.approx(50.0, rel=0.2)


def test_onboard_link_streams_at_its_default_rates(px4_target: Target) -> None:
    """mavlink_main.cpp MAVLINK_MODE_ONBOARD (SITL port 14540 + i, AUTOPILOT_FACTS):
    ATTITUDE 100 Hz, GLOBAL_POSITION_INT 50 Hz, LOCAL_POSITION_NED 30 Hz, unasked."""
    t = px4_target
    t.start()
    t.sleep(0.5)
    expected = {"ATTITUDE": 100.0, "GLOBAL_POSITION_INT": 50.0, "LOCAL_POSITION_NED": 30.0}
    assert t.rates_hz(tuple(expected), 3.0) == pytest.approx(expected, rel=0.2)


def test_gcs_link_streams_at_normal_mode_rates(target_factory) -> None:  # type: ignore[no-untyped-def]
    """``swarm-sim --link gcs``: MAVLINK_MODE_NORMAL rates (ATTITUDE 15, GLOBAL_POSITION_INT
    5, LOCAL_POSITION_NED 1 Hz), as PX4 SITL's GCS link on 14550 (simulator option)."""
    t = target_factory("px4", sim_args=("--link", "gcs"))
    t.start()
    t.sleep(0.5)
    expected = {"ATTITUDE": 15.0, "GLOBAL_POSITION_INT": 5.0, "LOCAL_POSITION_NED": 1.0}
    assert t.rates_hz(tuple(expected), 6.0) == pytest.approx(expected, rel=0.25)


# ---------------------------------------------------------------- status messages


def test_sys_status_prearm_check_and_heartbeat_fields(px4_target: Target) -> None:
    """SYS_STATUS carries MAV_SYS_STATUS_PREARM_CHECK, healthy once armable (MAVSDK's
    is_armable); HEARTBEAT as PX4's get_mavlink_mode_state fills it for fixed-wing:
    MANUAL = custom | manual input, AUTO.LOITER = custom | auto | guided | stabilize,
    system_status STANDBY disarmed, ACTIVE armed."""
    t = px4_target
    st = t.wait_armable()
    assert st.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
    t.set_mode("MANUAL")
    hb = t.heartbeat_msg(lambda m: m.custom_mode == 1 << 16)
    assert hb.base_mode == 1 | 64
    assert hb.system_status == mav.MAV_STATE_STANDBY
    t.set_mode("AUTO.LOITER")
    t.arm()
    hb = t.heartbeat_msg(lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.base_mode == 1 | 4 | 8 | 16 | 128
    assert hb.system_status == mav.MAV_STATE_ACTIVE


def test_autopilot_version_capabilities_are_px4s(px4_target: Target) -> None:
    """Mavlink::send_autopilot_capabilities: bytewise parameters, COMMAND_INT, MAVLink 2,
    SET_POSITION_TARGET_LOCAL_NED; no C-cast and no SET_POSITION_TARGET_GLOBAL_INT bit."""
    t = px4_target
    t.start()
    assert t.command_long(512, 148) == ACCEPTED
    caps = t.wait_for("AUTOPILOT_VERSION").capabilities
    for bit in (mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT, mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
                mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED):
        assert caps & bit, bit
    assert not caps & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert not caps & mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT


# ---------------------------------------------------------------- parameters


def test_int32_parameters_travel_bytewise(px4_target: Target) -> None:
    """mavlink_parameters.cpp: an INT32 parameter's bytes sit in param_value
    (COM_DL_LOSS_T default 10 reads 1.4e-44 as a float); a PARAM_SET whose type is not
    the parameter's is dropped silently; INT32 PARAM_SET is decoded bytewise."""
    t = px4_target
    pv = t.param_get("COM_DL_LOSS_T")
    assert pv.param_type == mav.MAV_PARAM_TYPE_INT32
    assert _bytewise_int(pv.param_value) == 10
    assert t.param_set("COM_DL_LOSS_T", 12.0, mav.MAV_PARAM_TYPE_REAL32) is None
    assert _bytewise_int(t.param_get("COM_DL_LOSS_T").param_value) == 10
    pv = t.param_set("COM_DL_LOSS_T", _bytewise_float(12), mav.MAV_PARAM_TYPE_INT32)
    assert pv is not None and _bytewise_int(pv.param_value) == 12
    # REAL32 parameters stay plain floats
    pv = t.param_get("FW_AIRSPD_TRIM")
    assert pv.param_type == mav.MAV_PARAM_TYPE_REAL32 and 1.0 < pv.param_value < 1000.0


def test_failsafe_and_navigation_defaults_as_px4(px4_target: Target) -> None:
    """Parameter defaults (issue 7 items 5, 14; commander_params.c, navigator_params.c,
    rtl_params.c, mission_params.c): COM_OF_LOSS_T 1 s, COM_OBL_RC_ACT 0 (Position),
    NAV_DLL_ACT 0 (off), COM_DL_LOSS_T 10 s (INT32s bytewise), NAV_LOITER_RAD 80 m,
    RTL_RETURN_ALT 60 m, MIS_TAKEOFF_ALT 2.5 m."""
    t = px4_target
    ints = {name: _bytewise_int(t.param_get(name).param_value)
            for name in ("COM_OBL_RC_ACT", "NAV_DLL_ACT", "COM_DL_LOSS_T")}
    assert ints == {"COM_OBL_RC_ACT": 0, "NAV_DLL_ACT": 0, "COM_DL_LOSS_T": 10}
    reals = {name: t.param_get(name).param_value for name in (
        "COM_OF_LOSS_T", "NAV_LOITER_RAD", "RTL_RETURN_ALT", "MIS_TAKEOFF_ALT")}
    assert reals == pytest.approx({"COM_OF_LOSS_T": 1.0, "NAV_LOITER_RAD": 80.0,
                                   "RTL_RETURN_ALT": 60.0, "MIS_TAKEOFF_ALT": 2.5})


def test_external_arming_never_skips_the_checks(target_factory) -> None:  # type: ignore[no-untyped-def]
    """Commander.cpp: ``arm(reason, cmd.from_external || !forced)`` — a MAVLink arm with
    the force value 21196 still runs the checks: TEMPORARILY_REJECTED while not armable
    (here SIM_ARM_DELAY 20 s, as PX4 SITL is for 4.5 s after boot). Simulator only."""
    t = target_factory("px4", vehicle={"params": {"SIM_ARM_DELAY": 20.0}})
    t.start()
    assert t.command_long(400, 1, 21196) == TEMP_REJECTED
    assert t.command_long(400, 1, 0) == TEMP_REJECTED
    assert not t.heartbeat_msg(fresh=True).base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED


def test_parameter_requests_need_the_exact_system_id(px4_target: Target) -> None:
    """mavlink_parameters.cpp answers PARAM_REQUEST_READ / LIST only when target_system is
    its own id: a broadcast (0) gets nothing."""
    t = px4_target
    assert t.param_get("FW_AIRSPD_TRIM", target=0, timeout_s=1.0) is None
    assert t.param_get("FW_AIRSPD_TRIM") is not None


# ---------------------------------------------------------------- setpoint frames


def test_setpoint_frames_px4_drops_do_not_count_for_offboard(px4_target: Target) -> None:
    """handle_message_set_position_target_local_ned takes LOCAL_NED and BODY_NED only
    (and target_component 0 or 1); a dropped setpoint does not make OFFBOARD available
    (in the air: TEMPORARILY_REJECTED), one taken setpoint does (offboardCheck.cpp:
    younger than COM_OF_LOSS_T, AUTOPILOT_FACTS)."""
    t = px4_target
    t.airborne()
    for frame, component in ((mav.MAV_FRAME_LOCAL_OFFSET_NED, 1),
                             (mav.MAV_FRAME_BODY_OFFSET_NED, 1), (mav.MAV_FRAME_BODY_FRD, 1),
                             (mav.MAV_FRAME_LOCAL_NED, 25)):
        _setpoint_local(t, frame, LPN_POSITION_ONLY, (300.0, 0.0, -100.0),
                        component=component)
        assert t.command_acks(176, 1, 6, 0, window_s=1.0)[-1:] == [TEMP_REJECTED], frame
    _setpoint_local(t, mav.MAV_FRAME_LOCAL_NED, LPN_POSITION_ONLY, (300.0, 0.0, -100.0))
    assert t.command_acks(176, 1, 6, 0, window_s=0.5)[:1] == [ACCEPTED]
    t.heartbeat_msg(lambda m: m.custom_mode == OFFBOARD, timeout_s=t.wall(3.0))


def test_setpoint_body_ned_is_taken_global_frames_5_6_11_only(px4_target: Target) -> None:
    """BODY_NED (velocity rotated by the yaw) is a taken frame, so is GLOBAL_INT
    (5, 6, 11); the non-int global frames (0, 3, 10) are dropped."""
    t = px4_target
    t.airborne()
    for frame in (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                  mav.MAV_FRAME_GLOBAL_TERRAIN_ALT):
        t.send(mav.MAVLink_set_position_target_global_int_message(
            0, t.sysid, 1, frame, LPN_POSITION_ONLY, 473_977_420, 85_455_940, 100.0,
            0, 0, 0, 0, 0, 0, 0, 0))
        assert t.command_acks(176, 1, 6, 0, window_s=1.0)[-1:] == [TEMP_REJECTED], frame
    t.send(mav.MAVLink_set_position_target_global_int_message(
        0, t.sysid, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, LPN_POSITION_ONLY,
        473_977_420, 85_455_940, 100.0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert t.command_acks(176, 1, 6, 0, window_s=0.5)[:1] == [ACCEPTED]
    t.heartbeat_msg(lambda m: m.custom_mode == OFFBOARD, timeout_s=t.wall(3.0))
    t.set_mode("AUTO.LOITER")
    t.sleep(3.0)  # the global setpoint is older than COM_OF_LOSS_T (1 s) now
    assert t.command_acks(176, 1, 6, 0, window_s=1.0)[-1:] == [TEMP_REJECTED]
    _setpoint_local(t, mav.MAV_FRAME_BODY_NED, LPN_VELOCITY_ONLY, vel=(15.0, 0.0, 0.0))
    assert t.command_acks(176, 1, 6, 0, window_s=0.5)[:1] == [ACCEPTED]


def _stream_body(t: Target, vel: tuple[float, float, float], sim_s: float) -> list[float]:
    """BODY_NED velocity setpoints at 10 Hz (simulated) for ``sim_s``; the courses flown
    (deg from north) as LOCAL_POSITION_NED reports them."""
    t.poll(0.0)
    start = len(t.received)
    for _ in range(int(sim_s * 10)):
        _setpoint_local(t, mav.MAV_FRAME_BODY_NED, LPN_VELOCITY_ONLY, vel=vel)
        t.sleep(0.1)
    return [math.degrees(math.atan2(m.vy, m.vx)) for m in t.received[start:]
            if m.get_type() == "LOCAL_POSITION_NED"]


def test_body_ned_velocity_is_rotated_by_the_yaw(target_factory) -> None:  # type: ignore[no-untyped-def]
    """BODY_NED velocity is rotated by the yaw at receipt (mavlink_receiver.cpp). PX4
    1.14 flew velocity-only setpoints as course (issue 7 item 1), so the rotation shows
    in the track: 'forward' keeps the course whatever it is, 'right' turns right (unrotated,
    as NED, they would fly north and east). Simulator only (--firmware 1.14)."""
    t = target_factory("px4", sim_args=("--firmware", "1.14"))
    t.airborne("POSCTL")  # straight and level
    t.clear()
    yaw = math.degrees(t.wait_for("ATTITUDE").yaw)
    assert abs(math.remainder(yaw, 360.0)) > 30.0  # not north: forward != north here
    _setpoint_local(t, mav.MAV_FRAME_BODY_NED, LPN_VELOCITY_ONLY, vel=(20.0, 0.0, 0.0))
    assert t.command_acks(176, 1, 6, 0, window_s=0.3)[:1] == [ACCEPTED]
    forward = _stream_body(t, (20.0, 0.0, 0.0), 8.0)
    assert all(abs(math.remainder(c - yaw, 360.0)) < 5.0 for c in forward)
    right = _stream_body(t, (0.0, 20.0, 0.0), 4.0)
    steps = [math.remainder(b - a, 360.0) for a, b in zip(right, right[1:], strict=False)]
    assert all(d >= -0.5 for d in steps)  # never left (counter-clockwise)
    assert math.fsum(steps) > 30.0  # and turning right, chasing 'right of the nose'


# ---------------------------------------------------------------- MAVSDK


def test_mavsdk_is_armable_then_canonical_offboard_example_on_the_ground() -> None:
    """MAVSDK-Python's offboard example: wait until armable, arm, one set_velocity_ned,
    then offboard.start() -> OFFBOARD (real PX4 1.16: one setpoint younger than
    COM_OF_LOSS_T is enough, AUTOPILOT_FACTS)."""
    from mavsdk.asyncio.mavsdk import Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
    from mavsdk.component_type import ComponentType

    port = free_port_block(1)

    async def example() -> None:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await mavsdk.first_autopilot(timeout_s=30.0)
            assert system is not None
            tel, action, offboard = TelemetryAsync(system), ActionAsync(system), \
                OffboardAsync(system)
            await until(tel.subscribe_health(), lambda h: h.is_armable, 20.0)
            await action.arm()
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await offboard.start()
            await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 10.0)

    with sim_process(["--vehicles", "1", "--speedup", "2",
                      "--mavlink", f"udpout:127.0.0.1:{port}"]):
        asyncio.run(example())
