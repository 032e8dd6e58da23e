"""Browser sessions of the booth page and the console (the login's limit of wrong passwords per address is
:class:`capture.clients.FailureLimiter`, shared with the bearer tokens).

Why server-side sessions rather than signed cookies: a session can be ended at once (log out, a stolen
cookie), and the cookie is only a random id (``secrets.token_urlsafe(32)``, 256 bits) that means nothing
outside this process. The store is in memory: a daemon restart logs the console out, which its page handles
by showing its login again. A paired booth's session outlives a restart: its secret is known to the
pairings (:mod:`ui.web.pairing`, on disk), and :meth:`SessionStore.restore` puts it back here on its next request.

Roles: ``guest`` (the login and pairing pages only: a session to bind their form's CSRF token to), ``booth``
(a paired booth kiosk: may start shots, keep/retake and see the results of the shots *this session*
started, which its pairing remembers across restarts) and ``console`` (after a login: everything). A login
replaces the session (new id, new CSRF token), so an id planted before the login is worthless after it (no
session fixation).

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
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

__all__ = ["DEFAULT_IDLE_S", "MAX_AGE_S", "ROLES", "SHOTS_PER_SESSION", "RememberedShots", "Session", "SessionStore"]

log = logging.getLogger(__name__)

ROLES = ("guest", "booth", "console")
#: idle time after which a session of that role ends (s): the booth tablet stays open for days; a
#: technician who walked away is logged out after two hours.
DEFAULT_IDLE_S: Mapping[str, float] = {"guest": 1800.0, "booth": 7 * 86400.0, "console": 2 * 3600.0}
#: absolute lifetime of a session of that role (s), however active it is
MAX_AGE_S: Mapping[str, float] = {"guest": 3600.0, "booth": 30 * 86400.0, "console": 12 * 3600.0}
#: shots remembered per booth session (the results it may see)
SHOTS_PER_SESSION = 50
_SHOTS_PER_SESSION = SHOTS_PER_SESSION


class RememberedShots(collections.deque[str]):
    """A session's shots that tells ``on_change`` (with every shot, oldest first) each time one is added: a paired
    booth's are kept with its pairing, so they outlive a restart."""

    def __init__(self, shots: Iterable[str], on_change: Callable[[list[str]], None]) -> None:
        super().__init__(shots, maxlen=SHOTS_PER_SESSION)
        self._on_change = on_change

    def append(self, shot_id: str) -> None:
        super().append(shot_id)
        self._on_change(list(self))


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

    def restore(self, session_id: str, role: str, csrf: str,
                shots: Callable[[], collections.deque[str]] | None = None) -> Session:
        """The session with this id and CSRF token, made now if this store does not hold it (a paired booth's
        session after a restart, or after it was dropped from here: its secret is kept by the pairings);
        ``shots`` makes a new one's list of shots (default: empty)."""
        if role not in ROLES:
            raise ValueError(f"unknown session role {role!r} (known: {', '.join(ROLES)})")
        got = self.get(session_id)
        if got is not None and got.role == role and got.csrf == csrf:
            return got
        if got is not None:
            self.remove(got.id)
        now = self._clock()
        s = Session(session_id, role, csrf, now, now)
        if shots is not None:
            s.shots = shots()
        with self._lock:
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
