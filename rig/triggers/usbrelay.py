"""Trigger outputs on a USB relay / opto-coupler board driven by vendor control transfers (pyusb).

Why control transfers: they need no kernel driver, no interface claim and no endpoint beyond EP0, so the
board works through plain libusb on any host, and one transfer carries a whole channel mask — all
channels of a fire leave the host in one USB transaction and the board's firmware asserts them together.

The board's vendor requests (``bmRequestType`` 0x40 = vendor OUT to the device, 0xC0 = vendor IN):

=======  =====  ====================  =============================================================================
request  dir    name                  wValue / wIndex / data
=======  =====  ====================  =============================================================================
0x01     IN     ``GET_IDENTITY``      data (8 bytes): ``b"HB"``, firmware major, minor, channel count (u16 LE),
                                      protocol version, 0
0x02     IN     ``GET_STATUS``        data (8 bytes): flags (bit 0 firing, bit 1 a focus output on), last error
                                      code, fire count (u32 LE), 0, 0
0x10     OUT    ``SET_FOCUS``         data: focus mask, ``ceil(n/8)`` bytes, channel ``c`` = bit ``c % 8`` of byte
                                      ``c // 8``; replaces every focus output (1 = asserted)
0x11     OUT    ``FIRE``              wValue: pulse width in 100 µs units (1-65535); data: release mask (as above);
                                      each masked channel asserts after its delay (``SET_DELAYS``) for the pulse
0x12     OUT    ``SET_DELAYS``        data: ``n`` × u16 LE per-channel release delays in 10 µs units (0-655.35 ms)
=======  =====  ====================  =============================================================================

The board STALLs a malformed request (wrong length, unknown request, a pulse of 0); a power-up or USB
reset clears its delays and focus outputs.

Recovery: a USB reset (hub glitch, ESD, the board's watchdog) makes the device vanish and come back with
a new address; the open handle then fails with ``ENODEV``/``EIO``. The adapter then re-finds the board
once (polling ``usb.core.find`` for up to ``refind_wait_s``), restores its delays and focus state and
retries the operation once; if the board does not come back, or fails again, a :class:`TriggerError`
names the board and the cause.
"""

from __future__ import annotations

import errno
import logging
import struct
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

import usb.core
import usb.util

from rig.config import TriggerArgumentError, UnknownChannelError, UsbRelayConfig
from rig.errors import TriggerError
from rig.health import DeviceHealth
from rig.triggers.base import FireReport
from rig.triggers.gpio import sleep_until_ns

__all__ = [
    "REQ_FIRE",
    "REQ_GET_IDENTITY",
    "REQ_GET_STATUS",
    "REQ_SET_DELAYS",
    "REQ_SET_FOCUS",
    "VENDOR_IN",
    "VENDOR_OUT",
    "BoardIdentity",
    "UsbRelayTrigger",
    "channel_mask",
]

log = logging.getLogger(__name__)

VENDOR_OUT = 0x40  # host-to-device | vendor | device recipient
VENDOR_IN = 0xC0  # device-to-host | vendor | device recipient
REQ_GET_IDENTITY = 0x01
REQ_GET_STATUS = 0x02
REQ_SET_FOCUS = 0x10
REQ_FIRE = 0x11
REQ_SET_DELAYS = 0x12
IDENTITY_MAGIC = b"HB"
PULSE_UNIT_MS = 0.1
DELAY_UNIT_MS = 0.01
#: errno values meaning "the device is gone" (libusb NO_DEVICE -> ENODEV, IO on a vanished handle -> EIO)
_GONE = {errno.ENODEV, errno.EIO, errno.ENOENT, errno.ESHUTDOWN}
_REQ_NAMES = {REQ_GET_IDENTITY: "GET_IDENTITY", REQ_GET_STATUS: "GET_STATUS", REQ_SET_FOCUS: "SET_FOCUS",
              REQ_FIRE: "FIRE", REQ_SET_DELAYS: "SET_DELAYS"}

T = TypeVar("T")


def channel_mask(channels: Sequence[int], n_channels: int) -> bytes:
    """The board's channel bitmask: ``ceil(n/8)`` bytes, channel ``c`` at bit ``c % 8`` of byte ``c // 8``."""
    out = bytearray((n_channels + 7) // 8)
    for c in channels:
        out[c // 8] |= 1 << (c % 8)
    return bytes(out)


class BoardIdentity:
    """What ``GET_IDENTITY`` returns: firmware version, channel count, protocol version."""

    def __init__(self, data: bytes) -> None:
        if len(data) < 8 or data[:2] != IDENTITY_MAGIC:
            raise ValueError(f"not a hairbooth relay board identity: {bytes(data[:8])!r}")
        self.firmware = f"{data[2]}.{data[3]}"
        self.channels = struct.unpack_from("<H", data, 4)[0]
        self.protocol = data[6]

    def __repr__(self) -> str:
        return f"BoardIdentity(firmware={self.firmware!r}, channels={self.channels}, protocol={self.protocol})"


class _Gone(Exception):
    """Internal: the device handle is dead (USB reset or unplug); carries the cause."""


class UsbRelayTrigger:
    """A USB relay board as a trigger output (requests and recovery in the module docstring).

    Args:
        config: vendor/product ids, optional serial number, channels in use.
        backend: the pyusb backend (``None``: pyusb picks libusb); a simulated board passes its own.
        timeout_ms: per control transfer.
        refind_wait_s: how long to wait for the board to re-enumerate after it vanished.
        name: display name (default ``"usb relay board VVVV:PPPP[ SERIAL]"``).
    """

    def __init__(
        self,
        config: UsbRelayConfig,
        *,
        backend: Any = None,
        timeout_ms: int = 200,
        refind_wait_s: float = 1.0,
        name: str | None = None,
    ) -> None:
        self.config = config
        self.backend = backend
        self.timeout_ms = int(timeout_ms)
        self.refind_wait_s = float(refind_wait_s)
        ids = f"{config.vendor_id:04x}:{config.product_id:04x}"
        self.name = name or f"usb relay board {ids}" + (f" {config.serial}" if config.serial else "")
        self.channels: tuple[int, ...] = tuple(range(config.channels_per_board))
        self._dev: Any = None
        self.identity: BoardIdentity | None = None
        self._delays: bytes | None = None  # what the board holds (None: unknown)
        self._focus = bytes(0)
        self._focused: set[int] = set()
        self._last_error: str | None = None
        self._fire_count: int | None = None
        self.fires = 0
        self.recoveries = 0

    # -- lifecycle ------------------------------------------------------------------------------------------

    @property
    def opened(self) -> bool:
        return self._dev is not None

    def _fail(self, cause: str, exc: type[TriggerError] = TriggerError) -> TriggerError:
        self._last_error = cause
        return exc(f"{self.name}: {cause}")

    def _find(self) -> Any:
        want = self.config.serial

        def match(dev: Any) -> bool:
            if want is None:
                return True
            try:
                return dev.serial_number == want
            except (usb.core.USBError, ValueError):  # no string descriptors, or no access: not ours
                return False

        try:
            return usb.core.find(idVendor=self.config.vendor_id, idProduct=self.config.product_id, backend=self.backend,
                                 custom_match=match)
        except usb.core.NoBackendError as e:
            raise self._fail(f"no USB backend (libusb) available: {e}") from e
        except usb.core.USBError as e:
            raise self._fail(f"USB enumeration failed: {e}") from e

    def open(self) -> None:
        """Find the board, check its identity and channel count, clear focus and delays; idempotent."""
        if self.opened:
            return
        dev = self._find()
        if dev is None:
            raise self._fail("not found (unplugged, wrong ids/serial, or no permission on the USB device node)")
        self._attach(dev)
        self._last_error = None
        log.info("%s: %r at bus %s address %s", self.name, self.identity, getattr(dev, "bus", "?"),
                 getattr(dev, "address", "?"))

    def _attach(self, dev: Any) -> None:
        """Adopt ``dev`` as the board: identity, channel count, known state (all focus off, no delays)."""
        self._dev = dev
        try:
            ident = BoardIdentity(bytes(self._raw_in(REQ_GET_IDENTITY, 8)))
        except _Gone as e:
            self._dev = None
            raise self._fail(f"vanished while opening: {e}") from None
        except ValueError as e:
            self._dev = None
            raise self._fail(str(e)) from None
        if ident.channels < self.config.channels_per_board:
            self._dev = None
            raise self._fail(f"board has {ident.channels} channels, trigger.usb.channels_per_board is "
                             f"{self.config.channels_per_board}")
        self.identity = ident
        self._delays = None
        self._focus = bytes(channel_mask([], ident.channels))
        try:
            self._raw_out(REQ_SET_FOCUS, 0, self._focus)
            self._fire_count = self._status()[2]
        except _Gone as e:
            self._dev = None
            raise self._fail(f"vanished while opening: {e}") from None

    def close(self) -> None:
        """Release any held focus and free the device handle; idempotent."""
        if not self.opened:
            return
        if self._focused:
            try:
                self.focus(sorted(self._focused), False)
            except TriggerError as e:
                log.warning("%s: releasing focus on close failed: %s", self.name, e)
        self._dispose()

    def _dispose(self) -> None:
        if self._dev is not None:
            try:
                usb.util.dispose_resources(self._dev)
            except usb.core.USBError as e:
                log.debug("%s: disposing the old handle: %s", self.name, e)
        self._dev = None

    # -- transfers --------------------------------------------------------------------------------------------

    def _raw_in(self, request: int, length: int) -> Any:
        try:
            return self._dev.ctrl_transfer(VENDOR_IN, request, 0, 0, length, self.timeout_ms)
        except usb.core.USBError as e:
            raise self._classify(request, e) from e

    def _raw_out(self, request: int, value: int, data: bytes) -> int:
        try:
            return self._dev.ctrl_transfer(VENDOR_OUT, request, value, 0, data, self.timeout_ms)
        except usb.core.USBError as e:
            raise self._classify(request, e) from e

    def _classify(self, request: int, e: usb.core.USBError) -> Exception:
        name = _REQ_NAMES.get(request, hex(request))
        if e.errno in _GONE or getattr(e, "backend_error_code", None) == -4:  # LIBUSB_ERROR_NO_DEVICE
            return _Gone(f"{name}: {e.strerror or e}")
        if e.errno == errno.EPIPE:
            return self._fail(f"request {name} stalled (board rejected it)")
        if e.errno == errno.ETIMEDOUT or isinstance(e, usb.core.USBTimeoutError):
            return self._fail(f"request {name} timed out after {self.timeout_ms} ms")
        return self._fail(f"request {name} failed: {e.strerror or e}")

    def _status(self) -> tuple[int, int, int]:
        """``(flags, last error code, fire count)`` from ``GET_STATUS``."""
        data = bytes(self._raw_in(REQ_GET_STATUS, 8))
        if len(data) < 6:
            raise self._fail(f"GET_STATUS returned {len(data)} bytes, expected 8")
        return data[0], data[1], struct.unpack_from("<I", data, 2)[0]

    def _board_channels(self) -> int:
        """The channel count the board reports (board operations run after open(), which reads its identity)."""
        assert self.identity is not None
        return self.identity.channels

    def _run(self, op: Callable[[], T]) -> T:
        """Run ``op`` on the board; if the board vanished, re-find it once, restore its state, retry once."""
        self.open()
        try:
            return op()
        except _Gone as first:
            log.warning("%s: device gone (%s); re-finding it", self.name, first)
            self._dispose()
            deadline = time.monotonic() + self.refind_wait_s
            dev = self._find()
            while dev is None and time.monotonic() < deadline:
                time.sleep(0.02)
                dev = self._find()
            if dev is None:
                raise self._fail(f"device gone ({first}) and not found again within {self.refind_wait_s:g} s") from None
            focused = sorted(self._focused)
            try:
                self._attach(dev)
                if focused:
                    self._focus = channel_mask(focused, self._board_channels())
                    self._raw_out(REQ_SET_FOCUS, 0, self._focus)
                self.recoveries += 1
                return op()
            except _Gone as second:
                self._dispose()
                raise self._fail(f"device gone again right after re-finding it ({second})") from None

    # -- focus and fire -------------------------------------------------------------------------------------

    def _check_channels(self, channels: Sequence[int]) -> tuple[int, ...]:
        chans = tuple(dict.fromkeys(int(c) for c in channels))
        bad = [c for c in chans if not 0 <= c < self.config.channels_per_board]
        if bad:
            n = self.config.channels_per_board
            raise UnknownChannelError(f"{self.name}: channel(s) {bad} beyond the board's {n} channels")
        return chans

    def focus(self, channels: Sequence[int], on: bool) -> None:
        """Assert or release focus of ``channels`` with one ``SET_FOCUS`` (the whole focus mask)."""
        chans = self._check_channels(channels)
        new = set(self._focused)
        if on:
            new.update(chans)
        else:
            new.difference_update(chans)

        def op() -> None:
            mask = channel_mask(sorted(new), self._board_channels())
            self._raw_out(REQ_SET_FOCUS, 0, mask)
            self._focus = mask

        self._run(op)
        self._focused = new
        self._last_error = None

    def fire(self, channels: Sequence[int], *, pulse_ms: float, delays_ms: Mapping[int, float] | None = None) -> FireReport:
        """Fire ``channels`` with one ``FIRE`` (after ``SET_DELAYS`` if the delays changed); blocks until done."""
        chans = self._check_channels(channels)
        if not chans:
            raise TriggerArgumentError(f"{self.name}: fire needs at least one channel")
        width = round(pulse_ms / PULSE_UNIT_MS)
        if not 1 <= width <= 0xFFFF:
            raise TriggerArgumentError(f"{self.name}: pulse_ms must be in [0.1, 6553.5], got {pulse_ms}")
        delays_ms = delays_ms or {}
        units = {c: round(float(delays_ms.get(c, 0.0)) / DELAY_UNIT_MS) for c in chans}
        if any(not 0 <= u <= 0xFFFF for u in units.values()):
            raise TriggerArgumentError(f"{self.name}: delays_ms must be in [0, 655.35], got {dict(delays_ms)}")
        stamp: list[int] = []

        def op() -> None:
            n = self._board_channels()
            table = struct.pack(f"<{n}H", *(units.get(c, 0) for c in range(n)))
            if self._delays != table:
                self._raw_out(REQ_SET_DELAYS, 0, table)
                self._delays = table
            t0 = time.monotonic_ns()
            self._raw_out(REQ_FIRE, width, channel_mask(chans, n))
            stamp[:] = [(t0 + time.monotonic_ns()) // 2]

        self._run(op)
        pulse_ns = round(width * PULSE_UNIT_MS * 1e6)
        asserted = {c: stamp[0] + round(units[c] * DELAY_UNIT_MS * 1e6) for c in chans}
        released = {c: t + pulse_ns for c, t in asserted.items()}
        sleep_until_ns(max(released.values()))
        before = self._fire_count
        try:
            _, err, count = self._status()
        except _Gone as e:
            raise self._fail(f"vanished right after firing ({e}); the cameras may have fired") from None
        self._fire_count = count
        if before is not None and count != before + 1:
            raise self._fail(f"fire count went from {before} to {count} (board reset during the pulse?)")
        if err:
            raise self._fail(f"board reports error code {err} after FIRE")
        self.fires += 1
        self._last_error = None
        return FireReport(channels=chans, asserted_ns=asserted, released_ns=released)

    # -- health ---------------------------------------------------------------------------------------------

    def health(self) -> DeviceHealth:
        """Reads ``GET_STATUS`` when open (cheap: one control transfer)."""
        details: dict[str, Any] = {
            "opened": self.opened,
            "vendor_id": self.config.vendor_id,
            "product_id": self.config.product_id,
            "serial": self.config.serial,
            "firmware": self.identity.firmware if self.identity else None,
            "board_channels": self.identity.channels if self.identity else None,
            "fires": self.fires,
            "recoveries": self.recoveries,
            "focused": sorted(self._focused),
            "last_error": self._last_error,
        }
        if not self.opened:
            cause = self._last_error or "not opened"
            return DeviceHealth(self.name, False, "error" if self._last_error else "closed", cause, details)
        try:
            flags, err, count = self._status()
        except _Gone as e:
            return DeviceHealth(self.name, False, "missing", f"device gone ({e})", details)
        except TriggerError as e:
            return DeviceHealth(self.name, False, "error", str(e).removeprefix(f"{self.name}: "), details)
        details.update(flags=flags, error_code=err, board_fire_count=count)
        if err:
            return DeviceHealth(self.name, False, "error", f"board error code {err}", details)
        return DeviceHealth(self.name, True, "ready", None, details)

    def __enter__(self) -> UsbRelayTrigger:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
