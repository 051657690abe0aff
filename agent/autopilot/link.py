"""The MAVLink link owner: one pymavlink connection, read and written by one thread only.

:class:`Link` is polled by the runtime's loop (:meth:`Link.poll`, never blocking): a dispatch
table turns each message into telemetry (:class:`Telemetry`, ENU about the mission's home
with pymap3d), the autopilot's HEARTBEAT (mode, armed, type), COMMAND_ACK answers to
:class:`PendingCommand` s and PARAM_VALUE answers; messages it ignores on purpose are
listed, an unknown type is noted once, a handler that raises is logged and polling goes on.

Request/response: :meth:`Link.command` registers the expected COMMAND_ACK *before* sending
and returns a :class:`PendingCommand` that the caller checks on later polls
(:attr:`PendingCommand.result`, :meth:`PendingCommand.expired`); retrying is the caller's
decision (``retries``), so a refusal is reported, never silently repeated.

Heartbeats are sent by the loop (:meth:`Link.heartbeat`), so they stop when the loop stops.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from struct import error as struct_error
from typing import Any

import numpy as np
import numpy.typing as npt
import pymap3d
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.config import Home

LOG = logging.getLogger("swarmlink.agent.link")
FloatArray = npt.NDArray[np.float64]

COMPANION_COMPONENT = mav.MAV_COMP_ID_ONBOARD_COMPUTER
"""Our MAVLink component id (191); the system id is the vehicle's own."""

RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
                4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED"}


class LinkError(RuntimeError):
    """The MAVLink endpoint cannot be opened or used."""

    def __init__(self, url: str, reason: str) -> None:
        super().__init__(f"MAVLink {url}: {reason}")
        self.url = url
        self.reason = reason


@dataclass
class PendingCommand:
    """A COMMAND_LONG / COMMAND_INT waiting for its COMMAND_ACK."""

    command: int
    sent_s: float
    timeout_s: float
    label: str
    result: int | None = None
    """The ACK's result once it came (ACCEPTED 0, ...); None while waiting."""
    answered_s: float | None = None

    def expired(self, now_s: float) -> bool:
        """No answer within the timeout."""
        return self.result is None and now_s - self.sent_s > self.timeout_s

    @property
    def accepted(self) -> bool:
        return self.result is not None and self.result == int(mav.MAV_RESULT_ACCEPTED)

    def describe(self) -> str:
        what = "no answer" if self.result is None else RESULT_NAMES.get(self.result,
                                                                        str(self.result))
        return f"{self.label}: {what}"


@dataclass
class Telemetry:
    """The vehicle as its telemetry tells it (ENU m about the mission's home)."""

    position_t: float | None = None
    """When the last position arrived (the link's clock), s."""
    position_enu_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    velocity_enu_m_s: FloatArray = field(default_factory=lambda: np.zeros(3))
    acceleration_enu_m_s2: FloatArray = field(default_factory=lambda: np.zeros(3))
    """Low-passed finite difference of the velocity, m/s^2."""
    relative_alt_m: float = 0.0
    """Altitude above the autopilot's home (GLOBAL_POSITION_INT.relative_alt), m."""
    local_ned_m: FloatArray | None = None
    """LOCAL_POSITION_NED position (the autopilot's local origin), m; None until heard."""
    local_t: float | None = None
    airspeed_m_s: float | None = None
    groundspeed_m_s: float | None = None
    heartbeat_t: float | None = None
    """When the autopilot's last HEARTBEAT arrived, s."""
    autopilot: int | None = None
    """MAV_AUTOPILOT_* of the HEARTBEAT."""
    mav_type: int | None = None
    custom_mode: int = 0
    base_mode: int = 0
    system_status: int = 0
    component: int = 1
    position_times: deque[float] = field(default_factory=lambda: deque(maxlen=400))
    statustext: deque[str] = field(default_factory=lambda: deque(maxlen=50))

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    def link_quality(self, now_s: float, expected_hz: float) -> float:
        """Positions received over the last second over the rate expected, 0..1."""
        n = sum(1 for t in self.position_times if now_s - t <= 1.0)
        return float(min(1.0, n / max(expected_hz, 1e-6)))


IGNORED = frozenset({
    "ATTITUDE", "ATTITUDE_QUATERNION", "SYS_STATUS", "SYSTEM_TIME", "GPS_RAW_INT", "RAW_IMU",
    "BATTERY_STATUS", "EKF_STATUS_REPORT", "HOME_POSITION", "EXTENDED_SYS_STATE", "ALTITUDE",
    "ODOMETRY", "TIMESYNC", "MESSAGE_INTERVAL", "AUTOPILOT_VERSION", "MISSION_COUNT",
    "MISSION_CURRENT", "POSITION_TARGET_LOCAL_NED", "POSITION_TARGET_GLOBAL_INT", "BAD_DATA",
    "SCALED_IMU", "SCALED_PRESSURE", "NAV_CONTROLLER_OUTPUT", "SERVO_OUTPUT_RAW", "RC_CHANNELS",
    "POWER_STATUS", "MEMINFO", "AHRS", "AHRS2", "SIMSTATE", "HWSTATUS", "WIND", "TERRAIN_REPORT",
    "VIBRATION", "ESTIMATOR_STATUS", "UTM_GLOBAL_POSITION", "PING", "LINK_NODE_STATUS",
    "CURRENT_EVENT_SEQUENCE", "OPEN_DRONE_ID_LOCATION", "GIMBAL_DEVICE_ATTITUDE_STATUS",
})
"""Messages the agent does not need, ignored on purpose (not logged as unknown)."""


class Link:
    """One vehicle's MAVLink connection and what it has heard (module docstring)."""

    def __init__(self, url: str, *, target_system: int, home: Home,
                 clock: Callable[[], float] = time.monotonic,
                 log: logging.Logger = LOG) -> None:
        self.url = url
        self.target_system = target_system
        self.home = home
        self.clock = clock
        self.log = log
        self.telemetry = Telemetry()
        self.params: dict[str, tuple[float, float]] = {}
        """PARAM_VALUE answers: name -> (value, time)."""
        self._pending: dict[int, PendingCommand] = {}
        self._unknown: set[str] = set()
        self._handler_errors: set[str] = set()
        self._foreign: set[int] = set()
        self.frames_in = 0
        try:
            self.conn = mavutil.mavlink_connection(
                url, source_system=target_system, source_component=COMPANION_COMPONENT,
                dialect="ardupilotmega", autoreconnect=True, robust_parsing=True)
        except Exception as exc:  # pymavlink raises many kinds for a bad URL or socket
            raise LinkError(url, str(exc)) from None
        # MAVLink 2 from the first frame, explicitly (pymavlink would otherwise start in
        # MAVLink 1 and switch by setting an environment variable when it hears a v2 frame)
        self.conn.mav = mav.MAVLink(self.conn, srcSystem=target_system,
                                    srcComponent=COMPANION_COMPONENT)
        self.conn.mav.robust_parsing = True
        self.conn.WIRE_PROTOCOL_VERSION = "2.0"
        self.conn.first_byte = False
        self.mav = self.conn.mav
        self._dispatch: dict[str, Callable[[Any, float], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "GLOBAL_POSITION_INT": self._on_global_position,
            "LOCAL_POSITION_NED": self._on_local_position,
            "VFR_HUD": self._on_vfr_hud,
            "COMMAND_ACK": self._on_command_ack,
            "PARAM_VALUE": self._on_param_value,
            "STATUSTEXT": self._on_statustext,
        }

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass

    # ------------------------------------------------------------------ receiving

    def poll(self, max_messages: int = 2000) -> int:
        """Handle every message waiting (never blocks); returns how many were read."""
        n = 0
        while n < max_messages:
            try:
                msg = self.conn.recv_msg()
            except (OSError, ValueError, IndexError, TypeError, struct_error) as exc:
                self.log.debug("link: receive error: %s", exc)
                break
            if msg is None:
                break
            n += 1
            self._handle(msg)
        return n

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        self.frames_in += 1
        if msg.get_srcSystem() != self.target_system:
            src = msg.get_srcSystem()
            if src not in self._foreign:
                self._foreign.add(src)
                self.log.info("link: ignoring messages from system %d (the vehicle is %d)",
                              src, self.target_system)
            return
        handler = self._dispatch.get(kind)
        if handler is None:
            if kind not in IGNORED and kind not in self._unknown:
                self._unknown.add(kind)
                self.log.debug("link: not handling %s (noted once)", kind)
            return
        try:
            handler(msg, self.clock())
        except Exception as exc:  # a bad message must not stop the loop
            if kind not in self._handler_errors:
                self._handler_errors.add(kind)
                self.log.warning("link: %s handler failed: %r (further ones not logged)",
                                 kind, exc)

    def _on_heartbeat(self, msg: Any, now: float) -> None:
        if msg.type in (mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER) or \
                msg.autopilot == mav.MAV_AUTOPILOT_INVALID:
            return  # another companion or a ground station on the same system id
        te = self.telemetry
        te.heartbeat_t = now
        te.autopilot = int(msg.autopilot)
        te.mav_type = int(msg.type)
        te.custom_mode = int(msg.custom_mode)
        te.base_mode = int(msg.base_mode)
        te.system_status = int(msg.system_status)
        te.component = int(msg.get_srcComponent())

    def _on_global_position(self, msg: Any, now: float) -> None:
        lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
        if not (abs(lat) <= 90 and abs(lon) <= 180 and abs(alt) < 1e5) or (
                msg.lat == 0 and msg.lon == 0):
            return  # no fix yet (PX4 and ArduPilot send zeros)
        h = self.home
        e, n, u = pymap3d.geodetic2enu(lat, lon, alt, h.lat_deg, h.lon_deg, h.alt_m)
        vel = np.array([msg.vy, msg.vx, -msg.vz], dtype=np.float64) * 0.01  # NED cm/s -> ENU
        pos = np.array([e, n, u], dtype=np.float64)
        if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
            return
        te = self.telemetry
        if te.position_t is not None and now - te.position_t > 1e-3:
            raw = (vel - te.velocity_enu_m_s) / (now - te.position_t)
            k = min(1.0, (now - te.position_t) / 0.2)  # 0.2 s low-pass
            te.acceleration_enu_m_s2 = te.acceleration_enu_m_s2 + k * (
                np.clip(raw, -100, 100) - te.acceleration_enu_m_s2)
        te.position_enu_m, te.velocity_enu_m_s = pos, vel
        te.relative_alt_m = msg.relative_alt * 1e-3
        te.position_t = now
        te.position_times.append(now)

    def _on_local_position(self, msg: Any, now: float) -> None:
        p = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
        if np.isfinite(p).all():
            self.telemetry.local_ned_m = p
            self.telemetry.local_t = now

    def _on_vfr_hud(self, msg: Any, now: float) -> None:
        if math.isfinite(msg.airspeed) and math.isfinite(msg.groundspeed):
            self.telemetry.airspeed_m_s = float(msg.airspeed)
            self.telemetry.groundspeed_m_s = float(msg.groundspeed)

    def _on_command_ack(self, msg: Any, now: float) -> None:
        if msg.target_system not in (0, self.target_system):
            return
        pend = self._pending.get(int(msg.command))
        if pend is None or pend.result is not None:
            return  # a second verdict (PX4 answers DO_SET_MODE twice) or not ours
        pend.result = int(msg.result)
        pend.answered_s = now
        if msg.result == mav.MAV_RESULT_IN_PROGRESS:
            pend.result = None  # keep waiting for the final answer
        else:
            del self._pending[int(msg.command)]

    def _on_param_value(self, msg: Any, now: float) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        name = name.rstrip("\x00")
        value = float(msg.param_value)
        if self.telemetry.autopilot == mav.MAV_AUTOPILOT_PX4 and msg.param_type in (
                mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_UINT32):
            # PX4 carries integer parameters bytewise in the float (param_value's bits)
            raw = struct.pack("<f", msg.param_value)
            value = float(struct.unpack(
                "<i" if msg.param_type == mav.MAV_PARAM_TYPE_INT32 else "<I", raw)[0])
        if math.isfinite(value):
            self.params[name] = (value, now)

    def _on_statustext(self, msg: Any, now: float) -> None:
        text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
        self.telemetry.statustext.append(text.rstrip("\x00"))

    # ------------------------------------------------------------------ sending

    def heartbeat(self) -> None:
        """HEARTBEAT as an onboard controller (sent by the control loop at 1 Hz)."""
        self.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID,
                                0, 0, mav.MAV_STATE_ACTIVE)

    @property
    def target_component(self) -> int:
        return self.telemetry.component

    def _register(self, command: int, label: str, timeout_s: float) -> PendingCommand:
        pend = PendingCommand(command, self.clock(), timeout_s, label)
        self._pending[command] = pend  # registered before the command leaves
        return pend

    def command_long(self, command: int, params: tuple[float, ...], *, label: str,
                     timeout_s: float) -> PendingCommand:
        """COMMAND_LONG with the ACK registered first; unused parameters are 0."""
        p = tuple(params) + (0.0,) * (7 - len(params))
        pend = self._register(command, label, timeout_s)
        self.mav.command_long_send(self.target_system, self.target_component, command, 0, *p)
        return pend

    def command_int(self, command: int, *, frame: int, p1: float = 0.0, p2: float = 0.0,
                    p3: float = 0.0, p4: float = 0.0, x: int = 0, y: int = 0, z: float = 0.0,
                    label: str, timeout_s: float) -> PendingCommand:
        pend = self._register(command, label, timeout_s)
        self.mav.command_int_send(self.target_system, self.target_component, frame, command,
                                  0, 0, p1, p2, p3, p4, x, y, z)
        return pend

    def set_message_interval(self, message_id: int, rate_hz: float, *,
                             timeout_s: float) -> PendingCommand:
        """SET_MESSAGE_INTERVAL with param3 = 0 (the response target: never NaN, which
        aborts ArduPilot 4.7 SITL; 4.6+ denies any other value) and the rest 0."""
        return self.command_long(mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                                 (float(message_id), 1e6 / rate_hz, 0.0, 0.0, 0.0, 0.0, 0.0),
                                 label=f"SET_MESSAGE_INTERVAL {message_id}",
                                 timeout_s=timeout_s)

    def request_data_stream(self, stream_id: int, rate_hz: int) -> None:
        """REQUEST_DATA_STREAM (ArduPilot's SRx groups; no ACK exists for it)."""
        self.mav.request_data_stream_send(self.target_system, self.target_component,
                                          stream_id, rate_hz, 1)

    def set_mode_message(self, custom_mode: int) -> None:
        """The SET_MODE message (ArduPilot 4.6+ sends no ACK for it: confirm from HEARTBEAT)."""
        self.mav.set_mode_send(self.target_system, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                               custom_mode)

    def param_set(self, name: str, value: float, param_type: int) -> None:
        self.mav.param_set_send(self.target_system, self.target_component, name.encode(),
                                float(value), param_type)

    def param_request(self, name: str) -> None:
        self.mav.param_request_read_send(self.target_system, self.target_component,
                                         name.encode(), -1)

    def position_target_local_ned(self, *, type_mask: int, position_ned: FloatArray,
                                  velocity_ned: FloatArray, accel_ned: FloatArray,
                                  yaw_rad: float, time_boot_ms: int) -> None:
        self.mav.set_position_target_local_ned_send(
            time_boot_ms & 0xFFFFFFFF, self.target_system, self.target_component,
            mav.MAV_FRAME_LOCAL_NED, type_mask, *(float(x) for x in position_ned),
            *(float(x) for x in velocity_ned), *(float(x) for x in accel_ned),
            float(yaw_rad), 0.0)


__all__ = ["COMPANION_COMPONENT", "Link", "LinkError", "PendingCommand", "Telemetry"]
