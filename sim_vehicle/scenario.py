"""Initial vehicle states: the paper's table 1, a JSON file, or parked on the ground.

Pure (``json``, ``math``, ``dataclasses``). Positions are in the ground frame G
(East-North-Up, metres, origin at home); course chi from +X (east) towards +Y (north).

JSON format (unknown keys are rejected)::

    {"vehicles": [
        {"position_m": [50, 50, 150], "speed_m_s": 100, "gamma_rad": 0, "chi_rad": 0,
         "airborne": true, "preset": "paper", "cruise_m_s": 100,
         "airframe": {"v_min_m_s": 40, "v_max_m_s": 160},
         "firmware": "1.16", "params": {"COM_OF_LOSS_T": 1.0}, "mode": "POSCTL"}
    ]}

Every key of a vehicle but ``position_m`` is optional: ``airborne`` defaults to true,
``preset`` (one of :data:`~sim_vehicle.dynamics.AIRFRAME_PRESETS`: ``paper``,
``arduplane-sitl``, ``px4-sih-plane``) to the command line's ``--airframe`` or ``paper``;
``cruise_m_s`` and the ``airframe`` fields default to the preset's, ``speed_m_s`` to the
cruise speed (0, hovering, for the multicopter presets ``copter``, ``arducopter-sitl``,
``px4-x500``, which the copter personalities need), angles to 0, ``firmware`` to the
command line's ``--firmware`` or the personality's default, ``params`` to none (the
preset's own boot parameters, e.g. ``paper``'s ArduPlane ``ROLL_LIMIT_DEG`` 70, apply first
where the personality has them), ``mode`` (a wire mode name of the personality, e.g. PX4
``POSCTL`` / ``STABILIZED``, ArduPlane ``CRUISE`` / ``FBWB``: straight and level on the
initial course, as a plane handed to its companion in a cruise mode) to the personality's
hold / loiter mode.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from sim_vehicle.copter import CopterParams
from sim_vehicle.dynamics import AIRFRAME_PRESETS, PAPER_TABLE1, AirframeParams, AirframePreset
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
    firmware: str | None = None
    """Firmware version the personality models (``None``: its default)."""
    copter: CopterParams | None = None
    """Multicopter model of a copter preset (the copter personalities fly it instead of
    the track model; ``speed_m_s`` may then be 0: hovering)."""
    mode: str | None = None
    """Start mode, a wire mode name of the personality (``None``: its hold / loiter mode);
    checked when the vehicle is built (it must hold or loiter: a cruise or loiter mode)."""
    preset_params: Mapping[str, float] = field(default_factory=dict)
    """The airframe preset's boot parameters (applied where the personality has the name,
    before ``params``)."""

    def __post_init__(self) -> None:
        values = [*self.position_enu_m, self.speed_m_s, self.gamma_rad, self.chi_rad,
                  self.cruise_m_s]
        if not all(math.isfinite(v) for v in values):
            raise SimError(f"initial state must be finite: {self}")
        if self.mode is not None and (not isinstance(self.mode, str) or not self.mode):
            raise SimError(f"start mode must be a mode name, got {self.mode!r}")
        if self.copter is not None:
            if not 0.0 <= self.speed_m_s <= self.copter.v_xy_max_m_s:
                raise SimError(f"copter speed {self.speed_m_s} m/s outside "
                               f"[0, {self.copter.v_xy_max_m_s}]")
        elif self.airborne:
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


def _preset(name: str) -> tuple[AirframeParams, float, CopterParams | None]:
    p = _preset_of(name)
    return p.airframe, p.cruise_m_s, p.copter


def _preset_of(name: str) -> AirframePreset:
    try:
        return AIRFRAME_PRESETS[name]
    except KeyError:
        raise SimError(f"unknown airframe preset {name!r}; choose from "
                       f"{sorted(AIRFRAME_PRESETS)}") from None


def paper_init() -> list[VehicleInit]:
    """The paper's five vehicles, airborne, with the table 1 states."""
    params = dict(AIRFRAME_PRESETS["paper"].params)
    return [VehicleInit(position_enu_m=p, speed_m_s=v, gamma_rad=g, chi_rad=c,
                        preset_params=params) for p, v, g, c in PAPER_TABLE_1]


def parked_init(n: int, spacing_m: float = 30.0, preset: str = "paper") -> list[VehicleInit]:
    """``n`` vehicles of an airframe preset parked on the ground along +Y (north) from
    home, disarmed."""
    airframe, cruise, copter = _preset(preset)
    return [VehicleInit(position_enu_m=(0.0, spacing_m * i, 0.0), speed_m_s=0.0,
                        chi_rad=math.pi / 2, airborne=False, airframe=airframe,
                        cruise_m_s=cruise, copter=copter,
                        preset_params=dict(_preset_of(preset).params)) for i in range(n)]


_VEHICLE_KEYS = {"position_m", "speed_m_s", "gamma_rad", "chi_rad", "airborne", "cruise_m_s",
                 "airframe", "params", "preset", "firmware", "mode"}
_AIRFRAME_KEYS = {f.name for f in fields(AirframeParams)}


def _vehicle_from_json(i: int, raw: Any, preset: str = "paper") -> VehicleInit:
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
    name = raw.get("preset", preset)
    firmware = raw.get("firmware")
    mode = raw.get("mode")
    if not isinstance(name, str) or not (firmware is None or isinstance(firmware, str)) \
            or not (mode is None or (isinstance(mode, str) and mode)):
        raise SimError(f"vehicle {i}: preset, firmware and mode must be strings")
    base, base_cruise, copter = _preset(name)
    try:
        airframe = replace(base, **{k: float(v) for k, v in af_raw.items()})
        cruise = float(raw.get("cruise_m_s", base_cruise))
        airborne = bool(raw.get("airborne", True))
        return VehicleInit(
            position_enu_m=(float(pos[0]), float(pos[1]), float(pos[2])),
            speed_m_s=float(raw.get("speed_m_s", cruise if airborne and copter is None
                                    else 0.0)),
            gamma_rad=float(raw.get("gamma_rad", 0.0)),
            chi_rad=float(raw.get("chi_rad", 0.0)),
            airborne=airborne, cruise_m_s=cruise, airframe=airframe,
            params={k: float(v) for k, v in params.items()}, firmware=firmware,
            copter=copter, mode=mode, preset_params=dict(_preset_of(name).params),
        )
    except (TypeError, ValueError) as exc:
        if isinstance(exc, SimError):
            raise
        raise SimError(f"vehicle {i}: {exc}") from exc


def load_init(path: Path, preset: str = "paper") -> list[VehicleInit]:
    """Vehicles from a JSON file (format in the module docstring); ``preset`` is the
    airframe of vehicles that name none."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SimError(f"cannot read init file {path}: {exc}") from exc
    if not isinstance(data, dict) or set(data) != {"vehicles"} or \
            not isinstance(data["vehicles"], list) or not data["vehicles"]:
        raise SimError(f"{path}: expected {{\"vehicles\": [ ... ]}} with at least one vehicle")
    return [_vehicle_from_json(i, v, preset) for i, v in enumerate(data["vehicles"])]


def resolve_init(spec: str | None, n: int | None, *, preset: str | None = None,
                 firmware: str | None = None) -> list[VehicleInit]:
    """``--init``, ``--vehicles``, ``--airframe`` and ``--firmware`` together: ``paper``,
    a file, or ``n`` parked vehicles.

    With ``paper`` or a file, ``n`` (if given) must not exceed the vehicles defined, and
    the first ``n`` are used. ``preset`` is the airframe of vehicles that name none
    (``paper`` only with ``--init paper``: table 1 is the paper's aircraft); ``firmware``
    the firmware of vehicles that name none.
    """
    if spec == "paper" and preset not in (None, "paper"):
        raise SimError(f"--init paper is the paper's aircraft; --airframe {preset} "
                       "needs an init file or parked vehicles")
    name = preset or "paper"
    if spec is None:
        if n is None:
            raise SimError("give --vehicles N or --init")
        inits: Sequence[VehicleInit] = parked_init(n, preset=name)
    elif spec == "paper":
        inits = paper_init()
    else:
        inits = load_init(Path(spec), name)
    if n is not None and spec is not None:
        if n > len(inits):
            raise SimError(f"--vehicles {n} but the init defines only {len(inits)}")
        inits = inits[:n]
    if firmware is not None:
        inits = [v if v.firmware is not None else replace(v, firmware=firmware)
                 for v in inits]
    return list(inits)
