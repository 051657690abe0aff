"""The swarm bus (agent/bus.py) with real Zenoh sessions on loopback: in one process, across
two processes, and through a Zenoh router. Multicast scouting is off; every session uses
explicit tcp/127.0.0.1 ports from a free block, so parallel runs do not collide."""

from __future__ import annotations

import asyncio
import json
import logging
import math
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest

from agent import wire
from agent.bus import (
    BusConfig,
    BusError,
    Hearing,
    Inbox,
    Keys,
    SwarmBus,
    asyncio_notify,
    hearing,
    hearing_of,
    open_session,
    vehicle_ids,
)
from agent.config import load_config
from agent.topology import Topology
from tests.sim_fixtures import free_port_block
from tests.test_wire import event, formation, obstacles, plan, rho, state

ROOT = Path(__file__).resolve().parents[1]
PAPER = load_config(ROOT / "examples" / "paper_swarm.toml")
SWARM = "test"
WAIT_S = 5.0
"""Loopback delivery takes milliseconds; 5 s only absorbs a loaded CI machine."""


def ep(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


@pytest.fixture
def ports() -> Iterator[list[int]]:
    base = free_port_block(6, socket.SOCK_STREAM)
    yield list(range(base, base + 6))


def peer(port: int, *connect: int, swarm: str = SWARM, **kw: Any) -> SwarmBus:
    return SwarmBus.open(BusConfig(listen=(ep(port),), connect=tuple(ep(p) for p in connect)),
                         swarm, **kw)


def until(cond: Callable[[], bool], action: Callable[[], None] = lambda: None,
          timeout: float = WAIT_S, period: float = 0.02) -> bool:
    """Repeat ``action`` until ``cond`` holds (best-effort samples sent before the peers'
    routes exist are lost, by design, so the senders keep sending, as agents do)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        action()
        if cond():
            return True
        time.sleep(period)
    return cond()


# ------------------------------------------------------------------------- pure parts


def test_key_expressions_live_under_the_swarm() -> None:
    k = Keys("paper")
    assert k.state(3) == "swarmlink/paper/vehicle/3/state"
    assert k.rho(0) == "swarmlink/paper/vehicle/0/rho"
    assert k.state("*") == "swarmlink/paper/vehicle/*/state"
    assert (k.plan, k.formation, k.obstacles) == (
        "swarmlink/paper/plan", "swarmlink/paper/formation", "swarmlink/paper/obstacles")
    assert k.events("vehicle.2") == "swarmlink/paper/events/vehicle.2"
    assert k.alive(4) == "swarmlink/paper/alive/4" and k.alive() == "swarmlink/paper/alive/*"
    assert k.parse_vehicle("swarmlink/paper/vehicle/12/rho") == (12, "rho")
    assert k.parse_vehicle("swarmlink/other/vehicle/12/rho") is None
    for bad in ("a/b", "**", "", "x" * 65, "sp ace"):
        with pytest.raises(BusError):
            Keys(bad)
    for bad_id in (-1, "a/b", "$x", True):
        with pytest.raises(BusError):
            k.state(bad_id)  # type: ignore[arg-type]


def test_hearing_follows_the_rows_of_a_and_k() -> None:
    # fig. 7: UAV1 hears the leader; UAV2, UAV3 hear UAV1 and UAV4; UAV4 hears UAV2, UAV3
    expected = {1: {0, 4}, 2: {1, 4}, 3: {1, 4}, 4: {2, 3}}
    for vid, heard in expected.items():
        h = hearing_of(PAPER, vid)
        assert h.rhos == heard and h.states == heard
        paper = hearing(vehicle_id=vid, leader_id=0, follower_ids=[1, 2, 3, 4],
                        topology=Topology.paper(), law_mode="paper")
        assert paper == Hearing(rhos=frozenset({0}))  # law (13) needs only the leader's rho
    assert hearing_of(PAPER, 0) == Hearing()
    with pytest.raises(BusError):
        hearing_of(PAPER, 9)


def test_bus_config_and_overrides() -> None:
    conf = BusConfig.from_section(PAPER.bus, connect=["tcp/10.0.0.1:7447"])
    assert conf.mode == "peer" and conf.connect == ("tcp/10.0.0.1:7447",)
    assert conf.listen == ("tcp/127.0.0.1:0",) and not conf.multicast_scouting
    assert json.loads(conf.zenoh_config().get_json("scouting/multicast/enabled")) is False
    with pytest.raises(BusError, match="client mode"):
        BusConfig(mode="client")
    with pytest.raises(BusError, match="cannot open"):
        open_session(BusConfig(listen=("tcp/256.0.0.1:1",)))


def test_bus_config_from_a_zenoh_file(tmp_path: Path) -> None:
    # the file's mode, per-mode endpoints and scouting; the command line's lists replace
    # the file's; the rest of the file (here the lease) reaches the session config
    path = tmp_path / "z.json5"
    path.write_text("// a comment, as JSON5 allows\n{ mode: 'peer', listen: { endpoints: "
                    "{ peer: ['tcp/127.0.0.1:0'], router: ['tcp/127.0.0.1:1'] } },"
                    " scouting: { multicast: { enabled: true } },"
                    " transport: { link: { tx: { lease: 4000 } } } }")
    conf = BusConfig.from_section(PAPER.bus, zenoh_file=str(path))
    assert (conf.mode, conf.listen, conf.connect, conf.multicast_scouting) == \
        ("peer", ("tcp/127.0.0.1:0",), (), True)
    assert conf.zenoh_config().get_json("transport/link/tx/lease") == "4000"
    over = BusConfig.from_section(PAPER.bus, zenoh_file=str(path), connect=["tcp/10.0.0.2:1"])
    assert over.connect == ("tcp/10.0.0.2:1",) and over.listen == conf.listen
    assert BusConfig.with_file(path, mode="router").listen == ("tcp/127.0.0.1:1",)
    path.write_text("{ mode: 'client' }")
    with pytest.raises(BusError, match="client mode needs"):
        BusConfig.with_file(path)
    path.write_text("{ mode: 'client', connect: { endpoints: ['tcp/127.0.0.1:1'] }, "
                    "transport: { link: { tls: { root_ca_certificate: '/no/ca.pem' } } } }")
    with pytest.raises(BusError, match="root_ca_certificate: cannot read /no/ca.pem"):
        BusConfig.with_file(path)


def test_inbox_freshness_counts_duplicates_replays_and_reordered_samples() -> None:
    inbox = Inbox()
    key = "swarmlink/test/vehicle/1/state"
    samples = [state(time_s=10.0 + 0.1 * k, seq=k) for k in range(8)]
    for k in (0, 1, 2, 5, 6):
        assert inbox.offer(key, samples[k], wire.encode(samples[k]))
    newest = inbox.latest(key)
    # (time_s, seq) order: the same pair is the same sample whatever the bytes say
    offers = [(samples[6], "duplicate"), (samples[1], "replayed"), (samples[4], "older"),
              (samples[0], "replayed"), (state(time_s=10.6, seq=6, mode="X"), "duplicate"),
              (samples[3], "older"), (state(time_s=10.5, seq=9), "older")]
    for msg, _ in offers:
        assert not inbox.offer(key, msg, wire.encode(msg))
    st = inbox.stats(key)
    assert (st.accepted, st.duplicate, st.replayed, st.older) == (5, 2, 2, 3)
    assert st.dropped == len(offers) and inbox.latest(key) is newest
    assert inbox.raw(key) == wire.encode(samples[6])
    # a newer one is taken; the same seq at a later time is newer (a sender's restart)
    assert inbox.offer(key, samples[7], wire.encode(samples[7]))
    assert inbox.offer(key, state(time_s=20.0, seq=0), b"x")
    # the window: a replay of a sample older than the last `history` accepted is "older"
    small = Inbox()
    small.history = 2
    for k in range(4):
        small.offer(key, samples[k], b"")
    small.offer(key, samples[1], b"")  # out of the window of 2
    small.offer(key, samples[2], b"")  # inside it
    assert (small.stats(key).older, small.stats(key).replayed) == (1, 1)
    # plans: the same plan id again (a second answerer's reply) is a duplicate
    small.offer("p", plan(plan_id=3), b"")
    small.offer("p", plan(plan_id=3), b"")
    small.offer("p", plan(plan_id=2), b"")
    assert (small.stats("p").duplicate, small.stats("p").older) == (1, 1)
    assert set(small.all_stats()) == {key, "p"}


# ------------------------------------------------------------------- real sessions


def test_every_message_goes_through(ports: list[int]) -> None:
    with peer(ports[0]) as a, peer(ports[1], ports[0]) as b:
        b.listen(Hearing(states=frozenset({1}), rhos=frozenset({0})))
        b.listen_mission()
        b.listen_events()
        sent_state, sent_rho = state(seq=5), rho(seq=9)
        assert until(lambda: b.inbox.latest(b.keys.state(1)) == sent_state,
                     lambda: a.publish_state(sent_state))
        assert until(lambda: b.inbox.latest(b.keys.rho(0)) == sent_rho,
                     lambda: a.publish_rho(sent_rho))
        a.publish_plan(plan())
        a.publish_formation(formation())
        a.publish_obstacles(obstacles())
        assert b.inbox.wait(b.keys.plan, timeout=WAIT_S) == plan()
        assert b.inbox.wait(b.keys.formation, timeout=WAIT_S) == formation()
        assert b.inbox.wait(b.keys.obstacles, timeout=WAIT_S) == obstacles()
        got: list[wire.Event] = []
        seq = iter(range(10_000))
        assert until(lambda: bool(got.extend(b.inbox.take_events()) or got),
                     lambda: a.publish_event(event(seq=next(seq))))
        assert got[0].kind == "degraded" and got[0].source == "vehicle.2"
        # a newer plan replaces the held one; an older one is refused at the publisher
        a.publish_plan(plan(plan_id=2))
        assert b.inbox.wait(b.keys.plan, lambda p: p.plan_id == 2, WAIT_S) is not None
        with pytest.raises(BusError, match="only go up"):
            a.publish_plan(plan(plan_id=1))
        # samples are ordered by (time, seq): an old one arriving late changes nothing
        assert a.publisher_qos() == {
            a.keys.state(1): ("best_effort", "drop"), a.keys.rho(0): ("best_effort", "drop"),
            a.keys.plan: ("reliable", "block"), a.keys.formation: ("reliable", "block"),
            a.keys.obstacles: ("reliable", "block"),
            a.keys.events("vehicle.2"): ("reliable", "drop")}
        assert not b.ingest(b.keys.state(1), wire.encode(state(seq=4)), wire.VehicleState)
        assert b.inbox.latest(b.keys.state(1)) == sent_state
        assert b.inbox.stats(b.keys.state(1)).older >= 1


def test_late_joiner_gets_the_current_plan_formation_and_obstacles(ports: list[int]) -> None:
    with peer(ports[0]) as gcs:
        gcs.publish_plan(plan(plan_id=1))
        gcs.publish_plan(plan(plan_id=3, safety_radii=[150.0, 60.0]))
        gcs.publish_formation(formation(version=2))
        gcs.publish_obstacles(obstacles(version=5))
        time.sleep(0.2)  # published long before anybody listens
        with peer(ports[1], ports[0]) as late:
            late.listen_mission()
            p = late.inbox.wait(late.keys.plan, timeout=WAIT_S)
            assert p is not None and p.plan_id == 3 and p.safety_radii_m == (150.0, 60.0)
            assert late.inbox.wait(late.keys.formation, timeout=WAIT_S) == formation(version=2)
            assert late.inbox.wait(late.keys.obstacles, timeout=WAIT_S) == obstacles(version=5)
            # a later joiner still gets them when it can only reach the first late joiner
            # (every listening bus answers with what it holds)
            with peer(ports[2], ports[1]) as later:
                later.listen_mission()
                q = later.inbox.wait(later.keys.plan, timeout=WAIT_S)
                assert q is not None and q.plan_id == 3


def test_follower_hears_only_its_topology_neighbours(ports: list[int]) -> None:
    """UAV2 (id 2) in distributed mode hears UAV1 and UAV4 only; a monitor on the same
    bus gets every vehicle, so the others were sent, just not to UAV2."""
    with peer(ports[0]) as world, peer(ports[1], ports[0]) as uav2, \
            peer(ports[2], ports[0]) as monitor:
        uav2.listen(hearing_of(PAPER, 2))
        monitor.listen_all_vehicles()
        seq = iter(range(100_000))

        def send_all() -> None:
            n = next(seq)
            for vid in range(5):
                world.publish_state(state(vehicle_id=vid, seq=n))
                world.publish_rho(rho(vehicle_id=vid, seq=n,
                                      source="leader" if vid == 0 else "estimate"))

        every = [monitor.keys.state(v) for v in range(5)] + [monitor.keys.rho(v)
                                                             for v in range(5)]
        allowed = {uav2.keys.state(1), uav2.keys.state(4), uav2.keys.rho(1), uav2.keys.rho(4)}
        assert until(lambda: set(monitor.inbox.keys()) == set(every)
                     and set(uav2.inbox.keys()) == allowed, send_all)
        for _ in range(25):  # and keep sending for a while: still nothing else arrives
            send_all()
            time.sleep(0.01)
        assert set(uav2.inbox.keys()) == allowed
        assert uav2.inbox.stats(uav2.keys.state(0)).accepted == 0
        assert uav2.inbox.stats(uav2.keys.rho(3)).accepted == 0


def test_liveliness_shows_presence_and_absence(ports: list[int]) -> None:
    with peer(ports[0]) as watcher:
        watcher.watch_presence()
        a = peer(ports[1], ports[0])
        a.announce(3)
        a.announce("gcs")
        assert watcher.wait_presence(lambda p: {"3", "gcs"} <= p, WAIT_S)
        assert vehicle_ids(watcher.present()) == {3}
        a.close()
        assert watcher.wait_presence(lambda p: "3" not in p and "gcs" not in p, WAIT_S)
        # a watcher that starts later sees the tokens already there (history)
        with peer(ports[2], ports[0]) as b:
            b.announce(1)
            with peer(ports[3], ports[0]) as late:
                late.watch_presence()
                assert late.wait_presence(lambda p: "1" in p, WAIT_S)


def test_malformed_payloads_are_refused_counted_and_change_nothing(
        ports: list[int], caplog: pytest.LogCaptureFixture) -> None:
    with peer(ports[0]) as a, peer(ports[1], ports[0]) as b:
        b.listen(Hearing(states=frozenset({1})))
        b.listen_mission()
        good = state(seq=10)
        key = b.keys.state(1)
        assert until(lambda: b.inbox.latest(key) == good, lambda: a.publish_state(good))
        a.publish_plan(plan(plan_id=4))
        assert b.inbox.wait(b.keys.plan, timeout=WAIT_S) == plan(plan_id=4)
        before = b.inbox.stats(key)
        doc = msgspec.json.decode(wire.encode(state(seq=11), fmt="json"))
        doc["position_enu_m"][1] = math.nan
        nan_state = msgspec.msgpack.encode(doc)
        other_id = wire.encode(state(vehicle_id=2, seq=12))
        bad = [b"\x00garbage", b"", nan_state, other_id, wire.encode(plan(plan_id=9))]
        caplog.set_level(logging.WARNING, logger="swarmlink.bus")
        for payload in bad:
            a.session.put(key, payload)  # raw Zenoh puts, as a broken or hostile peer would
        doc = msgspec.json.decode(wire.encode(plan(plan_id=99), fmt="json"))
        doc["safety_radii_m"] = [100.0]
        a.session.put(b.keys.plan, msgspec.msgpack.encode(doc))
        assert until(lambda: b.inbox.stats(key).rejected == len(bad)
                     and b.inbox.stats(b.keys.plan).rejected == 1)
        st = b.inbox.stats(key)
        assert st.accepted == before.accepted  # nothing accepted, nothing changed
        assert b.inbox.latest(key) == good and b.inbox.latest(b.keys.plan) == plan(plan_id=4)
        assert "got a swarmlink.plan/2 message" in st.last_error  # a plan on a state key
        assert "one value per segment" in b.inbox.stats(b.keys.plan).last_error
        logged = [r for r in caplog.records if key in r.getMessage()]
        assert len(logged) == 1  # once per key, however many
        # and the key still works afterwards
        newer = state(seq=13, time_s=13.0)
        assert until(lambda: b.inbox.latest(key) == newer, lambda: a.publish_state(newer))


def test_asyncio_owner_gets_samples_on_its_loop(ports: list[int]) -> None:
    async def main() -> list[tuple[str, int, bool]]:
        loop = asyncio.get_running_loop()
        got: asyncio.Queue[tuple[str, int, bool]] = asyncio.Queue()
        on_loop = asyncio_notify(
            loop, lambda k, m: got.put_nowait((k, m.seq, asyncio.get_running_loop() is loop)))
        with peer(ports[0]) as a, peer(ports[1], ports[0], notify=on_loop) as b:
            b.listen(Hearing(states=frozenset({1})))
            for n in range(400):
                a.publish_state(state(seq=n))
                try:
                    return [await asyncio.wait_for(got.get(), 0.02)]
                except TimeoutError:
                    continue
        return []

    out = asyncio.run(main())
    assert out and out[0][0] == Keys(SWARM).state(1) and out[0][2]


def test_router_mode_clients(ports: list[int]) -> None:
    router = open_session(BusConfig(mode="router", listen=(ep(ports[0]),)))
    try:
        client = BusConfig(mode="client", listen=(), connect=(ep(ports[0]),))
        with SwarmBus.open(client, SWARM) as a:
            a.publish_plan(plan(plan_id=6))
            a.announce(0)
            with SwarmBus.open(client, SWARM) as b:
                b.listen_mission()
                b.listen(Hearing(states=frozenset({1})))
                b.watch_presence()
                p = b.inbox.wait(b.keys.plan, timeout=WAIT_S)
                assert p is not None and p.plan_id == 6
                assert until(lambda: b.inbox.latest(b.keys.state(1)) is not None,
                             lambda: a.publish_state(state()))
                assert b.wait_presence(lambda s: "0" in s, WAIT_S)
                # both are clients of the router, not peers of each other
                assert len(router.info.transports()) == 2
                assert b.session.info.peers_zid() == []
                assert len(b.session.info.routers_zid()) == 1
    finally:
        router.close()


# ----------------------------------------------------------------------- two processes

PEER_PROCESS = """
import sys, threading
from agent.bus import BusConfig, Hearing, SwarmBus
from tests.test_wire import formation, obstacles, plan, state
port = int(sys.argv[1])
with SwarmBus.open(BusConfig(listen=(f"tcp/127.0.0.1:{port}",)), "twoproc") as bus:
    bus.publish_plan(plan(plan_id=7))
    bus.publish_formation(formation(version=3))
    bus.publish_obstacles(obstacles())
    bus.announce(0)
    bus.listen(Hearing(rhos=frozenset({1})))
    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    print("ready", flush=True)
    n = 0
    while not stop.wait(0.02):
        bus.publish_state(state(vehicle_id=0, seq=n, time_s=n * 0.02))
        n += 1
    heard = bus.inbox.latest(bus.keys.rho(1))
    print("heard", -1 if heard is None else heard.seq, flush=True)
"""


def test_two_processes_on_loopback(ports: list[int]) -> None:
    proc = subprocess.Popen([sys.executable, "-c", PEER_PROCESS, str(ports[0])], cwd=ROOT,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert proc.stdout is not None and proc.stdin is not None
        assert proc.stdout.readline().strip() == "ready"
        with peer(ports[1], ports[0], swarm="twoproc") as me:
            me.watch_presence()
            me.listen_mission()
            me.listen(Hearing(states=frozenset({0})))
            p = me.inbox.wait(me.keys.plan, timeout=WAIT_S)
            assert p is not None and p.plan_id == 7
            assert me.inbox.wait(me.keys.formation, timeout=WAIT_S) == formation(version=3)
            assert me.inbox.wait(me.keys.obstacles, timeout=WAIT_S) == obstacles()
            s = me.inbox.wait(me.keys.state(0), lambda m: m.seq >= 10, WAIT_S)
            assert s is not None and s.vehicle_id == 0
            assert me.wait_presence(lambda names: "0" in names, WAIT_S)
            for n in range(20):
                me.publish_rho(rho(vehicle_id=1, source="estimate", seq=n))
                time.sleep(0.01)
            proc.stdin.close()  # the peer's signal to stop
            assert proc.wait(timeout=20) == 0, proc.stderr.read() if proc.stderr else ""
            out = proc.stdout.read()
            heard = int(out.split()[-1])
            assert 0 <= heard <= 19
            assert me.wait_presence(lambda names: "0" not in names, WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
