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


def test_distributed_estimator_converges_to_the_leader() -> None:
    topo = Topology.paper()
    gains = estimator.EstimatorGains()
    dt = 0.02
    rho = make_reference(
        np.zeros(3), np.array([100.0, 0, 0]), np.zeros(3), np.zeros(3), (80.0, 0.0, 0.0)
    )
    est = np.zeros((4, REF_DIM))
    errs = []
    for _ in range(600):
        est = estimator.correct(est, est, topo.A, topo.K, rho, gains, dt)
        errs.append(np.abs(est - rho).max())
        est = estimator.predict(est, dt)
        rho = estimator.predict(rho[None], dt)[0]
    assert errs[0] > 50
    assert errs[-1] < 1e-6
    assert errs[250] < errs[50] < errs[0]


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
