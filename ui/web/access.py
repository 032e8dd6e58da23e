"""Who may do what: the session cookie, the CSRF check and the roles, as FastAPI dependencies.

``hb_session`` (HttpOnly, SameSite=Strict) carries the session id; ``hb_csrf`` (readable by the page's
script, SameSite=Strict) carries the session's CSRF token, which every POST must echo in the
``X-CSRF-Token`` header (or a form's ``csrf`` field). A POST whose ``Origin`` names another site is refused
as well (defence in depth: SameSite already keeps the cookie off cross-site requests). Cookies get the
``Secure`` flag when the request came over HTTPS.

The booth role may only start shots, keep/retake and see results (:data:`BOOTH_ACTIONS`); the console
role may do everything.
"""

from __future__ import annotations

from collections.abc import Callable
from urllib.parse import urlsplit

from fastapi import Request, Response

from ui.web.errors import CsrfRejected, Forbidden, NotLoggedIn
from ui.web.sessions import Session, SessionStore

__all__ = ["BOOTH_ACTIONS", "COOKIE", "CSRF_COOKIE", "CSRF_FIELD", "CSRF_HEADER", "Access"]

COOKIE = "hb_session"
CSRF_COOKIE = "hb_csrf"
CSRF_HEADER = "X-CSRF-Token"
CSRF_FIELD = "csrf"
#: what a booth session may do (the tablet stands in a public room)
BOOTH_ACTIONS = frozenset({"shoot", "result", "decide"})
_SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


class Access:
    """Session lookup, cookies and per-action checks over one :class:`SessionStore`."""

    def __init__(self, store: SessionStore) -> None:
        self.store = store

    def session(self, request: Request) -> Session | None:
        return self.store.get(request.cookies.get(COOKIE))

    @staticmethod
    def set_cookies(response: Response, request: Request, session: Session) -> None:
        secure = request.url.scheme == "https"
        response.set_cookie(COOKIE, session.id, httponly=True, samesite="strict", secure=secure, path="/")
        response.set_cookie(CSRF_COOKIE, session.csrf, httponly=False, samesite="strict", secure=secure, path="/")

    @staticmethod
    def clear_cookies(response: Response) -> None:
        for name in (COOKIE, CSRF_COOKIE):
            response.delete_cookie(name, path="/", samesite="strict")

    @staticmethod
    def check_origin(request: Request) -> None:
        """Refuse a state-changing request whose ``Origin`` (or, lacking it, ``Referer``) is another host."""
        origin = request.headers.get("origin") or request.headers.get("referer")
        if not origin or origin == "null":
            return
        if urlsplit(origin).netloc.lower() != request.headers.get("host", "").lower():
            raise CsrfRejected(f"request from another origin ({urlsplit(origin).netloc or origin}) refused")

    def check_csrf(self, request: Request, session: Session, submitted: str | None) -> None:
        """The submitted token must be the session's, and so must the ``hb_csrf`` cookie (double submit)."""
        self.check_origin(request)
        if not session.csrf_ok(submitted) or not session.csrf_ok(request.cookies.get(CSRF_COOKIE)):
            raise CsrfRejected(f"missing or wrong CSRF token: send the {CSRF_COOKIE} cookie's value as {CSRF_HEADER} "
                               "(reload the page)")

    def require(self, action: str) -> Callable[[Request], Session]:
        """A dependency: the request's session, which must exist, pass the CSRF check (POST) and may ``action``."""

        def check(request: Request) -> Session:
            s = self.session(request)
            if s is None or s.role == "guest":
                raise NotLoggedIn("no session: open the booth page, or log in to the console")
            if request.method not in _SAFE_METHODS:
                self.check_csrf(request, s, request.headers.get(CSRF_HEADER))
            if s.role == "console" or (s.role == "booth" and action in BOOTH_ACTIONS):
                return s
            raise Forbidden(f"the booth page may not {action}: log in to the console")

        return check

    @staticmethod
    def owns(session: Session, shot_id: str) -> None:
        """A booth session sees only the shots it started; a console session sees all."""
        if session.role != "console" and not session.started(shot_id):
            raise Forbidden(f"shot {shot_id} was not taken from this booth page")
