"""Offline closed-loop formation flight (SPEC §6), in process, with no I/O.

The leader flies a scripted polyline with the agent's path-following guidance; the
followers run the agent's consensus law (``paper`` or ``distributed`` mode) and the
track-layer conversion (21); all vehicles fly the simulator's dynamics (eq. 1-3). The
same cores run later behind Zenoh and MAVLink; here they are wired together directly.

Time: the control loop runs at ``1 / dt_control``; the dynamics integrate each control
period in ``substeps`` RK4 steps with the commands held.

Spacing error of follower i (what fig. 21 and the metrics use) is measured against the
formation the leader asks for, not against the smoothed reference::

    e_i = | r_i - r_0 - d_FR R(leader) s_i |        (d_FR of the leader's segment)

and the tracking error against the smoothed reference delta_i(t) the law tracks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from agent import estimator, guidance
from agent.formation import (
    REF_DIM,
    SpacingLimits,
    SpacingProfile,
    shape_offsets,
)
from agent.frames import AngleJet, frame_jet
from agent.law import MODES, LawGains, local_law, paper_law
from agent.roles import leader_reference
from agent.topology import Topology
from agent.track import SingularityGuard, hold_gain, track_command
from sim_vehicle import dynamics
from sim_vehicle.dynamics import PAPER_TABLE1, AirframeParams, Fleet

FloatArray = npt.NDArray[np.float64]


def scripted_path() -> tuple[FloatArray, FloatArray]:
    """The offline flight's leader path and its safety radius per segment.

    Four segments with turns of 20-25 degrees and climbs/descents; the safety radii
    200 / 50 / 150 / 150 m give d_FR = R / 2 = 100 -> 25 -> 75 -> 75 m.
    """
    start = PAPER_TABLE1[0, :3]
    legs = [  # (length m, course deg, flight-path angle deg)
        (2200.0, 0.0, 0.0),
        (2400.0, 20.0, 2.0),
        (2400.0, -4.0, 0.0),
        (2000.0, 15.0, -2.0),
    ]
    pts = [start]
    for length, course, fpa in legs:
        c, g = math.radians(course), math.radians(fpa)
        step = length * np.array(
            [math.cos(g) * math.cos(c), math.cos(g) * math.sin(c), math.sin(g)]
        )
        pts.append(pts[-1] + step)
    return np.array(pts), np.array([200.0, 50.0, 150.0, 150.0])


@dataclass(frozen=True, kw_only=True)
class OfflineScenario:
    """Everything one offline flight needs; defaults are the paper's scenario."""

    initial: FloatArray = field(default_factory=lambda: PAPER_TABLE1.copy())
    """(1 + N, 6) initial states, leader first: [x, y, z, v_g, gamma, chi]."""
    path: FloatArray = field(default_factory=lambda: scripted_path()[0])
    """(P, 3) leader path in G, m."""
    safety_radii: FloatArray = field(default_factory=lambda: scripted_path()[1])
    """(P - 1,) safety radius R per segment, m; d_FR = R / 2 (SPEC §4)."""
    topology: Topology = field(default_factory=Topology.paper)
    shape: str = "diamond"
    gains: LawGains = field(default_factory=LawGains)
    estimator: estimator.EstimatorGains = field(default_factory=estimator.EstimatorGains)
    airframe: AirframeParams = field(default_factory=AirframeParams)
    guidance: guidance.GuidanceParams = field(default_factory=guidance.GuidanceParams)
    spacing: SpacingLimits = field(default_factory=SpacingLimits)
    guard: SingularityGuard = field(default_factory=SingularityGuard)
    r_safe_m: float = 50.0
    """Smallest safety radius r_safe; radii are clipped to [r_safe, R'_safe]."""
    r_safe_max_m: float = 200.0
    """Largest safety radius R'_safe."""
    dt_control: float = 0.02
    """Control period, s (50 Hz)."""
    substeps: int = 2
    """RK4 steps of the dynamics per control period."""
    hold_compensation: bool = True
    """Divide (21) by the held-command gain (:func:`agent.track.hold_gain`) instead of C."""
    extra_time_s: float = 5.0
    """Flight time after the leader reaches the path's end, s."""

    def __post_init__(self) -> None:
        n = self.topology.size
        if self.initial.shape != (n + 1, 6):
            raise ValueError(f"initial states must be ({n + 1}, 6) for {n} followers")
        if self.safety_radii.shape != (self.path.shape[0] - 1,):
            raise ValueError("one safety radius per path segment")
        if not (self.dt_control > 0 and self.substeps >= 1):
            raise ValueError("dt_control must be > 0 and substeps >= 1")


def perturbed_initial(rng: np.random.Generator, base: FloatArray = PAPER_TABLE1) -> FloatArray:
    """Table-1 states with seeded perturbations of the followers (leader unchanged).

    Position +-15 m per axis, speed +-10 m/s, gamma +-0.03 rad, chi +-0.1 rad.
    """
    out = base.copy()
    n = base.shape[0] - 1
    out[1:, :3] += rng.uniform(-15.0, 15.0, size=(n, 3))
    out[1:, 3] += rng.uniform(-10.0, 10.0, size=n)
    out[1:, 4] += rng.uniform(-0.03, 0.03, size=n)
    out[1:, 5] += rng.uniform(-0.1, 0.1, size=n)
    return out


@dataclass(frozen=True)
class FlightLog:
    """The recorded flight, sampled at the control rate (T samples)."""

    mode: str
    t: FloatArray
    """(T,) time, s."""
    x: FloatArray
    """(T, 1 + N, 6) states, leader first."""
    vc: FloatArray
    """(T, 1 + N, 3) commands [v_g^c, gamma^c, chi^c] in force over the next period."""
    spacing_error: FloatArray
    """(T, N) distance to the slot the leader asks for, m."""
    tracking_error: FloatArray
    """(T, N) distance to the smoothed reference slot the law tracks, m."""
    spacing: FloatArray
    """(T, N) distance from each follower to the leader, m."""
    d_target: FloatArray
    """(T,) d_FR of the leader's segment, m."""
    d_ref: FloatArray
    """(T,) smoothed reference spacing in force, m."""
    slots: FloatArray
    """(N, 3) unit slots in O_r."""
    saturation: dict[str, int]
    """Follower command saturations counted per channel over the flight."""
    spacing_changes: tuple[float, ...]
    """Times at which the leader asked for a new d_FR, s (the first is 0)."""


@dataclass(frozen=True)
class FollowerStep:
    """One control step of the N followers (every follower agent's job, all rows at once)."""

    vc: FloatArray
    """(N, 3) track commands [v_g^c, gamma^c, chi^c] (21), saturated."""
    delta: FloatArray
    """(N, 3) the smoothed slot offsets the law tracks (its ``offsets.delta``), m."""
    saturated: npt.NDArray[np.bool_]
    """(N, 3) saturation flags per channel (speed, gamma, course)."""
    est: FloatArray
    """(N, REF_DIM) the estimator's state for the next step (unchanged in paper mode)."""


def follower_step(x_f: FloatArray, rho: FloatArray, est: FloatArray, mode: str,
                  sc: OfflineScenario, slots: FloatArray, fleet_f: Fleet,
                  gain: FloatArray) -> FollowerStep:
    """The followers' step shared by :func:`fly` and :func:`gcs.mission_flight.fly_mission`:
    consensus law (13) from the leader's reference ``rho`` (paper mode: exact; distributed:
    estimator correct (14), local law, estimator predict over dt_control), then the track
    conversion (21) with saturation. ``x_f`` (N, 6) follower states."""
    r_f, v_f = x_f[:, :3], dynamics.velocity(x_f)
    if mode == "paper":
        out = paper_law(r_f, v_f, rho, slots, sc.topology, sc.gains)
    else:
        dt = sc.dt_control
        est = estimator.correct(est, est, sc.topology.A, sc.topology.K, rho, sc.estimator, dt)
        out = local_law(r_f, v_f, est, slots, sc.gains)
        est = estimator.predict(est, dt)
    cmd = track_command(x_f[:, 3:], out.u, fleet_f, sc.guard, gain=gain)
    return FollowerStep(vc=cmd.vc, delta=out.offsets.delta, saturated=cmd.saturated, est=est)


class FlightRecorder:
    """The per-step record of a flight (both flight loops), turned into a :class:`FlightLog`.

    Local mutable state of one flight loop; no I/O."""

    def __init__(self, slots: FloatArray) -> None:
        self.slots = slots
        self.t: list[float] = []
        self.x: list[FloatArray] = []
        self.vc: list[FloatArray] = []
        self.err: list[FloatArray] = []
        self.trk: list[FloatArray] = []
        self.sp: list[FloatArray] = []
        self.d_target: list[float] = []
        self.d_ref: list[float] = []
        self.sat = np.zeros(3, dtype=np.int64)

    def add(self, t: float, x: FloatArray, vc_lead: FloatArray, step: FollowerStep,
            d_slot: float, d_target: float, d_ref: float) -> FloatArray:
        """Record step t (states ``x`` before the step) and return the (1 + N, 3) commands.
        Spacing error = distance to the slot at spacing ``d_slot`` in the leader's frame."""
        self.sat += step.saturated.sum(axis=0)
        vc = np.vstack((vc_lead[None, :], step.vc))
        rel = x[1:, :3] - x[0, :3]
        R = leader_frame(x[0])
        self.t.append(t)
        self.x.append(x.copy())
        self.vc.append(vc)
        self.err.append(np.linalg.norm(rel - d_slot * (self.slots @ R.T), axis=1))
        self.trk.append(np.linalg.norm(rel - step.delta, axis=1))
        self.sp.append(np.linalg.norm(rel, axis=1))
        self.d_target.append(d_target)
        self.d_ref.append(d_ref)
        return vc

    def log(self, mode: str, changes: list[float]) -> FlightLog:
        sat = self.sat
        return FlightLog(
            mode=mode,
            t=np.array(self.t),
            x=np.array(self.x),
            vc=np.array(self.vc),
            spacing_error=np.array(self.err),
            tracking_error=np.array(self.trk),
            spacing=np.array(self.sp),
            d_target=np.array(self.d_target),
            d_ref=np.array(self.d_ref),
            slots=self.slots,
            saturation={"speed": int(sat[0]), "gamma": int(sat[1]), "course": int(sat[2])},
            spacing_changes=tuple(changes),
        )


def fly(scenario: OfflineScenario, mode: str) -> FlightLog:
    """Fly the scenario in one law mode; deterministic."""
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; choose from {MODES}")
    sc = scenario
    n = sc.topology.size
    slots = shape_offsets(sc.shape, n)
    fleet_all = Fleet.uniform(n + 1, sc.airframe)
    fleet_lead = Fleet.uniform(1, sc.airframe)
    fleet_f = Fleet.uniform(n, sc.airframe)
    path = guidance.Polyline.of(sc.path)
    radii = np.clip(sc.safety_radii, sc.r_safe_m, sc.r_safe_max_m)
    dt = sc.dt_control
    h = dt / sc.substeps
    gain = hold_gain(fleet_f, dt if sc.hold_compensation else 0.0)

    x = sc.initial.astype(np.float64).copy()
    gstate = guidance.start(path, x[0, :3], x[0, 3:], 0.0)
    d_goal = float(radii[path.segment_at(gstate.progress_m)] / 2.0)
    profile = SpacingProfile.constant(d_goal, 0.0)
    changes = [0.0]
    est = np.zeros((n, REF_DIM))
    est[:, :3] = x[1:, :3]
    est[:, 3:6] = dynamics.velocity(x[1:])
    est[:, 12] = d_goal

    t_end_limit = path.length / sc.guidance.cruise_speed_m_s * 3.0 + 60.0
    rec = FlightRecorder(slots)
    t = 0.0
    t_finish: float | None = None
    while True:
        # Leader: guidance and spacing schedule (the leader agent's job).
        vc_lead, vc_lead_rate, gstate = guidance.command(gstate, x[0, :3], t, sc.guidance)
        seg_goal = float(radii[path.segment_at(gstate.progress_m)] / 2.0)
        if seg_goal != d_goal:
            d_goal = seg_goal
            profile = profile.retarget(t, d_goal, sc.spacing)
            changes.append(t)
        spacing = profile.evaluate(t)
        rho = leader_reference(
            x[0], vc_lead, vc_lead_rate, fleet_lead, spacing, dt if sc.hold_compensation else 0.0
        )

        # Followers: consensus law (13) and track conversion (21); record.
        fs = follower_step(x[1:], rho, est, mode, sc, slots, fleet_f, gain)
        est = fs.est
        vc = rec.add(t, x, vc_lead, fs, d_goal, d_goal, spacing[0])

        if t_finish is None and guidance.finished(gstate):
            t_finish = t
        if (t_finish is not None and t >= t_finish + sc.extra_time_s) or t > t_end_limit:
            break
        for _ in range(sc.substeps):
            x = dynamics.step(x, vc, fleet_all, h)
        t = round(t + dt, 9)

    return rec.log(mode, changes)


def leader_frame(x0: FloatArray) -> FloatArray:
    """The leader's frame O_r -> G (3, 3) from its state [x, y, z, v_g, gamma, chi]."""
    z = np.zeros(1)
    angles = AngleJet(np.array([x0[4]]), z, z, np.array([x0[5]]), z, z)
    R: FloatArray = frame_jet(angles).R[0]
    return R


@dataclass(frozen=True)
class PhaseMetrics:
    """Convergence within one spacing phase (from one d_FR change to the next)."""

    start_s: float
    end_s: float
    d_fr_m: float
    converge_time_s: float | None
    """Time after the phase start after which every follower stays below the threshold
    until the phase ends; None if that never happens."""


def converge_phases(log: FlightLog, threshold_m: float = 1.0) -> list[PhaseMetrics]:
    """Split the flight at spacing changes and find each phase's convergence time."""
    bounds = [*log.spacing_changes, float(log.t[-1]) + 1e-9]
    out = []
    worst = log.spacing_error.max(axis=1)
    for k in range(len(bounds) - 1):
        lo, hi = bounds[k], bounds[k + 1]
        idx = np.flatnonzero((log.t >= lo) & (log.t < hi))
        above = np.flatnonzero(worst[idx] >= threshold_m)
        if above.size == 0:
            ct: float | None = 0.0
        elif above[-1] == idx.size - 1:
            ct = None
        else:
            ct = float(log.t[idx[above[-1] + 1]] - lo)
        out.append(PhaseMetrics(lo, hi, float(log.d_target[idx[0]]), ct))
    return out


def metrics(log: FlightLog, threshold_m: float = 1.0) -> dict[str, object]:
    """The figures of formation.json for one mode."""
    phases = converge_phases(log, threshold_m)
    steady = np.zeros(log.t.shape, dtype=bool)
    for ph in phases:
        if ph.converge_time_s is not None:
            steady |= (log.t >= ph.start_s + ph.converge_time_s) & (log.t < ph.end_s)
    errs = log.spacing_error[steady]
    pos = log.x[:, :, :3]
    diff = pos[:, :, None, :] - pos[:, None, :, :]
    dist = np.linalg.norm(diff, axis=-1)
    iu = np.triu_indices(pos.shape[1], 1)
    conv = [ph.converge_time_s for ph in phases]
    return {
        "converge_time_s": None if any(c is None for c in conv) else max(c or 0.0 for c in conv),
        "steady_rms_spacing_error_m": float(np.sqrt(np.mean(errs**2))) if errs.size else None,
        "max_spacing_error_after_converge_m": float(errs.max()) if errs.size else None,
        "min_separation_m": float(dist[:, iu[0], iu[1]].min()),
        "saturation_counts": dict(log.saturation),
        "phases": [
            {
                "start_s": ph.start_s,
                "d_fr_m": ph.d_fr_m,
                "converge_time_s": ph.converge_time_s,
            }
            for ph in phases
        ],
        "duration_s": float(log.t[-1]),
        "steps": int(log.t.size),
        "rms_tracking_error_steady_m": float(np.sqrt(np.mean(log.tracking_error[steady] ** 2)))
        if steady.any()
        else None,
    }
