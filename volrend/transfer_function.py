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
        from .scene import _window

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
        from .scene import _window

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


# --------------------------------------------------------------------------- preset files
PRESET_KEYS = ("name", "description", "modality", "window", "opacity", "color", "gradient_opacity", "shading",
               "format")
SHADING_KEYS = ("ambient", "diffuse", "specular", "specular_power", "light_direction", "enabled")


def _read_document(path):
    import json
    import tomllib
    from pathlib import Path

    from .errors import PresetError

    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise PresetError(f"{path}: cannot read the preset file ({exc.strerror or exc})") from None
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            return tomllib.loads(raw.decode("utf-8"))
        if suffix == ".json":
            return json.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PresetError(f"{path}: not valid {suffix[1:].upper()} ({exc}); fix the file") from None
    raise PresetError(f"{path}: preset files are .toml, .json (volrend or ParaView color map) or .vp (3D Slicer)")


def _shading_from(spec, path):
    from .errors import PresetError
    from .scene import Light, Shading

    if spec is None:
        return Shading(lights=(Light(direction=(-0.35, 0.45, 1.0)),))
    if not isinstance(spec, dict):
        raise PresetError(f"{path}: [shading] must be a table")
    bad = sorted(set(spec) - set(SHADING_KEYS))
    if bad:
        raise PresetError(f"{path}: unknown shading key(s) {', '.join(bad)}; valid: {', '.join(SHADING_KEYS)}")
    kw = {k: float(spec[k]) for k in ("ambient", "diffuse", "specular", "specular_power") if k in spec}
    if spec.get("enabled", True) is False:  # unshaded: ambient light only, full strength
        kw.update(ambient=1.0, diffuse=0.0, specular=0.0)
    light = Light(direction=tuple(float(v) for v in spec.get("light_direction", (-0.35, 0.45, 1.0))))
    return Shading(lights=(light,), **kw)


def preset_from_mapping(doc: dict, path, default_name: str):
    """A :class:`~volrend.registry.Preset` from a parsed volrend preset document.

    The document's keys (TOML or JSON)::

        name = "ct-vessels"                    # default: the file's stem
        description = "..."
        modality = "CT"                        # CT, MR, EM (density) or "" for any
        window = [300.0, 600.0]                # level, width the points were authored for
        opacity = [[-200, 0.0], [300, 0.4], [1200, 0.9]]          # value -> opacity
        color = [[-200, [0.8, 0.3, 0.2]], [1200, [1.0, 1.0, 0.9]]] # value -> r, g, b
        gradient_opacity = [[0, 0.2], [40, 1.0]]  # optional: |grad| per voxel -> factor
        [shading]                              # optional
        ambient = 0.15 ; diffuse = 0.75 ; specular = 0.2 ; specular_power = 20
        light_direction = [-0.35, 0.45, 1.0] ; enabled = true
    """
    from .errors import PresetError
    from .registry import Preset

    bad = sorted(set(doc) - set(PRESET_KEYS))
    if bad:
        raise PresetError(f"{path}: unknown preset key(s) {', '.join(bad)}; valid: {', '.join(PRESET_KEYS)}")
    for key in ("opacity", "color"):
        if key not in doc:
            raise PresetError(f"{path}: needs {key} = [[value, ...], ...] control points")
    try:
        tf = TransferFunction(doc["opacity"], doc["color"], doc.get("gradient_opacity", ()),
                              window=doc.get("window"))
        shading = _shading_from(doc.get("shading"), path)
    except (SceneError, TypeError, ValueError) as exc:
        raise PresetError(f"{path}: {exc}") from None
    try:
        return Preset(name=str(doc.get("name") or default_name), classification=tf, shading=shading,
                      description=str(doc.get("description", "")), modality=str(doc.get("modality", "")))
    except PresetError as exc:
        raise PresetError(f"{path}: {exc}") from None


def from_slicer_vp(path, modality: str = ""):
    """A preset from a 3D Slicer volume-property file (``.vp``).

    The file has one value per line: interpolation type, shade flag, ambient, diffuse,
    specular, specular power, then three VTK piecewise/color function serialisations
    "N x0 y0 x1 y1 ..." (scalar opacity), "N x0 g0 ..." (gradient opacity) and
    "N x0 r0 g0 b0 ..." (color), N counting the numbers that follow.

    Parameters
    ----------
    path : str or Path
    modality : str, optional
        Slicer files do not state one; the caller may (``"CT"``, ``"MR"`` ...).

    Returns
    -------
    Preset
        Named after the file's stem; gradient magnitudes are taken as data units per
        reference voxel (Slicer's are per mm: the same for 1 mm voxels).
    """
    from pathlib import Path

    from .errors import PresetError
    from .registry import Preset
    from .scene import Light, Shading

    path = Path(path)
    try:
        lines = [ln.strip() for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise PresetError(f"{path}: cannot read the volume-property file ({exc})") from None
    if len(lines) < 9:
        raise PresetError(f"{path}: a 3D Slicer .vp file has 9 lines (interpolation, shade, ambient, diffuse, "
                          f"specular, power, opacity, gradient opacity, color); this one has {len(lines)}")
    try:
        shade = int(float(lines[1]))
        ambient, diffuse, specular, power = (float(v) for v in lines[2:6])
        funcs = []
        for k, width in ((6, 2), (7, 2), (8, 4)):
            nums = [float(v) for v in lines[k].split()]
            n = int(nums[0])
            if n != len(nums) - 1 or n % width:
                raise PresetError(f"{path}: line {k + 1} says {n} numbers follow, but {len(nums) - 1} do "
                                  f"(groups of {width} expected)")
            vals = nums[1:]
            funcs.append([vals[i:i + width] for i in range(0, n, width)])
    except ValueError as exc:
        raise PresetError(f"{path}: a line is not numbers ({exc})") from None
    op, gop, col = funcs
    try:
        tf = TransferFunction([(p[0], p[1]) for p in op], [(p[0], tuple(p[1:])) for p in col],
                              [(p[0], p[1]) for p in gop])
        shading = Shading(ambient=ambient, diffuse=diffuse, specular=specular, specular_power=max(power, 1.0),
                          lights=(Light(direction=(-0.35, 0.45, 1.0)),)) if shade else \
            Shading(ambient=1.0, diffuse=0.0, specular=0.0, lights=(Light(direction=(-0.35, 0.45, 1.0)),))
    except SceneError as exc:
        raise PresetError(f"{path}: {exc}") from None
    return Preset(name=path.stem, classification=tf, shading=shading, description=f"3D Slicer preset {path.name}",
                  modality=modality.upper())


def from_paraview_json(doc, path, modality: str = "", name: str | None = None):
    """A preset from a ParaView color-map JSON document (a list of maps, or one map).

    ``RGBPoints`` is ``[x0, r0, g0, b0, x1, ...]``; ``Points`` (optional) is ParaView's
    opacity serialisation ``[x0, a0, mid0, sharp0, ...]`` (midpoint/sharpness ignored:
    linear).  Without ``Points`` the opacity ramps linearly from 0 to 1 over the color
    range.  A file holding several maps takes the one called ``name`` (default the first).

    Returns
    -------
    Preset
    """
    from .errors import PresetError
    from .registry import Preset
    from .scene import Light, Shading

    maps = doc if isinstance(doc, list) else [doc]
    maps = [m for m in maps if isinstance(m, dict) and "RGBPoints" in m]
    if not maps:
        raise PresetError(f"{path}: no ParaView color map (an object with RGBPoints) in the file; "
                          "export one from ParaView's color map editor, or write a volrend preset")
    if name is not None:
        chosen = [m for m in maps if m.get("Name") == name]
        if not chosen:
            raise PresetError(f"{path}: no color map named {name!r}; the file has: "
                              f"{', '.join(str(m.get('Name')) for m in maps)}")
        cmap = chosen[0]
    else:
        cmap = maps[0]
    rgb = [float(v) for v in cmap["RGBPoints"]]
    if len(rgb) < 4 or len(rgb) % 4:
        raise PresetError(f"{path}: RGBPoints must be groups of x, r, g, b; got {len(rgb)} numbers")
    col = [(rgb[i], tuple(rgb[i + 1:i + 4])) for i in range(0, len(rgb), 4)]
    # ParaView allows repeated x (a hard step); nudge repeats apart so the points increase
    fixed = []
    for x, c in col:
        if fixed and x <= fixed[-1][0]:
            x = fixed[-1][0] + 1e-9 * max(1.0, abs(x))
        fixed.append((x, c))
    if "Points" in cmap:
        pts = [float(v) for v in cmap["Points"]]
        if len(pts) < 4 or len(pts) % 4:
            raise PresetError(f"{path}: Points must be groups of x, opacity, midpoint, sharpness")
        op = [(pts[i], pts[i + 1]) for i in range(0, len(pts), 4)]
    else:
        op = [(fixed[0][0], 0.0), (fixed[-1][0], 1.0)]
    try:
        tf = TransferFunction(op, fixed)
    except SceneError as exc:
        raise PresetError(f"{path}: {exc}") from None
    return Preset(name=str(cmap.get("Name") or "paraview"), classification=tf,
                  shading=Shading(lights=(Light(direction=(-0.35, 0.45, 1.0)),)),
                  description=f"ParaView color map {cmap.get('Name', '')}".strip(), modality=modality.upper())


def load_preset_file(path, modality: str = ""):
    """Read a preset file: volrend TOML/JSON, ParaView color-map JSON, or 3D Slicer ``.vp``.

    Parameters
    ----------
    path : str or Path
    modality : str, optional
        For formats that state none (``.vp``, ParaView): the modality to record.

    Returns
    -------
    Preset
        Its classification is a :class:`TransferFunction`.

    Raises
    ------
    PresetError
        One line naming the file and what is wrong with it.
    """
    from pathlib import Path

    from .errors import PresetError

    path = Path(path)
    if not path.is_file():
        raise PresetError(f"{path}: no such preset file")
    if path.suffix.lower() == ".vp":
        return from_slicer_vp(path, modality)
    doc = _read_document(path)
    if isinstance(doc, list) or (isinstance(doc, dict) and "RGBPoints" in doc):
        return from_paraview_json(doc, path, modality)
    if not isinstance(doc, dict):
        raise PresetError(f"{path}: a preset file holds a table/object at the top level")
    return preset_from_mapping(doc, path, path.stem)
