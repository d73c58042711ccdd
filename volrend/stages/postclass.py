"""Stages of post-classification (:mod:`volrend.rays.post`): the data's gradient per index
step, padded for interpolation at the samples (data-only); the occupied rows of the
opacity table, which make empty-cell skipping exact; and the pre-integrated transfer
function, rebuilt only when the classification or the step changes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels.postclass import occupied_rows, preintegration_table
from .._kernels.pyramid import boundary_cells_kernel, project_cells_kernel, rasterize_bounds_kernel
from ..padding import pad_edges
from ..planner import Stage
from .pyramid import RayBounds, box_depths
from .volume import working_volume

PREINTEGRATION_BINS = 256  # value bins of the pre-integration table
PREINTEGRATION_COLUMNS = 32  # gradient magnitude columns


def _index_gradient(context):
    """Central differences per index step (§2.2.1) of the padded values; the padding's
    edge copies make them one-sided halves on the border, then the result is padded."""
    values = context["values"]
    old = context.previous
    shape = values.shape + (3,)
    out = old if isinstance(old, np.ndarray) and old.shape == shape else np.empty(shape, dtype=np.float32)
    inner = out[1:-1, 1:-1, 1:-1]
    inner[..., 0] = 0.5 * (values[1:-1, 1:-1, 2:] - values[1:-1, 1:-1, :-2])
    inner[..., 1] = 0.5 * (values[1:-1, 2:, 1:-1] - values[1:-1, :-2, 1:-1])
    inner[..., 2] = 0.5 * (values[2:, 1:-1, 1:-1] - values[:-2, 1:-1, 1:-1])
    pad_edges(out)
    return out


@dataclass(frozen=True, eq=False)
class OccupiedRows:
    """Running count of the table rows with some opacity > 0: ``counts[i]`` rows below
    row i (``counts`` (n + 1,) int64), row ``(f - origin) * scale``."""

    counts: np.ndarray
    origin: float
    scale: float


def _occupied_rows(context):
    lut = context["opacity_lut"]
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
    lut = context["opacity_lut"]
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
    Stage("index_gradient", _index_gradient, inputs=("values",), when=_post,
          description="gradient per index step, padded: interpolated at the samples (post-classification)"),
    Stage("occupied_rows", _occupied_rows, inputs=("opacity_lut",), when=_post,
          description="opacity table rows with opacity > 0: exact empty-cell skipping"),
    Stage("preintegration", _preintegration, fields=("sampling.step",), inputs=("opacity_lut", "color_table"),
          when=lambda scene: _post(scene) and scene.sampling.preintegrated,
          description="pre-integrated transfer function for the step (Engel, Kraus & Ertl 2001)"),
    Stage("occupied_cells", _occupied_cells, inputs=("value_ranges", "occupied_rows", "preintegration"),
          when=_skipping, description="value-range cells a sample of opacity > 0 can lie in"),
    Stage("post_ray_bounds", _post_ray_bounds, fields=("camera", "image_size"),
          inputs=("supersample", "occupied_cells"), when=_skipping,
          description="per-pixel depth range of the occupied cells (post-classification)"),
)
