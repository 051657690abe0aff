"""The onboard agent's fixed-rate loop for one vehicle (issue 9 items 4-7).

One thread owns everything that is not Zenoh's: the MAVLink link (:mod:`agent.autopilot.link`,
pymavlink is not thread-safe), the role's core (:mod:`agent.roles`), the setpoint sink and
the publishing. Zenoh's callbacks only hand validated samples to the bus's
:class:`agent.bus.Inbox` (a latest-value slot per key under a lock), which the loop reads.

Each control period (:meth:`Runtime.step`, at ``rates.control_hz``; time from an injected
clock), and for a follower also on the arrival of the input it steers by (below):

1. poll the link (telemetry, acks), send our HEARTBEAT at 1 Hz (an onboard controller: it
   stops when the loop stops);
2. the role's step: the leader's guidance on the current plan (switching by plan id), the
   follower's law (13) + conversion (21) from the bus inputs its topology allows;
3. the degraded policy on stale inputs (:class:`agent.roles.DegradedPolicy`);
4. the phase machine: ``connect`` (autopilot HEARTBEAT) -> ``setup`` (streams, a fresh
   position) -> ``takeoff`` (only with ``--takeoff``) -> ``wait`` (inputs fresh) ->
   ``engage`` (the guided mode: PX4 OFFBOARD after a setpoint, ArduPilot GUIDED, streaming
   from its ACCEPTED answer on, confirmed from HEARTBEAT, retried) -> ``fly`` (setpoints:
   rule below) ->
   ``loiter`` (the degraded policy's second stage: the autopilot's own loiter, no
   streaming), ``recover`` (the autopilot's own setpoint-loss failsafe after the agent's
   own streaming gap: streaming again, the guided mode re-selected if the autopilot does
   not return to it by itself) or ``override`` (somebody else changed the mode: the agent
   stops streaming and waits until the guided mode is back);
5. publish the vehicle's state (and the leader's rho, or the follower's estimate) at
   ``rates.state_hz``, and events on every transition.

Setpoint rule (:meth:`Runtime._setpoint_due`, :func:`run_loop`): a follower's steering
input is the leader's rho when it hears it, else its neighbours' estimates (the *trigger
keys*). Zenoh's callback wakes the loop's wait (:class:`Wake`, the bus's ``notify`` hook:
a :class:`threading.Event`, set and nothing else) when one of them arrives; the loop then
steps at once (that step takes the place of the next periodic one: the period restarts
from it), and a step that sees a newer input than the last setpoint carried sends a
setpoint at once, unless the previous input-triggered setpoint left less than
``1 / RunOptions.max_setpoint_hz`` ago (then it is sent when that has passed). The fixed
rate stays a floor: a setpoint is also sent whenever ``1 / rates.setpoint_hz`` passed since
the last one (the floor schedule restarts at each input-triggered setpoint). So the
stream's gaps are at most ``1 / setpoint_hz`` (plus less than a control period) while it
streams, input-triggered setpoints are at most ``max_setpoint_hz``, and a flood of
arrivals cannot make more than max(``control_hz``, ``max_setpoint_hz``) steps per second
(the periodic step serves the arrivals when it comes first). The leader has no trigger
keys: it steps at the fixed rate.

Safety: setpoints are computed each time from fresh telemetry; with the own position older
than :attr:`RunOptions.own_stale_s` nothing is sent, and a stalled loop sends nothing at
all (there is no second thread re-sending old setpoints), so the autopilot's own offboard
failsafe fires (PX4: COM_OF_LOSS_T). On the way out (SIGINT / SIGTERM, a fatal error) the
vehicle is put in its loiter mode, confirmed from HEARTBEAT: ArduPlane's heading override
never times out by itself.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from agent import wire
from agent.autopilot.flavours import Flavour, FlavourError, flavour_for
from agent.autopilot.link import Link, PendingCommand
from agent.autopilot.sinks import SetpointSink, SinkInput, make_sink
from agent.bus import BusError, SwarmBus, hearing_of
from agent.config import MissionConfig
from agent.formation import A_, REF_DIM
from agent.outputs import TrackCmd
from agent.roles import DegradedPolicy, FollowerCore, Heard, LeaderCore, OwnState, track_state

LOG = logging.getLogger("swarmlink.agent")
FloatArray = npt.NDArray[np.float64]


COMPANION_PARAMS_S = 10.0
"""The companion-loss failsafe's parameters must be read and confirmed within this, s
(:meth:`Runtime._companion_failsafe`)."""


def _same_param(a: float, b: float) -> bool:
    """A parameter's echo equals the value sent (REAL32 rounding allowed)."""
    return abs(a - b) <= 1e-4 * max(1.0, abs(b))


STREAM_GAP_S = 0.5
"""A gap between two setpoints longer than this ends a stream (the state's setpoint rate
starts again a second after the next setpoint)."""


class AgentError(RuntimeError):
    """A runtime failure the agent cannot continue after (exit code 1)."""


@dataclass(frozen=True, kw_only=True)
class RunOptions:
    """Options of ``swarm-agent run`` beyond the mission config."""

    vehicle_id: int
    """This agent's vehicle (mission id)."""
    takeoff_alt_m: float | None = None
    """Arm and take off to this height above home before engaging (None: the vehicle is
    already flying; the agent never arms it then)."""
    startup_timeout_s: float = 120.0
    """Connect, setup and takeoff must finish within this, s (arming is retried meanwhile:
    ArduPlane SITL is armable after about 23 s, ArduCopter about 42 s)."""
    own_stale_s: float = 0.5
    """The own position is too old to steer with after this, s."""
    stall_s: float = 0.5
    """A control period that starts this late is reported as a loop stall, s."""
    safe_mode_timeout_s: float = 5.0
    """How long shutdown tries to confirm the safe mode, s."""
    signing_key: bytes | None = None
    """MAVLink 2 signing key of the link (``vehicles[].signing_key_file``); None: unsigned."""
    max_setpoint_hz: float = 50.0
    """At most this many input-triggered setpoints (and steps on arrival) per second: an
    arrival less than ``1 / max_setpoint_hz`` after the previous input-triggered setpoint
    waits for it (module docstring). 50 Hz: the rate a leader publishes rho at by default
    (``rates.state_hz``), so each of its samples is sent on at once."""

    def __post_init__(self) -> None:
        for name in ("startup_timeout_s", "own_stale_s", "stall_s", "safe_mode_timeout_s",
                     "max_setpoint_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")


PHASES = ("connect", "setup", "takeoff", "wait", "engage", "fly", "loiter", "recover",
          "override")


class Runtime:
    """One vehicle's agent (module docstring). ``clock`` gives seconds (Unix time by
    default: stamps on the bus are compared across processes)."""

    def __init__(self, config: MissionConfig, options: RunOptions, link: Link, bus: SwarmBus,
                 *, clock: Callable[[], float] = time.time,
                 log: logging.Logger = LOG) -> None:
        self.cfg = config
        self.opt = options
        if link.clock is not clock:
            raise ValueError("the link and the runtime must share one clock")
        self.link = link
        self.bus = bus
        self.clock = clock
        self.log = log
        self.vehicle = config.vehicle(options.vehicle_id)
        self.af_cfg = self.vehicle.airframe_params
        self.af = self.af_cfg.to_params()
        self.dt = 1.0 / config.rates.control_hz
        self.role = self.vehicle.role
        t = config.timeouts
        if self.role == "leader":
            self.leader: LeaderCore | None = LeaderCore(
                airframe=self.af, cruise_m_s=self.af_cfg.cruise_m_s,
                climb_rate_max_m_s=self.af_cfg.climb_rate_max_m_s,
                spacing=config.formation.spacing.to_limits(), dt_control_s=self.dt,
                plan_timeout_s=t.plan_s,
                slot_extent=float(np.linalg.norm(np.array(config.slots), axis=1).max()))
            self.follower: FollowerCore | None = None
            self.index = -1
        else:
            self.leader = None
            self.index = config.follower_index(options.vehicle_id)
            self.follower = FollowerCore(
                index=self.index, topology=config.topology, slots=np.array(config.slots),
                law_mode=config.law_mode, gains=config.gains.law(),
                estimator_gains=config.gains.estimator(), airframe=self.af,
                dt_control_s=self.dt, leader_timeout_s=t.leader_s,
                neighbour_timeout_s=t.neighbour_s)
        self.policy = DegradedPolicy(hold_s=t.degraded_hold_s)
        self.sink: SetpointSink = make_sink(
            self.vehicle.output, home=config.home, v_min_m_s=self.af_cfg.v_min_m_s,
            v_max_m_s=self.af_cfg.v_max_m_s, turn_rate_max_rad_s=self.af.chi_rate_max_rad_s,
            ack_s=t.ack_s, c3_per_s=self.af.c3_per_s,
            turn_first_above_m_s=self.af_cfg.cruise_m_s if self.vehicle.role == "follower"
            else None)
        self.hearing = hearing_of(config, options.vehicle_id)
        self.follower_ids = [v.id for v in config.followers]
        leader_id = config.leader.id
        self.leader_rho_key = bus.keys.rho(leader_id) if leader_id in self.hearing.rhos else None
        """The leader's rho key when this vehicle hears it (fixed by the topology)."""
        self.neighbour_rho_keys = [(j, bus.keys.rho(fid)) for j, fid in enumerate(self.follower_ids)
                                   if fid in self.hearing.rhos and fid != options.vehicle_id]
        """(row j of A, rho key) of the followers this vehicle hears."""
        self.trigger_keys: tuple[str, ...] = () if self.follower is None else (
            (self.leader_rho_key,) if self.leader_rho_key is not None
            else tuple(key for _, key in self.neighbour_rho_keys))
        """The inputs whose arrival makes a setpoint due (module docstring): the leader's
        rho when this follower hears it, else its neighbours' estimates; none for the
        leader."""
        self.phase = "connect"
        self.phase_since = clock()
        self.started = self.phase_since
        self.flavour: Flavour | None = None
        self.cmd: FloatArray | None = None
        self.accel: FloatArray | None = None
        self.rho_out: FloatArray | None = None
        self.rho_leader_t: float | None = None
        """The newest leader sample behind a follower's estimate (its ``leader_time_s``)."""
        self.alt_target: tuple[float, float] | None = None
        """(altitude, rate) the role wants, ENU m and m/s (the plane outputs' altitude)."""
        self.plan_id = 0
        self.last_heartbeat_sent = -math.inf
        self.last_setpoint = -math.inf
        self.sent_times: deque[float] = deque(maxlen=1000)
        """When the setpoints of the last second or so left (the state's setpoint rate)."""
        self.streaming_since = math.inf
        self.next_setpoint = -math.inf
        """When the next setpoint is due by the floor rate (:meth:`_setpoint_due`)."""
        self.min_trigger_gap_s = 1.0 / options.max_setpoint_hz
        self.last_triggered = -math.inf
        """When the last input-triggered setpoint was sent."""
        self.core_inputs: tuple[tuple[float, int], ...] | None = None
        """(time_s, seq) of the trigger keys' samples the current command was computed
        from (None: no command from them)."""
        self.sent_inputs: tuple[tuple[float, int], ...] | None = None
        """The same for the last setpoint sent."""
        self.deferred_until: float | None = None
        """A newer input waits for this time (``max_setpoint_hz``); set by the step."""
        self.setpoints_triggered = 0
        self.last_state = -math.inf
        self.last_try = -math.inf
        self.pending: PendingCommand | None = None
        self.setpoints_sent = 0
        self.setpoints_in_phase = 0
        self.seq = {"state": 0, "rho": 0, "event": 0}
        self.flags: set[str] = set()
        self.events_sent: deque[tuple[str, str]] = deque(maxlen=200)
        """The latest events (kind, text), for logs and tests."""
        self.slot_error_m = math.nan
        self.failsafe_mode = ""
        """The autopilot's failsafe mode the agent is recovering from (phase ``recover``)."""
        self.companion_wants: dict[str, tuple[float, int]] | None = None
        """The companion-loss failsafe's parameter values (:meth:`_companion_failsafe`)."""
        self.companion_restore: dict[str, tuple[float, int]] = {}
        """The values they had before the agent changed them (restored on a clean stop)."""
        self.companion_armed = False
        self.companion_since = math.inf
        self.companion_last_try = -math.inf

    # ------------------------------------------------------------------ helpers

    def event(self, kind: str, text: str, severity: str = "info") -> None:
        """Publish an event (and log it)."""
        getattr(self.log, "warning" if severity in ("warning", "error", "critical")
                else "info")("vehicle %d: %s: %s", self.vehicle.id, kind, text)
        self.events_sent.append((kind, text))
        try:
            self.bus.publish_event(wire.build(
                wire.Event, source=f"vehicle.{self.vehicle.id}", time_s=max(self.clock(), 0.0),
                seq=self.seq["event"], kind=kind, severity=severity, text=text[:500],
                vehicle_id=self.vehicle.id))
            self.seq["event"] += 1
        except Exception as exc:  # a closed bus must not stop a safety action
            self.log.debug("event not published: %s", exc)

    def _enter(self, phase: str, now: float) -> None:
        if phase != self.phase:
            self.log.info("vehicle %d: phase %s -> %s", self.vehicle.id, self.phase, phase)
            self.phase, self.phase_since = phase, now
            self.pending = None
            self.last_try = -math.inf
            self.setpoints_in_phase = 0

    def own_state(self, now: float) -> OwnState | None:
        te = self.link.telemetry
        if te.position_t is None or now - te.position_t > self.opt.own_stale_s:
            return None
        # the position as of now: valid at position_sample_t (<= position_t <= now: its
        # read delay taken out, agent.autopilot.link.SampleClock), carried on at its
        # velocity (2 m per 20 ms at 100 m/s: the state's stamp and the law's input agree)
        valid = te.position_t if te.position_sample_t is None else te.position_sample_t
        age = max(now - valid, 0.0)
        return OwnState(t=now, position_m=te.position_enu_m + age * te.velocity_enu_m_s,
                        velocity_m_s=te.velocity_enu_m_s.copy())

    def _heard(self, msg: wire.LeaderReference | None, now: float) -> Heard | None:
        if msg is None:
            return None
        return Heard(msg.to_array(), min(msg.time_s, now), msg.plan_id,
                     min(msg.leader_time_s, now))

    # ------------------------------------------------------------------ core

    def _core(self, own: OwnState) -> tuple[bool, str]:
        """Run the role's step; sets :attr:`cmd`; returns (fresh, reason)."""
        now = own.t
        if self.leader is not None:
            plan = self.bus.inbox.latest(self.bus.keys.plan)
            if plan is not None and plan.flyable and plan.plan_id > self.leader.plan_id:
                try:
                    if self.leader.offer_plan(plan.plan_id, plan.path_array(),
                                              np.array(plan.safety_radii_m), own):
                        self.event("plan_switched", f"flying plan {plan.plan_id}")
                        self._publish_formation(plan)
                except ValueError as exc:
                    if f"plan{plan.plan_id}" not in self.flags:
                        self.flags.add(f"plan{plan.plan_id}")
                        self.event("plan_refused", f"plan {plan.plan_id}: {exc}", "warning")
            fresh, reason = self.leader.fresh(now)
            if fresh:
                out = self.leader.step(own)
                self.cmd, self.rho_out, self.plan_id = out.cmd, out.rho, out.plan_id
                self.accel = None if out.rho is None else out.rho[A_].copy()
                self.alt_target = (out.altitude_target_m, out.altitude_rate_m_s)
            return fresh, reason
        assert self.follower is not None
        inbox = self.bus.inbox
        read = {key: inbox.latest(key) for key in
                ([self.leader_rho_key] if self.leader_rho_key is not None else [])
                + [key for _, key in self.neighbour_rho_keys]}
        leader = None if self.leader_rho_key is None else \
            self._heard(read[self.leader_rho_key], now)
        neighbours: dict[int, Heard] = {}
        for j, key in self.neighbour_rho_keys:
            h = self._heard(read[key], now)
            if h is not None:
                neighbours[j] = h
        fresh, reason = self.follower.fresh(now, leader, neighbours)
        if fresh:
            fo = self.follower.step(own, leader, neighbours)
            # the trigger-key samples this command comes from (one read: a sample arriving
            # meanwhile is newer than these and triggers the next step's setpoint)
            self.core_inputs = tuple((m.time_s, m.seq) for m in
                                     (read[key] for key in self.trigger_keys) if m is not None)
            self.cmd, self.accel, self.plan_id = fo.cmd, fo.u, fo.plan_id
            self.rho_out = fo.estimate
            self.rho_leader_t = fo.leader_info_t
            self.slot_error_m = fo.slot_error_m
            self.alt_target = (fo.altitude_target_m, fo.altitude_rate_m_s)
        return fresh, reason

    def _publish_formation(self, plan: wire.Plan) -> None:
        """The formation with the spacing schedule of the plan taken, as the leader flies it
        (:meth:`LeaderCore.spacing_steps`), version = plan id, so a newer plan's schedule
        always wins; a holder of a higher version (a ground station) keeps its."""
        held = self.bus.inbox.latest(self.bus.keys.formation)
        if held is not None and held.version >= plan.plan_id:
            return
        assert self.leader is not None
        steps_m, levels_m = self.leader.spacing_steps()
        topo = self.cfg.topology
        try:
            self.bus.publish_formation(wire.build(
                wire.Formation, version=plan.plan_id, time_s=self.clock(),
                law_mode=self.cfg.law_mode, shape=self.cfg.formation.shape,
                follower_ids=self.follower_ids, slots=[list(s) for s in self.cfg.slots],
                topology_version=0, A=topo.A.tolist(), K=topo.K.tolist(),
                spacing_plan_id=plan.plan_id, spacing_levels_m=levels_m.tolist(),
                spacing_from_m=steps_m.tolist()))
        except (wire.WireError, BusError) as exc:
            self.log.warning("vehicle %d: formation not published: %s", self.vehicle.id, exc)

    # ------------------------------------------------------------------ one step

    def step(self) -> None:
        """One control period (or a step on an input's arrival: :func:`run_loop`)."""
        self.deferred_until = None
        self.link.poll()
        # after the poll: a backlog drained after a stall must not carry positions newer
        # than the step's time (a state once claimed a position 0.21 s ahead of its stamp)
        now = self.clock()
        if now - self.last_heartbeat_sent >= 1.0:
            self.link.heartbeat()
            self.last_heartbeat_sent = now
        te = self.link.telemetry
        hb_ok = te.heartbeat_t is not None and now - te.heartbeat_t <= self.cfg.timeouts.heartbeat_s
        if self.phase == "connect":
            self._connect(now, hb_ok)
            return
        if not hb_ok:
            if "hb_lost" not in self.flags:
                self.flags.add("hb_lost")
                self.event("link_lost", f"no autopilot HEARTBEAT for over "
                           f"{self.cfg.timeouts.heartbeat_s:g} s: not streaming", "error")
            return
        if "hb_lost" in self.flags:
            self.flags.discard("hb_lost")
            self.event("link_recovered", "autopilot HEARTBEAT back")
        own = self.own_state(now)
        if own is None:
            if self.phase == "fly" and "own_stale" not in self.flags:
                self.flags.add("own_stale")
                self.event("telemetry_stale", "own position older than "
                           f"{self.opt.own_stale_s:g} s: not streaming", "warning")
            if self.phase in ("setup", "takeoff") and now - self.started > \
                    self.opt.startup_timeout_s:
                raise AgentError(f"no position from the autopilot within "
                                 f"{self.opt.startup_timeout_s:g} s")
            if self.phase == "setup":
                self._setup(now, None)
            return
        if "own_stale" in self.flags:
            self.flags.discard("own_stale")
            self.event("telemetry_recovered", "own position fresh again")
        fresh, reason = self._core(own)
        before, after = self.policy.update(fresh, reason, own)
        if self.phase in ("fly", "loiter", "engage", "recover") and before != after:
            if after == "hold":
                self.event("degraded", f"{reason}: holding course "
                           f"{math.degrees(self.policy.hold_course_rad):.0f} deg and altitude "
                           f"{self.policy.hold_altitude_m:.0f} m for "
                           f"{self.policy.hold_s:g} s", "warning")
            elif after == "loiter":
                self.event("degraded_loiter", f"{self.policy.reason} for "
                           f"{self.policy.hold_s:g} s: handing over to the autopilot's "
                           f"{self.flavour.safe_mode if self.flavour else 'loiter'}",
                           "warning")
            elif after == "ok":
                self.event("recovered", f"inputs fresh again (was {before})")
        if self.policy.health == "hold":
            self.cmd = self.policy.hold_command(own, self.af_cfg.cruise_m_s, self.af,
                                                self.af_cfg.climb_rate_max_m_s)
            self.accel = None
            self.alt_target = (self.policy.hold_altitude_m, 0.0)
        getattr(self, f"_{self.phase}")(now, own)
        if now - self.last_state >= 1.0 / self.cfg.rates.state_hz - 1e-6:
            self._publish(now, own)
            self.last_state = now

    # ------------------------------------------------------------------ phases

    def _connect(self, now: float, hb_ok: bool) -> None:
        te = self.link.telemetry
        if not hb_ok:
            if now - self.started > self.opt.startup_timeout_s:
                raise AgentError(f"no HEARTBEAT from system {self.vehicle.sysid} on "
                                 f"{self.link.url} within {self.opt.startup_timeout_s:g} s")
            return
        assert te.autopilot is not None and te.mav_type is not None
        try:
            self.flavour = flavour_for(te.autopilot, te.mav_type)
        except FlavourError as exc:
            raise AgentError(str(exc)) from None
        self.event("connected", f"{self.flavour.name} autopilot, system {self.vehicle.sysid}, "
                   f"mode {self.flavour.mode_name(te.custom_mode)}, output "
                   f"{self.vehicle.output}")
        pos_hz = min(self.cfg.rates.control_hz, 50.0)
        asked = self.flavour.request_streams(self.link, position_hz=pos_hz,
                                             timeout_s=self.cfg.timeouts.ack_s)
        for name in self.flavour.loss_params:  # what the autopilot does on a gap
            self.link.param_request(name)
        if self.cfg.timeouts.companion_loss_s > 0.0:
            for name in self.flavour.companion_params:
                self.link.param_request(name)
        self.sink.prepare(self.link, now)
        self._enter("setup", now)
        self.pending = asked[-1] if asked else None

    def _setup(self, now: float, own: OwnState | None) -> None:
        if self.pending is not None:
            p = self.pending
            if p.result is not None or p.expired(now):
                if not p.accepted and "streams" not in self.flags:
                    self.flags.add("streams")
                    self.event("streams", f"{p.describe()} (telemetry at the default rates)",
                               "warning")
                self.pending = None
        if own is None or not self._companion_failsafe(now):
            return
        te = self.link.telemetry
        if self.opt.takeoff_alt_m is not None and not (
                te.armed and te.relative_alt_m > 0.8 * self.opt.takeoff_alt_m):
            self._enter("takeoff", now)
        else:
            self._enter("wait", now)

    def _companion_failsafe(self, now: float) -> bool:
        """Setup's last step: the autopilot's own failsafe on the agent's HEARTBEAT
        (:meth:`Flavour.companion_failsafe`, ``timeouts.companion_loss_s``), each value
        confirmed by its PARAM_VALUE echo (reads and sets re-sent each second: a lost
        PARAM_SET must not leave it unarmed). True once armed, or when there is nothing to
        arm; an autopilot that does not answer within ``COMPANION_PARAMS_S`` is an error
        (no flight without it unless the config turns it off)."""
        fl, loss = self.flavour, self.cfg.timeouts.companion_loss_s
        if fl is None or self.companion_armed or loss == 0.0 or not fl.companion_params:
            return True
        params = self.link.params
        self.companion_since = min(self.companion_since, now)
        if self.companion_wants is None:
            wants = fl.companion_failsafe(self.link, sysid=self.vehicle.sysid, timeout_s=loss)
            if wants is not None:
                self.companion_wants = wants
                self.companion_restore = {
                    name: (params[name][0], ptype) for name, (value, ptype) in wants.items()
                    if name in params and not _same_param(params[name][0], value)}
        wants = self.companion_wants
        if wants is None:
            missing = [n for n in fl.companion_params if n not in params]
            what = f"parameters not read ({', '.join(missing)})"
        else:
            missing = [n for n, (v, _) in wants.items()
                       if n not in params or not _same_param(params[n][0], v)]
            what = f"parameters not confirmed ({', '.join(missing)})"
            if not missing:
                self.companion_armed = True
                gcs = next(n for n in wants if n not in ("FS_GCS_ENABL", "FS_LONG_ACTN",
                                                         "FS_LONG_TIMEOUT"))
                act = int(wants.get("FS_LONG_ACTN", (1.0, 0))[0])
                self.event("companion_failsafe",
                           f"{fl.name}: leaves {fl.guided_mode} for "
                           f"{getattr(fl, 'FS_LONG_ACTIONS', {}).get(act, act)} {loss:g} s "
                           f"after the agent's HEARTBEAT stops ({gcs} {self.vehicle.sysid}; "
                           f"restored on a clean stop: {sorted(self.companion_restore)})")
                return True
        if now - self.companion_since > COMPANION_PARAMS_S:
            raise AgentError(f"{fl.name}: the companion-loss failsafe cannot be armed: {what} "
                             f"within {COMPANION_PARAMS_S:g} s (timeouts.companion_loss_s = 0 "
                             "flies without it)")
        if now - self.companion_last_try >= 1.0:
            self.companion_last_try = now
            for name in missing:
                if wants is None:
                    self.link.param_request(name)
                else:
                    self.link.param_set(name, *wants[name])
        return False

    def _restore_companion_failsafe(self, deadline: float) -> None:
        """A clean stop with the vehicle safe: the values :meth:`_companion_failsafe`
        changed are set back (confirmed by their echoes until ``deadline``, monotonic), so
        the loiter the agent left is not turned into the failsafe's action once its
        HEARTBEAT stops."""
        if not self.companion_restore:
            return
        params = self.link.params
        last = -math.inf
        deadline = max(deadline, time.monotonic() + 2.0)
        while True:
            self.link.poll()
            left = [n for n, (v, _) in self.companion_restore.items()
                    if n not in params or not _same_param(params[n][0], v)]
            if not left:
                self.event("companion_failsafe_off", "the autopilot's failsafe parameters "
                           f"restored ({', '.join(sorted(self.companion_restore))})")
                return
            if time.monotonic() >= deadline:
                break
            if time.monotonic() - last >= 0.5:
                last = time.monotonic()
                for name in left:
                    self.link.param_set(name, *self.companion_restore[name])
                self.link.heartbeat()
            time.sleep(0.02)
        self.event("companion_failsafe_left", f"{', '.join(left)} not restored: the "
                   "autopilot's failsafe acts once the agent's HEARTBEAT stops", "warning")

    def _takeoff(self, now: float, own: OwnState) -> None:
        assert self.flavour is not None and self.opt.takeoff_alt_m is not None
        te = self.link.telemetry
        if now - self.started > self.opt.startup_timeout_s:
            raise AgentError(f"takeoff not done within {self.opt.startup_timeout_s:g} s"
                             + (f" (last: {self.pending.describe()})" if self.pending else ""))
        if te.armed and te.relative_alt_m >= 0.8 * self.opt.takeoff_alt_m:
            self.event("takeoff_done", f"at {te.relative_alt_m:.0f} m")
            self._enter("wait", now)
            return
        if now - self.last_try < max(self.cfg.timeouts.ack_s, 1.0):
            return
        if self.pending is not None and self.pending.result not in (None, 0):
            self.log.info("vehicle %d: %s, retrying", self.vehicle.id, self.pending.describe())
        self.pending = self.flavour.takeoff_step(
            self.link, te, altitude_m=self.opt.takeoff_alt_m,
            home_alt_amsl_m=self.cfg.home.alt_m, timeout_s=self.cfg.timeouts.ack_s)
        self.last_try = now

    def _wait(self, now: float, own: OwnState) -> None:
        if self.policy.health == "ok" and self.cmd is not None:
            self._enter("engage", now)

    def _engage(self, now: float, own: OwnState) -> None:
        assert self.flavour is not None
        fl, te = self.flavour, self.link.telemetry
        if self.policy.health == "loiter":
            self._enter("loiter", now)
            return
        if fl.in_guided(te):
            self.event("engaged", f"{fl.guided_mode}, flying {self.role}")
            self.sink.prepare(self.link, now)
            self._enter("fly", now)
            self._emit(now, own)
            return
        streaming = self.setpoints_in_phase > 0
        acked = streaming or (self.pending is not None and self.pending.accepted)
        if acked and not streaming and not fl.needs_setpoint_before_guided:
            self.sink.prepare(self.link, now)  # a new guided session
        if fl.needs_setpoint_before_guided or acked:
            # PX4: OFFBOARD needs a setpoint younger than COM_OF_LOSS_T (one is enough).
            # Once the guided mode's DO_SET_MODE is ACCEPTED the autopilot is in it (the
            # HEARTBEAT that confirms it comes up to 1 s later): stream from then on, or
            # ArduPlane GUIDED flies its entry loiter (a full-bank turn about the entry
            # point) until the confirmation; measured online: the leader 31 deg off the
            # plan's straight lead-in in 0.95 s, the first plan's S-turn (README Demo
            # status). A wrong ACK costs nothing: GUIDED_CHANGE_* outside GUIDED fail.
            due = self._setpoint_due(now)
            if due:
                self._emit(now, own, due)
            if self.setpoints_in_phase < 1:
                return
        if now - self.last_try >= max(self.cfg.timeouts.ack_s, 1.0):
            if self.pending is not None and self.pending.result not in (None, 0):
                self.log.info("vehicle %d: %s", self.vehicle.id, self.pending.describe())
            self.pending = fl.set_mode(self.link, fl.guided_mode, armed=te.armed,
                                       timeout_s=self.cfg.timeouts.ack_s)
            self.last_try = now
            if now - self.phase_since > 20.0 and "engage_slow" not in self.flags:
                self.flags.add("engage_slow")
                self.event("engage_slow", f"{fl.guided_mode} not confirmed after 20 s "
                           f"(mode {fl.mode_name(te.custom_mode)}); retrying", "warning")

    def _fly(self, now: float, own: OwnState) -> None:
        assert self.flavour is not None
        fl, te = self.flavour, self.link.telemetry
        if not fl.in_guided(te):
            # Our own failsafe or an override? The autopilot's setpoint-loss failsafe can
            # only have fired if the agent itself sent nothing for its timeout (a loop
            # stall, stale telemetry): then the mode is the documented fallback and the gap
            # is at least the timeout (the autopilot counts from the setpoint's arrival,
            # later than its sending). Anything else is somebody else's choice.
            gap = now - self.last_setpoint
            fs = fl.own_failsafe(self.link)
            if fs is not None and fl.in_mode(te, fs[1]) and gap >= 0.9 * fs[0]:
                self.failsafe_mode = fs[1]
                self.event("own_failsafe", f"{fs[1]} after the agent's own {gap:.1f} s "
                           f"setpoint gap (timeout {fs[0]:g} s): streaming again, "
                           f"{fl.guided_mode} expected back", "warning")
                self._enter("recover", now)
                self._recover(now, own)
                return
            self._overridden(now, "by the autopilot or another client")
            return
        if not self._stream_or_loiter(now, own):
            return
        for problem in self.sink.problems(now):
            self.event("command_refused", problem, "warning")

    def _loiter(self, now: float, own: OwnState) -> None:
        assert self.flavour is not None
        fl, te = self.flavour, self.link.telemetry
        if self.policy.health == "ok":
            self._enter("engage", now)
            return
        if not fl.in_mode(te, fl.safe_mode) and now - self.last_try >= max(
                self.cfg.timeouts.ack_s, 1.0):
            self.pending = fl.set_mode(self.link, fl.safe_mode, armed=te.armed,
                                       timeout_s=self.cfg.timeouts.ack_s)
            self.last_try = now

    def _recover(self, now: float, own: OwnState) -> None:
        """After the autopilot's own failsafe (:meth:`_fly`): stream again (PX4 clears the
        fallback and re-enters OFFBOARD on the next setpoint); if the guided mode is not
        back within ``ack_s``, select it; any other mode change meanwhile is an override."""
        assert self.flavour is not None
        fl, te = self.flavour, self.link.telemetry
        if fl.in_guided(te):
            self.event("engaged", f"{fl.guided_mode} back after the failsafe: flying again")
            self.sink.prepare(self.link, now)
            self._enter("fly", now)
            self._emit(now, own)
            return
        if not fl.in_mode(te, self.failsafe_mode):
            self._overridden(now, f"during the recovery from {self.failsafe_mode}")
            return
        if not self._stream_or_loiter(now, own):
            return
        ack = max(self.cfg.timeouts.ack_s, 1.0)
        if now - self.phase_since >= ack and now - self.last_try >= ack:
            self.pending = fl.set_mode(self.link, fl.guided_mode, armed=te.armed,
                                       timeout_s=self.cfg.timeouts.ack_s)
            self.last_try = now

    def _overridden(self, now: float, how: str) -> None:
        """Someone else chose the mode: report it and stop streaming until the guided mode
        is back (:meth:`_override`)."""
        assert self.flavour is not None
        fl, te = self.flavour, self.link.telemetry
        self.event("override", f"mode changed to {fl.mode_name(te.custom_mode)} {how}: not "
                   f"streaming until {fl.guided_mode} is back", "warning")
        self._enter("override", now)

    def _stream_or_loiter(self, now: float, own: OwnState) -> bool:
        """Hand over to the autopilot's loiter when the degraded policy says so (False),
        else send the setpoint when it is due (True)."""
        if self.policy.health == "loiter":
            self._enter("loiter", now)
            self._loiter(now, own)
            return False
        due = self._setpoint_due(now)
        if due:
            self._emit(now, own, due)
        return True

    def _override(self, now: float, own: OwnState) -> None:
        assert self.flavour is not None
        if self.flavour.in_guided(self.link.telemetry):
            self.event("engaged", f"{self.flavour.guided_mode} back: flying again")
            self.sink.prepare(self.link, now)
            self._enter("fly", now)

    def _setpoint_due(self, now: float) -> str:
        """Why a setpoint is due now: ``"input"``, ``"floor"`` or ``""`` (not due).

        ``input``: the command was computed from a newer trigger-key sample than the last
        setpoint carried (:attr:`trigger_keys`), and the previous input-triggered setpoint
        is at least ``1 / max_setpoint_hz`` old (else :attr:`deferred_until` says when).

        ``floor``: setpoints at ``rates.setpoint_hz`` on average even when its period is
        not a multiple of the control period (20 Hz on a 50 Hz loop: 2 and 3 periods in
        turn; waiting a whole period each time would give 16.7 Hz): a schedule advanced by
        one setpoint period per floor setpoint, sent from half a control period before it
        is due, and restarted one period after each input-triggered setpoint. After a gap
        (a stall, a phase without streaming) it restarts from now: no burst, never an old
        setpoint re-sent (every setpoint is computed in the step that sends it)."""
        if self.core_inputs is not None and self.core_inputs != self.sent_inputs:
            if now - self.last_triggered >= self.min_trigger_gap_s - 1e-6:
                return "input"
            self.deferred_until = self.last_triggered + self.min_trigger_gap_s
        return "floor" if now >= self.next_setpoint - 0.5 * self.dt else ""

    def trigger_delay(self) -> float | None:
        """Seconds until a newer input held back by ``max_setpoint_hz`` may be sent (the
        loop steps then), or None when none is waiting."""
        if self.deferred_until is None:
            return None
        return max(self.deferred_until - self.clock(), 0.0)

    def _emit(self, now: float, own: OwnState, why: str = "floor") -> None:
        if self.cmd is None:
            return
        period = 1.0 / self.cfg.rates.setpoint_hz
        if why == "input":
            self.next_setpoint = now + period
            self.last_triggered = now
            self.setpoints_triggered += 1
        else:
            self.next_setpoint = self.next_setpoint + period if \
                now - self.next_setpoint < period else now + period
        self.sent_inputs = self.core_inputs
        self.deferred_until = None
        te = self.link.telemetry
        wind = 0.0
        if te.airspeed_m_s is not None and te.groundspeed_m_s is not None:
            wind = float(np.clip(te.airspeed_m_s - te.groundspeed_m_s, -10.0, 10.0))
        cmd = TrackCmd(float(self.cmd[0]), float(self.cmd[1]), float(self.cmd[2]))
        self.sink.emit(self.link, cmd, SinkInput(
            now_s=now, position_enu_m=own.position_m, relative_alt_m=te.relative_alt_m,
            accel_enu_m_s2=self.accel, airspeed_minus_groundspeed_m_s=wind,
            altitude_target_m=None if self.alt_target is None else self.alt_target[0],
            altitude_target_rate_m_s=0.0 if self.alt_target is None else self.alt_target[1]))
        if now - self.last_setpoint > STREAM_GAP_S:
            self.streaming_since = now
        self.last_setpoint = now
        self.sent_times.append(now)
        self.setpoints_sent += 1
        self.setpoints_in_phase += 1

    # ------------------------------------------------------------------ publishing

    def _setpoint_rate(self, now: float) -> float | None:
        """Setpoints sent in the last second, Hz; None unless streaming for a second."""
        if now - self.last_setpoint > STREAM_GAP_S or now - self.streaming_since < 1.0:
            return None
        while self.sent_times and self.sent_times[0] <= now - 1.0:
            self.sent_times.popleft()
        return float(len(self.sent_times))

    def _publish(self, now: float, own: OwnState) -> None:
        te = self.link.telemetry
        V = track_state(own.velocity_m_s)
        health = {"ok": "ok", "hold": "degraded", "loiter": "degraded"}[self.policy.health]
        if self.phase in ("override", "recover"):
            health = "failsafe"
        mode = self.flavour.mode_name(te.custom_mode) if self.flavour else ""
        try:
            self.bus.publish_state(wire.build(
                wire.VehicleState, vehicle_id=self.vehicle.id, time_s=now,
                seq=self.seq["state"], position_enu_m=own.position_m.tolist(),
                velocity_enu_m_s=own.velocity_m_s.tolist(),
                acceleration_enu_m_s2=np.clip(te.acceleration_enu_m_s2, -999, 999).tolist(),
                v_g_m_s=float(V[0]), gamma_rad=float(V[1]), chi_rad=float(V[2]),
                mode=mode[:64], armed=te.armed, health=health,
                link_quality=te.link_quality(now, min(self.cfg.rates.control_hz, 50.0)),
                setpoint_rate_hz=self._setpoint_rate(now)))
            self.seq["state"] += 1
            # the leader's rho while it flies a plan; a follower relays its estimate only
            # while healthy, so a dead leader's staleness propagates through the graph
            if self.rho_out is not None and self.policy.health == "ok" and \
                    self.rho_out.shape == (REF_DIM,):
                self.bus.publish_rho(wire.LeaderReference.from_array(
                    self.rho_out, vehicle_id=self.vehicle.id,
                    source="leader" if self.leader is not None else "estimate",
                    time_s=now, seq=self.seq["rho"], plan_id=max(self.plan_id, 0),
                    leader_time_s=None if self.leader is not None else
                    min(self.rho_leader_t if self.rho_leader_t is not None else now, now)))
                self.seq["rho"] += 1
        except wire.WireError as exc:
            if "publish" not in self.flags:
                self.flags.add("publish")
                self.log.warning("vehicle %d: state not publishable: %s", self.vehicle.id, exc)

    # ------------------------------------------------------------------ shutdown

    def shutdown(self, reason: str) -> bool:
        """Leave the vehicle safe: stop streaming, put it in its loiter mode if the agent
        had it in the guided mode (confirmed from HEARTBEAT, retried), undo the sink's
        changes; then, with the vehicle safe, restore the companion-loss failsafe's
        parameters (an unsafe stop leaves it armed: the autopilot's failsafe acts).
        Returns True when the vehicle is known to be safe (or was never ours).
        An error on the way (a sink's, the link's) is logged and the safe mode still tried:
        this runs after fatal errors too."""
        safe = self._leave_safe(reason)
        if safe:
            try:
                self._restore_companion_failsafe(
                    time.monotonic() + self.opt.safe_mode_timeout_s)
            except Exception as exc:
                self.log.error("vehicle %d: failsafe parameters not restored: %s",
                               self.vehicle.id, describe_exception(exc))
        return safe

    def _leave_safe(self, reason: str) -> bool:
        fl = self.flavour
        if fl is None or self.phase in ("connect", "setup", "wait"):
            self.event("stopped", f"{reason}; the vehicle was not under agent control")
            return True
        try:
            self.sink.finish(self.link, self.clock())
        except Exception as exc:
            self.log.error("vehicle %d: the %s sink's changes not undone: %s", self.vehicle.id,
                           self.sink.kind, describe_exception(exc))
        te = self.link.telemetry
        ours = self.phase in ("engage", "fly", "takeoff", "recover") or fl.in_guided(te)
        if not ours:
            self.event("stopped", f"{reason}; vehicle in {fl.mode_name(te.custom_mode)}")
            return True
        deadline = time.monotonic() + self.opt.safe_mode_timeout_s
        last = -math.inf
        while time.monotonic() < deadline:
            self.link.poll()
            if fl.in_mode(te, fl.safe_mode):
                self.event("stopped", f"{reason}; vehicle left in {fl.safe_mode}")
                return True
            if time.monotonic() - last >= 0.5:
                last = time.monotonic()
                try:
                    fl.set_mode(self.link, fl.safe_mode, armed=te.armed, timeout_s=1.0)
                    self.link.set_mode_message(fl.modes[fl.safe_mode])  # no ACK on 4.6+
                    self.link.heartbeat()
                except Exception as exc:  # e.g. the socket: keep trying until the deadline
                    self.log.error("vehicle %d: %s not sent: %s", self.vehicle.id,
                                   fl.safe_mode, describe_exception(exc))
            time.sleep(0.02)
        self.event("stop_unsafe", f"{reason}; {fl.safe_mode} not confirmed within "
                   f"{self.opt.safe_mode_timeout_s:g} s (mode {fl.mode_name(te.custom_mode)})",
                   "critical")
        return False


class Wake:
    """Wakes the loop's wait when a trigger key's sample arrives (module docstring).

    :meth:`notify` is the bus's ``notify`` hook: it runs on Zenoh's thread after the sample
    is in the inbox, and only sets an event (never blocks, never touches the runtime).
    :meth:`wait` is the loop's: it returns True when woken within ``timeout_s`` (and
    clears the event before the step reads the inbox, so an arrival during the step wakes
    the next wait)."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.keys: frozenset[str] = frozenset()
        """The keys whose arrival wakes the loop (:attr:`Runtime.trigger_keys`)."""

    def notify(self, key: str, _msg: object) -> None:
        if key in self.keys:
            self._event.set()

    def wait(self, timeout_s: float) -> bool:
        if self._event.wait(timeout_s):
            self._event.clear()
            return True
        return False


def run_loop(rt: Runtime, *, should_stop: Callable[[], bool],
             monotonic: Callable[[], float] = time.monotonic,
             sleep: Callable[[float], None] = time.sleep,
             wait: Callable[[float], bool] | None = None) -> None:
    """Call :meth:`Runtime.step` at the control rate until ``should_stop()``, and (with
    ``wait``, e.g. :meth:`Wake.wait`) also when an input arrives.

    Between steps the loop waits until the next period is due, or until ``wait`` reports
    an arrival: it then steps at once if the previous step that served an arrival is at
    least ``1 / max_setpoint_hz`` old (else then, or at the next period if that is
    sooner), and that step takes the place of the periodic one (the period restarts from
    it). So there are never more than max(control rate, ``max_setpoint_hz``) steps per
    second, whatever arrives. A newer input the runtime held back
    (:meth:`Runtime.trigger_delay`) gets a step when it may be sent.

    A period that starts more than ``stall_s`` late is reported (the setpoints simply were
    not sent meanwhile); the schedule then restarts from now, it never catches up in a burst.
    """
    period = rt.dt
    gap = 1.0 / rt.opt.max_setpoint_hz
    nxt = monotonic()
    woken = False
    last_woken = -math.inf
    while not should_stop():
        started = monotonic()
        rt.step()
        if woken:
            nxt, last_woken = started + period, started
        else:
            nxt += period
        now = monotonic()
        late = now - nxt
        if late > rt.opt.stall_s:
            rt.event("loop_stalled", f"control loop {late:.2f} s late: no setpoints were sent "
                     "meanwhile", "warning")
            nxt = now
        woken = False
        if wait is None:
            if late < 0:
                sleep(-late)
            continue
        delay = rt.trigger_delay()
        at = None if delay is None else now + delay  # a step on arrival is due at `at`
        while True:
            now = monotonic()
            if at is not None and now >= min(at, nxt):
                woken = True  # (a periodic step before `at` serves the arrival too)
                break
            if now >= nxt or should_stop():
                break
            if wait(min(nxt, math.inf if at is None else at) - now) and at is None:
                at = max(monotonic(), last_woken + gap)


def describe_exception(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def run_agent(config: MissionConfig, options: RunOptions, *, mavlink_url: str,
              bus_config: Any, should_stop: Callable[[], bool],
              log: logging.Logger = LOG) -> int:
    """Open the bus and the link, run the loop, leave the vehicle safe. Exit code 0 when
    stopped on request, 1 on a runtime failure."""
    wake = Wake()
    try:
        bus = SwarmBus.open(bus_config, config.swarm, notify=wake.notify, log=log)
    except BusError as exc:
        log.error("%s", exc)
        return 1
    code = 0
    with bus:
        bus.announce(options.vehicle_id)
        bus.listen(hearing_of(config, options.vehicle_id))
        if config.vehicle(options.vehicle_id).role == "leader":
            bus.listen_mission()
        try:
            link = Link(mavlink_url, target_system=config.vehicle(options.vehicle_id).sysid,
                        home=config.home, clock=time.time,
                        signing_key=options.signing_key)
        except Exception as exc:
            log.error("%s", describe_exception(exc))
            return 1
        try:
            rt = Runtime(config, options, link, bus, log=log)
        except Exception as exc:  # nothing was sent to the vehicle yet
            log.error("vehicle %d: %s", options.vehicle_id, describe_exception(exc))
            link.close()
            return 1
        wake.keys = frozenset(rt.trigger_keys)
        reason = "stopped on request"
        try:
            run_loop(rt, should_stop=should_stop, wait=wake.wait)
        except Exception as exc:  # fatal: leave the vehicle safe, then exit 1
            log.error("vehicle %d: fatal: %s", options.vehicle_id, describe_exception(exc))
            reason = f"fatal error: {describe_exception(exc)}"
            code = 1
        finally:
            try:
                safe = rt.shutdown(reason)
            except Exception as exc:
                log.critical("vehicle %d: shutdown failed: %s", options.vehicle_id,
                             describe_exception(exc))
                safe = False
            if not safe:
                code = 1
            link.close()
    return code


__all__ = ["PHASES", "AgentError", "RunOptions", "Runtime", "Wake", "run_agent", "run_loop"]
