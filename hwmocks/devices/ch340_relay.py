"""Stock CH340 serial relay boards (LCUS-1/2/4/8), simulated at the byte stream, as their sellers publish it.

Written from the published protocol, not from our adapter (:mod:`rig.triggers.ch340`): 9600 baud 8N1 by
default; frames of 4 bytes ``A0 <relay 1..n> <01 on | 00 off> <sum of the three, mod 256>``; the board
answers nothing. How the board's microcontroller reads the stream, where the sellers' sheets are silent,
is modelled as the simplest firmware would: it waits for ``0xA0``, takes the next three bytes as a frame,
acts on a frame whose check code and relay address are right and drops any other (a dropped frame is counted
in :attr:`Ch340RelayBoard.rejected`, nothing is answered); bytes sent at another baud rate than the board's
arrive garbled (every byte reads as ``0xFF``) and close nothing.

Time: a frame acts when its 4th byte has arrived, ``40 / baud`` s per frame after the start of the write it
came in (the serial line's rate; the CH340's USB latency is not modelled). A relay that closes calls
``on_release((channel,), t_ns)`` with that time (global channels: board ``b``'s relay ``a`` is channel
``b * relays + a - 1``), synchronously inside the write, like the other trigger simulators.

:class:`Ch340RelayChain` holds the boards and is the adapter's ``serial_factory``: ``sim://ch340/<b>`` (or the
``b``-th of the ``names`` it was given, e.g. a rig config's ports) opens board ``b``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hwmocks.errors import MockError

__all__ = ["Ch340RelayBoard", "Ch340RelayChain", "RelayFrame"]

START = 0xA0


@dataclass(frozen=True)
class RelayFrame:
    """One frame the board acted on: when (monotonic ns), which relay (1-based), closed or opened."""

    t_ns: int
    relay: int
    on: bool


class Ch340RelayBoard:
    """One relay board: its relays' states, the frames it acted on and the ones it dropped."""

    def __init__(self, index: int, relays: int, *, baud: int = 9600,
                 on_release: Callable[[tuple[int, ...], int], None] | None = None) -> None:
        if not 1 <= relays <= 8:
            raise MockError(f"a CH340 relay board has 1-8 relays, got {relays}")
        self.index = index
        self.relays = relays
        self.baud = baud
        self.on_release = on_release
        self.closed = [False] * relays
        self.frames: list[RelayFrame] = []
        self.rejected = 0
        self.received = bytearray()
        self._pending: list[int] = []
        self._lock = threading.Lock()

    def receive(self, data: bytes, t_ns: int, baud: int) -> None:
        """Bytes written at ``t_ns`` by a host port set to ``baud``."""
        if baud != self.baud:
            data = b"\xff" * len(data)  # a UART at the wrong rate reads framing errors
        byte_ns = 10 / self.baud * 1e9
        fired: list[tuple[int, int]] = []
        with self._lock:
            self.received += data
            for i, b in enumerate(data):
                if not self._pending:
                    if b == START:
                        self._pending = [b]
                    continue
                self._pending.append(b)
                if len(self._pending) < 4:
                    continue
                _, relay, op, check = self._pending
                self._pending = []
                if check != (START + relay + op) & 0xFF or not 1 <= relay <= self.relays or op not in (0, 1):
                    self.rejected += 1
                    continue
                t = t_ns + round((i + 1) * byte_ns)
                self.frames.append(RelayFrame(t, relay, bool(op)))
                if op and not self.closed[relay - 1]:
                    fired.append((self.index * self.relays + relay - 1, t))
                self.closed[relay - 1] = bool(op)
        if self.on_release is not None:
            for ch, t in fired:
                self.on_release((ch,), t)


class _Port:
    """The pyserial surface the adapter uses, on one simulated board."""

    def __init__(self, board: Ch340RelayBoard, baudrate: int) -> None:
        self.board = board
        self.baudrate = baudrate
        self.is_open = True

    def write(self, data: bytes) -> int:
        if not self.is_open:
            raise OSError(9, "Bad file descriptor")
        self.board.receive(bytes(data), time.monotonic_ns(), self.baudrate)
        return len(data)

    def flush(self) -> None:
        """Return once the bytes left: here at once, their line time is in the board's frame times."""

    def close(self) -> None:
        self.is_open = False


class Ch340RelayChain:
    """``boards`` relay boards of ``relays`` relays each; :meth:`serial_factory` opens them by port name."""

    def __init__(self, boards: int, relays: int, *, baud: int = 9600,
                 on_release: Callable[[tuple[int, ...], int], None] | None = None,
                 names: tuple[str, ...] | None = None) -> None:
        if not 1 <= boards <= 64:
            raise MockError(f"1-64 relay boards, got {boards}")
        if names is not None and len(names) != boards:
            raise MockError(f"{boards} relay boards but {len(names)} port names")
        self.boards = [Ch340RelayBoard(i, relays, baud=baud, on_release=on_release) for i in range(boards)]
        self._names = tuple(names) if names is not None else tuple(f"sim://ch340/{i}" for i in range(boards))

    @property
    def ports(self) -> tuple[str, ...]:
        return self._names

    def serial_factory(self, port: str, **settings: Any) -> _Port:
        """Like :func:`serial.serial_for_url`: the board behind ``port`` (OSError for an unknown port)."""
        if port not in self.ports:
            raise OSError(2, f"could not open port {port}: No such file or directory")
        return _Port(self.boards[self.ports.index(port)], int(settings.get("baudrate", 9600)))
