"""``swarm-gcs run``: the ground station's mission runtime over the swarm bus (issue 10
item 1). The adapter around the pure parts: the supervisor (:mod:`gcs.supervisor`, the
environment and the plans), :mod:`gcs.mission_config` (what the agents' config means for
the ground station, the messages it publishes), :mod:`gcs.telemetry` (what was received,
the record) and :mod:`gcs.status` (the operator's screen).

One thread: Zenoh's callbacks only validate and queue (``agent.bus.Inbox`` and a notify
hook that appends (receive time, message) to a deque); the loop drains the queue every
tick. The run:

1. open a :class:`agent.bus.SwarmBus` (peer or client as the config's ``[bus]`` and the
   command line say), listen to every vehicle's state and rho, the events and the mission
   keys, announce ``alive/gcs``;
2. wait for every vehicle's liveliness token (``--wait-agents``): missing -> exit 1 naming
   them;
3. ask the bus for the mission in force (the late-joiner query, answered by the leader
   agent and any peer that holds them): a plan there means a mission in flight, which is
   **picked up** (:meth:`gcs.supervisor.Supervisor.resume`: plan ids continue above the
   highest seen, obstacles are the bus's); otherwise the mission starts on the seeded
   scene (:func:`gcs.mission_config.mission_scene`);
4. wait for the leader's state, then ``start()`` (the first plan from the leader's reported
   position and velocity) and publish obstacles, formation (version above the leader's, see
   :func:`gcs.mission_config.formation_version`) and plan, in that order;
5. every tick (``tick_hz``): an :class:`gcs.supervisor.Observation` from the latest states
   (not heard within ``stale_s``: NaN) and the leader's rho (its ``plan_id`` and
   ``spacing_m``), ``step()``, publish what it decided (new obstacles, a new plan with its
   formation, a plan re-published that the leader did not take), the status;
6. end when the leader is in the target sphere, at ``--timeout`` s of mission time, or on
   SIGINT / SIGTERM; publish the end plan (:func:`gcs.mission_config.end_plan`: a level
   loiter circle from the leader's state, README "swarm-gcs run"), wait briefly for the
   leader to report it, and write the record (:func:`write_mission_record`).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO, Any

import numpy as np
import zenoh

from agent import wire
from agent.bus import BusConfig, BusError, SwarmBus, vehicle_ids
from agent.config import MissionConfig as AgentMission
from gcs import record as rec
from gcs.clearance import point_clearance
from gcs.mission_config import (
    BusMission,
    MissionConfigError,
    derive_mission,
    end_plan,
    formation_message,
    formation_version,
    mission_scene,
    obstacles_message,
    scene_with_obstacles,
    spacing_steps,
)
from gcs.mission_flight import (
    LEAD_IN_LATENCY_S,
    MissionConfig,
    PlanRecord,
    default_plan_fn,
    guidance_bound_m,
    guidance_turn_radius_m,
    mission_planner_params,
    mission_report,
    plan_with_retries,
)
from gcs.planning import PlannerParams, PlanResult
from gcs.scene import Scene
from gcs.status import Status, StatusView, snapshot
from gcs.supervisor import Decision, Observation, Supervisor
from gcs.telemetry import Telemetry, mission_log, spacing_error_stats
from sim_vehicle import dynamics

LOG = logging.getLogger("swarmlink.gcs")

EXIT_OK = 0
"""The leader reached the target with every bound kept, or the operator stopped the run."""
EXIT_FAILED = 1
"""Vehicles missing, no leader state, the bus, or a mission that failed (timeout, bound)."""
EXIT_BAD_INPUT = 2
"""Bad config or arguments."""

DEGRADED_KINDS = frozenset({
    "degraded", "degraded_loiter", "recovered", "override", "own_failsafe", "link_lost",
    "link_recovered", "telemetry_stale", "loop_stalled", "stop_unsafe", "plan_refused",
    "command_refused",
})
"""Agent events that belong to the degraded policies and failsafes (README "Degraded
policies and safety"): listed in the report's ``degraded_events``."""


class GcsError(RuntimeError):
    """The run cannot go on (exit code 1); the message says why."""


@dataclass(frozen=True, kw_only=True)
class RunOptions:
    """Options of ``swarm-gcs run`` beyond the mission config."""

    out: Path
    """Record folder."""
    env: str = "complex"
    """Scene family: simple, general, complex."""
    seed: int = 0
    """Scene seed (and the supervisor's: changes, planner, blocks)."""
    algorithm: str = "improved"
    """Planner."""
    dynamic: bool = True
    """Obstacles change in flight (SPEC §5)."""
    block_every_s: float | None = None
    """Stress: a sphere onto the path every this many s (MissionConfig.block_every_s)."""
    timeout_s: float = 150.0
    """Mission time limit, s (the offline flight's ``time_limit_s``)."""
    wait_agents_s: float = 30.0
    """How long to wait for every vehicle's liveliness token and the leader's state, s."""
    tick_hz: float = 10.0
    """Environment loop rate, Hz."""
    stale_s: float = 1.0
    """A vehicle whose last state arrived longer ago than this is "not heard", s."""
    query_s: float = 2.0
    """Timeout of the query for the mission in force, s."""
    ack_timeout_s: float = 3.0
    """A plan the leader has not reported this long after it should fly it is published
    again, s."""
    end_wait_s: float = 3.0
    """How long to wait for the leader to report the end plan, s."""
    plan_budget_s: float = 0.8
    """Wall time the planner may spend per tick, over all its rounds, s: below the planning
    latency the plans' lead-in covers (``MissionConfig.planning_latency_s``, 1 s), because
    online the leader flies on while the planner runs (:class:`BoundedPlanner`)."""
    replan_budget_max_s: float = 3.0
    """Wall time a replan of a blocked plan may take at most, over all its rounds, s: it
    models a longer planning latency while the room before the blockage allows
    (:class:`gcs.supervisor.Supervisor`'s ``latency_max_s`` = the mission's
    ``planning_latency_s`` + this - ``plan_budget_s``), with budgets scaled to it. Under load
    the 0.8 s of a replan held too few samples: complex 0 with --block-every 20 failed every
    replan for 8-10 s while two demos ran side by side."""
    launch_wait_s: float = 60.0
    """Launch window: how long to wait for a leader state from which a first plan can be
    made (in the box, its lead-in clear), retrying, before the supervisor's own start (a
    fallback manoeuvre) is taken, s. Meanwhile the agents wait and every vehicle flies on
    in its autopilot's mode (a loiter, or straight in a cruise mode: then the window also
    ends while the room ahead still holds a fallback, :meth:`GroundStation.launch_plan`)."""
    launch_budget_s: float = 3.0
    """Wall time of one launch planning try, over all its rounds, s. Larger than a replan's
    ``plan_budget_s``: the first plan has no plan in force to fall back on, and the swarm
    flies straight meanwhile, so it is planned from the leader's state predicted
    ``launch_budget_s`` + 0.5 s ahead along its velocity (online with the 0.8 s budget the
    first plan failed for general 7 and 8 on every try: the swarm cruised 6 km out of the
    box; offline the same plans take 0.3-1.5 s)."""
    plots: bool = True
    """Write fig. 14-21."""
    scene_scale: float | None = 1.0
    """Scale k of the scene for a smaller / slower airframe (``gcs.sitl_scene``: positions,
    radii, box, goal, heights k times, clearances kept absolute); None: derived from the
    config's airframe (:func:`gcs.sitl_scene.scaling_for`); 1: the scene unchanged."""
    status: str = "auto"
    """``auto`` (rich on a terminal, else a line), ``rich``, ``line``, ``none``."""

    def __post_init__(self) -> None:
        for name in ("timeout_s", "wait_agents_s", "tick_hz", "stale_s", "query_s",
                     "ack_timeout_s", "end_wait_s", "launch_wait_s", "plan_budget_s",
                     "launch_budget_s", "replan_budget_max_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}={v} must be finite and > 0")
        if self.replan_budget_max_s < self.plan_budget_s:
            raise ValueError(f"replan_budget_max_s={self.replan_budget_max_s} must be >= "
                             f"plan_budget_s={self.plan_budget_s}")


LAUNCH_PUBLISH_S = 0.5
"""Launch plans start where the leader will be this long after the try's budget: the
publication and the leader's switch (the ground station's 10 Hz tick, Zenoh), s."""


def exit_distance_m(position: np.ndarray, velocity: np.ndarray, lo: np.ndarray,
                    hi: np.ndarray) -> float:
    """How far ``position`` (inside [lo, hi]) is from the box's side along ``velocity``, m
    (inf when not moving)."""
    speed = float(np.linalg.norm(velocity))
    if speed <= 1e-9:
        return math.inf
    d = velocity / speed
    with np.errstate(divide="ignore", invalid="ignore"):
        steps = np.where(d > 1e-12, (hi - position) / d,
                         np.where(d < -1e-12, (lo - position) / d, np.inf))
    return float(max(np.min(steps), 0.0))


DEPARTURE_COURSE_DEG = 5.0
"""The leader's course may differ from the launch plan's first leg by at most this to take
it (:meth:`GroundStation._departure_plan`), deg."""
STRAIGHT_DEG_PER_S = 1.0
"""A leader whose course changed less than this per second since the previous launch try
flies straight: the window's room check applies to it (:meth:`GroundStation.launch_plan`)."""
DEPARTURE_SLACK_M = 10.0
"""How far past the launch plan's start the leader may be when the plan is flown, m."""


def free_ahead_m(scene: Scene, position: np.ndarray, velocity: np.ndarray, need_m: float,
                 reach_m: float, step_m: float = 20.0, ground_m: float = 0.0) -> float:
    """How far the straight line from ``position`` along ``velocity`` keeps ``need_m`` from
    every obstacle and ``ground_m`` above the ground and stays in the box, m: the first
    sample (every ``step_m``) that does not, at most ``reach_m`` (the launch window's
    check, :meth:`GroundStation.launch_plan`)."""
    box = exit_distance_m(position, velocity, scene.bounds_min, scene.bounds_max) \
        if bool(np.all(position >= scene.bounds_min) and np.all(position <= scene.bounds_max)) \
        else 0.0
    reach = min(reach_m, box)
    speed = float(np.linalg.norm(velocity))
    if speed <= 1e-9 or not math.isfinite(reach):
        return reach
    s = np.arange(0.0, reach + 1e-9, step_m)
    pts = position[None, :] + s[:, None] * (velocity / speed)[None, :]
    aloft = replace(scene.obstacles, ground_z=None)  # the ground: ground_m instead
    bad = np.flatnonzero((point_clearance(pts, aloft) < need_m) | (pts[:, 2] < ground_m))
    return float(s[bad[0]]) if bad.size else reach


def launch_room_m(mission: MissionConfig, params: PlannerParams) -> float:
    """The clear straight ahead of a launch try's start (:func:`free_ahead_m`, the
    clearance tested at every point of it) the try needs, m: with less, the launch window
    ends and the supervisor's fallback (a loiter circle) takes over while it still can. A
    loiter circle begun there reaches its radius ahead (the supervisor's: 1.25 R_t, or the
    mission's), plus the guidance's bound."""
    r = mission.loiter_radius_m or 1.25 * guidance_turn_radius_m(mission.vehicles.guidance)
    return r + guidance_bound_m(mission.vehicles.guidance)


class BoundedPlanner:
    """The supervisor's planner online (its ``plan_fn``): :func:`gcs.mission_flight.
    default_plan_fn` with the wall clock, each round's ``time_budget_s`` cut to what is left
    of ``budget_s`` since :meth:`reset` (called every tick).

    Offline the planner has sample budgets only and time stands still while it runs;
    online the leader flies on (100 m per second at cruise), and a plan made from a state
    older than the lead-in's latency allowance starts behind the leader. The cost: online
    plans depend on the machine's speed (a loaded machine finds fewer, and falls back more
    often); the sample budgets still apply. An ask that models a longer latency than
    ``latency_s`` (a replan with room, :class:`gcs.supervisor.Supervisor`'s ``on_ask``) gets the
    difference on top (:meth:`allow`)."""

    def __init__(self, budget_s: float, perf: Callable[[], float],
                 latency_s: float = LEAD_IN_LATENCY_S) -> None:
        self.budget_s = budget_s
        self.latency_s = latency_s
        self.perf = perf
        self.started = math.inf
        self.deadline = math.inf
        self.calls = 0
        """Planning rounds run."""
        self.cut = 0
        """Rounds that had less than their own time budget left."""

    def reset(self) -> None:
        self.started = self.perf()
        self.deadline = self.started + self.budget_s

    def allow(self, latency_s: float) -> None:
        """The next ask models ``latency_s``: its deadline is ``budget_s`` + (latency_s -
        ``latency_s`` of the plans) after :meth:`reset`, never earlier than ``budget_s``."""
        extra = max(latency_s - self.latency_s, 0.0)
        self.deadline = max(self.deadline, self.started + self.budget_s + extra)

    def __call__(self, scene: Scene, position: np.ndarray, velocity: np.ndarray,
                 params: PlannerParams, rng: np.random.Generator, clock: Any,
                 algorithm: str) -> PlanResult:
        left = max(self.deadline - self.perf(), 0.02)
        self.calls += 1
        if left < params.time_budget_s:
            self.cut += 1
            params = replace(params, time_budget_s=left)
        return default_plan_fn(scene, position, velocity, params, rng, self.perf, algorithm)


def _plan_record(msg: wire.Plan, t: float) -> PlanRecord:
    """A plan found on the bus as the supervisor's record (asked for and active at t)."""
    return PlanRecord(msg.plan_id, t, t, msg.reason or "resumed", msg.path_array(),
                      np.array(msg.safety_radii_m, dtype=np.float64),
                      float(msg.planning_time_s or 0.0), msg.algorithm, msg.status)


def query_mission(bus: SwarmBus, timeout_s: float) -> BusMission:
    """Ask every answerer for the current plan, formation and obstacles and wait for the
    queries to finish (all answered, or ``timeout_s``): what is in force on the bus."""
    keys = bus.keys
    items = ((keys.plan, wire.Plan), (keys.formation, wire.Formation),
             (keys.obstacles, wire.Obstacles))
    pending = [(key, kind, bus.session.get(key, target=zenoh.QueryTarget.ALL,
                                           consolidation=zenoh.ConsolidationMode.NONE,
                                           timeout=timeout_s))
               for key, kind in items]
    for key, kind, replies in pending:
        for reply in replies:
            sample = reply.ok
            if sample is not None:
                bus.ingest(key, sample.payload.to_bytes(), kind)
    inbox = bus.inbox
    return BusMission(plan=inbox.latest(keys.plan), formation=inbox.latest(keys.formation),
                      obstacles=inbox.latest(keys.obstacles))


class GroundStation:
    """One run of the ground station on an open bus (module docstring)."""

    def __init__(self, config: AgentMission, opts: RunOptions, bus: SwarmBus, *,
                 mission: MissionConfig, scene: Scene, rx: deque[tuple[float, Any]],
                 clock: Callable[[], float] = time.time,
                 perf: Callable[[], float] = time.perf_counter,
                 view: StatusView | None = None, log: logging.Logger = LOG) -> None:
        self.cfg = config
        self.opt = opts
        self.bus = bus
        self.mission = mission
        self.scene0 = scene
        self.rx = rx
        self.clock = clock
        self.perf = perf
        self.view = view
        self.log = log
        self.ids = [config.leader.id] + [v.id for v in config.followers]
        self.tel = Telemetry(self.ids)
        self.slots = np.array(config.slots, dtype=np.float64)
        self.t0: float | None = None
        self.sup: Supervisor | None = None
        self.scenes: list[tuple[float, Scene]] = []
        self.published: dict[int, wire.Plan] = {}
        self.records: dict[int, PlanRecord] = {}
        self.activated: dict[int, float] = {}
        self.obstacles_version = 0
        self.formation_held: int | None = None
        self.event_seq = 0
        self.vehicle_events: list[dict[str, Any]] = []
        self.gcs_events: list[dict[str, Any]] = []
        self.notes: list[str] = []
        self.resumed_from: int | None = None
        self.reached_t: float | None = None
        self.end: dict[str, Any] = {}
        self.present: frozenset[int] = frozenset()
        self._spacing: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._started = False
        self.planner = BoundedPlanner(opts.plan_budget_s, perf, mission.planning_latency_s)

    # ------------------------------------------------------------------ helpers

    def now_t(self) -> float:
        """Mission time, s (0 before the start)."""
        return 0.0 if self.t0 is None else self.clock() - self.t0

    def drain(self) -> None:
        """Hand the queued samples and events to the telemetry (the loop's thread)."""
        while self.rx:
            rx_s, msg = self.rx.popleft()
            if isinstance(msg, wire.VehicleState):
                self.tel.add_state(msg, rx_s)
            elif isinstance(msg, wire.LeaderReference):
                self.tel.add_rho(msg)
                pid = msg.plan_id
                if (msg.vehicle_id == self.tel.leader_id and msg.source == "leader"
                        and pid not in self.activated and self.t0 is not None):
                    self.activated[pid] = max(msg.time_s - self.t0, 0.0)
        for ev in self.bus.inbox.take_events():
            if ev.source == "gcs":
                continue  # our own, recorded when sent
            row = {"t": None if self.t0 is None else ev.time_s - self.t0,
                   "time_s": ev.time_s, "source": ev.source, "kind": ev.kind,
                   "severity": ev.severity, "text": ev.text, "vehicle_id": ev.vehicle_id}
            self.vehicle_events.append(row)
            if ev.kind in DEGRADED_KINDS:
                self.log.warning("%s: %s: %s", ev.source, ev.kind, ev.text)
        present = vehicle_ids(self.bus.present())
        if self.t0 is not None:
            for vid in sorted(self.present - present):
                self.event("vehicle_lost", f"vehicle {vid}'s agent left the bus "
                           "(liveliness token gone)", "warning", vehicle_id=vid)
            for vid in sorted(present - self.present):
                if vid in self.ids:
                    self.event("vehicle_back", f"vehicle {vid}'s agent is on the bus again",
                               vehicle_id=vid)
        self.present = present

    def event(self, kind: str, text: str, severity: str = "info", *,
              vehicle_id: int | None = None) -> None:
        """Publish and record one of the ground station's events."""
        now = self.clock()
        row = {"t": self.now_t(), "time_s": now, "source": "gcs", "kind": kind,
               "severity": severity, "text": text, "vehicle_id": vehicle_id}
        self.gcs_events.append(row)
        getattr(self.log, "warning" if severity in ("warning", "error") else "info")(
            "gcs: %s: %s", kind, text)
        try:
            self.bus.publish_event(wire.build(
                wire.Event, source="gcs", time_s=now, seq=self.event_seq, kind=kind,
                severity=severity, text=text[:500], vehicle_id=vehicle_id))
            self.event_seq += 1
        except (wire.WireError, BusError) as exc:
            self.log.debug("event not published: %s", exc)

    def observation(self) -> Observation:
        """What the supervisor sees now (module docstring, step 5); before it started,
        the leader's latest state however old (its first call needs the leader)."""
        self.drain()
        now = self.clock()
        pos = np.full((len(self.ids), 3), np.nan)
        for i, vid in enumerate(self.ids):
            st, rx = self.tel.latest(vid), self.tel.last_rx(vid)
            fresh = rx is not None and now - rx <= self.opt.stale_s
            if st is not None and (fresh or (i == 0 and self.sup is not None
                                             and not self._started)):
                pos[i] = st.position_enu_m
        lead = self.tel.latest(self.ids[0])
        if lead is None:
            raise GcsError("no state from the leader")
        rho = self.tel.leader_rho
        return Observation(t=self.now_t(), positions=pos,
                           leader_velocity=np.array(lead.velocity_enu_m_s),
                           leader_plan_id=None if rho is None else rho.plan_id,
                           spacing_m=None if rho is None else rho.spacing_m)

    def publish_obstacles(self, scene: Scene) -> None:
        msg = obstacles_message(scene, version=self.obstacles_version, time_s=self.now_t())
        self.bus.publish_obstacles(msg)
        self.obstacles_version += 1

    def publish_plan(self, p: PlanRecord, *, again: bool = False) -> None:
        """The formation for the plan (its version above any held), then the plan."""
        msg = rec.plan_message(p)
        held = self.bus.inbox.latest(self.bus.keys.formation)
        top = max(v for v in (self.formation_held, None if held is None else held.version,
                              -1) if v is not None)
        if not again:
            version = formation_version(p.plan_id, top if top >= 0 else None)
            self.bus.publish_formation(formation_message(self.cfg, msg, version=version,
                                                         time_s=self.now_t()))
            self.formation_held = version
        self.bus.publish_plan(msg)
        self.published[p.plan_id] = msg
        self.records[p.plan_id] = p
        self.event("plan_republished" if again else "plan_published",
                   f"plan {p.plan_id} ({p.reason}, {p.algorithm}): {len(p.path)} points, "
                   f"{float(np.linalg.norm(np.diff(p.path, axis=0), axis=1).sum()):.0f} m")

    # ------------------------------------------------------------------ phases

    def wait_agents(self, should_stop: Callable[[], bool]) -> bool:
        """Every vehicle's token, then the leader's state, within ``wait_agents_s``; False
        when stopped meanwhile. Raises :class:`GcsError` naming who is missing."""
        deadline = time.monotonic() + self.opt.wait_agents_s
        want = set(self.ids)
        while True:
            self.drain()
            missing = sorted(want - self.present)
            other = "gcs" in self.bus.present()  # not announced yet: someone else's
            if not missing and not other:
                break
            if should_stop():
                return False
            if time.monotonic() >= deadline:
                if not missing:
                    raise GcsError("another ground station is on the bus (its liveliness "
                                   f"token alive/gcs stayed for {self.opt.wait_agents_s:g} s)")
                roles = {v.id: v.role for v in self.cfg.vehicles}
                names = ", ".join(f"id {i} ({roles[i]})" for i in missing)
                here = ", ".join(str(i) for i in sorted(self.present & want)) or "none"
                raise GcsError(f"missing vehicle(s) {names}: no agent's liveliness token "
                               f"within {self.opt.wait_agents_s:g} s (present: {here})")
            time.sleep(0.05)
        lead = self.ids[0]
        while self.tel.latest(lead) is None:
            if should_stop():
                return False
            if time.monotonic() >= deadline:
                raise GcsError(f"no state from the leader (id {lead}) within "
                               f"{self.opt.wait_agents_s:g} s (its agent is on the bus)")
            time.sleep(0.02)
            self.drain()
        return True

    def launch_plan(self, scene: Scene, should_stop: Callable[[], bool]) -> PlanResult | None:
        """The first plan from the leader's reported state, retried within
        ``launch_wait_s`` until one can be made (module docstring, step 4).

        The leader flies on while it is made (unlike the offline first plan, made before
        take-off): each try plans (:func:`gcs.mission_flight.plan_with_retries`, its own
        seeded stream ``[seed, 4]``) from the leader's state predicted ``launch_budget_s``
        + :data:`LAUNCH_PUBLISH_S` ahead along its velocity, within ``launch_budget_s`` of
        wall time, no latency part in the lead-in. None when the window passed, when the
        leader flies straight (:data:`STRAIGHT_DEG_PER_S` since the previous try) and the
        predicted state leaves less than :func:`launch_room_m` clear ahead (the
        supervisor's fallback needs that room), or when the run was stopped."""
        departure = self._departure_plan(scene)
        if departure is not None:
            return departure
        planner = BoundedPlanner(self.opt.launch_budget_s, self.perf)
        try:
            return self._launch_tries(scene, should_stop, planner)
        finally:
            self.planner.calls += planner.calls
            self.planner.cut += planner.cut

    def _departure_plan(self, scene: Scene) -> PlanResult | None:
        """The first plan from the mission's launch state (the leader's table-1 state,
        whose departure the scene keeps clear: the offline first plan, sample budgets only,
        ``INITIAL_BUDGET``), taken when the leader, after it was made, has not reached the
        plan's start yet and approaches it along the first leg: within the guidance's bound
        of the leg's line, its course within :data:`DEPARTURE_COURSE_DEG`, at most
        :data:`DEPARTURE_SLACK_M` past the start when the plan is flown
        (:data:`LAUNCH_PUBLISH_S` later). The whole lead-in is then ahead of it; the
        guidance joins the leg where the leader is (progress by projection).

        Why: first plans from further along the departure are much harder or impossible
        (the turn room the scene keeps is behind the leader: general 7 and 8 and complex 8
        found none from 400 m on, even with 4x the samples; from the launch state they
        plan in 0.2-2 s), and a swarm handed over in flight is a few hundred metres on by
        the time the agents and the ground station run; ``swarm-gcs demo`` hands it over
        on its approach instead (``gcs.demo.HANDOVER_APPROACH_S``). None when the leader is
        elsewhere (a SITL after its take-off, a ground-station restart, past the start)."""
        params = self.mission.planner or mission_planner_params(self.mission.vehicles)
        x0 = np.asarray(self.mission.vehicles.initial[0], dtype=np.float64)
        p0 = x0[:3]
        if not (np.all(p0 >= scene.bounds_min) and np.all(p0 <= scene.bounds_max)):
            return None
        self.drain()
        lead = self.tel.latest(self.ids[0])
        assert lead is not None
        v0 = dynamics.velocity(x0[None, :])[0]
        if not self._approaching(lead, p0, v0, 0.0):
            return None  # not worth planning: elsewhere, or already past the start
        notes: list[str] = []
        t0 = self.perf()
        res, _ = plan_with_retries(scene, p0, v0, self.mission, params,
                                   np.random.default_rng([self.opt.seed, 4]), None, None,
                                   t=0.0, reason="initial", notes=notes)
        spent = self.perf() - t0
        if res is None:
            self.notes.append("launch: no plan from the launch state (" + "; ".join(notes)
                              + ")")
            return None
        self.drain()
        lead = self.tel.latest(self.ids[0])
        assert lead is not None
        leg = res.path[1] - res.path[0]
        if not self._approaching(lead, p0, leg, LAUNCH_PUBLISH_S):
            self.notes.append(f"launch: the launch state's plan ({spent:.2f} s) not taken: "
                              "the leader is past its start or off its first leg")
            return None
        along = float((np.array(lead.position_enu_m) - p0) @ (leg / np.linalg.norm(leg)))
        self.notes.append(f"launch: the plan from the launch state ({spent:.2f} s), the "
                          f"leader {-along:.0f} m before its start")
        return replace(res, time_s=spent)

    def _approaching(self, lead: wire.VehicleState, p0: np.ndarray, direction: np.ndarray,
                     ahead_s: float) -> bool:
        """Whether the leader flies towards ``p0`` on the line through it along ``direction``
        (within the guidance's bound and :data:`DEPARTURE_COURSE_DEG`) and is not more than
        :data:`DEPARTURE_SLACK_M` past it ``ahead_s`` from now."""
        d = direction / float(np.linalg.norm(direction))
        pos, vel = np.array(lead.position_enu_m), np.array(lead.velocity_enu_m_s)
        speed = float(np.linalg.norm(vel))
        along = float((pos - p0) @ d)
        off = float(np.linalg.norm(pos - p0 - along * d))
        course = math.degrees(math.acos(float(np.clip(vel @ d / max(speed, 1e-9), -1, 1))))
        bound = guidance_bound_m(self.mission.vehicles.guidance)
        return off <= bound and course <= DEPARTURE_COURSE_DEG and \
            along + speed * ahead_s <= DEPARTURE_SLACK_M

    def _launch_tries(self, scene: Scene, should_stop: Callable[[], bool],
                      planner: BoundedPlanner) -> PlanResult | None:
        params = self.mission.planner or mission_planner_params(self.mission.vehicles)
        rng = np.random.default_rng([self.opt.seed, 4])
        deadline = time.monotonic() + self.opt.launch_wait_s
        period = 1.0 / self.opt.tick_hz
        ahead_s = self.opt.launch_budget_s + LAUNCH_PUBLISH_S
        room_m = launch_room_m(self.mission, params)
        # the leader's clearance (r_safe + the track margin) from obstacles and ground
        need_m = params.required_clearance_m
        prev: tuple[float, float] | None = None  # (monotonic time, course) at the last try
        tries = 0
        while not should_stop():
            self.drain()
            lead = self.tel.latest(self.ids[0])
            assert lead is not None
            vel = np.array(lead.velocity_enu_m_s)
            pos = np.array(lead.position_enu_m) + vel * ahead_s
            notes: list[str] = []
            res = None
            inside = bool(np.all(pos >= scene.bounds_min) and np.all(pos <= scene.bounds_max))
            # where the try's plan would start (the leader flies there meanwhile, whatever
            # happens): if the straight beyond it is too short for the supervisor's fallback,
            # this try's failure would leave none
            # only for a leader flying straight (cruise): a loitering one (a SITL after its
            # take-off) does not fly its velocity's line, and loses nothing by waiting
            now_s = time.monotonic()
            chi = math.atan2(float(vel[1]), float(vel[0]))
            straight = prev is not None and abs(math.remainder(chi - prev[1], math.tau)) <= \
                math.radians(STRAIGHT_DEG_PER_S) * (now_s - prev[0]) + math.radians(1.0)
            prev = (now_s, chi)
            free = free_ahead_m(scene, pos, vel, need_m, room_m + 20.0, ground_m=need_m)
            if inside and straight and free < room_m:
                self.notes.append(f"launch: no first plan in {tries} tries; the straight "
                                  f"ahead is clear for {free:.0f} m only: the room the "
                                  f"supervisor's fallback needs ({room_m:.0f} m) is kept")
                self.event("launch_handover", f"no first plan in {tries} tries, {free:.0f} m "
                           "clear ahead: the supervisor's fallback takes over", "warning")
                return None
            if inside:
                planner.reset()
                # "initial": the offline first plan's INITIAL_BUDGET times the sample budget
                # (the online track margin makes first plans harder: general 7 and 8 ran
                # out of samples in all three rounds of every try with the replan's)
                res, spent = plan_with_retries(scene, pos, vel, self.mission, params, rng,
                                               self.perf, planner, t=0.0, reason="initial",
                                               notes=notes, latency_s=0.0)
                if res is not None:
                    if tries:
                        self.notes.append(f"launch: a first plan after {tries} tries "
                                          "(the leader's state did not allow one before)")
                    return replace(res, time_s=spent)
            tries += 1
            if tries == 1:
                why = "; ".join(notes) or "the leader is outside the scene's box"
                self.event("launch_wait", f"no first plan from the leader's state ({why}): "
                           f"retrying for up to {self.opt.launch_wait_s:g} s", "warning")
            if time.monotonic() >= deadline:
                self.notes.append(f"launch: no first plan within {self.opt.launch_wait_s:g} s "
                                  f"({tries} tries); the supervisor's start decides")
                return None
            self.show("waiting")
            time.sleep(period)
        return None

    def begin(self, found: BusMission,
              should_stop: Callable[[], bool] = lambda: False) -> Decision:
        """Start the mission, or pick up the one in flight (``found``)."""
        scene = self.scene0
        if found.obstacles is not None:
            scene = scene_with_obstacles(scene, found.obstacles)
        initial = None
        if found.plan is None or found.plan.algorithm == "fallback":
            initial = self.launch_plan(scene, should_stop)
        self.t0 = self.clock()
        scene = self.scene0
        if found.obstacles is not None:
            scene = scene_with_obstacles(scene, found.obstacles)
            self.scene0 = scene
        self.obstacles_version = found.next_obstacles_version()
        self.formation_held = found.formation_version
        self.scenes = [(0.0, scene)]
        self.sup = Supervisor(scene, self.mission, seed=self.opt.seed, clock=self.perf,
                              plan_fn=self.planner, initial=initial,
                              first_plan_id=found.next_plan_id,
                              ack_timeout_s=self.opt.ack_timeout_s,
                              latency_max_s=(self.mission.planning_latency_s
                                             + self.opt.replan_budget_max_s
                                             - self.opt.plan_budget_s),
                              on_ask=self.planner.allow)
        obs = self.observation()
        self.planner.reset()
        if found.plan is not None and found.plan.algorithm == "fallback":
            # a manoeuvre (a fallback, or the end circle a ground station left the swarm
            # on), not a path to the target: plan from the leader's state, above its id
            plan = _plan_record(found.plan, 0.0)
            self.resumed_from = plan.plan_id
            self.published[plan.plan_id] = found.plan
            self.records[plan.plan_id] = plan
            if found.obstacles is None:
                self.publish_obstacles(scene)
            self.event("mission_resumed", f"plan {plan.plan_id} on the bus is a manoeuvre "
                       f"({plan.reason}), not a path to the target: planning from the "
                       f"leader's state, plan ids from {found.next_plan_id}")
            d = self.sup.start(obs)
            self._started = True
            self.apply(d)
            return d
        if found.plan is not None:
            plan = _plan_record(found.plan, 0.0)
            self.resumed_from = plan.plan_id
            self.published[plan.plan_id] = found.plan
            self.records[plan.plan_id] = plan
            if found.obstacles is None:
                self.publish_obstacles(scene)
            d = self.sup.resume(obs, plan)
            self._started = True
            self.event("mission_resumed", f"picked up plan {plan.plan_id} from the bus; "
                       f"plan ids continue from {self.sup.next_plan_id}")
            return d
        self.publish_obstacles(scene)
        d = self.sup.start(obs)
        self._started = True
        self.event("mission_start", f"{self.opt.env} seed {self.opt.seed}, "
                   f"{len(self.ids)} vehicles")
        self.apply(d)
        return d

    def apply(self, d: Decision) -> None:
        """Publish what a decision says."""
        if d.obstacle_events:
            t = self.now_t()
            self.scenes.append((t, d.scene))
            self.publish_obstacles(d.scene)
            moved = ", ".join(str(e.index) for e in d.obstacle_events)
            self.event("obstacles_changed", f"sphere(s) {moved} re-placed")
        for plan, again in ((d.plan, False), (d.republish, True)):
            if plan is None:
                continue
            try:
                self.publish_plan(plan, again=again)
            except (BusError, wire.WireError) as exc:
                self.notes.append(f"t={self.now_t():.2f} s: plan {plan.plan_id} not "
                                  f"published: {exc}")
                self.event("plan_not_published", f"plan {plan.plan_id}: {exc}", "error")
        for note in d.notes:
            self.log.info("supervisor: %s", note)
        if d.radii is not None:
            self.notes.append(f"t={self.now_t():.2f} s: safety radii of the current plan "
                              "refreshed by the supervisor; the leader keeps the R of the "
                              "plan it was sent (a refresh needs a new plan id)")

    def tick(self) -> str | None:
        """One environment step; the end reason when the mission ends."""
        assert self.sup is not None
        self.drain()
        self.planner.reset()
        d = self.sup.step(self.observation())
        self.apply(d)
        if d.reached:
            self.reached_t = self.now_t()
            return "reached"
        if self.now_t() >= self.opt.timeout_s:
            return "timeout"
        return None

    def status(self, phase: str) -> Status:
        self.drain()
        now = self.clock()
        sup = self.sup
        rho = self.tel.leader_rho
        recent = [f"{e['t'] or 0.0:6.1f} s {e['source']}: {e['kind']} {e['text']}"
                  for e in sorted(self.vehicle_events[-6:] + self.gcs_events[-6:],
                                  key=lambda e: e["time_s"])][-6:]
        return snapshot(
            t=self.now_t(), now_s=now, ids=self.ids,
            states=[self.tel.latest(v) for v in self.ids],
            rx_s=[self.tel.last_rx(v) for v in self.ids], stale_s=self.opt.stale_s, rho=rho,
            slots=self.slots, scene=self.scene0 if sup is None else sup.scene,
            plan_id=None if rho is None else rho.plan_id,
            pending_plan_id=None if sup is None or sup.pending is None else sup.pending.plan_id,
            replans=max(len(self.published) - 1, 0),
            obstacle_changes=0 if sup is None else len(sup.events), events=recent, phase=phase)

    def show(self, phase: str, *, force: bool = False) -> None:
        if self.view is not None:
            self.view.update(self.status(phase), force=force)

    def finish(self, reason: str) -> None:
        """Leave the swarm on the end plan (:func:`gcs.mission_config.end_plan`) and wait
        up to ``end_wait_s`` for the leader to report it."""
        assert self.sup is not None
        self.drain()
        lead = self.tel.latest(self.ids[0])
        assert lead is not None
        scene = self.sup.scene
        e = end_plan(scene, np.array(lead.position_enu_m), np.array(lead.velocity_enu_m_s),
                     self.mission)
        t = self.now_t()
        pid = max(self.sup.next_plan_id, max(self.published, default=0) + 1)
        p = PlanRecord(pid, t, math.nan, "end loiter", e.path, e.safety_radii, 0.0,
                       "fallback", "ok")
        self.end = {"reason": reason, "t": t, "plan_id": pid, "clearance_m": e.clearance_m,
                    "inside_box": e.inside_box, "side": "left" if e.side > 0 else "right",
                    "taken": False, "taken_after_s": None}
        try:
            self.publish_plan(p)
        except (BusError, wire.WireError) as exc:
            self.notes.append(f"t={t:.2f} s: end plan not published: {exc}")
            self.event("mission_end", f"{reason}; the end plan could not be published: {exc}",
                       "error")
            return
        deadline = time.monotonic() + self.opt.end_wait_s
        while time.monotonic() < deadline:
            self.drain()
            rho = self.tel.leader_rho
            if rho is not None and rho.plan_id >= pid:
                self.end["taken"] = True
                self.end["taken_after_s"] = self.now_t() - t
                break
            time.sleep(0.02)
        self.event("mission_end", f"{reason}; the swarm is left on plan {pid}, a level "
                   f"loiter circle ({e.clearance_m:.0f} m clear"
                   f"{'' if e.inside_box else ', partly outside the box'}), "
                   + ("taken by the leader" if self.end["taken"] else
                      f"not reported by the leader within {self.opt.end_wait_s:g} s"),
                   "info" if self.end["taken"] else "warning")

    # ------------------------------------------------------------------ record

    def spacing_level(self, plan_id: int, s: float) -> float:
        if plan_id not in self._spacing:
            self._spacing[plan_id] = spacing_steps(self.cfg, self.published[plan_id])
        starts, levels = self._spacing[plan_id]
        return float(levels[int(np.searchsorted(starts, s, side="right"))])

    def plans_flown(self) -> list[PlanRecord]:
        """Every plan published (and the one picked up), ``active_t`` when the leader first
        reported it (NaN: never)."""
        return [replace(p, active_t=self.activated.get(pid, math.nan))
                for pid, p in sorted(self.records.items())]

    def write_record(self) -> dict[str, Any]:
        """The mission record into ``opts.out`` (README "swarm-gcs run")."""
        assert self.sup is not None and self.t0 is not None
        self.drain()
        out = self.opt.out
        out.mkdir(parents=True, exist_ok=True)
        plans = self.plans_flown()
        log = mission_log(self.tel, t0=self.t0, mode=self.cfg.law_mode, slots=self.slots,
                          scenes=self.scenes, plans=plans, events=self.sup.events,
                          notes=[*self.sup.notes, *self.notes],
                          radii_refreshes=self.sup.radii_refreshes, reached_t=self.reached_t,
                          spacing_level=self.spacing_level)
        if log.flight.t.size:
            report = mission_report(log, self.mission, env=self.opt.env, seed=self.opt.seed)
            report.update(spacing_error_stats(log, self.mission.join_up_s))
        else:
            report = {"success": False, "failures": ["no leader state received during the "
                                                     "mission"], "env": self.opt.env,
                      "seed": self.opt.seed, "mode": self.cfg.law_mode,
                      "reached_target": False, "notes": list(log.notes)}
        if self.end.get("reason") == "signal" and "failures" in report:
            report["failures"] = [*report["failures"], "stopped by the operator"]
            report["success"] = False
        report.update({
            "source": "swarm-gcs run",
            "swarm": self.cfg.swarm,
            "vehicle_ids": self.ids,
            "resumed_from_plan_id": self.resumed_from,
            "state_latency_ms": self.tel.state_latency_ms(),
            "setpoint_rate_min_hz": self.tel.setpoint_rate_min_hz(),
            "link": self.tel.link_stats(),
            "bus_rejected": {k: self.bus.inbox.stats(k).rejected for k in self.bus.inbox.keys()
                             if self.bus.inbox.stats(k).rejected},
            "bus_dropped": {k: {"older": st.older, "duplicate": st.duplicate,
                                "replayed": st.replayed, "future": st.future}
                            for k, st in self.bus.inbox.all_stats().items()
                            if st.older or st.duplicate or st.replayed or st.future},
            "degraded_events": [e for e in self.vehicle_events if e["kind"] in DEGRADED_KINDS],
            "vehicle_events": self.vehicle_events,
            "gcs_events": self.gcs_events,
            "planner": {"budget_per_tick_s": self.opt.plan_budget_s,
                        "rounds": self.planner.calls, "rounds_cut": self.planner.cut},
            "end": self.end,
        })
        plot_files: list[Path] = []
        if self.opt.plots and log.flight.t.size > 1:
            from gcs.mission_plots import plot_mission

            try:
                plot_files = plot_mission(log, self.mission, out)
            except Exception as exc:  # the record matters more than a figure
                self.log.error("plots failed: %s", exc)
                report["notes"] = [*report.get("notes", []), f"plots failed: {exc!r}"]
        report["files"] = [*rec.FILES, *rec.ONLINE_FILES, *(p.name for p in plot_files)]
        f = log.flight
        rec.write_record(out, report=report, scene=log.scene0, events=log.events,
                         plans=plans, trajectory=rec.Trajectory(f.t, f.x, f.vc,
                                                                f.spacing_error))
        rec.write_states(out / "states.csv", self.tel.state_rows(self.t0))
        rec.write_jsonl(out / "events.jsonl",
                        sorted(self.vehicle_events + self.gcs_events, key=lambda e: e["time_s"]))
        return report


# ---------------------------------------------------------------------------- the run


def _receiver(rx: deque[tuple[float, Any]], clock: Callable[[], float]
              ) -> Callable[[str, Any], None]:
    """The bus's notify hook (Zenoh's thread): queue states and rhos with their receive
    time; never blocks (a deque's append is atomic)."""
    def notify(_key: str, msg: Any) -> None:
        if isinstance(msg, wire.VehicleState | wire.LeaderReference):
            rx.append((clock(), msg))
    return notify


def run_gcs(config: AgentMission, opts: RunOptions, *, bus_config: BusConfig,
            should_stop: Callable[[], bool], clock: Callable[[], float] = time.time,
            stream: IO[str] | None = None, log: logging.Logger = LOG) -> int:
    """The whole run (module docstring); returns the exit code."""
    err = stream or sys.stderr
    try:
        mission = derive_mission(config, algorithm=opts.algorithm, dynamic=opts.dynamic,
                                 block_every_s=opts.block_every_s, time_limit_s=opts.timeout_s)
        scene = mission_scene(opts.env, opts.seed, mission)
        if opts.scene_scale != 1.0:
            from gcs.sitl_scene import scale_scene, scaling_for

            scaling = scaling_for(config, opts.scene_scale)
            scene, dropped = scale_scene(scene, scaling)
            if not scaling.identity:
                print(f"swarm-gcs run: scene scaled by k = {scaling.k:.3f} (dz "
                      f"{scaling.dz_m:.1f} m, clearance {scaling.clearance_m:.1f} m; "
                      f"{dropped} obstacle(s) dropped)", file=err)
    except (MissionConfigError, ValueError) as exc:
        print(f"swarm-gcs run: {exc}", file=err)
        return EXIT_BAD_INPUT
    from gcs.formation_run import warm_up_planner

    warm_up_planner()
    rx: deque[tuple[float, Any]] = deque()
    try:
        bus = SwarmBus.open(bus_config, config.swarm, notify=_receiver(rx, clock), log=log)
    except BusError as exc:
        print(f"swarm-gcs run: {exc}", file=err)
        return EXIT_FAILED
    view = StatusView(opts.status, stream=err)
    with bus:
        bus.listen_all_vehicles()
        bus.listen_events()
        bus.listen_mission(query_timeout_s=opts.query_s)
        bus.watch_presence()
        gs = GroundStation(config, opts, bus, mission=mission, scene=scene, rx=rx,
                           clock=clock, view=view, log=log)
        try:
            print(f"swarm-gcs run: swarm {config.swarm!r}, {opts.env} seed {opts.seed}: "
                  f"waiting for {len(gs.ids)} agents (up to {opts.wait_agents_s:g} s)",
                  file=err, flush=True)
            if not gs.wait_agents(should_stop):
                print("swarm-gcs run: stopped before the mission started", file=err)
                return EXIT_OK
            bus.announce("gcs")
            found = query_mission(bus, opts.query_s)
        except GcsError as exc:
            print(f"swarm-gcs run: {exc}", file=err)
            return EXIT_FAILED
        with view:
            try:
                gs.begin(found, should_stop)
            except (GcsError, BusError, wire.WireError, ValueError) as exc:
                print(f"swarm-gcs run: the mission could not start: {exc}", file=err)
                return EXIT_FAILED
            reason = "signal"
            period = 1.0 / opts.tick_hz
            nxt = time.monotonic()
            while not should_stop():
                try:
                    end = gs.tick()
                except Exception as exc:  # leave the swarm safe and write the record
                    log.exception("ground station loop failed")
                    gs.notes.append(f"t={gs.now_t():.2f} s: loop failed: {exc!r}")
                    end = "error"
                gs.show("flying")
                if end is not None:
                    reason = end
                    break
                nxt += period
                late = nxt - time.monotonic()
                if late > 0:
                    time.sleep(late)
                else:
                    nxt = time.monotonic()
            gs.finish(reason)
            gs.show("ending", force=True)
        report = gs.write_record()
    c = report.get("min_obstacle_clearance_m") or {}
    print(f"swarm-gcs run: {reason}: success {report['success']}, flight "
          f"{report.get('flight_time_s', float('nan')):.1f} s, plans {len(gs.published)}, "
          f"obstacle changes {report.get('obstacle_changes', 0)}, clearance leader "
          f"{c.get('leader', float('nan')):.1f} m / followers "
          f"{c.get('followers', float('nan')):.1f} m, min separation "
          f"{report.get('min_separation_m') or float('nan'):.1f} m, state latency median "
          f"{report['state_latency_ms']['median'] or float('nan'):.1f} ms"
          + "".join(f"\n    {why}" for why in report.get("failures", [])), file=err)
    print(f"wrote {opts.out / 'report.json'} and the record beside it", file=err, flush=True)
    if reason == "signal":
        return EXIT_OK
    return EXIT_OK if report["success"] else EXIT_FAILED


# ---------------------------------------------------------------------------- CLI


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """SIGINT / SIGTERM set the returned event for the duration (handlers restored after)."""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def command(args: argparse.Namespace) -> int:
    from agent.config import ZENOH_ENDPOINT, ConfigError, load_config

    def bad(message: str) -> int:
        print(f"swarm-gcs run: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT

    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        return bad(f"{args.config}: {exc}")
    for ep in (args.zenoh_connect or []) + (args.zenoh_listen or []):
        if not ZENOH_ENDPOINT.match(ep):
            return bad(f"{ep!r} is not a Zenoh endpoint (e.g. tcp/127.0.0.1:7447)")
    if args.block_every is not None and args.static:
        return bad("--block-every needs the dynamic scene (drop --static)")
    try:
        bus_config = BusConfig.from_section(cfg.bus, listen=args.zenoh_listen,
                                            connect=args.zenoh_connect,
                                            zenoh_file=args.zenoh_config)
        opts = RunOptions(out=Path(args.out), env=args.env, seed=args.seed,
                          algorithm=args.algorithm, dynamic=not args.static,
                          block_every_s=args.block_every, timeout_s=args.timeout,
                          wait_agents_s=args.wait_agents, plots=not args.no_plots,
                          status=args.status,
                          scene_scale=None if args.scene_scale == "auto"
                          else float(args.scene_scale))
    except (BusError, ValueError) as exc:
        return bad(str(exc))
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    with stop_on_signals() as stop:
        return run_gcs(cfg, opts, bus_config=bus_config, should_stop=stop.is_set)


def _scene_scale(text: str) -> str:
    if text == "auto":
        return text
    try:
        k = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0 or auto, got {text!r}") \
            from None
    if not (math.isfinite(k) and k > 0):
        raise argparse.ArgumentTypeError(f"expected a number > 0 or auto, got {text!r}")
    return text


def register(sub: Any) -> None:
    """``swarm-gcs run`` (README "swarm-gcs run")."""
    from agent.cliargs import non_negative_int
    from gcs.formation_run import positive_seconds
    from gcs.plan_cli import ALGORITHMS, ENVS

    p = sub.add_parser("run", help="the ground station: plan, publish and supervise the "
                                   "mission over the swarm bus, write the record")
    p.add_argument("--config", required=True, metavar="FILE", help="the agents' mission config")
    p.add_argument("--env", choices=ENVS, default="complex", help="scene (default complex)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="scene seed")
    p.add_argument("--algorithm", choices=ALGORITHMS, default="improved")
    p.add_argument("--static", action="store_true", help="no obstacle changes in flight")
    p.add_argument("--block-every", type=positive_seconds, default=None, metavar="S",
                   help="stress: every S s a sphere is put onto the path, forcing a replan")
    p.add_argument("--zenoh-connect", action="append", metavar="EP",
                   help="Zenoh endpoint to connect to (repeatable; replaces the config's)")
    p.add_argument("--zenoh-listen", action="append", metavar="EP",
                   help="Zenoh endpoint to listen on (repeatable; replaces the config's)")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="Zenoh JSON5 config (TLS credentials: swarm-gcs keys); replaces [bus]")
    p.add_argument("--out", default="out/run", metavar="DIR", help="record folder")
    p.add_argument("--timeout", type=positive_seconds, default=150.0, metavar="S",
                   help="mission time limit, s (default 150)")
    p.add_argument("--wait-agents", type=positive_seconds, default=30.0, metavar="S",
                   help="wait this long for every agent and the leader's state (default 30)")
    p.add_argument("--status", choices=("auto", "rich", "line", "none"), default="auto",
                   help="live status: rich on a terminal, else a line every 5 s")
    p.add_argument("--no-plots", action="store_true", help="skip fig. 14-21")
    p.add_argument("--scene-scale", type=_scene_scale, default="1", metavar="K|auto",
                   help="scale the scene for a smaller airframe (auto: from the config's "
                        "airframe; README swarm-gcs demo: SITL)")
    p.add_argument("--log-level", default="warning",
                   choices=("debug", "info", "warning", "error"))
    p.set_defaults(func=command)


__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_OK", "GcsError", "GroundStation",
           "RunOptions", "command", "query_mission", "register", "run_gcs", "stop_on_signals"]
