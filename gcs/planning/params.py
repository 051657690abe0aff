"""Planner parameters (SPEC §5, paper section 3 and section 5), validated, immutable."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

__all__ = ["PlannerParams"]


@dataclass(frozen=True, kw_only=True)
class PlannerParams:
    """Every number the three planners use. Defaults: the paper's, except where noted.

    ``r_m`` and ``L0_m`` are not given by the paper; the defaults were tuned with
    ``swarm-gcs bench plan`` (see the README's planner section): the centroid ball must be
    wide enough to step around a 200 m sphere plus r_safe within a few samples, and the
    target-bias step short enough that the straight hop past an obstacle keeps clearance.
    """

    r_safe_m: float = 50.0
    """Minimum formation safety radius r_safe: every segment keeps >= this from every
    obstacle surface, m."""
    r_safe_max_m: float = 200.0
    """Upper clip R'_safe of the safety radius sequence R, m."""
    theta_max_deg: float = 25.0
    """Maximum turn angle between consecutive segments theta_max, degrees."""
    d0_m: float = 100.0
    """Threat radius d0 of cost (5): f_i3 = max(1 - d_i'/d0, 0), m."""
    w1: float = 1.0 / 3.0
    """Cost weight of the length term l_i / L_se (5)."""
    w2: float = 1.0 / 3.0
    """Cost weight of the turn term theta_i / theta_max (5)."""
    w3: float = 1.0 / 3.0
    """Cost weight of the threat term (5)."""
    k: int = 3
    """Iterations per planning round (algorithm 1 step 1); each uses the previous length."""
    p0: float = 0.05
    """Probability of heuristic obstacle-midpoint sampling (algorithm 1 step 4)."""
    v_m: int = 500
    """Tree capacity: a tree reaching it is dropped and the iteration restarts (step 9)."""
    m: int = 5
    """X_center is the centroid of the last m nodes added (fewer while the tree is smaller)."""
    r_m: float = 300.0
    """Radius of the ball around X_center that X_random is drawn from, m (not in the paper)."""
    L0_m: float = 300.0
    """Maximum target-bias distance L0: X_new = X_random moved towards X_end by
    l = min(L0, |X_end - X_random|), m (not in the paper)."""
    restart_nodes: int = 80
    """Addition to algorithm 1 (step 9 uses v_m): a tree that reaches this many nodes
    without connecting X_end is also dropped and regrown. The iteration's cost has a heavy
    tail when the frontier wanders into a cul-de-sac; the bench shows this cut halves the
    worst case in the complex environment. Set it to v_m for the paper's behaviour."""
    ellipse_factor: float = 1.5
    """Round-1 ellipsoid distance sum L = ellipse_factor * L_se (paper: 1.5)."""
    step_m: float = 300.0
    """Extension step epsilon of the baselines (eq. 4 and Informed-RRT*'s steer), m."""
    omega: float = 0.5
    """Target-bias weight omega of eq. (4), in [0, 1]."""
    stall_limit: int = 25
    """Robustness addition to algorithm 1: after this many consecutive failed samples the
    centroid is taken over m random tree nodes instead of the last m (the frontier is stuck
    behind an obstacle), half the proposals step L0 from a random node within theta_max of
    its direction (see ``turn_cone_proposals``), and every other proposal is an informed
    steer (see ``StallRecovery``). 0 disables it."""
    max_samples_first: int = 6000
    """Sample budget of an iteration that has no path yet; over it the round fails."""
    max_samples_refine: int = 100
    """Sample budget of an iteration that can only improve an existing path; over it the
    iteration keeps the incumbent path."""
    batch_min: int = 4
    """Proposals drawn and checked per vectorised call at first (an implementation detail:
    the tree does not change until one connects, so the first success of a batch is what a
    one-by-one loop would have found; samples are counted that way)."""
    batch_max: int = 16
    """Upper limit of the batch, which doubles after a batch without success."""
    time_budget_s: float = 2.0
    """Wall-time budget of a whole round (all k iterations), s; needs an injected clock."""
    clearance_tol_m: float = 0.05
    """Accuracy of segment-to-cone distances; clearances are certified as value - tol, m."""
    min_segment_m: float = 1.0
    """Shortest segment accepted, m (degenerate directions are rejected)."""
    turn_radius_m: float = 0.0
    """Turn radius R_t of the leader's flown track, m (cruise speed / turn rate). The flown
    track is the polyline with a circular fillet of radius R_t at every vertex; a fillet at
    a vertex turning theta takes the tangent length t = R_t tan(theta / 2) of both legs.
    Flyability rule (enforced by the tree on every edge it connects or rewires): interior
    legs >= 2 R_t tan(theta_max / 2), the first leg of a plan without a velocity and the
    last leg (into the goal) >= R_t tan(theta_max / 2), so fillets never overlap. 0: no
    vehicle (the paper's planning benchmark)."""
    track_margin_m: float = 0.0
    """Margin e_max for the guidance's distance between the flown track and the polyline
    (corner cutting R_t (1 / cos(theta / 2) - 1), cross-track error, transients), m. The
    tree and the validator require leader clearance >= r_safe + track_margin_m (ground
    included), and the safety radius of segment i is R_i = clip(d_i - track_margin_m,
    r_safe, R'_safe), the clearance the flown track keeps. A plan from the leader's state
    accepts a leader (and the straight part of its lead-in) at >= r_safe, where it may
    legitimately fly; the margin is required from the lead-in's last R_t tan(theta_max / 2)
    and the tree's root on (:func:`gcs.planning.lead_in`). 0: the paper's benchmark."""
    max_climb_deg: float | None = None
    """Largest flight-path angle |gamma| of a leg, degrees (None: unlimited, the paper's
    benchmark). Every tree edge, goal leg and turn-around leg obeys it and
    :func:`gcs.planning.evaluate_path` checks it, except a first leg straight along the
    leader's velocity (the lead-in: what it is already flying). Missions set it from the
    guidance's climb limit."""
    lead_in_latency_s: float = 0.0
    """Time from the leader state a plan starts from until the guidance flies the new plan,
    s. A plan from a state (:func:`gcs.planning.plan_from_state`, :func:`replan`) starts
    with a straight lead-in along the velocity of length R_t tan(theta_max / 2) +
    |v| lead_in_latency_s; the tree is rooted at its end with the velocity direction."""

    def __post_init__(self) -> None:
        def positive(name: str) -> None:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"PlannerParams.{name}={v!r} must be finite and > 0")

        for name in ("r_safe_m", "r_safe_max_m", "d0_m", "r_m", "L0_m", "step_m",
                     "time_budget_s", "clearance_tol_m", "min_segment_m"):
            positive(name)
        mc = self.max_climb_deg
        if mc is not None and not (isinstance(mc, int | float) and not isinstance(mc, bool)
                                   and 0.0 < mc <= 90.0):
            raise ValueError(f"PlannerParams.max_climb_deg={mc!r} must be None or in (0, 90]")
        for name in ("turn_radius_m", "track_margin_m", "lead_in_latency_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                    and v >= 0):
                raise ValueError(f"PlannerParams.{name}={v!r} must be finite and >= 0")
        if self.r_safe_max_m < self.r_safe_m:
            raise ValueError(f"PlannerParams.r_safe_max_m={self.r_safe_max_m} must be >= "
                             f"r_safe_m={self.r_safe_m}")
        if not (0.0 < self.theta_max_deg < 180.0):
            raise ValueError(f"PlannerParams.theta_max_deg={self.theta_max_deg} must be in "
                             "(0, 180)")
        for name in ("w1", "w2", "w3"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"PlannerParams.{name}={v} must be finite and >= 0")
        if self.w1 <= 0:
            raise ValueError("PlannerParams.w1 must be > 0 (keeps tree costs increasing)")
        for name in ("p0", "omega"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"PlannerParams.{name}={v} must be in [0, 1]")
        if not (math.isfinite(self.ellipse_factor) and self.ellipse_factor > 1.0):
            raise ValueError(f"PlannerParams.ellipse_factor={self.ellipse_factor} must be > 1")
        for name, lo in (("k", 1), ("v_m", 2), ("m", 1), ("stall_limit", 0),
                         ("max_samples_first", 1), ("max_samples_refine", 0),
                         ("batch_min", 1), ("batch_max", 1)):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= lo):
                raise ValueError(f"PlannerParams.{name}={v!r} must be an int >= {lo}")

        if not (isinstance(self.restart_nodes, int) and 2 <= self.restart_nodes <= self.v_m):
            raise ValueError(f"PlannerParams.restart_nodes={self.restart_nodes!r} must be an "
                             f"int in [2, v_m={self.v_m}]")
        if self.batch_max < self.batch_min:
            raise ValueError("PlannerParams.batch_max must be >= batch_min")

    @property
    def theta_max_rad(self) -> float:
        """theta_max in radians."""
        return math.radians(self.theta_max_deg)

    @property
    def max_climb_sin(self) -> float:
        """sin(max_climb_deg), or 2 without a limit (|u_z| <= 1 always passes)."""
        if self.max_climb_deg is None:
            return 2.0
        return math.sin(math.radians(self.max_climb_deg))

    @property
    def required_clearance_m(self) -> float:
        """Leader clearance a plan must keep from every obstacle surface and the ground:
        r_safe + track_margin_m, m."""
        return self.r_safe_m + self.track_margin_m

    def tangent_m(self, theta_rad: float) -> float:
        """Tangent length R_t tan(theta / 2) of a fillet turning ``theta_rad``, m."""
        return self.turn_radius_m * math.tan(0.5 * theta_rad)

    @property
    def min_interior_leg_m(self) -> float:
        """Shortest interior leg: max(min_segment_m, 2 R_t tan(theta_max / 2)), m."""
        return max(self.min_segment_m, 2.0 * self.tangent_m(self.theta_max_rad))

    @property
    def min_end_leg_m(self) -> float:
        """Shortest last leg (into the goal) and first leg of a plan without a velocity:
        max(min_segment_m, R_t tan(theta_max / 2)), m (one fillet only)."""
        return max(self.min_segment_m, self.tangent_m(self.theta_max_rad))

    def lead_in_m(self, speed_mps: float) -> float:
        """Lead-in length for a leader at ``speed_mps``: R_t tan(theta_max / 2) +
        speed * lead_in_latency_s, m (0: no lead-in)."""
        return self.tangent_m(self.theta_max_rad) + speed_mps * self.lead_in_latency_s

    def to_dict(self) -> dict[str, object]:
        """Every parameter, named as in the plan message's ``report.params`` object."""
        d: dict[str, object] = dict(asdict(self))
        out: dict[str, object] = {
            "r_safe": d.pop("r_safe_m"),
            "r_safe_max": d.pop("r_safe_max_m"),
            "theta_max_deg": d.pop("theta_max_deg"),
            "d0": d.pop("d0_m"),
            "weights": [d.pop("w1"), d.pop("w2"), d.pop("w3")],
            "k": d.pop("k"),
            "p0": d.pop("p0"),
            "v_m": d.pop("v_m"),
            "m": d.pop("m"),
            "r": d.pop("r_m"),
            "L0": d.pop("L0_m"),
        }
        out.update(d)
        return out
