"""The shoot store: atomic commit, safe file lookup, and resuming a shot interrupted at every step."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from capture.state import ShotState
from capture.store import ShootStore, ShotNotFound, StoreError
from recon.shoot import load_shoot

S = ShotState


class SimulatedCrash(BaseException):
    """Stands in for kill -9: not an Exception, so no handler of the daemon catches it."""


def test_commit_is_one_rename_and_refuses_a_folder_without_manifest(tmp_path: Path) -> None:
    store = ShootStore(tmp_path / "store")
    st = store.begin("20260101-000000-abcd", {"state": "idle", "history": [], "cameras": {}})
    (st.shoot_dir / "images").mkdir(parents=True)
    with pytest.raises(StoreError, match=r"without manifest\.json"):
        store.commit(st)
    (st.shoot_dir / "manifest.json").write_text("{}")
    dest = store.commit(st)
    assert dest == store.shoots_dir / "20260101-000000-abcd" and (dest / "manifest.json").is_file()
    assert list(store.staging_dir.iterdir()) == []
    with pytest.raises(StoreError, match="already exists"):
        store.begin("20260101-000000-abcd", {})
    assert store.locate("20260101-000000-abcd") == ("stored", dest)
    with pytest.raises(ShotNotFound):
        store.locate("../etc")


def test_staged_lists_interrupted_shots_even_without_a_journal(tmp_path: Path) -> None:
    store = ShootStore(tmp_path)
    store.begin("20260101-000000-0001", {"state": "firing", "history": [{"state": "idle", "at": "x"}], "cameras": {}})
    (store.staging_dir / "20260101-000000-0002").mkdir()  # killed between mkdir and the first journal write
    staged = {s.shot_id: s for s in store.staged()}
    assert staged["20260101-000000-0001"].journal["state"] == "firing"
    assert "journal_error" in staged["20260101-000000-0002"].journal


def test_safe_file_rejects_everything_outside_the_shoot(tmp_path: Path) -> None:
    store = ShootStore(tmp_path / "store")
    st = store.begin("20260101-000000-abcd", {"state": "idle", "history": [], "cameras": {}})
    (st.shoot_dir / "images").mkdir(parents=True)
    (st.shoot_dir / "images" / "a.jpg").write_bytes(b"x")
    (st.shoot_dir / "manifest.json").write_text("{}")
    secret = tmp_path / "secret.txt"
    secret.write_text("s")
    os.symlink(secret, st.shoot_dir / "images" / "link.jpg")
    dest = store.commit(st)
    assert store.safe_file("20260101-000000-abcd", "images/a.jpg") == (dest / "images" / "a.jpg").resolve()
    for bad in ("../../secret.txt", "/etc/passwd", "images/../../x", "images/link.jpg", "", "images//a.jpg",
                "images\\a.jpg", "images/missing.jpg", "images"):
        with pytest.raises(ShotNotFound):
            store.safe_file("20260101-000000-abcd", bad)


CRASH_POINTS = {
    # checkpoint -> (state after the restart, cameras stored)
    "begun": (S.FAILED, 0),
    "armed": (S.FAILED, 0),
    "before-fire": (S.FAILED, 0),
    "after-fire": (S.STORED, 5),
    "frame-1": (S.STORED, 5),
    "frame-3": (S.STORED, 5),
    "collected": (S.STORED, 5),
    "verified": (S.STORED, 5),
    "manifest-written": (S.STORED, 5),
    "committed": (S.STORED, 5),
}


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
@pytest.mark.parametrize("point", list(CRASH_POINTS))
def test_restart_resumes_or_fails_a_shot_killed_at_each_step(make_daemon, point: str) -> None:
    def crash(name: str) -> None:
        if name == point:
            if name.startswith("frame-"):  # a writer killed mid-file leaves its temporary behind
                images = next(d.store.staging_dir.iterdir()) / "shoot" / "images"
                (images / ".pos05_SNT0005.jpg.tmp4242").write_bytes(b"\xff\xd8half")
            raise SimulatedCrash(name)

    d, _rig = make_daemon(5, checkpoint=crash)
    sid = d.shoot()
    d._shot_thread.join(10)  # the thread died of the "kill"
    assert not d._shot_thread.is_alive() and sid not in d._results
    d._shot = None  # the process is gone; only the store and the cards are left
    # nothing half-written is presented: shoots/ holds only whole shoots
    for p in d.store.shoots_dir.iterdir():
        load_shoot(p)
    d.stop()

    d2, _rig2 = make_daemon(5)  # the restarted daemon: same store and the same cards
    want_state, want_ok = CRASH_POINTS[point]
    if point == "committed":  # the rename had happened: nothing to resume, but the shoot still gets queued
        assert d2.resumed == []
        assert d2.queue.wait_idle(10) and d2.queue.latest_for(sid).state == "done"
        assert d2.shoot_and_wait(20).state is S.STORED
        return
    (result,) = d2.resumed
    assert result.shot_id == sid and result.state is want_state, result.note
    assert list(d2.store.staging_dir.iterdir()) == []
    if want_state is S.STORED:
        shoot = load_shoot(d2.store.shoots_dir / sid)
        assert len(shoot.manifest.ok_cameras) == want_ok
        hist = [h["state"] for h in shoot.manifest.capture["history"]]
        assert "resuming" in hist and hist[-1] == "stored", hist
        assert shoot.manifest.capture["resumed"][0]["from"] in ("firing", "collecting", "verifying", "storing")
        assert not list((d2.store.shoots_dir / sid).rglob(".*tmp*"))
        assert d2.queue.wait_idle(10) and d2.queue.latest_for(sid).state == "done"
    else:
        folder = d2.store.failed_dir / sid
        m = json.loads((folder / "shoot" / "manifest.json").read_text())
        assert m["status"] == "failed" and m["capture"]["state"] == "failed"
        assert m["capture"]["note"], "a failed shot says why"
        assert json.loads((folder / "journal.json").read_text())["state"] == "failed"
        if point == "before-fire":
            assert "no camera delivered a usable frame" in m["capture"]["note"]
        else:
            assert "nothing was taken" in m["capture"]["note"]
    assert d2.shoot_and_wait(20).state is S.STORED  # and the rig shoots again


def test_restart_between_commit_rename_and_staging_cleanup(make_daemon) -> None:
    d, _rig = make_daemon(3)
    r = d.shoot_and_wait(20)
    d.stop()
    # what a kill right after os.rename(staging/<id>/shoot, shoots/<id>) leaves: the journal, no shoot folder
    journal = {"shoot_id": r.shot_id, "state": "storing", "cameras": {},
               "history": [{"state": s, "at": "2026-01-01T00:00:00+00:00", "note": ""}
                           for s in ("idle", "arming", "firing", "collecting", "verifying", "storing")]}
    (d.store.staging_dir / r.shot_id).mkdir()
    (d.store.staging_dir / r.shot_id / "journal.json").write_text(json.dumps(journal))
    d2, _ = make_daemon(3)
    (res,) = d2.resumed
    assert res.state is S.STORED and res.shoot_dir == d2.store.shoots_dir / r.shot_id
    assert list(d2.store.staging_dir.iterdir()) == []


def _killed_after_collecting_with_frame_2_damaged(make_daemon):
    """A 3-camera shot killed once every frame was staged, then camera 2's staged frame damaged on disk
    (its checksum no longer matches, so a restart must fetch it from the card again). Returns the rig."""
    def crash(name: str) -> None:
        if name == "collected":
            raise SimulatedCrash(name)

    d, rig = make_daemon(3, checkpoint=crash)
    sid = d.shoot()
    d._shot_thread.join(10)
    d._shot = None
    d.stop()
    victim = d.store.staging_dir / sid / "shoot" / "images" / "pos02_SNT0002.jpg"
    victim.write_bytes(victim.read_bytes()[:100])
    return rig


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_resume_refetches_a_frame_whose_file_was_lost(make_daemon) -> None:
    _killed_after_collecting_with_frame_2_damaged(make_daemon)
    d2, rig2 = make_daemon(3)
    (result,) = d2.resumed
    assert result.state is S.STORED
    assert ("list_frames", "camera-SNT0002") in rig2.camera_at(2).calls
    assert ("list_frames", "camera-SNT0001") not in rig2.camera_at(1).calls
    load_shoot(result.shoot_dir)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_a_driver_error_on_resume_fails_that_camera_not_the_restart(make_daemon) -> None:
    rig = _killed_after_collecting_with_frame_2_damaged(make_daemon)
    for meta in rig.camera_at(2).card.glob("*.jpg.json"):
        meta.write_text("")  # the card to fetch it from again has a listing the driver cannot parse
    d2, _ = make_daemon(3)
    (result,) = d2.resumed
    assert result.state is S.INCOMPLETE, result.note
    assert list(result.missing) == ["SNT0002"] and "driver error: JSONDecodeError" in result.missing["SNT0002"]
    assert len(load_shoot(result.shoot_dir).manifest.ok_cameras) == 2
    assert d2.shoot_and_wait(20).state is not S.FAILED  # the daemon is up and shoots again
