"""Trigger outputs on stock HID USB relay boards ("USBRelay1/2/4/8", V-USB firmware, 16c0:05df), over pyusb.

The boards' protocol, as the open host tools (``usbrelay``) and firmwares that re-implement it document it:
the board is a HID device with one 8-byte feature report, reached by class control transfers on EP0
to interface 0:

============  ======================================  ===================================================
transfer      setup (bmRequestType, bRequest, wValue)  data (8 bytes)
============  ======================================  ===================================================
SET_REPORT    0x21, 0x09, 0x0300 (feature, report 0)   ``FF n`` close relay ``n`` (from 1), ``FD n`` open it,
                                                       ``FE`` close all, ``FC`` open all (rest zero)
GET_REPORT    0xA1, 0x01, 0x0300                       reply: serial (5 ASCII bytes), 0, 0, relay state
                                                       (bit ``n - 1`` set: relay ``n`` closed)
============  ======================================  ===================================================

Warts a booth has to live with, and what this adapter does about them:

* the product string (``USBRelay2``) is the only statement of the relay count, and the board's serial is
  in the feature report, not in a USB serial-number descriptor (there is none): :meth:`UsbRelayTrigger.open`
  reads the report of every 16c0:05df device whose product is ``USBRelay<n>`` (the ids are V-USB's shared
  ones, other gadgets use them too) and picks its boards by ``trigger.usb.serials``;
* the kernel's ``usbhid`` driver holds interface 0: the adapter detaches it and claims the interface (a
  board that is not ours gets its driver back);
* a relay number the board does not have is acknowledged and ignored: after every round of switching the
  adapter reads the state back and a relay that did not switch is an error naming board and relay;
* one report switches one relay (or all of them): channels of one board close one transfer after another
  (about 1 ms each on a low-speed device); a round that closes or opens every relay of a board uses the
  all-relays command. Each channel's ``asserted_ns`` is the host time of its own transfer (mid-point).

There is no half-press: one relay is one camera's remote contact with focus and shutter wired together
(:meth:`UsbRelayTrigger.focus` does nothing). Global channel ``c`` is relay ``c % channels_per_board + 1``
of board ``serials[c // channels_per_board]``.

Recovery: a USB reset makes a board vanish and come back at a new address (relays open, ``usbhid`` bound
again); the open handle then fails with ``ENODEV``/``EIO``. The adapter re-finds that board by serial once
(polling for up to ``refind_wait_s``), takes its state as it reads back and retries the transfer once; a
board that does not come back is a :class:`TriggerError` naming it and the cause.
"""

from __future__ import annotations

import errno
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

import usb.core
import usb.util

from rig.config import UnknownChannelError, UsbRelayConfig
from rig.errors import TriggerError
from rig.health import DeviceHealth
from rig.triggers.base import FireReport, fire_delays, switch_rounds
from rig.triggers.gpio import sleep_until_ns

__all__ = [
    "CMD_ALL_OFF",
    "CMD_ALL_ON",
    "CMD_OFF",
    "CMD_ON",
    "HID_GET_REPORT",
    "HID_SET_REPORT",
    "REPORT_FEATURE",
    "UsbRelayTrigger",
    "relay_report",
]

log = logging.getLogger(__name__)

CLASS_OUT_INTERFACE = 0x21  # host-to-device | class | interface recipient
CLASS_IN_INTERFACE = 0xA1  # device-to-host | class | interface recipient
HID_GET_REPORT = 0x01
HID_SET_REPORT = 0x09
REPORT_FEATURE = 0x0300  # wValue: report type 3 (feature) << 8 | report id 0
CMD_ON, CMD_OFF, CMD_ALL_ON, CMD_ALL_OFF = 0xFF, 0xFD, 0xFE, 0xFC
PRODUCT_PREFIX = "USBRelay"
#: errno values meaning "the device is gone" (libusb NO_DEVICE -> ENODEV, IO on a vanished handle -> EIO)
_GONE = {errno.ENODEV, errno.EIO, errno.ENOENT, errno.ESHUTDOWN}

T = TypeVar("T")


def relay_report(cmd: int, relay: int = 0) -> bytes:
    """The 8-byte feature report of a command (``CMD_ON``/``CMD_OFF`` take a relay number from 1)."""
    return bytes((cmd, relay, 0, 0, 0, 0, 0, 0))


class _Gone(Exception):
    """Internal: the device handle is dead (USB reset or unplug); carries the cause."""


@dataclass
class _Board:
    """One board of the trigger: the serial it was configured by (None: the only one), its device, its state."""

    index: int
    want: str | None
    dev: Any = None
    serial: str | None = None
    relays: int = 0
    state: int = 0  # what the board holds, bit n-1 = relay n closed
    transfers: int = 0
    stamps: list[int] = field(default_factory=list)

    @property
    def label(self) -> str:
        return f"board {self.serial or self.want or self.index}"


class UsbRelayTrigger:
    """Stock HID USB relay boards as one trigger output (protocol, warts and recovery in the module docstring).

    Args:
        config: ids, board serials in channel order, relays used per board.
        backend: the pyusb backend (``None``: pyusb picks libusb); a simulated bus passes its own.
        timeout_ms: per control transfer.
        refind_wait_s: how long to wait for a board to re-enumerate after it vanished.
        name: display name (default ``"usb relay boards VVVV:PPPP"``).
    """

    def __init__(self, config: UsbRelayConfig, *, backend: Any = None, timeout_ms: int = 200,
                 refind_wait_s: float = 1.0, name: str | None = None) -> None:
        self.config = config
        self.backend = backend
        self.timeout_ms = int(timeout_ms)
        self.refind_wait_s = float(refind_wait_s)
        self.name = name or f"usb relay boards {config.vendor_id:04x}:{config.product_id:04x}"
        self.channels: tuple[int, ...] = tuple(range(config.n_channels))
        wants: Sequence[str | None] = config.serials or (None,)
        self._boards = [_Board(i, w) for i, w in enumerate(wants)]
        self._opened = False
        self._last_error: str | None = None
        self.fires = 0
        self.recoveries = 0

    # -- lifecycle ------------------------------------------------------------------------------------------

    @property
    def opened(self) -> bool:
        return self._opened

    def _fail(self, cause: str) -> TriggerError:
        self._last_error = cause
        return TriggerError(f"{self.name}: {cause}")

    def _scan(self) -> dict[str, tuple[Any, int]]:
        """``{serial: (device, relays)}`` of every stock relay board plugged in but not held by this trigger (each
        claimed, ``usbhid`` detached)."""
        try:
            devs = list(usb.core.find(find_all=True, idVendor=self.config.vendor_id, idProduct=self.config.product_id,
                                      backend=self.backend))
        except usb.core.NoBackendError as e:
            raise self._fail(f"no USB backend (libusb) available: {e}") from e
        except usb.core.USBError as e:
            raise self._fail(f"USB enumeration failed: {e}") from e
        found: dict[str, tuple[Any, int]] = {}
        held = {(b.dev.bus, b.dev.address) for b in self._boards if b.dev is not None}
        for dev in devs:
            if (dev.bus, dev.address) in held:
                continue
            try:
                product = dev.product or ""
            except (usb.core.USBError, ValueError) as e:  # no access to the node, or gone
                log.debug("%s: skipping %s: %s", self.name, dev, e)
                continue
            relays = _relay_count(product)
            if relays is None:
                continue  # another V-USB gadget on the shared ids
            try:
                self._claim(dev)
                serial = _report_serial(self._get_report(dev))
            except (_Gone, TriggerError, usb.core.USBError) as e:
                log.warning("%s: cannot read the %s at bus %s address %s: %s", self.name, product,
                            getattr(dev, "bus", "?"), getattr(dev, "address", "?"), e)
                _dispose(dev)
                continue
            found[serial] = (dev, relays)
        return found

    def _claim(self, dev: Any) -> None:
        try:
            if dev.is_kernel_driver_active(0):
                dev.detach_kernel_driver(0)
        except NotImplementedError:  # a platform without kernel drivers to detach
            pass
        usb.util.claim_interface(dev, 0)

    def open(self) -> None:
        """Find the boards by serial, check their relay counts, open every relay; idempotent."""
        if self._opened:
            return
        found = self._scan()
        n = self.config.channels_per_board
        try:
            if self.config.serials is None:
                if not found:
                    raise self._fail("no USBRelay board found (unplugged, wrong ids, or no permission on the USB "
                                     "device node)")
                if len(found) > 1:
                    raise self._fail(f"{len(found)} boards found ({', '.join(sorted(found))}): name the one(s) to use "
                                     f"in trigger.usb.serials")
                self._boards[0].want = next(iter(found))
            missing = [b.want for b in self._boards if b.want not in found]
            if missing:
                raise self._fail(f"board(s) {missing} not found (found: {', '.join(sorted(found)) or 'none'})")
            for b in self._boards:
                assert b.want is not None
                b.dev, b.relays = found.pop(b.want)
                b.serial = b.want
                if b.relays < n:
                    raise self._fail(f"{b.label} is a {PRODUCT_PREFIX}{b.relays} ({b.relays} relays), "
                                     f"trigger.usb.channels_per_board is {n}")
            for b in self._boards:
                self._switch(b, relay_report(CMD_ALL_OFF))
                self._verify(b)
        except TriggerError:
            for b in self._boards:
                _dispose(b.dev)
                b.dev = None
            raise
        finally:
            for dev, _ in found.values():  # not ours: give it back to usbhid
                _release(dev)
        self._opened = True
        self._last_error = None
        log.info("%s: %d board(s) %s, %d relays", self.name, len(self._boards), [b.serial for b in self._boards],
                 len(self.channels))

    def close(self) -> None:
        """Open every relay and release the boards; idempotent."""
        if not self._opened:
            return
        for b in self._boards:
            try:
                self._switch(b, relay_report(CMD_ALL_OFF))
            except TriggerError as e:
                log.warning("%s: could not open the relays of %s before closing: %s", self.name, b.label, e)
            _release(b.dev)
            b.dev = None
        self._opened = False

    def _let_go(self) -> None:
        """Drop every board's handle (after a board was lost): the trigger counts as closed."""
        for b in self._boards:
            _release(b.dev)
            b.dev = None
        self._opened = False

    # -- transfers --------------------------------------------------------------------------------------------

    def _get_report(self, dev: Any) -> bytes:
        try:
            return bytes(dev.ctrl_transfer(CLASS_IN_INTERFACE, HID_GET_REPORT, REPORT_FEATURE, 0, 8, self.timeout_ms))
        except usb.core.USBError as e:
            raise self._classify("GET_REPORT", e) from e

    def _classify(self, what: str, e: usb.core.USBError) -> Exception:
        if e.errno in _GONE or getattr(e, "backend_error_code", None) == -4:  # LIBUSB_ERROR_NO_DEVICE
            return _Gone(f"{what}: {e.strerror or e}")
        if e.errno == errno.EPIPE:
            return self._fail(f"{what} stalled (the board rejected it)")
        if e.errno == errno.EBUSY:
            return self._fail(f"{what}: interface 0 is busy (another program or the usbhid driver holds it)")
        if e.errno == errno.ETIMEDOUT or isinstance(e, usb.core.USBTimeoutError):
            return self._fail(f"{what} timed out after {self.timeout_ms} ms")
        return self._fail(f"{what} failed: {e.strerror or e}")

    def _on_board(self, b: _Board, what: str, op: Callable[[], T]) -> T:
        """Run ``op`` on board ``b``; if the board vanished, re-find it by serial once, adopt its state, retry once."""
        try:
            return op()
        except _Gone as first:
            log.warning("%s: %s gone (%s); re-finding it", self.name, b.label, first)
            _dispose(b.dev)
            b.dev = None
            deadline = time.monotonic() + self.refind_wait_s
            while True:
                found = self._scan()
                hit = found.pop(b.serial or "", None)
                for dev, _ in found.values():
                    _release(dev)
                if hit is not None or time.monotonic() >= deadline:
                    break
                time.sleep(0.02)
            if hit is None:
                self._let_go()  # the next operation opens the boards afresh
                raise self._fail(f"{b.label} gone ({first}) and not found again within {self.refind_wait_s:g} s") from None
            b.dev = hit[0]
            try:
                b.state = self._get_report(b.dev)[7]
                self.recoveries += 1
                return op()
            except _Gone as second:
                self._let_go()
                raise self._fail(f"{b.label} gone again right after re-finding it ({second}) during {what}") from None

    def _switch(self, b: _Board, report: bytes) -> int:
        """Send one feature report to ``b`` and note the state it leaves (from the state the board had, as read
        back after a recovery); returns the host time of the transfer's mid-point (monotonic ns)."""
        def op() -> int:
            t0 = time.monotonic_ns()
            try:
                b.dev.ctrl_transfer(CLASS_OUT_INTERFACE, HID_SET_REPORT, REPORT_FEATURE, 0, report, self.timeout_ms)
            except usb.core.USBError as e:
                raise self._classify(f"SET_REPORT {report[:2].hex(' ')} to {b.label}", e) from e
            return (t0 + time.monotonic_ns()) // 2

        t = self._on_board(b, "SET_REPORT", op)
        b.state = _after(b.state, report, b.relays)
        b.transfers += 1
        return t

    def _verify(self, b: _Board) -> None:
        """Read ``b``'s report back: the serial and every relay must be as the adapter switched them."""
        data = self._on_board(b, "GET_REPORT", lambda: self._get_report(b.dev))
        if len(data) < 8:
            raise self._fail(f"{b.label}: the feature report has {len(data)} bytes, expected 8")
        if _report_serial(data) != b.serial:
            raise self._fail(f"{b.label}: the report names serial {_report_serial(data)!r}")
        wrong = [k for k in range(1, 9) if (data[7] ^ b.state) >> (k - 1) & 1]
        if wrong:
            how = ", ".join(f"relay {k} {'closed' if data[7] >> (k - 1) & 1 else 'open'}" for k in wrong)
            raise self._fail(f"{b.label}: {how} against what was sent (a relay the board does not have? its product "
                             f"string says {b.relays})")

    # -- focus and fire -------------------------------------------------------------------------------------

    def _where(self, channel: int) -> tuple[_Board, int]:
        """The board of a channel and its relay number (from 1)."""
        n = self.config.channels_per_board
        return self._boards[channel // n], channel % n + 1

    def _check_channels(self, channels: Sequence[int]) -> tuple[int, ...]:
        chans = tuple(dict.fromkeys(int(c) for c in channels))
        bad = [c for c in chans if not 0 <= c < self.config.n_channels]
        if bad:
            raise UnknownChannelError(f"{self.name}: channel(s) {bad} beyond the {self.config.n_channels} relays")
        return chans

    def focus(self, channels: Sequence[int], on: bool) -> None:
        """Nothing to do: a relay board has one contact per camera (focus and shutter wired together)."""
        self._check_channels(channels)

    def fire(self, channels: Sequence[int], *, pulse_ms: float, delays_ms: Mapping[int, float] | None = None) -> FireReport:
        """Close the relays of ``channels`` for ``pulse_ms`` (each after its delay), checking every round by reading
        the boards back; blocks until all are open again."""
        chans = self._check_channels(channels)
        delays = fire_delays(self.name, chans, pulse_ms, delays_ms)
        self.open()
        rounds = switch_rounds(delays, pulse_ms)
        asserted: dict[int, int] = {}
        released: dict[int, int] = {}
        t0 = time.monotonic_ns()
        try:
            for t in sorted(rounds):
                sleep_until_ns(t0 + t)
                per_board: dict[int, list[tuple[int, int, bool]]] = {}
                for c, on in rounds[t]:
                    b, relay = self._where(c)
                    per_board.setdefault(b.index, []).append((c, relay, on))
                for bi, items in sorted(per_board.items()):
                    self._round(self._boards[bi], items, asserted, released)
                for bi in sorted(per_board):
                    self._verify(self._boards[bi])
        except BaseException:
            self._emergency_open()
            raise
        self.fires += 1
        self._last_error = None
        return FireReport(channels=chans, asserted_ns=asserted, released_ns=released)

    def _round(self, b: _Board, items: list[tuple[int, int, bool]], asserted: dict[int, int],
               released: dict[int, int]) -> None:
        """Switch one board's relays of one round: one report per relay, or one for all of them."""
        everything = (1 << b.relays) - 1
        close = {relay for _, relay, on in items if on}
        opening = {relay for _, relay, on in items if not on}
        state = b.state
        for k in close:
            state |= 1 << (k - 1)
        for k in opening:
            state &= ~(1 << (k - 1))
        stamps: dict[int, int] = {}
        if close and state == everything and len(close) > 1:
            t = self._switch(b, relay_report(CMD_ALL_ON))
            stamps.update(dict.fromkeys(close, t))
        elif opening and state == 0 and len(opening) > 1 and not close:
            t = self._switch(b, relay_report(CMD_ALL_OFF))
            stamps.update(dict.fromkeys(opening, t))
        else:
            for _, relay, on in items:
                stamps[relay] = self._switch(b, relay_report(CMD_ON if on else CMD_OFF, relay))
        for c, relay, on in items:
            (asserted if on else released)[c] = stamps[relay]

    def _emergency_open(self) -> None:
        for b in self._boards:
            if b.dev is None:
                continue
            try:
                self._switch(b, relay_report(CMD_ALL_OFF))
            except (TriggerError, _Gone) as e:  # already failing; report the original error
                log.error("%s: could not open the relays of %s after a failure: %s", self.name, b.label, e)

    # -- health ---------------------------------------------------------------------------------------------

    def health(self) -> DeviceHealth:
        """Reads every board's report back when open (one control transfer per board)."""
        details: dict[str, Any] = {
            "opened": self._opened,
            "vendor_id": self.config.vendor_id,
            "product_id": self.config.product_id,
            "serials": [b.serial or b.want for b in self._boards],
            "board_relays": [b.relays or None for b in self._boards],
            "relays": len(self.channels),
            "fires": self.fires,
            "recoveries": self.recoveries,
            "last_error": self._last_error,
        }
        if not self._opened:
            cause = self._last_error or "not opened"
            return DeviceHealth(self.name, False, "error" if self._last_error else "closed", cause, details)
        try:
            for b in self._boards:
                self._verify(b)
        except TriggerError as e:
            state = "missing" if "not found again" in str(e) else "error"
            return DeviceHealth(self.name, False, state, str(e).removeprefix(f"{self.name}: "), details)
        details["last_error"] = None
        return DeviceHealth(self.name, True, "ready", None, details)

    def __enter__(self) -> UsbRelayTrigger:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _after(state: int, report: bytes, relays: int) -> int:
    """The relay state a board of ``relays`` relays holds after ``report`` (as the command is documented: a relay
    number it does not have changes nothing — :meth:`UsbRelayTrigger._verify` then finds the relay not switched)."""
    cmd, k = report[0], report[1]
    if cmd == CMD_ALL_ON:
        return (1 << relays) - 1
    if cmd == CMD_ALL_OFF:
        return 0
    bit = 1 << (k - 1) if 1 <= k <= 8 else 0
    return state | bit if cmd == CMD_ON else state & ~bit


def _relay_count(product: str) -> int | None:
    """The relay count a stock board's product string states (``"USBRelay2"`` -> 2), or None if it is not one."""
    rest = product.removeprefix(PRODUCT_PREFIX)
    return int(rest) if rest != product and rest.isdigit() and 1 <= int(rest) <= 8 else None


def _report_serial(data: bytes) -> str:
    return bytes(data[:5]).rstrip(b"\0").decode("ascii", errors="replace")


def _dispose(dev: Any) -> None:
    if dev is None:
        return
    try:
        usb.util.dispose_resources(dev)
    except usb.core.USBError as e:
        log.debug("disposing a relay board's handle: %s", e)


def _release(dev: Any) -> None:
    """Release interface 0 and give it back to ``usbhid`` (best effort), then free the handle."""
    if dev is None:
        return
    try:
        usb.util.release_interface(dev, 0)
        dev.attach_kernel_driver(0)
    except (usb.core.USBError, NotImplementedError) as e:
        log.debug("returning a relay board to usbhid: %s", e)
    _dispose(dev)
