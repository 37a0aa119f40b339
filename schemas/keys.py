"""The key expressions of the wire contract (DESIGN §5), built in one place from the cell id.

:data:`CHANNELS` is the registry of what the cell publishes: each key (relative to
``scancell/{cell_id}/``; a trailing ``/`` is a family, one key per task or cloud), the schema of its
messages, whether its latest message stands for the state (``latched``: late joiners are sent it)
and whether an operator's screen follows it. The message classes (``schemas.messages.for_key``),
the Foxglove bridge's latched channels, the console's subscriptions and ``scancell watch`` read it;
``cell/zenoh/roles.yaml`` names only its keys (a test holds it). Every component takes its keys
from :class:`CellKeys`, so a key is spelled once. Per-task keys take the task id; the ``*_all``
properties are the wildcard selectors a subscriber or a late-joiner query uses.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

PREFIX = "scancell"


@dataclass(frozen=True)
class Channel:
    """A key of the contract and what travels on it."""

    key: str              # relative to scancell/{cell_id}/; a trailing "/" is a family (one key per name)
    schema: str           # the messages' schema: schemas/<schema>.schema.json
    latched: bool = False  # its latest message stands for the state (sent to late joiners)
    screen: bool = False   # an operator's screen follows it
    stored: bool = False   # the planner keeps it per task and answers late joiners' queries for it

    @property
    def selector(self) -> str:
        """The relative key expression a subscriber of the channel declares."""
        if not self.key.endswith("/"):
            return self.key
        return self.key + ("**" if self.schema == "point_cloud" else "*")

    def matches(self, relative_key: str) -> bool:
        return relative_key == self.key or (self.key.endswith("/") and relative_key.startswith(self.key))


CHANNELS: tuple[Channel, ...] = (
    Channel("planner/request/", "plan_request"),
    Channel("planner/result/", "plan_result", latched=True, screen=True, stored=True),
    Channel("planner/selection/", "selection_ack", latched=True, screen=True, stored=True),
    Channel("planner/refused/", "selection_refusal", screen=True),
    Channel("planner/progress/", "plan_progress", latched=True, screen=True, stored=True),
    Channel("pareto/", "pareto_front", latched=True, screen=True, stored=True),
    Channel("robot/trajectory", "joint_trajectory", latched=True),
    Channel("robot/stop", "stop_request"),
    Channel("robot/joint_states", "joint_state"),
    Channel("robot/status", "robot_status", latched=True, screen=True),
    Channel("scanner/profile", "laser_profile"),
    Channel("scanner/cloud/", "point_cloud", latched=True, screen=True),
    Channel("scanner/quality/", "scan_quality", latched=True, screen=True),
    Channel("tf", "frame_transform"),
)


LATEST = "latest/"


def latest_of(relative_key: str) -> str | None:
    """The stable topic (relative) where the recording and the live view also carry a per-task family's
    messages: ``pareto/<task>`` also on ``latest/pareto``, ``planner/progress/<task>`` on
    ``latest/planner/progress``, and so on (the task id is inside every message), so a Foxglove layout
    or a ROS-minded tool names one topic whatever the task. Clouds have theirs already
    (``foxglove/cloud``); keys that are one topic anyway have none."""
    ch = channel(relative_key)
    if ch is None or not ch.key.endswith("/") or ch.schema == "point_cloud":
        return None
    return LATEST + ch.key.rstrip("/")


def channel(relative_key: str) -> Channel | None:
    """The channel of a key relative to ``scancell/{cell_id}/``; None if it is not in the contract."""
    return next((c for c in CHANNELS if c.matches(relative_key)), None)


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
