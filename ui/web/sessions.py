"""Browser sessions of the booth page and the console, and the login rate limiter.

Why server-side sessions rather than signed cookies: a session can be ended at once (log out, a stolen
cookie), and the cookie is only a random id (``secrets.token_urlsafe(32)``, 256 bits) that means nothing
outside this process. The store is in memory: a daemon restart logs everyone out, which the pages handle
by reloading (the booth page gets a new booth session; the console shows its login again).

Roles: ``guest`` (the login page only: a session to bind the login form's CSRF token to), ``booth``
(anyone who opens the booth page: may start shots, keep/retake and see the results of the shots *this
session* started) and ``console`` (after a login: everything). A login replaces the session (new id, new
CSRF token), so an id planted before the login is worthless after it (no session fixation).

CSRF protection is the double-submit pattern with the token bound to the session: the readable
``hb_csrf`` cookie holds the session's token, and every POST must echo it (``X-CSRF-Token`` header, or
the ``csrf`` field of a form). A page of another origin can neither read the cookie nor set the header.

Times are seconds of ``clock`` (monotonic by default).
"""

from __future__ import annotations

import collections
import hmac
import logging
import secrets
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

__all__ = ["DEFAULT_IDLE_S", "MAX_AGE_S", "ROLES", "LoginLimiter", "Session", "SessionStore"]

log = logging.getLogger(__name__)

ROLES = ("guest", "booth", "console")
#: idle time after which a session of that role ends (s): the booth tablet stays open for days; a
#: technician who walked away is logged out after two hours.
DEFAULT_IDLE_S: Mapping[str, float] = {"guest": 1800.0, "booth": 7 * 86400.0, "console": 2 * 3600.0}
#: absolute lifetime of a session of that role (s), however active it is
MAX_AGE_S: Mapping[str, float] = {"guest": 3600.0, "booth": 30 * 86400.0, "console": 12 * 3600.0}
#: shots remembered per booth session (the results it may see)
_SHOTS_PER_SESSION = 50


@dataclass
class Session:
    """One browser session: ``id`` (the cookie), ``role``, its ``csrf`` token, times, the shots it started."""

    id: str
    role: str
    csrf: str
    created: float
    last_seen: float
    shots: collections.deque[str] = field(default_factory=lambda: collections.deque(maxlen=_SHOTS_PER_SESSION))

    def csrf_ok(self, token: str | None) -> bool:
        """Constant-time comparison of a submitted token with this session's."""
        return bool(token) and hmac.compare_digest(str(token).encode("utf-8"), self.csrf.encode("utf-8"))

    def started(self, shot_id: str) -> bool:
        return shot_id in self.shots


class SessionStore:
    """Thread-safe in-memory sessions with per-role idle and absolute lifetimes, at most ``max_sessions``.

    When full, a session is dropped to make room: guests (login pages) before booth pages before console
    sessions, the least recently seen first within a role — anyone can make guest and booth sessions by
    opening a page, so they must not be able to push a technician's session out. Each role's sessions are
    kept in least-recently-seen order, so lookups, creation and eviction cost O(1); expired sessions are
    swept at most once per ``sweep_s``.
    """

    _EVICTION_ORDER = ("guest", "booth", "console")

    def __init__(self, *, idle_s: Mapping[str, float] | None = None, max_age_s: Mapping[str, float] | None = None,
                 max_sessions: int = 2000, sweep_s: float = 60.0, clock: Callable[[], float] = time.monotonic) -> None:
        if max_sessions < 1:
            raise ValueError(f"max_sessions must be >= 1, got {max_sessions}")
        self._idle = {**DEFAULT_IDLE_S, **(idle_s or {})}
        self._max_age = {**MAX_AGE_S, **(max_age_s or {})}
        self._max = max_sessions
        self._sweep_s = sweep_s
        self._clock = clock
        self._lock = threading.Lock()
        self._sessions: dict[str, Session] = {}
        self._lru: dict[str, collections.OrderedDict[str, None]] = {r: collections.OrderedDict() for r in ROLES}
        self._swept = clock()

    def __len__(self) -> int:
        with self._lock:
            return len(self._sessions)

    def create(self, role: str) -> Session:
        """A new session of ``role`` with a fresh id and CSRF token."""
        if role not in ROLES:
            raise ValueError(f"unknown session role {role!r} (known: {', '.join(ROLES)})")
        now = self._clock()
        s = Session(secrets.token_urlsafe(32), role, secrets.token_urlsafe(32), now, now)
        with self._lock:
            if now - self._swept >= self._sweep_s:
                self._sweep(now)
            while len(self._sessions) >= self._max:
                self._evict_one()
            self._sessions[s.id] = s
            self._lru[role][s.id] = None
        return s

    def get(self, session_id: str | None) -> Session | None:
        """The live session with this id (its idle clock restarted), or None."""
        if not session_id:
            return None
        now = self._clock()
        with self._lock:
            s = self._sessions.get(session_id)
            if s is None:
                return None
            if self._expired(s, now):
                self._drop(s)
                return None
            s.last_seen = now
            self._lru[s.role].move_to_end(s.id)
            return s

    def replace(self, old: Session | None, role: str) -> Session:
        """End ``old`` (if any) and create a session of ``role`` (a login: new id, new token)."""
        if old is not None:
            self.remove(old.id)
        return self.create(role)

    def remove(self, session_id: str) -> bool:
        with self._lock:
            s = self._sessions.get(session_id)
            if s is None:
                return False
            self._drop(s)
            return True

    def count(self, role: str) -> int:
        with self._lock:
            return len(self._lru[role])

    def _drop(self, s: Session) -> None:
        del self._sessions[s.id]
        self._lru[s.role].pop(s.id, None)

    def _expired(self, s: Session, now: float) -> bool:
        return now - s.last_seen > self._idle[s.role] or now - s.created > self._max_age[s.role]

    def _sweep(self, now: float) -> None:
        self._swept = now
        for s in [s for s in self._sessions.values() if self._expired(s, now)]:
            self._drop(s)

    def _evict_one(self) -> None:
        for role in self._EVICTION_ORDER:
            if self._lru[role]:
                victim = self._sessions[next(iter(self._lru[role]))]
                log.info("session store full (%d): dropping the least recently seen %s session", self._max, role)
                self._drop(victim)
                return


class LoginLimiter:
    """Rate limit of failed console logins, per client and overall.

    A client may fail ``max_failures`` times within ``window_s``; after that each further failure locks it
    out for ``lockout_s`` doubled per extra failure (at most ``max_lockout_s``). Independently, more than
    ``global_max_failures`` failures within ``window_s`` from all clients together lock every client out
    until the window has passed (a guesser spreading over many addresses). A success clears the client.
    Each attempt costs an scrypt (~50 ms, 16 MiB), so this also keeps a flood of logins from eating the
    machine the reconstruction runs on.
    """

    def __init__(self, *, max_failures: int = 5, window_s: float = 300.0, lockout_s: float = 30.0, max_lockout_s: float = 900.0,
                 global_max_failures: int = 50, clock: Callable[[], float] = time.monotonic) -> None:
        if max_failures < 1 or global_max_failures < 1:
            raise ValueError(f"failure limits must be >= 1, got {max_failures}, {global_max_failures}")
        if window_s <= 0 or lockout_s <= 0 or max_lockout_s < lockout_s:
            raise ValueError(f"bad login limiter times: window {window_s}, lockout {lockout_s}, max {max_lockout_s}")
        self.max_failures = max_failures
        self.window_s = window_s
        self.lockout_s = lockout_s
        self.max_lockout_s = max_lockout_s
        self.global_max_failures = global_max_failures
        self._clock = clock
        self._lock = threading.Lock()
        self._failures: dict[str, collections.deque[float]] = {}
        self._all: collections.deque[float] = collections.deque()

    def wait_s(self, client: str) -> float:
        """Seconds ``client`` must wait before its next attempt (0: it may try now)."""
        now = self._clock()
        with self._lock:
            self._prune(now)
            wait = 0.0
            if len(self._all) >= self.global_max_failures:
                wait = self._all[0] + self.window_s - now
            fails = self._failures.get(client)
            if fails and len(fails) >= self.max_failures:
                extra = len(fails) - self.max_failures
                lock = min(self.lockout_s * 2.0**extra, self.max_lockout_s)
                wait = max(wait, fails[-1] + lock - now)
            return max(0.0, wait)

    def failure(self, client: str) -> None:
        now = self._clock()
        with self._lock:
            self._failures.setdefault(client, collections.deque()).append(now)
            self._all.append(now)
            self._prune(now)

    def success(self, client: str) -> None:
        with self._lock:
            self._failures.pop(client, None)

    def _prune(self, now: float) -> None:
        horizon = now - self.window_s
        while self._all and self._all[0] < horizon:
            self._all.popleft()
        # a locked-out client's old failures stay until its lockout is over, so waiting out the window
        # does not reset a lockout that is longer than the window
        for key in list(self._failures):
            q = self._failures[key]
            keep_from = horizon if len(q) < self.max_failures else now - max(self.window_s, self.max_lockout_s)
            while q and q[0] < keep_from:
                q.popleft()
            if not q:
                del self._failures[key]
