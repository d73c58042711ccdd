"""A series of volumes on one grid: the frames of a 4-D acquisition.

DWI directions, multi-echo images, fMRI time points and cardiac phases are several
3-D volumes measured at the same voxel positions.  :class:`VolumeSeries` holds them
as ordinary :class:`~volrend.volume.Volume` frames (the renderer stays 3-D) with a
label per frame (echo time, b-value, trigger time, temporal position ...) and the
name of the axis they step along.  Readers may return one instead of a Volume;
:func:`volrend.registry.load_volume` picks one frame (``frame=N``), and
:func:`volrend.registry.load_series` returns the whole series.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import VolumeError
from .volume import Volume

#: Axis names readers use, with the unit of their labels.
AXES = {
    "time": "ms",            # fMRI / dynamic time points: acquisition time from the first frame
    "temporal position": "",  # DICOM Temporal Position Identifier
    "echo time": "ms",
    "b-value": "s/mm²",
    "trigger time": "ms",    # cardiac phases
    "acquisition": "",       # DICOM Acquisition Number
    "index": "",             # no stated meaning: the order the reader found
}


@dataclass(frozen=True, eq=False)
class VolumeSeries:
    """Frames that share one geometry, stepping along one named axis.

    Parameters
    ----------
    frames : sequence of Volume
        At least one; every frame must have the same shape, spacing, origin and
        direction (to 1e-4 of a voxel / 1e-6 in direction).
    labels : sequence of float or str
        One label per frame (the value along ``axis``: 93.0 for an echo time of 93 ms,
        1000.0 for a b-value of 1000 s/mm²), in frame order.
    axis : str
        What the frames step along: one of :data:`AXES` (``"time"``, ``"echo time"``,
        ``"b-value"``, ``"trigger time"``, ``"temporal position"``, ``"acquisition"``,
        ``"index"``).
    name : str
        A label for messages.
    details : sequence of dict, optional
        Extra per-frame facts for ``volrend info`` (e.g. a diffusion gradient direction);
        JSON-friendly values only.

    Raises
    ------
    VolumeError
        Empty, mismatched label count, unknown axis, or frames on different grids.
    """

    frames: tuple
    labels: tuple
    axis: str = "index"
    name: str = ""
    details: tuple = ()

    def __post_init__(self):
        frames = tuple(self.frames)
        if not frames:
            raise VolumeError("a volume series needs at least one frame")
        for f in frames:
            if not isinstance(f, Volume):
                raise VolumeError(f"series frames must be Volume objects, got {type(f).__name__}")
        labels = tuple(self.labels)
        if len(labels) != len(frames):
            raise VolumeError(f"a series of {len(frames)} frames needs {len(frames)} labels, got {len(labels)}")
        if self.axis not in AXES:
            raise VolumeError(f"unknown series axis {self.axis!r}; valid: {', '.join(AXES)}")
        first = frames[0]
        for k, f in enumerate(frames[1:], start=1):
            same = (f.shape == first.shape and np.allclose(f.spacing, first.spacing, rtol=1e-6, atol=0)
                    and np.allclose(f.origin, first.origin, atol=1e-4 * min(first.spacing))
                    and np.allclose(f.direction, first.direction, atol=1e-6))
            if not same:
                raise VolumeError(f"series frame {k} is not on the grid of frame 0 (dims {f.dims} vs {first.dims}, "
                                  f"origin {f.origin} vs {first.origin})")
        details = tuple(dict(d) for d in self.details) if self.details else tuple({} for _ in frames)
        if len(details) != len(frames):
            raise VolumeError(f"a series of {len(frames)} frames needs {len(frames)} detail records, got {len(details)}")
        object.__setattr__(self, "frames", frames)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "details", details)

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def unit(self) -> str:
        """Unit of the labels (``"ms"``, ``"s/mm²"`` or ``""``)."""
        return AXES[self.axis]

    @property
    def geometry(self) -> Volume:
        """Frame 0, whose geometry every frame shares."""
        return self.frames[0]

    def frame(self, index: int) -> Volume:
        """Frame ``index`` (0-based; negative counts from the end).

        Raises
        ------
        VolumeError
            If ``index`` is out of range (the message gives the valid range).
        """
        n = len(self.frames)
        try:
            i = int(index)
        except (TypeError, ValueError):
            raise VolumeError(f"frame must be a whole number, got {index!r}") from None
        if not -n <= i < n:
            raise VolumeError(f"frame {i} is out of range: this series has {n} frame{'s' if n != 1 else ''} "
                              f"(0..{n - 1}) along {self.axis}")
        return self.frames[i]

    def label_text(self, index: int) -> str:
        """``"b-value 1000 s/mm²"``-style text for frame ``index``."""
        lab = self.labels[index]
        value = f"{lab:g}" if isinstance(lab, (int, float)) else str(lab)
        return f"{self.axis} {value}{(' ' + self.unit) if self.unit else ''}"

    def describe(self) -> list:
        """One JSON-friendly record per frame: ``index``, ``label``, ``range`` [min, max], details."""
        out = []
        for k, (f, lab) in enumerate(zip(self.frames, self.labels)):
            rec = {"index": k, "label": lab if isinstance(lab, (int, float, str)) else str(lab),
                   "range": list(f.value_range)}
            rec.update(self.details[k])
            out.append(rec)
        return out


def as_series(loaded, name: str = "") -> VolumeSeries:
    """A reader's result as a series: a Volume becomes a one-frame series.

    Parameters
    ----------
    loaded : Volume or VolumeSeries
    name : str
        Used when wrapping a Volume.
    """
    if isinstance(loaded, VolumeSeries):
        return loaded
    if isinstance(loaded, Volume):
        return VolumeSeries((loaded,), (0,), axis="index", name=name or loaded.name)
    raise VolumeError(f"a reader returned a {type(loaded).__name__}, not a Volume or VolumeSeries")
