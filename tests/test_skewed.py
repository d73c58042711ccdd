"""Skewed grids (issue 17, item 3): a general index -> world affine in the Volume, the
gradient through the inverse transpose (in float64, issue 19), skewed CCP4 cells."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from volrend import Renderer, Scene, orbit_camera
from volrend._kernels.voxel import gradient_kernel, sheared_gradient_kernel
from volrend.errors import ReaderError, VolumeError
from volrend.registry import load_volume
from volrend.scene import IsovalueContours, Isosurface, RegionOfInterest, Sampling
from volrend.volume import Volume

BETA = np.radians(110.0)  # a monoclinic cell's beta
FLT_MAX = float(np.finfo(np.float32).max)


def _monoclinic(spacing, shape):
    """Index -> world matrix of a monoclinic grid (beta = 110 degrees) centred on the origin."""
    affine = np.eye(4)
    affine[:3, :3] = np.array([[1.0, 0.0, np.cos(BETA)], [0.0, 1.0, 0.0], [0.0, 0.0, np.sin(BETA)]]) * spacing
    affine[:3, 3] = -affine[:3, :3] @ ((np.array(shape[::-1]) - 1) / 2)
    return affine


def _world_positions(affine, shape):
    nz, ny, nx = shape
    k, j, i = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    return np.stack([i, j, k], axis=-1) @ affine[:3, :3].T + affine[:3, 3]


# ------------------------------------------------------------------------ the Volume
def test_affine_volume_keeps_its_matrix_and_derives_spacing_and_direction():
    affine = _monoclinic(0.8, (4, 5, 6))
    affine[:3, 3] += (1.0, -2.0, 3.0)
    vol = Volume(np.zeros((4, 5, 6)), affine=affine)
    np.testing.assert_allclose(vol.index_to_world_matrix(), affine, atol=1e-15)
    np.testing.assert_allclose(vol.world_to_index_matrix() @ affine, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(vol.spacing, (0.8, 0.8, 0.8))
    assert vol.skewed and vol.axis_angles == pytest.approx((90.0, 110.0, 90.0))
    # the cell box's corners are the affine's images of the index box [-0.5, n - 0.5]
    corners = vol.bounds_corners()
    np.testing.assert_allclose(corners[7], affine[:3, :3] @ (5.5, 4.5, 3.5) + affine[:3, 3])
    # copies (dataclasses.replace, as resampling does) keep the skewed geometry
    copy = dataclasses.replace(vol, data=np.ones((4, 5, 6)))
    np.testing.assert_allclose(copy.index_to_world_matrix(), affine, atol=1e-15)
    # an orthogonal grid given as an affine is not skewed, and equals the spacing form
    ortho = np.diag([0.5, 2.0, 3.0, 1.0])
    assert not Volume(np.zeros((2, 2, 2)), affine=ortho).skewed
    np.testing.assert_allclose(Volume(np.zeros((2, 2, 2)), affine=ortho).index_to_world_matrix(),
                               Volume(np.zeros((2, 2, 2)), spacing=(0.5, 2.0, 3.0)).index_to_world_matrix())


@pytest.mark.parametrize("affine, message", [
    (np.diag([1.0, 1.0, 0.0, 1.0]), "affine is singular"),
    (np.array([[1.0, 1.0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "affine is singular"),
    (np.array([[1.0, 2.0, 3.0, 0], [2.0, 4.0, 6.0001, 0], [0, 0, 1e-9, 0], [0, 0, 0, 1]]), "affine is singular"),
    (np.full((4, 4), np.inf), "affine must be finite"),
    (np.eye(3), "4x4"),
    (np.diag([1.0, 1.0, 1.0, 2.0]), "last row"),
])
def test_bad_affines_are_named(affine, message):
    with pytest.raises(VolumeError, match=message):
        Volume(np.zeros((2, 2, 2)), affine=affine)


def test_affine_and_spacing_together_are_refused():
    with pytest.raises(VolumeError, match="either as affine or as spacing"):
        Volume(np.zeros((2, 2, 2)), spacing=(2, 2, 2), affine=np.eye(4))


# ------------------------------------------------------------------------ the gradient
def test_sheared_gradient_of_a_linear_field_is_exact_in_world_space():
    # f = w . x on a triclinic grid: central differences are exact, so A^-T must give w
    linear = np.array([[0.9, 0.2, -0.3], [0.0, 1.1, 0.25], [0.0, 0.0, 0.7]])
    affine = np.eye(4)
    affine[:3, :3] = linear
    w = np.array([0.3, -1.2, 2.0])
    data = (_world_positions(affine, (5, 6, 7)) @ w).astype(np.float64)
    out = np.empty(data.shape + (3,), np.float32)
    sheared_gradient_kernel(data.astype(np.float32), linear, out)
    np.testing.assert_allclose(out.reshape(-1, 3), np.broadcast_to(w, (5 * 6 * 7, 3)), atol=2e-5)
    # dividing the index differences by the axis lengths (the orthogonal formula) is wrong here
    naive = np.empty_like(out)
    gradient_kernel(data.astype(np.float32), *np.linalg.norm(linear, axis=0), naive)
    assert np.abs(naive[2, 2, 2] - w).max() > 0.1


def test_axis_aligned_path_is_the_orthogonal_arithmetic_bit_for_bit():
    data = np.random.default_rng(3).normal(size=(5, 6, 7)).astype(np.float32)
    plain, through = np.empty(data.shape + (3,), np.float32), np.empty(data.shape + (3,), np.float32)
    gradient_kernel(data, 0.7, 1.3, 2.1, plain)
    sheared_gradient_kernel(data, np.diag([0.7, 1.3, 2.1]), through)
    np.testing.assert_array_equal(plain, through)


def test_gradient_of_values_near_float32_max_stays_finite_with_its_direction():
    # a ramp from -3e38 to +3e38 along x with a smaller one along y: float32 central
    # differences overflow to inf; the float64 kernel keeps direction and clamps the size
    nz, ny, nx = 3, 4, 5
    x = np.linspace(-1.0, 1.0, nx)[None, None, :]
    y = np.linspace(-1.0, 1.0, ny)[None, :, None]
    data = np.broadcast_to(2.5e38 * x + 0.5e38 * y, (nz, ny, nx)).astype(np.float32)
    with np.errstate(over="ignore"):
        assert np.isinf(data[0, 0, -1] - data[0, 0, 0])  # float32 differences overflow
    for linear in (np.diag([0.25, 0.5, 1.0]), _monoclinic(0.25, (nz, ny, nx))[:3, :3]):
        out = np.empty(data.shape + (3,), np.float32)
        sheared_gradient_kernel(data, np.ascontiguousarray(linear), out)
        assert np.all(np.isfinite(out)) and np.abs(out).max() == pytest.approx(FLT_MAX, rel=1e-6)
        # the direction of the float64 truth, A^-T (df/di, df/dj, df/dk)
        truth = np.linalg.inv(linear).T @ np.array([2.5e38 * 2 / (nx - 1), 0.5e38 * 2 / (ny - 1), 0.0])
        got = out[1, 1, 2].astype(np.float64)
        cosine = got @ truth / (np.linalg.norm(got) * np.linalg.norm(truth))
        assert cosine == pytest.approx(1.0, abs=1e-6)
    # rendered end to end: finite pixels, and the surface at 0 is there
    vol = Volume(np.ascontiguousarray(np.broadcast_to(2.5e38 * x, (6, 6, 5))), spacing=(0.25, 0.5, 1.0))
    img = Renderer(vol).render(Scene(IsovalueContours((Isosurface(0.0, 1.0, 1.0),)),
                                     orbit_camera(vol, view_direction=(1, 0, 0)), image_size=(12, 12)))
    assert np.all(np.isfinite(img.rgba)) and img.rgba[6, 6, 3] > 0.5
    assert np.all(np.isfinite(img.depth[img.rgba[..., 3] > 0]))


# ------------------------------------------------------------------------ rendering
SEMI_AXES = np.array([9.0, 6.0, 4.5])  # mm: the ellipsoid of the phantom
SPACING = 0.8


def _ellipsoid(affine, shape) -> Volume:
    """The analytic field max(1 - |x / semi-axes|^2, -1) sampled at every voxel's world
    position (both grids reach the floor, so they share the value range)."""
    p = _world_positions(affine, shape)
    field = np.maximum(1.0 - np.sum((p / SEMI_AXES) ** 2, axis=-1), -1.0)
    return Volume(field.astype(np.float32), affine=affine)


@pytest.fixture(scope="module")
def phantoms():
    skewed_shape, orthogonal_shape = (16, 18, 34), (16, 18, 26)
    skewed = _ellipsoid(_monoclinic(SPACING, skewed_shape), skewed_shape)
    orthogonal_affine = np.diag([SPACING, SPACING, SPACING, 1.0])
    orthogonal_affine[:3, 3] = -SPACING * (np.array(orthogonal_shape[::-1]) - 1) / 2
    return skewed, _ellipsoid(orthogonal_affine, orthogonal_shape)


RMSE_BOUND = 0.02  # measured 0.0092 (48 x 48, shaded); the skewed samples read as orthogonal: 0.168


@pytest.mark.parametrize("method", ["pyramid", "brute"])
def test_sheared_phantom_renders_like_the_same_object_on_an_orthogonal_grid(phantoms, method):
    skewed, orthogonal = phantoms
    assert skewed.skewed and not orthogonal.skewed
    scene = Scene(IsovalueContours((Isosurface(0.0, 1.0, 1.5),)),
                  orbit_camera(orthogonal, azimuth=35, elevation=25, zoom=1.3), image_size=(48, 48),
                  sampling=Sampling(method=method))
    image = Renderer(skewed).render(scene).rgba
    reference = Renderer(orthogonal).render(scene).rgba
    assert reference[..., 3].max() > 0.99 and 0.2 < (reference[..., 3] > 0.5).mean() < 0.8
    assert np.sqrt(np.mean((image - reference) ** 2)) < RMSE_BOUND
    # the same samples taken as an orthogonal grid (the shear ignored) are far off
    ignored = Volume(skewed.data, spacing=skewed.spacing, origin=skewed.origin)
    assert np.sqrt(np.mean((Renderer(ignored).render(scene).rgba - reference) ** 2)) > 5 * RMSE_BOUND


def test_world_box_region_of_interest_cuts_a_skewed_grid_where_the_orthogonal_one_is_cut(phantoms):
    skewed, orthogonal = phantoms
    # a transition three voxels wide: a sharper cap surface aliases differently on the two
    # lattices (RMSE 0.03 at one voxel; 0.012 at three)
    roi = RegionOfInterest(box_min=(-20.0, -20.0, -20.0), box_max=(1.0, 20.0, 20.0), scale=0.0, inside=False,
                           transition=3.0, cap=True)
    scene = Scene(IsovalueContours((Isosurface(0.0, 1.0, 1.5),)),
                  orbit_camera(orthogonal, azimuth=60, elevation=20, zoom=1.3), image_size=(48, 48), roi=roi)
    image = Renderer(skewed).render(scene).rgba
    reference = Renderer(orthogonal).render(scene).rgba
    whole = Renderer(orthogonal).render(scene.replace(roi=None)).rgba
    assert np.sqrt(np.mean((whole - reference) ** 2)) > 5 * RMSE_BOUND  # the cut shows
    assert np.sqrt(np.mean((image - reference) ** 2)) < RMSE_BOUND


def test_flipped_axes_shade_as_the_same_data_on_unflipped_axes():
    # direction diag(-1, -1, 1) with the array reversed along x and y is the same object
    rng = np.random.default_rng(5)
    data = np.zeros((12, 12, 12), np.float32)
    data[3:9, 2:10, 4:8] = 100.0
    data += rng.random(data.shape).astype(np.float32)
    plain = Volume(data, spacing=(1.0, 0.8, 1.2))
    flipped = Volume(np.ascontiguousarray(data[:, ::-1, ::-1]), spacing=(1.0, 0.8, 1.2),
                     origin=(11 * 1.0, 11 * 0.8, 0.0), direction=np.diag([-1.0, -1.0, 1.0]))
    np.testing.assert_allclose(flipped.index_to_world_matrix() @ (11, 11, 0, 1), (0, 0, 0, 1))
    scene = Scene(IsovalueContours((Isosurface(50.0, 1.0, 2.0),)), orbit_camera(plain, azimuth=30, elevation=20),
                  image_size=(24, 24))
    a = Renderer(plain).render(scene).rgba
    b = Renderer(flipped).render(scene).rgba
    assert np.abs(a - b).max() < 2e-3


def test_vtk_image_data_carries_the_skewed_direction_both_ways():
    from volrend.vtk_adapter import volume_from_vtk_image, volume_to_vtk_image

    affine = _monoclinic(0.7, (3, 4, 5))
    affine[:3, 3] += (4.0, 5.0, 6.0)
    volume = Volume(np.random.default_rng(1).random((3, 4, 5)), affine=affine)
    image = volume_to_vtk_image(volume)
    point = [0.0, 0.0, 0.0]
    image.TransformContinuousIndexToPhysicalPoint(4, 3, 2, point)  # VTK's own index -> physical map
    np.testing.assert_allclose(point, (affine @ (4, 3, 2, 1))[:3], atol=1e-12)
    back = volume_from_vtk_image(image)
    assert back.skewed
    np.testing.assert_allclose(back.index_to_world_matrix(), affine, atol=1e-12)
    np.testing.assert_array_equal(back.data, volume.data)


# ------------------------------------------------------------------------ readers
def _cell_matrix(lengths, angles_deg):
    """Fractional -> Cartesian matrix from the cell volume (the PDB's form, written
    differently from the reader's)."""
    a, b, c = lengths
    ca, cb, cg = np.cos(np.radians(angles_deg))
    sg = np.sin(np.radians(angles_deg[2]))
    volume = a * b * c * np.sqrt(1 - ca ** 2 - cb ** 2 - cg ** 2 + 2 * ca * cb * cg)
    return np.array([[a, b * cg, c * cb], [0, b * sg, c * (ca - cb * cg) / sg], [0, 0, volume / (a * b * sg)]])


def test_triclinic_ccp4_map_corners_land_where_the_cell_puts_them(tmp_path):
    import mrcfile

    cell, angles = (30.0, 36.0, 42.0), (80.0, 95.0, 105.0)
    sampling = (60, 72, 84)  # 0.5 A per grid step along each cell edge
    n_xyz, start_xyz = (6, 5, 4), (-3, 7, 2)  # along crystal X, Y, Z
    # columns along Z, rows along X, sections along Y (MAPC=3, MAPR=1, MAPS=2)
    mapcrs = (3, 1, 2)
    file_shape = (n_xyz[1], n_xyz[0], n_xyz[2])  # (sections, rows, columns) = (Y, X, Z)
    values = np.arange(np.prod(file_shape), dtype=np.float32).reshape(file_shape)
    path = tmp_path / "triclinic.ccp4"
    with mrcfile.new(path) as mrc:
        mrc.set_data(values)
        h = mrc.header
        h.mapc, h.mapr, h.maps = mapcrs
        h.nxstart, h.nystart, h.nzstart = (start_xyz[2], start_xyz[0], start_xyz[1])  # column, row, section
        h.mx, h.my, h.mz = sampling
        h.cella = cell
        h.cellb = angles
    vol, spec = load_volume(path)
    assert spec.name == "mrc" and vol.skewed and vol.dims == n_xyz
    assert vol.axis_angles == pytest.approx(angles, abs=1e-9)
    fractional_to_world = _cell_matrix(cell, angles)
    m = vol.index_to_world_matrix()
    for corner in [(0, 0, 0), (5, 0, 0), (0, 4, 0), (0, 0, 3), (5, 4, 3)]:
        # the voxel at crystal grid point start + corner holds the file value stored there
        x, y, z = corner
        assert vol.data[z, y, x] == values[y, x, z]
        fractional = (np.array(start_xyz) + corner) / np.array(sampling)
        np.testing.assert_allclose(m @ (*corner, 1.0), (*(fractional_to_world @ fractional), 1.0), atol=1e-9)


def test_a_sheared_nifti_sform_keeps_its_shear(tmp_path):
    from test_readers import LPS_FROM_RAS, PIXDIM, _assert_geometry, _write_nifti

    sform = np.array([[0.8, 0.3, 0.0, 1.0], [0.0, 0.9, -0.4, 2.0], [0.1, 0.0, 2.0, 3.0]])
    path = tmp_path / "sheared.nii"
    _write_nifti(path, PIXDIM, sform=sform)
    vol, _ = load_volume(path)
    assert vol.skewed
    _assert_geometry(vol, lambda ijk: LPS_FROM_RAS @ (sform @ np.r_[ijk, 1.0]))


def test_info_prints_the_affine_and_says_skewed(tmp_path, capsys):
    from volrend_app.cli import main

    affine = _monoclinic(0.5, (3, 4, 5))
    np.save(tmp_path / "v.npy", np.zeros((3, 4, 5), np.float32))
    from volrend_app.info import describe, format_text

    record = describe(Volume(np.zeros((3, 4, 5)), affine=affine), type("Spec", (), {"name": "npy"})())
    text = format_text(record)
    assert record["grid"] == "skewed" and "skewed (axis angles alpha 90, beta 110, gamma 90 degrees)" in text
    np.testing.assert_allclose(record["affine"], affine)
    assert main(["info", str(tmp_path / "v.npy")]) == 0
    assert "grid:        orthogonal" in capsys.readouterr().out


def test_a_cell_that_cannot_close_is_refused_in_one_line():
    from volrend_plugins.readers.mrc_reader import cell_vectors

    with pytest.raises(ReaderError, match="do not form a cell"):
        cell_vectors((10, 10, 10), (30, 30, 150))


@pytest.mark.parametrize("method", ["hybrid", "scan"])
def test_a_polygon_through_a_skewed_volume_mixes_in_depth_as_on_the_orthogonal_grid(phantoms, method):
    from volrend import polygons
    from volrend.scene import PolygonRendering

    skewed, orthogonal = phantoms
    # a plane through a semi-transparent ellipsoid, tilted toward the camera
    plane = polygons.plane((2.0, 0.0, 0.0), (1.0, -0.6, 0.3), 10.0, color=(0.2, 0.4, 1.0), opacity=0.9)
    scene = Scene(IsovalueContours((Isosurface(0.0, 0.3, 1.5),)),
                  orbit_camera(orthogonal, azimuth=35, elevation=25, zoom=1.3), image_size=(48, 48),
                  polygons=(plane,), polygon_rendering=PolygonRendering(method=method, supersample=1))
    image = Renderer(skewed).render(scene).rgba
    reference = Renderer(orthogonal).render(scene).rgba
    blue = reference[..., 2] - reference[..., 0] > 0.2
    assert blue.mean() > 0.1  # the plane shows, inside the ellipsoid and outside it
    assert np.sqrt(np.mean((image - reference) ** 2)) < RMSE_BOUND


def test_scan_converted_sheet_keeps_its_optical_depth_on_a_skewed_grid(phantoms):
    # the window integrates to 1 in world space, so sum(sigma) * voxel volume = tau * area
    # (a window along the sheared index axes would give 6 % less at beta = 110 degrees)
    from volrend import polygons

    plane = polygons.plane((0.5, 0.3, -0.2), (1.0, -0.6, 0.3), 6.0, opacity=0.5)
    for volume in phantoms:
        grid = polygons.scan_convert(volume, (plane,), 4.0, SPACING)
        sigma = -np.log1p(-grid.alpha.astype(np.float64)) / SPACING  # alpha = 1 - exp(-sigma ref)
        voxel_volume = abs(np.linalg.det(volume.index_to_world_matrix()[:3, :3]))
        assert sigma.sum() * voxel_volume == pytest.approx(-np.log(0.5) * 36.0, rel=1e-3)


@pytest.mark.parametrize("case", ["mip", "shadows", "supersample", "perspective", "slab"])
def test_projections_shadows_supersampling_and_perspective_on_a_skewed_grid(phantoms, case):
    from volrend.scene import Light, Shading

    skewed, orthogonal = phantoms
    camera = orbit_camera(orthogonal, azimuth=35, elevation=25, zoom=1.3, perspective=case == "perspective")
    scene = Scene(IsovalueContours((Isosurface(0.0, 0.5 if case == "shadows" else 1.0, 1.5),)), camera,
                  image_size=(48, 48))
    if case == "mip":
        scene = scene.replace(blend="mip")
    elif case == "shadows":
        scene = scene.replace(shading=Shading(lights=(Light(direction=(-0.6, 0.5, 0.4), shadows=True),)))
    elif case == "supersample":
        scene = scene.replace(sampling=Sampling(supersample_z=2))
    elif case == "slab":  # a 4 mm slab through the focal point: the cut ellipsoid
        scene = scene.replace(slab=4.0)
    image = Renderer(skewed).render(scene).rgba[..., :3]  # a projection's alpha is the box's footprint
    reference = Renderer(orthogonal).render(scene).rgba[..., :3]
    assert reference.max() > 0.5
    assert np.sqrt(np.mean((image - reference) ** 2)) < RMSE_BOUND


def test_table_scales_stay_finite_in_float32_for_tiny_ranges_and_gradients():
    # the lookup kernels hold the scales in float32: a value span or gradient below about
    # 1e-35 would make them inf there, and 0 * inf = NaN would reach an integer index
    from volrend.classify import build_opacity_lut, lookup_opacity

    for cls in (IsovalueContours((Isosurface(1e-38, 1.0, 1.0),)),):
        lut, v0, v_scale, g_scale = build_opacity_lut(cls, (0.0, 2e-38), 1e-39, 1e-39, bins=(64, 16))
        assert np.isfinite(np.float32(v_scale)) and np.isfinite(np.float32(g_scale))
        f = np.array([[[0.0, 1e-38, 2e-38]]], np.float32)
        alpha = lookup_opacity(f, np.zeros_like(f), lut, v0, v_scale, g_scale)
        assert np.all(np.isfinite(alpha)) and np.all((alpha >= 0) & (alpha <= 1))
    # rendered: no NaN anywhere, whatever the tables make of such data
    x = np.linspace(-1.0, 1.0, 10, dtype=np.float32)
    vol = Volume(np.ascontiguousarray(np.broadcast_to(1e-38 * x, (10, 10, 10))))
    img = Renderer(vol).render(Scene(IsovalueContours((Isosurface(0.0, 1.0, 1.0),)),
                                     orbit_camera(vol, view_direction=(1, 0, 0)), image_size=(12, 12)))
    assert np.all(np.isfinite(img.rgba))


def test_overflow_guards_do_not_change_ordinary_gradients():
    # the guarded kernels (chosen only for data near float32's limit) give the same bits
    from volrend._kernels import threads, voxel

    data = (np.random.default_rng(7).normal(size=(6, 7, 8)) * 1e3).astype(np.float32)
    for kernels, matrix in (((voxel._axis_gradient, voxel._axis_gradient_guarded), np.array([0.7, -1.3, 2.1])),
                            ((voxel._sheared_gradient, voxel._sheared_gradient_guarded),
                             np.linalg.inv(_monoclinic(0.6, data.shape)[:3, :3]).T.copy())):
        plain, guarded = (np.empty(data.shape + (3,), np.float32) for _ in range(2))
        threads.run(kernels[0], (data, matrix, plain), block=1)
        threads.run(kernels[1], (data, matrix, guarded), block=1)
        np.testing.assert_array_equal(plain, guarded)


def test_a_nrrd_with_skewed_space_directions_keeps_them(tmp_path):
    import nrrd

    vectors = np.array([[0.8, 0.0, 0.0], [0.0, 0.9, 0.0], [0.6, 0.0, 1.5]])  # rows: the i, j, k steps (LPS)
    data = np.arange(4 * 5 * 6, dtype=np.int16).reshape(6, 5, 4)  # pynrrd's (i, j, k) order
    nrrd.write(str(tmp_path / "s.nrrd"), data, {"space": "left-posterior-superior", "space directions": vectors,
                                                "space origin": np.array([1.0, 2.0, 3.0])})
    vol, _ = load_volume(tmp_path / "s.nrrd")
    assert vol.skewed
    np.testing.assert_allclose(vol.index_to_world_matrix()[:3, :3], vectors.T, atol=1e-12)
    np.testing.assert_allclose(vol.origin, (1.0, 2.0, 3.0))
    assert vol.data[3, 4, 5] == data[5, 4, 3]  # voxel (i, j, k) = (5, 4, 3)
