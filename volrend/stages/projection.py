"""Stages of the intensity projections (MIP, MinIP, average): the data values padded
for interpolation, and per cell the range of values a sample can interpolate, which
lets MIP and MinIP skip cells exactly."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels.projection import planar_ranges, value_ranges
from ..padding import pad_edges, padded_shape
from ..planner import Stage
from .volume import working_volume

RANGE_SHIFT = 2  # value_ranges: cells of 4x4x4 voxels (and 16x16x16), post-classification's
# projection_ranges: MIP and MinIP test each sample against the fine cell of 2x2x2 voxels
# holding its voxel cell, and skip whole coarse cells of 16x16x16 voxels with a 3-D DDA
# (bench/RESULTS.md, issue 15's sixth session: with 4x4x4 fine cells MinIP drew 60 % more
# samples and took 5 % longer)
PROJECTION_SHIFT = 1
COARSE_SHIFT = 4


def _values(context):
    volume = working_volume(context)
    old = context.previous
    shape = padded_shape(volume.shape)
    padded = old if isinstance(old, np.ndarray) and old.shape == shape else np.empty(shape, dtype=np.float32)
    padded[1:-1, 1:-1, 1:-1] = volume.data
    pad_edges(padded)
    return padded


@dataclass(frozen=True, eq=False)
class ValueRanges:
    """Per cell of ``2**shift`` voxels (padded index coordinates) the minimum and maximum
    value a sample in it can interpolate: ``ranges`` (Cz, Cy, Cx, 2) float32, and
    ``coarse`` the same for cells of ``2**coarse_shift`` voxels; the projections' stage
    keeps them planar, (2, Cz, Cy, Cx): the minima, then the maxima."""

    ranges: np.ndarray
    coarse: np.ndarray
    shift: int
    coarse_shift: int


def _value_ranges(context):
    fine, coarse = value_ranges(context["values"], RANGE_SHIFT, COARSE_SHIFT)
    return ValueRanges(fine, coarse, RANGE_SHIFT, COARSE_SHIFT)


def _projection_ranges(context):
    fine, coarse = value_ranges(context["values"], PROJECTION_SHIFT, COARSE_SHIFT)
    return ValueRanges(planar_ranges(fine), planar_ranges(coarse), PROJECTION_SHIFT, COARSE_SHIFT)


STAGES = (
    Stage("values", _values, inputs=("supersample",), description="data values padded for interpolation"),
    Stage("value_ranges", _value_ranges, inputs=("values",),
          description="per-cell value range (4 and 16 voxels): exact post-classified skipping"),
    Stage("projection_ranges", _projection_ranges, inputs=("values",),
          description="per-cell value range (2 and 16 voxels): exact MIP/MinIP skipping"),
)
