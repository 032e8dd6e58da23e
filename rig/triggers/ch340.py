"""Trigger outputs on stock CH340 serial relay modules ("LCUS-1/2/4/8" USB relay boards), over pyserial.

The protocol, as the modules' sellers publish it: the board's CH340 USB-serial chip enumerates as a serial
port (``/dev/ttyUSB*``) at 9600 baud, 8N1; the host writes 4-byte frames and the board answers nothing:

========  =========================================================================================
byte      meaning
========  =========================================================================================
0         start identifier ``0xA0``
1         relay address, ``0x01`` = the first relay (up to ``0x08`` on an 8-relay board)
2         ``0x01`` close the relay (ON), ``0x00`` open it (OFF)
3         check code: the sum of bytes 0-2, modulo 256 (``A0 01 01 A2`` ON, ``A0 01 00 A1`` OFF)
========  =========================================================================================

What that means for a booth: one relay is one camera's remote contact — wire the remote's focus and shutter
wires together to it (the board has no half-press: :meth:`Ch340RelayTrigger.focus` does nothing); several
boards are several ports (``trigger.ch340.ports``, channel ``c`` is relay ``c % n + 1`` of board ``c // n``).
Nothing is acknowledged, so the adapter cannot tell a board that is there from one that is not beyond its
port opening, and a wrong baud rate fails silently on the board: X-contact feedback (``[trigger.feedback]``)
is what tells. Frames to one board travel one after another on its serial line: a relay closes when the
board has the 4th byte of its frame, ``(k + 1) * 40 / baud`` s after the write of a round starts for the
``k``-th frame of that board's round (4.2 ms per frame at 9600 baud: 8 relays on one board close over
33 ms) — the reported ``asserted_ns``, plus the CH340's USB latency and the relay's own closing time (a few
ms, not known to the host). Per-channel delays are rounds of frames at their times, as on the GPIO adapter.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import serial

from rig.config import Ch340RelayConfig, TriggerArgumentError, UnknownChannelError
from rig.errors import TriggerError
from rig.health import DeviceHealth
from rig.triggers.base import FireReport, fire_delays, switch_rounds
from rig.triggers.gpio import sleep_until_ns

__all__ = ["FRAME_BITS", "START", "Ch340RelayTrigger", "relay_frame"]

log = logging.getLogger(__name__)

START = 0xA0
#: one frame on the wire: 4 bytes of 8N1 (start bit, 8 data bits, stop bit)
FRAME_BITS = 40


def relay_frame(address: int, on: bool) -> bytes:
    """The 4-byte frame that closes (``on``) or opens relay ``address`` (1-based) of a board."""
    if not 1 <= address <= 0xFF:
        raise TriggerArgumentError(f"a relay address is 1-255, got {address}")
    op = 0x01 if on else 0x00
    return bytes((START, address, op, (START + address + op) & 0xFF))


class Ch340RelayTrigger:
    """Stock CH340 relay boards as one trigger output (protocol and timing in the module docstring).

    Args:
        config: the boards' ports, relays per board, baud rate.
        serial_factory: ``(port, **settings) -> serial port``; :func:`serial.serial_for_url` by default.
        name: display name (default ``"ch340 relay boards"``).
    """

    def __init__(self, config: Ch340RelayConfig, *, serial_factory: Callable[..., Any] = serial.serial_for_url,
                 name: str = "ch340 relay boards") -> None:
        self.config = config
        self.name = name
        self.channels: tuple[int, ...] = tuple(range(config.n_channels))
        self._factory = serial_factory
        self._ports: list[Any] = []
        self._last_error: str | None = None
        self.fires = 0
        self.frame_ns = round(FRAME_BITS / config.baud * 1e9)

    def _fail(self, cause: str) -> TriggerError:
        self._last_error = cause
        return TriggerError(f"{self.name}: {cause}")

    @property
    def opened(self) -> bool:
        return bool(self._ports)

    def _where(self, channel: int) -> tuple[int, int]:
        """``(board index, relay address)`` of a channel."""
        n = self.config.channels_per_board
        return channel // n, channel % n + 1

    def open(self) -> None:
        """Open every board's port and open all its relays; idempotent."""
        if self.opened:
            return
        ports = []
        try:
            for path in self.config.ports:
                try:
                    ser = self._factory(path, baudrate=self.config.baud, timeout=0, write_timeout=1.0)
                except (serial.SerialException, OSError, ValueError) as e:
                    raise self._fail(f"board {path}: cannot open port: {e}") from e
                ports.append(ser)
                off = b"".join(relay_frame(a, False) for a in range(1, self.config.channels_per_board + 1))
                self._write(len(ports) - 1, ser, off)
        except TriggerError:
            for ser in ports:
                _close_quietly(ser)
            raise
        self._ports = ports
        self._last_error = None
        log.info("%s: %d board(s) on %s, %d relays", self.name, len(ports), list(self.config.ports), len(self.channels))

    def _write(self, board: int, ser: Any, data: bytes) -> int:
        """Write ``data`` to a board and wait until it left the host; returns when the write began (monotonic ns)."""
        t0 = time.monotonic_ns()
        try:
            ser.write(data)
            ser.flush()
        except (serial.SerialException, OSError) as e:
            raise self._fail(f"board {self.config.ports[board]}: write failed: {e}") from e
        return t0

    def close(self) -> None:
        """Open every relay and close the ports; idempotent."""
        if not self.opened:
            return
        for i, ser in enumerate(self._ports):
            try:
                self._write(i, ser, b"".join(relay_frame(a, False) for a in range(1, self.config.channels_per_board + 1)))
            except TriggerError as e:
                log.warning("%s: could not open the relays before closing: %s", self.name, e)
            _close_quietly(ser)
        self._ports = []

    def _check_channels(self, channels: Sequence[int]) -> tuple[int, ...]:
        chans = tuple(dict.fromkeys(int(c) for c in channels))
        unknown = [c for c in chans if not 0 <= c < self.config.n_channels]
        if unknown:
            raise UnknownChannelError(f"{self.name}: channel(s) {unknown} beyond the {self.config.n_channels} relays")
        return chans

    def focus(self, channels: Sequence[int], on: bool) -> None:
        """Nothing to do: a relay board has one contact per camera (focus and shutter wired together)."""
        self._check_channels(channels)

    def fire(self, channels: Sequence[int], *, pulse_ms: float, delays_ms: Mapping[int, float] | None = None) -> FireReport:
        """Close the relays of ``channels`` for ``pulse_ms`` (each after its delay); blocks until all are open again."""
        chans = self._check_channels(channels)
        delays = fire_delays(self.name, chans, pulse_ms, delays_ms)
        self.open()
        rounds = switch_rounds(delays, pulse_ms)
        asserted: dict[int, int] = {}
        released: dict[int, int] = {}
        t0 = time.monotonic_ns()
        try:
            for k, t in enumerate(sorted(rounds)):
                sleep_until_ns(t0 + t)
                per_board: dict[int, list[tuple[int, bool]]] = {}
                for c, on in rounds[t]:
                    per_board.setdefault(self._where(c)[0], []).append((c, on))
                started = None
                for b, items in sorted(per_board.items()):
                    start = self._write(b, self._ports[b], b"".join(relay_frame(self._where(c)[1], on) for c, on in items))
                    started = start if started is None else started
                    for j, (c, on) in enumerate(items):  # the board acts on a frame's 4th byte
                        (asserted if on else released)[c] = start + (j + 1) * self.frame_ns
                if k == 0 and started is not None:
                    t0 = max(t0, started - t)  # a late first write delays every later round alike
        except BaseException:
            self._emergency_open()
            raise
        self.fires += 1
        self._last_error = None
        return FireReport(channels=chans, asserted_ns=asserted, released_ns=released)

    def _emergency_open(self) -> None:
        for i, ser in enumerate(self._ports):
            try:
                self._write(i, ser, b"".join(relay_frame(a, False) for a in range(1, self.config.channels_per_board + 1)))
            except TriggerError as e:  # already failing; report the original error
                log.error("%s: could not open the relays after a failure: %s", self.name, e)

    def health(self) -> DeviceHealth:
        """Opened or not and the last error; the boards acknowledge nothing, so "ready" means "ports open"."""
        details = {"opened": self.opened, "ports": list(self.config.ports), "relays": len(self.channels),
                   "fires": self.fires, "acknowledged": False, "last_error": self._last_error}
        if self._last_error is not None:
            return DeviceHealth(self.name, False, "error", self._last_error, details)
        if not self.opened:
            return DeviceHealth(self.name, False, "closed", "not opened", details)
        return DeviceHealth(self.name, True, "ready", None, details)


def _close_quietly(ser: Any) -> None:
    try:
        ser.close()
    except (serial.SerialException, OSError) as e:
        log.warning("closing a relay board's port failed: %s", e)
