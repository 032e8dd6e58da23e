"""The daemon's HTTP API (FastAPI; served by uvicorn from ``hairbooth daemon``). The booth page and the
technician console are built on these endpoints; every answer is JSON (errors: ``{"error": "<one line>"}``).

Open (read-only status, no token):

=========================================  ======================================================================
``GET  /api/health``                       daemon up, rig id, busy (what it is doing), last shot, pipeline counts
``GET  /api/rig``                          rig id, settings, trigger health, cameras in rig order: serial, position,
                                           bus, connection, battery, free shots, settings, settings differences,
                                           last error (statuses are not re-read from the cameras during a shot)
``GET  /api/shots``                        shots newest first (``?limit=N``): id, where (stored / failed /
                                           staging), kind (hair / calibration), status, trigger time, cameras
                                           ok / expected, state, pipeline
``GET  /api/shots/{id}``                   kind, manifest, capture state and history, pipeline jobs, file list
``GET  /api/pipeline``                     queue counts and the latest jobs (state, timings, error, progress)
``GET  /api/events``                       server-sent events (``id:``, ``event:``, ``data:`` JSON); resume with
                                           the ``Last-Event-ID`` header (or ``?last_event_id=``); a ``: keep-alive``
                                           comment every ``keepalive_s``. Event kinds: :mod:`capture.events`
=========================================  ======================================================================

Control (``Authorization: Bearer <token>``; 401 without a valid token, 403 when the role may not):

=========================================  ======================================================================
``POST /api/shots``                        booth or console: start a shot -> 202 ``{"id", "event_id"}``
                                           (``event_id``: the last event before the shot, to follow it from);
                                           409 while another shot runs. JSON body ``{"kind": "calibration"}``
                                           optional (console only; default ``hair``): a shot of the
                                           calibration target, stored and never reconstructed
``POST /api/shots/{id}/pipeline``          console: re-run the pipeline of a stored hair shoot; JSON body
                                           ``{"stage": "<name>"}`` optional -> 202 job; 409 if one is pending
                                           or the shoot is a calibration shoot
``POST /api/shots/{id}/pipeline/cancel``   console: cancel the shoot's pending job -> the job (``cancelled``, or
                                           ``running`` with ``cancelling`` until its next progress report);
                                           409 when it has no queued or running job
``POST /api/trigger-test``                 console: ``{"channel": N}`` or ``{"all": true}`` -> fire report with
                                           ``spread_ms`` (first to last line assertion) and ``feedback_spread_ms``
``POST /api/abort``                        console: stop the running shot at its next step
``GET  /api/shots/{id}/files/{path}``      console: one file of that shot (images, calibration, manifest, rejected
                                           frames; photos of people, so not open); absolute paths, ``..`` and
                                           symlinks leading out of the shoot are 404
=========================================  ======================================================================

Roles come from the rig config's ``[api]`` section, which holds only scrypt hashes: the booth token may
start shots and nothing else (the booth tablet stands in a public room); the console token may do
everything. Verified tokens are remembered by their SHA-256 so a poll does not cost an scrypt each time.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import json
import logging
import threading
from collections.abc import AsyncIterator
from typing import Any

from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, StreamingResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from capture.calibration import CalibrationMissing
from capture.daemon import Daemon, DaemonBusy, DaemonNotStarted, NotAHairShoot, UnknownChannel
from capture.errors import CaptureError
from capture.kinds import SHOT_KINDS, UnknownShotKind
from capture.queue import JobNotFound, QueueBusy
from capture.store import ShotNotFound
from rig.errors import RigError
from rig.secrets import verify_secret

__all__ = ["ROLES", "create_app"]

log = logging.getLogger(__name__)

#: role -> what it may do
ROLES = {"booth": frozenset({"shoot"}),
         "console": frozenset({"shoot", "calibrate", "pipeline", "trigger", "abort", "files"})}
_MIME = {".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".png": "image/png", ".json": "application/json",
         ".txt": "text/plain; charset=utf-8", ".ply": "application/octet-stream"}


class ApiError(Exception):
    def __init__(self, status: int, message: str, headers: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.message = message
        self.headers = headers


class _Auth:
    """Bearer-token roles from the config's hashes (``rig.secrets.verify_secret``), with a small verified cache."""

    def __init__(self, api_config: Any) -> None:
        self._hashes = {"console": getattr(api_config, "console_token_hash", None),
                        "booth": getattr(api_config, "booth_token_hash", None)}
        self._known: dict[str, str] = {}
        self._lock = threading.Lock()

    def role(self, token: str) -> str | None:
        key = hashlib.sha256(token.encode("utf-8")).hexdigest()
        with self._lock:
            if key in self._known:
                return self._known[key]
        for role, stored in self._hashes.items():
            if stored and verify_secret(token, stored):
                with self._lock:
                    if len(self._known) > 64:
                        self._known.clear()
                    self._known[key] = role
                return role
        return None

    def require(self, action: str) -> Any:
        def check(request: Request) -> str:
            header = request.headers.get("authorization", "")
            scheme, _, token = header.partition(" ")
            if not header:
                raise ApiError(401, "authentication required: send Authorization: Bearer <token>",
                               {"WWW-Authenticate": "Bearer"})
            if scheme.lower() != "bearer" or not token.strip():
                raise ApiError(401, "malformed Authorization header: expected Bearer <token>", {"WWW-Authenticate": "Bearer"})
            role = self.role(token.strip())
            if role is None:
                raise ApiError(401, "invalid token", {"WWW-Authenticate": 'Bearer error="invalid_token"'})
            if action not in ROLES[role]:
                extra = " (it may only start shots)" if role == "booth" else ""
                raise ApiError(403, f"the {role} token may not {action}{extra}")
            return role

        return check


def _status_of(exc: Exception) -> int:
    if isinstance(exc, ShotNotFound | JobNotFound):
        return 404
    if isinstance(exc, DaemonBusy | QueueBusy | NotAHairShoot):
        return 409
    if isinstance(exc, UnknownChannel | UnknownShotKind):
        return 422
    if isinstance(exc, CalibrationMissing | DaemonNotStarted | RigError):
        return 503
    return 500 if not isinstance(exc, CaptureError) else 400


def create_app(daemon: Daemon, *, keepalive_s: float = 15.0) -> FastAPI:
    """The API of ``daemon`` (see the module docstring). ``keepalive_s``: SSE keep-alive comment period."""
    app = FastAPI(title="hairbooth capture daemon", version="1", docs_url="/api/docs", openapi_url="/api/openapi.json",
                  redoc_url=None)
    auth = _Auth(daemon.config.api)

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        return JSONResponse({"error": exc.message}, status_code=exc.status, headers=exc.headers)

    @app.exception_handler(CaptureError)
    async def _capture_error(request: Request, exc: CaptureError) -> JSONResponse:
        return JSONResponse({"error": " ".join(str(exc).split())}, status_code=_status_of(exc))

    @app.exception_handler(RigError)
    async def _rig_error(request: Request, exc: RigError) -> JSONResponse:
        return JSONResponse({"error": " ".join(str(exc).split())}, status_code=503)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return JSONResponse({"error": str(exc.detail)}, status_code=exc.status_code, headers=getattr(exc, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        first = exc.errors()[0] if exc.errors() else {}
        where = ".".join(str(p) for p in first.get("loc", ()))
        return JSONResponse({"error": f"invalid request: {where}: {first.get('msg', 'invalid')}"}, status_code=422)

    async def _json_body(request: Request) -> dict[str, Any]:
        raw = await request.body()
        if not raw.strip():
            return {}
        try:
            body = json.loads(raw)
        except ValueError:
            raise ApiError(422, "request body must be JSON") from None
        if not isinstance(body, dict):
            raise ApiError(422, "request body must be a JSON object")
        return body

    # ------------------------------------------------------------------ open endpoints
    @app.get("/api/health")
    def health() -> dict[str, Any]:
        s = daemon.status()
        return {"ok": s["running"], **s}

    @app.get("/api/rig")
    def rig() -> dict[str, Any]:
        return daemon.rig()

    @app.get("/api/shots")
    def shots(limit: int = 100) -> dict[str, Any]:
        return {"shots": daemon.shots(limit=max(1, min(limit, 1000)))}

    @app.get("/api/shots/{shot_id}")
    def shot(shot_id: str) -> dict[str, Any]:
        return daemon.shot(shot_id)

    @app.get("/api/shots/{shot_id}/files/{path:path}")
    def shot_file(shot_id: str, path: str, role: str = Depends(auth.require("files"))) -> FileResponse:
        # the photos are of people: console only (the booth page reads its own result through /web, per session)
        p = daemon.shot_file(shot_id, path)
        return FileResponse(p, media_type=_MIME.get(p.suffix.lower(), "application/octet-stream"))

    @app.get("/api/pipeline")
    def pipeline() -> dict[str, Any]:
        return daemon.pipeline()

    # ------------------------------------------------------------------ control endpoints
    @app.post("/api/shots", status_code=202)
    async def start_shot(request: Request, role: str = Depends(auth.require("shoot"))) -> dict[str, Any]:
        body = await _json_body(request)
        kind = body.get("kind", "hair")
        if not isinstance(kind, str):
            raise ApiError(422, f"kind must be a string ({' or '.join(SHOT_KINDS)}), not {json.dumps(kind)}")
        if kind == "calibration" and "calibrate" not in ROLES[role]:
            raise ApiError(403, f"the {role} token may not start a calibration shot")
        before = daemon.events.last_id
        sid = await asyncio.to_thread(daemon.shoot, kind)
        log.info("%s shot %s started through the API (%s token)", kind, sid, role)
        return {"id": sid, "event_id": before, "events": f"/api/events?last_event_id={before}"}

    @app.post("/api/shots/{shot_id}/pipeline", status_code=202)
    async def rerun(shot_id: str, request: Request, role: str = Depends(auth.require("pipeline"))) -> dict[str, Any]:
        body = await _json_body(request)
        stage = body.get("stage")
        if stage is not None and (not isinstance(stage, str) or not stage.strip()):
            raise ApiError(422, "stage must be a non-empty string")
        job = await asyncio.to_thread(daemon.rerun_pipeline, shot_id, stage)
        return job.to_json()

    @app.post("/api/shots/{shot_id}/pipeline/cancel")
    async def cancel_pipeline(shot_id: str, role: str = Depends(auth.require("pipeline"))) -> dict[str, Any]:
        job = await asyncio.to_thread(daemon.cancel_pipeline, shot_id, reason="through the API (console token)")
        if job is None:
            raise ApiError(409, f"shot {shot_id} has no queued or running pipeline job to cancel")
        return job.to_json()

    @app.post("/api/trigger-test")
    async def trigger_test(request: Request, role: str = Depends(auth.require("trigger"))) -> dict[str, Any]:
        body = await _json_body(request)
        channel = body.get("channel")
        if channel is None and body.get("all") is not True:
            raise ApiError(422, 'give {"channel": N} or {"all": true}')
        if channel is not None and (isinstance(channel, bool) or not isinstance(channel, int)):
            raise ApiError(422, f"channel must be an integer, got {channel!r}")
        return await asyncio.to_thread(daemon.trigger_test, channel)

    @app.post("/api/abort")
    def abort(role: str = Depends(auth.require("abort"))) -> dict[str, Any]:
        return {"aborting": daemon.abort()}

    # ------------------------------------------------------------------ events
    @app.get("/api/events")
    async def events(request: Request, last_event_id: int | None = None) -> StreamingResponse:
        header = request.headers.get("last-event-id")
        lid = last_event_id
        if header is not None:
            try:
                lid = int(header.strip())
            except ValueError:
                raise ApiError(422, f"Last-Event-ID must be an integer event id, got {header!r}") from None
        sub = daemon.events.subscribe(last_event_id=lid)
        loop = asyncio.get_running_loop()
        wake = asyncio.Event()

        def waker() -> None:
            with contextlib.suppress(RuntimeError):  # the loop is gone: the stream is over anyway
                loop.call_soon_threadsafe(wake.set)

        sub.waker = waker

        async def stream() -> AsyncIterator[str]:
            try:
                yield "retry: 2000\n: connected\n\n"
                while not sub.closed:
                    wake.clear()
                    ev = sub.get_nowait()
                    while ev is not None:
                        yield ev.sse()
                        ev = sub.get_nowait()
                    if sub.closed:
                        break
                    try:
                        await asyncio.wait_for(wake.wait(), keepalive_s)
                    except TimeoutError:
                        if await request.is_disconnected():
                            break
                        yield ": keep-alive\n\n"
            finally:
                sub.close()

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    return app
