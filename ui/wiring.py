"""Config -> objects: the one place that picks real device adapters or the simulated ones from ``hwmocks``.

``capture`` and ``rig`` never import ``hwmocks`` (checked by import-linter); this module does, so a mock
rig runs the *real* daemon, the real trigger adapter and the real camera worker code, with only the
transport underneath simulated:

- ``trigger.simulated = true``: the real adapter of ``trigger.backend`` over a simulated transport — a
  fake ``gpiod`` module (:class:`hwmocks.devices.fake_gpiod.FakeGpiod`), a chain of stock ESPER TriggerBoxes on
  pseudo-terminals (:class:`~hwmocks.devices.esper_box.EsperChain`) or a pyusb backend board
  (:class:`~hwmocks.devices.usb_board.UsbRelayBus` of stock HID relay boards); its ``on_release(channels, t_ns)`` is the
  replay cameras' shutter, and the replay bodies close their X-contacts (``ReplayRig.on_exposure``) on the
  simulated feedback inputs (the gpiod chip's, or a fake chip for ``[trigger.feedback]``).
- ``cameras.backend = "replay"``: :class:`hwmocks.devices.replay.ReplayRig` serving a recorded shoot.
- otherwise :func:`rig.triggers.factory.build_trigger` / :func:`rig.cameras.factory.build_camera`.

Faults (``"drop:37"``, ``"box-no-ack:A"``, :func:`hwmocks.devices.faults.parse_fault`): camera faults go to
the replay rig; trigger faults strike the simulator at the first fire (so the shot sees them, not the
open): ``box-no-ack`` makes that ESPER box stop answering, ``usb-reset`` resets that USB relay board (by serial) once.

:func:`build_pipeline` returns the pipeline the queue runs (:func:`recon.pipeline.run_shoot`, a
:class:`capture.pipeline.Pipeline`), and :func:`mock_config` the configuration of a mock booth replaying a
recorded shoot.
"""

from __future__ import annotations

import functools
import json
import logging
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from capture.devices import RigDevices
from capture.errors import CaptureError
from capture.pipeline import Pipeline
from rig.cameras.ports import PortMap
from rig.config import RigConfig, parse_rig_config
from rig.errors import ConfigError
from rig.secrets import hash_secret
from rig.triggers.base import FireReport, TriggerOutput

if TYPE_CHECKING:
    from capture.daemon import Daemon

__all__ = ["build_daemon", "build_devices", "build_pipeline", "daemon_problems", "mock_config", "mock_config_toml",
           "pipeline_of"]

log = logging.getLogger(__name__)

TRIGGER_FAULTS = ("box-no-ack", "usb-reset")


# ---------------------------------------------------------------------------------------------- faults
def _parse_faults(faults: Sequence[Any]) -> list[Any]:
    if not faults:
        return []
    from hwmocks.devices.faults import parse_fault

    return [parse_fault(f) if isinstance(f, str) else f for f in faults]


class _FaultAtFire:
    """Delegates to a trigger output; runs the injected trigger faults just before its first fire."""

    def __init__(self, inner: TriggerOutput, actions: Sequence[Callable[[], None]]) -> None:
        self._inner = inner
        self._actions = list(actions)
        self.name = getattr(inner, "name", type(inner).__name__)
        self.channels = getattr(inner, "channels", ())

    def open(self) -> None:
        self._inner.open()

    def focus(self, channels: Sequence[int], on: bool) -> None:
        self._inner.focus(channels, on)

    def fire(self, channels: Sequence[int], *, pulse_ms: float, delays_ms: Mapping[int, float] | None = None) -> FireReport:
        actions, self._actions = self._actions, []
        for act in actions:
            act()
        return self._inner.fire(channels, pulse_ms=pulse_ms, delays_ms=delays_ms)

    def health(self) -> Any:
        return self._inner.health()

    def close(self) -> None:
        self._inner.close()

    def __getattr__(self, name: str) -> Any:  # wire_log() and other adapter extras
        return getattr(self._inner, name)


# ---------------------------------------------------------------------------------------------- devices
def _simulated_trigger(config: RigConfig, on_release: Callable[[tuple[int, ...], int], None] | None,
                       trigger_faults: Sequence[Any], closers: list[Callable[[], None]], replay: Any = None) -> TriggerOutput:
    from rig.triggers.factory import build_trigger

    t = config.trigger
    for f in trigger_faults:
        if {"box-no-ack": "esper", "usb-reset": "usb"}[f.kind] != t.backend:
            raise CaptureError(f"fault {f.kind} does not apply to the {t.backend} trigger backend")
    actions: list[Callable[[], None]] = []
    if t.backend == "gpiod":
        from hwmocks.devices.fake_gpiod import FakeGpiod

        if t.gpiod is None:
            raise ConfigError(config.source, ["trigger.gpiod: missing section (trigger.backend = 'gpiod')"])
        # with replay cameras the bodies close their own X-contacts when they expose (ReplayRig.on_exposure)
        fb = "camera" if replay is not None else True
        transport: Any = FakeGpiod.for_config(t.gpiod, on_release=on_release, feedback=fb)
        if replay is not None:
            replay.on_exposure = transport.close_contact
        named: dict[str, Any] = {}
    elif t.backend == "esper":
        from hwmocks.devices.esper_box import EsperChain

        if t.esper is None:
            raise ConfigError(config.source, ["trigger.esper: missing section (trigger.backend = 'esper')"])
        chain = EsperChain(len(t.esper.ports), t.esper.channels_per_box, on_release=on_release)
        closers.append(chain.close)
        transport = chain.ports
        named = {b.box_id: b for b in chain.boxes}
    elif t.backend == "ch340":
        from hwmocks.devices.ch340_relay import Ch340RelayChain

        if t.ch340 is None:
            raise ConfigError(config.source, ["trigger.ch340: missing section (trigger.backend = 'ch340')"])
        relays = Ch340RelayChain(len(t.ch340.ports), t.ch340.channels_per_board, baud=t.ch340.baud,
                                 on_release=on_release, names=t.ch340.ports)
        transport = relays.serial_factory
        named = {}
    else:
        from hwmocks.devices.usb_board import HidRelayBoard, UsbRelayBus

        if t.usb is None:
            raise ConfigError(config.source, ["trigger.usb: missing section (trigger.backend = 'usb')"])
        n = t.usb.channels_per_board
        size = next(k for k in (1, 2, 4, 8) if k >= n)  # the smallest stock board with that many relays
        serials = t.usb.serials or ("HB001",)
        bus = UsbRelayBus([HidRelayBoard(s, relays=size, channel_offset=i * n, address=7 + i)
                           for i, s in enumerate(serials)], on_release=on_release)
        transport = bus
        named = {b.serial: b for b in bus.boards}
        if len(bus.boards) == 1:
            named["usb"] = bus.boards[0]
    if trigger_faults:
        from hwmocks.devices.faults import apply_trigger_fault

        for f in trigger_faults:
            if f.target not in named:
                raise CaptureError(f"fault {f}: no trigger {'box' if t.backend == 'esper' else 'board'} {f.target!r} "
                                   f"(valid: {', '.join(sorted(named))})")
            actions.append(functools.partial(apply_trigger_fault, f, named))
    feedback = None
    if t.feedback is not None and t.backend != "gpiod":  # the serial / USB booth's X-contacts on a GPIO chip
        from hwmocks.devices.fake_gpiod import FakeGpiod

        feedback = FakeGpiod({t.feedback.chip: max(64, max(t.feedback.lines.values(), default=0) + 1)})
        for ch, off in t.feedback.lines.items():
            feedback.wire_contact(ch, t.feedback.chip, off)
        if replay is not None:
            replay.on_exposure = feedback.close_contact
    trigger = build_trigger(t, transport=transport, feedback_transport=feedback)
    return _FaultAtFire(trigger, actions) if actions else trigger


def _local_entries(config: RigConfig) -> tuple[Any, ...]:
    """The cameras on this host (not on a ``[[node]]``)."""
    return tuple(e for e in config.cameras if config.node_of(e.serial) is None)


def _wiring_problems(config: RigConfig) -> list[str]:
    """What :func:`build_devices` refuses before it builds anything (one line each, naming the key)."""
    from ui.nodes import node_token_problems

    problems = node_token_problems(config)
    if config.camera_backend.backend == "replay" and _local_entries(config):
        rp = config.camera_backend.replay
        if rp is None or rp.shoot_dir is None:
            problems.append("cameras.replay.shoot_dir: missing (the replay cameras need a recorded shoot)")
        if not config.trigger.simulated and any(e.trigger_channel is not None for e in config.cameras):
            problems.append("trigger.simulated: must be true with cameras.backend = 'replay' (replay cameras expose "
                            "when the simulated trigger fires)")
    t = config.trigger
    if t.simulated and getattr(t, t.backend) is None:
        problems.append(f"trigger.{t.backend}: missing section (trigger.backend = {t.backend!r})")
    return problems


def _replay_rig(config: RigConfig) -> Any:
    """The replay cameras of ``config`` serving its recorded shoot (read now); a shoot that cannot be read is a
    problem of ``cameras.replay.shoot_dir``."""
    from hwmocks.devices.replay import ReplayRig
    from hwmocks.errors import MockError

    rp = config.camera_backend.replay
    assert rp is not None and rp.shoot_dir is not None  # _wiring_problems
    try:
        return ReplayRig(rp.shoot_dir, _local_entries(config), shutter_lag_ms=rp.shutter_lag_ms,
                         shutter_jitter_ms=rp.shutter_jitter_ms, body_lag_spread_ms=rp.body_lag_spread_ms,
                         processing_s=rp.processing_s, processing_jitter_s=rp.processing_jitter_s,
                         event_slot_s=rp.event_slot_s, clock_offset_max_s=rp.clock_offset_max_s,
                         clock_drift_ppm=rp.clock_drift_ppm, bus_mb_per_s=rp.bus_mb_per_s, seed=rp.seed,
                         frame_scale=rp.frame_scale,
                         old_frames=2)  # an earlier session's files on every card, as on a real booth
    except MockError as exc:
        raise ConfigError(config.source, [f"cameras.replay.shoot_dir: {exc}"]) from None


def daemon_problems(config: RigConfig) -> list[str]:
    """Every reason the daemon of ``config`` would refuse to start, one line each naming its key: the store must
    be a folder it can create and write (:func:`capture.store.store_problems`, of ``store.group``), the devices'
    wiring must hold (a replay rig's shoot is read). :func:`build_daemon` refuses a config with any (one
    :class:`~rig.errors.ConfigError` listing them), ``hairbooth rig check`` lists them. Opens no device."""
    from capture.store import store_problems

    problems = store_problems(config.store_dir, config.store_group)
    wiring = _wiring_problems(config)
    if not wiring and config.camera_backend.backend == "replay" and _local_entries(config):
        try:
            close = getattr(_replay_rig(config), "close", None)
        except ConfigError as exc:
            wiring = list(exc.problems)
        else:
            if close is not None:
                close()
    return problems + wiring


def build_devices(config: RigConfig, *, faults: Sequence[Any] = ()) -> RigDevices:
    """The trigger and cameras of ``config`` (real or simulated, see the module docstring), faults applied."""
    parsed = _parse_faults(faults)
    cam_faults = [f for f in parsed if f.kind not in TRIGGER_FAULTS]
    trig_faults = [f for f in parsed if f.kind in TRIGGER_FAULTS]
    closers: list[Callable[[], None]] = []
    unavailable: dict[str, str] = {}
    problems = _wiring_problems(config)
    if problems:
        raise ConfigError(config.source, problems)
    try:
        cb = config.camera_backend
        on_release = None
        replay = None
        presence: Callable[[], set[str] | None] | None = None
        local = _local_entries(config)
        cameras: dict[str, Any] = {}
        if not local:
            if cam_faults:
                raise CaptureError("camera faults are injected into replay cameras on this host; every camera is on a "
                                   "node here (node faults: node-down:K, node-restart:K)")
        elif cb.backend == "replay":
            replay = _replay_rig(config)
            for f in cam_faults:
                replay.inject(f)
            # ReplayRig.cameras is a tuple of ReplayCamera (the brief said serial -> Camera): key them by serial
            cameras = {c.serial: c for c in replay.cameras}
            on_release = replay.on_release
            presence = replay.present_ports
            close = getattr(replay, "close", None)
            if close is not None:
                closers.append(close)
        else:
            if cam_faults:
                raise CaptureError("camera faults can only be injected into replay cameras (cameras.backend = 'replay')")
            from rig.cameras.factory import build_camera

            for e in local:
                try:
                    cameras[e.serial] = build_camera(e, cb.backend)
                except Exception as exc:  # reported as that camera's open error by RigDevices
                    unavailable[e.serial] = f"cannot be built: {' '.join(str(exc).split())}"
                    continue
                if hasattr(cameras[e.serial], "open_timeout_s"):  # one camera's search has its own deadline
                    cameras[e.serial].open_timeout_s = float(config.timeouts.camera_open_s)
            if cb.backend == "gphoto2":
                presence = _gphoto_presence
        if config.nodes:
            from ui.nodes import NodeRelease, node_presence, remote_cameras

            remote, clients = remote_cameras(config)
            cameras.update(remote)
            closers.extend(c.close for c in clients.values())
            presence = node_presence(clients, cameras, presence)
            if config.trigger.simulated and replay is None:  # mock nodes: their replay bodies hear the release
                replay = NodeRelease(clients)
                on_release = replay.on_release
                closers.append(replay.close)
        if config.trigger.simulated:
            trigger = _simulated_trigger(config, on_release, trig_faults, closers, replay)
        else:
            if trig_faults:
                raise CaptureError("trigger faults need a simulated trigger (trigger.simulated = true)")
            from rig.triggers.factory import build_trigger

            trigger = build_trigger(config.trigger)
    except BaseException:
        for c in closers:  # a simulator already started must not outlive a failed build
            c()
        raise
    return RigDevices(config, trigger, cameras, closers=closers, unavailable=unavailable, presence=presence,
                      port_map=PortMap(Path(config.store_dir) / "camera-ports.json"))


def _gphoto_presence() -> set[str]:
    """The USB ports libgphoto2 detects now (hot-plug scan; imports gphoto2 on first use)."""
    from rig.cameras.gphoto import _load_gp, shared_ports

    return shared_ports(_load_gp(None)).present_ports()


# ---------------------------------------------------------------------------------------------- pipeline
def build_pipeline() -> Pipeline:
    """The pipeline the queue runs: :func:`recon.pipeline.run_shoot` (imported on first use: it loads the
    reconstruction code, which a command that never runs a job does not need)."""
    from recon.pipeline import run_shoot

    return run_shoot


def pipeline_of(config: RigConfig) -> Pipeline:
    """:func:`build_pipeline`'s, in this process; with ``pipeline.scheduler`` or ``pipeline.scheduler_file``
    in ``config``, each job's work on that Dask cluster (:class:`recon.cluster.ClusterPipeline`)."""
    p = config.pipeline
    if p.scheduler is None and p.scheduler_file is None:
        return build_pipeline()
    from recon.cluster import ClusterPipeline, SchedulerSpec

    return ClusterPipeline(SchedulerSpec(p.scheduler, p.scheduler_file, p.scheduler_timeout_s))


# ---------------------------------------------------------------------------------------------- mock booth
def mock_config_toml(
    shoot_dir: str | Path,
    store_dir: str | Path,
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    booth_token: str | None = None,
    console_token: str | None = None,
    trigger_backend: str = "gpiod",
) -> str:
    """The rig config (TOML) of a mock booth replaying ``shoot_dir``: its cameras (those with an image), its
    calibration, a simulated trigger, replay cameras, scrypt hashes of the given tokens."""
    from recon.shoot import load_shoot
    from studio.rig import RigCamera, VirtualRig

    shoot = load_shoot(shoot_dir, verify_checksums=False)
    cams = []
    for k, rec in enumerate(sorted(shoot.manifest.ok_cameras, key=lambda c: c.position)):
        image = shoot.colmap_image(rec)
        cams.append(RigCamera(rec.position, rec.serial, k, shoot.calibration.camera_of(image), image))
    if not cams:
        raise CaptureError(f"{shoot_dir}: the shoot has no camera with an image to replay")
    virtual = VirtualRig(f"mock-{shoot.manifest.rig_id}"[:64], tuple(cams))
    root = Path(shoot_dir).resolve()
    text = virtual.toml(store_dir=Path(store_dir).resolve(), replay_dir=root, trigger_backend=trigger_backend,
                        calibration_dir=root / shoot.manifest.calibration_dir, api_port=port)
    api = [f"host = {json.dumps(host)}"]
    for key, token in (("booth_token_hash", booth_token), ("console_token_hash", console_token)):
        if token:
            api.append(f"{key} = {json.dumps(hash_secret(token))}")
    text = re.sub(r'^host = ".*"$', "\n".join(api), text, count=1, flags=re.M)
    # replay bodies re-enumerate within seconds (the unplug fault): scan their simulated ports often
    text = re.sub(r"^\[cameras\]$", "[cameras]\nhotplug_poll_s = 0.5", text, count=1, flags=re.M)
    # ... and come back within 3 s (unplug:CAM), so a mock shot waits 6 s for one, not a real booth's 30 s
    text = re.sub(r"^\[timeouts\]$", "[timeouts]\nreconnect_s = 6.0", text, count=1, flags=re.M)
    # the replay bodies' X-contact times carry their simulated shutter lags (per-shot jitter and each body's own
    # mean, both Gaussian, neither evened out by channel delays in a mock booth): allow ~10 sigma of the jitter
    # so a healthy mock shot is not flagged by chance, while a body firing far off still is
    jitter = re.search(r"^shutter_jitter_ms = ([0-9.]+)$", text, flags=re.M)
    m = re.search(r"^max_capture_spread_ms = ([0-9.]+)$", text, flags=re.M)
    if jitter and m:
        spread = max(float(m.group(1)), 10.0 * float(jitter.group(1)))
        text = text[: m.start(1)] + f"{spread:g}" + text[m.end(1):]
    return text


def mock_config(shoot_dir: str | Path, store_dir: str | Path, **options: Any) -> RigConfig:
    """:func:`mock_config_toml` parsed (every option of it); the config of a mock booth replaying ``shoot_dir``."""
    text = mock_config_toml(shoot_dir, store_dir, **options)
    return parse_rig_config(text, source=f"mock booth for {Path(shoot_dir).resolve()}", base_dir=Path(shoot_dir).resolve())


def build_daemon(config: RigConfig, *, faults: Sequence[Any] = (), pipeline: Pipeline | None = None,
                 checkpoint: Callable[[str], None] | None = None, pipeline_worker: bool = True,
                 checks: bool = True) -> Daemon:
    """The whole daemon of ``config`` (devices, store, queue, events), not yet started.

    ``checks``: every stored hair shot is checked (:mod:`capture.checks`) before it is queued.

    ``pipeline`` replaces :func:`build_pipeline`'s (tests); ``pipeline_worker=False``: stored shoots are queued
    (persistently) but this process runs no pipeline job.
    """
    from capture.daemon import Daemon
    from capture.events import EventBus
    from capture.queue import PipelineQueue
    from capture.store import ShootStore

    problems = daemon_problems(config)
    if problems:
        raise ConfigError(config.source, problems)
    devices = build_devices(config, faults=faults)
    try:
        store = ShootStore(config.store_dir, group=config.store_group)
        events = EventBus()
        queue = PipelineQueue(store.queue_path, pipeline or pipeline_of(config), events=events, privacy=store.privacy)
    except BaseException:
        devices.close()
        raise
    from capture.checks import CheckConfig

    return Daemon(config, devices, store, queue, events, checkpoint=checkpoint, pipeline_worker=pipeline_worker,
                  checks=CheckConfig() if checks else None)
