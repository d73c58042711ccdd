"""Classification: opacity from value and gradient magnitude (eqs. 2.2–2.4).

The formulas are evaluated exactly by :func:`isovalue_opacity` and
:func:`region_boundary_opacity`; the renderer samples them once into a 2-D lookup table
over (value, gradient magnitude) and looks each voxel up bilinearly, so a parameter
change costs one table build plus one lookup per voxel (§2.2.3).
"""

from __future__ import annotations

import numpy as np

from ._kernels.voxel import lut2d_lookup_kernel
from .scene import IsovalueContours, RegionBoundaries

# The lookup kernels hold the table scales in float32: a scale above this is inf there
FLOAT32_MAX = float(np.finfo(np.float32).max)


def isovalue_opacity(f, g, value, opacity, thickness):
    """Opacity of one isovalue contour surface (eq. 2.2).

    Parameters
    ----------
    f : array_like
        Data values.
    g : array_like
        Gradient magnitude, data units per reference voxel (broadcast with ``f``).
    value, opacity, thickness : float
        ``fv``, ``αv`` and the transition thickness ``r`` (voxels).

    Returns
    -------
    ndarray of float64, the broadcast shape of ``f`` and ``g``, values in [0, 1].
    """
    f = np.asarray(f, dtype=np.float64)
    g = np.asarray(g, dtype=np.float64)
    f, g = np.broadcast_arrays(f, g)
    out = np.zeros(f.shape)
    flat = g <= 0
    out[flat & (f == value)] = opacity  # eq. 2.2, first branch
    rg = thickness * g
    inside = (~flat) & (f - rg <= value) & (value <= f + rg)
    with np.errstate(divide="ignore", invalid="ignore"):
        ramp = 1.0 - np.abs(value - f) / rg
    out[inside] = opacity * ramp[inside]  # eq. 2.2, second branch
    return np.clip(out, 0.0, 1.0)


def combine_opacities(alphas):
    """Several surfaces' opacities combined (eq. 2.3): ``1 - Π (1 - α_n)``.

    alphas: sequence of arrays of the same shape; returns float64 array.
    """
    trans = np.ones_like(np.asarray(alphas[0], dtype=np.float64))
    for a in alphas:
        trans = trans * (1.0 - np.asarray(a, dtype=np.float64))
    return 1.0 - trans


def region_boundary_opacity(f, g, values, opacities, gradient_scale):
    """Opacity of region boundaries between tissues (eq. 2.4), clamped to [0, 1].

    Parameters
    ----------
    f, g : array_like
        Data values and gradient magnitude (data units per reference voxel).
    values : sequence of float
        Tissue values ``fv_1 < ... < fv_N``.
    opacities : sequence of float
        Tissue opacities ``αv_1 .. αv_N``.
    gradient_scale : float
        ``g`` that counts as a full-strength boundary: the factor ``|∇f|`` of eq. 2.4
        is used as ``g / gradient_scale``.

    Returns
    -------
    ndarray of float64 in [0, 1].
    """
    f = np.asarray(f, dtype=np.float64)
    g = np.asarray(g, dtype=np.float64)
    f, g = np.broadcast_arrays(f, g)
    values = np.asarray(values, dtype=np.float64)
    opacities = np.asarray(opacities, dtype=np.float64)
    ramp = np.interp(f, values, opacities)  # the bracket of eq. 2.4
    ramp = np.where((f < values[0]) | (f > values[-1]), 0.0, ramp)
    return np.clip(g / gradient_scale * ramp, 0.0, 1.0)  # eq. 2.4 with normalised |∇f|


def opacity_function(classification, gradient_scale_auto):
    """A vectorised ``alpha(f, g)`` for a classification.

    ``gradient_scale_auto`` replaces a ``RegionBoundaries.gradient_scale`` of None.
    """
    if hasattr(classification, "opacity_function"):  # TransferFunction
        return classification.opacity_function(gradient_scale_auto)
    if isinstance(classification, RegionBoundaries):
        values = [t.value for t in classification.tissues]
        opac = [t.opacity for t in classification.tissues]
        gs = classification.gradient_scale or gradient_scale_auto
        return lambda f, g: region_boundary_opacity(f, g, values, opac, gs)
    if isinstance(classification, IsovalueContours):
        surfaces = classification.surfaces

        def fn(f, g):
            return combine_opacities([isovalue_opacity(f, g, s.value, s.opacity, s.thickness) for s in surfaces])

        return fn
    raise TypeError(f"unknown classification {type(classification).__name__}")


def build_opacity_lut(classification, value_range, g_max, gradient_scale_auto, bins=(4096, 512)):
    """Sample the opacity function on a regular (value, gradient) grid.

    Returns
    -------
    lut : (nv, ng) float32
    v0, v_scale, g_scale : float
        Table coordinates: row ``(f - v0) * v_scale``, column ``g * g_scale``.
    """
    nv, ng = bins
    v0, v1, nv = table_axis(value_range, nv)
    g_top = float(g_max) if g_max > 0 and np.isfinite(g_max) else 1.0
    g_top = max(g_top, (ng - 1) / FLOAT32_MAX)  # gradients below ~1e-36: a float32-finite column scale
    fv = np.linspace(v0, v1, nv)
    gv = np.linspace(0.0, g_top, ng)
    if isinstance(classification, RegionBoundaries):
        # eq. 2.4 separates: the tissue ramp over value times |∇f| / scale, clamped;
        # an outer product builds the same table as the general path, ~10x faster
        values = [t.value for t in classification.tissues]
        ramp = np.where((fv < values[0]) | (fv > values[-1]), 0.0, np.interp(fv, values,
                                                                              [t.opacity for t in classification.tissues]))
        gs = classification.gradient_scale or gradient_scale_auto
        lut = np.minimum(np.outer(ramp.astype(np.float32), (gv / gs).astype(np.float32)), np.float32(1.0))
    else:
        lut = opacity_function(classification, gradient_scale_auto)(fv[:, None], gv[None, :])
        if isinstance(classification, IsovalueContours):
            # eq. 2.2's first branch (f = fv and |∇f| = 0: αv) lives on a line of the
            # table: the rows either side of fv hold it in the g = 0 column, so a plateau
            # at the isovalue (looked up between those rows) gets αv, not 0
            lut = np.array(lut, dtype=np.float64)
            row = (v1 - v0) / (nv - 1)
            alphas = [np.where(np.abs(fv - s.value) < row, s.opacity, 0.0) for s in classification.surfaces]
            lut[:, 0] = np.maximum(lut[:, 0], combine_opacities(alphas))
    return (np.ascontiguousarray(lut, dtype=np.float32), v0, (nv - 1) / (v1 - v0), (ng - 1) / g_top)


def table_axis(value_range, bins: int) -> tuple:
    """``(v0, v1, bins)`` of a lookup table's value axis over ``value_range``.

    A constant range, or one so narrow that the table scale would overflow (a span below
    about 1e-35 of the bins), becomes a two-row table from ``v0`` to ``v0 + 1`` — or to
    ``v0 + 1e-6 |v0|`` where ``v0 + 1`` would equal ``v0`` (|v0| past about 1e16).
    """
    v0, v1 = float(value_range[0]), float(value_range[1])
    if not (np.isfinite(v0) and np.isfinite(v1)):
        raise ValueError(f"value range must be finite, got {value_range!r}")
    with np.errstate(over="ignore", divide="ignore"):
        scale = (bins - 1) / (v1 - v0) if v1 > v0 else np.inf
    if v1 <= v0 or not scale <= FLOAT32_MAX:  # constant data: two rows, one unit (or 1e-6 of |v0|) apart
        return v0, v0 + max(1.0, abs(v0) * 1e-6), 2
    return v0, v1, int(bins)


def build_color_lut(classification, value_range, bins=4096, gray=False):
    """Base color by value, interpolated between tissues (or surfaces) by value.

    Returns ``(lut (nv, nc) float32, v0, v_scale)`` with nc = 1 when ``gray``.
    """
    v0, v1, nv = table_axis(value_range, bins)
    fv = np.linspace(v0, v1, nv)
    if hasattr(classification, "base_colors"):  # TransferFunction
        lut = classification.base_colors(fv)[:, :1] if gray else classification.base_colors(fv)
        return np.ascontiguousarray(lut, dtype=np.float32), v0, (nv - 1) / (v1 - v0)
    items = classification.color_stops
    values = np.array([t.value for t in items])
    colors = np.array([t.color for t in items])
    lut = np.stack([np.interp(fv, values, colors[:, c]) for c in range(3)], axis=1)
    if gray:
        lut = lut[:, :1]
    return np.ascontiguousarray(lut, dtype=np.float32), v0, (nv - 1) / (v1 - v0)


def is_gray(classification, shading) -> bool:
    """True when every color in play is a gray level (the 1-channel fast path)."""
    if hasattr(classification, "base_colors"):  # TransferFunction
        colors = list(classification.colors)
    else:
        colors = [t.color for t in classification.color_stops]
    colors = colors + [shading.ambient_color] + list(shading.light_colors)
    return all(c[0] == c[1] == c[2] for c in colors)


def lookup_opacity(data, gmag, lut, v0, v_scale, g_scale, out=None):
    """Per-voxel bilinear lookup in the opacity table.

    data, gmag: (nz, ny, nx) float32; returns (nz, ny, nx) float32 (``out`` if given).
    """
    if out is None:
        out = np.empty(data.shape, dtype=np.float32)
    lut2d_lookup_kernel(data, gmag, lut, float(v0), float(v_scale), float(g_scale), out)
    return out
