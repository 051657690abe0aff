"""The loopback launcher (``gcs/launcher.py``): ports, mission generation, and teardown that
leaves no process behind — checked by pid — on a normal end, on a failure, on SIGINT of the
launcher, and for processes that ignore SIGINT or SIGTERM."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from agent.config import ConfigError, parse_config
from gcs import launcher as lch
from gcs.launcher import Deadlines, LaunchError, ProcessSet, group_members, pid_alive
from tests.sim_fixtures import reap_demo

REPO = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- ports


def test_free_port_block_is_bindable_and_differs_between_draws() -> None:
    base = lch.free_port_block(6)
    socks = []
    try:
        for i in range(6):  # every port of the block binds (TCP, loopback)
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            socks.append(s)
            s.bind(("127.0.0.1", base + i))
    finally:
        for s in socks:
            s.close()
    assert lch.PORT_RANGE[0] <= base < lch.PORT_RANGE[1] - 6
    draws = {lch.free_port_block(3) for _ in range(8)}
    assert len(draws) > 1  # random bases: parallel runs do not all pick the same block
    with pytest.raises(ValueError):
        lch.free_port_block(0)


def test_tcp_open_sees_a_listener() -> None:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    port = srv.getsockname()[1]
    try:
        assert lch.tcp_open(port)
    finally:
        srv.close()
    assert not lch.tcp_open(port)


# ---------------------------------------------------------------- mission generation


def test_paper_swarm_mission_is_fig7_diamond_and_validates() -> None:
    cfg = parse_config(lch.mission_dict(n_followers=4, swarm="t", law_mode="paper"))
    assert cfg.formation.shape == "diamond"
    assert cfg.topology_section.A == [[0, 0, 0, 1], [1, 0, 0, 1], [1, 0, 0, 1], [0, 1, 1, 0]]
    assert cfg.topology_section.K == [1, 0, 0, 0]
    assert [(v.id, v.sysid, v.role) for v in cfg.vehicles] == \
        [(0, 1, "leader")] + [(i, i + 1, "follower") for i in range(1, 5)]


@pytest.mark.parametrize("n", [5, 19, 49])
def test_larger_swarms_fly_a_wedge_with_the_leader_reaching_everyone(n: int) -> None:
    cfg = parse_config(lch.mission_dict(n_followers=n, swarm="big", output="velocity",
                                      airframe="copter"))
    assert cfg.formation.shape == "wedge" and len(cfg.slots) == n
    assert all(k == 1.0 for k in cfg.topology_section.K)  # every follower hears the leader
    a = np.array(cfg.topology_section.A)
    assert (a == a.T).all() and a.sum() == 2 * (n - 1)  # a chain of neighbours
    line = parse_config(lch.mission_dict(n_followers=n, swarm="big", shape="line"))
    assert line.formation.shape == "line"


def test_mission_generation_refuses_bad_input() -> None:
    with pytest.raises(ValueError):
        lch.mission_dict(n_followers=0, swarm="t")
    with pytest.raises(ConfigError) as exc:  # the square needs 4 followers
        lch.mission_dict(n_followers=5, swarm="t", shape="square")
    assert "formation" in exc.value.path or "shape" in str(exc.value)
    with pytest.raises(ConfigError):
        lch.mission_dict(n_followers=4, swarm="bad name")


def test_sim_init_puts_followers_on_their_slots_in_the_leaders_frame() -> None:
    cfg = parse_config(lch.mission_dict(n_followers=4, swarm="t", airframe="arduplane-sitl"))
    chi = math.radians(30.0)
    init = lch.sim_init(cfg, leader_enu_m=[10.0, 20.0, 100.0], chi_rad=chi, d_fr_m=40.0)
    vs = init["vehicles"]
    assert len(vs) == 5 and vs[0]["position_m"] == [10.0, 20.0, 100.0]
    fwd = np.array([math.cos(chi), math.sin(chi), 0.0])
    right = np.array([math.sin(chi), -math.cos(chi), 0.0])
    for v, slot in zip(vs[1:], cfg.slots, strict=True):
        rel = np.array(v["position_m"]) - [10.0, 20.0, 100.0]
        # O_r is (forward, right, down): the slot's components along those axes, x 40 m
        assert rel @ fwd == pytest.approx(40.0 * slot[0], abs=1e-9)
        assert rel @ right == pytest.approx(40.0 * slot[1], abs=1e-9)
        assert rel[2] == pytest.approx(-40.0 * slot[2], abs=1e-9)
        assert v["chi_rad"] == chi and v["speed_m_s"] == 24.0
        assert v["preset"] == "arduplane-sitl" and v["cruise_m_s"] == 24.0
        # the simulated airframe is the agent's model of it
        assert v["airframe"]["c3_per_s"] == 0.5
        assert v["airframe"]["chi_rate_max_rad_s"] == pytest.approx(math.radians(11.0))
    rng = np.random.default_rng(3)
    jit = lch.sim_init(cfg, leader_enu_m=[0.0, 0.0, 100.0], chi_rad=0.0, d_fr_m=40.0, rng=rng,
                     position_jitter_m=5.0, speed_jitter_m_s=1.0)
    base = lch.sim_init(cfg, leader_enu_m=[0.0, 0.0, 100.0], chi_rad=0.0, d_fr_m=40.0)
    for a, b in zip(jit["vehicles"][1:], base["vehicles"][1:], strict=True):
        d = np.array(a["position_m"]) - b["position_m"]
        assert 0 < np.abs(d).max() <= 5.0 and abs(a["speed_m_s"] - b["speed_m_s"]) <= 1.0
    assert jit["vehicles"][0] == base["vehicles"][0]  # the leader is never perturbed
    with pytest.raises(ValueError):
        lch.sim_init(cfg, leader_enu_m=[0.0, 0.0, 100.0], chi_rad=0.0, d_fr_m=40.0,
                   position_jitter_m=1.0)  # jitter without a seeded generator


def test_schedule_level_follows_the_leaders_progress() -> None:
    assert lch.schedule_level((50.0, 25.0, 50.0), (100.0, 300.0), 0.0) == 50.0
    assert lch.schedule_level((50.0, 25.0, 50.0), (100.0, 300.0), 100.0) == 25.0
    assert lch.schedule_level((50.0, 25.0, 50.0), (100.0, 300.0), 299.0) == 25.0
    assert lch.schedule_level((50.0, 25.0, 50.0), (100.0, 300.0), 301.0) == 50.0
    assert lch.schedule_level((60.0,), (), 1e6) == 60.0


# --------------------------------------------------------------------------- teardown


def _py(code: str) -> list[str]:
    return [sys.executable, "-c", textwrap.dedent(code)]


IGNORES_SIGINT = """
    import signal, time
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print("ready", flush=True)
    time.sleep(600)
"""
IGNORES_BOTH = """
    import signal, time
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    print("ready", flush=True)
    time.sleep(600)
"""
FORKS_A_CHILD = """
    import subprocess, sys, time
    child = subprocess.Popen([sys.executable, "-c",
        "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); time.sleep(600)"])
    print("ready", child.pid, flush=True)
    time.sleep(600)
"""


def test_teardown_escalates_sigint_sigterm_sigkill_and_leaves_no_process(
        tmp_path: Path) -> None:
    fast = Deadlines(sigint_s=0.5, sigterm_s=0.5, sigkill_s=2.0)
    with ProcessSet(tmp_path, deadlines=fast) as ps:
        polite = ps.start("polite", [sys.executable, "-c", "import time; time.sleep(600)"])
        stubborn = ps.start("stubborn", _py(IGNORES_SIGINT))
        deaf = ps.start("deaf", _py(IGNORES_BOTH))
        parent = ps.start("parent", _py(FORKS_A_CHILD))
        for p in (polite, stubborn, deaf, parent):
            lch.wait_until(lambda p=p: p.name == "polite" or lch.log_has(p, "ready"), 10.0,
                         what=p.name, watch=[p])
        child = int(parent.log_path.read_text().split()[1])
        pids = ps.pids()
        assert {polite.pid, stubborn.pid, deaf.pid, parent.pid, child} <= set(pids)
    assert lch.missing_after_teardown(pids) == []
    assert all(group_members(p.pid) == [] for p in ps.procs)
    assert polite.stopped_by == "SIGINT" and polite.exit_code == -signal.SIGINT
    assert stubborn.stopped_by == "SIGTERM" and stubborn.exit_code == -signal.SIGTERM
    assert deaf.stopped_by == "SIGKILL" and deaf.exit_code == -signal.SIGKILL
    assert not pid_alive(child)  # the grandchild went with its process group
    assert ps.closed
    with pytest.raises(LaunchError):
        ps.start("late", [sys.executable, "-c", "pass"])


SLOW_ON_SIGINT = """
    import signal, sys, time
    def bye(*_):
        time.sleep(1.5)  # an agent that cannot confirm its loiter: its safe-mode timeout
        sys.exit(0)
    signal.signal(signal.SIGINT, bye)
    print("ready", flush=True)
    time.sleep(600)
"""


def test_a_group_is_stopped_together_and_the_rest_one_by_one_newest_first(
        tmp_path: Path) -> None:
    """Four processes of group "agents" that each need 1.5 s after SIGINT are stopped at
    once (about 1.5 s, not 6: stopped one after the other, N agents whose simulator died
    cost N safe-mode timeouts); the ungrouped one started before them is stopped after
    them (it sees none of them alive when it gets its SIGINT)."""
    with ProcessSet(tmp_path) as ps:
        first = ps.start("sim", _py(SLOW_ON_SIGINT))
        agents = [ps.start(f"agent{i}", _py(SLOW_ON_SIGINT), group="agents") for i in range(4)]
        for p in (first, *agents):
            lch.wait_until(lambda p=p: lch.log_has(p, "ready"), 10.0, what=p.name, watch=[p])
        t0 = time.monotonic()
        ps.stop_together(agents)
        together = time.monotonic() - t0
        assert all(not p.running() and p.exit_code == 0 for p in agents)
        assert first.running()
    assert 1.4 <= together < 4.0, together  # one timeout, not four (6 s)
    assert first.exit_code == 0 and first.stopped_by == "SIGINT"


def test_close_stops_a_group_together(tmp_path: Path) -> None:
    """``close`` batches consecutive processes of one group: 4 x 1.5 s agents and an
    ungrouped process that needs 1.5 s too end in about 3 s (two steps), not 7.5 s."""
    ps = ProcessSet(tmp_path)
    with ps:
        ps.start("sim", _py(SLOW_ON_SIGINT))
        for i in range(4):
            ps.start(f"agent{i}", _py(SLOW_ON_SIGINT), group="agents")
        for p in ps.procs:
            lch.wait_until(lambda p=p: lch.log_has(p, "ready"), 10.0, what=p.name, watch=[p])
        t0 = time.monotonic()
    took = time.monotonic() - t0
    assert all(p.exit_code == 0 for p in ps.procs), [p.exit_code for p in ps.procs]
    assert 2.9 <= took < 6.0, took


def test_an_exception_inside_the_set_still_tears_everything_down(tmp_path: Path) -> None:
    pids: list[int] = []
    with pytest.raises(RuntimeError, match="on purpose"), ProcessSet(tmp_path) as ps:
        ps.start("a", [sys.executable, "-c", "import time; time.sleep(600)"])
        ps.start("b", [sys.executable, "-c", "import time; time.sleep(600)"])
        pids = ps.pids()
        assert len(pids) == 2
        raise RuntimeError("on purpose")
    assert lch.missing_after_teardown(pids) == []


def test_wait_until_names_a_process_that_died_and_quotes_its_log(tmp_path: Path) -> None:
    with ProcessSet(tmp_path) as ps:
        p = ps.start("dies", _py("""
            import sys
            print("something went wrong here", flush=True)
            sys.exit(3)
        """))
        with pytest.raises(LaunchError, match="dies exited with code 3") as exc:
            lch.wait_until(lambda: False, 10.0, what="never", watch=[p])
        assert "something went wrong here" in str(exc.value)
        with pytest.raises(LaunchError, match="timed out after 0.2 s waiting for x"):
            lch.wait_until(lambda: False, 0.2, what="x")


# ------------------------------------------------------ a real swarm, torn down by pid


def _swarm_script(tmp_path: Path, *, fail: bool) -> Path:
    """A launcher process: simulator + 1 + 1 agents (ArduPlane personality), then either a
    failure on purpose (an exception) or waiting to be interrupted; prints the pids."""
    script = tmp_path / "launch.py"
    script.write_text(textwrap.dedent(f"""
        import json, sys, time
        from pathlib import Path
        sys.path.insert(0, {str(REPO)!r})
        from gcs import launcher as lch
        out = Path({str(tmp_path / "run")!r})
        out.mkdir(parents=True, exist_ok=True)
        cfg = lch.write_mission(out / "mission.json", lch.mission_dict(
            n_followers=1, swarm="td{os.getpid()}", output="ardupilot-plane",
            airframe="arduplane-sitl", formation={{"shape": "wedge"}},
            topology={{"A": [[0]], "K": [1]}}))
        init = lch.sim_init(cfg, leader_enu_m=[0, 0, 100], chi_rad=0.0, d_fr_m=50.0)
        spec = lch.SwarmSpec(config=cfg, config_path=out / "mission.json", init=init,
                           personality="ardupilot-plane")
        with lch.launch_swarm(spec, out) as sw:
            print("PIDS", json.dumps(sw.procs.pids()), flush=True)
            if {fail!r}:
                raise RuntimeError("failing on purpose")
            time.sleep(600)
    """))
    return script


@pytest.mark.slow
@pytest.mark.parametrize("how", ["sigint", "failure"])
def test_a_swarm_launch_interrupted_or_failing_leaves_no_process(tmp_path: Path,
                                                                how: str) -> None:
    script = _swarm_script(tmp_path, fail=how == "failure")
    proc = subprocess.Popen([sys.executable, str(script)], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    pids: list[int] = []
    try:
        assert proc.stdout is not None
        end = time.monotonic() + 60.0
        while time.monotonic() < end:
            line = proc.stdout.readline()
            if line.startswith("PIDS"):
                pids = json.loads(line.split(" ", 1)[1])
                break
            if not line and proc.poll() is not None:
                break
        assert len(pids) >= 3, (proc.stderr.read() if proc.poll() is not None else "")
        assert all(pid_alive(p) for p in pids)
        if how == "sigint":
            time.sleep(1.0)
            proc.send_signal(signal.SIGINT)  # Ctrl-C of the launcher
        rc = proc.wait(timeout=40)
        err = proc.stderr.read() if proc.stderr else ""
        if how == "sigint":
            assert rc != 0 and "KeyboardInterrupt" in err
        else:
            assert rc == 1 and "failing on purpose" in err
        assert lch.missing_after_teardown(pids) == [], err[-2000:]
        # the agents stopped cleanly (SIGINT: exit 0, the plane left in LOITER)
        logs = (tmp_path / "run")
        for i in (0, 1):
            text = (logs / f"agent{i}.log").read_text()
            assert "left in" in text or "stopped" in text, text[-1500:]
    finally:
        reap_demo(proc, pids)


# ----------------------------------------------------------------------------- router


def test_swarm_gcs_router_forwards_between_clients_and_stops_on_sigint(
        tmp_path: Path) -> None:
    from agent import wire
    from agent.bus import BusConfig, SwarmBus

    port = lch.free_port_block(1)
    ep = f"tcp/127.0.0.1:{port}"
    with ProcessSet(tmp_path) as ps:
        router = ps.start("router", lch.python_cmd("gcs", "router", "--listen", ep))
        lch.wait_until(lambda: lch.log_has(router, "swarm-gcs router: listening on " + ep),
                       20.0, what="the router's ready line", watch=[router])
        assert lch.tcp_open(port)
        client = BusConfig(mode="client", listen=(), connect=(ep,))
        with SwarmBus.open(client, "rt") as a, SwarmBus.open(client, "rt") as b:
            b.listen_all_vehicles()
            b.watch_presence()
            a.announce(7)
            assert b.wait_presence(lambda names: "7" in names, timeout=5.0)
            st = wire.build(wire.VehicleState, vehicle_id=7, time_s=time.time(), seq=0,
                            position_enu_m=[1.0, 2.0, 3.0], velocity_enu_m_s=[0.0, 0.0, 0.0],
                            acceleration_enu_m_s2=[0.0, 0.0, 0.0], v_g_m_s=0.0,
                            gamma_rad=0.0, chi_rad=0.0, mode="GUIDED", armed=True,
                            health="ok", link_quality=1.0)
            got = None
            end = time.monotonic() + 5.0
            while got is None and time.monotonic() < end:
                a.publish_state(st)  # a client's sample reaches the other through the router
                got = b.inbox.wait(b.keys.state(7), timeout=0.2)
            assert got is not None and got.position_enu_m == (1.0, 2.0, 3.0)
        assert ps.stop(router) == 0 and router.stopped_by == "SIGINT"
        assert "swarm-gcs router: stopped" in router.log_path.read_text()
    bad = subprocess.run(lch.python_cmd("gcs", "router", "--listen", "nonsense"), cwd=REPO,
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "not a Zenoh endpoint" in bad.stderr


# ------------------------------------------------------------------------------- demo


def test_demo_refuses_bad_arguments_with_exit_2(tmp_path: Path) -> None:
    for args, msg in ((["--vehicles", "1"], "at least one follower"),
                      (["--mode", "nonsense"], "invalid choice"),
                      (["--personality", "nonsense"], "invalid choice")):
        r = subprocess.run(lch.python_cmd("gcs", "demo", "--out", str(tmp_path / "d"), *args),
                           cwd=REPO, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and msg in r.stderr, (args, r.stderr[-500:])
    assert not (tmp_path / "d" / "sim.log").exists()  # nothing was started


def _demo(tmp_path: Path) -> tuple[subprocess.Popen[str], dict[str, int], list[str]]:
    """Start ``swarm-gcs demo`` on the simple scene; return it with the pids it printed by
    process name (ground station, simulator, agents) once they all run."""
    proc = subprocess.Popen(lch.python_cmd("gcs", "demo", "--env", "simple", "--seed", "0",
                                           "--out", str(tmp_path / "demo"), "--timeout", "60"),
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    assert proc.stdout is not None
    lines: list[str] = []
    pids: dict[str, int] = {}
    end = time.monotonic() + 90.0
    while time.monotonic() < end and not pids:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith("swarm-gcs demo: processes "):
            pids = {part.split()[0]: int(part.split()[1]) for part in
                    line.removeprefix("swarm-gcs demo: processes ").split(", ")}
    assert set(pids) == {"gcs", "sim", *(f"agent{i}" for i in range(5))}, \
        "".join(lines) + (proc.stderr.read() if proc.poll() else "")
    return proc, pids, lines


@pytest.mark.slow
def test_demo_interrupted_by_sigint_leaves_no_process(tmp_path: Path) -> None:
    proc, named, _lines = _demo(tmp_path)
    pids = list(named.values())
    try:
        time.sleep(3.0)  # mid-flight: the ground station is planning / publishing
        assert all(pid_alive(p) for p in pids)
        proc.send_signal(signal.SIGINT)  # Ctrl-C of the demo
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 130, err[-2000:]
        assert "interrupted" in err
        assert lch.missing_after_teardown(pids) == [], out[-2000:]
        logs = tmp_path / "demo"
        for i in range(5):  # every agent stopped by SIGINT and left its vehicle loitering
            assert "left in" in (logs / f"agent{i}.log").read_text()
    finally:
        reap_demo(proc, pids)


@pytest.mark.slow
def test_demo_whose_simulator_dies_fails_and_leaves_no_process(tmp_path: Path) -> None:
    proc, named, _lines = _demo(tmp_path)
    pids = list(named.values())
    try:
        time.sleep(2.0)
        os.kill(named["sim"], signal.SIGKILL)  # the simulator dies
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 1, (out[-1500:], err[-1500:])
        assert "sim exited with code -9 mid-mission" in err
        assert lch.missing_after_teardown(pids) == [], out[-2000:]
    finally:
        reap_demo(proc, pids)


# ------------------------------------------------------------------- bench mission


def test_bench_mission_summary_per_environment() -> None:
    from gcs.bench_mission import summarize

    rows = [
        {"env": "simple", "seed": 0, "success": True, "reached_target": True,
         "min_separation_m": 20.0, "min_obstacle_clearance_m": {"leader": 60.0,
                                                                "followers": 30.0},
         "spacing_error_rms_m": 1.0, "flight_time_s": 40.0, "plans": 1,
         "fallbacks": 0, "wall_s_per_sim_s": 1.5},
        {"env": "simple", "seed": 1, "success": False, "reached_target": True,
         "min_separation_m": 5.0, "min_obstacle_clearance_m": 55.0,
         "spacing_error_rms_m": 3.0, "flight_time_s": 50.0, "plans": 3,
         "fallbacks": 2, "wall_s_per_sim_s": 1.3},
        {"env": "complex", "seed": 0, "success": False, "failures": ["no record written"]},
    ]
    s = summarize(rows)
    assert list(s) == ["simple", "complex"]
    assert s["simple"]["runs"] == 2 and s["simple"]["success_rate"] == 0.5
    assert s["simple"]["reached_rate"] == 1.0 and s["simple"]["min_separation_m"] == 5.0
    assert s["simple"]["min_obstacle_clearance_m"] == 30.0
    assert s["simple"]["spacing_error_rms_m_median"] == 2.0
    assert s["simple"]["plans_median"] == 2.0 and s["simple"]["fallbacks_total"] == 2
    assert s["simple"]["wall_s_per_sim_s_median"] == pytest.approx(1.4)
    assert s["complex"] == {"runs": 1, "success_rate": 0.0, "reached_rate": 0.0,
                            "min_separation_m": None, "min_obstacle_clearance_m": None,
                            "spacing_error_rms_m_median": None, "flight_time_s_median": None,
                            "plans_median": None, "fallbacks_total": 0,
                            "wall_s_per_sim_s_median": None}


def test_bench_mission_table_has_a_row_per_environment_and_scale_run() -> None:
    from gcs.bench_mission import summarize, table

    rows = [{"env": "complex", "seed": 0, "success": True, "reached_target": True,
             "min_separation_m": 21.5, "min_obstacle_clearance_m": {"leader": 90.0,
                                                                    "followers": 65.6},
             "spacing_error_rms_m": 4.4, "flight_time_s": 43.3, "plans": 2,
             "fallbacks": 1, "wall_s_per_sim_s": 1.19}]
    scale = [{"followers": 19, "setpoint_rate_hz": {"min": 18.0, "mean": 34.8},
              "converge_time_s": None, "steady_rms_spacing_error_m": 0.2,
              "min_separation_m": 30.0, "events": {"loop_stalled": 2}, "bounds_ok": False}]
    text = table({"missions": summarize(rows), "scale": scale, "mode": "distributed",
                  "personality": "ardupilot-plane", "block_every_s": 20.0})
    lines = text.splitlines()
    assert lines[0] == "missions (distributed, ardupilot-plane, a forced block every 20 s):"
    assert "| complex | 1 | 100% | 100% | 21.5 | 65.6 | 4.40 | 43.3 | 2 | 1 | 1.19 |" in lines
    assert "| 1 + 19 | 18.0 / 34.8 | – | 0.200 | 30.0 | loop_stalled 2 | broken |" in lines
    assert table({"missions": {}, "scale": []}) == ""


def test_bench_mission_arguments() -> None:
    from gcs.cli import build_parser

    args = build_parser().parse_args(["bench", "mission", "--envs", "simple", "--seeds", "2",
                                      "--scale", "19", "49"])
    assert args.envs == ["simple"] and args.seeds == 2 and args.scale == [19, 49]
    with pytest.raises(SystemExit):
        build_parser().parse_args(["bench", "mission", "--scale", "0"])


def test_bench_mission_runs_the_demo_with_every_demo_option(tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    """Each mission of the bench is ``swarm-gcs demo`` with the bench's env / seed / mode /
    personality / timeout and the demo's own defaults for the rest (a hand-built namespace
    once lacked ``block_every``: the bench crashed on its first run); the default
    personality is the demo's (ardupilot-plane: px4 cannot plan with its allowance)."""
    import argparse

    import gcs.demo
    from gcs.bench_mission import mission_run
    from gcs.cli import build_parser

    demo_defaults = vars(build_parser().parse_args(["demo"]))
    seen: list[argparse.Namespace] = []
    monkeypatch.setattr(gcs.demo, "run_demo", lambda a: seen.append(a) or 3)
    row = mission_run(tmp_path / "r", env="general", seed=4, mode="paper",
                      personality="ardupilot-plane", timeout_s=77.0)
    assert row["exit_code"] == 3 and row["success"] is False  # no record written
    mission_run(tmp_path / "b", env="general", seed=4, mode="paper",
                personality="ardupilot-plane", timeout_s=77.0, block_every_s=20.0)
    assert seen[1].block_every == 20.0 and seen[0].block_every is None
    got = vars(seen[0])
    assert set(demo_defaults) - {"func", "command"} <= set(got)
    assert (got["env"], got["seed"], got["mode"], got["timeout"]) == ("general", 4, "paper", 77.0)
    assert got["out"] == str(tmp_path / "r") and got["quiet"] is True
    same = {k: v for k, v in demo_defaults.items()
            if k not in ("env", "seed", "mode", "timeout", "out", "personality", "func",
                         "command")}
    assert all(got[k] == v for k, v in same.items()), (got, same)
    bench = build_parser().parse_args(["bench", "mission"])
    assert bench.personality == demo_defaults["personality"] == "ardupilot-plane"
    assert bench.block_every is None
    assert build_parser().parse_args(["bench", "mission", "--block-every", "20"]
                                     ).block_every == 20.0
