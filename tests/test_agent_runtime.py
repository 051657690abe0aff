"""The runtime's loop and setpoint rule (agent/runtime.py), without the simulator.

- :func:`run_loop` on an injected clock: periods at the control rate, a stall reported once
  and never made up by a burst of steps; an input's arrival (the bus's wake-up) steps at
  once, that step taking the place of the periodic one, arrivals capped at
  ``max_setpoint_hz``.
- :class:`Runtime`'s setpoint rule on a fake clock, a real UDP link and the bus's real
  inbox: a newer rho sends a setpoint in the step that sees it, the fixed rate is a floor,
  input-triggered setpoints are at most ``max_setpoint_hz`` (a held-back one is sent when
  allowed), nothing is re-sent.
- ``run_agent`` in-process, against a scripted ArduPlane on UDP and a real Zenoh peer: a
  fatal error inside the loop (the role's step or the sink raising) leaves the vehicle in
  LOITER, publishes ``stopped`` and returns exit code 1; ``stop_unsafe`` when the autopilot
  never confirms LOITER.
"""

from __future__ import annotations

import math
import os
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent import wire
from agent.autopilot.link import Link
from agent.autopilot.sinks import ArduPlaneSink
from agent.bench import bench_mission
from agent.bus import BusConfig, Inbox, Keys, SwarmBus
from agent.config import parse_config
from agent.formation import make_reference, shape_offsets
from agent.roles import FollowerCore
from agent.runtime import RunOptions, Runtime, run_agent, run_loop
from tests.sim_fixtures import free_port_block
from tests.test_agent_link import Autopilot, position

# ------------------------------------------------------------------ the loop, fake clock


@dataclass
class FakeRuntime:
    clock: list[float]
    stall_at: int = -1
    stall_s: float = 0.0
    dt: float = 0.05
    opt: Any = field(default_factory=lambda: RunOptions(vehicle_id=0))
    delays: dict[int, float] = field(default_factory=dict)
    """step number -> the trigger_delay the runtime reports after it."""
    steps: list[float] = field(default_factory=list)
    events: list[tuple[str, str]] = field(default_factory=list)

    def step(self) -> None:
        self.steps.append(self.clock[0])
        self.clock[0] += 0.001  # the step's own cost
        if len(self.steps) == self.stall_at:
            self.clock[0] += self.stall_s  # e.g. the machine froze

    def event(self, kind: str, text: str, severity: str = "info") -> None:
        self.events.append((kind, text))

    def trigger_delay(self) -> float | None:
        return self.delays.get(len(self.steps))


@dataclass
class Arrivals:
    """The loop's ``wait`` on the fake clock: returns True when an input arrives (at the
    scripted times) within the timeout, moving the clock to it; else lets the timeout pass."""

    clock: list[float]
    times: list[float]
    used: int = 0

    def __call__(self, timeout_s: float) -> bool:
        assert timeout_s > 0
        now = self.clock[0]
        if self.used < len(self.times) and self.times[self.used] <= now + timeout_s:
            self.clock[0] = max(now, self.times[self.used])
            while self.used < len(self.times) and self.times[self.used] <= self.clock[0]:
                self.used += 1
            return True
        self.clock[0] = now + timeout_s
        return False


def _sleep_on(clock: list[float]) -> Callable[[float], None]:
    def sleep(s: float) -> None:
        assert s >= 0
        clock[0] += s
    return sleep


@pytest.mark.parametrize("waits", [False, True], ids=["sleep", "wait-without-arrivals"])
def test_fixed_rate_and_stall_without_catch_up(waits: bool) -> None:
    clock = [1000.0]
    rt = FakeRuntime(clock, stall_at=20, stall_s=2.0)
    run_loop(rt, should_stop=lambda: len(rt.steps) >= 60,  # type: ignore[arg-type]
             monotonic=lambda: clock[0], sleep=_sleep_on(clock),
             wait=Arrivals(clock, []) if waits else None)
    t = rt.steps
    gaps = [b - a for a, b in zip(t, t[1:], strict=False)]
    # before the stall: exactly the control period
    assert all(abs(g - 0.05) < 1e-9 for g in gaps[:18])
    # the stall: one long gap, reported once as loop_stalled
    assert [k for k, _ in rt.events] == ["loop_stalled"]
    assert max(gaps) > 2.0
    # after it the schedule restarts from now: no burst of catch-up steps
    assert all(g >= 0.05 - 1e-9 for g in gaps[20:])


def test_an_arrival_steps_at_once_and_takes_the_periodic_steps_place() -> None:
    clock = [1000.0]
    arrivals = [1000.1234, 1000.2001, 1000.4567]
    rt = FakeRuntime(clock)
    run_loop(rt, should_stop=lambda: clock[0] > 1000.7,  # type: ignore[arg-type]
             monotonic=lambda: clock[0], sleep=_sleep_on(clock),
             wait=Arrivals(clock, arrivals))
    t = np.array(rt.steps)
    for a in arrivals:  # a step at the arrival itself, not at the next period
        assert np.min(np.abs(t - a)) < 1e-9, (a, t)
    # the period restarts from each step on arrival: one period after it, never sooner
    # unless another input arrives; so never more than one step per period otherwise
    for k, s in enumerate(t[:-1]):
        nxt = t[k + 1]
        expect = min([s + 0.05] + [a for a in arrivals if s < a < s + 0.05])
        assert nxt == pytest.approx(expect, abs=1e-9), (k, s, nxt)


def test_a_flood_of_arrivals_is_capped_at_max_setpoint_hz() -> None:
    clock = [1000.0]
    opt = RunOptions(vehicle_id=0, max_setpoint_hz=40.0)
    flood = [1000.2 + 0.001 * k for k in range(500)]  # 1 kHz for 0.5 s
    rt = FakeRuntime(clock, dt=0.02, opt=opt)
    run_loop(rt, should_stop=lambda: clock[0] > 1001.0,  # type: ignore[arg-type]
             monotonic=lambda: clock[0], sleep=_sleep_on(clock),
             wait=Arrivals(clock, flood))
    t = np.array(rt.steps)
    during = t[(t >= 1000.2) & (t < 1000.7)]
    # a step on arrival at most every 1/40 s = 25 ms, the periodic step (every 20 ms)
    # serving the arrivals when it comes sooner: no step closer than 20 ms to the previous,
    # never above max(control rate, max_setpoint_hz) = 50 steps/s
    assert np.diff(during).min() >= 0.02 - 1e-9
    assert len(during) <= 0.5 * 50 + 1
    # and quiet again afterwards: the fixed period
    after = t[t > 1000.75]
    assert np.allclose(np.diff(after), 0.02)


def test_a_held_back_input_gets_a_step_when_it_may_be_sent() -> None:
    clock = [1000.0]
    rt = FakeRuntime(clock, delays={5: 0.0123})
    run_loop(rt, should_stop=lambda: len(rt.steps) >= 8,  # type: ignore[arg-type]
             monotonic=lambda: clock[0], sleep=_sleep_on(clock),
             wait=Arrivals(clock, []))
    t = rt.steps
    # step 5 ends at t[4] + 1 ms (its cost) and reports 12.3 ms: step 6 comes then
    assert t[5] - t[4] == pytest.approx(0.001 + 0.0123, abs=1e-9)
    assert t[6] - t[5] == pytest.approx(0.05, abs=1e-9)  # the period restarted from it


def test_run_options_refuse_bad_values() -> None:
    for bad in (0.0, -5.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="max_setpoint_hz"):
            RunOptions(vehicle_id=0, max_setpoint_hz=bad)


# -------------------------------------------------- the setpoint rule of the real runtime


class InboxBus:
    """The bus as the runtime uses it: the real :class:`Inbox` (what Zenoh's callbacks fill)
    and the keys; what the runtime publishes is kept."""

    def __init__(self, swarm: str) -> None:
        self.keys = Keys(swarm)
        self.inbox = Inbox()
        self.events: list[wire.Event] = []
        self.states: list[wire.VehicleState] = []

    def publish_event(self, msg: wire.Event) -> None:
        self.events.append(msg)

    def publish_state(self, msg: wire.VehicleState) -> None:
        self.states.append(msg)

    def publish_rho(self, msg: wire.LeaderReference) -> None:
        pass

    def publish_formation(self, msg: wire.Formation) -> None:
        pass


class FollowerBench:
    """Follower 1 of the bench mission (``velocity`` output, paper mode, 50 Hz loop, 20 Hz
    floor) on a fake clock; a scripted PX4 quad in OFFBOARD on its slot (real UDP)."""

    D = 20.0
    V = np.array([4.0, 0.0, 0.0])

    def __init__(self) -> None:
        self.cfg = parse_config(bench_mission("rule"))
        self.t = [1.7e9]
        clock = self.now
        port = free_port_block(1)
        self.link = Link(f"udpin:127.0.0.1:{port}", target_system=2, home=self.cfg.home,
                         clock=clock)
        self.ap = Autopilot(port, sysid=2)
        self.ap.sock.setblocking(False)
        self.bus = InboxBus("rule")
        self.rt = Runtime(self.cfg, RunOptions(vehicle_id=1), self.link,
                          self.bus, clock=clock)  # type: ignore[arg-type]
        self.seq = 0
        self.slot = np.array(shape_offsets("diamond", 4)[0])

    def now(self) -> float:
        return self.t[0]

    def lead(self) -> np.ndarray:
        return np.array([0.0, 0.0, 50.0]) + self.V * (self.t[0] - 1.7e9)

    def rho(self, sign: int) -> None:
        """A leader sample now, a_z = sign * 3 m/s^2 (the setpoint's feed-forward follows
        it one to one: the setpoint names its sample)."""
        ref = make_reference(self.lead(), self.V, np.array([0.0, 0.0, 3.0 * sign]),
                             np.zeros(3), (self.D, 0.0, 0.0))
        msg = wire.LeaderReference.from_array(ref, vehicle_id=0, source="leader",
                                              time_s=self.t[0], seq=self.seq, plan_id=1)
        self.seq += 1
        assert self.bus.inbox.offer(self.bus.keys.rho(0), msg, b"")

    def step(self, dt: float) -> list[float]:
        """Advance the clock, let the autopilot report (HEARTBEAT, position on the slot),
        run one step; the setpoints' -af_z (the sign of the sample each one used)."""
        self.t[0] += dt
        r = self.lead() + self.D * self.slot
        hb = mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4,
            mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED, 6 << 16,
            mav.MAV_STATE_ACTIVE, 3)
        self.ap.send(self.ap.frame(hb) + self.ap.frame(position(*r, tuple(self.V))))
        frames = self.link.frames_in
        end = time.monotonic() + 1.0
        while self.link.frames_in == frames and time.monotonic() < end:
            self.link.poll()  # the datagram is on loopback: here at once
        self.rt.step()
        out = []
        time.sleep(0.002)
        while True:
            try:
                data, _ = self.ap.sock.recvfrom(65535)
            except BlockingIOError:
                break
            for m in mav.MAVLink(None).parse_buffer(data) or []:
                if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                    out.append(-float(m.afz))
        return out

    def close(self) -> None:
        self.ap.close()
        self.link.close()


@pytest.fixture
def follower() -> Iterator[FollowerBench]:
    fb = FollowerBench()
    yield fb
    fb.close()


def test_setpoints_on_arrival_capped_with_the_fixed_rate_as_a_floor(
        follower: FollowerBench) -> None:
    fb, rt = follower, follower.rt
    assert rt.trigger_keys == (fb.bus.keys.rho(0),)
    # start-up to fly (PX4 already in OFFBOARD), with a sample every 0.1 s
    for k in range(250):
        if k % 5 == 0:
            fb.rho(+1)
        fb.step(0.02)
        if rt.phase == "fly":
            break
    assert rt.phase == "fly", [e.text for e in fb.bus.events]
    fb.step(0.02)
    # floor: no new sample for 0.5 s (still fresh: leader_s 1 s): 20 Hz on the 50 Hz loop
    got = [s for _ in range(25) for s in fb.step(0.02)]
    assert 9 <= len(got) <= 11, got
    # right after a floor setpoint (the floor not due for ~40 ms), a new sample: sent in
    # the step that sees it, and it is that sample's setpoint
    while not fb.step(0.02):
        pass
    fb.rho(-1)
    first = fb.step(0.003)
    assert len(first) == 1 and first[0] < 0, first
    # a second sample 5 ms later: held back by max_setpoint_hz (50 Hz: 20 ms)...
    fb.rho(+1)
    assert fb.step(0.005) == []
    delay = rt.trigger_delay()
    assert delay is not None and delay == pytest.approx(0.015, abs=1e-6)
    # ...and sent when allowed
    held = fb.step(delay)
    assert len(held) == 1 and held[0] > 0, held
    # nothing new and the floor not due: nothing sent (no old setpoint re-sent)
    assert fb.step(0.001) == [] and rt.trigger_delay() is None
    # the floor restarted at the input-triggered setpoint: the next one 40-60 ms after it
    t_held = fb.t[0] - 0.001
    while not fb.step(0.01):
        pass
    assert 0.04 - 1e-6 <= fb.t[0] - t_held <= 0.06 + 1e-6


def test_the_leader_has_no_trigger_keys() -> None:
    cfg = parse_config(bench_mission("rule"))
    port = free_port_block(1)
    link = Link(f"udpin:127.0.0.1:{port}", target_system=1, home=cfg.home, clock=time.time)
    try:
        rt = Runtime(cfg, RunOptions(vehicle_id=0), link, InboxBus("rule"))  # type: ignore[arg-type]
        assert rt.trigger_keys == ()
    finally:
        link.close()


# --------------------------------------- a fatal error in the loop: run_agent, in-process

GUIDED, LOITER, AUTO = 15, 12, 10


ARDUPLANE_FS_DEFAULTS = {"FS_GCS_ENABL": 0.0, "FS_LONG_ACTN": 0.0, "FS_LONG_TIMEOUT": 5.0,
                         "MAV_GCS_SYSID": 255.0}
"""ArduPlane 4.7's GCS failsafe parameters at their defaults (AUTOPILOT_FACTS)."""
ARDUPLANE_FS_ARMED = {"FS_GCS_ENABL": 1.0, "FS_LONG_ACTN": 1.0, "FS_LONG_TIMEOUT": 5.0,
                      "MAV_GCS_SYSID": 2.0}
"""As the agent of follower 1 (system 2) arms them (``timeouts.companion_loss_s`` 5 s)."""


class ScriptedArduPlane(threading.Thread):
    """ArduPlane as the agent's link sees it, on UDP: HEARTBEAT at 10 Hz with its mode,
    GLOBAL_POSITION_INT at 20 Hz (flying east at 24 m/s, 100 m up); DO_SET_MODE and SET_MODE
    change the mode (LOITER ignored with ``obeys_loiter=False``); every COMMAND_LONG /
    COMMAND_INT is acknowledged as accepted; PARAM_REQUEST_READ / PARAM_SET of its GCS
    failsafe parameters (4.7 names, defaults) answered with PARAM_VALUE, unknown names not
    at all (as ArduPilot)."""

    def __init__(self, *, obeys_loiter: bool = True) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.mav = mav.MAVLink(None, srcSystem=2, srcComponent=1)  # follower 1's sysid
        self.mode = AUTO
        self.obeys_loiter = obeys_loiter
        self.modes: list[int] = [AUTO]
        self.stop = threading.Event()
        self.t0 = time.monotonic()
        self.params = dict(ARDUPLANE_FS_DEFAULTS)

    def _param(self, name: str) -> bytes:
        return self.mav.param_value_encode(name.encode(), self.params[name],
                                           mav.MAV_PARAM_TYPE_REAL32, len(self.params),
                                           0).pack(self.mav)

    def _set(self, mode: int) -> None:
        if mode == LOITER and not self.obeys_loiter:
            return
        if mode != self.mode:
            self.mode = mode
            self.modes.append(mode)

    def run(self) -> None:
        parser = mav.MAVLink(None)
        peer = None
        next_hb = next_pos = time.monotonic()
        while not self.stop.is_set():
            if select.select([self.sock], [], [], 0.01)[0]:
                data, peer = self.sock.recvfrom(65535)
                for m in parser.parse_buffer(data) or []:
                    kind = m.get_type()
                    if kind == "SET_MODE":
                        self._set(int(m.custom_mode))
                    elif kind in ("PARAM_REQUEST_READ", "PARAM_SET") and \
                            m.param_id in self.params:
                        if kind == "PARAM_SET":
                            self.params[m.param_id] = float(m.param_value)
                        self.sock.sendto(self._param(m.param_id), peer)
                    elif kind in ("COMMAND_LONG", "COMMAND_INT"):
                        if kind == "COMMAND_LONG" and m.command == mav.MAV_CMD_DO_SET_MODE:
                            self._set(int(m.param2))
                        self.sock.sendto(self.mav.command_ack_encode(
                            m.command, mav.MAV_RESULT_ACCEPTED, 0, 0, 1, 191).pack(self.mav),
                            peer)
            now = time.monotonic()
            if peer is None:
                continue
            if now >= next_hb:
                self.sock.sendto(self.mav.heartbeat_encode(
                    mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                    mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED,
                    self.mode, mav.MAV_STATE_ACTIVE).pack(self.mav), peer)
                next_hb += 0.1
            if now >= next_pos:
                e = 24.0 * (now - self.t0)
                self.sock.sendto(position(e, 0.0, 100.0, (24.0, 0.0, 0.0)).pack(self.mav), peer)
                next_pos += 0.05

    def close(self) -> None:
        self.stop.set()
        self.join(timeout=2)
        self.sock.close()


def plane_mission(swarm: str) -> dict[str, Any]:
    return {
        "schema": "swarmlink.mission/1", "swarm": swarm, "law_mode": "paper",
        "home": {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0},
        "vehicles": [{"id": i, "role": "leader" if i == 0 else "follower", "sysid": i + 1,
                      "output": "ardupilot-plane", "airframe": "arduplane-sitl"}
                     for i in range(2)],
        "topology": {"A": [[0]], "K": [1]},
        "formation": {"shape": "wedge", "spacing": {"d_min_m": 25.0, "d_max_m": 60.0,
                                                    "rate_max_m_s": 3.0,
                                                    "accel_max_m_s2": 1.0}},
        "rates": {"control_hz": 20.0, "setpoint_hz": 10.0, "state_hz": 20.0},
    }


def _fly_then(fault: str, monkeypatch: pytest.MonkeyPatch, *, obeys_loiter: bool = True,
              finish_raises: bool = False) -> tuple[int, ScriptedArduPlane, list[wire.Event]]:
    """run_agent (follower 1) flying behind the rho this test publishes; once engaged,
    ``fault`` ("role", "sink" or "stop": a clean stop request) happens; returns the exit
    code, the autopilot and the events published."""
    swarm = f"fatal{os.getpid()}{fault}"
    cfg = parse_config(plane_mission(swarm))
    inject = threading.Event()
    if fault == "role":
        original_step = FollowerCore.step

        def role_step(self: FollowerCore, *a: Any, **k: Any) -> Any:
            if inject.is_set():
                raise RuntimeError("injected role fault")
            return original_step(self, *a, **k)
        monkeypatch.setattr(FollowerCore, "step", role_step)
    elif fault == "sink":
        original_emit = ArduPlaneSink.emit

        def emit(self: ArduPlaneSink, *a: Any, **k: Any) -> Any:
            if inject.is_set():
                raise RuntimeError("injected sink fault")
            return original_emit(self, *a, **k)
        monkeypatch.setattr(ArduPlaneSink, "emit", emit)
    if finish_raises:
        def finish(self: ArduPlaneSink, *a: Any, **k: Any) -> None:
            raise OSError("injected finish fault")
        monkeypatch.setattr(ArduPlaneSink, "finish", finish)
    ap = ScriptedArduPlane(obeys_loiter=obeys_loiter)
    ap.start()
    ep = f"tcp/127.0.0.1:{free_port_block(1, socket.SOCK_STREAM)}"
    result: list[int] = []
    stop = threading.Event()
    seen: list[wire.Event] = []
    with SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus:
        bus.listen_events()
        agent = threading.Thread(target=lambda: result.append(run_agent(
            cfg, RunOptions(vehicle_id=1, safe_mode_timeout_s=1.5),
            mavlink_url=f"udpout:127.0.0.1:{ap.port}",
            bus_config=BusConfig(connect=(ep,)), should_stop=stop.is_set)), daemon=True)
        agent.start()
        try:
            t0 = time.monotonic()
            engaged_at = None
            seq = 0
            while agent.is_alive() and time.monotonic() - t0 < 30.0:
                t_rel = time.monotonic() - ap.t0
                lead = np.array([24.0 * t_rel + 40.0, 30.0, 100.0])
                bus.publish_rho(wire.LeaderReference.from_array(
                    make_reference(lead, np.array([24.0, 0.0, 0.0]), np.zeros(3),
                                   np.zeros(3), (40.0, 0.0, 0.0)),
                    vehicle_id=0, source="leader", time_s=time.time(), seq=seq, plan_id=1))
                seq += 1
                seen.extend(bus.inbox.take_events())
                if engaged_at is None and any(e.kind == "engaged" for e in seen):
                    engaged_at = time.monotonic()
                if engaged_at is not None and time.monotonic() - engaged_at > 0.5:
                    (stop.set if fault == "stop" else inject.set)()
                time.sleep(0.05)
            agent.join(timeout=10)
            time.sleep(0.3)
            seen.extend(bus.inbox.take_events())
        finally:
            stop.set()
            agent.join(timeout=10)
            ap.close()
    assert engaged_at is not None, [(e.kind, e.text) for e in seen]
    assert result, "run_agent did not return"
    return result[0], ap, seen


@pytest.mark.parametrize("fault", ["role", "sink"])
def test_a_fatal_error_in_the_loop_leaves_the_vehicle_in_loiter_and_exits_1(
        fault: str, monkeypatch: pytest.MonkeyPatch) -> None:
    code, ap, seen = _fly_then(fault, monkeypatch)
    kinds = [e.kind for e in seen]
    assert code == 1, kinds
    assert ap.modes == [AUTO, GUIDED, LOITER] and ap.mode == LOITER
    stopped = [e for e in seen if e.kind == "stopped"]
    assert len(stopped) == 1 and "stop_unsafe" not in kinds
    assert f"fatal error: RuntimeError: injected {fault} fault" in stopped[0].text
    assert "LOITER" in stopped[0].text
    # the vehicle confirmed safe: the companion-loss failsafe undone (armed before engaging)
    assert kinds.index("companion_failsafe") < kinds.index("engaged"), kinds
    assert ap.params == ARDUPLANE_FS_DEFAULTS and "companion_failsafe_off" in kinds


def test_a_clean_stop_exits_0_in_loiter_and_a_failing_sink_undo_does_not_prevent_it(
        monkeypatch: pytest.MonkeyPatch) -> None:
    code, ap, seen = _fly_then("stop", monkeypatch, finish_raises=True)
    assert code == 0 and ap.mode == LOITER, [(e.kind, e.text) for e in seen]
    assert [e.kind for e in seen if e.kind in ("stopped", "stop_unsafe")] == ["stopped"]
    assert ap.params == ARDUPLANE_FS_DEFAULTS, ap.params


def test_safe_mode_not_confirmed_is_stop_unsafe_and_exit_1(
        monkeypatch: pytest.MonkeyPatch) -> None:
    code, ap, seen = _fly_then("role", monkeypatch, obeys_loiter=False)
    kinds = [e.kind for e in seen]
    assert code == 1 and ap.mode == GUIDED, kinds
    assert "stop_unsafe" in kinds and "stopped" not in kinds
    # not known safe: the failsafe stays armed, the autopilot's RTL is what is left
    assert ap.params == ARDUPLANE_FS_ARMED and "companion_failsafe_off" not in kinds, \
        ap.params


def test_an_autopilot_without_the_failsafe_parameters_is_refused_before_flying(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """An ArduPlane that answers no GCS failsafe parameter (renamed, or a reduced build):
    the agent cannot arm the companion-loss failsafe, so it exits 1 before engaging
    (``COMPANION_PARAMS_S``, shortened here) naming the parameters; the vehicle is not
    touched (still AUTO)."""
    monkeypatch.setattr("agent.runtime.COMPANION_PARAMS_S", 1.5)
    monkeypatch.setattr(ScriptedArduPlane, "_param", lambda self, name: b"")
    ap = ScriptedArduPlane()
    ap.start()
    swarm = f"noparams{os.getpid()}"
    cfg = parse_config(plane_mission(swarm))
    ep = f"tcp/127.0.0.1:{free_port_block(1, socket.SOCK_STREAM)}"
    try:
        with SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus:
            bus.listen_events()
            t0 = time.monotonic()
            code = run_agent(cfg, RunOptions(vehicle_id=1, startup_timeout_s=20.0),
                             mavlink_url=f"udpout:127.0.0.1:{ap.port}",
                             bus_config=BusConfig(connect=(ep,)),
                             should_stop=lambda: time.monotonic() - t0 > 15.0)
            time.sleep(0.3)
            events = bus.inbox.take_events()
    finally:
        ap.close()
    assert code == 1, [(e.kind, e.text) for e in events]
    assert time.monotonic() - t0 < 10.0
    text = " ".join(e.text for e in events)
    assert "companion-loss failsafe cannot be armed" in text and "FS_GCS_ENABL" in text, text
    assert ap.modes == [AUTO] and "engaged" not in [e.kind for e in events]


def test_the_state_reports_the_setpoints_sent_over_the_last_second(
        follower: FollowerBench) -> None:
    """setpoint_rate_hz = the setpoints the autopilot received in the second before the
    state (None until the stream is a second old)."""
    fb, rt = follower, follower.rt
    received: list[float] = []  # when the autopilot got a setpoint (fake clock)
    checked = 0
    for k in range(250):  # 5 s: samples at 10 Hz, the 20 Hz floor between them
        if k % 5 == 0:
            fb.rho(+1 if k % 10 else -1)
        n_states = len(fb.bus.states)
        received += [fb.t[0] + 0.02] * len(fb.step(0.02))
        for st in fb.bus.states[n_states:]:
            if not received or st.time_s - received[0] < 1.0:
                assert st.setpoint_rate_hz is None, st
            else:
                want = sum(1 for r in received if st.time_s - 1.0 < r <= st.time_s)
                assert st.setpoint_rate_hz == want, (st.setpoint_rate_hz, want)
                checked += 1
    assert rt.phase == "fly" and checked >= 40  # states at 20 Hz for the last seconds


def test_own_state_is_the_position_carried_on_to_the_steps_time(
        follower: FollowerBench) -> None:
    """The state and the law use the position as of the step's time: received 0.1 s
    earlier at velocity V, it is carried on by 0.1 V (not stamped as if it were new)."""
    fb, rt = follower, follower.rt
    fb.rho(+1)
    fb.step(0.02)  # the autopilot's position of this instant arrives
    got_at = fb.t[0]
    te = rt.link.telemetry
    assert te.position_t == pytest.approx(got_at)
    sent = te.position_enu_m.copy()
    fb.t[0] += 0.1
    own = rt.own_state(fb.t[0])
    assert own is not None and own.t == fb.t[0]
    np.testing.assert_allclose(own.position_m, sent + 0.1 * te.velocity_enu_m_s, atol=1e-5)
    np.testing.assert_allclose(te.velocity_enu_m_s, fb.V, atol=0.05)
