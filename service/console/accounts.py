"""Local operator accounts of the console: a YAML file beside the cell file.

.. code-block:: yaml

    accounts:
      alice:
        password: "scrypt:16384:8:1:<salt, base64>:<hash, base64>"
        signing_key: operator-alice.key      # relative to this file

A password is kept only as its scrypt hash (``hashlib.scrypt``, salted per account). In a cell with
a ``trust`` section an account names the operator's Ed25519 key (from ``scancell secure init``), so
the selection the console sends for a logged-in operator is signed by that operator and the
planner, the robot and the audit see who chose; the key's owner must be the account's name.
"""
from __future__ import annotations

import base64
import hashlib
import hmac
import secrets
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.signing import OPERATOR_PREFIX, Role, SigningKey, TrustStore

SCRYPT_N, SCRYPT_R, SCRYPT_P = 1 << 14, 8, 1
MIN_PASSWORD = 8
# Failed logins slow down the source they come from, never the account: an attacker elsewhere cannot
# lock the operator out. After THROTTLE_FREE failures in a row from one source (its address) it waits
# THROTTLE_BASE_S before its next try, twice as long after each further failure, at most THROTTLE_MAX_S;
# a try while it must wait is refused without looking at the password; a success clears the source.
THROTTLE_FREE = 3
THROTTLE_BASE_S = 1.0
THROTTLE_MAX_S = 60.0
THROTTLE_SOURCES = 10_000     # sources remembered at most (the oldest forgotten first)


def hash_password(password: str, salt: bytes | None = None) -> str:
    """``scrypt:N:r:p:salt:hash`` of a password (random 16-byte salt unless given)."""
    salt = secrets.token_bytes(16) if salt is None else salt
    dk = hashlib.scrypt(password.encode(), salt=salt, n=SCRYPT_N, r=SCRYPT_R, p=SCRYPT_P, dklen=32)
    return f"scrypt:{SCRYPT_N}:{SCRYPT_R}:{SCRYPT_P}:{base64.b64encode(salt).decode()}:{base64.b64encode(dk).decode()}"


def check_password(password: str, stored: str) -> bool:
    """Whether ``password`` matches a ``hash_password`` string (constant-time comparison)."""
    try:
        kind, n, r, p, salt, dk = stored.split(":")
        if kind != "scrypt":
            return False
        want = base64.b64decode(dk)
        got = hashlib.scrypt(password.encode(), salt=base64.b64decode(salt), n=int(n), r=int(r), p=int(p),
                             dklen=len(want))
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(got, want)


@dataclass(frozen=True)
class Account:
    name: str
    password_hash: str
    signer: SigningKey | None


class Accounts:
    """The accounts file, loaded once; ``login`` checks a password and throttles the source of
    failed logins (exponential back-off per source, see ``THROTTLE_*``)."""

    def __init__(self, accounts: dict[str, Account], path: Path | None = None):
        self.by_name, self.path = dict(accounts), path
        self._failures: dict[str, tuple[int, float]] = {}
        self._lock = threading.Lock()

    @staticmethod
    def load(path: Path | str, trust: TrustStore | None = None) -> Accounts:
        """Read and check the file: every account has a password hash; in a cell with keys each has
        the signing key of the operator of its name, listed in the cell's trust section."""
        path = Path(path)
        try:
            doc = yaml.safe_load(path.read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise PlanError(ErrorCode.INVALID_REQUEST, f"cannot read the console accounts {path}: {exc}",
                            {"field": "--accounts"}) from exc
        entries = doc.get("accounts") if isinstance(doc, dict) else None
        if not isinstance(entries, dict) or not entries:
            raise PlanError(ErrorCode.INVALID_REQUEST, f"{path}: no accounts; add one with "
                            "`scancell console-account FILE NAME`", {"field": "accounts"})
        out = {}
        for name, e in entries.items():
            where = f"accounts.{name}"
            if not isinstance(e, dict) or not str(e.get("password", "")).startswith("scrypt:"):
                raise PlanError(ErrorCode.INVALID_REQUEST, f"{path}: {where}.password must be a scrypt hash "
                                "(set it with `scancell console-account`)", {"field": f"{where}.password"})
            signer = None
            if e.get("signing_key"):
                kf = Path(e["signing_key"])
                kf = kf if kf.is_absolute() else path.parent / kf
                try:
                    signer = SigningKey.load(kf)
                except (OSError, ValueError) as exc:
                    raise PlanError(ErrorCode.INVALID_REQUEST, f"{path}: {where}.signing_key: cannot load {kf}: {exc}",
                                    {"field": f"{where}.signing_key"}) from exc
                if signer.key_id != OPERATOR_PREFIX + str(name):
                    raise PlanError(ErrorCode.INVALID_REQUEST, f"{path}: {where}.signing_key is {signer.key_id}'s key, "
                                    f"not operator {name}'s", {"field": f"{where}.signing_key"})
            if trust is not None and trust.enabled:
                if signer is None:
                    raise PlanError(ErrorCode.INVALID_REQUEST, f"{path}: {where}: the cell signs selections; give "
                                    "the operator's signing_key", {"field": f"{where}.signing_key"})
                check = trust.verify(signer.sign({"probe": str(name)}), Role.OPERATOR)
                if not check.ok or check.signer != str(name):
                    raise PlanError(ErrorCode.INVALID_REQUEST, f"{path}: {where}.signing_key is not a key the cell "
                                    f"lists for operator {name} ({check.detail})", {"field": f"{where}.signing_key"})
            out[str(name)] = Account(str(name), str(e["password"]), signer)
        return Accounts(out, path)

    def login(self, name: str, password: str, source: str = "local") -> Account:
        """The account, or UNAUTHORIZED (the same message for an unknown name and a wrong password).
        ``source`` is where the try comes from (the client's address): only that source is slowed."""
        now = time.monotonic()
        with self._lock:
            n, until = self._failures.get(source, (0, 0.0))
            if now < until:
                wait = until - now
                raise PlanError(ErrorCode.UNAUTHORIZED, f"too many failed logins from {source}: try again in "
                                f"{max(1, round(wait))} s", {"field": "password", "retry_after_s": round(wait, 3)})
        acc = self.by_name.get(name)
        ok = check_password(password, acc.password_hash if acc else _DUMMY)
        with self._lock:
            if acc is None or not ok:
                n, _ = self._failures.pop(source, (0, 0.0))
                n += 1
                wait = 0.0 if n < THROTTLE_FREE else min(THROTTLE_MAX_S, THROTTLE_BASE_S * 2.0 ** (n - THROTTLE_FREE))
                self._failures[source] = (n, time.monotonic() + wait)
                while len(self._failures) > THROTTLE_SOURCES:
                    self._failures.pop(next(iter(self._failures)))
                raise PlanError(ErrorCode.UNAUTHORIZED, "wrong operator name or password", {"field": "password"})
            self._failures.pop(source, None)
        assert acc is not None
        return acc


_DUMMY = hash_password("not an account", b"0" * 16)      # an unknown name costs as much as a known one


def set_password(path: Path | str, name: str, password: str, signing_key: str | None = None) -> None:
    """Add or update an account in the file (created owner-only if missing)."""
    if len(password) < MIN_PASSWORD:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"the password must have at least {MIN_PASSWORD} characters",
                        {"field": "password"})
    if not name or not all(c.isalnum() or c in "-_." for c in name):
        raise PlanError(ErrorCode.INVALID_REQUEST, "an operator name is letters, digits, '-', '_' or '.'",
                        {"field": "name"})
    path = Path(path)
    doc = (yaml.safe_load(path.read_text()) or {}) if path.exists() else {}
    entries = doc.setdefault("accounts", {})
    entry = dict(entries.get(name) or {})
    entry["password"] = hash_password(password)
    if signing_key is not None:
        entry["signing_key"] = signing_key
    entries[name] = entry
    text = "# scancell console accounts (`scancell console-account`): scrypt password hashes\n" + \
        yaml.safe_dump(doc, sort_keys=False)
    from scancell.service.security import write_private

    write_private(path, text)

