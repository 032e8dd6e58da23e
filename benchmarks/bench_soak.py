"""Soak benchmark: shots through the API of a real ``hairbooth daemon --mock`` killed with ``kill -9`` at random
moments, restarted on the same store; at the end, the frames lost from healthy cameras are counted (must be 0).

The daemon is the real process (``python -m ui.cli daemon --mock REC --store STORE --port 0 --no-pipeline``:
capture only, so this measures capture and the store, not the reconstruction) replaying a small recorded shoot
of ``--cameras`` cameras (no faults: every camera is healthy). ``--shots`` shots are started one after the other
with the console token (``POST /api/shots``, 202 = acknowledged; the console is not rate limited), each waited
for on the event stream. Before ``--kills`` of them (chosen with ``--seed``) the daemon is killed with SIGKILL a
random 0..``--kill-window-s`` seconds after the 202 (while the shot is fired, collected, verified, stored, or
just after), then started again on the same store, which resumes the interrupted shot.

What counts, at the end (after a clean stop):

* **delivered**: every frame the daemon announced on its event stream (a ``frame`` event is published after the
  frame's file is fsynced and renamed and the journal updated), plus every camera of every acknowledged shot
  that no kill interrupted (the cameras are healthy: each must deliver);
* **stored and verified**: the frames of ``shoots/<id>`` (each file's size and SHA-256 against the manifest;
  the shoot as a whole must pass ``recon.shoot.load_shoot``, or it counts as damaged) and of ``failed/<id>``
  (against the journal's size and SHA-256 of each stored frame);
* **lost** = delivered, not stored and verified, plus acknowledged shots found nowhere. Printed; it must be 0
  (exit status 1 otherwise).

A frame that a kill stopped before its camera delivered it is *not taken*, not lost: the mock's replay cameras
live in the daemon process, so their cards die with it (a real camera keeps its card and the resumed shot
fetches the frame from it). Those are printed apart. Also printed: shots/s (acknowledged shots over the whole
wall time, restarts included, and over the time between restarts) and the number of kills.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_soak.py [--shots 500] [--kills 25] [--seed 0] [--cameras 3]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))

from bench_capture import recorded_shoot  # noqa: E402


@dataclass
class Daemon:
    """One life of the daemon process: its process, base URL, console token and what its event stream said."""

    proc: subprocess.Popen[str]
    base: str
    token: str
    frames: set[tuple[str, str]] = field(default_factory=set)  # (shot, serial) announced as stored
    ended: dict[str, dict[str, Any]] = field(default_factory=dict)  # shot -> its "stored" event
    cond: threading.Condition = field(default_factory=threading.Condition)
    connected: threading.Event = field(default_factory=threading.Event)
    listener: threading.Thread | None = None


def start_daemon(recorded: Path, store: Path, timeout_s: float = 120.0) -> Daemon:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "ui.cli", "daemon", "--mock", str(recorded), "--store", str(store),
                             "--port", "0", "--no-pipeline"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    while not any(ln.startswith("  console token:") for ln in lines):
        line = proc.stdout.readline()  # type: ignore[union-attr]
        if (not line and proc.poll() is not None) or time.monotonic() > deadline:
            proc.kill()
            raise SystemExit(f"the daemon did not start (exit {proc.poll()}): {lines}")
        lines.append(line.rstrip("\n"))
    base = lines[0].split(": ")[-1]
    token = next(ln.split(": ", 1)[1].strip() for ln in lines if ln.startswith("  console token:"))
    d = Daemon(proc, base, token)
    while True:
        try:
            httpx.get(f"{base}/api/health", timeout=5)
            break
        except httpx.TransportError:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"the daemon did not serve (exit {proc.poll()})") from None
            time.sleep(0.05)
    d.listener = threading.Thread(target=_listen, args=(d,), name="soak-events", daemon=True)
    d.listener.start()
    if not d.connected.wait(30):  # from now on, the events of every shot started reach the listener
        raise SystemExit("the daemon's event stream did not open")
    return d


def _listen(d: Daemon) -> None:
    """Read the daemon's event stream until it ends (the daemon stopped or was killed)."""
    kind = None
    try:
        with httpx.stream("GET", f"{d.base}/api/events", timeout=httpx.Timeout(5.0, read=None)) as r:
            for line in r.iter_lines():
                if line.startswith(": connected"):
                    d.connected.set()
                elif line.startswith("event: "):
                    kind = line[7:].strip()
                elif line.startswith("data: ") and kind in ("frame", "stored"):
                    data = json.loads(line[6:])
                    with d.cond:
                        if kind == "frame":
                            d.frames.add((data["shot"], data["serial"]))
                        else:
                            d.ended[data["shot"]] = data
                        d.cond.notify_all()
    except (httpx.HTTPError, json.JSONDecodeError):
        pass


def kill(d: Daemon) -> None:
    d.proc.send_signal(signal.SIGKILL)
    d.proc.wait(30)
    if d.listener is not None:
        d.listener.join(10)


def stop(d: Daemon) -> int:
    d.proc.send_signal(signal.SIGTERM)
    try:
        d.proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        d.proc.kill()
        d.proc.communicate()
    if d.listener is not None:
        d.listener.join(10)
    return d.proc.returncode


def shoot(d: Daemon, timeout_s: float = 60.0) -> str:
    """Start a shot (waiting out a 409 while a resumed or earlier shot is still running); its id."""
    deadline = time.monotonic() + timeout_s
    while True:
        r = httpx.post(f"{d.base}/api/shots", headers={"Authorization": f"Bearer {d.token}"}, timeout=30)
        if r.status_code == 202:
            return str(r.json()["id"])
        if r.status_code != 409 or time.monotonic() > deadline:
            raise SystemExit(f"POST /api/shots: {r.status_code} {r.text}")
        time.sleep(0.05)


def _verified(folder: Path, cameras: Any, stored: str) -> set[str]:
    """The serials among ``cameras`` (manifest list or journal table) whose record says ``stored`` and whose file is
    there with the recorded size and SHA-256."""
    rows = cameras.items() if isinstance(cameras, dict) else ((c.get("serial"), c) for c in cameras or [])
    ok = set()
    for serial, cam in rows:
        path = folder / str(cam.get("file") or "")
        if cam.get("status") == stored and path.is_file():
            data = path.read_bytes()
            if len(data) == cam.get("bytes") and hashlib.sha256(data).hexdigest() == cam.get("sha256"):
                ok.add(str(serial))
    return ok


def stored_frames(store: Path, shot_id: str) -> tuple[str, set[str]]:
    """Where the shot ended (``stored``, ``damaged``: stored but ``recon.shoot.load_shoot`` refuses it, ``failed``
    or ``missing``) and the serials of its frames stored and verified (size and SHA-256 against the manifest, or
    for a failed shot against its journal)."""
    from recon.errors import ShootError
    from recon.shoot import load_shoot

    done = store / "shoots" / shot_id
    if (done / "manifest.json").is_file():
        frames = _verified(done, json.loads((done / "manifest.json").read_text()).get("cameras"), "ok")
        try:
            load_shoot(done, verify_checksums=True)
        except ShootError:
            return "damaged", frames
        return "stored", frames
    failed = store / "failed" / shot_id
    if not (failed / "journal.json").is_file():
        return "missing", set()
    return "failed", _verified(failed / "shoot", json.loads((failed / "journal.json").read_text()).get("cameras"), "stored")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shots", type=int, default=500, help="shots to start (default 500)")
    ap.add_argument("--kills", type=int, default=25, help="kill -9s of the daemon (default 25)")
    ap.add_argument("--seed", type=int, default=0, help="seed of when the kills happen (default 0)")
    ap.add_argument("--cameras", type=int, default=3, help="cameras of the mock rig (default 3)")
    ap.add_argument("--kill-window-s", type=float, default=0.6,
                    help="a kill comes 0..this many seconds after its shot's 202 (default 0.6)")
    ap.add_argument("--keep", type=Path, help="keep the store in this folder (default: a temporary one, removed)")
    args = ap.parse_args(argv)
    if args.shots < 1 or not 0 <= args.kills < args.shots or args.cameras < 1:
        ap.error("need --shots >= 1, 0 <= --kills < --shots and --cameras >= 1")
    rng = np.random.default_rng(args.seed)
    kill_before = set(int(k) for k in rng.choice(np.arange(1, args.shots), size=args.kills, replace=False))
    tmp = Path(tempfile.mkdtemp(prefix="bench-soak-"))
    store = args.keep or tmp / "store"
    try:
        recorded = recorded_shoot(tmp / "recorded", args.cameras, scale=4)
        serials = sorted(p.name.split("_", 1)[1].rsplit(".", 1)[0] for p in (recorded / "images").iterdir())
        t0 = time.monotonic()
        d = start_daemon(recorded, store)
        lives = [d]
        acked: list[str] = []
        interrupted: set[str] = set()
        serving_s, life_t0 = 0.0, time.monotonic()
        for k in range(args.shots):
            sid = shoot(d)
            acked.append(sid)
            if k in kill_before:
                time.sleep(float(rng.uniform(0.0, args.kill_window_s)))
                with d.cond:
                    if sid not in d.ended:
                        interrupted.add(sid)
                kill(d)
                serving_s += time.monotonic() - life_t0
                d = start_daemon(recorded, store)  # resumes the interrupted shot before it serves
                lives.append(d)
                life_t0 = time.monotonic()
                continue
            with d.cond:
                if not d.cond.wait_for(lambda d=d, sid=sid: sid in d.ended, 60):
                    raise SystemExit(f"shot {sid}: no stored event within 60 s")
        serving_s += time.monotonic() - life_t0
        code = stop(d)
        wall = time.monotonic() - t0
        if code != 0:
            print(f"warning: the last daemon exited {code} on SIGTERM")

        announced = set().union(*(life.frames for life in lives))
        delivered = announced | {(s, c) for s in acked if s not in interrupted for c in serials}
        verified: set[tuple[str, str]] = set()
        where: dict[str, int] = {}
        lost_shots = []
        for sid in acked:
            place, ok = stored_frames(store, sid)
            where[place] = where.get(place, 0) + 1
            if place == "missing":
                lost_shots.append(sid)
            verified |= {(sid, c) for c in ok}
        lost = delivered - verified
        not_taken = sum((s, c) not in delivered | verified for s in interrupted for c in serials)
        print(f"soak: {len(acked)} shots acknowledged, {args.kills} kill -9s, {args.cameras} healthy cameras, "
              f"seed {args.seed}")
        print(f"  shots: {where.get('stored', 0)} stored, {where.get('failed', 0)} failed, "
              f"{where.get('damaged', 0)} stored but damaged, {where.get('missing', 0)} found nowhere; "
              f"{len(interrupted)} interrupted by a kill")
        print(f"  frames: {len(delivered)} delivered, {len(verified)} stored and verified, "
              f"{not_taken} not taken (a kill before the camera delivered)")
        print(f"  frames lost from healthy cameras: {len(lost)}; acknowledged shots lost: {len(lost_shots)}")
        print(f"  throughput: {len(acked) / wall:.2f} shots/s over {wall:.1f} s wall (restarts included), "
              f"{len(acked) / max(serving_s, 1e-9):.2f} shots/s while serving")
        for s, c in sorted(lost)[:20]:
            print(f"  lost: shot {s} camera {c}")
        return 0 if not lost and not lost_shots and not where.get("damaged") else 1
    finally:
        for life in locals().get("lives", []):
            if life.proc.poll() is None:
                life.proc.kill()
                life.proc.wait()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
