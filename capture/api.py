"""The daemon's HTTP API (FastAPI; served by uvicorn from ``hairbooth daemon``): the one control router that the
booth page, the technician console, ``hairbooth shoot`` and any script use. Every answer is JSON (errors:
``{"error": "<one line>"}``, whoever asked and however they authenticated).

Open (read-only status, no credentials):

=========================================  ======================================================================
``GET  /api/health``                       daemon up, rig id, busy (what it is doing), last shot, pipeline counts
``GET  /api/rig``                          rig id, settings, trigger health, cameras in rig order: serial, position,
                                           bus, connection, battery, free shots, settings, settings differences,
                                           last error (statuses are not re-read from the cameras during a shot)
``GET  /api/shots``                        shots newest first (``?limit=N``, 1..1000): id, where (stored / failed /
                                           staging), kind (hair / calibration), status, trigger time, cameras
                                           ok / expected, state, pipeline
``GET  /api/shots/{id}``                   kind, manifest, capture state and history, pipeline jobs, file list
``GET  /api/pipeline``                     queue counts and the latest jobs (state, timings, error, progress)
``GET  /api/events``                       server-sent events (``id:``, ``event:``, ``data:`` JSON); resume with
                                           the ``Last-Event-ID`` header (or ``?last_event_id=``); a ``: keep-alive``
                                           comment every ``keepalive_s``. Event kinds: :mod:`capture.events`
=========================================  ======================================================================

Control (a credential, see below; 401 without a valid one, 429 after too many wrong ones from that address, 403 when
its role may not):

=========================================  ======================================================================
``POST /api/shots``                        ``shoot``: start a shot -> 202 ``{"id", "event_id", "events",
                                           "stages"}`` (``event_id``: the last event before the shot, to follow it
                                           from; ``stages``: the pipeline's stage names, if it declares them); 409
                                           while another shot runs; 429 with ``Retry-After`` beyond
                                           ``api.booth_shots_per_minute`` booth shots a minute (the console is
                                           not limited). JSON body ``{"kind": "calibration"}`` optional
                                           (``calibrate`` too; default ``hair``): a shot of the calibration
                                           target, stored and never reconstructed
``POST /api/shots/{id}/pipeline``          ``pipeline``: re-run the pipeline of a stored hair shoot; JSON body
                                           ``{"stage": "<name>"}`` optional (one of the declared stages) -> 202
                                           job; 409 if one is pending, the shoot is a calibration shoot or
                                           its manifest is damaged (the answer says why, in one line)
``POST /api/shots/{id}/pipeline/cancel``   ``pipeline``: cancel the shoot's pending job -> the job (``cancelled``,
                                           or ``running`` with ``cancelling`` until its next progress report);
                                           409 when it has no queued or running job
``POST /api/trigger-test``                 ``trigger``: ``{"channel": N}`` or ``{"all": true}`` -> fire report
                                           with ``spread_ms`` (first to last line assertion) and
                                           ``feedback_spread_ms``
``POST /api/rig/apply-settings``           ``rig``: push the rig's settings to every camera now -> ``applied``
                                           (serials now matching), ``unsupported`` (serial -> setting -> why the
                                           body cannot), ``errors``, ``settings_differences``; 409 during a shot
``POST /api/abort``                        ``abort``: stop the running shot at its next step
``GET  /api/shots/{id}/files/{path}``      ``files``: one file of that shot (images, calibration, manifest,
                                           results; photos of people, so not open). ``result`` only: the
                                           hairstyle and reference photo of a shot this client started.
                                           Absolute paths, ``..``, symlinks leading out of the shoot and names
                                           the file system refuses (too long) are 404
=========================================  ======================================================================

Bounded input (:mod:`capture.limits`): every request body is capped while it is read, chunked or not (413;
64 KiB unless :func:`create_app` is told otherwise, per route); a JSON body nested deeper than
:data:`capture.limits.MAX_JSON_DEPTH` is 422. Any other failure is ``500 {"error": "internal error",
"error_id": "<id>"}``, the traceback logged under that id (nothing of the server's files or code in the answer).

Who is asking is resolved by an :class:`Auth` over pluggable :class:`AuthProvider` s, tried in order, each
turning a request into a :class:`Principal` (a role from :data:`ROLES` and what it has started) or passing:
:class:`BearerTokens` reads ``Authorization: Bearer <token>`` against the rig config's ``[api]`` hashes
(scrypt; verified tokens are remembered by their SHA-256 so a poll does not cost an scrypt each time; a value
that is no token is refused without one; wrong tokens are limited per client address, 429 with ``Retry-After``,
:mod:`capture.clients`); the web console adds its browser sessions (cookie, and the CSRF token on every unsafe
method) from ``ui.web``.
The booth role may start shots and see the results of the shots it started (the booth tablet stands in a
public room); the console role may do everything.
"""

import asyncio
import contextlib
import errno
import hashlib
import json
import logging
import math
import secrets
import threading
from collections.abc import AsyncIterator, Callable, Collection, Mapping, MutableSequence, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Protocol

from fastapi import APIRouter, Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, StreamingResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from capture.calibration import CalibrationMissing
from capture.clients import FailureLimiter, RateLimit, client_address, parse_networks
from capture.daemon import Daemon, DaemonBusy, DaemonNotStarted, NotAHairShoot, ShootDamaged, UnknownChannel
from capture.errors import CaptureError
from capture.kinds import SHOT_KINDS, UnknownShotKind
from capture.limits import DEFAULT_BODY_LIMIT, MAX_JSON_DEPTH, BodyLimits, JsonTooDeep, loads_bounded
from capture.queue import JobNotFound, QueueBusy
from capture.store import ShotNotFound
from rig.errors import RigError
from rig.secrets import TOKEN_CHARS, looks_like_token, verify_secret

__all__ = ["MIME_TYPES", "PERMISSIONS", "ROLES", "ApiError", "Auth", "AuthProvider", "BearerTokens", "InternalErrors",
           "Principal", "control_router", "create_app", "install_error_handlers", "json_body", "list_shots",
           "lookup_shot_file"]

log = logging.getLogger(__name__)

#: every action a role may be allowed: the control router's and the web pages' (results, decisions, views)
PERMISSIONS = frozenset({"shoot", "calibrate", "result", "decide", "files", "pipeline", "trigger", "abort", "rig", "shots",
                         "summary", "wire-log", "faults", "calibration", "pairing"})
#: role -> what it may do
ROLES: Mapping[str, frozenset[str]] = {"booth": frozenset({"shoot", "result", "decide"}), "console": PERMISSIONS}
#: media types of shoot files by extension (anything else is ``application/octet-stream``)
MIME_TYPES: Mapping[str, str] = {
    ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".png": "image/png", ".json": "application/json",
    ".txt": "text/plain; charset=utf-8", ".usda": "text/plain; charset=utf-8"}  # fmt: skip
_MAX_SHOTS = 1000


class ApiError(Exception):
    """An answer other than success: ``status`` (HTTP), the one-line message, extra response ``headers``.

    Subclasses may fix ``status`` as a class attribute (the web pages' errors do).
    """

    status: int = 400

    def __init__(self, message: str, *, status: int | None = None, headers: Mapping[str, str] | None = None) -> None:
        super().__init__(" ".join(message.split()))
        if status is not None:
            self.status = status
        self.headers = dict(headers or {})


# ---------------------------------------------------------------------------------------------- who is asking
@dataclass(frozen=True)
class Principal:
    """Who a request comes from: a ``role`` of :data:`ROLES`, as a named credential.

    ``name`` says which credential in answers (``"booth token"``, ``"booth page"``); ``via`` says how the
    request came, for logs and cancel reasons (``"through the API (console token)"``, ``"from the console"``);
    ``hint`` ends a refusal (what to do instead); ``shots`` are the shots this client started, where the
    credential remembers them (a browser session does; a token does not: None).
    """

    role: str
    name: str
    via: str
    hint: str = ""
    shots: MutableSequence[str] | None = None

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ValueError(f"unknown role {self.role!r} (roles: {', '.join(ROLES)})")

    def may(self, action: str) -> bool:
        return action in ROLES[self.role]

    def refusal(self, action: str) -> ApiError:
        return ApiError(f"the {self.name} may not {action}{self.hint}", status=403)

    def sees(self, shot_id: str) -> bool:
        """A principal that may read every shot's files sees every shot; any other only the shots it started."""
        return self.may("files") or (self.shots is not None and shot_id in self.shots)

    def check_sees(self, shot_id: str) -> None:
        if not self.sees(shot_id):
            raise ApiError(f"shot {shot_id} was not taken from this {self.name}", status=403)

    def remember(self, shot_id: str) -> None:
        """Note a shot this client started (its results become visible to it), where the credential keeps shots."""
        if self.shots is not None:
            self.shots.append(shot_id)


class AuthProvider(Protocol):
    """One way to authenticate: ``principal(request)`` is the request's principal, None when the request does not
    carry this kind of credential (the next provider is asked), or raises :class:`ApiError` when it carries a bad one.

    ``how`` tells a client how to authenticate this way (in the 401 answer); ``challenge`` is the
    ``WWW-Authenticate`` value for that answer, if any.
    """

    @property
    def how(self) -> str: ...

    @property
    def challenge(self) -> str | None: ...

    def principal(self, request: Request) -> Principal | None: ...


class BearerTokens:
    """``Authorization: Bearer <token>``: the booth or console token, checked against the config's scrypt hashes
    (:func:`rig.secrets.verify_secret`) with a small cache of verified tokens. Tokens are sent explicitly, never
    by the browser on its own, so they need no CSRF check.

    A value that cannot be a token (:func:`rig.secrets.looks_like_token`) is 401 without an scrypt. Wrong tokens
    are counted per client address (:func:`capture.clients.client_address` over ``api.trusted_proxies``) by
    ``limiter`` (:class:`capture.clients.FailureLimiter`, shared with the console login where there is one): an
    address over its limit gets 429 with ``Retry-After`` and its tokens are not checked until then, except a
    token this daemon has already verified (the cache: no scrypt, and a 256-bit token cannot be guessed), so a
    booth that shares its address with a guesser keeps working."""

    how = "send Authorization: Bearer <token>"
    challenge = "Bearer"

    def __init__(self, api_config: object, *, limiter: FailureLimiter | None = None) -> None:
        self._hashes = {"console": getattr(api_config, "console_token_hash", None),
                        "booth": getattr(api_config, "booth_token_hash", None)}
        self.trusted_proxies = parse_networks(getattr(api_config, "trusted_proxies", ()))
        self.limiter = limiter if limiter is not None else FailureLimiter()  # (an empty one is falsy: it has a len)
        self._known: dict[str, str] = {}
        self._lock = threading.Lock()

    def known(self, token: str) -> str | None:
        """The role of a token this daemon has already verified (no scrypt), else None."""
        with self._lock:
            return self._known.get(hashlib.sha256(token.encode("utf-8")).hexdigest())

    def role(self, token: str) -> str | None:
        """The role whose hash ``token`` matches (an scrypt per configured hash unless cached), else None."""
        role = self.known(token)
        if role is not None:
            return role
        for role, stored in self._hashes.items():
            if stored and verify_secret(token, stored):
                with self._lock:
                    if len(self._known) > 64:
                        self._known.clear()
                    self._known[hashlib.sha256(token.encode("utf-8")).hexdigest()] = role
                return role
        return None

    def principal(self, request: Request) -> Principal | None:
        header = request.headers.get("authorization")
        if header is None:
            return None
        scheme, _, token = header.partition(" ")
        token = token.strip()
        if scheme.lower() != "bearer" or not token:
            raise ApiError("malformed Authorization header: expected Bearer <token>", status=401,
                           headers={"WWW-Authenticate": "Bearer"})
        role = self.known(token)
        if role is None:
            role = self._check(token, client_address(request.scope, self.trusted_proxies))
        return Principal(role, f"{role} token", f"through the API ({role} token)",
                         " (it may only start shots)" if role == "booth" else "")

    def _check(self, token: str, address: str) -> str:
        invalid = {"WWW-Authenticate": 'Bearer error="invalid_token"'}
        if not looks_like_token(token):
            raise ApiError(f"invalid token (a token is {TOKEN_CHARS} URL-safe characters, from rig.secrets.new_token)",
                           status=401, headers=invalid)
        wait = self.limiter.wait_s(address)
        if wait > 0:
            secs = math.ceil(wait)
            log.warning("token from %s refused: rate limited for %d s after wrong tokens", address, secs)
            raise ApiError(f"too many wrong tokens from this address: try again in {secs} s", status=429,
                           headers={"Retry-After": str(secs)})
        with self.limiter.checking():
            role = self.role(token)
        if role is None:
            self.limiter.failure(address)
            log.warning("wrong token from %s", address)
            raise ApiError("invalid token", status=401, headers=invalid)
        self.limiter.success(address)
        return role


class Auth:
    """The providers, tried in order; :meth:`require` is the FastAPI dependency of a route that needs ``action``."""

    def __init__(self, *providers: AuthProvider) -> None:
        if not providers:
            raise ValueError("Auth needs at least one provider")
        self.providers = providers

    def principal(self, request: Request) -> Principal:
        """The request's principal (the first provider that recognises its credential); 401 when none does."""
        for p in self.providers:
            who = p.principal(request)
            if who is not None:
                return who
        challenges = [p.challenge for p in self.providers if p.challenge]
        raise ApiError("authentication required: " + ", or ".join(p.how for p in self.providers), status=401,
                       headers={"WWW-Authenticate": challenges[0]} if challenges else None)

    def require(self, action: str) -> Callable[[Request], Principal]:
        """A dependency: the request's principal, which must be allowed ``action`` (403 otherwise)."""
        if action not in PERMISSIONS:
            raise ValueError(f"unknown action {action!r} (actions: {', '.join(sorted(PERMISSIONS))})")

        def check(request: Request) -> Principal:
            who = self.principal(request)
            if not who.may(action):
                raise who.refusal(action)
            return who

        return check


# ---------------------------------------------------------------------------------------------- errors and input
def _status_of(exc: Exception) -> int:
    if isinstance(exc, ShotNotFound | JobNotFound):
        return 404
    if isinstance(exc, DaemonBusy | QueueBusy | NotAHairShoot | ShootDamaged):
        return 409
    if isinstance(exc, UnknownChannel | UnknownShotKind):
        return 422
    if isinstance(exc, CalibrationMissing | DaemonNotStarted | RigError):
        return 503
    return 500 if not isinstance(exc, CaptureError) else 400


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _internal_error(request_line: str, exc: BaseException) -> JSONResponse:
    """Log ``exc`` with its traceback under a new error id; the answer names only that id."""
    error_id = secrets.token_hex(6)
    log.error("internal error %s on %s: %s", error_id, request_line, type(exc).__name__, exc_info=exc)
    return JSONResponse({"error": "internal error", "error_id": error_id}, status_code=500)


class InternalErrors:
    """ASGI middleware: an exception no handler answered becomes :func:`_internal_error`'s 500 (logged once,
    here, and not raised on to the server, which would log it again without the id). After the response has
    started there is no status left to send: the error is logged and the connection ends."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def watched_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, receive, watched_send)
        except Exception as exc:
            response = _internal_error(f"{scope.get('method')} {scope.get('path')}", exc)
            if not started:
                await response(scope, receive, send)


def install_error_handlers(app: FastAPI) -> None:
    """Answer every error of ``app`` as ``{"error": "<one line>"}`` with its status; anything unexpected as
    ``500 {"error": "internal error", "error_id": ...}`` (:class:`InternalErrors`, added here as middleware, plus
    the same answer for a failure outside it)."""

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        return JSONResponse({"error": str(exc)}, status_code=exc.status, headers=exc.headers or None)

    @app.exception_handler(CaptureError)
    async def _capture_error(request: Request, exc: CaptureError) -> JSONResponse:
        return JSONResponse({"error": _one_line(exc)}, status_code=_status_of(exc))

    @app.exception_handler(RigError)
    async def _rig_error(request: Request, exc: RigError) -> JSONResponse:
        return JSONResponse({"error": _one_line(exc)}, status_code=503)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return JSONResponse({"error": str(exc.detail)}, status_code=exc.status_code, headers=getattr(exc, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        first = exc.errors()[0] if exc.errors() else {}
        where = ".".join(str(p) for p in first.get("loc", ()))
        return JSONResponse({"error": f"invalid request: {where}: {first.get('msg', 'invalid')}"}, status_code=422)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        return _internal_error(f"{request.method} {request.url.path}", exc)

    app.add_middleware(InternalErrors)


async def json_body(request: Request, *, max_depth: int = MAX_JSON_DEPTH) -> dict[str, Any]:
    """The request's JSON object body (``{}`` when empty), nested at most ``max_depth`` deep; 422 for anything
    else. (Its size is capped by :class:`capture.limits.BodyLimits` while it is read.)"""
    raw = await request.body()
    if not raw.strip():
        return {}
    try:
        body = loads_bounded(raw, max_depth=max_depth)
    except JsonTooDeep as exc:
        raise ApiError(f"request body: {exc}", status=422) from None
    except ValueError:
        raise ApiError("request body must be JSON", status=422) from None
    if not isinstance(body, dict):
        raise ApiError("request body must be a JSON object", status=422)
    return body


def lookup_shot_file(daemon: Daemon, shot_id: str, path: str) -> Path:
    """The file ``path`` of shot ``shot_id`` (:meth:`Daemon.shot_file`); a name the file system cannot even
    look up (too long, say) is as absent as any other: :class:`ShotNotFound` (404)."""
    try:
        return daemon.shot_file(shot_id, path)
    except (OSError, ValueError) as exc:
        if isinstance(exc, OSError) and exc.errno != errno.ENAMETOOLONG:
            raise  # the store itself failing (permissions, I/O) is the server's error, not a missing file
        shown = path if len(path) <= 80 else path[:80] + "..."
        raise ShotNotFound(f"shot {shot_id}: no file {shown!r} (not a name the file system accepts)") from None


def list_shots(daemon: Daemon, limit: int) -> list[dict[str, Any]]:
    """The daemon's shots, newest first, at most ``limit`` (clamped to 1..1000)."""
    return daemon.shots(limit=max(1, min(limit, _MAX_SHOTS)))


# ---------------------------------------------------------------------------------------------- the router
def control_router(daemon: Daemon, auth: Auth, *, stages: Sequence[str] | None = None,
                   result_files: Callable[[str], Collection[str]] | None = None,
                   keepalive_s: float = 15.0) -> APIRouter:
    """The ``/api`` routes of ``daemon`` (module docstring), each control route guarded by ``auth``.

    ``stages``: the pipeline's stage names (a re-run's ``stage`` must be one; None: not checked here).
    ``result_files(shot_id)``: the files of a stored shot that are its result (what a principal with ``result``
    but not ``files`` may load from the shots it started); None: no such files.
    ``keepalive_s``: SSE keep-alive comment period.
    """
    router = APIRouter()
    declared = tuple(stages or ())
    booth_shots = RateLimit(int(getattr(daemon.config.api, "booth_shots_per_minute", 6)), 60.0)
    # the principal each route needs (evaluated now: this module has no `from __future__ import annotations`, so
    # FastAPI sees the dependency objects themselves)
    Anyone = Annotated[Principal, Depends(auth.principal)]
    AsShoot = Annotated[Principal, Depends(auth.require("shoot"))]
    AsPipeline = Annotated[Principal, Depends(auth.require("pipeline"))]
    AsTrigger = Annotated[Principal, Depends(auth.require("trigger"))]
    AsRig = Annotated[Principal, Depends(auth.require("rig"))]
    AsAbort = Annotated[Principal, Depends(auth.require("abort"))]

    # ------------------------------------------------------------------ open endpoints
    @router.get("/api/health")
    def health() -> dict[str, Any]:
        s = daemon.status()
        return {"ok": s["running"], **s}

    @router.get("/api/rig")
    def rig() -> dict[str, Any]:
        return daemon.rig()

    @router.get("/api/shots")
    def shots(limit: int = 100) -> dict[str, Any]:
        return {"shots": list_shots(daemon, limit)}

    @router.get("/api/shots/{shot_id}")
    def shot(shot_id: str) -> dict[str, Any]:
        return daemon.shot(shot_id)

    @router.get("/api/pipeline")
    def pipeline() -> dict[str, Any]:
        return daemon.pipeline()

    # ------------------------------------------------------------------ control endpoints
    @router.get("/api/shots/{shot_id}/files/{path:path}")
    def shot_file(shot_id: str, path: str, who: Anyone) -> FileResponse:
        # the photos are of people: all files with `files`; with `result` only, a shot's result, to the one who took it
        if not who.may("files"):
            if not who.may("result"):
                raise who.refusal("files")
            who.check_sees(shot_id)
            if path not in (result_files(shot_id) if result_files is not None else ()):
                raise ApiError(f"the {who.name} may only load its hairstyle and reference photo", status=403)
        p = lookup_shot_file(daemon, shot_id, path)
        return FileResponse(p, media_type=MIME_TYPES.get(p.suffix.lower(), "application/octet-stream"),
                            headers={"Cache-Control": "private, no-cache"})

    @router.post("/api/shots", status_code=202)
    async def start_shot(request: Request, who: AsShoot) -> dict[str, Any]:
        body = await json_body(request)
        kind = body.get("kind", "hair")
        if not isinstance(kind, str):
            raise ApiError(f"kind must be a string ({' or '.join(SHOT_KINDS)}), not {json.dumps(kind)}", status=422)
        if kind == "calibration" and not who.may("calibrate"):
            raise ApiError(f"the {who.name} may not start a calibration shot", status=403)
        if who.role == "booth" and daemon.busy is None:  # (a shot refused as busy is no shot: not counted)
            wait = booth_shots.take()
            if wait > 0:
                secs = math.ceil(wait)
                log.warning("booth shot refused %s: more than %d in a minute", who.via, booth_shots.count)
                raise ApiError(f"too many photos in a short time (at most {booth_shots.count} a minute from the booth): "
                               f"try again in {secs} s", status=429, headers={"Retry-After": str(secs)})
        before = daemon.events.last_id
        sid = await asyncio.to_thread(daemon.shoot, kind)
        who.remember(sid)
        log.info("%s shot %s started %s", kind, sid, who.via)
        return {"id": sid, "event_id": before, "events": f"/api/events?last_event_id={before}", "stages": list(declared)}

    @router.post("/api/shots/{shot_id}/pipeline", status_code=202)
    async def rerun(shot_id: str, request: Request, who: AsPipeline) -> dict[str, Any]:
        body = await json_body(request)
        stage = body.get("stage")
        if stage is not None and (not isinstance(stage, str) or not stage.strip()):
            raise ApiError("stage must be a non-empty string", status=422)
        if stage is not None and declared and stage not in declared:
            raise ApiError(f"unknown stage {stage!r} (stages: {', '.join(declared)})", status=422)
        job = await asyncio.to_thread(daemon.rerun_pipeline, shot_id, stage)
        log.info("pipeline of shot %s re-queued %s%s", shot_id, who.via, f" (stage {stage})" if stage else "")
        return job.to_json()

    @router.post("/api/shots/{shot_id}/pipeline/cancel")
    async def cancel_pipeline(shot_id: str, who: AsPipeline) -> dict[str, Any]:
        job = await asyncio.to_thread(daemon.cancel_pipeline, shot_id, reason=who.via)
        if job is None:
            raise ApiError(f"shot {shot_id} has no queued or running pipeline job to cancel", status=409)
        log.info("pipeline job %d of shot %s cancelled %s (%s)", job.id, shot_id, who.via, job.state)
        return job.to_json()

    @router.post("/api/trigger-test")
    async def trigger_test(request: Request, who: AsTrigger) -> dict[str, Any]:
        body = await json_body(request)
        channel = body.get("channel")
        if channel is None and body.get("all") is not True:
            raise ApiError('give {"channel": N} or {"all": true}', status=422)
        if channel is not None and (isinstance(channel, bool) or not isinstance(channel, int)):
            raise ApiError(f"channel must be an integer, got {channel!r}", status=422)
        return await asyncio.to_thread(daemon.trigger_test, channel)

    @router.post("/api/rig/apply-settings")
    async def apply_settings(who: AsRig) -> dict[str, Any]:
        out = await asyncio.to_thread(daemon.apply_settings)
        log.info("rig settings pushed to every camera %s", who.via)
        return out

    @router.post("/api/abort")
    def abort(who: AsAbort) -> dict[str, Any]:
        aborting = daemon.abort()
        if aborting:
            log.info("shot abort requested %s", who.via)
        return {"aborting": aborting}

    # ------------------------------------------------------------------ events
    @router.get("/api/events")
    async def events(request: Request, last_event_id: int | None = None) -> StreamingResponse:
        header = request.headers.get("last-event-id")
        lid = last_event_id
        if header is not None:
            try:
                lid = int(header.strip())
            except ValueError:
                raise ApiError(f"Last-Event-ID must be an integer event id, got {header!r}", status=422) from None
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

    return router


def create_app(daemon: Daemon, *, auth: Auth | None = None, stages: Sequence[str] | None = None,
               result_files: Callable[[str], Collection[str]] | None = None, keepalive_s: float = 15.0,
               body_limit: int = DEFAULT_BODY_LIMIT, body_limits: Mapping[str, int] | None = None) -> FastAPI:
    """The API app of ``daemon``: JSON errors, bodies capped while read and the :func:`control_router`.

    ``auth`` defaults to the config's bearer tokens (:class:`BearerTokens`); ``body_limit`` is the most bytes
    of body any route accepts, ``body_limits`` the exceptions (exact path -> bytes; :class:`BodyLimits`); the
    other arguments are :func:`control_router`'s.
    """
    app = FastAPI(title="hairbooth capture daemon", version="1", docs_url="/api/docs", openapi_url="/api/openapi.json",
                  redoc_url=None)
    # middleware added later runs outside: the body limits answer their 413 themselves, inside the error contract
    app.add_middleware(BodyLimits, default=body_limit, routes=body_limits)
    install_error_handlers(app)
    app.include_router(control_router(daemon, auth or Auth(BearerTokens(daemon.config.api)), stages=stages,
                                      result_files=result_files, keepalive_s=keepalive_s))
    return app
