"""``swarm-agent``: the onboard companion agent's command line.

Subcommands so far:

- ``swarm-agent topology FILE``: validate a topology file (JSON ``{"A": [[...]], "K": [...]}``)
  and print who hears whom; exit 2 with the reason when it is not usable;
- ``swarm-agent bench [--agent-seconds S] [--bus peer|router|tls ...]``: cost of the control
  step (law + conversion) per follower count, then a real agent process measured
  (:func:`agent.bench.agent_figures`: rho -> setpoint latency, setpoint rate and jitter,
  RSS, CPU, one follower's step; per Zenoh path with several ``--bus`` modes);
- ``swarm-agent check-config FILE``: validate a mission config (TOML or JSON,
  :mod:`agent.config`) and summarise it; exit 2 with the key path and the reason when it is
  not usable;
- ``swarm-agent run --id I --mavlink URL --config FILE [--zenoh-connect EP ...]
  [--zenoh-listen EP ...] [--zenoh-config FILE] [--takeoff M]``: fly vehicle I of the mission
  (:mod:`agent.runtime`); exit 0 when stopped by SIGINT / SIGTERM (the vehicle left in its
  loiter mode), 1 on a runtime failure, 2 for a bad config or bad arguments;
- ``swarm-agent identify --mavlink URL --output KIND [--config FILE --id I] [--json FILE]``:
  fly speed, course and climb steps in the guided mode and print the fitted airframe block
  (:mod:`agent.identify`); exit 1 when the flight fails, 2 for bad arguments;
- ``swarm-agent provision-signing --mavlink URL --config FILE --id I``: give the autopilot
  vehicle I's MAVLink 2 signing key (``signing_key_file``) with SETUP_SIGNING and check a
  signed exchange (:func:`agent.autopilot.link.provision_signing`); exit 0 confirmed, 1 not
  confirmed, 2 bad config or arguments.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from agent.cliargs import positive_int, run
from agent.topology import Topology, TopologyError, follower_name


def _topology(args: argparse.Namespace) -> int:
    try:
        data = json.loads(Path(args.file).read_text())
        topo = Topology.from_mapping(data)
    except (OSError, json.JSONDecodeError) as exc:
        print(f"swarm-agent topology: cannot read {args.file}: {exc}", file=sys.stderr)
        return 2
    except TopologyError as exc:
        print(f"swarm-agent topology: {args.file}: {exc}", file=sys.stderr)
        return 2
    print(f"{topo.size} followers; the leader (UAV0) reaches all of them")
    for i in range(topo.size):
        heard = [follower_name(j) for j in topo.hears(i)]
        if topo.K[i] > 0:
            heard.insert(0, "UAV0")
        print(f"  {follower_name(i)} hears {', '.join(heard)}")
    return 0


def _check_config(args: argparse.Namespace) -> int:
    from agent.config import ConfigError, load_config

    try:
        cfg = load_config(args.file)
    except ConfigError as exc:
        print(f"swarm-agent check-config: {args.file}: {exc}", file=sys.stderr)
        return 2
    home = cfg.home
    print(f"swarm {cfg.swarm!r}: 1 leader + {len(cfg.followers)} followers, "
          f"law {cfg.law_mode}, shape {cfg.formation.shape}, home "
          f"{home.lat_deg:.6f} {home.lon_deg:.6f} {home.alt_m:.1f} m")
    for v in cfg.vehicles:
        af = v.airframe_params
        name = v.airframe if isinstance(v.airframe, str) else "custom"
        print(f"  vehicle {v.id} {v.role:8s} sysid {v.sysid:3d} output {v.output:15s} "
              f"airframe {name} ({af.v_min_m_s:g}-{af.v_max_m_s:g} m/s, "
              f"cruise {af.cruise_m_s:g})")
    r = cfg.rates
    print(f"  rates: control {r.control_hz:g} Hz, setpoints {r.setpoint_hz:g} Hz, "
          f"state {r.state_hz:g} Hz")
    from agent.autopilot.link import vehicle_signing_key

    for v in cfg.vehicles:
        try:
            key = vehicle_signing_key(cfg, v, args.file, warn=lambda w: print(
                f"swarm-agent check-config: warning: {w}", file=sys.stderr))
        except ConfigError as exc:
            print(f"swarm-agent check-config: {args.file}: {exc}", file=sys.stderr)
            return 2
        if key is not None:
            print(f"  vehicle {v.id}: MAVLink signing key {v.signing_key_file} (ok)")
    return 0


_MAVLINK_URL = re.compile(r"^((udpin|udpout|udp|udpbcast|tcp|tcpin):[^:\s]+:\d{1,5}"
                          r"|/dev/\S+(,\d+)?)$")


@contextmanager
def _vehicle_session(log_level: str) -> Iterator[threading.Event]:
    """Logging to stderr, and SIGINT / SIGTERM setting the returned stop event for the
    duration (the commands that fly a vehicle stop it cleanly); handlers restored after."""
    logging.basicConfig(level=log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run(args: argparse.Namespace) -> int:
    from agent.bus import BusConfig, BusError
    from agent.config import ZENOH_ENDPOINT, ConfigError, load_config
    from agent.runtime import RunOptions, run_agent

    def bad(message: str) -> int:
        print(f"swarm-agent run: {message}", file=sys.stderr)
        return 2

    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        return bad(f"{args.config}: {exc}")
    try:
        vehicle = cfg.vehicle(args.id)
    except KeyError:
        return bad(f"--id {args.id}: the mission has no such vehicle (ids "
                   f"{', '.join(str(v.id) for v in cfg.vehicles)})")
    if not _MAVLINK_URL.match(args.mavlink):
        return bad(f"--mavlink {args.mavlink!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, "
                   "tcp:HOST:PORT or a serial device")
    for ep in (args.zenoh_connect or []) + (args.zenoh_listen or []):
        if not ZENOH_ENDPOINT.match(ep):
            return bad(f"{ep!r} is not a Zenoh endpoint (e.g. tcp/127.0.0.1:7447)")
    if args.takeoff is not None and not 1.0 <= args.takeoff <= 1000.0:
        return bad(f"--takeoff {args.takeoff}: the height must be within 1-1000 m")
    from agent.autopilot.link import vehicle_signing_key

    try:
        key = vehicle_signing_key(cfg, vehicle, args.config, warn=lambda w: print(
            f"swarm-agent run: warning: {w}", file=sys.stderr))
    except ConfigError as exc:
        return bad(f"{args.config}: {exc}")
    try:
        bus_config = BusConfig.from_section(cfg.bus, listen=args.zenoh_listen,
                                            connect=args.zenoh_connect,
                                            zenoh_file=args.zenoh_config)
    except BusError as exc:
        return bad(f"--zenoh-config {exc}" if args.zenoh_config else str(exc))
    print(f"swarm-agent run: vehicle {vehicle.id} ({vehicle.role}, output {vehicle.output}) "
          f"on {args.mavlink}, swarm {cfg.swarm!r}", file=sys.stderr, flush=True)
    with _vehicle_session(args.log_level) as stop:
        return run_agent(cfg, RunOptions(vehicle_id=vehicle.id, takeoff_alt_m=args.takeoff,
                                         signing_key=key,
                                         max_setpoint_hz=cfg.rates.max_setpoint_hz),
                         mavlink_url=args.mavlink, bus_config=bus_config,
                         should_stop=stop.is_set)


def _provision_signing(args: argparse.Namespace) -> int:
    from agent.autopilot.link import Link, LinkError, provision_signing, vehicle_signing_key
    from agent.config import ConfigError, load_config

    def bad(message: str) -> int:
        print(f"swarm-agent provision-signing: {message}", file=sys.stderr)
        return 2

    try:
        cfg = load_config(args.config)
        vehicle = cfg.vehicle(args.id)
        key = vehicle_signing_key(cfg, vehicle, args.config, warn=lambda w: print(
            f"swarm-agent provision-signing: warning: {w}", file=sys.stderr))
    except ConfigError as exc:
        return bad(f"{args.config}: {exc}")
    except KeyError:
        return bad(f"--id {args.id}: the mission has no such vehicle")
    if key is None:
        return bad(f"{args.config}: vehicle {args.id} has no signing_key_file")
    if not _MAVLINK_URL.match(args.mavlink):
        return bad(f"--mavlink {args.mavlink!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, "
                   "tcp:HOST:PORT or a serial device")
    try:
        link = Link(args.mavlink, target_system=vehicle.sysid, home=cfg.home)
    except LinkError as exc:
        print(f"swarm-agent provision-signing: {exc}", file=sys.stderr)
        return 1
    try:
        result = provision_signing(link, key, timeout_s=args.timeout)
    finally:
        link.close()
    if not result.ok:
        print(f"swarm-agent provision-signing: vehicle {vehicle.id} (sysid {vehicle.sysid}): "
              f"{result.detail}", file=sys.stderr)
        return 1
    refused = {True: "refused", False: "STILL ANSWERED (a USB / channel 0 link?)",
               None: "not tried"}[result.unsigned_refused]
    print(f"swarm-agent provision-signing: vehicle {vehicle.id} (sysid {vehicle.sysid}): "
          f"{result.detail}; an unsigned command: {refused}")
    return 0


def _identify(args: argparse.Namespace) -> int:
    from agent.autopilot.link import LinkError
    from agent.config import ConfigError, load_config
    from agent.identify import IdentifyError, IdentifyOptions, analyse, dumps, fly, prior_airframe

    def bad(message: str) -> int:
        print(f"swarm-agent identify: {message}", file=sys.stderr)
        return 2

    if not _MAVLINK_URL.match(args.mavlink):
        return bad(f"--mavlink {args.mavlink!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, "
                   "tcp:HOST:PORT or a serial device")
    if (args.config is None) != (args.id is None):
        return bad("--config and --id go together (the prior airframe and the sysid)")
    sysid, airframe = args.sysid, None
    if args.config is not None:
        try:
            vehicle = load_config(args.config).vehicle(args.id)
        except ConfigError as exc:
            return bad(f"{args.config}: {exc}")
        except KeyError:
            return bad(f"--id {args.id}: the mission has no such vehicle")
        sysid, airframe = vehicle.sysid, vehicle.airframe_params
    if not 1 <= sysid <= 255:
        return bad(f"--sysid {sysid}: must be 1-255")
    try:
        opt = IdentifyOptions(speed_step_m_s=args.speed_step, course_step_deg=args.course_step,
                              altitude_step_m=args.altitude_step, hold_s=args.hold)
    except ValueError as exc:
        return bad(str(exc))
    prior = prior_airframe(args.output, airframe)
    with _vehicle_session(args.log_level) as stop:
        try:
            record = fly(args.mavlink, sysid=sysid, output=args.output, prior=prior, opt=opt,
                         should_stop=stop.is_set)
            result = analyse(record, prior)
        except (IdentifyError, LinkError, OSError) as exc:
            print(f"swarm-agent identify: {exc}", file=sys.stderr)
            return 1
    if args.json:
        Path(args.json).write_text(dumps(result) + "\n")
    print(result.to_toml(), end="")
    return 0


def _agent_bench(args: argparse.Namespace) -> int:
    from agent import bench

    if not (args.agent_seconds == 0 or 1.0 <= args.agent_seconds <= 3600):
        print(f"swarm-agent bench: --agent-seconds {args.agent_seconds:g}: 0 or 1-3600",
              file=sys.stderr)
        return 2
    rows = bench.control_rows(args.sizes, seed=args.seed, repeats=args.repeats)
    try:
        fig = bench.agent_figures(args.agent_seconds, bus_modes=args.bus) \
            if args.agent_seconds else None
    except RuntimeError as exc:
        print(f"swarm-agent bench: {exc}", file=sys.stderr)
        return 1
    bench.emit_all(rows, fig, args.json)
    return 0


def _bench(args: argparse.Namespace) -> int:
    from agent import bench

    bench.emit(bench.control_rows(args.sizes, seed=args.seed, repeats=args.repeats), args.json)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swarm-agent", description="swarmlink onboard agent")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("topology", help="validate a topology file and show who hears whom")
    p.add_argument("file", help="JSON file with keys A (N x N) and K (N or N x N)")
    p.set_defaults(func=_topology)
    p = sub.add_parser("bench", help="cost of the control step; latency, setpoint rate, "
                       "CPU and RSS of a real agent process")
    add_bench_arguments(p)
    p.add_argument("--agent-seconds", type=float, default=10.0,
                   help="how long the agent process is measured, s (0: control table only)")
    p.add_argument("--bus", nargs="+", choices=["peer", "router", "tls"], default=["peer"],
                   metavar="MODE",
                   help="Zenoh path(s) measured in turn: peer (direct, default), router "
                        "(plain TCP router), tls (TLS + mTLS + access-control router, "
                        "throwaway keys; router and tls need the gcs extra)")
    p.set_defaults(func=_agent_bench)
    p = sub.add_parser("check-config", help="validate a mission config file (TOML or JSON)")
    p.add_argument("file", help="mission config, .toml or .json (see examples/paper_swarm.toml)")
    p.set_defaults(func=_check_config)
    p = sub.add_parser("run", help="fly one vehicle of a mission (the onboard agent)")
    p.add_argument("--id", type=int, required=True, help="mission id of this vehicle")
    p.add_argument("--mavlink", required=True,
                   help="autopilot endpoint: udpin:0.0.0.0:14540 (PX4 SITL), "
                        "tcp:127.0.0.1:5762 (ArduPilot SITL), udpout:HOST:PORT, /dev/ttyX,BAUD")
    p.add_argument("--config", required=True, help="mission config (.toml or .json)")
    p.add_argument("--zenoh-connect", nargs="+", metavar="EP",
                   help="Zenoh endpoints to connect to (replace the config's bus.connect)")
    p.add_argument("--zenoh-listen", nargs="+", metavar="EP",
                   help="Zenoh endpoints to listen on (replace the config's bus.listen)")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="Zenoh JSON5 config (TLS credentials: swarm-gcs keys); replaces the "
                        "config's [bus], the --zenoh-* endpoints still replace the file's")
    p.add_argument("--takeoff", type=float, metavar="M",
                   help="arm and take off to M metres above home first (default: the "
                        "vehicle is flying already and is never armed by the agent)")
    p.add_argument("--log-level", default="info",
                   choices=["debug", "info", "warning", "error"])
    p.set_defaults(func=_run)
    p = sub.add_parser("identify", help="fly small steps and fit eq. (3): the airframe block")
    p.add_argument("--mavlink", required=True, help="autopilot endpoint (as for run)")
    p.add_argument("--output", required=True, choices=["velocity", "px4-plane",
                                                        "ardupilot-plane"])
    p.add_argument("--config", help="mission config: the prior airframe and the sysid")
    p.add_argument("--id", type=int, help="mission id of the vehicle in --config")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (without --config)")
    p.add_argument("--json", metavar="FILE", help="also write the result as JSON")
    p.add_argument("--speed-step", type=float, default=3.0, metavar="M_S")
    p.add_argument("--course-step", type=float, default=20.0, metavar="DEG")
    p.add_argument("--altitude-step", type=float, default=20.0, metavar="M")
    p.add_argument("--hold", type=float, default=12.0, metavar="S",
                   help="each step held this long (autopilot seconds)")
    p.add_argument("--log-level", default="warning",
                   choices=["debug", "info", "warning", "error"])
    p.set_defaults(func=_identify)
    p = sub.add_parser("provision-signing",
                       help="give the autopilot its MAVLink 2 signing key (SETUP_SIGNING)")
    p.add_argument("--mavlink", required=True, help="autopilot endpoint (as for run)")
    p.add_argument("--config", required=True, help="mission config with signing_key_file")
    p.add_argument("--id", type=int, required=True, help="mission id of the vehicle")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="wait this long for the HEARTBEAT and for the signed answer, s")
    p.set_defaults(func=_provision_signing)
    return parser


def add_bench_arguments(p: argparse.ArgumentParser) -> None:
    """Options of the control benchmark (shared with ``swarm-gcs bench control``)."""
    p.add_argument(
        "--sizes", type=positive_int, nargs="+", default=[5, 50, 500], help="follower counts"
    )
    p.add_argument("--repeats", type=positive_int, default=300, help="timed repetitions per cell")
    p.add_argument("--seed", type=int, default=0, help="seed of the random swarms")
    p.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    p.set_defaults(func=_bench)


def main(argv: Sequence[str] | None = None) -> int:
    return run(build_parser(), argv)
