"""Reading the rig configuration file: TOML (stdlib ``tomllib``) -> :class:`~rig.config.model.RigConfig`.

All problems of a file are collected and raised together as one :class:`rig.errors.ConfigError`, each one
line naming its key path (``trigger.pulse_ms: must be in (0, 1000], got 0``, ``camera[3].serial: duplicate
of camera[0]``), so a technician fixes the file in one pass. ``configs/example-rig.toml`` shows every key
with its unit and default.

Layout (units are in the key names: ``_ms``, ``_s``, ``_mb_per_s``)::

    rig_id = "booth-a"                       # required
    [store]      path (required), calibration, group
    [api]        host, port, booth_token_hash, console_token_hash, console_password_hash, booth_shots_per_minute,
                 pairing_code_s, booth_session_days, max_paired_booths, trusted_proxies
    [pipeline]   max_queued_jobs
    [timeouts]   camera_open_s, frame_s, download_s, trigger_ack_ms, max_capture_spread_ms, clock_tolerance_s, shot_s, reconnect_s
    [trigger]    backend ("gpiod" | "esper" | "usb" | "ch340"), simulated, pulse_ms, focus_lead_ms
      [trigger.channel_delays_ms]  "7" = 0.5            # channel -> extra delay, ms
      [trigger.gpiod]  chip, consumer, active_low, feedback_chip, [focus_lines], [release_lines], [feedback_lines]
      [trigger.esper]  ports, channels_per_box, baud, ack_timeout_ms
      [trigger.usb]    vendor_id, product_id, serials, channels_per_board
      [trigger.ch340]  ports, channels_per_board, baud          # stock CH340 relay boards (A0 ch state sum frames)
      [trigger.feedback]  chip, timeout_ms, consumer, [lines]   # X-contact inputs for esper / usb / ch340
    [cameras]    backend ("gphoto2" | "aravis" | "replay"), max_downloads_per_bus, keepalive_s, delete_after_download,
                 hotplug_poll_s
      [cameras.settings]  iso, aperture, shutter, capture_target, image_format, white_balance, picture_style,
                          focus_mode, drive_mode, image_quality, mirror_lockup
      [cameras.replay]    shoot_dir, shutter_lag_ms, shutter_jitter_ms, body_lag_spread_ms, processing_s,
                          processing_jitter_s, event_slot_s, clock_offset_max_s, clock_drift_ppm, bus_mb_per_s, seed
    [[camera]]   serial, position, bus, trigger_channel   # one per camera (required, at least one)

What a file adds to the model: relative paths are resolved against ``base_dir`` (:func:`load_rig_config`:
the file's folder); ``trigger.esper.ack_timeout_ms`` defaults to ``timeouts.trigger_ack_ms``; a replay
backend without ``[cameras.replay]`` gets its defaults. The cross-section checks run even when some
section has problems, on whatever could be read, so one pass reports as much as possible.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field, ValidationError

from rig.config.model import (
    ApiConfig,
    CameraEntry,
    CamerasConfig,
    GroupName,
    NodeEntry,
    PathValue,
    PipelineConfig,
    RigConfig,
    RigId,
    Section,
    TimeoutsConfig,
    TriggerConfig,
    node_problems,
    rig_problems,
)
from rig.config.problems import key_path, problem_lines
from rig.config.validators import show
from rig.errors import ConfigError

__all__ = ["MAX_NESTING", "check_rig_config", "load_rig_config", "nested_deeper_than", "parse_rig_config"]

MAX_NESTING = 64
"""How deep arrays and tables may nest in a rig file (a real one nests 4 deep). Bounded because the TOML
parser and the validation after it recurse: a file nested thousands deep would otherwise end ``rig check``
or the daemon with a RecursionError instead of naming the file. (``recon.shoot`` bounds manifests the same
way; the layering keeps ``rig`` from sharing code with it.)"""


def nested_deeper_than(value: Any, limit: int) -> bool:
    """Whether lists and dicts nest more than ``limit`` levels deep in ``value`` (walked without recursion)."""
    stack: list[tuple[Any, int]] = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else None
        if children is None:
            continue
        if depth > limit:
            return True
        stack.extend((child, depth + 1) for child in children)
    return False


class _Store(Section):
    """``[store]``."""

    path: PathValue
    """Where shoots are stored (one folder per shoot)."""
    calibration: PathValue | None = None
    """The COLMAP model of the rig (``None``: none)."""
    group: GroupName | None = None
    """The group of the store's folders and files (``None``: the daemon's own)."""


class _RigFile(Section):
    """The file as laid out in TOML (the model's ``store_dir`` is ``store.path``, its ``camera_backend`` is
    ``[cameras]``, its ``cameras`` are the ``[[camera]]`` entries)."""

    rig_id: RigId
    store: _Store | None = None  # its absence is one problem worded by _parse_document
    api: ApiConfig = Field(default_factory=ApiConfig)
    pipeline: PipelineConfig = Field(default_factory=PipelineConfig)
    timeouts: TimeoutsConfig = Field(default_factory=TimeoutsConfig)
    trigger: TriggerConfig = Field(default_factory=TriggerConfig)
    cameras: CamerasConfig = Field(default_factory=CamerasConfig)
    camera: tuple[CameraEntry, ...] = ()
    node: tuple[NodeEntry, ...] = ()


def _valid(cls: type[BaseModel], value: Any, context: Mapping[str, Any]) -> Any:
    """``value`` as a ``cls`` if it passes its checks, else None (its problems are reported by the file's model)."""
    try:
        return cls.model_validate(value, context=context)
    except ValidationError:
        return None


def _with_file_defaults(doc: dict[str, Any], context: Mapping[str, Any]) -> dict[str, Any]:
    """``doc`` with the defaults a file takes from elsewhere in it (esper ack timeout, replay parameters)."""
    doc = dict(doc)
    trigger, cameras = doc.get("trigger"), doc.get("cameras")
    if isinstance(trigger, dict) and isinstance(trigger.get("esper"), dict) and "ack_timeout_ms" not in trigger["esper"]:
        timeouts = _valid(TimeoutsConfig, doc.get("timeouts", {}), context)
        if timeouts is not None:
            doc["trigger"] = {**trigger, "esper": {**trigger["esper"], "ack_timeout_ms": timeouts.trigger_ack_ms}}
    if isinstance(cameras, dict) and cameras.get("backend") == "replay" and "replay" not in cameras:
        doc["cameras"] = {**cameras, "replay": {}}
    return doc


def _layout_problems(doc: dict[str, Any]) -> tuple[dict[str, Any], list[str], list[Any] | None]:
    """Problems of the file's layout worded for the file (no ``[store]``, ``[[cameras]]`` meant as
    ``[[camera]]``, a ``camera`` that is no array of tables), ``doc`` without the misplaced keys, and the
    camera tables (None: ``camera`` is no array of tables)."""
    problems: list[str] = []
    if "store" not in doc:
        problems.append("store: missing section (store.path is required)")
    if isinstance(doc.get("cameras"), list):
        problems.append("cameras: must be a table ([cameras] holds the camera backend; each camera is a [[camera]])")
        doc = {k: v for k, v in doc.items() if k != "cameras"}
    entries = doc.get("camera", [])
    if isinstance(entries, list) and all(isinstance(c, dict) for c in entries):
        return doc, problems, entries
    problems.append(f"camera: must be an array of tables ([[camera]]), got {show(entries)}")
    return {k: v for k, v in doc.items() if k != "camera"}, problems, None


def _tables(value: Any) -> list[Any]:
    """The tables of an array of tables (anything else: none; its problem is reported by the file's model)."""
    return [v for v in value if isinstance(v, dict)] if isinstance(value, list) else []


def _parse_document(doc: dict[str, Any], source: str, base_dir: Path | None) -> RigConfig:
    context = {"base_dir": base_dir}
    doc, problems, entries = _layout_problems(doc)
    doc = _with_file_defaults(doc, context)
    rig: _RigFile | None = None
    try:
        rig = _RigFile.model_validate(doc, context=context)
        cameras: list[CameraEntry | None] = list(rig.camera)
        trigger: TriggerConfig | None = rig.trigger
    except ValidationError as e:
        problems += problem_lines(e, _RigFile)
        cameras = [_valid(CameraEntry, c, context) for c in entries or []]
        trigger = _valid(TriggerConfig, doc.get("trigger", {}), context)
    if entries is not None:  # the cross-checks, on what could be read
        problems += [f"{key_path(loc)}: {msg}" for loc, msg in rig_problems(cameras, trigger)]
        nodes = list(rig.node) if rig is not None else [_valid(NodeEntry, n, context) for n in _tables(doc.get("node"))]
        problems += [f"{key_path(loc)}: {msg}" for loc, msg in node_problems(cameras, nodes)]
    if problems or rig is None or rig.store is None:
        raise ConfigError(source, problems)
    return RigConfig(
        rig_id=rig.rig_id, store_dir=rig.store.path, calibration_dir=rig.store.calibration,
        store_group=rig.store.group, cameras=rig.camera,
        trigger=rig.trigger, camera_backend=rig.cameras, timeouts=rig.timeouts, api=rig.api, pipeline=rig.pipeline,
        nodes=rig.node, source=source,
    )


def parse_rig_config(text: str, *, source: str = "<string>", base_dir: Path | None = None) -> RigConfig:
    """Parse and validate rig-config TOML ``text``; :class:`~rig.errors.ConfigError` lists every problem.

    ``source`` names the text in messages; relative paths are resolved against ``base_dir`` (kept as
    written when it is None).
    """
    too_deep = [f"nested deeper than {MAX_NESTING} levels"]
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(source, [f"invalid TOML: {e}"]) from None
    except RecursionError:  # the parser gave up before the bound below could be checked
        raise ConfigError(source, too_deep) from None
    if nested_deeper_than(doc, MAX_NESTING):
        raise ConfigError(source, too_deep)
    return _parse_document(doc, source, Path(base_dir) if base_dir is not None else None)


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        why = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise ConfigError(str(path), [f"cannot read {path}: {why}"]) from None


def load_rig_config(path: str | Path) -> RigConfig:
    """Read the rig configuration file ``path``; relative paths inside it are resolved against its folder."""
    p = Path(path)
    return parse_rig_config(_read_text(p), source=str(p), base_dir=p.resolve().parent)


def check_rig_config(path: str | Path) -> list[str]:
    """Every problem of the file ``path`` (``[]`` if it is fine); an unreadable or non-TOML file is one problem."""
    try:
        load_rig_config(path)
    except ConfigError as e:
        return list(e.problems)
    return []
