"""Signatures of the contract's messages: what verifies, and every way one does not."""
import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scancell.schemas.messages import FrontCandidate, ParetoFront, Selection
from scancell.schemas.signing import Role, SigningKey, TrustStore, Verdict, canonical
from scancell.schemas.wire import loads

PLANNER = SigningKey.generate("planner")
ALICE = SigningKey.generate("operator:alice")
MALLORY = SigningKey.generate("operator:mallory")
TRUST = TrustStore.of({"planner": PLANNER.public_b64, "operators": {"alice": ALICE.public_b64}})


def front(**kw):
    return ParetoFront("t1", 1, ("time_s", "jerk_deg_s3", "energy_j"), 0, (FrontCandidate(0, 12.0, 30.0, 40.0, 0.02),),
                       **kw)


def test_a_signed_message_verifies_after_the_wire_and_names_its_signer():
    msg, check = ParetoFront.from_wire_signed(front().to_wire(signer=PLANNER), TRUST, Role.PLANNER)
    assert check.ok and check.signer == "planner" and msg.signature["key_id"] == "planner"
    sel, check = Selection.from_wire_signed(Selection("t1", 2, operator="alice").to_wire(signer=ALICE), TRUST,
                                            Role.OPERATOR)
    assert check.ok and check.signer == "alice" and sel.candidate == 2


def test_every_way_a_signature_fails_has_its_verdict():
    doc = loads(front().to_wire(signer=PLANNER))
    tampered = {**doc, "recommended": 1}
    assert TRUST.verify(tampered, Role.PLANNER).verdict is Verdict.FORGED
    assert TRUST.verify({k: v for k, v in doc.items() if k != "signature"}, Role.PLANNER).verdict is Verdict.UNSIGNED
    assert TRUST.verify(doc, Role.OPERATOR).verdict is Verdict.WRONG_ROLE
    assert TRUST.verify(MALLORY.sign(doc), Role.OPERATOR).verdict is Verdict.UNKNOWN_KEY
    # a key that claims the planner's id but is not the planner's key
    impostor = SigningKey.generate("planner")
    assert TRUST.verify(impostor.sign(doc), Role.PLANNER).verdict is Verdict.FORGED
    for bad in ({"alg": "rsa", "key_id": "planner", "value": "x"}, {"key_id": 3}, "text"):
        assert TRUST.verify({**doc, "signature": bad}, Role.PLANNER).verdict in (Verdict.FORGED, Verdict.UNSIGNED)


def test_the_canonical_form_ignores_key_order_and_the_signature_itself():
    a = {"b": [1, 2.5, {"y": None, "x": "é"}], "a": True}
    b = json.loads(json.dumps(dict(reversed(list(a.items())))))
    assert canonical(a) == canonical(b) == canonical({**a, "signature": {"anything": 1}})


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.integers(0, 10**6), st.floats(-1e6, 1e6, allow_nan=False), st.text(max_size=20))
def test_any_change_of_a_signed_value_is_detected(index, number, text):
    doc = loads(Selection("t1", 3, operator="alice").to_wire(signer=ALICE))
    assert TRUST.verify(doc, Role.OPERATOR).ok
    for key, value in (("candidate", index), ("task_id", text), ("extra", number)):
        changed = {**doc, key: value}
        if changed != doc:
            assert TRUST.verify(changed, Role.OPERATOR).verdict is Verdict.FORGED


def test_keys_round_trip_through_their_files(tmp_path):
    path = tmp_path / "k.key"
    ALICE.save(path)
    assert path.stat().st_mode & 0o777 == 0o600
    again = SigningKey.load(path)
    assert again.key_id == "operator:alice" and again.public_b64 == ALICE.public_b64
    (tmp_path / "bad.key").write_text("not a key\n")
    with pytest.raises(ValueError):
        SigningKey.load(tmp_path / "bad.key")


def test_an_open_cell_verifies_nothing_but_says_so():
    open_cell = TrustStore.of(None)
    assert not open_cell.enabled
    assert open_cell.verify(loads(front().to_wire(signer=PLANNER)), Role.PLANNER).verdict is Verdict.UNKNOWN_KEY


def test_an_encrypted_key_needs_its_passphrase(tmp_path, monkeypatch):
    from scancell.schemas.signing import PASSPHRASE_ENV

    monkeypatch.delenv(PASSPHRASE_ENV, raising=False)
    f = tmp_path / "k.key"
    ALICE.save(f, b"correct horse battery")
    text = f.read_text()
    assert "ENCRYPTED PRIVATE KEY" in text and "BEGIN PRIVATE KEY" not in text
    assert f.stat().st_mode & 0o077 == 0
    with pytest.raises(ValueError, match=f"is encrypted: give its passphrase in {PASSPHRASE_ENV}"):
        SigningKey.load(f)
    with pytest.raises(ValueError, match="wrong passphrase"):
        SigningKey.load(f, b"wrong")
    assert SigningKey.load(f, b"correct horse battery").public_b64 == ALICE.public_b64
    monkeypatch.setenv(PASSPHRASE_ENV, "correct horse battery")
    assert SigningKey.load(f).key_id == "operator:alice"


def test_a_passphrase_comes_from_a_file_descriptor(tmp_path):
    import os

    from scancell.schemas.signing import passphrase_from

    r, w = os.pipe()
    os.write(w, b"from a pipe\n")
    os.close(w)
    try:
        assert passphrase_from(r) == b"from a pipe"
    finally:
        os.close(r)


def test_each_key_signs_its_role_only():
    controller = SigningKey.generate("controller")
    trust = TrustStore.of({"planner": PLANNER.public_b64, "controller": controller.public_b64,
                           "operators": {"alice": ALICE.public_b64}})
    task = controller.sign({"task_id": "t"})
    assert trust.has_controller and trust.verify(task, Role.CONTROLLER).ok
    assert trust.verify(task, Role.PLANNER).verdict is Verdict.WRONG_ROLE
    assert trust.verify(PLANNER.sign({"task_id": "t"}), Role.CONTROLLER).verdict is Verdict.WRONG_ROLE
    stop = ALICE.sign({"stamp_ns": 1})
    assert trust.verify_any(stop, (Role.OPERATOR, Role.CONTROLLER)).signer == "alice"
    assert trust.verify_any(controller.sign({"stamp_ns": 1}), (Role.OPERATOR, Role.CONTROLLER)).ok
    assert trust.verify_any(PLANNER.sign({"stamp_ns": 1}), (Role.OPERATOR, Role.CONTROLLER)).verdict \
        is Verdict.WRONG_ROLE
    assert not TrustStore.of({"planner": PLANNER.public_b64}).has_controller


def test_a_bound_selection_names_its_result_and_expires():
    from scancell.schemas.signing import digest

    result = {"task_id": "t1", "candidates": [1, 2], "signature": {"alg": "ed25519", "key_id": "planner", "value": "x"}}
    a = Selection.bound("t1", result, candidate=1, operator="alice", lifetime_s=30, now=10**18)
    b = Selection.bound("t1", {**result, "signature": None}, candidate=1, operator="alice", lifetime_s=30, now=10**18)
    # the signature is no part of it
    assert a.result_digest == b.result_digest == digest(result) and a.nonce != b.nonce
    assert a.expires_ns == 10**18 + 30 * 10**9 and len(a.nonce) >= 16
    Selection.from_wire(a.to_wire(signer=ALICE))
    assert Selection.bound("t1", None, policy="knee").result_digest is None
