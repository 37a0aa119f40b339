"""The cell's secure Zenoh configuration (DESIGN §7): accounts, a default-deny allow-list per role,
TLS with client certificates, and the signing keys, generated into one directory.

``scancell secure init`` writes:

- ``router.json5``: the router's listen endpoints, the user/password dictionary, and
  ``access_control`` with ``default_permission: deny`` and one allow rule set per role of each cell
  from ``cell/zenoh/roles.yaml`` (allow-lists only: a deny-list is bypassed by wildcard keys);
- ``users.txt``: the dictionary (``user:password``, owner-only);
- ``<cell>/<role>.json5`` for controller, operator, planner, robot, scanner, assembler, recorder, viewer, ros2: a
  client configuration with that role's account (owner-only; pass it as ``--zenoh``);
- ``<cell>/planner.key``, ``<cell>/controller.key`` and ``<cell>/operator-<name>.key``: Ed25519
  signing keys (PKCS#8, encrypted with a passphrase when one is given), and ``<cell>/cell.yaml``:
  the cell file with their public keys as its ``trust`` section;
- ``<cell>/console_accounts.yaml``: the operator console's accounts (scrypt hashes, each tied to its
  operator's key) and ``<cell>/console-passwords.txt``: their generated passwords (owner-only);
- with ``tls``: ``tls/ca.pem``, the router's certificate and one client certificate per account
  (common name = the account), links on ``tls/...`` with mutual authentication, and ACL subjects
  that require both the certificate and the password.

Nothing secret is committed: everything is generated at install (compose) or run (demo) time.
"""
from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

import yaml

from scancell.cell.config import CELL_DIR, read_yaml
from scancell.schemas.keys import CellKeys
from scancell.schemas.signing import CONTROLLER_KEY_ID, OPERATOR_PREFIX, PLANNER_KEY_ID, SigningKey

# The file `secure init` leaves in its bundle: the folder holds the cell's secrets (keys, passwords,
# Zenoh configurations); the console serves nothing under a folder that has it.
SECRETS_MARKER = ".scancell-secrets"
# The router's accept limits (slow-loris): a connection that has not finished its handshake within
# accept_timeout ms is dropped, and up to accept_pending may be half-open at once, so idle connections
# from an attacker cannot take the places of the cell's own sessions (Zenoh's defaults: 10 s, 100).
ROUTER_ACCEPT = {"accept_timeout": 2000, "accept_pending": 4096, "max_sessions": 1000}
ROLES = ("controller", "operator", "planner", "robot", "scanner", "assembler", "recorder", "viewer", "ros2")
ROLES_FILE = CELL_DIR / "zenoh" / "roles.yaml"

# the Zenoh access-control messages of each operation, by flow (ingress: from the session to the
# router; egress: from the router to the session)
OPERATIONS = {
    "publish": {"ingress": ["put", "delete"], "egress": ["declare_subscriber"]},
    "subscribe": {"ingress": ["declare_subscriber"], "egress": ["put", "delete"]},
    "serve": {"ingress": ["declare_queryable", "reply"], "egress": ["query"]},
    "query": {"ingress": ["query"], "egress": ["reply", "declare_queryable"]},
    "token": {"ingress": ["liveliness_token"], "egress": []},
    "watch": {"ingress": ["declare_liveliness_subscriber", "liveliness_query"],
              "egress": ["liveliness_token", "reply"]},
}


def grants(path: Path = ROLES_FILE) -> dict[str, dict[str, list[str]]]:
    """The roles file: role -> operation -> keys relative to the cell root; every role present,
    every operation known."""
    doc = read_yaml(path)
    if set(doc) != set(ROLES):
        raise ValueError(f"{path}: roles must be exactly {sorted(ROLES)}, got {sorted(doc)}")
    for role, ops in doc.items():
        unknown = set(ops) - set(OPERATIONS)
        if unknown:
            raise ValueError(f"{path}: {role}: unknown operations {sorted(unknown)}; known: {sorted(OPERATIONS)}")
    return doc


def account(cell_id: str, role: str) -> str:
    return f"{cell_id}.{role}"


def acl(cell_ids: list[str], tls: bool = False) -> dict:
    """The router's ``access_control``: default deny, one subject and policy per (cell, role)."""
    rules, subjects, policies = [], [], []
    table = grants()
    for cell_id in cell_ids:
        k = CellKeys(cell_id)
        for role in ROLES:
            name = account(cell_id, role)
            ids = []
            for op_name, rel in table[role].items():
                for flow, messages in OPERATIONS[op_name].items():
                    if not messages:
                        continue
                    rid = f"{name}/{op_name}/{flow}"
                    keys = [r[1:].format(cell=cell_id) if r.startswith("/") else f"{k.root}/{r}" for r in rel]
                    if op_name == "publish" and flow == "egress":
                        # a publisher learns of every subscription in the cell, the wide ones too (the
                        # recorder's and the live view's scancell/{cell}/**): a Zenoh publisher that sees no
                        # matching subscriber sends nothing, so without this declarations-only rule a wide
                        # subscriber gets a key only while a narrow one happens to want it as well
                        keys = sorted({*keys, f"{k.root}/**"})
                    rules.append({"id": rid, "permission": "allow", "flows": [flow], "messages": list(messages),
                                  "key_exprs": keys})
                    ids.append(rid)
            subject = {"id": name, "usernames": [name]}
            if tls:
                subject["cert_common_names"] = [name]
            subjects.append(subject)
            policies.append({"id": name, "rules": ids, "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def write_private(path: Path, text: str | bytes) -> None:
    """Write ``path`` readable by its owner only (0o600), whatever mode a file there had: a fresh
    owner-only file beside it, synced, then renamed over it."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(text.encode() if isinstance(text, str) else text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o600)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _json5(doc: dict) -> str:
    return "// generated by `scancell secure init`; keep it private\n" + json.dumps(doc, indent=2) + "\n"


class _CA:
    """A private certificate authority for the cell's links (cryptography's x509)."""

    def __init__(self, folder: Path, days: int):
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import NameOID

        self.x509, self.hashes, self.ser, self.ec, self.oid = x509, hashes, serialization, ec, NameOID
        self.folder, self.days = folder, days
        folder.mkdir(parents=True, exist_ok=True)
        os.chmod(folder, 0o700)
        self.key = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "scancell cell CA")])
        now = dt.datetime.now(dt.UTC)
        self.cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
                     .public_key(self.key.public_key()).serial_number(x509.random_serial_number())
                     .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
                     .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                     .sign(self.key, hashes.SHA256()))
        self.path = folder / "ca.pem"
        self.path.write_bytes(self.cert.public_bytes(serialization.Encoding.PEM))

    def issue(self, name: str, hosts: tuple[str, ...] | list[str] = ()) -> tuple[Path, Path]:
        """(certificate, key) files for ``name`` (its common name), valid for ``hosts`` if a server."""
        x509 = self.x509
        key = self.ec.generate_private_key(self.ec.SECP256R1())
        now = dt.datetime.now(dt.UTC)
        b = (x509.CertificateBuilder()
             .subject_name(x509.Name([x509.NameAttribute(self.oid.COMMON_NAME, name)]))
             .issuer_name(self.cert.subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
             .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=self.days))
             .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True))
        if hosts:
            alt: list = []
            for h in hosts:
                try:
                    alt.append(x509.IPAddress(ipaddress.ip_address(h)))
                except ValueError:
                    alt.append(x509.DNSName(h))
            b = b.add_extension(x509.SubjectAlternativeName(alt), critical=False)
        cert = b.sign(self.key, self.hashes.SHA256())
        crt, kf = self.folder / f"{name}.pem", self.folder / f"{name}.key"
        crt.write_bytes(cert.public_bytes(self.ser.Encoding.PEM))
        write_private(kf, key.private_bytes(self.ser.Encoding.PEM, self.ser.PrivateFormat.PKCS8,
                                             self.ser.NoEncryption()))
        return crt, kf


@dataclass(frozen=True)
class Bundle:
    """Where the generated files are."""

    root: Path
    cell_ids: tuple[str, ...]
    listen: tuple[str, ...]
    connect: tuple[str, ...]
    tls: bool

    @property
    def router(self) -> Path:
        return self.root / "router.json5"

    def config(self, cell_id: str, role: str) -> Path:
        return self.root / cell_id / f"{role}.json5"

    def cell_file(self, cell_id: str) -> Path:
        return self.root / cell_id / "cell.yaml"

    def planner_key(self, cell_id: str) -> Path:
        return self.root / cell_id / "planner.key"

    def controller_key(self, cell_id: str) -> Path:
        return self.root / cell_id / "controller.key"

    def operator_key(self, cell_id: str, name: str) -> Path:
        return self.root / cell_id / f"operator-{name}.key"

    def console_accounts(self, cell_id: str) -> Path:
        return self.root / cell_id / "console_accounts.yaml"

    def console_passwords(self, cell_id: str) -> dict[str, str]:
        """The generated console password of each operator (from ``console-passwords.txt``)."""
        lines = (self.root / cell_id / "console-passwords.txt").read_text().splitlines()
        return dict(line.split(":", 1) for line in lines if ":" in line)


def _console_accounts(folder: Path, operators) -> None:
    """The console's accounts beside the cell file, one per operator with its key and a generated
    password (``console-passwords.txt``, owner-only: hand each operator theirs, then change it with
    ``scancell console-account``)."""
    from scancell.service.console.accounts import set_password

    lines = []
    for name in operators:
        password = secrets.token_urlsafe(12)
        set_password(folder / "console_accounts.yaml", name, password, f"operator-{name}.key")
        lines.append(f"{name}:{password}")
    if lines:
        write_private(folder / "console-passwords.txt", "\n".join(lines) + "\n")


def _endpoint_hosts(endpoints) -> list[str]:
    hosts = {"localhost", "127.0.0.1"}
    for ep in endpoints:
        host = ep.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")
        if host and host not in ("0.0.0.0", "::"):
            hosts.add(host)
    return sorted(hosts)


def _as_tls(endpoints) -> list[str]:
    return ["tls/" + ep.split("/", 1)[1] if ep.startswith("tcp/") else ep for ep in endpoints]


def init(out: Path | str, cells: list[tuple[dict, Path | None]], listen: list[str], connect: list[str],
         operators: list[str], tls: bool = False, hosts: tuple[str, ...] | list[str] = (), days: int = 365,
         passphrase: bytes | None = None) -> Bundle:
    """Generate the bundle for ``cells`` (each a cell document and the directory its relative paths
    are in). ``listen``: the router's endpoints; ``connect``: where the components reach it;
    ``passphrase``: encrypt the signing keys with it (each program then needs it to load its key)."""
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    write_private(out / SECRETS_MARKER, "the cell's secrets (scancell secure init): never served, never shared\n")
    if tls:
        listen, connect = _as_tls(listen), _as_tls(connect)
    ca = _CA(out / "tls", days) if tls else None
    users: list[str] = []
    cell_ids = []
    for doc, base in cells:
        doc = json.loads(json.dumps(doc))
        cell_id = doc["cell_id"]
        cell_ids.append(cell_id)
        folder = out / cell_id
        folder.mkdir(exist_ok=True)
        os.chmod(folder, 0o700)
        src = doc.get("workpiece", {}).get("source", "")
        if base is not None and not src.startswith("builtin:") and not Path(src).is_absolute():
            doc["workpiece"]["source"] = str((Path(base) / src).resolve())
        planner = SigningKey.generate(PLANNER_KEY_ID)
        planner.save(folder / "planner.key", passphrase)
        controller = SigningKey.generate(CONTROLLER_KEY_ID)
        controller.save(folder / "controller.key", passphrase)
        trust: dict = {"planner": planner.public_b64, "controller": controller.public_b64, "operators": {}}
        for name in operators:
            key = SigningKey.generate(OPERATOR_PREFIX + name)
            key.save(folder / f"operator-{name}.key", passphrase)
            trust["operators"][name] = key.public_b64
        doc["trust"] = trust
        _console_accounts(folder, operators)
        (folder / "cell.yaml").write_text("# generated by `scancell secure init`: the cell with its trust section\n"
                                          + yaml.safe_dump(doc, sort_keys=False))
        for role in ROLES:
            name = account(cell_id, role)
            password = secrets.token_urlsafe(24)
            users.append(f"{name}:{password}")
            conf: dict = {"mode": "client", "connect": {"endpoints": list(connect)},
                          "scouting": {"multicast": {"enabled": False}},
                          "transport": {"auth": {"usrpwd": {"user": name, "password": password}}}}
            if ca is not None:
                crt, kf = ca.issue(name)
                conf["transport"]["link"] = {"tls": {"root_ca_certificate": str(ca.path), "enable_mtls": True,
                                                     "connect_certificate": str(crt), "connect_private_key": str(kf)}}
            write_private(folder / f"{role}.json5", _json5(conf))
    write_private(out / "users.txt", "\n".join(users) + "\n")
    router: dict = {"mode": "router", "listen": {"endpoints": list(listen)},
                    "scouting": {"multicast": {"enabled": False}},
                    "transport": {"auth": {"usrpwd": {"dictionary_file": str((out / "users.txt").resolve())}},
                                  "unicast": dict(ROUTER_ACCEPT)},
                    "access_control": acl(cell_ids, tls)}
    if ca is not None:
        crt, kf = ca.issue("router", sorted(set(_endpoint_hosts(listen + connect)) | set(hosts)))
        router["transport"]["link"] = {"tls": {"root_ca_certificate": str(ca.path), "enable_mtls": True,
                                               "listen_certificate": str(crt), "listen_private_key": str(kf)}}
    write_private(out / "router.json5", _json5(router))
    return Bundle(out, tuple(cell_ids), tuple(listen), tuple(connect), tls)
