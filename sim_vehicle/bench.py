"""``swarm-sim bench``: how many vehicles one process simulates in real time.

Setting: PX4 personality (it streams unasked), 100 Hz dynamics, the default streams of
the link (``--link onboard``, default: PX4's onboard link of SITL port 14540 + i, ATTITUDE
100 Hz, GLOBAL_POSITION_INT 50 Hz, ATTITUDE_QUATERNION 50 Hz, LOCAL_POSITION_NED and
ODOMETRY 30 Hz, ...; ``--link gcs``: the normal-link rates, ATTITUDE 15 Hz,
GLOBAL_POSITION_INT 5 Hz, ...), every vehicle on its own udpout endpoint to a loopback
socket that is never read (the kernel drops what overflows, as for a slow client).

1. Free run (``speedup = inf``) for each fleet size: CPU seconds per simulated second
   give the real-time factor and the CPU share per vehicle at real time; the real-time
   capacity of one core is N / (CPU s per simulated s).
2. A real-time run (``speedup = 1``) of the largest size that fits, checking that the
   clock never falls behind and measuring its CPU share.

RSS is the resident set of the process after building the fleet.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import socket
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from sim_vehicle.endpoint import EndpointUrl
from sim_vehicle.scenario import VehicleInit
from sim_vehicle.server import Server, ServerConfig


@dataclass(frozen=True)
class BenchResult:
    """One benchmark run."""

    vehicles: int
    sim_s: float
    """Simulated seconds."""
    wall_s: float
    cpu_s: float
    rss_mb: float
    overruns: int
    messages: int
    """MAVLink frames sent."""

    @property
    def realtime_factor(self) -> float:
        return self.sim_s / self.wall_s

    @property
    def cpu_per_sim_s(self) -> float:
        return self.cpu_s / self.sim_s

    @property
    def cpu_share_per_vehicle(self) -> float:
        """Fraction of one core per vehicle at real time."""
        return self.cpu_per_sim_s / self.vehicles

    def as_dict(self) -> dict[str, float | int]:
        """The measured fields and the derived figures, for JSON."""
        return {
            **asdict(self),
            "realtime_factor": self.realtime_factor,
            "cpu_per_sim_s": self.cpu_per_sim_s,
            "cpu_share_per_vehicle": self.cpu_share_per_vehicle,
        }


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * 4096 / 1e6


def _free_port_block(n: int) -> tuple[int, list[socket.socket]]:
    """Bind n consecutive loopback UDP ports (the never-read clients)."""
    for base in range(40000, 60000 - n, n + 7):
        socks: list[socket.socket] = []
        try:
            for i in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + i))
            return base, socks
        except OSError:
            for s in socks:
                s.close()
    raise RuntimeError("no free block of UDP ports")


def _fleet(n: int) -> list[VehicleInit]:
    side = max(1, math.ceil(math.sqrt(n)))
    return [VehicleInit(position_enu_m=(400.0 * (i % side), 400.0 * (i // side), 150.0),
                        speed_m_s=100.0, chi_rad=0.1 * i) for i in range(n)]


def run_once(n: int, sim_s: float, speedup: float, link: str = "onboard") -> BenchResult:
    base, sinks = _free_port_block(n)
    try:
        config = ServerConfig(url=EndpointUrl("udpout", "127.0.0.1", base), personality="px4",
                              speedup=speedup, rate_hz=100.0, link=link)
        server = Server(config, _fleet(n))
        try:
            gc.collect()
            rss = _rss_mb()
            c0, w0 = time.process_time(), time.perf_counter()
            server.run(lambda: False, until_s=sim_s)
            cpu, wall = time.process_time() - c0, time.perf_counter() - w0
            sent = sum(ep.sent for ep in server.endpoints)
            return BenchResult(n, server.time_s, wall, cpu, rss, server.overruns, sent)
        finally:
            server.close()
    finally:
        for s in sinks:
            s.close()


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="swarm-sim bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicles", default="1,10,50,100,200",
                   help="comma-separated fleet sizes of the free runs")
    p.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per run")
    p.add_argument("--realtime", type=int, default=100,
                   help="fleet size of the real-time check (0: skip)")
    p.add_argument("--link", choices=("onboard", "gcs"), default="onboard",
                   help="default stream rates: PX4's onboard link (default) or a GCS link")
    p.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = p.parse_args(argv)
    sizes = [int(v) for v in args.vehicles.split(",") if v]
    print(f"free run, 100 Hz dynamics, the default streams of a PX4 {args.link} link")
    print(f"{'N':>5} {'sim s':>6} {'wall s':>7} {'RTF':>7} {'CPU s/sim s':>11} "
          f"{'% core/veh':>10} {'msg/s':>8} {'RSS MB':>7}")
    capacity = 0.0
    free_runs: list[dict[str, float | int]] = []
    for n in sizes:
        r = run_once(n, args.seconds, math.inf, args.link)
        free_runs.append(r.as_dict())
        capacity = n / r.cpu_per_sim_s
        print(f"{n:>5} {r.sim_s:>6.1f} {r.wall_s:>7.2f} {r.realtime_factor:>7.2f} "
              f"{r.cpu_per_sim_s:>11.3f} {100 * r.cpu_share_per_vehicle:>10.3f} "
              f"{r.messages / r.sim_s:>8.0f} {r.rss_mb:>7.1f}", flush=True)
    print(f"real-time capacity of one core (from N={sizes[-1]}): {capacity:.0f} vehicles")
    if args.realtime > 0:
        r = run_once(args.realtime, args.seconds, 1.0, args.link)
        print(f"real-time run: N={r.vehicles} for {r.sim_s:.1f} s simulated in "
              f"{r.wall_s:.2f} s wall, CPU {100 * r.cpu_s / r.wall_s:.1f} % of one core "
              f"({100 * r.cpu_s / r.wall_s / r.vehicles:.3f} % per vehicle), "
              f"clock re-anchored {r.overruns} times, RSS {r.rss_mb:.1f} MB")
        realtime: dict[str, float | int] | None = {
            **r.as_dict(), "cpu_share_of_core": r.cpu_s / r.wall_s}
    else:
        realtime = None
    report = {"link": args.link, "free_runs": free_runs, "realtime_capacity_one_core": capacity,
              "realtime_run": realtime}
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))
        print(f"wrote {args.json}")
    return 0
