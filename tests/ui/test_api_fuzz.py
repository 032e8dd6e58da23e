"""Property-based fuzzing of the real ``hairbooth daemon --mock`` from its own OpenAPI schema (schemathesis):
whatever a request holds within the schema, no route answers a 500, and every error under ``/api`` is the
documented JSON ``{"error": ...}``.

The daemon runs capture only (``--no-pipeline``) so fuzzed shots are stored and queued without each
starting a reconstruction; ``/api/events`` is a never-ending event stream and is left out. Each operation
gets its own Hypothesis run (schemathesis' strategies, driven by ``hypothesis.given``: its pytest plugin
does not load under this pytest).
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest
import requests
import schemathesis
from hypothesis import HealthCheck, given, settings

from tests.capture.fakes import write_recorded_shoot
from tests.ui.processes import Process, base_url, start_mock_daemon

pytestmark = [pytest.mark.slow, pytest.mark.hwsim]

EXAMPLES = 15


@pytest.fixture(scope="module")
def fuzzed_daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Process]:
    tmp: Path = tmp_path_factory.mktemp("fuzz")
    p = start_mock_daemon(write_recorded_shoot(tmp / "recorded", 3), tmp / "store", "--no-pipeline")
    try:
        yield p
    finally:
        code, rest = p.stop()
        assert code == 0, rest


def _console_session(base: str, token: str) -> requests.Session:
    """A technician's logged-in console session (the page routes' auth): its cookies, and the CSRF header."""
    session = requests.Session()
    page = session.get(f"{base}/console", timeout=30)
    csrf = re.search(r'name="csrf" value="([^"]+)"', page.text).group(1)
    r = session.post(f"{base}/console/login", data={"password": token, "csrf": csrf}, allow_redirects=False, timeout=30)
    assert r.status_code == 303, r.text
    session.headers["X-CSRF-Token"] = session.cookies["hb_csrf"]
    session.headers["Origin"] = base
    return session


def test_no_request_gets_a_500(fuzzed_daemon: Process) -> None:
    base = base_url(fuzzed_daemon)
    token = fuzzed_daemon.value("console token")
    session = _console_session(base, token)
    schema = schemathesis.openapi.from_url(f"{base}/api/openapi.json").exclude(path="/api/events")
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 20  # the schema lists the control API and the pages, not a stub
    seen: list[str] = []

    for op in operations:

        @given(case=op.as_strategy())
        @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def check(case) -> None:
            # the console's session for the pages, its bearer token for the control API
            response = case.call(base_url=base, cookies=session.cookies.get_dict(), timeout=30,
                                 headers={**session.headers, "Authorization": f"Bearer {token}"})
            where = f"{case.method} {case.formatted_path}"
            assert response.status_code < 500, (where, response.status_code, response.text[:300])
            if response.status_code >= 400 and case.formatted_path.startswith("/api/"):
                body = response.json()
                assert isinstance(body, dict) and isinstance(body.get("error"), str), (where, response.text[:300])
            seen.append(f"{where} {response.status_code}")

        check()
    assert len(seen) >= len(operations)  # every operation was called at least once
    # the control API's calls get past the auth, so the fuzzing reaches its handlers (the pages' session
    # cookie is itself a schema parameter, fuzzed like the rest: those mostly get a clean 401)
    api = [s for s in seen if s.split()[1].startswith("/api/")]
    refused = Counter(" ".join(s.split()[:2])[:40] for s in api if s.endswith(" 401"))
    assert len(api) >= 40 and sum(refused.values()) < 0.1 * len(api), refused
