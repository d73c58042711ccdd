"""The fidelity knobs of issue 8: nearest/trilinear interpolation, float32/float64
arithmetic, supersampling along z (§2.5, fig. 2.12) and opacity blurring (§2.5)."""


import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from PIL import Image as PILImage

from volrend.camera import Camera, orbit_camera
from volrend.errors import SceneError
from volrend import Renderer
from volrend.resample import bspline_coefficients, gaussian_blur, resample_axis0, supersample_z
from volrend.scene import (Isosurface, IsovalueContours, RegionBoundaries, Sampling, Scene, Shading,
                           Tissue)
from volrend.volume import Volume
from volrend_app.cli import main

from phantoms import sphere_phantom

NO_LIGHT = Shading(ambient=1.0, diffuse=0.0, specular=0.0, lights=())


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize("field, value, words", [
    ("interpolation", "cubic", "valid: trilinear, nearest"),
    ("precision", "float16", "valid: float32, float64"),
    ("supersample_method", "lanczos", "valid: cubic, linear"),
    ("supersample_z", 0, "from 1 to 8"),
    ("supersample_z", 2.5, "integer"),
    ("supersample_z", True, "integer"),
    ("opacity_blur", -0.1, "from 0 to 4"),
    ("opacity_blur", float("nan"), "from 0 to 4"),
])
def test_sampling_rejects_bad_knobs_listing_valid_values(field, value, words):
    with pytest.raises(SceneError, match=words):
        Sampling(**{field: value})


def test_the_command_line_defaults_are_the_cores_defaults():
    # `volrend render` without knobs must draw what Sampling() draws (the measured frontier point)
    from volrend_app.arguments import build_parser

    args = build_parser().parse_args(["render", "x.vti", "-o", "x.png"])
    core = Sampling()
    for name in ("step", "epsilon", "method", "interpolation", "precision", "supersample_z", "opacity_blur"):
        assert getattr(args, name) == getattr(core, name), name


# --------------------------------------------------------------------------- interpolation
def _two_voxel_scene(offset, interpolation):
    """Two voxels along z, α = 0.5 each (colors 1 and 0.2), samples at z = offset, 1 + offset."""
    data = np.zeros((2, 1, 1), np.float32)
    data[0], data[1] = 1.0, 2.0
    vol = Volume(data)
    cls = IsovalueContours((Isosurface(1.0, 0.5, 1e-6, color=1.0), Isosurface(2.0, 0.5, 1e-6, color=0.2)))
    cam = Camera(position=(0, 0, -10.0 + offset), focal_point=(0, 0, offset), view_up=(0, 1, 0), parallel_scale=0.1)
    return vol, Scene(cls, cam, shading=NO_LIGHT, image_size=(1, 1), background=0.0,
                      sampling=Sampling(step=1.0, epsilon=0.0, method="brute", interpolation=interpolation))


@pytest.mark.parametrize("offset", [0.0, 0.3, -0.3])
def test_nearest_reads_the_nearest_voxel(offset):
    # nearest: wherever the samples fall within half a voxel of the centres, the ray sees
    # exactly the two voxel values: Ĉ = 0.5 + 0.2 * 0.5 * 0.5, α = 0.75 (eq. 2.11)
    vol, scene = _two_voxel_scene(offset, "nearest")
    img = Renderer(vol).render(scene)
    assert img.rgba[0, 0, 3] == pytest.approx(0.75, abs=1e-6)
    assert img.rgba[0, 0, 0] == pytest.approx(0.5 + 0.2 * 0.25, abs=1e-6)


def test_trilinear_blends_where_nearest_does_not():
    vol, scene = _two_voxel_scene(0.3, "trilinear")
    tri = Renderer(vol).render(scene).rgba[0, 0]
    assert abs(tri[0] - (0.5 + 0.2 * 0.25)) > 1e-3  # samples between the centres mix the voxels


def test_nearest_equals_trilinear_on_voxel_centres():
    vol, scene = _two_voxel_scene(0.0, "trilinear")
    r = Renderer(vol)
    a = r.render(scene).rgba
    b = r.render(scene.replace(sampling=Sampling(step=1.0, epsilon=0.0, method="brute",
                                                 interpolation="nearest"))).rgba
    np.testing.assert_allclose(a, b, atol=1e-6)


# --------------------------------------------------------------------------- precision
@pytest.mark.parametrize("step", [1.0, 1 / 64])
def test_float64_and_float32_slab_transmittance(step):
    # homogeneous slab, 8 voxels of α = 0.1: transmittance e^(-σ L) whatever the step (eq. 5.1).
    # float64: only the float32 storage of α (relative 3e-8) remains, bound 1e-6.
    # float32: rounding of 1 - α per sample, n = 8 / step samples, bound 2e-6 + n * 1.2e-7.
    n, alpha_v = 8, 0.1
    vol = Volume(np.full((n, 3, 3), 7.0, np.float32))
    cls = IsovalueContours((Isosurface(7.0, alpha_v, 1.0, color=0.0),))
    cam = Camera(position=(1.0, 1.0, -0.5 - 10.0 * step - step / 2), focal_point=(1.0, 1.0, 5.0), view_up=(0, 1, 0),
                 parallel_scale=0.5)
    expected = (1 - alpha_v) ** n
    r = Renderer(vol)
    for precision, bound in (("float64", 1e-6), ("float32", 2e-6 + (n / step) * 1.2e-7)):
        img = r.render(Scene(cls, cam, shading=NO_LIGHT, image_size=(2, 2), background=1.0,
                             sampling=Sampling(step=step, epsilon=0.0, method="brute", precision=precision)))
        assert np.max(np.abs(1.0 - img.rgba[..., 3] - expected)) <= bound, precision
        assert np.all(img.counts[..., 0] == round(n / step))


def test_float32_within_1e5_of_float64_on_a_shaded_phantom():
    vol = sphere_phantom(24)
    cls = RegionBoundaries((Tissue(0, 0.0), Tissue(50, 0.6, (1, 0.6, 0.3)), Tissue(100, 0.9, 1.0)), gradient_scale=20.0)
    base = Scene(cls, orbit_camera(vol, azimuth=25, elevation=15), image_size=(32, 32),
                 sampling=Sampling(epsilon=0.0, precision="float64"))
    r = Renderer(vol)
    ref = r.render(base).rgba
    img = r.render(base.replace(sampling=Sampling(epsilon=0.0, precision="float32"))).rgba
    assert np.max(np.abs(ref - img)) <= 1e-5  # float32 lerps: ~1e-7 per sample, a few dozen samples


# --------------------------------------------------------------------------- pyramid == brute for every knob
def _random_phantom(seed, shape):
    rng = np.random.default_rng(seed)
    zz, yy, xx = np.meshgrid(*[np.arange(s) for s in shape], indexing="ij")
    data = np.zeros(shape, np.float32)
    for _ in range(3):
        c = [rng.uniform(0, s - 1) for s in shape]
        d = np.sqrt((zz - c[0]) ** 2 + (yy - c[1]) ** 2 + (xx - c[2]) ** 2)
        data += (100.0 * (d < rng.uniform(1.0, max(1.5, max(shape) / 3)))).astype(np.float32)
    return data


@settings(max_examples=20)
@given(seed=st.integers(0, 10_000), shape=st.sampled_from([(9, 9, 9), (5, 11, 3), (12, 7, 10), (2, 9, 9)]),
       az=st.floats(-180, 180), el=st.floats(-80, 80), persp=st.booleans(),
       interpolation=st.sampled_from(["trilinear", "nearest"]), precision=st.sampled_from(["float32", "float64"]),
       blur=st.sampled_from([0.0, 0.7]), supersample=st.sampled_from([1, 2]), step=st.sampled_from([0.4, 1.0, 1.6]))
def test_pyramid_equals_brute_force_for_every_knob(seed, shape, az, el, persp, interpolation, precision, blur,
                                                   supersample, step):
    vol = Volume(_random_phantom(seed, shape), spacing=(1.0, 1.0, 2.0))
    cls = RegionBoundaries((Tissue(0, 0.0, 0.8), Tissue(50, 0.6, (1, 0.5, 0.2)), Tissue(100, 0.9, 1.0)),
                           gradient_scale=60.0)
    kw = dict(step=step, epsilon=0.0, interpolation=interpolation, precision=precision, opacity_blur=blur,
              supersample_z=supersample)
    scene = Scene(cls, orbit_camera(vol, azimuth=az, elevation=el, perspective=persp, zoom=1.3), image_size=(20, 16),
                  sampling=Sampling(method="brute", **kw))
    r = Renderer(vol)
    brute = r.render(scene)
    fast = r.render(scene.replace(sampling=Sampling(method="pyramid", **kw)))
    assert np.all(np.isfinite(fast.rgba)) and fast.rgba.min() >= 0.0 and fast.rgba.max() <= 1.0
    assert np.max(np.abs(brute.rgba - fast.rgba)) <= 1e-5
    assert fast.stats["samples_nonzero"] == brute.stats["samples_nonzero"]


# --------------------------------------------------------------------------- supersampling (§2.5, fig. 2.12)
def test_cubic_bspline_interpolates_and_reproduces_cubics():
    rng = np.random.default_rng(3)
    for n in (2, 3, 7, 40):
        data = rng.random((n, 2, 3))
        np.testing.assert_allclose(resample_axis0(data, np.arange(n)), data, atol=1e-6)
    z = np.arange(48.0)
    cubic = (0.01 * z ** 3 - 0.3 * z ** 2 + z)[:, None, None] * np.ones((1, 2, 2))
    pos = np.linspace(20.0, 28.0, 33)  # far from the mirror boundaries: their influence decays as 0.27^k
    got = resample_axis0(cubic, pos)[:, 0, 0]
    np.testing.assert_allclose(got, 0.01 * pos ** 3 - 0.3 * pos ** 2 + pos, rtol=1e-5, atol=1e-3)
    coef = bspline_coefficients(np.ones((6, 1)), axis=0)
    np.testing.assert_allclose(coef, 1.0, atol=1e-12)  # a constant's coefficients are the constant


def test_supersample_keeps_slices_and_geometry():
    rng = np.random.default_rng(1)
    vol = Volume(rng.random((6, 4, 5)).astype(np.float32), spacing=(0.8, 0.8, 3.0), origin=(1, 2, 3))
    for method in ("cubic", "linear"):
        fine = supersample_z(vol, 3, method)
        assert fine.shape == (16, 4, 5) and fine.spacing == (0.8, 0.8, 1.0) and fine.origin == vol.origin
        np.testing.assert_allclose(fine.data[::3], vol.data, atol=1e-6)
    lin = supersample_z(vol, 2, "linear")
    np.testing.assert_allclose(lin.data[1::2], 0.5 * (vol.data[:-1] + vol.data[1:]), atol=1e-6)
    assert supersample_z(vol, 1) is vol


def test_supersampling_smooths_a_staircase_along_z():
    # a sphere on 3x coarser slices: the supersampled render is closer to the render of the
    # same sphere sampled finely in z than the coarse render is (fig. 2.12)
    def sphere(nz, sz):
        z = np.arange(nz) * sz
        zz, yy, xx = np.meshgrid(z, np.arange(33.0), np.arange(33.0), indexing="ij")
        r = np.sqrt((zz - 16) ** 2 + (yy - 16) ** 2 + (xx - 16) ** 2)
        return Volume((100.0 / (1 + np.exp((r - 11.0) * 1.5))).astype(np.float32), spacing=(1.0, 1.0, sz))

    coarse, fine = sphere(12, 32 / 11), sphere(34, 32 / 33)
    cls = IsovalueContours((Isosurface(50.0, 1.0, 1.0),))
    cam = orbit_camera(fine, view_direction=(1, 0, 0))  # sideways: the slice staircase shows in the silhouette
    scene = Scene(cls, cam, image_size=(48, 48), sampling=Sampling(epsilon=0.0))
    rf = Renderer(fine, reference_spacing=1.0)
    ref = rf.render(scene).rgba
    rc = Renderer(coarse, reference_spacing=1.0)
    plain = rc.render(scene).rgba
    sup = rc.render(scene.replace(sampling=Sampling(epsilon=0.0, supersample_z=3))).rgba
    assert np.sqrt(np.mean((sup - ref) ** 2)) < np.sqrt(np.mean((plain - ref) ** 2))


# --------------------------------------------------------------------------- opacity blur (§2.5)
def test_gaussian_blur_keeps_constants_range_and_mass():
    np.testing.assert_allclose(gaussian_blur(np.full((4, 5, 6), 0.4, np.float32), 1.5), 0.4, atol=1e-6)
    a = np.zeros((21, 21, 21), np.float32)
    a[10, 10, 10] = 1.0
    b = gaussian_blur(a, 1.0)
    assert b.min() >= 0.0 and b.max() <= 1.0
    assert b.sum() == pytest.approx(1.0, rel=1e-5)  # interior impulse: taps sum to 1
    zz = np.arange(21) - 10
    assert float((b.sum(axis=(1, 2)) * zz ** 2).sum()) == pytest.approx(1.0, rel=0.02)  # variance σ²
    with pytest.raises(SceneError):
        gaussian_blur(a, 0.0)


def test_opacity_blur_softens_the_silhouette():
    vol = sphere_phantom(24)
    cls = IsovalueContours((Isosurface(50.0, 1.0, 0.5),))
    base = Scene(cls, orbit_camera(vol), image_size=(40, 40), sampling=Sampling(epsilon=0.0))
    r = Renderer(vol)
    sharp = r.render(base).rgba[..., 3]
    soft = r.render(base.replace(sampling=Sampling(epsilon=0.0, opacity_blur=1.0))).rgba[..., 3]
    partial = lambda a: np.count_nonzero((a > 0.02) & (a < 0.98))
    assert partial(soft) > partial(sharp)  # a wider, gradual edge
    assert np.all(np.isfinite(soft)) and soft.min() >= 0 and soft.max() <= 1


# --------------------------------------------------------------------------- command line
def test_cli_render_with_knobs(tmp_path):
    path = tmp_path / "ball.npy"
    np.save(path, sphere_phantom(16, value=500.0).data)
    out = tmp_path / "k.png"
    rc = main(["render", str(path), "-o", str(out), "--size", "16x16", "--preset", "ct-bone", "--quiet",
               "--interpolation", "nearest", "--precision", "float64", "--supersample-z", "2", "--opacity-blur", "0.5"])
    assert rc == 0 and np.asarray(PILImage.open(out)).shape == (16, 16, 3)


def test_cli_rejects_bad_knob_values(tmp_path, capsys):
    path = tmp_path / "ball.npy"
    np.save(path, sphere_phantom(8).data)
    with pytest.raises(SystemExit) as exc:
        main(["render", str(path), "-o", str(tmp_path / "x.png"), "--supersample-z", "0", "--quiet"])
    assert exc.value.code == 2 and "--supersample-z must be a whole number from 1 to 8" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["render", str(path), "-o", str(tmp_path / "x.png"), "--interpolation", "cubic"])
    assert exc.value.code == 2
