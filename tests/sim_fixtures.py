"""Helpers for the simulator tests: free ports, the simulator as a subprocess, a small
pymavlink UDP client. Imported explicitly by ``tests/test_sim_*.py``."""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs.launcher import PORT_RANGE as LAUNCHER_PORT_RANGE
from gcs.launcher import free_port_block as launcher_free_port_block

REPO = Path(__file__).resolve().parents[1]
GCS_SYSID = 255
NAN = math.nan


PORT_RANGE = LAUNCHER_PORT_RANGE
"""Where test ports are probed: below the Linux ephemeral range (32768-60999), so a
port found free is not handed out by the kernel to some other socket a moment later."""


def free_port_block(n: int, kind: int = socket.SOCK_DGRAM) -> int:
    """First of ``n`` consecutive loopback ports that are free now (UDP by default, or
    TCP): :func:`gcs.launcher.free_port_block`, the product's one probe (random base per
    process, so parallel pytest-xdist workers do not pick the same block). Where the
    test's own client can bind first, use :func:`client_block` instead (no window at all).
    """
    return launcher_free_port_block(n, kind)


class SimProcess:
    """``python -m sim_vehicle ...`` in its own process group; see :func:`sim_process`."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.proc = proc
        self.stderr = ""
        """The simulator's log, available after the context has exited cleanly."""


@contextmanager
def sim_process(args: Sequence[str], *, cwd: Path | None = None) -> Iterator[SimProcess]:
    """Start the simulator, wait for its ready line, and always stop it afterwards.

    On exit it sends SIGINT and checks the clean exit code 0; if the process hangs, the
    whole process group is killed.
    """
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle", *args], cwd=cwd or REPO,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if not line.startswith("swarm-sim:"):
            proc.kill()
            _, log = proc.communicate(timeout=5)
            raise AssertionError(f"simulator did not start: {line!r} {log}")
        sim = SimProcess(proc)
        err: list[str] = []
        drain = threading.Thread(target=lambda: err.extend(proc.stderr or ()), daemon=True)
        drain.start()  # a full stderr pipe must never block the simulator
        yield sim
        if proc.poll() is not None:
            drain.join(timeout=5)
            raise AssertionError(f"simulator died: rc={proc.returncode} {''.join(err)[-2000:]}")
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=10)
        drain.join(timeout=5)
        sim.stderr = "".join(err)
        assert rc == 0, f"simulator exit code {rc} on SIGINT: {sim.stderr[-2000:]}"
    finally:
        kill_process_group(proc)


def kill_process_group(proc: subprocess.Popen[Any]) -> None:
    """SIGKILL the process group of ``proc`` (started with ``start_new_session``) if it
    still runs, and reap it."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=5)


async def until(gen: Any, pred: Callable[[Any], bool], timeout_s: float) -> Any:
    """The first item of the async iterator ``gen`` (a MAVSDK ``subscribe_*`` stream)
    satisfying ``pred``, within ``timeout_s`` wall seconds (else TimeoutError)."""
    async def first() -> Any:
        async for item in gen:
            if pred(item):
                return item
        raise AssertionError("the stream ended")
    return await asyncio.wait_for(first(), timeout_s)


def reap_demo(proc: subprocess.Popen[Any], pids: Sequence[int]) -> None:
    """After a ``swarm-gcs demo`` test, pass or fail: its process group SIGKILLed if it
    still runs, and every pid it printed (its own children's groups) that is still
    alive."""
    from gcs.launcher import pid_alive

    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)
    for p in pids:
        if pid_alive(p):
            os.kill(p, signal.SIGKILL)


def write_init(path: Path, vehicles: list[dict[str, Any]]) -> Path:
    path.write_text(json.dumps({"vehicles": vehicles}))
    return path


class Client:
    """A ground station on UDP: listens where a ``udpout`` simulator sends (or sends to a
    ``udpin`` one); parses per datagram; sends as system 255, component 190."""

    def __init__(self, port: int | None = None, *, remote: tuple[str, int] | None = None,
                 sysid: int = GCS_SYSID) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        self.sock.bind(("127.0.0.1", port or 0))
        self.sock.settimeout(0.05)
        self.mav = mav.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.remote = remote
        self.received: list[mav.MAVLink_message] = []
        self._unseen: list[mav.MAVLink_message] = []

    @property
    def port(self) -> int:
        """The local port this client is bound to (where a ``udpout`` simulator sends)."""
        return int(self.sock.getsockname()[1])

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def clear(self) -> None:
        """Forget everything received so far (read what is waiting first)."""
        self.poll(0.0)
        self.received.clear()
        self._unseen.clear()

    def send(self, msg: mav.MAVLink_message) -> None:
        assert self.remote is not None, "no simulator address known yet"
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(bytes(buf), self.remote)

    def send_raw(self, data: bytes) -> None:
        assert self.remote is not None
        self.sock.sendto(data, self.remote)

    def poll(self, duration_s: float = 0.0) -> list[mav.MAVLink_message]:
        """Receive for ``duration_s`` (at least one read); everything received is kept in
        :attr:`received`, and queued for :meth:`wait_for`."""
        out: list[mav.MAVLink_message] = []
        end = time.monotonic() + duration_s
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError):
                if time.monotonic() >= end:
                    break
                continue
            if self.remote is None:
                self.remote = addr
            parser = mav.MAVLink(None)
            parser.robust_parsing = True
            out.extend(m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA")
            if time.monotonic() >= end:
                break
        self.received.extend(out)
        self._unseen.extend(out)
        return out

    def wait_for(self, kind: str, pred: Callable[[Any], bool] = lambda m: True,
                 timeout_s: float = 10.0) -> Any:
        """The next received message of type ``kind`` that satisfies ``pred``."""
        end = time.monotonic() + timeout_s
        while True:
            while self._unseen:
                m = self._unseen.pop(0)
                if m.get_type() == kind and pred(m):
                    return m
            if time.monotonic() >= end:
                break
            self.poll(0.05)
        raise AssertionError(f"no {kind} within {timeout_s} s")

    def _ack_result(self, command: int, start: int, timeout_s: float) -> int:
        """The first ACK for ``command``; messages that came before it since ``start``
        (what a request asked for: real autopilots send it before the ACK) stay queued."""
        ack = self.wait_for("COMMAND_ACK", lambda m: m.command == command, timeout_s)
        queued = {id(m) for m in self._unseen}
        self._unseen = [m for m in self.received[start:] if m is not ack
                        and id(m) not in queued] + self._unseen
        return int(ack.result)

    def command_long(self, command: int, *params: float, target: int = 1,
                     timeout_s: float = 5.0) -> int:
        """Send COMMAND_LONG (missing params NaN) and return the ACK's result."""
        p = list(params) + [NAN] * (7 - len(params))
        self.poll(0.0)
        start = len(self.received)
        self.send(mav.MAVLink_command_long_message(target, 1, command, 0, *p))
        return self._ack_result(command, start, timeout_s)

    def command_acks(self, command: int, *params: float, target: int = 1,
                     window_s: float = 1.5) -> list[int]:
        """Send COMMAND_LONG (missing params NaN) and return every ACK result for it within
        ``window_s`` wall seconds (PX4 1.16 answers DO_SET_MODE twice: ACCEPTED at once,
        then commander's verdict; ``[]``: no ACK)."""
        p = list(params) + [NAN] * (7 - len(params))
        self.poll(0.0)
        start = len(self.received)
        self.send(mav.MAVLink_command_long_message(target, 1, command, 0, *p))
        self.poll(window_s)
        acks = [m for m in self.received[start:]
                if m.get_type() == "COMMAND_ACK" and m.command == command]
        self._unseen = [m for m in self._unseen if not any(m is a for a in acks)]
        return [int(a.result) for a in acks]

    def command_int(self, command: int, frame: int, p1: float = 0.0, p2: float = 0.0,
                    p3: float = 0.0, p4: float = 0.0, x: int = 0, y: int = 0, z: float = 0.0,
                    target: int = 1, timeout_s: float = 5.0) -> int:
        self.poll(0.0)
        start = len(self.received)
        self.send(mav.MAVLink_command_int_message(target, 1, frame, command, 0, 0, p1, p2, p3,
                                                  p4, x, y, z))
        return self._ack_result(command, start, timeout_s)

    def heartbeat(self) -> None:
        self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID,
                                                0, 0, 0, 3))

    def param_set(self, name: str, value: float, target: int = 1) -> float:
        self.send(mav.MAVLink_param_set_message(target, 1, name.encode(), value,
                                                mav.MAV_PARAM_TYPE_REAL32))
        pv = self.wait_for("PARAM_VALUE", lambda m: m.param_id == name)
        return float(pv.param_value)


def client_block(n: int) -> list[Client]:
    """``n`` clients bound to consecutive ports, bound before the simulator starts, so
    no other process can take the ports in between; ``[0].port`` is the block's base."""
    import random

    rng = random.Random(os.getpid() ^ time.time_ns())
    for _ in range(200):
        base = rng.randrange(PORT_RANGE[0], PORT_RANGE[1] - n)
        clients: list[Client] = []
        try:
            for i in range(n):
                clients.append(Client(base + i))
            return clients
        except OSError:
            for c in clients:
                c.close()
    raise RuntimeError("no free port block")
