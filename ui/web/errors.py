"""Errors of the booth page and console server: each carries the HTTP status it is answered with.

The server turns every :class:`WebError` into ``{"error": "<one line>"}`` with that status (the daemon
API's convention), so the pages show one plain message whatever went wrong.
"""

from __future__ import annotations

__all__ = ["BadRequest", "Busy", "CsrfRejected", "Forbidden", "NotLoggedIn", "NotReady", "TooManyAttempts", "Unavailable",
           "WebError"]


class WebError(Exception):
    """Base of the web server's errors; ``status`` is the HTTP status, ``headers`` extra response headers."""

    status = 400

    def __init__(self, message: str, *, headers: dict[str, str] | None = None) -> None:
        super().__init__(" ".join(message.split()))
        self.headers = headers or {}


class NotLoggedIn(WebError, PermissionError):
    """No (valid) session cookie: open the booth page or log in to the console first."""

    status = 401


class CsrfRejected(WebError, PermissionError):
    """A state-changing request without the session's CSRF token (or from another origin)."""

    status = 403


class Forbidden(WebError, PermissionError):
    """The session's role may not do this (the booth page may only shoot, decide and see its results)."""

    status = 403


class NotReady(WebError, LookupError):
    """What was asked for does not exist (yet): a result before the pipeline wrote it, an unknown file."""

    status = 404


class Busy(WebError, RuntimeError):
    """Something of the same kind is already running (a calibration), or the shot is still in progress."""

    status = 409


class BadRequest(WebError, ValueError):
    """The request body or a parameter is malformed."""

    status = 422


class TooManyAttempts(WebError, PermissionError):
    """Login failures from this client (or overall) exceeded the limit; ``Retry-After`` says how long to wait."""

    status = 429


class Unavailable(WebError, RuntimeError):
    """A part this build lacks (e.g. ``recon.calibrate``) or the rig cannot provide right now."""

    status = 503
