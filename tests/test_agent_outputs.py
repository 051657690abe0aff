"""Pure mapping of track commands to each output's numbers (agent/outputs.py), and the pure
role cores and degraded policy (agent/roles.py)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent import guidance, outputs
from agent.config import AIRFRAME_PRESETS
from agent.estimator import EstimatorGains
from agent.formation import REF_DIM, SpacingLimits, make_reference
from agent.law import LawGains
from agent.outputs import TrackCmd
from agent.roles import (
    DegradedPolicy,
    FollowerCore,
    Heard,
    LeaderCore,
    OwnState,
    guidance_params_for,
    track_state,
)
from agent.topology import Topology
from tests.test_guidance import fly_leader, flyable_path

angles = st.floats(-math.pi, math.pi)
speeds = st.floats(1.0, 200.0)
gammas = st.floats(-1.2, 1.2)


def test_ned_and_heading_conventions() -> None:
    # flying north (chi = 90 deg) is heading 0, east (chi = 0) is heading 90 (SPEC §2)
    assert outputs.heading_deg_from_chi(math.pi / 2) == pytest.approx(0.0, abs=1e-9)
    assert outputs.heading_deg_from_chi(0.0) == pytest.approx(90.0)
    assert outputs.heading_deg_from_chi(-math.pi / 2) == pytest.approx(180.0)
    assert outputs.heading_deg_from_chi(math.pi) == pytest.approx(270.0)
    assert outputs.yaw_from_chi(0.0) == pytest.approx(math.pi / 2)
    v = outputs.velocity_enu(TrackCmd(10.0, 0.0, math.pi / 2))  # north
    np.testing.assert_allclose(v, [0.0, 10.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(outputs.enu_to_ned(np.array([1.0, 2.0, 3.0])), [2.0, 1.0, -3.0])


@given(speeds, gammas, angles)
def test_velocity_setpoint_is_eq2_in_ned(v: float, g: float, c: float) -> None:
    sp = outputs.velocity_setpoint(TrackCmd(v, g, c), np.array([0.5, -1.0, 0.2]))
    n, e, d = sp.velocity_ned_m_s
    assert math.hypot(math.hypot(n, e), d) == pytest.approx(v)
    assert -d == pytest.approx(v * math.sin(g), abs=1e-9)
    if math.cos(g) > 1e-3:
        assert math.atan2(n, e) == pytest.approx(c, abs=1e-6) or abs(
            abs(math.atan2(n, e) - c) - 2 * math.pi) < 1e-6
    np.testing.assert_allclose(sp.acceleration_ned_m_s2, [-1.0, 0.5, -0.2])
    assert sp.type_mask == 2055  # velocity + acceleration + yaw; position, yaw rate ignored
    assert outputs.velocity_setpoint(TrackCmd(v, g, c), None).type_mask == 3527


@given(speeds, st.floats(-0.5, 0.5), angles)
@settings(max_examples=200)
def test_px4_point_ahead_lies_on_the_commanded_track(v: float, g: float, c: float) -> None:
    r = np.array([120.0, -40.0, 80.0])
    p = outputs.Px4PlaneParams()
    sp = outputs.px4_plane_setpoint(TrackCmd(v, g, c), r, p)
    d = sp.position_enu_m - r
    ahead = max(v * p.lookahead_s, p.min_lookahead_m)
    assert math.hypot(d[0], d[1]) == pytest.approx(ahead)
    # the path through the point along the velocity passes through the vehicle: no
    # cross-track error, so PX4's path controller flies course chi^c
    vel_enu = outputs.ned_to_enu(sp.velocity_ned_m_s)
    cross = d[0] * vel_enu[1] - d[1] * vel_enu[0]
    assert abs(cross) <= 1e-9 * max(1.0, ahead * v)
    assert d[2] == pytest.approx(p.altitude_lead_s * v * math.sin(g))
    assert sp.type_mask == 3520  # position + velocity; no acceleration, yaw, yaw rate


def test_px4_trim_airspeed_channel() -> None:
    cmd = TrackCmd(14.0, 0.0, 0.0)
    assert outputs.px4_trim_airspeed(cmd, v_min_m_s=10, v_max_m_s=20) == 14.0
    assert outputs.px4_trim_airspeed(cmd, v_min_m_s=10, v_max_m_s=20,
                                     airspeed_minus_groundspeed_m_s=3.0) == 17.0
    assert outputs.px4_trim_airspeed(TrackCmd(40.0, 0.0, 0.0), v_min_m_s=10,
                                     v_max_m_s=20) == 20.0
    assert outputs.px4_trim_airspeed(TrackCmd(3.0, 0.0, 0.0), v_min_m_s=10,
                                     v_max_m_s=20) == 10.0


def test_ardupilot_plane_targets() -> None:
    p = outputs.ArduPlaneParams()
    af = AIRFRAME_PRESETS["arduplane-sitl"]
    w = math.radians(af.turn_rate_max_deg_s)
    climb = TrackCmd(25.0, math.radians(5.0), math.pi / 2)
    tg = outputs.ardupilot_plane_targets(climb, altitude_rel_m=100.0, v_min_m_s=20,
                                         v_max_m_s=30, turn_rate_max_rad_s=w, params=p)
    assert tg.heading_deg == pytest.approx(0.0, abs=1e-9)  # north
    assert tg.airspeed_m_s == pytest.approx(25.0 * math.cos(math.radians(5)))
    assert tg.altitude_rel_m == pytest.approx(100.0 + 3.0 * 25.0 * math.sin(math.radians(5)))
    # the lateral limit turns at the airframe's rate at v_max (p3 = 0 barely turns)
    assert tg.lateral_accel_m_s2 == pytest.approx(30.0 * w)
    assert tg.lateral_accel_m_s2 >= p.lateral_accel_min_m_s2 > 0
    # the band clips, and the altitude never becomes ArduPlane's 0 / -1 "no change" values
    low = outputs.ardupilot_plane_targets(TrackCmd(5.0, -0.5, 0.0), altitude_rel_m=0.5,
                                          v_min_m_s=20, v_max_m_s=30, turn_rate_max_rad_s=w,
                                          params=p)
    assert low.airspeed_m_s == 20.0 and low.altitude_rel_m >= 1.0
    a_max = outputs.lateral_accel_for_turn_rate(100.0, 1.0, p)
    assert a_max == pytest.approx(outputs.G_M_S2)


def test_ardupilot_plane_lateral_limit_is_the_autopilots_bank_limit() -> None:
    # ArduPlane GUIDED banks at most min(atan(p3 / g), ROLL_LIMIT_DEG): the agent sends
    # v_max omega_max clipped to g tan(ROLL_LIMIT_DEG) once read (g: 45 deg before)
    p = outputs.ArduPlaneParams()
    af = AIRFRAME_PRESETS["paper-100"]
    w = math.radians(af.turn_rate_max_deg_s)
    a70 = outputs.lateral_accel_max_for_roll_limit(70.0)
    assert a70 == pytest.approx(9.80665 * math.tan(math.radians(70.0)))
    # the guidance's 0.25 rad/s at 100 m/s needs 25 m/s^2 (68.6 deg): 70 deg allows it
    assert a70 >= 100.0 * 0.25 > outputs.G_M_S2
    cmd = TrackCmd(100.0, 0.0, 0.0)
    tg = outputs.ardupilot_plane_targets(cmd, altitude_rel_m=150.0, v_min_m_s=40,
                                         v_max_m_s=160, turn_rate_max_rad_s=w, params=p,
                                         lateral_accel_max_m_s2=a70)
    assert tg.lateral_accel_m_s2 == pytest.approx(a70)
    unknown = outputs.ardupilot_plane_targets(cmd, altitude_rel_m=150.0, v_min_m_s=40,
                                              v_max_m_s=160, turn_rate_max_rad_s=w, params=p)
    assert unknown.lateral_accel_m_s2 == pytest.approx(outputs.G_M_S2)
    slow = outputs.lateral_accel_for_turn_rate(10.0, 0.2, p, a70)
    assert slow == pytest.approx(2.0)  # below the limit: the airframe's turn
    assert outputs.lateral_accel_max_for_roll_limit(95.0) == pytest.approx(
        outputs.lateral_accel_max_for_roll_limit(89.0))
    with pytest.raises(ValueError, match="finite"):
        outputs.lateral_accel_max_for_roll_limit(math.nan)


@pytest.mark.parametrize("bad", [TrackCmd(math.nan, 0, 0), TrackCmd(10, 0, math.inf),
                                 TrackCmd(0.0, 0, 0), TrackCmd(10, 1.6, 0)])
def test_bad_commands_are_refused(bad: TrackCmd) -> None:
    with pytest.raises(ValueError):
        outputs.velocity_setpoint(bad, None)
    with pytest.raises(ValueError):
        outputs.px4_plane_setpoint(bad, np.zeros(3), outputs.Px4PlaneParams())


def test_resend_rule() -> None:
    r = outputs.Resend(deadband=1.0, keepalive_s=2.0, min_interval_s=0.1, circular=True)
    assert r.due(10.0, None, None, 0.0)
    assert not r.due(10.5, 10.0, 0.0, 0.5)      # inside the deadband
    assert r.due(11.5, 10.0, 0.0, 0.5)          # beyond it
    assert not r.due(30.0, 10.0, 0.0, 0.05)     # rate limit
    assert r.due(10.0, 10.0, 0.0, 2.0)          # keep-alive
    assert not r.due(359.5, 0.2, 0.0, 0.5)      # 0.7 deg across north: inside
    assert outputs.angle_diff_deg(359.0, 1.0) == pytest.approx(2.0)


# ------------------------------------------------------------------------ roles


def _own(t: float, r: list[float], v: list[float]) -> OwnState:
    return OwnState(t=t, position_m=np.array(r, float), velocity_m_s=np.array(v, float))


@pytest.mark.parametrize("preset", sorted(AIRFRAME_PRESETS))
def test_guidance_params_fit_every_preset(preset: str) -> None:
    af = AIRFRAME_PRESETS[preset]
    g = guidance_params_for(af.to_params(), af.cruise_m_s, af.climb_rate_max_m_s, 0.05)
    assert g.turn_rate_max_rad_s <= af.to_params().chi_rate_max_rad_s
    assert g.cruise_speed_m_s * math.sin(g.gamma_max_rad) <= af.climb_rate_max_m_s + 1e-9
    assert g.gamma_max_rad < af.to_params().gamma_max_rad


BOUND_PRESETS = sorted(
    name for name, af in AIRFRAME_PRESETS.items()
    if abs(1.0 / af.c2_per_s - 1.0 / af.c3_per_s) <= 0.02
)
"""Presets within the bound's lag precondition: the guidance has one response lag (1/c3 +
dt/2) for both angle channels, and track_bound_m assumes each channel's lag within
lag_error_s = 20 ms of it, i.e. |1/c2 - 1/c3| <= 20 ms (arduplane-sitl's 1 s vs 2 s is not)."""


@pytest.mark.parametrize("preset", BOUND_PRESETS)
def test_airframe_scaled_leader_stays_within_its_track_bound(preset: str) -> None:
    """The airframe-scaled guidance flown by the preset's own dynamics (eq. 1-3, commands
    held for the agent's 50 ms period) on random flyable paths (leg rule at its R_t, S-turns,
    minimum legs) stays within track_bound_m of its own params and reaches the end."""
    af = AIRFRAME_PRESETS[preset]
    airframe, dt = af.to_params(), 0.05
    g = guidance_params_for(airframe, af.cruise_m_s, af.climb_rate_max_m_s, dt)
    bound = guidance.track_bound_m(g, dt_control_s=dt)
    for seed in range(4):
        pts = flyable_path(np.random.default_rng(seed), g, 4)
        path = guidance.Polyline.of(pts)
        d0 = path.dirs[0]
        x0 = np.array([*pts[0], g.cruise_speed_m_s, math.asin(d0[2]), math.atan2(d0[1], d0[0])])
        _, _, xs, state = fly_leader(path, x0, path.length / g.cruise_speed_m_s + 60.0, g, dt=dt,
                                     substeps=2, airframe=airframe, stop_at_end=True)
        assert guidance.finished(state)
        assert path.distance(xs[:, :3]).max() <= bound, (preset, seed)


def test_leader_switches_plans_without_a_jump() -> None:
    af = AIRFRAME_PRESETS["arduplane-sitl"]
    core = LeaderCore(airframe=af.to_params(), cruise_m_s=24.0, climb_rate_max_m_s=4.8,
                      spacing=SpacingLimits(d_min_m=25, d_max_m=60, rate_max_m_s=3,
                                            accel_max_m_s2=1), dt_control_s=0.05,
                      plan_timeout_s=30.0)
    own = _own(0.0, [0, 0, 100], [24, 0, 0])
    assert core.fresh(0.0) == (False, "no plan")
    assert core.offer_plan(3, np.array([[0, 0, 100], [5000, 0, 100]]), np.array([100.0]), own)
    assert not core.offer_plan(2, np.array([[0, 0, 100], [0, 5000, 100]]), np.array([100.0]),
                               own)  # older ids are ignored
    prev = None
    x = np.array([0.0, 0, 100])
    for k in range(200):
        t = k * 0.05
        if k == 100:
            assert core.offer_plan(4, np.array([x, x + [3000, 1500, 0]]), np.array([50.0]),
                                   _own(t, list(x), [24, 0, 0]))
        out = core.step(_own(t, list(x), [24, 0, 0]))
        assert out.rho is not None and out.rho.shape == (REF_DIM,)
        if prev is not None:  # bounded command steps, across the switch too
            assert abs(out.cmd[2] - prev[2]) <= 0.35 * 0.05 + 1e-9
        prev = out.cmd
        x = x + 0.05 * np.array([24.0, 0, 0])
    assert core.plan_id == 4
    # the spacing follows the look-ahead schedule of plan 4 (R / 2 = 25 m), smoothly
    assert core.schedule is not None
    assert core.d_goal == core.schedule.target(core.state.progress_m, 24.0) == 25.0
    assert 25.0 <= out.rho[12] <= 60.0


def test_leader_publishes_the_spacing_schedule_it_flies() -> None:
    """The (from_m, levels) the Formation message carries are the leader's look-ahead
    schedule: R / 2 per segment (200 / 50 / 200 m -> 100 / 25 / 100), narrowed so that the
    change from rest is complete (at cruise speed) before the slot extent reaches the
    narrow segment's fillet, widened only once the formation is past its far fillet; and
    the leader's target at every progress is the published level."""
    af = AIRFRAME_PRESETS["paper-100"]
    limits = SpacingLimits()
    core = LeaderCore(airframe=af.to_params(), cruise_m_s=100.0, climb_rate_max_m_s=50.0,
                      spacing=limits, dt_control_s=0.02, plan_timeout_s=30.0)
    path = np.array([[0, 0, 150], [3000, 0, 150], [6000, 600, 150], [9000, 0, 150]], float)
    assert core.offer_plan(1, path, np.array([200.0, 50.0, 200.0]),
                           _own(0.0, [0, 0, 150], [100, 0, 0]))
    from_m, levels = core.spacing_steps()
    assert levels.tolist() == [100.0, 25.0, 100.0] and from_m.shape == (2,)
    cum = guidance.Polyline.of(path).cum
    tangent = guidance.Track.of(guidance.Polyline.of(path), core.params.turn_radius_m).tangent
    # v T(75 m): a minimum-jerk change from rest within the rate and acceleration limits
    change_m = 100.0 * max(1.875 * 75.0 / limits.rate_max_m_s,
                           math.sqrt(5.774 * 75.0 / limits.accel_max_m_s2))
    assert from_m[0] + change_m <= cum[1] - tangent[1] - 100.0  # slot extent E = 1
    assert from_m[1] >= cum[2] + tangent[2] + 25.0
    for s in np.linspace(-500.0, cum[-1] + 500.0, 400):
        k = int(np.searchsorted(from_m, s, side="right"))
        assert core.schedule is not None
        assert core.schedule.target(float(s), 100.0) == levels[k]


def test_follower_paper_and_distributed_agree_with_exact_inputs() -> None:
    af = AIRFRAME_PRESETS["paper-100"].to_params()
    topo = Topology.of([[0, 0], [1, 0]], [1, 0])
    slots = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    rho = make_reference(np.array([0.0, 0, 100]), np.array([100.0, 0, 0]), np.zeros(3),
                         np.zeros(3), (50.0, 0.0, 0.0))
    own = _own(1.0, [-10, -40, 95], [95, 3, 0])
    kw = dict(topology=topo, slots=slots, gains=LawGains(), estimator_gains=EstimatorGains(),
              airframe=af, dt_control_s=0.02, leader_timeout_s=1.0, neighbour_timeout_s=1.0)
    paper = FollowerCore(index=0, law_mode="paper", **kw)  # type: ignore[arg-type]
    dist = FollowerCore(index=0, law_mode="distributed", **kw)  # type: ignore[arg-type]
    heard = Heard(rho, 1.0, 7)
    a = paper.step(own, heard, {})
    b = dist.step(own, heard, {})
    np.testing.assert_allclose(a.u, b.u, atol=1e-9)
    np.testing.assert_allclose(a.cmd, b.cmd, atol=1e-9)
    assert b.estimate is not None and b.plan_id == 7
    # the slot is 50 m to the right of the leader (O_r: Y_r to the right = -north)
    assert a.slot_error_m == pytest.approx(float(np.linalg.norm([-10, 10, -5])), abs=1e-6)
    # follower 1 hears only follower 0: fresh only while follower 0's estimate is fresh
    f1 = FollowerCore(index=1, law_mode="distributed", **kw)  # type: ignore[arg-type]
    assert f1.fresh(5.0, heard, {})[0] is False  # it does not hear the leader
    assert f1.fresh(5.0, None, {0: Heard(rho, 4.5, 7)})[0] is True
    assert f1.fresh(5.0, None, {0: Heard(rho, 3.0, 7)})[0] is False


def test_followers_in_a_cycle_do_not_keep_a_dead_leaders_estimate_alive() -> None:
    """Followers 0 and 1 hear each other (A a cycle), only follower 0 hears the leader; the
    leader falls silent at t = 1 s. Each follower relays its estimate every step, stamped
    fresh, with the newest leader sample behind it (``leader_time_s``). Both must turn
    stale once that leader information is older than leader_s + neighbour_s (2 s: at
    t = 3 s, a step of slack), not keep each other fresh for ever — a bench mission's
    followers did for 50 s, extrapolating the estimate until they flew into the ground.
    Follower 0 loses the leader itself at 1 + leader_s but still takes follower 1's
    estimate until then."""
    af = AIRFRAME_PRESETS["paper-100"].to_params()
    topo = Topology.of([[0, 1], [1, 0]], [1, 0])
    slots = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    kw = dict(topology=topo, slots=slots, gains=LawGains(), estimator_gains=EstimatorGains(),
              airframe=af, dt_control_s=0.02, leader_timeout_s=1.0, neighbour_timeout_s=1.0)
    fs = [FollowerCore(index=i, law_mode="distributed", **kw)  # type: ignore[arg-type]
          for i in range(2)]

    def rho_at(t: float) -> np.ndarray:
        return make_reference(np.array([100.0 * t, 0, 100]), np.array([100.0, 0, 0]),
                              np.zeros(3), np.zeros(3), (50.0, 0.0, 0.0))

    relayed: dict[int, Heard] = {}
    stale_at: dict[int, float] = {}
    leader = None
    for k in range(1, 300):
        t = 0.02 * k
        if t <= 1.0:
            leader = Heard(rho_at(t), t, 1)
        for i, f in enumerate(fs):
            nb = {1 - i: relayed[1 - i]} if 1 - i in relayed else {}
            ok, _ = f.fresh(t, leader if i == 0 else None, nb)
            if not ok:
                stale_at.setdefault(i, t)
                relayed.pop(i, None)  # an unhealthy follower stops relaying
                continue
            own = _own(t, [100.0 * t, -50.0 if i == 0 else 50.0, 100], [100, 0, 0])
            out = f.step(own, leader if i == 0 else None, nb)
            assert out.estimate is not None
            relayed[i] = Heard(out.estimate, t, out.plan_id, out.leader_info_t)
    assert set(stale_at) == {0, 1}, stale_at
    assert all(2.0 < t_s <= 3.02 for t_s in stale_at.values()), stale_at


def test_degraded_policy_hold_then_loiter_then_recover() -> None:
    pol = DegradedPolicy(hold_s=10.0)
    own = _own(0.0, [0, 0, 120], [0, 20, 0])
    assert pol.update(True, "", own) == ("ok", "ok")
    assert pol.update(False, "leader rho stale", own) == ("ok", "hold")
    assert pol.hold_course_rad == pytest.approx(math.pi / 2)
    assert pol.hold_altitude_m == 120.0
    af = AIRFRAME_PRESETS["arduplane-sitl"]
    cmd = pol.hold_command(_own(5.0, [0, 100, 110], [0, 20, 0]), 24.0, af.to_params(), 4.8)
    assert cmd[0] == 24.0 and cmd[2] == pytest.approx(math.pi / 2) and cmd[1] > 0  # climb back
    assert pol.update(False, "x", _own(9.9, [0, 0, 120], [0, 20, 0]))[1] == "hold"
    assert pol.update(False, "x", _own(10.0, [0, 0, 120], [0, 20, 0]))[1] == "loiter"
    assert pol.update(True, "", _own(12.0, [0, 0, 120], [0, 20, 0])) == ("loiter", "ok")


def test_track_state_inverts_eq2() -> None:
    V = track_state(outputs.velocity_enu(TrackCmd(30.0, 0.1, -2.0)))
    np.testing.assert_allclose(V, [30.0, 0.1, -2.0], atol=1e-12)


def test_altitude_targets_come_from_the_role_when_given() -> None:
    # slot 10 m above, climbing at 1 m/s, lead 3 s: ask for 13 m more
    assert outputs.altitude_change(110.0, 1.0, 100.0, 3.0) == pytest.approx(13.0)
    p = outputs.ArduPlaneParams()
    climbing = TrackCmd(24.0, 0.2, 0.0)  # gamma^c alone would ask for 3 * 24 sin 0.2 m more
    tg = outputs.ardupilot_plane_targets(climbing, altitude_rel_m=100.0, v_min_m_s=20,
                                         v_max_m_s=30, turn_rate_max_rad_s=0.2, params=p,
                                         altitude_change_m=0.0)
    assert tg.altitude_rel_m == 100.0  # on the slot's altitude: hold it, whatever gamma is
    sp = outputs.px4_plane_setpoint(climbing, np.array([0.0, 0.0, 50.0]),
                                    outputs.Px4PlaneParams(), altitude_change_m=-5.0)
    assert sp.position_enu_m[2] == pytest.approx(45.0)
    with pytest.raises(ValueError):
        outputs.altitude_change(math.nan, 0.0, 100.0, 3.0)


def test_follower_estimate_corrects_by_the_time_that_passed_not_the_period() -> None:
    """A step on arrival 1 ms after the last one integrates 1 ms of consensus, beta =
    kappa * 1 ms, not a whole control period (the agent steps on every arrival)."""
    af = AIRFRAME_PRESETS["paper-100"].to_params()
    topo = Topology.of([[0, 0], [1, 0]], [1, 0])
    slots = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    gains = EstimatorGains()
    f1 = FollowerCore(index=1, law_mode="distributed", topology=topo, slots=slots,
                      gains=LawGains(), estimator_gains=gains, airframe=af, dt_control_s=0.02,
                      leader_timeout_s=1.0, neighbour_timeout_s=1.0)

    def rho_at(north_m: float) -> np.ndarray:
        return make_reference(np.array([0.0, north_m, 100]), np.zeros(3), np.zeros(3),
                              np.zeros(3), (50.0, 0.0, 0.0))

    f1.step(_own(1.0, [-10, -40, 95], [95, 3, 0]), None, {0: Heard(rho_at(0.0), 1.0, 1)})
    out = f1.step(_own(1.001, [-10, -40, 95], [95, 3, 0]), None,
                  {0: Heard(rho_at(10.0), 1.001, 1)})
    assert out.estimate is not None
    moved = float(out.estimate[1])  # the estimate's north position, pulled towards 10 m
    assert moved == pytest.approx(gains.kappa_per_s * 0.001 * 10.0, rel=1e-6)


def test_ardupilot_plane_sink_reads_the_bank_limit_at_prepare() -> None:
    from agent.autopilot.sinks import ArduPlaneSink

    class _Link:
        def __init__(self, params: dict[str, tuple[float, int]]) -> None:
            self.params = params
            self.requested: list[str] = []

        def param_request(self, name: str) -> None:
            self.requested.append(name)

    sink = ArduPlaneSink(v_min_m_s=40.0, v_max_m_s=160.0, turn_rate_max_rad_s=0.6, ack_s=1.0)
    link = _Link({"ROLL_LIMIT_DEG": (70.0, 9)})
    sink.prepare(link, 0.0)  # type: ignore[arg-type]
    assert {"ROLL_LIMIT_DEG", "LIM_ROLL_CD"} <= set(link.requested)
    assert sink.lateral_accel_max(link) == pytest.approx(  # type: ignore[arg-type]
        outputs.lateral_accel_max_for_roll_limit(70.0))
    old = _Link({"LIM_ROLL_CD": (6500.0, 4)})  # before 4.5: centidegrees
    assert sink.lateral_accel_max(old) == pytest.approx(  # type: ignore[arg-type]
        outputs.lateral_accel_max_for_roll_limit(65.0))
    assert sink.lateral_accel_max(_Link({})) is None  # type: ignore[arg-type]


def test_ardupilot_heading_lead_turns_at_the_rate_eq3_asks_for() -> None:
    # ArduPlane banks P (psi - chi) and turns at g tan(bank) / v: the course sent makes that
    # the model's c3 (chi^c - chi), within the bank limit
    p = outputs.ArduPlaneParams()
    a70 = outputs.lateral_accel_max_for_roll_limit(70.0)
    for chi, dchi, v in ((0.3, 0.025, 100.0), (-3.1, -0.02, 80.0), (3.13, 0.02, 120.0)):
        psi = outputs.ardupilot_heading_lead(chi, chi + dchi, v, 10.0, a70, p)
        bank = p.heading_p_rad_per_rad * math.remainder(psi - chi, 2 * math.pi)
        assert outputs.G_M_S2 * math.tan(bank) / v == pytest.approx(10.0 * dchi, rel=1e-9)
    # beyond the bank limit: the limit's bank (70 deg), never more
    psi = outputs.ardupilot_heading_lead(0.0, 1.0, 100.0, 10.0, a70, p)
    assert p.heading_p_rad_per_rad * psi == pytest.approx(math.radians(70.0))
    assert outputs.ardupilot_heading_lead(0.5, 0.5, 100.0, 10.0, a70, p) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="finite"):
        outputs.ardupilot_heading_lead(math.nan, 0.0, 100.0, 10.0, a70, p)


def test_turn_speed_cap_flies_the_asked_curvature_within_the_bank_limit() -> None:
    a70 = outputs.lateral_accel_max_for_roll_limit(70.0)
    for v, w in ((100.0, 0.3), (160.0, 0.243), (60.0, -0.6)):
        cap = outputs.turn_speed_cap(v, w, a70)
        assert (abs(w) / v) * cap**2 == pytest.approx(a70, rel=1e-12)  # kappa v'^2 = a_max
    # on a circle of radius R (omega = v / R) the cap is sqrt(a_max R) whatever the speed:
    # the runaway's outer slot, 512 m from a 412 m turn's centre, 117 m/s at 70 deg of bank
    # (it flew 160 m/s there: 50 m/s^2 asked, 27 flown)
    for v in (124.0, 160.0):
        assert outputs.turn_speed_cap(v, v / 512.0, a70) == pytest.approx(math.sqrt(a70 * 512))
    assert outputs.turn_speed_cap(100.0, 0.0, a70) == math.inf
    with pytest.raises(ValueError, match="finite"):
        outputs.turn_speed_cap(100.0, math.nan, a70)
    p = outputs.ArduPlaneParams()
    kw = dict(altitude_rel_m=100.0, v_min_m_s=40.0, v_max_m_s=160.0, turn_rate_max_rad_s=0.6,
              params=p)
    cmd = TrackCmd(150.0, 0.0, 0.0)
    assert outputs.ardupilot_plane_targets(cmd, **kw).airspeed_m_s == 150.0  # type: ignore[arg-type]
    assert outputs.ardupilot_plane_targets(  # type: ignore[arg-type]
        cmd, speed_cap_m_s=90.0, **kw).airspeed_m_s == pytest.approx(90.0)
    with pytest.raises(ValueError, match="speed cap"):
        outputs.ardupilot_plane_targets(cmd, speed_cap_m_s=0.0, **kw)  # type: ignore[arg-type]


def test_ardupilot_plane_sink_holds_a_turning_followers_speed_not_the_leaders() -> None:
    """A follower at 100 m/s told 160 m/s and a course 0.02 rad ahead (c3 = 10: 0.2 rad/s
    wanted, a 500 m circle): the speed sent is the one that flies that circle at the bank
    limit read from the autopilot (70 deg), sqrt(27 * 500) = 116 m/s; at 0.05 rad
    (0.5 rad/s: 200 m) it would be 73 m/s, so it is its cruise, 90 m/s, never less; a
    leader's, or a follower's on a straight course, is the speed it is told."""
    from agent.autopilot.sinks import ArduPlaneSink, SinkInput

    class _Telemetry:
        velocity_enu_m_s = np.array([100.0, 0.0, 0.0])

    class _Link:
        params = {"ROLL_LIMIT_DEG": (70.0, 9)}
        telemetry = _Telemetry()

        def __init__(self) -> None:
            self.sent: dict[str, float] = {}

        def param_request(self, name: str) -> None:
            pass

        def command_int(self, command: int, **kw: Any) -> None:
            self.sent[kw["label"].split()[0]] = kw.get("p2", kw.get("z"))

    inp = SinkInput(now_s=1.0, position_enu_m=np.array([0.0, 0.0, 100.0]), relative_alt_m=100.0,
                    accel_enu_m_s2=np.zeros(3), airspeed_minus_groundspeed_m_s=0.0,
                    altitude_target_m=None, altitude_target_rate_m_s=0.0)
    a70 = outputs.lateral_accel_max_for_roll_limit(70.0)
    sent = {}
    for role, chi_c in (("follower", 0.02), ("follower", 0.05), ("leader", 0.02),
                        ("follower", 0.0)):
        sink = ArduPlaneSink(v_min_m_s=40.0, v_max_m_s=160.0, turn_rate_max_rad_s=0.6,
                             ack_s=1.0, c3_per_s=10.0,
                             turn_first_above_m_s=90.0 if role == "follower" else None)
        link = _Link()
        sink.prepare(link, 0.0)  # type: ignore[arg-type]
        sink.emit(link, TrackCmd(160.0, 0.0, chi_c), inp)  # type: ignore[arg-type]
        sent[(role, chi_c)] = (link.sent["GUIDED_CHANGE_SPEED"], sink.capped)
    assert sent[("follower", 0.02)] == (pytest.approx(math.sqrt(a70 * 500.0)), 1)
    assert sent[("follower", 0.05)] == (pytest.approx(90.0), 1)
    assert sent[("leader", 0.02)] == (160.0, 0)
    assert sent[("follower", 0.0)] == (160.0, 0)
