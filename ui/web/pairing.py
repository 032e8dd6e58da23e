"""Pairing the booth kiosk: one-time pairing codes shown in the console, and the paired booths' long-lived sessions.

Why pairing: the booth page stands in a public room, and its session may start shots. Before pairing, anyone
who opened ``/booth`` got such a session; now a browser gets one only after the technician paired it, once:
either by typing the booth token into the kiosk's "not paired" page, or by typing a **pairing code** that the
console shows to a logged-in technician (:meth:`Pairings.new_code`: ``ABCD-EFGH``, eight characters of an
alphabet without look-alikes, 31^8 ≈ 8.5·10^11 values; it works once and for ``api.pairing_code_s`` seconds).
The code is compared in constant time against every live one (at most :data:`MAX_CODES`); wrong codes are
limited per socket peer by the same :class:`capture.clients.FailureLimiter` as the login and the tokens.

A paired booth keeps a session for ``api.booth_session_days`` days: its cookie is a random 256-bit secret
(``secrets.token_urlsafe(32)``) and the server keeps only its SHA-256, in ``paired-booths.json`` at the top
of the store (0600, :meth:`capture.store.ShootStore.is_secret`), so a pairing survives a daemon restart and
the file alone lets nobody in. The session's CSRF token is derived from the secret
(:func:`csrf_of`: HMAC-SHA256), so it too survives a restart without being stored. The console lists the
paired booths and unpairs one (:meth:`Pairings.revoke`): its next request is refused at once.

At most ``api.max_paired_booths`` booths are paired at a time; one more is refused until one is unpaired.
Times in the file are epoch seconds (wall clock: they must mean the same after a restart); a booth's
``last_seen`` is written at most once per :data:`SEEN_WRITE_S`.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import logging
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from capture.files import PRIVATE, Privacy
from capture.store import PAIRINGS_FILE, atomic_write_bytes

__all__ = ["CODE_ALPHABET", "CODE_LENGTH", "MAX_CODES", "PairedBooth", "PairingCode", "Pairings", "csrf_of",
           "normalize_code"]

log = logging.getLogger(__name__)

#: the characters of a pairing code: capitals and digits without 0/O, 1/I/L (read off a screen, typed on a tablet)
CODE_ALPHABET = "ABCDEFGHJKMNPQRSTUVWXYZ23456789"
CODE_LENGTH = 8
#: pairing codes alive at once (a new one beyond it ends the oldest)
MAX_CODES = 5
#: a booth's last-seen time is written to the file at most this often (s): not one write per request
SEEN_WRITE_S = 600.0
_FORMAT = "hairbooth-paired-booths"


def normalize_code(text: str) -> str:
    """A typed pairing code as stored: capitals, without spaces and dashes (``"abcd-efgh"`` -> ``"ABCDEFGH"``)."""
    return "".join(text.split()).replace("-", "").upper()


def _looks_like_code(text: str) -> bool:
    return len(text) == CODE_LENGTH and all(c in CODE_ALPHABET for c in text)


def csrf_of(secret: str) -> str:
    """The CSRF token of a paired booth's session: derived from its secret, so it outlives a restart unstored
    (and cannot be turned back into the secret)."""
    mac = hmac.new(secret.encode("utf-8"), b"hairbooth booth csrf", hashlib.sha256).digest()
    return base64.urlsafe_b64encode(mac).decode("ascii").rstrip("=")


def _digest(secret: str) -> str:
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class PairingCode:
    """A pairing code as the console shows it: ``code`` (``ABCD-EFGH``), seconds it stays valid, its end (epoch s)."""

    code: str
    expires_in_s: float
    expires_at: float

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class PairedBooth:
    """One paired booth: a short public ``id`` (the console's list, unpairing), the SHA-256 of its session secret,
    when and how it was paired, from which address, when it was last seen and when its session ends (epoch s),
    and the shots its session started (the results it may see; the latest 50)."""

    id: str
    digest: str
    paired_at: float
    how: str
    address: str
    last_seen: float
    expires_at: float
    shots: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """What the console lists (everything but the digest and the shots)."""
        return {k: v for k, v in asdict(self).items() if k not in ("digest", "shots")}


class Pairings:
    """The pairing codes (in memory) and the paired booths (in ``path``); thread-safe.

    ``code_s``: how long a pairing code is valid (s); ``session_s``: how long a paired booth's session lasts
    (s); ``max_booths``: how many booths may be paired at once. ``clock`` is the wall clock (epoch s).
    """

    def __init__(self, path: str | Path, *, code_s: float = 300.0, session_s: float = 365 * 86400.0,
                 max_booths: int = 20, privacy: Privacy = PRIVATE, clock: Callable[[], float] = time.time) -> None:
        if code_s <= 0 or session_s <= 0 or max_booths < 1:
            raise ValueError(f"bad pairing limits: code {code_s} s, session {session_s} s, {max_booths} booths")
        self.path = Path(path)
        self.code_s = float(code_s)
        self.session_s = float(session_s)
        self.max_booths = int(max_booths)
        self._privacy = privacy
        self._clock = clock
        self._lock = threading.Lock()
        self._codes: dict[str, float] = {}  # normalized code -> expiry (epoch s), oldest first
        self._booths: dict[str, PairedBooth] = {}  # digest -> booth
        self._saved_seen: dict[str, float] = {}
        self._file_sig: tuple[int, int] | None = None
        with self._lock:
            self._sync()

    @classmethod
    def of_store(cls, store_root: str | Path, api: Any, *, privacy: Privacy = PRIVATE) -> Pairings:
        """The pairings of the store at ``store_root`` with the limits of the rig config's ``api`` section."""
        return cls(Path(store_root) / PAIRINGS_FILE, code_s=float(getattr(api, "pairing_code_s", 300.0)),
                   session_s=float(getattr(api, "booth_session_days", 365.0)) * 86400.0,
                   max_booths=int(getattr(api, "max_paired_booths", 20)), privacy=privacy)

    def now(self) -> float:
        """The clock the pairings are kept in (epoch s)."""
        return self._clock()

    # ------------------------------------------------------------------ codes
    def new_code(self) -> PairingCode:
        """A fresh one-time code, valid for ``code_s`` seconds (the oldest live one ends beyond :data:`MAX_CODES`)."""
        now = self._clock()
        raw = "".join(secrets.choice(CODE_ALPHABET) for _ in range(CODE_LENGTH))
        with self._lock:
            self._drop_expired_codes(now)
            while len(self._codes) >= MAX_CODES:
                del self._codes[next(iter(self._codes))]
            self._codes[raw] = now + self.code_s
        return PairingCode(f"{raw[:4]}-{raw[4:]}", self.code_s, now + self.code_s)

    def redeem(self, typed: str) -> bool:
        """Whether ``typed`` is a live pairing code; a right one is used up. Compared in constant time with every
        live code (no early exit), so the time taken says nothing about how close a guess was."""
        cand = normalize_code(typed)
        if not _looks_like_code(cand):
            return False
        now = self._clock()
        with self._lock:
            self._drop_expired_codes(now)
            found = None
            for code in self._codes:
                if hmac.compare_digest(code.encode("ascii"), cand.encode("ascii")):
                    found = code
            if found is None:
                return False
            del self._codes[found]
            return True

    @staticmethod
    def looks_like_code(typed: str) -> bool:
        """Whether ``typed`` has the form of a pairing code (else it may be the booth token)."""
        return _looks_like_code(normalize_code(typed))

    def _drop_expired_codes(self, now: float) -> None:
        for code in [c for c, t in self._codes.items() if t <= now]:
            del self._codes[code]

    # ------------------------------------------------------------------ paired booths
    def full(self) -> bool:
        """Whether ``max_booths`` booths are paired already."""
        with self._lock:
            self._sync()
            self._drop_expired_booths(self._clock())
            return len(self._booths) >= self.max_booths

    def pair(self, *, how: str, address: str) -> tuple[str, PairedBooth]:
        """A new paired booth: ``(its session secret (the cookie), the booth)``; ValueError when full."""
        now = self._clock()
        secret = secrets.token_urlsafe(32)
        with self._lock:
            self._sync()
            self._drop_expired_booths(now)
            if len(self._booths) >= self.max_booths:
                raise ValueError(f"{self.max_booths} booths are paired already (api.max_paired_booths): "
                                 "unpair one in the console first")
            ids = {b.id for b in self._booths.values()}
            bid = secrets.token_hex(4)
            while bid in ids:
                bid = secrets.token_hex(4)
            booth = PairedBooth(bid, _digest(secret), now, how, address, now, now + self.session_s)
            self._booths[booth.digest] = booth
            self._save()
        log.info("booth %s paired (%s) from %s", bid, how, address)
        return secret, booth

    def lookup(self, secret: str | None) -> PairedBooth | None:
        """The paired booth whose session secret this is (its last-seen time updated), None if none or expired."""
        if not secret:
            return None
        now = self._clock()
        with self._lock:
            self._sync()
            booth = self._booths.get(_digest(secret))
            if booth is None:
                return None
            if booth.expires_at <= now:
                del self._booths[booth.digest]
                self._save()
                return None
            booth.last_seen = now
            if now - self._saved_seen.get(booth.digest, 0.0) >= SEEN_WRITE_S:
                self._save()
            return booth

    def remember(self, secret: str, shots: list[str]) -> None:
        """Keep the shots the booth with this secret started (written at once: a shot is worth a write)."""
        with self._lock:
            self._sync()
            booth = self._booths.get(_digest(secret))
            if booth is not None:
                booth.shots = [str(s) for s in shots][-50:]
                self._save()

    def revoke(self, booth_id: str) -> PairedBooth | None:
        """Unpair the booth with this id: its session is refused from its next request. The booth, or None."""
        with self._lock:
            self._sync()
            booth = next((b for b in self._booths.values() if b.id == booth_id), None)
            if booth is None:
                return None
            del self._booths[booth.digest]
            self._save()
        log.info("booth %s unpaired", booth_id)
        return booth

    def booths(self) -> list[PairedBooth]:
        """The paired booths, the most recently paired first."""
        with self._lock:
            self._sync()
            self._drop_expired_booths(self._clock())
            return sorted(self._booths.values(), key=lambda b: -b.paired_at)

    def _drop_expired_booths(self, now: float) -> None:
        gone = [d for d, b in self._booths.items() if b.expires_at <= now]
        for d in gone:
            del self._booths[d]
        if gone:
            self._save()

    # ------------------------------------------------------------------ the file
    def _signature(self) -> tuple[int, int] | None:
        try:
            st = self.path.stat()
        except OSError:
            return None
        return st.st_mtime_ns, st.st_size

    def _sync(self) -> None:
        """Read the file again if another process (or another server over this store) changed it since this one
        last read or wrote it (a stat per request: an unpairing elsewhere holds here at once). Under the lock."""
        sig = self._signature()
        if sig != self._file_sig:
            self._file_sig = sig
            self._load()

    def _load(self) -> None:
        """Read the file (none yet: no booth is paired). A damaged file pairs nobody, and says so in the log: the
        technician pairs the kiosk again (refusing to start would stop the whole booth over one file)."""
        self._booths.clear()
        self._saved_seen.clear()
        try:
            doc = json.loads(self.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return
        except (OSError, ValueError) as exc:
            log.error("%s is unreadable (%s): no booth is paired; pair the kiosk again from the console", self.path, exc)
            return
        try:
            if not isinstance(doc, dict) or doc.get("format") != _FORMAT:
                raise ValueError(f"format must be {_FORMAT!r}")
            for rec in doc.get("booths") or []:
                b = PairedBooth(id=str(rec["id"]), digest=str(rec["digest"]), paired_at=float(rec["paired_at"]),
                                how=str(rec["how"]), address=str(rec["address"]), last_seen=float(rec["last_seen"]),
                                expires_at=float(rec["expires_at"]), shots=[str(s) for s in rec.get("shots") or []])
                self._booths[b.digest] = b
                self._saved_seen[b.digest] = b.last_seen
        except (KeyError, TypeError, ValueError) as exc:
            self._booths.clear()
            log.error("%s is damaged (%s): no booth is paired; pair the kiosk again from the console", self.path, exc)

    def _save(self) -> None:
        """Write every paired booth (under the lock): temporary file, fsync, rename; the owner's alone (0600)."""
        doc = {"format": _FORMAT, "booths": [asdict(b) for b in self._booths.values()]}
        atomic_write_bytes(self.path, (json.dumps(doc, indent=1) + "\n").encode("utf-8"), privacy=self._privacy,
                           secret=True)
        self._saved_seen = {d: b.last_seen for d, b in self._booths.items()}
        self._file_sig = self._signature()
