"""The capture commands: rig check/status/test-trigger, replay (faults, --pipeline), daemon --mock + shoot."""

from __future__ import annotations

import grp
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from capture.kinds import shot_kind
from recon.shoot import load_shoot
from tests.capture.fakes import write_recorded_shoot
from ui.cli import main
from ui.wiring import build_pipeline, mock_config_toml

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def recorded(tmp_path: Path) -> Path:
    return write_recorded_shoot(tmp_path / "recorded", 5)


@pytest.fixture
def rig_toml(recorded: Path, tmp_path: Path) -> Path:
    p = tmp_path / "rig.toml"
    p.write_text(mock_config_toml(recorded, tmp_path / "store"))
    return p


def test_rig_check_lists_every_problem(tmp_path: Path, rig_toml: Path, capsys) -> None:
    assert main(["rig", "check", "--config", str(rig_toml)]) == 0
    assert "ok: rig mock-recorded-rig, 5 cameras" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    text = rig_toml.read_text().replace("pulse_ms = 50.0", "pulse_ms = 0").replace("[[camera]]", "[[camera]]\nlens = 3", 1)
    bad.write_text(text)
    assert main(["rig", "check", "--config", str(bad)]) == 2
    out = capsys.readouterr().out
    assert "2 problem(s)" in out and "trigger.pulse_ms: must be in (0, 1000], got 0" in out
    assert "camera[0].lens: unknown key" in out
    # beyond the schema: the calibration must cover every camera
    (Path(text.split('calibration = "')[1].split('"')[0]) / "images.txt").write_text("# empty\n")
    assert main(["rig", "check", "--config", str(rig_toml)]) == 2
    assert "store.calibration: no image for camera position(s) 1, 2, 3, 4, 5" in capsys.readouterr().out
    assert main(["rig", "check", "--config", str(tmp_path / "missing.toml")]) == 2
    assert "cannot read" in capsys.readouterr().out


def test_rig_check_words_bad_pairing_and_limit_settings_in_one_line_each(tmp_path: Path, rig_toml: Path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    api = ('pairing_code_s = 5\nbooth_session_days = 0\nmax_paired_booths = "many"\nbooth_shots_per_minute = 0\n')
    bad.write_text(re.sub(r"^\[api\]$", "[api]\n" + api, rig_toml.read_text(), count=1, flags=re.M)
                   + "\n[pipeline]\nmax_queued_jobs = -1\n")
    assert main(["rig", "check", "--config", str(bad)]) == 2
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"{bad}: 5 problem(s):", out
    assert sorted(ln.strip() for ln in out[1:]) == [
        "api.booth_session_days: must be in (0, 3650], got 0", "api.booth_shots_per_minute: must be in [1, 600], got 0",
        "api.max_paired_booths: must be an integer, got string 'many'", "api.pairing_code_s: must be in [10, 3600], got 5",
        "pipeline.max_queued_jobs: must be in [1, 100000], got -1"]


@pytest.mark.parametrize(("change", "problem"), [
    (lambda t, tmp: re.sub(r'^path = ".*"$', 'path = "/proc/hairbooth-store"', t, count=1, flags=re.M),
     "store.path: /proc/hairbooth-store cannot be created or written (in /proc): No such file or directory"),
    (lambda t, tmp: re.sub(r'^shoot_dir = ".*"$', f'shoot_dir = "{tmp / "gone"}"', t, count=1, flags=re.M),
     "cameras.replay.shoot_dir: replay rig: cannot read"),
    (lambda t, tmp: re.sub(r'^path = ".*"$', f'path = "{tmp / "a-file" / "store"}"', t, count=1, flags=re.M),
     "where it would be created, is not a folder"),
])
def test_rig_check_refuses_what_the_daemon_refuses_at_start(rig_toml: Path, tmp_path: Path, change, problem, capsys) -> None:
    (tmp_path / "a-file").write_text("x")
    bad = tmp_path / "bad.toml"
    bad.write_text(change(rig_toml.read_text(), tmp_path))
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["rig", "check", "--config", str(bad)]) == 2
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"{bad}: 1 problem(s):" and problem in out[1], out
    assert main(["daemon", "--config", str(bad), "--port", "0"]) == 2  # the same problem, before anything is made
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"hairbooth: error: {bad}: 1 problem(s): ") and problem in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # neither left a store or a probe behind


def test_the_store_check_tries_for_real_and_leaves_nothing(tmp_path: Path) -> None:
    from capture.store import store_problems

    assert store_problems(tmp_path / "new" / "store") == [] and list(tmp_path.iterdir()) == []
    (tmp_path / "store").mkdir()
    (tmp_path / "store" / "shoots").write_text("x")
    assert store_problems(tmp_path / "store") == [f"store.path: {tmp_path / 'store' / 'shoots'} is not a folder"]
    assert store_problems(tmp_path / "s2", "no-such-group-hb") == [
        "store.group: the store cannot be given to group 'no-such-group-hb' (no group 'no-such-group-hb' on this machine): "
        "the daemon's user must be a member of it"]
    if os.geteuid() != 0:  # root may give a folder to any group
        other = next((g.gr_name for g in grp.getgrall() if g.gr_gid not in os.getgroups()), None)
        if other is not None:
            refused = store_problems(tmp_path / "s2", other)
            assert refused[0].startswith(f"store.group: the store cannot be given to group {other!r}")


def test_rig_status_and_test_trigger(rig_toml: Path, capsys) -> None:
    assert main(["rig", "status", "--config", str(rig_toml)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 6 and lines[0].startswith("ok   trigger") and all(ln.startswith("ok   camera") for ln in lines[1:])
    assert main(["rig", "status", "--config", str(rig_toml), "--fault", "battery-low:2", "--fault", "missing:4"]) == 2
    cap = capsys.readouterr()
    assert "FAIL camera 2 (SNR0002) [battery]: battery 5 %" in cap.out
    err = cap.err.strip().splitlines()[-1]
    assert err.startswith("hairbooth: error: ") and "camera 2 (SNR0002): battery 5 %" in err
    assert "camera 4 (SNR0004): not on" in err
    assert main(["rig", "test-trigger", "--config", str(rig_toml), "--channel", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip())["channels"] == [2]
    assert main(["rig", "test-trigger", "--config", str(rig_toml), "--all"]) == 0
    assert "fired 5 channel(s)" in capsys.readouterr().out
    assert main(["rig", "test-trigger", "--config", str(rig_toml), "--channel", "40"]) == 2
    assert "no camera is wired to trigger channel 40" in capsys.readouterr().err


def test_test_trigger_measures_each_cameras_lag_and_writes_the_delays(rig_toml: Path, capsys) -> None:
    text = rig_toml.read_text()
    args = ["rig", "test-trigger", "--config", str(rig_toml), "--all", "--measure-lag", "--shots", "3", "--interval", "0"]
    assert main([*args, "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip())
    lags = {c["channel"]: c for c in report["channels"]}
    assert sorted(lags) == [0, 1, 2, 3, 4] and all(c["missing"] == 0 and len(c["lags_ms"]) == 3 for c in lags.values())
    assert all(60 < c["median_ms"] < 140 for c in lags.values())  # the replay bodies' 97 ms +- their own lag
    slowest = max(c["median_ms"] for c in lags.values())
    assert report["delays_ms"] == {str(ch): pytest.approx(round(slowest - c["median_ms"], 1), abs=1e-6)
                                   for ch, c in lags.items()}
    assert rig_toml.read_text() == text  # nothing written without --write-delays
    assert main([*args, "--write-delays"]) == 0
    out = capsys.readouterr().out
    assert "shutter lag over 3 firing(s), from X-contact feedback (ms):" in out and "wrote trigger.channel_delays_ms" in out
    from rig.config import load_rig_config

    delays = load_rig_config(rig_toml).trigger.channel_delays_ms
    assert sorted(delays) == [0, 1, 2, 3, 4] and min(delays.values()) == 0.0
    assert rig_toml.read_text().count("[trigger.channel_delays_ms]") == 1  # and again: replaced, not added
    assert main([*args, "--write-delays"]) == 0 and rig_toml.read_text().count("[trigger.channel_delays_ms]") == 1
    capsys.readouterr()
    assert main(["rig", "test-trigger", "--config", str(rig_toml), "--all", "--write-delays"]) == 2
    assert "--write-delays needs --measure-lag" in capsys.readouterr().err


def test_replay_with_a_skewed_clock_stores_every_camera_with_its_sync(recorded: Path, tmp_path: Path, capsys) -> None:
    # X-contact feedback only on the gpiod booth; the stock relay boards (HID, CH340) and boxes only fire
    for trigger, level in (("gpiod", "feedback"), ("usb", "exif"), ("ch340", "exif"), ("esper", "exif")):
        assert main(["replay", str(recorded), "--store", str(tmp_path / trigger), "--trigger", trigger,
                     "--fault", "clock-skew:3:0.8", "--fault", "clock-skew:4:-40"]) == 0
        m = load_shoot(Path(capsys.readouterr().out.strip().splitlines()[-1])).manifest
        assert m.status == "complete" and {c.sync for c in m.cameras} == {level} and all(c.exposure_time for c in m.cameras)
        assert "its clock did not take the host's time" in m.capture["warnings"]["SNR0004"]


@pytest.mark.slow
def test_a_66_camera_replay_with_an_unplugged_and_a_skewed_camera_stores_every_frame(tmp_path: Path, capsys) -> None:
    """Issue 19's done-when: camera 12 drops off USB mid-shot and comes back on another port, camera 30's clock
    is 0.8 s off and will not be set; all 66 frames are stored, each with its sync level, 12's re-bind named."""
    recorded = write_recorded_shoot(tmp_path / "rec", 66)
    assert main(["replay", str(recorded), "--store", str(tmp_path / "s"), "--fault", "unplug:12",
                 "--fault", "clock-skew:30:0.8"]) == 0
    folder = Path(capsys.readouterr().out.strip().splitlines()[-1])
    m = load_shoot(folder).manifest
    assert m.status == "complete" and len(m.ok_cameras) == 66
    raw = json.loads((folder / "manifest.json").read_text())
    assert len(raw["cameras"]) == 66 and all(c["sync"] in ("feedback", "exif", "unverified") for c in raw["cameras"])
    rec = m.capture["reconnected"]
    assert list(rec) == ["SNR0012"] and rec["SNR0012"]["position"] == 12
    assert rec["SNR0012"]["port"].startswith("usb:") and rec["SNR0012"]["port"] != rec["SNR0012"]["previous_port"]
    # camera 30 (0.8 s off; a whole-second read-back cannot always tell that from a set clock): stored and timed
    assert rec["SNR0012"]["at"] and next(c for c in m.cameras if c.position == 30).exposure_time
    assert m.capture["sync"]["SNR0030"]["clock"] is not None


def test_replay_with_faults_prints_the_stored_folder_last(recorded: Path, tmp_path: Path, capsys) -> None:
    assert main(["replay", str(recorded), "--store", str(tmp_path / "s"), "--fault", "drop:2", "--fault", "corrupt:SNR0004"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    folder = Path(out[-1])
    assert folder.parent == tmp_path / "s" / "shoots"
    shoot = load_shoot(folder)
    assert shoot.manifest.status == "partial" and {c.position for c in shoot.manifest.ok_cameras} == {1, 3, 5}
    assert any("camera 2 (SNR0002): disconnected" in ln for ln in out) and any("camera 4 (SNR0004)" in ln for ln in out)
    assert (folder / "rejected" / "pos04_SNR0004.jpg").is_file()


def test_replay_where_nothing_is_stored_exits_1(recorded: Path, tmp_path: Path, capsys) -> None:
    faults = [a for p in range(1, 6) for a in ("--fault", f"no-frame:{p}")]
    store = tmp_path / "s"
    code = main(["replay", str(recorded), "--store", str(store), *faults])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 1 and "failed" in out[0] and Path(out[-1]).parent.parent == store / "failed"


def test_replay_with_pipeline_runs_it(recorded: Path, tmp_path: Path, capsys, monkeypatch) -> None:
    calls = []

    def fake_build_pipeline():
        def pipeline(shoot_dir, progress, *, force=()):
            calls.append(shoot_dir)
            progress("recon", 1.0, "done")
            return {"ok": True}

        return pipeline

    monkeypatch.setattr("ui.wiring.build_pipeline", fake_build_pipeline)
    assert main(["replay", str(recorded), "--store", str(tmp_path / "s"), "--pipeline"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert calls == [Path(out[-1])] and any(ln.startswith("pipeline: done") for ln in out)


def test_user_errors_are_one_line(recorded: Path, tmp_path: Path, capsys) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    for argv in (["replay", str(empty), "--store", str(tmp_path / "s")],
                 ["replay", str(recorded), "--store", str(tmp_path / "s"), "--fault", "explode:3"],
                 ["replay", str(recorded), "--store", str(tmp_path / "s"), "--fault", "drop:99"],
                 ["replay", str(recorded), "--store", str(tmp_path / "s"), "--fault", "box-no-ack:A"],
                 ["shoot", "--url", "http://127.0.0.1:9", "--token", "x"]):
        code = main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2, argv
        assert err and err[-1].startswith("hairbooth: error: ") and "Traceback" not in "\n".join(err), (argv, err)


@pytest.mark.parametrize(("url", "why"), [
    ("notaurl", "must start with http:// or https://"), ("ftp://127.0.0.1", "must start with http:// or https://"),
    ("http://", "no host"), ("http://127.0.0.1:99999", "Port out of range"), ("http://[::1", "Invalid IPv6 URL"),
])
def test_shoot_refuses_a_url_that_is_no_daemon_url(url: str, why: str, capsys) -> None:
    assert main(["shoot", "--url", url, "--token", "x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"hairbooth: error: --url {url!r}: not a daemon URL (") and why in err[0]


def test_the_wiring_passes_the_real_pipeline() -> None:
    from recon.pipeline import run_shoot

    assert build_pipeline() is run_shoot


@pytest.mark.slow
@pytest.mark.hwsim
def test_daemon_mock_and_the_shoot_button(recorded: Path, tmp_path: Path, capsys) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "ui.cli", "daemon", "--mock", str(recorded), "--store",
                             str(tmp_path / "store"), "--port", "0"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        lines = []
        deadline = time.monotonic() + 30
        while not any(ln.startswith("  console token:") for ln in lines):
            assert time.monotonic() < deadline and proc.poll() is None, lines
            lines.append(proc.stdout.readline().rstrip("\n"))
        base = lines[0].split(": ")[-1]
        assert base.startswith("http://127.0.0.1:")
        tokens = {ln.split(":")[0].strip(): ln.split(": ")[-1].strip() for ln in lines if "token:" in ln}
        assert any(ln.strip().startswith("booth:") for ln in lines) and any(ln.strip().startswith("console:") for ln in lines)
        pages = [ln.strip() for ln in lines if ln.strip().startswith(("booth:", "console:"))]
        urls = {ln.split(":")[0]: ln.split(": ", 1)[-1].strip() for ln in pages}
        booth = httpx.get(urls["booth"], timeout=10)  # a browser that is not paired: the pairing page, no button
        assert booth.status_code == 200 and 'data-testid="not-paired"' in booth.text and "shoot-button" not in booth.text
        console = httpx.get(urls["console"], timeout=10)  # no session: the login form, not the console
        assert console.status_code in (200, 401) and 'data-testid="login-form"' in console.text
        assert main(["shoot", "--url", base, "--token", tokens["booth token"]]) == 0
        cap = capsys.readouterr()
        folder = Path(cap.out.strip().splitlines()[-1])
        assert folder.parent == tmp_path / "store" / "shoots" and load_shoot(folder).manifest.status == "complete"
        assert "frame 5/5" in cap.err
        assert main(["shoot", "--url", base, "--token", "not-a-token"]) == 2
        assert "invalid token" in capsys.readouterr().err
        assert main(["shoot", "--calibration", "--url", base, "--token", tokens["booth token"]]) == 2
        assert "the booth token may not start a calibration shot" in capsys.readouterr().err
        deadline = time.monotonic() + 10
        while httpx.get(f"{base}/api/health", timeout=10).json()["busy"] is not None:  # the last shot winds up
            assert time.monotonic() < deadline
            time.sleep(0.05)
        assert main(["shoot", "--calibration", "--url", base, "--token", tokens["console token"]]) == 0
        cap = capsys.readouterr()
        folder = Path(cap.out.strip().splitlines()[-1])
        assert "calibration shot" in cap.err and folder.parent == tmp_path / "store" / "shoots"
        assert shot_kind(json.loads((folder / "manifest.json").read_text())) == "calibration"
    finally:
        proc.send_signal(signal.SIGTERM)  # what systemd sends: a clean stop (devices closed), exit status 0
        try:
            rest, _ = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            rest, _ = proc.communicate()
    assert proc.returncode == 0 and rest.strip().endswith("hairbooth daemon stopped")
