"""Shot kinds: a calibration shot is stored like any other, named as one in its manifest, and never queued for the
hair pipeline — not when it ends, not when a restart resumes it, not when a restart finds it unqueued."""

from __future__ import annotations

import json

import pytest

from capture.daemon import NotAHairShoot
from capture.kinds import SHOT_KINDS, UnknownShotKind, shot_kind
from capture.state import ShotState
from recon.shoot import load_shoot

S = ShotState


class SimulatedCrash(BaseException):
    """Stands in for kill -9: not an Exception, so no handler of the daemon catches it."""


def test_a_calibration_shot_is_stored_with_its_kind_and_never_queued(make_daemon) -> None:
    d, _rig = make_daemon(3)
    cal = d.shoot_and_wait(20, kind="calibration")
    assert cal.state is S.STORED and cal.kind == "calibration" and cal.to_json()["kind"] == "calibration"
    shoot = load_shoot(cal.shoot_dir)  # recon's validator takes the kind in the capture section
    assert shoot.manifest.capture["kind"] == "calibration" and len(shoot.manifest.ok_cameras) == 3
    assert d.queue.jobs() == []
    hair = d.shoot_and_wait(20)
    assert hair.kind == "hair" and load_shoot(hair.shoot_dir).manifest.capture["kind"] == "hair"
    assert d.queue.wait_idle(10) and [(j.shoot_id, j.state) for j in d.queue.jobs()] == [(hair.shot_id, "done")]
    rows = {s["id"]: s for s in d.shots()}
    assert (rows[cal.shot_id]["kind"], rows[cal.shot_id]["pipeline"]) == ("calibration", None)
    assert (rows[hair.shot_id]["kind"], rows[hair.shot_id]["pipeline"]["state"]) == ("hair", "done")
    assert d.shot(cal.shot_id)["kind"] == "calibration" and d.shot(hair.shot_id)["kind"] == "hair"
    with pytest.raises(NotAHairShoot, match="is a calibration shoot: the hair pipeline does not run on it"):
        d.rerun_pipeline(cal.shot_id)
    assert d.queue.jobs(shoot_id=cal.shot_id) == []
    with pytest.raises(UnknownShotKind, match="unknown shot kind 'portrait'"):
        d.shoot("portrait")
    assert d.busy is None  # nothing was started
    d.stop()
    d2, _ = make_daemon(3)  # a restart: the unqueued calibration shoot stays unqueued
    assert d2.queue.wait_idle(10)
    assert [j.shoot_id for j in d2.queue.jobs()] == [hair.shot_id]


def test_a_failed_calibration_shot_keeps_its_kind(make_daemon) -> None:
    d, _rig = make_daemon(2, faults={1: "missing", 2: "missing"})
    r = d.shoot_and_wait(20, kind="calibration")
    assert r.state is S.FAILED and r.kind == "calibration"
    (row,) = d.shots()
    assert row["where"] == "failed" and row["kind"] == "calibration"
    journal = json.loads((d.store.failed_dir / r.shot_id / "journal.json").read_text())
    assert journal["kind"] == "calibration"


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
@pytest.mark.parametrize("point", ["collected", "manifest-written", "committed"])
def test_a_calibration_shot_resumed_after_a_crash_is_not_queued(make_daemon, point: str) -> None:
    def crash(name: str) -> None:
        if name == point:
            raise SimulatedCrash(name)

    d, _rig = make_daemon(3, checkpoint=crash)
    sid = d.shoot(kind="calibration")
    d._shot_thread.join(10)  # the thread died of the "kill"
    assert sid not in d._results
    d._shot = None
    d.stop()
    d2, _ = make_daemon(3)
    if point == "committed":  # already in shoots/: found unqueued at the start, and left so
        assert d2.resumed == []
    else:  # resumed from staging/ (its journal names the kind)
        (res,) = d2.resumed
        assert res.shot_id == sid and res.state is S.STORED and res.kind == "calibration"
    assert load_shoot(d2.store.shoots_dir / sid).manifest.capture["kind"] == "calibration"
    assert d2.queue.wait_idle(10) and d2.queue.jobs() == []
    hair = d2.shoot_and_wait(20)  # while a hair shot after it is queued as usual
    assert d2.queue.wait_idle(10) and [j.shoot_id for j in d2.queue.jobs()] == [hair.shot_id]


def test_shot_kind_reads_the_manifest_then_the_journal_and_defaults_to_hair() -> None:
    assert SHOT_KINDS == ("hair", "calibration")
    assert shot_kind({"capture": {"kind": "calibration"}}) == "calibration"
    assert shot_kind({"capture": {"kind": "hair"}}, {"kind": "calibration"}) == "hair"
    assert shot_kind({"capture": {}}, {"kind": "calibration"}) == "calibration"
    assert shot_kind({"status": "complete"}) == "hair"  # a shoot not made by the daemon
    assert shot_kind({"capture": {"kind": "selfie"}}) == "hair"  # not a kind this daemon knows: not trusted
    assert shot_kind(None, None) == "hair" and shot_kind({"capture": "broken"}) == "hair"
