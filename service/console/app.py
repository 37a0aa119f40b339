"""The console's web application (Starlette, served by uvicorn): the page, its JSON API and the
WebSocket that pushes the board's changes.

Every answer that is not a success is the contract's error document ``{code, message, details}``
(``details.field`` names what to fix) with an HTTP status; nothing shows a stack trace. The page
and the API need a login (a session cookie, HttpOnly, SameSite=Strict); a selection is sent as the
logged-in operator, signed with that operator's key in a cell with keys.

Hardened to OWASP ASVS level 1 basics: a request that changes anything (every POST) and the
WebSocket are refused when they come from another origin (``Origin`` against the console's own, and
the browser's ``Sec-Fetch-Site``), every POST must be ``application/json`` (which no cross-site form can
send), every answer carries a content security policy without inline script, ``frame-ancestors
'none'`` and ``nosniff``; failed logins slow down their source (exponential back-off), never the
account; ``/files`` serves only what an operator needs (reports, plots, clouds, recordings, results:
:data:`SERVED_SUFFIXES`), never a key, password, account or Zenoh file, nor anything in a folder
``scancell secure init`` marked as holding secrets.
"""
from __future__ import annotations

import asyncio
import gzip
import json
import secrets
import threading
import time
from functools import cache
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from starlette.applications import Starlette
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.wire import loads, plain
from scancell.service.console.accounts import Accounts
from scancell.service.console.board import Board, CellLink, TaskView
from scancell.service.security import SECRETS_MARKER

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


COOKIE = "scancell_console"
SESSION_S = 12 * 3600.0          # a login lasts a shift
PREVIEW_SAMPLES = 400            # joint and tcp samples of a candidate's preview
MAX_BODY_BYTES = 64 << 10        # a login or a selection is a few hundred bytes
COVERAGE_MAPS = 8                # coverage maps kept (the newest); each is up to 60 000 samples
LIVE_RECORDING_S = 5.0           # a recording written to this recently is taken as still being written
PART_TRIANGLES = 6000            # the part's mesh in the 3-D views is decimated to about this many triangles
# What /files serves: the outputs an operator looks at. Anything else (keys, passwords, accounts, Zenoh
# configurations, certificates, YAML, text) is never served, wherever it lies.
# what a browser is told each file is (a guess would make an .mcap text/plain, which some browsers mangle)
MEDIA_TYPES = {".mcap": "application/octet-stream", ".ply": "application/octet-stream",
               ".pcd": "application/octet-stream", ".md": "text/markdown; charset=utf-8", ".csv": "text/csv"}
MCAP_MAGIC = b"\x89MCAP0\r\n"


def mcap_closed(path: Path) -> bool:
    """Whether an MCAP file is complete: it ends with the format's magic, after its footer."""
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            if f.tell() < 2 * len(MCAP_MAGIC):
                return False
            f.seek(-len(MCAP_MAGIC), 2)
            return f.read() == MCAP_MAGIC
    except OSError:
        return False


SERVED_SUFFIXES = frozenset({".ply", ".pcd", ".png", ".svg", ".jpg", ".jpeg", ".html", ".md", ".mcap", ".csv"})
SERVED_JSON_NAMES = ("pareto.json", "result.json", "outcome.json", "free_knots.json", "summary.json", "timings.json")
# The console's content security policy: scripts only from the console itself (Plotly's WebGL traces
# compile their shaders' glue with Function(), hence 'unsafe-eval'; no inline script), no framing.
CSP = ("default-src 'self'; script-src 'self' 'unsafe-eval'; style-src 'self' 'unsafe-inline'; "
       "img-src 'self' data: blob:; connect-src 'self'; worker-src 'self' blob:; font-src 'self' data:; "
       "object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'")
SECURITY_HEADERS = [(b"content-security-policy", CSP.encode()), (b"x-content-type-options", b"nosniff"),
                    (b"x-frame-options", b"DENY"), (b"referrer-policy", b"no-referrer"),
                    (b"cross-origin-opener-policy", b"same-origin"), (b"cache-control", b"no-store")]
STATUS = {ErrorCode.UNAUTHORIZED: 401, ErrorCode.UNKNOWN_TASK: 404, ErrorCode.TIMEOUT: 504, ErrorCode.BUSY: 503,
          ErrorCode.SHUTTING_DOWN: 503, ErrorCode.INTERNAL: 500, ErrorCode.ALREADY_SELECTED: 409,
          ErrorCode.STILL_PLANNING: 409, ErrorCode.NOTHING_TO_SELECT: 409, ErrorCode.TASK_ID_REUSED: 409}


def _static_dir() -> Path:
    return Path(str(resources.files("scancell.service.console").joinpath("static")))


PARTIAL_PLOTLY = Path(__file__).resolve().parent / "web" / "node_modules" / "plotly.js-gl3d-dist-min" / "plotly-gl3d.min.js"
VENDOR_CACHE = "public, max-age=86400"


def _plotly_js() -> Path:
    """Plotly's partial bundle with the page's traces (scatter, scatter3d, mesh3d; service/console/web,
    installed by scripts/setup.sh), or the Python plotly package's full bundle without it."""
    if PARTIAL_PLOTLY.is_file():
        return PARTIAL_PLOTLY
    import plotly

    return Path(plotly.__file__).parent / "package_data" / "plotly.min.js"


@cache
def _gzipped(path: Path, mtime_ns: int) -> bytes:
    return gzip.compress(path.read_bytes(), 6)


def vendor_script(request: Request) -> Response:
    """The page's Plotly, gzip-compressed once (a third of its size) and cacheable for a day."""
    path = _plotly_js()
    headers = {"cache-control": VENDOR_CACHE, "vary": "accept-encoding", "x-plotly-bundle": path.name}
    if "gzip" in request.headers.get("accept-encoding", ""):
        body = _gzipped(path, path.stat().st_mtime_ns)
        return Response(body, media_type="text/javascript", headers={**headers, "content-encoding": "gzip"})
    return FileResponse(path, media_type="text/javascript", headers=headers)


def error(code: str, message: str, details: dict | None = None, status: int | None = None) -> JSONResponse:
    if status is None:
        try:
            status = STATUS.get(ErrorCode(code), 400)
        except ValueError:
            status = 400
    return JSONResponse({"code": code, "message": message, "details": details or {}}, status_code=status)


def servable(path: Path) -> bool:
    """Whether /files may serve ``path`` (an existing, resolved file): an operator's kind of output,
    outside every folder marked as holding the cell's secrets."""
    name = path.name.lower()
    if path.suffix.lower() not in SERVED_SUFFIXES and not (name.endswith(".json") and name in SERVED_JSON_NAMES):
        return False
    return not any((d / SECRETS_MARKER).exists() for d in path.parents)


def _header(scope, name: bytes) -> str | None:
    for k, v in scope.get("headers", ()):
        if k == name:
            return v.decode("latin-1")
    return None


def cross_site(scope) -> str | None:
    """Why a request or WebSocket from a browser must be refused as coming from another site, or None.
    The console's own origin is the scheme and ``Host`` it was reached by; a request without ``Origin``
    (a command-line client, not a browser) passes, a browser always sends it on POST and WebSocket."""
    site = _header(scope, b"sec-fetch-site")
    if site is not None and site not in ("same-origin", "none"):
        return f"a {site} request"
    origin = _header(scope, b"origin")
    if origin is None:
        return None
    host = _header(scope, b"host") or ""
    scheme = {"ws": "http", "wss": "https"}.get(scope.get("scheme", "http"), scope.get("scheme", "http"))
    if origin.lower() != f"{scheme}://{host}".lower():
        return f"a request from {origin}"
    return None


class Guard:
    """ASGI middleware: the security headers on every answer; POSTs and WebSockets from another
    origin refused; every POST must be application/json."""

    def __init__(self, app, log=lambda m: None):
        self.app, self.log = app, log

    async def __call__(self, scope, receive, send):
        if scope["type"] == "websocket":
            why = cross_site(scope)
            if why is not None:
                self.log(f"console: refused a WebSocket: {why}")
                await send({"type": "websocket.close", "code": 4403, "reason": "cross-site WebSocket refused"})
                return
            return await self.app(scope, receive, send)
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def send_with_headers(message):
            if message["type"] == "http.response.start":   # a response's own cache-control stands (the vendor script)
                own = {k.lower() for k, _ in message.get("headers", [])}
                message = {**message, "headers": [*message.get("headers", []),
                                                  *(h for h in SECURITY_HEADERS if h[0] not in own)]}
            await send(message)

        if scope["method"] not in ("GET", "HEAD", "OPTIONS"):
            why = cross_site(scope)
            ctype = (_header(scope, b"content-type") or "").split(";")[0].strip().lower()
            resp = None
            if why is not None:
                self.log(f"console: refused {scope['method']} {scope['path']}: {why}")
                resp = error("UNAUTHORIZED", f"{why} is refused: the console takes changes only from its own "
                             "page", {"field": "origin"}, 403)
            elif ctype != "application/json":
                resp = error("INVALID_REQUEST", "send the request as application/json", {"field": "body"}, 415)
            if resp is not None:
                return await resp(scope, receive, send_with_headers)
        return await self.app(scope, receive, send_with_headers)


class Console:
    """The application's state: the board, the link to the cell, the accounts and the logins."""

    def __init__(self, cell: CellModel, board: Board, link: CellLink | None, accounts: Accounts, data_dirs=(),
                 recordings: Path | None = None, log=lambda m: None, secure_cookie: bool = False):
        """``secure_cookie``: the page is served over HTTPS, so the login cookie is sent only there."""
        self.secure_cookie = secure_cookie
        self.cell, self.board, self.link, self.accounts, self.log = cell, board, link, accounts, log
        self.data_dirs = [Path(d).resolve() for d in data_dirs]
        self.recordings = None if recordings is None else Path(recordings).resolve()
        self.sessions: dict[str, tuple[str, float]] = {}
        self.lock = threading.Lock()
        self._part: dict | None = None
        self._part_lock = threading.Lock()
        self._coverage: dict[tuple, dict] = {}
        self.starlette = Starlette(routes=[
            Route("/", self.page),
            Route("/api/login", self.login, methods=["POST"]),
            Route("/api/logout", self.logout, methods=["POST"]),
            Route("/api/me", self.me),
            Route("/api/state", self.state),
            Route("/api/part", self.part),
            Route("/api/tasks/{task_id}", self.task),
            Route("/api/tasks/{task_id}/candidates/{index:int}", self.preview),
            Route("/api/tasks/{task_id}/select", self.select, methods=["POST"]),
            Route("/api/robot/stop", self.stop_robot, methods=["POST"]),
            Route("/api/events/{event_id}/ack", self.ack_event, methods=["POST"]),
            Route("/api/tasks/{task_id}/cloud", self.cloud),
            Route("/api/tasks/{task_id}/coverage", self.coverage),
            Route("/api/tasks/{task_id}/audit", self.audit),
            Route("/files/{path:path}", self.file),
            Route("/static/vendor/plotly.min.js", vendor_script),
            Mount("/static", StaticFiles(directory=_static_dir()), name="static"),
            WebSocketRoute("/ws", self.ws),
        ], exception_handlers={HTTPException: self._http_error, Exception: self._internal})
        self.app = Guard(self.starlette, log)        # what is served: the routes behind the guard

    # --- errors and logins ------------------------------------------------------------------
    async def _http_error(self, request: Request, exc: Exception) -> Response:
        status = getattr(exc, "status_code", 500)
        return error("UNKNOWN_TASK" if status == 404 else "INVALID_REQUEST",
                     f"{request.url.path}: {getattr(exc, 'detail', '')}", {"path": request.url.path}, status)

    async def _internal(self, request: Request, exc: Exception) -> Response:
        self.log(f"console: {request.url.path}: {exc!r}")
        return error("INTERNAL", f"the console could not answer {request.url.path} ({type(exc).__name__}); "
                     "see the console's log", {"path": request.url.path})

    def operator(self, conn) -> str | None:
        token = conn.cookies.get(COOKIE)
        with self.lock:
            entry = self.sessions.get(token or "")
            if entry is None or entry[1] < time.monotonic():
                self.sessions.pop(token or "", None)
                return None
            return entry[0]

    def _need_login(self, request: Request) -> JSONResponse | None:
        if self.operator(request) is None:
            return error("UNAUTHORIZED", "log in first (your session may have expired)", {"field": "login"})
        return None

    async def page(self, request: Request) -> Response:
        return FileResponse(_static_dir() / "index.html", media_type="text/html")

    async def _json(self, request: Request) -> dict:
        if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
            raise PlanError(ErrorCode.INVALID_REQUEST, "send the request as application/json", {"field": "body"})
        try:
            doc = loads(await request.body(), MAX_BODY_BYTES)     # the contract's strict JSON: no NaN, bounded
        except PlanError as exc:
            raise PlanError(ErrorCode.INVALID_REQUEST, f"the body: {exc.message}", {"field": "body"}) from None
        if not isinstance(doc, dict):
            raise PlanError(ErrorCode.INVALID_REQUEST, "the body must be a JSON object", {"field": "body"})
        return doc

    async def login(self, request: Request) -> Response:
        try:
            doc = await self._json(request)
            name, password = doc.get("operator"), doc.get("password")
            if not isinstance(name, str) or not name or not isinstance(password, str):
                raise PlanError(ErrorCode.INVALID_REQUEST, "give operator and password", {"field": "operator"})
            source = request.client.host if request.client is not None else "unknown"
            acc = await asyncio.to_thread(self.accounts.login, name, password, source)
        except PlanError as exc:
            return error(exc.code.value, exc.message, exc.details)
        token = secrets.token_urlsafe(32)
        with self.lock:
            self.sessions[token] = (acc.name, time.monotonic() + SESSION_S)
        self.log(f"console: operator {acc.name} logged in")
        resp = JSONResponse({"operator": acc.name, "signed": acc.signer is not None})
        resp.set_cookie(COOKIE, token, max_age=int(SESSION_S), httponly=True, samesite="strict",
                        secure=self.secure_cookie)
        return resp

    async def logout(self, request: Request) -> Response:
        with self.lock:
            self.sessions.pop(request.cookies.get(COOKIE, ""), None)
        resp = JSONResponse({"operator": None})
        resp.delete_cookie(COOKIE)
        return resp

    async def me(self, request: Request) -> Response:
        name = self.operator(request)
        if name is None:
            return error("UNAUTHORIZED", "not logged in", {"field": "login"})
        return JSONResponse({"operator": name, "cell_id": self.cell.cell_id,
                             "signed": self.accounts.by_name[name].signer is not None})

    # --- the cell ---------------------------------------------------------------------------
    async def state(self, request: Request) -> Response:
        return self._need_login(request) or JSONResponse(self.board.snapshot())

    def _view(self, task_id: str) -> TaskView:
        t = self.board.get(task_id)
        if t is None:
            raise PlanError(ErrorCode.UNKNOWN_TASK, f"no task '{task_id}' is known to the console of cell "
                            f"'{self.cell.cell_id}'", {"field": "task_id"})
        return t

    def _guard(self, request: Request, fn):
        denied = self._need_login(request)
        if denied is not None:
            return denied
        try:
            return JSONResponse(plain(fn()))
        except PlanError as exc:
            return error(exc.code.value, exc.message, exc.details)

    async def task(self, request: Request) -> Response:
        return await asyncio.to_thread(self._guard, request, lambda: self._detail(request.path_params["task_id"]))

    def _detail(self, task_id: str) -> dict:
        from scancell.service.planning import decision

        t = self._view(task_id)
        d = t.summary()
        res = t.result
        if res is None:
            d["front"] = t.front
            return d
        F = res.F
        d["policies"] = {p.value: decision.select(F, p) for p in decision.Policy}
        d["objectives"] = ["time_s", "jerk_deg_s3", "energy_j"]
        d["candidates_detail"] = [
            {"index": c.index, "time_s": c.time_s, "jerk_deg_s3": c.jerk_deg_s3, "energy_j": c.energy_j,
             "min_clearance_m": c.min_clearance_m,
             "pass_speeds_m_s": None if c.pass_speeds_m_s is None else [float(v) for v in c.pass_speeds_m_s],
             "pseudo_weights": None if c.pseudo_weights is None else [float(v) for v in c.pseudo_weights],
             "peak_ratio": self._peak_ratio(res, c)} for c in res.candidates]
        d["recommended"] = res.recommended
        d["policy"] = res.policy
        d["timings_ms"] = res.timings_ms
        d["energy_model"] = res.energy_model
        if res.verification is not None:
            v = res.verification
            d["verification"] = {"ok": v.ok, "candidate": v.candidate, "period_s": v.period_s,
                                 "violations": len(v.violations), "min_clearance_m": v.min_clearance_m}
        if res.scan is not None:
            s = res.scan
            d["scan"] = {"passes": s.pass_count, "coverage": s.coverage, "required_coverage": s.required_coverage,
                         "uncovered": s.uncovered, "region_area_m2": s.region_area_m2, "standoff_m": s.standoff_m,
                         "max_tcp_speed_m_s": s.max_tcp_speed_m_s}
        return d

    @staticmethod
    def _peak_ratio(res, c) -> dict:
        """Each kind's largest peak as a fraction of its limit (1.0 = at the limit)."""
        lim = res.limits
        if lim is None:
            return {}
        out = {}
        for kind, bound in (("velocity_rad_s", lim.velocity_rad_s), ("acceleration_rad_s2", lim.acceleration_rad_s2),
                            ("jerk_rad_s3", lim.jerk_rad_s3), ("torque_nm", lim.torque_nm)):
            if kind in c.peaks:
                out[kind] = float(np.max(np.abs(c.peaks[kind]) / np.asarray(bound, float)))
        return out

    async def preview(self, request: Request) -> Response:
        p = request.path_params
        return await asyncio.to_thread(self._guard, request, lambda: self._preview(p["task_id"], p["index"]))

    def _preview(self, task_id: str, index: int) -> dict:
        from scancell.cell.kinematics import fk_batch
        from scancell.service.planning.plan import chosen_trajectory

        res = self._view(task_id).result
        if res is None:
            raise PlanError(ErrorCode.INVALID_REQUEST, f"task '{task_id}' has no plan result yet", {"field": "task_id"})
        if not 0 <= index < len(res.candidates):
            raise PlanError(ErrorCode.INVALID_REQUEST, f"candidate {index} is not on the front (0..."
                            f"{len(res.candidates) - 1})", {"field": "candidate"})
        traj, windows, _ = chosen_trajectory(res, index)
        t = np.linspace(0.0, traj.duration_s, PREVIEW_SAMPLES)
        q = [traj.evaluate(t, k) for k in range(4)]
        _, X_WT = fk_batch(self.cell, q[0])
        lim = res.limits
        limits = None if lim is None else {
            "position_rad": np.asarray(lim.position_rad).tolist(), "velocity_rad_s": lim.velocity_rad_s.tolist(),
            "acceleration_rad_s2": lim.acceleration_rad_s2.tolist(), "jerk_rad_s3": lim.jerk_rad_s3.tolist()}
        r = lambda a: np.round(np.asarray(a), 6).T.tolist()   # noqa: E731 - (J, T) rows per joint
        return {"task_id": task_id, "candidate": index, "t": np.round(t, 4).tolist(), "position": r(q[0]),
                "velocity": r(q[1]), "acceleration": r(q[2]), "jerk": r(q[3]), "limits": limits,
                "joint_names": list(self.cell.joint_names), "scan_windows_s": [[float(a), float(b)] for a, b in windows],
                "tcp": np.round(X_WT[:, :3, 3], 5).T.tolist()}

    async def part(self, request: Request) -> Response:
        return await asyncio.to_thread(self._guard, request, self.part_mesh)

    def part_mesh(self) -> dict:
        """The workpiece in world (decimated for the browser) and the fixtures as boxes."""
        with self._part_lock:
            return self._part_mesh_locked()

    def _part_mesh_locked(self) -> dict:
        if self._part is None:
            import open3d as o3d

            wp = self.cell.workpiece
            mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(wp.transformed(self.cell.X_WP), float)),
                                             o3d.utility.Vector3iVector(np.array(wp.triangles, np.int32)))
            if len(wp.triangles) > PART_TRIANGLES:
                mesh = mesh.simplify_quadric_decimation(PART_TRIANGLES)
            V, T = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
            fixtures = [{"name": f.name, "center": list(map(float, f.center)), "size": list(map(float, f.size))}
                        for f in self.cell.config.fixtures]
            self._part = {"name": wp.name, "vertices": np.round(V, 5).T.tolist(), "triangles": T.T.tolist(),
                          "fixtures": fixtures}
        return self._part

    async def cloud(self, request: Request) -> Response:
        def fn():
            t = self._view(request.path_params["task_id"])
            if t.cloud is None:
                raise PlanError(ErrorCode.INVALID_REQUEST, f"no point cloud of task '{t.task_id}' has reached the "
                                "console yet", {"field": "task_id"})
            dev = None if t.deviation is None else [None if not np.isfinite(v) else round(float(v) * 1e3, 4)
                                                    for v in t.deviation]
            return {"task_id": t.task_id, "points": np.round(t.cloud, 5).T.tolist(), "shown": int(len(t.cloud)),
                    "total": t.cloud_points, "quality": t.quality, "deviation_mm": dev, "inspection": t.inspection,
                    "links": self._links(t)}
        return await asyncio.to_thread(self._guard, request, fn)

    def _served(self, path: str | None) -> str | None:
        """The console's link to a file, if it lies under one of its --data folders."""
        if not path:
            return None
        p = Path(path).resolve()
        for root in self.data_dirs:
            if p.is_relative_to(root) and p.is_file() and servable(p):
                return f"/files/{p.relative_to(root.parent)}"
        return None

    def _recording(self, task_id: str) -> Path | None:
        if self.recordings is None:
            return None
        files = sorted(self.recordings.glob("*.mcap"), key=lambda f: f.stat().st_mtime)
        return files[-1] if files else None

    def _links(self, t: TaskView) -> dict:
        q = t.quality or {}
        rec = self._recording(t.task_id)
        return {"ply": self._served(q.get("ply")), "ply_path": q.get("ply"),
                "recording": None if rec is None else self._served(str(rec)),
                "recording_path": None if rec is None else str(rec),
                "audit": f"/api/tasks/{t.task_id}/audit" if rec is not None else None}

    async def coverage(self, request: Request) -> Response:
        return await asyncio.to_thread(self._guard, request, lambda: self._coverage_map(request.path_params["task_id"]))

    def _coverage_map(self, task_id: str) -> dict:
        """The region's area samples (workpiece frame x, y) with what the plan predicts for each and,
        once the cloud is in, whether the scan saw it."""
        from scancell.cell.geometry import coverage as cov
        from scancell.cell.raycast import CellScene
        from scancell.schemas.task import ScanSpec

        t = self._view(task_id)
        res = t.result
        if res is None or res.scan is None:
            raise PlanError(ErrorCode.INVALID_REQUEST, f"task '{task_id}' has no scan plan", {"field": "task_id"})
        key = (task_id, t.cloud is not None)
        if key not in self._coverage:
            region = cov.sample_region(self.cell, ScanSpec.from_dict({"region": res.scan.region}), CellScene(self.cell),
                                       np.random.default_rng(0))
            state = res.scan.state
            if len(state) != region.n:
                raise PlanError(ErrorCode.INVALID_REQUEST, "the plan's coverage map was made on another workpiece "
                                "than the console's cell", {"field": "workpiece"})
            X_PW = np.linalg.inv(self.cell.X_WP)
            xy = (region.points @ X_PW[:3, :3].T + X_PW[:3, 3])[:, :2]
            out = {"x": np.round(xy[:, 0], 5).tolist(), "y": np.round(xy[:, 1], 5).tolist(),
                   "planned": state.tolist(), "reasons": list(res.scan.state_reasons),
                   "planned_coverage": res.scan.coverage}
            if t.cloud is not None and t.quality is not None:
                seen = cov.covered_by(region, t.cloud_full if t.cloud_full is not None else t.cloud,
                                      float(t.quality.get("coverage_radius_m", 0.002)))
                out["scanned"] = seen.astype(int).tolist()
                out["scanned_coverage"] = t.quality.get("coverage")
            self._coverage[key] = out
            while len(self._coverage) > COVERAGE_MAPS:
                self._coverage.pop(next(iter(self._coverage)))
        return {"task_id": task_id, **self._coverage[key]}

    async def audit(self, request: Request) -> Response:
        def fn():
            from scancell.service import audit

            t = self._view(request.path_params["task_id"])
            rec = self._recording(t.task_id)
            if rec is None:
                raise PlanError(ErrorCode.INVALID_REQUEST, "the console was started without --recordings: it has no "
                                "recording to audit", {"field": "--recordings"})
            text, chain = audit.report(rec, t.task_id)
            live = time.time() - rec.stat().st_mtime < LIVE_RECORDING_S
            if live:
                text = ("The recording is still being written: this audit reads it up to its last complete chunk "
                        "(integrity says TRUNCATED until the recorder closes the file).\n\n" + text)
            return {"task_id": t.task_id, "recording": str(rec), "text": text, "integrity": chain["integrity"],
                    "authentic": chain["authenticity"]["ok"], "live": live}
        return await asyncio.to_thread(self._guard, request, fn)

    async def file(self, request: Request) -> Response:
        denied = self._need_login(request)
        if denied is not None:
            return denied
        rel = request.path_params["path"]
        for root in self.data_dirs:
            p = (root.parent / rel).resolve()
            if p.is_relative_to(root) and p.is_file():
                if not servable(p):
                    self.log(f"console: refused to serve {p} (not an operator's kind of file, or a secret)")
                    break
                if p.suffix == ".mcap" and not mcap_closed(p):
                    return error("BUSY", f"{p.name} is still being written (its MCAP footer is not there yet): it "
                                 "is served once the recorder closes it, at its next file or when it stops; the "
                                 "audit panel reads it up to its last complete chunk meanwhile",
                                 {"field": "path"}, 409)
                return FileResponse(p, filename=p.name, media_type=MEDIA_TYPES.get(p.suffix))
        return error("INVALID_REQUEST", f"no file {rel} the console serves under its data folders (it serves "
                     "reports, plots, clouds, recordings and results only)", {"field": "path"}, 404)

    # --- selecting --------------------------------------------------------------------------
    async def select(self, request: Request) -> Response:
        name = self.operator(request)
        if name is None:
            return error("UNAUTHORIZED", "log in first (your session may have expired)", {"field": "login"})
        task_id = request.path_params["task_id"]
        try:
            doc = await self._json(request)
            candidate, policy = doc.get("candidate"), doc.get("policy")
            if (candidate is None) == (policy is None):
                raise PlanError(ErrorCode.INVALID_REQUEST, "give exactly one of candidate and policy",
                                {"field": "candidate"})
            if candidate is not None and (not isinstance(candidate, int) or isinstance(candidate, bool)):
                raise PlanError(ErrorCode.INVALID_REQUEST, "candidate is the index of a candidate on the front",
                                {"field": "candidate"})
            if self.link is None:
                raise PlanError(ErrorCode.INTERNAL, "the console has no link to the cell", {})
            acc = self.accounts.by_name[name]
            ok, reply = await asyncio.to_thread(self.link.select, task_id, candidate, policy, name, acc.signer)
        except PlanError as exc:
            return error(exc.code.value, exc.message, exc.details)
        if not ok:
            return error(str(reply.get("code")), str(reply.get("message")), reply.get("details") or {})
        self.log(f"console: {name} selected {task_id} candidate {reply.get('candidate')}")
        return JSONResponse(reply)

    async def stop_robot(self, request: Request) -> Response:
        name = self.operator(request)
        if name is None:
            return error("UNAUTHORIZED", "log in first (your session may have expired)", {"field": "login"})
        if self.link is None:
            return error("INTERNAL", "the console has no link to the cell: use the cell's emergency stop", {})
        await asyncio.to_thread(self.link.stop_robot, name, self.accounts.by_name[name].signer)
        self.log(f"console: {name} sent a protective stop")
        return JSONResponse({"stop": "sent", "operator": name,
                             "robot": None if self.board.robot is None else self.board.robot.get("state")})

    async def ack_event(self, request: Request) -> Response:
        """An operator acknowledges an event (a fault, a refusal, a failed plan); every page sees who."""
        name = self.operator(request)
        if name is None:
            return error("UNAUTHORIZED", "log in first (your session may have expired)", {"field": "login"})
        try:
            event_id = int(request.path_params["event_id"])
        except ValueError:
            return error("INVALID_REQUEST", "an event id is a number", {"field": "event_id"})
        ev = self.board.ack_event(event_id, name)
        if ev is None:
            return error("INVALID_REQUEST", f"no event {event_id}: it may have been dropped as old",
                         {"field": "event_id"}, 404)
        return JSONResponse(ev.view())

    # --- live updates -----------------------------------------------------------------------
    async def ws(self, websocket: WebSocket) -> None:
        """The board's events as JSON text frames: a snapshot first, then every change."""
        await websocket.accept()
        if self.operator(websocket) is None:           # accepted first, so the page reads why (4401) and logs in
            await websocket.close(code=4401, reason="log in first")
            return
        loop = asyncio.get_running_loop()
        events: asyncio.Queue = asyncio.Queue(maxsize=2000)

        def push(event: dict) -> None:
            def put() -> None:
                if events.full():
                    while not events.empty():
                        events.get_nowait()
                    events.put_nowait({"type": "resync"})
                else:
                    events.put_nowait(event)
            loop.call_soon_threadsafe(put)

        async def send() -> None:
            await websocket.send_text(json.dumps(self.board.snapshot()))
            while True:
                ev = await events.get()
                if ev.get("type") == "resync":
                    ev = self.board.snapshot()
                await websocket.send_text(json.dumps(plain(ev)))

        async def closed() -> None:
            # the page sends nothing: what arrives is its disconnect, or the server's own at shutdown
            while (await websocket.receive())["type"] != "websocket.disconnect":
                pass

        self.board.subscribe(push)
        tasks = [asyncio.ensure_future(send()), asyncio.ensure_future(closed())]
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for t in done:
                exc = None if t.cancelled() else t.exception()
                if exc is not None and not isinstance(exc, (WebSocketDisconnect, RuntimeError, ConnectionError)):
                    raise exc
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            self.board.unsubscribe(push)

