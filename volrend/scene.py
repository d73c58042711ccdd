"""Scene parameters: plain, validated, immutable objects.

A :class:`Scene` says what the user asked for — classification, shading, camera, image
size, sampling, region of interest — and nothing about how it is computed.  The
renderer's planner derives the stages from it.  Every object is a frozen dataclass, so
scenes can be compared and hashed to key cached stages; unknown fields are errors that
list the valid names (:func:`from_dict`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, replace
from typing import Annotated

import numpy as np

from .camera import Camera
from .errors import SceneError
from .parameter_types import Color, Direction, Numbers, PixelSize, Position
from .window import window_tuple as _window


def _color(value, name) -> tuple:
    if isinstance(value, (int, float)):
        value = (value, value, value)
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr < 0) or np.any(arr > 1):
        raise SceneError(f"{name} must be a gray level or (r, g, b) with components in [0, 1], got {value!r}")
    return tuple(float(v) for v in arr)


def _unit(value, name) -> tuple:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.linalg.norm(arr) == 0:
        raise SceneError(f"{name} must be a non-zero 3-vector, got {value!r}")
    return tuple(float(v) for v in arr / np.linalg.norm(arr))


def _fraction(value, name, lo=0.0, hi=1.0) -> float:
    v = float(value)
    if not (lo <= v <= hi):
        raise SceneError(f"{name} must be in [{lo}, {hi}], got {value!r}")
    return v


def _finite(value, name) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise SceneError(f"{name} must be finite, got {value!r}")
    return v


# --------------------------------------------------------------------------- classification
@dataclass(frozen=True)
class Tissue:
    """One tissue of a region-boundary classification (eq. 2.4).

    Parameters
    ----------
    value : float
        Representative data value ``fv_n`` (data units, e.g. HU).
    opacity : float
        Opacity ``αv_n`` in [0, 1].
    color : gray or (r, g, b)
        Base color in [0, 1].
    """

    value: float
    opacity: float
    color: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self):
        object.__setattr__(self, "value", _finite(self.value, "tissue value"))
        object.__setattr__(self, "opacity", _fraction(self.opacity, "tissue opacity"))
        object.__setattr__(self, "color", _color(self.color, "tissue color"))


@dataclass(frozen=True)
class RegionBoundaries:
    """Region-boundary surfaces for CT/MR (eq. 2.4), as Levoy's thesis §2.2.3.

    Opacity is ``min(1, g / gradient_scale * ramp(f))`` where ``ramp`` interpolates the
    tissue opacities linearly by value between neighbouring tissues, ``g`` is the gradient
    magnitude in data units per reference voxel (the finest spacing), and the result is
    clamped to [0, 1].  Outside ``[fv_1, fv_N]`` opacity is 0.

    Parameters
    ----------
    tissues : sequence of Tissue
        At least two, with strictly increasing values.
    gradient_scale : float or None
        The gradient magnitude (data units per reference voxel) that counts as a full
        boundary.  ``None`` uses the data's robust maximum: the 99.5th percentile of
        the gradient magnitude over the whole volume (a data-only number, so moving
        the window never changes it).
    window : (level, width) or None
        The window these values were authored for; ``with_window`` maps the tissues
        linearly from it.  Default: centre and span of the tissue values.
    """

    tissues: tuple
    gradient_scale: float | None = None
    window: tuple | None = None

    def __post_init__(self):
        tissues = tuple(t if isinstance(t, Tissue) else Tissue(**t) for t in self.tissues)
        if len(tissues) < 2:
            raise SceneError(f"region boundaries need at least two tissues, got {len(tissues)}")
        values = [t.value for t in tissues]
        if any(b <= a for a, b in zip(values, values[1:])):
            raise SceneError(f"tissue values must be strictly increasing, got {values}")
        object.__setattr__(self, "tissues", tissues)
        if self.gradient_scale is not None:
            gs = float(self.gradient_scale)
            if not (gs > 0 and math.isfinite(gs)):
                raise SceneError(f"gradient_scale must be positive, got {self.gradient_scale!r}")
            object.__setattr__(self, "gradient_scale", gs)
        if self.window is None:
            object.__setattr__(self, "window", (0.5 * (values[0] + values[-1]), values[-1] - values[0]))
        object.__setattr__(self, "window", _window(self.window))

    @property
    def value_span(self) -> tuple:
        return (self.tissues[0].value, self.tissues[-1].value)

    @property
    def opacity_parameters(self) -> tuple:
        """What opacity depends on (tissue values and opacities, gradient scale), hashable."""
        return ("region boundaries", tuple((t.value, t.opacity) for t in self.tissues), self.gradient_scale)

    @property
    def color_parameters(self) -> tuple:
        """What the base colors depend on (tissue values and colors), hashable."""
        return tuple((t.value, t.color) for t in self.tissues)

    @property
    def color_stops(self) -> tuple:
        """The tissues, in increasing value: what base colors interpolate between."""
        return self.tissues

    def with_window(self, level: float, width: float) -> "RegionBoundaries":
        """The same tissues moved and stretched to the window ``(level, width)``.

        Each tissue value ``fv`` maps to ``level + (fv - L0) * width / W0`` where
        ``(L0, W0)`` is this classification's window: the first knob moves every ramp,
        the second widens or narrows them together.
        """
        new = _window((level, width))
        l0, w0 = self.window
        tissues = tuple(replace(t, value=new[0] + (t.value - l0) * new[1] / w0) for t in self.tissues)
        return replace(self, tissues=tissues, window=new)


@dataclass(frozen=True)
class Isosurface:
    """One isovalue contour surface (eq. 2.2).

    Parameters
    ----------
    value : float
        Selected value ``fv`` (data units).
    opacity : float
        Opacity ``αv`` in [0, 1].
    thickness : float
        Transition thickness ``r`` in reference voxels (> 0).
    color : gray or (r, g, b)
    """

    value: float
    opacity: float
    thickness: float = 1.0
    color: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self):
        object.__setattr__(self, "value", _finite(self.value, "isosurface value"))
        object.__setattr__(self, "opacity", _fraction(self.opacity, "isosurface opacity"))
        th = float(self.thickness)
        if not (th > 0 and math.isfinite(th)):
            raise SceneError(f"isosurface thickness must be positive, got {self.thickness!r}")
        object.__setattr__(self, "thickness", th)
        object.__setattr__(self, "color", _color(self.color, "isosurface color"))


@dataclass(frozen=True)
class IsovalueContours:
    """Several isovalue surfaces combined by eq. 2.3.

    Parameters
    ----------
    surfaces : sequence of Isosurface
    window : (level, width) or None
        Reference window for ``with_window``: level shifts every surface value, width
        scales the spread between surfaces and each transition thickness.
        Default: (mean value, max(spread, 1)).
    """

    surfaces: tuple
    window: tuple | None = None

    def __post_init__(self):
        surfaces = tuple(s if isinstance(s, Isosurface) else Isosurface(**s) for s in self.surfaces)
        if not surfaces:
            raise SceneError("isovalue contours need at least one surface")
        object.__setattr__(self, "surfaces", surfaces)
        if self.window is None:
            vals = [s.value for s in surfaces]
            spread = max(vals) - min(vals)
            object.__setattr__(self, "window", (float(np.mean(vals)), spread if spread > 0 else 1.0))
        object.__setattr__(self, "window", _window(self.window))

    @property
    def opacity_parameters(self) -> tuple:
        """What opacity depends on (surface values, opacities, thicknesses), hashable."""
        return ("isovalue contours", tuple((s.value, s.opacity, s.thickness) for s in self.surfaces))

    @property
    def color_parameters(self) -> tuple:
        """What the base colors depend on (surface values and colors), hashable."""
        return tuple((s.value, s.color) for s in self.surfaces)

    @property
    def color_stops(self) -> tuple:
        """The surfaces sorted by value: what base colors interpolate between."""
        return tuple(sorted(self.surfaces, key=lambda s: s.value))

    def with_window(self, level: float, width: float) -> "IsovalueContours":
        """Move the surfaces to ``level`` and scale spread and thickness by width."""
        new = _window((level, width))
        l0, w0 = self.window
        ratio = new[1] / w0
        surfaces = tuple(replace(s, value=new[0] + (s.value - l0) * ratio, thickness=s.thickness * ratio)
                         for s in self.surfaces)
        return replace(self, surfaces=surfaces, window=new)


# --------------------------------------------------------------------------- arrays as parameters
def _frozen_array(value, name, dtype, shape_tail=None, ndim=None):
    arr = np.array(value, dtype=dtype, copy=True)
    if ndim is not None and arr.ndim != ndim:
        raise SceneError(f"{name} must be a {ndim}-D array, got shape {arr.shape}")
    if shape_tail is not None and arr.shape[arr.ndim - len(shape_tail):] != shape_tail:
        raise SceneError(f"{name} must have shape (n, {', '.join(str(t) for t in shape_tail)}), got {arr.shape}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise SceneError(f"{name} holds non-finite values")
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr


def _digest(*parts) -> str:
    import hashlib

    h = hashlib.sha1()
    for part in parts:
        if isinstance(part, np.ndarray):
            h.update(str(part.shape).encode())
            h.update(str(part.dtype).encode())
            h.update(part.tobytes())
        else:
            h.update(repr(part).encode())
    return h.hexdigest()


def _texture_image(value, name):
    img = _frozen_array(value, name, np.float32)
    if img.ndim == 2:
        img = np.ascontiguousarray(np.repeat(img[:, :, None], 3, axis=2))
    if img.ndim != 3 or img.shape[2] not in (1, 3) or img.shape[0] < 1 or img.shape[1] < 1:
        raise SceneError(f"{name} must be (height, width) gray or (height, width, 3) RGB, got shape {img.shape}")
    if img.shape[2] == 1:
        img = np.ascontiguousarray(np.repeat(img, 3, axis=2))
    if img.min() < 0 or img.max() > 1:
        raise SceneError(f"{name} values must lie in [0, 1], got {float(img.min()):g}..{float(img.max()):g}")
    img.setflags(write=False)
    return img


class _DigestEq:
    """Equality and hashing by a digest of the parameters (arrays included)."""

    def __eq__(self, other):
        return type(other) is type(self) and other.digest == self.digest

    def __hash__(self):
        return hash(self.digest)


@dataclass(frozen=True, eq=False)
class ProjectedTexture(_DigestEq):
    """A 2-D image of initial light strengths projected from a light (thesis §5.3.2, fig. 5.9).

    The image lies in the plane perpendicular to the light's direction, centred on the
    volume's centre, and repeats (tiles) over the plane: each illumination ray starts
    with the strength the image has where the ray crosses that plane, so the pattern is
    projected through the data onto every lit surface.

    Parameters
    ----------
    image : (height, width) or (height, width, 3) float array in [0, 1]
        Initial light strengths β (gray; the mean of the channels is used for RGB).
    size : float
        World units covered by one copy of the image along each axis of the plane.
    """

    image: np.ndarray
    size: float = 20.0
    digest: str = field(default="", compare=False)

    def __post_init__(self):
        img = _texture_image(self.image, "projected texture image")
        gray = np.ascontiguousarray(img.mean(axis=2, dtype=np.float64).astype(np.float32))
        gray.setflags(write=False)
        object.__setattr__(self, "image", gray)
        size = float(self.size)
        if not (size > 0 and math.isfinite(size)):
            raise SceneError(f"projected texture size must be positive (world units), got {self.size!r}")
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "digest", _digest(gray, size))


@dataclass(frozen=True, eq=False)
class Mesh(_DigestEq):
    """A triangle mesh placed in world coordinates (thesis ch. 5).

    Build one from PyVista/VTK polydata or a file with :mod:`volrend.polygons`.  Equal
    meshes (same arrays and settings) compare and hash equal, so stages keyed by the
    scene's polygons are reused.

    Parameters
    ----------
    vertices : (n, 3) float array
        Vertex positions, world units.
    triangles : (m, 3) int array
        Vertex indices of each triangle.
    color : gray or (r, g, b)
        Base color in [0, 1].
    opacity : float
        Opacity αp of the surface in [0, 1].
    uv : (n, 2) float array or None
        Texture coordinates per vertex (the texture repeats outside [0, 1]).
    texture : (height, width[, 3]) float array in [0, 1] or None
        Texture image; multiplies ``color`` at each ray hit in the hybrid ray tracer
        (§5.3.2).  Needs ``uv``.  Row 0 is v = 1 (the top of the image).
    name : str
        A label for messages.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    color: tuple = (1.0, 1.0, 1.0)
    opacity: float = 1.0
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    name: str = ""
    digest: str = field(default="", compare=False)

    def __post_init__(self):
        label = f"mesh {self.name!r}" if self.name else "mesh"
        verts = _frozen_array(self.vertices, f"{label} vertices", np.float64, shape_tail=(3,), ndim=2)
        tris = np.asarray(self.triangles)
        if tris.dtype.kind not in "iu":
            raise SceneError(f"{label} triangles must be integer vertex indices, got dtype {tris.dtype}")
        tris = _frozen_array(tris, f"{label} triangles", np.int64, shape_tail=(3,), ndim=2)
        if tris.shape[0] == 0:
            raise SceneError(f"{label} has no triangles")
        if tris.min() < 0 or tris.max() >= verts.shape[0]:
            raise SceneError(f"{label} triangles index vertices 0..{verts.shape[0] - 1}, got {int(tris.min())}..{int(tris.max())}")
        object.__setattr__(self, "vertices", verts)
        object.__setattr__(self, "triangles", tris)
        object.__setattr__(self, "color", _color(self.color, f"{label} color"))
        object.__setattr__(self, "opacity", _fraction(self.opacity, f"{label} opacity"))
        uv = None
        if self.uv is not None:
            uv = _frozen_array(self.uv, f"{label} uv", np.float64, shape_tail=(2,), ndim=2)
            if uv.shape[0] != verts.shape[0]:
                raise SceneError(f"{label} uv needs one (u, v) per vertex: {verts.shape[0]}, got {uv.shape[0]}")
        object.__setattr__(self, "uv", uv)
        tex = None
        if self.texture is not None:
            if uv is None:
                raise SceneError(f"{label} texture needs texture coordinates (uv)")
            tex = _texture_image(self.texture, f"{label} texture")
        object.__setattr__(self, "texture", tex)
        object.__setattr__(self, "name", str(self.name))
        object.__setattr__(self, "digest", _digest(verts, tris, self.color, self.opacity, uv, tex))

    @property
    def n_triangles(self) -> int:
        return int(self.triangles.shape[0])

    def __repr__(self) -> str:
        return (f"Mesh(name={self.name!r}, vertices={self.vertices.shape[0]}, triangles={self.n_triangles}, "
                f"color={self.color}, opacity={self.opacity}, textured={self.texture is not None})")


POLYGON_METHODS = ("hybrid", "scan")
MATTES = ("over", "under")


@dataclass(frozen=True)
class PolygonRendering:
    """How a scene's polygons are rendered with its volume (thesis §5.2).

    Parameters
    ----------
    method : str
        ``"hybrid"``: rays intersect polygons and volume together, splitting the sample
        slab a polygon cuts (§5.2.1, eq. 5.2), with adaptive supersampling of visible
        polygon edges.  ``"scan"``: polygons are shaded, filtered with a 3-D Bartlett
        window, sampled onto the voxel grid and matted with the volume (§5.2.2); the
        result renders with the ordinary ray caster.  Only scan-converted polygons
        cast shadows into the light-strength buffer (§5.3.1).
    filter_width : float
        Full width of the Bartlett (tent) window of the scan conversion, in reference
        voxels (default 4).
    matte : str
        Scan conversion: the polygons go ``"over"`` (in front of, in the thesis' volume
        matting sense) or ``"under"`` the volume data in each voxel.
    supersample : int
        Hybrid: sub-rays per axis (``supersample²`` per pixel, on a regular grid) cast
        where polygon edges are visible; 1 disables supersampling.
    supersample_epsilon : float
        Hybrid: a pixel is supersampled where the ranges of both ``Cg`` (polygons
        alone) and ``Ca`` (polygons attenuated by the volume) over its 3x3
        neighbourhood exceed this (full scale 1).
    """

    method: str = "hybrid"
    filter_width: float = 4.0
    matte: str = "over"
    supersample: int = 3
    supersample_epsilon: float = 0.02

    def __post_init__(self):
        if self.method not in POLYGON_METHODS:
            raise SceneError(f"unknown polygon method {self.method!r}; valid: {', '.join(POLYGON_METHODS)}")
        if self.matte not in MATTES:
            raise SceneError(f"unknown matte {self.matte!r}; valid: {', '.join(MATTES)}")
        fw = float(self.filter_width)
        if not (1.0 <= fw <= 16.0):
            raise SceneError(f"filter_width must be between 1 and 16 voxels, got {self.filter_width!r}")
        object.__setattr__(self, "filter_width", fw)
        if isinstance(self.supersample, bool) or not isinstance(self.supersample, (int, np.integer)) \
                or not 1 <= int(self.supersample) <= 8:
            raise SceneError(f"supersample must be an integer from 1 to 8, got {self.supersample!r}")
        object.__setattr__(self, "supersample", int(self.supersample))
        object.__setattr__(self, "supersample_epsilon", _fraction(self.supersample_epsilon, "supersample_epsilon"))


# --------------------------------------------------------------------------- shading
@dataclass(frozen=True)
class Light:
    """A directional light (eq. 2.1).

    Parameters
    ----------
    direction : 3 floats
        Unit vector toward the light.  World coordinates, or camera coordinates
        (x right, y up, z toward the viewer) when ``follow_camera``.
    color : gray or (r, g, b)
    follow_camera : bool
        The light moves with the camera (a head light).
    shadows : bool
        The light casts shadows through the volume: a 3-D light-strength buffer is
        computed for it (thesis §5.3.1, eqs. 5.4-5.5).
    shadow_bias : float
        The light-strength buffer is shifted this many reference voxels away from the
        light, so surfaces do not shadow themselves (§5.3.1).
    texture : ProjectedTexture or None
        Initial light strengths projected from the light through the data onto all lit
        surfaces (§5.3.2, fig. 5.9).  Needs a light-strength buffer, which is computed
        for the light even without ``shadows`` (then without attenuation).
    """

    direction: Direction = (0.0, 0.0, 1.0)
    color: Color = (1.0, 1.0, 1.0)
    follow_camera: bool = True
    shadows: bool = False
    shadow_bias: float = 2.0
    texture: ProjectedTexture | None = None

    def __post_init__(self):
        object.__setattr__(self, "direction", _unit(self.direction, "light direction"))
        object.__setattr__(self, "color", _color(self.color, "light color"))
        object.__setattr__(self, "follow_camera", bool(self.follow_camera))
        object.__setattr__(self, "shadows", bool(self.shadows))
        bias = float(self.shadow_bias)
        if not (0.0 <= bias <= 32.0):
            raise SceneError(f"shadow_bias must be between 0 and 32 voxels, got {self.shadow_bias!r}")
        object.__setattr__(self, "shadow_bias", bias)
        if self.texture is not None and not isinstance(self.texture, ProjectedTexture):
            raise SceneError(f"light texture must be a ProjectedTexture or None, got {type(self.texture).__name__}")

    @property
    def light_buffer(self) -> bool:
        """True when the light needs a light-strength buffer (shadows or a projected texture)."""
        return self.shadows or self.texture is not None

    def world_direction(self, camera: Camera) -> np.ndarray:
        """Direction toward the light in world coordinates, shape (3,)."""
        d = np.asarray(self.direction)
        if not self.follow_camera:
            return d
        fwd, right, up = camera.basis()
        w = d[0] * right + d[1] * up - d[2] * fwd
        return w / np.linalg.norm(w)


@dataclass(frozen=True)
class Shading:
    """Phong shading with depth cueing (eq. 2.1).

    ``C = cue * [ka Ca Cobj + Σ_s Cs (kd Cobj |N·Ls| + ks |N·Hs|^n)]`` where ``Cobj`` is the
    tissue color and ``cue = 1 / (k1 + k2 d)``, ``d`` the perpendicular distance from
    the observer normalised to [0, 1] across the volume's depth (0 at its nearest
    corner, 1 at its farthest).  Lighting is two-sided (``|N·L|``): the gradient's sign
    is arbitrary for scalar fields.  Voxels with zero gradient get the ambient term only.

    Parameters
    ----------
    ambient, diffuse, specular : float
        ``ka``, ``kd``, ``ks`` (>= 0).
    specular_power : float
        ``n`` (>= 1).
    ambient_color : gray or (r, g, b)
        ``Ca``.
    lights : sequence of Light
    depth_cue : (k1, k2)
        ``k1 > 0``, ``k2 >= 0``; (1, 0) disables depth cueing.
    quantized_normals : bool
        Look the light sums up in a table over 65,536 normal directions (an
        octahedral map, cells about 0.4° apart; colors within about 2/255 of exact
        shading), rebuilt per frame in about a millisecond, instead of evaluating
        eq. 2.1 at every voxel.  ``False`` shades every voxel exactly (slower when
        the camera or a head light moves).
    """

    ambient: float = 0.15
    diffuse: float = 0.75
    specular: float = 0.2
    specular_power: float = 20.0
    ambient_color: Color = (1.0, 1.0, 1.0)
    lights: tuple = (Light(direction=(-0.3, 0.4, 1.0)),)
    depth_cue: Annotated[tuple, Numbers(2)] = (1.0, 0.0)
    quantized_normals: bool = True

    def __post_init__(self):
        object.__setattr__(self, "quantized_normals", bool(self.quantized_normals))
        for name in ("ambient", "diffuse", "specular"):
            v = float(getattr(self, name))
            if not (v >= 0 and math.isfinite(v)):
                raise SceneError(f"shading {name} must be >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        n = float(self.specular_power)
        if not (n >= 1 and math.isfinite(n)):
            raise SceneError(f"specular_power must be >= 1, got {self.specular_power!r}")
        object.__setattr__(self, "specular_power", n)
        object.__setattr__(self, "ambient_color", _color(self.ambient_color, "ambient_color"))
        lights = tuple(l if isinstance(l, Light) else Light(**l) for l in self.lights)
        object.__setattr__(self, "lights", lights)
        try:
            k1, k2 = (float(v) for v in self.depth_cue)
        except (TypeError, ValueError):
            raise SceneError(f"depth_cue must be (k1, k2), got {self.depth_cue!r}") from None
        if not (k1 > 0 and k2 >= 0 and math.isfinite(k1) and math.isfinite(k2)):
            raise SceneError(f"depth_cue needs k1 > 0 and k2 >= 0, got {self.depth_cue!r}")
        object.__setattr__(self, "depth_cue", (k1, k2))

    @property
    def light_colors(self) -> tuple:
        """Each light's color, in order."""
        return tuple(l.color for l in self.lights)

    @property
    def view_dependent(self) -> bool:
        """True when voxel colors depend on the camera (specular, or head lights)."""
        return bool(self.lights) and (self.specular > 0 or any(l.follow_camera for l in self.lights))


# --------------------------------------------------------------------------- region of interest
@dataclass(frozen=True)
class RegionOfInterest:
    """Opacity scaling inside or outside a box (thesis §2.4, figures 2.13–2.14).

    Each voxel's opacity is multiplied by ``1 + (scale - 1) w`` where ``w`` is 1 well
    inside the selected region and 0 well outside it, rising smoothly (smoothstep of
    the signed distance to the box) across a transition zone ``transition`` voxels wide
    centred on the box faces, so the cut does not alias.

    Parameters
    ----------
    box_min, box_max : 3 floats
        Opposite corners of the box, world coordinates (axis-aligned in world space).
    scale : float
        Opacity factor in the selected region (>= 0): 0 peels it away, 1 does
        nothing, values in between make it translucent.
    inside : bool
        The factor applies inside the box (True) or outside it (False).
    transition : float
        Width of the transition zone in reference voxels (>= 0; 0 is a hard edge).
    cap : bool
        Shade the transition zone as if the removed region held air (data blended
        toward the volume's minimum value there), which caps off structures where
        they enter the region with a surface along the cut (figure 2.14).
    """

    box_min: Position
    box_max: Position
    scale: float = 0.0
    inside: bool = True
    transition: float = 3.0
    cap: bool = False

    def __post_init__(self):
        lo = np.asarray(self.box_min, dtype=np.float64)
        hi = np.asarray(self.box_max, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise SceneError(f"region of interest corners must be 3 finite numbers each, got {self.box_min!r}, {self.box_max!r}")
        if np.any(hi <= lo):
            raise SceneError(f"region of interest box_max must exceed box_min on every axis, got {lo.tolist()} and {hi.tolist()}")
        object.__setattr__(self, "box_min", tuple(float(v) for v in lo))
        object.__setattr__(self, "box_max", tuple(float(v) for v in hi))
        sc = float(self.scale)
        if not (sc >= 0 and math.isfinite(sc)):
            raise SceneError(f"region of interest scale must be >= 0, got {self.scale!r}")
        object.__setattr__(self, "scale", sc)
        tr = float(self.transition)
        if not (tr >= 0 and math.isfinite(tr)):
            raise SceneError(f"region of interest transition must be >= 0 voxels, got {self.transition!r}")
        object.__setattr__(self, "transition", tr)
        object.__setattr__(self, "inside", bool(self.inside))
        object.__setattr__(self, "cap", bool(self.cap))

    def moved(self, offset) -> "RegionOfInterest":
        """The same box translated by ``offset`` (world units)."""
        off = np.asarray(offset, dtype=np.float64)
        return replace(self, box_min=tuple(np.add(self.box_min, off)), box_max=tuple(np.add(self.box_max, off)))


# --------------------------------------------------------------------------- clip plane
@dataclass(frozen=True)
class ClipPlane:
    """An oblique clip plane: the half of the volume behind it is removed.

    The opacity of a voxel at world point ``x`` is multiplied by ``1 - w`` where ``w``
    is the smoothstep weight (as for :class:`RegionOfInterest`) of the signed distance
    ``(x - point) · normal``: 1 well on the removed side (distance below
    ``-transition / 2``), 0 well on the kept side.  Rays start (or stop) at the plane.

    Parameters
    ----------
    point : 3 floats
        A point on the plane, world coordinates (mm).
    normal : 3 floats
        The plane's normal, world coordinates; it points toward the half that is kept
        (VTK's convention for a mapper's clipping planes).  Normalized on construction.
    transition : float
        Width of the transition zone in reference voxels (>= 0).
    cap : bool
        Shade the transition zone as if the removed half held air, so structures cut
        by the plane are capped with a surface along it (as :class:`RegionOfInterest`'s
        ``cap``, figure 2.14).
    """

    point: Position
    normal: Direction
    transition: float = 3.0
    cap: bool = True

    def __post_init__(self):
        try:
            p = np.asarray(self.point, dtype=np.float64)
            n = np.asarray(self.normal, dtype=np.float64)
        except (TypeError, ValueError):
            raise SceneError(f"clip plane point and normal must be 3 numbers each, got {self.point!r}, "
                             f"{self.normal!r}") from None
        if p.shape != (3,) or n.shape != (3,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(n))):
            raise SceneError(f"clip plane point and normal must be 3 finite numbers each, got {self.point!r}, "
                             f"{self.normal!r}")
        length = float(np.linalg.norm(n))
        if not length > 0:
            raise SceneError(f"clip plane normal must not be zero, got {self.normal!r}")
        object.__setattr__(self, "point", tuple(float(v) for v in p))
        object.__setattr__(self, "normal", tuple(float(v) for v in n / length))
        tr = float(self.transition)
        if not (tr >= 0 and math.isfinite(tr)):
            raise SceneError(f"clip plane transition must be >= 0 voxels, got {self.transition!r}")
        object.__setattr__(self, "transition", tr)
        object.__setattr__(self, "cap", bool(self.cap))

    def signed_distance(self, points) -> np.ndarray:
        """``(x - point) · normal`` for world points (..., 3): negative on the removed side."""
        return (np.asarray(points, dtype=np.float64) - np.asarray(self.point)) @ np.asarray(self.normal)


# --------------------------------------------------------------------------- sampling, scene
METHODS = ("pyramid", "brute")
INTERPOLATIONS = ("trilinear", "nearest")
PRECISIONS = ("float32", "float64")
SUPERSAMPLE_METHODS = ("cubic", "linear")
BLEND_MODES = ("composite", "mip", "minip", "average", "attenuated-mip")


@dataclass(frozen=True)
class Sampling:
    """How rays are sampled.

    Parameters
    ----------
    step : float
        Distance between samples along a ray, in reference voxels (the finest
        spacing).  Opacities are corrected for it (eq. 5.1).
    epsilon : float
        Adaptive termination threshold in [0, 1): a ray stops once its opacity reaches
        ``1 - epsilon`` (§3.2.2).  0 disables termination short of full opacity.
    method : str
        ``"pyramid"`` (hierarchical enumeration, §3.2.1) or ``"brute"`` (ch. 2: every
        sample on the ray is drawn and counted; one whose eight voxels are all
        transparent, by level 0 of the pyramid, is decided from that byte).  Both give
        the same image with ``epsilon = 0``.
    interpolation : str
        How color and opacity are resampled at each ray sample: ``"trilinear"``
        (ch. 2, the default) or ``"nearest"`` (the nearest voxel: one fetch instead of
        eight, blocky surfaces).
    precision : str
        Arithmetic of the per-sample interpolation and of the compositing sums
        (eq. 2.11): ``"float32"`` (the default; volumes are stored in float32 either
        way) or ``"float64"``.
    supersample_z : int
        Resample the data along its coarsest axis (the slice axis of CT/MR) to this
        many times as many slices before classification (thesis §2.5, fig. 2.12);
        1 (the default) leaves the data as it is.  See :mod:`volrend.resample`.
    supersample_method : str
        Interpolation used by ``supersample_z``: ``"cubic"`` (an interpolating cubic
        B-spline, the default) or ``"linear"``.
    opacity_blur : float
        Standard deviation, in voxels, of a 3-D Gaussian blur of the opacity volume
        (thesis §2.5: softens over-sharp silhouettes); 0 (the default) disables it.
        At most 4.
    classification : str
        ``"pre"`` (the thesis, the default: voxels are classified and shaded, then
        colour and opacity are interpolated along the ray) or ``"post"`` (the value
        and the gradient are interpolated at each sample, then classified by the same
        (value, |∇f|) table and shaded there; see :mod:`volrend.rays.post`).
    preintegrated : bool
        With ``classification="post"``: composite segments between samples through a
        pre-integrated table over (front value, back value) for the step (Engel, Kraus
        & Ertl 2001), so thin shells do not vanish at coarse steps.
    jitter : bool
        Shift each ray's samples by a fixed pseudo-random fraction of the step, per
        pixel (``jitter_seed``): wood-grain turns into fine noise; images stay
        reproducible.  Both classification orders; not with ray-traced polygons.
    jitter_seed : int
        The seed of the per-pixel offsets (>= 0).
    normal_smoothing : float
        With ``classification="post"``: the standard deviation, in world units (mm), of a
        Gaussian that smooths the data for the shading normals' directions only (the
        gradient magnitude and the surfaces stay as sharp as the data); about the
        slice spacing removes the contour rings of thick slices.  0 (the default):
        plain central differences.
    """

    step: float = 1.0
    epsilon: float = 0.05
    method: str = "pyramid"
    interpolation: str = "trilinear"
    precision: str = "float32"
    supersample_z: int = 1
    supersample_method: str = "cubic"
    opacity_blur: float = 0.0
    classification: str = "pre"
    preintegrated: bool = False
    jitter: bool = False
    jitter_seed: int = 0
    normal_smoothing: float = 0.0

    def __post_init__(self):
        st = float(self.step)
        if not (st > 0 and math.isfinite(st)):
            raise SceneError(f"sampling step must be positive, got {self.step!r}")
        object.__setattr__(self, "step", st)
        eps = float(self.epsilon)
        if not (0.0 <= eps < 1.0):
            raise SceneError(f"epsilon must be in [0, 1), got {self.epsilon!r}")
        object.__setattr__(self, "epsilon", eps)
        if self.method not in METHODS:
            raise SceneError(f"unknown sampling method {self.method!r}; valid: {', '.join(METHODS)}")
        if self.interpolation not in INTERPOLATIONS:
            raise SceneError(f"unknown sampling interpolation {self.interpolation!r}; valid: {', '.join(INTERPOLATIONS)}")
        if self.precision not in PRECISIONS:
            raise SceneError(f"unknown sampling precision {self.precision!r}; valid: {', '.join(PRECISIONS)}")
        if isinstance(self.supersample_z, bool) or not isinstance(self.supersample_z, (int, np.integer)) \
                or not 1 <= int(self.supersample_z) <= 8:
            raise SceneError(f"supersample_z must be an integer from 1 to 8, got {self.supersample_z!r}")
        object.__setattr__(self, "supersample_z", int(self.supersample_z))
        if self.supersample_method not in SUPERSAMPLE_METHODS:
            raise SceneError(f"unknown supersample_method {self.supersample_method!r}; "
                             f"valid: {', '.join(SUPERSAMPLE_METHODS)}")
        blur = float(self.opacity_blur)
        if not (0.0 <= blur <= 4.0):
            raise SceneError(f"opacity_blur must be a standard deviation from 0 to 4 voxels, got {self.opacity_blur!r}")
        object.__setattr__(self, "opacity_blur", blur)
        self._check_classification()

    def _check_classification(self):
        if self.classification not in CLASSIFICATION_ORDERS:
            raise SceneError(f"unknown sampling classification {self.classification!r}; "
                             f"valid: {', '.join(CLASSIFICATION_ORDERS)}")
        for name in ("preintegrated", "jitter"):
            value = getattr(self, name)
            if not isinstance(value, (bool, np.bool_)):
                raise SceneError(f"sampling {name} must be true or false, got {value!r}")
            object.__setattr__(self, name, bool(value))
        if isinstance(self.jitter_seed, bool) or not isinstance(self.jitter_seed, (int, np.integer)) \
                or not 0 <= int(self.jitter_seed) < 2 ** 62:
            raise SceneError(f"jitter_seed must be a non-negative integer, got {self.jitter_seed!r}")
        object.__setattr__(self, "jitter_seed", int(self.jitter_seed))
        try:
            smoothing = float(self.normal_smoothing)
        except (TypeError, ValueError):
            smoothing = float("nan")
        if not 0.0 <= smoothing <= 20.0:
            raise SceneError(f"normal_smoothing must be a standard deviation from 0 to 20 world units (mm), got "
                             f"{self.normal_smoothing!r}")
        object.__setattr__(self, "normal_smoothing", smoothing)
        if self.classification == "pre" and (self.preintegrated or smoothing > 0):
            raise SceneError("sampling preintegrated and normal_smoothing need classification 'post'")
        if self.classification == "post" and (self.interpolation != "trilinear" or self.opacity_blur > 0):
            raise SceneError("sampling classification 'post' interpolates the data trilinearly and has no opacity "
                             "volume to blur: use interpolation 'trilinear' and opacity_blur 0")


CLASSIFICATION_ORDERS = ("pre", "post")


@dataclass(frozen=True)
class Scene:
    """Everything one frame needs besides the volume.

    Parameters
    ----------
    classification : RegionBoundaries, IsovalueContours or TransferFunction
    camera : Camera
    shading : Shading
    image_size : (width, height)
        Pixels.
    sampling : Sampling
    background : gray or (r, g, b)
        The opaque background behind the data.
    roi : RegionOfInterest or None
        Opacity scaling in a box.
    polygons : sequence of Mesh
        Triangle meshes in world coordinates rendered with the volume (ch. 5).
    polygon_rendering : PolygonRendering
        Which method renders them (hybrid ray tracer or 3-D scan conversion) and its
        settings.
    blend : str
        ``"composite"`` (the thesis: shaded samples composited front to back), or an
        intensity projection of the interpolated data value along each ray:
        ``"mip"`` (maximum), ``"minip"`` (minimum), ``"average"``, or
        ``"attenuated-mip"`` (napari's attenuated MIP: the greatest windowed value,
        each dimmed by ``exp(-attenuation S)``, S the windowed values in front of it
        summed per reference voxel, so that a bright structure in front hides the ones
        behind).  Projections map the value to gray through the classification's
        window (level, width).
    slab : float or None
        Thickness in world units (mm) of a slab centred on the camera's focal point and
        perpendicular to the view: only samples inside it count (a reading station's
        thin slab).  None: the whole volume.
    clip : ClipPlane or None
        An oblique clip plane (composite blending): the half behind it is removed and
        the cut optionally capped.
    attenuation : float
        The attenuated MIP's dimming per reference voxel of full windowed value (>= 0;
        0 gives the MIP of the windowed values).  Used by ``blend="attenuated-mip"`` only.
    """

    classification: object
    camera: Camera
    shading: Shading = field(default_factory=Shading)
    image_size: PixelSize = (512, 512)
    sampling: Sampling = field(default_factory=Sampling)
    background: Color = (0.0, 0.0, 0.0)
    roi: RegionOfInterest | None = None
    polygons: tuple = ()
    polygon_rendering: PolygonRendering = field(default_factory=PolygonRendering)
    blend: str = "composite"
    slab: float | None = None
    clip: ClipPlane | None = None
    attenuation: float = 0.05

    def __post_init__(self):
        if self.clip is not None:
            if not isinstance(self.clip, ClipPlane):
                raise SceneError(f"clip must be a ClipPlane or None, got {type(self.clip).__name__}")
            if self.blend != "composite":
                raise SceneError(f"a clip plane works with blend mode 'composite' only, not {self.blend!r}")
        if self.blend not in BLEND_MODES:
            raise SceneError(f"unknown blend mode {self.blend!r}; valid: {', '.join(BLEND_MODES)}")
        try:
            attenuation = float(self.attenuation)
        except (TypeError, ValueError):
            attenuation = float("nan")
        if not (attenuation >= 0 and math.isfinite(attenuation)):
            raise SceneError(f"attenuation must be a finite number >= 0 (per reference voxel), got {self.attenuation!r}")
        object.__setattr__(self, "attenuation", attenuation)
        if self.slab is not None:
            try:
                slab = float(self.slab)
            except (TypeError, ValueError):
                slab = float("nan")
            if not (slab > 0 and math.isfinite(slab)):
                raise SceneError(f"slab must be a positive thickness in world units (mm), got {self.slab!r}")
            object.__setattr__(self, "slab", slab)
            if self.blend == "composite" and self.sampling.method == "brute":
                raise SceneError("a slab with compositing needs sampling method 'pyramid' (its ray bounds clip rays "
                                 "to the slab); use method 'pyramid' or a projection blend mode")
            if self.polygons and self.polygon_rendering.method == "hybrid":
                raise SceneError("a slab does not work with ray-traced (hybrid) polygons yet; use polygon "
                                 "rendering method 'scan'")
        if self.sampling.classification == "post" and (self.roi is not None or self.clip is not None or self.polygons
                                                       or any(light.light_buffer for light in self.shading.lights)):
            raise SceneError("sampling classification 'post' does not draw regions of interest, clip planes, "
                             "polygons, shadows or projected textures yet: use classification 'pre'")
        if self.sampling.jitter and self.blend != "composite":
            raise SceneError(f"sampling jitter works with blend 'composite' only, not {self.blend!r}")
        if self.sampling.jitter and self.polygons and self.polygon_rendering.method == "hybrid":
            raise SceneError("sampling jitter does not work with ray-traced (hybrid) polygons yet; use polygon "
                             "rendering method 'scan'")
        if self.blend != "composite" and self.polygons:
            raise SceneError(f"blend mode {self.blend!r} projects the data values: it renders no polygons "
                             "(remove them or use 'composite')")
        if self.roi is not None and not isinstance(self.roi, RegionOfInterest):
            raise SceneError(f"roi must be a RegionOfInterest or None, got {type(self.roi).__name__}")
        if isinstance(self.polygons, Mesh):
            object.__setattr__(self, "polygons", (self.polygons,))
        polys = tuple(self.polygons)
        for p in polys:
            if not isinstance(p, Mesh):
                raise SceneError(f"polygons must be Mesh objects, got {type(p).__name__}")
        object.__setattr__(self, "polygons", polys)
        if not isinstance(self.polygon_rendering, PolygonRendering):
            raise SceneError(f"polygon_rendering must be a PolygonRendering, got {type(self.polygon_rendering).__name__}")
        from .transfer_function import TransferFunction

        if not isinstance(self.classification, (RegionBoundaries, IsovalueContours, TransferFunction)):
            raise SceneError("classification must be RegionBoundaries, IsovalueContours or TransferFunction, got "
                             f"{type(self.classification).__name__}")
        if not isinstance(self.camera, Camera):
            raise SceneError(f"camera must be a Camera, got {type(self.camera).__name__}")
        try:
            w, h = (int(v) for v in self.image_size)
        except (TypeError, ValueError):
            raise SceneError(f"image_size must be (width, height), got {self.image_size!r}") from None
        if w < 1 or h < 1 or w * h > 64_000_000:
            raise SceneError(f"image_size must be positive and at most 64 Mpixel, got {self.image_size!r}")
        object.__setattr__(self, "image_size", (w, h))
        object.__setattr__(self, "background", _color(self.background, "background"))

    def replace(self, **changes) -> "Scene":
        """A copy with some fields changed; unknown names are an error."""
        return from_dict(type(self), changes, base=self)


def from_dict(cls, values: dict, base=None):
    """Build (or update ``base``) from a mapping, rejecting unknown field names."""
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise SceneError(f"unknown {cls.__name__} field(s) {', '.join(unknown)}; valid: {', '.join(names)}")
    if base is not None:
        return replace(base, **values)
    return cls(**values)
