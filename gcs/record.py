"""The mission record (issue 8 item 4): the files an offline mission flight writes, and
that the end-to-end mission (issue 10) writes the same way. Adapter: file I/O only.

Files in the record folder:

- ``report.json`` — the figures (:func:`gcs.mission_flight.mission_report`, or the same
  keys built from live telemetry): ``success``, ``env``, ``seed``, ``mode``,
  ``flight_time_s``, ``replans`` [{``t``, ``plan_id``, ``planning_time_s``, ``reason``}],
  ``min_obstacle_clearance_m`` {``leader``, ``followers``}, ``min_separation_m``,
  ``spacing_error_rms_m``, ``spacing_error_max_m`` (and more, see the README);
- ``scene.json`` — the scene at t = 0 in the planner's ``scene`` schema
  (:meth:`gcs.scene.Scene.to_dict`, as ``swarm-gcs plan --json`` writes it);
- ``obstacle_events.jsonl`` — one line per obstacle change:
  {``t``, ``index``, ``sphere``: {``center``, ``radius``}};
- ``trajectory.csv`` — one row per vehicle per sample (:data:`TRAJECTORY_COLUMNS`;
  vehicle 0 is the leader, whose spacing error is empty);
- ``plans.jsonl`` — one line per plan flown: {``active_t``, ``plan``}: ``plan`` is the
  wire's :class:`agent.wire.Plan` message exactly as the bus carries it
  (``wire.encode(msg, fmt="json")``: ``schema``, ``plan_id``, ``time_s`` (asked for),
  ``status``, ``algorithm``, ``path_m``, ``safety_radii_m``, ``planning_time_s``,
  ``reason``, ...), ``active_t`` the record's own addition: when the leader began flying
  it, s. One plan definition: read a line back with :func:`read_plan`.

Only the inputs' plain values are used, so any source (offline flight or telemetry) that
has them can write a record.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from agent import wire
from gcs.scene import Scene

FloatArray = npt.NDArray[np.float64]

TRAJECTORY_COLUMNS = (
    "t", "vehicle", "x", "y", "z", "vx", "vy", "vz", "v_g", "gamma", "chi",
    "v_g_c", "gamma_c", "chi_c", "spacing_error",
)
"""trajectory.csv header: SI units, angles in rad, velocity in G (ENU)."""

FILES = ("report.json", "scene.json", "obstacle_events.jsonl", "trajectory.csv", "plans.jsonl")


class PlanLike(Protocol):
    @property
    def plan_id(self) -> int: ...
    @property
    def t(self) -> float: ...
    @property
    def active_t(self) -> float: ...
    @property
    def reason(self) -> str: ...
    @property
    def algorithm(self) -> str: ...
    @property
    def status(self) -> str: ...
    @property
    def planning_time_s(self) -> float: ...
    @property
    def path(self) -> FloatArray: ...
    @property
    def safety_radii(self) -> FloatArray: ...


class EventLike(Protocol):
    @property
    def t(self) -> float: ...
    @property
    def index(self) -> int: ...
    @property
    def center(self) -> tuple[float, float, float]: ...
    @property
    def radius(self) -> float: ...


@dataclass(frozen=True)
class Trajectory:
    """Sampled states of every vehicle (leader first)."""

    t: FloatArray
    """(T,) s."""
    x: FloatArray
    """(T, M, 6) [x, y, z, v_g, gamma, chi]."""
    vc: FloatArray
    """(T, M, 3) commands [v_g^c, gamma^c, chi^c]."""
    spacing_error: FloatArray
    """(T, M - 1) followers' spacing error, m."""


def _clean(obj: Any) -> Any:
    """JSON has no NaN / inf: they become null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj


def write_json(path: Path, doc: object) -> None:
    path.write_text(json.dumps(_clean(doc), indent=2, allow_nan=False) + "\n", encoding="utf-8")


def _write_jsonl(path: Path, rows: Iterable[object]) -> None:
    with path.open("w", encoding="utf-8") as fh:
        for row in rows:
            fh.write(json.dumps(_clean(row), allow_nan=False) + "\n")


def plan_message(p: PlanLike) -> wire.Plan:
    """The wire's Plan message of a plan flown (validated by :func:`agent.wire.make_plan`)."""
    return wire.make_plan(plan_id=p.plan_id, time_s=p.t, path=p.path,
                          safety_radii=p.safety_radii, status=p.status,
                          algorithm=p.algorithm, planning_time_s=p.planning_time_s,
                          reason=p.reason)


def plan_row(p: PlanLike) -> dict[str, Any]:
    """One plans.jsonl line: {``active_t``, ``plan``: the wire Plan's JSON}."""
    plan = json.loads(wire.encode(plan_message(p), fmt="json"))
    return {"active_t": p.active_t, "plan": plan}


def read_plan(row: dict[str, Any]) -> tuple[float, wire.Plan]:
    """(active_t, the wire Plan) of one plans.jsonl row; :class:`agent.wire.WireError` if
    the plan is not a valid message."""
    data = json.dumps(row["plan"]).encode("utf-8")
    return float(row["active_t"]), wire.decode(data, wire.Plan, fmt="json")


def event_row(e: EventLike) -> dict[str, Any]:
    """One obstacle_events.jsonl line."""
    return {"t": e.t, "index": e.index,
            "sphere": {"center": list(e.center), "radius": e.radius}}


def write_trajectory(path: Path, traj: Trajectory) -> None:
    """trajectory.csv (see :data:`TRAJECTORY_COLUMNS`)."""
    x = traj.x
    T, M = x.shape[0], x.shape[1]
    v, g, c = x[..., 3], x[..., 4], x[..., 5]
    vel = np.stack([v * np.cos(g) * np.cos(c), v * np.cos(g) * np.sin(c), v * np.sin(g)], -1)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TRAJECTORY_COLUMNS)
        for k in range(T):
            tk = f"{traj.t[k]:.3f}"
            for i in range(M):
                err = "" if i == 0 else f"{traj.spacing_error[k, i - 1]:.4f}"
                w.writerow([tk, i, *(f"{q:.3f}" for q in x[k, i, :3]),
                            *(f"{q:.4f}" for q in vel[k, i]),
                            f"{x[k, i, 3]:.4f}", f"{x[k, i, 4]:.6f}", f"{x[k, i, 5]:.6f}",
                            *(f"{q:.6f}" for q in traj.vc[k, i]), err])


def write_record(out: Path, *, report: dict[str, Any], scene: Scene,
                 events: Sequence[EventLike], plans: Sequence[PlanLike],
                 trajectory: Trajectory) -> list[Path]:
    """Write the five record files into ``out`` (created); returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "report.json", report)
    write_json(out / "scene.json", scene.to_dict())
    _write_jsonl(out / "obstacle_events.jsonl", (event_row(e) for e in events))
    write_trajectory(out / "trajectory.csv", trajectory)
    _write_jsonl(out / "plans.jsonl", (plan_row(p) for p in plans))
    return [out / name for name in FILES]


STATE_COLUMNS = (
    "rx_s", "t", "vehicle", "vehicle_id", "time_s", "seq", "x", "y", "z", "vx", "vy", "vz",
    "mode", "armed", "health", "link_quality", "setpoint_rate_hz", "latency_ms",
)
"""states.csv header (online record): every ``swarmlink.state/2`` as received: receive
time (Unix s), mission time of its stamp, row (0 the leader), mission id, its stamp and
seq, position and velocity (ENU m, m/s), mode, armed, health, link quality, the agent's
setpoint rate (empty while it does not stream), latency ms."""

ONLINE_FILES = ("states.csv", "events.jsonl")
"""What ``swarm-gcs run`` writes besides :data:`FILES`."""


def write_states(path: Path, rows: Iterable[Sequence[object]]) -> None:
    """states.csv (:data:`STATE_COLUMNS`), one row per state received."""
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(STATE_COLUMNS)
        for r in rows:
            w.writerow([f"{q:.6f}" if isinstance(q, float) else q for q in r])


def write_jsonl(path: Path, rows: Iterable[object]) -> None:
    """One JSON document per line (NaN / inf as null)."""
    _write_jsonl(path, rows)


def read_jsonl(path: Path) -> list[Any]:
    """The rows of a .jsonl file."""
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line]
