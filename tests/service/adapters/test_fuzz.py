"""Hostile input, seeded: 2,000 payloads on planner/plan and planner/select of a real service on
loopback (nesting, sizes, types, Unicode, numbers at float limits, mutations of a valid task); every
answer is a contract error other than INTERNAL, and the service plans a valid task afterwards."""
import copy
import json

import numpy as np
import pytest
import zenoh

from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import wait_alive, zenoh_config
from scancell.service.adapters.zenoh_service import PlannerService
from tests.helpers import free_port, paper_task

N_PAYLOADS = 2000
NUMBERS = [0, -0.0, 1, -1, 2**53, -(2**63), 2**63 - 1, 10**19 - 1, 1e308, -1e308, 5e-324, 1e-300, 1e-9, 3600.0,
           3600.0001, 0.5, 255, 65536]
TEXTS = ["", " ", "a" * 65, "a" * 100_000, "é", "😀" * 50, "\u0000", "\x7f", "\ud800", "../../etc/passwd",
         "<script>alert(1)</script>", "knee", "min_time", "operator", "cell1", "𝔘𝔫𝔦𝔠𝔬𝔡𝔢", "\u202e"]


def _value(rng, depth=0):
    kind = rng.integers(0, 8 if depth < 3 else 5)
    if kind == 0:
        return None
    if kind == 1:
        return bool(rng.integers(0, 2))
    if kind == 2:
        return NUMBERS[rng.integers(0, len(NUMBERS))]
    if kind == 3:
        return float(rng.normal() * 10.0 ** rng.integers(-5, 6))
    if kind == 4:
        return TEXTS[rng.integers(0, len(TEXTS))]
    if kind == 5:
        return [_value(rng, depth + 1) for _ in range(rng.integers(0, 8))]
    if kind == 6:
        return {TEXTS[rng.integers(0, len(TEXTS))][:20] or "k": _value(rng, depth + 1)
                for _ in range(rng.integers(0, 5))}
    return [[_value(rng, depth + 1)] * 6 for _ in range(rng.integers(1, 14))]


def _mutate(rng, doc):
    """One field of the document, at any depth, replaced by a hostile value (or removed)."""
    doc = copy.deepcopy(doc)
    node = doc
    for _ in range(int(rng.integers(1, 4))):
        keys = list(node.keys()) if isinstance(node, dict) else list(range(len(node))) if isinstance(node, list) else []
        if not keys:
            break
        k = keys[int(rng.integers(0, len(keys)))]
        if isinstance(node[k], (dict, list)) and node[k] and rng.random() < 0.6:
            node = node[k]
            continue
        if isinstance(node, dict) and rng.random() < 0.15:
            del node[k]
        else:
            node[k] = _value(rng)
        break
    return doc


def _payload(rng, base_plan, base_select) -> tuple[str, bytes]:
    key = "plan" if rng.random() < 0.5 else "select"
    r = rng.random()
    if r < 0.45:
        doc = _mutate(rng, base_plan if key == "plan" else base_select)
        if key == "plan" and isinstance(doc, dict):
            doc["task_id"] = f"fuzz-{rng.integers(0, 10**9)}"
            doc["deadline_s"] = 0.01                      # a mutation that still plans ends at once
        return key, json.dumps(doc).encode()
    if r < 0.65:
        return key, json.dumps(_value(rng)).encode()
    if r < 0.75:
        depth = int(rng.integers(20, 3000))
        opener, closer = ("[", "]") if rng.random() < 0.5 else ('{"a":', "}")
        return key, (opener * depth + "1" + closer * depth).encode()
    if r < 0.85:
        raw = bytes(rng.integers(0, 256, int(rng.integers(0, 3000)), dtype=np.uint8))
        return key, raw
    if r < 0.92:
        return key, (b'{"task_id": "x", "n": ' + b"9" * int(rng.integers(20, 5000)) + b"}")
    return key, json.dumps({"task_id": "big", "pad": "x" * int(rng.integers(1 << 19, 1 << 21))}).encode()


@pytest.mark.slow
def test_2000_hostile_payloads_get_contract_errors_never_internal(cell):
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = zenoh.open(zenoh_config(listen=[ep]))
    svc = PlannerService(cell, a, workers=2, queue=2, start_from="task")
    s = zenoh.open(zenoh_config(connect=[ep]))
    client = PlannerClient(s)
    rng = np.random.default_rng(20261221)
    base_plan = paper_task("fuzz-base")
    base_select = {"task_id": "fuzz-base", "candidate": 0, "operator": "eve"}
    codes: dict[str, int] = {}
    try:
        wait_alive(s, "cell1", {"planner"}, 60)
        for i in range(N_PAYLOADS):
            key, raw = _payload(rng, base_plan, base_select)
            replies = list(s.get(f"scancell/cell1/planner/{key}", payload=raw, timeout=60))
            assert replies, (i, key, raw[:200])
            for rep in replies:
                if rep.ok is not None:
                    codes["ok"] = codes.get("ok", 0) + 1
                    continue
                doc = json.loads(rep.err.payload.to_bytes())
                codes[doc["code"]] = codes.get(doc["code"], 0) + 1
                assert doc["code"] != "INTERNAL", (i, key, raw[:300], doc)
                assert doc["message"]
        ok, result = client.plan(json.dumps(paper_task("after-fuzz")).encode(), 300)
        assert ok, result
    finally:
        svc.close(5.0)
        s.close()
        a.close()
    assert sum(codes.values()) >= N_PAYLOADS and codes.get("INVALID_REQUEST", 0) > N_PAYLOADS / 2, codes
