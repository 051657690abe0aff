"""``swarm-gcs``: the ground station's command line.

- ``swarm-gcs formation --out DIR [--mode paper|distributed|both] [--seed N]
  [--env simple|general|complex [--algorithm ALG] [--dynamic]]``
- ``swarm-gcs plan --env ENV --seed N --algorithm ALG [--json FILE|-] [--plot FILE.png]``
- ``swarm-gcs bench control [--sizes ...] [--json FILE]``
- ``swarm-gcs bench plan [--trials N] [--envs ...] [--algorithms ...] [--json FILE] [--plots DIR]``
- ``swarm-gcs bench flight [--envs ...] [--seeds N] [--modes ...] [--dynamic] [--json FILE]``
- ``swarm-gcs run --config FILE [--env ENV --seed N] [--zenoh-connect EP ...] [--out DIR]
  [--timeout S] [--wait-agents S]``: the ground station over the swarm bus (gcs.runtime)
- ``swarm-gcs demo [--env ENV] [--seed N] [--vehicles 5] [--mode M] [--out DIR] ...``:
  simulator + agents + ground station on loopback (gcs.demo); ``--secure``: through a TLS
  + ACL router, MAVLink 2 signed (gcs.secure)
- ``swarm-gcs router [--listen EP ...]``: a Zenoh router (gcs.router)
- ``swarm-gcs bench mission [--envs ...] [--seeds N] [--scale N ...] [--json FILE]``
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from agent.cliargs import run
from gcs import bench_flight, formation_run, plan_cli


def _bench_control(args: argparse.Namespace) -> int:
    from agent import bench as agent_bench
    from gcs import bench_control

    rows = agent_bench.control_rows(args.sizes, seed=args.seed, repeats=args.repeats)
    rows += bench_control.dynamics_rows(args.sizes, seed=args.seed, repeats=args.repeats)
    agent_bench.emit(rows, args.json)
    return 0


def build_parser() -> argparse.ArgumentParser:
    from agent.cli import add_bench_arguments

    parser = argparse.ArgumentParser(prog="swarm-gcs", description="swarmlink ground station")
    sub = parser.add_subparsers(dest="command", required=True)
    formation_run.register(sub)
    plan_cli.register_plan(sub)
    from gcs import demo, router

    router.register(sub)
    from gcs import keys

    keys.register(sub)
    demo.register(sub)
    bench = sub.add_parser("bench", help="benchmarks").add_subparsers(dest="bench", required=True)
    plan_cli.register_bench_plan(bench)
    bench_flight.register_bench_flight(bench)
    from gcs import bench_mission

    bench_mission.register_bench_mission(bench)
    p = bench.add_parser("control", help="control law + conversion and dynamics step cost")
    add_bench_arguments(p)
    p.set_defaults(func=_bench_control)
    from gcs import runtime

    runtime.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    return run(build_parser(), argv)
