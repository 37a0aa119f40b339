"""The key registry is the one place keys are named: every channel has its message class, the
allow-list names only registry keys (or the planner's queryables and liveliness), and the
components that follow channels take them from it."""
from pathlib import Path

import yaml

from scancell.schemas.keys import CHANNELS, channel
from scancell.schemas.messages import for_key

ROLES = Path(__file__).resolve().parents[2] / "cell" / "zenoh" / "roles.yaml"
QUERYABLES = {"planner/plan", "planner/select"}


def test_every_channel_has_its_message_class_and_keys_resolve_to_their_channel():
    for c in CHANNELS:
        key = c.key + "x" if c.key.endswith("/") else c.key
        cls = for_key(key)
        assert cls is not None and c.schema == cls.SCHEMA, c
        assert channel(key) is c
    assert for_key("planner/plan") is None and for_key("robotx/status") is None
    assert len({c.key for c in CHANNELS}) == len(CHANNELS)


def test_the_allow_list_names_only_registry_keys():
    roles = yaml.safe_load(ROLES.read_text())
    for role, ops in roles.items():
        for op, keys in ops.items():
            for key in keys:
                if key == "**" or key.startswith("alive/") or key in QUERYABLES:
                    continue
                if key.startswith("/"):               # outside the cell's root: the ROS 2 mirror's keys only
                    from scancell.service.ros2 import KEYS
                    assert key[1:] in KEYS.values(), (role, op, key)
                    continue
                stem = key.rstrip("*")
                assert channel(stem if stem.endswith("/") or not key.endswith("*") else stem) is not None, \
                    f"roles.yaml {role}.{op}: {key!r} is not a key of schemas.keys.CHANNELS"


def test_screens_and_the_foxglove_bridge_follow_the_registry():
    from scancell.service.console.board import CellLink
    from scancell.service.foxglove.live import LATCHED

    assert set(CellLink.SUBSCRIBE) == {c.selector for c in CHANNELS if c.screen}
    assert {c.key for c in CHANNELS if c.latched} <= set(LATCHED)
