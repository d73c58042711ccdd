"""Stages of post-classification (:mod:`volrend.rays.post`): the data's gradient per index
step, padded for interpolation at the samples (data-only); the occupied rows of the
opacity table, which make empty-cell skipping exact; and the pre-integrated transfer
function, rebuilt only when the classification or the step changes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels.postclass import occupied_rows, preintegration_table
from ..padding import pad_edges
from ..planner import Stage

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


STAGES = (
    Stage("index_gradient", _index_gradient, inputs=("values",), when=_post,
          description="gradient per index step, padded: interpolated at the samples (post-classification)"),
    Stage("occupied_rows", _occupied_rows, inputs=("opacity_lut",), when=_post,
          description="opacity table rows with opacity > 0: exact empty-cell skipping"),
    Stage("preintegration", _preintegration, fields=("sampling.step",), inputs=("opacity_lut", "color_table"),
          when=lambda scene: _post(scene) and scene.sampling.preintegrated,
          description="pre-integrated transfer function for the step (Engel, Kraus & Ertl 2001)"),
)
