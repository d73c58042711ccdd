"""Adaptive image sampling and progressive refinement (thesis ch. 4, issue 5)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from volrend.adaptive import (AdaptiveImage, AdaptiveSampler, RefinementStep, as_schedule, default_schedule,
                              image_error, progressive, ray_mask_image, render_adaptive)
from volrend._kernels.adaptive import corners_to_cast_kernel, fill_kernel, lattice_squares_kernel, split_kernel
from volrend.camera import orbit_camera
from volrend.errors import SceneError
from volrend import Renderer
from volrend.scene import Isosurface, IsovalueContours, Sampling, Scene, Shading

ROOT = Path(__file__).resolve().parents[1]
CT = ROOT / "sample_data" / "ct_head.vti"


# --------------------------------------------------------------------------- fixtures
class CountingRenderer(Renderer):
    """A renderer that records every pixel it ray-casts."""

    def __init__(self, volume):
        super().__init__(volume)
        self.cast_log = []

    def cast(self, scene, pixels, prepared=None):
        self.cast_log.append(np.array(pixels, dtype=np.int64, copy=True))
        return super().cast(scene, pixels, prepared)

    def cast_into(self, scene, pixels, rgba, depth, counts, prepared=None):
        self.cast_log.append(np.array(pixels, dtype=np.int64, copy=True))
        return super().cast_into(scene, pixels, rgba, depth, counts, prepared)

    def all_cast(self):
        return np.concatenate(self.cast_log) if self.cast_log else np.zeros(0, np.int64)


def _sphere_volume(n=32):
    from volrend.volume import Volume

    z, y, x = np.mgrid[0:n, 0:n, 0:n].astype(np.float32)
    c = (n - 1) / 2.0
    r = np.sqrt((x - c) ** 2 + (y - c * 0.9) ** 2 + (z - c * 1.1) ** 2)
    # two nested shells of different density, so the image has edges and shading
    data = 100.0 * np.clip(1.2 - r / (0.42 * n), 0, 1) + 60.0 * (np.abs(x - c) < n / 8)
    return Volume(data, spacing=(1.0, 1.0, 1.2))


@pytest.fixture(scope="module")
def sphere():
    return _sphere_volume()


def _scene(vol, size=(64, 64), perspective=False, method="pyramid", azimuth=25.0):
    cls = IsovalueContours(surfaces=(Isosurface(40.0, 0.4, 2.0, (0.9, 0.6, 0.4)),
                                     Isosurface(90.0, 0.9, 2.0, (0.8, 0.9, 1.0))))
    cam = orbit_camera(vol, azimuth=azimuth, elevation=15.0, zoom=1.3, perspective=perspective)
    return Scene(cls, cam, shading=Shading(), image_size=size, sampling=Sampling(1.0, 0.05, method),
                 background=(0.1, 0.1, 0.2))


# --------------------------------------------------------------------------- end to end
@pytest.mark.parametrize("perspective,method,size", [
    (False, "pyramid", (64, 64)),
    (True, "pyramid", (61, 47)),     # not a multiple of wmax: clamped border squares
    (False, "brute", (50, 33)),
])
def test_final_frame_equals_full_render_and_no_ray_is_cast_twice(sphere, perspective, method, size):
    scene = _scene(sphere, size, perspective, method)
    full = Renderer(sphere).render(scene)
    r = CountingRenderer(sphere)
    frames = list(progressive(r, scene, [(16, 2, 32 / 255), (8, 1, 32 / 255), (4, 1, 16 / 255), (1, 1, None)]))
    assert len(frames) == 4
    last = frames[-1]
    np.testing.assert_array_equal(last.rgba, full.rgba)
    np.testing.assert_array_equal(last.depth, full.depth)
    np.testing.assert_array_equal(last.counts, full.counts)
    assert last.ray_mask.all() and not last.interpolated.any() and last.stats["complete"]
    cast = r.all_cast()
    w, h = size
    assert cast.size == w * h                      # every pixel once ...
    assert np.unique(cast).size == cast.size       # ... and none twice
    totals = [f.stats["rays_total"] for f in frames]
    added = [f.stats["rays_added"] for f in frames]
    assert all(b >= a for a, b in zip(totals, totals[1:]))
    assert np.cumsum(added).tolist() == totals
    assert totals[0] < w * h and totals[-1] == w * h
    assert [f.stats["percent_rays"] for f in frames][-1] == 100.0
    errs = [image_error(f.rgba, full.rgba)["rmse"] for f in frames]
    assert all(b <= a for a, b in zip(errs, errs[1:])), errs
    assert errs[0] > 0 and errs[-1] == 0


def test_frames_partition_pixels_into_cast_and_interpolated(sphere):
    scene = _scene(sphere, (64, 40))
    r = Renderer(sphere)
    full = r.render(scene)
    sampler = AdaptiveSampler(r, scene)
    img = sampler.frame(8, 2, 0.05)
    F, G = img.ray_mask, img.interpolated
    assert isinstance(img, AdaptiveImage)
    assert not (F & G).any() and (F | G).all()
    assert img.stats["rays_total"] == int(F.sum()) == sampler.rays_total
    assert img.stats["interpolated"] == int(G.sum())
    # ray-cast pixels carry exactly the full render's values; the others are interpolated
    np.testing.assert_array_equal(img.rgba[F], full.rgba[F])
    np.testing.assert_array_equal(img.depth[F], full.depth[F])
    assert np.isnan(img.depth[G]).all() and (img.counts[G] == 0).all()
    # every lattice corner of the 8-pixel squares is ray-cast, border clamped
    xs = sorted(set(range(0, 64, 8)) | {63})
    ys = sorted(set(range(0, 40, 8)) | {39})
    assert F[np.ix_(ys, xs)].all()
    # nothing finer than wmin = 2 was cast within the full squares (the clamped border
    # squares are 7 pixels wide, so their midpoints are odd)
    yy, xx = np.nonzero(F)
    inner = (xx <= 56) & (yy <= 32)
    assert (xx[inner] % 2 == 0).all() and (yy[inner] % 2 == 0).all()
    # colors stay within the range of the data
    assert np.isfinite(img.rgba).all() and img.rgba.min() >= 0 and img.rgba.max() <= 1


def test_eps_controls_subdivision(sphere):
    scene = _scene(sphere, (64, 64))
    r = Renderer(sphere)
    counts = [AdaptiveSampler(r, scene).frame(16, 1, eps).stats["rays_total"] for eps in (1.0, 0.2, 0.05, 0.0)]
    assert counts[0] == 5 * 5                         # eps = full scale: corners of the 16-px lattice only
    assert all(b >= a for a, b in zip(counts, counts[1:])) and counts[-1] > counts[1] > counts[0]


def test_blank_image_casts_only_the_lattice(sphere):
    # camera looking away from the data: a constant background, nothing to subdivide
    scene = _scene(sphere, (40, 40)).replace(background=(0.3, 0.3, 0.3))
    from volrend.scene import IsovalueContours as IC

    scene = scene.replace(classification=IC(surfaces=(Isosurface(1e6, 1.0, 1.0),)))
    img = render_adaptive(Renderer(sphere), scene, wmax=8, wmin=1, eps=0.0)
    assert img.stats["rays_total"] == 6 * 6
    np.testing.assert_allclose(img.rgba[..., :3], 0.3, atol=1e-6)


def test_sampler_continues_from_a_one_shot_frame(sphere):
    scene = _scene(sphere, (48, 48), perspective=True)
    full = Renderer(sphere).render(scene)
    r = CountingRenderer(sphere)
    sampler = AdaptiveSampler(r, scene)
    first = sampler.frame(8, 4, 0.1)
    n_first = first.stats["rays_total"]
    frames = list(sampler.refine())
    assert frames[0].stats["frame"] == 1 and frames[0].stats["rays_total"] >= n_first
    np.testing.assert_array_equal(frames[-1].rgba, full.rgba)
    cast = r.all_cast()
    assert cast.size == 48 * 48 == np.unique(cast).size
    # the first image was a copy: later frames did not change it
    assert first.interpolated.any() and not np.array_equal(first.rgba, frames[-1].rgba)


def test_reset_reuses_the_sampler_for_a_new_scene(sphere):
    a = _scene(sphere, (40, 40), azimuth=10.0)
    b = _scene(sphere, (40, 40), azimuth=70.0)
    r = Renderer(sphere)
    sampler = AdaptiveSampler(r, a)
    sampler.frame(8, 2, 0.05)                     # its image is dropped at once ...
    buf = id(sampler._rgba)
    sampler.reset(b)                              # ... so the buffers it was lent are reused
    assert sampler.rays_total == 0 and not sampler.ray_mask.any() and id(sampler._rgba) == buf
    kept = sampler.frame(8, 2, 0.05)              # an image still alive keeps its buffers
    sampler.reset(b)
    assert not np.shares_memory(sampler._rgba, kept.rgba) and not kept.rgba.flags.writeable
    fresh = AdaptiveSampler(r, b).frame(8, 2, 0.05)
    again = sampler.frame(8, 2, 0.05)
    np.testing.assert_array_equal(again.rgba, fresh.rgba)
    np.testing.assert_array_equal(again.depth, fresh.depth)
    np.testing.assert_array_equal(again.counts, fresh.counts)
    assert again.stats["frame"] == 0 and again.stats["rays_total"] == fresh.stats["rays_total"]
    frames = list(sampler.refine())
    np.testing.assert_array_equal(frames[-1].rgba, r.render(b).rgba)
    sampler.reset(_scene(sphere, (24, 30)))       # another size: new buffers
    assert sampler.frame(1).stats["rays_total"] == 24 * 30


def test_progressive_can_be_abandoned(sphere):
    scene = _scene(sphere, (48, 48))
    r = CountingRenderer(sphere)
    gen = progressive(r, scene)
    assert r.cast_log == []                 # lazy: nothing happens before the first frame is asked for
    first = next(gen)
    gen.close()
    assert r.all_cast().size == first.stats["rays_total"]
    # the consumer asks to stop after the first frame: no further frame is started
    stop = []
    r2 = CountingRenderer(sphere)
    frames = []
    for f in progressive(r2, scene, cancel=lambda: bool(stop)):
        frames.append(f)
        stop.append(True)
    assert len(frames) == 1 and r2.all_cast().size == frames[0].stats["rays_total"] < 48 * 48
    # cancelled in the middle of a frame (between subdivision levels): nothing is yielded
    polls = []

    def cancel():
        polls.append(1)
        return len(polls) > 3

    r3 = CountingRenderer(sphere)
    assert list(progressive(r3, scene, cancel=cancel)) == []
    assert 0 < r3.all_cast().size < 48 * 48
    assert list(progressive(r3, scene, cancel=lambda: True)) == []


def test_each_frames_counters_match_its_ray_mask(sphere):
    scene = _scene(sphere, (32, 32))
    frames = list(progressive(Renderer(sphere), scene))
    cast = np.zeros((32, 32), bool)
    for f in frames:
        s = f.stats
        assert (f.ray_mask | ~cast).all()  # a pixel once ray-cast stays ray-cast
        assert s["rays_added"] == int((f.ray_mask & ~cast).sum())  # the rays this frame cast, by the mask
        assert s["rays_total"] == int(f.ray_mask.sum())
        assert s["rays"] == s["rays_added"]  # the renderer counted the same rays the sampler asked for
        cast = f.ray_mask
    assert cast.all() and sum(f.stats["rays_added"] for f in frames) == 32 * 32
    elapsed = [f.stats["elapsed_ms"] for f in frames]
    assert all(f.stats["incremental_ms"] > 0 for f in frames) and elapsed == sorted(elapsed)


def test_one_pixel_wide_images(sphere):
    for size in ((1, 37), (29, 1), (1, 1)):
        scene = _scene(sphere, size)
        full = Renderer(sphere).render(scene)
        r = CountingRenderer(sphere)
        frames = list(progressive(r, scene, [(8, 1, 0.0), (1, 1, 0.0)]))
        np.testing.assert_array_equal(frames[-1].rgba, full.rgba)
        assert r.all_cast().size == size[0] * size[1] == np.unique(r.all_cast()).size
        assert (frames[0].ray_mask | frames[0].interpolated).all()


def test_real_ct_error_falls_frame_to_frame():
    from volrend.registry import get_preset, load_volume

    vol, _ = load_volume(CT)
    preset = get_preset("ct-skin-bone")
    scene = Scene(preset.classification, orbit_camera(vol, azimuth=30, elevation=10), shading=preset.shading,
                  image_size=(128, 128))
    r = CountingRenderer(vol)
    full = r.render(scene)
    r.cast_log.clear()
    frames = list(progressive(r, scene))
    errs = [image_error(f.rgba, full.rgba) for f in frames]
    rmse = [e["rmse"] for e in errs]
    off = [e["off_fraction"] for e in errs]
    assert all(b < a for a, b in zip(rmse, rmse[1:])), rmse
    assert all(b <= a for a, b in zip(off, off[1:])), off
    assert rmse[-1] == 0 and rmse[0] < 0.05
    assert r.all_cast().size == 128 * 128 == np.unique(r.all_cast()).size


# --------------------------------------------------------------------------- kernels
def _flat(img):
    h, w, c = img.shape
    return np.ascontiguousarray(img.reshape(h * w, c), dtype=np.float32)


@given(x0=st.integers(0, 5), y0=st.integers(0, 5), ex=st.integers(0, 19), ey=st.integers(0, 19),
       seed=st.integers(0, 2**31 - 1))
@settings(max_examples=60, deadline=None)
def test_fill_reproduces_bilinear_functions_and_keeps_cast_pixels(x0, y0, ex, ey, seed):
    w, h = x0 + ex + 3, y0 + ey + 2
    rng = np.random.default_rng(seed)
    a, bx, by, bxy = rng.uniform(-1, 1, (4, 4))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    truth = (a + bx * xx[..., None] + by * yy[..., None] + bxy * (xx * yy)[..., None] / 30.0)
    x1, y1 = x0 + ex, y0 + ey
    cast = np.zeros(w * h, np.uint8)
    for (x, y) in ((x0, y0), (x1, y0), (x0, y1), (x1, y1)):
        cast[y * w + x] = 1
    rgba = np.full((w * h, 4), -7.0, np.float32)
    rgba[cast == 1] = _flat(truth)[cast == 1]
    interp = np.zeros(w * h, np.uint8)
    fill_kernel(np.array([[x0, x1, y0, y1]], np.int64), w, cast, interp, rgba)
    inside = np.zeros((h, w), bool)
    inside[y0:y1 + 1, x0:x1 + 1] = True
    inside = inside.ravel()
    # every pixel of the square is either cast or interpolated, none outside is touched
    assert ((cast == 1) | (interp == 1))[inside].all()
    assert not interp[~inside].any() and (rgba[~inside] == -7.0).all()
    # the recursion is exact on functions linear along each axis (bilinear)
    np.testing.assert_allclose(rgba[inside], _flat(truth)[inside], atol=2e-5)


def test_fill_uses_cast_pixels_inside_a_square():
    w = h = 9
    cast = np.zeros(w * h, np.uint8)
    rgba = np.zeros((w * h, 4), np.float32)
    for (x, y) in ((0, 0), (8, 0), (0, 8), (8, 8)):
        cast[y * w + x] = 1
    cast[4 * w + 4] = 1
    rgba[4 * w + 4] = 1.0          # a bright cast centre in an otherwise dark square
    interp = np.zeros(w * h, np.uint8)
    fill_kernel(np.array([[0, 8, 0, 8]], np.int64), w, cast, interp, rgba)
    img = rgba[:, 0].reshape(h, w)
    assert img[4, 4] == 1.0 and interp[4 * w + 4] == 0      # never overwritten
    assert img[2, 2] == pytest.approx(0.25) and img[4, 2] == pytest.approx(0.5)   # bilinear toward it
    assert img[0, 4] == 0.0


def test_split_and_corner_kernels():
    w, h = 17, 9
    xs, ys = np.array([0, 8, 16], np.int64), np.array([0, 8], np.int64)
    sq = np.empty((2, 4), np.int64)
    assert lattice_squares_kernel(xs, ys, sq) == 2
    assert sq.tolist() == [[0, 8, 0, 8], [8, 16, 0, 8]]
    cast = np.zeros(w * h, np.uint8)
    out = np.empty(8, np.int64)
    n = corners_to_cast_kernel(sq, w, cast, out)
    assert n == 6 and sorted(out[:n].tolist()) == [0, 8, 16, 8 * w, 8 * w + 8, 8 * w + 16]
    assert corners_to_cast_kernel(sq, w, cast, out) == 0      # never queued twice
    rgba = np.zeros((w * h, 4), np.float32)
    rgba[16, 1] = 0.25                                        # the right square's green range is 0.25
    ch = np.empty((8, 4), np.int64)
    lv = np.empty((2, 4), np.int64)
    nch, nl = split_kernel(sq, rgba, w, 1, 0.2, ch, lv)
    assert (nch, nl) == (4, 1) and lv[0].tolist() == [0, 8, 0, 8]
    assert sorted(map(tuple, ch[:4].tolist())) == [(8, 12, 0, 4), (8, 12, 4, 8), (12, 16, 0, 4), (12, 16, 4, 8)]
    assert split_kernel(sq, rgba, w, 1, 0.25, ch, lv) == (0, 2)     # range must exceed eps
    assert split_kernel(sq, rgba, w, 8, 0.0, ch, lv) == (0, 2)     # not larger than wmin
    # a square one pixel wide splits along its long axis only
    thin = np.array([[3, 4, 0, 8]], np.int64)
    rgba[8 * w + 4, 0] = 1.0
    nch, nl = split_kernel(thin, rgba, w, 1, 0.0, ch, lv)
    assert (nch, nl) == (2, 0) and ch[:2].tolist() == [[3, 4, 0, 4], [3, 4, 4, 8]]


# --------------------------------------------------------------------------- parameters
def test_parameter_validation():
    assert RefinementStep(16, 2, None).eps == 0.0
    with pytest.raises(SceneError, match="wmin must not exceed wmax"):
        RefinementStep(4, 8, 0.1)
    with pytest.raises(SceneError, match="full scale"):
        RefinementStep(8, 2, 32)          # thesis units by mistake
    with pytest.raises(SceneError, match="at least 1"):
        RefinementStep(0, 1, 0.1)
    with pytest.raises(SceneError, match="whole numbers"):
        RefinementStep(2.5, 1, 0.1)
    with pytest.raises(SceneError, match="end with wmax = 1"):
        as_schedule([(8, 2, 0.1)])
    with pytest.raises(SceneError, match="at least one"):
        as_schedule([])
    for size in ((256, 256), (512, 512), (300, 200), (1024, 768), (20, 20)):
        sch = default_schedule(*size)
        assert sch[-1].wmax == 1
        assert all(b.wmax <= a.wmax for a, b in zip(sch, sch[1:]))
    assert default_schedule(1024, 1024)[0].wmax == 2 * default_schedule(512, 512)[0].wmax


def test_ray_mask_image_and_error_helpers():
    m = np.array([[True, False], [False, True]])
    assert ray_mask_image(m).tolist() == [[255, 0], [0, 255]]
    a = np.zeros((2, 2, 4))
    b = a.copy()
    b[0, 0, 1] = 0.5
    e = image_error(a, b)
    assert e["rmse"] == pytest.approx(np.sqrt(0.25 / 12)) and e["off_fraction"] == 0.25 and e["max_abs"] == 0.5


# --------------------------------------------------------------------------- CLI
def test_cli_progressive_and_ray_mask(tmp_path, sphere):
    from PIL import Image as PILImage

    from volrend_app.cli import main

    path = tmp_path / "sphere.npy"
    np.save(path, sphere.data)
    out = tmp_path / "img.png"
    stats = tmp_path / "stats.json"
    mask = tmp_path / "mask.png"
    rc = main(["render", str(path), "-o", str(out), "--size", "40x30", "--preset", "ct-bone", "--level", "60",
               "--width", "80", "--progressive", "--ray-mask", str(mask), "--stats-json", str(stats), "--quiet"])
    assert rc == 0
    frames = sorted(tmp_path.glob("img_*.png"))
    assert len(frames) == len(default_schedule(40, 30))
    data = json.loads(stats.read_text())
    prog = data["progressive"]
    assert [f["rays_total"] for f in prog][-1] == 40 * 30
    assert all(b["rays_total"] >= a["rays_total"] for a, b in zip(prog, prog[1:]))
    masks = sorted(tmp_path.glob("mask_*.png"))
    assert len(masks) == len(frames)
    first_mask = np.asarray(PILImage.open(masks[0]))
    assert first_mask.shape == (30, 40) and set(np.unique(first_mask)) <= {0, 255}
    assert (first_mask == 255).sum() == prog[0]["rays_total"] < 40 * 30
    assert (np.asarray(PILImage.open(masks[-1])) == 255).all()
    # the final refinement frame is the full render
    full = tmp_path / "full.png"
    assert main(["render", str(path), "-o", str(full), "--size", "40x30", "--preset", "ct-bone", "--level", "60",
                 "--width", "80", "--quiet"]) == 0
    assert np.array_equal(np.asarray(PILImage.open(frames[-1])), np.asarray(PILImage.open(full)))
    # one-shot adaptive frame
    one = tmp_path / "one.png"
    assert main(["render", str(path), "-o", str(one), "--size", "40x30", "--preset", "ct-bone", "--level", "60",
                 "--width", "80", "--adaptive", "8,2,0.1", "--ray-mask", str(mask), "--quiet"]) == 0
    assert one.exists() and (np.asarray(PILImage.open(mask)) == 255).sum() < 40 * 30
    # the values are checked by RefinementStep once the core is loaded (the parser imports no core)
    assert main(["render", str(path), "-o", str(one), "--adaptive", "8,16,0.1", "--quiet"]) == 2
    assert main(["render", str(path), "-o", str(one), "--ray-mask", str(mask), "--quiet"]) == 2


def test_progressive_runs_reuse_the_sampler_buffers(sphere):
    from volrend.adaptive import progressive
    from volrend import Renderer

    r = Renderer(sphere)
    a, b = _scene(sphere), _scene(sphere, azimuth=70.0)
    frames_a = list(progressive(r, a))
    spare = r._spare_sampler
    assert spare is not None
    # a run abandoned half-way also hands its buffers back
    gen = progressive(r, b)
    next(gen)
    assert getattr(r, "_spare_sampler", None) is None  # in use by the live run
    gen.close()
    assert r._spare_sampler is spare
    frames_b = list(progressive(r, b))
    assert r._spare_sampler is spare
    np.testing.assert_array_equal(frames_b[-1].rgba, r.render(b).rgba)
    # frames already yielded are copies: the later runs did not touch them
    np.testing.assert_array_equal(frames_a[-1].rgba, r.render(a).rgba)
