"""Planner properties: valid paths, determinism, cost bounds, replanning, bad inputs."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from gcs.clearance import ObstacleSet, point_clearance, segment_clearance
from gcs.planning import (
    GoalBlockedError,
    PlannerParams,
    PlanningInputError,
    PlanResult,
    PlanStatus,
    Problem,
    StartBlockedError,
    blocked,
    evaluate_path,
    lead_in,
    plan,
    plan_from_state,
    replan,
    safety_radii,
    turn_angles,
    warm_up,
)
from gcs.planning.samplers import (
    Ellipsoid,
    MidpointSampler,
    SampleState,
    midpoint_table,
    valid_midpoints,
)
from gcs.planning.tree import Tree
from gcs.scene import Scene, make_scene

PARAMS = PlannerParams()
ALGS = ("improved", "informed", "target-bias")
# A mission's planner: R_t = 400 m (100 m/s at 0.25 rad/s, the contract's proposal), a
# 20 m guidance margin, 0.5 s latency and legs within 10 deg of level; legs >= 2 * 400
# tan(12.5 deg) = 177.4 m.
FLY = PlannerParams(turn_radius_m=400.0, track_margin_m=20.0, lead_in_latency_s=0.5,
                    max_climb_deg=10.0)


def _plan(env: str, seed: int, alg: str = "improved", params: PlannerParams = PARAMS):
    scene = make_scene(env, seed)
    problem = Problem.from_scene(scene)
    return (
        scene,
        problem,
        plan(
            problem, params, algorithm=alg, rng=np.random.default_rng(seed), clock=time.perf_counter
        ),
    )


def _assert_valid(problem: Problem, path: np.ndarray, params: PlannerParams = PARAMS) -> None:
    rep = evaluate_path(path, problem, params)
    assert rep.valid, rep.problems
    np.testing.assert_allclose(path[0], problem.start)
    np.testing.assert_allclose(path[-1], problem.goal)
    assert np.all(path >= problem.bounds_min) and np.all(path <= problem.bounds_max)
    assert np.all(rep.turns_rad <= math.radians(params.theta_max_deg) + 1e-9)
    # Independent dense check of the clearance along every segment.
    t = np.linspace(0, 1, 400)[:, None]
    for a, b in zip(path[:-1], path[1:], strict=True):
        assert point_clearance(a + t * (b - a), problem.obstacles).min() >= params.r_safe_m - 1e-6


@pytest.mark.parametrize("env", ["simple", "general", "complex"])
def test_improved_paths_are_valid_over_many_seeds(env: str) -> None:
    for seed in range(12):
        _, problem, r = _plan(env, seed)
        assert r.ok, (env, seed, r.status)
        _assert_valid(problem, r.path)
        assert r.safety_radii.shape == (r.path.shape[0] - 1,)
        assert np.all((r.safety_radii >= 50.0) & (r.safety_radii <= 200.0))
        assert len(r.iterations) == PARAMS.k


@pytest.mark.parametrize("alg", ["informed", "target-bias"])
@pytest.mark.parametrize("env", ["simple", "complex"])
def test_baseline_paths_are_valid_or_fail_cleanly(env: str, alg: str) -> None:
    params = PlannerParams(max_samples_first=1500)
    found = 0
    for seed in range(4):
        _, problem, r = _plan(env, seed, alg, params)
        if r.ok:
            found += 1
            _assert_valid(problem, r.path, params)
        else:
            assert r.path.shape == (0, 3) and r.status is not PlanStatus.OK
            assert len(r.iterations) == params.k  # one entry per iteration, also on failure
    assert found >= 2, (env, alg, found)


@pytest.mark.parametrize("alg", ALGS)
def test_same_seed_same_plan(alg: str) -> None:
    params = PlannerParams(max_samples_first=1500)
    _, _, a = _plan("general", 4, alg, params)
    _, _, b = _plan("general", 4, alg, params)
    assert a.status == b.status
    np.testing.assert_array_equal(a.path, b.path)
    assert [i.samples for i in a.iterations] == [i.samples for i in b.iterations]


def _independent_cost(path: np.ndarray, obstacles: ObstacleSet, l_se: float) -> float:
    """Cost (5) recomputed from the geometry alone: lengths, turns from the vectors, and
    the threat term from a dense point-clearance minimum (2001 points per segment; the
    minimum is missed by at most half a spacing, < 1 m, i.e. < 0.0034 per segment)."""
    seg = np.diff(path, axis=0)
    length = np.linalg.norm(seg, axis=1)
    u = seg / length[:, None]
    turn = np.zeros(len(seg))
    turn[1:] = np.arccos(np.clip(np.einsum("ij,ij->i", u[:-1], u[1:]), -1, 1))
    t = np.linspace(0, 1, 2001)[:, None]
    d = np.array([point_clearance(a + t * (b - a), obstacles).min()
                  for a, b in zip(path[:-1], path[1:], strict=True)])
    return float(np.sum(length / l_se / 3 + turn / PARAMS.theta_max_rad / 3
                        + np.maximum(1 - d / PARAMS.d0_m, 0.0) / 3))


def test_cost_never_below_straight_line_bound_and_never_worse_later() -> None:
    """The reported cost is cost (5) of the returned path (recomputed independently), it is
    at least the straight line's w1 * L_se / L_se = w1 (only turn-free, threat-free paths of
    length L_se reach it), and the k = 3 round is never worse than its first iteration run
    alone (k = 1, same random stream)."""
    improved = 0
    for env in ("simple", "complex"):
        for seed in range(6):
            scene, problem, r = _plan(env, seed)
            assert r.ok
            l_se = problem.straight_length
            assert r.length_m >= l_se - 1e-6
            assert r.cost >= PARAMS.w1 - 1e-9
            ref = _independent_cost(r.path, scene.obstacles, l_se)
            n_seg = len(r.path) - 1
            assert abs(r.cost - ref) <= 0.004 * n_seg, (env, seed, r.cost, ref)
            one = plan(problem, replace(PARAMS, k=1), algorithm="improved",
                       rng=np.random.default_rng(seed), clock=time.perf_counter)
            assert one.ok
            assert r.first_cost == pytest.approx(one.cost, rel=1e-9)
            assert r.cost <= one.cost + 1e-9
            improved += r.cost < one.cost - 1e-6
    assert improved >= 1  # the later iterations do something in some of the 12 scenes


@pytest.mark.parametrize("params", [PARAMS, FLY], ids=["paper", "flyable"])
@pytest.mark.parametrize("reference", [False, True], ids=["kernel", "numpy"])
def test_tree_invariants_after_rewiring(params: PlannerParams, reference: bool) -> None:
    """After many rewires, every edge recomputed from the node positions: the turn limit,
    the exact clearance (numpy, ground included) >= r_safe + margin, the leg rule, and
    every cost = parent cost + edge (5) from the recomputed length and turn and the stored
    clearance, which must lie between the requirement and the exact clearance."""
    scene = make_scene("complex", 2)
    problem = Problem.from_scene(scene, velocity=[1.0, 1.0, 0.0])
    tree = Tree(problem, params, reference=reference)
    rng = np.random.default_rng(0)
    rewired = 0
    for _ in range(500):
        # dense proposals around a wandering centre: many rewires
        c = rng.uniform([300, 300, 100], [2200, 2200, 600])
        before = tree.parent[: tree.n].copy()
        tree.extend_first(c + rng.uniform(-400, 400, (4, 3)))
        rewired += int(np.count_nonzero(tree.parent[: before.size] != before))
        if tree.n >= 150:
            break
    n = tree.n
    assert n > 40 and rewired > 5
    tol = params.clearance_tol_m
    need = params.required_clearance_m
    pos = tree.pos[:n]
    par = tree.parent[1:n]
    exact = segment_clearance(pos[par], pos[1:], scene.obstacles, tol_m=tol) - tol
    assert np.all(exact >= need - 1e-9)
    assert np.all(np.minimum(pos[1:, 2], pos[par, 2]) >= need)  # the ground
    for i in range(1, n):
        p = tree.parent[i]
        seg = tree.pos[i] - tree.pos[p]
        length = float(np.linalg.norm(seg))
        np.testing.assert_allclose(tree.dirv[i], seg / length, atol=1e-9)
        if tree.has_dir[p]:
            d_in = tree.dirv[p] if p > 0 else problem.initial_direction
            ang = math.acos(np.clip(d_in @ (seg / length), -1, 1))
            assert ang <= params.theta_max_rad + 1e-9
            assert length >= params.min_interior_leg_m - 1e-9
        else:
            ang = 0.0
        c = float(tree.seg_clear[i])
        assert need - 1e-9 <= c <= exact[i - 1] + 1e-6  # certified: never above the exact
        edge = (
            params.w1 * length / tree.l_se
            + params.w2 * ang / params.theta_max_rad
            + params.w3 * max(1 - c / params.d0_m, 0.0)
        )
        assert tree.cost[i] == pytest.approx(tree.cost[p] + edge, abs=1e-7)


def test_midpoint_sampling_only_proposes_clear_points() -> None:
    rng = np.random.default_rng(3)
    seen = 0
    for seed in range(6):
        scene = make_scene("complex", seed)
        problem = Problem.from_scene(scene)
        tree = Tree(problem, PARAMS)
        sampler = MidpointSampler(params=PARAMS)
        for _ in range(20):
            tree.reset()
            tree.pos[0] = rng.uniform(problem.bounds_min, problem.bounds_max)
            mids = valid_midpoints(problem, tree.pos[0], PARAMS, None)
            if mids.size:
                assert point_clearance(mids, problem.obstacles).min() >= PARAMS.r_safe_m
            X = sampler.propose(tree, SampleState(ellipsoid=None), rng, 8)
            ok = ~np.isnan(X[:, 0])
            seen += int(ok.sum())
            if ok.any():
                assert point_clearance(X[ok], problem.obstacles).min() >= PARAMS.r_safe_m
    assert seen > 50


def _moving_state(path: np.ndarray, seg: int, frac: float) -> tuple[np.ndarray, np.ndarray]:
    a, b = path[seg], path[seg + 1]
    u = (b - a) / np.linalg.norm(b - a)
    return a + frac * (b - a), 100.0 * u


def test_replan_from_a_moving_state_respects_the_turn_limit() -> None:
    scene, problem, r = _plan("general", 1)
    assert r.ok
    pos, vel = _moving_state(r.path, 0, 0.5)
    # Block the path ahead: a sphere on the next segment's midpoint.
    target = (r.path[1] + r.path[2]) / 2 if len(r.path) > 2 else (pos + r.path[-1]) / 2
    o = scene.obstacles
    moved = ObstacleSet(
        sphere_centers=np.vstack([o.sphere_centers, target]),
        sphere_radii=np.append(o.sphere_radii, 150.0),
        cone_base_centers=o.cone_base_centers,
        cone_base_radii=o.cone_base_radii,
        cone_heights=o.cone_heights,
    )
    changed = replace(scene, obstacles=moved)
    path_now = np.vstack([pos, r.path[1:]])
    rep = blocked(path_now, changed, 0, 25.0)
    assert rep.blocked and rep.segment is not None and rep.clearance_m < rep.required_m
    assert not blocked(r.path, scene, 0, 0.0)
    new = replan(
        changed, position=pos, velocity=vel, rng=np.random.default_rng(0), clock=time.perf_counter
    )
    assert new.ok, new.status
    np.testing.assert_allclose(new.path[0], pos)
    first = new.path[1] - new.path[0]
    ang = math.acos(np.clip(first @ vel / (np.linalg.norm(first) * 100.0), -1, 1))
    assert ang <= math.radians(25.0) + 1e-9
    moving = Problem.from_scene(changed, start=pos, velocity=vel)
    _assert_valid(moving, new.path)
    assert not blocked(new.path, changed, 0, 0.0)
    np.testing.assert_allclose(turn_angles(new.path, vel / 100.0)[0], ang, atol=1e-9)


@pytest.mark.parametrize("env", ["simple", "general"])
def test_replan_with_velocity_at_an_angle_to_the_goal(env: str) -> None:
    """Up to flying straight away from the goal: a turn-around prefix, then the tree."""
    scene = make_scene(env, 0)
    rng = np.random.default_rng(5)
    starts: list[np.ndarray] = []
    while len(starts) < 6:
        p = rng.uniform([300, 300, 150], [1800, 1800, 450])
        if point_clearance(p[None], scene.obstacles)[0] > 150.0:
            starts.append(p)
    for rel_deg in (0.0, 60.0, 135.0, 180.0):
        found = 0
        for pos in starts:
            to_goal = scene.goal - pos
            h = math.atan2(to_goal[1], to_goal[0]) + math.radians(rel_deg)
            vel = 90.0 * np.array([math.cos(h), math.sin(h), 0.0])
            r = replan(
                scene,
                position=pos,
                velocity=vel,
                rng=np.random.default_rng(1),
                clock=time.perf_counter,
            )
            if not r.ok:
                assert r.path.shape == (0, 3)
                continue
            found += 1
            _assert_valid(Problem.from_scene(scene, start=pos, velocity=vel), r.path)
            first = r.path[1] - r.path[0]
            assert _angle(first, vel) <= 25.0 + 1e-6
        assert found >= 4, (env, rel_deg, found)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def test_start_inside_an_obstacle_is_a_clear_error() -> None:
    scene = make_scene("complex", 0)
    inside = scene.obstacles.sphere_centers[0]
    with pytest.raises(StartBlockedError) as exc:
        plan(
            Problem.from_scene(scene, start=inside),
            PARAMS,
            algorithm="improved",
            rng=np.random.default_rng(0),
        )
    assert exc.value.clearance_m < 0 and exc.value.field == "start"
    with pytest.raises(PlanningInputError):
        replan(scene, position=inside, velocity=[1.0, 0.0, 0.0], rng=np.random.default_rng(0))


def test_nan_and_out_of_box_inputs_are_clear_errors() -> None:
    scene = make_scene("simple", 0)
    with pytest.raises(PlanningInputError, match="finite"):
        Problem.from_scene(scene, start=[np.nan, 0.0, 0.0])
    with pytest.raises(PlanningInputError, match="velocity"):
        replan(
            scene,
            position=[100.0, 100.0, 150.0],
            velocity=[np.nan, 0, 0],
            rng=np.random.default_rng(0),
        )
    with pytest.raises(PlanningInputError, match="outside the box"):
        plan(
            Problem.from_scene(scene, start=[-10.0, 0.0, 0.0]),
            PARAMS,
            algorithm="improved",
            rng=np.random.default_rng(0),
        )
    with pytest.raises(ValueError):
        plan(Problem.from_scene(scene), PARAMS, algorithm="dijkstra", rng=np.random.default_rng(0))


def _enclosed_goal_scene() -> Scene:
    """The goal sits free in a shell of spheres: reachable by no path."""
    goal = np.array([2000.0, 2000.0, 400.0])
    dirs = []
    for z in np.linspace(-1, 1, 9):
        for phi in np.linspace(0, 2 * np.pi, 14, endpoint=False):
            rr = math.sqrt(1 - z * z)
            dirs.append([rr * math.cos(phi), rr * math.sin(phi), z])
    centers = goal + 330.0 * np.array(dirs)
    obs = ObstacleSet(sphere_centers=centers, sphere_radii=np.full(len(centers), 200.0))
    return Scene(
        env="enclosed",
        seed=0,
        bounds_min=np.zeros(3),
        bounds_max=np.array([2500.0, 2500.0, 800.0]),
        start=np.array([50.0, 50, 150]),
        goal=goal,
        goal_radius=50.0,
        obstacles=obs,
    )


def test_unreachable_goal_fails_cleanly_within_budget() -> None:
    scene = _enclosed_goal_scene()
    problem = Problem.from_scene(scene)
    assert point_clearance(problem.goal, problem.obstacles)[0] >= 50.0
    params = PlannerParams(max_samples_first=300, v_m=100)
    t0 = time.perf_counter()
    r = plan(
        problem, params, algorithm="improved", rng=np.random.default_rng(0), clock=time.perf_counter
    )
    assert time.perf_counter() - t0 < 10.0
    assert r.status is PlanStatus.BUDGET_EXHAUSTED and not r.ok
    assert r.path.shape == (0, 3) and math.isnan(r.cost)
    assert r.samples == 300


def test_time_budget_gives_timeout_status() -> None:
    scene = _enclosed_goal_scene()
    ticks = iter(range(10**6))
    r = plan(
        Problem.from_scene(scene),
        PlannerParams(time_budget_s=50.0),
        algorithm="informed",
        rng=np.random.default_rng(0),
        clock=lambda: float(next(ticks)),
    )
    assert r.status is PlanStatus.TIMEOUT and r.samples < 1000


def test_goal_inside_an_obstacle_is_a_clear_error() -> None:
    scene = make_scene("simple", 0)
    obs = ObstacleSet(sphere_centers=[scene.goal + [0.0, 0.0, 80.0]], sphere_radii=[100.0])
    with pytest.raises(GoalBlockedError):
        plan(
            Problem(
                start=scene.start,
                goal=scene.goal,
                obstacles=obs,
                bounds_min=scene.bounds_min,
                bounds_max=scene.bounds_max,
            ),
            PARAMS,
            algorithm="improved",
            rng=np.random.default_rng(0),
        )


def test_evaluate_path_rejects_invalid_paths() -> None:
    """Each kind of invalid path is rejected for its reason, a valid one is accepted."""
    base = make_scene("complex", 0)
    empty = replace(base, obstacles=ObstacleSet(ground_z=0.0))
    start, goal = base.start, base.goal
    straight = np.vstack([start, goal])
    free = Problem.from_scene(empty)
    for params in (PARAMS, FLY):
        rep = evaluate_path(straight, free, params)
        assert rep.valid, rep.problems
        np.testing.assert_allclose(rep.leg_shortfall_m, -np.linalg.norm(goal - start))
    # A sphere on the straight line's midpoint: blocked, whatever the seed's scene.
    mid = (start + goal) / 2
    blocker = replace(empty, obstacles=ObstacleSet(sphere_centers=mid[None],
                                                   sphere_radii=np.array([120.0]),
                                                   ground_z=0.0))
    rep = evaluate_path(straight, Problem.from_scene(blocker), PARAMS)
    assert not rep.valid and any("within" in p for p in rep.problems)
    # Low over the ground (30 m < r_safe), with a 16 deg turn only.
    low = np.array([start, [1200.0, 1200.0, 30.0], goal])
    rep = evaluate_path(low, free, PARAMS)
    assert not rep.valid and any("ground" in p for p in rep.problems)
    assert rep.clearances_m[0] == pytest.approx(30.0, abs=0.1)
    # Between r_safe and r_safe + margin (70 m over the ground): only the margin fails.
    mid_low = np.array([start, [1200.0, 1200.0, 65.0], goal])
    assert evaluate_path(mid_low, free, PARAMS).valid
    rep = evaluate_path(mid_low, free, FLY)
    assert not rep.valid and any("margin" in p for p in rep.problems)
    np.testing.assert_allclose(rep.safety_radii_m, FLY.r_safe_m)  # clip(65 - 20 -> 50)
    # A 20 deg turn 60 m after the start: its fillet needs 400 tan(10 deg) = 70.5 m.
    d0 = (goal - start) / np.linalg.norm(goal - start)
    h = math.atan2(d0[1], d0[0]) + math.radians(20.0)
    kink = start + 60.0 * np.array([math.cos(h), math.sin(h), 0.0])
    short = np.array([start, kink, goal])
    assert evaluate_path(short, free, PARAMS).valid
    rep = evaluate_path(short, free, FLY)
    assert not rep.valid and any("fillets" in p for p in rep.problems)
    assert rep.leg_shortfall_m[0] > 10.0
    problem = Problem.from_scene(base)
    zigzag = np.array([problem.start, [1200, 50, 150], [1200, 1200, 150], problem.goal])
    rep = evaluate_path(zigzag, problem, PARAMS)
    assert not rep.valid and any("turn" in p for p in rep.problems)
    outside = np.array([problem.start, [1000, 1000, 900.0], problem.goal])
    assert any("outside" in p for p in evaluate_path(outside, problem, PARAMS).problems)


@pytest.mark.parametrize(
    "bad",
    [
        dict(r_safe_m=-1.0),
        dict(theta_max_deg=0.0),
        dict(k=0),
        dict(p0=1.5),
        dict(v_m=1),
        dict(r_safe_max_m=10.0),
        dict(ellipse_factor=1.0),
        dict(r_m=float("nan")),
        dict(v_m=50, restart_nodes=80),
        dict(batch_min=8, batch_max=4),
    ],
)
def test_params_are_validated(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="PlannerParams"):
        PlannerParams(**bad)  # type: ignore[arg-type]


def test_params_dict_has_every_schema_field() -> None:
    d = PARAMS.to_dict()
    for key in ("r_safe", "theta_max_deg", "d0", "weights", "k", "p0", "v_m", "m", "r", "L0"):
        assert key in d
    assert d["weights"] == [1 / 3, 1 / 3, 1 / 3]


def test_capacity_restart_keeps_paths_valid() -> None:
    """A tiny tree capacity forces the v_m restart of step 9; output stays valid."""
    params = PlannerParams(v_m=12, restart_nodes=12, max_samples_first=3000)
    restarts = 0
    for seed in range(4):
        _, problem, r = _plan("complex", seed, "improved", params)
        restarts += sum(i.restarts for i in r.iterations)
        if r.ok:
            _assert_valid(problem, r.path, params)
            assert all(i.nodes >= 1 for i in r.iterations if i.found)
    assert restarts > 0


# ------------------------------------------------------ numba kernels vs the numpy forms


@pytest.mark.parametrize("params", [PARAMS, FLY], ids=["paper", "flyable"])
@pytest.mark.parametrize(("env", "seed"), [("simple", 4), ("complex", 2), ("complex", 7)])
def test_tree_kernel_matches_numpy_reference(env: str, seed: int,
                                             params: PlannerParams) -> None:
    """Steps 5-8 in the kernel take the same decisions as the numpy reference (with the
    leg rule, margin and ground of a flyable plan too, from a root with a direction)."""
    velocity = None if params is PARAMS else [1.0, 1.0, 0.0]
    problem = Problem.from_scene(make_scene(env, seed), velocity=velocity)
    fast, ref = Tree(problem, params), Tree(problem, params, reference=True)
    rng = np.random.default_rng(seed)
    lo, hi = problem.bounds_min, problem.bounds_max
    if params is not PARAMS:  # proposals mostly within the 10 deg climb limit of the tree
        lo, hi = np.array([0.0, 0.0, 100.0]), np.array([2500.0, 2500.0, 400.0])
    added = goals = 0
    for _ in range(300):
        X = rng.uniform(lo, hi, (6, 3))
        X[rng.random(6) < 0.2] = np.nan
        a, b = fast.extend_first(X), ref.extend_first(X)
        assert a == b
        if a is None:
            continue
        added += 1
        n = ref.n
        assert fast.n == n
        np.testing.assert_array_equal(fast.parent[:n], ref.parent[:n])
        np.testing.assert_array_equal(fast.pos[:n], ref.pos[:n])
        for name in ("dirv", "cost", "seg_len", "seg_turn", "seg_clear"):
            np.testing.assert_allclose(
                getattr(fast, name)[:n], getattr(ref, name)[:n], rtol=1e-9, atol=1e-9, err_msg=name
            )
        ga, gb = fast.try_goal(a[1]), ref.try_goal(b[1])
        assert (ga is None) == (gb is None)
        if ga is not None and gb is not None:
            goals += 1
            np.testing.assert_allclose(ga, gb, rtol=1e-9, atol=1e-9)
        if fast.n >= 120:
            fast.reset()
            ref.reset()
    assert added > 40


@pytest.mark.parametrize("params", [PARAMS, FLY], ids=["paper", "flyable"])
def test_tree_kernel_rewires_like_the_reference(params: PlannerParams) -> None:
    """Dense proposals near the start: many rewires and vetoes, still the same tree."""
    problem = Problem.from_scene(make_scene("general", 3))
    fast, ref = Tree(problem, params), Tree(problem, params, reference=True)
    rng = np.random.default_rng(1)
    scale = 700.0 if params is PARAMS else 1400.0  # room for 177 m legs
    lo = np.array([-50.0, -50.0, -50.0 if params is PARAMS else -20.0])
    hi = np.array([scale, scale, scale if params is PARAMS else 120.0])  # 10 deg climbs
    for _ in range(150):
        X = problem.start + rng.uniform(lo, hi, (4, 3))
        assert fast.extend_first(X) == ref.extend_first(X)
    n = ref.n
    assert n > 50 and fast.n == n
    assert np.count_nonzero(ref.parent[1:n] != np.arange(n - 1)) > 5  # rewired edges
    np.testing.assert_array_equal(fast.parent[:n], ref.parent[:n])
    np.testing.assert_allclose(fast.cost[:n], ref.cost[:n], rtol=1e-9, atol=1e-9)
    with pytest.raises(IndexError):
        while True:
            fast.extend_first(problem.start + rng.uniform(lo, hi, (4, 3)))


def _centroid_reference(
    center: np.ndarray,
    goal: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    r: float,
    L0: float,
    u: np.ndarray,
    count: int,
) -> np.ndarray:
    """Fig. 4 one proposal at a time, from the same uniforms."""
    out, at = [], 0
    for _ in range(count):
        while True:
            v = 2.0 * u[at : at + 3] - 1.0
            at += 3
            if v @ v <= 1.0:
                break
        x = center + r * v
        d = goal - x
        dist = np.linalg.norm(d)
        x = x + min(L0, dist) / dist * d
        out.append(x if np.all((x >= lo) & (x <= hi)) else np.full(3, np.nan))
    return np.array(out)


def test_sampler_kernels_match_references() -> None:
    from gcs.planning import kernels

    problem = Problem.from_scene(make_scene("complex", 3))
    rng = np.random.default_rng(3)
    lo, hi = np.array(problem.bounds_min), np.array(problem.bounds_max)
    goal = np.array(problem.goal)
    pos = rng.uniform(lo, hi, (20, 3))
    members = np.arange(12, 17)
    u = rng.random(4096)
    got = np.empty((64, 3))
    assert kernels.centroid_proposals(pos, members, goal, lo, hi, 300.0, 300.0, u, 0, got) > 0
    ref = _centroid_reference(pos[members].mean(axis=0), goal, lo, hi, 300.0, 300.0, u, 64)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    assert np.isnan(got[:, 0]).sum() == np.isnan(ref[:, 0]).sum()
    assert (
        kernels.centroid_proposals(pos, members, goal, lo, hi, 300.0, 300.0, u[:5], 0, got) == -1
    )  # pool exhausted: caller refills
    # Eq. (4) steer against its numpy form.
    x_rand = rng.uniform(lo - 200.0, hi + 200.0, (50, 3))
    x_rand[::7] = np.nan
    for omega in (0.0, 0.5):
        got = kernels.steer_proposals(x_rand, pos, 20, goal, 300.0, omega, lo, hi)
        d = x_rand[:, None, :] - pos[None, :, :]
        near = pos[np.argmin(np.nan_to_num(np.einsum("bij,bij->bi", d, d)), axis=1)]
        e_r = x_rand - near
        n_r = np.maximum(np.linalg.norm(e_r, axis=1), 1e-9)[:, None]
        if omega == 0.0:
            x = near + e_r * np.minimum(1.0, 300.0 / n_r)
        else:
            e_g = goal - near
            x = near + 300.0 * (
                omega * e_g / np.linalg.norm(e_g, axis=1)[:, None] + (1 - omega) * e_r / n_r
            )
        x[np.any((x < lo) | (x > hi), axis=1)] = np.nan
        np.testing.assert_allclose(got, x, rtol=0, atol=1e-9)
    # Ellipsoid restriction and heuristic midpoints against their numpy forms.
    e = Ellipsoid(f1=problem.start, f2=problem.goal, L=1.2 * problem.straight_length)
    X = rng.uniform(lo, hi, (200, 3))
    inside = (np.linalg.norm(X - e.f1, axis=1) + np.linalg.norm(X - e.f2, axis=1)) <= e.L
    kernels.ellipsoid_filter(X, e.f1, e.f2, e.L)
    assert np.array_equal(~np.isnan(X[:, 0]), inside)
    for f2 in (e.f2, np.array([60.0, 70.0, 700.0])):  # both helper axes of the frame
        e2 = Ellipsoid(f1=problem.start, f2=f2, L=1.3 * float(np.linalg.norm(f2 - e.f1)))
        ref = e2.sample(np.random.default_rng(7), 300)
        r2 = np.random.default_rng(7)
        got = kernels.ellipsoid_samples(
            r2.standard_normal((300, 3)),
            r2.random(300),
            e2.f1,
            e2.f2,
            e2.L,
            np.full(3, -np.inf),
            np.full(3, np.inf),
        )
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
        r3 = np.random.default_rng(7)
        boxed = kernels.ellipsoid_samples(
            r3.standard_normal((300, 3)), r3.random(300), e2.f1, e2.f2, e2.L, lo, hi
        )
        outside = np.any((ref < lo) | (ref > hi), axis=1)
        assert np.array_equal(np.isnan(boxed[:, 0]), outside)
    table = midpoint_table(problem)
    np.testing.assert_allclose(
        table.clear, point_clearance(table.points, problem.obstacles), rtol=0, atol=1e-9
    )
    for c in rng.uniform(lo, hi, (20, 3)):
        for ell in (None, e):
            ref_m = valid_midpoints(problem, c, PARAMS, ell, table=table)
            f1, f2, L = (ell.f1, ell.f2, ell.L) if ell is not None else (c, c, math.inf)
            got_m = kernels.valid_midpoints(
                table.centers,
                table.radii,
                table.first,
                table.second,
                table.points,
                table.clear,
                c,
                6,
                PARAMS.r_safe_m,
                lo,
                hi,
                f1,
                f2,
                L,
            )
            np.testing.assert_array_equal(got_m, ref_m)


@pytest.mark.parametrize("env", ["simple", "complex"])
def test_evaluate_path_kernel_matches_numpy_reference(env: str) -> None:
    for seed in range(3):
        _, problem, r = _plan(env, seed)
        assert r.ok
        rng = np.random.default_rng(seed)
        for path in (
            r.path,
            np.vstack(
                [
                    r.path[:1],
                    rng.uniform(problem.bounds_min, problem.bounds_max, (3, 3)),
                    r.path[-1:],
                ]
            ),
        ):
            a = evaluate_path(path, problem, PARAMS)
            b = evaluate_path(path, problem, PARAMS, reference=True)
            assert a.valid == b.valid
            np.testing.assert_allclose(
                a.clearances_m, b.clearances_m, rtol=0, atol=PARAMS.clearance_tol_m + 1e-9
            )
            assert a.cost == pytest.approx(b.cost, abs=1e-3)


def test_kernels_compile_before_the_clock_and_plans_are_deterministic(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The time budget starts once the kernels are loaded: a (simulated) 30 s cold JIT
    compile does not make a 2 s round time out, but it is in the round's time_s (what the
    caller waited for). warm_up() leaves every kernel compiled; same seed, same path."""
    from gcs.planning import kernels, planner

    assert warm_up() == 0.0  # no clock, no time
    assert all(k.signatures for k in kernels._KERNELS)
    now = [0.0]

    def clock() -> float:
        now[0] += 1e-4  # every reading advances the fake clock a little
        return now[0]

    def cold_compile() -> None:
        now[0] += 30.0

    monkeypatch.setattr(planner.kernels, "compile_all", cold_compile)
    problem = Problem.from_scene(make_scene("complex", 5))
    a = plan(problem, PARAMS, algorithm="improved", rng=np.random.default_rng(5), clock=clock)
    assert a.ok, a.status
    assert a.time_s >= 30.0
    monkeypatch.undo()
    b = plan(problem, PARAMS, algorithm="improved", rng=np.random.default_rng(5),
             clock=time.perf_counter)
    assert b.ok and b.time_s < 30.0
    np.testing.assert_array_equal(a.path, b.path)


def test_blocked_applies_the_spacing_rule_to_the_current_segment_only() -> None:
    base = make_scene("simple", 0)
    one = ObstacleSet(
        sphere_centers=np.array([[1000.0, 1000.0, 300.0]]),
        sphere_radii=np.array([100.0]),
        cone_base_centers=np.zeros((0, 2)),
        cone_base_radii=np.zeros(0),
        cone_heights=np.zeros(0),
    )
    scene = replace(base, obstacles=one)
    # segment 0 passes 70 m from the sphere's surface; segment 1 is far away
    path = np.array([[500.0, 1170.0, 300.0], [1500.0, 1170.0, 300.0], [2000.0, 2000.0, 300.0]])
    assert not blocked(path, scene, 0, 20.0)  # needs max(50, 40) = 50 m
    rep = blocked(path, scene, 0, 50.0)  # needs max(50, 100) = 100 m
    assert rep.blocked and rep.segment == 0
    assert rep.required_m == pytest.approx(100.0)
    assert rep.clearance_m == pytest.approx(70.0, abs=0.1)
    # from segment 1 on, only that segment counts and it is clear
    assert not blocked(path, scene, 1, 50.0)
    # later segments only need r_safe: the near one is fine as a later segment
    assert not blocked(np.vstack([[0.0, 1170.0, 300.0], path]), scene, 0, 50.0)


# ------------------------------------------------ flyable plans (issue 8): legs, margin, ground


def _check_flyable(scene: Scene, path: np.ndarray, params: PlannerParams,
                   direction: np.ndarray | None, radii: np.ndarray) -> None:
    """Recompute every flyability property of ``path`` from the geometry alone."""
    seg = np.diff(path, axis=0)
    length = np.linalg.norm(seg, axis=1)
    u = seg / length[:, None]
    incoming = np.vstack([direction[None] if direction is not None else u[:1], u[:-1]])
    turn = np.arccos(np.clip(np.einsum("ij,ij->i", incoming, u), -1.0, 1.0))
    assert np.all(turn <= params.theta_max_rad + 1e-9)
    if params.max_climb_deg is not None:  # every leg but a lead-in along the velocity
        gamma = np.degrees(np.arcsin(np.abs(u[:, 2])))
        first = 1 if direction is not None and turn[0] < 1e-6 else 0
        assert np.all(gamma[first:] <= params.max_climb_deg + 1e-9), gamma
    # Per-vertex leg rule: each leg holds the tangents of the fillets at both its ends.
    tangent = params.turn_radius_m * np.tan(turn / 2)
    need = tangent + np.append(tangent[1:], 0.0)
    assert np.all(length >= need - 1e-6), (length, need)
    # Clearance with the margin, exact (numpy) and dense, the ground included.
    req = params.required_clearance_m
    tol = params.clearance_tol_m
    exact = segment_clearance(path[:-1], path[1:], scene.obstacles, tol_m=tol) - tol
    assert np.all(exact >= req - 1e-9)
    t = np.linspace(0, 1, 300)[:, None]
    for a, b in zip(path[:-1], path[1:], strict=True):
        assert point_clearance(a + t * (b - a), scene.obstacles).min() >= req - 1e-6
    assert np.all(path[:, 2] >= req)
    assert np.all(path >= scene.bounds_min) and np.all(path <= scene.bounds_max)
    expect = np.clip(np.minimum(exact, params.r_safe_max_m + params.track_margin_m)
                     - params.track_margin_m, params.r_safe_m, params.r_safe_max_m)
    np.testing.assert_allclose(radii, expect, atol=2 * tol)


@pytest.mark.parametrize("env", ["simple", "general", "complex"])
def test_flyable_plans_obey_the_leg_rule_margin_and_ground(env: str) -> None:
    """Every returned path with R_t = 400 m and a 20 m margin: interior legs >= 2 R_t
    tan(theta_max / 2) = 177.4 m, end legs >= 88.7 m, exact clearance >= 70 m from every
    obstacle and the ground, R = clip(d - 20, 50, 200)."""
    found = 0
    t_max = FLY.turn_radius_m * math.tan(FLY.theta_max_rad / 2)
    for seed in range(8):
        scene, problem, r = _plan(env, seed, "improved", FLY)
        if not r.ok:
            assert r.path.shape == (0, 3)
            continue
        found += 1
        length = np.linalg.norm(np.diff(r.path, axis=0), axis=1)
        assert length[0] >= t_max - 1e-6 and length[-1] >= t_max - 1e-6
        assert np.all(length[1:-1] >= 2 * t_max - 1e-6)
        _check_flyable(scene, r.path, FLY, None, r.safety_radii)
        assert evaluate_path(r.path, problem, FLY, reference=True).valid
    # The benchmark start (no velocity) leaves room: the paper's parameters succeed on
    # every seed, and 177 m legs are shorter than the samplers' 300 m steps.
    assert found >= 7, (env, found)


def _free_starts(scene: Scene, count: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    while len(out) < count:
        p = rng.uniform([500, 500, 200], [1700, 1700, 500])
        if point_clearance(p[None], scene.obstacles)[0] > 200.0:
            out.append(p)
    return out


@pytest.mark.parametrize("env", ["simple", "general", "complex"])
def test_plan_from_state_starts_with_a_lead_in_and_stays_flyable(env: str) -> None:
    """From free states with the velocity at 0, 45, 100, 150 and 180 deg to the goal's
    bearing: the path starts at the position with a straight lead-in along the velocity
    (R_t tan(theta_max / 2) + v * 0.5 s = 138.7 m), the turn at its end is <= theta_max,
    every leg (turn-around prefix included) obeys the per-vertex leg rule, the clearance
    with margin and the ground hold; replan() gives the same plan."""
    speed = 100.0
    lead = FLY.lead_in_m(speed)
    assert lead == pytest.approx(400 * math.tan(math.radians(12.5)) + 50.0)
    found = {rel: 0 for rel in (0.0, 45.0, 100.0, 150.0, 180.0)}
    turned = 0
    for seed in range(4):
        scene = make_scene(env, seed)
        for k, pos in enumerate(_free_starts(scene, 2, seed)):
            for rel in found:
                tg = scene.goal - pos
                h = math.atan2(tg[1], tg[0]) + math.radians(rel) * (1 if k % 2 else -1)
                v = speed * np.array([math.cos(h), math.sin(h), 0.0])
                r = plan_from_state(scene, position=pos, velocity=v, params=FLY,
                                    rng=np.random.default_rng(seed), clock=time.perf_counter)
                if not r.ok:
                    assert r.path.shape == (0, 3) and r.status is not PlanStatus.OK
                    continue
                found[rel] += 1
                np.testing.assert_allclose(r.path[0], pos)
                np.testing.assert_allclose(r.path[1], pos + lead * v / speed, atol=1e-9)
                assert _angle(r.path[2] - r.path[1], v) <= FLY.theta_max_deg + 1e-6
                _check_flyable(scene, r.path, FLY, v / speed, r.safety_radii)
                whole = Problem.from_scene(scene, start=pos, velocity=v)
                assert evaluate_path(r.path, whole, FLY).valid
                # a turn-around: the course ends up > 90 deg from the velocity's
                course = np.diff(r.path[:, :2], axis=0)
                turned += any(_angle(np.append(c, 0.0), v) > 90.0 for c in course)
                if rel in (0.0, 180.0):
                    again = replan(scene, position=pos, velocity=v, params=FLY,
                                   rng=np.random.default_rng(seed))
                    np.testing.assert_array_equal(again.path, r.path)
    # Flying at the goal from 200 m clearance in the box's middle mostly leaves room, but
    # an obstacle on the line within a turn radius (400 m) or a gap narrower than
    # 2 (r_safe + margin) = 140 m can leave none: at least 3 of 4 such states must plan.
    # The turn-around must work in some states (a U-turn of R_t = 400 m needs 800 m).
    assert found[0.0] >= 6, (env, found)
    assert turned >= 1 and found[180.0] >= 1, (env, found)


def test_lead_in_blocked_is_a_status_not_a_crash() -> None:
    """Flying at a sphere 100 m ahead: the 138.7 m lead-in cannot be clear."""
    base = make_scene("simple", 0)
    pos = np.array([1000.0, 1000.0, 300.0])
    scene = replace(base, obstacles=ObstacleSet(sphere_centers=np.array([[1400.0, 1000.0,
                                                                          300.0]]),
                                                sphere_radii=np.array([200.0]),
                                                ground_z=0.0))
    assert lead_in(scene, pos, np.array([100.0, 0.0, 0.0]), FLY) is None
    r = plan_from_state(scene, position=pos, velocity=[100.0, 0.0, 0.0], params=FLY,
                        rng=np.random.default_rng(0), clock=time.perf_counter)
    assert r.status is PlanStatus.LEAD_IN_BLOCKED and r.path.shape == (0, 3)
    # With the paper's defaults there is no lead-in: the tree is rooted at the position.
    np.testing.assert_array_equal(lead_in(scene, pos, np.array([100.0, 0.0, 0.0])), pos)


def test_round_time_covers_the_set_up(monkeypatch: pytest.MonkeyPatch) -> None:
    """Problem check and tree set-up are inside time_s: each is made to take 5 s of a
    fake clock."""
    from gcs.planning import planner

    now = [0.0]

    def clock() -> float:
        return now[0]

    real_tree = planner.Tree
    real_check = Problem.check

    def slow_tree(*args: object, **kw: object) -> Tree:
        now[0] += 5.0
        return real_tree(*args, **kw)  # type: ignore[arg-type]

    def slow_check(self: Problem, r: float) -> None:
        now[0] += 5.0
        real_check(self, r)

    monkeypatch.setattr(planner, "Tree", slow_tree)
    monkeypatch.setattr(Problem, "check", slow_check)
    problem = Problem.from_scene(make_scene("simple", 1))
    r = plan(problem, replace(PARAMS, time_budget_s=100.0), algorithm="improved",
             rng=np.random.default_rng(0), clock=clock)
    assert r.ok
    assert r.time_s >= 10.0


def test_replan_time_is_the_total_of_its_plan_calls(monkeypatch: pytest.MonkeyPatch) -> None:
    """replan() reports the whole call: every plan() call (the first one is made to fail,
    so the turn-around is tried after it) plus what happens between them, and the sum of
    their samples."""
    import importlib

    replan_mod = importlib.import_module("gcs.planning.replan")  # the module, not replan()
    now = [0.0]

    def clock() -> float:
        now[0] += 1e-3
        return now[0]

    calls: list[PlanResult] = []
    real_plan = replan_mod.plan

    def counted(*args: object, **kw: object) -> PlanResult:
        res = real_plan(*args, **kw)  # type: ignore[arg-type]
        if not calls:  # the direct plan "fails" after 1 s
            now[0] += 1.0
            res = replace(res, status=PlanStatus.BUDGET_EXHAUSTED, path=np.zeros((0, 3)))
        calls.append(res)
        return res

    monkeypatch.setattr(replan_mod, "plan", counted)
    scene = make_scene("simple", 0)
    pos = _free_starts(scene, 1, 3)[0]
    tg = scene.goal - pos
    v = 100.0 * tg / np.linalg.norm(tg)  # at the goal: direct first, then the turn-around
    params = replace(FLY, time_budget_s=100.0)
    r = replan(scene, position=pos, velocity=v, params=params, rng=np.random.default_rng(0),
               clock=clock)
    assert len(calls) >= 2
    assert r.samples == sum(c.samples for c in calls)
    assert r.time_s >= sum(c.time_s for c in calls) + 1.0
    if r.ok:
        _check_flyable(scene, r.path, params, v / 100.0, r.safety_radii)


def test_safety_radii_follow_an_obstacle_that_moved_closer() -> None:
    """safety_radii() against a changed scene: a sphere moved to 90 m from a segment's
    midpoint gives that segment R = 90 - 20 = 70 m; on the unchanged scene it is the
    planner's R."""
    scene, problem, r = _plan("simple", 2, "improved", FLY)
    assert r.ok and len(r.path) >= 3
    np.testing.assert_allclose(safety_radii(r.path, scene, FLY), r.safety_radii, atol=1e-9)
    i = int(np.argmax(np.linalg.norm(np.diff(r.path, axis=0), axis=1)))
    a, b = r.path[i], r.path[i + 1]
    d = (b - a) / np.linalg.norm(b - a)
    side = np.cross(d, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    centre = (a + b) / 2 + (100.0 + 90.0) * side
    o = scene.obstacles
    moved = replace(o, sphere_centers=np.vstack([o.sphere_centers[1:], centre]),
                    sphere_radii=np.append(o.sphere_radii[1:], 100.0))
    R = safety_radii(r.path, moved, FLY)
    assert R[i] <= 70.0 + 1e-6 and R[i] >= min(70.0, r.safety_radii[i]) - 0.1
    assert R[i] == pytest.approx(70.0, abs=0.1)
    assert not blocked(r.path, replace(scene, obstacles=moved), 0, 0.0, params=FLY)
    with pytest.raises(ValueError):
        safety_radii(r.path[:1], moved, FLY)


@pytest.mark.parametrize("reference", [False, True], ids=["kernel", "numpy"])
def test_leg_rule_decides_connect_and_goal(reference: bool) -> None:
    """With R_t = 400 m an edge from a node with a direction must be >= 177.4 m and the
    last leg >= 88.7 m; the paper's defaults accept the same short edges."""
    base = make_scene("simple", 0)
    scene = replace(base, obstacles=ObstacleSet(ground_z=0.0))
    problem = Problem.from_scene(scene, start=[500.0, 500.0, 300.0], goal=[900.0, 500.0, 300.0],
                                 velocity=[1.0, 0.0, 0.0])
    near = np.array([[600.0, 500.0, 300.0]])  # 100 m ahead of the root
    far = np.array([[850.0, 500.0, 300.0]])  # 350 m ahead, 50 m before the goal
    for params, short_ok in ((PARAMS, True), (FLY, False)):
        tree = Tree(problem, params, reference=reference)
        assert (tree.extend_first(near) is not None) is short_ok
        tree.reset()
        hit = tree.extend_first(far)
        assert hit is not None
        assert (tree.try_goal(hit[1]) is not None) is short_ok
    # From a root without a direction only the end-leg rule applies: 100 m >= 88.7 m.
    bare = Problem.from_scene(scene, start=[500.0, 500.0, 300.0], goal=[900.0, 500.0, 300.0])
    tree = Tree(bare, FLY, reference=reference)
    assert tree.extend_first(near) is not None
    tree.reset()
    assert tree.extend_first(np.array([[560.0, 500.0, 300.0]])) is None  # 60 m < 88.7 m


def test_climb_flattened_proposals_lie_between_the_sample_and_the_reference_line() -> None:
    """ClimbFlattened: z' = z_ref + tan(gamma) (z - z_ref), x and y unchanged, NaN kept."""
    from gcs.planning.samplers import ClimbFlattened

    class Fixed:
        def __init__(self, X: np.ndarray) -> None:
            self.X = X

        def propose(self, tree: Tree, state: SampleState, rng: np.random.Generator,
                    count: int) -> np.ndarray:
            return self.X.copy()

    problem = Problem.from_scene(make_scene("simple", 0))
    tree = Tree(problem, FLY)
    rng = np.random.default_rng(2)
    X = rng.uniform(problem.bounds_min, problem.bounds_max, (50, 3))
    X[::7] = np.nan
    f = math.tan(math.radians(10.0))
    out = ClimbFlattened(inner=Fixed(X), factor=f, m=5).propose(tree, SampleState(ellipsoid=None),
                                                               rng, 50)
    ok = ~np.isnan(X[:, 0])
    assert np.all(np.isnan(out[~ok]))
    np.testing.assert_array_equal(out[ok, :2], X[ok, :2])
    c, g = problem.start, problem.goal
    s = np.clip((X[ok, :2] - c[:2]) @ (g[:2] - c[:2]) / np.sum((g[:2] - c[:2]) ** 2), 0, 1)
    z_ref = c[2] + (g[2] - c[2]) * s
    np.testing.assert_allclose(out[ok, 2] - z_ref, f * (X[ok, 2] - z_ref), atol=1e-9)


def _side_sphere(pos: np.ndarray, u: np.ndarray, along: float, left: float,
                 radius: float) -> tuple[np.ndarray, float]:
    """A sphere centred ``along`` m ahead of ``pos`` on the course ``u`` (horizontal unit)
    and ``left`` m to its left."""
    n = np.array([-u[1], u[0], 0.0])
    return pos + along * u + left * n, radius


def _with_sphere(scene: Scene, centre: np.ndarray, radius: float) -> Scene:
    o = scene.obstacles
    return replace(scene, obstacles=replace(o, sphere_centers=np.vstack([o.sphere_centers,
                                                                         centre]),
                                            sphere_radii=np.append(o.sphere_radii, radius)))


def _exact(scene: Scene, a: np.ndarray, b: np.ndarray, params: PlannerParams) -> float:
    tol = params.clearance_tol_m
    return float(segment_clearance(a[None], b[None], scene.obstacles, tol_m=tol)[0] - tol)


@pytest.mark.parametrize("env", ["simple", "general", "complex"])
def test_a_leader_inside_the_margin_replans_with_the_margin_from_the_root_on(env: str) -> None:
    """FINDING 4: a leader 60 m from a sphere (r_safe 50 <= 60 < r_safe + margin 70), the
    sphere behind-left of it (centre 100 m behind, 240 m left, radius 200: clearance
    sqrt(100^2 + 240^2) - 200 = 60 m at the leader, 83 m at the lead-in's knee 50 m
    ahead). plan()/the old rule refuse that start; plan_from_state accepts it: the lead-in
    keeps >= r_safe (its last R_t tan(12.5 deg) = 88.7 m >= 70 m), every later edge keeps
    >= 70 m (exact numpy segment clearance and dense points, recomputed here), R of the
    lead-in is clip(d - 20, 50, 200) = 50. 3 of 4 free states must plan (as in the
    lead-in test: the goal is ahead, the added sphere is behind)."""
    speed = 100.0
    lead = FLY.lead_in_m(speed)
    t_max = FLY.tangent_m(FLY.theta_max_rad)
    req = FLY.required_clearance_m
    found = 0
    for seed in range(4):
        base = make_scene(env, seed)
        pos = _free_starts(base, 1, seed)[0]
        tg = base.goal - pos
        u = np.array([tg[0], tg[1], 0.0]) / np.linalg.norm(tg[:2])
        centre, radius = _side_sphere(pos, u, -100.0, 240.0, 200.0)
        scene = _with_sphere(base, centre, radius)
        c0 = float(point_clearance(pos[None], scene.obstacles)[0])
        assert FLY.r_safe_m <= c0 < req and c0 == pytest.approx(60.0, abs=0.01)
        with pytest.raises(StartBlockedError):  # the tree itself still needs the margin
            plan(Problem.from_scene(scene, start=pos, velocity=u), FLY, algorithm="improved",
                 rng=np.random.default_rng(seed))
        r = plan_from_state(scene, position=pos, velocity=speed * u, params=FLY,
                            rng=np.random.default_rng(seed), clock=time.perf_counter)
        if not r.ok:
            assert r.path.shape == (0, 3)
            continue
        found += 1
        path = r.path
        np.testing.assert_allclose(path[0], pos)
        np.testing.assert_allclose(path[1], pos + lead * u, atol=1e-9)
        d_lead = _exact(scene, path[0], path[1], FLY)
        assert FLY.r_safe_m <= d_lead < req  # the case this test is about
        assert _exact(scene, path[1] - t_max * u, path[1], FLY) >= req
        tol = FLY.clearance_tol_m
        after = segment_clearance(path[1:-1], path[2:], scene.obstacles, tol_m=tol) - tol
        assert np.all(after >= req - 1e-9), after
        s = np.linspace(0, 1, 300)[:, None]
        for a, b in zip(path[1:-1], path[2:], strict=True):
            assert point_clearance(a + s * (b - a), scene.obstacles).min() >= req - 1e-6
        assert r.safety_radii[0] == pytest.approx(FLY.r_safe_m)  # clip(60 - 20, 50, 200)
        np.testing.assert_allclose(r.safety_radii, safety_radii(path, scene, FLY), atol=1e-9)
        whole = Problem.from_scene(scene, start=pos, velocity=u)
        for reference in (False, True):
            rep = evaluate_path(path, whole, FLY, reference=reference)
            assert rep.valid, rep.problems
        # The same path judged as a first plan (no velocity): leg 0 needs the margin.
        first = evaluate_path(path, Problem.from_scene(scene, start=pos), FLY)
        assert not first.valid and any("segments [0]" in p for p in first.problems)
    assert found >= 3, (env, found)


def test_a_leader_below_r_safe_or_without_room_for_its_fillet_is_refused() -> None:
    """Below r_safe (45 m): StartBlockedError with the clearance; without a lead-in (R_t =
    0, no latency) the tree is rooted at the position, so 60 m < 70 m is refused too; a
    sphere beside the lead-in's last 88.7 m (60 m from it at 100 m ahead; the straight
    first 50 m keep >= 64.8 m) is ``lead_in_blocked``."""
    base = make_scene("simple", 0)
    pos = np.array([1000.0, 1000.0, 300.0])
    u = np.array([1.0, 0.0, 0.0])
    rng = np.random.default_rng(0)
    near = _with_sphere(base, *_side_sphere(pos, u, -100.0, math.sqrt(245.0**2 - 100.0**2),
                                            200.0))
    with pytest.raises(StartBlockedError) as exc:
        plan_from_state(near, position=pos, velocity=100.0 * u, params=FLY, rng=rng)
    assert exc.value.clearance_m == pytest.approx(45.0, abs=0.01)
    assert exc.value.r_safe_m == FLY.r_safe_m
    inside = _with_sphere(base, *_side_sphere(pos, u, -100.0, 240.0, 200.0))
    bare = replace(FLY, turn_radius_m=0.0, lead_in_latency_s=0.0)
    with pytest.raises(StartBlockedError) as exc:
        plan_from_state(inside, position=pos, velocity=100.0 * u, params=bare, rng=rng)
    assert exc.value.r_safe_m == bare.required_clearance_m
    ahead = _with_sphere(base, *_side_sphere(pos, u, 100.0, 260.0, 200.0))
    assert _exact(ahead, pos, pos + 50.0 * u, FLY) >= 64.0
    assert lead_in(ahead, pos, 100.0 * u, FLY) is None
    r = plan_from_state(ahead, position=pos, velocity=100.0 * u, params=FLY, rng=rng)
    assert r.status is PlanStatus.LEAD_IN_BLOCKED


@pytest.mark.parametrize("reference", [False, True], ids=["kernel", "numpy"])
def test_evaluate_path_checks_a_lead_in_at_r_safe_and_its_fillet_with_the_margin(
        reference: bool) -> None:
    """Path start -> A (300 m along the velocity) -> goal (1000 m, 20 deg left at A), R_t =
    400 m, margin 20. Sphere 1 (behind-left of the start, clearance 60 m at the start):
    valid as a lead-in (leg 0 >= r_safe), invalid as a first plan or when leg 0 turns 5
    deg off the velocity (then it needs 70 m); R_0 = clip(d_0 - 20, 50, 200). Sphere 2
    (radius 20, 80 m right of leg 0 at 50 m before A: 60 m from leg 0, 74 m from A and
    leg 1): inside the fillet's tangent R_t tan(10 deg) = 70.5 m before A, so invalid;
    with leg 1 straight on (no fillet) valid."""
    pos = np.array([1000.0, 1000.0, 300.0])
    u = np.array([1.0, 0.0, 0.0])
    a = pos + 300.0 * u
    h = math.radians(20.0)
    goal = a + 1000.0 * np.array([math.cos(h), math.sin(h), 0.0])
    box_min, box_max = np.zeros(3), np.array([2500.0, 2500.0, 1000.0])

    def problem(centre: np.ndarray, radius: float, direction: np.ndarray | None,
                end: np.ndarray = goal) -> Problem:
        o = ObstacleSet(sphere_centers=centre[None], sphere_radii=np.array([radius]),
                        ground_z=0.0)
        return Problem(start=pos, goal=end, obstacles=o, bounds_min=box_min,
                       bounds_max=box_max, initial_direction=direction)

    path = np.vstack([pos, a, goal])
    c1, r1 = _side_sphere(pos, u, -100.0, 240.0, 200.0)
    rep = evaluate_path(path, problem(c1, r1, u), FLY, reference=reference)
    assert rep.valid, rep.problems
    assert 59.9 <= rep.clearances_m[0] <= 60.0
    assert rep.safety_radii_m[0] == pytest.approx(
        np.clip(rep.clearances_m[0] - 20.0, 50.0, 200.0))
    assert not evaluate_path(path, problem(c1, r1, None), FLY, reference=reference).valid
    off = np.array([math.cos(math.radians(5.0)), math.sin(math.radians(5.0)), 0.0])
    bad = evaluate_path(path, problem(c1, r1, off), FLY, reference=reference)
    assert not bad.valid and any("segments [0]" in p for p in bad.problems)
    c2, r2 = _side_sphere(a, u, -50.0, -80.0, 20.0)
    rep2 = evaluate_path(path, problem(c2, r2, u), FLY, reference=reference)
    assert not rep2.valid and any("fillet" in p for p in rep2.problems), rep2.problems
    assert rep2.clearances_m[1] >= FLY.required_clearance_m  # leg 1 itself is clear
    straight_goal = a + 1000.0 * u
    straight = np.vstack([pos, a, straight_goal])
    rep3 = evaluate_path(straight, problem(c2, r2, u, straight_goal), FLY,
                         reference=reference)
    assert rep3.valid, rep3.problems
    # A single leg straight along the velocity is the goal leg: it needs the margin.
    one = evaluate_path(np.vstack([pos, straight_goal]), problem(c1, r1, u, straight_goal),
                        FLY, reference=reference)
    assert not one.valid
