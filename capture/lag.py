"""Each camera's shutter lag, measured from the trigger's X-contact feedback, and the delays that even it out.

A body's *shutter lag* is the time from its release line going active to its X-contact closing (the shutter
fully open): DSLRs differ by tens of milliseconds from body to body, and vary by a few from shot to shot.
:func:`measure_lags` fires every channel together several times with no per-channel delay and takes, per
channel, the median and the spread of ``feedback - asserted``; :func:`equalising_delays` gives each channel
the extra release delay that makes its *median* exposure coincide with the slowest body's
(``trigger.channel_delays_ms``, which every trigger backend applies at the fire).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from capture.errors import CaptureError
from rig.triggers.base import FireReport

__all__ = ["ChannelLag", "LagReport", "equalising_delays", "measure_lags"]


class NoFeedback(CaptureError):
    """The trigger reported no X-contact feedback for any channel: lags cannot be measured."""


@dataclass(frozen=True)
class ChannelLag:
    """One channel's measured lags (ms, one per firing that had its edge), their median and first-to-last spread."""

    channel: int
    lags_ms: tuple[float, ...]
    missing: int

    @property
    def median_ms(self) -> float | None:
        return statistics.median(self.lags_ms) if self.lags_ms else None

    @property
    def spread_ms(self) -> float | None:
        return max(self.lags_ms) - min(self.lags_ms) if self.lags_ms else None

    def to_json(self) -> dict[str, Any]:
        return {"channel": self.channel, "median_ms": self.median_ms, "spread_ms": self.spread_ms,
                "lags_ms": list(self.lags_ms), "missing": self.missing}


@dataclass(frozen=True)
class LagReport:
    """The lags of every channel over ``shots`` firings, and the exposure spread of each firing (ms)."""

    shots: int
    channels: dict[int, ChannelLag]
    firing_spreads_ms: tuple[float, ...] = field(default_factory=tuple)

    @property
    def delays_ms(self) -> dict[int, float]:
        return equalising_delays({c: lag.median_ms for c, lag in self.channels.items() if lag.median_ms is not None})

    def to_json(self) -> dict[str, Any]:
        return {"shots": self.shots, "channels": [lag.to_json() for lag in self.channels.values()],
                "firing_spreads_ms": list(self.firing_spreads_ms), "delays_ms": {str(c): d for c, d in self.delays_ms.items()}}


def measure_lags(fire: Callable[[Sequence[int], Mapping[int, float]], FireReport], channels: Sequence[int], *,
                 shots: int = 5, interval_s: float = 1.0, sleep: Callable[[float], None] = time.sleep) -> LagReport:
    """Fire ``channels`` together ``shots`` times (no per-channel delays, ``interval_s`` apart) and measure each
    channel's lag ``feedback - asserted`` (ms). ``fire(channels, delays_ms)`` fires once and returns the report.

    Raises :class:`NoFeedback` when no firing reported any feedback edge (the trigger has no feedback input).
    """
    if shots < 1:
        raise CaptureError(f"lag measurement needs at least 1 firing, got {shots}")
    chans = sorted(dict.fromkeys(int(c) for c in channels))
    lags: dict[int, list[float]] = {c: [] for c in chans}
    spreads: list[float] = []
    for k in range(shots):
        if k:
            sleep(interval_s)
        report = fire(chans, {})
        for c in chans:
            if c in report.feedback_ns and c in report.asserted_ns:
                lags[c].append((report.feedback_ns[c] - report.asserted_ns[c]) / 1e6)
        if report.feedback_spread_ms is not None:
            spreads.append(report.feedback_spread_ms)
    if not any(lags.values()):
        raise NoFeedback("the trigger reported no X-contact feedback for any channel: wire the cameras' flash-sync "
                         "contacts to feedback inputs (trigger.gpiod.feedback_lines) to measure shutter lags")
    return LagReport(shots, {c: ChannelLag(c, tuple(v), shots - len(v)) for c, v in lags.items()}, tuple(spreads))


def equalising_delays(median_lags_ms: Mapping[int, float], *, step_ms: float = 0.1) -> dict[int, float]:
    """``channel -> delay`` (ms, rounded to ``step_ms``) that brings every channel's median exposure to the slowest
    one's: ``max(lag) - lag``; the slowest body gets 0."""
    if not median_lags_ms:
        return {}
    slowest = max(median_lags_ms.values())
    return {int(c): round(round((slowest - lag) / step_ms) * step_ms, 6) for c, lag in sorted(median_lags_ms.items())}
