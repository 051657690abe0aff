"""Start and stop the processes of a loopback swarm (issue 10 item 2).

A run is a set of OS processes, each in its own process group (session), each logging to a
file in the run's directory:

- ``swarm-sim``: one process, N vehicles, vehicle i on MAVLink ``tcpin`` port P + i with
  system id i + 1 (the mission config's ``sysid``);
- N ``swarm-agent run`` processes, agent i on ``tcp:127.0.0.1:P + i``;
- optionally ``swarm-gcs router`` (a Zenoh router in Python) and ``swarm-gcs run``.

Readiness is waited for, not slept for: the simulator's ready line in its log, a TCP port
accepting connections (the router), each agent's liveliness token ``alive/<id>`` seen by
the launcher's own Zenoh session (:class:`Swarm.bus`, which also lets tests publish plans
and read every vehicle's state).

Teardown (:meth:`ProcessSet.close`, also on an exception, on SIGINT / Ctrl-C of the
launcher, on SIGTERM, and at interpreter exit) stops the processes in the reverse order of
their start (ground station, agents — which put their vehicles in loiter over the still
running simulator — then the simulator, then the router): SIGINT to the process group, then
SIGTERM after :attr:`Deadlines.sigint_s`, then SIGKILL after :attr:`Deadlines.sigterm_s`;
every process is reaped, and :func:`group_members` (a scan of ``/proc``) confirms that no
member of any group is left.

Ports: a block of free consecutive loopback TCP ports (:func:`free_port_block`, probed by
binding from a random base below the kernel's ephemeral range), so parallel runs do not
collide. Zenoh: every agent connects to one hub endpoint — the launcher's own peer
session (``zenoh="peer"``; gossip then meshes the peers) or the router (``zenoh="router"``;
the mission config then puts the agents in client mode).

Mission configs for N vehicles against the simulator (:func:`mission_dict`,
:func:`sim_init`): the agent's format (``agent.config``); 1 + 4 is the paper's swarm (fig. 7
topology, diamond), more followers fly a wedge or line with every follower hearing the
leader (K = 1) and its neighbours in a chain (A).
"""

from __future__ import annotations

import atexit
import json
import logging
import math
import os
import random
import signal
import socket
import subprocess
import sys
import time
import weakref
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Literal

import numpy as np

from agent.config import MissionConfig, parse_config

LOG = logging.getLogger("swarmlink.launcher")
REPO = Path(__file__).resolve().parents[1]

HOME = (47.397742, 8.545594, 488.0)
"""The simulator's default home (PX4 SITL's Zurich)."""

PORT_RANGE = (20000, 32000)
"""Where ports are probed: below the Linux ephemeral range (32768-60999), so a port found
free is not handed to some other socket by the kernel a moment later."""

PAPER_A = [[0, 0, 0, 1], [1, 0, 0, 1], [1, 0, 0, 1], [0, 1, 1, 0]]
"""The paper's fig. 7 adjacency of the four followers (only UAV1 hears the leader)."""
PAPER_K = [1, 0, 0, 0]

SIM_PRESET = {"paper-100": "paper", "arduplane-sitl": "arduplane-sitl",
              "px4-sih-plane": "px4-sih-plane", "copter": "copter"}
"""Agent airframe preset -> the simulator's preset of the same aircraft (the init file
also carries the agent's numbers, so the simulated vehicle is the model the agent uses)."""


class LaunchError(RuntimeError):
    """A process did not start or did not become ready (the message names it and quotes
    its log)."""


# ----------------------------------------------------------------------------- ports


def free_port_block(n: int, kind: int = socket.SOCK_STREAM, *,
                    rng: random.Random | None = None) -> int:
    """First of ``n`` consecutive loopback ports free now (TCP by default, or UDP).

    Probed by binding, from a random base (seeded per process and time unless ``rng`` is
    given), so parallel runs do not pick the same block.
    """
    if n < 1:
        raise ValueError(f"a port block needs n >= 1, got {n}")
    r = rng or random.Random(os.getpid() ^ time.time_ns())
    for _ in range(200):
        base = r.randrange(PORT_RANGE[0], PORT_RANGE[1] - n)
        socks: list[socket.socket] = []
        try:
            for i in range(n):
                s = socket.socket(socket.AF_INET, kind)
                socks.append(s)
                s.bind(("127.0.0.1", base + i))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise LaunchError(f"no block of {n} free loopback ports in {PORT_RANGE}")


def tcp_open(port: int, host: str = "127.0.0.1", timeout_s: float = 0.2) -> bool:
    """Whether something accepts TCP connections on ``host:port`` now."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


# ------------------------------------------------------------------------- processes


@dataclass(frozen=True, kw_only=True)
class Deadlines:
    """How long each teardown stage waits for a process group before the next signal."""

    sigint_s: float = 10.0
    """After SIGINT (agents put their vehicle in loiter: up to 5 s), s."""
    sigterm_s: float = 3.0
    """After SIGTERM, s."""
    sigkill_s: float = 3.0
    """After SIGKILL (reaping), s."""


def group_members(pgid: int) -> list[int]:
    """Pids of the live (non-zombie) processes of process group ``pgid`` (from /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        # fields after the command name "(...)": state, ppid, pgrp
        rest = stat[stat.rfind(")") + 2:].split()
        if len(rest) >= 3 and int(rest[2]) == pgid and rest[0] != "Z":
            out.append(int(entry))
    return out


def pid_alive(pid: int) -> bool:
    """Whether ``pid`` names a live process that is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rfind(")") + 2:].split()[0] != "Z"


@dataclass(eq=False)
class Proc:
    """One started process (the leader of its own process group)."""

    name: str
    argv: tuple[str, ...]
    log_path: Path
    popen: subprocess.Popen[bytes]
    exit_code: int | None = None
    """Its exit code once stopped (negative: killed by that signal)."""
    stopped_by: str | None = None
    """The signal that ended it in teardown (``SIGINT``, ``SIGTERM``, ``SIGKILL``), or
    ``None`` if it had exited by itself."""
    sigint_s: float | None = None
    """Its own wait after SIGINT (None: the set's :attr:`Deadlines.sigint_s`), e.g. for a
    ground station writing its record and plots on the way out."""
    group: str | None = None
    """Processes started one after the other with the same group are stopped together
    (:meth:`ProcessSet.close`)."""

    @property
    def pid(self) -> int:
        return self.popen.pid

    def running(self) -> bool:
        return self.popen.poll() is None

    def log_tail(self, chars: int = 3000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-chars:]
        except OSError:
            return ""


class ProcessSet:
    """Processes started in order, stopped in reverse order, none left behind.

    Use as a context manager; :meth:`close` is idempotent and also runs at interpreter
    exit. While open, SIGTERM to the launcher raises :class:`KeyboardInterrupt` in the main
    thread (as SIGINT does), so both unwind through :meth:`close`.
    """

    _open_sets: weakref.WeakSet[ProcessSet] = weakref.WeakSet()

    def __init__(self, run_dir: Path, *, deadlines: Deadlines | None = None) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.deadlines = deadlines or Deadlines()
        self.procs: list[Proc] = []
        self.closed = False
        self._old_sigterm: Any = None
        ProcessSet._open_sets.add(self)

    def __enter__(self) -> ProcessSet:
        import threading

        if threading.current_thread() is threading.main_thread():
            self._old_sigterm = signal.signal(signal.SIGTERM, _sigterm_to_interrupt)
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def start(self, name: str, argv: Sequence[str], *,
              env: Mapping[str, str] | None = None, sigint_s: float | None = None,
              cwd: Path | None = None, group: str | None = None) -> Proc:
        """Start ``argv`` in a new session (its own process group), stdout and stderr to
        ``<run_dir>/<name>.log``, stdin closed, in ``cwd`` (default: the repository)."""
        if self.closed:
            raise LaunchError("this process set is closed")
        log_path = self.run_dir / f"{name}.log"
        full_env = dict(os.environ)
        full_env["PYTHONUNBUFFERED"] = "1"
        if env:
            full_env.update(env)
        with log_path.open("wb") as out:
            popen = subprocess.Popen(list(argv), cwd=cwd or REPO, stdin=subprocess.DEVNULL,
                                     stdout=out, stderr=subprocess.STDOUT,
                                     start_new_session=True, env=full_env)
        proc = Proc(name=name, argv=tuple(argv), log_path=log_path, popen=popen,
                    sigint_s=sigint_s, group=group)
        self.procs.append(proc)
        LOG.info("started %s (pid %d): %s", name, popen.pid, " ".join(argv))
        return proc

    def pids(self) -> list[int]:
        """Every process of every group started here that is alive now."""
        out: list[int] = []
        for p in self.procs:
            out.extend(group_members(p.pid))
        return sorted(set(out))

    def stop(self, proc: Proc) -> int:
        """Stop one process group: SIGINT, then SIGTERM, then SIGKILL, each with its
        deadline; returns the exit code. Reaps the process and waits for its group."""
        self.stop_together([proc])
        return -999 if proc.exit_code is None else proc.exit_code

    def stop_together(self, procs: Sequence[Proc]) -> None:
        """Stop several process groups at once: each signal of the escalation goes to every
        one still there, then the longest of their deadlines is waited out (or until all
        are gone). N agents whose vehicles cannot confirm a loiter (the simulator died)
        each spend their safe-mode timeout: one after the other that was N times it."""
        d = self.deadlines

        def gone(p: Proc) -> bool:
            return p.popen.poll() is not None and not group_members(p.pid)

        for k, sig in enumerate((signal.SIGINT, signal.SIGTERM, signal.SIGKILL)):
            left = [p for p in procs if not gone(p)]
            if not left:
                break
            for p in left:
                if p.popen.poll() is None:
                    p.stopped_by = sig.name
                try:
                    os.killpg(p.pid, sig)
                except (ProcessLookupError, PermissionError):
                    pass
            wait_s = max((d.sigint_s if p.sigint_s is None else p.sigint_s) if k == 0 else
                         (d.sigterm_s if k == 1 else d.sigkill_s) for p in left)
            end = time.monotonic() + wait_s
            while time.monotonic() < end and not all(gone(p) for p in left):
                time.sleep(0.02)
        for p in procs:
            try:
                p.popen.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                LOG.error("%s (pid %d) survived SIGKILL", p.name, p.pid)
            p.exit_code = p.popen.returncode

    def close(self) -> None:
        """Stop everything, newest first (idempotent); consecutive processes of one
        ``group`` (the agents) together (:meth:`stop_together`)."""
        if self.closed:
            return
        self.closed = True
        try:
            batch: list[Proc] = []
            for proc in reversed(self.procs):
                if batch and (proc.group is None or proc.group != batch[0].group):
                    self.stop_together(batch)
                    batch = []
                batch.append(proc)
            if batch:
                self.stop_together(batch)
        finally:
            if self._old_sigterm is not None:
                try:
                    signal.signal(signal.SIGTERM, self._old_sigterm)
                except ValueError:
                    pass
            ProcessSet._open_sets.discard(self)


def _sigterm_to_interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


@atexit.register
def _close_all() -> None:  # pragma: no cover - interpreter exit
    for ps in list(ProcessSet._open_sets):
        ps.close()


def wait_until(pred: Callable[[], bool], timeout_s: float, *, what: str,
               watch: Sequence[Proc] = (), poll_s: float = 0.05) -> None:
    """Poll ``pred`` until it holds; :class:`LaunchError` naming ``what`` on the timeout or
    as soon as one of ``watch`` has exited (with its log's tail)."""
    end = time.monotonic() + timeout_s
    while True:
        if pred():
            return
        for p in watch:
            if not p.running():
                raise LaunchError(f"{p.name} exited with code {p.popen.returncode} while "
                                  f"waiting for {what}; its log ({p.log_path}):\n"
                                  f"{p.log_tail()}")
        if time.monotonic() >= end:
            logs = "".join(f"\n--- {p.name} ({p.log_path}):\n{p.log_tail(1500)}"
                           for p in watch)
            raise LaunchError(f"timed out after {timeout_s:g} s waiting for {what}{logs}")
        time.sleep(poll_s)


def log_has(proc: Proc, prefix: str) -> bool:
    """Whether a line of the process's log starts with ``prefix``."""
    try:
        text = proc.log_path.read_text(errors="replace")
    except OSError:
        return False
    return any(line.startswith(prefix) for line in text.splitlines())


# ----------------------------------------------------------------- mission generation


def default_shape(n_followers: int) -> str:
    """The paper's diamond for four followers, a wedge otherwise."""
    return "diamond" if n_followers == 4 else "wedge"


def topology_for(n_followers: int, shape: str) -> tuple[list[list[float]], list[float]]:
    """(A, K): the paper's fig. 7 for 1 + 4 in a diamond; otherwise every follower hears
    the leader (K = 1, so the leader reaches everyone in one hop) and its neighbours in
    a chain (follower i hears i - 1 and i + 1), which the distributed estimator uses."""
    if n_followers == 4 and shape == "diamond":
        return [list(map(float, row)) for row in PAPER_A], [float(k) for k in PAPER_K]
    a = np.zeros((n_followers, n_followers))
    for i in range(n_followers - 1):
        a[i, i + 1] = a[i + 1, i] = 1.0
    return a.tolist(), [1.0] * n_followers


def mission_dict(*, n_followers: int, swarm: str, law_mode: str = "distributed",
                 output: str = "px4-plane", airframe: str | Mapping[str, float] = "paper-100",
                 shape: str | None = None, home: tuple[float, float, float] = HOME,
                 **sections: Any) -> dict[str, Any]:
    """A mission config (the agent's JSON/TOML format) for 1 + ``n_followers`` vehicles
    against the simulator: vehicle i has mission id i and MAVLink system id i + 1 (the
    simulator's numbering), vehicle 0 leads. ``sections`` (``gains``, ``rates``,
    ``timeouts``, ``bus``, ``formation`` …) are merged in as given. Validated with
    :func:`agent.config.parse_config` (a :class:`agent.config.ConfigError` otherwise)."""
    if n_followers < 1:
        raise ValueError(f"a swarm needs at least one follower, got {n_followers}")
    shape = shape or default_shape(n_followers)
    a, k = topology_for(n_followers, shape)
    af: Any = dict(airframe) if isinstance(airframe, Mapping) else airframe
    cfg: dict[str, Any] = {
        "schema": "swarmlink.mission/1", "swarm": swarm, "law_mode": law_mode,
        "home": {"lat_deg": home[0], "lon_deg": home[1], "alt_m": home[2]},
        "vehicles": [{"id": i, "role": "leader" if i == 0 else "follower", "sysid": i + 1,
                      "output": output, "airframe": af} for i in range(n_followers + 1)],
        "topology": {"A": a, "K": k},
        "formation": {"shape": shape},
    }
    for key, value in sections.items():
        if isinstance(value, Mapping) and isinstance(cfg.get(key), dict):
            cfg[key] = {**cfg[key], **value}
        else:
            cfg[key] = value
    parse_config(cfg)
    return cfg


def write_mission(path: Path, cfg: Mapping[str, Any]) -> MissionConfig:
    """Write a mission dict as JSON and return it validated."""
    path.write_text(json.dumps(cfg, indent=1))
    return parse_config(json.loads(path.read_text()))


def sim_airframe(config: MissionConfig, vehicle_id: int) -> dict[str, Any]:
    """The init-file fields that make the simulated vehicle the agent's model of it:
    the simulator's preset of that aircraft (if any) plus the agent's numbers."""
    v = config.vehicle(vehicle_id)
    af = v.airframe_params
    p = af.to_params()
    out: dict[str, Any] = {
        "cruise_m_s": af.cruise_m_s,
        "airframe": {"c1_per_s": p.c1_per_s, "c2_per_s": p.c2_per_s, "c3_per_s": p.c3_per_s,
                     "v_min_m_s": p.v_min_m_s, "v_max_m_s": p.v_max_m_s,
                     "gamma_max_rad": p.gamma_max_rad,
                     "chi_rate_max_rad_s": p.chi_rate_max_rad_s}}
    if isinstance(v.airframe, str) and v.airframe in SIM_PRESET:
        out["preset"] = SIM_PRESET[v.airframe]
    return out


def slot_positions(config: MissionConfig, leader_enu_m: Sequence[float], chi_rad: float,
                   d_fr_m: float, gamma_rad: float = 0.0) -> np.ndarray:
    """(N, 3) ENU positions of the followers' slots for a leader at ``leader_enu_m`` on
    course ``chi_rad`` with spacing ``d_fr_m`` (slots are in O_r: forward, right, down)."""
    from gcs.offline import leader_frame

    x0 = np.array([*leader_enu_m, 1.0, gamma_rad, chi_rad])
    rot = leader_frame(x0)
    slots = np.array(config.slots, dtype=float)
    return np.asarray(leader_enu_m, dtype=float) + d_fr_m * slots @ rot.T


def sim_init(config: MissionConfig, *, leader_enu_m: Sequence[float], chi_rad: float,
             d_fr_m: float, speed_m_s: float | None = None,
             rng: np.random.Generator | None = None, position_jitter_m: float = 0.0,
             speed_jitter_m_s: float = 0.0, chi_jitter_rad: float = 0.0,
             airborne: bool = True) -> dict[str, Any]:
    """The simulator's ``--init`` document: the leader at ``leader_enu_m`` on course
    ``chi_rad``, each follower on its slot (spacing ``d_fr_m``), all at ``speed_m_s``
    (default: each airframe's cruise), optionally perturbed by seeded uniform jitter
    (±``position_jitter_m`` per axis, ±``speed_jitter_m_s``, ±``chi_jitter_rad``; the
    leader is never perturbed). Vehicles are listed in mission-id order = system id − 1."""
    if position_jitter_m or speed_jitter_m_s or chi_jitter_rad:
        if rng is None:
            raise ValueError("jitter needs an np.random.Generator (seeded)")
    by_id = {v.id: v for v in config.vehicles}
    ids = sorted(by_id)
    if ids != list(range(len(ids))) or any(by_id[i].sysid != i + 1 for i in ids):
        raise ValueError("the simulator numbers vehicle i as system id i + 1: the mission "
                         "ids must be 0..N-1 with sysid = id + 1")
    slots = slot_positions(config, leader_enu_m, chi_rad, d_fr_m)
    row = {v.id: i for i, v in enumerate(config.followers)}
    vehicles = []
    for vid in ids:
        v = by_id[vid]
        af = v.airframe_params
        speed = af.cruise_m_s if speed_m_s is None else speed_m_s
        chi = chi_rad
        if v.role == "leader":
            pos = np.asarray(leader_enu_m, dtype=float)
        else:
            pos = slots[row[vid]].copy()
            if rng is not None:
                pos += rng.uniform(-position_jitter_m, position_jitter_m, 3)
                speed += float(rng.uniform(-speed_jitter_m_s, speed_jitter_m_s))
                chi += float(rng.uniform(-chi_jitter_rad, chi_jitter_rad))
        speed = float(np.clip(speed, af.v_min_m_s, af.v_max_m_s))
        vehicles.append({"position_m": [float(c) for c in pos], "speed_m_s": speed,
                         "gamma_rad": 0.0, "chi_rad": float(chi), "airborne": airborne,
                         **sim_airframe(config, vid)})
    return {"vehicles": vehicles}


def sim_init_from_states(config: MissionConfig, states: np.ndarray, *,
                         mode: str | None = None) -> dict[str, Any]:
    """The simulator's ``--init`` document from (1 + N, 6) states [x, y, z, v_g, gamma,
    chi] in mission-id order (the offline mission's launch states,
    :func:`gcs.mission_config.mission_vehicles`), airborne, each with its airframe, and
    booting in ``mode`` (a mode name of the simulator's personality; None: its loiter)."""
    x = np.asarray(states, dtype=float)
    ids = sorted(v.id for v in config.vehicles)
    if x.shape != (len(ids), 6):
        raise ValueError(f"states must be ({len(ids)}, 6), got {x.shape}")
    return {"vehicles": [
        {"position_m": [float(c) for c in row[:3]], "speed_m_s": float(row[3]),
         "gamma_rad": float(row[4]), "chi_rad": float(row[5]), "airborne": True,
         **({} if mode is None else {"mode": mode}),
         **sim_airframe(config, vid)} for vid, row in zip(ids, x, strict=True)]}


# ---------------------------------------------------------------------------- a swarm


def python_cmd(module: str, *args: str) -> list[str]:
    """``python -m module args…`` with this interpreter (the venv's entry points)."""
    return [sys.executable, "-m", module, *args]


@dataclass(frozen=True, kw_only=True)
class SwarmSpec:
    """What :func:`launch_swarm` starts."""

    config: MissionConfig
    """The mission (vehicle i = simulator vehicle i, system id i + 1)."""
    config_path: Path
    """Where it is written (passed to every agent)."""
    init: Mapping[str, Any] | None = None
    """The simulator's ``--init`` document (None: parked at home)."""
    personality: str = "px4"
    """The simulator's personality (``swarm-sim --personality``)."""
    speedup: float = 1.0
    """The simulator's speed-up (agents run on the wall clock: keep 1 unless their
    timeouts are scaled too)."""
    zenoh: Literal["peer", "router"] = "peer"
    """``peer``: agents connect to the launcher's peer session; ``router``: a
    ``swarm-gcs router`` process is started and every agent is its client."""
    sim_args: tuple[str, ...] = ()
    """Extra ``swarm-sim`` arguments."""
    agent_args: tuple[str, ...] = ()
    """Extra ``swarm-agent run`` arguments (e.g. ``--takeoff 40``)."""
    ready_timeout_s: float = 60.0
    """How long the simulator, router and agents may take to become ready."""
    log_level: str = "info"
    """Log level of the agents."""
    zenoh_port: int | None = None
    """The hub's TCP port (None: a free one). With ``zenoh="router"`` the mission's
    ``[bus]`` must be ``mode = "client"``; its ``connect`` is replaced by the hub."""
    ground_station: tuple[str, ...] | None = None
    """``swarm-gcs run`` argv (connected to the hub: give ``zenoh_port``), started before
    the simulator so that it is waiting for the agents when they appear and plans from the
    vehicles' launch states at once; stopped first (it publishes its end plan while the
    agents still fly)."""
    ground_station_sigint_s: float = 60.0
    """How long the ground station may take after SIGINT (end plan, record, plots), s."""
    zenoh_configs: Mapping[str, Path] | None = None
    """TLS (``zenoh="router"`` only): the Zenoh config files by role, ``router``,
    ``monitor`` (the launcher's own session) and ``vehicle-<id>`` (each agent's
    ``--zenoh-config``), as :meth:`gcs.secure.SecureLayout.zenoh_configs`; the hub is then
    ``tls/127.0.0.1:PORT``. None: plain TCP."""


@dataclass(eq=False)
class Swarm:
    """A running swarm: its processes, ports, and the launcher's Zenoh session."""

    spec: SwarmSpec
    procs: ProcessSet
    mavlink_port: int
    """Vehicle i's MAVLink TCP port is ``mavlink_port + i``."""
    hub: str
    """The Zenoh endpoint everyone connects to (the launcher's peer or the router)."""
    bus: Any
    """The launcher's :class:`agent.bus.SwarmBus` (hears every vehicle and event)."""
    sim: Proc
    agents: dict[int, Proc] = field(default_factory=dict)
    router: Proc | None = None
    gcs: Proc | None = None
    extra: dict[str, Proc] = field(default_factory=dict)

    def check_alive(self) -> None:
        """:class:`LaunchError` if any process has exited."""
        for p in self.procs.procs:
            if not p.running():
                raise LaunchError(f"{p.name} exited with code {p.popen.returncode}; its log "
                                  f"({p.log_path}):\n{p.log_tail()}")

    def kill_agent(self, vehicle_id: int, sig: signal.Signals = signal.SIGKILL) -> int:
        """Send ``sig`` to vehicle ``vehicle_id``'s agent's process group (SIGKILL: a crash,
        nothing undone) and reap it; returns its exit code (negative: the signal)."""
        proc = self.agents[vehicle_id]
        os.killpg(proc.pid, sig)
        proc.popen.wait(timeout=10.0)
        wait_until(lambda: not group_members(proc.pid), 5.0, what=f"{proc.name}'s group gone")
        proc.exit_code = proc.popen.returncode
        proc.stopped_by = sig.name
        return proc.exit_code

    def stop_gcs(self, sig: signal.Signals = signal.SIGKILL) -> int:
        """Stop the ground station with ``sig`` alone (SIGKILL: a crash, no end plan, no
        record; SIGINT / SIGTERM: its orderly end, within its deadline) and reap it; returns
        its exit code (negative: the signal). :meth:`start_gcs` starts another."""
        gcs = self.gcs
        if gcs is None:
            raise LaunchError("this swarm has no ground station")
        if gcs.running():
            os.killpg(gcs.pid, sig)
            gcs.popen.wait(timeout=10.0 if sig == signal.SIGKILL else
                           gcs.sigint_s or self.procs.deadlines.sigint_s)
            gcs.stopped_by = sig.name
        gcs.exit_code = gcs.popen.returncode
        return gcs.exit_code

    def start_gcs(self, argv: Sequence[str] | None = None) -> Proc:
        """Start a new ground station after :meth:`stop_gcs`, with ``argv`` (default: the
        last one's command line), logging to ``gcs<k>.log``; it becomes :attr:`gcs` (stopped
        first at teardown). Wait for the old one's liveliness token to go first (``"gcs"``
        not in ``bus.present()``), or the new one refuses the bus."""
        old = self.gcs
        if old is None or old.running():
            raise LaunchError("start_gcs needs a stopped ground station (stop_gcs)")
        k = sum(p.name.startswith("gcs") for p in self.procs.procs) + 1
        self.gcs = self.procs.start(f"gcs{k}", tuple(argv or old.argv), sigint_s=old.sigint_s)
        return self.gcs


def agent_argv(config_path: Path, vehicle_id: int, mavlink_port: int, hub: str,
               *extra: str, log_level: str = "info") -> list[str]:
    """``swarm-agent run`` for vehicle ``vehicle_id`` (simulator vehicle = mission id)."""
    return python_cmd("agent", "run", "--id", str(vehicle_id), "--mavlink",
                      f"tcp:127.0.0.1:{mavlink_port + vehicle_id}", "--config",
                      str(config_path), "--zenoh-connect", hub, "--log-level", log_level,
                      *extra)


@contextmanager
def launch_swarm(spec: SwarmSpec, run_dir: Path, *,
                 deadlines: Deadlines | None = None) -> Iterator[Swarm]:
    """Start router (optional), simulator and agents; yield when every agent's liveliness
    token is seen; always tear everything down afterwards (also on errors and Ctrl-C)."""
    from agent.bus import BusConfig, SwarmBus

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg = spec.config
    n = len(cfg.vehicles)
    with ProcessSet(run_dir, deadlines=deadlines) as procs:
        zport = spec.zenoh_port or free_port_block(1)
        zc = spec.zenoh_configs
        hub = f"{'tls' if zc else 'tcp'}/127.0.0.1:{zport}"
        router = None
        if zc and spec.zenoh != "router":
            raise LaunchError("zenoh_configs (TLS) need zenoh='router'")
        if spec.zenoh == "router":
            if cfg.bus.mode != "client":
                raise LaunchError("zenoh='router' needs the mission's bus.mode = 'client'")
            router = procs.start("router", python_cmd(
                "gcs", "router", *(["--zenoh-config", str(zc["router"])] if zc else []),
                "--listen", hub))
            wait_until(lambda: tcp_open(zport), spec.ready_timeout_s,
                       what="the Zenoh router's port", watch=[router])
            bus_cfg = (BusConfig.with_file(zc["monitor"], mode="client", listen=(),
                                           connect=(hub,)) if zc else
                       BusConfig(mode="client", listen=(), connect=(hub,)))
        else:
            bus_cfg = BusConfig(listen=(hub,))
        with SwarmBus.open(bus_cfg, cfg.swarm) as bus:
            bus.watch_presence()
            bus.listen_all_vehicles()
            bus.listen_events()
            gcs = None
            if spec.ground_station is not None:
                gcs = procs.start("gcs", spec.ground_station,
                                  sigint_s=spec.ground_station_sigint_s)
            port = free_port_block(n)
            sim_argv = python_cmd("sim_vehicle", "--vehicles", str(n), "--mavlink",
                                  f"tcpin:127.0.0.1:{port}", "--personality",
                                  spec.personality, "--speedup", f"{spec.speedup:g}",
                                  *spec.sim_args)
            if spec.init is not None:
                init_path = run_dir / "sim_init.json"
                init_path.write_text(json.dumps(spec.init, indent=1))
                sim_argv += ["--init", str(init_path)]
            sim = procs.start("sim", sim_argv)
            wait_until(lambda: log_has(sim, "swarm-sim:"), spec.ready_timeout_s,
                       what="the simulator's ready line", watch=[sim])
            swarm = Swarm(spec=spec, procs=procs, mavlink_port=port, hub=hub, bus=bus,
                          sim=sim, router=router, gcs=gcs)
            for v in cfg.vehicles:
                swarm.agents[v.id] = procs.start(
                    f"agent{v.id}", group="agents", argv=agent_argv(
                        spec.config_path, v.id, port, hub, *spec.agent_args,
                        *(["--zenoh-config", str(zc[f"vehicle-{v.id}"])] if zc else []),
                        log_level=spec.log_level))
            want = {str(v.id) for v in cfg.vehicles}
            wait_until(lambda: want <= bus.present(), spec.ready_timeout_s,
                       what=f"liveliness of agents {sorted(want - bus.present())}",
                       watch=[sim, *swarm.agents.values()])
            try:
                yield swarm
            finally:
                # stop the processes while the launcher's session (maybe the hub) lives;
                # the ground station first, then newest first
                if swarm.gcs is not None:  # the current one (start_gcs)
                    procs.stop(swarm.gcs)
                procs.close()


def missing_after_teardown(pids: Sequence[int]) -> list[int]:
    """The pids among ``pids`` still alive (for teardown checks)."""
    return [p for p in pids if pid_alive(p)]


# ------------------------------------------------------------- the formation as received


class StateRecorder:
    """Every :class:`agent.wire.VehicleState` received over Zenoh, per vehicle, in order
    (fed by :meth:`poll` from the launcher bus's latest-value slots, so each state is kept
    once, by its ``seq``)."""

    def __init__(self, bus: Any, vehicle_ids: Sequence[int]) -> None:
        self.bus = bus
        self.ids = tuple(vehicle_ids)
        self.states: dict[int, list[Any]] = {i: [] for i in self.ids}

    def poll(self) -> None:
        for i in self.ids:
            st = self.bus.inbox.latest(self.bus.keys.state(i))
            rows = self.states[i]
            if st is not None and (not rows or st.seq != rows[-1].seq):
                rows.append(st)

    def arrays(self, vehicle_id: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t (T,), position (T, 3), velocity (T, 3)) of one vehicle, by time."""
        rows = sorted(self.states[vehicle_id], key=lambda s: (s.time_s, s.seq))
        t = np.array([s.time_s for s in rows])
        p = np.array([s.position_enu_m for s in rows]).reshape(-1, 3)
        v = np.array([s.velocity_enu_m_s for s in rows]).reshape(-1, 3)
        return t, p, v


def schedule_level(levels_m: Sequence[float], from_m: Sequence[float],
                   progress_m: float) -> float:
    """The spacing the leader asks for at ``progress_m`` along its plan: level k + 1 from
    ``from_m[k]`` on (the ``wire.Formation`` schedule)."""
    k = int(np.searchsorted(np.asarray(from_m, dtype=float), progress_m, side="right"))
    return float(levels_m[k])


def live_flight_log(rec: StateRecorder, *, mode: str, leader_id: int,
                    follower_ids: Sequence[int], slots: np.ndarray,
                    target_at: Callable[[float, np.ndarray], float], t0: float, t1: float,
                    dt: float = 0.02) -> Any:
    """The received flight as a :class:`gcs.offline.FlightLog` on a grid ``t0..t1`` step
    ``dt`` (time 0 = ``t0``), so :func:`gcs.offline.converge_phases` and
    :func:`gcs.offline.metrics` measure it exactly as the offline flight.

    Each vehicle's states are interpolated linearly (position and velocity) at the grid
    times from their own ``time_s`` stamps; (v_g, gamma, chi) from the velocity; the
    spacing error of follower i is e_i = |r_i − r_0 − d R(leader) s_i| with d =
    ``target_at(t, r_0)`` (the spacing the leader asks for) as in the offline flight; the
    spacing changes are the grid times where that target changes. ``tracking_error`` is
    the spacing error (the smoothed reference is the agents' own), ``vc`` NaN."""
    from agent.roles import track_state
    from gcs.offline import FlightLog, leader_frame

    ids = [leader_id, *follower_ids]
    grid = np.arange(t0, t1, dt)
    x = np.zeros((grid.size, len(ids), 6))
    for k, vid in enumerate(ids):
        t, p, v = rec.arrays(vid)
        if t.size < 2 or t[0] > t0 or t[-1] < t1 - dt:
            raise LaunchError(f"vehicle {vid}: states do not cover {t0:.2f}..{t1:.2f} "
                              f"({t.size} states)")
        for c in range(3):
            x[:, k, c] = np.interp(grid, t, p[:, c])
        vel = np.stack([np.interp(grid, t, v[:, c]) for c in range(3)], axis=1)
        x[:, k, 3:] = np.array([track_state(row) for row in vel])
    err = np.zeros((grid.size, len(follower_ids)))
    d_target = np.zeros(grid.size)
    for j, tj in enumerate(grid):
        d_target[j] = target_at(float(tj), x[j, 0, :3])
        rot = leader_frame(x[j, 0])
        rel = x[j, 1:, :3] - x[j, 0, :3]
        err[j] = np.linalg.norm(rel - d_target[j] * (slots @ rot.T), axis=1)
    changes = [0.0] + [float(grid[j] - t0) for j in range(1, grid.size)
                       if d_target[j] != d_target[j - 1]]
    rel_all = x[:, 1:, :3] - x[:, :1, :3]
    return FlightLog(mode=mode, t=grid - t0, x=x, vc=np.full((grid.size, len(ids), 3), np.nan),
                     spacing_error=err, tracking_error=err.copy(),
                     spacing=np.linalg.norm(rel_all, axis=2), d_target=d_target,
                     d_ref=d_target.copy(), slots=np.asarray(slots, dtype=float),
                     saturation={"speed": 0, "gamma": 0, "course": 0},
                     spacing_changes=tuple(changes))


# ------------------------------------------------------------ a straight formation flight


GUIDED_MODES = ("GUIDED", "OFFBOARD")
"""The modes the agents fly in (ArduPilot GUIDED, PX4 OFFBOARD), as states name them."""


def leader_on_plan(st: Any, cruise: float, alt: float) -> bool:
    """The leader flies its (eastward, y = 0, altitude ``alt``) plan at cruise: within
    0.5 m/s of it, 3 degrees of the course, 1 m of the line and of the altitude."""
    return st is not None and abs(st.v_g_m_s - cruise) < 0.5 and \
        abs(math.degrees(math.remainder(st.chi_rad, 2 * math.pi))) < 3.0 and \
        abs(st.position_enu_m[1]) < 1.0 and abs(st.position_enu_m[2] - alt) < 1.0


@dataclass(eq=False)
class StraightFlight:
    """What :func:`fly_straight_formation` measured."""

    log: Any
    """The received flight (:class:`gcs.offline.FlightLog`, time 0 = the start)."""
    metrics: dict[str, Any]
    """:func:`gcs.offline.metrics` of it (threshold 1 m)."""
    events: list[Any]
    """Every event the agents published."""
    join_s: float
    """From the last agent flying its guided mode to the start, s."""
    t0_unix: float
    """The start (the leader's state stamp), Unix time s."""
    states: StateRecorder
    """Every state received, per vehicle (``setpoint_rate_hz`` included)."""
    config: MissionConfig


def fly_straight_formation(run_dir: Path, *, law_mode: str, personality: str, output: str,
                           airframe: str, levels_m: Sequence[float], phase_s: Sequence[float],
                           spacing: Mapping[str, float], n_followers: int = 4,
                           shape: str | None = None, zenoh: str = "peer", seed: int = 1,
                           start_speed_m_s: float | None = None, join_timeout_s: float = 40.0,
                           threshold_m: float = 1.0) -> StraightFlight:
    """Fly 1 + ``n_followers`` vehicles east along a straight line; from the start, the
    spacing asked for is ``levels_m[k]`` for ``phase_s[k]`` seconds each (R = 2 d per
    segment), measured from the states received over Zenoh (issue 9's 1 + 4 swarm test,
    ``swarm-gcs bench mission``'s scale runs).

    Plan 1 (the line, R = 2 levels_m[0]) brings the leader onto the line at cruise; the
    start is when every agent flies its guided mode (its state's ``mode``, health ``ok``)
    and the leader flies the line at cruise
    (:func:`leader_on_plan`): the foundation issue's start, the leader on its path at
    cruise with the followers off their slots. Then plan 2, the same line with segments
    placed so that the leader's own spacing schedule (:func:`gcs.mission_config.spacing_steps`,
    its look-ahead included) asks for level k + 1 ``phase_s[0] + … + phase_s[k]`` s after
    the start, is published; the leader switches to it without a jump."""
    from agent import wire
    from gcs.mission_config import spacing_steps
    from gcs.offline import metrics

    swarm = f"sw{os.getpid()}{law_mode[:3]}{time.time_ns() % 100000}"
    shape = shape or default_shape(n_followers)
    extra: dict[str, Any] = {"formation": {"shape": shape, "spacing": dict(spacing)}}
    zport = None
    if zenoh == "router":
        zport = free_port_block(1)
        extra["bus"] = {"mode": "client", "listen": [],
                        "connect": [f"tcp/127.0.0.1:{zport}"]}
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg_path = run_dir / "mission.json"
    cfg = write_mission(cfg_path, mission_dict(
        n_followers=n_followers, swarm=swarm, law_mode=law_mode, output=output, airframe=airframe,
        **extra))
    cruise = cfg.leader.airframe_params.cruise_m_s
    alt = 60.0
    rng = np.random.default_rng(seed)
    # the followers start near their slots (±5 m per axis, ±3 deg of course); copters
    # hover there (the lowest speed of the band: in LOITER they hold their point)
    init = sim_init(cfg, leader_enu_m=[0.0, 0.0, alt], chi_rad=0.0, d_fr_m=levels_m[0],
                    rng=rng, position_jitter_m=5.0, chi_jitter_rad=math.radians(3.0),
                    speed_m_s=start_speed_m_s,
                    speed_jitter_m_s=0.0 if start_speed_m_s is not None else 0.5)
    spec = SwarmSpec(config=cfg, config_path=cfg_path, init=init,
                     personality=personality, zenoh=zenoh,  # type: ignore[arg-type]
                     zenoh_port=zport, ready_timeout_s=60.0 + 2.0 * n_followers)
    events: list[Any] = []
    x0 = -2.0 * cruise
    far = 4.0 * cruise * (60.0 + sum(phase_s))
    with launch_swarm(spec, run_dir) as sw:
        bus = sw.bus
        bus.listen_mission(query_timeout_s=1.0)
        bus.publish_plan(wire.make_plan(plan_id=1, time_s=time.time(),
                                        path=[[x0, 0.0, alt], [far, 0.0, alt]],
                                        safety_radii=[2.0 * levels_m[0]], reason="join"))
        rec = StateRecorder(bus, [v.id for v in cfg.vehicles])
        engaged: dict[int, float] = {}
        join_end = time.monotonic() + join_timeout_s
        t0: float | None = None
        lead = None
        while t0 is None and time.monotonic() < join_end:
            rec.poll()
            events.extend(bus.inbox.take_events())
            # engaged: the agent's state says it flies the guided mode, healthy (states
            # stream continuously; an early event can be lost before routes are set up)
            for vid in rec.ids:
                st = bus.inbox.latest(bus.keys.state(vid))
                if st is not None and st.mode in GUIDED_MODES and st.health == "ok":
                    engaged.setdefault(vid, st.time_s)
            lead = bus.inbox.latest(bus.keys.state(0))
            if len(engaged) == len(cfg.vehicles) and leader_on_plan(lead, cruise, alt):
                t0 = lead.time_s
            sw.check_alive()
            time.sleep(0.005)
        if t0 is None or lead is None:
            raise LaunchError(f"no start within {join_timeout_s:g} s: engaged "
                              f"{sorted(engaged)}; leader {lead}; {sw.agents[0].log_tail()}")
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
        if form is None or form.spacing_plan_id != 2 or \
                not np.allclose(form.spacing_from_m, asks, atol=0.5):
            raise LaunchError(f"the leader's formation is not plan 2's as placed: {form}, "
                              f"wanted changes at {asks}")

    def target(t: float, r0: np.ndarray) -> float:
        return schedule_level(form.spacing_levels_m, form.spacing_from_m,
                                  float(r0[0] - x0))

    t1 = min(float(rec.arrays(i)[0][-1]) for i in rec.ids) - 0.05
    log = live_flight_log(rec, mode=law_mode, leader_id=0,
                          follower_ids=[v.id for v in cfg.followers],
                          slots=np.array(cfg.slots), target_at=target, t0=t0, t1=t1)
    np.savez(run_dir / "flight.npz", t=log.t, x=log.x, err=log.spacing_error,
             d=log.d_target)  # for a look at a failure
    return StraightFlight(log=log, metrics=metrics(log, threshold_m), events=events,
                          join_s=join_s, t0_unix=t0, states=rec, config=cfg)
