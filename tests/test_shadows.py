"""Shadows through volumes and projected textures (thesis §5.3, eqs. 5.3-5.5)."""

import numpy as np
import pytest

from volrend import polygons as P
from volrend import shadows
from volrend.camera import Camera, orbit_camera
from volrend import Renderer
from volrend.scene import (Isosurface, IsovalueContours, Light, PolygonRendering, ProjectedTexture, Sampling, Scene,
                           Shading)
from volrend.volume import Volume

N = 48
BALL = (24.0, 24.0, 32.0)  # (x, y, z) centre of the opaque ball
RADIUS = 6.0
FLOOR = (0, 9)  # z slices of the floor slab: down to the volume's bottom, so only its top is a surface


def _ball_over_floor(ball=True):
    zz, yy, xx = np.meshgrid(np.arange(N), np.arange(N), np.arange(N), indexing="ij")
    data = np.zeros((N, N, N), np.float32)
    data[FLOOR[0]:FLOOR[1]] = 100.0  # a plane of data
    if ball:
        r = np.sqrt((xx - BALL[0]) ** 2 + (yy - BALL[1]) ** 2 + (zz - BALL[2]) ** 2)
        data = np.maximum(data, 100.0 / (1 + np.exp((r - RADIUS) * 3))).astype(np.float32)
    return Volume(data)


CLS = IsovalueContours((Isosurface(50.0, 1.0, 1.5, (0.9, 0.9, 0.9)),))


def _sun(direction=(0.0, 0.0, 1.0), shadows_on=True, bias=2.0, texture=None):
    return Light(direction=direction, follow_camera=False, shadows=shadows_on, shadow_bias=bias, texture=texture)


def _scene(vol, lights, camera=None, polys=(), method="scan", quantized=True, size=(48, 48)):
    cam = camera or Camera(position=(24, -40, 60), focal_point=(24, 24, 10), view_up=(0, 0, 1), parallel_scale=26)
    sh = Shading(ambient=0.2, diffuse=0.8, specular=0.0, lights=tuple(lights), quantized_normals=quantized)
    return Scene(CLS, cam, shading=sh, image_size=size, polygons=polys, sampling=Sampling(epsilon=0.0),
                 polygon_rendering=PolygonRendering(method=method, supersample=1))


def test_light_buffer_of_a_homogeneous_medium_is_exponential():
    a = 0.1
    vol = Volume(np.zeros((20, 20, 20), np.float32))
    alpha = np.full((20, 20, 20), a, np.float32)
    beta = shadows.light_buffer(vol, alpha, (0, 0, 1), 1.0)  # light above (+z): rays travel toward -z
    k = np.arange(20)
    np.testing.assert_allclose(beta[:, 10, 10], (1 - a) ** (20 - k), rtol=1e-5)  # eq. 5.4, voxel by voxel
    # slanted light: sqrt(2) voxels of path per slice (eq. 5.1); rays entering the side start at 1
    beta = shadows.light_buffer(vol, alpha, (1, 0, 1), 1.0)
    for k_ in (5, 10):  # at x = 4 <= z the ray came in through the top face, 20 - z slices up
        np.testing.assert_allclose(beta[k_, 10, 4], (1 - a) ** (np.sqrt(2) * (20 - k_)), rtol=1e-4)
    assert beta[:, 10, 19].min() > (1 - a) ** 1.5  # voxels at the lit side face see almost full light


def test_ball_shadows_the_floor_where_its_projection_falls_and_only_there():
    vol = _ball_over_floor()
    r = Renderer(vol)
    for direction in [(0.0, 0.0, 1.0), (0.5, 0.0, 1.0)]:
        # bias 3: the floor's surface is two voxels thick (eq. 2.2 transition), slanted light crosses it longer
        scene = _scene(vol, [_sun(direction, bias=3.0)])
        r.prepare(scene)
        strengths = r.stage_result("light_buffer")  # the stage's value: β at every shaded voxel
        flat = r.stage_result("visible_voxels").flat
        z, y, x = np.unravel_index(flat, vol.shape)
        top = z == FLOOR[1] - 1  # the floor's lit surface
        d = np.asarray(direction) / np.linalg.norm(direction)
        # where the light's projection of the ball's centre falls on the floor surface
        h = BALL[2] - (FLOOR[1] - 1)
        cx, cy = BALL[0] - d[0] / d[2] * h, BALL[1] - d[1] / d[2] * h
        rad = np.hypot(x[top] - cx, y[top] - cy)
        beta = strengths.visible[top, 0]
        assert beta[rad < RADIUS - 2.5].max() < 0.1, direction  # under the ball: dark
        assert beta[rad > RADIUS + 3.0].min() > 0.95, direction  # elsewhere: lit (within the bias)
        assert (rad < RADIUS - 2.5).sum() > 30


def test_shadow_darkens_the_rendered_floor_only_under_the_ball():
    vol = _ball_over_floor()
    r = Renderer(vol)
    scene = _scene(vol, [_sun()])
    alone = r.render(_scene(vol, [_sun(shadows_on=False)]))
    shaded = r.render(scene)
    cam = scene.camera
    # world point each pixel sees (orthographic: origin on the image plane + depth along the view)
    w, h = scene.image_size
    fwd, right, up = cam.basis()
    u = ((np.arange(w) + 0.5) / w * 2 - 1) * cam.parallel_scale
    v = (1 - (np.arange(h) + 0.5) / h * 2) * cam.parallel_scale
    U, V = np.meshgrid(u, v)
    depth = shaded.depth
    pts = (np.asarray(cam.position) + U[..., None] * right + V[..., None] * up + depth[..., None] * fwd)
    # floor pixels the ball does not hide: the first α > 0 sample is the floor's, just above the slab
    on_floor = np.isfinite(depth) & (np.abs(pts[..., 2] - FLOOR[1]) < 2.0) & (np.abs(depth - alone.depth) < 1e-3)
    rad = np.hypot(pts[..., 0] - BALL[0], pts[..., 1] - BALL[1])
    darker = alone.rgba[..., 0] - shaded.rgba[..., 0]
    under = on_floor & (rad < RADIUS - 2.5)
    clear = on_floor & (rad > RADIUS + 3.5)
    assert under.sum() > 10 and clear.sum() > 200
    assert darker[under].min() > 0.4  # the diffuse term is gone, ambient stays
    assert np.abs(darker[clear]).max() < 0.01
    # ambient only, ka Cobj, over the black background
    np.testing.assert_allclose(shaded.rgba[under, 0], 0.2 * 0.9 * shaded.rgba[under, 3], atol=0.02)


def test_exact_and_table_shading_agree_with_shadows():
    vol = _ball_over_floor()
    a = Renderer(vol).render(_scene(vol, [_sun(), Light((-0.4, 0.3, 1.0), color=0.5, follow_camera=False)]))
    b = Renderer(vol).render(_scene(vol, [_sun(), Light((-0.4, 0.3, 1.0), color=0.5, follow_camera=False)],
                                    quantized=False))
    assert np.abs(a.rgba - b.rgba).max() <= 3 / 255


def test_light_buffer_stage_skipped_reused_and_recomputed():
    vol = _ball_over_floor()
    r = Renderer(vol)
    img = r.render(_scene(vol, [_sun(shadows_on=False)]))
    assert img.stats["stages"]["light_buffer"] == "skipped" and r.counters["light_buffer"] == 0
    scene = _scene(vol, [_sun()])
    assert r.render(scene).stats["stages"]["light_buffer"] == "computed"
    for az in (30, 75):  # camera moves: no light-buffer work
        moved = r.render(scene.replace(camera=orbit_camera(vol, azimuth=az, elevation=30)))
        assert moved.stats["stages"]["light_buffer"] == "reused"
    assert r.counters["light_buffer"] == 1
    relit = r.render(_scene(vol, [_sun((0.3, 0.0, 1.0))]))  # the light moves
    assert relit.stats["stages"]["light_buffer"] == "computed"
    poly = P.plane((24, 24, 20), (0, 0, 1), 10.0, opacity=1.0)
    withpoly = r.render(_scene(vol, [_sun((0.3, 0.0, 1.0))], polys=(poly,)))  # scan-converted: casts shadows
    assert withpoly.stats["stages"]["light_buffer"] == "computed"
    # a head light follows the camera: its buffer does depend on the camera
    head = _scene(vol, [Light((0.2, 0.3, 1.0), follow_camera=True, shadows=True)])
    r.render(head)
    assert r.render(head.replace(camera=orbit_camera(vol, azimuth=20))).stats["stages"]["light_buffer"] == "computed"


def test_scan_converted_polygons_cast_and_receive_shadows():
    vol = _ball_over_floor(ball=False)
    r = Renderer(vol)
    roof = P.plane((24, 24, 30), (0, 0, 1), 12.0, opacity=1.0)  # a square over the floor
    r.prepare(_scene(vol, [_sun()], polys=(roof,)))
    st = r.stage_result("light_buffer")
    flat = r.stage_result("visible_voxels").flat
    z, y, x = np.unravel_index(flat, vol.shape)
    top = z == FLOOR[1] - 1
    inside = (np.abs(x[top] - 24) < 4) & (np.abs(y[top] - 24) < 4)
    outside = (np.abs(x[top] - 24) > 10) | (np.abs(y[top] - 24) > 10)
    assert st.visible[top][inside, 0].max() < 0.1  # the polygon shadows the data
    assert st.visible[top][outside, 0].min() > 0.95
    # a ball of data over a scan-converted floor polygon: the polygon receives its shadow
    vol2 = _ball_over_floor()
    data = vol2.data.copy()
    data[FLOOR[0]:FLOOR[1]] = 0.0
    vol2 = Volume(data)
    r2 = Renderer(vol2)
    floor = P.plane((24, 24, 12), (0, 0, 1), 40.0, opacity=1.0, color=(0.9, 0.9, 0.9))
    r2.prepare(_scene(vol2, [_sun()], polys=(floor,)))
    grid = r2.stage_result("polygons")
    st2 = r2.stage_result("light_buffer").polygons[:, 0]
    gz, gy, gx = np.unravel_index(grid.idx, vol2.shape)
    upper = (gz == 13) & (grid.alpha > 0.05)  # the floor sheet's lit side
    rad = np.hypot(gx - BALL[0], gy - BALL[1])
    assert st2[upper & (rad < RADIUS - 2.5)].max() < 0.1
    assert st2[upper & (rad > RADIUS + 3.0)].min() > 0.9


def test_projected_texture_initial_strengths():
    vol = _ball_over_floor(ball=False)
    tex = ProjectedTexture(P.grid_texture(64, cells=4, line_width=0.3, blur=0.0), size=24.0)
    alpha = np.zeros(vol.shape, np.float32)
    beta = shadows.light_buffer(vol, alpha, (0, 0, 1), 1.0, attenuate=False, texture=tex)
    # light straight down: the image is projected onto every slice unchanged
    np.testing.assert_allclose(beta[5], beta[40], atol=1e-6)
    assert beta.min() < 0.3 and beta.max() > 0.99
    # a grid line every 6 world units (24 / 4) along x and y, at x, y = 5.5 + 6 k
    # (u = (x - 23.5) / 24 + 0.5 from the volume's centre; lines at u = k / 4)
    row = beta[10, 8, :]  # y = 8 lies between lines
    dark = np.flatnonzero(row < 0.5)
    assert len(dark) >= 12
    assert np.all(np.abs((dark - 5.5 + 3) % 6 - 3) <= 1.0)
    assert row[np.abs((np.arange(N) - 5.5 + 3) % 6 - 3) >= 2.0].min() > 0.99
    # through a shadowing light the texture still starts each ray, and the ball still shadows
    vol_b = _ball_over_floor()
    r = Renderer(vol_b)
    img_tex = r.render(_scene(vol_b, [_sun(texture=tex)]))
    img = r.render(_scene(vol_b, [_sun()]))
    assert np.abs(img_tex.rgba - img.rgba).max() > 0.3  # the grid shows on the floor
    assert img_tex.stats["stages"]["light_buffer"] == "computed"
    with pytest.raises(Exception, match="projected texture"):
        ProjectedTexture(np.full((4, 4), 2.0))
