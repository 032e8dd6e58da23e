"""A stand-in for the ``gpiod`` (libgpiod v2) module: simulated GPIO chips with a hot-shoe feedback model.

:class:`FakeGpiod` is a module-like object with the surface :class:`rig.triggers.gpio.GpiodTrigger` uses —
``request_lines``, ``LineSettings``, ``line.Direction/Value/Edge/Clock/Bias/Drive``, ``EdgeEvent`` (with
``Type``), ``RequestReleasedError`` — so the real adapter code runs against it. The chips behave like the
kernel's where it matters to the adapter:

* a request of an offset another live request holds fails with ``OSError(EBUSY)``; an offset beyond the
  chip's lines with ``ValueError("line offset of out range")`` (libgpiod's wording); an unknown chip path
  with ``FileNotFoundError``; more than 64 lines in one request with ``OSError(E2BIG)``;
* ``set_values`` on a line the request does not hold fails with ``OSError(EINVAL)``, on an input line with
  ``OSError(EPERM)``; a released request raises ``RequestReleasedError``;
* values are logical (``active_low`` inverts the physical level), outputs start at ``output_value``.

Every output change is recorded (:attr:`FakeGpiod.changes`) with the ``time.monotonic_ns()`` of its
``set_values`` call — one time per call, as the kernel applies a request's values in one ioctl — and
every call is counted (:attr:`FakeGpiod.calls`), so tests can assert "one request, one set_values per edge".

Feedback model (a camera's X-contact / flash-sync closing when its shutter opens): :meth:`FakeGpiod.wire_feedback`
connects a release line to an input line; when the release line goes active, the input goes high after that
channel's shutter lag — ``channel_lag_ms[channel]``, else ``flash_delay_ms`` — plus Gaussian
``flash_jitter_ms`` (seeded), and low ``flash_ms`` after that. A camera simulator that decides itself when it
exposes (:class:`hwmocks.devices.replay.ReplayRig`) instead closes the contact with :meth:`FakeGpiod.close_contact`
(channels wired with :meth:`FakeGpiod.wire_contact`; :meth:`FakeGpiod.for_config` with ``feedback="camera"``).
Input changes are applied lazily (when a request looks), and edge events carry the scheduled time in the
request's event clock, so feedback times are exact and nothing needs a thread.

``on_release(channels, monotonic_ns)`` is called, synchronously inside ``set_values``, with the channels
whose release line went active (channels as wired with :meth:`FakeGpiod.wire_release`); keep it short.
"""

from __future__ import annotations

import errno
import heapq
import itertools
import threading
import time
import types
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from datetime import timedelta
from enum import Enum
from typing import Any, NamedTuple

import numpy as np

from hwmocks.errors import MockError
from rig.config import GpiodConfig

__all__ = ["EdgeEvent", "FakeChip", "FakeGpiod", "FakeLineRequest", "LineChange", "LineSettings", "RequestReleasedError"]

MAX_LINES_PER_REQUEST = 64  # GPIO_V2_LINES_MAX
_DEFAULT_EVENT_BUFFER = 64


class Direction(Enum):
    AS_IS = 1
    INPUT = 2
    OUTPUT = 3


class Value(Enum):
    INACTIVE = 0
    ACTIVE = 1

    def __bool__(self) -> bool:
        return self is Value.ACTIVE


class Bias(Enum):
    AS_IS = 1
    UNKNOWN = 2
    DISABLED = 3
    PULL_UP = 4
    PULL_DOWN = 5


class Drive(Enum):
    PUSH_PULL = 1
    OPEN_DRAIN = 2
    OPEN_SOURCE = 3


class Edge(Enum):
    NONE = 1
    RISING = 2
    FALLING = 3
    BOTH = 4


class Clock(Enum):
    MONOTONIC = 1
    REALTIME = 2
    HTE = 3


#: the ``gpiod.line`` submodule's enums
line = types.SimpleNamespace(Direction=Direction, Value=Value, Bias=Bias, Drive=Drive, Edge=Edge, Clock=Clock)


@dataclass
class LineSettings:
    """Same fields and defaults as ``gpiod.LineSettings``."""

    direction: Direction = Direction.AS_IS
    edge_detection: Edge = Edge.NONE
    bias: Bias = Bias.AS_IS
    drive: Drive = Drive.PUSH_PULL
    active_low: bool = False
    debounce_period: timedelta = field(default_factory=timedelta)
    event_clock: Clock = Clock.MONOTONIC
    output_value: Value = Value.INACTIVE


@dataclass(frozen=True)
class EdgeEvent:
    """Same fields as ``gpiod.EdgeEvent``; ``timestamp_ns`` is in the requesting line's event clock."""

    class Type(Enum):
        RISING_EDGE = 1
        FALLING_EDGE = 2

    event_type: EdgeEvent.Type
    timestamp_ns: int
    line_offset: int
    global_seqno: int
    line_seqno: int


class RequestReleasedError(Exception):
    """Like ``gpiod.RequestReleasedError``: the request was released and must not be used."""

    def __init__(self) -> None:
        super().__init__("GPIO lines have been released")


class LineChange(NamedTuple):
    """One recorded change of a line: host time (ns), chip path, offset, logical value, physical level."""

    timestamp_ns: int
    chip: str
    offset: int
    active: bool
    level: int


@dataclass
class _Line:
    offset: int
    level: int = 0  # physical level (what an external input drives, or what an output drives)
    owner: FakeLineRequest | None = None
    settings: LineSettings | None = None
    seqno: int = 0


# FakeGpiod's ``LineSettings`` attribute (part of the gpiod module surface) shadows the class inside its body,
# so its method signatures name the class through this alias.
_LineSettings = LineSettings


def _logical(level: int, settings: LineSettings | None) -> bool:
    return bool(level) != bool(settings is not None and settings.active_low)


class FakeChip:
    """One simulated GPIO chip: ``num_lines`` lines, their owners, levels and scheduled input changes."""

    def __init__(self, gpio: FakeGpiod, path: str, num_lines: int) -> None:
        if not 1 <= num_lines <= 65536:
            raise MockError(f"a GPIO chip has 1-65536 lines, got {num_lines}")
        self.gpio = gpio
        self.path = path
        self.num_lines = num_lines
        self.lines = [_Line(i) for i in range(num_lines)]
        self._scheduled: list[tuple[int, int, int, int]] = []  # heap of (due ns, tiebreak, offset, level)
        self._tiebreak = itertools.count()

    def offset_of(self, key: int | str) -> int:
        """Resolve a line id like libgpiod: an int offset, or a string holding one (no line names here)."""
        if isinstance(key, str):
            try:
                key = int(key)
            except ValueError:
                raise OSError(errno.ENOENT, "No such file or directory") from None
        if not isinstance(key, int) or isinstance(key, bool) or key < 0:
            raise TypeError(f"a line id must be an int offset, got {key!r}")
        if key >= self.num_lines:
            raise ValueError("line offset of out range")
        return key

    # -- input lines: scheduled, applied lazily ---------------------------------------------------------------

    def schedule(self, offset: int, level: int, due_ns: int) -> None:
        """Make input ``offset`` go to physical ``level`` at ``due_ns`` (monotonic)."""
        self.schedule_many([(offset, level, due_ns)])

    def schedule_many(self, changes: Iterable[tuple[int, int, int]]) -> None:
        with self.gpio.cond:
            for offset, level, due_ns in changes:
                heapq.heappush(self._scheduled, (due_ns, next(self._tiebreak), offset, int(bool(level))))
            self.gpio.cond.notify_all()

    def next_due(self) -> int | None:
        return self._scheduled[0][0] if self._scheduled else None

    def advance(self, now_ns: int) -> None:
        """Apply every scheduled input change due by ``now_ns`` (in due order), emitting edge events."""
        while self._scheduled and self._scheduled[0][0] <= now_ns:
            due, _, off, level = heapq.heappop(self._scheduled)
            ln = self.lines[off]
            if ln.level == level:
                continue
            ln.level = level
            req = ln.owner
            if req is None or ln.settings is None or ln.settings.direction is not Direction.INPUT:
                continue
            rising = _logical(level, ln.settings)
            edge = ln.settings.edge_detection
            if edge is Edge.BOTH or (edge is Edge.RISING and rising) or (edge is Edge.FALLING and not rising):
                ln.seqno += 1
                req._push(EdgeEvent(
                    EdgeEvent.Type.RISING_EDGE if rising else EdgeEvent.Type.FALLING_EDGE,
                    req._clock_ns(due, ln.settings.event_clock), off, self.gpio._next_seqno(), ln.seqno,
                ))


class FakeLineRequest:
    """Like ``gpiod.LineRequest``: the lines of one request, ``set_values``/``get_values`` and edge events."""

    def __init__(self, chip: FakeChip, offsets: list[int], consumer: str | None, event_buffer_size: int | None) -> None:
        self._chip = chip
        self._offsets = offsets
        self._released = False
        self.consumer = consumer
        self._events: deque[EdgeEvent] = deque(maxlen=event_buffer_size or _DEFAULT_EVENT_BUFFER)

    # -- gpiod.LineRequest surface ------------------------------------------------------------------------

    @property
    def chip_name(self) -> str:
        self._check()
        return self._chip.path

    @property
    def offsets(self) -> list[int]:
        self._check()
        return list(self._offsets)

    @property
    def lines(self) -> list[int | str]:
        return list(self.offsets)

    @property
    def num_lines(self) -> int:
        return len(self.offsets)

    def __bool__(self) -> bool:
        return not self._released

    def __enter__(self) -> FakeLineRequest:
        self._check()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def release(self) -> None:
        if self._released:
            return
        with self._chip.gpio.cond:
            for off in self._offsets:
                ln = self._chip.lines[off]
                ln.owner = None
                ln.settings = None
            self._released = True
            self._chip.gpio.calls.append(("release", self._chip.path, tuple(self._offsets)))

    def set_value(self, line_id: int | str, value: Value) -> None:
        self.set_values({line_id: value})

    def set_values(self, values: Mapping[int | str, Value]) -> None:
        """Set output lines (logical values) in one go; records each change and runs the feedback model."""
        self._check()
        gpio = self._chip.gpio
        with gpio.cond:
            resolved: list[tuple[_Line, LineSettings, Value]] = []
            for key, v in values.items():
                off = self._chip.offset_of(key)
                if off not in self._offsets:
                    raise OSError(errno.EINVAL, "Invalid argument")
                ln = self._chip.lines[off]
                assert ln.settings is not None
                if ln.settings.direction is not Direction.OUTPUT:
                    raise OSError(errno.EPERM, "Operation not permitted")
                if not isinstance(v, Value):
                    raise TypeError(f"value must be a line.Value, got {v!r}")
                resolved.append((ln, ln.settings, v))
            t = time.monotonic_ns()
            gpio.calls.append(("set_values", self._chip.path, tuple(ln.offset for ln, _, _ in resolved)))
            went_active: list[int] = []
            for ln, settings, v in resolved:
                active = v is Value.ACTIVE
                level = int(active != settings.active_low)
                if level == ln.level:
                    continue
                ln.level = level
                gpio.changes.append(LineChange(t, self._chip.path, ln.offset, active, level))
                if active:
                    went_active.append(ln.offset)
            released = gpio._on_outputs_active(self._chip.path, went_active, t)
        if released and gpio.on_release is not None:
            gpio.on_release(released, t)

    def get_value(self, line_id: int | str) -> Value:
        return self.get_values([line_id])[0]

    def get_values(self, lines: Iterable[int | str] | None = None) -> list[Value]:
        self._check()
        with self._chip.gpio.cond:
            self._chip.advance(time.monotonic_ns())
            out = []
            for key in lines if lines is not None else self._offsets:
                off = self._chip.offset_of(key)
                if off not in self._offsets:
                    raise OSError(errno.EINVAL, "Invalid argument")
                ln = self._chip.lines[off]
                out.append(Value.ACTIVE if _logical(ln.level, ln.settings) else Value.INACTIVE)
            return out

    def wait_edge_events(self, timeout: timedelta | float | None = None) -> bool:
        """True once an edge event is queued; False after ``timeout`` (seconds or timedelta; None: forever)."""
        self._check()
        secs = timeout.total_seconds() if isinstance(timeout, timedelta) else timeout
        gpio = self._chip.gpio
        end = None if secs is None else time.monotonic_ns() + round(max(secs, 0.0) * 1e9)
        with gpio.cond:
            while True:
                now = time.monotonic_ns()
                self._chip.advance(now)
                if self._events:
                    return True
                if end is not None and now >= end:
                    return False
                nxt = self._chip.next_due()
                wake = min(x for x in (end, nxt) if x is not None) if (end is not None or nxt is not None) else None
                gpio.cond.wait(None if wake is None else max(wake - now, 0) / 1e9)

    def read_edge_events(self, max_events: int | None = None) -> list[EdgeEvent]:
        """Queued edge events (oldest first, at most ``max_events``); blocks until one arrives, like read(2)."""
        self._check()
        self.wait_edge_events(None)
        with self._chip.gpio.cond:
            n = len(self._events) if max_events is None else min(max_events, len(self._events))
            return [self._events.popleft() for _ in range(n)]

    # -- internals ------------------------------------------------------------------------------------------

    def _check(self) -> None:
        if self._released:
            raise RequestReleasedError()

    def _push(self, ev: EdgeEvent) -> None:
        self._events.append(ev)  # a full kernel kfifo drops the oldest event: deque(maxlen) does the same

    @staticmethod
    def _clock_ns(monotonic_ns: int, clock: Clock) -> int:
        if clock is Clock.REALTIME:
            return monotonic_ns + (time.time_ns() - time.monotonic_ns())
        return monotonic_ns


class FakeGpiod:
    """A module-like stand-in for ``gpiod`` with simulated chips (see the module docstring).

    Args:
        chips: ``{path: number of lines}`` of the simulated chips.
        flash_delay_ms, flash_jitter_ms, flash_ms: feedback model — release-to-flash delay (the shutter lag),
            its Gaussian sigma and how long the flash input stays high (ms).
        channel_lag_ms: per-channel shutter lag (ms) replacing ``flash_delay_ms`` for those channels.
        seed: seeds the flash jitter.
        on_release: ``(channels, monotonic_ns)`` callback when wired release lines go active.
    """

    line = line
    LineSettings = LineSettings
    EdgeEvent = EdgeEvent
    RequestReleasedError = RequestReleasedError
    __version__ = "2.5.0-fake"
    api_version = "fake"

    def __init__(
        self,
        chips: Mapping[str, int] | None = None,
        *,
        flash_delay_ms: float = 2.0,
        flash_jitter_ms: float = 0.0,
        flash_ms: float = 1.0,
        seed: int = 0,
        on_release: Callable[[tuple[int, ...], int], None] | None = None,
        channel_lag_ms: Mapping[int, float] | None = None,
    ) -> None:
        lags = {int(c): float(v) for c, v in (channel_lag_ms or {}).items()}
        if flash_delay_ms < 0 or flash_jitter_ms < 0 or flash_ms <= 0 or any(v < 0 for v in lags.values()):
            raise MockError("flash_delay_ms, channel_lag_ms and flash_jitter_ms must be >= 0, flash_ms > 0")
        self.channel_lag_ms = lags
        self.cond = threading.Condition(threading.RLock())
        self.chips: dict[str, FakeChip] = {}
        for path, n in (chips or {"/dev/gpiochip0": 64}).items():
            self.add_chip(path, n)
        self.flash_delay_ms = float(flash_delay_ms)
        self.flash_jitter_ms = float(flash_jitter_ms)
        self.flash_ms = float(flash_ms)
        self.on_release = on_release
        self.changes: list[LineChange] = []
        self.calls: list[tuple[str, str, tuple[int, ...]]] = []
        self._release_channel: dict[tuple[str, int], int] = {}
        self._feedback_of: dict[tuple[str, int], tuple[str, int]] = {}
        self._contact_of: dict[int, tuple[str, int]] = {}  # channel -> feedback input a camera closes
        self._rng = np.random.default_rng(seed)
        self._seqno = itertools.count(1)

    @classmethod
    def for_config(
        cls,
        config: GpiodConfig,
        *,
        num_lines: int | None = None,
        feedback: bool | str = True,
        **kwargs: Any,
    ) -> FakeGpiod:
        """Chips sized for ``config`` (or ``num_lines`` each), release lines wired to their channels and each
        channel's feedback input wired as its contact (:meth:`close_contact`); with ``feedback`` true, the
        release line also drives the feedback input through the lag model; ``feedback="camera"``: only a
        camera simulator closes the contacts."""
        release, fb = config.release_refs(), config.feedback_refs()
        chips: dict[str, int] = {config.chip: num_lines or 64}
        for chip, off in (*config.focus_refs().values(), *release.values(), *fb.values()):  # lines may span chips
            chips[chip] = max(chips.get(chip, 0), num_lines or max(64, off + 1))
        fake = cls(chips, **kwargs)
        for ch, (chip, off) in release.items():
            fake.wire_release(ch, chip, off)
            if ch in fb:
                fake.wire_contact(ch, *fb[ch])
                if feedback is True:
                    fake.wire_feedback(chip, off, *fb[ch])
        return fake

    # -- set-up -----------------------------------------------------------------------------------------------

    def add_chip(self, path: str, num_lines: int) -> FakeChip:
        with self.cond:
            chip = FakeChip(self, path, num_lines)
            self.chips[path] = chip
            return chip

    def wire_release(self, channel: int, chip: str, offset: int) -> None:
        """Name ``chip``/``offset`` as the release line of ``channel`` (for ``on_release``)."""
        self._release_channel[(chip, offset)] = int(channel)

    def wire_feedback(self, chip: str, offset: int, feedback_chip: str, feedback_offset: int) -> None:
        """A camera on release line ``chip``/``offset`` whose flash sync drives ``feedback_chip``/``feedback_offset``."""
        self._feedback_of[(chip, offset)] = (feedback_chip, feedback_offset)

    def wire_contact(self, channel: int, feedback_chip: str, feedback_offset: int) -> None:
        """The X-contact of the camera on ``channel`` drives ``feedback_chip``/``feedback_offset``."""
        self._contact_of[int(channel)] = (feedback_chip, feedback_offset)

    def close_contact(self, channel: int, at_ns: int) -> None:
        """The camera on ``channel`` exposed at ``at_ns`` (monotonic): its contact closes then, for ``flash_ms``.

        A channel without a wired contact is ignored (that camera's feedback is not connected).
        """
        wired = self._contact_of.get(int(channel))
        if wired is None:
            return
        chip, off = wired
        self._chip(chip).schedule_many([(off, 1, int(at_ns)), (off, 0, int(at_ns) + round(self.flash_ms * 1e6))])

    def drive(self, chip: str, offset: int, level: int, *, at_ns: int | None = None) -> None:
        """Drive an input line's physical level from outside (now, or at ``at_ns`` on the monotonic clock)."""
        c = self._chip(chip)
        c.schedule(c.offset_of(offset), level, time.monotonic_ns() if at_ns is None else at_ns)

    # -- the gpiod module surface -------------------------------------------------------------------------

    def request_lines(
        self,
        path: str,
        config: Mapping[Any, _LineSettings | None],
        consumer: str | None = None,
        event_buffer_size: int | None = None,
        output_values: Mapping[int | str, Value] | None = None,
    ) -> FakeLineRequest:
        """Like ``gpiod.request_lines``: all lines of ``config`` (offsets or tuples of offsets -> settings)."""
        chip = self._chip(path)
        with self.cond:
            wanted: list[tuple[int, LineSettings]] = []
            seen: set[int] = set()
            for key, settings in config.items():
                for k in (key,) if isinstance(key, int | str) else key:
                    off = chip.offset_of(k)
                    if off in seen:
                        raise ValueError(f"line must be configured exactly once - offset {off} repeats")
                    seen.add(off)
                    wanted.append((off, settings or LineSettings()))
            if len(wanted) > MAX_LINES_PER_REQUEST:
                raise OSError(errno.E2BIG, "Argument list too long")
            for off, s in wanted:
                if chip.lines[off].owner is not None:
                    raise OSError(errno.EBUSY, "Device or resource busy")
                if s.event_clock is Clock.HTE and s.edge_detection is not Edge.NONE:
                    raise OSError(errno.EOPNOTSUPP, "Operation not supported")
            req = FakeLineRequest(chip, [o for o, _ in wanted], consumer, event_buffer_size)
            t = time.monotonic_ns()
            for off, s in wanted:
                ln = chip.lines[off]
                ln.owner = req
                ln.settings = s
                if s.direction is Direction.OUTPUT:
                    v = (output_values or {}).get(off, s.output_value)
                    level = int((v is Value.ACTIVE) != s.active_low)
                    if level != ln.level:
                        ln.level = level
                        self.changes.append(LineChange(t, path, off, v is Value.ACTIVE, level))
            self.calls.append(("request_lines", path, tuple(o for o, _ in wanted)))
            return req

    # -- bookkeeping ----------------------------------------------------------------------------------------

    def _chip(self, path: str) -> FakeChip:
        try:
            return self.chips[path]
        except KeyError:
            raise FileNotFoundError(errno.ENOENT, "No such file or directory", path) from None

    def _next_seqno(self) -> int:
        return next(self._seqno)

    def _on_outputs_active(self, chip: str, offsets: list[int], t_ns: int) -> tuple[int, ...]:
        """Feedback model and channel mapping for lines that just went active (called under the lock)."""
        channels = [self._release_channel[(chip, off)] for off in offsets if (chip, off) in self._release_channel]
        wired = [off for off in offsets if (chip, off) in self._feedback_of]
        flashes = [self._feedback_of[(chip, off)] for off in wired]
        if flashes:
            delay_ms = np.array([self.channel_lag_ms.get(self._release_channel.get((chip, off), -1), self.flash_delay_ms)
                                 for off in wired], dtype=float)
            if self.flash_jitter_ms:
                delay_ms += self._rng.normal(0.0, self.flash_jitter_ms, len(flashes))
            rises = t_ns + np.round(np.maximum(delay_ms, 0.0) * 1e6).astype(np.int64)
            hold = round(self.flash_ms * 1e6)
            per_chip: dict[str, list[tuple[int, int, int]]] = {}
            for (fchip, foff), rise in zip(flashes, rises.tolist(), strict=True):
                per_chip.setdefault(fchip, []).extend(((foff, 1, rise), (foff, 0, rise + hold)))
            for fchip, changes in per_chip.items():
                self._chip(fchip).schedule_many(changes)
        return tuple(sorted(channels))

    # -- inspection -----------------------------------------------------------------------------------------

    def count(self, kind: str) -> int:
        """How many ``request_lines`` / ``set_values`` / ``release`` calls were made."""
        return sum(1 for c in self.calls if c[0] == kind)

    def active_outputs(self, chip: str) -> list[int]:
        """Offsets of ``chip`` whose output is logically active now."""
        with self.cond:
            return [ln.offset for ln in self._chip(chip).lines
                    if ln.settings is not None and ln.settings.direction is Direction.OUTPUT and _logical(ln.level, ln.settings)]

    def consumer_of(self, chip: str, offset: int) -> str | None:
        """The consumer label holding a line (None when free)."""
        ln = self._chip(chip).lines[offset]
        return None if ln.owner is None else ln.owner.consumer
