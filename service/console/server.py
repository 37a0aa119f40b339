"""Run the console: the cell link on a Zenoh session and the web application under uvicorn."""
from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import uvicorn

from scancell.cell.kinematics import frame_origins_W
from scancell.schemas.signing import TrustStore
from scancell.service.console.accounts import Accounts
from scancell.service.console.app import Console
from scancell.service.console.board import Board, CellLink

if TYPE_CHECKING:
    from scancell.cell.model import CellModel



class HttpThread:
    """An ASGI application under uvicorn on ``host:port`` in a background thread (port 0: any free
    port, read ``.port``)."""

    def __init__(self, app, host: str = "127.0.0.1", port: int = 8080, tls: tuple[str, str] | None = None):
        """``tls``: (certificate, key) PEM files: the page is served over HTTPS."""
        for f in tls or ():
            if not Path(f).is_file():
                raise OSError(f"no TLS file {f}")
        config = uvicorn.Config(app, host=host, port=port, log_level="warning", ws="websockets-sansio",
                                lifespan="off", ws_ping_interval=10.0, ws_ping_timeout=10.0,
                                timeout_graceful_shutdown=3,
                                ssl_certfile=tls[0] if tls else None, ssl_keyfile=tls[1] if tls else None)
        self.scheme = "https" if tls else "http"
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, name="console-http", daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 30.0
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise OSError(f"the console could not listen on {host}:{port} (is the port taken?)")
            time.sleep(0.02)
        self.host = host
        self.port = self.server.servers[0].sockets[0].getsockname()[1]

    @property
    def url(self) -> str:
        return f"{self.scheme}://{self.host}:{self.port}"

    def close(self) -> None:
        self.server.should_exit = True
        self.thread.join(10.0)


class ConsoleServer:
    """The console of one cell on ``host:port`` (port 0: any free port, read ``.port``), serving in
    a background thread until ``close()``."""

    def __init__(self, cell: CellModel, session, accounts: Accounts | Path | str, host: str = "127.0.0.1", port: int = 8080,
                 data_dirs=(), recordings: Path | None = None, log=lambda m: None, owns_session: bool = False,
                 tls: tuple[str, str] | None = None):
        """``owns_session``: ``close()`` closes the Zenoh session too."""
        self.session, self.owns_session = session, owns_session
        trust = TrustStore.of(cell.config.trust)
        if not isinstance(accounts, Accounts):
            accounts = Accounts.load(accounts, trust)
        self.board = Board(cell.cell_id, arm_points=lambda q: frame_origins_W(cell, q))
        self.link = CellLink(self.board, session, trust, log)
        self.console = Console(cell, self.board, self.link, accounts, data_dirs, recordings, log,
                               secure_cookie=bool(tls))
        threading.Thread(target=self.console.part_mesh, name="console-part", daemon=True).start()   # ready when asked
        try:
            self.http = HttpThread(self.console.app, host, port, tls)
        except OSError:
            self.link.close()
            raise
        self.url, self.port = self.http.url, self.http.port

    def close(self) -> None:
        self.http.close()
        self.link.close()
        if self.owns_session:
            self.session.close()
