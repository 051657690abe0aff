"""Cost of MAVLink 2 signing per frame: ``python -m sim_vehicle.signing_bench [--json FILE]``.

Packs the agent's setpoint (SET_POSITION_TARGET_GLOBAL_INT, the frame it streams) and parses
it back, unsigned and signed (:mod:`sim_vehicle.signing`), in batches; prints the median
per-frame time of each over the batches, side by side, and the frame sizes. The parse is
what the autopilot side pays (the signature check), the pack what the agent pays per
setpoint.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.signing import SignedMAVLink, timestamp_of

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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim_vehicle.signing_bench")
    p.add_argument("--json", metavar="FILE")
    args = p.parse_args(argv)
    r = measure()
    print(f"setpoint frame: {r['frame_unsigned_bytes']:.0f} B unsigned, "
          f"{r['frame_signed_bytes']:.0f} B signed")
    print(f"pack  (agent, per setpoint): unsigned {r['pack_unsigned_us']:.1f} us, "
          f"signed {r['pack_signed_us']:.1f} us")
    print(f"parse (autopilot side):      unsigned {r['parse_unsigned_us']:.1f} us, "
          f"signed {r['parse_signed_us']:.1f} us")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(r, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
