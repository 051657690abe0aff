"""The ground station's job in a mission (SPEC §5, issue 10): a pure core, no I/O, no clock.

One :class:`Supervisor` runs a mission's environment and plans, offline inside
:func:`gcs.mission_flight.fly_mission` (at every control step) and online inside the
ground-station runtime (at every tick, from the vehicles' reported states). Each
:meth:`Supervisor.step` takes an :class:`Observation` (mission time, the vehicles'
positions, the leader's velocity and the plan it reports flying) and returns a
:class:`Decision` (a plan to publish, obstacle changes, the scene in force, refreshed
safety radii, whether the leader is in the target):

- **Obstacle changes** (SPEC §5): every ``change_period_s`` each sphere is re-initialised
  with probability ``sigma0`` (:func:`gcs.scene.step`), never onto the swarm: the new
  surface keeps ``keep_out_m`` from every vehicle (its last known position) and from the
  leader's positions along its current plan and a pending one over the next
  ``keep_out_ahead_s`` at cruise. With ``block_every_s`` (stress) a sphere is put onto the
  plan the leader will fly (:func:`gcs.mission_flight.block_path`).
- **Re-check** after every change: the rest of the current plan from the leader's progress
  (:func:`gcs.planning.blocked`, leader clearance and the spacing in force). Blocked: a
  plan from the leader's state (:func:`gcs.mission_flight.plan_with_retries`); not
  blocked: the remaining safety radii are recomputed (``Decision.radii``).
- **Fallback** when no plan can be had: see :meth:`Supervisor._fallback` and the README
  ("Offline mission flight").
- **Pending plans**: a plan is pending from its decision until the leader reports its id
  (``Observation.leader_plan_id``); meanwhile the plan it flies is not re-checked (the new
  one is, once the leader takes it, if the scene changed since it was asked for). With
  ``ack_timeout_s`` a plan the leader has not taken that long after its ``active_t`` is
  noted and handed back in ``Decision.republish`` (online: publish it again).
- **Progress**: the leader's progress along its plan's polyline is the reported one when
  given, otherwise the position's projection, monotone and searched only over a window
  of what the leader can have flown since the last observation (so a path that crosses
  itself does not make it jump back).
- **Positions** may have NaN rows (a vehicle not heard): its last known position is kept
  for the keep-out (noted once: the keep-out cannot be honoured for where it is now).

Deterministic: the planner gets sample budgets only (``clock`` merely measures the
planning time for the report) and the generators are seeded from ``seed`` (independent
streams ``[seed, 1]`` changes, ``[seed, 2]`` planner, ``[seed, 3]`` blocks), so the same
observations give the same decisions.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from agent import guidance
from agent.formation import shape_offsets
from gcs.clearance import point_clearance, segment_clearance
from gcs.mission_flight import (
    HOLD_PLAN_M,
    HOLD_S,
    SPACING_TIE_M,
    Clock,
    FloatArray,
    MissionConfig,
    ObstacleEvent,
    PlanFn,
    PlanRecord,
    _after,
    _along,
    _track_margin,
    block_path,
    guidance_bound_m,
    guidance_climb_max_rad,
    guidance_turn_radius_m,
    loiter_path,
    mission_planner_params,
    plan_with_retries,
    segment_radii,
    spacing_schedule,
)
from gcs.planning import BlockedReport, PlanResult, blocked
from gcs.scene import Scene, SceneConfig, SceneError
from gcs.scene import step as scene_step

__all__ = ["Decision", "Observation", "Supervisor", "PROGRESS_WINDOW_MIN_M",
           "fallback_candidates"]

BLOCKAGE_STEP_M = 10.0
"""Sampling step along a blocked segment for the distance to its blockage, m."""
FLY_ON_FAILURES = 2
"""A blocked plan is flown on (its blockage more than HOLD_PLAN_M ahead) while fewer than
this many asks in a row failed; then a fallback is flown while one is clear. Flying on
towards a blockage the planner cannot get round leads into the obstacles' region, where
no fallback manoeuvre may be clear any more (the stress bench: general 3, flown on for
12 s before the fallback chooser found nothing clear)."""
ROOM_SHARE = 0.5
"""A replan with a longer planning latency (``latency_max_s``) may take this share of
the time the leader needs to fly to HOLD_PLAN_M before the blockage, so a failed one still
leaves room for a fallback manoeuvre."""
PROGRESS_WINDOW_MIN_M = 200.0
"""Smallest arc-length window the leader's projected progress is searched over, m (the
window is this or twice what the leader can fly at cruise since the last observation,
whichever is larger)."""


@dataclass(frozen=True)
class Observation:
    """What the ground station knows at one instant."""

    t: float
    """Mission time, s (offline: simulated; online: the GCS's clock since the start)."""
    positions: FloatArray
    """(N + 1, 3) ENU positions, m, row 0 the leader (the mission ids' order); a NaN row is
    a vehicle not heard (its last known position is used)."""
    leader_velocity: FloatArray
    """(3,) the leader's ENU velocity, m/s."""
    leader_plan_id: int | None
    """The plan the leader reports flying (offline: the one it flies; online: its
    ``rho.plan_id``); None: not reported."""
    leader_progress_m: float | None = None
    """Its progress along that plan's polyline, m; None: projected from its position."""
    spacing_m: float | None = None
    """The spacing d_FR in force (``rho.spacing_m``), m; None: the plan's schedule."""


@dataclass(frozen=True)
class Decision:
    """What the ground station does at one instant."""

    plan: PlanRecord | None
    """A new plan to publish now (a new, higher plan id), or None."""
    obstacle_events: tuple[ObstacleEvent, ...]
    """Obstacle changes made at this step (publish the new obstacles)."""
    scene: Scene
    """The scene in force after this step."""
    reached: bool
    """The leader (its last known position) is inside the target sphere."""
    radii: FloatArray | None = None
    """The current plan's safety radii, refreshed against the scene (same plan id; the
    spacing schedule is to be rebuilt from them), or None if unchanged."""
    republish: PlanRecord | None = None
    """A pending plan the leader has not taken within ``ack_timeout_s``: publish it again."""
    notes: tuple[str, ...] = ()
    """Notes made at this step (planning failures, fallbacks, skipped changes)."""


@dataclass
class _Current:
    """The plan the leader flies (its radii may be refreshed)."""

    record: PlanRecord
    poly: guidance.Polyline
    radii: FloatArray
    progress_m: float
    progress_t: float


class Supervisor:
    """The ground station's side of a mission (see the module docstring).

    ``seed`` seeds the scene changes, the planner and the blocks (independent streams);
    ``plan_fn`` replaces the planner (:data:`gcs.mission_flight.PlanFn`); ``clock`` only
    measures the planning rounds' wall time for the report; ``initial`` is a first plan
    already made by :func:`gcs.mission_flight.plan_with_retries` (so both modes of a
    static mission fly the same plan); ``plan_first=False`` with no ``initial``: that
    planning failed, start with the fallback. ``first_plan_id``: the first plan's id, so
    a restarted ground station continues above the highest id seen. ``ack_timeout_s``:
    re-publish a pending plan the leader has not taken this long after its ``active_t``
    (None: never, as offline, where the leader always takes it).

    ``latency_max_s`` (None: off, as offline): a replan of a blocked plan (the first ask
    and its retries, also those from a fallback flown) may model a planning latency up to
    this instead of ``planning_latency_s``, as far as the room before the blockage allows
    (:meth:`_room_latency`): planned from the leader's state that much later, with the
    sample and time budgets scaled by latency / ``planning_latency_s``, and handed out
    (``Decision.plan``) only ``planning_latency_s`` before its activation, so the leader
    flies the plan in force until then as the prediction assumed. ``on_ask`` is called
    with the latency modelled before every ask (online: the wall-time deadline of the
    planner, :class:`gcs.runtime.BoundedPlanner`). Online a loaded machine finds fewer
    samples per second: a block far ahead then gets up to ~4 times the planning time of
    one close by.
    """

    def __init__(self, scene: Scene, config: MissionConfig, *, seed: int,
                 plan_fn: PlanFn | None = None, clock: Clock | None = None,
                 initial: PlanResult | None = None, plan_first: bool = True,
                 first_plan_id: int = 1, ack_timeout_s: float | None = None,
                 latency_max_s: float | None = None,
                 on_ask: Callable[[float], None] | None = None) -> None:
        if first_plan_id < 1:
            raise ValueError(f"first_plan_id={first_plan_id} must be >= 1")
        if ack_timeout_s is not None and not (math.isfinite(ack_timeout_s)
                                              and ack_timeout_s > 0):
            raise ValueError(f"ack_timeout_s={ack_timeout_s} must be None or finite > 0")
        if latency_max_s is not None and not (
                math.isfinite(latency_max_s) and latency_max_s >= config.planning_latency_s):
            raise ValueError(f"latency_max_s={latency_max_s} must be None or finite and >= "
                             f"planning_latency_s={config.planning_latency_s}")
        self._latency_max = latency_max_s
        self._on_ask = on_ask
        self._cfg = config
        self._sc = config.vehicles
        self._params = config.planner or mission_planner_params(self._sc)
        self._plan_fn = plan_fn
        self._clock = clock
        self._initial = initial
        self._plan_first = plan_first
        self._ack_timeout = ack_timeout_s
        self._plan_rng = np.random.default_rng([seed, 2])
        self._change_rng = np.random.default_rng([seed, 1])
        self._block_rng = np.random.default_rng([seed, 3])
        self._scene = scene
        self._slots = shape_offsets(self._sc.shape, self._sc.topology.size)
        self._speed = self._sc.guidance.cruise_speed_m_s
        self._dt = self._sc.dt_control
        self._loiter_r = config.loiter_radius_m or 1.25 * guidance_turn_radius_m(
            self._sc.guidance)
        # The tightest fallback turn: 15 degree chords that obey the leg rule at R_t
        # (chord 2 R sin 7.5 deg >= 2 R_t tan 7.5 deg, i.e. R >= R_t / cos 7.5 deg).
        self._turn_r = 1.02 * guidance_turn_radius_m(self._sc.guidance) / math.cos(
            math.radians(7.5))
        self._next_id = first_plan_id
        self._plans: list[PlanRecord] = []
        self._events: list[ObstacleEvent] = []
        self._notes: list[str] = []
        self._current: _Current | None = None
        self._pending: PlanRecord | None = None
        self._held: tuple[PlanRecord, float] | None = None
        self._decide: str | None = None
        self._republish_at: float | None = None
        self._retry_at: float | None = None
        self._changed_since: float | None = None
        self._next_tick = math.inf
        self._next_block: float | None = None
        self._refreshes = 0
        self._failures = 0
        self._track: tuple[int, guidance.Track] | None = None
        self._fb_memo: tuple[float, FloatArray, tuple[float, str, FloatArray] | None,
                             list[tuple[float, float, str, FloatArray]]] | None = None
        self._last_pos: FloatArray | None = None
        self._unheard: set[int] = set()
        self._started = False

    # ----------------------------------------------------------------- read-only views

    @property
    def plans(self) -> tuple[PlanRecord, ...]:
        """Every plan decided, in order (the current one with the R it was decided with)."""
        return tuple(self._plans)

    @property
    def events(self) -> tuple[ObstacleEvent, ...]:
        return tuple(self._events)

    @property
    def notes(self) -> tuple[str, ...]:
        return tuple(self._notes)

    @property
    def scene(self) -> Scene:
        return self._scene

    @property
    def current(self) -> PlanRecord | None:
        """The plan the leader flies (None before it reports the first), with its radii
        as refreshed."""
        c = self._current
        return None if c is None else replace(c.record, safety_radii=c.radii.copy())

    @property
    def pending(self) -> PlanRecord | None:
        """The plan decided that the leader has not reported yet."""
        return self._pending

    @property
    def progress_m(self) -> float | None:
        """The leader's progress along the current plan's polyline, m (None before the
        first report)."""
        return None if self._current is None else self._current.progress_m

    @property
    def radii_refreshes(self) -> int:
        """Obstacle changes that did not block but changed the remaining R."""
        return self._refreshes

    @property
    def next_plan_id(self) -> int:
        return self._next_id

    # ----------------------------------------------------------------- the two calls

    def start(self, obs: Observation) -> Decision:
        """The first plan, from the leader's reported state (or the fallback, or a
        straight-ahead hold when nothing else stays in the box). It is pending until the
        leader reports its id."""
        if self._started:
            raise RuntimeError("Supervisor.start called twice")
        n0 = len(self._notes)
        pos = self._positions(obs)
        self._started = True
        t = float(obs.t)
        vel = self._velocity(obs)
        first: PlanRecord | None = None
        if self._initial is not None and self._initial.ok:
            ini = self._initial
            first = PlanRecord(self._take_id(), t, t, "initial", ini.path,
                               segment_radii(ini.path, self._scene, self._params),
                               ini.time_s, self._cfg.algorithm, ini.status.value)
        elif self._plan_first:
            first = self._ask(t, pos[0], vel, "initial")
            if first is not None:
                first = replace(first, active_t=t)
        if first is None:
            first = self._fallback(t, pos[0], vel, "initial")
            self._retry_at = t + self._cfg.retry_period_s
        if first is None:  # nothing to fly: straight ahead, recorded as a hold
            ahead = pos[0] + vel / max(float(np.linalg.norm(vel)), 1e-9) * 5e3
            path0 = np.vstack([pos[0], ahead])
            first = PlanRecord(self._take_id(), t, t, "hold", path0,
                               segment_radii(path0, self._scene, self._params), 0.0,
                               "fallback", "ok")
        self._publish(first, t)
        self._next_tick = t + self._cfg.change_period_s
        self._next_block = (None if self._cfg.block_every_s is None
                            else t + self._cfg.block_every_s)
        return self._decision(first, (), pos, n0)

    def resume(self, obs: Observation, plan: PlanRecord) -> Decision:
        """Start by taking over ``plan``, the one the leader flies (a restarted ground
        station); plan ids continue above it. Its rest is checked at the next step."""
        if self._started:
            raise RuntimeError("Supervisor already started")
        pos = self._positions(obs)
        self._started = True
        t = float(obs.t)
        self._next_id = max(self._next_id, plan.plan_id + 1)
        self._plans.append(plan)
        self._activate(plan, obs, pos, t)
        self._changed_since = t
        self._next_tick = t + self._cfg.change_period_s
        self._next_block = (None if self._cfg.block_every_s is None
                            else t + self._cfg.block_every_s)
        return self._decision(None, (), pos, len(self._notes))

    def step(self, obs: Observation) -> Decision:
        """One tick of the environment and the plan check (call at every control step
        offline, at every tick online)."""
        if not self._started:
            raise RuntimeError("Supervisor.step before start")
        cfg = self._cfg
        n0, e0 = len(self._notes), len(self._events)
        pos = self._positions(obs)
        t = float(obs.t)
        republish: PlanRecord | None = None
        new: PlanRecord | None = None
        handed_out = self._held is not None and t >= self._held[1] - 1e-9
        if handed_out:
            assert self._held is not None
            new, self._held = self._held[0], None  # pending since asked, published now
        # The leader's report: a pending plan it flies now becomes the current one.
        # (A held plan is not handed out yet: nothing to take, nothing to publish again.)
        pend = self._pending if self._held is None else None
        if pend is not None and obs.leader_plan_id == pend.plan_id:
            self._activate(pend, obs, pos, t)
            if self._events and self._events[-1].t > pend.t:
                self._changed_since = t  # the scene changed while it was computed
        elif (pend is not None and self._republish_at is not None
              and t >= self._republish_at - 1e-9):
            self._note(t, f"the leader has not taken plan {pend.plan_id} "
                          f"(reports {obs.leader_plan_id}): publishing it again")
            republish = pend
            self._republish_at = t + (self._ack_timeout or 0.0)
        self._update_progress(obs, pos, t)

        if cfg.dynamic and t >= self._next_tick - 1e-9:
            self._next_tick += cfg.change_period_s
            self._change(t, pos)
        if self._next_block is not None and t >= self._next_block - 1e-9:
            self._next_block += cfg.block_every_s or 0.0
            self._block(t, pos)
        radii: FloatArray | None = None
        cur = self._current
        if (new is None and self._decide is not None and self._pending is None
                and cur is not None):
            # An ask that failed at the previous step (online): the fallback or fly-on
            # decision from the leader's state now, not from the state the ask began at.
            reason, self._decide = self._decide, None
            rep, ahead, runs_out = self._ahead(obs, cur)
            if rep.blocked or runs_out:
                new = self._no_plan(t, pos[0], self._velocity(obs), ahead, reason)
        if (new is None and self._changed_since is not None and self._pending is None
                and cur is not None):
            # Re-check the plan being flown against the obstacles now.
            self._changed_since = None
            rest, i0 = self._remaining(cur)
            rep = blocked(rest, self._scene, 0, self._spacing_checked(obs, cur),
                          params=self._params)
            if rep.blocked:
                ahead = self._blockage_m(rest, rep.segment, self._spacing_checked(obs, cur))
                new = self._ask(t, pos[0], self._velocity(obs), "blocked",
                                latency_s=self._room_latency(ahead))
                if new is None:
                    self._retry_at = t + cfg.retry_period_s
                    new = self._failed_ask(t, pos[0], self._velocity(obs), ahead, "blocked")
            else:
                fresh = segment_radii(cur.record.path, self._scene, self._params)
                if not np.array_equal(fresh[i0:], cur.radii[i0:]):
                    cur.radii = np.concatenate([cur.radii[:i0], fresh[i0:]])
                    radii = cur.radii.copy()
                    self._refreshes += 1
        if (new is None and self._retry_at is not None and self._pending is None
                and cur is not None and t >= self._retry_at - 1e-9):
            rep, ahead, runs_out = self._ahead(obs, cur)
            new = self._ask(t, pos[0], self._velocity(obs), "retry",
                            latency_s=self._room_latency(ahead))
            if new is None:
                self._retry_at = t + cfg.retry_period_s
                if rep.blocked or runs_out:
                    new = self._failed_ask(t, pos[0], self._velocity(obs), ahead, "retry")
            else:
                self._retry_at = None
        if new is not None:
            release = new.active_t - cfg.planning_latency_s
            if (not handed_out and new.reason in ("blocked", "retry")
                    and release > t + 0.5 * self._dt):
                self._held = (new, release)  # pending from now, handed out at release
                self._pending = new
                self._note(t, f"{new.reason}: plan {new.plan_id} for t={new.active_t:.2f} s "
                              f"(room ahead: {new.active_t - t:.1f} s of latency), handed "
                              f"out at t={release:.2f} s")
                new = None
            else:
                self._publish(new, t)
        d = self._decision(new, tuple(self._events[e0:]), pos, n0)
        return replace(d, radii=radii, republish=republish)

    # ----------------------------------------------------------------- internals

    def _take_id(self) -> int:
        i = self._next_id
        self._next_id += 1
        return i

    def _note(self, t: float, text: str) -> None:
        self._notes.append(f"t={t:.2f} s: {text}")

    def _decision(self, plan: PlanRecord | None, events: tuple[ObstacleEvent, ...],
                  pos: FloatArray, n0: int) -> Decision:
        sc = self._scene
        reached = bool(np.isfinite(pos[0]).all()
                       and float(np.linalg.norm(pos[0] - sc.goal)) <= sc.goal_radius)
        return Decision(plan=plan, obstacle_events=events, scene=sc, reached=reached,
                        notes=tuple(self._notes[n0:]))

    def _positions(self, obs: Observation) -> FloatArray:
        """The positions with every NaN row replaced by that vehicle's last known one."""
        p = np.array(obs.positions, dtype=np.float64)
        n = self._sc.topology.size + 1
        if p.shape != (n, 3):
            raise ValueError(f"Observation.positions must be ({n}, 3), got {p.shape}")
        if not math.isfinite(obs.t):
            raise ValueError("Observation.t must be finite")
        heard = np.asarray(np.isfinite(p).all(axis=1), dtype=bool)
        if self._last_pos is None:
            if not heard[0]:
                raise ValueError("the leader's position is needed (never heard yet)")
            self._last_pos = np.full((n, 3), np.nan)
        for i in np.flatnonzero(~heard):
            if int(i) not in self._unheard:
                self._unheard.add(int(i))
                what = ("its last known position kept for the keep-out" if
                        np.isfinite(self._last_pos[i]).all() else "never heard: left out")
                self._note(obs.t, f"vehicle {int(i)} not heard: {what}")
        for i in np.flatnonzero(heard):
            self._unheard.discard(int(i))
        self._last_pos[heard] = p[heard]
        return self._last_pos.copy()

    def _known(self, pos: FloatArray) -> FloatArray:
        out: FloatArray = pos[np.isfinite(pos).all(axis=1)]
        return out

    @staticmethod
    def _velocity(obs: Observation) -> FloatArray:
        v = np.asarray(obs.leader_velocity, dtype=np.float64).reshape(3)
        if not np.isfinite(v).all():
            raise ValueError("Observation.leader_velocity must be finite")
        return v.copy()

    def _publish(self, rec: PlanRecord, t: float) -> None:
        self._plans.append(rec)
        self._pending = rec
        self._republish_at = (None if self._ack_timeout is None
                              else max(rec.active_t, t) + self._ack_timeout)

    def _activate(self, rec: PlanRecord, obs: Observation, pos: FloatArray, t: float) -> None:
        poly = guidance.Polyline.of(rec.path)
        s = obs.leader_progress_m
        if s is None or obs.leader_plan_id != rec.plan_id:
            s = max(poly.project(pos[0], 0.0, poly.length), 0.0)
        self._current = _Current(rec, poly, np.array(rec.safety_radii, dtype=np.float64),
                                 float(s), t)
        if self._pending is not None and self._pending.plan_id == rec.plan_id:
            self._pending = None
            self._republish_at = None

    def _update_progress(self, obs: Observation, pos: FloatArray, t: float) -> None:
        """The leader's progress on the current plan: the reported one, else its
        position's projection, monotone, over a window of what it can have flown."""
        cur = self._current
        if cur is None:
            return
        if obs.leader_plan_id == cur.record.plan_id and obs.leader_progress_m is not None:
            cur.progress_m = float(obs.leader_progress_m)
        else:
            window = max(PROGRESS_WINDOW_MIN_M,
                         2.0 * self._speed * max(t - cur.progress_t, 0.0))
            cur.progress_m = cur.poly.project(pos[0], cur.progress_m, window)
        cur.progress_t = t

    def _spacing_checked(self, obs: Observation, cur: _Current) -> float:
        """The spacing in force, for the blocked check, less SPACING_TIE_M."""
        if obs.spacing_m is not None:
            d = float(obs.spacing_m)
        else:
            sched = spacing_schedule(cur.record.path, cur.radii, self._sc, self._slots)
            d = sched(cur.progress_m, self._speed)
        return max(d - SPACING_TIE_M, 0.0)

    def _plan_ahead(self) -> FloatArray:
        """The leader's positions over the next ``keep_out_ahead_s`` at cruise along the
        plan it flies (from its progress; straight on past the end) and along a pending
        plan (from its start, where it was asked)."""
        reach = self._cfg.keep_out_ahead_s * self._speed
        out = []
        if self._current is not None:
            out.append(_along(self._current.poly, self._current.progress_m, reach))
        if self._pending is not None:
            out.append(_along(guidance.Polyline.of(self._pending.path), 0.0, reach))
        return np.vstack(out) if out else np.zeros((0, 3))

    def _remaining(self, cur: _Current) -> tuple[FloatArray, int]:
        """The rest of the current path from the leader's projection; its first index."""
        i = cur.poly.segment_at(cur.progress_m)
        here = cur.poly.point_at(cur.progress_m)
        rest = np.vstack([here, cur.record.path[i + 1:]])
        if np.linalg.norm(rest[1] - rest[0]) < 1.0:  # at a vertex
            rest = rest[1:] if rest.shape[0] > 2 else rest
        return rest, i

    def _blockage_m(self, rest: FloatArray, segment: int | None, spacing: float) -> float:
        """Arc length along ``rest`` to its first point closer to an obstacle or the ground
        than :func:`gcs.planning.blocked` allows (max(r_safe, 2 spacing) + margin on the
        first segment, r_safe + margin on the others), sampled every
        :data:`BLOCKAGE_STEP_M` from the blocked ``segment`` on; that segment's start if
        no sample is (the segment check is exact, the samples are not)."""
        if segment is None:
            return math.inf
        p = self._params
        cum = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(rest, axis=0),
                                                              axis=1))))
        for i in range(segment, rest.shape[0] - 1):
            length = float(cum[i + 1] - cum[i])
            u = np.linspace(0.0, 1.0, max(int(math.ceil(length / BLOCKAGE_STEP_M)), 1) + 1)
            pts = rest[i] + u[:, None] * (rest[i + 1] - rest[i])
            clear = np.minimum(point_clearance(pts, self._scene.obstacles), pts[:, 2])
            need = (max(p.r_safe_m, 2.0 * spacing) + _track_margin(p) if i == 0
                    else p.required_clearance_m)
            bad = np.flatnonzero(clear < need)
            if bad.size:
                return float(cum[i] + u[bad[0]] * length)
        return float(cum[segment])

    def _ahead(self, obs: Observation, cur: _Current) -> tuple[BlockedReport, float, bool]:
        """The rest of the current plan checked: the report, how far ahead its blockage
        (or its end, when it runs out within two retry periods) is, m, and whether it runs
        out (past its end the path is not checked)."""
        left = cur.poly.length - cur.progress_m
        rest, _ = self._remaining(cur)
        rep = blocked(rest, self._scene, 0, self._spacing_checked(obs, cur),
                      params=self._params)
        runs_out = left < 2.0 * self._cfg.retry_period_s * self._speed
        ahead = (self._blockage_m(rest, rep.segment, self._spacing_checked(obs, cur))
                 if rep.blocked else math.inf)
        if runs_out:
            ahead = min(ahead, left)
        return rep, ahead, runs_out

    def _failed_ask(self, t: float, position: FloatArray, velocity: FloatArray,
                    ahead: float, reason: str) -> PlanRecord | None:
        """After a failed ask: :meth:`_no_plan` now (offline, where time stood still while
        it ran), or at the next step (online, ``latency_max_s`` set: the ask took wall time,
        up to 3 s, and a fallback chosen from the state it began at starts hundreds of
        metres behind the leader: simple 0 with --block-every 20 flew a climbing turn
        published 2.7 s after the state it was made from into an obstacle)."""
        if self._latency_max is None:
            return self._no_plan(t, position, velocity, ahead, reason)
        self._decide = reason
        return None

    def _no_plan(self, t: float, position: FloatArray, velocity: FloatArray, ahead: float,
                 reason: str) -> PlanRecord | None:
        """No plan from the leader's state, and the current one is blocked (or runs out)
        ``ahead`` m on. While fewer than FLY_ON_FAILURES asks in a row failed and the
        blockage is more than HOLD_PLAN_M ahead, fly on (clear up to there) and retry;
        else a clear fallback manoeuvre if there is one; else fly on while the blockage
        is more than HOLD_PLAN_M ahead; else the last resort (the clearest manoeuvre).
        None: fly on."""
        room = ahead > HOLD_PLAN_M
        if room and self._failures < FLY_ON_FAILURES:
            self._note(t, f"blocked {ahead:.0f} m ahead: flying on, retrying")
            return None
        fb = self._fallback(t, position, velocity, reason, clear_only=True)
        if fb is not None or not room:
            return fb or self._fallback(t, position, velocity, reason)
        self._note(t, f"blocked {ahead:.0f} m ahead, no clear fallback: flying on, retrying")
        return None

    def _change(self, t: float, pos: FloatArray) -> None:
        """The SPEC §5 change tick."""
        keep = np.vstack([self._known(pos), self._plan_ahead()])
        try:
            res = scene_step(self._scene, self._change_rng, keep_out_points=keep,
                             keep_out_m=self._cfg.keep_out_m, sigma0=self._cfg.sigma0)
        except SceneError as exc:
            self._note(t, f"no obstacle change: {exc}")
            return
        if res.changed:
            self._scene = res.scene
            o = self._scene.obstacles
            for i in res.moved_spheres:
                c = o.sphere_centers[i]
                self._events.append(ObstacleEvent(t, int(i), (float(c[0]), float(c[1]),
                                                              float(c[2])),
                                                  float(o.sphere_radii[i])))
            self._changed_since = t

    def _block(self, t: float, pos: FloatArray) -> None:
        """The ``block_every_s`` stress: a sphere onto the plan the leader will fly (the
        pending one from where it was asked, else the current one from its progress)."""
        if self._pending is not None:
            poly, s0 = guidance.Polyline.of(self._pending.path), 0.0
        elif self._current is not None:
            poly, s0 = self._current.poly, self._current.progress_m
        else:
            return
        got = block_path(self._scene, poly, s0, self._cfg.keep_out_ahead_s * self._speed,
                         np.vstack([self._known(pos), self._plan_ahead()]),
                         self._cfg.keep_out_m, SceneConfig().keep_out_m, self._block_rng)
        if got is None:
            self._note(t, "no block: the plan beyond the keep-out is too short or nowhere "
                          "clear of the swarm")
            return
        i, c = got
        o = self._scene.obstacles
        centers = np.array(o.sphere_centers)
        centers[i] = c
        self._scene = replace(self._scene, obstacles=replace(o, sphere_centers=centers))
        self._events.append(ObstacleEvent(t, i, (float(c[0]), float(c[1]), float(c[2])),
                                          float(o.sphere_radii[i])))
        self._changed_since = t

    def _room_latency(self, ahead_m: float) -> float:
        """The planning latency a replan models (``latency_max_s``): the share
        ROOM_SHARE of the time to fly to HOLD_PLAN_M before a blockage ``ahead_m``
        on (inf: none), between ``planning_latency_s`` and the maximum, s."""
        base = self._cfg.planning_latency_s
        top = self._latency_max
        if top is None:
            return base
        room_s = ROOM_SHARE * (ahead_m - HOLD_PLAN_M) / self._speed
        return float(min(max(room_s, base), top))

    def _predicted(self, position: FloatArray, velocity: FloatArray,
                   latency_s: float | None = None) -> tuple[FloatArray, FloatArray]:
        """The leader's state when a plan asked for now becomes active: it flies on along
        the current plan's filleted track (radius R_t, :class:`agent.guidance.Track`) for
        ``latency_s`` (default ``planning_latency_s``) at its speed, its offset from the
        track carried along.

        Planning from the state now with a straight lead-in along the velocity (as
        before) fails when the leader is in a turn: after the latency it is off the
        lead-in and heading away from it (complex 3 with --block-every 8: 9 m and 11 deg
        at the switch, 78 m off the new plan 3 s later, within 45 m of an obstacle)."""
        cur = self._current
        lat = self._cfg.planning_latency_s if latency_s is None else latency_s
        if cur is None or lat <= 0.0:
            return position.copy(), velocity.copy()
        if self._track is None or self._track[0] != cur.record.plan_id:
            self._track = (cur.record.plan_id, guidance.Track.of(
                cur.poly, guidance_turn_radius_m(self._sc.guidance)))
        track = self._track[1]
        s_now = float(np.interp(cur.progress_m, track.map_poly, track.map_track))
        speed = float(np.linalg.norm(velocity))
        p0, _, _ = track.jet(s_now)
        p1, d1, _ = track.jet(s_now + speed * _after(0.0, lat, self._dt))
        return position + (p1 - p0), d1 * speed

    def _ask(self, t: float, position: FloatArray, velocity: FloatArray,
             reason: str, *, latency_s: float | None = None) -> PlanRecord | None:
        """Plan from the leader's state at the plan's activation (:meth:`_predicted`), with
        the wider-search retries; its lead-in then needs no latency part. ``latency_s``
        (default ``planning_latency_s``): the latency modelled; a longer one scales the
        planner's sample and time budgets with it."""
        base = self._cfg.planning_latency_s
        lat = base if latency_s is None else latency_s
        if self._on_ask is not None:
            self._on_ask(lat)
        params = self._params
        if lat > base + 1e-9:
            k = lat / base
            params = replace(params, time_budget_s=k * params.time_budget_s,
                             max_samples_first=math.ceil(k * params.max_samples_first))
        latency = None
        if reason != "initial" and self._current is not None:
            position, velocity = self._predicted(position, velocity, lat)
            latency = 0.0
        res, total = plan_with_retries(self._scene, position.copy(), velocity, self._cfg,
                                       params, self._plan_rng, self._clock,
                                       self._plan_fn, t=t, reason=reason, notes=self._notes,
                                       latency_s=latency)
        if res is None:
            self._failures += 1
            return None
        self._failures = 0
        return PlanRecord(self._take_id(), t, _after(t, lat, self._dt),
                          reason, res.path, segment_radii(res.path, self._scene, self._params),
                          total, self._cfg.algorithm, res.status.value)

    def _fallback(self, t: float, position: FloatArray, velocity: FloatArray,
                  reason: str, *, clear_only: bool = False) -> PlanRecord | None:
        """A manoeuvre that ends in a loiter circle (see :func:`fallback_candidates`):
        the first clear one of the basic set (loiter, climbing turn, climbing hold, hold),
        else the clearest clear one of the wider set (turns of 45-225 deg, level, climbing
        or descending, a straight of 0-800 m, then a loiter), else a steep climbing turn;
        clear = every segment keeps r_safe + the track margin from every obstacle and the
        ground, and every point stays the track bound inside the box. When none is clear,
        the clearest one inside the box is flown and the report says so; None: nothing
        stays in the box."""
        params, scene = self._params, self._scene
        need = params.r_safe_m + _track_margin(params)
        inset = guidance_bound_m(self._sc.guidance)
        near_m = self._cfg.keep_out_ahead_s * self._speed
        memo = self._fb_memo
        if memo is not None and memo[0] == t and np.array_equal(memo[1], position):
            chosen, seen = memo[2], memo[3]  # searched already at this instant
        else:
            chosen, seen = self._search(t, position, velocity, need, inset, near_m)
            self._fb_memo = (t, position.copy(), chosen, seen)
        if chosen is None and clear_only:
            return None
        if chosen is None and seen:
            # None is clear throughout: the plan is retried (and the fallback re-chosen)
            # every retry_period_s, so the next near_m (no obstacle appears closer along
            # the plan) matters first: the clearest overall of those clear over it, else
            # the one clearest over it.
            ok = [c for c in seen if c[0] >= need]
            near, d, kind, pts = (max(ok, key=lambda c: c[1]) if ok
                                  else max(seen, key=lambda c: c[0]))
            self._note(t, f"{reason}: replan failed and no fallback keeps {need:.1f} m; "
                          f"flying a {kind} that keeps {near:.1f} m over its first "
                          f"{near_m:.0f} m and {d:.1f} m overall")
            chosen = (d, kind, pts)
        if chosen is None:
            self._note(t, f"{reason}: replan failed and no fallback stays in the box; "
                          "flying on")
            return None
        _, kind, pts = chosen
        rec = PlanRecord(self._take_id(), t, _after(t, 0.0, self._dt), kind, pts,
                         segment_radii(pts, scene, params), 0.0, "fallback", "ok")
        self._note(t, f"{reason}: replan failed, {kind} (plan {rec.plan_id})")
        return rec

    def _search(self, t: float, position: FloatArray, velocity: FloatArray, need: float,
                inset: float, near_m: float,
                ) -> tuple[tuple[float, str, FloatArray] | None,
                           list[tuple[float, float, str, FloatArray]]]:
        """The fallback search (see :meth:`_fallback`): the chosen clear manoeuvre (or
        None) and every candidate seen as (clearance over the first ``near_m``, overall
        clearance, kind, points)."""
        params, scene = self._params, self._scene
        g = self._sc.guidance
        climb = 0.9 * guidance_climb_max_rad(g)
        steep = 0.9 * self._sc.airframe.gamma_max_rad
        seen: list[tuple[float, float, str, FloatArray]] = []
        chosen: tuple[float, str, FloatArray] | None = None
        for stage in ("basic", "wider", "escape", "steep"):
            if stage == "escape":
                esc = self._escape(t, position, velocity, need, inset)
                if esc is not None:
                    chosen = esc
                    break
                continue
            cands = fallback_candidates(position, velocity, stage, turn_r=self._turn_r,
                                        loiter_r=self._loiter_r, hold_m=HOLD_S * self._speed,
                                        climb_rad=climb, steep_rad=steep)
            best: tuple[float, str, FloatArray] | None = None
            rank = {k: i for i, (k, _) in reversed(list(enumerate(cands)))}
            best_key: tuple[float, float] = (0.0, -math.inf)
            for kind, pts in cands:
                if (np.any(pts[:, :2] < scene.bounds_min[:2] + inset)
                        or np.any(pts[:, :2] > scene.bounds_max[:2] - inset)
                        or np.any(pts[:, 2] > scene.bounds_max[2] - inset)):
                    continue
                seg = segment_clearance(pts[:-1], pts[1:], scene.obstacles, cap_m=1e4,
                                        tol_m=params.clearance_tol_m)
                seg = np.minimum(seg, np.minimum(pts[:-1, 2], pts[1:, 2]))  # the ground
                s0 = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0),
                                                                     axis=1))[:-1]))
                d = float(seg.min())
                seen.append((float(seg[s0 <= near_m].min()), d, kind, pts))
                if d < need:
                    continue
                # basic, steep: the first kind with a clear one, its clearer side;
                # wider: the clearest
                key = (0.0 if stage == "wider" else -float(rank[kind]), d)
                if best is None or key > best_key:
                    best, best_key = (d, kind, pts), key
            if best is not None:
                chosen = best
                break
        return chosen, seen

    def _escape(self, t: float, position: FloatArray, velocity: FloatArray, need: float,
                inset: float) -> tuple[float, str, FloatArray] | None:
        """The wider search's last step: a plan from the leader's state to a roomy point
        of the box (not the target), then a loiter there; None if no such plan is clear.

        Goals: the points of a :data:`ESCAPE_GRID_M` grid (x, y; z at 200, 400, 600 m)
        at least :data:`ESCAPE_MIN_M` from the leader with clearance >= need + the turn
        radius, the nearest to the target first, :data:`ESCAPE_GOALS` of them; each planned with
        :func:`gcs.mission_flight.plan_with_retries` (its rounds, budgets, lead-ins) and
        followed by a loiter circle (``turn_r`` or ``loiter_r``, either side) tangent to
        the last leg, the whole of it clear of ``need``."""
        scene, params = self._scene, self._params
        lo = scene.bounds_min + inset + need
        hi = scene.bounds_max - inset - need
        xs = np.arange(lo[0], hi[0] + 1e-9, ESCAPE_GRID_M)
        ys = np.arange(lo[1], hi[1] + 1e-9, ESCAPE_GRID_M)
        zs = np.array([z for z in (200.0, 400.0, 600.0) if lo[2] <= z <= hi[2]])
        if xs.size == 0 or ys.size == 0 or zs.size == 0:
            return None
        grid = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1).reshape(-1, 3)
        clear = np.minimum(point_clearance(grid, scene.obstacles), grid[:, 2])
        far = np.linalg.norm(grid - position, axis=1) >= ESCAPE_MIN_M
        ok = far & (clear >= need + self._turn_r)
        # the roomy points nearest the target first (a move away that keeps the mission on)
        to_goal = np.linalg.norm(grid - scene.goal, axis=1)
        order = np.flatnonzero(ok)[np.argsort(to_goal[ok], kind="stable")][:ESCAPE_GOALS]
        for k in order:
            goal = grid[k]
            sc = replace(scene, goal=goal)
            res, _ = plan_with_retries(sc, position.copy(), velocity, self._cfg, params,
                                       self._plan_rng, self._clock, self._plan_fn, t=t,
                                       reason="escape", notes=self._notes, latency_s=0.0)
            if res is None:
                continue
            path = res.path
            end_dir = path[-1] - path[-2]
            chi = math.atan2(float(end_dir[1]), float(end_dir[0]))
            for r in (self._turn_r, self._loiter_r):
                for side in (1.0, -1.0):
                    pts = _then_loiter(path, chi, side, r)
                    if (np.any(pts[:, :2] < scene.bounds_min[:2] + inset)
                            or np.any(pts[:, :2] > scene.bounds_max[:2] - inset)
                            or np.any(pts[:, 2] > scene.bounds_max[2] - inset)):
                        continue
                    n0 = path.shape[0] - 1  # the loiter's segments (the plan is checked)
                    seg = segment_clearance(pts[n0:-1], pts[n0 + 1:], scene.obstacles,
                                            cap_m=1e4, tol_m=params.clearance_tol_m)
                    d = float(min(seg.min(), pts[n0:, 2].min()))
                    if d >= need:
                        return d, "escape", pts
        return None


ESCAPE_GRID_M = 250.0
"""Spacing of the escape search's goal grid, m."""
ESCAPE_MIN_M = 800.0
"""Escape goals keep at least this far from the leader (a real move away), m."""
ESCAPE_GOALS = 3
"""Goals tried by the escape search (each up to ``replan_attempts`` planning rounds)."""
TERMINAL_LOOPS = 3.0
"""Loops of the loiter circle every fallback manoeuvre ends in (the plan is retried every
``retry_period_s`` meanwhile; a level circle flown again stays as clear as its first loop)."""
WIDER_TURNS_DEG = (45.0, 90.0, 135.0, 180.0, 225.0)
"""Turns of the wider fallback search, deg (multiples of the 15 deg chord)."""
WIDER_STRAIGHTS_M = (0.0, 400.0, 800.0)
"""Straights after the turn in the wider search, m."""


def _heading(chi: float) -> FloatArray:
    return np.array([math.cos(chi), math.sin(chi), 0.0])


def _then_loiter(prefix: FloatArray, chi_end: float, side: float,
                 loiter_r: float) -> FloatArray:
    """``prefix`` followed by a level loiter circle tangent to the course chi_end at its
    last point (TERMINAL_LOOPS loops of 15 degree chords)."""
    circle = loiter_path(prefix[-1], _heading(chi_end), side, loiter_r, loops=TERMINAL_LOOPS)
    return np.vstack([prefix, circle[1:]])


def fallback_candidates(position: FloatArray, velocity: FloatArray, stage: str, *,
                        turn_r: float, loiter_r: float, hold_m: float, climb_rad: float,
                        steep_rad: float) -> list[tuple[str, FloatArray]]:
    """The fallback manoeuvres from (position, velocity), each a polyline that ends in a
    level loiter circle of radius ``loiter_r`` (so that, once flown, it stays clear while
    the scene does not change), in order of preference.

    ``basic``: a loiter tangent to the velocity (left, right); a climbing half-turn (a
    helix of 15 degree chords at ``turn_r`` climbing at ``climb_rad``) then a loiter;
    holding course ``hold_m`` climbing at ``climb_rad``, then level, each then a loiter
    (either side). ``wider``: turns of :data:`WIDER_TURNS_DEG` either side at ``turn_r``,
    level, climbing or descending at ``climb_rad``, then :data:`WIDER_STRAIGHTS_M` straight
    on, then a loiter either side (of radius ``loiter_r`` or ``turn_r``). ``steep``: the
    climbing half-turn at ``steep_rad`` (beyond the guidance's bound) then a loiter.
    Junctions turn <= 15 degrees and the legs are 15 degree chords at radii >= R_t / cos
    7.5 deg, so the leg rule holds."""
    pos = np.asarray(position, dtype=np.float64)
    chi = math.atan2(float(velocity[1]), float(velocity[0]))
    out: list[tuple[str, FloatArray]] = []

    def turn(side: float, deg: float, gamma: float) -> tuple[FloatArray, float]:
        pts = loiter_path(pos, velocity, side, turn_r, loops=deg / 360.0, climb_rad=gamma)
        return pts, chi + side * math.radians(deg)

    def straight(prefix: FloatArray, course: float, length: float,
                 gamma: float) -> FloatArray:
        if length <= 0.0:
            return prefix
        end = prefix[-1] + length * (_heading(course) + np.array([0.0, 0.0, math.tan(gamma)]))
        return np.vstack([prefix, end])

    if stage == "basic":
        for side in (1.0, -1.0):
            out.append(("loiter", loiter_path(pos, velocity, side, loiter_r,
                                              loops=TERMINAL_LOOPS)))
        for side in (1.0, -1.0):
            pts, c = turn(side, 180.0, climb_rad)
            out.append(("climbing turn", _then_loiter(pts, c, side, loiter_r)))
        for kind, gamma in (("climbing hold", climb_rad), ("hold", 0.0)):
            # hold_m of flight at gamma: the horizontal part is hold_m cos(gamma)
            pre = straight(pos[None, :], chi, hold_m * math.cos(gamma), gamma)
            for side in (1.0, -1.0):
                out.append((kind, _then_loiter(pre, chi, side, loiter_r)))
    elif stage == "wider":
        for deg in WIDER_TURNS_DEG:
            for gamma in (0.0, climb_rad, -climb_rad):
                for side in (1.0, -1.0):
                    pts, c = turn(side, deg, gamma)
                    for length in WIDER_STRAIGHTS_M:
                        pre = straight(pts, c, length, gamma)
                        for end_side in (side, -side):
                            for r in (loiter_r, turn_r):
                                out.append(("turn and loiter",
                                            _then_loiter(pre, c, end_side, r)))
    elif stage == "steep":
        for side in (1.0, -1.0):
            pts, c = turn(side, 180.0, steep_rad)
            out.append(("steep climbing turn", _then_loiter(pts, c, side, loiter_r)))
    else:
        raise ValueError(f"unknown fallback stage {stage!r}")
    return out
