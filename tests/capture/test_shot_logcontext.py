"""A context variable set around a shot reaches the log records of its worker threads (downloads, waits, writes)."""

from __future__ import annotations

import contextvars
import logging
import threading
from collections.abc import Iterator

import pytest

from capture.calibration import load_calibration
from capture.shot import Shot
from capture.state import ShotState
from rig.cameras.base import Frame, FrameRef
from tests.capture import fakes

#: stands in for the daemon's shoot-id variable: the mechanism is any ContextVar set before the shot runs
SHOOT = contextvars.ContextVar[str | None]("test_shoot", default=None)
camlog = logging.getLogger("tests.capture.fakecam")


class _Seen(logging.Handler):
    """Keeps ``(message, thread name, SHOOT)`` of every record, read in the emitting thread (emit is synchronous)."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.rows: list[tuple[str, str, str | None]] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.rows.append((record.getMessage(), threading.current_thread().name, SHOOT.get()))


@pytest.fixture
def seen(monkeypatch: pytest.MonkeyPatch) -> Iterator[_Seen]:
    """Fake cameras log from inside their download and wait; the shot's frame writer logs too."""
    plain_download, plain_wait, plain_write = fakes.CardCamera.download, fakes.CardCamera.wait_frame, Shot._write_frame

    def download(cam: fakes.CardCamera, ref: FrameRef) -> Frame:
        camlog.info("download %s", cam.serial)
        return plain_download(cam, ref)

    def wait_frame(cam: fakes.CardCamera, timeout_s: float) -> FrameRef:
        camlog.info("wait %s", cam.serial)
        return plain_wait(cam, timeout_s)

    def write_frame(shot: Shot, serial: str, frame: Frame) -> tuple[object, Frame]:
        camlog.info("write %s", serial)
        return plain_write(shot, serial, frame)

    monkeypatch.setattr(fakes.CardCamera, "download", download)
    monkeypatch.setattr(fakes.CardCamera, "wait_frame", wait_frame)
    monkeypatch.setattr(Shot, "_write_frame", write_frame)
    h = _Seen()
    camlog.addHandler(h)
    camlog.setLevel(logging.INFO)
    try:
        yield h
    finally:
        camlog.removeHandler(h)
        camlog.setLevel(logging.NOTSET)


def test_a_context_variable_set_before_the_shot_is_in_every_transfer_threads_records(make_daemon, seen) -> None:
    # one bus, two downloads at a time: four of the six downloads are started from another download's
    # completion callback on a camera's worker thread, not from the shot's thread
    d, _ = make_daemon(6, buses=1)
    # a thread that does not inherit the context sees the default: what the shot's threads would see without it
    token = SHOOT.set("shoot-42")
    try:
        t = threading.Thread(target=camlog.info, args=("bare thread",), name="bare")
        t.start()
        t.join()
        shot = Shot(d.store.new_id(), d.devices, d.store, calibration=load_calibration(d.config.calibration_dir))
        result = shot.run()
    finally:
        SHOOT.reset(token)
    assert result.state is ShotState.STORED
    assert seen.rows[0] == ("bare thread", "bare", None)
    rows = seen.rows[1:]
    for what in ("wait", "download", "write"):
        mine = [r for r in rows if r[0].startswith(what + " ")]
        assert len(mine) == 6, (what, rows)
        assert all(value == "shoot-42" for _, _, value in mine), mine
    threads = {what: {thread for m, thread, _ in rows if m.startswith(what + " ")} for what in ("wait", "download", "write")}
    assert all(t.startswith("camera-") for t in threads["wait"] | threads["download"]), threads
    assert all(t.startswith(f"shot-{shot.shot_id}-write") for t in threads["write"]), threads
