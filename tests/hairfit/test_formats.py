from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hairfit.errors import HairFormatError
from hairfit.formats import FORMATS, read_strands, write_strands
from hairfit.formats.hair import HEADER, read_hair, write_hair
from hairfit.formats.usd import PRIM_PATH
from hairfit.strands import StrandSet

EXTENSIONS = list(FORMATS)


def test_hair_header_golden_bytes(tmp_path: Path) -> None:
    s = StrandSet.from_counts(np.arange(15, dtype=np.float32).reshape(5, 3), [2, 3])
    write_hair(tmp_path / "a.hair", s, info="golden")
    raw = (tmp_path / "a.hair").read_bytes()
    expected = (
        b"HAIR"
        + struct.pack("<III", 2, 5, 1 | 2)  # strands, points, flags: segments + points (counts differ)
        + struct.pack("<I", 0)  # default segments unused
        + struct.pack("<ff", 0.07, 0.0)
        + struct.pack("<3f", 0.3, 0.2, 0.1)
        + b"golden".ljust(88, b"\0")
    )
    assert raw[:128] == expected
    assert raw[128:132] == struct.pack("<HH", 1, 2)  # segments per strand
    assert raw[132:] == np.arange(15, dtype="<f4").tobytes()
    assert len(raw) == 128 + 4 + 60


def test_hair_uniform_counts_use_default_segments(tmp_path: Path) -> None:
    s = StrandSet.from_counts(np.zeros((12, 3)), [4, 4, 4]).with_attributes(transparency=np.full(12, 0.5))
    write_hair(tmp_path / "u.hair", s)
    raw = (tmp_path / "u.hair").read_bytes()
    _, n, p, flags, d_seg, *_ = HEADER.unpack_from(raw)
    assert (n, p, flags, d_seg) == (3, 12, 2 | 8, 3)
    assert len(raw) == 128 + 12 * 12 + 12 * 4
    back = read_hair(tmp_path / "u.hair")
    assert back.counts.tolist() == [4, 4, 4]
    np.testing.assert_allclose(back.transparency, 0.5)


def _hand_made_hair(path: Path, *, flags: int, d_seg: int, n_strands: int, n_points: int, body: bytes,
                    d_thick: float = 0.1) -> Path:
    path.write_bytes(HEADER.pack(b"HAIR", n_strands, n_points, flags, d_seg, d_thick, 0.25, 1, 0, 0, b"") + body)
    return path


def test_hair_reader_honours_defaults(tmp_path: Path) -> None:
    pts = np.arange(18, dtype="<f4")
    f = _hand_made_hair(tmp_path / "d.hair", flags=2, d_seg=2, n_strands=2, n_points=6, body=pts.tobytes(), d_thick=0.05)
    s = read_hair(f)
    assert s.counts.tolist() == [3, 3]
    np.testing.assert_allclose(s.thickness, 0.05)  # the default thickness applies to every point
    assert s.color is None


def test_hair_reader_reads_every_optional_array(tmp_path: Path) -> None:
    body = (struct.pack("<H", 1) + np.ones(6, "<f4").tobytes() + np.full(2, 0.2, "<f4").tobytes()
            + np.full(2, 0.3, "<f4").tobytes() + np.full(6, 0.4, "<f4").tobytes())
    s = read_hair(_hand_made_hair(tmp_path / "all.hair", flags=31, d_seg=0, n_strands=1, n_points=2, body=body))
    np.testing.assert_allclose(s.thickness, 0.2)
    np.testing.assert_allclose(s.transparency, 0.3)
    np.testing.assert_allclose(s.color, 0.4)


def test_hair_refuses_overlong_strands(tmp_path: Path) -> None:
    s = StrandSet.from_counts(np.zeros((65537, 3)), [65537])
    with pytest.raises(HairFormatError, match=r"65536 segments.*at most 65535"):
        write_hair(tmp_path / "long.hair", s)
    assert not (tmp_path / "long.hair").exists()


@pytest.mark.parametrize("ext", EXTENSIONS)
def test_roundtrip_each_format(tmp_path: Path, small_set: StrandSet, ext: str) -> None:
    path = tmp_path / f"x{ext}"
    write_strands(path, small_set)
    back = read_strands(path)
    assert np.array_equal(back.offsets, small_set.offsets)
    np.testing.assert_allclose(back.points, small_set.points, atol=1e-4)
    if ext != ".data":  # .data stores positions only
        np.testing.assert_allclose(back.thickness, small_set.thickness, atol=1e-6)
        np.testing.assert_allclose(back.color, small_set.color, atol=1e-6)


def test_usd_stage_is_mm_and_y_up(tmp_path: Path, small_set: StrandSet) -> None:
    from pxr import Usd, UsdGeom

    write_strands(tmp_path / "h.usda", small_set)
    stage = Usd.Stage.Open(str(tmp_path / "h.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.001)
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath(PRIM_PATH))
    assert curves.GetTypeAttr().Get() == "linear"
    assert list(curves.GetCurveVertexCountsAttr().Get()) == small_set.counts.tolist()
    assert curves.GetWidthsInterpolation() == "vertex"


def test_ply_polyline_layout(tmp_path: Path, small_set: StrandSet) -> None:
    from hairfit.ply import read_ply

    write_strands(tmp_path / "p.ply", small_set)
    el, _ = read_ply(tmp_path / "p.ply")
    assert len(el["vertex"]["x"]) == small_set.n_points
    assert len(el["edge"]["vertex1"]) == small_set.n_points - small_set.n_strands
    assert ((el["edge"]["vertex2"] - el["edge"]["vertex1"]) == 1).all()


strand_sets = st.lists(
    st.integers(min_value=1, max_value=40), min_size=1, max_size=25
).flatmap(lambda counts: st.tuples(
    st.just(counts),
    st.integers(min_value=0, max_value=2**32 - 1),
))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(strand_sets, st.sampled_from(EXTENSIONS))
def test_property_roundtrip(tmp_path: Path, spec: tuple[list[int], int], ext: str) -> None:
    counts, seed = spec
    rng = np.random.default_rng(seed)
    pts = rng.normal(scale=rng.uniform(0.1, 500), size=(sum(counts), 3))
    s = StrandSet.from_counts(pts, counts)
    path = tmp_path / f"prop{ext}"
    write_strands(path, s)
    back = read_strands(path)
    assert np.array_equal(back.offsets, s.offsets)
    assert np.array_equal(back.points, s.points) if ext in (".hair", ".data", ".ply") else np.allclose(back.points, s.points)
    np.testing.assert_allclose(back.lengths(), s.lengths(), rtol=1e-5, atol=1e-3)


# ---------------------------------------------------------------- malformed input


@pytest.fixture
def good_files(tmp_path: Path, small_set: StrandSet) -> dict[str, Path]:
    out = {}
    for ext in (".hair", ".data", ".ply", ".usda"):
        out[ext] = tmp_path / f"good{ext}"
        write_strands(out[ext], small_set)
    return out


@pytest.mark.parametrize("ext", [".hair", ".data", ".ply", ".usda"])
def test_truncated_files_are_refused(tmp_path: Path, good_files: dict[str, Path], ext: str) -> None:
    raw = good_files[ext].read_bytes()
    bad = tmp_path / f"trunc{ext}"
    bad.write_bytes(raw[: len(raw) * 2 // 3])
    with pytest.raises(HairFormatError) as info:
        read_strands(bad)
    assert str(bad) in str(info.value)


def test_wrong_signature(tmp_path: Path, good_files: dict[str, Path]) -> None:
    bad = tmp_path / "sig.hair"
    bad.write_bytes(b"HAIX" + good_files[".hair"].read_bytes()[4:])
    with pytest.raises(HairFormatError, match="wrong signature"):
        read_strands(bad)
    bad = tmp_path / "sig.ply"
    bad.write_bytes(b"nope" + good_files[".ply"].read_bytes()[4:])
    with pytest.raises(HairFormatError, match="not a PLY"):
        read_strands(bad)


def test_counts_that_do_not_add_up(tmp_path: Path, good_files: dict[str, Path]) -> None:
    raw = bytearray(good_files[".hair"].read_bytes())
    struct.pack_into("<I", raw, 8, struct.unpack_from("<I", raw, 8)[0] + 1)  # one point too many
    (tmp_path / "c.hair").write_bytes(raw)
    with pytest.raises(HairFormatError, match="do not add up"):
        read_strands(tmp_path / "c.hair")
    raw = bytearray(good_files[".data"].read_bytes())
    struct.pack_into("<i", raw, 0, 4)  # one strand fewer than stored
    (tmp_path / "c.data").write_bytes(raw)
    with pytest.raises(HairFormatError, match="do not add up"):
        read_strands(tmp_path / "c.data")


@pytest.mark.parametrize("ext", [".hair", ".data", ".ply"])
def test_nan_points_are_refused(tmp_path: Path, ext: str) -> None:
    s = StrandSet.from_counts(np.zeros((4, 3)), [4])
    path = tmp_path / f"n{ext}"
    write_strands(path, s)
    raw = bytearray(path.read_bytes())
    nan = struct.pack("<f", float("nan"))
    if ext == ".ply":  # the edges follow the vertices; patch the first vertex
        start = raw.index(b"end_header\n") + len(b"end_header\n")
        raw[start : start + 4] = nan
    else:
        raw[-4:] = nan  # last coordinate of the last point
    path.write_bytes(bytes(raw))
    with pytest.raises(HairFormatError, match="NaN"):
        read_strands(path)


def test_wrong_extension(tmp_path: Path, small_set: StrandSet) -> None:
    with pytest.raises(HairFormatError, match=r"unknown hair file extension '\.obj'"):
        write_strands(tmp_path / "x.obj", small_set)
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(HairFormatError, match="unknown hair file extension"):
        read_strands(tmp_path / "x.txt")


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        read_strands(tmp_path / "nothing.hair")


def test_ply_point_cloud_is_not_strands(tmp_path: Path) -> None:
    from hairfit.cloud import OrientedCloud, write_cloud

    write_cloud(tmp_path / "c.ply", OrientedCloud(np.zeros((3, 3)), np.ones((3, 3))))
    with pytest.raises(HairFormatError, match="point cloud"):
        read_strands(tmp_path / "c.ply")
