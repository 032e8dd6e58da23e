"""Crash safety against a real process killed with SIGKILL at several points of a shot (and at random)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from recon.shoot import load_shoot

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.slow, pytest.mark.hwsim]


def _child(work: Path, mode: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "tests.capture.crash_child", str(work), mode], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)


def _restart(work: Path) -> dict:
    out = subprocess.run([sys.executable, "-m", "tests.capture.crash_child", str(work), "restart"], cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _kill_at(work: Path, point: str) -> list[str]:
    proc = _child(work, f"hold:{point}")
    seen = []
    try:
        deadline = time.monotonic() + 30
        for line in proc.stdout:
            seen.append(line.strip())
            if line.strip() == "HOLD":
                break
            assert time.monotonic() < deadline
        assert seen and seen[-1] == "HOLD", seen
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    return seen


@pytest.mark.parametrize(("point", "want"), [("after-fire", "stored"), ("frame-3", "stored"),
                                             ("manifest-written", "stored"), ("before-fire", "failed")])
def test_sigkill_at_a_checkpoint_then_restart(tmp_path: Path, point: str, want: str) -> None:
    _kill_at(tmp_path, point)
    staged = list((tmp_path / "store" / "staging").iterdir())
    assert len(staged) == 1 and not list((tmp_path / "store" / "shoots").iterdir())
    res = _restart(tmp_path)
    (r,) = res["resumed"]
    assert r["state"] == want and res["staging"] == []
    if want == "stored":
        assert res["stored"] == [r["id"]] and res["jobs"] == {r["id"]: "done"}
        shoot = load_shoot(tmp_path / "store" / "shoots" / r["id"])
        assert len(shoot.manifest.ok_cameras) == 6
        assert "resuming" in [h["state"] for h in shoot.manifest.capture["history"]]
    else:
        assert res["failed"] == [r["id"]] and res["stored"] == [] and r["note"]


def test_sigkill_at_random_times_never_presents_a_half_shoot(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    done = 0
    for _attempt in range(3):
        proc = _child(tmp_path, "loop:50")
        try:
            assert proc.stdout.readline().strip() == "READY"
            time.sleep(float(rng.uniform(0.05, 0.6)))
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        shoots = tmp_path / "store" / "shoots"
        for p in shoots.iterdir():  # whatever the kill interrupted, shoots/ only holds whole shoots
            load_shoot(p)
        res = _restart(tmp_path)
        assert res["staging"] == []
        for r in res["resumed"]:
            assert r["state"] in ("stored", "incomplete", "failed") and (r["state"] != "failed" or r["note"])
        for sid in res["stored"]:
            load_shoot(shoots / sid)
            assert res["jobs"].get(sid) == "done"
        done = len(res["stored"])
    assert done >= 1
