"""The capture node's API (capture.node) and the daemon's remote camera (rig.cameras.remote), in one process.

The node serves card-backed fake cameras; the remote camera talks to it through the app's test client, so
every byte goes through the real routes, auth, error mapping and frame streaming.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from capture.node import NodeCameras, create_node_app
from recon.shoot import parse_manifest
from rig.cameras.base import FrameRef
from rig.cameras.remote import NodeClient, RemoteCamera, read_token
from rig.config import CameraEntry, NodeEntry, RigConfig
from rig.errors import CameraDisconnected, CameraError, CameraNotFound, ConfigError
from rig.secrets import hash_secret, new_token
from tests.capture.fakes import CardCamera

TOKEN = new_token()
TOKEN_HASH = hash_secret(TOKEN)


@pytest.fixture
def node(tmp_path: Path):
    entries = [CameraEntry(serial=f"SNN{p:04d}", position=p, bus=f"usb{p % 2}", trigger_channel=p - 1) for p in (1, 2, 3)]
    faults = {3: "missing"}
    cams = {e.serial: CardCamera(e.serial, e.bus, tmp_path / "cards", fault=faults.get(e.position)) for e in entries}
    by_channel = {e.trigger_channel: e.serial for e in entries}

    def release(channels: tuple[int, ...], t_ns: int) -> list[tuple[int, int]]:
        for ch in channels:
            cams[by_channel[ch]].expose()
        return [(ch, t_ns + 97_000_000) for ch in channels]

    nc = NodeCameras("node7", cams, entries, spool_dir=tmp_path / "spool", keepalive_s=30.0, open_s=2.0, download_s=2.0)
    app = create_node_app(nc, token_hash=TOKEN_HASH, on_release=release)
    with TestClient(app, base_url="http://node7.test") as tc:
        yield nc, tc, cams
    nc.close()


def _remote(tc: TestClient, serial: str = "SNN0001", token: str = TOKEN) -> RemoteCamera:
    return RemoteCamera(NodeClient("node7", "http://node7.test", token, http=tc), serial, bus="usb1")


def test_version_is_open_and_everything_else_needs_the_token(node) -> None:
    _, tc, _ = node
    tc.headers.pop("Authorization", None)
    assert tc.get("/v1/version").json() == {"api": 1, "versions": [1], "node": "node7"}
    for i, headers in enumerate(({}, {"Authorization": "Bearer " + new_token()}, {"Authorization": "Basic abc"},
                                 {"Authorization": "Bearer " + TOKEN[:-1] + ("A" if TOKEN[-1] != "A" else "B")},
                                 {"Authorization": "Bearer not-a-token"})):
        path = "/v1/health" if i % 2 else "/v1/cameras/SNN0001/arm"
        r = tc.get(path, headers=headers) if i % 2 else tc.post(path, headers=headers)
        assert r.status_code == 401 and r.json()["kind"] == "unauthorized" and "token" in r.json()["error"]
    r = tc.get("/v1/health", headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 200 and [c["serial"] for c in r.json()["cameras"]] == ["SNN0001", "SNN0002", "SNN0003"]
    # through the client: a wrong token is a camera error naming the node and the fix
    with pytest.raises(CameraError, match="refused the token"):
        _remote(tc, token=new_token()).status()


def test_an_address_guessing_tokens_is_locked_out(node) -> None:
    _, tc, _ = node
    wrong = {"Authorization": "Bearer " + new_token()}
    for _ in range(5):
        assert tc.get("/v1/health", headers=wrong).status_code == 401
    for headers in (wrong, {"Authorization": f"Bearer {TOKEN}"}):  # locked out: not even checked
        r = tc.get("/v1/health", headers=headers)
        assert r.status_code == 429 and r.json()["kind"] == "rate-limited" and "too many wrong tokens" in r.json()["error"]
        assert 1 <= int(r.headers["Retry-After"]) <= 30
    assert tc.get("/v1/version").status_code == 200  # the version stays open


def test_a_shot_through_the_remote_camera_delivers_the_card_file_checked(node) -> None:
    nc, tc, cams = node
    cam = _remote(tc)
    cam.open()
    assert cam.bus == "node7/usb1" and cam.node == "node7" and cam.port == "node:node7/SNN0001"
    st = cam.status()
    assert st.serial == "SNN0001" and st.connected and st.settings is not None
    cam.apply_settings(st.settings)
    assert cam.read_settings() == st.settings
    cam.arm()
    reading = cam.sync_clock()
    assert reading is not None and "via node node7" in reading.widget
    assert abs(reading.offset_s) < 0.5  # the fake body's 0 s offset plus the node's (same host: ~0)
    ans = cam.client.call("x", "POST", "/v1/mock/release", json={"channels": [0], "t_ns": 5})
    assert ans == {"contacts": [[0, 97_000_005]]}
    ref = cam.wait_frame(2.0)
    frame = cam.download(ref)
    on_card = (Path(cams["SNN0001"].card) / ref.name).read_bytes()
    assert frame.data == on_card and frame.mime == "image/jpeg"
    assert cam.client.frames == 1 and cam.client.rx_bytes == len(on_card) and cam.client.stats()["mb"] > 0
    assert not list(nc.spool_dir.iterdir())  # fetched and verified: dropped from the node's spool
    assert [f.name for f in cam.list_frames()] == [ref.name]
    cam.delete(ref)
    assert cam.list_frames() == [] and cams["SNN0001"].deleted == [ref.name]
    # the camera's own failures keep their meaning across the wire
    with pytest.raises(CameraNotFound, match="not found"):
        _remote(tc, "SNN0003").open()
    with pytest.raises(CameraNotFound, match="not on node node7"):
        _remote(tc, "SNX9999").status()


def test_a_frame_damaged_in_the_spool_or_on_the_wire_is_refused(node) -> None:
    nc, tc, cams = node
    cam = _remote(tc)
    cam.open()
    ref = cams["SNN0001"].expose()
    assert ref is not None
    item = cam.client.call("SNN0001", "POST", "/v1/cameras/SNN0001/download",
                           json={"folder": ref.folder, "name": ref.name, "capture_time": ref.capture_time})
    assert item["sha256"] == hashlib.sha256((Path(ref.folder) / ref.name).read_bytes()).hexdigest()
    spooled = nc.spool_dir / f"{item['id']}.frame"
    data = bytearray(spooled.read_bytes())
    data[len(data) // 2] ^= 0xFF
    spooled.write_bytes(bytes(data))  # same length, one byte flipped
    with pytest.raises(CameraError, match=r"failed its check.*SHA-256"):
        cam.client.fetch("SNN0001", item)
    spooled.write_bytes(bytes(data[:-10]))  # shorter than announced
    with pytest.raises(CameraError, match="failed its check"):
        cam.client.fetch("SNN0001", item)
    with pytest.raises(CameraError, match="more than the"):
        cam.client.fetch("SNN0001", {**item, "bytes": 10})
    with pytest.raises(CameraError, match=r"more than the .* accepted"):
        cam.client.fetch("SNN0001", {**item, "bytes": cam.client.max_frame_bytes + 1})
    with pytest.raises(CameraError, match="no spooled frame"):
        cam.client.fetch("SNN0001", {**item, "id": "0" * 24})


@pytest.mark.parametrize(("method", "path", "body", "status", "words"), [
    ("POST", "/v1/cameras/SNN0001/download", {"folder": "/x", "name": "a\x00b"}, 422, "control characters"),
    ("POST", "/v1/cameras/SNN0001/download", {"folder": "/x", "name": "n" * 300}, 422, "name"),
    ("POST", "/v1/cameras/SNN0001/download", {"folder": "/x", "name": "a", "evil": 1}, 422, "evil"),
    ("POST", "/v1/cameras/SNN0001/download", {"folder": "/x", "name": "a", "capture_time": -5}, 422, "capture_time"),
    ("POST", "/v1/cameras/SNN0001/download", {"folder": "/x", "name": "nothere.jpg"}, 502, "no such file"),
    ("POST", "/v1/cameras/SNN0001/delete", [1, 2], 422, "JSON object"),
    ("POST", "/v1/cameras/SNN0001/wait?timeout_s=0", None, 422, "timeout_s"),
    ("POST", "/v1/cameras/SNN0001/wait?timeout_s=1e9", None, 422, "timeout_s"),
    ("POST", "/v1/cameras/SNN0001/wait?timeout_s=nan", None, 422, "timeout_s"),
    ("POST", "/v1/cameras/SNN0001/wait", None, 422, "timeout_s"),
    ("PUT", "/v1/cameras/SNN0001/settings", {"iso": 100}, 422, "settings"),
    ("POST", "/v1/mock/release", {"channels": "all", "t_ns": 1}, 422, "channels"),
    ("GET", "/v1/cameras/" + "A" * 5000 + "/status", None, 404, "not on node node7"),
    ("GET", "/v1/frames/..%2F..%2Fetc%2Fpasswd", None, 404, "not found"),
    ("GET", "/v1/frames/" + "f" * 24, None, 404, "no spooled frame"),
    ("GET", "/v1/nowhere", None, 404, "this node serves API v1"),
    ("DELETE", "/v1/cameras/SNN0001/arm", None, 405, "not allowed"),
])
def test_hostile_requests_get_a_clear_one_line_error(node, method, path, body, status, words) -> None:
    _, tc, _ = node
    tc.post("/v1/cameras/SNN0001/open", headers={"Authorization": f"Bearer {TOKEN}"})
    r = tc.request(method, path, json=body, headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == status, r.text
    err = r.json()["error"]
    assert words.lower() in err.lower() and "\n" not in err and "Traceback" not in err


def test_bodies_are_capped_and_nesting_bounded(node) -> None:
    _, tc, _ = node
    auth = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}
    r = tc.post("/v1/cameras/SNN0001/download", content=b'{"folder": "' + b"x" * 100_000 + b'"}', headers=auth)
    assert r.status_code == 413
    r = tc.post("/v1/cameras/SNN0001/delete", content=b"[" * 5000 + b"]" * 5000, headers=auth)
    assert r.status_code == 422 and "deep" in r.json()["error"]


def test_an_unreachable_node_is_a_disconnected_camera_naming_it() -> None:
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    cam = RemoteCamera(NodeClient("node9", f"http://127.0.0.1:{port}", TOKEN, request_s=2.0), "SNN0001")
    with pytest.raises(CameraDisconnected, match=r"node node9 \(http://127.0.0.1:\d+\) is unreachable"):
        cam.open()
    cam.close()  # a node that is gone has nothing to close: no error


def test_node_entries_are_checked_against_the_cameras(tmp_path: Path) -> None:
    cams = (CameraEntry(serial="A1", position=1), CameraEntry(serial="B2", position=2))
    ok = RigConfig(rig_id="r", store_dir=tmp_path, cameras=cams,
                   nodes=(NodeEntry(name="n1", url="http://10.0.0.2:8765", cameras=("A1",), token_env="T1"),))
    assert ok.node_of("A1").name == "n1" and ok.node_of("B2") is None
    with pytest.raises(ConfigError) as ei:
        RigConfig(rig_id="r", store_dir=tmp_path, cameras=cams, nodes=(
            NodeEntry(name="n1", url="http://10.0.0.2:8765", cameras=("A1", "ZZ"), token_env="T1"),
            NodeEntry(name="n1", url="http://10.0.0.2:8765/", cameras=("A1",), token_env="T", token_file=tmp_path / "t"),
        ))
    probs = ei.value.problems
    assert "node[0].cameras: no [[camera]] has serial 'ZZ'" in probs
    assert "node[1].name: duplicate of node[0]" in probs and "node[1].url: duplicate of node[0]" in probs
    assert "node[1].cameras: camera A1 is also on node[0]" in probs
    assert "node[1].token_env: give exactly one of token_env or token_file (the node's token)" in probs
    with pytest.raises(ConfigError, match="url: must be http"):
        NodeEntry(name="n1", url="ftp://x/y", cameras=("A1",), token_env="T")
    with pytest.raises(ConfigError, match="T9 is not set"):
        read_token("n1", token_env="T9", token_file=None, environ={})
    (tmp_path / "tok").write_text("  \n")
    with pytest.raises(ConfigError, match="is empty"):
        read_token("n1", token_env=None, token_file=tmp_path / "tok")
    (tmp_path / "tok").write_text(TOKEN + "\n")
    assert read_token("n1", token_env=None, token_file=tmp_path / "tok") == TOKEN


def test_the_manifest_names_each_cameras_node_and_refuses_a_bad_one() -> None:
    base = {"format": "hairbooth-shoot", "version": 1, "shoot_id": "s", "rig_id": "r",
            "calibration": {"dir": "calibration", "ref": "x"}, "trigger_time": "2026-01-01T00:00:00+00:00",
            "status": "failed"}
    cam = {"position": 1, "serial": "A1", "file": "images/pos01_A1.jpg", "timestamp": "2026-01-01T00:00:00+00:00",
           "status": "failed", "error": "node down"}
    problems: list[str] = []
    from recon.shoot import FORMAT, VERSION

    base.update(format=FORMAT, version=VERSION)
    m = parse_manifest({**base, "cameras": [{**cam, "node": "node2"}]}, problems)
    assert problems == [] and m is not None and m.cameras[0].node == "node2"
    assert m.cameras[0].to_json()["node"] == "node2"
    parse_manifest({**base, "cameras": [{**cam, "node": "../x"}]}, problems)
    assert any("node must be a capture node's name" in p for p in problems)


def test_frame_refs_from_the_node_are_in_this_hosts_clock(node) -> None:
    _, tc, cams = node
    cam = _remote(tc)
    cam.open()
    cam._node_offset = 2.5  # as if the node's clock ran 2.5 s ahead of this host's
    cams["SNN0001"].expose()
    ref = cam.wait_frame(2.0)
    on_node = cams["SNN0001"].list_frames()[0].capture_time
    assert ref.capture_time == pytest.approx(on_node - 2.5)
    # list_frames keeps the card's own times (the camera's clock, as sync_clock reads its offset)
    assert cam.list_frames()[0].capture_time == pytest.approx(on_node)
    assert isinstance(ref, FrameRef)




def test_a_cameras_clock_reading_is_against_this_host_through_the_nodes_offset(node, monkeypatch) -> None:
    _, tc, cams = node
    cam = _remote(tc)
    cam.open()
    cams["SNN0001"].clock_offset_s = 0.25  # the body runs 0.25 s ahead of the node
    node_clock = {"offset_s": -3.0, "uncertainty_s": 0.004, "rtt_s": 0.008, "at": 1.0, "mono": 0.0}
    monkeypatch.setattr(cam.client, "measure_clock", lambda **kw: dict(node_clock))  # the node 3 s behind this host
    reading = cam.sync_clock()
    assert reading is not None
    assert reading.offset_s == pytest.approx(-2.75) and reading.uncertainty_s == pytest.approx(0.014)
    # the measurement itself: the node answers its time; on one host the offset is ~0, within its round trip
    real = NodeClient("node7", "http://node7.test", TOKEN, http=tc).measure_clock()
    assert abs(real["offset_s"]) <= real["uncertainty_s"] + 0.05 and real["rtt_s"] >= 0


def test_a_rig_file_with_nodes_reports_every_node_problem_naming_its_key(tmp_path: Path) -> None:
    from rig.config import parse_rig_config

    head = f'rig_id = "r"\n[store]\npath = "{tmp_path}"\n[[camera]]\nserial = "A1"\nposition = 1\n'
    cfg = parse_rig_config(head + '[[node]]\nname = "n1"\nurl = "http://10.0.0.2:8765"\ncameras = ["A1"]\n'
                                  'token_file = "n1.token"\n', base_dir=tmp_path)
    assert cfg.nodes[0].token_file == tmp_path / "n1.token" and cfg.node_of("A1") is cfg.nodes[0]
    with pytest.raises(ConfigError) as ei:
        parse_rig_config(head + '[[node]]\nname = "-x"\nurl = "http://h:1"\ncameras = ["A1", "Q"]\n'
                                '[[node]]\nname = "n2"\nurl = "10.0.0.3"\ncameras = []\ntoken_env = "T"\n')
    probs = ei.value.problems
    assert any(p.startswith("node[0].name: must be 1-32 letters") for p in probs)
    assert any(p.startswith("node[1].url: must be http(s)://HOST[:PORT]") for p in probs)
    assert "node[1].cameras: must not be empty" in probs
