"""Fixtures of the conformance suite (``tests/conformance.py``).

``px4_target``, ``ardupilot_target`` and ``target`` give a fresh :class:`Target` per test
(started on first use, always stopped afterwards): the simulator, and a user's real
SITL (params marked ``real_sitl``, deselected by default through pytest's addopts
``-m "not real_sitl"``; run them with ``-m real_sitl`` and ``SWARMLINK_PX4_SITL`` /
``SWARMLINK_ARDUPILOT_SITL`` set). ``target_factory(autopilot, ...)`` makes any other
combination (e.g. ArduPlane firmware 4.6), closed at the end of the test.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from hypothesis import settings

from tests.conformance import Target

# Property tests are reproducible like every other seeded run: the same examples on every
# machine and run (no example database, no random seed); HYPOTHESIS_PROFILE=explore draws
# new examples each run (as Hypothesis does by default) to hunt for counterexamples.
settings.register_profile("repro", derandomize=True, database=None)
settings.register_profile("explore", database=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repro"))

REAL = pytest.param("real", marks=pytest.mark.real_sitl, id="real")
ARDUPILOT_REAL_FIRMWARE = os.environ.get("SWARMLINK_ARDUPILOT_FIRMWARE", "4.7")
"""Firmware (4.6 / 4.7) of the user's ArduPlane SITL binary, for firmware-specific checks."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Deselect ``real_sitl`` tests unless the ``-m`` expression names them, also when a
    later ``-m`` (e.g. ``make test-quick``'s ``-m "not slow"``) replaces the addopts one;
    run the ``slow`` ones first."""
    if "real_sitl" not in (config.getoption("markexpr", "") or ""):
        real = [i for i in items if i.get_closest_marker("real_sitl") is not None]
        if real:
            config.hook.pytest_deselected(items=real)
            items[:] = [i for i in items if i.get_closest_marker("real_sitl") is None]
    # the long ones first (stable otherwise), so that two workers end together instead of
    # one finishing a 60-100 s flight alone at the end (``make test``: -n 2 --dist worksteal)
    items.sort(key=lambda i: i.get_closest_marker("slow") is None)


def _make(autopilot: str, kind: str, **kw: Any) -> Target:
    if kind == "real" and autopilot == "ardupilot":
        kw.setdefault("firmware", ARDUPILOT_REAL_FIRMWARE)
    return Target(autopilot, kind=kind, **kw)


@pytest.fixture(params=["sim", REAL])
def px4_target(request: pytest.FixtureRequest) -> Iterator[Target]:
    """PX4 1.16 fixed-wing: the simulator's px4 personality, or real SITL (SIH plane)."""
    t = _make("px4", request.param)
    try:
        yield t
    finally:
        t.close()


@pytest.fixture(params=["sim", REAL])
def ardupilot_target(request: pytest.FixtureRequest) -> Iterator[Target]:
    """ArduPlane 4.7: the simulator's ardupilot-plane personality, or real SITL."""
    t = _make("ardupilot", request.param)
    try:
        yield t
    finally:
        t.close()


@pytest.fixture(params=[("px4", "sim"), ("ardupilot", "sim"),
                        pytest.param(("px4", "real"), marks=pytest.mark.real_sitl,
                                     id="px4-real"),
                        pytest.param(("ardupilot", "real"), marks=pytest.mark.real_sitl,
                                     id="ardupilot-real")],
                ids=lambda p: "-".join(p) if isinstance(p, tuple) else str(p))
def target(request: pytest.FixtureRequest) -> Iterator[Target]:
    """Either autopilot, for checks both must pass."""
    autopilot, kind = request.param
    t = _make(autopilot, kind)
    try:
        yield t
    finally:
        t.close()


@pytest.fixture
def target_factory() -> Iterator[Callable[..., Target]]:
    """``target_factory(autopilot, kind="sim", firmware="4.7", speedup=None,
    sim_args=(), vehicle=None)``: any target, closed after the test."""
    made: list[Target] = []

    def make(autopilot: str, kind: str = "sim", **kw: Any) -> Target:
        t = _make(autopilot, kind, **kw)
        made.append(t)
        return t

    try:
        yield make
    finally:
        for t in made:
            t.close()
