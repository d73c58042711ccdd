"""Per-pixel ray bounds from the boundary cells of a pyramid level (§3.2.1 speed-up)."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from volrend._kernels.pyramid import boundary_cells_kernel, project_cells_kernel, rasterize_bounds_kernel
from volrend.camera import Camera, orbit_camera
from volrend import Renderer
from volrend.stages.pyramid import BOUNDS_LEVEL
from volrend.scene import Isosurface, IsovalueContours, RegionBoundaries, Sampling, Scene, Tissue
from volrend.volume import Volume

TISSUES = RegionBoundaries((Tissue(0, 0.0, 0.8), Tissue(50, 0.5, (1, 0.5, 0.2)), Tissue(100, 0.9, 1.0)),
                           gradient_scale=60.0)


def _boundary_reference(level):
    occ = level != 0
    pad = np.pad(occ, 1)  # outside the grid counts as empty
    inner = occ.copy()
    for axis in range(3):
        for shift in (1, -1):
            sl = [slice(1, -1)] * 3
            sl[axis] = slice(1 + shift, pad.shape[axis] - 1 + shift)
            inner &= pad[tuple(sl)]
    return occ & ~inner


@given(seed=st.integers(0, 10_000), shape=st.sampled_from([(1, 1, 1), (1, 5, 7), (3, 3, 3), (6, 9, 4), (8, 8, 8)]),
       fill=st.floats(0.0, 1.0))
def test_boundary_cells_are_occupied_cells_with_an_empty_face_neighbour(seed, shape, fill):
    level = (np.random.default_rng(seed).random(shape) < fill).astype(np.uint8)
    out = np.empty_like(level)
    boundary_cells_kernel(level, out)
    np.testing.assert_array_equal(out != 0, _boundary_reference(level))


def _thick_ball(n=40, radius=15.0, hollow=0.0):
    zz, yy, xx = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")
    d = np.sqrt((zz - n / 2 + 0.3) ** 2 + (yy - n / 2) ** 2 + (xx - n / 2 - 0.2) ** 2)
    data = 100.0 * ((d < radius) & (d >= hollow))
    return Volume(data.astype(np.float32), spacing=(1.0, 1.0, 1.3))


def _bounds_from(renderer, prepared, camera, w, h, cells):
    m = renderer.stage_result("bound_cells").level
    nz, ny, nx = renderer.volume.shape
    i2w = renderer.volume.index_to_world_matrix()
    i2w[:3, 3] -= i2w[:3, :3] @ np.ones(3)
    rects = np.empty((cells.shape[0], 4), dtype=np.int64)
    depths = np.zeros((cells.shape[0], 2))
    project_cells_kernel(cells, float(1 << m), np.array([nx + 0.5, ny + 0.5, nz + 0.5]),
                         np.ascontiguousarray(i2w[:3]), camera.ray_parameters(w, h), w, h, rects, depths)
    dmin = np.empty(w * h, np.float32)
    dmax = np.empty(w * h, np.float32)
    rasterize_bounds_kernel(rects, depths, w, h, 7, 0.0, dmin, dmax)
    return dmin, dmax


@settings(max_examples=25, deadline=None)
@given(az=st.floats(-180, 180), el=st.floats(-89, 89), persp=st.booleans(), hollow=st.sampled_from([0.0, 9.0]))
def test_boundary_cell_bounds_are_safe_and_no_looser_than_all_cells(az, el, persp, hollow):
    # a solid (or thick-walled) ball: many of its 4x4x4 cells are interior and culled
    vol = _thick_ball(hollow=hollow)
    cam = orbit_camera(vol, azimuth=az, elevation=el, perspective=persp, zoom=1.2)
    w, h = 48, 40
    scene = Scene(TISSUES, cam, image_size=(w, h), sampling=Sampling(epsilon=0.0, method="pyramid"))
    r = Renderer(vol)
    fast = r.render(scene)
    bound = r.stage_result("bound_cells")
    m, boundary = bound.level, bound.cells
    assert m == BOUNDS_LEVEL
    level = r.stage_result("pyramid").levels[m]
    everything = np.argwhere(level).astype(np.int64)
    assert boundary.shape[0] < everything.shape[0]  # the culling is exercised
    dmin, dmax = r.stage_result("ray_bounds")
    amin, amax = _bounds_from(r, None, cam, w, h, everything)
    seen = np.isfinite(amin)
    np.testing.assert_array_equal(np.isfinite(dmin), seen)
    # no looser: the culled cells' rectangles can only overreach (the renderer widens its
    # bounds by a float32 rounding slack of about 1e-5 of the depths)
    tol = 1e-4 * (float(np.abs(amax[seen]).max(initial=0.0)) + 1.0)
    assert np.all(dmin[seen] >= amin[seen] - tol) and np.all(dmax[seen] <= amax[seen] + tol)
    brute = r.render(scene.replace(sampling=Sampling(epsilon=0.0, method="brute")))
    assert np.max(np.abs(brute.rgba - fast.rgba)) <= 1e-5
    hit = np.isfinite(brute.depth.reshape(-1))
    assert np.all(np.isfinite(dmin[hit]))
    # safe: no ray starts after its first sample with α > 0 (perpendicular depths)
    assert np.all(brute.depth.reshape(-1)[hit] >= dmin[hit])
    np.testing.assert_array_equal(brute.depth, fast.depth)


@pytest.mark.parametrize("persp", [False, True])
def test_a_view_from_inside_the_occupied_region_projects_every_cell(persp):
    # the image plane (or the eye) in the ball's interior, translucent (α = 0.05 where
    # f = 100, eq. 2.2): rays start inside the occupied region, in interior cells that
    # no boundary cell's rectangle bounds from the right side
    vol = _thick_ball()
    c = vol.center
    cam = Camera(position=tuple(c), focal_point=tuple(c + [0, 1.0, 0]), view_up=(0, 0, 1),
                 parallel_projection=not persp, parallel_scale=8.0, view_angle=90.0)
    cls = IsovalueContours((Isosurface(100.0, 0.05, 1.0),))
    scene = Scene(cls, cam, image_size=(24, 24), sampling=Sampling(epsilon=0.0, method="pyramid"))
    r = Renderer(vol)
    fast = r.render(scene)
    brute = r.render(scene.replace(sampling=Sampling(epsilon=0.0, method="brute")))
    assert brute.rgba[..., 3].min() > 0.2  # every ray starts in the ball
    assert np.all(brute.depth < 1.0)  # ... and has α > 0 within its first voxel
    assert np.max(np.abs(brute.rgba - fast.rgba)) <= 1e-5
    np.testing.assert_array_equal(brute.depth, fast.depth)
