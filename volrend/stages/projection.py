"""Stages of the intensity projections (MIP, MinIP, average): the data values padded
for interpolation, and per cell the range of values a sample can interpolate, which
lets MIP and MinIP skip cells exactly."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels.projection import value_ranges
from ..padding import pad_edges, padded_shape
from ..planner import Stage
from .volume import working_volume

RANGE_SHIFT = 2  # cells of 4x4x4 voxels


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
    ``coarse`` the same for cells four times as wide."""

    ranges: np.ndarray
    coarse: np.ndarray
    shift: int


def _value_ranges(context):
    fine, coarse = value_ranges(context["values"], RANGE_SHIFT)
    return ValueRanges(fine, coarse, RANGE_SHIFT)


STAGES = (
    Stage("values", _values, inputs=("supersample",), description="data values padded for interpolation"),
    Stage("value_ranges", _value_ranges, inputs=("values",),
          description="per-cell value range: exact MIP/MinIP skipping"),
)
