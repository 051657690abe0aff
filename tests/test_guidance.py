"""Leader path-following guidance: continuity, limits, convergence to the path, switching."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent import guidance
from agent.guidance import (
    THETA_MAX_RAD,
    GuidanceParams,
    PathError,
    Polyline,
    Track,
    track_bound_m,
    track_bound_terms,
)
from gcs.offline import scripted_path
from sim_vehicle import dynamics
from sim_vehicle.dynamics import AirframeParams, Fleet


def fly_leader(
    path: Polyline,
    x0: np.ndarray,
    T: float,
    params: GuidanceParams,
    switch_at: tuple[float, Polyline] | None = None,
    dt: float = 0.02,
    substeps: int = 1,
    airframe: AirframeParams | None = None,
    stop_at_end: bool = False,
):
    """Fly one leader with the guidance at 1/dt, ``substeps`` RK4 steps per period."""
    fleet = Fleet.uniform(1, airframe)
    x = x0[None].copy()
    state = guidance.start(path, x[0, :3], x[0, 3:], 0.0)
    cmds, xs, rates = [], [], []
    t = 0.0
    while t < T:
        if switch_at is not None and abs(t - switch_at[0]) < dt / 2:
            state = guidance.switch(state, switch_at[1], x[0, :3], plan_id=state.plan_id + 1)
        cmd, rate, state = guidance.command(state, x[0, :3], t, params)
        cmds.append(cmd)
        rates.append(rate)
        xs.append(x[0].copy())
        if stop_at_end and guidance.finished(state):
            break
        for _ in range(substeps):
            x = dynamics.step(x, cmd[None], fleet, dt / substeps)
        t = round(t + dt, 9)
    return np.array(cmds), np.array(rates), np.array(xs), state


def cross_track(path: Polyline, r: np.ndarray) -> float:
    a, b = path.points[:-1], path.points[1:]
    d = b - a
    tt = np.clip(np.einsum("ij,ij->i", r - a, d) / np.einsum("ij,ij->i", d, d), 0, 1)
    return float(np.min(np.linalg.norm(a + tt[:, None] * d - r, axis=1)))


@pytest.fixture(scope="module")
def scripted_flight():
    pts, _ = scripted_path()
    path = Polyline.of(pts)
    x0 = np.array([*pts[0], 100.0, 0.0, 0.0])
    params = GuidanceParams()
    return path, params, *fly_leader(path, x0, 95.0, params)


def test_commands_are_continuous_and_within_limits(scripted_flight) -> None:
    path, params, cmds, rates, xs, _ = scripted_flight
    dt = 0.02
    dchi = np.abs(dynamics.wrap_angle(np.diff(cmds[:, 2])))
    assert dchi.max() <= params.turn_rate_max_rad_s * dt + 1e-12
    assert np.abs(np.diff(cmds[:, 1])).max() <= params.gamma_rate_max_rad_s * dt + 1e-12
    assert np.abs(rates[:, 2]).max() <= params.turn_rate_max_rad_s + 1e-12
    assert np.abs(np.diff(rates[:, 2])).max() <= params.turn_accel_max_rad_s2 * dt + 1e-12
    assert np.abs(cmds[:, 1]).max() <= params.gamma_max_rad
    assert np.allclose(cmds[:, 0], params.cruise_speed_m_s)


def test_leader_follows_the_path_and_reaches_its_end(scripted_flight) -> None:
    path, params, cmds, rates, xs, state = scripted_flight
    end = int(np.argmax(np.linalg.norm(xs[:, :3] - path.points[-1], axis=1) < 100.0))
    assert end > 0, "never came near the end of the path"
    errs = np.array([cross_track(path, r) for r in xs[:end, :3]])
    # the scripted legs obey the leg rule (>= 2 R_t tan(12.5 deg) = 177 m), turns <= 25 deg
    assert errs.max() <= track_bound_m(params)
    # on the straight parts, away from corners, it sits on the path
    assert np.median(errs) < 0.1
    assert guidance.finished(state)
    assert np.linalg.norm(xs[-1, :3] - path.points[-1]) < 600.0


def test_projection_finds_the_arc_length_within_the_window() -> None:
    path = Polyline.of([[0, 0, 0], [1000, 0, 0], [1000, 1000, 0]])
    # beside the second segment, 300 m along it
    assert path.project(np.array([1030.0, 300.0, 0.0]), 0.0, 5000.0) == pytest.approx(1300.0)
    # the same point, searching only the first 600 m: the nearest point in the window
    assert path.project(np.array([1030.0, 300.0, 0.0]), 0.0, 600.0) == pytest.approx(600.0)
    # past the end the last segment runs on
    assert path.project(np.array([1000.0, 1500.0, 0.0]), 1900.0, 1000.0) == pytest.approx(2500.0)
    # a point behind the progress does not pull it back
    assert path.project(np.array([100.0, 0.0, 0.0]), 800.0, 500.0) == pytest.approx(800.0)


def test_switching_to_a_new_path_has_no_jump() -> None:
    old = Polyline.of([[0, 0, 100], [5000, 0, 100]])
    new = Polyline.of([[1500, 0, 100], [3000, 800, 100], [6000, 800, 100]])
    params = GuidanceParams()
    x0 = np.array([0.0, 0.0, 100.0, 100.0, 0.0, 0.0])
    cmds, rates, xs, state = fly_leader(old, x0, 40.0, params, switch_at=(15.0, new))
    assert state.plan_id == 1
    dchi = np.abs(dynamics.wrap_angle(np.diff(cmds[:, 2])))
    assert dchi.max() <= params.turn_rate_max_rad_s * 0.02 + 1e-12
    assert cross_track(new, xs[-1, :3]) < 2.0
    with pytest.raises(PathError, match="not newer"):
        guidance.switch(state, new, xs[-1, :3], plan_id=1)


@pytest.mark.parametrize(
    "points",
    [[[0, 0, 0]], [[0, 0, 0], [0, 0, 0]], [[0, 0], [1, 1]], [[0, 0, 0], [np.nan, 1, 1]], "abc"],
)
def test_bad_paths_are_rejected(points: object) -> None:
    with pytest.raises(PathError):
        Polyline.of(points)


def test_bad_params_and_inputs_are_rejected() -> None:
    with pytest.raises(PathError):
        GuidanceParams(cruise_speed_m_s=-1.0)
    with pytest.raises(PathError):
        GuidanceParams(gamma_max_rad=2.0)
    path = Polyline.of([[0, 0, 0], [100, 0, 0]])
    state = guidance.start(path, np.zeros(3), np.array([100.0, 0, 0]), 0.0)
    with pytest.raises(PathError, match="finite"):
        guidance.command(state, np.array([np.nan, 0, 0]), 0.1, GuidanceParams())
    with pytest.raises(PathError, match="backwards"):
        guidance.command(state, np.zeros(3), -1.0, GuidanceParams())
    assert math.isfinite(guidance.command(state, np.zeros(3), 0.0, GuidanceParams())[0][2])


@pytest.mark.parametrize("omega", [0.05, 0.25, 0.6])
def test_scaling_to_a_turn_rate_keeps_the_turn_entry_shape(omega: float) -> None:
    """at_turn_rate scales the turn settings together: R_t = v_c / omega', the entry's
    durations omega_n / alpha_n and alpha_n / j_n unchanged (l1, l2 unchanged at one v_c),
    the rest untouched; the result passes the validation (accel maxima >= 2 alpha_n)."""
    base = GuidanceParams()
    g = base.at_turn_rate(omega)
    assert g.turn_radius_m == pytest.approx(base.cruise_speed_m_s / omega, rel=1e-12)
    assert g.smoothing_length_m == pytest.approx(base.smoothing_length_m, rel=1e-12)
    assert g.jerk_smoothing_length_m == pytest.approx(base.jerk_smoothing_length_m, rel=1e-12)
    assert g.turn_accel_max_rad_s2 >= 2.0 * g.turn_accel_nominal_rad_s2
    assert g.gamma_max_rad == base.gamma_max_rad and g.bandwidth_rad_s == base.bandwidth_rad_s
    for bad in (0.0, -0.1, math.nan, math.inf):
        with pytest.raises(PathError):
            base.at_turn_rate(bad)


@settings(max_examples=25, deadline=None)
@given(
    st.integers(min_value=0, max_value=2**31 - 1),
    st.floats(40.0, 160.0),
    st.floats(-0.5, 0.5),
    st.floats(-math.pi, math.pi),
)
def test_commands_within_limits_for_random_paths_and_states(
    seed: int, v0: float, gamma0: float, chi0: float
) -> None:
    """Random polylines with turns <= 25 deg, random leader states: every command and rate
    stays within the guidance limits, and the course command moves continuously."""
    rng = np.random.default_rng(seed)
    pts = [rng.uniform(-500, 500, 3)]
    heading, climb = rng.uniform(-math.pi, math.pi), 0.0
    for _ in range(4):
        heading += math.radians(rng.uniform(-20, 20))
        climb = float(np.clip(climb + math.radians(rng.uniform(-5, 5)), -0.2, 0.2))
        d = np.array(
            [
                math.cos(climb) * math.cos(heading),
                math.cos(climb) * math.sin(heading),
                math.sin(climb),
            ]
        )
        pts.append(pts[-1] + rng.uniform(400, 1500) * d)
    path = Polyline.of(pts)
    params = GuidanceParams()
    x0 = np.array([*(pts[0] + rng.normal(0, 100, 3)), v0, gamma0, chi0])
    cmds, rates, xs, _ = fly_leader(path, x0, 20.0, params)
    assert np.isfinite(cmds).all() and np.isfinite(rates).all()
    assert np.abs(cmds[:, 1]).max() <= params.gamma_max_rad + 1e-12
    assert np.abs(rates[:, 2]).max() <= params.turn_rate_max_rad_s + 1e-12
    assert np.abs(rates[:, 1]).max() <= params.gamma_rate_max_rad_s + 1e-12
    assert np.abs(rates[:, 0]).max() <= params.speed_accel_max_m_s2 + 1e-12
    dchi = np.abs(dynamics.wrap_angle(np.diff(cmds[:, 2])))
    assert dchi.max() <= params.turn_rate_max_rad_s * 0.02 + 1e-12


def test_turning_back_on_itself_is_rejected() -> None:
    with pytest.raises(PathError, match="turns back"):
        Polyline.of([[0, 0, 0], [100, 0, 0], [50, 0, 0]])


def _direction(chi: float, gamma: float) -> np.ndarray:
    return np.array(
        [math.cos(gamma) * math.cos(chi), math.cos(gamma) * math.sin(chi), math.sin(gamma)]
    )


def test_track_is_the_filleted_polyline() -> None:
    """Legs and arcs join with continuous position and tangent; each arc has radius R_t and
    cuts the corner by R_t (1 - cos(theta/2)) (its midpoint's distance to the legs)."""
    params = GuidanceParams()
    r_t = params.turn_radius_m
    th = THETA_MAX_RAD
    tan_len = r_t * math.tan(th / 2)
    d = [_direction(0.0, 0.0), _direction(th, 0.0), _direction(th, math.radians(8.0))]
    lengths = [tan_len, 2 * tan_len + 1.0, tan_len + 1.0]  # the leg rule, just
    pts = [np.zeros(3)]
    for length, di in zip(lengths, d, strict=True):
        pts.append(pts[-1] + length * di)
    pl = Polyline.of(pts)
    track = Track.of(pl, r_t)
    assert_allclose = np.testing.assert_allclose
    assert_allclose(track.arc_r, r_t)
    assert_allclose(track.tangent[1:-1], r_t * np.tan(pl.turn_angles() / 2))
    boundaries = np.concatenate((track.arc_s0, track.leg_s0[1:]))
    for b in boundaries:
        p0, t0, _ = track.jet(b - 1e-6)
        p1, t1, _ = track.jet(b + 1e-6)
        assert np.linalg.norm(p1 - p0) < 1e-5 and np.linalg.norm(t1 - t0) < 1e-6
    mid = track.arc_s0[0] + 0.5 * track.arc_r[0] * track.arc_theta[0]
    cut = float(pl.distance(track.jet(mid)[0][None])[0])
    assert cut == pytest.approx(track_bound_terms(params)["corner_cut_m"], rel=1e-9)
    # the track's progress maps onto the polyline's, monotonically, ends to ends
    ss = np.linspace(-50, track.length + 50, 400)
    mapped = np.array([track.polyline_progress(x) for x in ss])
    assert (np.diff(mapped) > 0).all()
    assert track.polyline_progress(track.length) == pytest.approx(pl.length)
    # a leg too short for both fillets scales them down (smaller radius, outside the rule)
    short = Track.of(Polyline.of([pts[0], pts[1], pts[1] + 100.0 * d[1], pts[3]]), r_t)
    assert (short.arc_r < r_t).all()
    assert short.tangent[1] + short.tangent[2] == pytest.approx(100.0)


def flyable_path(rng: np.random.Generator, params: GuidanceParams, legs: int) -> np.ndarray:
    """A random path that obeys the leg rule: turns (3D) <= theta_max, interior legs
    >= 2 R_t tan(theta_max/2), the last >= R_t tan(theta_max/2), the first (a lead-in)
    >= R_t tan(theta_max/2) + the smoothing half-width (l1 + l2)/2, climbs and descents
    within gamma_max - gamma_inf; lengths often exactly the minimum, S-turns included."""
    tan_len = params.turn_radius_m * math.tan(THETA_MAX_RAD / 2)
    g_lim = params.gamma_max_rad - params.vertical_approach_angle_rad
    chi, gam = rng.uniform(-math.pi, math.pi), rng.uniform(-g_lim, g_lim)
    dirs = [_direction(chi, gam)]
    while len(dirs) < legs:
        c2 = chi + rng.choice([-1.0, 1.0]) * rng.uniform(0.7, 1.0) * THETA_MAX_RAD
        if rng.random() < 0.3:
            c2 = chi + rng.uniform(-THETA_MAX_RAD, THETA_MAX_RAD)
        g2 = float(np.clip(gam + rng.uniform(-THETA_MAX_RAD, THETA_MAX_RAD), -g_lim, g_lim))
        d2 = _direction(c2, g2)
        if float(d2 @ dirs[-1]) >= math.cos(THETA_MAX_RAD):
            chi, gam = c2, g2
            dirs.append(d2)
    pts = [rng.uniform(-1000, 1000, 3)]
    for i, d in enumerate(dirs):
        minimum = tan_len if i == legs - 1 else 2 * tan_len
        if i == 0:
            minimum = tan_len + params.smoothing_half_width_m
        length = minimum if rng.random() < 0.4 else rng.uniform(minimum, 4 * minimum)
        pts.append(pts[-1] + length * d)
    return np.array(pts)


@settings(max_examples=30, deadline=None)
@given(
    st.integers(min_value=0, max_value=2**31 - 1),
    st.integers(min_value=2, max_value=6),
    st.floats(1 / 0.12, 1 / 0.08),
)
def test_flown_track_stays_within_the_documented_bound(seed: int, legs: int, c3: float) -> None:
    """The real dynamics (eq. 1-3, c3 with 1/c3 within 20 ms of the guidance's lag
    assumption, commands held at 50 Hz, 2 RK4 substeps as gcs/offline.py) fly random flyable
    paths from their start with their direction: the flown trajectory never leaves the
    documented bound around the polyline (derived a priori, see track_bound_m), and the
    leader reaches the end."""
    rng = np.random.default_rng(seed)
    params = GuidanceParams()
    pts = flyable_path(rng, params, legs)
    path = Polyline.of(pts)
    d0 = path.dirs[0]
    x0 = np.array([*pts[0], params.cruise_speed_m_s, math.asin(d0[2]), math.atan2(d0[1], d0[0])])
    airframe = AirframeParams(c3_per_s=c3, c2_per_s=c3)
    T = path.length / params.cruise_speed_m_s + 30.0
    cmds, rates, xs, state = fly_leader(
        path, x0, T, params, substeps=2, airframe=airframe, stop_at_end=True
    )
    assert guidance.finished(state)
    dist = path.distance(xs[:, :3])
    assert dist.max() <= track_bound_m(params)
    assert np.abs(rates[:, 2]).max() <= params.turn_rate_max_rad_s + 1e-12


def test_climbs_and_descents_follow_the_path_vertically() -> None:
    """Level, a 10 deg climb, a 10 deg descent (a 20 deg vertical bend), level. A vertical
    bend is a fillet in the vertical plane: the vertical error e_v (from the smoothed track)
    stays within the bound's tracking terms (lag + second order), and it has settled
    (< 0.1 m) before the feed-forward turns for the next vertex (the loop's bandwidth is
    0.4 1/s: e^-(0.4 * 8 s) < 5 %)."""
    params = GuidanceParams()
    legs = [(0.0, 800.0), (math.radians(10), 1200.0), (math.radians(-10), 1200.0), (0.0, 1200.0)]
    pts = [np.array([0.0, 0.0, 300.0])]
    for g, length in legs:
        pts.append(pts[-1] + length * _direction(0.3, g))
    path = Polyline.of(pts)
    fleet = Fleet.uniform(1)
    x = np.array([[*pts[0], params.cruise_speed_m_s, 0.0, 0.3]])
    state = guidance.start(path, x[0, :3], x[0, 3:], 0.0)
    t, rows = 0.0, []
    while not guidance.finished(state):
        cmd, _, state = guidance.command(state, x[0, :3], t, params)
        rows.append((state.progress_m, *state.errors, cmd[1], *x[0, :3]))
        for _ in range(2):
            x = dynamics.step(x, cmd[None], fleet, 0.01)
        t = round(t + 0.02, 9)
    out = np.array(rows)
    terms = track_bound_terms(params)
    assert path.distance(out[:, 4:7]).max() <= track_bound_m(params)
    assert np.abs(out[:, 1]).max() < 1e-6  # no horizontal error in a vertical plane
    assert np.abs(out[:, 2]).max() <= terms["lag_m"] + terms["margin_m"]
    track = Track.of(path, params.turn_radius_m)
    for k, end in enumerate(path.cum[1:], start=1):
        # before the feed-forward starts turning for the next vertex
        last = end - track.tangent[k] - params.smoothing_half_width_m
        settled = (out[:, 0] > last - 250.0) & (out[:, 0] < last)
        assert settled.sum() > 50
        assert np.abs(out[settled, 2]).max() < 0.1
    assert np.abs(out[:, 3]).max() <= math.radians(10) + params.vertical_approach_angle_rad


@pytest.mark.parametrize("radius", [200.0, 50.0])
def test_followers_fly_minimum_leg_s_turns_without_saturating(radius: float) -> None:
    """The worst flyable geometry for the followers, S-turns of 25 deg with the shortest legs
    the rule allows (177 m: the curvature reverses within the smoothing length), flown by the
    diamond at d_FR = 100 m and 25 m in both law modes (gcs/offline.py, 50 Hz, 2 RK4
    substeps): after the join-up no follower command saturates (speed band, gamma, turn
    rate), and the vehicles keep the 10 m separation."""
    from gcs.offline import OfflineScenario, fly  # the offline flight wires the cores

    params = GuidanceParams()
    leg = 2 * params.turn_radius_m * math.tan(THETA_MAX_RAD / 2)
    pts, chi = [np.array([50.0, 50.0, 150.0])], 0.0
    for turn, length in zip([0, 25, -25, 25, -25], [2500, leg, leg, leg, 1500], strict=True):
        chi += math.radians(turn)
        pts.append(pts[-1] + length * _direction(chi, 0.0))
    sc = OfflineScenario(path=np.array(pts), safety_radii=np.full(5, radius))
    air = AirframeParams()
    step_max = air.chi_rate_max_rad_s / air.c3_per_s
    for mode in ("paper", "distributed"):
        log = fly(sc, mode)
        after = log.t > 10.0  # table 1's join-up saturates, by design, in the first seconds
        vc, x = log.vc[after, 1:], log.x[after, 1:]
        assert vc[..., 0].min() > air.v_min_m_s and vc[..., 0].max() < air.v_max_m_s
        assert np.abs(vc[..., 1]).max() < air.gamma_max_rad
        assert np.abs(dynamics.wrap_angle(vc[..., 2] - x[..., 5])).max() < step_max - 1e-9
        pos = log.x[:, :, :3]
        dist = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
        assert dist[:, *np.triu_indices(5, 1)].min() >= 10.0


def test_track_projection_is_forward_only_within_its_window() -> None:
    """The nearest point of the filleted track, searched in [s_lo, s_hi]: beside the second
    leg it finds that leg, a window that ends before it stops at the window's end, a point
    behind the window does not pull progress back, and both extensions run on."""
    pl = Polyline.of(
        [[0, 0, 0], [1000, 0, 0], [1000 + 1000 * math.cos(0.4), 1000 * math.sin(0.4), 0]]
    )
    track = Track.of(pl, 400.0)
    beside = pl.points[1] + 600.0 * pl.dirs[1] + 30.0 * np.array([-math.sin(0.4), math.cos(0.4), 0])
    s = track.project(beside, -math.inf, math.inf)
    assert track.polyline_progress(s) == pytest.approx(1600.0, abs=1e-6)
    assert track.project(beside, 0.0, 500.0) == pytest.approx(500.0)
    assert track.project(np.array([100.0, 5.0, 0.0]), 800.0, 1300.0) == pytest.approx(800.0)
    assert track.project(np.array([-300.0, 2.0, 0.0]), -math.inf, math.inf) == pytest.approx(-300.0)
    far = pl.points[-1] + 500.0 * pl.dirs[-1]
    assert track.project(far, 0.0, math.inf) == pytest.approx(track.length + 500.0)


def test_bound_terms_sum_to_the_bound_and_bad_arguments_are_refused() -> None:
    params = GuidanceParams()
    terms = track_bound_terms(params)
    assert sum(terms.values()) == pytest.approx(track_bound_m(params))
    assert params.turn_radius_m == pytest.approx(400.0)
    # the module docstring's figures, by hand from its closed forms (R_t 400 m, l1 167 m,
    # l2 100 m, theta_max 25 deg, dtau 20 ms, dt 20 ms)
    documented = {"corner_cut_m": 9.48, "smoothing_m": 3.94, "lag_m": 0.87,
                  "discretisation_m": 0.03, "margin_m": 0.72}
    assert terms == pytest.approx(documented, abs=0.006)
    assert track_bound_m(params) == pytest.approx(15.04, abs=0.006)
    # a tighter turn rate: a smaller radius, a smaller corner cut
    tight = GuidanceParams(turn_rate_nominal_rad_s=0.3)
    assert track_bound_terms(tight)["corner_cut_m"] < terms["corner_cut_m"]
    with pytest.raises(PathError):
        track_bound_m(params, theta_max_rad=2.0)
    with pytest.raises(PathError):
        track_bound_m(params, lag_error_s=-1.0)
    with pytest.raises(PathError, match="turn_rate_max"):
        GuidanceParams(turn_rate_max_rad_s=0.2)
    with pytest.raises(PathError, match="S-turns"):
        GuidanceParams(turn_accel_max_rad_s2=0.2)


@pytest.mark.parametrize("gap_s", [0.5, 2.0, 7.0])
def test_a_stalled_loop_gap_is_integrated_in_sub_steps_without_overshoot(gap_s: float) -> None:
    """A copter leader starting from the hover (command speed 0) whose loop stalls: one
    call over the whole gap must bring the speed command towards cruise as the filter does
    in small steps, never past the limits (one explicit step of w dt >> 1 once gave -7 m/s
    after a stall and killed the agent)."""
    from agent.config import AIRFRAME_PRESETS
    from agent.roles import guidance_params_for

    af = AIRFRAME_PRESETS["copter"]
    params = guidance_params_for(af.to_params(), af.cruise_m_s, 3.0, 0.02)
    path = Polyline.of(np.array([[0.0, 0, 50], [2000.0, 0, 50]]))
    state = guidance.start(path, np.array([0.0, 0, 50]), np.array([0.0, 0.0, 0.0]), 0.0)
    cmd, _, one = guidance.command(state, np.array([0.0, 0, 50]), gap_s, params)
    small = state
    for k in range(1, int(round(gap_s / 0.01)) + 1):
        ref, _, small = guidance.command(small, np.array([0.0, 0, 50]), k * 0.01, params)
    assert 0.0 <= cmd[0] <= params.cruise_speed_m_s + 1e-6, cmd
    assert abs(cmd[0] - ref[0]) <= 0.1 * params.cruise_speed_m_s, (cmd, ref)
    assert one.t == gap_s
