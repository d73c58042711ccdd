"""Hard cases the thesis raises (ALGORITHMS.md, "Hard cases"), and others that break
ray casters: each gives finite colors and opacities in [0, 1], agrees with a float64
brute-force reference within a stated bound, or fails with a clear error.

Bounds used throughout (documented where used):

* ``AGREE = 2e-5``: the default path (pyramid, float32 interpolation and compositing)
  against brute force in float64 with ε = 0.  Both draw the same samples (the pyramid
  only skips empty cells, §3.2.1); the difference is float32 rounding, about 1e-7
  relative per lerp and per compositing step, over at most a few hundred samples.
* ``EXACT = 1e-6``: closed-form answers (slab transmittance, eq. 2.8 / 5.1) in float64.
"""


import functools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from volrend.camera import Camera, orbit_camera
from volrend.errors import VolumeError
from volrend import Renderer
from volrend.scene import (Isosurface, IsovalueContours, RegionBoundaries, Sampling, Scene, Shading,
                           Tissue)
from volrend.volume import Volume

AGREE = 2e-5
EXACT = 1e-6
NO_LIGHT = Shading(ambient=1.0, diffuse=0.0, specular=0.0, lights=())
TISSUES = RegionBoundaries((Tissue(0, 0.0, 0.8), Tissue(50, 0.7, (1.0, 0.6, 0.3)), Tissue(100, 1.0, 1.0)),
                           gradient_scale=40.0)


def check_finite(img):
    """Colors and opacity finite and in [0, 1]; depth finite or +inf, never NaN."""
    assert np.all(np.isfinite(img.rgba)), "non-finite color or opacity"
    assert img.rgba.min() >= 0.0 and img.rgba.max() <= 1.0
    assert not np.any(np.isnan(img.depth)) and np.all(img.depth[~np.isinf(img.depth)] >= -1e-3)


def agree_with_reference(renderer, scene, bound=AGREE, **sampling):
    """Render the scene on the default path (ε = 0) and as float64 brute force; compare."""
    smp = dict(step=scene.sampling.step, epsilon=0.0)
    smp.update(sampling)
    fast = renderer.render(scene.replace(sampling=Sampling(**smp)))
    ref = renderer.render(scene.replace(sampling=Sampling(method="brute", precision="float64",
                                                          **{k: v for k, v in smp.items() if k != "precision"})))
    check_finite(fast)
    check_finite(ref)
    assert np.max(np.abs(fast.rgba - ref.rgba)) <= bound
    return fast, ref


def ball(shape, radius=None, value=100.0, spacing=(1.0, 1.0, 1.0), sharp=1.5):
    nz, ny, nx = shape
    zz, yy, xx = np.meshgrid(np.arange(nz) * spacing[2], np.arange(ny) * spacing[1], np.arange(nx) * spacing[0],
                             indexing="ij")
    c = [(n - 1) * s / 2 for n, s in zip(shape, spacing[::-1])]
    r = np.sqrt((zz - c[0]) ** 2 + (yy - c[1]) ** 2 + (xx - c[2]) ** 2)
    radius = radius if radius is not None else 0.35 * max(n * s for n, s in zip(shape, spacing[::-1]))
    return Volume((value / (1 + np.exp((r - radius) * sharp))).astype(np.float32), spacing=spacing)


# --------------------------------------------------------------------------- zero gradients
def test_single_voxel_is_invisible_under_region_boundaries():
    # the thesis' adjacency caveat in its smallest form: one voxel of 100 in zeros has
    # |∇f| = 0 at itself and f = 0 (opacity 0) around it, so eq. 2.4 shows nothing
    data = np.zeros((9, 9, 9), np.float32)
    data[4, 4, 4] = 100.0
    vol = Volume(data)
    img = Renderer(vol).render(Scene(TISSUES, orbit_camera(vol, azimuth=30), image_size=(9, 9)))
    check_finite(img)
    assert img.stats["samples_nonzero"] == 0


def test_constant_volume_region_boundaries_is_empty():
    # |∇f| = 0 everywhere: eq. 2.4's gradient factor makes every opacity 0, so the image
    # is exactly the background and no sample has α > 0
    vol = Volume(np.full((9, 9, 9), 50.0, np.float32))
    r = Renderer(vol)
    img = r.render(Scene(TISSUES, orbit_camera(vol, azimuth=30, elevation=20), image_size=(12, 12),
                         background=(0.1, 0.2, 0.3)))
    check_finite(img)
    np.testing.assert_array_equal(img.rgba[..., :3], np.broadcast_to(np.float32([0.1, 0.2, 0.3]), (12, 12, 3)))
    assert img.stats["samples_nonzero"] == 0 and np.all(np.isinf(img.depth))


def test_constant_volume_isovalue_first_branch():
    # eq. 2.2, first branch: |∇f| = 0 and f = fv gives α = αv everywhere; no normal, so
    # ambient shading only (Shading doc).  Along a cube axis: transmittance (1 - αv)^n.
    n, av = 8, 0.2
    vol = Volume(np.full((n, n, n), 3.0, np.float32))
    cls = IsovalueContours((Isosurface(3.0, av, 1.0, color=1.0),))
    cam = Camera(position=(3.5, 3.5, -20.0), focal_point=(3.5, 3.5, 0.0), view_up=(0, 1, 0), parallel_scale=2.0)
    scene = Scene(cls, cam, image_size=(4, 4), sampling=Sampling(epsilon=0.0, step=1.0))
    r = Renderer(vol)
    fast, ref = agree_with_reference(r, scene)
    np.testing.assert_allclose(1.0 - ref.rgba[..., 3], (1 - av) ** n, atol=EXACT)
    # gray ambient-only color: ka * 1 per unit opacity (Phong without a normal)
    np.testing.assert_allclose(ref.rgba[..., 0], Shading().ambient * (1 - (1 - av) ** n), atol=1e-5)


# --------------------------------------------------------------------------- single voxels, thin slabs
@functools.lru_cache(maxsize=None)
def _bright_voxel_renderer() -> Renderer:
    """A renderer of one voxel of 100 at the centre of a 9³ block of zeros."""
    data = np.zeros((9, 9, 9), np.float32)
    data[4, 4, 4] = 100.0
    return Renderer(Volume(data))


@settings(max_examples=15)
@given(az=st.floats(-180, 180), el=st.floats(-85, 85), persp=st.booleans(), step=st.sampled_from([0.25, 1.0, 1.5]))
def test_single_bright_voxel(az, el, persp, step):
    r = _bright_voxel_renderer()  # shared by the examples: only the camera and step change
    vol = r.source
    # eq. 2.4 would hide it (zero gradient at the voxel, zero opacity at f = 0 around it);
    # eq. 2.2 with r = 2 gives its 6 face neighbours (f = 0, |∇f| = 50) α = αv / 2
    cls = IsovalueContours((Isosurface(50.0, 1.0, 2.0),))
    scene = Scene(cls, orbit_camera(vol, azimuth=az, elevation=el, perspective=persp, zoom=2.0),
                  image_size=(15, 15), sampling=Sampling(step=step))
    fast, _ = agree_with_reference(r, scene)
    assert fast.rgba[..., 3].max() > 0.1  # the voxel is seen from every direction


@pytest.mark.parametrize("shape", [(1, 16, 16), (16, 1, 16), (16, 16, 1), (1, 1, 16), (1, 1, 1)])
@pytest.mark.parametrize("view", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)])
def test_slabs_one_voxel_thick(shape, view):
    rng = np.random.default_rng(sum(shape))
    vol = Volume((rng.random(shape) * 100).astype(np.float32))
    cls = IsovalueContours((Isosurface(50.0, 0.6, 2.0, color=(1, 0.5, 0.2)),))
    up = (0, 0, 1) if view[2] == 0 else (0, 1, 0)
    scene = Scene(cls, orbit_camera(vol, view_direction=view, view_up=up), image_size=(12, 10),
                  sampling=Sampling(step=0.5))
    agree_with_reference(Renderer(vol), scene)


# --------------------------------------------------------------------------- awkward sizes and spacings
@settings(max_examples=15)
@given(shape=st.sampled_from([(7, 11, 13), (17, 15, 9), (31, 33, 5), (3, 5, 7), (2, 2, 2), (65, 3, 4)]),
       spacing=st.sampled_from([(1, 1, 1), (1, 1, 20), (20, 1, 1), (0.05, 1, 1), (1, 5, 0.5)]),
       az=st.floats(-180, 180), el=st.floats(-80, 80))
def test_prime_and_power_of_two_sizes_and_spacing_ratios_to_1_20(shape, spacing, az, el):
    vol = ball(shape, spacing=spacing, sharp=0.8 / min(spacing))
    scene = Scene(TISSUES, orbit_camera(vol, azimuth=az, elevation=el), image_size=(16, 14))
    agree_with_reference(Renderer(vol), scene)


@pytest.mark.parametrize("dtype", [np.int16, np.uint8, np.float64, np.int32])
def test_integer_and_float64_input_render_as_float32(dtype):
    vol32 = ball((12, 13, 11), value=100.0)
    values = np.rint(vol32.data).astype(dtype)
    vol = Volume(values)
    assert vol.data.dtype == np.float32
    scene = Scene(TISSUES, orbit_camera(vol, azimuth=40, elevation=10), image_size=(16, 16))
    a = Renderer(vol).render(scene)
    b = Renderer(Volume(np.rint(vol32.data).astype(np.float32))).render(scene)
    check_finite(a)
    np.testing.assert_array_equal(a.rgba, b.rgba)  # same values: same image, bit for bit


def test_huge_value_range_scales_away():
    # values near ±1e30 (float32 holds up to 3.4e38): every stage works in relative
    # units (table coordinates, gradient per data unit), so scaling data and tissue values
    # by 1e30 leaves the image unchanged up to float32 rounding of the table coordinates
    base = ball((14, 14, 14), value=2.0)
    small = Volume(base.data - 1.0)
    huge = Volume((base.data.astype(np.float64) - 1.0) * 1e30)
    cls = lambda s: RegionBoundaries((Tissue(-1.0 * s, 0.0), Tissue(0.0, 0.8, (1, 0.5, 0.2)), Tissue(1.0 * s, 1.0)))
    scene = Scene(cls(1.0), orbit_camera(small, azimuth=20), image_size=(16, 16))
    a = Renderer(small).render(scene)
    b = Renderer(huge).render(scene.replace(classification=cls(1e30)))
    check_finite(b)
    assert np.max(np.abs(a.rgba - b.rgba)) <= 1e-3


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_or_inf_in_the_data_is_a_clear_error(bad):
    data = np.zeros((4, 5, 6), np.float32)
    data[1, 2, 3] = bad
    with pytest.raises(VolumeError, match=r"non-finite values.*\(z, y, x\) = \(1, 2, 3\)"):
        Volume(data)


def test_float64_beyond_float32_is_a_clear_error():
    with pytest.raises(VolumeError, match="do not fit in float32"):
        Volume(np.full((2, 2, 2), 1e300))


# --------------------------------------------------------------------------- classification extremes
@pytest.mark.parametrize("thickness", [1e-3, 1e-6, 1e-9])
def test_tiny_transition_thickness(thickness):
    # r -> 0: eq. 2.2's band |f - fv| <= r |∇f| shrinks to the surface itself; the surface
    # thins out (the thesis' warning) but nothing overflows: α stays in [0, αv]
    vol = ball((16, 16, 16))
    cls = IsovalueContours((Isosurface(50.0, 0.9, thickness),))
    scene = Scene(cls, orbit_camera(vol, azimuth=10, elevation=5), image_size=(16, 16))
    fast, ref = agree_with_reference(Renderer(vol), scene)
    assert ref.rgba[..., 3].max() <= 1.0


@pytest.mark.parametrize("step", [0.5, 1.0, 2.0])
def test_opacity_exactly_one(step):
    # α = 1: the opacity correction 1 - (1 - α)^Δ must give 1 (no log(0)), the ray
    # stops at its first sample even with ε = 0, and the alpha channel is exactly 1
    vol = Volume(np.full((6, 6, 6), 5.0, np.float32))
    cls = IsovalueContours((Isosurface(5.0, 1.0, 1.0, color=(0.2, 0.9, 0.4)),))
    scene = Scene(cls, orbit_camera(vol, azimuth=33, elevation=12, zoom=2.0), shading=NO_LIGHT, image_size=(8, 8),
                  sampling=Sampling(step=step, epsilon=0.0))
    fast, ref = agree_with_reference(Renderer(vol), scene)
    hit = ref.rgba[..., 3] > 0
    assert hit.all()
    np.testing.assert_array_equal(fast.rgba[..., 3], 1.0)
    np.testing.assert_allclose(fast.rgba[..., :3], np.broadcast_to([0.2, 0.9, 0.4], (8, 8, 3)), atol=1e-6)
    assert np.all(fast.counts[..., 1] == 1)  # one sample with α > 0 per ray, then termination


def test_gradient_scaled_opacity_above_one_is_clamped():
    vol = ball((14, 14, 14), sharp=4.0)
    cls = RegionBoundaries((Tissue(0, 0.0), Tissue(50, 1.0), Tissue(100, 1.0)), gradient_scale=0.01)  # α ≫ 1
    scene = Scene(cls, orbit_camera(vol), image_size=(12, 12))
    fast, _ = agree_with_reference(Renderer(vol), scene)
    assert fast.rgba[..., 3].max() == 1.0


# --------------------------------------------------------------------------- fine steps
@pytest.mark.parametrize("step", [1 / 8, 1 / 64])
def test_step_down_to_1_64_voxel_accumulated_error_bounded(step):
    # a homogeneous slab of n voxels must transmit (1 - αv)^n whatever the step (eq. 5.1).
    # float64: bound EXACT.  float32 (default): rounding of each of the n/step compositing
    # steps, relative 6e-8 each, bound 2e-6 + (n / step) * 1.2e-7 (6e-5 at step 1/64).
    n, av = 8, 0.3
    vol = Volume(np.full((n, 3, 3), 7.0, np.float32))
    cls = IsovalueContours((Isosurface(7.0, av, 1.0, color=0.0),))
    cam = Camera(position=(1.0, 1.0, -0.5 - 10.0 * step - step / 2), focal_point=(1.0, 1.0, 5.0), view_up=(0, 1, 0),
                 parallel_scale=0.5)
    r = Renderer(vol)
    for precision, bound in (("float64", EXACT), ("float32", 2e-6 + n / step * 1.2e-7)):
        img = r.render(Scene(cls, cam, shading=NO_LIGHT, image_size=(2, 2), background=1.0,
                             sampling=Sampling(step=step, epsilon=0.0, precision=precision)))
        check_finite(img)
        assert np.max(np.abs(img.rgba[..., 3] - (1 - (1 - av) ** n))) <= bound, precision
        assert np.max(np.abs(img.rgba[..., 0] - (1 - av) ** n)) <= bound, precision


def test_fine_step_converges_on_a_phantom():
    # halving the step changes the image less and less (the sum converges to the
    # integral): the step-1/64 image lies within 2e-3 of step 1/32, and closer than step 1/2 is
    vol = ball((12, 12, 12))
    base = Scene(TISSUES, orbit_camera(vol, azimuth=15, elevation=25), image_size=(12, 12))
    r = Renderer(vol)
    img = {s: r.render(base.replace(sampling=Sampling(step=s, epsilon=0.0))).rgba for s in (0.5, 1 / 32, 1 / 64)}
    for im in img.values():
        assert np.all(np.isfinite(im)) and im.min() >= 0 and im.max() <= 1
    d_fine = np.max(np.abs(img[1 / 64] - img[1 / 32]))
    assert d_fine <= 2e-3 and d_fine < np.max(np.abs(img[1 / 64] - img[0.5]))


# --------------------------------------------------------------------------- ray geometry
def _edge_camera(n, direction, offset):
    """Orthographic 2x2 image whose 4 pixel-centre rays run along the box's 4 edges
    parallel to ``direction`` (an axis), shifted by ``offset`` voxels."""
    c = (n - 1) / 2.0
    d = np.asarray(direction, dtype=np.float64)
    up = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.5 else np.array([0.0, 0.0, 1.0])
    focal = np.full(3, c) + offset
    # pixel centres at ±half the half-extent: the box faces sit at c ± n/2
    return Camera(position=tuple(focal - 3 * n * d), focal_point=tuple(focal), view_up=tuple(up), parallel_scale=n)


@settings(max_examples=25)
@given(axis=st.integers(0, 2), sign=st.sampled_from([1.0, -1.0]),
       offset=st.sampled_from([0.0, 1e-7, -1e-7, 1e-12, -1e-12, 0.5, -0.5]),
       step=st.sampled_from([0.5, 1.0, 1.3]))
def test_rays_grazing_faces_and_edges(axis, sign, offset, step):
    # rays exactly on (and a hair either side of) the cell box's edges and faces:
    # rounding just outside a face lands in the one-voxel padding, never outside memory
    n = 8
    renderer = _random_cube_renderer(axis)  # one per volume: its opacity table (a quarter second) is reused
    cls = IsovalueContours((Isosurface(50.0, 0.5, 3.0, color=(1, 0.5, 0.2)),))
    d = np.zeros(3)
    d[axis] = sign
    scene = Scene(cls, _edge_camera(n, d, offset), image_size=(2, 2), sampling=Sampling(step=step))
    agree_with_reference(renderer, scene)
    # and one pixel-row along a face: 1 x 2 image (centre column on the face planes)
    agree_with_reference(renderer, scene.replace(image_size=(3, 2)))


@functools.lru_cache(maxsize=None)
def _random_cube_renderer(seed: int) -> Renderer:
    """A renderer of an 8³ cube of random values in [0, 100) (seeded), shared by a test's examples."""
    return Renderer(Volume(np.random.default_rng(seed).random((8, 8, 8)).astype(np.float32) * 100))


@pytest.mark.parametrize("corner", [(-0.5, -0.5, -0.5), (7.5, -0.5, 7.5), (7.5, 7.5, 7.5)])
def test_rays_through_corners(corner):
    vol = Volume(np.random.default_rng(5).random((8, 8, 8)).astype(np.float32) * 100)
    cls = IsovalueContours((Isosurface(50.0, 0.5, 3.0),))
    for d in [(1, 1, 0), (1, 1, 1), (1, -1, 1), (0, 1, -1)]:
        d = np.asarray(d, float) / np.linalg.norm(d)
        up = (0, 0, 1) if abs(d[2]) < 0.9 else (0, 1, 0)
        cam = Camera(position=tuple(np.asarray(corner) - 30 * d), focal_point=corner, view_up=up, parallel_scale=1.0)
        agree_with_reference(Renderer(vol), Scene(cls, cam, image_size=(3, 3)))  # centre ray hits the corner


@pytest.mark.parametrize("view", [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)])
@pytest.mark.parametrize("persp", [False, True])
def test_view_directions_along_the_axes(view, persp):
    # zero direction components: the slab test and the pyramid's cell exits take their
    # d == 0 branches
    vol = ball((11, 13, 9), spacing=(1.0, 1.0, 2.0))
    up = (0, 0, 1) if view[2] == 0 else (0, 1, 0)
    scene = Scene(TISSUES, orbit_camera(vol, view_direction=view, view_up=up, perspective=persp),
                  image_size=(17, 13))
    fast, _ = agree_with_reference(Renderer(vol), scene)
    assert fast.rgba[..., 3].max() > 0.5


@pytest.mark.parametrize("persp", [False, True])
def test_camera_inside_the_volume(persp):
    # rays start at the eye (perspective) or the image plane (orthographic), inside the
    # data: samples begin at t = 0, and only what lies in front is seen
    vol = ball((20, 20, 20), radius=8.0)
    c = vol.center
    cam = Camera(position=tuple(c), focal_point=tuple(c + [0, 1.0, 0]), view_up=(0, 0, 1),
                 parallel_projection=not persp, parallel_scale=6.0, view_angle=90.0)
    scene = Scene(TISSUES, cam, image_size=(16, 16))
    fast, _ = agree_with_reference(Renderer(vol), scene)
    # the camera sits in the ball's interior (|∇f| ~ 0: nearly clear), looking out at its wall
    assert fast.rgba[..., 3].mean() > 0.1
    assert np.all(fast.depth[np.isfinite(fast.depth)] >= 0.0)


@pytest.mark.parametrize("angle", [179.0, 150.0, 1.0, 0.01])
def test_very_wide_and_very_narrow_perspective(angle):
    vol = ball((12, 12, 12))
    cam = orbit_camera(vol, perspective=True, view_angle=angle, azimuth=20, elevation=10)
    scene = Scene(TISSUES, cam, image_size=(16, 16))
    fast, _ = agree_with_reference(Renderer(vol), scene)
    if angle <= 150.0:  # at 179° the framed ball spans well under a pixel of the 16² image
        assert fast.rgba[..., 3].max() > 0.5


def test_narrow_perspective_approaches_orthographic():
    # a 0.01° view angle puts the eye ~11,000 radii away: the rays are parallel to within
    # 1e-4 rad, so coverage matches the orthographic image (samples lie on a different
    # lattice, so colors differ by sampling phase only: mean |Δα| <= 0.02)
    vol = ball((16, 16, 16))
    ortho = Renderer(vol).render(Scene(TISSUES, orbit_camera(vol), image_size=(24, 24)))
    narrow = Renderer(vol).render(Scene(TISSUES, orbit_camera(vol, perspective=True, view_angle=0.01),
                                        image_size=(24, 24)))
    check_finite(narrow)
    assert np.mean(np.abs(ortho.rgba[..., 3] - narrow.rgba[..., 3])) <= 0.02


def test_epsilon_zero_never_terminates_early():
    # ε = 0: a ray stops only at α = 1 exactly; with translucent data it reads every sample
    vol = Volume(np.full((10, 4, 4), 2.0, np.float32))
    cls = IsovalueContours((Isosurface(2.0, 0.3, 1.0),))
    # samples at z = -0.25, 0.75, ..., 8.75: exactly 10 inside the box [-0.5, 9.5]
    cam = Camera(position=(1.5, 1.5, -20.25), focal_point=(1.5, 1.5, 0.0), view_up=(0, 1, 0), parallel_scale=1.0)
    img = Renderer(vol).render(Scene(cls, cam, image_size=(2, 2), sampling=Sampling(epsilon=0.0)))
    assert np.all(img.counts[..., 1] == 10)
    np.testing.assert_allclose(img.rgba[..., 3], 1 - 0.7 ** 10, atol=2e-6)
