"""Track command -> each autopilot output's numbers (SPEC §7, issue 9 item 5). Pure.

A track command is (v_g^c [m/s], gamma^c [rad, + climbing], chi^c [rad, from east towards
north]) in the ground frame G (ENU). MAVLink wants North-East-Down and headings from north,
clockwise::

    v_ENU = v_g (cos g cos c, cos g sin c, sin g)        (eq. 2)
    v_NED = (v_N, v_E, -v_U) = (v_ENU[1], v_ENU[0], -v_ENU[2])
    psi   = pi/2 - chi                                    (yaw / heading from north)

Three outputs, one function each; the sinks in :mod:`agent.autopilot.sinks` only put these
numbers on the wire:

- :func:`velocity_setpoint` (``velocity``: ArduCopter GUIDED, PX4 multicopter offboard):
  SET_POSITION_TARGET_LOCAL_NED velocity + acceleration feed-forward, yaw along the course.
- :func:`px4_plane_setpoint` (``px4-plane``: PX4 1.15+ fixed-wing offboard flies position
  (+ velocity) setpoints only, as a path through the point tangent to the velocity, at trim
  airspeed): the point ``lookahead_s`` ahead on the commanded track from the vehicle's own
  position, the commanded velocity as the tangent. Because the path passes through the
  vehicle itself, the cross-track error is zero and PX4's path controller flies the
  commanded course; the altitude of the point is the commanded climb over PX4's TECS
  altitude time constant (FW_T_ALT_TC, 5 s by default), so TECS asks for about the
  commanded climb rate. The speed channel is :func:`px4_trim_airspeed` (see there).
- :func:`ardupilot_plane_targets` (``ardupilot-plane``: ArduPlane GUIDED ignores horizontal
  SET_POSITION_TARGET; MAV_CMD_GUIDED_CHANGE_SPEED / _HEADING / _ALTITUDE as COMMAND_INT):
  airspeed, course over ground in degrees [0, 360), a lateral-acceleration limit that lets
  the plane turn at the airframe's turn rate (p3 = 0 barely turns: AUTOPILOT_FACTS), and an
  altitude target ahead (rate 0 = the plane's maximum climb rate, since small rates barely
  climb), plus :class:`Resend`, the deadband / keep-alive rule for re-sending.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

G_M_S2 = 9.80665
"""Standard gravity, m/s^2."""

VELOCITY_ACCEL_YAW_MASK = 0b0000_1000_0000_0111
"""SET_POSITION_TARGET type_mask: use velocity, acceleration and yaw (ignore position and
yaw rate): bits 0-2 (x, y, z) and 11 (yaw rate) set = 2055."""
VELOCITY_ONLY_MASK = 0b0000_1101_1100_0111
"""Velocity only (ArduCopter's observed 3527: ignore position, acceleration, yaw, yaw rate)."""
POSITION_VELOCITY_MASK = 0b0000_1101_1100_0000
"""Position + velocity, no acceleration, no yaw, no yaw rate (3520): PX4 fixed-wing offboard
flies it as a path through the point tangent to the velocity."""


class TrackCmd(NamedTuple):
    """A track-layer command in G."""

    v_m_s: float
    """v_g^c, m/s (> 0)."""
    gamma_rad: float
    """gamma^c, rad, + climbing."""
    chi_rad: float
    """chi^c, rad, from east towards north."""


def check_command(cmd: TrackCmd) -> None:
    """Refuse a command that is not finite or has a speed <= 0 (nothing is mapped)."""
    if not all(math.isfinite(x) for x in cmd):
        raise ValueError(f"track command must be finite, got {tuple(cmd)}")
    if cmd.v_m_s <= 0.0:
        raise ValueError(f"track command speed must be > 0, got {cmd.v_m_s}")
    if abs(cmd.gamma_rad) >= math.pi / 2:
        raise ValueError(f"|gamma^c| must be below 90 degrees, got {cmd.gamma_rad}")


def velocity_enu(cmd: TrackCmd) -> FloatArray:
    """Eq. (2): v = v_g (cos g cos c, cos g sin c, sin g), ENU m/s."""
    v, g, c = cmd
    return np.array([v * math.cos(g) * math.cos(c), v * math.cos(g) * math.sin(c),
                     v * math.sin(g)])


def enu_to_ned(x: FloatArray) -> FloatArray:
    """(E, N, U) -> (N, E, D)."""
    return np.array([x[1], x[0], -x[2]], dtype=np.float64)


def ned_to_enu(x: FloatArray) -> FloatArray:
    """(N, E, D) -> (E, N, U)."""
    return np.array([x[1], x[0], -x[2]], dtype=np.float64)


def yaw_from_chi(chi_rad: float) -> float:
    """psi = pi/2 - chi, wrapped to (-pi, pi]: MAVLink yaw / heading from north, clockwise."""
    psi = math.pi / 2 - chi_rad
    return math.atan2(math.sin(psi), math.cos(psi))


def heading_deg_from_chi(chi_rad: float) -> float:
    """The course as MAVLink heading degrees in [0, 360): (90 - deg(chi)) mod 360."""
    h = math.degrees(math.pi / 2 - chi_rad) % 360.0
    return 0.0 if h >= 360.0 - 1e-9 else h


# --------------------------------------------------------------------------- velocity


class VelocitySetpoint(NamedTuple):
    """SET_POSITION_TARGET_LOCAL_NED numbers (frame LOCAL_NED)."""

    velocity_ned_m_s: FloatArray
    acceleration_ned_m_s2: FloatArray
    yaw_rad: float
    type_mask: int


def velocity_setpoint(cmd: TrackCmd, accel_enu_m_s2: FloatArray | None) -> VelocitySetpoint:
    """Velocity of eq. (2) in NED, the acceleration feed-forward (the law's u, ENU) in NED,
    yaw along the course; with ``accel_enu_m_s2`` None the velocity-only mask (3527)."""
    check_command(cmd)
    v = enu_to_ned(velocity_enu(cmd))
    if accel_enu_m_s2 is None:
        return VelocitySetpoint(v, np.zeros(3), yaw_from_chi(cmd.chi_rad), VELOCITY_ONLY_MASK)
    a = np.asarray(accel_enu_m_s2, dtype=np.float64)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise ValueError(f"acceleration feed-forward must be 3 finite numbers, got {a}")
    return VelocitySetpoint(v, enu_to_ned(a), yaw_from_chi(cmd.chi_rad),
                            VELOCITY_ACCEL_YAW_MASK)


# -------------------------------------------------------------------------- px4-plane


@dataclass(frozen=True, kw_only=True)
class Px4PlaneParams:
    """How a track command becomes a PX4 fixed-wing position + velocity setpoint."""

    lookahead_s: float = 5.0
    """Horizontal distance of the point ahead, in seconds of flight at v_g^c, s. The path
    passes through the vehicle, so its value does not change the course flown; it only
    keeps the point ahead of the plane (PX4 circles a point it has reached)."""
    min_lookahead_m: float = 50.0
    """Smallest distance of the point ahead, m."""
    altitude_lead_s: float = 5.0
    """The point's altitude is the climb commanded over this lead, s: PX4's TECS altitude
    time constant FW_T_ALT_TC (5 s by default), so TECS demands about v_g^c sin gamma^c."""

    def __post_init__(self) -> None:
        for name in ("lookahead_s", "min_lookahead_m", "altitude_lead_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"Px4PlaneParams.{name} must be finite and > 0, got {v}")


class PositionSetpoint(NamedTuple):
    """A position + velocity setpoint (SET_POSITION_TARGET_GLOBAL_INT / _LOCAL_NED)."""

    position_enu_m: FloatArray
    """The point, ENU about the same origin as the position given, m."""
    velocity_ned_m_s: FloatArray
    """The path's tangent, NED m/s."""
    type_mask: int


def px4_plane_setpoint(cmd: TrackCmd, position_enu_m: FloatArray,
                       params: Px4PlaneParams, *,
                       altitude_change_m: float | None = None) -> PositionSetpoint:
    """The point ahead on the commanded track, with the commanded velocity as its tangent::

        p = r + L (cos chi^c, sin chi^c, 0) + (0, 0, T_alt v_g^c sin gamma^c)
        L = max(v_g^c T_look, L_min)

    (``position_enu_m``: the vehicle's own position; the point is returned in the same
    ENU frame, the velocity in NED). ``altitude_change_m``, when given, replaces the
    climb term: the altitude the role wants ahead (see :func:`altitude_change`)."""
    check_command(cmd)
    r = np.asarray(position_enu_m, dtype=np.float64)
    if r.shape != (3,) or not np.isfinite(r).all():
        raise ValueError(f"position must be 3 finite numbers, got {r}")
    v, g, c = cmd
    ahead = max(v * params.lookahead_s, params.min_lookahead_m)
    dz = params.altitude_lead_s * v * math.sin(g) if altitude_change_m is None else \
        _finite(altitude_change_m, "altitude change")
    p = r + np.array([ahead * math.cos(c), ahead * math.sin(c), dz])
    return PositionSetpoint(p, enu_to_ned(velocity_enu(cmd)), POSITION_VELOCITY_MASK)


def px4_trim_airspeed(cmd: TrackCmd, *, v_min_m_s: float, v_max_m_s: float,
                      airspeed_minus_groundspeed_m_s: float = 0.0) -> float:
    """The speed channel of ``px4-plane``: FW_AIRSPD_TRIM set at run time (PARAM_SET).

    PX4 flies offboard position setpoints at trim airspeed and ignores DO_CHANGE_SPEED in
    OFFBOARD (AUTOPILOT_FACTS); a new FW_AIRSPD_TRIM takes effect (slowly). Attitude +
    thrust offboard would speed-control directly but hands the agent PX4's whole energy and
    stall protection. The ground speed asked for becomes an airspeed with the measured
    airspeed - ground speed difference (wind along track), clipped to the band.
    """
    check_command(cmd)
    want = cmd.v_m_s * math.cos(cmd.gamma_rad) + airspeed_minus_groundspeed_m_s
    return float(min(max(want, v_min_m_s), v_max_m_s))


# -------------------------------------------------------------------- ardupilot-plane


@dataclass(frozen=True, kw_only=True)
class ArduPlaneParams:
    """How a track command becomes ArduPlane GUIDED_CHANGE_* targets."""

    altitude_lead_s: float = 3.0
    """The altitude target is the commanded climb this far ahead, s (GUIDED_CHANGE_ALTITUDE
    with rate 0 climbs at the maximum rate to it and holds it)."""
    min_altitude_step_m: float = 0.0
    """An altitude target closer than this to the current altitude is moved to it, m."""
    lateral_accel_max_m_s2: float = G_M_S2
    """Largest lateral-acceleration limit sent while the autopilot's bank limit is unknown
    (g: 45 degrees of bank, ArduPlane's ROLL_LIMIT_DEG default), m/s^2; once read, the limit
    is g tan(ROLL_LIMIT_DEG) (:func:`lateral_accel_max_for_roll_limit`)."""
    lateral_accel_min_m_s2: float = 1.0
    """Smallest one sent (p3 = 0 barely turns the plane: AUTOPILOT_FACTS), m/s^2."""
    heading_p_rad_per_rad: float = math.radians(50.0)
    """ArduPlane GUIDED's heading gain, bank per radian of course error (``GUIDED_P``
    default 5000 centidegrees / rad, the simulator's model): :func:`ardupilot_heading_lead`
    inverts it so the plane turns at the rate eq. (3) asks for."""

    def __post_init__(self) -> None:
        for name in ("altitude_lead_s", "lateral_accel_max_m_s2", "lateral_accel_min_m_s2",
                     "heading_p_rad_per_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ArduPlaneParams.{name} must be finite and > 0, got {v}")
        if not (math.isfinite(self.min_altitude_step_m) and self.min_altitude_step_m >= 0):
            raise ValueError("ArduPlaneParams.min_altitude_step_m must be finite and >= 0")
        if self.lateral_accel_min_m_s2 > self.lateral_accel_max_m_s2:
            raise ValueError("ArduPlaneParams: lateral_accel_min_m_s2 > lateral_accel_max_m_s2")


class ArduPlaneTargets(NamedTuple):
    """The three GUIDED_CHANGE_* targets."""

    airspeed_m_s: float
    """GUIDED_CHANGE_SPEED p2 (p1 = 0 airspeed), m/s, within the band."""
    heading_deg: float
    """GUIDED_CHANGE_HEADING p2 (p1 = 0 course over ground), degrees [0, 360)."""
    lateral_accel_m_s2: float
    """GUIDED_CHANGE_HEADING p3, the lateral-acceleration limit, m/s^2."""
    altitude_rel_m: float
    """GUIDED_CHANGE_ALTITUDE z (relative to the autopilot's home), m; rate p3 = 0."""


ROLL_LIMIT_RANGE_DEG = (1.0, 89.0)
"""Bank limits taken from the autopilot (ArduPlane's ROLL_LIMIT_DEG range is 0-90; tan
stays finite below 90)."""


def lateral_accel_max_for_roll_limit(roll_limit_deg: float) -> float:
    """a_max = g tan(phi_max): the lateral acceleration of a coordinated turn at the
    autopilot's bank limit (ArduPlane GUIDED banks at most min(atan(p3 / g), ROLL_LIMIT_DEG),
    so a larger p3 is never flown). ``roll_limit_deg`` is clipped to
    :data:`ROLL_LIMIT_RANGE_DEG`; a non-finite value is refused."""
    if not math.isfinite(roll_limit_deg):
        raise ValueError(f"roll limit must be finite, got {roll_limit_deg}")
    phi = min(max(roll_limit_deg, ROLL_LIMIT_RANGE_DEG[0]), ROLL_LIMIT_RANGE_DEG[1])
    return float(G_M_S2 * math.tan(math.radians(phi)))


def lateral_accel_for_turn_rate(v_m_s: float, turn_rate_rad_s: float,
                                params: ArduPlaneParams,
                                accel_max_m_s2: float | None = None) -> float:
    """a_lat = v omega: the lateral acceleration of a coordinated turn at ``turn_rate``,
    clipped to [a_min, a_max]: a_max = ``accel_max_m_s2`` (g tan of the autopilot's bank
    limit, when read) or ``params.lateral_accel_max_m_s2`` (g: 45 degrees of bank)."""
    hi = params.lateral_accel_max_m_s2 if accel_max_m_s2 is None else \
        _finite(accel_max_m_s2, "lateral acceleration limit")
    a = abs(v_m_s * turn_rate_rad_s)
    return float(min(max(a, params.lateral_accel_min_m_s2), max(hi, params.lateral_accel_min_m_s2)))


def ardupilot_plane_targets(cmd: TrackCmd, *, altitude_rel_m: float, v_min_m_s: float,
                            v_max_m_s: float, turn_rate_max_rad_s: float,
                            params: ArduPlaneParams,
                            airspeed_minus_groundspeed_m_s: float = 0.0,
                            altitude_change_m: float | None = None,
                            lateral_accel_max_m_s2: float | None = None,
                            speed_cap_m_s: float = math.inf) -> ArduPlaneTargets:
    """Airspeed, course, lateral-acceleration limit and altitude target::

        airspeed = clip(v_g^c cos gamma^c + (airspeed - groundspeed), band)
        heading  = (90 - deg chi^c) mod 360                 (course over ground)
        a_lat    = clip(v_max omega_max, a_min, a_max)      (turn at the airframe's rate;
                                                             a_max = g tan(ROLL_LIMIT_DEG))
        h^c      = h + T_alt v_g^c sin gamma^c               (relative altitude ahead)

    ``altitude_rel_m`` is the vehicle's altitude above the autopilot's home (the frame
    GLOBAL_RELATIVE_ALT the command is sent in). ``altitude_change_m``, when given,
    replaces the climb term T_alt v_g^c sin gamma^c (see :func:`altitude_change`);
    ``lateral_accel_max_m_s2`` (None: ``params``') the autopilot's bank limit as g tan;
    ``speed_cap_m_s`` a ground speed v_g^c is held to first (:func:`turn_speed_cap`). The
    altitude target never equals 0 or -1 (ArduPlane's "no change" values): it is kept
    >= 1 m.
    """
    check_command(cmd)
    if not math.isfinite(altitude_rel_m):
        raise ValueError(f"altitude must be finite, got {altitude_rel_m}")
    if math.isnan(speed_cap_m_s) or speed_cap_m_s <= 0:
        raise ValueError(f"speed cap must be > 0, got {speed_cap_m_s}")
    v, g, c = cmd
    v = min(v, speed_cap_m_s)
    airspeed = min(max(v * math.cos(g) + airspeed_minus_groundspeed_m_s, v_min_m_s), v_max_m_s)
    climb = params.altitude_lead_s * v * math.sin(g) if altitude_change_m is None else \
        _finite(altitude_change_m, "altitude change")
    if abs(climb) < params.min_altitude_step_m:
        climb = 0.0
    alt = max(altitude_rel_m + climb, 1.0)
    a_lat = lateral_accel_for_turn_rate(v_max_m_s, turn_rate_max_rad_s, params,
                                        lateral_accel_max_m_s2)
    return ArduPlaneTargets(float(airspeed), heading_deg_from_chi(c), a_lat, float(alt))


def wanted_turn_rate(chi_rad: float, chi_c_rad: float, c3_per_s: float) -> float:
    """omega = c3 wrap(chi^c - chi): the turn rate eq. (3) asks for, rad/s."""
    return float(c3_per_s * math.remainder(chi_c_rad - chi_rad, 2.0 * math.pi))


def ardupilot_heading_lead(chi_rad: float, chi_c_rad: float, v_m_s: float, c3_per_s: float,
                           accel_max_m_s2: float, params: ArduPlaneParams) -> float:
    """The course to send so ArduPlane's GUIDED heading loop turns at the model's rate.

    The track model turns at chi_dot = c3 (chi^c - chi) (eq. (3)); conversion (21) makes
    chi^c a small step ahead of chi (|c3 (chi^c - chi)| <= chi_rate_max), which ArduPlane,
    banking P (psi - chi) and turning at g tan(bank) / v, would barely fly at 100 m/s
    (3 degrees of error: 3 degrees of bank, 0.005 rad/s). So::

        omega = clip(c3 wrap(chi^c - chi), +-a_max / v)      (the wanted turn, bank-limited)
        psi   = chi + atan(v omega / g) / P                   (the course ArduPlane turns by)

    ``chi_rad`` the vehicle's course over ground, ``v_m_s`` its ground speed; returns psi
    wrapped to (-pi, pi].
    """
    for x, what in ((chi_rad, "course"), (chi_c_rad, "commanded course"),
                    (v_m_s, "speed"), (c3_per_s, "c3"), (accel_max_m_s2, "a_max")):
        _finite(x, what)
    v = max(abs(v_m_s), 1.0)
    w_max = abs(accel_max_m_s2) / v
    omega = min(max(wanted_turn_rate(chi_rad, chi_c_rad, c3_per_s), -w_max), w_max)
    psi = chi_rad + math.atan(v * omega / G_M_S2) / params.heading_p_rad_per_rad
    return float(math.remainder(psi, 2.0 * math.pi))


def turn_speed_cap(ground_m_s: float, turn_rate_rad_s: float, accel_max_m_s2: float) -> float:
    """The fastest ground speed at which the curvature asked for is flown within the bank
    limit: kappa = omega / v at the present speed, a_max = kappa v'^2, so

        v' = sqrt(a_max v / |omega|)          (inf when not turning)

    A follower that has fallen behind its slot in a turn is sped up by the law; on a plane
    whose bank is limited (ArduPlane: g tan(ROLL_LIMIT_DEG)) a faster turn is a wider one,
    so past this speed it leaves the circle outward, falls further behind and is sped up
    again (measured: slot error 23 -> 1352 m in 35 s at v_max in a 412 m fallback turn).
    Capped, it turns first and catches up on the straight."""
    for x, what in ((ground_m_s, "speed"), (turn_rate_rad_s, "turn rate"),
                    (accel_max_m_s2, "a_max")):
        _finite(x, what)
    w = abs(turn_rate_rad_s)
    if w < 1e-9:
        return math.inf
    return float(math.sqrt(abs(accel_max_m_s2) * max(abs(ground_m_s), 1.0) / w))


def _finite(x: float, what: str) -> float:
    if not math.isfinite(x):
        raise ValueError(f"{what} must be finite, got {x}")
    return float(x)


def altitude_change(target_m: float, target_rate_m_s: float, altitude_m: float,
                    lead_s: float) -> float:
    """The altitude change to ask for when the role knows the altitude it wants::

        dh = (h* + T_lead h*') - h

    (h* the follower's slot altitude or the leader's track altitude, h*' its rate). Both
    plane autopilots take altitude targets, not flight-path angles, and fly them with their
    own altitude loop (TECS); a target derived from gamma^c alone would feed the vehicle's
    own climb back into the next target (conversion (21) starts from the current gamma)."""
    return _finite(target_m + lead_s * target_rate_m_s - altitude_m, "altitude target")


def angle_diff_deg(a: float, b: float) -> float:
    """|a - b| on the circle, degrees in [0, 180]."""
    d = (a - b) % 360.0
    return min(d, 360.0 - d)


@dataclass(frozen=True, kw_only=True)
class Resend:
    """When a guided command is re-sent: on a change beyond the deadband, or when the last
    one is older than the keep-alive period, never faster than ``min_interval_s``."""

    deadband: float
    """Change that triggers a re-send (m/s, degrees or m, per channel)."""
    keepalive_s: float
    """Re-send at least this often, s."""
    min_interval_s: float = 0.0
    """Never re-send sooner than this, s (a rate limit)."""
    circular: bool = False
    """Values are degrees on a circle (heading)."""

    def due(self, value: float, last_value: float | None, last_time_s: float | None,
            now_s: float) -> bool:
        """True when ``value`` should be sent now."""
        if last_value is None or last_time_s is None:
            return True
        age = now_s - last_time_s
        if age < self.min_interval_s:
            return False
        change = angle_diff_deg(value, last_value) if self.circular else abs(value - last_value)
        return change > self.deadband or age >= self.keepalive_s


__all__ = [
    "POSITION_VELOCITY_MASK",
    "VELOCITY_ACCEL_YAW_MASK",
    "VELOCITY_ONLY_MASK",
    "ArduPlaneParams",
    "ArduPlaneTargets",
    "PositionSetpoint",
    "Px4PlaneParams",
    "Resend",
    "TrackCmd",
    "VelocitySetpoint",
    "altitude_change",
    "angle_diff_deg",
    "ardupilot_plane_targets",
    "check_command",
    "enu_to_ned",
    "heading_deg_from_chi",
    "lateral_accel_for_turn_rate",
    "lateral_accel_max_for_roll_limit",
    "ardupilot_heading_lead",
    "ned_to_enu",
    "px4_plane_setpoint",
    "px4_trim_airspeed",
    "velocity_enu",
    "velocity_setpoint",
    "yaw_from_chi",
]
