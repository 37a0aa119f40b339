"""Console accounts: scrypt hashes, the same answer for unknown names and wrong passwords, per-source back-off,
and the tie to the operator's signing key in a cell with keys."""
import stat

import pytest

from scancell.schemas.errors import PlanError
from scancell.schemas.signing import SigningKey, TrustStore
from scancell.service.console import accounts as acc


def test_hash_is_salted_and_checks(tmp_path):
    h1, h2 = acc.hash_password("correct horse"), acc.hash_password("correct horse")
    assert h1 != h2 and h1.startswith("scrypt:16384:8:1:")
    assert acc.check_password("correct horse", h1) and acc.check_password("correct horse", h2)
    assert not acc.check_password("correct hors", h1)
    for broken in ("", "scrypt:1:2", "md5:x:y:z:a:b", "scrypt:16384:8:1:!!:!!"):
        assert not acc.check_password("correct horse", broken)


def test_file_is_owner_only_and_holds_no_password(tmp_path):
    f = tmp_path / "accounts.yaml"
    acc.set_password(f, "alice", "alice-password")
    acc.set_password(f, "bob", "bob-password")
    acc.set_password(f, "alice", "alice-new-password")
    assert stat.S_IMODE(f.stat().st_mode) == 0o600
    assert "password\n" not in f.read_text() and "alice-new-password" not in f.read_text()
    a = acc.Accounts.load(f)
    assert sorted(a.by_name) == ["alice", "bob"]
    assert a.login("alice", "alice-new-password").name == "alice"
    with pytest.raises(PlanError) as e:
        a.login("alice", "alice-password")
    assert e.value.code.value == "UNAUTHORIZED"
    for bad in ("short", ""):
        with pytest.raises(PlanError):
            acc.set_password(f, "carol", bad)
    with pytest.raises(PlanError):
        acc.set_password(f, "../evil", "long enough password")


def test_unknown_name_and_wrong_password_read_the_same_and_never_lock_the_account(tmp_path):
    f = tmp_path / "accounts.yaml"
    acc.set_password(f, "alice", "alice-password")
    a = acc.Accounts.load(f)
    msgs = set()
    for name in ("alice", "mallory"):
        with pytest.raises(PlanError) as e:
            a.login(name, "guess", "source-a")
        msgs.add(e.value.message)
    assert len(msgs) == 1
    for _ in range(acc.THROTTLE_FREE + 3):
        with pytest.raises(PlanError):
            a.login("alice", "guess", "source-a")
    with pytest.raises(PlanError) as e:
        a.login("alice", "alice-password", "source-a")        # that source waits, even with the right password
    assert "too many failed logins from source-a" in e.value.message
    assert a.login("alice", "alice-password", "source-b").name == "alice"     # the account itself is not locked


def test_a_cell_with_keys_needs_each_operators_own_listed_key(tmp_path):
    alice, bob = SigningKey.generate("operator:alice"), SigningKey.generate("operator:bob")
    alice.save(tmp_path / "alice.key")
    bob.save(tmp_path / "bob.key")
    trust = TrustStore(SigningKey.generate("planner").public_b64, {"alice": alice.public_b64})
    f = tmp_path / "accounts.yaml"
    acc.set_password(f, "alice", "alice-password", "alice.key")
    a = acc.Accounts.load(f, trust)
    assert a.by_name["alice"].signer.public_b64 == alice.public_b64
    cases = [("alice", "bob.key", "is operator:bob's key"),           # someone else's key
             ("bob", "bob.key", "not a key the cell lists"),           # an operator the cell does not know
             ("alice", None, None)]
    for name, key, what in cases:
        g = tmp_path / f"case-{name}-{key}.yaml"
        acc.set_password(g, name, "some-password", key)
        if key is None:                                                # no key in a cell that signs
            with pytest.raises(PlanError) as e:
                acc.Accounts.load(g, trust)
            assert e.value.details["field"].endswith("signing_key")
            continue
        with pytest.raises(PlanError) as e:
            acc.Accounts.load(g, trust)
        assert what in e.value.message and e.value.details["field"].endswith("signing_key")
    (tmp_path / "empty.yaml").write_text("accounts: {}\n")
    with pytest.raises(PlanError):
        acc.Accounts.load(tmp_path / "empty.yaml")
    (tmp_path / "plain.yaml").write_text("accounts:\n  eve: {password: hunter2}\n")
    with pytest.raises(PlanError) as e:
        acc.Accounts.load(tmp_path / "plain.yaml")
    assert "scrypt hash" in e.value.message
