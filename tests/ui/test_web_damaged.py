"""The console and the booth over a store with a damaged shoot: ``/web/shots`` lists it with ``damaged`` (one
line) and the other shoots as usual, its summary answers JSON saying it is damaged, the booth's result of it
answers JSON, and the console's other views keep working — the real daemon and web app of test_web_server."""

from __future__ import annotations

import json

import pytest

from recon.shoot import MAX_NESTING
from tests.ui.test_web_server import _console, _shoot
from tests.ui.test_web_server import booth as booth  # the fixture, used by name

DEEP = 100_000


@pytest.mark.parametrize(("damage", "says"), [
    ('{"cameras": "x"}', "manifest.json: format must be 'hairbooth-shoot'"),
    ("not json", "manifest.json: not valid JSON"),
    ("[" * DEEP + "]" * DEEP, f"manifest.json: nested deeper than {MAX_NESTING} levels"),
    (None, "manifest.json: cameras must be a non-empty list"),  # None: the real manifest with cameras = "x"
])
def test_console_and_booth_keep_working_over_a_damaged_shoot(booth, damage, says) -> None:
    client, daemon, _ = booth(3)
    _console(client)
    good, bad = _shoot(client, daemon), _shoot(client, daemon)
    mpath = daemon.store.shoots_dir / bad / "manifest.json"
    if damage is None:
        m = json.loads(mpath.read_text())
        m["cameras"] = "x"
        damage = json.dumps(m)
    mpath.write_text(damage)

    r = client.get("/web/shots")
    assert r.status_code == 200, r.text
    rows = {row["id"]: row for row in r.json()["shots"]}
    assert rows[bad]["damaged"].startswith(says) and "\n" not in rows[bad]["damaged"]
    assert rows[bad]["missing"] == [] and rows[bad]["cameras_expected"] == 0
    assert rows[good]["damaged"] is None and rows[good]["status"] == "complete" and rows[good]["cameras_expected"] == 3

    s = client.get(f"/web/shots/{bad}/summary")
    assert s.status_code == 200, s.text
    assert s.json()["damaged"] == rows[bad]["damaged"] and s.json()["images"] == []
    g = client.get(f"/web/shots/{good}/summary").json()
    assert g["damaged"] is None and g["cameras_ok"] == 3 and len(g["images"]) == 3

    for url in ("/web/rig", "/web/faults", "/api/shots", f"/api/shots/{bad}", "/api/health"):
        assert client.get(url).status_code == 200, url
    # the booth: its result of the damaged shoot is JSON (the hairstyle the pipeline wrote, no reference photo)
    res = client.get(f"/web/shots/{bad}/result")
    assert res.status_code == 200, res.text
    assert res.json()["reference"] is None and res.json()["missing"] == []
    assert client.get(f"/web/shots/{good}/result").json()["reference"] is not None
    # and a new shot is taken, stored and listed beside the damaged one
    new = _shoot(client, daemon)
    rows = {row["id"]: row for row in client.get("/web/shots").json()["shots"]}
    assert sorted(rows) == sorted([good, bad, new]) and rows[new]["damaged"] is None and rows[bad]["damaged"]


def test_a_booth_json_nested_too_deep_reads_as_no_decision(booth) -> None:
    client, daemon, _ = booth(3)
    _console(client)
    sid = _shoot(client, daemon)
    (daemon.store.shoots_dir / sid / "booth.json").write_text("[" * DEEP + "]" * DEEP)
    row = next(r for r in client.get("/web/shots").json()["shots"] if r["id"] == sid)
    assert row["decision"] is None and row["damaged"] is None
    s = client.get(f"/web/shots/{sid}/summary")
    assert s.status_code == 200 and s.json()["decision"] is None


@pytest.mark.parametrize("text", ["[" * DEEP + "]" * DEEP, "[1, 2]"])
def test_the_calibration_tab_answers_over_a_damaged_calibration_record(booth, text) -> None:
    client, daemon, _ = booth(3)
    _console(client)
    (daemon.config.calibration_dir / "calibration.json").write_text(text)
    r = client.get("/web/calibration")
    assert r.status_code == 200, r.text
    assert len(r.json()["cameras"]) == 3
