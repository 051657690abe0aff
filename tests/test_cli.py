"""The command lines, run as real subprocesses."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.formation_run import CSV_COLUMNS


def run(*args: str, timeout: float = 240.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout, check=False
    )


def test_formation_writes_json_csv_and_plots(tmp_path: Path) -> None:
    out = tmp_path / "flight"
    res = run("gcs", "formation", "--out", str(out), "--mode", "paper", "--seed", "0")
    assert res.returncode == 0, res.stderr
    assert "flying paper mode" in res.stderr  # progress
    report = json.loads((out / "formation.json").read_text())
    assert report["schema"] == "swarmlink.formation/1"
    m = report["modes"]["paper"]
    for key in (
        "converge_time_s",
        "steady_rms_spacing_error_m",
        "max_spacing_error_after_converge_m",
        "min_separation_m",
        "saturation_counts",
    ):
        assert key in m
    assert m["converge_time_s"] < 10.0
    assert set(m["saturation_counts"]) == {"speed", "gamma", "course"}
    for name in report["files"]["plots"]:
        png = out / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert {
        "fig19_positions_paper.png",
        "fig20_commands_paper.png",
        "fig21_spacing_paper.png",
    } <= set(report["files"]["plots"])
    with (out / "trajectory.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == CSV_COLUMNS
    assert len(rows) - 1 == 5 * m["steps"]
    assert {r[2] for r in rows[1:]} == {"0", "1", "2", "3", "4"}
    assert str(out / "formation.json") in res.stdout


def test_formation_rejects_a_bad_mode_or_seed(tmp_path: Path) -> None:
    res = run("gcs", "formation", "--out", str(tmp_path), "--mode", "nonsense")
    assert res.returncode == 2
    assert "invalid choice" in res.stderr
    assert not (tmp_path / "formation.json").exists()
    res = run("gcs", "formation", "--out", str(tmp_path / "x"), "--seed", "-1")
    assert res.returncode == 2 and "must be >= 0" in res.stderr
    assert not (tmp_path / "x").exists()


def test_mission_formation_rejects_a_bad_env_seed_or_option(tmp_path: Path) -> None:
    for bad, says in (
        (["--env", "moon"], "invalid choice"),
        (["--env", "simple", "--seed", "-3"], "must be >= 0"),
        (["--env", "simple", "--seed", "x"], "invalid"),
        (["--env", "simple", "--algorithm", "astar"], "invalid choice"),
        (["--dynamic"], "need --env"),  # the scripted flight has no scene to change
        (["--env", "simple", "--block-every", "8"], "needs --dynamic"),
        (["--env", "simple", "--dynamic", "--block-every", "0"], "must be finite and > 0"),
        (["--env", "simple", "--dynamic", "--block-every", "x"], "invalid number"),
    ):
        out = tmp_path / "x"
        res = run("gcs", "formation", "--out", str(out), *bad)
        assert res.returncode == 2, (bad, res.stderr)
        assert says in res.stderr, (bad, res.stderr)
        assert not out.exists()


def test_mission_formation_writes_the_record(tmp_path: Path) -> None:
    out = tmp_path / "mission"
    res = run("gcs", "formation", "--env", "simple", "--seed", "0", "--mode", "paper",
              "--out", str(out))
    assert res.returncode in (0, 1), res.stderr  # 1: flown, but a bound was broken
    report = json.loads((out / "report.json").read_text())
    assert res.returncode == (0 if report["success"] else 1)
    for key in ("success", "env", "seed", "mode", "flight_time_s", "replans",
                "min_obstacle_clearance_m", "min_separation_m", "spacing_error_rms_m",
                "spacing_error_max_m"):
        assert key in report
    assert (report["env"], report["seed"], report["mode"]) == ("simple", 0, "paper")
    assert report["replans"][0]["reason"] == "initial"
    assert set(report["min_obstacle_clearance_m"]) == {"leader", "followers"}
    scene = json.loads((out / "scene.json").read_text())
    assert len(scene["spheres"]) == 10 and len(scene["cones"]) == 8
    # A mission scene keeps its departure clear: no sphere within r_safe + margin + d_max
    # (166 m) of the first 622 m straight ahead of the table-1 start (50, 50, 150), +x.
    for sph in scene["spheres"]:
        c = sph["center"]
        dx = min(max(c[0] - 50.0, 0.0), 622.0)
        gap = ((c[0] - 50.0 - dx) ** 2 + (c[1] - 50.0) ** 2 + (c[2] - 150.0) ** 2) ** 0.5
        assert gap - sph["radius"] >= 166.0 - 1e-6, sph
    # plans.jsonl: the wire's Plan message per line, with the time it became active.
    first = json.loads((out / "plans.jsonl").read_text().splitlines()[0])
    assert first["plan"]["schema"] == "swarmlink.plan/2" and first["active_t"] == 0.0
    assert first["plan"]["plan_id"] == report["replans"][0]["plan_id"]
    for name in [f for f in report["files"] if f.endswith(".png")]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert {"fig14_flight_3d.png", "fig15_flight_xy.png", "fig21_spacing_paper.png"} <= set(
        report["files"]
    )
    with (out / "trajectory.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:3] == ["t", "vehicle", "x"]
    assert {r[1] for r in rows[1:]} == {"0", "1", "2", "3", "4"}
    leader = [r for r in rows[1:] if r[1] == "0"]
    assert float(leader[-1][0]) == pytest.approx(report["flight_time_s"], abs=0.02)
    assert str(out / "report.json") in res.stdout


def test_bench_flight_prints_a_table_and_json(tmp_path: Path) -> None:
    out = tmp_path / "flight.json"
    res = run("gcs", "bench", "flight", "--envs", "simple", "--seeds", "1", "--modes",
              "paper", "--json", str(out))
    assert res.returncode == 0, res.stderr
    assert "| simple | paper |" in res.stdout and "simple seed 0 paper" in res.stderr
    doc = json.loads(out.read_text())
    cell = doc["table"]["simple"]["paper"]
    flight = doc["flights"][0]
    assert cell["flights"] == 1 and cell["success"] == int(flight["success"])
    assert cell["min_leader_clearance_m"] == flight["min_obstacle_clearance_m"]["leader"]
    assert cell["min_separation_m"] == flight["min_separation_m"]
    res = run("gcs", "bench", "flight", "--envs", "moon")
    assert res.returncode == 2
    res = run("gcs", "bench", "flight", "--seeds", "0")
    assert res.returncode == 2 and "must be >= 1" in res.stderr


def test_bench_rejects_empty_sizes() -> None:
    res = run("agent", "bench", "--sizes", "0")
    assert res.returncode == 2 and "must be >= 1" in res.stderr


def test_agent_topology_accepts_the_paper_and_names_unreachable(tmp_path: Path) -> None:
    good = tmp_path / "good.json"
    good.write_text(
        json.dumps(
            {"A": [[0, 0, 0, 1], [1, 0, 0, 1], [1, 0, 0, 1], [0, 1, 1, 0]], "K": [1, 0, 0, 0]}
        )
    )
    res = run("agent", "topology", str(good))
    assert res.returncode == 0, res.stderr
    assert "UAV1 hears UAV0, UAV4" in res.stdout
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"A": [[0, 0, 0], [0, 0, 1], [0, 1, 0]], "K": [1, 0, 0]}))
    res = run("agent", "topology", str(bad))
    assert res.returncode == 2
    assert "UAV2, UAV3" in res.stderr
    junk = tmp_path / "junk.json"
    junk.write_text("{not json")
    res = run("agent", "topology", str(junk))
    assert res.returncode == 2 and "cannot read" in res.stderr


@pytest.mark.parametrize("prog", [("agent", "bench"), ("gcs", "bench", "control")])
def test_benchmarks_print_a_table_and_json(prog: tuple[str, ...], tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    res = run(*prog, "--sizes", "5", "50", "--repeats", "5", "--json", str(out))
    assert res.returncode == 0, res.stderr
    assert "median us/step" in res.stdout
    rows = json.loads(out.read_text())["control"]
    assert {r["followers"] for r in rows} == {5, 50}
    assert all(r["median_us_per_step"] > 0 for r in rows)
    if "gcs" in prog:
        assert any(r["what"] == "dynamics RK4 step" for r in rows)


def test_long_running_formation_stops_cleanly_on_sigint(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs", "formation", "--out", str(tmp_path), "--mode", "paper"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        assert proc.stderr is not None
        assert "flying paper mode" in proc.stderr.readline()  # it is at work
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130
    assert "interrupted" in err and "Traceback" not in err
