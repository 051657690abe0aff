"""``swarm-agent identify``: fly small steps in the guided mode and fit eq. (3) plus
saturation (issue 9 item 8). The adapter: it drives the vehicle through the agent's own
link owner (:class:`agent.autopilot.link.Link`) and output sinks
(:mod:`agent.autopilot.sinks`), records the telemetry, and hands the record to the pure
fits of :mod:`agent.identify_fit`.

From straight and level flight at cruise (course and altitude of the moment the guided
mode is entered), the schedule holds each step for ``hold_s`` seconds of *autopilot* time
(GLOBAL_POSITION_INT.time_boot_ms, so a simulator's ``--speedup`` does not change the
constants) and returns to the trim between steps:

    speed  v0 + dv, v0, v0 - dv, v0          -> c1 (and an acceleration limit, if seen)
    course chi0 + dchi, chi0, chi0 - dchi, chi0  -> c3 and the turn-rate limit
    height h0 + dh, h0, h0 - dh, h0          -> c2, the climb-rate limit, gamma_max

The command in force at each sample is what the sink actually put on the wire (ArduPlane:
the GUIDED_CHANGE_* values it sent; PX4: the setpoint's course and the FW_AIRSPD_TRIM it
sent; both plane sinks aim at the altitude target). Afterwards the vehicle is put in its
loiter mode (confirmed from HEARTBEAT) and the sink's changes are undone (trim restored).

What real autopilots do not let us identify is said, not invented: ArduPlane's heading is a
bank-limited turn (GUIDED_P), so its c3 is that loop's effective bandwidth for steps of
this size; PX4 fixed-wing offboard flies trim airspeed, so its speed response is the
response to FW_AIRSPD_TRIM changes; a limit never reached is reported as the largest value
seen (a lower bound) and the prior's value kept in the airframe block.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import msgspec
import numpy as np

from agent import identify_fit as fit
from agent.autopilot.flavours import Flavour, FlavourError, flavour_for
from agent.autopilot.link import Link
from agent.autopilot.sinks import ArduPlaneSink, Px4PlaneSink, SinkInput, make_sink
from agent.config import AIRFRAME_PRESETS, Airframe, Home
from agent.outputs import TrackCmd

LOG = logging.getLogger("swarmlink.agent.identify")

DEFAULT_PRESET = {"ardupilot-plane": "arduplane-sitl", "px4-plane": "px4-sih-plane",
                  "velocity": "copter"}
"""The prior airframe of an output kind when no ``--config`` names one."""


class IdentifyError(RuntimeError):
    """The identification flight could not be done (no vehicle, no guided mode, ...)."""


@dataclass(frozen=True, kw_only=True)
class IdentifyOptions:
    """The step schedule and timeouts."""

    speed_step_m_s: float = 3.0
    """Speed step dv, m/s (clipped to the band)."""
    course_step_deg: float = 20.0
    """Course step dchi, degrees."""
    altitude_step_m: float = 20.0
    """Altitude step dh, m."""
    hold_s: float = 12.0
    """Each step held this long, autopilot seconds."""
    settle_s: float = 8.0
    """Straight and level before the first step, autopilot seconds."""
    setpoint_hz: float = 50.0
    """Setpoint stream rate, wall Hz (high, so a simulator's speedup keeps PX4's
    COM_OF_LOSS_T fed)."""
    position_hz: float = 50.0
    """GLOBAL_POSITION_INT rate asked for, Hz."""
    connect_timeout_s: float = 60.0
    """HEARTBEAT, position and the guided mode within this, wall s."""
    flight_timeout_s: float = 600.0
    """The whole schedule within this, wall s."""
    ack_s: float = 1.5
    """Command acknowledgement timeout, s."""

    def __post_init__(self) -> None:
        for name in ("speed_step_m_s", "course_step_deg", "altitude_step_m", "hold_s",
                     "settle_s", "setpoint_hz", "position_hz", "connect_timeout_s",
                     "flight_timeout_s", "ack_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if self.setpoint_hz < 10.0:
            raise ValueError("setpoint_hz must be >= 10 (never stream below 10 Hz)")
        if not self.course_step_deg < 90.0:
            raise ValueError("course_step_deg must be below 90")


@dataclass
class Sample:
    t_s: float
    position_enu_m: np.ndarray
    velocity_enu_m_s: np.ndarray


class RecordingLink(Link):
    """The agent's link, also keeping every position sample with the autopilot's own
    time (time_boot_ms); the ENU origin is the first fix (identification needs no
    mission home)."""

    def __init__(self, url: str, *, target_system: int,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(url, target_system=target_system,
                         home=Home(lat_deg=0.0, lon_deg=0.0, alt_m=0.0), clock=clock)
        self.samples: list[Sample] = []
        self.has_home = False
        self._last_boot_ms = -1

    def _on_global_position(self, msg: Any, now: float) -> None:
        if not self.has_home:
            if msg.lat == 0 and msg.lon == 0:
                return
            self.home = Home(lat_deg=msg.lat * 1e-7, lon_deg=msg.lon * 1e-7,
                             alt_m=msg.alt * 1e-3)
            self.has_home = True
        before = self.telemetry.position_t
        super()._on_global_position(msg, now)
        te = self.telemetry
        if te.position_t is not before and int(msg.time_boot_ms) > self._last_boot_ms:
            self._last_boot_ms = int(msg.time_boot_ms)
            self.samples.append(Sample(msg.time_boot_ms * 1e-3, te.position_enu_m.copy(),
                                       te.velocity_enu_m_s.copy()))


@dataclass
class Record:
    """The flight: samples and the commands in force (autopilot time)."""

    output: str
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    u_speed: np.ndarray
    u_chi: np.ndarray
    u_alt: np.ndarray
    u_gamma: np.ndarray
    windows: dict[str, tuple[float, float]]
    trim: tuple[float, float, float]
    """(v0, chi0, h0) of the straight and level flight."""
    band: tuple[float, float] | None
    """The autopilot's speed band from its parameters, when read."""
    problems: list[str] = field(default_factory=list)
    cruise_m_s: float | None = None
    """The autopilot's cruise / trim airspeed (its parameter, else the speed flown at
    the start); the steps are flown about it, moved into the band by the step if needed."""


def schedule(opt: IdentifyOptions, output: str) -> list[tuple[str, float, float, float, float]]:
    """(channel, duration s, dv, dchi rad, dh) steps after the settling period."""
    dv, dc, dh, T = opt.speed_step_m_s, math.radians(opt.course_step_deg), \
        opt.altitude_step_m, opt.hold_s
    steps = [("settle", opt.settle_s, 0.0, 0.0, 0.0)]
    for ch, (a, b, c) in (("speed", (dv, 0.0, 0.0)), ("course", (0.0, dc, 0.0)),
                          ("climb", (0.0, 0.0, dh))):
        for sign in (1.0, 0.0, -1.0, 0.0):
            steps.append((ch, T, sign * a, sign * b, sign * c))
    return steps


def _chi(v: np.ndarray) -> float:
    return math.atan2(float(v[1]), float(v[0]))


def fly(url: str, *, sysid: int, output: str, prior: Airframe, opt: IdentifyOptions,
        should_stop: Callable[[], bool] = lambda: False, log: logging.Logger = LOG) -> Record:
    """Connect, enter the guided mode, fly the schedule, leave the vehicle in its loiter
    mode; the record of the flight."""
    clock = time.monotonic
    link = RecordingLink(url, target_system=sysid, clock=clock)
    flavour: Flavour | None = None
    sink: Any = None
    engaged = False
    try:
        start = clock()
        last_hb = -math.inf

        def pump() -> None:
            nonlocal last_hb
            link.poll()
            if clock() - last_hb >= 1.0:
                link.heartbeat()
                last_hb = clock()

        while True:  # connect
            pump()
            te = link.telemetry
            if te.heartbeat_t is not None and te.autopilot is not None and \
                    te.mav_type is not None:
                try:
                    flavour = flavour_for(te.autopilot, te.mav_type)
                except FlavourError as exc:
                    raise IdentifyError(str(exc)) from None
                break
            if clock() - start > opt.connect_timeout_s:
                raise IdentifyError(f"no HEARTBEAT from system {sysid} on {url} within "
                                    f"{opt.connect_timeout_s:g} s")
            if should_stop():
                raise IdentifyError("stopped before the vehicle answered")
            time.sleep(0.005)
        flavour.request_streams(link, position_hz=opt.position_hz, timeout_s=opt.ack_s)
        while len(link.samples) < 5:
            pump()
            if clock() - start > opt.connect_timeout_s:
                raise IdentifyError(f"no position from system {sysid} within "
                                    f"{opt.connect_timeout_s:g} s")
            time.sleep(0.005)
        te = link.telemetry
        if te.relative_alt_m < 10.0 and flavour.name != "arducopter":
            raise IdentifyError(f"the vehicle is at {te.relative_alt_m:.0f} m above home: "
                                "identify needs it flying (take off first)")
        sink = make_sink(output, home=link.home, v_min_m_s=prior.v_min_m_s,
                         v_max_m_s=prior.v_max_m_s,
                         turn_rate_max_rad_s=math.radians(prior.turn_rate_max_deg_s),
                         ack_s=opt.ack_s)
        sink.prepare(link, clock())
        for name in ("AIRSPEED_CRUISE", "TRIM_ARSPD_CM"):
            link.param_request(name)
        t_params = clock()
        while clock() - t_params < min(2.0, opt.connect_timeout_s):
            pump()
            time.sleep(0.005)
        band = _band(link)
        cruise = _cruise(link, prior, band)
        v0 = cruise
        lo, hi = band if band is not None else (prior.v_min_m_s, prior.v_max_m_s)
        lo, hi = max(lo, prior.v_min_m_s), min(hi, prior.v_max_m_s)
        if lo > hi:
            lo, hi = prior.v_min_m_s, prior.v_max_m_s
        v0 = min(max(v0, lo), hi)
        dv = min(opt.speed_step_m_s, (hi - lo) / 2.0)
        v0 = min(max(v0, lo + dv), hi - dv)
        chi0 = _chi(te.velocity_enu_m_s)
        h0 = float(te.position_enu_m[2])
        log.info("identify: %s, output %s, trim %.1f m/s, course %.0f deg, altitude %.0f m",
                 flavour.name, output, v0, math.degrees(chi0), h0)

        cmd = TrackCmd(v0, 0.0, chi0)
        alt_target = h0
        last_sp = -math.inf
        changes: list[tuple[float, float, float, float, float]] = []
        problems: list[str] = []

        def emit() -> None:
            nonlocal last_sp
            now = clock()
            if now - last_sp < 1.0 / opt.setpoint_hz:
                return
            wind = 0.0
            if te.airspeed_m_s is not None and te.groundspeed_m_s is not None:
                wind = float(np.clip(te.airspeed_m_s - te.groundspeed_m_s, -10.0, 10.0))
            sink.emit(link, cmd, SinkInput(
                now_s=now, position_enu_m=te.position_enu_m.copy(),
                relative_alt_m=te.relative_alt_m, accel_enu_m_s2=None,
                airspeed_minus_groundspeed_m_s=wind, altitude_target_m=alt_target,
                altitude_target_rate_m_s=0.0))
            last_sp = now
            for p in sink.problems(now):
                if p not in problems:
                    problems.append(p)
                    log.warning("identify: %s", p)
            sent = _sent(sink, cmd, alt_target, v0)
            t_ap = link.samples[-1].t_s
            if not changes or changes[-1][1:] != sent:
                changes.append((t_ap, *sent))

        # engage the guided mode, flying straight and level meanwhile; ArduPlane is in
        # GUIDED from the ACCEPTED answer on, flying its entry loiter (a full-bank turn)
        # until the first command: stream from then, not from the HEARTBEAT that confirms
        # the mode up to a second later (as agent.runtime's engage)
        last_try = -math.inf
        pending = None
        streaming = False
        while not flavour.in_guided(te):
            pump()
            if not streaming and pending is not None and pending.accepted:
                sink.prepare(link, clock())
                streaming = engaged = True
            if flavour.needs_setpoint_before_guided or streaming:
                emit()
            if clock() - last_try >= 1.0:
                pending = flavour.set_mode(link, flavour.guided_mode, armed=te.armed,
                                           timeout_s=opt.ack_s)
                last_try = clock()
            if clock() - start > opt.connect_timeout_s:
                raise IdentifyError(f"{flavour.guided_mode} not confirmed within "
                                    f"{opt.connect_timeout_s:g} s")
            if should_stop():
                raise IdentifyError("stopped before the guided mode")
            time.sleep(0.002)
        engaged = True
        if not streaming:
            sink.prepare(link, clock())
        t_begin = link.samples[-1].t_s
        steps = schedule(opt, output)
        steps = [(ch, d, math.copysign(min(abs(a), dv), a) if a else 0.0, b, c)
                 for ch, d, a, b, c in steps]
        windows: dict[str, tuple[float, float]] = {}
        t_step = t_begin
        first_sample = len(link.samples)
        for ch, dur, a, b, c in steps:
            gamma_c = 0.0
            if output == "velocity" and c:  # velocity setpoints take gamma, not altitude
                gamma_c = math.copysign(math.asin(min(0.5 * prior.climb_rate_max_m_s,
                                                      0.5 * v0) / v0), c)
            cmd = TrackCmd(v0 + a, gamma_c, chi0 + b)
            alt_target = h0 + c
            w0 = windows.get(ch, (t_step, t_step))[0]
            while link.samples[-1].t_s - t_step < dur:
                pump()
                if not flavour.in_guided(te):
                    raise IdentifyError(f"the vehicle left {flavour.guided_mode} (mode "
                                        f"{flavour.mode_name(te.custom_mode)}): stopped")
                emit()
                if should_stop():
                    raise IdentifyError("stopped during the flight")
                if clock() - start > opt.flight_timeout_s:
                    raise IdentifyError(f"schedule not done within {opt.flight_timeout_s:g} s")
                time.sleep(0.002)
            t_step = link.samples[-1].t_s
            windows[ch] = (w0, t_step)
        samples = link.samples[first_sample:]
        rec = _record(output, samples, changes, windows, (v0, chi0, h0), band, problems)
        rec.cruise_m_s = cruise
        return rec
    finally:
        if sink is not None:
            try:
                sink.finish(link, clock())
            except Exception as exc:  # restoring must not hide the original error
                log.warning("identify: sink finish: %s", exc)
        if engaged and flavour is not None:
            _safe_mode(link, flavour, log)
        link.close()


def _sent(sink: Any, cmd: TrackCmd, alt: float, v0: float) -> tuple[float, float, float, float]:
    """(speed, course rad, altitude, gamma) the sink has put on the wire."""
    speed, chi = cmd.v_m_s, cmd.chi_rad
    if isinstance(sink, ArduPlaneSink):
        if "speed" in sink.last:
            speed = sink.last["speed"][0]
        if "heading" in sink.last:
            chi = math.radians(90.0 - sink.last["heading"][0])
    elif isinstance(sink, Px4PlaneSink):
        speed = sink.sent_trim if sink.sent_trim is not None else (
            sink.original_trim if sink.original_trim is not None else v0)
    return float(speed), float(chi), float(alt), float(cmd.gamma_rad)


def _band(link: Link) -> tuple[float, float] | None:
    for lo, hi in (("AIRSPEED_MIN", "AIRSPEED_MAX"), ("ARSPD_FBW_MIN", "ARSPD_FBW_MAX"),
                   ("FW_AIRSPD_MIN", "FW_AIRSPD_MAX")):
        if lo in link.params and hi in link.params:
            a, b = link.params[lo][0], link.params[hi][0]
            if 0 < a < b:
                return a, b
    return None


def _cruise(link: Link, prior: Airframe, band: tuple[float, float] | None) -> float:
    if "FW_AIRSPD_TRIM" in link.params:
        return link.params["FW_AIRSPD_TRIM"][0]
    if "AIRSPEED_CRUISE" in link.params:
        return link.params["AIRSPEED_CRUISE"][0]
    if "TRIM_ARSPD_CM" in link.params:
        return link.params["TRIM_ARSPD_CM"][0] / 100.0
    return float(np.linalg.norm(link.telemetry.velocity_enu_m_s)) or prior.cruise_m_s


def _safe_mode(link: Link, flavour: Flavour, log: logging.Logger, timeout_s: float = 5.0) -> None:
    te = link.telemetry
    end = time.monotonic() + timeout_s
    last = -math.inf
    while time.monotonic() < end:
        link.poll()
        if flavour.in_mode(te, flavour.safe_mode):
            log.info("identify: vehicle left in %s", flavour.safe_mode)
            return
        if time.monotonic() - last >= 0.5:
            flavour.set_mode(link, flavour.safe_mode, armed=te.armed, timeout_s=1.0)
            link.set_mode_message(flavour.modes[flavour.safe_mode])
            link.heartbeat()
            last = time.monotonic()
        time.sleep(0.01)
    log.error("identify: %s not confirmed within %g s", flavour.safe_mode, timeout_s)


def _record(output: str, samples: list[Sample],
            changes: list[tuple[float, float, float, float, float]],
            windows: dict[str, tuple[float, float]], trim: tuple[float, float, float],
            band: tuple[float, float] | None, problems: list[str]) -> Record:
    t = np.array([s.t_s for s in samples])
    pos = np.array([s.position_enu_m for s in samples])
    vel = np.array([s.velocity_enu_m_s for s in samples])
    ct = np.array([c[0] for c in changes])
    cu = np.array([c[1:] for c in changes])
    # the command in force at each sample: the last one sent at or before it
    idx = np.clip(np.searchsorted(ct, t, side="right") - 1, 0, len(changes) - 1)
    u = cu[idx]
    return Record(output=output, t=t, position=pos, velocity=vel, u_speed=u[:, 0],
                  u_chi=u[:, 1], u_alt=u[:, 2], u_gamma=u[:, 3], windows=windows,
                  trim=trim, band=band, problems=problems)


# ------------------------------------------------------------------------- fitting


@dataclass
class Identified:
    """The fits and the airframe block built from them."""

    airframe: dict[str, float]
    identified: dict[str, float]
    not_identified: dict[str, str]
    notes: list[str]
    fits: dict[str, dict[str, Any]]
    flown_speed_m_s: float = math.nan
    """The speed the steps were flown about, m/s."""

    def to_json(self) -> dict[str, Any]:
        return {"schema": "swarmlink.identify/1", "airframe": self.airframe,
                "identified": self.identified, "not_identified": self.not_identified,
                "notes": self.notes, "fits": self.fits,
                "flown_speed_m_s": self.flown_speed_m_s}

    def to_toml(self) -> str:
        lines = ["# swarm-agent identify: paste into the vehicle's [[vehicles]] table"]
        for k, v in self.identified.items():
            lines.append(f"#   identified: {k} = {v:.4g}")
        for k, why in self.not_identified.items():
            lines.append(f"#   not identified: {k} ({why}); kept from the prior")
        lines.extend(f"#   note: {n}" for n in self.notes)
        body = ", ".join(f"{k} = {_toml_float(v)}" for k, v in self.airframe.items())
        lines.append(f"airframe = {{ {body} }}")
        return "\n".join(lines) + "\n"


def _toml_float(v: float) -> str:
    r = f"{v:.4g}"
    return r if any(ch in r for ch in ".e") else r + ".0"


def _window(rec: Record, ch: str) -> np.ndarray:
    a, b = rec.windows[ch]
    return np.flatnonzero((rec.t >= a) & (rec.t <= b))


def analyse(rec: Record, prior: Airframe) -> Identified:
    """Fit each channel on its window of the record; build the airframe block."""
    out = {k: float(v) for k, v in msgspec.structs.asdict(prior).items()}
    ident: dict[str, float] = {}
    missing: dict[str, str] = {}
    notes: list[str] = []
    fits: dict[str, dict[str, Any]] = {}
    v = np.linalg.norm(rec.velocity, axis=1)
    horiz = np.hypot(rec.velocity[:, 0], rec.velocity[:, 1])
    gamma = np.arctan2(rec.velocity[:, 2], np.maximum(horiz, 1e-6))
    v0, _, _ = rec.trim
    if rec.band is not None:
        out["v_min_m_s"], out["v_max_m_s"] = rec.band
        ident["v_min_m_s"], ident["v_max_m_s"] = rec.band
    else:
        missing["v_min_m_s"] = missing["v_max_m_s"] = "the autopilot's speed band not read"
    cruise = rec.cruise_m_s if rec.cruise_m_s is not None else v0
    out["cruise_m_s"] = min(max(cruise, out["v_min_m_s"]), out["v_max_m_s"])
    ident["cruise_m_s"] = out["cruise_m_s"]

    # speed: c1
    i = _window(rec, "speed")
    try:
        f = fit.fit_lag(rec.t[i], v[i], rec.u_speed[i],
                        starts=fit.segment_starts(rec.u_speed[i]))
        fits["speed"] = asdict(f)
        step = float(np.ptp(rec.u_speed[i]))
        if f.rms > 0.15 * step:
            missing["c1_per_s"] = f"the speed does not follow a first-order lag (rms " \
                                  f"{f.rms:.2f} m/s for a {step:.1f} m/s step)"
        else:
            out["c1_per_s"] = ident["c1_per_s"] = f.c_per_s
        if rec.output == "px4-plane":
            notes.append("px4-plane: the speed channel is FW_AIRSPD_TRIM (PX4 flies offboard "
                         "setpoints at trim airspeed); c1 is the response to trim changes")
    except fit.FitError as exc:
        missing["c1_per_s"] = f"speed: {exc}"

    # course: c3, turn rate
    i = _window(rec, "course")
    chi = np.unwrap(np.arctan2(rec.velocity[i, 1], rec.velocity[i, 0]))
    u = chi + np.angle(np.exp(1j * (rec.u_chi[i] - chi)))
    try:
        f = fit.fit_lag(rec.t[i], chi, u, starts=fit.segment_starts(np.round(u, 9)))
        fits["course"] = asdict(f)
        step = float(np.ptp(np.round(u, 6))) / 2.0
        if f.rms > 0.15 * max(step, 1e-6):
            missing["c3_per_s"] = f"the course does not follow a first-order lag (rms " \
                                  f"{math.degrees(f.rms):.1f} deg)"
        else:
            out["c3_per_s"] = ident["c3_per_s"] = f.c_per_s
        if f.rate_observed:
            out["turn_rate_max_deg_s"] = ident["turn_rate_max_deg_s"] = \
                math.degrees(f.rate_max)
        else:
            missing["turn_rate_max_deg_s"] = (f"never reached: the largest course rate seen "
                                              f"was {math.degrees(f.rate_seen):.1f} deg/s "
                                              "(a lower bound)")
        if rec.output == "ardupilot-plane":
            notes.append("ardupilot-plane: ArduPlane turns by a bank-limited heading loop "
                         "(GUIDED_P), not a first-order lag: c3 is its effective bandwidth "
                         "for course steps of this size")
    except fit.FitError as exc:
        missing["c3_per_s"] = f"course: {exc}"

    # climb: c2, climb-rate limit, gamma_max
    i = _window(rec, "climb")
    try:
        if rec.output == "velocity":
            f2 = fit.fit_lag(rec.t[i], gamma[i], rec.u_gamma[i],
                             starts=fit.segment_starts(rec.u_gamma[i]), rate_limited=False)
            fits["climb"] = asdict(f2)
            out["c2_per_s"] = ident["c2_per_s"] = f2.c_per_s
        else:
            fc = fit.fit_climb(rec.t[i], rec.position[i, 2], gamma[i], v[i], rec.u_alt[i])
            fits["climb"] = asdict(fc)
            out["c2_per_s"] = ident["c2_per_s"] = fc.c2_per_s
            notes.append(f"the autopilot's altitude loop: climb rate {fc.altitude_gain_per_s:.2f}"
                         " 1/s per m of altitude error (fitted with c2)")
            if fc.saturated:
                out["climb_rate_max_m_s"] = ident["climb_rate_max_m_s"] = \
                    fc.climb_rate_max_m_s
                g = min(math.degrees(fc.gamma_max_rad), 89.0)
                out["gamma_max_deg"] = ident["gamma_max_deg"] = g
            else:
                missing["climb_rate_max_m_s"] = (f"never reached: largest climb rate seen "
                                                 f"{fc.climb_rate_max_m_s:.1f} m/s")
                missing["gamma_max_deg"] = "never reached"
    except fit.FitError as exc:
        missing["c2_per_s"] = f"climb: {exc}"
    if rec.problems:
        notes.append("commands refused during the flight: " + "; ".join(rec.problems))
    for k, val in out.items():  # the config's own bounds
        if k.startswith("c") and k.endswith("_per_s"):
            out[k] = float(min(max(val, 1e-3), 1e6))
    out["gamma_max_deg"] = float(min(max(out["gamma_max_deg"], 0.1), 89.0))
    airframe = msgspec.convert(out, Airframe)  # what agent.config will accept
    block = {k: float(val) for k, val in msgspec.structs.asdict(airframe).items()}
    return Identified(airframe=block, identified=ident, not_identified=missing,
                      notes=notes, fits=_jsonable(fits), flown_speed_m_s=v0)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, (np.floating, np.integer)):
        return _jsonable(x.item())
    return x


def prior_airframe(output: str, config_airframe: Airframe | None) -> Airframe:
    return config_airframe if config_airframe is not None else \
        AIRFRAME_PRESETS[DEFAULT_PRESET[output]]


def dumps(result: Identified) -> str:
    return json.dumps(result.to_json(), indent=2)


__all__ = ["DEFAULT_PRESET", "IdentifyError", "IdentifyOptions", "Identified", "Record",
           "RecordingLink", "analyse", "dumps", "fly", "prior_airframe", "schedule"]
