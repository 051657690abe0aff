"""Offline mission flight over a seeded scene (SPEC §5-§6, issue 8 item 4). Pure: no I/O.

The leader plans through the scene from its table-1 state (position and velocity, so the
first turn is measured against its heading), the 1 + 4 swarm flies the plan with the
agent's cores exactly as :func:`gcs.offline.fly` wires them, and with ``dynamic`` set the
scene changes while the swarm flies:

- **Obstacle changes** (SPEC §5): every ``change_period_s`` each sphere is re-initialised
  with probability ``sigma0`` (:func:`gcs.scene.step`), never onto the swarm: the new
  surface keeps ``keep_out_m`` from every vehicle and from the leader's positions along
  its current plan (and a plan about to become active) over the next
  ``keep_out_ahead_s`` seconds at cruise (10 s = 1000 m: what a 100 m/s aircraft with a
  400 m turn radius needs to see a new obstacle, replan and turn away; a sphere put
  closer along the plan can plug a corridor the swarm is already committed to).
- **Re-check** on every change: the remaining path (from the leader's projection on it)
  is checked for the formation with :func:`gcs.planning.blocked` (leader clearance and
  the spacing in force). Blocked: replan from the leader's current state (new plan id,
  :func:`agent.guidance.switch`, spacing schedule rebuilt from the new R). Not blocked:
  the safety radii R of the remaining segments are recomputed, so an obstacle that moved
  closer narrows the spacing ahead.
- **Latency** (deterministic): a plan asked for at t is flown from t +
  ``planning_latency_s`` (a fixed model of the planning time, whatever the wall clock
  says); the leader keeps flying the old plan meanwhile, which the plan's lead-in along
  the velocity covers. Plans are made with sample budgets only (no clock reaches the
  planner), so the same seed flies the same mission; an injected clock only measures the
  planning time for the report.
- **Fallback** when a plan cannot be had (the first one included): (0) if the blockage is
  more than :data:`HOLD_PLAN_M` ahead, the plan is flown on and retried; (1) a wider search:
  up to ``replan_attempts`` rounds, each with twice the sample budget of the
  previous; (2) if all fail, the first of these that stays in the box and keeps
  r_safe + the track margin from every obstacle and the ground (the clearer side first):
  a level loiter circle of radius ``loiter_radius_m`` tangent to the velocity; a climbing
  half-turn (a helix of 15 degree chords at the turn radius, climbing at 0.9 of the
  guidance's climb limit); holding course for :data:`HOLD_S` seconds, climbing at that
  angle, then level; a steeper
  climbing half-turn (0.9 of the airframe's gamma_max, beyond the guidance's bound). When
  none keeps the clearance, the clearest of them is flown and the report says so (the
  blocked path itself is never flown knowingly). The plan is retried every
  ``retry_period_s`` from the leader's state then; a fallback about to run out is renewed.

The flight ends when the leader is inside the target sphere or at ``time_limit_s``.
Clearance is measured at every control step against the obstacles in force at that
instant, the ground (z = 0) included.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from agent import formation, guidance
from agent.formation import REF_DIM, SpacingLimits, SpacingProfile, shape_offsets
from agent.law import MODES
from agent.roles import leader_reference
from agent.track import hold_gain
from gcs.clearance import point_clearance
from gcs.offline import FlightLog, FlightRecorder, OfflineScenario, follower_step
from gcs.planning import (
    PlannerParams,
    PlanningInputError,
    PlanResult,
    replan,
    safety_radii,
)
from gcs.scene import Scene
from sim_vehicle import dynamics
from sim_vehicle.dynamics import Fleet

FloatArray = npt.NDArray[np.float64]
Clock = Callable[[], float]
PlanFn = Callable[[Scene, FloatArray, FloatArray, PlannerParams, np.random.Generator,
                   "Clock | None", str], PlanResult]
"""(scene, position, velocity, params, rng, clock, algorithm) -> one planning result."""

__all__ = [
    "MissionConfig",
    "MissionLog",
    "ObstacleEvent",
    "PlanRecord",
    "BLOCK_SPAN_M",
    "block_path",
    "FOLLOWER_SLOT_ERROR_M",
    "LEAD_IN_LATENCY_S",
    "default_plan_fn",
    "fly_mission",
    "guidance_bound_m",
    "guidance_climb_max_rad",
    "guidance_lead_in_s",
    "guidance_turn_radius_m",
    "loiter_path",
    "mission_departure",
    "mission_planner_params",
    "mission_report",
    "plan_with_retries",
    "segment_radii",
    "spacing_schedule",
    "spacing_target",
]


@dataclass(frozen=True, kw_only=True)
class MissionConfig:
    """One offline mission: the swarm, the planner, the dynamic scene and the bounds."""

    algorithm: str = "improved"
    """Planner: improved, informed or target-bias."""
    dynamic: bool = False
    """Change obstacles while flying (SPEC §5)."""
    change_period_s: float = 5.0
    """Period of the obstacle-change tick, s (each tick every sphere moves with sigma0)."""
    sigma0: float = 0.05
    """Probability that a sphere is re-initialised at a tick (paper: sigma < sigma0)."""
    keep_out_m: float = 300.0
    """A re-initialised sphere's surface keeps this far from every vehicle, m."""
    keep_out_ahead_s: float = 10.0
    """... and from the leader's positions along its current plan (straight on past its
    end) over this horizon at cruise speed, s. 10 s = 1000 m at 100 m/s: the time to
    replan (``planning_latency_s``) and turn away at R_t = 400 m (a 90 degree turn is
    628 m of arc), so no sphere appears inside the swarm's reaction distance."""
    block_every_s: float | None = None
    """Stress option (needs ``dynamic``), s; None: off. Every this many seconds of flight
    one sphere (drawn from its own stream of the seeded rng) is re-placed with its centre ON
    the plan the leader will fly, between ``keep_out_ahead_s`` at cruise and
    :data:`BLOCK_SPAN_M` further along it, keeping ``keep_out_m`` from every vehicle and the
    plan's next ``keep_out_ahead_s`` (:func:`block_path`); so every such change blocks the
    path and forces a replan from the leader's state. Skipped (with a note) when the rest
    of the plan is shorter or no such point is clear. Published as an obstacle event."""
    time_limit_s: float = 150.0
    """The flight ends unsuccessfully at this time, s."""
    leader_clearance_m: float = 50.0
    """Success needs the leader >= this from every obstacle surface and the ground, m."""
    follower_clearance_m: float = 25.0
    """Success needs every follower >= this from every obstacle surface and the ground, m."""
    min_separation_m: float = 10.0
    """Success needs every two vehicles >= this apart, m."""
    join_up_s: float = 10.0
    """Spacing-error statistics leave out the join-up from the table-1 states, s."""
    planning_latency_s: float = 1.0
    """Modelled planning latency: a plan asked for at t becomes active at the first control
    step at or after t + this, s (fixed, so flights are reproducible; the measured worst
    replan after warm-up was 0.63 s). The plan's lead-in covers it."""
    replan_attempts: int = 3
    """Planning rounds per replan (each next one with twice the budgets) before loitering."""
    retry_period_s: float = 2.0
    """While loitering (or holding), the plan is retried this often, s."""
    loiter_radius_m: float | None = None
    """Radius of the fallback loiter circle, m; None: 1.25 R_t, so that its 15 degree
    chords obey the leg rule (chord 2 R sin 7.5 deg >= 2 R_t tan 7.5 deg)."""
    vehicles: OfflineScenario = field(default_factory=OfflineScenario)
    """Initial states, topology, gains, airframe, guidance and spacing limits (its
    ``path`` and ``safety_radii`` are not used: the planner provides them)."""
    planner: PlannerParams | None = None
    """Planner parameters; None: :func:`mission_planner_params` of ``vehicles``."""

    def __post_init__(self) -> None:
        for name in ("change_period_s", "time_limit_s", "retry_period_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"MissionConfig.{name}={v} must be finite and > 0")
        for name in ("keep_out_m", "keep_out_ahead_s", "leader_clearance_m",
                     "planning_latency_s",
                     "follower_clearance_m", "min_separation_m", "join_up_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"MissionConfig.{name}={v} must be finite and >= 0")
        if not 0.0 <= self.sigma0 <= 1.0:
            raise ValueError(f"MissionConfig.sigma0={self.sigma0} must be in [0, 1]")
        if self.loiter_radius_m is not None and not (
                math.isfinite(self.loiter_radius_m) and self.loiter_radius_m > 0):
            raise ValueError("MissionConfig.loiter_radius_m must be None or finite > 0")
        if self.replan_attempts < 1:
            raise ValueError("MissionConfig.replan_attempts must be >= 1")
        if self.block_every_s is not None:
            if not (math.isfinite(self.block_every_s) and self.block_every_s > 0):
                raise ValueError(f"MissionConfig.block_every_s={self.block_every_s} must be "
                                 "None or finite and > 0")
            if not self.dynamic:
                raise ValueError("MissionConfig.block_every_s needs dynamic=True")


LEAD_IN_LATENCY_S = 1.0
"""Default planning latency a plan's straight lead-in covers, s (MissionConfig's
``planning_latency_s``, PlannerParams.lead_in_latency_s): replans measured here took
0.05-0.63 s after :func:`gcs.planning.warm_up`."""
FOLLOWER_SLOT_ERROR_M = 1.0
"""Allowance for a follower's distance from its slot, added to the track margin so that
followers keep >= R / 2 with their slot error included, m: FLYG measured <= 0.5 m at
d_FR = 25 m (the narrow spacing a tight corridor gets; 0.27 / 0.49 m paper / distributed
in 25 degree S-turns)."""


def guidance_turn_radius_m(g: guidance.GuidanceParams) -> float:
    """Turn radius R_t of the leader's flown track: cruise speed / the guidance's nominal
    turn rate (its turn-rate limit when it states no nominal rate), m."""
    rate = getattr(g, "turn_rate_nominal_rad_s", None)
    w = float(rate) if isinstance(rate, int | float) else g.turn_rate_max_rad_s
    return g.cruise_speed_m_s / w


def guidance_bound_m(g: guidance.GuidanceParams) -> float:
    """The guidance's documented bound e_max on the flown track's distance to the
    polyline, m (:func:`agent.guidance.track_bound_m`; 0 if the guidance states none)."""
    bound = getattr(guidance, "track_bound_m", None)
    return float(bound(g)) if callable(bound) else 0.0


MIN_LEAD_EXTRA_M = 50.0
"""Shortest extra lead-in (beyond R_t tan(theta_max / 2)) left at a plan's activation: FLYG
measured 13.3 m worst track error with it (bound 15.04 m), 22.9 m without."""
INITIAL_BUDGET = 4
"""The first plan (before take-off) gets this many times the planner's sample and time
budgets."""
HOLD_S = 10.0
HOLD_PLAN_M = 1000.0
"""A blocked path whose blockage starts farther ahead than this is flown on (it is clear up
to there) while the plan is retried; closer, a fallback manoeuvre is flown: 1000 m is the
two retry periods at cruise (400 m) plus a replan's lead-in (322 m) and a 25 degree turn's
fillet and leg (89 + 177 m)."""
"""Length of the hold-course fallback, in seconds of flight at cruise speed."""


def guidance_lead_in_s(g: guidance.GuidanceParams) -> float:
    """Extra straight lead-in the guidance's bound needs before the first fillet, in
    seconds of cruise: its feed-forward starts turning ``smoothing_half_width_m`` before a
    tangent point (0 if the guidance states none)."""
    half = getattr(g, "smoothing_half_width_m", 0.0)
    return float(half) / g.cruise_speed_m_s


def guidance_climb_max_rad(g: guidance.GuidanceParams) -> float:
    """Steepest leg the guidance flies within its bound: gamma_max less its vertical
    approach angle gamma_inf (the correction it keeps in reserve), rad."""
    reserve = getattr(g, "vertical_approach_angle_rad", 0.0)
    return g.gamma_max_rad - float(reserve)


def _steepest_leg_rad(path: FloatArray, velocity: FloatArray) -> float:
    """Largest |flight-path angle| of a path's legs, rad; a first leg straight along the
    velocity (the lead-in, which the leader is already flying) is left out."""
    seg = np.diff(path, axis=0)
    u = seg[0] / max(float(np.linalg.norm(seg[0])), 1e-9)
    if seg.shape[0] > 1 and float(u @ velocity) >= (1 - 1e-9) * float(np.linalg.norm(velocity)):
        seg = seg[1:]
    return float(np.max(np.abs(np.arctan2(seg[:, 2], np.hypot(seg[:, 0], seg[:, 1])))))


def mission_planner_params(vehicles: OfflineScenario,
                           base: PlannerParams | None = None) -> PlannerParams:
    """The one place a mission's PlannerParams are built from the airframe and guidance.

    Turn radius R_t = :func:`guidance_turn_radius_m`; track margin = the guidance's bound
    :func:`guidance_bound_m` + :data:`FOLLOWER_SLOT_ERROR_M` (15.04 + 1.0 m); climb limit
    :func:`guidance_climb_max_rad`; lead-in latency :data:`LEAD_IN_LATENCY_S` +
    :func:`guidance_lead_in_s` (the default; :func:`plan_with_retries` sets it per round
    from ``MissionConfig.planning_latency_s``; the lead-in then covers the
    planning latency and the bound's precondition: R_t tan(theta_max / 2) + the
    feed-forward's half width before the first fillet); r_safe and
    R'_safe are the scenario's (see the geometry contract in the README). Fields the
    planner does not have are left out.
    """
    p = base or PlannerParams()
    g = vehicles.guidance
    wanted: dict[str, Any] = {
        "max_climb_deg": math.degrees(guidance_climb_max_rad(g)),
        "r_safe_m": vehicles.r_safe_m,
        "r_safe_max_m": vehicles.r_safe_max_m,
        "turn_radius_m": guidance_turn_radius_m(g),
        "track_margin_m": guidance_bound_m(g) + FOLLOWER_SLOT_ERROR_M,
        "lead_in_latency_s": LEAD_IN_LATENCY_S + guidance_lead_in_s(g),
    }
    have = {f.name for f in fields(p)}
    return replace(p, **{k: v for k, v in wanted.items() if k in have})


def mission_departure(vehicles: OfflineScenario, planner: PlannerParams | None = None,
                      ) -> tuple[FloatArray, float, float]:
    """The departure a mission scene keeps clear (``gcs.scene.make_scene(departure=...)``):
    (direction, length_m, clearance_m) of the leader's launch.

    Direction: the leader's table-1 velocity. Length: the first plan's straight lead-in
    (R_t tan(theta_max / 2) + the guidance's feed-forward half width: 88.7 + 133 = 222 m;
    no latency part, it is planned before take-off) + R_t (400 m) = 622 m: one turn's room
    beyond the lead-in, so the leader can manoeuvre from its launch state whatever lies
    further on. Clearance: r_safe + track margin + the widest spacing d_max
    (50 + 16.04 + 100 = 166 m), so the whole formation at its widest keeps its bounds there.
    """
    p = planner or mission_planner_params(vehicles)
    g = vehicles.guidance
    v = np.asarray(dynamics.velocity(vehicles.initial[:1].astype(np.float64))[0])
    speed = float(np.linalg.norm(v))
    lead = replace(p, lead_in_latency_s=guidance_lead_in_s(g)).lead_in_m(speed)
    length = float(lead) + float(p.turn_radius_m)
    clearance = float(p.r_safe_m) + _track_margin(p) + float(vehicles.spacing.d_max_m)
    return v / max(speed, 1e-9), length, clearance


def _track_margin(params: PlannerParams) -> float:
    return float(getattr(params, "track_margin_m", 0.0))


def default_plan_fn(scene: Scene, position: FloatArray, velocity: FloatArray,
                    params: PlannerParams, rng: np.random.Generator, clock: Clock | None,
                    algorithm: str) -> PlanResult:
    """Plan from the leader's state: :func:`gcs.planning.replan`."""
    return replan(scene, position=position, velocity=velocity, params=params, rng=rng,
                  clock=clock, algorithm=algorithm)


def segment_radii(path: FloatArray, scene: Scene, params: PlannerParams) -> FloatArray:
    """Safety radius per segment against the scene now (:func:`gcs.planning.safety_radii`):
    R_i = clip(d_i - track margin, r_safe, R'_safe), d_i the exact segment clearance
    (spheres, cones and the ground)."""
    return safety_radii(path, scene, params)


def _change_time(delta_m: float, limits: SpacingLimits) -> float:
    """Duration of a spacing change of ``delta_m`` from rest (SpacingProfile.retarget)."""
    d = abs(delta_m)
    return max(limits.min_duration_s, 1.875 * d / limits.rate_max_m_s,
               math.sqrt(5.774 * d / limits.accel_max_m_s2))


def spacing_target(cum: FloatArray, radii: FloatArray, s: float, speed_m_s: float,
                   limits: SpacingLimits) -> float:
    """Look-ahead spacing d_FR at the leader's progress ``s`` (narrow early, widen late).

    Segment i (arc lengths [cum_i, cum_i+1]) constrains d_FR <= R_i / 2 while
    ``cum_i - v T_i - e <= s <= cum_i+1 + e``: T_i is the time a change from d_max down to
    R_i / 2 takes (:meth:`SpacingProfile.retarget`), v the speed and e = d_max the
    formation's extent around the leader. So the spacing reaches R_next / 2 before any
    vehicle enters a narrower segment and widens only once every vehicle has left it.
    """
    e = limits.d_max_m
    half = radii / 2.0
    ahead = np.array([speed_m_s * _change_time(limits.d_max_m - h, limits) + e for h in half])
    active = (cum[:-1] - ahead <= s) & (s <= cum[1:] + e)
    d = float(half[active].min()) if active.any() else float(half[-1])
    return min(max(d, limits.d_min_m), limits.d_max_m)


def loiter_path(position: FloatArray, velocity: FloatArray, side: float, radius_m: float,
                *, per_loop: int = 24, loops: float = 3.0, climb_rad: float = 0.0) -> FloatArray:
    """A circle of ``radius_m`` tangent to the velocity at ``position``, flown ``loops``
    times to the left (side +1) or right (-1), as a polyline of ``per_loop`` chords per
    turn (15 degrees each by default), level or climbing at ``climb_rad`` (a helix)."""
    chi = math.atan2(float(velocity[1]), float(velocity[0]))
    normal = side * np.array([-math.sin(chi), math.cos(chi), 0.0])
    centre = position + radius_m * normal
    k = np.arange(int(round(per_loop * loops)) + 1)
    phase = math.atan2(-normal[1], -normal[0]) + side * 2 * math.pi * k / per_loop
    chord = 2.0 * radius_m * math.sin(math.pi / per_loop)
    pts = np.stack([centre[0] + radius_m * np.cos(phase), centre[1] + radius_m * np.sin(phase),
                    float(position[2]) + k * chord * math.tan(climb_rad)], axis=1)
    return pts


@dataclass(frozen=True)
class PlanRecord:
    """One plan the leader flew (or asked for)."""

    plan_id: int
    t: float
    """Time it was asked for, s."""
    active_t: float
    """Time the leader began flying it, s."""
    reason: str
    """initial, blocked, retry, or the fallback manoeuvre's name (loiter, climbing turn,
    climbing hold, hold, steep climbing turn)."""
    path: FloatArray
    safety_radii: FloatArray
    planning_time_s: float
    """Measured wall time of the planning rounds it took, s (0 without a clock and for a
    fallback manoeuvre); reported only, it steers nothing."""
    algorithm: str
    """The planner (improved, informed, target-bias) or ``fallback`` (a manoeuvre)."""
    status: str
    """The planner's status: ``ok`` for every plan flown."""


@dataclass(frozen=True)
class ObstacleEvent:
    """A sphere re-initialised at time t."""

    t: float
    index: int
    center: tuple[float, float, float]
    radius: float


@dataclass(frozen=True)
class MissionLog:
    """One mission flight."""

    mode: str
    flight: FlightLog
    """The flight as :func:`gcs.offline.fly` records it (spacing error against the slot
    at the spacing in force, d_ref)."""
    scene0: Scene
    """The scene at t = 0."""
    scene: Scene
    """The scene at the end."""
    plans: tuple[PlanRecord, ...]
    events: tuple[ObstacleEvent, ...]
    plan_id: npt.NDArray[np.int64]
    """(T,) id of the plan flown at each step."""
    clearance: FloatArray
    """(T, 1 + N) distance of each vehicle to the nearest obstacle surface or the ground
    in force at that step, m."""
    separation: FloatArray
    """(T,) smallest distance between two vehicles, m."""
    reached_t: float | None
    """Time the leader entered the target sphere, s; None if it did not."""
    radii_refreshes: int
    """Obstacle changes that did not block but changed the remaining R."""
    notes: tuple[str, ...]
    """Fallbacks used and planning failures, in order."""


SpacingFn = Callable[[float, float], float]
"""(leader progress s m, speed m/s) -> d_FR target, m."""


def spacing_schedule(path: FloatArray, radii: FloatArray, vehicles: OfflineScenario,
                     slots: FloatArray) -> SpacingFn:
    """The look-ahead spacing schedule of a plan: :class:`agent.formation.SpacingSchedule`
    (fillet tangents of the guidance's track, the slots' extent), or :func:`spacing_target`
    when the agent has none."""
    poly = guidance.Polyline.of(path)
    sched_cls = getattr(formation, "SpacingSchedule", None)
    track_cls = getattr(guidance, "Track", None)
    if sched_cls is None:
        return lambda s, v: spacing_target(poly.cum, radii, s, v, vehicles.spacing)
    tangents = None
    if track_cls is not None:
        tangents = track_cls.of(poly, guidance_turn_radius_m(vehicles.guidance)).tangent
    sched = sched_cls.of(poly.cum, radii, vehicles.spacing,
                         slot_extent=float(np.linalg.norm(slots, axis=1).max()),
                         tangents_m=tangents)
    return lambda s, v: float(sched.target(s, v))


@dataclass
class _Flying:
    """Mutable state of the plan being flown (local to :func:`fly_mission`)."""

    path: FloatArray
    radii: FloatArray
    cum: FloatArray
    plan_id: int
    spacing: SpacingFn


def _poly(path: FloatArray) -> guidance.Polyline:
    return guidance.Polyline.of(path)


def plan_with_retries(scene: Scene, position: FloatArray, velocity: FloatArray,
                      config: MissionConfig, params: PlannerParams, rng: np.random.Generator,
                      clock: Clock | None = None, plan_fn: PlanFn | None = None, *,
                      t: float = 0.0, reason: str = "initial",
                      notes: list[str] | None = None,
                      latency_s: float | None = None) -> tuple[PlanResult | None, float]:
    """Plan from (position, velocity) with the wider-search retries of the fallback.

    Up to ``config.replan_attempts`` rounds, each with twice the sample budget of the
    previous; the ``initial`` plan (made before take-off) starts from
    :data:`INITIAL_BUDGET` times the budget and needs no latency lead-in. The planner gets
    no clock (sample budgets only), so the result depends on the inputs and ``rng`` alone;
    ``clock``, if given, only measures the wall time spent (returned, for the report).
    Every round's lead-in covers ``config.planning_latency_s`` (not for the initial plan)
    and the guidance's feed-forward half width (:func:`guidance_lead_in_s`) in the first
    round, :data:`MIN_LEAD_EXTRA_M` in the second, nothing more in the third (then outside
    the guidance bound's precondition). A plan with a leg steeper than the guidance flies
    (:func:`guidance_climb_max_rad`) is refused. Returns the plan (None if every round
    failed) and the measured planning time (0 without a clock); reasons go to ``notes``.
    ``latency_s`` overrides the latency the lead-in covers (0 when planning from the state
    predicted at the plan's activation, as :class:`gcs.supervisor.Supervisor` does).
    """
    fn = plan_fn or default_plan_fn
    log = notes if notes is not None else []
    climb_max = guidance_climb_max_rad(config.vehicles.guidance)
    total = 0.0
    p = params
    smooth = guidance_lead_in_s(config.vehicles.guidance)
    if latency_s is None:
        latency = 0.0 if reason == "initial" else config.planning_latency_s
    else:
        latency = latency_s
    if reason == "initial":
        p = replace(p, max_samples_first=INITIAL_BUDGET * p.max_samples_first,
                    time_budget_s=INITIAL_BUDGET * p.time_budget_s)
    for k in range(config.replan_attempts):
        if k:
            p = replace(p, max_samples_first=2 * p.max_samples_first,
                        time_budget_s=2 * p.time_budget_s)
        # The lead-in left when the plan becomes active should cover the bound's
        # precondition: the feed-forward's half width in the first round; the second
        # (a wider search, when that was too long to fit) MIN_LEAD_EXTRA_M, which FLYG
        # measured to stay within the bound; the last none (FLYG measured up to 22.9 m
        # track error then: outside the bound, so the flown clearance decides).
        v_c = config.vehicles.guidance.cruise_speed_m_s
        extra = (smooth, MIN_LEAD_EXTRA_M / v_c, 0.0)[min(k, 2)]
        p = replace(p, lead_in_latency_s=latency + extra)
        t0 = clock() if clock is not None else 0.0
        try:
            # StartBlockedError (a PlanningInputError) comes only with the leader closer
            # than r_safe: the planner accepts a start and lead-in at >= r_safe.
            res = fn(scene, position, velocity, p, rng, None, config.algorithm)
        except PlanningInputError as exc:
            log.append(f"t={t:.2f} s: no plan ({reason}): {exc}")
            return None, total + (clock() - t0 if clock is not None else 0.0)
        total += clock() - t0 if clock is not None else 0.0
        steep = _steepest_leg_rad(res.path, velocity) if res.ok else 0.0
        if res.ok and steep > climb_max + 1e-6:
            log.append(f"t={t:.2f} s: planning round {k + 1}: a leg climbs "
                       f"{math.degrees(steep):.1f} deg > {math.degrees(climb_max):.1f} deg "
                       "(not flyable): refused")
            continue
        if res.ok:
            return res, total
        log.append(f"t={t:.2f} s: planning round {k + 1} failed ({res.status.value})")
    return None, total


def fly_mission(scene: Scene, config: MissionConfig, mode: str, *, seed: int,
                clock: Clock | None = None, plan_fn: PlanFn | None = None,
                initial: PlanResult | None = None, plan_first: bool = True) -> MissionLog:
    """Plan and fly one mission in one law mode.

    ``seed`` seeds the planner's and the scene changes' generators (independent streams);
    ``clock`` only measures the planning rounds' wall time for the report (nothing that
    steers the flight depends on it: plans use sample budgets, a plan becomes active
    ``config.planning_latency_s`` after it was asked for);
    ``initial`` is a first plan already made from the leader's table-1 state by
    :func:`plan_with_retries` (so both modes of a static mission fly the same plan);
    ``plan_first=False`` with no ``initial``: that planning failed, start with the
    fallback. The same inputs and seed give the same flight.
    """
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; choose from {MODES}")
    from gcs.supervisor import Observation, Supervisor  # it builds on this module

    cfg = config
    sc = cfg.vehicles
    n = sc.topology.size
    slots = shape_offsets(sc.shape, n)
    fleet_all = Fleet.uniform(n + 1, sc.airframe)
    fleet_lead = Fleet.uniform(1, sc.airframe)
    fleet_f = Fleet.uniform(n, sc.airframe)
    dt = sc.dt_control
    h = dt / sc.substeps
    gain = hold_gain(fleet_f, dt if sc.hold_compensation else 0.0)
    hold_s = dt if sc.hold_compensation else 0.0
    speed = sc.guidance.cruise_speed_m_s

    # The ground station's job (scene changes, re-checks, replans, fallbacks).
    sup = Supervisor(scene, cfg, seed=seed, plan_fn=plan_fn, clock=clock, initial=initial,
                     plan_first=plan_first)
    scene0 = scene
    x = sc.initial.astype(np.float64).copy()

    def velocity0() -> FloatArray:
        v: FloatArray = dynamics.velocity(x[:1])[0]
        return v

    first = sup.start(Observation(0.0, x[:, :3].copy(), velocity0(), None)).plan
    assert first is not None  # start always decides a first plan
    cur = _Flying(first.path, first.safety_radii, _poly(first.path).cum, first.plan_id,
                  spacing_schedule(first.path, first.safety_radii, sc, slots))
    gstate = guidance.start(_poly(cur.path), x[0, :3], x[0, 3:], 0.0, plan_id=cur.plan_id)
    published: PlanRecord | None = None  # a plan the leader flies from its active_t

    d_goal = cur.spacing(gstate.progress_m, speed)
    profile = SpacingProfile.constant(d_goal, 0.0)
    changes = [0.0]
    est = np.zeros((n, REF_DIM))
    est[:, :3] = x[1:, :3]
    est[:, 3:6] = dynamics.velocity(x[1:])
    est[:, 12] = d_goal

    rec = FlightRecorder(slots)
    rec_id, rec_clear, rec_sep = [], [], []
    iu = np.triu_indices(n + 1, 1)
    reached: float | None = None
    t = 0.0
    scene = sup.scene

    while t <= cfg.time_limit_s:
        # The GCS's job, from what it observes: the plan the leader flies and its progress.
        dec = sup.step(Observation(t, x[:, :3].copy(), velocity0(), gstate.plan_id,
                                   gstate.progress_m, float(profile.evaluate(t)[0])))
        scene = dec.scene
        if dec.radii is not None:  # the same plan, R refreshed: rebuild the schedule
            cur.radii = dec.radii
            cur.spacing = spacing_schedule(cur.path, cur.radii, sc, slots)
        if dec.plan is not None:
            published = dec.plan
        if published is not None and t >= published.active_t - 1e-9:
            poly = _poly(published.path)
            cur = _Flying(published.path, published.safety_radii, poly.cum,
                          published.plan_id,
                          spacing_schedule(published.path, published.safety_radii, sc, slots))
            gstate = guidance.switch(gstate, poly, x[0, :3], published.plan_id)
            published = None

        # Leader: guidance and the look-ahead spacing schedule.
        vc_lead, vc_lead_rate, gstate = guidance.command(gstate, x[0, :3], t, sc.guidance)
        goal_d = cur.spacing(gstate.progress_m, speed)
        if goal_d != d_goal:
            d_goal = goal_d
            profile = profile.retarget(t, d_goal, sc.spacing)
            changes.append(t)
        spacing = profile.evaluate(t)
        rho = leader_reference(x[0], vc_lead, vc_lead_rate, fleet_lead, spacing, hold_s)

        # Followers: consensus law (13) and track conversion (21); record, clearance
        # against the obstacles in force now (the ground included).
        fs = follower_step(x[1:], rho, est, mode, sc, slots, fleet_f, gain)
        est = fs.est
        vc = rec.add(t, x, vc_lead, fs, spacing[0], d_goal, spacing[0])
        pos = x[:, :3]
        clear = np.minimum(point_clearance(pos, scene.obstacles), pos[:, 2])
        dist = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
        rec_id.append(cur.plan_id)
        rec_clear.append(clear)
        rec_sep.append(float(dist[iu].min()))

        if float(np.linalg.norm(x[0, :3] - scene.goal)) <= scene.goal_radius:
            reached = t
            break
        for _ in range(sc.substeps):
            x = dynamics.step(x, vc, fleet_all, h)
        t = round(t + dt, 9)
    flight = rec.log(mode, changes)
    return MissionLog(mode=mode, flight=flight, scene0=scene0, scene=sup.scene,
                      plans=sup.plans, events=sup.events,
                      plan_id=np.array(rec_id, dtype=np.int64),
                      clearance=np.array(rec_clear), separation=np.array(rec_sep),
                      reached_t=reached, radii_refreshes=sup.radii_refreshes, notes=sup.notes)


SPACING_TIE_M = 1e-3
"""Taken off the spacing in force before the blocked check, m. The schedule sets d_FR =
R_i / 2 = (d_i - margin) / 2 on a tight segment, so the check's need there,
2 d_FR + margin, equals d_i up to rounding: a tie (complex 6 dynamic: need exceeded the
clearance by 7e-13 m), not a blockage, which replanned and flew a fallback needlessly."""
KEEP_OUT_STEP_M = 25.0
"""Spacing of the keep-out points along the plan, m: with a 300 m keep-out a sphere surface
between two points is at most 300 - (300 - sqrt(300^2 - 12.5^2)) = 299.7 m away."""


BLOCK_SPAN_M = 1500.0
"""Length of the stretch of plan (beyond the keep-out) where ``block_every_s`` puts a
sphere, m: 15 s at cruise, the next few legs."""
BLOCK_DRAWS = 64
"""Draws of a point on that stretch before a block is skipped."""


def block_path(scene: Scene, poly: guidance.Polyline, s0: float, reach_m: float,
               keep: FloatArray, keep_out_m: float, goal_keep_out_m: float,
               rng: np.random.Generator) -> tuple[int, FloatArray] | None:
    """A sphere re-placed onto a plan (the ``block_every_s`` stress): (index, new centre),
    or None if none fits.

    The sphere i ~ U{0..n-1} keeps its radius r; its centre c = poly(s), s ~ U[s0 + reach,
    min(s0 + reach + BLOCK_SPAN_M, length)], redrawn (up to :data:`BLOCK_DRAWS`) until
    |p - c| - r >= keep_out_m for every keep-out point p (the vehicles and the plan's next
    reach) and |goal - c| - r >= goal_keep_out_m (the target stays uncovered, as
    :func:`gcs.scene.step` keeps it). None when the scene has no sphere or the plan beyond
    s0 + reach is shorter than r (nothing to block)."""
    o = scene.obstacles
    if o.n_spheres == 0:
        return None
    i = int(rng.integers(o.n_spheres))
    r = float(o.sphere_radii[i])
    lo = s0 + reach_m
    hi = min(lo + BLOCK_SPAN_M, poly.length)
    if hi - lo < r:
        return None
    for _ in range(BLOCK_DRAWS):
        c = np.asarray(poly.point_at(float(rng.uniform(lo, hi))), dtype=np.float64)
        ok_keep = keep.size == 0 or bool(np.all(np.linalg.norm(keep - c, axis=1) - r
                                                >= keep_out_m))
        if ok_keep and float(np.linalg.norm(scene.goal - c)) - r >= goal_keep_out_m:
            return i, c
    return None


def _along(poly: guidance.Polyline, s0: float, reach_m: float) -> FloatArray:
    """Points of ``poly`` from arc length s0 over ``reach_m`` (straight on along the last
    segment past its end), every :data:`KEEP_OUT_STEP_M`."""
    s = s0 + np.arange(0.0, reach_m + 1e-9, KEEP_OUT_STEP_M)
    inside = s <= poly.length
    pts = [poly.point_at(float(v)) for v in s[inside]]
    if not inside.all():
        end = poly.point_at(poly.length)
        d = np.asarray(poly.points[-1] - poly.points[-2], dtype=np.float64)
        d /= max(float(np.linalg.norm(d)), 1e-9)
        pts += [end + (float(v) - poly.length) * d for v in s[~inside]]
    return np.array(pts, dtype=np.float64).reshape(-1, 3)


def _after(t: float, latency_s: float, dt: float) -> float:
    """The first control step at or after t + latency."""
    return round(t + math.ceil(latency_s / dt - 1e-9) * dt, 9)


def mission_report(log: MissionLog, config: MissionConfig, *, env: str,
                   seed: int) -> dict[str, object]:
    """The ``report.json`` figures of one mission flight (plain data)."""
    f = log.flight
    lead = float(log.clearance[:, 0].min())
    foll = float(log.clearance[:, 1:].min())
    sep = float(log.separation.min())
    window = f.t >= config.join_up_s
    errs = f.spacing_error[window]
    failures: list[str] = []
    if log.reached_t is None:
        failures.append(f"leader not in the target sphere by t={float(f.t[-1]):.1f} s")
    for name, value, bound, col in (
            ("leader clearance", lead, config.leader_clearance_m, log.clearance[:, :1]),
            ("follower clearance", foll, config.follower_clearance_m, log.clearance[:, 1:]),
            ("separation", sep, config.min_separation_m, log.separation[:, None])):
        if value < bound:
            k = int(np.flatnonzero((col < bound).any(axis=1))[0])
            failures.append(f"{name} {value:.1f} m < {bound:g} m (first at t={f.t[k]:.2f} s)")
    return {
        "success": not failures,
        "failures": failures,
        "env": env,
        "seed": seed,
        "mode": log.mode,
        "algorithm": config.algorithm,
        "dynamic": config.dynamic,
        "block_every_s": config.block_every_s,
        "flight_time_s": float(log.reached_t if log.reached_t is not None else f.t[-1]),
        "reached_target": log.reached_t is not None,
        "replans": [
            {"t": p.t, "plan_id": p.plan_id, "planning_time_s": p.planning_time_s,
             "reason": p.reason, "active_t": p.active_t}
            for p in log.plans
        ],
        "min_obstacle_clearance_m": {"leader": lead, "followers": foll},
        "bounds_m": {"leader_clearance": config.leader_clearance_m,
                     "follower_clearance": config.follower_clearance_m,
                     "min_separation": config.min_separation_m},
        "min_separation_m": sep,
        "spacing_error_rms_m": float(np.sqrt(np.mean(errs**2))) if errs.size else None,
        "spacing_error_max_m": float(errs.max()) if errs.size else None,
        "spacing_error_window_s": [config.join_up_s, float(f.t[-1])],
        "obstacle_changes": len(log.events),
        "radii_refreshes": log.radii_refreshes,
        "saturation_counts": dict(f.saturation),
        "notes": list(log.notes),
    }
