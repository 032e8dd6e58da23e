"""The booth/console web server (ui.web): pages and local assets, sessions, CSRF, roles, console login and its
rate limit, the /web endpoints over a daemon on the fake card rig, and the shoot-folder helpers.

The daemon here is the real one (``capture.daemon.Daemon``) over the capture tests' fake cameras; its pipeline
callable writes a tiny hairstyle and previews into ``SHOOT/hair`` and ``SHOOT/recon`` the way the real pipeline
lays them out, so the result, summary and export endpoints have something real to find.
"""

from __future__ import annotations

import json
import re
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from capture.clients import FailureLimiter
from capture.daemon import Daemon
from capture.devices import RigDevices
from capture.events import EventBus
from capture.queue import PipelineQueue
from capture.store import ShootStore
from hairfit.cloud import OrientedCloud, write_cloud
from hairfit.formats import read_strands, write_strands
from hairfit.head import scalp_mesh
from hairfit.mesh import write_mesh
from hairfit.strands import StrandSet
from recon.colmap_model import Camera as ColmapCamera
from recon.colmap_model import ColmapModel, Image, Point3D, qvec_to_rotmat, read_model, write_model
from recon.shoot import image_name, load_shoot
from rig.config import ApiConfig, PipelineConfig
from rig.secrets import hash_secret
from tests.capture.fakes import FakeRig, rig_config
from ui.web.control import stages_of, wire_devices
from ui.web.pairing import Pairings
from ui.web.results import find_outputs, frontal_camera, read_decision, record_decision, viewing_directions
from ui.web.server import create_web_app
from ui.web.sessions import SessionStore

PASSWORD, CONSOLE_TOKEN, BOOTH_TOKEN = "correct horse battery", "console-token-" + "x" * 29, "booth-token-" + "a" * 31
API = ApiConfig(booth_token_hash=hash_secret(BOOTH_TOKEN), console_token_hash=hash_secret(CONSOLE_TOKEN),
                console_password_hash=hash_secret(PASSWORD))
FRONTAL = 3  # the fake rig's camera that looks along -z (the others look along +z, at the back of the head)

#: recon.pipeline.STAGES (the substitute pipeline reports the real pipeline's stage names)
STAGES = ("segment", "orient", "stereo", "cloud", "hairstyle", "export")


def tiny_pipeline(shoot_dir: Path, progress: Callable[..., None], **kw: Any) -> dict[str, Any]:
    """Stands in for recon.pipeline.run_shoot (minutes of work): progress through its stages, then a 3-strand
    hairstyle (hair/hair.{hair,ply,data}), cover strands, a fit preview and an oriented cloud where it writes them."""
    for stage in STAGES:
        progress(stage, 0.5)
        progress(stage, 1.0)
    pts = np.concatenate([np.stack([np.full(5, 10.0 * s), 80.0 - 20.0 * np.arange(5), np.full(5, 5.0)], axis=1)
                          for s in range(3)])
    strands = StrandSet.from_counts(pts.astype(np.float32), [5, 5, 5])
    (shoot_dir / "hair").mkdir(exist_ok=True)
    (shoot_dir / "recon").mkdir(exist_ok=True)
    for ext in (".hair", ".ply", ".data"):
        write_strands(shoot_dir / "hair" / f"hair{ext}", strands)
    write_strands(shoot_dir / "hair" / "cover.hair", strands)
    np.save(shoot_dir / "hair" / "colour.npy", np.array([[0.5, 0.2, 0.1]] * 3, np.float32))
    write_mesh(shoot_dir / "hair" / "head.ply", scalp_mesh(np.array([10.0, 0.0, 0.0]), 80.0))
    cv2.imwrite(str(shoot_dir / "hair" / "preview.png"), np.full((20, 30, 3), 200, np.uint8))
    cloud = OrientedCloud(pts.astype(np.float32), np.tile(np.float32([0, -1, 0]), (len(pts), 1)))
    write_cloud(shoot_dir / "recon" / "cloud.ply", cloud)
    return {"stages": list(STAGES), "force": list(kw.get("force", ()))}


def _frontal_calibration(config: Any) -> None:
    """Rewrite the fake rig's calibration so that camera FRONTAL stands at +z looking along -z (180° about y)."""
    model = read_model(config.calibration_dir)
    im = model.image_by_name(image_name(FRONTAL, f"SNT{FRONTAL:04d}"))
    im.qvec = np.array([0.0, 0.0, 1.0, 0.0])
    im.tvec = np.array([0.0, 0.0, 1000.0])
    write_model(config.calibration_dir, model)


@pytest.fixture
def booth(tmp_path: Path) -> Iterator[Callable[..., tuple[TestClient, Daemon, FakeRig]]]:
    """``make(n, faults=..., late_s=..., pipeline=...)`` -> (client, daemon, fake rig) over a started daemon; all stopped
    after."""
    made: list[tuple[TestClient, Daemon]] = []

    def make(n: int = 4, *, faults: dict[int, str] | None = None, late_s: float = 3.0, limiter: FailureLimiter | None = None,
             calibrate: Callable[..., Any] | None = None, pairings: Pairings | None = None,
             pipeline_config: PipelineConfig | None = None,
             pipeline: Callable[..., dict[str, Any]] = tiny_pipeline) -> tuple[TestClient, Daemon, FakeRig]:
        config = rig_config(tmp_path, n, api=API, pipeline_config=pipeline_config)
        _frontal_calibration(config)
        rig = FakeRig(config, tmp_path / "cards", faults=faults, late_s=late_s)
        store = ShootStore(config.store_dir)
        events = EventBus()
        daemon = Daemon(config, RigDevices(config, rig.trigger, rig.cameras), store,
                        PipelineQueue(store.queue_path, pipeline, events=events), events).start()
        app = create_web_app(daemon, config, limiter=limiter, calibrate=calibrate, pairings=pairings)
        client = TestClient(app)
        made.append((client, daemon))
        return client, daemon, rig

    yield make
    for client, daemon in made:
        client.close()
        daemon.stop()


def _csrf(client: TestClient) -> dict[str, str]:
    return {"X-CSRF-Token": client.cookies["hb_csrf"]}


def _console(client: TestClient) -> TestClient:
    """Log ``client`` in to the console with the password."""
    page = client.get("/console")
    token = re.search(r'name="csrf" value="([^"]+)"', page.text).group(1)
    r = client.post("/console/login", data={"password": PASSWORD, "csrf": token}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/console"
    return client


def _pair(client: TestClient, code: str = BOOTH_TOKEN) -> TestClient:
    """Pair ``client`` as a booth kiosk: the "not paired" page, then its form with ``code`` (the booth token by
    default, or a pairing code from the console)."""
    page = client.get("/booth")
    assert page.status_code == 200 and 'data-testid="not-paired"' in page.text
    token = re.search(r'name="csrf" value="([^"]+)"', page.text).group(1)
    r = client.post("/booth/pair", data={"code": code, "csrf": token}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/booth", r.text
    return client


def _shoot(client: TestClient, daemon: Daemon) -> str:
    r = client.post("/api/shots", headers=_csrf(client))
    assert r.status_code == 202, r.text
    sid = r.json()["id"]
    daemon.wait(sid, 20)
    assert daemon.queue.wait_idle(20)
    return sid


# ---------------------------------------------------------------------------------------------- pages
def test_an_unpaired_browser_gets_the_not_paired_page_and_a_paired_one_a_long_lived_booth_session(booth) -> None:
    client, _, _ = booth()
    r = client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert 'data-testid="not-paired"' in r.text and 'action="/booth/pair"' in r.text
    assert "script-src 'self'" in r.headers["content-security-policy"] and r.headers["x-frame-options"] == "DENY"
    assert app_sessions(client).count("booth") == 0 and app_sessions(client).count("guest") == 1
    assert client.post("/api/shots", headers=_csrf(client)).status_code == 401  # the guest session may not shoot
    r = client.get("/booth")
    token = re.search(r'name="csrf" value="([^"]+)"', r.text).group(1)
    r = client.post("/booth/pair", data={"code": BOOTH_TOKEN, "csrf": token}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/booth"
    cookies = r.headers.get_list("set-cookie")
    session = next(c for c in cookies if c.startswith("hb_booth="))
    csrf = next(c for c in cookies if c.startswith("hb_csrf="))
    assert "HttpOnly" in session and "SameSite=strict" in session.replace("Strict", "strict")
    assert "HttpOnly" not in csrf and "SameSite=strict" in csrf.replace("Strict", "strict")
    for c in (session, csrf):  # kept by the kiosk's browser for the pairing's lifetime (365 days by default)
        age = int(re.search(r"Max-Age=(\d+)", c).group(1))
        assert 364 * 86400 < age <= 365 * 86400, c
    assert app_sessions(client).count("booth") == 1 and app_sessions(client).count("guest") == 0
    r = client.get("/")
    assert r.status_code == 200 and 'data-testid="booth"' in r.text and "not-paired" not in r.text
    # a cross-site link to the booth carries no cookie (SameSite=Strict): the "not paired" page it gets hands out
    # a guest session, which must not unpair the kiosk; its next booth page load sets the booth's CSRF token again
    r = TestClient(client.app).get("/booth")
    client.cookies.set("hb_csrf", r.cookies["hb_csrf"], domain="testserver.local")
    client.cookies.set("hb_session", r.cookies["hb_session"], domain="testserver.local")
    assert client.post("/api/shots", headers=_csrf(client)).status_code == 403  # the guest's CSRF token
    r = client.get("/booth")
    assert 'data-testid="booth"' in r.text and client.post("/api/shots", headers=_csrf(client)).status_code == 202
    # no CDN: every script, style and image of both pages is served from this origin
    for page in (r.text, _console(TestClient(client.app)).get("/console").text):
        refs = re.findall(r'(?:src|href)="([^"]+)"', page)
        assert refs and all(u.startswith(("/static/", "data:", "/console")) for u in refs), refs
    css = client.get("/static/style.css")
    assert css.status_code == 200 and css.headers["content-type"].startswith("text/css")
    bundle = Path(__file__).resolve().parents[2] / "ui" / "web" / "static" / "dist" / "booth.js"
    if bundle.is_file():
        js = client.get("/static/dist/booth.js")
        assert js.status_code == 200 and js.headers["content-type"].startswith("text/javascript")
        assert re.search(r"""(?:from|import)\s*\(?\s*["']https?://""", js.text) is None  # three.js is bundled, not fetched
        assert 'data-bundle="missing"' not in r.text
    else:  # not built (`make .make/web`): the page says so instead of showing a dead button
        assert 'data-testid="bundle-missing"' in r.text
    for bad in ("/static/booth.html", "/static/login.html", "/static/pair.html", "/static/../server.py",
                "/static/%2e%2e/server.py", "/static/nope.css"):
        assert client.get(bad).status_code == 404, bad
    assert client.get("/booth").status_code == 200  # the URL `hairbooth daemon` prints


def test_a_page_whose_script_is_not_built_says_so(booth, tmp_path: Path) -> None:
    import shutil

    from ui.web.server import STATIC_DIR

    _, daemon, _ = booth()
    bare = tmp_path / "static"
    bare.mkdir()
    for name in ("booth.html", "console.html", "login.html", "pair.html", "style.css"):
        shutil.copy(STATIC_DIR / name, bare / name)
    kiosk = _pair(TestClient(create_web_app(daemon, daemon.config, static_dir=bare)))
    page = kiosk.get("/")
    assert page.status_code == 200 and 'data-testid="bundle-missing"' in page.text and "make .make/web" in page.text


def app_sessions(client: TestClient) -> SessionStore:
    return client.app.state.web_sessions


def test_web_calls_need_a_session_the_csrf_token_and_the_right_role(booth) -> None:
    client, _, rig = booth()
    anon = TestClient(client.app)
    assert anon.post("/api/shots").status_code == 401
    assert anon.get("/web/rig").status_code == 401 and "log in" in anon.get("/web/rig").json()["error"]
    _pair(client)
    for headers in ({}, {"X-CSRF-Token": "forged"}):
        r = client.post("/api/shots", headers=headers)
        assert r.status_code == 403 and "CSRF" in r.json()["error"]
    r = client.post("/api/shots", headers={**_csrf(client), "Origin": "http://evil.example"})
    assert r.status_code == 403 and "another origin" in r.json()["error"]
    assert rig.trigger.fired == []
    # the booth page may shoot, but nothing of the console
    for method, url in (("get", "/web/rig"), ("get", "/web/shots"), ("get", "/web/wire-log"), ("get", "/web/faults"),
                        ("get", "/web/calibration"), ("post", "/api/trigger-test"), ("post", "/web/calibration"),
                        ("post", "/api/abort"), ("get", "/web/shots/20260101-000000-abcd/summary")):
        r = client.request(method, url, headers=_csrf(client), json={"all": True})
        assert r.status_code == 403 and "booth page may not" in r.json()["error"], url
    assert rig.trigger.fired == []
    # a guest session (the login page) may do nothing at all
    guest = TestClient(client.app)
    guest.get("/console")
    assert guest.post("/api/shots", headers=_csrf(guest)).status_code == 401


def test_console_login_rotates_the_session_and_logout_ends_it(booth) -> None:
    client, _, _ = booth()
    page = client.get("/console")
    assert page.status_code == 200 and 'data-testid="login-form"' in page.text and "{{" not in page.text
    token = re.search(r'name="csrf" value="([^"]+)"', page.text).group(1)
    assert token == client.cookies["hb_csrf"]
    before = client.cookies["hb_session"]
    r = client.post("/console/login", data={"password": "wrong", "csrf": token}, follow_redirects=False)
    assert r.status_code == 401 and "Wrong password or console token." in r.text
    r = client.post("/console/login", data={"password": PASSWORD}, follow_redirects=False)
    assert r.status_code == 403 and "expired" in r.text  # no CSRF field
    r = client.post("/console/login", data={"password": PASSWORD, "csrf": token}, follow_redirects=False)
    assert r.status_code == 303
    assert client.cookies["hb_session"] != before and client.cookies["hb_csrf"] != token  # no session fixation
    assert app_sessions(client).get(before) is None
    console = client.get("/console")
    assert 'data-testid="camera-grid"' in console.text and client.get("/web/rig").status_code == 200
    big = client.post("/console/login", content=b"password=" + b"x" * 9000,
                      headers={"content-type": "application/x-www-form-urlencoded"}, follow_redirects=False)
    assert big.status_code == 413
    # the console token logs in as well; the booth token does not
    other = TestClient(client.app)
    tok = re.search(r'name="csrf" value="([^"]+)"', other.get("/console").text).group(1)
    assert other.post("/console/login", data={"password": BOOTH_TOKEN, "csrf": tok}, follow_redirects=False).status_code == 401
    assert other.post("/console/login", data={"password": CONSOLE_TOKEN, "csrf": tok}, follow_redirects=False).status_code == 303
    # logout needs the CSRF token, then the session is gone
    assert client.post("/console/logout").status_code == 403
    r = client.post("/console/logout", headers=_csrf(client))
    assert r.status_code == 200 and r.json() == {"logged_out": True}
    assert client.get("/web/rig").status_code == 401
    assert 'data-testid="login-form"' in client.get("/console").text


def _login_form(client: TestClient) -> str:
    return re.search(r'name="csrf" value="([^"]+)"', client.get("/console").text).group(1)


def test_failed_logins_are_rate_limited_per_address_and_never_lock_out_another(booth) -> None:
    client, _, _ = booth(limiter=FailureLimiter(max_failures=3, window_s=60.0, lockout_s=30.0))
    token = _login_form(client)
    for _ in range(3):
        assert client.post("/console/login", data={"password": "guess", "csrf": token}, follow_redirects=False).status_code == 401
    # the guessing address: refused unchecked, the right password too (checking it would let it go on guessing)
    r = client.post("/console/login", data={"password": PASSWORD, "csrf": token}, follow_redirects=False)
    assert r.status_code == 429 and int(r.headers["retry-after"]) >= 29 and "Too many failed attempts" in r.text
    # another address: logs in with the right password whatever the first one guessed
    with TestClient(client.app, client=("10.0.0.7", 50000)) as other:
        r = other.post("/console/login", data={"password": PASSWORD, "csrf": _login_form(other)}, follow_redirects=False)
        assert r.status_code == 303


def test_x_forwarded_for_counts_only_from_a_trusted_proxy(tmp_path: Path) -> None:
    """A local guesser that rotates X-Forwarded-For stays one address; behind a configured proxy each forwarded
    client is its own (and a client of the proxy cannot lock out another)."""
    def make(trusted: tuple[str, ...]) -> tuple[TestClient, Daemon]:
        api = ApiConfig(**{**API.model_dump(), "trusted_proxies": trusted})
        config = rig_config(tmp_path / "-".join(trusted or ("none",)), 2, api=api)
        rig = FakeRig(config, tmp_path / "cards")
        store = ShootStore(config.store_dir)
        events = EventBus()
        daemon = Daemon(config, RigDevices(config, rig.trigger, rig.cameras), store,
                        PipelineQueue(store.queue_path, tiny_pipeline, events=events), events).start()
        app = create_web_app(daemon, config, limiter=FailureLimiter(max_failures=2, window_s=60.0, lockout_s=30.0))
        return TestClient(app, client=("127.0.0.1", 40000)), daemon

    def login(client: TestClient, password: str, forwarded: str) -> int:
        return client.post("/console/login", data={"password": password, "csrf": _login_form(client)},
                           headers={"X-Forwarded-For": forwarded}, follow_redirects=False).status_code

    client, daemon = make(())
    try:
        assert [login(client, "guess", f"203.0.113.{k}") for k in range(3)] == [401, 401, 429]
    finally:
        client.close()
        daemon.stop()
    client, daemon = make(("127.0.0.1",))
    try:
        assert [login(client, "guess", "203.0.113.5") for _ in range(3)] == [401, 401, 429]
        # a forged entry left of the proxy's own is the guesser's to write: ignored
        assert login(client, "guess", "198.51.100.1, 203.0.113.5") == 429
        assert login(client, PASSWORD, "203.0.113.6") == 303
    finally:
        client.close()
        daemon.stop()


def test_session_store_expires_evicts_guests_first_and_replaces() -> None:
    now = [0.0]
    store = SessionStore(idle_s={"booth": 10.0, "console": 20.0, "guest": 5.0}, max_sessions=3, clock=lambda: now[0])
    c = store.create("console")
    b = store.create("booth")
    g = store.create("guest")
    assert store.create("booth") and store.get(g.id) is None and store.get(c.id) is c  # the guest went first
    now[0] = 11.0
    assert store.get(b.id) is None and store.get(c.id) is c
    new = store.replace(c, "console")
    assert new.id != c.id and new.csrf != c.csrf and store.get(c.id) is None and store.get(new.id) is new
    assert new.csrf_ok(new.csrf) and not new.csrf_ok(c.csrf) and not new.csrf_ok("")
    with pytest.raises(ValueError, match="unknown session role"):
        store.create("admin")


# ---------------------------------------------------------------------------------------------- one control API
def _bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_the_same_control_call_gets_the_same_answer_through_a_token_and_a_session(booth) -> None:
    """/api is one router whatever the credential: the same bad input is refused with the same status and body
    through the console token and through a console session."""
    client, daemon, rig = booth(4)
    _console(client)
    sid = _shoot(client, daemon)
    fired = list(rig.trigger.fired)  # the shot's
    token = TestClient(client.app)  # no cookies: the token alone
    cases = [
        ("post", "/api/shots", {"json": {"kind": 3}}, 422), ("post", "/api/shots", {"json": {"kind": "wig"}}, 422),
        ("post", "/api/shots", {"content": b"not json"}, 422), ("post", "/api/shots", {"json": [1]}, 422),
        ("post", "/api/trigger-test", {"json": {}}, 422), ("post", "/api/trigger-test", {"json": {"channel": True}}, 422),
        ("post", "/api/trigger-test", {"json": {"channel": 99}}, 422),
        ("post", f"/api/shots/{sid}/pipeline", {"json": {"stage": ""}}, 422),
        ("post", f"/api/shots/{sid}/pipeline", {"json": {"stage": "fitting"}}, 422),
        ("post", "/api/shots/20260101-000000-abcd/pipeline", {"json": {}}, 404),
        ("post", f"/api/shots/{sid}/pipeline/cancel", {}, 409),
        ("post", "/api/shots/20260101-000000-abcd/pipeline/cancel", {}, 404),
        ("get", f"/api/shots/{sid}/files/..%2F..%2Fpipeline.sqlite", {}, 404),
        ("get", f"/api/shots/{sid}/files/images/nope.jpg", {}, 404),
    ]
    for method, url, kw, status in cases:
        by_token = token.request(method, url, headers=_bearer(CONSOLE_TOKEN), **kw)
        by_session = client.request(method, url, headers=_csrf(client), **kw)
        assert by_token.status_code == by_session.status_code == status, (url, kw, by_token.text, by_session.text)
        assert by_token.json() == by_session.json() and set(by_token.json()) == {"error"}, (url, kw)
    assert "unknown stage 'fitting'" in token.post(f"/api/shots/{sid}/pipeline", json={"stage": "fitting"},
                                                   headers=_bearer(CONSOLE_TOKEN)).json()["error"]
    assert rig.trigger.fired == fired and [r["id"] for r in daemon.shots()] == [sid]  # nothing was fired or started
    assert [j.stage for j in daemon.queue.jobs(shoot_id=sid)] == [None]  # nor re-queued


def test_a_session_without_csrf_and_a_token_without_the_permission_are_refused(booth) -> None:
    client, daemon, rig = booth(3)
    _console(client)
    sid = _shoot(client, daemon)
    fired = list(rig.trigger.fired)  # the shot's
    kiosk = TestClient(client.app)
    _pair(kiosk)  # a paired booth page's session
    plain = TestClient(client.app)
    control = [("/api/shots", {}), ("/api/trigger-test", {"all": True}), ("/api/abort", {}),
               (f"/api/shots/{sid}/pipeline", {}), (f"/api/shots/{sid}/pipeline/cancel", {})]
    for url, body in control:
        for headers in ({}, {"X-CSRF-Token": "forged"}):  # the console session, without its CSRF token
            r = client.post(url, json=body, headers=headers)
            assert r.status_code == 403 and "CSRF" in r.json()["error"], url
        r = plain.post(url, json=body)
        assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer"), url
        assert "Bearer" in r.json()["error"] and "log in to the console" in r.json()["error"]
    for url, body in control[1:]:  # the booth role may start shots and nothing else here, by token or by page
        r = plain.post(url, json=body, headers=_bearer(BOOTH_TOKEN))
        assert r.status_code == 403 and r.json()["error"].startswith("the booth token may not"), url
        r = kiosk.post(url, json=body, headers=_csrf(kiosk))
        assert r.status_code == 403 and r.json()["error"].startswith("the booth page may not"), url
    for who, headers in ((plain, _bearer(BOOTH_TOKEN)), (kiosk, _csrf(kiosk))):
        r = who.post("/api/shots", json={"kind": "calibration"}, headers=headers)
        assert r.status_code == 403 and "may not start a calibration shot" in r.json()["error"]
    r = plain.get(f"/api/shots/{sid}/files/hair/hair.hair", headers=_bearer(BOOTH_TOKEN))
    assert r.status_code == 403 and r.json()["error"] == f"shot {sid} was not taken from this booth token"
    assert rig.trigger.fired == fired and [r["id"] for r in daemon.shots()] == [sid]
    assert daemon.queue.latest_for(sid).state == "done" and len(daemon.queue.jobs(shoot_id=sid)) == 1
    # a token request is the token's, whatever cookies come with it (and, sent explicitly, needs no CSRF token)
    r = kiosk.post("/api/trigger-test", json={"channel": 1}, headers=_bearer(CONSOLE_TOKEN))
    assert r.status_code == 200 and rig.trigger.fired == [*fired, (1,)]
    assert kiosk.post("/api/trigger-test", json={"all": True}, headers={**_csrf(kiosk), **_bearer("wrong")}).status_code == 401
    # the console session may start a calibration shot, like the console token
    r = client.post("/api/shots", json={"kind": "calibration"}, headers=_csrf(client))
    assert r.status_code == 202, r.text
    assert daemon.wait(r.json()["id"], 20).kind == "calibration"


# ---------------------------------------------------------------------------------------------- booth flow
def test_booth_shot_result_files_and_decision(booth) -> None:
    client, daemon, _ = booth()
    _pair(client)
    sid = _shoot(client, daemon)
    r = client.get(f"/web/shots/{sid}/result")
    assert r.status_code == 200, r.text
    res = r.json()
    assert res["hair"] == f"/api/shots/{sid}/files/hair/hair.hair"
    assert res["reference"] == f"/api/shots/{sid}/files/images/{image_name(FRONTAL, f'SNT{FRONTAL:04d}')}"
    assert res["reference_camera"] == FRONTAL and res["missing"] == [] and res["decision"] is None
    hair = client.get(res["hair"])
    assert hair.status_code == 200 and hair.content[:4] == b"HAIR"
    assert client.get(res["reference"]).content[:2] == b"\xff\xd8"
    # the booth may load its result and nothing else of the shoot
    for other in ("manifest.json", "hair/hair.ply", f"images/{image_name(1, 'SNT0001')}"):
        assert client.get(f"/api/shots/{sid}/files/{other}").status_code == 403, other
    # another booth page does not see this shot
    stranger = TestClient(client.app)
    _pair(stranger)
    assert stranger.get(f"/web/shots/{sid}/result").status_code == 403
    # the decision lands in booth.json beside the manifest; the shoot itself is untouched and still validates
    folder = daemon.store.shoots_dir / sid
    manifest_before = (folder / "manifest.json").read_bytes()
    assert client.post(f"/web/shots/{sid}/decision", json={"keep": "yes"}, headers=_csrf(client)).status_code == 422
    r = client.post(f"/web/shots/{sid}/decision", json={"keep": True}, headers=_csrf(client))
    assert r.status_code == 200 and r.json()["keep"] is True
    r = client.post(f"/web/shots/{sid}/decision", json={"keep": False}, headers=_csrf(client))
    rec = json.loads((folder / "booth.json").read_text())
    assert rec["keep"] is False and [h["keep"] for h in rec["history"]] == [True, False] and rec["by"] == "booth"
    assert (folder / "manifest.json").read_bytes() == manifest_before
    load_shoot(folder)
    assert not list(folder.glob(".*tmp*"))


def test_viewer_preview_is_the_decimated_hairstyle_with_colour_and_head(booth) -> None:
    import struct

    client, daemon, _ = booth()
    _pair(client)
    sid = _shoot(client, daemon)
    url = client.get(f"/web/shots/{sid}/result").json()["preview"]
    r = client.get(url)
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    magic, version, n, k, flags, n_v, n_t, total = struct.unpack_from("<4s7I", r.content)
    assert (magic, version, n, k, flags, total) == (b"HBPV", 1, 3, 16, 3, 3)
    pts = np.frombuffer(r.content, "<f4", count=3 * n * k, offset=32).reshape(n, k, 3)
    np.testing.assert_allclose(pts[:, 0], [[0, 80, 5], [10, 80, 5], [20, 80, 5]], atol=1e-4)  # roots kept
    np.testing.assert_allclose(pts[:, -1, 1], 0.0, atol=1e-4)  # tips kept
    at = 32 + 12 * n * k
    rgb = np.frombuffer(r.content, np.uint8, count=3 * n, offset=at).reshape(n, 3)
    assert rgb[0].tolist() == [188, 124, 89]  # linear (0.5, 0.2, 0.1) as sRGB
    at += 12
    verts = np.frombuffer(r.content, "<f4", count=3 * n_v, offset=at).reshape(-1, 3)
    assert n_t > 100 and len(r.content) == at + 12 * n_v + 12 * n_t
    assert abs(np.linalg.norm(verts - [10, 0, 0], axis=1).max() - 80.0) < 1e-3
    two = client.get(f"/web/shots/{sid}/preview?strands=2&points=4").content
    assert struct.unpack_from("<4s7I", two)[2:4] == (2, 4)
    assert len(two) < len(r.content)
    stranger = TestClient(client.app)
    _pair(stranger)
    assert stranger.get(url).status_code == 403


def test_result_is_404_until_the_hair_exists_and_a_second_shot_is_409(booth) -> None:
    client, daemon, _ = booth(3, faults={2: "late"}, late_s=0.8)
    _pair(client)
    first = client.post("/api/shots", headers=_csrf(client))
    second = client.post("/api/shots", headers=_csrf(client))
    assert first.status_code == 202 and second.status_code == 409 and first.json()["id"] in second.json()["error"]
    sid = first.json()["id"]
    r = client.get(f"/web/shots/{sid}/result")
    assert r.status_code in (404, 409) and sid in r.json()["error"]
    daemon.wait(sid, 20)
    assert daemon.queue.wait_idle(20)
    assert client.get(f"/web/shots/{sid}/result").status_code == 200


# ---------------------------------------------------------------------------------------------- console
def test_console_summary_list_thumbnails_exports_and_rerun(booth) -> None:
    client, daemon, _ = booth(4, faults={4: "no-frame"})
    _console(client)
    sid = _shoot(client, daemon)
    s = client.get(f"/web/shots/{sid}/summary").json()
    assert s["status"] == "partial" and s["cameras_ok"] == 3 and s["cameras_expected"] == 4 and s["missing"] == [4]
    assert s["pipeline"] == "done" and s["stages"] == list(STAGES)
    assert [e["format"] for e in s["exports"]] == ["hair", "ply", "data"]  # the hairstyle, not the cover strands
    assert all(e["bytes"] > 0 and e["suits"] for e in s["exports"]) and s["preview"].startswith(f"/web/shots/{sid}/preview")
    assert s["hair"].endswith("/files/hair/hair.hair") and s["fit_preview"].endswith("/files/hair/preview.png")
    assert s["cloud"].endswith("/files/recon/cloud.ply") and s["cloud_preview"] is None
    assert [im["position"] for im in s["images"]] == [1, 2, 3, 4] and s["images"][3]["url"] is None
    for e in s["exports"]:
        got = client.get(e["url"])
        assert got.status_code == 200 and _strand_count(got.content, e["format"]) == 3
    th = client.get(s["images"][0]["thumb"].replace("w=216", "w=32"))
    assert th.status_code == 200 and th.headers["content-type"] == "image/jpeg"
    assert cv2.imdecode(np.frombuffer(th.content, np.uint8), cv2.IMREAD_COLOR).shape[1] == 32
    assert client.get(f"/web/shots/{sid}/thumbs/manifest.json").status_code == 404
    assert client.get(f"/api/shots/{sid}/files/manifest.json").json()["shoot_id"] == sid  # the console sees every file
    for bad in ("..%2F..%2Fpipeline.sqlite", "images/%2e%2e/%2e%2e/%2e%2e/pipeline.sqlite", "%2Fetc%2Fpasswd"):
        assert client.get(f"/api/shots/{sid}/files/{bad}").status_code == 404, bad
    rows = client.get("/web/shots").json()["shots"]
    assert rows[0]["id"] == sid and [m["position"] for m in rows[0]["missing"]] == [4] and rows[0]["cameras_expected"] == 4
    assert rows[0]["timings_s"]["total_s"] > 0 and rows[0]["pipeline"]["state"] == "done"
    r = client.post(f"/api/shots/{sid}/pipeline", json={"stage": "hairstyle"}, headers=_csrf(client))
    assert r.status_code == 202 and r.json()["stage"] == "hairstyle"
    assert daemon.queue.wait_idle(20)
    assert daemon.queue.latest_for(sid).report["force"] == ["hairstyle"]
    for bad in ("", "fitting"):
        r = client.post(f"/api/shots/{sid}/pipeline", json={"stage": bad}, headers=_csrf(client))
        assert r.status_code == 422 and "stage" in r.json()["error"], bad
    assert client.get("/web/shots/no-such-shot/summary").status_code == 404


class SteadyPipeline:
    """Stands in for a long reconstruction: reports progress every 10 ms until ``release`` is set (at most 10 s),
    then writes the tiny hairstyle. A cancelled job stops at its next report."""

    def __init__(self) -> None:
        self.release = threading.Event()

    def __call__(self, shoot_dir: Path, progress: Callable[..., None], **kw: Any) -> dict[str, Any]:
        for i in range(1000):
            progress("stereo", i / 1000)
            if self.release.wait(0.01):
                return tiny_pipeline(shoot_dir, progress, **kw)
        raise RuntimeError("neither released nor cancelled within 10 s")


def _until(pred: Callable[[], bool], timeout_s: float = 5.0) -> None:
    import time

    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.01)


def _take(client: TestClient, daemon: Daemon) -> str:
    """Start a shot from ``client``'s page and wait until it is stored (not for its pipeline)."""
    r = client.post("/api/shots", headers=_csrf(client))
    assert r.status_code == 202, r.text
    daemon.wait(r.json()["id"], 20)
    return r.json()["id"]


def test_a_retake_cancels_the_shoots_pending_pipeline_job(booth) -> None:
    pipe = SteadyPipeline()
    client, daemon, _ = booth(3, pipeline=pipe)
    try:
        _pair(client)
        first = _take(client, daemon)
        _until(lambda: daemon.queue.latest_for(first).state == "running")
        second = _take(client, daemon)
        assert daemon.queue.latest_for(second).state == "queued"  # behind the first: one job at a time
        # retake of the queued one: cancelled at once; of the running one: stopped at its next progress report
        r = client.post(f"/web/shots/{second}/decision", json={"keep": False}, headers=_csrf(client))
        assert r.status_code == 200 and r.json()["keep"] is False
        job = r.json()["pipeline"]
        assert job["state"] == "cancelled" and job["error"] == "cancelled by a retake (booth page)"
        r = client.post(f"/web/shots/{first}/decision", json={"keep": False}, headers=_csrf(client))
        assert r.json()["pipeline"]["state"] == "running" and r.json()["pipeline"]["cancelling"] is True
        _until(lambda: daemon.queue.latest_for(first).state == "cancelled")
        assert daemon.queue.latest_for(first).error == "cancelled by a retake (booth page)"
        assert [j.state for j in daemon.queue.jobs()] == ["cancelled", "cancelled"]  # neither failed
        ended = {(e.data["shot"], e.data["state"]) for e in daemon.events.since(0) if e.kind == "pipeline"}
        assert {(first, "cancelled"), (second, "cancelled")} <= ended and (first, "failed") not in ended
        # keeping a shot does not touch its job; a retake of a shoot whose job is over has nothing to cancel
        third = _take(client, daemon)
        _until(lambda: daemon.queue.latest_for(third).state == "running")
        r = client.post(f"/web/shots/{third}/decision", json={"keep": True}, headers=_csrf(client))
        assert r.json()["pipeline"] is None and daemon.queue.latest_for(third).state == "running"
        pipe.release.set()
        assert daemon.queue.wait_idle(10) and daemon.queue.latest_for(third).state == "done"
        r = client.post(f"/web/shots/{third}/decision", json={"keep": False}, headers=_csrf(client))
        assert r.json()["pipeline"] is None and daemon.queue.latest_for(third).state == "done"
        # what the console shows of it
        console = _console(TestClient(client.app))
        rows = {r["id"]: r for r in console.get("/web/shots").json()["shots"]}
        assert [(rows[s]["kind"], rows[s]["decision"], rows[s]["pipeline"]["state"]) for s in (first, second, third)] == [
            ("hair", "retake", "cancelled"), ("hair", "retake", "cancelled"), ("hair", "retake", "done")]
        s = console.get(f"/web/shots/{first}/summary").json()
        assert s["pipeline"] == "cancelled" and s["pipeline_error"] == "cancelled by a retake (booth page)"
        assert [j["state"] for j in s["pipeline_jobs"]] == ["cancelled"] and s["pipeline_cancellable"] is False
        assert s["kind"] == "hair" and s["decision_word"] == "retake" and s["decision"]["keep"] is False
        assert console.get("/api/health").json()["pipeline"]["counts"]["cancelled"] == 2
    finally:
        pipe.release.set()


def test_the_console_cancels_a_running_job_and_may_run_it_again(booth) -> None:
    pipe = SteadyPipeline()
    client, daemon, _ = booth(3, pipeline=pipe)
    try:
        _console(client)
        sid = _take(client, daemon)
        _until(lambda: daemon.queue.latest_for(sid).state == "running")
        s = client.get(f"/web/shots/{sid}/summary").json()
        assert s["pipeline"] == "running" and s["pipeline_cancellable"] is True
        url = f"/api/shots/{sid}/pipeline/cancel"
        r = client.post(url)
        assert r.status_code == 403 and "CSRF" in r.json()["error"]
        kiosk = TestClient(client.app)
        _pair(kiosk)
        r = kiosk.post(url, headers=_csrf(kiosk))
        assert r.status_code == 403 and "booth page may not" in r.json()["error"]
        assert daemon.queue.latest_for(sid).cancel_at is None
        r = client.post(url, headers=_csrf(client))
        assert r.status_code == 200 and r.json()["cancelling"] is True
        _until(lambda: daemon.queue.latest_for(sid).state == "cancelled")
        assert daemon.queue.latest_for(sid).error == "cancelled from the console"
        r = client.post(url, headers=_csrf(client))
        assert r.status_code == 409 and "no queued or running pipeline job" in r.json()["error"]
        assert client.post("/api/shots/20260101-000000-abcd/pipeline/cancel", headers=_csrf(client)).status_code == 404
        pipe.release.set()
        r = client.post(f"/api/shots/{sid}/pipeline", json={}, headers=_csrf(client))
        assert r.status_code == 202
        assert daemon.queue.wait_idle(10)
        s = client.get(f"/web/shots/{sid}/summary").json()
        assert [j["state"] for j in s["pipeline_jobs"]] == ["done", "cancelled"] and s["hair"] is not None
    finally:
        pipe.release.set()


def _strand_count(data: bytes, fmt: str) -> int:
    """Strand count of a downloaded export (written to a temp file and read back with hairfit)."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / f"x.{fmt}"
        p.write_bytes(data)
        return read_strands(p).n_strands


def test_console_rig_grid_trigger_test_wire_log_and_fault_log(booth) -> None:
    client, daemon, rig = booth(4, faults={2: "battery-low", 3: "settings"})
    _console(client)
    sid = _shoot(client, daemon)
    cams = {c["position"]: c for c in client.get("/web/rig").json()["cameras"]}
    assert [p for p in cams] == [1, 2, 3, 4]
    assert cams[2]["ok"] is False and cams[2]["cause"] == "battery 5 %" and cams[2]["battery_pct"] == 5
    assert cams[3]["differs"] is True and cams[3]["settings_differences"]["iso"] == [100, 800]
    assert cams[1]["ok"] is True and cams[1]["last_frame"].startswith(f"/web/shots/{sid}/thumbs/images/pos01_")
    assert client.get(cams[1]["last_frame"]).headers["content-type"] == "image/jpeg"
    r = client.post("/api/trigger-test", json={"channel": 1}, headers=_csrf(client))
    assert r.status_code == 200 and r.json()["channels"] == [1] and rig.trigger.fired[-1] == (1,)
    assert client.post("/api/trigger-test", json={}, headers=_csrf(client)).status_code == 422
    assert client.post("/api/trigger-test", json={"channel": True}, headers=_csrf(client)).status_code == 422
    assert client.post("/api/trigger-test", json={"channel": 99}, headers=_csrf(client)).status_code == 422
    assert client.post("/api/trigger-test", json={"all": True}, headers=_csrf(client)).json()["channels"] == [0, 1, 2, 3]
    assert client.get("/web/wire-log").json() == {"devices": []}  # the fake trigger keeps no wire log
    daemon.events.publish("fault", {"device": "trigger box A", "cause": "no acknowledgement"})
    f = client.get("/web/faults").json()
    assert "trigger box A: no acknowledgement" in [e["text"] for e in f["events"]]
    assert client.get(f"/web/faults?after={f['last_event_id']}").json()["events"] == []
    assert client.post("/api/abort", headers=_csrf(client)).json() == {"aborting": False}


def test_wire_log_is_split_per_esper_box() -> None:
    class Chain:
        name = "esper chain"

        def wire_log(self) -> list[str]:
            return ["box0 >>> S", "box0 <<< tenFour", "box1 >>> S", "reopened port /dev/ttyACM1"]

    devs = wire_devices(Chain())
    assert devs == [{"device": "esper chain box0", "lines": ["box0 >>> S", "box0 <<< tenFour"]},
                    {"device": "esper chain box1", "lines": ["box1 >>> S"]},
                    {"device": "esper chain", "lines": ["reopened port /dev/ttyACM1"]}]
    assert wire_devices(object()) == []


def test_calibration_tab_shows_the_rig_calibration_then_a_run(booth, tmp_path: Path) -> None:
    """The run substitutes the calibrator (``calibrate=``): the real one (pycolmap SfM) needs target photos, and
    the fake rig's photos are noise. It returns the rig's model with known per-camera errors; what is tested is the
    wiring: a shot through the daemon, the ok photos and the rig calibration's centres handed over, the result
    written and shown per camera."""
    from recon.calibrate import CalibrationResult

    seen: dict[str, Any] = {}

    def calibrate(image_dir: Path, names: list[str], *, layout: Any, rig_id: str, progress: Callable[..., None]) -> Any:
        seen.update(image_dir=Path(image_dir), names=list(names), layout=layout, rig_id=rig_id)
        for stage in ("features", "matching", "mapping"):
            progress(stage, 1.0)
        model = read_model(daemon.config.calibration_dir)
        per = {n: 0.1 * (i + 1) for i, n in enumerate(sorted(names))}
        report = {"calibration_id": f"{rig_id}@abc", "unregistered": [], "reprojection_error_px": {
            "mean": 0.25, "per_camera": {n: {"mean_px": v, "observations": 100} for n, v in per.items()}}}
        return CalibrationResult(model, f"{rig_id}@abc", sorted(names), [], per, 0.25, True, report)

    client, daemon, _ = booth(4, faults={4: "no-frame"}, calibrate=calibrate)
    _console(client)
    st = client.get("/web/calibration").json()
    assert "available" not in st and st["running"] is False and st["source"].startswith("rig calibration")
    assert [(c["position"], c["registered"], c["mean_error_px"], c["observations"]) for c in st["cameras"]] == [
        (1, True, None, 0), (2, True, None, 0), (3, True, None, 0), (4, True, None, 0)]  # the fake model has no 3D points
    r = client.post("/web/calibration", headers=_csrf(client))
    assert r.status_code == 202 and r.json()["state"] == "shooting"
    assert client.post("/web/calibration", headers=_csrf(client)).status_code in (202, 409)
    assert client.app.state.web_calibration.wait(30)
    st = client.get("/web/calibration").json()
    assert st["job"]["state"] == "done", st["job"]
    assert seen["names"] == [image_name(p, f"SNT{p:04d}") for p in (1, 2, 3)] and seen["rig_id"] == "test-rig"
    assert seen["image_dir"].name == "images" and set(seen["layout"].centres) == set(seen["names"])
    # the survey is the rig calibration's centres: no focal length claimed, its source named
    assert seen["layout"].focal_px is None and seen["layout"].source.startswith("rig calibration")
    out = Path(st["job"]["out_dir"])
    assert (out / "calibration.json").is_file() and (out / "cameras.txt").is_file() and out.parent.name == "calibrations"
    assert [(c["position"], c["registered"], c["mean_error_px"]) for c in st["cameras"]] == [
        (1, True, pytest.approx(0.1)), (2, True, pytest.approx(0.2)), (3, True, pytest.approx(0.3)), (4, False, None)]
    assert st["mean_px"] == pytest.approx(0.25) and st["calibration_id"] == "test-rig@abc"
    # the calibration shoot is listed as one and was never queued for the hair pipeline
    cal = st["job"]["shot"]
    assert daemon.queue.jobs(shoot_id=cal) == []
    row = next(r for r in client.get("/web/shots").json()["shots"] if r["id"] == cal)
    assert row["kind"] == "calibration" and row["pipeline"] is None and row["decision"] is None
    s = client.get(f"/web/shots/{cal}/summary").json()
    assert s["kind"] == "calibration" and s["pipeline"] is None and s["pipeline_jobs"] == [] and not s["pipeline_cancellable"]
    r = client.post(f"/api/shots/{cal}/pipeline", json={}, headers=_csrf(client))
    assert r.status_code == 409 and "calibration shoot" in r.json()["error"]


def test_calibration_errors_are_computed_from_a_model_with_points(booth) -> None:
    client, daemon, _ = booth(3)
    model = read_model(daemon.config.calibration_dir)
    im = model.image_by_name(image_name(1, "SNT0001"))
    cam = model.cameras[im.camera_id]
    xyz = np.array([[0.0, 0.0, 0.0]])
    px, _ = im.project(cam, xyz)
    im.xys = px + np.array([[3.0, 4.0]])  # 5 px off
    im.point3D_ids = np.array([7])
    model.points3D[7] = Point3D(7, xyz[0], np.zeros(3, np.uint8), 5.0, np.array([im.image_id]), np.array([0]))
    write_model(daemon.config.calibration_dir, model)
    _console(client)
    rows = {c["position"]: c for c in client.get("/web/calibration").json()["cameras"]}
    assert rows[1]["mean_error_px"] == pytest.approx(5.0) and rows[1]["observations"] == 1
    assert rows[2]["observations"] == 0


# ---------------------------------------------------------------------------------------------- shoot-folder helpers
def test_find_outputs_prefers_the_hairstyle_and_ignores_truth_and_cover(tmp_path: Path) -> None:
    root = tmp_path / "shoot"
    for rel in ("hair/cover.hair", "hair/hair.hair", "hair/hair.usdc", "hair/hair.ply", "hair/scalp.ply", "hair/preview.png",
                "hair/report.json", "recon/cloud.ply", "recon/cloud_preview.png", "truth/strands.hair", "hair/.hair.hair.tmp1"):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(b"x")
    out = find_outputs(root)
    assert out.hair == "hair/hair.hair" and out.exports == (("hair", "hair/hair.hair"), ("usdc", "hair/hair.usdc"),
                                                            ("ply", "hair/hair.ply"))
    assert (out.cloud, out.cloud_preview, out.fit_preview, out.report) == (
        "recon/cloud.ply", "recon/cloud_preview.png", "hair/preview.png", "hair/report.json")
    (root / "hair" / "hair.hair").unlink()
    (root / "hair" / "hair.usdc").unlink()
    (root / "hair" / "hair.ply").unlink()
    assert find_outputs(root).hair is None and find_outputs(root).exports == ()  # cover strands and scalp are not results
    empty = find_outputs(tmp_path / "nothing")
    assert empty.hair is None and empty.exports == () and empty.fit_preview is None


def test_viewing_directions_match_the_rotation_and_the_frontal_camera_is_found() -> None:
    from studio.rig import make_rig

    rng = np.random.default_rng(5)
    q = rng.normal(size=(20, 4))
    dirs = viewing_directions(q)
    want = np.stack([qvec_to_rotmat(x).T @ np.array([0.0, 0.0, 1.0]) for x in q])
    np.testing.assert_allclose(dirs, want, atol=1e-12)
    rig = make_rig(seed=0, n_cameras=66)
    model = rig.colmap_model()
    # independently: the camera whose line of sight from its centre to the head centre points most along -z
    aim = np.array([0.0, -30.0, 10.0])
    sight = np.stack([(aim - c.centre) / np.linalg.norm(aim - c.centre) for c in rig.cameras])
    best = rig.cameras[int(np.argmin(sight[:, 2]))]
    assert frontal_camera(model) == best.name
    assert model.image_by_name(best.name).centre[2] > 1000  # in front of the face
    others = [c.name for c in rig.cameras if c.name != best.name]
    second = frontal_camera(model, others)
    assert second != best.name and second in others
    assert frontal_camera(model, []) is None
    tiny = ColmapModel({1: ColmapCamera(1, "PINHOLE", 8, 8, np.array([1.0, 1, 4, 4]))},
                       {1: Image(1, np.array([1.0, 0, 0, 0]), np.zeros(3), 1, "a.jpg")})
    assert frontal_camera(tiny) == "a.jpg"


def test_record_decision_is_atomic_and_keeps_history(tmp_path: Path) -> None:
    folder = tmp_path / "s"
    folder.mkdir()
    assert read_decision(folder) is None
    errors: list[BaseException] = []

    def decide(k: int) -> None:
        try:
            record_decision(folder, "s", k % 2 == 0, by="booth")
        except BaseException as exc:  # collected and asserted below
            errors.append(exc)

    threads = [threading.Thread(target=decide, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    rec = read_decision(folder)
    assert not errors and len(rec["history"]) == 8 and rec["keep"] == rec["history"][-1]["keep"]
    assert [p.name for p in folder.iterdir()] == ["booth.json"]
    with pytest.raises(FileNotFoundError):
        record_decision(tmp_path / "missing", "x", True, by="booth")


def test_stages_are_the_pipelines_own_else_those_its_jobs_reported() -> None:
    jobs = [{"report": None, "progress": {"stage": "export"}},
            {"report": {"stages": [{"name": "cloud"}, "fitting"]}, "progress": {"stage": "fitting"}},
            {"report": {"stages": {"segmentation": 1.0}}, "progress": {"stage": "pipeline"}}]
    assert stages_of(jobs) == ["segmentation", "cloud", "fitting", "export"]
    assert stages_of(jobs, ("segment", "orient")) == ["segment", "orient"]
    assert stages_of([]) == []


def test_session_store_is_bounded_under_a_flood_of_page_opens() -> None:
    """Anyone can open the booth page; thousands of booth sessions must neither grow memory nor log a technician out."""
    store = SessionStore(max_sessions=500)
    tech = store.create("console")
    for _ in range(5000):
        store.create("booth")
    assert len(store) == 500 and store.get(tech.id) is tech and store.count("booth") == 499


# ---------------------------------------------------------------------------------------------- bad input
def test_a_chunked_login_form_over_8_kib_is_refused_while_it_is_read(booth) -> None:
    """No Content-Length: the form is stopped at the login limit as it arrives (413 JSON), never read whole."""
    client, _, _ = booth()

    def upload() -> Iterator[bytes]:
        for _ in range(200):  # 12.8 MB
            yield b"x" * 65536

    r = client.post("/console/login", content=upload(), headers={"content-type": "application/x-www-form-urlencoded"},
                    follow_redirects=False)
    assert r.status_code == 413 and r.json() == {"error": "request body too large: /console/login accepts at most 8 KiB"}
    big = client.post("/console/logout", content=b"csrf=" + b"x" * 9000,
                      headers={"content-type": "application/x-www-form-urlencoded"})
    assert big.status_code == 413 and "8 KiB" in big.json()["error"]
    assert "nosniff" in r.headers["x-content-type-options"]  # the refusal passes the app's other middleware
    assert _console(TestClient(client.app)).get("/console").status_code == 200  # the login works on


def test_bad_names_under_static_and_thumbs_are_404_json(booth) -> None:
    client, daemon, _ = booth()
    for bad in ("/static/a%00b.css", "/static/%00", "/static/" + "x" * 300 + ".css", "/static/" + "/".join(["y" * 250] * 20)):
        r = client.get(bad)
        assert r.status_code == 404 and r.json()["error"].startswith("no static file"), bad
    _console(client)
    sid = _shoot(client, daemon)
    for path in ("a" * 300 + ".jpg", "images/" + "b" * 300 + ".jpg"):
        for url in (f"/web/shots/{sid}/thumbs/{path}", f"/api/shots/{sid}/files/{path}"):
            r = client.get(url)
            assert r.status_code == 404 and "no file" in r.json()["error"], url


# ---------------------------------------------------------------------------------------------- pairing the booth
def _pairing_code(console: TestClient) -> str:
    r = console.post("/web/pairing/code", headers=_csrf(console))
    assert r.status_code == 201, r.text
    assert re.fullmatch(r"[A-Z2-9]{4}-[A-Z2-9]{4}", r.json()["code"]) and r.json()["expires_in_s"] == 300
    return r.json()["code"]


def _pair_form(client: TestClient, code: str) -> Any:
    page = client.get("/booth")
    token = re.search(r'name="csrf" value="([^"]+)"', page.text).group(1)
    return client.post("/booth/pair", data={"code": code, "csrf": token}, follow_redirects=False)


def test_a_pairing_code_from_the_console_pairs_one_kiosk_once(booth) -> None:
    client, daemon, _ = booth(3)
    console = _console(TestClient(client.app))
    kiosk, other = TestClient(client.app), TestClient(client.app)
    # only the console makes codes and sees the paired booths
    assert client.post("/web/pairing/code").status_code == 401
    paired = _pair(TestClient(client.app))
    r = paired.post("/web/pairing/code", headers=_csrf(paired))
    assert r.status_code == 403 and r.json()["error"].startswith("the booth page may not pairing")
    assert kiosk.get("/web/pairing").status_code == 401
    code = _pairing_code(console)
    r = _pair_form(kiosk, code.lower().replace("-", " "))  # typed in lower case, with a space: the same code
    assert r.status_code == 303 and r.headers["location"] == "/booth"
    assert kiosk.post("/api/shots", headers=_csrf(kiosk)).status_code == 202
    # the code is used up: a second kiosk typing it is refused, with the page and its plain words
    r = _pair_form(other, code)
    assert r.status_code == 401 and "wrong or has expired" in r.text and 'data-testid="not-paired"' in r.text
    assert other.post("/api/shots", headers=_csrf(other)).status_code == 401
    rows = console.get("/web/pairing").json()["booths"]  # newest first: the kiosk's, then the one paired by token
    assert [b["how"] for b in rows] == ["pairing code", "booth token"] and len({b["id"] for b in rows}) == 2
    assert rows[0]["address"] == "testclient" and "digest" not in rows[0]
    # the file keeps no secret: neither the code nor the session cookie is in it, and it is the owner's alone
    path = daemon.store.root / "paired-booths.json"
    text = path.read_text()
    assert kiosk.cookies["hb_booth"] not in text and code.replace("-", "") not in text
    assert path.stat().st_mode & 0o777 == 0o600


def test_a_pairing_code_expires_and_wrong_codes_are_limited(booth, tmp_path: Path) -> None:
    now = [1_000_000.0]
    client, _, _ = booth(3, limiter=FailureLimiter(max_failures=3, window_s=60.0, lockout_s=30.0),
                         pairings=Pairings(tmp_path / "pairings.json", code_s=60.0, clock=lambda: now[0]))
    console = _console(TestClient(client.app))
    code = console.post("/web/pairing/code", headers=_csrf(console)).json()["code"]
    now[0] += 61.0
    kiosk = TestClient(client.app)
    r = _pair_form(kiosk, code)
    assert r.status_code == 401 and "wrong or has expired" in r.text
    for wrong in ("ABCD-EFGH", "x"):
        assert _pair_form(kiosk, wrong).status_code == 401
    fresh = console.post("/web/pairing/code", headers=_csrf(console)).json()["code"]
    r = _pair_form(kiosk, fresh)  # locked out: refused before it is checked, the right code too
    assert r.status_code == 429 and int(r.headers["retry-after"]) > 0 and "try again in" in r.text
    assert console.get("/web/pairing").json()["booths"] == []
    assert kiosk.post("/api/shots", headers=_csrf(kiosk)).status_code == 401
    # the kiosk's wrong codes count apart from logins: the technician at the same address still logs in
    _console(TestClient(client.app))


def test_an_unpaired_booth_is_refused_at_once_and_a_restart_keeps_the_pairing(booth) -> None:
    client, daemon, _ = booth(3)
    kiosk = _pair(TestClient(client.app))
    cookie = kiosk.cookies["hb_booth"]
    before = _shoot(kiosk, daemon)
    assert kiosk.get(f"/web/shots/{before}/result").status_code == 200
    # a restart: a new app (new sessions in memory) over the same store; the kiosk's cookie still pairs it
    restarted = TestClient(create_web_app(daemon, daemon.config))
    for c in kiosk.cookies.jar:  # the kiosk's browser keeps its cookies (Max-Age) across the restart
        restarted.cookies.jar.set_cookie(c)
    assert restarted.cookies["hb_booth"] == cookie
    page = restarted.get("/booth")
    assert page.status_code == 200 and 'data-testid="booth"' in page.text
    assert restarted.get(f"/web/shots/{before}/result").status_code == 200  # it still sees the shot it took
    assert TestClient(restarted.app).get(f"/web/shots/{before}/result").status_code == 401
    r = restarted.post("/api/shots", headers=_csrf(restarted))
    assert r.status_code == 202, r.text
    daemon.wait(r.json()["id"], 20)
    # unpaired from the console: its next request is refused, and the page is "not paired" again
    console = _console(TestClient(restarted.app))
    (row,) = console.get("/web/pairing").json()["booths"]
    assert console.post(f"/web/pairing/{row['id']}/unpair", headers=_csrf(console)).json() == {"unpaired": row["id"]}
    r = restarted.post("/api/shots", headers=_csrf(restarted))
    assert r.status_code == 401 and "pair this browser" in r.json()["error"]
    assert 'data-testid="not-paired"' in restarted.get("/booth").text
    assert console.get("/web/pairing").json()["booths"] == []
    r = console.post(f"/web/pairing/{row['id']}/unpair", headers=_csrf(console))
    assert r.status_code == 404 and r.json()["error"] == f"no paired booth {row['id']!r}"
    # nor does the old app let it in any more
    assert kiosk.post("/api/shots", headers=_csrf(kiosk)).status_code == 401


def test_pairing_is_refused_beyond_max_paired_booths(booth, tmp_path: Path) -> None:
    client, _, _ = booth(3, pairings=Pairings(tmp_path / "pairings.json", max_booths=1))
    _pair(TestClient(client.app))
    r = _pair_form(TestClient(client.app), BOOTH_TOKEN)
    assert r.status_code == 409 and "1 booths are paired already" in r.text


def test_pairings_codes_and_file(tmp_path: Path) -> None:
    now = [1000.0]
    p = Pairings(tmp_path / "p.json", code_s=30.0, session_s=100.0, clock=lambda: now[0])
    codes = [p.new_code().code for _ in range(6)]  # at most five live: the first is gone
    assert not p.redeem(codes[0]) and p.redeem(codes[1]) and not p.redeem(codes[1])
    now[0] += 31.0
    assert not p.redeem(codes[2])  # expired
    secret, b = p.pair(how="booth token", address="10.0.0.5")
    assert p.lookup(secret) is b and p.lookup("nope") is None and p.lookup(None) is None
    again = Pairings(tmp_path / "p.json", session_s=100.0, clock=lambda: now[0])  # a restart reads the file
    assert again.lookup(secret).id == b.id
    now[0] += 101.0
    assert again.lookup(secret) is None and again.booths() == []  # the pairing expired
    (tmp_path / "p.json").write_text('{"format": "hairbooth-paired-booths", "booths": [{"id": 5}]}')
    assert Pairings(tmp_path / "p.json").booths() == []  # a damaged file pairs nobody (and says so in the log)


def test_the_health_says_when_processing_is_behind(booth) -> None:
    pipe = SteadyPipeline()
    client, daemon, _ = booth(3, pipeline=pipe, pipeline_config=PipelineConfig(max_queued_jobs=1))
    try:
        kiosk = _pair(TestClient(client.app))
        assert kiosk.get("/api/health").json()["pipeline"]["behind"] is False
        first = _take(kiosk, daemon)
        _until(lambda: daemon.queue.latest_for(first).state == "running")
        _take(kiosk, daemon)  # queued: the queue is at its cap
        health = kiosk.get("/api/health").json()["pipeline"]
        assert health["behind"] is True and health["max_queued_jobs"] == 1 and health["deferred"] == 0
        third = _take(kiosk, daemon)  # stored, and deferred
        events = [e.data for e in daemon.events.since(0) if e.kind == "pipeline" and e.data["shot"] == third]
        assert events[-1]["state"] == "deferred" and "the photos are kept" in events[-1]["error"]
        assert kiosk.get("/api/health").json()["pipeline"]["deferred"] == 1
    finally:
        pipe.release.set()


def test_the_result_carries_the_self_grade_band_of_the_report(tmp_path) -> None:
    from ui.web.control import _quality

    assert _quality(tmp_path) is None  # no report yet
    (tmp_path / "hair").mkdir()
    (tmp_path / "hair" / "report.json").write_text(json.dumps({"quality": {"total": 0.8, "band": "check", "views": {}}}))
    assert _quality(tmp_path) == {"total": 0.8, "band": "check"}
    (tmp_path / "hair" / "report.json").write_text("{not json")
    assert _quality(tmp_path) is None
