"""The soak benchmark's small instance (``benchmarks/bench_soak.py``): 20 shots through the real ``hairbooth daemon
--mock`` with 3 kill -9s at seeded random moments and restarts; no frame of a healthy camera may be lost. Then its
count is checked against a store where a frame was damaged afterwards, so a loss would be seen."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.hwsim]

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "benchmarks" / "bench_soak.py"


def test_twenty_shots_with_three_kills_lose_no_frame(tmp_path: Path) -> None:
    store = tmp_path / "store"
    out = subprocess.run([sys.executable, str(BENCH), "--shots", "20", "--kills", "3", "--seed", "3", "--keep", str(store)],
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr[-3000:]
    assert "20 shots acknowledged, 3 kill -9s" in out.stdout
    assert "frames lost from healthy cameras: 0; acknowledged shots lost: 0" in out.stdout
    delivered, verified = map(int, re.search(r"frames: (\d+) delivered, (\d+) stored and verified", out.stdout).groups())
    assert delivered == verified and delivered >= 3 * 15  # most shots were not interrupted: all their frames count
    assert re.search(r"throughput: [\d.]+ shots/s", out.stdout)

    # the count sees a frame that is not what the camera delivered
    spec = importlib.util.spec_from_file_location("bench_soak", BENCH)
    bench = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("bench_soak", bench)  # (its dataclasses look their module up there)
    spec.loader.exec_module(bench)
    shoot = sorted((store / "shoots").iterdir())[-1]
    where, frames = bench.stored_frames(store, shoot.name)
    assert where == "stored" and len(frames) == 3
    image = sorted((shoot / "images").iterdir())[0]
    image.write_bytes(image.read_bytes()[:-10])
    where, damaged = bench.stored_frames(store, shoot.name)
    assert where == "damaged" and len(damaged) == 2 and damaged < frames
