"""The synthetic subject: implicit, mesh, scalp."""

from __future__ import annotations

import numpy as np
import pytest

from studio.errors import StudioError
from studio.head import Head, default_head


@pytest.fixture(scope="module")
def head() -> Head:
    return default_head()


def test_compiled_sdf_matches_numpy_reference(head: Head) -> None:
    p = np.random.default_rng(0).uniform(-300, 200, (5000, 3))
    d, g = head.sdf_grad(p)
    d_ref, g_ref = head.sdf_grad_numpy(p)
    np.testing.assert_allclose(d, d_ref, atol=1e-9)
    np.testing.assert_allclose(g, g_ref, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-9)


def test_sdf_sign_and_distance_scale(head: Head) -> None:
    assert head.sdf([[0.0, 0.0, 0.0]])[0] < -50  # head centre is deep inside
    assert head.sdf([[0.0, 0.0, 500.0]])[0] > 300
    # a step along the normal from the surface changes the distance by about the step
    r, n = head.sample_scalp(500, np.random.default_rng(1))
    for step in (2.0, 10.0):
        err = np.abs(head.sdf(r + step * n) - step) / step
        assert err.max() < 0.3  # worst where the ears blend in
        assert np.percentile(err, 95) < 0.05
    assert head.inside(r - 3.0 * n).all()
    assert not head.inside(r + 3.0 * n).any()


def test_adult_head_dimensions(head: Head) -> None:
    v = head.mesh().vertices.astype(np.float64)
    top = v[:, 1].max()
    brow = v[(np.abs(v[:, 1] - 40) < 5) & (v[:, 2] > -30) & (v[:, 2] < 30)]  # above the ears
    width = np.ptp(brow[:, 0])
    assert 140 <= width <= 165, width
    chin = v[(np.abs(v[:, 0]) < 20) & (v[:, 2] > 40) & (v[:, 1] > -200)][:, 1].min()
    assert 215 <= top - chin <= 245, top - chin
    depth = np.ptp(v[(np.abs(v[:, 0]) < 10) & (np.abs(v[:, 1] - 40) < 10)][:, 2])  # forehead to back
    assert 175 <= depth <= 205, depth
    assert 95 <= top <= 115


def test_mesh_is_closed_outward_and_on_the_surface(head: Head) -> None:
    m = head.mesh(resolution_mm=6.0)
    v = m.vertices.astype(np.float64)
    f = m.faces
    assert np.abs(head.sdf(v)).max() < 0.05
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert np.all(counts == 2)  # watertight
    volume = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0
    assert volume > 0  # outward winding
    cent = v[f].mean(axis=1)
    agree = np.einsum("ij,ij->i", m.face_normals(), head.normals(cent)) > 0
    assert agree.mean() > 0.999


def test_scalp_label_and_hairline(head: Head) -> None:
    m = head.mesh()
    scalp = m.vertex_labels["scalp"].astype(bool)
    v = m.vertices.astype(np.float64)
    assert 0.05 < scalp.mean() < 0.3
    sv = v[scalp]
    assert sv[:, 1].max() > 100  # crown
    # forehead hairline high, nape low, nothing on the face
    assert sv[sv[:, 2] > 60][:, 1].min() > 55
    assert sv[sv[:, 2] < -60][:, 1].min() < -30
    face = (v[:, 2] > 60) & (v[:, 1] < 40)
    assert not scalp[face].any()
    assert 35_000 < head.scalp_area() < 65_000  # mm^2


def test_sample_scalp_area_uniform_deterministic(head: Head) -> None:
    a, na = head.sample_scalp(4000, np.random.default_rng(5))
    b, _ = head.sample_scalp(4000, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    assert np.abs(head.sdf(a)).max() < 1e-3
    assert head.is_scalp(a).all()
    np.testing.assert_allclose(np.linalg.norm(na, axis=1), 1.0, atol=1e-9)
    # area-uniform: left/right halves balanced
    left = (a[:, 0] > 0).mean()
    assert abs(left - 0.5) < 0.04


def test_bad_parameters_raise_mock_errors(head: Head) -> None:
    with pytest.raises(StudioError):
        head.mesh(resolution_mm=0.1)
    with pytest.raises(StudioError):
        head.sample_scalp(0, np.random.default_rng(0))
    assert issubclass(StudioError, ValueError)
