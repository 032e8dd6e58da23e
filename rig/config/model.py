"""The rig configuration model: frozen pydantic models, one per TOML section, validated strictly.

Why strict: the booth runs unattended and a typo (``pulse_sm = 30``) that silently fell back to a default
would misfire 66 cameras at the next shot. So an unknown key, a mistyped or out-of-range value and an
inconsistency between fields is an error, and every one of them is reported at once, each naming its key
(see :mod:`rig.config.problems`). A config built in code is held to the same rules as one read from a file:
building a model with a bad value raises :class:`rig.errors.ConfigError` listing every problem.

The names of the models and of their fields are a contract with the capture daemon and the device adapters.
Units are in the field names (``_ms`` milliseconds, ``_s`` seconds, ``_mb_per_s`` megabytes per second)
and in each field's doc.
"""

from __future__ import annotations

import grp
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    ValidationError,
    field_validator,
    model_validator,
)

from rig.cameras.base import CameraSettings
from rig.config.errors import UnknownCameraError
from rig.config.problems import problem_lines
from rig.config.validators import (
    ChannelMap,
    ConfigPath,
    Flag,
    Integer,
    LineRef,
    Names,
    Networks,
    Number,
    SecretHash,
    Text,
    line_ref,
    problem,
    raise_problems,
)
from rig.errors import ConfigError

__all__ = [
    "CAMERA_BACKENDS",
    "DEFAULT_SETTINGS",
    "TRIGGER_BACKENDS",
    "ApiConfig",
    "CameraEntry",
    "CamerasConfig",
    "Ch340RelayConfig",
    "EsperConfig",
    "FeedbackConfig",
    "GpiodConfig",
    "NodeEntry",
    "PipelineConfig",
    "ReplayConfig",
    "RigConfig",
    "Section",
    "TimeoutsConfig",
    "TriggerConfig",
    "UsbRelayConfig",
    "rig_problems",
]

TRIGGER_BACKENDS = ("gpiod", "esper", "usb", "ch340")
CAMERA_BACKENDS = ("gphoto2", "aravis", "replay")
CAPTURE_TARGETS = ("card", "ram")
IMAGE_FORMATS = ("jpeg", "raw", "raw+jpeg")
#: a camera serial is used in file names (``posNN_SERIAL.jpg``): the same rule as :func:`recon.shoot.image_name`
_SERIAL_RE = re.compile(r"^[A-Za-z0-9-]{1,64}$")
_RIG_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
_APERTURE_RE = re.compile(r"^\d{1,2}(\.\d)?$")
_SHUTTER_RE = re.compile(r"^(1/\d{1,5}|\d{1,3}(\.\d{1,2})?)$")
_RELAY_SERIAL_RE = re.compile(r"^[A-Za-z0-9]{1,5}$")
_NODE_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,31}$")
_NODE_URL_RE = re.compile(r"^https?://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+)(:\d{1,5})?/?$")
_WHITE_BALANCE_RE = re.compile(r"^([A-Za-z][A-Za-z0-9 +-]{0,40}|\d{4,5} ?K)$")

Ms = Annotated[float, Number(0, 10_000, lo_open=True)]
"""A positive duration in milliseconds, at most 10 s."""
Seconds = Annotated[float, Number(0, 600, lo_open=True)]
"""A positive duration in seconds, at most 10 min."""
Channel = Annotated[int, Integer(0, 4095)]
"""A trigger channel number."""
LineMap = Annotated[dict[int, int], ChannelMap(Integer(0, 65535))]
"""``channel -> GPIO line offset``."""
GpioLineMap = Annotated[dict[int, int | str], ChannelMap(LineRef())]
"""``channel -> GPIO line``: an offset on the section's chip, or ``"CHIP:OFFSET"`` on another one."""
Word = Annotated[str, Text()]
"""A non-blank string."""
RigId = Annotated[str, Text(pattern=_RIG_ID_RE, what="1-64 letters, digits, '.', '_' or '-' (starting alphanumeric)")]
"""The rig's name, written into every shoot."""
PathValue = Annotated[Path, ConfigPath()]
"""A path (in a file: relative to the file's folder)."""
SchedulerAddress = Annotated[str, Text(pattern=re.compile(r"^(tcp|tls|inproc|ucx)://\S+$"),
                                     what="a Dask scheduler address like tcp://HOST:PORT")]
"""A Dask scheduler's address."""


def _existing_group(name: str) -> str:
    try:
        grp.getgrnam(name)
    except KeyError:
        raise problem(f"no group {name!r} on this machine") from None
    return name


GroupName = Annotated[str, Text(), AfterValidator(_existing_group)]
"""The name of a group that exists on this machine."""


class Section(BaseModel):
    """Base of the models: frozen, unknown keys forbidden, field docs kept; a bad value raises ConfigError."""

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)

    def __init__(self, /, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as e:
            source = str(data.get("source", "<string>")) if "source" in type(self).model_fields else type(self).__name__
            raise ConfigError(source, problem_lines(e, type(self))) from None

    # Only a direct call (``TriggerConfig(pulse_ms=0)``) goes through this __init__: marked as pydantic's own
    # (as pydantic's RootModel does), validation of a nested section or ``model_validate`` skips it, so their
    # errors stay pydantic errors with their full key path and the validation context reaches every field.
    __init__.__pydantic_base_init__ = True  # type: ignore[attr-defined]


class CameraEntry(Section):
    """One ``[[camera]]``: serial number (the identity; never the USB port), rig position, USB bus, trigger channel."""

    serial: Annotated[str, Text(pattern=_SERIAL_RE, what="1-64 letters, digits or '-'")]
    """The camera's serial number as it reports it."""
    position: Annotated[int, Integer(0, 9999)]
    """The rig position, as labelled on the booth."""
    bus: Word = "usb0"
    """The USB bus (or hub) whose bandwidth the camera shares: downloads are bounded per bus."""
    trigger_channel: Channel | None = None
    """The trigger output wired to the camera; ``None`` for a software-triggered camera."""


class NodeEntry(Section):
    """One ``[[node]]``: a capture node on the booth's LAN (``hairbooth node``) serving some of the rig's cameras.

    The daemon reaches it at ``url`` with a bearer token read from the environment variable ``token_env`` or
    the file ``token_file`` (exactly one; the node keeps only the token's scrypt hash). With an ``https`` URL
    the node's certificate is checked against ``ca_file`` (the booth's own CA, or the node's self-signed
    certificate); without one, against the system's CAs.
    """

    name: Annotated[str, Text(pattern=_NODE_NAME_RE, what="1-32 letters, digits, '_' or '-' (starting alphanumeric)")]
    """The node's name, as the manifest and the console show it."""
    url: Annotated[str, Text(pattern=_NODE_URL_RE, what="http(s)://HOST[:PORT] (no path)")]
    """Where the node's API listens (``https://10.0.0.12:8765``)."""
    cameras: Annotated[tuple[str, ...], Names()]
    """The serials of the rig cameras on this node's USB hosts (each a ``[[camera]]``)."""
    token_env: Word | None = None
    """The environment variable holding the node's token."""
    token_file: PathValue | None = None
    """A file holding the node's token (one line; keep it readable by the daemon's user only)."""
    ca_file: PathValue | None = None
    """The CA certificate (PEM) an ``https`` node's certificate is checked against (None: the system's CAs)."""
    request_s: Seconds = 10.0
    """One API call to the node (a frame's wait and transfer add their own deadlines), in seconds."""


class GpiodConfig(Section):
    """GPIO outputs through libgpiod v2: ``channel -> line`` maps, plus optional feedback inputs.

    A line is an offset on ``chip`` (``"3" = 12``) or ``"CHIP:OFFSET"`` on any other chip (``"3" = "gpiochip1:12"``),
    so the outputs (and the feedback inputs) may span several chips. Every channel with a focus line or a feedback
    line has a release line, and no line is used twice (feedback inputs default to ``feedback_chip``, or the output
    chip when that is unset).
    """

    chip: Word = "/dev/gpiochip0"
    """The output chip (of the lines given as bare offsets)."""
    focus_lines: GpioLineMap = Field(default_factory=dict)
    """``channel -> line`` of the focus (half-press) outputs: none, or one per release line."""
    release_lines: GpioLineMap = Field(default_factory=dict)
    """``channel -> line`` of the shutter (release) outputs, one per triggered camera."""
    feedback_chip: Word | None = None
    """The chip of the feedback inputs given as bare offsets (``None``: the output chip)."""
    feedback_lines: GpioLineMap = Field(default_factory=dict)
    """``channel -> input line`` of the hot-shoe / flash-sync (X-contact) inputs; their rising edges (kernel
    timestamps) time-stamp when each camera's shutter actually opened: the ``feedback`` sync level."""
    feedback_timeout_ms: Ms = 500.0
    """How long after the last release a fire waits for the X-contact edges, in milliseconds (a DSLR's shutter
    lag is 50-150 ms, plus the per-channel delays)."""
    active_low: Annotated[bool, Flag()] = False
    """The opto-couplers pull the camera's remote contacts when the GPIO is low."""
    consumer: Word = "hairbooth"
    """The label ``gpioinfo`` shows for the requested lines."""

    def release_refs(self) -> dict[int, tuple[str, int]]:
        """``channel -> (chip, offset)`` of the release outputs."""
        return {c: line_ref(v, self.chip) for c, v in self.release_lines.items()}

    def focus_refs(self) -> dict[int, tuple[str, int]]:
        """``channel -> (chip, offset)`` of the focus outputs."""
        return {c: line_ref(v, self.chip) for c, v in self.focus_lines.items()}

    def feedback_refs(self) -> dict[int, tuple[str, int]]:
        """``channel -> (chip, offset)`` of the feedback inputs."""
        return {c: line_ref(v, self.feedback_chip or self.chip) for c, v in self.feedback_lines.items()}

    @property
    def output_chips(self) -> tuple[str, ...]:
        """The chips with output lines, ``chip`` first when it has any."""
        chips = {ch for ch, _ in (*self.release_refs().values(), *self.focus_refs().values())}
        return tuple(sorted(chips, key=lambda c: (c != self.chip, c)))

    @model_validator(mode="after")
    def _lines_are_consistent(self) -> GpiodConfig:
        out: list[tuple[tuple[str | int, ...], str]] = []
        used: dict[tuple[str, int], str] = {}  # (chip, offset) -> who uses it
        for name, refs in (("release_lines", self.release_refs()), ("focus_lines", self.focus_refs()),
                           ("feedback_lines", self.feedback_refs())):
            for ch, ref in sorted(refs.items()):
                if ref in used:
                    out.append(((name, str(ch)), f"line offset {ref[1]} of {ref[0]} also used by {used[ref]}"))
                else:
                    used[ref] = f"trigger.gpiod.{name}.{ch}"
        for name in ("focus_lines", "feedback_lines"):
            for ch in sorted(getattr(self, name)):
                if ch not in self.release_lines:
                    what = name.removesuffix("_lines")
                    out.append(((name, str(ch)), f"channel {ch} has a {what} line but no release line"))
        raise_problems(type(self).__name__, out)
        return self


class EsperConfig(Section):
    """ESPER TriggerBoxes (their documented serial protocol): one serial port per daisy-chained box, in chain order.

    Global channel ``c`` is output ``c % channels_per_box`` of box ``c // channels_per_box``.
    """

    ports: Annotated[tuple[str, ...], Names()] = ("/dev/ttyACM0",)
    """One serial port per box, in chain order."""
    channels_per_box: Annotated[int, Integer(1, 64)] = 6
    """Outputs per box."""
    baud: Annotated[int, Integer(1200, 4_000_000)] = 115200
    """Serial speed in baud."""
    ack_timeout_ms: Ms = 50.0
    """How long to wait for a box's ``tenFour`` or data line, in milliseconds (in a file it defaults to
    ``timeouts.trigger_ack_ms``)."""

    @property
    def n_channels(self) -> int:
        """The outputs of the whole chain."""
        return len(self.ports) * self.channels_per_box


class UsbRelayConfig(Section):
    """Stock HID USB relay boards ("USBRelay1/2/4/8", V-USB firmware, 16c0:05df; see :mod:`rig.triggers.usbrelay`),
    told apart by the 5-character serial in their feature report.

    Global channel ``c`` is relay ``c % channels_per_board + 1`` of board ``serials[c // channels_per_board]``.
    """

    vendor_id: Annotated[int, Integer(0, 0xFFFF)] = 0x16C0
    """The USB vendor id (the V-USB shared id the stock boards enumerate with)."""
    product_id: Annotated[int, Integer(0, 0xFFFF)] = 0x05DF
    """The USB product id (V-USB's shared HID id)."""
    serials: Annotated[tuple[str, ...], Names()] | None = None
    """The boards' serials (as ``usbrelay`` lists them: 5 characters from the feature report, never the USB
    descriptor), in channel order; ``None``: the one board plugged in (two are an error)."""
    channels_per_board: Annotated[int, Integer(1, 8)] = 8
    """Relays used per board (the product string says how many a board has: ``USBRelay2`` has 2)."""

    @field_validator("serials")
    @classmethod
    def _serials_fit_the_report(cls, v: tuple[str, ...] | None) -> tuple[str, ...] | None:
        out: list[tuple[tuple[str | int, ...], str]] = [
            ((i,), f"must be 1-5 letters or digits (the board's report holds 5 bytes), got {s!r}")
            for i, s in enumerate(v or ()) if not _RELAY_SERIAL_RE.match(s)]
        raise_problems("serials", out)
        return v

    @property
    def n_boards(self) -> int:
        """How many boards the channels span."""
        return len(self.serials) if self.serials else 1

    @property
    def n_channels(self) -> int:
        """The relays of all boards."""
        return self.n_boards * self.channels_per_board


class Ch340RelayConfig(Section):
    """Stock CH340 serial relay modules (LCUS-1/2/4/8), one serial port per board (see :mod:`rig.triggers.ch340`).

    Global channel ``c`` is relay ``c % channels_per_board + 1`` of board ``c // channels_per_board``.
    """

    ports: Annotated[tuple[str, ...], Names()] = ("/dev/ttyUSB0",)
    """One serial port per board, in channel order."""
    channels_per_board: Annotated[int, Integer(1, 8)] = 4
    """Relays per board (1, 2, 4 or 8 on the common modules)."""
    baud: Annotated[int, Integer(1200, 115_200)] = 9600
    """Serial speed in baud (the modules' published rate is 9600)."""

    @property
    def n_channels(self) -> int:
        """The relays of all boards."""
        return len(self.ports) * self.channels_per_board


class FeedbackConfig(Section):
    """X-contact (flash-sync) feedback inputs on a GPIO chip for the serial and USB trigger backends (the gpiod
    backend has its own, ``trigger.gpiod.feedback_lines``): each camera's shutter-open edge, kernel-timestamped.
    The only way a CH340 relay board's fire can be checked: the boards acknowledge nothing."""

    chip: Word = "/dev/gpiochip0"
    """The GPIO chip of the inputs."""
    lines: LineMap = Field(default_factory=dict)
    """``channel -> input offset``: the camera on trigger channel ``channel`` has its X-contact on that line."""
    timeout_ms: Ms = 500.0
    """How long after the last release a fire waits for the X-contact edges, in milliseconds."""
    consumer: Word = "hairbooth-feedback"
    """The label ``gpioinfo`` shows for the lines."""


class TriggerConfig(Section):
    """How the cameras are fired: the backend, the pulse and focus timing, per-channel delays, backend sections."""

    backend: Annotated[str, Text(choices=TRIGGER_BACKENDS)] = "gpiod"
    """The trigger output: ``"gpiod"``, ``"esper"``, ``"usb"`` or ``"ch340"``; its section must exist when cameras use
    channels."""
    simulated: Annotated[bool, Flag()] = False
    """Run the real adapter of ``backend`` over a simulated transport (the wiring in ``ui`` passes one from
    ``hwmocks``)."""
    pulse_ms: Annotated[float, Number(0, 1000, lo_open=True)] = 50.0
    """How long a release line stays asserted, in milliseconds."""
    focus_lead_ms: Annotated[float, Number(0, 5000)] = 200.0
    """How long focus (half-press) is held before the release, in milliseconds."""
    channel_delays_ms: Annotated[dict[int, float], ChannelMap(Number(0, 1000))] = Field(default_factory=dict)
    """``channel -> extra release delay`` in milliseconds (to even out cameras with a longer shutter lag)."""
    gpiod: GpiodConfig | None = None
    """The GPIO outputs (``backend = "gpiod"``)."""
    esper: EsperConfig | None = None
    """The serial trigger boxes (``backend = "esper"``)."""
    usb: UsbRelayConfig | None = None
    """The USB relay board (``backend = "usb"``)."""
    ch340: Ch340RelayConfig | None = None
    """The CH340 serial relay boards (``backend = "ch340"``)."""
    feedback: FeedbackConfig | None = None
    """X-contact feedback inputs for the ``esper``, ``usb`` and ``ch340`` backends (``None``: none)."""

    def section(self) -> GpiodConfig | EsperConfig | UsbRelayConfig | Ch340RelayConfig | None:
        """The section of the selected backend (``None`` if the config has none)."""
        return {"gpiod": self.gpiod, "esper": self.esper, "usb": self.usb, "ch340": self.ch340}[self.backend]


class ReplayConfig(Section):
    """Replay cameras (``cameras.backend = "replay"``): serve a recorded shoot's images as if just taken."""

    shoot_dir: PathValue | None = None
    """The recorded shoot to replay."""
    shutter_lag_ms: Annotated[float, Number(0, 2000)] = 97.0
    """The simulated trigger-to-exposure lag, in milliseconds."""
    shutter_jitter_ms: Annotated[float, Number(0, 500)] = 7.0
    """The Gaussian sigma of that lag from shot to shot, in milliseconds."""
    body_lag_spread_ms: Annotated[float, Number(0, 500)] = 4.0
    """The Gaussian sigma of each body's own mean lag around ``shutter_lag_ms``, in milliseconds (what
    ``hairbooth rig test-trigger --measure-lag`` measures and ``--write-delays`` evens out)."""
    processing_s: Annotated[float, Number(0, 60)] = 0.3
    """From the exposure to the file on the body's card, in seconds (mean)."""
    processing_jitter_s: Annotated[float, Number(0, 10)] = 0.05
    """The Gaussian sigma of that time, in seconds."""
    event_slot_s: Annotated[float, Number(0, 60)] | None = None
    """How long one camera's new-file event holds its USB bus, in seconds (a bus serves its cameras' events
    one after another); ``None``: the frame's bytes at ``bus_mb_per_s``."""
    clock_offset_max_s: Annotated[float, Number(0, 86_400)] = 30.0
    """The bodies' clocks start up to this many seconds off the host's (uniform, seeded), in seconds."""
    clock_drift_ppm: Annotated[float, Number(0, 10_000)] = 20.0
    """The Gaussian sigma of the bodies' clock drift, in parts per million."""
    bus_mb_per_s: Annotated[float, Number(0, 10_000, lo_open=True)] = 18.0
    """The simulated download bandwidth of one USB bus, in megabytes per second."""
    seed: Annotated[int, Integer(0, 2**63 - 1)] = 0
    """The seed of the jitter."""
    frame_scale: Annotated[int, Integer(1, 16)] = 1
    """The bodies write full-size frames, this whole multiple of the recorded size (4: 18 MP, 6-9 MB JPEGs)."""


DEFAULT_SETTINGS = CameraSettings(iso=100, aperture="8", shutter="1/125", capture_target="card", image_format="jpeg")


WhiteBalance = Annotated[str, Text(pattern=_WHITE_BALANCE_RE, what='a preset name ("Daylight") or Kelvin ("5500K")')]
"""A white-balance preset or a colour temperature in Kelvin."""


class _SettingsTable(Section):
    """The checks of ``[cameras.settings]``; a key left out takes its value from :data:`DEFAULT_SETTINGS`."""

    iso: Annotated[int, Integer(25, 409_600)] = DEFAULT_SETTINGS.iso
    aperture: Annotated[str, Text(pattern=_APERTURE_RE, what='an f-number string like "8" or "5.6"')] = (
        DEFAULT_SETTINGS.aperture)
    shutter: Annotated[str, Text(pattern=_SHUTTER_RE, what='a shutter string like "1/125" or "2"')] = (
        DEFAULT_SETTINGS.shutter)
    capture_target: Annotated[str, Text(choices=CAPTURE_TARGETS)] = DEFAULT_SETTINGS.capture_target
    image_format: Annotated[str, Text(choices=IMAGE_FORMATS)] = DEFAULT_SETTINGS.image_format
    white_balance: WhiteBalance | None = None
    """A white-balance preset as the bodies name it, or a colour temperature ``"5500K"`` (None: not checked)."""
    picture_style: Word | None = None
    """Picture style (``"Neutral"``, ``"Faithful"``; None: not checked)."""
    focus_mode: Word | None = None
    """Focus mode (``"Manual"`` or ``"MF"`` for a booth; None: not checked)."""
    drive_mode: Word | None = None
    """Drive mode (``"Single"``; None: not checked)."""
    image_quality: Word | None = None
    """The JPEG's size and quality (``"Large Fine"``; None: not checked)."""
    mirror_lockup: Annotated[bool, Flag()] | None = None
    """Mirror lock-up on every body that has it (None: not checked)."""


def _camera_settings(v: Any) -> CameraSettings:
    """A :class:`CameraSettings` or a settings table, checked, as :class:`CameraSettings`."""
    if isinstance(v, CameraSettings):
        v = v.to_json()
    return CameraSettings(**_SettingsTable.model_validate(v).model_dump())


class CamerasConfig(Section):
    """Camera backend and the settings every camera is checked against before a shot."""

    backend: Annotated[str, Text(choices=CAMERA_BACKENDS)] = "gphoto2"
    """``"gphoto2"`` (DSLRs), ``"aravis"`` (machine vision) or ``"replay"`` (a recorded shoot)."""
    settings: Annotated[CameraSettings, PlainValidator(_camera_settings)] = DEFAULT_SETTINGS
    """ISO, aperture, shutter, capture target and image format every camera must have; white balance, picture
    style, focus and drive mode, image quality and mirror lock-up where given."""
    max_downloads_per_bus: Annotated[int, Integer(1, 64)] = 2
    """Concurrent downloads on one USB bus."""
    keepalive_s: Annotated[float, Number(0, 3600, lo_open=True)] = 30.0
    """Period of the cheap call that stops idle cameras from sleeping, in seconds."""
    delete_after_download: Annotated[bool, Flag()] = False
    """Delete a frame from the card once it is safely stored."""
    hotplug_poll_s: Annotated[float, Number(0, 600)] = 2.0
    """How often the USB ports are scanned for cameras that left or came back (re-bound by serial), in seconds
    (udev events, where there are any, answer sooner); ``0``: no hot-plug (a lost camera stays offline)."""
    replay: ReplayConfig | None = None
    """The replay backend's parameters (a file with ``backend = "replay"`` always has them)."""


class TimeoutsConfig(Section):
    """Deadlines of the capture daemon: camera open, frame event, download, trigger acknowledgement, whole shot."""

    camera_open_s: Seconds = 10.0
    """Connect a camera and check its serial, in seconds."""
    frame_s: Seconds = 5.0
    """From the trigger to the camera's new-frame event, in seconds."""
    download_s: Seconds = 30.0
    """One frame's download, in seconds."""
    trigger_ack_ms: Ms = 50.0
    """A trigger device's acknowledgement, in milliseconds."""
    max_capture_spread_ms: Ms = 20.0
    """The largest first-to-last exposure-time spread of a shot, in milliseconds, checked on the cameras whose
    exposure the trigger's X-contact feedback measured (sync ``feedback``): a camera outside is rejected (one
    that fired late blurs the reconstruction of moving hair)."""
    clock_tolerance_s: Seconds = 2.0
    """How far a camera's EXIF exposure time (its clock, corrected by the offset read back at arm) may fall
    outside the shot window — trigger to ``frame_s`` after it — before the frame is rejected, in seconds
    (sync ``exif``: a coarse check that the frame is this shot's, not a measure of sync)."""
    shot_s: Annotated[float, Number(0, 3600, lo_open=True)] = 120.0
    """A whole shot, trigger to last frame stored, in seconds."""
    reconnect_s: Annotated[float, Number(0, 600)] = 30.0
    """How long a shot waits for a camera that dropped off USB to be re-bound and hand over the frame on its
    card, in seconds (``0``: a dropped camera fails the shot at once)."""


class PipelineConfig(Section):
    """The pipeline queue: how many stored shoots may wait for the reconstruction."""

    max_queued_jobs: Annotated[int, Integer(1, 100_000)] = 20
    """At most this many jobs wait in the queue; a hair shoot stored beyond it is kept and marked ``deferred``, and
    queued once the queue has room again (the booth says that processing is behind)."""
    scheduler: SchedulerAddress | None = None
    """The Dask scheduler the pipeline worker submits each job's tasks to, ``tcp://HOST:PORT`` (``None`` and no
    ``scheduler_file``: the pipeline runs in the daemon's own process). Every worker must see the store at the
    same path."""
    scheduler_file: PathValue | None = None
    """The file ``dask scheduler --scheduler-file`` writes, naming the scheduler (instead of ``scheduler``)."""
    scheduler_timeout_s: Seconds = 10.0
    """How long connecting to the scheduler may take before the job fails, in seconds."""

    @model_validator(mode="after")
    def _one_scheduler(self) -> PipelineConfig:
        if self.scheduler is not None and self.scheduler_file is not None:
            raise_problems(type(self).__name__, [(("scheduler_file",), "give scheduler or scheduler_file, not both")])
        return self


class ApiConfig(Section):
    """The daemon's HTTP API: where it listens and the scrypt hashes of the booth/console secrets (never plain)."""

    host: Word = "127.0.0.1"
    """The listen address."""
    port: Annotated[int, Integer(1, 65535)] = 8080
    """The listen port."""
    booth_token_hash: Annotated[str, SecretHash()] | None = None
    """Hash of the booth page's token (``None``: no booth token)."""
    console_token_hash: Annotated[str, SecretHash()] | None = None
    """Hash of the technician console's token (``None``: no console token)."""
    console_password_hash: Annotated[str, SecretHash()] | None = None
    """Hash of the console login password (``None``: no console login)."""
    booth_shots_per_minute: Annotated[int, Integer(1, 600)] = 6
    """How many shots the booth (its page or token) may start within any one minute; beyond it a shot is refused
    (429) until the minute has passed. The console is not limited."""
    pairing_code_s: Annotated[float, Number(10, 3600)] = 300.0
    """How long a pairing code shown in the console stays valid, in seconds (each code works once)."""
    booth_session_days: Annotated[float, Number(0, 3650, lo_open=True)] = 365.0
    """How long a paired booth kiosk keeps its session, in days; then it shows "not paired" again."""
    max_paired_booths: Annotated[int, Integer(1, 1000)] = 20
    """How many booth kiosks may be paired at once; pairing one more is refused until one is unpaired in the console."""
    trusted_proxies: Annotated[tuple[str, ...], Networks()] = ()
    """Addresses or CIDR networks of reverse proxies in front of the daemon: only a request from one of them
    has its ``X-Forwarded-For`` read for the client's address (the login and token limits count per client
    address). Empty (the default): the socket peer is the client."""


class RigConfig(Section):
    """The whole rig. ``cameras`` are in position order; ``source`` names the file (or ``"<string>"``).

    Across sections: serials, positions and trigger channels are unique, every channel a camera uses is
    driven by the selected trigger backend, and every ``trigger.channel_delays_ms`` channel is used.
    """

    rig_id: RigId
    """The rig's name (1-64 letters, digits, '.', '_' or '-'), written into every shoot."""
    store_dir: PathValue
    """Where shoots are stored (one folder per shoot); ``store.path`` in the file."""
    calibration_dir: PathValue | None = None
    """The COLMAP model of the rig (``None``: none); ``store.calibration`` in the file."""
    store_group: GroupName | None = None
    """The group given every folder and file of the store, for a separate processing user (``None``: the
    daemon's own group); ``store.group`` in the file. Folders are 0750 and files 0640 either way."""
    cameras: tuple[CameraEntry, ...] = ()
    """The ``[[camera]]`` entries, at least one."""
    trigger: TriggerConfig = Field(default_factory=TriggerConfig)
    """The ``[trigger]`` section."""
    camera_backend: CamerasConfig = Field(default_factory=CamerasConfig)
    """The ``[cameras]`` section."""
    timeouts: TimeoutsConfig = Field(default_factory=TimeoutsConfig)
    """The ``[timeouts]`` section."""
    api: ApiConfig = Field(default_factory=ApiConfig)
    """The ``[api]`` section."""
    pipeline: PipelineConfig = Field(default_factory=PipelineConfig)
    """The ``[pipeline]`` section."""
    nodes: tuple[NodeEntry, ...] = ()
    """The ``[[node]]`` entries: capture nodes serving some cameras over the LAN (none: every camera is local)."""
    source: str = "<string>"
    """What the config was read from, for messages."""

    @field_validator("cameras", mode="after")
    @classmethod
    def _by_position(cls, cameras: tuple[CameraEntry, ...]) -> tuple[CameraEntry, ...]:
        return tuple(sorted(cameras, key=lambda c: c.position))

    @model_validator(mode="after")
    def _sections_agree(self) -> RigConfig:
        raise_problems(type(self).__name__, rig_problems(self.cameras, self.trigger) + node_problems(self.cameras, self.nodes))
        return self

    def node_of(self, serial: str) -> NodeEntry | None:
        """The node serving camera ``serial`` (None: a camera on the daemon's own host)."""
        for n in self.nodes:
            if serial in n.cameras:
                return n
        return None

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

    def trigger_channels(self) -> dict[int, tuple[CameraEntry, ...]]:
        """``{trigger channel: cameras}`` of the hardware-triggered cameras (several on one channel share its
        output through a splitter cable)."""
        out: dict[int, list[CameraEntry]] = {}
        for c in self.cameras:
            if c.trigger_channel is not None:
                out.setdefault(c.trigger_channel, []).append(c)
        return {ch: tuple(v) for ch, v in out.items()}


def node_problems(cameras: Sequence[CameraEntry | None], nodes: Sequence[NodeEntry | None],
                  ) -> list[tuple[tuple[str | int, ...], str]]:
    """Checks of the ``[[node]]`` entries against the cameras, as ``(key path, message)``: unique names and URLs,
    every listed serial a configured camera on one node only, exactly one token source."""
    out: list[tuple[tuple[str | int, ...], str]] = []
    serials = {c.serial for c in cameras if c is not None}
    complete = all(c is not None for c in cameras)
    names: dict[str, int] = {}
    urls: dict[str, int] = {}
    held: dict[str, int] = {}
    for i, n in enumerate(nodes):
        if n is None:
            continue
        for seen, key, value in ((names, "name", n.name), (urls, "url", n.url.rstrip("/"))):
            if value in seen:
                out.append((("node", i, key), f"duplicate of node[{seen[value]}]"))
            seen.setdefault(value, i)
        if (n.token_env is None) == (n.token_file is None):
            out.append((("node", i, "token_env"), "give exactly one of token_env or token_file (the node's token)"))
        for s in n.cameras:
            if complete and s not in serials:
                out.append((("node", i, "cameras"), f"no [[camera]] has serial {s!r}"))
            elif s in held:
                out.append((("node", i, "cameras"), f"camera {s} is also on node[{held[s]}]"))
            held.setdefault(s, i)
    return out


def rig_problems(
    cameras: Sequence[CameraEntry | None], trigger: TriggerConfig | None,
) -> list[tuple[tuple[str | int, ...], str]]:
    """Checks across cameras and trigger, as ``(key path, message)``: unique serials and positions, channels the
    backend can drive, delays only for used channels. Cameras may share a channel (one output, a splitter
    cable: they fire together, with its one delay), but not one with an X-contact feedback line, whose one edge
    could not tell their exposures apart.

    ``cameras`` may hold ``None`` for entries that failed their own checks (skipped, indices kept) and
    ``trigger`` may be None (the trigger section had problems): the checks that can still be made are made,
    so one pass over a file reports as much as possible.
    """
    out: list[tuple[tuple[str | int, ...], str]] = []
    if not cameras:
        return [(("camera",), "at least one [[camera]] is required")]
    first: dict[str, dict[Any, int]] = {"serial": {}, "position": {}}
    sharing: dict[int, list[int]] = {}  # channel -> the cameras wired to it
    for i, c in enumerate(cameras):
        if c is None:
            continue
        for attr, seen in first.items():
            v = getattr(c, attr)
            if v in seen:
                out.append((("camera", i, attr), f"duplicate of camera[{seen[v]}]"))
            else:
                seen[v] = i
        if c.trigger_channel is not None:
            sharing.setdefault(c.trigger_channel, []).append(i)
    if trigger is None:
        return out
    used = {ch: idx[0] for ch, idx in sharing.items()}
    if used:
        section = trigger.section()
        if section is None:
            out.append((("trigger", trigger.backend), f"missing section (trigger.backend = {trigger.backend!r} "
                                                      f"drives the cameras' trigger channels)"))
        for ch, i in sorted(used.items(), key=lambda kv: kv[1]):
            key: tuple[str | int, ...] = ("camera", i, "trigger_channel")
            if isinstance(section, GpiodConfig):
                if ch not in section.release_lines:
                    out.append((key, f"channel {ch} has no line in trigger.gpiod.release_lines"))
                elif section.focus_lines and ch not in section.focus_lines:
                    out.append((key, f"channel {ch} has no line in trigger.gpiod.focus_lines"))
            elif isinstance(section, EsperConfig) and ch >= section.n_channels:
                out.append((key, f"channel {ch} exceeds the {section.n_channels} outputs of trigger.esper "
                                 f"({len(section.ports)} box(es) x {section.channels_per_box})"))
            elif isinstance(section, UsbRelayConfig) and ch >= section.n_channels:
                out.append((key, f"channel {ch} exceeds the {section.n_channels} relays of trigger.usb "
                                 f"({section.n_boards} board(s) x {section.channels_per_board})"))
            elif isinstance(section, Ch340RelayConfig) and ch >= section.n_channels:
                out.append((key, f"channel {ch} exceeds the {section.n_channels} relays of trigger.ch340 "
                                 f"({len(section.ports)} board(s) x {section.channels_per_board})"))
    if all(c is not None for c in cameras):
        for ch in sorted(trigger.channel_delays_ms):
            if ch not in used:
                out.append((("trigger", "channel_delays_ms", str(ch)), f"no camera uses channel {ch}"))
        for ch in sorted(trigger.feedback.lines if trigger.feedback is not None else ()):
            if ch not in used:
                out.append((("trigger", "feedback", "lines", str(ch)), f"no camera uses channel {ch}"))
    section = trigger.section()
    feedback = set(trigger.feedback.lines if trigger.feedback is not None else ())
    if isinstance(section, GpiodConfig):
        feedback |= set(section.feedback_lines)
    for ch in sorted(feedback):
        if len(sharing.get(ch, ())) > 1:
            names = ", ".join(f"camera[{i}]" for i in sharing[ch])
            out.append((("camera", sharing[ch][1], "trigger_channel"),
                        f"channel {ch} is shared by {names} but has an X-contact feedback line, whose one edge cannot "
                        f"tell their exposures apart (give each camera its own channel, or drop that feedback line)"))
    if trigger.feedback is not None and trigger.backend == "gpiod":
        out.append((("trigger", "feedback"), "the gpiod backend reads its X-contact inputs from "
                                             "trigger.gpiod.feedback_lines (this section is for esper, usb and ch340)"))
    return out
