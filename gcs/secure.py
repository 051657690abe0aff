"""``swarm-gcs demo --secure``: the loopback mission with the links secured (issue 11).

Two measures, both generated into the run folder before anything starts:

1. **Zenoh**: every process is a client of a ``swarm-gcs router`` with TLS, mutual TLS and
   the access control derived from the topology (:mod:`gcs.keys`, written to
   ``DIR/keys/``): each agent connects with its own vehicle certificate
   (``vehicle-<id>.json5``), the ground station with ``gcs.json5``, and the launcher's own
   session (which only watches the agents' liveliness and hears their states and events)
   with the read-only *monitor* identity (``monitor.json5``, CN ``<swarm>-monitor``: it may
   subscribe and watch tokens, never put, query or answer). The launcher does not take the
   ground station's certificate: that one may publish plans, so it stays with the one
   process that plans.
2. **MAVLink 2 signing** between each agent and its simulated autopilot: one 32-byte key per
   vehicle (``DIR/signing/vehicle<id>.key``, 64 hex digits, mode 600) named by the mission
   config's ``signing_key_file``, and the simulator started *pre-keyed* with
   ``--signing-dir DIR/signing/sim`` (``vehicle<sysid>.json``, mode 600, the store format
   SETUP_SIGNING writes). Pre-keyed, not provisioned by SETUP_SIGNING from the agents: the
   demo's vehicles boot airborne and armed (handed over in cruise), and ArduPilot 4.5+
   refuses SETUP_SIGNING while armed ("Won't setup signing when armed"), as the simulator
   does; a real vehicle is provisioned on the ground beforehand (``swarm-agent
   provision-signing``, tested in ``tests/test_signing.py``), which is what the stores
   stand for.

   The stores' timestamp is the one a vehicle provisioned over a minute before boot holds
   (:func:`store_timestamp`): the simulator boots at that timestamp + 60 s raised to the
   wall clock (ArduPilot's GPS-time raise), i.e. on the wall clock, like the agents, so
   the agents' first signed frames are inside the 60 s window of a new stream. (The
   autopilot-ahead case, where an agent's first frames are refused until it has heard a
   signed frame, is ``tests/test_signing.py``'s.)

The layout and the config edits are pure (:func:`secure_layout`, :func:`with_signing`,
:func:`store_timestamp`); :func:`prepare` is the adapter that writes the files.
"""

from __future__ import annotations

import os
import secrets
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

KEY_BYTES = 32
"""A MAVLink 2 signing key (``SETUP_SIGNING.secret_key``)."""

PROVISIONED_BEFORE_S = 120.0
"""How long before the simulator's start the stores say the vehicles were provisioned
(over the 60 s ArduPilot adds at boot, so the simulator boots on the wall clock)."""


@dataclass(frozen=True)
class SecureLayout:
    """Where ``--secure`` puts its files in the run folder (absolute paths)."""

    keys_dir: Path
    """``swarm-gcs keys`` output: CA, router, ground station, monitor, vehicles."""
    signing_dir: Path
    """The agents' signing key files (``vehicle<id>.key``)."""
    sim_signing_dir: Path
    """The simulator's ``--signing-dir`` (``vehicle<sysid>.json`` key stores)."""

    def signing_key_file(self, vehicle_id: int) -> Path:
        """Vehicle ``vehicle_id``'s key (the mission config's ``signing_key_file``)."""
        return self.signing_dir / f"vehicle{vehicle_id}.key"

    def sim_store(self, sysid: int) -> Path:
        """The simulator's key store of system id ``sysid``."""
        return self.sim_signing_dir / f"vehicle{sysid}.json"

    @property
    def router_config(self) -> Path:
        return self.keys_dir / "router.json5"

    @property
    def gcs_config(self) -> Path:
        return self.keys_dir / "gcs.json5"

    @property
    def monitor_config(self) -> Path:
        return self.keys_dir / "monitor.json5"

    def vehicle_config(self, vehicle_id: int) -> Path:
        return self.keys_dir / f"vehicle-{vehicle_id}.json5"

    def zenoh_configs(self, vehicle_ids: list[int]) -> dict[str, Path]:
        """The launcher's ``SwarmSpec.zenoh_configs``: ``router``, ``monitor`` (its own
        session) and ``vehicle-<id>`` per agent."""
        out = {"router": self.router_config, "monitor": self.monitor_config}
        out.update({f"vehicle-{i}": self.vehicle_config(i) for i in vehicle_ids})
        return out


def secure_layout(run_dir: Path) -> SecureLayout:
    """The files of ``--secure`` under ``run_dir`` (which must be absolute)."""
    if not run_dir.is_absolute():
        raise ValueError(f"run folder {run_dir} must be absolute")
    return SecureLayout(keys_dir=run_dir / "keys", signing_dir=run_dir / "signing",
                        sim_signing_dir=run_dir / "signing" / "sim")


def with_signing(cfg_dict: Mapping[str, Any], key_files: Mapping[int, Path]) -> dict[str, Any]:
    """A copy of the mission dict with ``signing_key_file`` set for every vehicle (by mission
    id); a vehicle without a key is refused (a half-signed swarm is not ``--secure``)."""
    vehicles = []
    for v in cfg_dict["vehicles"]:
        if v["id"] not in key_files:
            raise ValueError(f"vehicle {v['id']} has no signing key")
        vehicles.append({**v, "signing_key_file": str(key_files[v["id"]])})
    return {**cfg_dict, "vehicles": vehicles}


def store_timestamp(now_unix_s: float) -> int:
    """The key stores' timestamp (10 µs units since 2015-01-01, MAVLink's) for vehicles
    provisioned :data:`PROVISIONED_BEFORE_S` before ``now_unix_s``."""
    from sim_vehicle.signing import timestamp_of

    return int(timestamp_of(now_unix_s - PROVISIONED_BEFORE_S))


# ------------------------------------------------------------------------ the adapter


def _write_secret(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    os.chmod(path.parent, 0o700)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def write_signing_keys(layout: SecureLayout, vehicles: Mapping[int, int], *,
                       now_unix_s: float | None = None) -> dict[int, Path]:
    """One fresh random key per vehicle (``vehicles``: mission id -> system id): the agent's
    key file and the simulator's store, both mode 600. Refuses to overwrite either."""
    from sim_vehicle.signing import StoredKey, save_store

    stamp = store_timestamp(time.time() if now_unix_s is None else now_unix_s)
    for vid, sysid in vehicles.items():
        for p in (layout.signing_key_file(vid), layout.sim_store(sysid)):
            if p.exists():
                raise FileExistsError(f"refusing to overwrite {p} (choose a new --out)")
    files = {}
    layout.sim_signing_dir.mkdir(parents=True, exist_ok=True)
    os.chmod(layout.sim_signing_dir, 0o700)
    for vid, sysid in vehicles.items():
        key = secrets.token_bytes(KEY_BYTES)
        _write_secret(layout.signing_key_file(vid), (key.hex() + "\n").encode())
        save_store(layout.sim_store(sysid), StoredKey(key, stamp))
        files[vid] = layout.signing_key_file(vid)
    return files


def prepare(cfg_dict: Mapping[str, Any], run_dir: Path) -> tuple[dict[str, Any],
                                                                   SecureLayout]:
    """Signing keys for every vehicle of ``cfg_dict`` (returns the dict with
    ``signing_key_file`` set); call :func:`write_zenoh_keys` once the config is parsed."""
    layout = secure_layout(run_dir)
    keys = write_signing_keys(layout, {int(v["id"]): int(v["sysid"])
                                       for v in cfg_dict["vehicles"]})
    return with_signing(cfg_dict, keys), layout


def write_zenoh_keys(config: Any, layout: SecureLayout, *, hub: str) -> None:
    """``swarm-gcs keys`` for the mission, with the monitor identity, the router on
    ``hub`` (``tls/127.0.0.1:PORT``)."""
    from gcs.keys import write_keys

    write_keys(config, layout.keys_dir, listen=hub, monitor=True)


__all__ = ["KEY_BYTES", "PROVISIONED_BEFORE_S", "SecureLayout", "prepare", "secure_layout",
           "store_timestamp", "with_signing", "write_signing_keys", "write_zenoh_keys"]
