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

MAVLink 2 signing (``signing_key``; the checks of :mod:`sim_vehicle.signing`, the MAVLink C
library's): every frame sent is signed with link id :data:`AGENT_LINK_ID`; a frame from the
autopilot that is unsigned, badly signed or replayed is dropped before dispatch (RADIO_STATUS
excepted, as the autopilots accept it from a radio) and counted in :attr:`Link.signing`
(``refused`` by reason). :func:`provision_signing` gives an autopilot its key.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from struct import error as struct_error
from typing import Any

import numpy as np
import numpy.typing as npt
import pymap3d
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.config import ConfigError, Home, MissionConfig, Vehicle
from sim_vehicle import signing as sig

LOG = logging.getLogger("swarmlink.agent.link")
FloatArray = npt.NDArray[np.float64]

COMPANION_COMPONENT = mav.MAV_COMP_ID_ONBOARD_COMPUTER
"""Our MAVLink component id (191); the system id is the vehicle's own."""

AGENT_LINK_ID = 191
"""Link id of the agent's signed frames (streams are told apart by link id, system and
component: the companion's component id keeps it distinct from a ground station's)."""
ACCEPT_UNSIGNED_FROM_AUTOPILOT = frozenset({mav.MAVLINK_MSG_ID_RADIO_STATUS})
"""Unsigned frames the agent still takes when signing: a telemetry radio's status."""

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


class SampleClock:
    """When a position was *valid* on the link's clock, from the autopilot's own stamp.

    A message is stamped when the autopilot sends it (``time_boot_ms``) and read when the
    agent's loop next polls the socket: 0-20 ms later at 50 Hz, more when the process was
    starved. Taken as valid when read, every vehicle's position is late by its own read
    delay, which differs between vehicles and between ticks: at 100 m/s each 10 ms is 1 m of
    noise on the law's input and on the states every other vehicle uses. The sample time is
    ``recv - (o - min o)`` with o = recv - boot over the last ``window_s``: the fastest
    delivery of the window is taken as the transport's latency, every slower one is
    corrected by how much later it came. The correction is at most ``max_correction_s`` (a
    simulator lagging the wall clock by more is not a read delay). A stamp that does not
    advance (repeated, a reboot, the wrap after 49 days) says nothing about the delay: that
    sample counts as valid when read and the window starts afresh. An autopilot whose clock
    runs fast (a simulator's speed-up) leaves every sample the window's fastest, so the
    sample time is the arrival time, as without this."""

    def __init__(self, window_s: float = 2.0, max_correction_s: float = 0.25) -> None:
        self.window_s = window_s
        self.max_correction_s = max_correction_s
        self._offsets: deque[tuple[float, float]] = deque()
        """(recv, offset) with increasing offsets: the sliding window's minimum first."""
        self._last_boot: float | None = None

    def sample_time(self, boot_s: float, recv_s: float) -> float:
        """The time on the link's clock at which the sample stamped ``boot_s`` (the
        autopilot's clock) and read at ``recv_s`` was valid (<= ``recv_s``)."""
        if not math.isfinite(boot_s) or not math.isfinite(recv_s):
            return recv_s
        q = self._offsets
        if self._last_boot is not None and boot_s <= self._last_boot:
            q.clear()
        self._last_boot = boot_s
        off = recv_s - boot_s
        while q and q[-1][1] >= off:
            q.pop()
        q.append((recv_s, off))
        while q[0][0] < recv_s - self.window_s:
            q.popleft()
        return recv_s - min(off - q[0][1], self.max_correction_s)


@dataclass
class Telemetry:
    """The vehicle as its telemetry tells it (ENU m about the mission's home)."""

    position_t: float | None = None
    """When the last position arrived (the link's clock), s: what staleness is judged by."""
    position_sample_t: float | None = None
    """When it was valid (the link's clock, from its ``time_boot_ms``:
    :class:`SampleClock`), s <= ``position_t``: what it is carried on from."""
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
                 log: logging.Logger = LOG, signing_key: bytes | None = None) -> None:
        self.url = url
        self.target_system = target_system
        self.home = home
        self.clock = clock
        self.log = log
        self.telemetry = Telemetry()
        self.sample_clock = SampleClock()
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
        self.conn.mav = sig.SignedMAVLink(self.conn, srcSystem=target_system,
                                          srcComponent=COMPANION_COMPONENT)
        self.conn.mav.robust_parsing = True
        self.conn.WIRE_PROTOCOL_VERSION = "2.0"
        self.conn.first_byte = False
        self.mav = self.conn.mav
        self.signing: sig.Signing = self.mav.signing
        """Signing state: ``refused`` frames by reason, ``goodsig_count`` accepted."""
        if signing_key is not None:
            self.enable_signing(signing_key)
        self._dispatch: dict[str, Callable[[Any, float], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "GLOBAL_POSITION_INT": self._on_global_position,
            "LOCAL_POSITION_NED": self._on_local_position,
            "VFR_HUD": self._on_vfr_hud,
            "COMMAND_ACK": self._on_command_ack,
            "PARAM_VALUE": self._on_param_value,
            "STATUSTEXT": self._on_statustext,
        }

    def enable_signing(self, key: bytes) -> None:
        """Sign from now on, and take only signed frames from the autopilot."""
        self.signing.enable(key, link_id=AGENT_LINK_ID, timestamp=sig.timestamp_of(time.time()),
                            accept_unsigned=ACCEPT_UNSIGNED_FROM_AUTOPILOT)

    def close(self) -> None:
        s = self.signing
        if s.active:
            refused = " ".join(f"{r}={s.refused[r]}" for r in sig.REASONS)
            self.log.log(logging.WARNING if s.refused else logging.INFO,
                         "link: signing: accepted signed=%d; refused %s", s.goodsig_count,
                         refused)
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
        at = self.sample_clock.sample_time(msg.time_boot_ms * 1e-3, now)
        if te.position_sample_t is not None and at - te.position_sample_t > 1e-3:
            dt = at - te.position_sample_t
            raw = (vel - te.velocity_enu_m_s) / dt
            k = min(1.0, dt / 0.2)  # 0.2 s low-pass
            te.acceleration_enu_m_s2 = te.acceleration_enu_m_s2 + k * (
                np.clip(raw, -100, 100) - te.acceleration_enu_m_s2)
        te.position_enu_m, te.velocity_enu_m_s = pos, vel
        te.relative_alt_m = msg.relative_alt * 1e-3
        te.position_t, te.position_sample_t = now, at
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


def vehicle_signing_key(cfg: MissionConfig, vehicle: Vehicle, config_path: str | Path,
                        *, warn: Callable[[str], None] = LOG.warning) -> bytes | None:
    """The vehicle's key from its ``signing_key_file`` (relative to the config file), or
    None without one; ConfigError (key path, reason) when it cannot be used, ``warn`` when
    the file is readable by others."""
    if vehicle.signing_key_file is None:
        return None
    where = f"vehicles[{cfg.vehicles.index(vehicle)}].signing_key_file"
    path = Path(config_path).parent / Path(vehicle.signing_key_file).expanduser()
    try:
        key, warning = sig.read_key_file(path)
    except sig.SigningError as exc:
        raise ConfigError(where, str(exc)) from None
    if warning is not None:
        warn(f"{where}: {warning}")
    return key


@dataclass
class ProvisionResult:
    """What :func:`provision_signing` found."""

    ok: bool
    detail: str
    unsigned_refused: bool | None = None
    """Whether an unsigned command went unanswered afterwards (None: not tried)."""


def provision_signing(link: Link, key: bytes, *, timeout_s: float = 10.0,
                      sleep: Callable[[float], None] = time.sleep) -> ProvisionResult:
    """SETUP_SIGNING to the autopilot, then check a signed exchange and that an unsigned
    command goes unanswered.

    The SETUP_SIGNING frame is signed with the new key: an autopilot without a key takes any
    frame, one keyed with the same key takes it too, one keyed with another refuses it
    (change it over USB, or with the old key). No ACK exists for SETUP_SIGNING, so success
    is a COMMAND_ACK to a signed REQUEST_MESSAGE (AUTOPILOT_VERSION), which the link only
    delivers when it carries a good signature from the autopilot.
    """
    def wait(pred: Callable[[], bool], span_s: float) -> bool:
        end = time.monotonic() + span_s
        while time.monotonic() < end:
            link.poll()
            if pred():
                return True
            sleep(0.02)
        return False

    if not wait(lambda: link.telemetry.heartbeat_t is not None, timeout_s):
        return ProvisionResult(False, f"no HEARTBEAT from system {link.target_system}")
    texts = len(link.telemetry.statustext)
    link.enable_signing(key)
    # our own timestamp: the autopilot starts 60 s past it (ArduPilot load_signing_key), so
    # our next frames, newer than it, pass the new-stream window; a later one would not
    link.mav.setup_signing_send(link.target_system, link.target_component, list(key),
                                link.signing.timestamp)
    pend = link.command_long(mav.MAV_CMD_REQUEST_MESSAGE,
                             (float(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION),),
                             label="REQUEST_MESSAGE AUTOPILOT_VERSION", timeout_s=timeout_s)
    wait(lambda: pend.result is not None, timeout_s)
    said = [t for t in list(link.telemetry.statustext)[texts:] if "sign" in t.lower()]
    if pend.result is None:
        why = said[0] if said else ("no signed answer: the autopilot may hold another key, "
                                    "not support signing, or be armed")
        return ProvisionResult(False, f"key not confirmed: {why}")
    # an unsigned command must now go unanswered (ArduPilot's channel 0 / USB takes it)
    plain = mav.MAVLink(None, srcSystem=link.target_system, srcComponent=COMPANION_COMPONENT)
    msg = plain.command_long_encode(link.target_system, link.target_component,
                                    mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                    float(mav.MAVLINK_MSG_ID_HOME_POSITION), 0, 0, 0, 0, 0, 0)
    probe = link._register(mav.MAV_CMD_REQUEST_MESSAGE, "unsigned probe", 1.5)
    link.conn.write(msg.pack(plain))
    answered = wait(lambda: probe.result is not None, 1.5)
    link._pending.pop(mav.MAV_CMD_REQUEST_MESSAGE, None)
    return ProvisionResult(True, f"signed exchange confirmed ({RESULT_NAMES.get(pend.result)})",
                           unsigned_refused=not answered)


__all__ = ["ACCEPT_UNSIGNED_FROM_AUTOPILOT", "AGENT_LINK_ID", "COMPANION_COMPONENT", "Link",
           "LinkError", "PendingCommand", "ProvisionResult", "Telemetry", "provision_signing",
           "vehicle_signing_key"]
