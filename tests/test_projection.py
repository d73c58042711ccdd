"""Intensity projections (MIP, MinIP, average, thin slab): analytic answers, exact skipping
against brute force, slab bounds in millimetres."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from volrend import Renderer, Sampling, Scene
from volrend.camera import Camera, orbit_camera
from volrend.errors import SceneError
from volrend._kernels.projection import FRACTION_BITS, _axis_advance, _axis_start, _value_at, project_rays
from volrend.rays.projection import box_row_spans, window_gray
from volrend.scene import RegionBoundaries, Tissue
from volrend.volume import Volume


def _window_classification(level, width):
    lo, hi = level - width / 2, level + width / 2
    return RegionBoundaries((Tissue(lo, 0.0), Tissue(hi, 1.0)), window=(level, width))


def _down_z(vol, size):
    """An orthographic camera looking down -z whose pixel centres fall on voxel centres and
    whose samples (step 1) fall on the slices."""
    nz, ny, nx = vol.shape
    cx, cy = (nx - 1) / 2.0, (ny - 1) / 2.0
    cam = Camera(position=(cx, cy, nz + 6.0), focal_point=(cx, cy, 0.0), view_up=(0.0, 1.0, 0.0),
                 parallel_projection=True, parallel_scale=ny / 2.0)
    assert size == (nx, ny)
    return cam


def _pixel_voxels(cam, vol, w, h):
    """The (j, i) voxel under each pixel's ray, (h, w) each."""
    fwd, right, up = cam.basis()
    hw, hh = cam.half_extents(w, h)
    u = ((np.arange(w) + 0.5) / w) * 2 - 1
    v = 1 - ((np.arange(h) + 0.5) / h) * 2
    uu, vv = np.meshgrid(u, v)
    pts = np.asarray(cam.position)[None, None, :] + uu[..., None] * hw * right + vv[..., None] * hh * up
    idx = np.rint(pts @ vol.world_to_index_matrix()[:3, :3].T + vol.world_to_index_matrix()[:3, 3]).astype(int)
    return idx[..., 1], idx[..., 0]


def _project(renderer, scene):
    """The raw projected values (data units), depths and counts of every pixel."""
    prepared = renderer.prepare(scene)
    w, h = scene.image_size
    pixels = np.arange(w * h, dtype=np.int64)
    value = np.empty(w * h, np.float32)
    depth = np.empty(w * h, np.float32)
    counts = np.empty((w * h, 3), np.int32)
    prepared.family.project(prepared.inputs, pixels, value, depth, counts, False)
    return value.reshape(h, w), depth.reshape(h, w), counts.reshape(h, w, 3)


@pytest.mark.parametrize("blend, reduce", [("mip", np.max), ("minip", np.min), ("average", np.mean)])
def test_projection_along_an_axis_is_the_reduction_of_the_voxel_column(blend, reduce):
    rng = np.random.default_rng(4)
    data = rng.uniform(-500, 1500, (9, 12, 10)).astype(np.float32)
    vol = Volume(data)
    size = (10, 12)
    cam = _down_z(vol, size)
    # a window wide enough that no value sits at the floor or ceiling
    scene = Scene(_window_classification(500.0, 4000.0), cam, image_size=size, blend=blend,
                  sampling=Sampling(step=1.0))
    r = Renderer(vol)
    value, depth, counts = _project(r, scene)
    j, i = _pixel_voxels(cam, vol, *size)
    expected = reduce(data[:, j, i], axis=0)
    np.testing.assert_allclose(value, expected, rtol=0, atol=2e-3 if blend == "average" else 1e-3)
    if blend != "average":  # the depth is the chosen voxel's: its distance from the camera plane
        k = (np.argmax if blend == "mip" else np.argmin)(data[:, j, i], axis=0)
        np.testing.assert_allclose(depth, (vol.shape[0] + 6.0) - k, atol=1e-4)
    assert np.all(counts[..., 0] == vol.shape[0] if blend == "average" else counts[..., 0] <= vol.shape[0])
    img = r.render(scene)
    np.testing.assert_allclose(img.rgba[..., 0], window_gray(expected, (500.0, 4000.0)), atol=1e-5)
    assert img.stats.ray_family == "projection"
    # a projection reads no gradient, opacity or colour
    assert all(img.stats.stages[s] == "skipped" for s in ("gradient", "opacity", "color", "pyramid"))


def test_minip_of_a_lung_phantom_finds_the_air():
    # a soft-tissue body (40 HU) with two air-filled lungs (-850 HU) holding small vessels (+100 HU)
    z, y, x = np.mgrid[0:24, 0:40, 0:48].astype(np.float32)
    body = ((x - 23.5) / 22) ** 2 + ((y - 19.5) / 17) ** 2 <= 1
    lung_l = ((x - 13) / 7) ** 2 + ((y - 19.5) / 11) ** 2 + ((z - 11.5) / 9) ** 2 <= 1
    lung_r = ((x - 34) / 7) ** 2 + ((y - 19.5) / 11) ** 2 + ((z - 11.5) / 9) ** 2 <= 1
    data = np.where(body, 40.0, -1000.0).astype(np.float32)
    data[lung_l | lung_r] = -850.0
    data[(np.abs(x - 13) < 1) & (np.abs(y - 19.5) < 1) & lung_l] = 100.0  # a vessel along z in the left lung
    # the body is surrounded by air: look at it from above, through a slab inside the body
    vol = Volume(data)
    cam = _down_z(vol, (48, 40))
    cam = Camera(position=cam.position, focal_point=(cam.focal_point[0], cam.focal_point[1], 11.5),
                 view_up=cam.view_up, parallel_scale=cam.parallel_scale)
    # a window whose ceiling (200 HU) lies above every value: values at or above it would not count
    scene = Scene(_window_classification(-400.0, 1200.0), cam, image_size=(48, 40), blend="minip", slab=12.0)
    value, _, _ = _project(Renderer(vol), scene)
    j, i = _pixel_voxels(cam, vol, 48, 40)
    in_slab = slice(6, 18)  # z from 5.5 to 17.5: voxels 6..17
    expected = data[in_slab][:, j, i].min(axis=0)
    np.testing.assert_allclose(value, expected, atol=1e-3)
    air = (data == -850.0)[in_slab][:, j, i].any(axis=0)  # rays through lung air (not only the vessel)
    assert air.sum() > 100 and np.all(value[air] == -850.0)
    assert np.all(value[body[0][j, i] & ~air] >= 40.0)


SIZES = st.sampled_from([(5, 7, 9), (12, 10, 8), (17, 13, 7), (1, 9, 9)])


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), shape=SIZES, az=st.floats(-180, 180), el=st.floats(-89, 89),
       persp=st.booleans(), blend=st.sampled_from(["mip", "minip", "attenuated-mip"]),
       step=st.sampled_from([0.4, 1.0, 1.6]),
       interpolation=st.sampled_from(["trilinear", "nearest"]),
       spacing=st.sampled_from([(1, 1, 1), (1, 1, 3.0), (0.5, 2, 1)]), level=st.floats(-200, 600))
def test_cell_skipping_gives_the_brute_force_projection_exactly(seed, shape, az, el, persp, blend, step,
                                                               interpolation, spacing, level):
    rng = np.random.default_rng(seed)
    data = np.zeros(shape, np.float32)
    zz, yy, xx = np.meshgrid(*[np.arange(s) for s in shape], indexing="ij")
    for _ in range(4):  # blobs of random height on a noisy floor
        c = [rng.uniform(0, s - 1) for s in shape]
        d2 = (zz - c[0]) ** 2 + (yy - c[1]) ** 2 + (xx - c[2]) ** 2
        data += rng.uniform(-400, 1000) * np.exp(-d2 / rng.uniform(1, 9))
    data += rng.normal(0, 20, shape).astype(np.float32)
    vol = Volume(data, spacing=spacing)
    cam = orbit_camera(vol, azimuth=az, elevation=el, perspective=persp, zoom=1.2)
    cls = _window_classification(level, 700.0)
    fast = Scene(cls, cam, image_size=(23, 19), blend=blend, sampling=Sampling(step=step, interpolation=interpolation))
    brute = fast.replace(sampling=Sampling(step=step, interpolation=interpolation, method="brute"))
    r = Renderer(vol)
    a, b = r.render(fast), r.render(brute)
    np.testing.assert_array_equal(a.rgba, b.rgba)
    np.testing.assert_array_equal(a.depth, b.depth)
    assert a.stats.samples <= b.stats.samples


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), az=st.floats(-180, 180), el=st.floats(-89, 89), persp=st.booleans(),
       blend=st.sampled_from(["mip", "minip"]), levels=st.sampled_from([3, 6, 40]))
def test_plateaus_keep_the_first_sample_of_a_tie(seed, az, el, persp, blend, levels):
    # a volume of many coarse (16-voxel) cells whose values take a few levels only, on
    # plateaus, so the extreme is reached in several cells at once: the seed's samples are
    # drawn before those in front of them and every sample's fine cell is tested against
    # the tie, and the image and the depth must still be brute force's
    rng = np.random.default_rng(seed)
    shape = (37, 41, 45)
    coarse = rng.integers(0, levels, size=(4, 4, 4)).astype(np.float32)
    data = np.kron(coarse, np.ones((10, 11, 12), np.float32))[:shape[0], :shape[1], :shape[2]] * 100.0
    vol = Volume(np.ascontiguousarray(data), spacing=(1.0, 0.8, 1.3))
    cam = orbit_camera(vol, azimuth=az, elevation=el, perspective=persp, zoom=1.1)
    cls = _window_classification(0.5 * (levels - 1) * 100.0, levels * 100.0)
    fast = Scene(cls, cam, image_size=(29, 23), blend=blend)
    r = Renderer(vol)
    a, b = r.render(fast), r.render(fast.replace(sampling=Sampling(method="brute")))
    np.testing.assert_array_equal(a.rgba, b.rgba)
    np.testing.assert_array_equal(a.depth, b.depth)
    assert a.stats.samples < b.stats.samples


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), az=st.floats(-180, 180), el=st.floats(-89, 89), persp=st.booleans(),
       zoom=st.sampled_from([0.4, 1.0, 2.5, 9.0]), inside=st.booleans(),
       size=st.sampled_from([(31, 17), (24, 40), (9, 9)]), blend=st.sampled_from(["mip", "minip", "average"]))
def test_the_box_footprint_leaves_out_only_rays_that_miss(seed, az, el, persp, zoom, inside, size, blend):
    # the rays outside each row's span are written as misses without a look: the image,
    # depth and counts must be those of casting every pixel's ray, for views from afar, close
    # up (the box past the image's edges) and, in perspective, from inside the box
    rng = np.random.default_rng(seed)
    vol = Volume(rng.normal(0, 100, (7, 11, 13)).astype(np.float32), spacing=(1.0, 0.7, 1.9))
    cam = orbit_camera(vol, azimuth=az, elevation=el, perspective=persp, zoom=zoom)
    if inside and persp:
        cam = Camera(position=(4.0, 3.0, 5.0), focal_point=(9.0, 3.5, 6.0), view_up=(0.0, 0.0, 1.0),
                     parallel_projection=False, view_angle=60.0)
    scene = Scene(_window_classification(0.0, 300.0), cam, image_size=size, blend=blend)
    prepared = Renderer(vol).prepare(scene)
    inputs = prepared.inputs
    w, h = size
    pixels = np.arange(w * h, dtype=np.int64)
    out = {}
    for name, spans in (("footprint", inputs.row_spans), ("every ray", None)):
        value, depth, counts = np.empty(w * h, np.float32), np.empty(w * h, np.float32), np.empty((w * h, 3), np.int32)
        project_rays(inputs.values, inputs.ranges, inputs.coarse, inputs.shift, inputs.coarse_shift, inputs.skip,
                     inputs.mode,
                     inputs.nearest, inputs.camera, inputs.world_to_index, w, h, pixels, inputs.step_world,
                     inputs.slab, inputs.floor, value, depth, counts, 64, False, inputs.window[1],
                     inputs.attenuation, spans)
        out[name] = (value, depth, counts)
    for a, b in zip(out["footprint"], out["every ray"]):
        np.testing.assert_array_equal(a, b)


def test_a_step_beyond_the_fixed_point_range_is_refused_before_any_ray():
    vol = Volume(np.zeros((5, 6, 7), np.float32))
    inputs = Renderer(vol).prepare(Scene(_window_classification(0.0, 300.0), orbit_camera(vol), image_size=(8, 8),
                                         blend="mip")).inputs
    value = np.full(64, 7.0, np.float32)
    depth, counts = np.empty(64, np.float32), np.empty((64, 3), np.int32)
    with pytest.raises(ValueError, match="2\\*\\*24 voxels"):
        project_rays(inputs.values, inputs.ranges, inputs.coarse, inputs.shift, inputs.coarse_shift, True,
                     inputs.mode, False, inputs.camera, inputs.world_to_index, 8, 8, np.arange(64, dtype=np.int64),
                     1e9, inputs.slab, inputs.floor, value, depth, counts, 64, False)
    assert np.all(value == 7.0)  # nothing written


def test_the_box_footprint_spans_a_distant_volume_s_rows_only():
    vol = Volume(np.zeros((20, 20, 20), np.float32))
    cam = orbit_camera(vol, azimuth=30.0, elevation=20.0, zoom=0.5)  # the box in the image's middle
    camera = cam.ray_parameters(64, 64)
    spans = box_row_spans(camera, np.ascontiguousarray(vol.world_to_index_matrix()[:3]), vol.shape, 64, 64)
    rows = spans[:, 1] >= spans[:, 0]
    assert 10 < rows.sum() < 50 and np.all(spans[rows, 1] - spans[rows, 0] < 50)
    close = orbit_camera(vol, azimuth=30.0, elevation=20.0, zoom=4.0)  # the box past every edge
    spans = box_row_spans(close.ray_parameters(64, 64), np.ascontiguousarray(vol.world_to_index_matrix()[:3]),
                          vol.shape, 64, 64)
    assert np.all(spans[:, 0] == 0) and np.all(spans[:, 1] == 63)


# positions and steps of any size, and round ones (on cell boundaries, steps of whole cells
# or their halves): the walk must settle exact hits of a boundary as the shift does
_ROUND = st.sampled_from([0, 1, 1 << 30, 1 << 31, 3 << 30, 1 << 32, (1 << 32) - 1, 1 << 33, 1 << 34, 1 << 36, 1 << 37])
_STARTS = st.one_of(st.integers(0, 300 << 32), st.builds(lambda c, r: (c << 32) + r, st.integers(0, 300), _ROUND))
_STEPS = st.one_of(st.integers(-(20 << 32), 20 << 32),
                   st.builds(lambda r, sign: sign * r, _ROUND, st.sampled_from([-1, 1])))


@settings(max_examples=300, deadline=None)
@given(start=_STARTS, step=_STEPS, shift=st.sampled_from([1, 2, 4, 5]), base=st.integers(0, 50),
       count=st.integers(1, 300))
def test_the_integer_walk_s_spans_hold_exactly_the_samples_of_their_cell(start, step, shift, base, count):
    # positions p(j) = start + (j - base) step, fixed point; cells of 2**shift voxels
    s = FRACTION_BITS + shift
    end = base + count
    cell, next_, rest, size, whole, part, direction = _axis_start(start, step, s, base)
    k = base
    walked = []
    while k < end:
        k_next = min(next_, end)
        assert k_next > k
        walked.append((cell, k, k_next))
        k = k_next
        cell, next_, rest = _axis_advance(cell, next_, rest, size, whole, part, direction, k)
    cells = [(start + (j - base) * step) >> s for j in range(base, end)]  # Python's exact integers
    expected = []
    for j, c in enumerate(cells, start=base):
        if expected and expected[-1][0] == c:
            expected[-1] = (c, expected[-1][1], j + 1)
        else:
            expected.append((c, j, j + 1))
    assert walked == expected


def test_fixed_point_positions_give_the_trilinear_value_of_the_point():
    rng = np.random.default_rng(3)
    values = rng.normal(size=(6, 7, 8)).astype(np.float32)
    flat = values.reshape(-1)
    for _ in range(50):
        point = rng.uniform(0.0, 1.0, 3) * (np.array(values.shape[::-1]) - 1.001)  # x, y, z
        fixed = [int(round(c * 2.0 ** FRACTION_BITS)) for c in point]
        ix, iy, iz = (int(c) for c in point)
        wx, wy, wz = (float(np.float32(c - int(c))) for c in point)
        cube = values[iz:iz + 2, iy:iy + 2, ix:ix + 2].astype(np.float64)
        expected = (cube[0, 0, 0] * (1 - wx) * (1 - wy) * (1 - wz) + cube[0, 0, 1] * wx * (1 - wy) * (1 - wz)
                    + cube[0, 1, 0] * (1 - wx) * wy * (1 - wz) + cube[0, 1, 1] * wx * wy * (1 - wz)
                    + cube[1, 0, 0] * (1 - wx) * (1 - wy) * wz + cube[1, 0, 1] * wx * (1 - wy) * wz
                    + cube[1, 1, 0] * (1 - wx) * wy * wz + cube[1, 1, 1] * wx * wy * wz)
        got = _value_at(flat, fixed[0], fixed[1], fixed[2], np.uint64(values.shape[2]),
                        np.uint64(values.shape[1] * values.shape[2]), False)
        assert got == pytest.approx(expected, abs=1e-5)


def test_cell_skipping_is_exact_on_the_ct_and_draws_far_fewer_samples():
    from volrend import data

    vol = data.load_ct_head()
    cls = _window_classification(900.0, 2200.0)
    for blend in ("mip", "minip", "attenuated-mip"):  # the attenuated MIP passes over the cells at the floor
        scene = Scene(cls, orbit_camera(vol, azimuth=35, elevation=10), image_size=(96, 80), blend=blend)
        r = Renderer(vol)
        fast = r.render(scene)
        brute = r.render(scene.replace(sampling=Sampling(method="brute")))
        np.testing.assert_array_equal(fast.rgba, brute.rgba)
        np.testing.assert_array_equal(fast.depth, brute.depth)
        assert fast.stats.samples < 0.5 * brute.stats.samples and fast.stats.cells > 0


@pytest.mark.parametrize("blend, share", [("minip", 0.28), ("mip", 0.27)])
def test_the_row_neighbours_seed_keeps_the_ct_projection_exact_with_a_quarter_of_the_samples(blend, share):
    # the head's air at a MinIP window: each ray starts from its own samples beside its row
    # neighbour's chosen one and stops at the volume's extreme (the scanner's floor).  Without
    # them the kernel drew 31 % (MinIP) and 29 % (MIP) of brute force's samples here
    from volrend import data

    vol = data.load_ct_head()
    scene = Scene(_window_classification(-500.0, 1500.0), orbit_camera(vol, azimuth=35, elevation=10),
                  image_size=(256, 256), blend=blend)
    r = Renderer(vol)
    fast = r.render(scene)
    brute = r.render(scene.replace(sampling=Sampling(method="brute")))
    np.testing.assert_array_equal(fast.rgba, brute.rgba)
    np.testing.assert_array_equal(fast.depth, brute.depth)
    assert fast.stats.samples < share * brute.stats.samples


@pytest.mark.parametrize("spacing", [(1.0, 1.0, 1.0), (0.8, 0.8, 2.5)])
@pytest.mark.parametrize("az, el", [(0.0, 0.0), (37.0, 21.0), (-120.0, -40.0)])
def test_slab_bounds_are_exact_in_millimetres(spacing, az, el):
    # the data value is the world coordinate along the view direction (a linear ramp,
    # which trilinear interpolation reproduces exactly): MIP picks the deepest sample in
    # the slab, MinIP the nearest; both must lie within half a step inside the faces
    shape = (24, 26, 28)
    vol0 = Volume(np.zeros(shape, np.float32), spacing=spacing)
    cam = orbit_camera(vol0, azimuth=az, elevation=el)
    fwd, _, _ = cam.basis()
    k, j, i = np.mgrid[0:shape[0], 0:shape[1], 0:shape[2]]
    world = np.stack([i, j, k], axis=-1) @ vol0.index_to_world_matrix()[:3, :3].T + vol0.index_to_world_matrix()[:3, 3]
    ramp = ((world - np.asarray(cam.position)) @ fwd).astype(np.float32)  # depth from the camera plane, mm
    vol = Volume(ramp, spacing=spacing)
    focal_depth = float((np.asarray(cam.focal_point) - np.asarray(cam.position)) @ fwd)
    thickness = 9.0
    step_world = min(spacing)
    for blend, face in (("mip", focal_depth + thickness / 2), ("minip", focal_depth - thickness / 2)):
        scene = Scene(_window_classification(focal_depth, 100.0), cam, image_size=(20, 20), blend=blend,
                      slab=thickness)
        value, depth, counts = _project(Renderer(vol), scene)
        hit = counts[..., 1] > 0
        # no counted sample outside the slab, anywhere
        assert np.all(depth[hit] >= focal_depth - thickness / 2 - 1e-4)
        assert np.all(depth[hit] <= focal_depth + thickness / 2 + 1e-4)
        # the central rays cross the whole slab inside the volume, where the ramp is exact:
        # the chosen sample's value is its depth, within a step of the slab's face
        centre = (slice(9, 11), slice(9, 11))
        assert hit[centre].all()
        np.testing.assert_allclose(value[centre], depth[centre], atol=2e-3)
        assert np.all(np.abs(depth[centre] - face) <= step_world + 1e-3)
    # compositing in a slab: no sample outside it (the depth of the first sample with α > 0)
    comp = Scene(_window_classification(focal_depth, 100.0), cam, image_size=(20, 20), slab=thickness)
    img = Renderer(vol).render(comp)
    seen = np.isfinite(img.depth)
    assert seen.any() and np.all(img.depth[seen] >= focal_depth - thickness / 2 - 1e-3)


def test_bad_blend_and_slab_are_refused_in_one_line():
    vol = Volume(np.zeros((4, 4, 4), np.float32))
    cls = _window_classification(0.0, 10.0)
    with pytest.raises(SceneError, match="unknown blend mode 'max'.*valid: composite, mip, minip, average"):
        Scene(cls, orbit_camera(vol), blend="max")
    with pytest.raises(SceneError, match="slab must be a positive thickness"):
        Scene(cls, orbit_camera(vol), blend="mip", slab=-2)
    with pytest.raises(SceneError, match="needs sampling method 'pyramid'"):
        Scene(cls, orbit_camera(vol), slab=5.0, sampling=Sampling(method="brute"))


def test_blend_and_slab_from_the_command_line_and_a_scene_file(tmp_path):
    import json

    from conftest import SAMPLE_CT
    from volrend_app.cli import main

    stats = tmp_path / "s.json"
    assert main(["render", str(SAMPLE_CT), "--preset", "ct-mip", "--slab", "40", "--size", "48x40", "-o",
                 str(tmp_path / "m.png"), "--quiet", "--stats-json", str(stats)]) == 0
    rec = json.loads(stats.read_text())
    assert rec["blend"] == "mip" and rec["slab"] == 40.0  # the preset's blend, the slab in mm
    assert main(["render", str(SAMPLE_CT), "--blend", "minip", "--size", "32x32", "-o", str(tmp_path / "n.png"),
                 "--quiet", "--stats-json", str(stats)]) == 0
    assert json.loads(stats.read_text())["blend"] == "minip"
    scene = tmp_path / "s.toml"
    scene.write_text(f'volume = "{SAMPLE_CT}"\npreset = "ct-bone"\nblend = "average"\nslab = 20.0\nsize = [24, 24]\n')
    from volrend.scenefile import load_scene_file

    sf = load_scene_file(scene)
    assert sf.scene.blend == "average" and sf.scene.slab == 20.0
    with pytest.raises(SystemExit) as exc:  # argparse's one-line error, exit status 2
        main(["render", str(SAMPLE_CT), "--blend", "max", "-o", str(tmp_path / "x.png")])
    assert exc.value.code == 2


@pytest.mark.parametrize("attenuation", [0.0, 0.05, 0.5])
def test_attenuated_mip_along_an_axis_is_the_dimmed_maximum_of_the_voxel_column(attenuation):
    # napari's attenuated MIP, by its definition along each voxel column (front = the
    # highest z, the camera's side): v = the window's gray of each value, each dimmed by
    # exp(-attenuation x the sum of the v in front of it); the image is the greatest
    rng = np.random.default_rng(11)
    data = rng.uniform(-500, 1500, (14, 12, 10)).astype(np.float32)
    vol = Volume(data)
    size = (10, 12)
    cam = _down_z(vol, size)
    level, width = 300.0, 1600.0  # some values below the floor (gray 0), some above the ceiling (gray 1)
    scene = Scene(_window_classification(level, width), cam, image_size=size, blend="attenuated-mip",
                  sampling=Sampling(step=1.0), attenuation=attenuation)
    r = Renderer(vol)
    value, depth, counts = _project(r, scene)
    j, i = _pixel_voxels(cam, vol, *size)
    v = np.clip((data[::-1, j, i].astype(np.float64) - (level - width / 2)) / width, 0.0, 1.0)  # front to back
    dimmed = v * np.exp(-attenuation * (np.cumsum(v, axis=0) - v))
    np.testing.assert_allclose(value, dimmed.max(axis=0), rtol=0, atol=1e-5)
    k = vol.shape[0] - 1 - np.argmax(dimmed, axis=0)  # the slice of the first sample of the maximum
    np.testing.assert_allclose(depth, (vol.shape[0] + 6.0) - k, atol=1e-4)
    assert np.all(counts[..., 0] <= vol.shape[0])
    if attenuation >= 0.5:  # the rays stop once nothing behind can be bright enough: exactly, as above
        assert counts[..., 0].mean() < vol.shape[0]
    img = r.render(scene)
    np.testing.assert_allclose(img.rgba[..., 0], dimmed.max(axis=0), atol=1e-5)  # the value is the gray


def test_attenuated_mip_without_attenuation_is_the_mip_and_more_attenuation_only_darkens(ct_volume):
    level, width = 900.0, 2200.0
    cls = _window_classification(level, width)
    cam = orbit_camera(ct_volume, azimuth=40.0, elevation=10.0)
    r = Renderer(ct_volume)
    mip = r.render(Scene(cls, cam, image_size=(64, 64), blend="mip")).rgba
    images = [r.render(Scene(cls, cam, image_size=(64, 64), blend="attenuated-mip", attenuation=a)).rgba
              for a in (0.0, 0.02, 0.2)]
    np.testing.assert_allclose(images[0], mip, atol=1e-6)
    assert np.all(images[1] <= images[0] + 1e-7) and np.all(images[2] <= images[1] + 1e-7)
    assert images[2][..., 0].mean() < 0.9 * images[0][..., 0].mean()  # it does dim: the face hides the skull behind


def test_attenuated_mip_from_the_command_line_and_a_scene_file(tmp_path):
    import json

    from conftest import SAMPLE_CT
    from volrend.scenefile import load_scene_file
    from volrend_app.cli import main

    stats = tmp_path / "s.json"
    assert main(["render", str(SAMPLE_CT), "--preset", "ct-mip", "--blend", "attenuated-mip", "--attenuation", "0.2",
                 "--size", "32x32", "-o", str(tmp_path / "a.png"), "--quiet", "--stats-json", str(stats)]) == 0
    rec = json.loads(stats.read_text())
    assert rec["blend"] == "attenuated-mip" and rec["attenuation"] == 0.2
    scene = tmp_path / "s.toml"
    scene.write_text(f'volume = "{SAMPLE_CT}"\npreset = "ct-mip"\nblend = "attenuated-mip"\nattenuation = 0.3\n'
                     'size = [24, 24]\n')
    sf = load_scene_file(scene)
    assert sf.scene.blend == "attenuated-mip" and sf.scene.attenuation == 0.3
    with pytest.raises(SystemExit) as exc:  # argparse's one-line error, exit status 2
        main(["render", str(SAMPLE_CT), "--blend", "attenuated-mip", "--attenuation", "-1", "-o", str(tmp_path / "x.png")])
    assert exc.value.code == 2
    vol = Volume(np.zeros((4, 4, 4), np.float32))
    for bad in (-0.5, float("nan"), "strong"):
        with pytest.raises(SceneError, match="attenuation must be a finite number >= 0"):
            Scene(_window_classification(0.0, 10.0), orbit_camera(vol), blend="attenuated-mip", attenuation=bad)
