"""Autopilot differences, picked from the HEARTBEAT (autopilot and vehicle type): modes,
how telemetry streams are asked for, how the guided mode is entered, arming and takeoff,
the safe mode. One class per autopilot family, registered in :func:`flavour_for`; the
runtime never branches on the autopilot itself (AUTOPILOT_FACTS.md is the ground truth).
"""

from __future__ import annotations

from collections.abc import Mapping

from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.autopilot.link import Link, PendingCommand, Telemetry


class FlavourError(RuntimeError):
    """An autopilot the agent cannot drive (unknown autopilot or vehicle type)."""


def _px4_custom(main: int, sub: int = 0) -> int:
    """PX4 custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


class Flavour:
    """Behaviour common to every autopilot; subclasses fill in the differences."""

    name = "generic"
    modes: Mapping[str, int] = {}
    """Mode name -> HEARTBEAT custom_mode."""
    guided_mode = ""
    """The companion-control mode (PX4 OFFBOARD, ArduPilot GUIDED)."""
    safe_mode = ""
    """Where the agent leaves the vehicle when it stops or degrades (a loiter)."""
    needs_setpoint_before_guided = False
    """PX4: OFFBOARD is refused (in the air) until a setpoint is younger than COM_OF_LOSS_T."""
    guided_times_out = True
    """False for ArduPlane: its GUIDED_CHANGE_HEADING override never times out, so the agent
    must itself leave GUIDED on its way out."""
    loss_params: tuple[str, ...] = ()
    """Parameters that say what the autopilot does when the setpoint stream stops (read at
    connect, :meth:`own_failsafe`)."""
    companion_params: tuple[str, ...] = ()
    """Parameters of the failsafe the agent arms on its own heartbeat (read at connect,
    :meth:`companion_failsafe`)."""

    def companion_failsafe(self, link: Link, *, sysid: int,
                           timeout_s: float) -> dict[str, tuple[float, int]] | None:
        """The parameter values (name -> (value, MAV_PARAM_TYPE)) that make the autopilot
        leave the guided mode by itself ``timeout_s`` after the agent's HEARTBEAT (system
        ``sysid``) stops: for an autopilot whose guided mode never times out (ArduPlane).
        ``{}``: nothing to arm (the autopilot has its own setpoint-loss failsafe); None:
        not known yet (the reads of :attr:`companion_params` have not all answered)."""
        return {}

    def mode_name(self, custom_mode: int) -> str:
        for name, code in self.modes.items():
            if code == custom_mode:
                return name
        return f"mode {custom_mode}"

    def in_mode(self, te: Telemetry, name: str) -> bool:
        return te.custom_mode == self.modes[name]

    def in_guided(self, te: Telemetry) -> bool:
        return self.in_mode(te, self.guided_mode)

    def set_mode(self, link: Link, name: str, *, armed: bool,
                 timeout_s: float) -> PendingCommand:
        """DO_SET_MODE (COMMAND_LONG); the change itself is confirmed from HEARTBEAT."""
        raise NotImplementedError

    def own_failsafe(self, link: Link) -> tuple[float, str] | None:
        """(timeout s, mode) of the autopilot's setpoint-loss failsafe that clears itself
        when setpoints return, or None when it has none (ArduPilot: GUIDED stays GUIDED)."""
        return None

    def request_streams(self, link: Link, *, position_hz: float,
                        timeout_s: float) -> list[PendingCommand]:
        raise NotImplementedError

    def arm(self, link: Link, *, timeout_s: float) -> PendingCommand:
        """COMPONENT_ARM_DISARM param1 = 1 (not 2: UNSUPPORTED / no answer on real
        firmware), no force: the arming checks must pass (retried while the EKF settles)."""
        return link.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0), label="arm",
                                 timeout_s=timeout_s)

    def takeoff_step(self, link: Link, te: Telemetry, *, altitude_m: float,
                     home_alt_amsl_m: float, timeout_s: float) -> PendingCommand | None:
        """The next command of a takeoff from the ground (None: nothing to send now)."""
        raise NotImplementedError


class Px4(Flavour):
    """PX4 (fixed-wing or multicopter): OFFBOARD after a setpoint, DO_SET_MODE main/sub."""

    name = "px4"
    modes = {
        "MANUAL": _px4_custom(1), "ALTCTL": _px4_custom(2), "POSCTL": _px4_custom(3),
        "AUTO.READY": _px4_custom(4, 1), "AUTO.TAKEOFF": _px4_custom(4, 2),
        "AUTO.LOITER": _px4_custom(4, 3), "AUTO.MISSION": _px4_custom(4, 4),
        "AUTO.RTL": _px4_custom(4, 5), "AUTO.LAND": _px4_custom(4, 6),
        "ACRO": _px4_custom(5), "OFFBOARD": _px4_custom(6), "STABILIZED": _px4_custom(7),
    }
    guided_mode = "OFFBOARD"
    safe_mode = "AUTO.LOITER"
    needs_setpoint_before_guided = True
    loss_params = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT")
    OFFBOARD_LOSS_MODES: Mapping[int, str] = {
        0: "POSCTL", 1: "ALTCTL", 2: "MANUAL", 3: "AUTO.RTL", 4: "AUTO.LAND",
        5: "AUTO.LOITER"}
    """COM_OBL_RC_ACT -> the mode PX4 falls back to (commander_params.c; 6 Terminate and
    7 Disarm cut the motors: nothing to recover from)."""

    def own_failsafe(self, link: Link) -> tuple[float, str] | None:
        """COM_OF_LOSS_T after the last setpoint PX4 runs COM_OBL_RC_ACT (defaults 1 s,
        0 = POSCTL, as read at connect); the fallback clears itself and re-enters OFFBOARD
        when setpoints return, unless somebody else changed the mode (AUTOPILOT_FACTS)."""
        loss_t = link.params.get("COM_OF_LOSS_T", (1.0,))[0]
        act = int(link.params.get("COM_OBL_RC_ACT", (0.0,))[0])
        mode = self.OFFBOARD_LOSS_MODES.get(act)
        if mode is None or not (0.0 < loss_t < 60.0):
            return None
        return float(loss_t), mode

    def set_mode(self, link: Link, name: str, *, armed: bool,
                 timeout_s: float) -> PendingCommand:
        code = self.modes[name]
        main, sub = (code >> 16) & 0xFF, (code >> 24) & 0xFF
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)  # as MAVSDK: 129 when armed
        return link.command_long(mav.MAV_CMD_DO_SET_MODE, (float(base), float(main),
                                                           float(sub)),
                                 label=f"DO_SET_MODE {name}", timeout_s=timeout_s)

    def request_streams(self, link: Link, *, position_hz: float,
                        timeout_s: float) -> list[PendingCommand]:
        """Streams flow unasked on PX4 (50 Hz GLOBAL_POSITION_INT on the onboard link, 5 Hz
        on a GCS link): ask for a higher position rate only (SET_MESSAGE_INTERVAL)."""
        return [link.set_message_interval(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                          position_hz, timeout_s=timeout_s)]

    def takeoff_step(self, link: Link, te: Telemetry, *, altitude_m: float,
                     home_alt_amsl_m: float, timeout_s: float) -> PendingCommand | None:
        """NAV_TAKEOFF (a switch to AUTO.TAKEOFF, altitude AMSL in param7), then arm."""
        if not self.in_mode(te, "AUTO.TAKEOFF") and not te.armed:
            return link.command_long(mav.MAV_CMD_NAV_TAKEOFF,
                                     (0.0, 0.0, 0.0, float("nan"), float("nan"), float("nan"),
                                      home_alt_amsl_m + altitude_m),
                                     label="NAV_TAKEOFF", timeout_s=timeout_s)
        if not te.armed:
            return self.arm(link, timeout_s=timeout_s)
        return None


class _ArduPilot(Flavour):
    """ArduPilot: streams by REQUEST_DATA_STREAM / SET_MESSAGE_INTERVAL (param3 = 0)."""

    def set_mode(self, link: Link, name: str, *, armed: bool,
                 timeout_s: float) -> PendingCommand:
        return link.command_long(mav.MAV_CMD_DO_SET_MODE,
                                 (float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                  float(self.modes[name])),
                                 label=f"DO_SET_MODE {name}", timeout_s=timeout_s)

    def request_streams(self, link: Link, *, position_hz: float,
                        timeout_s: float) -> list[PendingCommand]:
        """The SRx groups (ArduCopter streams nothing until asked), then the position at the
        control rate by SET_MESSAGE_INTERVAL (param3 = 0; NaN aborts 4.7 SITL)."""
        for stream, hz in ((mav.MAV_DATA_STREAM_EXTENDED_STATUS, 2),
                           (mav.MAV_DATA_STREAM_POSITION, 10),
                           (mav.MAV_DATA_STREAM_EXTRA1, 4),
                           (mav.MAV_DATA_STREAM_EXTRA2, 10)):
            link.request_data_stream(stream, hz)
        return [link.set_message_interval(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                          position_hz, timeout_s=timeout_s)]


class ArduPlane(_ArduPilot):
    """ArduPlane: GUIDED 15, LOITER 12; takeoff in TAKEOFF mode (set, then arm)."""

    name = "arduplane"
    modes = {"MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "FBWA": 5, "FBWB": 6, "CRUISE": 7,
             "AUTO": 10, "RTL": 11, "LOITER": 12, "TAKEOFF": 13, "GUIDED": 15}
    guided_mode = "GUIDED"
    safe_mode = "LOITER"
    guided_times_out = False
    GCS_SYSID_PARAMS = ("MAV_GCS_SYSID", "SYSID_MYGCS")
    """The GCS system id parameter: MAV_GCS_SYSID from 4.7, SYSID_MYGCS before (only one
    exists, and only its heartbeats feed the GCS failsafe: AUTOPILOT_FACTS)."""
    companion_params = ("FS_GCS_ENABL", "FS_LONG_ACTN", "FS_LONG_TIMEOUT", *GCS_SYSID_PARAMS)
    FS_LONG_ACTIONS = {1: "RTL", 2: "Glide", 3: "Parachute", 4: "AUTO", 5: "AUTOLAND"}
    """FS_LONG_ACTN values that leave GUIDED (0 Continue does nothing in GUIDED)."""

    def companion_failsafe(self, link: Link, *, sysid: int,
                           timeout_s: float) -> dict[str, tuple[float, int]] | None:
        """ArduPlane's GUIDED heading override never times out: a killed agent would leave
        the plane flying its last heading for ever. The GCS failsafe (``Plane::
        check_long_failsafe``: FS_GCS_ENABL 1, silence of the GCS system id's HEARTBEAT over
        FS_LONG_TIMEOUT -> ``failsafe_long_on_event``, in GUIDED the FS_LONG_ACTN) is made
        to count the agent's heartbeat: the GCS system id = the agent's (it sends as the
        vehicle's system id, component 191), FS_GCS_ENABL 1 (2, heartbeat or REMRSSI, is
        kept; 3 acts in AUTO only), FS_LONG_TIMEOUT ``timeout_s``, FS_LONG_ACTN kept when
        it already leaves GUIDED, else 1 (RTL). Another GCS's heartbeats no longer count
        meanwhile."""
        p = link.params
        gcs = next((n for n in self.GCS_SYSID_PARAMS if n in p), None)
        if gcs is None or any(n not in p for n in ("FS_GCS_ENABL", "FS_LONG_ACTN",
                                                    "FS_LONG_TIMEOUT")):
            return None
        enabled = p["FS_GCS_ENABL"][0]
        action = p["FS_LONG_ACTN"][0]
        return {gcs: (float(sysid), mav.MAV_PARAM_TYPE_INT16),
                "FS_GCS_ENABL": (enabled if enabled in (1.0, 2.0) else 1.0,
                                 mav.MAV_PARAM_TYPE_INT8),
                "FS_LONG_ACTN": (action if int(action) in self.FS_LONG_ACTIONS else 1.0,
                                 mav.MAV_PARAM_TYPE_INT8),
                "FS_LONG_TIMEOUT": (float(timeout_s), mav.MAV_PARAM_TYPE_REAL32)}

    def takeoff_step(self, link: Link, te: Telemetry, *, altitude_m: float,
                     home_alt_amsl_m: float, timeout_s: float) -> PendingCommand | None:
        """TKOFF_ALT (an INT16 parameter, sent C-cast as ArduPilot wants) = the height asked,
        confirmed by its PARAM_VALUE echo (re-sent each step until then: a lost PARAM_SET
        on a lossy link must not become a takeoff to the default 50 m), then DO_SET_MODE
        TAKEOFF, then arm; the mode is re-set if start-up undoes it (AUTOPILOT_FACTS)."""
        want = round(altitude_m)
        echo = link.params.get("TKOFF_ALT")
        if echo is None or round(echo[0]) != want:
            link.param_set("TKOFF_ALT", want, mav.MAV_PARAM_TYPE_INT16)
            return None
        if not self.in_mode(te, "TAKEOFF"):
            return self.set_mode(link, "TAKEOFF", armed=te.armed, timeout_s=timeout_s)
        if not te.armed:
            return self.arm(link, timeout_s=timeout_s)
        return None


class ArduCopter(_ArduPilot):
    """ArduCopter: GUIDED 4, LOITER 5; takeoff in GUIDED: arm, NAV_TAKEOFF."""

    name = "arducopter"
    modes = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5,
             "RTL": 6, "CIRCLE": 7, "LAND": 9, "BRAKE": 17}
    guided_mode = "GUIDED"
    safe_mode = "LOITER"

    def takeoff_step(self, link: Link, te: Telemetry, *, altitude_m: float,
                     home_alt_amsl_m: float, timeout_s: float) -> PendingCommand | None:
        if not self.in_mode(te, "GUIDED"):
            return self.set_mode(link, "GUIDED", armed=te.armed, timeout_s=timeout_s)
        if not te.armed:
            return self.arm(link, timeout_s=timeout_s)
        return link.command_long(mav.MAV_CMD_NAV_TAKEOFF,
                                 (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, altitude_m),
                                 label="NAV_TAKEOFF", timeout_s=timeout_s)


_COPTERS = frozenset({mav.MAV_TYPE_QUADROTOR, mav.MAV_TYPE_HEXAROTOR, mav.MAV_TYPE_OCTOROTOR,
                      mav.MAV_TYPE_TRICOPTER, mav.MAV_TYPE_COAXIAL, mav.MAV_TYPE_HELICOPTER,
                      mav.MAV_TYPE_DODECAROTOR, mav.MAV_TYPE_DECAROTOR})


def flavour_for(autopilot: int, mav_type: int) -> Flavour:
    """The flavour of a HEARTBEAT's (autopilot, type)."""
    if autopilot == mav.MAV_AUTOPILOT_PX4:
        return Px4()
    if autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
        if mav_type == mav.MAV_TYPE_FIXED_WING:
            return ArduPlane()
        if mav_type in _COPTERS:
            return ArduCopter()
        raise FlavourError(f"ArduPilot vehicle type {mav_type} is not supported "
                           "(ArduPlane and ArduCopter are)")
    raise FlavourError(f"autopilot {autopilot} is not supported (PX4 and ArduPilot are)")


__all__ = ["ArduCopter", "ArduPlane", "Flavour", "FlavourError", "Px4", "flavour_for"]
