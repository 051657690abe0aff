"""Real SITL autopilots in the loop (issue 10 item 5): one SITL process per vehicle,
started and torn down by the launcher (:mod:`gcs.launcher`'s :class:`ProcessSet`), instead
of the built-in simulator.

Per vehicle i (mission id i), as the conformance harness starts real SITL
(``tests/conformance.py``, ``Target._start_real``; README "Conformance suite and real SITL"):

- **ArduPlane / ArduCopter**: ``BIN --model plane|+ --speedup 1 -I K -w --home
  LAT,LON,ALT,HDG --sysid i+1 [--defaults plane.parm|copter.parm]`` in its own working
  directory ``DIR/sitl<i>/`` (eeprom.bin, logs), instance K = K0 + i with TCP 5760 + 10 K
  (SERIAL0), 5762 + 10 K (SERIAL1) and 5763 + 10 K (SERIAL2) free. SITL does not run until
  a client is on SERIAL0 and blocks when SERIAL0's output is not read (AUTOPILOT_FACTS), so
  the launcher keeps one :class:`Serial0Drain` per instance (a thread reading and
  discarding, which also sees the first HEARTBEAT: the readiness); the agent gets SERIAL1,
  ``tcp:127.0.0.1:5762+10K`` (one client per port).
- **PX4** (SIH plane): ``PX4_SIM_MODEL=sihsim_airplane PX4_HOME_LAT/LON/ALT=… BIN -i N -d
  ETC`` in ``DIR/sitl<i>/``, N = N0 + i with UDP 14540 + N, 14580 + N, 18570 + N free;
  system id N + 1 (PX4 sets MAV_SYS_ID from the instance, so the mission config's ``sysid``
  follows it); the agent gets the onboard link ``udpin:0.0.0.0:14540+N``; readiness: the
  first HEARTBEAT there (the launcher listens, then hands the port to the agent).

Homes: each vehicle's SITL home is its launch point on the ground, the (scaled) launch
state's east/north about the mission's geodetic home, at the home's altitude, heading along
the launch course: the planes take off along the departure the scene keeps clear, the
followers from their slots around the leader's. Real SITL starts on the ground (the
simulator's vehicles start airborne): every agent gets ``--takeoff M`` (its launch height;
ArduPlane TAKEOFF, PX4 NAV_TAKEOFF, ArduCopter GUIDED + NAV_TAKEOFF), and the ground station
is started once every vehicle is up (so its launch window starts with the swarm in the air).

Teardown: the :class:`ProcessSet` (ground station, agents — which leave their vehicles in
loiter over the still running SITLs —, SITLs, router; SIGINT / SIGTERM / SIGKILL per process
group, no pid left), then the SERIAL0 drains.
"""

from __future__ import annotations

import math
import os
import random
import socket
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from gcs import launcher as lch

SitlKind = Literal["arduplane-sitl", "px4-sitl", "arducopter-sitl"]

BINARY_NAMES: dict[str, tuple[str, ...]] = {
    "arduplane-sitl": ("arduplane",),
    "arducopter-sitl": ("arducopter",),
    "px4-sitl": ("px4",),
}
"""The binary's file name, looked up in ``--sitl-bin DIR`` (and ``DIR/bin``,
``DIR/build/sitl/bin``, ``DIR/build/px4_sitl_default/bin``)."""

OUTPUT_AIRFRAME: dict[str, tuple[str, str]] = {
    "arduplane-sitl": ("ardupilot-plane", "arduplane-sitl"),
    "px4-sitl": ("px4-plane", "px4-sih-plane"),
    "arducopter-sitl": ("velocity", "copter"),
}
"""SITL -> (the agent output that flies it, its airframe preset)."""

ARDUPILOT = ("arduplane-sitl", "arducopter-sitl")


class SitlError(lch.LaunchError):
    """A SITL binary is missing or an instance did not come up."""


def resolve_binary(kind: str, path: str | os.PathLike[str]) -> Path:
    """The SITL binary: ``path`` itself (an executable file), or the kind's binary in the
    directory ``path`` (:data:`BINARY_NAMES`); :class:`SitlError` naming what was looked
    for otherwise."""
    p = Path(path).expanduser()
    if p.is_file():
        if not os.access(p, os.X_OK):
            raise SitlError(f"--sitl-bin {p}: not executable")
        return p.resolve()
    if not p.is_dir():
        raise SitlError(f"--sitl-bin {p}: no such file or directory")
    tried = []
    for sub in ("", "bin", "build/sitl/bin", "build/px4_sitl_default/bin"):
        for name in BINARY_NAMES[kind]:
            cand = p / sub / name
            tried.append(str(cand))
            if cand.is_file() and os.access(cand, os.X_OK):
                return cand.resolve()
    raise SitlError(f"--sitl-bin {p}: no {kind} binary there (looked for {', '.join(tried)})")


def instance_ports(kind: str, n: int) -> list[tuple[int, int]]:
    """(port, SOCK_*) pairs instance ``n`` of ``kind`` uses."""
    if kind in ARDUPILOT:
        return [(5760 + 10 * n + d, socket.SOCK_STREAM) for d in (0, 2, 3)]
    return [(14540 + n, socket.SOCK_DGRAM), (14580 + n, socket.SOCK_DGRAM),
            (18570 + n, socket.SOCK_DGRAM)]


def _ports_free(pairs: Sequence[tuple[int, int]]) -> bool:
    for port, sock_kind in pairs:
        s = socket.socket(socket.AF_INET, sock_kind)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        finally:
            s.close()
    return True


def free_instances(kind: str, count: int, *, rng: random.Random | None = None) -> int:
    """First of ``count`` consecutive instance numbers whose ports are all free now (probed
    from a random first instance, so parallel runs rarely try the same): ArduPilot within
    0-99 (TCP 5760-6753), PX4 within 0-35 (UDP 14540 + N stays below 14580)."""
    top = 100 if kind in ARDUPILOT else 36
    if count < 1 or count > top:
        raise SitlError(f"{count} {kind} instances: at most {top} on one machine")
    r = rng or random.Random(os.getpid() ^ time.time_ns())
    starts = list(range(top - count + 1))
    r.shuffle(starts)
    for k0 in starts:
        if all(_ports_free(instance_ports(kind, k0 + i)) for i in range(count)):
            return k0
    raise SitlError(f"no {count} consecutive free {kind} instances (ports in use)")


# ----------------------------------------------------------------------- readiness


class Serial0Drain:
    """A reader of one ArduPilot SITL's SERIAL0 (TCP 5760 + 10 K): connects (retrying
    while the SITL boots), reads and discards everything (SITL blocks otherwise), and
    notes the first HEARTBEAT of the autopilot (component 1) with its system id."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.port = port
        self.host = host
        self.heartbeat_sysid: int | None = None
        self.connected = threading.Event()
        self.bytes_read = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"serial0-{port}",
                                        daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mav

        parser = mav.MAVLink(None)
        parser.robust_parsing = True
        sock = None
        while not self._stop.is_set() and sock is None:
            try:
                sock = socket.create_connection((self.host, self.port), timeout=0.5)
            except OSError:
                self._stop.wait(0.2)
        if sock is None:
            return
        self.connected.set()
        sock.settimeout(0.2)
        with sock:
            while not self._stop.is_set():
                try:
                    data = sock.recv(65536)
                except TimeoutError:
                    continue
                except OSError:
                    return
                if not data:
                    return
                self.bytes_read += len(data)
                if self.heartbeat_sysid is None:
                    for m in parser.parse_buffer(data) or []:
                        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                            self.heartbeat_sysid = m.get_srcSystem()
                            break

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def udp_heartbeat_sysid(port: int, timeout_s: float, watch: lch.Proc) -> int:
    """The system id of the first autopilot HEARTBEAT arriving on UDP ``port`` (PX4's
    onboard link), the socket closed again so the agent can bind it."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    end = time.monotonic() + timeout_s
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("0.0.0.0", port))
        s.settimeout(0.2)
        while time.monotonic() < end:
            if not watch.running():
                raise SitlError(f"{watch.name} exited with code {watch.popen.returncode} "
                                f"before its first HEARTBEAT; its log ({watch.log_path}):\n"
                                f"{watch.log_tail()}")
            try:
                data = s.recv(65535)
            except TimeoutError:
                continue
            parser = mav.MAVLink(None)
            parser.robust_parsing = True
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                    return int(m.get_srcSystem())
    raise SitlError(f"no HEARTBEAT on UDP {port} within {timeout_s:g} s from {watch.name}; "
                    f"its log ({watch.log_path}):\n{watch.log_tail()}")


# -------------------------------------------------------------------------- the plan


@dataclass(frozen=True, kw_only=True)
class SitlVehicle:
    """One SITL instance of the swarm."""

    vehicle_id: int
    instance: int
    """ArduPilot ``-I K`` / PX4 ``-i N``."""
    sysid: int
    home: tuple[float, float, float, float]
    """(lat deg, lon deg, alt m AMSL, heading deg) of its SITL home."""
    takeoff_m: float
    """``--takeoff`` height above home given to its agent, m."""

    def agent_url(self, kind: str) -> str:
        if kind in ARDUPILOT:
            return f"tcp:127.0.0.1:{5762 + 10 * self.instance}"
        return f"udpin:0.0.0.0:{14540 + self.instance}"


def first_sysid(kind: str, first_instance: int) -> int:
    """System id of vehicle 0: ArduPilot 1 (``--sysid i + 1``), PX4 N0 + 1 (its instance)."""
    return 1 if kind in ARDUPILOT else first_instance + 1


def plan_vehicles(kind: str, first_instance: int, launch_enu_m: np.ndarray, chi_rad: float,
                  home: tuple[float, float, float], *,
                  min_takeoff_m: float = 30.0) -> list[SitlVehicle]:
    """Vehicle i: instance ``first_instance + i``, its sysid, home at its launch point
    (``launch_enu_m[i]``: east, north about ``home``, up = the takeoff height, at least
    ``min_takeoff_m``), heading along ``chi_rad`` (ENU course; compass 90 deg - chi)."""
    import pymap3d

    pts = np.asarray(launch_enu_m, dtype=float).reshape(-1, 3)
    hdg = math.degrees(math.pi / 2 - chi_rad) % 360.0
    out = []
    for i, (e, n, u) in enumerate(pts):
        lat, lon, _alt = pymap3d.enu2geodetic(e, n, 0.0, home[0], home[1], home[2])
        out.append(SitlVehicle(vehicle_id=i, instance=first_instance + i,
                               sysid=first_sysid(kind, first_instance) + i,
                               home=(float(lat), float(lon), home[2], hdg),
                               takeoff_m=max(min_takeoff_m, float(u))))
    return out


def sitl_argv(kind: str, binary: Path, v: SitlVehicle, *, defaults: str | None = None,
              px4_etc: str | None = None) -> tuple[list[str], dict[str, str]]:
    """(argv, extra environment) of one instance (module docstring)."""
    lat, lon, alt, hdg = v.home
    if kind in ARDUPILOT:
        model = "plane" if kind == "arduplane-sitl" else "+"
        argv = [str(binary), "--model", model, "--speedup", "1", "-I", str(v.instance), "-w",
                "--home", f"{lat:.8f},{lon:.8f},{alt:.2f},{hdg:.1f}", "--sysid", str(v.sysid)]
        if defaults is None:  # build/sitl/bin/arduplane -> Tools/autotest/default_params
            parm = "plane.parm" if kind == "arduplane-sitl" else "copter.parm"
            guess = binary.parents[3] / "Tools/autotest/default_params" / parm \
                if len(binary.parents) > 3 else Path("/nonexistent")
            defaults = str(guess) if guess.is_file() else ""
        if defaults:
            argv += ["--defaults", defaults]
        return argv, {}
    etc = px4_etc or str(binary.parents[1] / "etc")
    env = {"PX4_SIM_MODEL": "sihsim_airplane", "PX4_SIM_SPEED_FACTOR": "1",
           "PX4_HOME_LAT": f"{lat:.8f}", "PX4_HOME_LON": f"{lon:.8f}",
           "PX4_HOME_ALT": f"{alt:.2f}"}
    return [str(binary), "-i", str(v.instance), "-d", etc], env


# ------------------------------------------------------------------------ the launch


@dataclass(frozen=True, kw_only=True)
class SitlSpec:
    """What :func:`launch_sitl_swarm` starts."""

    kind: str
    """``arduplane-sitl``, ``px4-sitl`` or ``arducopter-sitl``."""
    binary: Path
    config: Any
    """The mission (:class:`agent.config.MissionConfig`; sysids as :func:`plan_vehicles`)."""
    config_path: Path
    vehicles: tuple[SitlVehicle, ...]
    zenoh: Literal["peer", "router"] = "peer"
    zenoh_port: int | None = None
    ground_station: tuple[str, ...] | None = None
    """``swarm-gcs run`` argv, started once every vehicle is airborne."""
    ground_station_sigint_s: float = 60.0
    ready_timeout_s: float = 120.0
    """Per SITL instance: its first HEARTBEAT; and every agent's liveliness, s."""
    airborne_timeout_s: float = 300.0
    """Every vehicle up (ArduPlane is armable ~23 s after boot, then climbs), s."""
    defaults: str | None = None
    """ArduPilot ``--defaults`` file (None: the source tree's plane.parm / copter.parm next
    to the binary, if there; ``SWARMLINK_ARDUPILOT_DEFAULTS`` in the demo)."""
    px4_etc: str | None = None
    """PX4's ``etc`` directory (None: ``../etc`` next to ``bin/px4``)."""
    agent_args: tuple[str, ...] = ()
    log_level: str = "info"
    env: Mapping[str, str] = field(default_factory=dict)
    """Extra environment of the SITL processes."""


def airborne(bus: Any, vehicles: Sequence[SitlVehicle], done: set[int]) -> set[int]:
    """Vehicles up: a ``takeoff_done`` event, or a state at >= 0.8 of its takeoff height
    (an early event can be lost before the routes are set up)."""
    for e in bus.inbox.take_events():
        if e.kind == "takeoff_done" and e.vehicle_id is not None:
            done.add(int(e.vehicle_id))
    for v in vehicles:
        st = bus.inbox.latest(bus.keys.state(v.vehicle_id))
        if st is not None and st.armed and st.position_enu_m[2] >= 0.8 * v.takeoff_m:
            done.add(v.vehicle_id)
    return done


@contextmanager
def launch_sitl_swarm(spec: SitlSpec, run_dir: Path, *,
                      deadlines: lch.Deadlines | None = None) -> Iterator[lch.Swarm]:
    """Start router (optional), the SITL instances, the agents (``--takeoff``), wait for
    every vehicle in the air, then the ground station; yield the :class:`gcs.launcher.Swarm`
    (``sim`` = instance 0, ``extra`` = every instance by name); always tear everything
    down afterwards (also on errors and Ctrl-C), the SERIAL0 drains last."""
    from agent.bus import BusConfig, SwarmBus

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg = spec.config
    drains: list[Serial0Drain] = []
    try:
        with lch.ProcessSet(run_dir, deadlines=deadlines) as procs:
            zport = spec.zenoh_port or lch.free_port_block(1)
            hub = f"tcp/127.0.0.1:{zport}"
            router = None
            if spec.zenoh == "router":
                if cfg.bus.mode != "client":
                    raise lch.LaunchError("zenoh='router' needs the mission's bus.mode = "
                                          "'client'")
                router = procs.start("router", lch.python_cmd("gcs", "router", "--listen", hub))
                lch.wait_until(lambda: lch.tcp_open(zport), spec.ready_timeout_s,
                               what="the Zenoh router's port", watch=[router])
                bus_cfg = BusConfig(mode="client", listen=(), connect=(hub,))
            else:
                bus_cfg = BusConfig(listen=(hub,))
            with SwarmBus.open(bus_cfg, cfg.swarm) as bus:
                bus.watch_presence()
                bus.listen_all_vehicles()
                bus.listen_events()
                sitls: dict[str, lch.Proc] = {}
                for v in spec.vehicles:
                    work = run_dir / f"sitl{v.vehicle_id}"
                    work.mkdir(exist_ok=True)
                    argv, env = sitl_argv(spec.kind, spec.binary, v, defaults=spec.defaults,
                                          px4_etc=spec.px4_etc)
                    sitls[f"sitl{v.vehicle_id}"] = procs.start(
                        f"sitl{v.vehicle_id}", argv, env={**env, **spec.env}, cwd=work)
                for v in spec.vehicles:
                    p = sitls[f"sitl{v.vehicle_id}"]
                    if spec.kind in ARDUPILOT:
                        d = Serial0Drain(5760 + 10 * v.instance)
                        drains.append(d)
                        lch.wait_until(lambda d=d: d.heartbeat_sysid is not None,
                                       spec.ready_timeout_s,
                                       what=f"{p.name}'s first HEARTBEAT on SERIAL0 (TCP "
                                            f"{d.port})", watch=[p])
                        got = d.heartbeat_sysid
                    else:
                        got = udp_heartbeat_sysid(14540 + v.instance, spec.ready_timeout_s, p)
                    if got != v.sysid:
                        raise SitlError(f"{p.name}: HEARTBEAT from system {got}, expected "
                                        f"{v.sysid}")
                swarm = lch.Swarm(spec=spec, procs=procs,  # type: ignore[arg-type]
                                  mavlink_port=0, hub=hub, bus=bus,
                                  sim=sitls["sitl0"], router=router, extra=dict(sitls))
                for v in spec.vehicles:
                    swarm.agents[v.vehicle_id] = procs.start(
                        f"agent{v.vehicle_id}", group="agents", argv=lch.python_cmd(
                            "agent", "run", "--id", str(v.vehicle_id), "--mavlink",
                            v.agent_url(spec.kind), "--config", str(spec.config_path),
                            "--zenoh-connect", hub, "--log-level", spec.log_level,
                            "--takeoff", f"{v.takeoff_m:.1f}", *spec.agent_args))
                want = {str(v.vehicle_id) for v in spec.vehicles}
                lch.wait_until(lambda: want <= bus.present(), spec.ready_timeout_s,
                               what=f"liveliness of agents {sorted(want - bus.present())}",
                               watch=[*sitls.values(), *swarm.agents.values()])
                up: set[int] = set()
                lch.wait_until(lambda: len(airborne(bus, spec.vehicles, up)) ==
                               len(spec.vehicles), spec.airborne_timeout_s,
                               what=f"every vehicle airborne (up: {sorted(up)})",
                               watch=[*sitls.values(), *swarm.agents.values()], poll_s=0.2)
                if spec.ground_station is not None:
                    swarm.gcs = procs.start("gcs", spec.ground_station,
                                            sigint_s=spec.ground_station_sigint_s)
                try:
                    yield swarm
                finally:
                    if swarm.gcs is not None:
                        procs.stop(swarm.gcs)
                    procs.close()
    finally:
        for d in drains:
            d.close()




# ------------------------------------------------------------------------- the demo


def run_sitl_demo(args: Any) -> int:
    """``swarm-gcs demo --autopilot KIND --sitl-bin PATH``: the demo's mission with one real
    SITL per vehicle (module docstring), the scene scaled for the airframe
    (:mod:`gcs.sitl_scene`, ``swarm-gcs run --scene-scale auto``), the mission time limit
    scaled by the flight-time ratio k v_paper / v (the paper's 100 m/s over the scaled
    distances at the airframe's cruise)."""
    import sys

    from agent.config import AIRFRAME_PRESETS, ConfigError
    from gcs.demo import GCS_SIGINT_S, fly_launched
    from gcs.mission_config import MissionConfigError, handover_states, mission_vehicles
    from gcs.sitl_scene import PAPER_AIRFRAME, scale_point, scaling_for

    def bad(msg: str) -> int:
        print(f"swarm-gcs demo: error: {msg}", file=sys.stderr)
        return 2

    kind = args.autopilot
    if args.vehicles < 2:
        return bad("--vehicles needs a leader and at least one follower")
    if not getattr(args, "sitl_bin", None):
        return bad(f"--autopilot {kind} needs --sitl-bin PATH (the SITL binary or its "
                   "build directory)")
    if args.speedup != 1.0:
        return bad("--speedup is the built-in simulator's; real SITL runs at real time")
    try:
        binary = resolve_binary(kind, args.sitl_bin)
        k0 = free_instances(kind, args.vehicles)
    except SitlError as exc:
        return bad(str(exc))
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    output, airframe = OUTPUT_AIRFRAME[kind]
    airframe = args.airframe or airframe
    zport = lch.free_port_block(1)
    hub = f"tcp/127.0.0.1:{zport}"
    extra: dict[str, Any] = {}
    if args.zenoh == "router":
        extra["bus"] = {"mode": "client", "listen": [], "connect": [hub]}
    try:
        cfg_dict = lch.mission_dict(n_followers=args.vehicles - 1, swarm=f"demo{os.getpid()}",
                                    law_mode=args.mode, output=output, airframe=airframe,
                                    **extra)
        base = first_sysid(kind, k0)
        for i, v in enumerate(cfg_dict["vehicles"]):
            v["sysid"] = base + i
        cfg = lch.write_mission(out / "mission.json", cfg_dict)
        mission_vehicles(cfg)
        scaling = scaling_for(cfg)
        states = handover_states(cfg)
    except (ConfigError, MissionConfigError, ValueError) as exc:
        return bad(str(exc))
    lead = states[0, :3]
    lead2 = scale_point(lead, scaling)
    launch = lead2 + (states[:, :3] - lead)  # the slots keep their absolute offsets
    vehicles = plan_vehicles(kind, k0, launch, float(states[0, 5]), lch.HOME)
    cruise = cfg.leader.airframe_params.cruise_m_s
    timeout = args.timeout * scaling.k * AIRFRAME_PRESETS[PAPER_AIRFRAME].cruise_m_s / cruise
    record = out / "record"
    gcs_argv = lch.python_cmd(
        "gcs", "run", "--config", str(out / "mission.json"), "--env", args.env,
        "--seed", str(args.seed), "--zenoh-connect", hub, "--out", str(record),
        "--timeout", f"{timeout:.0f}", "--status", "line", "--log-level", "info",
        "--scene-scale", "auto", *(["--static"] if args.static else []),
        *(["--block-every", f"{args.block_every:g}"]
          if getattr(args, "block_every", None) is not None else []))
    defaults = os.environ.get("SWARMLINK_ARDUCOPTER_DEFAULTS" if kind == "arducopter-sitl"
                              else "SWARMLINK_ARDUPILOT_DEFAULTS")
    spec = SitlSpec(kind=kind, binary=binary, config=cfg, config_path=out / "mission.json",
                    vehicles=tuple(vehicles), zenoh=args.zenoh, zenoh_port=zport,
                    ground_station=tuple(gcs_argv), ground_station_sigint_s=GCS_SIGINT_S,
                    defaults=defaults, px4_etc=os.environ.get("SWARMLINK_PX4_ETC"))
    ports = ", ".join(f"{v.vehicle_id}: sysid {v.sysid} {v.agent_url(kind)}" for v in vehicles)
    print(f"swarm-gcs demo: {args.vehicles} vehicles ({kind} {binary}, {output}, {airframe}, "
          f"{args.mode}), {args.env} seed {args.seed} scaled by k = {scaling.k:.3f}, "
          f"takeoff to {vehicles[0].takeoff_m:.0f} m, mission time limit {timeout:.0f} s, "
          f"Zenoh {args.zenoh} {hub}; agents {ports}; logs in {out}", flush=True)
    return fly_launched(launch_sitl_swarm(spec, out), record,
                        quiet=getattr(args, "quiet", False),
                        started="every vehicle airborne; processes")


__all__ = ["OUTPUT_AIRFRAME", "Serial0Drain", "SitlError", "SitlSpec", "SitlVehicle",
           "free_instances", "launch_sitl_swarm", "plan_vehicles", "resolve_binary",
           "run_sitl_demo", "sitl_argv"]
