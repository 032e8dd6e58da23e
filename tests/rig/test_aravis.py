"""AravisCamera against Aravis's in-process ``Fake`` interface and ``arv-fake-gv-camera-0.8`` over loopback.

What the simulators really do (probed): the ``Fake`` interface device (serial ``"1"``, 512×512 Mono8 diagonal
ramp) accepts ``TriggerMode``/``TriggerSource`` but its stream free-runs at 25 fps regardless, so it tests
discovery, configuration read-back, buffers, PNG encoding, timestamps and teardown, not triggering. The GigE
Vision fake honours the trigger: with ``TriggerSource=Line0`` nothing arrives (no line can be driven), with
``Software`` exactly one frame per ``TriggerSoftware``; killing it turns the next control access into a
timeout (and, after Aravis's heartbeat gives up, a lost control channel). Pixel formats other than Mono8
are tested on synthetic buffers (neither fake streams them through our fixed-size buffer pool).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import signal
import subprocess
import time

import cv2
import numpy as np
import pytest

from rig.cameras.aravis import AravisCamera, _Held, _to_array, discover_aravis_cameras
from rig.cameras.base import Camera, CameraSettings, FrameRef
from rig.errors import CameraDisconnected, CameraError, CameraNotFound, CameraTimeout, CameraUnsupported

GV_TOOL = "arv-fake-gv-camera-0.8"


@pytest.fixture(scope="module")
def arv():
    import gi

    gi.require_version("Aravis", "0.8")
    from gi.repository import Aravis

    return Aravis


def os_threads() -> int:
    return len(os.listdir("/proc/self/task"))


@pytest.fixture
def fake_interface(arv):
    """Only the in-process Fake interface (GigE discovery would add a second per device-list update)."""
    arv.enable_interface("Fake")
    arv.disable_interface("GigEVision")
    yield arv
    arv.disable_interface("Fake")
    arv.enable_interface("GigEVision")


def _die_with_parent() -> None:
    """In the child before exec: SIGKILL it when the test process dies, however it dies (PR_SET_PDEATHSIG)."""
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)


class GvFake:
    """``arv-fake-gv-camera-0.8 -i 127.0.0.1 -s SERIAL`` as a child process; always killed at the end."""

    def __init__(self, arv, serial: str) -> None:
        self.arv, self.serial = arv, serial
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        exe = shutil.which(GV_TOOL)
        assert exe, f"{GV_TOOL} (Debian package aravis-tools) is not installed"
        # another GigE Vision camera on the loopback (a fake left by a killed test run) would answer for ours
        # once ours is killed, and the disconnect tests would pass or fail for the wrong reason
        stray = discover_aravis_cameras(self.arv)
        assert not stray, f"GigE Vision camera(s) already on the network before the test: {sorted(stray)} (kill them)"
        self.proc = subprocess.Popen([exe, "-i", "127.0.0.1", "-s", self.serial], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL, preexec_fn=_die_with_parent)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, f"{GV_TOOL} exited with {self.proc.returncode}"
            if self.serial in discover_aravis_cameras(self.arv):  # each discovery waits ~1 s for replies
                return
        raise AssertionError(f"{GV_TOOL} did not become discoverable within 15 s")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(5)
        self.proc = None


@pytest.fixture(scope="module")
def gv(arv):
    arv.disable_interface("Fake")
    fake = GvFake(arv, f"HBGV{os.getpid() % 100000}")
    try:
        fake.start()
        yield fake
    finally:
        fake.kill()


@pytest.fixture
def open_cams():
    cams: list[AravisCamera] = []
    yield cams
    for c in cams:
        c.close()


# ============================================================================================== Fake interface
@pytest.mark.hwsim
def test_fake_interface_open_status_settings(fake_interface, open_cams) -> None:
    cam = AravisCamera("1", trigger="software", buffers=4, position=12, arv_module=fake_interface)
    assert isinstance(cam, Camera)
    cam.open()
    open_cams.append(cam)
    assert cam.device_id == "Fake_1"
    st = cam.status()
    assert st.connected and st.battery_pct is None and st.free_shots is None
    assert cam._cam.get_string("TriggerMode") == "On" and cam._cam.get_string("TriggerSource") == "Software"
    cam.apply_settings(CameraSettings(0, "", "1/250", "ram", "raw"))
    assert cam.read_settings().shutter == "1/250"
    assert cam._cam.get_exposure_time() == pytest.approx(4000.0)
    with pytest.raises(CameraUnsupported) as err:
        cam.apply_settings(CameraSettings(100, "8", "1/250", "card", "raw"))
    assert set(err.value.unsupported) == {"iso", "aperture", "capture_target"}
    assert cam.health().ok and cam.health().device == "camera 12 (1)"
    cam.keepalive()


@pytest.mark.hwsim
def test_fake_interface_line_trigger_configuration(fake_interface, open_cams) -> None:
    cam = AravisCamera("1", trigger="line", line="Line0", arv_module=fake_interface)
    cam.open()
    open_cams.append(cam)
    assert (cam._cam.get_string("TriggerMode"), cam._cam.get_string("TriggerSource")) == ("On", "Line0")
    with pytest.raises(CameraUnsupported, match="software trigger on a camera triggered by Line0"):
        cam.software_trigger()
    bad = AravisCamera("1", trigger="line", line="Line7", arv_module=fake_interface)
    cam.close()
    with pytest.raises(CameraUnsupported, match=r"'Line7' not offered \(sources: Line0, Software\)"):
        bad.open()


@pytest.mark.hwsim
def test_fake_interface_frame_png_timestamps_delete(fake_interface, open_cams) -> None:
    cam = AravisCamera("1", trigger="software", buffers=3, arv_module=fake_interface)
    cam.open()
    open_cams.append(cam)
    cam.arm()
    cam.software_trigger()
    t0 = time.time()
    ref = cam.wait_frame(2.0)
    assert ref.serial == "1" and ref.folder == "stream" and abs(ref.capture_time - t0) < 2.0
    camera_ns, system_ns = cam.frame_timestamps(ref)
    assert camera_ns > 0 and abs(system_ns / 1e9 - ref.capture_time) < 1e-6
    frame = cam.download(ref)
    assert frame.mime == "image/png" and frame.data.startswith(b"\x89PNG")
    decoded = cv2.imdecode(np.frombuffer(frame.data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert decoded.shape == (512, 512) and decoded.dtype == np.uint8
    np.testing.assert_array_equal(decoded, cam.pixels(ref))
    assert int(decoded.max()) > int(decoded.min())  # the fake's ramp, not an empty buffer
    # more frames than buffers: buffers go back to the stream, so the pool never runs dry
    refs = [cam.wait_frame(2.0) for _ in range(6)]
    assert len({r.name for r in refs}) == 6 and len(cam.list_frames()) == 7
    cam.delete(ref)
    assert ref not in cam.list_frames()
    with pytest.raises(CameraError, match="not held"):
        cam.download(ref)


@pytest.mark.hwsim
def test_fake_interface_not_found_and_not_open(fake_interface) -> None:
    with pytest.raises(CameraNotFound, match=r"camera SN404: no Aravis device with this serial \(1 \(Fake_1\)\)"):
        AravisCamera("SN404", arv_module=fake_interface).open()
    cam = AravisCamera("1", arv_module=fake_interface)
    with pytest.raises(CameraDisconnected, match="not open"):
        cam.wait_frame(0.1)
    assert not cam.status().connected and cam.health().state == "missing"


@pytest.mark.hwsim
def test_fake_interface_close_stops_the_stream_thread(fake_interface) -> None:
    discover_aravis_cameras(fake_interface)  # Aravis's own process-wide threads start with the first scan
    before = os_threads()
    for _ in range(3):
        cam = AravisCamera("1", trigger="software", arv_module=fake_interface)
        cam.open()
        assert os_threads() > before  # the stream thread
        cam.wait_frame(2.0)
        cam.close()
        cam.close()  # idempotent
    deadline = time.monotonic() + 2
    while os_threads() > before and time.monotonic() < deadline:
        time.sleep(0.02)
    assert os_threads() == before


# ============================================================================================== GigE Vision fake
@pytest.mark.hwsim
def test_gv_line_trigger_waits_for_the_line(gv, open_cams) -> None:
    cam = AravisCamera(gv.serial, trigger="line", buffers=2, arv_module=gv.arv)
    cam.open()
    open_cams.append(cam)
    assert cam.device_id.endswith(gv.serial)
    cam.arm()
    with pytest.raises(CameraTimeout, match=r"no frame within 0\.4 s"):
        cam.wait_frame(0.4)


@pytest.mark.hwsim
def test_gv_software_trigger_one_frame_per_trigger(gv, open_cams) -> None:
    cam = AravisCamera(gv.serial, trigger="software", buffers=4, arv_module=gv.arv)
    cam.open()
    open_cams.append(cam)
    cam.arm()
    with pytest.raises(CameraTimeout):
        cam.wait_frame(0.3)  # nothing without a trigger
    for _ in range(2):
        t0 = time.time_ns()
        cam.software_trigger()
        ref = cam.wait_frame(3.0)
        camera_ns, system_ns = cam.frame_timestamps(ref)
        assert 0 <= system_ns - t0 < 2e9 and abs(camera_ns - t0) < 2e9  # the fake stamps with the host clock
        with pytest.raises(CameraTimeout):
            cam.wait_frame(0.15)  # exactly one frame per trigger
    frame = cam.download(ref)
    decoded = cv2.imdecode(np.frombuffer(frame.data, np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(decoded, cam.pixels(ref))
    cam.close()
    assert not cam.status().connected
    cam.open()  # reopens after close (acquisition was stopped cleanly)
    cam.software_trigger()
    assert cam.wait_frame(3.0).name != ref.name and cam.list_frames()[0].name != ref.name


@pytest.mark.hwsim
def test_gv_camera_killed_mid_session(gv, open_cams) -> None:
    cam = AravisCamera(gv.serial, trigger="software", buffers=2, arv_module=gv.arv)
    cam.open()
    open_cams.append(cam)
    gv.kill()
    try:
        t0 = time.monotonic()
        with pytest.raises((CameraTimeout, CameraDisconnected), match=f"camera {gv.serial}: execute TriggerSoftware"):
            cam.software_trigger()
        assert time.monotonic() - t0 < 10
        t0 = time.monotonic()
        cam.close()  # does not wait out the dead camera's register timeouts ...
        assert time.monotonic() - t0 < 0.5 and not cam.status().connected
    finally:
        cam.close()
        gv.start()  # later tests get their camera back
    # ... its objects are released on a daemon thread that ends once Aravis's finalizer gives up (~10 s)
    assert cam.release_thread is not None and cam.release_thread.daemon
    cam.release_thread.join(20)
    assert not cam.release_thread.is_alive()


# ============================================================================================== pixel formats
def held(arv, data: bytes, w: int, h: int, pf: int) -> _Held:
    return _Held(FrameRef("SN", "stream", "x.png", 0.0), data, w, h, pf, 0, 0)


def test_pixel_formats_convert_losslessly(arv) -> None:
    rng = np.random.default_rng(3)
    mono16 = rng.integers(0, 65535, (6, 8), dtype=np.uint16)
    got = _to_array(arv, held(arv, mono16.astype("<u2").tobytes(), 8, 6, arv.PIXEL_FORMAT_MONO_16), "SN")
    _, png = cv2.imencode(".png", got)
    np.testing.assert_array_equal(cv2.imdecode(png, cv2.IMREAD_UNCHANGED), mono16)
    rgb = rng.integers(0, 255, (4, 5, 3), dtype=np.uint8)
    bgr = _to_array(arv, held(arv, rgb.tobytes(), 5, 4, arv.PIXEL_FORMAT_RGB_8_PACKED), "SN")
    np.testing.assert_array_equal(bgr, rgb[..., ::-1])
    # a flat red scene seen through an RGGB mosaic demosaics to red
    mosaic = np.zeros((8, 8), np.uint8)
    mosaic[0::2, 0::2] = 200
    out = _to_array(arv, held(arv, mosaic.tobytes(), 8, 8, arv.PIXEL_FORMAT_BAYER_RG_8), "SN")
    assert out.shape == (8, 8, 3) and out[4, 4, 2] > 150 and out[4, 4, 0] < 50 and out[4, 4, 1] < 50
    with pytest.raises(CameraUnsupported, match="pixel format"):
        _to_array(arv, held(arv, b"\0" * 16, 4, 4, arv.PIXEL_FORMAT_YUV_422_PACKED), "SN")


def test_constructor_validates() -> None:
    with pytest.raises(ValueError, match="trigger"):
        AravisCamera("SN", trigger="edge")
    with pytest.raises(ValueError, match="buffers"):
        AravisCamera("SN", buffers=0)


@pytest.mark.hwsim
def test_factory_picks_the_trigger_from_the_channel(fake_interface, open_cams) -> None:
    from types import SimpleNamespace

    from rig.cameras.factory import build_camera

    wired = build_camera(SimpleNamespace(serial="1", position=3, bus="gige1", trigger_channel=2), "aravis",
                         transport=fake_interface)
    free = build_camera(SimpleNamespace(serial="1", position=3, bus="gige1", trigger_channel=None), "aravis",
                        transport=fake_interface)
    assert isinstance(wired, AravisCamera) and (wired.trigger, free.trigger) == ("line", "software")
    free.open()
    open_cams.append(free)
    assert free.bus == "gige1" and free._cam.get_string("TriggerSource") == "Software"
