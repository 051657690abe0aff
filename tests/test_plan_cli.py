"""The planner's CLI adapters: `swarm-gcs plan` and `swarm-gcs bench plan`."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs.plan_cli import SCHEMA, register_bench_plan, register_plan

ROOT = Path(__file__).resolve().parents[1]

TOP_KEYS = {"schema", "scene", "params", "algorithm", "path", "safety_radii", "iterations",
            "time_s", "samples", "cost", "length_m", "mean_turn_deg", "status"}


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
    assert doc["schema"] == SCHEMA and doc["algorithm"] == alg and doc["status"] == "ok"
    sc = doc["scene"]
    assert set(sc) == {"env", "seed", "bounds", "spheres", "cones", "start", "goal",
                       "goal_radius"}
    assert sc["env"] == env and sc["seed"] == seed
    assert set(sc["bounds"]) == {"min", "max"}
    assert all(set(s) == {"center", "radius"} for s in sc["spheres"])
    assert all(set(c) == {"base_center", "base_radius", "height"} for c in sc["cones"])
    for key in ("r_safe", "theta_max_deg", "d0", "weights", "k", "p0", "v_m", "m", "r", "L0"):
        assert key in doc["params"]
    path = np.array(doc["path"])
    np.testing.assert_allclose(path[0], sc["start"])
    np.testing.assert_allclose(path[-1], sc["goal"])
    assert len(doc["safety_radii"]) == len(path) - 1
    assert len(doc["iterations"]) == doc["params"]["k"]
    assert all(set(i) == {"samples", "time_s", "cost", "length_m"} for i in doc["iterations"])
    assert doc["samples"] == sum(i["samples"] for i in doc["iterations"])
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


def test_bench_plan_prints_table_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench.json"
    rc = _run(["bench", "plan", "--trials", "1", "--envs", "simple", "--algorithms",
               "improved", "target-bias", "--json", str(out), "--plots", str(tmp_path)])
    assert rc == 0
    cap = capsys.readouterr()
    assert "| simple | improved |" in cap.out and "49.56" in cap.out  # paper beside ours
    assert "[2/2]" in cap.err  # per-trial progress
    assert "JIT warm-up" in cap.out  # first-call cost on its own line
    doc = json.loads(out.read_text())
    assert doc["jit_warmup_s"] >= 0.0
    cell = doc["cells"]["simple"]["improved"]
    assert cell["success_rate"] == 1.0 and cell["trials"] == 1
    for key in ("mean_samples", "mean_time_s", "max_time_s", "mean_turn_deg", "initial_cost",
                "initial_length_m"):
        assert cell[key] is not None
    assert (tmp_path / "plan_simple_improved.png").exists()
    assert (tmp_path / "plan_simple_target-bias.png").exists()


def test_swarm_gcs_plan_subprocess_once_gcs_cli_wires_it(tmp_path: Path) -> None:
    """`python -m gcs plan ...` end to end (passes once gcs/cli.py registers the command)."""
    out = tmp_path / "plan.json"
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "plan", "--env", "general", "--seed", "3",
         "--algorithm", "improved", "--json", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    _check_doc(json.loads(out.read_text()), "general", 3, "improved")
