"""Rig configuration: defaults, every problem kind with its key path, cross-checks, the check function."""

from __future__ import annotations

import copy
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from rig.config import (
    CameraEntry,
    EsperConfig,
    GpiodConfig,
    RigConfig,
    TriggerConfig,
    UnknownCameraError,
    check_rig_config,
    load_rig_config,
    parse_rig_config,
)
from rig.config.reading import MAX_NESTING, nested_deeper_than
from rig.errors import ConfigError
from rig.secrets import hash_secret

REPO = Path(__file__).resolve().parents[2]

MINIMAL = """
rig_id = "booth-a"
[store]
path = "store"
[[camera]]
serial = "SN000001"
position = 1
[[camera]]
serial = "SN000002"
position = 2
bus = "usb1"
"""

GPIOD = """
rig_id = "booth-a"
[store]
path = "/data/store"
[trigger]
backend = "gpiod"
pulse_ms = 30
[trigger.gpiod.release_lines]
"0" = 10
"1" = 11
"2" = 12
[trigger.gpiod.focus_lines]
"0" = 20
"1" = 21
"2" = 22
[[camera]]
serial = "SN000001"
position = 1
trigger_channel = 0
[[camera]]
serial = "SN000002"
position = 2
trigger_channel = 1
[[camera]]
serial = "SN000003"
position = 3
trigger_channel = 2
"""


def problems_of(text: str) -> list[str]:
    with pytest.raises(ConfigError) as ei:
        parse_rig_config(text)
    return ei.value.problems


def with_lines(text: str, section: str, *lines: str) -> str:
    """Put ``lines`` into table ``[section]`` (``""``: the top level), replacing keys of the same name there;
    a table the text lacks is appended at the end."""
    keys = {ln.split("=")[0].strip() for ln in lines if "=" in ln and not ln.startswith("[")}
    out: list[str] = list(lines) if section == "" else []
    current, placed = "", section == ""
    for ln in text.splitlines():
        head = ln.strip()
        if head.startswith("["):
            current = head if head.startswith("[[") else head.strip("[] ")
            out.append(ln)
            if current == section and not placed:
                out += lines
                placed = True
        elif not (current == section and "=" in ln and ln.split("=")[0].strip() in keys):
            out.append(ln)
    if not placed:
        out += [f"[{section}]", *lines]
    return "\n".join(out) + "\n"


def test_minimal_config_has_defaults_everywhere(tmp_path):
    (tmp_path / "rig.toml").write_text(MINIMAL)
    cfg = load_rig_config(tmp_path / "rig.toml")
    assert cfg.rig_id == "booth-a" and cfg.source == str(tmp_path / "rig.toml")
    assert cfg.store_dir == tmp_path / "store" and cfg.calibration_dir is None  # relative to the file's folder
    assert cfg.trigger == TriggerConfig() and cfg.trigger.backend == "gpiod" and cfg.trigger.pulse_ms == 50.0
    assert cfg.camera_backend.backend == "gphoto2" and cfg.camera_backend.settings.iso == 100
    assert cfg.timeouts.frame_s == 5.0 and cfg.api.port == 8080 and cfg.api.booth_token_hash is None
    assert [c.trigger_channel for c in cfg.cameras] == [None, None]  # software-triggered: no trigger section needed
    assert cfg.camera_by_serial("SN000002").bus == "usb1" and cfg.camera_by_position(1).serial == "SN000001"
    assert {b: [c.serial for c in cs] for b, cs in cfg.buses().items()} == {"usb0": ["SN000001"], "usb1": ["SN000002"]}
    with pytest.raises(UnknownCameraError, match="no camera with serial 'NOPE'") as ei:
        cfg.camera_by_serial("NOPE")
    assert isinstance(ei.value, KeyError)
    with pytest.raises(ValidationError, match="frozen"):
        cfg.rig_id = "other"  # type: ignore[misc]


def test_full_gpiod_config_and_lookups():
    cfg = parse_rig_config(GPIOD)
    assert cfg.store_dir == Path("/data/store") and cfg.trigger.pulse_ms == 30.0
    g = cfg.trigger.gpiod
    assert isinstance(g, GpiodConfig) and g.release_lines == {0: 10, 1: 11, 2: 12} and g.focus_lines[2] == 22
    assert g.chip == "/dev/gpiochip0" and g.consumer == "hairbooth" and g.feedback_chip is None
    assert cfg.trigger.section() is g
    assert sorted(cfg.trigger_channels()) == [0, 1, 2]


def test_the_example_config_is_valid():
    cfg = load_rig_config(REPO / "configs" / "example-rig.toml")
    assert check_rig_config(REPO / "configs" / "example-rig.toml") == []
    assert cfg.trigger.channel_delays_ms == {7: 0.5} and cfg.trigger.esper is not None and cfg.trigger.usb is not None
    assert cfg.calibration_dir == REPO / "configs" / "calibration"
    assert cfg.cameras[-1].trigger_channel is None


def test_unknown_keys_everywhere_with_suggestions():
    text = with_lines(GPIOD, "trigger", "pulse_sm = 3")
    text = with_lines(text, "trigger.gpiod.release_lines", "'x' = 1")
    text = with_lines(text, "", "rigid = 'x'")
    text = text.replace('serial = "SN000002"', 'serial = "SN000002"\nserail = "x"')
    text += "\n[bogus]\na = 1\n"
    probs = problems_of(text)
    assert "trigger.pulse_sm: unknown key (did you mean 'pulse_ms'?)" in probs
    assert "rigid: unknown key (did you mean 'rig_id'?)" in probs
    assert "camera[1].serail: unknown key (did you mean 'serial'?)" in probs
    assert "bogus: unknown key" in probs
    assert "trigger.gpiod.release_lines.x: key must be a channel number (an integer >= 0)" in probs


@pytest.mark.parametrize(
    ("section", "line", "problem"),
    [
        ("trigger", 'pulse_ms = "fast"', "trigger.pulse_ms: must be a number, got string 'fast'"),
        ("trigger", "simulated = 1", "trigger.simulated: must be true or false, got integer 1"),
        ("trigger", 'backend = "serial"', "trigger.backend: must be one of 'gpiod', 'esper', 'usb', 'ch340', got 'serial'"),
        ("trigger.gpiod", "chip = 0", "trigger.gpiod.chip: must be a string, got integer 0"),
        ("trigger.gpiod", "active_low = 'no'", "trigger.gpiod.active_low: must be true or false, got string 'no'"),
        ("trigger.gpiod.release_lines", '"5" = "a"',
         "trigger.gpiod.release_lines.5: must be a line offset or \"CHIP:OFFSET\" (e.g. \"gpiochip1:12\"), got 'a'"),
        ("", "rig_id = 7", "rig_id: must be a string, got integer 7"),
        ("", 'rig_id = "has space"', "rig_id: must be 1-64 letters, digits, '.', '_' or '-' (starting alphanumeric), "
                                      "got 'has space'"),
        ("store", "calibration = 3", "store.calibration: must be a path string, got integer 3"),
    ],
)
def test_type_problems_name_their_key(section, line, problem):
    assert problem in problems_of(with_lines(GPIOD, section, line))


@pytest.mark.parametrize(
    ("section", "line", "problem"),
    [
        ("trigger", "pulse_ms = 0", "trigger.pulse_ms: must be in (0, 1000], got 0"),
        ("trigger", "pulse_ms = 1000.5", "trigger.pulse_ms: must be in (0, 1000], got 1000.5"),
        ("trigger", "focus_lead_ms = -1", "trigger.focus_lead_ms: must be in [0, 5000], got -1"),
        ("trigger.channel_delays_ms", '"1" = 2000', "trigger.channel_delays_ms.1: must be in [0, 1000], got 2000"),
        ("trigger.gpiod.release_lines", '"9" = -1', "trigger.gpiod.release_lines.9: must be in [0, 65535], got -1"),
        ("api", "port = 70000", "api.port: must be in [1, 65535], got 70000"),
        ("timeouts", "frame_s = 0", "timeouts.frame_s: must be in (0, 600], got 0"),
        ("cameras", "max_downloads_per_bus = 0", "cameras.max_downloads_per_bus: must be in [1, 64], got 0"),
        ("cameras.settings", "iso = 3", "cameras.settings.iso: must be in [25, 409600], got 3"),
        ("cameras.settings", 'capture_target = "sd"', "cameras.settings.capture_target: must be one of 'card', 'ram', "
                                                      "got 'sd'"),
        ("cameras.replay", "bus_mb_per_s = 0", "cameras.replay.bus_mb_per_s: must be in (0, 10000], got 0"),
    ],
)
def test_range_problems(section, line, problem):
    probs = problems_of(with_lines(GPIOD, section, line))
    assert problem in probs, probs


def test_bad_camera_fields_and_duplicates():
    text = MINIMAL + '[[camera]]\nserial = "SN000001"\nposition = 2\n[[camera]]\nserial = "bad serial!"\nposition = -1\n'
    probs = problems_of(text)
    assert "camera[2].serial: duplicate of camera[0]" in probs
    assert "camera[2].position: duplicate of camera[1]" in probs
    assert "camera[3].serial: must be 1-64 letters, digits or '-', got 'bad serial!'" in probs
    assert "camera[3].position: must be in [0, 9999], got -1" in probs


def test_cameras_may_share_a_channel_and_channels_without_lines_are_named():
    shared = GPIOD.replace("trigger_channel = 2", "trigger_channel = 1")  # a splitter cable on output 1
    cfg = parse_rig_config(shared)
    assert {ch: [e.serial for e in cams] for ch, cams in cfg.trigger_channels().items()} == {
        0: ["SN000001"], 1: ["SN000002", "SN000003"]}
    text = shared + '[[camera]]\nserial = "SN000004"\nposition = 4\ntrigger_channel = 9\n'
    assert problems_of(text) == ["camera[3].trigger_channel: channel 9 has no line in trigger.gpiod.release_lines"]


def test_a_shared_channel_cannot_have_an_x_contact_feedback_line():
    shared = GPIOD.replace("trigger_channel = 2", "trigger_channel = 1")
    probs = problems_of(with_lines(shared, "trigger.gpiod", "feedback_lines = {1 = 31}"))
    assert probs == ["camera[2].trigger_channel: channel 1 is shared by camera[1], camera[2] but has an X-contact "
                     "feedback line, whose one edge cannot tell their exposures apart (give each camera its own "
                     "channel, or drop that feedback line)"]
    assert parse_rig_config(with_lines(shared, "trigger.gpiod", "feedback_lines = {0 = 30}"))  # unshared: fine


def test_gpiod_line_conflicts_and_missing_focus_line():
    text = GPIOD.replace('"2" = 22', "").replace('"1" = 11', '"1" = 10')
    text = with_lines(text, "trigger.gpiod", "feedback_lines = {0 = 20}")
    probs = problems_of(text)
    assert ("trigger.gpiod.release_lines.1: line offset 10 of /dev/gpiochip0 also used by trigger.gpiod.release_lines.0"
            in probs)
    # feedback on the output chip may not reuse an output line
    assert ("trigger.gpiod.feedback_lines.0: line offset 20 of /dev/gpiochip0 also used by trigger.gpiod.focus_lines.0"
            in probs)
    # cross-checks that need a valid gpiod section wait for it; fix the section and they show
    fixed = GPIOD.replace('"2" = 22', "")
    assert problems_of(fixed) == ["camera[2].trigger_channel: channel 2 has no line in trigger.gpiod.focus_lines"]


def test_gpiod_lines_span_chips():
    from rig.config import GpiodConfig

    cfg = GpiodConfig(release_lines={0: 3, 1: "gpiochip1:3", 2: "/dev/gpiochip2:0"}, focus_lines={0: 4, 1: "gpiochip1:4"},
                      feedback_lines={0: 3, 2: "gpiochip1:9"}, feedback_chip="/dev/gpiochip7")
    assert cfg.release_refs() == {0: ("/dev/gpiochip0", 3), 1: ("/dev/gpiochip1", 3), 2: ("/dev/gpiochip2", 0)}
    assert cfg.release_lines[1] == "/dev/gpiochip1:3"  # normalised to the device path
    assert cfg.feedback_refs() == {0: ("/dev/gpiochip7", 3), 2: ("/dev/gpiochip1", 9)}
    assert cfg.output_chips == ("/dev/gpiochip0", "/dev/gpiochip1", "/dev/gpiochip2")
    with pytest.raises(ConfigError) as ei:
        GpiodConfig(release_lines={0: "gpiochip1:3", 1: "/dev/gpiochip1:3", 2: "gpiochip1", 3: "x:99999"},
                    feedback_lines={0: "gpiochip1:3"})
    assert ei.value.problems == [
        'release_lines.2: must be a line offset or "CHIP:OFFSET" (e.g. "gpiochip1:12"), got \'gpiochip1\'',
        "release_lines.3: line offset must be in [0, 65535], got 99999"]
    with pytest.raises(ConfigError) as ei:
        GpiodConfig(release_lines={0: "gpiochip1:3", 1: "/dev/gpiochip1:3"}, feedback_lines={0: "gpiochip1:3"})
    assert ei.value.problems == [
        "release_lines.1: line offset 3 of /dev/gpiochip1 also used by trigger.gpiod.release_lines.0",
        "feedback_lines.0: line offset 3 of /dev/gpiochip1 also used by trigger.gpiod.release_lines.0"]


def test_missing_required_things():
    probs = problems_of('[store]\n[cameras]\nbackend = "replay"\n')
    assert "rig_id: missing (required)" in probs
    assert "store.path: missing (required)" in probs
    assert "camera: at least one [[camera]] is required" in probs
    assert "store: missing section (store.path is required)" in problems_of('rig_id = "a"\n[[camera]]\nserial="A"\nposition=1\n')
    assert "camera[0].position: missing (required)" in problems_of(MINIMAL.replace("position = 1\n", ""))


def test_backend_section_must_exist_for_triggered_cameras():
    text = GPIOD.replace('backend = "gpiod"', 'backend = "esper"')
    probs = problems_of(text)
    assert probs == ["trigger.esper: missing section (trigger.backend = 'esper' drives the cameras' trigger channels)"]
    # with an esper section the channel count is checked instead
    text = with_lines(text, "trigger.esper", 'ports = ["/dev/ttyACM0"]', "channels_per_box = 2")
    assert problems_of(text) == ["camera[2].trigger_channel: channel 2 exceeds the 2 outputs of trigger.esper "
                                 "(1 box(es) x 2)"]
    usb = GPIOD.replace('backend = "gpiod"', 'backend = "usb"') + "\n"
    usb = with_lines(usb, "trigger.usb", "channels_per_board = 2")
    assert problems_of(usb) == ["camera[2].trigger_channel: channel 2 exceeds the 2 relays of trigger.usb (1 board(s) x 2)"]


def test_esper_section_defaults_its_ack_timeout_from_timeouts():
    text = GPIOD.replace('backend = "gpiod"', 'backend = "esper"')
    text = with_lines(text, "trigger.esper", 'ports = ["/dev/ttyACM0", "/dev/ttyACM1"]')
    text = with_lines(text, "timeouts", "trigger_ack_ms = 80")
    cfg = parse_rig_config(text)
    assert cfg.trigger.esper == EsperConfig(ports=("/dev/ttyACM0", "/dev/ttyACM1"), channels_per_box=6, ack_timeout_ms=80.0)
    dup = with_lines(GPIOD, "trigger.esper", 'ports = ["/dev/x", "/dev/x"]')
    assert "trigger.esper.ports[1]: duplicate of ports[0]" in problems_of(dup)


def test_channel_delays_must_name_used_channels():
    text = GPIOD.replace("pulse_ms = 30\n", 'pulse_ms = 30\n[trigger.channel_delays_ms]\n"1" = 0.5\n"5" = 1.0\n')
    assert problems_of(text) == ["trigger.channel_delays_ms.5: no camera uses channel 5"]
    ok = parse_rig_config(text.replace('"5" = 1.0\n', ""))
    assert ok.trigger.channel_delays_ms == {1: 0.5}


def test_secrets_must_be_hashes_and_are_never_echoed():
    text = with_lines(MINIMAL, "api", 'booth_token_hash = "hunter2-plain"', "console_password_hash = 5")
    probs = problems_of(text)
    assert any(p.startswith("api.booth_token_hash: must be a scrypt hash") for p in probs)
    assert "api.console_password_hash: must be a string, got integer" in probs
    assert not any("hunter2" in p for p in probs)
    stored = hash_secret("hunter2-plain")
    cfg = parse_rig_config(with_lines(MINIMAL, "api", f'booth_token_hash = "{stored}"'))
    assert cfg.api.booth_token_hash == stored


def test_trusted_proxies_are_addresses_or_networks():
    assert parse_rig_config(MINIMAL).api.trusted_proxies == ()
    cfg = parse_rig_config(with_lines(MINIMAL, "api", 'trusted_proxies = ["127.0.0.1", "10.0.0.0/8", "::1"]'))
    assert cfg.api.trusted_proxies == ("127.0.0.1/32", "10.0.0.0/8", "::1/128")
    assert problems_of(with_lines(MINIMAL, "api", 'trusted_proxies = ["proxy", 8]')) == [
        "api.trusted_proxies[0]: must be an IP address or network (like 10.0.0.5 or 10.0.0.0/8), got string 'proxy'",
        "api.trusted_proxies[1]: must be an IP address or network (like 10.0.0.5 or 10.0.0.0/8), got integer 8"]
    assert problems_of(with_lines(MINIMAL, "api", 'trusted_proxies = "127.0.0.1"')) == [
        "api.trusted_proxies: must be an array of addresses or networks, got string '127.0.0.1'"]


def test_pipeline_scheduler_is_an_address_or_a_file_not_both(tmp_path):
    assert parse_rig_config(MINIMAL).pipeline.scheduler is None and parse_rig_config(MINIMAL).pipeline.scheduler_file is None
    cfg = parse_rig_config(with_lines(MINIMAL, "pipeline", 'scheduler = "tcp://10.0.0.5:8786"'))
    assert cfg.pipeline.scheduler == "tcp://10.0.0.5:8786" and cfg.pipeline.scheduler_timeout_s == 10.0
    cfg = parse_rig_config(with_lines(MINIMAL, "pipeline", 'scheduler_file = "dask.json"'), base_dir=tmp_path)
    assert cfg.pipeline.scheduler_file == tmp_path / "dask.json"
    assert problems_of(with_lines(MINIMAL, "pipeline", 'scheduler = "10.0.0.5:8786"')) == [
        "pipeline.scheduler: must be a Dask scheduler address like tcp://HOST:PORT, got '10.0.0.5:8786'"]
    assert problems_of(with_lines(MINIMAL, "pipeline", 'scheduler = "tcp://h:1"', 'scheduler_file = "f.json"')) == [
        "pipeline.scheduler_file: give scheduler or scheduler_file, not both"]
    assert problems_of(with_lines(MINIMAL, "pipeline", "scheduler_timeout_s = 0")) == [
        "pipeline.scheduler_timeout_s: must be in (0, 600], got 0"]


def test_replay_backend_gets_replay_defaults(tmp_path):
    text = with_lines(MINIMAL, "cameras", 'backend = "replay"')
    cfg = parse_rig_config(text)
    r = cfg.camera_backend.replay
    assert r is not None and (r.shoot_dir, r.shutter_lag_ms, r.shutter_jitter_ms, r.bus_mb_per_s, r.seed) == (
        None, 97.0, 7.0, 18.0, 0)
    text = with_lines(text, "cameras.replay", 'shoot_dir = "shoots/a"', "seed = 4")
    cfg = parse_rig_config(text, base_dir=tmp_path)
    assert cfg.camera_backend.replay.shoot_dir == tmp_path / "shoots" / "a" and cfg.camera_backend.replay.seed == 4


def test_check_lists_several_problems_at_once(tmp_path):
    path = tmp_path / "rig.toml"
    text = GPIOD.replace("pulse_ms = 30", "pulse_ms = 0\nfocus_lead_ms = 9999\nbogus = 1")
    path.write_text(text + '[[camera]]\nserial = "SN000001"\nposition = 9\n')
    probs = check_rig_config(path)
    assert probs == [
        "trigger.pulse_ms: must be in (0, 1000], got 0",
        "trigger.focus_lead_ms: must be in [0, 5000], got 9999",
        "trigger.bogus: unknown key",
        "camera[3].serial: duplicate of camera[0]",
    ]
    with pytest.raises(ConfigError) as ei:
        load_rig_config(path)
    assert ei.value.source == str(path) and ei.value.problems == probs
    assert str(ei.value).startswith(f"{path}: 4 problem(s): trigger.pulse_ms") and "\n" not in str(ei.value)


def test_check_unreadable_and_non_toml_files_are_one_problem(tmp_path):
    missing = check_rig_config(tmp_path / "nope.toml")
    assert len(missing) == 1 and missing[0].startswith("cannot read") and "No such file" in missing[0]
    bad = tmp_path / "bad.toml"
    bad.write_text("rig_id = \n[store\n")
    probs = check_rig_config(bad)
    assert len(probs) == 1 and probs[0].startswith("invalid TOML:")
    ok = tmp_path / "ok.toml"
    ok.write_text(MINIMAL)
    assert check_rig_config(ok) == []


def test_old_cameras_array_gets_a_hint():
    probs = problems_of(MINIMAL + '[[cameras]]\nserial = "x"\n')
    assert any(p.startswith("cameras: must be a table") and "[[camera]]" in p for p in probs)


def test_models_validate_themselves():
    with pytest.raises(ConfigError, match=r"pulse_ms: must be in \(0, 1000\], got 0"):
        TriggerConfig(pulse_ms=0)
    with pytest.raises(ConfigError, match="serial: must be 1-64 letters"):
        CameraEntry(serial="a b", position=1)
    with pytest.raises(ConfigError, match=r"release_lines\.1: line offset 4 of /dev/gpiochip0 also used"):
        GpiodConfig(release_lines={0: 4, 1: 4})
    cam = CameraEntry(serial="SN1", position=1, trigger_channel=3)
    trig = TriggerConfig(gpiod=GpiodConfig(release_lines={3: 0}))
    cfg = RigConfig(rig_id="r", store_dir="/tmp/s", cameras=(CameraEntry(serial="SN2", position=5), cam), trigger=trig)  # type: ignore[arg-type]
    assert cfg.store_dir == Path("/tmp/s") and [c.position for c in cfg.cameras] == [1, 5]  # position order
    with pytest.raises(ConfigError, match=r"camera\[1\].serial: duplicate of camera\[0\]"):
        RigConfig(rig_id="r", store_dir=Path("/s"), cameras=(cam, CameraEntry(serial="SN1", position=2)), trigger=trig)


def test_every_problem_of_a_file_at_once_each_naming_its_key():
    text = """
rig_id = "has space"
surplus = 1
[store]
path = 3
[api]
port = 0
[timeouts]
frame_s = "5"
[trigger]
pulse_ms = 0
[trigger.gpiod.release_lines]
"0" = 10
"x" = 11
[cameras.settings]
iso = 3
[cameras.replay]
seed = -1
[[camera]]
serial = "SN1"
position = 1
[[camera]]
serial = "SN2"
position = "two"
[[camera]]
serial = "SN3"
position = 3
lens = "50mm"
[[camera]]
serial = "SN1"
position = 4
"""
    assert problems_of(text) == [
        "rig_id: must be 1-64 letters, digits, '.', '_' or '-' (starting alphanumeric), got 'has space'",
        "store.path: must be a path string, got integer 3",
        "api.port: must be in [1, 65535], got 0",
        "timeouts.frame_s: must be a number, got string '5'",
        "trigger.pulse_ms: must be in (0, 1000], got 0",
        "trigger.gpiod.release_lines.x: key must be a channel number (an integer >= 0)",
        "cameras.settings.iso: must be in [25, 409600], got 3",
        "cameras.replay.seed: must be in [0, 9223372036854775807], got -1",
        "camera[1].position: must be an integer, got string 'two'",
        "camera[2].lens: unknown key",
        "surplus: unknown key",
        # the cross-checks still run on the entries that could be read (camera[1] and [2] could not)
        "camera[3].serial: duplicate of camera[0]",
    ]


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        (MINIMAL.replace("[store]", "trigger = 5\n[store]"), "trigger: must be a table, got integer 5"),
        ('rig_id = "a"\nstore = 1\n[[camera]]\nserial = "A"\nposition = 1\n', "store: must be a table, got integer 1"),
        ('rig_id = "a"\n[store]\npath = "s"\n[camera]\nserial = "A"\nposition = 1\n',
         "camera: must be an array of tables ([[camera]]), got table {'serial': 'A', 'position': 1}"),
        (with_lines(MINIMAL, "cameras", "settings = 3"), "cameras.settings: must be a table, got integer 3"),
        (with_lines(MINIMAL, "trigger", 'gpiod = "x"'), "trigger.gpiod: must be a table, got string 'x'"),
        (with_lines(MINIMAL, "trigger", "channel_delays_ms = 3"),
         "trigger.channel_delays_ms: must be a table of channel = value, got integer 3"),
        (with_lines(MINIMAL, "trigger.esper", 'ports = "/dev/ttyACM0"'),
         "trigger.esper.ports: must be an array of strings, got string '/dev/ttyACM0'"),
        (with_lines(MINIMAL, "trigger.esper", "ports = []"), "trigger.esper.ports: must not be empty"),
        (with_lines(MINIMAL, "trigger.esper", "ports = ['/dev/a', 7]"),
         "trigger.esper.ports[1]: must be a string, got integer 7"),
        (with_lines(MINIMAL, "trigger.channel_delays_ms", '"1" = inf'),
         "trigger.channel_delays_ms.1: must be a finite number, got inf"),
        (with_lines(MINIMAL, "cameras", "keepalive_s = nan"), "cameras.keepalive_s: must be a finite number, got nan"),
        (with_lines(MINIMAL, "store", 'path = ""'), "store.path: must not be empty"),
        (with_lines(MINIMAL, "trigger", "pulse_ms = " + "9" * 400),  # TOML integers have no size limit in tomllib
         "trigger.pulse_ms: must be in (0, 1000], got 9999999999999999999999999999999999999..."),
        (with_lines(MINIMAL, "api", "port = " + "9" * 400),
         "api.port: must be in [1, 65535], got 9999999999999999999999999999999999999..."),
        (with_lines(MINIMAL, "cameras.settings", 'shutter = "fast"'),
         "cameras.settings.shutter: must be a shutter string like \"1/125\" or \"2\", got 'fast'"),
        (MINIMAL.replace('bus = "usb1"', 'bus = " "'), "camera[1].bus: must not be empty"),
        (with_lines(MINIMAL, "", "rig_id = 1979-05-27"), "rig_id: must be a string, got date datetime.date(1979, 5, 27)"),
    ],
)
def test_wrong_types_of_tables_arrays_and_values(text, problem):
    probs = problems_of(text)
    assert problem in probs, probs


def test_unknown_keys_in_every_table_suggest_the_near_key():
    text = with_lines(MINIMAL, "store", "calibraton = 'c'")
    text = with_lines(text, "cameras.settings", "isoo = 100")
    text = with_lines(text, "cameras.replay", "seeds = 1")
    text = with_lines(text, "api", "prot = 1")
    text = with_lines(text, "trigger.usb", "vendor = 1")
    probs = problems_of(text)
    assert "store.calibraton: unknown key (did you mean 'calibration'?)" in probs
    assert "cameras.settings.isoo: unknown key (did you mean 'iso'?)" in probs
    assert "cameras.replay.seeds: unknown key (did you mean 'seed'?)" in probs
    assert "api.prot: unknown key (did you mean 'port'?)" in probs
    assert any(p.startswith("trigger.usb.vendor: unknown key") for p in probs)


def test_models_built_in_code_report_every_problem_at_once():
    with pytest.raises(ConfigError) as ei:
        TriggerConfig(pulse_ms=0, focus_lead_ms="x", bogus=1)  # type: ignore[arg-type, call-arg]
    assert ei.value.source == "TriggerConfig" and ei.value.problems == [
        "pulse_ms: must be in (0, 1000], got 0", "focus_lead_ms: must be a number, got string 'x'", "bogus: unknown key"]
    with pytest.raises(ConfigError) as ei:
        RigConfig(rig_id="r", store_dir=Path("/s"), cameras=(CameraEntry(serial="A", position=1),), source="code",
                  trigger=TriggerConfig(), timeouts={"frame_s": -1})  # type: ignore[arg-type]
    assert ei.value.source == "code" and ei.value.problems == ["timeouts.frame_s: must be in (0, 600], got -1"]
    assert TriggerConfig(pulse_ms=30).pulse_ms == 30.0 and isinstance(TriggerConfig(pulse_ms=30).pulse_ms, float)


def test_every_duration_field_says_its_unit():
    from pydantic import BaseModel

    import rig.config as rc

    units = {"_mb_per_s": "megabytes per second", "_ms": "millisecond", "_s": "second", "_days": "day"}
    checked = 0
    for name in rc.__all__:
        model = getattr(rc, name)
        if not (isinstance(model, type) and issubclass(model, BaseModel)):
            continue
        for field_name, info in model.model_fields.items():
            unit = next((u for suffix, u in units.items() if field_name.endswith(suffix)), None)
            if unit is not None:
                assert unit in (info.description or ""), f"{name}.{field_name}: {info.description!r}"
                checked += 1
    assert checked == 28  # NodeEntry.request_s (issue 21), PipelineSettings.scheduler_timeout_s (issue 22)


EXAMPLE = REPO / "configs" / "example-rig.toml"


def _toml(v: Any) -> str:
    """``v`` as a TOML value (inline tables and arrays), so a mutated document can be written back."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    assert isinstance(v, dict)
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml(x)}" for k, x in v.items()) + "}"


def _document(doc: dict[str, Any]) -> str:
    return "".join(f"{json.dumps(k)} = {_toml(v)}\n" for k, v in doc.items())


def _paths(v: Any, here: tuple[str | int, ...] = ()) -> list[tuple[str | int, ...]]:
    """Every key path into ``v`` (tables and arrays included)."""
    items = v.items() if isinstance(v, dict) else enumerate(v) if isinstance(v, list) else ()
    out = [here] if here else []
    for k, x in items:
        out += _paths(x, (*here, k))
    return out


def _get(doc: Any, path: tuple[str | int, ...]) -> Any:
    for k in path:
        doc = doc[k]
    return doc


def _with(doc: Any, path: tuple[str | int, ...], value: Any = None, *, delete: bool = False) -> Any:
    doc = copy.deepcopy(doc)
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    if delete:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return doc


def _key_path(path: tuple[str | int, ...]) -> str:
    return "".join(f"[{k}]" if isinstance(k, int) else (f".{k}" if i else k) for i, k in enumerate(path))


def _outcome(text: str) -> list[str]:
    """The problems of ``text`` (``[]``: it is valid); anything raised but ConfigError fails the test."""
    try:
        parse_rig_config(text, base_dir=REPO / "configs")
    except ConfigError as e:
        assert e.problems and all(p and "\n" not in p for p in e.problems), e.problems
        return e.problems
    return []


def test_example_round_trips_through_the_test_writer():
    doc = tomllib.loads(EXAMPLE.read_text())
    assert parse_rig_config(_document(doc), base_dir=REPO / "configs") == load_rig_config(EXAMPLE).model_copy(
        update={"source": "<string>"})


@pytest.mark.parametrize("bad", [-1, []], ids=["minus-one", "empty-array"])
def test_every_value_of_the_example_replaced_by_a_bad_one_is_a_problem_at_its_key(bad):
    """-1 and [] are valid for no scalar key of the file: each such swap is reported at that key path."""
    doc = tomllib.loads(EXAMPLE.read_text())
    leaves = [p for p in _paths(doc) if not isinstance(_get(doc, p), dict | list)]
    assert len(leaves) > 60
    for path in leaves:
        probs = _outcome(_document(_with(doc, path, bad)))
        assert any(p.startswith(_key_path(path) + ": ") for p in probs), (path, probs)


_TOML_SCALARS = (
    st.booleans() | st.integers() | st.integers(-(10**400), 10**400) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12) | st.sampled_from(["gpiod", "esper", "usb", "replay", "aravis", "/dev/x", "1/125", "8", "SN1"])
)
_TOML_VALUES = st.recursive(
    _TOML_SCALARS,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=6,
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_mutated_valid_configs_raise_nothing_but_config_error(data):
    doc = tomllib.loads(EXAMPLE.read_text())
    for _ in range(data.draw(st.integers(1, 3), label="mutations")):
        paths = _paths(doc)
        path = data.draw(st.sampled_from(paths), label="path")
        how = data.draw(st.sampled_from(["replace", "delete", "add"]), label="how")
        if how == "delete":
            doc = _with(doc, path, delete=True)
        elif how == "add" and isinstance(_get(doc, path), dict):
            doc = _with(doc, (*path, data.draw(st.text(min_size=1, max_size=8), label="key")), data.draw(_TOML_VALUES))
        else:
            doc = _with(doc, path, data.draw(_TOML_VALUES, label="value"))
    _outcome(_document(doc))


@pytest.mark.parametrize("depth", [MAX_NESTING + 1, 100_000])
def test_deeply_nested_arrays_are_one_problem_not_a_recursion_error(tmp_path, depth):
    text = MINIMAL + "[trigger]\nchannel_delays_ms = " + "[" * depth + "]" * depth + "\n"
    assert problems_of(text) == [f"nested deeper than {MAX_NESTING} levels"]
    p = tmp_path / "rig.toml"
    p.write_text(text)
    assert check_rig_config(p) == [f"nested deeper than {MAX_NESTING} levels"]
    with pytest.raises(ConfigError, match=str(p)):
        load_rig_config(p)


def test_deeply_nested_tables_are_refused_too():
    deep = "[" + ".".join(f"t{i}" for i in range(MAX_NESTING + 5)) + "]\nx = 1\n"
    assert problems_of(MINIMAL + deep) == [f"nested deeper than {MAX_NESTING} levels"]
    assert not nested_deeper_than(tomllib.loads(MINIMAL), 3)


def test_a_key_with_control_characters_is_named_quoted_on_one_line():
    """Found by the mutation test above: an unknown key holding a newline made a two-line problem."""
    doc = tomllib.loads(EXAMPLE.read_text())
    doc["store"]["a\nb"] = 1
    probs = _outcome(_document(doc))
    assert probs == ['store."a\\nb": unknown key'], probs
