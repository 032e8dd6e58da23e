"""X-contact (flash-sync) feedback inputs on a GPIO chip, through libgpiod v2: when each camera's shutter opened.

A DSLR closes its hot-shoe / PC-sync X-contact the instant its shutter is fully open; wired (through an
opto-coupler) to a GPIO input, that edge is the camera's exposure time, time-stamped by the kernel. The
inputs are requested with rising-edge detection and the ``CLOCK_MONOTONIC`` event clock, the clock
``time.monotonic_ns()`` reads on Linux, so an edge's ``timestamp_ns`` is directly comparable with the trigger's
``asserted_ns`` (:class:`rig.triggers.base.FireReport`).

:class:`GpiodFeedback` serves every trigger backend: :class:`rig.triggers.gpio.GpiodTrigger` uses it for its
``trigger.gpiod.feedback_lines``; for the serial and USB backends :class:`WithFeedback` wraps the trigger
output with one (``[trigger.feedback]``). Before each fire the stale edges (a flash fired by hand, a bounce) are
drained; after it, each channel's first rising edge within ``timeout_ms`` of the last release assertion is
its feedback time; a channel whose edge did not come is reported missing, never an error (the camera may
still have delivered a frame; it just is not ``feedback``-synced).
"""

from __future__ import annotations

import dataclasses
import errno
import logging
import time
from collections.abc import Iterable, Mapping, Sequence
from datetime import timedelta
from typing import Any

from rig.errors import TriggerError
from rig.health import DeviceHealth
from rig.triggers.base import FireReport, TriggerOutput

__all__ = ["MAX_LINES_PER_REQUEST", "GpiodFeedback", "WithFeedback", "gpio_cause", "load_gpiod", "release_requests"]

log = logging.getLogger(__name__)

#: ``GPIO_V2_LINES_MAX`` of the Linux GPIO character device: lines per request.
MAX_LINES_PER_REQUEST = 64


def release_requests(requests: Iterable[Any], name: str) -> None:
    """Release every gpiod line request of ``requests``, best effort: a failure is logged under ``name`` (the
    fds go with the process anyway)."""
    for req in requests:
        try:
            req.release()
        except Exception as e:
            log.warning("%s: releasing a line request failed: %s", name, gpio_cause(e))


def gpio_cause(e: BaseException) -> str:
    """One-line cause of a libgpiod error, with the usual errno spelled out for a technician."""
    if isinstance(e, OSError) and e.errno == errno.EBUSY:
        return "line busy (requested by another process or request)"
    if isinstance(e, OSError) and e.errno == errno.ENOENT:
        return "no such GPIO chip"
    if isinstance(e, OSError) and e.errno == errno.E2BIG:
        return f"too many lines in one request (kernel limit {MAX_LINES_PER_REQUEST})"
    if isinstance(e, OSError) and e.errno == errno.EACCES:
        return "permission denied (is the user in the gpio group?)"
    if isinstance(e, OSError) and e.strerror:
        return e.strerror
    text = str(e).strip() or type(e).__name__
    return text.splitlines()[0]


def load_gpiod(module: Any, name: str) -> Any:
    """``module`` if given, else the real ``gpiod`` binding (TriggerError naming ``name`` if it is missing)."""
    if module is not None:
        return module
    try:
        import gpiod  # the real binding; only needed when no stand-in is injected
    except ImportError as e:  # pragma: no cover - pinned dependency
        raise TriggerError(f"{name}: python gpiod binding not importable: {e}") from None
    return gpiod


def _chunks(offsets: Sequence[int], n: int) -> list[tuple[int, ...]]:
    return [tuple(offsets[i : i + n]) for i in range(0, len(offsets), n)]


class GpiodFeedback:
    """Rising-edge inputs ``channel -> line`` (see the module docstring), on one chip or several.

    Args:
        chip: the GPIO chip of the inputs given as bare offsets.
        lines: ``channel -> input line offset`` on ``chip``, or ``(chip, offset)`` on any chip.
        timeout_ms: how long after the last release assertion to wait for the edges.
        consumer: the label ``gpioinfo`` shows for the lines.
        gpiod_module: the ``gpiod`` module or a stand-in with its surface; ``None`` imports ``gpiod``.
        name: for messages (default ``"feedback <chip>"``).
    """

    def __init__(self, chip: str, lines: Mapping[int, int] | Mapping[int, tuple[str, int]], *, timeout_ms: float,
                 consumer: str = "hairbooth-feedback",
                 gpiod_module: Any = None, name: str | None = None) -> None:
        if not 0 < timeout_ms <= 10_000:
            raise TriggerError(f"feedback timeout_ms must be in (0, 10000], got {timeout_ms}")
        self.chip = chip
        #: ``channel -> (chip, offset)``
        self.lines: dict[int, tuple[str, int]] = {
            int(c): (o[0], int(o[1])) if isinstance(o, tuple) else (chip, int(o)) for c, o in lines.items()}
        self.timeout_ms = float(timeout_ms)
        self.consumer = consumer
        self.name = name or f"feedback {chip}"
        self._gpiod = gpiod_module
        self._requests: list[Any] = []
        self._channel_of = {ref: c for c, ref in self.lines.items()}
        self._chip_of: list[str] = []  # the chip of each request
        #: the fired channels whose edge did not come at the last collect
        self.missing: tuple[int, ...] = ()

    @property
    def opened(self) -> bool:
        return bool(self._requests)

    def open(self) -> None:
        """Request the inputs (rising edges, monotonic event clock); idempotent. TriggerError naming the lines."""
        if self.opened or not self.lines:
            return
        g = self._gpiod = load_gpiod(self._gpiod, self.name)
        settings = g.LineSettings(direction=g.line.Direction.INPUT, edge_detection=g.line.Edge.RISING,
                                  event_clock=g.line.Clock.MONOTONIC)
        per_chip: dict[str, list[int]] = {}
        for chip, off in sorted(self.lines.values()):
            per_chip.setdefault(chip, []).append(off)
        for chip, offsets in sorted(per_chip.items(), key=lambda kv: (kv[0] != self.chip, kv[0])):
            for chunk in _chunks(offsets, MAX_LINES_PER_REQUEST):
                try:
                    self._requests.append(g.request_lines(chip, consumer=self.consumer, config={chunk: settings}))
                except (OSError, ValueError) as e:
                    self.close()
                    raise TriggerError(f"{self.name}: cannot request feedback lines {list(chunk)} on {chip}: "
                                       f"{gpio_cause(e)}") from e
                self._chip_of.append(chip)

    def close(self) -> None:
        release_requests(self._requests, self.name)
        self._requests = []
        self._chip_of = []

    @property
    def requests(self) -> int:
        return len(self._requests)

    def drain(self) -> None:
        """Drop stale edge events so the next collect reads only the next fire's."""
        for req in self._requests:
            while req.wait_edge_events(timedelta(0)):
                req.read_edge_events()

    @staticmethod
    def to_host_ns(ts_ns: int) -> int:
        """Event timestamp -> host ``time.monotonic_ns()``: the identity for the ``CLOCK_MONOTONIC`` event clock
        (kept as the one place to change should a chip need ``REALTIME`` or HTE timestamps)."""
        return int(ts_ns)

    def collect(self, channels: Sequence[int], last_assert_ns: int) -> dict[int, int]:
        """``channel -> first rising edge`` (host monotonic ns) of the fired ``channels`` that have an input,
        waiting until all came or ``timeout_ms`` after ``last_assert_ns``; the others go to :attr:`missing`."""
        if not self._requests:
            self.missing = ()
            return {}
        g = self._gpiod
        want = {c for c in channels if c in self.lines}
        got: dict[int, int] = {}
        deadline = last_assert_ns + round(self.timeout_ms * 1e6)
        rising = g.EdgeEvent.Type.RISING_EDGE
        # one request: block on it; several (over 64 feedback lines): poll them in 0.5 ms slices
        slice_us = None if len(self._requests) == 1 else 500.0
        while want - got.keys():
            rem_us = (deadline - time.monotonic_ns()) / 1000
            if rem_us <= 0:
                break
            wait = timedelta(microseconds=rem_us if slice_us is None else min(rem_us, slice_us))
            ready = [r for r in self._requests if r.wait_edge_events(wait if r is self._requests[0] else timedelta(0))]
            for req in ready:
                chip = self._chip_of[self._requests.index(req)]
                for ev in req.read_edge_events():
                    c = self._channel_of.get((chip, ev.line_offset))
                    if c in want and c not in got and ev.event_type == rising:
                        got[c] = self.to_host_ns(ev.timestamp_ns)
        self.missing = tuple(sorted(want - got.keys()))
        if self.missing:
            log.warning("%s: no X-contact feedback from channel(s) %s within %.0f ms", self.name, list(self.missing),
                        self.timeout_ms)
        return got


class WithFeedback:
    """A trigger output (serial box, USB board) whose fire reports are completed by GPIO X-contact feedback.

    Implements :class:`~rig.triggers.base.TriggerOutput`: :meth:`fire` drains the inputs, fires ``inner``, then
    collects the edges of the fired channels after the last release assertion the inner backend reports.
    """

    def __init__(self, inner: TriggerOutput, feedback: GpiodFeedback) -> None:
        self.inner = inner
        self.feedback = feedback
        self.name = f"{inner.name} + {feedback.name}"
        self.channels = inner.channels

    def open(self) -> None:
        self.inner.open()
        try:
            self.feedback.open()
        except TriggerError:
            self.inner.close()
            raise

    def focus(self, channels: Sequence[int], on: bool) -> None:
        self.inner.focus(channels, on)

    def fire(self, channels: Sequence[int], *, pulse_ms: float, delays_ms: Mapping[int, float] | None = None) -> FireReport:
        self.feedback.open()
        self.feedback.drain()
        report = self.inner.fire(channels, pulse_ms=pulse_ms, delays_ms=delays_ms)
        last = max(report.asserted_ns.values(), default=time.monotonic_ns())
        got = self.feedback.collect(report.channels, last)
        return dataclasses.replace(report, feedback_ns=got, feedback_missing=self.feedback.missing)

    def health(self) -> DeviceHealth:
        h = self.inner.health()
        details = {**h.details, "feedback_lines": len(self.feedback.lines), "feedback_opened": self.feedback.opened,
                   "missing_feedback": list(self.feedback.missing)}
        return DeviceHealth(self.name, h.ok, h.state, h.cause, details)

    def close(self) -> None:
        try:
            self.inner.close()
        finally:
            self.feedback.close()

    def __getattr__(self, name: str) -> Any:  # the inner adapter's extras (wire_log, boxes, ...)
        return getattr(self.inner, name)
