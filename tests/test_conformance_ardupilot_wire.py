"""Conformance, ArduPlane 4.6 / 4.7, wire level: scripted exchanges through the harness
(``tests/conformance.py``) against the ardupilot-plane personality, and against a user's
real ArduPlane SITL with ``-m real_sitl``. Each test names the source (ArduPilot
``libraries/GCS_MAVLink/GCS_Common.cpp``, ``GCS_Param.cpp``,
``ArduPlane/GCS_MAVLink_Plane.cpp``) or the observation (``AUTOPILOT_FACTS.md``).
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from tests.conformance import NAN, Target
from tests.sim_fixtures import free_port_block, sim_process, until

pytestmark = pytest.mark.timeout(60)

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
MANUAL, LOITER, GUIDED = 0, 12, 15
SR_DEFAULT_STREAMS = ("SYS_STATUS", "GPS_RAW_INT", "GLOBAL_POSITION_INT", "ATTITUDE",
                      "VFR_HUD", "SYSTEM_TIME", "RAW_IMU", "EKF_STATUS_REPORT",
                      "BATTERY_STATUS")


def test_set_mode_message_changes_the_mode_without_an_ack(ardupilot_target: Target) -> None:
    """ArduPilot 4.6+: SET_MODE (message 11) changes the mode and sends no COMMAND_ACK;
    confirm it from HEARTBEAT (AUTOPILOT_FACTS, observed on 4.7 SITL)."""
    t = ardupilot_target
    t.wait_armable()
    t.clear()
    t.send(mav.MAVLink_set_mode_message(t.sysid, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                        MANUAL))
    t.heartbeat_msg(lambda m: m.custom_mode == MANUAL)
    t.sleep(1.0)
    assert not [m for m in t.received if m.get_type() == "COMMAND_ACK"]


def test_do_set_mode_without_the_custom_flag_is_denied(ardupilot_target: Target) -> None:
    """GCS_MAVLINK::_set_mode_common: only custom modes are taken; an unknown custom mode
    is FAILED (4.7 SITL: "No such mode"), a base mode without
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED is DENIED; the mode stays."""
    t = ardupilot_target
    t.wait_armable()
    before = t.heartbeat_msg(fresh=True).custom_mode
    assert t.command_long(176, 1, 99, 0) == FAILED
    assert t.command_long(176, mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED, MANUAL, 0) == DENIED
    assert t.heartbeat_msg(fresh=True).custom_mode == before


@pytest.mark.parametrize("firmware", ["4.6", "4.7"])
def test_set_message_interval_denies_a_non_zero_or_nan_param3(target_factory,  # type: ignore[no-untyped-def]
                                                              firmware: str) -> None:
    """GCS_Common.cpp 4.6+: SET_MESSAGE_INTERVAL param3 (response target) other than 0
    is DENIED, and NaN is not 0 (real 4.7 SITL aborts on NaN there: the simulator must
    answer and go on). param3 = 0 is ACCEPTED (observed)."""
    t = target_factory("ardupilot", firmware=firmware)
    t.start()
    assert t.command_long(511, 30, 200_000, 1, 0, 0, 0, 0) == DENIED
    assert t.command_long(511, 30, 200_000) == DENIED  # params 3..7 NaN, as MAVSDK sends
    assert t.command_long(511, 30, 200_000, 0, 0, 0, 0, 0) == ACCEPTED
    assert t.rate_hz("ATTITUDE", 3.0) == pytest.approx(5.0, rel=0.2)


def test_default_groups_stream_at_one_hertz_from_boot(ardupilot_target: Target) -> None:
    """ArduPlane's SRx_* defaults stream its groups at about 1 Hz without being asked
    (observed on SITL port 5760 at 1x and 5x, AUTOPILOT_FACTS)."""
    t = ardupilot_target
    t.start()
    t.sleep(0.5)
    start = len(t.received)
    rates = t.rates_hz(("ATTITUDE", "GLOBAL_POSITION_INT", "RAW_IMU"), 6.0)
    got = {m.get_type() for m in t.received[start:]}
    assert set(SR_DEFAULT_STREAMS) <= got, set(SR_DEFAULT_STREAMS) - got
    assert rates == pytest.approx(dict.fromkeys(rates, 1.0), rel=0.25)


def test_interval_zero_is_the_group_default_not_off(ardupilot_target: Target) -> None:
    """GCS_MAVLINK::set_message_interval: 0 means "reset to default rate" (the SRx rate,
    1 Hz), -1 stops it; a message id with no ap_message is DENIED."""
    t = ardupilot_target
    t.start()
    assert t.command_long(511, 30, -1, 0, 0, 0, 0, 0) == ACCEPTED
    assert t.rate_hz("ATTITUDE", 3.0) == 0.0
    assert t.command_long(511, 30, 0, 0, 0, 0, 0, 0) == ACCEPTED
    assert t.rate_hz("ATTITUDE", 6.0) == pytest.approx(1.0, rel=0.25)
    assert t.command_long(511, 9999, 100_000, 0, 0, 0, 0, 0) == DENIED


def test_extended_sys_state_and_home_position_are_in_no_stream_group(
        ardupilot_target: Target) -> None:
    """GCS_MAVLink_Plane.cpp STREAM_*_msgs hold neither EXTENDED_SYS_STATE nor
    HOME_POSITION: REQUEST_DATA_STREAM (all, 4 Hz) does not start them; it sets the
    groups' rates (ATTITUDE 4 Hz). SET_MESSAGE_INTERVAL can still ask for them."""
    t = ardupilot_target
    t.start()
    t.send(mav.MAVLink_request_data_stream_message(t.sysid, 1, 0, 4, 1))
    t.sleep(0.5)
    start = len(t.received)
    assert t.rate_hz("ATTITUDE", 4.0) == pytest.approx(4.0, rel=0.2)
    got = {m.get_type() for m in t.received[start:]}
    assert not got & {"EXTENDED_SYS_STATE", "HOME_POSITION"}
    assert t.command_long(511, 245, 500_000, 0, 0, 0, 0, 0) == ACCEPTED
    t.wait_for("EXTENDED_SYS_STATE", timeout_s=t.wall(2.0))


def test_request_message_unknown_failed_known_sent_before_the_ack(
        ardupilot_target: Target) -> None:
    """GCS_MAVLINK::handle_command_request_message: an id with no ap_message is FAILED;
    AUTOPILOT_VERSION (observed: answered, 4.7.0) comes before the ACK, with
    GCS_MAVLINK_Plane::capabilities (C-cast parameters, SET_POSITION_TARGET_GLOBAL_INT,
    COMMAND_INT, MAVLink 2; not bytewise, not LOCAL_NED)."""
    t = ardupilot_target
    t.start()
    assert t.command_long(512, 9999) == FAILED
    t.poll(0.0)
    start = len(t.received)
    assert t.command_long(512, 148) == ACCEPTED
    after = [m.get_type() for m in t.received[start:]]
    assert "AUTOPILOT_VERSION" in after[:after.index("COMMAND_ACK")]
    av = t.wait_for("AUTOPILOT_VERSION")
    caps = av.capabilities
    for bit in (mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
                mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT,
                mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT, mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
                mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT):
        assert caps & bit, bit
    assert not caps & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not caps & mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    assert av.flight_sw_version >> 24 == 4


def test_parameters_c_cast_index_minus_one_unknown_and_nan_dropped(
        ardupilot_target: Target) -> None:
    """GCS_Param.cpp: PARAM_VALUE carries the native type (FS_GCS_ENABL is an AP_Int8)
    with the value as a float (C-cast, AP_Param::set_float rounds 0.99 to 1); the
    answer to PARAM_SET has param_index -1; unknown names and NaN are dropped (no
    answer). FS_GCS_ENABL reads 0 (observed on 4.7 SITL)."""
    t = ardupilot_target
    pv = t.param_get("FS_GCS_ENABL")
    assert (pv.param_type, pv.param_value) == (mav.MAV_PARAM_TYPE_INT8, 0.0)
    assert pv.param_index >= 0
    pv = t.param_set("FS_GCS_ENABL", 0.995, mav.MAV_PARAM_TYPE_REAL32)
    assert pv is not None
    assert (pv.param_type, pv.param_value, pv.param_index) == (mav.MAV_PARAM_TYPE_INT8,
                                                               1.0, 0xFFFF)  # -1 as uint16
    assert t.param_set("NO_SUCH_PARAM", 1.0) is None
    assert t.param_set("FS_GCS_ENABL", NAN) is None
    assert t.param_get("FS_GCS_ENABL").param_value == 1.0


def test_heartbeat_base_mode_and_system_status_as_arduplane(ardupilot_target: Target) -> None:
    """GCS_MAVLINK_Plane::base_mode: custom mode | manual input (stick mixing) in every
    mode, + stabilize in FBWA-like modes, + guided in LOITER / GUIDED / RTL..., never
    AUTO; Plane::vehicle_system_status: STANDBY on the ground, ACTIVE when flying."""
    t = ardupilot_target
    t.wait_armable()
    t.set_mode("FBWA")
    hb = t.heartbeat_msg(lambda m: m.custom_mode == 5)
    assert hb.base_mode == 1 | 64 | 16
    assert hb.system_status == mav.MAV_STATE_STANDBY
    t.airborne("LOITER")
    hb = t.heartbeat_msg(lambda m: m.custom_mode == LOITER)
    assert hb.base_mode == 1 | 64 | 16 | 8 | 128
    assert hb.system_status == mav.MAV_STATE_ACTIVE


def test_sys_status_prearm_check_once_armable(target_factory) -> None:  # type: ignore[no-untyped-def]
    """SYS_STATUS has MAV_SYS_STATUS_PREARM_CHECK and EKF_STATUS_REPORT flows once
    armable (observed on 4.7 SITL); before (here SIM_ARM_DELAY 20 s, as EKFs settle)
    the bit is present but not healthy and arming is refused."""
    t = target_factory("ardupilot", vehicle={"params": {"SIM_ARM_DELAY": 20.0}})
    t.start()
    st = t.wait_for("SYS_STATUS")
    assert st.onboard_control_sensors_present & mav.MAV_SYS_STATUS_PREARM_CHECK
    assert not st.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
    assert t.command_long(400, 1, 0) != ACCEPTED
    t.wait_armable(timeout_s=t.wall(25.0))
    ekf = t.wait_for("EKF_STATUS_REPORT", timeout_s=t.wall(3.0))
    assert ekf.flags & (mav.EKF_ATTITUDE | mav.EKF_POS_HORIZ_ABS)
    assert t.command_long(400, 1, 0) == ACCEPTED


def test_failsafe_and_loiter_defaults_as_arduplane(ardupilot_target: Target) -> None:
    """Parameter defaults (issue 7 items 5, 14; ArduPlane Parameters.cpp, GCS_Common):
    FS_GCS_ENABL 0 (observed on 4.7 SITL), FS_LONG_ACTN 0 (Continue), MAV_GCS_SYSID 255
    (SYSID_MYGCS before 4.7), WP_LOITER_RAD 60 m."""
    t = ardupilot_target
    gcs_id = "MAV_GCS_SYSID" if t.firmware == "4.7" else "SYSID_MYGCS"
    got = {name: t.param_get(name).param_value
           for name in ("FS_GCS_ENABL", "FS_LONG_ACTN", gcs_id, "WP_LOITER_RAD")}
    assert got == {"FS_GCS_ENABL": 0.0, "FS_LONG_ACTN": 0.0, gcs_id: 255.0,
                   "WP_LOITER_RAD": 60.0}


def test_arming_is_forced_by_2989_or_21196(target_factory) -> None:  # type: ignore[no-untyped-def]
    """GCS_Common.cpp handle_command_component_arm_disarm: param2 2989 or 21196 arms
    without the arming checks; otherwise a not-armable plane (here SIM_ARM_DELAY 20 s, as
    4.7 SITL for ~23 s after boot) is FAILED. Simulator only."""
    t = target_factory("ardupilot", vehicle={"params": {"SIM_ARM_DELAY": 20.0}})
    t.start()
    assert t.command_long(400, 1, 0) == FAILED
    assert t.command_long(400, 1, 2989) == ACCEPTED
    t.heartbeat_msg(lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, fresh=True)
    assert t.command_long(400, 0, 0) == ACCEPTED  # on the ground: disarms
    assert t.command_long(400, 1, 21196) == ACCEPTED
    t.heartbeat_msg(lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, fresh=True)


def test_setpoint_local_frames_other_than_local_offset_ned_are_dropped(
        ardupilot_target: Target) -> None:
    """GCS_MAVLink_Plane.cpp handle_set_position_target_local_ned: only
    MAV_FRAME_LOCAL_OFFSET_NED, where -z is added to the target altitude; LOCAL_NED
    and body frames are dropped (the altitude holds)."""
    t = ardupilot_target
    t.airborne("GUIDED")
    z_only = 0b110111111000  # position (x, y, z); ArduPlane uses only z
    for frame in (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_FRD):
        t.send(mav.MAVLink_set_position_target_local_ned_message(
            0, t.sysid, 1, frame, z_only, 0, 0, -400.0, 0, 0, 0, 0, 0, 0, 0, 0))
    t.sleep(10.0)
    alt0 = t.relative_alt_m()
    assert abs(alt0 - 100.0) < 5.0
    t.send(mav.MAVLink_set_position_target_local_ned_message(
        0, t.sysid, 1, mav.MAV_FRAME_LOCAL_OFFSET_NED, z_only, 0, 0, -30.0,
        0, 0, 0, 0, 0, 0, 0, 0))
    t.sleep(25.0)
    assert t.relative_alt_m() == pytest.approx(130.0, abs=5.0)


def test_mavsdk_health_is_armable_on_the_arduplane_personality() -> None:
    """MAVSDK's ``health().is_armable`` reads SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK,
    which ArduPlane fills (4.7 SITL: present, healthy once armable): over TCP (SERIAL0's
    transport) MAVSDK sees the plane armable, then armed after ``action.arm()``."""
    import asyncio
    import socket

    from mavsdk.asyncio.mavsdk import Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.component_type import ComponentType
    port = free_port_block(1, socket.SOCK_STREAM)

    async def check() -> None:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"tcpout://127.0.0.1:{port}")
            system = await mavsdk.first_autopilot(timeout_s=30.0)
            assert system is not None
            tel = TelemetryAsync(system)
            await until(tel.subscribe_health(), lambda h: h.is_armable, 20.0)
            await ActionAsync(system).arm()
            assert await until(tel.subscribe_armed(), bool, 10.0) is True

    with sim_process(["--vehicles", "1", "--personality", "ardupilot-plane",
                      "--mavlink", f"tcpin:127.0.0.1:{port}"]):
        asyncio.run(check())
