"""The pure autopilot personalities flown in-process against the dynamics (no sockets)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from pymavlink.dialects.v20 import common

from sim_vehicle import dynamics
from sim_vehicle.dynamics import AirframeParams, Fleet
from sim_vehicle.personality import (
    ArduPlane,
    Autopilot,
    Cmd,
    Command,
    Frame,
    LandedState,
    MavResult,
    Px4,
    Setpoint,
    SimError,
    TrackState,
    VehicleConfig,
    acceleration_feedforward,
    heading_deg_to_chi,
    personality,
    velocity_to_track,
    wrap_pi,
)

NAN = math.nan
DT = 0.01


def _cmd(command: int, *params: float, frame: int | None = None) -> Command:
    p = list(params) + [NAN] * (7 - len(params))
    return Command(command=command, params=(p[0], p[1], p[2], p[3], p[4], p[5], p[6]),
                   frame=frame)


class Harness:
    """One autopilot over the real dynamics, stepped at 100 Hz."""

    def __init__(self, pers: str, x0: tuple[float, ...] = (0, 0, 150, 100, 0, 0), *,
                 airborne: bool = True, **config: object) -> None:
        self.x = np.array([x0], dtype=float)
        self.t = 0.0
        self.ap = Autopilot(VehicleConfig(sysid=1, **config), personality(pers),  # type: ignore[arg-type]
                            self.state(), airborne=airborne)
        self._airframe = self.ap.airframe
        self._fleet = Fleet.of([self._airframe])

    def state(self) -> TrackState:
        r = self.x[0]
        return TrackState(e_m=r[0], n_m=r[1], u_m=r[2], v_m_s=r[3], gamma_rad=r[4],
                          chi_rad=r[5])

    def fly(self, seconds: float, each: object = None) -> None:
        for _ in range(round(seconds / DT)):
            if callable(each):
                each(self)
            vc = np.array([self.ap.control(self.t, self.state())])
            if self.ap.airborne:
                if self.ap.airframe is not self._airframe:
                    self._airframe, self._fleet = self.ap.airframe, Fleet.of([self.ap.airframe])
                self.x = dynamics.step(self.x, vc, self._fleet, DT)
                if self.x[0, 2] <= 0 and self.x[0, 4] < 0:
                    self.ap.touchdown()
                    self.x[0, 2:5] = 0
            self.t += DT

    def command(self, command: int, *params: float, frame: int | None = None) -> MavResult:
        return self.ap.command(_cmd(command, *params, frame=frame), self.t)


def test_constants_are_mavlinks() -> None:
    assert [int(r) for r in MavResult] == [common.MAV_RESULT_ACCEPTED,
                                           common.MAV_RESULT_TEMPORARILY_REJECTED,
                                           common.MAV_RESULT_DENIED,
                                           common.MAV_RESULT_UNSUPPORTED,
                                           common.MAV_RESULT_FAILED]
    from pymavlink.dialects.v20 import ardupilotmega as apm

    for c in Cmd:
        assert getattr(apm, "MAV_CMD_" + c.name) == c.value
    for f in Frame:
        assert getattr(common, "MAV_FRAME_" + f.name) == f.value
    assert ArduPlane().mode_by_name("GUIDED").custom_mode == apm.PLANE_MODE_GUIDED
    assert ArduPlane().mode_by_name("LOITER").custom_mode == apm.PLANE_MODE_LOITER
    assert ArduPlane().mode_by_name("RTL").custom_mode == apm.PLANE_MODE_RTL
    assert Px4().mode_by_name("OFFBOARD").custom_mode == 6 << 16
    assert Px4().mode_by_name("AUTO.LOITER").custom_mode == (4 << 16) | (3 << 24)
    with pytest.raises(SimError, match="unknown personality"):
        personality("betaflight")


def test_velocity_setpoint_maps_to_track_command() -> None:
    v, g, chi = velocity_to_track((30.0, 40.0, 0.0))  # type: ignore[misc]
    assert (v, g) == (50.0, 0.0) and chi == pytest.approx(math.atan2(40, 30))
    v, g, chi = velocity_to_track((0.0, 0.0, -5.0))  # type: ignore[misc]
    assert g == pytest.approx(-math.pi / 2)
    assert velocity_to_track((0.0, 0.0, 0.0)) is None


@settings(max_examples=60, deadline=None)
@given(v=st.floats(20, 200), g=st.floats(-1.2, 1.2), chi=st.floats(-3.1, 3.1),
       a=st.tuples(*[st.floats(-20, 20)] * 3))
def test_acceleration_feedforward_is_c_inverse_w_inverse(
        v: float, g: float, chi: float, a: tuple[float, float, float]) -> None:
    cg, sg, cc, sc = math.cos(g), math.sin(g), math.cos(chi), math.sin(chi)
    W = np.array([[cg * cc, -v * sg * cc, -v * cg * sc],
                  [cg * sc, -v * sg * sc, v * cg * cc],
                  [sg, v * cg, 0.0]])
    expected = np.linalg.solve(W, a) / np.array([10.0, 5.0, 2.0])  # eq. (21)
    got = acceleration_feedforward((v, g, chi), a, (10.0, 5.0, 2.0))
    assert_allclose(got, expected, rtol=1e-9, atol=1e-9)


def test_heading_and_course_conventions() -> None:
    assert heading_deg_to_chi(0.0) == pytest.approx(math.pi / 2)  # north
    assert heading_deg_to_chi(90.0) == pytest.approx(0.0)  # east
    assert heading_deg_to_chi(180.0) == pytest.approx(-math.pi / 2)
    assert wrap_pi(-math.pi) == math.pi and wrap_pi(3 * math.pi) == pytest.approx(math.pi)


@pytest.mark.parametrize("pers", ["px4", "ardupilot-plane"])
def test_airborne_vehicle_boots_armed_and_loiters_on_a_circle(pers: str) -> None:
    h = Harness(pers)
    assert h.ap.armed and h.ap.mode.name == h.ap.personality.hold_mode
    radius = h.ap.loiter_radius_m
    centre = np.array([0.0, -radius])  # right of the track, course east
    dists = []
    h.fly(60.0, lambda h: dists.append(np.hypot(*(h.x[0, :2] - centre))))
    assert max(abs(d - radius) for d in dists[1000:]) < 0.05 * radius
    assert h.x[0, 2] == pytest.approx(150.0, abs=0.5)
    assert h.x[0, 3] == pytest.approx(100.0, abs=0.1)


def test_px4_offboard_requires_a_setpoint_stream_then_follows_it() -> None:
    h = Harness("px4")
    sp = Setpoint(position_enu_m=None, velocity_enu_m_s=(0.0, 120.0, 5.0),
                  acceleration_enu_m_s2=None)
    assert h.command(Cmd.DO_SET_MODE, 129, 6, 0) is MavResult.TEMPORARILY_REJECTED

    def stream(h: Harness) -> None:
        if round(h.t / DT) % 5 == 0:  # 20 Hz
            assert h.ap.setpoint(sp, h.t)

    h.fly(0.9, stream)
    assert h.command(Cmd.DO_SET_MODE, 129, 6, 0) is MavResult.TEMPORARILY_REJECTED
    h.fly(0.2, stream)
    assert h.command(Cmd.DO_SET_MODE, 129, 6, 0) is MavResult.ACCEPTED
    assert h.ap.mode.name == "OFFBOARD"
    h.fly(8.0, stream)  # turn north (at most pi / 0.6 s), then first-order settling
    v = dynamics.velocity(h.x)[0]
    assert_allclose(v, (0.0, 120.0, 5.0), atol=1e-3)
    # stop streaming: hold after COM_OF_LOSS_T
    t_last = h.t
    h.fly(0.95)
    assert h.ap.mode.name == "OFFBOARD"
    h.fly(0.1)
    assert h.ap.mode.name == "AUTO.LOITER"
    assert any("offboard lost" in t for _, t in h.ap.texts)
    assert h.t - t_last == pytest.approx(1.05, abs=0.011)


def test_px4_rejects_non_finite_and_out_of_range_setpoints() -> None:
    h = Harness("px4")
    for bad in (NAN, math.inf, 1e30):
        assert not h.ap.setpoint(Setpoint(position_enu_m=None, velocity_enu_m_s=(bad, 0, 0),
                                          acceleration_enu_m_s2=None), 0.0)
        assert not h.ap.setpoint(Setpoint(position_enu_m=(bad, 0, 0), velocity_enu_m_s=None,
                                          acceleration_enu_m_s2=None), 0.0)
    assert not h.ap.setpoint(Setpoint(position_enu_m=None, velocity_enu_m_s=None,
                                      acceleration_enu_m_s2=(1, 0, 0)), 0.0)


def test_parked_vehicle_arms_takes_off_and_holds_at_the_takeoff_altitude() -> None:
    h = Harness("px4", (0, 0, 0, 0, 0, 1.0), airborne=False)
    assert not h.ap.armed and h.ap.landed_state is LandedState.ON_GROUND
    assert h.command(Cmd.NAV_TAKEOFF, *[NAN] * 6, 80.0 + 0.0) is MavResult.DENIED  # disarmed
    assert h.command(Cmd.COMPONENT_ARM_DISARM, 1) is MavResult.ACCEPTED
    assert h.command(Cmd.NAV_TAKEOFF, *[NAN] * 6, 80.0) is MavResult.ACCEPTED  # AMSL, home 0
    assert h.ap.landed_state is LandedState.TAKEOFF
    h.fly(20.0)
    assert h.ap.mode.name == "AUTO.LOITER" and h.ap.landed_state is LandedState.IN_AIR
    assert h.x[0, 2] == pytest.approx(80.0, abs=1.0)
    assert h.command(Cmd.COMPONENT_ARM_DISARM, 0) is MavResult.DENIED  # in the air
    assert h.command(Cmd.NAV_LAND) is MavResult.ACCEPTED
    h.fly(60.0)
    assert not h.ap.airborne and not h.ap.armed and h.x[0, 2] == 0.0


def test_arm_delay_refuses_arming_until_settled() -> None:
    h = Harness("ardupilot-plane", (0, 0, 0, 0, 0, 0), airborne=False,
                param_overrides={"SIM_ARM_DELAY": 5.0})
    assert h.command(Cmd.COMPONENT_ARM_DISARM, 1) is MavResult.FAILED
    h.fly(5.1)
    assert h.command(Cmd.COMPONENT_ARM_DISARM, 1) is MavResult.ACCEPTED


def test_arduplane_guided_change_commands_failed_and_denied_cases() -> None:
    h = Harness("ardupilot-plane")
    # outside GUIDED -> FAILED
    assert h.command(Cmd.GUIDED_CHANGE_SPEED, 0, 120, 0) is MavResult.FAILED
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 0, 90, 10) is MavResult.FAILED
    assert h.command(Cmd.GUIDED_CHANGE_ALTITUDE, 0, 0, 0, 0, 0, 0, 200,
                     frame=Frame.GLOBAL_RELATIVE_ALT) is MavResult.FAILED
    assert h.command(Cmd.DO_SET_MODE, 1, 15) is MavResult.ACCEPTED
    # speed: out of AIRSPEED_MIN..MAX -> FAILED; not airspeed type / NaN -> DENIED
    assert h.command(Cmd.GUIDED_CHANGE_SPEED, 0, 200, 0) is MavResult.FAILED
    assert h.command(Cmd.GUIDED_CHANGE_SPEED, 1, 120, 0) is MavResult.DENIED
    assert h.command(Cmd.GUIDED_CHANGE_SPEED, 0, NAN, 0) is MavResult.DENIED
    # heading outside [0, 360) or bad type -> DENIED
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 0, 400, 10) is MavResult.DENIED
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 0, -1, 10) is MavResult.DENIED
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 5, 90, 10) is MavResult.DENIED
    # altitude 0 / -1 / unsupported frame -> DENIED
    for z, frame in ((0.0, 3), (-1.0, 3), (200.0, 1), (NAN, 3)):
        assert h.command(Cmd.GUIDED_CHANGE_ALTITUDE, 0, 0, 0, 0, 0, 0, z,
                         frame=frame) is MavResult.DENIED
    assert h.ap.mode.name == "GUIDED"  # refusals changed nothing
    # NaN in unused parameters is fine
    assert h.command(Cmd.GUIDED_CHANGE_SPEED, 0, 130, NAN) is MavResult.ACCEPTED
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 1, 180, 10) is MavResult.ACCEPTED
    assert h.command(Cmd.GUIDED_CHANGE_ALTITUDE, NAN, NAN, 0, NAN, NAN, NAN, 250.0,
                     frame=None) is MavResult.ACCEPTED  # COMMAND_LONG form: relative
    courses = []
    h.fly(40.0, lambda h: courses.append(h.x[0, 5]))
    chi_dot = np.abs(np.diff(np.unwrap(courses))) / DT
    # the turn is rate limited by the lateral acceleration: |chi_dot| <= a / v
    assert chi_dot.max() <= 10.0 / 100.0 * 1.05
    assert h.x[0, 5] == pytest.approx(-math.pi / 2, abs=1e-3)  # heading 180 = south
    assert h.x[0, 3] == pytest.approx(130.0, abs=1e-3)
    assert h.x[0, 2] == pytest.approx(250.0, abs=0.5)
    h.fly(100.0)  # the override never times out
    assert h.x[0, 5] == pytest.approx(-math.pi / 2, abs=1e-3)


def test_arduplane_heading_type_default_cancels_the_override() -> None:
    # ArduPlane's handle_command_int_guided_slew_commands: HEADING_TYPE_DEFAULT (4)
    # clears the heading override and returns ACCEPTED (the heading range is checked first)
    h = Harness("ardupilot-plane")
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 4, 0, 0) is MavResult.FAILED  # not GUIDED
    assert h.command(Cmd.DO_SET_MODE, 1, 15) is MavResult.ACCEPTED
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 0, 180, 10) is MavResult.ACCEPTED
    h.fly(40.0)
    assert h.x[0, 5] == pytest.approx(-math.pi / 2, abs=1e-3)  # holding course 180
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 4, 400, 0) is MavResult.DENIED
    assert h.ap._guided.chi_target is not None  # a refusal changed nothing
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 4, NAN, NAN) is MavResult.ACCEPTED
    assert h.ap._guided.chi_target is None and h.ap.mode.name == "GUIDED"
    courses: list[float] = []
    h.fly(20.0, lambda h: courses.append(h.x[0, 5]))
    # back to GUIDED's own loiter: the course turns away from the held 180 deg
    assert np.ptp(np.unwrap(courses)) > 1.0
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 4, 90, 0) is MavResult.ACCEPTED  # again: ok


@pytest.mark.parametrize("frame", [Frame.GLOBAL_TERRAIN_ALT, Frame.GLOBAL_TERRAIN_ALT_INT])
def test_arduplane_change_altitude_accepts_terrain_frames_as_relative(frame: Frame) -> None:
    h = Harness("ardupilot-plane", home_alt_m=400.0)
    assert h.command(Cmd.DO_SET_MODE, 1, 15) is MavResult.ACCEPTED
    assert h.command(Cmd.GUIDED_CHANGE_ALTITUDE, 0, 0, 0, 0, 0, 0, 250.0,
                     frame=frame) is MavResult.ACCEPTED
    h.fly(40.0)
    assert h.x[0, 2] == pytest.approx(250.0, abs=0.5)  # flat earth: above home, not AMSL


def test_arduplane_slow_altitude_rate_reproduces_the_observed_quirk() -> None:
    h = Harness("ardupilot-plane")
    assert h.command(Cmd.DO_SET_MODE, 1, 15) is MavResult.ACCEPTED
    assert h.command(Cmd.GUIDED_CHANGE_ALTITUDE, 0, 0, 3.0, 0, 0, 0, 250.0,
                     frame=Frame.GLOBAL_RELATIVE_ALT_INT) is MavResult.ACCEPTED
    h.fly(10.0)
    climb = (h.x[0, 2] - 150.0) / 10.0
    assert 0.05 < climb < 0.2  # ~0.1 m/s as SITL, not 3 m/s


def test_speed_slew_follows_the_commanded_acceleration() -> None:
    h = Harness("ardupilot-plane")
    h.command(Cmd.DO_SET_MODE, 1, 15)
    assert h.command(Cmd.GUIDED_CHANGE_SPEED, 0, 120, 2.0) is MavResult.ACCEPTED
    h.fly(5.0)
    assert h.x[0, 3] == pytest.approx(110.0, abs=0.5)  # 2 m/s^2 for 5 s, minus the lag
    h.fly(6.0)
    assert h.x[0, 3] == pytest.approx(120.0, abs=0.01)


def test_arduplane_companion_heartbeat_loss_failsafe() -> None:
    h = Harness("ardupilot-plane", param_overrides={"FS_LONG_TIMEOUT": 3.0})
    h.fly(10.0)  # never heard a companion: no failsafe
    assert h.ap.mode.name == "LOITER"
    h.command(Cmd.DO_SET_MODE, 1, 15)
    h.ap.companion_heartbeat(h.t)
    t_hb = h.t
    h.fly(2.9)
    assert h.ap.mode.name == "GUIDED"
    h.fly(0.2)
    assert h.ap.mode.name == "RTL"
    assert h.t - t_hb == pytest.approx(3.1, abs=0.011)
    h.fly(60.0)  # returns home and circles it at RTL_ALTITUDE
    assert np.hypot(*h.x[0, :2]) < 1.5 * h.ap.loiter_radius_m
    assert h.x[0, 2] == pytest.approx(h.ap.values["RTL_ALTITUDE"], abs=2.0)


def test_params_validate_and_change_the_dynamics() -> None:
    h = Harness("px4")
    assert h.ap.set_param("SIM_C1", 2.0) and h.ap.airframe.c1_per_s == 2.0
    assert not h.ap.set_param("SIM_C1", NAN)
    assert not h.ap.set_param("FW_AIRSPD_MIN", 500.0)  # above v_max: inconsistent
    assert not h.ap.set_param("NOPE", 1.0)
    assert h.ap.values["SIM_C1"] == 2.0 and h.ap.airframe.v_min_m_s == 40.0
    with pytest.raises(SimError, match="unknown parameter"):
        Harness("px4", param_overrides={"NOPE": 1.0})


@pytest.mark.parametrize("pers", ["px4", "ardupilot-plane"])
def test_unknown_and_nan_commands_never_change_state(pers: str) -> None:
    h = Harness(pers)
    mode, armed = h.ap.mode, h.ap.armed
    assert h.command(31337) is MavResult.UNSUPPORTED
    assert h.command(Cmd.DO_SET_MODE, NAN, NAN, NAN) is MavResult.DENIED
    assert h.command(Cmd.DO_SET_MODE, 1, 99999) is MavResult.DENIED
    assert h.command(Cmd.COMPONENT_ARM_DISARM, NAN) is MavResult.DENIED
    assert h.command(Cmd.COMPONENT_ARM_DISARM, 0.5) is MavResult.DENIED
    # ArduPlane answers FAILED for any speed its do_change_speed refuses (and outside
    # GUIDED); PX4 DENIED
    assert h.command(Cmd.DO_CHANGE_SPEED, 0, 1e9) is (
        MavResult.FAILED if pers == "ardupilot-plane" else MavResult.DENIED)
    assert h.command(Cmd.NAV_TAKEOFF, *[NAN] * 6, 1e30) is MavResult.DENIED
    assert (h.ap.mode, h.ap.armed) == (mode, armed)


def test_airframe_param_defaults_come_from_the_airframe() -> None:
    af = AirframeParams(v_min_m_s=15.0, v_max_m_s=35.0, c1_per_s=2.0)
    h = Harness("ardupilot-plane", (0, 0, 100, 25, 0, 0), airframe=af, cruise_m_s=25.0)
    assert h.ap.values["AIRSPEED_MIN"] == 15.0 and h.ap.values["AIRSPEED_MAX"] == 35.0
    assert h.ap.values["SIM_C1"] == 2.0 and h.ap.cruise_m_s == 25.0


def test_arduplane_position_target_moves_the_guided_point() -> None:
    h = Harness("ardupilot-plane")
    h.command(Cmd.DO_SET_MODE, 1, 15)
    target = (5000.0, 3000.0, 200.0)
    assert h.ap.setpoint(Setpoint(position_enu_m=target, velocity_enu_m_s=None,
                                  acceleration_enu_m_s2=None), h.t)
    h.fly(90.0)  # ~5.8 km at 100 m/s, then circling the point
    d = np.hypot(h.x[0, 0] - target[0], h.x[0, 1] - target[1])
    assert d == pytest.approx(h.ap.loiter_radius_m, rel=0.1)
    assert h.x[0, 2] == pytest.approx(200.0, abs=1.0)


_any_float = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 20))


@settings(max_examples=40, deadline=None)
@given(pers=st.sampled_from(["px4", "ardupilot-plane"]),
       commands=st.lists(st.tuples(
           st.one_of(st.sampled_from([int(c) for c in Cmd]), st.integers(0, 70000)),
           st.lists(_any_float, min_size=7, max_size=7),
           st.one_of(st.none(), st.integers(0, 20))), max_size=12),
       airborne=st.booleans())
def test_no_command_sequence_crashes_or_yields_a_non_finite_track_command(
        pers: str, commands: list[tuple[int, list[float], int | None]], airborne: bool) -> None:
    h = Harness(pers, (0, 0, 150, 100, 0, 0) if airborne else (0, 0, 0, 0, 0, 0),
                airborne=airborne)
    for command, params, frame in commands:
        p = [float(v) for v in params]
        result = h.ap.command(Command(command=command, params=(p[0], p[1], p[2], p[3], p[4],
                                                                p[5], p[6]), frame=frame),
                              h.t)
        assert isinstance(result, MavResult)
        h.fly(0.05)
        assert np.isfinite(h.x).all()
        assert all(math.isfinite(c) for c in h.ap.control(h.t, h.state()))


def test_px4_data_link_loss_action_is_configurable() -> None:
    h = Harness("px4", param_overrides={"NAV_DLL_ACT": 2.0, "COM_DL_LOSS_T": 2.0})
    h.ap.companion_heartbeat(h.t)
    h.fly(1.9)
    assert h.ap.mode.name == "AUTO.LOITER"
    h.fly(0.2)
    assert h.ap.mode.name == "AUTO.RTL"
    h.command(Cmd.DO_SET_MODE, 1, 4, 3)  # the operator takes over: no second trigger
    h.fly(5.0)
    assert h.ap.mode.name == "AUTO.LOITER"
    # default NAV_DLL_ACT = 0 (as PX4): nothing happens
    h = Harness("px4")
    h.ap.companion_heartbeat(h.t)
    h.fly(15.0)
    assert h.ap.mode.name == "AUTO.LOITER"


def test_arduplane_do_change_speed_is_failed_outside_guided_and_for_rejected_speeds() -> None:
    h = Harness("ardupilot-plane")
    cruise = h.ap.values["AIRSPEED_CRUISE"]
    # LOITER does not use it: FAILED, nothing changes
    assert h.command(Cmd.DO_CHANGE_SPEED, 0, cruise + 5) is MavResult.FAILED
    assert h.command(Cmd.DO_SET_MODE, 1, 15) is MavResult.ACCEPTED
    v_max = h.ap.airframe.v_max_m_s
    for p1, p2 in ((0, v_max + 1), (0, 0.0), (0, -1.0), (0, NAN), (NAN, cruise),
                   (3, cruise), (0, math.inf)):
        assert h.command(Cmd.DO_CHANGE_SPEED, p1, p2) is MavResult.FAILED, (p1, p2)
    assert h.ap._guided.speed_target is None
    assert h.command(Cmd.DO_CHANGE_SPEED, 0, cruise + 5) is MavResult.ACCEPTED
    assert h.ap._guided.speed_target == cruise + 5
    assert h.ap.values["AIRSPEED_CRUISE"] == cruise  # the parameter is not changed
    assert h.command(Cmd.DO_CHANGE_SPEED, 0, -2) is MavResult.ACCEPTED  # back to cruise
    assert h.ap._guided.speed_target is None
