"""Issue 9's 1 + 4 swarm: the simulator + five ``swarm-agent run`` processes + this test as a
Zenoh peer publishing a straight plan whose safety radius narrows and then widens again.
The swarm must converge to the diamond within the foundation issue's bounds (the offline
flight's, ``tests/test_offline.py``), measured from the states received over Zenoh with the
offline flight's own :func:`gcs.offline.converge_phases` / :func:`gcs.offline.metrics`:

- every follower's spacing error below 1 m within 10 s of the start and of each spacing
  change, staying below it until the next change;
- steady-state RMS spacing error < 0.2 m (paper mode) / < 0.3 m (distributed mode);
- no two vehicles closer than 10 m at any instant (SPEC §6).

"Start" is the moment the last agent reports ``engaged`` (all five are flying their
setpoints: before, the vehicles hold in their autopilot's loiter); a spacing change is the
moment the leader's progress along the plan reaches the next level of the spacing schedule
it published (``wire.Formation``), exactly when the offline flight's leader asks for it.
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

import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent import wire
from gcs import launcher as lch
from gcs.mission_config import spacing_steps
from gcs.offline import converge_phases, metrics

MIN_SEPARATION_M = 10.0
THRESHOLD_M = 1.0
CONVERGE_S = 10.0
RMS_BOUND_M = {"paper": 0.2, "distributed": 0.3}


def leader_on_plan(st: wire.VehicleState | None, cruise: float, alt: float) -> bool:
    """The leader flies its (eastward, y = 0, altitude ``alt``) plan at cruise: within
    0.5 m/s of it, 3 degrees of the course, 1 m of the line and of the altitude."""
    return st is not None and abs(st.v_g_m_s - cruise) < 0.5 and \
        abs(math.degrees(math.remainder(st.chi_rad, 2 * math.pi))) < 3.0 and \
        abs(st.position_enu_m[1]) < 1.0 and abs(st.position_enu_m[2] - alt) < 1.0


def fly_straight(tmp_path: Path, *, law_mode: str, personality: str, output: str,
                 airframe: str, levels_m: tuple[float, ...], phase_s: tuple[float, ...],
                 spacing: dict[str, float], zenoh: str = "peer", seed: int = 1,
                 start_speed_m_s: float | None = None, join_timeout_s: float = 40.0,
                 ) -> tuple[Any, dict[str, Any], list[wire.Event], float]:
    """Fly the 1 + 4 swarm east along a straight line; from the start, the spacing asked
    for is ``levels_m[k]`` for ``phase_s[k]`` seconds each (R = 2 d per segment). Returns
    the received flight as a FlightLog, its metrics, the agents' events and the time from
    the last engagement to the start.

    Plan 1 (the line, R = 2 levels_m[0]) brings the leader onto the line at cruise; the
    start is when every agent is engaged and the leader flies the line at cruise
    (:func:`leader_on_plan`): the foundation issue's start, the leader on its path at
    cruise with the followers off their slots. Then plan 2, the same line with segments
    placed so that the leader's own spacing schedule (:func:`gcs.mission_config.spacing_steps`,
    its look-ahead included) asks for level k + 1 ``phase_s[0] + … + phase_s[k]`` s after
    the start, is published; the leader switches to it without a jump."""
    swarm = f"sw{os.getpid()}{law_mode[:3]}"
    extra: dict[str, Any] = {"formation": {"shape": "diamond", "spacing": spacing}}
    zport = None
    if zenoh == "router":
        zport = lch.free_port_block(1)
        extra["bus"] = {"mode": "client", "listen": [],
                        "connect": [f"tcp/127.0.0.1:{zport}"]}
    cfg_path = tmp_path / "mission.json"
    cfg = lch.write_mission(cfg_path, lch.mission_dict(
        n_followers=4, swarm=swarm, law_mode=law_mode, output=output, airframe=airframe,
        **extra))
    cruise = cfg.leader.airframe_params.cruise_m_s
    alt = 60.0
    rng = np.random.default_rng(seed)
    # the followers start near their slots (±5 m per axis, ±3 deg of course); copters
    # hover there (the lowest speed of the band: in LOITER they hold their point)
    init = lch.sim_init(cfg, leader_enu_m=[0.0, 0.0, alt], chi_rad=0.0, d_fr_m=levels_m[0],
                        rng=rng, position_jitter_m=5.0, chi_jitter_rad=math.radians(3.0),
                        speed_m_s=start_speed_m_s,
                        speed_jitter_m_s=0.0 if start_speed_m_s is not None else 0.5)
    spec = lch.SwarmSpec(config=cfg, config_path=cfg_path, init=init,
                         personality=personality, zenoh=zenoh,  # type: ignore[arg-type]
                         zenoh_port=zport)
    events: list[wire.Event] = []
    x0 = -2.0 * cruise
    far = 4.0 * cruise * (60.0 + sum(phase_s))
    with lch.launch_swarm(spec, tmp_path) as sw:
        bus = sw.bus
        bus.listen_mission(query_timeout_s=1.0)
        bus.publish_plan(wire.make_plan(plan_id=1, time_s=time.time(),
                                        path=[[x0, 0.0, alt], [far, 0.0, alt]],
                                        safety_radii=[2.0 * levels_m[0]], reason="join"))
        rec = lch.StateRecorder(bus, [v.id for v in cfg.vehicles])
        engaged: dict[int, float] = {}
        join_end = time.monotonic() + join_timeout_s
        t0: float | None = None
        while t0 is None and time.monotonic() < join_end:
            rec.poll()
            for e in bus.inbox.take_events():
                events.append(e)
                if e.kind == "engaged" and e.vehicle_id is not None:
                    engaged.setdefault(e.vehicle_id, e.time_s)
            lead = bus.inbox.latest(bus.keys.state(0))
            if len(engaged) == len(cfg.vehicles) and leader_on_plan(lead, cruise, alt):
                t0 = lead.time_s
            sw.check_alive()
            time.sleep(0.005)
        assert t0 is not None, (f"engaged {sorted(engaged)}; leader "
                                f"{bus.inbox.latest(bus.keys.state(0))}; "
                                f"{sw.agents[0].log_tail()}")
        join_s = t0 - max(engaged.values())
        # plan 2: boundaries shifted until the leader's schedule asks at the wanted places
        s0 = float(lead.position_enu_m[0]) - x0
        asks = s0 + cruise * np.cumsum(phase_s[:-1])
        bounds = asks.copy()
        radii = np.array([2.0 * d for d in levels_m])
        for _ in range(4):
            path = np.array([[x0, 0.0, alt], *[[x0 + b, 0.0, alt] for b in bounds],
                             [far, 0.0, alt]])
            plan = wire.make_plan(plan_id=2, time_s=time.time(), path=path.tolist(),
                                  safety_radii=radii.tolist(), reason="test")
            from_m, _levels = spacing_steps(cfg, plan)
            bounds = bounds + (asks - from_m)
        bus.publish_plan(plan)
        end = time.monotonic() + sum(phase_s)
        while time.monotonic() < end:
            rec.poll()
            events.extend(bus.inbox.take_events())
            sw.check_alive()
            time.sleep(0.005)
        form = bus.inbox.latest(bus.keys.formation)
        assert form is not None and form.spacing_plan_id == 2, form
        assert np.allclose(form.spacing_from_m, asks, atol=0.5), (form, asks)

    def target(t: float, r0: np.ndarray) -> float:
        return lch.schedule_level(form.spacing_levels_m, form.spacing_from_m,
                                  float(r0[0] - x0))

    t1 = min(float(rec.arrays(i)[0][-1]) for i in rec.ids) - 0.05
    log = lch.live_flight_log(rec, mode=law_mode, leader_id=0, follower_ids=[1, 2, 3, 4],
                              slots=np.array(cfg.slots), target_at=target, t0=t0, t1=t1)
    np.savez(tmp_path / "flight.npz", t=log.t, x=log.x, err=log.spacing_error,
             d=log.d_target)  # for a look at a failure
    return log, metrics(log, THRESHOLD_M), events, join_s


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
