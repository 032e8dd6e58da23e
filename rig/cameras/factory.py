"""Build the camera adapter a rig-config entry names: libgphoto2 DSLRs or Aravis machine-vision cameras.

Replay cameras (``hwmocks.devices.replay``) are wired by ``ui``: rig must not import the mocks.
"""

from __future__ import annotations

from types import ModuleType
from typing import Protocol

from rig.cameras.aravis import AravisCamera
from rig.cameras.base import Camera
from rig.cameras.gphoto import GPhotoCamera
from rig.errors import ConfigError

__all__ = ["BACKENDS", "CameraEntryLike", "build_camera"]

BACKENDS = ("gphoto2", "aravis")


class CameraEntryLike(Protocol):
    """What the factory reads of a rig-config camera entry (``rig.config.CameraEntry``)."""

    serial: str
    position: int
    bus: str
    trigger_channel: int | None


def build_camera(entry: CameraEntryLike, backend: str, *, transport: ModuleType | None = None) -> Camera:
    """The :class:`~rig.cameras.base.Camera` for ``entry`` on ``backend`` (``"gphoto2"`` or ``"aravis"``).

    ``transport`` is the library the adapter talks through (the ``gphoto2`` module, the ``Aravis`` GI
    namespace); None uses the installed one. An Aravis camera without a trigger channel is set up for
    software triggering, one with a channel for its hardware input ``Line0``.
    """
    if backend == "gphoto2":
        return GPhotoCamera(entry.serial, bus=entry.bus, gp_module=transport, position=entry.position)
    if backend == "aravis":
        trigger = "software" if entry.trigger_channel is None else "line"
        return AravisCamera(entry.serial, bus=entry.bus, trigger=trigger, position=entry.position, arv_module=transport)
    valid = ", ".join(BACKENDS)
    raise ConfigError("camera backend", [f"unknown camera backend {backend!r} (valid: {valid}; replay is wired by ui)"])
