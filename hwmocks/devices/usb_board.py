"""Stock HID USB relay boards ("USBRelay2", V-USB firmware, 16c0:05df) as a pyusb backend, so
:class:`rig.triggers.usbrelay.UsbRelayTrigger` runs its real pyusb code path over them.

What a stock board is, as its published protocol (and the open firmwares that re-implement it) says:

* descriptors: USB 1.1 low speed, ``idVendor`` 0x16c0 / ``idProduct`` 0x05df (V-USB's shared HID ids),
  manufacturer ``"www.dcttech.com"``, product ``"USBRelay<n>"`` — the only place the relay count ``n``
  (1, 2, 4, 8) is written — and **no serial-number string** (``iSerialNumber`` = 0); one HID interface
  with one interrupt-IN endpoint (unused) and an 8-byte feature report;
* the kernel's ``usbhid`` driver is bound to interface 0 until it is detached; while it is, claiming the
  interface fails with ``EBUSY`` (and pyusb claims it for every interface-recipient control transfer);
* ``SET_REPORT`` (``bmRequestType`` 0x21, ``bRequest`` 0x09, ``wValue`` 0x03xx: a feature report) with
  8 data bytes: ``FF n`` closes relay ``n`` (relays numbered from 1), ``FD n`` opens it, ``FE`` closes all,
  ``FC`` opens all, ``FA`` + 5 bytes writes the serial; a relay number the board does not have is **silently
  ignored** (acknowledged, nothing switches); an unknown command STALLs;
* ``GET_REPORT`` (0xA1, 0x01, ``wValue`` 0x03xx) returns 8 bytes: the 5 serial characters, two zero
  bytes, then the relay state (bit ``k - 1`` = relay ``k`` closed);
* power-up (and a USB reset): every relay open, ``usbhid`` bound again.

:class:`HidRelayBoard` is one board's firmware state; :class:`UsbRelayBus` is the pyusb backend (an
:class:`usb.backend.IBackend`) enumerating the boards that are plugged in. A control transfer takes
``transfer_ms`` (a low-speed device's control transfer spans USB frames). :meth:`HidRelayBoard.reset`
makes a board vanish for ``gone_s`` (open handles fail with ``ENODEV``) and come back at a new address;
:meth:`~HidRelayBoard.unplug` / :meth:`~HidRelayBoard.plug` remove and return it.

``on_release(channels, monotonic_ns)`` is called when relays close, with their global channels (relay ``k``
of a board at ``channel_offset`` is channel ``channel_offset + k - 1``); :attr:`HidRelayBoard.switches`
records every relay change.
"""

from __future__ import annotations

import array
import errno
import logging
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import usb.backend
import usb.core
import usb.util

from hwmocks.errors import MockError

__all__ = ["HidRelayBoard", "SimSwitch", "UsbRelayBus"]

log = logging.getLogger(__name__)

# the stock board's numbers (the contract lives in rig.triggers.usbrelay's docstring; repeated, not imported,
# so the simulator is an independent implementation of the same document)
_GET_DESCRIPTOR = 0x06
_HID_GET_REPORT, _HID_SET_REPORT = 0x01, 0x09
_FEATURE = 0x03
_CMD_ON, _CMD_OFF, _CMD_ALL_ON, _CMD_ALL_OFF, _CMD_SET_SERIAL = 0xFF, 0xFD, 0xFE, 0xFC, 0xFA
_DESC_DEVICE, _DESC_CONFIG, _DESC_STRING = 1, 2, 3
_RELAY_COUNTS = (1, 2, 4, 8)


@dataclass(frozen=True)
class SimSwitch:
    """One relay change a board made: its serial, relay (from 1), closed or opened, when (monotonic ns)."""

    serial: str
    relay: int
    closed: bool
    t_ns: int


class _Desc:
    """A descriptor record: pyusb reads its fields as attributes."""

    def __init__(self, **fields: object) -> None:
        self.__dict__.update(fields)


@dataclass(frozen=True)
class _DevId:
    board: int
    generation: int


@dataclass(frozen=True)
class _Handle:
    board: int
    generation: int


def _stall(what: str) -> usb.core.USBError:
    return usb.core.USBError(f"Pipe error ({what})", -9, errno.EPIPE)


def _no_device() -> usb.core.USBError:
    return usb.core.USBError("No such device (it may have been disconnected)", -4, errno.ENODEV)


def _busy() -> usb.core.USBError:
    return usb.core.USBError("Resource busy (interface 0 is held by the usbhid kernel driver)", -6, errno.EBUSY)


class HidRelayBoard:
    """One stock board (see the module docstring).

    Args:
        serial: the 5 characters of its feature report (``"UNSET"`` on a fresh board).
        relays: how many relays it has (1, 2, 4 or 8).
        product: the product string (default ``"USBRelay<relays>"``; a board may claim more relays than it has).
        channel_offset: the global channel of relay 1 (for ``on_release``).
        bus, address: where it enumerates (the address grows by one at every re-enumeration).
        gone_s: how long a :meth:`reset` keeps it away.
    """

    def __init__(self, serial: str = "UNSET", *, relays: int = 8, product: str | None = None, channel_offset: int = 0,
                 bus: int = 1, address: int = 7, gone_s: float = 0.05) -> None:
        if relays not in _RELAY_COUNTS:
            raise MockError(f"a stock USB relay board has 1, 2, 4 or 8 relays, got {relays}")
        if not 1 <= len(serial) <= 5:
            raise MockError(f"a board serial is 1-5 characters, got {serial!r}")
        self.serial = serial
        self.relays = relays
        self.product = product or f"USBRelay{relays}"
        self.channel_offset = channel_offset
        self.bus = bus
        self.address = address
        self.gone_s = float(gone_s)
        self.generation = 0
        self._gone_until = 0.0
        self._plugged = True
        self.switches: list[SimSwitch] = []
        self.requests: list[tuple[int, int, int, bytes]] = []  # (bmRequestType, bRequest, wValue, data out)
        self._power_up()

    def _power_up(self) -> None:
        self.state = 0
        self.kernel_driver = True  # usbhid binds to a HID interface as soon as the board enumerates
        self.claimed = False

    @property
    def closed_relays(self) -> list[int]:
        """The relays (from 1) closed now."""
        return [k for k in range(1, self.relays + 1) if self.state >> (k - 1) & 1]

    # -- fault injection ------------------------------------------------------------------------------------

    def reset(self, gone_s: float | None = None) -> None:
        """A USB reset: gone for ``gone_s`` (default :attr:`gone_s`), then back at a new address, relays open."""
        self.generation += 1
        self._gone_until = time.monotonic() + (self.gone_s if gone_s is None else gone_s)
        self.address = self.address % 127 + 1
        self._power_up()
        log.info("usb relay board %s: reset (back at address %d)", self.serial, self.address)

    def unplug(self) -> None:
        self.generation += 1
        self._plugged = False
        self._power_up()

    def plug(self) -> None:
        self._plugged = True
        self.address = self.address % 127 + 1
        self._power_up()

    @property
    def present(self) -> bool:
        return self._plugged and time.monotonic() >= self._gone_until

    # -- firmware -------------------------------------------------------------------------------------------

    def report(self) -> bytes:
        """The 8-byte feature report: serial (5 bytes, NUL-padded), 0, 0, relay state."""
        return self.serial.encode("ascii").ljust(5, b"\0") + bytes((0, 0, self.state))

    def set_report(self, data: bytes, t_ns: int) -> list[int]:
        """Execute one feature report; returns the relays (from 1) it closed."""
        if not data:
            raise _stall("empty feature report")
        cmd = data[0]
        before = self.state
        if cmd == _CMD_ALL_ON:
            self.state = (1 << self.relays) - 1
        elif cmd == _CMD_ALL_OFF:
            self.state = 0
        elif cmd in (_CMD_ON, _CMD_OFF):
            if len(data) < 2:
                raise _stall("relay command without a relay number")
            k = data[1]
            if 1 <= k <= self.relays:  # any other number: acknowledged, nothing switches (the stock firmware)
                bit = 1 << (k - 1)
                self.state = self.state | bit if cmd == _CMD_ON else self.state & ~bit
        elif cmd == _CMD_SET_SERIAL:
            if len(data) < 6:
                raise _stall("serial command without 5 characters")
            self.serial = bytes(data[1:6]).rstrip(b"\0").decode("ascii", errors="replace")
        else:
            raise _stall(f"unknown command {cmd:#04x}")
        changed = before ^ self.state
        closed = []
        for k in range(1, self.relays + 1):
            if changed >> (k - 1) & 1:
                on = bool(self.state >> (k - 1) & 1)
                self.switches.append(SimSwitch(self.serial, k, on, t_ns))
                if on:
                    closed.append(k)
        return closed


class UsbRelayBus(usb.backend.IBackend):
    """The pyusb backend enumerating ``boards`` (those plugged in), answering their control transfers.

    Args:
        boards: the boards, or a board count: that many 8-relay boards ``HB001``, ``HB002``, … on
            consecutive channels.
        transfer_ms: how long one control transfer takes.
        on_release: ``(channels, monotonic_ns)`` called when relays close.
    """

    def __init__(self, boards: Sequence[HidRelayBoard] | int = 1, *, relays: int = 8, transfer_ms: float = 1.0,
                 on_release: Callable[[tuple[int, ...], int], None] | None = None) -> None:
        super().__init__()
        if isinstance(boards, int):
            boards = [HidRelayBoard(f"HB{i + 1:03d}", relays=relays, channel_offset=i * relays, address=7 + i)
                      for i in range(boards)]
        if not boards:
            raise MockError("a USB relay bus needs at least one board")
        self.boards = tuple(boards)
        self.transfer_ms = float(transfer_ms)
        self.on_release = on_release
        self._lock = threading.RLock()

    def board(self, serial: str) -> HidRelayBoard:
        """The board with that serial."""
        for b in self.boards:
            if b.serial == serial:
                return b
        raise MockError(f"no board {serial!r} (boards: {', '.join(b.serial for b in self.boards)})")

    # -- IBackend: enumeration and descriptors ----------------------------------------------------------------

    def enumerate_devices(self) -> list[_DevId]:
        with self._lock:
            return [_DevId(i, b.generation) for i, b in enumerate(self.boards) if b.present]

    def _live(self, dev: _DevId | _Handle) -> HidRelayBoard:
        b = self.boards[dev.board]
        if not b.present or dev.generation != b.generation:
            raise _no_device()
        return b

    def get_device_descriptor(self, dev: _DevId) -> _Desc:
        b = self.boards[dev.board]
        return _Desc(
            bLength=18, bDescriptorType=_DESC_DEVICE, bcdUSB=0x0110, bDeviceClass=0, bDeviceSubClass=0,
            bDeviceProtocol=0, bMaxPacketSize0=8, idVendor=0x16C0, idProduct=0x05DF, bcdDevice=0x0100,
            iManufacturer=1, iProduct=2, iSerialNumber=0, bNumConfigurations=1, address=b.address, bus=b.bus,
            port_number=dev.board + 1, port_numbers=(dev.board + 1,), speed=usb.util.SPEED_LOW,
        )

    def get_configuration_descriptor(self, dev: _DevId, config: int) -> _Desc:
        if config != 0:
            raise IndexError("configuration index out of range")
        return _Desc(bLength=9, bDescriptorType=_DESC_CONFIG, wTotalLength=34, bNumInterfaces=1, bConfigurationValue=1,
                     iConfiguration=0, bmAttributes=0x80, bMaxPower=50, extra_descriptors=[])

    def get_interface_descriptor(self, dev: _DevId, intf: int, alt: int, config: int) -> _Desc:
        if (intf, alt, config) != (0, 0, 0):
            raise IndexError("interface index out of range")
        hid = [9, 0x21, 0x01, 0x01, 0, 1, 0x22, 22, 0]  # HID 1.01, one report descriptor of 22 bytes
        return _Desc(bLength=9, bDescriptorType=4, bInterfaceNumber=0, bAlternateSetting=0, bNumEndpoints=1,
                     bInterfaceClass=3, bInterfaceSubClass=0, bInterfaceProtocol=0, iInterface=0, extra_descriptors=hid)

    def get_endpoint_descriptor(self, dev: _DevId, ep: int, intf: int, alt: int, config: int) -> _Desc:
        if (ep, intf, alt, config) != (0, 0, 0, 0):
            raise IndexError("endpoint index out of range")
        return _Desc(bLength=7, bDescriptorType=5, bEndpointAddress=0x81, bmAttributes=0x03, wMaxPacketSize=8,
                     bInterval=20, bRefresh=0, bSynchAddress=0, extra_descriptors=[])

    # -- IBackend: handles and the kernel driver --------------------------------------------------------------

    def open_device(self, dev: _DevId) -> _Handle:
        with self._lock:
            self._live(dev)
            return _Handle(dev.board, dev.generation)

    def close_device(self, dev_handle: _Handle) -> None:
        return None

    def set_configuration(self, dev_handle: _Handle, config_value: int) -> None:
        self._live(dev_handle)

    def get_configuration(self, dev_handle: _Handle) -> int:
        self._live(dev_handle)
        return 1

    def is_kernel_driver_active(self, dev_handle: _Handle, intf: int) -> bool:
        return self._live(dev_handle).kernel_driver and intf == 0

    def detach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        b = self._live(dev_handle)
        if intf != 0 or not b.kernel_driver:
            raise usb.core.USBError("Entity not found", -5, errno.ENOENT)
        b.kernel_driver = False

    def attach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        b = self._live(dev_handle)
        if b.claimed:
            raise _busy()
        b.kernel_driver = True

    def claim_interface(self, dev_handle: _Handle, intf: int) -> None:
        b = self._live(dev_handle)
        if intf != 0:
            raise usb.core.USBError("Entity not found", -5, errno.ENOENT)
        if b.kernel_driver:
            raise _busy()
        b.claimed = True

    def release_interface(self, dev_handle: _Handle, intf: int) -> None:
        b = self.boards[dev_handle.board]
        if dev_handle.generation == b.generation:
            b.claimed = False

    def reset_device(self, dev_handle: _Handle) -> None:
        self._live(dev_handle).reset()

    # -- IBackend: control transfers ------------------------------------------------------------------------

    def ctrl_transfer(self, dev_handle: _Handle, bmRequestType: int, bRequest: int, wValue: int, wIndex: int,
                      data: array.array, timeout: int) -> int:
        if self.transfer_ms > 0:
            time.sleep(self.transfer_ms / 1e3)
        closed: list[int] = []
        with self._lock:
            b = self._live(dev_handle)
            out = b"" if bmRequestType & 0x80 else bytes(data)
            b.requests.append((bmRequestType, bRequest, wValue, out))
            if bmRequestType & 0x60 == 0x20 and bmRequestType & 0x1F == 1 and not b.claimed:
                raise _busy()  # a class request to the interface needs it claimed (pyusb claims it, usbfs checks)
            if bmRequestType == 0x80 and bRequest == _GET_DESCRIPTOR:
                reply = self._descriptor(b, wValue >> 8, wValue & 0xFF)
            elif bmRequestType == 0xA1 and bRequest == _HID_GET_REPORT and wValue >> 8 == _FEATURE:
                reply = b.report()
            elif bmRequestType == 0x21 and bRequest == _HID_SET_REPORT and wValue >> 8 == _FEATURE:
                t = time.monotonic_ns()
                closed = b.set_report(out, t)
                reply = None
            else:
                raise _stall(f"unsupported request {bmRequestType:#04x}/{bRequest:#04x} wValue {wValue:#06x}")
            if reply is not None:
                n = min(len(reply), len(data))
                data[:n] = array.array("B", reply[:n])
        if closed and self.on_release is not None:
            self.on_release(tuple(b.channel_offset + k - 1 for k in closed), t)
        return n if reply is not None else len(out)

    @staticmethod
    def _descriptor(b: HidRelayBoard, dtype: int, index: int) -> bytes:
        if dtype == _DESC_STRING:
            if index == 0:
                return bytes([4, _DESC_STRING]) + struct.pack("<H", 0x0409)
            strings = {1: "www.dcttech.com", 2: b.product}
            if index not in strings:
                raise _stall(f"no string descriptor {index}")
            body = strings[index].encode("utf-16-le")
            return bytes([2 + len(body), _DESC_STRING]) + body
        if dtype == _DESC_DEVICE:
            return struct.pack("<BBHBBBBHHHBBBB", 18, 1, 0x0110, 0, 0, 0, 8, 0x16C0, 0x05DF, 0x0100, 1, 2, 0, 1)
        raise _stall(f"no descriptor of type {dtype}")
