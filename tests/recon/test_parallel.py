"""The per-view thread pool: results in order, and cv2 single-threaded only while a multi-thread pool runs."""

from __future__ import annotations

import cv2
import pytest

from recon.parallel import map_threads, one_cv2_thread_per_worker


def test_results_keep_their_order_and_cv2_threads_are_restored() -> None:
    before = cv2.getNumThreads()
    seen: list[int] = []
    assert map_threads(lambda x: (seen.append(cv2.getNumThreads()), x * x)[1], range(6), workers=2) == [0, 1, 4, 9, 16, 25]
    assert set(seen) == {1} and cv2.getNumThreads() == before
    with one_cv2_thread_per_worker(1):  # a single worker leaves cv2's own threads alone
        assert cv2.getNumThreads() == before


def test_an_error_in_one_item_restores_cv2_threads() -> None:
    before = cv2.getNumThreads()

    def boom(x: int) -> int:
        raise ValueError(f"item {x}")

    with pytest.raises(ValueError, match="item 0"):
        map_threads(boom, [0], workers=2)
    assert cv2.getNumThreads() == before
