"""Attacks from the same machine against the real ``hairbooth daemon --mock`` (a process on the loopback, not a
stub), each refused cleanly: status, JSON body, and the right credential still getting in."""

from __future__ import annotations

import os
import re
import stat
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.capture.fakes import write_recorded_shoot
from tests.ui.processes import Process, base_url, start_mock_daemon

pytestmark = [pytest.mark.slow, pytest.mark.hwsim]


@pytest.fixture
def mock_daemon(tmp_path: Path) -> Iterator[Process]:
    old = os.umask(0)  # the daemon inherits it: whatever it writes must be private all the same
    try:
        p = start_mock_daemon(write_recorded_shoot(tmp_path / "recorded", 3), tmp_path / "store")
    finally:
        os.umask(old)
    try:
        yield p
    finally:
        code, rest = p.stop()
        assert code == 0, rest


def _from(address: str, base: str) -> httpx.Client:
    """A client whose connections come from ``address`` (any 127.x.y.z is this machine's loopback)."""
    return httpx.Client(base_url=base, transport=httpx.HTTPTransport(local_address=address), timeout=20)


def _login(client: httpx.Client, password: str, forwarded: str | None = None) -> httpx.Response:
    page = client.get("/console")
    csrf = re.search(r'name="csrf" value="([^"]+)"', page.text).group(1)
    headers = {"X-Forwarded-For": forwarded} if forwarded else {}
    return client.post("/console/login", data={"password": password, "csrf": csrf}, headers=headers)


def test_guessing_with_rotating_forwarded_headers_locks_out_only_the_guesser(mock_daemon: Process) -> None:
    base, console = base_url(mock_daemon), mock_daemon.value("console token")
    with _from("127.0.0.1", base) as guesser, _from("127.0.0.2", base) as technician:
        codes = [_login(guesser, "guess", forwarded=f"203.0.113.{k}").status_code for k in range(6)]
        assert codes == [401] * 5 + [429]  # X-Forwarded-For from an untrusted peer names nobody
        r = _login(guesser, console)
        assert r.status_code == 429 and int(r.headers["retry-after"]) > 0
        r = _login(technician, console)  # another address: the right token gets in at once
        assert r.status_code == 303 and r.headers["location"] == "/console"


def test_wrong_bearer_tokens_are_limited_per_address_and_malformed_ones_cost_nothing(mock_daemon: Process) -> None:
    base, booth = base_url(mock_daemon), mock_daemon.value("booth token")
    with _from("127.0.0.3", base) as guesser, _from("127.0.0.4", base) as kiosk:
        for bad in ("x", "x" * 200, "-" * 42):
            r = guesser.post("/api/abort", headers={"Authorization": f"Bearer {bad}"})
            assert r.status_code == 401 and "invalid token" in r.json()["error"]
        codes = [guesser.post("/api/abort", headers={"Authorization": f"Bearer {'x' * 43}"}).status_code for _ in range(6)]
        assert codes == [401] * 5 + [429]
        r = guesser.post("/api/abort", headers={"Authorization": f"Bearer {'y' * 43}"})
        assert r.status_code == 429 and "try again in" in r.json()["error"] and int(r.headers["retry-after"]) > 0
        r = kiosk.get("/api/health")
        assert r.status_code == 200
        r = kiosk.post("/api/shots", headers={"Authorization": f"Bearer {booth}"})
        assert r.status_code == 202, r.text


def test_the_secrets_file_and_the_queue_are_private(mock_daemon: Process, tmp_path: Path) -> None:
    store = tmp_path / "store"
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in (store, store / "mock-rig.toml", store / "pipeline.sqlite")}
    assert modes == {"store": 0o750, "mock-rig.toml": 0o600, "pipeline.sqlite": 0o640}
    assert Path(mock_daemon.value("config")) == store / "mock-rig.toml"


# ---------------------------------------------------------------------------------------------- the paired booth
def _pair(client: httpx.Client, code: str) -> httpx.Response:
    """The kiosk's "not paired" page, then its form with ``code`` (a pairing code or the booth token)."""
    page = client.get("/booth")
    assert page.status_code == 200 and 'data-testid="not-paired"' in page.text
    csrf = re.search(r'name="csrf" value="([^"]+)"', page.text).group(1)
    return client.post("/booth/pair", data={"code": code, "csrf": csrf})


def _csrf(client: httpx.Client) -> dict[str, str]:
    return {"X-CSRF-Token": client.cookies["hb_csrf"]}


def test_an_unpaired_browser_may_not_shoot_and_wrong_pairing_codes_are_limited_per_peer(mock_daemon: Process) -> None:
    base, booth = base_url(mock_daemon), mock_daemon.value("booth token")
    with _from("127.0.0.7", base) as stranger, _from("127.0.0.8", base) as kiosk:
        page = stranger.get("/")  # no booth session for opening the page, as there was before pairing existed
        assert 'data-testid="not-paired"' in page.text and 'data-testid="shoot-button"' not in page.text
        r = stranger.post("/api/shots", headers=_csrf(stranger))
        assert r.status_code == 401 and "pair this browser" in r.json()["error"]
        codes = [_pair(stranger, f"ABCD-EFG{c}").status_code for c in "23456"] + [_pair(stranger, "WXYZ-2345").status_code]
        assert codes == [401] * 5 + [429]
        r = _pair(stranger, booth)  # locked out: the right token is not even checked
        assert r.status_code == 429 and int(r.headers["retry-after"]) > 0 and "try again in" in r.text
        assert stranger.post("/api/shots", headers=_csrf(stranger)).status_code == 401
        r = _pair(kiosk, booth)  # another peer pairs at once with the booth token
        assert r.status_code == 303 and r.headers["location"] == "/booth"
        r = kiosk.post("/api/shots", headers=_csrf(kiosk))
        assert r.status_code == 202, r.text


def test_a_pairing_code_works_once_a_restart_keeps_the_pairing_and_an_unpaired_booth_is_refused(tmp_path: Path) -> None:
    recorded, store = write_recorded_shoot(tmp_path / "recorded", 3), tmp_path / "store"
    p = start_mock_daemon(recorded, store)
    try:
        base = base_url(p)
        with _from("127.0.0.9", base) as console, _from("127.0.0.10", base) as kiosk, _from("127.0.0.11", base) as other:
            assert _login(console, p.value("console token")).status_code == 303
            r = console.post("/web/pairing/code", headers=_csrf(console))
            assert r.status_code == 201, r.text
            code = r.json()["code"]
            assert _pair(kiosk, code).status_code == 303
            r = _pair(other, code)  # used up
            assert r.status_code == 401 and "wrong or has expired" in r.text
            jar = httpx.Cookies(kiosk.cookies)
    finally:
        code_, rest = p.stop()
        assert code_ == 0, rest
    assert oct((store / "paired-booths.json").stat().st_mode & 0o777) == "0o600"
    p = start_mock_daemon(recorded, store)  # a restart (on another port): the kiosk's cookie still pairs it
    try:
        base = base_url(p)
        with _from("127.0.0.10", base) as kiosk, _from("127.0.0.9", base) as console:
            kiosk.cookies = jar
            page = kiosk.get("/booth")
            assert 'data-testid="shoot-button"' in page.text
            r = kiosk.post("/api/shots", headers=_csrf(kiosk))
            assert r.status_code == 202, r.text
            assert _login(console, p.value("console token")).status_code == 303
            (row,) = console.get("/web/pairing").json()["booths"]
            assert row["how"] == "pairing code" and row["address"] == "127.0.0.10"
            r = console.post(f"/web/pairing/{row['id']}/unpair", headers=_csrf(console))
            assert r.status_code == 200 and r.json() == {"unpaired": row["id"]}
            r = kiosk.post("/api/shots", headers=_csrf(kiosk))  # refused at once, with the JSON error
            assert r.status_code == 401 and "pair this browser" in r.json()["error"]
            assert 'data-testid="not-paired"' in kiosk.get("/booth").text
    finally:
        code_, rest = p.stop()
        assert code_ == 0, rest
