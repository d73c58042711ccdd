"""Ray casting: analytic slabs, compositing, and the pyramid path against brute force."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from volrend.camera import Camera, orbit_camera
from volrend.errors import SceneError
from volrend import Renderer
from volrend.stages.pyramid import Pyramid, build_pyramid, pyramid_levels
from volrend.scene import (Isosurface, IsovalueContours, RegionBoundaries, Sampling, Scene,
                           Shading, Tissue)
from volrend.volume import Volume

from phantoms import sphere_phantom

NO_LIGHT = Shading(ambient=1.0, diffuse=0.0, specular=0.0, lights=())


def _slab_scene(n, alpha_v, step, size=(4, 4)):
    """A constant volume n voxels deep along z: every voxel has opacity alpha_v.

    Zero gradient everywhere, f = fv: eq. 2.2's first branch gives α = αv.  The camera
    sits so that the first lattice sample falls half a step inside the front face,
    making exactly n / step samples fall inside.
    """
    vol = Volume(np.full((n, 3, 3), 7.0, np.float32))
    cls = IsovalueContours((Isosurface(7.0, alpha_v, 1.0, color=0.0),))
    front = -0.5  # cell box starts half a voxel before voxel 0
    distance = 10.0 * step + step / 2  # t of the first sample inside = 11 steps - half
    cam = Camera(position=(1.0, 1.0, front - distance), focal_point=(1.0, 1.0, 5.0), view_up=(0, 1, 0),
                 parallel_scale=0.5)
    scene = Scene(cls, cam, shading=NO_LIGHT, image_size=size, background=1.0,
                  sampling=Sampling(step=step, epsilon=0.0, method="brute"))
    return vol, scene


@pytest.mark.parametrize("step", [0.25, 0.5, 1.0, 2.0])
def test_homogeneous_slab_transmits_exp_minus_sigma_l(step):
    n, alpha_v = 8, 0.1
    sigma = -math.log(1 - alpha_v)  # optical density per voxel (eq. 2.8)
    vol, scene = _slab_scene(n, alpha_v, step)
    img = Renderer(vol).render(scene)
    transmittance = 1.0 - img.rgba[..., 3]
    np.testing.assert_allclose(transmittance, math.exp(-sigma * n), atol=1e-4)
    # black volume over a white background: the pixel shows the transmittance
    np.testing.assert_allclose(img.rgba[..., 0], math.exp(-sigma * n), atol=1e-4)
    assert np.all(img.counts[..., 0] == n / step)


def test_front_to_back_compositing_eq_2_11():
    # two voxels along the ray: α = 0.5 (color 1) in front of α = 0.5 (color 0.2)
    data = np.zeros((2, 1, 1), np.float32)
    data[0] = 1.0
    data[1] = 2.0
    vol = Volume(data)
    cls = IsovalueContours((Isosurface(1.0, 0.5, 1e-6, color=1.0), Isosurface(2.0, 0.5, 1e-6, color=0.2)))
    cam = Camera(position=(0, 0, -10.0), focal_point=(0, 0, 0), view_up=(0, 1, 0), parallel_scale=0.1)
    # step 1 from t = 0: samples at z index -0.5 + 0.5... -> place them on the voxel centres
    cam = Camera(position=(0, 0, -10.0), focal_point=(0, 0, 0), view_up=(0, 1, 0), parallel_scale=0.1)
    scene = Scene(cls, cam, shading=NO_LIGHT, image_size=(1, 1), background=0.0,
                  sampling=Sampling(step=1.0, epsilon=0.0, method="brute"))
    img = Renderer(vol).render(scene)
    # samples at z = 0 and z = 1 exactly (t = 10, 11): Ĉ = 1*0.5 + 0.2*0.5*(1-0.5); α = 0.75
    assert img.counts[0, 0, 0] == 2
    assert img.rgba[0, 0, 3] == pytest.approx(0.75, abs=1e-6)
    assert img.rgba[0, 0, 0] == pytest.approx(0.5 + 0.2 * 0.5 * 0.5, abs=1e-6)
    assert img.depth[0, 0] == pytest.approx(10.0, abs=1e-5)


def test_background_and_empty_rays():
    vol = sphere_phantom(16)
    cls = IsovalueContours((Isosurface(50.0, 1.0, 1.0),))
    cam = orbit_camera(vol).zoom(0.25)  # the volume fills the middle only
    img = Renderer(vol).render(Scene(cls, cam, image_size=(32, 32), background=(0.2, 0.4, 0.6)))
    np.testing.assert_allclose(img.rgba[0, 0], [0.2, 0.4, 0.6, 0.0], atol=1e-7)
    assert np.isinf(img.depth[0, 0])
    assert img.rgba[16, 16, 3] > 0.5 and np.isfinite(img.depth[16, 16])


def test_opaque_sphere_depth_matches_geometry():
    vol = sphere_phantom(40, radius=0.3)
    cls = IsovalueContours((Isosurface(50.0, 1.0, 0.5),))
    cam = orbit_camera(vol)
    img = Renderer(vol).render(Scene(cls, cam, image_size=(33, 33),
                                     sampling=Sampling(step=0.25, epsilon=0.0)))
    # centre ray meets the f = 50 surface at distance - radius (0.3 of the box side 39).
    # The first α > 0 sample lies in the transition zone in front of it: |f - fv| <= r|∇f|
    # reaches about 0.5 voxel out here, plus up to one step (0.25) of lattice offset.
    expected = cam.distance - 0.3 * 39
    assert expected - 0.8 <= img.depth[16, 16] <= expected + 1e-3


def test_perspective_sees_more_than_orthographic_near_the_eye():
    vol = sphere_phantom(24)
    cls = IsovalueContours((Isosurface(50.0, 1.0, 1.0),))
    r = Renderer(vol)
    ortho = r.render(Scene(cls, orbit_camera(vol), image_size=(48, 48)))
    persp = r.render(Scene(cls, orbit_camera(vol, perspective=True, view_angle=60), image_size=(48, 48)))
    cover_o = (ortho.rgba[..., 3] > 0.5).mean()
    cover_p = (persp.rgba[..., 3] > 0.5).mean()
    assert cover_o > 0.05 and cover_p > 0.05
    # the sphere's silhouette is centred in both
    for img in (ortho, persp):
        m = img.rgba[..., 3] > 0.5
        ys, xs = np.nonzero(m)
        assert abs(ys.mean() - 23.5) < 1.0 and abs(xs.mean() - 23.5) < 1.0


def test_anisotropic_spacing_keeps_world_shape():
    # a ball in world space sampled on anisotropic voxels still projects as a disc
    n = (12, 36, 36)
    zz, yy, xx = np.meshgrid(np.arange(n[0]) * 3.0, np.arange(n[1]) * 1.0, np.arange(n[2]) * 1.0, indexing="ij")
    c = np.array([33 / 2, 35 / 2, 35 / 2])
    r = np.sqrt((zz - c[0]) ** 2 + (yy - c[1]) ** 2 + (xx - c[2]) ** 2)
    vol = Volume((100.0 / (1 + np.exp((r - 12.0) * 2))).astype(np.float32), spacing=(1.0, 1.0, 3.0))
    cls = IsovalueContours((Isosurface(50.0, 1.0, 1.0),))
    # look along x: the image plane holds y and z, which would be squashed without spacing
    cam = orbit_camera(vol, view_direction=(1, 0, 0))
    img = Renderer(vol).render(Scene(cls, cam, image_size=(64, 64)))
    m = img.rgba[..., 3] > 0.5
    ys, xs = np.nonzero(m)
    height, width = ys.max() - ys.min(), xs.max() - xs.min()
    assert abs(height - width) <= 2


def test_pyramid_levels_are_or_of_children():
    rng = np.random.default_rng(0)
    a = (rng.random((5, 7, 9)) > 0.97).astype(np.float32)
    levels = pyramid_levels(build_pyramid(a), a.shape)
    assert levels[0].shape == (6, 8, 10)
    assert levels[-1].shape == (1, 1, 1)
    # eq. 3.1a: cell c has corners c-1 and c (clamped)
    pad = np.pad(a > 0, 1, mode="edge")
    for cz in range(6):
        for cy in range(8):
            for cx in range(10):
                assert levels[0][cz, cy, cx] == pad[cz:cz + 2, cy:cy + 2, cx:cx + 2].any()
    for m in range(1, len(levels)):
        prev, cur = levels[m - 1], levels[m]
        padded = np.zeros(tuple(2 * d for d in cur.shape), np.uint8)
        padded[:prev.shape[0], :prev.shape[1], :prev.shape[2]] = prev
        expect = padded.reshape(cur.shape[0], 2, cur.shape[1], 2, cur.shape[2], 2).max(axis=(1, 3, 5))
        np.testing.assert_array_equal(cur, expect)  # eq. 3.1b


@pytest.mark.parametrize("shape", [(1, 5, 5), (2, 3, 17), (9, 9, 9), (16, 16, 16), (17, 13, 31), (3, 1, 1)])
def test_pyramid_level0_and_bricks_match_their_definitions(shape):
    # level 0 from its x pass and row ORs, and every level's 4x4x4 bricks, against
    # eq. 3.1a and the brick layout written out in NumPy, on odd and flat shapes
    a = (np.random.default_rng(sum(shape)).random(shape) > 0.9).astype(np.float32)
    a.flat[a.size // 2] = 0.5
    p = build_pyramid(a)
    flat, bricks, offs, levels = p.flat, p.bricks, p.offsets, p.levels
    nz, ny, nx = shape
    pad = np.pad(a > 0, 1, mode="edge")
    ref = np.zeros((nz + 1, ny + 1, nx + 1), bool)
    for dz in range(2):
        for dy in range(2):
            for dx in range(2):
                ref |= pad[dz:dz + nz + 1, dy:dy + ny + 1, dx:dx + nx + 1]
    np.testing.assert_array_equal(levels[0], ref)
    for m, lvl in enumerate(levels):
        b = bricks[m]
        grid = np.zeros(tuple(4 * int(k) for k in b), np.uint8)
        grid[:lvl.shape[0], :lvl.shape[1], :lvl.shape[2]] = lvl
        want = grid.reshape(b[0], 4, b[1], 4, b[2], 4).transpose(0, 2, 4, 1, 3, 5).ravel()
        np.testing.assert_array_equal(flat[offs[m]:offs[m] + int(b.prod()) * 64], want)
    assert ref.any()


def _random_phantom(seed, shape):
    rng = np.random.default_rng(seed)
    data = np.zeros(shape, np.float32)
    for _ in range(3):
        c = [rng.uniform(0, s - 1) for s in shape]
        rad = rng.uniform(0.5, max(1.0, max(shape) / 3))
        zz, yy, xx = np.meshgrid(*[np.arange(s) for s in shape], indexing="ij")
        d = np.sqrt((zz - c[0]) ** 2 + (yy - c[1]) ** 2 + (xx - c[2]) ** 2)
        data += (100.0 * (d < rad)).astype(np.float32)
    return data


SIZES = st.sampled_from([(1, 9, 9), (9, 1, 9), (8, 8, 8), (9, 9, 9), (16, 16, 16), (17, 13, 7), (5, 11, 3)])


@given(seed=st.integers(0, 10_000), shape=SIZES, az=st.floats(-180, 180), el=st.floats(-89, 89),
       persp=st.booleans(), step=st.sampled_from([0.3, 0.5, 1.0, 1.7]),
       spacing=st.sampled_from([(1, 1, 1), (1, 1, 3.5), (0.5, 2, 1), (1, 1, 20)]))
def test_pyramid_equals_brute_force_when_epsilon_is_zero(seed, shape, az, el, persp, step, spacing):
    vol = Volume(_random_phantom(seed, shape), spacing=spacing)
    cls = RegionBoundaries((Tissue(0, 0.0, 0.8), Tissue(50, 0.6, (1, 0.5, 0.2)), Tissue(100, 0.9, 1.0)),
                           gradient_scale=60.0)
    cam = orbit_camera(vol, azimuth=az, elevation=el, perspective=persp, zoom=1.3)
    scene = Scene(cls, cam, image_size=(24, 20), sampling=Sampling(step=step, epsilon=0.0, method="brute"))
    r = Renderer(vol)
    brute = r.render(scene)
    fast = r.render(scene.replace(sampling=Sampling(step=step, epsilon=0.0, method="pyramid")))
    assert np.max(np.abs(brute.rgba - fast.rgba)) <= 1e-5
    assert np.array_equal(np.isinf(brute.depth), np.isinf(fast.depth))
    hit = np.isfinite(brute.depth)  # per-pixel ray bounds never start a ray past its first α > 0 sample
    np.testing.assert_array_equal(brute.depth[hit], fast.depth[hit])
    assert fast.stats["samples"] <= brute.stats["samples"]
    assert fast.stats["samples_nonzero"] == brute.stats["samples_nonzero"]
    # brute force decides samples in level-0 cells marked empty from that byte: the same
    # image, depths and counts as reading the eight opacities of every sample
    _assert_level0_test_is_exact(r, scene)


def _with_and_without_level0(r, scene):
    """Every pixel cast with the unbricked level 0 of the pyramid, and without it
    (no level-0 byte tests, no walks): (rgba, depth, counts) twice."""
    w, h = scene.image_size
    pixels = np.arange(w * h, dtype=np.int64)
    prepared = r.prepare(scene)
    with_test = r.cast(scene, pixels, prepared=prepared)
    p = prepared.inputs.pyramid
    inputs = dataclasses.replace(prepared.inputs, pyramid=Pyramid(p.flat, p.bricks, p.offsets,
                                                                  (np.zeros((0, 0, 0), np.uint8),)))
    without = dataclasses.replace(prepared, inputs=inputs)
    return with_test, r.cast(scene, pixels, prepared=without)


def _assert_level0_test_is_exact(r, scene):
    with_test, plain = _with_and_without_level0(r, scene)
    for a, b in zip(with_test, plain):  # every sample still drawn and counted
        np.testing.assert_array_equal(a, b)
    return with_test


@pytest.fixture(scope="module")
def ct_renderer(ct_volume):
    """One renderer of the bundled CT for this module: its gradients and pyramid are computed once."""
    return Renderer(ct_volume)


@pytest.mark.parametrize("interpolation", ["trilinear", "nearest"])
def test_brute_force_level0_test_is_exact_on_the_ct(ct_renderer, interpolation):
    from volrend.registry import get_preset

    vol = ct_renderer.source
    p = get_preset("ct-skin-bone")
    scene = Scene(p.classification, orbit_camera(vol, azimuth=40, elevation=15), shading=p.shading,
                  image_size=(48, 40), sampling=Sampling(method="brute", epsilon=0.0, interpolation=interpolation))
    rgba, _, counts = _assert_level0_test_is_exact(ct_renderer, scene)
    assert counts[:, 1].sum() > 0 and counts[:, 0].sum() > 2 * counts[:, 1].sum()  # many empty samples
    assert rgba[:, 3].max() > 0.9


@pytest.mark.parametrize("preset, eps, interpolation", [("ct-bone", 0.05, "trilinear"),
                                                        ("ct-skin-bone", 0.0, "trilinear"),
                                                        ("ct-skin-bone", 0.0, "nearest")])
def test_enumeration_level0_walks_pass_over_only_transparent_samples_on_the_ct(ct_renderer, preset, eps,
                                                                               interpolation):
    # hierarchical enumeration walks level 0 past samples of α = 0 (after such a sample,
    # and instead of exiting an empty 4x4x4 cell in an occupied parent): the image,
    # depths and samples with α > 0 are those of the walk-free traversal, with fewer
    # samples drawn
    from volrend.registry import get_preset

    r = ct_renderer
    vol = r.source
    p = get_preset(preset)
    scene = Scene(p.classification, orbit_camera(vol, azimuth=70, elevation=-20), shading=p.shading,
                  image_size=(64, 56), sampling=Sampling(method="pyramid", epsilon=eps, interpolation=interpolation))
    walked, plain = _with_and_without_level0(r, scene)
    np.testing.assert_array_equal(walked[0], plain[0])
    np.testing.assert_array_equal(walked[1], plain[1])
    np.testing.assert_array_equal(walked[2][:, 1], plain[2][:, 1])
    assert np.all(walked[2][:, 0] <= plain[2][:, 0])
    assert walked[2][:, 0].sum() < 0.9 * plain[2][:, 0].sum()  # the walks do pass over samples
    assert walked[0][:, 3].max() > 0.9
    if eps == 0.0:  # and with ε = 0 the image is still brute force's
        w, h = scene.image_size
        brute = r.cast(scene.replace(sampling=Sampling(method="brute", epsilon=0.0, interpolation=interpolation)),
                       np.arange(w * h, dtype=np.int64))
        assert np.max(np.abs(brute[0] - walked[0])) <= 1e-5
        np.testing.assert_array_equal(brute[2][:, 1], walked[2][:, 1])


@given(seed=st.integers(0, 10_000), eps=st.sampled_from([0.01, 0.05, 0.2]), az=st.floats(-180, 180))
def test_termination_error_bounded_by_epsilon(seed, eps, az):
    vol = Volume(_random_phantom(seed, (12, 12, 12)))
    cls = RegionBoundaries((Tissue(0, 0.0), Tissue(50, 0.9, (0.3, 0.9, 0.6)), Tissue(100, 1.0, 1.0)),
                           gradient_scale=30.0)
    scene = Scene(cls, orbit_camera(vol, azimuth=az), image_size=(16, 16), background=(0.5, 0.5, 0.5),
                  sampling=Sampling(epsilon=0.0, method="brute"))
    r = Renderer(vol)
    ref = r.render(scene)
    fast = r.render(scene.replace(sampling=Sampling(epsilon=eps, method="pyramid")))
    # what termination drops is at most (1 - α) <= ε times the largest color (1 here)
    assert np.max(np.abs(ref.rgba[..., :3] - fast.rgba[..., :3])) <= eps + 1e-6
    assert np.all(fast.rgba[..., 3] <= ref.rgba[..., 3] + 1e-6)


def test_cast_subset_equals_full_frame():
    vol = sphere_phantom(16)
    cls = IsovalueContours((Isosurface(50.0, 0.7, 1.0),))
    scene = Scene(cls, orbit_camera(vol, azimuth=20), image_size=(20, 16))
    r = Renderer(vol)
    full = r.render(scene)
    pix = np.array([0, 5, 170, 319, 161], np.int64)
    rgba, depth, counts = r.cast(scene, pix)
    np.testing.assert_array_equal(rgba, full.rgba.reshape(-1, 4)[pix])
    np.testing.assert_array_equal(counts, full.counts.reshape(-1, 3)[pix])


def test_cast_into_writes_each_ray_at_its_pixel_only():
    vol = sphere_phantom(16)
    cls = IsovalueContours((Isosurface(50.0, 0.7, 1.0),))
    scene = Scene(cls, orbit_camera(vol, azimuth=35), image_size=(20, 16))
    r = Renderer(vol)
    full = r.render(scene)
    pix = np.array([319, 0, 170, 5, 161, 77], np.int64)
    rgba = np.full((320, 4), -7.0, np.float32)
    depth = np.full(320, -7.0, np.float32)
    counts = np.full((320, 3), -7, np.int32)
    r.cast_into(scene, pix, rgba, depth, counts)
    np.testing.assert_array_equal(rgba[pix], full.rgba.reshape(-1, 4)[pix])
    np.testing.assert_array_equal(depth[pix], full.depth.reshape(-1)[pix])
    np.testing.assert_array_equal(counts[pix], full.counts.reshape(-1, 3)[pix])
    rest = np.setdiff1d(np.arange(320), pix)
    assert np.all(rgba[rest] == -7.0) and np.all(depth[rest] == -7.0) and np.all(counts[rest] == -7)
    with pytest.raises(SceneError, match="rgba must be"):
        r.cast_into(scene, pix, rgba[:100], depth, counts)
    with pytest.raises(SceneError, match="pixel indices"):
        r.cast_into(scene, np.array([320]), rgba, depth, counts)


def test_frames_reuse_output_buffers_only_when_no_image_holds_them():
    vol = sphere_phantom(16)
    cls = IsovalueContours((Isosurface(50.0, 0.7, 1.0),))
    a = Scene(cls, orbit_camera(vol, azimuth=10), image_size=(24, 24))
    b = a.replace(camera=orbit_camera(vol, azimuth=80))
    r = Renderer(vol)
    first = r.render(a)
    kept = first.rgba.copy()
    second = r.render(b)  # ``first`` is alive: its buffers must not be written
    assert not np.shares_memory(first.rgba, second.rgba)
    np.testing.assert_array_equal(first.rgba, kept)
    base = id(second.rgba.base)  # (an id: holding the array itself would keep it in use)
    del second
    third = r.render(a)   # nothing refers to the second frame's buffers any more: reused
    assert id(third.rgba.base) == base
    np.testing.assert_array_equal(third.rgba, kept)


def test_image_buffer_pool_reuses_free_sets_and_keeps_few_spares():
    from volrend.image import ImageBuffers

    pool = ImageBuffers(spare=2)
    held = [pool.take(10) for _ in range(5)]        # all in use: five distinct sets
    assert len({id(b[0]) for b in held}) == 5
    ids = [id(b[0]) for b in held]
    del held                                        # all free now
    again = pool.take(10)
    assert id(again[0]) in ids                      # a free set is handed out again ...
    assert len(pool._sets) <= 1 + 2                 # ... and at most two free ones are kept
    other = pool.take(7)                            # another size: never a set of the wrong size
    assert other[0].shape == (7, 4) and other[2].shape == (7, 3)


@given(n=st.integers(0, 300), k=st.integers(1, 4), seed=st.integers(0, 1000))
def test_column_sums_kernel_matches_numpy(n, k, seed):
    from volrend._kernels.support import column_sums_kernel

    c = np.random.default_rng(seed).integers(-1000, 1000, (n, k)).astype(np.int32)
    out = np.empty(k, np.int64)
    column_sums_kernel(c, out)
    np.testing.assert_array_equal(out, c.sum(axis=0, dtype=np.int64))


def test_depth_cue_darkens_the_far_side():
    vol = Volume(np.full((20, 4, 4), 5.0, np.float32))
    cls = IsovalueContours((Isosurface(5.0, 0.05, 1.0),))
    cam = Camera(position=(1.5, 1.5, -30), focal_point=(1.5, 1.5, 0), view_up=(0, 1, 0), parallel_scale=1)
    base = Scene(cls, cam, shading=NO_LIGHT, image_size=(2, 2), sampling=Sampling(epsilon=0.0))
    r = Renderer(vol)
    plain = r.render(base).rgba[0, 0, 0]
    cued = r.render(base.replace(shading=Shading(ambient=1.0, diffuse=0, specular=0, lights=(),
                                                 depth_cue=(1.0, 1.0)))).rgba[0, 0, 0]
    assert 0.5 * plain < cued < plain
    # camera moves do not recompute colors when nothing is view dependent
    st_ = r.render(base.replace(camera=cam.azimuth(10))).stats["stages"]
    assert st_["color"] == "reused"


def test_pixel_order_is_a_permutation_in_8x8_tiles():
    for w, h in [(512, 512), (37, 23), (1, 1), (200, 3)]:
        order = Renderer(sphere_phantom(4)).pixel_order(w, h)
        assert np.array_equal(np.sort(order), np.arange(w * h))
    order = Renderer(sphere_phantom(4)).pixel_order(64, 64)
    y, x = np.divmod(order, 64)
    tiles = (y // 8) * 8 + x // 8
    assert np.array_equal(tiles, np.repeat(np.arange(64), 64))  # tile by tile, row by row


@pytest.mark.parametrize("method, eps", [("pyramid", 0.05), ("brute", 0.0)])
def test_every_ray_is_cast_once_whatever_the_work_items_and_threads(method, eps):
    # the kernel's threads take work items from a shared counter: any item size and
    # thread count must give the same outputs, every ray written (outputs start as NaN)
    import numba

    from volrend._kernels.raycast import cast_rays_kernel
    from volrend.rays.composite import work_block

    vol = Volume(_random_phantom(3, (20, 18, 22)))
    cls = RegionBoundaries((Tissue(0, 0.0), Tissue(50, 0.6, (0.3, 0.9, 0.6)), Tissue(100, 1.0, 1.0)),
                           gradient_scale=30.0)
    scene = Scene(cls, orbit_camera(vol, azimuth=33, elevation=12), image_size=(45, 37),
                  sampling=Sampling(epsilon=eps, method=method))
    r = Renderer(vol)
    ref = r.render(scene)
    a = r.prepare(scene).inputs
    p = a.pyramid
    n = 45 * 37
    pixels = r.pixel_order(45, 37)
    assert work_block(n) >= 1 and work_block(10 ** 7) > work_block(n)
    threads = numba.get_num_threads()
    try:
        for nt in sorted({1, threads}):
            numba.set_num_threads(nt)
            for block in (1, 7, 64, 5000):
                rgba = np.full((n, 4), np.nan, np.float32)
                depth = np.full(n, np.nan, np.float32)
                counts = np.full((n, 3), -1, np.int32)
                cast_rays_kernel(a.alpha, a.color, p.flat, p.bricks, p.offsets, a.use_pyramid, p.levels[0],
                                 a.bounds.near, a.bounds.far, a.camera, a.world_to_index, a.width, a.height, pixels,
                                 a.step_world, a.step, a.epsilon, a.background, a.depth_cue, rgba, depth, counts,
                                 block, a.nearest, a.precision, True, 0.0)
                np.testing.assert_array_equal(rgba.reshape(ref.rgba.shape), ref.rgba)
                np.testing.assert_array_equal(depth.reshape(ref.depth.shape), ref.depth)
                np.testing.assert_array_equal(counts.reshape(ref.counts.shape), ref.counts)
    finally:
        numba.set_num_threads(threads)
    assert ref.rgba[..., 3].max() > 0.5 and ref.counts[..., 0].sum() > 0