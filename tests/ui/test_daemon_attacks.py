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
