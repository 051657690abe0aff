"""The ground station's view of a mission config (issue 10 item 1). Pure: numpy, no I/O.

``swarm-gcs run`` loads the agents' own mission file (:mod:`agent.config`) and derives
from it, in one place, everything the offline mission machinery (:mod:`gcs.mission_flight`,
the supervisor) needs, so the ground station plans for the vehicles the agents fly:

- :func:`mission_vehicles`: an :class:`gcs.offline.OfflineScenario` with the leader's
  airframe (``Airframe.to_params()``), the leader's guidance **as the leader agent computes
  it** (:func:`agent.roles.guidance_params_for` with the config's control period), the
  topology, shape, gains, spacing limits, and r_safe = 2 d_min, R'_safe = 2 d_max (SPEC §4:
  d_FR = R / 2 within [d_min, d_max]);
- :func:`derive_mission`: the offline :class:`gcs.mission_flight.MissionConfig` around it
  (planner parameters from the airframe by :func:`gcs.mission_flight.mission_planner_params`);
- :func:`mission_scene`: the seeded scene with the launch kept clear, exactly as the
  offline flight builds it;
- the bus messages the ground station publishes, built from the same cores as the agents:
  :func:`formation_message` (the spacing schedule the leader flies on a plan, from
  :class:`agent.roles.LeaderCore` itself), :func:`obstacles_message`, and the id rules of a
  ground station that joins a mission in flight (:class:`BusMission`);
- :func:`end_plan`: the plan the ground station leaves the swarm on when it stops
  (README "swarm-gcs run", end-of-mission safety).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from agent import wire
from agent.config import MissionConfig as AgentMission
from agent.formation import SHAPES
from agent.roles import LeaderCore, OwnState, guidance_params_for
from gcs.clearance import ObstacleSet, segment_clearance
from gcs.mission_flight import (
    FOLLOWER_SLOT_ERROR_M,
    MissionConfig,
    guidance_bound_m,
    guidance_turn_radius_m,
    loiter_path,
    mission_departure,
    mission_planner_params,
    segment_radii,
)
from gcs.offline import OfflineScenario, leader_frame
from gcs.planning import PlannerParams
from gcs.scene import Scene, make_scene
from sim_vehicle.dynamics import PAPER_TABLE1, velocity

FloatArray = npt.NDArray[np.float64]


class MissionConfigError(ValueError):
    """A mission config the ground station cannot fly (with the reason)."""


ARDUPILOT_PLANE_SLOT_ERROR_M = 25.0
"""Largest follower slot error measured online with the ``ardupilot-plane`` output on the
``paper-100`` airframe after the 10 s join, rounded up, m: 19.7 m (simple 0, distributed),
20.7 m (the demo test's run on the loaded CI machine), 18-24 m (paper mode in climbs, the
rear follower above its slot: README **Demo status**). It was 20 m, which the 20.7 m run
and the paper-mode climbs exceeded."""
PX4_PLANE_SLOT_ERROR_M = 60.0
"""Largest follower slot error measured online with the ``px4-plane`` output on the
``paper-100`` airframe (simple 0: 57.3 m; trim-airspeed speed channel), rounded up, m."""


# ------------------------------------------------------------------ config -> mission


def initial_states(slots: FloatArray, spacing_m: float) -> FloatArray:
    """(1 + N, 6) launch states [x, y, z, v_g, gamma, chi], leader first.

    The paper's table 1 for its 1 + 4 diamond; otherwise the leader's table-1 state and
    every follower on its slot at ``spacing_m`` in the leader's frame (r_0 + d R(leader) s_i)
    with the leader's speed and course. The departure a mission scene keeps clear is the
    leader's (row 0), so it is the same either way."""
    s = np.asarray(slots, dtype=np.float64).reshape(-1, 3)
    if s.shape[0] == PAPER_TABLE1.shape[0] - 1:
        from agent.formation import shape_offsets

        if np.allclose(s, shape_offsets("diamond", 4)):
            return PAPER_TABLE1.copy()
    lead = PAPER_TABLE1[0]
    out = np.tile(lead, (s.shape[0] + 1, 1))
    out[1:, :3] = lead[:3] + spacing_m * (s @ leader_frame(lead).T)
    return out


def handover_states(config: AgentMission, approach_s: float = 0.0) -> FloatArray:
    """(1 + N, 6) launch states of an online mission [x, y, z, v_g, gamma, chi], leader
    first: the leader's launch state (table 1's, the departure the scene keeps clear) and
    every follower on its slot at the middle of the spacing band, (d_min + d_max) / 2 (62.5
    m for 25-100 m; the first plans' d_FR measured 52-60 m, so the join starts a few metres
    off, and the departure is kept clear for d_max), in the leader's frame, at the leader's
    speed and course: the swarm handed to its companions in loose formation on a common
    course, straight and level (the simulator boots them in a cruise mode). With
    ``approach_s``, all of it that many seconds of flight earlier on the leader's course: the
    swarm handed over on its approach, so that the ground station's first plan, from the
    launch state, is made before the leader gets there
    (:meth:`gcs.runtime.GroundStation.launch_plan`).

    Not table 1's own follower states: their courses (-0.2..0.3 rad) and speeds (80-110
    m/s) cross within seconds, before every agent has engaged (measured online: 2.0 m at
    t = 0.95 s, UAV3 joining its slot 65 m away across the leader)."""
    slots = np.asarray(config.slots, dtype=np.float64).reshape(-1, 3)
    lim = config.formation.spacing.to_limits()
    d = 0.5 * (lim.d_min_m + lim.d_max_m)
    lead = initial_states(slots, lim.d_max_m)[0]
    out = np.tile(lead, (slots.shape[0] + 1, 1))
    out[1:, :3] = lead[:3] + d * (slots @ leader_frame(lead).T)
    if approach_s:
        out[:, :3] -= approach_s * velocity(lead[None, :])[0]
    return out


def mission_vehicles(config: AgentMission) -> OfflineScenario:
    """The swarm of ``config`` as the offline machinery describes it (module docstring).

    Raises :class:`MissionConfigError` for what it cannot describe: a ``custom`` shape
    (the offline flight names its slots by a preset), followers whose airframes differ from
    the leader's (the offline model flies one airframe)."""
    shape = config.formation.shape
    if shape not in SHAPES:
        raise MissionConfigError(f"formation.shape {shape!r}: the ground station plans for "
                                 f"the preset shapes ({', '.join(SHAPES)})")
    lead = config.leader.airframe_params
    for v in config.followers:
        if v.airframe_params != lead:
            raise MissionConfigError(f"vehicles: follower id {v.id}'s airframe differs from "
                                     "the leader's; the ground station models one airframe")
    af = lead.to_params()
    dt = 1.0 / config.rates.control_hz
    spacing = config.formation.spacing.to_limits()
    slots = np.array(config.slots, dtype=np.float64)
    return OfflineScenario(
        initial=initial_states(slots, spacing.d_max_m),
        topology=config.topology,
        shape=shape,
        gains=config.gains.law(),
        estimator=config.gains.estimator(),
        airframe=af,
        guidance=guidance_params_for(af, lead.cruise_m_s, lead.climb_rate_max_m_s, dt),
        spacing=spacing,
        r_safe_m=2.0 * spacing.d_min_m,
        r_safe_max_m=2.0 * spacing.d_max_m,
        dt_control=dt,
    )


SLOT_ERROR_ALLOWANCE_M: dict[str, float] = {
    "velocity": FOLLOWER_SLOT_ERROR_M,
    "ardupilot-plane": ARDUPILOT_PLANE_SLOT_ERROR_M,
    "px4-plane": PX4_PLANE_SLOT_ERROR_M,
}
"""Follower slot-error allowance of an online mission by the followers' output, m: the
largest distance from its slot a follower was measured at online (README "swarm-gcs demo",
**Demo status**), rounded up. The track margin the ground station plans with is the
guidance's bound + this (offline: :data:`gcs.mission_flight.FOLLOWER_SLOT_ERROR_M`, 1 m,
what the in-process flight measured), so a follower keeps >= R / 2 from every obstacle with
the slot error its output really flies. ``velocity`` (copters): the 1 + 4 swarm's steady
error < 1 m over Zenoh."""


def slot_error_allowance_m(config: AgentMission) -> float:
    """The largest :data:`SLOT_ERROR_ALLOWANCE_M` over the followers' outputs, m."""
    return max(SLOT_ERROR_ALLOWANCE_M[v.output] for v in config.followers)


def derive_mission(config: AgentMission, *, algorithm: str = "improved", dynamic: bool = True,
                   block_every_s: float | None = None, time_limit_s: float = 150.0,
                   planner: PlannerParams | None = None) -> MissionConfig:
    """The online :class:`MissionConfig` of the agents' mission (its ``vehicles`` from
    :func:`mission_vehicles`; planner parameters from them unless ``planner`` is given, with
    the track margin = the guidance's bound + :func:`slot_error_allowance_m` of the
    followers' output instead of the offline flight's 1 m)."""
    vehicles = mission_vehicles(config)
    if planner is None:
        planner = mission_planner_params(vehicles)
        planner = replace(planner, track_margin_m=guidance_bound_m(vehicles.guidance)
                          + slot_error_allowance_m(config))
    return MissionConfig(algorithm=algorithm, dynamic=dynamic, block_every_s=block_every_s,
                         time_limit_s=time_limit_s, vehicles=vehicles, planner=planner)


def mission_scene(env: str, seed: int, mission: MissionConfig) -> Scene:
    """The seeded scene with the launch kept clear, as the offline flight builds it
    (``make_scene(env, seed, departure=mission_departure(...))``)."""
    return make_scene(env, seed, departure=mission_departure(mission.vehicles, mission.planner))


def slot_extent(config: AgentMission) -> float:
    """The farthest slot from the leader, in units of d_FR (the schedule's E)."""
    return float(np.linalg.norm(np.array(config.slots), axis=1).max())


# -------------------------------------------------------------------------- messages


def obstacles_message(scene: Scene, *, version: int, time_s: float) -> wire.Obstacles:
    """The scene's obstacles as the bus carries them (spheres and cones; the ground is the
    box floor, not a message item)."""
    o = scene.obstacles
    return wire.build(
        wire.Obstacles, version=version, time_s=time_s,
        spheres=[{"center_enu_m": c.tolist(), "radius_m": float(r)}
                 for c, r in zip(o.sphere_centers, o.sphere_radii, strict=True)],
        cones=[{"base_center_en_m": b.tolist(), "base_radius_m": float(a), "height_m": float(h)}
               for b, a, h in zip(o.cone_base_centers, o.cone_base_radii, o.cone_heights,
                                  strict=True)])


def scene_with_obstacles(scene: Scene, msg: wire.Obstacles) -> Scene:
    """``scene`` (box, start, goal) with the obstacles of a bus message (the ground kept):
    what a ground station joining a mission in flight plans against."""
    o = ObstacleSet(
        sphere_centers=np.array([s.center_enu_m for s in msg.spheres], dtype=np.float64),
        sphere_radii=np.array([s.radius_m for s in msg.spheres], dtype=np.float64),
        cone_base_centers=np.array([c.base_center_en_m for c in msg.cones], dtype=np.float64),
        cone_base_radii=np.array([c.base_radius_m for c in msg.cones], dtype=np.float64),
        cone_heights=np.array([c.height_m for c in msg.cones], dtype=np.float64),
        ground_z=scene.obstacles.ground_z)
    return replace(scene, obstacles=o)


def spacing_steps(config: AgentMission, plan: wire.Plan) -> tuple[FloatArray, FloatArray]:
    """(from_m (K-1,), levels_m (K,)): the spacing schedule the leader agent flies on
    ``plan`` (:meth:`agent.roles.LeaderCore.spacing_steps` of a leader core built as
    :mod:`agent.runtime` builds it), so the published formation is the leader's own."""
    lead = config.leader.airframe_params
    core = LeaderCore(airframe=lead.to_params(), cruise_m_s=lead.cruise_m_s,
                      climb_rate_max_m_s=lead.climb_rate_max_m_s,
                      spacing=config.formation.spacing.to_limits(),
                      dt_control_s=1.0 / config.rates.control_hz,
                      plan_timeout_s=config.timeouts.plan_s, slot_extent=slot_extent(config))
    path = plan.path_array()
    v = path[1] - path[0]
    v = lead.cruise_m_s * v / max(float(np.linalg.norm(v)), 1e-9)
    core.offer_plan(plan.plan_id, path, np.array(plan.safety_radii_m),
                    OwnState(t=0.0, position_m=path[0].copy(), velocity_m_s=v))
    return core.spacing_steps()


def formation_version(plan_id: int, held: int | None) -> int:
    """Version of the ground station's formation for plan ``plan_id``: 2 plan_id + 1, and
    above any version already on the bus (``held``).

    The leader agent publishes its own formation for plan k with version k unless a higher
    or equal version is held (:meth:`agent.runtime.Runtime._publish_formation`); 2k + 1 >=
    k + 1 keeps the ground station's ahead of the leader's for this plan and the next one,
    whichever message arrives first."""
    v = 2 * plan_id + 1
    return v if held is None else max(v, held + 1)


def formation_message(config: AgentMission, plan: wire.Plan, *, version: int,
                      time_s: float) -> wire.Formation:
    """The formation for ``plan``: shape, slots, (A, K) and the leader's spacing schedule
    on it (:func:`spacing_steps`)."""
    steps_m, levels_m = spacing_steps(config, plan)
    topo = config.topology
    return wire.build(
        wire.Formation, version=version, time_s=time_s, law_mode=config.law_mode,
        shape=config.formation.shape, follower_ids=[v.id for v in config.followers],
        slots=[list(s) for s in config.slots], topology_version=0, A=topo.A.tolist(),
        K=topo.K.tolist(), spacing_plan_id=plan.plan_id, spacing_levels_m=levels_m.tolist(),
        spacing_from_m=steps_m.tolist())


@dataclass(frozen=True)
class BusMission:
    """What a ground station finds on the bus when it starts (a mission already in flight
    when any is set): the current plan, formation and obstacles, as the late-joiner query
    (:meth:`agent.bus.SwarmBus.listen_mission`) returned them."""

    plan: wire.Plan | None = None
    formation: wire.Formation | None = None
    obstacles: wire.Obstacles | None = None

    @property
    def in_flight(self) -> bool:
        """A plan is on the bus: the mission is picked up, not started."""
        return self.plan is not None

    @property
    def next_plan_id(self) -> int:
        """The first plan id this ground station may publish: above the highest seen
        (plan ids only go up; the leader ignores a lower one)."""
        return 1 if self.plan is None else self.plan.plan_id + 1

    def next_obstacles_version(self) -> int:
        return 0 if self.obstacles is None else self.obstacles.version + 1

    @property
    def formation_version(self) -> int | None:
        return None if self.formation is None else self.formation.version


# ------------------------------------------------------------------------ end of mission

END_LOITER_S = 600.0
"""How long the end-of-mission loiter circle lasts, s: the formation keeps flying it this
long after the ground station stops (then the leader's plan has finished and its own
degraded policy takes over after ``timeouts.plan_s``)."""


@dataclass(frozen=True)
class EndPlan:
    """The plan the swarm is left on (:func:`end_plan`)."""

    path: FloatArray
    """(P, 3) a level circle tangent to the leader's velocity, m."""
    safety_radii: FloatArray
    """(P - 1,) R per segment against the scene (so the spacing narrows where needed), m."""
    clearance_m: float
    """Smallest clearance of the circle to the obstacles and the ground, m."""
    inside_box: bool
    """Whether the circle stays in the scene's box."""
    side: float
    """+1 left, -1 right."""


END_RADII = (1.0, 1.5, 2.0)
"""Radii of the end circles tried, in units of ``loiter_radius_m`` (smallest first)."""


def end_plan(scene: Scene, position: FloatArray, velocity: FloatArray, mission: MissionConfig,
             *, duration_s: float = END_LOITER_S) -> EndPlan:
    """The level loiter circle the ground station leaves the formation on, tangent to the
    leader's velocity at its position, long enough for ``duration_s`` at cruise.

    Candidates: radius k ``loiter_radius_m`` (1.25 R_t: 15 degree chords obey the leg rule)
    for k in :data:`END_RADII`, left and right. The first (smallest radius, then the
    clearer side) that keeps r_safe + the track margin from every obstacle and the ground
    (the fallback's rule, :func:`gcs.mission_flight.fly_mission`) and stays in the box;
    else the first that keeps it outside the box (outside there are no known obstacles:
    the box is the planning volume, not a fence); else the clearest."""
    sc = mission.vehicles
    params = mission.planner or mission_planner_params(sc)
    base = mission.loiter_radius_m or 1.25 * guidance_turn_radius_m(sc.guidance)
    need = params.r_safe_m + float(getattr(params, "track_margin_m", 0.0))
    pos = np.asarray(position, dtype=np.float64)
    vel = np.asarray(velocity, dtype=np.float64)
    if float(np.hypot(vel[0], vel[1])) < 1e-6:
        vel = np.array([1.0, 0.0, 0.0])
    options = []
    for rank, k in enumerate(END_RADII):
        radius = k * base
        loops = max(1.0, math.ceil(duration_s * sc.guidance.cruise_speed_m_s
                                   / (2.0 * math.pi * radius)))
        for side in (1.0, -1.0):
            pts = loiter_path(pos, vel, side, radius, loops=loops)
            one = pts[:25]  # one loop: the rest repeats it
            d = float(segment_clearance(one[:-1], one[1:], scene.obstacles, cap_m=1e4,
                                        tol_m=params.clearance_tol_m).min())
            inside = bool(np.all(one >= scene.bounds_min) and np.all(one <= scene.bounds_max))
            options.append(((d >= need and inside, d >= need, -rank, d), d, inside, side, pts))
    _, d, inside, side, pts = max(options, key=lambda o: o[0])
    return EndPlan(pts, segment_radii(pts, scene, params), d, inside, side)


__all__ = [
    "END_LOITER_S",
    "END_RADII",
    "BusMission",
    "EndPlan",
    "MissionConfigError",
    "derive_mission",
    "slot_error_allowance_m",
    "handover_states",
    "end_plan",
    "formation_message",
    "formation_version",
    "initial_states",
    "mission_scene",
    "mission_vehicles",
    "obstacles_message",
    "scene_with_obstacles",
    "slot_extent",
    "spacing_steps",
]
