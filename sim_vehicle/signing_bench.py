"""Cost of MAVLink 2 signing per frame: ``python -m sim_vehicle.signing_bench [--json FILE]``.

Packs the agent's setpoint (SET_POSITION_TARGET_GLOBAL_INT, the frame it streams) and parses
it back, unsigned and signed (:mod:`sim_vehicle.signing`), in batches; prints the median
per-frame time of each over the batches, side by side, and the frame sizes. The parse is
what the autopilot side pays (the signature check), the pack what the agent pays per
setpoint.

``--round-trips N`` also starts ``swarm-sim`` (one ArduPlane, ``udpin`` on loopback) twice,
without and with a key, and times N TIMESYNC round trips through it (signed requests to the
keyed one, every answer signed): the median and 95th percentile, side by side.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.signing import SignedMAVLink, StoredKey, save_store, timestamp_of

KEY = bytes(range(32))


def _setpoint() -> mav.MAVLink_message:
    return mav.MAVLink_set_position_target_global_int_message(
        123456, 1, 1, 6, 0b0000_1100_0000_0000, 473977420, 85455940, 150.0, 20.0, 1.0,
        -0.5, 0.1, 0.2, 0.0, 0.0, 0.0)


def _median_us(fn: Callable[[], None], batch: int, batches: int) -> float:
    samples = []
    for _ in range(batches):
        t0 = time.perf_counter()
        for _ in range(batch):
            fn()
        samples.append((time.perf_counter() - t0) / batch * 1e6)
    return statistics.median(samples)


def measure(batch: int = 2000, batches: int = 15) -> dict[str, float]:
    plain_tx = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    signed_tx = SignedMAVLink(None, srcSystem=1, srcComponent=191)
    signed_tx.signing.enable(KEY, link_id=191, timestamp=timestamp_of(time.time()),
                             accept_unsigned=frozenset())
    msg = _setpoint()
    plain_rx = mav.MAVLink(None)
    signed_rx = SignedMAVLink(None)
    signed_rx.signing.enable(KEY, link_id=1, timestamp=0, accept_unsigned=frozenset())
    plain_frame = msg.pack(plain_tx)
    frames = [msg.pack(signed_tx) for _ in range(batch * batches + 10)]
    it = iter(frames)

    def parse_signed() -> None:
        out = signed_rx.parse_buffer(next(it))
        assert out and out[0].get_type() == "SET_POSITION_TARGET_GLOBAL_INT"

    out = {
        "pack_unsigned_us": _median_us(lambda: msg.pack(plain_tx), batch, batches),
        "pack_signed_us": _median_us(lambda: msg.pack(signed_tx), batch, batches),
        "parse_unsigned_us": _median_us(lambda: plain_rx.parse_buffer(plain_frame), batch,
                                        batches),
        "parse_signed_us": _median_us(parse_signed, batch, batches),
        "frame_unsigned_bytes": float(len(plain_frame)),
        "frame_signed_bytes": float(len(frames[0])),
    }
    return out


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def round_trips(n: int, *, signed: bool) -> dict[str, float]:
    """Median and p95 of ``n`` TIMESYNC round trips through a ``swarm-sim`` process, ms."""
    with tempfile.TemporaryDirectory() as tmp:
        args = ["--vehicles", "1", "--personality", "ardupilot-plane"]
        if signed:
            save_store(Path(tmp) / "vehicle1.json", StoredKey(KEY, timestamp_of(time.time())))
            args += ["--signing-dir", tmp]
        port = _free_udp_port()
        proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle", "--mavlink",
                                 f"udpin:127.0.0.1:{port}", *args], stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True, start_new_session=True)
        try:
            assert proc.stdout is not None and proc.stdout.readline().startswith("swarm-sim:")
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.settimeout(2.0)
            tx = SignedMAVLink(None, srcSystem=255, srcComponent=190)
            if signed:
                tx.signing.enable(KEY, link_id=5, timestamp=timestamp_of(time.time()),
                                  accept_unsigned=frozenset())
            rx = SignedMAVLink(None)
            rx.robust_parsing = True
            if signed:
                rx.signing.enable(KEY, link_id=6, timestamp=0, accept_unsigned=frozenset())
            samples = []
            for i in range(n + 20):  # the first 20 warm up
                t0 = time.perf_counter()
                sock.sendto(mav.MAVLink_timesync_message(0, i + 1).pack(tx),
                            ("127.0.0.1", port))
                while True:
                    data = sock.recv(65535)
                    msgs = rx.parse_buffer(data) or []
                    if any(m.get_type() == "TIMESYNC" and m.ts1 == i + 1 for m in msgs):
                        break
                if i >= 20:
                    samples.append((time.perf_counter() - t0) * 1e3)
            sock.close()
        finally:
            os.killpg(proc.pid, signal.SIGINT)
            proc.wait(timeout=10)
    samples.sort()
    return {"median_ms": statistics.median(samples),
            "p95_ms": samples[int(0.95 * (len(samples) - 1))]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim_vehicle.signing_bench")
    p.add_argument("--json", metavar="FILE")
    p.add_argument("--round-trips", type=int, default=0, metavar="N",
                   help="also time N TIMESYNC round trips through swarm-sim, unsigned and "
                        "signed")
    args = p.parse_args(argv)
    r: dict[str, object] = dict(measure())
    print(f"setpoint frame: {r['frame_unsigned_bytes']:.0f} B unsigned, "
          f"{r['frame_signed_bytes']:.0f} B signed")
    print(f"pack  (agent, per setpoint): unsigned {r['pack_unsigned_us']:.1f} us, "
          f"signed {r['pack_signed_us']:.1f} us")
    print(f"parse (autopilot side):      unsigned {r['parse_unsigned_us']:.1f} us, "
          f"signed {r['parse_signed_us']:.1f} us")
    if args.round_trips > 0:
        plain, signed = (round_trips(args.round_trips, signed=s) for s in (False, True))
        r["round_trip_unsigned"], r["round_trip_signed"] = plain, signed
        print(f"TIMESYNC round trip through swarm-sim ({args.round_trips}): unsigned median "
              f"{plain['median_ms']:.3f} ms p95 {plain['p95_ms']:.3f} ms; signed median "
              f"{signed['median_ms']:.3f} ms p95 {signed['p95_ms']:.3f} ms")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(r, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
