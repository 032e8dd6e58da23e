"""The hidden hair volume (hairfit.volume) and the bundle fill of the synthesis that uses it."""

from __future__ import annotations

import numpy as np
import pytest

from hairfit.errors import ParameterError
from hairfit.strands import StrandSet
from hairfit.superhelix import SphereBoundary
from hairfit.synthesis import BundleFillConfig, SynthesisConfig, fill_bundles
from hairfit.volume import HairVolume

TUBE_R = 25.0
TUBE_CENTRE = np.array([0.0, 0.0, -160.0])  # a tail hanging behind a head at the origin


def _tube(n_around: int = 40, radius: float = TUBE_R, top: float = 0.0, bottom: float = -200.0,
          spacing: float = 2.0) -> StrandSet:
    """Vertical strands on a cylinder (a ponytail's visible skin), root at the top."""
    ang = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    y = np.arange(top, bottom, -spacing)
    pts = [np.stack([np.full_like(y, radius * np.cos(a)), y, np.full_like(y, radius * np.sin(a))], axis=1)
           + TUBE_CENTRE * [1, 0, 1] for a in ang]
    return StrandSet.from_list(pts)


def _sheet(width: float = 120.0, step: float = 3.0) -> StrandSet:
    """Vertical strands side by side in the plane z = -120 (hair hanging flat down a back)."""
    y = np.arange(0.0, -200.0, -2.0)
    return StrandSet.from_list([np.stack([np.full_like(y, x), y, np.full_like(y, -120.0)], axis=1)
                                for x in np.arange(-width / 2, width / 2, step)])


@pytest.fixture(scope="module")
def tube_volume() -> HairVolume:
    return HairVolume.build(_tube(), voxel=3.0, wall=2, ray=70.0, hits=20)


def test_a_tube_inside_is_enclosed_and_deepest_on_its_axis(tube_volume: HairVolume) -> None:
    axis = np.stack([np.zeros(5), np.linspace(-150, -50, 5), np.full(5, TUBE_CENTRE[2])], axis=1)
    d_axis = tube_volume.depth_at(axis)
    # the walls are the cover samples' voxels dilated by two voxels, so the inside runs to about r + 6 mm
    assert np.all(d_axis > TUBE_R - 6.0) and np.all(d_axis < TUBE_R + 9.0)
    halfway = axis + np.array([0.5 * TUBE_R, 0.0, 0.0])
    assert np.all(tube_volume.depth_at(halfway) < d_axis)
    outside = axis + np.array([TUBE_R + 30.0, 0.0, 0.0])
    assert np.all(tube_volume.depth_at(outside) == 0.0)
    ijk = np.floor((axis - tube_volume.origin) / tube_volume.voxel).astype(int)
    assert tube_volume.enclosed[tuple(ijk.T)].all()


def test_the_air_beside_an_open_sheet_is_not_hair() -> None:
    vol = HairVolume.build(_sheet(), voxel=3.0, wall=2, ray=70.0, hits=20)
    in_front = np.array([[0.0, -100.0, -120.0 + 15.0], [20.0, -60.0, -120.0 - 15.0]])
    assert np.all(vol.depth_at(in_front) == 0.0)
    assert not vol.enclosed.any()
    on_sheet = np.array([[0.0, -100.0, -120.0]])
    assert vol.depth_at(on_sheet)[0] > 0.0  # the sheet itself is hair


def test_the_head_closes_the_scalp_shell_and_is_not_hair() -> None:
    # strands lying on a sphere 12 mm above a 90 mm head: the layer between them and the head is enclosed
    rng = np.random.default_rng(0)
    v = rng.normal(size=(400, 3))
    v = v[v[:, 1] > 0.1] / np.linalg.norm(v[v[:, 1] > 0.1], axis=1, keepdims=True)
    tangent = np.cross(v, [0.0, 1.0, 0.0])
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    s = np.linspace(-8, 8, 9)[None, :, None]
    strands = StrandSet.from_list(list(102.0 * v[:, None] + s * tangent[:, None]))
    head = SphereBoundary(radius=90.0)
    vol = HairVolume.build(strands, head=head, voxel=3.0, wall=1, ray=70.0, hits=20)
    top = np.array([[0.0, 96.0, 0.0], [0.0, 50.0, 0.0], [0.0, 0.0, 0.0]])  # in the layer, in the head, centre
    d = vol.depth_at(top)
    assert d[0] > 0.0 and d[1] == 0.0 and d[2] == 0.0
    assert not vol.inside[tuple(np.floor((top[1:] - vol.origin) / vol.voxel).astype(int).T)].any()


def test_medial_offsets_move_across_the_strand_toward_the_axis(tube_volume: HairVolume) -> None:
    ang = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
    p = np.stack([TUBE_R * np.cos(ang), np.full(16, -100.0), TUBE_R * np.sin(ang)], axis=1) + TUBE_CENTRE * [1, 0, 1]
    t = np.tile([0.0, -1.0, 0.0], (16, 1))
    offset, depth = tube_volume.medial_offsets(p, t)
    assert np.abs(offset[:, 1]).max() < 1e-9  # never along the strand
    radial = (p - TUBE_CENTRE * [1, 0, 1])[:, [0, 2]]
    inward = -np.einsum("ij,ij->i", offset[:, [0, 2]], radial) / np.linalg.norm(radial, axis=1)
    assert np.all(inward > 0.75 * TUBE_R)
    end = (p + offset - TUBE_CENTRE * [1, 0, 1])[:, [0, 2]]
    assert np.linalg.norm(end, axis=1).max() < 5.0
    assert np.all(depth > TUBE_R - 6.0)
    away = tube_volume.medial_offsets(p + np.array([200.0, 0.0, 0.0]), t)  # outside the volume: nothing moves
    assert np.all(away[0] == 0.0) and np.all(away[1] == 0.0)


def test_fill_spreads_a_bundle_skin_evenly_over_its_cross_section(tube_volume: HairVolume) -> None:
    skin = _tube(n_around=400, top=-40.0, bottom=-160.0)
    cfg = SynthesisConfig()
    out = fill_bundles(skin, tube_volume, None, cfg, np.random.default_rng(1))
    mid = out.points[np.abs(out.points[:, 1] + 100.0) < 1.0].astype(np.float64)
    r = np.linalg.norm((mid - TUBE_CENTRE)[:, [0, 2]], axis=1)
    # area-uniform over the disc: the median radius is R / sqrt(2), a quarter of the strands within R / 2
    assert abs(np.median(r) - TUBE_R / np.sqrt(2)) < 3.0
    assert 0.15 < (r < TUBE_R / 2).mean() < 0.35
    assert out.tangents()[:, 1].__abs__().mean() > 0.99  # the strands still run along the tail
    again = fill_bundles(skin, tube_volume, None, cfg, np.random.default_rng(1))
    assert again.equals(out)


def test_fill_leaves_bundles_against_the_head_and_shallow_hair_alone(tube_volume: HairVolume) -> None:
    skin = _tube(n_around=40, top=-40.0, bottom=-160.0)
    near = SphereBoundary(radius=120.0, center=(0.0, -100.0, -10.0))  # medial axis 30 mm from it: within 50
    out = fill_bundles(skin, tube_volume, near, SynthesisConfig(fill=BundleFillConfig(margin=50.0)), np.random.default_rng(0))
    assert out.equals(skin, atol=1e-4)
    deep = SynthesisConfig(fill=BundleFillConfig(min_depth=60.0))
    deep_only = fill_bundles(skin, tube_volume, None, deep, np.random.default_rng(0))
    assert deep_only.equals(skin, atol=1e-4)


@pytest.mark.parametrize("kwargs", [dict(voxel=0.0), dict(ray=-1.0), dict(wall=-1), dict(hits=0), dict(hits=27)])
def test_bad_volume_parameters_are_named(kwargs: dict) -> None:
    with pytest.raises(ParameterError, match="hair-volume"):
        HairVolume.build(_tube(n_around=8), **kwargs)


def test_an_empty_cover_is_refused() -> None:
    with pytest.raises(ParameterError, match="no cover strands"):
        HairVolume.build(StrandSet.empty())


@pytest.mark.parametrize("field, value", [("hits", 0), ("wall", -1), ("voxel", 0.0), ("min_depth", -1.0),
                                          ("smooth", float("nan"))])
def test_bad_fill_settings_are_named(field: str, value: float) -> None:
    with pytest.raises(ParameterError, match=rf"fill\.{field}"):
        BundleFillConfig(**{field: value})


def test_ringlets_keep_their_turns() -> None:
    """Tight curls dilated by the walls look like solid bundles; with no hidden cavity inside they stay put."""
    s = np.arange(0.0, 300.0, 2.0)
    turn = 2 * np.pi * s / np.hypot(2 * np.pi * 7.0, 22.0)
    curls = []
    for cx in (-40.0, 0.0, 40.0):  # three ringlets side by side, each a handful of helices
        for phase in np.linspace(0.0, 2 * np.pi, 6, endpoint=False):
            curls.append(np.stack([cx + 7.0 * np.cos(turn + phase), -22.0 * turn / (2 * np.pi),
                                   -150.0 + 7.0 * np.sin(turn + phase)], axis=1))
    ringlets = StrandSet.from_list(curls)
    vol = HairVolume.build(ringlets, voxel=3.0, wall=2, ray=70.0, hits=20)
    out = fill_bundles(ringlets, vol, None, SynthesisConfig(), np.random.default_rng(0))
    moved = np.linalg.norm(out.points - ringlets.points, axis=1)
    assert np.percentile(moved, 95) < 1.0


@pytest.mark.parametrize("wall", [0, 2, 6])
def test_a_large_extent_coarsens_the_voxel_to_the_grid_cap_for_any_wall(monkeypatch, wall: int) -> None:
    import hairfit.volume as volume

    monkeypatch.setattr(volume, "MAX_VOXELS", 60_000)
    vol = HairVolume.build(_tube(n_around=8), voxel=1.0, wall=wall, ray=10.0)  # 1 mm over 200 mm: ~10^6 voxels
    assert vol.inside.size <= 60_000 and vol.voxel > 1.0
    assert vol.inside.size > 60_000 / 2  # ... and no coarser than it needs to be (within the 1 % steps' slack)
