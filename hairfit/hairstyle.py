"""From an oriented hair cloud to a full hairstyle: cover strands → head/scalp → example databases →
database selection → voting fitting → synthesis (Hu et al. 2014, §3–§6).

Frames: the cloud is in the world frame (mm, +y up, +z toward the face). The example databases are
simulated about the origin on a sphere of the fitted head radius, so fitting and synthesis run in
head-centred coordinates (the fitted head centre subtracted) and the result is moved back.

Large clouds (multi-view stereo gives 0.5-1 M points): the cloud is voxel-downsampled
(:class:`ThinningConfig`) before the head fit and cover growing, and the cover strands passed on are
capped by count and total length (a seeded subset that keeps the hair covered, :class:`CoverPassesConfig`),
since selection and fitting cost grow linearly with the cover length. The head fit finds the inner
envelope of the visible hair; the scalp the output is rooted on lies beneath it, as deep as the
waviness of the cover strands says the hair layer is (:func:`hairfit.head.hair_layer_depth`).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from hairfit.cloud import OrientedCloud
from hairfit.cover import CoverConfig, grow_cover_passes, thin_cloud
from hairfit.curl import CurlConfig, CurlEstimate, curl_databases, estimate_curl
from hairfit.errors import HairfitError
from hairfit.examples import DatabaseParams, ExampleDatabase, grid_params, load_or_simulate
from hairfit.fitting import Cluster, FitConfig, FitResult, fit_direct, fit_votes
from hairfit.head import (
    HeadConfig,
    HeadModel,
    LayerDepthConfig,
    fit_head,
    hair_layer_depth,
    head_from_mesh,
    inset_head,
    scalp_mesh,
)
from hairfit.headfit import TemplateFitConfig, TemplateHead, fit_template_head
from hairfit.mesh import TriangleMesh
from hairfit.progress import Progress, no_progress, steps
from hairfit.selection import DatabaseScore, select_databases
from hairfit.sketch import SketchConfig, user_examples
from hairfit.strands import StrandSet
from hairfit.superhelix import SphereBoundary
from hairfit.support import HairSupport, SupportConfig, clip_unexplained, explained_clusters
from hairfit.synthesis import SynthesisConfig, Wisp, synthesize

__all__ = [
    "CoverPassesConfig",
    "FitPipelineError",
    "HairstyleConfig",
    "HairstyleResult",
    "ThinningConfig",
    "adapt_cover_config",
    "head_mesh",
    "reconstruct_hairstyle",
]

log = logging.getLogger(__name__)
#: Cell (mm) of the coverage test that chooses the cover strands kept under a budget (:func:`_cover_budget`).
COVER_BUDGET_CELL = 8.0


class FitPipelineError(HairfitError, ValueError):
    """The hairstyle pipeline cannot go on (no cover strands, no cluster, bad method)."""


@dataclass(frozen=True)
class ThinningConfig:
    """How a large cloud is voxel-downsampled before the head fit and cover growing
    (:func:`hairfit.cover.thin_cloud`): multi-view stereo gives 0.5-1 M points, the cover strands need
    far fewer, and the growth and fitting costs grow with them.

    Attributes:
        max_points: clouds with more points are thinned to at most this many.
        min_voxel / max_voxel: mm, the smallest and largest voxel of the downsampling (at most about the
            cover strands' neighbourhood radius, so the hair keeps a few points per neighbourhood).
    """

    max_points: int = 150_000
    min_voxel: float = 1.0
    max_voxel: float = 2.0

    def __post_init__(self) -> None:
        if int(self.max_points) < 1:
            raise FitPipelineError(f"thinning.max_points must be >= 1, got {self.max_points}")
        if not (np.isfinite(self.max_voxel) and 0 < self.min_voxel <= self.max_voxel):
            raise FitPipelineError(f"need 0 < thinning.min_voxel <= thinning.max_voxel (mm), "
                                   f"got {self.min_voxel}, {self.max_voxel}")


@dataclass(frozen=True)
class CoverPassesConfig:
    """How the cover strands are grown over several passes, and how many go on to selection and fitting.

    Attributes:
        scales: the passes' neighbourhood radii as factors of the (density-adapted) cover radius, each pass
            seeded only where the earlier ones left the cloud uncovered
            (:func:`hairfit.cover.grow_cover_passes`), so sparse parts of a cloud (a ponytail's tail) get
            strands too. ``(1.0,)``: one pass.
        max_radius: mm, the largest neighbourhood radius of any pass (and of the density adaptation).
        max_strands / max_length: at most this many cover strands, of at most this total length (mm), go to
            selection and fitting; beyond, a seeded subset that keeps the hair covered first
            (:func:`_cover_budget`). The fitting cost is linear in the cover length; the paper's inputs
            have 700-5,860 strands.
    """

    scales: tuple[float, ...] = (1.0, 2.0, 3.0)
    max_radius: float = 8.0
    max_strands: int = 6000
    max_length: float = 700_000.0

    def __post_init__(self) -> None:
        if not self.scales or any(not (np.isfinite(f) and f > 0) for f in self.scales):
            raise FitPipelineError(f"cover_passes.scales must be positive numbers, got {self.scales!r}")
        if int(self.max_strands) < 1:
            raise FitPipelineError(f"cover_passes.max_strands must be >= 1, got {self.max_strands}")
        if not self.max_length > 0:
            raise FitPipelineError(f"cover_passes.max_length must be a positive number of mm, got {self.max_length}")


@dataclass(frozen=True)
class HairstyleConfig:
    """Options of :func:`reconstruct_hairstyle`: the paper's choices first, then the stages' own configs.

    Attributes:
        method: ``"voting"`` (§5) or ``"ransac"`` (the direct-fitting baseline of Fig. 11).
        databases: example databases to consider; ``None`` means the paper's 18-database grid
            (κ1⁰ ∈ 0.01..0.06, k ∈ 1.0/1.5/2.0, §4) at ``n_phi`` × ``n_lengths`` examples (φ × L) each,
            plus helical databases where the cover strands curl more tightly than the grid's examples
            can (:mod:`hairfit.curl`, parameters ``curl``).
        hair_lengths: ``(shortest, longest)`` hair length from the root, mm, that the grid's examples can
            express (paper: L sampled in 100–400 mm). The examples are simulated from the top of the boundary
            and a strand rooted lower down is the part of an example below its root (§4), so the simulated
            lengths run from ``shortest`` to ``longest`` plus the quarter arc from the top to the boundary's
            equator, ``π R / 2``: otherwise a strand rooted at the side or the back is cut short by up to
            that arc (``benchmarks/RESULTS.md``, "Examples long enough for every root").
        max_databases: keep at most this many after selection (paper: 1–5).
        selection_sample: cover pieces (as the fitting cuts them) used to rank databases.
        scalp_spacing: mm, spacing of the scalp samples used for roots.
        hair_depth: mm; the provisional scalp, which orients the cover strands as they grow, lies this far
            beneath the fitted inner envelope of the cloud (:func:`hairfit.head.inset_head`: the cloud shows
            only the outer layer of the hair). The final scalp, on which the output is rooted and which is
            the result's ``head``, lies at the depth estimated from the waviness of the cover strands
            (:func:`hairfit.head.hair_layer_depth`, parameters ``layer_depth``). The potential roots of
            the fitting stay on the envelope. Neither applies to a given ``scalp`` mesh.
        head_model: the scalp the output is rooted on: ``"ellipsoid"`` (the envelope ellipsoid inset by the
            hair-layer depth above) or ``"template"`` (a template head-and-neck fitted to the inner hair
            envelope, and to ``skin_points`` when given: :func:`hairfit.headfit.fit_template_head`,
            parameters ``template``). Either way the cover strands grow about the provisional scalp and the
            fitting's potential roots lie on the envelope.
        thinning: downsampling of large clouds (:class:`ThinningConfig`).
        cover_passes: cover-growth passes and the cover budget (:class:`CoverPassesConfig`).
        cover: cover-strand growing (:class:`hairfit.cover.CoverConfig`); its neighbourhood radius is
            widened to the cloud's sampling density (:func:`adapt_cover_config`).
        fit: the voting fitting (:class:`hairfit.fitting.FitConfig`: ``T_E``, ``σ``, roots per strand …).
        support: which fits the captured hair explains (:class:`hairfit.support.SupportConfig`): a cluster
            whose example reaches its cover strands from the scalp across space no captured hair runs
            through, or whose cover strands lie on lone curves of the cloud, is dropped (either method).
        synthesis: §6 (:class:`hairfit.synthesis.SynthesisConfig`: ``α`` …).
        sketch: how user-sketched strokes (§7, ``strokes`` of :func:`reconstruct_hairstyle`) become examples and
            how much they weigh (:class:`hairfit.sketch.SketchConfig`).
        cache_dir: folder of simulated databases (None: the default cache).
    """

    method: str = "voting"
    databases: tuple[DatabaseParams, ...] | None = None
    n_phi: int = 8
    n_lengths: int = 8
    hair_lengths: tuple[float, float] = (100.0, 400.0)
    max_databases: int = 3
    selection_sample: int = 300
    scalp_spacing: float = 1.5
    hair_depth: float = 10.0
    layer_depth: LayerDepthConfig = field(default_factory=LayerDepthConfig)
    head_model: str = "ellipsoid"
    template: TemplateFitConfig = field(default_factory=TemplateFitConfig)
    thinning: ThinningConfig = field(default_factory=ThinningConfig)
    cover_passes: CoverPassesConfig = field(default_factory=CoverPassesConfig)
    cover: CoverConfig = field(default_factory=CoverConfig)
    curl: CurlConfig = field(default_factory=CurlConfig)
    fit: FitConfig = field(default_factory=FitConfig)
    support: SupportConfig = field(default_factory=SupportConfig)
    synthesis: SynthesisConfig = field(default_factory=SynthesisConfig)
    sketch: SketchConfig = field(default_factory=SketchConfig)
    cache_dir: str | None = None

    def __post_init__(self) -> None:
        if self.head_model not in ("ellipsoid", "template"):
            raise FitPipelineError(f"unknown head model {self.head_model!r} (use 'ellipsoid' or 'template')")
        if self.method not in ("voting", "ransac"):
            raise FitPipelineError(f"unknown fitting method {self.method!r} (use 'voting' or 'ransac')")
        for name in ("max_databases", "selection_sample"):
            if int(getattr(self, name)) < 1:
                raise FitPipelineError(f"{name} must be >= 1, got {getattr(self, name)}")
        lo, hi = (float(v) for v in self.hair_lengths)
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
            raise FitPipelineError(f"hair_lengths must be (shortest, longest) mm with 0 < shortest <= longest, "
                                   f"got {self.hair_lengths!r}")
        if not (np.isfinite(self.hair_depth) and self.hair_depth >= 0):
            raise FitPipelineError(f"hair_depth must be a non-negative number of mm, got {self.hair_depth}")


@dataclass
class HairstyleResult:
    strands: StrandSet  # world frame
    cover: StrandSet  # world frame
    head: HeadModel | TemplateHead
    clusters: list[Cluster]
    wisps: list[Wisp]
    examples: StrandSet  # head-centred (simulation) frame, all kept databases
    scores: list[DatabaseScore]
    fit: FitResult
    report: dict[str, Any]  # JSON-ready summary: counts, per-database scores, timings


def head_mesh(head: HeadModel | TemplateHead) -> TriangleMesh:
    """The whole fitted head as a mesh, mm, world frame: the template's deformed head-and-neck mesh, or the
    closed ellipsoid of an ellipsoid head (the scalp alone when the head was given as a scalp mesh)."""
    if isinstance(head, TemplateHead):
        return head.mesh
    if np.all(np.asarray(head.radii) > 0):
        whole = HeadConfig(scalp_min_elevation_deg=-90.0, scalp_front_elevation_deg=-90.0)
        return scalp_mesh(head.center, head.radii, config=whole)
    return head.scalp


#: ``σ κ`` of the strands' low-pass (``SynthesisConfig.smooth``) at most: a Gaussian of width ``σ`` keeps
#: ``exp(-(σ κ)² / 2)`` of a curl of curvature ``κ``, 99 % here.
CURL_KEPT = math.sqrt(-2.0 * math.log(0.99))


def _databases(cfg: HairstyleConfig, radius: float) -> list[DatabaseParams]:
    # simulate on the fitted head: the radius is rounded to the mm so nearby heads share the cache
    r = float(round(radius))
    if cfg.databases is not None:
        return [replace(p, radius=r) for p in cfg.databases]
    lo, hi = (float(v) for v in cfg.hair_lengths)
    # examples start at the top: a root on the equator needs the quarter arc more (cfg.hair_lengths)
    longest = float(round(hi + math.pi * r / 2.0))
    return list(grid_params(n_phi=cfg.n_phi, n_lengths=cfg.n_lengths, length_min=lo, length_max=longest, radius=r))


def adapt_cover_config(cloud: OrientedCloud, cover: CoverConfig, *, sample: int = 5000, max_radius: float = 8.0) -> CoverConfig:
    """``cover`` with its neighbourhood radius raised to the cloud's density.

    Growing needs ``min_neighbours`` points within ``radius``; stereo clouds vary from dense (PMVS, ~1 M
    points) to sparse. The radius becomes 1.25 × the median distance to the ``(min_neighbours + 2)``-th
    neighbour (never below the configured radius, never above ``max_radius`` mm); the cover radius
    follows at 0.75 × the radius.
    """
    from scipy.spatial import cKDTree

    n = len(cloud)
    k = cover.min_neighbours + 2
    if n <= k:
        return cover
    pick = np.random.default_rng(0).choice(n, size=min(sample, n), replace=False)
    d, _ = cKDTree(cloud.points).query(cloud.points[pick], k=k + 1)
    radius = float(np.clip(1.25 * np.median(d[:, -1]), cover.radius, max_radius))
    if radius <= cover.radius:
        return cover
    log.info("cover strands: neighbourhood radius %.2f mm for this cloud's density", radius)
    return replace(cover, radius=radius, cover_radius=max(cover.cover_radius, 0.75 * radius))


def _cover_budget(strands: StrandSet, max_strands: int, max_length: float, seed: int, *,
                  cell: float = COVER_BUDGET_CELL) -> np.ndarray:
    """Sorted indices of at most ``max_strands`` of ``strands``, of total length at most ``max_length`` mm
    (all of them when they fit), chosen to keep the hair covered.

    The strands are visited in a seeded random order; a first pass keeps each strand of which at least
    half the ``cell``-mm cells it passes through hold no kept strand yet, a second pass fills what is left
    of the budget in the same order. A plain random subset thins every region alike and leaves holes
    wherever a few long strands were the only cover (a ponytail's tail: with a third of the strands kept,
    two thirds of its hair lay over 15 mm from any kept cover sample).
    """
    lengths = strands.lengths()
    if lengths.size <= max_strands and lengths.sum() <= max_length:
        return np.arange(lengths.size)
    order = np.random.default_rng(seed).permutation(lengths.size)
    cells = np.floor(strands.points.astype(np.float64) / cell).astype(np.int64)
    _, cell_id = np.unique(cells, axis=0, return_inverse=True)
    cell_id = cell_id.reshape(-1)
    covered = np.zeros(int(cell_id.max()) + 1, dtype=bool)
    kept = np.zeros(lengths.size, dtype=bool)
    total, n = 0.0, 0
    offsets = strands.offsets
    for i in order:  # one small array per strand (thousands of strands)
        if n >= max_strands or total + lengths[i] > max_length:
            continue
        mine = cell_id[offsets[i] : offsets[i + 1]]
        if np.mean(~covered[mine]) >= 0.5:
            covered[mine] = True
            kept[i] = True
            total += lengths[i]
            n += 1
    for i in order:  # the rest of the budget, in the same order
        if n >= max_strands:
            break
        if not kept[i] and total + lengths[i] <= max_length:
            kept[i] = True
            total += lengths[i]
            n += 1
    if n == 0:
        kept[order[0]] = True
    return np.flatnonzero(kept)


def _drop_unexplained(fit: FitResult, examples: StrandSet, support: HairSupport) -> dict[str, Any]:
    """Drop from ``fit`` the clusters the captured hair does not explain (:mod:`hairfit.support`); their cover
    pieces join the unclaimed. Returns the report's figures."""
    keep, gap, share = explained_clusters(fit.clusters, examples, fit.strands, support)
    cfg = support.config
    dropped = [c for c, k in zip(fit.clusters, keep, strict=True) if not k]
    if dropped:
        fit.clusters = [c for c, k in zip(fit.clusters, keep, strict=True) if k]
        fit.unclaimed = np.union1d(fit.unclaimed, np.concatenate([c.strands for c in dropped])).astype(np.int64)
    log.info("hair support: %d of %d clusters dropped (%d by a gap in their path from the scalp, %d on lone curves)",
             len(dropped), keep.size, int((gap > cfg.max_gap).sum()), int((share < cfg.min_member_sheet).sum()))
    return {"clusters_dropped": len(dropped), "dropped_by_gap": int((gap > cfg.max_gap).sum()),
            "dropped_off_sheet": int((share < cfg.min_member_sheet).sum()),
            "sheet_points": len(support.sheet_points)}


def reconstruct_hairstyle(cloud: OrientedCloud, *, cover: StrandSet | None = None, scalp: TriangleMesh | None = None,
                          databases: list[ExampleDatabase] | None = None, config: HairstyleConfig | None = None,
                          skin_points: np.ndarray | None = None, strokes: list[np.ndarray] | None = None,
                          mirror_strokes: bool = False, progress: Progress = no_progress) -> HairstyleResult:
    """Run the whole §3–§6 chain on ``cloud``.

    ``strokes``: user-sketched strands (§7), world polylines ``(n, 3)`` mm, root first (3D strokes, or 2D ones
    lifted with :func:`hairfit.sketch.strokes_to_world`): they become user examples rooted on the scalp
    (mirrored ``x → −x`` about the head too with ``mirror_strokes``), fitted with priority and given wisps of
    their own in synthesis (:mod:`hairfit.sketch`; the result's ``examples`` end with them).

    ``cover``, ``scalp`` and ``databases`` (already simulated, e.g. read with ``hairbooth fit --db``) skip
    their own stages when given. ``skin_points`` ``(M, 3)`` mm (face/neck surface points, optional) help the
    template head fit (``config.head_model == "template"``). ``progress(stage, fraction)`` is called as the
    stages advance.
    """
    cfg = config or HairstyleConfig()
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    progress("head", 0.0)
    thin = cfg.thinning
    work, voxel = thin_cloud(cloud, max_points=thin.max_points, min_voxel=thin.min_voxel, max_voxel=thin.max_voxel)
    timings["thin_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    # the project frame puts the head centre at the origin: the fit starts there (and may move away)
    fitted: TemplateHead | None = None
    head: HeadModel | TemplateHead
    if scalp is not None:
        head = envelope = head_from_mesh(scalp)
    else:
        envelope = fit_head(work.points, initial_center=np.zeros(3), orientations=work.orientations)
        head = inset_head(envelope, cfg.hair_depth) if cfg.hair_depth > 0 else envelope
        if cfg.head_model == "template":
            fitted = fit_template_head(work.points, orientations=work.orientations, skin_points=skin_points,
                                       config=cfg.template, initial=envelope)
    timings["head_s"] = time.perf_counter() - t0
    centre = np.asarray(head.center, dtype=np.float64)

    t0 = time.perf_counter()
    progress("cover", 0.0)
    if cover is None:
        passes = cfg.cover_passes
        cover_cfg = adapt_cover_config(work, cfg.cover, max_radius=passes.max_radius)
        grown = grow_cover_passes(work, config=cover_cfg, scales=passes.scales, max_radius=passes.max_radius,
                                  head_center=centre, scalp=head.scalp)
        cover = grown.strands
        cover_stats = {"coverage": grown.coverage, "seeds_tried": grown.seeds_tried, "radius_mm": cover_cfg.radius,
                       "passes": [{"radius_mm": r, "strands": n} for r, n in grown.passes],
                       "cloud_points": len(work), "voxel_mm": voxel}
        keep = _cover_budget(cover, passes.max_strands, passes.max_length, cfg.fit.seed)
        if keep.size < cover.n_strands:
            cover_stats["dropped"] = cover.n_strands - keep.size
            cover = cover.select(keep)
    else:
        cover_stats = {}
    if cover.n_strands == 0:
        raise FitPipelineError("no cover strands could be grown from the cloud (is it an oriented hair cloud?)")
    depth = 0.0
    final: HeadModel | TemplateHead = head
    if fitted is not None:
        final = fitted
    elif scalp is None:
        depth = hair_layer_depth(cover, envelope, config=cfg.layer_depth)
        final = inset_head(envelope, depth) if depth > 0 else envelope
    head = final
    timings["cover_s"] = time.perf_counter() - t0

    local_cover = cover.transform(translation=-centre)
    scalp_pts = head.scalp.sample_surface(cfg.scalp_spacing, rng=np.random.default_rng(cfg.fit.seed)) - centre
    # the potential roots stay on the envelope: the examples were simulated on it, and the fit is of the
    # outer layer; the synthesized strands are rooted on the scalp beneath
    fit_scalp_pts = scalp_pts if envelope is head else (
        envelope.scalp.sample_surface(cfg.scalp_spacing, rng=np.random.default_rng(cfg.fit.seed)) - centre)

    user: StrandSet | None = None
    if strokes:
        user = user_examples(strokes, scalp_pts + centre, centre, mirror=mirror_strokes,
                             config=cfg.sketch).transform(translation=-centre)

    t0 = time.perf_counter()
    progress("examples", 0.0)
    curl_report: dict[str, object] | None = None
    curl: CurlEstimate | None = None
    if databases:
        dbs = list(databases)
        for db in dbs:
            if abs(db.params.radius - envelope.radius) > 0.1 * envelope.radius:
                log.warning("database %s was simulated on a %.0f mm boundary, the fitted head is %.0f mm",
                            db.params.name(), db.params.radius, envelope.radius)
    else:
        # on the envelope: the outer layer, which the cover strands sample, drapes over the hidden layers
        params = _databases(cfg, envelope.radius)
        if cfg.databases is None:
            curl = estimate_curl(local_cover, cfg.curl)
            extra = curl_databases(curl, params[0], cfg.curl)
            params += extra
            curl_report = {**curl.to_dict(), "databases": [p.name() for p in extra]}
        dbs = []
        for i, p in enumerate(params):
            db, _ = load_or_simulate(p, cache_dir=cfg.cache_dir)
            dbs.append(db)
            steps(progress, "examples", i + 1, len(params))
    timings["examples_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    progress("selection", 0.0)
    sel_cfg = replace(cfg.fit, roots_per_strand=min(cfg.fit.roots_per_strand, 2))
    scores, reason = select_databases(local_cover, [(db.params.name(), db.strands) for db in dbs], fit_scalp_pts,
                                      max_keep=cfg.max_databases, sample=cfg.selection_sample, config=sel_cfg)
    kept = [s.index for s in scores if s.kept]
    examples = StrandSet.concatenate([dbs[i].strands for i in kept] + ([user] if user is not None else []))
    n_user = user.n_strands if user is not None else 0
    is_user = np.arange(examples.n_strands) >= examples.n_strands - n_user
    timings["selection_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    progress("fitting", 0.0)
    if cfg.method == "voting":
        weight = np.where(is_user, cfg.sketch.vote_weight, 1.0)
        fit = fit_votes(local_cover, examples, fit_scalp_pts, config=cfg.fit, example_weight=weight, in_place=is_user)
    else:
        fit = fit_direct(local_cover, examples, fit_scalp_pts, inits=cfg.fit.roots_per_strand, config=cfg.fit)
    timings["fitting_s"] = time.perf_counter() - t0
    # the hair volume's walls are the fitted head itself, in the head-centred frame of the fitting
    body = head.translated(-centre)
    support_report: dict[str, Any] = {}
    support = None
    if cfg.support.enabled and fit.clusters:
        t0 = time.perf_counter()
        support = HairSupport.build(work.points.astype(np.float64) - centre, work.orientations, body=body,
                                    config=cfg.support)
        support_report = _drop_unexplained(fit, examples, support)
        timings["support_s"] = time.perf_counter() - t0
    if not fit.clusters:
        raise FitPipelineError(f"the fitting found no cluster among {cover.n_strands} cover strands "
                               f"({fit.n_votes} votes); the cloud may not be hair")

    t0 = time.perf_counter()
    progress("synthesis", 0.0)
    boundary = SphereBoundary(radius=float(np.min(head.radii)) * 0.98)
    syn = cfg.synthesis
    if syn.smooth > 0:
        # the low-pass keeps the hair's own curls: at most 1 % off the amplitude of the cover's curvature
        curl = curl if curl is not None else estimate_curl(local_cover, cfg.curl)
        if curl.curvature > 0:
            syn = replace(syn, smooth=min(syn.smooth, CURL_KEPT / curl.curvature))
    local_hair, wisps = synthesize(fit.clusters, examples, fit.strands, scalp_pts, boundary=boundary, body=body,
                                   config=syn, own=fit.best, parent=fit.parent, user=user,
                                   user_share=cfg.sketch.wisp_share, user_radius=cfg.sketch.wisp_radius)
    if support is not None:
        n_before = local_hair.n_strands
        local_hair, removed = clip_unexplained(local_hair, support)
        support_report.update(strands_dropped=n_before - local_hair.n_strands, length_clipped=round(removed, 4))
    hair = local_hair.transform(translation=centre)
    timings["synthesis_s"] = time.perf_counter() - t0
    progress("done", 1.0)

    report: dict[str, Any] = {
        "method": cfg.method,
        "cloud_points": len(cloud),
        "cover_strands": cover.n_strands,
        **{f"cover_{k}": v for k, v in cover_stats.items()},
        "head": {"center_mm": centre.round(3).tolist(), "radii_mm": np.asarray(head.radii).round(3).tolist(),
                 "envelope_radii_mm": np.asarray(envelope.radii).round(3).tolist(), "hair_depth_mm": round(depth, 2),
                 "model": "given" if scalp is not None else cfg.head_model,
                 **({"template": fitted.report} if fitted is not None else {})},
        "databases": [{"name": dbs[s.index].params.name(), "score_mm2": round(s.score, 4), "explained": round(s.explained, 4),
                       "kept": s.kept} for s in scores],
        "database_selection": reason,
        **({"cover_curl": curl_report} if curl_report is not None else {}),
        "examples": examples.n_strands,
        **({"sketch": {"user_examples": n_user, "mirrored": bool(mirror_strokes),
                       "clusters_of_user_examples": int(sum(bool(is_user[c.example]) for c in fit.clusters)),
                       "vote_weight": cfg.sketch.vote_weight, "wisp_share": cfg.sketch.wisp_share}}
           if n_user else {}),
        "fits": fit.n_fits,
        "votes": fit.n_votes,
        "clusters": len(fit.clusters),
        "cover_pieces": fit.strands.n_strands,
        "cover_claimed": round(fit.claimed_fraction(), 4),
        "cluster_sizes": sorted((int(c.strands.size) for c in fit.clusters), reverse=True)[:50],
        **({"support": support_report} if support_report else {}),
        "wisps": len(wisps),
        "output_strands": hair.n_strands,
        "smooth_mm": round(float(syn.smooth), 2),
        "bundle_fill": cfg.synthesis.fill_bundles,
        "threshold_mm2": cfg.fit.threshold,
        "timings_s": {**{k: round(v, 3) for k, v in timings.items()},
                      **{f"fit_{k}": round(v, 3) for k, v in fit.timings.items()}},
    }
    return HairstyleResult(hair, cover, head, fit.clusters, wisps, examples, scores, fit, report)
