"""Initial vehicle states: the paper's table 1, a JSON file, or parked on the ground.

Pure (``json``, ``math``, ``dataclasses``). Positions are in the ground frame G
(East-North-Up, metres, origin at home); course chi from +X (east) towards +Y (north).

JSON format (unknown keys are rejected)::

    {"vehicles": [
        {"position_m": [50, 50, 150], "speed_m_s": 100, "gamma_rad": 0, "chi_rad": 0,
         "airborne": true, "cruise_m_s": 100,
         "airframe": {"v_min_m_s": 40, "v_max_m_s": 160},
         "params": {"COM_OF_LOSS_T": 1.0}}
    ]}

Every key of a vehicle but ``position_m`` is optional: ``airborne`` defaults to true,
``speed_m_s`` to the cruise speed, angles to 0, ``airframe`` fields to
:class:`~sim_vehicle.dynamics.AirframeParams` defaults, ``params`` to none.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from sim_vehicle.dynamics import PAPER_TABLE1, AirframeParams
from sim_vehicle.personality import SimError


@dataclass(frozen=True, kw_only=True)
class VehicleInit:
    """Initial state and per-vehicle configuration of one simulated vehicle."""

    position_enu_m: tuple[float, float, float]
    """Position in G (east, north, up), metres."""
    speed_m_s: float
    """Ground speed v_g, m/s (0 for a parked vehicle)."""
    gamma_rad: float = 0.0
    """Flight-path angle, rad."""
    chi_rad: float = 0.0
    """Course from east towards north, rad."""
    airborne: bool = True
    """Airborne vehicles start armed in the hold/loiter mode; others parked, disarmed."""
    cruise_m_s: float = 100.0
    """Cruise speed of the autonomous modes, m/s."""
    airframe: AirframeParams = field(default_factory=AirframeParams)
    """Dynamics parameters."""
    params: Mapping[str, float] = field(default_factory=dict)
    """Autopilot parameter boot values by name."""

    def __post_init__(self) -> None:
        values = [*self.position_enu_m, self.speed_m_s, self.gamma_rad, self.chi_rad,
                  self.cruise_m_s]
        if not all(math.isfinite(v) for v in values):
            raise SimError(f"initial state must be finite: {self}")
        if self.airborne:
            af = self.airframe
            if not af.v_min_m_s <= self.speed_m_s <= af.v_max_m_s:
                raise SimError(f"airborne speed {self.speed_m_s} m/s outside the speed band "
                               f"[{af.v_min_m_s}, {af.v_max_m_s}]")
            if abs(self.gamma_rad) > af.gamma_max_rad:
                raise SimError(f"|gamma| {self.gamma_rad} above gamma_max {af.gamma_max_rad}")


PAPER_TABLE_1: tuple[tuple[tuple[float, float, float], float, float, float], ...] = tuple(
    ((e, n, u), v, g, c) for e, n, u, v, g, c in PAPER_TABLE1.tolist()
)
"""The paper's table 1 (:data:`sim_vehicle.dynamics.PAPER_TABLE1`) as position (m, G),
speed (m/s), gamma (rad), chi (rad)."""


def paper_init() -> list[VehicleInit]:
    """The paper's five vehicles, airborne, with the table 1 states."""
    return [VehicleInit(position_enu_m=p, speed_m_s=v, gamma_rad=g, chi_rad=c)
            for p, v, g, c in PAPER_TABLE_1]


def parked_init(n: int, spacing_m: float = 30.0) -> list[VehicleInit]:
    """``n`` vehicles parked on the ground along +Y (north) from home, disarmed."""
    return [VehicleInit(position_enu_m=(0.0, spacing_m * i, 0.0), speed_m_s=0.0,
                        chi_rad=math.pi / 2, airborne=False) for i in range(n)]


_VEHICLE_KEYS = {"position_m", "speed_m_s", "gamma_rad", "chi_rad", "airborne", "cruise_m_s",
                 "airframe", "params"}
_AIRFRAME_KEYS = {f.name for f in fields(AirframeParams)}


def _vehicle_from_json(i: int, raw: Any) -> VehicleInit:
    if not isinstance(raw, dict):
        raise SimError(f"vehicle {i}: expected an object")
    unknown = set(raw) - _VEHICLE_KEYS
    if unknown:
        raise SimError(f"vehicle {i}: unknown keys {sorted(unknown)}")
    pos = raw.get("position_m")
    if not (isinstance(pos, list) and len(pos) == 3
            and all(isinstance(c, int | float) for c in pos)):
        raise SimError(f"vehicle {i}: position_m must be [east, north, up] in metres")
    af_raw = raw.get("airframe", {})
    if not isinstance(af_raw, dict) or set(af_raw) - _AIRFRAME_KEYS:
        raise SimError(f"vehicle {i}: airframe keys must be among {sorted(_AIRFRAME_KEYS)}")
    params = raw.get("params", {})
    if not isinstance(params, dict) or not all(
            isinstance(k, str) and isinstance(v, int | float) for k, v in params.items()):
        raise SimError(f"vehicle {i}: params must map names to numbers")
    try:
        airframe = AirframeParams(**{k: float(v) for k, v in af_raw.items()})
        cruise = float(raw.get("cruise_m_s", 100.0))
        airborne = bool(raw.get("airborne", True))
        return VehicleInit(
            position_enu_m=(float(pos[0]), float(pos[1]), float(pos[2])),
            speed_m_s=float(raw.get("speed_m_s", cruise if airborne else 0.0)),
            gamma_rad=float(raw.get("gamma_rad", 0.0)),
            chi_rad=float(raw.get("chi_rad", 0.0)),
            airborne=airborne, cruise_m_s=cruise, airframe=airframe,
            params={k: float(v) for k, v in params.items()},
        )
    except (TypeError, ValueError) as exc:
        if isinstance(exc, SimError):
            raise
        raise SimError(f"vehicle {i}: {exc}") from exc


def load_init(path: Path) -> list[VehicleInit]:
    """Vehicles from a JSON file (format in the module docstring)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SimError(f"cannot read init file {path}: {exc}") from exc
    if not isinstance(data, dict) or set(data) != {"vehicles"} or \
            not isinstance(data["vehicles"], list) or not data["vehicles"]:
        raise SimError(f"{path}: expected {{\"vehicles\": [ ... ]}} with at least one vehicle")
    return [_vehicle_from_json(i, v) for i, v in enumerate(data["vehicles"])]


def resolve_init(spec: str | None, n: int | None) -> list[VehicleInit]:
    """``--init`` and ``--vehicles`` together: ``paper``, a file, or ``n`` parked vehicles.

    With ``paper`` or a file, ``n`` (if given) must not exceed the vehicles defined, and
    the first ``n`` are used.
    """
    if spec is None:
        if n is None:
            raise SimError("give --vehicles N or --init")
        return parked_init(n)
    inits: Sequence[VehicleInit] = paper_init() if spec == "paper" else load_init(Path(spec))
    if n is None:
        return list(inits)
    if n > len(inits):
        raise SimError(f"--vehicles {n} but the init defines only {len(inits)}")
    return list(inits[:n])
