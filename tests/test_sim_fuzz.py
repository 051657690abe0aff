"""Fuzz: >= 10^5 random and mutated MAVLink frames at a simulated vehicle.

Two identical vehicles fly side by side, each on its own endpoint; only vehicle 1 is
fuzzed. Afterwards both must still be flying, vehicle 1 must still answer, and its
state must be bit-for-bit the state of the untouched twin: same positions at the same
simulated times, same mode and arming, same parameters. Frames with a valid CRC are
random payloads of every message type of the dialect, plus commands, setpoints, mode
and parameter requests addressed to it with NaN / infinite / out-of-range values;
invalid ones are those frames mutated (bytes flipped, truncated, lengths and ids
changed) and raw garbage, many frames per datagram. Stateful requests (COMMAND_LONG /
COMMAND_INT / SET_POSITION_TARGET_* / PARAM_SET / SET_MODE) are also decoded and
re-packed with NaN / infinite / huge values, valid CRC, addressed to the vehicle.

A second storm hits an ArduPlane-personality vehicle in GUIDED, where well-formed
in-range requests would change its state: it must stay in GUIDED on its loiter circle at
cruise speed and altitude with the same parameters.
"""

from __future__ import annotations

import copy
import math
import random
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.personality import PERSONALITIES, TIGHT_CIRCLE_FACTOR, personality
from tests.sim_fixtures import Client, client_block, sim_process, write_init

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

FRAMES = 100_000
PER_DATAGRAM = 40
BARRIER_EVERY = 25  # datagrams between TIMESYNC round trips
INF, NAN = math.inf, math.nan

# Message types that change the vehicle's state when addressed to it with valid values.
STATEFUL = {"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "REQUEST_DATA_STREAM",
            "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
            "SET_ATTITUDE_TARGET"}
STATEFUL_IDS = {mid for mid, cls in mav.mavlink_map.items() if cls.msgname in STATEFUL}


def _frame(rng: random.Random, msgid: int, payload: bytes, sysid: int) -> bytes:
    """A MAVLink 2 frame with a valid CRC for an arbitrary payload."""
    header = bytes([0xFD, len(payload), 0, 0, rng.randrange(256), sysid, rng.randrange(256),
                    msgid & 0xFF, (msgid >> 8) & 0xFF, (msgid >> 16) & 0xFF])
    crc = mav.x25crc(header[1:] + payload)
    crc.accumulate(bytes([mav.mavlink_map[msgid].crc_extra]))
    return header + payload + crc.crc.to_bytes(2, "little")


def _random_valid(rng: random.Random, ids: list[int]) -> bytes:
    """Random payload of a random message type, valid CRC, never a stateful message
    addressed to vehicle 1 (or broadcast)."""
    decoder = mav.MAVLink(None)
    decoder.robust_parsing = True
    while True:
        msgid = rng.choice(ids)
        size = mav.mavlink_map[msgid].unpacker.size
        payload = rng.randbytes(rng.randint(1, size)).rstrip(b"\0") or b"\x01"
        frame = _frame(rng, msgid, payload, rng.randrange(256))
        if msgid in STATEFUL_IDS:
            msgs = decoder.parse_buffer(frame) or []
            if any(getattr(m, "target_system", 99) in (0, 1) for m in msgs):
                continue
        return frame


def _bad_values(packer: mav.MAVLink, rng: random.Random, plane: bool = False) -> bytes:
    """Valid frames addressed to vehicle 1 whose values must be refused or ignored (by
    the PX4 personality in Hold, or with ``plane`` by the ArduPlane one in GUIDED)."""
    bad = rng.choice([NAN, INF, -INF, 1e30, -1e30])
    msgs = [
        mav.MAVLink_command_long_message(1, 1, 176, 0, NAN, NAN, NAN, NAN, NAN, NAN, NAN),
        mav.MAVLink_command_long_message(1, 1, 176, 0, 1, bad, 0, 0, 0, 0, 0),
        mav.MAVLink_command_long_message(1, 1, 176, 0, 0, 6, 0, 0, 0, 0, 0),  # no custom flag
        # PX4: OFFBOARD without a stream; ArduPlane: an unknown mode
        mav.MAVLink_command_long_message(1, 1, 176, 0, 129, 99 if plane else 6, 0, 0, 0, 0, 0),
        mav.MAVLink_command_long_message(1, 1, 400, 0, bad, 0, 0, 0, 0, 0, 0),
        mav.MAVLink_command_long_message(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0),  # disarm in air
        mav.MAVLink_command_long_message(1, 1, 400, 0, 2, 0, 0, 0, 0, 0, 0),
        # ArduPlane: NAV_TAKEOFF is for quadplanes (FAILED); PX4 would switch modes
        mav.MAVLink_command_long_message(1, 1, 22 if plane else 176, 0, 0, 0, 0, 0, 0, 0, 100),
        # DO_CHANGE_SPEED: ArduPlane refuses it; PX4's navigator ACCEPTS any value (and
        # flies a huge one at FW_AIRSPD_MAX): a valid request there, so not sent to PX4
        mav.MAVLink_command_long_message(1, 1, 178 if plane else 176, 0, 0, bad, 0, 0, 0, 0,
                                         0),
        mav.MAVLink_command_long_message(1, 1, 192, 0, -1, 0, 0, 0, bad, bad, 100),
        # PX4: unsupported; ArduPlane: above AIRSPEED_MAX (FAILED)
        mav.MAVLink_command_long_message(1, 1, 43000, 0, 0, 5000 if plane else 120, 0, 0, 0, 0,
                                         0),
        mav.MAVLink_command_long_message(1, 1, 511, 0, bad, 1000, 0, 0, 0, 0, 0),
        # a valid interval whose reserved params are refused: ArduPlane 4.6+ DENIES a NaN
        # param3 (real 4.7 SITL aborts on it), PX4 1.16 FAILS a non-zero finite one
        mav.MAVLink_command_long_message(1, 1, 511, 0, 30, 1000, NAN if plane else 1.0,
                                         NAN, NAN, NAN, NAN if plane else 3.0),
        mav.MAVLink_command_long_message(1, 1, rng.randrange(60000, 65535), 0, *[bad] * 7),
        mav.MAVLink_command_int_message(1, 1, 99, 192, 0, 0, 0, 0, 0, 0, 2**31 - 1, -2**31,
                                        bad),
        mav.MAVLink_set_mode_message(1, 1, 0xDEADBEEF),
        # PARAM_SET: no range checks (real autopilots store any finite value), but NaN and
        # infinities are dropped
        mav.MAVLink_param_set_message(1, 1, b"SIM_C1", rng.choice([NAN, INF, -INF]), 9),
        mav.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9),
        mav.MAVLink_param_set_message(1, 1, bytes(rng.randbytes(16)), 1.0, 9),
        mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 3527, 0, 0, 0, bad, 1.0, 0, 0, 0, 0, 0, 0),
        mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0, bad, 0, 0, 0, 0, 0, bad, 0, 0, 0, 0),
        mav.MAVLink_set_position_target_global_int_message(
            0, 1, 1, 5, 0, 2**31 - 1, 2**31 - 1, bad, 0, 0, 0, 0, 0, 0, 0, 0),
        mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 77, 3527, 0, 0, 0, 10, 0, 0, 0, 0, 0, 0, 0),  # unsupported frame
        # a quaternion that is no rotation (non-finite or zero): ignored
        mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, [rng.choice([NAN, INF, -INF]),
                                                             0.0, 0.0, 0.0], 0, 0, 0, 0.5),
        mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, [0.0] * 4, 0, 0, 0, 0.5),
    ]
    msg = rng.choice(msgs)
    buf = bytes(msg.pack(packer))
    packer.seq = (packer.seq + 1) % 256
    return buf


HUGE = (INF, -INF, 1e30, -1e30, 3.4e38, -3.4e38, 1e12)
"""Values out of every range a request could need (unlike NaN, never "unused")."""

BASE_STATEFUL = [
    mav.MAVLink_command_long_message(1, 1, c, 0, 0, 0, 0, 0, 0, 0, 0)
    for c in (176, 400, 22, 178, 192, 511, 43000, 43001, 43002)
] + [
    mav.MAVLink_command_int_message(1, 1, 6, c, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    for c in (192, 43000, 43001, 43002, 178)
] + [
    mav.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0, *[0.0] * 11),
    mav.MAVLink_set_position_target_global_int_message(0, 1, 1, 6, 0, 0, 0, *[0.0] * 9),
    mav.MAVLink_param_set_message(1, 1, b"SIM_C1", 1.0, 9),
    mav.MAVLink_set_mode_message(1, 1, 0),
]
"""Stateful requests addressed to vehicle 1, to be re-packed with mutated values."""

def _repacked(packer: mav.MAVLink, rng: random.Random, params: list[bytes],
              plane: bool = False) -> bytes:
    """A decoded stateful message, its values replaced by NaN / infinite / huge ones,
    addressed to vehicle 1 (or broadcast), packed with a valid CRC.

    Every field a request needs is out of range (NaN only where a value may be unused),
    so none of them may change the vehicle's state."""
    base = rng.choice(BASE_STATEFUL)
    while not plane and base.get_type() in ("COMMAND_LONG", "COMMAND_INT") and \
            base.command in (22, 178):
        # PX4 commander takes NAV_TAKEOFF with a non-finite altitude as "the default" and
        # switches to AUTO.TAKEOFF; navigator accepts any DO_CHANGE_SPEED: valid requests
        # there, not bad ones
        base = rng.choice(BASE_STATEFUL)
    msg = copy.copy(base)
    kind = msg.get_type()
    if hasattr(msg, "target_system"):
        msg.target_system = rng.choice([0, 1])
    if kind in ("COMMAND_LONG", "COMMAND_INT"):
        for i in range(1, 8):
            if hasattr(msg, f"param{i}"):
                setattr(msg, f"param{i}", rng.choice(HUGE + (NAN,) if i in (3, 4) else HUGE))
        if kind == "COMMAND_INT":
            msg.x = rng.choice([2**31 - 1, -2**31])
            msg.y = rng.choice([2**31 - 1, -2**31])
            msg.z = rng.choice(HUGE)
            msg.frame = rng.choice([0, 3, 5, 6, 11, rng.randrange(256)])
        msg.confirmation = rng.randrange(256)
    elif kind.startswith("SET_POSITION_TARGET"):
        for f in ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate"):
            if hasattr(msg, f):
                setattr(msg, f, rng.choice(HUGE + (NAN,)))
        if kind.endswith("GLOBAL_INT"):
            msg.lat_int = rng.choice([2**31 - 1, -2**31])
            msg.lon_int = rng.choice([2**31 - 1, -2**31])
            msg.alt = rng.choice(HUGE)
        msg.type_mask = rng.choice([0, 3527, 3576, 0xFFFF, rng.randrange(65536)])
        msg.coordinate_frame = rng.choice([1, 6, 7, 8, 12, rng.randrange(256)])
    elif kind == "PARAM_SET":  # non-finite values are dropped; any finite one is stored
        # (no range checks), and for PX4 an INT32 (type 6) carries any int bytewise
        ptype = rng.choice([t for t in range(256) if t != 6])
        msg = mav.MAVLink_param_set_message(rng.choice([0, 1]), 1, rng.choice(params),
                                            rng.choice((INF, -INF, NAN)), ptype)
    elif kind == "SET_MODE":  # a custom mode neither autopilot has
        msg.base_mode = rng.randrange(256) | 1  # custom flag (else PX4 maps the base mode)
        while any(personality(n).mode_from_custom(msg.custom_mode) for n in PERSONALITIES) \
                or personality("px4").mode_from_do_set_mode(
                    1, (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF):
            msg.custom_mode = rng.randrange(2**32)
    buf = bytes(msg.pack(packer))
    packer.seq = (packer.seq + 1) % 256
    return buf


def _mutate(rng: random.Random, frame: bytes) -> bytes:
    b = bytearray(frame)
    op = rng.randrange(6)
    if op == 0:  # flip bytes (CRC now wrong)
        for _ in range(rng.randint(1, 3)):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    elif op == 1:  # truncate
        del b[rng.randint(1, max(1, len(b) - 1)):]
    elif op == 2:  # wrong length byte
        b[1] = rng.randrange(256)
    elif op == 3:  # wrong message id
        b[7] = rng.randrange(256)
        b[8] = rng.randrange(256)
    elif op == 4:  # signed / unknown incompat flags
        b[2] = rng.choice([1, 2, 0x80, 0xFF])
    else:  # garbage inserted inside
        i = rng.randrange(len(b))
        b[i:i] = rng.randbytes(rng.randint(1, 8))
    return bytes(b)


def _garbage(rng: random.Random) -> bytes:
    data = bytearray(rng.randbytes(rng.randint(1, 60)))
    for _ in range(rng.randint(0, 3)):
        data[rng.randrange(len(data))] = rng.choice([0xFD, 0xFE])
    return bytes(data)


def _positions(c: Client) -> dict[int, tuple[float, ...]]:
    return {m.time_boot_ms: (m.x, m.y, m.z, m.vx, m.vy, m.vz) for m in c.received
            if m.get_type() == "LOCAL_POSITION_NED"}


def _params(c: Client, sysid: int) -> dict[str, float]:
    c.clear()
    c.send(mav.MAVLink_param_request_list_message(sysid, 1))
    first = c.wait_for("PARAM_VALUE")
    out = {first.param_id: first.param_value}
    while len(out) < first.param_count:
        m = c.wait_for("PARAM_VALUE")
        out[m.param_id] = m.param_value
    return out


def _storm(fuzzed: Client, rng: random.Random, frames: int, params: list[bytes],
           plane: bool = False) -> int:
    """Send ``frames`` fuzz frames to the vehicle behind ``fuzzed``; return datagrams."""
    ids = sorted(mav.mavlink_map)
    packer = mav.MAVLink(None, srcSystem=250, srcComponent=190)
    sent = datagrams = 0
    pool: list[bytes] = []
    while sent < frames:
        parts = []
        for _ in range(PER_DATAGRAM):
            kind = rng.random()
            if kind < 0.30 or not pool:
                f = _random_valid(rng, ids)
                pool.append(f)
            elif kind < 0.38:
                f = _bad_values(packer, rng, plane)
            elif kind < 0.50:  # stateful messages re-packed with bad values, valid CRC
                f = _repacked(packer, rng, params, plane)
                if rng.random() < 0.5:
                    pool.append(f)
            elif kind < 0.87:
                f = _mutate(rng, rng.choice(pool))
            else:
                f = _garbage(rng)
            parts.append(f)
        if len(pool) > 2000:
            del pool[:1000]
        fuzzed.send_raw(b"".join(parts))
        sent += len(parts)
        datagrams += 1
        if datagrams % BARRIER_EVERY == 0:  # it keeps answering, and we do not flood
            ts = datagrams
            fuzzed.send(mav.MAVLink_timesync_message(0, ts))
            fuzzed.wait_for("TIMESYNC", lambda m, ts=ts: m.ts1 == ts and m.tc1 > 0, 10)
    return datagrams


def _no_command_accepted(c: Client) -> None:
    """No request was ACCEPTED — except DO_SET_MODE (and SET_MODE) naming no mode: PX4's
    commander ACCEPTS those and changes nothing (TRANSITION_NOT_CHANGED), which the twin
    comparison checks."""
    acks = [m for m in c.received if m.get_type() == "COMMAND_ACK" and m.get_srcSystem() == 1]
    assert len(acks) > 100
    accepted = [a for a in acks if a.result == mav.MAV_RESULT_ACCEPTED and a.command != 176]
    assert not accepted, [str(a) for a in accepted[:5]]


def _answers_param_read(c: Client, name: str, sysid: int = 1) -> float:
    c.clear()
    c.send(mav.MAVLink_param_request_read_message(sysid, 1, name.encode(), -1))
    return float(c.wait_for("PARAM_VALUE", lambda m: m.param_id == name).param_value)


def test_fuzzed_vehicle_keeps_flying_answering_and_matches_its_untouched_twin(
        tmp_path) -> None:  # type: ignore[no-untyped-def]
    twin = {"position_m": [0, 0, 300], "speed_m_s": 100, "chi_rad": 0.5}
    init = write_init(tmp_path / "twins.json", [twin, twin])
    rng = random.Random(20240607)
    fuzzed, control = client_block(2)  # bound before the simulator sends there
    with fuzzed, control, sim_process(["--init", str(init), "--log-level", "INFO",
                                       "--mavlink", f"udpout:127.0.0.1:{fuzzed.port}"]) as sim:
        for c, sysid in ((fuzzed, 1), (control, 2)):
            c.wait_for("HEARTBEAT")
            # LOCAL_POSITION_NED at every step (100 Hz), so both report the same instants
            assert c.command_long(511, 32, 10_000, target=sysid) == mav.MAV_RESULT_ACCEPTED
        params = [n.encode() for n in _params(control, 2)]
        fuzzed.clear()
        t0 = time.monotonic()
        datagrams = _storm(fuzzed, rng, FRAMES, params)
        sent = datagrams * PER_DATAGRAM
        fuzz_s = time.monotonic() - t0
        assert sent >= FRAMES
        fuzzed.poll(0.5)
        control.poll(0.5)
        # no command was accepted during the fuzz (all were invalid or not for it)
        _no_command_accepted(fuzzed)
        # still flying at cruise, in Hold, armed, answering
        fuzzed.clear()
        control.clear()
        fuzzed.poll(1.0)
        control.poll(0.2)
        hb_f = fuzzed.wait_for("HEARTBEAT")
        hb_c = control.wait_for("HEARTBEAT")
        assert (hb_f.custom_mode, hb_f.base_mode, hb_f.system_status) == \
            (hb_c.custom_mode, hb_c.base_mode, hb_c.system_status)
        assert hb_f.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert fuzzed.command_long(512, 148) == mav.MAV_RESULT_ACCEPTED
        # the same state as the twin, bit for bit, at the same simulated instants
        pf, pc = _positions(fuzzed), _positions(control)
        common = sorted(set(pf) & set(pc))
        assert len(common) > 20
        for t in common:
            assert pf[t] == pc[t], f"fuzzed vehicle diverged at t = {t} ms"
        last = pf[common[-1]]
        assert math.hypot(last[3], last[4]) == pytest.approx(100.0, abs=0.5)
        assert _params(fuzzed, 1) == _params(control, 2)
        assert _answers_param_read(fuzzed, "SIM_C1") == _answers_param_read(control, "SIM_C1", 2)
    # logged once per kind, not once per frame
    assert 0 < sim.stderr.count("logged once") < 400, sim.stderr[-2000:]
    assert "Traceback" not in sim.stderr
    print(f"{sent} frames in {datagrams} datagrams, {fuzz_s:.1f} s")


PLANE_FRAMES = 30_000


def test_fuzzed_arduplane_in_guided_keeps_its_guided_state(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """ArduPlane in GUIDED, where valid commands and setpoints would change the state:
    the storm (with stateful requests re-packed with NaN / infinite / huge values) must
    change nothing: still GUIDED and armed, loitering around the same guided point at
    cruise speed and altitude, no override taken, the same parameters, still answering."""
    init = write_init(tmp_path / "plane.json", [
        {"position_m": [0, 0, 300], "speed_m_s": 100, "chi_rad": 0.5}])
    rng = random.Random(4242)
    with Client() as fuzzed, sim_process(["--init", str(init), "--personality",
                                          "ardupilot-plane", "--log-level", "INFO",
                                          "--mavlink", f"udpout:127.0.0.1:{fuzzed.port}"]
                                         ) as sim:
        fuzzed.wait_for("HEARTBEAT")
        # param3 0: ArduPlane 4.6+ DENIES any other response target (NaN too)
        assert fuzzed.command_long(511, 33, 50_000, 0, 0, 0, 0, 0) == mav.MAV_RESULT_ACCEPTED
        assert fuzzed.command_long(176, 1, 15) == mav.MAV_RESULT_ACCEPTED  # GUIDED
        fuzzed.wait_for("HEARTBEAT", lambda m: m.custom_mode == 15)
        before = _params(fuzzed, 1)
        # the circle flown: WP_LOITER_RAD, but never tighter than the airframe can turn
        # (TIGHT_CIRCLE_FACTOR v / chi_rate_max, 100 m/s here)
        radius = max(before["WP_LOITER_RAD"], TIGHT_CIRCLE_FACTOR * 100.0
                     / math.radians(before["SIM_TURN_RATE"]))
        fuzzed.clear()
        start = fuzzed.wait_for("GLOBAL_POSITION_INT")
        t0 = time.monotonic()
        datagrams = _storm(fuzzed, rng, PLANE_FRAMES, [n.encode() for n in before],
                           plane=True)
        fuzz_s = time.monotonic() - t0
        fuzzed.poll(0.5)
        _no_command_accepted(fuzzed)
        track = [m for m in fuzzed.received if m.get_type() == "GLOBAL_POSITION_INT"
                 and m.get_srcSystem() == 1]
        assert track[-1].time_boot_ms - start.time_boot_ms > 2_000
        hb = fuzzed.wait_for("HEARTBEAT")
        assert hb.custom_mode == 15 and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        # still on the loiter circle around the guided point: never further than its
        # diameter from where the storm began, at cruise speed and the same altitude
        lat0 = math.radians(start.lat / 1e7)
        for m in track:
            dn = (m.lat - start.lat) / 1e7 * 111_320.0
            de = (m.lon - start.lon) / 1e7 * 111_320.0 * math.cos(lat0)
            assert math.hypot(dn, de) <= 2 * radius + 50.0, m
            assert m.relative_alt / 1000 == pytest.approx(300.0, abs=2.0)
            assert math.hypot(m.vx, m.vy) / 100 == pytest.approx(100.0, abs=1.0)
        courses = {round(math.degrees(math.atan2(m.vy, m.vx))) % 360 for m in track}
        assert len(courses) > 30  # still turning on the circle, no heading override
        assert _params(fuzzed, 1) == before
        assert _answers_param_read(fuzzed, "AIRSPEED_CRUISE") == before["AIRSPEED_CRUISE"]
        # and still obeys a valid command
        assert fuzzed.command_long(512, 148) == mav.MAV_RESULT_ACCEPTED
    assert "Traceback" not in sim.stderr
    print(f"{datagrams * PER_DATAGRAM} frames in {datagrams} datagrams, {fuzz_s:.1f} s")
