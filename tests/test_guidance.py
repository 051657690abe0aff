"""Leader path-following guidance: continuity, limits, convergence to the path, switching."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent import guidance
from agent.guidance import GuidanceParams, PathError, Polyline
from gcs.offline import scripted_path
from sim_vehicle import dynamics
from sim_vehicle.dynamics import Fleet


def fly_leader(
    path: Polyline,
    x0: np.ndarray,
    T: float,
    params: GuidanceParams,
    switch_at: tuple[float, Polyline] | None = None,
    dt: float = 0.02,
):
    fleet = Fleet.uniform(1)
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
        x = dynamics.step(x, cmd[None], fleet, dt)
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
    assert errs.max() < 25.0  # corner cutting at 25 deg turns with a 667 m turn radius
    # on the straight parts, away from corners, it sits on the path
    assert np.median(errs) < 1.0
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
