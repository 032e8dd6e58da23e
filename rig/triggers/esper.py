"""Trigger outputs on ESPER-style serial trigger boxes, daisy-chained, over pyserial.

Why this box: an ESPER TriggerBox (and boxes speaking its protocol) drives several camera remote ports
(focus + shutter per output, 3.5 mm jacks) and times the release itself; boxes chain through their
link output, so one ``S`` to the first box fires every box of the chain within microseconds. Its serial
protocol is documented by ESPER ("Serial Instruction Set", firmware 1.2); this module speaks the subset
below, with the deviations our box firmware makes marked (*ours*).

Wire format: 115200 baud (``EsperConfig.baud``), 8N1, ASCII; every instruction ends with ``\\n``, the box
answers lines ending ``\\r\\n``. Every instruction is acknowledged with a ``tenFour`` line; instructions
that return data print their data line first, then ``tenFour`` (*ours*: ESPER firmware 1.2 prints the data
instead of ``tenFour``, and does not acknowledge ``S``; acknowledging everything lets the host tell a dead
box from a fired one). A rejected instruction answers ``error:[<why>]`` instead. Timings are milliseconds,
0-30000 (*ours*: decimals with up to 3 places are accepted, ESPER takes integers).

========================  ==================================================================================
instruction               meaning (box of ``n`` outputs; output 1 is the first character of an array)
========================  ==================================================================================
``I``                     identity: ``BoxID:[<id>] Firmware:[<version>] Outputs:[<n>]`` (*ours*: ESPER's
                          ``I`` prints only ``BoxID:[<id>]``); the host's discovery query
``m2``                    sequencer mode (stage delays apply); this adapter uses stage 0 only
``j0``                    select sequencer stage 0 (with one stage, ``S`` stays on stage 0)
``f<n × 0|1>``            focus enable array, e.g. ``f110000``
``s<n × 0|1>``            shutter enable array
``d<v1> <v2> … <vn>``     stage-0 delay of each output before its shutter asserts, ms
``b<ms>``                 bulb time: how long a shutter output stays asserted, ms
``F1`` / ``F0``           assert / release the enabled focus outputs
``S``                     fire: each enabled shutter output asserts after its delay, for the bulb time;
                          the link output pulses at once (plus the link delay) to fire the next box
``k1`` / ``k0``           link output on / off
``x<ms>``                 link delay, ms
``C``                     (*ours*) ``FireCount:[<k>]``: fires since power-up (``S`` or link input)
========================  ==================================================================================

Chain: ``EsperConfig.ports`` lists one port per box in chain order; global channel ``c`` is output
``c % channels_per_box`` of box ``c // channels_per_box``. :meth:`EsperBoxTrigger.open` checks every box's
identity and output count, sets ``m2``, ``j0``, link delay 0 and the link output on for every box but the
last. :meth:`EsperBoxTrigger.fire` updates the enable arrays, delays and bulb time of boxes whose values
changed (cached per box), sends ``S`` to the first box only, waits out the pulse, then checks with ``C``
that every box of the chain counted exactly one fire (an unplugged link cable is an error, not a silent
miss). ``FireReport.asserted_ns`` is the host time the ``S`` line was written plus each channel's delay.

No ``tenFour`` within ``ack_timeout_ms`` raises :class:`~rig.errors.TriggerTimeout` naming the box and the
instruction; a reply that is neither ``tenFour``, ``error:[…]`` nor the expected data is a garbled reply
(:class:`EsperProtocolError`). After either, the box's input is drained before its next instruction so a
late acknowledgement is not taken for the next one's.

Each box has a wire log: logger ``rig.wire.box<i>`` (``i`` = chain position) at DEBUG, lines
``>>> <instruction>`` / ``<<< <reply>``; the last ~200 wire lines of all boxes are kept in memory
(:meth:`EsperBoxTrigger.wire_log`) for the technician console.
"""

from __future__ import annotations

import logging
import re
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import serial

from rig.config import EsperConfig, TriggerArgumentError, UnknownChannelError
from rig.errors import TriggerError, TriggerTimeout
from rig.health import DeviceHealth
from rig.triggers.base import FireReport
from rig.triggers.gpio import sleep_until_ns

__all__ = ["ACK", "BoxIdentity", "EsperBoxTrigger", "EsperProtocolError", "discover_boxes", "format_ms"]

log = logging.getLogger(__name__)

ACK = "tenFour"
WIRE_LOG_LINES = 200
_IDENTITY_RE = re.compile(r"^BoxID:\[(?P<id>[^\]]*)\] Firmware:\[(?P<fw>[^\]]*)\] Outputs:\[(?P<n>\d+)\]$")
_FIRECOUNT_RE = re.compile(r"^FireCount:\[(\d+)\]$")
_ERROR_RE = re.compile(r"^error:\[(.*)\]$")
#: the port's read timeout: one poll slice of the reply loop (the loop keeps its own deadline)
_POLL_S = 0.005


class EsperProtocolError(TriggerError):
    """A box answered something that is not its protocol (garbled line, wrong data, rejected instruction)."""


@dataclass(frozen=True)
class BoxIdentity:
    """What a box says about itself: its id, firmware version and number of outputs."""

    port: str
    box_id: str
    firmware: str
    outputs: int


def format_ms(v: float) -> str:
    """A timing value as the box takes it: ms with at most 3 decimals, no trailing zeros (``0.5``, ``20``)."""
    s = f"{max(0.0, float(v)):.3f}".rstrip("0").rstrip(".")
    return s or "0"


class _Box:
    """One box of the chain: its port, identity, cached settings and wire log."""

    def __init__(self, owner: EsperBoxTrigger, index: int, port: str) -> None:
        self.owner = owner
        self.index = index
        self.port = port
        self.ser: Any = None
        self.identity: BoxIdentity | None = None
        self.wire = logging.getLogger(f"rig.wire.box{index}")
        self.buf = bytearray()
        self.desynced = False
        # what the box holds now (None: unknown, send before use)
        self.focus_mask: str | None = None
        self.shutter_mask: str | None = None
        self.delays: str | None = None
        self.bulb: str | None = None
        self.fire_count: int | None = None

    @property
    def label(self) -> str:
        ident = f", BoxID {self.identity.box_id}" if self.identity else ""
        return f"trigger box {self.index} ({self.port}{ident})"

    def _log(self, direction: str, text: str) -> None:
        self.wire.debug("%s %s", direction, text)
        self.owner._ring.append(f"box{self.index} {direction} {text}")

    def _readline(self, deadline_ns: int) -> str | None:
        """The next reply line (``\\r\\n`` stripped), or None at the deadline."""
        while True:
            i = self.buf.find(b"\n")
            if i >= 0:
                raw = bytes(self.buf[:i])
                del self.buf[: i + 1]
                return raw.decode("ascii", errors="replace").strip("\r")
            if time.monotonic_ns() >= deadline_ns:
                return None
            chunk = self.ser.read(max(1, self.ser.in_waiting))
            if chunk:
                self.buf += chunk

    def send(self, cmd: str, data_re: re.Pattern[str] | None = None) -> list[re.Match[str]]:
        """Write one instruction and wait for its ``tenFour``; returns the matched data lines."""
        owner = self.owner
        timeout_ns = round(owner.config.ack_timeout_ms * 1e6)
        try:
            if self.desynced:
                # a late reply to a timed-out or garbled instruction may still be on its way: let it land, drop it
                time.sleep(timeout_ns / 1e9)
                self.desynced = False
            self.ser.reset_input_buffer()
            self.buf.clear()
            self.ser.write(cmd.encode("ascii") + b"\n")
            self.ser.flush()
        except (serial.SerialException, OSError) as e:
            self.desynced = True
            raise owner._fail(f"{self.label}: writing {cmd!r} failed: {e}") from e
        self._log(">>>", cmd)
        deadline = time.monotonic_ns() + timeout_ns
        data: list[re.Match[str]] = []
        while True:
            try:
                line = self._readline(deadline)
            except (serial.SerialException, OSError) as e:
                self.desynced = True
                raise owner._fail(f"{self.label}: reading the reply to {cmd!r} failed: {e}") from e
            if line is None:
                self.desynced = True
                raise owner._fail(f"{self.label}: no {ACK} to {cmd!r} within {owner.config.ack_timeout_ms:g} ms", TriggerTimeout)
            self._log("<<<", line)
            if line == ACK:
                return data
            if not line:
                continue
            m = _ERROR_RE.match(line)
            if m:
                raise owner._fail(f"{self.label}: rejected {cmd!r}: {m.group(1)}", EsperProtocolError)
            m = data_re.match(line) if data_re is not None else None
            if m is None:
                self.desynced = True
                raise owner._fail(f"{self.label}: garbled reply {line!r} to {cmd!r}", EsperProtocolError)
            data.append(m)

    def set_if_changed(self, attr: str, prefix: str, value: str) -> None:
        """Send ``<prefix><value>`` unless the box already holds ``value`` (saves round trips per shot)."""
        if getattr(self, attr) != value:
            setattr(self, attr, None)  # unknown until acknowledged
            self.send(prefix + value)
            setattr(self, attr, value)

    def query_identity(self) -> BoxIdentity:
        m = self.send("I", _IDENTITY_RE)
        if len(m) != 1:
            raise self.owner._fail(f"{self.label}: expected one identity line to 'I', got {len(m)}", EsperProtocolError)
        return BoxIdentity(self.port, m[0].group("id"), m[0].group("fw"), int(m[0].group("n")))

    def query_fire_count(self) -> int:
        m = self.send("C", _FIRECOUNT_RE)
        if len(m) != 1:
            raise self.owner._fail(f"{self.label}: expected one FireCount line to 'C', got {len(m)}", EsperProtocolError)
        return int(m[0].group(1))


class EsperBoxTrigger:
    """A chain of ESPER-style trigger boxes as one trigger output (protocol in the module docstring).

    Args:
        config: ports (chain order), outputs per box, baud rate, acknowledgement timeout.
        serial_factory: ``(port, **settings) -> serial port``; :func:`serial.serial_for_url` by default.
        name: display name (default ``"esper trigger boxes"``).
    """

    def __init__(
        self,
        config: EsperConfig,
        *,
        serial_factory: Callable[..., Any] = serial.serial_for_url,
        name: str = "esper trigger boxes",
    ) -> None:
        self.config = config
        self.name = name
        self.channels: tuple[int, ...] = tuple(range(config.n_channels))
        self._factory = serial_factory
        self._ring: deque[str] = deque(maxlen=WIRE_LOG_LINES)
        self._boxes = [_Box(self, i, p) for i, p in enumerate(config.ports)]
        self._opened = False
        self._focused: set[int] = set()
        self._last_error: str | None = None
        self.fires = 0

    # -- lifecycle ------------------------------------------------------------------------------------------

    def _fail(self, cause: str, exc: type[TriggerError] = TriggerError) -> TriggerError:
        self._last_error = cause
        return exc(f"{self.name}: {cause}")

    @property
    def opened(self) -> bool:
        return self._opened

    def open(self) -> None:
        """Open every box's port, check its identity and output count, set mode and chain; idempotent."""
        if self._opened:
            return
        n = self.config.channels_per_box
        try:
            for box in self._boxes:
                try:
                    box.ser = self._factory(box.port, baudrate=self.config.baud, timeout=_POLL_S,
                                            write_timeout=self.config.ack_timeout_ms / 1e3)
                except (serial.SerialException, OSError, ValueError) as e:
                    raise self._fail(f"{box.label}: cannot open port: {e}") from e
                box.identity = box.query_identity()
                if box.identity.outputs != n:
                    raise self._fail(f"{box.label}: box has {box.identity.outputs} outputs, trigger.esper.channels_per_box "
                                     f"is {n}", EsperProtocolError)
            ids = [b.identity.box_id for b in self._boxes if b.identity]
            dup = sorted({i for i in ids if ids.count(i) > 1})
            if dup:
                raise self._fail(f"box id(s) {dup} appear more than once in the chain (two ports on one box?)")
            last = len(self._boxes) - 1
            for box in self._boxes:
                box.send("m2")
                box.send("j0")
                box.send("x0")
                box.send("k1" if box.index < last else "k0")
                box.fire_count = box.query_fire_count()
        except TriggerError:
            self._close_ports()
            raise
        self._opened = True
        self._last_error = None
        log.info("%s: %d box(es) %s, %d channels", self.name, len(self._boxes),
                 [b.identity.box_id for b in self._boxes if b.identity], len(self.channels))

    def _close_ports(self) -> None:
        for box in self._boxes:
            if box.ser is not None:
                try:
                    box.ser.close()
                except (serial.SerialException, OSError) as e:
                    log.warning("%s: closing %s failed: %s", self.name, box.label, e)
                box.ser = None
            box.focus_mask = box.shutter_mask = box.delays = box.bulb = None
            box.fire_count = None
            box.buf.clear()

    def close(self) -> None:
        """Release any held focus and close the ports; idempotent."""
        if not self._opened:
            return
        if self._focused:
            try:
                self.focus(sorted(self._focused), False)
            except TriggerError as e:
                log.warning("%s: releasing focus on close failed: %s", self.name, e)
        self._close_ports()
        self._opened = False

    def identities(self) -> tuple[BoxIdentity, ...]:
        """The identity of every box, in chain order (after :meth:`open`)."""
        return tuple(b.identity for b in self._boxes if b.identity is not None)

    def wire_log(self) -> list[str]:
        """The last ~200 wire lines of all boxes, oldest first (``box0 >>> S``, ``box0 <<< tenFour``)."""
        return list(self._ring)

    # -- channels -------------------------------------------------------------------------------------------

    def _split(self, channels: Sequence[int]) -> dict[int, list[int]]:
        """``{box index: [output index]}`` for global channels; unknown channels raise."""
        chans = list(dict.fromkeys(int(c) for c in channels))
        bad = [c for c in chans if not 0 <= c < self.config.n_channels]
        if bad:
            raise UnknownChannelError(f"{self.name}: channel(s) {bad} beyond the chain's {self.config.n_channels} outputs")
        out: dict[int, list[int]] = {}
        for c in chans:
            out.setdefault(c // self.config.channels_per_box, []).append(c % self.config.channels_per_box)
        return out

    def _mask(self, outputs: Sequence[int]) -> str:
        bits = ["0"] * self.config.channels_per_box
        for o in outputs:
            bits[o] = "1"
        return "".join(bits)

    # -- focus and fire -------------------------------------------------------------------------------------

    def focus(self, channels: Sequence[int], on: bool) -> None:
        """Assert or release focus of ``channels``: per box, the focus array, then ``F1``/``F0``."""
        per_box = self._split(channels)
        self.open()
        for bi, outputs in sorted(per_box.items()):
            box = self._boxes[bi]
            box.set_if_changed("focus_mask", "f", self._mask(outputs))
            box.send("F1" if on else "F0")
        base = self.config.channels_per_box
        changed = {bi * base + o for bi, outs in per_box.items() for o in outs}
        if on:
            self._focused |= changed
        else:
            self._focused -= changed
        self._last_error = None

    def fire(self, channels: Sequence[int], *, pulse_ms: float, delays_ms: Mapping[int, float] | None = None) -> FireReport:
        """Fire ``channels`` with one ``S`` to the first box; returns once the pulse is over and counted."""
        if not channels:
            raise TriggerArgumentError(f"{self.name}: fire needs at least one channel")
        if not 0 < pulse_ms <= 30_000:
            raise TriggerArgumentError(f"{self.name}: pulse_ms must be in (0, 30000], got {pulse_ms}")
        delays_ms = delays_ms or {}
        if any(not 0 <= float(d) <= 30_000 for d in delays_ms.values()):
            raise TriggerArgumentError(f"{self.name}: delays_ms must be in [0, 30000], got {dict(delays_ms)}")
        per_box = self._split(channels)
        self.open()
        n = self.config.channels_per_box
        bulb = format_ms(pulse_ms)
        for box in self._boxes:  # every box of the chain fires on S: those without channels get an empty mask
            outputs = per_box.get(box.index, [])
            box.set_if_changed("shutter_mask", "s", self._mask(outputs))
            if outputs:
                delays = " ".join(format_ms(delays_ms.get(box.index * n + o, 0.0)) for o in range(n))
                box.set_if_changed("delays", "d", delays)
                box.set_if_changed("bulb", "b", bulb)
        for box in self._boxes:  # after a failed fire the counts are unknown: take them again first
            if box.fire_count is None:
                box.fire_count = box.query_fire_count()
        head = self._boxes[0]
        t_sent = time.monotonic_ns()
        try:
            head.send("S")
        except TriggerError:
            for box in self._boxes:  # the boxes may or may not have fired
                box.fire_count = None
            raise
        chans = tuple(dict.fromkeys(int(c) for c in channels))
        pulse_ns = round(float(bulb) * 1e6)
        asserted = {c: t_sent + round(float(format_ms(delays_ms.get(c, 0.0))) * 1e6) for c in chans}
        released = {c: t + pulse_ns for c, t in asserted.items()}
        sleep_until_ns(max(released.values()))
        self._check_fired()
        self.fires += 1
        self._last_error = None
        return FireReport(channels=chans, asserted_ns=asserted, released_ns=released)

    def _check_fired(self) -> None:
        """Every box of the chain must have counted exactly one more fire (link cable, box reset)."""
        for box in self._boxes:
            count = box.query_fire_count()
            before, box.fire_count = box.fire_count, count
            if before is not None and count != before + 1:
                why = "did not fire (link cable from the previous box?)" if count == before else (
                    f"counted {count - before} fires instead of 1" if count > before else "was reset (fire count went down)")
                raise self._fail(f"{box.label}: {why}")

    # -- health ---------------------------------------------------------------------------------------------

    def health(self) -> DeviceHealth:
        """Ping every box (``I``) when open; the first box not answering makes the chain unhealthy."""
        details: dict[str, Any] = {
            "opened": self._opened,
            "ports": list(self.config.ports),
            "box_ids": [b.identity.box_id if b.identity else None for b in self._boxes],
            "firmware": [b.identity.firmware if b.identity else None for b in self._boxes],
            "fires": self.fires,
            "focused": sorted(self._focused),
            "last_error": self._last_error,
        }
        if not self._opened:
            cause = self._last_error or "not opened"
            return DeviceHealth(self.name, False, "error" if self._last_error else "closed", cause, details)
        for box in self._boxes:
            try:
                box.query_identity()
            except TriggerError as e:
                details["last_error"] = self._last_error
                return DeviceHealth(self.name, False, "error", str(e).removeprefix(f"{self.name}: "), details)
        return DeviceHealth(self.name, True, "ready", None, details)

    def __enter__(self) -> EsperBoxTrigger:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def discover_boxes(
    ports: Sequence[str],
    *,
    baud: int = 115200,
    ack_timeout_ms: float = 200.0,
    serial_factory: Callable[..., Any] = serial.serial_for_url,
) -> list[BoxIdentity | str]:
    """Ask each port for its box identity (for the rig set-up tool): a :class:`BoxIdentity`, or why not."""
    out: list[BoxIdentity | str] = []
    for port in ports:
        trig = EsperBoxTrigger(EsperConfig(ports=(port,), baud=baud, ack_timeout_ms=ack_timeout_ms),
                               serial_factory=serial_factory, name=f"esper {port}")
        box = trig._boxes[0]
        try:
            box.ser = serial_factory(port, baudrate=baud, timeout=_POLL_S, write_timeout=ack_timeout_ms / 1e3)
            out.append(box.query_identity())
        except (TriggerError, serial.SerialException, OSError, ValueError) as e:
            out.append(f"{port}: {e}")
        finally:
            trig._close_ports()
    return out
