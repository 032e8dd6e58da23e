"""rig.cameras.ports: libgphoto2 port names to sysfs port paths, the bus derived from them, the persisted port map."""

from __future__ import annotations

import json
from pathlib import Path

from rig.cameras.ports import PortMap, bus_of_path, parse_usb_port, usb_port_path


def fake_sysfs(root: Path, devices: dict[str, tuple[int, int]]) -> Path:
    """``/sys/bus/usb/devices`` with ``{port path: (busnum, devnum)}``, plus a root hub and an interface."""
    for name, (bus, num) in {**devices, "usb1": (1, 1), "1-2.3:1.0": (1, 4)}.items():
        d = root / name
        d.mkdir(parents=True)
        if ":" not in name:
            (d / "busnum").write_text(f"{bus}\n")
            (d / "devnum").write_text(f"{num}\n")
    return root


def test_port_names_paths_and_buses(tmp_path: Path) -> None:
    sysfs = fake_sysfs(tmp_path, {"1-2.3": (1, 14), "1-2.4": (1, 15), "3-1": (3, 14)})
    assert parse_usb_port("usb:001,014") == (1, 14) and parse_usb_port("usb:") is None and parse_usb_port("disk:/x") is None
    assert usb_port_path("usb:001,014", sysfs=sysfs) == "1-2.3"
    assert usb_port_path("usb:003,014", sysfs=sysfs) == "3-1"  # same device number, another bus
    assert usb_port_path("usb:001,099", sysfs=sysfs) is None and usb_port_path("usb:001,014", sysfs=tmp_path / "no") is None
    assert [bus_of_path(p) for p in ("1-2.3", "3-1", "12-1.4.2", "usb1", None)] == ["usb1", "usb3", "usb12", None, None]


def test_port_map_persists_and_keeps_one_body_per_port(tmp_path: Path) -> None:
    path = tmp_path / "state" / "camera-ports.json"
    m = PortMap(path)
    m.record("SNA", "usb:001,004", "1-2.1", "usb1", at=10.0)
    m.record("SNB", "usb:001,005", "1-2.2", "usb1", at=11.0)
    again = PortMap(path)
    assert again.get("SNA").port_path == "1-2.1" and again.serial_at("usb:001,005") == "SNB"
    again.record("SNA", "usb:001,005", "1-2.2", "usb1")  # A is now where B was: B's record is stale
    third = PortMap(path)
    assert set(third.items()) == {"SNA"} and third.get("SNA").port == "usb:001,005"
    assert json.loads(path.read_text())["cameras"]["SNA"]["bus"] == "usb1"


def test_an_unreadable_port_map_is_only_a_lost_hint(tmp_path: Path) -> None:
    path = tmp_path / "camera-ports.json"
    path.write_text("{not json")
    m = PortMap(path)
    assert m.items() == {}
    m.record("SNA", "usb:002,007")
    assert PortMap(path).get("SNA").port == "usb:002,007"
    assert PortMap(None).get("SNA") is None  # in memory only
