"""MAVLink 2 message signing as ArduPilot and the MAVLink C library do it.

One definition for both ends: the simulated autopilot (:mod:`sim_vehicle.link`) and the
agent (:mod:`agent.autopilot.link`) import it (the agent already builds on
``sim_vehicle.dynamics``; the simulator never imports the agent).

Frame (MAVLink 2, incompat flag 0x01): ``header | payload | CRC | link_id (1) |
timestamp (6, little-endian) | signature (6)`` where

    signature = SHA-256(secret_key (32) | header | payload | CRC | link_id | timestamp)[:6]

and the timestamp counts 10 us units since 2015-01-01 00:00 UTC (Unix 1420070400),
incremented by one for every frame sent (pymavlink ``MAVLink_message.sign_packet``).

Acceptance of a signed frame, in the order of ``mavlink_signature_check``
(``mavlink_helpers.h``):

1. the signature must match the key (``BAD_SIGNATURE``);
2. the stream ``(link_id, sysid, compid)``: a known stream's timestamp must be strictly
   newer than its last (``REPLAY``); a new stream is taken only while fewer than
   :data:`MAX_STREAMS` are known (``TOO_MANY_STREAMS``) and when its timestamp is at most
   60 s (6e6 units) behind ours (``OLD_TIMESTAMP``);
3. the stream remembers the timestamp, and ours becomes max(ours, theirs).

A frame that is unsigned, or signed but refused, is accepted only if its message id is in
the link's accept-unsigned set (ArduPilot ``accept_unsigned_callback``: RADIO_STATUS and
RADIO; channel 0, USB, always — the simulator has no channel 0). pymavlink's own
``MAVLink.check_signature`` records the stream's timestamp *before* it checks the
signature, so one forged frame with a far-future timestamp would lock the real sender out
for good; :class:`SignedMAVLink` checks in the C library's order instead.

The key store (:func:`load_store` / :func:`save_store`) keeps what ArduPilot keeps in its
``StorageKeys`` area: the key and the last timestamp, the timestamp saved every
:data:`SAVE_EVERY_S`, and restored :data:`RESTORE_AHEAD` (60 s) ahead, so frames captured
before a restart cannot be replayed after it (``GCS_Signing.cpp``).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import stat
import struct
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

KEY_BYTES = 32
"""Length of the secret key (SETUP_SIGNING.secret_key)."""
SIGNATURE_BLOCK_BYTES = 13
"""link_id (1) + timestamp (6) + signature (6)."""
EPOCH_UNIX_S = 1420070400
"""2015-01-01 00:00:00 UTC, the origin of signing timestamps."""
UNITS_PER_S = 100_000
"""Timestamps count 10 us units."""
NEW_STREAM_WINDOW = 60 * UNITS_PER_S
"""A new stream's first timestamp may be at most this far behind ours (60 s)."""
MAX_STREAMS = 16
"""MAVLINK_MAX_SIGNING_STREAMS of the C library."""
RESTORE_AHEAD = 60 * UNITS_PER_S
"""ArduPilot ``load_signing_key``: the stored timestamp + 1 minute."""
SAVE_EVERY_S = 30.0
"""ArduPilot ``save_signing_timestamp``: the timestamp is saved every 30 s."""

ACCEPT_UNSIGNED_ARDUPILOT = frozenset({mav.MAVLINK_MSG_ID_RADIO_STATUS, mav.MAVLINK_MSG_ID_RADIO})
"""ArduPilot's ``accept_list`` (GCS_Signing.cpp): frames from a telemetry radio."""
ACCEPT_UNSIGNED_PX4 = frozenset({mav.MAVLINK_MSG_ID_RADIO_STATUS, mav.MAVLINK_MSG_ID_ADSB_VEHICLE,
                                 mav.MAVLINK_MSG_ID_COLLISION})
"""PX4's ``unsigned_messages`` (mavlink_sign_control.cpp)."""
REASONS = ("bad_signature", "replay", "old_timestamp", "too_many_streams", "unsigned")
"""Why a frame was refused (the C library's ``mavlink_signing_status_t`` names)."""


class SigningError(ValueError):
    """A key or key file that cannot be used."""


def timestamp_of(unix_s: float) -> int:
    """Signing timestamp of a Unix time: 10 us units since 2015-01-01 (0 before it)."""
    return max(0, int((unix_s - EPOCH_UNIX_S) * UNITS_PER_S))


def parse_key_hex(text: str) -> bytes:
    """A 32-byte key from 64 hexadecimal digits (surrounding whitespace ignored)."""
    t = text.strip()
    if len(t) != 2 * KEY_BYTES:
        raise SigningError(f"a signing key is {2 * KEY_BYTES} hexadecimal digits "
                           f"({KEY_BYTES} bytes), got {len(t)} characters")
    try:
        key = bytes.fromhex(t)
    except ValueError:
        raise SigningError("a signing key is hexadecimal digits only (0-9, a-f)") from None
    if key == bytes(KEY_BYTES):
        raise SigningError("an all-zero key disables signing (SETUP_SIGNING's rule); "
                           "use a random one: python -c 'import secrets; "
                           "print(secrets.token_hex(32))'")
    return key


def read_key_file(path: str | Path) -> tuple[bytes, str | None]:
    """The key in a file of 64 hex digits, and a warning when others may read the file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii")
        mode = p.stat().st_mode
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningError(f"cannot read {p}: {getattr(exc, 'strerror', None) or exc}") \
            from None
    key = parse_key_hex(text)
    warning = None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        warning = (f"{p} is readable by others (mode {stat.S_IMODE(mode):o}): anyone who can "
                   f"read it can command the vehicle; chmod 600 {p}")
    return key, warning


class Signing(mav.MAVLinkSigning):  # type: ignore[misc]
    """pymavlink's signing state plus what the C library tracks: refusals by reason."""

    def __init__(self) -> None:
        super().__init__()
        self.refused: Counter[str] = Counter()
        """Frames refused, by reason (:data:`REASONS`)."""
        self.accepted_unsigned = 0
        """Unsigned (or badly signed) frames let through by the accept-unsigned set."""
        self._signed_refused = False

    @property
    def active(self) -> bool:
        return self.secret_key is not None

    def enable(self, key: bytes, *, link_id: int, timestamp: int,
               accept_unsigned: frozenset[int]) -> None:
        """Sign outgoing frames with ``key`` on ``link_id``, check incoming ones, and let
        unsigned frames through only for the ids in ``accept_unsigned``."""
        if len(key) != KEY_BYTES:
            raise SigningError(f"a signing key is {KEY_BYTES} bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise SigningError(f"link id must be 0-255, got {link_id}")
        self.secret_key = bytes(key)
        self.link_id = link_id
        self.timestamp = max(self.timestamp, timestamp)
        self.sign_outgoing = True

        def accept(_mav: object, msg_id: int) -> bool:
            signed, self._signed_refused = self._signed_refused, False
            if msg_id in accept_unsigned:
                self.accepted_unsigned += 1
                return True
            if not signed:  # a refused signed frame is counted by its reason already
                self.refused["unsigned"] += 1
            return False

        self.allow_unsigned_callback = accept

    def disable(self) -> None:
        """No key: nothing signed, everything accepted (the streams are kept, as the C
        library keeps its shared stream table)."""
        self.secret_key = None
        self.sign_outgoing = False
        self.allow_unsigned_callback = None

    def check(self, msgbuf: bytes | bytearray, sysid: int, compid: int) -> bool:
        """Whether a signed frame passes (module docstring, steps 1-3)."""
        self._signed_refused = True  # until it passes
        key = self.secret_key
        if key is None or len(msgbuf) < SIGNATURE_BLOCK_BYTES:
            self.refused["bad_signature"] += 1
            return False
        digest = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            self.refused["bad_signature"] += 1
            return False
        link_id = msgbuf[-13]
        lo, hi = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        ts = lo | (hi << 32)
        stream = (link_id, sysid, compid)
        last = self.stream_timestamps.get(stream)
        if last is None:
            if len(self.stream_timestamps) >= MAX_STREAMS:
                self.refused["too_many_streams"] += 1
                return False
            if ts + NEW_STREAM_WINDOW < self.timestamp:
                self.refused["old_timestamp"] += 1
                return False
        elif ts <= last:
            self.refused["replay"] += 1
            return False
        self.stream_timestamps[stream] = ts
        self.timestamp = max(self.timestamp, ts)
        self._signed_refused = False
        return True


class SignedMAVLink(mav.MAVLink):  # type: ignore[misc]
    """A pymavlink parser / packer whose signature check is the C library's (module
    docstring); ``signing`` may be shared by several parsers of one vehicle."""

    def __init__(self, file: object = None, srcSystem: int = 0, srcComponent: int = 0,
                 signing: Signing | None = None) -> None:
        super().__init__(file, srcSystem=srcSystem, srcComponent=srcComponent)
        self.signing: Signing = signing if signing is not None else Signing()

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        return self.signing.check(msgbuf, srcSystem, srcComponent)


@dataclass(frozen=True)
class StoredKey:
    """What the key store holds (ArduPilot's ``struct SigningKey``)."""

    secret_key: bytes
    """The key; all zeros with timestamp 0 means signing off."""
    timestamp: int
    """The last timestamp saved, 10 us units since 2015."""

    @property
    def disables(self) -> bool:
        """SETUP_SIGNING's rule: an all-zero key with a zero timestamp turns signing off."""
        return self.timestamp == 0 and self.secret_key == bytes(KEY_BYTES)


def load_store(path: Path) -> StoredKey | None:
    """The stored key, ``None`` if there is none; a corrupt store raises SigningError."""
    try:
        data = json.loads(path.read_text())
        key = bytes.fromhex(data["secret_key_hex"])
        ts = int(data["timestamp"])
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SigningError(f"signing key store {path} is unusable: {exc}") from None
    if len(key) != KEY_BYTES or not 0 <= ts < 2**48:
        raise SigningError(f"signing key store {path}: key or timestamp out of range")
    return StoredKey(key, ts)


def save_store(path: Path, stored: StoredKey) -> None:
    """Write the store atomically, readable by its owner only (PX4: mode 600)."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        json.dump({"secret_key_hex": stored.secret_key.hex(), "timestamp": stored.timestamp}, f)
    os.replace(tmp, path)


__all__ = [
    "ACCEPT_UNSIGNED_ARDUPILOT",
    "ACCEPT_UNSIGNED_PX4",
    "KEY_BYTES",
    "NEW_STREAM_WINDOW",
    "REASONS",
    "RESTORE_AHEAD",
    "SignedMAVLink",
    "Signing",
    "SigningError",
    "StoredKey",
    "load_store",
    "parse_key_hex",
    "read_key_file",
    "save_store",
    "timestamp_of",
]
