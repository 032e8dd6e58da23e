"""Hair file formats, chosen by extension.

=========================  ==========================================================
``.hair``                  Cem Yuksel's binary hair format (:mod:`hairfit.formats.hair`)
``.data``                  USC-HairSalon (:mod:`hairfit.formats.data`)
``.ply``                   PLY polylines, vertices + edges (:mod:`hairfit.formats.plyhair`)
``.usda`` ``.usdc`` ``.usd``  USD BasisCurves (:mod:`hairfit.formats.usd`)
=========================  ==========================================================
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from hairfit.errors import HairFormatError
from hairfit.formats.data import read_data, write_data
from hairfit.formats.hair import read_hair, write_hair
from hairfit.formats.plyhair import read_ply_strands, write_ply_strands
from hairfit.formats.usd import read_usd, write_usd
from hairfit.strands import StrandSet

__all__ = ["FORMATS", "format_of", "read_strands", "write_strands"]

#: extension -> (name, reader, writer)
FORMATS: dict[str, tuple[str, Callable[[Path], StrandSet], Callable[[Path, StrandSet], None]]] = {
    ".hair": ("Cem Yuksel .hair", read_hair, write_hair),
    ".data": ("USC-HairSalon .data", read_data, write_data),
    ".ply": ("PLY polylines", read_ply_strands, write_ply_strands),
    ".usda": ("USD BasisCurves (text)", read_usd, write_usd),
    ".usdc": ("USD BasisCurves (crate)", read_usd, write_usd),
    ".usd": ("USD BasisCurves (crate)", read_usd, write_usd),
}


def format_of(path: str | Path) -> str:
    """The format name for ``path``'s extension, or :class:`HairFormatError` naming the known ones."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        known = " ".join(FORMATS)
        raise HairFormatError(path, f"unknown hair file extension {suffix or '(none)'!r}; known: {known}")
    return FORMATS[suffix][0]


def read_strands(path: str | Path) -> StrandSet:
    """Read a strand file of any known format."""
    format_of(path)
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    return FORMATS[path.suffix.lower()][1](path)


def write_strands(path: str | Path, strands: StrandSet) -> None:
    """Write ``strands`` in the format given by ``path``'s extension (atomically: temp file, then rename)."""
    format_of(path)
    path = Path(path)
    FORMATS[path.suffix.lower()][2](path, strands)
