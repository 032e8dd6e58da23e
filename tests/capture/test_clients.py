"""The client address (socket peer; X-Forwarded-For only through trusted proxies) and the per-address limiter."""

from __future__ import annotations

import pytest

from capture.clients import FailureLimiter, RateLimit, client_address, parse_networks


def _scope(peer: str | None, *forwarded: str) -> dict:
    return {"type": "http", "client": None if peer is None else (peer, 5000),
            "headers": [(b"x-forwarded-for", f.encode()) for f in forwarded]}


def test_the_peer_is_the_client_unless_it_is_a_trusted_proxy() -> None:
    assert client_address(_scope("127.0.0.1", "203.0.113.9")) == "127.0.0.1"
    assert client_address(_scope("::ffff:10.1.2.3")) == "10.1.2.3"
    assert client_address(_scope(None)) == "unknown"
    proxies = parse_networks(["127.0.0.1", "10.0.0.0/8"])
    assert client_address(_scope("127.0.0.1", "203.0.113.9"), proxies) == "203.0.113.9"
    assert client_address(_scope("127.0.0.1"), proxies) == "127.0.0.1"  # no header: the proxy itself
    # walked from the right past every trusted hop; what the client wrote left of that is ignored
    assert client_address(_scope("127.0.0.1", "1.1.1.1, 203.0.113.9, 10.2.3.4"), proxies) == "203.0.113.9"
    assert client_address(_scope("127.0.0.1", "1.1.1.1", "203.0.113.9"), proxies) == "203.0.113.9"  # two headers
    assert client_address(_scope("127.0.0.1", "10.0.0.1, 10.0.0.2"), proxies) == "10.0.0.1"  # only proxies
    assert client_address(_scope("127.0.0.1", "junk"), proxies) == "127.0.0.1"
    assert client_address(_scope("127.0.0.1", "[2001:db8::1]:443"), proxies) == "2001:db8::1"
    assert client_address(_scope("192.0.2.1", "203.0.113.9"), proxies) == "192.0.2.1"  # an untrusted peer
    with pytest.raises(ValueError, match=r"'10\.0\.0\.300' is not an IP address"):
        parse_networks(["10.0.0.300"])


def test_failures_lock_out_that_address_only_double_and_clear() -> None:
    now = [1000.0]
    lim = FailureLimiter(max_failures=2, window_s=60.0, lockout_s=10.0, max_lockout_s=35.0, clock=lambda: now[0])
    assert lim.wait_s("a") == 0.0
    lim.failure("a")
    assert lim.wait_s("a") == 0.0
    lim.failure("a")
    assert lim.wait_s("a") == pytest.approx(10.0) and lim.wait_s("b") == 0.0
    now[0] += 10.5
    assert lim.wait_s("a") == 0.0
    lim.failure("a")  # one more after the lockout: twice as long
    assert lim.wait_s("a") == pytest.approx(20.0)
    lim.failure("a")
    lim.failure("a")
    assert lim.wait_s("a") == pytest.approx(35.0)  # capped
    lim.success("a")
    assert lim.wait_s("a") == 0.0
    # many addresses guessing together lock out nobody else
    for k in range(100):
        lim.failure(f"10.0.0.{k}")
        lim.failure(f"10.0.0.{k}")
    assert lim.wait_s("10.0.0.200") == 0.0 and lim.wait_s("10.0.0.5") > 0


def test_a_lockout_longer_than_the_window_is_not_reset_by_waiting_out_the_window() -> None:
    now = [0.0]
    lim = FailureLimiter(max_failures=1, window_s=10.0, lockout_s=100.0, max_lockout_s=100.0, clock=lambda: now[0])
    lim.failure("a")
    now[0] = 50.0
    assert lim.wait_s("a") == pytest.approx(50.0)
    now[0] = 101.0
    assert lim.wait_s("a") == 0.0 and len(lim) == 0


def test_ipv6_counts_by_its_64_and_memory_stays_bounded_under_rotating_addresses() -> None:
    now = [0.0]
    lim = FailureLimiter(max_failures=1, max_clients=50, clock=lambda: now[0])
    lim.failure("2001:db8:1:2::1")
    assert lim.wait_s("2001:db8:1:2:ffff::9") > 0 and lim.wait_s("2001:db8:1:3::1") == 0.0
    for k in range(10_000):
        lim.failure(f"10.{k // 65536}.{k // 256 % 256}.{k % 256}")
    assert len(lim) == 50
    assert lim.wait_s("10.0.39.15") > 0  # the most recent are remembered, the oldest dropped
    now[0] += 10_000.0
    lim.failure("192.0.2.1")  # long after: every stale address is forgotten
    assert len(lim) == 1


def test_bad_limits_are_refused() -> None:
    with pytest.raises(ValueError):
        FailureLimiter(max_failures=0)
    with pytest.raises(ValueError):
        FailureLimiter(lockout_s=10.0, max_lockout_s=5.0)


def test_a_rate_limit_allows_count_events_in_any_window() -> None:
    now = [0.0]
    rate = RateLimit(3, 60.0, clock=lambda: now[0])
    for t in (0.0, 5.0, 10.0):
        now[0] = t
        assert rate.take() == 0.0
    now[0] = 20.0
    assert rate.take() == pytest.approx(40.0)  # refused, and not counted
    now[0] = 60.0
    assert rate.take() == 0.0  # the first has left the window
    assert rate.take() == pytest.approx(5.0)  # the second leaves it at 65
    with pytest.raises(ValueError):
        RateLimit(0, 60.0)
