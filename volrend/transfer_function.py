"""Transfer functions of one's own: piecewise-linear value → opacity and value → color.

A :class:`TransferFunction` is the third classification beside
:class:`~volrend.scene.RegionBoundaries` and :class:`~volrend.scene.IsovalueContours`,
in the form most other volume renderers (VTK, 3D Slicer, ParaView) use:

* a scalar opacity function: control points ``(value, opacity)``, linear in between,
  held at the end points' opacities outside them (VTK's clamping);
* a color function: control points ``(value, (r, g, b))``, likewise;
* an optional gradient-opacity function: control points ``(g, factor)`` over the
  gradient magnitude ``g`` in data units per reference voxel (the finest spacing),
  multiplying the scalar opacity; without it the factor is 1.

``alpha(f, g) = clip(scalar(f) * gradient(g), 0, 1)``; opacity is per unit step of the
finest spacing, as everywhere in volrend.  :func:`load_preset_file` reads a TOML or
JSON preset file into a :class:`~volrend.registry.Preset`; :func:`from_slicer_vp` and
:func:`from_paraview_json` import 3D Slicer volume-property files and ParaView
color-map JSON.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .errors import SceneError


def _points(value, name: str, width: int) -> tuple:
    """Validated control points: strictly increasing x, finite, values in [0, 1]."""
    pts = []
    try:
        for q in value:
            q = list(q)
            if width == 3 and len(q) == 2 and not np.isscalar(q[1]):
                q = [q[0], *q[1]]  # [x, [r, g, b]] -> [x, r, g, b]
            pts.append(tuple(float(c) for c in q))
    except (TypeError, ValueError):
        raise SceneError(f"{name} must be a list of [x, {'[r, g, b]' if width == 3 else 'y'}] points, "
                         f"got {value!r}") from None
    if not pts:
        raise SceneError(f"{name} needs at least one control point")
    for p in pts:
        if len(p) != 1 + width:
            raise SceneError(f"{name}: each point must be [x, {'[r, g, b]' if width == 3 else 'y'}], got {list(p)}")
        if not all(math.isfinite(c) for c in p):
            raise SceneError(f"{name}: control points must be finite, got {list(p)}")
        if not all(0.0 <= c <= 1.0 for c in p[1:]):
            raise SceneError(f"{name}: {'colors' if width == 3 else 'opacities'} must be in [0, 1], got {list(p)}")
    xs = [p[0] for p in pts]
    if any(b <= a for a, b in zip(xs, xs[1:])):
        raise SceneError(f"{name}: control point values must be strictly increasing, got {xs}")
    if width == 3:
        return tuple((p[0], (p[1], p[2], p[3])) for p in pts)
    return tuple((p[0], p[1]) for p in pts)


@dataclass(frozen=True)
class TransferFunction:
    """Piecewise-linear opacity, color and gradient-opacity functions.

    Parameters
    ----------
    opacity_points : sequence of (value, opacity)
        Data value (data units, e.g. HU) → opacity per unit step in [0, 1]; values
        strictly increasing.
    color_points : sequence of (value, (r, g, b))
        Data value → base color, components in [0, 1]; values strictly increasing.
    gradient_opacity_points : sequence of (g, factor), optional
        Gradient magnitude (data units per reference voxel) → opacity factor in [0, 1].
        Empty (default): factor 1 everywhere.
    window : (level, width) or None
        The window the points were authored for; :meth:`with_window` maps every value
        linearly from it.  Default: centre and span of the opacity points' values.

    Raises
    ------
    SceneError
        Empty or unsorted points, values outside [0, 1], a non-positive window width.
    """

    opacity_points: tuple
    color_points: tuple
    gradient_opacity_points: tuple = ()
    window: tuple | None = None

    def __post_init__(self):
        from .window import window_tuple as _window

        op = _points(self.opacity_points, "opacity points", 1)
        col = _points(self.color_points, "color points", 3)
        gop = _points(self.gradient_opacity_points, "gradient opacity points", 1) if len(
            self.gradient_opacity_points) else ()
        if gop and gop[0][0] < 0:
            raise SceneError(f"gradient opacity points start at a negative gradient magnitude ({gop[0][0]})")
        object.__setattr__(self, "opacity_points", op)
        object.__setattr__(self, "color_points", col)
        object.__setattr__(self, "gradient_opacity_points", gop)
        if self.window is None:
            lo, hi = op[0][0], op[-1][0]
            object.__setattr__(self, "window", (0.5 * (lo + hi), hi - lo if hi > lo else 1.0))
        object.__setattr__(self, "window", _window(self.window))

    # ------------------------------------------------------------------ knobs
    def with_window(self, level: float, width: float) -> "TransferFunction":
        """The same functions moved and stretched to the window ``(level, width)``.

        Every opacity and color point value ``v`` maps to
        ``level + (v - L0) * width / W0`` where ``(L0, W0)`` is :attr:`window`; the
        gradient-opacity points stay (they are in gradient units).
        """
        from .window import window_tuple as _window

        new = _window((level, width))
        l0, w0 = self.window

        def move(v):
            return new[0] + (v - l0) * new[1] / w0

        return replace(self, opacity_points=tuple((move(v), a) for v, a in self.opacity_points),
                       color_points=tuple((move(v), c) for v, c in self.color_points), window=new)

    # ------------------------------------------------------------------ what the renderer needs
    @property
    def opacity_parameters(self) -> tuple:
        """Everything opacity depends on, hashable (the opacity table's cache key)."""
        return ("tf", self.opacity_points, self.gradient_opacity_points)

    @property
    def color_parameters(self) -> tuple:
        """Everything the base color depends on, hashable."""
        return ("tf", self.color_points)

    @property
    def colors(self) -> tuple:
        """The control points' colors, ``((r, g, b), ...)``."""
        return tuple(c for _, c in self.color_points)

    def scalar_opacity(self, values) -> np.ndarray:
        """Opacity by value alone, float64, the shape of ``values``."""
        xs = np.array([v for v, _ in self.opacity_points])
        ys = np.array([a for _, a in self.opacity_points])
        return np.interp(np.asarray(values, dtype=np.float64), xs, ys)

    def gradient_factor(self, g) -> np.ndarray:
        """Opacity factor by gradient magnitude, float64, the shape of ``g`` (1 without points)."""
        g = np.asarray(g, dtype=np.float64)
        if not self.gradient_opacity_points:
            return np.ones(g.shape)
        xs = np.array([v for v, _ in self.gradient_opacity_points])
        ys = np.array([a for _, a in self.gradient_opacity_points])
        return np.interp(g, xs, ys)

    def opacity_function(self, gradient_scale_auto=None):
        """A vectorised ``alpha(f, g)``.

        Parameters
        ----------
        gradient_scale_auto : float, optional
            Unused (the gradient points are absolute); accepted so every
            classification has the same interface.

        Returns
        -------
        callable(f, g) -> ndarray of float64 in [0, 1], the broadcast shape of ``f`` and ``g``.
        """
        def alpha(f, g):
            a = self.scalar_opacity(f) * self.gradient_factor(g)
            return np.clip(a, 0.0, 1.0)

        return alpha

    def base_colors(self, values) -> np.ndarray:
        """Base color by value, shape (n, 3) float64 for ``values`` of shape (n,)."""
        v = np.asarray(values, dtype=np.float64).ravel()
        xs = np.array([x for x, _ in self.color_points])
        cs = np.array([c for _, c in self.color_points])
        return np.stack([np.interp(v, xs, cs[:, c]) for c in range(3)], axis=1)
