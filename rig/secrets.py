"""Secrets of the booth API: scrypt hashes for tokens and passwords, never the plain text.

The rig configuration stores only hashes (``scrypt$n$r$p$salt_b64$hash_b64``), so a leaked config file or a
backup does not hand out the booth token or the console password. scrypt (memory-hard) rather than a plain
SHA-256 because console passwords are chosen by people and would fall to a dictionary attack.

    stored = hash_secret("correct horse battery staple")   # put this in rig.toml
    verify_secret(attempt, stored)                          # constant-time check at login
    new_token()                                             # a fresh random booth token
    looks_like_token(header_value)                          # our token's shape: cheap, before any scrypt
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import logging
import os
import re
import secrets as _secrets

__all__ = ["SCRYPT_N", "SCRYPT_P", "SCRYPT_R", "TOKEN_CHARS", "hash_secret", "is_secret_hash", "looks_like_token", "new_token",
           "verify_secret"]

log = logging.getLogger(__name__)

#: scrypt cost parameters: n = 2**14, r = 8, p = 1 is about 16 MiB and ~50 ms per hash, interactive-login grade.
SCRYPT_N = 1 << 14
SCRYPT_R = 8
SCRYPT_P = 1
_SALT_BYTES = 16
_KEY_BYTES = 32
#: Refuse stored parameters above these: a tampered config must not make a login allocate gigabytes.
_MAX_N = 1 << 20
_MAX_RP = 64

#: the length of a token from :func:`new_token` (32 random bytes in unpadded URL-safe base64)
TOKEN_CHARS = 43
_TOKEN_RE = re.compile(rf"[A-Za-z0-9_-]{{{TOKEN_CHARS}}}")
_HASH_RE = re.compile(r"^scrypt\$(\d+)\$(\d+)\$(\d+)\$([A-Za-z0-9+/]+={0,2})\$([A-Za-z0-9+/]+={0,2})$")


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def _scrypt(secret: str, salt: bytes, n: int, r: int, p: int, dklen: int) -> bytes:
    # hashlib's default maxmem (32 MiB) is just too small for n=2**14, r=8 with its bookkeeping: give it room.
    return hashlib.scrypt(secret.encode("utf-8"), salt=salt, n=n, r=r, p=p, maxmem=256 * n * r * p + (1 << 20), dklen=dklen)


def hash_secret(secret: str) -> str:
    """Hash ``secret`` with scrypt and a random 16-byte salt: ``scrypt$16384$8$1$<salt b64>$<hash b64>``."""
    if not isinstance(secret, str) or not secret:
        raise ValueError("a secret must be a non-empty string")
    salt = os.urandom(_SALT_BYTES)
    key = _scrypt(secret, salt, SCRYPT_N, SCRYPT_R, SCRYPT_P, _KEY_BYTES)
    return f"scrypt${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${_b64(salt)}${_b64(key)}"


def _parse(stored: str) -> tuple[int, int, int, bytes, bytes] | None:
    m = _HASH_RE.match(stored) if isinstance(stored, str) else None
    if m is None:
        return None
    n, r, p = (int(m.group(i)) for i in (1, 2, 3))
    if n < 2 or n & (n - 1) or n > _MAX_N or not 1 <= r <= _MAX_RP or not 1 <= p <= _MAX_RP:
        return None
    try:
        salt = base64.b64decode(m.group(4), validate=True)
        key = base64.b64decode(m.group(5), validate=True)
    except (binascii.Error, ValueError):
        return None
    if len(salt) < 8 or len(key) < 16:
        return None
    return n, r, p, salt, key


def is_secret_hash(value: str) -> bool:
    """Whether ``value`` is a well-formed ``scrypt$n$r$p$salt$hash`` string (what the config must hold)."""
    return _parse(value) is not None


def verify_secret(secret: str, stored: str) -> bool:
    """Whether ``secret`` matches the hash ``stored``; a malformed ``stored`` never matches.

    The comparison is constant-time (:func:`hmac.compare_digest`) so response times leak nothing about
    how much of a guess was right.
    """
    parsed = _parse(stored)
    if parsed is None:
        log.warning("stored secret hash is malformed; refusing every secret")
        return False
    if not isinstance(secret, str):
        return False
    n, r, p, salt, key = parsed
    return hmac.compare_digest(_scrypt(secret, salt, n, r, p, len(key)), key)


def new_token() -> str:
    """A fresh random token (32 bytes, URL-safe base64, ~43 characters) for a booth or console client.

    It never starts with ``-``: a command line would read such a token as an option (``--token -x…``).
    """
    while True:
        token = _secrets.token_urlsafe(32)
        if not token.startswith("-"):
            return token


def looks_like_token(value: str) -> bool:
    """Whether ``value`` has the shape of a :func:`new_token` token (43 URL-safe base64 characters): anything
    else cannot be one, and is refused without spending an scrypt on it."""
    return isinstance(value, str) and _TOKEN_RE.fullmatch(value) is not None
