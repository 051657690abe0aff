"""MAVLink 2 signing between the agent and the simulated autopilot (ArduPilot's rules,
``sim_vehicle.signing``), on real sockets with the real simulator and agent processes.

- the signing core: the C library's order (signature before the stream's timestamp), so a
  forged frame with a far-future timestamp cannot lock the real sender out; the 60 s window
  of a new stream; the 16-stream table;
- a keyed simulator: a signed command is answered, the same frame re-sent (a replay), an
  unsigned one, one signed with another key and one with the right key but a timestamp more
  than 60 s old are not; SETUP_SIGNING refused while armed, unsigned SETUP_SIGNING cannot
  replace a key, the key survives a restart (key store, mode 600), all zeros turn it off;
- ``swarm-agent provision-signing`` keys a simulator, then a signed leader agent engages and
  streams while an unsigned client's mode command is ignored (the vehicle stays GUIDED);
- 10^5 forged / replayed / mis-signed frames into a signed simulator: every one refused (the
  simulator's own count, by reason), no answer to any, no state change, no crash;
- a bad key file in the mission config: exit 2 with the key path and the reason.
"""

from __future__ import annotations

import json
import os
import random
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.autopilot.link import vehicle_signing_key
from agent.bus import BusConfig, SwarmBus
from agent.config import ConfigError, load_config
from sim_vehicle import signing as sig
from tests.sim_fixtures import REPO, Client, free_port_block, sim_process, write_init
from tests.test_agent_sim import (
    agent_process,
    mission,
    straight_plan,
    tcp_port,
    wait_events,
)

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
GUIDED, LOITER = 15, 12  # ArduPlane custom modes
CMD_REQUEST_MESSAGE = mav.MAV_CMD_REQUEST_MESSAGE
AUTOPILOT_VERSION = float(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)


def now_ts() -> int:
    return sig.timestamp_of(time.time())


def signer(key: bytes, *, link_id: int = 7, sysid: int = 255, compid: int = 190,
           timestamp: int | None = None) -> sig.SignedMAVLink:
    m = sig.SignedMAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.signing.enable(key, link_id=link_id, timestamp=now_ts() if timestamp is None else
                     timestamp, accept_unsigned=frozenset())
    return m


def packed(msg: mav.MAVLink_message, packer: mav.MAVLink) -> bytes:
    buf = bytes(msg.pack(packer))
    packer.seq = (packer.seq + 1) % 256
    return buf


def request(target: int = 1, what: float = AUTOPILOT_VERSION) -> mav.MAVLink_message:
    return mav.MAVLink_command_long_message(target, 1, CMD_REQUEST_MESSAGE, 0, what,
                                            0, 0, 0, 0, 0, 0)


def acks_after(client: Client, raw: bytes, window_s: float = 1.0) -> list[int]:
    """Send raw bytes; the COMMAND_ACK results for REQUEST_MESSAGE within the window."""
    client.poll(0.0)
    start = len(client.received)
    client.send_raw(raw)
    client.poll(window_s)
    return [int(m.result) for m in client.received[start:]
            if m.get_type() == "COMMAND_ACK" and m.command == CMD_REQUEST_MESSAGE]


def write_store(directory: Path, sysid: int, key: bytes, timestamp: int) -> Path:
    path = directory / f"vehicle{sysid}.json"
    sig.save_store(path, sig.StoredKey(key, timestamp))
    return path


def airborne_plane(tmp_path: Path) -> Path:
    return write_init(tmp_path / "init.json", [
        {"position_m": [0.0, 0.0, 100.0], "speed_m_s": 22.0, "chi_rad": 0.0,
         "airborne": True, "preset": "arduplane-sitl"}])


def report(stderr: str) -> dict[str, int]:
    """The simulator's exit report of vehicle 1: refusals by reason."""
    line = next(ln for ln in stderr.splitlines() if "vehicle 1: signing on" in ln)
    refused = line.split("refused ")[1].split(";")[0]
    return {k: int(v) for k, v in (item.split("=") for item in refused.split())}


def heartbeat_of(client: Client, timeout_s: float = 3.0) -> Any:
    return client.wait_for("HEARTBEAT", lambda m: m.get_srcSystem() == 1 and m.type != 6,
                           timeout_s)


# ----------------------------------------------------------------------- the core


def test_core_checks_the_signature_before_the_timestamp_and_keeps_the_window() -> None:
    rx = sig.SignedMAVLink(None)
    rx.robust_parsing = True
    rx.signing.enable(KEY, link_id=1, timestamp=now_ts(),
                      accept_unsigned=sig.ACCEPT_UNSIGNED_ARDUPILOT)

    def kinds(raw: bytes) -> list[str]:
        return [m.get_type() for m in rx.parse_buffer(raw) or []]

    good = signer(KEY)
    assert kinds(packed(request(), good)) == ["COMMAND_LONG"]
    # a forged frame from the same stream with a timestamp far ahead must not move the
    # stream's timestamp (pymavlink's own check would, locking the real sender out)
    forged = signer(OTHER_KEY, timestamp=now_ts() + 10**12)
    assert kinds(packed(request(), forged)) == ["BAD_DATA"]
    assert kinds(packed(request(), good)) == ["COMMAND_LONG"]
    raw = packed(request(), good)
    assert kinds(raw) == ["COMMAND_LONG"]
    assert kinds(raw) == ["BAD_DATA"]  # the same frame again: a replay
    # a new stream (another link id) more than 60 s behind: refused; 59 s: taken
    old = signer(KEY, link_id=9, timestamp=rx.signing.timestamp - 61 * sig.UNITS_PER_S)
    assert kinds(packed(request(), old)) == ["BAD_DATA"]
    recent = signer(KEY, link_id=10, timestamp=rx.signing.timestamp - 59 * sig.UNITS_PER_S)
    assert kinds(packed(request(), recent)) == ["COMMAND_LONG"]
    # unsigned: only the accept-unsigned ids (RADIO_STATUS) pass
    plain = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    assert kinds(packed(request(), plain)) == ["BAD_DATA"]
    radio = mav.MAVLink_radio_status_message(200, 190, 80, 10, 5, 0, 0)
    assert kinds(packed(radio, plain)) == ["RADIO_STATUS"]
    assert rx.signing.refused == {"bad_signature": 1, "replay": 1, "old_timestamp": 1,
                                  "unsigned": 1}
    # at most 16 streams (MAVLINK_MAX_SIGNING_STREAMS): the 17th new one is refused
    for link_id in range(20, 20 + sig.MAX_STREAMS - len(rx.signing.stream_timestamps)):
        assert kinds(packed(request(), signer(KEY, link_id=link_id))) == ["COMMAND_LONG"]
    assert kinds(packed(request(), signer(KEY, link_id=99))) == ["BAD_DATA"]
    assert rx.signing.refused["too_many_streams"] == 1


def test_a_sender_behind_the_receivers_timestamp_catches_up_by_listening() -> None:
    """ArduPilot boots 60 s past its stored timestamp (more after several reboots): a peer
    whose clock is further behind is refused until it has heard a signed frame, whose
    timestamp its own then follows (as pymavlink's)."""
    vehicle = signer(KEY, link_id=1, sysid=1, compid=1,
                     timestamp=now_ts() + 300 * sig.UNITS_PER_S)
    vehicle.robust_parsing = True
    agent = signer(KEY, link_id=191, sysid=1, compid=191)
    agent.robust_parsing = True
    assert [m.get_type() for m in vehicle.parse_buffer(packed(request(), agent))] == \
        ["BAD_DATA"]
    assert vehicle.signing.refused["old_timestamp"] == 1
    hb = mav.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)
    assert [m.get_type() for m in agent.parse_buffer(packed(hb, vehicle))] == ["HEARTBEAT"]
    assert [m.get_type() for m in vehicle.parse_buffer(packed(request(), agent))] == \
        ["COMMAND_LONG"]


def test_key_file_parsing_and_permissions(tmp_path: Path) -> None:
    path = tmp_path / "k.hex"
    path.write_text(KEY.hex() + "\n")
    path.chmod(0o600)
    assert sig.read_key_file(path) == (KEY, None)
    path.chmod(0o644)
    key, warning = sig.read_key_file(path)
    assert key == KEY and warning is not None and "chmod 600" in warning
    for text, reason in (("abc", "64 hexadecimal digits"), ("zz" * 32, "hexadecimal digits"),
                         ("00" * 32, "all-zero")):
        path.write_text(text)
        with pytest.raises(sig.SigningError, match=reason):
            sig.read_key_file(path)


# ------------------------------------------------------------ the keyed simulator


@pytest.mark.slow
def test_keyed_simulator_answers_signed_commands_only_and_keeps_its_key(
        tmp_path: Path) -> None:
    store_dir = tmp_path / "keys"
    store_dir.mkdir()
    write_store(store_dir, 1, KEY, now_ts() - 3600 * sig.UNITS_PER_S)
    port = free_port_block(1)
    args = ["--vehicles", "1", "--mavlink", f"udpin:127.0.0.1:{port}", "--personality",
            "ardupilot-plane", "--init", str(airborne_plane(tmp_path)), "--signing-dir",
            str(store_dir)]
    with sim_process(args) as sim, Client(remote=("127.0.0.1", port)) as client:
        good = signer(KEY)
        raw = packed(request(), good)
        assert acks_after(client, raw, 2.0) == [0]  # signed: ACCEPTED
        hb = heartbeat_of(client)
        assert hb.get_signed() is False  # the plain test parser does not check...
        assert hb._msgbuf[2] & 0x01  # ...but the vehicle signs what it sends
        assert acks_after(client, raw) == []  # the same frame again: a replay, dropped
        plain = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        assert acks_after(client, packed(request(), plain)) == []
        assert acks_after(client, packed(request(), signer(OTHER_KEY))) == []
        stale = signer(KEY, link_id=33, timestamp=now_ts() - 3600 * sig.UNITS_PER_S)
        assert acks_after(client, packed(request(), stale)) == []
        assert acks_after(client, packed(request(), good)) == [0]  # still answering
        # an unsigned SETUP_SIGNING cannot replace the key
        setup = mav.MAVLink_setup_signing_message(1, 1, list(OTHER_KEY), now_ts())
        client.send_raw(packed(setup, plain))
        client.poll(0.5)
        assert acks_after(client, packed(request(), signer(OTHER_KEY))) == []
        assert acks_after(client, packed(request(), good)) == [0]
        # armed (airborne): even a signed SETUP_SIGNING is refused, with ArduPilot's text
        client.send_raw(packed(setup, good))
        client.wait_for("STATUSTEXT", lambda m: "Won't setup signing" in m.text, 3.0)
        assert acks_after(client, packed(request(), good)) == [0]
    store = store_dir / "vehicle1.json"
    assert stat.S_IMODE(store.stat().st_mode) == 0o600
    assert sig.load_store(store) is not None and sig.load_store(store).secret_key == KEY
    counts = report(sim.stderr)
    assert counts == {"bad_signature": 2, "replay": 1, "old_timestamp": 1,
                      "too_many_streams": 0, "unsigned": 2}, counts

    # a restart keeps the key (and its timestamp, 60 s ahead): unsigned still refused
    with sim_process(args), Client(remote=("127.0.0.1", port)) as client:
        plain = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        assert acks_after(client, packed(request(), plain), 1.5) == []
        assert acks_after(client, packed(request(), signer(KEY, link_id=8)), 2.0) == [0]


def test_setup_signing_on_the_ground_sets_and_all_zeros_clears_the_key(
        tmp_path: Path) -> None:
    port = free_port_block(1)
    with sim_process(["--vehicles", "1", "--mavlink", f"udpin:127.0.0.1:{port}",
                      "--personality", "ardupilot-plane"]), \
            Client(remote=("127.0.0.1", port)) as client:
        plain = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        assert acks_after(client, packed(request(), plain), 2.0) == [0]  # no key yet
        # disarmed on the ground: an unsigned SETUP_SIGNING sets the key (ArduPilot)
        client.send_raw(packed(mav.MAVLink_setup_signing_message(1, 1, list(KEY), now_ts()),
                               plain))
        client.poll(0.3)
        assert acks_after(client, packed(request(), plain)) == []
        good = signer(KEY)
        assert acks_after(client, packed(request(), good)) == [0]
        # all zeros with timestamp 0, signed with the key: signing off again
        client.send_raw(packed(mav.MAVLink_setup_signing_message(1, 1, [0] * 32, 0), good))
        client.poll(0.3)
        assert acks_after(client, packed(request(), plain)) == [0]


# ------------------------------------------------------------------- the agent


def key_file(tmp_path: Path, key: bytes = KEY) -> Path:
    path = tmp_path / "vehicle0.key"
    path.write_text(key.hex() + "\n")
    path.chmod(0o600)
    return path


def signed_mission(tmp_path: Path, swarm: str, key_path: str) -> Path:
    cfg_path = mission(tmp_path, swarm=swarm, output="ardupilot-plane",
                       airframe="arduplane-sitl")
    cfg = json.loads(cfg_path.read_text())
    cfg["vehicles"][0]["signing_key_file"] = key_path
    cfg_path.write_text(json.dumps(cfg))
    return cfg_path


def agent_cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "agent", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_provisioned_signed_leader_flies_and_an_unsigned_client_is_ignored(
        tmp_path: Path) -> None:
    swarm = f"sign{os.getpid()}"
    cfg = signed_mission(tmp_path, swarm, key_file(tmp_path).name)
    store_dir = tmp_path / "keys"
    store_dir.mkdir()
    port, zport = tcp_port(), tcp_port()
    ep = f"tcp/127.0.0.1:{zport}"
    base = ["--vehicles", "1", "--mavlink", f"tcpin:127.0.0.1:{port}", "--personality",
            "ardupilot-plane", "--airframe", "arduplane-sitl", "--signing-dir", str(store_dir)]
    # ArduPilot takes SETUP_SIGNING only disarmed: provisioned on the ground, then flown
    with sim_process(base):
        done = agent_cli("provision-signing", "--mavlink", f"tcp:127.0.0.1:{port}",
                         "--config", str(cfg), "--id", "0")
        assert done.returncode == 0, done.stderr
        assert "signed exchange confirmed" in done.stdout
        assert "an unsigned command: refused" in done.stdout
    assert sig.load_store(store_dir / "vehicle1.json") is not None
    with sim_process([*base, "--init", str(airborne_plane(tmp_path))]) as sim:
        from pymavlink import mavutil

        intruder = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=250,
                                              source_component=190)
        with SwarmBus.open(BusConfig(listen=(ep,)), swarm) as bus, \
                agent_process(["--id", "0", "--mavlink", f"tcp:127.0.0.1:{port}",
                               "--config", str(cfg), "--zenoh-connect", ep],
                              tmp_path / "agent.log") as proc:
            try:
                bus.listen_events()
                bus.listen_all_vehicles()
                bus.listen_mission(query_timeout_s=1.0)
                bus.publish_plan(straight_plan(1, 300.0, 130.0))
                seen: list[Any] = []
                assert wait_events(bus, {"engaged"}, 30.0, seen) is not None, \
                    (tmp_path / "agent.log").read_text()[-3000:]
                # the intruder (no key) asks for RTL (11) and to disarm, many times
                for _ in range(20):
                    intruder.mav.command_long_send(1, 1, 176, 0, 1, 11, 0, 0, 0, 0, 0)
                    intruder.mav.command_long_send(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
                    intruder.mav.set_mode_send(1, 1, 11)
                    time.sleep(0.05)
                # the leader keeps streaming and the vehicle stays GUIDED for 5 s
                end = time.monotonic() + 5.0
                states = 0
                while time.monotonic() < end:
                    st = bus.inbox.wait(bus.keys.state(0), timeout=1.0)
                    assert st is not None, "the leader stopped publishing"
                    assert st.mode == "GUIDED", f"mode changed to {st.mode}"
                    states += 1
                    time.sleep(0.1)
                assert states >= 20
                assert st.setpoint_rate_hz is not None and st.setpoint_rate_hz >= 5.0
                proc.send_signal(signal.SIGINT)
                assert proc.wait(timeout=15) == 0, (tmp_path / "agent.log").read_text()[-2000:]
            finally:
                intruder.close()
    # the intruder's 60 commands were all refused (and nothing else was unsigned)
    assert report(sim.stderr)["unsigned"] >= 60, sim.stderr[-2000:]


def test_bad_signing_key_in_the_config_exits_2(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    from agent.cli import main

    for name, text in (("short.key", "abcd"), ("nothex.key", "xy" * 32),
                       ("zero.key", "00" * 32)):
        (tmp_path / name).write_text(text)
    cases = {"short.key": "64 hexadecimal digits", "nothex.key": "hexadecimal digits only",
             "zero.key": "all-zero", "missing.key": "cannot read"}
    for name, reason in cases.items():
        cfg = signed_mission(tmp_path, "bad", name)
        for cmd in (["run", "--id", "0", "--mavlink", "udpin:127.0.0.1:1"],
                    ["provision-signing", "--id", "0", "--mavlink", "udpin:127.0.0.1:1"]):
            assert main([*cmd, "--config", str(cfg)]) == 2, (name, cmd)
            err = capsys.readouterr().err
            assert "vehicles[0].signing_key_file" in err and reason in err, err
        assert main(["check-config", str(cfg)]) == 2
        assert reason in capsys.readouterr().err
    # the real process: exit code 2, the reason on stderr
    done = agent_cli("run", "--id", "0", "--mavlink", "udpin:127.0.0.1:1", "--config",
                     str(signed_mission(tmp_path, "bad", "short.key")), timeout=60)
    assert done.returncode == 2 and "64 hexadecimal digits" in done.stderr, done.stderr
    # msgspec: an empty name is refused at load, with the key path
    cfg = signed_mission(tmp_path, "bad", "")
    with pytest.raises(ConfigError, match="signing_key_file"):
        load_config(cfg)
    # a key readable by others: accepted with a warning
    key_file(tmp_path).chmod(0o644)
    cfg = signed_mission(tmp_path, "bad", "vehicle0.key")
    loaded = load_config(cfg)
    warnings: list[str] = []
    assert vehicle_signing_key(loaded, loaded.vehicle(0), cfg, warn=warnings.append) == KEY
    assert len(warnings) == 1 and "readable by others" in warnings[0]
    assert vehicle_signing_key(loaded, loaded.vehicle(1), cfg) is None


# ------------------------------------------------------------------ the storm

FORGED = 100_000
PER_DATAGRAM = 40
BARRIER_EVERY = 25


def _stateful(rng: random.Random) -> mav.MAVLink_message:
    """Requests that would change the vehicle's state (or be answered) if accepted."""
    return rng.choice([
        mav.MAVLink_command_long_message(1, 1, 176, 0, 1, GUIDED, 0, 0, 0, 0, 0),
        mav.MAVLink_command_long_message(1, 1, 176, 0, 1, 11, 0, 0, 0, 0, 0),  # RTL
        mav.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),  # disarm
        mav.MAVLink_command_long_message(1, 1, 178, 0, 0, 15, -1, 0, 0, 0, 0),  # speed
        mav.MAVLink_command_long_message(1, 1, CMD_REQUEST_MESSAGE, 0, AUTOPILOT_VERSION,
                                         0, 0, 0, 0, 0, 0),
        mav.MAVLink_set_mode_message(1, 1, 11),
        mav.MAVLink_param_set_message(1, 1, b"TKOFF_ALT", 1500.0, 9),
        mav.MAVLink_param_request_read_message(1, 1, b"TKOFF_ALT", -1),
        mav.MAVLink_timesync_message(0, rng.randrange(1, 2**62)),
        mav.MAVLink_set_position_target_global_int_message(
            0, 1, 1, 6, 0b0000_1111_1111_1000, 473977420, 85455940, 150.0, *[0.0] * 8),
    ])


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_forged_replayed_and_mis_signed_storm_is_refused_entirely(tmp_path: Path) -> None:
    rng = random.Random(11)
    store_dir = tmp_path / "keys"
    store_dir.mkdir()
    write_store(store_dir, 1, KEY, now_ts())
    port = free_port_block(1)
    with sim_process(["--vehicles", "1", "--mavlink", f"udpin:127.0.0.1:{port}",
                      "--personality", "ardupilot-plane", "--init",
                      str(airborne_plane(tmp_path)), "--signing-dir", str(store_dir)]) as sim, \
            Client(remote=("127.0.0.1", port)) as client:
        good = signer(KEY, link_id=3)
        client.mav = good
        # captured: a signed switch to GUIDED, then the way back to LOITER (newer)
        to_guided = packed(mav.MAVLink_command_long_message(1, 1, 176, 0, 1, GUIDED, 0, 0,
                                                            0, 0, 0), good)
        client.send_raw(to_guided)
        client.wait_for("HEARTBEAT", lambda m: m.get_srcSystem() == 1 and
                        m.custom_mode == GUIDED, 5.0)
        client.send(mav.MAVLink_command_long_message(1, 1, 176, 0, 1, LOITER, 0, 0, 0, 0, 0))
        client.wait_for("HEARTBEAT", lambda m: m.get_srcSystem() == 1 and
                        m.custom_mode == LOITER, 5.0)
        captured = [to_guided] + [packed(_stateful(rng), good) for _ in range(50)]
        # (the other 50 were never delivered, but newer frames of the stream follow, so
        #  every one of them is older than the stream's last timestamp: a replay too)
        before = client.param_set("TKOFF_ALT", 1500.0)
        client.poll(0.5)
        client.clear()
        wrong = [signer(bytes(rng.randbytes(32)), link_id=3) for _ in range(8)]
        new_streams = [signer(KEY, link_id=100 + i, sysid=rng.randrange(1, 255),
                              timestamp=now_ts() - rng.randrange(61, 10**5) * sig.UNITS_PER_S)
                       for i in range(8)]
        plain = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        sent = 0
        datagrams = 0
        while sent < FORGED:
            frames = []
            for _ in range(min(PER_DATAGRAM, FORGED - sent)):
                kind = rng.randrange(5)
                if kind == 0:  # replay of a captured signed frame
                    frames.append(rng.choice(captured))
                elif kind == 1:  # signed with a wrong key (a fresh timestamp)
                    frames.append(packed(_stateful(rng), rng.choice(wrong)))
                elif kind == 2:  # unsigned
                    frames.append(packed(_stateful(rng), plain))
                elif kind == 3:  # the right key, a new stream > 60 s old
                    frames.append(packed(_stateful(rng), rng.choice(new_streams)))
                else:  # a good frame whose signature or timestamp bytes were changed
                    b = bytearray(packed(_stateful(rng), signer(KEY, link_id=3,
                                                                timestamp=now_ts() + 10**9)))
                    b[-rng.randrange(1, 13)] ^= 1 << rng.randrange(8)
                    frames.append(bytes(b))
                sent += 1
            client.send_raw(b"".join(frames))
            datagrams += 1
            if datagrams % BARRIER_EVERY == 0:  # a signed round trip paces the storm
                ts1 = rng.randrange(1, 2**62)
                client.send(mav.MAVLink_timesync_message(0, ts1))
                client.wait_for("TIMESYNC", lambda m, t=ts1: m.ts1 == t, 10.0)
        client.send(mav.MAVLink_timesync_message(0, 42))
        client.wait_for("TIMESYNC", lambda m: m.ts1 == 42, 10.0)
        answered = [m.get_type() for m in client.received
                    if m.get_type() in ("COMMAND_ACK", "PARAM_VALUE", "AUTOPILOT_VERSION")]
        assert answered == [], f"forged frames were answered: {answered[:10]}"
        timesyncs = [m for m in client.received if m.get_type() == "TIMESYNC"]
        assert len(timesyncs) == datagrams // BARRIER_EVERY + 1  # none of the forged ones
        hb = heartbeat_of(client)
        assert hb.custom_mode == LOITER and hb.base_mode & 128  # still armed, loitering
        gpi = client.wait_for("GLOBAL_POSITION_INT", lambda m: m.get_srcSystem() == 1, 5.0)
        assert abs(gpi.relative_alt / 1000.0 - 100.0) < 5.0
        assert client.param_set("TKOFF_ALT", 1500.0) == before
    counts = report(sim.stderr)
    assert sum(counts.values()) == FORGED, counts  # every forged frame refused: 0 accepted
    assert min(counts[r] for r in ("bad_signature", "replay", "old_timestamp",
                                   "unsigned")) > FORGED // 10, counts
