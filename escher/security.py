"""A secure deployment's material: certificates, credentials, Zenoh configs and the ACL.

``escher certs DIR`` writes, into a fresh folder (never into the repository):

``ca.pem``                 the deployment's own certificate authority (X.509 v3)
``router.pem``, ``router-key.pem``   the router's certificate, for its TLS listener; its
                           subject alternative names are ``localhost``, ``127.0.0.1`` and
                           every ``--host`` given (the names clients dial)
``<identity>.pem``, ``<identity>-key.pem``  one client certificate per identity (mutual TLS)
``users.txt``              the router's user/password dictionary, one identity a line
``router.json5``           the router's Zenoh config: TLS with client certificates required,
                           the dictionary, and the access-control policy below
``<identity>.json5``       each identity's client config: TLS to the router, its own
                           certificate, user name and password

With ``--split STACK_FILE`` (a stack file that places services on hosts), the files go
into one folder per host instead, ``DIR/<host>/``, each with only the identities placed
there (see :func:`placement` and :func:`make`).

Everything secret is written with mode 0600. The CA's key is not kept: to add a host or
an identity, make a new folder (the certificates are cheap, and nothing signed by an old
CA is then trusted).

The access-control policy (:func:`acl`) is default-deny. A session is one of the
identities only if its user name *and* its certificate's common name are that identity's
(a certificate lent to another login gets nothing at all). Every identity may read:
subscribe, query, watch liveliness anywhere, and receive what it asked for. What steers
or freezes the head is each owner's alone, and the owners are what the registered service
specs (:mod:`escher.spec`) declare: an identity puts only on its spec's outputs (the
plant on the clock, its joints, truth and cameras; vision on ``vision/<eye>/target``;
the memory on ``memory/...``; joint *j*'s controllers, ``fel-j`` and ``oracle-j``, on
``joint/j/command`` and their diagnostics); each service alone declares its
``alive/<service>`` token, its lockstep token ``lockstep/<its joint>/<service>`` if its
spec makes it a participant (the memory's ``lockstep/memory/memory``) and its
``<service>/config`` and ``<service>/progress`` queryables (and replies on them); only
``operator`` queries a ``config/set`` key (changes of mode and parameters). An allow rule covers a key
expression only if it includes it, so a put, token or reply on a wildcard (``escher/**``)
is refused too. An owner also replies on its own keys (its publishers keep their recent
past for a restarted recorder) and declares that history machinery's queryables and tokens
under ``<key>/@adv/**``, which no ``**`` matches, so those are granted explicitly (and
every identity may read there). A client that is not in the dictionary cannot open a
session at all.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from escher.errors import ConfigError, StackError
from escher.lockstep import participant_key
from escher.schemas import keys
from escher.spec import REGISTRY

if TYPE_CHECKING:
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec
# Not services: the launcher (it watches liveliness for health) and an operator, for the
# inspection tools (`escher topics`, `echo`, `health`, ...).
TOOLS = ("launcher", "operator")
VALID_DAYS = 30


def services() -> tuple[str, ...]:
    """Every secured service identity (one per instance), from the registered specs."""
    return tuple(REGISTRY.identities())


def all_identities() -> tuple[str, ...]:
    """Every identity a secure deployment has: the services', the launcher and the operator."""
    return (*services(), *TOOLS)


READS = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
EVERY_MESSAGE = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                 "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


def writes(identity: str) -> list[str]:
    """The keys ``identity`` may put on (``escher/<head>/...``, any head): its spec's outputs."""
    if identity not in services():
        return []
    spec, instance = REGISTRY.owner(identity)
    return [f"escher/*/{key}" for key in spec.writes(instance)]


def tokens(identity: str) -> list[str]:
    """The liveliness tokens ``identity`` may declare: its own, and its lockstep one."""
    if identity not in services():
        return []
    spec, instance = REGISTRY.owner(identity)
    joint = spec.lockstep_joint(instance)
    return [f"escher/*/{keys.alive(identity)}",
            *([f"escher/*/{participant_key(joint, identity)}"] if joint else [])]


def acl(identities: tuple[str, ...] | None = None) -> dict[str, object]:
    """The router's ``access_control`` block for these identities (default: every one;
    see the module's doc)."""
    identities = all_identities() if identities is None else identities
    rules: list[dict[str, object]] = [
        {"id": "read", "permission": "allow", "flows": ["ingress"], "messages": READS,
         "key_exprs": ["**", "**/@adv/**"]},
        {"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": EVERY_MESSAGE,
         "key_exprs": ["**", "**/@adv/**"]},
        # Config changes (modes, parameters) have a key of their own: the operator's alone.
        {"id": "config-set", "permission": "deny", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": [f"escher/*/{keys.config_set('*')}"]},
    ]
    # One subject per identity: its user name and its certificate's common name together.
    subjects: list[dict[str, object]] = [
        {"id": i, "usernames": [i], "cert_common_names": [i]} for i in identities]
    policies: list[dict[str, object]] = []
    for identity in identities:
        own = ["read", "deliver"] + ([] if identity == "operator" else ["config-set"])
        # "reply" with the puts: publishers keep their recent past and answer a restarted
        # recorder's history queries with samples on their own keys; the history machinery
        # declares its queryables and tokens under <key>/@adv/** (no "**" matches a verbatim
        # "@adv" chunk, so those are granted explicitly).
        grants = {"put": (["put", "delete", "reply"], writes(identity)),
                  "history": (["declare_queryable", "reply", "liveliness_token"],
                              [f"{key}/@adv/**" for key in writes(identity)]),
                  "token": (["liveliness_token"], tokens(identity)),
                  "serve": (["declare_queryable", "reply"],
                            [f"escher/*/{keys.config(identity)}", f"escher/*/{keys.config_set(identity)}",
                             f"escher/*/{keys.progress(identity)}"]
                            if identity in services() else [])}
        for name, (messages, key_exprs) in grants.items():
            if key_exprs:
                rules.append({"id": f"{name}-{identity}", "permission": "allow", "flows": ["ingress"],
                              "messages": messages, "key_exprs": key_exprs})
                own.append(f"{name}-{identity}")
        policies.append({"id": identity, "rules": own, "subjects": [identity]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


@dataclass(frozen=True)
class Material:
    """Where ``escher certs`` put things."""

    folder: Path
    identities: tuple[str, ...]
    # identity (or "router") -> the folder holding its secrets; absent: ``folder``
    places: dict[str, Path] = field(default_factory=dict)

    def config(self, identity: str) -> Path:
        return self.places.get(identity, self.folder) / f"{identity}.json5"

    @property
    def router_config(self) -> Path:
        return self.places.get("router", self.folder) / "router.json5"


ROUTER = "router"  # the router's material (its key, the dictionary) in a placement
ELSEWHERE = "elsewhere"  # the folder of identities placed on no host (operator, ...)


def placement(stack_file: Path, identities: tuple[str, ...] | None = None) -> dict[str, list[str]]:
    """Which identities run on which host of a multi-host stack file: a service's identity is
    the ``<identity>.json5`` under ``${ESCHER_SECRETS}`` that it is given, and the host its
    ``x-escher.host``; the router's host holds the router's material (``"router"``). The
    launcher runs on every host."""
    from escher.launch.stack import load_stack

    identities = all_identities() if identities is None else identities
    mark = "/@escher-secrets@/"
    try:
        stack = load_stack(stack_file, {**os.environ, "ESCHER_SECRETS": mark.rstrip("/")})
    except StackError as exc:
        raise ConfigError(str(exc)) from exc
    out: dict[str, list[str]] = {host: ["launcher"] for host in stack.hosts}
    for service in stack.services.values():
        if service.x.host is None:
            continue
        words = [*service.command, *[v or "" for v in service.environment.values()]]
        for word in words:
            if mark in word and word.endswith(".json5"):
                who = word.rsplit(mark, 1)[1][: -len(".json5")]
                if who != ROUTER and who not in identities:
                    raise ConfigError(f"{stack_file}: service {service.name} logs in as {who!r}, "
                                      f"which is not an identity ({', '.join(identities)})")
                if who not in out[service.x.host]:
                    out[service.x.host].append(who)
    if not out:
        raise ConfigError(f"{stack_file}: no service has an x-escher.host: nothing to split")
    if ELSEWHERE in out:
        raise ConfigError(f"{stack_file}: a host may not be called {ELSEWHERE!r}")
    return out


def _write(path: Path, data: bytes | str, secret: bool = False) -> None:
    raw = data.encode() if isinstance(data, str) else data
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL
    fd = os.open(path, flags, 0o600 if secret else 0o644)
    with os.fdopen(fd, "wb") as fh:
        fh.write(raw)


def _names(hosts: list[str]) -> list[x509.GeneralName]:
    from cryptography import x509

    names: list[x509.GeneralName] = []
    for host in ["localhost", "127.0.0.1", *hosts]:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    unique: list[x509.GeneralName] = []
    for name in names:
        if name not in unique:
            unique.append(name)
    return unique


def _certificate(subject: str, key: ec.EllipticCurvePrivateKey, issuer_name: x509.Name | None,
                 issuer_key: ec.EllipticCurvePrivateKey | None, *, ca: bool,
                 san: list[x509.GeneralName] | None = None,
                 usage: list[x509.ObjectIdentifier] | None = None) -> tuple[x509.Certificate, x509.Name]:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.timezone.utc)
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject),
                      x509.NameAttribute(NameOID.ORGANIZATION_NAME, "escher deployment")])
    builder = (x509.CertificateBuilder()  # the builder always makes version 3
               .subject_name(name)
               .issuer_name(issuer_name or name)
               .public_key(key.public_key())
               .serial_number(x509.random_serial_number())
               .not_valid_before(now - datetime.timedelta(minutes=5))
               .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
               .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None),
                              critical=True)
               .add_extension(x509.KeyUsage(
                   digital_signature=True, key_cert_sign=ca, crl_sign=ca,
                   content_commitment=False, key_encipherment=not ca, data_encipherment=False,
                   key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                              critical=False))
    if san:
        builder = builder.add_extension(x509.SubjectAlternativeName(san), critical=False)
    if usage:
        builder = builder.add_extension(x509.ExtendedKeyUsage(usage), critical=False)
    return builder.sign(issuer_key or key, hashes.SHA256()), name


def git_work_tree(folder: Path) -> Path | None:
    """The git work tree ``folder`` would be in (a ``.git`` folder or file above it), if any."""
    here = Path(folder).resolve()
    for place in (here, *here.parents):
        if (place / ".git").exists():
            return place
    return None


def make(folder: Path, hosts: list[str], identities: tuple[str, ...] | None = None,
         listen: str | None = None, split: dict[str, list[str]] | None = None) -> Material:
    """Write a secure deployment's material into ``folder`` (which must not exist yet).

    ``listen`` is the router's TLS endpoint (default ``tls/localhost:7447``). With ``split``
    (host -> identities, see :func:`placement`), each host gets a folder ``folder/<host>``
    holding the CA's certificate and only its own identities' keys, passwords and configs
    (the router's host also the router's key and the dictionary); identities on no host go
    to ``folder/elsewhere``. Each folder is then copied to its host at the same path.
    """
    identities = all_identities() if identities is None else identities
    try:
        from cryptography.hazmat.primitives import serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID
    except ImportError as exc:  # pragma: no cover - cryptography is a dependency
        raise ConfigError("escher certs needs the 'cryptography' package") from exc
    folder = Path(folder)
    if folder.exists() and any(folder.iterdir()):
        raise ConfigError(f"{folder} exists and is not empty: give a new folder "
                          "(certificates and passwords are never overwritten)")
    tree = git_work_tree(folder)
    if tree is not None:
        raise ConfigError(f"{folder} is inside the git work tree {tree}: private keys and passwords "
                          "there are one 'git add' from being published; give a folder outside it")
    folder.mkdir(parents=True, exist_ok=True)
    folder.chmod(0o700)
    for host in hosts:
        if not host or any(c in host for c in "/: "):
            raise ConfigError(f"--host {host!r}: expected a host name or an IP address")
    places: dict[str, list[Path]] = {who: [folder] for who in (*identities, ROUTER)}
    if split is not None:
        if not any(ROUTER in ids for ids in split.values()):
            raise ConfigError("no host runs the router: nothing would hold its key")
        places = {who: [folder / host for host, ids in split.items() if who in ids]
                  or [folder / ELSEWHERE] for who in (*identities, ROUTER)}
    folder.mkdir(parents=True, exist_ok=True)
    folder.chmod(0o700)
    for where in {p for paths in places.values() for p in paths}:
        where.mkdir(mode=0o700, exist_ok=True)

    def pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    def pem_cert(cert: x509.Certificate) -> bytes:
        return cert.public_bytes(serialization.Encoding.PEM)

    def path(where: Path, name: str) -> str:
        return str((where / name).resolve())

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert, ca_name = _certificate("escher deployment CA", ca_key, None, None, ca=True)
    for where in {p for paths in places.values() for p in paths}:
        _write(where / "ca.pem", pem_cert(ca_cert))
    server_key = ec.generate_private_key(ec.SECP256R1())
    server_cert, _ = _certificate("router", server_key, ca_name, ca_key, ca=False,
                                  san=_names(hosts), usage=[ExtendedKeyUsageOID.SERVER_AUTH])
    passwords = {identity: secrets.token_urlsafe(18) for identity in identities}
    for where in places[ROUTER]:
        _write(where / "router.pem", pem_cert(server_cert))
        _write(where / "router-key.pem", pem_key(server_key), secret=True)
        _write(where / "users.txt", "".join(f"{u}:{p}\n" for u, p in passwords.items()), secret=True)
    for identity in identities:
        key = ec.generate_private_key(ec.SECP256R1())
        cert, _ = _certificate(identity, key, ca_name, ca_key, ca=False,
                               usage=[ExtendedKeyUsageOID.CLIENT_AUTH])
        for where in places[identity]:
            _write(where / f"{identity}.pem", pem_cert(cert))
            _write(where / f"{identity}-key.pem", pem_key(key), secret=True)
            client = {
                "mode": "client",
                "transport": {
                    "link": {"tls": {
                        "root_ca_certificate": path(where, "ca.pem"),
                        "connect_certificate": path(where, f"{identity}.pem"),
                        "connect_private_key": path(where, f"{identity}-key.pem"),
                        "enable_mtls": True,
                        "verify_name_on_connect": True,
                    }},
                    "auth": {"usrpwd": {"user": identity, "password": passwords[identity]}},
                },
            }
            _write(where / f"{identity}.json5", json.dumps(client, indent=2) + "\n", secret=True)
    for where in places[ROUTER]:
        router = {
            "mode": "router",
            "listen": {"endpoints": [listen or "tls/localhost:7447"]},
            "transport": {
                "link": {
                    # Only TLS links: a plain tcp/ endpoint added by mistake is refused.
                    "protocols": ["tls"],
                    "tls": {
                        "root_ca_certificate": path(where, "ca.pem"),
                        "listen_certificate": path(where, "router.pem"),
                        "listen_private_key": path(where, "router-key.pem"),
                        "enable_mtls": True,
                    },
                },
                "auth": {"usrpwd": {"dictionary_file": path(where, "users.txt")}},
            },
            "access_control": acl(identities),
        }
        _write(where / "router.json5", json.dumps(router, indent=2) + "\n", secret=True)
    return Material(folder, identities, {who: paths[0] for who, paths in places.items()})
