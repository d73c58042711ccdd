"""The renderer: runs the planner's stages for a scene and casts its rays.

:class:`Renderer` holds one volume and a :class:`~volrend.planner.Planner` over the
default stage graph (:mod:`volrend.stages`); each frame it picks the ray family that
draws the scene (:mod:`volrend.rays`), asks the planner for the stages that family
reads — the others are skipped — and casts the rays.  Whatever a parameter change
leaves valid is reused (thesis §2.4); :attr:`RenderStats.stages` says what happened to
each stage and :attr:`Renderer.counters` counts computations over the renderer's life.
"""

from __future__ import annotations

import time
from contextlib import nullcontext
from dataclasses import dataclass

import numpy as np

from ._kernels.support import column_sums_kernel
from .errors import SceneError
from .image import Image, ImageBuffers, RenderStats
from .planner import Plan, Planner
from .rays import RayFamily, family_for, results_view
from .scene import Scene
from .stages import default_graph
from .stages.volume import working_volume
from .volume import Volume


def tile_order(width: int, height: int, tile: int = 8) -> np.ndarray:
    """Flat pixel indices of a ``width`` x ``height`` image in tile-major order, (w*h,) int64."""
    ys, xs = np.mgrid[0:height, 0:width]
    key = ((ys // tile) * ((width + tile - 1) // tile) + xs // tile) * tile * tile + (ys % tile) * tile + xs % tile
    flat = (ys * width + xs).ravel()
    return np.ascontiguousarray(flat[np.argsort(key.ravel(), kind="stable")], dtype=np.int64)


@dataclass(frozen=True, eq=False)
class PreparedFrame:
    """A scene's stages, brought up to date, and its ray family's kernel inputs.

    Valid until the renderer prepares a different scene (the stages' buffers are reused).

    Attributes
    ----------
    scene : Scene
    plan : Plan
        Every stage's result and status.
    family : RayFamily
    inputs : object
        The family's kernel inputs (a frozen dataclass).
    """

    scene: Scene
    plan: Plan
    family: RayFamily
    inputs: object

    @property
    def status(self) -> dict:
        """Stage name → ``"computed"``, ``"reused"`` or ``"skipped"``."""
        return dict(self.plan.status)


class Renderer:
    """Renders scenes of one volume, reusing every stage a parameter change leaves valid.

    Parameters
    ----------
    volume : Volume
    lut_bins : (int, int)
        Resolution of the opacity table over (value, gradient magnitude).
    reference_spacing : float, optional
        World units per reference voxel: opacities are per reference voxel and
        ``Sampling.step`` counts them.  Default the finest spacing of ``volume``.

    Notes
    -----
    A renderer holds one set of stage buffers, reused from scene to scene; render
    interleaved scenes (two views at once) with one renderer each.

    Examples
    --------
    >>> r = Renderer(volume)                       # doctest: +SKIP
    >>> img = r.render(scene)                      # doctest: +SKIP
    >>> img.stats.stages["gradient"]               # doctest: +SKIP
    'computed'
    """

    def __init__(self, volume: Volume, lut_bins=(4096, 512), reference_spacing: float | None = None):
        if not isinstance(volume, Volume):
            raise TypeError(f"Renderer needs a Volume, got {type(volume).__name__}")
        spacing = min(volume.spacing) if reference_spacing is None else float(reference_spacing)
        if not (spacing > 0 and np.isfinite(spacing)):
            raise SceneError(f"reference_spacing must be a positive number of world units, got {reference_spacing!r}")
        self.source = volume
        self.lut_bins = tuple(int(b) for b in lut_bins)
        self._reference_spacing = float(spacing)
        self.planner = Planner(default_graph(), volume, {"lut_bins": self.lut_bins, "reference_spacing": spacing})
        self.buffers = ImageBuffers()  # output buffers of full frames and adaptive samplers
        self._order_cache: dict = {}
        self._last: PreparedFrame | None = None

    # ------------------------------------------------------------------ state
    @property
    def reference_spacing(self) -> float:
        """World units per reference voxel (fixed for the renderer's life)."""
        return self._reference_spacing

    @property
    def counters(self):
        """Computations per stage over the renderer's life (``collections.Counter``)."""
        return self.planner.counters

    @property
    def volume(self) -> Volume:
        """The volume the last scene's stages worked on: the source, or its supersampled copy."""
        return self.source if self._last is None else self.volume_for(self._last.plan)

    def volume_for(self, plan: Plan) -> Volume:
        """The volume a plan's stages worked on."""
        return working_volume(results_view(plan, self.source))

    def stage_result(self, name: str):
        """The result the named stage holds now (a frozen dataclass or array), or None
        when the last scene did not call for it.  Read-only: the next scene's stages
        may overwrite its buffers."""
        if name not in self.planner.graph:
            raise KeyError(f"no stage {name!r}; stages: {', '.join(self.planner.graph.names)}")
        return self.planner.result(name)

    def holds(self, name: str) -> bool:
        """True when the named stage's result is kept for reuse."""
        return self.planner.holds(name)

    def invalidate(self, name=None):
        """Forget one cached stage (or all when ``name`` is None)."""
        self.planner.invalidate(name)
        self._last = None

    # ------------------------------------------------------------------ stages
    def prepare(self, scene: Scene) -> PreparedFrame:
        """Bring the scene's stages up to date and build its ray family's inputs.

        Returns
        -------
        PreparedFrame
        """
        if not isinstance(scene, Scene):
            raise SceneError(f"render needs a Scene, got {type(scene).__name__}")
        family = family_for(scene)
        plan = self.planner.run(scene, family.stages)
        prepared = PreparedFrame(scene, plan, family, family.inputs(self, scene, plan))
        self._last = prepared
        return prepared

    # ------------------------------------------------------------------ rays
    def pixel_order(self, width, height):
        """All pixels of an image in the kernels' preferred order: 8x8 tiles, row by row.

        Neighbouring rays share cache lines, and so do neighbouring work items, which
        the kernel's threads take from a shared counter and so work on side by side.
        """
        key = (width, height)
        if key not in self._order_cache:
            self._order_cache = {key: tile_order(width, height)}
        return self._order_cache[key]

    def _pixels(self, scene, pixels):
        w, h = scene.image_size
        pixels = np.ascontiguousarray(pixels, dtype=np.int64)
        if pixels.size and (pixels.min() < 0 or pixels.max() >= w * h):
            raise SceneError(f"pixel indices must lie in [0, {w * h}) for a {w}x{h} image")
        return pixels

    def cast(self, scene: Scene, pixels: np.ndarray, prepared: PreparedFrame | None = None):
        """Cast the rays of the given flat pixel indices.

        Parameters
        ----------
        scene : Scene
        pixels : (n,) int64
            Flat indices ``y * width + x``.
        prepared : PreparedFrame, optional
            ``self.prepare(scene)`` if already run.

        Returns
        -------
        rgba : (n, 4) float32, depth : (n,) float32, counts : (n, 3) int32
        """
        prepared = prepared or self.prepare(scene)
        pixels = self._pixels(scene, pixels)
        n = pixels.shape[0]
        rgba = np.empty((n, 4), dtype=np.float32)
        depth = np.empty(n, dtype=np.float32)
        counts = np.empty((n, 3), dtype=np.int32)
        prepared.family.cast_into(self, scene, prepared.inputs, pixels, rgba, depth, counts, False)
        return rgba, depth, counts

    def cast_into(self, scene: Scene, pixels: np.ndarray, rgba: np.ndarray, depth: np.ndarray,
                  counts: np.ndarray, prepared: PreparedFrame | None = None) -> None:
        """Cast the rays of the given flat pixel indices into whole-image buffers.

        As :meth:`cast`, but ray ``pixels[i]``'s results are written at row
        ``pixels[i]`` of the outputs (by the kernel itself: no scatter pass), which is
        what full frames and the adaptive sampler want.

        Parameters
        ----------
        scene : Scene
        pixels : (n,) int64
            Flat indices ``y * width + x``, each at most once.
        rgba : (width * height, 4) float32
        depth : (width * height,) float32
        counts : (width * height, 3) int32
            Written at the rows of ``pixels`` only.
        prepared : PreparedFrame, optional
        """
        prepared = prepared or self.prepare(scene)
        w, h = scene.image_size
        for name, arr, shape, dtype in (("rgba", rgba, (w * h, 4), np.float32), ("depth", depth, (w * h,), np.float32),
                                        ("counts", counts, (w * h, 3), np.int32)):
            if arr.shape != shape or arr.dtype != dtype or not arr.flags.c_contiguous or not arr.flags.writeable:
                raise SceneError(f"cast_into: {name} must be a writeable C-contiguous {np.dtype(dtype).name} array "
                                 f"of shape {shape}, got {arr.dtype.name} {arr.shape}")
        pixels = self._pixels(scene, pixels)
        prepared.family.cast_into(self, scene, prepared.inputs, pixels, rgba, depth, counts, True)

    def render(self, scene: Scene, progress=None) -> Image:
        """Render one full frame.

        Parameters
        ----------
        scene : Scene
        progress : callable(done, total), optional
            Called while the rays are cast (about ten times a second on long frames)
            with the work items done so far and their total.

        Returns
        -------
        Image
        """
        t_start = time.perf_counter()
        prepared = self.prepare(scene)
        t_prep = time.perf_counter()
        w, h = scene.image_size
        with _progress_scope(progress):
            drawn = prepared.family.render(self, scene, prepared)
            if drawn is None:
                order = self.pixel_order(w, h)
                rgba, depth, counts = self.buffers.take(w * h)
                prepared.family.cast_into(self, scene, prepared.inputs, order, rgba, depth, counts, True)
                rays, extra = w * h, {}
            else:
                rgba, depth, counts, rays, extra = drawn
        t_end = time.perf_counter()
        status = dict(prepared.plan.status)
        status["rays"] = "computed"
        status["adaptive"] = "skipped"  # every pixel ray-cast (ch. 4 sampling: volrend.adaptive)
        totals = count_totals(counts)
        stats = RenderStats(stages=status, stage_ms=dict(prepared.plan.times_ms), rays=int(rays),
                            samples=totals[0], samples_nonzero=totals[1], cells=totals[2],
                            prepare_ms=1e3 * (t_prep - t_start), rays_ms=1e3 * (t_end - t_prep),
                            total_ms=1e3 * (t_end - t_start), ray_family=prepared.family.name, extra=extra)
        return Image(rgba.reshape(h, w, 4), depth.reshape(h, w), counts.reshape(h, w, 3), stats)


def count_totals(counts: np.ndarray) -> tuple:
    """(samples drawn, samples with α > 0, cells visited) summed over a (n, 3) or
    (h, w, 3) int32 count array, as Python ints."""
    tot = np.zeros(3, dtype=np.int64)
    column_sums_kernel(np.ascontiguousarray(counts.reshape(-1, 3)), tot)
    return int(tot[0]), int(tot[1]), int(tot[2])


def _progress_scope(progress):
    """The kernels' progress reporting for one frame (a no-op without a callback)."""
    if progress is None:
        return nullcontext()
    from ._kernels.threads import progress_scope

    return progress_scope(progress)
