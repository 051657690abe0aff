"""The pure autopilot personalities flown in-process against the dynamics (no sockets).

Each behaviour test names the autopilot source or the SITL observation it checks
(``AUTOPILOT_FACTS`` = /work/shared/AUTOPILOT_FACTS.md: PX4 1.16.2 and ArduPlane 4.7 SITL).
"""

from __future__ import annotations

import ast
import inspect
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common

from sim_vehicle import dynamics
from sim_vehicle.dynamics import AIRFRAME_PRESETS, AirframeParams, Fleet
from sim_vehicle.personality import (
    HEADING_TYPE_DEFAULT,
    MAV_TYPE_GCS,
    ArduPlane,
    Autopilot,
    Cmd,
    Command,
    Frame,
    LandedState,
    MavResult,
    ParamType,
    Px4,
    Setpoint,
    SimError,
    TrackState,
    VehicleConfig,
    heading_deg_to_chi,
    personality,
    wrap_pi,
)

NAN = math.nan
DT = 0.01
ARM, SET_MODE = Cmd.COMPONENT_ARM_DISARM, Cmd.DO_SET_MODE
OFFBOARD = (129, 6, 0)  # DO_SET_MODE params MAVSDK sends for PX4 OFFBOARD
GUIDED = (1, 15)


def _cmd(command: int, *params: float, frame: int | None = None,
         target: tuple[float, float, float] | None = None, via_int: bool = False) -> Command:
    p = list(params) + [NAN] * (7 - len(params))
    return Command(command=command, params=(p[0], p[1], p[2], p[3], p[4], p[5], p[6]),
                   frame=frame, target_enu_m=target, via_int=via_int)


def _preset_config(name: str) -> dict[str, object]:
    p = AIRFRAME_PRESETS[name]
    return {"airframe": p.airframe, "cruise_m_s": p.cruise_m_s}


class Harness:
    """One autopilot over the real dynamics, stepped at 100 Hz."""

    def __init__(self, pers: str, x0: tuple[float, ...] | None = None, *,
                 airborne: bool = True, preset: str = "paper", **config: object) -> None:
        cfg = {**_preset_config(preset), **config}
        if x0 is None:
            cruise = float(cfg["cruise_m_s"])  # type: ignore[arg-type]
            x0 = (0, 0, 150, cruise, 0, 0) if airborne else (0, 0, 0, 0, 0, 0)
        self.x = np.array([x0], dtype=float)
        self.t = 0.0
        self.ap = Autopilot(VehicleConfig(sysid=1, **cfg), personality(pers),  # type: ignore[arg-type]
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

    def command(self, command: int, *params: float, **kw: object) -> MavResult | None:
        return self.ap.command(_cmd(command, *params, **kw), self.t)  # type: ignore[arg-type]

    def setpoint(self, pos: tuple[float, float, float] | None = None,
                 vel: tuple[float, float, float] | None = None, *, frame: int = 1,
                 mask: int | None = None, z_up: float | None = None) -> bool:
        return self.ap.setpoint(Setpoint(position_enu_m=pos, velocity_enu_m_s=vel,
                                         acceleration_enu_m_s2=None, frame=frame,
                                         type_mask=mask, z_up_m=z_up), self.t)

    def course_deg(self) -> float:
        return math.degrees(self.x[0, 5])


def _stream(h: Harness, pos: tuple[float, float, float] | None,
            vel: tuple[float, float, float] | None, hz: float = 20.0) -> object:
    every = round(1.0 / hz / DT)

    def each(h: Harness) -> None:
        if round(h.t / DT) % every == 0:
            assert h.setpoint(pos, vel)
    return each


# ---------------------------------------------------------------------------
# constants and structure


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
    for t in ParamType:
        assert getattr(common, "MAV_PARAM_TYPE_" + t.name) == t.value
    assert HEADING_TYPE_DEFAULT == apm.HEADING_TYPE_DEFAULT == 2
    assert MAV_TYPE_GCS == common.MAV_TYPE_GCS
    assert ArduPlane().mode_by_name("GUIDED").custom_mode == apm.PLANE_MODE_GUIDED
    assert ArduPlane().mode_by_name("LOITER").custom_mode == apm.PLANE_MODE_LOITER
    assert ArduPlane().mode_by_name("RTL").custom_mode == apm.PLANE_MODE_RTL
    assert Px4().mode_by_name("OFFBOARD").custom_mode == 6 << 16
    assert Px4().mode_by_name("AUTO.LOITER").custom_mode == (4 << 16) | (3 << 24)
    with pytest.raises(SimError, match="unknown personality"):
        personality("betaflight")
    with pytest.raises(SimError, match="unknown firmware"):
        personality("px4", "4.7")
    assert ArduPlane("4.6").flight_sw_version >> 16 == (4 << 8) | 6
    assert Px4().flight_sw_version >> 16 == (1 << 8) | 16


def test_autopilot_holds_no_autopilot_specific_branches() -> None:
    # issue 7: autopilot differences live on the Personality subclasses, not in
    # isinstance branches of the shared state machine
    tree = ast.parse(inspect.getsource(Autopilot))
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    assert not names & {"isinstance", "Px4", "ArduPlane"}


def test_heading_and_course_conventions() -> None:
    assert heading_deg_to_chi(0.0) == pytest.approx(math.pi / 2)  # north
    assert heading_deg_to_chi(90.0) == pytest.approx(0.0)  # east
    assert heading_deg_to_chi(180.0) == pytest.approx(-math.pi / 2)
    assert wrap_pi(-math.pi) == math.pi and wrap_pi(3 * math.pi) == pytest.approx(math.pi)


# ---------------------------------------------------------------------------
# item 14: defaults, loiter around the entry point


@pytest.mark.parametrize(("pers", "preset", "radius"),
                         [("px4", "px4-sih-plane", 80.0),
                          ("ardupilot-plane", "arduplane-sitl", 60.0)])
def test_defaults_and_loiter_centred_where_the_mode_was_entered(
        pers: str, preset: str, radius: float) -> None:
    # NAV_LOITER_RAD 80 (navigator_params.c), WP_LOITER_RAD 60 (ArduPlane Parameters.cpp);
    # PX4 Hold / ArduPlane LOITER circle the position where the mode was entered
    h = Harness(pers, preset=preset)
    assert h.ap.armed and h.ap.mode.name == h.ap.personality.hold_mode
    assert h.ap.loiter_radius_m == radius
    dists: list[float] = []
    h.fly(120.0, lambda h: dists.append(float(np.hypot(*h.x[0, :2]))))
    # within 10 %: a centre offset from the entry point (the old model put it R to the
    # right) would give distances from 0 to 2 R
    assert max(abs(d - radius) for d in dists[9000:]) < 0.1 * radius
    assert h.x[0, 2] == pytest.approx(150.0, abs=0.5)


def test_px4_and_arduplane_parameter_defaults() -> None:
    px4 = Harness("px4").ap.values
    assert (px4["RTL_RETURN_ALT"], px4["MIS_TAKEOFF_ALT"], px4["NAV_LOITER_RAD"]) == \
        (60.0, 2.5, 80.0)  # rtl_params.c, mission_params.c, navigator_params.c
    assert (px4["COM_OBL_RC_ACT"], px4["NAV_DLL_ACT"], px4["COM_DL_LOSS_T"],
            px4["COM_OF_LOSS_T"]) == (0.0, 0.0, 10.0, 1.0)  # commander_params.c
    ap = Harness("ardupilot-plane").ap.values
    # FS_GCS_ENABL reads 0 on 4.7 SITL; FS_LONG_ACTN 0 = Continue; MAV_GCS_SYSID 255
    assert (ap["FS_GCS_ENABL"], ap["FS_LONG_ACTN"], ap["MAV_GCS_SYSID"]) == (0.0, 0.0, 255.0)
    assert "GUID_TIMEOUT" not in ap  # ArduCopter's, not ArduPlane's
    assert "SYSID_MYGCS" in Harness("ardupilot-plane", firmware="4.6").ap.values


# ---------------------------------------------------------------------------
# item 4: PX4 OFFBOARD entry


def test_px4_mode_changes_while_disarmed_are_accepted_offboard_included() -> None:
    # 1.16.2 SITL: OFFBOARD while disarmed with no setpoints -> ACCEPTED, mode changes
    h = Harness("px4", airborne=False)
    for name in ("OFFBOARD", "AUTO.RTL", "AUTO.LAND", "AUTO.LOITER", "OFFBOARD"):
        m = h.ap.personality.mode_by_name(name)
        assert h.command(SET_MODE, 129, (m.custom_mode >> 16) & 0xFF,
                         m.custom_mode >> 24) is MavResult.ACCEPTED
        assert h.ap.mode.name == name
    # armed in OFFBOARD needs the offboard signal (offboardCheck.cpp in the arming checks)
    assert h.command(ARM, 1) is MavResult.TEMPORARILY_REJECTED
    assert h.setpoint(vel=(10.0, 0.0, 0.0))
    assert h.command(ARM, 1) is MavResult.ACCEPTED


def test_px4_one_setpoint_makes_offboard_available_for_com_of_loss_t() -> None:
    # offboardCheck.cpp: available while the last setpoint is younger than COM_OF_LOSS_T;
    # MAVSDK's example sends one set_velocity_ned, then start() (AUTOPILOT_FACTS)
    h = Harness("px4", preset="px4-sih-plane")
    assert h.command(SET_MODE, *OFFBOARD) is MavResult.TEMPORARILY_REJECTED  # armed, none
    assert h.ap.mode.name == "AUTO.LOITER"
    assert h.setpoint(pos=(300.0, 0.0, 150.0))
    h.fly(0.9)
    assert h.command(SET_MODE, *OFFBOARD) is MavResult.ACCEPTED
    assert h.ap.mode.name == "OFFBOARD"
    h2 = Harness("px4")
    assert h2.setpoint(pos=(300.0, 0.0, 150.0))
    h2.fly(1.05)
    assert h2.command(SET_MODE, *OFFBOARD) is MavResult.TEMPORARILY_REJECTED


def test_px4_setpoints_sent_before_the_switch_are_not_flown() -> None:
    # 1.16.2 SITL: "Setpoints sent before the switch are not flown"
    h = Harness("px4", preset="px4-sih-plane")
    assert h.setpoint(pos=(0.0, -2000.0, 150.0))  # far south
    assert h.command(SET_MODE, *OFFBOARD) is MavResult.ACCEPTED
    assert h.ap.setpoint_flown is None
    h.fly(0.5)
    assert h.ap.setpoint_flown is None
    assert h.setpoint(pos=(0.0, 2000.0, 150.0))  # the first one after the switch: north
    h.fly(8.0, _stream(h, (0.0, 2000.0, 150.0), None))
    assert h.course_deg() == pytest.approx(90.0, abs=10.0)


# ---------------------------------------------------------------------------
# item 1: PX4 fixed-wing offboard setpoints


def test_px4_velocity_only_setpoints_are_not_flown_on_1_16() -> None:
    # FixedwingPositionControl 1.15/1.16: no position -> nothing published (upstream
    # issue #26312); 1.16.2 SITL: 80 deg off course after 10 s, the plane keeps circling
    h = Harness("px4", preset="px4-sih-plane")
    h.fly(5.0)  # circling in Hold
    assert h.setpoint(vel=(0.0, 30.0, 0.0))
    assert h.command(SET_MODE, *OFFBOARD) is MavResult.ACCEPTED
    near_north, speeds = [], []

    def each(h: Harness) -> None:
        _stream(h, None, (0.0, 30.0, 0.0))(h)  # type: ignore[operator]
        near_north.append(abs(wrap_pi(h.x[0, 5] - math.pi / 2)) < math.radians(20))
        speeds.append(h.x[0, 3])
    h.fly(20.0, each)
    assert h.ap.mode.name == "OFFBOARD"
    # a plane following north would be within 20 deg of it nearly all the time
    assert np.mean(near_north) < 0.5
    assert max(speeds) < h.ap.airframe.v_max_m_s - 1  # never the asked 30 m/s


def test_px4_1_14_flies_velocity_only_as_course_and_climb_at_trim() -> None:
    # PX4 1.14 FixedwingPositionControl: velocity-only offboard flown as course and climb
    # (TECS height-rate setpoint -vz) at trim airspeed (AUTOPILOT_FACTS)
    h = Harness("px4", preset="px4-sih-plane", firmware="1.14")
    assert h.setpoint(vel=(0.0, 30.0, 1.0))
    assert h.command(SET_MODE, *OFFBOARD) is MavResult.ACCEPTED
    h.fly(15.0, _stream(h, None, (0.0, 30.0, 1.0)))
    assert h.course_deg() == pytest.approx(90.0, abs=2.0)
    assert h.x[0, 3] == pytest.approx(13.0, abs=0.2)  # trim, not 30 m/s
    assert h.x[0, 3] * math.sin(h.x[0, 4]) == pytest.approx(1.0, abs=0.1)  # vz = 1 m/s


def test_px4_position_setpoint_straight_at_the_point_then_a_tight_circle() -> None:
    # 1.16.2 SITL: flown straight at the point at trim airspeed, then circled tightly
    # 8-23 m from the point
    h = Harness("px4", preset="px4-sih-plane")
    goal = (600.0, 400.0, 170.0)
    assert h.setpoint(pos=goal)
    assert h.command(SET_MODE, *OFFBOARD) is MavResult.ACCEPTED
    h.fly(10.0, _stream(h, goal, None))
    bearing = math.degrees(math.atan2(goal[1] - h.x[0, 1], goal[0] - h.x[0, 0]))
    assert h.course_deg() == pytest.approx(bearing, abs=5.0)  # straight at it
    assert h.x[0, 3] == pytest.approx(13.0, abs=0.2)  # trim
    h.fly(60.0, _stream(h, goal, None))
    dists: list[float] = []
    h.fly(30.0, lambda h: (_stream(h, goal, None)(h),  # type: ignore[operator]
                           dists.append(float(np.hypot(h.x[0, 0] - goal[0],
                                                       h.x[0, 1] - goal[1])))))
    assert 8.0 <= min(dists) and max(dists) <= 23.0
    assert h.x[0, 2] == pytest.approx(170.0, abs=1.0)


def test_px4_position_and_velocity_is_a_path_through_the_point_at_trim() -> None:
    # FixedwingPositionControl::control_auto_path: the line through the point tangent to
    # the velocity, at trim airspeed (the setpoint's speed is not flown)
    h = Harness("px4", preset="px4-sih-plane")
    point, vel = (0.0, 300.0, 150.0), (25.0, 0.0, 0.0)  # an eastbound line 300 m north
    assert h.setpoint(pos=point, vel=vel)
    assert h.command(SET_MODE, *OFFBOARD) is MavResult.ACCEPTED
    h.fly(90.0, _stream(h, point, vel))
    assert h.x[0, 1] == pytest.approx(300.0, abs=2.0)  # on the line
    assert h.course_deg() == pytest.approx(0.0, abs=2.0)  # along the velocity
    assert h.x[0, 0] > 300.0  # it passed the point and keeps to the line
    assert h.x[0, 3] == pytest.approx(13.0, abs=0.2)  # trim, not 25 m/s


def test_px4_do_change_speed_is_accepted_runtime_and_ignored_in_offboard() -> None:
    # navigator: DO_CHANGE_SPEED always ACCEPTED, param2 > 0 the runtime cruising speed,
    # <= 0 resets, no parameter written; 1.16.2 SITL: no effect in OFFBOARD
    h = Harness("px4", preset="px4-sih-plane")
    assert h.command(Cmd.DO_CHANGE_SPEED, 0, 18.0) is MavResult.ACCEPTED
    h.fly(10.0)
    assert h.x[0, 3] == pytest.approx(18.0, abs=0.1)  # Hold flies it
    assert h.ap.values["FW_AIRSPD_TRIM"] == 13.0
    goal = (0.0, 500.0, 150.0)
    assert h.setpoint(pos=goal)
    assert h.command(SET_MODE, *OFFBOARD) is MavResult.ACCEPTED
    h.fly(10.0, _stream(h, goal, None))
    assert h.x[0, 3] == pytest.approx(13.0, abs=0.2)  # OFFBOARD: trim
    for p2 in (0.0, -1.0, NAN, 1e9):
        assert h.command(Cmd.DO_CHANGE_SPEED, 1, p2) is MavResult.ACCEPTED
    assert h.ap.speed_override_m_s == 1e9  # stored; the dynamics clip it to v_max
    assert h.command(Cmd.DO_CHANGE_SPEED, 0, -1.0) is MavResult.ACCEPTED
    assert h.ap.speed_override_m_s is None


# ---------------------------------------------------------------------------
# item 5: failsafes


def test_px4_offboard_loss_runs_position_mode_and_clears_when_setpoints_return() -> None:
    # COM_OBL_RC_ACT 0 = Position (a plane flies straight and level); 1.16.2 SITL:
    # "setpoints stopped -> POSCTL", the fallback clears itself when setpoints return
    h = Harness("px4", preset="px4-sih-plane")
    goal = (2000.0, 0.0, 150.0)
    assert h.setpoint(pos=goal)
    assert h.command(SET_MODE, *OFFBOARD) is MavResult.ACCEPTED
    h.fly(5.0, _stream(h, goal, None))
    t_last = h.t
    h.fly(0.95)
    assert h.ap.mode.name == "OFFBOARD"
    h.fly(0.1)
    assert h.ap.mode.name == "POSCTL" and h.t - t_last <= 1.06 and h.ap.failsafe_active
    chi, u = h.x[0, 5], h.x[0, 2]
    h.fly(20.0)
    assert h.x[0, 5] == pytest.approx(chi, abs=0.02) and h.x[0, 2] == pytest.approx(u, abs=1)
    assert h.setpoint(pos=(0.0, 0.0, 150.0))
    assert h.ap.mode.name == "OFFBOARD" and not h.ap.failsafe_active


@pytest.mark.parametrize(("act", "mode"), [(3, "AUTO.RTL"), (5, "AUTO.LOITER")])
def test_px4_offboard_loss_action_is_com_obl_rc_act(act: int, mode: str) -> None:
    h = Harness("px4", param_overrides={"COM_OBL_RC_ACT": act})
    assert h.setpoint(vel=(0.0, 10.0, 0.0))
    assert h.command(SET_MODE, *OFFBOARD) is MavResult.ACCEPTED
    h.fly(1.1)
    assert h.ap.mode.name == mode


def test_px4_data_link_loss_counts_only_gcs_heartbeats() -> None:
    # mavlink_receiver.cpp: MAV_TYPE_GCS (or own-system) heartbeats feed the data-link
    # check; NAV_DLL_ACT 2 = Return after COM_DL_LOSS_T
    h = Harness("px4", param_overrides={"NAV_DLL_ACT": 2, "COM_DL_LOSS_T": 5})
    hb = h.ap.heartbeat_from
    hb(h.t, sysid=255, compid=190, mav_type=MAV_TYPE_GCS, autopilot=8)

    def companion(h: Harness) -> None:  # an onboard computer of another system
        if round(h.t / DT) % 100 == 0:
            hb(h.t, sysid=42, compid=191, mav_type=18, autopilot=8)
    h.fly(4.9, companion)
    assert h.ap.mode.name == "AUTO.LOITER"
    h.fly(0.2, companion)
    assert h.ap.mode.name == "AUTO.RTL"
    assert h.command(SET_MODE, 1, 4, 3) is MavResult.ACCEPTED  # operator: no re-trigger
    h.fly(6.0)
    assert h.ap.mode.name == "AUTO.LOITER"
    # default NAV_DLL_ACT 0: nothing happens; 6 (Disarm) cuts the motor
    h = Harness("px4")
    h.ap.companion_heartbeat(h.t)
    h.fly(12.0)
    assert h.ap.mode.name == "AUTO.LOITER" and h.ap.landed_state is LandedState.IN_AIR
    h = Harness("px4", param_overrides={"NAV_DLL_ACT": 6})
    h.ap.companion_heartbeat(h.t)
    h.fly(10.1)
    assert h.ap.landed_state is LandedState.LANDING


def test_arduplane_gcs_failsafe_is_off_by_default_and_counts_only_its_gcs() -> None:
    # FS_GCS_ENABL default 0 (4.7 SITL reads 0); GCS_Common.cpp: only heartbeats from
    # SYSID_MYGCS / MAV_GCS_SYSID (255) count, and only after the first one
    h = Harness("ardupilot-plane")
    h.ap.companion_heartbeat(h.t)
    h.fly(20.0)
    assert h.ap.mode.name == "LOITER"
    h = Harness("ardupilot-plane", param_overrides={"FS_GCS_ENABL": 1})
    h.fly(10.0)  # never heard the GCS: no failsafe
    assert h.ap.mode.name == "LOITER"
    h.ap.heartbeat_from(h.t, sysid=200, compid=1, mav_type=MAV_TYPE_GCS, autopilot=8)
    h.fly(10.0)  # another system's heartbeats do not arm it either
    assert h.ap.mode.name == "LOITER"
    h.ap.heartbeat_from(h.t, sysid=255, compid=190, mav_type=18, autopilot=8)
    t_hb = h.t
    h.fly(4.9)
    assert h.ap.mode.name == "LOITER"
    h.fly(0.2)
    assert h.ap.mode.name == "RTL" and h.t - t_hb == pytest.approx(5.1, abs=0.011)
    h.fly(60.0)  # returns home and circles it at RTL_ALTITUDE
    assert np.hypot(*h.x[0, :2]) < 1.5 * max(h.ap.loiter_radius_m, 200.0)
    assert h.x[0, 2] == pytest.approx(h.ap.values["RTL_ALTITUDE"], abs=2.0)


@pytest.mark.parametrize(("start", "act", "after", "gliding"), [
    ("GUIDED", 0, "GUIDED", False),  # Continue
    ("GUIDED", 1, "RTL", False),
    ("GUIDED", 2, "GUIDED", True),  # Glide
    ("GUIDED", 4, "RTL", False),  # Auto: not simulated -> RTL
    ("LOITER", 0, "RTL", False),  # events.cpp: the other modes' default is RTL
    ("LOITER", 3, "LOITER", True),  # Parachute
    ("RTL", 1, "RTL", False),
])
def test_arduplane_fs_long_actn_as_failsafe_long_on_event(
        start: str, act: int, after: str, gliding: bool) -> None:
    h = Harness("ardupilot-plane", param_overrides={"FS_GCS_ENABL": 1, "FS_LONG_ACTN": act})
    m = h.ap.personality.mode_by_name(start)
    assert h.command(SET_MODE, 1, m.custom_mode) is MavResult.ACCEPTED
    h.ap.companion_heartbeat(h.t)
    h.fly(5.1)
    assert h.ap.mode.name == after and h.ap.link_failsafe
    assert (h.ap.landed_state is LandedState.LANDING) is gliding


# ---------------------------------------------------------------------------
# items 2, 3, 6: ArduPlane GUIDED


def test_arduplane_guided_ignores_horizontal_setpoints() -> None:
    # GCS_MAVLink_Plane.cpp: only the altitude of SET_POSITION_TARGET_* is used
    h = Harness("ardupilot-plane", preset="arduplane-sitl")
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED
    centre = h.ap.centre
    assert h.setpoint(pos=(5000.0, 3000.0, 200.0), frame=Frame.LOCAL_NED)  # frame 1: ignored
    assert h.setpoint(vel=(0.0, 20.0, 0.0), frame=Frame.LOCAL_OFFSET_NED, mask=0b110111000111,
                      z_up=0.0)
    h.fly(30.0)
    assert h.ap.centre == centre and h.ap.hold_alt == 150.0
    assert h.x[0, 2] == pytest.approx(150.0, abs=1.0)
    assert np.hypot(h.x[0, 0] - centre[0], h.x[0, 1] - centre[1]) < 100.0


def test_arduplane_local_offset_ned_adds_minus_z_to_the_guided_altitude() -> None:
    h = Harness("ardupilot-plane", preset="arduplane-sitl")
    assert h.setpoint(pos=(0.0, 0.0, 30.0), frame=Frame.LOCAL_OFFSET_NED, z_up=30.0)
    assert h.ap.hold_alt == 150.0  # not in GUIDED: ignored
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED
    for _ in range(2):  # z = -30 (NED) twice: +60 m
        assert h.setpoint(pos=(9.0, 9.0, 30.0), frame=Frame.LOCAL_OFFSET_NED, z_up=30.0)
    # a z-only mask (x, y ignored: no position for the adapter) adds -z all the same, and a
    # NaN z adds nothing
    assert h.setpoint(frame=Frame.LOCAL_OFFSET_NED, mask=0b110111111011, z_up=10.0)
    assert not h.setpoint(frame=Frame.LOCAL_OFFSET_NED, mask=0b110111111011, z_up=NAN)
    assert h.setpoint(pos=(9.0, 9.0, 30.0), frame=Frame.LOCAL_OFFSET_NED, z_up=NAN)
    assert h.ap.hold_alt == 220.0
    h.fly(40.0)
    assert h.x[0, 2] == pytest.approx(220.0, abs=1.0)


@pytest.mark.parametrize(("firmware", "mask", "applied"), [
    ("4.7", 0b110111000111, False),  # velocity-only mask (Z_IGNORE set): 4.7 ignores alt
    ("4.6", 0b110111000111, True),  # 4.6: any bit but Z_IGNORE set -> alt applied (dive)
    ("4.7", 0, True),  # all fields used: 4.7 applies alt
    ("4.6", 0, False),  # 4.6: no bit but Z_IGNORE -> alt ignored
    ("4.6", 0b100, False),  # only Z_IGNORE
])
def test_arduplane_global_int_altitude_quirk_of_4_6(firmware: str, mask: int,
                                                    applied: bool) -> None:
    # 4.5/4.6 handle_set_position_target_global_int tested ``type_mask & alt_mask`` with
    # alt_mask = ~Z_IGNORE; 4.7 tests ``!(type_mask & Z_IGNORE)``
    h = Harness("ardupilot-plane", preset="arduplane-sitl", firmware=firmware)
    assert h.ap.personality.firmware == firmware
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED
    assert h.setpoint(pos=(1e3, 1e3, 40.0), vel=(0.0, 20.0, 0.0),
                      frame=Frame.GLOBAL_RELATIVE_ALT_INT, mask=mask, z_up=40.0)
    assert h.ap.hold_alt == (40.0 if applied else 150.0)


def test_arduplane_do_reposition_command_int_only_with_radius_and_direction() -> None:
    # GCS_MAVLink_Plane.cpp handle_command_int_do_reposition; 4.7 SITL: the COMMAND_LONG
    # form is UNSUPPORTED
    h = Harness("ardupilot-plane", preset="arduplane-sitl")
    tgt = (1500.0, 0.0, 180.0)
    assert h.command(Cmd.DO_REPOSITION, -1, 1, 0, 0, target=tgt) is MavResult.UNSUPPORTED
    assert h.command(Cmd.DO_REPOSITION, -1, 0, 0, 0, target=tgt, via_int=True,
                     frame=6) is MavResult.FAILED  # not GUIDED, no change-mode flag
    assert h.ap.mode.name == "LOITER"
    assert h.command(Cmd.DO_REPOSITION, -1, 1, 150.0, 1.0, target=tgt, via_int=True,
                     frame=6) is MavResult.ACCEPTED
    assert h.ap.mode.name == "GUIDED" and h.ap.loiter_ccw
    h.fly(150.0)
    d = np.hypot(h.x[0, 0] - tgt[0], h.x[0, 1] - tgt[1])
    assert d == pytest.approx(150.0, rel=0.05) and h.x[0, 2] == pytest.approx(180.0, abs=1)
    # counter-clockwise: the angular momentum about the point is positive
    r = h.x[0, :2] - np.array(tgt[:2])
    v = dynamics.velocity(h.x)[0, :2]
    assert r[0] * v[1] - r[1] * v[0] > 0


def test_arduplane_heading_override_clears_with_p1_2_and_the_reposition() -> None:
    # slew commands: HEADING_TYPE_DEFAULT (2) clears the override (ACCEPTED); the plane
    # goes back to the guided point it had; DO_REPOSITION clears it too
    h = Harness("ardupilot-plane", preset="arduplane-sitl")
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 2, 0, 0) is MavResult.FAILED  # not GUIDED
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED
    point = h.ap.centre
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 0, 180, 10) is MavResult.ACCEPTED
    h.fly(40.0)
    assert h.course_deg() == pytest.approx(-90.0, abs=1.0)  # holding course 180
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 2, 400, 0) is MavResult.DENIED
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 4, 90, 0) is MavResult.DENIED  # not a type
    assert h.ap.guided.chi_target is not None  # refusals changed nothing
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 2, NAN, NAN) is MavResult.ACCEPTED
    assert h.ap.guided.chi_target is None and h.ap.centre == point
    h.fly(90.0)
    assert np.hypot(h.x[0, 0] - point[0], h.x[0, 1] - point[1]) < 1.2 * 60.0
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 0, 90, 10) is MavResult.ACCEPTED
    assert h.command(Cmd.DO_REPOSITION, -1, 0, 0, 0, target=(0.0, 0.0, 150.0),
                     via_int=True, frame=6) is MavResult.ACCEPTED  # in GUIDED: no flag
    assert h.ap.guided.chi_target is None


def test_arduplane_guided_change_commands_failed_and_denied_cases() -> None:
    # handle_command_int_guided_slew_commands; 4.7 SITL: speed 99 -> FAILED, heading 400
    # -> DENIED
    h = Harness("ardupilot-plane", preset="arduplane-sitl")
    assert h.command(Cmd.GUIDED_CHANGE_SPEED, 0, 25, 0) is MavResult.FAILED
    assert h.command(Cmd.GUIDED_CHANGE_ALTITUDE, 0, 0, 0, 0, 0, 0, 200,
                     frame=Frame.GLOBAL_RELATIVE_ALT) is MavResult.FAILED
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED
    assert h.command(Cmd.GUIDED_CHANGE_SPEED, 0, 99, 0) is MavResult.FAILED
    assert h.command(Cmd.GUIDED_CHANGE_SPEED, 1, 25, 0) is MavResult.DENIED
    assert h.command(Cmd.GUIDED_CHANGE_SPEED, 0, NAN, 0) is MavResult.FAILED
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 0, 400, 10) is MavResult.DENIED
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 0, -1, 10) is MavResult.DENIED
    for z, frame in ((0.0, 3), (-1.0, 3), (200.0, 1), (NAN, 3)):
        assert h.command(Cmd.GUIDED_CHANGE_ALTITUDE, 0, 0, 0, 0, 0, 0, z,
                         frame=frame) is MavResult.DENIED
    assert h.ap.mode.name == "GUIDED"
    assert h.command(Cmd.GUIDED_CHANGE_SPEED, 0, 27, NAN) is MavResult.ACCEPTED
    h.fly(3.0)  # 4.7 SITL: 23 -> 27 m/s within about 2 s
    assert h.x[0, 3] == pytest.approx(27.0, abs=0.3)


# ---------------------------------------------------------------------------
# item 15: the arduplane-sitl preset against the SITL observations


def test_arduplane_sitl_preset_turns_90_deg_in_about_8_s_with_p3_10() -> None:
    # 4.7 SITL: GUIDED_CHANGE_HEADING p3 = 10 -> 90 deg in about 8 s, roll up to 45 deg,
    # settling slowly over the last 10 deg; p3 = 0 barely turns (13 deg in 90 s)
    h = Harness("ardupilot-plane", preset="arduplane-sitl")
    cruise = h.ap.cruise_m_s
    assert 22.0 <= cruise <= 27.0
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED
    h.fly(1.0)
    start = h.course_deg()
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 0, (180 - start) % 360, 10) \
        is MavResult.ACCEPTED  # a 90 deg right turn
    times: list[float] = []
    t0 = h.t

    def each(h: Harness) -> None:
        if abs(wrap_pi(math.radians(h.course_deg() - (start - 90.0)))) < math.radians(2.0):
            times.append(h.t - t0)
    h.fly(15.0, each)
    assert times and 6.0 <= times[0] <= 10.0
    h = Harness("ardupilot-plane", preset="arduplane-sitl")
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED
    h.fly(1.0)
    start = h.course_deg()
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 0, (180 - start) % 360, 0) \
        is MavResult.ACCEPTED
    h.fly(90.0)
    assert abs(wrap_pi(math.radians(h.course_deg() - start))) < math.radians(30.0)


def test_arduplane_sitl_preset_climbs_at_about_4_8_m_s() -> None:
    # 4.7 SITL: GUIDED_CHANGE_ALTITUDE p3 = 0 (maximum) climbed about 4.8 m/s to the target
    h = Harness("ardupilot-plane", preset="arduplane-sitl")
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED
    assert h.command(Cmd.GUIDED_CHANGE_ALTITUDE, 0, 0, 0, 0, 0, 0, 250.0,
                     frame=Frame.GLOBAL_RELATIVE_ALT) is MavResult.ACCEPTED
    h.fly(5.0)
    u0 = h.x[0, 2]
    h.fly(10.0)
    assert (h.x[0, 2] - u0) / 10.0 == pytest.approx(4.8, abs=0.5)
    h.fly(40.0)
    assert h.x[0, 2] == pytest.approx(250.0, abs=1.0)


def test_arduplane_slow_altitude_rate_reproduces_the_observed_quirk() -> None:
    # 4.7 SITL: p3 = 3 m/s climbed only about 0.1 m/s
    h = Harness("ardupilot-plane", preset="arduplane-sitl")
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED
    assert h.command(Cmd.GUIDED_CHANGE_ALTITUDE, 0, 0, 3.0, 0, 0, 0, 250.0,
                     frame=Frame.GLOBAL_RELATIVE_ALT_INT) is MavResult.ACCEPTED
    h.fly(10.0)
    assert 0.05 < (h.x[0, 2] - 150.0) / 10.0 < 0.2


@pytest.mark.parametrize("frame", [Frame.GLOBAL_TERRAIN_ALT, Frame.GLOBAL_TERRAIN_ALT_INT])
def test_arduplane_change_altitude_accepts_terrain_frames_as_relative(frame: Frame) -> None:
    h = Harness("ardupilot-plane", home_alt_m=400.0)
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED
    assert h.command(Cmd.GUIDED_CHANGE_ALTITUDE, 0, 0, 0, 0, 0, 0, 250.0,
                     frame=frame) is MavResult.ACCEPTED
    h.fly(40.0)
    assert h.x[0, 2] == pytest.approx(250.0, abs=0.5)  # flat earth: above home, not AMSL


# ---------------------------------------------------------------------------
# item 6: PX4 DO_REPOSITION


def test_px4_do_reposition_needs_the_change_mode_flag_and_takes_z_as_amsl() -> None:
    # commander: DO_REPOSITION without param2 bit 0 -> UNSUPPORTED; navigator: z is AMSL
    # whatever the frame, param1 > 0 the ground speed
    h = Harness("px4", preset="px4-sih-plane", home_alt_m=400.0)
    tgt = (800.0, 0.0, 9999.0)  # the adapter's frame conversion is not used for z
    assert h.command(Cmd.DO_REPOSITION, -1, 0, 0, NAN, target=tgt, frame=6,
                     via_int=True) is MavResult.UNSUPPORTED
    assert h.command(Cmd.DO_REPOSITION, 17.0, 1, 0, NAN, NAN, NAN, 560.0, target=tgt, frame=6,
                     via_int=True) is MavResult.ACCEPTED
    assert h.ap.mode.name == "AUTO.LOITER"
    h.fly(20.0)
    assert h.x[0, 3] == pytest.approx(17.0, abs=0.1)
    h.fly(60.0)
    assert h.x[0, 2] == pytest.approx(160.0, abs=1.0)  # 560 m AMSL - 400 m home
    assert np.hypot(h.x[0, 0] - 800.0, h.x[0, 1]) == pytest.approx(80.0, rel=0.1)


# ---------------------------------------------------------------------------
# items 8, 13: COMMAND_ACK results


def test_px4_command_answers() -> None:
    # 1.16.2 SITL: arm param1 = 2 -> no ACK; refused arm/disarm TEMPORARILY_REJECTED;
    # NAV_LOITER_UNLIM UNSUPPORTED; commander's ARM checks are never bypassed by 21196
    h = Harness("px4", airborne=False, param_overrides={"SIM_ARM_DELAY": 4.5})
    assert h.command(ARM, 2) is None and h.command(ARM, NAN) is None
    assert h.command(ARM, 1) is MavResult.TEMPORARILY_REJECTED
    assert h.command(ARM, 1, 21196) is MavResult.TEMPORARILY_REJECTED
    assert not h.ap.armable(h.t)
    h.fly(4.6)
    assert h.ap.armable(h.t) and h.command(ARM, 1) is MavResult.ACCEPTED
    assert h.command(Cmd.NAV_LOITER_UNLIM) is MavResult.UNSUPPORTED
    h = Harness("px4")
    assert h.command(ARM, 0) is MavResult.TEMPORARILY_REJECTED  # "not landed"
    assert any("Disarming denied" in t for _, t in h.ap.texts)
    assert h.command(ARM, 0, 21196) is MavResult.ACCEPTED  # forced disarm: it glides
    assert h.ap.landed_state is LandedState.LANDING
    # mavlink_receiver.cpp evaluate_target_ok: broadcasts refused FAILED, except the
    # capability / version requests; a broadcast REQUEST_MESSAGE got no ACK (1.16.2 SITL)
    pers = h.ap.personality
    assert not pers.takes_command(20, 0, 1, 1) and pers.not_taken_result(20, 0) is \
        MavResult.FAILED
    assert pers.not_taken_result(512, 0) is None and pers.takes_command(520, 0, 0, 1)


def test_arduplane_command_answers() -> None:
    # 4.7 SITL: arm param1 = 2 -> UNSUPPORTED, unknown mode FAILED, GUIDED on the ground
    # ACCEPTED, disarm in the air FAILED; NAV_TAKEOFF FAILED on a plain plane
    # (quadplane only); 2989 or 21196 force arming (AP_Arming)
    h = Harness("ardupilot-plane", airborne=False, param_overrides={"SIM_ARM_DELAY": 20})
    assert h.command(ARM, 2) is MavResult.UNSUPPORTED
    assert h.command(SET_MODE, 1, 99) is MavResult.FAILED
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED and h.ap.mode.name == "GUIDED"
    assert h.command(ARM, 1) is MavResult.FAILED
    assert h.command(ARM, 1, 2989) is MavResult.ACCEPTED and h.ap.armed
    assert h.command(Cmd.NAV_TAKEOFF, *[NAN] * 6, 50) is MavResult.FAILED
    assert h.command(Cmd.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 50, frame=6,
                     via_int=True) is MavResult.DENIED
    h = Harness("ardupilot-plane", airborne=False)
    assert h.command(ARM, 1, 21196) is MavResult.ACCEPTED
    h = Harness("ardupilot-plane")
    assert h.command(ARM, 0) is MavResult.FAILED and h.ap.armed
    assert h.command(Cmd.NAV_LOITER_UNLIM) is MavResult.ACCEPTED
    assert h.command(Cmd.NAV_RETURN_TO_LAUNCH) is MavResult.ACCEPTED
    assert h.ap.mode.name == "RTL"
    assert h.ap.personality.takes_command(17, 0, 0, 1)  # ArduPilot: broadcasts handled


def test_arduplane_do_change_speed_as_plane_do_change_speed() -> None:
    # handle_command_DO_CHANGE_SPEED: FAILED outside GUIDED/AUTO; do_change_speed: type 0
    # airspeed in AIRSPEED_MIN..MAX (-2 back to cruise), type 1 MIN_GROUNDSPEED, any type
    # with 0 < throttle <= 100 accepted
    h = Harness("ardupilot-plane", preset="arduplane-sitl")
    assert h.command(Cmd.DO_CHANGE_SPEED, 0, 25) is MavResult.FAILED  # LOITER
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED
    for p1, p2 in ((0, 31), (0, 0.0), (0, NAN), (NAN, 25), (2, 25), (3, 25), (0, math.inf)):
        assert h.command(Cmd.DO_CHANGE_SPEED, p1, p2) is MavResult.FAILED, (p1, p2)
    assert h.ap.guided.speed_target is None
    assert h.command(Cmd.DO_CHANGE_SPEED, 2, NAN, 50) is MavResult.ACCEPTED  # throttle
    assert h.command(Cmd.DO_CHANGE_SPEED, 0, 26) is MavResult.ACCEPTED
    assert h.ap.guided.speed_target == 26 and h.ap.values["AIRSPEED_CRUISE"] == 22
    h.fly(5.0)
    assert h.x[0, 3] == pytest.approx(26.0, abs=0.2)
    assert h.command(Cmd.DO_CHANGE_SPEED, 0, -2) is MavResult.ACCEPTED
    assert h.ap.guided.speed_target is None
    assert h.command(Cmd.DO_CHANGE_SPEED, 1, 28) is MavResult.ACCEPTED
    h.fly(5.0)
    assert h.ap.values["MIN_GROUNDSPEED"] == 28 and h.x[0, 3] == pytest.approx(28, abs=0.3)


# ---------------------------------------------------------------------------
# item 12: parameters


def test_param_types_no_range_checks_and_native_casts() -> None:
    px4 = Harness("px4").ap
    assert px4.specs["NAV_DLL_ACT"].mav_type is ParamType.INT32
    assert px4.specs["COM_OF_LOSS_T"].mav_type is ParamType.REAL32
    assert px4.set_param("COM_DL_LOSS_T", 2.0) and px4.values["COM_DL_LOSS_T"] == 2.0
    assert px4.set_param("NAV_DLL_ACT", 7.9) and px4.values["NAV_DLL_ACT"] == 7.0
    assert px4.set_param("FW_AIRSPD_MIN", 500.0)  # no range check: stored as sent
    assert px4.airframe.v_min_m_s == 500.0 and px4.airframe.v_max_m_s > 500.0
    assert not px4.set_param("SIM_C1", NAN) and not px4.set_param("NOPE", 1.0)
    ap = Harness("ardupilot-plane").ap
    assert ap.specs["FS_LONG_ACTN"].mav_type is ParamType.INT8
    # AP_Param::set_float: +0.01 away from zero, clamped to the type, truncated
    assert ap.set_param("FS_LONG_ACTN", 1.999) and ap.values["FS_LONG_ACTN"] == 2.0
    assert ap.set_param("FS_LONG_ACTN", 1000.0) and ap.values["FS_LONG_ACTN"] == 127.0
    assert ap.set_param("FS_GCS_ENABL", -3.5) and ap.values["FS_GCS_ENABL"] == -3.0
    assert ap.set_param("FS_LONG_TIMEOUT", 0.25) and ap.values["FS_LONG_TIMEOUT"] == 0.25
    with pytest.raises(SimError, match="unknown parameter"):
        Harness("px4", param_overrides={"NOPE": 1.0})


_PARAM_VALUES = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.sampled_from([0.0, -1.0, 1e-9, 1e38, -1e38]))


@settings(max_examples=40, deadline=None)
@given(pers=st.sampled_from(["px4", "ardupilot-plane"]),
       values=st.lists(st.tuples(st.integers(0, 100), _PARAM_VALUES), max_size=10))
def test_absurd_parameter_values_never_break_the_dynamics(
        pers: str, values: list[tuple[int, float]]) -> None:
    # issue 7 item 12: no range checks (real autopilots store what PARAM_SET sends), yet
    # no stored value may break the simulation
    h = Harness(pers)
    names = h.ap.param_names
    for i, v in values:
        h.ap.set_param(names[i % len(names)], v)
        h.fly(0.05)
        assert np.isfinite(h.x).all()
        assert all(math.isfinite(c) for c in h.ap.control(h.t, h.state()))


# ---------------------------------------------------------------------------
# takeoff, arming delay, robustness


def test_px4_parked_vehicle_takes_off_from_auto_takeoff_selected_disarmed() -> None:
    # commander: NAV_TAKEOFF is a mode switch (accepted disarmed); the climb starts on
    # arming; 1.16.2 SITL: runway takeoff to 25 m, then AUTO.LOITER
    h = Harness("px4", (0, 0, 0, 0, 0, 1.0), airborne=False, preset="px4-sih-plane")
    assert h.ap.landed_state is LandedState.ON_GROUND
    assert h.command(Cmd.NAV_TAKEOFF) is MavResult.ACCEPTED
    assert h.ap.mode.name == "AUTO.TAKEOFF" and not h.ap.airborne
    assert h.command(ARM, 1) is MavResult.ACCEPTED
    assert h.ap.landed_state is LandedState.TAKEOFF
    h.fly(30.0)
    assert h.ap.mode.name == "AUTO.LOITER" and h.ap.landed_state is LandedState.IN_AIR
    assert h.x[0, 2] == pytest.approx(25.0, abs=1.0)
    assert h.command(Cmd.NAV_LAND) is MavResult.ACCEPTED
    h.fly(60.0)
    assert not h.ap.airborne and not h.ap.armed and h.x[0, 2] == 0.0


def test_arduplane_takes_off_in_takeoff_mode_to_tkoff_alt() -> None:
    # AUTOPILOT_FACTS: DO_SET_MODE TAKEOFF, arm; climbs to 50 m, then GUIDED is accepted
    h = Harness("ardupilot-plane", airborne=False, preset="arduplane-sitl")
    assert h.command(SET_MODE, 1, 13) is MavResult.ACCEPTED
    assert h.command(ARM, 1) is MavResult.ACCEPTED
    h.fly(40.0)
    assert h.x[0, 2] == pytest.approx(50.0, abs=1.5) and h.ap.mode.name == "TAKEOFF"
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED


_any_float = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 20))


@settings(max_examples=40, deadline=None)
@given(pers=st.sampled_from(["px4", "ardupilot-plane"]),
       commands=st.lists(st.tuples(
           st.one_of(st.sampled_from([int(c) for c in Cmd]), st.integers(0, 70000)),
           st.lists(_any_float, min_size=7, max_size=7),
           st.one_of(st.none(), st.integers(0, 20)), st.booleans()), max_size=12),
       airborne=st.booleans())
def test_no_command_sequence_crashes_or_yields_a_non_finite_track_command(
        pers: str, commands: list[tuple[int, list[float], int | None, bool]],
        airborne: bool) -> None:
    # MAVLink allows NaN in unused params (MAVSDK sends it, AUTOPILOT_FACTS): no command
    # sequence, valid or not, may make the state or the track command non-finite
    h = Harness(pers, airborne=airborne)
    for command, params, frame, via_int in commands:
        p = [float(v) for v in params]
        target = (p[4], p[5], p[6]) if command == Cmd.DO_REPOSITION else None
        result = h.ap.command(Command(command=command, params=(p[0], p[1], p[2], p[3], p[4],
                                                                p[5], p[6]), frame=frame,
                                      target_enu_m=target, via_int=via_int), h.t)
        assert result is None or isinstance(result, MavResult)
        h.fly(0.05)
        assert np.isfinite(h.x).all()
        assert all(math.isfinite(c) for c in h.ap.control(h.t, h.state()))


@pytest.mark.parametrize("pers", ["px4", "ardupilot-plane"])
def test_refused_commands_change_nothing(pers: str) -> None:
    # a refused or unsupported command leaves mode and arming as they were (both sources
    # return before touching state)
    h = Harness(pers)
    mode, armed = h.ap.mode, h.ap.armed
    assert h.command(31337) is MavResult.UNSUPPORTED
    h.command(SET_MODE, NAN, NAN, NAN)
    h.command(SET_MODE, 1, 99999)
    h.command(ARM, 2.5)  # PX4 lroundf: 3, unsupported; ArduPlane: not 0 or 1
    assert (h.ap.mode, h.ap.armed) == (mode, armed)


def test_setpoints_with_non_finite_or_absurd_values_are_ignored() -> None:
    # PX4 mavlink_receiver takes a setpoint only with a position or velocity to use;
    # non-finite values are never flown
    h = Harness("px4")
    for bad in (NAN, math.inf, 1e30):
        assert not h.setpoint(vel=(bad, 0, 0))
        assert not h.setpoint(pos=(bad, 0, 0))
    assert not h.ap.setpoint(Setpoint(position_enu_m=None, velocity_enu_m_s=None,
                                      acceleration_enu_m_s2=(1, 0, 0)), 0.0)
    assert h.ap.setpoint_time == -math.inf
    # PX4: a setpoint with neither position nor velocity is nothing (no offboard signal)
    assert not h.setpoint(z_up=100.0)
    assert h.setpoint(vel=(10.0, 0.0, 0.0), z_up=NAN) and h.ap.setpoint_time == 0.0
    assert h.ap.failsafe_active is False


def test_airframe_presets_are_valid_and_selectable() -> None:
    # issue 7 item 15: the ArduPlane SITL plane cruises at 22-27 m/s and takes 27 m/s
    # (AUTOPILOT_FACTS); the PX4 SIH plane flies 12-14 m/s
    af = AirframeParams(v_min_m_s=15.0, v_max_m_s=35.0, c1_per_s=2.0)
    h = Harness("ardupilot-plane", (0, 0, 100, 25, 0, 0), airframe=af, cruise_m_s=25.0)
    assert h.ap.values["AIRSPEED_MIN"] == 15.0 and h.ap.values["AIRSPEED_MAX"] == 35.0
    assert h.ap.values["SIM_C1"] == 2.0 and h.ap.cruise_m_s == 25.0
    for name, p in AIRFRAME_PRESETS.items():
        assert p.airframe.v_min_m_s < p.cruise_m_s < p.airframe.v_max_m_s, name
    sitl = AIRFRAME_PRESETS["arduplane-sitl"]
    assert 22.0 <= sitl.cruise_m_s <= 27.0 and sitl.airframe.v_max_m_s >= 27.0  # 27 accepted
    assert 12.0 <= AIRFRAME_PRESETS["px4-sih-plane"].cruise_m_s <= 14.0


def test_init_file_and_cli_select_preset_and_firmware(tmp_path: object) -> None:
    import json
    from pathlib import Path

    from sim_vehicle.scenario import resolve_init

    path = Path(str(tmp_path)) / "init.json"
    path.write_text(json.dumps({"vehicles": [
        {"position_m": [0, 0, 100], "preset": "arduplane-sitl", "firmware": "4.6"},
        {"position_m": [0, 50, 100], "airframe": {"v_max_m_s": 25.0}},
    ]}))
    a, b = resolve_init(str(path), None, preset="px4-sih-plane", firmware="1.14")
    assert a.airframe == AIRFRAME_PRESETS["arduplane-sitl"].airframe and a.speed_m_s == 22.0
    assert a.firmware == "4.6"  # the vehicle's own choice wins
    assert b.cruise_m_s == 13.0 and b.airframe.v_max_m_s == 25.0 and b.firmware == "1.14"
    parked = resolve_init(None, 2, preset="arduplane-sitl")
    assert all(v.cruise_m_s == 22.0 and not v.airborne for v in parked)
    with pytest.raises(SimError, match="unknown airframe preset"):
        resolve_init(None, 1, preset="concorde")
    with pytest.raises(SimError, match="paper"):
        resolve_init("paper", None, preset="arduplane-sitl")
    with pytest.raises(SimError, match="unknown firmware"):
        Harness("px4", firmware="4.6")


def _q_roll_pitch(roll: float, pitch: float) -> tuple[float, float, float, float]:
    cr, sr, cp, sp = math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), \
        math.sin(pitch / 2)
    return cr * cp, sr * cp, cr * sp, -sr * sp  # ZYX with yaw 0


def test_arduplane_set_attitude_target_forces_roll_and_pitch_for_3_s() -> None:
    # GCS_MAVLink_Plane.cpp handle_set_attitude_target (GUIDED only) and
    # ModeGuided::update: the forced roll (ahead of a heading override) and pitch hold for
    # 3 s after the last message
    h = Harness("ardupilot-plane", preset="arduplane-sitl")
    q = _q_roll_pitch(math.radians(30.0), math.radians(5.0))
    mask = 0b01000111  # body rates and throttle ignored: the attitude is used
    assert h.ap.attitude_target(q, mask, h.t)
    assert h.ap.guided.forced_roll is None  # LOITER: ignored
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 0, 0, 10) is MavResult.ACCEPTED  # north
    assert not h.ap.attitude_target((NAN, 0, 0, 0), mask, h.t)
    rates: list[float] = []

    def each(h: Harness) -> None:
        if round(h.t / DT) % 10 == 0:
            assert h.ap.attitude_target(q, mask, h.t)
        rates.append(h.x[0, 5])
    h.fly(6.0, each)
    chi_dot = np.diff(np.unwrap(rates[-200:])) / DT
    v = h.x[0, 3]
    # roll 30 deg right: chi_dot = -g tan(30 deg) / v (a clockwise turn, not north)
    assert np.mean(chi_dot) == pytest.approx(-9.80665 * math.tan(math.radians(30)) / v,
                                             rel=0.05)
    assert h.x[0, 4] == pytest.approx(math.radians(5.0), abs=0.01)  # pitch flown as gamma
    h.fly(3.5)  # no more messages: after 3 s the heading override (north) takes over
    h.fly(20.0)
    assert h.course_deg() == pytest.approx(90.0, abs=3.0)


def test_px4_operator_mode_change_ends_the_offboard_fallback() -> None:
    # commander: the failsafe's mode is not the user's intention; once the operator picks
    # a mode (even the one the failsafe chose), returning setpoints do not switch back
    h = Harness("px4", preset="px4-sih-plane")
    assert h.setpoint(pos=(0.0, 1000.0, 150.0))
    assert h.command(SET_MODE, *OFFBOARD) is MavResult.ACCEPTED
    h.fly(1.1)
    assert h.ap.mode.name == "POSCTL" and h.ap.failsafe_active
    assert h.command(SET_MODE, 1, 3, 0) is MavResult.ACCEPTED  # POSCTL, by the operator
    assert not h.ap.failsafe_active
    assert h.setpoint(pos=(0.0, 1000.0, 150.0))
    assert h.ap.mode.name == "POSCTL"


# ---------------------------------------------------------------------------
# start mode and the airframe preset's boot parameters


@pytest.mark.parametrize(("pers", "mode"), [("px4", "POSCTL"), ("px4", "STABILIZED"),
                                            ("ardupilot-plane", "CRUISE"),
                                            ("ardupilot-plane", "FBWB")])
def test_start_mode_boots_straight_and_level_on_the_initial_course(pers: str,
                                                                   mode: str) -> None:
    h = Harness(pers, (50.0, 50.0, 150.0, 100.0, 0.0, 0.3), start_mode=mode)
    assert h.ap.mode.name == mode and h.ap.armed
    h.fly(20.0)
    # no loiter circle (its radius is 80-200 m): 20 s at 100 m/s along chi = 0.3 rad
    assert h.ap.mode.name == mode
    assert h.x[0, 5] == pytest.approx(0.3, abs=math.radians(0.5))
    assert h.x[0, 2] == pytest.approx(150.0, abs=1.0)
    along = (h.x[0, 0] - 50.0) * math.cos(0.3) + (h.x[0, 1] - 50.0) * math.sin(0.3)
    assert along == pytest.approx(2000.0, rel=0.02)


def test_default_start_mode_is_the_loiter_and_bad_start_modes_are_refused() -> None:
    assert Harness("px4").ap.mode.name == "AUTO.LOITER"
    assert Harness("ardupilot-plane").ap.mode.name == "LOITER"
    with pytest.raises(SimError, match="not a px4 mode"):
        Harness("px4", start_mode="CRUISE")
    with pytest.raises(SimError, match="does not hold or loiter"):
        Harness("ardupilot-plane", start_mode="GUIDED")
    with pytest.raises(SimError, match="does not hold or loiter"):
        Harness("px4", start_mode="OFFBOARD")


def test_init_file_mode_and_preset_params(tmp_path: object) -> None:
    import json
    from pathlib import Path

    from sim_vehicle.scenario import load_init, paper_init
    path = Path(str(tmp_path)) / "init.json"
    path.write_text(json.dumps({"vehicles": [
        {"position_m": [0, 0, 150], "mode": "CRUISE"}, {"position_m": [0, 50, 150]}]}))
    a, b = load_init(path)
    assert a.mode == "CRUISE" and b.mode is None
    assert a.preset_params == {"ROLL_LIMIT_DEG": 70.0} == paper_init()[0].preset_params
    path.write_text(json.dumps({"vehicles": [{"position_m": [0, 0, 150], "mode": 7}]}))
    with pytest.raises(SimError, match="mode must be"):
        load_init(path)


def _max_turn_rate(**config: object) -> float:
    h = Harness("ardupilot-plane", **config)
    assert h.command(SET_MODE, *GUIDED) is MavResult.ACCEPTED
    h.fly(0.5)
    # a 120 deg right turn, lateral-acceleration limit g tan(70 deg) = 26.95 m/s^2
    assert h.command(Cmd.GUIDED_CHANGE_HEADING, 0, (90.0 - h.course_deg() + 120.0) % 360,
                     26.95) is MavResult.ACCEPTED
    rates: list[float] = []
    last = [h.x[0, 5]]

    def each(h: Harness) -> None:
        rates.append(abs(wrap_pi(h.x[0, 5] - last[0])) / DT)
        last[0] = h.x[0, 5]
    h.fly(6.0, each)
    return max(rates)


def test_paper_preset_rolls_70_deg_so_guided_turns_at_the_guidance_rate() -> None:
    # bank limit min(atan(p3 / g), ROLL_LIMIT_DEG); at 100 m/s the turn rate is
    # g tan(bank) / v: 0.27 rad/s at 70 deg (the guidance's 0.25 rad/s fits), 0.098 at 45
    paper = dict(AIRFRAME_PRESETS["paper"].params)
    h = Harness("ardupilot-plane", preset_params=paper)
    assert h.ap.values["ROLL_LIMIT_DEG"] == 70.0
    assert Harness("ardupilot-plane").ap.values["ROLL_LIMIT_DEG"] == 45.0
    assert Harness("px4", preset_params=paper).ap.values.get("ROLL_LIMIT_DEG") is None
    assert 0.25 <= _max_turn_rate(preset_params=paper) <= 0.28
    assert _max_turn_rate() <= 0.11
