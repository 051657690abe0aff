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
    "agent/outputs.py",
    "agent/roles.py",
    "agent/identify_fit.py",
    "sim_vehicle/dynamics.py",
    "sim_vehicle/copter.py",
    "gcs/offline.py",
    "gcs/mission_flight.py",
    "gcs/supervisor.py",
    "gcs/scene.py",
    "gcs/clearance.py",
    *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "gcs" / "planning").glob("*.py")),
]
ALLOWED = {
    "numpy",
    "numba",
    "math",
    "dataclasses",
    "functools",
    "typing",
    "collections",
    "enum",
    "__future__",
}
"""Outside the project, what a pure core may import."""
PROJECT = {"agent", "gcs", "sim_vehicle"}
PURE_MODULES = {
    m.removesuffix(".py").removesuffix("/__init__").replace("/", ".") for m in PURE_CORES
}
FORBIDDEN_IN_AGENT = {"gcs", "fcl", "scipy", "matplotlib"}


def full_imports(path: Path) -> set[str]:
    """Dotted names of the modules a file imports (absolute imports only)."""
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def imports(path: Path) -> set[str]:
    return {name.split(".")[0] for name in full_imports(path)}


@pytest.mark.parametrize("module", PURE_CORES)
def test_pure_cores_import_only_numpy_and_each_other(module: str) -> None:
    found = full_imports(ROOT / module)
    external = {name.split(".")[0] for name in found} - PROJECT
    assert external <= ALLOWED, f"{module} imports {sorted(external - ALLOWED)}"
    project = {name for name in found if name.split(".")[0] in PROJECT}
    # a pure module itself (``from agent import law``) or a name defined in one
    impure = {
        n for n in project if n not in PURE_MODULES and n.rsplit(".", 1)[0] not in PURE_MODULES
    }
    assert not impure, f"{module} imports adapter modules {sorted(impure)}"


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
    for heavy in ("fcl", "scipy", "matplotlib", "numba"):
        assert heavy not in names
    gcs = " ".join(meta["optional-dependencies"]["gcs"]).lower()
    assert "python-fcl" in gcs
