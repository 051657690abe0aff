"""The ground station's pure core (gcs.supervisor, issue 10): each behaviour on its own,
with the leader's motion synthesised (no dynamics), so these run in seconds."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agent import guidance
from gcs.clearance import ObstacleSet, segment_clearance
from gcs.mission_flight import (
    MissionConfig,
    PlanRecord,
    mission_departure,
    mission_planner_params,
)
from gcs.planning import PlanningInputError
from gcs.scene import Scene, make_scene
from gcs.supervisor import Decision, Observation, Supervisor, fallback_candidates

N = 5  # 1 + 4 vehicles (table 1)
V = 100.0  # cruise, m/s


def mission_scene(env: str = "simple", seed: int = 0) -> Scene:
    cfg = MissionConfig()
    return make_scene(env, seed, departure=mission_departure(cfg.vehicles))


def open_scene() -> Scene:
    """The box with the ground only (nothing can block a path in it)."""
    s = make_scene("simple", 0)
    return replace(s, obstacles=ObstacleSet(ground_z=0.0))


def one_sphere_scene() -> Scene:
    """The box, the ground and one sphere far from the path (the block stress moves it
    onto the path; around one sphere a replan always exists)."""
    s = make_scene("simple", 0)
    return replace(s, obstacles=ObstacleSet(sphere_centers=np.array([[2200.0, 300.0, 600.0]]),
                                            sphere_radii=np.array([200.0]), ground_z=0.0))


def table1(cfg: MissionConfig) -> tuple[np.ndarray, np.ndarray]:
    from sim_vehicle import dynamics

    x = cfg.vehicles.initial.astype(np.float64)
    return x[:, :3].copy(), np.asarray(dynamics.velocity(x[:1])[0])


def behind(lead: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Followers 60-240 m behind the leader along u (well inside any keep-out)."""
    return np.vstack([lead] + [lead - 60.0 * k * u for k in range(1, N)])


class Flyer:
    """The leader's side of the loop, synthesised: it flies the plan it has at cruise
    along the polyline and takes a published plan at its active_t (as the offline loop
    does), reporting the plan id it flies; followers trail behind it."""

    def __init__(self, sup: Supervisor, d0: Decision, *, report_progress: bool = True,
                 takes_plans: bool = True) -> None:
        self.sup = sup
        assert d0.plan is not None
        self.plan = d0.plan
        self.poly = guidance.Polyline.of(d0.plan.path)
        self.s = 0.0
        self.next: PlanRecord | None = None
        self.report_progress = report_progress
        self.takes_plans = takes_plans
        self.decisions: list[Decision] = []
        self.seen: list[Observation] = []

    def obs(self, t: float) -> Observation:
        p = self.poly.point_at(self.s)
        u = self.poly.dirs[self.poly.segment_at(self.s)]
        return Observation(t, behind(p, u), V * u, self.plan.plan_id,
                           self.s if self.report_progress else None)

    def fly(self, t0: float, t1: float, dt: float = 0.1) -> None:
        k0, k1 = round(t0 / dt), round(t1 / dt)
        for k in range(k0, k1):
            t = round(k * dt, 9)
            o = self.obs(t)
            self.seen.append(o)
            d = self.sup.step(o)
            self.decisions.append(d)
            if d.plan is not None:
                self.next = d.plan
            if self.takes_plans and self.next is not None and t >= self.next.active_t - 1e-9:
                self.plan, self.next = self.next, None
                self.poly = guidance.Polyline.of(self.plan.path)
                self.s = 0.0
                # the leader is where the plan was asked for (plus what it flew since)
                self.s = min(V * (t - self.plan.t), self.poly.length)
            self.s += V * dt


def started(cfg: MissionConfig, scene: Scene, *, seed: int = 0,
            **kw: object) -> tuple[Supervisor, Decision]:
    pos, vel = table1(cfg)
    sup = Supervisor(scene, cfg, seed=seed, **kw)  # type: ignore[arg-type]
    return sup, sup.start(Observation(0.0, pos, vel, None))


# --------------------------------------------------------------------- start and plan ids


def test_the_first_plan_starts_at_the_leaders_state_and_is_pending_until_reported() -> None:
    cfg = MissionConfig()
    sup, d = started(cfg, mission_scene())
    pos, vel = table1(cfg)
    assert d.plan is not None and d.plan.reason == "initial" and d.plan.plan_id == 1
    assert np.allclose(d.plan.path[0], pos[0])
    first_leg = d.plan.path[1] - d.plan.path[0]
    assert float(first_leg @ vel) / (np.linalg.norm(first_leg) * V) > 1 - 1e-9  # lead-in
    assert sup.pending == d.plan and sup.current is None and not d.reached
    # Not reported: still pending; reported: current.
    sup.step(Observation(0.1, pos, vel, None))
    assert sup.pending is not None and sup.current is None
    sup.step(Observation(0.2, pos, vel, 1, 0.0))
    assert sup.pending is None and sup.current is not None and sup.current.plan_id == 1
    with pytest.raises(RuntimeError):
        sup.start(Observation(0.3, pos, vel, 1))


def test_plan_ids_continue_from_the_given_floor() -> None:
    cfg = MissionConfig()
    sup, d = started(cfg, mission_scene(), first_plan_id=42)
    assert d.plan is not None and d.plan.plan_id == 42 and sup.next_plan_id == 43
    with pytest.raises(ValueError):
        Supervisor(mission_scene(), cfg, seed=0, first_plan_id=0)


def test_a_restarted_ground_station_takes_over_the_plan_flown() -> None:
    cfg = MissionConfig(dynamic=True, sigma0=0.0, block_every_s=8.0)
    scene = one_sphere_scene()
    _, d = started(cfg, scene)
    assert d.plan is not None
    flown = replace(d.plan, plan_id=17)
    pos, vel = table1(cfg)
    sup = Supervisor(scene, cfg, seed=0)
    out = sup.resume(Observation(0.0, pos, vel, 17, 0.0), flown)
    assert out.plan is None and sup.current is not None and sup.current.plan_id == 17
    f = Flyer(sup, replace(out, plan=flown))
    f.fly(0.0, 10.0)
    new = [x.plan for x in f.decisions if x.plan is not None]
    assert new and all(p.plan_id > 17 for p in new)  # the block at 8 s forced a replan


def test_the_first_plan_falls_back_when_the_planner_fails() -> None:
    def down(*_: object) -> object:
        raise PlanningInputError("planner down (test)", field="test")

    cfg = MissionConfig()
    scene = mission_scene()
    sup, d = started(cfg, scene, plan_fn=down)
    assert d.plan is not None and d.plan.algorithm == "fallback"
    params = mission_planner_params(cfg.vehicles)
    p = d.plan.path
    clear = segment_clearance(p[:-1], p[1:], scene.obstacles, cap_m=1e4, tol_m=0.05)
    assert clear.min() >= params.r_safe_m + params.track_margin_m
    assert np.all(p >= scene.bounds_min) and np.all(p <= scene.bounds_max)
    assert any("replan failed" in n for n in d.notes)


# --------------------------------------------------------------------- the leader's report


def test_a_plan_not_taken_is_noted_and_republished_after_the_timeout() -> None:
    cfg = MissionConfig(dynamic=True, sigma0=0.0, block_every_s=8.0)
    sup, d0 = started(cfg, one_sphere_scene(), ack_timeout_s=1.5)
    f = Flyer(sup, d0)
    f.fly(0.0, 8.0)
    f.takes_plans = False  # the leader stops taking new plans (a lost message)
    f.fly(8.0, 13.0)
    asked = [d.plan for d in f.decisions if d.plan is not None]
    assert len(asked) == 1 and asked[0].reason == "blocked", [d.notes for d in f.decisions]
    again = [(round(k * 0.1, 9), d.republish) for k, d in enumerate(f.decisions)
             if d.republish is not None]
    due = asked[0].active_t + 1.5
    assert again and again[0][1] == asked[0]
    assert again[0][0] == pytest.approx(due, abs=0.1 + 1e-9)
    assert len(again) >= 2 and again[1][0] == pytest.approx(again[0][0] + 1.5, abs=0.11)
    assert any("has not taken plan" in n for n in sup.notes)
    assert sup.pending == asked[0]
    # Taken at last: current, and no more re-publishing.
    f.takes_plans = True
    f.fly(13.0, 14.0)
    assert sup.pending is None and sup.current is not None
    assert sup.current.plan_id == asked[0].plan_id
    assert all(d.republish is None for d in f.decisions[-5:])


# --------------------------------------------------------------------- progress projection


def crossing_plan() -> PlanRecord:
    """A level path that crosses itself: east 1500 m, then a wide loop back north, west
    and south through its first leg at (900, 500) (the vertices are 1000 m apart)."""
    pts = np.array([[100.0, 500.0, 300.0], [1600.0, 500.0, 300.0], [1600.0, 1500.0, 300.0],
                    [900.0, 1500.0, 300.0], [900.0, 100.0, 300.0]])
    return PlanRecord(1, 0.0, 0.0, "initial", pts, np.full(4, 200.0), 0.0, "improved", "ok")


def test_projected_progress_is_monotone_windowed_and_does_not_jump_at_a_crossing() -> None:
    cfg = MissionConfig()
    plan = crossing_plan()
    poly = guidance.Polyline.of(plan.path)
    sup = Supervisor(open_scene(), cfg, seed=0)
    here = plan.path[0]
    sup.resume(Observation(0.0, behind(here, np.array([1.0, 0.0, 0.0])),
                           np.array([V, 0.0, 0.0]), 1, None), plan)
    # The crossing point is at s = 800 m (first pass) and s = 1500+1000+700+1000 = 4200 m.
    s_true = np.arange(0.0, poly.length, 10.0)  # 10 m per 0.1 s: cruise
    got = []
    for k, s in enumerate(s_true[1:], start=1):
        p = poly.point_at(float(s)) + np.array([3.0, -2.0, 1.0])  # a little track error
        u = poly.dirs[poly.segment_at(float(s))]
        sup.step(Observation(0.1 * k, behind(p, u), V * u, 1, None))
        got.append(sup.progress_m)
    g = np.array(got, dtype=float)
    assert np.all(np.diff(g) >= 0.0)  # monotone
    assert np.max(np.abs(g - s_true[1:])) < 10.0  # never jumps (to the other pass)
    # Passing the crossing on the first pass does not jump to the second (3400 m on).
    k800 = int(np.searchsorted(s_true[1:], 800.0))
    assert abs(g[k800] - 800.0) < 10.0


def test_a_position_behind_the_progress_does_not_move_it_back() -> None:
    cfg = MissionConfig()
    plan = crossing_plan()
    sup = Supervisor(open_scene(), cfg, seed=0)
    u = np.array([1.0, 0.0, 0.0])
    sup.resume(Observation(0.0, behind(plan.path[0], u), V * u, 1, None), plan)
    sup.step(Observation(1.0, behind(plan.path[0] + 100.0 * u, u), V * u, 1, None))
    assert sup.progress_m == pytest.approx(100.0, abs=1e-6)
    sup.step(Observation(1.1, behind(plan.path[0] + 50.0 * u, u), V * u, 1, None))
    assert sup.progress_m == pytest.approx(100.0, abs=1e-6)
    # A reported progress is taken as it is.
    sup.step(Observation(1.2, behind(plan.path[0] + 50.0 * u, u), V * u, 1, 120.0))
    assert sup.progress_m == pytest.approx(120.0)


# --------------------------------------------------------------------- positions not heard


def test_vehicles_not_heard_keep_their_last_known_position_for_the_keep_out() -> None:
    cfg = MissionConfig(dynamic=True, sigma0=1.0, keep_out_m=300.0)
    sup, d0 = started(cfg, mission_scene())
    f = Flyer(sup, d0)
    f.fly(0.0, 4.0)
    last = f.seen[-1].positions[3].copy()  # vehicle 3's last report
    pos = f.obs(4.0).positions.copy()
    pos[3] = np.nan
    d = sup.step(replace(f.obs(4.0), positions=pos))
    assert any("vehicle 3 not heard" in n for n in d.notes)
    # Every sphere moves at the 5 s tick (sigma0 = 1); none lands within the keep-out of
    # vehicle 3's last known position.
    pos5 = f.obs(5.0).positions.copy()
    pos5[3] = np.nan
    d5 = sup.step(replace(f.obs(5.0), t=5.0, positions=pos5))
    assert d5.obstacle_events
    for e in d5.obstacle_events:
        assert np.linalg.norm(last - np.array(e.center)) - e.radius >= 300.0 - 1e-6
    assert sum("not heard" in n for n in sup.notes) == 1  # noted once
    with pytest.raises(ValueError, match="leader"):
        p0, v0 = table1(cfg)
        p0[0] = np.nan
        Supervisor(mission_scene(), cfg, seed=0).start(Observation(0.0, p0, v0, None))
    with pytest.raises(ValueError, match="positions"):
        sup.step(Observation(6.0, np.zeros((3, 3)), np.array([V, 0, 0]), 1))


# --------------------------------------------------------------------- blocks and replans


def test_a_sphere_put_on_the_path_blocks_it_and_a_plan_from_the_leaders_state_follows(
        ) -> None:
    cfg = MissionConfig(dynamic=True, sigma0=0.0, block_every_s=8.0)
    sup, d0 = started(cfg, one_sphere_scene())
    f = Flyer(sup, d0)
    f.fly(0.0, 8.0)
    assert not any(d.obstacle_events for d in f.decisions)
    before = f.plan
    k = len(f.decisions)
    f.fly(8.0, 8.1)  # the block tick
    d = f.decisions[k]
    assert len(d.obstacle_events) == 1
    e = d.obstacle_events[0]
    one = ObstacleSet(sphere_centers=np.array([e.center]), sphere_radii=np.array([e.radius]))
    p = before.path
    assert segment_clearance(p[:-1], p[1:], one, cap_m=1e4, tol_m=1e-3).min() < 0.0
    assert d.plan is not None and d.plan.reason == "blocked" and d.plan.plan_id == 2
    assert d.plan.active_t == pytest.approx(8.0 + cfg.planning_latency_s)
    # From the leader's state at the plan's activation: 1 s (planning_latency_s) further
    # along the plan it flies, on its filleted track (R_t = 400 m: a 25 deg corner is cut
    # by 9.7 m, its direction turns by up to 25 deg there), heading along it.
    poly = guidance.Polyline.of(before.path)
    s_then = poly.project(f.seen[k].positions[0], 0.0, poly.length) + V * cfg.planning_latency_s
    assert np.linalg.norm(d.plan.path[0] - poly.point_at(s_then)) < 12.0
    lead_in = d.plan.path[1] - d.plan.path[0]
    along = poly.dirs[poly.segment_at(s_then)]
    assert float(lead_in @ along) / np.linalg.norm(lead_in) > math.cos(math.radians(25.0))
    q = d.plan.path
    params = mission_planner_params(cfg.vehicles)
    clear = segment_clearance(q[:-1], q[1:], d.scene.obstacles, cap_m=1e4, tol_m=0.05)
    assert clear.min() >= params.r_safe_m  # the lead-in needs r_safe, the rest + margin


def test_the_same_seed_makes_the_same_decisions() -> None:
    cfg = MissionConfig(dynamic=True, sigma0=0.3, block_every_s=6.0)

    def run(seed: int) -> list[tuple[object, ...]]:
        sup, d0 = started(cfg, mission_scene("general", 1), seed=seed)
        f = Flyer(sup, d0)
        f.fly(0.0, 14.0)
        out: list[tuple[object, ...]] = []
        for d in [d0, *f.decisions]:
            out.append((None if d.plan is None else (d.plan.plan_id, d.plan.reason,
                                                     d.plan.path.tobytes()),
                        tuple((e.t, e.index, e.center) for e in d.obstacle_events),
                        d.notes))
        return out

    a, b, c = run(3), run(3), run(4)
    assert a == b
    assert any(x[1] for x in a)  # something happened to compare
    assert a != c  # another seed, other changes


def test_bad_supervisor_arguments_are_refused() -> None:
    cfg = MissionConfig()
    with pytest.raises(ValueError):
        Supervisor(mission_scene(), cfg, seed=0, ack_timeout_s=0.0)
    with pytest.raises(RuntimeError):
        Supervisor(mission_scene(), cfg, seed=0).step(
            Observation(0.0, np.zeros((N, 3)), np.array([V, 0.0, 0.0]), None))


# --------------------------------------------------------------------- fallback manoeuvres


def _course(seg: np.ndarray) -> np.ndarray:
    return np.arctan2(seg[:, 1], seg[:, 0])


@pytest.mark.parametrize("stage", ["basic", "wider", "steep"])
def test_every_fallback_manoeuvre_is_flyable_and_ends_in_a_level_loiter(stage: str) -> None:
    cfg = MissionConfig()
    g = cfg.vehicles.guidance
    r_t = g.cruise_speed_m_s / getattr(g, "turn_rate_nominal_rad_s", g.turn_rate_max_rad_s)
    turn_r = 1.02 * r_t / math.cos(math.radians(7.5))
    climb = math.radians(9.0)
    pos, vel = np.array([1200.0, 1300.0, 400.0]), np.array([60.0, 80.0, 0.0])
    cands = fallback_candidates(pos, vel, stage, turn_r=turn_r, loiter_r=1.25 * r_t,
                                hold_m=1000.0, climb_rad=climb, steep_rad=math.radians(18))
    assert cands
    for kind, pts in cands:
        assert np.allclose(pts[0], pos)
        seg = np.diff(pts, axis=0)
        horiz = np.hypot(seg[:, 0], seg[:, 1])
        # Turns at the vertices (course change): <= 15 deg (a chord, or a junction).
        dchi = np.abs((np.diff(_course(seg)) + math.pi) % (2 * math.pi) - math.pi)
        assert np.degrees(dchi).max() <= 15.0 + 1e-6, kind
        # The first leg turns 7.5 deg off the velocity at most (a chord) or none.
        first = abs((_course(seg[:1])[0] - math.atan2(80, 60) + math.pi) % (2 * math.pi)
                    - math.pi)
        assert math.degrees(first) <= 7.5 + 1e-6
        # Leg rule at R_t: a leg between two turns of theta_a, theta_b >= R_t (tan(a/2) +
        # tan(b/2)).
        th = np.concatenate(([0.0], dchi, [0.0]))
        need = r_t * (np.tan(th[:-1] / 2) + np.tan(th[1:] / 2))
        assert np.all(horiz >= need - 1e-6), kind
        gamma = np.arctan2(seg[:, 2], horiz)
        lim = math.radians(18) if kind == "steep climbing turn" else climb
        assert np.abs(gamma).max() <= lim + 1e-9, kind
        # It ends in a level circle: the last 24 chords (one loop) are level and closed.
        loop = pts[-25:]
        assert np.allclose(loop[:, 2], loop[-1, 2])
        centre = loop[:-1, :2].mean(axis=0)  # 24 evenly spaced points
        rad = np.linalg.norm(loop[:, :2] - centre, axis=1)
        assert rad.max() - rad.min() < 1e-6 * rad.max()


def test_a_fallback_stays_the_track_bound_inside_the_box() -> None:
    """A leader 480 m from the box's north wall heading north: a loiter (radius 1.25 R_t =
    500 m) to the left or right would cross the wall, a turn at 1.03 R_t (412 m) does not;
    the chosen manoeuvre keeps every point the guidance's track bound inside the box (the
    planner refuses a start outside it)."""
    from gcs.mission_flight import guidance_bound_m

    def down(*_: object) -> object:
        raise PlanningInputError("planner down (test)", field="test")

    cfg = MissionConfig()
    scene = open_scene()
    sup = Supervisor(scene, cfg, seed=0, plan_fn=down)
    lead = np.array([1250.0, 2020.0, 300.0])
    u = np.array([0.0, 1.0, 0.0])
    d = sup.start(Observation(0.0, behind(lead, u), V * u, None))
    assert d.plan is not None and d.plan.algorithm == "fallback"
    b = guidance_bound_m(cfg.vehicles.guidance)
    assert b > 10.0
    p = d.plan.path
    assert np.all(p[:, :2] >= scene.bounds_min[:2] + b - 1e-9)
    assert np.all(p[:, :2] <= scene.bounds_max[:2] - b + 1e-9)
    assert d.plan.reason == "turn and loiter"  # a basic loiter does not fit


def test_replans_that_keep_failing_fall_back_before_the_blockage_comes_close() -> None:
    """The planner is down; a block 1000-2500 m ahead blocks the path (a straight one, in
    100 m segments, so the blocked segment starts near the sphere). The first failure flies
    on (the blockage is far), the second (the retry 2 s later) falls back to a clear
    manoeuvre, though the blockage is still > 1000 m ahead."""

    def down(*_: object) -> object:
        raise PlanningInputError("planner down (test)", field="test")

    cfg = MissionConfig(dynamic=True, sigma0=0.0, block_every_s=8.0)
    scene = one_sphere_scene()
    a, b = np.array([50.0, 50.0, 300.0]), np.array([2400.0, 2400.0, 300.0])
    k = int(np.linalg.norm(b - a) // 100.0)
    path = a + np.linspace(0.0, 1.0, k + 1)[:, None] * (b - a)
    plan = PlanRecord(1, 0.0, 0.0, "initial", path, np.full(k, 200.0), 0.0, "improved", "ok")
    u = (b - a) / np.linalg.norm(b - a)
    sup = Supervisor(scene, cfg, seed=0, plan_fn=down)
    d0 = sup.resume(Observation(0.0, behind(a, u), V * u, 1, 0.0), plan)
    f = Flyer(sup, replace(d0, plan=plan))
    f.fly(0.0, 11.0)
    fb = [(round(i * 0.1, 9), d.plan) for i, d in enumerate(f.decisions)
          if d.plan is not None]
    far = [n for n in sup.notes if n.startswith("t=8.00") and "flying on" in n]
    assert far, sup.notes
    assert fb and fb[0][0] == pytest.approx(10.0), (fb, sup.notes)
    rec = fb[0][1]
    assert rec.algorithm == "fallback" and rec.plan_id == 2
    # The blockage was still far ahead then: 200 m closer than at 8 s.
    assert float(far[0].split("blocked ")[1].split(" m")[0]) - 200.0 > 1000.0 - 1.0
    params = mission_planner_params(cfg.vehicles)
    q = rec.path
    clear = segment_clearance(q[:-1], q[1:], sup.scene.obstacles, cap_m=1e4, tol_m=0.05)
    assert clear.min() >= params.r_safe_m + params.track_margin_m


def test_online_a_fallback_after_a_failed_ask_is_chosen_from_the_next_state() -> None:
    """Online (``latency_max_s``) an ask takes wall time (up to 3 s), so the fallback
    after it fails is chosen at the next step, from the leader's state then: the planner
    down, a block 1000-2500 m ahead at 8 s; offline the fallback comes with the retry at
    10 s, online at 10.1 s, starting where the leader is at 10.1 s (not 10 m behind)."""

    def down(*_: object) -> object:
        raise PlanningInputError("planner down (test)", field="test")

    cfg = MissionConfig(dynamic=True, sigma0=0.0, block_every_s=8.0)
    a, b = np.array([50.0, 50.0, 300.0]), np.array([2400.0, 2400.0, 300.0])
    k = int(np.linalg.norm(b - a) // 100.0)
    path = a + np.linspace(0.0, 1.0, k + 1)[:, None] * (b - a)
    plan = PlanRecord(1, 0.0, 0.0, "initial", path, np.full(k, 200.0), 0.0, "improved", "ok")
    u = (b - a) / np.linalg.norm(b - a)
    got = {}
    for top in (None, 3.2):
        sup = Supervisor(one_sphere_scene(), cfg, seed=0, plan_fn=down, latency_max_s=top)
        d0 = sup.resume(Observation(0.0, behind(a, u), V * u, 1, 0.0), plan)
        f = Flyer(sup, replace(d0, plan=plan))
        f.fly(0.0, 11.0)
        fb = [(o, d.plan) for o, d in zip(f.seen, f.decisions, strict=True)
              if d.plan is not None]
        assert len(fb) == 1 and fb[0][1].algorithm == "fallback", sup.notes
        got[top] = fb[0]
    (o_off, p_off), (o_on, p_on) = got[None], got[3.2]
    assert o_off.t == pytest.approx(10.0) and o_on.t == pytest.approx(10.1)
    assert np.allclose(p_off.path[0], o_off.positions[0])
    assert np.allclose(p_on.path[0], o_on.positions[0])
    assert float(np.linalg.norm(p_on.path[0] - o_off.positions[0])) == pytest.approx(
        0.1 * V, abs=1e-6)


def test_a_replan_with_room_models_a_longer_latency_and_is_handed_out_before_it() -> None:
    """Online (``latency_max_s``): a block far ahead; the ask then and its retry 2 s later
    (the first fails) each model the longer latency the room allows (ROOM_SHARE of the time
    to HOLD_PLAN_M before the blockage, at most the maximum): ``on_ask`` is told, the
    budgets are scaled by latency / planning_latency_s, the retry plans from the leader's
    state that much ahead on its path, and the plan is held (pending, not handed out) until
    planning_latency_s before its activation, then flown. Offline (no maximum) the same
    asks model planning_latency_s and the plan is handed out at once."""
    from gcs.mission_flight import HOLD_PLAN_M, default_plan_fn
    from gcs.supervisor import ROOM_SHARE

    def run(top: float | None) -> tuple[Supervisor, Flyer, list[float], list[tuple]]:
        asks: list[tuple] = []

        def flaky(scene, position, velocity, params, rng, clock, algorithm):  # type: ignore[no-untyped-def]
            asks.append((position.copy(), params))
            if len(asks) == 1:
                raise PlanningInputError("planner down once (test)", field="test")
            return default_plan_fn(scene, position, velocity, params, rng, clock, algorithm)

        lats: list[float] = []
        cfg = MissionConfig(dynamic=True, sigma0=0.0, block_every_s=8.0)
        a, b = np.array([50.0, 50.0, 300.0]), np.array([2400.0, 2400.0, 300.0])
        k = int(np.linalg.norm(b - a) // 100.0)
        path = a + np.linspace(0.0, 1.0, k + 1)[:, None] * (b - a)
        plan = PlanRecord(1, 0.0, 0.0, "initial", path, np.full(k, 200.0), 0.0,
                          "improved", "ok")
        u = (b - a) / np.linalg.norm(b - a)
        sup = Supervisor(one_sphere_scene(), cfg, seed=0, plan_fn=flaky,
                         latency_max_s=top, on_ask=lats.append)
        d0 = sup.resume(Observation(0.0, behind(a, u), V * u, 1, 0.0), plan)
        f = Flyer(sup, replace(d0, plan=plan))
        f.fly(0.0, 15.0)
        return sup, f, lats, asks

    base = MissionConfig().planning_latency_s
    params0 = mission_planner_params(MissionConfig().vehicles)
    top = 3.2
    sup, f, lats, asks = run(top)
    # online the fly-on decision after the failed ask is made at the next step (8.1 s)
    assert not [n for n in sup.notes if n.startswith("t=8.00") and "flying on" in n]
    far = [n for n in sup.notes if n.startswith("t=8.10") and "flying on" in n]
    assert far, sup.notes
    ahead8 = float(far[0].split("blocked ")[1].split(" m")[0]) + 0.1 * V

    def want(ahead: float) -> float:
        return min(max(ROOM_SHARE * (ahead - HOLD_PLAN_M) / V, base), top)

    assert want(ahead8 - 2.0 * V) > base + 0.5  # the scene leaves room for longer ones
    assert lats[0] == pytest.approx(want(ahead8), abs=0.01)
    assert lats[1] == pytest.approx(want(ahead8 - 2.0 * V), abs=0.01)
    # budgets scaled; the retry planned from where the leader will be at its activation
    for lat, (_, p) in zip(lats, asks, strict=False):
        assert p.max_samples_first == math.ceil(lat / base * params0.max_samples_first)
        assert p.time_budget_s == pytest.approx(lat / base * params0.time_budget_s)
    out = [(round(i * 0.1, 9), d.plan) for i, d in enumerate(f.decisions)
           if d.plan is not None]
    assert len(out) == 1, out
    t_out, rec = out[0]
    assert rec.reason == "retry" and rec.t == pytest.approx(10.0)
    assert rec.active_t == pytest.approx(10.0 + lats[1], abs=0.03)  # a control step
    at10 = f.seen[100]
    assert at10.t == pytest.approx(10.0)
    assert np.allclose(asks[1][0], at10.positions[0]
                       + (rec.active_t - 10.0) * at10.leader_velocity, atol=1e-6)
    # handed out planning_latency_s before its activation, then flown
    assert t_out == pytest.approx(rec.active_t - base, abs=0.11)
    assert any(n.startswith("t=10.00") and "handed out" in n for n in sup.notes), sup.notes
    assert sup.current is not None and sup.current.plan_id == rec.plan_id
    # offline: planning_latency_s, unscaled budgets, handed out at once
    sup, f, lats, asks = run(None)
    out = [(round(i * 0.1, 9), d.plan) for i, d in enumerate(f.decisions)
           if d.plan is not None]
    assert out and out[0][0] == pytest.approx(10.0) and out[0][1].reason == "retry"
    assert out[0][1].active_t == pytest.approx(10.0 + base)
    assert lats[:2] == [pytest.approx(base), pytest.approx(base)]
    assert asks[1][1].max_samples_first == params0.max_samples_first
