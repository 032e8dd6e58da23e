"""Bounded request input (capture.limits): bodies capped while they are read, chunked included, over the real
API app and over a bare ASGI app; the memory an upload costs; JSON nesting measured without recursion."""

from __future__ import annotations

import asyncio
import json
import tracemalloc
from collections.abc import AsyncIterator
from typing import Any

import httpx
import pytest

from capture.api import create_app
from capture.limits import BodyLimits, BodyTooLarge, JsonTooDeep, json_depth, loads_bounded
from rig.config import ApiConfig
from rig.secrets import hash_secret

BOOTH = "booth-token-" + "1" * 31  # the shape of rig.secrets.new_token
API = ApiConfig(booth_token_hash=hash_secret(BOOTH))
CHUNK = 64 * 1024


class Chunks:
    """A chunked upload of ``total`` bytes in fresh 64 KiB chunks, counting how many the server pulled."""

    def __init__(self, total: int) -> None:
        self.total = total
        self.pulled = 0

    async def __aiter__(self) -> AsyncIterator[bytes]:
        for _ in range(self.total // CHUNK):
            self.pulled += 1
            yield bytes(CHUNK)


def _post(app: Any, url: str, body: Any, headers: dict[str, str] | None = None) -> httpx.Response:
    async def go() -> httpx.Response:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://booth") as client:
            return await client.post(url, content=body, headers=headers)

    return asyncio.run(go())


class Sink:
    """A bare ASGI app that reads the whole body, keeping only its length (and what stopped it)."""

    def __init__(self) -> None:
        self.read = 0
        self.called = False
        self.error: Exception | None = None

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        self.called, self.read = True, 0
        try:
            while True:
                message = await receive()
                self.read += len(message.get("body", b""))
                if not message.get("more_body"):
                    break
        except BodyTooLarge as exc:
            self.error = exc
            await send({"type": "http.response.start", "status": 400, "headers": []})  # dropped by BodyLimits
            await send({"type": "http.response.body", "body": b"swallowed"})
            return
        await send({"type": "http.response.start", "status": 200, "headers": [(b"content-type", b"text/plain")]})
        await send({"type": "http.response.body", "body": str(self.read).encode()})


# ---------------------------------------------------------------------------------------------- the real app
def test_a_chunked_upload_of_many_mb_is_refused_at_the_limit_before_the_handler_sees_it(make_daemon) -> None:
    d, rig = make_daemon(3, api=API)
    app = create_app(d)
    upload = Chunks(300 * 1024 * 1024)
    r = _post(app, "/api/shots", upload, {"Authorization": f"Bearer {BOOTH}", "content-type": "application/json"})
    assert r.status_code == 413 and r.headers["content-type"] == "application/json"
    assert r.json() == {"error": "request body too large: /api/shots accepts at most 64 KiB"}
    assert upload.pulled <= 2  # 64 KiB passes, the next chunk is over: the other 299.9 MB were never read
    assert d.shots(limit=10) == [] and rig.trigger.fired == []  # the handler never got a body to start a shot with


def test_a_declared_content_length_over_the_limit_is_refused_before_reading(make_daemon) -> None:
    d, _rig = make_daemon(3, api=API)
    app = create_app(d, body_limit=1000, body_limits={"/api/abort": 10})
    r = _post(app, "/api/shots", b"{}" + b" " * 1000, {"Authorization": f"Bearer {BOOTH}"})
    assert r.status_code == 413 and r.json()["error"] == "request body too large: /api/shots accepts at most 1000 bytes"
    r = _post(app, "/api/abort", b" " * 11)
    assert r.status_code == 413 and "accepts at most 10 bytes" in r.json()["error"]
    assert _post(app, "/api/shots", b"{}", {"Authorization": f"Bearer {BOOTH}"}).status_code == 202
    assert d.wait(d.shots(limit=1)[0]["id"], 20)


def test_an_unauthenticated_chunked_upload_gets_401_without_being_read(make_daemon) -> None:
    d, _rig = make_daemon(3, api=API)
    upload = Chunks(10 * 1024 * 1024)
    r = _post(create_app(d), "/api/shots", upload)
    assert r.status_code == 401 and "error" in r.json() and upload.pulled == 0


# ---------------------------------------------------------------------------------------------- the middleware
def test_bodies_within_the_limit_pass_whole_and_over_it_stop_with_413() -> None:
    sink = Sink()
    app = BodyLimits(sink, default=CHUNK * 4, routes={"/small": 100})
    r = _post(app, "/any", Chunks(CHUNK * 4))
    assert r.status_code == 200 and r.text == str(CHUNK * 4) and sink.error is None
    r = _post(app, "/any", Chunks(CHUNK * 5))
    assert r.status_code == 413 and r.headers["connection"] == "close"
    assert r.json() == {"error": "request body too large: /any accepts at most 256 KiB"}
    assert isinstance(sink.error, BodyTooLarge) and sink.read == CHUNK * 4  # what the app answered after was dropped
    sink.called = False
    r = _post(app, "/small", b"x" * 101)
    assert r.status_code == 413 and "100 bytes" in r.json()["error"] and not sink.called
    r = _post(app, "/small", b"x" * 100)
    assert r.status_code == 200 and r.text == "100"


def test_a_malformed_content_length_is_400() -> None:
    async def go() -> list[dict[str, Any]]:
        sent: list[dict[str, Any]] = []

        async def receive() -> dict[str, Any]:
            return {"type": "http.request", "body": b"x", "more_body": False}

        async def send(message: dict[str, Any]) -> None:
            sent.append(message)

        sink = Sink()
        await BodyLimits(sink)({"type": "http", "path": "/x", "headers": [(b"content-length", b"12abc")]}, receive, send)
        assert not sink.called
        return sent

    sent = asyncio.run(go())
    assert sent[0]["status"] == 400 and "Content-Length" in json.loads(sent[1]["body"])["error"]


def test_bad_limits_are_refused() -> None:
    with pytest.raises(ValueError, match="whole numbers of bytes"):
        BodyLimits(Sink(), default=-1)
    with pytest.raises(ValueError, match="/login"):
        BodyLimits(Sink(), routes={"/login": 1.5})  # type: ignore[dict-item]


def test_the_middleware_does_not_buffer_the_body() -> None:
    """50 MB through the limit (set above it) in 64 KiB chunks: the traced peak stays far below the body's size."""
    sink = Sink()
    app = BodyLimits(sink, default=100 * 1024 * 1024)
    total = 50 * 1024 * 1024
    tracemalloc.start()
    try:
        r = _post(app, "/upload", Chunks(total))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert r.status_code == 200 and sink.read == total
    assert peak < 16 * 1024 * 1024, f"peak {peak / 2**20:.1f} MB"


def test_a_refused_upload_to_the_real_app_costs_little_memory(make_daemon) -> None:
    d, _rig = make_daemon(3, api=API)
    app = create_app(d)
    tracemalloc.start()
    try:
        r = _post(app, "/api/shots", Chunks(50 * 1024 * 1024), {"Authorization": f"Bearer {BOOTH}"})
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert r.status_code == 413 and peak < 16 * 1024 * 1024, f"peak {peak / 2**20:.1f} MB"


# ---------------------------------------------------------------------------------------------- JSON nesting
def test_json_depth_counts_nesting_and_skips_strings() -> None:
    assert json_depth('{"a": 1}') == 1 and json_depth("3") == 0 and json_depth("[]") == 1
    assert json_depth('{"a": [[1], {"b": [2]}]}') == 4
    assert json_depth('{"a": "[[[[{{{{", "b": "\\"]]]["}') == 1  # brackets inside strings (escaped quotes too)
    assert json_depth("[" * 100_000 + "]" * 100_000) == 100_000  # no recursion
    assert json_depth('["' + "x" * 100_000) == 1  # an unterminated string: still measured


def test_loads_bounded_refuses_deep_text_before_parsing() -> None:
    assert loads_bounded(b'{"kind": "hair"}') == {"kind": "hair"}
    assert loads_bounded('{"a": "\u00e9"}'.encode("utf-16")) == {"a": "\u00e9"}  # decoded as json.loads would
    assert loads_bounded("[" * 5 + "]" * 5, max_depth=5) == [[[[[]]]]]
    with pytest.raises(JsonTooDeep, match="JSON nested deeper than 4"):
        loads_bounded("[" * 5 + "]" * 5, max_depth=4)
    with pytest.raises(JsonTooDeep, match="deeper than 32"):
        loads_bounded(b"[" * 100_000 + b"]" * 100_000)
    with pytest.raises(ValueError):
        loads_bounded(b"{not json")
