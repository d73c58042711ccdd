"""Shading from the lighting table of normals (eq. 2.1): the one-light-color path."""

import numpy as np
import pytest

from volrend._kernels.voxel import lighting_table_kernel, shade_table_kernel, shade_table_one_color_kernel
from volrend import Renderer
from volrend.stages.shading import NORMAL_TABLE_RES
from volrend.scene import Light, RegionBoundaries, Scene, Shading, Tissue
from volrend.camera import orbit_camera

from phantoms import sphere_phantom

RES = NORMAL_TABLE_RES
ROWS = RES * RES + 1


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _both(color, n_lights, seed=0, m=700):
    rng = np.random.default_rng(seed)
    dirs = _unit(rng, n_lights)
    halfways = _unit(rng, n_lights)
    lcol = np.tile(np.asarray(color, np.float64), (n_lights, 1))
    kd, ks, n_spec = 0.7, 0.4, 12.0
    table_d = np.empty((ROWS, 3), np.float32)
    table_s = np.empty_like(table_d)
    lighting_table_kernel(RES, dirs, lcol, halfways, kd, ks, n_spec, 12, table_d, table_s)
    mono_d = np.empty((ROWS, 1), np.float32)
    mono_s = np.empty_like(mono_d)
    lighting_table_kernel(RES, dirs, np.ones_like(lcol), halfways, kd, ks, n_spec, 12, mono_d, mono_s)
    pair = np.ascontiguousarray(np.concatenate([mono_d, mono_s], axis=1))
    shape = (10, 12, 14)
    voxels = np.sort(rng.choice(int(np.prod(shape)), size=m, replace=False)).astype(np.int64)
    codes = rng.integers(0, ROWS, size=m).astype(np.uint32)
    base = rng.uniform(0, 1, size=(m, 3)).astype(np.float32)
    ambient = np.array([0.2, 0.15, 0.1])
    per_channel = np.full((*shape, 3), -1.0, np.float32)
    one_color = per_channel.copy()
    shade_table_kernel(codes, base, voxels, ambient, table_d, table_s, per_channel)
    shade_table_one_color_kernel(codes, base, voxels, ambient, lcol[0], pair, one_color)
    return per_channel, one_color, voxels


@pytest.mark.parametrize("n_lights", [1, 3])
def test_white_lights_shade_bit_for_bit_as_the_per_channel_tables(n_lights):
    per_channel, one_color, voxels = _both((1.0, 1.0, 1.0), n_lights)
    np.testing.assert_array_equal(one_color, per_channel)
    flat = one_color.reshape(-1, 3)
    untouched = np.setdiff1d(np.arange(flat.shape[0]), voxels)
    assert np.all(flat[untouched] == -1.0) and np.all(flat[voxels] >= 0.0)  # only the listed voxels written


@pytest.mark.parametrize("n_lights", [1, 2])
def test_one_colored_light_scales_the_white_sums_per_channel(n_lights):
    per_channel, one_color, voxels = _both((0.9, 0.5, 0.25), n_lights, seed=3)
    flat_a = per_channel.reshape(-1, 3)[voxels]
    flat_b = one_color.reshape(-1, 3)[voxels]
    np.testing.assert_allclose(flat_b, flat_a, rtol=0, atol=2e-6)
    white, _, _ = _both((1.0, 1.0, 1.0), n_lights, seed=3)
    assert np.abs(white.reshape(-1, 3)[voxels] - flat_b).max() > 0.01  # the color is applied


def test_renderer_uses_the_one_color_table_and_gets_the_per_channel_colors(monkeypatch):
    # two lights of one warm color: the renderer takes the (d, s) table; forcing the
    # per-channel tables instead must give the same color volume to float32 rounding
    vol = sphere_phantom(20)
    warm = (1.0, 0.8, 0.6)
    sh = Shading(ambient=0.2, diffuse=0.7, specular=0.3, specular_power=10,
                 lights=(Light(direction=(0.3, 0.4, 1.0), color=warm), Light(direction=(-1.0, 0.2, 0.5), color=warm)))
    cls = RegionBoundaries((Tissue(0, 0.0, 0.8), Tissue(100, 0.8, (1.0, 0.6, 0.4))), gradient_scale=60.0)
    scene = Scene(cls, orbit_camera(vol, azimuth=30, elevation=20), shading=sh, image_size=(24, 24))
    calls = []
    real = shade_table_one_color_kernel

    def spy(*args):
        calls.append(1)
        return real(*args)

    monkeypatch.setattr("volrend.stages.shading.shade_table_one_color_kernel", spy)
    r = Renderer(vol)
    fast = r.render(scene)
    r.prepare(scene)
    color_fast = r.stage_result("color").copy()
    assert calls
    import volrend.stages.shading as shading_stages

    orig = shading_stages.lighting_tables

    def per_channel_only(sh_, light_dirs, lcol, halfways, nc, strengths):
        lcol = lcol.copy()
        lcol[1] = np.nextafter(lcol[1], 2.0)  # no longer one color: the per-channel path
        return orig(sh_, light_dirs, lcol, halfways, nc, strengths)

    monkeypatch.setattr(shading_stages, "lighting_tables", per_channel_only)
    r2 = Renderer(vol)
    slow = r2.render(scene)
    r2.prepare(scene)
    np.testing.assert_allclose(r2.stage_result("color"), color_fast, rtol=0, atol=1e-5)
    np.testing.assert_allclose(slow.rgba, fast.rgba, rtol=0, atol=1e-5)


def _table_reference(res, dirs, lcol, halfways, kd, ks, n):
    """eq. 2.1's sums at the centre normal of each octahedral cell, in NumPy."""
    g = 2.0 * np.arange(res) / (res - 1) - 1.0
    y, x = np.meshgrid(g, g, indexing="ij")
    z = 1.0 - np.abs(x) - np.abs(y)
    fold = z < 0
    xf = np.where(fold, (1.0 - np.abs(y)) * np.where(x >= 0, 1.0, -1.0), x)
    yf = np.where(fold, (1.0 - np.abs(x)) * np.where(y >= 0, 1.0, -1.0), y)
    nrm = np.stack([xf, yf, z], axis=-1).reshape(-1, 3)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    d = kd * np.abs(nrm @ dirs.T) @ lcol  # (rows, 3)
    s = ks * np.abs(nrm @ halfways.T) ** n @ lcol
    return d, s


@pytest.mark.parametrize("n_lights, n_spec, n_int, nc", [(1, 20.0, 20, 3), (2, 7.5, 0, 3), (3, 13.0, 13, 1),
                                                       (1, 1.0, 1, 1)])
def test_lighting_table_is_eq_2_1_at_each_cell_centre_normal(n_lights, n_spec, n_int, nc):
    rng = np.random.default_rng(n_lights)
    dirs, halfways = _unit(rng, n_lights), _unit(rng, n_lights)
    lcol = rng.uniform(0.2, 1.0, size=(n_lights, 3))
    res = 64
    d = np.empty((res * res + 1, nc), np.float32)
    s = np.empty_like(d)
    lighting_table_kernel(res, dirs, lcol, halfways, 0.6, 0.5, n_spec, n_int, d, s)
    d_ref, s_ref = _table_reference(res, dirs, lcol, halfways, 0.6, 0.5, n_spec)
    np.testing.assert_allclose(d[:-1], d_ref[:, :nc], rtol=2e-6, atol=1e-7)
    np.testing.assert_allclose(s[:-1], s_ref[:, :nc], rtol=2e-5, atol=1e-7)
    assert np.all(d[-1] == 0) and np.all(s[-1] == 0)  # the zero-normal row


def test_one_tissue_color_shades_bit_for_bit_without_per_voxel_colors():
    rng = np.random.default_rng(7)
    m, shape = 900, (9, 11, 13)
    voxels = np.sort(rng.choice(int(np.prod(shape)), size=m, replace=False)).astype(np.int64)
    codes = rng.integers(0, ROWS, size=m).astype(np.uint32)
    table = rng.uniform(0, 1, size=(ROWS, 2)).astype(np.float32)
    color = np.array([[0.95, 0.92, 0.84]], np.float32)
    ambient, light = np.array([0.2, 0.2, 0.2]), np.array([1.0, 0.9, 0.8])
    full = np.full((*shape, 3), -1.0, np.float32)
    uniform = full.copy()
    shade_table_one_color_kernel(codes, np.tile(color, (m, 1)), voxels, ambient, light, table, full)
    shade_table_one_color_kernel(codes, color, voxels, ambient, light, table, uniform)  # one row for all
    np.testing.assert_array_equal(uniform, full)
    assert np.count_nonzero(uniform.reshape(-1, 3)[:, 0] >= 0) == m


@pytest.mark.parametrize("two_colors", [False, True])
def test_renderer_skips_per_voxel_colors_only_for_one_tissue_color(two_colors, monkeypatch):
    import volrend.stages.shading as R

    vol = sphere_phantom(20)
    second = (1.0, 0.6, 0.4) if two_colors else (0.95, 0.92, 0.84)
    cls = RegionBoundaries((Tissue(0, 0.0, (0.95, 0.92, 0.84)), Tissue(100, 0.8, second)), gradient_scale=60.0)
    scene = Scene(cls, orbit_camera(vol, azimuth=30, elevation=20), image_size=(24, 24))
    base_rows = []
    real = R.shade_table_one_color_kernel
    monkeypatch.setattr(R, "shade_table_one_color_kernel",
                        lambda codes, base, *rest: (base_rows.append(base.shape[0]), real(codes, base, *rest))[1])
    r = Renderer(vol)
    img = r.render(scene)
    color = r.stage_result("color").copy()
    assert base_rows and (base_rows[0] == 1) == (not two_colors)
    orig = R.shade_voxels

    def per_voxel_colors(*args):  # the same shading, reading every voxel's own color
        return orig(*args[:11])

    monkeypatch.setattr(R, "shade_voxels", per_voxel_colors)
    base_rows.clear()
    r2 = Renderer(vol)
    img2 = r2.render(scene)
    assert base_rows[0] > 1
    np.testing.assert_array_equal(r2.stage_result("color"), color)
    np.testing.assert_array_equal(img2.rgba, img.rgba)
