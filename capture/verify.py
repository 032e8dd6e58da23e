"""Frame verification: which stored frames become shoot images (step ``verifying`` of :mod:`capture.shot`).

A frame on disk is kept when its byte count and SHA-256 are those of the download, it is a complete, decodable
JPEG, PNG or TIFF (:func:`capture.jpeg.image_problem`), its camera is in the rig calibration and its size is the
calibrated one or a whole multiple of it (a full-size frame, read downscaled: :func:`recon.imagefile.working_scale`)
(:func:`frame_problem`); and the kept frames' exposure times measured by the trigger's X-contact feedback must
fit in ``timeouts.max_capture_spread_ms`` (:func:`capture_spread`: the largest set of cameras that fits stays,
the others are named with their offset; which cameras have such times: :mod:`capture.sync`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from capture.calibration import Calibration
from capture.jpeg import image_problem
from recon.imagefile import WorkingSizeError, image_size, working_scale
from recon.shoot import file_digest

__all__ = ["capture_spread", "capture_window", "frame_problem", "raw_problem"]


def frame_problem(path: Path, data: bytes, *, nbytes: int, sha256: str, calibration: Calibration) -> str | None:
    """Why the frame stored at ``path`` (its bytes ``data``; the download had ``nbytes`` bytes with digest
    ``sha256``) cannot be a shoot image, None if it can. Checked in this order, the first problem is the reason."""
    if len(data) != nbytes:
        return f"file is {len(data)} bytes, download was {nbytes}"
    if hashlib.sha256(data).hexdigest() != sha256:
        return "SHA-256 of the stored file differs from the download"
    bad = image_problem(data)
    if bad:
        return bad
    want = calibration.size(path.name)
    if want is None:
        return f"image {path.name} is not in the calibration {calibration.ref}"
    have = image_size(path)
    if have is None:
        return "image size unreadable"
    try:
        working_scale(have, want)
    except WorkingSizeError as exc:
        return f"{exc} ({calibration.ref})"
    return None


def raw_problem(path: Path, *, nbytes: int, sha256: str | None = None) -> str | None:
    """Why the RAW file stored at ``path`` beside a frame is not the one downloaded (None if it is): its byte
    count, and its SHA-256 when ``sha256`` is given (a file this process did not write: the writer already hashed
    the bytes it wrote, and a 25 MB RAW per camera is not read back and hashed a second time for nothing)."""
    try:
        size = path.stat().st_size
    except OSError as exc:
        return f"RAW file {path.name} unreadable: {exc.strerror or exc}"
    if size != nbytes:
        return f"RAW file is {size} bytes, download was {nbytes}"
    if sha256 is not None:
        try:
            _, digest = file_digest(path)
        except OSError as exc:
            return f"RAW file {path.name} unreadable: {exc.strerror or exc}"
        if digest != sha256:
            return "SHA-256 of the stored RAW file differs from the download"
    return None


def capture_window(times: Mapping[str, float], width_s: float) -> set[str]:
    """The largest set of cameras whose capture times fit in ``width_s`` (ties: the window nearest the median)."""
    if not times:
        return set()
    items = sorted(times.items(), key=lambda kv: kv[1])
    t = np.array([v for _, v in items])
    ends = np.searchsorted(t, t + width_s, side="right")
    counts = ends - np.arange(len(t))
    best = np.flatnonzero(counts == counts.max())
    med = float(np.median(t))
    i = int(best[np.argmin(np.abs((t[best] + t[ends[best] - 1]) / 2 - med))])
    return {k for k, _ in items[i : ends[i]]}


def capture_spread(times: Mapping[str, float], limit_ms: float, *, what: str = "captured") -> tuple[dict[str, str], float | None]:
    """``(serial -> why, spread)`` for exposure times ``times`` (epoch s per camera): the cameras outside the
    largest window of ``limit_ms`` (:func:`capture_window`), each with its offset from the kept cameras' median
    (``why`` starts with ``what``), and the spread (ms) of the kept ones (None if there are none)."""
    keep = capture_window(times, limit_ms / 1000.0)
    late: dict[str, str] = {}
    if keep:
        ref_t = float(np.median([times[s] for s in keep]))
        for s in sorted(set(times) - keep):
            late[s] = f"{what} {1000 * (times[s] - ref_t):+.1f} ms from the other cameras' median (spread limit {limit_ms:g} ms)"
    kept_t = [times[s] for s in keep]
    return late, (1000.0 * (max(kept_t) - min(kept_t)) if kept_t else None)
