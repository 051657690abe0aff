"""Benchmark of the control step: law (13) + conversion (21), per follower count.

Times are medians of many repetitions, measured side by side in one process; this is a
benchmark, not a test (machines here are shared and noisy).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agent import estimator
from agent.formation import REF_DIM, make_reference, shape_offsets
from agent.law import LawGains, local_law, paper_law
from agent.topology import Topology
from agent.track import SingularityGuard, track_command
from sim_vehicle.dynamics import Fleet, velocity

DEFAULT_SIZES = (5, 50, 500)


def median_seconds(fn: Callable[[], object], *, repeats: int, warmup: int = 5) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls (after ``warmup`` calls)."""
    for _ in range(warmup):
        fn()
    samples = np.empty(repeats)
    for k in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples[k] = time.perf_counter() - t0
    return float(np.median(samples))


@dataclass(frozen=True)
class Swarm:
    """A random swarm of N followers around a leader, for benchmarks."""

    topology: Topology
    slots: np.ndarray
    x: np.ndarray
    """(N, 6) follower states."""
    rho: np.ndarray
    """(REF_DIM,) leader reference."""
    fleet: Fleet

    @classmethod
    def random(cls, n: int, rng: np.random.Generator) -> Swarm:
        topo = Topology.chain(n, extra_edges=n, rng=rng)
        slots = shape_offsets("wedge", n) if n != 4 else shape_offsets("diamond", 4)
        x = np.zeros((n, 6))
        x[:, :3] = 60.0 * slots + rng.normal(0.0, 5.0, size=(n, 3))
        x[:, 3] = rng.uniform(80.0, 120.0, n)
        x[:, 4] = rng.uniform(-0.05, 0.05, n)
        x[:, 5] = rng.uniform(-0.3, 0.3, n)
        rho = make_reference(
            np.zeros(3),
            np.array([100.0, 0.0, 0.0]),
            np.array([0.0, 5.0, 0.0]),
            np.array([0.0, 0.0, 0.1]),
            (60.0, 1.0, 0.0),
        )
        return cls(topo, slots, x, rho, Fleet.uniform(n))


def control_rows(
    sizes: Sequence[int] = DEFAULT_SIZES, *, seed: int = 0, repeats: int = 300
) -> list[dict[str, float | int | str]]:
    """Median cost of one control step for all followers, per mode and size."""
    rng = np.random.default_rng(seed)
    gains, guard = LawGains(), SingularityGuard()
    egains = estimator.EstimatorGains()
    rows: list[dict[str, float | int | str]] = []
    for n in sizes:
        sw = Swarm.random(n, rng)
        r, v = sw.x[:, :3], velocity(sw.x)
        est = np.tile(sw.rho, (n, 1)) + rng.normal(0.0, 0.1, size=(n, REF_DIM))

        def paper_step(sw: Swarm = sw, r: np.ndarray = r, v: np.ndarray = v) -> object:
            out = paper_law(r, v, sw.rho, sw.slots, sw.topology, gains)
            return track_command(sw.x[:, 3:], out.u, sw.fleet, guard)

        def distributed_step(
            sw: Swarm = sw, r: np.ndarray = r, v: np.ndarray = v, est: np.ndarray = est
        ) -> object:
            e = estimator.correct(est, est, sw.topology.A, sw.topology.K, sw.rho, egains, 0.02)
            out = local_law(r, v, e, sw.slots, gains)
            estimator.predict(e, 0.02)
            return track_command(sw.x[:, 3:], out.u, sw.fleet, guard)

        for mode, fn in (("paper", paper_step), ("distributed", distributed_step)):
            t = median_seconds(fn, repeats=repeats)
            rows.append(
                {
                    "what": f"law+conversion ({mode})",
                    "followers": n,
                    "median_us_per_step": t * 1e6,
                    "median_us_per_follower_step": t * 1e6 / n,
                }
            )
    return rows


def print_rows(rows: Sequence[dict[str, float | int | str]]) -> None:
    """Print benchmark rows as a table."""
    print(f"{'what':<34} {'N':>6} {'median us/step':>15} {'us/vehicle-step':>16}")
    for row in rows:
        per = row.get("median_us_per_follower_step", row.get("median_us_per_vehicle_step", 0.0))
        print(
            f"{row['what']:<34} {row['followers']:>6} "
            f"{float(row['median_us_per_step']):>15.1f} {float(per):>16.2f}"
        )


def emit(rows: Sequence[dict[str, float | int | str]], json_path: str | None) -> None:
    """Print the table and, when asked, write ``{"control": rows}`` as JSON."""
    print_rows(rows)
    if json_path:
        Path(json_path).write_text(json.dumps({"control": list(rows)}, indent=2))
        print(f"wrote {json_path}")


# ---------------------------------------------------------------------------- agent bench
#
# ``swarm-agent bench``'s agent figures (issue 9 item 10): a real ``swarm-agent run``
# process, a follower with the ``velocity`` output, between a Zenoh peer that publishes the
# leader's rho and a scripted PX4 multicopter on loopback UDP (HEARTBEAT in OFFBOARD,
# GLOBAL_POSITION_INT at 50 Hz on the follower's slot). Both ends live in this process on
# one monotonic clock, so the latency is measured, not inferred:
#
#   latency_k = (arrival of the first SET_POSITION_TARGET_LOCAL_NED computed from rho
#                sample k) - (the moment sample k was handed to Zenoh)
#
# The follower steps and sends on a sample's arrival (agent.runtime: the fixed 20 Hz is a
# floor), so this is the pipeline: Zenoh delivery + the agent's step + the MAVLink send.
# Which setpoint used which sample is read from the setpoint itself: the samples carry the
# leader acceleration a_z = +A, -A, +A, ... and law (13)'s u (the setpoint's acceleration
# feed-forward, af_z = -u_z in NED) follows a_L one to one while the follower sits on its
# slot (the error terms are centimetres), so the sign of af_z names the sample.

AGENT_RHO_HZ = 10.0
"""Rate of the bench's rho samples (each one a latency sample), Hz."""
AGENT_ACCEL_M_S2 = 3.0
"""|a_z| of the alternating samples, m/s^2 (far above the law's error terms here)."""
BENCH_HOME = (47.397742, 8.545594, 488.0)


def bench_mission(swarm: str, law_mode: str = "paper") -> dict[str, object]:
    """The bench's mission: a leader (not run: the bench is its rho) and four followers in
    a diamond, the ``copter`` airframe with the ``velocity`` output, default rates."""
    return {
        "schema": "swarmlink.mission/1", "swarm": swarm, "law_mode": law_mode,
        "home": {"lat_deg": BENCH_HOME[0], "lon_deg": BENCH_HOME[1], "alt_m": BENCH_HOME[2]},
        "vehicles": [{"id": i, "role": "leader" if i == 0 else "follower", "sysid": i + 1,
                      "output": "velocity", "airframe": "copter"} for i in range(5)],
        "topology": {"A": [[0, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]],
                     "K": [1, 1, 1, 1]},
        "formation": {"shape": "diamond", "spacing": {"d_min_m": 10.0, "d_max_m": 30.0,
                                                      "rate_max_m_s": 1.0,
                                                      "accel_max_m_s2": 0.5}},
    }


def follower_step_us(*, repeats: int = 2000, seed: int = 0) -> dict[str, float]:
    """Median cost of one follower's own control step as the runtime runs it
    (:meth:`agent.roles.FollowerCore.step`: estimator row + law (13) + conversion (21)),
    follower 1 of the bench mission (it hears the leader and follower 0), per law mode."""
    from agent.config import parse_config
    from agent.roles import FollowerCore, Heard, OwnState

    rng = np.random.default_rng(seed)
    out: dict[str, float] = {}
    for mode in ("paper", "distributed"):
        cfg = parse_config(bench_mission("bench", mode))
        af = cfg.vehicle(2).airframe_params.to_params()
        core = FollowerCore(
            index=1, topology=cfg.topology, slots=np.array(cfg.slots), law_mode=cfg.law_mode,
            gains=cfg.gains.law(), estimator_gains=cfg.gains.estimator(), airframe=af,
            dt_control_s=1.0 / cfg.rates.control_hz, leader_timeout_s=cfg.timeouts.leader_s,
            neighbour_timeout_s=cfg.timeouts.neighbour_s)
        v = np.array([6.0, 1.0, 0.0])
        rho = make_reference(np.zeros(3), v, np.zeros(3), np.zeros(3), (20.0, 0.0, 0.0))
        t = [100.0]

        def step(core: FollowerCore = core, rho: np.ndarray = rho, v: np.ndarray = v,
                 t: list[float] = t) -> object:
            t[0] += 0.02
            lead = Heard(rho, t[0] - 0.01, 1)
            nb = {0: Heard(rho + rng.normal(0.0, 0.01, REF_DIM), t[0] - 0.01, 1)}
            own = OwnState(t=t[0], position_m=np.array([-20.0, -20.0, 50.0]),
                           velocity_m_s=v + rng.normal(0.0, 0.1, 3))
            return core.step(own, lead, nb)

        out[mode] = median_seconds(step, repeats=repeats, warmup=20) * 1e6
    return out


def _proc_cpu_s(pid: int) -> float:
    """utime + stime of a process (Linux /proc), s."""
    import os

    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _proc_rss_mb(pid: int) -> float:
    """Peak resident set (VmHWM) of a process, MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmHWM for process {pid}")


def _free_port(kind: int) -> int:
    import socket

    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


BUS_MODES = ("peer", "router", "tls")
"""How the bench's leader and the agent meet on Zenoh: ``peer`` (the agent connects to
the bench's peer directly), ``router`` (both clients of a plain TCP ``swarm-gcs router``
process) or ``tls`` (both clients of a router with TLS, mutual TLS and the mission's
access control, with throwaway keys from ``swarm-gcs keys``: the bench publishes with the
leader's certificate, the agent runs with ``--zenoh-config`` and vehicle 1's)."""


def _start_router(args: list[str], log: Path, *, timeout_s: float = 30.0) -> Any:
    """A ``swarm-gcs router`` process, once it prints that it listens (the ground
    station's command: the ``router`` / ``tls`` bench modes need the ``gcs`` extra)."""
    import selectors
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "gcs", "router", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    first = b""
    while b"\n" not in first and time.monotonic() < deadline and proc.poll() is None:
        if sel.select(0.1):
            chunk = proc.stdout.read1(4096)  # type: ignore[attr-defined]
            if not chunk:
                break
            first += chunk
    sel.close()
    log.write_bytes(first)
    if b"listening on" not in first:
        _stop(proc)
        raise RuntimeError(f"the Zenoh router did not start: {first.decode(errors='replace')}")
    return proc


def _stop(proc: Any) -> None:
    import os
    import signal
    import subprocess

    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)


def agent_latency(seconds: float = 10.0, *, log_path: Path | None = None,
                  warmup_s: float = 3.0, seed: int = 0, bus_mode: str = "peer"
                  ) -> dict[str, object]:
    """Run one ``swarm-agent run`` follower (module comment above) and measure it, over
    the Zenoh path ``bus_mode`` (:data:`BUS_MODES`)."""
    import contextlib
    import math
    import os
    import selectors
    import signal
    import socket
    import subprocess
    import sys
    import tempfile

    import pymap3d
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from agent import wire
    from agent.bus import BusConfig, SwarmBus

    swarm = f"bench{os.getpid()}"
    rng = np.random.default_rng(seed)
    mission = bench_mission(swarm)
    slot_unit = np.array(shape_offsets("diamond", 4)[0])
    d = 20.0
    v_lead = np.array([4.0, 0.0, 0.0])
    r0 = np.array([0.0, 0.0, 50.0])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    mport = sock.getsockname()[1]
    zport = _free_port(socket.SOCK_STREAM)
    ep = f"tcp/127.0.0.1:{zport}"
    enc = mav.MAVLink(None, srcSystem=2, srcComponent=1)
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    if bus_mode not in BUS_MODES:
        raise ValueError(f"bus mode {bus_mode!r}: one of {', '.join(BUS_MODES)}")
    with contextlib.ExitStack() as stack:
        tmp = stack.enter_context(tempfile.TemporaryDirectory())
        cfg_path = Path(tmp) / "mission.json"
        if bus_mode == "router":
            mission["bus"] = {"mode": "client", "connect": [ep]}
        cfg_path.write_text(json.dumps(mission))
        zenoh_args = ["--zenoh-connect", ep]
        if bus_mode == "peer":
            bus_config = BusConfig(listen=(ep,))
        elif bus_mode == "router":
            router = _start_router(["--listen", ep], Path(tmp) / "router.log")
            stack.callback(_stop, router)
            bus_config = BusConfig(mode="client", connect=(ep,))
        else:
            ep = f"tls/127.0.0.1:{zport}"
            keys = Path(tmp) / "keys"
            made = subprocess.run([sys.executable, "-m", "gcs", "keys", "--config",
                                   str(cfg_path), "--out", str(keys), "--router-listen", ep,
                                   "--days", "1"], capture_output=True, text=True)
            if made.returncode != 0:
                raise RuntimeError(f"swarm-gcs keys failed: {made.stderr[-2000:]}")
            router = _start_router(["--zenoh-config", str(keys / "router.json5")],
                                   Path(tmp) / "router.log")
            stack.callback(_stop, router)
            bus_config = BusConfig.with_file(keys / "vehicle-0.json5")  # the leader's
            zenoh_args = ["--zenoh-config", str(keys / "vehicle-1.json5")]
        bus = stack.enter_context(SwarmBus.open(bus_config, swarm))
        log = log_path or Path(tmp) / "agent.log"
        with log.open("wb") as out:
            proc = subprocess.Popen(
                [sys.executable, "-m", "agent", "run", "--id", "1", "--mavlink",
                 f"udpout:127.0.0.1:{mport}", "--config", str(cfg_path), *zenoh_args],
                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        sel = selectors.DefaultSelector()
        sel.register(sock, selectors.EVENT_READ)
        try:
            peer = None
            t_start = time.monotonic()
            t_unix0 = time.time()
            next_pos = next_hb = next_rho = t_start
            seq = 0
            samples: list[tuple[float, int]] = []  # (sent, sign)
            arrivals: list[tuple[float, float]] = []  # (arrived, af_z up)
            measure_from: float | None = None
            end: float | None = None
            cpu0 = 0.0
            while True:
                now = time.monotonic()
                if proc.poll() is not None:
                    raise RuntimeError(f"the agent exited with {proc.returncode}: "
                                       f"{log.read_text()[-2000:]}")
                if now - t_start > 60.0 and measure_from is None:
                    raise RuntimeError("the agent streamed no setpoints within 60 s: "
                                       f"{log.read_text()[-2000:]}")
                if end is not None and now >= end:
                    break
                t_rel = time.time() - t_unix0
                lead = r0 + v_lead * t_rel
                if peer is not None and now >= next_hb:
                    sock.sendto(enc.heartbeat_encode(
                        mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4,
                        mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED,
                        6 << 16, mav.MAV_STATE_ACTIVE).pack(enc), peer)
                    next_hb += 1.0
                if peer is not None and now >= next_pos:
                    r = lead + d * slot_unit
                    lat, lon, alt = pymap3d.enu2geodetic(r[0], r[1], r[2], *BENCH_HOME)
                    sock.sendto(enc.global_position_int_encode(
                        int((time.time() - t_unix0) * 1000) & 0xFFFFFFFF,
                        int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                        int(round(r[2] * 1000)), int(round(v_lead[1] * 100)),
                        int(round(v_lead[0] * 100)), int(round(-v_lead[2] * 100)),
                        int(round(math.degrees(math.atan2(v_lead[0], v_lead[1])) * 100)) % 36000
                        ).pack(enc), peer)
                    next_pos += 0.02
                if now >= next_rho:
                    sign = 1 if seq % 2 == 0 else -1
                    a_l = np.array([0.0, 0.0, sign * AGENT_ACCEL_M_S2])
                    rho = make_reference(lead, v_lead, a_l, np.zeros(3), (d, 0.0, 0.0))
                    msg = wire.LeaderReference.from_array(
                        rho, vehicle_id=0, source="leader", time_s=time.time(), seq=seq,
                        plan_id=1)
                    sent = time.monotonic()
                    bus.publish_rho(msg)
                    if measure_from is not None and sent >= measure_from:
                        samples.append((sent, sign))
                    seq += 1
                    # a random phase against the agent's loop (a periodic stream would
                    # measure one fixed phase offset): 1 / AGENT_RHO_HZ +- 50 %
                    next_rho += rng.uniform(0.5, 1.5) / AGENT_RHO_HZ
                timeout = max(0.0, min(next_pos, next_hb, next_rho) - time.monotonic())
                for _key, _ev in sel.select(timeout if peer is not None else min(timeout, 0.05)):
                    while True:
                        try:
                            data, addr = sock.recvfrom(65536)
                        except BlockingIOError:
                            break
                        got = time.monotonic()
                        peer = addr
                        for m in parser.parse_buffer(data) or []:
                            if m.get_type() != "SET_POSITION_TARGET_LOCAL_NED":
                                continue
                            if measure_from is None:
                                measure_from = got + warmup_s
                                end = measure_from + seconds
                            if got >= measure_from:
                                if not arrivals:
                                    cpu0 = _proc_cpu_s(proc.pid)
                                arrivals.append((got, -float(m.afz)))
            cpu1 = _proc_cpu_s(proc.pid)
            rss = _proc_rss_mb(proc.pid)
            log_text = log.read_text() if log.exists() else ""
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait(timeout=5)
            sel.close()
            sock.close()
    if len(arrivals) < 3:
        raise RuntimeError(f"only {len(arrivals)} setpoints measured: {log_text[-2000:]}")
    times = np.array([a[0] for a in arrivals])
    signs = np.sign([a[1] for a in arrivals])
    lat = []
    for k, (sent, sign) in enumerate(samples[:-2]):
        # a setpoint of sample k's sign before sample k + 2 (the next of the same sign) was
        # sent can only come from sample k; none there: k was superseded before any
        # setpoint used it (counted as unmatched)
        idx = np.flatnonzero((times > sent) & (times < samples[k + 2][0]) & (signs == sign))
        if idx.size:
            lat.append(times[idx[0]] - sent)
    if not lat:
        raise RuntimeError("no setpoint could be matched to a rho sample")
    lat_ms = np.array(lat) * 1e3
    gaps = np.diff(times)
    span = times[-1] - times[0]
    per_s = [np.count_nonzero((times >= t0) & (times < t0 + 1.0))
             for t0 in np.arange(times[0], times[-1] - 1.0 + 1e-9, 1.0)] or [len(times) / span]
    return {
        "latency_ms": {"median": float(np.median(lat_ms)),
                       "p99": float(np.percentile(lat_ms, 99)),
                       "min": float(lat_ms.min()), "samples": int(lat_ms.size),
                       "unmatched": int(max(len(samples) - 2, 0) - lat_ms.size)},
        "setpoint_rate_hz": {"min": float(min(per_s)),
                             "mean": float((len(times) - 1) / span)},
        # the stream mixes setpoints on arrival and the 20 Hz floor (agent.runtime): the
        # gaps' spread, the longest (the floor: 1 / setpoint_hz + less than a control
        # period) and the shortest (a floor setpoint just before a sample's)
        "setpoint_jitter_ms": {"std": float(np.std(gaps) * 1e3),
                               "p99_gap": float(np.percentile(gaps, 99) * 1e3),
                               "max_gap": float(gaps.max() * 1e3),
                               "min_gap": float(gaps.min() * 1e3)},
        "rss_mb": rss,
        "cpu_percent": float(100.0 * (cpu1 - cpu0) / span),
        "seconds": float(span),
        "bus": bus_mode,
    }


def bus_round_trips(modes: Sequence[str], *, n: int = 1000, seed: int = 0,
                    timeout_s: float = 1.0) -> dict[str, dict[str, float]]:
    """Round trip of one rho over each Zenoh path in ``modes`` (:data:`BUS_MODES`), us:
    the sender (the ground station's credentials under ``tls``) puts an encoded rho on the
    leader's key, an echo session (vehicle 1's) puts it back on its own rho key from its
    callback, the sender's callback notes the arrival. The paths are set up side by side
    and the trips interleaved (a random mode order per round), so the machine's load falls
    on every mode alike; the first 50 rounds are warm-up. Lost trips (no echo within
    ``timeout_s``) are counted, not timed."""
    import contextlib
    import os
    import socket
    import subprocess
    import sys
    import tempfile
    import threading

    import zenoh

    from agent import wire
    from agent.bus import BusConfig, Keys, open_session

    if not modes or any(m not in BUS_MODES for m in modes):
        raise ValueError(f"bus modes {list(modes)}: from {', '.join(BUS_MODES)}")
    modes = list(dict.fromkeys(modes))
    swarm = f"rtt{os.getpid()}"
    keys = Keys(swarm)
    rng = np.random.default_rng(seed)
    payload = wire.encode(wire.LeaderReference.from_array(
        np.zeros(REF_DIM) + 1.0, vehicle_id=0, source="leader", time_s=time.time(), seq=1,
        plan_id=1))
    qos = dict(congestion_control=zenoh.CongestionControl.DROP,
               reliability=zenoh.Reliability.BEST_EFFORT, express=True)
    with contextlib.ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory()))
        cfg_path = tmp / "mission.json"
        cfg_path.write_text(json.dumps(bench_mission(swarm)))
        trips: dict[str, tuple[Any, threading.Event]] = {}
        for mode in modes:
            ep = f"tcp/127.0.0.1:{_free_port(socket.SOCK_STREAM)}"
            if mode == "peer":
                a_cfg, b_cfg = BusConfig(listen=(ep,)), BusConfig(connect=(ep,))
            elif mode == "router":
                stack.callback(_stop, _start_router(["--listen", ep], tmp / "router.log"))
                a_cfg = b_cfg = BusConfig(mode="client", connect=(ep,))
            else:
                ep = ep.replace("tcp/", "tls/")
                out = tmp / "keys"
                made = subprocess.run([sys.executable, "-m", "gcs", "keys", "--config",
                                       str(cfg_path), "--out", str(out), "--router-listen",
                                       ep, "--days", "1"], capture_output=True, text=True)
                if made.returncode != 0:
                    raise RuntimeError(f"swarm-gcs keys failed: {made.stderr[-2000:]}")
                stack.callback(_stop, _start_router(
                    ["--zenoh-config", str(out / "router.json5")], tmp / "tls-router.log"))
                a_cfg = BusConfig.with_file(out / "gcs.json5")
                b_cfg = BusConfig.with_file(out / "vehicle-1.json5")
            a = open_session(a_cfg)
            stack.callback(a.close)
            b = open_session(b_cfg)
            stack.callback(b.close)
            echo = b.declare_publisher(keys.rho(1), **qos)
            b.declare_subscriber(keys.rho(0), lambda s, echo=echo: echo.put(s.payload))
            back = threading.Event()
            a.declare_subscriber(keys.rho(1), lambda s, back=back: back.set())
            trips[mode] = (a.declare_publisher(keys.rho(0), **qos), back)
        # routes: until every path echoes
        deadline = time.monotonic() + 30.0
        for mode, (pub, back) in trips.items():
            while True:
                back.clear()
                pub.put(payload)
                if back.wait(0.1):
                    break
                if time.monotonic() > deadline:
                    raise RuntimeError(f"bus path {mode}: no echo within 30 s")
        rtt: dict[str, list[float]] = {m: [] for m in modes}
        lost = dict.fromkeys(modes, 0)
        for r in range(n + 50):
            for mode in rng.permutation(modes):
                pub, back = trips[str(mode)]
                back.clear()
                t0 = time.perf_counter()
                pub.put(payload)
                ok = back.wait(timeout_s)
                dt = time.perf_counter() - t0
                if r >= 50:
                    if ok:
                        rtt[str(mode)].append(dt * 1e6)
                    else:
                        lost[str(mode)] += 1
    out_: dict[str, dict[str, float]] = {}
    for mode, v in rtt.items():
        a_ = np.array(v) if v else np.array([math.nan])
        out_[mode] = {"median": float(np.median(a_)), "p90": float(np.percentile(a_, 90)),
                      "p99": float(np.percentile(a_, 99)), "min": float(a_.min()),
                      "trips": len(v), "lost": lost[mode]}
    return out_


def agent_figures(seconds: float = 10.0, *, repeats: int = 2000,
                  log_path: Path | None = None,
                  bus_modes: Sequence[str] = ("peer",), rtt_trips: int = 1000
                  ) -> dict[str, object]:
    """``swarm-agent bench``'s figures: the measured agent process (:func:`agent_latency`)
    and one follower's own control step (:func:`follower_step_us`).

    With several ``bus_modes`` the agent is measured once per mode, in turn; the top-level
    figures are the first mode's and ``by_bus`` has each mode's latency, setpoint rate and
    CPU side by side, and ``bus_rtt_us`` the interleaved bus round trips of
    :func:`bus_round_trips` (``rtt_trips`` per mode)."""
    if not bus_modes:
        raise ValueError("at least one bus mode")
    runs = {mode: agent_latency(seconds, log_path=log_path, bus_mode=mode)
            for mode in dict.fromkeys(bus_modes)}
    figures = dict(runs[bus_modes[0]])
    if len(runs) > 1:
        figures["by_bus"] = {mode: {k: run[k] for k in ("latency_ms", "setpoint_rate_hz",
                                                       "cpu_percent", "rss_mb")}
                             for mode, run in runs.items()}
        figures["bus_rtt_us"] = bus_round_trips(list(runs), n=rtt_trips)
    steps = follower_step_us(repeats=repeats)
    figures["step_us"] = {"median": steps["distributed"], "median_paper": steps["paper"],
                          "median_distributed": steps["distributed"]}
    figures["targets"] = {"latency_ms_median": 2.0, "latency_ms_p99": 10.0, "rss_mb": 100.0}
    return figures


def print_agent(fig: dict[str, object]) -> None:
    """Print the agent figures, each against its target where it has one."""
    lat = fig["latency_ms"]
    rate = fig["setpoint_rate_hz"]
    jit = fig["setpoint_jitter_ms"]
    step = fig["step_us"]
    assert isinstance(lat, dict) and isinstance(rate, dict) and isinstance(jit, dict)
    assert isinstance(step, dict)
    print(f"latency rho -> setpoint   median {lat['median']:.2f} ms (target <= 2), "
          f"p99 {lat['p99']:.2f} ms (target <= 10), min {lat['min']:.2f} ms, "
          f"{lat['samples']} samples")
    print(f"setpoint rate             min {rate['min']:.1f} Hz, mean {rate['mean']:.2f} Hz; "
          f"gaps std {jit['std']:.2f} ms, p99 {jit['p99_gap']:.1f} ms, max "
          f"{jit['max_gap']:.1f} ms, min {jit['min_gap']:.1f} ms")
    print(f"agent process             RSS {fig['rss_mb']:.1f} MB (target <= 100), "
          f"CPU {fig['cpu_percent']:.1f} %")
    print(f"one follower's step       median {step['median']:.1f} us (distributed), "
          f"{step['median_paper']:.1f} us (paper)")
    by_bus = fig.get("by_bus")
    if isinstance(by_bus, dict):
        print("bus path   latency median / p99 / min ms   setpoints min / mean Hz   CPU %")
        for mode, f in by_bus.items():
            lat, rate = f["latency_ms"], f["setpoint_rate_hz"]
            print(f"{mode:8s}   {lat['median']:6.2f} / {lat['p99']:6.2f} / {lat['min']:5.2f}"
                  f"         {rate['min']:5.1f} / {rate['mean']:6.2f}         "
                  f"{f['cpu_percent']:5.1f}")
    rtt = fig.get("bus_rtt_us")
    if isinstance(rtt, dict):
        print("bus round trip (interleaved)   median / p90 / p99 / min us   trips, lost")
        for mode, f in rtt.items():
            print(f"{mode:8s}   {f['median']:8.0f} / {f['p90']:6.0f} / {f['p99']:6.0f} / "
                  f"{f['min']:5.0f}        {f['trips']}, {f['lost']}")


def emit_all(rows: Sequence[dict[str, float | int | str]], fig: dict[str, object] | None,
             json_path: str | None) -> None:
    """Print the control table and the agent figures; write both as one JSON object."""
    print_rows(rows)
    if fig is not None:
        print_agent(fig)
    if json_path:
        doc: dict[str, object] = {"control": list(rows)}
        if fig is not None:
            doc.update(fig)
        Path(json_path).write_text(json.dumps(doc, indent=2))
        print(f"wrote {json_path}")
