"""The offline closed-loop flight of the paper's swarm (issue acceptance figures)."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.formation_run import scenario_for_seed
from gcs.offline import FlightLog, OfflineScenario, converge_phases, fly, metrics


@pytest.fixture(scope="module")
def paper_log() -> FlightLog:
    return fly(OfflineScenario(), "paper")


@pytest.fixture(scope="module")
def distributed_log() -> FlightLog:
    return fly(OfflineScenario(), "distributed")


def test_scenario_has_the_spacing_changes_and_turns_asked_for(paper_log: FlightLog) -> None:
    sc = OfflineScenario()
    d = np.unique(paper_log.d_target)
    assert set(d) == {25.0, 75.0, 100.0}
    assert len(paper_log.spacing_changes) == 3  # start, 100 -> 25, 25 -> 75
    seg = np.diff(sc.path, axis=0)
    u = seg / np.linalg.norm(seg, axis=1)[:, None]
    turns = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", u[:-1], u[1:]), -1, 1)))
    assert (turns <= 25.0).all() and turns.max() > 15.0


def test_paper_mode_converges_within_10_s_of_start_and_every_change(paper_log: FlightLog) -> None:
    for ph in converge_phases(paper_log):
        assert ph.converge_time_s is not None, f"phase at {ph.start_s} s never converged"
        assert ph.converge_time_s < 10.0, ph
    m = metrics(paper_log)
    assert m["steady_rms_spacing_error_m"] < 0.2
    assert m["converge_time_s"] < 10.0


def test_distributed_mode_converges_too(distributed_log: FlightLog) -> None:
    # Stated bound for the distributed mode: < 10 s after each change, steady RMS < 0.3 m.
    for ph in converge_phases(distributed_log):
        assert ph.converge_time_s is not None and ph.converge_time_s < 10.0, ph
    m = metrics(distributed_log)
    assert m["steady_rms_spacing_error_m"] < 0.3


def test_no_collisions_after_the_formation_is_reached(
    paper_log: FlightLog, distributed_log: FlightLog
) -> None:
    # SPEC §6: no two vehicles closer than the minimum separation, 10 m, at any instant:
    # the whole flight, the join-up from the table-1 states (where the minimum is) included.
    min_separation_m = 10.0
    for log in (paper_log, distributed_log):
        pos = log.x[:, :, :3]
        dist = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
        dist[:, np.arange(5), np.arange(5)] = np.inf
        assert dist.min() >= min_separation_m, (log.mode, float(dist.min()))
        assert metrics(log)["min_separation_m"] == pytest.approx(float(dist.min()))
        # Formation reached: the closest slots are d_FR >= 25 m from the leader and
        # 25 sqrt(2) = 35 m from each other; 1 m spacing error leaves > 20 m.
        after = log.t > 10.0
        assert dist[after].min() > 20.0, log.mode


def test_commands_stay_within_the_airframe_limits(paper_log: FlightLog) -> None:
    air = OfflineScenario().airframe
    vc = paper_log.vc
    assert vc[:, :, 0].min() >= air.v_min_m_s and vc[:, :, 0].max() <= air.v_max_m_s
    assert np.abs(vc[:, :, 1]).max() <= air.gamma_max_rad
    x = paper_log.x
    assert x[:, :, 3].min() >= air.v_min_m_s - 1e-6
    assert np.abs(x[:, :, 4]).max() <= air.gamma_max_rad + 1e-9


def test_spacing_error_shrinks_after_each_change(paper_log: FlightLog) -> None:
    worst = paper_log.spacing_error.max(axis=1)
    for t0 in paper_log.spacing_changes:
        k0 = int(np.searchsorted(paper_log.t, t0))
        k1 = int(np.searchsorted(paper_log.t, t0 + 9.5))
        assert worst[k1] < 0.05 * max(worst[k0 : k0 + 25].max(), 20.0)


def test_same_seed_same_flight_and_perturbed_seeds_still_converge() -> None:
    a = fly(scenario_for_seed(3), "paper")
    b = fly(scenario_for_seed(3), "paper")
    assert np.array_equal(a.x, b.x)
    c = scenario_for_seed(4)
    assert not np.array_equal(c.initial, OfflineScenario().initial)
    for ph in converge_phases(a):
        assert ph.converge_time_s is not None and ph.converge_time_s < 10.0
