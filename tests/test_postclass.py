"""Post-classification, pre-integration and jittered ray starts (issue 20), and the
analytic ground truth they are measured against."""

import io

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from volrend import Renderer
from volrend.camera import orbit_camera
from volrend.errors import SceneError
from volrend.scene import Sampling, Scene, Shading
from volrend.transfer_function import TransferFunction
from volrend.volume import Volume
from volrend_app import ground_truth as gt


def _blobs(seed, shape, spacing):
    """A few smooth Gaussian blobs (values 0 ... about 1000)."""
    rng = np.random.default_rng(seed)
    zz, yy, xx = np.meshgrid(*[np.arange(n, dtype=np.float64) for n in shape], indexing="ij")
    data = np.zeros(shape)
    for _ in range(3):
        c = rng.uniform(0.2, 0.8, 3) * np.array(shape)
        r = rng.uniform(2.0, 0.3 * min(shape))
        data += rng.uniform(400, 1000) * np.exp(-((zz - c[0]) ** 2 + (yy - c[1]) ** 2 + (xx - c[2]) ** 2) / r ** 2)
    return Volume(data.astype(np.float32), spacing=spacing)


def _ramp(low, high, color=(1.0, 0.8, 0.6)):
    return TransferFunction(((low, 0.0), (high, 0.7)), ((low, color), (high, (1.0, 1.0, 1.0))))


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 10_000), azimuth=st.floats(0, 360), level=st.floats(0.25, 0.75),
       preintegrated=st.booleans(), jitter=st.booleans(), epsilon=st.sampled_from([0.0, 0.05]),
       step=st.sampled_from([0.7, 1.0, 2.5]))
def test_skipping_equals_brute_force(seed, azimuth, level, preintegrated, jitter, epsilon, step):
    vol = _blobs(seed, (14, 20, 18), (1.0, 1.0, 1.5))
    # the iso-value a fraction of the way up the blobs' peak, so there is always a surface
    # to draw (a fixed value could lie above every blob: seed 1524 at 459)
    iso = float(level * vol.data.max())
    scene = Scene(_ramp(iso, iso + 80.0), orbit_camera(vol, azimuth=azimuth, elevation=20.0),
                  image_size=(32, 32), shading=Shading(quantized_normals=False))
    images = []
    for method in ("pyramid", "brute"):
        sampling = Sampling(classification="post", preintegrated=preintegrated, jitter=jitter, method=method,
                            epsilon=epsilon, step=step)
        images.append(Renderer(vol).render(scene.replace(sampling=sampling)))
    skip, brute = images
    np.testing.assert_array_equal(skip.rgba, brute.rgba)
    np.testing.assert_array_equal(skip.depth, brute.depth)
    assert skip.stats.ray_family == "post"
    # skipping drew no more samples than brute force, and it did skip some
    assert skip.stats.samples <= brute.stats.samples
    assert skip.rgba[..., 3].max() > 0


def _thin_shell():
    """A ball whose edge is classified by a narrow opacity peak: a thin shell in value,
    which point samples three voxels apart mostly step over."""
    phantom = gt.Phantom("ball", (gt.Layer(gt.Sphere((0.0, 0.0, 0.0), 10.0), 1000.0, width=1.5),), 500.0,
                         extent=14.0)
    vol = phantom.volume((1.0, 1.0, 1.0))
    tf = TransferFunction(((440.0, 0.0), (500.0, 0.6), (560.0, 0.0)), ((0.0, (1.0, 1.0, 1.0)),
                                                                       (1000.0, (1.0, 1.0, 1.0))))
    scene = Scene(tf, gt.side_camera(phantom, azimuth=20.0, size=(48, 48)), image_size=(48, 48),
                  shading=Shading(quantized_normals=False))
    return vol, scene


def test_preintegration_keeps_thin_shells_at_coarse_steps():
    vol, scene = _thin_shell()
    renderer = Renderer(vol)

    def render(**kw):
        return renderer.render(scene.replace(sampling=Sampling(classification="post", epsilon=0.0, **kw))).rgba

    fine = render(step=0.125)
    coarse = render(step=3.0)
    integrated = render(step=3.0, preintegrated=True)
    err_coarse = np.sqrt(np.mean((coarse - fine) ** 2))
    err_integrated = np.sqrt(np.mean((integrated - fine) ** 2))
    assert err_integrated < 0.06  # within 6 % of full scale of the fine-step image (step 3: 0.042)
    assert err_integrated < 0.5 * err_coarse  # point samples at step 3 lose the shell
    # the shell's coverage: pre-integration keeps its opacity where point samples drop it
    assert abs(integrated[..., 3].mean() - fine[..., 3].mean()) < 0.5 * abs(coarse[..., 3].mean() - fine[..., 3].mean())


def test_preintegration_table_is_rebuilt_only_when_the_step_changes():
    vol, scene = _thin_shell()
    renderer = Renderer(vol)
    post = Sampling(classification="post", preintegrated=True, step=2.0)
    renderer.render(scene.replace(sampling=post))
    renderer.render(scene.replace(sampling=post, camera=scene.camera.azimuth(30.0)))
    assert renderer.counters["preintegration"] == 1
    renderer.render(scene.replace(sampling=Sampling(classification="post", preintegrated=True, step=1.0)))
    assert renderer.counters["preintegration"] == 2
    assert renderer.counters["post_samples"] == 1


def test_jitter_is_reproducible_and_follows_the_seed():
    vol, scene = _thin_shell()

    def render(step=1.5, **kw):
        return Renderer(vol).render(scene.replace(sampling=Sampling(classification="post", step=step, **kw))).rgba

    plain = render()
    a = render(jitter=True, jitter_seed=3)
    b = render(jitter=True, jitter_seed=3)
    c = render(jitter=True, jitter_seed=4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert not np.array_equal(a, plain)
    # jitter turns aliasing into noise: the mean of a few jittered frames is nearer the
    # fine-step image than the unjittered frame is
    fine = render(step=0.125)
    mean = np.mean([render(jitter=True, jitter_seed=s) for s in range(4)], axis=0)
    assert np.sqrt(np.mean((mean - fine) ** 2)) < 0.7 * np.sqrt(np.mean((plain - fine) ** 2))


def test_scene_rejects_post_options_without_post():
    with pytest.raises(SceneError, match="need classification .post."):
        Sampling(preintegrated=True)
    with pytest.raises(SceneError, match="unknown sampling classification"):
        Sampling(classification="later")
    with pytest.raises(SceneError, match="jitter_seed"):
        Sampling(classification="post", jitter=True, jitter_seed=-1)
    vol = _blobs(0, (8, 8, 8), (1.0, 1.0, 1.0))
    with pytest.raises(SceneError, match="jitter works with blend 'composite' only"):
        Scene(_ramp(100.0, 200.0), orbit_camera(vol), blend="mip", sampling=Sampling(jitter=True))


def test_analytic_image_is_exact_on_a_sphere():
    phantom = gt.phantoms()["sphere"]
    vol = phantom.volume((2.0, 2.0, 2.0))
    cam = gt.side_camera(phantom, azimuth=0.0)
    image = gt.analytic_image(phantom, vol, cam, size=(64, 64))
    # the silhouette: a disc of radius 22 mm on 1 mm pixels (64 px over 64 mm)
    covered = (image > 0).sum()
    assert abs(covered - np.pi * 22.0 ** 2) < 2 * np.pi * 22.0
    # head-on pixel of a head light with no specular: |N·L| = L_z exactly
    from volrend.scene import Light
    sh = Shading(ambient=0.0, diffuse=1.0, specular=0.0, lights=(Light(direction=(0.0, 0.0, 1.0)),))
    lit = gt.analytic_image(phantom, vol, cam, size=(64, 64), shading=sh)
    assert lit[31:33, 31:33].min() > 0.999


def test_post_error_against_ground_truth_falls_as_the_grid_refines():
    phantom = gt.phantoms()["sphere"]
    errors = []
    for dz in (3.0, 1.5, 0.75):
        spacing = (1.0, 1.0, dz)
        scanned = phantom.scanned(spacing)
        vol = scanned.volume(spacing)
        cam = gt.side_camera(scanned, size=(64, 64))
        truth = gt.analytic_image(scanned, vol, cam, size=(64, 64))
        scene = gt.isosurface_scene(scanned, cam, size=(64, 64), sampling=Sampling(classification="post"))
        image = Renderer(vol).render(scene).rgba[..., 0]
        errors.append(gt.image_errors(image, truth, gt.terrace_frequency(vol, cam, 64)))
    rmse = [e["rmse"] for e in errors]
    assert rmse[0] > rmse[1] > rmse[2]
    assert errors[0]["terrace"] > errors[2]["terrace"]


def test_post_halves_the_error_of_pre_on_an_anisotropic_phantom():
    phantom = gt.phantoms()["skull"]
    spacing = (1.0, 1.0, 3.0)
    scanned = phantom.scanned(spacing)
    vol = scanned.volume(spacing)
    cam = gt.side_camera(scanned, size=(64, 64))
    truth = gt.analytic_image(scanned, vol, cam, size=(64, 64))
    renderer = Renderer(vol)
    rmse = {}
    for order in ("pre", "post"):
        scene = gt.isosurface_scene(scanned, cam, size=(64, 64), sampling=Sampling(classification=order))
        rmse[order] = gt.image_errors(renderer.render(scene).rgba[..., 0], truth)["rmse"]
    assert rmse["post"] < 0.5 * rmse["pre"]


def test_normal_smoothing_keeps_magnitudes_and_smooths_directions():
    """The smoothed normals' field keeps each voxel's gradient magnitude (so eq. 2.4's
    opacities do not change) and only turns its direction."""
    from volrend.stages.postclass import gaussian_smooth

    rng = np.random.default_rng(1)
    noisy = rng.normal(size=(12, 14, 16)).astype(np.float32)
    smooth = gaussian_smooth(noisy, (1.0, 1.0, 1.0))
    assert smooth.std() < 0.5 * noisy.std()
    assert abs(float(gaussian_smooth(np.full((5, 5, 5), 7.0, np.float32), (2.0, 1.0, 0.0)).mean()) - 7.0) < 1e-5
    vol, scene = _thin_shell()
    plain = Renderer(vol)
    plain.render(scene.replace(sampling=Sampling(classification="post")))
    smoothed = Renderer(vol)
    smoothed.render(scene.replace(sampling=Sampling(classification="post", normal_smoothing=1.5)))
    a = plain.stage_result("post_samples")[1:-1, 1:-1, 1:-1, 1:]
    b = smoothed.stage_result("post_samples")[1:-1, 1:-1, 1:-1, 1:]
    np.testing.assert_allclose(np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1), rtol=1e-4, atol=1e-3)
    assert not np.allclose(a, b)


def _hard_cases():
    """(name, volume, scene) of the hard cases the thesis raises, for the post path."""
    from volrend.camera import Camera
    from volrend.scene import Isosurface, IsovalueContours, RegionBoundaries, Tissue

    tissues = RegionBoundaries((Tissue(0, 0.0, 0.8), Tissue(50, 0.7, (1.0, 0.6, 0.3)), Tissue(100, 1.0, 1.0)),
                               gradient_scale=40.0)
    single = np.zeros((9, 9, 9), np.float32)
    single[4, 4, 4] = 100.0
    ball = _blobs(5, (12, 12, 12), (1.0, 1.0, 1.0))
    inside = Camera(position=tuple(ball.center), focal_point=tuple(ball.center + np.array([0.0, 1.0, 0.0])),
                    view_up=(0.0, 0.0, 1.0), parallel_projection=False, view_angle=70.0)
    iso = IsovalueContours((Isosurface(value=300.0, opacity=1.0, thickness=0.05),))
    return [
        ("single bright voxel", Volume(single), Scene(tissues, orbit_camera(Volume(single), azimuth=17.0),
                                                       image_size=(24, 24))),
        ("constant volume", Volume(np.full((6, 7, 8), 50.0, np.float32)),
         Scene(tissues, orbit_camera(Volume(np.full((6, 7, 8), 50.0, np.float32))), image_size=(16, 16))),
        ("camera inside, perspective", ball, Scene(_ramp(200.0, 300.0), inside, image_size=(24, 24))),
        ("tiny transition thickness", ball, Scene(iso, orbit_camera(ball, azimuth=40.0), image_size=(24, 24))),
        ("rays along an axis, grazing", ball, Scene(_ramp(200.0, 300.0), orbit_camera(ball), image_size=(24, 24))),
        ("anisotropic 1:20", Volume(ball.data[:, :, :3].copy(), spacing=(20.0, 1.0, 1.0)),
         Scene(_ramp(200.0, 300.0), orbit_camera(Volume(ball.data[:, :, :3].copy(), spacing=(20.0, 1.0, 1.0)),
                                                 azimuth=60.0, elevation=30.0), image_size=(24, 24))),
    ]


@pytest.mark.parametrize("case", range(6))
@pytest.mark.parametrize("preintegrated", [False, True])
def test_hard_cases_on_the_post_path(case, preintegrated):
    name, vol, scene = _hard_cases()[case]
    images = [Renderer(vol).render(scene.replace(sampling=Sampling(
        classification="post", preintegrated=preintegrated, method=method, epsilon=0.0))) for method in
        ("pyramid", "brute")]
    for img in images:
        assert np.all(np.isfinite(img.rgba)), name
        assert img.rgba.min() >= 0.0 and img.rgba.max() <= 1.0, name
        assert not np.any(np.isnan(img.depth)), name
    np.testing.assert_array_equal(images[0].rgba, images[1].rgba, err_msg=name)
    if name == "constant volume":  # no boundary anywhere: eq. 2.4 gives no opacity
        assert images[0].rgba[..., 3].max() == 0.0


def test_jitter_on_the_pre_path_is_exact_under_skipping_and_reproducible():
    """Jittered starts in the composite kernel: hierarchical enumeration still equals
    brute force (the ray bounds move with the samples), a seed reproduces its image,
    and depths stay those of the camera plane: the first sample with opacity > 0 moves
    by less than two steps (one for the shift, one for the lattice it lands on)."""
    vol = _blobs(11, (16, 18, 20), (1.0, 1.0, 1.5))
    scene = Scene(_ramp(250.0, 400.0), orbit_camera(vol, azimuth=35.0, elevation=15.0), image_size=(32, 32))

    def render(**kw):
        return Renderer(vol).render(scene.replace(sampling=Sampling(epsilon=0.0, step=1.5, **kw)))

    skip = render(jitter=True, jitter_seed=5)
    brute = render(jitter=True, jitter_seed=5, method="brute")
    np.testing.assert_allclose(skip.rgba, brute.rgba, atol=2e-6)
    np.testing.assert_array_equal(skip.rgba, render(jitter=True, jitter_seed=5).rgba)
    plain = render()
    assert not np.array_equal(skip.rgba, plain.rgba)
    seen = np.isfinite(plain.depth) & np.isfinite(skip.depth)
    assert seen.sum() > 50
    assert np.abs(skip.depth[seen] - plain.depth[seen]).max() < 2 * 1.5


def test_cli_flags(tmp_path, capsys):
    from volrend_app.cli import main

    data = tmp_path / "blobs.npz"
    np.savez(data, data=_blobs(2, (12, 14, 16), (1.0, 1.0, 1.5)).data, spacing=np.array([1.0, 1.0, 1.5]),
             units="HU", modality="CT")
    out = tmp_path / "post.png"
    assert main(["render", str(data), "-o", str(out), "--size", "24x24", "--classification", "post",
                 "--preintegrate", "--jitter", "--jitter-seed", "2", "--normal-smoothing", "1", "--quiet"]) == 0
    assert out.exists()
    bad = tmp_path / "bad.png"
    assert main(["render", str(data), "-o", str(bad), "--size", "24x24", "--preintegrate", "--quiet"]) == 2
    assert "volrend: error: --preintegrate and --normal-smoothing need --classification post" in capsys.readouterr().err
    assert not bad.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["blobs.npz", "post.png"]


def test_bench_ground_truth_section(tmp_path):
    from volrend_app import bench_accuracy

    rows = bench_accuracy.run_ground_truth((48, 48), repeats=1, threads=1, names=["sphere"], log=io.StringIO())
    labels = [label for label, _ in bench_accuracy.ground_truth_settings()]
    assert [r["label"] for r in rows] == labels * len(bench_accuracy.GROUND_TRUTH_SPACINGS)
    by = {(r["spacing"], r["label"]): r for r in rows}
    for spacing in ("1×1×1.5", "1×1×3"):
        assert by[(spacing, "post")]["rmse"] < by[(spacing, "pre (default)")]["rmse"]
        assert all(0 <= by[(spacing, label)]["terrace"] <= by[(spacing, label)]["rmse"] for label in labels)
    text = bench_accuracy.ground_truth_markdown(rows, (48, 48), 1, 1)
    assert text.startswith(bench_accuracy.GROUND_TRUTH_SECTION)
    results = tmp_path / "RESULTS.md"
    results.write_text("# Results\n\n## Other\n\nkept\n")
    bench_accuracy.replace_section(results, text, bench_accuracy.GROUND_TRUTH_SECTION)
    bench_accuracy.replace_section(results, text, bench_accuracy.GROUND_TRUTH_SECTION)
    body = results.read_text()
    assert body.count(bench_accuracy.GROUND_TRUTH_SECTION) == 1 and "kept" in body
