"""Adaptive image sampling and progressive refinement (thesis ch. 4).

Rays are cast where the image is complex and the rest is interpolated (§4.2–4.3):

1. The image is divided into squares ``wmax`` pixels wide (corners on the lattice
   ``0, wmax, 2 wmax, ...`` plus the last row and column, so the border squares of an
   image whose size is not a multiple of ``wmax`` are smaller).  Rays are cast at the
   four corners of each square.
2. A square is split in four at its integer midpoints while the range of any color
   channel (r, g, b) over its corners exceeds ``eps`` and it is larger than ``wmin``;
   rays are cast at the new corners, and so on.
3. Every pixel that was not ray-cast is filled by recursive linear (edge midpoints) and
   bilinear (centre) interpolation of its square (§4.3).

Two flag images are kept: F (the pixel was ray-cast) and G (it was interpolated).  A
ray is never cast twice; between frames the interpolated pixels are cleared, and the
next frame, with smaller ``(wmax, wmin, eps)``, refines the same F image.  A schedule
ends with ``wmax = 1``, where every pixel is ray-cast, so the last frame is exactly the
full-resolution image of :meth:`volrend.Renderer.render` (each ray's result does
not depend on which batch it was cast in).

Subdivision is level-synchronous: at each level the corners needed by every active
square are gathered and the new ones cast in *one* call of the ray-casting kernel;
the split decisions and the interpolation are compiled kernels
(:mod:`volrend._kernels.adaptive`), so a frame's cost follows the number of rays it
casts.

Units
-----
``eps`` is a color range in units of full scale: colors lie in [0, 1], so the thesis'
``ε = 32`` (of 255) is ``eps = 32 / 255 ≈ 0.125``.  ``wmax`` and ``wmin`` are pixels.

Typical use
-----------
Interactive frame (one shot, e.g. while the user drags the mouse)::

    img = render_adaptive(renderer, scene, wmax=16, wmin=4, eps=0.03)

Progressive refinement (e.g. when the viewer is idle); stop iterating, or return True
from ``cancel``, when a parameter changes::

    for img in progressive(renderer, scene, cancel=lambda: events_pending()):
        show(img)

The one-shot frame's rays can be kept and refined, and the sampler reused for the
next scene (a viewer keeps one)::

    sampler = AdaptiveSampler(renderer, scene)
    show(sampler.frame(16, 4, 0.03, copy=False))
    for img in sampler.refine():       # continues from the rays already cast
        show(img)
    sampler.reset(new_scene)           # same buffers, all flags cleared
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator

import numpy as np

from ._kernels.adaptive import (clear_frame_kernel, corners_to_cast_kernel, fill_kernel, lattice_squares_kernel,
                               split_kernel)
from .errors import SceneError
from .image import Image, RenderStats
from .renderer import Renderer
from .scene import Scene

__all__ = [
    "RefinementStep",
    "AdaptiveImage",
    "AdaptiveSampler",
    "default_schedule",
    "as_schedule",
    "render_adaptive",
    "progressive",
    "ray_mask_image",
    "image_error",
]


# --------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class RefinementStep:
    """The parameters of one frame of adaptive sampling (§4.2).

    Parameters
    ----------
    wmax : int
        Width of the initial squares, pixels (>= 1).  1 ray-casts every pixel.
    wmin : int
        Squares no larger than this are not split, pixels (1 <= wmin <= wmax, except
        that any ``wmin`` >= 1 is accepted with ``wmax = 1``).
    eps : float
        A square is split when the range of some color channel over its corners
        exceeds ``eps``; units of full scale, in [0, 1] (thesis ε / 255).  Ignored when
        ``wmax = 1``.
    """

    wmax: int
    wmin: int = 1
    eps: float = 0.0

    def __post_init__(self):
        try:
            wmax, wmin = int(self.wmax), int(self.wmin)
        except (TypeError, ValueError):
            raise SceneError(f"wmax and wmin must be integers, got {self.wmax!r}, {self.wmin!r}") from None
        if wmax != self.wmax or wmin != self.wmin:
            raise SceneError(f"wmax and wmin must be whole numbers of pixels, got {self.wmax!r}, {self.wmin!r}")
        if wmax < 1 or wmin < 1:
            raise SceneError(f"wmax and wmin must be at least 1 pixel, got wmax={wmax}, wmin={wmin}")
        if wmax > 1 and wmin > wmax:
            raise SceneError(f"wmin must not exceed wmax, got wmax={wmax}, wmin={wmin}")
        eps = 0.0 if self.eps is None else float(self.eps)
        if not (0.0 <= eps <= 1.0):
            raise SceneError(f"eps is a color range in units of full scale and must be in [0, 1], got {self.eps!r}"
                             " (the thesis' 0..255 units divided by 255)")
        object.__setattr__(self, "wmax", wmax)
        object.__setattr__(self, "wmin", wmin)
        object.__setattr__(self, "eps", eps)

    def as_tuple(self) -> tuple:
        return (self.wmax, self.wmin, self.eps)


def as_schedule(steps: Iterable) -> tuple:
    """Validate a schedule: ``RefinementStep`` objects or ``(wmax, wmin, eps)`` tuples.

    The last step must have ``wmax = 1`` so that every pixel ends up ray-cast.

    Returns
    -------
    tuple of RefinementStep
    """
    out = []
    for s in steps:
        if isinstance(s, RefinementStep):
            out.append(s)
        elif isinstance(s, dict):
            out.append(RefinementStep(**s))
        else:
            out.append(RefinementStep(*s))
    if not out:
        raise SceneError("a refinement schedule needs at least one step")
    if out[-1].wmax != 1:
        raise SceneError(f"a refinement schedule must end with wmax = 1 (every pixel ray-cast), "
                         f"got a last step {out[-1].as_tuple()}")
    return tuple(out)


# Chosen from measurements on the CT head and the 1jzv density map (bench/bench_adaptive.py,
# bench/RESULTS.md).  First frame: among (wmax, wmin, eps) one-shot frames, the one with the
# lowest RMSE whose time stays within ~20% of a full frame on both volumes (at 512²: RMSE
# under 2% of full scale).  wmin sets the error floor (every square of wmin pixels is
# interpolated), eps matters little once wmin = 4.  Later frames: each roughly doubles the
# time spent so far and at least halves the RMSE; the last casts the remaining rays.
# Re-measured after the faster ch. 3 kernel (full CT frame 97 -> 75 ms): (16, 4, 0.03) went
# to 20-26% of a full frame, (16, 4, 0.06) takes 16% at RMSE 1.96% (sweep of 2026-12-13).
_SCHEDULE_256 = ((8, 4, 0.03), (4, 2, 0.03), (2, 1, 0.02), (1, 1, 0.0))
_SCHEDULE_512 = ((16, 4, 0.06), (8, 2, 0.03), (4, 1, 0.02), (1, 1, 0.0))


def default_schedule(width: int, height: int) -> tuple:
    """The default refinement schedule for an image size.

    Images up to 384 pixels on their larger side use the 256² schedule, larger ones the
    512² schedule with ``wmax`` and ``wmin`` scaled by ``larger side / 512`` (rounded to a
    power of two).  See ``bench/RESULTS.md`` for how these were chosen.

    Parameters
    ----------
    width, height : int
        Image size, pixels.

    Returns
    -------
    tuple of RefinementStep
        Ends with ``wmax = 1``.
    """
    side = max(int(width), int(height))
    if side <= 384:
        base, scale = _SCHEDULE_256, 1
    else:
        base = _SCHEDULE_512
        scale = 2 ** max(0, int(round(math.log2(side / 512.0))))
    steps = []
    for wmax, wmin, eps in base:
        if wmax == 1:
            steps.append(RefinementStep(1, 1, 0.0))
        else:
            steps.append(RefinementStep(wmax * scale, max(1, wmin * scale) if wmin > 1 else 1, eps))
    return tuple(steps)


# --------------------------------------------------------------------------- results
@dataclass
class AdaptiveImage(Image):
    """A frame of adaptive sampling: an :class:`~volrend.image.Image` plus the flags.

    Attributes
    ----------
    rgba : (height, width, 4) float32
        Ray-cast pixels as :meth:`Renderer.render` gives them; the others interpolated.
    depth : (height, width) float32
        Depth of the ray-cast pixels; NaN where the pixel was interpolated.
    counts : (height, width, 3) int32
        Per ray-cast pixel as :meth:`Renderer.render`; 0 where interpolated.
    stats : RenderStats
        Its ``extra`` holds ``frame`` (0-based), ``wmax``, ``wmin``, ``eps``, ``rays_added`` (rays cast for
        this frame), ``rays_total`` (rays cast so far for this scene), ``pixels``,
        ``percent_rays`` (100 rays_total / pixels), ``incremental_ms`` (this frame),
        ``elapsed_ms`` (since the sampler was created, including ``prepare_ms``),
        ``rays_ms`` (in the ray-casting kernel), ``bookkeeping_ms`` (the rest),
        ``levels``, ``leaves`` (squares filled by interpolation), ``interpolated``
        (pixels), ``complete`` (every pixel ray-cast), ``samples``,
        while ``samples``, ``samples_nonzero``, ``cells``, ``rays`` (of the rays added),
        ``stages`` and ``prepare_ms`` (of the stages run by the sampler) are fields.
    ray_mask : (height, width) bool
        The F flags: True where the pixel has been ray-cast (thesis figure 4.4).
    interpolated : (height, width) bool
        The G flags: True where the pixel was interpolated in this frame.
    """

    ray_mask: np.ndarray | None = None
    interpolated: np.ndarray | None = None


# --------------------------------------------------------------------------- sampler
def _lattice(n: int, w: int) -> np.ndarray:
    pos = np.arange(0, n, w, dtype=np.int64)
    if pos[-1] != n - 1:
        pos = np.append(pos, np.int64(n - 1))
    return pos


class AdaptiveSampler:
    """The state of adaptive sampling for one scene: the F flags and cast ray values.

    Parameters
    ----------
    renderer : Renderer
    scene : Scene
        Fixed for the sampler's life; a new scene needs a new sampler.
    prepared : PreparedFrame, optional
        The result of ``renderer.prepare(scene)`` when the caller already has it.

    Notes
    -----
    Creating (or :meth:`reset`-ting) the sampler runs ``renderer.prepare`` (the per-voxel stages, reused when
    valid); its time is ``stats["prepare_ms"]`` and counts in ``elapsed_ms``.
    """

    def __init__(self, renderer: Renderer, scene: Scene, prepared=None):
        if not isinstance(renderer, Renderer):
            raise TypeError(f"AdaptiveSampler needs a Renderer, got {type(renderer).__name__}")
        self.renderer = renderer
        self.width = self.height = self.pixels = 0
        self._lent = False
        self.reset(scene, prepared)

    def reset(self, scene: Scene, prepared=None) -> "AdaptiveSampler":
        """Start again for a new scene (a new view, window ...), reusing the buffers.

        Clears the F flags and every ray cast so far.  Meant for interactive use: keep
        one sampler and reset it on each event, which saves allocating (and faulting
        in) the image buffers for every frame.  Frames returned with ``copy=False``
        before the reset are overwritten.

        Parameters
        ----------
        scene : Scene
        prepared : PreparedFrame, optional
            ``renderer.prepare(scene)`` if already run.

        Returns
        -------
        AdaptiveSampler
            ``self``.
        """
        if not isinstance(scene, Scene):
            raise SceneError(f"AdaptiveSampler needs a Scene, got {type(scene).__name__}")
        t0 = time.perf_counter()
        self.scene = scene
        self.prepared = prepared if prepared is not None else self.renderer.prepare(scene)
        self._report = self.prepared.status
        w, h = scene.image_size
        if (w, h) != (self.width, self.height):
            self.width, self.height = w, h
            n = w * h
            self.pixels = n
            self._cast = np.zeros(n, dtype=np.uint8)
            self._interp = np.zeros(n, dtype=np.uint8)
            self._rgba, self._depth, self._counts = self.renderer.buffers.take(n)
        elif self._lent:  # a frame still shows the current buffers: take others
            self._rgba = self._depth = self._counts = None
            self._rgba, self._depth, self._counts = self.renderer.buffers.take(self.pixels)
        self._lent = False
        clear_frame_kernel(self._cast, self._depth, self._counts)
        self.rays_total = 0
        self.frames = 0
        self.prepare_ms = 1e3 * (time.perf_counter() - t0)
        self.elapsed_ms = self.prepare_ms
        return self

    # ---------------------------------------------------------------- state
    @property
    def complete(self) -> bool:
        """True once every pixel has been ray-cast."""
        return self.rays_total == self.pixels

    @property
    def ray_mask(self) -> np.ndarray:
        """The F flags as a (height, width) bool array (a copy)."""
        return self._cast.reshape(self.height, self.width).astype(bool)

    def _cast_batch(self, pix: np.ndarray, acc: dict):
        t = time.perf_counter()
        try:
            # the kernel writes each ray's results straight into the sampler's buffers
            self.renderer.cast_into(self.scene, pix, self._rgba, self._depth, self._counts, self.prepared)
        except BaseException:
            self._cast[pix] = 0  # these rays were queued but never cast
            raise
        tot = self._counts[pix].sum(axis=0, dtype=np.int64)
        acc["samples"] += int(tot[0])
        acc["samples_nonzero"] += int(tot[1])
        acc["cells"] += int(tot[2])
        acc["rays_ms"] += 1e3 * (time.perf_counter() - t)
        acc["rays_added"] += int(pix.shape[0])

    def _detach(self):
        """Give the sampler its own buffers again after a frame lent them out.

        A frame returned with ``copy=True`` holds read-only views of the buffers as
        they were (no copy on the way out: the first frame of a schedule comes sooner);
        the sampler copies them here, before it next writes, so those views never change.
        """
        if self._lent:
            rgba, depth, counts = self.renderer.buffers.take(self.pixels)
            np.copyto(rgba, self._rgba)
            np.copyto(depth, self._depth)
            np.copyto(counts, self._counts)
            self._rgba, self._depth, self._counts = rgba, depth, counts
            self._lent = False

    # ---------------------------------------------------------------- one frame
    def frame(self, wmax: int, wmin: int = 1, eps: float = 0.0, *, cancel: Callable | None = None,
              copy: bool = True) -> AdaptiveImage | None:
        """Render one frame with ``(wmax, wmin, eps)`` over the rays already cast (§4.2–4.3).

        Parameters
        ----------
        wmax, wmin : int
            Initial and smallest square width, pixels (see :class:`RefinementStep`).
            ``wmax`` may also be a :class:`RefinementStep` (then ``wmin`` and ``eps``
            are ignored).
        eps : float
            Color range threshold in units of full scale, [0, 1].
        cancel : callable() -> bool, optional
            Polled after each subdivision level; when it returns True the frame is
            abandoned and None returned.  Rays already cast are kept for later frames.
        copy : bool
            Return arrays independent of the sampler (needed when more frames follow):
            read-only arrays that later frames never change (the sampler lends its
            buffers and copies them only when it next writes, so the frame itself
            costs no copy).  ``False`` returns writeable views of the sampler's
            buffers, which the next frame overwrites.

        Returns
        -------
        AdaptiveImage or None
        """
        step = wmax if isinstance(wmax, RefinementStep) else RefinementStep(wmax, wmin, eps)
        t0 = time.perf_counter()
        w, h = self.width, self.height
        acc = {"samples": 0, "samples_nonzero": 0, "cells": 0, "rays_ms": 0.0, "rays_added": 0}
        self._detach()
        self._interp[:] = 0  # clear G: interpolated pixels are recomputed every frame
        levels = 0
        nleaves = 0
        if step.wmax == 1 or w * h == 1:
            order = self.renderer.pixel_order(w, h)
            pix = order[self._cast[order] == 0]
            self._cast[pix] = 1
            if pix.size:
                self._cast_batch(pix, acc)
            levels = 1
        else:
            xs, ys = _lattice(w, step.wmax), _lattice(h, step.wmax)
            squares = np.empty((max(xs.size - 1, 1) * max(ys.size - 1, 1), 4), dtype=np.int64)
            lattice_squares_kernel(xs, ys, squares)
            leaf_parts = []
            while squares.shape[0]:
                levels += 1
                queued = np.empty(4 * squares.shape[0], dtype=np.int64)
                cnt = corners_to_cast_kernel(squares, w, self._cast, queued)
                if cnt:
                    self._cast_batch(queued[:cnt], acc)
                children = np.empty((4 * squares.shape[0], 4), dtype=np.int64)
                leaves = np.empty_like(squares)
                nch, nl = split_kernel(squares, self._rgba, w, step.wmin, step.eps, children, leaves)
                if nl:
                    leaf_parts.append(leaves[:nl])
                squares = children[:nch]
                if cancel is not None and cancel():
                    self._account(acc, t0)
                    return None
            if leaf_parts:
                leaves = np.ascontiguousarray(np.concatenate(leaf_parts))
                nleaves = leaves.shape[0]
                fill_kernel(leaves, w, self._cast, self._interp, self._rgba)
        img = self._image(step, acc, t0, levels, nleaves, copy)
        self.frames += 1
        return img

    def _account(self, acc, t0):
        self.rays_total += acc["rays_added"]
        inc = 1e3 * (time.perf_counter() - t0)
        self.elapsed_ms += inc
        return inc

    def _image(self, step, acc, t0, levels, nleaves, copy):
        w, h = self.width, self.height
        rgba = self._rgba.reshape(h, w, 4)
        depth = self._depth.reshape(h, w)
        counts = self._counts.reshape(h, w, 3)
        if copy:  # lent, read-only: the sampler copies its buffers before it next writes
            for a in (rgba, depth, counts):
                a.flags.writeable = False
            self._lent = True
        mask = self._cast.reshape(h, w).astype(bool)
        interp = self._interp.reshape(h, w).astype(bool)
        inc = self._account(acc, t0)
        stats = RenderStats(
            stages=dict(self._report), rays=acc["rays_added"], samples=acc["samples"],
            samples_nonzero=acc["samples_nonzero"], cells=acc["cells"], prepare_ms=self.prepare_ms,
            rays_ms=acc["rays_ms"], total_ms=inc, ray_family=self.prepared.family.name,
            extra={"frame": self.frames, "wmax": step.wmax, "wmin": step.wmin, "eps": step.eps,
                   "rays_added": acc["rays_added"], "rays_total": self.rays_total, "pixels": self.pixels,
                   "percent_rays": 100.0 * self.rays_total / self.pixels, "incremental_ms": inc,
                   "elapsed_ms": self.elapsed_ms, "bookkeeping_ms": inc - acc["rays_ms"], "levels": levels,
                   "leaves": nleaves, "interpolated": int(np.count_nonzero(self._interp)),
                   "complete": self.complete})
        return AdaptiveImage(rgba, depth, counts, stats, ray_mask=mask, interpolated=interp)

    # ---------------------------------------------------------------- progressive
    def refine(self, schedule=None, *, cancel: Callable | None = None) -> Iterator[AdaptiveImage]:
        """Yield one frame per step of ``schedule``, refining the rays already cast (§4.3).

        Parameters
        ----------
        schedule : iterable of RefinementStep or (wmax, wmin, eps), optional
            Must end with ``wmax = 1``.  Default :func:`default_schedule` for the image.
        cancel : callable() -> bool, optional
            Polled between subdivision levels and frames; True ends the iteration
            without yielding the unfinished frame.

        Yields
        ------
        AdaptiveImage
            Independent copies; the last one is the full-resolution image.
        """
        steps = as_schedule(schedule) if schedule is not None else default_schedule(self.width, self.height)
        for step in steps:
            if cancel is not None and cancel():
                return
            img = self.frame(step, cancel=cancel, copy=True)
            if img is None:
                return
            yield img


def render_adaptive(renderer: Renderer, scene: Scene, wmax: int | None = None, wmin: int | None = None,
                    eps: float | None = None, prepared=None) -> AdaptiveImage:
    """One adaptively sampled frame (the cheap interactive frame), then stop.

    Parameters
    ----------
    renderer : Renderer
    scene : Scene
    wmax, wmin : int, optional
        Initial and smallest square width, pixels.
    eps : float, optional
        Color range threshold, units of full scale in [0, 1] (thesis ε / 255).
        Parameters left out come from the first step of :func:`default_schedule`.
    prepared : PreparedFrame, optional
        ``renderer.prepare(scene)`` if already run.

    Returns
    -------
    AdaptiveImage

    Notes
    -----
    Each call allocates the image buffers; an interactive loop saves that by keeping an
    :class:`AdaptiveSampler` and calling ``reset(scene)`` then ``frame(...)``.
    """
    first = default_schedule(*scene.image_size)[0]
    step = RefinementStep(first.wmax if wmax is None else wmax, first.wmin if wmin is None else wmin,
                          first.eps if eps is None else eps)
    return AdaptiveSampler(renderer, scene, prepared).frame(step, copy=False)


def progressive(renderer: Renderer, scene: Scene, schedule=None, *, cancel: Callable | None = None,
                prepared=None) -> Iterator[AdaptiveImage]:
    """Successive refinements of a scene, from a crude frame to the full image (§4.3).

    A generator: nothing is computed until the first frame is requested, and the
    consumer may stop iterating at any frame (e.g. when the user changes a parameter);
    ``cancel`` additionally abandons a frame in the middle.

    Parameters
    ----------
    renderer : Renderer
    scene : Scene
    schedule : iterable of RefinementStep or (wmax, wmin, eps), optional
        Must end with ``wmax = 1``; default :func:`default_schedule`.
    cancel : callable() -> bool, optional
        Polled between subdivision levels and frames.
    prepared : PreparedFrame, optional

    Yields
    ------
    AdaptiveImage
        ``stats`` gives rays added, total rays, percent of pixels, incremental and
        elapsed milliseconds.  The last frame equals ``renderer.render(scene)``.
    """
    steps = as_schedule(schedule) if schedule is not None else default_schedule(*scene.image_size)
    if cancel is not None and cancel():
        return
    # Reuse the image buffers of an earlier, finished run on this renderer: frames are
    # yielded as copies, so a finished sampler is free; a run still going keeps its own.
    sampler = renderer.__dict__.pop("_spare_sampler", None)
    if sampler is None:
        sampler = AdaptiveSampler(renderer, scene, prepared)
    else:
        sampler.reset(scene, prepared)
    try:
        yield from sampler.refine(steps, cancel=cancel)
    finally:
        renderer._spare_sampler = sampler


# --------------------------------------------------------------------------- helpers
def ray_mask_image(img) -> np.ndarray:
    """The F-flag image (thesis figure 4.4): (height, width) uint8, 255 where ray-cast."""
    mask = img.ray_mask if isinstance(img, (AdaptiveImage, AdaptiveSampler)) else np.asarray(img)
    return np.where(mask, np.uint8(255), np.uint8(0)).astype(np.uint8)


def image_error(rgba: np.ndarray, reference: np.ndarray) -> dict:
    """Error of an image against a reference, over the color channels.

    Parameters
    ----------
    rgba, reference : (height, width, 3 or 4) float
        Colors in [0, 1]; only channels 0-2 are compared.

    Returns
    -------
    dict
        ``rmse`` (root mean square over pixels and channels, full scale = 1),
        ``max_abs``, and ``off_fraction``: the share of pixels where some channel
        differs by more than 1/255.
    """
    a = np.asarray(rgba, dtype=np.float64)[..., :3]
    b = np.asarray(reference, dtype=np.float64)[..., :3]
    if a.shape != b.shape:
        raise ValueError(f"image shapes differ: {a.shape} vs {b.shape}")
    d = np.abs(a - b)
    return {"rmse": float(np.sqrt(np.mean(d * d))), "max_abs": float(d.max(initial=0.0)),
            "off_fraction": float(np.mean(np.any(d > 1.0 / 255.0, axis=-1)))}
