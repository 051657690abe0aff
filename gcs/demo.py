"""``swarm-gcs demo``: the loopback mission end to end (issue 10 item 2).

    swarm-gcs demo [--env complex] [--seed N] [--vehicles 5] [--mode paper|distributed]
                   [--speedup X] [--out DIR] [--autopilot builtin] [--personality P]
                   [--airframe PRESET] [--zenoh peer|router] [--timeout S] [--static]
                   [--secure]
    swarm-gcs demo --autopilot arduplane-sitl|px4-sitl|arducopter-sitl --sitl-bin PATH …
                   (one real SITL per vehicle instead of the simulator: :mod:`gcs.sitl`)

Starts, through :mod:`gcs.launcher`, on real loopback sockets and a real Zenoh network:

1. ``swarm-sim``: one process, N vehicles of ``--personality`` on MAVLink ``tcpin`` ports
   P..P+N−1 (system ids 1..N), airborne at the offline mission's launch states
   (:func:`gcs.mission_config.mission_vehicles`: the paper's table 1 for 1 + 4);
2. N ``swarm-agent run`` processes, one per vehicle, on the generated mission config
   (``DIR/mission.json``: 1 + 4 the paper's fig. 7 diamond, more followers a wedge);
3. optionally ``swarm-gcs router`` (``--zenoh router``: every process a Zenoh client of
   it, the multi-machine topology); by default the processes are Zenoh *peers* on
   loopback that all connect to the launcher's own peer session (gossip meshes them:
   one hop per sample, no forwarding process, nothing to start first);
4. ``swarm-gcs run`` on the seeded scene, writing the mission record to ``DIR/record``;
   it is started first (after the router), so it waits for the agents and plans from the
   leader's first reported state: the vehicles loiter as briefly as possible before the
   first plan.

It prints the processes and their pids, the ground station's progress lines, and where
the record went; it ends when the ground station ends (leader in the target sphere, its
``--timeout``) and tears everything down — ground station, agents (their vehicles left in
loiter), simulator, router — leaving no process, also when it fails or on Ctrl-C. An agent
that dies is reported and the mission goes on without it (the ground station reports the
vehicle); the simulator or the ground station dying ends the demo with exit code 1.
Exit code: the ground station's (0: reached), 1 on a failure, 130 on Ctrl-C, 2 for bad
arguments.

``--speedup`` is passed to the simulator only: the agents and the ground station run on
the wall clock, so any value but 1 changes the closed loop (the vehicles move X times
faster than the controllers think); the demo says so when X ≠ 1.

``--secure`` (:mod:`gcs.secure`): the same mission through a TLS + mTLS + access-control
router (``DIR/keys/``, every process with its own certificate) and with MAVLink 2 signing
between each agent and its simulated autopilot (``DIR/signing/``); implies
``--zenoh router``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs import launcher as lch

PERSONALITY_OUTPUT = {"px4": ("px4-plane", "paper-100"),
                      "ardupilot-plane": ("ardupilot-plane", "paper-100"),
                      "ardupilot-copter": ("velocity", "copter"),
                      "px4-copter": ("velocity", "copter")}
"""Simulator personality -> (the agent output that flies it, the default airframe). The
scenes are sized for the paper's 100 m/s aircraft."""

HANDOVER_APPROACH_S = 10.0
"""The swarm boots this many seconds of flight before the launch state, on its course
(:func:`gcs.mission_config.handover_states`): a swarm handed over on its approach. The
agents and the ground station start within a few seconds on this machine (up to 7 s at
load ~20), and the first plan from the launch state needs the leader not past it yet; a
swarm booted at the launch state was 300-700 m on by then, where general 7, general 8 and
complex 8 have no first plan at all (bench mission; README Demo status)."""

START_MODE = {"px4": "POSCTL", "ardupilot-plane": "CRUISE"}
"""The planes boot straight and level on their launch course (PX4 fixed-wing POSCTL,
ArduPlane CRUISE: a plane handed to its companion in a cruise mode), not in their loiter
circles (~200 m around launch points 20-50 m apart); copters boot in their hold."""

GCS_SIGINT_S = 60.0
"""How long the ground station may take after SIGINT (end plan, record, fig. 14-21)."""


def register(sub: Any) -> None:
    from agent.cliargs import non_negative_int, positive_int
    from agent.config import AIRFRAME_PRESETS
    from gcs.formation_run import positive_seconds
    from gcs.plan_cli import ENVS

    p = sub.add_parser("demo", help="simulator + N agents + ground station on loopback: "
                                    "the mission end to end, then everything torn down")
    p.add_argument("--env", choices=ENVS, default="complex", help="scene (default complex)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="scene seed")
    p.add_argument("--vehicles", type=positive_int, default=5,
                   help="leader + followers (default 5: the paper's 1 + 4 diamond)")
    p.add_argument("--mode", choices=("paper", "distributed"), default="distributed",
                   help="the followers' law (default distributed)")
    p.add_argument("--speedup", type=positive_seconds, default=1.0,
                   help="the simulator's speed-up (agents stay on the wall clock: keep 1)")
    p.add_argument("--out", default="out/demo", metavar="DIR",
                   help="run folder: config, logs, record/ (default out/demo)")
    p.add_argument("--autopilot", choices=("builtin", "arduplane-sitl", "px4-sitl",
                                            "arducopter-sitl"), default="builtin",
                   help="the vehicles: builtin = swarm-sim; else one real SITL per vehicle "
                        "(gcs/sitl.py; needs --sitl-bin)")
    p.add_argument("--sitl-bin", metavar="PATH",
                   help="the SITL binary (arduplane, arducopter, px4) or its build directory")
    p.add_argument("--personality", choices=sorted(PERSONALITY_OUTPUT),
                   default="ardupilot-plane",
                   help="the simulator's autopilot personality (default ardupilot-plane: "
                        "ardupilot-plane output; README Demo status: why)")
    p.add_argument("--airframe", choices=sorted(AIRFRAME_PRESETS), default=None,
                   help="airframe preset (default: paper-100 for planes, copter for copters)")
    p.add_argument("--zenoh", choices=("peer", "router"), default="peer",
                   help="peers on loopback (default) or clients of a swarm-gcs router")
    p.add_argument("--timeout", type=positive_seconds, default=150.0, metavar="S",
                   help="the ground station's mission time limit (default 150 s)")
    p.add_argument("--static", action="store_true", help="no obstacle changes in flight")
    p.add_argument("--block-every", type=positive_seconds, default=None, metavar="S",
                   help="stress: a sphere moved onto the remaining path every S s "
                        "(swarm-gcs run --block-every; not with --static)")
    p.add_argument("--secure", action="store_true",
                   help="TLS + mTLS + ACL router (keys in DIR/keys) and MAVLink 2 signing "
                        "(DIR/signing); implies --zenoh router")
    p.set_defaults(func=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    if getattr(args, "block_every", None) is not None and args.static:
        print("swarm-gcs demo: error: --block-every needs the dynamic scene (drop --static)",
              file=sys.stderr)
        return 2
    if getattr(args, "secure", False) and args.autopilot != "builtin":
        print("swarm-gcs demo: error: --secure flies the builtin simulator only (its "
              "signing key stores are generated; real SITL is not keyed yet)", file=sys.stderr)
        return 2
    if args.autopilot != "builtin":
        from gcs.sitl import run_sitl_demo

        return run_sitl_demo(args)
    if args.vehicles < 2:
        print("swarm-gcs demo: error: --vehicles needs a leader and at least one follower",
              file=sys.stderr)
        return 2
    try:
        setup = demo_setup(args)
    except DemoSetupError as exc:
        print(f"swarm-gcs demo: error: {exc}", file=sys.stderr)
        return 2
    spec, out, record = setup.spec, setup.out, setup.record
    output, airframe, hub, secure = setup.output, setup.airframe, setup.hub, setup.secure
    if args.speedup != 1.0:
        print(f"swarm-gcs demo: warning: --speedup {args.speedup:g} speeds up the simulator "
              "only; agents and ground station run on the wall clock, so the closed loop "
              "is not the real one", file=sys.stderr)
    print(f"swarm-gcs demo: {args.vehicles} vehicles ({args.personality}, {output}, "
          f"{airframe}, {args.mode}), {args.env} seed {args.seed}, Zenoh {args.zenoh} "
          f"{'(TLS + ACL, MAVLink signed) ' if secure else ''}"
          f"{hub}; logs in {out}", flush=True)
    return fly_launched(lch.launch_swarm(spec, out), record,
                        quiet=getattr(args, "quiet", False))


def fly_launched(launch: AbstractContextManager[lch.Swarm], record: Path, *, quiet: bool,
                 started: str = "processes") -> int:
    """Enter ``launch`` (the built-in simulator's or the SITL swarm), print ``swarm-gcs
    demo: <started> <name pid, ...>`` once everything runs, follow the ground station to
    its end and say where the record went (also after a launch failure, exit 1, or Ctrl-C:
    everything is stopped by then). Returns the ground station's exit code."""
    try:
        with launch as sw:
            gcs = sw.gcs
            assert gcs is not None
            print(f"swarm-gcs demo: {started} " + ", ".join(
                f"{p.name} {p.pid}" for p in sw.procs.procs), flush=True)
            code = _follow(sw, gcs, echo=not quiet)
    except lch.LaunchError as exc:
        print(f"swarm-gcs demo: failed: {exc}", file=sys.stderr)
        _where(record)
        return 1
    except KeyboardInterrupt:
        _where(record)  # everything is stopped by now (the ground station wrote its record)
        raise
    _where(record)
    return code


class DemoSetupError(ValueError):
    """A demo that cannot be set up (bad arguments or config): nothing was started."""


@dataclass(frozen=True, kw_only=True)
class DemoSetup:
    """What :func:`demo_setup` prepared for :func:`gcs.launcher.launch_swarm`."""

    spec: lch.SwarmSpec
    """Simulator, agents and ground station (its argv included) to start."""
    out: Path
    """The run folder (mission.json, sim_init.json, logs)."""
    record: Path
    """Where the ground station writes its record."""
    hub: str
    """The Zenoh endpoint every process connects to."""
    output: str
    """The agents' output."""
    airframe: str
    """The airframe preset."""
    secure: bool
    """TLS router and MAVLink signing."""


def demo_setup(args: argparse.Namespace) -> DemoSetup:
    """The builtin-simulator demo's files (mission.json, keys when ``--secure``) and its
    :class:`gcs.launcher.SwarmSpec`, from ``swarm-gcs demo``'s arguments; nothing started
    (the live mission tests start it themselves to kill or restart processes).
    Raises :class:`DemoSetupError`."""
    from agent.config import ConfigError
    from gcs.mission_config import MissionConfigError, handover_states, mission_vehicles

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    output, default_af = PERSONALITY_OUTPUT[args.personality]
    airframe = args.airframe or default_af
    extra: dict[str, Any] = {}
    secure = getattr(args, "secure", False)
    if secure:
        args.zenoh = "router"
    zport = lch.free_port_block(1)
    hub = f"{'tls' if secure else 'tcp'}/127.0.0.1:{zport}"
    if args.zenoh == "router":
        extra["bus"] = {"mode": "client", "listen": [], "connect": [hub]}
    try:
        cfg_dict = lch.mission_dict(n_followers=args.vehicles - 1, swarm=f"demo{os.getpid()}",
                                    law_mode=args.mode, output=output, airframe=airframe,
                                    **extra)
        layout = None
        if secure:
            from gcs import secure as sec

            cfg_dict, layout = sec.prepare(cfg_dict, out)
        cfg = lch.write_mission(out / "mission.json", cfg_dict)
        mission_vehicles(cfg)  # refuses what the ground station cannot plan for
        states = handover_states(cfg, approach_s=HANDOVER_APPROACH_S)
        if layout is not None:
            sec.write_zenoh_keys(cfg, layout, hub=hub)
    except (ConfigError, MissionConfigError, ValueError, OSError) as exc:
        raise DemoSetupError(str(exc)) from exc
    init = lch.sim_init_from_states(cfg, np.asarray(states),
                                    mode=START_MODE.get(args.personality))
    record = out / "record"
    gcs_argv = lch.python_cmd(
        "gcs", "run", "--config", str(out / "mission.json"), "--env", args.env,
        "--seed", str(args.seed), "--zenoh-connect", hub, "--out", str(record),
        "--timeout", f"{args.timeout:g}", "--status", "line", "--log-level", "info",
        *(["--static"] if args.static else []),
        *(["--block-every", f"{args.block_every:g}"] if args.block_every is not None else []),
        *(["--zenoh-config", str(layout.gcs_config)] if layout is not None else []))
    spec = lch.SwarmSpec(config=cfg, config_path=out / "mission.json", init=init,
                         personality=args.personality, speedup=args.speedup,
                         zenoh=args.zenoh, zenoh_port=zport, ground_station=tuple(gcs_argv),
                         ground_station_sigint_s=GCS_SIGINT_S,
                         **({} if layout is None else {
                             "sim_args": ("--signing-dir", str(layout.sim_signing_dir)),
                             "zenoh_configs": layout.zenoh_configs(
                                 [v.id for v in cfg.vehicles])}))
    return DemoSetup(spec=spec, out=out, record=record, hub=hub, output=output,
                     airframe=airframe, secure=secure)


def _follow(sw: lch.Swarm, gcs: lch.Proc, *, echo: bool = True) -> int:
    """Echo the ground station's log lines until it exits; an agent's death is reported
    once, the simulator's (or the router's) ends the run."""
    seen = 0
    dead: set[str] = set()
    while True:
        try:
            text = gcs.log_path.read_text(errors="replace")
        except OSError:
            text = ""
        lines = text.splitlines()
        for line in lines[seen:]:
            if echo and "INFO" not in line:  # progress and result lines, not log records
                print(f"  gcs | {line}", flush=True)
        seen = len(lines)
        if not gcs.running():
            code = gcs.popen.returncode
            print(f"swarm-gcs demo: the ground station ended with exit code {code}", flush=True)
            return int(code) if code is not None and code >= 0 else 1
        for p in (sw.sim, sw.router, *sw.extra.values()):
            if p is not None and not p.running():
                raise lch.LaunchError(f"{p.name} exited with code {p.popen.returncode} "
                                      f"mid-mission; its log ({p.log_path}):\n{p.log_tail()}")
        for vid, p in sw.agents.items():
            if not p.running() and p.name not in dead:
                dead.add(p.name)
                print(f"swarm-gcs demo: agent {vid} exited with code {p.popen.returncode} "
                      f"(log {p.log_path}); the mission goes on without it", flush=True)
        time.sleep(0.2)


def _where(record: Path) -> None:
    if (record / "report.json").exists():
        files = sorted(p.name for p in record.iterdir())
        print(f"swarm-gcs demo: mission record in {record}: {', '.join(files)}", flush=True)
    else:
        print(f"swarm-gcs demo: no mission record was written (expected in {record})",
              flush=True)
