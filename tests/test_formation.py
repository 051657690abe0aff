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
    SpacingSchedule,
    change_duration_s,
    custom_offsets,
    make_reference,
    offsets_jet,
    shape_offsets,
)
from agent.frames import AngleJet, angles_from_kinematics, frame_jet
from agent.guidance import GuidanceParams, Polyline, Track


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


def random_plan(rng: np.random.Generator, legs: int) -> tuple[np.ndarray, np.ndarray]:
    """A path with turns <= 25 deg and legs of 40-3000 m (short ones often, so fillets are
    squeezed and the formation spans several segments), and a safety radius per segment
    (r_safe .. R'_safe and beyond, so that R/2 is clipped at both ends sometimes)."""
    pts = [np.zeros(3)]
    chi = 0.0
    for _ in range(legs):
        chi += math.radians(rng.uniform(-25, 25))
        length = rng.uniform(40, 400) if rng.random() < 0.5 else rng.uniform(400, 3000)
        pts.append(pts[-1] + length * np.array([math.cos(chi), math.sin(chi), 0.0]))
    radii = rng.choice([50.0, 60.0, 80.0, 100.0, 150.0, 200.0, 300.0], size=legs)
    return np.array(pts), radii


def fly_schedule(
    pts: np.ndarray, radii: np.ndarray, speed: float, slots: np.ndarray, dt: float = 0.02
) -> dict[str, list]:
    """The leader at constant speed along the filleted track; the spacing profile
    retargeted whenever the schedule's target changes (as the leader agent does); the
    followers on their slots d R s_i around it. Records, per step, the spacing in force and
    the R/2 of the segment (nearest to) each vehicle, and every retarget."""
    limits = SpacingLimits()
    poly = Polyline.of(pts)
    track = Track.of(poly, GuidanceParams().turn_radius_m)
    extent = float(np.linalg.norm(slots, axis=1).max())
    sched = SpacingSchedule.of(
        poly.cum, radii, limits, slot_extent=extent, tangents_m=track.tangent
    )
    half = np.clip(radii / 2, limits.d_min_m, limits.d_max_m)
    s_track, t = 0.0, 0.0
    goal = sched.target(track.polyline_progress(0.0), speed)
    prof = SpacingProfile.constant(goal, 0.0)
    out: dict[str, list] = {"d": [], "limit": [], "retargets": []}
    a = poly.points[:-1]
    seg_len = np.diff(poly.cum)
    while s_track < track.length + 300.0:
        s = track.polyline_progress(s_track)
        new = sched.target(s, speed)
        if new != goal:
            out["retargets"].append((s, goal, new, prof.evaluate(t)))
            prof = prof.retarget(t, new, limits)
            goal = new
        d = prof.evaluate(t)[0]
        p, tan, _ = track.jet(s_track)
        right = np.array([tan[1], -tan[0], 0.0]) / math.hypot(tan[0], tan[1])
        R = np.column_stack((tan, right, np.cross(tan, right)))
        pos = np.vstack((p, p + d * slots @ R.T))
        tt = np.clip(np.einsum("mij,ij->mi", pos[:, None] - a[None], poly.dirs), 0, seg_len)
        dist = np.linalg.norm(a[None] + tt[..., None] * poly.dirs[None] - pos[:, None], axis=-1)
        out["d"].append(d)
        out["limit"].append(float(half[dist.argmin(axis=1)].min()))
        s_track += speed * dt
        t = round(t + dt, 9)
    return out


@settings(max_examples=40, deadline=None)
@given(
    st.integers(min_value=0, max_value=2**31 - 1),
    st.integers(min_value=1, max_value=8),
    st.floats(60.0, 150.0),
    st.sampled_from(["diamond", "square", "wedge4", "line6"]),
)
def test_spacing_in_force_never_exceeds_half_the_radius_of_any_occupied_segment(
    seed: int, legs: int, speed: float, shape: str
) -> None:
    """Random R sequences (short segments, consecutive changes) and paths: flown at
    constant speed with the schedule, the smoothed spacing in force stays <= R/2 of the
    segment every vehicle is in, at every step; every change starts from rest."""
    rng = np.random.default_rng(seed)
    pts, radii = random_plan(rng, legs)
    n = int(shape[-1]) if shape[-1].isdigit() else 4
    slots = shape_offsets(shape.rstrip("0123456789"), n)
    out = fly_schedule(pts, radii, speed, slots)
    d, limit = np.array(out["d"]), np.array(out["limit"])
    assert (d <= limit + 1e-9).all(), float((d - limit).max())
    for _, _, _, state in out["retargets"]:
        assert abs(state[1]) < 1e-9 and abs(state[2]) < 1e-9  # from rest: no overlap


@settings(max_examples=40, deadline=None)
@given(st.integers(min_value=0, max_value=2**31 - 1), st.integers(min_value=1, max_value=8))
def test_spacing_does_not_narrow_needlessly_early(seed: int, legs: int) -> None:
    """Each narrowing starts no earlier than the worst-case need of the narrower segment i
    it is for (front slot at d_max, a change from d_max): cum_i - t_i - E d_max -
    v (T(d_max - L) + reaction), minus one control step; and it does start after the
    previous change is complete."""
    rng = np.random.default_rng(seed)
    pts, radii = random_plan(rng, legs)
    speed, limits, dt = 100.0, SpacingLimits(), 0.02
    slots = shape_offsets("diamond", 4)
    out = fly_schedule(pts, radii, speed, slots, dt)
    poly = Polyline.of(pts)
    tan = Track.of(poly, GuidanceParams().turn_radius_m).tangent
    half = np.clip(radii / 2, limits.d_min_m, limits.d_max_m)
    for s0, before, after, state in out["retargets"]:
        if after >= before:
            continue
        # the previous change is complete: the profile is at rest on the level it left
        assert state == (before, 0.0, 0.0), (s0, before, state)
        ahead = [i for i in range(len(half)) if half[i] < before and poly.cum[i + 1] > s0]
        assert ahead, "narrowed with no narrower segment ahead"
        i = ahead[0]
        T = lambda delta: change_duration_s(delta, limits)  # noqa: E731
        mid = float(half[i])
        if mid > after:
            # A step down merged with the next one (SpacingSchedule.plateaus: "a step down
            # still running at the next"): the merged change must reach segment i's level
            # by when the first step would have, so it may start earlier by the extra time
            # the bigger change takes, T(before - after) - T(before - mid).
            change = T(limits.d_max_m - mid) + T(before - after) - T(before - mid)
        else:
            change = T(limits.d_max_m - after)
        worst = limits.d_max_m + speed * (change + 0.04) + tan[i]
        assert s0 >= poly.cum[i] - worst - speed * dt - 1e-6, (s0, i, poly.cum[i], worst)


def test_narrowing_ahead_of_a_long_segment_is_exactly_the_distance_needed() -> None:
    """Long segments: the change 100 -> 25 m starts where the front vehicle (at 100 m)
    would enter the fillet of the narrow segment minus the 7.36 s the change takes at
    100 m/s and the reaction time; the widening waits until the last vehicle (at 25 m)
    has left it."""
    limits = SpacingLimits()
    cum = np.array([0.0, 3000.0, 5000.0, 9000.0])
    tangents = np.array([0.0, 80.0, 60.0, 0.0])
    sched = SpacingSchedule.of(cum, [200.0, 50.0, 200.0], limits, tangents_m=tangents)
    starts, levels = sched.plateaus(100.0)
    T = change_duration_s(75.0, limits)
    assert T == pytest.approx(math.sqrt(5.774 * 75 / 8))
    assert_allclose(levels, [100.0, 25.0, 100.0])
    assert starts[1] == pytest.approx(3000.0 - 80.0 - 100.0 - 100.0 * (T + 0.04))
    assert starts[2] == pytest.approx(5000.0 + 60.0 + 25.0)
    # a short wide stretch between two narrow ones is never widened
    sched = SpacingSchedule.of([0, 3000, 3400, 3700, 9000], [200, 50, 200, 50], limits)
    assert_allclose(sched.plateaus(100.0)[1], [100.0, 25.0])
    assert sched.target(3500.0, 100.0) == 25.0


def test_schedule_rejects_bad_input() -> None:
    limits = SpacingLimits()
    with pytest.raises(FormationError, match="cum"):
        SpacingSchedule.of([0, 100, 50], [100, 100], limits)
    with pytest.raises(FormationError, match="radii"):
        SpacingSchedule.of([0, 100], [100, 100], limits)
    with pytest.raises(FormationError, match="finite"):
        SpacingSchedule.of([0, 100], [np.nan], limits)
    sched = SpacingSchedule.of([0, 100], [100], limits)
    with pytest.raises(FormationError, match="speed"):
        sched.target(10.0, 0.0)
    with pytest.raises(FormationError, match="progress"):
        sched.target(float("nan"), 100.0)
    assert sched.target(1e9, 100.0) == 50.0  # past the end: the last segment runs on
