from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hairfit.errors import StrandError
from hairfit.strands import StrandSet
from tests.conftest import helix


def test_offsets_counts_and_access(small_set: StrandSet) -> None:
    assert small_set.n_strands == 5
    assert small_set.counts.tolist() == [7, 1, 30, 2, 12]
    assert small_set.offsets.tolist() == [0, 7, 8, 38, 40, 52]
    assert small_set.points.dtype == np.float32 and small_set.points.flags.c_contiguous
    np.testing.assert_array_equal(small_set.strand(2), small_set.points[8:38])
    np.testing.assert_array_equal(small_set.strand(-1), small_set.points[40:])
    np.testing.assert_array_equal(small_set.roots, small_set.points[[0, 7, 8, 38, 40]])
    np.testing.assert_array_equal(small_set.tips, small_set.points[[6, 7, 37, 39, 51]])
    assert small_set.strand_index.tolist()[:9] == [0] * 7 + [1, 2]
    assert [len(s) for s in small_set] == [7, 1, 30, 2, 12]


@pytest.mark.parametrize(
    ("points", "offsets", "message"),
    [
        (np.zeros((4, 2)), [0, 4], "shape"),
        (np.zeros((4, 3)), [0, 3], "end at the point count"),
        (np.zeros((4, 3)), [0, 2, 2, 4], "strand 1 is empty"),
        (np.array([[0, 0, 0], [np.nan, 0, 0]]), [0, 2], "NaN"),
        (np.array([[0, 0, 0], [np.inf, 0, 0]]), [0, 2], "NaN or infinite"),
        (np.zeros((2, 3)), [0.0, 2.0], "integer"),
        (np.array([["a", "b", "c"]]), [0, 1], "numeric"),
    ],
)
def test_construction_validates(points, offsets, message) -> None:
    with pytest.raises(StrandError, match=message):
        StrandSet(np.asarray(points), np.asarray(offsets))


def test_attribute_shapes_validated() -> None:
    with pytest.raises(StrandError, match="thickness"):
        StrandSet(np.zeros((3, 3)), np.array([0, 3]), thickness=np.ones(2))
    with pytest.raises(StrandError, match="color"):
        StrandSet(np.zeros((3, 3)), np.array([0, 3]), color=np.ones((3, 4)))


def test_lengths_and_arclength() -> None:
    s = StrandSet.from_list([[[0, 0, 0], [3, 4, 0], [3, 4, 10]], [[1, 1, 1]], [[0, 0, 0], [0, 0, 2]]])
    np.testing.assert_allclose(s.lengths(), [15.0, 0.0, 2.0])
    np.testing.assert_allclose(s.arclength(), [0, 5, 15, 0, 0, 2])
    np.testing.assert_allclose(s.segment_lengths(), [5, 10, 2])


def test_resample_n_keeps_ends_and_is_uniform() -> None:
    s = StrandSet.from_list([helix(300), helix(200, radius=4.0)])
    r = s.resample(150)
    assert r.counts.tolist() == [150, 150]
    np.testing.assert_allclose(r.roots, s.roots, atol=1e-5)
    np.testing.assert_allclose(r.tips, s.tips, atol=1e-5)
    seg = r.segment_lengths().reshape(2, 149)
    assert np.ptp(seg[0]) / seg[0].mean() < 1e-3
    np.testing.assert_allclose(r.lengths(), s.lengths(), rtol=2e-3)


def test_resample_spacing_bounds_edge_length() -> None:
    s = StrandSet.from_list([helix(500, turns=5), [[0, 0, 0], [0.3, 0, 0]], [[5, 5, 5]]])
    r = s.resample(spacing=1.0)
    assert (r.segment_lengths() <= 1.0 + 1e-6).all()
    assert r.counts[1] == 2 and r.counts[2] == 2
    assert np.allclose(r.strand(2), [5, 5, 5])
    with pytest.raises(StrandError):
        s.resample(spacing=-1)
    with pytest.raises(StrandError):
        s.resample(1)
    with pytest.raises(StrandError):
        s.resample(4, spacing=1.0)


def test_resample_interpolates_attributes(small_set: StrandSet) -> None:
    r = small_set.resample(5)
    assert r.thickness is not None and r.color is not None
    assert r.thickness.shape == (25,) and r.color.shape == (25, 3)
    np.testing.assert_allclose(r.thickness[r.offsets[:-1]], small_set.thickness[small_set.offsets[:-1]], atol=1e-6)


def test_tangents_unit_along_line() -> None:
    s = StrandSet.from_list([[[0, 0, 0], [0, -1, 0], [0, -3, 0]], [[1, 2, 3]]])
    t = s.tangents()
    np.testing.assert_allclose(t[:3], [[0, -1, 0]] * 3, atol=1e-6)
    np.testing.assert_array_equal(t[3], [0, 0, 0])


def test_curvature_and_torsion_of_helix() -> None:
    a, b = 10.0, 5.0
    s = StrandSet.from_list([helix(400, radius=a, pitch=b, turns=4)])
    kappa, tau = s.curvature(), s.torsion()
    expected_k, expected_t = a / (a * a + b * b), b / (a * a + b * b)
    np.testing.assert_allclose(np.median(kappa[5:-5]), expected_k, rtol=3e-3)
    # the helix (cos t, b t, sin t) turns left-handedly about +y: torsion is negative in this parametrization
    np.testing.assert_allclose(np.abs(np.median(tau[5:-5])), expected_t, rtol=3e-3)
    assert kappa[0] == 0 and kappa[-1] == 0


def test_curvature_of_circle_and_line() -> None:
    t = np.linspace(0, np.pi, 200)
    circle = np.stack([25 * np.cos(t), 25 * np.sin(t), 0 * t], axis=1)
    s = StrandSet.from_list([circle, [[0, 0, 0], [1, 0, 0], [2, 0, 0]]])
    k = s.curvature()
    np.testing.assert_allclose(k[1:199], 1 / 25, rtol=2e-3)
    assert np.abs(k[200:]).max() == 0
    assert np.abs(s.torsion()[:200]).max() < 1e-6  # planar


def test_transform_rotation_translation() -> None:
    s = StrandSet.from_list([helix(20), helix(5)])
    rot = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()
    moved = s.transform(rot, [1, 2, 3])
    np.testing.assert_allclose(moved.points, s.points @ rot.T + [1, 2, 3], atol=1e-4)
    np.testing.assert_allclose(moved.lengths(), s.lengths(), rtol=1e-5)
    with pytest.raises(StrandError, match="orthonormal"):
        s.transform(np.diag([1.0, 1.0, -1.0]))


def test_select_mask_indices_slice(small_set: StrandSet) -> None:
    picked = small_set.select([4, 0])
    assert picked.counts.tolist() == [12, 7]
    np.testing.assert_array_equal(picked.strand(0), small_set.strand(4))
    np.testing.assert_array_equal(picked.thickness[:12], small_set.thickness[40:52])
    assert small_set.select(np.array([True, False, True, False, False])).counts.tolist() == [7, 30]
    assert small_set.select(slice(1, 3)).counts.tolist() == [1, 30]
    assert small_set.select([]).n_strands == 0
    with pytest.raises(StrandError):
        small_set.select([7])


def test_concatenate_and_chunks(small_set: StrandSet) -> None:
    plain = StrandSet.from_list([helix(10)])
    both = StrandSet.concatenate([small_set, plain])
    assert both.n_strands == 6 and both.thickness is None  # not every part has thickness
    assert StrandSet.concatenate([small_set, small_set]).thickness is not None
    chunks = list(small_set.chunks(32))
    assert [c.counts.tolist() for c in chunks] == [[7, 1], [30, 2], [12]]
    assert StrandSet.concatenate(chunks).equals(small_set)
    assert [c.n_strands for c in small_set.chunks(5)] == [1, 1, 1, 1, 1]


def test_equals_detects_differences(small_set: StrandSet) -> None:
    assert small_set.equals(small_set.select(slice(None)))
    assert not small_set.equals(small_set.transform(translation=[0.01, 0, 0]))
    assert small_set.equals(small_set.transform(translation=[0.01, 0, 0]), atol=0.02)
    assert not small_set.equals(small_set.with_attributes(color=None))


def test_window_indices_stay_on_one_strand() -> None:
    s = StrandSet.from_counts(np.zeros((9, 3)), [4, 2, 3])  # points 0-3, 4-5, 6-8
    np.testing.assert_array_equal(s.window_indices(1, 1), [1, 2, 7])
    np.testing.assert_array_equal(s.window_indices(1, 2), [1])
    assert s.window_indices(2, 2).size == 0
    assert StrandSet.from_counts(np.zeros((0, 3)), np.zeros(0, dtype=np.int64)).window_indices(1, 1).size == 0
