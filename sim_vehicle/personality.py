"""Autopilot personalities: PX4 and ArduPlane mode and command semantics over the dynamics.

Pure (``math``, ``dataclasses``, ``enum``; no sockets, no pymavlink, no clock): every
method takes the simulated time ``now_s`` and the vehicle's track-layer state, and the
only output to the dynamics is the track command ``(v_g^c, gamma^c, chi^c)`` of eq. (3).
The MAVLink adapter (:mod:`sim_vehicle.link`) turns wire messages into calls here and
turns the results (``MavResult``, mode numbers, parameter values, status texts) back into
wire messages.

Frames: positions ``(e, n, u)`` in the ground frame G (East-North-Up, metres, origin at
home); course ``chi`` from +X (east) towards +Y (north). MAVLink headings are
``psi = pi/2 - chi`` (from north, clockwise). Command parameters arrive as the wire
floats; ``NaN`` in a parameter a command does not use is accepted (MAVLink allows it,
MAVSDK sends it), ``NaN`` where a value is needed is refused with ``DENIED``.

The numeric constants (command ids, results, mode numbers) are the MAVLink / PX4 /
ArduPilot values; ``tests/test_sim_personality.py`` checks them against pymavlink.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from enum import Enum, IntEnum

import numpy as np

from sim_vehicle.dynamics import AirframeParams, w_inverse, wrap_angle

# ---------------------------------------------------------------------------
# MAVLink constants used by the semantics (values of the MAVLink common dialect)


class MavResult(IntEnum):
    """MAV_RESULT of a COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class Cmd(IntEnum):
    """MAV_CMD ids the personalities interpret."""

    NAV_LOITER_UNLIM = 17
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_SET_MODE = 176
    DO_CHANGE_SPEED = 178
    DO_REPOSITION = 192
    COMPONENT_ARM_DISARM = 400
    GUIDED_CHANGE_SPEED = 43000
    GUIDED_CHANGE_ALTITUDE = 43001
    GUIDED_CHANGE_HEADING = 43002


class Frame(IntEnum):
    """MAV_FRAME values that carry meaning for commands and setpoints."""

    GLOBAL = 0
    LOCAL_NED = 1
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6
    LOCAL_OFFSET_NED = 7
    BODY_NED = 8
    BODY_OFFSET_NED = 9
    GLOBAL_TERRAIN_ALT = 10
    GLOBAL_TERRAIN_ALT_INT = 11
    BODY_FRD = 12


class Severity(IntEnum):
    """MAV_SEVERITY of a STATUSTEXT."""

    CRITICAL = 2
    WARNING = 4
    NOTICE = 5
    INFO = 6


class LandedState(IntEnum):
    """MAV_LANDED_STATE of EXTENDED_SYS_STATE."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_FIXED_WING = 1
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_SAFETY_ARMED = 128
FORCE_ARM_DISARM_MAGIC = 21196.0
"""COMPONENT_ARM_DISARM param2 that forces (dis)arming, MAVLink common."""
SPEED_TYPE_AIRSPEED = 0
HEADING_TYPE_COURSE_OVER_GROUND = 0
HEADING_TYPE_HEADING = 1
HEADING_TYPE_DEFAULT = 4
"""MAV_CMD_GUIDED_CHANGE_HEADING param1 = 4: back to the mode's own heading (ends the
override), as ArduPlane's ``handle_command_int_guided_slew_commands`` does."""
STANDARD_GRAVITY_M_S2 = 9.80665


class Behaviour(Enum):
    """What the vehicle does in the air; each wire mode maps to one of these."""

    LOITER = "loiter"
    """Circle a centre point at a fixed altitude (PX4 AUTO.LOITER/Hold, ArduPlane LOITER)."""
    CRUISE = "cruise"
    """Hold the course and altitude of mode entry at cruise speed (manual-ish modes)."""
    TAKEOFF = "takeoff"
    """Climb on the runway heading to the takeoff altitude, then loiter."""
    RTL = "rtl"
    """Fly home at the return altitude, then loiter over home."""
    LAND = "land"
    """Glide down on the current course until touchdown, then disarm."""
    OFFBOARD = "offboard"
    """PX4 OFFBOARD: follow the streamed setpoints."""
    GUIDED = "guided"
    """ArduPlane GUIDED: loiter at the guided point, with GUIDED_CHANGE_* overrides."""


class SimError(ValueError):
    """Invalid simulator configuration (bad init state, parameter, personality name)."""


# ---------------------------------------------------------------------------
# Inputs from the wire, already validated for shape by the adapter


@dataclass(frozen=True, kw_only=True)
class Command:
    """One COMMAND_LONG or COMMAND_INT, as the autopilot sees it.

    ``params`` are param1..param7; for COMMAND_INT, param5/param6 are the integer x/y
    divided by 1e7 (degrees) and param7 is z. ``frame`` is the COMMAND_INT frame, or
    ``None`` for COMMAND_LONG.
    """

    command: int
    """MAV_CMD id."""
    params: tuple[float, float, float, float, float, float, float]
    """param1..param7 as sent (may hold NaN)."""
    frame: int | None = None
    """MAV_FRAME of a COMMAND_INT; ``None`` for COMMAND_LONG."""
    target_enu_m: tuple[float, float, float] | None = None
    """Position argument converted to G by the adapter (DO_REPOSITION); NaN axes mean
    "keep current"."""


@dataclass(frozen=True, kw_only=True)
class Setpoint:
    """A guidance setpoint in G (converted from SET_POSITION_TARGET_* by the adapter)."""

    position_enu_m: tuple[float, float, float] | None
    """Target position in G, or ``None`` when the type_mask ignores position."""
    velocity_enu_m_s: tuple[float, float, float] | None
    """Target velocity in G (east, north, up), or ``None`` when ignored."""
    acceleration_enu_m_s2: tuple[float, float, float] | None
    """Acceleration feed-forward in G, or ``None`` when ignored."""


@dataclass(frozen=True, kw_only=True)
class TrackState:
    """The track-layer state of one vehicle (one row of the dynamics state)."""

    e_m: float
    n_m: float
    u_m: float
    v_m_s: float
    gamma_rad: float
    chi_rad: float


# ---------------------------------------------------------------------------
# Parameters


@dataclass(frozen=True, kw_only=True)
class ParamSpec:
    """One autopilot parameter as exposed through the MAVLink parameter protocol."""

    name: str
    """MAVLink param_id (at most 16 characters)."""
    default: float
    """Value at boot (before per-vehicle overrides)."""
    minimum: float
    """Smallest accepted value; PARAM_SET outside [minimum, maximum] is refused."""
    maximum: float
    """Largest accepted value."""
    doc: str
    """Meaning and unit."""


def _sim_params(airframe: AirframeParams) -> tuple[ParamSpec, ...]:
    """Dynamics parameters shared by both personalities (eq. 3 and its limits)."""
    return (
        ParamSpec(name="SIM_C1", default=airframe.c1_per_s, minimum=0.01, maximum=100.0,
                  doc="speed loop bandwidth c1 of eq. (3), 1/s"),
        ParamSpec(name="SIM_C2", default=airframe.c2_per_s, minimum=0.01, maximum=100.0,
                  doc="flight-path-angle loop bandwidth c2 of eq. (3), 1/s"),
        ParamSpec(name="SIM_C3", default=airframe.c3_per_s, minimum=0.01, maximum=100.0,
                  doc="course loop bandwidth c3 of eq. (3), 1/s"),
        ParamSpec(name="SIM_GAMMA_MAX", default=math.degrees(airframe.gamma_max_rad),
                  minimum=1.0, maximum=89.0, doc="largest |flight-path angle|, deg"),
        ParamSpec(name="SIM_TURN_RATE", default=math.degrees(airframe.chi_rate_max_rad_s),
                  minimum=0.1, maximum=360.0, doc="largest |turn rate|, deg/s"),
        ParamSpec(name="SIM_ARM_DELAY", default=0.0, minimum=0.0, maximum=120.0,
                  doc="arming is refused for this long after boot (as real EKFs settle), s"),
    )


# ---------------------------------------------------------------------------
# Personalities: the mode tables, parameter names and command rules that differ


@dataclass(frozen=True)
class WireMode:
    """A wire mode: what HEARTBEAT.custom_mode carries and what the vehicle does in it."""

    name: str
    """Mode name as ground stations print it."""
    custom_mode: int
    """HEARTBEAT.custom_mode value."""
    behaviour: Behaviour
    """Behaviour in the air."""


class Personality:
    """The differences between autopilots, as data plus a few rules; one subclass each."""

    key: str = ""
    autopilot: int = 0
    """HEARTBEAT.autopilot."""
    vehicle_type: int = MAV_TYPE_FIXED_WING
    """HEARTBEAT.type."""
    flight_sw_version: int = 0
    """AUTOPILOT_VERSION.flight_sw_version (major << 24 | minor << 16 | patch << 8 | type)."""
    modes: tuple[WireMode, ...] = ()
    hold_mode: str = ""
    """Mode name of hold/loiter: airborne vehicles boot in it, failsafes fall back to it."""
    rtl_mode: str = ""
    """Mode name of return-to-launch."""
    takeoff_mode: str = ""
    land_mode: str | None = None
    guided_mode: str = ""
    """The companion-controlled mode (OFFBOARD / GUIDED)."""
    streams_by_default: bool = True
    """PX4 streams telemetry unasked; ArduPilot only after REQUEST_DATA_STREAM /
    SET_MESSAGE_INTERVAL (AUTOPILOT_FACTS)."""
    # parameter names of the shared behaviour
    p_speed_min = ""
    p_speed_max = ""
    p_cruise = ""
    p_loiter_radius = ""
    p_takeoff_alt = ""
    p_rtl_alt = ""

    def params(self, airframe: AirframeParams, cruise_m_s: float) -> tuple[ParamSpec, ...]:
        """Every parameter of this personality with its default."""
        shared = self._flight_params(airframe, cruise_m_s)
        return _sim_params(airframe) + shared + self._own_params()

    def _flight_params(
        self, airframe: AirframeParams, cruise_m_s: float
    ) -> tuple[ParamSpec, ...]:
        """The shared behaviour's parameters, under this autopilot's names."""
        return (
            ParamSpec(name=self.p_speed_min, default=airframe.v_min_m_s, minimum=0.5,
                      maximum=1000.0, doc="lowest speed = dynamics v_min, m/s"),
            ParamSpec(name=self.p_speed_max, default=airframe.v_max_m_s, minimum=0.5,
                      maximum=1000.0, doc="highest speed = dynamics v_max, m/s"),
            ParamSpec(name=self.p_cruise, default=cruise_m_s, minimum=0.5, maximum=1000.0,
                      doc="cruise speed of the autonomous modes, m/s"),
            ParamSpec(name=self.p_loiter_radius, default=300.0, minimum=10.0, maximum=10000.0,
                      doc="loiter (hold) radius, m"),
            ParamSpec(name=self.p_takeoff_alt, default=50.0, minimum=1.0, maximum=5000.0,
                      doc="takeoff altitude above home when none is given, m"),
            ParamSpec(name=self.p_rtl_alt, default=100.0, minimum=1.0, maximum=5000.0,
                      doc="return altitude above home, m"),
        )

    def _own_params(self) -> tuple[ParamSpec, ...]:
        """Parameters only this autopilot has (failsafes)."""
        raise NotImplementedError

    def mode_by_name(self, name: str) -> WireMode:
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(name)

    def mode_from_custom(self, custom_mode: int) -> WireMode | None:
        for m in self.modes:
            if m.custom_mode == custom_mode:
                return m
        return None

    def mode_from_do_set_mode(self, p1: float, p2: float, p3: float) -> WireMode | None:
        """The mode DO_SET_MODE (param1 base mode, param2/param3 custom) asks for, or None."""
        raise NotImplementedError

    def base_mode(self, mode: WireMode, armed: bool) -> int:
        flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
        if mode.behaviour in (Behaviour.OFFBOARD, Behaviour.GUIDED, Behaviour.LOITER,
                              Behaviour.RTL, Behaviour.TAKEOFF, Behaviour.LAND):
            flags |= MAV_MODE_FLAG_GUIDED_ENABLED | MAV_MODE_FLAG_AUTO_ENABLED
        if armed:
            flags |= MAV_MODE_FLAG_SAFETY_ARMED
        return flags


def _px4_custom(main: int, sub: int = 0) -> int:
    """PX4 custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


class Px4(Personality):
    """PX4 fixed-wing: OFFBOARD needs a setpoint stream first; offboard-loss failsafe."""

    key = "px4"
    autopilot = MAV_AUTOPILOT_PX4
    flight_sw_version = (1 << 24) | (15 << 16) | (0 << 8) | 255
    modes = (
        WireMode("MANUAL", _px4_custom(1), Behaviour.CRUISE),
        WireMode("ALTCTL", _px4_custom(2), Behaviour.CRUISE),
        WireMode("POSCTL", _px4_custom(3), Behaviour.CRUISE),
        WireMode("AUTO.TAKEOFF", _px4_custom(4, 2), Behaviour.TAKEOFF),
        WireMode("AUTO.LOITER", _px4_custom(4, 3), Behaviour.LOITER),
        WireMode("AUTO.RTL", _px4_custom(4, 5), Behaviour.RTL),
        WireMode("AUTO.LAND", _px4_custom(4, 6), Behaviour.LAND),
        WireMode("OFFBOARD", _px4_custom(6), Behaviour.OFFBOARD),
        WireMode("STABILIZED", _px4_custom(7), Behaviour.CRUISE),
    )
    hold_mode = "AUTO.LOITER"
    rtl_mode = "AUTO.RTL"
    takeoff_mode = "AUTO.TAKEOFF"
    land_mode = "AUTO.LAND"
    guided_mode = "OFFBOARD"
    streams_by_default = True
    p_speed_min = "FW_AIRSPD_MIN"
    p_speed_max = "FW_AIRSPD_MAX"
    p_cruise = "FW_AIRSPD_TRIM"
    p_loiter_radius = "NAV_LOITER_RAD"
    p_takeoff_alt = "MIS_TAKEOFF_ALT"
    p_rtl_alt = "RTL_RETURN_ALT"

    def _own_params(self) -> tuple[ParamSpec, ...]:
        return (
            ParamSpec(name="COM_OF_LOSS_T", default=1.0, minimum=0.1, maximum=60.0,
                      doc="offboard setpoint-loss timeout, s"),
            ParamSpec(name="COM_OBL_RC_ACT", default=0.0, minimum=0.0, maximum=5.0,
                      doc="offboard-loss action: 0,1,2,5 hold (AUTO.LOITER), 3 return, 4 land"),
            ParamSpec(name="COM_DL_LOSS_T", default=10.0, minimum=1.0, maximum=300.0,
                      doc="companion/GCS heartbeat-loss timeout, s"),
            ParamSpec(name="NAV_DLL_ACT", default=0.0, minimum=0.0, maximum=3.0,
                      doc="heartbeat-loss action: 0 off, 1 hold, 2 return, 3 land"),
        )

    def mode_from_do_set_mode(self, p1: float, p2: float, p3: float) -> WireMode | None:
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return None
        if not int(p1) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        sub = int(p3) if math.isfinite(p3) else 0
        main = int(p2)
        if main == 4 and sub == 0:
            sub = 3  # AUTO without a sub mode: PX4 picks Hold (AUTO.LOITER)
        if not (0 <= main < 256 and 0 <= sub < 256):
            return None
        return self.mode_from_custom(_px4_custom(main, sub))


class ArduPlane(Personality):
    """ArduPlane: GUIDED with the GUIDED_CHANGE_* slews; GCS heartbeat-loss failsafe."""

    key = "ardupilot-plane"
    autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA
    flight_sw_version = (4 << 24) | (7 << 16) | (0 << 8) | 0  # 4.7.0-dev
    modes = (
        WireMode("MANUAL", 0, Behaviour.CRUISE),
        WireMode("CIRCLE", 1, Behaviour.LOITER),
        WireMode("STABILIZE", 2, Behaviour.CRUISE),
        WireMode("FBWA", 5, Behaviour.CRUISE),
        WireMode("FBWB", 6, Behaviour.CRUISE),
        WireMode("CRUISE", 7, Behaviour.CRUISE),
        WireMode("RTL", 11, Behaviour.RTL),
        WireMode("LOITER", 12, Behaviour.LOITER),
        WireMode("TAKEOFF", 13, Behaviour.TAKEOFF),
        WireMode("GUIDED", 15, Behaviour.GUIDED),
    )
    hold_mode = "LOITER"
    rtl_mode = "RTL"
    takeoff_mode = "TAKEOFF"
    land_mode = None
    guided_mode = "GUIDED"
    streams_by_default = False
    p_speed_min = "AIRSPEED_MIN"
    p_speed_max = "AIRSPEED_MAX"
    p_cruise = "AIRSPEED_CRUISE"
    p_loiter_radius = "WP_LOITER_RAD"
    p_takeoff_alt = "TKOFF_ALT"
    p_rtl_alt = "RTL_ALTITUDE"

    def _own_params(self) -> tuple[ParamSpec, ...]:
        return (
            ParamSpec(name="FS_GCS_ENABL", default=1.0, minimum=0.0, maximum=1.0,
                      doc="1: companion/GCS heartbeat loss triggers FS_LONG_ACTN"),
            ParamSpec(name="FS_LONG_TIMEOUT", default=5.0, minimum=1.0, maximum=300.0,
                      doc="companion/GCS heartbeat-loss timeout, s"),
            ParamSpec(name="FS_LONG_ACTN", default=1.0, minimum=0.0, maximum=2.0,
                      doc="heartbeat-loss action: 0/1 RTL, 2 glide (LAND behaviour)"),
            ParamSpec(name="GUID_TIMEOUT", default=3.0, minimum=0.1, maximum=60.0,
                      doc="velocity setpoints in GUIDED expire after this long (as "
                          "ArduCopter), s"),
        )

    def mode_from_do_set_mode(self, p1: float, p2: float, p3: float) -> WireMode | None:
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return None
        if not int(p1) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        return self.mode_from_custom(int(p2))


PERSONALITIES: Mapping[str, Callable[[], Personality]] = {"px4": Px4, "ardupilot-plane": ArduPlane}
"""Registry of personalities by CLI name."""


def personality(name: str) -> Personality:
    """The personality registered under ``name`` (``px4`` or ``ardupilot-plane``)."""
    try:
        return PERSONALITIES[name]()
    except KeyError:
        raise SimError(f"unknown personality {name!r}; choose from {sorted(PERSONALITIES)}") \
            from None


# ---------------------------------------------------------------------------
# Guidance laws used by the behaviours (pure functions, per vehicle)

LOITER_GAIN = 2.0
"""Radial-error gain k of the loiter law chi^c = theta - s (pi/2 + atan(k (rho - R) / R))."""
ALT_GAIN_PER_S = 0.5
"""Altitude loop: climb-rate command = ALT_GAIN (h^c - h), m/s per m."""
ARDUPLANE_ALT_RATE_QUIRK = 1.0 / 30.0
"""ArduPlane moves its GUIDED_CHANGE_ALTITUDE target by ``rate`` per control step, not per
second: with p3 = 3 m/s SITL climbed ~0.1 m/s (AUTOPILOT_FACTS). The effective rate of a
non-zero p3 is p3 times this factor; p3 = 0 climbs at the maximum rate."""
MAX_POSITION_M = 1.0e7
"""Setpoint / target positions farther than this from home (any axis) are refused, m."""
MAX_SPEED_M_S = 1000.0
"""Setpoint velocity components above this are refused, m/s."""
MAX_ACCEL_M_S2 = 1000.0
"""Setpoint acceleration components above this are refused, m/s^2."""
MAX_ALTITUDE_M = 1.0e5
"""Altitude arguments (takeoff, GUIDED_CHANGE_ALTITUDE) beyond +-this are refused, m."""
GLIDE_GAMMA_FRACTION = 0.3
"""LAND / unpowered glide flight-path angle as a fraction of -gamma_max."""


def gamma_for_altitude(u_m: float, u_target_m: float, v_m_s: float, gamma_max_rad: float,
                       climb_max_m_s: float = math.inf) -> float:
    """Flight-path command holding an altitude: climb rate k (h^c - h), clipped, over v.

    ``gamma^c = asin(clip(k (h^c - h), +-climb_max) / v)``, clipped to +-gamma_max.
    """
    climb = max(-climb_max_m_s, min(climb_max_m_s, ALT_GAIN_PER_S * (u_target_m - u_m)))
    s = max(-1.0, min(1.0, climb / max(v_m_s, 1e-3)))
    return max(-gamma_max_rad, min(gamma_max_rad, math.asin(s)))


def loiter_course(e_m: float, n_m: float, centre: tuple[float, float], radius_m: float,
                  clockwise: bool = True) -> float:
    """Course command that converges onto a circle around ``centre``.

    With d = p - c, rho = |d|, theta = atan2(d_n, d_e) and s = +1 for clockwise:
    ``chi^c = theta - s (pi/2 + atan(k (rho - R) / R))`` — the tangent on the circle,
    turned inwards outside it and outwards inside it.
    """
    de, dn = e_m - centre[0], n_m - centre[1]
    rho = math.hypot(de, dn)
    theta = math.atan2(dn, de)
    s = 1.0 if clockwise else -1.0
    return theta - s * (math.pi / 2 + math.atan(LOITER_GAIN * (rho - radius_m) / radius_m))


def velocity_to_track(v_enu: tuple[float, float, float]) -> tuple[float, float, float] | None:
    """Track command of a velocity setpoint: ``v_g^c = |v|, gamma^c = asin(v_up / |v|),
    chi^c = atan2(v_north, v_east)``; ``None`` for a (near) zero vector."""
    ve, vn, vu = v_enu
    speed = math.sqrt(ve * ve + vn * vn + vu * vu)
    if speed < 1e-3:
        return None
    return speed, math.asin(max(-1.0, min(1.0, vu / speed))), math.atan2(vn, ve)


def acceleration_feedforward(track: tuple[float, float, float],
                             a_enu: tuple[float, float, float],
                             c: tuple[float, float, float]) -> tuple[float, float, float]:
    """``C^-1 W^-1 a`` of eq. (21) at the track state ``(v, gamma, chi)``.

    W^-1 is the dynamics model's (:func:`sim_vehicle.dynamics.w_inverse`).
    """
    rates = w_inverse(np.array([track]), np.array([a_enu]), v_floor_m_s=1e-3)[0]
    return float(rates[0] / c[0]), float(rates[1] / c[1]), float(rates[2] / c[2])


def wrap_pi(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    return float(wrap_angle(a))


def heading_deg_to_chi(heading_deg: float) -> float:
    """MAVLink heading (deg from north, clockwise) to course chi (rad from east, CCW)."""
    return wrap_pi(math.pi / 2 - math.radians(heading_deg))


# ---------------------------------------------------------------------------
# The autopilot of one vehicle


@dataclass(frozen=True, kw_only=True)
class VehicleConfig:
    """Static configuration of one simulated vehicle."""

    sysid: int
    """MAVLink system id."""
    airframe: AirframeParams = field(default_factory=AirframeParams)
    """Dynamics parameters at boot (PARAM_SET may change them later)."""
    cruise_m_s: float = 100.0
    """Cruise speed at boot, m/s (the paper's 100 m/s; ArduPlane SITL flies ~25)."""
    home_alt_m: float = 0.0
    """Home altitude AMSL, m (for commands given in AMSL)."""
    param_overrides: Mapping[str, float] = field(default_factory=dict)
    """Boot values replacing parameter defaults, by name."""


@dataclass
class _Guided:
    """ArduPlane GUIDED overrides (all cleared on mode change)."""

    speed_target: float | None = None
    speed_accel: float = 0.0
    speed_now: float | None = None
    chi_target: float | None = None
    chi_accel_m_s2: float = 0.05
    chi_now: float | None = None
    alt_target: float | None = None
    alt_rate: float = 0.0
    alt_now: float | None = None


class Autopilot:
    """Mode and command state machine of one vehicle (PX4 or ArduPlane personality).

    The adapter calls :meth:`command`, :meth:`set_mode_custom`, :meth:`setpoint`,
    :meth:`companion_heartbeat`, :meth:`set_param` as messages arrive, then once per
    dynamics step :meth:`control` for the track command. ``airborne`` tells the server
    whether to integrate the dynamics (a landed vehicle stands still).
    """

    def __init__(self, config: VehicleConfig, pers: Personality, state: TrackState, *,
                 airborne: bool) -> None:
        self.config = config
        self.personality = pers
        self.specs: dict[str, ParamSpec] = {
            s.name: s for s in pers.params(config.airframe, config.cruise_m_s)}
        self.param_names: tuple[str, ...] = tuple(self.specs)
        self.values: dict[str, float] = {n: s.default for n, s in self.specs.items()}
        for name, value in config.param_overrides.items():
            if name not in self.specs:
                raise SimError(f"vehicle {config.sysid}: unknown parameter {name!r}")
            self._check_param(name, value)
            self.values[name] = float(value)
        self.airframe = self._airframe_from_values(self.values)
        self.armed = airborne
        self.airborne = airborne
        self.mode = pers.mode_by_name(pers.hold_mode)
        self.texts: list[tuple[Severity, str]] = []
        """Outbox of STATUSTEXTs for the adapter to send (drained by it)."""
        self._last_state = state
        self._centre = (state.e_m, state.n_m)
        self._hold_alt = state.u_m
        self._hold_chi = state.chi_rad
        self._target: tuple[float, float, float] | None = None
        """Where RTL (or a position setpoint) flies before loitering there."""
        self._takeoff_done = False
        self._guided = _Guided()
        self._setpoint: Setpoint | None = None
        self._setpoint_time = -math.inf
        self._stream_start = -math.inf
        self._companion_time: float | None = None
        self._link_failsafe = False
        self._unpowered = False
        self._last_now = 0.0
        self._last_command: tuple[float, float, float] = (state.v_m_s, state.gamma_rad,
                                                          state.chi_rad)
        self._enter(self.mode, state)

    # -- parameters ---------------------------------------------------------

    def _airframe_from_values(self, values: Mapping[str, float]) -> AirframeParams:
        p = self.personality
        return replace(
            self.config.airframe,
            c1_per_s=values["SIM_C1"], c2_per_s=values["SIM_C2"], c3_per_s=values["SIM_C3"],
            v_min_m_s=values[p.p_speed_min], v_max_m_s=values[p.p_speed_max],
            gamma_max_rad=math.radians(values["SIM_GAMMA_MAX"]),
            chi_rate_max_rad_s=math.radians(values["SIM_TURN_RATE"]),
        )

    def _check_param(self, name: str, value: float) -> None:
        spec = self.specs[name]
        if not (math.isfinite(value) and spec.minimum <= value <= spec.maximum):
            raise SimError(f"{name}={value} outside [{spec.minimum}, {spec.maximum}]")

    def set_param(self, name: str, value: float) -> bool:
        """PARAM_SET: apply and return True, or refuse (unknown, out of range, or an
        inconsistent airframe such as v_min >= v_max) and return False."""
        if name not in self.specs:
            return False
        try:
            self._check_param(name, value)
            trial = dict(self.values)
            trial[name] = float(value)
            airframe = self._airframe_from_values(trial)
        except (SimError, ValueError) as exc:
            self.texts.append((Severity.WARNING, f"param {name} refused: {exc}"[:50]))
            return False
        self.values = trial
        self.airframe = airframe
        return True

    @property
    def cruise_m_s(self) -> float:
        return self.values[self.personality.p_cruise]

    @property
    def loiter_radius_m(self) -> float:
        return self.values[self.personality.p_loiter_radius]

    # -- status -------------------------------------------------------------

    @property
    def custom_mode(self) -> int:
        return self.mode.custom_mode

    @property
    def base_mode(self) -> int:
        return self.personality.base_mode(self.mode, self.armed)

    @property
    def landed_state(self) -> LandedState:
        if not self.airborne:
            return LandedState.ON_GROUND
        if self.mode.behaviour is Behaviour.TAKEOFF and not self._takeoff_done:
            return LandedState.TAKEOFF
        if self.mode.behaviour is Behaviour.LAND or self._unpowered:
            return LandedState.LANDING
        return LandedState.IN_AIR

    def _say(self, text: str, severity: Severity = Severity.INFO) -> None:
        self.texts.append((severity, text[:50]))

    # -- modes --------------------------------------------------------------

    def _enter(self, mode: WireMode, s: TrackState) -> None:
        """Switch mode and set the behaviour's reference from the current state."""
        self.mode = mode
        self._guided = _Guided()
        self._target = None
        self._takeoff_done = False
        self._hold_alt = s.u_m
        self._hold_chi = s.chi_rad
        r = self.loiter_radius_m
        # Loiter centre to the right of the track at R: the vehicle is already on the
        # clockwise circle, tangentially.
        self._centre = (s.e_m + r * math.sin(s.chi_rad), s.n_m - r * math.cos(s.chi_rad))
        if mode.behaviour is Behaviour.RTL:
            self._target = (0.0, 0.0, self.values[self.personality.p_rtl_alt])

    def _set_mode(self, mode: WireMode, now_s: float) -> MavResult:
        s = self._last_state
        b = mode.behaviour
        if b is Behaviour.OFFBOARD and not self._offboard_ready(now_s):
            self._say("Offboard: no setpoint stream, switch refused", Severity.WARNING)
            return MavResult.TEMPORARILY_REJECTED
        if not self.airborne:
            if b is Behaviour.TAKEOFF:
                self._enter(mode, s)
                if self.armed:
                    self._start_takeoff(None)
                return MavResult.ACCEPTED
            if b in (Behaviour.OFFBOARD, Behaviour.GUIDED, Behaviour.RTL, Behaviour.LAND):
                self._say(f"Mode {mode.name} refused on the ground", Severity.WARNING)
                return MavResult.DENIED
        if mode is not self.mode:  # setting the current mode again changes nothing
            self._enter(mode, s)
        return MavResult.ACCEPTED

    def set_mode_custom(self, custom_mode: int, now_s: float) -> MavResult:
        """SET_MODE message (custom_mode as in HEARTBEAT)."""
        mode = self.personality.mode_from_custom(custom_mode)
        if mode is None:
            return MavResult.DENIED
        return self._set_mode(mode, now_s)

    def _start_takeoff(self, alt_amsl_m: float | None) -> None:
        p = self.personality
        alt = self.values[p.p_takeoff_alt] if alt_amsl_m is None else \
            alt_amsl_m - self.config.home_alt_m
        self._hold_alt = max(alt, self._last_state.u_m + 1.0)
        self.airborne = True
        self._say(f"Takeoff to {self._hold_alt:.0f} m")

    # -- inputs -------------------------------------------------------------

    def companion_heartbeat(self, now_s: float) -> None:
        """A HEARTBEAT from a GCS or companion (any other system that is not a vehicle).

        The heartbeat-loss failsafe fires once per loss: a heartbeat re-arms it."""
        self._companion_time = now_s
        self._link_failsafe = False

    def _offboard_ready(self, now_s: float) -> bool:
        """PX4: setpoints must have streamed (> 2 Hz, no gap > 0.5 s) for over 1 s."""
        return now_s - self._setpoint_time <= 0.5 and now_s - self._stream_start >= 1.0

    def setpoint(self, sp: Setpoint, now_s: float) -> bool:
        """SET_POSITION_TARGET_*: returns False (ignored) for non-finite or out-of-range
        values (see MAX_POSITION_M, MAX_SPEED_M_S, MAX_ACCEL_M_S2)."""
        for vec, limit in ((sp.position_enu_m, MAX_POSITION_M),
                           (sp.velocity_enu_m_s, MAX_SPEED_M_S),
                           (sp.acceleration_enu_m_s2, MAX_ACCEL_M_S2)):
            if vec is not None and not all(abs(c) <= limit for c in vec):  # NaN fails too
                return False
        if sp.position_enu_m is None and sp.velocity_enu_m_s is None:
            return False
        if isinstance(self.personality, ArduPlane) and sp.velocity_enu_m_s is None:
            # ArduPlane: a position target moves the guided point (it persists, as
            # DO_REPOSITION); only meaningful in GUIDED
            assert sp.position_enu_m is not None
            if self._in_guided():
                self._centre = (sp.position_enu_m[0], sp.position_enu_m[1])
                self._hold_alt = sp.position_enu_m[2]
            return True
        if now_s - self._setpoint_time > 0.5:  # a gap over 0.5 s (< 2 Hz) restarts the stream
            self._stream_start = now_s
        self._setpoint = sp
        self._setpoint_time = now_s
        return True

    def command(self, cmd: Command, now_s: float) -> MavResult:
        """COMMAND_LONG / COMMAND_INT addressed to this vehicle; the COMMAND_ACK result."""
        handlers: dict[int, Callable[[Command, float], MavResult]] = {
            Cmd.COMPONENT_ARM_DISARM: self._cmd_arm,
            Cmd.DO_SET_MODE: self._cmd_set_mode,
            Cmd.NAV_TAKEOFF: self._cmd_takeoff,
            Cmd.NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            Cmd.NAV_LOITER_UNLIM: self._cmd_loiter,
            Cmd.NAV_LAND: self._cmd_land,
            Cmd.DO_CHANGE_SPEED: self._cmd_change_speed,
            Cmd.DO_REPOSITION: self._cmd_reposition,
            Cmd.GUIDED_CHANGE_SPEED: self._cmd_guided_speed,
            Cmd.GUIDED_CHANGE_ALTITUDE: self._cmd_guided_alt,
            Cmd.GUIDED_CHANGE_HEADING: self._cmd_guided_heading,
        }
        handler = handlers.get(cmd.command)
        if handler is None:
            return MavResult.UNSUPPORTED
        return handler(cmd, now_s)

    def _cmd_arm(self, cmd: Command, now_s: float) -> MavResult:
        p1, p2 = cmd.params[0], cmd.params[1]
        if not math.isfinite(p1) or p1 not in (0.0, 1.0):
            return MavResult.DENIED
        force = p2 == FORCE_ARM_DISARM_MAGIC
        if p1 == 1.0:
            if self.armed:
                return MavResult.ACCEPTED
            if now_s < self.values["SIM_ARM_DELAY"] and not force:
                self._say("PreArm: EKF still settling", Severity.CRITICAL)
                return MavResult.FAILED
            self.armed = True
            self._say("Armed")
            if self.mode.behaviour is Behaviour.TAKEOFF and not self.airborne:
                self._start_takeoff(None)
            return MavResult.ACCEPTED
        if not self.armed:
            return MavResult.ACCEPTED
        if self.airborne and not force:
            self._say("Disarm refused: not landed", Severity.WARNING)
            return MavResult.DENIED
        self.armed = False
        self._say("Disarmed")
        if self.airborne:
            self._unpowered = True  # forced disarm in the air: unpowered glide to the ground
        return MavResult.ACCEPTED

    def _cmd_set_mode(self, cmd: Command, now_s: float) -> MavResult:
        p = cmd.params
        mode = self.personality.mode_from_do_set_mode(p[0], p[1], p[2])
        if mode is None:
            return MavResult.DENIED
        return self._set_mode(mode, now_s)

    def _cmd_takeoff(self, cmd: Command, now_s: float) -> MavResult:
        if self.airborne:
            return MavResult.DENIED
        if not self.armed:
            self._say("Takeoff refused: disarmed", Severity.WARNING)
            return MavResult.DENIED
        alt = cmd.params[6]
        if math.isfinite(alt) and not abs(alt) <= MAX_ALTITUDE_M:
            return MavResult.DENIED
        self._enter(self.personality.mode_by_name(self.personality.takeoff_mode),
                    self._last_state)
        self._start_takeoff(alt if math.isfinite(alt) else None)
        return MavResult.ACCEPTED

    def _cmd_rtl(self, cmd: Command, now_s: float) -> MavResult:
        return self._set_mode(self.personality.mode_by_name(self.personality.rtl_mode), now_s)

    def _cmd_loiter(self, cmd: Command, now_s: float) -> MavResult:
        return self._set_mode(self.personality.mode_by_name(self.personality.hold_mode), now_s)

    def _cmd_land(self, cmd: Command, now_s: float) -> MavResult:
        if self.personality.land_mode is None:
            return MavResult.UNSUPPORTED
        return self._set_mode(self.personality.mode_by_name(self.personality.land_mode), now_s)

    def _cmd_change_speed(self, cmd: Command, now_s: float) -> MavResult:
        if isinstance(self.personality, ArduPlane):
            return self._cmd_change_speed_arduplane(cmd)
        speed = cmd.params[1]
        if not math.isfinite(speed):
            return MavResult.DENIED
        if speed == -1.0 or speed == -2.0:  # "no change" / "default"
            return MavResult.ACCEPTED
        if not self.airframe.v_min_m_s <= speed <= self.airframe.v_max_m_s:
            return MavResult.DENIED
        self.values[self.personality.p_cruise] = speed
        return MavResult.ACCEPTED

    def _cmd_change_speed_arduplane(self, cmd: Command) -> MavResult:
        """ArduPlane's MAV_CMD_DO_CHANGE_SPEED: only in a mode that uses it (GUIDED here;
        AUTO is not simulated), else FAILED; p1 = 0 or 2 airspeed in AIRSPEED_MIN..MAX;
        p2 = -2 returns to AIRSPEED_CRUISE; anything refused by ``do_change_speed``
        (other speed types, NaN, <= 0, outside the limits) -> FAILED. The new speed is a
        GUIDED target (as GUIDED_CHANGE_SPEED with no slew): AIRSPEED_CRUISE is not
        changed, and a mode change forgets it."""
        if not self._in_guided():
            return MavResult.FAILED
        p1, speed = cmd.params[0], cmd.params[1]
        g = self._guided
        if speed == -2.0:
            g.speed_target = None
            g.speed_now = None
            return MavResult.ACCEPTED
        if not (math.isfinite(p1) and int(p1) in (SPEED_TYPE_AIRSPEED, 2)) \
                or not math.isfinite(speed) \
                or not (speed > 0 and self.airframe.v_min_m_s <= speed <= self.airframe.v_max_m_s):
            return MavResult.FAILED
        g.speed_target = speed
        g.speed_accel = 0.0
        g.speed_now = self._last_command[0]
        return MavResult.ACCEPTED

    def _cmd_reposition(self, cmd: Command, now_s: float) -> MavResult:
        target = cmd.target_enu_m
        if target is None or not self.airborne:
            return MavResult.DENIED
        s = self._last_state
        if not all(abs(c) <= MAX_POSITION_M for c in target if math.isfinite(c)):
            return MavResult.DENIED
        e = target[0] if math.isfinite(target[0]) else s.e_m
        n = target[1] if math.isfinite(target[1]) else s.n_m
        u = target[2] if math.isfinite(target[2]) else s.u_m
        p = self.personality
        if isinstance(p, ArduPlane):
            change_mode = math.isfinite(cmd.params[1]) and int(cmd.params[1]) & 1
            if self.mode.behaviour is not Behaviour.GUIDED:
                if not change_mode:
                    return MavResult.FAILED
                self._enter(p.mode_by_name(p.guided_mode), s)
        else:
            self._enter(p.mode_by_name(p.hold_mode), s)
        self._centre = (e, n)
        self._hold_alt = u
        return MavResult.ACCEPTED

    def _in_guided(self) -> bool:
        return self.mode.behaviour is Behaviour.GUIDED and self.airborne

    def _cmd_guided_speed(self, cmd: Command, now_s: float) -> MavResult:
        # ArduPlane: only in GUIDED (else FAILED); only airspeed type (else DENIED);
        # outside AIRSPEED_MIN..MAX -> FAILED (observed on 4.7 SITL, AUTOPILOT_FACTS).
        if not isinstance(self.personality, ArduPlane):
            return MavResult.UNSUPPORTED
        if not self._in_guided():
            return MavResult.FAILED
        p1, p2, p3 = cmd.params[0], cmd.params[1], cmd.params[2]
        if not (math.isfinite(p1) and int(p1) == SPEED_TYPE_AIRSPEED) or not math.isfinite(p2):
            return MavResult.DENIED
        if not self.airframe.v_min_m_s <= p2 <= self.airframe.v_max_m_s:
            return MavResult.FAILED
        g = self._guided
        g.speed_target = p2
        # param3 = acceleration, 0 (or NaN: unused) takes effect at once
        g.speed_accel = abs(p3) if math.isfinite(p3) else 0.0
        if g.speed_now is None:
            g.speed_now = self._last_command[0]
        return MavResult.ACCEPTED

    def _cmd_guided_heading(self, cmd: Command, now_s: float) -> MavResult:
        if not isinstance(self.personality, ArduPlane):
            return MavResult.UNSUPPORTED
        if not self._in_guided():
            return MavResult.FAILED
        p1, p2, p3 = cmd.params[0], cmd.params[1], cmd.params[2]
        g = self._guided
        if math.isfinite(p1) and int(p1) == HEADING_TYPE_DEFAULT:
            # ArduPlane checks the heading range first, then clears the override; the
            # heading itself is unused here, so NaN (MAVSDK's "unused") is accepted
            if math.isfinite(p2) and not 0.0 <= p2 < 360.0:
                return MavResult.DENIED
            g.chi_target = None
            g.chi_now = None
            return MavResult.ACCEPTED
        if not math.isfinite(p2) or not 0.0 <= p2 < 360.0:
            return MavResult.DENIED
        if not math.isfinite(p1) or int(p1) not in (HEADING_TYPE_COURSE_OVER_GROUND,
                                                    HEADING_TYPE_HEADING):
            return MavResult.DENIED
        g.chi_target = heading_deg_to_chi(p2)
        # param3 = lateral acceleration limit, at least 0.05 m/s^2 (ArduPlane)
        g.chi_accel_m_s2 = max(p3, 0.05) if math.isfinite(p3) else 0.05
        if g.chi_now is None:
            g.chi_now = self._last_state.chi_rad
        return MavResult.ACCEPTED

    def _cmd_guided_alt(self, cmd: Command, now_s: float) -> MavResult:
        if not isinstance(self.personality, ArduPlane):
            return MavResult.UNSUPPORTED
        if not self._in_guided():
            return MavResult.FAILED
        z = cmd.params[6]
        if not abs(z) <= MAX_ALTITUDE_M or z in (-1.0, 0.0):  # ArduPlane refuses -1 and 0
            return MavResult.DENIED
        frame = Frame.GLOBAL_RELATIVE_ALT if cmd.frame is None else cmd.frame
        if frame in (Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL_RELATIVE_ALT_INT,
                     Frame.GLOBAL_TERRAIN_ALT, Frame.GLOBAL_TERRAIN_ALT_INT):
            target = z  # flat earth: terrain altitude is altitude above home
        elif frame in (Frame.GLOBAL, Frame.GLOBAL_INT):
            target = z - self.config.home_alt_m
        else:
            return MavResult.DENIED
        p3 = cmd.params[2]
        g = self._guided
        g.alt_target = target
        g.alt_rate = abs(p3) if math.isfinite(p3) else 0.0
        if g.alt_now is None:
            g.alt_now = self._last_state.u_m
        return MavResult.ACCEPTED

    # -- failsafes ----------------------------------------------------------

    def _failsafes(self, now_s: float, s: TrackState) -> None:
        p = self.personality
        b = self.mode.behaviour
        if isinstance(p, Px4) and b is Behaviour.OFFBOARD and \
                now_s - self._setpoint_time > self.values["COM_OF_LOSS_T"]:
            act = int(self.values["COM_OBL_RC_ACT"])
            name = {3: p.rtl_mode, 4: p.land_mode or p.hold_mode}.get(act, p.hold_mode)
            self._say(f"Failsafe: offboard lost, {name}", Severity.CRITICAL)
            self._enter(p.mode_by_name(name), s)
            return
        if self._companion_time is None or self._link_failsafe or not self.airborne:
            return
        silent = now_s - self._companion_time
        if isinstance(p, ArduPlane):
            if self.values["FS_GCS_ENABL"] < 1.0 or silent <= self.values["FS_LONG_TIMEOUT"]:
                return
            if b in (Behaviour.RTL, Behaviour.LAND):
                return
            act = int(self.values["FS_LONG_ACTN"])
            self._link_failsafe = True
            self._say("Failsafe: GCS heartbeat lost", Severity.CRITICAL)
            self._enter(p.mode_by_name(p.rtl_mode), s)
            if act == 2:
                self._unpowered = True
        elif isinstance(p, Px4):
            act = int(self.values["NAV_DLL_ACT"])
            if act == 0 or silent <= self.values["COM_DL_LOSS_T"]:
                return
            if b in (Behaviour.RTL, Behaviour.LAND):
                return
            self._link_failsafe = True
            name = {1: p.hold_mode, 2: p.rtl_mode, 3: p.land_mode or p.hold_mode}[act]
            self._say(f"Failsafe: data link lost, {name}", Severity.CRITICAL)
            self._enter(p.mode_by_name(name), s)

    # -- the control step ---------------------------------------------------

    def control(self, now_s: float, s: TrackState) -> tuple[float, float, float]:
        """Track command (v_g^c, gamma^c, chi^c) for the next dynamics step at ``now_s``."""
        dt = max(0.0, now_s - self._last_now)
        self._last_now = now_s
        self._last_state = s
        self._failsafes(now_s, s)
        af = self.airframe
        cruise = min(max(self.cruise_m_s, af.v_min_m_s), af.v_max_m_s)
        if not self.airborne:
            self._last_command = (0.0, 0.0, s.chi_rad)
            return self._last_command
        b = self.mode.behaviour
        if self._unpowered or b is Behaviour.LAND:
            cmd = (af.v_min_m_s, -GLIDE_GAMMA_FRACTION * af.gamma_max_rad,
                   s.chi_rad if self._unpowered else self._hold_chi)
        elif b is Behaviour.TAKEOFF and not self._takeoff_done:
            if s.u_m >= self._hold_alt - 1.0:  # climb done: loiter here
                self._takeoff_done = True
                self._enter_loiter_here(s)
                if isinstance(self.personality, Px4):  # PX4 switches to Hold after takeoff
                    self._enter(self.personality.mode_by_name(self.personality.hold_mode), s)
            cmd = (cruise, gamma_for_altitude(s.u_m, self._hold_alt, s.v_m_s,
                                              af.gamma_max_rad), self._hold_chi)
        elif b is Behaviour.CRUISE:
            cmd = (cruise, gamma_for_altitude(s.u_m, self._hold_alt, s.v_m_s,
                                              af.gamma_max_rad), self._hold_chi)
        elif b is Behaviour.RTL and self._target is not None:
            cmd = self._goto(s, self._target, cruise)
        elif b is Behaviour.OFFBOARD:
            cmd = self._follow_setpoint(s, cruise) or self._loiter(s, cruise)
        elif b is Behaviour.GUIDED:
            cmd = self._guided_control(now_s, dt, s, cruise)
        else:  # LOITER, TAKEOFF done
            cmd = self._loiter(s, cruise)
        self._last_command = cmd
        return cmd

    def touchdown(self) -> None:
        """The server reports the vehicle reached the ground (u <= 0): it lands, disarms."""
        if self.airborne:
            self.airborne = False
            self._unpowered = False
            if self.armed:
                self.armed = False
            self._say("Landed, disarmed")
            self._enter(self.personality.mode_by_name(self.personality.hold_mode),
                        self._last_state)

    def _enter_loiter_here(self, s: TrackState) -> None:
        r = self.loiter_radius_m
        self._centre = (s.e_m + r * math.sin(s.chi_rad), s.n_m - r * math.cos(s.chi_rad))

    def _loiter(self, s: TrackState, speed: float) -> tuple[float, float, float]:
        chi = loiter_course(s.e_m, s.n_m, self._centre, self.loiter_radius_m)
        return speed, gamma_for_altitude(s.u_m, self._hold_alt, s.v_m_s,
                                         self.airframe.gamma_max_rad), chi

    def _goto(self, s: TrackState, target: tuple[float, float, float],
              speed: float) -> tuple[float, float, float]:
        """Fly straight to the target, then loiter around it at its altitude."""
        de, dn = target[0] - s.e_m, target[1] - s.n_m
        if math.hypot(de, dn) <= self.loiter_radius_m:
            self._centre = (target[0], target[1])
            self._hold_alt = target[2]
            self._target = None
            return self._loiter(s, speed)
        return speed, gamma_for_altitude(s.u_m, target[2], s.v_m_s,
                                         self.airframe.gamma_max_rad), math.atan2(dn, de)

    def _follow_setpoint(self, s: TrackState,
                         cruise: float) -> tuple[float, float, float] | None:
        sp = self._setpoint
        if sp is None:
            return None
        if sp.velocity_enu_m_s is not None:
            track = velocity_to_track(sp.velocity_enu_m_s)
            if track is None:  # zero velocity: hold the current track at the slowest speed
                return self.airframe.v_min_m_s, 0.0, s.chi_rad
            if sp.acceleration_enu_m_s2 is not None:
                af = self.airframe
                ff = acceleration_feedforward(track, sp.acceleration_enu_m_s2,
                                              (af.c1_per_s, af.c2_per_s, af.c3_per_s))
                # eq. (21): V^c = V + C^-1 W^-1 U
                track = (track[0] + ff[0], track[1] + ff[1], track[2] + ff[2])
            return track
        assert sp.position_enu_m is not None
        return self._goto(s, sp.position_enu_m, cruise)

    def _guided_control(self, now_s: float, dt: float, s: TrackState,
                        cruise: float) -> tuple[float, float, float]:
        af = self.airframe
        if self._setpoint is not None and \
                now_s - self._setpoint_time <= self.values.get("GUID_TIMEOUT", 3.0):
            follow = self._follow_setpoint(s, cruise)
            if follow is not None:
                self._hold_alt = s.u_m
                self._enter_loiter_here(s)
                return follow
        speed, gamma, chi = self._loiter(s, cruise)
        g = self._guided
        if g.speed_target is not None and g.speed_now is not None:
            step = g.speed_accel * dt if g.speed_accel > 0.0 else math.inf
            g.speed_now += max(-step, min(step, g.speed_target - g.speed_now))
            speed = g.speed_now
        if g.alt_target is not None and g.alt_now is not None:
            if g.alt_rate > 0.0:  # the observed ArduPlane slew, see ARDUPLANE_ALT_RATE_QUIRK
                step = g.alt_rate * ARDUPLANE_ALT_RATE_QUIRK * dt
                g.alt_now += max(-step, min(step, g.alt_target - g.alt_now))
            else:  # 0: maximum rate (limited by gamma_max only)
                g.alt_now = g.alt_target
            self._hold_alt = g.alt_now
            gamma = gamma_for_altitude(s.u_m, g.alt_now, s.v_m_s, af.gamma_max_rad)
        if g.chi_target is not None and g.chi_now is not None:
            # rate-limited turn: |chi_dot| <= a_lat / v (the lateral acceleration limit)
            step = g.chi_accel_m_s2 / max(s.v_m_s, 1e-3) * dt
            err = wrap_pi(g.chi_target - g.chi_now)
            g.chi_now = wrap_pi(g.chi_now + max(-step, min(step, err)))
            chi = g.chi_now
            self._enter_loiter_here(s)
        return speed, gamma, chi
