"""Formation geometry, SPEC §4: shapes in O_r, smoothed spacing d_FR, offsets delta
with their first and second derivatives. Pure numpy.

The *leader reference* rho is what a follower needs of the leader: a flat float
vector of length :data:`REF_DIM` (batched as (M, REF_DIM))::

    rho = [r (3), v (3), a (3), j (3), d, d_dot, d_ddot]

- ``r, v, a, j``: the leader's position, velocity, acceleration and jerk in G (ENU, m,
  m/s, m/s^2, m/s^3);
- ``d, d_dot, d_ddot``: the formation reference spacing d_FR (m) in force and its
  derivatives (smoothed, see :class:`SpacingProfile`).

Follower i's offset from the leader is ``delta_i = d R(leader) s_i`` with ``s_i`` its unit
slot in O_r (forward, right, down) and ``R`` the frame of :mod:`agent.frames`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from agent.frames import angles_from_kinematics, frame_jet, rotate

FloatArray = npt.NDArray[np.float64]

REF_DIM = 15
R_, V_, A_, J_ = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
D_, DD_, DDD_ = 12, 13, 14

SHAPES = ("diamond", "square", "wedge", "line")
"""Shape presets; ``custom`` offsets are given explicitly."""


class FormationError(ValueError):
    """A formation configuration that cannot be flown."""


def make_reference(
    r: FloatArray, v: FloatArray, a: FloatArray, j: FloatArray, spacing: Sequence[float]
) -> FloatArray:
    """Pack one leader reference rho (REF_DIM,) from its parts."""
    rho = np.empty(REF_DIM)
    rho[R_], rho[V_], rho[A_], rho[J_] = r, v, a, j
    rho[D_], rho[DD_], rho[DDD_] = spacing
    return rho


def shape_offsets(shape: str, n: int) -> FloatArray:
    """Unit slots (n, 3) in O_r (forward, right, down) for a preset shape.

    - ``diamond`` (the paper's default; n = 4): the leader in the middle of a horizontal
      diamond, followers on the left, in front, on the right and behind;
    - ``square`` (n = 4): followers at the corners of a square centred on the leader,
      sides along and across the flight direction;
    - ``wedge`` (any n): a V behind the leader, pairs right/left at 45 degrees, pair k
      at k times the spacing;
    - ``line`` (any n): line abreast, pairs right/left, pair k at k times the spacing.

    The nearest slot is at one spacing unit from the leader.
    """
    if n < 1:
        raise FormationError("a formation needs at least one follower")
    if shape == "diamond":
        _need_four(shape, n)
        return np.array([[0, -1, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0]], dtype=np.float64)
    if shape == "square":
        _need_four(shape, n)
        h = math.sqrt(0.5)
        return np.array([[-h, -h, 0], [h, h, 0], [-h, h, 0], [h, -h, 0]], dtype=np.float64)
    if shape in ("wedge", "line"):
        k = np.arange(n) // 2 + 1.0
        side = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
        out = np.zeros((n, 3))
        if shape == "wedge":
            h = math.sqrt(0.5)
            out[:, 0] = -h * k
            out[:, 1] = h * k * side
        else:
            out[:, 1] = k * side
        return out
    raise FormationError(f"unknown shape {shape!r}; presets are {', '.join(SHAPES)} or custom")


def _need_four(shape: str, n: int) -> None:
    if n != 4:
        raise FormationError(
            f"shape {shape!r} has 4 slots but the swarm has {n} followers; "
            "use 'wedge', 'line' or custom offsets"
        )


def custom_offsets(offsets: Any, n: int) -> FloatArray:
    """Validate custom slots (n, 3) in O_r, in units of the spacing d_FR."""
    try:
        arr = np.array(offsets, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise FormationError(f"custom offsets must be numeric: {exc}") from None
    if arr.shape != (n, 3):
        raise FormationError(f"custom offsets must have shape ({n}, 3), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise FormationError("custom offsets must be finite")
    norms = np.linalg.norm(arr, axis=1)
    if (norms < 1e-6).any():
        raise FormationError("a custom slot may not sit on the leader (zero offset)")
    diff = np.linalg.norm(arr[:, None, :] - arr[None, :, :], axis=-1) + np.eye(n)
    if (diff < 1e-6).any():
        raise FormationError("two followers share a custom slot")
    return arr


class OffsetJet(NamedTuple):
    """delta, delta_dot, delta_ddot in G, each (M, 3)."""

    delta: FloatArray
    delta_dot: FloatArray
    delta_ddot: FloatArray


def offsets_jet(rho: FloatArray, slots: FloatArray) -> OffsetJet:
    """Offsets delta_i = d R s_i and their derivatives, computed (not assumed zero)::

    delta_dot  = d' R s + d R' s
    delta_ddot = d'' R s + 2 d' R' s + d R'' s

    ``rho`` is (REF_DIM,) for one leader reference shared by all followers, or
    (M, REF_DIM) with one (estimated) reference per follower; ``slots`` is (M, 3).
    """
    if rho.ndim == 1:  # one frame for everybody: compute it once
        ref = rho[None, :]
        frame = frame_jet(angles_from_kinematics(ref[:, V_], ref[:, A_], ref[:, J_]))
        Rs, Rds, Rdds = slots @ frame.R[0].T, slots @ frame.R_dot[0].T, slots @ frame.R_ddot[0].T
    else:
        ref = rho
        frame = frame_jet(angles_from_kinematics(ref[:, V_], ref[:, A_], ref[:, J_]))
        Rs = rotate(frame.R, slots)
        Rds = rotate(frame.R_dot, slots)
        Rdds = rotate(frame.R_ddot, slots)
    d, dd, ddd = ref[:, D_, None], ref[:, DD_, None], ref[:, DDD_, None]
    return OffsetJet(d * Rs, dd * Rs + d * Rds, ddd * Rs + 2.0 * dd * Rds + d * Rdds)


@dataclass(frozen=True, kw_only=True)
class SpacingLimits:
    """Bounds on the reference spacing d_FR and on how fast it may change."""

    d_min_m: float = 25.0
    """Smallest spacing (r_safe / 2 with r_safe = 50 m), m."""
    d_max_m: float = 100.0
    """Largest spacing (R'_safe / 2 with R'_safe = 200 m), m."""
    rate_max_m_s: float = 20.0
    """Largest |d_dot| of a change from rest, m/s."""
    accel_max_m_s2: float = 8.0
    """Largest |d_ddot| of a change from rest, m/s^2."""
    min_duration_s: float = 1.0
    """Shortest spacing change, s."""

    def __post_init__(self) -> None:
        vals = (self.d_min_m, self.d_max_m, self.rate_max_m_s, self.accel_max_m_s2)
        if not all(math.isfinite(v) and v > 0 for v in (*vals, self.min_duration_s)):
            raise FormationError(f"spacing limits must be finite and > 0: {self}")
        if self.d_min_m > self.d_max_m:
            raise FormationError("spacing limits need d_min <= d_max")


@dataclass(frozen=True)
class SpacingProfile:
    """A smoothed spacing change: a quintic from (d0, d0', d0'') at t0 to (d1, 0, 0) at t0+T.

    Position, rate and acceleration stay continuous through a retarget, and for a change
    from rest ``|d'| <= rate_max`` and ``|d''| <= accel_max``: a minimum-jerk step of size
    D over T peaks at 1.875 D/T in rate and 5.774 D/T^2 in acceleration.
    """

    t0: float
    duration: float
    target: float
    coeffs: tuple[float, float, float, float, float, float]

    @classmethod
    def constant(cls, d: float, t0: float = 0.0) -> SpacingProfile:
        return cls(t0, 0.0, d, (d, 0.0, 0.0, 0.0, 0.0, 0.0))

    def evaluate(self, t: float) -> tuple[float, float, float]:
        """(d, d_dot, d_ddot) at time t."""
        if not math.isfinite(t):
            raise FormationError(f"spacing profile evaluated at a non-finite time {t}")
        tau = t - self.t0
        if tau >= self.duration:
            return (self.target, 0.0, 0.0)
        tau = max(tau, 0.0)
        c0, c1, c2, c3, c4, c5 = self.coeffs
        d = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        dd = c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5)))
        ddd = 2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5))
        return (d, dd, ddd)

    def retarget(self, t: float, target: float, limits: SpacingLimits) -> SpacingProfile:
        """A new profile from the state at ``t`` to ``target`` (clipped to the limits)."""
        if not math.isfinite(target):
            raise FormationError(f"spacing target must be finite, got {target}")
        d1 = min(max(target, limits.d_min_m), limits.d_max_m)
        d0, v0, a0 = self.evaluate(t)
        delta = d1 - d0
        if abs(delta) < 1e-9 and abs(v0) < 1e-9 and abs(a0) < 1e-9:
            return SpacingProfile.constant(d1, t)
        T = max(
            limits.min_duration_s,
            1.875 * abs(delta) / limits.rate_max_m_s + 2.0 * abs(v0) / limits.accel_max_m_s2,
            math.sqrt(5.774 * abs(delta) / limits.accel_max_m_s2),
        )
        # Quintic with p(0)=d0, p'(0)=v0, p''(0)=a0, p(T)=d1, p'(T)=p''(T)=0.
        c3 = (20 * delta - 12 * v0 * T - 3 * a0 * T**2) / (2 * T**3)
        c4 = (-30 * delta + 16 * v0 * T + 3 * a0 * T**2) / (2 * T**4)
        c5 = (12 * delta - 6 * v0 * T - a0 * T**2) / (2 * T**5)
        return SpacingProfile(t, T, d1, (d0, v0, a0 / 2, c3, c4, c5))


def change_duration_s(delta_m: float, limits: SpacingLimits) -> float:
    """Duration of a spacing change of |delta_m| from rest, s (what :meth:`SpacingProfile.
    retarget` gives: max(min_duration, 1.875 |D| / rate_max, sqrt(5.774 |D| / accel_max)));
    0 for no change."""
    d = abs(delta_m)
    if d < 1e-9:
        return 0.0
    return max(
        limits.min_duration_s,
        1.875 * d / limits.rate_max_m_s,
        math.sqrt(5.774 * d / limits.accel_max_m_s2),
    )


@dataclass(frozen=True)
class SpacingSchedule:
    """Look-ahead spacing along a plan (SPEC §4): narrow early, widen late.

    Built from the plan's vertex arc lengths ``cum`` (polyline, m), its safety radii R_i and
    the leader guidance's fillet tangent lengths t_k (:attr:`agent.guidance.Track.tangent`).
    :meth:`target` gives, at the leader's progress s (polyline arc length, as
    :attr:`agent.guidance.GuidanceState.progress_m`) and speed v, the d_FR to retarget the
    :class:`SpacingProfile` to, such that the spacing in force never exceeds R_i / 2 of a
    segment any vehicle is in. With E = ``slot_extent`` (the farthest slot, in spacing
    units) a formation at spacing d around the leader at s covers [s - E d, s + E d]; the
    fillet at vertex k bends the track within t_k of it. So segment i (h_i = R_i / 2 clipped
    to the limits) needs d <= h_i while the leader is in

        [S_i, B_i),  B_i = cum_i+1 + t_i+1 + E h_i            (the last vehicle has left)
                     S_i = cum_i - t_i - E P_i - v (T(P_i - h_i) + reaction)

    T(D) the duration of a change of D from rest (:func:`change_duration_s`) and P_i the
    widest spacing the formation may have while it approaches: the largest h_j of the
    segments j < i the leader can be in within the worst-case reach cum_i - t_i - E d_max -
    v (T(d_max - h_i) + reaction). The target is min{h_i : S_i <= s < B_i}. Then changes are
    kept apart so that each one starts from rest and completes before the next begins (at
    speed v): a rise too short to complete before the next change is dropped (a peak is
    lowered to the higher of its neighbours, a step up waits: never widen for a stretch too
    short to widen and narrow again); a step down that would still be running when a
    further step down starts is merged into one change to the lower level that completes
    where the first one would have (so it starts earlier). Merges only lower the spacing or
    narrow earlier, so every constraint still holds. A pure function of (s, v): a new plan
    or a refreshed R sequence builds a new schedule.
    """

    cum: FloatArray
    """(P,) polyline arc length at each vertex, m."""
    half: FloatArray
    """(P-1,) h_i = clip(R_i / 2, d_min, d_max) per segment, m."""
    tangents: FloatArray
    """(P,) fillet tangent length at each vertex (0 at both ends), m."""
    limits: SpacingLimits
    slot_extent: float
    """E: the farthest slot from the leader, in spacing units (1 for the diamond)."""
    reaction_s: float
    """Time between the target changing and the profile being retargeted (up to one control
    period) plus margin, s."""
    _memo: dict[float, tuple[FloatArray, FloatArray]] = field(
        default_factory=dict, compare=False, repr=False
    )
    """Plateaus by speed (a cache of :meth:`plateaus`, which is a pure function)."""

    @classmethod
    def of(
        cls,
        cum: Any,
        radii: Any,
        limits: SpacingLimits,
        *,
        slot_extent: float = 1.0,
        tangents_m: Any = None,
        reaction_s: float = 0.04,
    ) -> SpacingSchedule:
        """Validate and build; ``cum`` (P,) increasing from 0, ``radii`` (P-1,) > 0."""
        try:
            c = np.array(cum, dtype=np.float64)
            r = np.array(radii, dtype=np.float64)
            t = np.zeros(c.shape) if tangents_m is None else np.array(tangents_m, np.float64)
        except (TypeError, ValueError) as exc:
            raise FormationError(f"spacing schedule needs numeric inputs: {exc}") from None
        if c.ndim != 1 or c.size < 2 or r.shape != (c.size - 1,) or t.shape != c.shape:
            raise FormationError(
                f"spacing schedule needs cum (P,), radii (P-1,), tangents (P,): got "
                f"{c.shape}, {r.shape}, {t.shape}"
            )
        if not (np.isfinite(c).all() and np.isfinite(r).all() and np.isfinite(t).all()):
            raise FormationError("spacing schedule inputs must be finite")
        if (np.diff(c) <= 0).any() or (r <= 0).any() or (t < 0).any():
            raise FormationError("cum must increase, radii be > 0 and tangents >= 0")
        if not (math.isfinite(slot_extent) and slot_extent > 0):
            raise FormationError(f"slot_extent must be finite and > 0, got {slot_extent}")
        if not (math.isfinite(reaction_s) and reaction_s >= 0):
            raise FormationError(f"reaction_s must be finite and >= 0, got {reaction_s}")
        half = np.clip(r / 2.0, limits.d_min_m, limits.d_max_m)
        return cls(c, half, t, limits, float(slot_extent), float(reaction_s))

    def windows(self, speed_m_s: float) -> tuple[FloatArray, FloatArray]:
        """(S, B): per segment, the leader progress from which d <= h_i must be asked for,
        and up to which it must hold (the first S is -inf and the last B +inf), m."""
        v = self._speed(speed_m_s)
        n, h, c, t, e = self.half.size, self.half, self.cum, self.tangents, self.slot_extent
        lim = self.limits
        lag = v * self.reaction_s
        S = np.full(n, -math.inf)
        B = np.full(n, math.inf)
        B[:-1] = c[1:-1] + t[1:-1] + e * h[:-1]
        for i in range(1, n):
            x = c[i] - t[i] - e * lim.d_max_m - v * change_duration_s(lim.d_max_m - h[i], lim)
            reach = [j for j in range(i) if c[j + 1] >= x - lag]
            p = max(float(h[j]) for j in reach)
            S[i] = c[i] - t[i] - e * max(p, h[i]) - lag
            if p > h[i]:
                S[i] -= v * change_duration_s(p - h[i], lim)
        return S, B

    def plateaus(self, speed_m_s: float) -> tuple[FloatArray, FloatArray]:
        """The target as a step function of progress: (starts (K,), levels (K,)); level k
        holds on [starts_k, starts_k+1) (starts_0 = -inf)."""
        v = self._speed(speed_m_s)
        S, B = self.windows(v)
        cuts = np.unique(np.concatenate((S[np.isfinite(S)], B[np.isfinite(B)])))
        starts = [-math.inf, *cuts.tolist()]
        levels = []
        for k, a in enumerate(starts):
            probe = a + 1e-6 if k > 0 else (cuts[0] - 1.0 if cuts.size else 0.0)
            on = (S <= probe) & (probe < B)
            levels.append(float(self.half[on].min()) if on.any() else self.limits.d_max_m)
        st, lv = _squash(starts, levels)
        changed = True
        while changed:
            changed = False
            for k in range(1, len(st)):
                done = st[k] + v * change_duration_s(lv[k] - lv[k - 1], self.limits)
                if k + 1 >= len(st) or done <= st[k + 1] + 1e-9:
                    continue
                up, next_up = lv[k] > lv[k - 1], lv[k + 1] > lv[k]
                if up and not next_up:  # a peak: lower it to the higher neighbour
                    lv[k] = max(lv[k - 1], lv[k + 1])
                elif up:  # a rise interrupted by a further rise: wait
                    lv[k] = lv[k - 1]
                elif not next_up:  # a step down still running at the next: merge, earlier
                    lv[k] = lv[k + 1]
                    st[k] = min(st[k], done - v * change_duration_s(lv[k - 1] - lv[k], self.limits))
                else:  # a valley left before its narrowing ends: widen later
                    lv[k + 1] = lv[k]
                st, lv = _squash(st, lv)
                changed = True
                break
        return np.array(st), np.array(lv)

    def target(self, s: float, speed_m_s: float) -> float:
        """d_FR to ask for at leader progress s (m) and speed v (m/s)."""
        if not math.isfinite(s):
            raise FormationError(f"spacing schedule evaluated at a non-finite progress {s}")
        starts, levels = self.steps(speed_m_s)
        return float(levels[int(np.searchsorted(starts, s, side="right")) - 1])

    def steps(self, speed_m_s: float) -> tuple[FloatArray, FloatArray]:
        """:meth:`plateaus` at speed v, memoized: what :meth:`target` looks up and what the
        leader publishes (``wire.Formation``'s ``spacing_levels_m`` and, without the
        leading -inf, ``spacing_from_m``)."""
        v = self._speed(speed_m_s)
        if v not in self._memo:
            if len(self._memo) > 64:
                self._memo.clear()
            self._memo[v] = self.plateaus(v)
        return self._memo[v]

    @staticmethod
    def _speed(speed_m_s: float) -> float:
        if not (math.isfinite(speed_m_s) and speed_m_s > 0):
            raise FormationError(f"spacing schedule needs a finite speed > 0, got {speed_m_s}")
        return float(speed_m_s)


def _squash(starts: Sequence[float], levels: Sequence[float]) -> tuple[list[float], list[float]]:
    """Merge consecutive equal levels (and out-of-order starts) of a step function."""
    st: list[float] = []
    lv: list[float] = []
    for a, level in zip(starts, levels, strict=True):
        while st and a <= st[-1]:  # a start moved earlier: it covers the steps before it
            st.pop()
            lv.pop()
        if lv and abs(level - lv[-1]) < 1e-9:
            continue
        st.append(a)
        lv.append(level)
    return st, lv
