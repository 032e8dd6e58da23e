"""The rig configuration: one TOML file (stdlib ``tomllib``) read into frozen dataclasses, validated strictly.

Why strict: the booth runs unattended and a typo (``pulse_sm = 30``) that silently falls back to a default
would misfire 66 cameras at the next shot. So every unknown key, every mistyped or out-of-range value and
every inconsistency between sections is a *problem* naming its key path
(``trigger.pulse_ms: must be in (0, 1000], got 0``, ``camera[12].serial: duplicate of camera[3]``), and all
problems of a file are collected and raised together as one :class:`rig.errors.ConfigError` — a technician
fixes the file in one pass. ``configs/example-rig.toml`` shows every key with its unit and default.

Layout (units are in the key names: ``_ms``, ``_s``, ``_mb_per_s``)::

    rig_id = "booth-a"                       # required
    [store]      path (required), calibration
    [api]        host, port, booth_token_hash, console_token_hash, console_password_hash
    [timeouts]   camera_open_s, frame_s, download_s, trigger_ack_ms, max_capture_spread_ms, shot_s
    [trigger]    backend ("gpiod" | "esper" | "usb"), simulated, pulse_ms, focus_lead_ms
      [trigger.channel_delays_ms]  "7" = 0.5            # channel -> extra delay, ms
      [trigger.gpiod]  chip, consumer, active_low, feedback_chip, [focus_lines], [release_lines], [feedback_lines]
      [trigger.esper]  ports, channels_per_box, baud, ack_timeout_ms
      [trigger.usb]    vendor_id, product_id, serial, channels_per_board
    [cameras]    backend ("gphoto2" | "aravis" | "replay"), max_downloads_per_bus, keepalive_s, delete_after_download
      [cameras.settings]  iso, aperture, shutter, capture_target, image_format
      [cameras.replay]    shoot_dir, shutter_lag_ms, shutter_jitter_ms, bus_mb_per_s, seed
    [[camera]]   serial, position, bus, trigger_channel   # one per camera (required, at least one)

Relative paths are resolved against ``base_dir`` (:func:`load_rig_config`: the file's folder). The dataclasses
also validate themselves in ``__post_init__`` (the same checks), so a config built in code is held to the
same rules as one read from a file.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any

from rig.cameras.base import CameraSettings
from rig.errors import ConfigError, RigError, TriggerError
from rig.secrets import is_secret_hash

__all__ = [
    "ApiConfig",
    "CameraEntry",
    "CamerasConfig",
    "EsperConfig",
    "GpiodConfig",
    "ReplayConfig",
    "RigConfig",
    "TimeoutsConfig",
    "TriggerArgumentError",
    "TriggerConfig",
    "UnknownCameraError",
    "UnknownChannelError",
    "UsbRelayConfig",
    "check_rig_config",
    "load_rig_config",
    "parse_rig_config",
]

TRIGGER_BACKENDS = ("gpiod", "esper", "usb")
CAMERA_BACKENDS = ("gphoto2", "aravis", "replay")
CAPTURE_TARGETS = ("card", "ram")
IMAGE_FORMATS = ("jpeg", "raw", "raw+jpeg")
#: a camera serial is used in file names (``posNN_SERIAL.jpg``): the same rule as :func:`recon.shoot.image_name`
_SERIAL_RE = re.compile(r"^[A-Za-z0-9-]{1,64}$")
_RIG_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
_RIG_ID_WHAT = "1-64 letters, digits, '.', '_' or '-' (starting alphanumeric)"
_APERTURE_RE = re.compile(r"^\d{1,2}(\.\d)?$")
_SHUTTER_RE = re.compile(r"^(1/\d{1,5}|\d{1,3}(\.\d{1,2})?)$")


class UnknownCameraError(RigError, KeyError):
    """A lookup named a camera (serial or position) the rig configuration does not have."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class TriggerArgumentError(TriggerError, ValueError):
    """A trigger call got an argument the output cannot honour (no channels, a pulse or delay out of range)."""


class UnknownChannelError(TriggerArgumentError):
    """A trigger call named a channel the configured output does not drive (no line, beyond the box chain)."""


# --------------------------------------------------------------------------------------------------------------
# Field metadata: one declaration drives the parser (TOML key, type) and __post_init__ (type, range, choices).


def _md(
    *,
    kind: str,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[str, ...] | None = None,
    pattern: re.Pattern[str] | None = None,
    what: str = "",
    optional: bool = False,
    key: str | None = None,
) -> dict[str, Any]:
    """Field metadata: ``kind`` (float, int, bool, str, path, hash, int_map, float_map, str_tuple), the valid
    range (``lo``/``hi``, open or closed), ``choices``, a ``pattern`` described by ``what``, whether ``None``
    is allowed, and the TOML ``key`` when it differs from the field name."""
    return {
        "kind": kind, "lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "choices": choices,
        "pattern": pattern, "what": what, "optional": optional, "key": key,
    }


def _type_word(v: Any) -> str:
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


def _show(v: Any) -> str:
    r = repr(v)
    return f"{_type_word(v)} {r if len(r) <= 40 else r[:37] + '...'}"


def _interval(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    def num(x: float) -> str:
        return f"{x:g}" if isinstance(x, float) else str(x)

    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{num(lo)}, {num(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {num(lo)}"
    assert hi is not None
    return f"{'<' if hi_open else '<='} {num(hi)}"


def _range_problem(v: float, md: Mapping[str, Any]) -> str | None:
    lo, hi, lo_open, hi_open = md["lo"], md["hi"], md["lo_open"], md["hi_open"]
    bad = (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and (v >= hi if hi_open else v > hi))
    if bad:
        return f"must be {_interval(lo, hi, lo_open, hi_open)}, got {v:g}" if isinstance(v, float) else (
            f"must be {_interval(lo, hi, lo_open, hi_open)}, got {v}")
    return None


def _scalar_problem(v: Any, md: Mapping[str, Any], kind: str) -> str | None:
    """Why ``v`` is not a valid value of ``kind`` under ``md`` (type, range, choices, pattern), or None."""
    if kind == "float":
        if isinstance(v, bool) or not isinstance(v, int | float):
            return f"must be a number, got {_show(v)}"
        if not math.isfinite(v):
            return f"must be a finite number, got {v}"
        return _range_problem(float(v), md)
    if kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            return f"must be an integer, got {_show(v)}"
        return _range_problem(v, md)
    if kind == "bool":
        return None if isinstance(v, bool) else f"must be true or false, got {_show(v)}"
    if kind == "str":
        if not isinstance(v, str):
            return f"must be a string, got {_show(v)}"
        if not v.strip():
            return "must not be empty"
        if md["choices"] is not None and v not in md["choices"]:
            return f"must be one of {', '.join(repr(c) for c in md['choices'])}, got {v!r}"
        if md["pattern"] is not None and not md["pattern"].match(v):
            return f"must be {md['what']}, got {v!r}"
        return None
    if kind == "path":
        if isinstance(v, str) and not v.strip():
            return "must not be empty"
        return None if isinstance(v, Path) else f"must be a path string, got {_show(v)}"
    if kind == "hash":
        if not isinstance(v, str):
            return f"must be a string, got {_type_word(v)}"
        # never echo the value: a plain-text secret in a problem message would end up in logs
        if not is_secret_hash(v):
            return "must be a scrypt hash (scrypt$n$r$p$salt$hash from `rig.secrets.hash_secret`), never the plain secret"
        return None
    raise AssertionError(kind)


def _value_problems(name: str, v: Any, md: Mapping[str, Any]) -> list[tuple[str, str]]:
    """Problems of one field value, as ``(field path, message)``; map kinds check every entry."""
    kind = md["kind"]
    if v is None:
        return [] if md["optional"] else [(name, "missing (required)")]
    if kind in ("int_map", "float_map"):
        if not isinstance(v, Mapping):
            return [(name, f"must be a table of channel = value, got {_show(v)}")]
        out: list[tuple[str, str]] = []
        for k, x in v.items():
            if isinstance(k, bool) or not isinstance(k, int) or k < 0:
                out.append((f"{name}.{k}", "key must be a channel number (an integer >= 0)"))
                continue
            why = _scalar_problem(x, md, "int" if kind == "int_map" else "float")
            if why:
                out.append((f"{name}.{k}", why))
        return out
    if kind == "str_tuple":
        if not isinstance(v, tuple | list):
            return [(name, f"must be an array of strings, got {_show(v)}")]
        out = []
        if not v:
            out.append((name, "must not be empty"))
        seen: dict[str, int] = {}
        for i, x in enumerate(v):
            why = _scalar_problem(x, md, "str")
            if why:
                out.append((f"{name}[{i}]", why))
            elif x in seen:
                out.append((f"{name}[{i}]", f"duplicate of {name}[{seen[x]}]"))
            else:
                seen[x] = i
        return out
    why = _scalar_problem(v, md, kind)
    return [(name, why)] if why else []


def _spec_fields(cls: type) -> Iterable[Any]:
    return (f for f in fields(cls) if "kind" in f.metadata)


def _values_problems(cls: type, values: Mapping[str, Any]) -> list[tuple[str, str]]:
    out: list[tuple[str, str]] = []
    for f in _spec_fields(cls):
        if f.name in values:
            out += _value_problems(f.name, values[f.name], f.metadata)
    return out


class _SelfChecked:
    """Mix-in: ``__post_init__`` normalises containers and raises every problem of the instance at once."""

    def __post_init__(self) -> None:
        for f in _spec_fields(type(self)):
            v = getattr(self, f.name)
            kind = f.metadata["kind"]
            if kind == "path" and isinstance(v, str) and v.strip():
                object.__setattr__(self, f.name, Path(v))
            elif kind == "str_tuple" and isinstance(v, list):
                object.__setattr__(self, f.name, tuple(v))
            elif kind in ("int_map", "float_map") and isinstance(v, Mapping):
                object.__setattr__(self, f.name, dict(v))
        values = {f.name: getattr(self, f.name) for f in fields(self)}  # type: ignore[arg-type]
        problems = _values_problems(type(self), values)
        if not problems:
            problems = type(self)._extra_problems(values)  # type: ignore[attr-defined]
        if problems:
            raise ConfigError(getattr(self, "source", type(self).__name__), [f"{k}: {m}" for k, m in problems])

    @classmethod
    def _extra_problems(cls, values: Mapping[str, Any]) -> list[tuple[str, str]]:
        """Checks between fields (each field's own value is already valid)."""
        return []


# --------------------------------------------------------------------------------------------------------------
# The configuration dataclasses (names are a contract with the capture daemon: keep them).

_CHANNEL = {"lo": 0, "hi": 4095}
_OFFSET = {"lo": 0, "hi": 65535}


@dataclass(frozen=True)
class CameraEntry(_SelfChecked):
    """One ``[[camera]]``: serial number (the identity; never the USB port), rig position, USB bus, trigger channel.

    ``bus`` names the USB bus (or hub) whose bandwidth the camera shares: downloads are bounded per bus.
    ``trigger_channel`` is the trigger output wired to the camera, ``None`` for a software-triggered camera.
    """

    serial: str = field(metadata=_md(kind="str", pattern=_SERIAL_RE, what="1-64 letters, digits or '-'"))
    position: int = field(metadata=_md(kind="int", lo=0, hi=9999))
    bus: str = field(default="usb0", metadata=_md(kind="str"))
    trigger_channel: int | None = field(default=None, metadata=_md(kind="int", optional=True, **_CHANNEL))


@dataclass(frozen=True)
class GpiodConfig(_SelfChecked):
    """GPIO outputs through libgpiod v2: ``channel -> line offset`` maps on one chip, plus optional feedback inputs.

    ``feedback_lines`` are hot-shoe / flash-sync inputs (``channel -> offset``) on ``feedback_chip``
    (``None``: the output chip); their rising edges time-stamp when each camera actually fired.
    ``active_low``: the opto-couplers pull the camera's remote contacts when the GPIO is low.
    """

    chip: str = field(default="/dev/gpiochip0", metadata=_md(kind="str"))
    focus_lines: dict[int, int] = field(default_factory=dict, metadata=_md(kind="int_map", **_OFFSET))
    release_lines: dict[int, int] = field(default_factory=dict, metadata=_md(kind="int_map", **_OFFSET))
    feedback_chip: str | None = field(default=None, metadata=_md(kind="str", optional=True))
    feedback_lines: dict[int, int] = field(default_factory=dict, metadata=_md(kind="int_map", **_OFFSET))
    active_low: bool = field(default=False, metadata=_md(kind="bool"))
    consumer: str = field(default="hairbooth", metadata=_md(kind="str"))

    @classmethod
    def _extra_problems(cls, values: Mapping[str, Any]) -> list[tuple[str, str]]:
        out: list[tuple[str, str]] = []
        release = values["release_lines"]
        used: dict[int, str] = {}  # offset on the output chip -> who uses it
        for name in ("release_lines", "focus_lines"):
            for ch, off in sorted(values[name].items()):
                if off in used:
                    out.append((f"{name}.{ch}", f"line offset {off} also used by {used[off]}"))
                else:
                    used[off] = f"trigger.gpiod.{name}.{ch}"
        for ch in sorted(values["focus_lines"]):
            if ch not in release:
                out.append((f"focus_lines.{ch}", f"channel {ch} has a focus line but no release line"))
        same_chip = values["feedback_chip"] in (None, values["chip"])
        fb_used: dict[int, str] = dict(used) if same_chip else {}
        for ch, off in sorted(values["feedback_lines"].items()):
            if ch not in release:
                out.append((f"feedback_lines.{ch}", f"channel {ch} has a feedback line but no release line"))
            if off in fb_used:
                out.append((f"feedback_lines.{ch}", f"line offset {off} also used by {fb_used[off]}"))
            else:
                fb_used[off] = f"trigger.gpiod.feedback_lines.{ch}"
        return out


@dataclass(frozen=True)
class EsperConfig(_SelfChecked):
    """ESPER-style serial trigger boxes: one serial port per daisy-chained box, in chain order.

    Global channel ``c`` is output ``c % channels_per_box`` of box ``c // channels_per_box``.
    ``ack_timeout_ms``: how long to wait for a box's ``tenFour`` (defaults to ``timeouts.trigger_ack_ms``).
    """

    ports: tuple[str, ...] = field(default=("/dev/ttyACM0",), metadata=_md(kind="str_tuple"))
    channels_per_box: int = field(default=6, metadata=_md(kind="int", lo=1, hi=64))
    baud: int = field(default=115200, metadata=_md(kind="int", lo=1200, hi=4_000_000))
    ack_timeout_ms: float = field(default=50.0, metadata=_md(kind="float", lo=0, hi=10_000, lo_open=True))

    @property
    def n_channels(self) -> int:
        return len(self.ports) * self.channels_per_box


@dataclass(frozen=True)
class UsbRelayConfig(_SelfChecked):
    """A USB relay/opto board driven by vendor control transfers (see :mod:`rig.triggers.usbrelay`).

    ``serial`` picks one board when several with the same ids are plugged in (``None``: the first found).
    The default ids are the pid.codes test pair (1209:0001); set the ids your board enumerates with.
    """

    vendor_id: int = field(default=0x1209, metadata=_md(kind="int", lo=0, hi=0xFFFF))
    product_id: int = field(default=0x0001, metadata=_md(kind="int", lo=0, hi=0xFFFF))
    serial: str | None = field(default=None, metadata=_md(kind="str", optional=True))
    channels_per_board: int = field(default=8, metadata=_md(kind="int", lo=1, hi=256))


@dataclass(frozen=True)
class TriggerConfig(_SelfChecked):
    """How the cameras are fired: the backend, the pulse and focus timing, per-channel delays, backend sections.

    ``simulated``: run the real adapter of ``backend`` over a simulated transport (the wiring in ``ui`` passes
    one from ``hwmocks``); ``pulse_ms``: how long a release line stays asserted; ``focus_lead_ms``: how long
    focus (half-press) is held before release; ``channel_delays_ms``: extra release delay per channel (to
    even out cameras with a longer shutter lag).
    """

    backend: str = field(default="gpiod", metadata=_md(kind="str", choices=TRIGGER_BACKENDS))
    simulated: bool = field(default=False, metadata=_md(kind="bool"))
    pulse_ms: float = field(default=50.0, metadata=_md(kind="float", lo=0, hi=1000, lo_open=True))
    focus_lead_ms: float = field(default=200.0, metadata=_md(kind="float", lo=0, hi=5000))
    channel_delays_ms: dict[int, float] = field(default_factory=dict, metadata=_md(kind="float_map", lo=0, hi=1000))
    gpiod: GpiodConfig | None = None
    esper: EsperConfig | None = None
    usb: UsbRelayConfig | None = None

    def section(self) -> GpiodConfig | EsperConfig | UsbRelayConfig | None:
        """The section of the selected backend (``None`` if the file has none)."""
        return {"gpiod": self.gpiod, "esper": self.esper, "usb": self.usb}[self.backend]


@dataclass(frozen=True)
class ReplayConfig(_SelfChecked):
    """Replay cameras (``cameras.backend = "replay"``): serve a recorded shoot's images as if just taken.

    ``shutter_lag_ms`` ± ``shutter_jitter_ms`` (Gaussian sigma) is the simulated trigger-to-exposure lag,
    ``bus_mb_per_s`` the simulated per-bus download bandwidth (MB/s), ``seed`` the jitter's seed.
    """

    shoot_dir: Path | None = field(default=None, metadata=_md(kind="path", optional=True))
    shutter_lag_ms: float = field(default=97.0, metadata=_md(kind="float", lo=0, hi=2000))
    shutter_jitter_ms: float = field(default=7.0, metadata=_md(kind="float", lo=0, hi=500))
    bus_mb_per_s: float = field(default=18.0, metadata=_md(kind="float", lo=0, hi=10_000, lo_open=True))
    seed: int = field(default=0, metadata=_md(kind="int", lo=0, hi=2**63 - 1))


_DEFAULT_SETTINGS = CameraSettings(iso=100, aperture="8", shutter="1/125", capture_target="card", image_format="jpeg")


@dataclass(frozen=True)
class CamerasConfig(_SelfChecked):
    """Camera backend and the settings every camera is checked against before a shot.

    ``max_downloads_per_bus``: concurrent downloads per USB bus; ``keepalive_s``: period of the cheap call
    that stops idle cameras from sleeping; ``delete_after_download``: delete a frame from the card once it is
    safely stored; ``replay``: the replay backend's parameters (present when ``backend = "replay"``).
    """

    backend: str = field(default="gphoto2", metadata=_md(kind="str", choices=CAMERA_BACKENDS))
    settings: CameraSettings = _DEFAULT_SETTINGS
    max_downloads_per_bus: int = field(default=2, metadata=_md(kind="int", lo=1, hi=64))
    keepalive_s: float = field(default=30.0, metadata=_md(kind="float", lo=0, hi=3600, lo_open=True))
    delete_after_download: bool = field(default=False, metadata=_md(kind="bool"))
    replay: ReplayConfig | None = None

    @classmethod
    def _extra_problems(cls, values: Mapping[str, Any]) -> list[tuple[str, str]]:
        s = values["settings"]
        if not isinstance(s, CameraSettings):
            return [("settings", f"must be a CameraSettings, got {type(s).__name__}")]
        return _settings_problems(s)


_SETTINGS_SPECS: dict[str, dict[str, Any]] = {
    "iso": {"kind": "int", "lo": 25, "hi": 409_600},
    "aperture": {"kind": "str", "pattern": _APERTURE_RE, "what": 'an f-number string like "8" or "5.6"'},
    "shutter": {"kind": "str", "pattern": _SHUTTER_RE, "what": 'a shutter string like "1/125" or "2"'},
    "capture_target": {"kind": "str", "choices": CAPTURE_TARGETS},
    "image_format": {"kind": "str", "choices": IMAGE_FORMATS},
}


def _settings_md(name: str) -> dict[str, Any]:
    base = {"lo": None, "hi": None, "lo_open": False, "hi_open": False, "choices": None, "pattern": None, "what": "",
            "optional": False, "key": None}
    return {**base, **_SETTINGS_SPECS[name]}


def _settings_problems(s: CameraSettings) -> list[tuple[str, str]]:
    out: list[tuple[str, str]] = []
    for name in _SETTINGS_SPECS:
        out += _value_problems(f"settings.{name}", getattr(s, name), _settings_md(name))
    return out


@dataclass(frozen=True)
class TimeoutsConfig(_SelfChecked):
    """Deadlines of the capture daemon: camera open, frame event, download, trigger acknowledgement, whole shot.

    ``max_capture_spread_ms``: the largest first-to-last capture-time spread a shot may have before it is
    flagged (a camera that fired late blurs the reconstruction of moving hair).
    """

    camera_open_s: float = field(default=10.0, metadata=_md(kind="float", lo=0, hi=600, lo_open=True))
    frame_s: float = field(default=5.0, metadata=_md(kind="float", lo=0, hi=600, lo_open=True))
    download_s: float = field(default=30.0, metadata=_md(kind="float", lo=0, hi=600, lo_open=True))
    trigger_ack_ms: float = field(default=50.0, metadata=_md(kind="float", lo=0, hi=10_000, lo_open=True))
    max_capture_spread_ms: float = field(default=20.0, metadata=_md(kind="float", lo=0, hi=10_000, lo_open=True))
    shot_s: float = field(default=120.0, metadata=_md(kind="float", lo=0, hi=3600, lo_open=True))


@dataclass(frozen=True)
class ApiConfig(_SelfChecked):
    """The daemon's HTTP API: where it listens and the scrypt hashes of the booth/console secrets (never plain)."""

    host: str = field(default="127.0.0.1", metadata=_md(kind="str"))
    port: int = field(default=8080, metadata=_md(kind="int", lo=1, hi=65535))
    booth_token_hash: str | None = field(default=None, metadata=_md(kind="hash", optional=True))
    console_token_hash: str | None = field(default=None, metadata=_md(kind="hash", optional=True))
    console_password_hash: str | None = field(default=None, metadata=_md(kind="hash", optional=True))


@dataclass(frozen=True)
class RigConfig(_SelfChecked):
    """The whole rig. ``cameras`` are in position order; ``source`` names the file (or ``"<string>"``)."""

    rig_id: str = field(metadata=_md(kind="str", pattern=_RIG_ID_RE, what=_RIG_ID_WHAT))
    store_dir: Path = field(metadata=_md(kind="path", key="store.path"))
    calibration_dir: Path | None = field(default=None, metadata=_md(kind="path", optional=True, key="store.calibration"))
    cameras: tuple[CameraEntry, ...] = ()
    trigger: TriggerConfig = field(default_factory=TriggerConfig)
    camera_backend: CamerasConfig = field(default_factory=CamerasConfig)
    timeouts: TimeoutsConfig = field(default_factory=TimeoutsConfig)
    api: ApiConfig = field(default_factory=ApiConfig)
    source: str = "<string>"

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(sorted(self.cameras, key=lambda c: c.position)))
        super().__post_init__()

    @classmethod
    def _extra_problems(cls, values: Mapping[str, Any]) -> list[tuple[str, str]]:
        return _rig_problems(values["cameras"], values["trigger"])

    def camera_by_serial(self, serial: str) -> CameraEntry:
        """The camera with this serial number; :class:`UnknownCameraError` (a ``KeyError``) if none."""
        for c in self.cameras:
            if c.serial == serial:
                return c
        raise UnknownCameraError(f"rig {self.rig_id}: no camera with serial {serial!r}")

    def camera_by_position(self, position: int) -> CameraEntry:
        """The camera at this rig position; :class:`UnknownCameraError` (a ``KeyError``) if none."""
        for c in self.cameras:
            if c.position == position:
                return c
        raise UnknownCameraError(f"rig {self.rig_id}: no camera at position {position}")

    def buses(self) -> dict[str, tuple[CameraEntry, ...]]:
        """``{bus: cameras on it (position order)}``, buses sorted by name."""
        out: dict[str, list[CameraEntry]] = {}
        for c in self.cameras:
            out.setdefault(c.bus, []).append(c)
        return {b: tuple(out[b]) for b in sorted(out)}

    def trigger_channels(self) -> dict[int, CameraEntry]:
        """``{trigger channel: camera}`` of the hardware-triggered cameras."""
        return {c.trigger_channel: c for c in self.cameras if c.trigger_channel is not None}


def _rig_problems(cameras: Sequence[Any], trigger: TriggerConfig | None) -> list[tuple[str, str]]:
    """Checks across cameras and trigger: unique serials/positions/channels, channels the backend can drive.

    ``cameras`` may hold entries that failed their own checks (anything not a :class:`CameraEntry`: skipped,
    indices kept), and ``trigger`` may be None (the trigger section had problems): the checks that can
    still be made are made, so one pass reports as much as possible.
    """
    out: list[tuple[str, str]] = []
    if not cameras:
        return [("camera", "at least one [[camera]] is required")]
    first: dict[str, dict[Any, int]] = {"serial": {}, "position": {}, "trigger_channel": {}}
    for i, c in enumerate(cameras):
        if not isinstance(c, CameraEntry):
            continue
        for attr, seen in first.items():
            v = getattr(c, attr)
            if v is None:
                continue
            if v in seen:
                out.append((f"camera[{i}].{attr}", f"duplicate of camera[{seen[v]}]"))
            else:
                seen[v] = i
    if trigger is None:
        return out
    used = first["trigger_channel"]
    if used:
        section = trigger.section()
        if section is None:
            out.append((f"trigger.{trigger.backend}", f"missing section (trigger.backend = {trigger.backend!r} drives "
                                                      f"the cameras' trigger channels)"))
        for ch, i in sorted(used.items(), key=lambda kv: kv[1]):
            key = f"camera[{i}].trigger_channel"
            if isinstance(section, GpiodConfig):
                if ch not in section.release_lines:
                    out.append((key, f"channel {ch} has no line in trigger.gpiod.release_lines"))
                elif section.focus_lines and ch not in section.focus_lines:
                    out.append((key, f"channel {ch} has no line in trigger.gpiod.focus_lines"))
            elif isinstance(section, EsperConfig) and ch >= section.n_channels:
                out.append((key, f"channel {ch} exceeds the {section.n_channels} outputs of trigger.esper "
                                 f"({len(section.ports)} box(es) x {section.channels_per_box})"))
            elif isinstance(section, UsbRelayConfig) and ch >= section.channels_per_board:
                out.append((key, f"channel {ch} exceeds the {section.channels_per_board} outputs of trigger.usb"))
    if all(isinstance(c, CameraEntry) for c in cameras):
        for ch in sorted(trigger.channel_delays_ms):
            if ch not in used:
                out.append((f"trigger.channel_delays_ms.{ch}", f"no camera uses channel {ch}"))
    return out


# --------------------------------------------------------------------------------------------------------------
# Parsing


class _Table:
    """A TOML table being read: records which keys were used and every problem, with its key path."""

    def __init__(self, data: Mapping[str, Any], path: str, problems: list[str]) -> None:
        self.data = data
        self.path = path
        self.problems = problems
        self.seen: set[str] = set()

    def key(self, k: str) -> str:
        return f"{self.path}.{k}" if self.path else k

    def problem(self, k: str, msg: str) -> None:
        self.problems.append(f"{self.key(k)}: {msg}" if k else f"{self.path}: {msg}")

    def table(self, k: str) -> _Table | None:
        self.seen.add(k)
        if k not in self.data:
            return None
        v = self.data[k]
        if not isinstance(v, dict):
            self.problem(k, f"must be a table, got {_show(v)}")
            return None
        return _Table(v, self.key(k), self.problems)

    def tables(self, k: str) -> list[_Table]:
        self.seen.add(k)
        v = self.data.get(k, [])
        if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
            self.problem(k, f"must be an array of tables ([[{k}]]), got {_show(v)}")
            return []
        return [_Table(x, f"{self.key(k)}[{i}]", self.problems) for i, x in enumerate(v)]

    def finish(self) -> None:
        """One problem per key nobody asked for (with a suggestion when it looks like a typo)."""
        known = sorted(self.seen)
        for k in self.data:
            if k not in self.seen:
                near = difflib.get_close_matches(k, known, n=1, cutoff=0.6)
                self.problem(k, "unknown key" + (f" (did you mean {near[0]!r}?)" if near else ""))


def _convert(raw: Any, kind: str, base_dir: Path | None) -> tuple[Any, list[tuple[str, str]]]:
    """TOML value -> the field's Python value (paths, int-keyed maps, tuples); type problems are left to checks."""
    if kind == "path" and isinstance(raw, str) and raw.strip():
        p = Path(raw).expanduser()
        return (base_dir / p if base_dir is not None and not p.is_absolute() else p), []
    if kind in ("int_map", "float_map") and isinstance(raw, dict):
        out: dict[Any, Any] = {}
        problems: list[tuple[str, str]] = []
        for k, v in raw.items():
            if re.fullmatch(r"\d{1,6}", k):
                out[int(k)] = v
            else:
                problems.append((k, "key must be a channel number (an integer >= 0)"))
        return out, problems
    if kind == "str_tuple" and isinstance(raw, list):
        return tuple(raw), []
    return raw, []


def _read_section(
    t: _Table, cls: type, base_dir: Path | None, *, overrides: Mapping[str, Any] | None = None,
    defaults: Mapping[str, Any] | None = None,
) -> Any:
    """Read the declared fields of ``cls`` from ``t``, check them, and build ``cls`` (None if any problem)."""
    values: dict[str, Any] = {}
    n0 = len(t.problems)
    keymap: dict[str, str] = {}
    for f in _spec_fields(cls):
        key = f.metadata["key"] or f.name
        if "." in key:  # lives in another table (RigConfig's store.*): the caller passes it in overrides
            continue
        keymap[f.name] = key
        t.seen.add(key)
        if key in t.data:
            v, probs = _convert(t.data[key], f.metadata["kind"], base_dir)
            for sub, msg in probs:
                t.problem(f"{key}.{sub}", msg)
            values[f.name] = v
        elif defaults and f.name in defaults:
            values[f.name] = defaults[f.name]
        elif f.default is MISSING and f.default_factory is MISSING:
            t.problem(key, "missing (required)")
    values.update(overrides or {})
    for name, msg in _values_problems(cls, values):
        head, _, rest = name.partition(".")
        t.problem(keymap.get(head, head) + (f".{rest}" if rest else ""), msg)
    if len(t.problems) > n0 or any(v is _BAD for v in values.values()):
        return _BAD
    for name, msg in cls._extra_problems({**_defaults_of(cls), **values}):
        t.problem(name, msg)
    if len(t.problems) > n0:
        return _BAD
    return cls(**values)


def _defaults_of(cls: type) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in fields(cls):
        if f.default is not MISSING:
            out[f.name] = f.default
        elif f.default_factory is not MISSING:
            out[f.name] = f.default_factory()
    return out


class _Bad:
    def __repr__(self) -> str:
        return "<invalid>"


#: marks a value or section that could not be built because of problems (already recorded)
_BAD: Any = _Bad()


def _read_trigger(t: _Table, timeouts: TimeoutsConfig | Any, base_dir: Path | None) -> Any:
    gp, es, us = t.table("gpiod"), t.table("esper"), t.table("usb")
    gpiod = esper = usb = None
    if gp is not None:
        gpiod = _read_section(gp, GpiodConfig, base_dir)
        gp.finish()
    if es is not None:
        ack = {"ack_timeout_ms": timeouts.trigger_ack_ms} if isinstance(timeouts, TimeoutsConfig) else None
        esper = _read_section(es, EsperConfig, base_dir, defaults=ack)
        es.finish()
    if us is not None:
        usb = _read_section(us, UsbRelayConfig, base_dir)
        us.finish()
    return _read_section(t, TriggerConfig, base_dir, overrides={"gpiod": gpiod, "esper": esper, "usb": usb})


def _read_cameras_section(t: _Table, base_dir: Path | None) -> Any:
    st = t.table("settings")
    settings: Any = _DEFAULT_SETTINGS
    if st is not None:
        values: dict[str, Any] = {}
        for name in _SETTINGS_SPECS:
            st.seen.add(name)
            values[name] = st.data.get(name, getattr(_DEFAULT_SETTINGS, name))
        n0 = len(st.problems)
        for name, msg in _settings_problems(CameraSettings(**values)):
            st.problem(name.partition(".")[2], msg)
        settings = CameraSettings(**values) if len(st.problems) == n0 else _BAD
        st.finish()
    rt = t.table("replay")
    replay: Any = None
    if rt is not None:
        replay = _read_section(rt, ReplayConfig, base_dir)
        rt.finish()
    elif t.data.get("backend") == "replay":
        replay = ReplayConfig()
    return _read_section(t, CamerasConfig, base_dir, overrides={"settings": settings, "replay": replay})


def _parse_document(doc: Mapping[str, Any], source: str, base_dir: Path | None) -> tuple[RigConfig | None, list[str]]:
    problems: list[str] = []
    top = _Table(doc, "", problems)

    store = top.table("store")
    store_vals: dict[str, Any] = {}
    if store is None:
        if "store" not in doc or isinstance(doc.get("store"), dict):
            top.problem("store", "missing section (store.path is required)")
        store_vals = {"store_dir": _BAD, "calibration_dir": None}
    else:
        for name, key in (("store_dir", "path"), ("calibration_dir", "calibration")):
            store.seen.add(key)
            if key in store.data:
                store_vals[name] = _convert(store.data[key], "path", base_dir)[0]
            elif name == "store_dir":
                store.problem(key, "missing (required)")
                store_vals[name] = _BAD
            else:
                store_vals[name] = None
        store.finish()

    def section(key: str, cls: type) -> Any:
        t = top.table(key)
        if t is None:
            return _BAD if key in doc else cls()
        out = _read_section(t, cls, base_dir)
        t.finish()
        return out

    timeouts = section("timeouts", TimeoutsConfig)
    api = section("api", ApiConfig)

    tt = top.table("trigger")
    if tt is None and "trigger" in doc:
        trigger: Any = _BAD
    else:
        tt = tt or _Table({}, "trigger", problems)
        trigger = _read_trigger(tt, timeouts, base_dir)
        tt.finish()

    if isinstance(doc.get("cameras"), list):
        top.problems.append("cameras: must be a table ([cameras] holds the camera backend; each camera is a [[camera]])")
        top.seen.add("cameras")
        ct = None
    else:
        ct = top.table("cameras")
    if ct is None and "cameras" in doc:
        cams_cfg: Any = _BAD
    else:
        ct = ct or _Table({}, "cameras", problems)
        cams_cfg = _read_cameras_section(ct, base_dir)
        ct.finish()

    entries: list[Any] = []
    cam_tables = top.tables("camera")
    if doc.get("camera", []) == []:
        top.problem("camera", "at least one [[camera]] is required")
    for ctab in cam_tables:
        entries.append(_read_section(ctab, CameraEntry, base_dir))
        ctab.finish()

    # rig_id and the store paths are RigConfig's own declared fields
    top.seen.add("rig_id")
    rig_values: dict[str, Any] = {**store_vals}
    if "rig_id" in doc:
        rig_values["rig_id"] = doc["rig_id"]
    else:
        top.problem("rig_id", "missing (required)")
    own = {k: v for k, v in rig_values.items() if v is not _BAD}
    for name, msg in _values_problems(RigConfig, own):
        top.problem({"store_dir": "store.path", "calibration_dir": "store.calibration"}.get(name, name), msg)
    top.finish()

    if entries:
        for name, msg in _rig_problems(entries, None if trigger is _BAD else trigger):
            top.problem(name, msg)
    if problems:
        return None, problems
    cfg = RigConfig(
        cameras=tuple(entries), trigger=trigger, camera_backend=cams_cfg, timeouts=timeouts, api=api, source=source,
        **rig_values,
    )
    return cfg, []


def parse_rig_config(text: str, *, source: str = "<string>", base_dir: Path | None = None) -> RigConfig:
    """Parse and validate rig-config TOML ``text``; :class:`~rig.errors.ConfigError` lists every problem.

    ``source`` names the text in messages; relative paths are resolved against ``base_dir`` (kept as
    written when it is None).
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(source, [f"invalid TOML: {e}"]) from None
    cfg, problems = _parse_document(doc, source, Path(base_dir) if base_dir is not None else None)
    if problems or cfg is None:
        raise ConfigError(source, problems)
    return cfg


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
