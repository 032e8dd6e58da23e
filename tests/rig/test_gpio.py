"""The gpiod trigger adapter on the fake chip: one request, one set_values per edge, focus, delays, feedback, errors."""

from __future__ import annotations

import errno

import pytest

from hwmocks.devices.fake_gpiod import FakeGpiod, LineSettings, line
from rig.config import GpiodConfig, TriggerConfig, UnknownChannelError
from rig.errors import TriggerError
from rig.triggers.base import TriggerOutput
from rig.triggers.factory import build_trigger
from rig.triggers.gpio import GpiodTrigger

CHIP = "/dev/gpiochip0"
FB = "/dev/gpiochip1"


def config(n: int, *, focus: bool = True, feedback: bool = False, active_low: bool = False) -> GpiodConfig:
    """``n`` channels: release line ``2c``, focus line ``2c + 1``, feedback input ``c`` on a second chip."""
    return GpiodConfig(
        chip=CHIP,
        release_lines={c: 2 * c for c in range(n)},
        focus_lines={c: 2 * c + 1 for c in range(n)} if focus else {},
        feedback_chip=FB if feedback else None,
        feedback_lines={c: c for c in range(n)} if feedback else {},
        active_low=active_low,
    )


def release_changes(fake: FakeGpiod, cfg: GpiodConfig, since: int, *, active: bool = True) -> dict[int, int]:
    """``{channel: chip time}`` of the release lines that went to ``active`` in ``fake.changes[since:]``."""
    ch_of = {off: c for c, off in cfg.release_lines.items()}
    return {ch_of[x.offset]: x.timestamp_ns for x in fake.changes[since:]
            if x.chip == cfg.chip and x.offset in ch_of and x.active == active}


def test_one_request_and_one_set_values_per_edge():
    cfg = config(24)  # 48 lines: one request
    fake = FakeGpiod.for_config(cfg)
    trig = GpiodTrigger(cfg, gpiod_module=fake)
    assert isinstance(trig, TriggerOutput) and trig.channels == tuple(range(24))
    trig.open()
    trig.open()  # idempotent
    assert fake.count("request_lines") == 1 and sorted(fake.calls[0][2]) == list(range(48))
    assert fake.consumer_of(CHIP, 0) == "hairbooth"
    n0, k0 = fake.count("set_values"), len(fake.changes)
    report = trig.fire(range(24), pulse_ms=3)
    assert fake.count("set_values") - n0 == 2  # one call asserts all 24, one releases all 24
    on, off = release_changes(fake, cfg, k0), release_changes(fake, cfg, k0, active=False)
    assert sorted(on) == sorted(off) == list(range(24))
    assert len(set(on.values())) == 1 and len(set(off.values())) == 1  # every line of an edge at one instant
    assert 3.0 <= (next(iter(off.values())) - next(iter(on.values()))) / 1e6 < 50
    assert report.channels == tuple(range(24)) and report.spread_ms == 0.0 and report.feedback_ns == {}
    assert all(report.released_ns[c] > report.asserted_ns[c] for c in range(24))
    assert fake.active_outputs(CHIP) == []


def test_focus_sets_all_focus_lines_in_one_call():
    cfg = config(8)
    fake = FakeGpiod.for_config(cfg)
    with GpiodTrigger(cfg, gpiod_module=fake) as trig:
        n0 = fake.count("set_values")
        trig.focus([1, 3, 5], True)
        assert fake.count("set_values") == n0 + 1
        assert fake.active_outputs(CHIP) == [3, 7, 11]
        assert trig.health().details["focused"] == [1, 3, 5]
        trig.focus([3], False)
        assert fake.active_outputs(CHIP) == [3, 11]
    assert fake.active_outputs(CHIP) == [] and fake.consumer_of(CHIP, 3) is None  # close released everything


def test_focus_without_focus_lines_is_a_no_op_and_unknown_channels_raise():
    cfg = config(4, focus=False)
    fake = FakeGpiod.for_config(cfg)
    trig = GpiodTrigger(cfg, gpiod_module=fake)
    trig.focus([0, 1], True)
    assert fake.count("set_values") == 0
    with pytest.raises(UnknownChannelError, match=r"channel\(s\) \[9\] have no release line") as ei:
        trig.fire([0, 9], pulse_ms=1)
    assert isinstance(ei.value, ValueError) and isinstance(ei.value, TriggerError)
    trig.close()


def test_delays_group_equal_channels_into_rounds():
    cfg = config(6)
    fake = FakeGpiod.for_config(cfg)
    trig = GpiodTrigger(cfg, gpiod_module=fake)
    trig.open()
    n0, k0 = fake.count("set_values"), len(fake.changes)
    report = trig.fire(range(6), pulse_ms=2, delays_ms={4: 6.0, 5: 6.0})
    # rounds at 0 (assert 0-3), 2 (release 0-3), 6 (assert 4, 5), 8 (release 4, 5): four calls, not twelve
    assert fake.count("set_values") - n0 == 4
    on = release_changes(fake, cfg, k0)
    assert on[4] == on[5] and on[0] == on[3]
    # the adapter's own stamps (midpoints of its set_values calls, on which it anchors the schedule) keep the
    # delay exactly; the fake stamps an edge somewhere inside its call, so the edges it saw may be closer by up
    # to half the first call's length (microseconds, more when a loaded machine preempts that call)
    assert report.spread_ms == pytest.approx((report.asserted_ns[4] - report.asserted_ns[0]) / 1e6)
    assert 6.0 <= report.spread_ms < 30.0
    lag_ms = (on[4] - on[0]) / 1e6
    assert 5.0 <= lag_ms < 30.0
    trig.close()


def test_more_than_64_lines_use_the_fewest_requests():
    cfg = config(66)  # 132 lines: 64 + 64 + 4, release lines first
    fake = FakeGpiod.for_config(cfg)
    trig = GpiodTrigger(cfg, gpiod_module=fake)
    trig.open()
    assert fake.count("request_lines") == 3 and trig.health().details["requests"] == 3
    n0, k0 = fake.count("set_values"), len(fake.changes)
    report = trig.fire(range(66), pulse_ms=2)
    assert fake.count("set_values") - n0 == 4  # 66 release lines live in two requests: two calls per edge
    assert sorted(release_changes(fake, cfg, k0)) == list(range(66))
    assert report.spread_ms < 5.0
    trig.close()


def test_feedback_times_come_from_the_edge_events():
    cfg = config(10, feedback=True)
    fake = FakeGpiod.for_config(cfg, flash_delay_ms=3.0)
    trig = GpiodTrigger(cfg, gpiod_module=fake, feedback_timeout_ms=50)
    trig.open()
    assert fake.count("request_lines") == 2 and fake.consumer_of(FB, 0) == "hairbooth-feedback"
    k0 = len(fake.changes)
    report = trig.fire(range(10), pulse_ms=2)
    on = release_changes(fake, cfg, k0)
    assert sorted(report.feedback_ns) == list(range(10))
    for c in range(10):  # the flash edge is exactly 3 ms after the chip saw the release line go active
        assert report.feedback_ns[c] - on[c] == 3_000_000
    assert report.feedback_spread_ms == pytest.approx((max(on.values()) - min(on.values())) / 1e6)
    trig.close()


def test_feedback_spread_follows_the_flash_jitter():
    cfg = config(20, feedback=True)
    fake = FakeGpiod.for_config(cfg, flash_delay_ms=4.0, flash_jitter_ms=0.5, seed=3)
    trig = GpiodTrigger(cfg, gpiod_module=fake, feedback_timeout_ms=50)
    trig.open()
    report = trig.fire(range(20), pulse_ms=2)
    lags = [(report.feedback_ns[c] - report.asserted_ns[c]) / 1e6 for c in range(20)]
    assert 2.0 < min(lags) and max(lags) < 10.0
    assert 0.3 < report.feedback_spread_ms < 5.0  # 20 draws of sigma 0.5 ms spread well over a third of a ms
    trig.close()


def test_missing_feedback_is_reported_not_raised():
    cfg = config(4, feedback=True)
    fake = FakeGpiod.for_config(cfg, feedback=False)  # feedback inputs requested but nothing wired to them
    fake.wire_feedback(CHIP, cfg.release_lines[0], FB, cfg.feedback_lines[0])
    trig = GpiodTrigger(cfg, gpiod_module=fake, feedback_timeout_ms=15)
    report = trig.fire(range(4), pulse_ms=1)
    assert sorted(report.feedback_ns) == [0]
    h = trig.health()
    assert h.ok and h.details["missing_feedback"] == [1, 2, 3]
    trig.close()


def test_each_camera_closes_its_x_contact_after_its_own_shutter_lag_and_delays_even_them_out():
    cfg = config(3, feedback=True)
    lags = {0: 97.0, 1: 61.0, 2: 80.5}
    fake = FakeGpiod.for_config(cfg, channel_lag_ms=lags)
    trig = GpiodTrigger(cfg, gpiod_module=fake, feedback_timeout_ms=300)
    k0 = len(fake.changes)
    report = trig.fire(range(3), pulse_ms=5)
    on = release_changes(fake, cfg, k0)
    for c, lag in lags.items():  # the X-contact edge is exactly the body's lag after the chip saw its release line go active
        assert report.feedback_ns[c] - on[c] == round(lag * 1e6)
    assert report.feedback_missing == () and report.feedback_spread_ms == pytest.approx(36.0, abs=0.5)
    delays = {0: 0.0, 1: 36.0, 2: 16.5}  # what test-trigger --measure-lag writes: max(lag) - lag
    report = trig.fire(range(3), pulse_ms=5, delays_ms=delays)
    assert report.feedback_spread_ms < 10.0  # from 36 ms to the scheduling error only (loose: a loaded host preempts)
    trig.close()


def test_a_camera_simulator_closes_the_contacts_itself():
    cfg = config(2, feedback=True)
    fake = FakeGpiod.for_config(cfg, feedback="camera", on_release=lambda chans, t: [fake.close_contact(c, t + 7_000_000)
                                                                                      for c in chans if c == 1])
    trig = GpiodTrigger(cfg, gpiod_module=fake, feedback_timeout_ms=30)
    k0 = len(fake.changes)
    report = trig.fire([0, 1], pulse_ms=1)
    assert report.feedback_ns[1] - release_changes(fake, cfg, k0)[1] == 7_000_000  # when the body said it exposed
    assert report.feedback_missing == (0,) and 0 not in report.feedback_ns  # body 0 never exposed: no edge
    fake.close_contact(5, 0)  # a channel without a wired contact is ignored
    trig.close()


def test_stale_feedback_events_are_drained_before_a_fire():
    cfg = config(2, feedback=True)
    fake = FakeGpiod.for_config(cfg, flash_delay_ms=2.0)
    trig = GpiodTrigger(cfg, gpiod_module=fake, feedback_timeout_ms=30)
    trig.open()
    fake.drive(FB, 0, 1)  # a flash fired by hand before the shot
    fake.drive(FB, 0, 0)
    report = trig.fire([0, 1], pulse_ms=1)
    assert report.feedback_ns[0] - report.asserted_ns[0] >= 1_000_000  # the shot's own edge, not the stale one
    trig.close()


def test_busy_line_is_a_clear_error_and_leaks_nothing():
    cfg = config(40)  # 80 lines: the second request hits the busy line
    fake = FakeGpiod.for_config(cfg)
    other = fake.request_lines(CHIP, {(70,): LineSettings(direction=line.Direction.OUTPUT)}, consumer="other-app")
    trig = GpiodTrigger(cfg, gpiod_module=fake)
    with pytest.raises(TriggerError, match=r"^gpiod /dev/gpiochip0: cannot request output lines .* line busy") as ei:
        trig.open()
    assert isinstance(ei.value.__cause__, OSError) and ei.value.__cause__.errno == errno.EBUSY
    assert fake.consumer_of(CHIP, 0) is None  # the first request was released again
    h = trig.health()
    assert not h.ok and h.state == "error" and "line busy" in h.cause
    other.release()
    trig.open()
    assert trig.health().ok
    trig.close()


def test_offsets_beyond_the_chip_and_missing_chips():
    cfg = GpiodConfig(chip=CHIP, release_lines={0: 100})
    with pytest.raises(TriggerError, match="line offset of out range"):
        GpiodTrigger(cfg, gpiod_module=FakeGpiod({CHIP: 64})).open()
    with pytest.raises(TriggerError, match="no such GPIO chip"):
        GpiodTrigger(GpiodConfig(chip="/dev/gpiochip9", release_lines={0: 1}), gpiod_module=FakeGpiod()).open()


def test_active_low_inverts_the_physical_level():
    cfg = config(2, active_low=True)
    fake = FakeGpiod.for_config(cfg)
    trig = GpiodTrigger(cfg, gpiod_module=fake)
    k0 = len(fake.changes)
    trig.open()
    assert all(x.level == 1 and not x.active for x in fake.changes[k0:])  # inactive = high
    k1 = len(fake.changes)
    trig.fire([0], pulse_ms=1)
    first = fake.changes[k1]
    assert (first.offset, first.active, first.level) == (0, True, 0)
    trig.close()


def test_a_failing_edge_releases_every_line():
    cfg = config(3)
    fake = FakeGpiod.for_config(cfg)
    trig = GpiodTrigger(cfg, gpiod_module=fake)
    trig.open()
    req = trig._requests[0]
    real = req.set_values
    calls = {"n": 0}

    def flaky(values):
        calls["n"] += 1
        if calls["n"] == 2:  # the releasing edge fails once
            raise OSError(errno.EIO, "Input/output error")
        real(values)

    req.set_values = flaky
    with pytest.raises(TriggerError, match="release pulse failed: Input/output error"):
        trig.fire(range(3), pulse_ms=1)
    assert fake.active_outputs(CHIP) == []  # no shutter left held
    assert trig.health().cause == "release pulse failed: Input/output error"
    trig.close()


def test_on_release_reports_the_fired_channels():
    cfg = config(5)
    seen: list[tuple[tuple[int, ...], int]] = []
    fake = FakeGpiod.for_config(cfg, on_release=lambda chans, t: seen.append((chans, t)))
    trig = GpiodTrigger(cfg, gpiod_module=fake)
    report = trig.fire([4, 1, 2], pulse_ms=1)
    assert [s[0] for s in seen] == [(1, 2, 4)]
    assert abs(seen[0][1] - report.asserted_ns[1]) < 5_000_000
    trig.close()
    trig.close()
    assert trig.health().state == "closed"


def test_factory_builds_the_gpiod_adapter_over_a_transport():
    cfg = config(3)
    fake = FakeGpiod.for_config(cfg)
    trig = build_trigger(TriggerConfig(backend="gpiod", simulated=True, gpiod=cfg), transport=fake)
    assert isinstance(trig, GpiodTrigger)
    trig.fire([0, 1, 2], pulse_ms=1)
    trig.close()
    with pytest.raises(TriggerError, match="simulated is true but no simulated gpiod transport"):
        build_trigger(TriggerConfig(backend="gpiod", simulated=True, gpiod=cfg))
    with pytest.raises(TriggerError, match=r"no \[trigger.gpiod\] section"):
        build_trigger(TriggerConfig(backend="gpiod"), transport=fake)


def test_outputs_and_feedback_span_chips():
    chips = ("/dev/gpiochip0", "/dev/gpiochip1", "/dev/gpiochip2")
    # 6 cameras: two on the SoC's own chip (bare offsets), two on each of two expanders; feedback on two chips
    cfg = GpiodConfig(chip=chips[0],
                      release_lines={0: 0, 1: 1, 2: "gpiochip1:0", 3: "gpiochip1:1", 4: "gpiochip2:5", 5: "gpiochip2:6"},
                      focus_lines={0: 10, 1: 11, 2: "gpiochip1:10", 3: "gpiochip1:11", 4: "gpiochip2:15", 5: "gpiochip2:16"},
                      feedback_chip="/dev/gpiochip3", feedback_lines={0: 0, 1: 1, 2: 2, 3: 3, 4: "gpiochip1:20",
                                                                      5: "gpiochip1:21"})
    fake = FakeGpiod.for_config(cfg)
    trig = GpiodTrigger(cfg, gpiod_module=fake)
    assert trig.name == "gpiod " + " + ".join(chips) and trig.health().details["chips"] == list(chips)
    trig.open()
    outputs = [(c[1], sorted(c[2])) for c in fake.calls if c[0] == "request_lines"]
    assert outputs[:3] == [(chips[0], [0, 1, 10, 11]), (chips[1], [0, 1, 10, 11]), (chips[2], [5, 6, 15, 16])]
    assert sorted(outputs[3:]) == [("/dev/gpiochip1", [20, 21]), ("/dev/gpiochip3", [0, 1, 2, 3])]  # feedback inputs
    trig.focus(range(6), True)
    assert [fake.active_outputs(c) for c in chips] == [[10, 11], [10, 11], [15, 16]]
    trig.focus(range(6), False)
    n0, k0 = fake.count("set_values"), len(fake.changes)
    report = trig.fire(range(6), pulse_ms=2, delays_ms={3: 4.0})
    # rounds: t=0 (5 channels on 3 chips), t=2 ms (their release), t=4 ms (channel 3), t=6 ms: one call per chip touched
    assert fake.count("set_values") - n0 == 3 + 3 + 1 + 1
    on = {(x.chip, x.offset) for x in fake.changes[k0:] if x.active}
    assert on == {(chips[0], 0), (chips[0], 1), (chips[1], 0), (chips[1], 1), (chips[2], 5), (chips[2], 6)}
    assert report.asserted_ns[3] > report.released_ns[2]  # channel 3 waited out its delay on its own chip
    assert sorted(report.feedback_ns) == list(range(6)) and report.feedback_missing == ()  # both feedback chips read
    assert all(fake.active_outputs(c) == [] for c in chips)
    trig.close()
    assert all(fake.consumer_of(c, o) is None for c, o in [(chips[1], 0), ("/dev/gpiochip1", 20)])


def test_a_missing_chip_names_it():
    cfg = GpiodConfig(release_lines={0: 0, 1: "gpiochip9:3"})
    fake = FakeGpiod({"/dev/gpiochip0": 8})
    trig = GpiodTrigger(cfg, gpiod_module=fake)
    with pytest.raises(TriggerError, match=r"cannot request output lines \[3\] on /dev/gpiochip9"):
        trig.open()
    assert fake.consumer_of("/dev/gpiochip0", 0) is None  # the first chip's request was given back
