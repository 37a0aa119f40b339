"""Zenoh sessions for the cell's components: the embedded default configuration, liveliness, and
waiting for a peer's entities instead of sleeping."""
from __future__ import annotations

import contextlib
import json
import socket
import threading
import time
from functools import cache

import zenoh

from scancell.schemas.keys import CHANNELS, CellKeys

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def zenoh_config(listen: list[str] | None = None, connect: list[str] | None = None, config_file: str | None = None,
                 mode: str = "peer") -> zenoh.Config:
    """Embedded default: a peer with multicast scouting off, listening or connecting on explicit endpoints."""
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    if not config_file:
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


@cache
def json_encoding(message_name: str) -> zenoh.Encoding:
    """The content type of a contract message on the wire: ``application/json;<schema name>``."""
    return zenoh.Encoding.APPLICATION_JSON.with_schema(message_name)


def encoding_for(key: str) -> zenoh.Encoding:
    """The content type of the message a key carries (``application/json`` if it is not in the contract)."""
    from scancell.schemas.messages import for_key

    cls = for_key(str(key).split("/", 2)[-1])
    return json_encoding(cls.NAME) if cls is not None else zenoh.Encoding.APPLICATION_JSON


def free_port() -> int:
    """A free TCP port on loopback, for an explicit endpoint."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout: float = 30.0) -> None:
    """Until something listens on the loopback port (a component process has opened its endpoint)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)
    raise TimeoutError(f"nothing listens on port {port} after {timeout:g} s")


def alive(session: zenoh.Session, cell_id: str, timeout: float = 1.0) -> set[str]:
    """Components of the cell whose liveliness tokens are declared now."""
    return {str(r.ok.key_expr).rsplit("/", 1)[-1]
            for r in session.liveliness().get(CellKeys(cell_id).alive_all, timeout=timeout) if r.ok is not None}


def wait_alive(session: zenoh.Session, cell_id: str, want, timeout: float = 90.0) -> set[str]:
    """Wait until every component in ``want`` has declared its liveliness token (a liveliness
    subscriber with history: woken by the token itself, no polling)."""
    want = {str(getattr(w, "value", w)) for w in want}
    found: set[str] = set()
    ready = threading.Event()
    lock = threading.Lock()

    def on_token(sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            with lock:
                found.add(str(sample.key_expr).rsplit("/", 1)[-1])
                if want <= found:
                    ready.set()

    sub = session.liveliness().declare_subscriber(CellKeys(cell_id).alive_all, on_token, history=True)
    try:
        if not ready.wait(timeout):
            raise TimeoutError(f"components not alive after {timeout:g} s: missing {sorted(want - found)}")
        return set(found)
    finally:
        undeclare(sub)


def wait_subscribed(session: zenoh.Session, key: str, timeout: float = 10.0) -> None:
    """Wait until some subscriber on ``key`` is reachable (a publisher's matching status), so a put
    that follows is not lost to a subscription still propagating."""
    pub = session.declare_publisher(key)
    try:
        deadline = time.monotonic() + timeout
        ready = threading.Event()

        def on_status(status) -> None:
            if status.matching:
                ready.set()

        listener = pub.declare_matching_listener(on_status)
        if pub.matching_status.matching:  # type: ignore[attr-defined]  # the stub says bool: it is a MatchingStatus
            ready.set()
        if not ready.wait(max(deadline - time.monotonic(), 0.0)):
            raise TimeoutError(f"no subscriber on {key} after {timeout:g} s")
        undeclare(listener)
    finally:
        undeclare(pub)


def undeclare(*entities) -> None:
    """Undeclare Zenoh entities on shutdown; an entity already gone with its session is fine."""
    for ent in entities:
        with contextlib.suppress(Exception):
            ent.undeclare()


def the_cell_now(session: zenoh.Session, keys: CellKeys, timeout: float = 3.0, log=lambda m: None) -> list:
    """What a screen that starts late asks for, as (key, payload) replies: each task's latest front,
    progress, result and selection (the planner's late-joiner queryables) and the robot's status now
    (the robot's). A query that fails (no link yet) is logged and left out."""
    out = []
    for sel in [f"{keys.root}/{c.key}**" for c in CHANNELS if c.stored] + [keys.robot_status]:
        try:
            replies = list(session.get(sel, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE))
        except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type while disconnected
            log(f"late-joiner query {sel}: {exc}")
            continue
        out += [(str(r.ok.key_expr), r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
    return out
