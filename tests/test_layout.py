"""The house's floors, checked on the source: the simulated hardware, the cell model and the wire
contract import nothing of the planner service; the contract and the numerical core import no
transport; and the README's layout table names the folders on disk."""
import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def imports(folder: str) -> dict[str, set[str]]:
    """Every ``scancell.*`` and top-level module each file of ``folder`` imports (also inside functions)."""
    out = {}
    for f in sorted((ROOT / folder).rglob("*.py")):
        names = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names.add(node.module)
        out[str(f.relative_to(ROOT))] = names
    return out


def test_the_simulators_the_cell_and_the_contract_import_nothing_of_the_service():
    for folder in ("scanner_sim", "cell", "schemas"):
        for f, names in imports(folder).items():
            assert not [n for n in names if n.startswith("scancell.service")], (f, names)


def test_the_contract_and_the_numerical_core_are_transport_free():
    transport = ("zenoh", "mcap", "starlette", "uvicorn", "websockets", "foxglove")
    for folder in ("schemas", "cell", "service/planning"):
        for f, names in imports(folder).items():
            if f.startswith("schemas/transport/"):
                continue                      # the transport room: the Zenoh session and the client
            assert not [n for n in names if n.split(".")[0] in transport], (f, names)


def test_the_readme_layout_table_is_the_tree_on_disk():
    text = (ROOT / "README.md").read_text()
    table = text[text.index("## Layout"):text.index("\n## ", text.index("## Layout") + 5)]
    named = set(re.findall(r"^\| `([a-z_/]+/)`", table, re.M))
    assert named, "the layout table names no folder"
    for folder in named:
        assert (ROOT / folder).is_dir(), folder
    packages = {str(p.parent.relative_to(ROOT)) + "/" for p in ROOT.glob("*/**/__init__.py")
                if p.parts[len(ROOT.parts)] in ("cell", "service", "scanner_sim", "schemas")
                and "static" not in p.parts and "__pycache__" not in p.parts}
    assert packages <= named, sorted(packages - named)


def test_the_readme_planning_table_names_every_stage_module():
    text = (ROOT / "README.md").read_text()
    table = text[text.index("## The planning core"):text.index("The Python API in a few lines")]
    named = set(re.findall(r"^\| `([a-z0-9_]+\.py)`", table, re.M))
    on_disk = {p.name for p in (ROOT / "service" / "planning").glob("*.py") if p.name != "__init__.py"}
    assert named == on_disk, (sorted(named - on_disk), sorted(on_disk - named))
