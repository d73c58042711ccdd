"""The two-knob window (level, width) of radiology viewers, validated."""

from __future__ import annotations

import math

from .errors import SceneError


def window_tuple(value) -> tuple:
    """``(level, width)`` as floats: both finite, the width positive (data units).

    Raises
    ------
    SceneError
        Not two numbers, or a non-positive or non-finite knob.
    """
    try:
        level, width = (float(v) for v in value)
    except (TypeError, ValueError):
        raise SceneError(f"window must be (level, width), got {value!r}") from None
    if not (math.isfinite(level) and math.isfinite(width) and width > 0):
        raise SceneError(f"window width must be positive and both knobs finite, got level={level}, width={width}")
    return (level, width)
