#!/usr/bin/env python3
"""A stand-in for a real SITL binary (tests of :mod:`gcs.sitl`): accepts the command line
the launcher gives ArduPlane / ArduCopter SITL (``--model plane|+ --speedup S -I K -w --home
LAT,LON,ALT,HDG --sysid N [--defaults F]``) or PX4 SITL (``-i N -d ETC`` with
``PX4_SIM_MODEL``, ``PX4_HOME_LAT/LON/ALT``) and runs ``swarm-sim`` (one vehicle, parked at
home, disarmed: real SITL starts on the ground) on the ports and system id the real one
would use:

- ArduPilot: like SITL, nothing runs until a client is on SERIAL0 (TCP 5760 + 10 K, read
  and discarded here); then the vehicle is served on SERIAL1 (TCP 5762 + 10 K, the agent's),
  system id ``--sysid``;
- PX4: the onboard link, sending to UDP 14540 + N, system id N + 1.

Its own process group holds the simulator (a child), so the launcher's teardown of the
group stops both. Writes ``standin.json`` (what it was given) in its working directory.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _arg(args: list[str], name: str) -> str:
    if name not in args:
        raise SystemExit(f"sitl_standin: {name} missing in {args}")
    return args[args.index(name) + 1]


def serve_serial0(conn: socket.socket, sysid: int) -> None:
    """SITL's SERIAL0 output, as far as the launcher needs it: the autopilot's HEARTBEAT
    (system ``sysid``, component 1, ArduPilot) once a second; what arrives is discarded."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    out = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                       0, 0, mav.MAV_STATE_STANDBY, 3)
    conn.settimeout(1.0)
    with conn:
        while True:
            try:
                conn.sendall(bytes(hb.pack(out)))
                conn.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return


def main() -> int:
    args = sys.argv[1:]
    if "--model" in args:
        model = _arg(args, "--model")
        if model not in ("plane", "+") or "-w" not in args:
            raise SystemExit(f"sitl_standin: unexpected ArduPilot command line {args}")
        k = int(_arg(args, "-I"))
        sysid = int(_arg(args, "--sysid"))
        lat, lon, alt, hdg = _arg(args, "--home").split(",")
        personality = "ardupilot-plane" if model == "plane" else "ardupilot-copter"
        airframe = "arduplane-sitl" if model == "plane" else "arducopter-sitl"
        url = f"tcpin:127.0.0.1:{5762 + 10 * k}"
        speedup = _arg(args, "--speedup")
        # SITL waits for its SERIAL0 client before it runs
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", 5760 + 10 * k))
        srv.listen(1)
        serial0, _ = srv.accept()
    else:
        serial0 = None
        n = int(_arg(args, "-i"))
        _arg(args, "-d")
        if os.environ.get("PX4_SIM_MODEL") != "sihsim_airplane":
            raise SystemExit("sitl_standin: PX4_SIM_MODEL must be sihsim_airplane")
        lat, lon, alt = (os.environ[f"PX4_HOME_{c}"] for c in ("LAT", "LON", "ALT"))
        hdg = "0"
        sysid, personality, airframe = n + 1, "px4", "px4-sih-plane"
        url = f"udpout:127.0.0.1:{14540 + n}"
        speedup = os.environ.get("PX4_SIM_SPEED_FACTOR", "1")
    Path("standin.json").write_text(json.dumps({"argv": args, "sysid": sysid, "url": url,
                                                "home": [lat, lon, alt, hdg]}))
    sim = subprocess.Popen([sys.executable, "-m", "sim_vehicle", "--vehicles", "1",
                            "--personality", personality, "--airframe", airframe,
                            "--home", f"{lat},{lon},{alt}", "--speedup", speedup,
                            "--sysid", str(sysid), "--mavlink", url], cwd=REPO,
                           stdout=subprocess.PIPE, text=True)
    assert sim.stdout is not None
    ready = sim.stdout.readline()  # "swarm-sim: ..." once its port is bound
    print(ready, end="", flush=True)
    if serial0 is not None:
        threading.Thread(target=serve_serial0, args=(serial0, sysid), daemon=True).start()
    def stop(signum: int, _frame: object) -> None:
        sim.send_signal(signal.SIGINT)

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    return sim.wait()


if __name__ == "__main__":
    sys.exit(main())
