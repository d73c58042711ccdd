"""Polygons inside the volume (thesis ch. 5): the scene's meshes as a bounding-volume
hierarchy for the hybrid ray tracer (§5.2.1), or scan-converted onto the voxel grid and
matted with the volume's opacities (§5.2.2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import polygons
from ..planner import Stage
from .classification import classified_opacity
from .volume import working_volume


def region_opacity(context):
    """The padded opacities after classification, blur, the region of interest and the clip plane."""
    clip = context.inputs.get("clip")
    if clip is not None:
        return clip.alpha
    roi = context.inputs.get("roi")
    return classified_opacity(context) if roi is None else roi.alpha


def render_opacity(context):
    """The padded opacities the rays composite: :func:`region_opacity`, matted with the
    scan-converted polygons when there are any."""
    matte = context.inputs.get("matte")
    return region_opacity(context) if matte is None else matte.alpha


def _polygons(context):
    scene = context.scene
    volume = working_volume(context)
    rendering = scene.polygon_rendering
    if rendering.method == "scan":  # §5.2.2
        return polygons.scan_convert(volume, scene.polygons, rendering.filter_width,
                                     context.settings["reference_spacing"])
    return polygons.build_geometry(volume, scene.polygons)  # §5.2.1


@dataclass(frozen=True, eq=False)
class Matte:
    """Scan-converted polygons matted with the volume (§5.2.2).

    Attributes
    ----------
    alpha : (nz + 2, ny + 2, nx + 2) float32
        Composite opacity ``αg + αv (1 - αg)``, padded.
    volume_alpha : (nz + 2, ny + 2, nx + 2) float32
        The volume's own opacity (after the region of interest), for the color matte.
    grid : polygons.ScanGrid
    """

    alpha: np.ndarray
    volume_alpha: np.ndarray
    grid: polygons.ScanGrid


def _matte(context):
    volume_alpha = region_opacity(context)
    grid = context["polygons"]
    return Matte(polygons.composite_opacity(volume_alpha, grid), volume_alpha, grid)


STAGES = (
    Stage("polygons", _polygons, fields=("polygons", "polygon_rendering.method", "polygon_rendering.filter_width"),
          inputs=("supersample",), when=lambda scene: bool(scene.polygons),
          description="meshes as a BVH (hybrid, §5.2.1) or scan-converted (§5.2.2)"),
    Stage("matte", _matte, inputs=("opacity", "opacity_blur", "roi", "clip", "polygons"),
          when=lambda scene: bool(scene.polygons) and scene.polygon_rendering.method == "scan",
          description="volume and polygon opacities matted (§5.2.2)"),
)
