"""The swarm bus over Eclipse Zenoh (issue 9 item 3; SPEC §7): an adapter between the wire
schema (:mod:`agent.wire`) and Zenoh sessions. Nothing here flies anything: it carries
messages, validates them on the way in, and keeps the latest of each for its owner.

Key expressions (all under ``swarmlink/<swarm>/``; :class:`Keys` is the one place they are
spelled):

================================  ===================  ==================================
key                               message              QoS
================================  ===================  ==================================
``vehicle/<id>/state``            VehicleState         best effort, drop on congestion,
                                                       express (not batched)
``vehicle/<id>/rho``              LeaderReference      best effort, drop, express
``plan``                          Plan                 reliable, block; latest answered
                                                       to queries (late joiners)
``formation``                     Formation            reliable, block; latest answered
``obstacles``                     Obstacles            reliable, block; latest answered
``events/<source>``               Event                reliable, drop (never blocks a
                                                       control loop)
``alive/<name>`` (liveliness)     --                   a token per present vehicle
                                                       (``<id>``) or ground station
================================  ===================  ==================================

Who hears what (:func:`hearing`): in ``distributed`` mode follower i subscribes only to the
rho (and state) of the followers j its row of A lets it hear (a_ij > 0) and of the leader
if k_i > 0, and publishes its own estimate of rho on its own ``rho`` key; in ``paper`` mode
law (13) needs only the leader's rho (its (L+K)^-1 e_x is -(r - r^d - delta), the
follower's own error), so a follower subscribes to the leader's rho alone. Each key is its
own subscription, so a non-neighbour's samples are never even delivered.

Late joiners: whoever publishes a plan / formation / obstacles keeps the latest and answers
Zenoh queries for it (a queryable, declared on the first publish); every bus that listens
to the mission also answers with what it holds. :meth:`SwarmBus.listen_mission`
subscribes and then queries every answerer; the highest ``plan_id`` / ``version`` wins,
so a reply that arrives after a newer put changes nothing.

Threading: Zenoh calls the callbacks on its own threads. They never block and never call
back into Zenoh's blocking API: they decode (:func:`agent.wire.decode`), check the payload
against its key, and hand the value to an :class:`Inbox` (a latest-value slot per key
under a lock; an optional ``notify`` hook, e.g. :func:`asyncio_notify`, passes it on to an
event loop with ``call_soon_threadsafe``). A bad payload is counted and logged once per
key with the reason, and changes nothing.
"""

from __future__ import annotations

import asyncio
import base64
import json
import logging
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import zenoh

from agent import wire
from agent.topology import Topology

LOG = logging.getLogger("swarmlink.bus")

ROOT = "swarmlink"
_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_ENCODING = "application/msgpack"


class BusError(RuntimeError):
    """The bus cannot do what was asked (bad key names, closed session...)."""


# --------------------------------------------------------------------------------- keys


@dataclass(frozen=True)
class Keys:
    """Every key expression of one swarm, spelled in one place."""

    swarm: str
    """Swarm name (``[A-Za-z0-9_-]{1,64}``, as in the mission config)."""

    def __post_init__(self) -> None:
        if not _NAME.match(self.swarm):
            raise BusError(f"swarm name {self.swarm!r} must match [A-Za-z0-9_-]{{1,64}}")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.swarm}"

    def state(self, vehicle_id: int | str) -> str:
        """``swarmlink/<swarm>/vehicle/<id>/state`` (``"*"`` for every vehicle)."""
        return f"{self.prefix}/vehicle/{_id(vehicle_id)}/state"

    def rho(self, vehicle_id: int | str) -> str:
        """``swarmlink/<swarm>/vehicle/<id>/rho``: the leader's rho or a follower's estimate."""
        return f"{self.prefix}/vehicle/{_id(vehicle_id)}/rho"

    @property
    def plan(self) -> str:
        return f"{self.prefix}/plan"

    @property
    def formation(self) -> str:
        return f"{self.prefix}/formation"

    @property
    def obstacles(self) -> str:
        return f"{self.prefix}/obstacles"

    def events(self, source: str = "*") -> str:
        """``swarmlink/<swarm>/events/<source>`` (``vehicle.3``, ``gcs``; ``*``: all)."""
        if source != "*" and not re.match(r"^[a-z][a-z0-9_.-]{0,63}$", source):
            raise BusError(f"event source {source!r} is not a lower-case name")
        return f"{self.prefix}/events/{source}"

    def alive(self, name: int | str = "*") -> str:
        """Liveliness token ``swarmlink/<swarm>/alive/<name>`` (vehicle id, or ``gcs``)."""
        return f"{self.prefix}/alive/{_id(name)}"

    def parse_vehicle(self, key: str) -> tuple[int, str] | None:
        """``(id, "state" | "rho")`` of a vehicle key, None for any other key."""
        m = re.match(rf"^{re.escape(self.prefix)}/vehicle/(\d+)/(state|rho)$", key)
        return (int(m.group(1)), m.group(2)) if m else None


def _id(value: int | str) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise BusError(f"a key element must be an id or a name, got {value!r}")
    text = str(value)
    if text != "*" and not _NAME.match(text):
        raise BusError(f"key element {text!r} must match [A-Za-z0-9_-]{{1,64}} or be '*'")
    if isinstance(value, int) and value < 0:
        raise BusError(f"vehicle ids are >= 0, got {value}")
    return text


# ------------------------------------------------------------------------------ config


@dataclass(frozen=True, kw_only=True)
class BusConfig:
    """How to open the Zenoh session."""

    mode: Literal["peer", "client", "router"] = "peer"
    """``peer`` (default), ``client`` of a Zenoh router, or ``router`` (a tiny router for
    tests and single-machine setups; production routers are ``zenohd``)."""
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    """Endpoints to listen on; the default is loopback only, on a free port."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to (peers, or the router)."""
    multicast_scouting: bool = False
    """Zenoh multicast scouting; off by default, so only the endpoints above are used."""
    zenoh_file: str | None = None
    """A Zenoh JSON5 config file the session starts from (TLS certificates, the router's
    access control: ``swarm-gcs keys``); the four fields above are written over it (build
    with :meth:`with_file` to take them from the file unless given)."""

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise BusError(f"mode must be peer, client or router, got {self.mode!r}")
        if self.mode == "client" and not self.connect:
            raise BusError("client mode needs at least one connect endpoint (the router)")

    @classmethod
    def from_section(cls, section: Any, *, listen: Sequence[str] | None = None,
                     connect: Sequence[str] | None = None,
                     zenoh_file: str | None = None) -> BusConfig:
        """From the mission config's ``[bus]`` (:class:`agent.config.BusSection`), with the
        command line's ``--zenoh-listen`` / ``--zenoh-connect`` replacing its lists.

        With ``zenoh_file`` (``--zenoh-config``) the file replaces the ``[bus]`` section:
        its mode, endpoints and scouting, the command line's endpoints still replacing the
        file's (:meth:`with_file`)."""
        if zenoh_file is not None:
            return cls.with_file(zenoh_file, listen=listen, connect=connect)
        return cls(mode=section.mode,
                   listen=tuple(section.listen if listen is None else listen),
                   connect=tuple(section.connect if connect is None else connect),
                   multicast_scouting=section.multicast_scouting)

    @classmethod
    def with_file(cls, path: str | Path, *, mode: str | None = None,
                  listen: Sequence[str] | None = None,
                  connect: Sequence[str] | None = None) -> BusConfig:
        """A session from the Zenoh config file ``path``: its mode, endpoints and multicast
        scouting unless given here. The file and every TLS file it names are checked now
        (:func:`check_zenoh_file`): :class:`BusError` with the reason, nothing opened."""
        text = str(path)
        file = check_zenoh_file(text)
        chosen = mode or file.mode
        cfg = cls(mode=chosen,  # type: ignore[arg-type]
                  listen=tuple(file.endpoints("listen", chosen) if listen is None else listen),
                  connect=tuple(file.endpoints("connect", chosen) if connect is None
                                else connect),
                  multicast_scouting=file.multicast, zenoh_file=text)
        try:
            cfg.zenoh_config()
        except zenoh.ZError as exc:
            raise BusError(f"{text}: {exc}") from None
        return cfg

    def zenoh_config(self) -> zenoh.Config:
        conf = zenoh.Config() if self.zenoh_file is None else \
            zenoh.Config.from_file(self.zenoh_file)
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        return conf


_TLS_FILES = {
    "root_ca_certificate": ("CERTIFICATE",),
    "listen_certificate": ("CERTIFICATE",),
    "connect_certificate": ("CERTIFICATE",),
    "listen_private_key": ("PRIVATE KEY", "EC PRIVATE KEY", "RSA PRIVATE KEY"),
    "connect_private_key": ("PRIVATE KEY", "EC PRIVATE KEY", "RSA PRIVATE KEY"),
}
_PEM = re.compile(rb"-----BEGIN ([A-Z0-9 ]+)-----\s*([A-Za-z0-9+/=\s]+?)-----END \1-----")


@dataclass(frozen=True)
class ZenohFile:
    """What the bus reads back from a checked Zenoh config file."""

    path: str
    doc: dict[str, Any]
    """What Zenoh parsed of the file: ``mode``, ``listen``, ``connect``, ``scouting``,
    ``transport.link.tls`` (unset values None)."""

    @property
    def mode(self) -> str:
        return str(self.doc.get("mode") or "peer")

    def endpoints(self, which: str, mode: str) -> list[str]:
        """``listen`` / ``connect`` endpoints (a per-mode table resolved for ``mode``)."""
        eps = (self.doc.get(which) or {}).get("endpoints") or []
        if isinstance(eps, dict):
            eps = eps.get(mode) or []
        return [str(e) for e in eps]

    @property
    def multicast(self) -> bool:
        return bool(((self.doc.get("scouting") or {}).get("multicast") or {}).get("enabled"))


def check_zenoh_file(path: str) -> ZenohFile:
    """Read and check a Zenoh config file: it exists, Zenoh parses it (unknown keys and
    bad values refused by Zenoh itself), and every certificate / key file its
    ``transport.link.tls`` names exists and holds a PEM block of the right kind.
    :class:`BusError` naming the file and the reason otherwise."""
    p = Path(path)
    try:
        p.read_bytes()
    except OSError as exc:
        raise BusError(f"{path}: cannot read the Zenoh config: {exc.strerror or exc}") from None
    try:
        conf = zenoh.Config.from_file(str(p))
        doc = {key.replace("/", "."): json.loads(conf.get_json(key))
               for key in ("mode", "listen", "connect", "scouting")}
        doc["transport"] = {"link": {"tls": json.loads(conf.get_json("transport/link/tls"))}}
    except (zenoh.ZError, ValueError) as exc:
        raise BusError(f"{path}: not a valid Zenoh config: {exc}") from None
    if doc.get("mode") not in (None, "peer", "client", "router"):
        raise BusError(f"{path}: mode {doc.get('mode')!r} (peer, client or router)")
    tls = ((doc.get("transport") or {}).get("link") or {}).get("tls") or {}
    for key, kinds in _TLS_FILES.items():
        if tls.get(key):
            _check_pem(str(tls[key]), f"{path}: transport.link.tls.{key}", kinds)
    if tls.get("enable_mtls") and doc.get("mode") in ("client", "peer"):
        missing = [k for k in ("connect_certificate", "connect_private_key")
                   if not tls.get(k) and not tls.get(f"{k}_base64")]
        if missing:
            raise BusError(f"{path}: enable_mtls without transport.link.tls."
                           f"{' / '.join(missing)} (this client's certificate and key)")
    return ZenohFile(str(p), doc)


def _check_pem(path: str, what: str, kinds: tuple[str, ...]) -> None:
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise BusError(f"{what}: cannot read {path}: {exc.strerror or exc}") from None
    for m in _PEM.finditer(data):
        if m.group(1).decode() in kinds:
            try:
                der = base64.b64decode(b"".join(m.group(2).split()), validate=True)
            except ValueError:
                break
            if der[:1] == b"\x30" and len(der) > 16:  # a DER SEQUENCE
                return
            break
    raise BusError(f"{what}: {path} holds no valid PEM {' / '.join(kinds)} block")


def open_session(config: BusConfig) -> zenoh.Session:
    """Open a Zenoh session; :class:`BusError` with Zenoh's reason when it cannot."""
    try:
        return zenoh.open(config.zenoh_config())
    except zenoh.ZError as exc:
        raise BusError(f"cannot open a Zenoh {config.mode} session "
                       f"(listen {list(config.listen)}, connect {list(config.connect)}): "
                       f"{exc}") from None


# ------------------------------------------------------------------------------ hearing


@dataclass(frozen=True)
class Hearing:
    """Whose state and rho one agent subscribes to (vehicle ids)."""

    states: frozenset[int] = frozenset()
    rhos: frozenset[int] = frozenset()


def hearing(*, vehicle_id: int, leader_id: int, follower_ids: Sequence[int],
            topology: Topology, law_mode: Literal["paper", "distributed"]) -> Hearing:
    """What ``vehicle_id`` subscribes to, from its rows of A and K (module docstring).

    ``follower_ids[i]`` is follower i of the topology. The leader hears nobody (it follows
    the plan).
    """
    if vehicle_id == leader_id:
        return Hearing()
    if len(follower_ids) != topology.size:
        raise BusError(f"{len(follower_ids)} follower ids for a topology of {topology.size}")
    try:
        i = list(follower_ids).index(vehicle_id)
    except ValueError:
        raise BusError(f"vehicle {vehicle_id} is neither the leader nor a follower") from None
    if law_mode == "paper":
        return Hearing(rhos=frozenset({leader_id}))
    heard = {follower_ids[j] for j in topology.hears(i)}
    if topology.K[i] > 0:
        heard.add(leader_id)
    return Hearing(states=frozenset(heard), rhos=frozenset(heard))


def hearing_of(config: Any, vehicle_id: int) -> Hearing:
    """:func:`hearing` from a :class:`agent.config.MissionConfig`."""
    return hearing(vehicle_id=vehicle_id, leader_id=config.leader.id,
                   follower_ids=[v.id for v in config.followers], topology=config.topology,
                   law_mode=config.law_mode)


# -------------------------------------------------------------------------------- inbox


def _order(msg: Any) -> tuple[float, ...]:
    """What "newer" means per message: (time, seq) for samples, the id/version otherwise."""
    if isinstance(msg, wire.Plan):
        return (float(msg.plan_id),)
    if isinstance(msg, (wire.Formation, wire.Obstacles)):
        return (float(msg.version),)
    return (msg.time_s, float(msg.seq))


@dataclass
class KeyStats:
    """Counters of one key (what a receiver dropped and why: the link statistics)."""

    accepted: int = 0
    """Valid and newer than what was held: now the latest."""
    older: int = 0
    """Valid but older than the held one and not seen before: a reordered sample, a late
    query reply; ignored."""
    rejected: int = 0
    """Refused (malformed, out of range, wrong schema, not matching its key)."""
    last_error: str = ""
    """Reason of the last refusal."""
    future: int = 0
    """Of the refused: samples stamped more than :attr:`SwarmBus.future_tolerance_s` ahead
    of this bus's clock (the sender's clock is ahead of ours: NTP / chrony not running?)."""
    duplicate: int = 0
    """Valid, the same (``time_s``, ``seq``) (plan id, version) as the held one: a second
    copy of the latest (a network duplicate, another answerer's reply, a replay of the
    latest); ignored."""
    replayed: int = 0
    """Valid, the same order as a sample accepted earlier on this key (one of the last
    :attr:`Inbox.history` accepted) but no longer the latest: a replay of an old sample;
    ignored. (A replay of a sample older than that window counts as :attr:`older`.)"""

    @property
    def dropped(self) -> int:
        """Valid samples ignored as not newer: older + duplicate + replayed."""
        return self.older + self.duplicate + self.replayed


Notify = Callable[[str, Any], None]


class Inbox:
    """Latest valid message per key, filled from Zenoh's threads, read by the owner.

    ``notify(key, msg)`` (optional) is called, on Zenoh's thread, after each accepted
    message; it must not block (see :func:`asyncio_notify`).
    """

    history = 256
    """Accepted orders remembered per key, to tell a replay from a reordered sample."""

    def __init__(self, *, notify: Notify | None = None, events_max: int = 1000,
                 log: logging.Logger = LOG) -> None:
        self._lock = threading.Condition()
        self._seen: dict[str, tuple[deque[tuple[float, ...]], set[tuple[float, ...]]]] = {}
        self._latest: dict[str, Any] = {}
        self._raw: dict[str, bytes] = {}
        self._stats: dict[str, KeyStats] = {}
        self._warned: set[str] = set()
        self._events: deque[wire.Event] = deque(maxlen=events_max)
        self.events_dropped = 0
        """Events pushed out of the bounded event queue before being read."""
        self._notify = notify
        self._log = log

    # -- writers (Zenoh threads)
    def offer(self, key: str, msg: Any, raw: bytes) -> bool:
        """Keep ``msg`` as the latest of ``key`` if it is newer; True when it was kept."""
        with self._lock:
            st = self._stats.setdefault(key, KeyStats())
            if isinstance(msg, wire.Event):
                if len(self._events) == self._events.maxlen:
                    self.events_dropped += 1
                self._events.append(msg)
                st.accepted += 1
                self._lock.notify_all()
            else:
                held = self._latest.get(key)
                order = _order(msg)
                recent, seen = self._seen.setdefault(key, (deque(), set()))
                if held is not None and order <= _order(held):
                    # freshness: never replace the latest by a copy or an older sample
                    if order == _order(held):
                        st.duplicate += 1
                    elif order in seen:
                        st.replayed += 1
                    else:
                        st.older += 1
                    return False
                recent.append(order)
                seen.add(order)
                if len(recent) > self.history:
                    seen.discard(recent.popleft())
                self._latest[key] = msg
                self._raw[key] = raw
                st.accepted += 1
                self._lock.notify_all()
        if self._notify is not None:
            self._notify(key, msg)
        return True

    def reject(self, key: str, reason: str, *, future: bool = False) -> None:
        """Count a refused payload (``future``: a sample stamped ahead of our clock); log
        the reason the first time for this key."""
        with self._lock:
            st = self._stats.setdefault(key, KeyStats())
            st.rejected += 1
            st.future += int(future)
            st.last_error = reason
            first = key not in self._warned
            self._warned.add(key)
        if first:
            self._log.warning("bus: refused a payload on %s: %s (further ones on this key "
                              "are counted, not logged)", key, reason)

    # -- readers (the owner)
    def latest(self, key: str) -> Any:
        """The latest valid message of ``key``, or None."""
        with self._lock:
            return self._latest.get(key)

    def raw(self, key: str) -> bytes | None:
        """The encoded form of :meth:`latest` (what queries are answered with)."""
        with self._lock:
            return self._raw.get(key)

    def stats(self, key: str) -> KeyStats:
        """A copy of the counters of ``key``."""
        with self._lock:
            return replace(self._stats.get(key, KeyStats()))

    def all_stats(self) -> dict[str, KeyStats]:
        """A copy of the counters of every key that received anything (the link
        statistics: accepted, dropped as older / duplicate / replayed, rejected)."""
        with self._lock:
            return {key: replace(st) for key, st in sorted(self._stats.items())}

    def keys(self) -> list[str]:
        with self._lock:
            return sorted(self._latest)

    def take_events(self) -> list[wire.Event]:
        """Events received since the last call, oldest first."""
        with self._lock:
            out = list(self._events)
            self._events.clear()
            return out

    def wait(self, key: str, predicate: Callable[[Any], bool] = lambda m: True,
             timeout: float = 5.0) -> Any:
        """Block until the latest of ``key`` satisfies ``predicate`` (or None at timeout).

        For the owner's start-up and for tests, never for a callback.
        """
        deadline = time.monotonic() + timeout
        with self._lock:
            while True:
                msg = self._latest.get(key)
                if msg is not None and predicate(msg):
                    return msg
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._lock.wait(left)


def asyncio_notify(loop: asyncio.AbstractEventLoop, handler: Notify) -> Notify:
    """A ``notify`` hook that runs ``handler(key, msg)`` on ``loop``'s thread."""

    def hook(key: str, msg: Any) -> None:
        if not loop.is_closed():
            loop.call_soon_threadsafe(handler, key, msg)

    return hook


# -------------------------------------------------------------------------------- bus


@dataclass
class _Served:
    """A mission item this bus publishes: its latest bytes and its queryable."""

    raw: bytes
    order: tuple[float, ...]
    queryable: Any = None


@dataclass
class _Declared:
    publishers: dict[str, Any] = field(default_factory=dict)
    subscribers: dict[str, Any] = field(default_factory=dict)
    queryables: dict[str, Any] = field(default_factory=dict)
    tokens: dict[str, Any] = field(default_factory=dict)


class SwarmBus:
    """One agent's (or the ground station's) connection to the swarm bus.

    Open it with :meth:`open` (it then owns the session and closes it) or wrap an existing
    session. Use it as a context manager. Publishing methods are called by the owner's
    thread; everything received lands in :attr:`inbox`.
    """

    def __init__(self, session: zenoh.Session, swarm: str, *, notify: Notify | None = None,
                 owns_session: bool = False, log: logging.Logger = LOG,
                 future_tolerance_s: float = 0.5,
                 clock: Callable[[], float] = time.time) -> None:
        if not (future_tolerance_s >= 0.0 and future_tolerance_s < float("inf")):
            raise BusError(f"future_tolerance_s must be finite and >= 0, got "
                           f"{future_tolerance_s}")
        self.keys = Keys(swarm)
        self.future_tolerance_s = future_tolerance_s
        """A state or rho stamped more than this ahead of :attr:`clock` is refused, s: its
        age would read as zero for as long as it is the latest (it would never go stale),
        and it would hide every correctly stamped sample after it as "older". Stamps are
        Unix time compared across machines (companions synchronised by NTP / chrony)."""
        self.clock = clock
        self.session = session
        self.inbox = Inbox(notify=notify, log=log)
        self._owns = owns_session
        self._log = log
        self._d = _Declared()
        self._served: dict[str, _Served] = {}
        self._served_lock = threading.Lock()
        self._presence: set[str] = set()
        self._presence_lock = threading.Lock()
        self._closed = False

    @classmethod
    def open(cls, config: BusConfig, swarm: str, *, notify: Notify | None = None,
             log: logging.Logger = LOG) -> SwarmBus:
        Keys(swarm)  # refuse a bad name before opening anything
        return cls(open_session(config), swarm, notify=notify, owns_session=True, log=log)

    def __enter__(self) -> SwarmBus:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything (liveliness tokens go away) and close an owned session."""
        if self._closed:
            return
        self._closed = True
        for group in (self._d.tokens, self._d.subscribers, self._d.queryables,
                      self._d.publishers):
            for obj in group.values():
                try:
                    obj.undeclare()
                except zenoh.ZError as exc:  # the session may already be gone
                    self._log.debug("bus: undeclare failed: %s", exc)
            group.clear()
        if self._owns:
            self.session.close()  # type: ignore[no-untyped-call]

    def _check_open(self) -> None:
        if self._closed:
            raise BusError("the bus is closed")

    # ----------------------------------------------------------------- publishing

    def _publisher(self, key: str, *, reliable: bool, block: bool) -> Any:
        pub = self._d.publishers.get(key)
        if pub is None:
            pub = self.session.declare_publisher(
                key, encoding=_ENCODING,
                congestion_control=(zenoh.CongestionControl.BLOCK if block
                                    else zenoh.CongestionControl.DROP),
                reliability=(zenoh.Reliability.RELIABLE if reliable
                             else zenoh.Reliability.BEST_EFFORT),
                express=not reliable)
            self._d.publishers[key] = pub
        return pub

    def publisher_qos(self) -> dict[str, tuple[str, str]]:
        """(reliability, congestion control) of every declared publisher, as Zenoh reports
        them, e.g. ``("best_effort", "drop")`` for a state key."""
        return {key: (str(pub.reliability).rsplit(".", 1)[-1].lower(),
                      str(pub.congestion_control).rsplit(".", 1)[-1].lower())
                for key, pub in self._d.publishers.items()}

    def publish_state(self, msg: wire.VehicleState) -> None:
        """Best effort, dropped on congestion, on ``vehicle/<msg.vehicle_id>/state``."""
        self._check_open()
        self._put_sample(self.keys.state(msg.vehicle_id), wire.encode(msg))

    def publish_rho(self, msg: wire.LeaderReference) -> None:
        """Best effort, dropped on congestion, on ``vehicle/<msg.vehicle_id>/rho``."""
        self._check_open()
        self._put_sample(self.keys.rho(msg.vehicle_id), wire.encode(msg))

    def _put_sample(self, key: str, data: bytes) -> None:
        self._publisher(key, reliable=False, block=False).put(data)

    def publish_plan(self, msg: wire.Plan) -> None:
        """Reliable; kept and answered to queries until a higher ``plan_id`` replaces it."""
        self._publish_mission(self.keys.plan, msg)

    def publish_formation(self, msg: wire.Formation) -> None:
        self._publish_mission(self.keys.formation, msg)

    def publish_obstacles(self, msg: wire.Obstacles) -> None:
        self._publish_mission(self.keys.obstacles, msg)

    def _publish_mission(self, key: str, msg: Any) -> None:
        self._check_open()
        data = wire.encode(msg)
        order = _order(msg)
        with self._served_lock:
            served = self._served.get(key)
            if served is not None and order < served.order:
                raise BusError(f"{key}: refusing to publish {order} after {served.order} "
                               "(plan ids and versions only go up)")
            if served is None:
                served = _Served(data, order)
                self._served[key] = served
            else:
                served.raw, served.order = data, order
        if served.queryable is None:
            served.queryable = self.session.declare_queryable(
                key, self._answer_from_served(key), complete=True)
            self._d.queryables[f"served:{key}"] = served.queryable
        self._publisher(key, reliable=True, block=True).put(data)

    def _answer_from_served(self, key: str) -> Callable[[Any], None]:
        def raw() -> bytes | None:
            with self._served_lock:
                served = self._served.get(key)
                return None if served is None else served.raw
        return self._answer(key, raw)

    def _answer(self, key: str, raw: Callable[[], bytes | None]) -> Callable[[Any], None]:
        """A queryable's handler: reply with ``raw()`` unless it is None."""
        def answer(query: Any) -> None:
            data = raw()
            if data is not None:
                try:
                    query.reply(key, data, encoding=_ENCODING)
                except zenoh.ZError as exc:
                    self._log.debug("bus: reply on %s failed: %s", key, exc)
        return answer

    def publish_event(self, msg: wire.Event) -> None:
        """Reliable but never blocking (dropped on congestion), on ``events/<source>``."""
        self._check_open()
        key = self.keys.events(msg.source)
        self._publisher(key, reliable=True, block=False).put(wire.encode(msg))

    def announce(self, name: int | str) -> None:
        """Declare the liveliness token ``alive/<name>`` (until :meth:`close`)."""
        self._check_open()
        key = self.keys.alive(name)
        if key not in self._d.tokens:
            self._d.tokens[key] = self.session.liveliness().declare_token(key)

    # ----------------------------------------------------------------- subscribing

    def _subscribe(self, key: str, expected: type[Any]) -> None:
        if key in self._d.subscribers:
            return
        self._d.subscribers[key] = self.session.declare_subscriber(
            key, self._callback(expected))

    def _callback(self, expected: type[Any]) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            # Zenoh's thread: decode, check, hand over; never raise, never block.
            key = str(sample.key_expr)
            try:
                if sample.kind != zenoh.SampleKind.PUT:
                    return
                self.ingest(key, sample.payload.to_bytes(), expected)
            except Exception as exc:  # a bug must not kill Zenoh's thread
                self.inbox.reject(key, f"internal error: {exc!r}")
        return on_sample

    def ingest(self, key: str, data: bytes, expected: type[Any]) -> bool:
        """Validate one payload received on ``key`` and offer it to the inbox.

        Refuses (counts, logs once per key, changes nothing) what does not decode as
        ``expected``, a vehicle message whose id is not the one in its key, and a state or
        rho stamped more than :attr:`future_tolerance_s` in the future.
        """
        try:
            msg = wire.decode(data, expected)
        except wire.WireError as exc:
            self.inbox.reject(key, str(exc))
            return False
        parsed = self.keys.parse_vehicle(key)
        if parsed is not None and msg.vehicle_id != parsed[0]:
            self.inbox.reject(key, f"payload says vehicle {msg.vehicle_id} on the key of "
                                   f"vehicle {parsed[0]}")
            return False
        if isinstance(msg, (wire.VehicleState, wire.LeaderReference)):
            ahead = msg.time_s - self.clock()
            if ahead > self.future_tolerance_s:
                self.inbox.reject(key, f"stamped {ahead:.3f} s ahead of this clock (more than "
                                       f"{self.future_tolerance_s:g} s: are the clocks "
                                       "synchronised?)", future=True)
                return False
        return self.inbox.offer(key, msg, data)

    def listen(self, who: Hearing) -> None:
        """Subscribe to the states and rhos of exactly these vehicles (one key each)."""
        self._check_open()
        for vid in sorted(who.states):
            self._subscribe(self.keys.state(vid), wire.VehicleState)
        for vid in sorted(who.rhos):
            self._subscribe(self.keys.rho(vid), wire.LeaderReference)

    def listen_all_vehicles(self) -> None:
        """Every vehicle's state and rho (the ground station's monitor, not an agent's)."""
        self._check_open()
        self._subscribe(self.keys.state("*"), wire.VehicleState)
        self._subscribe(self.keys.rho("*"), wire.LeaderReference)

    def listen_events(self) -> None:
        self._check_open()
        self._subscribe(self.keys.events("*"), wire.Event)

    def listen_mission(self, *, query_timeout_s: float = 5.0, serve: bool = True) -> None:
        """Subscribe to plan, formation and obstacles, then ask every answerer for the
        current ones (late joiner). Returns at once; replies arrive in :attr:`inbox`.

        ``serve``: answer other late joiners' queries with what this bus holds.
        """
        self._check_open()
        items = ((self.keys.plan, wire.Plan), (self.keys.formation, wire.Formation),
                 (self.keys.obstacles, wire.Obstacles))
        for key, kind in items:
            self._subscribe(key, kind)
            if serve and f"inbox:{key}" not in self._d.queryables:
                self._d.queryables[f"inbox:{key}"] = self.session.declare_queryable(
                    key, self._answer_from_inbox(key))
        for key, kind in items:
            self.session.get(key, self._on_reply(kind), target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE,
                             timeout=query_timeout_s)

    def _answer_from_inbox(self, key: str) -> Callable[[Any], None]:
        return self._answer(key, lambda: self.inbox.raw(key))

    def _on_reply(self, expected: type[Any]) -> Callable[[Any], None]:
        def on_reply(reply: Any) -> None:
            try:
                sample = reply.ok
                if sample is None:
                    err = reply.err
                    self._log.info("bus: query error reply: %s",
                                   err.payload.to_bytes()[:200] if err is not None else "?")
                    return
                self.ingest(str(sample.key_expr), sample.payload.to_bytes(), expected)
            except Exception as exc:
                self.inbox.reject("query", f"internal error: {exc!r}")
        return on_reply

    # ----------------------------------------------------------------- presence

    def watch_presence(self) -> None:
        """Track the ``alive/*`` liveliness tokens (those already present included)."""
        self._check_open()
        key = self.keys.alive("*")
        if f"alive:{key}" in self._d.subscribers:
            return
        prefix = key.removesuffix("*")

        def on_token(sample: Any) -> None:
            name = str(sample.key_expr).removeprefix(prefix)
            with self._presence_lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    self._presence.add(name)
                else:
                    self._presence.discard(name)

        self._d.subscribers[f"alive:{key}"] = self.session.liveliness().declare_subscriber(
            key, on_token, history=True)

    def present(self) -> frozenset[str]:
        """Names (vehicle ids as text, ``gcs``) whose liveliness token is present."""
        with self._presence_lock:
            return frozenset(self._presence)

    def wait_presence(self, predicate: Callable[[frozenset[str]], bool],
                      timeout: float = 5.0) -> bool:
        """Poll :meth:`present` until ``predicate`` holds (start-up and tests)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate(self.present()):
                return True
            time.sleep(0.02)
        return predicate(self.present())


def vehicle_ids(names: Iterable[str]) -> frozenset[int]:
    """The vehicle ids among presence names (``gcs`` and others left out)."""
    return frozenset(int(n) for n in names if n.isdigit())


__all__ = [
    "BusConfig",
    "BusError",
    "Hearing",
    "Inbox",
    "KeyStats",
    "Keys",
    "SwarmBus",
    "ZenohFile",
    "asyncio_notify",
    "check_zenoh_file",
    "hearing",
    "hearing_of",
    "open_session",
    "vehicle_ids",
]
