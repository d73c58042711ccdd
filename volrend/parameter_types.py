"""What a scene parameter's value means, beyond its Python type.

The scene dataclasses (:mod:`volrend.scene`) and :func:`volrend.camera.orbit_camera`
annotate fields whose plain type (``tuple``, ``float``, ``str``) does not say enough
with :data:`typing.Annotated` and one of the markers below, e.g.
``color: Color = (1.0, 1.0, 1.0)``.  The scene-file reader (:mod:`volrend.scenefile`)
reads these annotations with ``typing.get_type_hints(..., include_extras=True)`` to check
each key of a file, so the file format follows the dataclasses and no second list of
keys and types is kept by hand.  The dataclasses themselves still validate every value
they are given (ranges, choices), whoever builds them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

COORDINATE_LIMIT = 1e6
"""Largest magnitude of a world coordinate or length in a scene file (world units, mm: a kilometre)."""
DATA_LIMIT = 1e30
"""Largest magnitude of a window level or width in a scene file (data units; float32 data stop near 3.4e38)."""
WIDTH_LEAST = 1e-20
"""Narrowest window width in a scene file (data units): narrower ones overflow the gray ramp."""


@dataclass(frozen=True)
class Numbers:
    """A number, or ``count`` numbers, each finite and in ``[low, high]``.

    Parameters
    ----------
    count : int or None
        None: one number (a scalar); otherwise a list of exactly this many numbers.
    low, high : float or None
        Inclusive bounds (None: unbounded, but always finite).
    positive : bool
        Each number must be > 0.
    integer : bool
        Each number must be a whole number (an integer in the file, not ``2.0``).
    scalar_too : bool
        With ``count``: one number is also accepted and repeated ``count`` times.
    nonzero : bool
        With ``count``: the numbers may not all be 0 (a direction).
    """

    count: int | None = None
    low: float | None = None
    high: float | None = None
    positive: bool = False
    integer: bool = False
    scalar_too: bool = False
    nonzero: bool = False

    def describe(self) -> str:
        """How the expectation reads in an error message, e.g. ``3 numbers in [-1e+06, 1e+06]``."""
        noun = "whole number" if self.integer else "number"
        what = f"a {'positive ' if self.positive else ''}{noun}" if self.count is None else \
            f"{self.count} {'positive ' if self.positive else ''}{noun}s"
        if self.count is not None and self.scalar_too:
            what = f"a {'positive ' if self.positive else ''}{noun} or {what}"
        if self.low is not None and self.high is not None:
            what += f" in [{self.low:g}, {self.high:g}]"
        elif self.high is not None:
            what += f" at most {self.high:g}"
        elif self.low is not None:
            what += f" at least {self.low:g}"
        if self.nonzero:
            what += ", not all 0"
        return what


@dataclass(frozen=True)
class ColorValue:
    """A color: a name (Pillow's color names, e.g. ``"orange"``), ``"#rrggbb"``, one gray
    level in [0, 1], or 3 numbers (r, g, b) in [0, 1]."""


@dataclass(frozen=True)
class FileName:
    """A file path, a string, relative to the scene file that names it."""


Color = Annotated[tuple, ColorValue()]
"""A color (see :class:`ColorValue`)."""
Position = Annotated[tuple, Numbers(3, low=-COORDINATE_LIMIT, high=COORDINATE_LIMIT)]
"""A point in world coordinates (3 numbers, world units)."""
Direction = Annotated[tuple, Numbers(3, low=-COORDINATE_LIMIT, high=COORDINATE_LIMIT, nonzero=True)]
"""A direction (3 numbers, not all 0; its length does not matter)."""
Length = Annotated[float, Numbers(positive=True, high=COORDINATE_LIMIT)]
"""A positive length in world units."""
Angle = Annotated[float, Numbers(low=-COORDINATE_LIMIT, high=COORDINATE_LIMIT)]
"""An angle in degrees (any finite angle up to a million degrees either way)."""
Fraction = Annotated[float, Numbers(low=0.0, high=1.0)]
"""A number in [0, 1] (an opacity, a gray level)."""
PixelSize = Annotated[tuple, Numbers(2, low=1, high=16384, integer=True)]
"""An image size (width, height) in pixels."""
