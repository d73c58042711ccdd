"""Tier 1: the thesis equations at hand-computed points."""

import numpy as np
import pytest

from volrend import classify
from volrend._kernels.voxel import gradient_kernel, shade_kernel, surface_attributes_kernel
from volrend import Renderer
from volrend.stages.classification import support_voxels
from volrend.scene import (Isosurface, IsovalueContours, Light, RegionBoundaries, Shading, Tissue)
from volrend.volume import Volume


# ---------------------------------------------------------------- gradient (§2.2.1)
def test_gradient_central_differences_divided_by_spacing_one_sided_at_border():
    k, j, i = np.meshgrid(np.arange(4), np.arange(5), np.arange(6), indexing="ij")
    data = (3.0 * i + 2.0 * j * j - 1.0 * k).astype(np.float32)
    out = np.empty(data.shape + (3,), np.float32)
    gradient_kernel(data, 0.5, 2.0, 4.0, out)
    # x: linear 3 per voxel -> 3 / 0.5 = 6 everywhere (border one-sided is exact too)
    np.testing.assert_allclose(out[..., 0], 6.0)
    # y: f = 2 j^2; interior central difference (2(j+1)^2 - 2(j-1)^2)/2 = 4 j, / 2.0 spacing
    np.testing.assert_allclose(out[:, 2, :, 1], 4.0 * 2 / 2.0)
    # border j = 0: one-sided f(1) - f(0) = 2, / 2.0 spacing
    np.testing.assert_allclose(out[:, 0, :, 1], 1.0)
    # border j = 4: f(4) - f(3) = 32 - 18 = 14, / 2.0
    np.testing.assert_allclose(out[:, 4, :, 1], 7.0)
    np.testing.assert_allclose(out[..., 2], -1.0 / 4.0)


def test_gradient_of_axis_of_length_one_is_zero():
    data = np.random.default_rng(1).random((1, 4, 4)).astype(np.float32)
    out = np.empty(data.shape + (3,), np.float32)
    gradient_kernel(data, 1.0, 1.0, 1.0, out)
    assert np.all(out[..., 2] == 0)


def test_gradient_computed_once_per_volume():
    vol = Volume(np.random.default_rng(0).random((6, 6, 6)))
    r = Renderer(vol)
    from volrend.camera import orbit_camera
    from volrend.scene import Scene
    cls = IsovalueContours((Isosurface(0.5, 0.5, 1.0),))
    r.render(Scene(cls, orbit_camera(vol), image_size=(8, 8)))
    r.render(Scene(cls.with_window(0.4, 1.0), orbit_camera(vol, azimuth=30), image_size=(8, 8)))
    assert r.counters["gradient"] == 1


# ---------------------------------------------------------------- eq. 2.2 / 2.3
def test_isovalue_opacity_hand_points():
    # fv = 10, αv = 0.8, r = 2
    f = np.array([10.0, 11.0, 12.0, 9.0, 14.0, 10.0, 10.5])
    g = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0])
    a = classify.isovalue_opacity(f, g, 10.0, 0.8, 2.0)
    # |fv - f| / (r |∇f|): 0, 0.5, 1, 0.5, outside, zero-gradient at fv, zero-gradient off fv
    np.testing.assert_allclose(a, [0.8, 0.4, 0.0, 0.4, 0.0, 0.8, 0.0])


def test_several_isosurfaces_combine_by_eq_2_3():
    a = classify.combine_opacities([np.array([0.5, 0.0]), np.array([0.5, 0.3])])
    np.testing.assert_allclose(a, [0.75, 0.3])


# ---------------------------------------------------------------- eq. 2.4
def test_region_boundary_opacity_hand_points():
    values, opac = [0.0, 100.0, 200.0], [0.0, 0.5, 1.0]
    f = np.array([50.0, 150.0, 100.0, 250.0, -1.0, 150.0])
    g = np.array([10.0, 10.0, 5.0, 10.0, 10.0, 40.0])
    a = classify.region_boundary_opacity(f, g, values, opac, gradient_scale=20.0)
    # g/scale * (αv(n+1) (f - fvn)/Δ + αvn (fv(n+1) - f)/Δ)
    np.testing.assert_allclose(a, [0.5 * 0.25, 0.5 * 0.75, 0.25 * 0.5, 0.0, 0.0, 1.0])


def test_region_boundary_is_clamped():
    a = classify.region_boundary_opacity([150.0], [1e6], [0, 100, 200], [0, 0.5, 1], 20.0)
    assert a[0] == 1.0


def test_lut_lookup_matches_formula():
    rng = np.random.default_rng(3)
    data = rng.uniform(-1000, 2000, (8, 8, 8)).astype(np.float32)
    bin_width = 3000 / 4095
    data.flat[:16] = 800.0 + bin_width * np.linspace(-0.95, 0.95, 16)  # samples within a bin of the jump at 800
    gmag = rng.uniform(0, 500, (8, 8, 8)).astype(np.float32)
    gmag.flat[:16] = np.linspace(20.0, 280.0, 16)  # below the clamp, where opacity is linear in g
    cls = RegionBoundaries((Tissue(-500, 0.0), Tissue(200, 0.3), Tissue(800, 1.0)), gradient_scale=300.0)
    lut, v0, vs, gs = classify.build_opacity_lut(cls, (-1000, 2000), 500.0, 1.0)
    got = classify.lookup_opacity(data, gmag, lut, v0, vs, gs)
    exact = classify.region_boundary_opacity(data, gmag, [-500, 200, 800], [0, 0.3, 1], 300.0)
    # 4096 value bins over 3000 HU.  Eq. 2.4 is piecewise linear in f and linear in g
    # below the clamp, so bilinear lookup is near exact, except within one bin of the
    # jump to 0 above the last tissue (f = 800), where a table necessarily blends.
    away = np.abs(data - 800.0) > bin_width
    assert np.max(np.abs(got - exact)[away]) < 2e-3
    # within a bin of the jump the table blends the bins on either side: what it gives lies between
    # eq. 2.4 a bin below (on the ramp, g / scale) and a bin above (0), never outside them
    near = ~away
    assert near.sum() >= 16
    below = classify.region_boundary_opacity(data[near] - bin_width, gmag[near], [-500, 200, 800], [0, 0.3, 1], 300.0)
    above = classify.region_boundary_opacity(data[near] + bin_width, gmag[near], [-500, 200, 800], [0, 0.3, 1], 300.0)
    np.testing.assert_allclose(above, 0.0)
    assert np.all(got[near] >= -1e-6) and np.all(got[near] <= below + 2e-3)
    # per unit of g / scale, opacity falls (never rises) as f crosses the jump
    per_gradient = got.flat[:16] * 300.0 / gmag.flat[:16]
    assert np.all(np.diff(per_gradient) <= 1e-3) and per_gradient[0] > 0.5 > per_gradient[-1]


def test_window_knobs_move_and_widen_tissue_ramps():
    cls = RegionBoundaries((Tissue(100, 0.0), Tissue(300, 1.0)), window=(200, 200))
    moved = cls.with_window(500, 200)
    assert [t.value for t in moved.tissues] == [400, 600]
    wide = cls.with_window(200, 400)
    assert [t.value for t in wide.tissues] == [0, 400]
    # opacity at the window centre is unchanged by width; moving the level moves it
    f = np.array([200.0])
    a = lambda c: classify.opacity_function(c, 1.0)(f, np.array([1.0]))[0]  # noqa: E731
    assert a(cls) == pytest.approx(0.5) and a(wide) == pytest.approx(0.5)
    assert a(moved) == 0.0


def test_isovalue_window_scales_thickness():
    cls = IsovalueContours((Isosurface(10, 1.0, 2.0), Isosurface(20, 1.0, 2.0)))
    assert cls.window == (15.0, 10.0)
    w = cls.with_window(115, 20)
    assert [s.value for s in w.surfaces] == [105, 125]
    assert [s.thickness for s in w.surfaces] == [4.0, 4.0]


# ---------------------------------------------------------------- eq. 2.1
def _shade_one(gradient, light_dir, halfway, ka=0.2, kd=0.6, ks=0.3, n=10.0, base=0.5, ambient=1.0):
    data = np.zeros((1, 1, 1), np.float32)
    grad = np.array(gradient, np.float32).reshape(1, 1, 1, 3)
    lut = np.full((2, 1), base, np.float32)
    normals = np.empty((1, 3), np.float32)
    base_col = np.empty((1, 1), np.float32)
    surface_attributes_kernel(data, grad, np.array([0], np.int64), lut, 0.0, 1.0, normals, base_col)
    out = np.zeros((3, 3, 3, 1), np.float32)
    shade_kernel(normals, base_col, np.array([13], np.int64),
                 np.array([light_dir], float), np.ones((1, 3)), np.array([halfway], float),
                 np.full(3, ambient), ka, kd, ks, n, int(n) if float(n).is_integer() else 0, out)
    return float(out[1, 1, 1, 0])


def test_phong_at_a_hand_point():
    # N = z; L at 60 degrees from N; H at 30 degrees
    L = [np.sin(np.pi / 3), 0, np.cos(np.pi / 3)]
    H = [np.sin(np.pi / 6), 0, np.cos(np.pi / 6)]
    got = _shade_one([0, 0, 5.0], L, H)
    expected = 0.2 * 0.5 + 0.6 * 0.5 * 0.5 + 0.3 * np.cos(np.pi / 6) ** 10
    assert got == pytest.approx(expected, abs=1e-6)


def test_phong_non_integer_exponent_path():
    H = [np.sin(np.pi / 6), 0, np.cos(np.pi / 6)]
    got = _shade_one([0, 0, 1.0], [0, 0, 1.0], H, n=7.5)
    assert got == pytest.approx(0.2 * 0.5 + 0.6 * 0.5 + 0.3 * np.cos(np.pi / 6) ** 7.5, abs=1e-6)


def test_two_sided_lighting_and_zero_gradient():
    L = [0.0, 0.0, 1.0]
    front = _shade_one([0, 0, 1.0], L, L)
    back = _shade_one([0, 0, -1.0], L, L)
    assert front == back  # |N·L|: the gradient's sign does not matter
    flat = _shade_one([0, 0, 0.0], L, L)
    assert flat == pytest.approx(0.2 * 0.5)  # ambient only, no NaN


def test_shaded_color_clamped_to_one():
    assert _shade_one([0, 0, 1.0], [0, 0, 1.0], [0, 0, 1.0], ka=1, kd=1, ks=1, base=1.0) == 1.0


def test_support_voxels_cover_every_corner_of_non_empty_cells():
    a = np.zeros((5, 5, 5), np.float32)
    a[2, 2, 2] = 0.5
    v = support_voxels(a)
    flat, padded, mask = v.flat, v.padded, v.mask
    assert len(flat) == 27 and mask.sum() == 27 and mask[1:4, 1:4, 1:4].all()
    k, j, i = np.unravel_index(flat, a.shape)
    assert set(k) == {1, 2, 3}
    np.testing.assert_array_equal(padded, ((k + 1) * 7 + j + 1) * 7 + i + 1)
    # the separable dilation equals the 26-neighbourhood test on random data
    from volrend._kernels.voxel import support_mask_kernel
    rng = np.random.default_rng(5)
    b = (rng.random((7, 9, 11)) > 0.95).astype(np.float32)
    ref = np.empty(b.shape, np.uint8)
    support_mask_kernel(b, ref)
    np.testing.assert_array_equal(support_voxels(b).mask, ref)


def test_light_following_camera_points_toward_viewer():
    from volrend.camera import Camera
    cam = Camera(position=(0, -10, 0), focal_point=(0, 0, 0), view_up=(0, 0, 1))
    d = Light(direction=(0, 0, 1)).world_direction(cam)
    np.testing.assert_allclose(d, [0, -1, 0], atol=1e-12)
    d = Light(direction=(1, 0, 0)).world_direction(cam)
    np.testing.assert_allclose(np.cross([0, 1, 0], [0, 0, 1]), d, atol=1e-12)
    assert Shading(specular=0, lights=(Light(follow_camera=False),)).view_dependent is False
