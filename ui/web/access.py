"""Who is asking, for the pages: the session cookie and the CSRF check, as the control API's session provider.

``hb_session`` (HttpOnly, SameSite=Strict) carries the session id; ``hb_csrf`` (readable by the page's
script, SameSite=Strict) carries the session's CSRF token, which every POST must echo in the
``X-CSRF-Token`` header (or a form's ``csrf`` field). A POST whose ``Origin`` names another site is refused
as well (defence in depth: SameSite already keeps the cookie off cross-site requests). Cookies get the
``Secure`` flag when the request came over HTTPS.

:class:`Access` is the session :class:`~capture.api.AuthProvider` of the control API: a request with a
booth or console session becomes a principal of that role (:data:`capture.api.ROLES`: the booth page may
start shots, keep/retake and see the results of the shots it started; the console may do everything).
"""

from __future__ import annotations

from urllib.parse import urlsplit

from fastapi import Request, Response

from capture.api import Principal
from ui.web.errors import CsrfRejected
from ui.web.sessions import Session, SessionStore

__all__ = ["COOKIE", "CSRF_COOKIE", "CSRF_FIELD", "CSRF_HEADER", "Access"]

COOKIE = "hb_session"
CSRF_COOKIE = "hb_csrf"
CSRF_HEADER = "X-CSRF-Token"
CSRF_FIELD = "csrf"
_SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


class Access:
    """Session lookup, cookies and the CSRF check over one :class:`SessionStore`; the sessions' auth provider."""

    how = "open the booth page, or log in to the console"
    challenge: str | None = None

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

    def principal(self, request: Request) -> Principal | None:
        """The request's session as a :class:`~capture.api.Principal` (an :class:`~capture.api.AuthProvider`):
        None without a booth or console session; :class:`CsrfRejected` for an unsafe method without the
        session's CSRF token."""
        s = self.session(request)
        if s is None or s.role == "guest":
            return None
        if request.method not in _SAFE_METHODS:
            self.check_csrf(request, s, request.headers.get(CSRF_HEADER))
        if s.role == "console":
            return Principal("console", "console", "from the console", shots=s.shots)
        return Principal(s.role, f"{s.role} page", f"from the {s.role} page", ": log in to the console", shots=s.shots)
