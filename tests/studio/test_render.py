"""The renderer: COLMAP-exact projection (sub-pixel), anti-aliased strands, occlusion and depth order,
mask/orientation/depth, plates, shoots."""

from __future__ import annotations

import numpy as np
import pytest

from hairfit.mesh import TriangleMesh
from hairfit.strands import StrandSet
from recon.colmap_model import Camera, Image, rotmat_to_qvec
from studio.rig import make_rig

render = pytest.importorskip("studio.render")
studio_camera = pytest.importorskip("studio.camera")
pytest.importorskip("moderngl")


def _egl_works() -> bool:
    try:
        import moderngl

        moderngl.create_standalone_context(backend="egl").release()
        return True
    except Exception:
        return False


pytestmark = pytest.mark.skipif(not _egl_works(), reason="no headless EGL OpenGL context")


# ---------------------------------------------------------------------------------------------- scenes
def ellipsoid(radii=(60.0, 60.0, 60.0), centre=(0.0, 0.0, 0.0), n: int = 48) -> TriangleMesh:
    th = np.linspace(0, np.pi, n)
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(t) * np.sin(p), np.cos(t), np.sin(t) * np.cos(p)], -1).reshape(-1, 3) * radii + centre
    i, j = np.meshgrid(np.arange(n - 1), np.arange(2 * n), indexing="ij")
    a = i * 2 * n + j
    b = i * 2 * n + (j + 1) % (2 * n)
    f = np.concatenate([np.stack([a, a + 2 * n, b], -1).reshape(-1, 3), np.stack([b, a + 2 * n, b + 2 * n], -1).reshape(-1, 3)])
    return TriangleMesh(v, f)


def square(centre: np.ndarray, u: np.ndarray, v: np.ndarray) -> TriangleMesh:
    corners = np.array([centre - u - v, centre + u - v, centre + u + v, centre - u + v])
    return TriangleMesh(corners, np.array([[0, 1, 2], [0, 2, 3]]))


def grid_strands(*, z: float, direction: np.ndarray, n: int = 60, spacing: float = 4.0, length: float = 300.0) -> StrandSet:
    """Parallel straight strands (15 points each) in the plane ``z``, centred on the origin."""
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    across = np.cross(direction, [0, 0, 1.0])
    offs = (np.arange(n) - (n - 1) / 2) * spacing
    s = np.linspace(-length / 2, length / 2, 15)
    pts = offs[:, None, None] * across + s[None, :, None] * direction + np.array([0, 0, z])
    return StrandSet.from_counts(pts.reshape(-1, 3), np.full(n, 15))


def hemisphere_strands(n: int = 1500, seed: int = 0) -> StrandSet:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n * 3, 3))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 1] > 0.1][:n]
    s = np.linspace(0, 1, 16)[None, :, None]
    p = d[:, None, :] * 62 + d[:, None, :] * s * 20 + np.array([0, -1.0, 0]) * s**1.5 * 150
    return StrandSet.from_counts(p.reshape(-1, 3), np.full(len(d), 16))


@pytest.fixture(scope="module")
def cam():
    """A jittered rig camera (off-centre principal point, non-square pixels) in front of the face."""
    rc = make_rig(seed=11).cameras[18]  # second ring, facing the front
    assert rc.centre[2] > 1000
    return rc.camera, rc.image


def front_camera(distance: float = 1200.0) -> tuple[Camera, Image]:
    camera = Camera(1, "PINHOLE", 864, 1296, [1739.6, 1743.5, 431.3, 650.8])
    r = np.diag([-1.0, -1.0, 1.0]) @ np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, -1]])  # look along -z, x right, y down
    return camera, Image(1, rotmat_to_qvec(r), -r @ np.array([0, 0, distance]), 1, "front.jpg")


# ---------------------------------------------------------------------------------------------- projection
def test_gl_projection_matches_colmap(cam, rng):
    camera, image = cam
    pts = rng.uniform(-150, 150, (100, 3))
    pix, depth = image.project(camera, pts)
    clip = np.c_[pts, np.ones(len(pts))] @ (render.gl_projection(camera) @ image.world_to_camera).T
    ndc = clip[:, :3] / clip[:, 3:]
    u = (ndc[:, 0] + 1) / 2 * camera.width
    v = (1 - ndc[:, 1]) / 2 * camera.height
    np.testing.assert_allclose(np.c_[u, v], pix, atol=1e-9)
    np.testing.assert_allclose(clip[:, 3], depth)
    with pytest.raises(Exception, match="distortion"):
        render.gl_projection(Camera(2, "SIMPLE_RADIAL", 10, 10, [10, 5, 5, 0.1]))


def polygon_centroid(poly: np.ndarray) -> tuple[np.ndarray, float]:
    x, y = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = cross.sum() / 2
    return np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6 * area), abs(area)


@pytest.mark.parametrize("samples", [0, 4])
def test_rendered_square_lands_where_colmap_projects_it(cam, samples):
    """Coverage centroid of a rendered tilted square == centroid of its COLMAP-projected outline (< 0.05 px)."""
    camera, image = cam
    r = image.rotation
    # a 60 mm square tilted w.r.t. the image plane, off the optical axis
    centre = np.array([23.0, -31.0, 17.0])
    u = r.T @ np.array([30.0, 4.0, 9.0])
    v = r.T @ np.array([-3.0, 30.0, 6.0])
    mesh = square(centre, u, v)
    with render.HairRenderer(None, mesh, width=camera.width, height=camera.height, samples=samples) as rend:
        out = rend.render(camera, image)
    cov = out.coverage.astype(np.float64)
    rows, cols = np.mgrid[0 : camera.height, 0 : camera.width]
    got = np.array([(cov * (cols + 0.5)).sum(), (cov * (rows + 0.5)).sum()]) / cov.sum()  # COLMAP pixel centres
    poly, _ = image.project(camera, mesh.vertices)
    want, area = polygon_centroid(poly)
    assert np.abs(got - want).max() < 0.05, (got, want)
    assert cov.sum() == pytest.approx(area, rel=0.01)
    # depth at the pixel nearest the square's centre is the camera depth of the square there
    c_pix, c_depth = image.project(camera, centre[None])
    rr, cc = int(c_pix[0, 1]), int(c_pix[0, 0])
    assert out.depth[rr, cc] == pytest.approx(c_depth[0], abs=1.0)
    assert not out.mask.any() and out.depth[0, 0] == 0


# ---------------------------------------------------------------------------------------------- anti-aliased strands
def line_frame(camera, image, a, b):
    """Pixel centres' signed distance to the projected line a→b (px) and their parameter along it."""
    (pa, pb), _ = image.project(camera, np.array([a, b]))
    e = pb - pa
    n = np.array([-e[1], e[0]]) / np.linalg.norm(e)
    rows, cols = np.mgrid[0 : camera.height, 0 : camera.width]
    q = np.stack([cols + 0.5, rows + 0.5], -1) - pa
    return q @ n, (q @ e) / (e @ e), float(np.linalg.norm(e))


def test_strand_is_an_antialiased_line_on_the_colmap_projection(cam):
    """One straight strand, slanted in depth: its coverage is a 1-px line centred (< 0.01 px) on the COLMAP line."""
    camera, image = cam
    r = image.rotation
    a = np.array([-40.0, 55.0, 20.0])
    b = a + r.T @ np.array([170.0, 110.0, 60.0])  # across the image and away from the camera
    strand = StrandSet.from_counts(np.linspace(a, b, 15), [15])
    with render.HairRenderer(strand, None, width=camera.width, height=camera.height, simplify_mm=None) as rend:
        assert rend.ctx is None  # no mesh: no OpenGL needed
        out = rend.render(camera, image)
    d, t, length = line_frame(camera, image, a, b)
    cov = out.hair_coverage.astype(np.float64)
    inner = (t > 0.05) & (t < 0.95)
    assert cov.max() <= 1.0 and (cov[~((t > -0.01) & (t < 1.01) & (np.abs(d) < 1.0))] == 0).all()
    # area of a 1-px-wide line; coverage-weighted centre on the projected centre line
    assert cov.sum() == pytest.approx(length, rel=0.01)
    assert abs((cov * d)[inner].sum() / cov[inner].sum()) < 0.01
    # anti-aliased: a tent across the line (1 - |d|), not a staircase of full pixels
    band = inner & (np.abs(d) < 1.0)
    np.testing.assert_allclose(cov[band], 1.0 - np.abs(d[band]), atol=2e-3)
    assert ((cov[band] > 0.1) & (cov[band] < 0.9)).mean() > 0.5
    # the truth mask is exactly the pixels whose centre lies inside the 1-px line
    sure = inner & (np.abs(np.abs(d) - 0.5) > 1e-3)
    np.testing.assert_array_equal(out.mask[sure], np.abs(d[sure]) <= 0.5)
    # ... with the perspective-correct depth of the strand there
    rows, cols = np.nonzero(out.mask & inner)
    pix = np.c_[cols + 0.5, rows + 0.5]
    ray_t = t[rows, cols]
    (pa, pb), (za, zb) = image.project(camera, np.array([a, b]))
    # 1/z is linear along the image line: z(t) = 1 / ((1 - t)/za + t/zb), evaluated at the pixel's foot point
    foot = pa + ray_t[:, None] * (pb - pa)
    assert np.abs(foot - pix).max() < 0.51
    np.testing.assert_allclose(out.depth[rows, cols], 1.0 / ((1 - ray_t) / za + ray_t / zb), rtol=1e-5)


def crossing(*, front: bool = True, back: bool = True, swap: bool = False) -> StrandSet:
    """A red horizontal strand 100 mm in front of a blue vertical one (either may be left out)."""
    s = np.linspace(-80, 80, 9)
    parts = []
    if front:
        parts.append((np.c_[s, s * 0 + 3.3, s * 0 + 50.0], (0.5, 0.0, 0.0)))
    if back:
        parts.append((np.c_[s * 0 - 2.7, s, s * 0 - 50.0], (0.0, 0.0, 0.5)))
    if swap:
        parts = parts[::-1]
    col = np.concatenate([np.tile(c, (9, 1)) for _, c in parts]).astype(np.float32)
    return StrandSet.from_counts(np.concatenate([p for p, _ in parts]), [9] * len(parts), color=col)


def test_nearer_strand_covers_the_farther_whatever_their_order():
    camera, image = front_camera()
    # 2-px lines, so that pixels well inside a line are fully covered; no per-strand randomness: order-free
    look = render.HairLook(colour_jitter=0.0, secondary_strength=0.0, line_width_px=2.0)

    def shot(**which) -> render.ViewRender:
        with render.HairRenderer(crossing(**which), None, width=864, height=1296, hair=look) as rend:
            return rend.render(camera, image)

    both, swapped, front, back = shot(), shot(swap=True), shot(back=False), shot(front=False)
    np.testing.assert_allclose(swapped.linear, both.linear, atol=1e-6)
    np.testing.assert_array_equal(swapped.mask, both.mask)
    # where the front strand covers a pixel fully, the back one (drawn there too) leaves no trace
    hidden = (front.hair_coverage == 1.0) & (back.hair_coverage > 0.5)
    assert hidden.sum() >= 2
    np.testing.assert_allclose(both.linear[hidden], front.linear[hidden], atol=1e-6)
    assert (np.abs(both.linear[hidden] - back.linear[hidden]).max(axis=1) > 0.05).all()
    # truth there: depth and orientation (horizontal) of the front strand
    (_,), (z_front,) = image.project(camera, np.array([[-2.7, 3.3, 50.0]]))
    np.testing.assert_allclose(both.depth[hidden], z_front, atol=0.5)
    assert (np.minimum(both.angle[hidden], np.pi - both.angle[hidden]) < 0.02).all()
    # away from the crossing the back strand shows: vertical, farther
    (pb,), (zb,) = image.project(camera, np.array([[-2.7, 40.0, -50.0]]))
    rb, cb = int(pb[1]), int(pb[0])
    assert both.mask[rb, cb] and both.depth[rb, cb] == pytest.approx(zb, abs=0.5)
    assert abs(both.angle[rb, cb] - np.pi / 2) < 0.02


def test_truth_maps_of_dense_hair_match_a_brute_force_reference():
    """Many layers of hair on a small image (so most segments are skipped as hidden): the mask is exactly the
    pixels whose centre lies inside some strand's 1-px line, the depth that of the nearest such line."""
    camera = Camera(1, "PINHOLE", 160, 200, [420.0, 420.0, 80.3, 100.7])
    _, image = front_camera()
    strands = hemisphere_strands(2500, seed=5)
    with render.HairRenderer(strands, None, width=160, height=200, simplify_mm=None) as rend:
        out = rend.render(camera, image)
    pix, z = image.project(camera, strands.points)
    joins = np.ones(strands.n_points - 1, bool)
    joins[strands.offsets[1:-1] - 1] = False
    i = np.flatnonzero(joins)
    p0, p1, z0, z1 = pix[i], pix[i + 1], z[i], z[i + 1]
    e = p1 - p0
    m = int(np.ceil(np.abs(e).max())) + 3  # short segments: m x m pixels from their bounding box corner cover them
    assert m <= 10
    dr, dc = np.mgrid[0:m, 0:m]
    lo = np.floor(np.minimum(p0, p1)).astype(int) - 1
    rows = lo[:, 1:] + dr.ravel()
    cols = lo[:, :1] + dc.ravel()
    q = np.stack([cols + 0.5, rows + 0.5], -1) - p0[:, None]
    l2 = (e**2).sum(1)[:, None]
    t = (q * e[:, None]).sum(-1) / l2
    d = (q[..., 0] * -e[:, None, 1] + q[..., 1] * e[:, None, 0]) / np.sqrt(l2)
    inside = (t >= 0) & (t < 1) & (np.abs(d) <= 0.5) & (rows >= 0) & (rows < 200) & (cols >= 0) & (cols < 160)
    zz = 1.0 / ((1 - t) / z0[:, None] + t / z1[:, None])
    want = np.full((200, 160), np.inf)
    np.minimum.at(want, (rows[inside], cols[inside]), zz[inside])
    # pixel centres on a line's edge (|d| = 0.5 within float rounding) may go either way
    edge = np.zeros((200, 160), bool)
    near_edge = (t >= 0) & (t < 1) & (np.abs(np.abs(d) - 0.5) < 1e-4) & (rows >= 0) & (rows < 200) & (cols >= 0) & (cols < 160)
    edge[rows[near_edge], cols[near_edge]] = True
    assert np.isfinite(want).sum() > 2500 and (out.hair_coverage[out.mask] > 0.999).mean() > 0.5  # mostly opaque
    np.testing.assert_array_equal(out.mask[~edge], np.isfinite(want)[~edge])
    sure = out.mask & np.isfinite(want) & ~edge
    np.testing.assert_allclose(out.depth[sure], want[sure], rtol=1e-5)


def test_render_is_deterministic_across_thread_counts(cam):
    import numba

    camera, image = cam
    with render.HairRenderer(hemisphere_strands(600), ellipsoid(), width=camera.width, height=camera.height) as rend:
        first = rend.render(camera, image)
        threads = numba.get_num_threads()
        numba.set_num_threads(1)
        try:
            single = rend.render(camera, image)
        finally:
            numba.set_num_threads(threads)
    for name in ("linear", "coverage", "hair_coverage", "mask", "angle", "valid", "depth"):
        np.testing.assert_array_equal(getattr(single, name), getattr(first, name), err_msg=name)


def test_looks_are_validated():
    from studio.errors import StudioError

    with pytest.raises(StudioError, match="opacity"):
        render.HairLook(opacity=1.5)
    with pytest.raises(StudioError, match="line_width_px"):
        render.HairLook(line_width_px=0.0)
    with pytest.raises(StudioError, match="lights"):
        render.StudioLook(lights=())
    with pytest.raises(StudioError, match="jpeg_quality"):
        render.StudioLook(jpeg_quality=0)


# ---------------------------------------------------------------------------------------------- hair maps
def test_occlusion_mask_and_orientation():
    camera, image = front_camera()
    head = ellipsoid((60, 60, 60))
    behind = grid_strands(z=-100.0, direction=[0, 1, 0])  # vertical strands behind the sphere
    with render.HairRenderer(behind, head, width=864, height=1296) as rend:
        out = rend.render(camera, image)
        bare = rend.render(camera, image, mesh=False)
    # sphere silhouette (shrunk by 2 px): no hair visible there, though hair is there without the mesh
    pc = image.to_camera(np.zeros((1, 3)))[0]
    rows, cols = np.mgrid[0:1296, 0:864]
    cpix, _ = image.project(camera, np.zeros((1, 3)))
    radius_px = camera.focal[0] * 60 / np.sqrt(pc[2] ** 2 - 60**2) - 2
    inside = np.hypot(cols + 0.5 - cpix[0, 0], rows + 0.5 - cpix[0, 1]) < radius_px
    assert not out.mask[inside].any()
    assert bare.mask[inside].mean() > 0.15
    assert out.mask[~inside].sum() > 5000
    # vertical strands: orientation π/2 (from +u toward +v) wherever valid
    assert out.valid.sum() > 0.9 * out.mask.sum()
    assert (out.valid <= out.mask).all() and (out.mask <= (out.coverage > 0)).all()
    assert np.abs(out.angle[out.valid] - np.pi / 2).max() < 0.02
    # depth of visible hair ≈ its camera z
    assert np.abs(out.depth[out.mask] - (pc[2] + 100)).max() < 1.5


@pytest.mark.parametrize("deg", [0.0, 30.0, 135.0])
def test_orientation_follows_projected_tangent(deg):
    camera, image = front_camera()
    a = np.deg2rad(deg)
    d = np.array([np.cos(a), np.sin(a), 0.0])
    strands = grid_strands(z=0.0, direction=d, n=30, spacing=6.0, length=200.0)
    with render.HairRenderer(strands, None, width=864, height=1296) as rend:
        out = rend.render(camera, image)
    p, _ = image.project(camera, np.array([[0, 0, 0], d * 10]))
    du, dv = p[1] - p[0]
    want = np.mod(np.arctan2(dv, du), np.pi)
    err = np.abs(out.angle[out.valid] - want)
    err = np.minimum(err, np.pi - err)
    assert out.valid.sum() > 1000 and err.max() < 0.02


def test_plate_is_the_background_and_photo_pipeline(cam):
    camera, image = cam
    strands = hemisphere_strands()
    with render.HairRenderer(strands, ellipsoid(), width=camera.width, height=camera.height, seed=3) as rend:
        out = rend.render(camera, image)
        plate = rend.render_plate(camera, image)
    bg = out.coverage == 0
    assert bg.mean() > 0.5 and out.mask.mean() > 0.01
    np.testing.assert_array_equal(out.linear[bg], plate[bg])
    # hair is darker than the booth wall, and shaded (not flat)
    hair = out.linear[out.mask].mean(axis=1)
    assert hair.mean() < plate[out.mask].mean() and hair.std() > 0.005
    photo = studio_camera.develop(out.linear, rng=np.random.default_rng(0))
    again = studio_camera.develop(out.linear, rng=np.random.default_rng(0))
    assert photo.dtype == np.uint8 and photo.shape == (1296, 864, 3)
    np.testing.assert_array_equal(photo, again)
    assert not np.array_equal(photo, studio_camera.develop(out.linear, rng=np.random.default_rng(1)))
    jpg = studio_camera.encode_jpeg(photo, quality=92)
    assert jpg[:2] == b"\xff\xd8" and 20_000 < len(jpg) < 1_000_000


def test_simplify_for_render_keeps_shape():
    t = np.linspace(0, 1, 200)
    straight = np.c_[t * 300, np.zeros_like(t), np.zeros_like(t)]
    curl = np.c_[10 * np.cos(t * 40), t * 200, 10 * np.sin(t * 40)]
    s = StrandSet.from_list([straight, curl])
    out = render.simplify_for_render(s, tolerance_mm=0.15)
    assert out.counts[0] < 60 and out.counts[1] >= 100  # the curl keeps its points
    np.testing.assert_allclose(out.lengths()[0], 300, rtol=1e-6)


# ---------------------------------------------------------------------------------------------- shoots
def test_synthetic_shoot_validates_and_contact_sheet(tmp_path):
    import cv2

    from recon.shoot import load_shoot
    from studio.shoot import contact_sheet, write_synthetic_shoot

    out = write_synthetic_shoot(tmp_path / "shoot", hemisphere_strands(800), ellipsoid((70, 85, 80)), seed=4, n_cameras=4)
    shoot = load_shoot(out)
    assert len(shoot.cameras) == 4 and shoot.manifest.synthetic and shoot.manifest.status == "complete"
    cam = shoot.cameras[0]
    img = shoot.read_image(cam)
    mask = shoot.read_mask(cam)
    _, valid = shoot.read_orientation(cam)
    assert img.shape == (1296, 864, 3) and mask.shape == (1296, 864) and mask.any()
    assert (valid <= mask).all()
    # the calibration projects the hair where the mask is
    roots, _ = shoot.calibration.project(cam.name, hemisphere_strands(800).points)
    inside = (roots[:, 0] > 0) & (roots[:, 0] < 864) & (roots[:, 1] > 0) & (roots[:, 1] < 1296)
    assert inside.all()
    assert shoot.read_plate(cam).shape == img.shape
    sheet = contact_sheet(out, tmp_path / "sheet.png")
    assert cv2.imread(str(sheet)).shape[1] > 4 * 144


def test_views_drawn_on_several_threads_match_one_at_a_time():
    """render/render_plate are thread-safe: views drawn two at a time (one kernel thread each, the mesh pass on
    the renderer's GL thread) are exactly those drawn one after the other."""
    from concurrent.futures import ThreadPoolExecutor

    rig = make_rig(seed=2)
    cams = [rig.cameras[i] for i in (3, 18, 30, 47)]
    with render.HairRenderer(hemisphere_strands(600), ellipsoid(), width=864, height=1296) as rend:
        alone = [(rend.render(c.camera, c.image), rend.render_plate(c.camera, c.image)) for c in cams]

        def both(c):
            return rend.render(c.camera, c.image, threads=1), rend.render_plate(c.camera, c.image, threads=1)

        with ThreadPoolExecutor(max_workers=2) as pool:
            together = list(pool.map(both, cams))
    for (view_a, plate_a), (view_b, plate_b) in zip(alone, together, strict=True):
        assert view_a.mask.any()
        for name in ("linear", "coverage", "mask", "angle", "valid", "depth"):
            np.testing.assert_array_equal(getattr(view_b, name), getattr(view_a, name), err_msg=name)
        np.testing.assert_array_equal(plate_b, plate_a)
    with pytest.raises(Exception, match="threads"):
        rend.render(cams[0].camera, cams[0].image, threads=0)


def test_synthetic_shoot_is_deterministic_by_seed(tmp_path):
    """Same seed → the same bytes in every file of the shoot, whatever order the views finish in; another
    seed → other photos (sensor noise)."""
    from studio.shoot import write_synthetic_shoot

    strands, head = hemisphere_strands(500), ellipsoid((70, 85, 80))
    dirs = [
        write_synthetic_shoot(tmp_path / name, strands, head, seed=seed, n_cameras=3)
        for name, seed in (("a", 4), ("b", 4), ("c", 5))
    ]

    def files(d):
        return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}

    a, b, c = (files(d) for d in dirs)
    # per view: photo, plate, mask, orientation; truth strands + head; COLMAP cameras/images/points3D; rig.toml; manifest
    assert len(a) == 3 * 4 + 2 + 3 + 1 + 1
    assert a.keys() == b.keys() and all(a[k] == b[k] for k in a)
    photos_a = sorted(k for k in a if k.startswith("images/"))
    photos_c = sorted(k for k in c if k.startswith("images/"))
    assert len(photos_a) == len(photos_c) == 3
    assert all(a[ka] != c[kc] for ka, kc in zip(photos_a, photos_c, strict=True))
