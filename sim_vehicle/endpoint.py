"""One MAVLink endpoint per simulated vehicle: the socket, framing and parsing.

Connection URLs use pymavlink's forms:

- ``udpout:HOST:PORT`` — send to a client listening there (as PX4 SITL does); replies
  from anywhere are accepted;
- ``udpin:HOST:PORT`` — listen there and answer the last sender of a valid frame (one
  with a good CRC, for this vehicle or broadcast; garbage never takes the link; nothing
  is sent before a client has spoken);
- ``tcpin:HOST:PORT`` — TCP server (as ArduPilot SITL does); every connected client gets
  every frame.

UDP is parsed per datagram with a fresh parser, so a truncated or corrupt datagram can
never swallow the start of the next one; TCP is parsed per connection as a stream. The
endpoint owns its sockets: nothing else reads or writes them. Frames out are packed with
the vehicle's one :class:`MAVLink` instance (its system id, component 1, its sequence).

Signing (:mod:`sim_vehicle.signing`): every parser and the packer of one endpoint share its
:attr:`Endpoint.signing` state, so a vehicle's streams and timestamps are one table for all
its clients (as ArduPilot shares ``signing_streams`` between its channels); a frame refused
by it comes out as a bad-data record and never takes a ``udpin`` link.
"""

from __future__ import annotations

import logging
import selectors
import socket
import struct
from collections.abc import Iterable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.signing import SignedMAVLink, Signing

log = logging.getLogger(__name__)

RECV_BUFFER_BYTES = 4 * 1024 * 1024
"""Requested SO_RCVBUF, so bursts of setpoints are not dropped by the kernel."""
TCP_PENDING_MAX_BYTES = 1024 * 1024
MAX_DATAGRAM_BYTES = 1200
"""Frames sent in the same step share datagrams up to this size (as PX4 does); every
MAVLink client parses several frames per datagram."""
"""A TCP client that lets this much output pile up is disconnected."""


class EndpointError(ValueError):
    """A connection URL that cannot be used."""

    def __init__(self, url: str, reason: str) -> None:
        super().__init__(f"bad MAVLink URL {url!r}: {reason}")
        self.url = url
        self.reason = reason


@dataclass(frozen=True)
class EndpointUrl:
    """A parsed connection URL."""

    kind: str
    """``udpout``, ``udpin`` or ``tcpin``."""
    host: str
    """Host name or address."""
    port: int
    """Port of vehicle 0; vehicle i uses ``port + i``."""

    @classmethod
    def parse(cls, url: str) -> EndpointUrl:
        parts = url.split(":")
        if len(parts) != 3 or parts[0] not in ("udpout", "udpin", "tcpin"):
            raise EndpointError(url, "expected udpout:HOST:PORT, udpin:HOST:PORT or "
                                     "tcpin:HOST:PORT")
        try:
            port = int(parts[2])
        except ValueError:
            raise EndpointError(url, "port is not a number") from None
        if not 0 < port < 65536:
            raise EndpointError(url, "port out of range")
        return cls(parts[0], parts[1] or "0.0.0.0", port)

    def for_vehicle(self, i: int) -> EndpointUrl:
        if self.port + i > 65535:
            raise EndpointError(str(self), f"port {self.port + i} of vehicle {i} out of range")
        return EndpointUrl(self.kind, self.host, self.port + i)

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


Frames = list[mav.MAVLink_message]


def _parser(signing: Signing | None = None) -> mav.MAVLink:
    p = SignedMAVLink(None, signing=signing)
    p.robust_parsing = True  # bad frames come back as MAVLink_bad_data, never raise
    return p


def parse_datagram(data: bytes, signing: Signing | None = None) -> Frames:
    """All messages (and bad-data records) in one datagram, parsed on their own (checked
    against ``signing`` when it holds a key)."""
    return _parse_into(_parser(signing), data)


def _parse_into(parser: mav.MAVLink, data: bytes) -> Frames:
    try:
        return parser.parse_buffer(data) or []
    except Exception as exc:  # pymavlink raising on hostile input: drop the rest
        bad = mav.MAVLink_bad_data(bytearray(data[:16]), f"parser error: {exc}")
        parser.buf = bytearray()
        parser.buf_index = 0
        return [bad]


class Endpoint:
    """The MAVLink link of one vehicle: owns the socket(s), parses input, packs output."""

    def __init__(self, url: EndpointUrl, sysid: int) -> None:
        self.url = url
        self.sysid = sysid
        self.signing = Signing()
        """The vehicle's signing state (inactive until a key is set)."""
        self.packer = SignedMAVLink(None, srcSystem=sysid, srcComponent=1,
                                    signing=self.signing)
        self.inbox: Frames = []
        self.sent = 0
        self.send_errors = 0
        self.pack_errors = 0
        self._peer: tuple[str, int] | None = None
        self._clients: dict[socket.socket, tuple[mav.MAVLink, bytearray]] = {}
        self._selector: selectors.BaseSelector | None = None
        family = socket.SOCK_STREAM if url.kind == "tcpin" else socket.SOCK_DGRAM
        self.sock = socket.socket(socket.AF_INET, family)
        try:
            if url.kind == "tcpin":  # restart without TIME_WAIT trouble; never for UDP,
                # where Linux would let two simulators share one port silently
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if url.kind == "udpout":
                self.sock.bind(("0.0.0.0", 0))
                self._peer = (socket.gethostbyname(url.host), url.port)
            else:
                self.sock.bind((url.host, url.port))
            if url.kind == "tcpin":
                self.sock.listen(4)
            else:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
            self.sock.setblocking(False)
        except OSError as exc:
            self.sock.close()
            raise EndpointError(str(url), str(exc)) from exc

    def attach(self, selector: selectors.BaseSelector) -> None:
        """Let the server's selector watch this endpoint's sockets (it never reads them)."""
        self._selector = selector
        selector.register(self.sock, selectors.EVENT_READ, self)

    def on_readable(self, sock: socket.socket) -> None:
        """Read what is available on ``sock`` into :attr:`inbox`."""
        if self.url.kind == "tcpin":
            if sock is self.sock:
                self._accept()
            else:
                self._read_client(sock)
            return
        for _ in range(256):  # bounded: the step loop must go on under a flood
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable of an earlier udpout send, etc.
                return
            frames = parse_datagram(data, self.signing)
            if self.url.kind == "udpin" and self._speaks_to_us(frames):
                self._peer = addr  # only a real client takes the link, never garbage
            self.inbox.extend(frames)

    def _speaks_to_us(self, frames: Frames) -> bool:
        """Whether a datagram holds a frame with a valid CRC for this vehicle or for all.

        Bad-CRC, truncated and unknown-id frames (whose CRC cannot be checked) do not
        count, nor frames addressed to another system id.
        """
        for m in frames:
            kind = m.get_type()
            if kind == "BAD_DATA" or kind.startswith("UNKNOWN_"):
                continue
            target = getattr(m, "target_system", 0)
            if target in (0, self.sysid):
                return True
        return False

    def _accept(self) -> None:
        try:
            conn, addr = self.sock.accept()
        except OSError:
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._clients[conn] = (_parser(self.signing), bytearray())
        if self._selector is not None:
            self._selector.register(conn, selectors.EVENT_READ, self)
        log.info("%s: client %s connected", self.url, addr)

    def _drop(self, conn: socket.socket) -> None:
        if self._selector is not None:
            try:
                self._selector.unregister(conn)
            except (KeyError, ValueError):
                pass
        self._clients.pop(conn, None)
        conn.close()

    def _read_client(self, conn: socket.socket) -> None:
        try:
            data = conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(conn)
            return
        parser, _ = self._clients[conn]
        self.inbox.extend(_parse_into(parser, data))

    def take(self) -> Frames:
        """The frames received since the last call."""
        out, self.inbox = self.inbox, []
        return out

    def send(self, messages: Iterable[mav.MAVLink_message]) -> None:
        """Pack messages with the vehicle's sequence and send them, several per datagram."""
        chunk = bytearray()
        for msg in messages:
            try:
                buf = msg.pack(self.packer)
            except (struct.error, TypeError, ValueError) as exc:  # a field out of range:
                self.pack_errors += 1  # drop that message, never the vehicle
                log.error("%s: cannot pack %s: %s", self.url, msg.get_type(), exc)
                continue
            self.packer.seq = (self.packer.seq + 1) % 256
            self.sent += 1
            if chunk and len(chunk) + len(buf) > MAX_DATAGRAM_BYTES:
                self._send_bytes(bytes(chunk))
                chunk.clear()
            chunk.extend(buf)
        if chunk:
            self._send_bytes(bytes(chunk))

    def _send_bytes(self, buf: bytes) -> None:
        if self.url.kind == "tcpin":
            for conn, (_, pending) in list(self._clients.items()):
                pending.extend(buf)
                self._flush(conn, pending)
            return
        if self._peer is None:
            return
        try:
            self.sock.sendto(buf, self._peer)
        except OSError:  # nobody listening (ICMP refused), buffer full: drop like UDP does
            self.send_errors += 1

    def _flush(self, conn: socket.socket, pending: bytearray) -> None:
        try:
            n = conn.send(pending)
            del pending[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._drop(conn)
            return
        if len(pending) > TCP_PENDING_MAX_BYTES:
            log.warning("%s: TCP client not reading, disconnected", self.url)
            self._drop(conn)

    @property
    def connected(self) -> bool:
        return self._peer is not None or bool(self._clients)

    def close(self) -> None:
        for conn in list(self._clients):
            self._drop(conn)
        if self._selector is not None:
            try:
                self._selector.unregister(self.sock)
            except (KeyError, ValueError):
                pass
        self.sock.close()
