"""Faults to inject into a simulated rig while it runs: ``Fault(kind, target)`` and ``parse_fault("drop:37")``.

The text form is ``KIND:TARGET[:PARAM]`` (what ``--fault`` options and the technician console take). TARGET
is a rig position (``37``), a camera serial (``SN4DA1C3``) or, for trigger faults, a trigger box/board name.

Camera faults (applied by :meth:`hwmocks.devices.replay.ReplayRig.inject`, also while a shot is running):

=================  =========================================================================================
``missing``        the camera is absent: ``open()`` raises CameraNotFound; it takes no pictures
``drop``           it disconnects mid-shoot: after the trigger (the frame is on its card), before download
``late:T:S``       its frame arrives ``S`` seconds (default 30) after it should, past any sane deadline
``no-frame``       it never delivers (the trigger is ignored, nothing reaches the card)
``corrupt[:M]``    downloads return damaged JPEG bytes: ``M`` = ``truncate`` (default; cut in half, no EOI)
                   or ``garble`` (same length, 1 KiB of the entropy-coded data scrambled)
``swapped-serial`` the camera at that port reports another serial (``PARAM``, default the next camera's)
``card-full``      0 free shots: it refuses to capture
``battery-low``    battery at 5 %
``clock-skew:T:S`` its clock runs ``S`` seconds (may be negative) off the host's and ignores being set: the
                   offset read back at arm shows it and corrects its EXIF times; injected after the arm, its
                   EXIF times are ``S`` off what the shot expects
``unplug[:S]``     it vanishes from USB during the shot (its frame is on the card, the host never got the
                   event) and re-enumerates on another port ``S`` seconds later (default 3), card intact
``defocus[:D]``    its lens is focused off the subject: every frame blurred by a disc ``D`` working-size px
                   across (default 8), its sensor grain intact (:mod:`hwmocks.devices.optics`)
``overexpose[:E]`` its frames get ``E`` stops too much light (default 2), clipped at white
``bumped:T:DEG``   it was knocked: it turned ``DEG`` degrees about its own centre since the calibration, and
                   its frames are rendered from the rotated pose (the recorded frame warped by ``K R K⁻¹``)
=================  =========================================================================================

The image faults (``defocus``, ``overexpose``, ``bumped``) change the frames a body writes from then on;
they are what the shot checks (:mod:`capture.checks`) must catch.

Trigger faults (``box-no-ack``, ``usb-reset``) are represented and parsed here; the trigger simulators expose
``set_fault("no-ack")`` and ``reset()``, and :func:`apply_trigger_fault` calls them.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from hwmocks.errors import MockError

__all__ = [
    "CAMERA_FAULTS",
    "FAULT_KINDS",
    "IMAGE_FAULTS",
    "LATE_DEFAULT_S",
    "TRIGGER_FAULTS",
    "UNPLUG_DEFAULT_S",
    "Fault",
    "FaultError",
    "apply_trigger_fault",
    "parse_fault",
    "parse_faults",
]

log = logging.getLogger(__name__)

CAMERA_FAULTS = ("missing", "drop", "late", "no-frame", "corrupt", "swapped-serial", "card-full", "battery-low",
                 "clock-skew", "unplug", "defocus", "overexpose", "bumped")
#: camera faults that change the picture, not the transport (:mod:`hwmocks.devices.optics`)
IMAGE_FAULTS = ("defocus", "overexpose", "bumped")
TRIGGER_FAULTS = ("box-no-ack", "usb-reset")
FAULT_KINDS = CAMERA_FAULTS + TRIGGER_FAULTS
LATE_DEFAULT_S = 30.0
UNPLUG_DEFAULT_S = 3.0
DEFOCUS_DEFAULT_PX = 8.0
OVEREXPOSE_DEFAULT_STOPS = 2.0
CORRUPT_MODES = ("truncate", "garble")


class FaultError(MockError, ValueError):
    """A fault is malformed, of an unknown kind, or aimed at a target that does not exist."""


@dataclass(frozen=True)
class Fault:
    """One fault: ``kind`` (one of :data:`FAULT_KINDS`), ``target`` (position, serial or trigger name), ``param``."""

    kind: str
    target: str
    param: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise FaultError(f"unknown fault kind {self.kind!r} (valid: {', '.join(FAULT_KINDS)})")
        if not str(self.target).strip():
            raise FaultError(f"fault {self.kind} needs a target (rig position, camera serial or trigger name)")
        object.__setattr__(self, "target", str(self.target).strip())
        if self.kind in ("late", "unplug") and self.param is not None:
            try:
                ok = float(self.param) > 0
            except ValueError:
                ok = False
            if not ok:
                raise FaultError(f"{self.kind} fault needs a delay in seconds > 0, got {self.param!r}")
        elif self.kind == "clock-skew":
            try:
                ok = self.param is not None and math.isfinite(float(self.param)) and abs(float(self.param)) <= 1e6
            except ValueError:
                ok = False
            if not ok:
                raise FaultError(f"clock-skew fault needs an offset in seconds (clock-skew:CAMERA:SECONDS), got {self.param!r}")
        elif self.kind in ("defocus", "overexpose", "bumped"):
            self._check_image_param()
        elif self.kind == "corrupt" and self.param is not None and self.param not in CORRUPT_MODES:
            raise FaultError(f"corrupt fault mode must be one of {', '.join(CORRUPT_MODES)}, got {self.param!r}")
        elif self.kind not in ("late", "corrupt", "swapped-serial", "clock-skew", "unplug") and self.param is not None:
            raise FaultError(f"fault {self.kind} takes no parameter, got {self.param!r}")

    def _check_image_param(self) -> None:
        try:
            v = None if self.param is None else float(self.param)
        except ValueError:
            v = math.nan
        if self.kind == "bumped":
            if v is None or not (math.isfinite(v) and 0 < abs(v) <= 45):
                raise FaultError(f"bumped fault needs the degrees the camera turned, 0 < |DEGREES| <= 45 "
                                 f"(bumped:CAMERA:DEGREES), got {self.param!r}")
        elif self.kind == "defocus" and v is not None and not (math.isfinite(v) and 0 < v <= 200):
            raise FaultError(f"defocus fault needs a blur diameter in px, 0 < PX <= 200, got {self.param!r}")
        elif self.kind == "overexpose" and v is not None and not (math.isfinite(v) and 0 < v <= 10):
            raise FaultError(f"overexpose fault needs a number of stops, 0 < STOPS <= 10, got {self.param!r}")

    @property
    def is_trigger_fault(self) -> bool:
        return self.kind in TRIGGER_FAULTS

    @property
    def late_s(self) -> float:
        """Delay of a ``late`` fault, seconds."""
        return float(self.param) if self.param is not None else LATE_DEFAULT_S

    @property
    def unplug_s(self) -> float:
        """How long an ``unplug`` fault's camera stays off the bus, seconds."""
        return float(self.param) if self.param is not None else UNPLUG_DEFAULT_S

    @property
    def defocus_px(self) -> float:
        """Blur disc diameter of a ``defocus`` fault, working-size px."""
        return float(self.param) if self.param is not None else DEFOCUS_DEFAULT_PX

    @property
    def overexpose_stops(self) -> float:
        """Extra exposure of an ``overexpose`` fault, stops."""
        return float(self.param) if self.param is not None else OVEREXPOSE_DEFAULT_STOPS

    @property
    def bumped_deg(self) -> float:
        """How far a ``bumped`` camera turned, degrees."""
        return float(self.param or 0.0)

    @property
    def corrupt_mode(self) -> str:
        return self.param or "truncate"

    def __str__(self) -> str:
        return f"{self.kind}:{self.target}" + (f":{self.param}" if self.param is not None else "")


def parse_fault(text: str) -> Fault:
    """``"drop:37"`` → ``Fault("drop", "37")``; ``"late:37:12"`` → ``Fault("late", "37", "12")``."""
    parts = str(text).strip().split(":", 2)
    if len(parts) < 2:
        raise FaultError(f"fault {text!r} must be KIND:TARGET[:PARAM] (kinds: {', '.join(FAULT_KINDS)})")
    kind, target = parts[0].strip().lower(), parts[1]
    return Fault(kind, target, parts[2].strip() if len(parts) == 3 else None)


def parse_faults(items: Iterable[str | Fault]) -> tuple[Fault, ...]:
    """Faults from strings or :class:`Fault` objects (config lists, repeated ``--fault`` options)."""
    return tuple(f if isinstance(f, Fault) else parse_fault(f) for f in items)


def apply_trigger_fault(fault: Fault | str, triggers: Mapping[str, Any]) -> None:
    """Apply a trigger fault to the named trigger simulator: ``box-no-ack`` → ``set_fault("no-ack")``,
    ``usb-reset`` → ``reset()``."""
    f = parse_fault(fault) if isinstance(fault, str) else fault
    if not f.is_trigger_fault:
        raise FaultError(f"{f} is a camera fault: inject it into the replay rig (ReplayRig.inject)")
    trig = triggers.get(f.target)
    if trig is None:
        raise FaultError(f"{f}: no trigger device named {f.target!r} (valid: {', '.join(sorted(triggers)) or 'none'})")
    log.warning("injecting %s", f)
    if f.kind == "box-no-ack":
        trig.set_fault("no-ack")
    else:
        trig.reset()
