"""``swarm-agent``: the onboard companion agent's command line.

Subcommands so far:

- ``swarm-agent topology FILE``: validate a topology file (JSON ``{"A": [[...]], "K": [...]}``)
  and print who hears whom; exit 2 with the reason when it is not usable;
- ``swarm-agent bench``: cost of the control step (law + conversion) per follower count;
- ``swarm-agent check-config FILE``: validate a mission config (TOML or JSON,
  :mod:`agent.config`) and summarise it; exit 2 with the key path and the reason when it is
  not usable.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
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
    add_bench_arguments(sub.add_parser("bench", help="cost of the control step"))
    p = sub.add_parser("check-config", help="validate a mission config file (TOML or JSON)")
    p.add_argument("file", help="mission config, .toml or .json (see examples/paper_swarm.toml)")
    p.set_defaults(func=_check_config)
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
