"""``swarm-gcs keys --config MISSION --out DIR``: the credentials and Zenoh configs of a
mission (issue 11 item 2).

It creates a certificate authority, a certificate for the Zenoh router, one per vehicle
(common name ``<swarm>-vehicle-<id>``) and one for the ground station (``<swarm>-gcs``),
and writes the Zenoh 1.x JSON5 configs that use them:

- ``router.json5``: router mode, TLS listen only (``transport.link.protocols = ["tls"]``),
  mutual TLS (a client must present a certificate signed by the CA), and an
  ``access_control`` section derived from the mission (:func:`access_control`): default
  deny; the ground station may do everything under ``swarmlink/<swarm>/``; vehicle i may
  put only its own state, rho and events and declare only its own liveliness token, and
  may receive only the states / rhos its rows of A and K need
  (:func:`agent.bus.hearing_of`) and the plan, formation and obstacles;
- ``gcs.json5`` and ``vehicle-<id>.json5``: client mode, ``connect`` = the router's TLS
  endpoint, the client's certificate and key, the CA.

The derivation (:func:`access_control`, :func:`router_config`, :func:`client_config`) is
pure: dictionaries from the mission config and file paths. The certificate issuing and the
file writing (:func:`write_keys`) are the adapter; they need the ``cryptography`` package
(the ground station's extra). Agents only read the files (Zenoh does the TLS).

The CA's private key is written too (``ca/ca.key``, mode 0600, to issue more certificates
later); it must stay on the ground station: a vehicle gets its own ``vehicle-<id>/`` folder,
``ca.pem`` and its ``vehicle-<id>.json5``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agent.bus import Keys, hearing_of

DEFAULT_LISTEN = "tls/127.0.0.1:7447"
"""The router's TLS endpoint (loopback; give ``tls/0.0.0.0:7447`` plus ``--router-connect
tls/ADDRESS:7447`` for other machines)."""

_TLS_EP = re.compile(r"^tls/(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9.-]+):(\d{1,5})$")

#: Every message kind Zenoh 1.x's access control filters (the ``messages`` of a rule).
ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable",
                "reply", "liveliness_token", "declare_liveliness_subscriber",
                "liveliness_query")


class KeysError(ValueError):
    """The keys cannot be made as asked (bad endpoint, existing files, bad duration)."""


# ------------------------------------------------------------------------ derivation


def vehicle_cn(swarm: str, vehicle_id: int) -> str:
    """Common name of vehicle ``vehicle_id``'s certificate: ``<swarm>-vehicle-<id>``."""
    return f"{swarm}-vehicle-{vehicle_id}"


def gcs_cn(swarm: str) -> str:
    return f"{swarm}-gcs"


def router_cn(swarm: str) -> str:
    return f"{swarm}-router"


def monitor_cn(swarm: str) -> str:
    """Common name of the read-only monitor's certificate (``write_keys(monitor=True)``)."""
    return f"{swarm}-monitor"


#: What the read-only monitor identity may send (ingress): subscriptions and liveliness
#: interest only. Everything it may be fed (egress) is in :data:`MONITOR_RECEIVE`.
MONITOR_SEND = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
MONITOR_RECEIVE = ("put", "liveliness_token", "reply")


def monitor_rules(swarm: str) -> tuple[list[dict[str, Any]], dict[str, Any], dict[str, Any]]:
    """(rules, subject, policy) of the read-only monitor: it may subscribe to everything
    under ``swarmlink/<swarm>/`` and watch the liveliness tokens, and put, query, answer or
    declare nothing (a launcher or dashboard that only listens needs no more)."""
    prefix = f"{Keys(swarm).prefix}/**"
    rules = [{"id": "monitor-send", "permission": "allow", "flows": ["ingress"],
              "messages": list(MONITOR_SEND), "key_exprs": [prefix]},
             {"id": "monitor-receive", "permission": "allow", "flows": ["egress"],
              "messages": list(MONITOR_RECEIVE), "key_exprs": [prefix]}]
    return (rules, {"id": "monitor", "cert_common_names": [monitor_cn(swarm)]},
            {"id": "monitor", "rules": [r["id"] for r in rules], "subjects": ["monitor"]})


@dataclass(frozen=True)
class VehicleAccess:
    """What one vehicle may do on the bus (the rows of the ACL table)."""

    vehicle_id: int
    publish: tuple[str, ...]
    """Keys it may put: its own state, rho and events."""
    token: str
    """Its liveliness token key."""
    receive: tuple[str, ...]
    """Keys it may subscribe to and receive: the heard states / rhos, plan, formation,
    obstacles."""
    query: tuple[str, ...]
    """Keys it may query (late joiner) and receive replies on: plan, formation,
    obstacles."""


def vehicle_access(config: Any, vehicle_id: int) -> VehicleAccess:
    """Vehicle ``vehicle_id``'s permissions from the mission config (module docstring)."""
    keys = Keys(config.swarm)
    heard = hearing_of(config, vehicle_id)
    mission = (keys.plan, keys.formation, keys.obstacles)
    receive = tuple([keys.state(j) for j in sorted(heard.states)]
                    + [keys.rho(j) for j in sorted(heard.rhos)]) + mission
    return VehicleAccess(
        vehicle_id=vehicle_id,
        publish=(keys.state(vehicle_id), keys.rho(vehicle_id),
                 keys.events(f"vehicle.{vehicle_id}")),
        token=keys.alive(vehicle_id), receive=receive, query=mission)


def access_control(config: Any, *, monitor: bool = False) -> dict[str, Any]:
    """The router's ``access_control`` section (Zenoh 1.x) for the mission ``config``
    (``monitor``: also the read-only monitor identity, :func:`monitor_rules`).

    Rules are per flow as the router sees them: *ingress* = what a client sends to the
    router, *egress* = what the router forwards to it. Default deny, so what no rule allows
    is dropped at the router: a vehicle's put on another's key never leaves the router,
    and a subscription outside its rows is neither routed (ingress) nor fed (egress).
    """
    keys = Keys(config.swarm)
    rules: list[dict[str, Any]] = [
        {"id": "gcs", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": list(ALL_MESSAGES), "key_exprs": [f"{keys.prefix}/**"]},
    ]
    subjects: list[dict[str, Any]] = [{"id": "gcs", "cert_common_names": [gcs_cn(config.swarm)]}]
    policies: list[dict[str, Any]] = [{"id": "gcs", "rules": ["gcs"], "subjects": ["gcs"]}]
    for v in config.vehicles:
        acc = vehicle_access(config, v.id)
        name = f"vehicle-{v.id}"
        own = [
            # what it sends: its own samples and events, its token
            {"id": f"{name}-put", "permission": "allow", "flows": ["ingress"],
             "messages": ["put"], "key_exprs": list(acc.publish)},
            {"id": f"{name}-token", "permission": "allow", "flows": ["ingress"],
             "messages": ["liveliness_token"], "key_exprs": [acc.token]},
            # the router tells it who subscribes (and answers) where: declarations, no
            # data. Needed for its publishers' write-side filtering: a declaration is
            # checked as a whole key expression (the ground station's vehicle/*/state is
            # not inside vehicle/1/state), and a publisher that hears of no subscriber
            # sends nothing
            {"id": f"{name}-interest", "permission": "allow", "flows": ["egress"],
             "messages": ["declare_subscriber", "declare_queryable"],
             "key_exprs": [f"{keys.prefix}/**"]},
            # what it hears: subscribe to, and be fed, its rows' keys and the mission
            {"id": f"{name}-subscribe", "permission": "allow", "flows": ["ingress"],
             "messages": ["declare_subscriber"], "key_exprs": list(acc.receive)},
            {"id": f"{name}-receive", "permission": "allow", "flows": ["egress"],
             "messages": ["put"], "key_exprs": list(acc.receive)},
            # the late joiner's query for the mission, and the replies (the GCS's)
            {"id": f"{name}-query", "permission": "allow", "flows": ["ingress"],
             "messages": ["query"], "key_exprs": list(acc.query)},
            {"id": f"{name}-replies", "permission": "allow", "flows": ["egress"],
             "messages": ["reply"], "key_exprs": list(acc.query)},
        ]
        rules.extend(own)
        subjects.append({"id": name, "cert_common_names": [vehicle_cn(config.swarm, v.id)]})
        policies.append({"id": name, "rules": [r["id"] for r in own], "subjects": [name]})
    if monitor:
        m_rules, m_subject, m_policy = monitor_rules(config.swarm)
        rules.extend(m_rules)
        subjects.append(m_subject)
        policies.append(m_policy)
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


@dataclass(frozen=True)
class Credential:
    """Where one identity's files are (absolute paths, as written into the configs)."""

    certificate: str
    private_key: str


def router_config(config: Any, *, listen: str, ca: str, cred: Credential,
                  monitor: bool = False) -> dict[str, Any]:
    """The router's Zenoh config: TLS listen, mutual TLS, the mission's ACL."""
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {
            "protocols": ["tls"],
            "tls": {"root_ca_certificate": ca, "listen_private_key": cred.private_key,
                    "listen_certificate": cred.certificate, "enable_mtls": True,
                    "close_link_on_expiration": True}}},
        "access_control": access_control(config, monitor=monitor),
    }


def client_config(*, connect: str, ca: str, cred: Credential) -> dict[str, Any]:
    """A client's Zenoh config (a vehicle's or the ground station's)."""
    return {
        "mode": "client",
        "connect": {"endpoints": [connect]},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {
            "protocols": ["tls"],
            "tls": {"root_ca_certificate": ca, "connect_private_key": cred.private_key,
                    "connect_certificate": cred.certificate, "enable_mtls": True,
                    "verify_name_on_connect": True, "close_link_on_expiration": True}}},
    }


def tls_host(endpoint: str, what: str) -> str:
    """The host of a ``tls/HOST:PORT`` endpoint; :class:`KeysError` otherwise."""
    m = _TLS_EP.match(endpoint)
    if not m or not 0 < int(m.group(2)) < 65536:
        raise KeysError(f"{what} {endpoint!r}: expected tls/HOST:PORT (e.g. {DEFAULT_LISTEN})")
    return m.group(1).strip("[]")


# ------------------------------------------------------------------------ the adapter


def _name(cn: str) -> Any:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "swarmlink"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _san(host: str) -> Any:
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _issue(cn: str, *, ca: tuple[Any, Any] | None, hosts: Sequence[str], server: bool,
           now: dt.datetime, days: int) -> tuple[Any, Any]:
    """(certificate, private key), ECDSA P-256, signed by ``ca`` (None: self-signed CA)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = ec.generate_private_key(ec.SECP256R1())
    issuer_cert, issuer_key = ca if ca is not None else (None, key)
    b = (x509.CertificateBuilder()
         .subject_name(_name(cn))
         .issuer_name(issuer_cert.subject if issuer_cert is not None else _name(cn))
         .public_key(key.public_key())
         .serial_number(x509.random_serial_number())
         .not_valid_before(now - dt.timedelta(minutes=5))
         .not_valid_after(now + dt.timedelta(days=days))
         .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                        critical=False))
    if ca is None:
        b = (b.add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
             .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                          crl_sign=True, content_commitment=False,
                                          key_encipherment=False, data_encipherment=False,
                                          key_agreement=False, encipher_only=False,
                                          decipher_only=False), critical=True))
    else:
        b = (b.add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
             .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False,
                                          crl_sign=False, content_commitment=False,
                                          key_encipherment=False, data_encipherment=False,
                                          key_agreement=False, encipher_only=False,
                                          decipher_only=False), critical=True)
             .add_extension(x509.ExtendedKeyUsage(
                 [ExtendedKeyUsageOID.SERVER_AUTH if server
                  else ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
             .add_extension(x509.SubjectAlternativeName(
                 [_san(h) for h in dict.fromkeys(hosts)]), critical=False)
             .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                 issuer_key.public_key()), critical=False))
    return b.sign(issuer_key, hashes.SHA256()), key


def _write(path: Path, data: bytes, *, secret: bool = False) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if secret else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _pem(cert: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return bytes(cert.public_bytes(serialization.Encoding.PEM))


def _key_pem(key: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return bytes(key.private_bytes(serialization.Encoding.PEM,
                                   serialization.PrivateFormat.PKCS8,
                                   serialization.NoEncryption()))


def planned_files(config: Any, out: Path, *, monitor: bool = False) -> list[Path]:
    """Every file :func:`write_keys` writes (none may exist yet)."""
    names = ["ca.pem", "ca/ca.key", "router.json5", "router/cert.pem", "router/key.pem",
             "gcs.json5", "gcs/cert.pem", "gcs/key.pem"]
    if monitor:
        names += ["monitor.json5", "monitor/cert.pem", "monitor/key.pem"]
    for v in config.vehicles:
        names += [f"vehicle-{v.id}.json5", f"vehicle-{v.id}/cert.pem",
                  f"vehicle-{v.id}/key.pem"]
    return [out / n for n in names]


def write_keys(config: Any, out: str | Path, *, listen: str = DEFAULT_LISTEN,
               connect: str | None = None, days: int = 365,
               now: dt.datetime | None = None, monitor: bool = False) -> list[Path]:
    """Issue the CA and every certificate of ``config``'s mission and write them with the
    Zenoh configs under ``out`` (module docstring). Refuses to overwrite anything.
    ``monitor``: also a read-only monitor identity (``monitor.json5``, CN
    ``<swarm>-monitor``, :func:`monitor_rules`)."""
    if not 1 <= days <= 3650:
        raise KeysError(f"--days {days}: 1-3650")
    connect = connect or listen
    listen_host = tls_host(listen, "--router-listen")
    connect_host = tls_host(connect, "--router-connect")
    if _is_ip(connect_host) and ipaddress.ip_address(connect_host).is_unspecified:
        raise KeysError(f"--router-connect {connect!r}: clients cannot connect to an "
                        "unspecified address; give the router's address")
    root = Path(out).resolve()
    files = planned_files(config, root, monitor=monitor)
    existing = [str(p) for p in files if p.exists()]
    if existing:
        raise KeysError(f"refusing to overwrite {', '.join(existing[:3])}"
                        f"{' …' if len(existing) > 3 else ''} (choose an empty --out)")
    now = now or dt.datetime.now(dt.UTC)
    hosts = [h for h in (connect_host, listen_host, "localhost")
             if not (_is_ip(h) and ipaddress.ip_address(h).is_unspecified)]
    ca = _issue(f"{config.swarm} swarmlink CA", ca=None, hosts=(), server=False, now=now,
                days=days)
    ca_path = str(root / "ca.pem")
    _write(root / "ca.pem", _pem(ca[0]))
    _write(root / "ca/ca.key", _key_pem(ca[1]), secret=True)

    def identity(folder: str, cn: str, *, server: bool) -> Credential:
        cert, key = _issue(cn, ca=ca, hosts=hosts if server else (cn,), server=server,
                           now=now, days=days)
        _write(root / folder / "cert.pem", _pem(cert))
        _write(root / folder / "key.pem", _key_pem(key), secret=True)
        return Credential(str(root / folder / "cert.pem"), str(root / folder / "key.pem"))

    def config_file(name: str, doc: dict[str, Any]) -> None:
        text = (f"// {name}: swarm {config.swarm!r}, written by swarm-gcs keys "
                f"(README \"Security of the links\")\n" + json.dumps(doc, indent=2) + "\n")
        _write(root / name, text.encode(), secret=True)

    config_file("router.json5", router_config(
        config, listen=listen, ca=ca_path,
        cred=identity("router", router_cn(config.swarm), server=True), monitor=monitor))
    config_file("gcs.json5", client_config(
        connect=connect, ca=ca_path, cred=identity("gcs", gcs_cn(config.swarm), server=False)))
    for v in config.vehicles:
        config_file(f"vehicle-{v.id}.json5", client_config(
            connect=connect, ca=ca_path,
            cred=identity(f"vehicle-{v.id}", vehicle_cn(config.swarm, v.id), server=False)))
    if monitor:
        config_file("monitor.json5", client_config(
            connect=connect, ca=ca_path,
            cred=identity("monitor", monitor_cn(config.swarm), server=False)))
    return files


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


# ------------------------------------------------------------------------ command line


def register(sub: Any) -> None:
    from agent.cliargs import positive_int

    p = sub.add_parser("keys", help="credentials (CA, router, vehicles, GCS) and the Zenoh "
                                    "configs with TLS and access control for a mission")
    p.add_argument("--config", required=True, metavar="MISSION", help="the mission config")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (new or empty)")
    p.add_argument("--router-listen", default=DEFAULT_LISTEN, metavar="EP",
                   help=f"the router's TLS endpoint (default {DEFAULT_LISTEN})")
    p.add_argument("--router-connect", metavar="EP",
                   help="the endpoint clients connect to (default: --router-listen)")
    p.add_argument("--days", type=positive_int, default=365, help="validity (default 365)")
    p.add_argument("--monitor", action="store_true",
                   help="also a read-only monitor identity (monitor.json5: may only subscribe)")
    p.set_defaults(func=run_keys)


def run_keys(args: argparse.Namespace) -> int:
    from agent.config import ConfigError, load_config

    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"swarm-gcs keys: {args.config}: {exc}", file=sys.stderr)
        return 2
    try:
        files = write_keys(cfg, args.out, listen=args.router_listen,
                           connect=args.router_connect, days=args.days,
                           monitor=args.monitor)
    except (KeysError, OSError) as exc:
        print(f"swarm-gcs keys: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out).resolve()
    print(f"swarm-gcs keys: swarm {cfg.swarm!r}: {len(files)} files in {out}")
    print(f"  router:  swarm-gcs router --zenoh-config {out / 'router.json5'}")
    print(f"  gcs:     swarm-gcs run --config {args.config} --zenoh-config {out / 'gcs.json5'}")
    for v in cfg.vehicles:
        print(f"  vehicle {v.id}: swarm-agent run --id {v.id} … --zenoh-config "
              f"{out / f'vehicle-{v.id}.json5'}  (copy vehicle-{v.id}/, ca.pem)")
    if args.monitor:
        print(f"  monitor (read-only): --zenoh-config {out / 'monitor.json5'}")
    print(f"  keep {out / 'ca' / 'ca.key'} on the ground station only")
    return 0


__all__ = ["ALL_MESSAGES", "DEFAULT_LISTEN", "Credential", "KeysError", "VehicleAccess",
           "MONITOR_RECEIVE", "MONITOR_SEND", "access_control", "client_config", "gcs_cn",
           "monitor_cn", "monitor_rules", "planned_files", "register",
           "router_cn", "router_config", "run_keys", "tls_host", "vehicle_access",
           "vehicle_cn", "write_keys"]
