"""Build the trigger output a rig configuration asks for.

``rig`` never imports ``hwmocks``: for a simulated rig (``trigger.simulated = true``) the wiring in ``ui``
builds the simulated transport and passes it in as ``transport``, and the *real* adapter runs over it:

=========  =====================================================================================
backend    ``transport``
=========  =====================================================================================
gpiod      a module with the ``gpiod`` surface (``hwmocks.devices.fake_gpiod.FakeGpiod``)
esper      the serial ports to open instead of ``trigger.esper.ports`` (a path, or one per box in
           chain order, e.g. ``EsperChain.ports``), or a pyserial-like ``serial_factory`` callable
usb        a pyusb backend (``hwmocks.devices.usb_board.UsbRelayBus``: stock HID relay boards)
ch340      a pyserial-like ``serial_factory`` callable (``hwmocks.devices.ch340_relay.Ch340RelayChain``)
=========  =====================================================================================

A real rig passes no transport (the adapters open ``gpiod``, the configured ports, libusb).

``[trigger.feedback]`` (esper, usb): the output is wrapped in :class:`~rig.triggers.feedback.WithFeedback`, its
X-contact inputs read through ``gpiod`` — or ``feedback_transport`` (a module with the ``gpiod`` surface) when
simulated.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

from rig.config import EsperConfig, TriggerConfig
from rig.errors import TriggerError
from rig.triggers.base import TriggerOutput
from rig.triggers.ch340 import Ch340RelayTrigger
from rig.triggers.esper import EsperBoxTrigger
from rig.triggers.feedback import GpiodFeedback, WithFeedback
from rig.triggers.gpio import GpiodTrigger
from rig.triggers.usbrelay import UsbRelayTrigger

__all__ = ["build_trigger"]

log = logging.getLogger(__name__)


def build_trigger(config: TriggerConfig, *, transport: Any = None, feedback_transport: Any = None) -> TriggerOutput:
    """The (unopened) trigger output of ``config.backend``, over ``transport`` when given (see module docstring)."""
    out = _build_output(config, transport=transport)
    fb = config.feedback
    if fb is None or config.backend == "gpiod":
        return out
    if config.simulated and feedback_transport is None:
        raise TriggerError("trigger.simulated is true but no simulated gpiod transport was passed for trigger.feedback")
    return WithFeedback(out, GpiodFeedback(fb.chip, fb.lines, timeout_ms=fb.timeout_ms, consumer=fb.consumer,
                                           gpiod_module=feedback_transport))


def _build_output(config: TriggerConfig, *, transport: Any = None) -> TriggerOutput:
    if config.simulated and transport is None:
        raise TriggerError(f"trigger.simulated is true but no simulated {config.backend} transport was passed "
                           f"(the wiring must build one)")
    if not config.simulated and transport is not None:
        log.warning("trigger.simulated is false but a transport was passed: using it for the %s backend", config.backend)
    if config.backend == "gpiod":
        if config.gpiod is None:
            raise TriggerError("trigger.backend is 'gpiod' but the config has no [trigger.gpiod] section")
        return GpiodTrigger(config.gpiod, gpiod_module=transport)
    if config.backend == "esper":
        if config.esper is None:
            raise TriggerError("trigger.backend is 'esper' but the config has no [trigger.esper] section")
        esper = config.esper
        if transport is None:
            return EsperBoxTrigger(esper)
        if callable(transport):
            return EsperBoxTrigger(esper, serial_factory=transport)
        if not isinstance(transport, str | Sequence):
            raise TriggerError(f"an esper transport is a port path, a list of them or a serial factory, got {transport!r}")
        ports = (transport,) if isinstance(transport, str) else tuple(str(p) for p in transport)
        if len(ports) != len(esper.ports):
            raise TriggerError(f"trigger.esper has {len(esper.ports)} box(es) but the transport names {len(ports)} port(s)")
        return EsperBoxTrigger(EsperConfig(**{**dict(esper), "ports": ports}))  # the same checks as the file's section
    if config.backend == "usb":
        if config.usb is None:
            raise TriggerError("trigger.backend is 'usb' but the config has no [trigger.usb] section")
        return UsbRelayTrigger(config.usb, backend=transport)
    if config.backend == "ch340":
        if config.ch340 is None:
            raise TriggerError("trigger.backend is 'ch340' but the config has no [trigger.ch340] section")
        if transport is not None and not callable(transport):
            raise TriggerError(f"a ch340 transport is a serial factory, got {transport!r}")
        return Ch340RelayTrigger(config.ch340) if transport is None else Ch340RelayTrigger(config.ch340,
                                                                                          serial_factory=transport)
    raise TriggerError(f"unknown trigger backend {config.backend!r}")
