"""Ray families: the ray casters, each behind one object that names the stages it reads,
builds its kernel's inputs from them and casts rays.

A family is registered beside the others (:func:`register`); the renderer takes the
first registered family whose ``applies(scene)`` is true, so adding one (a projection
mode, a GPU back end) needs no edit to the renderer or the planner.  Built in:

``projection``
    Maximum, minimum and average intensity projections (``Scene.blend``), in a thin
    slab if asked, with exact skipping of cells that cannot change them.
``hybrid``
    Polygons (ray-traced, §5.2.1) inside the volume, with edge supersampling.
``post``
    Post-classification (``Sampling.classification == "post"``): value and gradient
    interpolated at each sample, then classified and shaded; pre-integration, jitter.
``composite``
    Front-to-back compositing of shaded samples (eq. 2.11): brute force (ch. 2) or
    hierarchical enumeration (§3.2.1), with adaptive termination (§3.2.2).
"""

from .composite import CompositeFamily
from .family import RayFamily, families, family_for, register, results_view, unregister
from .hybrid import HybridFamily
from .post import PostFamily
from .projection import ProjectionFamily

register(CompositeFamily(), first=False)
register(PostFamily(), first=True)
register(HybridFamily(), first=True)
register(ProjectionFamily(), first=True)

__all__ = ["RayFamily", "register", "unregister", "families", "family_for", "results_view"]
