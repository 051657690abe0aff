"""``swarm-gcs demo --secure`` (issue 11 acceptance: "the signed mission still flies"):
the file layout and key files of :mod:`gcs.secure`, the read-only monitor identity of
:mod:`gcs.keys` against a real TLS router, and one short secure demo through the real
processes (slow)."""

from __future__ import annotations

import json
import os
import re
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from agent import wire
from agent.bus import BusConfig, SwarmBus
from gcs.keys import access_control, monitor_cn, write_keys
from gcs.secure import (
    PROVISIONED_BEFORE_S,
    secure_layout,
    store_timestamp,
    with_signing,
    write_signing_keys,
)
from sim_vehicle.signing import RESTORE_AHEAD, load_store, read_key_file, timestamp_of
from tests.sim_fixtures import REPO, free_port_block
from tests.test_security import MARGIN_S, PAPER, SWARM, WAIT_S, Tap, until
from tests.test_wire import plan, state

# ------------------------------------------------------------------- pure layout


def test_layout_and_mission_edit_are_per_vehicle(tmp_path: Path) -> None:
    lay = secure_layout(tmp_path)
    assert lay.signing_key_file(3) == tmp_path / "signing" / "vehicle3.key"
    assert lay.sim_store(4) == tmp_path / "signing" / "sim" / "vehicle4.json"
    zc = lay.zenoh_configs([0, 1])
    assert set(zc) == {"router", "monitor", "vehicle-0", "vehicle-1"}
    assert zc["monitor"] == tmp_path / "keys" / "monitor.json5"
    with pytest.raises(ValueError, match="absolute"):
        secure_layout(Path("relative/run"))
    doc = {"swarm": "s", "vehicles": [{"id": 0, "sysid": 1}, {"id": 1, "sysid": 2}]}
    out = with_signing(doc, {0: Path("/k/0.key"), 1: Path("/k/1.key")})
    assert [v["signing_key_file"] for v in out["vehicles"]] == ["/k/0.key", "/k/1.key"]
    assert "signing_key_file" not in doc["vehicles"][0]  # the input is not changed
    with pytest.raises(ValueError, match="vehicle 1 has no signing key"):
        with_signing(doc, {0: Path("/k/0.key")})
    # the simulator boots at stored + 60 s raised to the wall clock: with the stores'
    # stamp that is the wall clock (PROVISIONED_BEFORE_S > the 60 s)
    now = 1.8e9
    assert PROVISIONED_BEFORE_S * 1e5 > RESTORE_AHEAD
    assert store_timestamp(now) + RESTORE_AHEAD < timestamp_of(now)


def test_signing_keys_are_fresh_secret_and_match_the_simulators_stores(
        tmp_path: Path) -> None:
    lay = secure_layout(tmp_path)
    files = write_signing_keys(lay, {0: 1, 1: 2, 2: 3})
    keys = []
    for vid, sysid in ((0, 1), (1, 2), (2, 3)):
        key, warning = read_key_file(files[vid])
        assert warning is None  # mode 600: no "others may read" warning
        stored = load_store(lay.sim_store(sysid))
        assert stored is not None and stored.secret_key == key and not stored.disables
        for p in (files[vid], lay.sim_store(sysid)):
            assert stat.S_IMODE(p.stat().st_mode) == 0o600
        keys.append(key)
    assert len(set(keys)) == 3  # one key per vehicle
    assert stat.S_IMODE(lay.signing_dir.stat().st_mode) == 0o700
    before = {p: p.read_bytes() for p in lay.signing_dir.rglob("*") if p.is_file()}
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        write_signing_keys(lay, {0: 1})
    assert {p: p.read_bytes() for p in lay.signing_dir.rglob("*") if p.is_file()} == before


# ------------------------------------------------------------------- the monitor identity


def test_monitor_identity_hears_everything_and_can_put_nothing(tmp_path: Path) -> None:
    """The launcher's session under ``--secure``: the monitor certificate receives the
    vehicles' states and liveliness tokens through the TLS router, and its own puts (a
    plan, a vehicle's state) never reach the ground station."""
    acl = access_control(PAPER, monitor=True)
    assert access_control(PAPER)["subjects"] == acl["subjects"][:-1]  # opt-in only
    mon_rules = [r for r in acl["rules"] if r["id"].startswith("monitor")]
    assert not any("put" in r["messages"] and "ingress" in r["flows"] for r in mon_rules)
    assert {"cert_common_names": [monitor_cn(SWARM)], "id": "monitor"} in acl["subjects"]
    port = free_port_block(1, socket.SOCK_STREAM)
    ep = f"tls/127.0.0.1:{port}"
    keys = tmp_path / "keys"
    write_keys(PAPER, keys, listen=ep, monitor=True)
    router = subprocess.Popen(
        [sys.executable, "-m", "gcs", "router", "--zenoh-config", str(keys / "router.json5")],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert router.stdout is not None
        line = router.stdout.readline()
        assert "listening on" in line, line
        with SwarmBus.open(BusConfig.with_file(keys / "gcs.json5"), SWARM) as gcs, \
                SwarmBus.open(BusConfig.with_file(keys / "monitor.json5"), SWARM) as mon, \
                SwarmBus.open(BusConfig.with_file(keys / "vehicle-1.json5"), SWARM) as v1:
            mon.watch_presence()
            mon_tap = Tap(mon.session, f"swarmlink/{SWARM}/**")
            gcs_tap = Tap(gcs.session, f"swarmlink/{SWARM}/**")
            v1.announce(1)
            legit = wire.encode(state(vehicle_id=1, time_s=time.time(), seq=1))
            key1 = f"swarmlink/{SWARM}/vehicle/1/state"
            # positive controls: vehicle 1's state reaches the monitor and the ground station
            took = until(lambda: mon_tap.has(key1, legit) and gcs_tap.has(key1, legit),
                         lambda: v1.session.put(key1, legit))
            assert took < WAIT_S
            assert until(lambda: "1" in mon.present()) < WAIT_S
            forged = wire.encode(state(vehicle_id=1, time_s=time.time(), seq=2))
            for _ in range(int((took + MARGIN_S) / 0.02) + 10):
                mon.session.put(key1, forged)
                mon.session.put(f"swarmlink/{SWARM}/plan", wire.encode(plan(plan_id=9)))
                time.sleep(0.02)
            assert not gcs_tap.has(key1, forged)
            assert f"swarmlink/{SWARM}/plan" not in gcs_tap.keys()
    finally:
        router.terminate()
        router.wait(10)


# ------------------------------------------------------------------- the secure demo

DEMO_TIMEOUT_S = 20.0
"""The ground station's mission time: long enough for every agent to engage (GUIDED within
~1 s of its start in the demo) and stream setpoints for many seconds, short enough for
the test to stay well under 90 s."""

REPORT = re.compile(r"vehicle (\d+): signing on: accepted signed=(\d+) unsigned=(\d+); "
                    r"refused bad_signature=(\d+) replay=(\d+) old_timestamp=(\d+) "
                    r"too_many_streams=(\d+) unsigned=(\d+)")


@pytest.mark.slow
def test_secure_demo_flies_signed_through_the_tls_router(tmp_path: Path) -> None:
    out = tmp_path / "run"
    demo = subprocess.Popen(
        [sys.executable, "-m", "gcs", "demo", "--secure", "--env", "simple", "--seed", "0",
         "--timeout", f"{DEMO_TIMEOUT_S:g}", "--out", str(out)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    try:
        assert demo.stdout is not None
        ep = None
        for line in demo.stdout:
            lines.append(line)
            m = re.search(r"tls/127\.0\.0\.1:(\d+)", line)
            if m and ep is None:
                ep = m.group(0)
            if "processes" in line:
                break
        assert ep is not None, "".join(lines)
        # a plain client (TCP, no TLS) and a TLS client without a certificate cannot
        # join the running router (client mode: zenoh.open fails at once)
        plain = {"mode": "client", "connect": {"endpoints": [ep.replace("tls/", "tcp/")]}}
        no_cert = json.loads((out / "keys" / "vehicle-1.json5").read_text().split("\n", 1)[1])
        tls = no_cert["transport"]["link"]["tls"]
        del tls["connect_certificate"], tls["connect_private_key"]
        tls["enable_mtls"] = False
        for conf in (plain, no_cert):
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                zenoh.open(zenoh.Config.from_json5(json.dumps(conf))).close()
        rest, _ = demo.communicate(timeout=DEMO_TIMEOUT_S + 90)
        lines.append(rest)
    finally:
        if demo.poll() is None:  # pragma: no cover - only on a failed assertion above
            demo.send_signal(2)
            demo.wait(90)
    text = "".join(lines)
    # the ground station's own exit code: 1 = the leader did not reach the target in the
    # short mission time (it is not meant to here), not a failure of the run
    assert demo.returncode in (0, 1), text
    assert "the ground station ended with exit code" in text, text
    report = json.loads((out / "record" / "report.json").read_text())
    # the agents engaged: their states (GUIDED, setpoints streaming) reached the ground
    # station through the TLS router
    assert sorted(report["link"]) == ["0", "1", "2", "3", "4"]
    for vid, link in report["link"].items():
        assert link["states_received"] >= 10 * DEMO_TIMEOUT_S / 2, vid  # ≥ 10 Hz, half
        assert "GUIDED" in {m["mode"] for m in link["modes"]}, (vid, link["modes"])
        assert link["setpoint_rate_hz"]["min"] >= 5, vid  # the floor is 10-20 Hz
    # MAVLink: every simulated autopilot had signing on, accepted the agent's signed frames
    # (at least one per 0.1 s of the mission) and refused none, took no unsigned frame
    sim_log = (out / "sim.log").read_text()
    reports = {int(m.group(1)): [int(x) for x in m.groups()[1:]]
               for m in REPORT.finditer(sim_log)}
    assert sorted(reports) == [1, 2, 3, 4, 5], sim_log[-3000:]
    for sysid, (signed, unsigned, *refused) in reports.items():
        assert signed >= 10 * DEMO_TIMEOUT_S, (sysid, signed)
        assert unsigned == 0 and refused == [0] * 5, (sysid, reports[sysid])
    # and each agent refused none of its autopilot's frames
    for vid in range(5):
        log = (out / f"agent{vid}.log").read_text()
        m = re.search(r"link: signing: accepted signed=(\d+); refused bad_signature=(\d+) "
                      r"replay=(\d+) old_timestamp=(\d+) too_many_streams=(\d+) "
                      r"unsigned=(\d+)", log)
        assert m is not None, log[-2000:]
        assert int(m.group(1)) > 0 and [int(x) for x in m.groups()[1:]] == [0] * 5, m.group(0)
    # the secrets are the owner's only
    for p in [*(out / "signing").rglob("*"), *(out / "keys").rglob("key.pem"),
              *(out / "keys").glob("*.json5")]:
        if p.is_file():
            assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    assert os.path.exists(out / "keys" / "monitor.json5")


def test_keys_cli_writes_the_monitor_only_when_asked(tmp_path: Path) -> None:
    paper = str(REPO / "examples" / "paper_swarm.toml")
    for flag, out in (([], tmp_path / "plain"), (["--monitor"], tmp_path / "mon")):
        r = subprocess.run([sys.executable, "-m", "gcs", "keys", "--config", paper, "--out",
                            str(out), *flag], cwd=REPO, capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 0, r.stderr
        assert (out / "monitor.json5").exists() == bool(flag), r.stdout
    assert stat.S_IMODE((tmp_path / "mon" / "monitor.json5").stat().st_mode) == 0o600
    assert stat.S_IMODE((tmp_path / "mon" / "monitor" / "key.pem").stat().st_mode) == 0o600
    router = json.loads((tmp_path / "mon" / "router.json5").read_text().split("\n", 1)[1])
    assert {"id": "monitor", "cert_common_names": [monitor_cn(SWARM)]} in \
        router["access_control"]["subjects"]
