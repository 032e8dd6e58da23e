"""The HTTP API: open status endpoints, token roles (401/403), path traversal, starting shots, SSE events."""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import httpx
import pytest
import uvicorn
from fastapi.testclient import TestClient

import capture.api
from capture.api import Auth, BearerTokens, Principal, create_app
from capture.clients import FailureLimiter
from rig.config import ApiConfig
from rig.secrets import hash_secret

BOOTH, CONSOLE = "booth-token-" + "1" * 31, "console-token-" + "4" * 29  # the shape of rig.secrets.new_token
API = ApiConfig(booth_token_hash=hash_secret(BOOTH), console_token_hash=hash_secret(CONSOLE))


def _auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture
def api(make_daemon):
    d, rig = make_daemon(4, api=API)
    with TestClient(create_app(d)) as client:
        yield client, d, rig


def _wait_shot(client: TestClient, sid: str) -> dict:
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        info = client.get(f"/api/shots/{sid}").json()
        if info.get("capture", {}).get("state") in ("stored", "incomplete", "failed", "aborted") and info["where"] != "staging":
            return info
        time.sleep(0.05)
    raise AssertionError(f"shot {sid} did not end")


def test_status_endpoints_are_open(api) -> None:
    client, _d, _rig = api
    h = client.get("/api/health").json()
    assert h["ok"] is True and h["rig_id"] == "test-rig" and h["busy"] is None
    r = client.get("/api/rig").json()
    assert [c["position"] for c in r["cameras"]] == [1, 2, 3, 4]
    c0 = r["cameras"][0]
    assert {"serial", "position", "bus", "connection", "battery_pct", "free_shots", "settings", "settings_differences",
            "last_error"} <= set(c0)
    assert c0["connection"] == "ready" and c0["battery_pct"] == 80
    assert client.get("/api/shots").json() == {"shots": []}
    assert client.get("/api/pipeline").json()["summary"]["counts"]["queued"] == 0


def test_control_endpoints_need_a_token_and_the_right_role(api) -> None:
    client, _d, rig = api
    for method, url in (("post", "/api/shots"), ("post", "/api/trigger-test"), ("post", "/api/abort"),
                        ("post", "/api/shots/20260101-000000-abcd/pipeline")):
        r = client.request(method, url)
        assert r.status_code == 401 and "Bearer" in r.json()["error"] and r.headers["www-authenticate"].startswith("Bearer")
        assert client.request(method, url, headers=_auth("wrong")).status_code == 401
        assert client.request(method, url, headers={"Authorization": "Basic abc"}).status_code == 401
    for url in ("/api/trigger-test", "/api/abort", "/api/shots/20260101-000000-abcd/pipeline"):
        r = client.post(url, headers=_auth(BOOTH), json={"all": True})
        assert r.status_code == 403 and "booth token may not" in r.json()["error"]
    assert rig.trigger.fired == []
    r = client.post("/api/trigger-test", headers=_auth(CONSOLE), json={"channel": 2})
    assert r.status_code == 200 and r.json()["channels"] == [2] and r.json()["spread_ms"] == 0.0
    r = client.post("/api/trigger-test", headers=_auth(CONSOLE), json={"all": True})
    assert r.json()["channels"] == [0, 1, 2, 3] and r.json()["spread_ms"] >= 0
    assert client.post("/api/trigger-test", headers=_auth(CONSOLE), json={"channel": 99}).status_code == 422
    assert client.post("/api/trigger-test", headers=_auth(CONSOLE), json={}).status_code == 422


def test_wrong_tokens_are_limited_per_address_and_a_right_one_from_elsewhere_passes(make_daemon, monkeypatch) -> None:
    d, _ = make_daemon(2, api=API)
    checks = []
    real = capture.api.verify_secret
    monkeypatch.setattr(capture.api, "verify_secret", lambda s, h: checks.append(s) or real(s, h))
    app = create_app(d, auth=Auth(BearerTokens(API, limiter=FailureLimiter(max_failures=2, lockout_s=30.0))))
    wrong = "x" * 43
    with TestClient(app, client=("10.0.0.1", 4000)) as guesser, TestClient(app, client=("10.0.0.2", 4000)) as booth:
        # malformed values are refused before any scrypt, and do not count
        for bad in ("wrong", "x" * 42, "x" * 44, "x" * 42 + "=", "x" * 42 + "."):
            r = guesser.post("/api/abort", headers=_auth(bad))
            assert r.status_code == 401 and "invalid token" in r.json()["error"]
        assert checks == []
        assert guesser.post("/api/abort", headers=_auth(CONSOLE)).status_code == 200  # verified (and cached) once
        checks.clear()
        assert [guesser.post("/api/abort", headers=_auth(wrong)).status_code for _ in range(3)] == [401, 401, 429]
        r = guesser.post("/api/abort", headers=_auth(wrong))
        assert r.status_code == 429 and 29 <= int(r.headers["retry-after"]) <= 30 and "try again in" in r.json()["error"]
        assert len(checks) == 2 * 2  # two wrong guesses checked against the two hashes; the refused ones not at all
        # a token the daemon has verified passes even from the guessing address (no scrypt; unguessable anyway) ...
        assert guesser.post("/api/abort", headers=_auth(CONSOLE)).status_code == 200
        # ... one it has not is refused there unchecked, and passes from a clean address
        assert guesser.post("/api/shots", headers=_auth(BOOTH)).status_code == 429
        r = booth.post("/api/shots", headers=_auth(BOOTH))
        assert r.status_code == 202, r.text
        d.wait(r.json()["id"], 20)


def test_booth_shots_are_limited_per_minute_and_console_shots_are_not(make_daemon) -> None:
    d, _ = make_daemon(2, api=API.model_copy(update={"booth_shots_per_minute": 2}))
    with TestClient(create_app(d)) as client:
        for _ in range(2):
            r = client.post("/api/shots", headers=_auth(BOOTH))
            assert r.status_code == 202, r.text
            d.wait(r.json()["id"], 20)
        r = client.post("/api/shots", headers=_auth(BOOTH))
        assert r.status_code == 429 and 55 <= int(r.headers["retry-after"]) <= 60
        assert r.json()["error"].startswith("too many photos in a short time (at most 2 a minute from the booth)")
        r = client.post("/api/shots", headers=_auth(CONSOLE))  # the technician is not limited
        assert r.status_code == 202, r.text
        d.wait(r.json()["id"], 20)


def test_the_console_token_starts_a_calibration_shot(api) -> None:
    """``{"kind": "calibration"}``: console only; stored like any shot, never queued for the hair pipeline."""
    client, _d, _rig = api
    r = client.post("/api/shots", headers=_auth(BOOTH), json={"kind": "calibration"})
    assert r.status_code == 403 and r.json()["error"] == "the booth token may not start a calibration shot"
    for body, words in (({"kind": "wig"}, "wig"), ({"kind": 3}, "kind must be a string")):
        r = client.post("/api/shots", headers=_auth(CONSOLE), json=body)
        assert r.status_code == 422 and words in r.json()["error"], r.text
    r = client.post("/api/shots", headers=_auth(CONSOLE), content=b"not json")
    assert r.status_code == 422 and "JSON" in r.json()["error"]
    assert client.get("/api/shots").json() == {"shots": []}  # nothing was started by the refusals
    r = client.post("/api/shots", headers=_auth(CONSOLE), json={"kind": "calibration"})
    assert r.status_code == 202, r.text
    info = _wait_shot(client, r.json()["id"])
    assert info["kind"] == "calibration" and info["where"] == "stored" and info["manifest"]["status"] == "complete"
    assert info["pipeline"] == [] and client.get("/api/pipeline").json()["summary"]["counts"]["queued"] == 0
    r = client.post("/api/shots", headers=_auth(CONSOLE), json={"kind": "hair"})
    assert r.status_code == 202 and _wait_shot(client, r.json()["id"])["kind"] == "hair"


def test_booth_token_starts_a_shot_and_the_shot_is_served(api, tmp_path: Path) -> None:
    client, d, _rig = api
    r = client.post("/api/shots", headers=_auth(BOOTH))
    assert r.status_code == 202
    sid = r.json()["id"]
    assert isinstance(r.json()["event_id"], int)
    info = _wait_shot(client, sid)
    assert info["where"] == "stored" and info["manifest"]["status"] == "complete"
    assert info["capture"]["state"] == "stored" and "images/pos01_SNT0001.jpg" in info["files"]
    assert client.get("/api/shots").json()["shots"][0]["id"] == sid
    # the photos are console-only
    assert client.get(f"/api/shots/{sid}/files/images/pos01_SNT0001.jpg").status_code == 401
    assert client.get(f"/api/shots/{sid}/files/images/pos01_SNT0001.jpg", headers=_auth(BOOTH)).status_code == 403
    img = client.get(f"/api/shots/{sid}/files/images/pos01_SNT0001.jpg", headers=_auth(CONSOLE))
    assert img.status_code == 200 and img.headers["content-type"] == "image/jpeg" and img.content[:2] == b"\xff\xd8"
    assert client.get(f"/api/shots/{sid}/files/manifest.json", headers=_auth(CONSOLE)).json()["shoot_id"] == sid
    # nothing outside the shoot
    secret = tmp_path / "secret.txt"
    secret.write_text("top secret")
    os.symlink(secret, d.store.shoots_dir / sid / "images" / "evil.jpg")
    for bad in ("../../../secret.txt", "..%2F..%2Fsecret.txt", "images/%2e%2e/%2e%2e/manifest.json", "%2Fetc%2Fpasswd",
                "images/evil.jpg", "images/nope.jpg"):
        r = client.get(f"/api/shots/{sid}/files/{bad}", headers=_auth(CONSOLE))
        assert r.status_code == 404, bad
        assert "top secret" not in r.text and "error" in r.json()
    assert client.get("/api/shots/..%2F..%2Fetc/files/passwd", headers=_auth(CONSOLE)).status_code == 404
    assert client.get("/api/shots/no-such-shot").status_code == 404
    # pipeline re-run needs the console token
    assert d.queue.wait_idle(10)
    r = client.post(f"/api/shots/{sid}/pipeline", headers=_auth(CONSOLE), json={"stage": "stereo"})
    assert r.status_code == 202 and r.json()["stage"] == "stereo"
    assert d.queue.wait_idle(10)
    jobs = client.get(f"/api/shots/{sid}").json()["pipeline"]
    assert [j["stage"] for j in jobs] == ["stereo", None] and all(j["state"] == "done" for j in jobs)


def test_a_second_shot_while_busy_is_409(make_daemon) -> None:
    d, _rig = make_daemon(3, api=API, faults={2: "late"}, late_s=0.8)
    with TestClient(create_app(d)) as client:
        first = client.post("/api/shots", headers=_auth(CONSOLE))
        second = client.post("/api/shots", headers=_auth(BOOTH))
        assert first.status_code == 202 and second.status_code == 409
        assert first.json()["id"] in second.json()["error"]
        d.wait(first.json()["id"], 20)


def test_console_token_cancels_a_pending_job_and_calibration_shoots_are_not_reconstructed(make_daemon) -> None:
    release = threading.Event()

    def pipeline(shoot_dir: Path, progress, **kw) -> dict:
        for i in range(500):  # reports every 10 ms until released (at most 5 s)
            progress("stereo", i / 500)
            if release.wait(0.01):
                break
        return {"shoot": shoot_dir.name}

    d, _rig = make_daemon(3, api=API, pipeline=pipeline)
    try:
        with TestClient(create_app(d)) as client:
            sid = d.shoot_and_wait(20).shot_id
            url = f"/api/shots/{sid}/pipeline/cancel"
            assert client.post(url).status_code == 401
            r = client.post(url, headers=_auth(BOOTH))
            assert r.status_code == 403 and "booth token may not pipeline" in r.json()["error"]
            deadline = time.monotonic() + 5
            while d.queue.latest_for(sid).state != "running":
                assert time.monotonic() < deadline, "the job did not start"
                time.sleep(0.01)
            r = client.post(url, headers=_auth(CONSOLE))
            assert r.status_code == 200, r.text
            assert r.json()["state"] == "running" and r.json()["cancelling"] is True
            assert d.queue.wait_idle(5)
            job = client.get(f"/api/shots/{sid}").json()["pipeline"][0]
            assert job["state"] == "cancelled" and job["error"] == "cancelled through the API (console token)"
            assert client.get("/api/pipeline").json()["summary"]["counts"]["cancelled"] == 1
            r = client.post(url, headers=_auth(CONSOLE))
            assert r.status_code == 409 and "no queued or running pipeline job" in r.json()["error"]
            assert client.post("/api/shots/20260101-000000-abcd/pipeline/cancel", headers=_auth(CONSOLE)).status_code == 404
            cal = d.shoot_and_wait(20, kind="calibration").shot_id
            r = client.post(f"/api/shots/{cal}/pipeline", headers=_auth(CONSOLE))
            assert r.status_code == 409 and "calibration shoot" in r.json()["error"]
            kinds = {s["id"]: s["kind"] for s in client.get("/api/shots").json()["shots"]}
            assert kinds == {sid: "hair", cal: "calibration"} and client.get(f"/api/shots/{cal}").json()["kind"] == "calibration"
    finally:
        release.set()


def _serve(app):
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="off"))
    t = threading.Thread(target=server.run, daemon=True)
    t.start()
    deadline = time.monotonic() + 10
    while not server.started:
        assert time.monotonic() < deadline, "server did not start"
        time.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    return server, t, f"http://127.0.0.1:{port}"


def _read_events(resp, until_kind: str, limit_s: float = 20.0) -> tuple[list[dict], list[str]]:
    events, comments, cur = [], [], {}
    deadline = time.monotonic() + limit_s
    for line in resp.iter_lines():
        assert time.monotonic() < deadline
        if line.startswith(":"):
            comments.append(line)
        elif line == "":
            if "event" in cur:
                events.append(cur)
                if cur["event"] == until_kind:
                    return events, comments
            cur = {}
        else:
            k, _, v = line.partition(": ")
            cur[k] = json.loads(v) if k == "data" else (int(v) if k == "id" else v)
    return events, comments


@pytest.mark.hwsim
def test_sse_stream_delivers_a_shot_and_resumes_with_last_event_id(make_daemon) -> None:
    d, _rig = make_daemon(3, api=API)
    server, thread, base = _serve(create_app(d, keepalive_s=0.2))
    try:
        with httpx.Client(base_url=base, timeout=10) as http:
            with http.stream("GET", "/api/events") as resp:
                assert resp.headers["content-type"].startswith("text/event-stream")
                sid = http.post("/api/shots", headers=_auth(BOOTH)).json()["id"]
                events, _ = _read_events(resp, "stored")
            kinds = [e["event"] for e in events]
            assert kinds.count("frame") == 3 and kinds[-1] == "stored" and "verify" in kinds
            assert [e["data"]["state"] for e in events if e["event"] == "state" and e["data"].get("shot") == sid] == [
                "arming", "firing", "collecting", "verifying", "storing", "stored"]
            assert [e["data"]["received"] for e in events if e["event"] == "frame"] == [1, 2, 3]
            ids = [e["id"] for e in events]
            assert ids == sorted(ids) and len(set(ids)) == len(ids)
            # reconnect after the 3rd event: exactly the rest comes again, then keep-alive comments
            with http.stream("GET", "/api/events", headers={"Last-Event-ID": str(ids[2])}) as resp:
                again, _ = _read_events(resp, "stored")
            assert [e["id"] for e in again][: len(ids) - 3] == ids[3:]
            with http.stream("GET", f"/api/events?last_event_id={d.events.last_id}") as resp:
                comments = []
                for line in resp.iter_lines():
                    if line.startswith(":"):
                        comments.append(line)
                    if comments.count(": keep-alive") >= 2:
                        break
            assert ": keep-alive" in comments
    finally:
        d.events.close()
        server.should_exit = True
        thread.join(10)
    assert not thread.is_alive()


class _HeaderRole:
    """A stand-in auth provider (what the web console plugs in with its sessions): ``X-Role: booth`` is a booth
    client that remembers the shots it started."""

    how = "send X-Role"
    challenge = None

    def __init__(self) -> None:
        self.shots: list[str] = []

    def principal(self, request) -> Principal | None:
        role = request.headers.get("x-role")
        return None if role is None else Principal(role, f"{role} header", f"by the {role} header", shots=self.shots)


def test_a_plugged_in_provider_gets_the_same_checks_and_sees_only_its_own_results(make_daemon) -> None:
    d, rig = make_daemon(3, api=API)
    header = _HeaderRole()
    app = create_app(d, auth=Auth(BearerTokens(d.config.api), header), stages=("stereo", "cloud"),
                     result_files=lambda sid: {"images/pos02_SNT0002.jpg"})
    with TestClient(app) as client:
        booth = {"X-Role": "booth"}
        r = client.post("/api/trigger-test", headers=booth, json={"all": True})
        assert r.status_code == 403 and r.json() == {"error": "the booth header may not trigger"}
        r = client.post("/api/shots", headers=booth, json={"kind": "calibration"})
        assert r.status_code == 403 and r.json() == {"error": "the booth header may not start a calibration shot"}
        r = client.post("/api/shots", headers=booth)
        assert r.status_code == 202 and r.json()["stages"] == ["stereo", "cloud"]
        sid = r.json()["id"]
        assert header.shots == [sid] and _wait_shot(client, sid)["where"] == "stored"
        # `result` without `files`: only the result files of its own shots
        assert client.get(f"/api/shots/{sid}/files/images/pos02_SNT0002.jpg", headers=booth).status_code == 200
        r = client.get(f"/api/shots/{sid}/files/manifest.json", headers=booth)
        assert r.status_code == 403 and "may only load its hairstyle and reference photo" in r.json()["error"]
        header.shots.clear()
        r = client.get(f"/api/shots/{sid}/files/images/pos02_SNT0002.jpg", headers=booth)
        assert r.status_code == 403 and r.json()["error"] == f"shot {sid} was not taken from this booth header"
        assert client.get(f"/api/shots/{sid}/files/manifest.json", headers=_auth(CONSOLE)).status_code == 200
        # the declared stages are the only ones a re-run may start from, whoever asks
        assert d.queue.wait_idle(10)
        for headers in (_auth(CONSOLE), {"X-Role": "console"}):
            r = client.post(f"/api/shots/{sid}/pipeline", headers=headers, json={"stage": "fitting"})
            assert r.status_code == 422 and r.json() == {"error": "unknown stage 'fitting' (stages: stereo, cloud)"}
        # nobody: the 401 names every way in
        r = client.post("/api/abort")
        assert r.status_code == 401 and r.json() == {
            "error": "authentication required: send Authorization: Bearer <token>, or send X-Role"}
    assert rig.trigger.fired == [(0, 1, 2)]  # the shot's only


def test_auth_refuses_to_be_built_wrong() -> None:
    with pytest.raises(ValueError, match="at least one provider"):
        Auth()
    with pytest.raises(ValueError, match="unknown action 'fly'"):
        Auth(BearerTokens(API)).require("fly")
    with pytest.raises(ValueError, match="unknown role 'admin'"):
        Principal("admin", "admin", "somehow")


# ---------------------------------------------------------------------------------------------- bad input, one error contract
def test_json_nested_too_deep_is_422_on_every_json_route(api) -> None:
    """A body nested 100,000 deep (a RecursionError inside json) is refused after a flat scan, as JSON."""
    client, d, rig = api
    sid = client.post("/api/shots", headers=_auth(CONSOLE)).json()["id"]
    _wait_shot(client, sid)
    deep = b"[" * 100_000 + b"]" * 100_000  # 200 KB: over the body limit, so the limit is raised here
    with TestClient(create_app(d, body_limit=1 << 20)) as big:
        for url in ("/api/shots", "/api/trigger-test", f"/api/shots/{sid}/pipeline"):
            for body in (deep, b'{"kind": ' + b"[" * 40 + b"]" * 40 + b"}"):
                r = big.post(url, headers=_auth(CONSOLE), content=body)
                assert r.status_code == 422, (url, r.text)
                assert r.json() == {"error": "request body: JSON nested deeper than 32"}
    assert rig.trigger.fired != [] and len(client.get("/api/shots").json()["shots"]) == 1  # nothing more was started


def test_an_unexpected_failure_is_500_json_with_an_error_id_and_the_traceback_is_logged(api, caplog) -> None:
    client, d, _rig = api

    def broken() -> dict:
        raise RuntimeError(f"disk on fire under {d.store.root}")

    d.rig = broken  # type: ignore[method-assign]
    with caplog.at_level("ERROR", logger="capture.api"):
        r = client.get("/api/rig")
    assert r.status_code == 500 and r.headers["content-type"] == "application/json"
    body = r.json()
    assert set(body) == {"error", "error_id"} and body["error"] == "internal error"
    assert str(d.store.root) not in r.text and "Traceback" not in r.text and "RuntimeError" not in r.text
    logged = [rec for rec in caplog.records if body["error_id"] in rec.getMessage()]
    assert len(logged) == 1 and logged[0].exc_info is not None and "GET /api/rig" in logged[0].getMessage()
    assert client.get("/api/health").status_code == 200  # and the app goes on


def test_a_file_name_too_long_for_the_file_system_is_404(api) -> None:
    client, _d, _rig = api
    sid = client.post("/api/shots", headers=_auth(CONSOLE)).json()["id"]
    _wait_shot(client, sid)
    for path in ("a" * 300, "images/" + "b" * 300 + ".jpg", "/".join(["c" * 250] * 20)):
        r = client.get(f"/api/shots/{sid}/files/{path}", headers=_auth(CONSOLE))
        assert r.status_code == 404 and r.json()["error"].startswith(f"shot {sid}: no file"), r.text
        assert len(r.json()["error"]) < 200


def test_apply_the_rigs_settings_to_all_from_the_console(make_daemon) -> None:
    from dataclasses import replace

    d, rig = make_daemon(4, api=API, faults={3: "settings"})  # camera 3 keeps its own ISO whatever is pushed
    with TestClient(create_app(d)) as client:
        cams = list(rig.cameras.values())
        for c in cams:
            c.settings = replace(c.settings, iso=400)  # every body was changed by hand
        assert client.post("/api/rig/apply-settings", headers=_auth(BOOTH)).status_code == 403
        r = client.post("/api/rig/apply-settings", headers=_auth(CONSOLE))
        assert r.status_code == 200, r.text
        out = r.json()
        odd = cams[2].serial
        assert sorted(out["applied"]) == sorted(c.serial for c in cams if c.serial != odd)
        assert list(out["settings_differences"]) == [odd] and out["settings_differences"][odd]["iso"] == [100, 400]
        assert all(c.settings.iso == 100 for c in cams if c.serial != odd)
