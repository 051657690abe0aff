"""Seeded planning scenes of SPEC §5 (pure numpy): box, conical peaks, no-fly spheres, target.

Frame G (ENU, metres). The three environments differ only in the number of spheres:
simple / general / complex = 10 / 15 / 20 spheres of radius 200 m (sphere volume share
6.70 / 10.05 / 13.40 % of the 2500 x 2500 x 800 m box), always with 8 cones standing on
z = 0, which is also the ground: an obstacle surface like the others
(``ObstacleSet.ground_z = 0``; SPEC §5: a valid path keeps z >= r_safe). Sphere centres are
uniform in the box; cone sizes are not in the paper and are drawn
from :class:`SceneConfig` ranges. Rejection sampling keeps every obstacle surface at least
``keep_out_m`` away from the start and from the target centre, so no obstacle covers either.
A mission scene may also ask for a clear *departure* (``make_scene(..., departure=...)``):
every obstacle surface then keeps ``clearance_m`` from the segment start -> start +
``length_m`` * direction (rejected draws are re-drawn from the same seeded generator, so
it stays reproducible); without it the draws are exactly the planning benchmark's.

Dynamic changes (:func:`step`): each sphere is re-initialised with probability sigma0
(paper: when a random factor sigma < sigma0 = 0.05), never within a keep-out of the swarm.
Cones are terrain and stay put unless ``move_cones`` is set.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from gcs.clearance import ObstacleSet, point_clearance, segment_clearance

FloatArray = NDArray[np.float64]
EnvName = Literal["simple", "general", "complex"]
Departure = tuple[Sequence[float] | FloatArray, float, float]
"""(direction (3,), length_m, clearance_m) of a launch the scene keeps clear."""

ENV_SPHERES: dict[str, int] = {"simple": 10, "general": 15, "complex": 20}
"""Number of 200 m spheres per environment (paper section 5)."""

__all__ = [
    "ENV_SPHERES",
    "Departure",
    "Scene",
    "SceneConfig",
    "SceneError",
    "StepResult",
    "make_scene",
    "step",
]


class SceneError(ValueError):
    """A scene cannot be built or changed as asked; ``reason`` says why."""

    def __init__(self, message: str, *, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True, kw_only=True)
class SceneConfig:
    """How scenes are generated (defaults: SPEC §5; cone sizes are our choice)."""

    box_min_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Lower corner of the flight box, m."""
    box_max_m: tuple[float, float, float] = (2500.0, 2500.0, 800.0)
    """Upper corner of the flight box, m."""
    start_m: tuple[float, float, float] = (50.0, 50.0, 150.0)
    """Leader start position, m."""
    goal_m: tuple[float, float, float] = (2400.0, 2400.0, 250.0)
    """Target centre, m; planning ends here."""
    goal_radius_m: float = 100.0
    """Radius of the target sphere, m."""
    sphere_radius_m: float = 200.0
    """Radius of every no-fly sphere, m."""
    n_cones: int = 8
    """Number of conical peaks."""
    cone_base_radius_m: tuple[float, float] = (150.0, 350.0)
    """Uniform range of peak base radii, m (not in the paper)."""
    cone_height_m: tuple[float, float] = (200.0, 500.0)
    """Uniform range of peak heights, m (not in the paper)."""
    keep_out_m: float = 150.0
    """Minimum distance from any obstacle surface to the start and to the target centre, m
    (goal radius 100 m + r_safe 50 m)."""
    max_draws: int = 10_000
    """Rejection-sampling budget per obstacle before giving up with :class:`SceneError`."""

    def __post_init__(self) -> None:
        lo = np.asarray(self.box_min_m, dtype=float)
        hi = np.asarray(self.box_max_m, dtype=float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(hi > lo):
            raise ValueError(f"box must satisfy min < max per axis, got {lo} .. {hi}")
        for name in ("start_m", "goal_m"):
            p = np.asarray(getattr(self, name), dtype=float)
            if p.shape != (3,) or not np.all(np.isfinite(p)) or np.any(p < lo) or np.any(p > hi):
                raise ValueError(f"SceneConfig.{name}={p} must be a finite point inside the box")
        for name in ("goal_radius_m", "sphere_radius_m", "keep_out_m"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"SceneConfig.{name}={v} must be finite and >= 0")
        for name in ("cone_base_radius_m", "cone_height_m"):
            lo_v, hi_v = getattr(self, name)
            if not (0 < lo_v <= hi_v):
                raise ValueError(f"SceneConfig.{name}={(lo_v, hi_v)} must satisfy 0 < lo <= hi")
        if self.n_cones < 0 or self.max_draws < 1:
            raise ValueError("n_cones must be >= 0 and max_draws >= 1")


@dataclass(frozen=True, kw_only=True)
class Scene:
    """One planning scene. Immutable: :func:`step` returns a new scene."""

    env: str
    """Environment name (simple / general / complex, or custom)."""
    seed: int
    """Seed it was generated from."""
    bounds_min: FloatArray
    """(3,) lower box corner, m."""
    bounds_max: FloatArray
    """(3,) upper box corner, m."""
    start: FloatArray
    """(3,) leader start, m."""
    goal: FloatArray
    """(3,) target centre, m."""
    goal_radius: float
    """Target sphere radius, m."""
    obstacles: ObstacleSet = field(default_factory=ObstacleSet)
    """Spheres and cones."""

    def __post_init__(self) -> None:
        for name in ("bounds_min", "bounds_max", "start", "goal"):
            v = np.array(getattr(self, name), dtype=np.float64).reshape(3)
            v.setflags(write=False)
            object.__setattr__(self, name, v)

    def to_dict(self) -> dict[str, object]:
        """Plain data, turned into the plan message's ``report.scene`` by ``wire.plan_report``."""
        o = self.obstacles
        return {
            "env": self.env,
            "seed": self.seed,
            "bounds": {"min": self.bounds_min.tolist(), "max": self.bounds_max.tolist()},
            "spheres": [
                {"center": c.tolist(), "radius": float(r)}
                for c, r in zip(o.sphere_centers, o.sphere_radii, strict=True)
            ],
            "cones": [
                {"base_center": c.tolist(), "base_radius": float(a), "height": float(h)}
                for c, a, h in zip(o.cone_base_centers, o.cone_base_radii, o.cone_heights,
                                   strict=True)
            ],
            "start": self.start.tolist(),
            "goal": self.goal.tolist(),
            "goal_radius": self.goal_radius,
        }


def _free(points: FloatArray, obstacles: ObstacleSet, keep_out_m: float) -> bool:
    return bool(np.all(point_clearance(points, obstacles) >= keep_out_m))


_CAP_M = 1e4
"""Cap of the departure clearance computation, m (far beyond any clearance asked)."""


def _departure_clear(one: ObstacleSet, seg: tuple[FloatArray, FloatArray, float] | None,
                     ) -> bool:
    """The obstacle(s) ``one`` keep the departure segment's clearance (True if none)."""
    if seg is None:
        return True
    a, b, need = seg
    d = segment_clearance(a[None, :], b[None, :], one, cap_m=_CAP_M, tol_m=0.05)
    return bool(d.min() >= need)


def _draw_sphere(rng: np.random.Generator, cfg: SceneConfig, keep: FloatArray,
                 keep_out_m: float,
                 seg: tuple[FloatArray, FloatArray, float] | None = None) -> FloatArray:
    lo = np.asarray(cfg.box_min_m)
    hi = np.asarray(cfg.box_max_m)
    r = cfg.sphere_radius_m
    for _ in range(cfg.max_draws):
        c = rng.uniform(lo, hi)
        if (keep.size == 0 or np.all(np.linalg.norm(keep - c, axis=1) - r >= keep_out_m)) \
                and _departure_clear(ObstacleSet(sphere_centers=c[None, :],
                                                 sphere_radii=np.array([r])), seg):
            out: FloatArray = c
            return out
    raise SceneError("no room for a sphere outside the keep-out zones", reason="crowded")


def _draw_cone(rng: np.random.Generator, cfg: SceneConfig, keep: FloatArray,
               seg: tuple[FloatArray, FloatArray, float] | None = None,
               ) -> tuple[FloatArray, float, float]:
    lo = np.asarray(cfg.box_min_m)
    hi = np.asarray(cfg.box_max_m)
    for _ in range(cfg.max_draws):
        c = rng.uniform(lo[:2], hi[:2])
        a = float(rng.uniform(*cfg.cone_base_radius_m))
        h = float(rng.uniform(*cfg.cone_height_m))
        one = ObstacleSet(cone_base_centers=c[None, :], cone_base_radii=np.array([a]),
                          cone_heights=np.array([h]))
        if _free(keep, one, cfg.keep_out_m) and _departure_clear(one, seg):
            return c, a, h
    raise SceneError("no room for a cone outside the keep-out zones", reason="crowded")


def make_scene(env: str, seed: int, *, config: SceneConfig | None = None,
               n_spheres: int | None = None, departure: Departure | None = None) -> Scene:
    """Build the seeded scene ``env`` (simple / general / complex) reproducibly.

    ``n_spheres`` overrides the environment's sphere count (``env`` is then a free label).
    ``departure`` = (direction, length_m, clearance_m): every obstacle surface keeps
    >= clearance_m from the segment start -> start + length_m * direction/|direction|
    (a mission's launch; the ground is not an obstacle drawn here). Obstacles that would
    not are re-drawn from the same generator. None (the planning benchmark): the draws
    are exactly those without it. The same (env, seed, config, departure) always gives
    the same scene; :class:`SceneError` if the departure leaves the box or is malformed.
    """
    cfg = config or SceneConfig()
    if n_spheres is None:
        if env not in ENV_SPHERES:
            raise SceneError(f"unknown environment {env!r}; expected one of "
                             f"{sorted(ENV_SPHERES)}", reason="env")
        n_spheres = ENV_SPHERES[env]
    if n_spheres < 0:
        raise SceneError(f"n_spheres={n_spheres} must be >= 0", reason="count")
    # Independent streams per environment so scenes of one env do not shift with another's.
    env_key = sum(ord(ch) * 131**i for i, ch in enumerate(env)) % (2**31)
    rng = np.random.default_rng([int(seed), env_key])
    seg = None if departure is None else _departure_segment(departure, cfg)
    keep = np.array([cfg.start_m, cfg.goal_m], dtype=float)
    cb, ca, ch = [], [], []
    for _ in range(cfg.n_cones):
        c, a, h = _draw_cone(rng, cfg, keep, seg)
        cb.append(c)
        ca.append(a)
        ch.append(h)
    centers = [_draw_sphere(rng, cfg, keep, cfg.keep_out_m, seg) for _ in range(n_spheres)]
    obstacles = ObstacleSet(
        sphere_centers=np.array(centers).reshape(-1, 3),
        sphere_radii=np.full(n_spheres, cfg.sphere_radius_m),
        cone_base_centers=np.array(cb).reshape(-1, 2),
        cone_base_radii=np.array(ca),
        cone_heights=np.array(ch),
        ground_z=float(cfg.box_min_m[2]),  # the ground is an obstacle surface (SPEC §5)
    )
    return Scene(env=env, seed=int(seed), bounds_min=np.array(cfg.box_min_m),
                 bounds_max=np.array(cfg.box_max_m), start=np.array(cfg.start_m),
                 goal=np.array(cfg.goal_m), goal_radius=cfg.goal_radius_m, obstacles=obstacles)


def _departure_segment(departure: Departure, cfg: SceneConfig,
                       ) -> tuple[FloatArray, FloatArray, float]:
    """(start, end, clearance) of a checked departure."""
    try:
        direction, length, clearance = departure
        u = np.asarray(direction, dtype=np.float64).reshape(3)
        length, clearance = float(length), float(clearance)
    except (TypeError, ValueError) as exc:
        raise SceneError(f"departure must be (direction (3,), length_m, clearance_m): {exc}",
                         reason="departure") from None
    norm = float(np.linalg.norm(u))
    if not (np.all(np.isfinite(u)) and norm > 0):
        raise SceneError(f"departure direction {u} must be finite and non-zero",
                         reason="departure")
    if not (math.isfinite(length) and length > 0 and math.isfinite(clearance)
            and clearance >= 0):
        raise SceneError(f"departure length {length} must be > 0 and clearance {clearance} "
                         ">= 0 (finite)", reason="departure")
    a = np.asarray(cfg.start_m, dtype=np.float64)
    b = a + length * u / norm
    if np.any(b < np.asarray(cfg.box_min_m)) or np.any(b > np.asarray(cfg.box_max_m)):
        raise SceneError(f"departure end {b} leaves the box", reason="departure")
    return a, b, clearance


@dataclass(frozen=True, kw_only=True)
class StepResult:
    """Outcome of one dynamic change."""

    scene: Scene
    """The scene after the change (the input scene if nothing moved)."""
    moved_spheres: tuple[int, ...]
    """Indices of re-initialised spheres."""
    moved_cones: tuple[int, ...]
    """Indices of re-initialised cones (empty unless ``move_cones``)."""

    @property
    def changed(self) -> bool:
        return bool(self.moved_spheres or self.moved_cones)


def step(scene: Scene, rng: np.random.Generator, *,
         keep_out_points: Sequence[Sequence[float]] | FloatArray = (),
         keep_out_m: float = 250.0, sigma0: float = 0.05, move_cones: bool = False,
         config: SceneConfig | None = None) -> StepResult:
    """Re-initialise each obstacle with probability ``sigma0`` (paper: sigma < sigma0).

    A re-initialised obstacle is placed uniformly in the box with its surface at least
    ``keep_out_m`` from every point of ``keep_out_points`` (the swarm's vehicles) and at least
    ``config.keep_out_m`` from the target centre (``scene.goal``). The box is the scene's.
    ``rng`` is the only source of randomness.
    """
    cfg = config or SceneConfig()  # used for goal keep-out, cone ranges and draw budget
    if not (0.0 <= sigma0 <= 1.0):
        raise SceneError(f"sigma0={sigma0} must be in [0, 1]", reason="sigma0")
    if not (math.isfinite(keep_out_m) and keep_out_m >= 0):
        raise SceneError(f"keep_out_m={keep_out_m} must be finite and >= 0", reason="keep_out")
    swarm = np.asarray(keep_out_points, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(swarm)):
        raise SceneError("keep_out_points contain non-finite values", reason="nan")
    o = scene.obstacles
    centers = np.array(o.sphere_centers)
    moved_s = np.nonzero(rng.random(o.n_spheres) < sigma0)[0]
    goal_keep = scene.goal[None, :]
    for i in moved_s:
        c = None
        for _ in range(cfg.max_draws):
            cand = rng.uniform(scene.bounds_min, scene.bounds_max)
            r = o.sphere_radii[i]
            ok_swarm = swarm.size == 0 or np.all(
                np.linalg.norm(swarm - cand, axis=1) - r >= keep_out_m)
            ok_goal = np.all(np.linalg.norm(goal_keep - cand, axis=1) - r >= cfg.keep_out_m)
            if ok_swarm and ok_goal:
                c = cand
                break
        if c is None:
            raise SceneError("no room to re-initialise a sphere away from the swarm",
                             reason="crowded")
        centers[i] = c
    cb = np.array(o.cone_base_centers)
    ca = np.array(o.cone_base_radii)
    ch = np.array(o.cone_heights)
    moved_c = np.nonzero(rng.random(o.n_cones) < sigma0)[0] if move_cones else np.zeros(0, int)
    for i in moved_c:
        keep = np.vstack([swarm, goal_keep]) if swarm.size else goal_keep
        cfg_i = replace(cfg, keep_out_m=max(keep_out_m, cfg.keep_out_m),
                        box_min_m=(float(scene.bounds_min[0]), float(scene.bounds_min[1]), 0.0),
                        box_max_m=(float(scene.bounds_max[0]), float(scene.bounds_max[1]),
                                   float(scene.bounds_max[2])),
                        start_m=(float(scene.bounds_min[0]), float(scene.bounds_min[1]), 0.0),
                        goal_m=(float(scene.goal[0]), float(scene.goal[1]), float(scene.goal[2])))
        cb[i], ca[i], ch[i] = _draw_cone(rng, cfg_i, keep)
    if moved_s.size == 0 and moved_c.size == 0:
        return StepResult(scene=scene, moved_spheres=(), moved_cones=())
    new_obs = ObstacleSet(sphere_centers=centers, sphere_radii=o.sphere_radii,
                          cone_base_centers=cb, cone_base_radii=ca, cone_heights=ch,
                          ground_z=o.ground_z)
    return StepResult(scene=replace(scene, obstacles=new_obs),
                      moved_spheres=tuple(int(i) for i in moved_s),
                      moved_cones=tuple(int(i) for i in moved_c))
