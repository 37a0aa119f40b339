"""What every ``scancell`` command shares: JSON on stdout, text on stderr, the cell file, the Zenoh
session of a command and its trust material."""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from scancell.schemas.errors import ErrorCode, PlanError


def emit(obj: object) -> None:
    json.dump(obj, sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")
    sys.stdout.flush()


def say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def finite(values, name: str, n: int) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise PlanError(ErrorCode.INVALID_REQUEST, f"--{name} needs {n} finite numbers, got {list(values)}",
                        {"field": name})
    return arr


def host_port(value: str, flag: str) -> tuple[str, int]:
    """``HOST:PORT`` of a command-line address (INVALID_REQUEST naming the flag otherwise)."""
    host, _, port = value.rpartition(":")
    if not host or not port.isdigit():
        raise PlanError(ErrorCode.INVALID_REQUEST, f"{flag} {value!r} is not HOST:PORT", {"field": flag})
    return host, int(port)


def load_cell(path: str | None):
    from scancell.cell import model as cell_model
    from scancell.cell.errors import CellConfigError

    try:
        return cell_model.load(path)
    except CellConfigError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, str(exc), {"field": exc.field, "file": exc.source}) from exc


def zenoh_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--zenoh", metavar="CONFIG.json5", help="a Zenoh configuration file")
    g.add_argument("--connect", metavar="ENDPOINT", action="append",
                   help="join a router or peer at this endpoint, e.g. tcp/10.0.0.5:7447 (repeatable)")
    g.add_argument("--listen", metavar="ENDPOINT", action="append",
                   help="listen on this endpoint (repeatable)")
    p.add_argument("--cell-id", help="cell id in the key expressions (default: the cell file's cell_id)")


def open_session(args, server: bool):
    import zenoh

    from scancell.schemas.transport.session import DEFAULT_ENDPOINT, zenoh_config

    if args.zenoh:
        conf = zenoh_config(config_file=args.zenoh)
    elif args.connect:
        # joining a router (or a listening peer) as a client: everything is routed through it
        conf = zenoh_config(connect=args.connect, mode="client")
    elif args.listen:
        conf = zenoh_config(listen=args.listen)
    else:
        conf = zenoh_config(listen=[DEFAULT_ENDPOINT]) if server else zenoh_config(connect=[DEFAULT_ENDPOINT])
    try:
        return zenoh.open(conf)
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type
        raise PlanError(ErrorCode.INTERNAL, f"cannot open the Zenoh session: {exc}", {}) from exc


def cell_id_of(args) -> str:
    if getattr(args, "cell_id", None):
        return args.cell_id
    from scancell.cell.config import load_cell
    from scancell.cell.errors import CellConfigError

    try:
        return load_cell(getattr(args, "cell", None)).cell_id
    except CellConfigError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, str(exc), {"field": exc.field}) from exc


def trust_of(args):
    """The public keys of the cell file given with --cell (an open cell has none)."""
    from scancell.cell.config import load_cell
    from scancell.cell.errors import CellConfigError
    from scancell.schemas.signing import TrustStore

    try:
        return TrustStore.of(load_cell(getattr(args, "cell", None)).trust)
    except CellConfigError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, str(exc), {"field": exc.field}) from exc


def signing_key_of(args):
    from scancell.schemas.signing import SigningKey, passphrase_from

    if not getattr(args, "signing_key", None):
        return None
    try:
        fd = getattr(args, "passphrase_fd", None)
        return SigningKey.load(args.signing_key, passphrase_from(fd) if fd is not None else None)
    except (OSError, ValueError) as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"cannot load the signing key {args.signing_key}: {exc}",
                        {"field": "--signing-key"}) from exc


def key_args(p, help_text: str) -> None:
    p.add_argument("--signing-key", metavar="FILE", help=help_text)
    p.add_argument("--passphrase-fd", type=int, metavar="N", help="read an encrypted key's passphrase from file "
                   "descriptor N (default: the SCANCELL_KEY_PASSPHRASE environment variable)")


def wait_signal() -> None:
    import signal
    import threading

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    while not stop.wait(0.2):
        pass
