"""Consensus law (13): Lyapunov decrease (16) with the ideal model, paper vs distributed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from agent import estimator
from agent.formation import REF_DIM, SpacingLimits, SpacingProfile, make_reference, shape_offsets
from agent.law import LawGains, local_law, lyapunov, paper_law
from agent.topology import Topology
from agent.track import kinematic_jet
from sim_vehicle.dynamics import PAPER_TABLE1, velocity


def leader_jet(t: float) -> tuple[np.ndarray, ...]:
    """Leader: straight at 100 m/s from table 1's UAV0, then a climbing turn from t = 4 s.

    Smooth (C3) course rate ramp so the jerk is exact.
    """
    w_max, t0, ramp = 0.1, 4.0, 2.0

    # course rate w(t): 0, smooth ramp to w_max, then constant; chi = integral of w.
    def w(tt: float) -> tuple[float, float, float]:
        if tt <= t0:
            return 0.0, 0.0, 0.0
        s = min((tt - t0) / ramp, 1.0)
        if s >= 1.0:
            return w_max, 0.0, 0.0
        return w_max * (3 * s**2 - 2 * s**3), w_max * (6 * s - 6 * s**2) / ramp, 0.0

    # chi = integral of w: closed form of the smoothstep ramp
    if t <= t0:
        chi = 0.0
    elif t <= t0 + ramp:
        sr = (t - t0) / ramp
        chi = w_max * ramp * (sr**3 - sr**4 / 2)
    else:
        chi = w_max * ramp / 2 + w_max * (t - t0 - ramp)
    wv, wd, _ = w(t)
    speed, climb = 100.0, 0.0
    c, s = math.cos(chi), math.sin(chi)
    v = np.array([speed * c, speed * s, climb])
    a = np.array([-speed * s * wv, speed * c * wv, 0.0])
    j = np.array([-speed * c * wv**2 - speed * s * wd, -speed * s * wv**2 + speed * c * wd, 0.0])
    return v, a, j


def simulate_ideal(T: float = 12.0, dt: float = 0.01):
    """Followers as double integrators r'' = u, the law evaluated at every RK4 stage."""
    topo = Topology.paper()
    gains = LawGains(lambda_x=1.0, lambda_v=2.0)
    slots = shape_offsets("diamond", 4)
    prof = SpacingProfile.constant(100.0).retarget(3.0, 40.0, SpacingLimits())
    # Leader position by integrating its velocity (RK4 on the same grid).
    r0 = PAPER_TABLE1[0, :3].copy()
    r = PAPER_TABLE1[1:, :3].copy()
    v = velocity(PAPER_TABLE1[1:])

    def rho_at(t: float, rl: np.ndarray) -> np.ndarray:
        vl, al, jl = leader_jet(t)
        return make_reference(rl, vl, al, jl, prof.evaluate(t))

    def accel(t: float, rl: np.ndarray, rr: np.ndarray, vv: np.ndarray):
        rho = rho_at(t, rl)
        out = paper_law(rr, vv, rho, slots, topo, gains)
        return out

    Vs, ts = [], []
    t = 0.0
    while t <= T + 1e-9:
        out = accel(t, r0, r, v)
        Vs.append(lyapunov(out.e_x, out.e_v))
        ts.append(t)

        # RK4 on (r0, r, v) with the law inside
        def f(tt: float, st: tuple[np.ndarray, np.ndarray, np.ndarray]):
            rl, rr, vv = st
            return (leader_jet(tt)[0], vv, accel(tt, rl, rr, vv).u)

        s0 = (r0, r, v)
        k1 = f(t, s0)
        k2 = f(t + dt / 2, tuple(a + dt / 2 * b for a, b in zip(s0, k1, strict=True)))
        k3 = f(t + dt / 2, tuple(a + dt / 2 * b for a, b in zip(s0, k2, strict=True)))
        k4 = f(t + dt, tuple(a + dt * b for a, b in zip(s0, k3, strict=True)))
        r0, r, v = (
            a + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(s0, k1, k2, k3, k4, strict=True)
        )
        t = round(t + dt, 9)
    return np.array(ts), np.array(Vs), gains


@pytest.fixture(scope="module")
def ideal_run():
    return simulate_ideal(T=12.0, dt=0.02)


def test_lyapunov_function_never_increases(ideal_run) -> None:
    ts, Vs, _ = ideal_run
    assert Vs[0] > 1e3  # table 1 starts far from the formation
    # non-increasing up to the RK4 integration error (kinks where the spacing change ends)
    assert (np.diff(Vs) <= 1e-9 * Vs[0]).all()
    assert (np.diff(Vs[: int(9.0 / (ts[1] - ts[0]))]) < 0).all()  # strictly, while far from 0


def test_errors_decay_exponentially(ideal_run) -> None:
    ts, Vs, gains = ideal_run
    # V' = -lambda_x |e_x|^2 - lambda_v |e_v|^2 <= -2 min(lambda) V
    rate = 2 * min(gains.lambda_x, gains.lambda_v)
    bound = Vs[0] * np.exp(-rate * ts)
    assert (Vs <= bound * (1 + 1e-6) + 1e-12).all()
    assert Vs[-1] < 1e-6 * Vs[0]


def test_paper_law_equals_the_local_law_with_exact_reference() -> None:
    rng = np.random.default_rng(7)
    topo = Topology.paper()
    slots = shape_offsets("diamond", 4)
    v0, a0, j0 = leader_jet(5.0)
    rho = make_reference(np.array([10.0, 20.0, 30.0]), v0, a0, j0, (70.0, -3.0, 1.0))
    r = rng.normal(0, 80, (4, 3))
    v = rng.normal(100, 10, (4, 3))
    gains = LawGains()
    paper = paper_law(r, v, rho, slots, topo, gains)
    local = local_law(r, v, np.tile(rho, (4, 1)), slots, gains)
    assert_allclose(paper.u, local.u, rtol=1e-9, atol=1e-9)
    # and the paper's errors are (L + K) times the local ones, eq. (8), (9)
    assert_allclose(paper.e_x, topo.M @ local.e_x, atol=1e-9)


def _smoothstep(x: float) -> tuple[float, float, float]:
    """Quintic smoothstep 10x^3 - 15x^4 + 6x^5 on [0, 1] and its first two derivatives."""
    x = min(max(x, 0.0), 1.0)
    return (
        10 * x**3 - 15 * x**4 + 6 * x**5,
        30 * x**2 - 60 * x**3 + 30 * x**4,
        60 * x - 180 * x**2 + 120 * x**3,
    )


def _ramps(t: float, items: list[tuple[float, float, float]]) -> tuple[float, float, float]:
    """Sum of size * smoothstep((t - start) / length) and its two time derivatives."""
    y = yd = ydd = 0.0
    for size, t0, length in items:
        s0, s1, s2 = _smoothstep((t - t0) / length)
        y, yd, ydd = y + size * s0, yd + size * s1 / length, ydd + size * s2 / length**2
    return y, yd, ydd


def manoeuvring_leader(dt: float, t_end: float, fine: int = 10):
    """A leader that turns left, reverses into a right turn and straightens (course rate
    0 -> 0.25 -> -0.25 -> 0 rad/s), climbs 8.6 deg and descends 5.7 deg, speeds up 100 ->
    115 m/s and slows to 90 m/s, while the spacing narrows 100 -> 40 m and widens to 80 m.
    Returns rho on the control grid (T, REF_DIM), and the bounds S >= |snap| per axis and
    D3 >= |d'''| (finite differences on a 10x finer grid, + 5 %)."""
    speed = [(15.0, 4.0, 3.0), (-25.0, 14.0, 4.0)]
    turn = [(0.25, 2.0, 2.0), (-0.5, 8.0, 3.0), (0.25, 13.0, 2.0)]
    climb = [(0.15, 5.0, 2.0), (-0.25, 11.0, 3.0)]
    h = dt / fine
    ts = np.arange(0.0, t_end + h / 2, h)
    w = np.array([_ramps(t, turn)[0] for t in ts])
    chi = np.concatenate(([0.0], np.cumsum((w[1:] + w[:-1]) / 2 * h)))
    V, Vd, Vdd = [], [], []
    for t, c in zip(ts, chi, strict=True):
        v, vd, vdd = _ramps(t, speed)
        g, gd, gdd = _ramps(t, climb)
        om, omd, _ = _ramps(t, turn)
        V.append((100.0 + v, g, c))
        Vd.append((vd, gd, om))
        Vdd.append((vdd, gdd, omd))
    vel, acc, jerk = kinematic_jet(np.array(V), np.array(Vd), np.array(Vdd))
    pos = np.concatenate((np.zeros((1, 3)), np.cumsum((vel[1:] + vel[:-1]) / 2 * h, axis=0)))
    limits = SpacingLimits()
    prof = SpacingProfile.constant(100.0).retarget(3.0, 40.0, limits)
    prof_late = prof.retarget(12.0, 80.0, limits)
    spacing = np.array([(prof if t < 12.0 else prof_late).evaluate(t) for t in ts])
    snap = 1.05 * float(np.abs(np.diff(jerk, axis=0)).max()) / h
    d3 = 1.05 * float(np.abs(np.diff(spacing[:, 2])).max()) / h
    idx = range(0, len(ts), fine)
    rho = np.array([make_reference(pos[k], vel[k], acc[k], jerk[k], spacing[k]) for k in idx])
    return rho, snap, d3


def _taylor_remainder(snap: float, d3: float, h: float) -> np.ndarray:
    """Bounds on the error of a constant-jerk (constant d'') prediction over h, per channel
    block [r, v, a, j, d, d', d'']: S h^4/24, S h^3/6, S h^2/2, S h; D3 h^3/6, D3 h^2/2, D3 h."""
    return np.array(
        [snap * h**4 / 24, snap * h**3 / 6, snap * h**2 / 2, snap * h]
        + [d3 * h**3 / 6, d3 * h**2 / 2, d3 * h]
    )


def _propagate(b: np.ndarray, dt: float) -> np.ndarray:
    """Error bounds carried through estimator.predict by dt (its linear part)."""
    r, v, a, j, d, dd, ddd = b.T
    return np.stack(
        [
            r + v * dt + a * dt**2 / 2 + j * dt**3 / 6,
            v + a * dt + j * dt**2 / 2,
            a + j * dt,
            j,
            d + dd * dt + ddd * dt**2 / 2,
            dd + ddd * dt,
            ddd,
        ],
        axis=1,
    )


BLOCKS = [slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)] + [
    slice(k, k + 1) for k in (12, 13, 14)
]


def _block_errors(est: np.ndarray, rho: np.ndarray) -> np.ndarray:
    return np.array([[np.abs(row[blk] - rho[blk]).max() for blk in BLOCKS] for row in est])


def test_distributed_estimator_converges_to_the_leader() -> None:
    """Fig. 7's topology, a manoeuvring leader (turns, an S-turn, climb, descent, speed and
    spacing changes), the leader's samples 60 ms old when they arrive, 20 % of every link's
    samples lost (a seeded pattern). Stated bound, a priori, by induction over the steps
    with the triangle inequality, following the estimator's structure: a follower that
    hears the leader takes its delayed sample predicted 60 ms -> b = the Taylor remainder
    of a 60 ms constant-jerk prediction (S h^4/24 .. S h, S >= |snap|); one that hears only
    neighbours takes a convex combination of their estimates -> b = the same combination of
    their bounds; one that hears nothing keeps its own; each prediction by dt propagates
    the bounds and adds the remainder over dt. Checked: the error never exceeds b, and the
    estimates converge: after 5 s b no longer depends on the initial errors (it equals the
    bound of an error-free start, set by snap, delay and losses alone: at S = 140 m/s^4, a
    harsher leader than the guidance's, 0.15 m and 1.3 m/s; the errors stay below it, 2.4 cm
    and 0.27 m/s, from initial errors of 30 m and 20 m/s)."""
    topo = Topology.paper()
    gains = estimator.EstimatorGains()
    dt, t_end, delay_steps, loss = 0.02, 20.0, 3, 0.2
    rho, snap, d3 = manoeuvring_leader(dt, t_end)
    rng = np.random.default_rng(8)
    n = topo.size
    beta = min(gains.kappa_per_s * dt, 1.0)
    est = np.zeros((n, REF_DIM))  # the followers start from their own table-1 states
    est[:, :3] = PAPER_TABLE1[1:, :3] - PAPER_TABLE1[0, :3]
    est[:, 3:6] = velocity(PAPER_TABLE1[1:])
    est[:, 12] = 50.0
    bound = _block_errors(est, rho[0])
    lead_rem = _taylor_remainder(snap, d3, delay_steps * dt)
    step_rem = _taylor_remainder(snap, d3, dt)

    def corrected(bnd: np.ndarray, heard: bool, links: np.ndarray) -> np.ndarray:
        """The bounds after estimator.correct: pinned -> the delayed sample's remainder;
        neighbours only -> their convex combination; nothing heard -> unchanged."""
        out = bnd.copy()
        for i in range(n):
            if heard and topo.K[i] > 0:
                out[i] = (1 - beta) * bnd[i] + beta * lead_rem
            elif links[i].sum() > 0:
                out[i] = (1 - beta) * bnd[i] + beta * (links[i] @ bnd) / links[i].sum()
        return out

    zero = np.zeros_like(bound)
    errs, bounds, floor = [], [], []
    for k in range(len(rho)):
        leader = None
        if k >= delay_steps and rng.random() >= loss:
            leader = estimator.predict(rho[k - delay_steps][None], delay_steps * dt)[0]
        links = topo.A * (rng.random(topo.A.shape) >= loss)
        est = estimator.correct(est, est, links, topo.K, leader, gains, dt)
        bound = corrected(bound, leader is not None, links)
        zero = corrected(zero, leader is not None, links)
        err = _block_errors(est, rho[k])
        assert (err <= bound * (1 + 1e-9) + 1e-9).all(), (k, err, bound)
        errs.append(err)
        bounds.append(bound.copy())
        floor.append(zero.copy())
        est = estimator.predict(est, dt)
        bound = _propagate(bound, dt) + step_rem
        zero = _propagate(zero, dt) + step_rem
    e, b, b0 = np.array(errs), np.array(bounds), np.array(floor)
    assert e[0, :, 0].max() > 30.0 and e[0, :, 1].max() > 15.0  # started far off
    late = slice(int(5.0 / dt), None)
    # converges: although UAV2-4 never hear the leader, after 5 s the bound has forgotten
    # the initial errors (it equals the bound of a start without error, set by the snap,
    # the delay and the losses alone), and so have the errors
    assert_allclose(b[late], b0[late], rtol=1e-6, atol=1e-12)
    assert (e[late] <= b0[late] * (1 + 1e-9) + 1e-9).all()


def test_distributed_estimator_uses_only_what_a_follower_hears() -> None:
    topo = Topology.paper()
    gains = estimator.EstimatorGains()
    rng = np.random.default_rng(1)
    est = rng.normal(0, 10, (4, REF_DIM))
    rho = rng.normal(0, 10, REF_DIM)
    base = estimator.correct(est, est, topo.A, topo.K, rho, gains, 0.02)
    # UAV1 (index 0) hears only UAV4 and the leader: changing UAV2/UAV3 changes nothing for it.
    other = est.copy()
    other[1:3] += 1e3
    changed = estimator.correct(est, other, topo.A, topo.K, rho, gains, 0.02)
    assert_allclose(changed[0], base[0])
    assert not np.allclose(changed[3], base[3])  # UAV4 hears UAV2 and UAV3
    # UAV2 does not hear the leader: the leader's value does not reach it in one step.
    moved = estimator.correct(est, est, topo.A, topo.K, rho + 1e3, gains, 0.02)
    assert_allclose(moved[1:], base[1:])
    # A follower on its own (the agent's runtime): one row, the same answer.
    row = estimator.correct(est[3:4], est, topo.A[3:4], topo.K[3:4], rho, gains, 0.02)
    assert_allclose(row[0], base[3])


def test_non_finite_inputs_are_refused_with_their_name() -> None:
    topo = Topology.paper()
    slots = shape_offsets("diamond", 4)
    v0, a0, j0 = leader_jet(1.0)
    rho = make_reference(np.zeros(3), v0, a0, j0, (50.0, 0.0, 0.0))
    r = np.zeros((4, 3))
    v = np.full((4, 3), 50.0)
    bad = rho.copy()
    bad[7] = np.nan
    with pytest.raises(ValueError, match="leader_reference"):
        paper_law(r, v, bad, slots, topo, LawGains())
    with pytest.raises(ValueError, match="leader_estimates"):
        local_law(r, v, np.tile(bad, (4, 1)), slots, LawGains())
    r_bad = r.copy()
    r_bad[2, 0] = np.inf
    with pytest.raises(ValueError, match="positions"):
        paper_law(r_bad, v, rho, slots, topo, LawGains())
    est = np.tile(rho, (4, 1))
    heard = est.copy()
    heard[3, 0] = np.nan  # UAV4's broadcast is corrupt: UAV1, UAV2, UAV3 hear it
    with pytest.raises(ValueError, match="heard"):
        estimator.correct(est, heard, topo.A, topo.K, rho, estimator.EstimatorGains(), 0.02)
    with pytest.raises(ValueError, match="leader"):
        estimator.correct(est, est, topo.A, topo.K, bad, estimator.EstimatorGains(), 0.02)
    with pytest.raises(ValueError, match="dt"):
        estimator.predict(est, float("nan"))


def test_bad_gains_rejected() -> None:
    with pytest.raises(ValueError):
        LawGains(lambda_x=0.0)
    with pytest.raises(ValueError):
        LawGains(lambda_v=float("nan"))
    with pytest.raises(ValueError):
        estimator.EstimatorGains(kappa_per_s=-1.0)
