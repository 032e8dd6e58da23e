"""``hairbooth shoot [--url URL --token T] [--calibration]``: the button — start a shot on a running daemon and
follow it.

POSTs ``/api/shots`` with the (booth or console) token, then follows ``/api/events`` from the event before
the shot (reconnecting with ``Last-Event-ID`` if the stream drops), printing frames as they arrive on
stderr, and prints the stored shoot folder as its last line. A shot that stores nothing is an error
naming why. ``--calibration`` (console token) shoots the calibration target instead: the shoot is stored
and never reconstructed; ``hairbooth calibrate`` recovers the cameras from it. Only the standard library
is used (urllib), so the button works on any machine with Python.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from typing import Any

from capture.errors import CaptureError


class ShootFailed(CaptureError):
    """The daemon refused the shot, or the shot stored nothing."""


class BadDaemonUrl(CaptureError, ValueError):
    """``--url`` (or ``$HAIRBOOTH_URL``) is not an http(s) URL with a host."""


def daemon_base_url(url: str) -> str:
    """``url`` without a trailing ``/`` once it is an ``http``/``https`` URL with a host (and a valid port, if
    any); :class:`BadDaemonUrl` naming it otherwise — urllib would fail later with a bare ValueError."""
    example = "e.g. http://127.0.0.1:8080"
    try:
        parts = urllib.parse.urlsplit(url)
        parts.port  # noqa: B018 -- parsing the port is the check (ValueError when out of range or not a number)
    except ValueError as exc:
        raise BadDaemonUrl(f"--url {url!r}: not a daemon URL ({exc}; {example})") from None
    if parts.scheme not in ("http", "https"):
        raise BadDaemonUrl(f"--url {url!r}: not a daemon URL (must start with http:// or https://, {example})")
    if not parts.hostname:
        raise BadDaemonUrl(f"--url {url!r}: not a daemon URL (no host, {example})")
    return url.rstrip("/")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("shoot", help="start a shot on a running daemon and print the stored shoot folder",
                       description=__doc__)
    p.add_argument("--url", default=os.environ.get("HAIRBOOTH_URL", "http://127.0.0.1:8080"),
                   help="daemon base URL (default $HAIRBOOTH_URL or http://127.0.0.1:8080)")
    p.add_argument("--token", default=os.environ.get("HAIRBOOTH_TOKEN"),
                   help="booth or console token (default $HAIRBOOTH_TOKEN)")
    p.add_argument("--timeout", type=float, default=300.0, help="give up after this many seconds (default 300)")
    p.add_argument("--quiet", action="store_true", help="print only the shoot folder")
    p.add_argument("--calibration", action="store_true",
                   help="shoot the calibration target (console token): stored, never reconstructed")
    p.set_defaults(func=run)


def _error_text(exc: urllib.error.HTTPError) -> str:
    try:
        return str(json.loads(exc.read().decode("utf-8", "replace"))["error"])
    except (ValueError, KeyError, TypeError):
        return f"HTTP {exc.code} {exc.reason}"


def _post(url: str, token: str | None, timeout: float, body: dict[str, Any]) -> dict[str, Any]:
    req = urllib.request.Request(url, data=json.dumps(body).encode("utf-8"), method="POST",
                                 headers={"Accept": "application/json", "Content-Type": "application/json"})
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            return json.loads(resp.read().decode("utf-8"))
    except urllib.error.HTTPError as exc:
        raise ShootFailed(f"{url}: {_error_text(exc)}") from None
    except urllib.error.URLError as exc:
        raise ShootFailed(f"{url}: cannot reach the daemon ({exc.reason})") from None


def _events(base: str, last_id: int, timeout: float) -> Any:
    """Yield ``(id, kind, data)`` from the event stream, reconnecting after drops."""
    deadline = time.monotonic() + timeout
    failures = 0
    while time.monotonic() < deadline:
        req = urllib.request.Request(f"{base}/api/events", headers={"Accept": "text/event-stream",
                                                                  "Last-Event-ID": str(last_id)})
        try:
            with urllib.request.urlopen(req, timeout=min(30.0, max(1.0, deadline - time.monotonic()))) as resp:
                failures = 0
                cur: dict[str, str] = {}
                for raw in resp:
                    line = raw.decode("utf-8", "replace").rstrip("\r\n")
                    if line == "":
                        if "event" in cur:
                            eid = int(cur.get("id", last_id))
                            last_id = max(last_id, eid)
                            yield eid, cur["event"], json.loads(cur.get("data", "{}"))
                        cur = {}
                    elif not line.startswith(":"):
                        k, _, v = line.partition(":")
                        cur[k] = v[1:] if v.startswith(" ") else v
                    if time.monotonic() > deadline:
                        return
        except (urllib.error.URLError, TimeoutError, ConnectionError) as exc:
            failures += 1
            if failures > 5:
                raise ShootFailed(f"{base}/api/events: lost the daemon ({exc})") from None
            time.sleep(0.5 * failures)


def run(args: argparse.Namespace) -> int:
    base = daemon_base_url(args.url)
    shot_kind = "calibration" if args.calibration else "hair"
    started = _post(f"{base}/api/shots", args.token, 30.0, {"kind": shot_kind})
    sid = started["id"]
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr, flush=True))
    say(f"{shot_kind} shot {sid} started")
    for _, kind, data in _events(base, int(started.get("event_id", 0)), args.timeout):
        if data.get("shot") != sid:
            continue
        if kind == "state":
            say(f"  {data['state']}" + (f": {data['note']}" if data.get("note") else ""))
        elif kind == "frame":
            say(f"  frame {data['received']}/{data['expected']} ({data['serial']})")
        elif kind == "camera":
            say(f"  camera {data['position']} ({data['serial']}): {data['error']}")
        elif kind == "stored":
            if data.get("stored"):
                if data.get("missing"):
                    say(f"  incomplete: {len(data['missing'])} camera(s) missing")
                print(data["dir"], flush=True)
                return 0
            raise ShootFailed(f"shot {sid} {data.get('state', 'failed')}: {data.get('note') or 'nothing stored'} "
                              f"(kept in {data.get('dir')})")
    raise ShootFailed(f"shot {sid}: no result within {args.timeout:g} s")
