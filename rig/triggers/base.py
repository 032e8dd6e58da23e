"""The trigger-output protocol every backend (gpiod, serial trigger box, USB relay board, mocks) implements.

A *channel* is one camera's trigger port (focus + release wires), numbered from 0 as in the rig config's
``trigger_channel``. Times are ``time.monotonic_ns()`` values of the process that fired, so a fire report
can be compared with the cameras' arrival times; durations are in milliseconds (``*_ms``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from rig.config import TriggerArgumentError
from rig.health import DeviceHealth

__all__ = ["FireReport", "TriggerOutput", "fire_delays", "switch_rounds"]


def switch_rounds(delays_ms: Mapping[int, float], pulse_ms: float) -> dict[int, list[tuple[int, bool]]]:
    """A relay board's switching schedule: ``{ns after the start: [(channel, close?), ...]}``, each channel
    closed after its delay (``delays_ms``, :func:`fire_delays`) and opened ``pulse_ms`` later, channels in order."""
    pulse_ns = round(pulse_ms * 1e6)
    rounds: dict[int, list[tuple[int, bool]]] = {}
    for c in sorted(delays_ms):
        d = round(delays_ms[c] * 1e6)
        rounds.setdefault(d, []).append((c, True))
        rounds.setdefault(d + pulse_ns, []).append((c, False))
    return rounds


def fire_delays(name: str, chans: Sequence[int], pulse_ms: float,
                delays_ms: Mapping[int, float] | None) -> dict[int, float]:
    """Each of ``chans`` (at least one) with its delay in ms (0 where ``delays_ms`` has none), after checking
    the arguments every ``fire`` takes: ``pulse_ms`` in (0, 10000] and every delay in [0, 10000]. ``name``
    (the backend) heads the :class:`~rig.config.TriggerArgumentError` message."""
    if not chans:
        raise TriggerArgumentError(f"{name}: fire needs at least one channel")
    if not 0 < pulse_ms <= 10_000:
        raise TriggerArgumentError(f"{name}: pulse_ms must be in (0, 10000], got {pulse_ms}")
    delays = {c: float((delays_ms or {}).get(c, 0.0)) for c in chans}
    if any(d < 0 or d > 10_000 for d in delays.values()):
        raise TriggerArgumentError(f"{name}: delays_ms must be in [0, 10000], got {delays}")
    return delays


@dataclass(frozen=True)
class FireReport:
    """What one :meth:`TriggerOutput.fire` call did.

    ``asserted_ns`` maps each fired channel to when its release line went active (host clock, ns), as the
    backend knows it (one ``set_values`` call gives every line the same time; a trigger box reports its own
    per-channel delays). ``feedback_ns`` maps channels to measured fire times from a feedback input
    (flash-sync / hot-shoe edge events) when the backend has one, else it is empty; ``feedback_missing`` lists
    the fired channels that have a feedback input but whose edge did not come within the backend's window.
    """

    channels: tuple[int, ...]
    asserted_ns: Mapping[int, int]
    released_ns: Mapping[int, int]
    feedback_ns: Mapping[int, int] = field(default_factory=dict)
    feedback_missing: tuple[int, ...] = ()

    @property
    def spread_ms(self) -> float:
        """First to last release assertion, ms."""
        t = list(self.asserted_ns.values())
        return (max(t) - min(t)) / 1e6 if t else 0.0

    @property
    def feedback_spread_ms(self) -> float | None:
        """First to last measured fire time, ms (``None`` without a feedback input)."""
        t = list(self.feedback_ns.values())
        return (max(t) - min(t)) / 1e6 if t else None


@runtime_checkable
class TriggerOutput(Protocol):
    """Focus and release outputs for a set of channels.

    Implementations are not thread-safe; the capture daemon calls one output from one thread.
    """

    name: str
    channels: tuple[int, ...]

    def open(self) -> None:
        """Acquire the device (request lines, open the port, claim the interface); idempotent."""

    def focus(self, channels: Sequence[int], on: bool) -> None:
        """Assert (``on``) or release the focus (half-press) line of every listed channel, in one call."""

    def fire(self, channels: Sequence[int], *, pulse_ms: float, delays_ms: Mapping[int, float] | None = None) -> FireReport:
        """Pulse the release line of every listed channel for ``pulse_ms`` (optional per-channel delays)."""

    def health(self) -> DeviceHealth:
        """State of the device (opened, acknowledging, last error)."""

    def close(self) -> None:
        """Release the device; idempotent."""
