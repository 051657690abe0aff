"""``swarm-sim``: N track-layer vehicles (eq. 1-3) that speak MAVLink like autopilots.

    swarm-sim --vehicles N --mavlink URL
              [--personality {px4,ardupilot-plane,ardupilot-copter,px4-copter}]
              [--airframe PRESET]
              [--firmware VERSION] [--link {onboard,gcs}] [--init FILE|paper]
              [--home LAT,LON,ALT] [--speedup X] [--seed S] [--rate-hz R]
    swarm-sim bench [--vehicles 1,10,50,100,200] [--seconds S] [--realtime N] [--json FILE]

URL is ``udpout:HOST:PORT``, ``udpin:HOST:PORT`` or ``tcpin:HOST:PORT``; vehicle i uses
PORT + i and system id i + 1. SIGINT / SIGTERM stop it cleanly (exit code 0).
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
from collections.abc import Sequence
from types import FrameType

from sim_vehicle.dynamics import AIRFRAME_PRESETS
from sim_vehicle.endpoint import EndpointError, EndpointUrl
from sim_vehicle.link import Home
from sim_vehicle.personality import PERSONALITIES, SimError, personality
from sim_vehicle.scenario import resolve_init
from sim_vehicle.server import DEFAULT_HOME, Server, ServerConfig


def _home(text: str) -> Home:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError("expected LAT,LON,ALT (degrees, degrees, m AMSL)") \
            from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
        raise argparse.ArgumentTypeError(f"home out of range: {text}")
    return Home(lat_deg=lat, lon_deg=lon, alt_m=alt)


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0: {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="swarm-sim", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicles", type=int, help="number of vehicles (default: all of --init)")
    p.add_argument("--mavlink", required=True, help="endpoint URL of vehicle 0")
    p.add_argument("--personality", choices=sorted(PERSONALITIES), default="px4")
    p.add_argument("--airframe", choices=sorted(AIRFRAME_PRESETS),
                   help="airframe preset of vehicles the init names none for (default: "
                        "paper; ardupilot-copter: arducopter-sitl; px4-copter: px4-x500)")
    p.add_argument("--firmware", help="firmware whose behaviour to reproduce: PX4 1.14, "
                                      "1.15, 1.16 (default); ArduPlane 4.6, 4.7 (default)")
    p.add_argument("--link", choices=("onboard", "gcs"), default="onboard",
                   help="PX4 stream rates of the onboard link (SITL port 14540+i, default) "
                        "or of a normal GCS link")
    p.add_argument("--init", help="'paper' (table 1, airborne) or a JSON file; default: "
                                  "N vehicles parked at home, disarmed")
    p.add_argument("--home", type=_home, default=DEFAULT_HOME,
                   help="geodetic origin LAT,LON,ALT (default PX4 SITL Zurich)")
    p.add_argument("--speedup", type=_positive, default=1.0,
                   help="simulated seconds per wall second (inf: as fast as possible)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rate-hz", type=_positive, default=100.0, help="dynamics rate, Hz")
    p.add_argument("--signing-dir", metavar="DIR",
                   help="MAVLink signing key stores of the vehicles (vehicle<sysid>.json, "
                        "written by SETUP_SIGNING, loaded at start)")
    p.add_argument("--sysid", type=int, default=1,
                   help="system id of vehicle 0 (vehicle i: SYSID + i; default 1)")
    p.add_argument("--log-level", default="WARNING")
    return p


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        url = EndpointUrl.parse(args.mavlink)
        preset = args.airframe
        if preset is None and args.init != "paper":
            preset = personality(args.personality).default_airframe
        inits = resolve_init(args.init, args.vehicles, preset=preset)
        config = ServerConfig(url=url, personality=args.personality, firmware=args.firmware,
                              link=args.link, home=args.home,
                              speedup=args.speedup, rate_hz=args.rate_hz, seed=args.seed,
                              signing_dir=args.signing_dir, sysid_base=args.sysid)
        server = Server(config, inits)
    except (SimError, EndpointError) as exc:
        print(f"swarm-sim: error: {exc}", file=sys.stderr)
        return 2
    stop = False

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    last = url.for_vehicle(len(inits) - 1).port
    print(f"swarm-sim: {len(inits)} vehicle(s), {args.personality}, {url.kind}:{url.host}:"
          f"{url.port}..{last}, sysid {args.sysid}..{args.sysid + len(inits) - 1}, "
          f"speedup {args.speedup:g}", flush=True)
    try:
        server.run(lambda: stop)
    finally:
        server.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["bench"]:
        from sim_vehicle.bench import main as bench_main

        return bench_main(argv[1:])
    return run(build_parser().parse_args(argv))
