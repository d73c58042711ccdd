"""The oblique clip plane: opacities removed behind a plane (after the region of
interest), and the cut optionally capped like the region of interest's (thesis §2.4,
fig. 2.14).  Rays start or stop at the plane: see :func:`.pyramid.plane_depths` and the
``ray_bounds`` stage."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels.clip import clip_cap_kernel, clip_scale_kernel
from .._kernels.voxel import support_mask_kernel
from ..padding import pad_edges, padded_shape
from ..planner import Stage
from .classification import classified_opacity
from .roi import CapZone
from .volume import working_volume


@dataclass(frozen=True, eq=False)
class ClipOpacity:
    """Opacities after the region of interest and the clip plane, padded:
    (nz + 2, ny + 2, nx + 2) float32, and the cap zone (None without ``cap``)."""

    alpha: np.ndarray
    cap: CapZone | None


def _clip(context):
    scene = context.scene
    clip = scene.clip
    volume = working_volume(context)
    reference = context.settings["reference_spacing"]
    roi = context.inputs.get("roi")
    alpha = (classified_opacity(context) if roi is None else roi.alpha)[1:-1, 1:-1, 1:-1]
    i2w = np.ascontiguousarray(volume.index_to_world_matrix()[:3])
    width = clip.transition * reference
    reach = 0.5 * width + 1.5 * max(volume.spacing)
    point = np.asarray(clip.point, dtype=np.float64)
    normal = np.asarray(clip.normal, dtype=np.float64)
    old = context.previous
    if old is not None and old.alpha.shape == padded_shape(volume.shape):
        padded = old.alpha  # outdated: overwrite in place
    else:
        padded = np.empty(padded_shape(volume.shape), dtype=np.float32)
    zone = np.empty(volume.shape, dtype=np.uint8)
    clip_scale_kernel(alpha, i2w, point, normal, width, reach, padded[1:-1, 1:-1, 1:-1], zone)
    cap = None
    if clip.cap:
        # the zone and one voxel around it: every voxel whose color a capped sample reads
        grown_zone = np.empty(volume.shape, dtype=np.uint8)
        support_mask_kernel(zone.astype(np.float32), grown_zone)
        idx = np.flatnonzero(grown_zone).astype(np.int64)
        lut = context["opacity_lut"]
        colors = context["color_table"]
        normals = np.empty((idx.size, 3), dtype=np.float32)
        base = np.empty((idx.size, colors.table.shape[1]), dtype=np.float32)
        sx, sy, sz = volume.spacing
        clip_cap_kernel(volume.data, idx, i2w, point, normal, width, context["value_range"].low, sx, sy, sz,
                        reference, lut.table, lut.value_origin, lut.value_scale, lut.gradient_scale, colors.table,
                        colors.value_origin, colors.value_scale, padded[1:-1, 1:-1, 1:-1], normals, base)
        cap = CapZone.at(idx, volume.shape, normals, base, scene.shading.quantized_normals)
    pad_edges(padded)
    return ClipOpacity(padded, cap)


def _clip_cap(context):
    return context["clip"].cap


STAGES = (
    Stage("clip", _clip, fields=("clip", "shading.quantized_normals"),
          inputs=("supersample", "value_range", "opacity", "opacity_blur", "roi", "visible_voxels", "opacity_lut",
                  "color_table"),
          when=lambda scene: scene.clip is not None, description="opacity removed behind the clip plane"),
    Stage("clip_cap", _clip_cap, inputs=("clip",), when=lambda scene: scene.clip is not None and scene.clip.cap,
          description="the capped cut's shading inputs, along the clip plane"),
)
