"""Stock CH340 relay boards: the adapter's bytes against the published frames, the simulated boards' reading of them,
timing on the serial line, several boards, errors."""

from __future__ import annotations

import pytest

from hwmocks.devices.ch340_relay import Ch340RelayBoard, Ch340RelayChain
from rig.config import CameraEntry, Ch340RelayConfig, RigConfig, TriggerConfig, UnknownChannelError
from rig.errors import ConfigError, TriggerError
from rig.triggers.base import TriggerOutput
from rig.triggers.ch340 import Ch340RelayTrigger, relay_frame
from rig.triggers.factory import build_trigger


def make(boards: int = 2, relays: int = 4, *, baud: int = 9600, board_baud: int = 9600, seen: list | None = None):
    chain = Ch340RelayChain(boards, relays, baud=board_baud, on_release=None if seen is None else
                            (lambda chans, t: seen.append((chans, t))))
    trig = Ch340RelayTrigger(Ch340RelayConfig(ports=chain.ports, channels_per_board=relays, baud=baud),
                             serial_factory=chain.serial_factory)
    return chain, trig


def test_frames_are_the_published_bytes() -> None:
    assert relay_frame(1, True) == bytes.fromhex("A00101A2") and relay_frame(1, False) == bytes.fromhex("A00100A1")
    assert relay_frame(4, True) == bytes.fromhex("A00401A5") and relay_frame(8, False) == bytes.fromhex("A00800A8")


def test_open_opens_every_relay_and_a_fire_closes_then_opens_the_fired_ones() -> None:
    seen: list = []
    chain, trig = make(seen=seen)
    assert isinstance(trig, TriggerOutput) and trig.channels == tuple(range(8))
    trig.open()
    assert bytes(chain.boards[0].received) == bytes.fromhex("A00100A1 A00200A2 A00300A3 A00400A4")
    n0 = [len(b.received) for b in chain.boards]
    report = trig.fire([1, 6, 2], pulse_ms=20)
    b0, b1 = chain.boards
    assert bytes(b0.received[n0[0]:]) == bytes.fromhex("A00201A3 A00301A4 A00200A2 A00300A3")  # relays 2, 3 of board 0
    assert bytes(b1.received[n0[1]:]) == bytes.fromhex("A00301A4 A00300A3")  # relay 3 of board 1 = channel 6
    assert not any(b0.closed + b1.closed) and b0.rejected == b1.rejected == 0
    # the boards close each relay on its frame's last byte: 4.17 ms apart on one 9600 baud line
    closes = {b.index * 4 + f.relay - 1: f.t_ns for b in chain.boards for f in b.frames if f.on}
    # (the adapter stamps just before its write, the board at it: microseconds apart)
    assert closes == pytest.approx(report.asserted_ns, abs=2e6) and sorted(c for (c,), _ in seen) == [1, 2, 6]
    assert report.asserted_ns[2] - report.asserted_ns[1] == pytest.approx(40 / 9600 * 1e9, abs=2)
    assert all(report.released_ns[c] - report.asserted_ns[c] >= 20e6 for c in (1, 2, 6))
    trig.focus([1], True)  # no half-press on a relay board: nothing is written
    assert len(b0.received) == n0[0] + 16
    assert trig.health().ok and trig.health().details["acknowledged"] is False
    trig.close()
    assert not trig.opened and trig.health().state == "closed"


def test_delays_are_rounds_of_frames_at_their_times() -> None:
    chain, trig = make(1, 4)
    report = trig.fire([0, 1], pulse_ms=5, delays_ms={1: 12.0})
    board = chain.boards[0]
    on = [f for f in board.frames if f.on]
    assert [f.relay for f in on] == [1, 2] and on[1].t_ns - on[0].t_ns >= 12e6
    assert report.asserted_ns == pytest.approx({0: on[0].t_ns, 1: on[1].t_ns}, abs=2e6)
    trig.close()


def test_the_simulated_board_drops_bad_frames_and_noise() -> None:
    got: list = []
    board = Ch340RelayBoard(0, 2, on_release=lambda chans, t: got.append(chans))
    board.receive(bytes.fromhex("A00101A3"), 0, 9600)  # wrong check code
    board.receive(bytes.fromhex("A00301A4"), 0, 9600)  # relay 3 of a 2-relay board
    board.receive(bytes.fromhex("55 00 A00201A3"), 0, 9600)  # noise before a good frame: resynchronised on A0
    assert board.rejected == 2 and got == [(1,)] and board.closed == [False, True]


def test_a_wrong_baud_rate_fails_silently_on_the_board() -> None:
    seen: list = []
    chain, trig = make(1, 2, baud=19200, seen=seen)
    report = trig.fire([0], pulse_ms=2)
    assert report.channels == (0,) and seen == [] and chain.boards[0].frames == []  # nothing closed, nothing said
    assert trig.health().ok  # a board that acknowledges nothing cannot say: X-contact feedback is what tells
    trig.close()


def test_errors_name_the_port_and_the_channel() -> None:
    chain, trig = make(1, 2)
    with pytest.raises(UnknownChannelError, match=r"channel\(s\) \[2\] beyond the 2 relays"):
        trig.fire([2], pulse_ms=2)
    bad = Ch340RelayTrigger(Ch340RelayConfig(ports=("/dev/ttyUSB7",), channels_per_board=2),
                            serial_factory=chain.serial_factory)
    with pytest.raises(TriggerError, match="board /dev/ttyUSB7: cannot open port"):
        bad.open()
    assert not bad.health().ok and "cannot open port" in (bad.health().cause or "")


def test_config_and_factory() -> None:
    chain = Ch340RelayChain(2, 4, names=("/dev/ttyUSB0", "/dev/ttyUSB1"))
    cfg = TriggerConfig(backend="ch340", simulated=True, ch340=Ch340RelayConfig(ports=chain.ports, channels_per_board=4))
    trig = build_trigger(cfg, transport=chain.serial_factory)
    assert isinstance(trig, Ch340RelayTrigger) and trig.fire([5], pulse_ms=1).channels == (5,)
    assert [f.relay for f in chain.boards[1].frames if f.on] == [2]
    trig.close()
    cams = (CameraEntry(serial="SN1", position=1, trigger_channel=8),)
    with pytest.raises(ConfigError, match=r"channel 8 exceeds the 8 relays of trigger.ch340 \(2 board\(s\) x 4\)"):
        RigConfig(rig_id="r", store_dir="/tmp/s", cameras=cams, trigger=cfg)
    with pytest.raises(ConfigError, match="channels_per_board"):
        Ch340RelayConfig(channels_per_board=9)
