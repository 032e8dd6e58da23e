"""Who is on the other end of a request, and how often that address has guessed a credential wrong.

:func:`client_address` is the socket peer's address. ``X-Forwarded-For`` is read only when the peer is one
of the configured trusted proxies (``api.trusted_proxies``: addresses or CIDR networks; default none): the
header is then walked from its right end, past every trusted hop, and the first address that is not a
trusted proxy is the client. Anything left of that was written by the client itself and is ignored, so a
client cannot pick its own address by sending the header (uvicorn's own proxy-header rewriting, which
trusts 127.0.0.1, is turned off where the daemon serves).

:class:`FailureLimiter` counts wrong credentials per address (an IPv6 address by its /64, which one machine
usually holds whole). An address may guess wrong ``max_failures`` times within ``window_s``; after that it
waits ``lockout_s``, doubled per further failure up to ``max_lockout_s``, and until then its attempts are
refused (429 with ``Retry-After``) *without* checking them: checking a locked-out address's guess and letting
a right one through would let it go on guessing. Other addresses are not affected: a right credential from
an address without failures is always checked, whatever anyone else guessed, so a guesser cannot lock the
technician out from another machine (there is no global lockout; a flood over many addresses is slowed
instead by :meth:`FailureLimiter.checking`, which runs at most ``max_checks`` scrypt checks at a time).

Memory is bounded: at most ``max_clients`` addresses are remembered, the one whose last failure is oldest
dropped first; an attacker rotating addresses gets ``max_failures`` guesses per address anyway, so
pushing out old entries buys it nothing. Times are seconds of ``clock`` (monotonic by default).
"""

from __future__ import annotations

import collections
import contextlib
import ipaddress
import math
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any

__all__ = ["FailureLimiter", "Networks", "RateLimit", "client_address", "parse_networks"]

Network = ipaddress.IPv4Network | ipaddress.IPv6Network
Networks = tuple[Network, ...]


def parse_networks(values: Iterable[str]) -> Networks:
    """Addresses or CIDR networks (``"10.0.0.5"``, ``"10.0.0.0/8"``, ``"::1"``) as networks; ValueError naming
    a value that is neither."""
    out: list[Network] = []
    for v in values:
        try:
            out.append(ipaddress.ip_network(v.strip(), strict=False))
        except ValueError:
            raise ValueError(f"{v!r} is not an IP address or network (like 10.0.0.5 or 10.0.0.0/8)") from None
    return tuple(out)


def _ip(text: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    text = text.strip()
    if text.startswith("[") and "]" in text:  # "[::1]:8080"
        text = text[1:text.index("]")]
    elif text.count(":") == 1:  # "10.0.0.5:8080"
        text = text.split(":", 1)[0]
    try:
        ip = ipaddress.ip_address(text)
    except ValueError:
        return None
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        return ip.ipv4_mapped
    return ip


def _trusted(ip: ipaddress.IPv4Address | ipaddress.IPv6Address | None, trusted: Networks) -> bool:
    return ip is not None and any(ip.version == n.version and ip in n for n in trusted)


def client_address(scope: Mapping[str, Any], trusted: Networks = ()) -> str:
    """The address of the client of an ASGI ``scope`` (module docstring): the socket peer, or through trusted
    proxies the first untrusted address from the right of ``X-Forwarded-For``; ``"unknown"`` without a peer."""
    client = scope.get("client")
    peer = str(client[0]) if isinstance(client, tuple | list) and client else "unknown"
    peer_ip = _ip(peer)
    if not _trusted(peer_ip, trusted):
        return str(peer_ip) if peer_ip is not None else peer
    headers = scope.get("headers") or ()
    hops = [h.strip() for name, value in headers if name == b"x-forwarded-for"
            for h in value.decode("latin-1").split(",") if h.strip()]
    current = peer_ip
    while hops and _trusted(current, trusted):
        nxt = _ip(hops.pop())
        if nxt is None:  # a trusted proxy passed on something that is no address: stop at that proxy
            break
        current = nxt
    return str(current)


class FailureLimiter:
    """Wrong credentials counted per address (module docstring); thread-safe."""

    def __init__(self, *, max_failures: int = 5, window_s: float = 300.0, lockout_s: float = 30.0,
                 max_lockout_s: float = 900.0, max_clients: int = 10_000, max_checks: int = 2,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if max_failures < 1 or max_clients < 1 or max_checks < 1:
            raise ValueError(f"limits must be >= 1, got {max_failures} failures, {max_clients} clients, "
                             f"{max_checks} checks")
        if window_s <= 0 or lockout_s <= 0 or max_lockout_s < lockout_s:
            raise ValueError(f"bad limiter times: window {window_s}, lockout {lockout_s}, max {max_lockout_s}")
        self.max_failures = max_failures
        self.window_s = window_s
        self.lockout_s = lockout_s
        self.max_lockout_s = max_lockout_s
        self.max_clients = max_clients
        self._clock = clock
        self._lock = threading.Lock()
        self._checks = threading.BoundedSemaphore(max_checks)
        # failures kept per address: enough to reach the longest lockout; more would change nothing
        self._per_client = max_failures + max(0, math.ceil(math.log2(max_lockout_s / lockout_s))) + 1
        self._keep_s = max(window_s, max_lockout_s)
        # address -> its failure times, least recently failed first
        self._failures: collections.OrderedDict[str, collections.deque[float]] = collections.OrderedDict()

    def __len__(self) -> int:
        with self._lock:
            return len(self._failures)

    @staticmethod
    def key(address: str) -> str:
        """What an address is counted as: itself, or its /64 for IPv6."""
        ip = _ip(address)
        if isinstance(ip, ipaddress.IPv6Address):
            return str(ipaddress.IPv6Network((ip, 64), strict=False))
        return address if ip is None else str(ip)

    def wait_s(self, address: str) -> float:
        """Seconds ``address`` must wait before its next attempt is checked (0: now)."""
        now = self._clock()
        with self._lock:
            q = self._live(self.key(address), now)
            if q is None or len(q) < self.max_failures:
                return 0.0
            extra = len(q) - self.max_failures
            return max(0.0, q[-1] + min(self.lockout_s * 2.0**extra, self.max_lockout_s) - now)

    def failure(self, address: str) -> None:
        """Count a wrong credential from ``address``."""
        now = self._clock()
        key = self.key(address)
        with self._lock:
            q = self._live(key, now)
            if q is None:
                q = self._failures[key] = collections.deque(maxlen=self._per_client)
            q.append(now)
            self._failures.move_to_end(key)
            while len(self._failures) > self.max_clients:
                self._failures.popitem(last=False)
            self._forget_old(now)

    def success(self, address: str) -> None:
        """A right credential from ``address``: its failures are forgotten."""
        with self._lock:
            self._failures.pop(self.key(address), None)

    @contextlib.contextmanager
    def checking(self) -> Iterator[None]:
        """Hold one of the ``max_checks`` slots for a credential check (an scrypt: ~50 ms, 16 MiB)."""
        with self._checks:
            yield

    def _live(self, key: str, now: float) -> collections.deque[float] | None:
        """``key``'s failures that still count (older ones dropped), None when none do."""
        q = self._failures.get(key)
        if q is None:
            return None
        # a locked-out address keeps its failures until its lockout is over, so waiting out the window does
        # not reset a lockout longer than the window
        horizon = now - (self.window_s if len(q) < self.max_failures else self._keep_s)
        while q and q[0] < horizon:
            q.popleft()
        if not q:
            del self._failures[key]
            return None
        return q

    def _forget_old(self, now: float) -> None:
        """Drop addresses whose last failure is past every horizon (the oldest first: O(1) per failure)."""
        while self._failures:
            key, q = next(iter(self._failures.items()))
            if q[-1] >= now - self._keep_s:
                return
            del self._failures[key]


class RateLimit:
    """At most ``count`` events within any ``per_s`` seconds (a sliding window); thread-safe. Memory: ``count`` times."""

    def __init__(self, count: int, per_s: float, *, clock: Callable[[], float] = time.monotonic) -> None:
        if count < 1 or per_s <= 0:
            raise ValueError(f"a rate limit needs count >= 1 and per_s > 0, got {count}, {per_s}")
        self.count = count
        self.per_s = per_s
        self._clock = clock
        self._lock = threading.Lock()
        self._times: collections.deque[float] = collections.deque(maxlen=count)

    def take(self) -> float:
        """Count one event now and return 0, or return the seconds until one is allowed (nothing counted)."""
        now = self._clock()
        with self._lock:
            if len(self._times) == self.count and now - self._times[0] < self.per_s:
                return self._times[0] + self.per_s - now
            self._times.append(now)
            return 0.0
