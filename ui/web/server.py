"""The web server of the booth: the daemon's JSON API plus the booth page, the technician console and its login.

:func:`create_web_app` returns the FastAPI app of :func:`capture.api.create_app` — the one control API, which
accepts the pages' sessions (cookie, plus the CSRF token on unsafe methods) as well as the bearer tokens —
with these page routes added:

=========================================  ======================================================================
``GET  /`` (also ``/booth``)               the booth page for a paired booth (or a console session); any
                                           other browser gets the "not paired" page, which takes a pairing
                                           code or the booth token (:mod:`ui.web.pairing`)
``POST /booth/pair``                       form ``code`` (a pairing code from the console, or the booth
                                           token) + ``csrf`` -> 303 to ``/booth`` with the booth's long-lived
                                           session; wrong codes are limited per client address like the
                                           login (429); 409 when ``api.max_paired_booths`` are paired
``GET  /console``                          the console, or its login page without a console session
``POST /console/login``                    form ``password`` (console password or console token) + ``csrf``;
                                           failures are limited per client address, together with wrong
                                           bearer tokens (429, :mod:`capture.clients`); a form over 8 KiB is
                                           refused while it is read (413)
``POST /console/logout``                   ends the session (CSRF header or form field)
``GET  /static/{path}``                    the pages' CSS and bundled JavaScript (every asset is served
                                           from here: the booth has no internet); any other name is 404
``/web/*``                                 the pages' own views (:mod:`ui.web.control`)
=========================================  ======================================================================

Console only (pairing):

=========================================  ======================================================================
``POST /web/pairing/code``                 a new one-time pairing code -> 201 ``{"code": "ABCD-EFGH",
                                           "expires_in_s", "expires_at"}`` (valid ``api.pairing_code_s``)
``GET  /web/pairing``                      the paired booths ``{"booths": [{"id", "paired_at", "how",
                                           "address", "last_seen", "expires_at"}], "max_paired_booths"}``
``POST /web/pairing/{id}/unpair``          unpair that booth: its session is refused from its next request
                                           -> ``{"unpaired": id}``; 404 for an unknown id
=========================================  ======================================================================

Sessions and CSRF: :mod:`ui.web.sessions` and :mod:`ui.web.access`. The password and token are checked
with :func:`rig.secrets.verify_secret` against ``config.api.console_password_hash`` and
``console_token_hash`` (the config holds only scrypt hashes). HTML pages carry a strict
Content-Security-Policy (scripts only from this origin, no framing); every response has ``nosniff``.

The JavaScript is bundled by ``make .make/web`` (esbuild) into ``static/dist/``; a page whose bundle is
missing says so instead of showing a dead button.
"""

from __future__ import annotations

import asyncio
import errno
import html
import logging
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse, Response
from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from capture.api import Auth, BearerTokens, create_app
from capture.clients import FailureLimiter, client_address
from capture.limits import DEFAULT_BODY_LIMIT
from rig.secrets import looks_like_token, verify_secret
from ui.web.access import COOKIE, CSRF_FIELD, CSRF_HEADER, Access
from ui.web.calibration import CalibrationRunner
from ui.web.control import ShootResults, install_page_routes, pipeline_stage_names
from ui.web.errors import CsrfRejected, NotReady
from ui.web.pairing import Pairings
from ui.web.rigmap import install_rigmap_routes
from ui.web.sessions import SessionStore
from ui.web.sketch import SketchJobs, install_sketch_routes

__all__ = ["LOGIN_BODY_LIMIT", "STATIC_DIR", "create_web_app"]

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().with_name("static")
#: what /static serves (the HTML pages are served only through their routes, with their session logic)
_STATIC_TYPES = {".css": "text/css; charset=utf-8", ".js": "text/javascript; charset=utf-8", ".map": "application/json",
                 ".png": "image/png", ".svg": "image/svg+xml", ".ico": "image/x-icon", ".woff2": "font/woff2"}
_CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
        "connect-src 'self'; font-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'; form-action 'self'")
#: body limit of the login, logout and pairing forms (every other route has the API's,
#: :data:`capture.limits.DEFAULT_BODY_LIMIT`)
LOGIN_BODY_LIMIT = 8192


class _SecurityHeaders:
    """ASGI middleware adding ``nosniff`` / ``no-referrer`` to every response and the CSP to HTML pages.

    Pure ASGI (not ``BaseHTTPMiddleware``) so the event stream passes through unbuffered.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                headers.setdefault("X-Content-Type-Options", "nosniff")
                headers.setdefault("Referrer-Policy", "no-referrer")
                if headers.get("content-type", "").startswith("text/html"):
                    headers.setdefault("Content-Security-Policy", _CSP)
                    headers.setdefault("X-Frame-Options", "DENY")
                    headers.setdefault("Cache-Control", "no-store")
            await send(message)

        await self.app(scope, receive, send_with_headers)


def _page(static_dir: Path, name: str) -> str:
    """An HTML page of ``static_dir``; one whose script bundle is missing gets a visible notice instead of dead buttons."""
    text = (static_dir / name).read_text(encoding="utf-8")
    bundle = {"booth.html": "booth.js", "console.html": "console.js"}.get(name)
    if bundle and not (static_dir / "dist" / bundle).is_file():
        log.error("%s is missing: run `make .make/web` to bundle the page scripts", static_dir / "dist" / bundle)
        notice = (f'<p class="error" data-testid="bundle-missing">This page\'s script (static/dist/{bundle}) is not built: '
                  "run <code>make .make/web</code> on the booth computer.</p>")
        text = text.replace("<body", "<body data-bundle=\"missing\"", 1).replace("</main>", notice + "</main>", 1)
        if notice not in text:
            text = text.replace("</body>", notice + "</body>", 1)
    return text


def create_web_app(
    daemon: Any,
    config: Any,
    *,
    sessions: SessionStore | None = None,
    pairings: Pairings | None = None,
    limiter: FailureLimiter | None = None,
    keepalive_s: float = 15.0,
    calibrate: Callable[..., Any] | None = None,
    static_dir: str | Path | None = None,
    body_limit: int = DEFAULT_BODY_LIMIT,
    login_body_limit: int = LOGIN_BODY_LIMIT,
) -> FastAPI:
    """The daemon's control API (tokens and sessions) plus the booth page, the console and the ``/web`` views
    (module docstring).

    ``config`` is the rig configuration (:class:`rig.config.RigConfig`; its ``api`` section holds the
    console and token hashes, the trusted proxies and the pairing limits, ``store_dir`` receives
    ``calibrations/``). ``sessions`` replaces the default session store, ``pairings`` the store's booth
    pairings (:meth:`Pairings.of_store`), ``limiter`` the count of wrong credentials per address (the
    console login's, the pairing form's and the bearer tokens'); ``calibrate`` replaces
    ``recon.calibrate.calibrate``; ``static_dir`` the pages' folder (default ``ui/web/static``).
    ``body_limit`` caps every request body (bytes, while it is read), ``login_body_limit`` the login, logout
    and pairing forms.
    """
    api = config.api
    if pairings is None:
        pairings = Pairings.of_store(config.store_dir, api, privacy=daemon.store.privacy)
    access = Access(sessions or SessionStore(), pairings)
    results = ShootResults(daemon)
    stages = pipeline_stage_names()  # looked up now, not during the first button press
    tokens = BearerTokens(api, limiter=limiter)
    limit = tokens.limiter  # one count of wrong guesses per address, at the login form and for tokens
    app = create_app(daemon, auth=Auth(tokens, access), stages=stages, result_files=results.result_files,
                     keepalive_s=keepalive_s, body_limit=body_limit,
                     body_limits={"/console/login": login_body_limit, "/console/logout": login_body_limit,
                                  "/booth/pair": login_body_limit})
    app.add_middleware(_SecurityHeaders)
    static = Path(static_dir).resolve() if static_dir is not None else STATIC_DIR
    login_hashes = [h for h in (getattr(api, "console_password_hash", None), getattr(api, "console_token_hash", None)) if h]
    booth_html = _page(static, "booth.html")
    console_html = _page(static, "console.html")
    login_template = (static / "login.html").read_text(encoding="utf-8")
    pair_template = (static / "pair.html").read_text(encoding="utf-8")
    booth_hash = getattr(api, "booth_token_hash", None)
    runner = CalibrationRunner(daemon, config, out_root=Path(config.store_dir) / "calibrations", calibrate=calibrate)

    def login_page(request: Request, *, error: str = "", status: int = 200,
                   headers: dict[str, str] | None = None) -> HTMLResponse:
        """The login form, its CSRF token bound to the visitor's session (a new ``guest`` session if none)."""
        s = access.session(request) or access.store.create("guest")
        body = login_template.replace("{{csrf}}", html.escape(s.csrf, quote=True)).replace("{{error}}", html.escape(error))
        resp = HTMLResponse(body, status_code=status, headers=headers)
        access.set_cookies(resp, request, s)
        return resp

    def not_paired_page(request: Request, *, error: str = "", status: int = 200,
                        headers: dict[str, str] | None = None) -> HTMLResponse:
        """The booth's "not paired" page and its form, bound like the login's to a ``guest`` session."""
        s = access.session(request)
        if s is None or s.role != "guest":
            s = access.store.create("guest")
        body = pair_template.replace("{{csrf}}", html.escape(s.csrf, quote=True)).replace("{{error}}", html.escape(error))
        resp = HTMLResponse(body, status_code=status, headers=headers)
        access.set_cookies(resp, request, s)
        return resp

    async def read_form(request: Request) -> dict[str, list[str]] | None:
        """The request's urlencoded form (at most ``login_body_limit`` bytes: the app's body limits), None if malformed."""
        raw = await request.body()
        try:
            return parse_qs(raw.decode("utf-8", "replace"), keep_blank_values=True, max_num_fields=20)
        except ValueError:
            return None

    def limited(client: str, what: str, *, counted: str | None = None) -> int:
        """Seconds ``client`` must wait before its next guess is checked (0: now), logged when it must; ``counted``:
        what its guesses are counted under, when not the address itself."""
        wait = limit.wait_s(counted or client)
        if wait > 0:
            log.warning("%s from %s refused: rate limited for %d s", what, client, math.ceil(wait))
        return math.ceil(wait) if wait > 0 else 0

    # ------------------------------------------------------------------ pages
    @app.get("/", response_class=HTMLResponse)
    @app.get("/booth", response_class=HTMLResponse)
    def booth_page(request: Request) -> HTMLResponse:
        s = access.session(request)
        if s is None or s.role not in ("booth", "console"):
            return not_paired_page(request)
        resp = HTMLResponse(booth_html)
        access.set_cookies(resp, request, s)
        return resp

    def booth_token_ok(token: str) -> bool:
        if not booth_hash:
            return False
        with limit.checking():
            return verify_secret(token, booth_hash)

    @app.post("/booth/pair", response_model=None)
    async def pair(request: Request) -> Response:
        # like the login: a locked-out address is refused before its code is checked, other addresses never are;
        # its wrong codes count apart from its logins, so a kiosk on the console's host cannot lock the console out
        client = client_address(request.scope, tokens.trusted_proxies)
        counted = f"pairing {FailureLimiter.key(client)}"  # an IPv6 client still counts as its /64
        secs = limited(client, "booth pairing", counted=counted)
        if secs:
            return not_paired_page(request, error=f"Too many wrong codes: try again in {secs} s.", status=429,
                                   headers={"Retry-After": str(secs)})
        form = await read_form(request)
        if form is None:
            return not_paired_page(request, error="The pairing form is malformed.", status=400)
        typed = (form.get("code") or [""])[0].strip()
        s = access.session(request)
        try:
            if s is None or s.role != "guest":
                raise CsrfRejected("no pairing page to check the form against")
            access.check_csrf(request, s, (form.get(CSRF_FIELD) or [""])[0])
        except CsrfRejected:
            return not_paired_page(request, error="The pairing form had expired. Please try again.", status=403)
        if pairings.full():
            return not_paired_page(request, status=409, error=f"{pairings.max_booths} booths are paired already: "
                                   "the technician must unpair one in the console first.")
        how = None
        if Pairings.looks_like_code(typed):
            how = "pairing code" if pairings.redeem(typed) else None
        elif looks_like_token(typed):  # (anything else is refused without an scrypt)
            how = "booth token" if await asyncio.to_thread(booth_token_ok, typed) else None
        if how is None:
            limit.failure(counted)
            log.warning("booth pairing from %s failed", client)
            return not_paired_page(request, status=401, error="That pairing code is wrong or has expired (or it is not "
                                   "the booth token). Ask the technician for a new code.")
        limit.success(counted)
        try:
            secret, _ = pairings.pair(how=how, address=client)
        except ValueError as exc:  # another kiosk took the last place in between
            return not_paired_page(request, status=409, error=str(exc))
        access.store.remove(s.id)
        new = access.restore_booth(secret)
        resp = RedirectResponse("/booth", status_code=303)
        resp.delete_cookie(COOKIE, path="/", samesite="strict")  # the pairing page's guest session is over
        access.set_cookies(resp, request, new)
        return resp

    @app.get("/console", response_class=HTMLResponse)
    def console_page(request: Request) -> HTMLResponse:
        s = access.session(request)
        if s is not None and s.role == "console":
            resp = HTMLResponse(console_html)
            access.set_cookies(resp, request, s)
            return resp
        return login_page(request)

    def login_ok(password: str) -> bool:
        with limit.checking():
            return any(verify_secret(password, h) for h in login_hashes)

    @app.post("/console/login", response_model=None)
    async def login(request: Request) -> Response:
        # a locked-out address is refused before its password is checked, the right one too (checking it would
        # let the guesser go on); other addresses are never affected (capture.clients)
        client = client_address(request.scope, tokens.trusted_proxies)
        secs = limited(client, "console login")
        if secs:
            return login_page(request, error=f"Too many failed attempts: try again in {secs} s.", status=429,
                              headers={"Retry-After": str(secs)})
        form = await read_form(request)
        if form is None:
            return login_page(request, error="The login form is malformed.", status=400)
        password = (form.get("password") or [""])[0]
        submitted = (form.get(CSRF_FIELD) or [""])[0]
        s = access.session(request)
        try:
            if s is None:
                raise CsrfRejected("no session to check the login form against")
            access.check_csrf(request, s, submitted)
        except CsrfRejected:
            return login_page(request, error="The login form had expired. Please try again.", status=403)
        if not login_hashes:
            return login_page(request, error="No console password or token is configured "
                              "(api.console_password_hash / api.console_token_hash in the rig config).", status=503)
        ok = bool(password) and await asyncio.to_thread(login_ok, password)
        if not ok:
            limit.failure(client)
            log.warning("console login from %s failed", client)
            return login_page(request, error="Wrong password or console token.", status=401)
        limit.success(client)
        new = access.store.replace(s, "console")
        log.info("console login from %s", client)
        resp = RedirectResponse("/console", status_code=303)
        access.set_cookies(resp, request, new)
        return resp

    @app.post("/console/logout", response_model=None)
    async def logout(request: Request) -> Response:
        s = access.session(request)
        is_form = request.headers.get("content-type", "").startswith("application/x-www-form-urlencoded")
        if s is not None:
            submitted = request.headers.get(CSRF_HEADER)
            if submitted is None and is_form:
                raw = await request.body()
                try:
                    submitted = (parse_qs(raw.decode("utf-8", "replace"), max_num_fields=20).get(CSRF_FIELD) or [""])[0]
                except ValueError:
                    submitted = None
            access.check_csrf(request, s, submitted)
            access.store.remove(s.id)
            log.info("console logout (%s session)", s.role)
        resp: Response = RedirectResponse("/console", status_code=303) if is_form else JSONResponse({"logged_out": True})
        access.clear_cookies(resp)
        return resp

    @app.get("/static/{path:path}", response_model=None)
    def static_file(path: str) -> FileResponse:
        missing = NotReady(f"no static file {path if len(path) <= 80 else path[:80] + '...'}")
        if "\x00" in path:
            raise missing
        target = (static / path).resolve()
        kind = _STATIC_TYPES.get(target.suffix.lower())
        try:
            found = kind is not None and target.is_relative_to(static) and target.is_file()
        except OSError as exc:
            if exc.errno != errno.ENAMETOOLONG:
                raise
            found = False
        if not found:
            raise missing
        return FileResponse(target, media_type=kind, headers={"Cache-Control": "no-cache"})

    # ------------------------------------------------------------------ pairing (console)
    # (the principal is asked for in the body: this module's annotations are strings, which FastAPI would not
    # resolve to a dependency defined in this function)
    as_pairing = Auth(access).require("pairing")

    @app.post("/web/pairing/code", status_code=201)
    def pairing_code(request: Request) -> dict[str, Any]:
        who = as_pairing(request)
        code = pairings.new_code()
        log.info("pairing code made %s (valid %g s)", who.via, code.expires_in_s)
        return code.to_json()

    @app.get("/web/pairing")
    def paired_booths(request: Request) -> dict[str, Any]:
        as_pairing(request)
        return {"booths": [b.to_json() for b in pairings.booths()], "max_paired_booths": pairings.max_booths,
                "pairing_code_s": pairings.code_s}

    @app.post("/web/pairing/{booth_id}/unpair")
    def unpair(booth_id: str, request: Request) -> dict[str, Any]:
        who = as_pairing(request)
        if pairings.revoke(booth_id) is None:
            shown = booth_id if len(booth_id) <= 40 else booth_id[:40] + "..."
            raise NotReady(f"no paired booth {shown!r}")
        log.info("booth %s unpaired %s", booth_id, who.via)
        return {"unpaired": booth_id}

    install_page_routes(app, daemon, Auth(access), results, calibration=runner, stages=stages)
    app.state.web_sketch = SketchJobs()
    install_sketch_routes(app, daemon, Auth(access), results, app.state.web_sketch)
    install_rigmap_routes(app, daemon, Auth(access), config)
    app.state.web_sessions = access.store
    app.state.web_pairings = pairings
    app.state.web_calibration = runner
    return app
