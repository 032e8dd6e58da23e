"""Device health: one record per device, and one error mapping every failing device to its cause."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from rig.errors import RigHealthError

__all__ = ["DeviceHealth", "raise_for_health"]


@dataclass(frozen=True)
class DeviceHealth:
    """State of one device.

    ``device`` is a display name a technician recognises (``"camera 37 (SN4DA1C3)"``, ``"trigger box A"``);
    ``state`` a short word (``"ready"``, ``"missing"``, ``"busy"``, ``"error"``); ``cause`` says why it is not
    ok (``"battery 5 %"``, ``"not found"``); ``details`` holds JSON-able extras (battery, free shots, settings).
    """

    device: str
    ok: bool
    state: str
    cause: str | None = None
    details: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"device": self.device, "ok": self.ok, "state": self.state, "cause": self.cause, "details": self.details}


def raise_for_health(records: Iterable[DeviceHealth]) -> None:
    """Raise one :class:`RigHealthError` naming every device that is not ok (and its cause)."""
    failures = {r.device: (r.cause or r.state) for r in records if not r.ok}
    if failures:
        raise RigHealthError(failures)
