"""The ESPER TriggerBox adapter against simulated stock boxes (firmware 1.2's documented replies) on real
pseudo-terminals."""

from __future__ import annotations

import logging
import os
import time

import pytest

from hwmocks.devices.esper_box import EsperBoxSimulator, EsperChain
from hwmocks.errors import MockError
from rig.config import EsperConfig, TriggerConfig, UnknownChannelError
from rig.errors import TriggerError, TriggerTimeout
from rig.triggers.base import TriggerOutput
from rig.triggers.esper import BoxIdentity, EsperBoxTrigger, EsperProtocolError, discover_boxes, format_ms
from rig.triggers.factory import build_trigger

pytestmark = pytest.mark.hwsim


@pytest.fixture
def chain():
    with EsperChain(3, 22) as c:
        yield c


@pytest.fixture
def trig(chain):
    t = EsperBoxTrigger(EsperConfig(ports=chain.ports, channels_per_box=22, ack_timeout_ms=100))
    t.open()
    yield t
    t.close()


def test_format_ms():
    assert [format_ms(v) for v in (0, 0.4, 20.0, 1.6, 2.5, -1)] == ["0", "0", "20", "2", "2", "0"]  # whole ms


def test_discovery_and_open(chain, trig):
    found = discover_boxes(chain.ports, ack_timeout_ms=100)
    assert found == [BoxIdentity(p, b, 22) for p, b in zip(chain.ports, "ABC", strict=True)]
    assert [i.box_id for i in trig.identities()] == ["A", "B", "C"]
    assert isinstance(trig, TriggerOutput) and trig.channels == tuple(range(66))
    # chained: the link output is on for every box but the last, sequencer mode, stage 0
    assert [b.link_enabled for b in chain.boxes] == [True, True, False]
    assert all(b.mode == 2 and b.link_delay_ms == 0.0 for b in chain.boxes)
    h = trig.health()
    assert h.ok and h.details["box_ids"] == ["A", "B", "C"] and h.details["fire_acknowledged"] is False
    # only documented instructions went out: no extended identity, no fire counter
    assert {cmd[0] for b in chain.boxes for cmd in b.received} <= set("IGmjxks")


def test_discovery_names_ports_without_a_box(tmp_path):
    with EsperBoxSimulator(box_id="Z") as box:
        box.set_fault("no-ack")
        found = discover_boxes([box.port, str(tmp_path / "ttyNONE")], ack_timeout_ms=30)
    assert isinstance(found[0], str) and "no reply to 'I'" in found[0]
    assert isinstance(found[1], str) and "could not open port" in found[1] and "ttyNONE" in found[1]


def test_fire_66_channels_over_3_chained_boxes(chain, trig):
    got: list[tuple[tuple[int, ...], int]] = []
    for b in chain.boxes:
        b.on_release = lambda chans, t: got.append((chans, t))
    t_call = time.monotonic_ns()
    report = trig.fire(range(66), pulse_ms=20)
    elapsed_ms = (time.monotonic_ns() - t_call) / 1e6
    assert elapsed_ms >= 20.0  # fire returns once the pulse is over
    rel = chain.releases()
    assert sorted(r.channel for r in rel) == list(range(66))
    firsts = {r.asserted_ns for r in rel}
    # one S to box A; B and C fire from the link within the same instant (link delay 0)
    assert [b.received.count("S") for b in chain.boxes] == [1, 0, 0]
    assert max(firsts) - min(firsts) < 2_000_000
    assert all(r.released_ns - r.asserted_ns == 20_000_000 for r in rel)
    assert report.channels == tuple(range(66)) and report.spread_ms == 0.0
    assert abs(report.asserted_ns[0] - rel[0].asserted_ns) < 20_000_000
    assert sorted(c for chans, _ in got for c in chans) == list(range(66))
    assert [b.fires for b in chain.boxes] == [1, 1, 1]
    # a second fire with the same channels sends no set-up again: only S and a roll call of the boxes
    n_before = [len(b.received) for b in chain.boxes]
    trig.fire(range(66), pulse_ms=20)
    assert [b.received[n:] for b, n in zip(chain.boxes, n_before, strict=True)] == [["S", "I"], ["I"], ["I"]]


def test_subset_fire_masks_and_per_channel_delays(chain, trig):
    report = trig.fire([0, 23, 65], pulse_ms=5, delays_ms={23: 2.6})
    rel = chain.releases()
    assert [r.channel for r in rel] == [0, 65, 23]
    assert rel[2].asserted_ns - rel[0].asserted_ns == 3_000_000  # the box times the delay itself, in whole ms
    assert chain.boxes[1].shutter_enable == [False, True] + [False] * 20
    assert chain.boxes[1].delays_ms[1] == 3.0 and chain.boxes[2].bulb_ms == 5.0
    assert report.asserted_ns[23] - report.asserted_ns[0] == 3_000_000 and report.spread_ms == 3.0  # as sent


def test_focus_per_box(chain, trig):
    trig.focus([1, 2, 30], True)
    assert [i for i, on in enumerate(chain.boxes[0].focus_out) if on] == [1, 2]
    assert [i for i, on in enumerate(chain.boxes[1].focus_out) if on] == [8]
    assert not any(chain.boxes[2].focus_out)
    trig.focus([2], False)
    assert [i for i, on in enumerate(chain.boxes[0].focus_out) if on] == [1]
    trig.close()
    assert not any(chain.boxes[0].focus_out) and not any(chain.boxes[1].focus_out)  # close releases focus


def test_no_ack_is_a_timeout_naming_box_and_command(chain, trig):
    chain.boxes[0].set_fault("no-ack")
    t0 = time.monotonic()
    with pytest.raises(TriggerTimeout) as ei:
        trig.fire([3], pulse_ms=5)
    assert 0.09 <= time.monotonic() - t0 < 1.0
    msg = str(ei.value)
    assert isinstance(ei.value, TimeoutError) and "\n" not in msg
    assert msg.startswith("esper trigger boxes: trigger box 0 (") and "BoxID A" in msg
    assert "no tenFour to 's" in msg and "within 100 ms" in msg  # the first set-up instruction of the fire
    assert not trig.health().ok
    chain.boxes[0].set_fault(None)
    trig.fire([3], pulse_ms=5)  # recovers once the box answers again
    assert trig.health().ok


def test_garbled_reply_is_a_protocol_error(chain, trig):
    trig.fire([1], pulse_ms=2)
    chain.boxes[0].set_fault("garbled")
    with pytest.raises(EsperProtocolError, match=r"trigger box 0 .*: garbled reply 'B.x.D.\[.\]' to 'I'"):
        trig.fire([1], pulse_ms=2)  # S is not answered; the roll call after it is
    assert isinstance(EsperProtocolError("x"), TriggerError)
    chain.boxes[0].set_fault(None)
    report = trig.fire([1], pulse_ms=2)
    assert report.channels == (1,)


def test_slow_box_within_and_beyond_the_timeout(chain, trig):
    chain.boxes[2].set_fault("slow", slow_ms=20)
    trig.fire([50], pulse_ms=2)  # 20 ms late is within the 100 ms acknowledgement timeout
    chain.boxes[2].set_fault("slow", slow_ms=250)
    with pytest.raises(TriggerTimeout, match="trigger box 2"):
        trig.fire([51], pulse_ms=2)
    chain.boxes[2].set_fault(None)
    # the late tenFour of the timed-out instruction must not be taken for the next one's
    trig.fire([52], pulse_ms=2)
    assert chain.boxes[2].shutter_enable[52 - 44] and not chain.boxes[2].shutter_enable[51 - 44]


def test_a_stock_box_cannot_tell_a_missed_chained_fire(chain, trig):
    chain.boxes[1].link_to = None  # the link cable from B to C is unplugged
    report = trig.fire([0, 60], pulse_ms=2)  # no fire counter to ask: only X-contact feedback would tell
    assert report.channels == (0, 60) and [b.fires for b in chain.boxes] == [1, 1, 0]
    chain.boxes[2].set_fault("no-ack")  # a hung box, though, does not answer the roll call
    with pytest.raises(TriggerTimeout, match=r"trigger box 2 .*no reply to 'I'"):
        trig.fire([0, 60], pulse_ms=2)  # the same set-up: nothing to send box 2 before S


def test_unknown_instruction_and_wrong_output_count():
    with EsperChain(1, 6) as chain:
        trig = EsperBoxTrigger(EsperConfig(ports=chain.ports, channels_per_box=8, ack_timeout_ms=100))
        with pytest.raises(EsperProtocolError, match=r"box has 6 outputs, trigger\.esper\.channels_per_box is 8"):
            trig.open()  # counted from the G shutter array
        assert not trig.opened
        trig = EsperBoxTrigger(EsperConfig(ports=chain.ports, channels_per_box=6, ack_timeout_ms=100))
        trig.open()
        with pytest.raises(TriggerTimeout, match=r"no tenFour to 'C'"):
            trig._boxes[0].send("C")  # our old fire counter: a stock box does not know it and says nothing
        trig._boxes[0].send("b40000")  # the firmware clamps to 30000 ms
        assert chain.boxes[0].bulb_ms == 30_000.0
        trig._boxes[0].send("d1 2 3 4 5 6")  # "updating stage delay tables", then tenFour
        assert chain.boxes[0].delays_ms == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
        with pytest.raises(UnknownChannelError, match=r"channel\(s\) \[6\] beyond the chain's 6 outputs"):
            trig.fire([6], pulse_ms=1)
        trig.close()


def test_wire_log_ring_and_logger(chain, trig, caplog):
    with caplog.at_level(logging.DEBUG, logger="rig.wire"):
        trig.fire([5], pulse_ms=1)
    wire = [r for r in caplog.records if r.name == "rig.wire.box0"]
    assert [r.getMessage() for r in wire][:2] == [">>> s" + "0" * 5 + "1" + "0" * 16, "<<< tenFour"]
    log = trig.wire_log()
    assert "box0 >>> S" in log and log[-2:] == ["box2 >>> I", "box2 <<< BoxID:[C]"]
    assert log[log.index("box0 >>> S") + 1] == "box0 >>> I"  # nothing answers S
    for _ in range(30):
        trig.fire([5], pulse_ms=1)
    assert len(trig.wire_log()) == 200


def test_factory_passes_pty_paths_as_transport(chain):
    cfg = TriggerConfig(backend="esper", simulated=True, esper=EsperConfig(ports=("/dev/ttyACM0", "/dev/ttyACM1",
                                                                                  "/dev/ttyACM2"), channels_per_box=22))
    trig = build_trigger(cfg, transport=chain.ports)
    assert isinstance(trig, EsperBoxTrigger) and trig.config.ports == chain.ports
    trig.fire([10, 40], pulse_ms=1)
    trig.close()
    with pytest.raises(TriggerError, match="has 3 box"):
        build_trigger(cfg, transport=chain.ports[:2])


def test_simulators_close_their_fds():
    before = len(os.listdir("/proc/self/fd"))
    for _ in range(3):
        with EsperChain(3, 6) as chain:
            t = EsperBoxTrigger(EsperConfig(ports=chain.ports, ack_timeout_ms=100))
            t.open()
            t.fire([0, 17], pulse_ms=1)
            t.close()
    assert len(os.listdir("/proc/self/fd")) == before
    with pytest.raises(MockError, match="unknown fault"):
        EsperBoxSimulator().set_fault("smoke")  # type: ignore[arg-type]
