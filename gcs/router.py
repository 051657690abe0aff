"""``swarm-gcs router [--listen EP …] [--connect EP …]``: a Zenoh router run from Python.

For several machines (issue 10 item 6): the ground station and every companion computer's
agent run as Zenoh *clients* (the mission's ``[bus] mode = "client"``, ``connect`` = this
router's endpoint) and the router forwards between them, so no agent needs to know the
others' addresses and each keeps one TCP connection however large the swarm is. It is a
session opened with :class:`agent.bus.BusConfig` ``mode="router"`` (the ``eclipse-zenoh``
package's router, the same protocol as ``zenohd``, which production setups may run instead).

It prints ``swarm-gcs router: listening on EP …`` once the endpoints are bound and runs
until SIGINT / SIGTERM (exit 0). A bad or busy endpoint exits 2 with Zenoh's reason.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType
from typing import Any

DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)
"""Zenoh's usual port, loopback only (give ``tcp/0.0.0.0:7447`` for other machines)."""


def _endpoint(text: str) -> str:
    from agent.config import ZENOH_ENDPOINT

    if not ZENOH_ENDPOINT.match(text):
        raise argparse.ArgumentTypeError(f"{text!r} is not a Zenoh endpoint "
                                         "(e.g. tcp/127.0.0.1:7447)")
    return text


def register(sub: Any) -> None:
    p = sub.add_parser("router", help="a Zenoh router (agents and ground station as clients)")
    p.add_argument("--listen", type=_endpoint, action="append", metavar="EP",
                   help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN[0]})")
    p.add_argument("--connect", type=_endpoint, action="append", default=[], metavar="EP",
                   help="other routers to connect to (repeatable)")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="Zenoh JSON5 router config (TLS, access control: swarm-gcs keys); "
                        "--listen / --connect replace its endpoints")
    p.set_defaults(func=run_router)


def run_router(args: argparse.Namespace) -> int:
    from agent.bus import BusConfig, BusError, open_session

    listen = tuple(args.listen or DEFAULT_LISTEN)
    try:
        if args.zenoh_config:
            config = BusConfig.with_file(args.zenoh_config, mode="router", listen=args.listen,
                                         connect=args.connect or None)
            listen = config.listen
        else:
            config = BusConfig(mode="router", listen=listen, connect=tuple(args.connect))
        session = open_session(config)
    except BusError as exc:
        print(f"swarm-gcs router: error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"swarm-gcs router: listening on {' '.join(listen)} (zid {session.zid()})",
              flush=True)
        while not stop.wait(0.2):
            pass
    finally:
        session.close()
        for s, h in old.items():
            signal.signal(s, h)
    print("swarm-gcs router: stopped", flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:  # pragma: no cover - via swarm-gcs
    from gcs.cli import main as gcs_main

    return gcs_main(["router", *(argv or [])])
