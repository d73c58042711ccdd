"""The post-classification ray family (``Sampling.classification == "post"``): each
sample interpolates the data value and gradient, then is classified by the (value,
|∇f|) opacity table (eqs. 2.2-2.4) and shaded there (eq. 2.1), optionally with a
pre-integrated transfer function and jittered ray starts; empty cells are skipped
exactly by their value ranges (see :mod:`volrend._kernels.postclass`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels.postclass import post_rays
from ..stages.pyramid import NO_BOUNDS, RayBounds
from ..stages.shading import NO_DEPTH_CUE
from ..stages.volume import working_volume
from .composite import work_block
from .family import RayFamily, results_view

NO_TABLE = np.zeros((1, 1, 1, 1), dtype=np.float32)
NO_MASK = np.zeros((0, 0, 0), dtype=np.uint8)


@dataclass(frozen=True, eq=False)
class PostInputs:
    """Everything the post-classification kernel reads for one scene (the arguments of
    :func:`volrend._kernels.postclass.post_rays`, by name)."""

    samples: np.ndarray
    ranges: np.ndarray
    coarse: np.ndarray
    shift: int
    use_ranges: bool
    mask: np.ndarray
    occupied: np.ndarray
    occupied_origin: float
    occupied_scale: float
    opacity: np.ndarray
    value_origin: float
    value_scale: float
    gradient_scale: float
    colors: np.ndarray
    color_origin: float
    color_scale: float
    lights: np.ndarray
    shading: np.ndarray
    preintegration: np.ndarray
    preintegration_origin: float
    preintegration_scale: float
    preintegration_gradient_scale: float
    preintegrated: bool
    camera: np.ndarray
    world_to_index: np.ndarray
    reference: float
    width: int
    height: int
    step_world: float
    step: float
    epsilon: float
    background: np.ndarray
    depth_cue: np.ndarray
    jitter_seed: int
    bounds: RayBounds


def light_rows(scene, lighting) -> np.ndarray:
    """(S, 9) float64: each light's world direction, halfway vector and colour."""
    colors = np.array(scene.shading.light_colors, dtype=np.float64).reshape(-1, 3)
    return np.ascontiguousarray(np.concatenate([lighting.directions.reshape(-1, 3), lighting.halfways.reshape(-1, 3),
                                                colors], axis=1), dtype=np.float64)


def shading_row(shading) -> np.ndarray:
    """(8,) float64: ka, kd, ks, n, n as a whole number (0 if not), ambient colour."""
    n = shading.specular_power
    n_int = int(n) if float(n).is_integer() and n <= 1024 else 0
    return np.array([shading.ambient, shading.diffuse, shading.specular, n, n_int, *shading.ambient_color],
                    dtype=np.float64)


class PostFamily(RayFamily):
    """Post-classified, shaded samples (or pre-integrated segments) composited front to
    back (eq. 2.11), with exact empty-cell skipping and adaptive termination (§3.2.2)."""

    name = "post"
    stages = ("values", "value_ranges", "post_samples", "post_opacity_lut", "occupied_rows", "color_table",
              "lighting", "depth_cue", "preintegration", "cell_mask", "post_ray_bounds")

    def applies(self, scene) -> bool:
        return scene.blend == "composite" and scene.sampling.classification == "post"

    def inputs(self, renderer, scene, plan) -> PostInputs:
        view = results_view(plan, renderer.source)
        volume = working_volume(view)
        smp = scene.sampling
        w, h = scene.image_size
        lut = plan["post_opacity_lut"]
        colors = plan["color_table"]
        ranges = plan["value_ranges"]
        pre = plan["preintegration"] if smp.preintegrated else None
        occupied = pre.occupied if pre is not None else plan["occupied_rows"]
        cue = plan["depth_cue"] if plan["depth_cue"] is not None else NO_DEPTH_CUE
        bounds = plan["post_ray_bounds"] if plan["post_ray_bounds"] is not None else NO_BOUNDS
        reference = renderer.reference_spacing
        return PostInputs(
            samples=plan["post_samples"], ranges=ranges.ranges, coarse=ranges.coarse,
            shift=ranges.shift, use_ranges=smp.method == "pyramid",
            mask=plan["cell_mask"] if plan["cell_mask"] is not None else NO_MASK, occupied=occupied.counts,
            occupied_origin=occupied.origin, occupied_scale=occupied.scale, opacity=lut.table,
            value_origin=lut.value_origin, value_scale=lut.value_scale, gradient_scale=lut.gradient_scale,
            colors=np.ascontiguousarray(colors.table, dtype=np.float32), color_origin=colors.value_origin,
            color_scale=colors.value_scale, lights=light_rows(scene, plan["lighting"]),
            shading=shading_row(scene.shading),
            preintegration=pre.table if pre is not None else NO_TABLE,
            preintegration_origin=pre.origin if pre is not None else 0.0,
            preintegration_scale=pre.scale if pre is not None else 1.0,
            preintegration_gradient_scale=pre.gradient_scale if pre is not None else 0.0,
            preintegrated=pre is not None, camera=scene.camera.ray_parameters(w, h),
            world_to_index=np.ascontiguousarray(volume.world_to_index_matrix()[:3], dtype=np.float64),
            reference=reference, width=w, height=h, step_world=smp.step * reference, step=smp.step,
            epsilon=smp.epsilon, background=np.asarray(scene.background, dtype=np.float64),
            depth_cue=cue.parameters, jitter_seed=smp.jitter_seed if smp.jitter else -1, bounds=bounds)

    def cast_into(self, renderer, scene, inputs: PostInputs, pixels, rgba, depth, counts, scatter) -> None:
        i = inputs
        post_rays(i.samples, i.ranges, i.coarse, i.shift, i.use_ranges, i.mask, i.occupied, i.occupied_origin,
                  i.occupied_scale, i.opacity, i.value_origin, i.value_scale, i.gradient_scale, i.colors,
                  i.color_origin, i.color_scale, i.lights, i.shading, i.preintegration, i.preintegration_origin,
                  i.preintegration_scale, i.preintegration_gradient_scale, i.preintegrated, i.camera,
                  i.world_to_index, i.reference, i.width, i.height, pixels, i.step_world, i.step, i.epsilon,
                  i.background, i.depth_cue, i.jitter_seed, i.bounds.near, i.bounds.far, rgba, depth, counts,
                  work_block(pixels.shape[0]), scatter)
