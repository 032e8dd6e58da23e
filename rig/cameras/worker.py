"""One thread per camera: every call on a camera runs, in order, on the thread that owns it.

Why: libgphoto2 and most vendor SDKs are not safe to call on one camera from two threads (a PTP session is a
single request/response stream), and a DSLR that sees no USB traffic for a while goes to sleep. So the capture
daemon never calls a :class:`~rig.cameras.base.Camera` directly: it submits calls to that camera's
:class:`CameraWorker` and gets :class:`concurrent.futures.Future` objects back, which lets it drive 66 cameras
in parallel (arm all, then wait for all frames) while each camera only ever sees one thread. When a worker has
been idle for ``keepalive_s`` seconds it calls :meth:`Camera.keepalive` itself.

Hung cameras. A thread blocked inside a C call (a USB transfer that never returns) cannot be killed from
Python. :meth:`CameraWorker.close` therefore stops accepting work, cancels every queued call, asks the
camera to close on its own thread and waits ``timeout_s`` for the thread to end. If the thread is still stuck
it raises :class:`WorkerHung`; the thread is a daemon thread (it never blocks interpreter exit) and is
flagged to stop: the moment the blocking call returns it runs nothing else (not even ``camera.close()``),
resolves nothing but that call's future, and exits. No thread outlives its hung call.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

from rig.cameras.base import Camera, CameraSettings, CameraStatus, FrameRef
from rig.errors import CameraError, CameraTimeout
from rig.health import DeviceHealth

__all__ = ["CameraWorker", "WorkerClosed", "WorkerHung", "WorkerPool"]

log = logging.getLogger(__name__)


class WorkerClosed(CameraError, RuntimeError):
    """A call was submitted to a worker that is closed (or closing)."""


class WorkerHung(CameraTimeout):
    """:meth:`CameraWorker.close` timed out: the worker thread is still blocked in a camera call."""


@dataclass
class _Call:
    future: Future
    fn: Callable[..., Any]
    args: tuple[Any, ...]
    kwargs: dict[str, Any]
    what: str


_STOP = object()


class CameraWorker:
    """The thread that owns one camera.

    Args:
        camera: the camera; from now on only this worker's thread may call it.
        keepalive_s: seconds of idleness after which the worker calls ``camera.keepalive()`` (> 0). Keep-alives
            only run after a successful :meth:`open` (or a submitted ``camera.open``) and stop after the camera
            is closed; their failures are logged and kept in :attr:`last_keepalive_error`, never raised.
        name: thread name (default ``camera-<serial>``).

    Every method that mirrors the :class:`~rig.cameras.base.Camera` protocol returns a Future resolved with
    the camera's return value or its exception. Calls run strictly in submission order.
    """

    def __init__(self, camera: Camera, *, keepalive_s: float, name: str | None = None) -> None:
        if not keepalive_s > 0:
            raise ValueError(f"keepalive_s must be > 0 seconds, got {keepalive_s!r}")
        self.camera = camera
        self.serial = str(camera.serial)
        self.keepalive_s = float(keepalive_s)
        self.keepalive_count = 0
        self.last_keepalive_error: BaseException | None = None
        self._queue: queue.SimpleQueue[_Call | object] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._closing = False
        self._abandoned = False
        self._opened = False
        self._current: str | None = None
        self._thread = threading.Thread(target=self._run, name=name or f"camera-{self.serial}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ submission
    def submit(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Future:
        """Run ``fn(*args, **kwargs)`` on the camera's thread after every call submitted before it."""
        what = getattr(fn, "__name__", repr(fn))
        fut: Future = Future()
        with self._lock:
            if self._closing:
                raise WorkerClosed(self.serial, f"worker is closed; cannot run {what}")
            self._queue.put(_Call(fut, fn, args, kwargs, what))
        return fut

    def open(self) -> Future:
        return self.submit(self.camera.open)

    def status(self) -> Future:
        return self.submit(self.camera.status)

    def read_settings(self) -> Future:
        return self.submit(self.camera.read_settings)

    def apply_settings(self, settings: CameraSettings) -> Future:
        return self.submit(self.camera.apply_settings, settings)

    def arm(self) -> Future:
        return self.submit(self.camera.arm)

    def software_trigger(self) -> Future:
        return self.submit(self.camera.software_trigger)

    def wait_frame(self, timeout_s: float) -> Future:
        return self.submit(self.camera.wait_frame, timeout_s)

    def download(self, ref: FrameRef) -> Future:
        return self.submit(self.camera.download, ref)

    def delete(self, ref: FrameRef) -> Future:
        return self.submit(self.camera.delete, ref)

    def list_frames(self) -> Future:
        return self.submit(self.camera.list_frames)

    def keepalive(self) -> Future:
        return self.submit(self.camera.keepalive)

    def health(self) -> Future:
        return self.submit(self.camera.health)

    def close_camera(self) -> Future:
        """Close the camera (on its thread) but keep the worker running (a later :meth:`open` reconnects)."""
        return self.submit(self.camera.close)

    # ------------------------------------------------------------------ lifecycle
    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    @property
    def current_call(self) -> str | None:
        """Name of the call running now (``None`` when idle): what a hung worker is stuck in."""
        return self._current

    def close(self, timeout_s: float = 5.0, *, close_camera: bool = True) -> None:
        """Stop the worker: cancel queued calls, close the camera on its thread, join within ``timeout_s``.

        Idempotent. Raises :class:`WorkerHung` (a :class:`~rig.errors.CameraTimeout`) when the thread is still
        blocked in a camera call after ``timeout_s``; see the module docstring for what happens to it.
        """
        self.begin_close(close_camera=close_camera)
        self._thread.join(max(0.0, float(timeout_s)))
        if self._thread.is_alive():
            self._abandoned = True
            stuck = self._current or "a camera call"
            raise WorkerHung(
                self.serial, f"worker thread still blocked in {stuck} after {timeout_s:g} s; it exits when that call returns"
            )

    def begin_close(self, *, close_camera: bool = True) -> None:
        """The non-blocking half of :meth:`close`: refuse new calls, cancel queued ones, queue the camera's close."""
        with self._lock:
            if self._closing:
                return
            self._closing = True
            cancelled = self._cancel_queued()
            if cancelled:
                log.info("camera %s: worker closing, cancelled %d queued call(s)", self.serial, cancelled)
            if close_camera:
                self._queue.put(_Call(Future(), self.camera.close, (), {}, "close"))
            self._queue.put(_STOP)

    def __enter__(self) -> CameraWorker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _cancel_queued(self) -> int:
        """Drain the queue (caller holds the lock), cancelling every call that has not started."""
        n = 0
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return n
            if isinstance(item, _Call) and item.future.cancel():
                n += 1

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        last_activity = time.monotonic()
        while True:
            wait = self.keepalive_s - (time.monotonic() - last_activity)
            try:
                item = self._queue.get(timeout=max(wait, 0.0)) if wait > 0 else self._queue.get_nowait()
            except queue.Empty:
                if self._opened and not self._closing:
                    self._keepalive()
                last_activity = time.monotonic()
                continue
            if item is _STOP:
                return
            assert isinstance(item, _Call)
            if self._abandoned and item.what == "close":
                # close() gave up on us while we were hung: the camera may be in any state, touch it no more.
                item.future.cancel()
                return
            self._execute(item)
            if self._abandoned:
                return
            last_activity = time.monotonic()

    def _execute(self, call: _Call) -> None:
        if not call.future.set_running_or_notify_cancel():
            return
        self._current = call.what
        try:
            result = call.fn(*call.args, **call.kwargs)
        except BaseException as exc:  # every failure goes to the caller through the Future
            call.future.set_exception(exc)
        else:
            call.future.set_result(result)
            if call.fn == self.camera.open:
                self._opened = True
        finally:
            self._current = None
        if call.fn == self.camera.close:
            self._opened = False

    def _keepalive(self) -> None:
        self._current = "keepalive"
        try:
            self.camera.keepalive()
            self.keepalive_count += 1
            self.last_keepalive_error = None
        except Exception as exc:  # a failed keep-alive shows in health and the log, it is not raised
            if self.last_keepalive_error is None:
                log.warning("camera %s: keep-alive failed: %s", self.serial, exc)
            self.last_keepalive_error = exc
        finally:
            self._current = None


class WorkerPool:
    """One :class:`CameraWorker` per camera, opened and closed together.

    ``pool[serial]`` is a camera's worker; :meth:`call` submits the same call to every worker and returns the
    futures by serial, so the daemon can ``arm`` all cameras at once and then wait for all of them.
    """

    def __init__(self, cameras: Iterable[Camera], *, keepalive_s: float = 60.0) -> None:
        self._workers: dict[str, CameraWorker] = {}
        try:
            for cam in cameras:
                if cam.serial in self._workers:
                    raise ValueError(f"camera serial {cam.serial} appears twice in the pool")
                self._workers[cam.serial] = CameraWorker(cam, keepalive_s=keepalive_s)
        except BaseException:
            self.close(1.0)
            raise

    def __getitem__(self, serial: str) -> CameraWorker:
        return self._workers[serial]

    def __iter__(self) -> Iterator[CameraWorker]:
        return iter(self._workers.values())

    def __len__(self) -> int:
        return len(self._workers)

    @property
    def serials(self) -> tuple[str, ...]:
        return tuple(self._workers)

    def call(self, method: str, *args: Any) -> dict[str, Future]:
        """Submit ``camera.<method>(*args)`` to every worker; ``{serial: Future}``."""
        return {s: w.submit(getattr(w.camera, method), *args) for s, w in self._workers.items()}

    def open(self, timeout_s: float = 30.0) -> dict[str, BaseException]:
        """Open every camera in parallel; ``{serial: exception}`` for those that failed (empty: all open)."""
        return self.gather(self.call("open"), timeout_s)

    def status(self, timeout_s: float = 10.0) -> dict[str, CameraStatus | BaseException]:
        futures = self.call("status")
        failures = self.gather(futures, timeout_s)
        return {s: failures.get(s) or f.result() for s, f in futures.items()}

    def health(self, timeout_s: float = 10.0) -> list[DeviceHealth]:
        """Every camera's health; a camera whose call failed or timed out is reported not ok with its cause."""
        futures = self.call("health")
        failures = self.gather(futures, timeout_s)
        out = []
        for serial, fut in futures.items():
            if serial in failures:
                out.append(DeviceHealth(f"camera {serial}", False, "error", str(failures[serial])))
            else:
                out.append(fut.result())
        return out

    @staticmethod
    def gather(futures: Mapping[str, Future], timeout_s: float) -> dict[str, BaseException]:
        """Wait for all futures within one shared deadline; ``{serial: exception}`` for the failed or late ones."""
        deadline = time.monotonic() + timeout_s
        failures: dict[str, BaseException] = {}
        for serial, fut in futures.items():
            try:
                fut.result(timeout=max(0.0, deadline - time.monotonic()))
            except Exception as exc:  # collected for the caller, one entry per camera
                # a camera's own CameraTimeout is also a TimeoutError: only a future still pending is "no answer"
                failures[serial] = exc if fut.done() else CameraTimeout(serial, f"no answer within {timeout_s:g} s")
        return failures

    def close(self, timeout_s: float = 10.0) -> dict[str, BaseException]:
        """Close every camera and worker in parallel within one deadline; ``{serial: WorkerHung}`` for stuck ones."""
        for w in self._workers.values():
            w.begin_close()
        deadline = time.monotonic() + timeout_s
        hung: dict[str, BaseException] = {}
        for serial, w in self._workers.items():
            try:
                w.close(max(0.0, deadline - time.monotonic()))
            except WorkerHung as exc:
                hung[serial] = exc
        return hung

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
