"""Zenoh over mutual TLS with an access-control list: certificates and example configs.

What ``skylane ground zenoh-config`` writes and docs/zenoh-security.md explains:

* a certificate authority and one certificate per node (common name = the node's name, the
  ground's is ``ground``), made with ``cryptography`` (ECDSA P-256, SHA-256);
* the ground's Zenoh config: TLS listener with client certificates required (mTLS) and an
  ACL (``access_control``, default deny) under which only the ground (and named operators)
  may publish on ``skylane/<net>/link/**`` and ``skylane/<net>/route/**``, answer queries
  there or send operator commands (``ground/**``), while each vehicle may publish its own
  state, alerts and liveliness token (not another's), and everyone may subscribe, ``get``
  protocols and routes and ask for admission;
* a vehicle's Zenoh config: a TLS *client* of the ground, so that everything it sends goes
  through the ground's ACL.

The configs are plain JSON (valid JSON5) with absolute certificate paths, since Zenoh
resolves them against the working directory of the process that loads them.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

GROUND_CN = "ground"
DEFAULT_HOSTS = ("localhost", "127.0.0.1")

# Every ACL message kind of zenoh 1.x (DEFAULT_CONFIG.json5, access_control.rules.messages).
ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)


@dataclass(frozen=True)
class TlsFiles:
    """PEM files of one node: the CA it trusts, its certificate and its private key."""

    ca: Path
    cert: Path
    key: Path


# -- certificates ------------------------------------------------------------------------


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    pem = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    path.chmod(0o600)  # O_CREAT's mode does not apply to a file that already existed


def _validity(days: float) -> tuple[datetime.datetime, datetime.datetime]:
    now = datetime.datetime.now(datetime.UTC)
    # a little in the past: a node whose clock is slightly behind still accepts it
    return now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)


def make_ca(
    out_dir: Path, name: str = "ca", common_name: str = "skylane-ca", days: float = 365.0
) -> tuple[Path, Path]:
    """A self-signed certificate authority: ``<name>.pem`` and ``<name>.key`` (mode 0600).

    Parameters
    ----------
    out_dir : Path
        Directory to write into (created if missing).
    name : str
        File stem.
    common_name : str
        The CA's subject CN.
    days : float
        Validity from now, days.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    not_before, not_after = _validity(days)
    usage = x509.KeyUsage(
        digital_signature=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=True,
        crl_sign=True,
        encipher_only=False,
        decipher_only=False,
    )
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(common_name))
        .issuer_name(_name(common_name))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before)
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(usage, critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), False)
        .sign(key, hashes.SHA256())
    )
    cert_path, key_path = out_dir / f"{name}.pem", out_dir / f"{name}.key"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(key_path, key)
    return cert_path, key_path


def _san(hosts: Sequence[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


def make_certificate(
    out_dir: Path,
    common_name: str,
    ca_cert: Path,
    ca_key: Path,
    hosts: Sequence[str] = DEFAULT_HOSTS,
    days: float = 365.0,
) -> TlsFiles:
    """A certificate for one node, signed by the CA: ``<cn>.pem`` and ``<cn>.key`` (0600).

    The common name is what the ACL's ``cert_common_names`` match; the subject alternative
    names (DNS names or IP addresses in ``hosts``) are what a connecting node checks against
    the address it dialled (``verify_name_on_connect``), so a listener's certificate must
    name the host vehicles connect to. The certificate is good for both server and client
    authentication.
    """
    ca = x509.load_pem_x509_certificate(ca_cert.read_bytes())
    signing_key = serialization.load_pem_private_key(ca_key.read_bytes(), password=None)
    if not isinstance(signing_key, ec.EllipticCurvePrivateKey):
        raise ValueError(f"{ca_key}: not an EC private key")
    key = ec.generate_private_key(ec.SECP256R1())
    not_before, not_after = _validity(days)
    eku = x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH])
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(common_name))
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before)
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(eku, critical=False)
        .add_extension(_san(hosts), critical=False)
        .sign(signing_key, hashes.SHA256())
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    cert_path, key_path = out_dir / f"{common_name}.pem", out_dir / f"{common_name}.key"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(key_path, key)
    return TlsFiles(ca=ca_cert, cert=cert_path, key=key_path)


# -- configs -----------------------------------------------------------------------------


def access_control(
    network: str, trusted: Sequence[str] = (GROUND_CN,), vehicles: Sequence[str] = ()
) -> dict[str, Any]:
    """The ground's ACL: default deny; ``trusted`` certificate CNs may do anything under
    ``skylane/<network>/``, every other peer only what a vehicle needs.

    With ``vehicles`` (certificate CNs = vehicle ids), each may put only its own state
    (``state/*/*/<id>``, in whichever cell it is, and the legacy ``vehicle/<id>/state``),
    alerts (``alert/*/<id>``) and liveliness token
    (``alive/<id>``), so no vehicle can pose as another; a certificate holder not listed may
    still subscribe and query, not publish. Without, any certificate holder may put any
    vehicle's state, alerts and token.

    Allow-listing (rather than denying ``link/**``) matters: Zenoh lets a put or a
    declaration use a wildcard key (``skylane/<net>/**``) that a deny rule on ``link/**``
    would not include, but that subscribers of ``link/*/protocol`` would receive. A rule
    matches a message only if one of its key expressions includes the message's key, and a
    message is allowed if any subject the sender matches allows it.
    """
    net = f"skylane/{network}"

    def rule(rule_id: str, messages: Sequence[str], flow: str, keys: list[str]) -> dict[str, Any]:
        return {
            "id": rule_id,
            "messages": list(messages),
            "flows": [flow] if flow != "both" else ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": keys,
        }

    rules = [
        rule("trusted-everything", ALL_MESSAGES, "both", [f"{net}/**"]),
        # late joiner's protocols and route, entry requests, neighbours (not ground/**)
        rule(
            "vehicle-query",
            ["query", "liveliness_query"],
            "ingress",
            [f"{net}/{part}/**" for part in ("link", "route", "admission", "vehicle", "alive")],
        ),
        # which ground shards are up: the liveliness history of their link tokens (and of
        # ground/alive for one release), never queries to the operator's ground/** commands
        rule(
            "vehicle-ground-watch",
            ["liveliness_query"],
            "ingress",
            [f"{net}/ground/link/*", f"{net}/ground/alive"],
        ),
        rule(
            "vehicle-declare",
            ["declare_subscriber", "declare_liveliness_subscriber"],
            "ingress",
            [f"{net}/**"],
        ),
        # everything of the network may reach a vehicle: protocols, routes, grants, states
        rule("to-vehicles", ALL_MESSAGES, "egress", [f"{net}/**"]),
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "trusted", "cert_common_names": list(trusted)},
        {"id": "anyone"},  # no property: every transport, with or without a certificate
    ]
    policies: list[dict[str, Any]] = [
        {"id": "trusted", "rules": ["trusted-everything"], "subjects": ["trusted"]},
        {
            "id": "vehicles",
            "rules": ["vehicle-query", "vehicle-ground-watch", "vehicle-declare", "to-vehicles"],
            "subjects": ["anyone"],
        },
    ]
    own = [(name, name) for name in vehicles] or [("any", "*")]
    for name, vid in own:
        rules.append(
            rule(
                f"publish-{name}",
                ["put", "delete"],
                "ingress",
                [f"{net}/state/*/*/{vid}", f"{net}/vehicle/{vid}/state", f"{net}/alert/*/{vid}"],
            )
        )
        rules.append(rule(f"alive-{name}", ["liveliness_token"], "ingress", [f"{net}/alive/{vid}"]))
        if vehicles:
            subjects.append({"id": f"vehicle-{name}", "cert_common_names": [name]})
        policies.append(
            {
                "id": f"publish-{name}",
                "rules": [f"publish-{name}", f"alive-{name}"],
                "subjects": [f"vehicle-{name}" if vehicles else "anyone"],
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _tls(files: TlsFiles, side: str, mtls: bool) -> dict[str, Any]:
    return {
        "root_ca_certificate": str(files.ca.resolve()),
        f"{side}_certificate": str(files.cert.resolve()),
        f"{side}_private_key": str(files.key.resolve()),
        "enable_mtls": mtls,
        "verify_name_on_connect": True,
        "close_link_on_expiration": True,
    }


def ground_config(
    network: str,
    listen: Sequence[str],
    tls: TlsFiles,
    trusted: Sequence[str] = (GROUND_CN,),
    vehicles: Sequence[str] = (),
    mode: str = "peer",
) -> dict[str, Any]:
    """The ground's Zenoh config: mTLS listener(s) (``tls/HOST:PORT``) and the ACL of
    :func:`access_control` (``trusted`` and ``vehicles`` are certificate CNs).

    ``mode`` ``peer`` (what ``skylane ground`` has always been) routes for its clients, the
    vehicles; ``router`` works the same for them and also forwards between peers.
    """
    return {
        "mode": mode,
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"protocols": ["tls"], "tls": _tls(tls, "listen", True)}},
        "access_control": access_control(network, trusted, vehicles),
    }


def vehicle_config(
    connect: Sequence[str], tls: TlsFiles, connect_timeout_s: float = 10.0
) -> dict[str, Any]:
    """A vehicle's (or operator's) Zenoh config: a TLS client of the ground.

    Client mode: the session talks only to the node it connects to, so the ground's ACL sees
    every message, and the ground forwards the other vehicles' states to it. Opening waits
    up to ``connect_timeout_s`` for the ground, then fails (a client reconnects by itself
    after the ground restarts).
    """
    return {
        "mode": "client",
        "connect": {
            "endpoints": list(connect),
            "timeout_ms": round(connect_timeout_s * 1000.0),
            "exit_on_failure": True,
        },
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"protocols": ["tls"], "tls": _tls(tls, "connect", True)}},
    }


def write_config(path: Path, config: dict[str, Any], comment: str = "") -> Path:
    """Write a config as JSON (valid JSON5) with ``//`` comment lines on top."""
    head = "".join(f"// {line}\n" for line in comment.splitlines())
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(head + json.dumps(config, indent=2) + "\n")
    return path


@dataclass(frozen=True)
class SecuritySet:
    """What :func:`write_security_set` made: the CA, the ground's and each vehicle's files."""

    ca: Path
    ca_key: Path
    ground: TlsFiles
    ground_config: Path
    vehicles: dict[str, tuple[TlsFiles, Path]]  # name -> (its PEM files, its config)


def write_security_set(
    out_dir: Path,
    network: str,
    listen: Sequence[str],
    connect: Sequence[str],
    vehicles: Sequence[str],
    hosts: Sequence[str] = DEFAULT_HOSTS,
    operators: Sequence[str] = (),
    days: float = 365.0,
) -> SecuritySet:
    """A CA, a ``ground`` certificate (SAN ``hosts``), one per vehicle and operator, and the
    configs ``ground.json5`` and ``<name>.json5`` in ``out_dir``.

    ``listen`` is where the ground listens (``tls/0.0.0.0:7447``), ``connect`` where the
    vehicles reach it (``tls/ground.example:7447``; its host must be one of ``hosts``).
    Operators (``skylane ground swap/route``) get a certificate whose CN the ACL trusts.
    """
    for name in (*vehicles, *operators):
        if name == GROUND_CN or not name or "/" in name or name.startswith("."):
            raise ValueError(f"bad certificate name {name!r}")
    out_dir = out_dir.resolve()
    ca, ca_key = make_ca(out_dir, days=days)
    ground_files = make_certificate(out_dir, GROUND_CN, ca, ca_key, hosts, days)
    header = (
        f"Zenoh config for the skylane ground of network {network!r} (mTLS + ACL).\n"
        "See docs/zenoh-security.md."
    )
    ground_path = write_config(
        out_dir / "ground.json5",
        ground_config(network, listen, ground_files, (GROUND_CN, *operators), vehicles),
        header,
    )
    made: dict[str, tuple[TlsFiles, Path]] = {}
    for name in (*vehicles, *operators):
        files = make_certificate(out_dir, name, ca, ca_key, (name,), days)
        path = write_config(
            out_dir / f"{name}.json5",
            vehicle_config(connect, files),
            f"Zenoh config of {name!r} for network {network!r}: TLS client of the ground.",
        )
        made[name] = (files, path)
    return SecuritySet(ca, ca_key, ground_files, ground_path, made)
