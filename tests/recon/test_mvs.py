"""Hair multi-view stereo (recon.mvs): geometry, PatchMatch on an analytic scene, files, preview, end to end."""

from __future__ import annotations

import numpy as np
import pytest

from hairfit.cloud import OrientedCloud
from hairfit.mesh import TriangleMesh
from hairfit.strands import StrandSet
from recon import mvs, mvs_files
from recon.colmap_model import Camera, Image, rotmat_to_qvec
from recon.errors import ReconError
from recon.mvs import DepthMap, MVSConfig, StereoError, StereoView
from recon.shoot import load_shoot
from tests.recon.test_shoot import H, W, make_shoot

SPHERE_CENTRE = np.array([0.0, 0.0, 0.0])
SPHERE_RADIUS = 120.0


# ---------------------------------------------------------------------------------------------- a synthetic scene
def look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-to-camera rotation of a camera at ``centre`` looking at ``target`` (x right, y down, +y world up)."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def ring_cameras(
    n: int, *, spacing_deg: float = 18.0, distance: float = 1200.0, size: tuple[int, int] = (200, 240), focal: float = 760.0,
    elevation_deg: float = 5.0, start_deg: float | None = None,
) -> list[tuple[Camera, Image]]:  # fmt: skip
    """``n`` pinhole cameras on a horizontal arc around the origin, ``spacing_deg`` apart, looking at it."""
    w, h = size
    start = -spacing_deg * (n - 1) / 2 if start_deg is None else start_deg
    out = []
    for i in range(n):
        az = np.radians(start + i * spacing_deg)
        el = np.radians(elevation_deg * (1 if i % 2 else -1))
        c = distance * np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
        r = look_at(c, np.zeros(3))
        cam = Camera(i + 1, "PINHOLE", w, h, np.array([focal, focal * 1.002, w / 2 + 1.3, h / 2 - 0.7]))
        out.append((cam, Image(i + 1, rotmat_to_qvec(r), -r @ c, i + 1, f"view{i:02d}.png")))
    return out


def sphere_texture(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grey value and 3D 'strand' direction (along the meridians) of points ``(N, 3)`` on the sphere."""
    q = (p - SPHERE_CENTRE) / SPHERE_RADIUS
    lon = np.arctan2(q[:, 0], q[:, 2])
    lat = np.arcsin(np.clip(q[:, 1], -1, 1))
    # strand-like stripes running along the meridians, with irregular spacing and brightness
    g = (0.5 + 0.22 * np.sin(lon * 61.0 + 1.7 * np.sin(lat * 5.0)) + 0.12 * np.sin(lon * 23.0 + lat * 3.0)
         + 0.08 * np.sin(lon * 97.0 + 0.5 * np.sin(lat * 11.0)) + 0.05 * np.sin(lat * 17.0))  # fmt: skip
    tangent = np.stack([-np.sin(lat) * np.sin(lon), np.cos(lat), -np.sin(lat) * np.cos(lon)], axis=1)
    return g.astype(np.float32), tangent


def render_sphere(camera: Camera, image: Image, *, full: bool = False) -> dict[str, np.ndarray]:
    """Ray-cast the textured sphere: grey, mask, angle (rad, from +u toward +v), depth (mm), incidence (deg).

    The hair mask is the part of the sphere above ``y = -60`` (a cap, so that the silhouette is not the whole
    sphere) unless ``full``.
    """
    h, w = camera.height, camera.width
    fx, fy = camera.focal
    cx, cy = camera.principal_point
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    ray_c = np.stack([(uu + 0.5 - cx) / fx, (vv + 0.5 - cy) / fy, np.ones_like(uu)], axis=-1).reshape(-1, 3)
    r = image.rotation
    d = ray_c @ r  # world directions (R^T d_cam), not normalised: the ray parameter is the depth
    o = image.centre
    oc = o - SPHERE_CENTRE
    a = np.einsum("ij,ij->i", d, d)
    b = 2 * d @ oc
    c = oc @ oc - SPHERE_RADIUS**2
    disc = b * b - 4 * a * c
    hit = disc > 0
    s = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)
    p = o + s[:, None] * d
    g, tangent = sphere_texture(p)
    mask = hit & ((p[:, 1] > -60.0) | full)
    # image-plane angle of the tangent at the point
    pc = p @ r.T + image.tvec
    tc = tangent @ r.T
    du = fx * (tc[:, 0] * pc[:, 2] - pc[:, 0] * tc[:, 2])
    dv = fy * (tc[:, 1] * pc[:, 2] - pc[:, 1] * tc[:, 2])
    angle = np.mod(np.arctan2(dv, du), np.pi)
    normal = (p - SPHERE_CENTRE) / SPHERE_RADIUS
    incidence = np.degrees(np.arccos(np.clip(-np.einsum("ij,ij->i", normal, d) / np.sqrt(a), -1, 1)))
    bg = 0.3 + 0.05 * np.sin(uu.ravel() * 0.7) * np.cos(vv.ravel() * 0.45)
    gray = np.where(hit, g, bg)
    return {
        "gray": gray.reshape(h, w).astype(np.float32),
        "mask": mask.reshape(h, w),
        "angle": np.where(mask, angle, 0).reshape(h, w).astype(np.float32),
        "depth": np.where(hit, s, 0).reshape(h, w).astype(np.float32),
        "incidence": np.where(hit, incidence, 90.0).reshape(h, w),
    }


def sphere_views(n: int = 4, **kw) -> tuple[list[StereoView], list[dict[str, np.ndarray]]]:
    """Views of the sphere with exact masks and orientations, and their renders (true depth, incidence)."""
    views, renders = [], []
    for cam, im in ring_cameras(n, **kw):
        r = render_sphere(cam, im)
        views.append(StereoView(im.name, cam, im, r["gray"], r["mask"], r["angle"], r["mask"].astype(np.float32)))
        renders.append(r)
    return views, renders


FAST = MVSConfig(scale=1.0, coarse_scale=0.5, neighbours=3, n_best=2, iterations=3, coarse_iterations=6, hull_step=8.0,
                 scene_radius=250.0)  # fmt: skip


# ---------------------------------------------------------------------------------------------- geometry
def test_depth_map_points_project_back_to_their_pixels() -> None:
    cam, im = ring_cameras(1, size=(64, 48))[0]
    rng = np.random.default_rng(0)
    depth = rng.uniform(900.0, 1500.0, (48, 64)).astype(np.float32)
    depth[rng.random((48, 64)) < 0.3] = 0.0
    dm = DepthMap(im.name, depth, np.zeros_like(depth), np.zeros((48, 64, 3)), cam, im)
    pts = dm.points()
    uv, z = im.project(cam, pts)
    rows, cols = np.nonzero(depth > 0)
    np.testing.assert_allclose(uv[:, 0], cols + 0.5, atol=1e-6)
    np.testing.assert_allclose(uv[:, 1], rows + 0.5, atol=1e-6)
    np.testing.assert_allclose(z, depth[rows, cols], rtol=1e-6)


def test_scaled_camera_keeps_colmap_pixel_convention() -> None:
    cam, im = ring_cameras(1, size=(200, 240))[0]
    half = mvs._scaled_camera(cam, 0.5)
    assert (half.width, half.height) == (100, 120)
    p = np.random.default_rng(1).normal(scale=50.0, size=(20, 3))
    uv_full, _ = im.project(cam, p)
    uv_half, _ = Image(im.image_id, im.qvec, im.tvec, half.camera_id, im.name).project(half, p)
    np.testing.assert_allclose(uv_half, uv_full * 0.5, atol=1e-9)


def test_scene_centre_and_neighbours() -> None:
    views, _ = sphere_views(6, spacing_deg=15.0)
    np.testing.assert_allclose(mvs.scene_centre(views), np.zeros(3), atol=1e-6)
    nb = mvs.select_neighbours(views, count=2, min_angle_deg=10.0, max_angle_deg=32.0)
    assert nb[0] == [1, 2]
    assert sorted(nb[2]) == [1, 3]
    assert all(i not in n for i, n in enumerate(nb))
    assert mvs.select_neighbours(views, count=4, min_angle_deg=40.0, max_angle_deg=45.0)[0] == []


def test_view_and_config_validation() -> None:
    cam, im = ring_cameras(1, size=(20, 10))[0]
    z = np.zeros((10, 20), np.float32)
    with pytest.raises(StereoError, match="mask has shape"):
        StereoView("a", cam, im, z, np.zeros((5, 5), bool), z, z)
    with pytest.raises(StereoError, match="n_best"):
        MVSConfig(neighbours=2, n_best=3)
    with pytest.raises(StereoError, match="coarse_scale"):
        MVSConfig(scale=0.5, coarse_scale=0.5)
    with pytest.raises(ReconError, match="at least 2 views"):
        mvs.compute_depth_maps([StereoView("a", cam, im, z, z > 0, z, z)])
    assert issubclass(StereoError, ValueError)


def test_views_from_shoot_takes_the_truth_only_when_asked(tmp_path) -> None:
    truth = load_shoot(make_shoot(tmp_path / "t", truth=True))
    with pytest.raises(StereoError, match="needs masks= and orientations="):
        mvs.views_from_shoot(truth)  # no silent ground truth, even where the shoot has it
    views = mvs.views_from_shoot(truth, ground_truth=True)
    assert [v.name for v in views] == [c.name for c in truth.cameras]
    assert views[0].mask.sum() == 250 and views[0].confidence.sum() == 250
    assert abs(float(views[0].angle[views[0].mask].mean()) - 0.3) < 1e-4
    names = [c.name for c in truth.cameras]
    mask = np.zeros((H, W), bool)
    mask[:4] = True
    own = mvs.views_from_shoot(truth, masks={n: mask for n in names},
                               orientations={n: (np.full((H, W), 1.0), np.full((H, W), 0.5)) for n in names})
    assert own[0].mask.sum() == 4 * W and float(own[0].confidence.max()) == 0.5
    with pytest.raises(StereoError, match="not both"):
        mvs.views_from_shoot(truth, masks={n: mask for n in names}, ground_truth=True)
    with pytest.raises(StereoError, match="no orientation map given"):
        mvs.views_from_shoot(truth, masks={n: mask for n in names}, orientations={})
    plain = load_shoot(make_shoot(tmp_path / "p"))
    with pytest.raises(StereoError, match="no ground-truth mask and orientation"):
        mvs.views_from_shoot(plain, ground_truth=True)


# ---------------------------------------------------------------------------------------------- PatchMatch
def test_patchmatch_recovers_a_textured_sphere_from_three_views() -> None:
    views, renders = sphere_views(3)
    depths = mvs.compute_depth_maps(views, config=FAST)
    errs, covered = [], []
    for v, r in zip(views[1:2], renders[1:2], strict=True):  # the middle view: the others see parts no one else does
        d = depths[v.name].depth
        m = v.mask & (r["incidence"] < 60.0)  # grazing rims are left to the fusion's consistency check
        covered.append((d[m] > 0).mean())
        errs.append(np.abs(d - r["depth"])[m & (d > 0)])
    e = np.concatenate(errs)
    # a pixel is ~1.6 mm on the sphere; the planes fit it to a fraction of that
    assert np.median(e) < 0.4, np.median(e)
    assert np.mean(e < 2.0) > 0.95, np.mean(e < 2.0)
    assert min(covered) > 0.9
    # normals agree with the sphere's
    v, dm = views[1], depths[views[1].name]
    pts = dm.points()
    rows, cols = np.nonzero(dm.valid)
    true_n = -(pts - SPHERE_CENTRE) / np.linalg.norm(pts - SPHERE_CENTRE, axis=1, keepdims=True) @ v.image.rotation.T
    cosang = -np.einsum("ij,ij->i", dm.normal[rows, cols], true_n)
    assert np.median(np.degrees(np.arccos(np.clip(cosang, -1, 1)))) < 10.0


def test_one_views_depth_map_alone_is_the_one_of_a_run_over_all_views() -> None:
    """``only`` (one view per cluster task) keeps the scene centre, neighbours, hull and seeds of the full run."""
    views, _ = sphere_views(3)
    full = mvs.compute_depth_maps(views, config=FAST)
    alone = mvs.compute_depth_maps(views, config=FAST, only=[views[2].name])
    assert list(alone) == [views[2].name]
    a, b = alone[views[2].name], full[views[2].name]
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.normal, b.normal)
    assert full[views[2].name].valid.sum() > 100
    with pytest.raises(StereoError, match="no view named 'nope'"):
        mvs.compute_depth_maps(views, config=FAST, only=["nope"])


def _true_plane_costs(w_ori: float, offsets_mm: list[float]) -> np.ndarray:
    """Cost of planes at the true depth + offsets (true normal) for central sphere pixels of view 1 vs view 2."""
    views, renders = sphere_views(3)
    ref, src = mvs._level(views[1], 1.0), mvs._level(views[2], 1.0)
    gray, fld, hw, rs, ts, ks = mvs._stack_sources([src], views[1].image, [views[2].image])
    r = renders[1]
    rows, cols = np.nonzero(views[1].mask & (r["incidence"] < 40.0))
    pick = np.linspace(0, len(rows) - 1, 60).astype(int)
    out = np.zeros((len(offsets_mm), len(pick)))
    kr = mvs._intrinsics(ref.camera)
    for j, k in enumerate(pick):
        y, x = rows[k], cols[k]
        z = float(r["depth"][y, x])
        pc = np.array([(x + 0.5 - kr[2]) / kr[0] * z, (y + 0.5 - kr[3]) / kr[1] * z, z])
        n = views[1].image.rotation @ (SPHERE_CENTRE - (pc - views[1].image.tvec) @ views[1].image.rotation) / SPHERE_RADIUS
        for i, off in enumerate(offsets_mm):
            out[i, j] = mvs.kern._view_cost(
                int(x), int(y), z + off, *n, ref.gray, ref.direction, ref.weight, kr, gray, fld, hw, rs, ts, ks, 0, 3, 1, w_ori
            )
    return out


def test_cost_terms_are_minimal_at_the_true_plane() -> None:
    """Both terms of the matching cost: the orientation carried through the plane homography matches exactly."""
    ori = _true_plane_costs(1.0, [0.0, -6.0, 6.0])
    assert np.median(ori[0]) < 0.02  # exact orientation maps: cos 2Δθ = 1 at the truth
    assert (ori[0] < 0.1).mean() > 0.9
    grey = _true_plane_costs(0.0, [0.0, -6.0, 6.0])
    assert np.median(grey[0]) < 0.1
    assert np.median(grey[1]) > np.median(grey[0]) + 0.2 and np.median(grey[2]) > np.median(grey[0]) + 0.2


# ---------------------------------------------------------------------------------------------- files and preview
def test_depth_map_file_round_trip(tmp_path) -> None:
    cam, im = ring_cameras(1, size=(30, 20))[0]
    rng = np.random.default_rng(2)
    n = rng.normal(size=(20, 30, 3))
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    dm = DepthMap(im.name, rng.uniform(1000, 1300, (20, 30)), rng.uniform(0, 2, (20, 30)), n, cam, im)
    back = mvs_files.read_depth_map(mvs_files.write_depth_map(tmp_path / "a.npz", dm))
    np.testing.assert_array_equal(back.depth, dm.depth)
    np.testing.assert_array_equal(back.cost, dm.cost)
    np.testing.assert_allclose(back.normal, dm.normal, atol=1e-3)
    np.testing.assert_allclose(back.camera.params, cam.params)
    np.testing.assert_allclose(back.image.tvec, im.tvec)
    assert back.name == dm.name
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(StereoError, match=r"bad\.npz"):
        mvs_files.read_depth_map(tmp_path / "bad.npz")
    with pytest.raises(StereoError, match=r"\.npz"):
        mvs_files.write_depth_map(tmp_path / "a.bin", dm)


def test_colmap_array_layout(tmp_path) -> None:
    a = np.arange(2 * 3 * 4, dtype=np.float32).reshape(2, 3, 4)
    path = mvs_files.write_colmap_array(tmp_path / "x.bin", a)
    raw = path.read_bytes()
    assert raw.startswith(b"3&2&4&")
    # COLMAP stores channel planes, each row-major (numpy reads it as (W, H, C) in Fortran order)
    body = np.frombuffer(raw[len(b"3&2&4&") :], "<f4")
    np.testing.assert_array_equal(body.reshape((3, 2, 4), order="F").transpose(1, 0, 2), a)
    np.testing.assert_array_equal(mvs_files.read_colmap_array(path), a)
    d = np.random.default_rng(3).random((5, 7)).astype(np.float32)
    np.testing.assert_array_equal(mvs_files.read_colmap_array(mvs_files.write_colmap_array(tmp_path / "d.bin", d)), d)
    (tmp_path / "t.bin").write_bytes(b"7&5&1&" + b"\0" * 12)
    with pytest.raises(StereoError, match="does not match"):
        mvs_files.read_colmap_array(tmp_path / "t.bin")


def test_cloud_preview_colours_by_orientation() -> None:
    views, _ = sphere_views(4, spacing_deg=90.0, start_deg=0.0)
    rng = np.random.default_rng(4)
    p = rng.normal(size=(3000, 3))
    p = p / np.linalg.norm(p, axis=1, keepdims=True) * SPHERE_RADIUS
    cloud = OrientedCloud(p, np.tile([1.0, 0.0, 0.0], (3000, 1)))
    img = mvs_files.cloud_preview(cloud, views, width=100)
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.shape[1] == 4 * 100 + 3 * 2
    fg = (img != 24).any(axis=2) & (img.sum(axis=2) > 0)
    assert fg.mean() > 0.05
    # x directions are red: BGR (0, 0, 255) up to depth shading
    assert (img[fg][:, 2] > 100).all() and (img[fg][:, :2] == 0).all()
    with pytest.raises(StereoError, match="no view named"):
        mvs_files.cloud_preview(cloud, views, panels=["nope"])


# ---------------------------------------------------------------------------------------------- distortion
def test_undistort_view_maps_pixels_and_directions() -> None:
    cam_p, im = ring_cameras(1, size=(120, 90), focal=100.0)[0]
    fx, fy = cam_p.focal
    cx, cy = cam_p.principal_point
    cam_d = Camera(cam_p.camera_id, "OPENCV", 120, 90, np.array([fx, fy, cx, cy, -0.25, 0.08, 0.001, -0.002]))
    # a distorted view whose grey level is its own u coordinate and whose angle is a known 3D direction's
    uu = np.broadcast_to(np.arange(120, dtype=np.float64), (90, 120))
    gray = ((uu + 0.5) / 120.0).astype(np.float32)
    x = np.array([[420.0, 230.0, 100.0]])
    direction = np.array([0.6, -0.7, 0.2])
    uv0 = im.project(cam_d, x)[0][0]
    uv1 = im.project(cam_d, x + 1e-3 * direction)[0][0]
    theta = np.mod(np.arctan2(uv1[1] - uv0[1], uv1[0] - uv0[0]), np.pi)
    ones = np.ones((90, 120), np.float32)
    view = StereoView("d", cam_d, im, gray, ones > 0, np.full((90, 120), theta, np.float32), ones)
    und = mvs.undistort_view(view)
    assert und.camera.model == "PINHOLE" and not und.camera.has_distortion
    q0 = im.project(und.camera, x)[0][0]
    q1 = im.project(und.camera, x + 1e-3 * direction)[0][0]
    r, c = int(q0[1]), int(q0[0])
    # the undistorted pixel shows what the distorted image showed where the point lands there
    assert abs(und.gray[r, c] - uv0[0] / 120.0) < 1.5 / 120.0
    want = np.mod(np.arctan2(q1[1] - q0[1], q1[0] - q0[0]), np.pi)
    got = und.angle[r, c]
    diff = abs((got - want + np.pi / 2) % np.pi - np.pi / 2)
    assert np.degrees(diff) < 0.5
    assert abs(theta - want) > np.radians(0.5)  # the distortion did turn it
    assert mvs.undistort_view(und) is und


# ---------------------------------------------------------------------------------------------- end to end
@pytest.mark.slow
def test_hair_cloud_of_the_sphere_end_to_end() -> None:
    """Stereo → fusion → 3D orientation on five views: points on the surface, strands along the meridians."""
    views, renders = sphere_views(5, spacing_deg=15.0)
    stages: list[str] = []
    cloud = mvs.hair_cloud(views, config=FAST, progress=lambda stage, fraction, message="": stages.append(stage))
    assert {"stereo", "fusion", "orientation"} <= set(stages)
    assert len(cloud) > 3000 and cloud.confidence is not None
    r = np.linalg.norm(cloud.points - SPHERE_CENTRE, axis=1)
    assert np.median(np.abs(r - SPHERE_RADIUS)) < 0.4
    assert np.percentile(np.abs(r - SPHERE_RADIUS), 95) < 2.0
    _, tangent = sphere_texture(cloud.points.astype(np.float64))
    err = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", cloud.orientations, tangent)), 0, 1)))
    assert np.median(err) < 3.0, np.median(err)
    # the cap seen by the middle view (not grazing) is covered
    from scipy.spatial import cKDTree

    mid = views[2]
    truth = DepthMap(mid.name, np.where(mid.mask & (renders[2]["incidence"] < 60), renders[2]["depth"], 0),
                     np.zeros(mid.mask.shape), np.zeros((*mid.mask.shape, 3)), mid.camera, mid.image).points()  # fmt: skip
    dist, _ = cKDTree(cloud.points).query(truth)
    assert np.mean(dist < 2.0) > 0.9


def hair_cap(n: int, rng: np.random.Generator, *, head: float = 90.0, thickness: float = 8.0) -> StrandSet:
    """``n`` wavy strands (mm) lying on a sphere of radius ``head``, from near the crown down the meridians."""
    lat0, lat1 = np.radians(rng.uniform(55, 88, n)), np.radians(rng.uniform(-25, 5, n))
    lon0 = rng.uniform(-np.pi, np.pi, n)
    rad = head + 1.0 + thickness * rng.random(n) ** 1.5
    length = (lat0 - lat1) * rad
    m = int(np.ceil(length.max())) + 1
    s = np.arange(m)[None, :] * 1.0
    t = np.minimum(s / length[:, None], 1.0)
    lat = lat0[:, None] + (lat1 - lat0)[:, None] * t
    # neighbouring strands wave together (wisps), as in real hair: the phase varies slowly around the head
    phase = (3.0 * lon0 + rng.normal(scale=0.1, size=n))[:, None]
    wave = 5.0 * np.sin(2 * np.pi * s / 38.0 + phase)
    lon = lon0[:, None] + wave / (rad[:, None] * np.maximum(np.cos(lat), 0.2)) * t
    r = rad[:, None] + 2.0 * t
    p = np.stack([r * np.cos(lat) * np.sin(lon), r * np.sin(lat), r * np.cos(lat) * np.cos(lon)], axis=-1)
    counts = np.minimum((length).astype(int) + 1, m)
    return StrandSet.from_counts(p[np.arange(m)[None, :] < counts[:, None]], counts)


def uv_sphere(radius: float, n: int = 32) -> TriangleMesh:
    """A closed UV sphere mesh (the head that occludes the back of the cap)."""
    th = np.linspace(0, np.pi, n + 1)
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    v = np.stack([np.outer(np.sin(th), np.sin(ph)), np.outer(np.cos(th), np.ones_like(ph)), np.outer(np.sin(th), np.cos(ph))],
                 axis=-1).reshape(-1, 3) * radius  # fmt: skip
    m = 2 * n
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    a, b, c, d = i * m + j, i * m + (j + 1) % m, (i + 1) * m + j, (i + 1) * m + (j + 1) % m
    faces = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    return TriangleMesh(v, faces)


@pytest.mark.slow
def test_small_studio_case_meets_loose_floors() -> None:
    """A rendered hair cap (studio renderer: shading, sensor noise) seen by five booth cameras at half size.

    The benchmark (benchmarks/bench_mvs.py) measures the full 66-view shoot against the targets (median
    distance <= 1.5 mm, >= 80 % of the visible hair within 3 mm, median orientation error <= 12 deg); this
    pins looser floors on a case that runs in seconds.
    """
    from scipy.spatial import cKDTree

    from studio.camera import develop
    from studio.render import HairRenderer
    from studio.rig import make_rig

    rng = np.random.default_rng(0)
    truth = hair_cap(4000, rng)
    rig = make_rig(seed=1)
    picked = [c for c in rig.cameras if abs(np.degrees(np.arctan2(c.centre[0], c.centre[2]))) < 25 and c.centre[1] < 600][:5]
    views, seen = [], []
    with HairRenderer(truth, uv_sphere(90.0), width=432, height=648) as r:
        for c in picked:
            cam = Camera(c.camera.camera_id, "PINHOLE", 432, 648, c.camera.params * 0.5)
            out = r.render(cam, c.image)
            grey = develop(out.linear, rng=np.random.default_rng(c.position)).astype(np.float32).mean(axis=2) / 255.0
            views.append(StereoView(c.name, cam, c.image, grey, out.mask, out.angle, out.valid.astype(np.float32)))
            seen.append(out.depth * out.mask)
    cloud = mvs.hair_cloud(views, config=MVSConfig(scale=1.0, coarse_scale=0.5))  # 432 px wide: as the benchmark's working size
    fine = truth.resample(spacing=0.5)
    dist, idx = cKDTree(fine.points).query(cloud.points)
    ang = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", cloud.orientations, fine.tangents()[idx])), 0, 1)))
    # visible truth: strand samples on the rendered surface of at least two views
    count = np.zeros(fine.n_points, np.int32)
    for v, depth in zip(views, seen, strict=True):
        uv, z = v.image.project(v.camera, fine.points)
        ok = np.isfinite(uv).all(axis=1)
        u = np.where(ok, uv[:, 0], -1).astype(int)
        w = np.where(ok, uv[:, 1], -1).astype(int)
        ok &= (u >= 0) & (w >= 0) & (u < v.camera.width) & (w < v.camera.height)
        d = np.zeros(len(z))
        d[ok] = depth[w[ok], u[ok]]
        count += (d > 0) & (np.abs(z - d) < 2.0)
    visible = fine.points[count >= 2]
    covered = np.mean(cKDTree(cloud.points).query(visible)[0] < 3.0)
    # measured 0.80 mm, 19 deg, 0.63: five frontal views pin the strands' depth component poorly (the full rig
    # reaches ~5 deg), and points seen by only two of the five views cannot meet the fusion's three-view rule
    assert np.median(dist) < 1.5, np.median(dist)
    assert np.median(ang) < 22.0, np.median(ang)
    assert covered > 0.5, covered
