"""Issue 9's 1 + 4 swarm: the simulator + five ``swarm-agent run`` processes + this test as a
Zenoh peer publishing a straight plan whose safety radius narrows (d_FR 40 -> 25 m).
The swarm must converge to the diamond within the foundation issue's bounds (the offline
flight's, ``tests/test_offline.py``), measured from the states received over Zenoh with the
offline flight's own :func:`gcs.offline.converge_phases` / :func:`gcs.offline.metrics`:

- every follower's spacing error below 1 m within 10 s of the start and of each spacing
  change, staying below it until the next change;
- steady-state RMS spacing error < 0.2 m (paper mode) / < 0.3 m (distributed mode);
- no two vehicles closer than 10 m at any instant from the start on (SPEC §6).

The *start* is when every agent flies its guided mode and the leader flies its line at
cruise (the foundation issue's start: the leader on its path, the followers off their
slots); a spacing change is the moment the leader's progress along the plan reaches the
next level of the spacing schedule it published (``wire.Formation``), exactly when the
offline flight's leader asks for it (:func:`gcs.launcher.fly_straight_formation`).
The spacing error of follower i is |r_i − r_0 − d R(leader) s_i| with every vehicle's
position interpolated at common instants from the time stamps of its own states
(:func:`gcs.launcher.live_flight_log`).

The vehicles: the simulator's multicopter personalities with the ``velocity`` output and
the ``copter`` airframe (8 m/s cruise): ArduCopter GUIDED in paper mode over Zenoh peers,
PX4 multicopter OFFBOARD in distributed mode with every agent and the test as Zenoh
*clients* of a ``swarm-gcs router`` process (issue 10 item 6). All processes run on the
wall clock (speed-up 1: the agents' timeouts and rates are wall-clock).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs import launcher as lch
from gcs.offline import converge_phases

MIN_SEPARATION_M = 10.0
THRESHOLD_M = 1.0
CONVERGE_S = 10.0
RMS_BOUND_M = {"paper": 0.2, "distributed": 0.3}


def diagnosis(log: Any, phases: list[Any], run_dir: Path, events: list[Any]) -> dict[str, Any]:
    """What a failure needs to be understood without the run: per phase the last sample
    at or above the threshold (time from the phase start, follower, error), the agents'
    event kinds, the simulator's clock re-anchorings and the agents' warnings."""
    worst = log.spacing_error.max(axis=1)
    last = []
    for ph in phases:
        idx = np.flatnonzero((log.t >= ph.start_s) & (log.t < ph.end_s))
        above = idx[worst[idx] >= THRESHOLD_M]
        if above.size:
            k = int(above[-1])
            last.append({"t_s": round(float(log.t[k] - ph.start_s), 2),
                         "follower": int(np.argmax(log.spacing_error[k])) + 1,
                         "errors_m": np.round(log.spacing_error[k], 2).tolist()})
    warnings = []
    for f in sorted(run_dir.glob("*.log")):
        warnings += [f"{f.stem}: {ln[-160:]}" for ln in f.read_text(errors="replace")
                     .splitlines() if "WARNING" in ln or "re-anchored" in ln]
    return {"last_above_threshold": last, "events": sorted({e.kind for e in events}),
            "warnings": warnings[:12]}


def fly_straight(tmp_path: Path, **kw: Any) -> tuple[Any, dict[str, Any], list[Any], float]:
    """:func:`gcs.launcher.fly_straight_formation` (its docstring says how), the 1 + 4
    swarm: the received flight, its metrics, the agents' events, the join time."""
    f = lch.fly_straight_formation(tmp_path, threshold_m=THRESHOLD_M, **kw)
    return f.log, f.metrics, f.events, f.join_s


COPTER_SPACING = {"d_min_m": 15.0, "d_max_m": 60.0, "rate_max_m_s": 3.0,
                  "accel_max_m_s2": 2.0}
"""The copter's spacing limits: d_FR changes at up to 3 m/s (so the rear slot flies at
most 11 m/s, inside the airframe's 12 m/s) with 2 m/s^2 ramps; 40 -> 25 m then takes
15 / 3 + 3 / 2 = 6.5 s."""
COPTER_PHASES_S = (15.0, 25.0)
"""40 m for 15 s from the start, then 25 m for 25 s: each phase longer than the 10 s bound
plus a steady part of at least 5 s (RMS measured over the steady parts, as offline)."""
@pytest.mark.slow
@pytest.mark.parametrize(("personality", "law_mode", "zenoh"), [
    ("ardupilot-copter", "paper", "peer"),
    ("px4-copter", "distributed", "router")])
def test_1_plus_4_copters_converge_to_the_diamond_and_follow_the_spacing_changes(
        tmp_path: Path, personality: str, law_mode: str, zenoh: str) -> None:
    log, m, events, join_s = fly_straight(
        tmp_path, law_mode=law_mode, personality=personality, output="velocity",
        airframe="copter", levels_m=(40.0, 25.0), phase_s=COPTER_PHASES_S,
        spacing=COPTER_SPACING, zenoh=zenoh, start_speed_m_s=1.0)
    phases = converge_phases(log, THRESHOLD_M)
    summary = {k: m[k] for k in ("converge_time_s", "steady_rms_spacing_error_m",
                                 "min_separation_m", "phases")}
    summary["diagnosis"] = diagnosis(log, phases, tmp_path, events)
    # the start and the narrowing, asked for by the leader
    print(f"{law_mode}: leader on its plan {join_s:.1f} s after the last engagement; {summary}")
    assert [round(p.d_fr_m) for p in phases] == [40, 25], summary
    assert all(p.end_s - p.start_s > CONVERGE_S for p in phases), summary
    for ph in phases:
        assert ph.converge_time_s is not None and ph.converge_time_s < CONVERGE_S, summary
    assert m["steady_rms_spacing_error_m"] < RMS_BOUND_M[law_mode], summary
    assert m["min_separation_m"] >= MIN_SEPARATION_M, summary
    # nobody degraded or overridden (a short telemetry_stale / loop_stalled can come from a
    # process starved on this shared 2-core machine; the bounds above are what counts)
    kinds = {e.kind for e in events}
    assert not kinds & {"degraded", "degraded_loiter", "override", "link_lost"}, sorted(kinds)
