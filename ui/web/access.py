"""Who is asking, for the pages: the session cookie and the CSRF check, as the control API's session provider.

``hb_session`` (HttpOnly, SameSite=Strict) carries the session id; ``hb_csrf`` (readable by the page's
script, SameSite=Strict) carries the session's CSRF token, which every POST must echo in the
``X-CSRF-Token`` header (or a form's ``csrf`` field). A POST whose ``Origin`` names another site is refused
as well (defence in depth: SameSite already keeps the cookie off cross-site requests). Cookies get the
``Secure`` flag when the request came over HTTPS.

A booth session exists only for a paired booth (:mod:`ui.web.pairing`): ``hb_booth`` (HttpOnly,
SameSite=Strict, ``Max-Age`` as long as the pairing, so the kiosk's browser keeps it across its own restarts)
carries the pairing's secret, checked against the pairings on every request, so an unpaired (revoked) or
expired booth is refused at once, and a paired one is recognised again after a daemon restart. It is a cookie
of its own so that no other page ever overwrites it: a page that hands out a ``guest`` session (the login,
the "not paired" page, even when reached by a cross-site link, which carries no cookies) replaces
``hb_session`` and ``hb_csrf`` only; the booth page sets the booth's CSRF token again when it is next loaded.

:class:`Access` is the session :class:`~capture.api.AuthProvider` of the control API: a request with a
booth or console session becomes a principal of that role (:data:`capture.api.ROLES`: the booth page may
start shots, keep/retake and see the results of the shots it started; the console may do everything).
"""

from __future__ import annotations

from urllib.parse import urlsplit

from fastapi import Request, Response

from capture.api import Principal
from ui.web.errors import CsrfRejected
from ui.web.pairing import Pairings, csrf_of
from ui.web.sessions import RememberedShots, Session, SessionStore

__all__ = ["BOOTH_COOKIE", "COOKIE", "CSRF_COOKIE", "CSRF_FIELD", "CSRF_HEADER", "Access"]

COOKIE = "hb_session"
BOOTH_COOKIE = "hb_booth"
CSRF_COOKIE = "hb_csrf"
CSRF_HEADER = "X-CSRF-Token"
CSRF_FIELD = "csrf"
_SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


class Access:
    """Session lookup, cookies and the CSRF check over one :class:`SessionStore`; the sessions' auth provider."""

    how = "pair this browser on the booth page (the booth token or a pairing code from the console), or log in to the console"
    challenge: str | None = None

    def __init__(self, store: SessionStore, pairings: Pairings | None = None) -> None:
        self.store = store
        self.pairings = pairings

    def session(self, request: Request) -> Session | None:
        """The request's live session: a console session, else a paired booth's (only while its pairing holds;
        restored after a restart), else a guest session or None."""
        s = self.store.get(request.cookies.get(COOKIE))
        if s is not None and s.role == "console":
            return s
        secret = request.cookies.get(BOOTH_COOKIE)
        if self.pairings is None or not secret:
            return s if s is None or s.role == "guest" else None
        booth = self.pairings.lookup(secret)
        if booth is None:  # unpaired from the console, or its pairing expired
            self.store.remove(secret)
            return s if s is None or s.role == "guest" else None
        return self.restore_booth(secret)

    def restore_booth(self, secret: str) -> Session:
        """The session of the paired booth with this secret (made again after a restart, with its shots)."""
        assert self.pairings is not None
        pairings = self.pairings

        def shots() -> RememberedShots:
            booth = pairings.lookup(secret)
            return RememberedShots(booth.shots if booth else (), lambda ids: pairings.remember(secret, ids))

        return self.store.restore(secret, "booth", csrf_of(secret), shots=shots)

    def max_age_s(self, session: Session) -> int | None:
        """How long the cookies of ``session`` should last in the browser (s): a paired booth's, until its pairing
        ends; None (until the browser closes) for the others."""
        if session.role != "booth" or self.pairings is None:
            return None
        booth = self.pairings.lookup(session.id)
        return None if booth is None else max(0, int(booth.expires_at - self.pairings.now()))

    def set_cookies(self, response: Response, request: Request, session: Session) -> None:
        """The session's cookies: ``hb_booth`` for a paired booth (``hb_session`` for any other), and ``hb_csrf``."""
        secure = request.url.scheme == "https"
        age = self.max_age_s(session)
        name = BOOTH_COOKIE if session.role == "booth" else COOKIE
        response.set_cookie(name, session.id, max_age=age, httponly=True, samesite="strict", secure=secure, path="/")
        response.set_cookie(CSRF_COOKIE, session.csrf, max_age=age, httponly=False, samesite="strict", secure=secure,
                            path="/")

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
