"""The simulator process: N vehicles stepped together, one MAVLink endpoint each.

One thread, one selector: the server waits on all endpoints' sockets until the next
dynamics step is due on the simulated clock, hands readable sockets to their endpoint,
lets each vehicle's :class:`~sim_vehicle.link.VehicleLink` handle the frames, and at each
step asks every autopilot for its track command, integrates all vehicles at once with
:func:`sim_vehicle.dynamics.step` (eq. 1-3, RK4) and sends the telemetry that is due.

Simulated time runs ``speedup`` times faster than the wall clock (``inf``: as fast as
the CPU allows); all times in messages are simulated. When the process falls behind by
more than ``max_lag_s`` of wall time, the clock is re-anchored instead of racing to
catch up (counted in :attr:`Server.overruns`).
"""

from __future__ import annotations

import logging
import math
import selectors
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim_vehicle import copter
from sim_vehicle.dynamics import AirframeParams, Fleet, step
from sim_vehicle.endpoint import Endpoint, EndpointUrl
from sim_vehicle.link import FleetView, Home, VehicleLink
from sim_vehicle.personality import Autopilot, SimError, TrackState, VehicleConfig, personality
from sim_vehicle.scenario import VehicleInit
from sim_vehicle.signing import SigningError

log = logging.getLogger(__name__)

DEFAULT_HOME = Home(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
"""PX4 SITL's default home (Zurich)."""


@dataclass(frozen=True, kw_only=True)
class ServerConfig:
    """Everything the simulator process needs besides the vehicles' initial states."""

    url: EndpointUrl
    """Endpoint of vehicle 0; vehicle i uses port + i and system id i + 1."""
    personality: str = "px4"
    """``px4``, ``ardupilot-plane``, ``ardupilot-copter`` or ``px4-copter``."""
    firmware: str | None = None
    """Firmware whose behaviour to reproduce (PX4 ``1.14``-``1.16``, ArduPlane ``4.6`` /
    ``4.7``; ``None``: the personality's default) where the init names none."""
    link: str = "onboard"
    """PX4 stream rates: ``onboard`` (SITL port 14540 + i) or ``gcs`` (a normal link)."""
    home: Home = DEFAULT_HOME
    """Geodetic origin of G (default: PX4 SITL's Zurich home)."""
    speedup: float = 1.0
    """Simulated seconds per wall second; ``math.inf`` runs as fast as possible."""
    rate_hz: float = 100.0
    """Dynamics step rate (simulated), Hz; also the highest telemetry rate."""
    seed: int = 0
    """Seed of the simulator's random source (telemetry phase offsets only: the
    dynamics and autopilots are deterministic)."""
    max_lag_s: float = 1.0
    """Wall-time lag after which the clock is re-anchored rather than caught up."""
    signing_dir: str | None = None
    """Directory of the vehicles' MAVLink signing key stores (``vehicle<sysid>.json``,
    mode 600: written by SETUP_SIGNING, read at start); ``None``: keys live in memory."""
    sysid_base: int = 1
    """System id of vehicle 0 (vehicle i: ``sysid_base + i``), e.g. to stand in for one SITL
    instance started with ``--sysid N``."""

    def __post_init__(self) -> None:
        if not (self.speedup > 0 and not math.isnan(self.speedup)):
            raise SimError(f"speedup must be > 0, got {self.speedup}")
        personality(self.personality, self.firmware)  # SimError for an unknown one
        if self.link not in ("onboard", "gcs"):
            raise SimError(f"link must be onboard or gcs, got {self.link!r}")
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 2000.0):
            raise SimError(f"rate must be within [1, 2000] Hz, got {self.rate_hz}")
        if not 1 <= self.sysid_base <= 255:
            raise SimError(f"sysid must be within 1-255, got {self.sysid_base}")
        if self.signing_dir is not None and not Path(self.signing_dir).is_dir():
            raise SimError(f"signing directory {self.signing_dir!r} does not exist")


class Server:
    """N simulated autopilots in one process."""

    def __init__(self, config: ServerConfig, inits: Sequence[VehicleInit]) -> None:
        if not inits:
            raise SimError("no vehicles to simulate")
        self.config = config
        self.dt = 1.0 / config.rate_hz
        self.time_s = 0.0
        self.ticks = 0
        self.overruns = 0
        self.multicopter = personality(config.personality).multicopter
        """The vehicles fly the multicopter model (:mod:`sim_vehicle.copter`)."""
        for i, v in enumerate(inits):
            if (v.copter is not None) != self.multicopter:
                raise SimError(
                    f"vehicle {i}: personality {config.personality} needs "
                    f"{'a multicopter' if self.multicopter else 'a fixed-wing'} airframe "
                    "preset (multicopters: copter, arducopter-sitl, px4-x500)")
        self.x = np.array([[*v.position_enu_m, v.speed_m_s, v.gamma_rad, v.chi_rad]
                           for v in inits], dtype=np.float64)
        self.vc = self.x[:, 3:].copy()
        # copter state [r (3), v (3), psi]: velocity of eq. (2), nose on the course
        self.xq = np.zeros((len(inits), copter.STATE_DIM))
        self.xq[:, 0:3] = self.x[:, 0:3]
        cg = np.cos(self.x[:, 4])
        self.xq[:, 3:6] = np.stack((self.x[:, 3] * cg * np.cos(self.x[:, 5]),
                                    self.x[:, 3] * cg * np.sin(self.x[:, 5]),
                                    self.x[:, 3] * np.sin(self.x[:, 4])), axis=1)
        self.xq[:, 6] = copter.wrap_pi(np.pi / 2 - self.x[:, 5])
        self.uq = np.zeros((len(inits), copter.COMMAND_DIM))
        self.uq[:, 6] = self.xq[:, 6]
        self.autopilots = [
            Autopilot(
                VehicleConfig(sysid=config.sysid_base + i, airframe=v.airframe,
                              cruise_m_s=v.cruise_m_s,
                              home_alt_m=config.home.alt_m, param_overrides=v.params,
                              firmware=v.firmware or config.firmware, copter=v.copter,
                              start_mode=v.mode, preset_params=v.preset_params),
                personality(config.personality),
                TrackState(e_m=v.position_enu_m[0], n_m=v.position_enu_m[1],
                           u_m=v.position_enu_m[2], v_m_s=v.speed_m_s, gamma_rad=v.gamma_rad,
                           chi_rad=v.chi_rad,
                           yaw_rad=float(self.xq[i, 6]) if self.multicopter else None),
                airborne=v.airborne,
            )
            for i, v in enumerate(inits)
        ]
        self._airframes: tuple[AirframeParams, ...] = tuple(a.airframe for a in self.autopilots)
        self.fleet = Fleet.of(self._airframes)
        self._copters = tuple(a.copter or copter.CopterParams() for a in self.autopilots)
        self.copter_fleet = copter.CopterFleet.of(self._copters)
        self.selector = selectors.DefaultSelector()
        self.endpoints: list[Endpoint] = []
        try:
            for i in range(len(inits)):
                ep = Endpoint(config.url.for_vehicle(i), sysid=config.sysid_base + i)
                ep.attach(self.selector)
                self.endpoints.append(ep)
        except Exception:
            self.close()
            raise
        rng = np.random.default_rng(config.seed)
        store = Path(config.signing_dir) if config.signing_dir is not None else None
        try:
            self.links = [
                VehicleLink(index=i, sysid=config.sysid_base + i, autopilot=ap, endpoint=ep,
                            home=config.home,
                            max_rate_hz=config.rate_hz, link_kind=config.link,
                            signing_store=None if store is None
                            else store / f"vehicle{config.sysid_base + i}.json")
                for i, (ap, ep) in enumerate(zip(self.autopilots, self.endpoints, strict=True))
            ]
        except SigningError as exc:
            self.close()
            raise SimError(str(exc)) from None
        for link in self.links:
            link.stagger(rng)
        self._wall_epoch = time.time()
        self.view = self._view()
        for link in self.links:
            link.set_view(self.view)

    # -- one dynamics step --------------------------------------------------

    def _view(self) -> FleetView:
        attitude = copter.attitude(self.xq, self.uq, self.copter_fleet) \
            if self.multicopter else None
        return FleetView(time_s=self.time_s, unix_time_s=self._wall_epoch + self.time_s,
                         x=self.x, vc=self.vc, fleet=self.fleet, home=self.config.home,
                         attitude=attitude)

    def tick(self) -> None:
        """Commands from every autopilot, one RK4 step of all vehicles, due telemetry."""
        if self.multicopter:
            self._step_copters()
        else:
            self._step_track()
        self.time_s = (self.ticks + 1) * self.dt
        self.ticks += 1
        self.view = self._view()
        for link in self.links:
            link.set_view(self.view)
            if link.next_due() <= self.time_s:
                link.emit(self.view)
            else:
                link.flush()

    def _step_copters(self) -> None:
        """Multicopters: [v^c, a^ff, psi^c] from every autopilot, one RK4 step of
        :func:`sim_vehicle.copter.step`; landed vehicles stand still, a descent through
        u = 0 is a touchdown."""
        now = self.time_s
        rows, yaws = self.x.tolist(), self.xq[:, 6].tolist()
        u = np.empty((len(rows), copter.COMMAND_DIM))
        for i, (ap, r) in enumerate(zip(self.autopilots, rows, strict=True)):
            u[i] = ap.control(now, TrackState(e_m=r[0], n_m=r[1], u_m=r[2], v_m_s=r[3],
                                              gamma_rad=r[4], chi_rad=r[5], yaw_rad=yaws[i]))
        params = tuple(a.copter or copter.CopterParams() for a in self.autopilots)
        if params != self._copters:  # PARAM_SET changed a vehicle's limits
            self._copters = params
            self.copter_fleet = copter.CopterFleet.of(params)
        xq = copter.step(self.xq, u, self.copter_fleet, self.dt)
        for i, ap in enumerate(self.autopilots):
            if not ap.airborne:
                xq[i, 0:6] = self.xq[i, 0:6]
                xq[i, 3:6] = 0.0
            elif xq[i, 2] <= 0.0 and xq[i, 5] < 0.0:
                ap.touchdown()
                xq[i, 2] = 0.0
                xq[i, 3:6] = 0.0
        self.xq, self.uq = xq, u
        self.x = copter.track_state(xq, self.x[:, 5])

    def _step_track(self) -> None:
        """Fixed-wing: track commands from every autopilot, one RK4 step of eq. (1)-(3)."""
        now = self.time_s
        rows = self.x.tolist()
        vc = np.empty((len(rows), 3))
        for i, (ap, r) in enumerate(zip(self.autopilots, rows, strict=True)):
            vc[i] = ap.control(now, TrackState(e_m=r[0], n_m=r[1], u_m=r[2], v_m_s=r[3],
                                               gamma_rad=r[4], chi_rad=r[5]))
        airframes = tuple(a.airframe for a in self.autopilots)
        if airframes != self._airframes:  # PARAM_SET changed a vehicle's dynamics
            self._airframes = airframes
            self.fleet = Fleet.of(airframes)
        x_new = step(self.x, vc, self.fleet, self.dt)  # eq. (1)-(3), all vehicles at once
        for i, ap in enumerate(self.autopilots):
            if not ap.airborne:
                x_new[i] = self.x[i]  # parked: stands still
                x_new[i, 3:5] = 0.0
            elif x_new[i, 2] <= 0.0 and x_new[i, 4] < 0.0:
                ap.touchdown()
                x_new[i, 2:5] = 0.0
        self.x = x_new
        self.vc = vc

    # -- the loop -----------------------------------------------------------

    def _poll(self, timeout_s: float) -> None:
        events = self.selector.select(timeout_s)
        if not events:
            return
        for key, _ in events:
            key.data.on_readable(key.fileobj)
        for link in self.links:
            if link.endpoint.inbox:
                link.receive(self.time_s)
                link.flush()

    def run(self, should_stop: Callable[[], bool], *, until_s: float | None = None) -> None:
        """Run until ``should_stop()`` is true or simulated time reaches ``until_s``."""
        speedup = self.config.speedup
        wall0, sim0 = time.monotonic(), self.time_s
        while not should_stop() and (until_s is None or self.time_s < until_s - 1e-9):
            if math.isinf(speedup):
                self._poll(0.0)
                self.tick()
                continue
            due = wall0 + (self.time_s + self.dt - sim0) / speedup
            now = time.monotonic()
            self._poll(max(0.0, min(due - now, 0.05)))
            now = time.monotonic()
            if now < due:
                continue
            if now - due > self.config.max_lag_s:
                self.overruns += 1
                log.warning("clock re-anchored at t=%.2f s: %.2f s of wall time behind "
                            "(the vehicles lose that time; %d so far)", self.time_s,
                            now - due, self.overruns)
                wall0, sim0 = now, self.time_s
            self.tick()

    def close(self) -> None:
        for link in getattr(self, "links", ()):
            if link.signing.active or link.signing.refused:
                link.save_signing_timestamp(self.time_s)
                log.warning("%s", link.signing_report())
        for ep in self.endpoints:
            ep.close()
        self.selector.close()
