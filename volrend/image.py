"""Rendered frames: :class:`Image`, its typed :class:`RenderStats`, and a pool of
whole-image output buffers."""

from __future__ import annotations

import sys
from collections.abc import Mapping
from dataclasses import dataclass, field, fields

import numpy as np


@dataclass(frozen=True)
class RenderStats(Mapping):
    """What one frame cost and which stages it recomputed.

    Attributes
    ----------
    stages : dict of str to str
        Stage name → ``"computed"``, ``"reused"`` or ``"skipped"`` (thesis §2.4), plus
        ``"rays"`` and ``"adaptive"``, and ``"specular"`` / ``"depth_cue"`` for the
        effects folded into other stages.
    stage_ms : dict of str to float
        Compute time of each stage computed for this frame, milliseconds.
    rays : int
        Rays cast (pixels, or more with supersampling).
    samples, samples_nonzero, cells : int
        Samples drawn, samples with α > 0, pyramid cells visited, summed over rays.
    prepare_ms, rays_ms, total_ms : float
        Time in the stages, in the ray caster, and in all, milliseconds.
    ray_family : str
        Which ray caster drew the frame (``"composite"``, ``"hybrid"``).
    extra : dict
        Counters particular to a ray family or sampler (the hybrid tracer's
        ``polygon_hits``, ``supersampled_pixels`` ...; the adaptive sampler's ``frame``,
        ``percent_rays`` ...).

    Notes
    -----
    A read-only mapping too (``stats["rays"]``, ``stats["polygon_hits"]``,
    ``dict(stats)``): the fields first, then the ``extra`` counters; :meth:`as_dict`
    gives a plain dict for JSON.
    """

    stages: dict
    stage_ms: dict = field(default_factory=dict)
    rays: int = 0
    samples: int = 0
    samples_nonzero: int = 0
    cells: int = 0
    prepare_ms: float = 0.0
    rays_ms: float = 0.0
    total_ms: float = 0.0
    ray_family: str = "composite"
    extra: dict = field(default_factory=dict)

    def __getitem__(self, key):
        if key in _FIELD_NAMES and key != "extra":
            return getattr(self, key)
        return self.extra[key]

    def __contains__(self, key) -> bool:
        return (key in _FIELD_NAMES and key != "extra") or key in self.extra

    def __iter__(self):
        yield from (f.name for f in fields(self) if f.name != "extra")
        yield from self.extra

    def __len__(self) -> int:
        return len(_FIELD_NAMES) - 1 + len(self.extra)

    def computed(self) -> set:
        """Names of the stages computed for this frame."""
        return {k for k, v in self.stages.items() if v == "computed"}

    def as_dict(self) -> dict:
        """Every field and every ``extra`` counter in one plain dict."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "extra"}
        out["stages"] = dict(self.stages)
        out["stage_ms"] = dict(self.stage_ms)
        out.update(self.extra)
        return out


_FIELD_NAMES = frozenset(f.name for f in fields(RenderStats))


@dataclass
class Image:
    """A rendered frame.

    Attributes
    ----------
    rgba : (height, width, 4) float32
        Color composited over the background (channels 0-2, in [0, 1]) and the
        accumulated volume opacity (channel 3).  Row 0 is the top of the image.
    depth : (height, width) float32
        Perpendicular distance from the camera plane (world units) of each ray's first
        sample with α > 0; ``inf`` where the ray met nothing.
    counts : (height, width, 3) int32
        Per ray: samples drawn, samples with α > 0, pyramid cells visited.
    stats : RenderStats
    """

    rgba: np.ndarray
    depth: np.ndarray
    counts: np.ndarray
    stats: RenderStats = field(default_factory=lambda: RenderStats(stages={}))

    def to_uint8(self) -> np.ndarray:
        """RGB as (height, width, 3) uint8, rounded."""
        return np.clip(np.rint(self.rgba[..., :3] * 255.0), 0, 255).astype(np.uint8)


class ImageBuffers:
    """A pool of whole-image output buffers ``(rgba, depth, counts)`` for frames.

    A frame's arrays are views of one set; once no view of a set is left (numpy
    views keep their base array alive, so its reference count tells), the pool hands
    the set out again.  Reusing the pages saves faulting in fresh memory, about 8 MB
    for a 512² frame, on every frame.  The pool follows every set it handed out (they
    are alive anyway while frames use them) but keeps at most ``spare`` free ones.

    Parameters
    ----------
    spare : int
        Free sets kept for reuse; more are released.

    Attributes
    ----------
    allocated : int
        Sets created so far (the others were reused).
    """

    def __init__(self, spare: int = 2):
        self.spare = int(spare)
        self._sets = []
        self.allocated = 0

    @staticmethod
    def _free(bufs) -> bool:
        # free when only the pool's tuple, ``a`` and getrefcount's argument refer to it
        return all(sys.getrefcount(a) <= 3 for a in bufs)

    def take(self, n: int) -> tuple:
        """A set for ``n`` pixels that nothing else refers to, or a new one.

        Returns
        -------
        rgba : (n, 4) float32, depth : (n,) float32, counts : (n, 3) int32
            Contents undefined.
        """
        found = None
        for i, bufs in enumerate(self._sets):
            if bufs[0].shape[0] == n and self._free(bufs):
                found = self._sets.pop(i)
                break
        new = None
        if found is None:
            found = new = (np.empty((n, 4), dtype=np.float32), np.empty(n, dtype=np.float32),
                           np.empty((n, 3), dtype=np.int32))
        free = [i for i, bufs in enumerate(self._sets) if self._free(bufs)]
        for i in reversed(free[:max(0, len(free) - self.spare)]):  # release the oldest free sets
            del self._sets[i]
        self._sets.append(found)
        self.allocated += found is new
        return found[0], found[1], found[2]  # a tuple of the caller's: holding it counts as a use


def stats_dict(stats) -> dict:
    """``stats`` as a plain dict, whether a :class:`RenderStats` or already a dict."""
    return stats.as_dict() if isinstance(stats, RenderStats) else dict(stats)


