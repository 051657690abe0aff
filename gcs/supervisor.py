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
from dataclasses import dataclass, replace

import numpy as np

from agent import guidance
from agent.formation import shape_offsets
from gcs.clearance import segment_clearance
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
    guidance_climb_max_rad,
    guidance_turn_radius_m,
    loiter_path,
    mission_planner_params,
    plan_with_retries,
    segment_radii,
    spacing_schedule,
)
from gcs.planning import PlanResult, blocked
from gcs.scene import Scene, SceneConfig, SceneError
from gcs.scene import step as scene_step

__all__ = ["Decision", "Observation", "Supervisor", "PROGRESS_WINDOW_MIN_M"]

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
    """

    def __init__(self, scene: Scene, config: MissionConfig, *, seed: int,
                 plan_fn: PlanFn | None = None, clock: Clock | None = None,
                 initial: PlanResult | None = None, plan_first: bool = True,
                 first_plan_id: int = 1, ack_timeout_s: float | None = None) -> None:
        if first_plan_id < 1:
            raise ValueError(f"first_plan_id={first_plan_id} must be >= 1")
        if ack_timeout_s is not None and not (math.isfinite(ack_timeout_s)
                                              and ack_timeout_s > 0):
            raise ValueError(f"ack_timeout_s={ack_timeout_s} must be None or finite > 0")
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
        self._republish_at: float | None = None
        self._retry_at: float | None = None
        self._changed_since: float | None = None
        self._next_tick = math.inf
        self._next_block: float | None = None
        self._refreshes = 0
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
        # The leader's report: a pending plan it flies now becomes the current one.
        pend = self._pending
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
        new: PlanRecord | None = None
        radii: FloatArray | None = None
        cur = self._current
        if self._changed_since is not None and self._pending is None and cur is not None:
            # Re-check the plan being flown against the obstacles now.
            self._changed_since = None
            rest, i0 = self._remaining(cur)
            rep = blocked(rest, self._scene, 0, self._spacing_checked(obs, cur),
                          params=self._params)
            if rep.blocked:
                new = self._ask(t, pos[0], self._velocity(obs), "blocked")
                if new is None:
                    self._retry_at = t + cfg.retry_period_s
                    if not self._far_ahead(t, rest, rep.segment):
                        new = self._fallback(t, pos[0], self._velocity(obs), "blocked")
            else:
                fresh = segment_radii(cur.record.path, self._scene, self._params)
                if not np.array_equal(fresh[i0:], cur.radii[i0:]):
                    cur.radii = np.concatenate([cur.radii[:i0], fresh[i0:]])
                    radii = cur.radii.copy()
                    self._refreshes += 1
        if (new is None and self._retry_at is not None and self._pending is None
                and cur is not None and t >= self._retry_at - 1e-9):
            new = self._ask(t, pos[0], self._velocity(obs), "retry")
            if new is None:
                self._retry_at = t + cfg.retry_period_s
                left = cur.poly.length - cur.progress_m
                rest, _ = self._remaining(cur)
                rep = blocked(rest, self._scene, 0, self._spacing_checked(obs, cur),
                              params=self._params)
                runs_out = left < 2.0 * cfg.retry_period_s * self._speed
                if (rep.blocked and not self._far_ahead(t, rest, rep.segment)) or runs_out:
                    # close to the blockage, or out of path
                    new = self._fallback(t, pos[0], self._velocity(obs), "retry")
            else:
                self._retry_at = None
        if new is not None:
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

    def _far_ahead(self, t: float, rest: FloatArray, segment: int | None) -> bool:
        """The blocked segment of ``rest`` starts more than HOLD_PLAN_M ahead: keep flying
        the plan (clear up to there) and retry, rather than a fallback manoeuvre."""
        if segment is None:
            return True
        ahead = float(np.linalg.norm(np.diff(rest[: segment + 1], axis=0), axis=1).sum())
        if ahead > HOLD_PLAN_M:
            self._note(t, f"blocked {ahead:.0f} m ahead: flying on, retrying")
            return True
        return False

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

    def _ask(self, t: float, position: FloatArray, velocity: FloatArray,
             reason: str) -> PlanRecord | None:
        """Plan from the leader's state now, with the wider-search retries."""
        res, total = plan_with_retries(self._scene, position.copy(), velocity, self._cfg,
                                       self._params, self._plan_rng, self._clock,
                                       self._plan_fn, t=t, reason=reason, notes=self._notes)
        if res is None:
            return None
        return PlanRecord(self._take_id(), t, _after(t, self._cfg.planning_latency_s,
                                                     self._dt),
                          reason, res.path, segment_radii(res.path, self._scene, self._params),
                          total, self._cfg.algorithm, res.status.value)

    def _fallback(self, t: float, position: FloatArray, velocity: FloatArray,
                  reason: str) -> PlanRecord | None:
        """The first clear manoeuvre of: loiter (clearer side), climbing turn, climbing
        hold, hold, steep climbing turn; else the clearest one (noted); None: nothing
        stays in the box."""
        pos, vel = position.copy(), velocity
        params, scene, speed = self._params, self._scene, self._speed
        need = params.r_safe_m + _track_margin(params)
        climb_max = guidance_climb_max_rad(self._sc.guidance)
        horiz = np.array([vel[0], vel[1], 0.0])
        horiz /= max(float(np.linalg.norm(horiz)), 1e-9)
        hold = np.vstack([pos, pos + HOLD_S * speed * horiz])
        up = math.tan(0.9 * climb_max)
        climb_hold = np.vstack([pos, pos + HOLD_S * speed * (horiz + np.array([0, 0, up]))
                                / math.hypot(1.0, up)])
        climb = 0.9 * climb_max
        steep = 0.9 * self._sc.airframe.gamma_max_rad
        turn_r, loiter_r = self._turn_r, self._loiter_r
        candidates = [
            ("loiter", loiter_path(pos, vel, 1.0, loiter_r)),
            ("loiter", loiter_path(pos, vel, -1.0, loiter_r)),
            ("climbing turn", loiter_path(pos, vel, 1.0, turn_r, loops=0.5, climb_rad=climb)),
            ("climbing turn", loiter_path(pos, vel, -1.0, turn_r, loops=0.5,
                                          climb_rad=climb)),
            ("climbing hold", climb_hold),
            ("hold", hold),
            # Beyond the guidance's bound: only when nothing above is clear.
            ("steep climbing turn", loiter_path(pos, vel, 1.0, turn_r, loops=0.5,
                                                climb_rad=steep)),
            ("steep climbing turn", loiter_path(pos, vel, -1.0, turn_r, loops=0.5,
                                                climb_rad=steep)),
        ]
        rank = {"loiter": 0, "climbing turn": 1, "climbing hold": 2, "hold": 3,
                "steep climbing turn": 4}
        best: tuple[float, str, FloatArray] | None = None
        least_bad: tuple[float, str, FloatArray] | None = None
        for kind, pts in candidates:
            if np.any(pts < scene.bounds_min) or np.any(pts > scene.bounds_max):
                continue
            d = float(segment_clearance(pts[:-1], pts[1:], scene.obstacles,
                                        cap_m=1e4, tol_m=params.clearance_tol_m).min())
            d = min(d, float(pos[2]))
            if least_bad is None or d > least_bad[0]:
                least_bad = (d, kind, pts)
            if d >= need and (best is None or rank[kind] < rank[best[1]]
                              or (kind == best[1] and d > best[0])):
                best = (d, kind, pts)
        if best is None and least_bad is not None:
            self._note(t, f"{reason}: replan failed and no fallback keeps {need:.1f} m; the "
                          f"clearest one, a {least_bad[1]}, keeps {least_bad[0]:.1f} m")
            best = least_bad
        if best is None:
            self._note(t, f"{reason}: replan failed and no fallback stays in the box; "
                          "flying on")
            return None
        _, kind, pts = best
        rec = PlanRecord(self._take_id(), t, _after(t, 0.0, self._dt), kind, pts,
                         segment_radii(pts, scene, params), 0.0, "fallback", "ok")
        self._note(t, f"{reason}: replan failed, {kind} (plan {rec.plan_id})")
        return rec
