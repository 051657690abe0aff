"""The leader's path-following guidance (SPEC §4, not detailed in the paper). Pure numpy.

The leader flies the *filleted polyline* of the flyable-plan contract: a circular arc of
radius R_t = v_c / omega_n (cruise speed over the nominal turn rate, 400 m at 100 m/s and
0.25 rad/s) at every vertex, tangent to both legs, straight legs in between::

    theta_k = angle(d_{k-1}, d_k),   t_k = R_t tan(theta_k / 2)   (tangent length)
    arc from P_k - t_k d_{k-1} to P_k + t_k d_k in the plane of d_{k-1}, d_k

(a leg too short for the tangent lengths of both its ends gets them scaled down to fit, so a
smaller radius there; such a path breaks the leg rule and is outside the bound.)
The first leg runs on backwards and the last leg forwards past the end.

Path following (course and flight-path angle, per channel):

1. Progress s is the arc length of the nearest track point, searched only forward of the
   previous progress (never backwards through a corner). The errors are the offsets of the
   leader from that point, e_h to the left (horizontal, across the tangent T) and e_v up
   (in the vertical plane of T).
2. Feed-forward: the direction of the track's tangent averaged over two boxes of lengths
   l1 = v_c omega_n / alpha_n (167 m) and l2 = v_c alpha_n / j_n (100 m),
   m = box_l2 * box_l1 * T, in closed form from Q = int p ds (see :func:`_feed_forward`).
   Smoothing the tangent turns the curvature step 1/R_t at a tangent point into a ramp of
   slope 1/(R_t l1) with corners rounded over l2: the feed-forward course and flight-path
   angle turn at most at omega_n, with angular acceleration at most alpha_n (2 alpha_n in
   an S-turn, where the curvature reverses) and a continuous one (jerk <= j_n, 2 j_n), so
   the filter below follows it exactly and the leader's jerk, which followers predict with,
   stays continuous. Differentiating m along s with ds/dt = v_c gives the angle rates
   (:func:`agent.frames.angles_from_kinematics`). The feed-forward starts turning
   (l1 + l2)/2 (133 m) before a tangent point.
3. Target of each angle channel: feed-forward + lag lead + vector-field correction::

       chi_t   = chi_ff   + tau chi_ff'   - chi_inf (2/pi) atan(k_h e_h)
       gamma_t = gamma_ff + tau gamma_ff' - gamma_inf (2/pi) atan(k_v e_v)

   with tau the vehicle's course / flight-path lag (1/c3 plus half a held control period)
   and k = (cross_track_gain / v_c) (pi/2) / angle_inf, so that the linear gain is
   cross_track_gain / v_c rad per metre: e' = v (chi - chi_track) closes a loop of
   bandwidth ``cross_track_gain_per_s``.
4. The command [v_g^c, gamma^c, chi^c] follows the target through a critically damped
   second-order filter per channel with the target's rate and acceleration fed forward,
   and rate and acceleration limits::

       y'' = clip(u'' + w^2 (u - y) + 2 w (u' - y'), +-acc_max),  |y'| <= rate_max

   (stepped semi-implicitly, with u(t) compared to y carried to t, y + y' dt, so that a
   ramp is followed without a one-period lead)

   so the commands are continuous with continuous, bounded rates, and followers whose
   offsets rotate with the leader are asked for bounded accelerations
   (delta'' ~ d (chi'' + chi'^2)). A new path (a replan, ``switch``) starts from the
   filter's state, so a switch has no jump either.

Bound (:func:`track_bound_m`): for a path obeying the leg rule (interior legs
>= 2 R_t tan(theta_max/2), the last >= R_t tan(theta_max/2)) with turns <= theta_max and legs
within the climb limits, flown at cruise speed from a point on its first leg with its
direction, at least (l1 + l2)/2 + R_t tan(theta_max/2) before the first vertex (a plan's
lead-in), the distance from the flown track to the polyline stays below::

    e_max = R_t (1 - cos(theta_max / 2))      the fillet's corner cut (its midpoint's distance
                                              to the legs; 9.48 m)
          + (l1^2 + l2^2) / (24 R_t)          the smoothing: a kernel of variance
                                              sigma^2 = (l1^2 + l2^2)/12 across a curvature
                                              step kappa gives int (chi_ff - chi) ds =
                                              kappa sigma^2 / 2, reached monotonically (Jensen:
                                              the smoothed course of a convex corner lies
                                              inside), undone at the arc's exit, never summed
                                              over consecutive arcs (3.94 m)
          + v_c dtau theta_max                lag not compensated (tau off by dtau = 20 ms): a
                                              course error dtau chi' integrated over a turn
                                              of theta_max (0.87 m)
          + v_c dt^2 omega_n + 0.02 m         a held command: the course moves by at most
                                              dt omega_n over a period of v_c dt metres (0.03 m)
          + 5 % of the corner cut + 0.25 m    second-order terms dropped above (small angles,
                                              chord vs. arc, the loop's overshoot; 0.72 m)

derived from the geometry and the filter, not from a flight: 15.04 m at the defaults
(:func:`track_bound_terms`). The flown track lies inside the fillet's corner, between the
fillet and the smoothed track, so the corner cut and the smoothing add. The command rate y'
is returned too: the leader agent uses it to compute its jerk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import numpy.typing as npt

from agent.frames import angles_from_kinematics
from sim_vehicle.dynamics import wrap_angle

FloatArray = npt.NDArray[np.float64]

THETA_MAX_RAD = math.radians(25.0)
"""The planner's largest turn between consecutive segments (SPEC §5)."""


class PathError(ValueError):
    """A path the leader cannot follow."""


@dataclass(frozen=True, kw_only=True)
class GuidanceParams:
    """Leader guidance settings (defaults for the paper's 100 m/s UAVs)."""

    cruise_speed_m_s: float = 100.0
    """Commanded ground speed v_c, m/s (the paper's UAV0 flies at 100 m/s)."""
    turn_rate_nominal_rad_s: float = 0.25
    """Turn rate omega_n the fillets are flown at, rad/s: R_t = v_c / omega_n (400 m)."""
    turn_accel_nominal_rad_s2: float = 0.15
    """Angular acceleration alpha_n of the feed-forward at a tangent point, rad/s^2: the
    curvature ramps over l1 = v_c omega_n / alpha_n (167 m)."""
    turn_jerk_nominal_rad_s3: float = 0.15
    """Largest rate of change of the feed-forward's angular acceleration, rad/s^3: the
    curvature ramp's corners are rounded over l2 = v_c alpha_n / j_n (100 m), so the
    leader's jerk is continuous and its snap small (what the followers' constant-jerk
    estimators assume: their relayed estimates lag by a few control periods)."""
    bandwidth_rad_s: float = 2.0
    """Natural frequency w of the command filter, rad/s."""
    cross_track_gain_per_s: float = 0.4
    """Bandwidth v_c k of the cross-track (and vertical) correction loop, 1/s."""
    approach_angle_rad: float = math.radians(60.0)
    """Largest course correction chi_inf towards the track (far from it), rad."""
    vertical_approach_angle_rad: float = math.radians(10.0)
    """Largest flight-path correction gamma_inf towards the track, rad."""
    response_lag_s: float = 0.11
    """Lag tau of the vehicle's course and flight-path response to a command, s
    (1/c3 = 0.1 s of eq. (3) plus half of a 20 ms held control period)."""
    progress_window_m: float = 500.0
    """How far ahead of the previous progress the nearest track point is searched, m."""
    speed_accel_max_m_s2: float = 5.0
    """Largest |v_g^c'|, m/s^2."""
    speed_jerk_max_m_s3: float = 5.0
    """Largest |v_g^c''|, m/s^3."""
    gamma_max_rad: float = math.radians(20.0)
    """Largest |gamma^c| the guidance asks for, rad."""
    gamma_rate_max_rad_s: float = 0.35
    """Largest |gamma^c'|, rad/s (>= omega_n: a fillet may bend upwards at omega_n)."""
    gamma_accel_max_rad_s2: float = 0.4
    """Largest |gamma^c''|, rad/s^2 (>= 2 alpha_n, as the course channel)."""
    turn_rate_max_rad_s: float = 0.35
    """Largest |chi^c'|, rad/s: omega_n plus room for corrections (airframe: 0.6 rad/s)."""
    turn_accel_max_rad_s2: float = 0.4
    """Largest |chi^c''|, rad/s^2: 2 alpha_n (an S-turn reverses the curvature, from +1/R_t to
    -1/R_t, over the same smoothing length) plus room for corrections."""

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise PathError(f"{name} must be finite and > 0, got {value}")
        if self.gamma_max_rad >= math.pi / 2:
            raise PathError("gamma_max must be below 90 degrees")
        if self.approach_angle_rad >= math.pi / 2:
            raise PathError("approach_angle must be below 90 degrees")
        if self.vertical_approach_angle_rad > self.gamma_max_rad:
            raise PathError("vertical_approach_angle must not exceed gamma_max")
        for rate, nominal in (
            ("turn_rate_max_rad_s", "turn_rate_nominal_rad_s"),
            ("gamma_rate_max_rad_s", "turn_rate_nominal_rad_s"),
        ):
            if getattr(self, rate) < getattr(self, nominal):
                raise PathError(f"{rate} must be >= {nominal}")
        for accel in ("turn_accel_max_rad_s2", "gamma_accel_max_rad_s2"):
            if getattr(self, accel) < 2.0 * self.turn_accel_nominal_rad_s2:
                raise PathError(f"{accel} must be >= 2 turn_accel_nominal_rad_s2 (S-turns)")

    TURN_FIELDS = (
        "turn_rate_nominal_rad_s",
        "turn_accel_nominal_rad_s2",
        "turn_jerk_nominal_rad_s3",
        "gamma_rate_max_rad_s",
        "gamma_accel_max_rad_s2",
        "turn_rate_max_rad_s",
        "turn_accel_max_rad_s2",
    )
    """The settings :meth:`at_turn_rate` scales together."""

    def at_turn_rate(self, turn_rate_nominal_rad_s: float) -> GuidanceParams:
        """These settings at another nominal turn rate omega_n': every field of
        :attr:`TURN_FIELDS` scaled by k = omega_n' / omega_n, so the turn entry keeps its
        shape and its validated ratios (at the defaults alpha_n = j_n = 0.6 omega_n, rate
        maxima 1.4 omega_n, acceleration maxima 1.6 omega_n >= 2 alpha_n: S-turns) and its
        durations omega_n / alpha_n, alpha_n / j_n; l1 and l2 scale with v_c, R_t = v_c /
        omega_n'. The one scaling rule: the agent's airframe-scaled leader
        (:func:`agent.roles.guidance_params_for`) uses it. Raises :class:`PathError` for a
        rate that is not finite and > 0."""
        if not (math.isfinite(turn_rate_nominal_rad_s) and turn_rate_nominal_rad_s > 0):
            raise PathError(f"turn rate must be finite and > 0, got {turn_rate_nominal_rad_s}")
        k = turn_rate_nominal_rad_s / self.turn_rate_nominal_rad_s
        return replace(self, **{name: k * getattr(self, name) for name in self.TURN_FIELDS})

    @property
    def turn_radius_m(self) -> float:
        """R_t = v_c / omega_n, m: the fillet radius of the flown track."""
        return self.cruise_speed_m_s / self.turn_rate_nominal_rad_s

    @property
    def smoothing_length_m(self) -> float:
        """l = v_c omega_n / alpha_n, m: the feed-forward's moving-average length."""
        return self.cruise_speed_m_s * self.turn_rate_nominal_rad_s / self.turn_accel_nominal_rad_s2

    @property
    def jerk_smoothing_length_m(self) -> float:
        """l2 = v_c alpha_n / j_n, m: the second moving-average length."""
        return (
            self.cruise_speed_m_s * self.turn_accel_nominal_rad_s2 / self.turn_jerk_nominal_rad_s3
        )

    @property
    def smoothing_half_width_m(self) -> float:
        """(l1 + l2) / 2, m: how far before a tangent point the feed-forward starts turning.
        A flight starts (a plan's lead-in ends) at least this far before its first fillet."""
        return 0.5 * (self.smoothing_length_m + self.jerk_smoothing_length_m)

    @cached_property
    def rate_max(self) -> FloatArray:
        return np.array(
            [self.speed_accel_max_m_s2, self.gamma_rate_max_rad_s, self.turn_rate_max_rad_s]
        )

    @cached_property
    def accel_max(self) -> FloatArray:
        return np.array(
            [self.speed_jerk_max_m_s3, self.gamma_accel_max_rad_s2, self.turn_accel_max_rad_s2]
        )


def track_bound_terms(
    params: GuidanceParams,
    *,
    theta_max_rad: float = THETA_MAX_RAD,
    lag_error_s: float = 0.02,
    dt_control_s: float = 0.02,
) -> dict[str, float]:
    """The terms of :func:`track_bound_m`, m (see the module docstring)."""
    if not (0.0 < theta_max_rad < math.pi / 2):
        raise PathError(f"theta_max must be in (0, 90) degrees, got {theta_max_rad} rad")
    if not (math.isfinite(lag_error_s) and lag_error_s >= 0):
        raise PathError(f"lag_error_s must be finite and >= 0, got {lag_error_s}")
    if not (math.isfinite(dt_control_s) and dt_control_s > 0):
        raise PathError(f"dt_control_s must be finite and > 0, got {dt_control_s}")
    r_t, v = params.turn_radius_m, params.cruise_speed_m_s
    l_s, l_2 = params.smoothing_length_m, params.jerk_smoothing_length_m
    return {
        "corner_cut_m": r_t * (1.0 - math.cos(theta_max_rad / 2.0)),
        "smoothing_m": (l_s * l_s + l_2 * l_2) / (24.0 * r_t),
        "lag_m": v * lag_error_s * theta_max_rad,
        "discretisation_m": v * dt_control_s * dt_control_s * params.turn_rate_nominal_rad_s + 0.02,
        "margin_m": 0.05 * r_t * (1.0 - math.cos(theta_max_rad / 2.0)) + 0.25,
    }


def track_bound_m(
    params: GuidanceParams,
    *,
    theta_max_rad: float = THETA_MAX_RAD,
    lag_error_s: float = 0.02,
    dt_control_s: float = 0.02,
) -> float:
    """Documented bound e_max on the distance between the flown track and the polyline, m.

    Valid for paths whose turns are <= ``theta_max_rad``, whose interior legs are
    >= 2 R_t tan(theta_max / 2) and last leg >= R_t tan(theta_max / 2) (the leg rule: the
    fillets fit), whose legs climb or descend within ``gamma_max - gamma_inf``, flown at
    the cruise speed from the path's start with its direction (or from a straight lead-in),
    with the vehicle's response lag within ``lag_error_s`` of ``response_lag_s`` and
    commands held for ``dt_control_s``. The margin term (5 % of the corner cut + 0.25 m)
    covers the second-order terms the derivation drops (small angles, chord vs. arc).
    """
    return sum(
        track_bound_terms(
            params, theta_max_rad=theta_max_rad, lag_error_s=lag_error_s, dt_control_s=dt_control_s
        ).values()
    )


@dataclass(frozen=True)
class Polyline:
    """A validated 3D polyline in G (ENU, m) with its arc-length table."""

    points: FloatArray
    """(P, 3) vertices, P >= 2, no zero-length segment."""
    cum: FloatArray
    """(P,) arc length at each vertex, m."""
    dirs: FloatArray
    """(P-1, 3) unit direction of each segment."""

    @classmethod
    def of(cls, points: object) -> Polyline:
        try:
            pts = np.array(points, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise PathError(f"path points must be numeric: {exc}") from None
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
            raise PathError(f"a path needs at least two 3D points, got shape {pts.shape}")
        if not np.isfinite(pts).all():
            raise PathError("path points must be finite")
        seg = np.diff(pts, axis=0)
        lengths = np.linalg.norm(seg, axis=1)
        if (lengths < 1e-6).any():
            raise PathError(f"zero-length segment(s) at {np.flatnonzero(lengths < 1e-6).tolist()}")
        dirs = seg / lengths[:, None]
        back = np.einsum("ij,ij->i", dirs[:-1], dirs[1:]) < -1.0 + 1e-9
        if back.any():
            raise PathError(f"the path turns back on itself at vertex {np.flatnonzero(back) + 1}")
        cum = np.concatenate(([0.0], np.cumsum(lengths)))
        return cls(pts, cum, dirs)

    @property
    def length(self) -> float:
        return float(self.cum[-1])

    def point_at(self, s: float) -> FloatArray:
        """The point at arc length s (past the end: on the last segment's extension)."""
        i = int(np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.dirs) - 1))
        return np.asarray(self.points[i] + (s - self.cum[i]) * self.dirs[i], dtype=np.float64)

    def segment_at(self, s: float) -> int:
        """Index of the segment that holds arc length s."""
        i = int(np.searchsorted(self.cum, s, side="right") - 1)
        return min(max(i, 0), len(self.dirs) - 1)

    def turn_angles(self) -> FloatArray:
        """(P-2,) angle between consecutive segments at each interior vertex, rad."""
        c = np.clip(np.einsum("ij,ij->i", self.dirs[:-1], self.dirs[1:]), -1.0, 1.0)
        return np.asarray(np.arccos(c), dtype=np.float64)

    def distance(self, r: FloatArray) -> FloatArray:
        """Distance from points r (M, 3) to the polyline (its segments, ends included), m."""
        a = self.points[:-1]
        seg = np.diff(self.cum)
        t = np.einsum("mij,ij->mi", r[:, None, :] - a[None], self.dirs)
        t = np.clip(t, 0.0, seg[None, :])
        near = a[None] + t[..., None] * self.dirs[None]
        out: FloatArray = np.linalg.norm(near - r[:, None, :], axis=-1).min(axis=1)
        return out

    def project(self, r: FloatArray, s_from: float, window: float) -> float:
        """Arc length of the point nearest r among those in [s_from, s_from + window]."""
        a = self.points[:-1]
        t = np.einsum("ij,ij->i", r - a, self.dirs)
        seg_len = np.diff(self.cum)
        lo = np.clip(s_from - self.cum[:-1], 0.0, seg_len)
        hi = np.clip(s_from + window - self.cum[:-1], 0.0, seg_len)
        hi[-1] = max(s_from + window - self.cum[-2], 0.0)  # the last segment runs on
        t = np.clip(t, lo, hi)
        valid = hi > lo
        if not valid.any():
            return s_from
        dist = np.linalg.norm(a + t[:, None] * self.dirs - r, axis=1)
        dist[~valid] = np.inf
        i = int(np.argmin(dist))
        return float(max(self.cum[i] + t[i], s_from))


@dataclass(frozen=True)
class Track:
    """The filleted polyline the leader flies: straight legs and circular arcs, by arc length.

    Pieces in order: leg 0, arc at vertex 1, leg 1, ..., leg P-2. Leg 0 extends backwards
    (s < 0) and the last leg forwards (s > ``length``).
    """

    polyline: Polyline
    radius_nominal_m: float
    """R_t asked for; an arc whose legs are too short gets ``arc_r`` < R_t."""
    tangent: FloatArray
    """(P,) tangent length t_k at each vertex (0 at the two ends), m."""
    leg_a: FloatArray
    """(P-1, 3) start of each straight leg."""
    leg_s0: FloatArray
    """(P-1,) track arc length at each leg's start, m."""
    leg_len: FloatArray
    """(P-1,) straight length of each leg, m (>= 0)."""
    arc_c: FloatArray
    """(P-2, 3) arc centres."""
    arc_u: FloatArray
    """(P-2, 3) unit vector from the centre to the arc's start."""
    arc_w: FloatArray
    """(P-2, 3) unit tangent at the arc's start (the incoming leg's direction)."""
    arc_r: FloatArray
    """(P-2,) arc radii, m (0 where the vertex does not turn)."""
    arc_theta: FloatArray
    """(P-2,) turn angle of each arc, rad."""
    arc_s0: FloatArray
    """(P-2,) track arc length at each arc's start, m."""
    leg_q0: FloatArray
    """(P-1, 3) Q = int_0^s p ds at each leg's start, m^2."""
    arc_q0: FloatArray
    """(P-2, 3) Q at each arc's start, m^2."""
    leg_w0: FloatArray
    """(P-1, 3) W = int_0^s Q ds at each leg's start, m^3."""
    arc_w0: FloatArray
    """(P-2, 3) W at each arc's start, m^3."""
    length: float
    """Track arc length at the path's end, m."""
    map_track: FloatArray
    """Breakpoints (track arc length) of the map to polyline arc length."""
    map_poly: FloatArray
    """Polyline arc length at ``map_track``."""

    @classmethod
    def of(cls, polyline: Polyline, radius_m: float) -> Track:
        if not (math.isfinite(radius_m) and radius_m > 0):
            raise PathError(f"turn radius must be finite and > 0, got {radius_m}")
        pl = polyline
        n = len(pl.dirs)
        seg = np.diff(pl.cum)
        theta = pl.turn_angles()
        # Nominal tangents t_k = R_t tan(theta_k / 2); where a leg cannot hold the tangents
        # of both its ends (t_i + t_i+1 > L_i) both are scaled down to fit: f_i =
        # min(1, L_i / (t_i + t_i+1)), t_k = t_k,nom min(f_k-1, f_k). The arc radius there is
        # t_k / tan(theta_k / 2) < R_t (a path outside the leg rule, outside the bound).
        t_nom = np.zeros(n + 1)
        t_nom[1:n] = radius_m * np.tan(theta / 2.0)
        t_nom[1:n][theta < 1e-9] = 0.0
        need = t_nom[:-1] + t_nom[1:]
        fit = np.where(need > seg, seg / np.where(need > 0, need, 1.0), 1.0)
        t = t_nom.copy()
        t[1:n] *= np.minimum(fit[:-1], fit[1:])
        leg_a = pl.points[:-1] + t[:-1, None] * pl.dirs
        leg_len = np.maximum(seg - t[:-1] - t[1:], 0.0)
        arc_r = np.zeros(max(n - 1, 0))
        arc_c = np.zeros((max(n - 1, 0), 3))
        arc_u = np.zeros((max(n - 1, 0), 3))
        arc_w = pl.dirs[:-1].copy()
        for k in range(1, n):
            th = theta[k - 1]
            if t[k] <= 0.0:
                continue
            d0, d1 = pl.dirs[k - 1], pl.dirs[k]
            n_a = d1 - float(d0 @ d1) * d0
            n_a /= np.linalg.norm(n_a)
            r_k = t[k] / math.tan(th / 2.0)
            start = pl.points[k] - t[k] * d0
            arc_r[k - 1] = r_k
            arc_c[k - 1] = start + r_k * n_a
            arc_u[k - 1] = -n_a
        arc_len = arc_r * theta
        s = 0.0
        leg_s0 = np.zeros(n)
        arc_s0 = np.zeros(max(n - 1, 0))
        leg_q0 = np.zeros((n, 3))
        arc_q0 = np.zeros((max(n - 1, 0), 3))
        leg_w0 = np.zeros((n, 3))
        arc_w0 = np.zeros((max(n - 1, 0), 3))
        q, wq = np.zeros(3), np.zeros(3)
        mt, mp = [], []
        for i in range(n):
            leg_s0[i], leg_q0[i], leg_w0[i] = s, q, wq
            mt += [s, s + leg_len[i]]
            mp += [pl.cum[i] + t[i], pl.cum[i + 1] - t[i + 1]]
            x = leg_len[i]
            s += x
            wq = wq + q * x + leg_a[i] * (x * x / 2.0) + pl.dirs[i] * (x**3 / 6.0)
            q = q + leg_a[i] * x + pl.dirs[i] * (x * x / 2.0)
            if i < n - 1:
                arc_s0[i], arc_q0[i], arc_w0[i] = s, q, wq
                x = arc_len[i]
                s += x
                r_k, th = arc_r[i], theta[i]
                u_k, w_k = arc_u[i], arc_w[i]
                wq = (
                    wq
                    + q * x
                    + arc_c[i] * (x * x / 2.0)
                    + r_k
                    * r_k
                    * (u_k * r_k * (1.0 - math.cos(th)) + w_k * (x - r_k * math.sin(th)))
                )
                q = q + arc_c[i] * x + r_k * r_k * (u_k * math.sin(th) + w_k * (1.0 - math.cos(th)))
        return cls(
            pl,
            radius_m,
            t,
            leg_a,
            leg_s0,
            leg_len,
            arc_c,
            arc_u,
            arc_w,
            arc_r,
            theta,
            arc_s0,
            leg_q0,
            arc_q0,
            leg_w0,
            arc_w0,
            s,
            np.array(mt),
            np.array(mp),
        )

    def polyline_progress(self, s: float) -> float:
        """Polyline arc length matching track arc length s (arcs map linearly onto
        [cum_k - t_k, cum_k + t_k]; the extensions one to one)."""
        if s <= 0.0:
            return s
        if s >= self.length:
            return self.polyline.length + (s - self.length)
        return float(np.interp(s, self.map_track, self.map_poly))

    def _piece(self, s: float) -> tuple[str, int]:
        i = int(np.searchsorted(self.leg_s0, s, side="right") - 1)
        i = max(i, 0)
        if i < len(self.leg_len) - 1 and s > self.leg_s0[i] + self.leg_len[i]:
            return "arc", i
        return "leg", i

    def jet(self, s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Point, unit tangent and curvature vector dT/ds at track arc length s."""
        kind, i = self._piece(s)
        if kind == "leg":
            d = self.polyline.dirs[i]
            return self.leg_a[i] + (s - self.leg_s0[i]) * d, d, np.zeros(3)
        r = self.arc_r[i]
        phi = (s - self.arc_s0[i]) / r
        u, w = self.arc_u[i], self.arc_w[i]
        cp, sp = math.cos(phi), math.sin(phi)
        p = self.arc_c[i] + r * (u * cp + w * sp)
        return p, w * cp - u * sp, -(u * cp + w * sp) / r

    def integral_jet(self, s: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """W(s) = int_0^s Q ds, Q(s) = int_0^s p ds, the point p(s) and the tangent T(s).

        With x = s - s0 on a leg (start a, direction d) and on an arc (centre c, phi = x/r)::

            leg: Q = Q0 + a x + d x^2/2,   W = W0 + Q0 x + a x^2/2 + d x^3/6
            arc: Q = Q0 + c x + r^2 (u sin phi + w (1 - cos phi)),
                 W = W0 + Q0 x + c x^2/2 + r^2 (u r (1 - cos phi) + w (x - r sin phi))
        """
        kind, i = self._piece(s)
        if kind == "leg":
            d = self.polyline.dirs[i]
            x = s - self.leg_s0[i]
            a, q0 = self.leg_a[i], self.leg_q0[i]
            q = q0 + a * x + d * (x * x / 2.0)
            wq = self.leg_w0[i] + q0 * x + a * (x * x / 2.0) + d * (x**3 / 6.0)
            return wq, q, a + x * d, d
        r = self.arc_r[i]
        x = s - self.arc_s0[i]
        phi = x / r
        u, w, c, q0 = self.arc_u[i], self.arc_w[i], self.arc_c[i], self.arc_q0[i]
        cp, sp = math.cos(phi), math.sin(phi)
        q = q0 + c * x + r * r * (u * sp + w * (1.0 - cp))
        wq = (
            self.arc_w0[i]
            + q0 * x
            + c * (x * x / 2.0)
            + r * r * (u * r * (1.0 - cp) + w * (x - r * sp))
        )
        return wq, q, c + r * (u * cp + w * sp), w * cp - u * sp

    def project(self, r: FloatArray, s_lo: float, s_hi: float) -> float:
        """Track arc length of the point nearest r among those in [s_lo, s_hi]."""
        dirs = self.polyline.dirs
        lo = self.leg_s0.copy()
        hi = self.leg_s0 + self.leg_len
        lo[0], hi[-1] = -math.inf, math.inf  # the extensions
        lo, hi = np.maximum(lo, s_lo), np.minimum(hi, s_hi)
        tl = np.clip(np.einsum("ij,ij->i", r - self.leg_a, dirs) + self.leg_s0, lo, hi)
        dl = np.linalg.norm(self.leg_a + (tl - self.leg_s0)[:, None] * dirs - r, axis=1)
        dl[hi < lo] = np.inf
        best_s, best_d = float(tl[int(np.argmin(dl))]), float(dl.min())
        if len(self.arc_r):
            ok = self.arc_r > 0
            q = r - self.arc_c
            phi = np.arctan2(
                np.einsum("ij,ij->i", q, self.arc_w), np.einsum("ij,ij->i", q, self.arc_u)
            )
            rr = np.where(ok, self.arc_r, 1.0)
            a_lo = np.maximum(0.0, (s_lo - self.arc_s0) / rr)
            a_hi = np.minimum(self.arc_theta, (s_hi - self.arc_s0) / rr)
            phi = np.clip(phi, a_lo, a_hi)
            p = self.arc_c + rr[:, None] * (
                self.arc_u * np.cos(phi)[:, None] + self.arc_w * np.sin(phi)[:, None]
            )
            da = np.linalg.norm(p - r, axis=1)
            da[(~ok) | (a_hi < a_lo)] = np.inf
            k = int(np.argmin(da))
            if da[k] < best_d:
                best_s = float(self.arc_s0[k] + rr[k] * phi[k])
        return best_s


@dataclass(frozen=True)
class GuidanceState:
    """What the guidance remembers between steps."""

    path: Polyline
    progress_m: float
    """Leader's progress along ``path`` as polyline arc length, m (never decreases on one
    path; the track arc length mapped by :meth:`Track.polyline_progress`, >= 0)."""
    cmd: FloatArray
    """(3,) last command [v_g^c, gamma^c, chi^c]."""
    cmd_rate: FloatArray
    """(3,) its rate."""
    t: float
    """Time of the last command, s."""
    plan_id: int = 0
    """Id of the plan being flown."""
    track_s: float | None = None
    """Progress along the filleted track, m (None until the first command)."""
    track: Track | None = None
    """The filleted track being flown (built at the first command from the params)."""
    errors: tuple[float, float] = (0.0, 0.0)
    """Last (e_h, e_v): leader left of / above the track, m."""


def start(
    path: Polyline, r: FloatArray, V: FloatArray, t: float, *, plan_id: int = 0
) -> GuidanceState:
    """Begin following ``path`` from position r and track state V = [v_g, gamma, chi]."""
    if not (np.isfinite(r).all() and np.isfinite(V).all() and math.isfinite(t)):
        raise PathError("guidance needs a finite position, state and time")
    return GuidanceState(
        path,
        max(path.project(r, 0.0, path.length), 0.0),
        np.array(V, dtype=np.float64),
        np.zeros(3),
        t,
        plan_id=plan_id,
    )


def switch(state: GuidanceState, path: Polyline, r: FloatArray, plan_id: int) -> GuidanceState:
    """Fly a new path from now on; the command filter carries over, so nothing jumps."""
    if plan_id <= state.plan_id:
        raise PathError(f"plan id {plan_id} is not newer than the current {state.plan_id}")
    if not np.isfinite(r).all():
        raise PathError("guidance needs a finite position")
    return replace(
        state,
        path=path,
        progress_m=max(path.project(r, 0.0, path.length), 0.0),
        plan_id=plan_id,
        track_s=None,
        track=None,
    )


def _feed_forward(
    track: Track, s: float, s_dot: float, params: GuidanceParams
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The smoothed track at s: its point p_bar, unit tangent, and [gamma, chi] of the
    smoothed tangent m with their time derivatives at ds/dt = s_dot.

    m = K * T, the track's tangent averaged over two boxes of lengths l1 and l2, and
    p_bar = K * p (so p_bar' = m), in closed form from Q = int p ds and W = int Q ds::

        p_bar(s) = [W(s+h1+h2) - W(s+h1-h2) - W(s-h1+h2) + W(s-h1-h2)] / (l1 l2)
        m(s)     = the same combination of Q,  m'(s) = of p,  m''(s) = of T
    """
    l1, l2 = params.smoothing_length_m, params.jerk_smoothing_length_m
    h1, h2 = l1 / 2.0, l2 / 2.0
    sign = (1.0, -1.0, -1.0, 1.0)
    pb, m, dm, ddm = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
    for sg, off in zip(sign, (h1 + h2, h1 - h2, -h1 + h2, -h1 - h2), strict=True):
        wq, q, p, tan = track.integral_jet(s + off)
        pb += sg * wq
        m += sg * q
        dm += sg * p
        ddm += sg * tan
    v = s_dot
    scale = 1.0 / (l1 * l2)
    ang = angles_from_kinematics(
        (m * scale)[None], (dm * scale * v)[None], (ddm * scale * v * v)[None]
    )
    y = np.array([ang.gamma[0], ang.chi[0]])
    yd = np.array([ang.gamma_dot[0], ang.chi_dot[0]])
    ydd = np.array([ang.gamma_ddot[0], ang.chi_ddot[0]])
    return pb * scale, m / np.linalg.norm(m), y, yd, ydd


FILTER_STEP_MAX_S = 0.1
"""Longest step of the command filter, s: the period of the slowest control rate the
mission config allows (10 Hz). A longer gap is integrated in sub-steps of at most this."""


def command(
    state: GuidanceState, r: FloatArray, t: float, params: GuidanceParams
) -> tuple[FloatArray, FloatArray, GuidanceState]:
    """The leader's command [v_g^c, gamma^c, chi^c], its rate, and the new state at time t."""
    if not (np.isfinite(r).all() and math.isfinite(t)):
        raise PathError("guidance needs a finite position and time")
    dt = t - state.t
    if dt < 0:
        raise PathError(f"time went backwards: {t} < {state.t}")
    track = state.track
    if track is None or track.radius_nominal_m != params.turn_radius_m:
        track = Track.of(state.path, params.turn_radius_m)
    if state.track_s is None:  # a new path: search all of it
        s = track.project(r, -math.inf, math.inf)
    else:
        window_end = state.track_s + params.progress_window_m
        s = max(track.project(r, state.track_s, window_end), state.track_s)
    p_bar, tan, ff, ffd, ffdd = _feed_forward(track, s, params.cruise_speed_m_s, params)
    e = r - p_bar  # from the smoothed track, the one the feed-forward flies
    h = math.hypot(tan[0], tan[1])
    if h > 1e-9:
        e_h = float(-tan[1] * e[0] + tan[0] * e[1]) / h
        e_v = float(-tan[2] * (tan[0] * e[0] + tan[1] * e[1]) + h * h * e[2]) / h
    else:  # a vertical tangent: no horizontal frame (outside the climb limits)
        e_h, e_v = 0.0, 0.0
    k = params.cross_track_gain_per_s / params.cruise_speed_m_s  # rad per m, linear gain
    fb_chi = (
        -params.approach_angle_rad
        * (2 / math.pi)
        * math.atan(k * (math.pi / 2) / params.approach_angle_rad * e_h)
    )
    fb_gamma = (
        -params.vertical_approach_angle_rad
        * (2 / math.pi)
        * math.atan(k * (math.pi / 2) / params.vertical_approach_angle_rad * e_v)
    )
    tau = params.response_lag_s
    u = np.array(
        [params.cruise_speed_m_s, ff[0] + tau * ffd[0] + fb_gamma, ff[1] + tau * ffd[1] + fb_chi]
    )
    ud = np.array([0.0, ffd[0] + tau * ffdd[0], ffd[1] + tau * ffdd[1]])
    udd = np.array([0.0, ffdd[0], ffdd[1]])
    if abs(u[1]) >= params.gamma_max_rad:  # the target sits on the limit
        u[1] = math.copysign(params.gamma_max_rad, u[1])
        ud[1] = udd[1] = 0.0
    # A gap longer than FILTER_STEP_MAX_S (a stalled loop) is integrated in equal sub-steps
    # towards the same target: one explicit step of w dt >> 1 overshoots, and a speed
    # command went negative after a 1-2 s stall. Periods up to it (every control rate the
    # config allows) take exactly one step, as before.
    n = max(1, math.ceil(dt / FILTER_STEP_MAX_S - 1e-9))
    h_step = dt / n
    y_new, yd_new = state.cmd, state.cmd_rate
    w = params.bandwidth_rad_s
    for _ in range(n):
        y, yd = y_new, yd_new
        err = u - (y + yd * h_step)  # against the filter carried on: no one-period lead
        err[2] = float(wrap_angle(err[2]))
        ydd = np.clip(udd + w * w * err + 2.0 * w * (ud - yd), -params.accel_max,
                      params.accel_max)
        yd_new = np.clip(yd + ydd * h_step, -params.rate_max, params.rate_max)
        y_new = y + yd_new * h_step
        if abs(y_new[1]) > params.gamma_max_rad:  # clamped: the command stops moving
            y_new[1] = math.copysign(params.gamma_max_rad, y_new[1])
            yd_new[1] = 0.0
        y_new[2] = float(wrap_angle(y_new[2]))
    new = replace(
        state,
        progress_m=max(track.polyline_progress(s), state.progress_m, 0.0),
        cmd=y_new,
        cmd_rate=yd_new,
        t=t,
        track_s=s,
        track=track,
        errors=(e_h, e_v),
    )
    return y_new, yd_new, new


def finished(state: GuidanceState) -> bool:
    """True once the leader's progress reached the path's end."""
    return state.progress_m >= state.path.length - 1e-6
