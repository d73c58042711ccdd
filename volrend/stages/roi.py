"""The region of interest (thesis §2.4, figs. 2.13–2.14): opacities scaled in or out of
a box with a smooth transition, and optionally the cut capped as if the removed region
held air."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels.roi import cap_zone_kernel, roi_scale_kernel, roi_scale_list_kernel
from .._kernels.voxel import normal_codes_kernel, support_mask_kernel
from ..padding import pad_edges, padded_shape
from ..planner import Stage
from .classification import classified_opacity
from .shading import NORMAL_TABLE_RES
from .volume import working_volume


@dataclass(frozen=True, eq=False)
class CapZone:
    """The voxels whose color a capped sample reads, with what shading needs there.

    Attributes
    ----------
    flat, padded : (m,) int64
        Flat indices in the volume and in the padded volume.
    normals : (m, 3) float32
    base : (m, nc) float32
        Base colors.
    codes : (m,) uint32 or None
        Octahedral normal codes (quantized normals only).
    """

    flat: np.ndarray
    padded: np.ndarray
    normals: np.ndarray
    base: np.ndarray
    codes: np.ndarray | None

    @classmethod
    def at(cls, flat, shape, normals, base, quantized: bool) -> "CapZone":
        """The cap zone of the voxels ``flat`` (flat indices into a volume of ``shape``),
        with their normals and base colors, and their normal codes when shading uses
        quantized normals."""
        k, j, i = np.unravel_index(flat, shape)
        padded = ((k + 1) * (shape[1] + 2) + j + 1) * (shape[2] + 2) + i + 1
        codes = None
        if quantized:
            codes = np.empty(flat.size, dtype=np.uint32)
            normal_codes_kernel(normals, NORMAL_TABLE_RES, codes)
        return cls(flat, padded, normals, base, codes)


@dataclass(frozen=True, eq=False)
class RegionOpacity:
    """Opacities after the region of interest, padded: (nz + 2, ny + 2, nx + 2) float32,
    and the cap zone (None without ``cap``)."""

    alpha: np.ndarray
    cap: CapZone | None


def _roi(context):
    scene = context.scene
    roi = scene.roi
    volume = working_volume(context)
    reference = context.settings["reference_spacing"]
    alpha = classified_opacity(context)[1:-1, 1:-1, 1:-1]
    visible = context["visible_voxels"]
    i2w = np.ascontiguousarray(volume.index_to_world_matrix()[:3])
    width = roi.transition * reference
    reach = 0.5 * width + 1.5 * max(volume.spacing)
    bmin, bmax = np.asarray(roi.box_min), np.asarray(roi.box_max)
    padded = np.empty(padded_shape(volume.shape), dtype=np.float32)
    if roi.cap:
        zone = np.empty(volume.shape, dtype=np.uint8)
        roi_scale_kernel(alpha, i2w, bmin, bmax, width, roi.scale, roi.inside, reach, padded[1:-1, 1:-1, 1:-1], zone)
    else:
        # only voxels that can have α > 0 need scaling (α = 0 stays 0)
        padded.fill(0.0)  # touch every page now, not in the pyramid pass
        roi_scale_list_kernel(alpha, visible.flat, visible.padded, i2w, bmin, bmax, width, roi.scale, roi.inside,
                              padded.reshape(-1))
    cap = None
    if roi.cap:
        # the zone and one voxel around it: every voxel whose color a capped sample reads
        grown_zone = np.empty(volume.shape, dtype=np.uint8)
        support_mask_kernel(zone.astype(np.float32), grown_zone)
        idx = np.flatnonzero(grown_zone).astype(np.int64)
        lut = context["opacity_lut"]
        colors = context["color_table"]
        normals = np.empty((idx.size, 3), dtype=np.float32)
        base = np.empty((idx.size, colors.table.shape[1]), dtype=np.float32)
        cap_zone_kernel(volume.data, idx, i2w, bmin, bmax, width, roi.scale, roi.inside,
                        context["value_range"].low, reference, lut.table, lut.value_origin,
                        lut.value_scale, lut.gradient_scale, colors.table, colors.value_origin, colors.value_scale,
                        padded[1:-1, 1:-1, 1:-1], normals, base)
        cap = CapZone.at(idx, volume.shape, normals, base, scene.shading.quantized_normals)
    pad_edges(padded)
    return RegionOpacity(padded, cap)


def _roi_cap(context):
    return context["roi"].cap


STAGES = (
    Stage("roi", _roi, fields=("roi", "shading.quantized_normals"),
          inputs=("supersample", "value_range", "opacity", "opacity_blur", "visible_voxels", "opacity_lut",
                  "color_table"),
          when=lambda scene: scene.roi is not None, description="opacity scaled in a box (§2.4)"),
    Stage("roi_cap", _roi_cap, inputs=("roi",), when=lambda scene: scene.roi is not None and scene.roi.cap,
          description="the capped cut's shading inputs (fig. 2.14)"),
)
