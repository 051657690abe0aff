"""The swarm's one wire schema (SPEC §7, issue 9 item 2): every message that crosses the
Zenoh bus, and the plan file ``swarm-gcs plan --json`` writes, as frozen msgspec structs.

Conventions, for every message:

- **Versioned**: each struct carries a ``schema`` tag, ``swarmlink.<kind>/<version>``
  (:data:`SCHEMAS`); a payload with an unknown or missing tag is refused.
- **Units in field names**: ``_m``, ``_m_s``, ``_m_s2``, ``_m_s3``, ``_rad``, ``_deg``,
  ``_s``. Vectors are in the ground frame G, East-North-Up, metres, about the mission's
  geodetic home (:class:`agent.config.Home`); ``chi_rad`` is the course from east
  towards north, ``gamma_rad`` the flight-path angle, + climbing (SPEC §2).
- **Validated at decode and at construction**: types, shapes (``path_m`` P x 3,
  ``safety_radii_m`` of length P - 1, ...), ranges, and finiteness (every float has a
  finite range, so NaN and infinities are refused). A bad payload raises
  :class:`WireError` (a ``ValueError``) with the reason, and never reaches the core.
- **One encode/decode pair**: :func:`encode` / :func:`decode`, MessagePack on the bus
  (``fmt="msgpack"``, the default) and JSON for files (``fmt="json"``), the same
  structs and the same validation either way.

Messages: :class:`VehicleState`, :class:`LeaderReference` (rho, the 15 numbers law (13)
needs), :class:`Plan` (with an optional planner :class:`PlanReport`), :class:`Formation`,
:class:`Obstacles`, :class:`Event`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from functools import cache
from typing import Annotated, Any, Literal, TypeVar, Union

import msgspec
import numpy as np
import numpy.typing as npt

from agent.formation import (
    A_,
    D_,
    DD_,
    DDD_,
    J_,
    R_,
    REF_DIM,
    SHAPES,
    V_,
    FormationError,
    custom_offsets,
    make_reference,
)
from agent.topology import Topology, TopologyError

FloatArray = npt.NDArray[np.float64]

MAX_PAYLOAD_BYTES = 1 << 20
"""Largest payload :func:`decode` looks at (1 MiB); larger ones are refused unread."""
MAX_ITEMS = 10_000
"""Largest number of path points, obstacles, slots or schedule entries in one message."""

# -------------------------------------------------------------------- bounded scalars
# Every float has a finite range: msgspec refuses NaN and +-inf against ``ge``/``le``.
Coord = Annotated[float, msgspec.Meta(ge=-1e7, le=1e7)]
"""A coordinate in G, m (|x| <= 10^7 m: beyond that it is not a position on this earth)."""
Speed = Annotated[float, msgspec.Meta(ge=-1000.0, le=1000.0)]
"""A velocity component, m/s."""
Accel = Annotated[float, msgspec.Meta(ge=-1000.0, le=1000.0)]
"""An acceleration component, m/s^2."""
Jerk = Annotated[float, msgspec.Meta(ge=-1e4, le=1e4)]
"""A jerk component, m/s^3."""
TimeS = Annotated[float, msgspec.Meta(ge=0.0, le=1e10)]
"""A time stamp, s (mission time or Unix time; >= 0)."""
Seq = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
"""A sequence number or version, counting up from 0."""
VehicleId = Annotated[int, msgspec.Meta(ge=0, le=65535)]
"""A vehicle id of the mission config (not the MAVLink system id)."""
Length = Annotated[float, msgspec.Meta(gt=0.0, le=1e5)]
"""A positive length (radius, spacing), m."""
Short = Annotated[str, msgspec.Meta(max_length=64)]
Name = Annotated[str, msgspec.Meta(pattern=r"^[a-z][a-z0-9_.-]{0,63}$")]
"""A lower-case identifier (algorithm names, event kinds, sources)."""

Vec3 = tuple[Coord, Coord, Coord]
Vel3 = tuple[Speed, Speed, Speed]
Acc3 = tuple[Accel, Accel, Accel]
Jerk3 = tuple[Jerk, Jerk, Jerk]

Health = Literal["ok", "degraded", "failsafe"]
"""``ok``: flying the formation; ``degraded``: a degraded policy is in force (stale
data, see issue 9 item 7); ``failsafe``: the autopilot's own failsafe has taken over."""

PlanStatus = Literal["ok", "budget_exhausted", "timeout", "invalid_output"]
"""As ``gcs.planning.PlanStatus``; only ``ok`` plans carry a path to fly."""

Severity = Literal["debug", "info", "warning", "error", "critical"]


class WireError(ValueError):
    """A payload or message that does not satisfy the schema."""

    def __init__(self, reason: str, *, schema: str | None = None) -> None:
        super().__init__(reason if schema is None else f"{schema}: {reason}")
        self.reason: str = reason
        """Why it was refused (msgspec's message names the field path, ``$.path_m[3]``)."""
        self.schema: str | None = schema
        """The schema that was expected, when one was."""


def _check(cond: bool, message: str) -> None:
    """Raise inside ``__post_init__``; msgspec turns it into a ValidationError on decode."""
    if not cond:
        raise ValueError(message)


class _Message(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True,
               tag_field="schema"):
    """Base of every wire message (frozen, unknown fields refused, tagged by ``schema``)."""


# ------------------------------------------------------------------------- vehicle state


class VehicleState(_Message, tag="swarmlink.state/2", frozen=True, kw_only=True,
                   forbid_unknown_fields=True):
    """One vehicle's state as its agent knows it from the autopilot's telemetry.

    Published best effort at the control rate on ``swarmlink/<swarm>/vehicle/<id>/state``.
    """

    vehicle_id: VehicleId
    """The vehicle (mission config id)."""
    time_s: TimeS
    """When the state was valid, s."""
    seq: Seq
    """Counts up by one per message from this vehicle; receivers drop older ones."""
    position_enu_m: Vec3
    """Position r in G (ENU), m."""
    velocity_enu_m_s: Vel3
    """Velocity v in G, m/s."""
    acceleration_enu_m_s2: Acc3
    """Acceleration in G, m/s^2 (0 when the autopilot does not report it)."""
    v_g_m_s: Annotated[float, msgspec.Meta(ge=0.0, le=1000.0)]
    """Track speed v_g = |v|, m/s."""
    gamma_rad: Annotated[float, msgspec.Meta(ge=-math.pi / 2, le=math.pi / 2)]
    """Flight-path angle gamma, rad, + climbing."""
    chi_rad: Annotated[float, msgspec.Meta(ge=-math.pi, le=math.pi)]
    """Course chi, rad, from east towards north."""
    mode: Short = ""
    """The autopilot's flight mode as it names it (``OFFBOARD``, ``GUIDED``, ...)."""
    armed: bool = False
    """Whether the autopilot reports itself armed."""
    health: Health = "ok"
    """The agent's view of itself, see :data:`Health`."""
    link_quality: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 1.0
    """Share of the expected autopilot telemetry received over the last second, 0..1."""
    setpoint_rate_hz: Annotated[float, msgspec.Meta(ge=0.0, le=1000.0)] | None = None
    """Guidance setpoints the agent sent to the autopilot over the last second, Hz; None
    while it does not stream (or has streamed for less than a second). Added in
    ``swarmlink.state/2`` (``/1`` had no such field)."""


# ----------------------------------------------------------------------- leader reference


class LeaderReference(_Message, tag="swarmlink.rho/2", frozen=True, kw_only=True,
                      forbid_unknown_fields=True):
    """The leader reference rho (:data:`agent.formation.REF_DIM` = 15 numbers):
    ``(r, v, a, j, d, d_dot, d_ddot)`` (see :mod:`agent.formation`).

    The leader publishes its own on ``swarmlink/<swarm>/vehicle/<leader>/rho``
    (``source="leader"``); in distributed mode each follower publishes its estimate
    rho-hat on its own key (``source="estimate"``) for the followers that hear it.
    """

    vehicle_id: VehicleId
    """Who published it (the leader, or the follower whose estimate this is)."""
    source: Literal["leader", "estimate"]
    """The leader's own reference, or a follower's consensus estimate of it."""
    time_s: TimeS
    """When rho was valid, s."""
    leader_time_s: TimeS
    """The newest leader rho this one is built from, s: ``time_s`` for the leader's own; for
    an estimate, the newest leader sample that reached it through the graph (directly or in
    a neighbour's estimate). Receivers judge staleness by it, not only by ``time_s``: a
    follower's estimate is stamped fresh at every relay, so followers that hear each other
    in a cycle would otherwise keep a dead leader's estimate "fresh" among themselves (a
    bench mission's followers did for 50 s, the estimate extrapolated until they flew off
    at full speed towards the ground). Added in ``swarmlink.rho/2``."""
    seq: Seq
    """Counts up by one per message from this publisher."""
    plan_id: Seq
    """The plan the leader is flying (the estimate carries the one it last heard)."""
    position_enu_m: Vec3
    """Leader position r, m."""
    velocity_enu_m_s: Vel3
    """Leader velocity v, m/s."""
    acceleration_enu_m_s2: Acc3
    """Leader acceleration a, m/s^2."""
    jerk_enu_m_s3: Jerk3
    """Leader jerk j, m/s^3."""
    spacing_m: Length
    """Formation reference spacing d_FR in force (smoothed), m."""
    spacing_rate_m_s: Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)]
    """d_FR', m/s."""
    spacing_accel_m_s2: Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)]
    """d_FR'', m/s^2."""

    def to_array(self) -> FloatArray:
        """rho as the (REF_DIM,) vector the law and the estimator take."""
        return make_reference(
            np.array(self.position_enu_m), np.array(self.velocity_enu_m_s),
            np.array(self.acceleration_enu_m_s2), np.array(self.jerk_enu_m_s3),
            (self.spacing_m, self.spacing_rate_m_s, self.spacing_accel_m_s2),
        )

    @classmethod
    def from_array(cls, rho: FloatArray, *, vehicle_id: int, source: Literal["leader", "estimate"],
                   time_s: float, seq: int, plan_id: int,
                   leader_time_s: float | None = None) -> LeaderReference:
        """Pack a (REF_DIM,) rho vector (``leader_time_s`` None: ``time_s``, the leader's
        own); raises :class:`WireError` when it is out of range."""
        arr = np.asarray(rho, dtype=np.float64)
        if arr.shape != (REF_DIM,):
            raise WireError(f"rho must have shape ({REF_DIM},), got {arr.shape}",
                            schema="swarmlink.rho/2")

        def vec(s: slice) -> tuple[float, float, float]:
            x, y, z = (float(c) for c in arr[s])
            return (x, y, z)

        return build(cls, vehicle_id=vehicle_id, source=source, time_s=time_s,
                      leader_time_s=time_s if leader_time_s is None else leader_time_s, seq=seq,
                      plan_id=plan_id, position_enu_m=vec(R_), velocity_enu_m_s=vec(V_),
                      acceleration_enu_m_s2=vec(A_), jerk_enu_m_s3=vec(J_),
                      spacing_m=float(arr[D_]), spacing_rate_m_s=float(arr[DD_]),
                      spacing_accel_m_s2=float(arr[DDD_]))


# ---------------------------------------------------------------------------------- plan


class PlanIteration(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One planner iteration (algorithm 1 is run k times per round)."""

    samples: Annotated[int, msgspec.Meta(ge=0)]
    """Samples drawn (0 for an iteration not run)."""
    time_s: Annotated[float, msgspec.Meta(ge=0.0, le=1e6)]
    """Wall time it took, s."""
    cost: Annotated[float, msgspec.Meta(ge=0.0, le=1e12)] | None
    """Cost (5) of the best path so far, None without a path."""
    length_m: Annotated[float, msgspec.Meta(ge=0.0, le=1e9)] | None
    """Length of the best path so far, m, None without a path."""


class Bounds(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """An axis-aligned box in G, m."""

    min_m: Vec3
    max_m: Vec3

    def __post_init__(self) -> None:
        _check(all(a < b for a, b in zip(self.min_m, self.max_m, strict=True)),
               "bounds need min_m < max_m on every axis")


class Sphere(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A no-fly sphere."""

    center_enu_m: Vec3
    """Centre in G, m."""
    radius_m: Length
    """Radius, m."""


class Cone(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A terrain peak: a right circular cone standing on z = 0."""

    base_center_en_m: tuple[Coord, Coord]
    """Centre of the base (east, north), m."""
    base_radius_m: Length
    """Base radius, m."""
    height_m: Length
    """Apex height above z = 0, m."""


class PlanScene(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """The scene a plan was made in (the planner report's ``scene``)."""

    env: Short
    """Scene family (``simple``, ``general``, ``complex``) or a mission's own name."""
    seed: Annotated[int, msgspec.Meta(ge=0)] | None
    """Scene seed, None for a scene that was not generated."""
    bounds: Bounds
    spheres: Annotated[tuple[Sphere, ...], msgspec.Meta(max_length=MAX_ITEMS)]
    cones: Annotated[tuple[Cone, ...], msgspec.Meta(max_length=MAX_ITEMS)]
    start_m: Vec3
    goal_m: Vec3
    goal_radius_m: Length


ParamValue = Union[int, float, bool, str, tuple[float, ...], None]  # noqa: UP007


class PlanReport(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """What the planner adds for people and plots; agents do not need it."""

    scene: PlanScene
    params: dict[Short, ParamValue]
    """Every ``gcs.planning.PlannerParams`` field by name (``PlannerParams.to_dict()``)."""
    iterations: Annotated[tuple[PlanIteration, ...], msgspec.Meta(max_length=1000)]
    """One per iteration, in order."""


class Plan(_Message, tag="swarmlink.plan/2", frozen=True, kw_only=True,
           forbid_unknown_fields=True):
    """A leader path P with its safety radii R (SPEC §5), published reliably on
    ``swarmlink/<swarm>/plan`` and written by ``swarm-gcs plan --json``.

    ``swarmlink.plan/2`` supersedes the planner's ``swarmlink.plan/1`` document: the same
    information (path, safety radii, statistics, and the scene / params / iterations in
    :attr:`report`), one definition. A plan with ``status != "ok"`` has no path (P = 0):
    it reports a failed planning round and is never flown.
    """

    plan_id: Seq
    """Increases with every new plan of a mission; the leader switches to a higher one."""
    time_s: TimeS
    """When the plan was issued, s."""
    status: PlanStatus = "ok"
    """Outcome of the planning round (:data:`PlanStatus`)."""
    algorithm: Name = "external"
    """Planner that made it (``improved``, ``informed``, ``target-bias``), ``external``
    for a path given by hand or by a test."""
    path_m: Annotated[tuple[Vec3, ...], msgspec.Meta(max_length=MAX_ITEMS)]
    """Vertices P (P x 3) in G from the leader's position to the goal, m."""
    safety_radii_m: Annotated[tuple[Length, ...], msgspec.Meta(max_length=MAX_ITEMS)]
    """R, one per segment (P - 1 values): clearance clipped to [r_safe, R'_safe], m."""
    cost: Annotated[float, msgspec.Meta(ge=0.0, le=1e12)] | None = None
    """Cost (5) of the path, None when unknown."""
    length_m: Annotated[float, msgspec.Meta(ge=0.0, le=1e9)] | None = None
    """Path length, m."""
    mean_turn_deg: Annotated[float, msgspec.Meta(ge=0.0, le=180.0)] | None = None
    """Mean turn angle at the interior vertices, degrees."""
    planning_time_s: Annotated[float, msgspec.Meta(ge=0.0, le=1e6)] | None = None
    """Wall time of the planning round, s."""
    samples: Annotated[int, msgspec.Meta(ge=0)] | None = None
    """Samples drawn in the planning round."""
    reason: Annotated[str, msgspec.Meta(max_length=256)] = ""
    """Why the plan was made, for people and records (``initial``, ``segment 3 blocked``)."""
    report: PlanReport | None = None
    """Planner details (scene, params, iterations); None on the bus when not needed."""

    def __post_init__(self) -> None:
        p = len(self.path_m)
        if self.status == "ok":
            _check(p >= 2, f"an ok plan needs at least 2 path points, got {p}")
        else:
            _check(p == 0, f"a plan with status {self.status!r} has no path, got {p} points")
        _check(len(self.safety_radii_m) == max(p - 1, 0),
               f"safety_radii_m needs one value per segment ({max(p - 1, 0)}), "
               f"got {len(self.safety_radii_m)}")
        for i in range(p - 1):
            a, b = self.path_m[i], self.path_m[i + 1]
            _check(math.dist(a, b) > 1e-6, f"path_m has a zero-length segment {i}")

    @property
    def flyable(self) -> bool:
        """True for an ``ok`` plan (which then has a path)."""
        return self.status == "ok"

    def path_array(self) -> FloatArray:
        """The path as a (P, 3) float array."""
        return np.array(self.path_m, dtype=np.float64).reshape(-1, 3)


# ----------------------------------------------------------------------------- formation


class Formation(_Message, tag="swarmlink.formation-spec/2", frozen=True, kw_only=True,
                forbid_unknown_fields=True):
    """The formation the followers hold, published reliably on ``swarmlink/<swarm>/formation``:
    shape, slots, spacing schedule and the topology (A, K) with its version.

    ``/2`` carries the look-ahead spacing schedule the leader flies
    (:class:`agent.formation.SpacingSchedule`'s plateaus: narrowed before a narrower segment,
    widened only once the formation is past it), where ``/1`` carried R / 2 per segment.
    (Not to be confused with ``swarmlink.formation/1``, the report of ``swarm-gcs formation``.)
    """

    version: Seq
    """Increases with every change; receivers keep the highest."""
    time_s: TimeS
    """When it was issued, s."""
    law_mode: Literal["paper", "distributed"]
    """Law (13) as published (``paper``) or with the consensus estimator (``distributed``)."""
    shape: Literal["diamond", "square", "wedge", "line", "custom"]
    """The preset the slots come from, or ``custom``."""
    follower_ids: Annotated[tuple[VehicleId, ...], msgspec.Meta(min_length=1, max_length=1000)]
    """Vehicle ids of followers 0..N-1: row i of A and K and slot i are follower_ids[i]."""
    slots: Annotated[tuple[Vec3, ...], msgspec.Meta(max_length=1000)]
    """Unit offsets s_i in O_r (forward, right, down) in units of d_FR, one per follower."""
    topology_version: Seq
    """Version of (A, K); bumped whenever they change."""
    A: tuple[tuple[Annotated[float, msgspec.Meta(ge=0.0, le=1e6)], ...], ...]
    """(N, N) adjacency, ``A[i][j] > 0``: follower i hears follower j."""
    K: tuple[Annotated[float, msgspec.Meta(ge=0.0, le=1e6)], ...]
    """(N,) leader links, ``K[i] > 0``: follower i hears the leader."""
    spacing_plan_id: Seq
    """The plan the spacing schedule belongs to."""
    spacing_levels_m: Annotated[tuple[Length, ...],
                                msgspec.Meta(min_length=1, max_length=MAX_ITEMS)]
    """d_FR targets the leader asks for along that plan, in order (K values), m: the
    plateaus of its :class:`agent.formation.SpacingSchedule` at the cruise speed."""
    spacing_from_m: Annotated[tuple[Coord, ...], msgspec.Meta(max_length=MAX_ITEMS)]
    """Leader progress along the plan (polyline arc length from its first point, m) from
    which each level after the first is asked for: K - 1 increasing values (the first level
    holds before the first of them)."""

    def __post_init__(self) -> None:
        n = len(self.follower_ids)
        _check(len(set(self.follower_ids)) == n, "follower_ids must be distinct")
        _check(len(self.slots) == n, f"slots needs one per follower ({n}), got {len(self.slots)}")
        _check(len(self.K) == n and len(self.A) == n and all(len(row) == n for row in self.A),
               f"A must be {n} x {n} and K of length {n} (one per follower)")
        try:
            custom_offsets(self.slots, n)
            Topology.of(self.A, self.K)
        except (FormationError, TopologyError) as exc:
            raise ValueError(str(exc)) from None
        _check(self.shape == "custom" or self.shape in SHAPES, f"unknown shape {self.shape!r}")
        k = len(self.spacing_levels_m)
        _check(len(self.spacing_from_m) == k - 1,
               f"spacing_from_m needs one value per level after the first ({k - 1}), "
               f"got {len(self.spacing_from_m)}")
        steps = self.spacing_from_m
        _check(all(steps[i] < steps[i + 1] for i in range(len(steps) - 1)),
               "spacing_from_m must increase")

    def topology(self) -> Topology:
        """(A, K) as a validated :class:`~agent.topology.Topology`."""
        return Topology.of(self.A, self.K)

    def slots_array(self) -> FloatArray:
        return np.array(self.slots, dtype=np.float64).reshape(-1, 3)


# ----------------------------------------------------------------------------- obstacles


class Obstacles(_Message, tag="swarmlink.obstacles/1", frozen=True, kw_only=True,
                forbid_unknown_fields=True):
    """The obstacles in force, published reliably on ``swarmlink/<swarm>/obstacles``
    whenever they change (SPEC §5's dynamic changes)."""

    version: Seq
    """Increases with every change; receivers keep the highest."""
    time_s: TimeS
    """From when they are in force, s."""
    spheres: Annotated[tuple[Sphere, ...], msgspec.Meta(max_length=MAX_ITEMS)] = ()
    cones: Annotated[tuple[Cone, ...], msgspec.Meta(max_length=MAX_ITEMS)] = ()


# --------------------------------------------------------------------------------- events


class Event(_Message, tag="swarmlink.event/1", frozen=True, kw_only=True,
            forbid_unknown_fields=True):
    """Something that happened (a degraded policy, a plan switch, a failsafe...), published
    reliably on ``swarmlink/<swarm>/events/<source>``."""

    source: Name
    """Who says it: ``vehicle.<id>`` or ``gcs``."""
    time_s: TimeS
    seq: Seq
    """Counts up per source."""
    kind: Name
    """What happened, e.g. ``degraded``, ``recovered``, ``plan_switched``, ``failsafe``."""
    severity: Severity = "info"
    text: Annotated[str, msgspec.Meta(max_length=512)] = ""
    """A sentence for people."""
    vehicle_id: VehicleId | None = None
    """The vehicle concerned, if any."""


# ------------------------------------------------------------------------- encode/decode

Message = Union[VehicleState, LeaderReference, Plan, Formation, Obstacles, Event]  # noqa: UP007
MESSAGE_TYPES: tuple[type[_Message], ...] = (VehicleState, LeaderReference, Plan, Formation,
                                             Obstacles, Event)
SCHEMAS: dict[str, type[_Message]] = {str(t.__struct_config__.tag): t for t in MESSAGE_TYPES}
"""Schema tag -> message type."""

T = TypeVar("T", bound=_Message)
Format = Literal["msgpack", "json"]


def schema_of(kind: type[_Message]) -> str:
    """The ``schema`` tag of a message type."""
    for tag, t in SCHEMAS.items():
        if t is kind:
            return tag
    raise TypeError(f"{kind!r} is not a wire message type")


@cache
def _decoder(fmt: Format) -> Any:
    if fmt == "json":
        return msgspec.json.Decoder(Message)
    return msgspec.msgpack.Decoder(Message)


_ENCODERS: dict[str, msgspec.msgpack.Encoder | msgspec.json.Encoder] = {
    "msgpack": msgspec.msgpack.Encoder(), "json": msgspec.json.Encoder()}


def encode(msg: _Message, *, fmt: Format = "msgpack") -> bytes:
    """Serialise a message (MessagePack for the bus, JSON for files).

    The bytes are checked with the receivers' decoder before they are returned, so a
    message built directly with out-of-range values (struct constructors do not check
    :class:`msgspec.Meta` ranges) raises :class:`WireError` here instead of going out.
    """
    if not isinstance(msg, MESSAGE_TYPES):
        raise TypeError(f"not a wire message: {type(msg).__name__}")
    if fmt not in _ENCODERS:
        raise ValueError(f"unknown format {fmt!r}; use 'msgpack' or 'json'")
    data: bytes = _ENCODERS[fmt].encode(msg)
    decode(data, type(msg), fmt=fmt)  # the receivers' check, here
    return data


def decode(data: bytes | bytearray | memoryview, expected: type[T] | None = None, *,
           fmt: Format = "msgpack") -> Any:
    """Parse and validate one message.

    ``expected`` restricts it to one type (its ``schema`` tag must match); without it any
    message of :data:`MESSAGE_TYPES` is accepted. Raises :class:`WireError` with the reason
    for anything else: not bytes, too large, malformed, wrong or missing schema, wrong
    types or shapes, out of range, non-finite.
    """
    schema = None if expected is None else schema_of(expected)
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError(f"payload must be bytes, got {type(data).__name__}", schema=schema)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise WireError(f"payload of {len(data)} bytes exceeds {MAX_PAYLOAD_BYTES}",
                        schema=schema)
    if fmt not in ("msgpack", "json"):
        raise ValueError(f"unknown format {fmt!r}; use 'msgpack' or 'json'")
    try:
        # always through the tagged union, so that the ``schema`` tag is required
        msg = _decoder(fmt).decode(data)
    except msgspec.ValidationError as exc:
        raise WireError(str(exc), schema=schema) from None
    except msgspec.DecodeError as exc:
        raise WireError(f"malformed {fmt}: {exc}", schema=schema) from None
    except RecursionError:
        raise WireError("payload nested too deeply", schema=schema) from None
    if expected is not None and not isinstance(msg, expected):
        raise WireError(f"got a {msg.__struct_config__.tag} message", schema=schema)
    return msg


def build(kind: type[T], /, **fields: Any) -> T:
    """Construct and validate a message from plain values (lists for tuples, ints for
    floats are fine); raises :class:`WireError` with the reason, like :func:`decode`.

    (Calling the struct directly validates what ``__post_init__`` checks but not the
    ranges of :mod:`msgspec.Meta`; use this when the values come from outside.
    :func:`encode` checks them in any case.)
    """
    try:
        return msgspec.convert(fields, kind)
    except msgspec.ValidationError as exc:
        raise WireError(str(exc), schema=schema_of(kind)) from None


# ----------------------------------------------------------------- planner -> Plan helpers


def _finite_or_none(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def plan_report(scene: Mapping[str, Any], params: Mapping[str, Any],
                iterations: Iterable[Mapping[str, Any]]) -> PlanReport:
    """A :class:`PlanReport` from the planner's plain data: ``Scene.to_dict()``,
    ``PlannerParams.to_dict()`` and per-iteration ``{"samples", "time_s", "cost",
    "length_m"}`` mappings (NaN cost / length become None). No ``gcs`` import needed."""
    try:
        sc = {
            "env": scene["env"], "seed": scene.get("seed"),
            "bounds": {"min_m": scene["bounds"]["min"], "max_m": scene["bounds"]["max"]},
            "spheres": [{"center_enu_m": s["center"], "radius_m": s["radius"]}
                        for s in scene["spheres"]],
            "cones": [{"base_center_en_m": c["base_center"], "base_radius_m": c["base_radius"],
                       "height_m": c["height"]} for c in scene["cones"]],
            "start_m": scene["start"], "goal_m": scene["goal"],
            "goal_radius_m": scene["goal_radius"],
        }
        its = [{"samples": int(it["samples"]), "time_s": float(it["time_s"]),
                "cost": _finite_or_none(it["cost"]), "length_m": _finite_or_none(it["length_m"])}
               for it in iterations]
    except (KeyError, TypeError) as exc:
        raise WireError(f"planner data is missing or malformed: {exc!r}",
                        schema="swarmlink.plan/2") from None
    par = {k: (tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else v)
           for k, v in params.items()}
    try:
        return msgspec.convert({"scene": sc, "params": par, "iterations": its}, PlanReport)
    except msgspec.ValidationError as exc:
        raise WireError(str(exc), schema="swarmlink.plan/2") from None


def make_plan(*, plan_id: int, time_s: float, path: Any, safety_radii: Any,
              status: str = "ok", algorithm: str = "external", cost: float | None = None,
              length_m: float | None = None, mean_turn_deg: float | None = None,
              planning_time_s: float | None = None, samples: int | None = None,
              reason: str = "", report: PlanReport | None = None) -> Plan:
    """A validated :class:`Plan` from arrays (``path`` (P, 3), ``safety_radii`` (P - 1,));
    NaN statistics become None. Raises :class:`WireError` with the reason."""
    pts = np.asarray(path, dtype=np.float64)
    radii = np.asarray(safety_radii, dtype=np.float64)
    if pts.size == 0:
        pts = pts.reshape(0, 3)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise WireError(f"path must be P x 3, got shape {pts.shape}", schema="swarmlink.plan/2")
    return build(Plan, plan_id=plan_id, time_s=time_s, status=status, algorithm=algorithm,
                  path_m=pts.tolist(), safety_radii_m=radii.reshape(-1).tolist(),
                  cost=_finite_or_none(cost), length_m=_finite_or_none(length_m),
                  mean_turn_deg=_finite_or_none(mean_turn_deg),
                  planning_time_s=_finite_or_none(planning_time_s), samples=samples,
                  reason=reason, report=report)


__all__ = [
    "MAX_PAYLOAD_BYTES",
    "MESSAGE_TYPES",
    "SCHEMAS",
    "Bounds",
    "Cone",
    "Event",
    "Formation",
    "LeaderReference",
    "Message",
    "Obstacles",
    "Plan",
    "PlanIteration",
    "PlanReport",
    "PlanScene",
    "Sphere",
    "VehicleState",
    "WireError",
    "build",
    "decode",
    "encode",
    "make_plan",
    "plan_report",
    "schema_of",
]
