"""Changing one setting in a rig configuration file while keeping the rest of it as the technician wrote it.

Only :func:`with_channel_delays` so far (``hairbooth rig test-trigger --measure-lag --write-delays``): the
file's comments, order and other keys stay; the old ``trigger.channel_delays_ms`` (a
``[trigger.channel_delays_ms]`` table, or an inline ``channel_delays_ms = {...}`` or dotted
``channel_delays_ms.N = ...`` key under ``[trigger]``) is removed and a ``[trigger.channel_delays_ms]`` table
is written right after the ``[trigger]`` table's own keys. The result is parsed with the full schema
(:func:`rig.config.parse_rig_config`) before it is returned, so a file is never left unreadable.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

from rig.config.reading import parse_rig_config
from rig.errors import ConfigError

__all__ = ["with_channel_delays", "write_channel_delays"]

_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")


def _table(line: str) -> str | None:
    m = _HEADER.match(line)
    return None if m is None else m.group(1).replace('"', "").replace(" ", "")


def with_channel_delays(text: str, delays_ms: Mapping[int, float], *, source: str = "<string>",
                        base_dir: Path | None = None) -> str:
    """``text`` (a rig config file) with ``trigger.channel_delays_ms`` set to ``delays_ms`` (channel -> ms)."""
    lines = text.splitlines()
    out: list[str] = []
    table: str | None = None
    trigger_at: int | None = None
    for line in lines:
        name = _table(line)
        if name is not None:
            table = name
            if name == "trigger":
                out.append(line)
                trigger_at = len(out)
                continue
            if name == "trigger.channel_delays_ms":
                continue
        elif table == "trigger.channel_delays_ms":
            continue  # a key of the old table
        elif table == "trigger" and re.match(r"^\s*channel_delays_ms\s*[.=]", line):
            continue
        out.append(line)
    if trigger_at is None:
        out += ["", "[trigger]"]
        trigger_at = len(out)
    end = trigger_at
    while end < len(out) and _table(out[end]) is None:
        end += 1
    while end > trigger_at and not out[end - 1].strip():  # keep the blank line before the next table
        end -= 1
    block = ["", "[trigger.channel_delays_ms]           # channel -> extra release delay, ms (test-trigger --write-delays)"]
    block += [f'"{int(c)}" = {float(d):g}' for c, d in sorted(delays_ms.items())]
    new = [*out[:end], *block, *out[end:]]
    result = "\n".join(new) + ("\n" if text.endswith("\n") or not text else "")
    parse_rig_config(result, source=source, base_dir=base_dir)  # raises ConfigError: never write a broken file
    return result


def write_channel_delays(path: str | Path, delays_ms: Mapping[int, float]) -> None:
    """Set ``trigger.channel_delays_ms`` in the config file ``path`` (atomically: temp file, rename)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), [f"cannot read: {exc.strerror or exc}"]) from None
    new = with_channel_delays(text, delays_ms, source=str(path), base_dir=path.parent)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(new, encoding="utf-8")
    tmp.replace(path)
