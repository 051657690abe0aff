"""One vehicle's control step, leader or follower, and the degraded policy. Pure numpy.

The runtime (:mod:`agent.runtime`) calls these once per control period with the vehicle's
own state from its autopilot and what the bus brought; they return the track command
(v_g^c, gamma^c, chi^c) and what to publish. No clocks, sockets or threads: time comes in.

**Leader** (:class:`LeaderCore`, issue 9 item 6): follows the current plan with
:mod:`agent.guidance` (guidance parameters from the airframe, :func:`guidance_params_for`);
a plan with a higher id is switched to with :func:`agent.guidance.switch` (the command filter
carries over: no jump). The spacing d_FR = R / 2 of the segment the formation occupies
(:class:`agent.formation.SpacingSchedule`: narrow before a narrower segment, widen only once
every vehicle is past it, with the guidance's fillet tangents and the slots' extent),
smoothed by :class:`agent.formation.SpacingProfile`. rho = (r, v, a, j, d, d', d'') with r, v
measured, a and j from the vehicle model (eq. 3) driven by the command and its rate
(:func:`leader_reference`).

**Follower** (:class:`FollowerCore`): law (13) in ``paper`` mode from the leader's rho, or in
``distributed`` mode from its own consensus estimate (:mod:`agent.estimator`, its own row of
A and K, only the inputs that are fresh), then conversion (21) with the held-command gain.

**Degraded policy** (:class:`DegradedPolicy`, issue 9 item 7), the same for both roles:

1. inputs stale (leader: no flyable plan, or its plan finished longer than ``plan_s`` ago;
   follower: no fresh leader rho / neighbour estimate within ``leader_s`` / ``neighbour_s``)
   -> ``hold``: cruise speed, the course at that moment, the altitude at that moment;
2. still stale after ``degraded_hold_s`` -> ``loiter``: the runtime hands the vehicle to its
   autopilot's own loiter mode where it is and stops streaming;
3. inputs fresh again -> ``ok`` (from ``loiter`` the runtime re-enters the guided mode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from agent import estimator, guidance
from agent.estimator import EstimatorGains
from agent.formation import (
    R_,
    REF_DIM,
    V_,
    SpacingLimits,
    SpacingProfile,
    SpacingSchedule,
    make_reference,
)
from agent.law import LawGains, local_law, paper_law
from agent.topology import Topology
from agent.track import SingularityGuard, hold_gain, kinematic_jet, track_command
from sim_vehicle import dynamics
from sim_vehicle.dynamics import AirframeParams, Fleet

FloatArray = npt.NDArray[np.float64]
Health = Literal["ok", "hold", "loiter"]


def track_state(velocity_enu_m_s: FloatArray) -> FloatArray:
    """(v_g, gamma, chi) of a ground-frame velocity (eq. 2 inverted)."""
    v = np.asarray(velocity_enu_m_s, dtype=np.float64)
    speed = float(np.linalg.norm(v))
    gamma = math.asin(max(-1.0, min(1.0, v[2] / speed))) if speed > 1e-9 else 0.0
    chi = math.atan2(v[1], v[0]) if math.hypot(v[0], v[1]) > 1e-9 else 0.0
    return np.array([speed, gamma, chi])


@dataclass(frozen=True, kw_only=True)
class OwnState:
    """The vehicle's own state as the runtime measured it (ENU about the mission home)."""

    t: float
    """Time of the state, s (the runtime's clock)."""
    position_m: FloatArray
    """(3,) r, m."""
    velocity_m_s: FloatArray
    """(3,) v, m/s."""

    @property
    def track(self) -> FloatArray:
        """(v_g, gamma, chi) of the velocity."""
        return track_state(self.velocity_m_s)


def guidance_params_for(airframe: AirframeParams, cruise_m_s: float,
                        climb_rate_max_m_s: float, dt_control_s: float
                        ) -> guidance.GuidanceParams:
    """Leader guidance scaled to the airframe (the defaults are the paper's 100 m/s UAV
    with chi' <= 0.6 rad/s and c = 10 1/s).

    The turn settings are the defaults' at the nominal turn rate that keeps the defaults'
    share of the airframe's turn-rate limit (0.25 / 0.6), by the guidance's own scaling rule
    (:meth:`agent.guidance.GuidanceParams.at_turn_rate`); gamma_max 2/3 of the airframe's,
    within the climb-rate limit; the cross-track loop's bandwidth 1/4 of the slower of c2,
    c3 (0.4 1/s of 10 in the defaults is 1/25, but a slow plane's course lag 1/c3 of seconds
    leaves less room); the response lag 1/c3 plus half a control period.
    """
    default = guidance.GuidanceParams()
    share = default.turn_rate_nominal_rad_s / AirframeParams().chi_rate_max_rad_s
    c_min = min(airframe.c2_per_s, airframe.c3_per_s)
    gamma_climb = math.asin(min(1.0, climb_rate_max_m_s / cruise_m_s))
    gamma_max = min(2.0 / 3.0 * airframe.gamma_max_rad, gamma_climb)
    return replace(
        default,
        cruise_speed_m_s=cruise_m_s,
        bandwidth_rad_s=min(2.0, 2.0 * c_min),
        cross_track_gain_per_s=min(0.4, 0.25 * c_min),
        vertical_approach_angle_rad=min(math.radians(10.0), 0.5 * gamma_max),
        response_lag_s=1.0 / airframe.c3_per_s + dt_control_s / 2.0,
        speed_accel_max_m_s2=min(5.0, airframe.c1_per_s * 2.0),
        speed_jerk_max_m_s3=min(5.0, airframe.c1_per_s * 2.0),
        gamma_max_rad=gamma_max,
    ).at_turn_rate(share * airframe.chi_rate_max_rad_s)


def leader_reference(x0: FloatArray, vc0: FloatArray, cmd_rate: FloatArray, fleet: Fleet,
                     spacing: tuple[float, float, float], hold_s: float = 0.0) -> FloatArray:
    """rho of the leader from its state x0 = [r, v_g, gamma, chi], command and command rate.

    V' from eq. (3) (its mean over the hold period ``hold_s`` when > 0, see
    :func:`agent.track.hold_gain`); V'' = C (V^c' - V'), its derivative; then v, a, j by
    :func:`agent.track.kinematic_jet`. The one definition: the offline flights
    (``gcs.offline``, ``gcs.mission_flight``) use this too.
    """
    xs = x0[None, :]
    vcc = dynamics.clip_command(vc0[None, :], fleet)
    held = replace(fleet, c=hold_gain(fleet, hold_s))
    vdot = dynamics.track_rates(xs, vcc, held)
    vddot = held.c * (cmd_rate[None, :] - vdot)  # d/dt of eq. (3) with the same gain
    if abs(vdot[0, 2]) >= fleet.chi_rate_max[0] - 1e-12:
        vddot[0, 2] = 0.0  # turn-rate limited: chi' is constant
    v, a, j = kinematic_jet(xs[:, 3:], vdot, vddot)
    return make_reference(x0[:3], v[0], a[0], j[0], spacing)


# ------------------------------------------------------------------------ degraded


@dataclass
class DegradedPolicy:
    """hold -> loiter on stale inputs, ok when they return (module docstring)."""

    hold_s: float
    """How long the hold lasts before the loiter, s (config ``degraded_hold_s``)."""
    health: Health = "ok"
    since_s: float = 0.0
    """When the current health began, s."""
    reason: str = ""
    """Why the inputs are stale (for the event)."""
    hold_course_rad: float = 0.0
    hold_altitude_m: float = 0.0

    def update(self, fresh: bool, reason: str, own: OwnState) -> tuple[Health, Health]:
        """Advance with this step's input freshness; returns (before, after)."""
        before = self.health
        if fresh:
            if self.health != "ok":
                self.health, self.since_s, self.reason = "ok", own.t, ""
        elif self.health == "ok":
            self.health, self.since_s, self.reason = "hold", own.t, reason
            self.hold_course_rad = float(own.track[2])
            self.hold_altitude_m = float(own.position_m[2])
        elif self.health == "hold" and own.t - self.since_s >= self.hold_s:
            self.health, self.since_s = "loiter", own.t
        return before, self.health

    def hold_command(self, own: OwnState, cruise_m_s: float, airframe: AirframeParams,
                     climb_rate_max_m_s: float) -> FloatArray:
        """Cruise speed, the held course, and gamma^c holding the held altitude::

            gamma^c = asin(clip(k (h_hold - h), +-climb_max) / v_c),  k = c2 / 4
        """
        k = airframe.c2_per_s / 4.0
        climb = max(-climb_rate_max_m_s,
                    min(climb_rate_max_m_s, k * (self.hold_altitude_m - own.position_m[2])))
        gamma = math.asin(max(-1.0, min(1.0, climb / cruise_m_s)))
        gamma = max(-airframe.gamma_max_rad, min(airframe.gamma_max_rad, gamma))
        return np.array([cruise_m_s, gamma, self.hold_course_rad])


# -------------------------------------------------------------------------- leader


@dataclass(frozen=True)
class LeaderOutput:
    cmd: FloatArray
    """(3,) [v_g^c, gamma^c, chi^c]."""
    rho: FloatArray | None
    """(REF_DIM,) the leader reference to publish (None while no plan is flown)."""
    plan_id: int
    """The plan being flown (-1: none)."""
    switched: bool
    """A new plan was taken this step."""
    altitude_target_m: float
    """The track's altitude abeam the leader (its altitude less the vertical error e_v), m."""
    altitude_rate_m_s: float
    """v_c sin gamma^c, m/s."""


class LeaderCore:
    """The leader's guidance on the current plan, and its rho (module docstring)."""

    def __init__(self, *, airframe: AirframeParams, cruise_m_s: float,
                 climb_rate_max_m_s: float, spacing: SpacingLimits, dt_control_s: float,
                 plan_timeout_s: float, slot_extent: float = 1.0) -> None:
        self.fleet = Fleet.uniform(1, airframe)
        self.params = guidance_params_for(airframe, cruise_m_s, climb_rate_max_m_s,
                                          dt_control_s)
        self.spacing = spacing
        self.dt = dt_control_s
        self.plan_timeout_s = plan_timeout_s
        self.slot_extent = slot_extent
        """The farthest slot from the leader, in spacing units (the schedule's E)."""
        self.state: guidance.GuidanceState | None = None
        self.schedule: SpacingSchedule | None = None
        self.profile: SpacingProfile | None = None
        self.d_goal = spacing.d_max_m
        self.finished_at: float | None = None

    @property
    def plan_id(self) -> int:
        return -1 if self.state is None else self.state.plan_id

    def offer_plan(self, plan_id: int, path_m: FloatArray, radii_m: FloatArray,
                   own: OwnState) -> bool:
        """Take a plan with a higher id than the current one; True when taken.

        Raises :class:`agent.guidance.PathError` for a path the guidance cannot fly
        (nothing changes then)."""
        if plan_id <= self.plan_id:
            return False
        poly = guidance.Polyline.of(path_m)
        tangents = guidance.Track.of(poly, self.params.turn_radius_m).tangent
        schedule = SpacingSchedule.of(poly.cum, radii_m, self.spacing,
                                      slot_extent=self.slot_extent, tangents_m=tangents,
                                      reaction_s=2.0 * self.dt)
        if self.state is None:
            self.state = guidance.start(poly, own.position_m, own.track, own.t, plan_id=plan_id)
        else:
            self.state = guidance.switch(self.state, poly, own.position_m, plan_id)
        self.schedule = schedule
        self.finished_at = None
        return True

    def spacing_steps(self) -> tuple[FloatArray, FloatArray]:
        """The current plan's spacing schedule as this leader flies it (at its cruise speed):
        (from_m (K-1,), levels_m (K,)), level k+1 asked for from progress from_m[k]; what
        the ``wire.Formation`` message publishes."""
        assert self.schedule is not None
        starts, levels = self.schedule.steps(self.params.cruise_speed_m_s)
        return starts[1:], levels

    def fresh(self, t: float) -> tuple[bool, str]:
        """Whether the leader has a current plan (stale: none, or finished > plan_s ago)."""
        if self.state is None:
            return False, "no plan"
        if self.finished_at is not None and t - self.finished_at > self.plan_timeout_s:
            return False, f"plan {self.plan_id} finished {t - self.finished_at:.0f} s ago"
        return True, ""

    def step(self, own: OwnState) -> LeaderOutput:
        """Guidance command and rho at own.t (requires a plan: :meth:`fresh`)."""
        assert self.state is not None and self.schedule is not None
        switched = self.state.track_s is None
        cmd, cmd_rate, self.state = guidance.command(self.state, own.position_m, own.t,
                                                     self.params)
        if self.finished_at is None and guidance.finished(self.state):
            self.finished_at = own.t
        goal = float(self.schedule.target(self.state.progress_m, self.params.cruise_speed_m_s))
        if self.profile is None:
            self.profile = SpacingProfile.constant(goal, own.t)
            self.d_goal = goal
        elif goal != self.d_goal:
            self.profile = self.profile.retarget(own.t, goal, self.spacing)
            self.d_goal = goal
        d = self.profile.evaluate(own.t)
        x0 = np.concatenate((own.position_m, own.track))
        rho = leader_reference(x0, cmd, cmd_rate, self.fleet, d, self.dt)
        e_v = self.state.errors[1]
        return LeaderOutput(cmd, rho, self.plan_id, switched,
                            float(own.position_m[2] - e_v), float(cmd[0] * math.sin(cmd[1])))


# ------------------------------------------------------------------------ follower


@dataclass(frozen=True)
class Heard:
    """One rho (the leader's, or a neighbour's estimate) as received."""

    rho: FloatArray
    """(REF_DIM,) at ``t``."""
    t: float
    """When it was valid, s (the receiver's clock)."""
    plan_id: int
    leader_t: float | None = None
    """The newest leader sample behind it, s (``wire.LeaderReference.leader_time_s``);
    None: ``t`` (the leader's own rho)."""

    @property
    def info_t(self) -> float:
        """How fresh the leader information in it is: ``leader_t``, at most ``t``."""
        return self.t if self.leader_t is None else min(self.leader_t, self.t)


@dataclass(frozen=True)
class FollowerOutput:
    cmd: FloatArray
    """(3,) [v_g^c, gamma^c, chi^c]."""
    u: FloatArray
    """(3,) the law's acceleration command, ENU m/s^2 (the velocity output's feed-forward)."""
    estimate: FloatArray | None
    """(REF_DIM,) this follower's estimate of rho at the step's time (distributed mode)."""
    slot_error_m: float
    """|r - r^d - delta|: distance to the (smoothed) slot, m."""
    plan_id: int
    altitude_target_m: float
    """The slot's altitude (r^d + delta)_z, m."""
    altitude_rate_m_s: float
    """Its rate (v^d + delta')_z, m/s."""
    leader_info_t: float
    """The newest leader sample the command (and the estimate) is built from, s."""


class FollowerCore:
    """Law (13) for one follower (its row ``index`` of A and K)."""

    def __init__(self, *, index: int, topology: Topology, slots: FloatArray,
                 law_mode: Literal["paper", "distributed"], gains: LawGains,
                 estimator_gains: EstimatorGains, airframe: AirframeParams,
                 dt_control_s: float, leader_timeout_s: float,
                 neighbour_timeout_s: float) -> None:
        self.i = index
        self.topology = topology
        self.slot = np.asarray(slots, dtype=np.float64)[index:index + 1]
        self.mode = law_mode
        self.gains = gains
        self.est_gains = estimator_gains
        self.fleet = Fleet.uniform(1, airframe)
        self.guard = SingularityGuard()
        self.gain = hold_gain(self.fleet, dt_control_s)
        self.dt = dt_control_s
        self.leader_timeout = leader_timeout_s
        self.neighbour_timeout = neighbour_timeout_s
        self.estimate: FloatArray | None = None
        self.estimate_t = 0.0
        self.info_t = -math.inf
        """The newest leader sample behind the estimate, s (:attr:`Heard.info_t`)."""
        self.plan_id = 0
        self._one = Topology.of([[0.0]], [1.0])

    def fresh(self, t: float, leader: Heard | None,
              neighbours: dict[int, Heard]) -> tuple[bool, str]:
        """Whether this follower has what its law needs (fresh within the timeouts)."""
        leader_ok = leader is not None and t - leader.t <= self.leader_timeout
        if self.mode == "paper":
            return (True, "") if leader_ok else (False, "leader rho stale")
        hears_leader = self.topology.K[self.i] > 0
        if hears_leader and leader_ok:
            return True, ""
        if any(self._neighbour_ok(t, h) for h in neighbours.values()):
            return True, ""
        return False, ("leader and neighbour estimates stale" if hears_leader
                       else "neighbour estimates stale")

    def _neighbour_ok(self, t: float, h: Heard) -> bool:
        """A neighbour's estimate is usable when it is fresh (``neighbour_s``) and so is the
        leader information in it (``leader_s`` + ``neighbour_s``: one relay's allowance on
        top of the leader's own timeout). Without the second test, followers that hear each
        other in a cycle keep a dead leader's estimate alive among themselves, each relay
        stamped fresh (:attr:`agent.wire.LeaderReference.leader_time_s`)."""
        return t - h.t <= self.neighbour_timeout and \
            t - h.info_t <= self.leader_timeout + self.neighbour_timeout

    def step(self, own: OwnState, leader: Heard | None,
             neighbours: dict[int, Heard]) -> FollowerOutput:
        """One control step at own.t (requires :meth:`fresh`). ``neighbours`` maps follower
        index j (row of A) to its estimate."""
        t = own.t
        r = own.position_m[None, :]
        v = own.velocity_m_s[None, :]
        if self.mode == "paper":
            assert leader is not None
            rho = estimator.predict(leader.rho[None, :], max(t - leader.t, 0.0))[0]
            # (L+K)^-1 e_x = -p: law (13)'s row i needs only its own error, so the law is
            # evaluated with a one-follower topology (the same numbers as the full one)
            out = paper_law(r, v, rho, self.slot, self._one, self.gains)
            ref = rho
            est = None
            self.plan_id = leader.plan_id
            self.info_t = leader.t
        else:
            ref = self._estimate(t, leader, neighbours)
            out = local_law(r, v, ref[None, :], self.slot, self.gains)
            est = ref
        cmd = track_command(own.track[None, :], out.u, self.fleet, self.guard, gain=self.gain)
        slot = ref[R_] + out.offsets.delta[0]
        slot_err = float(np.linalg.norm(r[0] - slot))
        return FollowerOutput(cmd.vc[0], out.u[0], est, slot_err, self.plan_id, float(slot[2]),
                              float(ref[V_][2] + out.offsets.delta_dot[0][2]), self.info_t)

    def _estimate(self, t: float, leader: Heard | None,
                  neighbours: dict[int, Heard]) -> FloatArray:
        """Correct the own estimate with the fresh inputs (each predicted to t), as
        :func:`agent.estimator.correct` for one row; stale ones are left out."""
        n = self.topology.size
        heard = np.zeros((n, REF_DIM))
        a_row = np.zeros((1, n))
        for j, h in neighbours.items():
            if self.topology.A[self.i, j] > 0 and self._neighbour_ok(t, h):
                heard[j] = estimator.predict(h.rho[None, :], max(t - h.t, 0.0))[0]
                a_row[0, j] = self.topology.A[self.i, j]
                self.plan_id = max(self.plan_id, h.plan_id)
                self.info_t = max(self.info_t, h.info_t)
        lead = None
        if leader is not None and self.topology.K[self.i] > 0 and \
                t - leader.t <= self.leader_timeout:
            lead = estimator.predict(leader.rho[None, :], max(t - leader.t, 0.0))[0]
            self.plan_id = max(self.plan_id, leader.plan_id)
            self.info_t = max(self.info_t, leader.t)
        if self.estimate is None:  # first fresh input: start from it
            self.estimate = lead if lead is not None else heard[np.flatnonzero(a_row[0])[0]]
            self.estimate_t = t - self.dt
        else:
            self.estimate = estimator.predict(self.estimate[None, :],
                                              max(t - self.estimate_t, 0.0))[0]
        self.estimate = estimator.correct(self.estimate[None, :], heard, a_row,
                                          self.topology.K[self.i:self.i + 1], lead,
                                          self.est_gains,
                                          max(t - self.estimate_t, MIN_CORRECTION_DT_S))[0]
        self.estimate_t = t
        return self.estimate.copy()


MIN_CORRECTION_DT_S = 1e-6
"""Floor of the time a correction integrates, s (the estimator needs dt > 0). The agent
steps a follower on every arrival as well as periodically, so the time since the last
correction can be far below the control period: beta = kappa dt must use the time that
really passed, not the period (which made two close steps correct twice as hard)."""


__all__ = [
    "DegradedPolicy",
    "FollowerCore",
    "FollowerOutput",
    "Heard",
    "LeaderCore",
    "LeaderOutput",
    "OwnState",
    "guidance_params_for",
    "leader_reference",
    "track_state",
]
