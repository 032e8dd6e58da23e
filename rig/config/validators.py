"""The field types of the rig configuration: each one checks a value and words what is wrong with it.

A TOML file and a config built in code are held to the same rules, so every check here is strict about
types (``1`` is not ``true``, ``"5"`` is not ``5``) and says, in one phrase, what the value must be and what
it got (``must be in (0, 1000], got 0``). Each type is an ``Annotated`` marker that pydantic runs in place of
its own type validation (``Annotated[float, Number(0, 1000, lo_open=True)]``); a failure is a
:class:`pydantic_core.PydanticCustomError` of type :data:`PROBLEM` whose message is the phrase, so
:mod:`rig.config.problems` only has to put the key path in front of it.

Paths: inside a TOML file (validation context ``{"base_dir": ...}``, see :mod:`rig.config.reading`) a
relative path is resolved against the file's folder and ``~`` is expanded; in code a path is taken as given.
"""

from __future__ import annotations

import ipaddress
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import GetCoreSchemaHandler, ValidationError, ValidationInfo
from pydantic_core import InitErrorDetails, PydanticCustomError, core_schema

from rig.secrets import is_secret_hash

__all__ = [
    "PROBLEM",
    "ChannelMap",
    "ConfigPath",
    "Flag",
    "Integer",
    "LineRef",
    "Names",
    "Networks",
    "Number",
    "SecretHash",
    "Text",
    "line_ref",
    "problem",
    "raise_problems",
    "show",
    "type_word",
]

#: the pydantic error type of every problem a rig-config check words itself
PROBLEM = "rig_config"


def problem(message: str) -> PydanticCustomError:
    """A check's failure: ``message`` is the whole phrase (never a format template: it may quote user input)."""
    return PydanticCustomError(PROBLEM, "{problem}", {"problem": message})


def raise_problems(title: str, problems: list[tuple[tuple[str | int, ...], str]]) -> None:
    """Raise every ``(key path below here, message)`` at once (pydantic prefixes the path of the field or model)."""
    if problems:
        raise ValidationError.from_exception_data(
            title, [InitErrorDetails(type=problem(msg), loc=loc, input=None) for loc, msg in problems])


def type_word(v: Any) -> str:
    """The TOML word for the type of ``v`` (``integer``, ``table`` ...)."""
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, int):
        return "integer"
    if isinstance(v, float):
        return "float"
    if isinstance(v, str):
        return "string"
    if isinstance(v, list | tuple):
        return "array"
    if isinstance(v, dict):
        return "table"
    return type(v).__name__


def show(v: Any) -> str:
    """``v`` for a message: its type word and its (shortened) repr, ``string 'fast'``."""
    r = repr(v)
    return f"{type_word(v)} {r if len(r) <= 40 else r[:37] + '...'}"


class _Check:
    """Base of the markers: pydantic validates the field with :meth:`check` alone (a plain validator)."""

    def check(self, v: Any, info: ValidationInfo) -> Any:
        raise NotImplementedError

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler) -> core_schema.CoreSchema:
        return core_schema.with_info_plain_validator_function(self.check)


def _num(x: float) -> str:
    r = f"{x:g}" if isinstance(x, float) else str(x)
    return r if len(r) <= 40 else r[:37] + "..."


@dataclass(frozen=True)
class _Range:
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def words(self) -> str:
        """``in (0, 1000]``, ``>= 0``, ``< 5``."""
        lo, hi = self.lo, self.hi
        if lo is not None and hi is not None:
            return f"in {'(' if self.lo_open else '['}{_num(lo)}, {_num(hi)}{')' if self.hi_open else ']'}"
        if lo is not None:
            return f"{'>' if self.lo_open else '>='} {_num(lo)}"
        assert hi is not None
        return f"{'<' if self.hi_open else '<='} {_num(hi)}"

    def problem(self, v: float) -> str | None:
        lo, hi = self.lo, self.hi
        low = lo is not None and (v <= lo if self.lo_open else v < lo)
        high = hi is not None and (v >= hi if self.hi_open else v > hi)
        if low or high:
            return f"must be {self.words()}, got {_num(v)}"
        return None


@dataclass(frozen=True)
class Number(_Range, _Check):
    """A finite number (an integer is taken as a float) in ``[lo, hi]`` (``lo_open``/``hi_open``: open ends)."""

    def check(self, v: Any, info: ValidationInfo) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise problem(f"must be a number, got {show(v)}")
        if isinstance(v, float) and not math.isfinite(v):
            raise problem(f"must be a finite number, got {v}")
        why = self.problem(v)  # an integer is compared as it is: it may be too large for a float
        if why:
            raise problem(why)
        try:
            return float(v)
        except OverflowError:
            raise problem(f"must be a finite number, got {_num(v)}") from None


@dataclass(frozen=True)
class Integer(_Range, _Check):
    """An integer (never a boolean) in ``[lo, hi]``."""

    def check(self, v: Any, info: ValidationInfo) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise problem(f"must be an integer, got {show(v)}")
        why = self.problem(v)
        if why:
            raise problem(why)
        return v


_LINE_REF = re.compile(r"^(?P<chip>[^:\s]+):(?P<offset>\d{1,5})$")


@dataclass(frozen=True)
class LineRef(_Check):
    """A GPIO line: an offset (an integer, on the section's own chip) or ``"CHIP:OFFSET"`` on another chip
    (``"gpiochip1:12"`` or ``"/dev/gpiochip1:12"``). Kept as the integer, or as ``"/dev/CHIP:OFFSET"``."""

    def check(self, v: Any, info: ValidationInfo) -> int | str:
        if isinstance(v, str):
            m = _LINE_REF.match(v.strip())
            if m is None:
                raise problem(f'must be a line offset or "CHIP:OFFSET" (e.g. "gpiochip1:12"), got {v!r}')
            offset = int(m.group("offset"))
            if offset > 65535:
                raise problem(f"line offset must be in [0, 65535], got {offset}")
            chip = m.group("chip")
            return f"{chip if chip.startswith('/') else '/dev/' + chip}:{offset}"
        return Integer(0, 65535).check(v, info)


def line_ref(value: int | str, chip: str) -> tuple[str, int]:
    """``(chip, offset)`` of a :class:`LineRef` value, an integer offset being on ``chip``."""
    if isinstance(value, str):
        chip_part, _, off = value.rpartition(":")
        return chip_part, int(off)
    return chip, int(value)


@dataclass(frozen=True)
class Flag(_Check):
    """``true`` or ``false`` (never ``0``/``1``)."""

    def check(self, v: Any, info: ValidationInfo) -> bool:
        if not isinstance(v, bool):
            raise problem(f"must be true or false, got {show(v)}")
        return v


@dataclass(frozen=True)
class Text(_Check):
    """A non-blank string, one of ``choices`` if given, matching ``pattern`` (described by ``what``) if given."""

    choices: tuple[str, ...] | None = None
    pattern: re.Pattern[str] | None = None
    what: str = ""

    def check(self, v: Any, info: ValidationInfo) -> str:
        if not isinstance(v, str):
            raise problem(f"must be a string, got {show(v)}")
        if not v.strip():
            raise problem("must not be empty")
        if self.choices is not None and v not in self.choices:
            raise problem(f"must be one of {', '.join(repr(c) for c in self.choices)}, got {v!r}")
        if self.pattern is not None and not self.pattern.match(v):
            raise problem(f"must be {self.what}, got {v!r}")
        return v


@dataclass(frozen=True)
class SecretHash(_Check):
    """A scrypt hash from :func:`rig.secrets.hash_secret`; the value is never echoed (it may be a plain secret)."""

    def check(self, v: Any, info: ValidationInfo) -> str:
        if not isinstance(v, str):
            raise problem(f"must be a string, got {type_word(v)}")
        if not is_secret_hash(v):
            raise problem("must be a scrypt hash (scrypt$n$r$p$salt$hash from `rig.secrets.hash_secret`), "
                          "never the plain secret")
        return v


@dataclass(frozen=True)
class ConfigPath(_Check):
    """A path: a :class:`~pathlib.Path` or a non-blank string (in a file: ``~`` expanded, relative to its folder)."""

    def check(self, v: Any, info: ValidationInfo) -> Path:
        if isinstance(v, str) and not v.strip():
            raise problem("must not be empty")
        if isinstance(v, Path):
            return v
        if not isinstance(v, str):
            raise problem(f"must be a path string, got {show(v)}")
        context = info.context if isinstance(info.context, Mapping) else None
        if context is None or "base_dir" not in context:
            return Path(v)
        p = Path(v).expanduser()
        base = context["base_dir"]
        return base / p if base is not None and not p.is_absolute() else p


@dataclass(frozen=True)
class Names(_Check):
    """A non-empty array of distinct non-blank strings (kept as a tuple)."""

    def check(self, v: Any, info: ValidationInfo) -> tuple[str, ...]:
        if not isinstance(v, tuple | list):
            raise problem(f"must be an array of strings, got {show(v)}")
        name = info.field_name or "value"
        out: list[tuple[tuple[str | int, ...], str]] = []
        if not v:
            out.append(((), "must not be empty"))
        seen: dict[str, int] = {}
        text = Text()
        for i, x in enumerate(v):
            try:
                text.check(x, info)
            except PydanticCustomError as e:
                out.append(((i,), e.message()))
                continue
            if x in seen:
                out.append(((i,), f"duplicate of {name}[{seen[x]}]"))
            else:
                seen[x] = i
        raise_problems(name, out)
        return tuple(v)


@dataclass(frozen=True)
class Networks(_Check):
    """An array of IP addresses or CIDR networks (``"10.0.0.5"``, ``"10.0.0.0/8"``, ``"::1"``), possibly empty,
    kept as a tuple of their canonical network strings (``"10.0.0.5/32"``)."""

    def check(self, v: Any, info: ValidationInfo) -> tuple[str, ...]:
        if not isinstance(v, tuple | list):
            raise problem(f"must be an array of addresses or networks, got {show(v)}")
        out: list[str] = []
        problems: list[tuple[tuple[str | int, ...], str]] = []
        for i, x in enumerate(v):
            try:
                if not isinstance(x, str):
                    raise ValueError
                out.append(str(ipaddress.ip_network(x.strip(), strict=False)))
            except ValueError:
                problems.append(((i,), f"must be an IP address or network (like 10.0.0.5 or 10.0.0.0/8), got {show(x)}"))
        raise_problems(info.field_name or "networks", problems)
        return tuple(out)


_CHANNEL_KEY = re.compile(r"\d{1,6}")


@dataclass(frozen=True)
class ChannelMap(_Check):
    """A table ``channel = value``: channels are integers >= 0 (in TOML, quoted: ``"7" = 0.5``), each value
    checked by ``value`` (an :class:`Integer` or :class:`Number`)."""

    value: Integer | Number | LineRef

    def check(self, v: Any, info: ValidationInfo) -> dict[int, Any]:
        if not isinstance(v, Mapping):
            raise problem(f"must be a table of channel = value, got {show(v)}")
        out: dict[int, Any] = {}
        problems: list[tuple[tuple[str | int, ...], str]] = []
        check: Callable[[Any, ValidationInfo], Any] = self.value.check
        for k, x in v.items():
            if isinstance(k, str) and _CHANNEL_KEY.fullmatch(k):
                ch = int(k)
            elif isinstance(k, int) and not isinstance(k, bool) and k >= 0:
                ch = k
            else:
                problems.append(((str(k),), "key must be a channel number (an integer >= 0)"))
                continue
            try:
                out[ch] = check(x, info)
            except PydanticCustomError as e:
                problems.append(((str(k),), e.message()))
        raise_problems(info.field_name or "channels", problems)
        return out
