"""The stages of the renderer, one module per family, assembled into the default graph.

Dependency order (each stage reads only stages above it)::

    supersample · value_range · gradient                         (volume.py)
    opacity_lut · opacity · opacity_blur · visible_voxels
        · channels · color_table                                 (classification.py)
    roi · roi_cap                                                (roi.py)
    clip · clip_cap                                              (clip.py)
    polygons · matte                                             (polygons.py)
    pyramid · bound_cells · slab · ray_bounds                    (pyramid.py)
    lighting · shadow_lights · light_buffer · normal_codes
        · surface · color · specular · depth_cue                 (shading.py)
    values · value_ranges                                        (projection.py)
    post_samples · occupied_rows · preintegration · occupied_cells
        · post_ray_bounds                                        (postclass.py)

To add a stage, declare a :class:`volrend.planner.Stage` in the module of its family
(or a new module) and list it in :data:`STAGE_MODULES` order; a ray family
(:mod:`volrend.rays`) names the stages it reads.
"""

from __future__ import annotations

from ..planner import StageGraph
from . import classification, clip, polygons, postclass, projection, pyramid, roi, shading, volume

STAGE_MODULES = (volume, classification, roi, clip, polygons, pyramid, shading, projection, postclass)


def default_graph() -> StageGraph:
    """A new graph of every built-in stage, in dependency order."""
    return StageGraph(stage for module in STAGE_MODULES for stage in module.STAGES)
