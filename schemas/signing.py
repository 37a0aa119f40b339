"""End-to-end authenticity of the contract's messages (DESIGN §7), independent of the network.

The planner signs what it publishes (results, fronts, selection acks, trajectories, errors), an
operator signs a selection or a stop, and the cell controller signs its tasks and stops, with Ed25519
keys; the public keys are the cell file's ``trust`` section. Each key signs only its role's messages,
so no single stolen key moves the arm: the robot runs a trajectory only when the planner signed it
*and* an operator signed its selection, or the controller signed a task that asked for an automatic
one. A
signature covers the message's canonical JSON without its ``signature`` field (keys sorted, no
spaces, UTF-8, finite numbers), so it survives any re-encoding that keeps the values. Pure: no
transport; the consumers (robot, planner, client, audit) decide what a verdict means for them.
"""
from __future__ import annotations

import base64
import hashlib
import json
import os
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

ALG = "ed25519"
PLANNER_KEY_ID = "planner"
CONTROLLER_KEY_ID = "controller"
OPERATOR_PREFIX = "operator:"
# where a passphrase-encrypted key's passphrase comes from when none is passed (an fd is the CLI's
# --passphrase-fd): never a command-line argument, which other users can read in the process list
PASSPHRASE_ENV = "SCANCELL_KEY_PASSPHRASE"


class Role(str, Enum):
    PLANNER = "planner"
    OPERATOR = "operator"
    CONTROLLER = "controller"


class Verdict(str, Enum):
    VALID = "valid"
    UNSIGNED = "unsigned"
    UNKNOWN_KEY = "unknown_key"      # signed with a key the cell does not list
    WRONG_ROLE = "wrong_role"        # a listed key, but not one of the role that must sign this message
    FORGED = "forged"                # the signature does not match the content for the key it names


def canonical(doc: dict) -> bytes:
    """The bytes a signature covers: the document without ``signature``, canonical JSON."""
    body = {k: v for k, v in doc.items() if k != "signature"}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode()


def _b64(raw: bytes) -> str:
    return base64.b64encode(raw).decode("ascii")


def digest(doc: dict) -> str:
    """sha256 (hex) of what a signature over ``doc`` covers: binds a message to another one (a
    selection to the signed result it chooses from) without carrying it."""
    return hashlib.sha256(canonical(doc)).hexdigest()


def passphrase_from(fd: int | None = None) -> bytes | None:
    """A key passphrase from a file descriptor (read to its end, one trailing newline dropped) or,
    without one, from the environment variable ``SCANCELL_KEY_PASSPHRASE``; None when neither is given."""
    if fd is not None:
        with os.fdopen(fd, "rb", closefd=False) as f:
            raw = f.read()
        return raw[:-1] if raw.endswith(b"\n") else raw
    env = os.environ.get(PASSPHRASE_ENV)
    return None if env is None else env.encode()


def public_key(text: str) -> Ed25519PublicKey:
    """A raw 32-byte Ed25519 public key from its base64 text (the cell file's form)."""
    raw = base64.b64decode(text, validate=True)
    if len(raw) != 32:
        raise ValueError(f"an Ed25519 public key is 32 bytes, this one is {len(raw)}")
    return Ed25519PublicKey.from_public_bytes(raw)


@dataclass(frozen=True)
class SigningKey:
    """A private key and the id the trust section knows it by (``planner`` or ``operator:<name>``)."""

    key_id: str
    private: Ed25519PrivateKey

    @staticmethod
    def generate(key_id: str) -> SigningKey:
        return SigningKey(key_id, Ed25519PrivateKey.generate())

    @staticmethod
    def load(path: str | Path, passphrase: bytes | None = None) -> SigningKey:
        """A PEM private key (PKCS#8, plain or passphrase-encrypted); its key id is in the file's first
        line (``# key_id: ...``). An encrypted key without ``passphrase`` takes the one in
        ``SCANCELL_KEY_PASSPHRASE``."""
        text = Path(path).read_bytes()
        first = text.split(b"\n", 1)[0].decode("utf-8", "replace")
        if not first.startswith("# key_id: "):
            raise ValueError(f"{path}: the first line must be '# key_id: <id>' (written by `scancell secure init`)")
        pem = text.split(b"\n", 1)[1]
        encrypted = b"ENCRYPTED PRIVATE KEY" in pem
        if encrypted and passphrase is None:
            passphrase = passphrase_from()
            if passphrase is None:
                raise ValueError(f"{path} is encrypted: give its passphrase in {PASSPHRASE_ENV} or with "
                                 "--passphrase-fd N")
        try:
            key = serialization.load_pem_private_key(pem, password=passphrase if encrypted else None)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{path}: cannot read the key ({'wrong passphrase?' if encrypted else exc})") from None
        if not isinstance(key, Ed25519PrivateKey):
            raise ValueError(f"{path}: not an Ed25519 private key")
        return SigningKey(first[len("# key_id: "):].strip(), key)

    def save(self, path: str | Path, passphrase: bytes | None = None) -> None:
        """Owner-only PEM file with the key id on its first line; PKCS#8 encrypted with ``passphrase``
        (scrypt and AES-256 as ``cryptography`` chooses) when one is given."""
        enc = serialization.BestAvailableEncryption(passphrase) if passphrase else serialization.NoEncryption()
        pem = self.private.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, enc)
        path = Path(path)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.fchmod(fd, 0o600)                  # an existing file keeps its mode through O_CREAT: set it
        with os.fdopen(fd, "wb") as f:
            f.write(f"# key_id: {self.key_id}\n".encode() + pem)

    @property
    def public_b64(self) -> str:
        return _b64(self.private.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw))

    def sign(self, doc: dict) -> dict:
        """The document with its ``signature`` (any previous one replaced)."""
        value = self.private.sign(canonical(doc))
        return {**{k: v for k, v in doc.items() if k != "signature"},
                "signature": {"alg": ALG, "key_id": self.key_id, "value": _b64(value)}}


@dataclass(frozen=True)
class Check:
    """What a verification found: the verdict, and for a valid one who signed (the operator's name)."""

    verdict: Verdict
    key_id: str | None = None
    signer: str | None = None
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.verdict is Verdict.VALID

    def to_dict(self) -> dict:
        return {"verdict": self.verdict.value, "key_id": self.key_id, "signer": self.signer, "detail": self.detail}


class TrustStore:
    """The public keys of a cell (its ``trust`` section): the planner's, the controller's and each operator's.

    ``enabled`` is False for a cell without a trust section (an open development cell): consumers
    then act on unsigned messages and the audit reports them as unsigned.
    """

    def __init__(self, planner: str | None = None, operators: dict[str, str] | None = None,
                 controller: str | None = None):
        self._keys: dict[str, tuple[Role, str, Ed25519PublicKey]] = {}
        if planner:
            self._keys[PLANNER_KEY_ID] = (Role.PLANNER, PLANNER_KEY_ID, public_key(planner))
        if controller:
            self._keys[CONTROLLER_KEY_ID] = (Role.CONTROLLER, CONTROLLER_KEY_ID, public_key(controller))
        for name, text in (operators or {}).items():
            self._keys[OPERATOR_PREFIX + name] = (Role.OPERATOR, name, public_key(text))

    @staticmethod
    def of(trust: dict | None) -> TrustStore:
        """From a cell file's ``trust`` section (``{planner: b64, controller: b64, operators: {name: b64}}``)
        or None."""
        trust = trust or {}
        return TrustStore(trust.get("planner"), dict(trust.get("operators") or {}), trust.get("controller"))

    @property
    def enabled(self) -> bool:
        return bool(self._keys)

    @property
    def operators(self) -> list[str]:
        return sorted(name for role, name, _ in self._keys.values() if role is Role.OPERATOR)

    @property
    def has_controller(self) -> bool:
        """Whether the cell's controller has a key (then its tasks must be signed with it)."""
        return CONTROLLER_KEY_ID in self._keys

    def verify_any(self, doc: object, roles: tuple[Role, ...]) -> Check:
        """Whether ``doc`` carries a valid signature by a key of one of ``roles`` (a stop: an operator's
        or the controller's); the verdict for the first role when none fits."""
        first = None
        for role in roles:
            check = self.verify(doc, role)
            if check.ok or check.verdict is not Verdict.WRONG_ROLE:
                return check
            first = first or check
        assert first is not None
        return first

    def verify(self, doc: object, role: Role) -> Check:
        """Whether ``doc`` carries a valid signature by a key of ``role``."""
        sig = doc.get("signature") if isinstance(doc, dict) else None
        if not isinstance(doc, dict) or not isinstance(sig, dict):
            return Check(Verdict.UNSIGNED, detail="no signature")
        key_id, value = sig.get("key_id"), sig.get("value")
        if not isinstance(key_id, str) or not isinstance(value, str) or sig.get("alg") != ALG:
            return Check(Verdict.FORGED, key_id if isinstance(key_id, str) else None,
                         detail="malformed signature (alg, key_id, value)")
        entry = self._keys.get(key_id)
        if entry is None:
            return Check(Verdict.UNKNOWN_KEY, key_id, detail=f"key '{key_id}' is not in the cell's trust section")
        key_role, name, key = entry
        if key_role is not role:
            return Check(Verdict.WRONG_ROLE, key_id, name, f"key '{key_id}' is a {key_role.value} key; "
                                                           f"this message must be signed by the {role.value}")
        try:
            key.verify(base64.b64decode(value, validate=True), canonical(doc))
        except (InvalidSignature, ValueError):
            return Check(Verdict.FORGED, key_id, detail=f"the signature does not match the content for key '{key_id}'")
        except TypeError:
            return Check(Verdict.FORGED, key_id, detail="the content cannot be put in canonical form")
        return Check(Verdict.VALID, key_id, name)
