"""The wire schema (agent/wire.py): round trips, golden bytes, validation, fuzzing."""

from __future__ import annotations

import json
import math
from typing import Any

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent import wire
from agent.formation import REF_DIM, shape_offsets
from agent.topology import Topology

PAPER_A = [[0, 0, 0, 1], [1, 0, 0, 1], [1, 0, 0, 1], [0, 1, 1, 0]]


def state(**kw: Any) -> wire.VehicleState:
    fields: dict[str, Any] = dict(
        vehicle_id=1, time_s=12.5, seq=3, position_enu_m=(1.0, 2.0, 3.0),
        velocity_enu_m_s=(100.0, 0.0, 0.0), acceleration_enu_m_s2=(0.0, 0.0, 0.0),
        v_g_m_s=100.0, gamma_rad=0.0, chi_rad=0.0, mode="OFFBOARD", armed=True)
    fields.update(kw)
    return wire.build(wire.VehicleState, **fields)


def rho(**kw: Any) -> wire.LeaderReference:
    fields: dict[str, Any] = dict(
        vehicle_id=0, source="leader", time_s=1.0, leader_time_s=1.0, seq=7, plan_id=2,
        position_enu_m=(50.0, 50.0, 150.0), velocity_enu_m_s=(100.0, 0.0, 0.0),
        acceleration_enu_m_s2=(0.0, 1.0, 0.0), jerk_enu_m_s3=(0.0, 0.0, 0.0),
        spacing_m=100.0, spacing_rate_m_s=0.0, spacing_accel_m_s2=0.0)
    fields.update(kw)
    return wire.build(wire.LeaderReference, **fields)


def plan(**kw: Any) -> wire.Plan:
    fields: dict[str, Any] = dict(
        plan_id=1, time_s=0.0, path=[[50, 50, 150], [1000, 400, 150], [2400, 2400, 250]],
        safety_radii=[200.0, 50.0], algorithm="improved", cost=9.5, length_m=3412.7)
    fields.update(kw)
    return wire.make_plan(**fields)


def formation(**kw: Any) -> wire.Formation:
    fields: dict[str, Any] = dict(
        version=1, time_s=0.0, law_mode="distributed", shape="diamond",
        follower_ids=[1, 2, 3, 4], slots=shape_offsets("diamond", 4).tolist(),
        topology_version=1, A=PAPER_A, K=[1, 0, 0, 0], spacing_plan_id=1,
        spacing_levels_m=[100.0, 25.0], spacing_from_m=[850.0])
    fields.update(kw)
    return wire.build(wire.Formation, **fields)


def obstacles(**kw: Any) -> wire.Obstacles:
    fields: dict[str, Any] = dict(
        version=4, time_s=3.0,
        spheres=[{"center_enu_m": [1000, 1000, 300], "radius_m": 200}],
        cones=[{"base_center_en_m": [500, 800], "base_radius_m": 150, "height_m": 400}])
    fields.update(kw)
    return wire.build(wire.Obstacles, **fields)


def event(**kw: Any) -> wire.Event:
    fields: dict[str, Any] = dict(source="vehicle.2", time_s=5.0, seq=0, kind="degraded",
                                  severity="warning", text="leader stale", vehicle_id=2)
    fields.update(kw)
    return wire.build(wire.Event, **fields)


EXAMPLES = [state(), rho(), plan(), formation(), obstacles(), event()]


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
@pytest.mark.parametrize("fmt", ["msgpack", "json"])
def test_round_trip_every_message(msg: Any, fmt: Any) -> None:
    data = wire.encode(msg, fmt=fmt)
    assert wire.decode(data, fmt=fmt) == msg
    assert wire.decode(data, type(msg), fmt=fmt) == msg


def test_every_schema_is_versioned_and_distinct() -> None:
    tags = [wire.schema_of(type(m)) for m in EXAMPLES]
    assert len(set(tags)) == len(wire.MESSAGE_TYPES) == 6
    for tag in tags:
        name, _, version = tag.partition("/")
        assert name.startswith("swarmlink.") and version.isdigit()
    # the plan file's schema superseded swarmlink.plan/1; the formation message is not
    # the report of ``swarm-gcs formation`` (swarmlink.formation/1)
    assert "swarmlink.plan/2" in tags and "swarmlink.formation/1" not in tags


def test_messages_are_frozen() -> None:
    s = state()
    with pytest.raises(AttributeError):
        s.seq = 4  # type: ignore[misc]


# Golden bytes: a change here breaks every deployed agent and recorded log; bump the
# schema version instead of editing these.
GOLDEN_STATE_JSON = (
    b'{"schema":"swarmlink.state/2","vehicle_id":1,"time_s":12.5,"seq":3,'
    b'"position_enu_m":[1.0,2.0,3.0],"velocity_enu_m_s":[100.0,0.0,0.0],'
    b'"acceleration_enu_m_s2":[0.0,0.0,0.0],"v_g_m_s":100.0,"gamma_rad":0.0,"chi_rad":0.0,'
    b'"mode":"OFFBOARD","armed":true,"health":"ok","link_quality":1.0,"setpoint_rate_hz":null}'
)
GOLDEN_RHO_MSGPACK_HEX = (
    "8ea6736368656d61af737761726d6c696e6b2e72686f2f32aa76656869636c655f696400a6736f75726365a6"
    "6c6561646572a674696d655f73cb3ff0000000000000ad6c65616465725f74696d655f73cb3ff00000000000"
    "00a373657107a7706c616e5f696402ae706f736974696f6e5f656e755f6d93cb4049000000000000cb404900"
    "0000000000cb4062c00000000000b076656c6f636974795f656e755f6d5f7393cb4059000000000000cb0000"
    "000000000000cb0000000000000000b5616363656c65726174696f6e5f656e755f6d5f733293cb0000000000"
    "000000cb3ff0000000000000cb0000000000000000ad6a65726b5f656e755f6d5f733393cb00000000000000"
    "00cb0000000000000000cb0000000000000000a973706163696e675f6dcb4059000000000000b07370616369"
    "6e675f726174655f6d5f73cb0000000000000000b273706163696e675f616363656c5f6d5f7332cb00000000"
    "00000000"
)
"""swarmlink.rho/2 (leader_time_s added)."""
GOLDEN_RHO1_MSGPACK_HEX = (
    "8da6736368656d61af737761726d6c696e6b2e72686f2f31aa76656869636c655f696400a6736f75726365"
    "a66c6561646572a674696d655f73cb3ff0000000000000a373657107a7706c616e5f696402ae706f736974"
    "696f6e5f656e755f6d93cb4049000000000000cb4049000000000000cb4062c00000000000b076656c6f63"
    "6974795f656e755f6d5f7393cb4059000000000000cb0000000000000000cb0000000000000000b5616363"
    "656c65726174696f6e5f656e755f6d5f733293cb0000000000000000cb3ff0000000000000cb0000000000"
    "000000ad6a65726b5f656e755f6d5f733393cb0000000000000000cb0000000000000000cb000000000000"
    "0000a973706163696e675f6dcb4059000000000000b073706163696e675f726174655f6d5f73cb00000000"
    "00000000b273706163696e675f616363656c5f6d5f7332cb0000000000000000"
)
"""swarmlink.rho/1, as agents before leader_time_s sent it: refused, not misread."""


def test_golden_bytes() -> None:
    assert wire.encode(state(), fmt="json") == GOLDEN_STATE_JSON
    assert wire.decode(GOLDEN_STATE_JSON, fmt="json") == state()
    golden = bytes.fromhex(GOLDEN_RHO_MSGPACK_HEX)
    assert wire.encode(rho()) == golden
    assert wire.decode(golden) == rho()
    with pytest.raises(wire.WireError, match="rho/1"):
        wire.decode(bytes.fromhex(GOLDEN_RHO1_MSGPACK_HEX))


def test_rho_packs_the_fifteen_numbers_the_law_needs() -> None:
    vec = np.arange(REF_DIM, dtype=np.float64) + 1.0
    msg = wire.LeaderReference.from_array(vec, vehicle_id=0, source="leader", time_s=1.0,
                                          seq=0, plan_id=1)
    np.testing.assert_array_equal(msg.to_array(), vec)
    assert msg.spacing_m == 13.0 and msg.jerk_enu_m_s3 == (10.0, 11.0, 12.0)
    with pytest.raises(wire.WireError, match="shape"):
        wire.LeaderReference.from_array(vec[:14], vehicle_id=0, source="leader", time_s=1.0,
                                        seq=0, plan_id=1)
    bad = vec.copy()
    bad[3] = math.nan
    with pytest.raises(wire.WireError, match="velocity_enu_m_s"):
        wire.LeaderReference.from_array(bad, vehicle_id=0, source="leader", time_s=1.0,
                                        seq=0, plan_id=1)


def _doc(msg: Any) -> Any:
    """The message as plain, mutable data (dicts and lists)."""
    return msgspec.json.decode(msgspec.json.encode(msg))


def _mutated(msg: Any, path: list[Any], value: Any) -> bytes:
    doc = _doc(msg)
    node = doc
    for key in path[:-1]:
        node = node[key]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return msgspec.msgpack.encode(doc)


_DELETE = object()

REFUSED = [
    # (message, path, value, words the reason must contain)
    (state(), ["position_enu_m", 0], math.nan, "position_enu_m"),
    (state(), ["velocity_enu_m_s", 2], math.inf, "velocity_enu_m_s"),
    (state(), ["position_enu_m"], [1.0, 2.0], "length 3"),
    (state(), ["v_g_m_s"], -1.0, "v_g_m_s"),
    (state(), ["gamma_rad"], 2.0, "gamma_rad"),
    (state(), ["link_quality"], 1.5, "link_quality"),
    (state(), ["seq"], -1, "seq"),
    (state(), ["vehicle_id"], "one", "vehicle_id"),
    (state(), ["health"], "fine", "health"),
    (state(), ["schema"], "swarmlink.state/9", "schema"),
    (state(), ["schema"], _DELETE, "schema"),
    (state(), ["time_s"], _DELETE, "time_s"),
    (state(), ["extra"], 1, "unknown field"),
    (rho(), ["spacing_m"], 0.0, "spacing_m"),
    (rho(), ["source"], "gcs", "source"),
    (plan(), ["safety_radii_m"], [200.0], "one value per segment"),
    (plan(), ["path_m"], [[0.0, 0.0, 0.0]], "at least 2 path points"),
    (plan(), ["path_m", 1], [0.0, 0.0], "length 3"),
    (plan(), ["path_m", 1], [50.0, 50.0, 150.0], "zero-length segment"),
    (plan(), ["safety_radii_m", 0], -5.0, "safety_radii_m"),
    (plan(), ["status"], "budget_exhausted", "has no path"),
    (plan(), ["algorithm"], "Bad Name!", "algorithm"),
    (formation(), ["K"], [0, 0, 0, 0], "does not reach"),
    (formation(), ["A", 0, 0], 1.0, "zero diagonal"),
    (formation(), ["slots", 1], [0.0, -1.0, 0.0], "share a custom slot"),
    (formation(), ["slots"], [[0.0, 1.0, 0.0]], "one per follower"),
    (formation(), ["K"], [1, 0, 0], "K of length 4"),
    (formation(), ["follower_ids"], [1, 1, 3, 4], "distinct"),
    (formation(), ["spacing_from_m"], [], "one value per level after the first"),
    (formation(), ["spacing_levels_m"], [100.0, 25.0, 60.0], "one value per level"),
    (formation(), ["spacing_levels_m"], [100.0, 0.0], "Expected `float` > 0.0"),
    (obstacles(), ["spheres", 0, "radius_m"], 0.0, "radius_m"),
    (obstacles(), ["cones", 0, "base_center_en_m"], [1.0, 2.0, 3.0], "length 2"),
    (event(), ["kind"], "", "kind"),
    (event(), ["text"], "x" * 600, "text"),
]


@pytest.mark.parametrize(("msg", "path", "value", "words"), REFUSED)
def test_bad_payloads_are_refused_with_the_reason(msg: Any, path: list[Any], value: Any,
                                                  words: str) -> None:
    data = _mutated(msg, path, value)
    with pytest.raises(wire.WireError) as info:
        wire.decode(data)
    assert words in str(info.value)
    assert isinstance(info.value, ValueError)
    with pytest.raises(wire.WireError):
        wire.decode(data, type(msg))


def test_encode_refuses_an_out_of_range_message() -> None:
    bad = msgspec.structs.replace(state(), v_g_m_s=math.nan)
    with pytest.raises(wire.WireError, match="v_g_m_s"):
        wire.encode(bad)
    with pytest.raises(TypeError):
        wire.encode({"schema": "swarmlink.state/1"})  # type: ignore[arg-type]


def test_decode_refuses_non_bytes_oversized_and_the_wrong_type() -> None:
    with pytest.raises(wire.WireError, match="bytes"):
        wire.decode("text")  # type: ignore[arg-type]
    with pytest.raises(wire.WireError, match="exceeds"):
        wire.decode(b"\x00" * (wire.MAX_PAYLOAD_BYTES + 1))
    with pytest.raises(wire.WireError, match="got a swarmlink.state/2 message"):
        wire.decode(wire.encode(state()), wire.Plan)  # the tag decides
    with pytest.raises(wire.WireError, match="malformed json"):
        wire.decode(b'{"schema": NaN}', fmt="json")
    # an agent of the previous schema (state/1, no setpoint rate) is refused, not guessed at
    old = GOLDEN_STATE_JSON.replace(b"state/2", b"state/1").replace(
        b',"setpoint_rate_hz":null', b"")
    with pytest.raises(wire.WireError, match="swarmlink.state/1"):
        wire.decode(old, fmt="json")


def test_failed_planning_round_is_a_plan_without_a_path() -> None:
    p = wire.make_plan(plan_id=3, time_s=1.0, path=np.zeros((0, 3)), safety_radii=[],
                       status="budget_exhausted", cost=math.nan, length_m=math.nan)
    assert not p.flyable and p.path_array().shape == (0, 3)
    assert p.cost is None and p.length_m is None  # NaN statistics become null
    assert wire.decode(wire.encode(p, fmt="json"), fmt="json") == p
    assert plan().flyable and plan().path_array().shape == (3, 3)


def test_plan_report_carries_what_swarmlink_plan_1_carried() -> None:
    scene = {"env": "simple", "seed": 0, "bounds": {"min": [0, 0, 0], "max": [2500, 2500, 800]},
             "spheres": [{"center": [1000.0, 900.0, 300.0], "radius": 200.0}],
             "cones": [{"base_center": [400.0, 300.0], "base_radius": 200.0, "height": 300.0}],
             "start": [50, 50, 150], "goal": [2400, 2400, 250], "goal_radius": 100.0}
    params = {"r_safe": 50.0, "r_safe_max": 200.0, "weights": [0.3, 0.3, 0.4], "k": 3}
    its = [{"samples": 40, "time_s": 0.1, "cost": 9.6, "length_m": 3420.0},
           {"samples": 0, "time_s": 0.0, "cost": math.nan, "length_m": math.nan}]
    report = wire.plan_report(scene, params, its)
    p = plan(report=report, planning_time_s=0.12, samples=40, mean_turn_deg=13.6,
             reason="initial")
    doc = json.loads(wire.encode(p, fmt="json"))
    assert doc["schema"] == "swarmlink.plan/2"
    assert doc["report"]["scene"]["spheres"][0] == {"center_enu_m": [1000.0, 900.0, 300.0],
                                                    "radius_m": 200.0}
    assert doc["report"]["params"]["weights"] == [0.3, 0.3, 0.4]
    assert doc["report"]["iterations"][1]["cost"] is None
    assert wire.decode(wire.encode(p, fmt="json"), wire.Plan, fmt="json") == p
    with pytest.raises(wire.WireError, match="missing"):
        wire.plan_report({"env": "simple"}, params, its)


def test_formation_gives_back_a_validated_topology() -> None:
    f = formation()
    topo = f.topology()
    np.testing.assert_array_equal(topo.M, Topology.paper().M)
    np.testing.assert_array_equal(f.slots_array(), shape_offsets("diamond", 4))


def test_formation_spacing_steps_must_increase() -> None:
    with pytest.raises(wire.WireError, match="must increase"):
        formation(spacing_levels_m=[100.0, 25.0, 60.0], spacing_from_m=[900.0, 900.0])
    f = formation(spacing_levels_m=[100.0, 25.0, 60.0], spacing_from_m=[-40.0, 900.0])
    assert f.spacing_from_m == (-40.0, 900.0)  # a change may be due before the plan's start


# ------------------------------------------------------------------------------ property

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
vec3 = st.tuples(finite, finite, finite)


@given(p=vec3, v=st.tuples(*[st.floats(-999, 999)] * 3), vg=st.floats(0, 999),
       gamma=st.floats(-1.5, 1.5), chi=st.floats(-3.14, 3.14), seq=st.integers(0, 2**62),
       mode=st.text(max_size=64), fmt=st.sampled_from(["msgpack", "json"]))
def test_round_trip_property(p: Any, v: Any, vg: float, gamma: float, chi: float, seq: int,
                             mode: str, fmt: Any) -> None:
    s = state(position_enu_m=p, velocity_enu_m_s=v, v_g_m_s=vg, gamma_rad=gamma, chi_rad=chi,
              seq=seq, mode=mode)
    assert wire.decode(wire.encode(s, fmt=fmt), fmt=fmt) == s


@settings(max_examples=400, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=2048))
def test_random_bytes_raise_only_the_typed_error(data: bytes) -> None:
    for fmt in ("msgpack", "json"):
        try:
            msg = wire.decode(data, fmt=fmt)  # type: ignore[arg-type]
        except wire.WireError:
            continue
        assert isinstance(msg, wire.MESSAGE_TYPES)  # pragma: no cover (vanishingly rare)


junk = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**63), 2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
    st.lists(st.floats(allow_nan=True), max_size=5), st.dictionaries(st.text(max_size=4),
                                                                     st.integers(-99, 99),
                                                                     max_size=3),
)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


@settings(max_examples=600, suppress_health_check=[HealthCheck.too_slow])
@given(which=st.integers(0, len(EXAMPLES) - 1), pick=st.integers(0, 10_000), value=junk,
       flip=st.integers(0, 10_000), byte=st.integers(0, 255), cut=st.booleans())
def test_mutated_valid_payloads_raise_only_the_typed_error(which: int, pick: int, value: Any,
                                                           flip: int, byte: int,
                                                           cut: bool) -> None:
    msg = EXAMPLES[which]
    # a structural mutation: one field (at any depth) replaced by junk, re-encoded
    doc = _doc(msg)
    paths = _paths(doc)
    target = paths[pick % len(paths)]
    node = doc
    for key in target[:-1]:
        node = node[key]
    node[target[-1]] = value
    data = msgspec.msgpack.encode(doc)
    # and a byte-level one: a flipped byte or a truncation
    raw = bytearray(wire.encode(msg))
    if cut:
        raw = raw[: flip % len(raw)]
    else:
        raw[flip % len(raw)] = byte
    for payload in (data, bytes(raw)):
        try:
            out = wire.decode(payload)
        except wire.WireError:
            continue
        # accepted: it is a complete, valid message that survives its own round trip
        assert wire.decode(wire.encode(out)) == out
