"""A small, strict PLY reader and writer (ASCII, binary little- and big-endian).

Elements are returned as ``{element name: {property name: array}}`` in file order. Scalar properties
become 1-D arrays; a list property whose rows all have the same length becomes a 2-D array (the usual
case: triangle faces), otherwise an object array of 1-D arrays. Every malformed input raises
:class:`~hairfit.errors.HairFormatError` naming the file and the problem.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hairfit.errors import HairFormatError

__all__ = ["PlyElement", "read_ply", "write_ply"]

_TYPES: dict[str, str] = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_NAMES: dict[str, str] = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint", "f4": "float",
                          "f8": "double"}  # fmt: skip


@dataclass
class _Prop:
    name: str
    dtype: str  # numpy kind+size, e.g. "f4"
    count_dtype: str | None = None  # set for list properties


@dataclass
class PlyElement:
    """One element to write: ``name``, and its properties in order as ``name -> array``.

    A 1-D array is a scalar property; a 2-D array of shape ``(n, k)`` is written as a list property
    with ``k`` entries per row (count stored as uchar when k < 256).
    """

    name: str
    properties: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def count(self) -> int:
        if not self.properties:
            return 0
        return int(next(iter(self.properties.values())).shape[0])


def _parse_header(path: Path, data: bytes) -> tuple[str, list[tuple[str, int, list[_Prop]]], int, list[str]]:
    if not data.startswith(b"ply"):
        raise HairFormatError(path, "not a PLY file (missing 'ply' signature)")
    end = data.find(b"end_header")
    if end < 0:
        raise HairFormatError(path, "PLY header has no end_header line")
    nl = data.find(b"\n", end)
    body_start = len(data) if nl < 0 else nl + 1
    try:
        lines = data[:end].decode("ascii").splitlines()
    except UnicodeDecodeError as exc:
        raise HairFormatError(path, "PLY header is not ASCII text") from exc
    fmt = None
    comments: list[str] = []
    elements: list[tuple[str, int, list[_Prop]]] = []
    for raw in lines[1:]:
        words = raw.split()
        if not words:
            continue
        key = words[0]
        if key == "format":
            if len(words) < 2 or words[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise HairFormatError(path, f"unsupported PLY format line: {raw.strip()!r}")
            fmt = words[1]
        elif key in ("comment", "obj_info"):
            comments.append(raw.split(maxsplit=1)[1] if len(words) > 1 else "")
        elif key == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise HairFormatError(path, f"bad PLY element line: {raw.strip()!r}")
            elements.append((words[1], int(words[2]), []))
        elif key == "property":
            if not elements:
                raise HairFormatError(path, "PLY property before any element")
            if len(words) == 5 and words[1] == "list":
                if words[2] not in _TYPES or words[3] not in _TYPES:
                    raise HairFormatError(path, f"unknown PLY type in {raw.strip()!r}")
                elements[-1][2].append(_Prop(words[4], _TYPES[words[3]], _TYPES[words[2]]))
            elif len(words) == 3 and words[1] in _TYPES:
                elements[-1][2].append(_Prop(words[2], _TYPES[words[1]]))
            else:
                raise HairFormatError(path, f"bad PLY property line: {raw.strip()!r}")
        else:
            raise HairFormatError(path, f"unknown PLY header line: {raw.strip()!r}")
    if fmt is None:
        raise HairFormatError(path, "PLY header has no format line")
    return fmt, elements, body_start, comments


def read_ply(path: str | Path) -> tuple[dict[str, dict[str, np.ndarray]], list[str]]:
    """Read a PLY file; returns ``(elements, comments)``."""
    path = Path(path)
    data = path.read_bytes()
    fmt, elements, pos, comments = _parse_header(path, data)
    out: dict[str, dict[str, np.ndarray]] = {}
    if fmt == "ascii":
        tokens = data[pos:].split()
        cursor = 0
        for name, count, props in elements:
            out[name], cursor = _read_ascii_element(path, name, count, props, tokens, cursor)
        return out, comments
    order = "<" if fmt == "binary_little_endian" else ">"
    for name, count, props in elements:
        out[name], pos = _read_binary_element(path, name, count, props, data, pos, order)
    if pos != len(data):
        raise HairFormatError(path, f"{len(data) - pos} unexpected bytes after the last PLY element")
    return out, comments


def _read_binary_element(path: Path, name: str, count: int, props: list[_Prop], data: bytes, pos: int, order: str):
    if all(p.count_dtype is None for p in props):
        dt = np.dtype([(p.name, order + p.dtype) for p in props])
        need = dt.itemsize * count
        if pos + need > len(data):
            raise HairFormatError(path, f"truncated: element '{name}' needs {need} bytes, {len(data) - pos} left")
        arr = np.frombuffer(data, dtype=dt, count=count, offset=pos)
        return {p.name: arr[p.name].astype(p.dtype) for p in props}, pos + need
    if count == 0:
        return {p.name: np.zeros((0, 0) if p.count_dtype else 0, p.dtype) for p in props}, pos
    # list properties: assume every row has the same list lengths as the first, verify, else walk rows
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    probe = pos
    for p in props:
        if p.count_dtype is None:
            fields.append((p.name, order + p.dtype))
            probe += np.dtype(p.dtype).itemsize
        else:
            if probe + np.dtype(p.count_dtype).itemsize > len(data):
                raise HairFormatError(path, f"truncated in element '{name}'")
            k = int(np.frombuffer(data, order + p.count_dtype, 1, probe)[0])
            fields.append((p.name + "__n", order + p.count_dtype))
            fields.append((p.name, order + p.dtype, (k,)))
            probe += np.dtype(p.count_dtype).itemsize + k * np.dtype(p.dtype).itemsize
    dt = np.dtype(fields)
    need = dt.itemsize * count
    if pos + need <= len(data):
        arr = np.frombuffer(data, dtype=dt, count=count, offset=pos)
        ok = all((arr[f[0]] == int(arr[f[0]][0])).all() for f in fields if f[0].endswith("__n"))
        if ok:
            return {p.name: arr[p.name].astype(p.dtype) for p in props}, pos + need
    return _read_binary_rows(path, name, count, props, data, pos, order)


def _read_binary_rows(path: Path, name: str, count: int, props: list[_Prop], data: bytes, pos: int, order: str):
    """Variable-length lists: one pass over rows (meshes with mixed polygons; rare and small)."""
    cols: dict[str, list] = {p.name: [] for p in props}
    try:
        for _ in range(count):
            for p in props:
                if p.count_dtype is None:
                    cols[p.name].append(np.frombuffer(data, order + p.dtype, 1, pos)[0])
                    pos += np.dtype(p.dtype).itemsize
                else:
                    k = int(np.frombuffer(data, order + p.count_dtype, 1, pos)[0])
                    pos += np.dtype(p.count_dtype).itemsize
                    cols[p.name].append(np.frombuffer(data, order + p.dtype, k, pos).astype(p.dtype))
                    pos += k * np.dtype(p.dtype).itemsize
    except ValueError as exc:
        raise HairFormatError(path, f"truncated in element '{name}'") from exc
    out = {}
    for p in props:
        if p.count_dtype is None:
            out[p.name] = np.asarray(cols[p.name], dtype=p.dtype)
        else:
            arr = np.empty(count, dtype=object)
            arr[:] = cols[p.name]
            out[p.name] = arr
    return out, pos


def _read_ascii_element(path: Path, name: str, count: int, props: list[_Prop], tokens: list[bytes], cursor: int):
    has_list = any(p.count_dtype for p in props)
    if not has_list:
        n = len(props) * count
        if cursor + n > len(tokens):
            raise HairFormatError(path, f"truncated: element '{name}' needs {n} values, {len(tokens) - cursor} left")
        try:
            block = np.array(tokens[cursor : cursor + n], dtype=np.float64).reshape(count, len(props))
        except ValueError as exc:
            raise HairFormatError(path, f"non-numeric value in element '{name}'") from exc
        return {p.name: block[:, i].astype(p.dtype) for i, p in enumerate(props)}, cursor + n
    cols: dict[str, list] = {p.name: [] for p in props}
    try:
        for _ in range(count):
            for p in props:
                if p.count_dtype is None:
                    cols[p.name].append(float(tokens[cursor]))
                    cursor += 1
                else:
                    k = int(tokens[cursor])
                    cols[p.name].append(np.array(tokens[cursor + 1 : cursor + 1 + k], dtype=np.float64).astype(p.dtype))
                    if len(cols[p.name][-1]) != k:
                        raise IndexError
                    cursor += 1 + k
    except (IndexError, ValueError) as exc:
        raise HairFormatError(path, f"truncated or non-numeric data in element '{name}'") from exc
    out = {}
    for p in props:
        if p.count_dtype is None:
            out[p.name] = np.asarray(cols[p.name]).astype(p.dtype)
        else:
            lens = {len(r) for r in cols[p.name]}
            if len(lens) <= 1:
                k = lens.pop() if lens else 0
                out[p.name] = np.asarray(cols[p.name], dtype=p.dtype).reshape(count, k)
            else:
                arr = np.empty(count, dtype=object)
                arr[:] = cols[p.name]
                out[p.name] = arr
    return out, cursor


def write_ply(path: str | Path, elements: list[PlyElement], *, binary: bool = True, comments: list[str] | None = None) -> None:
    """Write elements to ``path`` (binary little-endian by default)."""
    path = Path(path)
    header = ["ply", "format " + ("binary_little_endian" if binary else "ascii") + " 1.0"]
    header += [f"comment {c}" for c in comments or []]
    blocks: list[bytes] = []
    for el in elements:
        n = el.count
        header.append(f"element {el.name} {n}")
        fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
        arrays = []
        for pname, arr in el.properties.items():
            arr = np.asarray(arr)
            if arr.shape[0] != n:
                raise HairFormatError(path, f"property {pname} of element {el.name} has {arr.shape[0]} rows, expected {n}")
            kind = arr.dtype.str[1:]
            if kind not in _NAMES:
                kind = "f4" if arr.dtype.kind == "f" else "i4"
                arr = arr.astype(kind)
            if arr.ndim == 1:
                header.append(f"property {_NAMES[kind]} {pname}")
                fields.append((pname, "<" + kind))
                arrays.append((pname, arr))
            elif arr.ndim == 2:
                k = arr.shape[1]
                cdt = "u1" if k < 256 else "i4"
                header.append(f"property list {_NAMES[cdt]} {_NAMES[kind]} {pname}")
                fields.append((pname + "__n", "<" + cdt))
                fields.append((pname, "<" + kind, (k,)))
                arrays.append((pname + "__n", np.full(n, k, dtype=cdt)))
                arrays.append((pname, arr))
            else:
                raise HairFormatError(path, f"property {pname} must be 1-D or 2-D")
        rec = np.empty(n, dtype=np.dtype(fields))
        for fname, arr in arrays:
            rec[fname] = arr
        if binary:
            blocks.append(rec.tobytes())
        else:
            blocks.append(_ascii_rows(rec, fields))
    header.append("end_header")
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        for b in blocks:
            fh.write(b)
    tmp.replace(path)


def _ascii_rows(rec: np.ndarray, fields: list) -> bytes:
    cols = []
    for f in fields:
        a = rec[f[0]]
        a = a.reshape(a.shape[0], -1)
        if a.dtype.kind == "f":
            cols.append(np.char.mod("%.9g", a))
        else:
            cols.append(a.astype(str))
    if not cols or rec.shape[0] == 0:
        return b""
    table = np.concatenate(cols, axis=1)
    return ("\n".join(" ".join(row) for row in table) + "\n").encode("ascii")
