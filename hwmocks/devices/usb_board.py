"""A simulated USB relay board as a pyusb backend, so :class:`rig.triggers.usbrelay.UsbRelayTrigger` runs as is.

:class:`UsbRelayBoardSimulator` is a :class:`usb.backend.IBackend`: it enumerates one device with real
device / configuration / interface descriptors (vendor class, no endpoints beyond EP0) and string
descriptors (manufacturer, product, serial number — ``usb.core.find`` and ``dev.serial_number`` work), and
answers control transfers: the standard ``GET_DESCRIPTOR`` and the board's vendor requests documented in
:mod:`rig.triggers.usbrelay` (``GET_IDENTITY``, ``GET_STATUS``, ``SET_FOCUS``, ``FIRE``, ``SET_DELAYS``).
Malformed requests STALL (``USBError`` with ``EPIPE``), as firmware does.

:meth:`~UsbRelayBoardSimulator.reset` simulates a USB reset: the device disappears for ``gone_s`` (not
enumerated; every open handle fails with ``ENODEV`` from then on, like libusb's ``LIBUSB_ERROR_NO_DEVICE``)
and comes back with a new address and power-up state (no delays, focus off, fire count 0).
:meth:`~UsbRelayBoardSimulator.unplug` / :meth:`~UsbRelayBoardSimulator.plug` remove it for good / bring it back.

Fires are recorded (:attr:`~UsbRelayBoardSimulator.fires`) and ``on_release(channels, monotonic_ns)`` is
called inside the ``FIRE`` transfer, once per distinct delay, with each group's scheduled assertion time.
"""

from __future__ import annotations

import array
import errno
import logging
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import usb.backend
import usb.core
import usb.util

from hwmocks.errors import MockError

__all__ = ["SimFire", "UsbRelayBoardSimulator"]

log = logging.getLogger(__name__)

# the board's vendor requests (the contract lives in rig.triggers.usbrelay's docstring; repeated, not imported,
# so the simulator is an independent implementation of the same document)
_GET_IDENTITY, _GET_STATUS, _SET_FOCUS, _FIRE, _SET_DELAYS = 0x01, 0x02, 0x10, 0x11, 0x12
_GET_DESCRIPTOR = 0x06
_DESC_DEVICE, _DESC_CONFIG, _DESC_STRING = 1, 2, 3
_PULSE_UNIT_NS = 100_000
_DELAY_UNIT_NS = 10_000
_PROTOCOL = 1


@dataclass(frozen=True)
class SimFire:
    """One ``FIRE`` the board executed: channels, when it arrived, pulse width and per-channel assertion times."""

    channels: tuple[int, ...]
    received_ns: int
    pulse_ms: float
    asserted_ns: dict[int, int] = field(default_factory=dict)


class _Desc:
    """A descriptor record: pyusb reads its fields as attributes."""

    def __init__(self, **fields: object) -> None:
        self.__dict__.update(fields)


@dataclass(frozen=True)
class _DevId:
    generation: int


@dataclass(frozen=True)
class _Handle:
    generation: int


def _stall(what: str) -> usb.core.USBError:
    return usb.core.USBError(f"Pipe error ({what})", -9, errno.EPIPE)


def _no_device() -> usb.core.USBError:
    return usb.core.USBError("No such device (it may have been disconnected)", -4, errno.ENODEV)


class UsbRelayBoardSimulator(usb.backend.IBackend):
    """One simulated relay board on one bus (see the module docstring).

    Args:
        vendor_id, product_id, serial: what the descriptors say.
        channels: number of relay channels.
        firmware: ``(major, minor)`` reported by ``GET_IDENTITY``.
        bus, address: where it enumerates (the address grows by one at every reset).
        gone_s: how long a :meth:`reset` keeps the device away.
        on_release: ``(channels, monotonic_ns)`` called per distinct assertion time of a fire.
    """

    def __init__(
        self,
        *,
        vendor_id: int = 0x1209,
        product_id: int = 0x0001,
        serial: str = "HBRB0001",
        channels: int = 8,
        firmware: tuple[int, int] = (1, 0),
        bus: int = 1,
        address: int = 7,
        gone_s: float = 0.05,
        on_release: Callable[[tuple[int, ...], int], None] | None = None,
    ) -> None:
        super().__init__()
        if not 1 <= channels <= 256:
            raise MockError(f"a relay board has 1-256 channels, got {channels}")
        self.vendor_id, self.product_id, self.serial = vendor_id, product_id, serial
        self.channels = channels
        self.firmware = firmware
        self.bus = bus
        self.address = address
        self.gone_s = float(gone_s)
        self.on_release = on_release
        self._lock = threading.RLock()
        self._generation = 0
        self._gone_until = 0.0
        self._plugged = True
        self.fires: list[SimFire] = []
        self.requests: list[tuple[int, int]] = []  # (bmRequestType, bRequest) of every control transfer
        self._power_up()

    def _power_up(self) -> None:
        self.delays_units = [0] * self.channels
        self.focus = [False] * self.channels
        self.fire_count = 0
        self.last_error = 0

    # -- fault injection ------------------------------------------------------------------------------------

    def reset(self, gone_s: float | None = None) -> None:
        """A USB reset: gone for ``gone_s`` (default :attr:`gone_s`), then back at a new address, power-up state."""
        with self._lock:
            self._generation += 1
            self._gone_until = time.monotonic() + (self.gone_s if gone_s is None else gone_s)
            self.address = self.address % 127 + 1
            self._power_up()
        log.info("usb board %s: reset (back at address %d)", self.serial, self.address)

    def unplug(self) -> None:
        with self._lock:
            self._generation += 1
            self._plugged = False

    def plug(self) -> None:
        with self._lock:
            self._plugged = True
            self.address = self.address % 127 + 1
            self._power_up()

    @property
    def present(self) -> bool:
        return self._plugged and time.monotonic() >= self._gone_until

    # -- IBackend: enumeration and descriptors ----------------------------------------------------------------

    def enumerate_devices(self) -> list[_DevId]:
        with self._lock:
            return [_DevId(self._generation)] if self.present else []

    def _check_dev(self, dev: _DevId | _Handle) -> None:
        if not self.present or dev.generation != self._generation:
            raise _no_device()

    def get_device_descriptor(self, dev: _DevId) -> _Desc:
        return _Desc(
            bLength=18, bDescriptorType=_DESC_DEVICE, bcdUSB=0x0200, bDeviceClass=0xFF, bDeviceSubClass=0,
            bDeviceProtocol=0, bMaxPacketSize0=64, idVendor=self.vendor_id, idProduct=self.product_id, bcdDevice=0x0100,
            iManufacturer=1, iProduct=2, iSerialNumber=3, bNumConfigurations=1, address=self.address, bus=self.bus,
            port_number=1, port_numbers=(1,), speed=usb.util.SPEED_FULL,
        )

    def get_configuration_descriptor(self, dev: _DevId, config: int) -> _Desc:
        if config != 0:
            raise IndexError("configuration index out of range")
        return _Desc(bLength=9, bDescriptorType=_DESC_CONFIG, wTotalLength=18, bNumInterfaces=1, bConfigurationValue=1,
                     iConfiguration=0, bmAttributes=0x80, bMaxPower=50, extra_descriptors=[])

    def get_interface_descriptor(self, dev: _DevId, intf: int, alt: int, config: int) -> _Desc:
        if (intf, alt, config) != (0, 0, 0):
            raise IndexError("interface index out of range")
        return _Desc(bLength=9, bDescriptorType=4, bInterfaceNumber=0, bAlternateSetting=0, bNumEndpoints=0,
                     bInterfaceClass=0xFF, bInterfaceSubClass=0, bInterfaceProtocol=0, iInterface=0, extra_descriptors=[])

    def get_endpoint_descriptor(self, dev: _DevId, ep: int, intf: int, alt: int, config: int) -> _Desc:
        raise IndexError("the board has no endpoints besides EP0")

    # -- IBackend: handles --------------------------------------------------------------------------------------

    def open_device(self, dev: _DevId) -> _Handle:
        with self._lock:
            self._check_dev(dev)
            return _Handle(dev.generation)

    def close_device(self, dev_handle: _Handle) -> None:
        return None

    def set_configuration(self, dev_handle: _Handle, config_value: int) -> None:
        self._check_dev(dev_handle)

    def get_configuration(self, dev_handle: _Handle) -> int:
        self._check_dev(dev_handle)
        return 1

    def claim_interface(self, dev_handle: _Handle, intf: int) -> None:
        self._check_dev(dev_handle)

    def release_interface(self, dev_handle: _Handle, intf: int) -> None:
        return None

    def reset_device(self, dev_handle: _Handle) -> None:
        self._check_dev(dev_handle)
        self.reset()

    # -- IBackend: control transfers ------------------------------------------------------------------------

    def ctrl_transfer(self, dev_handle: _Handle, bmRequestType: int, bRequest: int, wValue: int, wIndex: int,
                      data: array.array, timeout: int) -> int:
        with self._lock:
            self._check_dev(dev_handle)
            self.requests.append((bmRequestType, bRequest))
            kind = bmRequestType & 0x60
            if bmRequestType & 0x80:  # IN: fill ``data``, return the byte count
                if kind == 0x00 and bRequest == _GET_DESCRIPTOR:
                    reply = self._descriptor(wValue >> 8, wValue & 0xFF, wIndex)
                elif kind == 0x40:
                    reply = self._vendor_in(bRequest)
                else:
                    raise _stall(f"unsupported IN request {bmRequestType:#04x}/{bRequest:#04x}")
                n = min(len(reply), len(data))
                data[:n] = array.array("B", reply[:n])
                return n
            if kind != 0x40:
                raise _stall(f"unsupported OUT request {bmRequestType:#04x}/{bRequest:#04x}")
            fired = self._vendor_out(bRequest, wValue, bytes(data))
        if fired is not None and self.on_release is not None:
            groups: dict[int, list[int]] = {}
            for c, t in fired.asserted_ns.items():
                groups.setdefault(t, []).append(c)
            for t in sorted(groups):
                self.on_release(tuple(sorted(groups[t])), t)
        return len(data)

    def _descriptor(self, dtype: int, index: int, langid: int) -> bytes:
        if dtype == _DESC_STRING:
            if index == 0:
                return bytes([4, _DESC_STRING]) + struct.pack("<H", 0x0409)
            strings = {1: "hairbooth", 2: "hairbooth trigger relay board", 3: self.serial}
            if index not in strings:
                raise _stall(f"no string descriptor {index}")
            body = strings[index].encode("utf-16-le")
            return bytes([2 + len(body), _DESC_STRING]) + body
        if dtype == _DESC_DEVICE:
            return struct.pack("<BBHBBBBHHHBBBB", 18, 1, 0x0200, 0xFF, 0, 0, 64, self.vendor_id, self.product_id, 0x0100, 1, 2,
                               3, 1)
        if dtype == _DESC_CONFIG:
            return struct.pack("<BBHBBBBB", 9, 2, 18, 1, 1, 0, 0x80, 50) + struct.pack("<BBBBBBBBB", 9, 4, 0, 0, 0, 0xFF, 0, 0, 0)
        raise _stall(f"no descriptor of type {dtype}")

    def _mask_bytes(self) -> int:
        return (self.channels + 7) // 8

    def _vendor_in(self, request: int) -> bytes:
        if request == _GET_IDENTITY:
            return b"HB" + bytes(self.firmware) + struct.pack("<H", self.channels) + bytes([_PROTOCOL, 0])
        if request == _GET_STATUS:
            flags = int(any(self.focus)) << 1
            return bytes([flags, self.last_error]) + struct.pack("<I", self.fire_count) + b"\0\0"
        raise _stall(f"unknown vendor IN request {request:#04x}")

    def _decode_mask(self, data: bytes) -> list[int]:
        if len(data) != self._mask_bytes():
            raise _stall(f"mask of {len(data)} bytes, expected {self._mask_bytes()}")
        chans = [c for c in range(len(data) * 8) if data[c // 8] >> (c % 8) & 1]
        if any(c >= self.channels for c in chans):
            raise _stall("mask names a channel the board does not have")
        return chans

    def _vendor_out(self, request: int, value: int, data: bytes) -> SimFire | None:
        if request == _SET_FOCUS:
            on = set(self._decode_mask(data))
            self.focus = [c in on for c in range(self.channels)]
            return None
        if request == _SET_DELAYS:
            if len(data) != 2 * self.channels:
                raise _stall(f"delay table of {len(data)} bytes, expected {2 * self.channels}")
            self.delays_units = list(struct.unpack(f"<{self.channels}H", data))
            return None
        if request == _FIRE:
            if value == 0:
                raise _stall("pulse width 0")
            chans = self._decode_mask(data)
            t = time.monotonic_ns()
            fire = SimFire(tuple(chans), t, value * _PULSE_UNIT_NS / 1e6,
                           {c: t + self.delays_units[c] * _DELAY_UNIT_NS for c in chans})
            self.fires.append(fire)
            self.fire_count += 1
            return fire
        raise _stall(f"unknown vendor OUT request {request:#04x}")
