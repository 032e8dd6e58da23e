"""Hair file formats, chosen by extension.

=========================  ==========================================================
``.hair``                  Cem Yuksel's binary hair format (:mod:`hairfit.formats.hair`)
``.data``                  USC-HairSalon (:mod:`hairfit.formats.data`)
``.ply``                   PLY polylines, vertices + edges (:mod:`hairfit.formats.plyhair`)
``.usda`` ``.usdc`` ``.usd``  USD groom: BasisCurves, guides, scalp Mesh (:mod:`hairfit.formats.usd`)
``.abc``                   Alembic groom with Unreal's groom attributes (:mod:`hairfit.formats.abc`)
=========================  ==========================================================

:func:`write_groom` writes a :class:`~hairfit.formats.groom.Groom` (strands with scalp, root UVs, colour and
guides) in any of them; the raw formats keep the strands only. Every writer takes an
:class:`~hairfit.formats.groom.ExportFrame` (units, up axis); readers return mm in the project frame.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from hairfit.errors import HairFormatError
from hairfit.formats.abc import DEFAULT_FRAME as ABC_FRAME
from hairfit.formats.abc import read_abc, write_abc
from hairfit.formats.data import read_data, write_data
from hairfit.formats.groom import ExportFrame, Groom, bind_groom
from hairfit.formats.hair import read_hair, write_hair
from hairfit.formats.plyhair import read_ply_strands, write_ply_strands
from hairfit.formats.usd import read_usd, write_usd
from hairfit.strands import StrandSet

__all__ = ["FORMATS", "ExportFrame", "Groom", "bind_groom", "default_frame", "format_of", "read_strands",
           "write_groom", "write_strands"]

Writer = Callable[[Path, Groom, ExportFrame], None]

#: extension -> (name, reader, writer)
FORMATS: dict[str, tuple[str, Callable[[Path], StrandSet], Writer]] = {
    ".hair": ("Cem Yuksel .hair", read_hair, lambda p, g, f: write_hair(p, g.strands, frame=f)),
    ".data": ("USC-HairSalon .data", read_data, lambda p, g, f: write_data(p, g.strands, frame=f)),
    ".ply": ("PLY polylines", read_ply_strands, lambda p, g, f: write_ply_strands(p, g.strands, frame=f)),
    ".usda": ("USD groom (text)", read_usd, write_usd),
    ".usdc": ("USD groom (crate)", read_usd, write_usd),
    ".usd": ("USD groom (crate)", read_usd, write_usd),
    ".abc": ("Alembic groom", read_abc, write_abc),
}


def format_of(path: str | Path) -> str:
    """The format name for ``path``'s extension, or :class:`HairFormatError` naming the known ones."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        known = " ".join(FORMATS)
        raise HairFormatError(path, f"unknown hair file extension {suffix or '(none)'!r}; known: {known}")
    return FORMATS[suffix][0]


def default_frame(path: str | Path) -> ExportFrame:
    """The units and axes a format is written in unless told: metres, +y up for Alembic, else mm, +y up."""
    return ABC_FRAME if Path(path).suffix.lower() == ".abc" else ExportFrame()


def read_strands(path: str | Path) -> StrandSet:
    """Read a strand file of any known format (mm, project frame)."""
    format_of(path)
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    return FORMATS[path.suffix.lower()][1](path)


def write_groom(path: str | Path, groom: Groom, *, units: str | None = None, up: str | None = None) -> None:
    """Write ``groom`` in the format given by ``path``'s extension (atomically: temp file, then rename), in
    ``units`` (mm, cm, m) and with ``up`` (y, z) where given, else the format's :func:`default_frame`."""
    format_of(path)
    path = Path(path)
    base = default_frame(path)
    frame = ExportFrame(units or base.units, up or base.up)
    FORMATS[path.suffix.lower()][2](path, groom, frame)


def write_strands(path: str | Path, strands: StrandSet, *, units: str | None = None, up: str | None = None) -> None:
    """Write bare ``strands`` (no scalp) like :func:`write_groom`."""
    write_groom(path, Groom(strands), units=units, up=up)
