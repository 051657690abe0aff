"""Real SITL in the loop (issue 10 item 5): the scene scaling (:mod:`gcs.sitl_scene`, pure)
and the launcher's SITL plumbing (:mod:`gcs.sitl`), the latter with stand-in binaries
(``tests/sitl_standin.py``: the ArduPlane / PX4 SITL command lines, ``swarm-sim`` on the
ports and system id real SITL would use) and, marked ``real_sitl`` (deselected by
default), a short demo with the user's binaries."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from agent.config import parse_config
from gcs import launcher as lch
from gcs.clearance import point_clearance
from gcs.mission_config import derive_mission, mission_scene
from gcs.sitl_scene import SceneScaling, scale_factor, scale_point, scale_scene, scaling_for

REPO = Path(__file__).resolve().parents[1]


def _cfg(output: str, airframe: str):  # type: ignore[no-untyped-def]
    return parse_config(lch.mission_dict(n_followers=4, swarm="t", output=output,
                                         airframe=airframe))


def test_paper_airframe_is_the_identity() -> None:
    cfg = _cfg("ardupilot-plane", "paper-100")
    s = scaling_for(cfg)
    assert s.identity
    scene = mission_scene("complex", 0, derive_mission(cfg))
    assert scale_scene(scene, s)[0] is scene


@pytest.mark.parametrize(("output", "airframe", "k_min", "k_max"), [
    # k_turn = R_t / 399.7 m: ArduPlane SITL 300 m -> 0.75; PX4 SIH 89 m -> 0.22 is below
    # k_fit = c / (100 + c_ref) (c ~ 113 m with the px4-plane allowance) ~ 0.5
    ("ardupilot-plane", "arduplane-sitl", 0.74, 0.76),
    ("px4-plane", "px4-sih-plane", 0.45, 0.55),
    ("velocity", "copter", 0.25, 0.35),
])
def test_scale_factor_per_airframe(output: str, airframe: str, k_min: float,
                                   k_max: float) -> None:
    s = scaling_for(_cfg(output, airframe))
    assert k_min < s.k < k_max
    # every sphere keeps at least half its plainly scaled radius (k_fit's definition)
    assert s.k * (200.0 + s.clearance_ref_m) - s.clearance_m >= 0.5 * s.k * 200.0 - 1e-9


def test_configuration_space_is_the_paper_scaled() -> None:
    """sdf'(p') - c = k (sdf(p) - c_ref) for spheres and the ground, and for the cones'
    sides (their rounded tips and base rims are not mapped exactly)."""
    cfg = _cfg("ardupilot-plane", "arduplane-sitl")
    s = scaling_for(cfg)
    scene = mission_scene("complex", 3, derive_mission(cfg))
    scaled, dropped = scale_scene(scene, s)
    assert dropped == 0
    rng = np.random.default_rng(7)
    p = rng.uniform(scene.bounds_min, scene.bounds_max, (4000, 3))
    q = scale_point(p, s)
    o = scene.obstacles
    from gcs.clearance import ObstacleSet

    spheres = ObstacleSet(sphere_centers=o.sphere_centers, sphere_radii=o.sphere_radii,
                          ground_z=o.ground_z)
    o2 = scaled.obstacles
    spheres2 = ObstacleSet(sphere_centers=o2.sphere_centers, sphere_radii=o2.sphere_radii,
                           ground_z=o2.ground_z)
    lhs = point_clearance(q, spheres2) - s.clearance_m
    rhs = s.k * (point_clearance(p, spheres) - s.clearance_ref_m)
    assert np.max(np.abs(lhs - rhs)) < 1e-6
    # cones: points whose nearest point is on the side, 0.1-0.9 of the way up, < 100 m out
    for i in range(o.n_cones):
        one = ObstacleSet(cone_base_centers=o.cone_base_centers[i:i + 1],
                          cone_base_radii=o.cone_base_radii[i:i + 1],
                          cone_heights=o.cone_heights[i:i + 1])
        one2 = ObstacleSet(cone_base_centers=o2.cone_base_centers[i:i + 1],
                           cone_base_radii=o2.cone_base_radii[i:i + 1],
                           cone_heights=o2.cone_heights[i:i + 1])
        a, h = float(o.cone_base_radii[i]), float(o.cone_heights[i])
        t = rng.uniform(0.1, 0.9, 200)
        out = rng.uniform(0.0, 100.0, 200)
        phi = rng.uniform(0.0, 2 * np.pi, 200)
        norm = np.array([h, a]) / np.hypot(a, h)  # outward normal of the side in (r, z)
        r = a * (1 - t) + out * norm[0]
        z = h * t + out * norm[1]
        pc = np.stack([o.cone_base_centers[i, 0] + r * np.cos(phi),
                       o.cone_base_centers[i, 1] + r * np.sin(phi), z], axis=1)
        qc = scale_point(pc, s)
        # keep the points whose foot on the side lies inside the side in both cones (the
        # precondition: the offset cone's tip sits lower for a larger clearance c)
        a2, h2 = float(o2.cone_base_radii[i]), float(o2.cone_heights[i])
        r2 = np.hypot(qc[:, 0] - o2.cone_base_centers[i, 0], qc[:, 1] - o2.cone_base_centers[i, 1])
        u1 = ((r - a) * -a + z * h) / (a * a + h * h)
        u2 = ((r2 - a2) * -a2 + qc[:, 2] * h2) / (a2 * a2 + h2 * h2)
        side = (u1 > 0.02) & (u1 < 0.98) & (u2 > 0.02) & (u2 < 0.98)
        assert side.sum() >= 50, side.sum()
        lhs = point_clearance(qc[side], one2) - s.clearance_m
        rhs = s.k * (point_clearance(pc[side], one) - s.clearance_ref_m)
        assert np.max(np.abs(lhs - rhs)) < 0.01  # the cone distance is solved to ~1 mm
    # start, goal, box
    assert np.allclose(scaled.start, scale_point(scene.start, s))
    assert np.allclose(scaled.goal, s.k * scene.goal + [0, 0, s.dz_m])
    assert scaled.goal_radius == pytest.approx(s.k * scene.goal_radius)
    assert scaled.bounds_min[2] == 0.0
    assert scaled.bounds_max[0] == pytest.approx(2500.0 * s.k)


def test_absolute_clearances_fit_the_scaled_start() -> None:
    """The leader's start keeps the mission's clearance c from every scaled obstacle and
    the ground (it kept c_ref in the paper scene: the map keeps C-clearance >= 0)."""
    for output, airframe in (("ardupilot-plane", "arduplane-sitl"),
                             ("px4-plane", "px4-sih-plane")):
        cfg = _cfg(output, airframe)
        s = scaling_for(cfg)
        scene = mission_scene("complex", 0, derive_mission(cfg))
        scaled, _ = scale_scene(scene, s)
        c0 = float(point_clearance(scene.start[None], scene.obstacles)[0])
        c1 = float(point_clearance(scaled.start[None], scaled.obstacles)[0])
        assert c0 >= s.clearance_ref_m
        assert c1 - s.clearance_m == pytest.approx(s.k * (c0 - s.clearance_ref_m), abs=1e-6)


def test_bad_scaling_input_is_refused() -> None:
    with pytest.raises(ValueError, match="k"):
        SceneScaling(k=0.0, clearance_m=50.0, clearance_ref_m=50.0)
    with pytest.raises(ValueError, match="turn_radius_m"):
        scale_factor(turn_radius_m=float("nan"), turn_radius_ref_m=400.0, clearance_m=50.0,
                     clearance_ref_m=50.0)
    with pytest.raises(ValueError, match="clearances"):
        scale_factor(turn_radius_m=300.0, turn_radius_ref_m=400.0, clearance_m=-1.0,
                     clearance_ref_m=50.0)


# --------------------------------------------------------------- the launch, end to end

STANDIN = REPO / "tests" / "sitl_standin.py"
BINARY = {"arduplane-sitl": "arduplane", "px4-sitl": "px4", "arducopter-sitl": "arducopter"}
REAL_ENV = {"arduplane-sitl": "SWARMLINK_ARDUPILOT_SITL", "px4-sitl": "SWARMLINK_PX4_SITL",
            "arducopter-sitl": "SWARMLINK_ARDUCOPTER_SITL"}


def _standin_dir(tmp_path: Path, kind: str) -> Path:
    """A build directory with the stand-in under the real binary's name (PX4 layout:
    ``bin/px4`` and ``etc/``), so ``--sitl-bin DIR`` resolution is exercised too."""
    d = tmp_path / "build"
    (d / "bin").mkdir(parents=True)
    (d / "etc").mkdir()
    exe = d / "bin" / BINARY[kind]
    exe.write_text(f"#!/bin/sh\nexec {sys.executable} {STANDIN} \"$@\"\n")
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    return d


def _fly_demo_until_flying(tmp_path: Path, kind: str, sitl_bin: str,
                           timeout_s: float) -> tuple[str, list[int]]:
    """``swarm-gcs demo --autopilot KIND`` with 3 vehicles until the ground station reports
    the swarm flying a plan, then SIGINT; returns the demo's output and the pids it named."""
    out = tmp_path / "demo"
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs", "demo", "--autopilot", kind, "--sitl-bin", sitl_bin,
         "--vehicles", "3", "--env", "simple", "--out", str(out)], cwd=REPO,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines: list[str] = []
    assert proc.stdout is not None
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")),
                              daemon=True)
    reader.start()
    end = time.monotonic() + timeout_s
    try:
        while time.monotonic() < end and proc.poll() is None:
            if any("flying: plan 1" in ln for ln in lines):
                break
            time.sleep(0.2)
        assert any("flying: plan 1" in ln for ln in lines), "\n".join(lines[-40:])
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
        reader.join(timeout=5)
        assert proc.returncode == 130, "\n".join(lines[-30:])
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    lines = [ln.rstrip("\n") for ln in lines]
    text = "\n".join(lines)
    named = [ln for ln in lines if "processes" in ln][0]
    pids = [int(w.strip(",")) for w in named.split("processes", 1)[1].split()
            if w.strip(",").isdigit()]
    return text, pids


def _check_run(out: Path, text: str, pids: list[int], kind: str) -> None:
    assert len(pids) == 7  # 3 SITLs, 3 agents, the ground station
    time.sleep(0.5)
    assert [p for p in pids if lch.group_members(p)] == [], "process groups left"
    # every agent took off from the ground to its --takeoff height
    for i in range(3):
        log = (out / f"agent{i}.log").read_text()
        assert "takeoff_done" in log, log[-2000:]
    # the ground station flew the scaled scene: the box is 2500 k
    k = scaling_for(parse_config(json.loads((out / "mission.json").read_text()))).k
    scene = json.loads((out / "record" / "scene.json").read_text())
    assert scene["bounds"]["max"][0] == pytest.approx(2500.0 * k)
    assert "scaled by k" in text


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["arduplane-sitl", "px4-sitl"])
def test_demo_launches_standin_sitl_takes_off_and_leaves_no_process(
        tmp_path: Path, kind: str) -> None:
    """Stand-ins on the real ports: ArduPlane instances K0..K0+2 (SERIAL0 5760 + 10 K read by
    the launcher, the agents on SERIAL1 5762 + 10 K, sysid 1..3), PX4 instances N0..N0+2
    (agents on UDP 14540 + N, sysid N + 1); distinct homes at the launch points."""
    text, pids = _fly_demo_until_flying(tmp_path, kind, str(_standin_dir(tmp_path, kind)),
                                        timeout_s=240.0)
    out = tmp_path / "demo"
    _check_run(out, text, pids, kind)
    given = [json.loads((out / f"sitl{i}" / "standin.json").read_text()) for i in range(3)]
    sysids = [g["sysid"] for g in given]
    assert len(set(sysids)) == 3 and sysids == list(range(sysids[0], sysids[0] + 3))
    cfg = json.loads((out / "mission.json").read_text())
    assert [v["sysid"] for v in cfg["vehicles"]] == sysids
    if kind == "arduplane-sitl":
        ks = [int(g["argv"][g["argv"].index("-I") + 1]) for g in given]
        assert sysids == [1, 2, 3]
        assert [g["url"] for g in given] == [f"tcpin:127.0.0.1:{5762 + 10 * k}" for k in ks]
    else:
        ns = [int(g["argv"][g["argv"].index("-i") + 1]) for g in given]
        assert sysids == [n + 1 for n in ns]
        assert [g["url"] for g in given] == [f"udpout:127.0.0.1:{14540 + n}" for n in ns]
    homes = {tuple(g["home"][:2]) for g in given}
    assert len(homes) == 3  # each vehicle takes off from its own launch point


@pytest.mark.slow
@pytest.mark.parametrize("kind", [
    pytest.param("arduplane-sitl", marks=pytest.mark.real_sitl),
    pytest.param("px4-sitl", marks=pytest.mark.real_sitl),
    pytest.param("arducopter-sitl", marks=pytest.mark.real_sitl),
])
def test_demo_with_real_sitl_takes_off_and_flies_plan_1(tmp_path: Path, kind: str) -> None:
    """The short real version: the user's binary (SWARMLINK_ARDUPILOT_SITL /
    SWARMLINK_PX4_SITL / SWARMLINK_ARDUCOPTER_SITL), 1 + 2 vehicles, until the swarm flies
    the first plan (ArduPlane arms ~23 s after boot, then climbs), then Ctrl-C."""
    binary = os.environ.get(REAL_ENV[kind])
    if not binary or not Path(binary).is_file():
        pytest.fail(f"real_sitl needs {REAL_ENV[kind]} to name the SITL binary (got "
                    f"{binary!r}); README 'Conformance suite and real SITL'")
    text, pids = _fly_demo_until_flying(tmp_path, kind, binary, timeout_s=600.0)
    _check_run(tmp_path / "demo", text, pids, kind)


def test_bad_sitl_arguments_exit_2_and_start_nothing(tmp_path: Path) -> None:
    def demo(*extra: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "gcs", "demo", "--out",
                               str(tmp_path / "d"), *extra], cwd=REPO, capture_output=True,
                              text=True, timeout=60)

    r = demo("--autopilot", "px4-sitl")
    assert r.returncode == 2 and "needs --sitl-bin" in r.stderr
    r = demo("--autopilot", "px4-sitl", "--sitl-bin", str(tmp_path / "nothing"))
    assert r.returncode == 2 and "no such file or directory" in r.stderr
    (tmp_path / "empty").mkdir()
    r = demo("--autopilot", "arduplane-sitl", "--sitl-bin", str(tmp_path / "empty"))
    assert r.returncode == 2 and "no arduplane-sitl binary there" in r.stderr
    r = demo("--autopilot", "arduplane-sitl", "--sitl-bin", str(STANDIN), "--speedup", "2")
    assert r.returncode == 2 and "real time" in r.stderr
    assert not (tmp_path / "d" / "mission.json").exists()


def test_instances_and_homes() -> None:
    from gcs.sitl import instance_ports, plan_vehicles, sitl_argv

    assert instance_ports("arduplane-sitl", 3) == [(5790, 1), (5792, 1), (5793, 1)]
    assert [p for p, _ in instance_ports("px4-sitl", 2)] == [14542, 14582, 18572]
    pts = np.array([[37.5, 37.5, 127.0], [100.0, 37.5, 127.0]])
    px4 = plan_vehicles("px4-sitl", 4, pts, 0.0, lch.HOME)
    assert [(v.instance, v.sysid) for v in px4] == [(4, 5), (5, 6)]
    assert px4[0].agent_url("px4-sitl") == "udpin:0.0.0.0:14544"
    ap = plan_vehicles("arduplane-sitl", 7, pts, 0.0, lch.HOME)
    assert [(v.instance, v.sysid) for v in ap] == [(7, 1), (8, 2)]
    assert ap[1].agent_url("arduplane-sitl") == "tcp:127.0.0.1:5842"
    assert ap[0].home[3] == pytest.approx(90.0)  # ENU course 0 = east = compass 90
    # 62.5 m east of the leader's launch point: the longitude differs, the latitude not
    assert ap[1].home[1] > ap[0].home[1] and ap[1].home[0] == pytest.approx(ap[0].home[0])
    argv, env = sitl_argv("arduplane-sitl", Path("/x/arduplane"), ap[1], defaults="")
    assert argv[argv.index("-I") + 1] == "8" and argv[argv.index("--sysid") + 1] == "2"
    argv, env = sitl_argv("px4-sitl", Path("/b/bin/px4"), px4[0])
    assert argv == ["/b/bin/px4", "-i", "4", "-d", "/b/etc"]
    assert env["PX4_SIM_MODEL"] == "sihsim_airplane"


def test_gcs_run_refuses_a_bad_scene_scale(tmp_path: Path) -> None:
    cfg = tmp_path / "mission.json"
    lch.write_mission(cfg, lch.mission_dict(n_followers=1, swarm="t"))
    for bad in ("0", "-1", "nan", "big"):
        r = subprocess.run([sys.executable, "-m", "gcs", "run", "--config", str(cfg),
                            "--scene-scale", bad, "--out", str(tmp_path / "rec")], cwd=REPO,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and "expected a number > 0 or auto" in r.stderr, r.stderr
    assert not (tmp_path / "rec").exists()
