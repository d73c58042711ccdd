"""The projection ray family: maximum, minimum and average intensity projections of the
interpolated data value (``Scene.blend`` = ``"mip"``, ``"minip"``, ``"average"``) and the
attenuated MIP (``"attenuated-mip"``), optionally within a thin slab, mapped to gray by
the classification's window."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels.projection import ATTENUATED, AVERAGE, MAXIMUM, MINIMUM, every_column, footprint_rows, project_rays
from ..stages.volume import working_volume
from .composite import work_block
from .family import RayFamily, results_view

MODES = {"mip": MAXIMUM, "minip": MINIMUM, "average": AVERAGE, "attenuated-mip": ATTENUATED}


@dataclass(frozen=True, eq=False)
class ProjectionInputs:
    """What the projection kernel reads for one scene.

    Attributes
    ----------
    values : (nz + 2, ny + 2, nx + 2) float32
    ranges, coarse : (2, C., C., C.) float32
        Per-cell value ranges (cells of ``2**shift`` and ``2**coarse_shift`` voxels): the
        minima, then the maxima.
    shift, coarse_shift : int
    mode : int
        MAXIMUM, MINIMUM, AVERAGE or ATTENUATED.
    skip : bool
        Skip cells that cannot change the projection (hierarchical enumeration's
        counterpart; exact).  False for ``Sampling.method == "brute"``.
    nearest : bool
    camera : (15,) float64
    world_to_index : (3, 4) float64
    width, height : int
    step_world : float
    slab : (2,) float64
        Perpendicular depth range, (-inf, inf) without a slab.
    window : (level, width)
        Data units; the projected value maps to gray ``(v - level + width / 2) / width``.
    floor : float
        Where a ray's extreme starts: the window's floor for MIP, its ceiling for MinIP;
        the window's floor for the attenuated MIP.
    background : (3,) float64
    row_spans : (height, 2) int64
        Per image row, the first and last column whose ray can meet the volume box
        (:func:`box_row_spans`); the others are misses without a look.
    attenuation : float
        The attenuated MIP's dimming per sample of full windowed value (the scene's
        attenuation per reference voxel times the step in reference voxels).
    """

    values: np.ndarray
    ranges: np.ndarray
    coarse: np.ndarray
    shift: int
    coarse_shift: int
    mode: int
    skip: bool
    nearest: bool
    camera: np.ndarray
    world_to_index: np.ndarray
    width: int
    height: int
    step_world: float
    slab: np.ndarray
    window: tuple
    floor: float
    background: np.ndarray
    row_spans: np.ndarray
    attenuation: float


def box_row_spans(camera: np.ndarray, world_to_index: np.ndarray, shape, width: int, height: int,
                  margin: float = 2.0) -> np.ndarray:
    """Per image row, the columns whose rays can meet the volume box.

    The box ([0.5, n + 0.5] in padded index space) projects onto the image as the convex
    hull of its eight corners (:func:`volrend._kernels.projection.footprint_rows`); each
    row's band is widened by ``margin`` pixels, and the columns by ``margin`` more, so
    rounding in the rays cannot leave out a ray that meets the box.  A perspective camera
    with a corner at or behind its eye plane gets every column of every row.

    Parameters
    ----------
    camera : (15,) float64
        :meth:`volrend.camera.Camera.ray_parameters`.
    world_to_index : (3, 4) float64
        World (mm) to the volume's continuous index (x, y, z).
    shape : (nz, ny, nx)
        The volume's voxels (unpadded).
    width, height : int
        Image size, pixels.
    margin : float
        Pixels, >= 0.

    Returns
    -------
    (height, 2) int64
        First and last column of each row (inclusive); first > last where none.
    """
    nz, ny, nx = shape
    index = np.array([[(nx if c & 1 else 0) - 0.5, (ny if c & 2 else 0) - 0.5, (nz if c & 4 else 0) - 0.5]
                      for c in range(8)])  # the box's corners, unpadded index
    m = np.asarray(world_to_index, dtype=np.float64)
    rel = np.linalg.solve(m[:, :3], (index - m[:, 3]).T).T - camera[0:3]  # from the camera, world
    depth = rel @ camera[3:6]
    x_plane = rel @ camera[6:9]
    y_plane = rel @ camera[9:12]
    if camera[14] > 0.5:
        if not np.all(depth > 1e-9 * max(1.0, float(np.abs(rel).max()))):
            return every_column(width, height)
        x_plane = x_plane / depth
        y_plane = y_plane / depth
    # pixel (px, py) has its centre at image-plane (u, v) = (2 (px + 0.5) / width - 1, 1 - 2 (py + 0.5) / height)
    x = (x_plane / camera[12] + 1.0) * (0.5 * width)
    y = (1.0 - y_plane / camera[13]) * (0.5 * height)
    return footprint_rows(x, y, width, height, margin)


def window_gray(values: np.ndarray, window) -> np.ndarray:
    """Projected values mapped to gray in [0, 1] by a (level, width) window, float32."""
    level, width = window
    return np.clip((values - (level - 0.5 * width)) / width, 0.0, 1.0).astype(np.float32)


class ProjectionFamily(RayFamily):
    """Intensity projections along rays (MIP, MinIP, average)."""

    name = "projection"
    stages = ("values", "projection_ranges", "slab")
    _rows = None  # the pixels in row order, for the last image size

    def applies(self, scene) -> bool:
        return scene.blend in MODES

    def inputs(self, renderer, scene, plan) -> ProjectionInputs:
        view = results_view(plan, renderer.source)
        volume = working_volume(view)
        w, h = scene.image_size
        mode = MODES[scene.blend]
        level, width = scene.classification.window
        floor = {MAXIMUM: level - 0.5 * width, MINIMUM: level + 0.5 * width, AVERAGE: 0.0,
                 ATTENUATED: level - 0.5 * width}[mode]
        slab = plan["slab"].as_array() if plan["slab"] is not None else np.array([-np.inf, np.inf])
        ranges = plan["projection_ranges"]
        camera = scene.camera.ray_parameters(w, h)
        world_to_index = np.ascontiguousarray(volume.world_to_index_matrix()[:3], dtype=np.float64)
        padded = plan["values"].shape
        return ProjectionInputs(
            values=plan["values"], ranges=ranges.ranges, coarse=ranges.coarse, shift=ranges.shift,
            coarse_shift=ranges.coarse_shift, mode=mode,
            skip=scene.sampling.method == "pyramid", nearest=scene.sampling.interpolation == "nearest",
            camera=camera, world_to_index=world_to_index,
            width=w, height=h, step_world=scene.sampling.step * renderer.reference_spacing, slab=slab,
            window=(level, width), floor=floor, background=np.asarray(scene.background, dtype=np.float64),
            row_spans=box_row_spans(camera, world_to_index, tuple(n - 2 for n in padded), w, h),
            attenuation=scene.attenuation * scene.sampling.step)

    def render(self, renderer, scene, prepared):
        """A full frame, its rays in row order: each ray's seed is then the pixel to its left
        (in the renderer's 8 x 8 tiles every eighth ray starts from the row above), which
        drew 4 % fewer MinIP samples and took 3.5 % less time on the CT head."""
        w, h = scene.image_size
        rows = self._rows  # one read: another thread may replace it
        if rows is None or rows.shape[0] != w * h:
            rows = self._rows = np.arange(w * h, dtype=np.int64)
        rgba, depth, counts = renderer.buffers.take(w * h)
        self.cast_into(renderer, scene, prepared.inputs, rows, rgba, depth, counts, True)
        return rgba, depth, counts, w * h, {}

    def project(self, inputs: ProjectionInputs, pixels, value, depth, counts, scatter, rgba=None) -> None:
        """The projected values themselves (data units; see :func:`project_rays`), and with
        ``rgba`` their gray through the window too."""
        # the attenuated MIP's value is a gray level already (its samples went through the window)
        window = (0.5, 1.0) if inputs.mode == ATTENUATED else inputs.window
        project_rays(inputs.values, inputs.ranges, inputs.coarse, inputs.shift, inputs.coarse_shift, inputs.skip,
                     inputs.mode, inputs.nearest,
                     inputs.camera, inputs.world_to_index, inputs.width, inputs.height, pixels, inputs.step_world,
                     inputs.slab, inputs.floor, value, depth, counts, work_block(pixels.shape[0]), scatter,
                     inputs.window[1], inputs.attenuation, inputs.row_spans, rgba, window, inputs.background)

    def cast_into(self, renderer, scene, inputs: ProjectionInputs, pixels, rgba, depth, counts, scatter) -> None:
        n = inputs.width * inputs.height if scatter else pixels.shape[0]
        value = np.empty(n, dtype=np.float32)
        self.project(inputs, pixels, value, depth, counts, scatter, rgba)
