"""Regenerate the golden PlanResults of tests/service/planning/test_golden.py (run only when a change
is *meant* to change the plans; say so in the commit):  .venv/bin/python tests/data/make_golden_results.py"""
from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from tests.service.planning.test_golden import CASES, figures  # noqa: E402


def main() -> None:
    from scancell.cell import model as cell_model
    from scancell.service.planning.plan import plan

    cell = cell_model.load()
    for name, task in CASES.items():
        doc = figures(plan(task, cell))
        (HERE / "golden" / f"{name}.json").write_text(json.dumps(doc, indent=1) + "\n")
        print(f"{name}: {len(doc['objectives'])} candidates, recommended {doc['recommended']}")


if __name__ == "__main__":
    main()
