"""Benchmark: the shot checks (capture.checks) on clean replays (false alarms, the spread of every measure) and on
each image fault (the measure of the faulty camera), with how long the checks took after storing.

Each recorded shoot is replayed ``--shots`` times through one mock-booth daemon (:func:`ui.wiring.build_daemon`:
the real shot, store and checks code), so a camera's first shot is judged against its neighbours and the
later ones against its own history; then once per fault in ``--faults`` with a fresh daemon. The thresholds of
:class:`capture.checks.CheckConfig` are set between the clean spread and the faulty values printed here.

Run: .venv/bin/python benchmarks/bench_checks.py SHOOT [SHOOT ...] [--shots 20]
     [--faults defocus:12 defocus:12:4 overexpose:12 overexpose:12:1 bumped:40:2 bumped:40:0.5]
(a shoot: ``hairbooth synth shoot --style short_straight --strands 6000 --out /tmp/shoot66``)
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from capture.checks import CHECKS_FILE
from ui.wiring import build_daemon, mock_config

MEASURES = ("focus_ratio", "highlights", "shadows", "hair_ratio", "drift_px")


def _shots(shoot: Path, store: Path, faults: list[str], n: int) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """``n`` replayed shots: (summary, checks.json) of each."""
    d = build_daemon(mock_config(shoot, store), faults=faults, pipeline=lambda p, pr, **k: {})
    out = []
    try:
        d.start()
        for _ in range(n):
            r = d.shoot_and_wait(120)
            summary = d.wait_checks(r.shot_id, 300)
            assert summary is not None and r.shoot_dir is not None, f"shot {r.shot_id} was not checked"
            out.append((summary, json.loads((r.shoot_dir / CHECKS_FILE).read_text())))
    finally:
        d.stop()
    return out


def _edge(c: dict[str, Any]) -> float:
    return max(c["measures"].get("edge_hair", {"": 0.0}).values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("shoots", nargs="+", type=Path)
    ap.add_argument("--shots", type=int, default=20)
    ap.add_argument("--faults", nargs="*", default=["defocus:12", "defocus:12:4", "overexpose:12", "overexpose:12:1",
                                                     "bumped:40:2", "bumped:40:0.5"])
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for k, shoot in enumerate(args.shoots):
            runs = _shots(shoot, Path(tmp) / f"clean{k}", [], args.shots)
            alarms = sum(len(s["failures"]) for s, _ in runs)
            cams = [c for _, full in runs for c in full["cameras"].values()]
            secs = [s["seconds"] for s, _ in runs]
            cpu = [s["cpu_s"] for s, _ in runs]
            print(f"{shoot}: {len(runs)} clean shots x {len(runs[0][1]['cameras'])} cameras: {alarms} false alarm(s); "
                  f"checks took {np.median(secs):.1f} s median, {max(secs):.1f} s max after storing "
                  f"({np.median(cpu):.1f} CPU-s median)")
            for s, _ in runs:
                for f in s["failures"]:
                    print(f"   false alarm: {f['message']}")
            for m in MEASURES:
                v = np.array([c["measures"][m] for c in cams if c["measures"].get(m) is not None], float)
                if len(v):
                    print(f"   clean {m:<12} min {v.min():8.3f}  median {np.median(v):8.3f}  max {v.max():8.3f}")
            e = np.array([_edge(c) for c in cams])
            print(f"   clean {'edge_hair':<12} min {e.min():8.3f}  median {np.median(e):8.3f}  max {e.max():8.3f}")
            for fault in args.faults:
                target = fault.split(":")[1]
                (summary, full), = _shots(shoot, Path(tmp) / f"{k}-{fault.replace(':', '_')}", [fault], 1)
                cam = next(c for c in full["cameras"].values() if str(c["position"]) == target or c["serial"] == target)
                named = [f["message"] for f in summary["failures"]]
                vals = ", ".join(f"{m} {cam['measures'][m]:.3f}" for m in MEASURES if cam["measures"].get(m) is not None)
                print(f"   {fault:<16} {vals}; named: {'; '.join(named) or 'nothing'}")


if __name__ == "__main__":
    main()
