"""Conformance harness: one autopilot target per test, simulated or a user's real SITL.

A :class:`Target` is a fresh vehicle plus a pymavlink ground-station client on the
transport the real autopilot uses (PX4: UDP, the onboard link of SITL port 14540 + N;
ArduPilot: TCP, SERIAL0 on 5760 + 10 K). The same test body runs against

- ``kind="sim"``: ``swarm-sim`` as a subprocess on free ports, sped up (``speedup``,
  default :data:`SIM_SPEEDUP`), always stopped afterwards (also when the test fails);
- ``kind="real"``: the user's SITL binary, named by ``SWARMLINK_PX4_SITL`` (the ``px4``
  binary of a ``px4_sitl_default`` build; SIH airframe ``sihsim_airplane``) or
  ``SWARMLINK_ARDUPILOT_SITL`` (``arduplane``); see README, "Conformance suite and real
  SITL". Real targets carry the pytest marker ``real_sitl`` and are deselected by default.

Use it through the fixtures of ``tests/conftest.py``::

    def test_something(px4_target: Target) -> None:         # PX4, sim (+ real)
        t = px4_target
        t.wait_armable()                                     # SYS_STATUS PREARM_CHECK
        t.set_mode("AUTO.LOITER")                            # confirmed from HEARTBEAT
        assert t.command_long(400, 1, 0) == 0                # first COMMAND_ACK result
        assert t.command_acks(400, 2) == []                  # all ACKs in a window

    def test_other(target_factory) -> None:                  # any combination
        t = target_factory("ardupilot", firmware="4.6")
        t.airborne("GUIDED")                                 # in the air, in GUIDED

Times: ``timeout_s`` arguments are wall seconds; :meth:`Target.sleep`,
:meth:`Target.wall` and :meth:`Target.rate_hz` take simulated seconds and divide by the
speed-up (rates are measured on the vehicle's own clock, time_boot_ms). Every message
received is kept in :attr:`Target.received` and queued for :meth:`Target.wait_for`; the
queue can hold old messages after a sleep, so pass ``fresh=True`` for a current reading.
:meth:`Target.command_long` returns the first ACK's result and keeps what came before it
(a requested message) queued; :meth:`Target.command_acks` returns all ACK results in a
window (``[]``: none, PX4 may answer twice).
The client sends a GCS HEARTBEAT (system 255) once a second while it polls, as a ground
station does; set :attr:`Target.auto_heartbeat` to False to stop it.
"""

from __future__ import annotations

import json
import math
import os
import random
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.personality import ArduCopter, ArduPlane, Personality, Px4
from tests.sim_fixtures import PORT_RANGE, free_port_block, kill_process_group, sim_process

GCS_SYSID = 255
GCS_COMPID = 190
NAN = math.nan
SIM_SPEEDUP = 5.0
"""Simulated seconds per wall second of a sim target (a real SITL: ``SWARMLINK_SITL_SPEEDUP``,
default 1 for PX4, whose offboard-loss timer runs on the wall clock, and 1 for ArduPilot)."""
PREARM_CHECK = mav.MAV_SYS_STATUS_PREARM_CHECK
SAFETY_ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED
ENV_BINARY = {"px4": "SWARMLINK_PX4_SITL", "ardupilot": "SWARMLINK_ARDUPILOT_SITL",
              "arducopter": "SWARMLINK_ARDUCOPTER_SITL"}
SIM_PERSONALITY = {"px4": "px4", "ardupilot": "ardupilot-plane", "arducopter": "ardupilot-copter"}
ARDUPILOT = ("ardupilot", "arducopter")
"""The targets that talk as ArduPilot (TCP SITL, custom modes as numbers)."""
HOME = (47.397742, 8.545594, 488.0)
"""Where sims and real SITLs are placed (PX4 SITL's default Zurich home)."""


class MavClient:
    """A ground station (system 255, component 190) on UDP or TCP, parsing MAVLink 2.

    UDP: bound to a local port (where the autopilot sends), answering the sender of the
    first datagram. TCP: connected to the autopilot's server port. Each UDP datagram is
    parsed on its own; TCP as one stream.
    """

    def __init__(self, *, udp_port: int | None = None,
                 tcp: tuple[str, int] | None = None, connect_timeout_s: float = 30.0) -> None:
        self.mav = mav.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.remote: tuple[str, int] | None = None
        self.tcp = tcp is not None
        if tcp is not None:
            end = time.monotonic() + connect_timeout_s
            while True:
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                try:
                    s.connect(tcp)
                    break
                except OSError:
                    s.close()
                    if time.monotonic() > end:
                        raise AssertionError(f"no TCP server on {tcp} within "
                                             f"{connect_timeout_s} s") from None
                    time.sleep(0.1)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.sock = s
            self._stream = mav.MAVLink(None)
            self._stream.robust_parsing = True
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
            self.sock.bind(("127.0.0.1", udp_port or 0))
        self.sock.settimeout(0.02)

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: mav.MAVLink_message) -> None:
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.tcp:
            self.sock.sendall(buf)
        elif self.remote is not None:
            self.sock.sendto(buf, self.remote)

    def read(self) -> list[mav.MAVLink_message]:
        """What one read returns (possibly nothing)."""
        try:
            if self.tcp:
                data = self.sock.recv(65536)
                if not data:
                    raise AssertionError("the autopilot closed the TCP connection")
                msgs = self._stream.parse_buffer(data) or []
            else:
                data, addr = self.sock.recvfrom(65535)
                if self.remote is None:
                    self.remote = addr
                parser = mav.MAVLink(None)
                parser.robust_parsing = True
                msgs = parser.parse_buffer(data) or []
        except (TimeoutError, BlockingIOError):
            return []
        return [m for m in msgs if m.get_type() != "BAD_DATA"]


def _free_instance(ports: Callable[[int], list[tuple[int, int]]], count: int) -> int:
    """An instance number whose ports (``ports(n)``: (port, SOCK_*) pairs) are free now."""
    order = list(range(count))
    random.Random(os.getpid() ^ time.time_ns()).shuffle(order)
    for n in order:
        ok = True
        for port, kind in ports(n):
            s = socket.socket(socket.AF_INET, kind)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                ok = False
            finally:
                s.close()
        if ok:
            return n
    raise RuntimeError("no free SITL instance")


class Target:
    """One fresh autopilot and a client to it; started on first use, closed by the fixture.

    ``autopilot`` is ``"px4"``, ``"ardupilot"`` (ArduPlane) or ``"arducopter"``;
    ``firmware`` (ArduPlane) ``"4.6"`` or ``"4.7"``; ``kind`` ``"sim"`` or ``"real"``.
    ``sim_args`` are extra ``swarm-sim`` arguments; ``vehicle`` are extra keys of the sim's
    init-file vehicle (see
    :mod:`sim_vehicle.scenario`), e.g. ``{"params": {"COM_OF_LOSS_T": 2}}``.
    """

    def __init__(self, autopilot: str, *, kind: str = "sim", firmware: str = "4.7",
                 speedup: float | None = None, sim_args: tuple[str, ...] = (),
                 vehicle: dict[str, Any] | None = None, sysid: int | None = None) -> None:
        if autopilot not in ENV_BINARY or kind not in ("sim", "real") or \
                firmware not in ("4.6", "4.7"):
            raise ValueError(f"bad target {autopilot!r} {kind!r} {firmware!r}")
        self.autopilot = autopilot
        self.kind = kind
        self.firmware = firmware
        if speedup is None:
            speedup = SIM_SPEEDUP if kind == "sim" else \
                float(os.environ.get("SWARMLINK_SITL_SPEEDUP", "1"))
        self.speedup = speedup
        self.sim_args = sim_args
        self.vehicle = dict(vehicle or {})
        self.want_sysid = sysid
        """A real ArduPilot SITL's MAV_SYSID (``--sysid``; PX4 SITL instance N is N + 1)."""
        self.personality: Personality = {"px4": Px4, "ardupilot": ArduPlane,
                                         "arducopter": ArduCopter}[autopilot]()
        self.auto_heartbeat = True
        self.received: list[mav.MAVLink_message] = []
        self._unseen: list[mav.MAVLink_message] = []
        self._sysid: int | None = None
        self._client: MavClient | None = None
        self._stack = ExitStack()
        self._last_hb = -math.inf
        self.started_airborne = False
        self.log_path: Path | None = None
        """The real SITL's console log (kind ``real``)."""
        self.process: subprocess.Popen[bytes] | None = None
        """The real SITL process (kind ``real``; its process group is killed on close)."""

    # -- life cycle ---------------------------------------------------------

    def start(self, *, airborne: bool = False) -> None:
        """Start the vehicle (parked at home, disarmed; a sim may start ``airborne``)."""
        if self._client is not None:
            return
        try:
            if self.kind == "sim":
                self._start_sim(airborne)
            else:
                self._start_real()
            self.started_airborne = airborne and self.kind == "sim"
            hb = self.wait_for("HEARTBEAT", lambda m: m.get_srcComponent() == 1
                               and m.autopilot != mav.MAV_AUTOPILOT_INVALID, timeout_s=60.0,
                               any_system=True)
            self._sysid = hb.get_srcSystem()
        except BaseException:
            self.close()
            raise

    def _tmpdir(self) -> Path:
        d = Path(tempfile.mkdtemp(prefix="swarmlink-conf-"))
        self._stack.callback(shutil.rmtree, d, True)
        return d

    def _start_sim(self, airborne: bool) -> None:
        args = ["--personality", SIM_PERSONALITY[self.autopilot], "--speedup",
                f"{self.speedup:g}", "--home", ",".join(f"{v}" for v in HOME)]
        if self.autopilot in ARDUPILOT:
            args += ["--firmware", self.firmware]
        veh: dict[str, Any] = {"position_m": [0.0, 0.0, 100.0 if airborne else 0.0],
                               "airborne": airborne}
        if not airborne:
            veh["chi_rad"] = math.pi / 2
        veh.update(self.vehicle)
        init = self._tmpdir() / "init.json"
        init.write_text(json.dumps({"vehicles": [veh]}))
        args += ["--init", str(init), *self.sim_args]
        if self.autopilot == "px4":  # the sim sends to us, as PX4 SITL sends to 14540 + N
            client = MavClient(udp_port=self._bind_udp_block())
            self._stack.callback(client.close)
            self._stack.enter_context(sim_process(
                ["--mavlink", f"udpout:127.0.0.1:{client.port}", *args]))
        else:  # ArduPilot SITL: a TCP server
            port = free_port_block(1, socket.SOCK_STREAM)
            self._stack.enter_context(sim_process(
                ["--mavlink", f"tcpin:127.0.0.1:{port}", *args]))
            client = MavClient(tcp=("127.0.0.1", port))
            self._stack.callback(client.close)
        self._client = client

    @staticmethod
    def _bind_udp_block() -> int:
        rng = random.Random(os.getpid() ^ time.time_ns())
        for _ in range(200):
            port = rng.randrange(*PORT_RANGE)
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind(("127.0.0.1", port))
                return port
            except OSError:
                continue
            finally:
                s.close()
        raise RuntimeError("no free UDP port")

    def _start_real(self) -> None:
        var = ENV_BINARY[self.autopilot]
        binary = os.environ.get(var)
        if not binary or not Path(binary).is_file():
            raise AssertionError(f"real_sitl target needs {var} to name the SITL binary "
                                 f"(got {binary!r}); see README, 'Conformance suite and "
                                 f"real SITL'")
        work = self._tmpdir()
        env = dict(os.environ)
        if self.autopilot == "px4":
            # instance N: PX4 sends the onboard link from 14580 + N to 14540 + N, sysid N+1
            n = _free_instance(lambda n: [(14540 + n, socket.SOCK_DGRAM),
                                          (14580 + n, socket.SOCK_DGRAM),
                                          (18570 + n, socket.SOCK_DGRAM)], 10)
            client = MavClient(udp_port=14540 + n)
            self._stack.callback(client.close)
            etc = os.environ.get("SWARMLINK_PX4_ETC") or str(Path(binary).resolve().parents[1]
                                                            / "etc")
            env.update(PX4_SIM_MODEL="sihsim_airplane", PX4_SIM_SPEED_FACTOR=f"{self.speedup:g}",
                       PX4_HOME_LAT=str(HOME[0]), PX4_HOME_LON=str(HOME[1]),
                       PX4_HOME_ALT=str(HOME[2]))
            cmd = [binary, "-i", str(n), "-d", etc]
        else:
            k = _free_instance(lambda k: [(5760 + 10 * k + d, socket.SOCK_STREAM)
                                          for d in (0, 2, 3)], 20)
            copter = self.autopilot == "arducopter"
            defaults = os.environ.get("SWARMLINK_ARDUCOPTER_DEFAULTS" if copter
                                      else "SWARMLINK_ARDUPILOT_DEFAULTS")
            if not defaults:  # build/sitl/bin/arduplane -> Tools/autotest/default_params
                guess = Path(binary).resolve().parents[3] / "Tools/autotest/default_params" \
                    / ("copter.parm" if copter else "plane.parm")
                defaults = str(guess) if guess.is_file() else ""
            model = "+" if copter else "plane"  # AUTOPILOT_FACTS: ArduCopter --model +
            cmd = [binary, "--model", model, "--speedup", f"{self.speedup:g}", "-I", str(k),
                   "-w", "--home", ",".join(f"{v}" for v in HOME) + ",0"]
            if defaults:
                cmd += ["--defaults", defaults]
            if self.want_sysid is not None:
                cmd += ["--sysid", str(self.want_sysid)]
        self.log_path = work / "sitl.log"
        log = self.log_path.open("w")
        self._stack.callback(log.close)
        proc = subprocess.Popen(cmd, cwd=work, env=env, stdin=subprocess.DEVNULL, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
        self._stack.callback(self._stop_process, proc)
        self.process = proc
        if self.autopilot in ARDUPILOT:
            client = MavClient(tcp=("127.0.0.1", 5760 + 10 * k), connect_timeout_s=60.0)
            self._stack.callback(client.close)
        self._client = client

    @staticmethod
    def _stop_process(proc: subprocess.Popen[bytes]) -> None:
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGINT)
                proc.wait(timeout=5)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                pass
        kill_process_group(proc)

    def close(self) -> None:
        """Stop the vehicle process and close the client (idempotent)."""
        self._client = None
        self._stack.close()

    # -- the client ---------------------------------------------------------

    @property
    def client(self) -> MavClient:
        if self._client is None:
            self.start()
        assert self._client is not None
        return self._client

    @property
    def sysid(self) -> int:
        """The vehicle's MAVLink system id (from its first HEARTBEAT)."""
        if self._sysid is None:
            self.start()
        assert self._sysid is not None
        return self._sysid

    def send(self, msg: mav.MAVLink_message) -> None:
        self.client.send(msg)

    def heartbeat(self) -> None:
        """A GCS HEARTBEAT (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID) from system 255."""
        self.client.send(mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        self._last_hb = time.monotonic()

    def poll(self, duration_s: float = 0.0) -> list[mav.MAVLink_message]:
        """Receive for ``duration_s`` wall seconds (at least one read); keep everything."""
        client = self.client
        out: list[mav.MAVLink_message] = []
        end = time.monotonic() + duration_s
        while True:
            if self.auto_heartbeat and time.monotonic() - self._last_hb >= 1.0 and \
                    (client.tcp or client.remote is not None):
                self.heartbeat()
            out.extend(client.read())
            if time.monotonic() >= end:
                break
        self.received.extend(out)
        self._unseen.extend(out)
        return out

    def clear(self) -> None:
        """Forget everything received so far (what is waiting is read first)."""
        self.poll(0.0)
        self.received.clear()
        self._unseen.clear()

    def wait_for(self, kind: str, pred: Callable[[Any], bool] = lambda m: True,
                 timeout_s: float = 10.0, *, any_system: bool = False,
                 fresh: bool = False) -> Any:
        """The next message of type ``kind`` from the vehicle (system id, unless
        ``any_system``) that satisfies ``pred``; AssertionError after ``timeout_s``.

        Messages are queued from the last read on, so after a :meth:`sleep` the next one
        may be old: ``fresh=True`` first drops what is queued (a current reading)."""
        if fresh:
            self.poll(0.0)
            self._unseen.clear()
        end = time.monotonic() + timeout_s
        while True:
            while self._unseen:
                m = self._unseen.pop(0)
                if m.get_type() == kind and (any_system or m.get_srcSystem() == self._sysid) \
                        and pred(m):
                    return m
            if time.monotonic() >= end:
                break
            self.poll(0.02)
        raise AssertionError(f"no {kind} within {timeout_s} s")

    def sleep(self, sim_s: float) -> None:
        """Keep receiving for ``sim_s`` simulated seconds."""
        self.poll(sim_s / self.speedup)

    def wall(self, sim_s: float, margin_s: float = 2.0) -> float:
        """Wall-clock timeout for something that takes ``sim_s`` simulated seconds."""
        return sim_s / self.speedup + margin_s

    def rate_hz(self, kind: str, sim_s: float) -> float:
        """Rate of ``kind`` over the next ``sim_s`` simulated seconds, measured on the
        vehicle's clock (time_boot_ms, or time_usec), so wall-clock jitter does not count."""
        return self.rates_hz((kind,), sim_s)[kind]

    def rates_hz(self, kinds: tuple[str, ...], sim_s: float) -> dict[str, float]:
        """:meth:`rate_hz` of each of ``kinds``, all over the same ``sim_s`` window."""
        self.poll(0.0)
        start = len(self.received)
        self.sleep(sim_s)
        out = {}
        for kind in kinds:
            stamps = sorted({int(m.time_boot_ms if hasattr(m, "time_boot_ms")
                                 else m.time_usec // 1000)
                             for m in self.received[start:]
                             if m.get_type() == kind and m.get_srcSystem() == self.sysid})
            if len(stamps) < 3:
                out[kind] = 0.0 if not stamps else 1.0 / max(sim_s, 1e-9)
            else:
                out[kind] = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)
        return out

    # -- commands -----------------------------------------------------------

    def _target(self, target: int | None) -> int:
        return self.sysid if target is None else target

    def send_command_long(self, command: int, *params: float, target: int | None = None,
                          component: int = 1) -> None:
        """COMMAND_LONG with the missing params NaN (as MAVSDK sends them)."""
        p = list(params) + [NAN] * (7 - len(params))
        self.send(mav.MAVLink_command_long_message(self._target(target), component, command,
                                                   0, *p))

    def _wait_ack(self, command: int, start: int, timeout_s: float) -> int:
        """The first ACK for ``command``; what arrived before it (since ``start``, e.g. the
        message a request asked for) stays queued for :meth:`wait_for`."""
        ack = self.wait_for("COMMAND_ACK", lambda m: m.command == command, timeout_s)
        before = [m for m in self.received[start:] if m is not ack]
        after = self._unseen
        queued = {id(m) for m in after}
        self._unseen = [m for m in before if id(m) not in queued] + after
        return int(ack.result)

    def command_long(self, command: int, *params: float, target: int | None = None,
                     component: int = 1, timeout_s: float = 5.0) -> int:
        """Send COMMAND_LONG, return the first COMMAND_ACK result for it (messages that
        came before the ACK stay queued for :meth:`wait_for`)."""
        self.poll(0.0)
        self._unseen = [m for m in self._unseen if not _is_ack(m, command)]
        start = len(self.received)
        self.send_command_long(command, *params, target=target, component=component)
        return self._wait_ack(command, start, timeout_s)

    def send_command_int(self, command: int, frame: int, p1: float = 0.0, p2: float = 0.0,
                         p3: float = 0.0, p4: float = 0.0, x: int = 0, y: int = 0,
                         z: float = 0.0, *, target: int | None = None,
                         component: int = 1) -> None:
        self.send(mav.MAVLink_command_int_message(self._target(target), component, frame,
                                                  command, 0, 0, p1, p2, p3, p4, x, y, z))

    def command_int(self, command: int, frame: int, p1: float = 0.0, p2: float = 0.0,
                    p3: float = 0.0, p4: float = 0.0, x: int = 0, y: int = 0, z: float = 0.0,
                    *, target: int | None = None, component: int = 1,
                    timeout_s: float = 5.0) -> int:
        """Send COMMAND_INT, return the first COMMAND_ACK result for it."""
        self.poll(0.0)
        self._unseen = [m for m in self._unseen if not _is_ack(m, command)]
        start = len(self.received)
        self.send_command_int(command, frame, p1, p2, p3, p4, x, y, z, target=target,
                              component=component)
        return self._wait_ack(command, start, timeout_s)

    def command_acks(self, command: int, *params: float, window_s: float = 1.5,
                     target: int | None = None, component: int = 1) -> list[int]:
        """Send COMMAND_LONG and return every ACK result for it within ``window_s`` wall
        seconds (``[]``: no ACK; PX4 may answer DO_SET_MODE twice)."""
        self.poll(0.0)
        start = len(self.received)
        self.send_command_long(command, *params, target=target, component=component)
        self.poll(window_s)
        return [int(m.result) for m in self.received[start:] if _is_ack(m, command)
                and m.get_srcSystem() == self.sysid]

    def acks_after(self, start: int, command: int) -> list[int]:
        """ACK results for ``command`` in :attr:`received` from index ``start`` on."""
        return [int(m.result) for m in self.received[start:] if _is_ack(m, command)
                and m.get_srcSystem() == self.sysid]

    # -- parameters ---------------------------------------------------------

    def param_set(self, name: str, value: float, param_type: int = mav.MAV_PARAM_TYPE_REAL32,
                  *, target: int | None = None, timeout_s: float = 3.0) -> Any:
        """PARAM_SET; the PARAM_VALUE answer for ``name``, or None if none came."""
        self.send(mav.MAVLink_param_set_message(self._target(target), 1, name.encode(),
                                                value, param_type))
        try:
            return self.wait_for("PARAM_VALUE", lambda m: m.param_id == name, timeout_s)
        except AssertionError:
            return None

    def param_get(self, name: str, *, target: int | None = None,
                  timeout_s: float = 3.0) -> Any:
        """PARAM_REQUEST_READ by name; the PARAM_VALUE answer, or None."""
        self.send(mav.MAVLink_param_request_read_message(self._target(target), 1,
                                                         name.encode(), -1))
        try:
            return self.wait_for("PARAM_VALUE", lambda m: m.param_id == name, timeout_s)
        except AssertionError:
            return None

    # -- reaching states, as a real autopilot gets there -----------------------

    def heartbeat_msg(self, pred: Callable[[Any], bool] = lambda m: True,
                      timeout_s: float = 5.0, *, fresh: bool = False) -> Any:
        """The next vehicle HEARTBEAT (component 1) satisfying ``pred``."""
        return self.wait_for("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and pred(m),
                             timeout_s, fresh=fresh)

    def custom_mode(self, name: str) -> int:
        """HEARTBEAT.custom_mode of the mode called ``name`` (PX4 or ArduPlane names)."""
        return self.personality.mode_by_name(name).custom_mode

    def mode_name(self, custom_mode: int) -> str | None:
        m = self.personality.mode_from_custom(custom_mode)
        return None if m is None else m.name

    def wait_armable(self, timeout_s: float = 90.0) -> Any:
        """Wait for SYS_STATUS with the PREARM_CHECK bit present, enabled and healthy
        (what MAVSDK's ``health().is_armable`` reads); returns that SYS_STATUS."""
        return self.wait_for(
            "SYS_STATUS",
            lambda m: all(f & PREARM_CHECK for f in (
                m.onboard_control_sensors_present, m.onboard_control_sensors_enabled,
                m.onboard_control_sensors_health)), timeout_s)

    def do_set_mode_params(self, name: str) -> tuple[float, float, float]:
        """DO_SET_MODE param1..3 for ``name``: PX4 main/sub mode, ArduPilot custom mode."""
        cm = self.custom_mode(name)
        if self.autopilot == "px4":
            return 1.0, float((cm >> 16) & 0xFF), float((cm >> 24) & 0xFF)
        return 1.0, float(cm), 0.0

    def set_mode(self, name: str, timeout_s: float = 10.0) -> list[int]:
        """DO_SET_MODE, repeated each second until HEARTBEAT shows the mode (real
        ArduPilot undoes early mode changes); returns the ACK results seen."""
        want = self.custom_mode(name)
        self.poll(0.0)
        start = len(self.received)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.send_command_long(176, *self.do_set_mode_params(name))
            try:
                self.heartbeat_msg(lambda m: m.custom_mode == want,
                                   timeout_s=min(1.0, max(0.0, end - time.monotonic())))
                return self.acks_after(start, 176)
            except AssertionError:
                continue
        raise AssertionError(f"mode {name} not reached within {timeout_s} s "
                             f"(ACKs {self.acks_after(start, 176)})")

    def arm(self, timeout_s: float = 90.0) -> None:
        """COMPONENT_ARM_DISARM(1), retried every 2 s while refused (EKFs settle), until
        HEARTBEAT shows SAFETY_ARMED."""
        self.poll(0.0)
        start = len(self.received)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.send_command_long(400, 1.0, 0.0)
            try:
                self.heartbeat_msg(lambda m: m.base_mode & SAFETY_ARMED,
                                   timeout_s=min(2.0, max(0.0, end - time.monotonic())))
                return
            except AssertionError:
                continue
        raise AssertionError(f"not armed within {timeout_s} s "
                             f"(ACKs {self.acks_after(start, 400)})")

    def relative_alt_m(self, timeout_s: float = 5.0) -> float:
        """Altitude above home from the next GLOBAL_POSITION_INT, m."""
        return float(self.wait_for("GLOBAL_POSITION_INT", timeout_s=timeout_s, fresh=True)
                     .relative_alt) / 1000.0

    def airborne(self, mode: str | None = None, timeout_s: float = 180.0) -> None:
        """Get the vehicle into the air, then into ``mode`` (default: the hold mode).

        A sim target not yet started starts airborne (armed, in the hold mode, 100 m
        above home). Otherwise, as on the real autopilot (AUTOPILOT_FACTS): ArduPlane
        TAKEOFF, arm, climb to TKOFF_ALT; PX4 arm, NAV_TAKEOFF, runway takeoff ending
        in AUTO.LOITER.
        """
        if self._client is None and self.kind == "sim":
            self.start(airborne=True)
        else:
            end = time.monotonic() + timeout_s
            self.wait_armable(timeout_s)
            if self.autopilot == "ardupilot":
                self.set_mode("TAKEOFF")
                self.arm(max(1.0, end - time.monotonic()))
                while self.relative_alt_m(30.0) < 45.0:  # TKOFF_ALT 50 m
                    if time.monotonic() > end:
                        raise AssertionError("takeoff did not reach 45 m")
            else:
                self.arm(max(1.0, end - time.monotonic()))
                self.command_long(22, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
                self.heartbeat_msg(lambda m: m.custom_mode == self.custom_mode("AUTO.LOITER"),
                                   max(1.0, end - time.monotonic()))
        if mode is not None:
            self.set_mode(mode)


def _is_ack(m: mav.MAVLink_message, command: int) -> bool:
    return m.get_type() == "COMMAND_ACK" and m.command == command
