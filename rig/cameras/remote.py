"""Cameras on a capture node (``hairbooth node``), reached over the booth's LAN: :class:`RemoteCamera`.

A :class:`RemoteCamera` implements :class:`~rig.cameras.base.Camera` by calling the node's versioned HTTP API
(:mod:`capture.node` documents it) through one :class:`NodeClient` per node (httpx, a pool of keep-alive
connections shared by that node's cameras, a bearer token, HTTPS verified against the node's CA when one is
configured). To the daemon's shot it is a camera like any other: it runs on its own worker thread, its
downloads are bounded per bus (its ``bus`` is ``NODE/BUS``: the node's own USB bus), and the frame it hands
over has been checked against the SHA-256 the node computed when it took the frame off the card.

Failures keep the camera errors' meaning: a node that does not answer (refused, reset, lost mid-transfer)
is :class:`~rig.errors.CameraDisconnected` — the shot then waits for the camera to be re-bound (the node back,
:mod:`capture.hotplug`) and fetches its frame from its card, as for a camera that fell off USB — a slow one
:class:`~rig.errors.CameraTimeout`, and the node's own answers map back to the error its camera raised.

Clocks: the node sets each camera's clock to *its* host's; :meth:`NodeClient.measure_clock` measures the
node's clock against this host's from the midpoint of a request's round trip (NTP-style: offset = node time
- (send + receive) / 2, uncertain by half the round trip), so :meth:`RemoteCamera.sync_clock` returns the
camera's offset from this host (camera - node + node - host) and the frame events' times are this host's.
"""

from __future__ import annotations

import hashlib
import ssl
import threading
import time
from pathlib import Path
from typing import Any

import httpx

from rig.cameras.base import CameraSettings, CameraStatus, ClockReading, Frame, FrameRef, camera_health
from rig.errors import CameraDisconnected, CameraError, CameraNotFound, CameraTimeout, CameraUnsupported, ConfigError
from rig.health import DeviceHealth

__all__ = ["MAX_FRAME_BYTES", "NodeClient", "RemoteCamera", "read_token"]

#: the largest frame accepted from a node (bytes): a full-size RAW is ~30 MB; anything beyond is refused unread
MAX_FRAME_BYTES = 512 * 1024 * 1024
#: a clock measurement is reused for this long (s): the cameras of one node armed together share one
CLOCK_REUSE_S = 5.0
#: round trips per clock measurement (the shortest is kept)
CLOCK_SAMPLES = 3
_CHUNK = 1 << 20
_KINDS: dict[str, type[CameraError]] = {"not-found": CameraNotFound, "timeout": CameraTimeout,
                                        "disconnected": CameraDisconnected}


def read_token(node: str, *, token_env: str | None, token_file: Path | None, environ: Any = None) -> str:
    """Node ``node``'s token from the environment variable ``token_env`` or the file ``token_file``;
    :class:`~rig.errors.ConfigError` naming the key when it is not there."""
    import os

    env = os.environ if environ is None else environ
    if token_env is not None:
        value = env.get(token_env, "").strip()
        if not value:
            raise ConfigError(f"node {node}", [f"token_env: environment variable {token_env} is not set"])
        return str(value)
    if token_file is None:
        raise ConfigError(f"node {node}", ["token_env / token_file: no token for the node"])
    try:
        value = Path(token_file).read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"node {node}", [f"token_file: cannot read {token_file}: {exc}"]) from None
    if not value:
        raise ConfigError(f"node {node}", [f"token_file: {token_file} is empty"])
    return value


class NodeClient:
    """The HTTP client of one node: ``name``, ``url``, its ``token``; ``ca_file`` checks an https node's
    certificate; ``request_s`` bounds one call (a frame wait adds its own timeout)."""

    def __init__(self, name: str, url: str, token: str, *, ca_file: Path | None = None, request_s: float = 10.0,
                 max_frame_bytes: int = MAX_FRAME_BYTES, http: httpx.Client | None = None) -> None:
        self.name = name
        self.url = url.rstrip("/")
        self.request_s = float(request_s)
        self.max_frame_bytes = int(max_frame_bytes)
        if http is None:  # ``http``: a ready client (tests hand in one bound to the app)
            verify: ssl.SSLContext | bool = ssl.create_default_context(cafile=str(ca_file)) if ca_file else True
            http = httpx.Client(base_url=self.url, verify=verify, timeout=httpx.Timeout(self.request_s),
                                limits=httpx.Limits(max_connections=256, max_keepalive_connections=128))
        http.headers["Authorization"] = f"Bearer {token}"
        self._http = http
        self._lock = threading.Lock()
        #: the latest clock measurement: {"offset_s", "uncertainty_s", "rtt_s", "at"} (None: none yet)
        self.clock: dict[str, float] | None = None
        #: transfer bookkeeping: bytes fetched, seconds spent fetching, frames, the last frame's MB/s
        self.rx_bytes = 0
        self.rx_s = 0.0
        self.frames = 0
        self.last_rate_mb_s: float | None = None
        self.last_error: str | None = None

    def __repr__(self) -> str:
        return f"NodeClient({self.name!r}, {self.url!r})"

    @property
    def label(self) -> str:
        return f"node {self.name} ({self.url})"

    # ------------------------------------------------------------------ requests
    def _fail(self, serial: str, exc: httpx.HTTPError) -> CameraError:
        why = " ".join(str(exc).split()) or type(exc).__name__
        self.last_error = why
        if isinstance(exc, httpx.ConnectError | httpx.ConnectTimeout):
            return CameraDisconnected(serial, f"{self.label} is unreachable: {why}")
        if isinstance(exc, httpx.TimeoutException):
            return CameraTimeout(serial, f"{self.label} did not answer in time: {why}")
        return CameraDisconnected(serial, f"connection to {self.label} lost: {why}")

    def _answer(self, serial: str, r: httpx.Response) -> Any:
        if r.status_code < 400:
            self.last_error = None
            return r.json() if r.content else {}
        try:
            body = r.json()
        except ValueError:
            body = {}
        why = str(body.get("error") or f"HTTP {r.status_code}") if isinstance(body, dict) else f"HTTP {r.status_code}"
        kind = body.get("kind") if isinstance(body, dict) else None
        where = f"{why} (on {self.label})"
        if r.status_code == 401:
            raise CameraError(serial, f"{self.label} refused the token: check the [[node]] token of the rig config")
        if kind == "unsupported":
            raise CameraUnsupported(serial, where, unsupported=body.get("unsupported") or {})
        raise _KINDS.get(str(kind), CameraError)(serial, where)

    def call(self, serial: str, method: str, path: str, *, json: Any = None, params: dict[str, Any] | None = None,
             timeout_s: float | None = None) -> Any:
        """One JSON request for camera ``serial`` (its errors as camera errors, module docstring)."""
        t = httpx.Timeout(self.request_s if timeout_s is None else timeout_s, connect=min(self.request_s, 5.0))
        try:
            r = self._http.request(method, path, json=json, params=params, timeout=t)
        except httpx.HTTPError as exc:
            raise self._fail(serial, exc) from None
        return self._answer(serial, r)

    def health(self) -> dict[str, Any]:
        """``GET /v1/health`` (raises :class:`~rig.errors.CameraDisconnected` for an unreachable node)."""
        return dict(self.call(f"node-{self.name}", "GET", "/v1/health", timeout_s=min(self.request_s, 3.0)))

    def measure_clock(self, *, reuse_s: float = 0.0) -> dict[str, float]:
        """The node's clock minus this host's (s), from the shortest of :data:`CLOCK_SAMPLES` health round trips
        (module docstring); a measurement younger than ``reuse_s`` is returned again."""
        with self._lock:
            have = self.clock
            if have is not None and reuse_s > 0 and time.monotonic() - have["mono"] < reuse_s:
                return dict(have)
            best: tuple[float, float, float] | None = None
            for _ in range(CLOCK_SAMPLES):  # the shortest round trip of a few says the most (as NTP's filter)
                t0 = time.time()
                h = self.health()
                t2 = time.time()
                if best is None or t2 - t0 < best[1] - best[0]:
                    best = (t0, t2, float(h["time"]))
            assert best is not None
            t0, t2, node_t = best
            mid = (t0 + t2) / 2
            self.clock = {"offset_s": node_t - mid, "uncertainty_s": (t2 - t0) / 2, "rtt_s": t2 - t0,
                          "at": mid, "mono": time.monotonic()}
            return dict(self.clock)

    def fetch(self, serial: str, item: dict[str, Any]) -> bytes:
        """The spooled frame ``item`` (the node's answer to a download), streamed and checked against its SHA-256
        and byte count; refused unread beyond :attr:`max_frame_bytes`."""
        want_bytes, want_sha = int(item["bytes"]), str(item["sha256"])
        if want_bytes > self.max_frame_bytes:
            raise CameraError(serial, f"{self.label} offers a frame of {want_bytes} bytes (more than the "
                                      f"{self.max_frame_bytes} accepted)")
        t = time.monotonic()
        buf = bytearray()
        digest = hashlib.sha256()
        try:
            with self._http.stream("GET", f"/v1/frames/{item['id']}",
                                   timeout=httpx.Timeout(self.request_s, connect=min(self.request_s, 5.0))) as r:
                if r.status_code >= 400:
                    r.read()
                    self._answer(serial, r)
                for chunk in r.iter_bytes(_CHUNK):
                    if len(buf) + len(chunk) > want_bytes:
                        raise CameraError(serial, f"{self.label} sent more than the {want_bytes} bytes it announced")
                    digest.update(chunk)
                    buf += chunk
        except httpx.HTTPError as exc:
            raise self._fail(serial, exc) from None
        got = digest.hexdigest()
        if len(buf) != want_bytes or got != want_sha:
            raise CameraError(serial, f"frame from {self.label} failed its check: {len(buf)} of {want_bytes} bytes, "
                                      f"SHA-256 {got[:12]}... instead of {want_sha[:12]}...")
        dt = time.monotonic() - t
        with self._lock:
            self.rx_bytes += len(buf)
            self.rx_s += dt
            self.frames += 1
            self.last_rate_mb_s = len(buf) / 1e6 / dt if dt > 0 else None
        return bytes(buf)

    def stats(self) -> dict[str, Any]:
        """Transfer and clock figures for the console: MB fetched, mean MB/s, the last frame's MB/s, clock offset."""
        with self._lock:
            mean = self.rx_bytes / 1e6 / self.rx_s if self.rx_s > 0 else None
            clock = None if self.clock is None else {k: round(v, 4) for k, v in self.clock.items() if k != "mono"}
            return {"name": self.name, "url": self.url, "frames": self.frames, "mb": round(self.rx_bytes / 1e6, 3),
                    "mean_mb_s": None if mean is None else round(mean, 2),
                    "last_mb_s": None if self.last_rate_mb_s is None else round(self.last_rate_mb_s, 2),
                    "clock": clock, "last_error": self.last_error}

    def close(self) -> None:
        self._http.close()


def _ref(serial: str, d: dict[str, Any], *, shift_s: float = 0.0) -> FrameRef:
    return FrameRef(serial, str(d["folder"]), str(d["name"]), float(d["capture_time"]) - shift_s)


def _status(d: dict[str, Any]) -> CameraStatus:
    s = d.get("settings")
    return CameraStatus(str(d["serial"]), bool(d["connected"]), d.get("battery_pct"), d.get("free_shots"),
                        None if s is None else CameraSettings(**s), d.get("error"))


class RemoteCamera:
    """Camera ``serial`` on the node of ``client``; ``bus`` is the node's bus name (``NODE/BUS`` here)."""

    def __init__(self, client: NodeClient, serial: str, *, bus: str = "usb0", position: int | None = None) -> None:
        self.client = client
        self.serial = serial
        self.node = client.name
        self.bus = f"{client.name}/{bus}"
        self.position = position
        #: what the hot-plug watch compares with the node's health (capture.hotplug): the camera is there while
        #: its node answers and lists it
        self.port = f"node:{client.name}/{serial}"
        self.port_path = None
        self._node_offset = 0.0

    @property
    def _path(self) -> str:
        return f"/v1/cameras/{self.serial}"

    def _node_clock(self) -> dict[str, float] | None:
        try:
            c = self.client.measure_clock(reuse_s=CLOCK_REUSE_S)
        except CameraError:
            return None
        self._node_offset = c["offset_s"]
        return c

    def open(self) -> None:
        st = _status(self.client.call(self.serial, "POST", f"{self._path}/open",
                                      timeout_s=self.client.request_s + 30.0))
        if st.serial != self.serial:
            raise CameraNotFound(self.serial, f"{self.client.label} reports serial {st.serial} for it")
        self._node_clock()

    def status(self) -> CameraStatus:
        return _status(self.client.call(self.serial, "GET", f"{self._path}/status"))

    def read_settings(self) -> CameraSettings:
        return CameraSettings(**self.client.call(self.serial, "GET", f"{self._path}/settings"))

    def apply_settings(self, settings: CameraSettings) -> None:
        self.client.call(self.serial, "PUT", f"{self._path}/settings", json=settings.to_json())

    def arm(self) -> None:
        self.client.call(self.serial, "POST", f"{self._path}/arm")

    def sync_clock(self) -> ClockReading | None:
        node = self._node_clock()
        ans = self.client.call(self.serial, "POST", f"{self._path}/clock")
        r = ans.get("reading")
        if r is None:
            return None
        off = float(node["offset_s"]) if node else 0.0
        unc = float(node["uncertainty_s"]) if node else 0.5
        return ClockReading(float(r["offset_s"]) + off, float(r["uncertainty_s"]) + unc, bool(r["was_set"]),
                            f"{r.get('widget') or ''} via node {self.node}".strip())

    def software_trigger(self) -> None:
        self.client.call(self.serial, "POST", f"{self._path}/trigger")

    def wait_frame(self, timeout_s: float) -> FrameRef:
        d = self.client.call(self.serial, "POST", f"{self._path}/wait", params={"timeout_s": f"{float(timeout_s):g}"},
                             timeout_s=float(timeout_s) + self.client.request_s)
        return _ref(self.serial, d, shift_s=self._node_offset)  # the node's clock -> this host's

    def download(self, ref: FrameRef) -> Frame:
        body = {"folder": ref.folder, "name": ref.name, "capture_time": max(0.0, ref.capture_time)}
        item = self.client.call(self.serial, "POST", f"{self._path}/download", json=body,
                                timeout_s=self.client.request_s + 60.0)
        try:
            data = self.client.fetch(self.serial, item)
        except CameraError as exc:
            if isinstance(exc, CameraDisconnected | CameraTimeout):
                raise
            data = self.client.fetch(self.serial, item)  # a damaged transfer is fetched once more from the spool
        try:
            self.client.call(self.serial, "DELETE", f"/v1/frames/{item['id']}")
        except CameraError:
            pass  # the spool drops its oldest frames itself
        return Frame(ref, data, str(item.get("mime") or "image/jpeg"))

    def delete(self, ref: FrameRef) -> None:
        self.client.call(self.serial, "POST", f"{self._path}/delete",
                         json={"folder": ref.folder, "name": ref.name, "capture_time": max(0.0, ref.capture_time)})

    def list_frames(self) -> list[FrameRef]:
        d = self.client.call(self.serial, "GET", f"{self._path}/frames")
        return [_ref(self.serial, f) for f in d["frames"]]  # card times: the camera's clock, as sync_clock reads it

    def keepalive(self) -> None:
        """Nothing: the node's own worker keeps its bodies awake."""

    def forget(self) -> None:
        """Nothing to drop here: the node holds the session."""

    def health(self) -> DeviceHealth:
        return camera_health(self.status(), label=f"camera {self.serial} on node {self.node}")

    def close(self) -> None:
        try:
            self.client.call(self.serial, "POST", f"{self._path}/close", timeout_s=3.0)
        except CameraError:
            pass  # a node that is gone has nothing to close
