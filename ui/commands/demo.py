"""``hairbooth demo-cloud --out DIR``: the fitting half of the method alone, from a sampled cloud to strands.

No images and no booth (that is ``hairbooth demo``): a synthetic subject from the studio (head,
ground-truth hairstyle), an unprocessed oriented cloud of its visible hair with outliers, as multi-view
stereo gives, then the paper's chain (cover strands, head fit, example databases, database selection,
voting fitting, synthesis) and an evaluation against the truth. Progress goes to stderr; every output
lands in DIR, and the last lines say where.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

from hairfit.cloud import write_cloud
from hairfit.formats import bind_groom, write_groom, write_strands
from hairfit.hairstyle import HairstyleConfig, reconstruct_hairstyle
from hairfit.mesh import write_mesh
from hairfit.metrics import evaluate, format_report
from ui.commands.fit import preview
from ui.progress import ProgressDisplay


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo-cloud", help="the fitting half alone: synthetic subject -> sampled cloud -> hairstyle -> evaluation",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (default out/demo)")
    p.add_argument("--style", default="wavy", help="ground-truth style (hairbooth synth styles)")
    p.add_argument("--truth-strands", type=int, default=20_000, help="strands of the ground-truth hairstyle")
    p.add_argument("--points", type=int, default=120_000, help="cloud points (inliers + outliers)")
    p.add_argument("--outliers", type=float, default=0.3, help="outlier fraction of the cloud")
    p.add_argument("--strands", type=int, default=30_000, help="output strands")
    p.add_argument("--databases", type=int, default=2, help="example databases kept after selection")
    p.add_argument("--seed", type=int, default=0, help="seed of the subject, the cloud and the fitting (default 0)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from studio.cloud_sampler import sample_cloud
    from studio.head import default_head
    from studio.styles import generate_style

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    head = default_head()
    base = HairstyleConfig()
    cfg = replace(base, max_databases=args.databases, fit=replace(base.fit, seed=args.seed),
                  synthesis=replace(base.synthesis, n_strands=args.strands, seed=args.seed))
    with ProgressDisplay() as show:
        show("truth", 0.0, f"{args.style}, {args.truth_strands} strands")
        truth = generate_style(args.style, n_strands=args.truth_strands, seed=args.seed)
        write_strands(out / "truth.hair", truth)
        write_mesh(out / "head.ply", head.mesh())
        show("truth", 1.0)
        show("sampling", 0.0, f"{args.points} points, {args.outliers:.0%} outliers")
        sample = sample_cloud(truth, head, n_points=args.points, outliers=args.outliers, rng=args.seed)
        write_cloud(out / "cloud.ply", sample.cloud)
        show("sampling", 1.0)
        # then reconstruct_hairstyle's own stages: head, cover, examples, selection, fitting, synthesis
        result = reconstruct_hairstyle(sample.cloud, config=cfg, progress=show)
        show("export", 0.0, "hair.hair hair.usdc hair.abc hair.data hair.ply, cover, scalp, preview")
        exports = [out / f"hair{ext}" for ext in (".hair", ".usdc", ".abc", ".data", ".ply")]
        groom = bind_groom(result.strands, result.head.scalp)
        for path in exports:
            write_groom(path, groom)
        write_strands(out / "cover.hair", result.cover)
        write_mesh(out / "scalp.ply", result.head.scalp)
        preview(result, out / "preview.png")
        show("export", 1.0)
        show("evaluation", 0.0, "against the ground truth")
        metrics = {"hairstyle": evaluate(result.strands, truth, scalp=head.mesh()),
                   "cover": evaluate(result.cover, truth)}
        show("evaluation", 1.0)
    report = {**result.report, "evaluation": metrics, "total_s": round(time.perf_counter() - t_start, 2)}
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    print(format_report(metrics["hairstyle"]))
    r = result.report
    print(f"\n{r['cover_strands']} cover strands -> {r['clusters']} clusters -> {r['wisps']} wisps -> "
          f"{r['output_strands']} strands in {report['total_s']:.0f} s "
          f"(databases: {', '.join(d['name'] for d in r['databases'] if d['kept'])})")
    print(f"outputs in {out.resolve()}/: hair.hair hair.usdc hair.abc hair.data hair.ply (hairstyle), cover.hair, cloud.ply, "
          "truth.hair, head.ply, scalp.ply, preview.png, report.json")
    return 0
