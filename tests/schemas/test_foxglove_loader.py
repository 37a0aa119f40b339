"""Every schema a recording embeds keeps to what the Foxglove-family JSON-Schema channel parser
(``parseJsonSchema`` of Lichtblick's and Foxglove's ``mcap-support``) accepts, rule for rule as that
parser reads: every object has ``properties``; every field has one definite type (boolean, string
(plain or base64), number, integer, object, array); array items are scalars or objects, never
arrays; ``oneOf`` only as numeric constants. The parser is not on npm (Lichtblick keeps it inside its
app), so the rules are written here from its source; every schema also stays valid 2020-12."""
import json
from pathlib import Path

import jsonschema
import pytest

from scancell.schemas.keys import CHANNELS

SCHEMAS = Path(__file__).resolve().parents[2] / "schemas"
RECORDED = sorted({c.schema for c in CHANNELS} | {"error"})
ALL = sorted(p.name.removesuffix(".schema.json") for p in SCHEMAS.glob("*.schema.json"))
SCALARS = ("boolean", "number", "integer")


def problems(node: dict, path: str = "") -> list[str]:
    """What the parser throws on, per field (an empty list: it parses)."""
    where = path or "(root)"
    if node.get("type") != "object":
        return [f"{where}: type {node.get('type')!r} where an object is required"]
    if not isinstance(node.get("properties"), dict):
        return [f"{where}: an object without properties"]
    out = []
    for name, f in node["properties"].items():
        p = f"{path}.{name}" if path else name
        if isinstance(f.get("oneOf"), list):
            if not all(isinstance(a, dict) and type(a.get("const")) in (int, float) for a in f["oneOf"]):
                out.append(f"{p}: oneOf alternatives must have number values")
            continue
        t = f.get("type")
        if t in SCALARS:
            continue
        if t == "string":
            if f.get("contentEncoding") not in (None, "base64"):
                out.append(f"{p}: contentEncoding {f['contentEncoding']!r}")
        elif t == "object":
            out += problems(f, p)
        elif t == "array":
            items = f.get("items") if isinstance(f.get("items"), dict) else {}
            ti = items.get("type")
            if ti == "object":
                out += problems(items, p + "[]")
            elif ti == "string" and items.get("contentEncoding") is not None:
                out.append(f"{p}[]: contentEncoding on array items")
            elif ti not in (*SCALARS, "string"):
                out.append(f"{p}[]: items of type {ti!r}")
        else:
            out.append(f"{p}: type {t!r}")
    return out


def test_the_recorded_channels_are_the_contract_s_messages():
    assert {"plan_result", "pareto_front", "joint_trajectory", "joint_state", "robot_status", "point_cloud",
            "frame_transform", "selection_ack", "selection_refusal", "scan_quality"} <= set(RECORDED)


@pytest.mark.parametrize("name", ALL)
def test_every_schema_is_valid_2020_12(name):
    jsonschema.Draft202012Validator.check_schema(json.loads((SCHEMAS / f"{name}.schema.json").read_text()))


@pytest.mark.parametrize("name", RECORDED)
def test_every_recorded_schema_parses_as_foxglove_and_lichtblick_read_it(name):
    assert problems(json.loads((SCHEMAS / f"{name}.schema.json").read_text())) == []


def test_the_checker_finds_what_the_loader_rejects():
    assert problems({"type": "object", "properties": {
        "a": {"type": ["string", "null"]}, "b": {"enum": [1]}, "c": {"type": "array"},
        "d": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
        "e": {"type": "object"}, "f": {"oneOf": [{"required": ["x"]}, {"required": ["y"]}]},
        "g": {"oneOf": [{"const": 1, "title": "ONE"}, {"const": 2, "title": "TWO"}]},
        "h": {"type": "string", "contentEncoding": "base32"}}}) == [
        "a: type ['string', 'null']", "b: type None", "c[]: items of type None", "d[]: items of type 'array'",
        "e: an object without properties", "f: oneOf alternatives must have number values",
        "h: contentEncoding 'base32'"]
    assert problems({"type": "array"}) == ["(root): type 'array' where an object is required"]
