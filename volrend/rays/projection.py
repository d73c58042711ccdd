"""The projection ray family: maximum, minimum and average intensity projections of the
interpolated data value (``Scene.blend`` = ``"mip"``, ``"minip"``, ``"average"``) and the
attenuated MIP (``"attenuated-mip"``), optionally within a thin slab, mapped to gray by
the classification's window."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels.projection import ATTENUATED, AVERAGE, MAXIMUM, MINIMUM, project_rays, window_pixels
from ..stages.volume import working_volume
from .composite import work_block
from .family import RayFamily, results_view

MODES = {"mip": MAXIMUM, "minip": MINIMUM, "average": AVERAGE, "attenuated-mip": ATTENUATED}


@dataclass(frozen=True, eq=False)
class ProjectionInputs:
    """What the projection kernel reads for one scene.

    Attributes
    ----------
    values : (nz + 2, ny + 2, nx + 2) float32
    ranges, coarse : (C., C., C., 2) float32
        Per-cell value ranges (cells of ``2**shift`` and ``2**(shift + 2)`` voxels).
    shift : int
    mode : int
        MAXIMUM, MINIMUM, AVERAGE or ATTENUATED.
    skip : bool
        Skip cells that cannot change the projection (hierarchical enumeration's
        counterpart; exact).  False for ``Sampling.method == "brute"``.
    nearest : bool
    camera : (15,) float64
    world_to_index : (3, 4) float64
    width, height : int
    step_world : float
    slab : (2,) float64
        Perpendicular depth range, (-inf, inf) without a slab.
    window : (level, width)
        Data units; the projected value maps to gray ``(v - level + width / 2) / width``.
    floor : float
        Where a ray's extreme starts: the window's floor for MIP, its ceiling for MinIP;
        the window's floor for the attenuated MIP.
    background : (3,) float64
    attenuation : float
        The attenuated MIP's dimming per sample of full windowed value (the scene's
        attenuation per reference voxel times the step in reference voxels).
    """

    values: np.ndarray
    ranges: np.ndarray
    coarse: np.ndarray
    shift: int
    mode: int
    skip: bool
    nearest: bool
    camera: np.ndarray
    world_to_index: np.ndarray
    width: int
    height: int
    step_world: float
    slab: np.ndarray
    window: tuple
    floor: float
    background: np.ndarray
    attenuation: float


def window_gray(values: np.ndarray, window) -> np.ndarray:
    """Projected values mapped to gray in [0, 1] by a (level, width) window, float32."""
    level, width = window
    return np.clip((values - (level - 0.5 * width)) / width, 0.0, 1.0).astype(np.float32)


class ProjectionFamily(RayFamily):
    """Intensity projections along rays (MIP, MinIP, average)."""

    name = "projection"
    stages = ("values", "value_ranges", "slab")

    def applies(self, scene) -> bool:
        return scene.blend in MODES

    def inputs(self, renderer, scene, plan) -> ProjectionInputs:
        view = results_view(plan, renderer.source)
        volume = working_volume(view)
        w, h = scene.image_size
        mode = MODES[scene.blend]
        level, width = scene.classification.window
        floor = {MAXIMUM: level - 0.5 * width, MINIMUM: level + 0.5 * width, AVERAGE: 0.0,
                 ATTENUATED: level - 0.5 * width}[mode]
        slab = plan["slab"].as_array() if plan["slab"] is not None else np.array([-np.inf, np.inf])
        ranges = plan["value_ranges"]
        return ProjectionInputs(
            values=plan["values"], ranges=ranges.ranges, coarse=ranges.coarse, shift=ranges.shift, mode=mode,
            skip=scene.sampling.method == "pyramid", nearest=scene.sampling.interpolation == "nearest",
            camera=scene.camera.ray_parameters(w, h),
            world_to_index=np.ascontiguousarray(volume.world_to_index_matrix()[:3], dtype=np.float64),
            width=w, height=h, step_world=scene.sampling.step * renderer.reference_spacing, slab=slab,
            window=(level, width), floor=floor, background=np.asarray(scene.background, dtype=np.float64),
            attenuation=scene.attenuation * scene.sampling.step)

    def project(self, inputs: ProjectionInputs, pixels, value, depth, counts, scatter) -> None:
        """The projected values themselves (data units; see :func:`project_rays`)."""
        project_rays(inputs.values, inputs.ranges, inputs.coarse, inputs.shift, inputs.skip, inputs.mode, inputs.nearest,
                     inputs.camera, inputs.world_to_index, inputs.width, inputs.height, pixels, inputs.step_world,
                     inputs.slab, inputs.floor, value, depth, counts, work_block(pixels.shape[0]), scatter,
                     inputs.window[1], inputs.attenuation)

    def cast_into(self, renderer, scene, inputs: ProjectionInputs, pixels, rgba, depth, counts, scatter) -> None:
        n = inputs.width * inputs.height if scatter else pixels.shape[0]
        value = np.empty(n, dtype=np.float32)
        self.project(inputs, pixels, value, depth, counts, scatter)
        # the attenuated MIP's value is a gray level already (its samples went through the window)
        window = (0.5, 1.0) if inputs.mode == ATTENUATED else inputs.window
        window_pixels(value, pixels, scatter, window, inputs.background, rgba)
