"""ESPER TriggerBoxes (stock firmware 1.2) on real pseudo-terminals, so :class:`rig.triggers.esper.EsperBoxTrigger`
runs as is.

:class:`EsperBoxSimulator` opens a pty pair (``os.openpty``); the adapter opens :attr:`~EsperBoxSimulator.port`
(the slave path) with pyserial, and a thread on the master side runs the box firmware as ESPER documents it
("Serial Instruction Set"): settings ``m0``/``m2``, ``j0``, ``f…``, ``s…``, ``d…``, ``b…``, ``F1``/``F0``,
``k1``/``k0``, ``x…``, ``z…``, ``i…`` answer ``tenFour`` (``d…`` prints ``updating stage delay tables``
first); queries ``I`` (``BoxID:[<id>]``), ``G`` (``ShutterArray:[EN DIS … ]``), ``V``, ``D``, ``B``, ``M``,
``K``, ``X``, ``Z`` print their data line and no ``tenFour``; ``S`` fires and prints nothing. Timing values are
read as whole milliseconds the way the firmware's integer parsing does (``12.5`` is 12; more than 30000 is
clamped); an instruction it does not know gets no answer at all (the documentation names no error reply).
There is no fire counter and no firmware version to ask for. Boxes chain like the real ones: with the link
output on (``k1``), a fire (``S`` or a link input, plus the box's input delay ``z…``)
fires the next box :attr:`~EsperBoxSimulator.link_to` after the link delay. :class:`EsperChain` builds a
linked chain.

A fire is recorded (:attr:`EsperBoxSimulator.releases`: global channel, assert and release time on the
monotonic clock) at once with its scheduled times — the box's outputs assert ``delay`` after the ``S`` was
parsed — and ``on_release(channels, monotonic_ns)`` is called from the box thread once per distinct
assertion time (possibly a time slightly in the future, for a delayed output).

Faults, settable at run time with :meth:`EsperBoxSimulator.set_fault`:

* ``"no-ack"``: the box hangs — it reads instructions but neither executes nor answers them;
* ``"garbled"``: it executes but its replies arrive with line noise (every other byte with bit 7 flipped);
* ``"slow"``: it executes and answers, ``slow_ms`` late;
* ``None``: healthy.

:meth:`EsperBoxSimulator.close` stops the thread and closes every fd (pty pair and wake-up pipe).
"""

from __future__ import annotations

import logging
import os
import re
import select
import threading
import time
import tty
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

from hwmocks.errors import MockError

__all__ = ["EsperBoxSimulator", "EsperChain", "SimRelease"]

log = logging.getLogger(__name__)

Fault = Literal["no-ack", "garbled", "slow"]
_FAULTS = ("no-ack", "garbled", "slow")
_MS_RE = re.compile(r"^\d{1,6}")


@dataclass(frozen=True)
class SimRelease:
    """One output pulse of a simulated fire: global channel, assert and release times (monotonic ns)."""

    channel: int
    asserted_ns: int
    released_ns: int


class EsperBoxSimulator:
    """One simulated box on a pty (see the module docstring).

    Args:
        box_id: what ``I`` reports (``i…`` sets it).
        outputs: number of outputs (channels of this box).
        channel_offset: global channel of output 1 (``box index * outputs`` in a chain), for records and callbacks.
        on_release: ``(channels, monotonic_ns)`` called when outputs assert.
        slow_ms: reply delay of the ``"slow"`` fault.
        link_to: the next box of the chain (fired through the link output).
    """

    def __init__(
        self,
        *,
        box_id: str = "A",
        outputs: int = 6,
        channel_offset: int = 0,
        on_release: Callable[[tuple[int, ...], int], None] | None = None,
        slow_ms: float = 200.0,
        link_to: EsperBoxSimulator | None = None,
    ) -> None:
        if not 1 <= outputs <= 64:
            raise MockError(f"a trigger box has 1-64 outputs, got {outputs}")
        self.box_id = box_id
        self.outputs = outputs
        self.channel_offset = channel_offset
        self.on_release = on_release
        self.slow_ms = float(slow_ms)
        self.link_to = link_to
        self._lock = threading.RLock()
        self._fault: str | None = None
        # box state (power-up defaults of ESPER's firmware: everything enabled, no delays, 100 ms bulb)
        self.mode = 0
        self.focus_enable = [True] * outputs
        self.shutter_enable = [True] * outputs
        self.delays_ms = [0.0] * outputs
        self.bulb_ms = 100.0
        self.link_enabled = False
        self.link_delay_ms = 0.0
        self.input_delay_ms = 0.0
        self.focus_out = [False] * outputs
        self.fires = 0  # what the box did (a stock box cannot be asked: tests read it here)
        self.releases: list[SimRelease] = []
        self.received: list[str] = []
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline before the adapter opens the port
        self.port = os.ttyname(self._slave)
        self._wake_r, self._wake_w = os.pipe()
        self._stop = False
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"esper-box-{box_id}", daemon=True)
        self._thread.start()

    # -- control --------------------------------------------------------------------------------------------

    def set_fault(self, fault: Fault | None, *, slow_ms: float | None = None) -> None:
        """Inject a fault (``"no-ack"``, ``"garbled"``, ``"slow"``) or clear it (``None``), effective at once."""
        if fault is not None and fault not in _FAULTS:
            raise MockError(f"unknown fault {fault!r}; one of {_FAULTS} or None")
        with self._lock:
            self._fault = fault
            if slow_ms is not None:
                self.slow_ms = float(slow_ms)

    @property
    def fault(self) -> str | None:
        return self._fault

    def trigger_input(self, t_ns: int | None = None) -> None:
        """An edge on the box's trigger input (from the previous box's link output, or a hand release)."""
        t = time.monotonic_ns() if t_ns is None else t_ns
        self._fire(t + round(self.input_delay_ms * 1e6))

    def close(self) -> None:
        """Stop the firmware thread and close the pty pair and the wake-up pipe; idempotent."""
        if self._closed:
            return
        self._stop = True
        os.write(self._wake_w, b"x")
        self._thread.join(timeout=5.0)
        for fd in (self._master, self._slave, self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        self._closed = True

    def __enter__(self) -> EsperBoxSimulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- firmware -------------------------------------------------------------------------------------------

    def _run(self) -> None:
        buf = bytearray()
        while not self._stop:
            try:
                ready, _, _ = select.select([self._master, self._wake_r], [], [])
            except OSError:
                return
            if self._wake_r in ready or self._stop:
                return
            try:
                chunk = os.read(self._master, 4096)
            except OSError:  # EIO once the slave side is gone
                time.sleep(0.01)
                continue
            buf += chunk
            while (i := buf.find(b"\n")) >= 0:
                line = bytes(buf[:i]).decode("ascii", errors="replace").strip("\r ")
                del buf[: i + 1]
                if line:
                    self._handle(line)

    def _reply(self, lines: Sequence[str]) -> None:
        fault = self._fault
        data = b"".join(s.encode("ascii") + b"\r\n" for s in lines)
        if fault == "slow":
            time.sleep(self.slow_ms / 1e3)
        if fault == "garbled":
            data = bytes(b ^ 0x80 if i % 2 and b not in (0x0D, 0x0A) else b for i, b in enumerate(data))
        try:
            os.write(self._master, data)
        except OSError as e:
            log.debug("box %s: reply lost: %s", self.box_id, e)

    def _handle(self, cmd: str) -> None:
        with self._lock:
            self.received.append(cmd)
            if self._fault == "no-ack":
                return
            try:
                data = self._execute(cmd)
            except ValueError as e:  # the documented firmware names no error reply: it just does not answer
                log.debug("box %s: ignored %r: %s", self.box_id, cmd, e)
                return
        if data:
            self._reply(data)

    def _bits(self, arg: str) -> list[bool]:
        if len(arg) != self.outputs or set(arg) - {"0", "1"}:
            raise ValueError(f"expected {self.outputs} characters of 0/1")
        return [c == "1" for c in arg]

    @staticmethod
    def _ms(arg: str) -> float:
        """A timing value as the firmware's integer parsing reads it: leading digits, clamped to 30000 ms."""
        m = _MS_RE.match(arg.strip())
        if m is None:
            raise ValueError(f"bad timing value {arg!r}")
        return float(min(30_000, int(m.group(0))))

    @staticmethod
    def _ens(flags: Sequence[bool]) -> str:
        return "".join("EN " if f else "DIS " for f in flags)

    def _execute(self, cmd: str) -> list[str]:
        op, arg = cmd[0], cmd[1:]
        queries = {
            "I": lambda: f"BoxID:[{self.box_id}]",
            "G": lambda: f"ShutterArray:[{self._ens(self.shutter_enable)}]",
            "V": lambda: f"FocusArray:[{self._ens(self.focus_enable)}]",
            "D": lambda: "Delays:[" + "".join(f"{round(d)} " for d in self.delays_ms) + "]",
            "B": lambda: f"BulbTime:[{round(self.bulb_ms)}]",
            "M": lambda: f"Mode:[ {self.mode} ]",
            "K": lambda: f"chainEnable:[{'EN' if self.link_enabled else 'DIS'}]",
            "X": lambda: f"LinkDelayMils:[{round(self.link_delay_ms)} ]",
            "Z": lambda: f"InDelayMils:[{round(self.input_delay_ms)} ]",
        }
        if op in queries and not arg:
            return [queries[op]()]
        if op == "S" and not arg:
            self._fire(time.monotonic_ns())
            return []  # the one instruction that is not acknowledged
        notice: list[str] = []
        if op == "m" and arg in ("0", "2"):
            self.mode = int(arg)
        elif op == "j" and arg == "0":
            pass  # one sequencer stage: stage 0 is always selected
        elif op == "f":
            self.focus_enable = self._bits(arg)
        elif op == "s":
            self.shutter_enable = self._bits(arg)
        elif op == "d":
            vals = arg.split()
            if len(vals) != self.outputs:
                raise ValueError(f"expected {self.outputs} delays")
            self.delays_ms = [self._ms(v) for v in vals]
            notice = ["updating stage delay tables"]
        elif op == "b":
            self.bulb_ms = self._ms(arg)
        elif op == "F" and arg in ("0", "1"):
            for i, en in enumerate(self.focus_enable):
                if en:
                    self.focus_out[i] = arg == "1"
        elif op == "k" and arg in ("0", "1"):
            self.link_enabled = arg == "1"
        elif op == "x":
            self.link_delay_ms = self._ms(arg)
        elif op == "z":
            self.input_delay_ms = self._ms(arg)
        elif op == "i" and arg:
            self.box_id = arg
        else:
            raise ValueError(f"unknown instruction {cmd!r}")
        return [*notice, "tenFour"]

    def _fire(self, t_ns: int) -> None:
        with self._lock:
            if self._fault == "no-ack":  # a hung box ignores its trigger input too
                return
            self.fires += 1
            bulb = round(self.bulb_ms * 1e6)
            groups: dict[int, list[int]] = {}
            for i, en in enumerate(self.shutter_enable):
                if not en:
                    continue
                # simple mode (m0) ignores the stage delays, as on ESPER's boxes
                t = t_ns + (round(self.delays_ms[i] * 1e6) if self.mode == 2 else 0)
                ch = self.channel_offset + i
                self.releases.append(SimRelease(ch, t, t + bulb))
                groups.setdefault(t, []).append(ch)
            nxt = self.link_to if self.link_enabled else None
            link_t = t_ns + round(self.link_delay_ms * 1e6)
        if self.on_release is not None:
            for t in sorted(groups):
                self.on_release(tuple(groups[t]), t)
        if nxt is not None:
            nxt.trigger_input(link_t)


class EsperChain:
    """``n_boxes`` linked simulators of ``outputs`` each (box ids ``A``, ``B``, …); :attr:`ports` in chain order."""

    def __init__(
        self,
        n_boxes: int,
        outputs: int,
        *,
        on_release: Callable[[tuple[int, ...], int], None] | None = None,
        slow_ms: float = 200.0,
    ) -> None:
        if not 1 <= n_boxes <= 26:
            raise MockError(f"a chain has 1-26 boxes, got {n_boxes}")
        boxes: list[EsperBoxSimulator] = []
        try:
            for i in range(n_boxes - 1, -1, -1):  # build from the end so each box knows the next
                boxes.insert(0, EsperBoxSimulator(
                    box_id=chr(ord("A") + i), outputs=outputs, channel_offset=i * outputs,
                    on_release=on_release, slow_ms=slow_ms, link_to=boxes[0] if boxes else None,
                ))
        except BaseException:
            for b in boxes:
                b.close()
            raise
        self.boxes = tuple(boxes)

    @property
    def ports(self) -> tuple[str, ...]:
        return tuple(b.port for b in self.boxes)

    def releases(self) -> list[SimRelease]:
        """Every recorded output pulse of every box, in time order."""
        return sorted((r for b in self.boxes for r in b.releases), key=lambda r: (r.asserted_ns, r.channel))

    def close(self) -> None:
        for b in self.boxes:
            b.close()

    def __enter__(self) -> EsperChain:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
