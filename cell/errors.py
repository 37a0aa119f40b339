"""Error types of the cell model: every failure names its cause."""
from __future__ import annotations


class CellConfigError(ValueError):
    """A cell or robot file is wrong; ``field`` is the dotted path of the offending entry."""

    def __init__(self, field: str, problem: str, source: str = "") -> None:
        self.field = field
        self.problem = problem
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}field '{field}': {problem}")
