"""Distributed estimator of the leader reference, for the ``distributed`` law mode.

Follower i keeps an estimate rho_i-hat of the leader reference rho
(:mod:`agent.formation`) and hears only what its rows of A and K give it: the estimates
of the followers it hears (a_ij > 0) and, when k_i > 0, the leader's own rho. Each control
period of length dt::

    correct:  k_i > 0 and the leader heard this step (pinned):
                  rho_i-hat -= beta (rho_i-hat - rho)
              otherwise:
                  rho_i-hat -= beta [ sum_j a_ij (rho_i-hat - rho_j-hat) ] / sum_j a_ij
              beta = min(kappa dt, 1); everything at the same time t; the law then uses
              rho_i-hat at t
    predict:  r += v dt + a dt^2/2 + j dt^3/6;  v += a dt + j dt^2/2;  a += j dt
              d += d' dt + d'' dt^2/2;  d' += d'' dt                (constant jerk / d'')
              (to t + dt; a neighbour's estimate heard with an age is predicted the same way)

A follower that hears the leader takes the leader's own reference: what its neighbours
relay is an older copy of the same thing (averaging it in, as a plain consensus would, makes
the relayed copies circulate: in fig. 7's topology the error of a ramp then lags ~9 control
periods instead of one or two). Without the leader this step (a lost sample) it falls back on
its neighbours like the others. The neighbour correction is normalised by the number of
links, so ``kappa dt = 1`` makes a follower take the mean of what it hears. Stacked over
the followers not pinned this step, the estimation error obeys
e+ = Phi ((1 - beta) I + beta D^-1 A_uu) e_u + (pinned and model terms), D = diag(sum_j a_ij):
D^-1 A_uu is substochastic, and strictly so along the path from every follower to a pinned
one (the leader reaches every follower), so its spectral radius is < 1 and the error decays
for 0 < kappa dt <= 1, bounded by the leader's snap (and the third derivative of d) over
the hop count (fig. 7: 0.71 per step, 1 for UAV1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.formation import A_, D_, DD_, DDD_, J_, R_, REF_DIM, V_

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class EstimatorGains:
    """Gain of the consensus estimator."""

    kappa_per_s: float = 50.0
    """Consensus correction rate kappa, 1/s; the step gain is min(kappa dt, 1)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.kappa_per_s) and self.kappa_per_s > 0):
            raise ValueError(f"kappa must be finite and > 0, got {self.kappa_per_s}")


def predict(rho: FloatArray, dt: float) -> FloatArray:
    """Propagate references (M, REF_DIM) by dt with the constant-jerk model."""
    if not (math.isfinite(dt) and dt >= 0.0):
        raise ValueError(f"estimator: dt must be finite and >= 0, got {dt}")
    out = rho.copy()
    v, a, j = rho[:, V_], rho[:, A_], rho[:, J_]
    out[:, R_] += v * dt + a * (dt**2 / 2) + j * (dt**3 / 6)
    out[:, V_] += a * dt + j * (dt**2 / 2)
    out[:, A_] += j * dt
    out[:, D_] += rho[:, DD_] * dt + rho[:, DDD_] * (dt**2 / 2)
    out[:, DD_] += rho[:, DDD_] * dt
    return out


def correct(
    own: FloatArray,
    heard: FloatArray,
    a_rows: FloatArray,
    k: FloatArray,
    leader: FloatArray | None,
    gains: EstimatorGains,
    dt: float,
) -> FloatArray:
    """The consensus correction of M followers' estimates, all taken at the same time.

    - ``own`` (M, REF_DIM): the followers' current estimates;
    - ``heard`` (N, REF_DIM): the estimates of all followers as last heard; only rows j
      with ``a_rows[i, j] > 0`` are used by follower i (others may hold anything finite);
    - ``a_rows`` (M, N), ``k`` (M,): the followers' rows of A and K;
    - ``leader`` (REF_DIM,): the leader's reference, or None when none was heard this
      step; followers with k_i > 0 take it (pinned), and without it they use their
      neighbours like the others.
    """
    if own.shape[1] != REF_DIM or heard.shape[1] != REF_DIM:
        raise ValueError("estimates must have REF_DIM columns")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"estimator: dt must be finite and > 0, got {dt}")
    # A heard estimate that is not finite is refused before it can poison the state.
    used = a_rows.sum(axis=0) > 0
    if not (np.isfinite(own).all() and np.isfinite(heard[used]).all()):
        raise ValueError("estimator: non-finite own or heard estimate")
    if leader is not None and not np.isfinite(leader).all():
        raise ValueError("estimator: non-finite leader reference")
    deg = a_rows.sum(axis=1)
    pull = deg[:, None] * own - a_rows @ heard  # sum_j a_ij (own_i - heard_j)
    weight = deg.copy()
    if leader is not None:  # pinned: the leader's own reference replaces the relayed copies
        pinned = k > 0
        pull[pinned] = own[pinned] - leader[None, :]
        weight[pinned] = 1.0
    weight = np.where(weight > 0, weight, 1.0)
    beta = min(gains.kappa_per_s * dt, 1.0)
    out: FloatArray = own - beta * pull / weight[:, None]
    return out
