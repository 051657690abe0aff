"""The conformance harness's real-SITL plumbing, exercised without SITL: stand-in
"binaries" named by SWARMLINK_PX4_SITL / SWARMLINK_ARDUPILOT_SITL parse the command line
the harness gives real SITL (PX4: ``-i N`` and the environment; ArduPilot: ``--model
plane --speedup S -I K``) and exec the simulator on the ports real SITL would use
(PX4 onboard link: sends to UDP 14540 + N; ArduPilot SERIAL0: TCP 5760 + 10 K). The
harness must find the vehicle there and kill the process group afterwards."""

from __future__ import annotations

import os
import stat
import sys
import time
from pathlib import Path

import pytest

from tests.conformance import Target
from tests.sim_fixtures import REPO

pytestmark = pytest.mark.timeout(60)

FAKE_PX4 = """#!{python}
import os, sys
args = sys.argv[1:]
n = int(args[args.index("-i") + 1])
assert "-d" in args and os.environ["PX4_SIM_MODEL"] == "sihsim_airplane", args
home = ",".join(os.environ[k] for k in ("PX4_HOME_LAT", "PX4_HOME_LON", "PX4_HOME_ALT"))
os.chdir({repo!r})
os.execv(sys.executable, [sys.executable, "-m", "sim_vehicle", "--vehicles", "1",
         "--home", home, "--speedup", os.environ["PX4_SIM_SPEED_FACTOR"],
         "--mavlink", f"udpout:127.0.0.1:{{14540 + n}}"])
"""

FAKE_ARDUPLANE = """#!{python}
import os, sys
args = sys.argv[1:]
assert args[args.index("--model") + 1] == "plane" and "-w" in args, args
k = int(args[args.index("-I") + 1])
lat, lon, alt, _ = args[args.index("--home") + 1].split(",")
os.chdir({repo!r})
os.execv(sys.executable, [sys.executable, "-m", "sim_vehicle", "--vehicles", "1",
         "--personality", "ardupilot-plane", "--home", f"{{lat}},{{lon}},{{alt}}",
         "--speedup", args[args.index("--speedup") + 1],
         "--mavlink", f"tcpin:127.0.0.1:{{5760 + 10 * k}}"])
"""


def _fake(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text.format(python=sys.executable, repo=str(REPO)))
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return str(path)


@pytest.mark.parametrize("autopilot,var,name,script", [
    ("px4", "SWARMLINK_PX4_SITL", "px4", FAKE_PX4),
    ("ardupilot", "SWARMLINK_ARDUPILOT_SITL", "arduplane", FAKE_ARDUPLANE),
])
def test_real_target_launches_the_binary_on_sitl_ports_and_kills_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, autopilot: str, var: str,
        name: str, script: str) -> None:
    monkeypatch.setenv(var, _fake(tmp_path, name, script))
    monkeypatch.setenv("SWARMLINK_SITL_SPEEDUP", "5")
    t = Target(autopilot, kind="real")
    try:
        assert t.sysid == 1
        t.wait_armable(timeout_s=10.0)
        t.set_mode("AUTO.LOITER" if autopilot == "px4" else "FBWA")
        t.arm(timeout_s=10.0)
        assert t.process is not None and t.log_path is not None
        pid = t.process.pid
    finally:
        t.close()
    time.sleep(0.2)
    with pytest.raises(ProcessLookupError):
        os.killpg(pid, 0)  # the whole process group is gone


def test_real_target_without_the_variable_fails_clearly(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SWARMLINK_PX4_SITL", raising=False)
    t = Target("px4", kind="real")
    with pytest.raises(AssertionError, match="SWARMLINK_PX4_SITL"):
        t.start()
    t.close()
