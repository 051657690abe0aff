"""``swarm-agent bench --json``: brief runs of the real agent process (a follower between
a Zenoh peer, or a TLS router, and a scripted PX4 on loopback UDP); the JSON's keys and
plausibility only — nothing is timed here (the figures are the README's, measured by the
benchmark)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

from tests.sim_fixtures import REPO


def test_agent_bench_json_has_the_issue_keys_with_plausible_values(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    proc = subprocess.run(
        [sys.executable, "-m", "agent", "bench", "--sizes", "5", "--repeats", "20",
         "--agent-seconds", "2", "--bus", "peer", "tls", "--json", str(out)], cwd=REPO,
        capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(out.read_text())
    for key, sub in (("latency_ms", ("median", "p99")), ("setpoint_rate_hz", ("min", "mean")),
                     ("setpoint_jitter_ms", ("std", "p99_gap", "max_gap", "min_gap")),
                     ("step_us", ("median",))):
        for s in sub:
            assert math.isfinite(doc[key][s]) and doc[key][s] >= 0.0, (key, s, doc[key])
    lat = doc["latency_ms"]
    # latencies are positive and ordered; at 10 samples/s for 2 s there are samples
    assert 0.0 < lat["min"] <= lat["median"] <= lat["p99"] and lat["samples"] >= 5
    # the stream exists: setpoints at a positive rate, at most one per step, so no more than
    # max(the loop's 50 Hz, max_setpoint_hz 50 Hz) (the per-second minimum counts whole
    # setpoints, so it may exceed the mean by one)
    rate = doc["setpoint_rate_hz"]
    assert 0.0 < rate["min"] <= 50.0 and 0.0 < rate["mean"] <= 50.0
    jit = doc["setpoint_jitter_ms"]
    assert jit["min_gap"] <= jit["p99_gap"] <= jit["max_gap"]
    assert math.isfinite(doc["rss_mb"]) and doc["rss_mb"] > 1.0
    assert math.isfinite(doc["cpu_percent"]) and doc["cpu_percent"] >= 0.0
    assert doc["step_us"]["median"] > 0.0
    assert doc["control"] and doc["control"][0]["followers"] == 5
    # both Zenoh paths measured: the direct peer (the top-level figures) and the TLS +
    # mTLS + access-control router with throwaway keys, each with latencies ordered
    assert doc["bus"] == "peer" and set(doc["by_bus"]) == {"peer", "tls"}
    assert doc["by_bus"]["peer"]["latency_ms"] == lat
    for mode in ("peer", "tls"):
        m = doc["by_bus"][mode]["latency_ms"]
        assert 0.0 < m["min"] <= m["median"] <= m["p99"] and m["samples"] >= 5, (mode, m)
        # the interleaved bus round trips: 1000 per mode, each timed or counted lost (best
        # effort: one sample in flight on loopback is practically never dropped, 1 % is
        # a loaded machine's margin), ordered, under the 1 s echo timeout
        r = doc["bus_rtt_us"][mode]
        assert r["trips"] + r["lost"] == 1000 and r["lost"] <= 10, (mode, r)
        assert 0.0 < r["min"] <= r["median"] <= r["p90"] <= r["p99"] < 1e6, (mode, r)


def test_agent_bench_rejects_a_bad_duration() -> None:
    proc = subprocess.run([sys.executable, "-m", "agent", "bench", "--agent-seconds", "-3"],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--agent-seconds" in proc.stderr
