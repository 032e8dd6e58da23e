"""Machine-vision cameras (GigE Vision, USB3 Vision) through Aravis 0.8 (``gi.repository.Aravis``).

A machine-vision camera has no card: a triggered exposure arrives as a buffer on the host's stream. So
:meth:`AravisCamera.wait_frame` pops a buffer, copies its pixels into host memory and gives the buffer back
to the stream at once (the pool of ``buffers`` stays full for the next trigger); the copy is "the frame on
the card" until :meth:`~AravisCamera.delete` or :meth:`~AravisCamera.close`. :meth:`~AravisCamera.download`
encodes it losslessly as PNG (``image/png``): Mono8/Mono16 as grey (uint8/uint16), Bayer 8-bit demosaiced
and RGB/BGR 8-bit as 8-bit BGR PNG. Each frame keeps two clocks (:meth:`~AravisCamera.frame_timestamps`):
the camera's own timestamp (ns, the camera's clock) and the host system time at arrival (ns since the UNIX
epoch), which is the :attr:`FrameRef.capture_time` because it is comparable across cameras.

Triggering: ``trigger="line"`` arms ``TriggerSelector=FrameStart``, ``TriggerMode=On``, ``TriggerSource=<line>``
(the rig's trigger box drives that input); ``trigger="software"`` uses ``TriggerSource=Software`` and
:meth:`~AravisCamera.software_trigger` executes ``TriggerSoftware``. Only the shutter (``ExposureTime``) maps to
:class:`~rig.cameras.base.CameraSettings`: such cameras have no ISO (gain instead), the aperture is on the lens,
the target is always host RAM and the format raw pixels; asking for other values raises
:class:`~rig.errors.CameraUnsupported`. There is no battery (``battery_pct=None``) and Aravis keeps the GigE
control channel alive itself (its heartbeat), so :meth:`~AravisCamera.keepalive` does nothing but check the
camera is open. A lost control channel (Aravis's ``control-lost`` signal) turns later calls into
:class:`~rig.errors.CameraDisconnected`. Not thread-safe: drive it from its
:class:`~rig.cameras.worker.CameraWorker`.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from rig.cameras.base import CameraSettings, CameraStatus, ClockReading, Frame, FrameRef, camera_health
from rig.cameras.gphoto import normalise_shutter, shutter_seconds
from rig.errors import CameraDisconnected, CameraError, CameraNotFound, CameraTimeout, CameraUnsupported
from rig.health import DeviceHealth

__all__ = ["AravisCamera", "discover_aravis_cameras"]

log = logging.getLogger(__name__)

FOLDER = "stream"
#: Aravis's device list is process-global: one update at a time
_LIST_LOCK = threading.Lock()


def _load_arv(arv_module: ModuleType | None) -> tuple[ModuleType, type[Exception]]:
    import gi

    gi.require_version("Aravis", "0.8")
    from gi.repository import GLib

    if arv_module is not None:
        return arv_module, GLib.Error
    from gi.repository import Aravis

    return Aravis, GLib.Error


def discover_aravis_cameras(arv_module: ModuleType | None = None) -> dict[str, str]:
    """``{serial: device id}`` of every camera the enabled Aravis interfaces see (GigE discovery takes ~1 s)."""
    arv, _ = _load_arv(arv_module)
    with _LIST_LOCK:
        arv.update_device_list()
        return {arv.get_device_serial_nbr(i): arv.get_device_id(i) for i in range(arv.get_n_devices())}


@dataclass(frozen=True)
class _Held:
    """A frame copied out of its stream buffer: raw pixels, GenICam pixel format, both clocks (ns)."""

    ref: FrameRef
    data: bytes
    width: int
    height: int
    pixel_format: int
    camera_ns: int
    system_ns: int


class AravisCamera:
    """One GenICam camera through Aravis (implements :class:`~rig.cameras.base.Camera`).

    Args:
        serial: the camera's serial number (``DeviceSerialNumber`` / the discovery reply).
        bus: the network segment or USB bus whose bandwidth its transfers share.
        trigger: ``"line"`` (hardware input ``line``) or ``"software"``.
        line: the trigger input (``"Line0"``, ``"Line1"``, ...), for ``trigger="line"``.
        buffers: stream buffers kept queued (>= 1); more absorbs bursts, each costs one payload of memory.
        position: rig position, for display names only.
        arv_module: the ``Aravis`` GI namespace (default: ``gi.repository.Aravis`` 0.8).
    """

    def __init__(
        self, serial: str, *, bus: str = "gige0", trigger: str = "line", line: str = "Line0", buffers: int = 8,
        position: int | None = None, arv_module: ModuleType | None = None,
    ) -> None:
        if trigger not in ("line", "software"):
            raise ValueError(f"trigger must be 'line' or 'software', got {trigger!r}")
        if int(buffers) < 1:
            raise ValueError(f"buffers must be >= 1, got {buffers!r}")
        self.serial = str(serial)
        self.bus = bus
        self.trigger = trigger
        self.line = line
        self.buffers = int(buffers)
        self.position = position
        self.device_id: str | None = None
        self._arv_module = arv_module
        self._arv: ModuleType | None = None
        self._gerror: type[Exception] = Exception
        self._cam: Any | None = None
        self._stream: Any | None = None
        self._lost = threading.Event()
        self._held: dict[str, _Held] = {}
        self._count = 0
        self._unanswered = False  # the last control access timed out or found the camera gone
        self.release_thread: threading.Thread | None = None

    # ------------------------------------------------------------------ plumbing
    @property
    def arv(self) -> ModuleType:
        if self._arv is None:
            self._arv, self._gerror = _load_arv(self._arv_module)
        return self._arv

    @property
    def label(self) -> str:
        return f"camera {self.position} ({self.serial})" if self.position is not None else f"camera {self.serial}"

    def _call(self, what: str, fn: Any, *args: Any) -> Any:
        try:
            result = fn(*args)
        except self._gerror as exc:
            self._unanswered = True
            if self._lost.is_set():
                raise CameraDisconnected(self.serial, f"{what} failed: control channel lost ({exc})") from exc
            code = getattr(exc, "code", None) if getattr(exc, "domain", "") == "arv-device-error-quark" else None
            if code == int(self.arv.DeviceError.TIMEOUT):
                raise CameraTimeout(self.serial, f"{what}: no answer ({exc})") from exc
            if code in (int(self.arv.DeviceError.NOT_CONNECTED), int(self.arv.DeviceError.TRANSFER_ERROR)):
                raise CameraDisconnected(self.serial, f"{what} failed: {exc}") from exc
            self._unanswered = False  # the camera answered, with an error
            raise CameraError(self.serial, f"{what} failed: {exc}") from exc
        self._unanswered = False
        return result

    def _camera(self) -> Any:
        if self._cam is None:
            raise CameraDisconnected(self.serial, "not open (call open() first)")
        if self._lost.is_set():
            raise CameraDisconnected(self.serial, f"control channel to {self.device_id} lost")
        return self._cam

    # ------------------------------------------------------------------ open / close
    def open(self) -> None:
        """Find the device by serial, set the trigger, queue the buffers and start acquisition."""
        if self._cam is not None:
            return
        arv = self.arv
        found = discover_aravis_cameras(arv)
        dev_id = next((d for s, d in found.items() if s.strip().upper() == self.serial.strip().upper()), None)
        if dev_id is None:
            seen = ", ".join(f"{s} ({d})" for s, d in found.items()) or "no camera on any enabled interface"
            raise CameraNotFound(self.serial, f"no Aravis device with this serial ({seen})")
        self.device_id = dev_id
        self._lost.clear()
        self._unanswered = False
        cam = self._call(f"open {dev_id}", arv.Camera.new, dev_id)
        try:
            self._configure(cam)
            stream = self._call("create stream", cam.create_stream, None, None)
            payload = int(self._call("read payload size", cam.get_payload))
            for _ in range(self.buffers):
                stream.push_buffer(arv.Buffer.new_allocate(payload))
            cam.get_device().connect("control-lost", self._on_control_lost)
            self._call("start acquisition", cam.start_acquisition)
        except BaseException:
            self._stop(cam)
            raise
        self._cam, self._stream = cam, stream
        self._held.clear()
        log.info("camera %s open as %s (%s trigger, %d buffers of %d bytes)", self.serial, dev_id,
                 self.line if self.trigger == "line" else "software", self.buffers, payload)

    def _configure(self, cam: Any) -> None:
        self._call("set acquisition mode", cam.set_acquisition_mode, self.arv.AcquisitionMode.CONTINUOUS)
        source = self.line if self.trigger == "line" else "Software"
        if self._call("check TriggerSelector", cam.is_feature_available, "TriggerSelector"):
            selectors = self._call("list trigger selectors", cam.dup_available_enumerations_as_strings, "TriggerSelector")
            if "FrameStart" in selectors:
                self._call("select FrameStart trigger", cam.set_string, "TriggerSelector", "FrameStart")
        sources = self._call("list trigger sources", cam.dup_available_enumerations_as_strings, "TriggerSource")
        if source not in sources:
            raise CameraUnsupported(self.serial, f"trigger source {source!r} not offered (sources: {', '.join(sources)})",
                                    unsupported={"trigger": source})
        self._call("set TriggerMode On", cam.set_string, "TriggerMode", "On")
        self._call(f"set TriggerSource {source}", cam.set_string, "TriggerSource", source)
        got = (cam.get_string("TriggerMode"), cam.get_string("TriggerSource"))
        if got != ("On", source):
            raise CameraError(self.serial, f"trigger set to On/{source} but camera reads {got[0]}/{got[1]}")

    def _on_control_lost(self, *_: Any) -> None:
        # runs on Aravis's heartbeat thread: only flag it, the owning thread reports it
        self._lost.set()
        log.error("camera %s: control channel lost", self.serial)

    def _stop(self, cam: Any) -> None:
        try:
            cam.stop_acquisition()
        except Exception as exc:  # the camera may already be gone; the session is ending anyway
            log.debug("camera %s: stop_acquisition failed: %s", self.serial, exc)

    def close(self) -> None:
        """Stop acquisition and release the stream and the device (idempotent); held frames are dropped.

        A camera that stopped answering is not told to stop (every register write would time out), and its
        objects are released on a short-lived daemon thread (:attr:`release_thread`): Aravis's finalizer
        still tries to give up control privilege and waits out its retries (~10 s on the GigE fake). That
        thread ends by itself as soon as the finalizer returns.
        """
        cam, stream, self._cam, self._stream = self._cam, self._stream, None, None
        self._held.clear()
        if cam is None:
            return
        if not (self._unanswered or self._lost.is_set()):
            self._stop(cam)
            return
        refs = [stream, cam]
        del cam, stream

        def release() -> None:
            refs.clear()  # drops the last references: the blocking finalizers run here, not in close()

        self.release_thread = threading.Thread(target=release, name=f"aravis-release-{self.serial}", daemon=True)
        self.release_thread.start()

    # ------------------------------------------------------------------ status and settings
    def read_settings(self) -> CameraSettings:
        us = float(self._call("read exposure time", self._camera().get_exposure_time))
        shutter = normalise_shutter(f"{us / 1e6:.9g}")
        return CameraSettings(iso=0, aperture="", shutter=shutter, capture_target="ram", image_format="raw")

    def apply_settings(self, settings: CameraSettings) -> None:
        """Set the exposure time from ``settings.shutter``; other differing fields raise CameraUnsupported."""
        cam = self._camera()
        current = self.read_settings()
        problems: dict[str, str] = {}
        for field, (have, want) in current.differences(settings).items():
            if field != "shutter":
                problems[field] = f"machine-vision camera has no {field} setting (it reads {have!r})"
                continue
            sec = shutter_seconds(str(want))
            if sec is None or sec <= 0:
                problems[field] = f"{want!r} is not an exposure time"
                continue
            lo, hi = self._call("read exposure bounds", cam.get_exposure_time_bounds)
            if not lo <= sec * 1e6 <= hi:
                problems[field] = f"{want!r} is outside {lo / 1e6:g}..{hi / 1e6:g} s"
                continue
            self._call("set exposure time", cam.set_exposure_time, sec * 1e6)
        if problems:
            raise CameraUnsupported(self.serial, "cannot apply " + "; ".join(f"{k}: {v}" for k, v in problems.items()),
                                    unsupported=problems)

    def status(self) -> CameraStatus:
        if self._cam is None:
            return CameraStatus(self.serial, False, error="not open")
        try:
            return CameraStatus(self.serial, True, None, None, self.read_settings())
        except CameraDisconnected as exc:
            return CameraStatus(self.serial, False, error=exc.problem)
        except CameraError as exc:
            return CameraStatus(self.serial, True, error=exc.problem)

    def health(self) -> DeviceHealth:
        return camera_health(self.status(), label=self.label)

    # ------------------------------------------------------------------ capture
    def arm(self) -> None:
        """Give back every buffer already waiting (frames from before this shot are not this shot's)."""
        self._camera()
        stream = self._stream
        assert stream is not None  # open() sets it with the camera
        dropped = 0
        while (buf := stream.try_pop_buffer()) is not None:
            stream.push_buffer(buf)
            dropped += 1
        if dropped:
            log.info("camera %s: dropped %d stale buffer(s) while arming", self.serial, dropped)

    def sync_clock(self) -> ClockReading | None:
        """None: a machine-vision camera's frames carry no EXIF time to correct (its exposure time comes from
        the trigger's feedback lines, or stays unverified)."""
        self._camera()
        return None

    def software_trigger(self) -> None:
        cam = self._camera()
        if self.trigger != "software":
            raise CameraUnsupported(self.serial, f"software trigger on a camera triggered by {self.line}",
                                    unsupported={"software_trigger": f"TriggerSource is {self.line}"})
        self._call("execute TriggerSoftware", cam.execute_command, "TriggerSoftware")

    def wait_frame(self, timeout_s: float) -> FrameRef:
        """Pop the next buffer (CameraTimeout after ``timeout_s``), copy it out, requeue the buffer."""
        self._camera()
        arv, stream = self.arv, self._stream
        assert stream is not None  # open() sets it with the camera
        timeout_us = max(0, int(float(timeout_s) * 1e6))
        buf = stream.timeout_pop_buffer(timeout_us) if timeout_us else stream.try_pop_buffer()
        if buf is None:
            if self._lost.is_set():
                raise CameraDisconnected(self.serial, f"control channel to {self.device_id} lost")
            raise CameraTimeout(self.serial, f"no frame within {timeout_s:g} s")
        try:
            status = buf.get_status()
            if status != arv.BufferStatus.SUCCESS:
                raise CameraError(self.serial, f"frame {buf.get_frame_id()} arrived broken ({status.value_nick})")
            held = self._copy(buf)
        finally:
            stream.push_buffer(buf)
        self._held[held.ref.name] = held
        return held.ref

    def _copy(self, buf: Any) -> _Held:
        self._count += 1
        system_ns = int(buf.get_system_timestamp()) or time.time_ns()
        name = f"{self.serial}_{self._count:06d}_{int(buf.get_frame_id())}.png"
        ref = FrameRef(self.serial, FOLDER, name, system_ns / 1e9)
        return _Held(ref, bytes(buf.get_image_data()), int(buf.get_image_width()), int(buf.get_image_height()),
                     int(buf.get_image_pixel_format()), int(buf.get_timestamp()), system_ns)

    def frame_timestamps(self, ref: FrameRef) -> tuple[int, int]:
        """``(camera timestamp ns on the camera's clock, host arrival ns since the epoch)`` of a held frame."""
        h = self._get(ref)
        return h.camera_ns, h.system_ns

    def pixels(self, ref: FrameRef) -> np.ndarray:
        """The held frame as an array: ``(H, W)`` uint8/uint16 grey or ``(H, W, 3)`` uint8 BGR."""
        return _to_array(self.arv, self._get(ref), self.serial)

    def _get(self, ref: FrameRef) -> _Held:
        h = self._held.get(ref.name)
        if h is None:
            raise CameraError(self.serial, f"frame {ref.name} is not held (deleted, or taken before the last open)")
        return h

    def download(self, ref: FrameRef) -> Frame:
        import cv2

        ok, png = cv2.imencode(".png", self.pixels(ref))
        if not ok:
            raise CameraError(self.serial, f"PNG encoding of {ref.name} failed")
        return Frame(self._get(ref).ref, png.tobytes(), "image/png")

    def delete(self, ref: FrameRef) -> None:
        self._get(ref)
        del self._held[ref.name]

    def list_frames(self) -> list[FrameRef]:
        self._camera()
        return sorted((h.ref for h in self._held.values()), key=lambda r: r.capture_time)

    def keepalive(self) -> None:
        """Nothing to do (Aravis's heartbeat keeps the control channel); raises if the camera is gone."""
        self._camera()


def _to_array(arv: ModuleType, h: _Held, serial: str) -> np.ndarray:
    import cv2

    pf, w, hgt = h.pixel_format, h.width, h.height
    mono8 = {arv.PIXEL_FORMAT_MONO_8}
    mono16 = {arv.PIXEL_FORMAT_MONO_10, arv.PIXEL_FORMAT_MONO_12, arv.PIXEL_FORMAT_MONO_14, arv.PIXEL_FORMAT_MONO_16}
    bayer8 = {
        arv.PIXEL_FORMAT_BAYER_RG_8: cv2.COLOR_BayerRGGB2BGR,
        arv.PIXEL_FORMAT_BAYER_GR_8: cv2.COLOR_BayerGRBG2BGR,
        arv.PIXEL_FORMAT_BAYER_GB_8: cv2.COLOR_BayerGBRG2BGR,
        arv.PIXEL_FORMAT_BAYER_BG_8: cv2.COLOR_BayerBGGR2BGR,
    }
    if pf in mono8:
        return np.frombuffer(h.data, np.uint8, w * hgt).reshape(hgt, w)
    if pf in mono16:
        return np.frombuffer(h.data, "<u2", w * hgt).reshape(hgt, w).astype(np.uint16)
    if pf in bayer8:
        return cv2.cvtColor(np.frombuffer(h.data, np.uint8, w * hgt).reshape(hgt, w), bayer8[pf])
    if pf == arv.PIXEL_FORMAT_RGB_8_PACKED:
        return cv2.cvtColor(np.frombuffer(h.data, np.uint8, w * hgt * 3).reshape(hgt, w, 3), cv2.COLOR_RGB2BGR)
    if pf == arv.PIXEL_FORMAT_BGR_8_PACKED:
        return np.frombuffer(h.data, np.uint8, w * hgt * 3).reshape(hgt, w, 3).copy()
    raise CameraUnsupported(serial, f"pixel format 0x{pf:08x} cannot be encoded as PNG", unsupported={"pixel_format": hex(pf)})
