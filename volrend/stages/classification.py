"""Classification stages (eqs. 2.2–2.4): the opacity table over (value, gradient), the
per-voxel opacities, the optional §2.5 opacity blur, the voxels a ray can read, and the
base-color table.  A window move recomputes these but never the gradient."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import classify
from .._kernels.blocks import BLOCK, block_ranges_kernel, lut2d_lookup_blocks_kernel
from .._kernels.support import compact_kernel, lut2d_lookup_padded_kernel, support_mask_separable_kernel
from ..padding import pad_edges, padded_shape
from ..planner import Stage
from .volume import working_volume


@dataclass(frozen=True, eq=False)
class OpacityTable:
    """Opacity sampled over (value, gradient magnitude) (§2.2.3).

    Attributes
    ----------
    table : (nv, ng) float32
    value_origin, value_scale, gradient_scale : float
        Row ``(f - value_origin) * value_scale``, column ``g * gradient_scale``.
    """

    table: np.ndarray
    value_origin: float
    value_scale: float
    gradient_scale: float


def _opacity_table(context):
    gradient = context["gradient"]
    table, v0, vs, gs = classify.build_opacity_lut(context.scene.classification, tuple(context["value_range"]),
                                                   gradient.maximum, gradient.robust_maximum,
                                                   context.settings["lut_bins"])
    return OpacityTable(table, v0, vs, gs)


def _value_blocks(context):
    volume = working_volume(context)
    nz, ny, nx = volume.shape
    ranges = np.empty((nz, ny, -(-nx // BLOCK), 2), dtype=np.float32)
    block_ranges_kernel(volume.data, ranges)
    return ranges


def _opacity(context):
    volume = working_volume(context)
    lut = context["opacity_lut"]
    gradient = context["gradient"]
    shape = padded_shape(volume.shape)
    old = context.previous
    reuse = isinstance(old, np.ndarray) and old.shape == shape
    padded = old if reuse else np.empty(shape, dtype=np.float32)
    table = lut.table
    if table.shape[0] >= 2 and table.shape[1] >= 2 and table.dtype == np.float32:
        # per-block value ranges: the blocks the table leaves transparent are skipped
        # (zeroed once when they held opacities), the result is the full lookup's
        ranges = context["value_blocks"]
        written = context.workspace.get("written")
        if not reuse or written is None or written.shape != ranges.shape[:3]:
            written = context.workspace["written"] = np.ones(ranges.shape[:3], dtype=np.uint8)
        lut2d_lookup_blocks_kernel(volume.data, gradient.magnitude, table, lut.value_origin, lut.value_scale,
                                   lut.gradient_scale, ranges, written, padded)
    elif table.shape[0] >= 2 and table.shape[1] >= 2:
        context.workspace.pop("written", None)
        lut2d_lookup_padded_kernel(volume.data, gradient.magnitude, table, lut.value_origin, lut.value_scale,
                                   lut.gradient_scale, padded)
    else:
        context.workspace.pop("written", None)
        classify.lookup_opacity(volume.data, gradient.magnitude, table, lut.value_origin, lut.value_scale,
                                lut.gradient_scale, out=padded[1:-1, 1:-1, 1:-1])
    pad_edges(padded)
    return padded


def _opacity_blur(context):
    from ..resample import gaussian_blur

    alpha = context["opacity"]
    out = np.empty_like(alpha)
    gaussian_blur(alpha[1:-1, 1:-1, 1:-1], context.scene.sampling.opacity_blur, out=out[1:-1, 1:-1, 1:-1])
    pad_edges(out)
    return out


def classified_opacity(context) -> np.ndarray:
    """The padded opacity volume after classification (and the blur, when on)."""
    blurred = context.inputs.get("opacity_blur")
    return context.inputs["opacity"] if blurred is None else blurred


@dataclass(frozen=True, eq=False)
class VisibleVoxels:
    """The voxels whose color a ray can read: α > 0 or a neighbour's is (§2.3).

    Attributes
    ----------
    flat : (m,) int64
        Their flat indices in the volume, increasing.
    padded : (m,) int64
        The same voxels' flat indices in the one-voxel-padded volume.
    mask : (nz, ny, nx) uint8
    """

    flat: np.ndarray
    padded: np.ndarray
    mask: np.ndarray


def grown(workspace, name, n, dtype, columns=None):
    """A view of ``n`` rows of a workspace buffer that only ever grows.

    Per-voxel lists change length with every window move; carving them out of one
    buffer per list spares the page faults of a fresh allocation each time.  The view
    is overwritten the next time the same list is built.
    """
    buf = workspace.get(name)
    tail = () if columns is None else (columns,)
    if buf is None or buf.shape[0] < n or buf.dtype != dtype or buf.shape[1:] != tail:
        buf = np.empty((max(n, int(1.25 * n)),) + tail, dtype=dtype)
        workspace[name] = buf
    return buf[:n]


def support_voxels(alpha: np.ndarray, mask=None, scratch=None, allocate=None) -> VisibleVoxels:
    """The voxels whose color can be read: α > 0 or a neighbour's is.

    Parameters
    ----------
    alpha : (nz, ny, nx) float32
        Opacities (a view, e.g. the padded volume's interior).
    mask, scratch : (nz, ny, nx) uint8, optional
        Buffers to reuse.
    allocate : callable(name, n) -> (n,) int64, optional
        Supplies the index arrays.

    Returns
    -------
    VisibleVoxels
        Only these are shaded (the thesis shades non-empty voxels only, §2.3; their
        neighbours are needed too, since trilinear interpolation reads all 8 corners).
    """
    if mask is None or mask.shape != alpha.shape:
        mask = np.empty(alpha.shape, dtype=np.uint8)
    if scratch is None or scratch.shape != alpha.shape:
        scratch = np.empty(alpha.shape, dtype=np.uint8)
    support_mask_separable_kernel(alpha, scratch, mask)
    per_slice = mask.reshape(mask.shape[0], -1).sum(axis=1, dtype=np.int64)
    counts = np.concatenate([[0], np.cumsum(per_slice)]).astype(np.int64)
    n = int(counts[-1])
    allocate = allocate or (lambda name, m: np.empty(m, dtype=np.int64))
    flat = allocate("support_flat", n)
    padded = allocate("support_padded", n)
    compact_kernel(mask, counts, flat, padded)
    return VisibleVoxels(flat, padded, mask)


def _visible_voxels(context):
    alpha = classified_opacity(context)[1:-1, 1:-1, 1:-1]
    ws = context.workspace
    old = context.previous
    scratch = ws.get("scratch")
    if scratch is None or scratch.shape != alpha.shape:
        scratch = ws["scratch"] = np.empty(alpha.shape, dtype=np.uint8)
    return support_voxels(alpha, old.mask if old is not None else None, scratch,
                          lambda name, m: grown(ws, name, m, np.int64))


def _channels(context) -> int:
    scene = context.scene
    # scan-converted polygons are matted into the color volume: it needs their RGB
    gray = classify.is_gray(scene.classification, scene.shading) and not (
        scene.polygons and scene.polygon_rendering.method == "scan")
    return 1 if gray else 3


@dataclass(frozen=True, eq=False)
class ColorTable:
    """Base color by value, interpolated between tissues (or surfaces).

    Attributes
    ----------
    table : (nv, nc) float32
        nc = 1 (gray) or 3.
    value_origin, value_scale : float
        Row ``(f - value_origin) * value_scale``.
    """

    table: np.ndarray
    value_origin: float
    value_scale: float


def _color_table(context):
    table, v0, vs = classify.build_color_lut(context.scene.classification, tuple(context["value_range"]),
                                             context.settings["lut_bins"][0], gray=context["channels"] == 1)
    return ColorTable(table, v0, vs)


STAGES = (
    Stage("opacity_lut", _opacity_table, fields=("classification.opacity_parameters",),
          inputs=("value_range", "gradient"), description="opacity over (value, |∇f|) (eqs. 2.2–2.4)"),
    Stage("value_blocks", _value_blocks, inputs=("supersample",),
          description="value range of each 8-voxel run along x (data only)"),
    Stage("opacity", _opacity, inputs=("supersample", "gradient", "opacity_lut", "value_blocks"),
          description="per-voxel opacity, padded"),
    Stage("opacity_blur", _opacity_blur, fields=("sampling.opacity_blur",), inputs=("opacity",),
          when=lambda scene: scene.sampling.opacity_blur > 0, description="Gaussian blur of the opacities (§2.5)"),
    Stage("visible_voxels", _visible_voxels, inputs=("opacity", "opacity_blur"),
          description="voxels a ray can read (§2.3)"),
    Stage("channels", _channels, fields=("classification.color_parameters", "shading.ambient_color",
                                         "shading.light_colors", "polygons", "polygon_rendering.method"),
          keyed_by_value=True, description="1 when every color is a gray level, else 3"),
    Stage("color_table", _color_table, fields=("classification.color_parameters",), inputs=("value_range", "channels"),
          description="base color by value"),
)
