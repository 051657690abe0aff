"""Formation geometry: O_r frame, shapes, spacing smoothing, delta and its derivatives."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from agent.formation import (
    FormationError,
    SpacingLimits,
    SpacingProfile,
    custom_offsets,
    make_reference,
    offsets_jet,
    shape_offsets,
)
from agent.frames import AngleJet, angles_from_kinematics, frame_jet


def helix(t: float, radius: float = 800.0, w: float = 0.12, climb: float = 6.0):
    """Leader on a climbing turn: exact position, velocity, acceleration and jerk."""
    c, s = math.cos(w * t), math.sin(w * t)
    r = np.array([radius * c, radius * s, climb * t])
    v = np.array([-radius * w * s, radius * w * c, climb])
    a = np.array([-radius * w * w * c, -radius * w * w * s, 0.0])
    j = np.array([radius * w**3 * s, -radius * w**3 * c, 0.0])
    return r, v, a, j


def test_frame_is_right_handed_with_z_down_and_y_right() -> None:
    z = np.zeros(1)
    R = frame_jet(AngleJet(z, z, z, z, z, z)).R[0]  # flying east, level
    assert_allclose(R[:, 0], [1, 0, 0], atol=1e-15)  # X forward (east)
    assert_allclose(R[:, 1], [0, -1, 0], atol=1e-15)  # Y right (south)
    assert_allclose(R[:, 2], [0, 0, -1], atol=1e-15)  # Z down
    g, c = np.array([0.3]), np.array([2.0])
    R = frame_jet(AngleJet(g, z, z, c, z, z)).R[0]
    assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert R[2, 2] < 0  # Z points down
    assert abs(R[2, 1]) < 1e-15  # Y horizontal


@settings(max_examples=40, deadline=None)
@given(
    st.floats(0.0, 100.0),
    st.floats(-0.6, 0.6),
    st.floats(-3.0, 3.0),
)
def test_angle_and_frame_jets_match_finite_differences(
    t: float, climb: float, phase: float
) -> None:
    def jets(tt: float):
        r, v, a, j = helix(tt + phase * 10, climb=climb * 100)
        ang = angles_from_kinematics(v[None], a[None], j[None])
        return ang, frame_jet(ang)

    h = 1e-4
    ang, fr = jets(t)
    angp, frp = jets(t + h)
    angm, frm = jets(t - h)
    assert ang.chi_dot[0] == pytest.approx(
        math.remainder(angp.chi[0] - angm.chi[0], 2 * math.pi) / (2 * h), rel=1e-5, abs=1e-8
    )
    assert ang.gamma_dot[0] == pytest.approx((angp.gamma[0] - angm.gamma[0]) / (2 * h), abs=1e-7)
    assert ang.chi_ddot[0] == pytest.approx((angp.chi_dot[0] - angm.chi_dot[0]) / (2 * h), abs=1e-6)
    assert_allclose(fr.R_dot[0], (frp.R[0] - frm.R[0]) / (2 * h), atol=1e-6)
    assert_allclose(fr.R_ddot[0], (frp.R_dot[0] - frm.R_dot[0]) / (2 * h), atol=1e-6)


def test_offsets_jet_matches_finite_differences_through_a_spacing_change() -> None:
    limits = SpacingLimits()
    prof = SpacingProfile.constant(100.0).retarget(1.0, 25.0, limits)
    slots = shape_offsets("diamond", 4)

    def delta(t: float):
        r, v, a, j = helix(t)
        return offsets_jet(make_reference(r, v, a, j, prof.evaluate(t)), slots)

    h = 1e-4
    for t in (0.5, 2.0, 3.7, 6.0):
        d0, dp, dm = delta(t), delta(t + h), delta(t - h)
        assert_allclose(d0.delta_dot, (dp.delta - dm.delta) / (2 * h), atol=1e-5)
        assert_allclose(d0.delta_ddot, (dp.delta_dot - dm.delta_dot) / (2 * h), atol=1e-4)
        d = prof.evaluate(t)[0]
        assert_allclose(np.linalg.norm(d0.delta, axis=1), d, rtol=1e-12)


def test_per_follower_references_equal_a_shared_reference() -> None:
    r, v, a, j = helix(3.0)
    rho = make_reference(r, v, a, j, (60.0, 2.0, -0.5))
    slots = shape_offsets("wedge", 6)
    shared = offsets_jet(rho, slots)
    each = offsets_jet(np.tile(rho, (6, 1)), slots)
    for x, y in zip(shared, each, strict=True):
        assert_allclose(x, y, atol=1e-12)


def test_shapes() -> None:
    diamond = shape_offsets("diamond", 4)
    assert_allclose(np.linalg.norm(diamond, axis=1), 1.0)
    assert_allclose(diamond.sum(axis=0), 0.0, atol=1e-15)  # leader in the middle
    sq = shape_offsets("square", 4)
    assert_allclose(np.linalg.norm(sq, axis=1), 1.0)
    wedge = shape_offsets("wedge", 5)
    assert (wedge[:, 0] < 0).all()  # all behind the leader
    line = shape_offsets("line", 6)
    assert_allclose(line[:, 0], 0.0)
    assert len({tuple(p) for p in line}) == 6
    with pytest.raises(FormationError, match="4 slots"):
        shape_offsets("diamond", 5)
    with pytest.raises(FormationError, match="unknown shape"):
        shape_offsets("circle", 4)


def test_custom_offsets_validation() -> None:
    ok = custom_offsets([[0, 1, 0], [0, -1, 0]], 2)
    assert ok.shape == (2, 3)
    with pytest.raises(FormationError, match="shape"):
        custom_offsets([[0, 1, 0]], 2)
    with pytest.raises(FormationError, match="finite"):
        custom_offsets([[0, np.inf, 0], [1, 0, 0]], 2)
    with pytest.raises(FormationError, match="on the leader"):
        custom_offsets([[0, 0, 0], [1, 0, 0]], 2)
    with pytest.raises(FormationError, match="share"):
        custom_offsets([[1, 0, 0], [1, 0, 0]], 2)


def test_spacing_change_is_smooth_bounded_and_reaches_the_target() -> None:
    limits = SpacingLimits()
    prof = SpacingProfile.constant(100.0).retarget(10.0, 25.0, limits)
    ts = np.linspace(0, 30, 30001)
    vals = np.array([prof.evaluate(t) for t in ts])
    assert vals[0, 0] == 100.0 and vals[-1, 0] == 25.0
    assert prof.duration < 10.0
    assert np.abs(vals[:, 1]).max() <= limits.rate_max_m_s + 1e-6
    assert np.abs(vals[:, 2]).max() <= limits.accel_max_m_s2 + 1e-6
    assert np.abs(np.diff(vals[:, 0])).max() <= limits.rate_max_m_s * 1e-3 + 1e-9  # continuous
    assert np.abs(np.diff(vals[:, 2])).max() < 0.05  # d'' continuous too (jerk < 50)


def test_retarget_mid_change_keeps_state_continuous_and_clips_to_limits() -> None:
    limits = SpacingLimits()
    prof = SpacingProfile.constant(100.0).retarget(0.0, 25.0, limits)
    before = prof.evaluate(3.0)
    prof2 = prof.retarget(3.0, 500.0, limits)  # clipped to d_max
    assert prof2.target == limits.d_max_m
    assert_allclose(prof2.evaluate(3.0), before, atol=1e-9)
    assert prof2.evaluate(3.0 + prof2.duration + 1) == (limits.d_max_m, 0.0, 0.0)
    with pytest.raises(FormationError):
        prof.retarget(3.0, float("nan"), limits)
    with pytest.raises(FormationError):
        prof.evaluate(float("nan"))
    with pytest.raises(FormationError):
        prof.retarget(float("inf"), 50.0, limits)
    with pytest.raises(FormationError):
        SpacingLimits(d_min_m=80.0, d_max_m=50.0)
