"""Offline mission flight over seeded scenes (issue 8 items 4 and 5): the flown
trajectories keep the SPEC §6 bounds, checked independently of the flight's own log."""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs.clearance import ObstacleSet, point_clearance, segment_clearance
from gcs.formation_run import fly_missions, mission_config, write_mission
from gcs.mission_flight import (
    FOLLOWER_SLOT_ERROR_M,
    MissionConfig,
    MissionLog,
    default_plan_fn,
    fly_mission,
    guidance_bound_m,
    guidance_turn_radius_m,
    loiter_path,
    mission_planner_params,
    mission_report,
    segment_radii,
    spacing_target,
)
from gcs.offline import OfflineScenario
from gcs.planning import PlannerParams, PlanningInputError
from gcs.record import FILES, TRAJECTORY_COLUMNS, read_jsonl, read_plan
from gcs.scene import make_scene

# SPEC §6 bounds, stated a priori: leader >= r_safe, followers >= r_safe / 2, 10 m apart.
LEADER_M, FOLLOWER_M, SEPARATION_M = 50.0, 25.0, 10.0


def obstacles_at(log: MissionLog, t: float) -> ObstacleSet:
    """The obstacles in force at t, rebuilt from the t = 0 scene and the change events."""
    o = log.scene0.obstacles
    centers = np.array(o.sphere_centers)
    for e in log.events:
        if e.t <= t + 1e-9:
            centers[e.index] = e.center
    return replace(o, sphere_centers=centers)


def check_bounds(log: MissionLog) -> None:
    """Every bound of SPEC §6 on the flown trajectory, recomputed from scratch."""
    f = log.flight
    pos = f.x[:, :, :3]
    times = sorted({0.0, *(e.t for e in log.events)})
    worst = np.full(pos.shape[1], np.inf)
    for k, t0 in enumerate(times):
        t1 = times[k + 1] if k + 1 < len(times) else math.inf
        idx = np.flatnonzero((f.t >= t0 - 1e-9) & (f.t < t1 - 1e-9))
        if idx.size == 0:
            continue
        p = pos[idx].reshape(-1, 3)
        c = np.minimum(point_clearance(p, obstacles_at(log, t0)), p[:, 2])  # ground: z
        worst = np.minimum(worst, c.reshape(idx.size, -1).min(axis=0))
    where = f"{log.scene0.env} seed {log.scene0.seed} {log.mode}"
    assert worst[0] >= LEADER_M, (where, worst)
    assert worst[1:].min() >= FOLLOWER_M, (where, worst)
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
    d[:, np.arange(5), np.arange(5)] = np.inf
    assert d.min() >= SEPARATION_M, (where, float(d.min()))
    assert log.reached_t is not None, where
    end = pos[-1, 0]
    assert np.linalg.norm(end - log.scene0.goal) <= log.scene0.goal_radius + 1e-6
    # The flight's own figures agree with the independent ones.
    assert float(log.clearance[:, 0].min()) == pytest.approx(worst[0], abs=1e-6)


# --------------------------------------------------------------------- pure pieces


def test_planner_params_come_from_the_guidance() -> None:
    sc = OfflineScenario()
    p = mission_planner_params(sc)
    assert p.r_safe_m == sc.r_safe_m and p.r_safe_max_m == sc.r_safe_max_m
    assert p.turn_radius_m == guidance_turn_radius_m(sc.guidance)
    # The margin covers the guidance's bound and the followers' slot error.
    assert p.track_margin_m == guidance_bound_m(sc.guidance) + FOLLOWER_SLOT_ERROR_M
    assert FOLLOWER_SLOT_ERROR_M >= 0.5  # FLYG's measured slot error at d_FR = 25 m
    # R_t is what the guidance flies: cruise speed over a turn rate within the airframe's.
    assert sc.guidance.cruise_speed_m_s / p.turn_radius_m <= sc.airframe.chi_rate_max_rad_s
    assert p.lead_in_latency_s > 0.0


def test_spacing_narrows_before_a_narrow_segment_and_widens_only_after_it() -> None:
    cfg = OfflineScenario().spacing
    cum = np.array([0.0, 3000.0, 3400.0, 8000.0])
    radii = np.array([200.0, 50.0, 200.0])
    v = 100.0
    # From d_max = 100 m to 25 m the change takes T (retarget's bound) at v: it must have
    # finished before the formation's front (d_max ahead of the leader) enters at 3000 m.
    T = max(1.875 * 75 / cfg.rate_max_m_s, math.sqrt(5.774 * 75 / cfg.accel_max_m_s2))
    start_by = 3000.0 - cfg.d_max_m - v * T
    assert spacing_target(cum, radii, start_by - 1.0, v, cfg) == 100.0
    assert spacing_target(cum, radii, start_by + 1.0, v, cfg) == 25.0
    # Still narrow until every vehicle (up to d_max behind the leader) is past 3400 m.
    assert spacing_target(cum, radii, 3400.0 + cfg.d_max_m - 1.0, v, cfg) == 25.0
    assert spacing_target(cum, radii, 3400.0 + cfg.d_max_m + 1.0, v, cfg) == 100.0


def test_climbing_turn_climbs_at_the_asked_angle() -> None:
    pos = np.array([50.0, 50.0, 150.0])
    c = loiter_path(pos, np.array([100.0, 0.0, 0.0]), 1.0, 410.0, loops=0.5,
                    climb_rad=math.radians(9.0))
    seg = np.diff(c, axis=0)
    gamma = np.degrees(np.arctan2(seg[:, 2], np.hypot(seg[:, 0], seg[:, 1])))
    assert np.allclose(gamma, 9.0) and len(seg) == 12  # half a turn of 15 degree chords
    assert c[-1, 0] == pytest.approx(50.0) and c[-1, 1] == pytest.approx(50.0 + 820.0)


def test_loiter_circle_is_tangent_to_the_velocity_and_level() -> None:
    pos = np.array([500.0, 600.0, 200.0])
    vel = np.array([30.0, 40.0, 5.0])
    for side in (1.0, -1.0):
        c = loiter_path(pos, vel, side, 700.0)
        assert np.allclose(c[0], pos)
        assert np.allclose(c[:, 2], 200.0)
        first = (c[1] - c[0])[:2]
        turn = math.degrees(math.atan2(first[1], first[0]) - math.atan2(40.0, 30.0))
        assert side * turn == pytest.approx(7.5, abs=1e-6)  # half a 15 deg chord step
        centre = pos[:2] + side * 700.0 * np.array([-0.8, 0.6])
        assert np.allclose(np.linalg.norm(c[:, :2] - centre, axis=1), 700.0)


def test_safety_radii_count_the_ground_and_the_margin() -> None:
    scene = make_scene("simple", 3)
    params = replace(PlannerParams(), track_margin_m=20.0)
    path = np.array([[100.0, 100.0, 120.0], [400.0, 100.0, 120.0], [400.0, 400.0, 600.0]])
    got = segment_radii(path, scene, params)
    d = segment_clearance(path[:-1], path[1:], scene.obstacles, cap_m=1e4, tol_m=0.05)
    d = np.minimum(d, [120.0, 120.0])
    want = np.clip(d - 20.0, 50.0, 200.0)
    assert np.allclose(got, want, atol=0.1)
    assert got[0] <= 100.0  # 120 m above the ground minus the margin


def test_bad_configs_are_refused() -> None:
    with pytest.raises(ValueError):
        MissionConfig(sigma0=1.5)
    with pytest.raises(ValueError):
        MissionConfig(change_period_s=0.0)
    with pytest.raises(ValueError):
        fly_mission(make_scene("simple", 0), MissionConfig(), "nonsense", seed=0)


# --------------------------------------------------------------------- flights


@pytest.mark.slow
@pytest.mark.parametrize("env", ["simple", "general", "complex"])
def test_static_missions_keep_every_bound(env: str) -> None:
    for seed in (0, 1):
        _, logs = fly_missions(env, seed, ["paper"], mission_config(algorithm="improved",
                                                                    dynamic=False))
        for log in logs:
            check_bounds(log)
            # A static scene never changes; the first plan (or its fallback: simple 1 starts
            # with a climbing turn, see the README) is flown from t = 0.
            assert not log.events and log.plans[0].active_t == 0.0


@pytest.mark.slow
def test_a_dynamic_mission_replans_and_keeps_every_bound(tmp_path: Path) -> None:
    cfg = mission_config(algorithm="improved", dynamic=True)
    _, logs = fly_missions("general", 2, ["distributed"], cfg)
    log = logs[0]
    check_bounds(log)
    assert log.events, "sigma0 = 0.05 over 20+ s of 5 s ticks should move a sphere"
    # Never onto the swarm: every new sphere keeps keep_out_m from every vehicle then.
    for e in log.events:
        k = int(np.searchsorted(log.flight.t, e.t - 1e-9))
        gap = np.linalg.norm(log.flight.x[k, :, :3] - np.array(e.center), axis=1) - e.radius
        assert gap.min() >= cfg.keep_out_m - 1e-6
    ids = [p.plan_id for p in log.plans]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    # The record: every file, the columns, and the report's figures.
    r = write_mission(tmp_path, log, cfg, env="general", seed=2, plots=False)
    assert {p.name for p in tmp_path.iterdir()} >= set(FILES)
    report = json.loads((tmp_path / "report.json").read_text())
    assert report == json.loads(json.dumps(r))
    assert report["success"] is True and report["mode"] == "distributed"
    assert len(read_jsonl(tmp_path / "obstacle_events.jsonl")) == len(log.events)
    # plans.jsonl: each line the wire's Plan message (one definition) and when it flew.
    rows = read_jsonl(tmp_path / "plans.jsonl")
    assert all(set(row) == {"active_t", "plan"} for row in rows)
    plans = [read_plan(row) for row in rows]
    assert [m.plan_id for _, m in plans] == ids
    for (active_t, m), rec in zip(plans, log.plans, strict=True):
        assert active_t == rec.active_t and m.time_s == rec.t and m.reason == rec.reason
        assert np.allclose(m.path_m, rec.path) and np.allclose(m.safety_radii_m,
                                                               rec.safety_radii)
        assert m.status == "ok" and m.flyable
    assert [p["plan_id"] for p in report["replans"]] == ids
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == TRAJECTORY_COLUMNS


def test_report_fails_a_flight_that_breaks_a_bound() -> None:
    # Same flight, judged with a leader bound it cannot meet: the report must say so.
    scene = make_scene("simple", 0)
    cfg = MissionConfig(time_limit_s=8.0)
    log = fly_mission(scene, cfg, "paper", seed=0, clock=time.perf_counter)
    r = mission_report(log, replace(cfg, leader_clearance_m=1e4), env="simple", seed=0)
    assert r["success"] is False
    assert any("leader clearance" in why for why in r["failures"])
    assert any("not in the target" in why for why in r["failures"])  # 8 s is too short


def test_a_failed_plan_falls_back_and_the_retry_flies_on() -> None:
    """Planning fails for the first 4 s: the mission must fly a clear fallback (never the
    blocked path), retry every retry_period_s, then fly the retried plan to the target."""
    calls: list[float] = []

    def flaky(scene, pos, vel, params, rng, clock, alg):  # type: ignore[no-untyped-def]
        calls.append(float(np.linalg.norm(pos - scene.start)))
        if len(calls) <= 2:  # the first two asks fail (an input error ends an ask)
            raise PlanningInputError("planner down (test)", field="test")
        return default_plan_fn(scene, pos, vel, params, rng, clock, alg)

    scene = make_scene("simple", 0)
    cfg = MissionConfig(planning_latency_s=0.2)
    log = fly_mission(scene, cfg, "paper", seed=0, plan_fn=flaky)
    kinds = [p.reason for p in log.plans]
    assert kinds[0] in ("loiter", "climbing turn", "climbing hold", "hold",
                        "turn and loiter"), kinds
    assert "retry" in kinds, kinds
    first = log.plans[0]
    d = segment_clearance(first.path[:-1], first.path[1:], scene.obstacles, cap_m=1e4,
                          tol_m=0.05)
    params = mission_planner_params(cfg.vehicles)
    assert d.min() >= params.r_safe_m + params.track_margin_m  # the fallback was clear
    retry = log.plans[kinds.index("retry")]
    assert retry.t == pytest.approx(2 * cfg.retry_period_s)  # t = 0 failed, 2 s failed
    assert retry.active_t == pytest.approx(retry.t + 0.2)
    check_bounds(log)


@pytest.mark.slow
def test_the_same_seed_flies_the_same_dynamic_mission(tmp_path: Path) -> None:
    """Reproducibility: no wall clock steers a flight (sample budgets, a fixed modelled
    planning latency), so a seed flown twice gives the same record; only the measured
    planning times (wall clock, reported) may differ."""
    cfg = mission_config(algorithm="improved", dynamic=True)
    runs = []
    for k in range(2):
        _, logs = fly_missions("general", 2, ["paper"], cfg)
        out = tmp_path / str(k)
        write_mission(out, logs[0], cfg, env="general", seed=2, plots=False)
        report = json.loads((out / "report.json").read_text())
        for r in report["replans"]:
            r.pop("planning_time_s")
        runs.append((report, (out / "trajectory.csv").read_text(),
                     (out / "obstacle_events.jsonl").read_text(), logs[0]))
    (r0, tr0, ev0, log0), (r1, tr1, ev1, log1) = runs
    assert log0.events, "a dynamic flight that changes nothing would not test replanning"
    assert r0 == r1
    assert tr0 == tr1 and ev0 == ev1
    assert np.array_equal(log0.flight.x, log1.flight.x)
    # Plans become active exactly planning_latency_s (rounded up to a step) after the ask.
    for p in log0.plans[1:]:
        if p.algorithm != "fallback":
            assert p.active_t == pytest.approx(p.t + cfg.planning_latency_s, abs=0.021)


@pytest.mark.slow
def test_the_spacing_in_force_on_a_tight_segment_is_not_a_blockage() -> None:
    """complex 6 dynamic: the leader flies a segment whose R makes d_FR = R/2 exactly, so
    the blocked check's need 2 d_FR + margin equals the clearance (a rounding tie). An
    obstacle change elsewhere must not turn that into a replan and a fallback manoeuvre."""
    cfg = mission_config(algorithm="improved", dynamic=True)
    _, logs = fly_missions("complex", 6, ["paper"], cfg)
    log = logs[0]
    assert log.events
    assert all(p.algorithm != "fallback" for p in log.plans), log.notes
    assert not any("blocked" in n for n in log.notes), log.notes
    check_bounds(log)


def test_block_every_needs_a_dynamic_scene_and_a_positive_period() -> None:
    with pytest.raises(ValueError, match="needs dynamic"):
        MissionConfig(block_every_s=8.0)
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="block_every_s"):
            MissionConfig(dynamic=True, block_every_s=bad)


def test_forced_blocks_onto_the_path_replan_and_the_mission_keeps_spec6() -> None:
    """Issue 10: a mission with forced obstacle changes onto the path replans and still
    succeeds by SPEC §6 (leader >= 50 m and followers >= 25 m from every obstacle in force
    at every instant, no two vehicles closer than 10 m, the leader in the target), checked
    from the flown trajectory and the change events alone. complex 6 with a sphere put on
    the path every 8 s: before the supervisor's fixes (earlier fallback, manoeuvres ending
    in a clear loiter inside the box) its fallback flew within 25.8 m of a sphere."""
    cfg = mission_config(algorithm="improved", dynamic=True, block_every_s=8.0)
    _, logs = fly_missions("complex", 6, ["paper"], cfg)
    log = logs[0]
    # Block events: at multiples of 8 s that are no sigma0 tick (multiples of 5 s).
    blocks = [e for e in log.events if round(e.t / 8.0, 9).is_integer()
              and not round(e.t / 5.0, 9).is_integer()]
    assert blocks, log.notes
    # Each block sits on the plan then: the sphere's centre is within 1 mm of that plan.
    for e in blocks:
        flown = [p for p in log.plans if p.active_t <= e.t + 1e-9 or p.t <= e.t + 1e-9]
        near = min(float(segment_clearance(p.path[:-1], p.path[1:], ObstacleSet(
            sphere_centers=np.array([e.center]), sphere_radii=np.array([e.radius])),
            cap_m=1e4, tol_m=1e-3).min()) for p in flown)
        assert near <= -e.radius + 1e-3, (e, near)
    assert [p for p in log.plans if p.reason != "initial"], log.notes  # it had to replan
    assert log.reached_t is not None, log.notes
    check_bounds(log)
    r = mission_report(log, cfg, env="complex", seed=6)
    assert r["success"] is True and r["block_every_s"] == 8.0, r["failures"]
