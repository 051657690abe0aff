"""Endpoint URLs and framing, initial states, and the server loop in-process."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle import dynamics
from sim_vehicle.endpoint import EndpointError, EndpointUrl, parse_datagram
from sim_vehicle.personality import SimError
from sim_vehicle.scenario import PAPER_TABLE_1, load_init, paper_init, resolve_init
from sim_vehicle.server import Server, ServerConfig
from tests.sim_fixtures import free_port_block


def test_endpoint_urls() -> None:
    u = EndpointUrl.parse("udpout:127.0.0.1:14540")
    assert (u.kind, u.host, u.port) == ("udpout", "127.0.0.1", 14540)
    assert u.for_vehicle(4).port == 14544
    assert EndpointUrl.parse("tcpin::5760").host == "0.0.0.0"
    for bad in ("udp:1.2.3.4:5", "udpin:host", "tcpin:h:port", "udpout:h:70000"):
        with pytest.raises(EndpointError, match="bad MAVLink URL"):
            EndpointUrl.parse(bad)
    with pytest.raises(EndpointError):
        EndpointUrl.parse("udpin:h:65535").for_vehicle(1)


def test_each_datagram_is_parsed_on_its_own() -> None:
    m = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = bytes(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(m))
    # a truncated frame must not swallow the next datagram's frame
    assert [x.get_type() for x in parse_datagram(frame[:7])] in ([], ["BAD_DATA"])
    assert [x.get_type() for x in parse_datagram(frame)] == ["HEARTBEAT"]
    # garbage, a bad CRC and a good frame in one datagram: the good one survives
    bad_crc = frame[:-1] + bytes([frame[-1] ^ 0xFF])
    kinds = [x.get_type() for x in parse_datagram(b"\x00\x13garbage" + bad_crc + frame)]
    assert kinds.count("HEARTBEAT") == 1 and "BAD_DATA" in kinds


def test_paper_init_is_table_1() -> None:
    inits = paper_init()
    assert len(inits) == 5 and all(v.airborne for v in inits)
    assert inits[3].position_enu_m == (50.0, 30.0, 140.0)
    assert (inits[3].speed_m_s, inits[3].gamma_rad, inits[3].chi_rad) == (110.0, -0.02, 0.15)
    assert inits[4].chi_rad == -0.2 and inits[2].gamma_rad == 0.01


def test_init_files_are_validated(tmp_path) -> None:  # type: ignore[no-untyped-def]
    def write(obj: object) -> object:
        p = tmp_path / "init.json"
        p.write_text(json.dumps(obj))
        return p

    good = write({"vehicles": [{"position_m": [1, 2, 3], "airframe": {"v_min_m_s": 10.0},
                                "cruise_m_s": 25, "params": {"SIM_C1": 2}}]})
    (v,) = load_init(good)  # type: ignore[arg-type]
    assert v.speed_m_s == 25 and v.airframe.v_min_m_s == 10.0 and v.params == {"SIM_C1": 2.0}
    for bad, match in (
        ({"vehicles": [{"position_m": [1, 2, 3], "colour": "red"}]}, "unknown keys"),
        ({"vehicles": [{"position_m": [1, 2]}]}, "position_m"),
        ({"vehicles": [{"position_m": [1, 2, 3], "speed_m_s": 500}]}, "speed band"),
        ({"vehicles": [{"position_m": [1, 2, 3], "airframe": {"v_min": 1}}]}, "airframe"),
        ({"vehicles": []}, "at least one"),
        ({"vehicles": [{"position_m": [1, 2, 3], "airframe": {"v_min_m_s": 500.0}}]},
         "speed band"),
    ):
        with pytest.raises(SimError, match=match):
            load_init(write(bad))  # type: ignore[arg-type]
    with pytest.raises(SimError, match="defines only 5"):
        resolve_init("paper", 6)
    assert len(resolve_init(None, 3)) == 3 and not resolve_init(None, 3)[0].airborne


def _server(port: int, **kw: object) -> Server:
    cfg = ServerConfig(url=EndpointUrl("udpout", "127.0.0.1", port), speedup=math.inf, **kw)  # type: ignore[arg-type]
    return Server(cfg, paper_init())


def test_server_steps_all_vehicles_with_the_dynamics_and_is_deterministic() -> None:
    base = free_port_block(5)
    a, b = _server(base, seed=1), _server(base, seed=2)
    try:
        a.run(lambda: False, until_s=3.0)
        b.run(lambda: False, until_s=3.0)
        assert a.ticks == b.ticks == 300
        np.testing.assert_array_equal(a.x, b.x)  # telemetry phases differ, flight does not
        # straight-line check of eq. (1)-(3): with the commands each autopilot gave, one
        # more server step equals dynamics.step on the whole fleet
        x0 = a.x.copy()
        a.tick()
        np.testing.assert_array_equal(a.x, dynamics.step(x0, a.vc, a.fleet, 0.01))
        # every vehicle is loitering at its table-1 altitude and speed band
        for row, (pos, *_rest) in zip(a.x, PAPER_TABLE_1, strict=True):
            assert row[2] == pytest.approx(pos[2], abs=1.0)
            assert 40.0 <= row[3] <= 160.0
    finally:
        a.close()
        b.close()


def test_time_in_messages_is_simulated_time() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))  # bound before the server sends there
    port = rx.getsockname()[1]
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    rx.settimeout(0.5)
    server = Server(ServerConfig(url=EndpointUrl("udpout", "127.0.0.1", port),
                                 speedup=math.inf), paper_init()[:1])
    try:
        server.run(lambda: False, until_s=2.0)
        times = []
        parser = mav.MAVLink(None)
        while True:
            try:
                data = rx.recv(65535)
            except TimeoutError:
                break
            times += [m.time_boot_ms for m in parser.parse_buffer(data) or []
                      if m.get_type() == "GLOBAL_POSITION_INT"]
        assert len(times) == pytest.approx(100, abs=2)  # 50 Hz for 2 s simulated
        assert max(times) == pytest.approx(2000, abs=20)
        assert np.all(np.diff(times) == 20)
    finally:
        server.close()
        rx.close()


def test_bench_command_runs(tmp_path: Path) -> None:
    report = tmp_path / "bench.json"
    out = subprocess.run([sys.executable, "-m", "sim_vehicle", "bench", "--vehicles", "2,5",
                          "--seconds", "0.5", "--realtime", "0", "--json", str(report)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "real-time capacity of one core" in out.stdout
    rows = [line.split() for line in out.stdout.splitlines() if line.split()[:1] == ["5"]]
    # a sanity check only: the real-time factor measures the machine (and whatever else
    # runs on its two cores), not the simulator; here 5 vehicles run ~10x real time
    assert rows and float(rows[0][3]) > 0.2
    data = json.loads(report.read_text())
    assert [r["vehicles"] for r in data["free_runs"]] == [2, 5]
    assert data["free_runs"][1]["realtime_factor"] > 0.2
    assert data["realtime_run"] is None


def test_pure_modules_import_no_adapters() -> None:
    code = ("import sys, sim_vehicle.personality, sim_vehicle.scenario; "
            "bad = {'pymavlink', 'pymap3d', 'socket', 'selectors', 'mavsdk'} & set(sys.modules);"
            "assert not bad, bad")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr


def test_a_raising_handler_is_logged_and_the_link_goes_on(caplog) -> None:  # type: ignore[no-untyped-def]
    port = free_port_block(1)
    server = Server(ServerConfig(url=EndpointUrl("udpin", "127.0.0.1", port),
                                 speedup=math.inf), paper_init()[:1])
    try:
        link = server.links[0]

        def boom(msg: object, now: float) -> None:
            raise RuntimeError("handler bug")

        link._handlers["TIMESYNC"] = boom
        m = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        frames = b"".join(bytes(x.pack(m)) for x in (
            mav.MAVLink_timesync_message(0, 1), mav.MAVLink_timesync_message(0, 2),
            mav.MAVLink_param_request_read_message(1, 1, b"SIM_C1", -1),
            mav.MAVLink_command_long_message(1, 1, 31337, 0, *[math.nan] * 7),
            mav.MAVLink_command_long_message(9, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)))
        link.endpoint.inbox.extend(parse_datagram(frames))
        with caplog.at_level("WARNING"):
            link.receive(0.0)
        assert link.handler_errors == 2 and link.handled == 2 and link.other_system == 1
        assert sum("handler of TIMESYNC raised" in r.message for r in caplog.records) == 1
        out = [x.get_type() for x in link._out]
        assert out == ["PARAM_VALUE", "COMMAND_ACK"]
        assert link._out[1].result == mav.MAV_RESULT_UNSUPPORTED
    finally:
        server.close()


def test_a_taken_port_is_a_clear_error() -> None:
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    try:
        with pytest.raises(EndpointError, match="Address already in use"):
            Server(ServerConfig(url=EndpointUrl("udpin", "127.0.0.1", port)), paper_init())
    finally:
        taken.close()
