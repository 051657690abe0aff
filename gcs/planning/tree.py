"""The one RRT* tree shared by every planner: preallocated arrays, connect-to-all with the
turn and clearance constraints, least-cost parent (eq. 5), rewiring, goal connection.

Algorithm 1 steps implemented here:

- step 5: connect X_new to every tree node; a node is a candidate when the turn at the
  node, between its incoming segment and the new segment, is <= theta_max, the new
  segment keeps >= r_safe + track_margin from every obstacle and the ground, and it obeys
  the leg rule (>= 2 R_t tan(theta_max / 2) from a node with a direction, >= R_t
  tan(theta_max / 2) from a root without one; see :class:`PlannerParams.turn_radius_m`)
  and its flight-path angle is within ``max_climb_deg``;
- step 6: the parent is the candidate of least f_start-i + f_i-new (cost (5));
- step 7: rewiring / parent reselection: a node whose cost drops when reached through X_new
  is re-parented, provided the turn at X_new and at the node (towards each of its children)
  stays <= theta_max, the new edge obeys the interior leg rule and none of its children
  gets more expensive; costs are then propagated down the tree;
- step 8: try to connect X_end to X_new (turn at X_new, clearance, last leg >= R_t
  tan(theta_max / 2)).

So every edge of every tree, hence of every returned path, obeys the leg rule: interior
legs >= 2 R_t tan(theta_max / 2) and the end legs >= R_t tan(theta_max / 2), which implies
the per-vertex rule l_i >= R_t (tan(theta_i / 2) + tan(theta_{i+1} / 2)) that
:func:`gcs.planning.path.evaluate_path` checks.

Steps 5-7 run in one numba kernel per batch (:func:`gcs.planning.kernels.extend_first`);
``Tree(..., reference=True)`` runs the vectorised numpy implementation instead, the
reference the tests compare the kernel against (same decisions; in the numpy form the
X_new -> X_end clearances of a whole batch ride along in the connect-to-all call).

Turn costs make a node's cost depend on its incoming direction, so a rewire changes its
children's turn terms: that is why children are checked and costs re-propagated.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.clearance import segment_clearance_lb
from gcs.planning import kernels
from gcs.planning.params import PlannerParams
from gcs.planning.problem import Problem

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

__all__ = ["Tree"]

_EPS = 1e-12


class Tree:
    """An RRT* tree with capacity ``params.v_m``, rooted at ``problem.start``.

    Arrays (first ``n`` rows valid): ``pos`` (v_m, 3); ``dirv`` unit incoming direction
    (zero for a root without one); ``parent`` (-1 for the root); ``cost`` f_start-i;
    ``seg_len``, ``seg_turn``, ``seg_clear``: the incoming segment's length, turn at the
    parent and clearance (the certified lower bound of
    :func:`gcs.clearance.segment_clearance_lb` minus ``clearance_tol_m``, capped near d0:
    the threat term of (5) needs no more; the ground is included).

    ``reference=True`` selects the numpy implementation of steps 5-7 (slower; the tests'
    reference for the numba kernels).
    """

    def __init__(self, problem: Problem, params: PlannerParams, *,
                 reference: bool = False) -> None:
        cap = params.v_m
        self.problem = problem
        self.params = params
        self.capacity = cap
        self.pos = np.zeros((cap, 3))
        self.dirv = np.zeros((cap, 3))
        self.has_dir = np.zeros(cap, dtype=bool)
        self.parent = np.full(cap, -1, dtype=np.intp)
        self.cost = np.zeros(cap)
        self.seg_len = np.zeros(cap)
        self.seg_turn = np.zeros(cap)
        self.seg_clear = np.zeros(cap)
        self.l_se = problem.straight_length
        self.theta_max = params.theta_max_rad
        self.cos_max = math.cos(self.theta_max) - 1e-12
        self.r_req = params.required_clearance_m
        """Clearance every edge needs: r_safe + track_margin (ground included), m."""
        self.cap_m = max(params.d0_m, self.r_req) + params.clearance_tol_m
        gx, gy, gz = problem.goal.tolist()
        self.goal_xyz = (float(gx), float(gy), float(gz))
        self.reference = reference
        self._spheres, self._cones = problem.obstacles.packed
        self._ground = problem.obstacles.ground
        self._prm = kernels.pack_params(params, self.l_se, self.cos_max, self.cap_m,
                                        self._ground)
        # Writable contiguous copies for the kernels (numba compiles read-only arrays as a
        # separate type).
        self._goal_out = np.zeros(5)  # kernel's step 8 for node _goal_node (see extend_first)
        self._goal_node = -1
        self.goal = np.array(problem.goal, dtype=np.float64)
        """X_end, (3,)."""
        self.box_min = np.array(problem.bounds_min, dtype=np.float64)
        """(3,) lower corner of the flight box, m."""
        self.box_max = np.array(problem.bounds_max, dtype=np.float64)
        """(3,) upper corner of the flight box, m."""
        self.midpoints: Any = None  # samplers.MidpointTable, built on first use
        self.n = 0
        self.version = 0
        self._goal_clear = np.zeros(0)
        self._goal_clear_k = (-1, 0.0)
        self.reset()

    def reset(self) -> None:
        """Drop every node but the root (algorithm 1 step 2 / the v_m restart of step 9)."""
        self.version += 1
        self._goal_clear_k = (-1, 0.0)
        self._goal_node = -1
        self.n = 1
        self.pos[0] = self.problem.start
        d = self.problem.initial_direction
        if d is not None:
            self.dirv[0] = d
            self.has_dir[0] = True
        else:
            self.dirv[0] = 0.0
            self.has_dir[0] = False
        self.parent[0] = -1
        self.cost[0] = 0.0

    @property
    def full(self) -> bool:
        return self.n >= self.capacity

    def _clearance(self, x: FloatArray, points: FloatArray) -> FloatArray:
        """Clearance of segments x -> points for planning, capped at d0 (see
        :meth:`_clearance_pairs`)."""
        return self._clearance_pairs(points, x[None, :])

    def _edge(self, length: FloatArray, turn: FloatArray, clear: FloatArray) -> FloatArray:
        p = self.params
        out: FloatArray = (p.w1 * length / self.l_se + p.w2 * turn / self.theta_max
                           + p.w3 * np.maximum(1.0 - clear / p.d0_m, 0.0))  # eq. (5)
        return out

    def extend(self, x: FloatArray) -> int | None:
        """Add ``x`` (algorithm 1 steps 5-7). Returns its index, or None if no node connects."""
        hit = self.extend_first(np.asarray(x, dtype=np.float64).reshape(1, 3))
        return None if hit is None else hit[1]

    def extend_first(self, X: FloatArray) -> tuple[int, int] | None:
        """Try the proposals ``X`` (B, 3) in order; add the first that connects (steps 5-7).

        All B x n candidate segments are checked in one vectorised clearance call. The tree
        is unchanged until a proposal connects, so evaluating a batch drawn from the same
        state and keeping the first success is the same as trying them one by one (later
        proposals are discarded). Rows with NaN are failed proposals. Returns
        (row of the accepted proposal, new node index) or None.
        """
        if not self.reference:
            n = self.n
            if n >= self.capacity:  # the kernel does not bounds-check
                raise IndexError(f"tree is full ({n} nodes): reset it first")
            row = kernels.extend_first(np.ascontiguousarray(X, dtype=np.float64), n,
                                       self.pos, self.dirv, self.has_dir, self.parent,
                                       self.cost, self.seg_len, self.seg_turn,
                                       self.seg_clear, self._spheres, self._cones, self._prm,
                                       self.goal, self._goal_out)
            if row < 0:
                return None
            self.n = n + 1
            self.version += 1
            self._goal_node = n  # step 8 for node n is in _goal_out
            return int(row), n
        p = self.params
        n = self.n
        rows = np.nonzero(~np.isnan(X[:, 0]))[0]
        if rows.size == 0:
            return None
        Xv = X[rows]
        P = self.pos[:n]
        D = Xv[:, None, :] - P[None, :, :]  # (B, n, 3)
        length = np.sqrt(np.einsum("bij,bij->bi", D, D))
        U = D / np.maximum(length, 1e-300)[:, :, None]
        cos_at = np.einsum("ij,bij->bi", self.dirv[:n], U)
        # Step 5: turn at the candidate parent <= theta_max (a root without direction: free),
        # leg rule (interior after a node with a direction, end leg from a bare root).
        min_len = np.where(self.has_dir[:n], p.min_interior_leg_m, p.min_end_leg_m)
        ok = (length >= min_len[None, :]) & ((cos_at >= self.cos_max)
                                              | ~self.has_dir[None, :n])
        ok &= np.abs(U[:, :, 2]) <= p.max_climb_sin  # flight-path angle limit
        bi, ji = np.nonzero(ok)
        if bi.size == 0:
            return None
        # Only proposals up to the first one that can possibly connect need checking, but
        # one call over all of them is cheaper than a call each.
        B = Xv.shape[0]
        g = self.problem.goal
        # The X_new -> X_end segments of step 8 ride along in the same call.
        both_clear = self._clearance_pairs(np.vstack([P[ji], np.broadcast_to(g, (B, 3))]),
                                           np.vstack([Xv[bi], Xv]))
        clear = both_clear[: bi.size]
        self._goal_clear = both_clear[bi.size:]
        good = clear >= self.r_req
        if not good.any():
            return None
        b = int(bi[np.argmax(good)])  # first proposal with a valid parent
        sel = (bi == b) & good
        idx = ji[sel]
        cb = clear[sel]
        turn_at = np.where(self.has_dir[idx], np.arccos(np.minimum(cos_at[b, idx], 1.0)), 0.0)
        # Step 6: least f_start-i + f_i-new.
        total = self.cost[idx] + self._edge(length[b, idx], turn_at, cb)
        best = int(np.argmin(total))
        parent = int(idx[best])
        k = n
        self.pos[k] = Xv[b]
        self.dirv[k] = U[b, parent]
        self.has_dir[k] = True
        self.parent[k] = parent
        self.cost[k] = total[best]
        self.seg_len[k] = length[b, parent]
        self.seg_turn[k] = turn_at[best]
        self.seg_clear[k] = cb[best]
        self.n = n + 1
        self.version += 1
        self._goal_clear_k = (k, float(self._goal_clear[b]))
        clear_all = np.full(n, np.nan)
        both = bi == b
        clear_all[ji[both]] = clear[both]
        self._rewire(k, length[b], U[b], clear_all)
        return int(rows[b]), k

    def _clearance_pairs(self, a: FloatArray, b: FloatArray) -> FloatArray:
        """Clearance of segments a_i -> b_i for planning: the certified lower bound of
        :func:`gcs.clearance.segment_clearance_lb` minus ``clearance_tol_m``, so that every
        accepted segment also passes the exact final check (value - tol >= r_safe)."""
        out: FloatArray = segment_clearance_lb(a, b, self.problem.obstacles,
                                               cap_m=self.cap_m) - self.params.clearance_tol_m
        return out

    def _rewire(self, k: int, length: FloatArray, U: FloatArray, clear_all: FloatArray) -> None:
        """Step 7: re-parent nodes j through the new node k where that lowers their cost."""
        p = self.params
        n = k  # nodes 0..k-1 are the rewiring candidates
        if n < 2:
            return
        dk = self.dirv[k]
        # Segment k -> j has direction -U[j]; turn at k between dk and -U[j].
        cos_k = -(U[:n] @ dk)
        turn_k = np.arccos(np.clip(cos_k, -1.0, 1.0))
        base = self.cost[k] + p.w1 * length[:n] / self.l_se + p.w2 * turn_k / self.theta_max
        cand = (cos_k >= self.cos_max) & (length[:n] >= p.min_interior_leg_m) & (
            np.abs(U[:n, 2]) <= p.max_climb_sin) & (
            base < self.cost[:n] - _EPS)
        cand[0] = False
        cand[self.parent[k]] = False
        j = np.nonzero(cand)[0]
        if j.size == 0:
            return
        missing = j[np.isnan(clear_all[j])]
        if missing.size:
            clear_all[missing] = self._clearance(self.pos[k], self.pos[missing])
        cj = clear_all[j]
        new_cost = base[j] + p.w3 * np.maximum(1.0 - cj / p.d0_m, 0.0)
        keep = (cj >= self.r_req) & (new_cost < self.cost[j] - _EPS)
        j, new_cost, cj = j[keep], new_cost[keep], cj[keep]
        if j.size == 0:
            return
        # Children of each j (not rewired themselves): their turn at j becomes
        # angle(-U[j], dirv[child]); veto a j if a child's turn breaks theta_max or its cost
        # would grow. Vetoing can expose new children, hence the loop (bounded by |j|).
        chosen = np.zeros(self.n, dtype=bool)
        chosen[j] = True
        new_dir_all = np.zeros((self.n, 3))
        new_dir_all[j] = -U[j]
        new_cost_all = np.zeros(self.n)
        new_cost_all[j] = new_cost
        nodes = np.arange(1, self.n)
        kids = np.zeros(0, dtype=np.intp)
        kid_turn = np.zeros(0)
        for _ in range(j.size + 1):
            par = self.parent[nodes]
            kids = nodes[chosen[par] & ~chosen[nodes]]
            if kids.size == 0:
                break
            kp = self.parent[kids]
            cos_c = np.einsum("ij,ij->i", new_dir_all[kp], self.dirv[kids])
            kid_turn = np.arccos(np.clip(cos_c, -1.0, 1.0))
            kid_cost = new_cost_all[kp] + self._edge(self.seg_len[kids], kid_turn,
                                                     self.seg_clear[kids])
            bad = (cos_c < self.cos_max) | (kid_cost > self.cost[kids] + _EPS)
            if not bad.any():
                break
            chosen[kp[bad]] = False
        sel = chosen[j]
        j, new_cost, cj = j[sel], new_cost[sel], cj[sel]
        if j.size == 0:
            return
        new_dir = -U[j]
        self.parent[j] = k
        self.dirv[j] = new_dir
        self.seg_len[j] = length[j]
        self.seg_turn[j] = turn_k[j]
        self.seg_clear[j] = cj
        self.cost[j] = new_cost
        if kids.size:
            self.seg_turn[kids] = kid_turn
        self._propagate()

    def _propagate(self) -> None:
        """Recompute f_start-i = f_start-parent + f_parent-i down the tree (vectorised sweeps)."""
        m = self.n
        par = self.parent[1:m]
        edge = self._edge(self.seg_len[1:m], self.seg_turn[1:m], self.seg_clear[1:m])
        for _ in range(m):
            new = self.cost[par] + edge
            if np.array_equal(new, self.cost[1:m]):
                break
            self.cost[1:m] = new

    def try_goal(self, k: int) -> tuple[float, float, float, float] | None:
        """Step 8: connect X_end to node k. Returns (cost, length, turn, clearance) or None."""
        p = self.params
        if not self.reference and self._goal_node == k:
            o = self._goal_out  # computed by the kernel with the node
            return (float(o[1]), float(o[2]), float(o[3]), float(o[4])) if o[0] else None
        g = self.problem.goal
        x = self.pos[k]
        dx, dy, dz = float(g[0] - x[0]), float(g[1] - x[1]), float(g[2] - x[2])
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        if length < p.min_end_leg_m:
            return None
        d = self.dirv[k]
        cos_t = (dx * float(d[0]) + dy * float(d[1]) + dz * float(d[2])) / length
        if self.has_dir[k] and cos_t < self.cos_max:
            return None
        if abs(dz) / length > p.max_climb_sin:
            return None
        turn = math.acos(max(-1.0, min(1.0, cos_t))) if self.has_dir[k] else 0.0
        if not self.reference:
            gx, gy, gz = self.goal_xyz
            clear = kernels.segment_lb(gx, gy, gz, float(x[0]), float(x[1]), float(x[2]),
                                       self._spheres, self._cones, self._ground,
                                       self.cap_m, -math.inf) - p.clearance_tol_m
        elif self._goal_clear_k[0] == k:
            clear = self._goal_clear_k[1]  # computed with the batch in extend_first
        else:
            clear = float(self._clearance(g, x[None, :])[0])
        if clear < self.r_req:
            return None
        edge = (p.w1 * length / self.l_se + p.w2 * turn / self.theta_max
                + p.w3 * max(1.0 - clear / p.d0_m, 0.0))  # eq. (5)
        return float(self.cost[k]) + edge, length, turn, clear

    def path_to(self, k: int) -> FloatArray:
        """Points from the root to node k (backtracking, algorithm 1 step 10)."""
        chain = []
        i = k
        while i >= 0:
            chain.append(i)
            i = int(self.parent[i])
        out: FloatArray = self.pos[chain[::-1]].copy()
        return out

    def branch_length(self, k: int) -> float:
        """Length of the root-to-k branch, m."""
        total = 0.0
        i = k
        while i > 0:
            total += float(self.seg_len[i])
            i = int(self.parent[i])
        return total
