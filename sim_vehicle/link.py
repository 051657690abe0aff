"""The MAVLink side of one simulated autopilot: receive dispatch, commands, telemetry.

Adapter between the wire (pymavlink message objects from :mod:`sim_vehicle.endpoint`)
and the pure :class:`~sim_vehicle.personality.Autopilot`. Conversions at this edge:

- MAVLink LOCAL_NED (north, east, down) <-> G (east, north, up);
- geodetic <-> G with pymap3d around the home point;
- heading psi = pi/2 - chi; pitch = gamma (no angle of attack); bank from the turn rate,
  ``phi = atan(v cos(gamma) (-chi_dot) / g)`` (right turn, chi decreasing, is positive).

Receive loop habits (STYLE.md): a dispatch table by message type that also names the
types ignored on purpose; a handler that raises is logged and the loop goes on; unknown
types and bad frames are logged once per kind; messages for other systems are ignored.

MAVLink 2 signing as ArduPilot (``GCS_Signing.cpp``; the checks in
:mod:`sim_vehicle.signing`): SETUP_SIGNING sets the key (refused while armed, as ArduPilot
4.5+: "Won't setup signing when armed"; an all-zero key with timestamp 0 turns signing off;
no ACK exists for it), stored in the vehicle's key store when it has one and loaded from it
at start with the timestamp 60 s ahead; once a key is set the vehicle signs everything it
sends (link id :data:`VEHICLE_LINK_ID`) and refuses unsigned or badly signed frames but the
autopilot's accept-unsigned ids. A SETUP_SIGNING that changes a key must itself pass the
check, i.e. be signed with the current key.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle import signing as sig
from sim_vehicle.dynamics import Fleet, FloatArray, clip_command, track_rates, velocity
from sim_vehicle.endpoint import Endpoint
from sim_vehicle.personality import (
    MSG_ALTITUDE,
    MSG_ATTITUDE,
    MSG_ATTITUDE_QUATERNION,
    MSG_AUTOPILOT_VERSION,
    MSG_BATTERY_STATUS,
    MSG_EKF_STATUS_REPORT,
    MSG_EXTENDED_SYS_STATE,
    MSG_GLOBAL_POSITION_INT,
    MSG_GPS_RAW_INT,
    MSG_HEARTBEAT,
    MSG_HOME_POSITION,
    MSG_LOCAL_POSITION_NED,
    MSG_ODOMETRY,
    MSG_RAW_IMU,
    MSG_SYS_STATUS,
    MSG_SYSTEM_TIME,
    MSG_VFR_HUD,
    STANDARD_GRAVITY_M_S2,
    Autopilot,
    Cmd,
    Command,
    Frame,
    MavResult,
    Setpoint,
    Severity,
)

log = logging.getLogger(__name__)

MAV_AUTOPILOT_INVALID = 8
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9

CMD_DO_SET_MODE = 176
CMD_GET_HOME_POSITION = 410
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_PROTOCOL_VERSION = 519
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520

VEHICLE_LINK_ID = 1
"""Link id of the vehicle's signed frames: ArduPilot's channel number, SITL's SERIAL1 (the
port a companion uses, 5762; SERIAL0 / channel 0 accepts unsigned frames on ArduPilot)."""

LINK_KINDS = ("onboard", "gcs")
"""Stream-rate tables of a link: PX4's onboard link (SITL port 14540 + i) or a GCS link."""

SENSORS = 1 | 2 | 4 | 8 | 32 | 1024 | 2048 | 4096 | 8192 | 32768 | 2097152
"""SYS_STATUS sensor bits: gyro, accel, mag, baro, GPS, rate/attitude/yaw/z/xy control,
motor outputs, AHRS."""
PREARM_CHECK = 0x10000000
"""MAV_SYS_STATUS_PREARM_CHECK: healthy when the vehicle would arm."""


class FleetView:
    """Telemetry inputs of all vehicles at one instant, row per vehicle.

    The derived quantities are computed on first use only, for all vehicles at once
    (vectorised), since most steps send no message that needs them.
    """

    def __init__(self, *, time_s: float, unix_time_s: float, x: FloatArray, vc: FloatArray,
                 fleet: Fleet, home: Home, attitude: FloatArray | None = None) -> None:
        self.time_s = time_s
        """Simulated time since boot, s."""
        self.unix_time_s = unix_time_s
        """Wall-clock epoch of the simulated instant, s."""
        self._x, self._vc, self._fleet, self._home = x, vc, fleet, home
        self._attitude = attitude

    @cached_property
    def attitude(self) -> list[list[float]] | None:
        """Multicopters: [roll, pitch, yaw, pitch_rate, yaw_rate] per vehicle (the tilt of
        :func:`sim_vehicle.copter.attitude`, the yaw independent of the course); ``None``
        for fixed-wing vehicles (attitude from the track state)."""
        return None if self._attitude is None else self._attitude.tolist()  # type: ignore[no-any-return]

    @cached_property
    def x(self) -> list[list[float]]:
        """States [e, n, u, v_g, gamma, chi] (G, m, m/s, rad)."""
        return self._x.tolist()  # type: ignore[no-any-return]

    @cached_property
    def vel_enu(self) -> list[list[float]]:
        """Velocity in G (eq. 2), m/s."""
        return velocity(self._x).tolist()  # type: ignore[no-any-return]

    @cached_property
    def rates(self) -> list[list[float]]:
        """[v_g_dot, gamma_dot, chi_dot] of the commands in force (eq. 3)."""
        rates = track_rates(self._x, clip_command(self._vc, self._fleet), self._fleet)
        return rates.tolist()  # type: ignore[no-any-return]

    @cached_property
    def geodetic(self) -> list[list[float]]:
        """[lat_deg, lon_deg, alt_m AMSL]."""
        return geodetic_of(self._x, self._home).tolist()  # type: ignore[no-any-return]


@dataclass(frozen=True, kw_only=True)
class Home:
    """The geodetic origin of G."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def enu(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, self.lat_deg, self.lon_deg,
                                       self.alt_m)
        return float(e), float(n), float(u)


def geodetic_of(x: FloatArray, home: Home) -> FloatArray:
    """(N, 3) [lat, lon, alt AMSL] of the positions in G (vectorised pymap3d)."""
    lat, lon, alt = pymap3d.enu2geodetic(x[:, 0], x[:, 1], x[:, 2], home.lat_deg,
                                         home.lon_deg, home.alt_m)
    return np.stack((np.asarray(lat), np.asarray(lon), np.asarray(alt)), axis=1)


def _ned_to_enu(n: float, e: float, d: float) -> tuple[float, float, float]:
    return e, n, -d


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class OnceLog:
    """Log each kind of event once (then only count it)."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.counts: dict[str, int] = {}

    def __call__(self, kind: str, text: str, level: int = logging.WARNING, *,
                 exc_info: bool = False) -> None:
        n = self.counts.get(kind, 0)
        self.counts[kind] = n + 1
        if n == 0:
            log.log(level, "%s: %s (logged once)", self.prefix, text, exc_info=exc_info)


class VehicleLink:
    """One vehicle's autopilot on the wire: owns nothing but its endpoint's traffic."""

    IGNORED = frozenset({
        "COMMAND_ACK", "MISSION_ACK", "MISSION_COUNT", "PARAM_VALUE", "SYSTEM_TIME",
        "RADIO_STATUS", "STATUSTEXT", "PING", "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE",
        "GPS_RTCM_DATA", "GPS_INJECT_DATA", "AUTOPILOT_VERSION", "FILE_TRANSFER_PROTOCOL",
        "LOG_REQUEST_LIST", "ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
        "VFR_HUD", "GPS_RAW_INT", "SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION",
        "POSITION_TARGET_LOCAL_NED", "ODOMETRY", "COMPONENT_METADATA",
    })
    """Message types a ground station or companion sends that this autopilot ignores."""

    def __init__(self, *, index: int, sysid: int, autopilot: Autopilot, endpoint: Endpoint,
                 home: Home, max_rate_hz: float, link_kind: str = "onboard",
                 signing_store: Path | None = None,
                 wall_clock: Callable[[], float] = time.time) -> None:
        if link_kind not in LINK_KINDS:
            raise ValueError(f"link kind must be one of {LINK_KINDS}, got {link_kind!r}")
        self.index = index
        self.pers = autopilot.personality
        self.link_kind = link_kind
        self.default_rates_hz = self.pers.stream_rates_hz.get(link_kind, {})
        """The streams at boot (and what interval 0 restores), message id -> Hz."""
        self.sysid = sysid
        self.ap = autopilot
        self.endpoint = endpoint
        self.home = home
        self.max_rate_hz = max_rate_hz
        self.once = OnceLog(f"vehicle {sysid}")
        self.handled = 0
        self.bad_frames = 0
        self.other_system = 0
        self.handler_errors = 0
        self._view: FleetView | None = None
        self._out: list[mav.MAVLink_message] = []
        self._pending_extra: list[mav.MAVLink_message] = []
        self._intervals: dict[int, float] = {}
        self._next_due: dict[int, float] = {}
        self._next_heartbeat = 0.0
        self._earliest = 0.0
        self._builder_table = self._builders()
        for msg_id, hz in self.default_rates_hz.items():  # both stream from boot
            self._set_interval(msg_id, 1.0 / hz, 0.0)
        self._handlers: dict[str, Callable[[mav.MAVLink_message, float], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_setpoint_global,
            "SET_ATTITUDE_TARGET": self._on_attitude_target,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "TIMESYNC": self._on_timesync,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "SETUP_SIGNING": self._on_setup_signing,
        }
        self.signing = endpoint.signing
        self.signing_store = signing_store
        """Where the key and timestamp are kept (``None``: in memory only)."""
        self.wall_clock = wall_clock
        self._accept_unsigned = (sig.ACCEPT_UNSIGNED_PX4
                                 if self.pers.autopilot == mav.MAV_AUTOPILOT_PX4
                                 else sig.ACCEPT_UNSIGNED_ARDUPILOT)
        self._signing_saved_s = 0.0
        stored = sig.load_store(signing_store) if signing_store is not None else None
        if stored is not None:
            self._activate(stored)

    # -- receive ------------------------------------------------------------

    def receive(self, now_s: float) -> None:
        """Handle every frame the endpoint has received."""
        for msg in self.endpoint.take():
            self._dispatch(msg, now_s)
        if self.signing.active and now_s - self._signing_saved_s >= sig.SAVE_EVERY_S:
            self.save_signing_timestamp(now_s)

    # -- signing ------------------------------------------------------------

    def _activate(self, stored: sig.StoredKey) -> None:
        """ArduPilot ``load_signing_key``: the stored timestamp + 60 s, raised to the
        clock's (``update_signing_timestamp`` on GPS lock); all zeros: signing off."""
        if stored.disables:
            self.signing.disable()
            return
        now = sig.timestamp_of(self.wall_clock())
        self.signing.enable(stored.secret_key, link_id=VEHICLE_LINK_ID,
                            timestamp=max(stored.timestamp + sig.RESTORE_AHEAD, now),
                            accept_unsigned=self._accept_unsigned)

    def save_signing_timestamp(self, now_s: float) -> None:
        """Keep the current timestamp in the store (every 30 s, and at exit)."""
        self._signing_saved_s = now_s
        key = self.signing.secret_key
        if self.signing_store is None or key is None:
            return
        try:
            sig.save_store(self.signing_store, sig.StoredKey(key, self.signing.timestamp))
        except OSError as exc:
            self.once("sign-save", f"cannot save the signing key store: {exc}", logging.ERROR)

    def _on_setup_signing(self, msg: mav.MAVLink_message, now_s: float) -> None:
        if self.ap.armed:
            self.ap.texts.append((Severity.WARNING, "Won't setup signing when armed"))
            return
        raw = msg.secret_key
        key = bytes(raw) if not isinstance(raw, str) else raw.encode("latin-1")
        key = (key + bytes(sig.KEY_BYTES))[:sig.KEY_BYTES]  # trailing zeros were cut
        stored = sig.StoredKey(key, int(msg.initial_timestamp) & (2**48 - 1))
        if self.signing_store is not None:
            try:
                sig.save_store(self.signing_store, stored)
            except OSError as exc:  # ArduPilot: "Failed to save signing key", no change
                self.once("sign-store", f"cannot save the signing key: {exc}", logging.ERROR)
                return
        self._activate(stored)
        self._signing_saved_s = now_s
        log.info("vehicle %d: signing %s by %d/%d", self.sysid,
                 "off" if stored.disables else "on", msg.get_srcSystem(),
                 msg.get_srcComponent())

    def signing_report(self) -> str:
        """One line: signed frames accepted and frames refused by reason."""
        s = self.signing
        refused = " ".join(f"{r}={s.refused[r]}" for r in sig.REASONS)
        return (f"vehicle {self.sysid}: signing {'on' if s.active else 'off'}: "
                f"accepted signed={s.goodsig_count} unsigned={s.accepted_unsigned}; "
                f"refused {refused}; handled={self.handled}")

    def _dispatch(self, msg: mav.MAVLink_message, now_s: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.bad_frames += 1
            reason = str(getattr(msg, "reason", ""))
            self.once("bad:" + " ".join(reason.split()[:2]), f"bad frame dropped: {reason}",
                      logging.INFO)
            return
        handler = self._handlers.get(kind)
        if handler is None:
            if kind.startswith("UNKNOWN_"):  # an id outside the dialect: one kind for all
                self.once("unknown-id", f"ignoring message ids outside the dialect ({kind})")
            elif kind not in self.IGNORED:
                self.once("unhandled:" + kind, f"ignoring unhandled message type {kind}")
            return
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.sysid):
            self.other_system += 1
            return
        try:
            handler(msg, now_s)
            self.handled += 1
        except Exception:  # a handler bug must not stop the vehicle
            self.handler_errors += 1
            self.once("error:" + kind, f"handler of {kind} raised on {msg}", logging.ERROR,
                      exc_info=True)

    def _on_heartbeat(self, msg: mav.MAVLink_message, now_s: float) -> None:
        """Every HEARTBEAT but the vehicle's own goes to the autopilot, which decides
        what keeps its link failsafe quiet (ArduPlane: the GCS system id; PX4: a GCS)."""
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if sysid == self.sysid and compid == 1:
            return
        self.ap.heartbeat_from(now_s, sysid=sysid, compid=compid, mav_type=int(msg.type),
                               autopilot=int(msg.autopilot))

    def _ack(self, msg: mav.MAVLink_message, command: int, result: int) -> None:
        self._out.append(mav.MAVLink_command_ack_message(
            command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _taken(self, msg: mav.MAVLink_message) -> bool:
        """Whether the personality handles a command so addressed; if not, answer as it
        does (PX4: FAILED for a broadcast or another component; ArduPilot: silence)."""
        ts, tc = int(msg.target_system), int(msg.target_component)
        if self.pers.takes_command(int(msg.command), ts, tc, self.sysid):
            return True
        result = self.pers.not_taken_result(int(msg.command), ts)
        self.once("cmd-not-taken", f"command {msg.command} to {ts}/{tc} not "
                  f"taken -> {'no ACK' if result is None else result.name}", logging.INFO)
        if result is not None:
            self._ack(msg, msg.command, result)
        return False

    def _on_command_long(self, msg: mav.MAVLink_message, now_s: float) -> None:
        if not self._taken(msg):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
             msg.param7)
        target = None
        if msg.command == Cmd.DO_REPOSITION and _finite(p[4], p[5]):  # lat/lon deg, alt AMSL
            alt = p[6] if math.isfinite(p[6]) else math.nan
            target = self._target_enu(p[4], p[5], alt, Frame.GLOBAL)
        self._command(msg, Command(command=msg.command, params=p, target_enu_m=target,
                                   via_int=False), now_s)

    def _on_command_int(self, msg: mav.MAVLink_message, now_s: float) -> None:
        if not self._taken(msg):
            return
        lat, lon = msg.x / 1e7, msg.y / 1e7
        p = (msg.param1, msg.param2, msg.param3, msg.param4, lat, lon, msg.z)
        target = None
        if msg.command == Cmd.DO_REPOSITION:
            target = self._target_enu(lat, lon, msg.z, msg.frame)
        self._command(msg, Command(command=msg.command, params=p, frame=msg.frame,
                                   target_enu_m=target, via_int=True), now_s)

    def _target_enu(self, lat: float, lon: float, alt: float,
                    frame: int) -> tuple[float, float, float] | None:
        if not (_finite(lat, lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
            return None
        if frame in (Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL_RELATIVE_ALT_INT,
                     Frame.GLOBAL_TERRAIN_ALT, Frame.GLOBAL_TERRAIN_ALT_INT):  # flat earth
            alt_amsl = self.home.alt_m + alt
        elif frame in (Frame.GLOBAL, Frame.GLOBAL_INT):
            alt_amsl = alt
        else:
            return None
        e, n, u = self.home.enu(lat, lon, alt_amsl if math.isfinite(alt_amsl) else
                                self.home.alt_m)
        return e, n, (u if math.isfinite(alt_amsl) else math.nan)

    def _command(self, msg: mav.MAVLink_message, cmd: Command, now_s: float) -> None:
        """Run a command; the messages it asks for go out first, then its COMMAND_ACK
        (both autopilots send MESSAGE_INTERVAL / the requested message before the ACK);
        a ``None`` result sends no ACK at all."""
        local = {
            CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
            CMD_REQUEST_MESSAGE: self._cmd_request_message,
            CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            CMD_GET_HOME_POSITION: self._cmd_home,
        }.get(cmd.command)
        result: MavResult | None
        if cmd.command == CMD_DO_SET_MODE and self.pers.acks_do_set_mode_early:
            self._ack(msg, cmd.command, MavResult.ACCEPTED)
        if local is not None:
            result = local(cmd, now_s)
        else:
            result = self.ap.command(cmd, now_s)
        self._flush_extra()
        if result is None:
            self.once(f"cmd:{cmd.command}:none", f"command {cmd.command} params "
                      f"{cmd.params}: no ACK", logging.INFO)
            return
        if result is not MavResult.ACCEPTED:
            self.once("cmd:unsupported" if result is MavResult.UNSUPPORTED else
                      f"cmd:{cmd.command}:{int(result)}",
                      f"command {cmd.command} params {cmd.params} -> {result.name}",
                      logging.INFO)
        self._ack(msg, cmd.command, result)

    def _cmd_set_interval(self, cmd: Command, now_s: float) -> MavResult:
        """SET_MESSAGE_INTERVAL: param1 message id, param2 interval (us; -1 stop, 0
        default); params 3..7 as each autopilot checks them (NaN never crashes here)."""
        refusal = self.pers.message_interval_refusal(cmd.params)
        if refusal is not None:
            return refusal
        msg_id, interval_us = cmd.params[0], cmd.params[1]
        if not _finite(msg_id, interval_us) or not 0 <= msg_id < 2**24:
            return MavResult.DENIED
        mid = int(round(msg_id))
        if mid == MSG_HEARTBEAT:  # the heartbeat stays at 1 Hz either way
            return self.pers.heartbeat_interval_result
        if mid not in self.pers.streamable or mid not in self._builder_table:
            return self.pers.unknown_message_interval_result
        interval_s = self.pers.interval_request_s(interval_us, self._default_interval_s(mid))
        self._set_interval(mid, interval_s, now_s)
        return MavResult.ACCEPTED

    def _default_interval_s(self, msg_id: int) -> float:
        """Interval of ``msg_id`` at boot on this link, s (0: not streamed)."""
        hz = self.default_rates_hz.get(msg_id, 0.0)
        return 1.0 / hz if hz > 0 else 0.0

    def _cmd_get_interval(self, cmd: Command, now_s: float) -> MavResult:
        msg_id = cmd.params[0]  # MESSAGE_INTERVAL.message_id is a uint16
        if not math.isfinite(msg_id) or not 0 <= round(msg_id) < 2**16:
            return MavResult.DENIED
        # MESSAGE_INTERVAL.interval_us: > 0 the interval in force, -1 not streamed,
        # 0 not available (a message this simulator cannot send)
        mid = int(round(msg_id))
        interval = 1.0 if mid == MSG_HEARTBEAT else self._intervals.get(mid, 0.0)
        if interval > 0:
            value = int(round(interval * 1e6))
        else:
            value = -1 if mid in self.pers.streamable else 0
        self._extra(mav.MAVLink_message_interval_message(mid, value))
        return MavResult.ACCEPTED

    def _cmd_request_message(self, cmd: Command, now_s: float) -> MavResult:
        msg_id = cmd.params[0]
        if not math.isfinite(msg_id) or not 0 <= msg_id < 2**24:
            return self.pers.unknown_request_message_result
        mid = int(round(msg_id))
        build = self._builder_table.get(mid)
        if build is None or mid not in self.pers.streamable or self._view is None:
            return self.pers.unknown_request_message_result
        self._extra(build())
        return MavResult.ACCEPTED

    def _cmd_capabilities(self, cmd: Command, now_s: float) -> MavResult:
        self._extra(self._autopilot_version())
        return MavResult.ACCEPTED

    def _cmd_home(self, cmd: Command, now_s: float) -> MavResult:
        self._extra(self._home_position())
        return MavResult.ACCEPTED

    def _extra(self, msg: mav.MAVLink_message) -> None:
        """A message a request asked for: it goes out before the COMMAND_ACK."""
        self._pending_extra.append(msg)

    def _flush_extra(self) -> None:
        self._out.extend(self._pending_extra)
        self._pending_extra = []

    def _on_set_mode(self, msg: mav.MAVLink_message, now_s: float) -> None:
        """SET_MODE (message 11). PX4 turns it into DO_SET_MODE (base mode, main and sub
        mode from custom_mode) and commander acknowledges that (176); ArduPlane 4.6+
        changes the mode and sends no ACK."""
        if self.pers.acks_set_mode_message:
            cm = int(msg.custom_mode)
            p = (float(msg.base_mode), float((cm >> 16) & 0xFF), float((cm >> 24) & 0xFF),
                 math.nan, math.nan, math.nan, math.nan)
            result = self.ap.command(Command(command=CMD_DO_SET_MODE, params=p), now_s)
            if result is not None:
                self._ack(msg, CMD_DO_SET_MODE, result)
            return
        result = self.ap.set_mode_custom(int(msg.custom_mode), now_s)
        if result is not MavResult.ACCEPTED:
            self.once(f"set-mode:{int(result)}", f"SET_MODE {msg.custom_mode} -> "
                      f"{result.name} (no ACK, as ArduPlane)", logging.INFO)

    # -- parameters ---------------------------------------------------------

    def _param_type(self, name: str) -> int:
        return int(self.ap.specs[name].mav_type)

    def _encode(self, name: str) -> tuple[float, int]:
        """(param_value, param_type) on the wire: PX4 INT32 bytewise (the int32's bytes in
        the float field), ArduPilot C-cast (the value as a float, its native type)."""
        value, ptype = self.ap.values[name], self._param_type(name)
        if ptype == MAV_PARAM_TYPE_INT32 and self.pers.int32_params_bytewise:
            as_int = max(-2**31, min(2**31 - 1, int(round(value))))
            return struct.unpack("<f", struct.pack("<i", as_int))[0], ptype
        return float(value), ptype

    def _param_value(self, name: str, index: int | None = None) -> mav.MAVLink_message:
        names = self.ap.param_names
        value, ptype = self._encode(name)
        return mav.MAVLink_param_value_message(
            name.encode(), value, ptype, len(names),
            names.index(name) if index is None else index)

    def _params_for_us(self, msg: mav.MAVLink_message) -> bool:
        ts, tc = int(msg.target_system), int(msg.target_component)
        if self.pers.params_need_exact_sysid and ts != self.sysid:
            self.once("param-broadcast", f"{msg.get_type()} to system {ts} ignored "
                      f"(needs {self.sysid})", logging.INFO)
            return False
        return tc in (0, 1)

    def _on_param_request_list(self, msg: mav.MAVLink_message, now_s: float) -> None:
        if self._params_for_us(msg):
            self._out.extend(self._param_value(n) for n in self.ap.param_names)

    def _on_param_request_read(self, msg: mav.MAVLink_message, now_s: float) -> None:
        if not self._params_for_us(msg):
            return
        names = self.ap.param_names
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._out.append(self._param_value(names[msg.param_index]))
            return
        name = _param_name(msg.param_id)
        if name in self.ap.values:
            self._out.append(self._param_value(name))

    def _on_param_set(self, msg: mav.MAVLink_message, now_s: float) -> None:
        """PARAM_SET. Unknown names and NaN / infinite values are dropped silently (no
        PARAM_VALUE). PX4: a param_type other than the parameter's is dropped silently,
        INT32 decoded bytewise; ArduPilot: the float value whatever param_type says, the
        answer's param_index -1."""
        if not self._params_for_us(msg):
            return
        name = _param_name(msg.param_id)
        if name not in self.ap.values:
            self.once("param-unknown", f"PARAM_SET of unknown parameter {name!r} dropped")
            return
        raw = float(msg.param_value)
        ptype = self._param_type(name)
        if self.pers.int32_params_bytewise:
            if int(msg.param_type) != ptype:
                self.once("param-type:" + name, f"PARAM_SET {name} type {msg.param_type} "
                          f"!= {ptype}: dropped")
                return
            if ptype == MAV_PARAM_TYPE_INT32:
                raw = float(struct.unpack("<i", struct.pack("<f", raw))[0])
        if not math.isfinite(raw):
            self.once("param-nan:" + name, f"PARAM_SET {name}={raw} dropped")
            return
        if not self.ap.set_param(name, raw):
            self.once("param-refused:" + name, f"PARAM_SET {name}={raw} refused")
        self._out.append(self._param_value(name, self.pers.param_set_reply_index))

    # -- guidance -----------------------------------------------------------

    def _on_setpoint_local(self, msg: mav.MAVLink_message, now_s: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED in a frame the autopilot takes (PX4: LOCAL_NED,
        BODY_NED with velocity / acceleration rotated by the yaw and no position;
        ArduPlane: LOCAL_OFFSET_NED, an offset from the vehicle); others are dropped."""
        if int(msg.target_component) not in (0, 1):
            return
        frame, mask = int(msg.coordinate_frame), int(msg.type_mask)
        if frame not in self.pers.setpoint_local_frames:
            self.once("sp-frame", f"SET_POSITION_TARGET_LOCAL_NED frame {frame} "
                      f"dropped (as {self.pers.key} does)")
            self.ap.setpoint_refused(now_s)
            return
        s = self._view.x[self.index] if self._view is not None else None
        body = frame in (Frame.BODY_NED, Frame.BODY_OFFSET_NED, Frame.BODY_FRD)
        psi = self._heading_rad() if (body and s is not None) else 0.0

        def vec(a: float, b: float, c: float) -> tuple[float, float, float]:
            if body:  # rotated by the yaw only: forward/right -> north/east
                a, b = a * math.cos(psi) - b * math.sin(psi), a * math.sin(psi) + b * math.cos(psi)
            return _ned_to_enu(a, b, c)

        pos = None
        if not mask & 0b111 and frame in (Frame.LOCAL_NED, Frame.LOCAL_OFFSET_NED):
            pos = vec(msg.x, msg.y, msg.z)
            if frame == Frame.LOCAL_OFFSET_NED and s is not None:
                pos = (pos[0] + s[0], pos[1] + s[1], pos[2] + s[2])
        vel = None if mask & 0b111000 == 0b111000 else vec(msg.vx, msg.vy, msg.vz)
        acc = None if mask & 0b111000000 == 0b111000000 else vec(msg.afx, msg.afy, msg.afz)
        z_up = -float(msg.z) if math.isfinite(msg.z) else None
        yaw = None if mask & 0x400 else float(msg.yaw) + (psi if body else 0.0)
        if not self.ap.setpoint(Setpoint(position_enu_m=pos, velocity_enu_m_s=vel,
                                         acceleration_enu_m_s2=acc, frame=frame,
                                         type_mask=mask, z_up_m=z_up, yaw_rad=yaw), now_s):
            self.once("sp-bad", f"setpoint ignored (non-finite or empty): {msg}")

    def _on_setpoint_global(self, msg: mav.MAVLink_message, now_s: float) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT in a frame the autopilot takes (PX4: 5, 6, 11;
        ArduPlane: the global frames); velocity and acceleration are NED."""
        if int(msg.target_component) not in (0, 1):
            return
        frame, mask = int(msg.coordinate_frame), int(msg.type_mask)
        if frame not in self.pers.setpoint_global_frames:
            self.once("spg-frame", f"SET_POSITION_TARGET_GLOBAL_INT frame {frame} "
                      f"dropped (as {self.pers.key} does)")
            self.ap.setpoint_refused(now_s)
            return
        pos = None
        if not mask & 0b111:
            pos = self._target_enu(msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt, frame)
            if pos is None:
                self.once("spg-pos", "global setpoint with an invalid position dropped")
                return
        vel = None if mask & 0b111000 == 0b111000 else _ned_to_enu(msg.vx, msg.vy, msg.vz)
        acc = None if mask & 0b111000000 == 0b111000000 else \
            _ned_to_enu(msg.afx, msg.afy, msg.afz)
        z_up = None
        if math.isfinite(msg.alt):  # above home: relative/terrain as is, AMSL minus home
            z_up = float(msg.alt) if frame in (
                Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL_RELATIVE_ALT_INT,
                Frame.GLOBAL_TERRAIN_ALT, Frame.GLOBAL_TERRAIN_ALT_INT) \
                else float(msg.alt) - self.home.alt_m
        yaw = None if mask & 0x400 else float(msg.yaw)
        if not self.ap.setpoint(Setpoint(position_enu_m=pos, velocity_enu_m_s=vel,
                                         acceleration_enu_m_s2=acc, frame=frame,
                                         type_mask=mask, z_up_m=z_up, yaw_rad=yaw), now_s):
            self.once("spg-bad", "global setpoint ignored (non-finite or empty)")

    def _on_attitude_target(self, msg: mav.MAVLink_message, now_s: float) -> None:
        """SET_ATTITUDE_TARGET (component 0 or 1): the quaternion and type_mask go to the
        autopilot (ArduPlane GUIDED rolls / pitches for a while; PX4 FW ignores it here)."""
        if int(msg.target_component) not in (0, 1):
            return
        q = (float(msg.q[0]), float(msg.q[1]), float(msg.q[2]), float(msg.q[3]))
        if not self.ap.attitude_target(q, int(msg.type_mask), now_s):
            self.once("att-bad", f"SET_ATTITUDE_TARGET ignored (non-finite or zero q): {q}")

    # -- streams ------------------------------------------------------------

    def _set_interval(self, msg_id: int, interval_s: float, now_s: float) -> None:
        if interval_s <= 0.0:
            self._intervals.pop(msg_id, None)
            self._next_due.pop(msg_id, None)
            self._update_earliest()
            return
        interval_s = max(interval_s, 1.0 / self.max_rate_hz)
        self._intervals[msg_id] = interval_s
        self._next_due[msg_id] = now_s
        self._update_earliest()

    def _on_request_data_stream(self, msg: mav.MAVLink_message, now_s: float) -> None:
        """ArduPilot: a stream group (0: all) at req_message_rate Hz, or stopped; PX4
        has no handler (ignored)."""
        if not self.pers.handles_request_data_stream:
            self.once("rds-ignored", "REQUEST_DATA_STREAM ignored (no handler, as "
                      f"{self.pers.key})", logging.INFO)
            return
        stream, rate, start = msg.req_stream_id, msg.req_message_rate, msg.start_stop
        groups = self.pers.stream_groups
        chosen = groups.values() if stream == 0 else [groups.get(stream, ())]
        for group in chosen:
            for msg_id in group:
                self._set_interval(msg_id, 1.0 / rate if (start and rate > 0) else 0.0, now_s)

    def _on_timesync(self, msg: mav.MAVLink_message, now_s: float) -> None:
        if msg.tc1 == 0:  # a request: answer with our (simulated) time in ns
            self._out.append(mav.MAVLink_timesync_message(int(now_s * 1e9), msg.ts1))

    def _on_mission_request_list(self, msg: mav.MAVLink_message, now_s: float) -> None:
        # No missions: an empty list, so QGroundControl / MAVProxy do not wait.
        self._out.append(mav.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)))

    # -- telemetry ----------------------------------------------------------

    def _builders(self) -> dict[int, Callable[[], mav.MAVLink_message]]:
        return {
            MSG_HEARTBEAT: self._heartbeat,
            MSG_SYS_STATUS: self._sys_status,
            MSG_SYSTEM_TIME: self._system_time,
            MSG_GPS_RAW_INT: self._gps_raw,
            MSG_ATTITUDE: self._attitude,
            MSG_LOCAL_POSITION_NED: self._local_position,
            MSG_GLOBAL_POSITION_INT: self._global_position,
            MSG_VFR_HUD: self._vfr_hud,
            MSG_AUTOPILOT_VERSION: self._autopilot_version,
            MSG_HOME_POSITION: self._home_position,
            MSG_EXTENDED_SYS_STATE: self._extended_sys_state,
            MSG_ATTITUDE_QUATERNION: self._attitude_quaternion,
            MSG_ALTITUDE: self._altitude,
            MSG_BATTERY_STATUS: self._battery_status,
            MSG_ODOMETRY: self._odometry,
            MSG_RAW_IMU: self._raw_imu,
            MSG_EKF_STATUS_REPORT: self._ekf_status_report,
        }

    def stagger(self, rng: np.random.Generator) -> None:
        """Spread the first send times over one interval, so vehicles do not all send in
        the same step."""
        self._next_heartbeat = float(rng.uniform(0.0, 1.0))
        for msg_id, interval in self._intervals.items():
            self._next_due[msg_id] = float(rng.uniform(0.0, interval))
        self._update_earliest()

    def next_due(self) -> float:
        """Earliest simulated time at which this vehicle has something to send."""
        return self._earliest

    def _update_earliest(self) -> None:
        self._earliest = min(self._next_due.values(), default=self._next_heartbeat)
        self._earliest = min(self._earliest, self._next_heartbeat)

    def emit(self, view: FleetView) -> None:
        """Queue the messages due at ``view.time_s`` plus status texts; then send all."""
        self._view = view
        now = view.time_s
        builders = self._builder_table
        if now >= self._next_heartbeat:
            self._out.append(self._heartbeat())
            self._next_heartbeat = max(self._next_heartbeat + 1.0, now + 0.5)
        for msg_id, due in self._next_due.items():
            if now >= due:
                self._out.append(builders[msg_id]())
                interval = self._intervals[msg_id]
                self._next_due[msg_id] = max(due + interval, now + 0.5 * interval)
        self._update_earliest()
        self.flush()

    def set_view(self, view: FleetView) -> None:
        self._view = view

    def flush(self) -> None:
        """Send queued messages and the autopilot's status texts."""
        for severity, text in self.ap.texts:
            self._out.append(mav.MAVLink_statustext_message(int(severity), text.encode()))
        self.ap.texts.clear()
        if self._out:
            self.endpoint.send(self._out)
            self._out = []

    # message builders (need self._view)

    def _v(self) -> tuple[FleetView, int]:
        assert self._view is not None
        return self._view, self.index

    def _heartbeat(self) -> mav.MAVLink_message:
        """base_mode and system_status as the autopilot fills them (personality)."""
        ap, p = self.ap, self.pers
        failsafe = bool(getattr(ap, "failsafe_active", False))
        return mav.MAVLink_heartbeat_message(
            p.vehicle_type, p.autopilot, p.heartbeat_base_mode(ap.mode, ap.armed),
            ap.custom_mode, p.heartbeat_system_status(ap.armed, ap.airborne, failsafe), 3)

    def _armable(self) -> bool:
        view, _ = self._v()
        return bool(self.ap.armable(view.time_s))

    def _sys_status(self) -> mav.MAVLink_message:
        # PREARM_CHECK present and enabled always, healthy once armable (MAVSDK's
        # health().is_armable reads the health bit)
        present = SENSORS | PREARM_CHECK
        health = present if self._armable() else SENSORS
        return mav.MAVLink_sys_status_message(present, present, health, 200, 12600, 500, 100,
                                              0, 0, 0, 0, 0, 0)

    def _system_time(self) -> mav.MAVLink_message:
        view, _ = self._v()
        return mav.MAVLink_system_time_message(int(view.unix_time_s * 1e6),
                                               int(view.time_s * 1000) & 0xFFFFFFFF)

    def _gps_raw(self) -> mav.MAVLink_message:
        view, i = self._v()
        lat, lon, alt = view.geodetic[i]
        x = view.x[i]
        v = view.vel_enu[i]
        cog = (math.degrees(math.pi / 2 - x[5]) % 360.0) * 100
        return mav.MAVLink_gps_raw_int_message(
            int(view.time_s * 1e6), 3, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 80, 120,
            int(math.hypot(v[0], v[1]) * 100), int(cog) % 36000, 12)

    def _heading_rad(self) -> float:
        """Where the nose points (MAVLink yaw): a multicopter's yaw, else the course."""
        view, i = self._v()
        att = view.attitude
        if att is not None:
            return att[i][2]
        return math.remainder(math.pi / 2 - view.x[i][5], 2 * math.pi)

    def _heading_cdeg(self) -> int:
        return int((math.degrees(self._heading_rad()) % 360.0) * 100) % 36000

    def _attitude_angles(self) -> tuple[float, float, float, float, float]:
        view, i = self._v()
        att = view.attitude
        if att is not None:  # multicopter: tilt from the acceleration, its own yaw
            a = att[i]
            return a[0], a[1], a[2], a[3], a[4]
        x, r = view.x[i], view.rates[i]
        chi_dot = r[2] if self.ap.airborne else 0.0
        # coordinated turn: tan(phi) = v cos(gamma) psi_dot / g, psi_dot = -chi_dot
        roll = math.atan(x[3] * math.cos(x[4]) * (-chi_dot) / STANDARD_GRAVITY_M_S2)
        yaw = math.remainder(math.pi / 2 - x[5], 2 * math.pi)
        return roll, x[4], yaw, r[1] if self.ap.airborne else 0.0, -chi_dot

    def _attitude(self) -> mav.MAVLink_message:
        view, _ = self._v()
        roll, pitch, yaw, pitch_rate, yaw_rate = self._attitude_angles()
        return mav.MAVLink_attitude_message(int(view.time_s * 1000) & 0xFFFFFFFF, roll, pitch,
                                            yaw, 0.0, pitch_rate, yaw_rate)

    def _local_position(self) -> mav.MAVLink_message:
        view, i = self._v()
        x, v = view.x[i], view.vel_enu[i]
        return mav.MAVLink_local_position_ned_message(
            int(view.time_s * 1000) & 0xFFFFFFFF, x[1], x[0], -x[2], v[1], v[0], -v[2])

    def _global_position(self) -> mav.MAVLink_message:
        view, i = self._v()
        lat, lon, alt = view.geodetic[i]
        x, v = view.x[i], view.vel_enu[i]
        hdg = self._heading_cdeg()
        return mav.MAVLink_global_position_int_message(
            int(view.time_s * 1000) & 0xFFFFFFFF, int(lat * 1e7), int(lon * 1e7),
            int(alt * 1000), int(x[2] * 1000), int(v[1] * 100), int(v[0] * 100),
            int(-v[2] * 100), hdg)

    def _vfr_hud(self) -> mav.MAVLink_message:
        view, i = self._v()
        lat, lon, alt = view.geodetic[i]
        x, v = view.x[i], view.vel_enu[i]
        hdg = self._heading_cdeg() // 100
        # airspeed is v_g (no wind); groundspeed is the horizontal speed v_g cos(gamma),
        # the same as GPS_RAW_INT.vel
        return mav.MAVLink_vfr_hud_message(x[3], x[3] * math.cos(x[4]), hdg,
                                           60 if self.ap.armed else 0, alt, v[2])

    def _extended_sys_state(self) -> mav.MAVLink_message:
        return mav.MAVLink_extended_sys_state_message(0, int(self.ap.landed_state))

    def _attitude_quaternion(self) -> mav.MAVLink_message:
        """ATTITUDE's Euler angles (roll phi, pitch theta, yaw psi; ZYX) as a quaternion:
        q = (c_phi c_th c_psi + s_phi s_th s_psi, s_phi c_th c_psi - c_phi s_th s_psi,
        c_phi s_th c_psi + s_phi c_th s_psi, c_phi c_th s_psi - s_phi s_th c_psi),
        half angles."""
        view, _ = self._v()
        roll, pitch, yaw, pitch_rate, yaw_rate = self._attitude_angles()
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        return mav.MAVLink_attitude_quaternion_message(
            int(view.time_s * 1000) & 0xFFFFFFFF, cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, 0.0, pitch_rate, yaw_rate, [0.0] * 4)

    def _altitude(self) -> mav.MAVLink_message:
        """ALTITUDE as GLOBAL_POSITION_INT has it: AMSL (and monotonic) = the geodetic
        altitude, local = relative = u (NED z = -u); no terrain or bottom clearance
        known (NaN / -1, as the spec allows)."""
        view, i = self._v()
        u = view.x[i][2]
        amsl = view.geodetic[i][2]
        return mav.MAVLink_altitude_message(int(view.time_s * 1e6), amsl, amsl, u, u,
                                            math.nan, -1.0)

    def _battery_status(self) -> mav.MAVLink_message:
        """A full 3S battery (12.6 V), as SYS_STATUS reports it."""
        cells = [4200, 4200, 4200] + [65535] * 7
        return mav.MAVLink_battery_status_message(0, 1, 1, 32767, cells, 500, -1, -1, 100)

    def _odometry(self) -> mav.MAVLink_message:
        """ODOMETRY in LOCAL_NED (frame 1), body-frame velocity (child frame BODY_FRD 12):
        v_body = R(q)^T v_ned with the attitude of ATTITUDE_QUATERNION."""
        view, i = self._v()
        x, v = view.x[i], view.vel_enu[i]
        q_msg = self._attitude_quaternion()
        q = [q_msg.q1, q_msg.q2, q_msg.q3, q_msg.q4]
        w, a, b, c = q
        vn, ve, vd = v[1], v[0], -v[2]
        # rotate NED -> body with the conjugate quaternion (R^T)
        r = ((1 - 2 * (b * b + c * c), 2 * (a * b + w * c), 2 * (a * c - w * b)),
             (2 * (a * b - w * c), 1 - 2 * (a * a + c * c), 2 * (b * c + w * a)),
             (2 * (a * c + w * b), 2 * (b * c - w * a), 1 - 2 * (a * a + b * b)))
        vb = [r[k][0] * vn + r[k][1] * ve + r[k][2] * vd for k in range(3)]
        return mav.MAVLink_odometry_message(
            int(view.time_s * 1e6), 1, 12, x[1], x[0], -x[2], q, vb[0], vb[1], vb[2],
            q_msg.rollspeed, q_msg.pitchspeed, q_msg.yawspeed, [math.nan] + [0.0] * 20,
            [math.nan] + [0.0] * 20, 0, 0, 100)

    def _raw_imu(self) -> mav.MAVLink_message:
        """RAW_IMU: 1 g on the z axis (level flight), raw units mg."""
        view, _ = self._v()
        return mav.MAVLink_raw_imu_message(int(view.time_s * 1e6), 0, 0, -1000, 0, 0, 0,
                                           0, 0, 0)

    def _ekf_status_report(self) -> mav.MAVLink_message:
        """EKF_STATUS_REPORT: attitude, velocity and position solutions good once the
        vehicle is armable (flags 0x33F), none before."""
        flags = 0x33F if self._armable() else 0
        return mav.MAVLink_ekf_status_report_message(flags, 0.1, 0.1, 0.1, 0.1, 0.0)

    def _home_position(self) -> mav.MAVLink_message:
        h = self.home
        view = self._view
        t = int(view.time_s * 1e6) if view is not None else 0
        return mav.MAVLink_home_position_message(
            int(h.lat_deg * 1e7), int(h.lon_deg * 1e7), int(h.alt_m * 1000), 0.0, 0.0, 0.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t)

    def _autopilot_version(self) -> mav.MAVLink_message:
        caps = self.pers.capabilities  # as each autopilot sets them
        uid = 0x5357_4100_0000_0000 | self.sysid
        return mav.MAVLink_autopilot_version_message(
            caps, self.ap.personality.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
            0, 0, uid)


def _param_name(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]
