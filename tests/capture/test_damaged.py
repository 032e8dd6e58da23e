"""A damaged shoot is listed as damaged: a manifest that does not read or does not pass the schema makes its
row say why (one line) while the other shoots list as usual, and its own answer is JSON, never a 500.

Through the real daemon over the fake card rig and the control API app (``capture.api.create_app``)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from capture.api import create_app
from capture.store import checked_manifest, manifest_missing, manifest_status
from recon.shoot import MAX_NESTING

DEEP = 100_000


def _edit(change: Callable[[dict[str, Any]], Any]) -> Callable[[str], str]:
    def damage(text: str) -> str:
        m = json.loads(text)
        change(m)
        return json.dumps(m)
    return damage


#: name -> (the damage, done to the manifest's text; what the damaged line says after "manifest.json: ")
DAMAGE: dict[str, tuple[Callable[[str], str], str]] = {
    "cameras-not-a-list": (lambda _: '{"cameras": "x"}', "format must be 'hairbooth-shoot'"),
    "cameras-a-string": (_edit(lambda m: m.update(cameras="x")), "cameras must be a non-empty list"),
    "not-json": (lambda t: t[: len(t) // 2], "not valid JSON"),
    "not-utf8": (lambda t: "\udcff", "not valid JSON"),
    "top-level-list": (lambda _: "[1, 2, 3]", "top level must be a JSON object"),
    "wrong-camera-type": (_edit(lambda m: m["cameras"][0].update(position="one")),
                          "cameras[0]: position must be an integer >= 0, got 'one'"),
    "camera-not-an-object": (_edit(lambda m: m["cameras"].__setitem__(1, 7)), "cameras[1] must be an object"),
    "missing-status": (_edit(lambda m: m.pop("status")), "status must be one of"),
    "missing-cameras": (_edit(lambda m: m.pop("cameras")), "cameras must be a non-empty list"),
    "capture-not-an-object": (_edit(lambda m: m.update(capture=[1])), "capture must be an object when present"),
    "deeply-nested": (lambda _: "[" * DEEP + "]" * DEEP, f"nested deeper than {MAX_NESTING} levels"),
    "nested-in-capture": (_edit(lambda m: m["capture"].update(x=json.loads("[" * 200 + "]" * 200))),
                          f"nested deeper than {MAX_NESTING} levels"),
}


@pytest.fixture
def three_shots(make_daemon) -> tuple[TestClient, Any, list[str]]:
    d, _rig = make_daemon(3, faults={3: "no-frame"})
    client = TestClient(create_app(d))
    ids = [d.shoot_and_wait(20).shot_id for _ in range(3)]
    assert d.queue.wait_idle(20)
    return client, d, ids


def _write(path: Path, text: str) -> None:
    path.write_bytes(text.encode("utf-8", "surrogateescape"))


@pytest.mark.parametrize("kind", sorted(DAMAGE))
def test_a_damaged_shoot_is_listed_as_damaged_and_the_others_as_usual(three_shots, kind: str) -> None:
    client, d, ids = three_shots
    before = {r["id"]: r for r in client.get("/api/shots").json()["shots"]}
    assert sorted(before) == sorted(ids) and all(r["damaged"] is None for r in before.values())
    assert all(r["status"] == "partial" and r["cameras_ok"] == 2 for r in before.values())
    bad = ids[1]
    damage, says = DAMAGE[kind]
    mpath = d.store.shoots_dir / bad / "manifest.json"
    _write(mpath, damage(mpath.read_text(encoding="utf-8")))

    r = client.get("/api/shots")
    assert r.status_code == 200, r.text
    rows = {row["id"]: row for row in r.json()["shots"]}
    assert sorted(rows) == sorted(ids)
    why = rows[bad]["damaged"]
    assert isinstance(why, str) and why.startswith("manifest.json: ") and says in why, why
    assert "\n" not in why and len(why) <= 240
    assert rows[bad]["status"] is None and rows[bad]["cameras"] == 0 and rows[bad]["where"] == "stored"
    for sid in ids:
        if sid != bad:
            assert rows[sid] == before[sid]

    one = client.get(f"/api/shots/{bad}")
    assert one.status_code == 200, one.text
    info = one.json()
    assert info["damaged"] == why and info["manifest"] is None and "manifest.json" in info["files"]
    assert client.get(f"/api/shots/{ids[0]}").json()["damaged"] is None

    # the library view agrees, and the helpers built on it do not fail either
    folder = d.store.shoots_dir / bad
    assert checked_manifest(folder) == (None, why)
    assert manifest_status(folder) is None and manifest_missing(folder) == {}
    assert d.store.manifest(bad) is None
    assert manifest_status(d.store.shoots_dir / ids[0]) == "partial"
    missing = manifest_missing(d.store.shoots_dir / ids[0])
    assert list(missing) == ["SNT0003"] and isinstance(missing["SNT0003"], str) and missing["SNT0003"]


def test_a_shoot_without_a_manifest_is_not_damaged(tmp_path: Path) -> None:
    assert checked_manifest(tmp_path) == (None, None)


def test_the_daemon_restarts_over_a_store_with_damaged_shoots(make_daemon, tmp_path: Path) -> None:
    d, _rig = make_daemon(2)
    ids = [d.shoot_and_wait(20).shot_id for _ in range(2)]
    assert d.queue.wait_idle(20)
    d.stop()
    _write(d.store.shoots_dir / ids[0] / "manifest.json", "[" * DEEP)
    crashed = "20000101-000000-dead"  # a shot left in staging whose journal is nested too deep
    (d.store.staging_dir / crashed).mkdir()
    _write(d.store.staging_dir / crashed / "journal.json", "[" * DEEP + "]" * DEEP)
    again, _ = make_daemon(2)  # same tmp_path, so the same store
    rows = {r["id"]: r for r in again.shots()}
    assert rows[ids[0]]["damaged"] == f"manifest.json: nested deeper than {MAX_NESTING} levels"
    assert rows[ids[1]]["damaged"] is None and rows[ids[1]]["status"] == "complete"
    # the unreadable journal was replaced by a stub, and the shot failed with a manifest that passes the schema
    assert rows[crashed]["where"] == "failed" and rows[crashed]["state"] == "failed"
    assert rows[crashed]["status"] == "failed" and rows[crashed]["damaged"] is None


def test_a_damaged_shoot_is_refused_a_pipeline_rerun_and_not_queued_at_start(make_daemon) -> None:
    from tests.capture.test_api import API, _auth
    from tests.capture.test_api import CONSOLE as TOKEN

    d, _rig = make_daemon(2, api=API)
    ids = [d.shoot_and_wait(20).shot_id for _ in range(2)]
    assert d.queue.wait_idle(20)
    _write(d.store.shoots_dir / ids[0] / "manifest.json", '{"cameras": "x"}')
    with TestClient(create_app(d)) as client:
        r = client.post(f"/api/shots/{ids[0]}/pipeline", headers=_auth(TOKEN))
        assert r.status_code == 409
        assert r.json() == {"error": f"shot {ids[0]} is damaged (manifest.json: format must be 'hairbooth-shoot', got None "
                                     "(and 7 more problem(s))): the pipeline cannot run on it"}
        assert client.post(f"/api/shots/{ids[1]}/pipeline", headers=_auth(TOKEN)).status_code == 202
    assert d.queue.wait_idle(20)
    d.stop()
    # a damaged shoot the queue never knew (a crash between commit and enqueue) is not queued at start, a
    # healthy one is
    unknown = {"20000101-000000-bad0": '{"cameras": "x"}',
               "20000101-000000-900d": (d.store.shoots_dir / ids[1] / "manifest.json").read_text()}
    for sid, text in unknown.items():
        shutil.copytree(d.store.shoots_dir / ids[1], d.store.shoots_dir / sid)
        _write(d.store.shoots_dir / sid / "manifest.json", text)
    again, _ = make_daemon(2)  # the same store
    assert again.queue.wait_idle(20)
    known = again.queue.known_shoots()
    assert "20000101-000000-900d" in known and "20000101-000000-bad0" not in known
