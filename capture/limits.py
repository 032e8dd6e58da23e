"""Bounded request input for the daemon's HTTP app: bodies capped while they are read, JSON parsed with a
nesting limit.

:class:`BodyLimits` is pure ASGI middleware: it counts the bytes of each ``http.request`` message as the
application pulls it, so a chunked body (no ``Content-Length``) is stopped at its limit instead of being
gathered whole by ``request.body()``; a declared ``Content-Length`` over the limit is refused before anything
is read. The refusal is ``413 {"error": "..."}`` with ``Connection: close`` (the server then drops the rest of
the upload rather than reading it). Nothing is buffered here: each message is passed on as it comes.

:func:`loads_bounded` parses JSON after a non-recursive scan of its brackets, so a body nested 100,000 deep
is a clear :class:`JsonTooDeep` (a ``ValueError``) instead of a ``RecursionError`` deep in the parser.
"""

from __future__ import annotations

import itertools
import json
import re
from collections.abc import Mapping
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

__all__ = ["DEFAULT_BODY_LIMIT", "MAX_JSON_DEPTH", "BodyLimits", "BodyTooLarge", "JsonTooDeep", "json_depth",
           "loads_bounded"]

#: bytes of request body a route accepts unless configured otherwise (every JSON body of the API is tiny)
DEFAULT_BODY_LIMIT = 64 * 1024
#: deepest nesting of arrays and objects a JSON request body may have (the API's bodies are flat objects)
MAX_JSON_DEPTH = 32

# a JSON string (unrolled-loop form: linear time even on an unterminated string)
_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"', re.S)
_BRACKETS = re.compile(r"[\[\]{}]")


def _size(n: int) -> str:
    return f"{n // 1024} KiB" if n >= 1024 and n % 1024 == 0 else f"{n} bytes"


class BodyTooLarge(Exception):
    """Raised to the application by the body's ``receive`` once its route's limit is passed (the 413 has already
    been answered by :class:`BodyLimits`; whatever the application answers after that is dropped)."""


class BodyLimits:
    """ASGI middleware capping request bodies per route while they are read (module docstring).

    ``default``: the limit in bytes of every route not in ``routes``; ``routes``: exact request path -> limit
    (``{"/console/login": 8192}``).
    """

    def __init__(self, app: ASGIApp, *, default: int = DEFAULT_BODY_LIMIT, routes: Mapping[str, int] | None = None) -> None:
        limits = {"default": default, **(routes or {})}
        bad = {k: v for k, v in limits.items() if isinstance(v, bool) or not isinstance(v, int) or v < 0}
        if bad:
            raise ValueError(f"body limits must be whole numbers of bytes >= 0, got {bad}")
        self.app = app
        self.default = default
        self.routes = dict(routes or {})

    def limit_for(self, path: str) -> int:
        """The body limit of a request to ``path`` in bytes."""
        return self.routes.get(path, self.default)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = str(scope.get("path", ""))
        limit = self.limit_for(path)
        too_large = f"request body too large: {path} accepts at most {_size(limit)}"
        declared = _content_length(scope)
        if declared == -1:
            await _answer(send, 400, "malformed Content-Length header: expected a number of bytes")
            return
        if declared is not None and declared > limit:
            await _answer(send, 413, too_large)
            return

        received = 0
        started = False
        rejected = False

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if rejected:
                return  # the 413 went out already
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        async def counted_receive() -> Message:
            nonlocal received, rejected
            if rejected:
                raise BodyTooLarge(too_large)
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    rejected = True
                    if not started:
                        await _answer(send, 413, too_large)
                    raise BodyTooLarge(too_large)
            return message

        try:
            await self.app(scope, counted_receive, guarded_send)
        except Exception:
            if not rejected:
                raise
            # the application's reaction to BodyTooLarge (re-raised, or turned into another error): answered already


def _content_length(scope: Scope) -> int | None:
    """The declared Content-Length (None: not declared; -1: not a number)."""
    for name, value in scope.get("headers", ()):
        if name.lower() == b"content-length":
            text = value.decode("latin-1").strip()
            return int(text) if text.isdigit() else -1
    return None


async def _answer(send: Send, status: int, error: str) -> None:
    body = json.dumps({"error": error}).encode("utf-8")
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})


class JsonTooDeep(ValueError):
    """A JSON text nests arrays and objects deeper than allowed."""


def json_depth(text: str) -> int:
    """How deep ``text`` nests JSON arrays and objects (0 for a scalar), without recursing: strings are skipped,
    then the brackets are counted. A text that is not JSON gets some number; :func:`json.loads` refuses it after."""
    outside = _STRING.sub("", text)
    steps = (1 if b in "[{" else -1 for b in _BRACKETS.findall(outside))
    return max(itertools.accumulate(steps), default=0)


def loads_bounded(raw: bytes | str, *, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """``json.loads(raw)``, refusing text nested deeper than ``max_depth`` (:class:`JsonTooDeep`) before parsing.
    Bytes are decoded as :func:`json.loads` decodes them (UTF-8, -16 or -32); errors are ``ValueError`` s."""
    text = raw.decode(json.detect_encoding(raw), "surrogatepass") if isinstance(raw, bytes) else raw
    if json_depth(text) > max_depth:
        raise JsonTooDeep(f"JSON nested deeper than {max_depth}")
    return json.loads(text)
