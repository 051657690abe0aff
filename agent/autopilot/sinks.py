"""Setpoint sinks: one per output kind behind one protocol (STYLE habit 5; issue 9 item 5).

A sink puts the numbers of :mod:`agent.outputs` on the wire; it is called by the runtime's
loop at the setpoint rate (:meth:`SetpointSink.emit`) with a fresh track command and the
vehicle's fresh telemetry, and never re-sends anything by itself: when the loop stops, the
stream stops (no MAVSDK-style automatic re-sending of a dead companion's last setpoint).

================  ===========================================================================
``velocity``      SET_POSITION_TARGET_LOCAL_NED velocity + acceleration feed-forward, yaw
                  along the course (ArduCopter GUIDED, PX4 multicopter offboard).
``px4-plane``     SET_POSITION_TARGET_GLOBAL_INT position + velocity: the point ahead on the
                  commanded track through the vehicle, tangent to the commanded velocity
                  (PX4 1.15+ fixed-wing offboard flies no velocity-only setpoints); speed by
                  FW_AIRSPD_TRIM set at run time (PARAM_SET REAL32, deadband 0.5 m/s, at
                  most every 2 s, each confirmed by its PARAM_VALUE echo; the original trim
                  is read first and restored by :meth:`finish`).
``ardupilot-plane``  MAV_CMD_GUIDED_CHANGE_SPEED (p1 0 airspeed), _HEADING (p1 0 course over
                  ground, p3 the lateral-acceleration limit), _ALTITUDE (frame
                  GLOBAL_RELATIVE_ALT, rate p3 0 = maximum) as COMMAND_INT, each re-sent on a
                  change beyond its deadband or at the keep-alive period, every ACK checked
                  and a refusal reported; never SET_POSITION_TARGET for the horizontal.
================  ===========================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt
import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent import outputs
from agent.autopilot.link import RESULT_NAMES, Link, PendingCommand
from agent.config import Home
from agent.outputs import TrackCmd

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SinkInput:
    """What a sink needs besides the command (all fresh: the runtime checks)."""

    now_s: float
    position_enu_m: FloatArray
    """Own position, ENU about the mission home, m."""
    relative_alt_m: float
    """Own altitude above the autopilot's home, m."""
    accel_enu_m_s2: FloatArray | None
    """Acceleration feed-forward (the law's u, or the leader's a), ENU m/s^2."""
    airspeed_minus_groundspeed_m_s: float
    """Measured (VFR_HUD) airspeed - ground speed, m/s (0 when unknown)."""
    altitude_target_m: float | None = None
    """The altitude the role wants (ENU up: the follower's slot, the leader's track), m;
    None: the plane outputs derive the altitude from gamma^c."""
    altitude_target_rate_m_s: float = 0.0
    """Its rate, m/s."""


class SetpointSink(Protocol):
    """One output kind."""

    kind: str

    def prepare(self, link: Link, now_s: float) -> None:
        """Before the first emit (e.g. read parameters)."""

    def emit(self, link: Link, cmd: TrackCmd, inp: SinkInput) -> None:
        """Put this command on the wire (called at the setpoint rate)."""

    def problems(self, now_s: float) -> list[str]:
        """Refused or unanswered commands since the last call (to report as events)."""

    def finish(self, link: Link, now_s: float) -> None:
        """Undo what the sink changed on the autopilot (e.g. a parameter)."""


def _boot_ms(now_s: float) -> int:
    return int(now_s * 1000.0) & 0xFFFFFFFF


@dataclass
class _AckWatch:
    """The last command of one channel and whether its refusal was already reported."""

    pending: PendingCommand | None = None
    reported: set[str] = field(default_factory=set)

    def check(self, now_s: float) -> str | None:
        p = self.pending
        if p is None:
            return None
        if p.result is not None:
            self.pending = None
            if p.accepted:
                self.reported.clear()
                return None
            key = RESULT_NAMES.get(p.result, str(p.result))
        elif p.expired(now_s):
            self.pending = None
            key = "no answer"
        else:
            return None
        if key in self.reported:
            return None
        self.reported.add(key)
        return p.describe()


class VelocitySink:
    """``velocity``: SET_POSITION_TARGET_LOCAL_NED velocity + acceleration feed-forward."""

    kind = "velocity"

    def prepare(self, link: Link, now_s: float) -> None:
        pass

    def emit(self, link: Link, cmd: TrackCmd, inp: SinkInput) -> None:
        sp = outputs.velocity_setpoint(cmd, inp.accel_enu_m_s2)
        link.position_target_local_ned(type_mask=sp.type_mask, position_ned=np.zeros(3),
                                       velocity_ned=sp.velocity_ned_m_s,
                                       accel_ned=sp.acceleration_ned_m_s2, yaw_rad=sp.yaw_rad,
                                       time_boot_ms=_boot_ms(inp.now_s))

    def problems(self, now_s: float) -> list[str]:
        return []

    def finish(self, link: Link, now_s: float) -> None:
        pass


class Px4PlaneSink:
    """``px4-plane``: position + velocity setpoints, FW_AIRSPD_TRIM as the speed channel."""

    kind = "px4-plane"
    TRIM = "FW_AIRSPD_TRIM"

    def __init__(self, *, home: Home, v_min_m_s: float, v_max_m_s: float, ack_s: float,
                 params: outputs.Px4PlaneParams | None = None) -> None:
        self.home = home
        self.v_min, self.v_max = v_min_m_s, v_max_m_s
        self.ack_s = ack_s
        self.params = params or outputs.Px4PlaneParams()
        self.speed_rule = outputs.Resend(deadband=0.5, keepalive_s=math.inf, min_interval_s=2.0)
        self.original_trim: float | None = None
        self.sent_trim: float | None = None
        self.sent_trim_s: float | None = None
        self._asked_s: float | None = None
        self._problems: list[str] = []
        self._unconfirmed: tuple[float, float] | None = None

    def prepare(self, link: Link, now_s: float) -> None:
        for name in (self.TRIM, "FW_AIRSPD_MIN", "FW_AIRSPD_MAX"):
            link.param_request(name)
        self._asked_s = now_s

    def _band(self, link: Link) -> tuple[float, float]:
        lo, hi = self.v_min, self.v_max
        if "FW_AIRSPD_MIN" in link.params:
            lo = max(lo, link.params["FW_AIRSPD_MIN"][0])
        if "FW_AIRSPD_MAX" in link.params:
            hi = min(hi, link.params["FW_AIRSPD_MAX"][0])
        return (lo, hi) if lo <= hi else (self.v_min, self.v_max)

    def emit(self, link: Link, cmd: TrackCmd, inp: SinkInput) -> None:
        dz = None if inp.altitude_target_m is None else outputs.altitude_change(
            inp.altitude_target_m, inp.altitude_target_rate_m_s, float(inp.position_enu_m[2]),
            self.params.altitude_lead_s)
        sp = outputs.px4_plane_setpoint(cmd, inp.position_enu_m, self.params,
                                        altitude_change_m=dz)
        h = self.home
        lat, lon, alt = pymap3d.enu2geodetic(*sp.position_enu_m, h.lat_deg, h.lon_deg, h.alt_m)
        v = sp.velocity_ned_m_s
        link.mav.set_position_target_global_int_send(
            _boot_ms(inp.now_s), link.target_system, link.target_component,
            mav.MAV_FRAME_GLOBAL_INT, sp.type_mask, int(round(lat * 1e7)),
            int(round(lon * 1e7)), float(alt), float(v[0]), float(v[1]), float(v[2]),
            0.0, 0.0, 0.0, 0.0, 0.0)
        self._speed(link, cmd, inp)

    def _speed(self, link: Link, cmd: TrackCmd, inp: SinkInput) -> None:
        now = inp.now_s
        if self.original_trim is None and self.TRIM in link.params:
            self.original_trim = link.params[self.TRIM][0]
        if self.original_trim is None and self._asked_s is not None and \
                now - self._asked_s < self.ack_s:
            return  # wait for the original trim first, so it can be restored
        if self._unconfirmed is not None:
            value, sent = self._unconfirmed
            echo = link.params.get(self.TRIM)
            if echo is not None and echo[1] >= sent and abs(echo[0] - value) < 0.01:
                self._unconfirmed = None
            elif now - sent > self.ack_s:
                self._problems.append(f"PARAM_SET {self.TRIM} {value:.1f}: no PARAM_VALUE echo")
                self._unconfirmed = None
                self.sent_trim = None  # send again when due
        lo, hi = self._band(link)
        want = outputs.px4_trim_airspeed(cmd, v_min_m_s=lo, v_max_m_s=hi,
                                         airspeed_minus_groundspeed_m_s=(
                                             inp.airspeed_minus_groundspeed_m_s))
        want = round(want * 2.0) / 2.0  # 0.5 m/s steps: fewer parameter writes
        if self.speed_rule.due(want, self.sent_trim, self.sent_trim_s, now):
            link.param_set(self.TRIM, want, mav.MAV_PARAM_TYPE_REAL32)  # a float parameter
            self.sent_trim, self.sent_trim_s = want, now
            self._unconfirmed = (want, now)

    def problems(self, now_s: float) -> list[str]:
        out, self._problems = self._problems, []
        return out

    def finish(self, link: Link, now_s: float) -> None:
        if self.original_trim is not None and self.sent_trim is not None:
            link.param_set(self.TRIM, self.original_trim, mav.MAV_PARAM_TYPE_REAL32)


class ArduPlaneSink:
    """``ardupilot-plane``: GUIDED_CHANGE_SPEED / _HEADING / _ALTITUDE as COMMAND_INT."""

    kind = "ardupilot-plane"

    def __init__(self, *, v_min_m_s: float, v_max_m_s: float, turn_rate_max_rad_s: float,
                 ack_s: float, keepalive_s: float = 2.0,
                 params: outputs.ArduPlaneParams | None = None,
                 c3_per_s: float | None = None,
                 turn_first_above_m_s: float | None = None) -> None:
        self.v_min, self.v_max = v_min_m_s, v_max_m_s
        self.turn_rate = turn_rate_max_rad_s
        self.c3 = c3_per_s
        """The airframe's course bandwidth: the course sent leads ArduPlane's heading loop
        so it turns at c3 (chi^c - chi) (:func:`agent.outputs.ardupilot_heading_lead`);
        None: chi^c is sent as it is."""
        self.turn_first_above = turn_first_above_m_s
        """A follower's cruise speed: a speed above it is held to what flies the turn asked
        for within the bank limit (:func:`agent.outputs.turn_speed_cap`; needs
        ``c3_per_s``); None: never. Never below cruise: a cap from a saturated turn (the
        law asks chi_rate_max whatever the speed, so the curvature it implies grows as the
        plane slows) spiralled two followers down to 43-54 m/s in a fallback turn, where
        the leader at cruise ran into one (0.7 m). The leader's is None: its guidance flies
        turns its plan was made for, and slowing it would tighten them off the track."""
        self.capped = 0
        """Setpoints whose speed the cap lowered."""
        self.ack_s = ack_s
        self.params = params or outputs.ArduPlaneParams()
        self.rules = {
            "speed": outputs.Resend(deadband=0.5, keepalive_s=keepalive_s, min_interval_s=0.2),
            "heading": outputs.Resend(deadband=1.0, keepalive_s=keepalive_s,
                                      min_interval_s=0.1, circular=True),
            "altitude": outputs.Resend(deadband=1.5, keepalive_s=keepalive_s,
                                       min_interval_s=0.2),
        }
        self.last: dict[str, tuple[float, float]] = {}
        self.watch = {k: _AckWatch() for k in self.rules}
        self.sent_count = dict.fromkeys(self.rules, 0)

    LIMITS = (("AIRSPEED_MIN", "AIRSPEED_MAX"), ("ARSPD_FBW_MIN", "ARSPD_FBW_MAX"))
    """The airspeed band's parameters: 4.6+ names, then the older ones."""
    ROLL_LIMITS = (("ROLL_LIMIT_DEG", 1.0), ("LIM_ROLL_CD", 0.01))
    """The bank limit's parameter and its scale to degrees: 4.5+ (degrees), then the older
    one (centidegrees)."""

    def prepare(self, link: Link, now_s: float) -> None:
        self.last.clear()  # a new GUIDED session: send everything at once
        for pair in self.LIMITS:
            for name in pair:
                link.param_request(name)
        for name, _ in self.ROLL_LIMITS:
            link.param_request(name)

    def lateral_accel_max(self, link: Link) -> float | None:
        """g tan(the autopilot's bank limit), when read (None: not known yet)."""
        for name, scale in self.ROLL_LIMITS:
            if name in link.params:
                value = link.params[name][0] * scale
                if math.isfinite(value) and value > 0.0:
                    return outputs.lateral_accel_max_for_roll_limit(value)
        return None

    def _band(self, link: Link) -> tuple[float, float]:
        """The config's band within the autopilot's (GUIDED_CHANGE_SPEED outside it FAILS)."""
        for lo_name, hi_name in self.LIMITS:
            if lo_name in link.params and hi_name in link.params:
                lo = max(self.v_min, link.params[lo_name][0])
                hi = min(self.v_max, link.params[hi_name][0])
                if lo <= hi:
                    return lo, hi
        return self.v_min, self.v_max

    def emit(self, link: Link, cmd: TrackCmd, inp: SinkInput) -> None:
        v_min, v_max = self._band(link)
        a_max = self.lateral_accel_max(link)
        vel = link.telemetry.velocity_enu_m_s
        ground = math.hypot(float(vel[0]), float(vel[1]))
        cap = math.inf
        if self.c3 is not None and ground > 1.0:
            chi = math.atan2(float(vel[1]), float(vel[0]))
            a_lim = self.params.lateral_accel_max_m_s2 if a_max is None else a_max
            if self.turn_first_above is not None:
                want = outputs.wanted_turn_rate(chi, cmd[2], self.c3)
                cap = max(outputs.turn_speed_cap(ground, want, a_lim), self.turn_first_above)
                if cap < cmd[0] * math.cos(cmd[1]):
                    self.capped += 1
            lead = outputs.ardupilot_heading_lead(chi, cmd[2], ground, self.c3, a_lim,
                                                  self.params)
            cmd = TrackCmd(cmd[0], cmd[1], lead)
        dz = None if inp.altitude_target_m is None else outputs.altitude_change(
            inp.altitude_target_m, inp.altitude_target_rate_m_s, float(inp.position_enu_m[2]),
            self.params.altitude_lead_s)
        tg = outputs.ardupilot_plane_targets(
            cmd, altitude_rel_m=inp.relative_alt_m, v_min_m_s=v_min,
            v_max_m_s=v_max, turn_rate_max_rad_s=self.turn_rate, params=self.params,
            airspeed_minus_groundspeed_m_s=inp.airspeed_minus_groundspeed_m_s,
            altitude_change_m=dz, lateral_accel_max_m_s2=a_max,
            speed_cap_m_s=max(cap, v_min))
        now = inp.now_s
        values = {"speed": tg.airspeed_m_s, "heading": tg.heading_deg,
                  "altitude": tg.altitude_rel_m}
        for ch, value in values.items():
            last = self.last.get(ch)
            if not self.rules[ch].due(value, None if last is None else last[0],
                                      None if last is None else last[1], now):
                continue
            if ch == "speed":
                p = link.command_int(mav.MAV_CMD_GUIDED_CHANGE_SPEED, frame=mav.MAV_FRAME_GLOBAL,
                                     p1=0.0, p2=value, p3=0.0, label=f"GUIDED_CHANGE_SPEED "
                                     f"{value:.1f} m/s", timeout_s=self.ack_s)
            elif ch == "heading":
                p = link.command_int(mav.MAV_CMD_GUIDED_CHANGE_HEADING,
                                     frame=mav.MAV_FRAME_GLOBAL, p1=0.0, p2=value,
                                     p3=tg.lateral_accel_m_s2,
                                     label=f"GUIDED_CHANGE_HEADING {value:.1f} deg",
                                     timeout_s=self.ack_s)
            else:
                p = link.command_int(mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
                                     frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, p3=0.0,
                                     z=value, label=f"GUIDED_CHANGE_ALTITUDE {value:.1f} m",
                                     timeout_s=self.ack_s)
            self.watch[ch].pending = p
            self.last[ch] = (value, now)
            self.sent_count[ch] += 1

    def problems(self, now_s: float) -> list[str]:
        out = []
        for w in self.watch.values():
            msg = w.check(now_s)
            if msg is not None:
                out.append(msg)
        return out

    def finish(self, link: Link, now_s: float) -> None:
        pass


def make_sink(kind: str, *, home: Home, v_min_m_s: float, v_max_m_s: float,
              turn_rate_max_rad_s: float, ack_s: float,
              c3_per_s: float | None = None,
              turn_first_above_m_s: float | None = None) -> SetpointSink:
    """The sink of an output kind (the mission config's ``output``); ``c3_per_s`` the
    airframe's course bandwidth (``ardupilot-plane``: the heading lead; None: none);
    ``turn_first_above_m_s`` (``ardupilot-plane``, a follower's cruise speed) a speed
    above it held to what flies the turn within the bank limit."""
    if kind == "velocity":
        return VelocitySink()
    if kind == "px4-plane":
        return Px4PlaneSink(home=home, v_min_m_s=v_min_m_s, v_max_m_s=v_max_m_s, ack_s=ack_s)
    if kind == "ardupilot-plane":
        return ArduPlaneSink(v_min_m_s=v_min_m_s, v_max_m_s=v_max_m_s,
                             turn_rate_max_rad_s=turn_rate_max_rad_s, ack_s=ack_s,
                             c3_per_s=c3_per_s, turn_first_above_m_s=turn_first_above_m_s)
    raise ValueError(f"unknown output kind {kind!r}")


__all__ = ["ArduPlaneSink", "Px4PlaneSink", "SetpointSink", "SinkInput", "VelocitySink",
           "make_sink"]
