"""The USB relay adapter through the simulated board's pyusb backend: find, focus, fire, USB reset recovery."""

from __future__ import annotations

import errno
import struct

import pytest
import usb.core

from hwmocks.devices.usb_board import UsbRelayBoardSimulator
from rig.config import TriggerConfig, UnknownChannelError, UsbRelayConfig
from rig.errors import TriggerError
from rig.triggers.base import TriggerOutput
from rig.triggers.factory import build_trigger
from rig.triggers.usbrelay import REQ_FIRE, REQ_SET_DELAYS, VENDOR_OUT, UsbRelayTrigger, channel_mask


def make(channels: int = 16, *, serial: str = "HBRB0042", used: int | None = None, **kw):
    sim = UsbRelayBoardSimulator(channels=channels, serial=serial, **kw)
    trig = UsbRelayTrigger(UsbRelayConfig(serial=serial, channels_per_board=used or channels), backend=sim, refind_wait_s=0.5)
    return sim, trig


def test_the_simulated_board_enumerates_like_a_device():
    sim = UsbRelayBoardSimulator(serial="SN-XYZ", channels=12)
    dev = usb.core.find(idVendor=0x1209, idProduct=0x0001, backend=sim)
    assert dev is not None and (dev.bus, dev.address) == (1, 7)
    assert dev.serial_number == "SN-XYZ" and dev.manufacturer == "hairbooth"
    assert dev.bDeviceClass == 0xFF and dev[0].bNumInterfaces == 1
    assert usb.core.find(idVendor=0x1234, backend=sim) is None
    with pytest.raises(usb.core.USBError) as ei:
        dev.ctrl_transfer(VENDOR_OUT, 0x7F, 0, 0, b"")
    assert ei.value.errno == errno.EPIPE  # unknown vendor request: STALL


def test_channel_mask_bit_order():
    assert channel_mask([0, 9, 15], 16) == bytes([0b00000001, 0b10000010])
    assert channel_mask([], 12) == b"\0\0"


def test_fire_sends_one_transfer_with_mask_and_pulse():
    seen: list[tuple[tuple[int, ...], int]] = []
    sim, trig = make(on_release=lambda chans, t: seen.append((chans, t)))
    assert isinstance(trig, TriggerOutput) and trig.channels == tuple(range(16))
    trig.open()
    assert trig.identity.channels == 16 and trig.identity.firmware == "1.0"
    n0 = len(sim.requests)
    report = trig.fire([0, 3, 15], pulse_ms=12.5)
    fires = [r for r in sim.requests[n0:] if r[1] == REQ_FIRE]
    assert len(fires) == 1
    fire = sim.fires[-1]
    assert fire.channels == (0, 3, 15) and fire.pulse_ms == pytest.approx(12.5)
    assert seen == [((0, 3, 15), fire.received_ns)]
    assert report.channels == (0, 3, 15) and report.spread_ms == 0.0
    assert abs(report.asserted_ns[0] - fire.received_ns) < 5_000_000
    assert report.released_ns[3] - report.asserted_ns[3] == 12_500_000
    assert trig.health().ok and trig.health().details["board_fire_count"] == 1
    # unchanged delays are not sent again
    n1 = len(sim.requests)
    trig.fire([1], pulse_ms=1)
    assert [r[1] for r in sim.requests[n1:]].count(REQ_SET_DELAYS) == 0


def test_delays_are_programmed_into_the_board():
    sim, trig = make(8)
    report = trig.fire([1, 2], pulse_ms=2, delays_ms={2: 1.25})
    assert sim.delays_units[2] == 125 and sim.delays_units[1] == 0
    fire = sim.fires[-1]
    assert fire.asserted_ns[2] - fire.asserted_ns[1] == 1_250_000
    assert report.spread_ms == pytest.approx(1.25)


def test_focus_replaces_the_whole_mask():
    sim, trig = make(8)
    trig.focus([1, 2], True)
    trig.focus([5], True)
    assert [i for i, on in enumerate(sim.focus) if on] == [1, 2, 5]
    trig.focus([2], False)
    assert [i for i, on in enumerate(sim.focus) if on] == [1, 5]
    trig.close()
    assert not any(sim.focus)


def test_recovers_from_a_usb_reset():
    sim, trig = make(8)
    trig.fire([0], pulse_ms=1, delays_ms={0: 0.5})
    trig.focus([3], True)
    old_address = sim.address
    sim.reset(gone_s=0.05)  # the board vanishes, comes back at a new address with its power-up state
    report = trig.fire([0, 4], pulse_ms=1, delays_ms={0: 0.5})
    assert sim.address != old_address and trig.recoveries == 1
    assert sim.fires[-1].channels == (0, 4) and sim.delays_units[0] == 50  # delays restored
    assert sim.focus[3]  # the focus held before the reset is asserted again
    assert report.channels == (0, 4) and trig.health().ok


def test_a_board_that_stays_gone_is_a_clear_error():
    sim, trig = make(8)
    trig.open()
    sim.unplug()
    with pytest.raises(TriggerError) as ei:
        trig.fire([1], pulse_ms=1)
    msg = str(ei.value)
    assert msg.startswith("usb relay board 1209:0001 HBRB0042: device gone (") and "not found again within 0.5 s" in msg
    assert "\n" not in msg
    h = trig.health()
    assert not h.ok and "not found again" in h.cause
    sim.plug()
    trig.fire([1], pulse_ms=1)  # opens again once it is back
    assert trig.health().ok


def test_not_found_wrong_serial_and_too_few_channels():
    sim = UsbRelayBoardSimulator(serial="OTHER")
    with pytest.raises(TriggerError, match="not found"):
        UsbRelayTrigger(UsbRelayConfig(serial="HBRB0042"), backend=sim).open()
    sim4 = UsbRelayBoardSimulator(channels=4)
    with pytest.raises(TriggerError, match=r"board has 4 channels, trigger\.usb\.channels_per_board is 8"):
        UsbRelayTrigger(UsbRelayConfig(channels_per_board=8), backend=sim4).open()
    _, trig = make(16, used=8)  # a 16-channel board with 8 channels in use
    with pytest.raises(UnknownChannelError, match=r"channel\(s\) \[8\] beyond the board's 8 channels"):
        trig.fire([8], pulse_ms=1)
    with pytest.raises(ValueError, match="pulse_ms"):
        trig.fire([1], pulse_ms=0)


def test_a_stalled_request_names_it():
    class PickyBoard(UsbRelayBoardSimulator):
        def _vendor_out(self, request, value, data):
            if request == REQ_FIRE:
                raise usb.core.USBError("Pipe error", -9, errno.EPIPE)
            return super()._vendor_out(request, value, data)

    trig = UsbRelayTrigger(UsbRelayConfig(), backend=PickyBoard())
    with pytest.raises(TriggerError, match="request FIRE stalled"):
        trig.fire([0], pulse_ms=1)
    assert trig.health().details["last_error"] == "request FIRE stalled (board rejected it)"


def test_board_identity_wire_format():
    sim = UsbRelayBoardSimulator(channels=256, firmware=(2, 7))
    dev = usb.core.find(idVendor=0x1209, backend=sim)
    data = bytes(dev.ctrl_transfer(0xC0, 0x01, 0, 0, 8))
    assert data[:2] == b"HB" and tuple(data[2:4]) == (2, 7) and struct.unpack_from("<H", data, 4)[0] == 256


def test_factory_passes_the_backend():
    sim = UsbRelayBoardSimulator()
    trig = build_trigger(TriggerConfig(backend="usb", simulated=True, usb=UsbRelayConfig()), transport=sim)
    assert isinstance(trig, UsbRelayTrigger)
    trig.fire([0, 7], pulse_ms=1)
    assert sim.fires[-1].channels == (0, 7)


def test_x_contact_feedback_on_a_gpio_chip_completes_the_usb_boards_fire_reports():
    from hwmocks.devices.fake_gpiod import FakeGpiod
    from rig.config import FeedbackConfig
    from rig.triggers.feedback import WithFeedback

    chip = "/dev/gpiochip3"
    lags_ns = {0: 92_000_000, 3: 131_000_000}  # two bodies; channel 15 has no input wired
    fb = FakeGpiod({chip: 64})
    for ch in lags_ns:
        fb.wire_contact(ch, chip, 10 + ch)
    sim = UsbRelayBoardSimulator(channels=16, serial="HBRB0042",
                                 on_release=lambda chans, t: [fb.close_contact(c, t + lags_ns[c]) for c in chans if c in lags_ns])
    cfg = TriggerConfig(backend="usb", simulated=True, usb=UsbRelayConfig(serial="HBRB0042", channels_per_board=16),
                        feedback=FeedbackConfig(chip=chip, lines={0: 10, 3: 13, 15: 25}, timeout_ms=300))
    trig = build_trigger(cfg, transport=sim, feedback_transport=fb)
    assert isinstance(trig, WithFeedback) and isinstance(trig, TriggerOutput) and trig.channels == tuple(range(16))
    report = trig.fire([0, 3, 15], pulse_ms=5)
    fire = sim.fires[-1]
    assert {c: report.feedback_ns[c] - fire.received_ns for c in report.feedback_ns} == lags_ns  # kernel edge times
    assert report.feedback_missing == (15,) and report.feedback_spread_ms == pytest.approx(39.0)
    h = trig.health()
    assert h.ok and h.details["missing_feedback"] == [15] and h.details["feedback_lines"] == 3
    assert fb.consumer_of(chip, 10) == "hairbooth-feedback"
    trig.close()
    assert fb.consumer_of(chip, 10) is None
    with pytest.raises(TriggerError, match=r"no simulated gpiod transport was passed for trigger\.feedback"):
        build_trigger(cfg, transport=sim)


def test_feedback_section_problems_name_their_keys():
    from rig.config import CameraEntry, FeedbackConfig, RigConfig
    from rig.errors import ConfigError

    cams = (CameraEntry(serial="SN1", position=1, trigger_channel=0),)
    usb = TriggerConfig(backend="usb", usb=UsbRelayConfig(), feedback=FeedbackConfig(lines={0: 1, 5: 2}))
    with pytest.raises(ConfigError, match=r"trigger\.feedback\.lines\.5: no camera uses channel 5"):
        RigConfig(rig_id="r", store_dir="/tmp/s", cameras=cams, trigger=usb)
    from rig.config import GpiodConfig

    gpiod = TriggerConfig(backend="gpiod", gpiod=GpiodConfig(release_lines={0: 0}), feedback=FeedbackConfig(lines={0: 1}))
    with pytest.raises(ConfigError, match=r"trigger\.feedback: the gpiod backend reads its X-contact inputs"):
        RigConfig(rig_id="r", store_dir="/tmp/s", cameras=cams, trigger=gpiod)
