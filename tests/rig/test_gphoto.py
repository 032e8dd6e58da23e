"""GPhotoCamera: against libgphoto2's virtual camera (hwsim, in a subprocess) and a fake ``gphoto2`` module.

The virtual camera that python-gphoto2 bundles (the ``vusb`` port driver, active when ``VCAMERADIR`` is set
before ``import gphoto2``) is a generic PTP camera. What it really supports, found by probing it:
serial number ``0.1`` (``serialnumber`` widget); autodetect on one USB port; battery level (50 %) and free
images (storage info); ``f-number``, ``shutterspeed`` (seconds, ``"0.0100s"``) and ``capturetarget``
read/write; ``trigger_capture`` and ``capture`` (both duplicate a JPEG of ``VCAMERADIR``); FILE_ADDED events
(after a trigger, and on demand through the PTP opcode 0x9999, which we use as the hardware-trigger path);
``file_get``, ``file_delete`` (virtual: the folder is untouched) and the folder walk. It has **no** ISO and
**no** image-format widget (only "Capture Formats: JPEG" in its summary), cannot be unplugged or moved to
another port, and reports its battery as a percentage. Time, as the sync levels need it (``capture.sync``):
after ``trigger_capture`` it reports FOLDER_ADDED (the first time), FILE_ADDED, then CAPTURE_COMPLETE about
0.1 s later; its files are byte copies of a ``VCAMERADIR`` JPEG, so their EXIF is the source's (none is
added) and their file time is the source file's ``mtime``, not the capture's; its ``datetime`` widget takes a
new value and ignores it, reading the host's UTC clock in whole seconds (we run it with ``TZ=UTC``: libgphoto2
reads a PTP date as local time). Its two capture paths count file names separately, so ``trigger_capture``
and opcode 0x9999 can both name a file ``GPH_0099.JPG``. Those paths — ISO and image-format widgets under the
vendors' names, Canon's battery words, serial from the summary, the replug rescan, two cameras on two ports,
``capture()`` when ``trigger_capture`` is missing, and every error mapping — are tested with the fake module
below instead.

The virtual-camera tests (class ``TestVcam``) only exist in a child pytest started by
:func:`test_libgphoto2_virtual_camera_contract` with ``VCAMERADIR`` set, so that no other test's
``import gphoto2`` (without the variable) decides which port driver this process uses.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import time
from collections import deque
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from rig.cameras.base import Camera, CameraSettings
from rig.cameras.gphoto import (
    GPhotoCamera,
    classify_format,
    classify_target,
    discover_gphoto_cameras,
    normalise_aperture,
    normalise_iso,
    normalise_shutter,
    parse_battery,
    shutter_seconds,
)
from rig.errors import CameraDisconnected, CameraError, CameraNotFound, CameraTimeout, CameraUnsupported

REPO = Path(__file__).resolve().parents[2]
INNER = os.environ.get("HAIRBOOTH_VCAM_INNER") == "1"


# ============================================================================================== fake gphoto2
class FakeGPhoto2Error(Exception):
    def __init__(self, code: int) -> None:
        self.code = code
        self.string = {-2: "Bad parameters", -6: "Unsupported operation", -7: "I/O problem", -10: "Timeout",
                       -52: "Could not find the requested device on the USB port", -108: "File not found"}.get(code, "error")
        super().__init__(f"[{code}] {self.string}")


class FakeWidget:
    def __init__(self, name: str, value: Any = None, choices: tuple[str, ...] = (), *, readonly: bool = False) -> None:
        self.name, self.value, self.choices, self.readonly = name, value, list(choices), readonly
        self.children: list[FakeWidget] = []
        self.changed = False

    def get_name(self) -> str:
        return self.name

    def get_value(self) -> Any:
        return self.value

    def set_value(self, value: Any) -> None:
        if self.choices and value not in self.choices:
            raise FakeGPhoto2Error(-2)
        self.value, self.changed = value, True

    def get_readonly(self) -> int:
        return int(self.readonly)

    def count_choices(self) -> int:
        return len(self.choices)

    def get_choice(self, i: int) -> str:
        return self.choices[i]

    def get_child_by_name(self, name: str) -> FakeWidget:
        for c in self.children:
            if c.name == name:
                return c
            try:
                return c.get_child_by_name(name)
            except FakeGPhoto2Error:
                pass
        raise FakeGPhoto2Error(-2)


class FakeList:
    def __init__(self, items: list[tuple[str, str]]) -> None:
        self.items = items

    def count(self) -> int:
        return len(self.items)

    def get_name(self, i: int) -> str:
        return self.items[i][0]

    def get_value(self, i: int) -> str:
        return self.items[i][1]


class FakeBody:
    """One physical camera on a fake USB port: widgets, card folders, queued events, injectable failures."""

    def __init__(self, serial: str, *, model: str = "Canon EOS 600D", widgets: dict[str, tuple] | None = None,
                 serial_widget: str | None = "serialnumber", trigger_capture: bool = True,
                 free_images: int | None = 900, summary_extra: str = "") -> None:
        self.serial, self.model = serial, model
        self.widgets = dict(widgets if widgets is not None else CANON_WIDGETS)
        if serial_widget:
            self.widgets[serial_widget] = (serial, (), True)
        self.trigger_capture = trigger_capture
        self.free_images = free_images
        self.summary_extra = summary_extra
        self.folders: dict[str, dict[str, tuple[bytes, int]]] = {"/store_00020001/DCIM/100CANON": {}}
        self.events: deque[tuple[int, Any]] = deque()
        self.fail: dict[str, int] = {}
        self.unplugged = False
        self.counter = 1
        self.inits = 0
        self.set_configs: list[dict[str, Any]] = []
        self.single_reads: list[str] = []
        #: the body's clock (``clock_widget``: None for none): host time + ``clock_offset_s``, whole seconds;
        #: a write sets it to the second written unless ``clock_ignores_set`` (or the widget is read-only)
        self.clock_widget: str | None = None
        self.clock_offset_s = 0.0
        self.clock_ignores_set = False
        self.clock_readonly = False

    def new_file(self) -> SimpleNamespace:
        name = f"IMG_{self.counter:04d}.JPG"
        self.counter += 1
        folder = "/store_00020001/DCIM/100CANON"
        data = b"\xff\xd8" + self.serial.encode() + name.encode() + b"\xff\xd9"
        self.folders[folder][name] = (data, 1_700_000_000 + self.counter)
        return SimpleNamespace(folder=folder, name=name)


CANON_WIDGETS: dict[str, tuple] = {
    "iso": ("100", ("Auto", "100", "200", "400", "800"), False),
    "aperture": ("5.6", ("4", "5.6", "8", "11"), False),
    "shutterspeed": ("1/60", ("1/60", "1/125", "1/250", "2", "bulb"), False),
    "capturetarget": ("Internal RAM", ("Internal RAM", "Memory card"), False),
    "imageformat": ("RAW", ("Large Fine JPEG", "Small Normal JPEG", "RAW", "RAW + Large Fine JPEG"), False),
    "batterylevel": ("100%", (), True),
}
NIKON_WIDGETS: dict[str, tuple] = {
    "iso": ("ISO 200", ("ISO 100", "ISO 200"), False),
    "f-number": ("f/5.6", ("f/5.6", "f/8"), False),
    "shutterspeed": ("1/125", ("1/125", "1/250"), False),
    "capturetarget": ("Memory card", ("Internal RAM", "Memory card"), False),
    "imagequality": ("NEF+Fine", ("JPEG Basic", "JPEG Fine", "NEF (Raw)", "NEF+Fine"), False),
    "batterylevel": ("Low", (), True),
}


def make_fake_gp(bodies: dict[str, FakeBody]) -> SimpleNamespace:
    """A ``gphoto2``-shaped namespace whose cameras are the ``bodies`` on their ports (mutable: replug by moving)."""
    gp = SimpleNamespace(
        GPhoto2Error=FakeGPhoto2Error, GP_EVENT_UNKNOWN=0, GP_EVENT_TIMEOUT=1, GP_EVENT_FILE_ADDED=2,
        GP_EVENT_FOLDER_ADDED=3, GP_EVENT_CAPTURE_COMPLETE=4, GP_CAPTURE_IMAGE=0, GP_FILE_TYPE_NORMAL=1,
        GP_OPERATION_CAPTURE_IMAGE=1, GP_OPERATION_TRIGGER_CAPTURE=32, GP_STORAGEINFO_FREESPACEIMAGES=64,
        GP_FILE_INFO_MTIME=128, bodies=bodies,
    )

    class PortInfoList:
        def load(self) -> None:
            self.paths = [*sorted(bodies), "usb:009,009"]

        def lookup_path(self, path: str) -> int:
            return self.paths.index(path) if path in self.paths else -5

        def __getitem__(self, i: int) -> str:
            return self.paths[i]

    class Camera:
        @staticmethod
        def autodetect() -> FakeList:
            return FakeList([(b.model, p) for p, b in sorted(bodies.items())])

        def __init__(self) -> None:
            self.port: str | None = None

        def set_port_info(self, port: str) -> None:
            self.port = port

        def _body(self, method: str) -> FakeBody:
            body = bodies.get(self.port or "")
            if body is None or body.unplugged:
                raise FakeGPhoto2Error(-7 if method != "init" else -52)
            if method in body.fail:
                raise FakeGPhoto2Error(body.fail[method])
            return body

        def init(self) -> None:
            self._body("init").inits += 1

        def exit(self) -> None:
            pass

        def get_summary(self) -> str:
            b = self._body("get_summary")
            return f"Manufacturer: Fake\nModel: {b.model}\n  Serial Number: {b.serial}\n{b.summary_extra}"

        def get_abilities(self) -> SimpleNamespace:
            b = self._body("get_abilities")
            return SimpleNamespace(model=b.model, operations=1 | (32 if b.trigger_capture else 0))

        def get_config(self) -> FakeWidget:
            b = self._body("get_config")
            root = FakeWidget("main")
            section = FakeWidget("settings")
            root.children.append(section)
            for name, (value, choices, ro) in b.widgets.items():
                section.children.append(FakeWidget(name, value, choices, readonly=ro))
            return root

        def set_config(self, root: FakeWidget) -> None:
            b = self._body("set_config")
            changed = {w.name: w.value for w in root.children[0].children if w.changed}
            b.set_configs.append(changed)
            for name, value in changed.items():
                _, choices, ro = b.widgets[name]
                b.widgets[name] = (value, choices, ro)

        def get_single_config(self, name: str) -> FakeWidget:
            b = self._body("get_single_config")
            b.single_reads.append(name)
            if name == b.clock_widget:
                return FakeWidget(name, int(time.time() + b.clock_offset_s), readonly=b.clock_readonly)
            if name not in b.widgets:
                raise FakeGPhoto2Error(-2)
            return FakeWidget(name, b.widgets[name][0])

        def set_single_config(self, name: str, widget: FakeWidget) -> None:
            b = self._body("set_single_config")
            if name != b.clock_widget or b.clock_readonly:
                raise FakeGPhoto2Error(-2)
            if not b.clock_ignores_set:  # the body starts counting from the second written
                b.clock_offset_s = int(widget.value) - time.time()

        def get_storageinfo(self) -> list[SimpleNamespace]:
            b = self._body("get_storageinfo")
            if b.free_images is None:
                return [SimpleNamespace(fields=8, freeimages=0)]
            return [SimpleNamespace(fields=64 | 8, freeimages=b.free_images)]

        def wait_for_event(self, timeout_ms: int) -> tuple[int, Any]:
            b = self._body("wait_for_event")
            if b.events:
                return b.events.popleft()
            time.sleep(min(timeout_ms, 5) / 1000)
            return 1, None

        def trigger_capture(self) -> None:
            b = self._body("trigger_capture")
            path = b.new_file()
            b.events.extend([(3, None), (2, path), (4, None)])

        def capture(self, kind: int) -> SimpleNamespace:
            b = self._body("capture")
            path = b.new_file()
            b.events.append((2, path))  # some drivers also report the captured file as an event
            return path

        def file_get(self, folder: str, name: str, kind: int) -> SimpleNamespace:
            b = self._body("file_get")
            if name not in b.folders.get(folder, {}):
                raise FakeGPhoto2Error(-108)
            data = b.folders[folder][name][0]
            return SimpleNamespace(get_data_and_size=lambda: memoryview(data))

        def file_delete(self, folder: str, name: str) -> None:
            b = self._body("file_delete")
            if b.folders.get(folder, {}).pop(name, None) is None:
                raise FakeGPhoto2Error(-108)

        def file_get_info(self, folder: str, name: str) -> SimpleNamespace:
            b = self._body("file_get_info")
            return SimpleNamespace(file=SimpleNamespace(fields=128, mtime=b.folders[folder][name][1]))

        def folder_list_files(self, folder: str) -> FakeList:
            b = self._body("folder_list_files")
            return FakeList([(n, "") for n in sorted(b.folders.get(folder, {}))])

        def folder_list_folders(self, folder: str) -> FakeList:
            b = self._body("folder_list_folders")
            base = folder.rstrip("/") + "/"
            subs = {p[len(base):].split("/")[0] for p in b.folders if p.startswith(base) and p != folder}
            return FakeList([(s, "") for s in sorted(subs)])

    gp.PortInfoList = PortInfoList
    gp.Camera = Camera
    return gp


SETTINGS = CameraSettings(iso=100, aperture="8", shutter="1/125", capture_target="card", image_format="jpeg")


@pytest.fixture
def canon() -> tuple[FakeBody, SimpleNamespace]:
    body = FakeBody("083073012345")
    return body, make_fake_gp({"usb:001,004": body})


# ============================================================================================== unit tests (fake)
@pytest.mark.parametrize(("text", "want"), [("f/5.6", "5.6"), ("F8", "8"), ("8", "8"), ("f/11.0", "11"), ("auto", "auto")])
def test_normalise_aperture(text: str, want: str) -> None:
    assert normalise_aperture(text) == want


@pytest.mark.parametrize(
    ("text", "seconds", "canonical"),
    [("1/125", 1 / 125, "1/125"), ("0.0050s", 0.005, "1/200"), ("1/200s", 0.005, "1/200"), ("2", 2.0, "2"),
     ('1"3', 1.3, "1.3"), ("0.3", 0.3, "0.3"), ("bulb", None, "bulb"), ("0.0012s", 0.0012, "1/833")],
)
def test_shutter_parsing(text: str, seconds: float | None, canonical: str) -> None:
    got = shutter_seconds(text)
    assert got == pytest.approx(seconds) if seconds is not None else got is None
    assert normalise_shutter(text) == canonical


def test_iso_format_target_battery_parsing() -> None:
    assert [normalise_iso(v) for v in ("ISO 100", "3200", "Auto", "")] == [100, 3200, 0, 0]
    assert [classify_format(v) for v in ("Large Fine JPEG", "RAW", "RAW + Large Fine JPEG", "NEF (Raw)", "NEF+Fine",
                                         "JPEG Basic", "Standard", "bogus")] == \
        ["jpeg", "raw", "raw+jpeg", "raw", "raw+jpeg", "jpeg", "jpeg", None]
    assert [classify_target(v) for v in ("Memory card", "Internal RAM", "sdram", "x")] == ["card", "ram", "ram", None]
    assert [parse_battery(v) for v in ("50%", "100", "Full", "Low", "???")] == [50, 100, 100, 5, None]


def test_fake_module_camera_satisfies_protocol(canon) -> None:
    body, gp = canon
    assert isinstance(GPhotoCamera(body.serial, gp_module=gp), Camera)


def test_canon_settings_read_normalised_and_only_differences_pushed(canon) -> None:
    body, gp = canon
    cam = GPhotoCamera("83073012345", gp_module=gp)  # leading zero dropped, as a technician may type it
    cam.open()
    assert cam.read_settings() == CameraSettings(100, "5.6", "1/60", "ram", "raw")
    cam.apply_settings(SETTINGS)
    assert body.set_configs == [{"aperture": "8", "shutterspeed": "1/125", "capturetarget": "Memory card",
                                 "imageformat": "Large Fine JPEG"}]  # iso already 100: not pushed
    assert cam.read_settings() == replace(SETTINGS, image_quality="Large Fine")  # the quality is read, not asked for
    cam.apply_settings(SETTINGS)
    assert len(body.set_configs) == 1  # nothing differs: no push at all
    st = cam.status()
    assert st.connected and st.battery_pct == 100 and st.free_shots == 900 and st.settings is not None
    assert SETTINGS.differences(st.settings) == {}


def test_nikon_widget_names_and_format_choice() -> None:
    body = FakeBody("3012345", model="Nikon DSC D750", widgets=NIKON_WIDGETS)
    cam = GPhotoCamera("3012345", gp_module=make_fake_gp({"usb:002,007": body}))
    cam.open()
    assert cam.read_settings() == CameraSettings(200, "5.6", "1/125", "card", "raw+jpeg", image_quality="Fine")
    cam.apply_settings(CameraSettings(100, "8", "1/125", "card", "jpeg"))
    assert body.set_configs[-1] == {"iso": "ISO 100", "f-number": "f/8", "imagequality": "JPEG Fine"}
    health = cam.health()
    assert cam.status().battery_pct == 5 and not health.ok and "battery 5 %" in (health.cause or "")


def test_unsupported_settings_are_named_and_the_rest_applied() -> None:
    widgets = {k: v for k, v in CANON_WIDGETS.items() if k not in ("iso", "imageformat")}
    body = FakeBody("SN1", widgets=widgets)
    cam = GPhotoCamera("SN1", gp_module=make_fake_gp({"usb:001,001": body}))
    cam.open()
    assert cam.read_settings().iso == 0 and set(cam.unsupported_settings) == {"iso", "image_format"}
    with pytest.raises(CameraUnsupported) as err:
        cam.apply_settings(CameraSettings(100, "1.2", "1/250", "card", "raw"))
    assert set(err.value.unsupported) == {"iso", "aperture", "image_format"}
    msg = str(err.value)
    assert "camera SN1" in msg and "no iso setting" in msg and "'1.2' is not offered (choices: 4, 5.6, 8, 11)" in msg
    assert body.set_configs == [{"shutterspeed": "1/250", "capturetarget": "Memory card"}]


#: a Canon EOS body's booth settings, with the widget names and choices of libgphoto2's ptp2 driver (config.c)
EOS_BOOTH_WIDGETS: dict[str, tuple] = {
    **CANON_WIDGETS,
    "whitebalance": ("Auto", ("Auto", "Daylight", "Shadow", "Cloudy", "Tungsten", "Fluorescent", "Flash", "Manual",
                              "Color Temperature"), False),
    "colortemperature": ("5200", (), False),
    "picturestyle": ("Standard", ("Auto", "Standard", "Portrait", "Landscape", "Neutral", "Faithful", "Monochrome"), False),
    "focusmode": ("One Shot", ("One Shot", "AI Focus", "AI Servo", "Manual"), False),
    "drivemode": ("Continuous", ("Single", "Continuous", "Timer 10 sec", "Timer 2 sec", "Single Silent"), False),
    "customfuncex": ("b4,4,1,2c,3,101,1,0,103,1,0,10f,1,0,2,2c,3,201,1,0,202,1,0,203,1,0,3,14,1,60f,1,0,4,38,4,701,1,0,"
                     "704,1,0,811,1,0,80f,1,0,", (), False),
}
BOOTH = CameraSettings(100, "8", "1/125", "card", "jpeg", white_balance="5500K", picture_style="Neutral", focus_mode="MF",
                       drive_mode="Single", image_quality="Large Fine", mirror_lockup=True)


def test_booth_settings_white_balance_kelvin_style_focus_drive_quality_mirror_lockup() -> None:
    body = FakeBody("SN1", widgets=EOS_BOOTH_WIDGETS)
    cam = GPhotoCamera("SN1", gp_module=make_fake_gp({"usb:001,001": body}))
    cam.open()
    have = cam.read_settings()
    assert (have.white_balance, have.picture_style, have.focus_mode, have.drive_mode, have.mirror_lockup) == (
        "Auto", "Standard", "One Shot", "Continuous", False)
    assert set(BOOTH.differences(have)) == {"aperture", "shutter", "capture_target", "image_format", "image_quality",
                                            "white_balance", "picture_style", "focus_mode", "drive_mode", "mirror_lockup"}
    cam.apply_settings(BOOTH)
    pushed = body.set_configs[-1]
    assert pushed["whitebalance"] == "Color Temperature" and pushed["colortemperature"] == "5500"
    assert (pushed["picturestyle"], pushed["focusmode"], pushed["drivemode"], pushed["imageformat"]) == (
        "Neutral", "Manual", "Single", "Large Fine JPEG")
    assert ",60f,1,1," in pushed["customfuncex"] and pushed["customfuncex"].count(",1,1,") == 1  # only that function
    after = cam.read_settings()
    assert BOOTH.differences(after) == {} and after.white_balance == "5500K" and after.focus_mode == "Manual"
    # raw+jpeg with the same JPEG quality picks the RAW + Large Fine JPEG choice
    cam.apply_settings(replace(BOOTH, image_format="raw+jpeg"))
    assert body.set_configs[-1] == {"imageformat": "RAW + Large Fine JPEG"}


def test_booth_settings_a_body_lacks_are_named_and_left_out_settings_not_checked() -> None:
    widgets = {k: v for k, v in EOS_BOOTH_WIDGETS.items() if k not in ("customfuncex", "colortemperature")}
    body = FakeBody("SN1", widgets=widgets)
    cam = GPhotoCamera("SN1", gp_module=make_fake_gp({"usb:001,001": body}))
    cam.open()
    have = cam.read_settings()
    assert have.mirror_lockup is None  # no custom-function widget: the body has no mirror lock-up to read
    with pytest.raises(CameraUnsupported) as err:
        cam.apply_settings(replace(BOOTH, picture_style="Fine Detail"))
    assert set(err.value.unsupported) == {"white_balance", "mirror_lockup", "picture_style"}
    msg = str(err.value)
    assert "no colour-temperature white balance" in msg and "no mirror lock-up" in msg
    assert "'Fine Detail' is not offered (choices: Auto, Standard," in msg
    assert body.set_configs[-1]["focusmode"] == "Manual"  # what the body has was still applied
    plain = CameraSettings(100, "5.6", "1/60", "ram", "raw")  # no booth settings given: none compared
    assert plain.differences(have) == {}


def test_jpeg_only_body_without_format_widget_reads_jpeg() -> None:
    widgets = {k: v for k, v in CANON_WIDGETS.items() if k != "imageformat"}
    body = FakeBody("SN1", widgets=widgets, summary_extra="Capture Formats: JPEG\n")
    cam = GPhotoCamera("SN1", gp_module=make_fake_gp({"usb:001,001": body}))
    cam.open()
    assert cam.read_settings().image_format == "jpeg" and "image_format" not in cam.unsupported_settings


def test_read_only_widget_is_reported() -> None:
    widgets = dict(CANON_WIDGETS)
    widgets["iso"] = ("200", ("100", "200"), True)
    cam = GPhotoCamera("SN1", gp_module=make_fake_gp({"usb:001,001": FakeBody("SN1", widgets=widgets)}))
    cam.open()
    with pytest.raises(CameraUnsupported, match="read-only"):
        cam.apply_settings(CameraSettings(100, "5.6", "1/60", "ram", "raw"))


def test_serial_from_summary_when_no_widget() -> None:
    body = FakeBody("ABC123", serial_widget=None)
    cam = GPhotoCamera("abc123", gp_module=make_fake_gp({"usb:001,002": body}))
    cam.open()
    assert cam.port == "usb:001,002"


def test_open_rescans_when_the_port_changed_and_matches_by_serial() -> None:
    a, b = FakeBody("SNA"), FakeBody("SNB")
    bodies = {"usb:001,004": a, "usb:001,005": b}
    gp = make_fake_gp(bodies)
    cam_a = GPhotoCamera("SNA", port="usb:001,004", gp_module=gp)
    cam_a.open()
    cam_a.close()
    # replug: the two cables swapped ports
    bodies["usb:001,004"], bodies["usb:001,005"] = b, a
    cam_a.open()
    assert cam_a.port == "usb:001,005"
    inits_a = a.inits
    cam_b = GPhotoCamera("SNB", port="usb:001,005", gp_module=gp)  # stale hint pointing at A's port
    cam_b.open()
    assert cam_b.port == "usb:001,004"
    assert a.inits == inits_a  # the port held by cam_a was not probed again
    assert discover_gphoto_cameras(gp) == {"SNA": "usb:001,005", "SNB": "usb:001,004"}
    with pytest.raises(CameraNotFound) as err:
        GPhotoCamera("SNC", gp_module=gp).open()
    assert "usb:001,005: SNA" in str(err.value) and "usb:001,004: SNB" in str(err.value)
    assert isinstance(err.value, LookupError)


def test_capture_path_without_trigger_capture_reports_each_file_once() -> None:
    body = FakeBody("SN1", trigger_capture=False)
    cam = GPhotoCamera("SN1", gp_module=make_fake_gp({"usb:001,001": body}))
    cam.open()
    cam.arm()
    cam.software_trigger()
    ref = cam.wait_frame(1.0)
    assert ref.name == "IMG_0001.JPG" and abs(ref.capture_time - time.time()) < 5
    with pytest.raises(CameraTimeout):
        cam.wait_frame(0.05)  # the driver's FILE_ADDED for the same file is not a second frame
    frame = cam.download(ref)
    assert frame.data == body.folders[ref.folder][ref.name][0] and frame.mime == "image/jpeg"


def test_trigger_capture_events_arm_drains_stale_ones(canon) -> None:
    body, gp = canon
    cam = GPhotoCamera(body.serial, gp_module=gp)
    cam.open()
    body.events.append((2, body.new_file()))  # a frame from an earlier shot
    cam.arm()
    assert not body.events
    with pytest.raises(CameraTimeout, match=r"no new frame within 0\.05 s"):
        cam.wait_frame(0.05)
    cam.software_trigger()
    ref = cam.wait_frame(1.0)
    assert ref.name == "IMG_0002.JPG"
    names = [r.name for r in cam.list_frames()]
    assert names == ["IMG_0001.JPG", "IMG_0002.JPG"]
    cam.delete(ref)
    assert [r.name for r in cam.list_frames()] == ["IMG_0001.JPG"]


def test_errors_name_the_serial_and_what_failed(canon) -> None:
    body, gp = canon
    cam = GPhotoCamera(body.serial, gp_module=gp)
    with pytest.raises(CameraDisconnected, match="not open"):
        cam.arm()
    cam.open()
    body.fail["file_get"] = -1
    with pytest.raises(CameraError, match=r"camera 083073012345: download /x/IMG_9.JPG failed: \[-1\]"):
        cam.download(SimpleNamespace(folder="/x", name="IMG_9.JPG"))
    body.fail["wait_for_event"] = -10
    with pytest.raises(CameraTimeout, match="wait for event failed"):
        cam.wait_frame(1.0)
    body.fail["trigger_capture"] = -6
    with pytest.raises(CameraUnsupported, match="trigger capture failed"):
        cam.software_trigger()
    body.fail.clear()
    body.fail["get_storageinfo"] = -6
    assert cam.status().free_shots is None  # storage info unsupported: unknown, not an error
    body.fail.clear()
    body.free_images = None
    assert cam.status().free_shots is None
    body.unplugged = True
    with pytest.raises(CameraDisconnected, match="camera disconnected from usb:001,004") as err:
        cam.list_frames()
    assert isinstance(err.value, ConnectionError)
    st = cam.status()
    assert not st.connected and st.error == "not open"
    body.unplugged = False
    cam.open()  # reconnects after a replug
    assert cam.status().connected


def test_keepalive_reads_one_widget_and_reports_a_lost_camera(canon) -> None:
    body, gp = canon
    cam = GPhotoCamera(body.serial, gp_module=gp)
    cam.open()
    cam.keepalive()
    assert body.single_reads == ["batterylevel"]
    body.unplugged = True
    with pytest.raises(CameraDisconnected, match="keep-alive"):
        cam.keepalive()


def test_status_while_unplugged_is_not_an_exception(canon) -> None:
    body, gp = canon
    cam = GPhotoCamera(body.serial, gp_module=gp, position=7)
    cam.open()
    body.unplugged = True
    st = cam.status()
    assert not st.connected and "read config failed" in (st.error or "")
    h = cam.health()
    assert h.device == "camera 7 (083073012345)" and not h.ok and h.state == "missing"


# ---------------------------------------------------------------------------------------------- the clock
@pytest.mark.parametrize("widget", ["datetime", "datetimeutc"])
def test_sync_clock_sets_the_body_to_the_hosts_second_and_reads_it_back(canon, widget: str) -> None:
    body, gp = canon
    body.clock_widget, body.clock_offset_s = widget, 1234.5  # never set: 20 minutes off
    cam = GPhotoCamera(body.serial, gp_module=gp)
    cam.open()
    r = cam.sync_clock()
    assert r is not None and r.widget == widget and r.was_set
    assert abs(r.offset_s - body.clock_offset_s) <= r.uncertainty_s < 0.1  # the write's offset, to the call's time
    assert -1.0 < body.clock_offset_s <= 0.0  # the body counts from the whole second it was sent


def test_sync_clock_of_a_body_that_keeps_its_own_time_reads_its_offset_back(canon) -> None:
    body, gp = canon
    body.clock_widget, body.clock_offset_s, body.clock_ignores_set = "datetime", -3600.3, True
    cam = GPhotoCamera(body.serial, gp_module=gp)
    cam.open()
    r = cam.sync_clock()
    assert r is not None and not r.was_set and abs(r.offset_s + 3600.3) <= r.uncertainty_s <= 0.6
    body.clock_ignores_set, body.clock_readonly = False, True  # a read-only widget: not written, only read
    r = cam.sync_clock()
    assert r is not None and not r.was_set and abs(r.offset_s + 3600.3) <= r.uncertainty_s
    assert body.clock_offset_s == -3600.3


def test_sync_clock_without_a_clock_widget_is_none_and_a_lost_camera_raises(canon) -> None:
    body, gp = canon
    cam = GPhotoCamera(body.serial, gp_module=gp)
    cam.open()
    assert cam.sync_clock() is None
    body.clock_widget = "datetime"
    body.unplugged = True
    with pytest.raises(CameraDisconnected, match="read the clock failed"):
        cam.sync_clock()


# ============================================================================================== the virtual camera
#: the file time given the virtual camera's source JPEGs (2020-01-01): a capture's is never that old
SOURCE_MTIME = 1_577_836_800


def _jpegs(folder: Path, n: int = 3) -> dict[str, bytes]:
    """Source JPEGs for the virtual camera, each with its own EXIF exposure stamp (2020-01-0N), dated 2020."""
    import cv2

    from tests.exif import exif_datetime_segment

    out = {}
    for i in range(n):
        img = (np.random.default_rng(i).random((48, 64, 3)) * 255).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", img)
        assert ok
        data = buf.tobytes()
        data = data[:2] + exif_datetime_segment(f"2020:01:0{i + 1} 12:00:00", f"{i}5") + data[2:]
        (folder / f"src{i}.jpg").write_bytes(data)
        os.utime(folder / f"src{i}.jpg", (SOURCE_MTIME, SOURCE_MTIME))
        out[f"src{i}.jpg"] = data
    return out


@pytest.mark.hwsim
@pytest.mark.skipif(INNER, reason="this is the outer launcher; it does not run inside its own child")
def test_libgphoto2_virtual_camera_contract(tmp_path: Path) -> None:
    """Run :class:`TestVcam` in a child pytest with ``VCAMERADIR`` set before gphoto2 is imported."""
    vdir = tmp_path / "vcam"
    vdir.mkdir()
    _jpegs(vdir)
    env = dict(os.environ, VCAMERADIR=str(vdir), HAIRBOOTH_VCAM_INNER="1", TZ="UTC")
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--noconftest", "-k", "TestVcam", str(Path(__file__))]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-3000:]
    n_tests = sum(1 for name in dir(TestVcam) if name.startswith("test_"))
    assert f"{n_tests} passed" in proc.stdout and "skipped" not in proc.stdout, proc.stdout[-3000:]


@pytest.mark.hwsim
class TestVcam:
    """Contract of GPhotoCamera against libgphoto2's virtual PTP camera (collected only in the child process)."""

    __test__ = INNER
    SERIAL = "0.1"

    @pytest.fixture
    def gp(self):
        import gphoto2

        assert "vusb" in os.environ.get("IOLIBS", ""), "gphoto2 was imported without VCAMERADIR"
        return gphoto2

    @pytest.fixture
    def cam(self, gp):
        cam = GPhotoCamera(self.SERIAL, port="usb:002,099", gp_module=gp)
        cam.open()
        yield cam
        cam.close()

    @staticmethod
    def sources() -> dict[str, bytes]:
        return {p.name: p.read_bytes() for p in Path(os.environ["VCAMERADIR"]).glob("*.jpg")}

    def test_discovery_and_open_by_serial(self, gp) -> None:
        found = discover_gphoto_cameras(gp)
        assert list(found) == [self.SERIAL] and found[self.SERIAL].startswith("usb:")
        cam = GPhotoCamera(self.SERIAL, port="usb:002,099", gp_module=gp)  # stale hint
        cam.open()
        assert cam.port == found[self.SERIAL] and cam.model
        cam.close()
        with pytest.raises(CameraNotFound, match=r"SN4DA1C3: no camera with this serial .*: 0\.1"):
            GPhotoCamera("SN4DA1C3", gp_module=gp).open()

    def test_status_matches_the_library(self, gp, cam) -> None:
        raw = gp.Camera()
        raw.init()
        try:
            battery = int(str(raw.get_single_config("batterylevel").get_value()).rstrip("%"))
            free = sum(s.freeimages for s in raw.get_storageinfo())
        finally:
            raw.exit()
        st = cam.status()
        assert st.connected and st.battery_pct == battery and st.free_shots == free and free > 0
        assert cam.health().ok

    def test_settings_round_trip_and_unsupported_fields(self, cam) -> None:
        for target, aperture, shutter in (("ram", "2.8", "1/100"), ("card", "8", "1/200")):
            s = cam.read_settings()
            want = CameraSettings(s.iso, aperture, shutter, target, "jpeg")
            cam.apply_settings(want)
            assert cam.read_settings() == want
        s = cam.read_settings()
        assert s.iso == 0 and s.image_format == "jpeg"  # no ISO widget; JPEG is its only capture format
        with pytest.raises(CameraUnsupported) as err:
            cam.apply_settings(CameraSettings(100, "11", "1/200", "card", "jpeg"))
        assert set(err.value.unsupported) == {"iso"} and "applied aperture=f/11" in str(err.value)
        assert cam.read_settings().aperture == "11"
        with pytest.raises(CameraUnsupported, match="'1/3' is not offered"):
            cam.apply_settings(CameraSettings(0, "11", "1/3", "card", "jpeg"))

    def test_software_trigger_wait_download_delete(self, cam) -> None:
        cam.arm()
        cam.software_trigger()
        ref = cam.wait_frame(5.0)
        assert ref.serial == self.SERIAL and ref.name.upper().endswith(".JPG") and abs(ref.capture_time - time.time()) < 10
        frame = cam.download(ref)
        digests = {hashlib.sha256(v).hexdigest() for v in self.sources().values()}
        assert frame.mime == "image/jpeg" and hashlib.sha256(frame.data).hexdigest() in digests
        listed = {(r.folder, r.name) for r in cam.list_frames()}
        assert (ref.folder, ref.name) in listed
        cam.delete(ref)
        assert (ref.folder, ref.name) not in {(r.folder, r.name) for r in cam.list_frames()}
        with pytest.raises(CameraError, match=r"download .* failed"):
            cam.download(ref)

    def test_capture_path_when_trigger_capture_is_hidden(self, gp, cam) -> None:
        """Our ``capture()`` fallback against the real driver: hide TRIGGER_CAPTURE from the abilities."""

        class NoTrigger:
            def __init__(self, inner) -> None:
                self._inner = inner

            def get_abilities(self):
                real = self._inner.get_abilities()
                return SimpleNamespace(model=real.model, operations=int(real.operations) & ~int(gp.GP_OPERATION_TRIGGER_CAPTURE))

            def __getattr__(self, name: str):
                return getattr(self._inner, name)

        cam._cam = NoTrigger(cam._cam)
        cam.arm()
        cam.software_trigger()
        ref = cam.wait_frame(2.0)
        assert cam.download(ref).data[:2] == b"\xff\xd8"
        with pytest.raises(CameraTimeout):
            cam.wait_frame(0.3)  # the driver's own FILE_ADDED for that file is not a second frame
        cam._cam = cam._cam._inner

    def test_list_frames_walks_the_card(self, cam) -> None:
        names = {r.name for r in cam.list_frames()}
        assert set(self.sources()) <= names

    def _emit_file_added(self, cam, gp) -> None:
        """PTP opcode 0x9999 makes the virtual camera report a new file: our stand-in for a trigger-line shot."""
        w = cam._camera().get_single_config("opcode")
        w.set_value("0x9999,0x0,0x1")
        cam._camera().set_single_config("opcode", w)

    def test_hardware_trigger_path_event_and_arm_drains_it(self, cam, gp) -> None:
        cam.arm()
        self._emit_file_added(cam, gp)
        ref = cam.wait_frame(5.0)
        assert cam.download(ref).data[:2] == b"\xff\xd8"
        self._emit_file_added(cam, gp)
        time.sleep(0.05)
        cam.arm()  # the stale event is drained ...
        with pytest.raises(CameraTimeout):
            cam.wait_frame(0.3)  # ... so no frame is reported for this shot

    def test_trigger_capture_reports_the_file_then_capture_complete(self, gp, cam) -> None:
        """The event order the driver really emits (FOLDER_ADDED only the first time a folder is made)."""
        kinds = {gp.GP_EVENT_FOLDER_ADDED: "folder", gp.GP_EVENT_FILE_ADDED: "file", gp.GP_EVENT_CAPTURE_COMPLETE: "done"}
        raw = cam._camera()
        cam.arm()
        raw.trigger_capture()
        seen: list[str] = []
        deadline = time.monotonic() + 3.0
        while "done" not in seen and time.monotonic() < deadline:
            kind, _ = raw.wait_for_event(200)
            if kind in kinds:  # property-changed events (its battery level) come and go
                seen.append(kinds[kind])
        assert seen in (["folder", "file", "done"], ["file", "done"]), seen

    def test_frames_carry_the_sources_exif_and_file_time_not_the_captures(self, cam) -> None:
        from rig.cameras.exif import exif_time

        cam.arm()
        cam.software_trigger()
        ref = cam.wait_frame(5.0)
        assert abs(ref.capture_time - time.time()) < 10  # our adapter stamps the event's arrival ...
        stamp = exif_time(cam.download(ref).data)
        sources = {exif_time(d) for d in self.sources().values()}
        assert stamp in sources and stamp is not None and stamp.wall.year == 2020  # ... the EXIF is a source's
        on_card = [r for r in cam.list_frames() if (r.folder, r.name) == (ref.folder, ref.name)]
        assert on_card and {r.capture_time for r in on_card} == {float(SOURCE_MTIME)}  # the source's mtime

    def test_the_clock_takes_a_new_time_and_keeps_the_hosts(self, gp, cam) -> None:
        raw = cam._camera()
        w = raw.get_single_config("datetime")
        w.set_value(int(time.time()) - 3600)
        raw.set_single_config("datetime", w)  # accepted ...
        assert abs(float(raw.get_single_config("datetime").get_value()) - time.time()) < 2  # ... and ignored
        r = cam.sync_clock()
        # the host's own clock, whole seconds: within a second of the time written, so indistinguishable from a
        # body that took it (clock_reading's documented limit)
        assert r is not None and r.widget == "datetime" and abs(r.offset_s) <= 1.0

    def test_keepalive_close_reopen(self, gp, cam) -> None:
        cam.keepalive()
        cam.close()
        assert not cam.status().connected
        with pytest.raises(CameraDisconnected):
            cam.keepalive()
        cam.open()
        cam.keepalive()
        assert cam.status().connected

    def test_rebind_after_forget(self, gp) -> None:
        """One shared scan, the port's serial learnt by the probe, a dropped session re-bound on the real driver."""
        from rig.cameras.gphoto import GPhotoPorts

        ports = GPhotoPorts(gp, max_age_s=60.0)
        cam = GPhotoCamera(self.SERIAL, gp_module=gp, ports=ports, open_timeout_s=10.0)
        cam.open()
        port = cam.port
        assert port in ports.present_ports() and ports.candidates("0.1", None, ports.detect())[0] == port
        assert cam.port_path is None and cam.bus == "usb0"  # a virtual port: no sysfs device, the label stays
        n = ports.detect_count
        cam.forget()  # as after an unplug: the session is dropped without a word to the body
        with pytest.raises(CameraDisconnected):
            cam.keepalive()
        cam.open()
        assert cam.port == port and ports.detect_count == n and cam.status().connected
        cam.arm()
        cam.software_trigger()
        assert cam.download(cam.wait_frame(5.0)).data[:2] == b"\xff\xd8"
        cam.close()


# ============================================================================================== factory
def test_factory_builds_gphoto_cameras_and_refuses_unknown_backends(canon) -> None:
    from rig.cameras.factory import build_camera
    from rig.errors import ConfigError

    body, gp = canon
    entry = SimpleNamespace(serial=body.serial, position=37, bus="usb2", trigger_channel=36)
    cam = build_camera(entry, "gphoto2", transport=gp)
    assert isinstance(cam, GPhotoCamera) and cam.bus == "usb2" and cam.label == f"camera 37 ({body.serial})"
    cam.open()
    assert cam.status().connected
    cam.close()
    with pytest.raises(ConfigError, match="unknown camera backend 'replay' \\(valid: gphoto2, aravis"):
        build_camera(entry, "replay")
