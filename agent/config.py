"""The mission config (issue 9 item 1): one file for every agent and the ground station.

Format: TOML (read with the standard library's :mod:`tomllib`) or JSON, chosen by the
file's suffix (``.toml`` / ``.json``); the same keys either way. It is validated with
msgspec into frozen structs (below, one docstring per field); unknown keys are refused
at every level. Any problem raises :class:`ConfigError` with the key path
(``vehicles[2].airframe.v_min_m_s``) and the reason; ``swarm-agent check-config FILE``
prints it and exits 2.

Top-level keys (the example is ``examples/paper_swarm.toml``)::

    schema = "swarmlink.mission/1"   # required, versioned
    swarm = "paper"                  # the bus namespace: swarmlink/<swarm>/...
    law_mode = "distributed"         # "paper" | "distributed" (law 13 as published / local)
    [home]      lat_deg, lon_deg, alt_m          geodetic origin of G (ENU)
    [[vehicles]] id, role, sysid, output, airframe (a preset name or a table)
    [topology]  A (N x N), K (N or N x N)        rows = followers in vehicles order
    [formation] shape, offsets (custom), [formation.spacing] limits
    [gains]     lambda_x, lambda_v, kappa_per_s
    [rates]     control_hz, setpoint_hz, state_hz
    [timeouts]  leader_s, neighbour_s, plan_s, degraded_hold_s, heartbeat_s, ack_s,
                companion_loss_s
    [bus]       mode, listen, connect, multicast_scouting

Follower i of the topology (row i of A and K, slot i of the shape) is the i-th follower in
the order the vehicles are listed; the leader is the one vehicle with ``role = "leader"``.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from agent.estimator import EstimatorGains
from agent.formation import (
    SHAPES,
    FormationError,
    SpacingLimits,
    custom_offsets,
    shape_offsets,
)
from agent.law import LawGains
from agent.topology import Topology, TopologyError
from sim_vehicle.dynamics import AirframeParams

SCHEMA = "swarmlink.mission/1"
SETPOINT_HZ_MIN = 10.0
"""Setpoints are never streamed slower than this (PX4 needs > 2 Hz; issue 9: >= 10 Hz)."""


class ConfigError(ValueError):
    """A mission config that cannot be used: which key, and why."""

    def __init__(self, path: str, reason: str) -> None:
        super().__init__(f"{path}: {reason}" if path else reason)
        self.path: str = path
        """Key path in the file, e.g. ``vehicles[2].airframe.v_min_m_s`` ("" for the file)."""
        self.reason: str = reason
        """What is wrong with it."""


class _Section(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Every config table: frozen, unknown keys refused."""


Positive = Annotated[float, msgspec.Meta(gt=0.0, le=1e6)]
"""A finite number > 0 (NaN and infinities are refused by the bounds)."""


# ---------------------------------------------------------------------------- airframes


class Airframe(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The track-layer model of one vehicle (eq. 1-3) and its limits.

    The agent's internal model is :class:`sim_vehicle.dynamics.AirframeParams`
    (:meth:`to_params`); ``cruise_m_s`` is the leader's path-following speed and the
    speed a follower's slot is flown at when the formation is steady.
    """

    v_min_m_s: Positive
    """Lowest speed commanded (stall margin for a plane), m/s."""
    v_max_m_s: Positive
    """Highest speed commanded, m/s."""
    cruise_m_s: Positive
    """Cruise speed, m/s, within [v_min, v_max]."""
    c1_per_s: Positive = 10.0
    """Speed loop bandwidth c1 of eq. (3), 1/s."""
    c2_per_s: Positive = 10.0
    """Flight-path-angle loop bandwidth c2, 1/s."""
    c3_per_s: Positive = 10.0
    """Course loop bandwidth c3, 1/s."""
    gamma_max_deg: Annotated[float, msgspec.Meta(gt=0.0, lt=90.0)] = 30.0
    """Largest |flight-path angle| commanded, degrees (< 90)."""
    turn_rate_max_deg_s: Annotated[float, msgspec.Meta(gt=0.0, le=720.0)] = 34.4
    """Largest |course rate| |chi'|, degrees/s."""
    climb_rate_max_m_s: Positive = 50.0
    """Largest |vertical speed| v_g |sin gamma|, m/s (a climb-rate limit on top of gamma)."""

    def __post_init__(self) -> None:
        if not self.v_min_m_s < self.v_max_m_s:
            raise ValueError(f"v_min_m_s: the speed band needs v_min_m_s < v_max_m_s, got "
                             f"{self.v_min_m_s} >= {self.v_max_m_s}")
        if not self.v_min_m_s <= self.cruise_m_s <= self.v_max_m_s:
            raise ValueError(f"cruise_m_s: {self.cruise_m_s} is outside the speed band "
                             f"[{self.v_min_m_s}, {self.v_max_m_s}]")

    def to_params(self) -> AirframeParams:
        """The dynamics model's parameters (radians)."""
        return AirframeParams(
            c1_per_s=self.c1_per_s, c2_per_s=self.c2_per_s, c3_per_s=self.c3_per_s,
            v_min_m_s=self.v_min_m_s, v_max_m_s=self.v_max_m_s,
            gamma_max_rad=math.radians(self.gamma_max_deg),
            chi_rate_max_rad_s=math.radians(self.turn_rate_max_deg_s))


AIRFRAME_PRESETS: dict[str, Airframe] = {
    # The paper's aircraft (SPEC §3, README "Vehicle model"): 100 m/s, c = 10 1/s,
    # |gamma| <= 30 deg, 0.6 rad/s turns (6 g at 100 m/s); the climb limit is gamma's.
    "paper-100": Airframe(v_min_m_s=40.0, v_max_m_s=160.0, cruise_m_s=100.0,
                          gamma_max_deg=30.0, turn_rate_max_deg_s=34.4,
                          climb_rate_max_m_s=50.0),
    # ArduPlane 4.7 SITL plane (AUTOPILOT_FACTS.md): cruise about 22-27 m/s; airspeed
    # 23 -> 27 m/s in about 2 s (c1 ~ 1.5 1/s); a 90 deg turn in about 8 s with a 10 m/s^2
    # lateral limit (~11 deg/s); climbs at about 4.8 m/s with GUIDED_CHANGE_ALTITUDE rate 0.
    # Bandwidths are estimates until ``swarm-agent identify`` (issue 9 item 8) measures them.
    "arduplane-sitl": Airframe(v_min_m_s=20.0, v_max_m_s=30.0, cruise_m_s=24.0,
                               c1_per_s=1.5, c2_per_s=1.0, c3_per_s=0.5, gamma_max_deg=12.0,
                               turn_rate_max_deg_s=11.0, climb_rate_max_m_s=4.8),
    # PX4 1.16 SIH plane (AUTOPILOT_FACTS.md): FW_AIRSPD_MIN 10, MAX 20, trim 12-14 m/s
    # flown in OFFBOARD; PX4's default FW_T_CLMB_MAX is 5 m/s. Bandwidths are estimates.
    "px4-sih-plane": Airframe(v_min_m_s=10.0, v_max_m_s=20.0, cruise_m_s=13.0,
                              c1_per_s=0.5, c2_per_s=1.0, c3_per_s=1.0, gamma_max_deg=15.0,
                              turn_rate_max_deg_s=20.0, climb_rate_max_m_s=5.0),
    # A multicopter flown with velocity setpoints (ArduCopter GUIDED / PX4 offboard):
    # velocity followed within about 2 s (AUTOPILOT_FACTS.md: c ~ 2 1/s); ArduCopter's
    # default WPNAV_SPEED 10 m/s and WPNAV_SPEED_UP 2.5 m/s. v_min 1 m/s keeps the track
    # conversion (21) away from its v = 0 singularity.
    "copter": Airframe(v_min_m_s=1.0, v_max_m_s=12.0, cruise_m_s=8.0, c1_per_s=2.0,
                       c2_per_s=2.0, c3_per_s=2.0, gamma_max_deg=45.0,
                       turn_rate_max_deg_s=90.0, climb_rate_max_m_s=2.5),
}
"""Airframe presets a vehicle can name (``airframe = "arduplane-sitl"``)."""


# ----------------------------------------------------------------------------- vehicles

Role = Literal["leader", "follower"]
OutputKind = Literal["velocity", "px4-plane", "ardupilot-plane"]
"""Guidance output (SPEC §7): ``velocity`` SET_POSITION_TARGET_LOCAL_NED velocity (+ accel)
for ArduCopter GUIDED / PX4 multicopter offboard; ``px4-plane`` PX4 fixed-wing offboard
(position + velocity setpoints); ``ardupilot-plane`` ArduPlane GUIDED_CHANGE_* commands."""


class Vehicle(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One vehicle of the swarm."""

    id: Annotated[int, msgspec.Meta(ge=0, le=65535)]
    """Mission id: names the vehicle on the bus (``swarmlink/<swarm>/vehicle/<id>/...``)."""
    role: Role
    """``leader`` (exactly one) or ``follower``."""
    sysid: Annotated[int, msgspec.Meta(ge=1, le=255)]
    """MAVLink system id of its autopilot (distinct per vehicle)."""
    output: OutputKind
    """How the agent steers the autopilot, see :data:`OutputKind`."""
    airframe: str | Airframe
    """A preset name of :data:`AIRFRAME_PRESETS` or a full airframe table."""
    signing_key_file: Annotated[str, msgspec.Meta(min_length=1)] | None = None
    """MAVLink 2 signing: a file holding the 32-byte key as 64 hex digits (relative to the
    config file; mode 600), read and checked at start; ``None``: unsigned link."""

    def __post_init__(self) -> None:
        if isinstance(self.airframe, str) and self.airframe not in AIRFRAME_PRESETS:
            raise ValueError(f"airframe: unknown preset {self.airframe!r}; presets are "
                             f"{', '.join(AIRFRAME_PRESETS)} (or give a table)")

    @property
    def airframe_params(self) -> Airframe:
        """The airframe, with a preset name resolved."""
        if isinstance(self.airframe, str):
            return AIRFRAME_PRESETS[self.airframe]
        return self.airframe


# ------------------------------------------------------------------------------ sections


class Home(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Geodetic origin of the ground frame G (ENU), WGS-84."""

    lat_deg: Annotated[float, msgspec.Meta(ge=-90.0, le=90.0)]
    """Latitude, degrees north."""
    lon_deg: Annotated[float, msgspec.Meta(ge=-180.0, le=180.0)]
    """Longitude, degrees east."""
    alt_m: Annotated[float, msgspec.Meta(ge=-500.0, le=10000.0)]
    """Altitude above the WGS-84 ellipsoid, m (as MAVLink HOME_POSITION's altitude: AMSL)."""


class TopologySection(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """(A, K) of SPEC §4; rows are the followers in the order ``vehicles`` lists them."""

    A: list[list[float]]
    """(N, N), ``A[i][j] > 0``: follower i hears follower j."""
    K: list[float | list[float]]
    """(N,) or the paper's diagonal (N, N): ``K[i] > 0``: follower i hears the leader."""


class SpacingSection(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Limits of the formation spacing d_FR (:class:`agent.formation.SpacingLimits`)."""

    d_min_m: Positive = 25.0
    """Smallest spacing, m (r_safe / 2)."""
    d_max_m: Positive = 100.0
    """Largest spacing, m (R'_safe / 2)."""
    rate_max_m_s: Positive = 20.0
    """Largest |d_FR'| of a change, m/s."""
    accel_max_m_s2: Positive = 8.0
    """Largest |d_FR''| of a change, m/s^2."""

    def __post_init__(self) -> None:
        if self.d_min_m > self.d_max_m:
            raise ValueError(f"d_min_m: {self.d_min_m} exceeds d_max_m {self.d_max_m}")

    def to_limits(self) -> SpacingLimits:
        return SpacingLimits(d_min_m=self.d_min_m, d_max_m=self.d_max_m,
                             rate_max_m_s=self.rate_max_m_s, accel_max_m_s2=self.accel_max_m_s2)


class FormationSection(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The shape the followers hold (in O_r, units of d_FR)."""

    shape: Literal["diamond", "square", "wedge", "line", "custom"] = "diamond"
    """A preset of :data:`agent.formation.SHAPES`, or ``custom`` with :attr:`offsets`."""
    offsets: list[list[float]] | None = None
    """Custom unit slots (N, 3) (forward, right, down), one per follower in order."""
    spacing: SpacingSection = SpacingSection()
    """Spacing limits."""


class Gains(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Gains of law (13) and of the distributed estimator."""

    lambda_x: Positive = 1.0
    """Position error decay rate lambda_x, 1/s."""
    lambda_v: Positive = 2.0
    """Velocity error decay rate lambda_v, 1/s."""
    kappa_per_s: Positive = 50.0
    """Consensus correction rate kappa of the estimator, 1/s."""

    def law(self) -> LawGains:
        return LawGains(lambda_x=self.lambda_x, lambda_v=self.lambda_v)

    def estimator(self) -> EstimatorGains:
        return EstimatorGains(kappa_per_s=self.kappa_per_s)


class Rates(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Loop and stream rates."""

    control_hz: Annotated[float, msgspec.Meta(ge=10.0, le=1000.0)] = 50.0
    """Control loop rate (law, estimator, conversion), Hz."""
    setpoint_hz: Annotated[float, msgspec.Meta(ge=SETPOINT_HZ_MIN, le=200.0)] = 20.0
    """Rate setpoints are streamed to the autopilot, Hz (never below 10)."""
    state_hz: Annotated[float, msgspec.Meta(ge=1.0, le=1000.0)] = 50.0
    """Rate the vehicle's state (and rho) is published on the bus, Hz."""
    max_setpoint_hz: Annotated[float, msgspec.Meta(ge=SETPOINT_HZ_MIN, le=1000.0)] = 50.0
    """Cap of the setpoints a follower sends on input arrivals, Hz (each arrival is stepped
    and sent at once unless the last such setpoint is younger than 1 / this; the link's
    bandwidth decides it: 50 Hz of 65-78 B setpoints is ~3.9 kB/s)."""

    def __post_init__(self) -> None:
        if self.max_setpoint_hz < self.setpoint_hz:
            raise ValueError(f"max_setpoint_hz: {self.max_setpoint_hz} is below setpoint_hz "
                             f"{self.setpoint_hz}, the floor")
        if self.state_hz > self.control_hz:
            raise ValueError(f"state_hz: {self.state_hz} exceeds control_hz {self.control_hz}: "
                             "a state is published at most once per control step")


class Timeouts(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How long data may be missing before the agent reacts (issue 9 item 7)."""

    leader_s: Positive = 1.0
    """The leader's rho is stale after this, s."""
    neighbour_s: Positive = 1.0
    """A neighbour's state / rho estimate is stale after this, s."""
    plan_s: Positive = 30.0
    """The leader holds no current plan for longer than this: stale, s."""
    degraded_hold_s: Positive = 10.0
    """Degraded policy: hold course and altitude this long, then loiter / return, s."""
    heartbeat_s: Positive = 3.0
    """The autopilot's HEARTBEAT is lost after this, s."""
    ack_s: Positive = 1.5
    """A MAVLink command is retried (or reported) when not acknowledged in this, s."""
    companion_loss_s: Annotated[float, msgspec.Meta(ge=0.0, le=300.0)] = 5.0
    """An autopilot whose guided mode never times out (ArduPlane) is set up to leave it
    this long after the agent's HEARTBEAT stops (a crashed agent: ArduPlane's GCS failsafe
    on the agent's system id, FS_LONG_TIMEOUT, RTL unless FS_LONG_ACTN already leaves
    GUIDED); restored when the agent stops cleanly. 0: the autopilot's failsafe is left
    as it is (a killed agent then leaves ArduPlane flying its last heading), s."""


ZENOH_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")
"""A Zenoh endpoint as the config and ``swarm-agent run --zenoh-*`` accept it."""


class BusSection(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The Zenoh session of each agent (``--zenoh-connect`` / ``--zenoh-listen`` override)."""

    mode: Literal["peer", "client"] = "peer"
    """``peer`` (default: agents on one machine or a LAN) or ``client`` of a Zenoh router."""
    listen: list[str] = msgspec.field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    """Zenoh endpoints to listen on (peer mode), e.g. ``tcp/127.0.0.1:7447``."""
    connect: list[str] = msgspec.field(default_factory=list)
    """Zenoh endpoints to connect to (other peers, or the router in client mode)."""
    multicast_scouting: bool = False
    """Zenoh multicast scouting (off: only the endpoints above are used)."""

    def __post_init__(self) -> None:
        for name, eps in (("listen", self.listen), ("connect", self.connect)):
            for ep in eps:
                if not ZENOH_ENDPOINT.match(ep):
                    raise ValueError(f"{name}: {ep!r} is not a Zenoh endpoint "
                                     "(e.g. tcp/127.0.0.1:7447)")
        if self.mode == "client" and not self.connect:
            raise ValueError("connect: client mode needs connect endpoints (the router)")


class _MissionFile(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    schema: str
    swarm: Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_-]{1,64}$")]
    law_mode: Literal["paper", "distributed"] = "distributed"
    home: Home
    vehicles: Annotated[list[Vehicle], msgspec.Meta(min_length=2, max_length=1000)]
    topology: TopologySection
    formation: FormationSection = FormationSection()
    gains: Gains = Gains()
    rates: Rates = Rates()
    timeouts: Timeouts = Timeouts()
    bus: BusSection = BusSection()


@dataclass(frozen=True, kw_only=True)
class MissionConfig:
    """A validated mission: the file's sections, plus what they resolve to.

    Build it with :func:`load_config` (a file) or :func:`parse_config` (a mapping).
    """

    swarm: str
    """Swarm name: the bus namespace ``swarmlink/<swarm>/...``."""
    law_mode: Literal["paper", "distributed"]
    """Law (13) as published, or distributed with the estimator."""
    home: Home
    """Geodetic origin of G."""
    vehicles: tuple[Vehicle, ...]
    """Every vehicle, in file order."""
    formation: FormationSection
    gains: Gains
    rates: Rates
    timeouts: Timeouts
    bus: BusSection
    topology_section: TopologySection
    """(A, K) as the file gives them."""
    topology: Topology = field(compare=False)
    """(A, K) validated: every follower is reached from the leader (L + K, its inverse)."""
    slots: tuple[tuple[float, float, float], ...]
    """Unit slot of each follower in O_r (forward, right, down), in follower order."""

    @property
    def leader(self) -> Vehicle:
        return next(v for v in self.vehicles if v.role == "leader")

    @property
    def followers(self) -> tuple[Vehicle, ...]:
        """Followers in topology order (row i of A and K is followers[i])."""
        return tuple(v for v in self.vehicles if v.role == "follower")

    def vehicle(self, vehicle_id: int) -> Vehicle:
        """The vehicle with this mission id (KeyError if none)."""
        for v in self.vehicles:
            if v.id == vehicle_id:
                return v
        raise KeyError(f"no vehicle with id {vehicle_id}")

    def follower_index(self, vehicle_id: int) -> int:
        """Row of A and K of this follower (ValueError for the leader or an unknown id)."""
        for i, v in enumerate(self.followers):
            if v.id == vehicle_id:
                return i
        raise ValueError(f"vehicle {vehicle_id} is not a follower of this mission")


# --------------------------------------------------------------------------------- loading

_AT = re.compile(r"^(?P<reason>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)
_UNKNOWN = re.compile(r"^Object contains unknown field `(?P<key>[^`]*)`$")
_FIELD = re.compile(r"^(?P<key>[A-Za-z_][A-Za-z0-9_]*): (?P<reason>.*)$", re.S)
_MISSING = re.compile(r"^Object missing required field `(?P<key>[^`]*)`$")


def _error_from_msgspec(exc: msgspec.ValidationError) -> ConfigError:
    """Turn msgspec's ``reason - at `$.a.b[2]``` into (path ``a.b[2]``, reason)."""
    m = _AT.match(str(exc))
    reason, path = (m.group("reason"), m.group("path") or "") if m else (str(exc), "")
    path = path.removeprefix(".")
    own = _FIELD.match(reason)  # our __post_init__ checks say which field: "key: reason"
    if own:
        key = own.group("key")
        return ConfigError(f"{path}.{key}" if path else key, own.group("reason"))
    for pattern, what in ((_UNKNOWN, "unknown key"), (_MISSING, "required key missing")):
        k = pattern.match(reason)
        if k:
            key = k.group("key")
            return ConfigError(f"{path}.{key}" if path else key, what)
    return ConfigError(path, reason)


def parse_config(data: Any) -> MissionConfig:
    """Validate a decoded config mapping (from TOML or JSON) into a :class:`MissionConfig`."""
    if not isinstance(data, Mapping):
        raise ConfigError("", "a mission config must be a table / object at the top level")
    if data.get("schema") != SCHEMA:
        raise ConfigError("schema", f"must be {SCHEMA!r}, got {data.get('schema')!r}")
    try:
        raw = msgspec.convert(dict(data), _MissionFile)
    except msgspec.ValidationError as exc:
        raise _error_from_msgspec(exc) from None
    return _resolve(raw)


def _resolve(raw: _MissionFile) -> MissionConfig:
    ids: dict[int, int] = {}
    sysids: dict[int, int] = {}
    for i, v in enumerate(raw.vehicles):
        if v.id in ids:
            raise ConfigError(f"vehicles[{i}].id", f"id {v.id} is already vehicles[{ids[v.id]}]'s")
        if v.sysid in sysids:
            raise ConfigError(f"vehicles[{i}].sysid",
                              f"sysid {v.sysid} is already vehicles[{sysids[v.sysid]}]'s")
        ids[v.id] = sysids[v.sysid] = i
    leaders = [i for i, v in enumerate(raw.vehicles) if v.role == "leader"]
    if len(leaders) != 1:
        raise ConfigError("vehicles", f"exactly one vehicle must have role 'leader', "
                                      f"found {len(leaders)}")
    followers = [v for v in raw.vehicles if v.role == "follower"]
    n = len(followers)
    try:
        topology = Topology.of(raw.topology.A, raw.topology.K)
    except TopologyError as exc:
        reason = str(exc)
        if exc.unreachable:
            names = ", ".join(f"id {followers[i].id}" for i in exc.unreachable if i < n)
            reason = (f"the leader does not reach follower(s) {names} through the graph "
                      "(rows of A and K follow the followers in vehicles order)")
        raise ConfigError("topology", reason) from None
    if topology.size != n:
        raise ConfigError("topology.A", f"A is {topology.size} x {topology.size} but the "
                                        f"mission has {n} followers")
    loss = raw.timeouts.companion_loss_s
    if 0.0 < loss < 1.0:
        raise ConfigError("timeouts.companion_loss_s", f"must be 0 (off) or 1..300 s "
                          f"(ArduPlane's FS_LONG_TIMEOUT range), got {loss:g}")
    fm = raw.formation
    try:
        if fm.shape == "custom":
            if fm.offsets is None:
                raise ConfigError("formation.offsets", "shape 'custom' needs offsets")
            slots = custom_offsets(fm.offsets, n)
        else:
            if fm.offsets is not None:
                raise ConfigError("formation.offsets",
                                  f"offsets are only for shape 'custom', not {fm.shape!r}")
            assert fm.shape in SHAPES
            slots = shape_offsets(fm.shape, n)
    except FormationError as exc:
        key = "formation.offsets" if fm.shape == "custom" else "formation.shape"
        raise ConfigError(key, str(exc)) from None
    return MissionConfig(
        swarm=raw.swarm, law_mode=raw.law_mode, home=raw.home, vehicles=tuple(raw.vehicles),
        formation=fm, gains=raw.gains, rates=raw.rates, timeouts=raw.timeouts, bus=raw.bus,
        topology_section=raw.topology, topology=topology,
        slots=tuple((float(a), float(b), float(c)) for a, b, c in np.asarray(slots)),
    )


def load_config(path: str | Path) -> MissionConfig:
    """Read and validate a mission config file (``.toml`` or ``.json``)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".toml", ".json"):
        raise ConfigError("", f"{p.name}: the file must end in .toml or .json")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError("", f"cannot read {p}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
        data = tomllib.loads(text) if suffix == ".toml" else json.loads(text)
    except UnicodeDecodeError as exc:
        raise ConfigError("", f"not UTF-8 text: {exc}") from None
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError("", f"not valid {suffix[1:].upper()}: {exc}") from None
    return parse_config(data)


__all__ = [
    "AIRFRAME_PRESETS",
    "SCHEMA",
    "SETPOINT_HZ_MIN",
    "Airframe",
    "BusSection",
    "ConfigError",
    "FormationSection",
    "Gains",
    "Home",
    "MissionConfig",
    "Rates",
    "SpacingSection",
    "Timeouts",
    "TopologySection",
    "Vehicle",
    "ZENOH_ENDPOINT",
    "load_config",
    "parse_config",
]
