"""sim_vehicle.dynamics against analytic solutions, limits and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from sim_vehicle import dynamics
from sim_vehicle.dynamics import AirframeParams, Fleet


def test_wrap_angle_range_and_identity() -> None:
    a = np.linspace(-20, 20, 4001)
    w = dynamics.wrap_angle(a)
    assert (w > -math.pi).all() and (w <= math.pi).all()
    assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    assert float(dynamics.wrap_angle(-math.pi)) == pytest.approx(math.pi)
    edge = dynamics.wrap_angle(np.array([np.nextafter(math.pi, 4.0), -math.pi, 3 * math.pi]))
    assert (edge > -math.pi).all() and (edge <= math.pi).all()


def test_straight_flight_is_exact() -> None:
    fleet = Fleet.uniform(1)
    x0 = np.array([[10.0, -5.0, 100.0, 90.0, 0.1, 0.7]])
    out = dynamics.simulate(x0, x0[:, 3:].copy(), fleet, 0.01, 500)
    v = dynamics.velocity(x0)[0]
    assert_allclose(out[-1, 0, :3], x0[0, :3] + 5.0 * v, atol=1e-9)
    assert_allclose(out[-1, 0, 3:], x0[0, 3:], atol=1e-12)


def test_first_order_responses_match_the_analytic_solution() -> None:
    air = AirframeParams(c1_per_s=4.0, c2_per_s=7.0, c3_per_s=10.0)
    fleet = Fleet.of([air])
    x0 = np.array([[0.0, 0.0, 0.0, 80.0, 0.0, 0.0]])
    vc = np.array([[100.0, 0.1, 0.05]])  # small course step: turn-rate limit not hit
    out = dynamics.simulate(x0, vc, fleet, 0.01, 100)
    t = 1.0
    assert out[-1, 0, 3] == pytest.approx(100.0 - 20.0 * math.exp(-4.0 * t), abs=1e-7)
    assert out[-1, 0, 4] == pytest.approx(0.1 * (1 - math.exp(-7.0 * t)), abs=1e-9)
    assert out[-1, 0, 5] == pytest.approx(0.05 * (1 - math.exp(-10.0 * t)), abs=1e-9)


def test_course_error_takes_the_short_way_and_turn_rate_is_bounded() -> None:
    fleet = Fleet.uniform(1)
    x0 = np.array([[0.0, 0.0, 0.0, 100.0, 0.0, math.radians(170)]])
    vc = np.array([[100.0, 0.0, math.radians(-170)]])  # 20 deg to the left via 180
    out = dynamics.simulate(x0, vc, fleet, 0.01, 200)
    chi = np.unwrap(out[:, 0, 5])
    assert (np.diff(chi) >= -1e-12).all(), "turned the long way round"
    rate = np.diff(chi) / 0.01
    assert rate.max() <= fleet.chi_rate_max[0] + 1e-9
    assert float(dynamics.wrap_angle(out[-1, 0, 5] - vc[0, 2])) == pytest.approx(0.0, abs=1e-3)


def test_commands_are_clipped_to_the_airframe() -> None:
    air = AirframeParams()
    fleet = Fleet.of([air])
    x0 = np.array([[0.0, 0.0, 0.0, 100.0, 0.0, 0.0]])
    out = dynamics.simulate(x0, np.array([[500.0, 1.5, 0.0]]), fleet, 0.01, 300)
    assert out[:, 0, 3].max() <= air.v_max_m_s + 1e-9
    assert out[:, 0, 4].max() <= air.gamma_max_rad + 1e-9
    out = dynamics.simulate(x0, np.array([[0.0, -1.5, 0.0]]), fleet, 0.01, 300)
    assert out[:, 0, 3].min() >= air.v_min_m_s - 1e-9
    assert out[:, 0, 4].min() >= -air.gamma_max_rad - 1e-9


@settings(max_examples=30, deadline=None)
@given(st.integers(min_value=0, max_value=2**32 - 1))
def test_vectorised_step_equals_one_vehicle_at_a_time(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 7
    fleet = Fleet.of(
        [AirframeParams(c1_per_s=float(c), c3_per_s=float(c) + 1) for c in rng.uniform(2, 12, n)]
    )
    x = np.column_stack(
        (
            rng.normal(0, 100, (n, 3)),
            rng.uniform(50, 150, n),
            rng.uniform(-0.3, 0.3, n),
            rng.uniform(-3, 3, n),
        )
    )
    vc = np.column_stack((rng.uniform(0, 200, n), rng.uniform(-1, 1, n), rng.uniform(-4, 4, n)))
    together = dynamics.step(x, vc, fleet, 0.02)
    for i in range(n):
        one = Fleet.of(
            [AirframeParams(c1_per_s=float(fleet.c[i, 0]), c3_per_s=float(fleet.c[i, 2]))]
        )
        assert_allclose(dynamics.step(x[i : i + 1], vc[i : i + 1], one, 0.02)[0], together[i])


def test_deterministic() -> None:
    fleet = Fleet.uniform(3)
    x0 = np.array([[0, 0, 0, 100, 0, 0], [5, 5, 5, 90, 0.1, 1], [9, 9, 9, 120, -0.1, -2.0]], float)
    vc = np.array([[110, 0.1, 1.0], [80, 0, -1], [100, 0.2, 3.0]])
    a = dynamics.simulate(x0, vc, fleet, 0.01, 100)
    b = dynamics.simulate(x0, vc, fleet, 0.01, 100)
    assert np.array_equal(a, b)


def test_acceleration_matches_finite_differences_of_velocity() -> None:
    fleet = Fleet.uniform(2)
    x0 = np.array([[0, 0, 0, 100, 0.05, 0.3], [0, 0, 0, 70, -0.1, -2.0]], float)
    vc = np.array([[110, 0.1, 0.35], [75, -0.05, -1.98]])
    h = 1e-5
    v1 = dynamics.velocity(dynamics.step(x0, vc, fleet, h))
    v0 = dynamics.velocity(x0)
    assert_allclose((v1 - v0) / h, dynamics.acceleration(x0, vc, fleet), rtol=1e-3, atol=1e-3)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"c1_per_s": 0.0},
        {"c2_per_s": -1.0},
        {"v_min_m_s": 200.0},
        {"gamma_max_rad": math.pi / 2},
        {"chi_rate_max_rad_s": float("nan")},
    ],
)
def test_bad_airframe_is_rejected(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        AirframeParams(**kwargs)


def test_bad_state_or_command_is_rejected_and_changes_nothing() -> None:
    fleet = Fleet.uniform(2)
    x = np.array([[0, 0, 0, 100, 0, 0], [0, 0, 0, 100, 0, 0]], float)
    before = x.copy()
    with pytest.raises(ValueError, match="non-finite"):
        dynamics.step(x, np.array([[100, 0, 0], [np.nan, 0, 0]]), fleet, 0.01)
    with pytest.raises(ValueError, match="shape"):
        dynamics.step(x, np.zeros((3, 3)), fleet, 0.01)
    with pytest.raises(ValueError, match="dt"):
        dynamics.step(x, np.zeros((2, 3)), fleet, float("inf"))
    backwards = x.copy()
    backwards[1, 3] = -5.0
    with pytest.raises(ValueError, match="v_g >= 0"):
        dynamics.step(backwards, np.zeros((2, 3)), fleet, 0.01)
    assert np.array_equal(x, before)
