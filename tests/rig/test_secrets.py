"""Secrets: scrypt hashes with random salts, constant-time verification, fresh tokens."""

from __future__ import annotations

import base64

from rig.secrets import SCRYPT_N, SCRYPT_P, SCRYPT_R, hash_secret, is_secret_hash, new_token, verify_secret


def test_hash_format_and_verify():
    stored = hash_secret("correct horse")
    scheme, n, r, p, salt, key = stored.split("$")
    assert (scheme, int(n), int(r), int(p)) == ("scrypt", SCRYPT_N, SCRYPT_R, SCRYPT_P)
    assert len(base64.b64decode(salt)) == 16 and len(base64.b64decode(key)) == 32
    assert "correct horse" not in stored
    assert is_secret_hash(stored)
    assert verify_secret("correct horse", stored)
    assert not verify_secret("correct hors", stored)
    assert not verify_secret("", stored)


def test_salts_are_random():
    a, b = hash_secret("same"), hash_secret("same")
    assert a != b and a.split("$")[4] != b.split("$")[4]
    assert verify_secret("same", a) and verify_secret("same", b)


def test_malformed_or_hostile_hashes_never_match():
    stored = hash_secret("pw")
    for bad in ("pw", "", "scrypt$16384$8$1$abc", stored.replace("scrypt", "bcrypt"),
                stored.replace(f"${SCRYPT_N}$", "$1048577$"),  # not a power of two
                stored.replace(f"${SCRYPT_N}$", f"${1 << 24}$"),  # would allocate gigabytes
                stored[:-4] + "!!!!"):
        assert not is_secret_hash(bad), bad
        assert not verify_secret("pw", bad)


def test_tokens_are_long_random_and_url_safe():
    tokens = {new_token() for _ in range(50)}
    assert len(tokens) == 50
    for t in tokens:
        assert len(t) >= 43 and set(t) <= set("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_")


def test_a_token_never_starts_like_a_command_line_option(monkeypatch):
    # a URL-safe token starts with "-" one time in 64; `hairbooth shoot --token -abc…` would then fail to parse
    draws = iter(["-starts-like-an-option", "_fine-token"])
    monkeypatch.setattr("rig.secrets._secrets.token_urlsafe", lambda n: next(draws))
    assert new_token() == "_fine-token"
