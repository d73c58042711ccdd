"""Data stages: the working volume (§2.5 slice supersampling), its value range and its
gradient (§2.2.1).  They depend on the data only, so no window, light or camera change
recomputes them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels.voxel import gradient_magnitude_kernel, sheared_gradient_kernel
from ..planner import Stage


def working_volume(context):
    """The volume the stages work on: the supersampled copy when there is one, else the source."""
    supersampled = context.inputs.get("supersample")
    return context.source if supersampled is None else supersampled


def _supersample(context):
    from ..resample import supersample_z

    sampling = context.scene.sampling
    return supersample_z(context.source, sampling.supersample_z, sampling.supersample_method)


@dataclass(frozen=True, eq=False)
class ValueRange:
    """The source volume's ``(low, high)`` data values (cubic supersampling can overshoot
    them, so the tables stay on the source's range)."""

    low: float
    high: float

    def __iter__(self):
        return iter((self.low, self.high))


def _value_range(context):
    low, high = context.source.value_range
    return ValueRange(low, high)


@dataclass(frozen=True, eq=False)
class GradientField:
    """The gradient of the working volume.

    Attributes
    ----------
    vectors : (nz, ny, nx, 3) float32
        (gx, gy, gz) per world unit along the world axes: index-space central
        differences (one-sided at the border) through the inverse transpose of the
        index → world linear part, so a rotated, flipped or skewed grid shades in world
        space; float64 arithmetic, stored clamped to the largest float32.
    magnitude : (nz, ny, nx) float32
        |∇f| in data units per reference voxel.
    maximum : float
        Largest magnitude.
    robust_maximum : float
        Its 99.5th percentile (a data-only number: eq. 2.4's default gradient scale).
    """

    vectors: np.ndarray
    magnitude: np.ndarray
    maximum: float
    robust_maximum: float


def _gradient(context):
    volume = working_volume(context)
    linear = np.ascontiguousarray(volume.index_to_world_matrix()[:3, :3])
    grad = np.empty(volume.shape + (3,), dtype=np.float32)
    sheared_gradient_kernel(volume.data, linear, grad)  # §2.2.1, ∇f = A^-T ∇_index f
    magnitude = np.empty(volume.shape, dtype=np.float32)
    gradient_magnitude_kernel(grad, context.settings["reference_spacing"], magnitude)
    g_max = float(magnitude.max())
    sample = magnitude.ravel()[:: max(1, magnitude.size // 2_000_000)]
    g_auto = float(np.percentile(sample, 99.5))
    if not g_auto > 0:
        g_auto = g_max if g_max > 0 else 1.0
    return GradientField(grad, magnitude, g_max, g_auto)


STAGES = (
    Stage("supersample", _supersample, fields=("sampling.supersample_z", "sampling.supersample_method"),
          when=lambda scene: scene.sampling.supersample_z > 1,
          description="finer slices before classification (§2.5, fig. 2.12)"),
    Stage("value_range", _value_range, description="the source's data range: the tables' axis"),
    Stage("gradient", _gradient, inputs=("supersample",), description="central-difference gradient (§2.2.1)"),
)
