"""The settings of the strand synthesis (:mod:`hairfit.synthesis`, Hu et al. 2014 §6): the paper's α and the
strand spacing up front, the rest in named groups, each field with its unit and meaning. Measurements behind
the values are in ``benchmarks/RESULTS.md``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from hairfit.errors import ParameterError
from hairfit.volume import N_DIRECTIONS

__all__ = ["BundleFillConfig", "OwnEndConfig", "RibbonConfig", "RootConfig", "SignedDistance", "SynthesisConfig", "TailConfig"]


class SignedDistance(Protocol):
    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(d, grad)``: signed distance (mm, < 0 inside) and its gradient."""
        ...


def _check(group: str, name: str, value: float, *, low: float = 0.0, strict: bool = True, unit: str = "mm") -> None:
    """Raise :class:`ParameterError` unless ``value`` is finite and above ``low`` (or at least it, ``strict=False``)."""
    ok = np.isfinite(value) and (value > low if strict else value >= low)
    if not ok:
        bound = f"> {low:g}" if strict else f">= {low:g}"
        raise ParameterError(f"synthesis parameter {group}{name} must be a number {bound} {unit}, got {value}".rstrip())


@dataclass(frozen=True)
class RibbonConfig:
    """How cover strands of one cluster are grouped into ribbons (§6, step 2).

    Attributes:
        gap: mm; strands whose mean offsets from the example differ by less than this join a ribbon.
            Small, because a wisp's unmatched runs are placed from its ribbon centres, and a wide ribbon
            averages apart strands that lie side by side in the hair.
        overlap: share (0..1); ... and whose example segments overlap by at least this share of the shorter one.
    """

    gap: float = 1.0
    overlap: float = 0.3

    def __post_init__(self) -> None:
        _check("ribbons.", "gap", self.gap)


@dataclass(frozen=True)
class TailConfig:
    """Where a wisp's unmatched tail (after its last matched sample) is cut (§6, step 4).

    An example hangs under gravity; where the fitted transform turned it away from gravity, or it runs
    past the captured hair, nothing supports it. The same rules cut a member's own tail.

    Attributes:
        rise: mm; cut where the tail climbs this far above its last matched sample.
        spread: mm; ... or where it moves this much farther from the vertical head axis than that sample.
        gap: mm; ... or where it gets farther than this from every cover sample (past the end of the
            captured hair; ``inf``: no such test).
        angle: degrees (0, 180]; ... and a cover sample within ``gap`` counts only if it runs along the tail
            within this angle, sign-free (>= 90: any direction counts). Over short hair lying crosswise,
            or a layer combed another way, an example's tail is not the hair there.
    """

    rise: float = 5.0
    spread: float = 40.0
    gap: float = 10.0
    angle: float = 40.0

    def __post_init__(self) -> None:
        if not 0.0 < self.angle <= 180.0:
            raise ParameterError(f"synthesis parameter tails.angle must be in (0, 180] degrees, got {self.angle}")


@dataclass(frozen=True)
class RootConfig:
    """How the output strands are rooted on the scalp and kept out of the head (§6, step 5).

    Attributes:
        blend: mm of arc length over which a strand's move onto its nearest scalp sample fades out.
        spread: mm; hair lying on the scalp covers the roots of the hair beneath it, so the strands of a
            wisp of two or more cover strands start at a uniformly drawn sample of its first ``spread`` mm
            (0: all at the wisp's root). A single cover strand's fit is one strand and keeps its start; a
            strand whose member has its own root side starts on that instead.
        reach: mm; ... counting only the samples while the wisp runs within this distance of the head
            (a start far above the scalp would bend down onto it at a wrong angle).
        min_strand: mm; ... and leaving every strand at least this long.
        clearance: mm; strands are kept at least this far outside the head boundary.
    """

    blend: float = 30.0
    spread: float = 60.0
    reach: float = 6.0
    min_strand: float = 50.0
    clearance: float = 0.5

    def __post_init__(self) -> None:
        _check("roots.", "blend", self.blend)


@dataclass(frozen=True)
class OwnEndConfig:
    """When a wisp member's own best fit (:attr:`hairfit.fitting.FitResult.best`) replaces the wisp's hidden
    parts for the strands following that member (§6, step 5).

    Beyond the captured hair (the root side before the first matched sample, the tail after the last)
    each strand follows its member's own fit, moved rigidly to meet it at the fit's sample nearest the
    joint, so the strands of one wisp part toward their own roots and ends instead of running on as
    parallel copies of one curve. A member captured over only part of its wisp's range joins its own fit
    at its own first / last sample where that fit runs along at least as much captured hair as the
    wisp's stretch does (where many short cover strands make a wisp: the nape of short hair, a
    ponytail's gathered hair).

    Attributes:
        joint_gap: mm; an own fit whose nearest sample is farther than this from the joint is not used
            (the wisp's part is kept).
        support_gap: mm; a cover sample within this distance (running along within ``tails.angle``)
            counts as captured hair supporting a stretch. Narrower than ``tails.gap``: a wide band takes
            in the neighbouring hair a fit drifts onto.
        along_cover: a member's own tail first runs along the rest of its cover strand (the pieces the
            fitting cut after its own, :func:`hairfit.fitting.split_strands`), then on along the own fit of
            that strand's last piece beyond the strand's end. The captured hair says where a strand goes
            better than an example fitted to one piece of it does: without this a wisp ends about where its
            piece does, and a strand captured over several pieces comes out as several short ones.
    """

    joint_gap: float = 10.0
    support_gap: float = 4.0
    along_cover: bool = True

    def __post_init__(self) -> None:
        for name in ("joint_gap", "support_gap"):
            _check("own_ends.", name, getattr(self, name))


@dataclass(frozen=True)
class BundleFillConfig:
    """How output strands are spread into the hidden inside of hair bundles (:mod:`hairfit.volume`).

    A strand on a bundle's skin is moved a random share ``f = 1 - sqrt(u)`` (``u`` uniform, so the strands
    spread evenly over the cross-section) of the way to the bundle's axis; the move is averaged along the
    strand, so a strand moves as a whole and a curl keeps its turns.

    Attributes:
        voxel: mm, edge of the hair volume's voxels.
        wall: voxels of dilation of the cover strands into walls.
        ray: mm, length of the rays that test whether a voxel is enclosed.
        hits: how many of the 26 rays must meet a wall (1..26).
        min_depth: mm; only where the volume is at least this deep ...
        margin: mm; ... its medial point lies in a hidden cavity (not inside a wall) and this far clear of
            the head.
        smooth: mm; the move is averaged over ``± smooth`` along the strand.
    """

    voxel: float = 3.0
    wall: int = 2
    ray: float = 70.0
    hits: int = 20
    min_depth: float = 6.0
    margin: float = 10.0
    smooth: float = 40.0

    def __post_init__(self) -> None:
        for name in ("voxel", "ray"):
            _check("fill.", name, getattr(self, name))
        if not 1 <= int(self.hits) <= N_DIRECTIONS:
            raise ParameterError(f"synthesis parameter fill.hits must be in 1..{N_DIRECTIONS} ray directions, "
                                 f"got {self.hits}")
        if int(self.wall) < 0:
            raise ParameterError(f"synthesis parameter fill.wall must be >= 0 voxels, got {self.wall}")
        for name in ("min_depth", "margin", "smooth"):
            _check("fill.", name, getattr(self, name), strict=False)


@dataclass(frozen=True)
class SynthesisConfig:
    """Parameters of §6: the paper's, then the named groups of this implementation's own choices.

    Attributes:
        alpha: ``α`` of Eq. 7, the weight of the smoothness term that places a wisp's unmatched runs
            (paper: 5).
        spacing: mm, sample step of the examples and wisps (the index ``s_i`` of Eq. 7).
        n_strands: output strands in total.
        strand_jitter: mm; each output strand follows one of its wisp's cover strands, at a fixed offset
            drawn in a disc of this radius about it (the cover strands sample only the outer layer; the
            strands spread about them fill the hidden hair beside and under it).
        fill_bundles: spread output strands into the hidden inside of hair bundles (``fill``); off, they
            stay about the captured surface (``hairbooth fit --no-fill``).
        seed: seed of the strand offsets and starts.
        smooth: mm, the width (standard deviation) of a low-pass along every output strand. The cover
            strands grow through a noisy cloud and kink at the scale of their neighbourhood (the cover
            strands of a wavy cloud carry 5–7 × the truth's curvature power at 8–32 mm wave lengths), and
            the strands that follow them inherit it; hair is smooth there. Narrowed where the cover strands
            curl tightly, to keep 99 % of a curl's amplitude (:data:`hairfit.hairstyle.CURL_KEPT`; the
            report's ``smooth_mm`` is the width used). 0: off.
        ribbons, tails, roots, own_ends, fill: the groups above.
    """

    alpha: float = 5.0
    spacing: float = 2.0
    n_strands: int = 40_000
    strand_jitter: float = 3.0
    fill_bundles: bool = True
    seed: int = 0
    smooth: float = 3.0
    ribbons: RibbonConfig = field(default_factory=RibbonConfig)
    tails: TailConfig = field(default_factory=TailConfig)
    roots: RootConfig = field(default_factory=RootConfig)
    own_ends: OwnEndConfig = field(default_factory=OwnEndConfig)
    fill: BundleFillConfig = field(default_factory=BundleFillConfig)

    def __post_init__(self) -> None:
        _check("", "spacing", self.spacing)
        _check("", "alpha", self.alpha, strict=False, unit="")
        _check("", "smooth", self.smooth, strict=False)
        if int(self.n_strands) < 1:
            raise ParameterError(f"the number of output strands must be >= 1, got {self.n_strands}")
