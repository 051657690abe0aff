"""Security of the swarm bus (issue 11 items 2, 3, 5): the credentials and configs of
``swarm-gcs keys``, a real TLS + mTLS + access-control router process (``swarm-gcs router
--zenoh-config``) on a free loopback port, and real client sessions with the vehicles' and
the ground station's certificates (the paper's 1 + 4 swarm, fig. 7).

What cannot pass is checked against a positive control in the same test (the legitimate
sample on the same route arrives), so "nothing arrived" never means "nothing was sent"."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import zenoh

from agent import wire
from agent.bus import BusConfig, BusError, Hearing, SwarmBus, hearing_of, open_session
from agent.config import load_config
from gcs.keys import (
    KeysError,
    access_control,
    client_config,
    router_config,
    vehicle_access,
    vehicle_cn,
    write_keys,
)
from tests.sim_fixtures import REPO, free_port_block
from tests.test_wire import EXAMPLES, _doc, _paths, formation, obstacles, plan, rho, state

PAPER = load_config(REPO / "examples" / "paper_swarm.toml")
SWARM = PAPER.swarm
WAIT_S = 5.0
"""Loopback delivery takes milliseconds; 5 s absorbs a loaded machine. A sample that must
not arrive is waited for as long as its positive control took plus this margin."""
MARGIN_S = 0.5


@pytest.fixture(scope="module")
def secure(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """Keys for the paper's swarm, a second (foreign) CA's keys, and the TLS router."""
    port = free_port_block(1, socket.SOCK_STREAM)
    ep = f"tls/127.0.0.1:{port}"
    keys = tmp_path_factory.mktemp("keys")
    foreign = tmp_path_factory.mktemp("foreign")
    write_keys(PAPER, keys, listen=ep)
    write_keys(PAPER, foreign, listen=ep)  # same names, another CA
    router = subprocess.Popen(
        [sys.executable, "-m", "gcs", "router", "--zenoh-config", str(keys / "router.json5")],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert router.stdout is not None
        line = router.stdout.readline()
        assert "listening on" in line and ep in line, line + router.stdout.read(2000)
        yield {"keys": keys, "foreign": foreign, "ep": ep, "port": port}
    finally:
        router.terminate()
        try:
            router.wait(10)
        except subprocess.TimeoutExpired:  # pragma: no cover
            router.kill()
            router.wait()


def client(sec: dict[str, Any], name: str, *, folder: str = "keys") -> SwarmBus:
    return SwarmBus.open(BusConfig.with_file(sec[folder] / f"{name}.json5"), SWARM)


class Tap:
    """A raw subscriber recording (key, payload) on one session."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.got: list[tuple[str, bytes]] = []
        self.sub = session.declare_subscriber(
            key, lambda s: self.got.append((str(s.key_expr), s.payload.to_bytes())))

    def has(self, key: str, payload: bytes) -> bool:
        return (key, payload) in list(self.got)

    def keys(self) -> set[str]:
        return {k for k, _ in list(self.got)}


def until(cond: Callable[[], bool], action: Callable[[], None] = lambda: None,
          timeout: float = WAIT_S) -> float:
    """Repeat ``action`` until ``cond``; the time it took (inf when it never held)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        action()
        if cond():
            return time.monotonic() - t0
        time.sleep(0.02)
    return 0.0 if cond() else float("inf")


# ------------------------------------------------------------------- pure derivation


def test_acl_is_derived_from_the_rows_of_a_and_k() -> None:
    prefix = f"swarmlink/{SWARM}"
    # fig. 7: follower UAV2 (id 2) hears UAV1 and UAV4 (ids 1 and 4), not the leader
    acc = vehicle_access(PAPER, 2)
    assert acc.publish == (f"{prefix}/vehicle/2/state", f"{prefix}/vehicle/2/rho",
                           f"{prefix}/events/vehicle.2")
    assert acc.token == f"{prefix}/alive/2"
    heard = hearing_of(PAPER, 2)
    assert heard.states == heard.rhos == {1, 4}
    assert set(acc.receive) == {f"{prefix}/vehicle/{j}/{k}" for j in (1, 4)
                                for k in ("state", "rho")} | {
        f"{prefix}/plan", f"{prefix}/formation", f"{prefix}/obstacles"}
    assert vehicle_access(PAPER, 0).receive == (f"{prefix}/plan", f"{prefix}/formation",
                                                f"{prefix}/obstacles")  # the leader
    acl = access_control(PAPER)
    assert acl["default_permission"] == "deny" and acl["enabled"]
    by_id = {r["id"]: r for r in acl["rules"]}
    # nobody but the ground station may put the mission keys
    for r in acl["rules"]:
        if r["id"] != "gcs" and "put" in r["messages"] and "ingress" in r["flows"]:
            assert not any(k.endswith(("/plan", "/formation", "/obstacles"))
                           for k in r["key_exprs"]), r
    assert by_id["gcs"]["key_exprs"] == [f"{prefix}/**"]
    cns = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert cns["vehicle-3"] == [vehicle_cn(SWARM, 3)] == ["paper-vehicle-3"]
    # Zenoh itself accepts the section and the configs (it refuses unknown keys / values)
    conf = zenoh.Config()
    conf.insert_json5("access_control", json.dumps(acl))
    from gcs.keys import Credential

    cred = Credential("/c.pem", "/k.pem")
    for doc in (router_config(PAPER, listen="tls/127.0.0.1:7447", ca="/ca.pem", cred=cred),
                client_config(connect="tls/127.0.0.1:7447", ca="/ca.pem", cred=cred)):
        zenoh.Config.from_json5(json.dumps(doc))


def test_keys_files_names_modes_and_refusals(tmp_path: Path) -> None:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    files = write_keys(PAPER, tmp_path, listen="tls/0.0.0.0:7447",
                       connect="tls/192.168.1.10:7447", days=30)
    assert all(f.exists() for f in files) and len(files) == 8 + 3 * len(PAPER.vehicles)
    for f in files:
        secret = f.name.endswith((".key", "key.pem", ".json5"))
        assert (f.stat().st_mode & 0o077 == 0) == secret, f
    ca = x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes())
    router = x509.load_pem_x509_certificate((tmp_path / "router/cert.pem").read_bytes())
    v3 = x509.load_pem_x509_certificate((tmp_path / "vehicle-3/cert.pem").read_bytes())
    assert v3.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "paper-vehicle-3"
    assert v3.issuer == ca.subject and router.issuer == ca.subject
    v3.verify_directly_issued_by(ca)
    san = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "192.168.1.10" in {str(ip) for ip in san.get_values_for_type(x509.IPAddress)}
    assert (v3.not_valid_after_utc - v3.not_valid_before_utc).days == 30
    doc = json.loads((tmp_path / "vehicle-3.json5").read_text().split("\n", 1)[1])
    assert doc["connect"]["endpoints"] == ["tls/192.168.1.10:7447"]
    assert doc["transport"]["link"]["tls"]["connect_certificate"] == \
        str((tmp_path / "vehicle-3/cert.pem").resolve())
    before = {f: f.read_bytes() for f in files}
    with pytest.raises(KeysError, match="refusing to overwrite"):
        write_keys(PAPER, tmp_path)
    assert {f: f.read_bytes() for f in files} == before  # nothing touched
    for bad, match in ((dict(listen="tcp/127.0.0.1:7447"), "expected tls/HOST:PORT"),
                       (dict(listen="tls/0.0.0.0:7447"), "unspecified address"),
                       (dict(days=0), "--days")):
        with pytest.raises(KeysError, match=match):
            write_keys(PAPER, tmp_path / "other", **bad)  # type: ignore[arg-type]
        assert not (tmp_path / "other").exists()


# ------------------------------------------------------------------- the TLS router


def test_unauthenticated_clients_cannot_join(secure: dict[str, Any]) -> None:
    keys, foreign = secure["keys"], secure["foreign"]
    with client(secure, "gcs") as gcs, client(secure, "vehicle-1") as v1:
        tap = Tap(gcs.session, f"swarmlink/{SWARM}/**")
        # positive control: the legitimate vehicle 1 reaches the ground station
        legit = wire.encode(state(vehicle_id=1, time_s=time.time(), seq=1))
        took = until(lambda: tap.has(f"swarmlink/{SWARM}/vehicle/1/state", legit),
                     lambda: v1.session.put(f"swarmlink/{SWARM}/vehicle/1/state", legit))
        assert took < WAIT_S
        # a client session (the agents' mode) without valid credentials fails to open at
        # once (Zenoh's client mode: connect timeout 0, exit on failure): the TLS
        # handshake is refused by the router (or, for a foreign router CA, by the client)
        no_cert = json.loads((keys / "vehicle-1.json5").read_text().split("\n", 1)[1])
        tls = no_cert["transport"]["link"]["tls"]
        del tls["connect_certificate"], tls["connect_private_key"]
        tls["enable_mtls"] = False
        plain = {"mode": "client", "connect": {"endpoints": [secure["ep"].replace("tls/",
                                                                                  "tcp/")]}}
        wrong_server_ca = json.loads((keys / "vehicle-1.json5").read_text().split("\n", 1)[1])
        wrong_server_ca["transport"]["link"]["tls"]["root_ca_certificate"] = \
            str(foreign / "ca.pem")
        attempts = {"another CA's certificate": zenoh.Config.from_file(
                        str(foreign / "vehicle-1.json5")),
                    "no client certificate": zenoh.Config.from_json5(json.dumps(no_cert)),
                    "plain TCP": zenoh.Config.from_json5(json.dumps(plain)),
                    "a router it does not trust": zenoh.Config.from_json5(
                        json.dumps(wrong_server_ca))}
        for what, conf in attempts.items():
            t0 = time.monotonic()
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                zenoh.open(conf).close()
            assert time.monotonic() - t0 < WAIT_S, what
        # through the bus: the same as a BusError (swarm-agent run exits 1, nothing opened)
        with pytest.raises(BusError, match="cannot open a Zenoh client session"):
            open_session(BusConfig.with_file(foreign / "vehicle-1.json5"))
        # a peer-mode session with a foreign certificate "opens" (peers do not need their
        # connect endpoints), but nothing it puts arrives
        peer = zenoh.Config.from_file(str(foreign / "vehicle-1.json5"))
        peer.insert_json5("mode", '"peer"')
        forged = wire.encode(state(vehicle_id=1, time_s=time.time(), seq=2))
        with zenoh.open(peer) as intruder:
            for _ in range(int((took + MARGIN_S) / 0.02) + 10):
                intruder.put(f"swarmlink/{SWARM}/vehicle/1/state", forged)
                intruder.put(f"swarmlink/{SWARM}/plan", wire.encode(plan(plan_id=7)))
                time.sleep(0.02)
        assert not tap.has(f"swarmlink/{SWARM}/vehicle/1/state", forged)
        assert f"swarmlink/{SWARM}/plan" not in tap.keys()


def test_a_vehicle_cannot_publish_another_vehicles_keys_nor_the_mission(
        secure: dict[str, Any]) -> None:
    p = f"swarmlink/{SWARM}"
    with client(secure, "gcs") as gcs, client(secure, "vehicle-1") as v1, \
            client(secure, "vehicle-2") as v2, client(secure, "vehicle-0") as v0:
        tap = Tap(gcs.session, f"{p}/**")
        v4_tap = Tap(v1.session, f"{p}/**")  # vehicle 1 hears 0 and 4: not 2's forgeries
        v1.listen_mission()
        now = time.time()
        own = wire.encode(state(vehicle_id=2, time_s=now, seq=1))
        forged_state = wire.encode(state(vehicle_id=1, time_s=now, seq=99))
        forged_rho = wire.encode(rho(vehicle_id=0, time_s=now, seq=99))
        forged_plan = wire.encode(plan(plan_id=50))
        gcs_plan = plan(plan_id=3)

        def send() -> None:
            v2.session.put(f"{p}/vehicle/2/state", own)  # its own key: allowed
            v2.session.put(f"{p}/vehicle/1/state", forged_state)
            v2.session.put(f"{p}/vehicle/0/rho", forged_rho)  # impersonating the leader
            v2.session.put(f"{p}/plan", forged_plan)
            v2.session.put(f"{p}/events/gcs", wire.encode(EXAMPLES[-1]))
            v0.session.put(f"{p}/formation", wire.encode(formation(version=40)))

        took = until(lambda: tap.has(f"{p}/vehicle/2/state", own), send)
        gcs.publish_plan(gcs_plan)
        took = max(took, until(lambda: v1.inbox.latest(v1.keys.plan) == gcs_plan, send))
        assert took < WAIT_S
        deadline = time.monotonic() + took + MARGIN_S
        while time.monotonic() < deadline:
            send()
            time.sleep(0.02)
        assert not tap.has(f"{p}/vehicle/1/state", forged_state)
        assert not tap.has(f"{p}/vehicle/0/rho", forged_rho)
        assert f"{p}/events/gcs" not in tap.keys() and f"{p}/formation" not in tap.keys()
        assert tap.keys() >= {f"{p}/vehicle/2/state", f"{p}/plan"}
        assert [d for k, d in tap.got if k == f"{p}/plan"] == [wire.encode(gcs_plan)]
        assert v1.inbox.latest(v1.keys.plan) == gcs_plan  # the vehicles fly the GCS's plan
        assert not v4_tap.has(f"{p}/vehicle/0/rho", forged_rho)
        assert not v4_tap.has(f"{p}/plan", forged_plan)


def test_a_subscription_outside_the_rows_receives_nothing(secure: dict[str, Any]) -> None:
    p = f"swarmlink/{SWARM}"
    with client(secure, "gcs") as gcs, client(secure, "vehicle-2") as v2, \
            client(secure, "vehicle-0") as v0, client(secure, "vehicle-1") as v1, \
            client(secure, "vehicle-3") as v3:
        gcs_tap = Tap(gcs.session, f"{p}/vehicle/**")
        wild = Tap(v2.session, f"{p}/vehicle/**")  # vehicle 2 tries to hear everybody
        exact = [Tap(v2.session, f"{p}/vehicle/0/rho"), Tap(v2.session, f"{p}/vehicle/3/state")]
        v2.listen(Hearing(states=frozenset({0, 1, 3}), rhos=frozenset({0, 1, 3})))
        t = time.time()
        heard = wire.encode(rho(vehicle_id=1, time_s=t, seq=1, source="estimate"))
        leader = wire.encode(rho(vehicle_id=0, time_s=t, seq=1))
        other = wire.encode(state(vehicle_id=3, time_s=t, seq=1))

        def send() -> None:
            v1.session.put(f"{p}/vehicle/1/rho", heard)
            v0.session.put(f"{p}/vehicle/0/rho", leader)
            v3.session.put(f"{p}/vehicle/3/state", other)

        took = until(lambda: wild.has(f"{p}/vehicle/1/rho", heard)
                     and gcs_tap.has(f"{p}/vehicle/0/rho", leader)
                     and gcs_tap.has(f"{p}/vehicle/3/state", other), send)
        assert took < WAIT_S  # the GCS hears everything, vehicle 2 its row (UAV1)
        deadline = time.monotonic() + took + MARGIN_S
        while time.monotonic() < deadline:
            send()
            time.sleep(0.02)
        assert wild.keys() == {f"{p}/vehicle/1/rho"}
        assert all(not tap.got for tap in exact)
        assert v2.inbox.latest(v2.keys.rho(0)) is None
        assert v2.inbox.latest(v2.keys.state(3)) is None
        assert v2.inbox.latest(v2.keys.rho(1)) is not None


def test_late_joiner_gets_the_gcs_plan_and_no_vehicle_can_answer_for_it(
        secure: dict[str, Any]) -> None:
    p = f"swarmlink/{SWARM}"
    with client(secure, "gcs") as gcs, client(secure, "vehicle-4") as v4:
        gcs.publish_plan(plan(plan_id=5))
        gcs.publish_obstacles(obstacles(version=6))
        # a vehicle declaring itself an answerer of plan queries, with a forged plan
        forged = v4.session.declare_queryable(
            f"{p}/plan", lambda q: q.reply(f"{p}/plan", wire.encode(plan(plan_id=900))))
        try:
            with client(secure, "vehicle-0") as late:
                late.listen_mission(query_timeout_s=2.0)
                assert late.inbox.wait(late.keys.plan, timeout=WAIT_S) == plan(plan_id=5)
                assert late.inbox.wait(late.keys.obstacles, timeout=WAIT_S) == \
                    obstacles(version=6)
                time.sleep(MARGIN_S)  # the queries' replies are all in by now (loopback)
                assert late.inbox.latest(late.keys.plan) == plan(plan_id=5)
        finally:
            forged.undeclare()


def test_replayed_duplicated_and_reordered_states_are_dropped_and_counted(
        secure: dict[str, Any]) -> None:
    with client(secure, "gcs") as gcs, client(secure, "vehicle-1") as v1:
        gcs.listen_all_vehicles()
        key = gcs.keys.state(1)
        t = time.time()
        sent = [wire.encode(state(vehicle_id=1, time_s=t + 0.1 * k, seq=k)) for k in range(6)]
        assert until(lambda: gcs.inbox.stats(key).accepted >= 1,
                     lambda: v1.session.put(key, sent[0])) < WAIT_S
        pub = v1.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                           reliability=zenoh.Reliability.RELIABLE)
        for k in (1, 2, 4, 5):  # 3 held back
            pub.put(sent[k])
        newest = wire.decode(sent[5])
        assert gcs.inbox.wait(key, lambda m: m == newest, timeout=WAIT_S) == newest
        before = gcs.inbox.stats(key)
        pub.put(sent[2])  # a replay of a sample already taken
        pub.put(sent[5])  # a duplicate of the latest
        pub.put(sent[3])  # out of order: older, never seen
        pub.put(sent[1])  # another replay
        assert until(lambda: gcs.inbox.stats(key).dropped - before.dropped == 4) < WAIT_S, \
            (before, gcs.inbox.stats(key))
        st = gcs.inbox.stats(key)
        assert (st.replayed - before.replayed, st.duplicate - before.duplicate,
                st.older - before.older, st.accepted - before.accepted) == (2, 1, 1, 0)
        assert gcs.inbox.latest(key) == newest and gcs.inbox.raw(key) == sent[5]
        assert gcs.inbox.all_stats()[key] == st
        pub.undeclare()


# ------------------------------------------------------------------- fuzzing


FUZZ_N = 100_000


def _fuzzed(rng: np.random.Generator, n: int) -> list[tuple[int, bytes]]:
    """``n`` (example index, payload) pairs: a valid example's field (any depth) replaced by
    junk, a flipped byte, a truncation, random bytes, or another kind's valid message (the
    mutations of tests/test_wire.py, drawn with numpy for speed)."""
    docs = [_doc(m) for m in EXAMPLES]
    paths = [_paths(d) for d in docs]
    raws = [wire.encode(m) for m in EXAMPLES]
    junk: list[Any] = [None, True, -1, 2**64 - 1, float("nan"), float("inf"), -1e300, "",
                       "x" * 9, [], [1.0, float("nan")], {"a": 1}, 1e12, 65536, -0.0]
    out: list[tuple[int, bytes]] = []
    for _ in range(n):
        which = int(rng.integers(len(EXAMPLES)))
        how = int(rng.integers(5))
        raw = raws[which]
        if how == 0:
            doc = json.loads(json.dumps(docs[which]))
            target = paths[which][int(rng.integers(len(paths[which])))]
            node = doc
            for k in target[:-1]:
                node = node[k]
            node[target[-1]] = junk[int(rng.integers(len(junk)))]
            data = msgspec.msgpack.encode(doc)
        elif how == 1:
            b = bytearray(raw)
            b[int(rng.integers(len(b)))] = int(rng.integers(256))
            data = bytes(b)
        elif how == 2:
            data = raw[: int(rng.integers(len(raw)))]
        elif how == 3:
            data = rng.bytes(int(rng.integers(0, 300)))
        else:
            data = raws[int(rng.integers(len(raws)))]
        out.append((which, data))
    return out


def test_fuzzed_zenoh_payloads_change_nothing_in_an_agent(secure: dict[str, Any]) -> None:
    """10^5 fuzzed payloads through the TLS router into follower 2's bus (its rows' keys
    and the mission keys), sent with the ground station's credentials (the only ones
    allowed on all those keys). Everything the agent holds is at the top of its order
    (stamped at the future tolerance, seq 2^63 - 1; ids and versions 2^63 - 1), so no
    mutation can be newer: each payload is refused or dropped, none accepted."""
    now = 1000.0
    top = 2**63 - 1
    held = {"state": state(vehicle_id=1, time_s=now + 0.5, seq=top),
            "rho": rho(vehicle_id=1, time_s=now + 0.5, seq=top, source="estimate"),
            "plan": plan(plan_id=top), "formation": formation(version=top),
            "obstacles": obstacles(version=top)}
    with client(secure, "gcs") as gcs, client(secure, "vehicle-2") as agent:
        agent.clock = lambda: now  # so that "now + 0.5" is the newest acceptable stamp
        agent.listen(hearing_of(PAPER, 2))
        agent.listen_mission(query_timeout_s=1.0, serve=False)
        k = agent.keys
        keys = {"state": k.state(1), "rho": k.rho(1), "plan": k.plan,
                "formation": k.formation, "obstacles": k.obstacles}
        pubs = {name: gcs.session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE) for name, key in keys.items()}
        for name, msg in held.items():
            pubs[name].put(wire.encode(msg))
        assert until(lambda: all(agent.inbox.latest(keys[n]) == m for n, m in held.items()),
                     timeout=WAIT_S) < WAIT_S
        before = agent.inbox.all_stats()
        names = list(keys)
        rng = np.random.default_rng(11)
        payloads = _fuzzed(rng, FUZZ_N)
        for i, (_, data) in enumerate(payloads):
            pubs[names[i % len(names)]].put(data)

        def counted() -> int:
            now_stats = agent.inbox.all_stats()
            return sum(now_stats[key].rejected + now_stats[key].dropped
                       - before[key].rejected - before[key].dropped for key in keys.values())

        assert until(lambda: counted() == FUZZ_N, timeout=60.0) < 60.0, counted()
        after = agent.inbox.all_stats()
        for name, key in keys.items():
            assert after[key].accepted == before[key].accepted, (name, after[key])
            assert agent.inbox.latest(key) == held[name]
            assert agent.inbox.raw(key) == wire.encode(held[name])
        assert sum(after[key].rejected - before[key].rejected for key in keys.values()) > \
            FUZZ_N // 2  # most mutations are malformed; the rest valid but not newer
        for pub in pubs.values():
            pub.undeclare()


# ------------------------------------------------------------------- bad configs


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_bad_zenoh_configs_exit_2_before_anything_opens(
        secure: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from agent.cli import main as agent_main
    from gcs.cli import main as gcs_main

    good = json.loads((secure["keys"] / "vehicle-1.json5").read_text().split("\n", 1)[1])

    def variant(name: str, change: Callable[[dict[str, Any]], None]) -> Path:
        doc = json.loads(json.dumps(good))
        change(doc)
        return _write(tmp_path / f"{name}.json5", json.dumps(doc))

    garbage = _write(tmp_path / "garbage.pem", "-----BEGIN CERTIFICATE-----\nnot base64!\n"
                                               "-----END CERTIFICATE-----\n")
    key_as_cert = secure["keys"] / "vehicle-1" / "key.pem"
    cases = {
        "missing": (tmp_path / "nope.json5", "cannot read the Zenoh config"),
        "malformed": (_write(tmp_path / "bad.json5", "{ mode: 'client', connect: "),
                      "not a valid Zenoh config"),
        "unknown key": (_write(tmp_path / "unknown.json5", '{"mode": "client", "bogus": 1}'),
                        "not a valid Zenoh config"),
        "missing cert": (variant("nocert", lambda d: d["transport"]["link"]["tls"].update(
            connect_certificate=str(tmp_path / "gone.pem"))), "cannot read"),
        "garbage cert": (variant("garbage", lambda d: d["transport"]["link"]["tls"].update(
            connect_certificate=str(garbage))), "no valid PEM CERTIFICATE"),
        "key as CA": (variant("keyca", lambda d: d["transport"]["link"]["tls"].update(
            root_ca_certificate=str(key_as_cert))), "root_ca_certificate"),
        "mtls without key": (variant("nokey", lambda d: d["transport"]["link"]["tls"].pop(
            "connect_private_key")), "enable_mtls without"),
    }
    mavlink = "udpout:127.0.0.1:9"
    for what, (path, reason) in cases.items():
        code = agent_main(["run", "--id", "1", "--mavlink", mavlink, "--config",
                           str(REPO / "examples" / "paper_swarm.toml"), "--zenoh-config",
                           str(path)])
        err = capsys.readouterr().err
        assert code == 2 and reason in err and str(path) in err, (what, err)
        assert "swarm-agent run: vehicle" not in err  # refused before starting anything
    code = gcs_main(["router", "--zenoh-config", str(cases["garbage cert"][0])])
    assert code == 2 and "no valid PEM" in capsys.readouterr().err
    # a good file: the command line's endpoints replace the file's, the rest is the file's
    cfg = BusConfig.from_section(PAPER.bus, zenoh_file=str(secure["keys"] / "vehicle-1.json5"),
                                 connect=["tls/127.0.0.1:1"])
    assert cfg.mode == "client" and cfg.connect == ("tls/127.0.0.1:1",) and cfg.listen == ()
    assert cfg.zenoh_config().get_json("transport/link/tls/connect_certificate").endswith(
        'vehicle-1/cert.pem"')
