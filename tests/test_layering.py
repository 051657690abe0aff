"""Architecture rules: pure cores import no I/O; the agent installs without planning deps."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PURE_CORES = [
    "agent/topology.py",
    "agent/frames.py",
    "agent/formation.py",
    "agent/track.py",
    "agent/law.py",
    "agent/estimator.py",
    "agent/guidance.py",
    "sim_vehicle/dynamics.py",
    "gcs/offline.py",
]
ALLOWED = {
    "numpy",
    "math",
    "dataclasses",
    "typing",
    "collections",
    "__future__",
    "agent",
    "sim_vehicle",
}
FORBIDDEN_IN_AGENT = {"gcs", "fcl", "scipy", "matplotlib"}


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("module", PURE_CORES)
def test_pure_cores_import_only_numpy_and_each_other(module: str) -> None:
    found = imports(ROOT / module)
    assert found <= ALLOWED, f"{module} imports {sorted(found - ALLOWED)}"


def test_agent_never_imports_the_ground_station() -> None:
    for path in (ROOT / "agent").rglob("*.py"):
        bad = imports(path) & FORBIDDEN_IN_AGENT
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_simulator_never_imports_agent_or_gcs() -> None:
    for path in (ROOT / "sim_vehicle").rglob("*.py"):
        bad = imports(path) & {"agent", "gcs"}
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_agent_install_does_not_pull_planning_dependencies() -> None:
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    agent_deps = meta["dependencies"] + meta["optional-dependencies"]["agent"]
    names = " ".join(agent_deps).lower()
    for heavy in ("fcl", "scipy", "matplotlib"):
        assert heavy not in names
    gcs = " ".join(meta["optional-dependencies"]["gcs"]).lower()
    assert "python-fcl" in gcs
