"""Benchmark: a 66-view 864×1296 synthetic shoot through ``hairbooth run`` (every stage, from the photos).

Renders the shoot first (``studio.shoot``; not counted), then runs ``recon.pipeline.run_pipeline``
with the default configuration — what the capture daemon runs — and prints each stage's time and peak memory
(resident set size sampled every 50 ms while the stage runs) against the issue's targets:

* orientation maps (the ``orient`` stage) ≤ 30 s
* stereo + fusion (the ``stereo`` and ``cloud`` stages) ≤ 4 min
* the whole run ≤ 8 min
* peak memory ≤ 8 GB

The example databases are simulated once and cached (``~/.cache/hairbooth/examples``); a cold cache adds their
simulation to the ``hairstyle`` stage, which the output says. Prints figures only (no assertions).

    .venv/bin/python benchmarks/bench_pipeline.py [--cameras 66] [--style wavy] [--strands 30000] [--keep DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

from recon.pipeline import RECON_STAGES, STAGES, PipelineConfig, run_pipeline
from studio.head import default_head
from studio.shoot import write_synthetic_shoot
from studio.styles import generate_style

TARGETS_S = {"orientation maps (orient)": (("orient",), 30.0), "stereo + fusion (stereo, cloud)": (("stereo", "cloud"), 240.0)}
TOTAL_S = 480.0
PEAK_GB = 8.0


def _rss_bytes() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * 4096


class StagePeaks:
    """Samples the resident set size every ``interval`` s; the peak goes to the stage last named by progress."""

    def __init__(self, interval: float = 0.05) -> None:
        self.stage = "start"
        self.peaks: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(interval,), daemon=True)

    def _run(self, interval: float) -> None:
        while not self._stop.wait(interval):
            rss = _rss_bytes()
            self.peaks[self.stage] = max(self.peaks.get(self.stage, 0), rss)

    def progress(self, stage: str, fraction: float | None = None, message: str = "") -> None:
        self.stage = stage

    def __enter__(self) -> StagePeaks:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def _print_stages(report: dict, peaks: StagePeaks, names: tuple[str, ...]) -> None:
    for name in names:
        st = report["stages"][name]
        print(f"  {name:<10} {st['status']:<8} {st['seconds']:8.1f} s   peak RSS {peaks.peaks.get(name, 0) / 2**30:5.2f} GB",
              flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cameras", type=int, default=66)
    ap.add_argument("--style", default="wavy")
    ap.add_argument("--strands", type=int, default=30000, help="strands of the ground-truth hairstyle that is photographed")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", type=Path, default=None, help="write the shoot here and keep it (a second run resumes)")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench-pipeline-") as tmp:
        shoot = (args.keep or Path(tmp)) / "shoot"
        if not (shoot / "manifest.json").is_file():
            t = time.perf_counter()
            truth = generate_style(args.style, n_strands=args.strands, seed=args.seed)
            write_synthetic_shoot(shoot, truth, default_head().mesh(resolution_mm=6.0), seed=args.seed, n_cameras=args.cameras)
            print(f"shoot: {args.cameras} views of {args.style!r} ({args.strands} strands) rendered in "
                  f"{time.perf_counter() - t:.1f} s (not counted)")
        with StagePeaks() as peaks:
            # the recon stages first, so that their figures are out even if the hairstyle stages fail;
            # the second call skips them (up to date) and runs the rest
            t = time.perf_counter()
            recon = run_pipeline(shoot, stages=RECON_STAGES, config=PipelineConfig(), progress=peaks.progress)
            t_recon = time.perf_counter() - t
            _print_stages(recon, peaks, RECON_STAGES)
            for label, (names, budget) in TARGETS_S.items():
                took = sum(recon["stages"][n]["seconds"] for n in names)
                print(f"{label}: {took:.1f} s ({took / budget:.2f} of the {budget:.0f} s target)")
            t = time.perf_counter()
            report = run_pipeline(shoot, stages=STAGES, config=PipelineConfig(), progress=peaks.progress)
            total = t_recon + time.perf_counter() - t
        stages = report["stages"]
        _print_stages(report, peaks, STAGES[len(RECON_STAGES):])
        print(f"run: {report['views']} views, {total:.1f} s in all ({total / TOTAL_S:.2f} of the {TOTAL_S:.0f} s target)")
        peak = max(peaks.peaks.values()) / 2**30
        print(f"peak memory: {peak:.2f} GB ({peak / PEAK_GB:.2f} of the {PEAK_GB:.0f} GB target)")
        cloud, hs = stages["cloud"]["info"], stages["hairstyle"]["info"]
        print(f"cloud {cloud.get('points')} points; {hs.get('cover_strands')} cover strands, {hs.get('clusters')} clusters, "
              f"{hs.get('strands')} strands; hairstyle timings {hs.get('timings_s')}")
        print(f"outputs: {report['outputs']['exports']}")


if __name__ == "__main__":
    main()
