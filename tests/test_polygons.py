"""Polygons inside volumes (thesis ch. 5): hybrid ray tracer and 3-D scan conversion."""

import textwrap

import numpy as np
import pytest

from conftest import run_vtk_script
from phantoms import sphere_phantom
from volrend import polygons as P
from volrend.camera import Camera, orbit_camera
from volrend.errors import SceneError
from volrend import Renderer
from volrend.rays.hybrid import cast_hybrid
from volrend.scene import (Isosurface, IsovalueContours, Light, Mesh, PolygonRendering, Sampling, Scene, Shading)
from volrend.volume import Volume

FLAT = Shading(ambient=1.0, diffuse=0.0, specular=0.0, lights=())  # C = Cobj: colors are the base colors
VCOL = (0.9, 0.5, 0.2)
PCOL = (0.1, 0.3, 1.0)


def _homogeneous(alpha_v, nz=16):
    """A constant volume whose every voxel has opacity alpha_v (eq. 2.2, zero gradient)."""
    vol = Volume(np.full((nz, 8, 8), 100.0, np.float32))
    cls = IsovalueContours((Isosurface(100.0, alpha_v, 1.0, VCOL),))
    return vol, cls


def _down_z(vol, z_cam=-10.25):
    # orthographic, looking along +z: t = z_world - z_cam
    return Camera(position=(3.5, 3.5, z_cam), focal_point=(3.5, 3.5, 5.0), view_up=(0, 1, 0), parallel_scale=2.0)


def _quad(z, color=PCOL, opacity=0.5, name="quad"):
    v = np.array([[-50, -50, z], [50, -50, z], [50, 50, z], [-50, 50, z]], float)
    return Mesh(v, [[0, 1, 2], [0, 2, 3]], color=color, opacity=opacity, name=name)


def _expected(alpha_v, slab_lo, slab_hi, polys, step=1.0):
    """Analytic front-to-back composite of a homogeneous slab split by polygons (eq. 5.2).

    The volume's samples cover [slab_lo, slab_hi) (each sample a slab of thickness
    ``step``); a homogeneous medium's parts compose exactly: a part of thickness L has
    α = 1 - (1 - αv)^(L / step).
    """
    av = float(np.float32(alpha_v))
    col = np.zeros(3)
    acc = 0.0
    lo = slab_lo
    for tp, cp, ap in sorted(polys) + [(slab_hi, None, None)]:
        part = min(max(tp, slab_lo), slab_hi) - lo
        if part > 0:
            a = 1 - (1 - av) ** (part / step)
            col += np.array(VCOL) * a * (1 - acc)
            acc += a * (1 - acc)
            lo += part
        if cp is not None:
            col += np.array(cp) * ap * (1 - acc)
            acc += ap * (1 - acc)
    return col, acc


@pytest.mark.parametrize("method", ["brute", "pyramid"])
@pytest.mark.parametrize("case", ["on_slab_boundary", "on_sample", "generic", "two_in_one_slab", "before_volume"])
def test_slab_splitting_matches_analytic_result(method, case):
    alpha_v = 0.2
    vol, cls = _homogeneous(alpha_v)
    cam = _down_z(vol)
    # samples k = 10 .. 25 at t = k, slabs [9.5, 25.5); t = z_world + 10.25
    tps = {"on_slab_boundary": [14.5],  # tF = 0 for sample 15 (tB = 0 for sample 14)
           "on_sample": [15.0], "generic": [15.3], "two_in_one_slab": [15.2, 15.4], "before_volume": [5.0]}[case]
    cols = [PCOL, (1.0, 1.0, 0.0)]
    meshes = tuple(_quad(tp - 10.25, color=cols[i], opacity=0.5, name=f"q{i}") for i, tp in enumerate(tps))
    scene = Scene(cls, cam, shading=FLAT, image_size=(6, 6), polygons=meshes,
                  sampling=Sampling(epsilon=0.0, method=method), polygon_rendering=PolygonRendering(supersample=1))
    img = Renderer(vol).render(scene)
    col, acc = _expected(alpha_v, 9.5, 25.5, [(tp, cols[i], 0.5) for i, tp in enumerate(tps)])
    np.testing.assert_allclose(img.rgba[..., 3], acc, atol=2e-6)
    np.testing.assert_allclose(img.rgba[..., :3], np.broadcast_to(col, (6, 6, 3)), atol=2e-6)
    assert img.stats["polygon_hits"] == 36 * len(tps)


def test_opaque_polygon_hides_what_is_behind_and_termination_is_per_color():
    vol, cls = _homogeneous(0.2)
    cam = _down_z(vol)
    scene = Scene(cls, cam, shading=FLAT, image_size=(4, 4), polygons=(_quad(2.0, opacity=1.0),),
                  polygon_rendering=PolygonRendering(supersample=1), sampling=Sampling(epsilon=0.05))
    r = Renderer(vol)
    prepared = r.prepare(scene)
    xy = np.array([[2.0, 2.0]])
    rgba, _, counts, cg, ca = cast_hybrid(prepared.inputs, xy, np.array([10]))
    # t = 12.25 lies in slab 12: 2.75 slabs of volume in front, then the opaque polygon
    col, acc = _expected(0.2, 9.5, 25.5, [(12.25, PCOL, 1.0)])
    np.testing.assert_allclose(rgba[0, :3], col, atol=2e-6)
    assert counts[0, 0] <= 3  # the volume stopped at the polygon
    np.testing.assert_allclose(cg[0], PCOL, atol=1e-6)  # Cg: polygons alone
    np.testing.assert_allclose(ca[0], np.array(PCOL) * (1 - 0.2) ** 2.75, atol=1e-5)  # Ca: attenuated by the volume


@pytest.mark.parametrize("method", ["brute", "pyramid"])
def test_hybrid_kernel_without_visible_polygons_equals_the_volume_ray_caster(method):
    vol = sphere_phantom(24)
    cls = IsovalueContours((Isosurface(50.0, 0.6, 1.5, (0.9, 0.8, 0.7)),))
    scene = Scene(cls, orbit_camera(vol, azimuth=30, elevation=20), image_size=(32, 32),
                  sampling=Sampling(method=method, epsilon=0.02))
    r = Renderer(vol)
    ref = r.render(scene)
    far = P.sphere((500.0, 500.0, 500.0), 1.0, resolution=6)  # off screen: no ray hits it
    img = r.render(scene.replace(polygons=(far,)))
    assert img.stats["polygon_hits"] == 0 and img.stats["supersampled_pixels"] == 0
    np.testing.assert_allclose(img.rgba, ref.rgba, atol=2e-5)
    np.testing.assert_array_equal(img.counts, ref.counts)


def test_bvh_finds_every_hit_and_tests_few_boxes():
    from volrend._kernels.hybrid import MAX_HITS, _collect_hits

    rng = np.random.default_rng(3)

    def run(mesh, rays):
        geo = P.build_geometry(Volume(np.zeros((2, 2, 2), np.float32)), (mesh,))
        stack = np.empty(128, np.int64)
        ht, hu, hv = np.empty(MAX_HITS), np.empty(MAX_HITS), np.empty(MAX_HITS)
        htri = np.empty(MAX_HITS, np.int64)
        found, tests = [], []
        for o, d in rays:
            nh, nt = _collect_hits(*(o + 1.0), *d, geo.tri_v, geo.tri_mesh, *geo.bvh, stack, ht, htri, hu, hv)
            found.append(np.sort(ht[:nh]))
            tests.append(nt)
        return geo, found, np.mean(tests)

    rays = [(rng.uniform(-0.6, 0.6, 3) + np.array([0, 0, -5]), np.array([0.0, 0.0, 1.0])) for _ in range(200)]
    small = P.sphere((1, 1, 1), 1.5, resolution=12)
    big = P.sphere((1, 1, 1), 1.5, resolution=96)
    geo, found, tests_small = run(small, rays)
    # brute force over all triangles (numpy), in the same (padded index) space
    v = geo.tri_v
    for (o, d), hits in zip(rays, found):
        o = o + 1.0  # padded index space
        e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        s = o - v[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.einsum("ij,ij->i", s, p) / det
            q = np.cross(s, e1)
            w = (q @ d) / det
            t = np.einsum("ij,ij->i", e2, q) / det
            ok = (u >= 0) & (w >= 0) & (u + w <= 1) & (t >= 0) & (det != 0)
        ref = np.unique(np.round(t[ok], 9))
        np.testing.assert_allclose(np.unique(np.round(hits, 9)), ref, atol=1e-8)
    _, _, tests_big = run(big, rays)
    assert big.n_triangles >= 60 * small.n_triangles
    assert tests_big < 3.0 * tests_small  # 64x the triangles, far less than 64x the work


def _backdrop_scene(vol, method, opacity=1.0, supersample=1, texture=None, epsilon=0.05):
    cls = IsovalueContours((Isosurface(50.0, 1.0, 1.5, (0.9, 0.8, 0.7)),))
    c = vol.center
    # a backdrop behind the ball (the camera looks along +y), its left edge behind the ball
    pl = P.plane((c[0] + 10, c[1] + 12, c[2]), (0, 1, 0), 16.0, color=(0.3, 0.5, 1.0), opacity=opacity,
                 texture=texture, repeat=4.0)
    cam = Camera(position=(c[0], c[1] - 60, c[2]), focal_point=tuple(c), view_up=(0, 0, 1), parallel_scale=17.0)
    sh = Shading(ambient=0.3, diffuse=0.7, specular=0.0, lights=(Light((0.3, -1.0, 0.4), follow_camera=False),))
    return Scene(cls, cam, shading=sh, image_size=(48, 48), polygons=(pl,), sampling=Sampling(epsilon=epsilon),
                 polygon_rendering=PolygonRendering(method=method, supersample=supersample, filter_width=4.0))


def _polygon_edge_distance(scene, vol):
    """Distance in pixels from each pixel centre to the backdrop square's outline (orthographic)."""
    w, h = scene.image_size
    c = vol.center
    cam = scene.camera
    half = cam.parallel_scale
    px = (np.arange(w) + 0.5) / w * 2 * half - half + c[0]  # world x (right = +x)
    pz = c[2] + half - (np.arange(h) + 0.5) / h * 2 * half  # world z (up)
    X, Z = np.meshgrid(px, pz)
    x0, x1, z0, z1 = c[0] + 2, c[0] + 18, c[2] - 8, c[2] + 8
    dx = np.maximum(np.maximum(x0 - X, X - x1), 0)
    dz = np.maximum(np.maximum(z0 - Z, Z - z1), 0)
    outside = np.hypot(dx, dz)
    inside = np.minimum(np.minimum(X - x0, x1 - X), np.minimum(Z - z0, z1 - Z))
    dist = np.where(outside > 0, outside, np.maximum(inside, 0))
    return dist / (2 * half / w)


def test_hybrid_and_scan_conversion_agree_away_from_polygon_edges():
    vol = sphere_phantom(40, radius=0.2)
    r = Renderer(vol)
    # no early termination: what little light an almost opaque ray lets through would
    # otherwise depend on where each method stops
    hyb = r.render(hyb_scene := _backdrop_scene(vol, "hybrid", epsilon=0.0))
    scan = r.render(_backdrop_scene(vol, "scan", epsilon=0.0))
    assert scan.stats["stages"]["pyramid"] == "computed"  # composite opacities: the ordinary path
    # beyond the reach of the filter (2 voxels) and of trilinear interpolation: 3 voxels, 4.3 px
    away = _polygon_edge_distance(hyb_scene, vol) > 5.0
    diff = np.abs(hyb.rgba[..., :3] - scan.rgba[..., :3]).max(axis=2)
    assert away.sum() > 1500
    on_plane = away & (hyb.stats["supersampled"] == 0) & (np.abs(hyb.rgba[..., 2] - hyb.rgba[..., 0]) > 0.2)
    assert on_plane.sum() > 60  # the backdrop really shows
    assert diff[away].max() <= 4 / 255, diff[away].max()
    # near the edges they differ: the scan-converted edge is filtered (blurred)
    assert diff[~away].max() > 10 / 255


def test_supersampling_only_on_visible_polygon_edges_not_textures():
    vol = sphere_phantom(40, radius=0.2)
    r = Renderer(vol)
    tex = P.checker_texture(64, cells=8)
    scene = _backdrop_scene(vol, "hybrid", supersample=3, texture=tex)
    opaque = r.render(scene.replace(polygons=())).rgba[..., 3] >= 0.95  # the ball alone: where it hides all
    img = r.render(scene)
    ss = img.stats["supersampled"]
    dist = _polygon_edge_distance(scene, vol)
    assert ss.sum() > 20
    assert img.stats["supersample_rays"] == 8 * ss.sum()
    assert np.all(dist[ss] <= 1.6)  # only next to the polygon's outline: never on texture edges
    # the outline behind the opaque ball is not supersampled: the ball covers it
    ball = img.rgba[..., 0] > img.rgba[..., 2] + 0.1  # the warm ball, not the blue backdrop
    hidden_edge = (dist <= 1.0) & opaque
    checked = 0
    for y, x in zip(*np.nonzero(hidden_edge)):
        if opaque[max(0, y - 1):y + 2, max(0, x - 1):x + 2].all():
            assert not ss[y, x]
            checked += 1
    assert checked > 5
    # the texture shows (checker edges inside the polygon) without triggering rays
    inside = dist > 3
    plane_px = inside & ~ball & (img.rgba[..., 2] > 0.05)
    assert np.ptp(img.rgba[..., 2][plane_px]) > 0.2


def test_semi_transparent_polygon_over_volume_in_both_methods():
    vol = sphere_phantom(40, radius=0.25)
    cls = IsovalueContours((Isosurface(50.0, 1.0, 1.5, (0.9, 0.8, 0.7)),))
    c = vol.center
    cam = Camera(position=(c[0], c[1] - 60, c[2]), focal_point=tuple(c), view_up=(0, 0, 1), parallel_scale=12.0)
    # in front of the ball (radius 10), 5 voxels clear of it: beyond the reach of the filter
    pl = P.plane((c[0], c[1] - 15, c[2]), (0, 1, 0), 40.0, color=(0.0, 0.0, 1.0), opacity=0.4)
    r = Renderer(vol)
    exact = Sampling(epsilon=0.0)  # no early termination: it would stop the volume at a different depth
    base = r.render(Scene(cls, cam, shading=FLAT, image_size=(24, 24), sampling=exact))
    for method in ("hybrid", "scan"):
        img = r.render(Scene(cls, cam, shading=FLAT, image_size=(24, 24), polygons=(pl,), sampling=exact,
                             polygon_rendering=PolygonRendering(method=method, supersample=1)))
        expect = 0.4 * np.array([0.0, 0.0, 1.0]) + 0.6 * base.rgba[..., :3]
        # scan conversion: a perpendicular ray through the filtered sheet sees αp (up to interpolation)
        tol = 1e-5 if method == "hybrid" else 0.03
        np.testing.assert_allclose(img.rgba[4:-4, 4:-4, :3], expect[4:-4, 4:-4], atol=tol)


def test_mesh_validation_and_digest():
    v = np.eye(3)
    assert Mesh(v, [[0, 1, 2]]) == Mesh(v.copy(), [[0, 1, 2]])
    assert hash(Mesh(v, [[0, 1, 2]], color=0.5)) != hash(Mesh(v, [[0, 1, 2]]))
    with pytest.raises(SceneError, match="index vertices"):
        Mesh(v, [[0, 1, 3]])
    with pytest.raises(SceneError, match="uv"):
        Mesh(v, [[0, 1, 2]], texture=np.ones((2, 2)))
    with pytest.raises(SceneError, match="polygon method"):
        PolygonRendering(method="zbuffer")
    with pytest.raises(SceneError, match="Mesh"):
        Scene(IsovalueContours((Isosurface(1.0, 1.0),)), Camera(), polygons=("sphere",))


def test_polygon_stages_are_skipped_without_polygons_and_reused_on_camera_moves():
    vol = sphere_phantom(24)
    cls = IsovalueContours((Isosurface(50.0, 1.0, 1.0),))
    r = Renderer(vol)
    img = r.render(Scene(cls, orbit_camera(vol), image_size=(16, 16)))
    assert img.stats["stages"]["polygons"] == "skipped" and img.stats["stages"]["matte"] == "skipped"
    s = P.sphere(vol.center, 4.0, color=(1, 0, 1), resolution=12)
    for method in ("hybrid", "scan"):
        sc = Scene(cls, orbit_camera(vol), image_size=(16, 16), polygons=(s,),
                   polygon_rendering=PolygonRendering(method=method))
        assert r.render(sc).stats["stages"]["polygons"] == "computed"
        moved = r.render(sc.replace(camera=orbit_camera(vol, azimuth=40)))
        assert moved.stats["stages"]["polygons"] == "reused"
        if method == "scan":
            assert moved.stats["stages"]["matte"] == "reused" and moved.stats["stages"]["pyramid"] == "reused"


VTK_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import vtk
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from volrend import polygons as P
    from volrend.camera import Camera
    from volrend import Renderer
    from volrend.scene import Isosurface, IsovalueContours, PolygonRendering, Scene, Shading
    from volrend.volume import Volume

    vol = Volume(np.zeros((20, 20, 20), np.float32))  # fully transparent: nothing reaches the threshold
    cls = IsovalueContours((Isosurface(1000.0, 1.0, 1.0),))
    meshes = (P.sphere((9.5, 9.5, 9.5), 6.0, color=(0.9, 0.3, 0.2), resolution=24),
              P.plane((9.5, 14.0, 9.5), (0.3, 1.0, 0.2), 22.0, color=(0.2, 0.6, 0.9)))
    cam = Camera(position=(24.0, -30.0, 20.0), focal_point=(9.5, 9.5, 9.5), view_up=(0, 0, 1), parallel_scale=13.0)
    size = (64, 64)
    scene = Scene(cls, cam, shading=Shading(ambient=1.0, diffuse=0.0, specular=0.0, lights=()), image_size=size,
                  polygons=meshes, polygon_rendering=PolygonRendering(supersample=1))
    ours = Renderer(vol).render(scene).rgba

    ren = vtk.vtkRenderer()
    ren.SetBackground(0, 0, 0)
    for m in meshes:
        pts = vtk.vtkPoints()
        for p in m.vertices:
            pts.InsertNextPoint(*p)
        cells = vtk.vtkCellArray()
        for t in m.triangles:
            cells.InsertNextCell(3, [int(i) for i in t])
        pd = vtk.vtkPolyData()
        pd.SetPoints(pts)
        pd.SetPolys(cells)
        mapper = vtk.vtkPolyDataMapper()
        mapper.SetInputData(pd)
        actor = vtk.vtkActor()
        actor.SetMapper(mapper)
        actor.GetProperty().SetColor(*m.color)
        actor.GetProperty().LightingOff()
        ren.AddActor(actor)
    win = vtk.vtkRenderWindow()
    win.SetOffScreenRendering(1)
    win.SetMultiSamples(0)
    win.SetSize(*size)
    win.AddRenderer(ren)
    cam.to_vtk(ren.GetActiveCamera())
    ren.ResetCameraClippingRange()
    win.Render()
    grab = vtk.vtkWindowToImageFilter()
    grab.SetInput(win)
    grab.SetInputBufferTypeToRGB()
    grab.ReadFrontBufferOff()
    grab.Update()
    out = grab.GetOutput()
    w, h, _ = out.GetDimensions()
    theirs = vtk_to_numpy(out.GetPointData().GetScalars()).reshape(h, w, -1)[::-1].astype(float) / 255.0
    m_ours = ours[..., 3] > 0.5
    m_theirs = theirs.max(axis=2) > 0.05
    iou = float((m_ours & m_theirs).sum() / max(1, (m_ours | m_theirs).sum()))
    both = m_ours & m_theirs
    # inside: pixels whose 3x3 neighbourhood is covered in both images, away from edges
    core = both.copy()
    core[1:-1, 1:-1] = np.all([both[1 + dy:h - 1 + dy, 1 + dx:w - 1 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], 0)
    core[0] = core[-1] = core[:, 0] = core[:, -1] = False
    # and away from the silhouette where the two meshes overlap (a one-pixel shift changes the color)
    diff = np.abs(ours[..., :3] - theirs).max(axis=2)
    print(json.dumps({"iou": iou, "covered": int(both.sum()), "core": int(core.sum()),
                      "max_diff_255": float(255 * np.percentile(diff[core], 100)),
                      "p99_diff_255": float(255 * np.percentile(diff[core], 99))}))
""")


@pytest.mark.gl
def test_transparent_volume_reproduces_vtk_polygon_rendering():
    res = run_vtk_script(VTK_SCRIPT)
    assert res["covered"] > 1000, res
    assert res["iou"] >= 0.98, res
    assert res["max_diff_255"] <= 2.0, res
