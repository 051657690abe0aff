"""Clock skew on the swarm bus (agent/bus.py ``future_tolerance_s``): a state or rho stamped
ahead of the receiver's clock by more than the tolerance is refused and counted (its age
would read as zero for as long as it is the latest, and it would hide every correctly
stamped sample after it as "older"); within the tolerance it is taken. Real Zenoh peers on
loopback, multicast scouting off."""

from __future__ import annotations

import socket

import pytest

from agent.bus import BusConfig, BusError, Hearing, SwarmBus, open_session
from tests.sim_fixtures import free_port_block
from tests.test_bus import until
from tests.test_wire import rho, state


def test_future_stamps_beyond_the_tolerance_are_refused_and_counted() -> None:
    port = free_port_block(1, socket.SOCK_STREAM)
    ep = f"tcp/127.0.0.1:{port}"
    clock = [1000.0]
    with SwarmBus.open(BusConfig(listen=(ep,)), "skew") as a, \
            SwarmBus(open_session(BusConfig(connect=(ep,))), "skew", owns_session=True,
                     future_tolerance_s=0.5, clock=lambda: clock[0]) as b:
        b.listen(Hearing(states=frozenset({1}), rhos=frozenset({0})))
        key_r, key_s = b.keys.rho(0), b.keys.state(1)
        # 5 s ahead (a sender whose clock is 5 s fast): refused, counted, nothing held
        ahead = rho(time_s=1005.0, seq=1)
        assert until(lambda: b.inbox.stats(key_r).future >= 1, lambda: a.publish_rho(ahead))
        st = b.inbox.stats(key_r)
        assert b.inbox.latest(key_r) is None and st.rejected == st.future >= 1
        assert "ahead of this clock" in st.last_error
        # 0.3 s ahead: within the tolerance, taken
        near = rho(time_s=1000.3, seq=2)
        assert until(lambda: b.inbox.latest(key_r) == near, lambda: a.publish_rho(near))
        # the refused future sample did not block the later, correctly stamped ones
        clock[0] = 1001.0
        now = rho(time_s=1000.9, seq=3)
        assert until(lambda: b.inbox.latest(key_r) == now, lambda: a.publish_rho(now))
        # states likewise
        fast = state(vehicle_id=1, time_s=1003.0, seq=9)
        assert until(lambda: b.inbox.stats(key_s).future >= 1, lambda: a.publish_state(fast))
        assert b.inbox.latest(key_s) is None


def test_a_bad_tolerance_is_refused() -> None:
    for bad in (-0.1, float("inf"), float("nan")):
        with pytest.raises(BusError, match="future_tolerance_s"):
            SwarmBus(None, "skew", future_tolerance_s=bad)  # type: ignore[arg-type]
