"""Pydantic's validation errors as rig-config problems: one line each, ``key.path[3].name: what is wrong``.

The checks of :mod:`rig.config.validators` word their own message; the errors pydantic raises itself (a
missing field, an unknown key, a section that is not a table) are worded here in the same style. An unknown
key gets a suggestion when it looks like a typo of a key the table has (``pulse_sm`` -> ``pulse_ms``).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import re
import types
import typing
from collections.abc import Sequence
from typing import Any

from pydantic import BaseModel, ValidationError

from rig.config.validators import PROBLEM, show

__all__ = ["key_path", "problem_lines"]


#: A TOML bare key (written as it is in a key path).
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def key_path(loc: Sequence[str | int]) -> str:
    """``("camera", 3, "serial")`` -> ``camera[3].serial`` (an integer is an array index, a string a key; a
    key that is not a TOML bare key is written quoted, with TOML's escapes, so a problem stays one line)."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            name = str(part)
            if not _BARE_KEY.fullmatch(name):
                name = json.dumps(name)  # TOML basic-string escapes: quotes, backslashes, control characters
            out += f".{name}" if out else name
    return out


def _inner(annotation: Any, index: bool) -> Any:
    """The model type behind a field annotation (``X | None`` -> X; with ``index``: ``tuple[X, ...]`` -> X)."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        models = [a for a in typing.get_args(annotation) if a is not type(None)]
        return _inner(models[0], index) if len(models) == 1 else None
    if index and origin in (tuple, list):
        return typing.get_args(annotation)[0]
    return annotation


def _table_keys(root: type[BaseModel], loc: Sequence[str | int]) -> list[str]:
    """The keys the table at ``loc`` below ``root`` declares (``[]`` if ``loc`` is not a model's table)."""
    t: Any = root
    for part in loc:
        t = _inner(t, isinstance(part, int))
        if isinstance(part, int):
            continue
        if not (isinstance(t, type) and issubclass(t, BaseModel) and part in t.model_fields):
            return []
        t = t.model_fields[part].annotation
    t = _inner(t, False)
    if isinstance(t, type) and issubclass(t, BaseModel):
        return sorted(t.model_fields)
    if isinstance(t, type) and dataclasses.is_dataclass(t):  # CameraSettings
        return sorted(f.name for f in dataclasses.fields(t))
    return []


def _message(err: Any, root: type[BaseModel]) -> str:
    kind, value = err["type"], err.get("input")
    if kind == PROBLEM:
        return str(err["msg"])
    if kind == "missing":
        return "missing (required)"
    if kind == "extra_forbidden":
        near = difflib.get_close_matches(str(err["loc"][-1]), _table_keys(root, err["loc"][:-1]), n=1, cutoff=0.6)
        return "unknown key" + (f" (did you mean {near[0]!r}?)" if near else "")
    if kind in ("model_type", "model_attributes_type", "dict_type", "dataclass_type"):
        return f"must be a table, got {show(value)}"
    if kind in ("tuple_type", "list_type", "iterable_type"):
        return f"must be an array, got {show(value)}"
    return f"{err['msg'][:1].lower()}{err['msg'][1:]}, got {show(value)}"


def problem_lines(error: ValidationError, root: type[BaseModel]) -> list[str]:
    """Every error of ``error`` (raised validating ``root``) as one ``key.path: message`` line."""
    out = []
    for err in error.errors(include_url=False):
        path = key_path(err["loc"])
        msg = _message(err, root)
        out.append(f"{path}: {msg}" if path else msg)
    return out
