"""Trigger outputs on GPIO lines through libgpiod v2 (PyPI ``gpiod`` 2.x), with optional flash-sync feedback.

Why GPIO: every camera's remote port (focus + release contacts, through an opto-coupler) hangs on one line of
a GPIO chip, and libgpiod sets many lines of one request in a single ioctl. So the adapter makes as few
line requests as the kernel allows and, per edge, one ``set_values`` call per request for all channels at
once: on a 66-camera rig the release edges of all cameras land within microseconds.

The lines may span several chips (``"3" = "gpiochip1:12"`` in the config: a rig with two GPIO expanders, or
an SoC whose free pins sit on several banks): a line request is per chip, so each chip's lines are their own
requests, and an edge is one ``set_values`` per request of every chip touched, back to back (a few µs apart).

The kernel caps one request at 64 lines (``GPIO_V2_LINES_MAX``); libgpiod refuses more with ``E2BIG``.
Up to 64 focus + release lines are therefore ONE request and one ``set_values`` per edge; beyond that the
lines are split into the fewest requests (release lines first, so they share as few requests as possible)
and an edge is one ``set_values`` per request, back to back.

Per-channel delays (``delays_ms``) group the channels with equal delay: every distinct time (an assertion
or a release of some group) is one ``set_values`` round, at its time, holding all lines that change then.
The adapter sleeps coarsely and spins the last ~1.5 ms before each round, so rounds start within tens of µs
of their schedule on an idle host.

Feedback: when ``feedback_lines`` are configured, the cameras' X-contact inputs are watched by a
:class:`rig.triggers.feedback.GpiodFeedback` (rising edges, ``CLOCK_MONOTONIC`` kernel timestamps). After a
fire the adapter reads the edge events that arrive within ``feedback_timeout_ms`` of the last assertion and
reports each channel's first rising edge, in the host ``time.monotonic_ns()`` clock, as
:attr:`FireReport.feedback_ns` — when each shutter really opened, not just when it was commanded.

The ``gpiod`` module is injected (``gpiod_module``) so :mod:`hwmocks.devices.fake_gpiod` can stand in for a
chip; the adapter uses only the module surface (``request_lines``, ``LineSettings``, ``line.*`` enums,
``EdgeEvent.Type``), never a concrete type.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from typing import Any

from rig.config import GpiodConfig, TriggerArgumentError, UnknownChannelError
from rig.errors import TriggerError
from rig.health import DeviceHealth
from rig.triggers.base import FireReport, fire_delays
from rig.triggers.feedback import MAX_LINES_PER_REQUEST, GpiodFeedback, gpio_cause, load_gpiod, release_requests

__all__ = ["MAX_LINES_PER_REQUEST", "GpiodTrigger", "sleep_until_ns"]

log = logging.getLogger(__name__)

#: spin (instead of sleeping) for the last this many ns before a scheduled edge: sleep() overshoots ~0.1-1 ms
_SPIN_NS = 1_500_000


def sleep_until_ns(deadline_ns: int) -> None:
    """Wait until ``time.monotonic_ns() >= deadline_ns``: sleep coarsely, then spin the last ~1.5 ms."""
    while True:
        rem = deadline_ns - time.monotonic_ns()
        if rem <= 0:
            return
        if rem > _SPIN_NS:
            time.sleep((rem - _SPIN_NS) / 1e9)


_cause = gpio_cause


def _chunks(offsets: Sequence[int], n: int) -> list[tuple[int, ...]]:
    return [tuple(offsets[i : i + n]) for i in range(0, len(offsets), n)]


class GpiodTrigger:
    """Focus and release lines on one GPIO chip or several (see the module docstring for timing and limits).

    Args:
        config: chip, ``channel -> line`` maps (an offset on ``chip`` or ``"CHIP:OFFSET"``), polarity, consumer
            label, feedback lines.
        feedback_timeout_ms: how long after the last release assertion to wait for flash-sync edges
            (``None``: ``config.feedback_timeout_ms``).
        gpiod_module: the ``gpiod`` module or a stand-in with its surface; ``None`` imports ``gpiod``.
        name: display name (default ``"gpiod <chip>"``).
    """

    def __init__(
        self,
        config: GpiodConfig,
        *,
        feedback_timeout_ms: float | None = None,
        gpiod_module: Any = None,
        name: str | None = None,
    ) -> None:
        if not config.release_lines:
            raise UnknownChannelError(f"gpiod {config.chip}: no release lines configured")
        if feedback_timeout_ms is None:
            feedback_timeout_ms = config.feedback_timeout_ms
        if not 0 < feedback_timeout_ms <= 10_000:
            raise TriggerArgumentError(f"feedback_timeout_ms must be in (0, 10000], got {feedback_timeout_ms}")
        self.config = config
        self.chips = config.output_chips
        self.name = name or f"gpiod {' + '.join(self.chips)}"
        self.channels: tuple[int, ...] = tuple(sorted(config.release_lines))
        self.feedback_timeout_ms = float(feedback_timeout_ms)
        self._release = config.release_refs()  # channel -> (chip, offset)
        self._focus = config.focus_refs()
        self._gpiod = gpiod_module
        self._requests: list[Any] = []
        self._request_of: dict[tuple[str, int], int] = {}  # output (chip, offset) -> index into _requests
        self._feedback: GpiodFeedback | None = None
        self._focused: set[int] = set()
        self._last_error: str | None = None
        self.fires = 0

    # -- lifecycle ------------------------------------------------------------------------------------------

    @property
    def opened(self) -> bool:
        return bool(self._requests)

    def _module(self) -> Any:
        if self._gpiod is None:
            try:
                self._gpiod = load_gpiod(None, self.name)
            except TriggerError as e:  # pragma: no cover - pinned dependency
                self._last_error = str(e)
                raise
        return self._gpiod

    @property
    def _missing_feedback(self) -> tuple[int, ...]:
        return () if self._feedback is None else self._feedback.missing

    def _fail(self, cause: str, exc: type[TriggerError] = TriggerError) -> TriggerError:
        self._last_error = cause
        return exc(f"{self.name}: {cause}")

    def open(self) -> None:
        """Request every focus and release line (outputs, inactive) and the feedback inputs; idempotent."""
        if self.opened:
            return
        g = self._module()
        cfg = self.config
        out = g.LineSettings(direction=g.line.Direction.OUTPUT, output_value=g.line.Value.INACTIVE, active_low=cfg.active_low)
        # per chip, release lines first: with more than 64 lines on a chip, the release edge touches the fewest requests
        per_chip: dict[str, list[int]] = {chip: [] for chip in self.chips}
        for refs in (self._release, self._focus):
            for c in sorted(refs):
                per_chip[refs[c][0]].append(refs[c][1])
        n_lines = sum(len(v) for v in per_chip.values())
        try:
            for chip, offsets in per_chip.items():
                for chunk in _chunks(offsets, MAX_LINES_PER_REQUEST):
                    try:
                        req = g.request_lines(chip, consumer=cfg.consumer, config={chunk: out})
                    except (OSError, ValueError) as e:
                        raise self._fail(f"cannot request output lines {list(chunk)} on {chip}: {_cause(e)}") from e
                    self._requests.append(req)
                    for off in chunk:
                        self._request_of[(chip, off)] = len(self._requests) - 1
            if cfg.feedback_lines:
                fb_chip = cfg.feedback_chip or cfg.chip
                self._feedback = GpiodFeedback(fb_chip, cfg.feedback_refs(), timeout_ms=self.feedback_timeout_ms,
                                               consumer=f"{cfg.consumer}-feedback", gpiod_module=g, name=self.name)
                try:
                    self._feedback.open()
                except TriggerError as e:
                    self._last_error = str(e).removeprefix(f"{self.name}: ")
                    raise
        except TriggerError:
            self._release_all()
            raise
        self._last_error = None
        log.info("%s: %d output lines in %d request(s), %d feedback lines in %d", self.name, n_lines,
                 len(self._requests), len(cfg.feedback_lines), 0 if self._feedback is None else self._feedback.requests)

    def _release_all(self) -> None:
        release_requests(self._requests, self.name)
        if self._feedback is not None:
            self._feedback.close()
        self._requests = []
        self._request_of = {}
        self._feedback = None

    def close(self) -> None:
        """Drive every output inactive and release the lines; idempotent."""
        if not self.opened:
            return
        g = self._gpiod
        try:
            offsets = list(self._request_of)
            self._set({o: g.line.Value.INACTIVE for o in offsets})
        except Exception as e:  # the lines are released next; log and go on
            log.warning("%s: could not drive lines inactive before release: %s", self.name, _cause(e))
        self._focused.clear()
        self._release_all()

    # -- edges ----------------------------------------------------------------------------------------------

    def _set(self, values: Mapping[tuple[str, int], Any]) -> list[int]:
        """Set output ``(chip, offset)`` -> Value with one ``set_values`` per request touched (every chip's, back to
        back); returns per-request host times.

        The time of a request is the midpoint of its ``set_values`` call (ns, ``time.monotonic_ns``).
        """
        per_req: dict[int, dict[int, Any]] = {}
        for ref, v in values.items():
            per_req.setdefault(self._request_of[ref], {})[ref[1]] = v
        stamps = [0] * len(self._requests)
        for i in sorted(per_req):
            t0 = time.monotonic_ns()
            self._requests[i].set_values(per_req[i])
            stamps[i] = (t0 + time.monotonic_ns()) // 2
        return stamps

    def _check_channels(self, channels: Sequence[int]) -> tuple[int, ...]:
        chans = tuple(dict.fromkeys(int(c) for c in channels))
        unknown = [c for c in chans if c not in self.config.release_lines]
        if unknown:
            raise UnknownChannelError(f"{self.name}: channel(s) {unknown} have no release line")
        return chans

    def focus(self, channels: Sequence[int], on: bool) -> None:
        """Assert (``on``) or release the focus lines of ``channels`` in one ``set_values`` per request.

        Channels without a focus line (focus not wired) are skipped.
        """
        chans = self._check_channels(channels)
        self.open()
        g = self._gpiod
        lines = {self._focus[c]: (g.line.Value.ACTIVE if on else g.line.Value.INACTIVE) for c in chans if c in self._focus}
        if not lines:
            return
        try:
            self._set(lines)
        except (OSError, ValueError, RuntimeError) as e:
            raise self._fail(f"setting focus lines failed: {_cause(e)}") from e
        if on:
            self._focused.update(c for c in chans if c in self.config.focus_lines)
        else:
            self._focused.difference_update(chans)

    def fire(self, channels: Sequence[int], *, pulse_ms: float, delays_ms: Mapping[int, float] | None = None) -> FireReport:
        """Pulse the release lines of ``channels`` for ``pulse_ms`` (each after its ``delays_ms``); blocks until done.

        Returns when every release line is inactive again and the feedback window (if any) has closed.
        """
        chans = self._check_channels(channels)
        delays = fire_delays(self.name, chans, pulse_ms, delays_ms)
        self.open()
        g = self._gpiod
        active, inactive = g.line.Value.ACTIVE, g.line.Value.INACTIVE
        pulse_ns = round(pulse_ms * 1e6)
        # schedule: offset from t0 (ns) -> {release offset: value}; equal times are one set_values round
        rounds: dict[int, dict[tuple[str, int], Any]] = {}
        members: dict[int, list[tuple[int, bool]]] = {}
        for c in chans:
            d = round(delays[c] * 1e6)
            ref = self._release[c]
            for t, v in ((d, active), (d + pulse_ns, inactive)):
                rounds.setdefault(t, {})[ref] = v
                members.setdefault(t, []).append((c, v is active))
        if self._feedback is not None:
            self._feedback.drain()
        asserted: dict[int, int] = {}
        released: dict[int, int] = {}
        t0 = time.monotonic_ns()
        try:
            for k, t in enumerate(sorted(rounds)):
                sleep_until_ns(t0 + t)
                stamps = self._set(rounds[t])
                if k == 0:
                    # anchor the schedule on the first edge as it happened: a late first call (preemption)
                    # then delays every later edge alike instead of shortening the delays and the pulse
                    t0 = max(t0, stamps[min(self._request_of[o] for o in rounds[t])] - t)
                for c, is_assert in members[t]:
                    stamp = stamps[self._request_of[self._release[c]]]
                    (asserted if is_assert else released)[c] = stamp
        except (OSError, ValueError, RuntimeError) as e:
            self._emergency_release()
            raise self._fail(f"release pulse failed: {_cause(e)}") from e
        except BaseException:
            self._emergency_release()  # never leave a shutter held (KeyboardInterrupt mid-pulse included)
            raise
        feedback = {} if self._feedback is None else self._feedback.collect(chans, max(asserted.values()))
        self.fires += 1
        self._last_error = None
        report = FireReport(channels=chans, asserted_ns=asserted, released_ns=released, feedback_ns=feedback,
                            feedback_missing=self._missing_feedback)
        log.debug("%s: fired %d channels, command spread %.3f ms, feedback spread %s ms", self.name, len(chans),
                  report.spread_ms, report.feedback_spread_ms)
        return report

    def _emergency_release(self) -> None:
        try:
            self._set({self._release[c]: self._gpiod.line.Value.INACTIVE for c in self.channels})
        except Exception as e:  # already failing; report the original error
            log.error("%s: could not drive release lines inactive after a failure: %s", self.name, _cause(e))

    # -- health ---------------------------------------------------------------------------------------------

    def health(self) -> DeviceHealth:
        """Opened or not, last error, line counts, and the channels whose last feedback edge never came."""
        details = {
            "opened": self.opened,
            "chip": self.config.chip,
            "chips": list(self.chips),
            "release_lines": len(self.config.release_lines),
            "focus_lines": len(self.config.focus_lines),
            "requests": len(self._requests),
            "feedback_lines": len(self.config.feedback_lines),
            "fires": self.fires,
            "focused": sorted(self._focused),
            "missing_feedback": list(self._missing_feedback),
            "last_error": self._last_error,
        }
        if self._last_error is not None:
            return DeviceHealth(self.name, False, "error", self._last_error, details)
        if not self.opened:
            return DeviceHealth(self.name, False, "closed", "not opened", details)
        return DeviceHealth(self.name, True, "ready", None, details)

    def __enter__(self) -> GpiodTrigger:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
