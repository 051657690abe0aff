"""Autopilot personalities: PX4 and ArduPilot mode and command semantics over the dynamics.

Pure (``math``, ``dataclasses``, ``enum``; no sockets, no pymavlink, no clock): every
method takes the simulated time ``now_s`` and the vehicle's track-layer state, and the
only output to the dynamics is the track command ``(v_g^c, gamma^c, chi^c)`` of eq. (3)
— or, for the multicopter personalities :class:`ArduCopter` and :class:`Px4Copter`
(``multicopter = True``), the command ``[v^c, a^ff, psi^c]`` of :mod:`sim_vehicle.copter`,
whose behaviours (hold, climb, return, land, the guided modes) live on
:class:`_Multicopter` and those two classes.
The MAVLink adapter (:mod:`sim_vehicle.link`) turns wire messages into calls here and
turns the results (``MavResult``, mode numbers, parameter values, status texts) back into
wire messages.

:class:`Autopilot` holds one vehicle's state and the behaviour every autopilot shares
(loiter, return, takeoff, glide); what differs between PX4 and ArduPlane — which answer a
command gets, what a setpoint means, which heartbeats count, which failsafe runs — lives
in methods of the :class:`Personality` subclasses :class:`Px4` and :class:`ArduPlane`
(as the Skybrush server keeps its autopilot differences on autopilot subclasses). Each
behaviour cites the autopilot source it follows or the SITL observation
(``AUTOPILOT_FACTS``: ``/work/shared/AUTOPILOT_FACTS.md``) it reproduces.

Frames: positions ``(e, n, u)`` in the ground frame G (East-North-Up, metres, origin at
home); course ``chi`` from +X (east) towards +Y (north). MAVLink headings are
``psi = pi/2 - chi`` (from north, clockwise). Command parameters arrive as the wire
floats; ``NaN`` in a parameter a command does not use is accepted (MAVLink allows it,
MAVSDK sends it). No wind: airspeed equals ground speed.

The numeric constants (command ids, results, mode numbers) are the MAVLink / PX4 /
ArduPilot values; ``tests/test_sim_personality.py`` checks them against pymavlink.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from enum import Enum, IntEnum

from sim_vehicle.copter import CopterParams
from sim_vehicle.dynamics import AirframeParams, wrap_angle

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


GLOBAL_FRAMES = frozenset({Frame.GLOBAL, Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL_INT,
                           Frame.GLOBAL_RELATIVE_ALT_INT, Frame.GLOBAL_TERRAIN_ALT,
                           Frame.GLOBAL_TERRAIN_ALT_INT})
"""Frames of SET_POSITION_TARGET_GLOBAL_INT (altitude AMSL, above home or above terrain)."""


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


class ParamType(IntEnum):
    """MAV_PARAM_TYPE of a parameter (its native type on the autopilot)."""

    INT8 = 2
    INT16 = 4
    INT32 = 6
    REAL32 = 9


MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_FIXED_WING = 1
MAV_TYPE_QUADROTOR = 2
MAV_TYPE_GCS = 6
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_SAFETY_ARMED = 128
FORCE_ARM_DISARM_MAGIC = 21196.0
"""COMPONENT_ARM_DISARM param2 that forces (dis)arming, MAVLink common."""
ARDUPILOT_FORCE_ARM_MAGIC_OLD = 2989.0
"""ArduPilot also forces arming with 2989 (``AP_Arming`` magic_force_arm_value_old)."""
SPEED_TYPE_AIRSPEED = 0
SPEED_TYPE_GROUNDSPEED = 1
HEADING_TYPE_COURSE_OVER_GROUND = 0
HEADING_TYPE_HEADING = 1
HEADING_TYPE_DEFAULT = 2
"""MAV_CMD_GUIDED_CHANGE_HEADING param1 = 2: clear the override (ArduPlane's
``handle_command_int_guided_slew_commands``: ``GUIDED_HEADING_NONE``, ACCEPTED)."""
DO_REPOSITION_FLAGS_CHANGE_MODE = 1
POSITION_TARGET_TYPEMASK_Z_IGNORE = 4
POSITION_TARGET_TYPEMASK_FORCE_SET = 512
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
    """PX4 OFFBOARD: fly the setpoints received since entering the mode."""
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
    """Position argument converted to G by the adapter (DO_REPOSITION) in the command's
    frame; NaN axes mean "keep current"."""
    via_int: bool = False
    """True when it came as COMMAND_INT (ArduPlane takes DO_REPOSITION only so)."""


@dataclass(frozen=True, kw_only=True)
class Setpoint:
    """A guidance setpoint in G (converted from SET_POSITION_TARGET_* by the adapter)."""

    position_enu_m: tuple[float, float, float] | None
    """Target position in G, or ``None`` when the type_mask ignores position."""
    velocity_enu_m_s: tuple[float, float, float] | None
    """Target velocity in G (east, north, up), or ``None`` when ignored."""
    acceleration_enu_m_s2: tuple[float, float, float] | None
    """Acceleration feed-forward in G, or ``None`` when ignored."""
    frame: int | None = None
    """coordinate_frame as sent (``None``: not known, taken as LOCAL_NED)."""
    type_mask: int | None = None
    """type_mask as sent (``None``: not known)."""
    z_up_m: float | None = None
    """The z / alt field as height above home whatever the type_mask says: ``-z`` of a
    local frame (not offset by the vehicle), a global frame's alt converted to above
    home. ArduPlane reads it (``None``: the position's up component)."""
    yaw_rad: float | None = None
    """Yaw target (MAVLink yaw: rad from north, clockwise), ``None`` when the type_mask
    ignores it (bit 10); multicopters turn their nose to it."""

    @property
    def is_global(self) -> bool:
        return self.frame is not None and self.frame in GLOBAL_FRAMES

    @property
    def z_field_m(self) -> float | None:
        if self.z_up_m is not None:
            return self.z_up_m
        return None if self.position_enu_m is None else self.position_enu_m[2]


@dataclass(frozen=True, kw_only=True)
class TrackState:
    """The track-layer state of one vehicle (one row of the dynamics state)."""

    e_m: float
    n_m: float
    u_m: float
    v_m_s: float
    gamma_rad: float
    chi_rad: float
    yaw_rad: float | None = None
    """A multicopter's yaw (MAVLink: rad from north, clockwise), independent of its course;
    ``None`` for fixed-wing vehicles (their nose is on the course)."""

    @property
    def velocity_enu_m_s(self) -> tuple[float, float, float]:
        """Eq. (2): v_g (cos gamma cos chi, cos gamma sin chi, sin gamma)."""
        h = self.v_m_s * math.cos(self.gamma_rad)
        return (h * math.cos(self.chi_rad), h * math.sin(self.chi_rad),
                self.v_m_s * math.sin(self.gamma_rad))


# ---------------------------------------------------------------------------
# Parameters


@dataclass(frozen=True, kw_only=True)
class ParamSpec:
    """One autopilot parameter as exposed through the MAVLink parameter protocol.

    No range checks: real autopilots store what PARAM_SET sends (PX4 and ArduPilot both
    accept FS_* values outside their documented ranges); the simulator keeps the
    dynamics valid by clamping what it derives from the values, never by refusing them.
    """

    name: str
    """MAVLink param_id (at most 16 characters)."""
    default: float
    """Value at boot (before per-vehicle overrides)."""
    doc: str
    """Meaning and unit."""
    mav_type: ParamType = ParamType.REAL32
    """Native type as the autopilot reports it in PARAM_VALUE (PX4: INT32 or REAL32;
    ArduPilot: INT8 / INT16 / INT32 / REAL32)."""


def _sim_params(airframe: AirframeParams) -> tuple[ParamSpec, ...]:
    """Dynamics parameters shared by both personalities (eq. 3 and its limits)."""
    return (
        ParamSpec(name="SIM_C1", default=airframe.c1_per_s,
                  doc="speed loop bandwidth c1 of eq. (3), 1/s (used clamped to 0.01..100)"),
        ParamSpec(name="SIM_C2", default=airframe.c2_per_s,
                  doc="flight-path-angle loop bandwidth c2 of eq. (3), 1/s (0.01..100)"),
        ParamSpec(name="SIM_C3", default=airframe.c3_per_s,
                  doc="course loop bandwidth c3 of eq. (3), 1/s (0.01..100)"),
        ParamSpec(name="SIM_GAMMA_MAX", default=math.degrees(airframe.gamma_max_rad),
                  doc="largest |flight-path angle|, deg (used clamped to 0.1..89)"),
        ParamSpec(name="SIM_TURN_RATE", default=math.degrees(airframe.chi_rate_max_rad_s),
                  doc="largest |turn rate|, deg/s (used clamped to 0.01..3600)"),
        ParamSpec(name="SIM_ARM_DELAY", default=0.0,
                  doc="arming is refused for this long after boot (as real EKFs settle), s"),
    )


def _c_cast(value: float, mav_type: ParamType) -> float:
    """ArduPilot's ``AP_Param::set_float``: an integer parameter gets the value plus
    0.01 away from zero, clamped to the type's range, truncated (a C cast)."""
    bounds = {ParamType.INT8: (-128, 127), ParamType.INT16: (-32768, 32767),
              ParamType.INT32: (-2**31, 2**31 - 1)}
    if mav_type not in bounds:
        return value
    lo, hi = bounds[mav_type]
    v = value + (0.01 if value >= 0 else -0.01)
    return float(math.trunc(max(lo, min(hi, v))))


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


# --- wire behaviour constants (read by link.py; owned by the wire layer) ---
MSG_HEARTBEAT, MSG_SYS_STATUS, MSG_SYSTEM_TIME, MSG_GPS_RAW_INT, MSG_RAW_IMU = 0, 1, 2, 24, 27
MSG_ATTITUDE, MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED = 30, 31, 32
MSG_GLOBAL_POSITION_INT, MSG_VFR_HUD, MSG_ALTITUDE, MSG_BATTERY_STATUS = 33, 74, 141, 147
MSG_AUTOPILOT_VERSION, MSG_EKF_STATUS_REPORT, MSG_HOME_POSITION = 148, 193, 242
MSG_EXTENDED_SYS_STATE, MSG_ODOMETRY = 245, 331
CAP_MISSION_FLOAT, CAP_PARAM_FLOAT, CAP_MISSION_INT, CAP_COMMAND_INT = 1, 2, 4, 8
CAP_PARAM_ENCODE_BYTEWISE, CAP_FTP, CAP_SET_ATTITUDE_TARGET = 16, 32, 64
CAP_SET_POSITION_TARGET_LOCAL_NED, CAP_SET_POSITION_TARGET_GLOBAL_INT = 128, 256
CAP_SET_ACTUATOR_TARGET, CAP_FLIGHT_TERMINATION, CAP_MAVLINK2 = 1024, 2048, 8192
CAP_MISSION_FENCE, CAP_MISSION_RALLY, CAP_PARAM_ENCODE_C_CAST = 16384, 32768, 131072
"""MAV_PROTOCOL_CAPABILITY bits (MAVLink common)."""
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_PROTOCOL_VERSION = 519
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520


class Personality:
    """The differences between autopilots: data plus the behaviour methods that differ.

    One instance per vehicle (it carries the firmware version). The behaviour methods
    take the vehicle's :class:`Autopilot` and act on its shared primitives.
    """

    key: str = ""
    autopilot: int = 0
    """HEARTBEAT.autopilot."""
    vehicle_type: int = MAV_TYPE_FIXED_WING
    """HEARTBEAT.type."""
    multicopter: bool = False
    """The vehicle flies the multicopter model (:mod:`sim_vehicle.copter`: velocity
    commands, hover, yaw) instead of the track model of eq. (1)-(3); the server steps it
    so and the control step returns a copter command."""
    default_airframe: str = "paper"
    """The airframe preset of vehicles that name none."""
    firmwares: tuple[str, ...] = ()
    """Firmware versions whose behaviour is modelled (``major.minor``)."""
    default_firmware: str = ""
    modes: tuple[WireMode, ...] = ()
    hold_mode: str = ""
    """Mode name of hold/loiter: airborne vehicles boot in it, failsafes fall back to it."""
    rtl_mode: str = ""
    """Mode name of return-to-launch."""
    takeoff_mode: str = ""
    land_mode: str | None = None
    guided_mode: str = ""
    """The companion-controlled mode (OFFBOARD / GUIDED)."""

    # --- wire behaviour (read by link.py) ---
    acks_set_mode_message: bool = False
    """The SET_MODE message (11) is answered with a COMMAND_ACK for DO_SET_MODE (176)."""
    acks_do_set_mode_early: bool = False
    """A taken DO_SET_MODE command is first acknowledged ACCEPTED by the MAVLink layer,
    then answered again with the mode change's verdict."""
    handles_request_data_stream: bool = False
    """REQUEST_DATA_STREAM sets the stream groups' rates (ArduPilot); else ignored."""
    stream_rates_hz: Mapping[str, Mapping[int, float]] = {}
    """Telemetry streamed from boot by link kind (``onboard`` / ``gcs``): message id -> Hz."""
    stream_groups: Mapping[int, tuple[int, ...]] = {}
    """REQUEST_DATA_STREAM groups: MAV_DATA_STREAM id -> message ids (ArduPilot)."""
    streamable: frozenset[int] = frozenset()
    """Message ids SET_MESSAGE_INTERVAL / REQUEST_MESSAGE may ask for."""
    unknown_message_interval_result: MavResult = MavResult.DENIED
    """SET_MESSAGE_INTERVAL of a message id it cannot send."""
    unknown_request_message_result: MavResult = MavResult.DENIED
    """REQUEST_MESSAGE of a message id it cannot send."""
    heartbeat_interval_result: MavResult = MavResult.ACCEPTED
    """SET_MESSAGE_INTERVAL of HEARTBEAT (the rate stays 1 Hz either way)."""
    capabilities: int = 0
    """AUTOPILOT_VERSION.capabilities (MAV_PROTOCOL_CAPABILITY bits)."""
    int32_params_bytewise: bool = False
    """INT32 parameters travel bytewise in the float field (PX4) rather than C-cast."""
    param_set_reply_index: int | None = None
    """param_index of the PARAM_VALUE answering a PARAM_SET (None: the real index)."""
    params_need_exact_sysid: bool = False
    """PARAM_* must name this system id (a broadcast target_system 0 is ignored)."""
    setpoint_local_frames: frozenset[int] = frozenset()
    """SET_POSITION_TARGET_LOCAL_NED frames taken (others dropped)."""
    setpoint_global_frames: frozenset[int] = frozenset()
    """SET_POSITION_TARGET_GLOBAL_INT frames taken (others dropped)."""

    def takes_command(self, command: int, target_system: int, target_component: int,
                      sysid: int) -> bool:
        """Whether a COMMAND_LONG / COMMAND_INT so addressed is handled."""
        return target_system in (0, sysid) and target_component in (0, 1)

    def not_taken_result(self, command: int, target_system: int) -> MavResult | None:
        """The ACK of a command :meth:`takes_command` refused (None: no ACK)."""
        return None

    def message_interval_refusal(self, params: tuple[float, ...]) -> MavResult | None:
        """SET_MESSAGE_INTERVAL refused for its params 3..7 (None: not refused)."""
        return None

    def interval_request_s(self, interval_us: float, default_s: float) -> float:
        """New interval of a SET_MESSAGE_INTERVAL, s (0: stop the stream)."""
        raise NotImplementedError

    def heartbeat_base_mode(self, mode: WireMode, armed: bool) -> int:
        """HEARTBEAT.base_mode as this autopilot fills it."""
        return self.base_mode(mode, armed)

    def heartbeat_system_status(self, armed: bool, airborne: bool, failsafe: bool) -> int:
        """HEARTBEAT.system_status as this autopilot fills it."""
        return MAV_STATE_ACTIVE if armed else MAV_STATE_STANDBY

    # parameter names of the shared behaviour
    p_speed_min = ""
    p_speed_max = ""
    p_cruise = ""
    p_loiter_radius = ""
    p_takeoff_alt = ""
    p_rtl_alt = ""
    loiter_radius_default_m = 0.0
    takeoff_alt_default_m = 0.0
    rtl_alt_default_m = 0.0

    def __init__(self, firmware: str | None = None) -> None:
        fw = self.default_firmware if firmware is None else firmware
        if fw not in self.firmwares:
            raise SimError(f"{self.key}: unknown firmware {fw!r}; choose from "
                           f"{list(self.firmwares)}")
        self.firmware = fw
        """Firmware version whose behaviour this instance models."""

    @property
    def flight_sw_version(self) -> int:
        """AUTOPILOT_VERSION.flight_sw_version (major << 24 | minor << 16 | patch << 8 |
        type) of :attr:`firmware`."""
        major, minor = (int(x) for x in self.firmware.split("."))
        return (major << 24) | (minor << 16) | self._sw_patch_and_type()

    def _sw_patch_and_type(self) -> int:
        return 0

    # -- parameters ---------------------------------------------------------

    def params(self, airframe: AirframeParams, cruise_m_s: float,
               copter: CopterParams | None = None) -> tuple[ParamSpec, ...]:
        """Every parameter of this personality with its default (``copter``: the
        multicopter model of a copter personality's vehicle)."""
        shared = self._flight_params(airframe, cruise_m_s)
        return _sim_params(airframe) + shared + self._own_params()

    def airframe_from_values(self, base: AirframeParams,
                             values: Mapping[str, float]) -> AirframeParams:
        """The track dynamics of the parameter values, clamped so any value keeps them
        valid."""
        v_min = _clamp(values[self.p_speed_min], 0.1, 1.0e4)
        return replace(
            base,
            c1_per_s=_clamp(values["SIM_C1"], 0.01, 100.0),
            c2_per_s=_clamp(values["SIM_C2"], 0.01, 100.0),
            c3_per_s=_clamp(values["SIM_C3"], 0.01, 100.0),
            v_min_m_s=v_min,
            v_max_m_s=_clamp(values[self.p_speed_max], v_min + 0.1, 1.0e4 + 0.1),
            gamma_max_rad=math.radians(_clamp(values["SIM_GAMMA_MAX"], 0.1, 89.0)),
            chi_rate_max_rad_s=math.radians(_clamp(values["SIM_TURN_RATE"], 0.01, 3600.0)),
        )

    def copter_from_values(self, base: CopterParams | None,
                           values: Mapping[str, float]) -> CopterParams | None:
        """The multicopter model of the parameter values (``None``: not a multicopter)."""
        return None

    def control(self, ap: Autopilot, now_s: float, dt: float,
                s: TrackState) -> tuple[float, ...]:
        """The command of one control step after the failsafes ran: the track command
        (v_g^c, gamma^c, chi^c) of the shared fixed-wing behaviours, or a multicopter's
        (velocity, acceleration feed-forward, yaw) command."""
        return ap.fly(now_s, dt, s)

    def setpoint_refused(self, ap: Autopilot, now_s: float) -> None:
        """A SET_POSITION_TARGET_* was refused (non-finite, out of range, a frame not
        taken): nothing happens unless overridden (ArduCopter stops)."""

    def _flight_params(
        self, airframe: AirframeParams, cruise_m_s: float
    ) -> tuple[ParamSpec, ...]:
        """The shared behaviour's parameters, under this autopilot's names."""
        return (
            ParamSpec(name=self.p_speed_min, default=airframe.v_min_m_s,
                      mav_type=self._speed_limit_type(),
                      doc="lowest airspeed = dynamics v_min, m/s"),
            ParamSpec(name=self.p_speed_max, default=airframe.v_max_m_s,
                      mav_type=self._speed_limit_type(),
                      doc="highest airspeed = dynamics v_max, m/s"),
            ParamSpec(name=self.p_cruise, default=cruise_m_s,
                      doc="cruise (trim) airspeed of the autonomous modes, m/s"),
            ParamSpec(name=self.p_loiter_radius, default=self.loiter_radius_default_m,
                      mav_type=self._loiter_radius_type(),
                      doc="loiter (hold) radius, m; negative: counter-clockwise"),
            ParamSpec(name=self.p_takeoff_alt, default=self.takeoff_alt_default_m,
                      mav_type=self._loiter_radius_type(),
                      doc="takeoff altitude above home when none is given, m"),
            ParamSpec(name=self.p_rtl_alt, default=self.rtl_alt_default_m,
                      doc="return altitude above home, m"),
        )

    def _speed_limit_type(self) -> ParamType:
        return ParamType.REAL32

    def _loiter_radius_type(self) -> ParamType:
        return ParamType.REAL32

    def _own_params(self) -> tuple[ParamSpec, ...]:
        """Parameters only this autopilot has (failsafes)."""
        raise NotImplementedError

    def store_param(self, spec: ParamSpec, value: float) -> float | None:
        """The value a PARAM_SET of ``value`` leaves in ``spec`` (``None``: dropped)."""
        if not math.isfinite(value):
            return None
        return float(value)

    # -- modes --------------------------------------------------------------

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

    def unknown_mode_result(self, p1: float, p2: float, p3: float) -> MavResult:
        """The answer to DO_SET_MODE / SET_MODE (as DO_SET_MODE params) naming no mode of
        this autopilot that is simulated; the mode does not change."""
        return MavResult.DENIED

    def mode_change_result(self, ap: Autopilot, mode: WireMode, now_s: float) -> MavResult:
        """Whether a commanded switch to ``mode`` is allowed now (ACCEPTED) or the refusal."""
        return MavResult.ACCEPTED

    def on_enter(self, ap: Autopilot, mode: WireMode) -> None:
        """Mode-specific work after :meth:`Autopilot.enter` set the shared references."""

    # -- commands and inputs --------------------------------------------------

    def command_handlers(self, ap: Autopilot) -> dict[int, Callable[[Command, float],
                                                                      MavResult | None]]:
        """The commands this autopilot answers, by id (the rest are UNSUPPORTED)."""
        return {
            Cmd.COMPONENT_ARM_DISARM: lambda c, t: self.arm_disarm(ap, c, t),
            Cmd.DO_SET_MODE: ap.cmd_set_mode,
            Cmd.NAV_TAKEOFF: lambda c, t: self.takeoff(ap, c, t),
            Cmd.NAV_RETURN_TO_LAUNCH: lambda c, t: ap.set_mode(
                self.mode_by_name(self.rtl_mode), t),
            Cmd.DO_CHANGE_SPEED: lambda c, t: self.change_speed(ap, c, t),
            Cmd.DO_REPOSITION: lambda c, t: self.reposition(ap, c, t),
        }

    def arm_disarm(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult | None:
        raise NotImplementedError

    def takeoff(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult:
        raise NotImplementedError

    def change_speed(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult:
        raise NotImplementedError

    def reposition(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult:
        raise NotImplementedError

    def setpoint(self, ap: Autopilot, sp: Setpoint, now_s: float) -> bool:
        """A valid SET_POSITION_TARGET_* (finite, in range) arrived; False if this
        autopilot finds nothing in it to take."""
        raise NotImplementedError

    def attitude_target(self, ap: Autopilot, roll_rad: float, pitch_rad: float,
                        type_mask: int, now_s: float) -> None:
        """A valid SET_ATTITUDE_TARGET arrived (Euler angles of its quaternion). Ignored
        unless overridden (PX4 fixed-wing attitude offboard is not simulated)."""

    def heartbeat_counts(self, ap: Autopilot, *, sysid: int, compid: int, mav_type: int,
                         autopilot: int) -> bool:
        """Whether a HEARTBEAT from this sender keeps the GCS-link failsafe quiet."""
        raise NotImplementedError

    def failsafes(self, ap: Autopilot, now_s: float, s: TrackState) -> None:
        """Run this autopilot's failsafes before the control step."""
        raise NotImplementedError

    def companion_control(self, ap: Autopilot, now_s: float, dt: float,
                          s: TrackState) -> tuple[float, float, float]:
        """Track command in the companion mode (OFFBOARD / GUIDED)."""
        raise NotImplementedError

    def armable(self, ap: Autopilot, now_s: float) -> bool:
        """This autopilot's own arming checks (besides SIM_ARM_DELAY)."""
        return True

    def takeoff_altitude_m(self, ap: Autopilot) -> float:
        """Climb-out altitude above home of a takeoff with no altitude given."""
        return ap.values[self.p_takeoff_alt]

    def after_takeoff(self, ap: Autopilot, s: TrackState) -> None:
        """The takeoff climb reached its altitude: loiter there (in the takeoff mode)."""
        ap.loiter_at(s.e_m, s.n_m)

    def auto_speed_m_s(self, ap: Autopilot) -> float:
        """Airspeed of the autonomous modes (loiter, return, takeoff)."""
        return ap.cruise_m_s

    def climb_max_m_s(self, ap: Autopilot) -> float:
        """Largest climb / sink rate of the altitude-holding behaviours (gamma_max aside)."""
        return math.inf


def _lroundf(x: float) -> int:
    """C ``lroundf``: the nearest integer, halves away from zero (``round`` in Python
    rounds halves to even). ``x`` must be finite."""
    return int(math.copysign(math.floor(abs(x) + 0.5), x))


def _px4_lroundf_int8(x: float) -> int | None:
    """``static_cast<int8_t>(lroundf(x))`` as PX4's commander reads ARM_DISARM param1
    (wrapping modulo 256); None for a non-finite or out-of-``long`` value (undefined in C:
    answered as an unsupported param)."""
    if not (math.isfinite(x) and abs(x) < 2.0**62):
        return None
    return (_lroundf(x) + 128) % 256 - 128


def _c_uint8(x: float) -> int:
    """``(uint8_t)x`` of a float as PX4 casts command params on x86/ARM SITL: truncated
    towards zero, the low byte kept; NaN and out-of-range values give 0."""
    if not (math.isfinite(x) and abs(x) < 2.0**31):
        return 0
    return math.trunc(x) & 0xFF


PX4_AUTO_SUB_MODES = frozenset({2, 3, 4, 5, 6, 8, 9, *range(10, 18)})
"""PX4_CUSTOM_SUB_MODE_AUTO_* commander switches to: TAKEOFF 2, LOITER 3, MISSION 4,
RTL 5, LAND 6, FOLLOW_TARGET 8, PRECLAND 9, EXTERNAL1-8 10-17 (1.15 / 1.16)."""


def _px4_custom(main: int, sub: int = 0) -> int:
    """PX4 custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


PX4_FW_TAKEOFF_MIN_ALT_M = 25.0
"""PX4 1.16.2 SITL's fixed-wing runway takeoff climbs to 25 m before AUTO.LOITER
(AUTOPILOT_FACTS) although MIS_TAKEOFF_ALT is 2.5 m (a multicopter value)."""
TIGHT_CIRCLE_FACTOR = 1.2
"""The tightest circle flown is this factor times the tightest turn radius
v / chi_rate_max of the airframe: PX4 FW circles a position-only offboard setpoint so
(1.16.2 SITL: 8-23 m from the point, AUTOPILOT_FACTS), and no loiter is flown tighter."""


class Px4(Personality):
    """PX4 fixed-wing (1.14-1.16): OFFBOARD entry and loss rules, offboard setpoints as
    ``FixedwingPositionControl`` flies them, commander's answers, NAV_DLL_ACT."""

    key = "px4"
    autopilot = MAV_AUTOPILOT_PX4
    firmwares = ("1.14", "1.15", "1.16")
    default_firmware = "1.16"
    modes: tuple[WireMode, ...] = (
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
    p_speed_min = "FW_AIRSPD_MIN"
    p_speed_max = "FW_AIRSPD_MAX"
    p_cruise = "FW_AIRSPD_TRIM"
    p_loiter_radius = "NAV_LOITER_RAD"
    p_takeoff_alt = "MIS_TAKEOFF_ALT"
    p_rtl_alt = "RTL_RETURN_ALT"
    loiter_radius_default_m = 80.0  # NAV_LOITER_RAD default (navigator_params.c)
    takeoff_alt_default_m = 2.5  # MIS_TAKEOFF_ALT default (mission_params.c)
    rtl_alt_default_m = 60.0  # RTL_RETURN_ALT default (rtl_params.c)

    # --- wire behaviour (read by link.py) ---
    # PX4 v1.16 src/modules/mavlink: mavlink_receiver.cpp (commands, SET_MODE, setpoints,
    # set_message_interval), mavlink_main.cpp (stream defaults, capabilities), heartbeat
    acks_set_mode_message = True  # SET_MODE becomes VEHICLE_CMD_DO_SET_MODE; commander acks

    @property
    def acks_do_set_mode_early(self) -> bool:  # type: ignore[override]
        """1.16: mavlink_receiver's MAV_CMD_DO_SET_MODE handler (PR #24704) forwards the
        command and acks it ACCEPTED at once, before commander's verdict (1.16.2 SITL:
        "ACCEPTED then TEMPORARILY_REJECTED"; fixed upstream by PR #27343, backported to
        1.16 after 1.16.2). The SET_MODE message is acked once, by commander."""
        return self.firmware == "1.16"
    handles_request_data_stream = False  # no handler (deprecated in PX4)
    stream_rates_hz = {
        "onboard": {  # MAVLINK_MODE_ONBOARD (SITL port 14540 + i)
            MSG_SYS_STATUS: 5.0, MSG_SYSTEM_TIME: 1.0, MSG_GPS_RAW_INT: 10.0,
            MSG_ATTITUDE: 100.0, MSG_ATTITUDE_QUATERNION: 50.0, MSG_LOCAL_POSITION_NED: 30.0,
            MSG_GLOBAL_POSITION_INT: 50.0, MSG_VFR_HUD: 10.0, MSG_ALTITUDE: 10.0,
            MSG_BATTERY_STATUS: 0.5, MSG_HOME_POSITION: 0.5, MSG_EXTENDED_SYS_STATE: 5.0,
            MSG_ODOMETRY: 30.0,
        },
        "gcs": {  # MAVLINK_MODE_NORMAL
            MSG_SYS_STATUS: 1.0, MSG_GPS_RAW_INT: 1.0, MSG_ATTITUDE: 15.0,
            MSG_LOCAL_POSITION_NED: 1.0, MSG_GLOBAL_POSITION_INT: 5.0, MSG_VFR_HUD: 4.0,
            MSG_ALTITUDE: 1.0, MSG_BATTERY_STATUS: 0.5, MSG_HOME_POSITION: 0.5,
            MSG_EXTENDED_SYS_STATE: 1.0,
        },
    }
    streamable = frozenset({
        MSG_HEARTBEAT, MSG_SYS_STATUS, MSG_SYSTEM_TIME, MSG_GPS_RAW_INT, MSG_ATTITUDE,
        MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED, MSG_GLOBAL_POSITION_INT, MSG_VFR_HUD,
        MSG_ALTITUDE, MSG_BATTERY_STATUS, MSG_AUTOPILOT_VERSION, MSG_HOME_POSITION,
        MSG_EXTENDED_SYS_STATE, MSG_ODOMETRY,
    })
    unknown_message_interval_result = MavResult.FAILED  # set_message_interval: PX4_ERROR
    unknown_request_message_result = MavResult.DENIED  # handle_request_message_command
    heartbeat_interval_result = MavResult.FAILED  # set_message_interval(HEARTBEAT): error
    capabilities = (CAP_MISSION_FLOAT | CAP_MISSION_INT | CAP_PARAM_FLOAT | CAP_COMMAND_INT
                    | CAP_PARAM_ENCODE_BYTEWISE | CAP_FTP | CAP_SET_ATTITUDE_TARGET
                    | CAP_SET_POSITION_TARGET_LOCAL_NED | CAP_SET_ACTUATOR_TARGET
                    | CAP_FLIGHT_TERMINATION | CAP_MAVLINK2 | CAP_MISSION_FENCE
                    | CAP_MISSION_RALLY)  # Mavlink::send_autopilot_capabilities
    int32_params_bytewise = True
    params_need_exact_sysid = True  # mavlink_parameters.cpp: target_system == sysid
    setpoint_local_frames = frozenset({Frame.LOCAL_NED, Frame.BODY_NED})
    setpoint_global_frames = frozenset({Frame.GLOBAL_INT, Frame.GLOBAL_RELATIVE_ALT_INT,
                                        Frame.GLOBAL_TERRAIN_ALT_INT})

    def takes_command(self, command: int, target_system: int, target_component: int,
                      sysid: int) -> bool:
        # evaluate_target_ok: only these two accept a broadcast (and any component)
        if command in (CMD_REQUEST_AUTOPILOT_CAPABILITIES, CMD_REQUEST_PROTOCOL_VERSION):
            return target_system in (0, sysid)
        return target_system == sysid and target_component in (0, 1)

    def not_taken_result(self, command: int, target_system: int) -> MavResult | None:
        if target_system == 0 and command == CMD_REQUEST_MESSAGE:
            return None  # observed on PX4 1.16.2 SITL: no ACK (AUTOPILOT_FACTS)
        return MavResult.FAILED  # handle_message_command_both: !target_ok -> FAILED

    def message_interval_refusal(self, params: tuple[float, ...]) -> MavResult | None:
        # 1.16: reserved params 3, 4 and 7 must be 0 or NaN, else FAILED
        if any(math.isfinite(v) and v != 0.0 for v in (params[2], params[3], params[6])):
            return MavResult.FAILED
        return None

    def interval_request_s(self, interval_us: float, default_s: float) -> float:
        if interval_us < -1e-5:  # any negative interval stops the stream
            return 0.0
        if interval_us > 1e-5:
            return interval_us * 1e-6
        return default_s  # 0: the link mode's default rate

    def heartbeat_base_mode(self, mode: WireMode, armed: bool) -> int:
        # get_mavlink_mode_state (fixed-wing): manual modes take pilot input
        flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if mode.name == "MANUAL":
            flags |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        elif mode.name in ("STABILIZED", "ALTCTL"):
            flags |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
        elif mode.name == "POSCTL":
            flags |= (MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
                      | MAV_MODE_FLAG_GUIDED_ENABLED)
        else:  # AUTO.*, OFFBOARD
            flags |= (MAV_MODE_FLAG_AUTO_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
                      | MAV_MODE_FLAG_GUIDED_ENABLED)
        return flags | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)

    def heartbeat_system_status(self, armed: bool, airborne: bool, failsafe: bool) -> int:
        if armed:  # heartbeat stream: armed -> ACTIVE, CRITICAL under a failsafe
            return MAV_STATE_CRITICAL if failsafe else MAV_STATE_ACTIVE
        return MAV_STATE_STANDBY
    OFFBOARD_LOSS_ACTIONS: Mapping[int, str] = {
        0: "POSCTL", 1: "ALTCTL", 2: "MANUAL", 3: "AUTO.RTL", 4: "AUTO.LAND",
        5: "AUTO.LOITER"}
    """COM_OBL_RC_ACT: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold;
    6 Terminate and 7 Disarm cut the motors (commander_params.c)."""
    DATALINK_LOSS_ACTIONS: Mapping[int, str] = {1: "AUTO.LOITER", 2: "AUTO.RTL",
                                                3: "AUTO.LAND"}
    """NAV_DLL_ACT: 0 off, 1 Hold, 2 Return, 3 Land; 5 Terminate and 6 Disarm cut the
    motors (commander_params.c); other values do nothing."""

    def _sw_patch_and_type(self) -> int:
        patch = {"1.14": 3, "1.15": 4, "1.16": 2}[self.firmware]
        return (patch << 8) | 255  # FIRMWARE_VERSION_TYPE_OFFICIAL

    def _own_params(self) -> tuple[ParamSpec, ...]:
        return (
            ParamSpec(name="COM_OF_LOSS_T", default=1.0,
                      doc="offboard setpoint-loss timeout, s"),
            ParamSpec(name="COM_OBL_RC_ACT", default=0.0, mav_type=ParamType.INT32,
                      doc="offboard-loss action: 0 Position, 1 Altitude, 2 Manual, 3 Return,"
                          " 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
            ParamSpec(name="COM_DL_LOSS_T", default=10.0, mav_type=ParamType.INT32,
                      doc="GCS heartbeat-loss timeout, s (metadata minimum 5, not enforced)"),
            ParamSpec(name="NAV_DLL_ACT", default=0.0, mav_type=ParamType.INT32,
                      doc="GCS link-loss action: 0 off, 1 Hold, 2 Return, 3 Land, "
                          "5 Terminate, 6 Disarm"),
        )

    def store_param(self, spec: ParamSpec, value: float) -> float | None:
        if not math.isfinite(value):
            return None
        if spec.mav_type is ParamType.INT32:  # the wire carries the int32 bytewise
            return float(max(-2**31, min(2**31 - 1, math.trunc(value))))
        return float(value)

    def mode_from_do_set_mode(self, p1: float, p2: float, p3: float) -> WireMode | None:
        """Commander's VEHICLE_CMD_DO_SET_MODE (params read as ``uint8_t``): with
        MAV_MODE_FLAG_CUSTOM_MODE_ENABLED the main / sub mode (POSCTL whatever its sub
        mode; AUTO without a sub mode is AUTO.MISSION, flown here as Hold: no missions are
        simulated); without it the base-mode flags (AUTO -> mission, here Hold; manual
        input + guided -> POSCTL, + stabilize -> STABILIZED, alone -> MANUAL)."""
        base, main, sub = (_c_uint8(p) for p in (p1, p2, p3))
        if not base & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            if base & MAV_MODE_FLAG_AUTO_ENABLED:
                return self.mode_by_name(self.hold_mode)
            if not base & MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
                return None
            if base & MAV_MODE_FLAG_GUIDED_ENABLED:
                return self.mode_by_name("POSCTL")
            if base & MAV_MODE_FLAG_STABILIZE_ENABLED:
                return self.mode_by_name("STABILIZED")
            return self.mode_by_name("MANUAL")
        if main == 3:
            sub = 0  # POSCTL (POSITION_SLOW is not simulated)
        elif main == 4 and sub in (0, 4):
            sub = 3  # AUTO.MISSION: no missions here, Hold (AUTO.LOITER)
        elif main != 4:
            sub = 0
        return self.mode_from_custom(_px4_custom(main, sub))

    def unknown_mode_result(self, p1: float, p2: float, p3: float) -> MavResult:
        """Commander: an AUTO sub mode it has no case for is TEMPORARILY_REJECTED
        ("Unsupported auto mode"); any other unknown main mode or base mode leaves the
        state unchanged and is ACCEPTED (``main_ret`` stays TRANSITION_NOT_CHANGED)."""
        base, main, sub = (_c_uint8(p) for p in (p1, p2, p3))
        if base & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and main == 4 and \
                sub not in PX4_AUTO_SUB_MODES:
            return MavResult.TEMPORARILY_REJECTED
        return MavResult.ACCEPTED

    def offboard_available(self, ap: Autopilot, now_s: float) -> bool:
        """``offboardCheck.cpp``: the offboard signal is there while the last setpoint is
        younger than COM_OF_LOSS_T — one setpoint is enough (AUTOPILOT_FACTS)."""
        return now_s - ap.setpoint_time < ap.values["COM_OF_LOSS_T"]

    def mode_change_result(self, ap: Autopilot, mode: WireMode, now_s: float) -> MavResult:
        # commander: any mode change is accepted while disarmed (observed on 1.16.2:
        # OFFBOARD with no setpoints -> ACCEPTED); armed, a mode whose checks fail is
        # refused TEMPORARILY_REJECTED ("Switching to Offboard is currently not available")
        if mode.behaviour is Behaviour.OFFBOARD and ap.armed and \
                not self.offboard_available(ap, now_s):
            ap.say("Switching to Offboard is currently not available", Severity.CRITICAL)
            return MavResult.TEMPORARILY_REJECTED
        return MavResult.ACCEPTED

    def on_enter(self, ap: Autopilot, mode: WireMode) -> None:
        # setpoints received before the switch are not flown (observed on 1.16.2)
        ap.setpoint_flown = None

    def command_handlers(self, ap: Autopilot) -> dict[int, Callable[[Command, float],
                                                                      MavResult | None]]:
        handlers = super().command_handlers(ap)
        handlers[Cmd.NAV_LAND] = lambda c, t: ap.set_mode(
            self.mode_by_name("AUTO.LAND"), t)
        # NAV_LOITER_UNLIM has no commander/navigator handler: UNSUPPORTED (1.16.2 SITL)
        return handlers

    def arm_disarm(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult | None:
        """Commander's ARM_DISARM: param1 not 0/1 -> no ACK ("Unsupported ARM_DISARM
        param", 1.16.2 SITL); refusals TEMPORARILY_REJECTED; external commands always run
        the arming checks (``arm(..., cmd.from_external || !forced)``), the force value
        21196 only bypasses the landed check of a disarm. Both params are rounded as
        commander does (``static_cast<int8_t>(lroundf(cmd.param1))``: 0.6 arms)."""
        p1, p2 = cmd.params[0], cmd.params[1]
        action = _px4_lroundf_int8(p1)
        if action not in (0, 1):
            ap.say("Unsupported ARM_DISARM param", Severity.WARNING)
            return None
        forced = math.isfinite(p2) and _lroundf(p2) == FORCE_ARM_DISARM_MAGIC
        if action == 1:
            if ap.armed:
                return MavResult.ACCEPTED
            if not ap.armable(now_s):
                ap.say("Arming denied: Resolve system health failures first",
                       Severity.CRITICAL)
                return MavResult.TEMPORARILY_REJECTED
            ap.arm()
            return MavResult.ACCEPTED
        if not ap.armed:
            return MavResult.ACCEPTED
        if ap.airborne and not forced:
            ap.say("Disarming denied: not landed", Severity.CRITICAL)
            return MavResult.TEMPORARILY_REJECTED
        ap.disarm()
        return MavResult.ACCEPTED

    def armable(self, ap: Autopilot, now_s: float) -> bool:
        """The current mode must be able to run: OFFBOARD needs the offboard signal
        (``offboardCheck.cpp`` reports into the arming checks)."""
        if ap.mode.behaviour is Behaviour.OFFBOARD:
            return self.offboard_available(ap, now_s)
        return True

    def takeoff(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult:
        """Commander's NAV_TAKEOFF is a switch to AUTO.TAKEOFF (accepted while disarmed:
        the climb starts on arming); param7 is the altitude AMSL, NaN = default."""
        alt = cmd.params[6]
        if math.isfinite(alt) and not abs(alt) <= MAX_ALTITUDE_M:
            return MavResult.DENIED
        result = ap.set_mode(self.mode_by_name(self.takeoff_mode), now_s)
        if result is MavResult.ACCEPTED and math.isfinite(alt):
            ap.takeoff_alt_amsl_m = alt
            if ap.airborne and not ap.takeoff_done:  # the climb runs: to this altitude
                ap.hold_alt = max(alt - ap.config.home_alt_m, ap.state.u_m + 1.0)
        return result

    def takeoff_altitude_m(self, ap: Autopilot) -> float:
        return max(ap.values[self.p_takeoff_alt], PX4_FW_TAKEOFF_MIN_ALT_M)

    def after_takeoff(self, ap: Autopilot, s: TrackState) -> None:
        # navigator: a finished takeoff switches to Hold (AUTO.LOITER) centred here
        ap.enter(self.mode_by_name(self.hold_mode), s)

    def change_speed(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult:
        """Navigator's DO_CHANGE_SPEED: always ACCEPTED; param2 > 0 sets the runtime
        cruising speed of the AUTO modes (no parameter is written), otherwise resets it.
        OFFBOARD ignores it (1.16.2 SITL: 18 m/s asked, 11.7 flown)."""
        speed = cmd.params[1]
        ap.speed_override_m_s = speed if math.isfinite(speed) and speed > 0 else None
        return MavResult.ACCEPTED

    def auto_speed_m_s(self, ap: Autopilot) -> float:
        if ap.speed_override_m_s is not None:
            return ap.speed_override_m_s
        return ap.cruise_m_s

    def reposition(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult:
        """Commander's DO_REPOSITION: only with param2 bit 0 (MAV_DO_REPOSITION_FLAGS_
        CHANGE_MODE), else UNSUPPORTED; then a switch to Hold at the point. Navigator
        ignores the frame (z is AMSL) and takes param1 > 0 as the ground speed."""
        flags = cmd.params[1]
        if not (math.isfinite(flags) and int(flags) & DO_REPOSITION_FLAGS_CHANGE_MODE):
            return MavResult.UNSUPPORTED
        s = ap.state
        target = cmd.target_enu_m
        e, n = s.e_m, s.n_m
        if target is not None and math.isfinite(target[0]) and math.isfinite(target[1]):
            if not (abs(target[0]) <= MAX_POSITION_M and abs(target[1]) <= MAX_POSITION_M):
                return MavResult.DENIED
            e, n = target[0], target[1]
        z = cmd.params[6]
        u = z - ap.config.home_alt_m if math.isfinite(z) and abs(z) <= MAX_ALTITUDE_M \
            else s.u_m
        result = ap.set_mode(self.mode_by_name(self.hold_mode), now_s)
        if result is MavResult.ACCEPTED:
            ap.centre = (e, n)
            ap.hold_alt = u
            p1 = cmd.params[0]
            ap.reposition_speed_m_s = p1 if math.isfinite(p1) and p1 > 0 else None
        return result

    def setpoint(self, ap: Autopilot, sp: Setpoint, now_s: float) -> bool:
        if sp.position_enu_m is None and sp.velocity_enu_m_s is None:
            return False  # nothing PX4 FW offboard uses: no offboard signal either
        ap.setpoint_time = now_s
        b = ap.mode.behaviour
        if b is Behaviour.OFFBOARD:
            ap.setpoint_flown = sp
        elif ap.offboard_fallback and ap.airborne:
            # the failsafe clears itself when setpoints return: back to OFFBOARD
            ap.say("Failsafe cleared, back to Offboard")
            ap.offboard_fallback = False
            ap.enter(self.mode_by_name("OFFBOARD"), ap.state)
            ap.setpoint_flown = sp
        return True

    def heartbeat_counts(self, ap: Autopilot, *, sysid: int, compid: int, mav_type: int,
                         autopilot: int) -> bool:
        """``mavlink_receiver.cpp``: GCS heartbeats (MAV_TYPE_GCS) — or heartbeats of the
        vehicle's own system — feed the data-link-loss check."""
        return mav_type == MAV_TYPE_GCS or sysid == ap.config.sysid

    def failsafes(self, ap: Autopilot, now_s: float, s: TrackState) -> None:
        if ap.mode.behaviour is Behaviour.OFFBOARD and ap.airborne and \
                not ap.offboard_fallback and not self.offboard_available(ap, now_s):
            act = int(ap.values["COM_OBL_RC_ACT"])
            ap.say("Failsafe activated: offboard signal lost", Severity.CRITICAL)
            ap.offboard_fallback = True
            self._act(ap, s, self.OFFBOARD_LOSS_ACTIONS.get(act), cut=act in (6, 7))
            return
        if ap.gcs_time is None or ap.link_failsafe or not ap.airborne:
            return
        act = int(ap.values["NAV_DLL_ACT"])
        if act not in (1, 2, 3, 5, 6) or now_s - ap.gcs_time <= ap.values["COM_DL_LOSS_T"]:
            return
        if ap.mode.behaviour in (Behaviour.RTL, Behaviour.LAND):
            return
        ap.link_failsafe = True
        ap.say("Connection to ground station lost", Severity.CRITICAL)  # commander.cpp
        self._act(ap, s, self.DATALINK_LOSS_ACTIONS.get(act), cut=act in (5, 6))

    def _act(self, ap: Autopilot, s: TrackState, mode_name: str | None, *, cut: bool) -> None:
        if cut:  # Terminate / Disarm: motors off, the plane glides down
            ap.cut_motors()
        elif mode_name is not None:
            ap.enter(self.mode_by_name(mode_name), s)

    def companion_control(self, ap: Autopilot, now_s: float, dt: float,
                          s: TrackState) -> tuple[float, float, float]:
        """OFFBOARD as ``FixedwingPositionControl`` flies it, always at trim airspeed
        (FW_AIRSPD_TRIM; the setpoint's speed and DO_CHANGE_SPEED are not flown):

        - position + velocity (horizontal velocity non-zero): a path through the point
          tangent to the velocity (``control_auto_path``): course
          ``chi^c = chi_p - atan(e_ct / L)``, e_ct the signed cross-track error left of the
          path, L = 2 R_t;
        - position only: straight at the point, then a tight circle of radius
          R_t = 1.2 v / chi_rate_max around it;
        - velocity only: 1.15/1.16 fly nothing (no position -> no
          ``flag_control_position_enabled`` -> the position controller publishes
          nothing; upstream issue #26312): the last attitude holds, modelled as the last
          turn rate, flight-path angle and speed; 1.14 flew the velocity's course and
          climb rate (TECS height-rate setpoint) at trim airspeed.
        """
        af = ap.airframe
        trim = ap.cruise_m_s
        sp = ap.setpoint_flown
        if sp is None:
            return ap.frozen_attitude(s)
        r_tight = TIGHT_CIRCLE_FACTOR * trim / af.chi_rate_max_rad_s
        pos, vel = sp.position_enu_m, sp.velocity_enu_m_s
        if pos is None:
            if self.firmware == "1.14" and vel is not None and math.hypot(vel[0], vel[1]) > 0.1:
                climb = max(-1.0, min(1.0, vel[2] / max(trim, 1e-3)))
                return trim, math.asin(climb), math.atan2(vel[1], vel[0])
            return ap.frozen_attitude(s)
        gamma = gamma_for_altitude(s.u_m, pos[2], s.v_m_s, af.gamma_max_rad)
        if vel is not None and math.hypot(vel[0], vel[1]) > 0.1:
            chi_p = math.atan2(vel[1], vel[0])
            de, dn = s.e_m - pos[0], s.n_m - pos[1]
            e_ct = -math.sin(chi_p) * de + math.cos(chi_p) * dn  # left of the path > 0
            return trim, gamma, chi_p - math.atan(e_ct / (2.0 * r_tight))
        if math.hypot(pos[0] - s.e_m, pos[1] - s.n_m) > 2.0 * r_tight:
            return trim, gamma, math.atan2(pos[1] - s.n_m, pos[0] - s.e_m)
        return trim, gamma, loiter_course(s.e_m, s.n_m, (pos[0], pos[1]), r_tight,
                                          lead_rad=trim / r_tight / af.c3_per_s)


ARDUPLANE_GUIDED_HEADING_P = math.radians(50.0)
"""ArduPlane ``GUIDED_P`` default 5000 centidegrees of bank per radian of heading error
(``g2.guidedHeading``), as rad/rad: bank^c = P * err, clipped to +-atan(a_lat / g) and
ROLL_LIMIT_DEG; the turn rate is g tan(bank) / v. With p3 = 10 m/s^2 this gives the 90 deg
turn in about 8 s with slow settling that 4.7 SITL shows (AUTOPILOT_FACTS)."""
ARDUPLANE_ROLL_LIMIT_DEG = 45.0
"""ROLL_LIMIT_DEG default (``Parameters.cpp``; the ``paper`` preset boots with 70)."""


def arduplane_roll_limit_rad(ap: Autopilot) -> float:
    """ROLL_LIMIT_DEG in radians, kept within [1, 89] degrees (tan stays finite)."""
    return math.radians(min(max(ap.values.get("ROLL_LIMIT_DEG", ARDUPLANE_ROLL_LIMIT_DEG),
                                1.0), 89.0))


ARDUPLANE_FORCED_RPY_S = 3.0
"""A SET_ATTITUDE_TARGET roll / pitch holds this long after the last one
(``ModeGuided::update``: ``millis() - last_forced_rpy_ms < 3000``)."""
ARDUPLANE_FS_ACTION_GLIDE = {2, 3}
"""FS_LONG_ACTN 2 Glide and 3 Deploy Parachute: the motor stops (modelled as a glide)."""


class ArduPlane(Personality):
    """ArduPlane 4.6 / 4.7: GUIDED with DO_REPOSITION and the GUIDED_CHANGE_* slews,
    SET_POSITION_TARGET_* altitude only, the GCS heartbeat failsafe."""

    key = "ardupilot-plane"
    autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA
    firmwares = ("4.6", "4.7")
    default_firmware = "4.7"
    modes: tuple[WireMode, ...] = (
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
    land_mode: str | None = None
    guided_mode = "GUIDED"
    p_speed_min = "AIRSPEED_MIN"
    p_speed_max = "AIRSPEED_MAX"
    p_cruise = "AIRSPEED_CRUISE"
    p_loiter_radius = "WP_LOITER_RAD"
    p_takeoff_alt = "TKOFF_ALT"
    p_rtl_alt = "RTL_ALTITUDE"
    loiter_radius_default_m = 60.0  # WP_LOITER_RAD default (Parameters.cpp)
    takeoff_alt_default_m = 50.0  # TKOFF_ALT default (observed: climbs to 50 m)
    rtl_alt_default_m = 100.0  # RTL_ALTITUDE default

    # --- wire behaviour (read by link.py) ---
    # ArduPilot 4.6 / master: libraries/GCS_MAVLink/GCS_Common.cpp, ArduPlane/GCS_MAVLink_Plane.cpp
    acks_set_mode_message = False  # 4.6+: SET_MODE changes the mode, no COMMAND_ACK
    handles_request_data_stream = True
    stream_groups = {  # GCS_MAVLink_Plane.cpp STREAM_*_msgs, the messages simulated here
        1: (MSG_RAW_IMU,),  # RAW_SENSORS
        2: (MSG_SYS_STATUS, MSG_GPS_RAW_INT),  # EXTENDED_STATUS
        6: (MSG_GLOBAL_POSITION_INT, MSG_LOCAL_POSITION_NED),  # POSITION
        10: (MSG_ATTITUDE,),  # EXTRA1
        11: (MSG_VFR_HUD,),  # EXTRA2
        12: (MSG_SYSTEM_TIME, MSG_BATTERY_STATUS, MSG_EKF_STATUS_REPORT),  # EXTRA3
    }
    _sr_defaults_hz = dict.fromkeys((MSG_RAW_IMU, MSG_SYS_STATUS, MSG_GPS_RAW_INT,
                                     MSG_GLOBAL_POSITION_INT, MSG_LOCAL_POSITION_NED,
                                     MSG_ATTITUDE, MSG_VFR_HUD, MSG_SYSTEM_TIME,
                                     MSG_BATTERY_STATUS, MSG_EKF_STATUS_REPORT), 1.0)
    stream_rates_hz = {"onboard": _sr_defaults_hz, "gcs": _sr_defaults_hz}
    """SRx_* defaults: every group above at 1 Hz on ArduPlane (observed on SITL 5760)."""
    streamable = frozenset({
        MSG_HEARTBEAT, MSG_SYS_STATUS, MSG_SYSTEM_TIME, MSG_GPS_RAW_INT, MSG_RAW_IMU,
        MSG_ATTITUDE, MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED,
        MSG_GLOBAL_POSITION_INT, MSG_VFR_HUD, MSG_BATTERY_STATUS, MSG_AUTOPILOT_VERSION,
        MSG_EKF_STATUS_REPORT, MSG_HOME_POSITION, MSG_EXTENDED_SYS_STATE,
    })  # ap_message ids; ArduPilot has no ALTITUDE / ODOMETRY sender
    unknown_message_interval_result = MavResult.DENIED  # "No ap_message for mavlink id"
    unknown_request_message_result = MavResult.FAILED  # handle_command_request_message
    capabilities = (CAP_MISSION_FLOAT | CAP_COMMAND_INT | CAP_MISSION_INT
                    | CAP_SET_POSITION_TARGET_GLOBAL_INT | CAP_SET_ATTITUDE_TARGET
                    | CAP_PARAM_ENCODE_C_CAST | CAP_MAVLINK2 | CAP_FTP | CAP_MISSION_FENCE
                    | CAP_MISSION_RALLY)  # GCS_MAVLINK_Plane::capabilities + common bits
    int32_params_bytewise = False  # C-cast: the value as a float
    param_set_reply_index = 0xFFFF  # send_parameter_value(): param_index -1 (uint16 on the wire)
    params_need_exact_sysid = False
    setpoint_local_frames = frozenset({Frame.LOCAL_OFFSET_NED})
    setpoint_global_frames = frozenset({
        Frame.GLOBAL, Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL_INT,
        Frame.GLOBAL_RELATIVE_ALT_INT, Frame.GLOBAL_TERRAIN_ALT, Frame.GLOBAL_TERRAIN_ALT_INT})

    def message_interval_refusal(self, params: tuple[float, ...]) -> MavResult | None:
        # 4.6+: param3 (response target) must be 0; NaN is not 0
        return None if params[2] == 0.0 else MavResult.DENIED

    def interval_request_s(self, interval_us: float, default_s: float) -> float:
        if interval_us == 0:
            return default_s  # "reset to default rate": the SRx rate of its group
        if interval_us == -1:
            return 0.0  # stop sending
        if interval_us < 1000:
            return 1e-3  # other negatives and < 1 ms: as fast as possible
        return min(interval_us, 60e6) * 1e-6

    def heartbeat_base_mode(self, mode: WireMode, armed: bool) -> int:
        # GCS_MAVLINK_Plane::base_mode: no AUTO flag in any mode; stick mixing everywhere
        flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if mode.behaviour is Behaviour.CRUISE and mode.name != "MANUAL":
            flags |= MAV_MODE_FLAG_STABILIZE_ENABLED
        elif mode.name != "MANUAL":
            flags |= MAV_MODE_FLAG_STABILIZE_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED
        return flags | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)

    def heartbeat_system_status(self, armed: bool, airborne: bool, failsafe: bool) -> int:
        # Plane::vehicle_system_status: failsafe CRITICAL, flying ACTIVE, else STANDBY
        if failsafe:
            return MAV_STATE_CRITICAL
        return MAV_STATE_ACTIVE if airborne else MAV_STATE_STANDBY

    def _sw_patch_and_type(self) -> int:
        return 0  # 4.x.0, FIRMWARE_VERSION_TYPE_DEV

    @property
    def gcs_sysid_param(self) -> str:
        """SYSID_MYGCS, renamed MAV_GCS_SYSID in 4.7 (AUTOPILOT_FACTS)."""
        return "MAV_GCS_SYSID" if self.firmware == "4.7" else "SYSID_MYGCS"

    def _speed_limit_type(self) -> ParamType:
        return ParamType.INT16  # AP_Int16 airspeed_min / airspeed_max

    def _flight_params(
        self, airframe: AirframeParams, cruise_m_s: float
    ) -> tuple[ParamSpec, ...]:
        return super()._flight_params(airframe, cruise_m_s) + (
            ParamSpec(name="TECS_CLMB_MAX",
                      default=round(cruise_m_s * math.sin(airframe.gamma_max_rad), 2),
                      doc="largest climb (and sink) rate of TECS, m/s; default the climb at "
                          "cruise speed and gamma_max (the SITL plane: ~4.8, observed)"),
        )

    def climb_max_m_s(self, ap: Autopilot) -> float:
        # TECS limits the climb rate whatever the speed: 4.7 SITL climbed ~4.8 m/s
        return _clamp(ap.values["TECS_CLMB_MAX"], 0.1, 1.0e4)

    def _loiter_radius_type(self) -> ParamType:
        return ParamType.INT16  # AP_Int16 loiter_radius / takeoff altitude

    def _own_params(self) -> tuple[ParamSpec, ...]:
        return (
            ParamSpec(name="FS_GCS_ENABL", default=0.0, mav_type=ParamType.INT8,
                      doc="GCS failsafe: 0 off (default), 1 heartbeat, 2 heartbeat and "
                          "REMRSSI, 3 heartbeat also in AUTO"),
            ParamSpec(name="FS_LONG_TIMEOUT", default=5.0,
                      doc="GCS heartbeat-loss timeout, s"),
            ParamSpec(name="FS_LONG_ACTN", default=0.0, mav_type=ParamType.INT8,
                      doc="long failsafe action: 0 Continue, 1 RTL, 2 Glide, 3 Parachute, "
                          "4 Auto, 5 AUTOLAND (see ArduPlane.failsafes)"),
            ParamSpec(name=self.gcs_sysid_param, default=255.0, mav_type=ParamType.INT16,
                      doc="system id of the GCS whose heartbeats count"),
            ParamSpec(name="MIN_GROUNDSPEED", default=0.0,
                      doc="minimum ground speed of the autonomous modes, m/s "
                          "(DO_CHANGE_SPEED type 1 sets it)"),
            ParamSpec(name="ROLL_LIMIT_DEG", default=ARDUPLANE_ROLL_LIMIT_DEG,
                      doc="largest bank angle, degrees (LIM_ROLL_CD in centidegrees before "
                          "4.5); GUIDED's heading loop banks at most this much"),
        )

    def store_param(self, spec: ParamSpec, value: float) -> float | None:
        if not math.isfinite(value):
            return None
        return _c_cast(float(value), spec.mav_type)

    def mode_from_do_set_mode(self, p1: float, p2: float, p3: float) -> WireMode | None:
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return None
        if not int(p1) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        return self.mode_from_custom(int(p2))

    def unknown_mode_result(self, p1: float, p2: float, p3: float) -> MavResult:
        """``GCS_MAVLINK::_set_mode_common``: a custom mode the vehicle does not have is
        FAILED (4.7 SITL: "No such mode"); without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED the
        command is DENIED (no mapping from MAVLink base modes)."""
        if math.isfinite(p1) and int(p1) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MavResult.FAILED
        return MavResult.DENIED

    def command_handlers(self, ap: Autopilot) -> dict[int, Callable[[Command, float],
                                                                      MavResult | None]]:
        handlers = super().command_handlers(ap)

        def mode_or_failed(name: str) -> Callable[[Command, float], MavResult]:
            # GCS_MAVLink_Plane.cpp: ``if (!plane.set_mode(...)) return MAV_RESULT_FAILED``
            def handle(c: Command, t: float) -> MavResult:
                r = ap.set_mode(self.mode_by_name(name), t)
                return MavResult.ACCEPTED if r is MavResult.ACCEPTED else MavResult.FAILED
            return handle

        handlers[Cmd.NAV_LOITER_UNLIM] = mode_or_failed(self.hold_mode)
        handlers[Cmd.NAV_RETURN_TO_LAUNCH] = mode_or_failed(self.rtl_mode)
        handlers[Cmd.GUIDED_CHANGE_SPEED] = lambda c, t: self.guided_speed(ap, c)
        handlers[Cmd.GUIDED_CHANGE_ALTITUDE] = lambda c, t: self.guided_altitude(ap, c)
        handlers[Cmd.GUIDED_CHANGE_HEADING] = lambda c, t: self.guided_heading(ap, c)
        return handlers

    def arm_disarm(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult | None:
        """``GCS_Common.cpp`` handle_command_component_arm_disarm: param1 1 arms, 0
        disarms, anything else UNSUPPORTED (4.7 SITL); 2989 or 21196 in param2 skips the
        arming checks, 21196 allows a disarm in flight; refusals FAILED (4.7 SITL:
        disarm in the air -> FAILED)."""
        p1, p2 = cmd.params[0], cmd.params[1]
        if p1 == 1.0:
            if ap.armed:
                return MavResult.ACCEPTED
            forced = p2 in (FORCE_ARM_DISARM_MAGIC, ARDUPILOT_FORCE_ARM_MAGIC_OLD)
            if not ap.armable(now_s) and not forced:
                ap.say("PreArm: Need Position Estimate", Severity.CRITICAL)
                return MavResult.FAILED
            ap.arm()
            return MavResult.ACCEPTED
        if p1 == 0.0:
            if not ap.armed:
                return MavResult.ACCEPTED
            if ap.airborne and p2 != FORCE_ARM_DISARM_MAGIC:
                ap.say("Disarm: not landed", Severity.WARNING)
                return MavResult.FAILED
            ap.disarm()
            return MavResult.ACCEPTED
        return MavResult.UNSUPPORTED

    def takeoff(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult:
        """``handle_command_MAV_CMD_NAV_TAKEOFF`` is for quadplanes: a COMMAND_INT not in
        LOCAL_OFFSET_NED is DENIED, otherwise a plain plane answers FAILED. A plane
        takes off in TAKEOFF mode (DO_SET_MODE TAKEOFF, then arm: AUTOPILOT_FACTS)."""
        if cmd.via_int and cmd.frame != Frame.LOCAL_OFFSET_NED:
            return MavResult.DENIED
        return MavResult.FAILED

    def change_speed(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult:
        """``handle_command_DO_CHANGE_SPEED``: FAILED unless in GUIDED (or AUTO, not
        simulated); then ``Plane::do_change_speed``: type 0 airspeed within
        AIRSPEED_MIN..MAX (-2: back to AIRSPEED_CRUISE) as a GUIDED target (the parameter
        is not written; a mode change forgets it), type 1 sets MIN_GROUNDSPEED, and any
        type with 0 < param3 <= 100 (throttle %, not modelled) is accepted; else FAILED."""
        if ap.mode.behaviour is not Behaviour.GUIDED:
            return MavResult.FAILED
        p1, speed, throttle = cmd.params[0], cmd.params[1], cmd.params[2]
        kind = int(p1) if math.isfinite(p1) else -1
        g = ap.guided
        if kind == SPEED_TYPE_AIRSPEED:
            if speed == -2.0:
                g.speed_target = g.speed_now = None
                return MavResult.ACCEPTED
            if math.isfinite(speed) and \
                    ap.values[self.p_speed_min] <= speed <= ap.values[self.p_speed_max]:
                g.speed_target = speed
                g.speed_accel = 0.0
                g.speed_now = ap.last_command[0]
                return MavResult.ACCEPTED
        elif kind == SPEED_TYPE_GROUNDSPEED and math.isfinite(speed):
            ap.values["MIN_GROUNDSPEED"] = speed
            return MavResult.ACCEPTED
        if math.isfinite(throttle) and 0.0 < throttle <= 100.0:
            return MavResult.ACCEPTED
        return MavResult.FAILED

    def auto_speed_m_s(self, ap: Autopilot) -> float:
        # MIN_GROUNDSPEED raises the airspeed demand when the ground speed is lower (no
        # wind here: ground speed = airspeed)
        return max(ap.cruise_m_s, ap.values["MIN_GROUNDSPEED"])

    def reposition(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult:
        """``handle_command_int_do_reposition`` (COMMAND_INT only: the COMMAND_LONG form is
        UNSUPPORTED, 4.7 SITL): DENIED for a bad location or one ``Location::sanitize``
        would change (lat = lon = 0, relative altitude 0); in GUIDED or with param2 bit 0,
        GUIDED at the point (the heading override cleared), param3 > 0 the loiter radius,
        param4 != 0 counter-clockwise; else FAILED."""
        if not cmd.via_int:
            return MavResult.UNSUPPORTED
        target = cmd.target_enu_m
        if target is None or not all(abs(c) <= MAX_POSITION_M for c in target
                                     if not math.isnan(c)):
            return MavResult.DENIED
        # Location::sanitize changed something -> DENIED: lat = lon = 0 ("the current
        # point") and a relative altitude of 0 ("the current altitude") are refused
        if cmd.params[4] == 0.0 and cmd.params[5] == 0.0:
            return MavResult.DENIED
        if cmd.params[6] == 0.0 and cmd.frame in (Frame.GLOBAL_RELATIVE_ALT,
                                                  Frame.GLOBAL_RELATIVE_ALT_INT):
            return MavResult.DENIED
        flags = cmd.params[1]
        change_mode = math.isfinite(flags) and int(flags) & DO_REPOSITION_FLAGS_CHANGE_MODE
        if ap.mode.behaviour is not Behaviour.GUIDED and not change_mode:
            return MavResult.FAILED
        s = ap.state
        if ap.mode.behaviour is not Behaviour.GUIDED:
            ap.enter(self.mode_by_name(self.guided_mode), s)
        ap.guided.chi_target = None
        ap.centre = (target[0] if math.isfinite(target[0]) else s.e_m,
                     target[1] if math.isfinite(target[1]) else s.n_m)
        ap.hold_alt = target[2] if math.isfinite(target[2]) else s.u_m
        p3, p4 = cmd.params[2], cmd.params[3]
        ap.loiter_ccw = not (math.isnan(p4) or p4 == 0.0)
        if math.isfinite(p3) and p3 > 0:
            ap.loiter_radius_override_m = p3
        return MavResult.ACCEPTED

    # -- GUIDED_CHANGE_* (handle_command_int_guided_slew_commands) -----------

    def guided_speed(self, ap: Autopilot, cmd: Command) -> MavResult:
        """Only in GUIDED (else FAILED); only SPEED_TYPE_AIRSPEED (else DENIED); outside
        AIRSPEED_MIN..MAX FAILED (``handle_change_airspeed``; 4.7 SITL: 99 -> FAILED)."""
        if ap.mode.behaviour is not Behaviour.GUIDED:
            return MavResult.FAILED
        p1, p2, p3 = cmd.params[0], cmd.params[1], cmd.params[2]
        if not (math.isfinite(p1) and int(p1) == SPEED_TYPE_AIRSPEED):
            return MavResult.DENIED
        if not (math.isfinite(p2) and
                ap.values[self.p_speed_min] <= p2 <= ap.values[self.p_speed_max]):
            return MavResult.FAILED
        g = ap.guided
        g.speed_target = p2
        # param3 = acceleration, 0 (or NaN: unused) takes effect at once
        g.speed_accel = abs(p3) if math.isfinite(p3) else 0.0
        if g.speed_now is None:
            g.speed_now = ap.last_command[0]
        return MavResult.ACCEPTED

    def guided_heading(self, ap: Autopilot, cmd: Command) -> MavResult:
        """Only in GUIDED (else FAILED); param2 outside [0, 360) DENIED (checked first; NaN
        passes that check); param1 0 course, 1 heading, 2 clears the override (ACCEPTED),
        other types DENIED; param3 lateral acceleration limit, at least 0.05 m/s^2."""
        if ap.mode.behaviour is not Behaviour.GUIDED:
            return MavResult.FAILED
        p1, p2, p3 = cmd.params[0], cmd.params[1], cmd.params[2]
        if p2 < 0.0 or p2 >= 360.0:
            return MavResult.DENIED
        kind = int(p1) if math.isfinite(p1) else -1
        g = ap.guided
        if kind == HEADING_TYPE_DEFAULT:
            g.chi_target = None  # back to the guided point (it was kept)
            return MavResult.ACCEPTED
        if kind not in (HEADING_TYPE_COURSE_OVER_GROUND, HEADING_TYPE_HEADING) or \
                not math.isfinite(p2):
            return MavResult.DENIED
        g.chi_target = heading_deg_to_chi(p2)
        g.chi_accel_m_s2 = max(p3, 0.05) if math.isfinite(p3) else 0.05
        return MavResult.ACCEPTED

    def guided_altitude(self, ap: Autopilot, cmd: Command) -> MavResult:
        """Only in GUIDED (else FAILED); z = -1 or 0 DENIED; the frame must be global
        (relative, terrain — flat earth: above home — or AMSL), else DENIED; param3 the
        climb rate, 0 the maximum (see :data:`ARDUPLANE_ALT_RATE_QUIRK`)."""
        if ap.mode.behaviour is not Behaviour.GUIDED:
            return MavResult.FAILED
        z = cmd.params[6]
        if not abs(z) <= MAX_ALTITUDE_M or z in (-1.0, 0.0):
            return MavResult.DENIED
        frame = Frame.GLOBAL_RELATIVE_ALT if cmd.frame is None else cmd.frame
        if frame in (Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL_RELATIVE_ALT_INT,
                     Frame.GLOBAL_TERRAIN_ALT, Frame.GLOBAL_TERRAIN_ALT_INT):
            target = z
        elif frame in (Frame.GLOBAL, Frame.GLOBAL_INT):
            target = z - ap.config.home_alt_m
        else:
            return MavResult.DENIED
        p3 = cmd.params[2]
        g = ap.guided
        g.alt_target = target
        g.alt_rate = abs(p3) if math.isfinite(p3) else 0.0
        if g.alt_now is None:
            g.alt_now = ap.state.u_m
        return MavResult.ACCEPTED

    # -- inputs ---------------------------------------------------------------

    def setpoint(self, ap: Autopilot, sp: Setpoint, now_s: float) -> bool:
        """``GCS_MAVLink_Plane.cpp``: only in GUIDED; horizontal position, velocity and
        acceleration are ignored. LOCAL_NED message: only frame LOCAL_OFFSET_NED, which
        adds -z to the guided altitude (whatever the mask). GLOBAL_INT: its altitude
        becomes the guided altitude when the mask does not ignore z (4.7); 4.5 / 4.6 apply
        it when the mask has any bit but Z_IGNORE set (often alt = 0: a dive to home)."""
        z = sp.z_field_m
        if ap.mode.behaviour is not Behaviour.GUIDED or z is None:
            return True  # taken and ignored, as ArduPlane does
        if not sp.is_global:
            if sp.frame == Frame.LOCAL_OFFSET_NED and sp.z_up_m is not None:
                ap.hold_alt += sp.z_up_m  # the offset itself, never the offset position
                ap.say(f"Change alt to {ap.hold_alt:.1f}")
            return True
        mask = sp.type_mask if sp.type_mask is not None else 0
        if self.firmware == "4.6":
            apply = (mask & ~POSITION_TARGET_TYPEMASK_Z_IGNORE & 0xFFFF) != 0
        else:
            apply = not mask & POSITION_TARGET_TYPEMASK_Z_IGNORE
        if apply:
            ap.hold_alt = z
        return True

    def attitude_target(self, ap: Autopilot, roll_rad: float, pitch_rad: float,
                        type_mask: int, now_s: float) -> None:
        """``handle_set_attitude_target``: only in GUIDED. With the mask inverted (bit set =
        field used), roll is forced when bit 7 (attitude) or bit 0 (roll rate) is set,
        pitch when bit 7 or bit 1; ``ModeGuided::update`` flies a forced roll (before any
        heading override) and pitch for 3 s after the last message, within ROLL_LIMIT_DEG
        and the pitch limits (here gamma_max; throttle is not modelled)."""
        if ap.mode.behaviour is not Behaviour.GUIDED:
            return
        used = (type_mask ^ 0xFF) & 0b10000111
        g = ap.guided
        if used & 0b10000001:
            lim = arduplane_roll_limit_rad(ap)
            g.forced_roll = (max(-lim, min(lim, roll_rad)), now_s)
        if used & 0b10000010:
            g.forced_pitch = (pitch_rad, now_s)

    def heartbeat_counts(self, ap: Autopilot, *, sysid: int, compid: int, mav_type: int,
                         autopilot: int) -> bool:
        """``GCS_Common.cpp`` handle_heartbeat: only the GCS system id (SYSID_MYGCS /
        MAV_GCS_SYSID, default 255) resets the GCS failsafe timer."""
        return sysid == int(ap.values[self.gcs_sysid_param])

    def failsafes(self, ap: Autopilot, now_s: float, s: TrackState) -> None:
        """``Plane::check_long_failsafe``: with FS_GCS_ENABL 1 or 2 (3 acts in AUTO only,
        not simulated), once a GCS heartbeat has been seen, silence over FS_LONG_TIMEOUT
        runs ``failsafe_long_on_event``:

        - GUIDED: 1 RTL, 2 Glide, 3 Parachute, 4 Auto, 5 AUTOLAND; 0 Continue (nothing);
        - MANUAL, FBW*, CRUISE, CIRCLE, LOITER, TAKEOFF (after the climb): 2 Glide,
          3 Parachute, 4 Auto, 5 AUTOLAND, anything else RTL;
        - RTL: nothing (4 / 5 would switch to AUTO / AUTOLAND).

        AUTO and AUTOLAND are not simulated: they become RTL (AUTOLAND falls back to
        RTL in the source when it cannot start); Glide and Parachute cut the motor.
        """
        if ap.gcs_time is None or ap.link_failsafe or not ap.airborne:
            return
        if ap.values["FS_GCS_ENABL"] not in (1.0, 2.0) or \
                now_s - ap.gcs_time <= ap.values["FS_LONG_TIMEOUT"]:
            return
        b = ap.mode.behaviour
        if b is Behaviour.TAKEOFF and not ap.takeoff_done:
            return  # "don't failsafe if in initial climb of TAKEOFF mode"
        ap.link_failsafe = True
        act = int(ap.values["FS_LONG_ACTN"])
        if b is Behaviour.RTL:
            return
        if act in ARDUPLANE_FS_ACTION_GLIDE:
            ap.cut_motors()
        elif b is not Behaviour.GUIDED or act in (1, 4, 5):
            ap.enter(self.mode_by_name(self.rtl_mode), s)
        ap.say(f"GCS Failsafe On: switched to {ap.mode.name}", Severity.WARNING)

    def companion_control(self, ap: Autopilot, now_s: float, dt: float,
                          s: TrackState) -> tuple[float, float, float]:
        """GUIDED: loiter around the guided point at its altitude, with the
        GUIDED_CHANGE_* overrides (speed slewed at param3 m/s^2, altitude slewed as
        :data:`ARDUPLANE_ALT_RATE_QUIRK`, heading by the bank-limited turn of
        :data:`ARDUPLANE_GUIDED_HEADING_P`). The overrides hold until a mode change."""
        af = ap.airframe
        speed, gamma, chi = ap.loiter(s, self.auto_speed_m_s(ap))
        g = ap.guided
        if g.speed_target is not None and g.speed_now is not None:
            step = g.speed_accel * dt if g.speed_accel > 0.0 else math.inf
            g.speed_now += max(-step, min(step, g.speed_target - g.speed_now))
            speed = g.speed_now
        if g.alt_target is not None and g.alt_now is not None:
            if g.alt_rate > 0.0:
                step = g.alt_rate * ARDUPLANE_ALT_RATE_QUIRK * dt
                g.alt_now += max(-step, min(step, g.alt_target - g.alt_now))
            else:  # 0: maximum rate (limited by gamma_max only)
                g.alt_now = g.alt_target
            gamma = ap.gamma_to(s, g.alt_now)
        if g.forced_pitch is not None and now_s - g.forced_pitch[1] < ARDUPLANE_FORCED_RPY_S:
            gamma = max(-af.gamma_max_rad, min(af.gamma_max_rad, g.forced_pitch[0]))
        if g.forced_roll is not None and now_s - g.forced_roll[1] < ARDUPLANE_FORCED_RPY_S:
            # roll right (> 0) turns clockwise: chi_dot = -g tan(roll) / v
            rate = -STANDARD_GRAVITY_M_S2 * math.tan(g.forced_roll[0]) / max(s.v_m_s, 1.0)
            chi = s.chi_rad + rate / af.c3_per_s
        elif g.chi_target is not None:
            bank_limit = min(math.atan(g.chi_accel_m_s2 / STANDARD_GRAVITY_M_S2),
                             arduplane_roll_limit_rad(ap))
            err = wrap_pi(g.chi_target - s.chi_rad)
            bank = max(-bank_limit, min(bank_limit, ARDUPLANE_GUIDED_HEADING_P * err))
            rate = STANDARD_GRAVITY_M_S2 * math.tan(bank) / max(s.v_m_s, 1.0)
            chi = s.chi_rad + rate / af.c3_per_s  # eq. (3): chi_dot = c3 (chi^c - chi)
        return speed, gamma, chi


# ---------------------------------------------------------------------------
# Multicopters: ArduCopter GUIDED and PX4 multicopter OFFBOARD over sim_vehicle.copter


Vec3 = tuple[float, float, float]
_ZERO3: Vec3 = (0.0, 0.0, 0.0)
COPTER_HOLD_SPEED_M_S = 5.0
"""Fastest horizontal speed of a position hold (a LOITER / Hold point far away), m/s."""
COPTER_LOOK_AHEAD_M_S = 1.0
"""ArduCopter with the yaw ignored turns the nose along the velocity above this speed
(WP_YAW_BEHAVIOR default 2, look ahead) and keeps it below, m/s."""


@dataclass
class CopterTarget:
    """What a multicopter's guided mode flies, in G (reset on every mode change)."""

    kind: str = "hold"
    """``hold`` (the mode's hold point), ``takeoff`` (climb to it), ``pos`` (fly to a
    position), ``vel`` (velocity + acceleration feed-forward), ``posvel`` (position +
    velocity + acceleration)."""
    pos: Vec3 | None = None
    """Position target (``pos`` / ``posvel``), m."""
    vel: Vec3 = _ZERO3
    """Velocity target, m/s."""
    acc: Vec3 = _ZERO3
    """Acceleration feed-forward, m/s^2."""
    yaw_rad: float | None = None
    """Yaw target (MAVLink yaw), ``None``: the autopilot's default."""
    time_s: float = -math.inf
    """When the last setpoint arrived (ArduCopter's GUID_TIMEOUT)."""


def _add(a: Vec3, b: Vec3, k: float = 1.0) -> Vec3:
    return (a[0] + k * b[0], a[1] + k * b[1], a[2] + k * b[2])


class _Multicopter(Personality):
    """What both multicopter personalities share: the mode behaviours flown as velocity
    commands of :mod:`sim_vehicle.copter` (hold a point with a position P loop, climb,
    return, land vertically), the copter parameters, hover on the spot."""

    multicopter = True
    vehicle_type = MAV_TYPE_QUADROTOR

    # -- parameters ---------------------------------------------------------

    def params(self, airframe: AirframeParams, cruise_m_s: float,
               copter: CopterParams | None = None) -> tuple[ParamSpec, ...]:
        c = copter or CopterParams()
        sim = (
            ParamSpec(name="SIM_TAU_XY", default=c.tau_xy_s,
                      doc="horizontal velocity time constant, s (used clamped to 0.01..100)"),
            ParamSpec(name="SIM_TAU_Z", default=c.tau_z_s,
                      doc="vertical velocity time constant, s (0.01..100)"),
            ParamSpec(name="SIM_TAU_YAW", default=c.tau_yaw_s, doc="yaw time constant, s"),
            ParamSpec(name="SIM_YAW_RATE", default=math.degrees(c.yaw_rate_max_rad_s),
                      doc="largest yaw rate, deg/s"),
            ParamSpec(name="SIM_ARM_DELAY", default=0.0,
                      doc="arming is refused for this long after boot (as real EKFs settle), s"),
        )
        return sim + self._copter_params(c, cruise_m_s) + self._own_params()

    def _copter_params(self, c: CopterParams, cruise_m_s: float) -> tuple[ParamSpec, ...]:
        raise NotImplementedError

    def airframe_from_values(self, base: AirframeParams,
                             values: Mapping[str, float]) -> AirframeParams:
        return base  # the track model is not flown

    def _copter_common(self, values: Mapping[str, float], **limits: float) -> CopterParams:
        lim = {k: _clamp(v, 0.01, 1.0e3) for k, v in limits.items()}
        return CopterParams(
            tau_xy_s=_clamp(values["SIM_TAU_XY"], 0.01, 100.0),
            tau_z_s=_clamp(values["SIM_TAU_Z"], 0.01, 100.0),
            tau_yaw_s=_clamp(values["SIM_TAU_YAW"], 0.01, 100.0),
            yaw_rate_max_rad_s=math.radians(_clamp(values["SIM_YAW_RATE"], 0.1, 3600.0)),
            **lim)

    def horizontal_speed_m_s(self, ap: Autopilot) -> float:
        """Speed of the autonomous modes (position targets, return), m/s."""
        return self.auto_speed_m_s(ap)

    def takeoff_speed_m_s(self, ap: Autopilot) -> float:
        raise NotImplementedError

    def land_speed_m_s(self, ap: Autopilot, u_m: float) -> float:
        raise NotImplementedError

    def rtl_altitude_m(self, ap: Autopilot) -> float:
        raise NotImplementedError

    # -- modes --------------------------------------------------------------

    def on_enter(self, ap: Autopilot, mode: WireMode) -> None:
        """A copter holds where it comes to a stop (the loiter's stopping point
        ``p + v tau`` of a first-order velocity loop), facing where it faces; RTL climbs
        over its entry point to the return altitude first."""
        super().on_enter(ap, mode)
        s = ap.state
        cp = ap.copter or CopterParams()
        v = s.velocity_enu_m_s
        if ap.airborne:
            ap.centre = (s.e_m + v[0] * cp.tau_xy_s, s.n_m + v[1] * cp.tau_xy_s)
            ap.hold_alt = s.u_m + v[2] * cp.tau_z_s
        ap.copter_target.yaw_rad = s.yaw_rad
        if mode.behaviour is Behaviour.RTL:
            ap.target = (0.0, 0.0, max(self.rtl_altitude_m(ap), s.u_m))

    # -- the control step -----------------------------------------------------

    def goto_velocity(self, ap: Autopilot, s: TrackState, target: Vec3,
                      speed_m_s: float) -> Vec3:
        """Position P loop: v^c = K_p (r^c - r), horizontally within ``speed_m_s``,
        vertically within the climb / sink limits."""
        cp = ap.copter or CopterParams()
        k = cp.pos_gain_per_s
        ve, vn = k * (target[0] - s.e_m), k * (target[1] - s.n_m)
        h = math.hypot(ve, vn)
        if h > speed_m_s:
            ve, vn = ve * speed_m_s / h, vn * speed_m_s / h
        vu = _clamp(k * (target[2] - s.u_m), -cp.v_down_max_m_s, cp.v_up_max_m_s)
        return ve, vn, vu

    def _yaw(self, ap: Autopilot, s: TrackState) -> float:
        t = ap.copter_target
        if t.yaw_rad is not None:
            return t.yaw_rad
        return s.yaw_rad if s.yaw_rad is not None else math.pi / 2 - s.chi_rad

    def hold(self, ap: Autopilot, s: TrackState) -> tuple[float, ...]:
        """Hold :attr:`Autopilot.centre` at :attr:`Autopilot.hold_alt`."""
        v = self.goto_velocity(ap, s, (*ap.centre, ap.hold_alt),
                               min(COPTER_HOLD_SPEED_M_S, self.horizontal_speed_m_s(ap)))
        return (*v, *_ZERO3, self._yaw(ap, s))

    def climb(self, ap: Autopilot, s: TrackState) -> tuple[float, ...]:
        """Takeoff: straight up over the hold point at the takeoff speed."""
        v = self.goto_velocity(ap, s, (*ap.centre, ap.hold_alt), COPTER_HOLD_SPEED_M_S)
        return (v[0], v[1], min(self.takeoff_speed_m_s(ap), max(v[2], 0.2)), *_ZERO3,
                self._yaw(ap, s))

    def control(self, ap: Autopilot, now_s: float, dt: float,
                s: TrackState) -> tuple[float, ...]:
        """[v^c_e, v^c_n, v^c_u, a^ff_e, a^ff_n, a^ff_u, psi^c] of the mode's behaviour:
        LOITER / Hold and the stick modes (sticks centred) hold the stopping point;
        TAKEOFF climbs; RTL climbs to the return altitude, flies home and lands; LAND
        descends vertically at the landing speed; the companion mode is the
        personality's."""
        yaw = self._yaw(ap, s)
        if not ap.airborne:
            return (*_ZERO3, *_ZERO3, yaw)
        b = ap.mode.behaviour
        if ap.unpowered:  # motors off in the air: falls (at the sink limit, not modelled)
            return (0.0, 0.0, -1.0e3, *_ZERO3, yaw)
        if b is Behaviour.LAND:
            return self.descend(ap, s)
        if b is Behaviour.TAKEOFF and not ap.takeoff_done:
            if s.u_m >= ap.hold_alt - 0.2:
                ap.takeoff_done = True
                self.after_takeoff(ap, s)
                return self.control(ap, now_s, dt, s)
            return self.climb(ap, s)
        if b is Behaviour.RTL:
            return self.return_home(ap, s)
        if b in (Behaviour.OFFBOARD, Behaviour.GUIDED):
            return self.guided_control(ap, now_s, dt, s)
        return self.hold(ap, s)

    def descend(self, ap: Autopilot, s: TrackState) -> tuple[float, ...]:
        v = self.goto_velocity(ap, s, (*ap.centre, s.u_m), COPTER_HOLD_SPEED_M_S)
        return (v[0], v[1], -self.land_speed_m_s(ap, s.u_m), *_ZERO3, self._yaw(ap, s))

    def return_home(self, ap: Autopilot, s: TrackState) -> tuple[float, ...]:
        """Climb over the entry point to the return altitude, fly home at it, land."""
        target = ap.target
        if target is None:
            return self.descend(ap, s)
        if math.hypot(s.e_m, s.n_m) <= 1.0:
            ap.target = None
            ap.centre = (0.0, 0.0)
            return self.descend(ap, s)
        if s.u_m < target[2] - 1.0 and math.hypot(s.e_m - ap.centre[0],
                                                  s.n_m - ap.centre[1]) < 2.0:
            return (*self.goto_velocity(ap, s, (*ap.centre, target[2]), 1.0), *_ZERO3,
                    self._yaw(ap, s))
        ap.centre = (s.e_m, s.n_m)
        v = self.goto_velocity(ap, s, target, self.horizontal_speed_m_s(ap))
        return (*v, *_ZERO3, math.atan2(-s.e_m, -s.n_m))  # nose home

    def takeoff_altitude_m(self, ap: Autopilot) -> float:
        return ap.values[self.p_takeoff_alt]

    def guided_control(self, ap: Autopilot, now_s: float, dt: float,
                       s: TrackState) -> tuple[float, ...]:
        """The copter command in the companion mode (GUIDED / OFFBOARD)."""
        raise NotImplementedError


ARDUCOPTER_NOT_ARMABLE = frozenset({"RTL", "LAND", "BRAKE", "AUTO", "CIRCLE"})
"""Modes whose ``allows_arming`` is false (mode.h): arming there is refused."""
ARDUCOPTER_USER_TAKEOFF = frozenset({"GUIDED", "LOITER", "ALT_HOLD", "POSHOLD"})
"""Modes with ``has_user_takeoff``: NAV_TAKEOFF is taken there (armed, on the ground)."""


class ArduCopter(_Multicopter, ArduPlane):
    """ArduCopter 4.6 / 4.7 (``--model +`` SITL): GUIDED position / velocity /
    acceleration targets from SET_POSITION_TARGET_* with GUID_TIMEOUT, NAV_TAKEOFF in
    GUIDED after arming, LOITER / BRAKE / RTL / LAND, the GCS failsafe (FS_GCS_ENABLE),
    auto-disarm on the ground (DISARM_DELAY). Wire behaviour as ArduPlane's (same
    GCS_MAVLink library) except the streams: nothing until asked (SRx defaults 0)."""

    key = "ardupilot-copter"
    default_airframe = "arducopter-sitl"
    modes = (
        WireMode("STABILIZE", 0, Behaviour.CRUISE),
        WireMode("ACRO", 1, Behaviour.CRUISE),
        WireMode("ALT_HOLD", 2, Behaviour.CRUISE),
        WireMode("GUIDED", 4, Behaviour.GUIDED),
        WireMode("LOITER", 5, Behaviour.LOITER),
        WireMode("RTL", 6, Behaviour.RTL),
        WireMode("LAND", 9, Behaviour.LAND),
        WireMode("POSHOLD", 16, Behaviour.CRUISE),
        WireMode("BRAKE", 17, Behaviour.LOITER),
    )
    hold_mode = "LOITER"
    rtl_mode = "RTL"
    takeoff_mode = "GUIDED"
    land_mode = "LAND"
    guided_mode = "GUIDED"
    p_cruise = "WPNAV_SPEED"
    p_loiter_radius = "CIRCLE_RADIUS"
    p_takeoff_alt = "PILOT_TKOFF_ALT"
    p_rtl_alt = "RTL_ALT"
    stream_rates_hz = {"onboard": {}, "gcs": {}}
    """SRx_* defaults are 0 in ArduCopter's source: heartbeats only until asked
    (AUTOPILOT_FACTS)."""
    capabilities = ArduPlane.capabilities | CAP_SET_POSITION_TARGET_LOCAL_NED
    """GCS_MAVLINK_Copter::capabilities adds SET_POSITION_TARGET_LOCAL_NED."""
    setpoint_local_frames = frozenset({Frame.LOCAL_NED, Frame.LOCAL_OFFSET_NED,
                                       Frame.BODY_NED, Frame.BODY_OFFSET_NED})

    def heartbeat_base_mode(self, mode: WireMode, armed: bool) -> int:
        # GCS_MAVLINK_Copter::base_mode: STABILIZE always, GUIDED_ENABLED in the
        # navigating modes, MANUAL_INPUT always (stick mixing), never AUTO_ENABLED
        flags = (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
                 | MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
        if mode.name in ("GUIDED", "LOITER", "RTL", "POSHOLD", "BRAKE"):
            flags |= MAV_MODE_FLAG_GUIDED_ENABLED
        return flags | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)

    def _copter_params(self, c: CopterParams, cruise_m_s: float) -> tuple[ParamSpec, ...]:
        i16, i8, i32 = ParamType.INT16, ParamType.INT8, ParamType.INT32
        return (
            ParamSpec(name="SIM_V_XY_MAX", default=c.v_xy_max_m_s,
                      doc="largest horizontal speed of the airframe, m/s"),
            ParamSpec(name="WPNAV_SPEED", default=cruise_m_s * 100.0,
                      doc="horizontal speed of position targets and RTL, cm/s"),
            ParamSpec(name="WPNAV_SPEED_UP", default=c.v_up_max_m_s * 100.0,
                      doc="largest climb rate, cm/s"),
            ParamSpec(name="WPNAV_SPEED_DN", default=c.v_down_max_m_s * 100.0,
                      doc="largest sink rate, cm/s"),
            ParamSpec(name="WPNAV_ACCEL", default=c.a_xy_max_m_s2 * 100.0,
                      doc="horizontal acceleration limit, cm/s^2"),
            ParamSpec(name="WPNAV_ACCEL_Z", default=c.a_z_max_m_s2 * 100.0,
                      doc="vertical acceleration limit, cm/s^2"),
            ParamSpec(name="PSC_POSXY_P", default=c.pos_gain_per_s,
                      doc="position loop P gain, (m/s) / m"),
            ParamSpec(name="GUID_TIMEOUT", default=3.0,
                      doc="GUIDED velocity / acceleration targets are zeroed this long after "
                          "the last one, s"),
            ParamSpec(name="RTL_ALT", default=1500.0, mav_type=i32,
                      doc="return altitude above home, cm"),
            ParamSpec(name="LAND_SPEED", default=50.0, mav_type=i16,
                      doc="final descent rate below 10 m, cm/s (WPNAV_SPEED_DN above)"),
            ParamSpec(name="CIRCLE_RADIUS", default=1000.0, doc="CIRCLE radius, cm"),
            ParamSpec(name="PILOT_TKOFF_ALT", default=0.0, doc="pilot takeoff altitude, cm"),
            ParamSpec(name="DISARM_DELAY", default=10.0, mav_type=i8,
                      doc="armed on the ground this long without taking off: disarm, s "
                          "(0 off)"),
        )

    def _own_params(self) -> tuple[ParamSpec, ...]:
        return (
            ParamSpec(name="FS_GCS_ENABLE", default=0.0, mav_type=ParamType.INT8,
                      doc="GCS failsafe: 0 off, 1 / 2 / 3 / 6 RTL, 4 / 5 LAND, 7 BRAKE "
                          "(see ArduCopter.failsafes)"),
            ParamSpec(name="FS_GCS_TIMEOUT", default=5.0,
                      doc="GCS heartbeat-loss timeout, s"),
            ParamSpec(name=self.gcs_sysid_param, default=255.0, mav_type=ParamType.INT16,
                      doc="system id of the GCS whose heartbeats count"),
        )

    def copter_from_values(self, base: CopterParams | None,
                           values: Mapping[str, float]) -> CopterParams | None:
        return self._copter_common(
            values, v_xy_max_m_s=values["SIM_V_XY_MAX"],
            v_up_max_m_s=values["WPNAV_SPEED_UP"] / 100.0,
            v_down_max_m_s=values["WPNAV_SPEED_DN"] / 100.0,
            a_xy_max_m_s2=values["WPNAV_ACCEL"] / 100.0,
            a_z_max_m_s2=values["WPNAV_ACCEL_Z"] / 100.0,
            pos_gain_per_s=values["PSC_POSXY_P"])

    def auto_speed_m_s(self, ap: Autopilot) -> float:
        if ap.speed_override_m_s is not None:
            return ap.speed_override_m_s
        return _clamp(ap.values["WPNAV_SPEED"] / 100.0, 0.2, 1.0e3)

    def takeoff_speed_m_s(self, ap: Autopilot) -> float:
        return (ap.copter or CopterParams()).v_up_max_m_s

    def land_speed_m_s(self, ap: Autopilot, u_m: float) -> float:
        # LAND_SPEED below LAND_ALT_LOW (10 m), WPNAV_SPEED_DN above
        if u_m > 10.0:
            return (ap.copter or CopterParams()).v_down_max_m_s
        return _clamp(ap.values["LAND_SPEED"] / 100.0, 0.1, 1.0e2)

    def rtl_altitude_m(self, ap: Autopilot) -> float:
        return ap.values["RTL_ALT"] / 100.0

    # -- commands -------------------------------------------------------------

    def command_handlers(self, ap: Autopilot) -> dict[int, Callable[[Command, float],
                                                                      MavResult | None]]:
        handlers = Personality.command_handlers(self, ap)

        def mode_or_failed(name: str) -> Callable[[Command, float], MavResult]:
            def handle(c: Command, t: float) -> MavResult:
                r = ap.set_mode(self.mode_by_name(name), t)
                return MavResult.ACCEPTED if r is MavResult.ACCEPTED else MavResult.FAILED
            return handle

        handlers[Cmd.NAV_LOITER_UNLIM] = mode_or_failed(self.hold_mode)
        handlers[Cmd.NAV_RETURN_TO_LAUNCH] = mode_or_failed(self.rtl_mode)
        handlers[Cmd.NAV_LAND] = mode_or_failed("LAND")
        return handlers

    def armable(self, ap: Autopilot, now_s: float) -> bool:
        """``AP_Arming_Copter``: the mode must allow arming (not RTL, LAND, BRAKE, ...)."""
        return ap.mode.name not in ARDUCOPTER_NOT_ARMABLE

    def arm_disarm(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult | None:
        if cmd.params[0] == 1.0 and not ap.armed and ap.mode.name in ARDUCOPTER_NOT_ARMABLE:
            ap.say(f"Arm: Mode not armable ({ap.mode.name})", Severity.CRITICAL)
            return MavResult.FAILED
        result = super().arm_disarm(ap, cmd, now_s)
        if ap.armed:
            ap.armed_at_s = now_s
        return result

    def takeoff(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult:
        """``handle_MAV_CMD_NAV_TAKEOFF`` -> ``Mode::do_user_takeoff``: FAILED unless
        armed, on the ground, in a mode with a user takeoff (GUIDED, LOITER, ...) and the
        altitude (param7, m above home) above the vehicle; GUIDED then climbs to it at
        WPNAV_SPEED_UP over the takeoff point and holds there (observed: GUIDED, arm,
        NAV_TAKEOFF 10 m -> ACCEPTED)."""
        alt = cmd.params[6]
        if not (ap.armed and not ap.airborne and ap.mode.name in ARDUCOPTER_USER_TAKEOFF
                and math.isfinite(alt) and ap.state.u_m < alt <= MAX_ALTITUDE_M):
            return MavResult.FAILED
        s = ap.state
        ap.airborne = True
        ap.takeoff_done = False
        ap.centre = (s.e_m, s.n_m)
        ap.hold_alt = alt  # LOITER & co. climb to it holding the point
        if ap.mode.behaviour is Behaviour.GUIDED:
            ap.copter_target = CopterTarget(kind="takeoff", yaw_rad=s.yaw_rad)
        ap.say(f"Takeoff to {alt:.0f} m")
        return MavResult.ACCEPTED

    def change_speed(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult:
        """``do_change_speed``: param2 > 0 the horizontal speed of position targets and
        RTL (types 0 / 1; climb / descent types are accepted, not modelled); else FAILED."""
        speed = cmd.params[1]
        if not (math.isfinite(speed) and speed > 0.0):
            return MavResult.FAILED
        kind = int(cmd.params[0]) if math.isfinite(cmd.params[0]) else 0
        if kind in (SPEED_TYPE_AIRSPEED, SPEED_TYPE_GROUNDSPEED):
            ap.speed_override_m_s = speed
        return MavResult.ACCEPTED

    def reposition(self, ap: Autopilot, cmd: Command, now_s: float) -> MavResult:
        """DO_REPOSITION (COMMAND_INT): GUIDED to the point (the mode is changed with
        param2 bit 0, else only in GUIDED; FAILED otherwise)."""
        if not cmd.via_int:
            return MavResult.UNSUPPORTED
        target = cmd.target_enu_m
        if target is None or not all(abs(c) <= MAX_POSITION_M for c in target
                                     if not math.isnan(c)):
            return MavResult.DENIED
        flags = cmd.params[1]
        change = math.isfinite(flags) and int(flags) & DO_REPOSITION_FLAGS_CHANGE_MODE
        if ap.mode.behaviour is not Behaviour.GUIDED:
            if not change or not ap.airborne:
                return MavResult.FAILED
            ap.enter(self.mode_by_name("GUIDED"), ap.state)
        s = ap.state
        pos = tuple(t if math.isfinite(t) else c for t, c in zip(target, (s.e_m, s.n_m, s.u_m),
                                                                  strict=True))
        ap.copter_target = CopterTarget(kind="pos", pos=pos,  # type: ignore[arg-type]
                                        yaw_rad=ap.copter_target.yaw_rad, time_s=now_s)
        return MavResult.ACCEPTED

    # -- GUIDED setpoints -------------------------------------------------------

    def stop(self, ap: Autopilot, now_s: float) -> None:
        """``mode_guided.init(true)``: velocity control with zero targets (the vehicle
        brakes and holds where it stops)."""
        ap.copter_target = CopterTarget(kind="vel", yaw_rad=ap.copter_target.yaw_rad,
                                        time_s=now_s)

    def setpoint_refused(self, ap: Autopilot, now_s: float) -> None:
        """A frame it does not take, a non-finite velocity (``sane_vel_or_acc_vector``):
        "input is not valid so stop" (GCS_Mavlink.cpp) — in GUIDED only."""
        if ap.mode.behaviour is Behaviour.GUIDED and ap.airborne:
            self.stop(ap, now_s)

    def setpoint(self, ap: Autopilot, sp: Setpoint, now_s: float) -> bool:
        """``handle_message_set_position_target_local_ned`` / ``_global_int``: only in
        GUIDED (else ignored); force set with acceleration -> stop; by the type_mask:
        position + velocity (+ accel) -> posvel, velocity (+ accel) -> velocity,
        acceleration only -> acceleration, position only -> position, nothing -> stop.
        The yaw target is kept until another one comes."""
        if ap.mode.behaviour is not Behaviour.GUIDED:
            return True  # taken and ignored, as ArduCopter does outside GUIDED
        ap.setpoint_time = now_s
        mask = sp.type_mask or 0
        pos, vel, acc = sp.position_enu_m, sp.velocity_enu_m_s, sp.acceleration_enu_m_s2
        if mask & POSITION_TARGET_TYPEMASK_FORCE_SET and acc is not None:
            self.stop(ap, now_s)
            return True
        old = ap.copter_target
        yaw = sp.yaw_rad if sp.yaw_rad is not None else old.yaw_rad
        if vel is not None:
            kind = "vel" if pos is None else "posvel"
        elif acc is not None and pos is None:
            kind = "vel"  # set_accel: the velocity target integrates the acceleration
            vel = old.vel if old.kind == "vel" else ap.state.velocity_enu_m_s
        elif pos is not None and acc is None:
            kind = "pos"
        else:
            self.stop(ap, now_s)
            return True
        ap.copter_target = CopterTarget(kind=kind, pos=pos, vel=vel or _ZERO3,
                                        acc=acc or _ZERO3, yaw_rad=yaw, time_s=now_s)
        return True

    def guided_control(self, ap: Autopilot, now_s: float, dt: float,
                       s: TrackState) -> tuple[float, ...]:
        """GUIDED (``ModeGuided::run``) by sub mode:

        - velocity / posvel: after GUID_TIMEOUT without a setpoint the velocity and
          acceleration targets are zeroed (``velaccel_control_run``: "set velocity to zero
          and stop rotating if no updates received for 3 seconds"): the copter brakes and
          hovers; the velocity target is advanced by the acceleration target each step
          and a posvel position target by the velocity (``input_vel_accel_NE`` /
          ``input_pos_vel_accel_NE`` update their arguments), the command is
          v^c = v_t + K_p (r_t - r) with the acceleration feed-forward;
        - position: flown at WPNAV_SPEED with the position P loop; no timeout;
        - takeoff: climb at WPNAV_SPEED_UP, then hold;
        - yaw: the yaw target, else along the velocity above 1 m/s (look ahead), else held.
        """
        t = ap.copter_target
        if t.kind == "takeoff":
            if s.u_m >= ap.hold_alt - 0.2:
                ap.takeoff_done = True
                t.kind = "hold"
            else:
                return self.climb(ap, s)
        if t.kind == "hold":
            return self.hold(ap, s)
        if t.kind == "pos" and t.pos is not None:
            v = self.goto_velocity(ap, s, t.pos, self.horizontal_speed_m_s(ap))
            return (*v, *_ZERO3, self._yaw(ap, s))
        if now_s - t.time_s > ap.values["GUID_TIMEOUT"]:
            t.vel = t.acc = _ZERO3
        if t.kind == "posvel" and t.pos is not None:
            t.pos = _add(_add(t.pos, t.vel, dt), t.acc, 0.5 * dt * dt)
        t.vel = _add(t.vel, t.acc, dt)
        v = t.vel
        if t.kind == "posvel" and t.pos is not None:
            cp = ap.copter or CopterParams()
            v = _add(v, (t.pos[0] - s.e_m, t.pos[1] - s.n_m, t.pos[2] - s.u_m),
                     cp.pos_gain_per_s)
        yaw = t.yaw_rad
        if yaw is None:
            yaw = math.atan2(v[0], v[1]) if math.hypot(v[0], v[1]) > COPTER_LOOK_AHEAD_M_S \
                else self._yaw(ap, s)
        return (*v, *t.acc, yaw)

    def failsafes(self, ap: Autopilot, now_s: float, s: TrackState) -> None:
        """Auto-disarm: armed on the ground for DISARM_DELAY without a takeoff
        (``Copter::auto_disarm_check``). GCS failsafe (``failsafe_gcs_check``): with
        FS_GCS_ENABLE != 0, once a GCS heartbeat has been seen, silence over
        FS_GCS_TIMEOUT while flying: 1, 2, 3, 6 RTL; 4, 5 LAND; 7 BRAKE."""
        delay = ap.values["DISARM_DELAY"]
        if ap.armed and not ap.airborne and delay > 0 and now_s - ap.armed_at_s > delay:
            ap.disarm()
            ap.say("Disarming motors: auto disarm", Severity.INFO)
        if ap.gcs_time is None or ap.link_failsafe or not ap.airborne:
            return
        act = int(ap.values["FS_GCS_ENABLE"])
        if act == 0 or now_s - ap.gcs_time <= ap.values["FS_GCS_TIMEOUT"]:
            return
        ap.link_failsafe = True
        name = {4: "LAND", 5: "LAND", 7: "BRAKE"}.get(act, "RTL")
        if ap.mode.behaviour not in (Behaviour.RTL, Behaviour.LAND):
            ap.enter(self.mode_by_name(name), s)
        ap.say(f"GCS Failsafe: {ap.mode.name}", Severity.WARNING)


class Px4Copter(_Multicopter, Px4):
    """PX4 multicopter (1.14-1.16, x500): OFFBOARD with position / velocity /
    acceleration setpoints in any combination (``MulticopterPositionControl``:
    v^c = K_p (r_sp - r) + v_sp, plus the acceleration feed-forward; nothing is
    extrapolated), the same OFFBOARD entry and loss rules as the fixed-wing personality
    (COM_OF_LOSS_T, COM_OBL_RC_ACT: Position mode holds the point), AUTO.TAKEOFF to
    MIS_TAKEOFF_ALT then AUTO.LOITER, RTL, LAND."""

    key = "px4-copter"
    default_airframe = "px4-x500"
    modes = Px4.modes + (WireMode("AUTO.PRECLAND", _px4_custom(4, 9), Behaviour.LAND),)
    p_cruise = "MPC_XY_CRUISE"
    p_loiter_radius = "NAV_LOITER_RAD"
    p_takeoff_alt = "MIS_TAKEOFF_ALT"
    p_rtl_alt = "RTL_RETURN_ALT"

    def _copter_params(self, c: CopterParams, cruise_m_s: float) -> tuple[ParamSpec, ...]:
        return (
            ParamSpec(name="MPC_XY_VEL_MAX", default=c.v_xy_max_m_s,
                      doc="largest horizontal velocity, m/s"),
            ParamSpec(name="MPC_Z_VEL_MAX_UP", default=c.v_up_max_m_s,
                      doc="largest climb rate, m/s"),
            ParamSpec(name="MPC_Z_VEL_MAX_DN", default=c.v_down_max_m_s,
                      doc="largest sink rate, m/s"),
            ParamSpec(name="MPC_ACC_HOR_MAX", default=c.a_xy_max_m_s2,
                      doc="horizontal acceleration limit, m/s^2"),
            ParamSpec(name="MPC_ACC_UP_MAX", default=c.a_z_max_m_s2,
                      doc="vertical acceleration limit, m/s^2"),
            ParamSpec(name="MPC_XY_P", default=c.pos_gain_per_s,
                      doc="position loop P gain, (m/s) / m"),
            ParamSpec(name="MPC_XY_CRUISE", default=cruise_m_s,
                      doc="horizontal speed of the AUTO modes, m/s"),
            ParamSpec(name="MPC_TKO_SPEED", default=1.5, doc="takeoff climb rate, m/s"),
            ParamSpec(name="MPC_LAND_SPEED", default=0.7, doc="landing descent rate, m/s"),
            ParamSpec(name="NAV_LOITER_RAD", default=80.0, doc="loiter radius, m"),
            ParamSpec(name="MIS_TAKEOFF_ALT", default=2.5,
                      doc="takeoff altitude above home when none is given, m"),
            ParamSpec(name="RTL_RETURN_ALT", default=60.0, doc="return altitude above home, m"),
        )

    def copter_from_values(self, base: CopterParams | None,
                           values: Mapping[str, float]) -> CopterParams | None:
        return self._copter_common(
            values, v_xy_max_m_s=values["MPC_XY_VEL_MAX"],
            v_up_max_m_s=values["MPC_Z_VEL_MAX_UP"], v_down_max_m_s=values["MPC_Z_VEL_MAX_DN"],
            a_xy_max_m_s2=values["MPC_ACC_HOR_MAX"], a_z_max_m_s2=values["MPC_ACC_UP_MAX"],
            pos_gain_per_s=values["MPC_XY_P"])

    def auto_speed_m_s(self, ap: Autopilot) -> float:
        if ap.speed_override_m_s is not None:
            return ap.speed_override_m_s
        return _clamp(ap.values["MPC_XY_CRUISE"], 0.1, 1.0e3)

    def takeoff_speed_m_s(self, ap: Autopilot) -> float:
        return _clamp(ap.values["MPC_TKO_SPEED"], 0.1, 1.0e2)

    def land_speed_m_s(self, ap: Autopilot, u_m: float) -> float:
        return _clamp(ap.values["MPC_LAND_SPEED"], 0.1, 1.0e2)

    def rtl_altitude_m(self, ap: Autopilot) -> float:
        return ap.values["RTL_RETURN_ALT"]

    def takeoff_altitude_m(self, ap: Autopilot) -> float:
        return ap.values["MIS_TAKEOFF_ALT"]  # no fixed-wing 25 m minimum

    def setpoint(self, ap: Autopilot, sp: Setpoint, now_s: float) -> bool:
        """Any of position, velocity, acceleration is an offboard signal on a multicopter
        (``offboard_control_mode``); flown only once in OFFBOARD (the trajectory setpoint
        is published in OFFBOARD only); the loss failsafe clears itself on return."""
        if sp.position_enu_m is None and sp.velocity_enu_m_s is None and \
                sp.acceleration_enu_m_s2 is None:
            return False
        ap.setpoint_time = now_s
        if ap.mode.behaviour is Behaviour.OFFBOARD:
            ap.setpoint_flown = sp
        elif ap.offboard_fallback and ap.airborne:
            ap.say("Failsafe cleared, back to Offboard")
            ap.offboard_fallback = False
            ap.enter(self.mode_by_name("OFFBOARD"), ap.state)
            ap.setpoint_flown = sp
        if sp.yaw_rad is not None and ap.mode.behaviour is Behaviour.OFFBOARD:
            ap.copter_target.yaw_rad = sp.yaw_rad
        return True

    def guided_control(self, ap: Autopilot, now_s: float, dt: float,
                       s: TrackState) -> tuple[float, ...]:
        """OFFBOARD (``PositionControl``): position -> v^c = K_p (r_sp - r) (+ v_sp when
        both are given), velocity only -> v^c = v_sp, acceleration only -> no velocity
        correction (v^c = v), the acceleration as feed-forward; velocity limited by
        MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_*. Before the first setpoint in OFFBOARD: hold."""
        sp = ap.setpoint_flown
        if sp is None:
            return self.hold(ap, s)
        pos, vel, acc = sp.position_enu_m, sp.velocity_enu_m_s, sp.acceleration_enu_m_s2
        cp = ap.copter or CopterParams()
        v: Vec3 = vel if vel is not None else _ZERO3
        if pos is not None:
            v = _add(v, (pos[0] - s.e_m, pos[1] - s.n_m, pos[2] - s.u_m), cp.pos_gain_per_s)
        elif vel is None:
            v = s.velocity_enu_m_s
        return (*v, *(acc or _ZERO3), self._yaw(ap, s))


PERSONALITIES: Mapping[str, Callable[..., Personality]] = {
    "px4": Px4, "ardupilot-plane": ArduPlane, "ardupilot-copter": ArduCopter,
    "px4-copter": Px4Copter}
"""Registry of personalities by CLI name."""


def personality(name: str, firmware: str | None = None) -> Personality:
    """The personality registered under ``name`` (``px4`` or ``ardupilot-plane``) for
    ``firmware`` (``None``: its default, PX4 1.16 / ArduPlane 4.7)."""
    try:
        factory = PERSONALITIES[name]
    except KeyError:
        raise SimError(f"unknown personality {name!r}; choose from {sorted(PERSONALITIES)}") \
            from None
    return factory(firmware)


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
LOITER_RADIUS_RANGE_M = (1.0, 1.0e6)
"""The loiter radius flown is |parameter| clamped to this range (absurd values are
stored as sent but never break the loiter law)."""


def gamma_for_altitude(u_m: float, u_target_m: float, v_m_s: float, gamma_max_rad: float,
                       climb_max_m_s: float = math.inf) -> float:
    """Flight-path command holding an altitude: climb rate k (h^c - h), clipped, over v.

    ``gamma^c = asin(clip(k (h^c - h), +-climb_max) / v)``, clipped to +-gamma_max.
    """
    climb = max(-climb_max_m_s, min(climb_max_m_s, ALT_GAIN_PER_S * (u_target_m - u_m)))
    s = max(-1.0, min(1.0, climb / max(v_m_s, 1e-3)))
    return max(-gamma_max_rad, min(gamma_max_rad, math.asin(s)))


def loiter_course(e_m: float, n_m: float, centre: tuple[float, float], radius_m: float,
                  clockwise: bool = True, lead_rad: float = 0.0) -> float:
    """Course command that converges onto a circle around ``centre``.

    With d = p - c, rho = |d|, theta = atan2(d_n, d_e) and s = +1 for clockwise:
    ``chi^c = theta - s (pi/2 + atan(k (rho - R) / R) + lead)`` — the tangent on the
    circle, turned inwards outside it and outwards inside it; ``lead = v / (R c3)`` feeds
    the circle's turn rate v / R forward through eq. (3) (chi_dot = c3 (chi^c - chi)), so
    the circle is flown without a steady radial offset.
    """
    de, dn = e_m - centre[0], n_m - centre[1]
    rho = math.hypot(de, dn)
    theta = math.atan2(dn, de)
    s = 1.0 if clockwise else -1.0
    return theta - s * (math.pi / 2 + math.atan(LOITER_GAIN * (rho - radius_m) / radius_m)
                        + lead_rad)


def wrap_pi(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    return float(wrap_angle(a))


def heading_deg_to_chi(heading_deg: float) -> float:
    """MAVLink heading (deg from north, clockwise) to course chi (rad from east, CCW)."""
    return wrap_pi(math.pi / 2 - math.radians(heading_deg))


def _clamp(x: float, lo: float, hi: float) -> float:
    return max(lo, min(hi, x))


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
    firmware: str | None = None
    """Firmware version to model (PX4 ``1.14``/``1.15``/``1.16``, ArduPlane ``4.6``/``4.7``);
    ``None``: the personality's default (1.16 / 4.7)."""
    copter: CopterParams | None = None
    """Multicopter model at boot (copter personalities only; PARAM_SET may change it)."""
    start_mode: str | None = None
    """Mode name an airborne vehicle boots in (``None``: the personality's hold / loiter
    mode); it must be a mode of the personality that holds or loiters (behaviour CRUISE or
    LOITER: e.g. PX4 POSCTL, ArduPlane CRUISE / FBWB)."""
    preset_params: Mapping[str, float] = field(default_factory=dict)
    """Boot values of the airframe preset by name, applied before ``param_overrides`` where
    the personality has the parameter (others are ignored: a preset serves every
    personality)."""


START_BEHAVIOURS = frozenset({"cruise", "loiter"})
"""Behaviours a vehicle may boot in (straight and level, or circling)."""


@dataclass
class _Guided:
    """ArduPlane GUIDED overrides (all cleared on mode change)."""

    speed_target: float | None = None
    speed_accel: float = 0.0
    speed_now: float | None = None
    chi_target: float | None = None
    chi_accel_m_s2: float = 0.05
    alt_target: float | None = None
    alt_rate: float = 0.0
    alt_now: float | None = None
    forced_roll: tuple[float, float] | None = None
    """SET_ATTITUDE_TARGET roll (rad, right wing down > 0) and when it came."""
    forced_pitch: tuple[float, float] | None = None
    """SET_ATTITUDE_TARGET pitch (rad, flown as the flight-path angle) and when it came."""


class Autopilot:
    """Mode and command state machine of one vehicle (PX4 or ArduPlane personality).

    The adapter calls :meth:`command` (for commands the personality's
    ``takes_command`` accepts, broadcasts included), :meth:`set_mode_custom`,
    :meth:`setpoint`, :meth:`heartbeat_from`, :meth:`set_param`
    as messages arrive, then once per dynamics step :meth:`control` for the track
    command. ``airborne`` tells the server whether to integrate the dynamics (a landed
    vehicle stands still).
    """

    def __init__(self, config: VehicleConfig, pers: Personality, state: TrackState, *,
                 airborne: bool) -> None:
        self.config = config
        if config.firmware is not None and config.firmware != pers.firmware:
            pers = type(pers)(config.firmware)
        self.personality = pers
        self.specs: dict[str, ParamSpec] = {
            s.name: s for s in pers.params(config.airframe, config.cruise_m_s, config.copter)}
        self.param_names: tuple[str, ...] = tuple(self.specs)
        self.values: dict[str, float] = {n: s.default for n, s in self.specs.items()}
        for name, value in config.preset_params.items():
            if name in self.specs:
                stored = pers.store_param(self.specs[name], float(value))
                if stored is None:
                    raise SimError(f"vehicle {config.sysid}: preset {name}={value} is not "
                                   "finite")
                self.values[name] = stored
        for name, value in config.param_overrides.items():
            if name not in self.specs:
                raise SimError(f"vehicle {config.sysid}: unknown parameter {name!r}")
            stored = pers.store_param(self.specs[name], float(value))
            if stored is None:
                raise SimError(f"vehicle {config.sysid}: {name}={value} is not finite")
            self.values[name] = stored
        self.airframe = self._airframe_from_values(self.values)
        self.copter = pers.copter_from_values(config.copter, self.values)
        """The multicopter model of the current parameters (``None``: fixed-wing)."""
        self.copter_target = CopterTarget()
        """What a multicopter's guided mode flies (reset on every mode change)."""
        self.armed_at_s = 0.0
        """When the vehicle was last armed (ArduCopter's DISARM_DELAY)."""
        self.armed = airborne
        self.airborne = airborne
        self.mode = self._start_mode(config, pers)
        self.texts: list[tuple[Severity, str]] = []
        """Outbox of STATUSTEXTs for the adapter to send (drained by it)."""
        self.state = state
        """The track state of the last control step."""
        self.centre = (state.e_m, state.n_m)
        """Loiter / guided point (e, n)."""
        self.hold_alt = state.u_m
        """Altitude the behaviour holds, m above home."""
        self.hold_chi = state.chi_rad
        self.loiter_ccw = False
        self.loiter_radius_override_m: float | None = None
        """ArduPlane DO_REPOSITION param3 (until the next mode change)."""
        self.target: tuple[float, float, float] | None = None
        """Where RTL flies before loitering there."""
        self.takeoff_done = False
        self.takeoff_alt_amsl_m: float | None = None
        self.guided = _Guided()
        self.setpoint_time = -math.inf
        """When the last valid setpoint arrived (in any mode)."""
        self.setpoint_flown: Setpoint | None = None
        """The setpoint the companion mode flies (PX4: received since entering OFFBOARD)."""
        self.offboard_fallback = False
        """PX4: the offboard-loss failsafe runs (cleared when setpoints return)."""
        self.gcs_time: float | None = None
        """When the last heartbeat that counts for the link failsafe arrived."""
        self.link_failsafe = False
        self.unpowered = False
        self.speed_override_m_s: float | None = None
        """PX4 DO_CHANGE_SPEED cruising speed of the AUTO modes."""
        self.reposition_speed_m_s: float | None = None
        """PX4 DO_REPOSITION param1 ground speed (until the next mode change)."""
        self._last_now = 0.0
        self.last_command: tuple[float, float, float] = (state.v_m_s, state.gamma_rad,
                                                         state.chi_rad)
        self._turn_rate = 0.0
        self._handlers = pers.command_handlers(self)
        self.enter(self.mode, state)

    @staticmethod
    def _start_mode(config: VehicleConfig, pers: Personality) -> WireMode:
        """The boot mode: ``config.start_mode`` (checked) or the hold / loiter mode."""
        if config.start_mode is None:
            return pers.mode_by_name(pers.hold_mode)
        try:
            mode = pers.mode_by_name(config.start_mode)
        except KeyError:
            raise SimError(f"vehicle {config.sysid}: start mode {config.start_mode!r} is not "
                           f"a {pers.key} mode; choose from "
                           f"{[m.name for m in pers.modes]}") from None
        if mode.behaviour.value not in START_BEHAVIOURS:
            ok = [m.name for m in pers.modes if m.behaviour.value in START_BEHAVIOURS]
            raise SimError(f"vehicle {config.sysid}: start mode {mode.name} "
                           f"({mode.behaviour.value}) does not hold or loiter; choose from {ok}")
        return mode

    # -- parameters ---------------------------------------------------------

    def _airframe_from_values(self, values: Mapping[str, float]) -> AirframeParams:
        """The dynamics of the parameter values, clamped so any value keeps them valid."""
        return self.personality.airframe_from_values(self.config.airframe, values)

    def set_param(self, name: str, value: float) -> bool:
        """PARAM_SET: store the value as the autopilot would (no range checks; ArduPilot
        integers C-cast, PX4 INT32 as an integer) and return True; False (nothing
        changes) for unknown names and non-finite values."""
        spec = self.specs.get(name)
        if spec is None:
            return False
        stored = self.personality.store_param(spec, value)
        if stored is None:
            return False
        self.values[name] = stored
        self.airframe = self._airframe_from_values(self.values)
        self.copter = self.personality.copter_from_values(self.config.copter, self.values)
        return True

    @property
    def cruise_m_s(self) -> float:
        """The cruise (trim) airspeed parameter, clamped to the speed band."""
        af = self.airframe
        return _clamp(self.values[self.personality.p_cruise], af.v_min_m_s, af.v_max_m_s)

    @property
    def loiter_radius_m(self) -> float:
        r = self.loiter_radius_override_m
        if r is None:
            r = abs(self.values[self.personality.p_loiter_radius])
        return _clamp(r, *LOITER_RADIUS_RANGE_M)

    # -- status -------------------------------------------------------------

    @property
    def custom_mode(self) -> int:
        return self.mode.custom_mode

    @property
    def base_mode(self) -> int:
        return self.personality.base_mode(self.mode, self.armed)

    @property
    def failsafe_active(self) -> bool:
        """A failsafe runs (HEARTBEAT system_status CRITICAL, as ArduPlane's
        ``any_failsafe_triggered`` and PX4's failsafe state report)."""
        return self.link_failsafe or self.offboard_fallback

    @property
    def landed_state(self) -> LandedState:
        if not self.airborne:
            return LandedState.ON_GROUND
        if (self.mode.behaviour is Behaviour.TAKEOFF and not self.takeoff_done) or \
                self.copter_target.kind == "takeoff":  # ArduCopter's GUIDED takeoff
            return LandedState.TAKEOFF
        if self.mode.behaviour is Behaviour.LAND or self.unpowered:
            return LandedState.LANDING
        return LandedState.IN_AIR

    def armable(self, now_s: float) -> bool:
        """The arming checks pass now (SYS_STATUS PREARM_CHECK, HEARTBEAT system_status):
        SIM_ARM_DELAY has passed since boot and the personality's own checks pass."""
        return now_s >= self.values["SIM_ARM_DELAY"] and \
            self.personality.armable(self, now_s)

    def say(self, text: str, severity: Severity = Severity.INFO) -> None:
        self.texts.append((severity, text[:50]))

    # -- primitives the personalities use -------------------------------------

    def enter(self, mode: WireMode, s: TrackState) -> None:
        """Switch mode and set the behaviour's reference from the current state: loiter
        centre at the current position (PX4 Hold and ArduPlane LOITER / GUIDED circle
        where the mode was entered), altitude and course held."""
        self.mode = mode
        self.guided = _Guided()
        self.copter_target = CopterTarget()
        self.target = None
        self.takeoff_done = False
        self.hold_alt = s.u_m
        self.hold_chi = s.chi_rad
        self.loiter_radius_override_m = None
        self.reposition_speed_m_s = None
        self.takeoff_alt_amsl_m = None
        self.loiter_at(s.e_m, s.n_m)
        if mode.behaviour is Behaviour.RTL:
            self.target = (0.0, 0.0, self.values[self.personality.p_rtl_alt])
        self.personality.on_enter(self, mode)

    def loiter_at(self, e_m: float, n_m: float) -> None:
        self.centre = (e_m, n_m)
        self.loiter_ccw = self.values[self.personality.p_loiter_radius] < 0

    def set_mode(self, mode: WireMode, now_s: float) -> MavResult:
        """A commanded mode change: the personality's verdict, then the switch (setting
        the current mode again changes nothing). On the ground the mode changes but
        nothing flies, except TAKEOFF, which starts the climb once armed."""
        result = self.personality.mode_change_result(self, mode, now_s)
        if result is not MavResult.ACCEPTED:
            return result
        self.offboard_fallback = False  # the operator's choice replaces the failsafe's
        if mode is not self.mode:
            self.enter(mode, self.state)
        if not self.airborne and mode.behaviour is Behaviour.TAKEOFF and self.armed:
            self.start_takeoff()
        return MavResult.ACCEPTED

    def arm(self) -> None:
        self.armed = True
        self.armed_at_s = self._last_now
        self.say("Armed")
        if self.mode.behaviour is Behaviour.TAKEOFF and not self.airborne:
            self.start_takeoff()

    def disarm(self) -> None:
        self.armed = False
        self.say("Disarmed")
        if self.airborne:
            self.unpowered = True  # forced disarm in the air: unpowered glide to the ground

    def cut_motors(self) -> None:
        """Failsafe termination / glide: the motor stops, the plane glides down."""
        self.unpowered = True

    def start_takeoff(self) -> None:
        p = self.personality
        alt = p.takeoff_altitude_m(self) if self.takeoff_alt_amsl_m is None else \
            self.takeoff_alt_amsl_m - self.config.home_alt_m
        self.hold_alt = max(alt, self.state.u_m + 1.0)
        self.airborne = True
        self.say(f"Takeoff to {self.hold_alt:.0f} m")

    def loiter(self, s: TrackState, speed: float) -> tuple[float, float, float]:
        """Circle :attr:`centre` at :attr:`hold_alt`: the loiter radius, or the tightest
        circle the airframe flies at this speed if that is wider."""
        radius = max(self.loiter_radius_m,
                     TIGHT_CIRCLE_FACTOR * speed / self.airframe.chi_rate_max_rad_s)
        chi = loiter_course(s.e_m, s.n_m, self.centre, radius, clockwise=not self.loiter_ccw,
                            lead_rad=speed / radius / self.airframe.c3_per_s)
        return speed, self.gamma_to(s, self.hold_alt), chi

    def gamma_to(self, s: TrackState, u_target_m: float) -> float:
        """Flight-path command towards an altitude, within gamma_max and the personality's
        climb-rate limit."""
        return gamma_for_altitude(s.u_m, u_target_m, s.v_m_s, self.airframe.gamma_max_rad,
                                  self.personality.climb_max_m_s(self))

    def frozen_attitude(self, s: TrackState) -> tuple[float, float, float]:
        """No position-controller output (PX4 FW offboard without a position): the last
        attitude holds — the last speed and flight-path commands and the turn rate the
        vehicle had (chi^c = chi + chi_dot / c3, so that eq. 3 keeps chi_dot)."""
        v, gamma, _ = self.last_command
        return v, gamma, s.chi_rad + self._turn_rate / self.airframe.c3_per_s

    # -- inputs -------------------------------------------------------------

    def heartbeat_from(self, now_s: float, *, sysid: int, compid: int, mav_type: int,
                       autopilot: int) -> None:
        """A HEARTBEAT from another system or component. If it counts for this autopilot's
        link failsafe, the failsafe timer restarts and a fired failsafe re-arms."""
        if self.personality.heartbeat_counts(self, sysid=sysid, compid=compid,
                                             mav_type=mav_type, autopilot=autopilot):
            self.gcs_time = now_s
            self.link_failsafe = False

    def companion_heartbeat(self, now_s: float) -> None:
        """A heartbeat from the ground station (system 255, MAV_TYPE_GCS)."""
        self.heartbeat_from(now_s, sysid=255, compid=190, mav_type=MAV_TYPE_GCS, autopilot=8)

    def attitude_target(self, q_wxyz: tuple[float, float, float, float], type_mask: int,
                        now_s: float) -> bool:
        """SET_ATTITUDE_TARGET: False (ignored) for a non-finite or zero quaternion;
        otherwise its roll and pitch (ZYX Euler angles) go to the personality."""
        w, x, y, z = q_wxyz
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if not (math.isfinite(norm) and norm > 1e-6):
            return False
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
        self.personality.attitude_target(self, roll, pitch, int(type_mask), now_s)
        return True

    def setpoint(self, sp: Setpoint, now_s: float) -> bool:
        """SET_POSITION_TARGET_*: returns False (ignored) for non-finite or out-of-range
        values (see MAX_POSITION_M, MAX_SPEED_M_S, MAX_ACCEL_M_S2) or when the personality
        finds nothing to take; True when the personality took it (it may still fly none
        of it, as ArduPlane ignores horizontal targets). A non-finite or absurd raw z
        field (``z_up_m``; NaN in an ignored field is common) is dropped, not refused."""
        for vec, limit in ((sp.position_enu_m, MAX_POSITION_M),
                           (sp.velocity_enu_m_s, MAX_SPEED_M_S),
                           (sp.acceleration_enu_m_s2, MAX_ACCEL_M_S2)):
            if vec is not None and not all(abs(c) <= limit for c in vec):  # NaN fails too
                self.personality.setpoint_refused(self, now_s)
                return False
        if sp.z_up_m is not None and not abs(sp.z_up_m) <= MAX_POSITION_M:
            sp = replace(sp, z_up_m=None)
        if sp.yaw_rad is not None and not math.isfinite(sp.yaw_rad):
            sp = replace(sp, yaw_rad=None)  # a NaN yaw means "no yaw" (MAVLink)
        if sp.position_enu_m is None and sp.velocity_enu_m_s is None and \
                sp.z_up_m is None and sp.acceleration_enu_m_s2 is None:
            self.personality.setpoint_refused(self, now_s)
            return False
        return self.personality.setpoint(self, sp, now_s)

    def setpoint_refused(self, now_s: float) -> None:
        """The adapter dropped a setpoint (a frame this autopilot does not take)."""
        self.personality.setpoint_refused(self, now_s)

    def command(self, cmd: Command, now_s: float) -> MavResult | None:
        """COMMAND_LONG / COMMAND_INT addressed to this vehicle: the COMMAND_ACK result,
        or ``None`` when the autopilot sends no ACK."""
        handler = self._handlers.get(cmd.command)
        if handler is None:
            return MavResult.UNSUPPORTED
        return handler(cmd, now_s)

    def cmd_set_mode(self, cmd: Command, now_s: float) -> MavResult:
        p = cmd.params
        mode = self.personality.mode_from_do_set_mode(p[0], p[1], p[2])
        if mode is None:
            return self.personality.unknown_mode_result(p[0], p[1], p[2])
        return self.set_mode(mode, now_s)

    def set_mode_custom(self, custom_mode: int, now_s: float) -> MavResult:
        """SET_MODE message (custom_mode as in HEARTBEAT)."""
        mode = self.personality.mode_from_custom(custom_mode)
        if mode is None:
            return self.personality.unknown_mode_result(
                float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(custom_mode), 0.0)
        return self.set_mode(mode, now_s)

    # -- the control step ---------------------------------------------------

    def control(self, now_s: float, s: TrackState) -> tuple[float, ...]:
        """The command for the next dynamics step at ``now_s``: track (v_g^c, gamma^c,
        chi^c), or a multicopter's [v^c (3), a^ff (3), psi^c] (the personality's)."""
        dt = max(0.0, now_s - self._last_now)
        if dt > 0.0:
            self._turn_rate = wrap_pi(s.chi_rad - self.state.chi_rad) / dt
        self._last_now = now_s
        self.state = s
        p = self.personality
        p.failsafes(self, now_s, s)
        return p.control(self, now_s, dt, s)

    def fly(self, now_s: float, dt: float, s: TrackState) -> tuple[float, float, float]:
        """Track command of the shared fixed-wing behaviours (loiter, cruise, return,
        takeoff, land, glide) or the personality's companion mode."""
        p = self.personality
        af = self.airframe
        if not self.airborne:
            self.last_command = (0.0, 0.0, s.chi_rad)
            return self.last_command
        speed = p.auto_speed_m_s(self)
        b = self.mode.behaviour
        if self.unpowered or b is Behaviour.LAND:
            cmd = (af.v_min_m_s, -GLIDE_GAMMA_FRACTION * af.gamma_max_rad,
                   s.chi_rad if self.unpowered else self.hold_chi)
        elif b is Behaviour.TAKEOFF and not self.takeoff_done:
            cmd = (speed, self.gamma_to(s, self.hold_alt), self.hold_chi)
            if s.u_m >= self.hold_alt - 1.0:  # climb done
                self.takeoff_done = True
                p.after_takeoff(self, s)
        elif b is Behaviour.CRUISE:
            cmd = (self.cruise_m_s, self.gamma_to(s, self.hold_alt), self.hold_chi)
        elif b is Behaviour.RTL and self.target is not None:
            cmd = self._goto(s, self.target, speed)
        elif b in (Behaviour.OFFBOARD, Behaviour.GUIDED):
            cmd = p.companion_control(self, now_s, dt, s)
        else:  # LOITER, TAKEOFF done
            cmd = self.loiter(s, self.reposition_speed_m_s or speed)
        self.last_command = cmd
        return cmd

    def touchdown(self) -> None:
        """The server reports the vehicle reached the ground (u <= 0): it lands, disarms."""
        if self.airborne:
            self.airborne = False
            self.unpowered = False
            if self.armed:
                self.armed = False
            self.say("Landed, disarmed")
            self.enter(self.personality.mode_by_name(self.personality.hold_mode), self.state)

    def _goto(self, s: TrackState, target: tuple[float, float, float],
              speed: float) -> tuple[float, float, float]:
        """Fly straight to the target, then loiter around it at its altitude."""
        de, dn = target[0] - s.e_m, target[1] - s.n_m
        if math.hypot(de, dn) <= self.loiter_radius_m:
            self.centre = (target[0], target[1])
            self.hold_alt = target[2]
            self.target = None
            return self.loiter(s, speed)
        return speed, self.gamma_to(s, target[2]), math.atan2(dn, de)
