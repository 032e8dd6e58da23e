"""GPhotoCamera's binding by serial with the fake ``gphoto2`` module: one enumeration for a rig, ports probed in
parallel, a per-camera deadline, the port path and bus read from sysfs, re-binding after an unplug.

(The same paths against libgphoto2's virtual camera: ``TestVcam.test_rebind_after_forget`` in test_gphoto.py.)
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import pytest

from rig.cameras import gphoto
from rig.cameras.gphoto import GPhotoCamera, GPhotoPorts
from rig.errors import CameraDisconnected, CameraNotFound, CameraTimeout
from tests.rig.test_gphoto import FakeBody, make_fake_gp
from tests.rig.test_ports import fake_sysfs


def counting(gp: SimpleNamespace) -> list[int]:
    """Count the fake module's autodetect calls."""
    calls = [0]
    inner = gp.Camera.autodetect

    def autodetect():
        calls[0] += 1
        return inner()

    gp.Camera.autodetect = staticmethod(autodetect)
    return calls


def test_a_rig_opening_together_costs_one_enumeration() -> None:
    bodies = {f"usb:001,{i + 2:03d}": FakeBody(f"SN{i}") for i in range(8)}
    gp = make_fake_gp(bodies)
    calls = counting(gp)
    ports = GPhotoPorts(gp, max_age_s=60.0)
    cams = [GPhotoCamera(f"SN{i}", gp_module=gp, ports=ports) for i in reversed(range(8))]  # no port hints
    with ThreadPoolExecutor(8) as pool:
        list(pool.map(lambda c: c.open(), cams))
    assert calls[0] == 1 and ports.detect_count == 1
    assert {c.serial: c.port for c in cams} == {b.serial: p for p, b in bodies.items()}
    # what the probes learnt: each port's serial, so a camera re-opening tries its own port first
    assert ports.candidates("SN3", None, ports.detect())[0] == "usb:001,005"
    for c in cams:
        c.close()


def test_probe_order_hint_then_own_then_unknown_then_others() -> None:
    ports = GPhotoPorts(make_fake_gp({}))
    ports.identified("usb:001,002", "SNB")
    ports.identified("usb:001,003", "000SNA")  # Canon's zero padding: the same body
    detected = [("m", p) for p in ("usb:001,002", "usb:001,003", "usb:001,004")]
    assert ports.candidates("SNA", "usb:001,009", detected) == ["usb:001,009", "usb:001,003", "usb:001,004", "usb:001,002"]


def test_each_camera_has_its_own_deadline(monkeypatch) -> None:
    bodies = {f"usb:001,{i + 2:03d}": FakeBody(f"SN{i}") for i in range(4)}
    gp = make_fake_gp(bodies)
    now = [100.0]
    real_init = gp.Camera.init

    def slow_init(self) -> None:  # every probe takes 3 s of the module's clock
        now[0] += 3.0
        real_init(self)

    gp.Camera.init = slow_init
    monkeypatch.setattr(gphoto, "time", SimpleNamespace(monotonic=lambda: now[0], time=lambda: now[0]))
    cam = GPhotoCamera("SN3", gp_module=gp, ports=GPhotoPorts(gp), open_timeout_s=5.0)
    with pytest.raises(CameraTimeout, match=r"not found within 5 s \(2 of 4 port\(s\) probed\)"):
        cam.open()  # SN3 is on the last port: two probes (6 s) use up its 5 s
    assert cam._cam is None
    cam.open_timeout_s = 60.0
    cam.open()  # tried again later: found (and the others' probes left hints)
    assert cam.port == "usb:001,005"


def test_port_path_and_bus_come_from_sysfs(tmp_path: Path) -> None:
    sysfs = fake_sysfs(tmp_path, {"3-1.4": (3, 7)})
    gp = make_fake_gp({"usb:003,007": FakeBody("SNA")})
    cam = GPhotoCamera("SNA", gp_module=gp, ports=GPhotoPorts(gp, sysfs=sysfs), bus="usb0")
    assert cam.bus == "usb0"  # the config's label until it is open
    cam.open()
    assert (cam.port_path, cam.bus) == ("3-1.4", "usb3")
    cam.close()


def test_unplugged_camera_is_forgotten_and_re_bound_on_its_new_port(tmp_path: Path) -> None:
    body = FakeBody("SNA")
    bodies = {"usb:001,004": body, "usb:001,005": FakeBody("SNB")}
    gp = make_fake_gp(bodies)
    ports = GPhotoPorts(gp, max_age_s=60.0)
    cam = GPhotoCamera("SNA", gp_module=gp, ports=ports)
    cam.open()
    del bodies["usb:001,004"]  # the cable comes out
    assert "usb:001,004" not in ports.present_ports()  # the hot-plug scan (no PTP session)
    with pytest.raises(CameraDisconnected):
        cam.keepalive()
    cam.forget()  # nothing is sent to a body that is gone
    assert cam.status().connected is False
    with pytest.raises(CameraNotFound):
        cam.open()
    bodies["usb:001,011"] = body  # back, on a new device number
    cam.open()  # the old port is still the hint: it is not in the cached scan, so a fresh one is made
    assert cam.port == "usb:001,011" and cam.status().connected


def test_two_cameras_never_probe_the_same_port_at_once() -> None:
    bodies = {f"usb:001,{i + 2:03d}": FakeBody(f"SN{i}") for i in range(6)}
    gp = make_fake_gp(bodies)
    active: dict[str, int] = {}
    worst = [0]
    lock = threading.Lock()
    real_init = gp.Camera.init

    def init(self) -> None:
        with lock:
            active[self.port] = active.get(self.port, 0) + 1
            worst[0] = max(worst[0], active[self.port])
        threading.Event().wait(0.01)  # hold the port a moment, as a real PTP open does
        real_init(self)
        with lock:
            active[self.port] -= 1

    gp.Camera.init = init
    ports = GPhotoPorts(gp, max_age_s=60.0)
    cams = [GPhotoCamera(f"SN{i}", gp_module=gp, ports=ports) for i in range(6)]
    with ThreadPoolExecutor(6) as pool:
        list(pool.map(lambda c: c.open(), cams))
    assert worst[0] == 1 and all(c.port for c in cams)
