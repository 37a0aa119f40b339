"""Every schema of the project (those a recording embeds above all) keeps to what Foxglove's
JSON-Schema channel parser accepts: a definite (single, non-null) ``type`` on every field, typed
array items, no type unions; and every one stays a valid 2020-12 schema."""
import json
from pathlib import Path

import jsonschema
import pytest

from scancell.schemas.keys import CHANNELS

SCHEMAS = Path(__file__).resolve().parents[2] / "schemas"
RECORDED = sorted({c.schema for c in CHANNELS})
ALL = sorted(p.name.removesuffix(".schema.json") for p in SCHEMAS.glob("*.schema.json"))


def problems(node: dict, path: str = "") -> list[str]:
    out = []
    t = node.get("type")
    if not isinstance(t, str):
        out.append(f"{path or '(root)'}: type {t!r} (a single type is required)")
    elif t == "null":
        out.append(f"{path}: null type")
    if t == "array":
        items = node.get("items")
        if not isinstance(items, dict):
            out.append(f"{path}: array without typed items")
        else:
            out += problems(items, path + "[]")
    for k, v in (node.get("properties") or {}).items():
        out += problems(v, f"{path}.{k}" if path else k)
    extra = node.get("additionalProperties")
    if isinstance(extra, dict):
        out += problems(extra, path + "{*}")
    return out


def test_the_recorded_channels_are_the_contract_s_messages():
    assert {"plan_result", "pareto_front", "joint_trajectory", "joint_state", "robot_status", "point_cloud",
            "frame_transform", "selection_ack", "selection_refusal", "scan_quality"} <= set(RECORDED)


@pytest.mark.parametrize("name", ALL)
def test_every_schema_has_a_definite_type_everywhere(name):
    doc = json.loads((SCHEMAS / f"{name}.schema.json").read_text())
    jsonschema.Draft202012Validator.check_schema(doc)
    assert problems(doc) == []


def test_the_checker_finds_what_the_loader_rejects():
    assert problems({"type": "object", "properties": {"a": {"type": ["string", "null"]}, "b": {"enum": [1]},
                                                      "c": {"type": "array"}}}) == [
        "a: type ['string', 'null'] (a single type is required)", "b: type None (a single type is required)",
        "c: array without typed items"]
