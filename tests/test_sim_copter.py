"""The multicopter personalities (``ardupilot-copter``, ``px4-copter``) and their dynamics.

Conformance-style: a pymavlink client on real UDP sockets talks to the simulator server
run in this process on a simulated clock as fast as the CPU allows (deterministic and
quick); each test cites what it reproduces — ``FACTS`` is /work/shared/AUTOPILOT_FACTS.md
(observed on ArduCopter 4.7 SITL / PX4 1.16.2 SITL), otherwise the upstream source. The
pure model (:mod:`sim_vehicle.copter`) is checked against its closed-form solutions.
MAVSDK and the command-line simulator are checked at the end (real processes).
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle import copter
from sim_vehicle.copter import CopterFleet, CopterParams
from sim_vehicle.dynamics import AIRFRAME_PRESETS
from sim_vehicle.endpoint import EndpointUrl
from sim_vehicle.personality import SimError
from sim_vehicle.scenario import VehicleInit, resolve_init
from sim_vehicle.server import Server, ServerConfig
from tests.sim_fixtures import NAN, Client, client_block, free_port_block, sim_process, until

VEL_ONLY = 3527  # 0b110111000111: FACTS (ArduCopter: "velocity-only type_mask 3527")
VEL_ACC = 0b0000_1100_0000_0111  # velocity + acceleration, no position / yaw / yaw rate
POS_ONLY = 0b0000_1101_1111_1000
AC_GUIDED, AC_LOITER, AC_RTL, AC_LAND, AC_BRAKE = 4, 5, 6, 9, 17
PX4_OFFBOARD, PX4_POSCTL = 6 << 16, 3 << 16
PX4_LOITER, PX4_TAKEOFF = (4 << 16) | (3 << 24), (4 << 16) | (2 << 24)
HOME_ALT = 488.0


# ---------------------------------------------------------------------------- the model


def _fleet(**kw: float) -> CopterFleet:
    return CopterFleet.of([CopterParams(**kw)])


def _simulate(x: np.ndarray, u: np.ndarray, fleet: CopterFleet, seconds: float,
              dt: float = 0.01) -> list[np.ndarray]:
    out = [x]
    for _ in range(round(seconds / dt)):
        out.append(copter.step(out[-1], u, fleet, dt))
    return out


def test_unsaturated_velocity_step_is_first_order_with_tau() -> None:
    """Below the acceleration limit (|dv| / tau = 1 m/s^2 < A_xy = 2.5) a velocity step is
    v(t) = v_c (1 - exp(-t / tau)) exactly (RK4 error far below 1e-6 at dt = 10 ms)."""
    fleet = _fleet(tau_xy_s=0.5, a_xy_max_m_s2=2.5)
    x = np.zeros((1, 7))
    u = np.zeros((1, 7))
    u[0, 0] = 0.5
    xs = _simulate(x, u, fleet, 2.0)
    t = np.arange(len(xs)) * 0.01
    v = np.array([s[0, 3] for s in xs])
    np.testing.assert_allclose(v, 0.5 * (1 - np.exp(-t / 0.5)), atol=1e-6)
    # position is the integral: 0.5 (t - tau (1 - exp(-t / tau)))
    e = np.array([s[0, 0] for s in xs])
    np.testing.assert_allclose(e, 0.5 * (t - 0.5 * (1 - np.exp(-t / 0.5))), atol=1e-6)


def test_limits_hover_yaw_and_vectorisation() -> None:
    fleet = _fleet(tau_xy_s=0.5, v_xy_max_m_s=12.0, v_up_max_m_s=2.5, v_down_max_m_s=1.5,
                   a_xy_max_m_s2=2.5, a_z_max_m_s2=1.0, tau_yaw_s=0.3,
                   yaw_rate_max_rad_s=math.radians(90.0))
    x = np.zeros((1, 7))
    u = np.array([[30.0, 40.0, 10.0, 0.0, 0.0, 0.0, math.radians(-170.0)]])
    a = copter.acceleration(x, copter.clip_command(u, fleet), fleet)
    assert math.hypot(a[0, 0], a[0, 1]) == pytest.approx(2.5)  # A_xy, direction kept
    assert a[0, 0] / a[0, 1] == pytest.approx(0.75)
    assert a[0, 2] == pytest.approx(1.0)  # A_z
    xs = _simulate(x, u, fleet, 10.0)
    end = xs[-1][0]
    assert math.hypot(end[3], end[4]) == pytest.approx(12.0, abs=1e-3)  # V_xy
    assert end[5] == pytest.approx(2.5, abs=1e-3)  # V_up
    assert end[6] == pytest.approx(math.radians(-170.0), abs=1e-6)
    # the yaw went the short way (negative, at most 90 deg/s)
    yaws = np.array([s[0, 6] for s in xs[:50]])
    assert np.all(np.diff(yaws) <= 1e-12) and np.all(np.diff(yaws) >= -math.radians(90) * 0.01
                                                     - 1e-9)
    # hover: zero command from rest stays exactly at rest
    still = np.array([[1.0, 2.0, 30.0, 0.0, 0.0, 0.0, 0.3]])
    hold = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3]])
    np.testing.assert_allclose(copter.step(still, hold, fleet, 0.01), still, atol=1e-12)
    # N vehicles at once = each alone
    rng = np.random.default_rng(3)
    xn, un = rng.normal(size=(4, 7)), rng.normal(scale=5.0, size=(4, 7))
    many = CopterFleet.of([CopterParams(tau_xy_s=0.2 + 0.1 * i) for i in range(4)])
    together = copter.step(xn, un, many, 0.01)
    for i in range(4):
        alone = copter.step(xn[i:i + 1], un[i:i + 1],
                            CopterFleet.of([CopterParams(tau_xy_s=0.2 + 0.1 * i)]), 0.01)
        np.testing.assert_array_equal(together[i], alone[0])
    with pytest.raises(ValueError, match="non-finite"):
        copter.step(np.full((1, 7), np.nan), hold, fleet, 0.01)
    with pytest.raises(ValueError, match="finite and > 0"):
        CopterParams(tau_xy_s=0.0)


def test_acceleration_feed_forward_removes_the_ramp_lag() -> None:
    """Tracking a velocity ramp v_c = a t: with the feed-forward a the error tends to 0;
    without it to the first-order lag a tau (0.5 m/s^2 x 0.5 s = 0.25 m/s)."""
    fleet = _fleet(tau_xy_s=0.5)
    lag = {}
    for ff in (0.0, 0.5):
        x = np.zeros((1, 7))
        for k in range(400):
            u = np.array([[0.5 * k * 0.01, 0.0, 0.0, ff, 0.0, 0.0, 0.0]])
            x = copter.step(x, u, fleet, 0.01)
        lag[ff] = 0.5 * 4.0 - x[0, 3]
    assert lag[0.0] == pytest.approx(0.25, abs=0.01)
    assert abs(lag[0.5]) < 0.01


def test_a_feed_forward_does_not_push_past_the_top_speed() -> None:
    """A target at V_xy (12 m/s) with a 2 m/s^2 feed-forward along it: the copter reaches
    12 m/s and stays there (steady state of the bare model: 12 + tau a = 13 m/s); a
    feed-forward across the velocity still turns it, and braking is never limited."""
    fleet = _fleet(tau_xy_s=0.5, v_xy_max_m_s=12.0, a_xy_max_m_s2=5.0)
    x = np.array([[0.0, 0.0, 50.0, 11.0, 0.0, 0.0, 0.0]])
    u = np.array([[12.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0]])
    xs = _simulate(x, copter.clip_command(u, fleet), fleet, 20.0)
    speeds = [math.hypot(s[0, 3], s[0, 4]) for s in xs]
    assert max(speeds) <= 12.0 + 0.05 and speeds[-1] == pytest.approx(12.0, abs=0.05)
    at_top = np.array([[0.0, 0.0, 50.0, 12.0, 0.0, 0.0, 0.0]])
    turn = copter.acceleration(at_top, np.array([[12.0, 0.0, 0.0, 2.0, 3.0, 0.0, 0.0]]),
                               fleet)
    assert turn[0, 0] == pytest.approx(0.0, abs=1e-12) and turn[0, 1] == pytest.approx(3.0)
    brake = copter.acceleration(at_top, np.zeros((1, 7)), fleet)
    assert brake[0, 0] == pytest.approx(-5.0)  # -12 / 0.5 within A_xy


def test_attitude_is_the_tilt_of_the_thrust() -> None:
    """Accelerating north at 2.5 m/s^2 facing north: pitch nose down atan(2.5 / g)."""
    fleet = _fleet(a_xy_max_m_s2=2.5)
    x = np.zeros((1, 7))
    u = np.array([[0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    att = copter.attitude(x, u, fleet)
    assert att[0, 1] == pytest.approx(-math.atan(2.5 / copter.G_M_S2))
    assert att[0, 0] == pytest.approx(0.0, abs=1e-12)
    x[0, 6] = math.pi / 2  # facing east: the same acceleration is a roll to the left
    assert copter.attitude(x, u, fleet)[0, 0] == pytest.approx(-math.atan(2.5 / copter.G_M_S2))


# ---------------------------------------------------------------------------- the wire


class Rig:
    """One simulated copter (in-process server, simulated clock as fast as possible) and
    a ground station on a real UDP socket where the server sends (``udpout``)."""

    def __init__(self, personality: str, *, airborne: bool = True, alt_m: float = 20.0,
                 params: dict[str, float] | None = None, preset: str | None = None) -> None:
        self.client: Client = client_block(1)[0]
        self.client.sock.setblocking(False)  # drain() reads until nothing is waiting
        name = preset or {"ardupilot-copter": "arducopter-sitl",
                          "px4-copter": "px4-x500"}[personality]
        p = AIRFRAME_PRESETS[name]
        init = VehicleInit(position_enu_m=(0.0, 0.0, alt_m if airborne else 0.0),
                           speed_m_s=0.0, airborne=airborne, airframe=p.airframe,
                           cruise_m_s=p.cruise_m_s, copter=p.copter, params=params or {})
        self.server = Server(ServerConfig(url=EndpointUrl("udpout", "127.0.0.1",
                                                          self.client.port),
                                          personality=personality, speedup=math.inf),
                             [init])
        self.ap = self.server.autopilots[0]
        self.run(1.1)  # the first HEARTBEAT tells the client where the vehicle is
        assert self.client.remote is not None

    @property
    def t(self) -> float:
        return self.server.time_s

    @property
    def pos(self) -> np.ndarray:
        return self.server.xq[0, 0:3].copy()

    @property
    def vel(self) -> np.ndarray:
        return self.server.xq[0, 3:6].copy()

    def run(self, seconds: float, *, every_s: float | None = None,
            send: Callable[[], None] | None = None) -> None:
        """Advance simulated time, calling ``send`` every ``every_s`` simulated seconds."""
        end = self.t + seconds
        while self.t < end - 1e-9:
            if send is not None:
                send()
            step = min(every_s or 0.1, end - self.t)
            self.server.run(lambda: False, until_s=self.t + step)
            self.drain()

    def drain(self) -> None:
        while self.client.poll(0.0):
            pass

    def command(self, command: int, *params: float) -> list[int]:
        """COMMAND_LONG (missing params NaN, as MAVSDK sends them): every ACK result."""
        p = list(params) + [NAN] * (7 - len(params))
        self.drain()
        start = len(self.client.received)
        self.client.send(mav.MAVLink_command_long_message(1, 1, command, 0, *p))
        self.run(0.2)
        return [int(m.result) for m in self.client.received[start:]
                if m.get_type() == "COMMAND_ACK" and m.command == command]

    def setpoint(self, mask: int, *, pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 vel: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 acc: tuple[float, float, float] = (0.0, 0.0, 0.0), yaw: float = 0.0,
                 frame: int = mav.MAV_FRAME_LOCAL_NED) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (NED: north, east, down)."""
        self.client.send(mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, frame, mask, *pos, *vel, *acc, yaw, 0.0))

    def mode(self) -> int:
        hb = [m for m in self.client.received if m.get_type() == "HEARTBEAT"]
        return int(hb[-1].custom_mode)

    def texts(self) -> list[str]:
        return [m.text for m in self.client.received if m.get_type() == "STATUSTEXT"]

    def close(self) -> None:
        self.server.close()
        self.client.close()


@pytest.fixture
def rigs() -> Any:
    made: list[Rig] = []

    def make(personality: str, **kw: Any) -> Rig:
        made.append(Rig(personality, **kw))
        return made[-1]

    yield make
    for r in made:
        r.close()


def test_arducopter_heartbeat_streams_and_modes(rigs: Any) -> None:
    """FACTS: HEARTBEAT MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_TYPE_QUADROTOR; "ArduCopter's
    defaults are 0 in its source (heartbeats only until asked)"; REQUEST_DATA_STREAM sets
    rates. Mode numbers GUIDED 4, LOITER 5, RTL 6, LAND 9, BRAKE 17 (ArduCopter/mode.h);
    an airborne vehicle starts in LOITER; an unknown custom mode is FAILED ("No such
    mode", GCS_MAVLINK::_set_mode_common, as ArduPlane 4.7 SITL answered)."""
    r = rigs("ardupilot-copter")
    kinds = {m.get_type() for m in r.client.received}
    assert kinds <= {"HEARTBEAT", "STATUSTEXT"}, kinds
    hb = r.client.received[-1] if r.client.received[-1].get_type() == "HEARTBEAT" else \
        [m for m in r.client.received if m.get_type() == "HEARTBEAT"][-1]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mav.MAV_TYPE_QUADROTOR,
                                                       mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                       AC_LOITER)
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    r.client.send(mav.MAVLink_request_data_stream_message(1, 1, 0, 10, 1))
    r.run(1.0)
    got = [m for m in r.client.received if m.get_type() == "GLOBAL_POSITION_INT"]
    assert len(got) >= 8 and got[-1].relative_alt == pytest.approx(20000, abs=20)
    assert {"LOCAL_POSITION_NED", "VFR_HUD", "SYS_STATUS", "ATTITUDE"} <= \
        {m.get_type() for m in r.client.received}
    for number in (AC_GUIDED, AC_BRAKE, AC_RTL, AC_LAND, AC_LOITER):
        assert r.command(176, 1, number) == [0]
        r.run(1.1)
        assert r.mode() == number
    assert r.command(176, 1, 99) == [mav.MAV_RESULT_FAILED]
    assert r.mode() == AC_LOITER
    # hovering in LOITER (once settled on its stopping point): the position holds
    r.run(8.0)
    p0 = r.pos
    r.run(3.0)
    assert np.linalg.norm(r.pos - p0) < 0.05 and np.linalg.norm(r.vel) < 0.02


def test_arducopter_guided_velocity_follows_then_stops_on_guid_timeout(rigs: Any) -> None:
    """FACTS: velocity-only 3527 at 4 Hz, "velocity followed within about 2 s (3.04 / 4.05
    m/s for 3 / 4 asked); zero velocity holds position. Velocity and acceleration targets
    stop after GUID_TIMEOUT (3 s default) without a stream" (``velaccel_control_run``:
    "set velocity to zero ... if no updates received for 3 seconds"). The vehicle stays in
    GUIDED."""
    r = rigs("ardupilot-copter")
    assert r.command(176, 1, AC_GUIDED) == [0]
    t0 = r.t
    r.run(2.0, every_s=0.25, send=lambda: r.setpoint(VEL_ONLY, vel=(3.0, 0.0, 0.0)))
    assert r.vel[1] == pytest.approx(3.0, abs=0.15)  # north, within about 2 s
    r.run(2.5, every_s=0.25, send=lambda: r.setpoint(VEL_ONLY, vel=(0.0, -2.0, 0.0)))
    r.setpoint(VEL_ONLY, vel=(0.0, -2.0, 0.0))
    r.run(0.05)
    assert r.vel[0] == pytest.approx(-2.0, abs=0.1) and abs(r.vel[1]) < 0.15  # west
    r.run(2.9)  # no stream: still flying the last target until GUID_TIMEOUT
    assert r.vel[0] == pytest.approx(-2.0, abs=0.02)
    r.run(0.1)
    assert -2.0 < r.vel[0] < -1.8  # zeroed at 3 s: braking at 2.5 m/s^2
    r.run(2.5)  # 2 m/s at 2.5 m/s^2 plus the tau tail: hovering
    assert np.linalg.norm(r.vel) < 0.1 and r.mode() == AC_GUIDED
    assert r.t - t0 > 9.0
    # zero velocity holds position
    r.run(1.0, every_s=0.25, send=lambda: r.setpoint(VEL_ONLY))
    p0 = r.pos
    r.run(2.0, every_s=0.25, send=lambda: r.setpoint(VEL_ONLY))
    assert np.linalg.norm(r.pos - p0) < 0.1


def test_velocity_time_constant_over_the_wire(rigs: Any) -> None:
    """An unsaturated 1 m/s step (1 / tau = 2 m/s^2 < WPNAV_ACCEL 2.5): 63 % at tau =
    0.5 s (the arducopter-sitl preset), read from LOCAL_POSITION_NED at 50 Hz; +-40 ms
    (two telemetry periods)."""
    r = rigs("ardupilot-copter")
    r.command(511, 32, 20000, 0, 0, 0, 0, 0)
    r.command(176, 1, AC_GUIDED)
    r.run(0.5)
    start = len(r.client.received)
    r.run(2.0, every_s=0.25, send=lambda: r.setpoint(VEL_ONLY, vel=(0.0, 1.0, 0.0)))
    lp = [m for m in r.client.received[start:] if m.get_type() == "LOCAL_POSITION_NED"]
    t0 = lp[0].time_boot_ms
    t63 = next(m.time_boot_ms for m in lp if m.vy >= 1.0 - math.exp(-1.0))
    assert (t63 - t0) / 1000.0 == pytest.approx(0.5, abs=0.04)


@pytest.mark.parametrize("personality", ["ardupilot-copter", "px4-copter"])
def test_acceleration_feed_forward_is_flown(rigs: Any, personality: str) -> None:
    """The agent's ``velocity`` output streams v and a = dv/dt (type_mask 3079: velocity +
    acceleration). Ramp v = 0.5 t m/s east at 20 Hz for 4 s: with the acceleration the
    speed lags the ramp by < 0.1 m/s, with the velocity-only mask by about a tau
    (0.25-0.28 m/s) — ArduCopter ``set_velaccel`` / PX4 ``PositionControl`` add the
    acceleration as feed-forward."""
    lag = {}
    for mask in (VEL_ACC, VEL_ONLY):
        r = rigs(personality)
        if personality == "ardupilot-copter":
            r.command(176, 1, AC_GUIDED)
        else:
            r.setpoint(mask)
            assert 0 in r.command(176, 129, 6)
        t0 = r.t

        def send(r: Rig = r, t0: float = t0, mask: int = mask) -> None:
            r.setpoint(mask, vel=(0.0, 0.5 * (r.t - t0), 0.0), acc=(0.0, 0.5, 0.0))

        r.run(4.0, every_s=0.05, send=send)
        lag[mask] = 0.5 * (r.t - t0) - r.vel[0]
    assert abs(lag[VEL_ACC]) < 0.1, lag
    assert lag[VEL_ONLY] > 0.2, lag


def test_arducopter_position_target_and_bad_setpoints(rigs: Any,
                                                      caplog: pytest.LogCaptureFixture) -> None:
    """Position only (mask 3576): flown to the point and held (no timeout). A NaN
    velocity in GUIDED fails ``sane_vel_or_acc_vector``: "input is not valid so stop"
    (GCS_Mavlink.cpp, ``mode_guided.init(true)``): the copter brakes and hovers; logged
    once however many come. An unsupported frame (GLOBAL 0 in the LOCAL message) stops it
    too. Outside GUIDED setpoints are ignored."""
    r = rigs("ardupilot-copter")
    r.command(176, 1, AC_GUIDED)
    r.setpoint(POS_ONLY, pos=(20.0, 10.0, -25.0))
    r.run(15.0)
    np.testing.assert_allclose(r.pos, [10.0, 20.0, 25.0], atol=0.2)
    r.run(2.0, every_s=0.25, send=lambda: r.setpoint(VEL_ONLY, vel=(4.0, 0.0, 0.0)))
    assert r.vel[1] > 3.5
    with caplog.at_level(logging.WARNING, logger="sim_vehicle.link"):
        r.run(0.5, every_s=0.05, send=lambda: r.setpoint(VEL_ONLY, vel=(NAN, 0.0, 0.0)))
    r.run(3.0)
    assert np.linalg.norm(r.vel) < 0.1  # stopped at once, not after GUID_TIMEOUT
    assert sum("setpoint ignored" in m for m in caplog.messages) == 1
    r.run(2.0, every_s=0.25, send=lambda: r.setpoint(VEL_ONLY, vel=(4.0, 0.0, 0.0)))
    assert r.vel[1] > 3.5
    r.setpoint(VEL_ONLY, vel=(4.0, 0.0, 0.0), frame=mav.MAV_FRAME_GLOBAL)
    r.run(3.0)
    assert np.linalg.norm(r.vel) < 0.1
    r.command(176, 1, AC_LOITER)
    p0 = r.pos
    r.run(2.0, every_s=0.25, send=lambda: r.setpoint(VEL_ONLY, vel=(4.0, 0.0, 0.0)))
    assert np.linalg.norm(r.pos - p0) < 0.5  # LOITER: ignored


def test_yaw_target_and_body_frame_velocity(rigs: Any) -> None:
    """A yaw target turns the nose (the short way, at most SIM_YAW_RATE 90 deg/s) whatever
    the course; BODY_NED velocities are rotated by the yaw (``rotate_body_frame_to_NE``):
    forward with the nose east flies east. ATTITUDE / VFR_HUD report the yaw."""
    r = rigs("ardupilot-copter")
    r.command(511, 30, 50000, 0, 0, 0, 0, 0)  # ATTITUDE 20 Hz
    r.command(176, 1, AC_GUIDED)
    vel_yaw = 0b0000_1001_1100_0111  # velocity + yaw
    assert r.server.xq[0, 6] == pytest.approx(math.pi / 2)  # hovering, nose east
    r.run(0.5, every_s=0.25, send=lambda: r.setpoint(vel_yaw, yaw=math.pi))  # south
    assert math.pi / 2 < r.server.xq[0, 6] < math.pi / 2 + math.radians(45.0) + 1e-6
    r.run(2.0, every_s=0.25, send=lambda: r.setpoint(vel_yaw, yaw=math.pi))
    att = [m for m in r.client.received if m.get_type() == "ATTITUDE"][-1]
    assert abs(math.remainder(att.yaw - math.pi, 2 * math.pi)) < 0.01
    assert np.linalg.norm(r.vel) < 0.01  # turned on the spot
    r.run(3.0, every_s=0.25, send=lambda: r.setpoint(VEL_ONLY, vel=(2.0, 0.0, 0.0),
                                                     frame=mav.MAV_FRAME_BODY_NED))
    assert r.vel[1] == pytest.approx(-2.0, abs=0.05) and abs(r.vel[0]) < 0.05  # south


def test_arducopter_takeoff_in_guided_after_arming_and_auto_disarm(rigs: Any) -> None:
    """FACTS: "GUIDED, arm, MAV_CMD_NAV_TAKEOFF 10 m -> ACCEPTED". ``do_user_takeoff``
    refuses it disarmed or below the vehicle (FAILED); the climb runs at WPNAV_SPEED_UP
    (2.5 m/s) and holds the altitude in GUIDED. Armed on the ground without a takeoff for
    DISARM_DELAY (10 s) it disarms (``Copter::auto_disarm_check``)."""
    r = rigs("ardupilot-copter", airborne=False)
    assert r.command(22, 0, 0, 0, 0, 0, 0, 10) == [mav.MAV_RESULT_FAILED]  # disarmed
    assert r.command(176, 1, AC_GUIDED) == [0]
    assert r.command(400, 1) == [0]
    assert r.command(511, 245, 100000, 0, 0, 0, 0, 0) == [0]  # EXTENDED_SYS_STATE 10 Hz
    assert r.command(22, 0, 0, 0, 0, 0, 0, 10) == [0]
    r.run(3.5)  # WPNAV_ACCEL_Z 1 m/s^2 to 2 m/s, then the tau tail
    assert r.vel[2] == pytest.approx(2.5, abs=0.1)

    def landed() -> int:
        return int([m for m in r.client.received
                    if m.get_type() == "EXTENDED_SYS_STATE"][-1].landed_state)

    assert landed() == mav.MAV_LANDED_STATE_TAKEOFF  # GCS_MAVLINK_Copter::landed_state
    r.run(5.0)
    assert r.pos[2] == pytest.approx(10.0, abs=0.3) and r.mode() == AC_GUIDED
    assert landed() == mav.MAV_LANDED_STATE_IN_AIR
    assert r.command(22, 0, 0, 0, 0, 0, 0, 20) == [mav.MAV_RESULT_FAILED]  # flying
    # LAND: descends and disarms on touchdown
    assert r.command(176, 1, AC_LAND) == [0]
    r.run(25.0)
    assert r.pos[2] == 0.0 and not r.ap.armed
    # armed, never took off: auto disarm after DISARM_DELAY
    r.command(176, 1, AC_GUIDED)
    assert r.command(400, 1) == [0]
    r.run(9.0)
    assert r.ap.armed
    r.run(1.5)
    assert not r.ap.armed and any("auto disarm" in t for t in r.texts())
    # arming refused in a mode that does not allow it
    r.command(176, 1, AC_RTL)
    assert r.command(400, 1) == [mav.MAV_RESULT_FAILED]


def test_px4_copter_offboard_entry_loss_and_return(rigs: Any) -> None:
    """FACTS (PX4 1.16.2): OFFBOARD in the air with no setpoints -> ACCEPTED then
    TEMPORARILY_REJECTED, mode unchanged; one setpoint is enough; "about 1 s after the
    stream stops PX4 announces 'Failsafe activated' and runs COM_OBL_RC_ACT (default 0 =
    Position)": POSCTL, which on a multicopter holds the stopping point; "the fallback
    clears itself when setpoints return". MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4."""
    r = rigs("px4-copter")
    hb = [m for m in r.client.received if m.get_type() == "HEARTBEAT"][-1]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mav.MAV_TYPE_QUADROTOR,
                                                       mav.MAV_AUTOPILOT_PX4, PX4_LOITER)
    assert r.command(176, 129, 6) == [0, mav.MAV_RESULT_TEMPORARILY_REJECTED]
    r.run(1.1)
    assert r.mode() == PX4_LOITER
    r.setpoint(VEL_ONLY, vel=(0.0, 3.0, 0.0))
    assert r.command(176, 129, 6) == [0, 0]
    r.run(3.0, every_s=0.05, send=lambda: r.setpoint(VEL_ONLY, vel=(0.0, 3.0, 0.0)))
    assert r.mode() == PX4_OFFBOARD and r.vel[0] == pytest.approx(3.0, abs=0.1)
    last = r.t
    r.run(0.9)
    assert r.ap.mode.name == "OFFBOARD"
    r.run(0.2)
    assert r.ap.mode.name == "POSCTL" and r.t - last <= 1.1 + 1e-6
    assert any("Failsafe activated" in t for t in r.texts())
    r.run(4.0)
    assert np.linalg.norm(r.vel) < 0.1  # Position mode, sticks centred: holds
    r.run(1.0, every_s=0.05, send=lambda: r.setpoint(VEL_ONLY, vel=(0.0, -2.0, 0.0)))
    assert r.ap.mode.name == "OFFBOARD" and r.vel[0] < -1.0  # cleared, flying again


def test_px4_copter_position_velocity_acceleration_setpoints(rigs: Any,
                                                             caplog: pytest.LogCaptureFixture
                                                             ) -> None:
    """MC offboard flies position, velocity and acceleration setpoints
    (``offboard_control_mode``; PositionControl: v = K_p (r_sp - r) + v_sp): a position
    setpoint is reached and held; acceleration only is flown as such; a NaN velocity is
    ignored (logged once) and the last setpoint is still flown. Setpoints sent before the
    switch are not flown (FACTS)."""
    r = rigs("px4-copter")
    r.setpoint(POS_ONLY, pos=(30.0, 0.0, -20.0))
    r.run(0.5)
    assert np.linalg.norm(r.vel) < 0.01  # not in OFFBOARD yet: not flown
    assert r.command(176, 129, 6) == [0, 0]  # the setpoint is younger than COM_OF_LOSS_T
    r.run(0.5)
    assert np.linalg.norm(r.vel) < 0.01  # sent before the switch: not flown, holds
    r.run(12.0, every_s=0.1, send=lambda: r.setpoint(POS_ONLY, pos=(30.0, 0.0, -20.0)))
    np.testing.assert_allclose(r.pos, [0.0, 30.0, 20.0], atol=0.3)
    accel_only = 0b0000_1100_0011_1111
    r.run(2.0, every_s=0.1, send=lambda: r.setpoint(accel_only, acc=(1.0, 0.0, 0.0)))
    assert r.vel[1] > 0.5  # accelerating north
    r.run(2.0, every_s=0.1, send=lambda: r.setpoint(VEL_ONLY, vel=(0.0, 2.0, 0.0)))
    with caplog.at_level(logging.WARNING, logger="sim_vehicle.link"):
        r.run(0.5, every_s=0.05, send=lambda: r.setpoint(VEL_ONLY, vel=(NAN, 2.0, 0.0)))
    assert r.vel[0] == pytest.approx(2.0, abs=0.1)  # the last valid setpoint
    assert sum("setpoint ignored" in m for m in caplog.messages) == 1
    # the NaN stream is no offboard signal: COM_OF_LOSS_T after the last good one
    assert r.ap.mode.name == "OFFBOARD"
    r.run(0.6, every_s=0.05, send=lambda: r.setpoint(VEL_ONLY, vel=(NAN, 2.0, 0.0)))
    assert r.ap.mode.name == "POSCTL"


def test_px4_copter_takeoff_then_hold_and_return(rigs: Any) -> None:
    """PX4: NAV_TAKEOFF (param7 AMSL) switches to AUTO.TAKEOFF, arming starts the climb at
    MPC_TKO_SPEED (1.5 m/s), then AUTO.LOITER (navigator); RTL climbs to RTL_RETURN_ALT,
    flies home and lands ("Disarmed by landing")."""
    r = rigs("px4-copter", airborne=False, params={"RTL_RETURN_ALT": 15.0})
    assert 0 in r.command(22, 0, 0, 0, NAN, NAN, NAN, HOME_ALT + 8.0)
    assert r.command(400, 1) == [0]
    r.run(2.0)
    assert r.vel[2] == pytest.approx(1.5, abs=0.05)
    r.run(5.0)
    assert r.pos[2] == pytest.approx(8.0, abs=0.4) and r.ap.mode.name == "AUTO.LOITER"
    r.setpoint(VEL_ONLY, vel=(0.0, 4.0, 0.0))
    r.command(176, 129, 6)
    r.run(5.0, every_s=0.05, send=lambda: r.setpoint(VEL_ONLY, vel=(0.0, 4.0, 0.0)))
    assert r.pos[0] > 12.0
    assert 0 in r.command(20)
    r.run(8.0)
    assert r.pos[2] == pytest.approx(15.0, abs=1.0)
    r.run(40.0)
    assert r.pos[2] == 0.0 and not r.ap.armed and np.hypot(*r.pos[:2]) < 1.5


def test_mode_numbers_and_types_match_pymavlink() -> None:
    """ArduCopter custom modes as pymavlink's ``mode_mapping_acm``; PX4 MC shares PX4's
    main / sub modes; both report MAV_TYPE_QUADROTOR."""
    from pymavlink import mavutil

    from sim_vehicle.personality import ArduCopter, Px4, Px4Copter

    for m in ArduCopter().modes:
        assert mavutil.mode_mapping_acm[m.custom_mode] == m.name
    assert set(Px4.modes) <= set(Px4Copter().modes)
    assert ArduCopter.vehicle_type == Px4Copter.vehicle_type == mav.MAV_TYPE_QUADROTOR


def test_copter_personality_needs_a_copter_preset() -> None:
    port = free_port_block(1)
    plane = resolve_init(None, 1, preset="arduplane-sitl")
    with pytest.raises(SimError, match="multicopter"):
        Server(ServerConfig(url=EndpointUrl("udpout", "127.0.0.1", port),
                            personality="ardupilot-copter"), plane)
    with pytest.raises(SimError, match="fixed-wing"):
        Server(ServerConfig(url=EndpointUrl("udpout", "127.0.0.1", port), personality="px4"),
               resolve_init(None, 1, preset="copter"))


# ---------------------------------------------------------------------------- processes


def test_swarm_sim_copter_cli_and_mavsdk_offboard_velocity() -> None:
    """``swarm-sim --personality px4-copter`` (default airframe px4-x500, parked): MAVSDK
    4.1 connects, arms, takes off, starts offboard with ``set_velocity_ned`` (one setpoint
    first, as its example does) and the copter flies it."""
    from mavsdk.asyncio.mavsdk import Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
    from mavsdk.component_type import ComponentType

    port = free_port_block(1)

    async def fly() -> None:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await mavsdk.first_autopilot(timeout_s=30.0)
            assert system is not None
            tel, action, offboard = TelemetryAsync(system), ActionAsync(system), \
                OffboardAsync(system)
            await action.set_takeoff_altitude(5.0)
            await action.arm()
            await action.takeoff()
            await until(tel.subscribe_position(), lambda p: p.relative_altitude_m > 4.5, 15.0)
            await offboard.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 0.0))
            await offboard.start()
            await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0)
            await until(tel.subscribe_velocity_ned(), lambda v: v.north_m_s > 1.9, 5.0)
            await offboard.stop()

    with sim_process(["--vehicles", "1", "--mavlink", f"udpout:127.0.0.1:{port}",
                      "--personality", "px4-copter", "--speedup", "2"]):
        asyncio.run(asyncio.wait_for(fly(), 60.0))
