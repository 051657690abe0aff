"""Communication topology of a leader-follower swarm, SPEC §4 (paper fig. 7).

Followers are numbered 0..N-1 here; in messages to people they are named as in the
paper, ``UAV1``..``UAVN`` (the leader is ``UAV0``).

- ``A`` (N, N): ``a_ij > 0`` when follower i hears follower j (zero diagonal);
- ``K`` (N,): ``k_i > 0`` when follower i hears the leader;
- ``L = D - A`` with ``D = diag(row sums of A)``; the control law uses ``L + K``.

A topology is valid when the leader's information reaches every follower through the
graph (a directed spanning tree rooted at the leader); then every eigenvalue of
``L + K`` has a positive real part and ``L + K`` is invertible.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def follower_name(i: int) -> str:
    """Paper name of follower ``i`` (0-based): ``UAV{i+1}``."""
    return f"UAV{i + 1}"


class TopologyError(ValueError):
    """A topology that cannot be used, with the followers concerned."""

    def __init__(self, message: str, *, unreachable: Sequence[int] = ()) -> None:
        super().__init__(message)
        self.unreachable: tuple[int, ...] = tuple(unreachable)
        """0-based indices of followers the leader does not reach."""


@dataclass(frozen=True)
class Topology:
    """A validated (A, K) pair. Build it with :meth:`of`, which checks everything."""

    A: FloatArray
    """(N, N) follower adjacency; ``A[i, j] > 0``: follower i hears follower j."""
    K: FloatArray
    """(N,) leader links; ``K[i] > 0``: follower i hears the leader."""
    M: FloatArray = field(repr=False)
    """(N, N) ``L + K`` (K on the diagonal)."""
    M_inv: FloatArray = field(repr=False)
    """(N, N) ``(L + K)^-1``, computed once at load time."""

    @classmethod
    def of(cls, A: Any, K: Any) -> Topology:
        """Validate and build. ``K`` may be a vector or the paper's diagonal matrix."""
        a = _as_matrix(A, "A")
        n = a.shape[0]
        if a.shape != (n, n) or n == 0:
            raise TopologyError(f"A must be a non-empty square matrix, got shape {a.shape}")
        if (a < 0).any():
            raise TopologyError("A must have non-negative entries")
        if np.any(np.diag(a) != 0):
            bad = [follower_name(int(i)) for i in np.flatnonzero(np.diag(a))]
            raise TopologyError(f"A must have a zero diagonal (self links at {', '.join(bad)})")
        k = _as_matrix(K, "K")
        if k.ndim == 2:
            if k.shape != (n, n):
                raise TopologyError(f"K must be ({n},) or ({n}, {n}), got shape {k.shape}")
            if np.any(k - np.diag(np.diag(k)) != 0):
                raise TopologyError("K given as a matrix must be diagonal")
            k = np.diag(k).copy()
        if k.shape != (n,):
            raise TopologyError(f"K must be ({n},) or ({n}, {n}), got shape {k.shape}")
        if (k < 0).any():
            raise TopologyError("K must have non-negative entries")
        unreachable = unreachable_followers(a, k)
        if unreachable:
            names = ", ".join(follower_name(i) for i in unreachable)
            raise TopologyError(
                f"the leader does not reach follower(s) {names} through the graph: "
                "give each of them a path of links (k_i or a_ij) back to the leader",
                unreachable=unreachable,
            )
        m = np.diag(a.sum(axis=1)) - a + np.diag(k)
        m_inv = np.asarray(np.linalg.inv(m), dtype=np.float64)
        return cls(A=a, K=k, M=m, M_inv=m_inv)

    @classmethod
    def paper(cls) -> Topology:
        """The paper's fig. 7 topology: 4 followers, only UAV1 hears the leader."""
        return cls.of(
            [[0, 0, 0, 1], [1, 0, 0, 1], [1, 0, 0, 1], [0, 1, 1, 0]],
            [1, 0, 0, 0],
        )

    @classmethod
    def from_mapping(cls, data: Any) -> Topology:
        """Build from a decoded config mapping ``{"A": [[...]], "K": [...]}``."""
        if not isinstance(data, dict):
            raise TopologyError("a topology config must be a mapping with keys 'A' and 'K'")
        unknown = set(data) - {"A", "K"}
        if unknown:
            raise TopologyError(f"unknown topology keys: {sorted(unknown)} (expected 'A', 'K')")
        if "A" not in data or "K" not in data:
            raise TopologyError("a topology config needs both 'A' and 'K'")
        return cls.of(data["A"], data["K"])

    @classmethod
    def chain(
        cls, n: int, *, extra_edges: int = 0, rng: np.random.Generator | None = None
    ) -> Topology:
        """Follower i hears follower i-1 (UAV1 hears the leader), plus random extra links."""
        a = np.zeros((n, n))
        for i in range(1, n):
            a[i, i - 1] = 1.0
        if extra_edges:
            if rng is None:
                raise ValueError("extra_edges needs an rng")
            for _ in range(extra_edges):
                i, j = rng.integers(0, n, size=2)
                if i != j:
                    a[i, j] = 1.0
        k = np.zeros(n)
        k[0] = 1.0
        return cls.of(a, k)

    @property
    def size(self) -> int:
        """Number of followers N."""
        return int(self.K.shape[0])

    def hears(self, i: int) -> tuple[int, ...]:
        """Followers that follower ``i`` hears (0-based)."""
        return tuple(int(j) for j in np.flatnonzero(self.A[i]))


def unreachable_followers(A: FloatArray, K: FloatArray) -> list[int]:
    """Followers not reached from the leader (breadth-first along j -> i when a_ij > 0)."""
    n = A.shape[0]
    reached = K > 0
    queue = deque(int(i) for i in np.flatnonzero(reached))
    while queue:
        j = queue.popleft()
        for i in np.flatnonzero((A[:, j] > 0) & ~reached):
            reached[i] = True
            queue.append(int(i))
    return [i for i in range(n) if not reached[i]]


def _as_matrix(value: Any, name: str) -> FloatArray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TopologyError(f"{name} must be numeric: {exc}") from None
    if arr.ndim not in (1, 2):
        raise TopologyError(f"{name} must be a vector or a matrix, got {arr.ndim} dimensions")
    if not np.isfinite(arr).all():
        raise TopologyError(f"{name} must be finite")
    return arr
