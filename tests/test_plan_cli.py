"""The planner's CLI adapters: `swarm-gcs plan` and `swarm-gcs bench plan`."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agent import wire
from gcs.plan_cli import PAPER_TABLE2, SCHEMA, register_bench_plan, register_plan

ROOT = Path(__file__).resolve().parents[1]

TOP_KEYS = {"schema", "plan_id", "time_s", "status", "algorithm", "path_m", "safety_radii_m",
            "cost", "length_m", "mean_turn_deg", "planning_time_s", "samples", "reason",
            "report"}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="swarm-gcs")
    sub = p.add_subparsers(dest="cmd", required=True)
    register_plan(sub)
    bench = sub.add_parser("bench")
    register_bench_plan(bench.add_subparsers(dest="bench_cmd", required=True))
    return p


def _run(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    rc: int = args.func(args)
    return rc


def _check_doc(doc: dict, env: str, seed: int, alg: str) -> None:
    assert set(doc) == TOP_KEYS
    assert doc["schema"] == SCHEMA == "swarmlink.plan/2"
    assert doc["algorithm"] == alg and doc["status"] == "ok"
    # The file is the bus's plan message: the wire decoder takes it as it is.
    msg = wire.decode(json.dumps(doc).encode(), fmt="json")
    assert isinstance(msg, wire.Plan) and msg.plan_id == 0
    rep = doc["report"]
    sc = rep["scene"]
    assert set(sc) == {"env", "seed", "bounds", "spheres", "cones", "start_m", "goal_m",
                       "goal_radius_m"}
    assert sc["env"] == env and sc["seed"] == seed
    assert set(sc["bounds"]) == {"min_m", "max_m"}
    assert all(set(s) == {"center_enu_m", "radius_m"} for s in sc["spheres"])
    assert all(set(c) == {"base_center_en_m", "base_radius_m", "height_m"} for c in sc["cones"])
    for key in ("r_safe", "theta_max_deg", "d0", "weights", "k", "p0", "v_m", "m", "r", "L0"):
        assert key in rep["params"]
    path = np.array(doc["path_m"])
    np.testing.assert_allclose(path[0], sc["start_m"])
    np.testing.assert_allclose(path[-1], sc["goal_m"])
    assert len(doc["safety_radii_m"]) == len(path) - 1
    assert len(rep["iterations"]) == rep["params"]["k"]
    assert all(set(i) == {"samples", "time_s", "cost", "length_m"} for i in rep["iterations"])
    assert doc["samples"] == sum(i["samples"] for i in rep["iterations"])
    assert doc["length_m"] == pytest.approx(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


@pytest.mark.parametrize("alg", ["improved", "informed", "target-bias"])
def test_plan_writes_the_schema(tmp_path: Path, alg: str) -> None:
    out = tmp_path / "plan.json"
    rc = _run(["plan", "--env", "simple", "--seed", "2", "--algorithm", alg, "--json", str(out)])
    assert rc == 0
    _check_doc(json.loads(out.read_text()), "simple", 2, alg)


def test_plan_json_to_stdout_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "plan.png"
    rc = _run(["plan", "--env", "complex", "--seed", "1", "--algorithm", "improved",
               "--json", "-", "--plot", str(png)])
    assert rc == 0
    cap = capsys.readouterr()
    _check_doc(json.loads(cap.out), "complex", 1, "improved")
    assert "status=ok" in cap.err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_rejects_bad_flags() -> None:
    with pytest.raises(SystemExit):
        _parser().parse_args(["plan", "--env", "urban", "--seed", "1", "--algorithm",
                              "improved"])
    with pytest.raises(SystemExit):
        _parser().parse_args(["plan", "--env", "simple", "--seed", "1", "--algorithm", "a*"])


def _row(out: str, env: str, alg: str) -> list[str]:
    line = next(ln for ln in out.splitlines() if ln.startswith(f"| {env} | {alg} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def test_bench_plan_prints_table_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The table's cells are the runs' statistics (recomputed from the JSON runs) beside
    the paper's table 2, and every run is a real plan (valid cost, length >= L_se)."""
    out = tmp_path / "bench.json"
    rc = _run(["bench", "plan", "--trials", "2", "--envs", "simple", "--algorithms",
               "improved", "target-bias", "--json", str(out), "--plots", str(tmp_path)])
    assert rc == 0
    cap = capsys.readouterr()
    assert "[4/4]" in cap.err  # per-trial progress
    assert "JIT warm-up" in cap.out  # first-call cost on its own line
    doc = json.loads(out.read_text())
    assert doc["jit_warmup_s"] >= 0.0
    l_se = float(np.linalg.norm(np.array([2400, 2400, 250.0]) - [50, 50, 150]))
    for alg, paper in (("improved", PAPER_TABLE2["simple"]["improved"]),
                       ("target-bias", PAPER_TABLE2["simple"]["target-bias"])):
        runs = [r for r in doc["runs"] if r["algorithm"] == alg]
        assert [r["seed"] for r in runs] == [0, 1] and all(r["status"] == "ok" for r in runs)
        assert all(r["length_m"] >= l_se - 1e-6 and r["cost"] >= 1 / 3 for r in runs)
        cell = doc["cells"]["simple"][alg]
        assert cell["success_rate"] == 1.0 and cell["trials"] == 2
        assert cell["mean_samples"] == pytest.approx(np.mean([r["samples"] for r in runs]))
        assert cell["mean_time_s"] == pytest.approx(np.mean([r["time_s"] for r in runs]))
        assert cell["max_time_s"] == pytest.approx(max(r["time_s"] for r in runs))
        assert cell["initial_cost"] == pytest.approx(np.mean([r["cost"] for r in runs]))
        assert cell["initial_length_m"] == pytest.approx(np.mean([r["length_m"] for r in runs]))
        assert 0.0 < cell["mean_time_s"] <= cell["max_time_s"] < 2.0  # within the budget
        assert cell["min_vertex_z_m"] >= 50.0 and cell["min_clearance_m"] >= 50.0
        row = _row(cap.out, "simple", alg)
        assert row[2] == f"{cell['mean_samples']:.1f} / {paper[0]:.2f}"
        assert row[3] == f"{cell['mean_time_s'] * 1e3:.1f} / {paper[1] * 1e3:.1f}"
        assert row[6] == f"{cell['initial_cost']:.4f} / {paper[4]:.4f}"
        assert row[7] == f"{cell['initial_length_m']:.1f} / {paper[5]:.2f}"
        assert row[8] == "100 %"
    assert (tmp_path / "plan_simple_improved.png").stat().st_size > 10_000
    assert (tmp_path / "plan_simple_target-bias.png").stat().st_size > 10_000


def test_bench_plan_takes_the_vehicle_params(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """--turn-radius / --track-margin / --heading reach the planner: the JSON's params carry
    them and every run's path keeps r_safe + margin (ground included)."""
    out = tmp_path / "bench.json"
    rc = _run(["bench", "plan", "--trials", "2", "--envs", "general", "--algorithms",
               "improved", "--turn-radius", "400", "--track-margin", "20", "--heading", "45",
               "--max-climb", "10", "--json", str(out)])
    doc = json.loads(out.read_text())
    assert doc["params"]["turn_radius_m"] == 400.0 and doc["params"]["track_margin_m"] == 20.0
    assert doc["params"]["max_climb_deg"] == 10.0
    assert doc["heading_deg"] == 45.0
    cell = doc["cells"]["general"]["improved"]
    assert rc == (0 if cell["success_rate"] == 1.0 else 1)
    if cell["success_rate"] > 0:
        assert cell["min_clearance_m"] >= 70.0 and cell["min_vertex_z_m"] >= 70.0
    assert _run(["bench", "plan", "--trials", "1", "--turn-radius", "-5"]) == 2


def test_bench_plan_uturns(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "uturn.json"
    assert _run(["bench", "plan", "--uturns", "--trials", "2", "--json", str(out)]) == 0
    cap = capsys.readouterr()
    doc = json.loads(out.read_text())
    assert [(r["env"], r["seed"]) for r in doc["rows"]] == [("simple", 0), ("general", 1),
                                                            ("complex", 2)]
    for r in doc["rows"]:
        assert len(r["found"]) == 4 and all(0 <= f <= 2 for f in r["found"])
        assert f"| {r['env']} seed {r['seed']} | " + " | ".join(
            f"{f} / 2" for f in r["found"]) in cap.out
    # Flying at the goal from 150 m clearance in the paper's setting: found.
    assert doc["rows"][0]["found"][0] == 2


def test_swarm_gcs_plan_subprocess_once_gcs_cli_wires_it(tmp_path: Path) -> None:
    """`python -m gcs plan ...` end to end (passes once gcs/cli.py registers the command)."""
    out = tmp_path / "plan.json"
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "plan", "--env", "general", "--seed", "3",
         "--algorithm", "improved", "--json", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    _check_doc(json.loads(out.read_text()), "general", 3, "improved")
