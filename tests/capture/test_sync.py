"""The sync levels (capture.sync): the feedback spread check, the EXIF window check, clock warnings, old manifests."""

from __future__ import annotations

import json

import pytest

from capture.lag import ChannelLag, equalising_delays, measure_lags
from capture.sync import clock_warning, exif_sync, feedback_epoch, feedback_rejections
from recon.shoot import parse_manifest
from rig.triggers.base import FireReport

T0 = 1_797_602_000.0  # a trigger time, epoch s
CLOCK = {"offset_s": 0.8, "uncertainty_s": 0.5, "was_set": False, "widget": "datetime"}


def test_feedback_exposures_within_the_limit_pass_and_a_late_one_is_named() -> None:
    on_time = {f"SN{i}": T0 + 0.097 + 0.0004 * i for i in range(5)}  # within 2 ms
    late, spread = feedback_rejections(on_time, 20.0)
    assert late == {} and spread == pytest.approx(1.6, abs=1e-3)
    late, spread = feedback_rejections({**on_time, "SN9": T0 + 0.097 + 0.040}, 20.0)
    assert list(late) == ["SN9"] and spread == pytest.approx(1.6, abs=1e-3)
    assert late["SN9"] == "its X-contact closed +39.2 ms from the other cameras' median (spread limit 20 ms)"
    assert "\n" not in late["SN9"]


def test_feedback_times_are_converted_with_the_clocks_read_at_the_fire() -> None:
    assert feedback_epoch(5_097_000_000, monotonic_ns=5_000_000_000, epoch=T0) == pytest.approx(T0 + 0.097)


def test_exif_inside_the_window_passes_as_exif() -> None:
    exif = {"epoch": T0 + 0.8 + 0.1, "resolution_s": 0.01, "text": "2026-12-18 14:33:20.90"}  # camera clock 0.8 s ahead
    sync, why = exif_sync(exif, CLOCK, trigger_epoch=T0, frame_s=5.0, tolerance_s=2.0)
    assert why is None and sync.level == "exif" and sync.exposure_time == pytest.approx(T0 + 0.1)
    assert "offset +0.80 ± 0.51 s read back at arm" in sync.how


@pytest.mark.parametrize(("dt", "words"), [(-10.0, "10.0 s before the trigger"), (9.1, "9.1 s after the trigger")])
def test_exif_outside_the_window_is_rejected_in_one_line(dt: float, words: str) -> None:
    exif = {"epoch": T0 + 0.8 + dt, "resolution_s": 0.01, "text": "x"}
    _, why = exif_sync(exif, CLOCK, trigger_epoch=T0, frame_s=5.0, tolerance_s=2.0)
    assert why is not None and words in why and "camera clock offset +0.80 s at arm; tolerance 2 s" in why
    assert "\n" not in why


def test_without_exif_or_a_readable_clock_the_camera_is_unverified() -> None:
    sync, why = exif_sync(None, CLOCK, trigger_epoch=T0, frame_s=5.0, tolerance_s=2.0)
    assert (sync.level, sync.exposure_time, why) == ("unverified", None, None)
    exif = {"epoch": T0 - 3600, "resolution_s": 0.01, "text": "an hour off"}
    sync, why = exif_sync(exif, None, trigger_epoch=T0, frame_s=5.0, tolerance_s=2.0)
    assert (sync.level, why) == ("unverified", None) and "could not be read" in sync.how


def test_clock_warnings_only_for_clocks_that_kept_their_own_time() -> None:
    assert clock_warning(None) is None and clock_warning({**CLOCK, "was_set": True}) is None
    assert clock_warning(CLOCK) == ("its clock did not take the host's time (it reads +0.8 s off, ± 0.5 s): "
                                    "its EXIF times are corrected by that offset")


def _manifest(**camera: object) -> dict:
    cam = {"position": 1, "serial": "SN1", "file": "images/pos01_SN1.jpg", "timestamp": "2026-12-18T13:00:00+00:00",
           "bytes": 3, "sha256": "0" * 64, "status": "ok", **camera}
    return {"format": "hairbooth-shoot", "version": 1, "shoot_id": "s", "rig_id": "r",
            "calibration": {"dir": "calibration", "ref": "x"}, "trigger_time": "2026-12-18T13:00:00+00:00",
            "status": "complete", "cameras": [cam]}


def test_older_manifests_without_sync_read_as_unverified_and_new_ones_round_trip() -> None:
    problems: list[str] = []
    m = parse_manifest(_manifest(), problems)
    assert problems == [] and m is not None and (m.cameras[0].sync, m.cameras[0].exposure_time) == ("unverified", None)
    new = _manifest(sync="feedback", exposure_time="2026-12-18T13:00:00.097+00:00")
    m = parse_manifest(new, problems)
    assert problems == [] and m is not None and m.cameras[0].sync == "feedback"
    assert json.loads(json.dumps(m.to_json()))["cameras"][0] == {**new["cameras"][0]}
    parse_manifest(_manifest(sync="gps"), problems)
    parse_manifest(_manifest(sync="exif"), problems)
    assert problems == ["manifest: camera pos 1 serial SN1: sync must be one of ('feedback', 'exif', 'unverified'), got 'gps'",
                        "manifest: camera pos 1 serial SN1: sync 'exif' needs an exposure_time"]


# ---------------------------------------------------------------------------------------------- shutter lag
def test_lags_are_measured_from_feedback_and_delays_even_them_out() -> None:
    lags_ms = {0: 97.0, 1: 61.0, 2: 80.5}
    firings = iter(range(3))

    def fire(chans, delays):
        assert delays == {}  # measured without the configured delays
        k = next(firings)
        t = 10_000_000_000 + k * 1_000_000_000
        return FireReport(tuple(chans), {c: t for c in chans}, {c: t + 50_000_000 for c in chans},
                          {c: t + round((lags_ms[c] + (k - 1) * 0.5) * 1e6) for c in chans if not (c == 2 and k == 1)})

    report = measure_lags(fire, [2, 0, 1], shots=3, sleep=lambda s: None)
    assert report.channels[0].median_ms == pytest.approx(97.0) and report.channels[0].spread_ms == pytest.approx(1.0)
    assert report.channels[2].missing == 1 and report.channels[2].median_ms == pytest.approx(80.5)
    assert report.delays_ms == {0: 0.0, 1: 36.0, 2: 16.5}
    assert equalising_delays({0: 10.04, 1: 10.0}) == {0: 0.0, 1: 0.0}
    assert ChannelLag(3, (), 3).to_json()["median_ms"] is None


def test_lags_without_any_feedback_are_refused_clearly() -> None:
    from capture.lag import NoFeedback

    def fire(chans, delays):
        return FireReport(tuple(chans), {c: 0 for c in chans}, {c: 1 for c in chans})

    with pytest.raises(NoFeedback, match="no X-contact feedback for any channel: wire"):
        measure_lags(fire, [0, 1], shots=2, sleep=lambda s: None)
