"""USC-HairSalon ``.data``: little-endian i32 strand count, then per strand i32 point count and that many
float32 ``x y z``. HairSalon's files hold one-point strands for scalp samples without hair; they are kept.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hairfit.errors import HairFormatError, StrandError
from hairfit.formats.groom import ExportFrame
from hairfit.strands import StrandSet

__all__ = ["read_data", "write_data"]


def write_data(path: str | Path, strands: StrandSet, *, frame: ExportFrame | None = None) -> None:
    """Write ``strands`` (mm, project frame) in ``frame``'s units and axes; ``.data`` has nowhere to record them."""
    path = Path(path)
    strands = (frame or ExportFrame()).strands(strands)
    n = strands.n_strands
    counts = strands.counts
    # one record per strand: [count, x0 y0 z0, ...]; build the whole file as one int32/float32 buffer
    buf = np.empty(1 + n + 3 * strands.n_points, dtype="<i4")
    buf[0] = n
    rec_start = 1 + np.arange(n) + 3 * strands.offsets[:-1]
    buf[rec_start] = counts
    mask = np.ones(buf.size, dtype=bool)
    mask[0] = False
    mask[rec_start] = False
    buf[mask] = strands.points.astype("<f4").reshape(-1).view("<i4")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.tobytes())
    tmp.replace(path)


def read_data(path: str | Path) -> StrandSet:
    path = Path(path)
    raw = path.read_bytes()
    if len(raw) < 4 or len(raw) % 4:
        raise HairFormatError(path, f"truncated: {len(raw)} bytes is not a whole number of 4-byte values")
    words = np.frombuffer(raw, dtype="<i4")
    n = int(words[0])
    if n < 0:
        raise HairFormatError(path, f"negative strand count {n}")
    # Record i is 1 + 3*count[i] words long and only the first record's position is known, so the
    # count words are found by hopping record to record: a loop over strands (not points).
    counts = np.empty(n, dtype=np.int64)
    pos, i = 1, 0
    while i < n:
        if pos >= words.size:
            raise HairFormatError(path, f"truncated: strand {i} of {n} is missing")
        c = int(words[pos])
        if c < 0 or pos + 1 + 3 * c > words.size:
            raise HairFormatError(path, f"strand {i} claims {c} points but the file ends first (counts do not add up)")
        counts[i] = c
        pos += 1 + 3 * c
        i += 1
    if pos != words.size:
        raise HairFormatError(path, f"{4 * (words.size - pos)} unexpected bytes after strand {n} (counts do not add up)")
    if (counts == 0).any():
        raise HairFormatError(path, f"strand {int(np.flatnonzero(counts == 0)[0])} has no points")
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    rec_start = 1 + np.arange(n) + 3 * offsets[:-1]
    mask = np.ones(words.size, dtype=bool)
    mask[0] = False
    mask[rec_start] = False
    points = words[mask].view("<f4").reshape(-1, 3)
    try:
        return StrandSet(points, offsets)
    except StrandError as exc:
        raise HairFormatError(path, str(exc)) from exc
