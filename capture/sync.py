"""When each camera of a shot exposed, as far as the hardware can tell: the three sync levels.

The host's arrival time of a camera's new-file event is **never** a sync measure: 66 cameras on shared USB
buses report their files over seconds, one after another, however well they fired. What each level knows:

``feedback``
    The trigger read the camera's X-contact (flash-sync) feedback line: ``exposure_time`` is that edge's
    kernel timestamp (``CLOCK_MONOTONIC``, converted to epoch seconds with the pair of clocks read at the
    fire). It is the moment the shutter was fully open, to the line's timestamp resolution (µs) plus contact
    bounce. **Only these cameras take part in the spread check**: their exposures must fit in
    ``timeouts.max_capture_spread_ms``; the largest set that fits is kept, every other one is rejected
    naming its offset (:func:`capture.verify.capture_spread`).
``exif``
    No feedback, but the frame's EXIF ``DateTimeOriginal`` + ``SubSecTimeOriginal`` and the camera's clock
    offset read back at arm (:meth:`rig.cameras.base.Camera.sync_clock`): ``exposure_time`` is the EXIF time
    minus that offset. A PTP date is whole seconds, so this is good to about ±0.5 s plus the EXIF step (10 ms
    on DSLRs): it proves the frame is this shot's — within the shot window (trigger to ``timeouts.frame_s``
    after it) ± ``timeouts.clock_tolerance_s`` — and says nothing about the 20 ms sync.
``unverified``
    Neither (no feedback line, no readable EXIF time, or a camera whose clock cannot be read): a new file
    appeared after the camera was armed and before the frame deadline. ``exposure_time`` is None.

A camera with feedback is ``feedback`` whatever its EXIF says. A camera whose clock ignores being set (its
read-back disagrees with the time written, :func:`rig.cameras.base.clock_reading`) is corrected by the offset
its read-back shows (± 0.5 s), and the shot records a warning naming it. One that ignores it but is within a
second of the host's time cannot be told from one that took it: the coarse window check's tolerance covers
that second.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from capture.verify import capture_spread
from recon.shoot import SYNC_LEVELS

__all__ = ["SYNC_LEVELS", "CameraSync", "clock_warning", "exif_sync", "feedback_epoch", "feedback_rejections"]

@dataclass(frozen=True)
class CameraSync:
    """One camera's sync level (:data:`SYNC_LEVELS`), its exposure time (epoch s, host clock; None for
    ``unverified``) and how it was found, in words for the manifest."""

    level: str
    exposure_time: float | None
    how: str

    def to_json(self) -> dict[str, Any]:
        return {"sync": self.level, "exposure_time": self.exposure_time, "how": self.how}


def _utc(t: float) -> str:
    return _dt.datetime.fromtimestamp(t, _dt.UTC).isoformat(timespec="milliseconds")


def feedback_epoch(feedback_ns: int, *, monotonic_ns: int, epoch: float) -> float:
    """A feedback edge's monotonic time (ns) as epoch seconds, given one reading of both clocks at the fire."""
    return float(epoch) + (int(feedback_ns) - int(monotonic_ns)) / 1e9


def feedback_rejections(exposures: Mapping[str, float], limit_ms: float) -> tuple[dict[str, str], float | None]:
    """``(serial -> why, spread ms of the kept ones)`` for the feedback-measured exposures (epoch s per camera)."""
    return capture_spread(exposures, limit_ms, what="its X-contact closed")


def exif_sync(exif: Mapping[str, Any] | None, clock: Mapping[str, Any] | None, *, trigger_epoch: float, frame_s: float,
              tolerance_s: float) -> tuple[CameraSync, str | None]:
    """The ``exif`` (or ``unverified``) sync of one camera without feedback, and why its frame must be rejected.

    ``exif``: the journal's EXIF record of the frame (``epoch``: the EXIF time as epoch seconds in the camera's
    clock, ``resolution_s``, ``text``), None when it had none; ``clock``: the camera's
    :class:`~rig.cameras.base.ClockReading` as JSON, None when its clock could not be read. The frame is
    rejected when its corrected exposure time falls outside ``[trigger_epoch, trigger_epoch + frame_s]``
    widened by ``tolerance_s`` and the clock's uncertainty.
    """
    if exif is None:
        return CameraSync("unverified", None, "no EXIF exposure time in the frame"), None
    if clock is None:
        return CameraSync("unverified", None, f"EXIF {exif['text']}, but the camera's clock could not be read at arm"), None
    offset, unc = float(clock["offset_s"]), float(clock["uncertainty_s"]) + float(exif["resolution_s"])
    t = float(exif["epoch"]) - offset
    how = f"EXIF {exif['text']} (camera clock), offset {offset:+.2f} ± {unc:.2f} s read back at arm"
    slack = float(tolerance_s) + unc
    lo, hi = float(trigger_epoch) - slack, float(trigger_epoch) + float(frame_s) + slack
    why = None
    if t < lo:
        why = (f"EXIF exposure time {_utc(t)} is {float(trigger_epoch) - t:.1f} s before the trigger "
               f"(camera clock offset {offset:+.2f} s at arm; tolerance {tolerance_s:g} s): not this shot's frame")
    elif t > hi:
        why = (f"EXIF exposure time {_utc(t)} is {t - float(trigger_epoch):.1f} s after the trigger, past the "
               f"{frame_s:g} s frame window (camera clock offset {offset:+.2f} s at arm; tolerance {tolerance_s:g} s)")
    return CameraSync("exif", t, how), why


def clock_warning(clock: Mapping[str, Any] | None) -> str | None:
    """A warning for a camera whose clock did not take the host's time (None if it did, or was not read)."""
    if clock is None or clock.get("was_set"):
        return None
    off = float(clock["offset_s"])
    return (f"its clock did not take the host's time (it reads {off:+.1f} s off, ± {float(clock['uncertainty_s']):.1f} s): "
            f"its EXIF times are corrected by that offset")
