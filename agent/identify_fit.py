"""Fitting eq. (3) plus saturation to recorded step responses (issue 9 item 8). Pure numpy.

Two models, both fitted by least squares on the recorded response (the simulated output
against the measured one, each recorded segment simulated from its measured start):

- :func:`fit_lag`, one channel of eq. (3) with a rate limit (speed v_g with c1, course chi
  with c3 and the turn-rate limit)::

      x' = clip(c (u - x), -r, r)                                          (3 + saturation)

  ``u`` the command actually sent (held between samples), ``c`` the bandwidth, ``r`` the
  rate limit (inf: none). The solution over a sample interval is exact: while
  ``|c (u - x)| > r`` the output ramps at ``r``, then the error decays as ``exp(-c t)``.

- :func:`fit_climb`, the flight-path channel behind an altitude-holding autopilot: the
  plane outputs command altitudes, not gamma, so gamma^c is the autopilot's own::

      gamma^c = clip(asin(clip(k (h^c - h), -w, w) / v), -gamma_max, gamma_max)
      gamma'  = c2 (gamma^c - gamma),   h' = v sin gamma                    (3, altitude loop)

  with c2 and the altitude gain k fitted; the climb limit w is the largest climb rate seen
  and gamma_max the largest |gamma| seen, used when the fit with them beats the fit
  without limits (the climb saturated: :attr:`ClimbFit.saturated`); otherwise the loop is
  fitted unclipped and w, gamma_max are only lower bounds.

The search is a log-spaced grid over the parameters evaluated for all candidates at once,
then two finer grids around the best; no scipy. Angles are radians, times seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class FitError(ValueError):
    """The record cannot be fitted (too short, not finite, no step in it)."""


@dataclass(frozen=True, kw_only=True)
class LagFit:
    """Result of :func:`fit_lag`."""

    c_per_s: float
    """Bandwidth c of eq. (3), 1/s."""
    rate_max: float
    """Fitted rate limit r (units of x per s); inf when the record shows no saturation."""
    rate_observed: bool
    """The rate limit was active in the record (so :attr:`rate_max` is identified)."""
    rate_seen: float
    """Largest |x'| seen (:func:`max_rate`), units/s."""
    rms: float
    """RMS residual of the fit, units of x."""
    samples: int
    """Samples used."""


@dataclass(frozen=True, kw_only=True)
class ClimbFit:
    """Result of :func:`fit_climb`."""

    c2_per_s: float
    """Flight-path-angle bandwidth c2, 1/s."""
    altitude_gain_per_s: float
    """The autopilot's altitude gain k (climb rate per metre of altitude error), 1/s."""
    climb_rate_max_m_s: float
    """Largest |climb rate| seen, m/s (the climb limit w when :attr:`saturated`)."""
    gamma_max_rad: float
    """Largest |gamma| seen, rad."""
    saturated: bool
    """The altitude loop asked for more than w (so w is the climb limit, not a lower bound)."""
    rms_m: float
    """RMS altitude residual, m."""
    rms_gamma_rad: float
    """RMS flight-path-angle residual, rad."""
    samples: int


def _check(t: FloatArray, *arrays: FloatArray, min_samples: int = 10) -> None:
    if t.ndim != 1 or t.size < min_samples:
        raise FitError(f"need at least {min_samples} samples, got {t.size}")
    for a in arrays:
        if a.shape != t.shape:
            raise FitError(f"arrays must have the time's shape {t.shape}, got {a.shape}")
    for a in (t, *arrays):
        if not np.isfinite(a).all():
            raise FitError("the record must be finite")
    if not (np.diff(t) > 0).all():
        raise FitError("times must increase")


def lag_step(x: FloatArray, u: FloatArray, c: FloatArray, r: FloatArray,
             dt: float) -> FloatArray:
    """Exact solution of ``x' = clip(c (u - x), -r, r)`` over ``dt`` with ``u`` held
    (element-wise over candidate parameters)."""
    e0 = u - x
    with np.errstate(invalid="ignore", divide="ignore"):
        return _lag_step(e0, u, c, r, dt)


def _lag_step(e0: FloatArray, u: FloatArray, c: FloatArray, r: FloatArray,
              dt: float) -> FloatArray:
    a = np.abs(e0)
    s = np.sign(e0)
    knee = r / c  # |e| below which the lag is linear
    ts = np.where(a > knee, (a - knee) / r, 0.0)  # time spent on the ramp
    ramp_end = a - r * np.minimum(ts, dt)
    decay = np.where(ts < dt, np.exp(-c * np.maximum(dt - ts, 0.0)), 1.0)
    e1 = s * np.where(a > knee, np.where(ts >= dt, ramp_end, knee * decay), a * decay)
    return np.asarray(u - e1, dtype=np.float64)


def simulate_lag(t: FloatArray, u: FloatArray, x_meas: FloatArray, c: FloatArray,
                 r: FloatArray, starts: FloatArray | None = None) -> FloatArray:
    """Simulated outputs (K, n) for K candidates (c, r); each segment starts from the
    measured value at the indices in ``starts`` (default: index 0 only). ``u[k]`` is the
    command held over [t_k, t_k+1)."""
    n = t.size
    c = np.atleast_1d(np.asarray(c, dtype=np.float64))
    r = np.atleast_1d(np.asarray(r, dtype=np.float64))
    reset = np.zeros(n, dtype=bool)
    reset[0] = True
    if starts is not None:
        reset[np.asarray(starts, dtype=np.int64)] = True
    out = np.empty((c.size, n))
    x = np.full(c.size, x_meas[0])
    for k in range(n):
        if reset[k]:
            x = np.full(c.size, x_meas[k])
        out[:, k] = x
        if k + 1 < n:
            x = lag_step(x, np.full(c.size, u[k]), c, r, float(t[k + 1] - t[k]))
    return out


def max_rate(t: FloatArray, x: FloatArray, window_s: float = 0.25) -> float:
    """Largest |x'| seen, as the largest difference over ``window_s`` (so sample noise
    does not pass for a rate), units of x per s."""
    dt = float(np.median(np.diff(t)))
    m = max(1, int(round(window_s / dt)))
    if t.size <= m:
        m = t.size - 1
    return float(np.max(np.abs(x[m:] - x[:-m]) / (t[m:] - t[:-m])))


def _smooth(t: FloatArray, x: FloatArray, window_s: float = 0.25) -> FloatArray:
    """Moving average over ``window_s`` (for the largest |x| seen, not for fitting)."""
    dt = float(np.median(np.diff(t)))
    m = max(1, min(int(round(window_s / dt)), x.size))
    return np.asarray(np.convolve(x, np.ones(m) / m, mode="valid"), dtype=np.float64)


def fit_lag(t: FloatArray, x: FloatArray, u: FloatArray, *,
            starts: FloatArray | None = None, c_range: tuple[float, float] = (0.02, 50.0),
            rate_limited: bool = True) -> LagFit:
    """Fit ``x' = clip(c (u - x), -r, r)`` to a record (module docstring).

    ``t`` times (s, increasing), ``x`` the measured output, ``u`` the command in force at
    each sample (an angle: unwrapped, continuous with ``x``), ``starts`` indices where a
    segment restarts from the measurement. The rate limit is reported as observed when the
    fitted lag would have asked for more than 1.15 r somewhere in the record and the fit
    with it is better than without a limit by at least 5 % in the sum of squares.
    """
    t = np.asarray(t, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    _check(t, x, u)
    if float(np.ptp(u)) <= 0.0:
        raise FitError("the command never changes: no step to fit")
    seen = max_rate(t, x)

    def sse(c: FloatArray, r: FloatArray) -> FloatArray:
        sim = simulate_lag(t, u, x, c, r, starts)
        return np.asarray(((sim - x[None, :]) ** 2).sum(axis=1), dtype=np.float64)

    lo, hi = math.log(c_range[0]), math.log(c_range[1])
    r_lo, r_hi = math.log(max(seen, 1e-9) * 0.3), math.log(max(seen, 1e-9) * 3.0)
    best_c, best_r = math.exp(0.5 * (lo + hi)), math.inf
    spans = (hi - lo, r_hi - r_lo)
    centre = (0.5 * (lo + hi), 0.5 * (r_lo + r_hi))
    for _ in range(4):
        cs = np.linspace(centre[0] - spans[0] / 2, centre[0] + spans[0] / 2, 41)
        rs = np.linspace(centre[1] - spans[1] / 2, centre[1] + spans[1] / 2, 21) \
            if rate_limited else np.array([math.inf])
        C, R = np.meshgrid(np.exp(cs), np.exp(rs) if rate_limited else rs)
        C, R = C.ravel(), R.ravel()
        if rate_limited:  # no limit at all is always a candidate
            C = np.concatenate([C, np.exp(cs)])
            R = np.concatenate([R, np.full(cs.size, math.inf)])
        s = sse(C, R)
        i = int(np.argmin(s))
        best_c, best_r = float(C[i]), float(R[i])
        spans = (spans[0] / 8.0, spans[1] / 8.0)
        centre = (math.log(best_c), math.log(best_r) if math.isfinite(best_r) else centre[1])
    s_best = float(sse(np.array([best_c]), np.array([best_r]))[0])
    s_free = float(sse(np.array([best_c]), np.array([math.inf]))[0])
    demand = best_c * float(np.max(np.abs(u - x)))
    observed = bool(math.isfinite(best_r) and demand > 1.15 * best_r and
                    s_best < 0.95 * s_free)
    return LagFit(c_per_s=best_c, rate_max=best_r if observed else math.inf,
                  rate_observed=observed, rate_seen=seen,
                  rms=math.sqrt(s_best / t.size), samples=int(t.size))


def simulate_climb(t: FloatArray, h_cmd: FloatArray, v: FloatArray, h0: float,
                   gamma0: float, c2: FloatArray, k: FloatArray, w: float,
                   gamma_max: float, substeps: int = 4) -> tuple[FloatArray, FloatArray]:
    """Altitude and gamma (K, n) of the altitude-loop model (module docstring) for K
    candidates (c2, k); gamma^c is recomputed ``substeps`` times per sample interval."""
    c2 = np.atleast_1d(np.asarray(c2, dtype=np.float64))
    k = np.atleast_1d(np.asarray(k, dtype=np.float64))
    n = t.size
    hs, gs = np.empty((c2.size, n)), np.empty((c2.size, n))
    h = np.full(c2.size, h0)
    g = np.full(c2.size, gamma0)
    for i in range(n):
        hs[:, i], gs[:, i] = h, g
        if i + 1 == n:
            break
        dt = float(t[i + 1] - t[i]) / substeps
        vi = max(float(v[i]), 1e-3)
        for _ in range(substeps):
            climb = np.clip(k * (h_cmd[i] - h), -w, w)
            gc = np.clip(np.arcsin(np.clip(climb / vi, -1.0, 1.0)), -gamma_max, gamma_max)
            g1 = gc + (g - gc) * np.exp(-c2 * dt)
            h = h + vi * 0.5 * (np.sin(g) + np.sin(g1)) * dt
            g = g1
    return hs, gs


def fit_climb(t: FloatArray, h: FloatArray, gamma: FloatArray, v: FloatArray,
              h_cmd: FloatArray, *, c_range: tuple[float, float] = (0.05, 50.0),
              k_range: tuple[float, float] = (0.02, 5.0)) -> ClimbFit:
    """Fit the altitude-loop model (module docstring) to a record of altitude steps:
    ``h`` altitude (m), ``gamma`` flight-path angle (rad), ``v`` speed (m/s), ``h_cmd``
    the altitude target in force. The cost is the altitude residual over the altitude
    step (m) plus the gamma residual scaled by the speed over 1 s (m)."""
    t, h, gamma, v, h_cmd = (np.asarray(a, dtype=np.float64) for a in (t, h, gamma, v, h_cmd))
    _check(t, h, gamma, v, h_cmd)
    if float(np.ptp(h_cmd)) <= 0.0:
        raise FitError("the altitude target never changes: no step to fit")
    w = float(np.max(np.abs(_smooth(t, v * np.sin(gamma)))))
    gmax = float(np.max(np.abs(_smooth(t, gamma))))
    if w <= 0.0 or gmax <= 0.0:
        raise FitError("the vehicle never climbed")
    vscale = float(np.mean(v))

    def cost(c2: FloatArray, k: FloatArray, w_: float, g_: float) -> FloatArray:
        hs, gs = simulate_climb(t, h_cmd, v, float(h[0]), float(gamma[0]), c2, k, w_, g_)
        return np.asarray(((hs - h) ** 2).sum(axis=1) +
                          ((vscale * (gs - gamma)) ** 2).sum(axis=1), dtype=np.float64)

    def search(w_: float, g_: float) -> tuple[float, float, float]:
        lo = (math.log(c_range[0]), math.log(k_range[0]))
        hi = (math.log(c_range[1]), math.log(k_range[1]))
        spans = (hi[0] - lo[0], hi[1] - lo[1])
        centre = (0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]))
        best, s_best = (math.exp(centre[0]), math.exp(centre[1])), math.inf
        for _ in range(4):
            cs = np.exp(np.linspace(centre[0] - spans[0] / 2, centre[0] + spans[0] / 2, 25))
            ks = np.exp(np.linspace(centre[1] - spans[1] / 2, centre[1] + spans[1] / 2, 25))
            C, K = np.meshgrid(cs, ks)
            s = cost(C.ravel(), K.ravel(), w_, g_)
            i = int(np.argmin(s))
            best, s_best = (float(C.ravel()[i]), float(K.ravel()[i])), float(s[i])
            spans = (spans[0] / 6.0, spans[1] / 6.0)
            centre = (math.log(best[0]), math.log(best[1]))
        return best[0], best[1], s_best

    # with the limits seen, and without limits (a loop that never saturated must not be
    # clipped at the largest climb it happened to reach)
    limited = search(w, gmax)
    free = search(math.inf, 0.5 * math.pi - 1e-3)
    demand = limited[1] * float(np.max(np.abs(h_cmd - h)))
    saturated = bool(limited[2] < 0.95 * free[2] and demand > 1.15 * w)
    c2, k, _ = limited if saturated else free
    w_fit, g_fit = (w, gmax) if saturated else (math.inf, 0.5 * math.pi - 1e-3)
    hs, gs = simulate_climb(t, h_cmd, v, float(h[0]), float(gamma[0]), np.array([c2]),
                            np.array([k]), w_fit, g_fit)
    return ClimbFit(c2_per_s=c2, altitude_gain_per_s=k, climb_rate_max_m_s=w,
                    gamma_max_rad=gmax, saturated=saturated,
                    rms_m=float(np.sqrt(np.mean((hs[0] - h) ** 2))),
                    rms_gamma_rad=float(np.sqrt(np.mean((gs[0] - gamma) ** 2))),
                    samples=int(t.size))


def segment_starts(u: FloatArray) -> FloatArray:
    """Indices where the command changes (each step a segment), with 0."""
    u = np.asarray(u, dtype=np.float64)
    idx = np.flatnonzero(np.diff(u) != 0.0) + 1
    return np.concatenate([[0], idx]).astype(np.float64)


__all__ = ["ClimbFit", "FitError", "LagFit", "fit_climb", "fit_lag", "lag_step", "max_rate",
           "segment_starts", "simulate_climb", "simulate_lag"]
