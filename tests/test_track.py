"""Track-layer conversion (21): W^-1, singularity guard, saturation, kinematic jets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from agent.track import (
    SingularityGuard,
    hold_gain,
    kinematic_jet,
    track_command,
    w_inverse_apply,
    w_matrix,
)
from sim_vehicle import dynamics
from sim_vehicle.dynamics import AirframeParams, Fleet

GUARD = SingularityGuard()
finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(1.0, 300.0),
    st.floats(-1.4, 1.4),
    st.floats(-10.0, 10.0),
    st.tuples(finite, finite, finite),
)
def test_w_inverse_round_trip(v: float, g: float, c: float, u: tuple[float, float, float]) -> None:
    V = np.array([[v, g, c]])
    U = np.array([u])
    W = w_matrix(V)
    # |det W| = v^2 cos(gamma) (the sign is negative in this column order)
    assert np.linalg.det(W[0]) == pytest.approx(-v * v * math.cos(g), rel=1e-9)
    assert_allclose(W[0] @ w_inverse_apply(V, U, GUARD)[0], U[0], rtol=1e-9, atol=1e-6)
    assert_allclose(
        w_inverse_apply(V, U, GUARD)[0], np.linalg.solve(W[0], U[0]), rtol=1e-7, atol=1e-7
    )


def test_singularity_guard_keeps_the_inverse_finite() -> None:
    U = np.array([[3.0, -4.0, 5.0]] * 3)
    V = np.array([[0.0, 0.0, 0.0], [100.0, math.pi / 2, 1.0], [0.0, -math.pi / 2, -2.0]])
    out = w_inverse_apply(V, U, GUARD)
    assert np.isfinite(out).all()
    # At the guard the inverse equals W^-1 of the guarded state.
    Vg = np.array([[GUARD.v_floor_m_s, GUARD.gamma_guard_rad, 1.0]])
    assert_allclose(
        w_matrix(Vg)[0] @ w_inverse_apply(np.array([[0.5, 1.55, 1.0]]), U[:1], GUARD)[0],
        U[0],
        rtol=1e-9,
    )
    cmd = track_command(V, U, Fleet.uniform(3), GUARD)
    assert np.isfinite(cmd.vc).all()


def test_exact_conversion_realises_the_acceleration() -> None:
    fleet = Fleet.uniform(1)
    x = np.array([[0.0, 0.0, 0.0, 100.0, 0.05, 0.4]])
    U = np.array([[2.0, -1.5, 0.8]])
    cmd = track_command(x[:, 3:], U, fleet, GUARD)
    assert not cmd.saturated.any()
    assert_allclose(dynamics.acceleration(x, cmd.vc, fleet), U, atol=1e-9)


def test_hold_gain_makes_the_mean_rate_exact_over_the_hold() -> None:
    fleet = Fleet.uniform(1)
    x = np.array([[0.0, 0.0, 0.0, 100.0, 0.0, 0.0]])
    U = np.array([[3.0, 0.0, 0.0]])  # along track: pure speed change
    dt = 0.05
    cmd = track_command(x[:, 3:], U, fleet, GUARD, gain=hold_gain(fleet, dt))
    x1 = dynamics.simulate(x, cmd.vc, fleet, dt / 50, 50)[-1]
    assert (x1[0, 3] - 100.0) / dt == pytest.approx(3.0, rel=1e-6)
    assert_allclose(hold_gain(fleet, 0.0), fleet.c)
    with pytest.raises(ValueError):
        hold_gain(fleet, -1.0)


def test_saturation_flags_and_limits() -> None:
    air = AirframeParams()
    fleet = Fleet.of([air] * 3)
    V = np.array([[100.0, 0.0, 0.0], [100.0, 0.0, 0.0], [100.0, 0.0, 3.1]])
    U = np.array([[1e4, 0.0, 0.0], [0.0, 0.0, -1e4], [0.0, -1e4, 0.0]])
    cmd = track_command(V, U, fleet, GUARD)
    assert cmd.vc[0, 0] == air.v_max_m_s and cmd.saturated[0, 0]
    assert cmd.vc[1, 1] == -air.gamma_max_rad and cmd.saturated[1, 1]
    assert cmd.saturated[2, 2]
    step = air.chi_rate_max_rad_s / air.c3_per_s
    assert abs(float(dynamics.wrap_angle(cmd.vc[2, 2] - V[2, 2]))) == pytest.approx(step)
    assert -math.pi < cmd.vc[0, 2] <= math.pi


def test_non_finite_input_is_refused() -> None:
    with pytest.raises(ValueError, match="non-finite"):
        track_command(
            np.array([[100.0, 0.0, 0.0]]), np.array([[np.nan, 0, 0]]), Fleet.uniform(1), GUARD
        )


@settings(max_examples=300, deadline=None)
@given(
    st.floats(0.0, 400.0),
    st.floats(-1.5707, 1.5707),
    st.floats(-50.0, 50.0),
    st.tuples(finite, finite, finite),
)
@pytest.mark.parametrize("hold_s", [0.0, 0.02, 0.1])
def test_commands_stay_within_limits_for_any_state(
    hold_s: float, v: float, g: float, c: float, u: tuple[float, float, float]
) -> None:
    air = AirframeParams()
    fleet = Fleet.of([air])
    V = np.array([[v, g, c]])
    cmd = track_command(V, np.array([u]), fleet, GUARD, gain=hold_gain(fleet, hold_s))
    vc = cmd.vc[0]
    assert np.isfinite(vc).all()
    assert air.v_min_m_s <= vc[0] <= air.v_max_m_s
    assert abs(vc[1]) <= air.gamma_max_rad
    assert -math.pi < vc[2] <= math.pi
    turn = abs(float(dynamics.wrap_angle(vc[2] - c))) * air.c3_per_s
    assert turn <= air.chi_rate_max_rad_s + 1e-9


def test_kinematic_jet_matches_the_dynamics() -> None:
    fleet = Fleet.uniform(1)
    x = np.array([[0.0, 0.0, 0.0, 90.0, 0.1, 1.0]])
    vc = np.array([[100.0, 0.15, 1.05]])
    vdot = dynamics.track_rates(x, vc, fleet)
    vddot = -fleet.c * vdot  # commands held
    v, a, j = kinematic_jet(x[:, 3:], vdot, vddot)
    assert_allclose(v, dynamics.velocity(x), atol=1e-12)
    assert_allclose(a, dynamics.acceleration(x, vc, fleet), atol=1e-9)
    h = 1e-5
    xp = dynamics.step(x, vc, fleet, h)
    ap = dynamics.acceleration(xp, vc, fleet)
    assert_allclose((ap - a) / h, j, rtol=1e-3, atol=1e-3)
