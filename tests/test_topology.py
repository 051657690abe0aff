"""Topology validation (SPEC §4): the leader must reach every follower."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from agent.topology import Topology, TopologyError


def test_paper_topology() -> None:
    t = Topology.paper()
    assert t.size == 4
    expected = np.array([[2, 0, 0, -1], [-1, 2, 0, -1], [-1, 0, 2, -1], [0, -1, -1, 2]], float)
    assert_allclose(t.M, expected)
    assert_allclose(t.M @ t.M_inv, np.eye(4), atol=1e-12)
    assert (np.linalg.eigvals(t.M).real > 0).all()
    assert t.hears(3) == (1, 2)


def test_paper_k_as_diagonal_matrix() -> None:
    A = [[0, 0, 0, 1], [1, 0, 0, 1], [1, 0, 0, 1], [0, 1, 1, 0]]
    K = np.diag([1, 0, 0, 0])
    assert_allclose(Topology.of(A, K).K, [1, 0, 0, 0])


def test_unreachable_followers_are_named() -> None:
    # UAV3 and UAV4 only hear each other: the leader's information never gets there.
    A = [[0, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]]
    with pytest.raises(TopologyError) as err:
        Topology.of(A, [1, 0, 0, 0])
    assert err.value.unreachable == (2, 3)
    assert "UAV3" in str(err.value) and "UAV4" in str(err.value)
    assert "UAV2" not in str(err.value)


def test_direction_of_links_matters() -> None:
    # UAV2 is heard by UAV1 but hears nobody: unreachable.
    with pytest.raises(TopologyError, match="UAV2"):
        Topology.of([[0, 1], [0, 0]], [1, 0])
    Topology.of([[0, 0], [1, 0]], [1, 0])  # UAV2 hears UAV1: fine


@pytest.mark.parametrize(
    ("A", "K", "match"),
    [
        ([[0, 1, 0], [1, 0, 0]], [1, 0, 0], "square"),
        ([[1, 0], [1, 0]], [1, 0], "diagonal"),
        ([[0, -1], [1, 0]], [1, 0], "non-negative"),
        ([[0, 0], [1, 0]], [1, 0, 0], "K must be"),
        ([[0, 0], [np.nan, 0]], [1, 0], "finite"),
        ([[0, 0], [1, 0]], [[1, 1], [0, 0]], "diagonal"),
        ([["a", 0], [1, 0]], [1, 0], "numeric"),
        ([[0, 0], [1, 0]], [0, 0], "UAV1, UAV2"),
    ],
)
def test_bad_topologies(A: object, K: object, match: str) -> None:
    with pytest.raises(TopologyError, match=match):
        Topology.of(A, K)


def test_from_mapping_rejects_unknown_or_missing_keys() -> None:
    with pytest.raises(TopologyError, match="unknown"):
        Topology.from_mapping({"A": [[0]], "K": [1], "B": 1})
    with pytest.raises(TopologyError, match="both"):
        Topology.from_mapping({"A": [[0]]})
    with pytest.raises(TopologyError, match="mapping"):
        Topology.from_mapping([1, 2])


def test_chain_with_random_links_is_valid_and_seeded() -> None:
    a = Topology.chain(30, extra_edges=20, rng=np.random.default_rng(4))
    b = Topology.chain(30, extra_edges=20, rng=np.random.default_rng(4))
    assert np.array_equal(a.A, b.A)
    assert (np.linalg.eigvals(a.M).real > 0).all()
