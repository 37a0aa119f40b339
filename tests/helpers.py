"""The tests' own helpers: example tasks, small results computed once, loopback Zenoh networks."""
from __future__ import annotations

import json
from pathlib import Path

import zenoh

from scancell.schemas.transport.session import free_port, wait_port, zenoh_config

__all__ = ["free_port", "wait_port", "eventually", "protobuf_class", "example", "paper_task", "small_joint_result",
           "LoopbackPair"]

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
SMALL = {"population": 14, "generations": 8, "seed": 5}


def example(name: str, **update) -> dict:
    """An example task from ``examples/``, with fields replaced."""
    task = json.loads((EXAMPLES / name).read_text())
    task.update(update)
    return task


def paper_task(task_id: str, **extra) -> dict:
    """The paper's Table 2 via-points as a joints task, small optimiser settings, operator selection."""
    return example("paper_joints.json", **{"task_id": task_id, "optimizer": SMALL, "selection": {"mode": "operator"},
                                           **extra})


_RESULTS: dict = {}


def small_joint_result(cell):
    """A PlanResult of the paper task (planned once per cell and session)."""
    from scancell.service.planning.plan import plan

    if id(cell) not in _RESULTS:
        _RESULTS[id(cell)] = (cell, plan(paper_task("small-joints"), cell))
    return _RESULTS[id(cell)][1]


class LoopbackPair:
    """Two real Zenoh sessions on loopback: one listening on a fresh port, one connected to it."""

    def __init__(self):
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.server = zenoh.open(zenoh_config(listen=[self.endpoint]))
        self.client = zenoh.open(zenoh_config(connect=[self.endpoint]))

    def close(self) -> None:
        self.client.close()
        self.server.close()


def protobuf_class(schema_name: str, file_descriptor_set: bytes):
    """The protobuf message class of ``schema_name`` from an MCAP protobuf schema's descriptor set:
    an independent reader of what foxglove-sdk wrote."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(bytes(file_descriptor_set)).file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def eventually(predicate, timeout: float = 30.0, what: str = "the condition", poll_s: float = 0.02):
    """Wait until ``predicate()`` is truthy (returns it); fails naming ``what`` after ``timeout``."""
    import time

    deadline = time.monotonic() + timeout
    while True:
        got = predicate()
        if got:
            return got
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} did not happen within {timeout:g} s")
        time.sleep(poll_s)
