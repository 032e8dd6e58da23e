"""Errors of the booth page and console server: each carries the HTTP status it is answered with.

They are :class:`capture.api.ApiError` s, so the app's one error handler answers them like the control API's
own errors, ``{"error": "<one line>"}`` with that status, and the pages show one plain message whatever
went wrong.
"""

from __future__ import annotations

from capture.api import ApiError

__all__ = ["BadRequest", "Busy", "CsrfRejected", "NotReady", "WebError"]


class WebError(ApiError):
    """Base of the web server's errors; ``status`` is the HTTP status, ``headers`` extra response headers."""

    status = 400

    def __init__(self, message: str, *, headers: dict[str, str] | None = None) -> None:
        super().__init__(message, headers=headers)


class CsrfRejected(WebError, PermissionError):
    """A state-changing request without the session's CSRF token (or from another origin)."""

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
