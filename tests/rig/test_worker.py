"""CameraWorker / WorkerPool: one thread per camera, in-order calls, keep-alives, clean shutdown, hung cameras."""

from __future__ import annotations

import threading
import time

import pytest

from rig.cameras.base import Camera, CameraSettings, CameraStatus, Frame, FrameRef, camera_health
from rig.cameras.worker import CameraWorker, WorkerClosed, WorkerHung, WorkerPool
from rig.errors import CameraError, CameraNotFound, CameraTimeout
from rig.health import DeviceHealth

SETTINGS = CameraSettings(iso=100, aperture="8", shutter="1/125", capture_target="card", image_format="jpeg")


class ThreadCheckingCamera:
    """A camera that records which thread called it and whether two calls ever overlapped."""

    def __init__(self, serial: str = "SN000001", *, bus: str = "usb0") -> None:
        self.serial = serial
        self.bus = bus
        self.calls: list[tuple[str, tuple]] = []
        self.threads: set[int] = set()
        self.overlaps = 0
        self._busy = threading.Lock()
        self.opened = False
        self.fail_open: Exception | None = None
        self.fail_keepalive: Exception | None = None
        self.block = threading.Event()
        self.block.set()
        self.blocked = threading.Event()

    def _enter(self, name: str, *args: object) -> None:
        if not self._busy.acquire(blocking=False):
            self.overlaps += 1
            self._busy.acquire()
        self.threads.add(threading.get_ident())
        self.calls.append((name, args))

    def _leave(self) -> None:
        self._busy.release()

    def _call(self, name: str, *args: object) -> None:
        self._enter(name, *args)
        try:
            time.sleep(0.001)  # widen the window in which an overlap would be seen
        finally:
            self._leave()

    def open(self) -> None:
        self._call("open")
        if self.fail_open is not None:
            raise self.fail_open
        self.opened = True

    def status(self) -> CameraStatus:
        self._call("status")
        return CameraStatus(self.serial, self.opened, 80, 500, SETTINGS)

    def read_settings(self) -> CameraSettings:
        self._call("read_settings")
        return SETTINGS

    def apply_settings(self, settings: CameraSettings) -> None:
        self._call("apply_settings", settings)

    def arm(self) -> None:
        self._call("arm")

    def sync_clock(self) -> None:
        self._call("sync_clock")

    def software_trigger(self) -> None:
        self._call("software_trigger")

    def wait_frame(self, timeout_s: float) -> FrameRef:
        self._enter("wait_frame", timeout_s)
        try:
            self.blocked.set()
            if not self.block.wait(timeout_s):
                raise CameraTimeout(self.serial, f"no frame within {timeout_s} s")
            return FrameRef(self.serial, "/DCIM", "IMG_0001.JPG", 1.0)
        finally:
            self._leave()

    def download(self, ref: FrameRef) -> Frame:
        self._call("download", ref)
        return Frame(ref, b"\xff\xd8jpeg\xff\xd9")

    def delete(self, ref: FrameRef) -> None:
        self._call("delete", ref)

    def list_frames(self) -> list[FrameRef]:
        self._call("list_frames")
        return []

    def keepalive(self) -> None:
        self._call("keepalive")
        if self.fail_keepalive is not None:
            raise self.fail_keepalive

    def health(self) -> DeviceHealth:
        self._call("health")
        return camera_health(CameraStatus(self.serial, self.opened, 80, 500))

    def close(self) -> None:
        self._call("close")
        self.opened = False

    def names(self) -> list[str]:
        return [c[0] for c in self.calls]


def camera_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("camera-")]


def test_fake_camera_satisfies_the_protocol() -> None:
    assert isinstance(ThreadCheckingCamera(), Camera)


def test_calls_from_many_threads_run_on_one_thread_in_order() -> None:
    cam = ThreadCheckingCamera()
    worker = CameraWorker(cam, keepalive_s=60)
    futures: dict[int, list] = {}

    def client(k: int) -> None:
        futures[k] = [worker.submit(cam.apply_settings, SETTINGS) for _ in range(20)] + [worker.status()]

    clients = [threading.Thread(target=client, args=(k,)) for k in range(4)]
    for t in clients:
        t.start()
    for t in clients:
        t.join()
    statuses = [futures[k][-1].result(timeout=5) for k in range(4)]
    worker.close(5)
    assert len(cam.threads) == 1 and threading.get_ident() not in cam.threads
    assert cam.overlaps == 0
    assert all(s.battery_pct == 80 for s in statuses)
    assert cam.names().count("apply_settings") == 80
    assert cam.names()[-1] == "close"  # close() closes the camera on its own thread, last


def test_protocol_mirrors_return_the_camera_results_in_submission_order() -> None:
    cam = ThreadCheckingCamera()
    with CameraWorker(cam, keepalive_s=60) as worker:
        futs = [worker.open(), worker.arm(), worker.software_trigger(), worker.wait_frame(1.0)]
        ref = futs[-1].result(timeout=5)
        frame = worker.download(ref).result(timeout=5)
        worker.delete(ref).result(timeout=5)
        assert worker.list_frames().result(timeout=5) == []
        assert worker.read_settings().result(timeout=5) == SETTINGS
        assert worker.health().result(timeout=5).ok
    assert frame.data.startswith(b"\xff\xd8") and frame.ref == ref
    assert cam.names() == ["open", "arm", "software_trigger", "wait_frame", "download", "delete", "list_frames",
                           "read_settings", "health", "close"]


def test_exceptions_propagate_through_the_future() -> None:
    cam = ThreadCheckingCamera()
    cam.block.clear()
    cam.fail_open = CameraNotFound(cam.serial, "not on any USB port")
    worker = CameraWorker(cam, keepalive_s=60)
    with pytest.raises(CameraNotFound, match="not on any USB port"):
        worker.open().result(timeout=5)
    with pytest.raises(CameraTimeout):
        worker.wait_frame(0.05).result(timeout=5)
    boom = worker.submit(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        boom.result(timeout=5)
    assert worker.status().result(timeout=5).serial == cam.serial  # the worker survives its calls' errors
    worker.close(5)


def test_keepalive_runs_only_when_idle_and_only_while_open() -> None:
    cam = ThreadCheckingCamera()
    worker = CameraWorker(cam, keepalive_s=0.05)
    time.sleep(0.2)
    assert worker.keepalive_count == 0  # never opened: nothing to keep alive
    worker.open().result(timeout=5)
    time.sleep(0.3)
    n = worker.keepalive_count
    assert 3 <= n <= 7
    worker.close_camera().result(timeout=5)
    n = worker.keepalive_count
    time.sleep(0.2)
    assert worker.keepalive_count == n
    worker.close(5)
    assert cam.overlaps == 0 and len(cam.threads) == 1


def test_a_busy_worker_does_not_keep_alive() -> None:
    cam = ThreadCheckingCamera()
    worker = CameraWorker(cam, keepalive_s=0.15)
    worker.open().result(timeout=5)
    for _ in range(40):  # a call every ~10 ms for ~0.4 s: never idle for 0.15 s
        worker.status().result(timeout=5)
        time.sleep(0.01)
    assert worker.keepalive_count <= 1
    time.sleep(0.35)
    assert worker.keepalive_count >= 2
    worker.close(5)


def test_failed_keepalive_is_recorded_not_raised() -> None:
    cam = ThreadCheckingCamera()
    cam.fail_keepalive = CameraError(cam.serial, "PTP I/O error")
    worker = CameraWorker(cam, keepalive_s=0.03)
    worker.open().result(timeout=5)
    time.sleep(0.15)
    assert isinstance(worker.last_keepalive_error, CameraError)
    assert worker.status().result(timeout=5).connected
    cam.fail_keepalive = None
    time.sleep(0.1)
    assert worker.last_keepalive_error is None
    worker.close(5)


def test_close_cancels_queued_calls_and_refuses_new_ones() -> None:
    cam = ThreadCheckingCamera()
    cam.block.clear()
    worker = CameraWorker(cam, keepalive_s=60)
    running = worker.wait_frame(0.3)
    cam.blocked.wait(5)
    queued = [worker.status() for _ in range(5)]
    worker.close(5)  # wait_frame times out at 0.3 s, then the camera is closed
    with pytest.raises(CameraTimeout):
        running.result(timeout=0)
    assert all(f.cancelled() for f in queued)
    assert "status" not in cam.names() and cam.names()[-1] == "close"
    with pytest.raises(WorkerClosed):
        worker.status()
    assert isinstance(WorkerClosed("SN", "x"), RuntimeError)
    assert not worker.alive
    worker.close(1)  # idempotent


def test_hung_camera_close_times_out_and_the_thread_exits_once_unblocked() -> None:
    before = len(camera_threads())
    cam = ThreadCheckingCamera("SNHUNG")
    cam.block.clear()
    worker = CameraWorker(cam, keepalive_s=60)
    hung = worker.wait_frame(60.0)
    cam.blocked.wait(5)
    t0 = time.monotonic()
    with pytest.raises(WorkerHung, match="wait_frame") as err:
        worker.close(0.1)
    assert time.monotonic() - t0 < 1.0
    assert isinstance(err.value, CameraTimeout) and err.value.serial == "SNHUNG"
    assert worker.alive and worker.current_call == "wait_frame"
    cam.block.set()  # the blocking call returns ...
    assert hung.result(timeout=5).name == "IMG_0001.JPG"
    deadline = time.monotonic() + 5
    while worker.alive and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not worker.alive  # ... and the thread ends without touching the camera again
    assert "close" not in cam.names()
    assert len(camera_threads()) == before


def test_invalid_keepalive_is_refused() -> None:
    with pytest.raises(ValueError, match="keepalive_s"):
        CameraWorker(ThreadCheckingCamera(), keepalive_s=0)


def test_pool_opens_calls_and_closes_many_cameras() -> None:
    before = len(camera_threads())
    cams = [ThreadCheckingCamera(f"SN{k:06d}") for k in range(6)]
    cams[2].fail_open = CameraNotFound(cams[2].serial, "not found")
    with WorkerPool(cams, keepalive_s=60) as pool:
        assert len(pool) == 6 and pool.serials[0] == "SN000000"
        failures = pool.open(timeout_s=5)
        assert set(failures) == {"SN000002"} and isinstance(failures["SN000002"], CameraNotFound)
        arms = pool.call("arm")
        assert WorkerPool.gather(arms, 5) == {}
        health = {h.device: h for h in pool.health(5)}
        assert not health["camera SN000002"].ok and health["camera SN000000"].ok
        statuses = pool.status(5)
        assert statuses["SN000001"].connected and not statuses["SN000002"].connected
        assert pool["SN000003"].camera is cams[3]
    for cam in cams:
        assert cam.overlaps == 0 and len(cam.threads) == 1 and cam.names()[-1] == "close"
    assert len({next(iter(c.threads)) for c in cams}) == 6  # one thread per camera, not shared
    assert len(camera_threads()) == before


def test_pool_gather_tells_a_camera_timeout_from_no_answer() -> None:
    cams = [ThreadCheckingCamera("SNA"), ThreadCheckingCamera("SNB")]
    cams[0].block.clear()
    cams[1].block.clear()
    pool = WorkerPool(cams)
    futures = {"SNA": pool["SNA"].wait_frame(0.01), "SNB": pool["SNB"].wait_frame(1.0)}
    time.sleep(0.1)
    failures = WorkerPool.gather(futures, 0.1)
    assert "no frame" in str(failures["SNA"])  # the camera's own timeout
    assert "no answer" in str(failures["SNB"])  # still waiting at the deadline
    cams[1].block.set()
    assert pool.close(5) == {}


def test_pool_refuses_duplicate_serials_without_leaking_threads() -> None:
    before = len(camera_threads())
    with pytest.raises(ValueError, match="twice"):
        WorkerPool([ThreadCheckingCamera("SNX"), ThreadCheckingCamera("SNX")])
    time.sleep(0.05)
    assert len(camera_threads()) == before


def test_camera_health_rule() -> None:
    ok = camera_health(CameraStatus("SN1", True, 80, 100, SETTINGS), label="camera 3 (SN1)")
    assert ok.ok and ok.state == "ready" and ok.device == "camera 3 (SN1)" and ok.details["settings"]["iso"] == 100
    low = camera_health(CameraStatus("SN1", True, 5, 100))
    assert not low.ok and low.cause == "battery 5 %"
    full = camera_health(CameraStatus("SN1", True, 80, 0))
    assert not full.ok and "card full" in (full.cause or "")
    gone = camera_health(CameraStatus("SN1", False, error="unplugged"))
    assert not gone.ok and gone.state == "missing" and gone.cause == "unplugged"
