"""Real ``hairbooth`` processes for the end-to-end tests: a command started with this checkout on its path,
its printed lines read until it is ready, stopped with SIGTERM (what systemd sends) and waited for."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class Process:
    """A running ``python -m ui.cli ARGS``: ``lines`` it printed so far (stdout), ``stop()`` it cleanly."""

    proc: subprocess.Popen[str]
    lines: list[str] = field(default_factory=list)

    def read_until(self, ready: Callable[[str], bool], timeout_s: float = 60.0) -> list[str]:
        deadline = time.monotonic() + timeout_s
        while not any(ready(ln) for ln in self.lines):
            assert time.monotonic() < deadline and self.proc.poll() is None, (self.proc.returncode, self.lines)
            self.lines.append(self.proc.stdout.readline().rstrip("\n"))  # type: ignore[union-attr]
        return self.lines

    def value(self, label: str) -> str:
        """What a ``  label: value`` line printed."""
        return next(ln.split(": ", 1)[1].strip() for ln in self.lines if ln.strip().startswith(f"{label}:"))

    def stop(self, timeout_s: float = 20.0) -> tuple[int, str]:
        """SIGTERM, then the exit status and the rest of its output (killed if it does not end in time)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            rest, _ = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rest, _ = self.proc.communicate()
        return self.proc.returncode, rest


def start(args: Sequence[str], *, stderr: int | None = subprocess.DEVNULL) -> Process:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "ui.cli", *args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=stderr, text=True)
    return Process(proc)


def start_mock_daemon(recorded: Path, store: Path, *extra: str) -> Process:
    """``hairbooth daemon --mock RECORDED --store STORE --port 0 EXTRA...``, ready once it printed its tokens;
    ``value("API")`` etc. read its lines, ``base`` is on the first."""
    p = start(["daemon", "--mock", str(recorded), "--store", str(store), "--port", "0", *extra])
    p.read_until(lambda ln: ln.startswith("  console token:"))
    wait_for_http(f"{base_url(p)}/api/health", p)  # it prints before it serves: a SIGTERM in between would kill it
    return p


def wait_for_http(url: str, p: Process, timeout_s: float = 30.0) -> None:
    """Until ``url`` answers at all (the server has started and handles signals)."""
    deadline = time.monotonic() + timeout_s
    while True:
        assert p.proc.poll() is None and time.monotonic() < deadline, (p.proc.returncode, p.lines)
        try:
            httpx.get(url, timeout=5)
            return
        except httpx.TransportError:
            time.sleep(0.05)


def base_url(p: Process) -> str:
    return p.lines[0].split(": ")[-1]
