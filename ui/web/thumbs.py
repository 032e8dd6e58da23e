"""Small JPEG thumbnails of shoot photos for the console's camera grid and image list.

66 full photos (864×1296, ~100 kB–1 MB each) per grid refresh would be tens of MB on the booth's Wi-Fi;
a 216 px wide thumbnail is a few kB. JPEGs are decoded at reduced scale (``IMREAD_REDUCED_COLOR_4``: the
decoder skips most of the work), then resized to the requested width. Thumbnails are kept in a bounded
in-memory LRU keyed by (path, size, mtime), so a photo that is rewritten gets a new thumbnail, and the
shoot folders are never written to.
"""

from __future__ import annotations

import collections
import logging
import threading
from pathlib import Path

import cv2

from recon.imagefile import imread

__all__ = ["ThumbnailCache"]

log = logging.getLogger(__name__)


class ThumbnailCache:
    """``get(path, width)`` → JPEG bytes of at most ``width`` px wide (aspect kept), at most ``max_items`` cached."""

    def __init__(self, *, max_items: int = 512, quality: int = 78) -> None:
        if max_items < 1 or not 1 <= quality <= 100:
            raise ValueError(f"bad thumbnail cache settings: max_items {max_items}, quality {quality}")
        self._max = max_items
        self._quality = quality
        self._lock = threading.Lock()
        self._items: collections.OrderedDict[tuple[str, int, int, int], bytes] = collections.OrderedDict()

    def get(self, path: str | Path, width: int) -> bytes:
        """The thumbnail of the image at ``path``; ``ValueError`` if it is not a readable image."""
        p = Path(path)
        st = p.stat()
        key = (str(p), int(width), st.st_size, st.st_mtime_ns)
        with self._lock:
            hit = self._items.get(key)
            if hit is not None:
                self._items.move_to_end(key)
                return hit
        data = self._make(p, int(width))
        with self._lock:
            self._items[key] = data
            while len(self._items) > self._max:
                self._items.popitem(last=False)
        return data

    def _make(self, p: Path, width: int) -> bytes:
        if width < 16:
            raise ValueError(f"thumbnail width must be >= 16 px, got {width}")
        img = None
        if p.suffix.lower() in (".jpg", ".jpeg"):
            img = imread(p, cv2.IMREAD_REDUCED_COLOR_4)
            if img is not None and img.shape[1] < width:
                img = None  # a small photo: decode it whole
        if img is None:
            img = imread(p, cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"{p.name} is not a readable image")
        h, w = img.shape[:2]
        if w > width:
            img = cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self._quality])
        if not ok:
            raise ValueError(f"cannot encode a thumbnail of {p.name}")
        return buf.tobytes()
