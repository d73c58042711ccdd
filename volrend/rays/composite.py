"""The composite ray family: shaded samples composited front to back (eq. 2.11), by brute
force (ch. 2) or hierarchical enumeration (§3.2.1), with adaptive termination (§3.2.2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels.raycast import cast_rays_kernel
from ..stages.pyramid import NO_BOUNDS, Pyramid, RayBounds
from ..stages.polygons import render_opacity
from ..stages.shading import NO_DEPTH_CUE
from ..stages.volume import working_volume
from .family import RayFamily, results_view

BLOCK = 32  # rays per work item of the ray kernels, at the least (sparse batches) ...
WORK_ITEM = 2048  # ... and at most: 32 of the 8x8 tiles, a quarter of a 512-pixel tile row

# Prefetch distance along a ray, in reference voxels, for sparse batches of rays (fewer
# than a quarter of the pixels: the adaptive sampler's); dense batches (full frames,
# tile-ordered) go without (bench/RESULTS.md, "prefetch").
PREFETCH_VOXELS = 8.0

# the kernel's arithmetic precision is selected by the dtype of this one-element array
PRECISION_PROTOTYPE = {"float32": np.zeros(1, np.float32), "float64": np.zeros(1, np.float64)}


def work_block(n: int) -> int:
    """Rays per work item for a batch of ``n`` rays: about ``n / 64`` items (enough for the
    threads to even out), between :data:`BLOCK` and :data:`WORK_ITEM` rays each."""
    return int(min(WORK_ITEM, max(BLOCK, n // 64)))


@dataclass(frozen=True, eq=False)
class CompositeInputs:
    """Everything the composite ray kernel reads for one scene.

    Attributes
    ----------
    alpha : (nz + 2, ny + 2, nx + 2) float32
        Opacity per voxel, padded with copies of the edge voxels.
    color : (nz + 2, ny + 2, nx + 2, nc) float32
        Shaded color per voxel, padded likewise.
    pyramid : Pyramid
    bounds : RayBounds
        Per-pixel depth ranges (empty for brute force).
    camera : (15,) float64
        ``Camera.ray_parameters`` for the image size.
    world_to_index : (3, 4) float64
    width, height : int
    step_world : float
        Sample spacing along a ray, world units.
    step : float
        The same in reference voxels (eq. 5.1's opacity correction exponent).
    epsilon : float
        Termination at opacity 1 - epsilon.
    background : (3,) float64
    depth_cue : (4,) float64
        k1, k2, nearest and farthest depth of the box.
    use_pyramid, nearest : bool
    precision : (1,) float32 or float64
        Prototype selecting the kernel's arithmetic.
    lead : float
        Prefetch distance for sparse batches, world units (0: none).
    jitter : int
        Jittered ray starts' seed, -1 for none (``Sampling.jitter``).
    """

    alpha: np.ndarray
    color: np.ndarray
    pyramid: Pyramid
    bounds: RayBounds
    camera: np.ndarray
    world_to_index: np.ndarray
    width: int
    height: int
    step_world: float
    step: float
    epsilon: float
    background: np.ndarray
    depth_cue: np.ndarray
    use_pyramid: bool
    nearest: bool
    precision: np.ndarray
    lead: float
    jitter: int = -1


def composite_inputs(renderer, scene, plan) -> CompositeInputs:
    """The composite kernel's inputs from a plan's results."""
    view = results_view(plan, renderer.source)
    smp = scene.sampling
    w, h = scene.image_size
    volume = working_volume(view)
    bounds = plan["ray_bounds"] if plan["ray_bounds"] is not None else NO_BOUNDS
    cue = plan["depth_cue"] if plan["depth_cue"] is not None else NO_DEPTH_CUE
    reference = renderer.reference_spacing
    return CompositeInputs(
        alpha=render_opacity(view), color=plan["color"], pyramid=plan["pyramid"], bounds=bounds,
        camera=scene.camera.ray_parameters(w, h),
        world_to_index=np.ascontiguousarray(volume.world_to_index_matrix()[:3], dtype=np.float64),
        width=w, height=h, step_world=smp.step * reference, step=smp.step, epsilon=smp.epsilon,
        background=np.asarray(scene.background, dtype=np.float64), depth_cue=cue.parameters,
        use_pyramid=smp.method == "pyramid", nearest=smp.interpolation == "nearest",
        precision=PRECISION_PROTOTYPE[smp.precision],
        # brute-force rays draw every sample: the hardware prefetcher follows them, and
        # the explicit hints only cost
        lead=0.0 if smp.method == "brute" else PREFETCH_VOXELS * reference,
        jitter=smp.jitter_seed if smp.jitter else -1)


class CompositeFamily(RayFamily):
    """Compositing of classified, shaded samples (chs. 2–3)."""

    name = "composite"
    stages = ("color", "pyramid", "ray_bounds", "depth_cue", "specular")

    def applies(self, scene) -> bool:
        return True

    def inputs(self, renderer, scene, plan) -> CompositeInputs:
        return composite_inputs(renderer, scene, plan)

    def cast_into(self, renderer, scene, inputs: CompositeInputs, pixels, rgba, depth, counts, scatter) -> None:
        lead = inputs.lead
        if 4 * pixels.shape[0] >= inputs.width * inputs.height:
            lead = 0.0  # a dense batch: no prefetch hints (see PREFETCH_VOXELS)
        p = inputs.pyramid
        cast_rays_kernel(inputs.alpha, inputs.color, p.flat, p.bricks, p.offsets, inputs.use_pyramid, p.levels[0],
                         inputs.bounds.near, inputs.bounds.far, inputs.camera, inputs.world_to_index, inputs.width,
                         inputs.height, pixels, inputs.step_world, inputs.step, inputs.epsilon, inputs.background,
                         inputs.depth_cue, rgba, depth, counts, work_block(pixels.shape[0]), inputs.nearest,
                         inputs.precision, scatter, lead, inputs.jitter)
