"""The mission config (agent/config.py) and ``swarm-agent check-config``."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.config import (
    AIRFRAME_PRESETS,
    ConfigError,
    Gains,
    MissionConfig,
    SpacingSection,
    load_config,
    parse_config,
)
from agent.estimator import EstimatorGains
from agent.formation import SpacingLimits, shape_offsets
from agent.law import LawGains
from agent.topology import Topology

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "examples" / "paper_swarm.toml"
EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))


def paper_doc() -> dict[str, Any]:
    return tomllib.loads(PAPER.read_text())


def test_paper_example_loads_as_the_papers_swarm() -> None:
    cfg = load_config(PAPER)
    assert isinstance(cfg, MissionConfig)
    assert cfg.swarm == "paper" and cfg.law_mode == "distributed"
    assert cfg.leader.id == 0 and [v.id for v in cfg.followers] == [1, 2, 3, 4]
    np.testing.assert_array_equal(cfg.topology.M, Topology.paper().M)
    np.testing.assert_array_equal(np.array(cfg.slots), shape_offsets("diamond", 4))
    # vehicle 4 writes the paper-100 preset out as a table: the same airframe
    assert cfg.vehicle(4).airframe_params == AIRFRAME_PRESETS["paper-100"]
    params = cfg.vehicle(0).airframe_params.to_params()
    assert params.v_min_m_s == 40.0 and math.isclose(params.chi_rate_max_rad_s, 0.6, rel_tol=1e-3)
    assert cfg.gains.law().lambda_v == 2.0 and cfg.gains.estimator().kappa_per_s == 50.0
    assert cfg.rates.setpoint_hz == 20.0
    assert cfg.formation.spacing.to_limits().d_max_m == 100.0
    assert cfg.follower_index(3) == 2
    with pytest.raises(ValueError):
        cfg.follower_index(0)


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_every_example_loads(path: Path) -> None:
    load_config(path)


def test_json_is_the_same_format(tmp_path: Path) -> None:
    f = tmp_path / "mission.json"
    f.write_text(json.dumps(paper_doc()))
    assert load_config(f) == load_config(PAPER)


def test_config_defaults_are_the_cores_defaults() -> None:
    """The config tables mirror the cores' parameter dataclasses field by field: an
    omitted key must mean the core's own default, not a second copy that drifted."""
    assert SpacingSection().to_limits() == SpacingLimits()
    assert Gains().law() == LawGains()
    assert Gains().estimator() == EstimatorGains()


def test_presets_cover_the_airframes_of_issue_9() -> None:
    assert AIRFRAME_PRESETS["paper-100"].cruise_m_s == 100.0
    ap = AIRFRAME_PRESETS["arduplane-sitl"]
    assert ap.v_min_m_s <= 22.0 and ap.v_max_m_s >= 27.0 and 22.0 <= ap.cruise_m_s <= 27.0
    px4 = AIRFRAME_PRESETS["px4-sih-plane"]
    assert 12.0 <= px4.cruise_m_s <= 14.0
    assert AIRFRAME_PRESETS["copter"].v_max_m_s <= 20.0
    for af in AIRFRAME_PRESETS.values():
        af.to_params()  # valid dynamics parameters


def _set(doc: dict[str, Any], path: list[Any], value: Any) -> None:
    node: Any = doc
    for key in path[:-1]:
        node = node[key]
    if value is _DEL:
        del node[path[-1]]
    else:
        node[path[-1]] = value


_DEL = object()

BAD = [
    # (key path to change, new value, expected ConfigError.path, words of the reason)
    (["schema"], "swarmlink.mission/0", "schema", "swarmlink.mission/1"),
    (["extra"], 1, "extra", "unknown key"),
    (["home", "elevation"], 3.0, "home.elevation", "unknown key"),
    (["home", "lat_deg"], _DEL, "home.lat_deg", "required key missing"),
    (["home", "lat_deg"], 91.0, "home.lat_deg", "<= 90"),
    (["swarm"], "a/b", "swarm", "match"),
    (["law_mode"], "central", "law_mode", "Invalid enum value"),
    (["vehicles", 1, "role"], "wingman", "vehicles[1].role", "Invalid enum value"),
    (["vehicles", 0, "role"], "follower", "vehicles", "exactly one vehicle"),
    (["vehicles", 2, "id"], 1, "vehicles[2].id", "already vehicles[1]"),
    (["vehicles", 3, "sysid"], 2, "vehicles[3].sysid", "already vehicles[1]"),
    (["vehicles", 3, "sysid"], 0, "vehicles[3].sysid", ">= 1"),
    (["vehicles", 1, "output"], "attitude", "vehicles[1].output", "Invalid enum value"),
    (["vehicles", 1, "airframe"], "glider", "vehicles[1].airframe", "unknown preset"),
    (["vehicles", 4, "airframe", "v_min_m_s"], 200.0, "vehicles[4].airframe.v_min_m_s",
     "v_min_m_s < v_max_m_s"),
    (["vehicles", 4, "airframe", "cruise_m_s"], 30.0, "vehicles[4].airframe.cruise_m_s",
     "outside the speed band"),
    (["vehicles", 4, "airframe", "c1_per_s"], math.nan, "vehicles[4].airframe.c1_per_s", "> 0"),
    (["vehicles", 4, "airframe", "gamma_max_deg"], 90.0, "vehicles[4].airframe.gamma_max_deg",
     "< 90"),
    (["vehicles", 4, "airframe", "wingspan_m"], 2.0, "vehicles[4].airframe.wingspan_m",
     "unknown key"),
    (["topology", "K"], [0, 0, 0, 0], "topology", "does not reach follower(s) id 1, id 2"),
    (["topology", "A"], [[0, 0, 0], [1, 0, 0], [1, 0, 0]], "topology", "K must be (3,)"),
    (["topology", "A", 0, 0], 1, "topology", "zero diagonal"),
    (["formation", "shape"], "circle", "formation.shape", "Invalid enum value"),
    (["formation", "shape"], "custom", "formation.offsets", "needs offsets"),
    (["formation", "offsets"], [[1, 0, 0]] * 4, "formation.offsets", "only for shape 'custom'"),
    (["formation", "spacing", "d_min_m"], 150.0, "formation.spacing.d_min_m", "exceeds"),
    (["gains", "lambda_x"], -1.0, "gains.lambda_x", "> 0"),
    (["rates", "setpoint_hz"], 5.0, "rates.setpoint_hz", ">= 10"),
    (["rates", "state_hz"], 60.0, "rates.state_hz", "exceeds control_hz"),
    (["rates", "max_setpoint_hz"], 15.0, "rates.max_setpoint_hz", "below setpoint_hz"),
    (["rates", "max_setpoint_hz"], 5.0, "rates.max_setpoint_hz", ">= 10"),
    (["timeouts", "leader_s"], 0.0, "timeouts.leader_s", "> 0"),
    (["timeouts", "companion_loss_s"], 0.5, "timeouts.companion_loss_s", "0 (off) or 1..300"),
    (["timeouts", "companion_loss_s"], 301.0, "timeouts.companion_loss_s", "<= 300"),
    (["timeouts", "companion_loss_s"], math.inf, "timeouts.companion_loss_s", "<= 300"),
    (["bus", "connect"], ["localhost:7447"], "bus.connect", "not a Zenoh endpoint"),
    (["bus", "mode"], "client", "bus.connect", "needs connect endpoints"),
]


@pytest.mark.parametrize(("path", "value", "where", "words"), BAD,
                         ids=[".".join(map(str, b[0])) for b in BAD])
def test_bad_config_names_the_key_and_the_reason(path: list[Any], value: Any, where: str,
                                                 words: str) -> None:
    doc = paper_doc()
    _set(doc, path, value)
    before = copy.deepcopy(doc)
    with pytest.raises(ConfigError) as info:
        parse_config(doc)
    assert info.value.path == where, str(info.value)
    assert words in info.value.reason, str(info.value)
    assert isinstance(info.value, ValueError)
    assert doc == before  # nothing changed


def test_custom_offsets_and_four_slot_shapes_need_the_right_count() -> None:
    doc = paper_doc()
    doc["formation"] = {"shape": "custom", "offsets": [[0, -1, 0], [1, 0, 0], [0, 1, 0],
                                                       [-2, 0, 0]]}
    assert load_config_doc(doc).slots[3] == (-2.0, 0.0, 0.0)
    doc["formation"]["offsets"] = [[0, -1, 0], [0, -1, 0], [0, 1, 0], [-2, 0, 0]]
    with pytest.raises(ConfigError, match="formation.offsets: two followers share"):
        parse_config(doc)
    doc = paper_doc()
    doc["vehicles"] = doc["vehicles"][:3]
    doc["topology"] = {"A": [[0, 0], [1, 0]], "K": [1, 0]}
    with pytest.raises(ConfigError, match="formation.shape: shape 'diamond' has 4 slots"):
        parse_config(doc)
    doc["formation"] = {"shape": "wedge"}
    assert len(load_config_doc(doc).slots) == 2


def load_config_doc(doc: dict[str, Any]) -> MissionConfig:
    return parse_config(doc)


def test_file_errors(tmp_path: Path) -> None:
    bad_toml = tmp_path / "m.toml"
    bad_toml.write_text("schema = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad_toml)
    with pytest.raises(ConfigError, match="must end in .toml or .json"):
        load_config(tmp_path / "m.yaml")
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="top level"):
        parse_config([1, 2])


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "agent", *args], capture_output=True,
                          text=True, timeout=60, check=False, cwd=ROOT)


def test_check_config_cli(tmp_path: Path) -> None:
    ok = _cli("check-config", str(PAPER))
    assert ok.returncode == 0, ok.stderr
    assert "1 leader + 4 followers" in ok.stdout and "vehicle 4 follower" in ok.stdout
    doc = paper_doc()
    doc["vehicles"][2]["airframe"] = {"v_min_m_s": 50, "v_max_m_s": 40, "cruise_m_s": 45}
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    res = _cli("check-config", str(bad))
    assert res.returncode == 2
    assert res.stderr.strip() == (
        f"swarm-agent check-config: {bad}: vehicles[2].airframe.v_min_m_s: the speed band "
        "needs v_min_m_s < v_max_m_s, got 50.0 >= 40.0")
    assert res.stdout == ""
