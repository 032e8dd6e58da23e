"""What a shot is of: its *kind* (:data:`SHOT_KINDS`).

``hair`` — a person in the chair; the daemon queues the stored shoot for the hair pipeline. ``calibration`` — the
calibration target; stored the same way, never reconstructed. The kind is in a shot's journal from its first
write (so a resumed shot keeps it) and in its manifest's ``capture`` section (``capture.kind``), which
:mod:`recon.shoot` keeps verbatim and does not interpret. A shoot without it (older shoots, shoots not made by
the daemon) is a ``hair`` shoot: :func:`shot_kind`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from capture.errors import CaptureError

__all__ = ["SHOT_KINDS", "UnknownShotKind", "check_kind", "shot_kind"]

#: what a shot is of: ``hair`` (reconstructed by the pipeline) or ``calibration`` (the target; never reconstructed)
SHOT_KINDS = ("hair", "calibration")


class UnknownShotKind(CaptureError, ValueError):
    """A shot was asked for with a kind that is not one of :data:`SHOT_KINDS`."""


def check_kind(kind: object) -> str:
    """``kind`` if it is one of :data:`SHOT_KINDS`; :class:`UnknownShotKind` otherwise."""
    if not isinstance(kind, str) or kind not in SHOT_KINDS:
        raise UnknownShotKind(f"unknown shot kind {kind!r} (kinds: {', '.join(SHOT_KINDS)})")
    return kind


def shot_kind(manifest: Mapping[str, Any] | None = None, journal: Mapping[str, Any] | None = None) -> str:
    """The kind of a shot from its manifest's ``capture.kind``, else its journal's ``kind``, else ``hair``."""
    capture = (manifest or {}).get("capture") if isinstance(manifest, Mapping) else None
    for k in ((capture or {}).get("kind") if isinstance(capture, Mapping) else None,
              (journal or {}).get("kind") if isinstance(journal, Mapping) else None):
        if k in SHOT_KINDS:
            return str(k)
    return "hair"
