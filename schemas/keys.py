"""The key expressions of the wire contract (DESIGN §5), built in one place from the cell id.

Every component (planner, clients, simulators, recorder, audit, demo) takes its keys from
:class:`CellKeys`, so a key is spelled once. Per-task keys take the task id; the ``*_all``
properties are the wildcard selectors a subscriber or a late-joiner query uses.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

PREFIX = "scancell"


class Component(str, Enum):
    """The cell's components; each declares the liveliness token ``alive/<component>``."""

    PLANNER = "planner"
    ROBOT = "robot"
    SCANNER = "scanner"
    ASSEMBLER = "assembler"
    RECORDER = "recorder"
    CONSOLE = "console"


@dataclass(frozen=True)
class CellKeys:
    """The key expressions of one cell: ``scancell/{cell_id}/...``."""

    cell_id: str

    @property
    def root(self) -> str:
        return f"{PREFIX}/{self.cell_id}"

    @property
    def all(self) -> str:
        """Everything of the cell (the recorder's and the watcher's subscription)."""
        return f"{self.root}/**"

    def relative(self, key: str) -> str:
        """A key of this cell without its ``scancell/{cell_id}/`` prefix."""
        return str(key).split(f"{self.root}/", 1)[-1]

    # planner
    @property
    def plan(self) -> str:
        return f"{self.root}/planner/plan"

    @property
    def select(self) -> str:
        return f"{self.root}/planner/select"

    def progress(self, task_id: str = "*") -> str:
        return f"{self.root}/planner/progress/{task_id}"

    def pareto(self, task_id: str = "*") -> str:
        return f"{self.root}/pareto/{task_id}"

    @property
    def pareto_all(self) -> str:
        return f"{self.root}/pareto/**"

    def request(self, task_id: str = "*") -> str:
        return f"{self.root}/planner/request/{task_id}"

    def result(self, task_id: str = "*") -> str:
        return f"{self.root}/planner/result/{task_id}"

    def refused(self, task_id: str = "*") -> str:
        return f"{self.root}/planner/refused/{task_id}"

    def selection(self, task_id: str = "*") -> str:
        return f"{self.root}/planner/selection/{task_id}"

    # robot
    @property
    def trajectory(self) -> str:
        return f"{self.root}/robot/trajectory"

    @property
    def joint_states(self) -> str:
        return f"{self.root}/robot/joint_states"

    @property
    def robot_status(self) -> str:
        return f"{self.root}/robot/status"

    @property
    def robot_stop(self) -> str:
        return f"{self.root}/robot/stop"

    # scanner and assembler
    @property
    def profile(self) -> str:
        return f"{self.root}/scanner/profile"

    def cloud(self, name: str = "*") -> str:
        return f"{self.root}/scanner/cloud/{name}"

    def quality(self, name: str = "*") -> str:
        return f"{self.root}/scanner/quality/{name}"

    @property
    def cloud_all(self) -> str:
        return f"{self.root}/scanner/cloud/**"

    # recorder
    @property
    def tf(self) -> str:
        return f"{self.root}/tf"

    # liveliness
    def alive(self, component: Component | str) -> str:
        return f"{self.root}/alive/{Component(component).value}"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/**"


def keys(cell_id: str) -> CellKeys:
    return CellKeys(cell_id)
