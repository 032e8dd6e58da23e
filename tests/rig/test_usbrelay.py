"""The stock HID USB relay adapter through the simulated boards' pyusb backend: the feature-report bytes,
finding boards by the serial in their report, read-back checks, several boards, USB reset recovery."""

from __future__ import annotations

import errno

import pytest
import usb.core

from hwmocks.devices.usb_board import HidRelayBoard, UsbRelayBus
from hwmocks.errors import MockError
from rig.config import TriggerConfig, UnknownChannelError, UsbRelayConfig
from rig.errors import TriggerError
from rig.triggers.base import TriggerOutput
from rig.triggers.factory import build_trigger
from rig.triggers.usbrelay import UsbRelayTrigger, relay_report

SET = (0x21, 0x09, 0x0300)
GET = (0xA1, 0x01, 0x0300)


def make(n_boards: int = 1, relays: int = 8, *, serials: bool = True, used: int | None = None, **kw):
    bus = UsbRelayBus(n_boards, relays=relays, transfer_ms=0, **kw)
    cfg = UsbRelayConfig(serials=tuple(b.serial for b in bus.boards) if serials else None,
                         channels_per_board=used or relays)
    return bus, UsbRelayTrigger(cfg, backend=bus, refind_wait_s=0.5)


def writes(board: HidRelayBoard, since: int = 0) -> list[bytes]:
    return [data for rt, rq, wv, data in board.requests[since:] if (rt, rq, wv) == SET]


def test_the_simulated_board_enumerates_and_answers_like_a_stock_one():
    bus = UsbRelayBus([HidRelayBoard("QW3RT", relays=2)], transfer_ms=0)
    dev = usb.core.find(idVendor=0x16C0, idProduct=0x05DF, backend=bus)
    assert dev is not None and dev.product == "USBRelay2" and dev.manufacturer == "www.dcttech.com"
    assert dev.iSerialNumber == 0 and dev.bcdUSB == 0x0110  # no serial descriptor: the serial is in the report
    intf = dev[0][(0, 0)]
    assert intf.bInterfaceClass == 3 and intf[0].bEndpointAddress == 0x81
    assert dev.is_kernel_driver_active(0)
    with pytest.raises(usb.core.USBError) as ei:  # usbhid holds the interface
        dev.ctrl_transfer(*GET, 0, 8)
    assert ei.value.errno == errno.EBUSY
    dev.detach_kernel_driver(0)
    assert bytes(dev.ctrl_transfer(*GET, 0, 8)) == b"QW3RT\0\0\0"
    dev.ctrl_transfer(*SET, 0, relay_report(0xFF, 2))
    assert bytes(dev.ctrl_transfer(*GET, 0, 8))[7] == 0b10  # relays numbered from 1: relay 2 is bit 1
    dev.ctrl_transfer(*SET, 0, relay_report(0xFF, 3))  # a relay it does not have: acknowledged, ignored
    dev.ctrl_transfer(*SET, 0, relay_report(0xFE))
    assert bus.boards[0].closed_relays == [1, 2]
    dev.ctrl_transfer(*SET, 0, relay_report(0xFD, 1))
    assert bytes(dev.ctrl_transfer(*GET, 0, 8))[7] == 0b10
    dev.ctrl_transfer(*SET, 0, relay_report(0xFC))
    assert bus.boards[0].state == 0
    with pytest.raises(usb.core.USBError) as ei:
        dev.ctrl_transfer(*SET, 0, relay_report(0x42))  # unknown command: STALL
    assert ei.value.errno == errno.EPIPE
    with pytest.raises(MockError, match="1, 2, 4 or 8 relays"):
        HidRelayBoard("X", relays=3)


def test_relay_report_bytes():
    assert relay_report(0xFF, 1) == bytes.fromhex("ff 01 00 00 00 00 00 00")
    assert relay_report(0xFD, 8) == bytes.fromhex("fd 08 00 00 00 00 00 00")
    assert relay_report(0xFC) == bytes(8)[:0] + b"\xfc" + bytes(7)


def test_open_finds_the_board_by_its_report_serial_and_opens_every_relay():
    bus, trig = make(1, 4)
    board = bus.boards[0]
    board.state = 0b0101  # left closed by someone else
    assert isinstance(trig, TriggerOutput) and trig.channels == (0, 1, 2, 3)
    trig.open()
    assert writes(board) == [relay_report(0xFC)] and board.state == 0
    assert not board.kernel_driver and board.claimed
    h = trig.health()
    assert h.ok and h.details["serials"] == ["HB001"] and h.details["board_relays"] == [4]
    trig.close()
    assert board.kernel_driver and not board.claimed  # handed back to usbhid


def test_fire_sends_one_report_per_relay_and_stamps_each():
    seen: list[tuple[tuple[int, ...], int]] = []
    bus, trig = make(1, 8, on_release=lambda chans, t: seen.append((chans, t)))
    board = bus.boards[0]
    trig.open()
    n0 = len(board.requests)
    report = trig.fire([0, 3, 5], pulse_ms=5)
    # one report per closing relay; the last round opens everything that is closed: one "all off"
    assert writes(board, n0) == [relay_report(0xFF, k) for k in (1, 4, 6)] + [relay_report(0xFC)]
    assert [c for c, _ in seen] == [(0,), (3,), (5,)]
    ons = [s for s in board.switches if s.closed]
    assert {s.relay for s in ons} == {1, 4, 6}
    for c, relay in ((0, 1), (3, 4), (5, 6)):
        sw = next(s for s in ons if s.relay == relay)
        assert abs(report.asserted_ns[c] - sw.t_ns) < 2_000_000  # the host's stamp of that relay's own transfer
        assert report.released_ns[c] > report.asserted_ns[5]  # the opening round comes after every closing
    assert report.asserted_ns[0] <= report.asserted_ns[3] <= report.asserted_ns[5]
    assert board.state == 0 and trig.fires == 1


def test_a_whole_board_switches_with_the_all_relays_command():
    bus, trig = make(1, 4)
    board = bus.boards[0]
    trig.open()
    n0 = len(board.requests)
    report = trig.fire([0, 1, 2, 3], pulse_ms=2)
    assert writes(board, n0) == [relay_report(0xFE), relay_report(0xFC)]
    assert report.spread_ms == 0.0


def test_channels_span_boards_and_delays_make_rounds():
    bus, trig = make(3, 2)
    trig.open()
    assert trig.channels == tuple(range(6))
    marks = [len(b.requests) for b in bus.boards]
    report = trig.fire([1, 2, 5], pulse_ms=3, delays_ms={5: 4.0})
    a, b, c = (writes(bd, m) for bd, m in zip(bus.boards, marks, strict=True))
    assert a == [relay_report(0xFF, 2), relay_report(0xFD, 2)]
    assert b == [relay_report(0xFF, 1), relay_report(0xFD, 1)]
    assert c == [relay_report(0xFF, 2), relay_report(0xFD, 2)]
    assert report.asserted_ns[5] > report.released_ns[1]  # channel 5 closes after its 4 ms delay, past 1 and 2 opening at 3 ms
    trig.fire([0, 1, 2], pulse_ms=3, delays_ms={1: 2.0})
    assert writes(bus.boards[0], marks[0])[2:] == [relay_report(0xFF, 1), relay_report(0xFF, 2), relay_report(0xFD, 1),
                                                   relay_report(0xFD, 2)]
    with pytest.raises(UnknownChannelError, match=r"channel\(s\) \[6\] beyond the 6 relays"):
        trig.fire([6], pulse_ms=1)


def test_which_board_and_how_many():
    bus, trig = make(2, 8, serials=False)
    with pytest.raises(TriggerError, match=r"2 boards found \(HB001, HB002\): name the one\(s\) to use in trigger\.usb\.serials"):
        trig.open()
    assert all(b.kernel_driver for b in bus.boards)  # probed boards go back to usbhid
    one = UsbRelayBus([HidRelayBoard("ONLY1", relays=8)], transfer_ms=0)
    t1 = UsbRelayTrigger(UsbRelayConfig(), backend=one)
    t1.fire([7], pulse_ms=1)
    assert one.boards[0].switches[0].relay == 8
    with pytest.raises(TriggerError, match=r"board\(s\) \['NOPE1'\] not found \(found: ONLY1\)"):
        UsbRelayTrigger(UsbRelayConfig(serials=("NOPE1",)), backend=one).open()
    small = UsbRelayBus([HidRelayBoard("TWO", relays=2)], transfer_ms=0)
    with pytest.raises(TriggerError, match=r"board TWO is a USBRelay2 \(2 relays\), trigger\.usb\.channels_per_board is 4"):
        UsbRelayTrigger(UsbRelayConfig(channels_per_board=4), backend=small).open()


def test_other_v_usb_gadgets_on_the_shared_ids_are_left_alone():
    class Gadget(HidRelayBoard):
        pass

    gadget = Gadget("G1", relays=1, product="LED Blinker")
    bus = UsbRelayBus([gadget, HidRelayBoard("R1", relays=2)], transfer_ms=0)
    trig = UsbRelayTrigger(UsbRelayConfig(channels_per_board=2), backend=bus)
    trig.open()
    assert gadget.requests == [r for r in gadget.requests if r[0] == 0x80]  # only its descriptors were read
    assert gadget.kernel_driver


def test_a_relay_the_board_lacks_is_caught_by_the_read_back():
    liar = HidRelayBoard("LIAR", relays=2, product="USBRelay4")  # says 4, has 2: relays 3 and 4 are ignored
    bus = UsbRelayBus([liar], transfer_ms=0)
    trig = UsbRelayTrigger(UsbRelayConfig(channels_per_board=4), backend=bus)
    trig.fire([0, 1], pulse_ms=1)
    with pytest.raises(TriggerError) as ei:
        trig.fire([2], pulse_ms=1)
    msg = str(ei.value)
    assert "board LIAR: relay 3 open against what was sent" in msg and "product string says 4" in msg
    assert "\n" not in msg and liar.state == 0  # every relay opened after the failure


def test_recovers_from_a_usb_reset():
    bus, trig = make(2, 4)
    trig.fire([0], pulse_ms=1)
    board = bus.boards[1]
    old = board.address
    board.reset(gone_s=0.05)  # vanishes, comes back at a new address with usbhid bound again
    report = trig.fire([0, 5], pulse_ms=1)
    assert board.address != old and trig.recoveries == 1 and not board.kernel_driver
    assert [s.relay for s in board.switches if s.closed] == [2] and set(report.channels) == {0, 5}
    assert trig.health().ok


def test_a_board_that_stays_gone_is_a_clear_error():
    bus, trig = make(1, 4)
    trig.open()
    bus.boards[0].unplug()
    with pytest.raises(TriggerError) as ei:
        trig.fire([1], pulse_ms=1)
    msg = str(ei.value)
    assert msg.startswith("usb relay boards 16c0:05df: board HB001 gone (") and "not found again within 0.5 s" in msg
    assert "\n" not in msg
    h = trig.health()
    assert not h.ok and "not found again" in h.cause


def test_factory_passes_the_backend():
    bus = UsbRelayBus(1, transfer_ms=0)
    trig = build_trigger(TriggerConfig(backend="usb", simulated=True, usb=UsbRelayConfig(serials=("HB001",))),
                         transport=bus)
    assert isinstance(trig, UsbRelayTrigger)
    trig.fire([0, 7], pulse_ms=1)
    assert sorted(s.relay for s in bus.boards[0].switches if s.closed) == [1, 8]


def test_x_contact_feedback_on_a_gpio_chip_completes_the_usb_boards_fire_reports():
    from hwmocks.devices.fake_gpiod import FakeGpiod
    from rig.config import FeedbackConfig
    from rig.triggers.feedback import WithFeedback

    chip = "/dev/gpiochip3"
    lags_ns = {0: 92_000_000, 3: 131_000_000}  # two bodies; channel 15 has no input wired
    fb = FakeGpiod({chip: 64})
    for ch in lags_ns:
        fb.wire_contact(ch, chip, 10 + ch)
    bus = UsbRelayBus(2, transfer_ms=0,
                      on_release=lambda chans, t: [fb.close_contact(c, t + lags_ns[c]) for c in chans if c in lags_ns])
    cfg = TriggerConfig(backend="usb", simulated=True, usb=UsbRelayConfig(serials=("HB001", "HB002")),
                        feedback=FeedbackConfig(chip=chip, lines={0: 10, 3: 13, 15: 25}, timeout_ms=300))
    trig = build_trigger(cfg, transport=bus, feedback_transport=fb)
    assert isinstance(trig, WithFeedback) and trig.channels == tuple(range(16))
    report = trig.fire([0, 3, 15], pulse_ms=5)
    on = {s.relay: s.t_ns for s in bus.boards[0].switches if s.closed}
    assert {c: report.feedback_ns[c] - on[c + 1] for c in report.feedback_ns} == lags_ns  # kernel edge times
    assert report.feedback_missing == (15,)
    trig.close()
    with pytest.raises(TriggerError, match=r"no simulated gpiod transport was passed for trigger\.feedback"):
        build_trigger(cfg, transport=bus)


def test_config_serials_and_channel_counts():
    from rig.config import CameraEntry, RigConfig
    from rig.errors import ConfigError

    assert UsbRelayConfig(serials=("AB12C", "X")).n_channels == 16 and UsbRelayConfig().n_channels == 8
    with pytest.raises(ConfigError, match=r"serials\[0\]: must be 1-5 letters or digits"):
        UsbRelayConfig(serials=("TOOLONG",))
    cams = (CameraEntry(serial="SN1", position=1, trigger_channel=9),)
    with pytest.raises(ConfigError, match=r"channel 9 exceeds the 8 relays of trigger\.usb \(1 board\(s\) x 8\)"):
        RigConfig(rig_id="r", store_dir="/tmp/s", cameras=cams, trigger=TriggerConfig(backend="usb", usb=UsbRelayConfig()))


def test_a_lost_board_is_opened_again_once_it_is_back():
    bus, trig = make(1, 4)
    trig.open()
    bus.boards[0].unplug()
    with pytest.raises(TriggerError, match="not found again"):
        trig.fire([1], pulse_ms=1)
    bus.boards[0].plug()
    trig.fire([1], pulse_ms=1)
    assert trig.health().ok and bus.boards[0].switches[-1].relay == 2


def test_a_reset_during_the_pulse_is_recovered_and_the_fire_completes():
    resets: list[int] = []

    def glitch(chans, t):  # the hub resets the board right after it closed relay 1 (power-up: every relay open)
        if not resets:
            resets.append(t)
            bus.boards[0].reset(gone_s=0.02)

    bus, trig = make(1, 4, on_release=glitch)
    report = trig.fire([0, 1], pulse_ms=5)
    assert resets and trig.recoveries == 1 and set(report.channels) == {0, 1}
    assert bus.boards[0].state == 0 and not bus.boards[0].kernel_driver  # re-claimed, and every relay open after
    assert trig.health().ok
