from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hairfit.cloud import OrientedCloud, read_cloud, write_cloud
from hairfit.errors import HairFormatError, StrandError
from hairfit.mesh import TriangleMesh, read_mesh, surface_distance, write_mesh
from hairfit.ply import read_ply


@pytest.mark.parametrize("binary", [True, False])
def test_cloud_roundtrip(tmp_path: Path, rng: np.random.Generator, binary: bool) -> None:
    c = OrientedCloud(rng.normal(size=(50, 3)) * 80, rng.normal(size=(50, 3)), rng.random(50))
    np.testing.assert_allclose(np.linalg.norm(c.orientations, axis=1), 1, atol=1e-6)
    write_cloud(tmp_path / "c.ply", c, binary=binary)
    header = (tmp_path / "c.ply").read_bytes()[:400]
    assert b"property float nx" in header and b"property float confidence" in header
    back = read_cloud(tmp_path / "c.ply")
    np.testing.assert_allclose(back.points, c.points, atol=1e-5)
    np.testing.assert_allclose(back.orientations, c.orientations, atol=1e-6)
    np.testing.assert_allclose(back.confidence, c.confidence, atol=1e-6)


def test_cloud_reads_big_endian_double_without_confidence(tmp_path: Path) -> None:
    pts = np.array([[1, 2, 3, 0, 0, 2], [4, 5, 6, 1, 0, 0]], dtype=">f8")
    header = ("ply\nformat binary_big_endian 1.0\nelement vertex 2\n"
              + "".join(f"property double {n}\n" for n in ("x", "y", "z", "nx", "ny", "nz")) + "end_header\n")
    (tmp_path / "be.ply").write_bytes(header.encode() + pts.tobytes())
    c = read_cloud(tmp_path / "be.ply")
    np.testing.assert_allclose(c.points, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_allclose(c.orientations, [[0, 0, 1], [1, 0, 0]])
    assert c.confidence is None


def test_cloud_without_orientation_is_refused(tmp_path: Path) -> None:
    (tmp_path / "p.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                                    "property float z\nend_header\n1 2 3\n")
    with pytest.raises(HairFormatError, match="nx, ny, nz"):
        read_cloud(tmp_path / "p.ply")


def test_cloud_validation() -> None:
    with pytest.raises(StrandError, match="zero-length"):
        OrientedCloud(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(StrandError, match="NaN"):
        OrientedCloud(np.full((1, 3), np.nan), np.ones((1, 3)))


def _tetra() -> TriangleMesh:
    v = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]], dtype=float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return TriangleMesh(v, f, {"scalp": np.array([1.0, 0, 0, 1])})


@pytest.mark.parametrize("ext", [".ply", ".obj"])
def test_mesh_roundtrip(tmp_path: Path, ext: str) -> None:
    m = _tetra()
    write_mesh(tmp_path / f"m{ext}", m)
    back = read_mesh(tmp_path / f"m{ext}")
    np.testing.assert_allclose(back.vertices, m.vertices)
    np.testing.assert_array_equal(back.faces, m.faces)
    if ext == ".ply":
        np.testing.assert_allclose(back.vertex_labels["scalp"], [1, 0, 0, 1])


def test_mesh_quads_are_fanned(tmp_path: Path) -> None:
    (tmp_path / "q.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    m = read_mesh(tmp_path / "q.obj")
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_surface_distance_exact() -> None:
    m = _tetra()
    pts = np.array([[-1, -1, -1], [1, 1, 1], [20, 0, 0], [5, 5, 5], [2, 2, -3]])
    expected = [np.sqrt(3), 1.0, 10.0, 5 / np.sqrt(3), 3.0]
    np.testing.assert_allclose(surface_distance(m, pts), expected, atol=1e-9)


def test_ply_ascii_and_variable_lists(tmp_path: Path) -> None:
    text = ("ply\nformat ascii 1.0\ncomment hi\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
            "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
            "0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n4 0 1 2 3\n")
    (tmp_path / "v.ply").write_text(text)
    el, comments = read_ply(tmp_path / "v.ply")
    assert comments == ["hi"]
    assert el["face"]["vertex_indices"].dtype == object
    assert read_mesh(tmp_path / "v.ply").faces.shape == (3, 3)


def test_ply_bad_header(tmp_path: Path) -> None:
    (tmp_path / "b.ply").write_text("ply\nformat binary_middle_endian 1.0\nend_header\n")
    with pytest.raises(HairFormatError, match="unsupported PLY format"):
        read_ply(tmp_path / "b.ply")
    (tmp_path / "c.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n")
    with pytest.raises(HairFormatError, match="end_header"):
        read_ply(tmp_path / "c.ply")
