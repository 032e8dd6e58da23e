"""Trigger outputs on ESPER TriggerBoxes, daisy-chained, over pyserial — with only the replies a stock box gives.

Why this box: an ESPER TriggerBox drives several camera remote ports (focus + shutter per output, 3.5 mm
jacks) and times the release itself; boxes chain through their link output, so one ``S`` to the first box
fires every box of the chain within microseconds. Its serial protocol is documented by ESPER ("Serial
Instruction Set", firmware 1.2); this module speaks the subset below, exactly as documented.

Wire format: 115200 baud (``EsperConfig.baud``), 8N1, ASCII; every instruction ends with ``\\n``, the box
answers lines ending ``\\r\\n``. An instruction that sets something is acknowledged with a ``tenFour`` line
(``d…`` prints ``updating stage delay tables`` first); a query prints its data line and **no** ``tenFour``;
``S`` (fire) prints nothing at all. Timings are whole milliseconds, 0-30000: per-channel delays are rounded
to 1 ms, and the reported ``asserted_ns`` carry the rounded delays.

========================  ==================================================================================
instruction               meaning (box of ``n`` outputs; output 1 is the first character of an array)
========================  ==================================================================================
``I``                     prints ``BoxID:[<id>]``: the identity (nothing else — no firmware, no output count)
``G``                     prints ``ShutterArray:[EN DIS … ]``: one entry per output, so the output count
``m2``                    sequencer mode (stage delays apply); the default single stage 0 is used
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
========================  ==================================================================================

Chain: ``EsperConfig.ports`` lists one port per box in chain order; global channel ``c`` is output
``c % channels_per_box`` of box ``c // channels_per_box``. :meth:`EsperBoxTrigger.open` asks every box its
id (``I``) and counts its outputs (``G``), sets ``m2``, ``j0``, link delay 0 and the link output on for every
box but the last. :meth:`EsperBoxTrigger.fire` updates the enable arrays, delays and bulb time of boxes
whose values changed (cached per box), writes ``S`` to the first box only, waits out the pulse, then asks
every box its id again: a box that hung (or was unplugged) does not answer and the fire is an error. What a
stock box cannot say is whether it fired — ``S`` is not acknowledged and there is no fire counter, so a
chained box whose link cable is out is not seen by the host: wire the cameras' X-contacts
(``[trigger.feedback]``) to know. ``FireReport.asserted_ns`` is the host time the ``S`` line was written
plus each channel's delay.

No reply within ``ack_timeout_ms`` raises :class:`~rig.errors.TriggerTimeout` naming the box and the
instruction; a reply that is neither the expected data, ``tenFour`` nor a documented notice is a garbled
reply (:class:`EsperProtocolError`); an ``error:[…]`` line is taken as a rejection. After any of these the
box's input is drained before its next instruction, so a late reply is not taken for the next one's.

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
_IDENTITY_RE = re.compile(r"^BoxID:\[(?P<id>[^\]]*)\]$")
_SHUTTER_ARRAY_RE = re.compile(r"^ShutterArray:\[(?P<a>(?:\s*(?:EN|DIS))*)\s*\]$")
#: lines a box prints before its ``tenFour`` that are not data
_NOTICES = ("updating stage delay tables",)
_ERROR_RE = re.compile(r"^error:\[(.*)\]$")
#: the port's read timeout: one poll slice of the reply loop (the loop keeps its own deadline)
_POLL_S = 0.005


class EsperProtocolError(TriggerError):
    """A box answered something that is not its protocol (garbled line, wrong data, rejected instruction)."""


@dataclass(frozen=True)
class BoxIdentity:
    """What a box says about itself: its id (``I``) and how many outputs its shutter array has (``G``)."""

    port: str
    box_id: str
    outputs: int


def format_ms(v: float) -> str:
    """A timing value as the box takes it: whole milliseconds (``0.4`` -> ``0``, ``2.5`` -> ``2``, ``20`` -> ``20``;
    halves to even, as :func:`round`)."""
    return str(max(0, round(float(v))))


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

    def _write(self, cmd: str) -> None:
        owner = self.owner
        try:
            if self.desynced:
                # a late reply to a timed-out or garbled instruction may still be on its way: let it land, drop it
                time.sleep(owner.config.ack_timeout_ms / 1e3)
                self.desynced = False
            self.ser.reset_input_buffer()
            self.buf.clear()
            self.ser.write(cmd.encode("ascii") + b"\n")
            self.ser.flush()
        except (serial.SerialException, OSError) as e:
            self.desynced = True
            raise owner._fail(f"{self.label}: writing {cmd!r} failed: {e}") from e
        self._log(">>>", cmd)

    def _reply(self, cmd: str, deadline: int, waiting_for: str) -> str:
        """The next non-empty reply line to ``cmd``; a timeout or an ``error:[…]`` line raises."""
        owner = self.owner
        while True:
            try:
                line = self._readline(deadline)
            except (serial.SerialException, OSError) as e:
                self.desynced = True
                raise owner._fail(f"{self.label}: reading the reply to {cmd!r} failed: {e}") from e
            if line is None:
                self.desynced = True
                raise owner._fail(f"{self.label}: no {waiting_for} to {cmd!r} within {owner.config.ack_timeout_ms:g} ms",
                                  TriggerTimeout)
            self._log("<<<", line)
            if not line:
                continue
            m = _ERROR_RE.match(line)
            if m:
                self.desynced = True
                raise owner._fail(f"{self.label}: rejected {cmd!r}: {m.group(1)}", EsperProtocolError)
            return line

    def send(self, cmd: str) -> None:
        """Write an instruction that sets something and wait for its ``tenFour`` (past documented notices)."""
        self._write(cmd)
        deadline = time.monotonic_ns() + round(self.owner.config.ack_timeout_ms * 1e6)
        while True:
            line = self._reply(cmd, deadline, ACK)
            if line == ACK:
                return
            if line not in _NOTICES:
                self.desynced = True
                raise self.owner._fail(f"{self.label}: garbled reply {line!r} to {cmd!r}", EsperProtocolError)

    def query(self, cmd: str, data_re: re.Pattern[str]) -> re.Match[str]:
        """Write a query and return its one data line (a stock box prints no ``tenFour`` after data)."""
        self._write(cmd)
        deadline = time.monotonic_ns() + round(self.owner.config.ack_timeout_ms * 1e6)
        line = self._reply(cmd, deadline, "reply")
        m = data_re.match(line)
        if m is None:
            self.desynced = True
            raise self.owner._fail(f"{self.label}: garbled reply {line!r} to {cmd!r}", EsperProtocolError)
        return m

    def fire(self) -> None:
        """Write ``S``: a stock box answers nothing."""
        self._write("S")

    def set_if_changed(self, attr: str, prefix: str, value: str) -> None:
        """Send ``<prefix><value>`` unless the box already holds ``value`` (saves round trips per shot)."""
        if getattr(self, attr) != value:
            setattr(self, attr, None)  # unknown until acknowledged
            self.send(prefix + value)
            setattr(self, attr, value)

    def query_identity(self) -> BoxIdentity:
        """``I`` for the id, ``G`` for the output count (the entries of the shutter array)."""
        box_id = self.query("I", _IDENTITY_RE).group("id")
        outputs = len(self.query("G", _SHUTTER_ARRAY_RE).group("a").split())
        return BoxIdentity(self.port, box_id, outputs)

    def ping(self) -> str:
        """The box id (``I``): the box is there and reading its port."""
        return self.query("I", _IDENTITY_RE).group("id")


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
        """Fire ``channels`` with one ``S`` to the first box; returns once the pulse is over and every box answered."""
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
        bulb = format_ms(max(1.0, pulse_ms))  # whole ms, at least 1
        for box in self._boxes:  # every box of the chain fires on S: those without channels get an empty mask
            outputs = per_box.get(box.index, [])
            box.set_if_changed("shutter_mask", "s", self._mask(outputs))
            if outputs:
                delays = " ".join(format_ms(delays_ms.get(box.index * n + o, 0.0)) for o in range(n))
                box.set_if_changed("delays", "d", delays)
                box.set_if_changed("bulb", "b", bulb)
        head = self._boxes[0]
        t_sent = time.monotonic_ns()
        head.fire()
        chans = tuple(dict.fromkeys(int(c) for c in channels))
        pulse_ns = int(bulb) * 1_000_000
        asserted = {c: t_sent + int(format_ms(delays_ms.get(c, 0.0))) * 1_000_000 for c in chans}
        released = {c: t + pulse_ns for c, t in asserted.items()}
        sleep_until_ns(max(released.values()))
        for box in self._boxes:  # a hung or unplugged box does not answer (whether it fired, it cannot say)
            box.ping()
        self.fires += 1
        self._last_error = None
        return FireReport(channels=chans, asserted_ns=asserted, released_ns=released)

    # -- health ---------------------------------------------------------------------------------------------

    def health(self) -> DeviceHealth:
        """Ask every box its id (``I``) when open; the first box not answering makes the chain unhealthy."""
        details: dict[str, Any] = {
            "opened": self._opened,
            "ports": list(self.config.ports),
            "box_ids": [b.identity.box_id if b.identity else None for b in self._boxes],
            "fire_acknowledged": False,
            "fires": self.fires,
            "focused": sorted(self._focused),
            "last_error": self._last_error,
        }
        if not self._opened:
            cause = self._last_error or "not opened"
            return DeviceHealth(self.name, False, "error" if self._last_error else "closed", cause, details)
        for box in self._boxes:
            try:
                box.ping()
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
