"""A capture node: the cameras on one host's USB buses, served to the booth daemon over the LAN (FastAPI).

``hairbooth node --config node.toml`` runs :func:`create_node_app` under uvicorn. The node owns its cameras as
the daemon owns local ones — one :class:`~rig.cameras.worker.CameraWorker` thread per camera, at most
``cameras.max_downloads_per_bus`` downloads at a time on one USB bus — and the daemon drives them through
:class:`rig.cameras.remote.RemoteCamera`, which looks to the shot like any camera: the shot's arm, fire,
collect, verify and atomic commit stay one code path whatever host a camera hangs off.

API version 1 (every path under ``/v1``; JSON answers, errors ``{"error": "<one line>", "kind": ...}``):

==============================================  ===================================================================
``GET  /v1/version``                            ``{"api": 1, "versions": [1], "node": name}`` (no token needed)
``GET  /v1/health``                             node name, its clock (epoch s), every camera: serial, position,
                                                bus, open, last error
``POST /v1/cameras/{serial}/open``              open it (``timeouts.camera_open_s``) -> its status
``GET  /v1/cameras/{serial}/status``            connection, battery, free shots, settings
``GET  /v1/cameras/{serial}/settings``          its settings; ``PUT`` (the settings as JSON) pushes them
``POST /v1/cameras/{serial}/arm``               drain stale events (the next frame event is this shot's)
``POST /v1/cameras/{serial}/clock``             set its clock to the node's and read it back -> the reading and
                                                the node's time when it was taken (or ``{"reading": null}``)
``POST /v1/cameras/{serial}/trigger``           software trigger
``POST /v1/cameras/{serial}/wait?timeout_s=T``  wait up to T s (0 < T <= 600) for the new-frame event -> the ref;
                                                the node starts taking that frame off the card into its spool
``GET  /v1/cameras/{serial}/frames``            the frames on its card
``POST /v1/cameras/{serial}/download``          ``{"folder", "name", "capture_time"}``: the frame from the card into
                                                the node's spool (disk) -> ``{"id", "bytes", "sha256", "mime"}``
``GET  /v1/frames/{id}``                        the spooled frame, streamed from disk (``X-Frame-SHA256``,
                                                ``Content-Length``)
``DELETE /v1/frames/{id}``                      drop a spooled frame
``POST /v1/cameras/{serial}/delete``            the ref: delete it from the card (after the shoot is stored) and
                                                from the spool
``POST /v1/cameras/{serial}/keepalive``         a cheap call that keeps the body awake
``POST /v1/cameras/{serial}/close``             close it
==============================================  ===================================================================

Errors name their ``kind`` so the daemon raises the same camera errors a local adapter would: ``not-found``
(404 for an unknown serial too), ``timeout`` (504), ``disconnected`` (503), ``unsupported`` (422, with
``unsupported``: setting -> why), ``camera`` (502), ``bad-request`` (400/413/422), ``unauthorized`` (401),
``rate-limited`` (429, with ``Retry-After``: too many wrong tokens from that address).

Every path but ``/v1/version`` needs ``Authorization: Bearer <token>``: the token is checked against the
node's scrypt hash once, then by the SHA-256 of the verified token (``hmac.compare_digest``: constant time);
a value that is not even a token's shape is refused without an scrypt. Wrong bearer tokens are counted per address
(:class:`capture.clients.FailureLimiter`: an IPv6 client as its /64); past five in five minutes that address
is answered 429 without a check, for a lockout doubling from 30 s, so no one can guess the token or keep the
node busy with scrypts. The first check runs off the event loop. Over HTTPS when the node has a
certificate (``node.tls_cert`` / ``node.tls_key``). Request bodies are capped (:class:`capture.limits.BodyLimits`),
a frame ref's folder and name are bounded strings without control characters, and a spooled frame is served
from its file in chunks (never read whole into memory). The spool holds at most :data:`SPOOL_MAX_FRAMES`
frames; the oldest are dropped first (they are still on the cards).

``on_release`` (the mock rig's simulated trigger line, :mod:`ui.wiring`) adds ``POST /v1/mock/release``
``{"channels": [...], "t_ns": N}`` -> ``{"contacts": [[channel, t_ns], ...]}``: a replay node's bodies expose
when the booth host's simulated trigger fires, and their X-contact closures go back to its feedback inputs;
``mock_buses`` adds ``GET /v1/mock/buses`` (the simulated buses' bytes and busy windows, for benchmarks).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import logging
import math
import os
import secrets
import shutil
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from starlette.exceptions import HTTPException as StarletteHTTPException

from capture.clients import FailureLimiter
from capture.limits import BodyLimits, JsonTooDeep, loads_bounded
from rig.cameras.base import Camera, CameraSettings, CameraStatus, ClockReading, Frame, FrameRef
from rig.errors import CameraDisconnected, CameraError, CameraNotFound, CameraTimeout, CameraUnsupported
from rig.secrets import looks_like_token, verify_secret

__all__ = ["API_VERSION", "SPOOL_MAX_FRAMES", "NodeCameras", "create_node_app", "error_kind"]

log = logging.getLogger(__name__)

#: the API version this node serves (its paths are under ``/v1``)
API_VERSION = 1
#: spooled frames kept at most (oldest dropped first: a frame is also on its card until the shoot is stored)
SPOOL_MAX_FRAMES = 512
#: the longest frame wait one request may ask for, in seconds
MAX_WAIT_S = 600.0
_BODY_LIMIT = 16 * 1024


class ApiError(Exception):
    """A refused request: the one-line message and its HTTP ``status`` (``kind`` ``bad-request`` unless given)."""

    def __init__(self, message: str, *, status: int = 400, kind: str = "bad-request") -> None:
        super().__init__(" ".join(message.split()))
        self.status = status
        self.kind = kind


async def json_body(request: Request) -> dict[str, Any]:
    """The request's JSON object body (``{}`` when empty), nesting bounded; 422 for anything else (its size is
    capped by :class:`capture.limits.BodyLimits` while it is read)."""
    raw = await request.body()
    if not raw.strip():
        return {}
    try:
        body = loads_bounded(raw)
    except JsonTooDeep as exc:
        raise ApiError(f"request body: {exc}", status=422) from None
    except ValueError:
        raise ApiError("request body must be JSON", status=422) from None
    if not isinstance(body, dict):
        raise ApiError("request body must be a JSON object", status=422)
    return body


def _install_error_handlers(app: FastAPI) -> None:
    """Every error as ``{"error": "<one line>", "kind": ...}``; anything unexpected as 500 with an error id (the
    traceback logged under it, nothing of the node's files or code in the answer)."""

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        return JSONResponse({"error": str(exc), "kind": exc.kind}, status_code=exc.status)

    @app.exception_handler(CameraError)
    async def _camera_error(request: Request, exc: CameraError) -> JSONResponse:
        kind, status = error_kind(exc)
        body: dict[str, Any] = {"error": " ".join(exc.problem.split()), "kind": kind}
        if isinstance(exc, CameraUnsupported) and exc.unsupported:
            body["unsupported"] = dict(exc.unsupported)
        return JSONResponse(body, status_code=status)

    @app.exception_handler(OSError)
    async def _os_error(request: Request, exc: OSError) -> JSONResponse:  # a driver's or the spool's I/O error
        why = f"{exc.filename}: {exc.strerror}" if exc.filename and exc.strerror else " ".join(str(exc).split())
        return JSONResponse({"error": why or type(exc).__name__, "kind": "camera"}, status_code=502)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        why = str(exc.detail)
        if exc.status_code in (404, 405):
            why = f"{why}: {request.method} {request.url.path[:100]} (this node serves API v{API_VERSION} under /v1)"
        return JSONResponse({"error": why, "kind": "bad-request"}, status_code=exc.status_code)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        first = exc.errors()[0] if exc.errors() else {}
        where = ".".join(str(p) for p in first.get("loc", ()))
        return JSONResponse({"error": f"invalid request: {where}: {first.get('msg', 'invalid')}", "kind": "bad-request"},
                            status_code=422)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        error_id = secrets.token_hex(6)
        log.error("internal error %s on %s %s", error_id, request.method, request.url.path, exc_info=exc)
        return JSONResponse({"error": "internal error", "kind": "internal", "error_id": error_id}, status_code=500)


def error_kind(exc: BaseException) -> tuple[str, int]:
    """The wire ``kind`` and HTTP status of a camera call's failure."""
    if isinstance(exc, CameraNotFound):
        return "not-found", 404
    if isinstance(exc, CameraTimeout | TimeoutError):
        return "timeout", 504
    if isinstance(exc, CameraDisconnected):
        return "disconnected", 503
    if isinstance(exc, CameraUnsupported):
        return "unsupported", 422
    return "camera", 502


@dataclass(frozen=True)
class Spooled:
    """A frame the node downloaded from a card and keeps on disk until the daemon fetched it."""

    id: str
    serial: str
    path: Path
    ref: FrameRef
    size: int
    sha256: str
    mime: str

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "bytes": self.size, "sha256": self.sha256, "mime": self.mime,
                "ref": {"folder": self.ref.folder, "name": self.ref.name, "capture_time": self.ref.capture_time}}


class NodeCameras:
    """The node's cameras, each behind its worker thread; downloads bounded per bus; the frame spool.

    ``cameras``: serial -> camera; ``entries`` their rig entries (position, bus); ``worker_factory(camera)``
    (default :class:`~rig.cameras.worker.CameraWorker` with ``keepalive_s``); ``closers`` run at :meth:`close`.
    """

    def __init__(self, name: str, cameras: Mapping[str, Camera], entries: Sequence[Any], *, spool_dir: Path,
                 keepalive_s: float = 30.0, max_downloads_per_bus: int = 2, open_s: float = 10.0,
                 download_s: float = 30.0, worker_factory: Callable[[Camera], Any] | None = None,
                 closers: Sequence[Callable[[], None]] = ()) -> None:
        from rig.cameras.worker import CameraWorker

        self.name = name
        self.cameras = dict(cameras)
        self.entries = {e.serial: e for e in entries}
        self.open_s = float(open_s)
        self.download_s = float(download_s)
        make = worker_factory or (lambda cam: CameraWorker(cam, keepalive_s=keepalive_s, name=f"node-camera-{cam.serial}"))
        self.workers = {s: make(c) for s, c in self.cameras.items()}
        self.opened: dict[str, bool] = dict.fromkeys(self.cameras, False)
        self.errors: dict[str, str | None] = dict.fromkeys(self.cameras, None)
        self._bus_slots: dict[str, threading.BoundedSemaphore] = {}
        for s, c in self.cameras.items():
            bus = str(getattr(c, "bus", None) or getattr(self.entries.get(s), "bus", "usb0"))
            self._bus_slots.setdefault(bus, threading.BoundedSemaphore(max(1, int(max_downloads_per_bus))))
        self._bus_of = {s: str(getattr(c, "bus", None) or getattr(self.entries.get(s), "bus", "usb0"))
                        for s, c in self.cameras.items()}
        self.spool_dir = Path(spool_dir) / "spool"
        shutil.rmtree(self.spool_dir, ignore_errors=True)  # frames of a previous run: still on the cards
        self.spool_dir.mkdir(parents=True, exist_ok=True)
        os.chmod(self.spool_dir, 0o700)
        self._spool: OrderedDict[str, Spooled] = OrderedDict()
        #: frames being taken off the cards as soon as their event came (serial, folder, name) -> the download
        self._prefetch: OrderedDict[tuple[str, str, str], Future[Spooled]] = OrderedDict()
        self._lock = threading.Lock()
        self._closers = list(closers)
        self.bytes_sent = 0
        self.started_at = time.time()

    def camera(self, serial: str) -> Camera:
        cam = self.cameras.get(serial)
        if cam is None:
            raise CameraNotFound(serial[:64], f"not on node {self.name} (its cameras: {', '.join(self.cameras)})")
        return cam

    def submit(self, serial: str, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        self.camera(serial)
        return self.workers[serial].submit(fn, *args)

    def open_all(self) -> None:
        """Open every camera at once (each on its worker); failures are kept per camera, never raised."""
        futs = {s: self.submit(s, self._open, s) for s in self.cameras}
        deadline = time.monotonic() + self.open_s
        for f in futs.values():
            with contextlib.suppress(Exception):  # recorded by _open
                f.result(max(0.0, deadline - time.monotonic()))

    def _open(self, serial: str) -> CameraStatus:
        cam = self.cameras[serial]
        if self.opened[serial]:  # the daemon opens what the node opened at start: its session is kept if alive
            with contextlib.suppress(Exception):
                st = cam.status()
                if st.connected and st.serial == serial:
                    return st
        try:
            cam.open()
            st = cam.status()
            if st.serial != serial:
                raise CameraNotFound(serial, f"the camera found reports serial {st.serial} (swapped or wrong camera)")
        except Exception as exc:
            self.opened[serial] = False
            self.errors[serial] = exc.problem if isinstance(exc, CameraError) else f"{type(exc).__name__}: {exc}"
            raise
        self.opened[serial] = True
        self.errors[serial] = None
        return st

    def download_to_spool(self, serial: str, ref: FrameRef) -> Spooled:
        """On the camera's worker: the frame from its card into the spool (one of its bus's download slots)."""
        cam = self.cameras[serial]
        slot = self._bus_slots[self._bus_of[serial]]
        if not slot.acquire(timeout=self.download_s):
            raise CameraTimeout(serial, f"no download slot on bus {self._bus_of[serial]} within {self.download_s:g} s")
        try:
            frame: Frame = cam.download(ref)
        finally:
            slot.release()
        fid = secrets.token_hex(12)
        path = self.spool_dir / f"{fid}.frame"
        digest = hashlib.sha256(frame.data).hexdigest()
        tmp = path.with_suffix(".part")
        with open(tmp, "wb") as fh:
            fh.write(frame.data)
        os.replace(tmp, path)
        item = Spooled(fid, serial, path, frame.ref, len(frame.data), digest, frame.mime)
        drop: list[Spooled] = []
        with self._lock:
            self._spool[fid] = item
            while len(self._spool) > SPOOL_MAX_FRAMES:
                drop.append(self._spool.popitem(last=False)[1])
        for old in drop:
            old.path.unlink(missing_ok=True)
        return item

    def prefetch(self, serial: str, ref: FrameRef) -> None:
        """Start taking ``ref`` off its card into the spool now, on the camera's worker (its bus's download
        slots bound it): the USB bus is busy while the daemon streams earlier frames over the LAN."""
        fut = self.submit(serial, self.download_to_spool, serial, ref)
        with self._lock:
            self._prefetch[(serial, ref.folder, ref.name)] = fut
            while len(self._prefetch) > SPOOL_MAX_FRAMES:
                self._prefetch.popitem(last=False)

    def prefetched(self, serial: str, ref: FrameRef) -> Future[Spooled] | None:
        """The prefetch of ``ref`` (taken: a second download of it starts afresh), or None."""
        with self._lock:
            return self._prefetch.pop((serial, ref.folder, ref.name), None)

    def spooled(self, fid: str) -> Spooled:
        with self._lock:
            item = self._spool.get(fid)
        if item is None or not item.path.is_file():
            raise ApiError(f"node {self.name}: no spooled frame {fid[:40]!r} (fetched and dropped, or the node restarted)",
                           status=404, kind="not-found")
        return item

    def unspool(self, fid: str | None = None, *, serial: str | None = None, name: str | None = None) -> int:
        """Drop spooled frames by id, or all of ``serial``'s named ``name``; returns how many."""
        with self._lock:
            gone = [k for k, v in self._spool.items()
                    if k == fid or (serial is not None and v.serial == serial and v.ref.name == name)]
            items = [self._spool.pop(k) for k in gone]
        for it in items:
            it.path.unlink(missing_ok=True)
        return len(items)

    def health_json(self) -> dict[str, Any]:
        cams = []
        for s in self.cameras:
            e = self.entries.get(s)
            cams.append({"serial": s, "position": getattr(e, "position", None), "bus": self._bus_of[s],
                         "open": self.opened[s], "error": self.errors[s]})
        with self._lock:
            spooled = len(self._spool)
        return {"node": self.name, "api": API_VERSION, "time": time.time(), "cameras": cams, "spooled": spooled,
                "bytes_sent": self.bytes_sent, "up_s": round(time.time() - self.started_at, 3)}

    def close(self) -> None:
        for w in self.workers.values():
            begin = getattr(w, "begin_close", None)
            if begin is not None:
                begin()
        for s, w in self.workers.items():
            try:
                w.close(5.0)
            except Exception as exc:  # a hung camera: its daemon thread ends when the stuck call returns
                log.warning("node %s: closing camera %s: %s", self.name, s, exc)
        for c in self._closers:
            try:
                c()
            except Exception as exc:
                log.warning("node %s: closing a simulator failed: %s", self.name, exc)
        shutil.rmtree(self.spool_dir, ignore_errors=True)


# ---------------------------------------------------------------------------------------------- wire models
_MAX_TEXT = 1024


class _FrameFile(FileResponse):
    """A spooled frame streamed from its file in 1 MiB reads (Starlette's 64 KiB would cost a thread hop each)."""

    chunk_size = 1024 * 1024


class RefBody(BaseModel):
    """A frame on a card, as a request names it."""

    model_config = ConfigDict(extra="forbid")
    folder: str = Field(max_length=_MAX_TEXT)
    name: str = Field(min_length=1, max_length=255)
    capture_time: float = Field(default=0.0, ge=0.0, le=1e11, allow_inf_nan=False)

    @field_validator("folder", "name")
    @classmethod
    def _printable(cls, v: str) -> str:
        if any(ord(ch) < 32 or ord(ch) == 127 for ch in v):
            raise ValueError("must not hold control characters")
        return v


class ReleaseBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    channels: list[int] = Field(max_length=4096)
    t_ns: int = Field(ge=0)


def _ref_json(ref: FrameRef) -> dict[str, Any]:
    return {"serial": ref.serial, "folder": ref.folder, "name": ref.name, "capture_time": ref.capture_time}


def _parse(model: type[BaseModel], body: dict[str, Any], what: str) -> Any:
    try:
        return model.model_validate(body)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or what
        raise ApiError(f"invalid {what}: {where}: {first.get('msg', 'invalid')}", status=422) from None


class _TokenCheck:
    """Bearer-token check against one scrypt hash (module docstring)."""

    def __init__(self, token_hash: str) -> None:
        self.token_hash = token_hash
        self._verified: bytes | None = None
        self._lock = threading.Lock()

    def ok(self, header: str | None) -> bool:
        if not header or not header.startswith("Bearer "):
            return False
        token = header[7:].strip()
        if not looks_like_token(token):
            return False
        digest = hashlib.sha256(token.encode()).digest()
        known = self._verified
        if known is not None:
            return hmac.compare_digest(digest, known)
        with self._lock:
            if verify_secret(token, self.token_hash):
                self._verified = digest
                return True
        return False


# ---------------------------------------------------------------------------------------------- the app
def create_node_app(node: NodeCameras, *, token_hash: str,
                    on_release: Callable[[tuple[int, ...], int], list[tuple[int, int]]] | None = None,
                    mock_buses: Callable[[bool], dict[str, Any]] | None = None) -> FastAPI:
    """The node's HTTP app over ``node`` (module docstring); ``token_hash``: the scrypt hash of its token;
    ``mock_buses(reset)`` (a replay node) adds ``GET /v1/mock/buses[?reset=true]``: its simulated USB buses' bytes
    and busy windows (monotonic seconds, one clock for every process of the host; ``reset`` starts new windows),
    for the benchmarks."""
    app = FastAPI(title=f"hairbooth node {node.name}", version=str(API_VERSION), docs_url=None, redoc_url=None,
                  openapi_url="/v1/openapi.json")
    _install_error_handlers(app)
    app.add_middleware(BodyLimits, default=_BODY_LIMIT)
    auth = _TokenCheck(token_hash)
    limiter = FailureLimiter()
    app.state.node = node

    @app.middleware("http")
    async def _require_token(request: Request, call_next: Callable[[Request], Any]) -> Any:
        if request.url.path != "/v1/version":
            peer = request.client.host if request.client is not None else "unknown"
            wait = limiter.wait_s(peer)
            if wait > 0:
                after = max(1, math.ceil(wait))
                return JSONResponse({"error": f"node {node.name}: too many wrong tokens from {peer}; try again in "
                                              f"{after} s", "kind": "rate-limited"},
                                    status_code=429, headers={"Retry-After": str(after)})
            header = request.headers.get("authorization")
            if not await asyncio.to_thread(auth.ok, header):
                if header is not None and header.startswith("Bearer "):  # a guess (no token at all is none)
                    limiter.failure(peer)
                return JSONResponse({"error": f"node {node.name}: missing or wrong token", "kind": "unauthorized"},
                                    status_code=401, headers={"WWW-Authenticate": "Bearer"})
        return await call_next(request)

    async def run(serial: str, fn: Callable[..., Any], *args: Any, timeout_s: float) -> Any:
        fut = node.submit(serial, fn, *args)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(fut), timeout_s)
        except TimeoutError:
            raise CameraTimeout(serial, f"no answer within {timeout_s:g} s on node {node.name}") from None

    call_s = node.open_s

    @app.get("/v1/version")
    async def version() -> dict[str, Any]:
        return {"api": API_VERSION, "versions": [API_VERSION], "node": node.name}

    @app.get("/v1/health")
    async def health() -> dict[str, Any]:
        return node.health_json()

    @app.post("/v1/cameras/{serial}/open")
    async def open_camera(serial: str) -> dict[str, Any]:
        st: CameraStatus = await run(serial, node._open, serial, timeout_s=node.open_s)
        return st.to_json()

    @app.get("/v1/cameras/{serial}/status")
    async def status(serial: str) -> dict[str, Any]:
        st: CameraStatus = await run(serial, node.camera(serial).status, timeout_s=call_s)
        return st.to_json()

    @app.get("/v1/cameras/{serial}/settings")
    async def read_settings(serial: str) -> dict[str, Any]:
        s: CameraSettings = await run(serial, node.camera(serial).read_settings, timeout_s=call_s)
        return s.to_json()

    @app.put("/v1/cameras/{serial}/settings")
    async def apply_settings(serial: str, request: Request) -> dict[str, Any]:
        cam = node.camera(serial)
        body = await json_body(request)
        try:
            want = CameraSettings(**body)
        except TypeError as exc:
            raise ApiError(f"invalid settings: {exc}", status=422) from None
        await run(serial, cam.apply_settings, want, timeout_s=call_s)
        return {"applied": True}

    @app.post("/v1/cameras/{serial}/arm")
    async def arm(serial: str) -> dict[str, Any]:
        await run(serial, node.camera(serial).arm, timeout_s=call_s)
        return {"armed": True}

    @app.post("/v1/cameras/{serial}/clock")
    async def sync_clock(serial: str) -> dict[str, Any]:
        cam = node.camera(serial)

        def timed() -> tuple[ClockReading | None, float, float]:
            t0 = time.time()
            reading = cam.sync_clock()
            return reading, t0, time.time()

        reading, t0, t1 = await run(serial, timed, timeout_s=call_s)
        return {"reading": None if reading is None else {**reading.to_json(), "offset_s": reading.offset_s,
                                                         "uncertainty_s": reading.uncertainty_s},
                "node_time": (t0 + t1) / 2, "node_span_s": t1 - t0}

    @app.post("/v1/cameras/{serial}/trigger")
    async def software_trigger(serial: str) -> dict[str, Any]:
        await run(serial, node.camera(serial).software_trigger, timeout_s=call_s)
        return {"triggered": True}

    @app.post("/v1/cameras/{serial}/wait")
    async def wait_frame(serial: str, timeout_s: float) -> dict[str, Any]:
        cam = node.camera(serial)
        if not 0 < timeout_s <= MAX_WAIT_S:
            raise ApiError(f"timeout_s must be in (0, {MAX_WAIT_S:g}], got {timeout_s!r}", status=422)
        ref: FrameRef = await run(serial, cam.wait_frame, timeout_s, timeout_s=timeout_s + call_s)
        node.prefetch(serial, ref)
        return _ref_json(ref)

    @app.get("/v1/cameras/{serial}/frames")
    async def list_frames(serial: str) -> dict[str, Any]:
        refs: list[FrameRef] = await run(serial, node.camera(serial).list_frames, timeout_s=call_s)
        return {"frames": [_ref_json(r) for r in refs]}

    @app.post("/v1/cameras/{serial}/download")
    async def download(serial: str, request: Request) -> dict[str, Any]:
        node.camera(serial)
        b: RefBody = _parse(RefBody, await json_body(request), "frame ref")
        ref = FrameRef(serial, b.folder, b.name, b.capture_time)
        early = node.prefetched(serial, ref)
        if early is not None:
            try:
                got: Spooled = await asyncio.wait_for(asyncio.wrap_future(early), node.download_s + call_s)
                if got.path.is_file():
                    return got.to_json()
            except (CameraError, OSError, TimeoutError) as exc:  # taken again below, in the daemon's own time
                log.warning("node %s: prefetch of %s from %s failed (%s): downloading it again", node.name, ref.name,
                            serial, exc)
        item: Spooled = await run(serial, node.download_to_spool, serial, ref, timeout_s=node.download_s + call_s)
        return item.to_json()

    @app.get("/v1/frames/{fid}")
    async def fetch(fid: str) -> FileResponse:
        item = node.spooled(fid)
        node.bytes_sent += item.size
        return _FrameFile(item.path, media_type=item.mime, headers={"X-Frame-SHA256": item.sha256,
                                                                    "X-Frame-Bytes": str(item.size)})

    @app.delete("/v1/frames/{fid}")
    async def drop(fid: str) -> dict[str, Any]:
        return {"dropped": node.unspool(fid)}

    @app.post("/v1/cameras/{serial}/delete")
    async def delete(serial: str, request: Request) -> dict[str, Any]:
        cam = node.camera(serial)
        b: RefBody = _parse(RefBody, await json_body(request), "frame ref")
        await run(serial, cam.delete, FrameRef(serial, b.folder, b.name, b.capture_time), timeout_s=call_s)
        return {"deleted": True, "unspooled": node.unspool(serial=serial, name=b.name)}

    @app.post("/v1/cameras/{serial}/keepalive")
    async def keepalive(serial: str) -> dict[str, Any]:
        await run(serial, node.camera(serial).keepalive, timeout_s=call_s)
        return {"ok": True}

    @app.post("/v1/cameras/{serial}/close")
    async def close_camera(serial: str) -> dict[str, Any]:
        await run(serial, node.camera(serial).close, timeout_s=call_s)
        node.opened[serial] = False
        return {"closed": True}

    if on_release is not None:
        release = on_release

        @app.post("/v1/mock/release")
        async def mock_release(request: Request) -> dict[str, Any]:
            b: ReleaseBody = _parse(ReleaseBody, await json_body(request), "release")
            contacts = await asyncio.to_thread(release, tuple(b.channels), b.t_ns)
            return {"contacts": [[int(c), int(t)] for c, t in contacts]}

    if mock_buses is not None:
        buses = mock_buses

        @app.get("/v1/mock/buses")
        async def mock_bus_stats(reset: bool = False) -> dict[str, Any]:
            return buses(reset)

    return app
