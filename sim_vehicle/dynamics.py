"""Track-layer vehicle dynamics, SPEC §3 (paper eq. 1-3), vectorised over vehicles.

Pure numpy: no clocks, no I/O, no global state. Many vehicles are stepped at once.

State of vehicle i, one row of an ``(N, 6)`` float array ``x``::

    x[i] = [r_x, r_y, r_z, v_g, gamma, chi]

- ``r`` position in the ground frame G (East-North-Up, metres);
- ``v_g`` ground speed (m/s, >= 0; 0 only for a vehicle standing on the ground);
- ``gamma`` flight-path angle (rad, + climbing);
- ``chi`` course (rad) from +X (east) towards +Y (north), kept in (-pi, pi].

Command of vehicle i, one row of an ``(N, 3)`` array ``vc = [v_g^c, gamma^c, chi^c]``.

Equations::

    r_dot = v = v_g [cos(gamma) cos(chi), cos(gamma) sin(chi), sin(gamma)]   (1), (2)
    v_g_dot   = c1 (v_g^c - v_g)                                              (3)
    gamma_dot = c2 (gamma^c - gamma)
    chi_dot   = c3 wrap(chi^c - chi)      shortest signed course error

Limits of a fixed-wing airframe (per vehicle): commands are clipped to the speed band
``[v_min, v_max]`` and to ``|gamma^c| <= gamma_max`` (so the state stays inside them
when it starts inside), and the turn rate ``|chi_dot|`` is clipped to ``chi_rate_max``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from sim_vehicle.copter import CopterParams

FloatArray = npt.NDArray[np.float64]

STATE_DIM = 6
COMMAND_DIM = 3

PAPER_TABLE1 = np.array(
    [
        # x, y, z (m), v_g (m/s), gamma (rad), chi (rad)
        [50.0, 50.0, 150.0, 100.0, 0.0, 0.0],  # UAV0, leader
        [30.0, 40.0, 130.0, 80.0, 0.0, 0.2],  # UAV1
        [60.0, 20.0, 130.0, 90.0, 0.01, 0.3],  # UAV2
        [50.0, 30.0, 140.0, 110.0, -0.02, 0.15],  # UAV3
        [10.0, 50.0, 110.0, 100.0, 0.05, -0.2],  # UAV4
    ]
)
"""The paper's table 1 in the state layout above: the leader UAV0, then followers UAV1-4."""


def wrap_angle(angle: FloatArray | float) -> FloatArray:
    """Wrap angles (rad) to (-pi, pi]."""
    a = np.asarray(angle, dtype=np.float64)
    wrapped = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    # np.mod may round up to 2 pi for arguments just above pi: keep -pi out of the range
    return np.asarray(np.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped), dtype=np.float64)


@dataclass(frozen=True, kw_only=True)
class AirframeParams:
    """The simulated airframe of one vehicle: time constants and fixed-wing limits."""

    c1_per_s: float = 10.0
    """Speed loop bandwidth c1 of eq. (3), 1/s."""
    c2_per_s: float = 10.0
    """Flight-path-angle loop bandwidth c2 of eq. (3), 1/s."""
    c3_per_s: float = 10.0
    """Course loop bandwidth c3 of eq. (3), 1/s."""
    v_min_m_s: float = 40.0
    """Lowest ground speed the airframe holds (stall margin), m/s."""
    v_max_m_s: float = 160.0
    """Highest ground speed, m/s."""
    gamma_max_rad: float = math.radians(30.0)
    """Largest |flight-path angle|, rad; must be below 90 degrees."""
    chi_rate_max_rad_s: float = 0.6
    """Largest |turn rate| |chi_dot|, rad/s (0.6 rad/s at 100 m/s is a 6 g turn)."""

    def __post_init__(self) -> None:
        values = [
            self.c1_per_s,
            self.c2_per_s,
            self.c3_per_s,
            self.v_min_m_s,
            self.v_max_m_s,
            self.gamma_max_rad,
            self.chi_rate_max_rad_s,
        ]
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"airframe parameters must be finite: {self}")
        if min(self.c1_per_s, self.c2_per_s, self.c3_per_s) <= 0.0:
            raise ValueError("time constants c1..c3 must be > 0")
        if not 0.0 < self.v_min_m_s < self.v_max_m_s:
            raise ValueError(
                f"speed band must satisfy 0 < v_min < v_max, got "
                f"[{self.v_min_m_s}, {self.v_max_m_s}]"
            )
        if not 0.0 < self.gamma_max_rad < math.pi / 2:
            raise ValueError(f"gamma_max must be in (0, pi/2), got {self.gamma_max_rad}")
        if self.chi_rate_max_rad_s <= 0.0:
            raise ValueError("chi_rate_max must be > 0")


@dataclass(frozen=True, kw_only=True)
class AirframePreset:
    """A named airframe with the cruise airspeed it flies (init file ``"preset"``)."""

    airframe: AirframeParams
    """Time constants and limits."""
    cruise_m_s: float
    """Cruise (trim) airspeed, m/s."""
    doc: str
    """Which aircraft it stands for, and where its numbers come from."""
    copter: CopterParams | None = None
    """A multicopter's velocity-loop model (:mod:`sim_vehicle.copter`), for the copter
    personalities; ``None`` for fixed-wing presets (the track model above)."""
    params: Mapping[str, float] = field(default_factory=dict)
    """Autopilot parameter boot values of this aircraft by name, taken by the personalities
    that have the parameter and ignored by the others (ArduPlane ``ROLL_LIMIT_DEG``: the
    bank the aircraft's turn rate needs at its speed)."""


AIRFRAME_PRESETS: dict[str, AirframePreset] = {
    "paper": AirframePreset(
        airframe=AirframeParams(), cruise_m_s=100.0,
        # the guidance turns at omega = 0.25 rad/s (R_t = 400 m) at 100 m/s: a coordinated
        # turn banks atan(v omega / g) = atan(100 * 0.25 / 9.81) = 68.6 deg, more than
        # ArduPlane's 45 deg ROLL_LIMIT_DEG default; 70 deg gives g tan(70) / 100 = 0.27 rad/s
        params={"ROLL_LIMIT_DEG": 70.0},
        doc="the paper's aircraft (SPEC section 3): 100 m/s cruise, 40-160 m/s, "
            "bank limit 70 deg"),
    "arduplane-sitl": AirframePreset(
        # ArduPlane SITL plane (Tools/autotest/default_params/plane.parm: airspeed cruise
        # 22, FBW limits 10-30 m/s, roll limit 65 deg); observed on 4.7 SITL: cruise
        # 22-27 m/s, GUIDED_CHANGE_SPEED 23 -> 27 m/s within about 2 s (c1 = 1.5 /s:
        # 95 % in 2 s), climb at the maximum rate about 4.8 m/s (asin(4.8 / 22) = 12.6 deg
        # of flight-path angle). Turn rate g tan(65 deg) / 22 m/s = 0.96 rad/s.
        airframe=AirframeParams(c1_per_s=1.5, c2_per_s=2.0, c3_per_s=1.5, v_min_m_s=10.0,
                                v_max_m_s=30.0, gamma_max_rad=math.radians(12.6),
                                chi_rate_max_rad_s=0.96),
        cruise_m_s=22.0,
        doc="the ArduPlane SITL plane model (--model plane)"),
    "px4-sih-plane": AirframePreset(
        # PX4 SIH airframe sihsim_airplane: FW_AIRSPD_MIN 10, MAX 20 (trim parameter 15),
        # flown at 11-14 m/s in 1.16.2 SITL (AUTOPILOT_FACTS); roll limit FW_R_LIM 50 deg:
        # g tan(50 deg) / 13 m/s = 0.9 rad/s; climb FW_T_CLMB_MAX 5 m/s ~ asin(5/13).
        airframe=AirframeParams(c1_per_s=1.0, c2_per_s=2.0, c3_per_s=1.5, v_min_m_s=10.0,
                                v_max_m_s=20.0, gamma_max_rad=math.radians(22.0),
                                chi_rate_max_rad_s=0.9),
        cruise_m_s=13.0,
        doc="the PX4 SIH fixed-wing (airframe sihsim_airplane) as 1.16.2 SITL flies it"),
    "copter": AirframePreset(
        # agent/config.py's "copter" airframe: speed band 1-12 m/s, cruise 8, velocity loop
        # c = 2 1/s (tau 0.5 s: "velocity followed within about 2 s", AUTOPILOT_FACTS),
        # climb 2.5 m/s (ArduCopter WPNAV_SPEED_UP 250 cm/s)
        airframe=AirframeParams(v_min_m_s=0.5, v_max_m_s=12.0), cruise_m_s=8.0,
        copter=CopterParams(tau_xy_s=0.5, tau_z_s=0.5, v_xy_max_m_s=12.0, v_up_max_m_s=2.5,
                            v_down_max_m_s=2.5, a_xy_max_m_s2=5.0, a_z_max_m_s2=2.5),
        doc="a generic multicopter matching the agent's copter airframe"),
    "arducopter-sitl": AirframePreset(
        # ArduCopter defaults (AC_WPNav / AC_PosControl): WPNAV_SPEED 1000 cm/s (cruise),
        # WPNAV_SPEED_UP 250, WPNAV_SPEED_DN 150 cm/s, WPNAV_ACCEL 250 cm/s^2,
        # WPNAV_ACCEL_Z 100 cm/s^2; velocity steps of 3-4 m/s followed within about 2 s on
        # 4.7 SITL (AUTOPILOT_FACTS): 1.2-1.6 s at 2.5 m/s^2 plus tau 0.5 s
        airframe=AirframeParams(v_min_m_s=0.5, v_max_m_s=15.0), cruise_m_s=10.0,
        copter=CopterParams(tau_xy_s=0.5, tau_z_s=0.5, v_xy_max_m_s=15.0, v_up_max_m_s=2.5,
                            v_down_max_m_s=1.5, a_xy_max_m_s2=2.5, a_z_max_m_s2=1.0),
        doc="the ArduCopter SITL quad (--model +) with default parameters"),
    "px4-x500": AirframePreset(
        # PX4 multicopter defaults (mc_pos_control_params.c): MPC_XY_VEL_MAX 12,
        # MPC_Z_VEL_MAX_UP 3, MPC_Z_VEL_MAX_DN 1.5 m/s, MPC_ACC_HOR_MAX 5, MPC_ACC_UP_MAX 4
        # m/s^2, velocity P gains MPC_XY_VEL_P_ACC 1.8 (tau 0.56 s) and MPC_Z_VEL_P_ACC 4
        # (tau 0.25 s), MPC_XY_P 0.95, MPC_XY_CRUISE 5 m/s
        airframe=AirframeParams(v_min_m_s=0.5, v_max_m_s=12.0), cruise_m_s=5.0,
        copter=CopterParams(tau_xy_s=1.0 / 1.8, tau_z_s=0.25, v_xy_max_m_s=12.0,
                            v_up_max_m_s=3.0, v_down_max_m_s=1.5, a_xy_max_m_s2=5.0,
                            a_z_max_m_s2=4.0, pos_gain_per_s=0.95),
        doc="the PX4 x500 quad (gz_x500 / SIH quadx) with default parameters"),
}
"""Airframe presets by name, for init files and ``swarm-sim --airframe``."""


@dataclass(frozen=True)
class Fleet:
    """Per-vehicle parameters of N vehicles as arrays, for vectorised stepping."""

    c: FloatArray
    """(N, 3) time constants [c1, c2, c3], 1/s."""
    v_min: FloatArray
    """(N,) lowest speed, m/s."""
    v_max: FloatArray
    """(N,) highest speed, m/s."""
    gamma_max: FloatArray
    """(N,) largest |gamma|, rad."""
    chi_rate_max: FloatArray
    """(N,) largest |chi_dot|, rad/s."""

    @classmethod
    def of(cls, airframes: Sequence[AirframeParams]) -> Fleet:
        """Stack the parameters of several airframes (vehicle order is kept)."""
        if len(airframes) == 0:
            raise ValueError("a fleet needs at least one vehicle")
        return cls(
            c=np.array([[a.c1_per_s, a.c2_per_s, a.c3_per_s] for a in airframes]),
            v_min=np.array([a.v_min_m_s for a in airframes]),
            v_max=np.array([a.v_max_m_s for a in airframes]),
            gamma_max=np.array([a.gamma_max_rad for a in airframes]),
            chi_rate_max=np.array([a.chi_rate_max_rad_s for a in airframes]),
        )

    @classmethod
    def uniform(cls, n: int, airframe: AirframeParams | None = None) -> Fleet:
        """N identical vehicles."""
        return cls.of([airframe or AirframeParams()] * n)

    @property
    def size(self) -> int:
        return int(self.c.shape[0])


def velocity(x: FloatArray) -> FloatArray:
    """Ground-frame velocity (N, 3) of states (N, 6), eq. (2)."""
    v_g, gamma, chi = x[:, 3], x[:, 4], x[:, 5]
    cg = np.cos(gamma)
    return np.stack((v_g * cg * np.cos(chi), v_g * cg * np.sin(chi), v_g * np.sin(gamma)), axis=1)


def clip_command(vc: FloatArray, fleet: Fleet) -> FloatArray:
    """Clip commands to the speed band and flight-path limit; wrap the course command."""
    out = np.empty_like(vc)
    out[:, 0] = np.clip(vc[:, 0], fleet.v_min, fleet.v_max)
    out[:, 1] = np.clip(vc[:, 1], -fleet.gamma_max, fleet.gamma_max)
    out[:, 2] = wrap_angle(vc[:, 2])
    return out


def track_rates(x: FloatArray, vc: FloatArray, fleet: Fleet) -> FloatArray:
    """Track-layer rates [v_g_dot, gamma_dot, chi_dot] (N, 3), eq. (3) with the turn-rate clip.

    ``vc`` must already be clipped (see :func:`clip_command`).
    """
    rates = np.empty((x.shape[0], 3))
    rates[:, 0] = fleet.c[:, 0] * (vc[:, 0] - x[:, 3])
    rates[:, 1] = fleet.c[:, 1] * (vc[:, 1] - x[:, 4])
    chi_rate = fleet.c[:, 2] * wrap_angle(vc[:, 2] - x[:, 5])
    rates[:, 2] = np.clip(chi_rate, -fleet.chi_rate_max, fleet.chi_rate_max)
    return rates


def derivative(x: FloatArray, vc: FloatArray, fleet: Fleet) -> FloatArray:
    """State derivative (N, 6) for clipped commands ``vc``, eq. (1)-(3)."""
    dx = np.empty_like(x)
    dx[:, :3] = velocity(x)
    dx[:, 3:] = track_rates(x, vc, fleet)
    return dx


def acceleration(x: FloatArray, vc: FloatArray, fleet: Fleet) -> FloatArray:
    """Ground-frame acceleration (N, 3) ``v_dot = W V_dot`` (eq. 18) at states ``x``."""
    vdot = track_rates(x, clip_command(vc, fleet), fleet)
    v_g, gamma, chi = x[:, 3], x[:, 4], x[:, 5]
    cg, sg, cc, sc = np.cos(gamma), np.sin(gamma), np.cos(chi), np.sin(chi)
    a = np.empty((x.shape[0], 3))
    a[:, 0] = cg * cc * vdot[:, 0] - v_g * sg * cc * vdot[:, 1] - v_g * cg * sc * vdot[:, 2]
    a[:, 1] = cg * sc * vdot[:, 0] - v_g * sg * sc * vdot[:, 1] + v_g * cg * cc * vdot[:, 2]
    a[:, 2] = sg * vdot[:, 0] + v_g * cg * vdot[:, 1]
    return a


def w_inverse(
    V: FloatArray,
    U: FloatArray,
    *,
    v_floor_m_s: float = 1.0,
    gamma_guard_rad: float = math.radians(85.0),
) -> FloatArray:
    """``W^-1 U`` (eq. 18): the track-state rates that give ground-frame acceleration U.

    W's columns are X, v dX/dgamma and v dX/dchi: the first two orthonormal, the third
    orthogonal to both with norm v cos(gamma) (|det W| = v^2 cos gamma), so::

        W^-1 U = [X . U,  (dX/dgamma . U) / v,  (-sin(chi) U_x + cos(chi) U_y) / (v cos gamma)]

    W is singular at v = 0 and |gamma| = 90 deg: speeds below ``v_floor_m_s`` are taken as
    it and |gamma| above ``gamma_guard_rad`` as it. V, U: (M, 3) -> (M, 3).
    """
    v = np.maximum(V[:, 0], v_floor_m_s)
    g = np.clip(V[:, 1], -gamma_guard_rad, gamma_guard_rad)
    c = V[:, 2]
    cg, sg, cc, sc = np.cos(g), np.sin(g), np.cos(c), np.sin(c)
    ux, uy, uz = U[:, 0], U[:, 1], U[:, 2]
    out = np.empty_like(U)
    out[:, 0] = cg * cc * ux + cg * sc * uy + sg * uz
    out[:, 1] = (-sg * cc * ux - sg * sc * uy + cg * uz) / v
    out[:, 2] = (-sc * ux + cc * uy) / (v * cg)
    return out


def validate(x: FloatArray, vc: FloatArray, fleet: Fleet) -> None:
    """Raise ``ValueError`` unless states and commands fit the fleet and are finite."""
    n = fleet.size
    if x.shape != (n, STATE_DIM):
        raise ValueError(f"state must have shape ({n}, {STATE_DIM}), got {x.shape}")
    if vc.shape != (n, COMMAND_DIM):
        raise ValueError(f"command must have shape ({n}, {COMMAND_DIM}), got {vc.shape}")
    if not (np.isfinite(x).all() and np.isfinite(vc).all()):
        bad = sorted(
            set(np.flatnonzero(~np.isfinite(x).all(axis=1)))
            | set(np.flatnonzero(~np.isfinite(vc).all(axis=1)))
        )
        raise ValueError(f"non-finite state or command for vehicles {bad}")
    bad_state = (x[:, 3] < 0.0) | (np.abs(x[:, 4]) >= np.pi / 2)
    if bad_state.any():
        which = np.flatnonzero(bad_state).tolist()
        raise ValueError(f"states need v_g >= 0 and |gamma| < 90 deg; vehicles {which}")


def step(x: FloatArray, vc: FloatArray, fleet: Fleet, dt: float) -> FloatArray:
    """Advance all vehicles by ``dt`` seconds with classic RK4, commands held (ZOH).

    Deterministic: the same inputs give the same bits. Returns a new state array; the
    course is wrapped to (-pi, pi] after the step.
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be finite and > 0, got {dt}")
    validate(x, vc, fleet)
    u = clip_command(vc, fleet)
    k1 = derivative(x, u, fleet)
    k2 = derivative(x + 0.5 * dt * k1, u, fleet)
    k3 = derivative(x + 0.5 * dt * k2, u, fleet)
    k4 = derivative(x + dt * k3, u, fleet)
    out = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    out[:, 5] = wrap_angle(out[:, 5])
    return out


def simulate(x0: FloatArray, vc: FloatArray, fleet: Fleet, dt: float, steps: int) -> FloatArray:
    """Fly constant commands for ``steps`` steps; returns the states (steps + 1, N, 6)."""
    out = np.empty((steps + 1, *x0.shape))
    out[0] = x0
    for k in range(steps):
        out[k + 1] = step(out[k], vc, fleet, dt)
    return out
