"""Stages of post-classification (:mod:`volrend.rays.post`): the data's gradient per index
step, padded for interpolation at the samples (data-only); the occupied rows of the
opacity table, which make empty-cell skipping exact; and the pre-integrated transfer
function, rebuilt only when the classification or the step changes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels.postclass import cell_mask, occupied_rows, preintegration_table
from .._kernels.pyramid import boundary_cells_kernel, project_cells_kernel, rasterize_bounds_kernel
from ..padding import pad_edges
from ..planner import Stage
from .pyramid import RayBounds, box_depths
from .volume import working_volume

PREINTEGRATION_BINS = 256  # value bins of the pre-integration table
# Gradient-magnitude columns of the opacity table a post-classified sample reads: the
# full 512-column table (8 MB) misses the cache at each sample; 64 columns (1 MB) cost
# 16-20 % less CPU time per frame on the CT head (4096 x 32 no less), 256² turntables.
POST_GRADIENT_COLUMNS = 64
PREINTEGRATION_COLUMNS = 32  # gradient magnitude columns


def gaussian_smooth(values: np.ndarray, sigmas) -> np.ndarray:
    """Separable Gaussian smoothing of a volume, edge values extended.

    Parameters
    ----------
    values : (nz, ny, nx) float32
    sigmas : (sz, sy, sx)
        Standard deviations in voxels along z, y, x (0: that axis untouched).

    Returns
    -------
    (nz, ny, nx) float32
    """
    out = np.asarray(values, dtype=np.float32)
    for axis, sigma in enumerate(sigmas):
        if not sigma > 0:
            continue
        radius = int(np.ceil(3.0 * sigma))
        taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
        taps = (taps / taps.sum()).astype(np.float32)
        pad = [(0, 0)] * 3
        pad[axis] = (radius, radius)
        source = np.pad(out, pad, mode="edge")
        acc = np.zeros_like(out)
        n = out.shape[axis]
        for i, weight in enumerate(taps):
            index = [slice(None)] * 3
            index[axis] = slice(i, i + n)
            acc += weight * source[tuple(index)]
        out = acc
    return out


def _central(values, inner):
    """Central differences per index step of a padded volume into ``inner`` (..., 3)."""
    inner[..., 0] = 0.5 * (values[1:-1, 1:-1, 2:] - values[1:-1, 1:-1, :-2])
    inner[..., 1] = 0.5 * (values[1:-1, 2:, 1:-1] - values[1:-1, :-2, 1:-1])
    inner[..., 2] = 0.5 * (values[2:, 1:-1, 1:-1] - values[:-2, 1:-1, 1:-1])


def _post_samples(context):
    """Per voxel the value and its central differences per index step (§2.2.1) of the
    padded values (the padding's edge copies make them one-sided halves on the border),
    packed (value, d/di, d/dj, d/dk) and padded.

    With ``Sampling.normal_smoothing`` σ > 0 (world units), the direction comes from the
    data smoothed by a Gaussian of σ along every axis, the magnitude from the data as
    they are: thick slices then give smooth normals (no contour rings on surfaces
    nearly parallel to the slices) while the |∇f| of eq. 2.4 and the surfaces'
    positions stay as sharp as the data."""
    values = context["values"]
    old = context.previous
    shape = values.shape + (4,)
    out = old if isinstance(old, np.ndarray) and old.shape == shape else np.empty(shape, dtype=np.float32)
    out[..., 0] = values
    inner = np.empty(tuple(n - 2 for n in values.shape) + (3,), dtype=np.float32)
    _central(values, inner)
    sigma = context.scene.sampling.normal_smoothing
    if sigma > 0:
        sx, sy, sz = working_volume(context).spacing
        smooth = np.empty_like(values)
        smooth[...] = gaussian_smooth(values, (sigma / sz, sigma / sy, sigma / sx))
        direction = np.empty_like(inner)
        _central(smooth, direction)
        length = np.sqrt(np.einsum("...i,...i->...", direction, direction))
        magnitude = np.sqrt(np.einsum("...i,...i->...", inner, inner))
        scale = np.where(length > 0, magnitude / np.where(length > 0, length, 1.0), 0.0).astype(np.float32)
        # a smoothed zero direction keeps the plain gradient
        inner[...] = np.where((length > 0)[..., None], direction * scale[..., None], inner)
    out[1:-1, 1:-1, 1:-1, 1:] = inner
    pad_edges(out)
    return out


@dataclass(frozen=True, eq=False)
class OccupiedRows:
    """Running count of the table rows with some opacity > 0: ``counts[i]`` rows below
    row i (``counts`` (n + 1,) int64), row ``(f - origin) * scale``."""

    counts: np.ndarray
    origin: float
    scale: float


def _post_opacity_lut(context):
    from .. import classify
    from .classification import OpacityTable

    gradient = context["gradient"]
    bins = (context.settings["lut_bins"][0], POST_GRADIENT_COLUMNS)
    table, v0, vs, gs = classify.build_opacity_lut(context.scene.classification, tuple(context["value_range"]),
                                                   gradient.maximum, gradient.robust_maximum, bins)
    return OpacityTable(table, v0, vs, gs)


def _occupied_rows(context):
    lut = context["post_opacity_lut"]
    return OccupiedRows(occupied_rows((lut.table > 0).any(axis=1)), lut.value_origin, lut.value_scale)


@dataclass(frozen=True, eq=False)
class Preintegration:
    """The pre-integrated transfer function for the scene's step.

    Attributes
    ----------
    table : (columns, bins, bins, 1 + nc) float32
        Opacity and opacity-weighted base colour of a segment over (|∇f| column, front
        value bin, back value bin).
    origin, scale, gradient_scale : float
        Bin ``(f - origin) * scale``, column ``|∇f| * gradient_scale``.
    occupied : OccupiedRows
        The value bins with some extinction, for the empty-cell test.
    """

    table: np.ndarray
    origin: float
    scale: float
    gradient_scale: float
    occupied: OccupiedRows


def _preintegration(context):
    lut = context["post_opacity_lut"]
    colors = context["color_table"]
    table, p0, ps, pgs, occupied = preintegration_table(
        lut.table, lut.value_origin, lut.value_scale, lut.gradient_scale, colors.table, colors.value_origin,
        colors.value_scale, context.scene.sampling.step, PREINTEGRATION_BINS, PREINTEGRATION_COLUMNS)
    return Preintegration(table, p0, ps, pgs, OccupiedRows(occupied, p0, ps))


def _post(scene) -> bool:
    return scene.sampling.classification == "post"


def _skipping(scene) -> bool:
    return _post(scene) and scene.sampling.method == "pyramid"


def row_table(context):
    """The occupied rows the kernel's empty-cell test reads: the pre-integration table's
    value bins with pre-integration, else the opacity table's rows."""
    pre = context.inputs.get("preintegration")
    return pre.occupied if pre is not None else context["occupied_rows"]


@dataclass(frozen=True, eq=False)
class OccupiedCells:
    """The value-range cells (4 voxels wide) where some sample can have opacity > 0:
    ``mask`` (Cz, Cy, Cx) uint8, ``boundary`` (k, 3) int64 ``(z, y, x)`` of those with an
    empty face neighbour, ``everything`` (j, 3) all of them, and ``size`` (voxels)."""

    mask: np.ndarray
    boundary: np.ndarray
    everything: np.ndarray
    size: int


def _occupied_cells(context):
    ranges = context["value_ranges"]
    rows = row_table(context)
    nbins = rows.counts.shape[0] - 1

    def row(v):  # the lower table row a value reads (as the kernel's table_cell)
        a = np.clip((ranges.ranges[..., v].astype(np.float64) - rows.origin) * rows.scale, 0.0, nbins - 1)
        return np.minimum(a.astype(np.int64), nbins - 2)

    lo, hi = row(0), row(1)
    mask = (rows.counts[np.minimum(hi + 2, nbins)] - rows.counts[lo] > 0).astype(np.uint8)
    edge = np.empty_like(mask)
    boundary_cells_kernel(mask, edge)
    return OccupiedCells(mask, np.argwhere(edge).astype(np.int64), np.argwhere(mask).astype(np.int64),
                         1 << ranges.shift)


def _cell_mask(context):
    """Per voxel cell, whether a point sample in it can have opacity > 0 (uint8)."""
    samples = context["post_samples"]
    rows = context["occupied_rows"]
    old = context.previous
    shape = tuple(n - 1 for n in samples.shape[:3])
    out = old if isinstance(old, np.ndarray) and old.shape == shape else np.empty(shape, dtype=np.uint8)
    cell_mask(samples, rows.counts, rows.origin, rows.scale, out)
    return out


def _post_ray_bounds(context):
    """Per pixel, the depth range of the occupied cells (as the ``ray_bounds`` stage does
    for the pyramid): rays start and stop there."""
    scene = context.scene
    camera = scene.camera
    width, height = scene.image_size
    volume = working_volume(context)
    cells = context["occupied_cells"]
    chosen = cells.boundary
    depth = box_depths(volume, camera)
    if depth.min() <= 1e-6 * (float(np.abs(depth).max()) + 1.0):  # the rays start inside the box
        chosen = cells.everything
    old = context.previous
    if old is not None and old.near.shape == (width * height,):
        dmin, dmax = old.near, old.far
    else:
        dmin = np.empty(width * height, dtype=np.float32)
        dmax = np.empty(width * height, dtype=np.float32)
    nz, ny, nx = volume.shape
    i2w = volume.index_to_world_matrix()
    i2w_padded = i2w.copy()
    i2w_padded[:3, 3] -= i2w[:3, :3] @ np.ones(3)  # padded index p' = p + 1
    rects = np.empty((chosen.shape[0], 4), dtype=np.int64)
    depths = np.zeros((chosen.shape[0], 2), dtype=np.float64)
    project_cells_kernel(chosen, float(cells.size), np.array([nx + 0.5, ny + 0.5, nz + 0.5]),
                         np.ascontiguousarray(i2w_padded[:3]), camera.ray_parameters(width, height), width, height,
                         rects, depths)
    slack = 1e-5 * (float(np.abs(depths).max(initial=0.0)) + 1.0)
    rasterize_bounds_kernel(rects, depths, width, height, max(1, min(height, 32)), slack, dmin, dmax)
    return RayBounds(dmin, dmax)


STAGES = (
    Stage("post_opacity_lut", _post_opacity_lut, fields=("classification.opacity_parameters",),
          inputs=("value_range", "gradient"), when=_post,
          description="opacity over (value, |∇f|), fewer |∇f| columns: read at every post-classified sample"),
    Stage("post_samples", _post_samples, fields=("sampling.normal_smoothing",), inputs=("supersample", "values"),
          when=_post,
          description="value and gradient per index step, packed and padded: interpolated at the samples"),
    Stage("occupied_rows", _occupied_rows, inputs=("post_opacity_lut",), when=_post,
          description="opacity table rows with opacity > 0: exact empty-cell skipping"),
    Stage("preintegration", _preintegration, fields=("sampling.step",), inputs=("post_opacity_lut", "color_table"),
          when=lambda scene: _post(scene) and scene.sampling.preintegrated,
          description="pre-integrated transfer function for the step (Engel, Kraus & Ertl 2001)"),
    Stage("occupied_cells", _occupied_cells, inputs=("value_ranges", "occupied_rows", "preintegration"),
          when=_skipping, description="value-range cells a sample of opacity > 0 can lie in"),
    Stage("cell_mask", _cell_mask, inputs=("post_samples", "occupied_rows"),
          when=lambda scene: _skipping(scene) and not scene.sampling.preintegrated,
          description="voxel cells a point sample of opacity > 0 can lie in (post-classification)"),
    Stage("post_ray_bounds", _post_ray_bounds, fields=("camera", "image_size"),
          inputs=("supersample", "occupied_cells"), when=_skipping,
          description="per-pixel depth range of the occupied cells (post-classification)"),
)
