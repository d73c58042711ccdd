"""Scene files (TOML or JSON) naming a volume, meshes, lights and camera (thesis ch. 5 demos).

Example (``sample_data/scenes/ct_treatment.toml``)::

    volume = "../ct_head.vti"       # relative to this file
    preset = "ct-skin-bone"
    size = [512, 512]
    relative_to_center = true       # mesh, light texture and ROI positions are offsets from the volume centre

    [camera]
    azimuth = 30.0
    elevation = 10.0

    [polygons]
    method = "hybrid"               # or "scan"

    [clip]                          # an oblique clip plane (optional)
    point = [0.0, 0.0, 10.0]        # world mm (an offset from the centre with relative_to_center)
    normal = [0.0, 0.3, 1.0]        # toward the half kept

    [[lights]]
    direction = [-0.35, 0.45, 1.0]
    follow_camera = true

    [[meshes]]
    shape = "sphere"                # sphere, cylinder, plane, box, or file (with path = ...)
    center = [10.0, -20.0, 30.0]
    radius = 12.0
    color = [0.6, 0.2, 0.8]         # or a name: "orange", "#9933cc"
    opacity = 0.7

Every table accepts only the fields of what it builds, with their annotated types
(``typing.get_type_hints``): ``[sampling]`` the fields of :class:`~volrend.scene.Sampling`,
``[shading]`` of :class:`~volrend.scene.Shading` (less ``lights``), ``[[lights]]`` of
:class:`~volrend.scene.Light`, ``[roi]`` of :class:`~volrend.scene.RegionOfInterest`,
``[clip]`` of :class:`~volrend.scene.ClipPlane`,
``[polygons]`` of :class:`~volrend.scene.PolygonRendering`, ``[camera]`` the parameters
of :func:`~volrend.camera.orbit_camera`; ``size``, ``background``, ``blend``, ``slab`` and ``attenuation``
are :class:`~volrend.scene.Scene` fields; the keys a scene file adds (``volume``,
``preset``, meshes and projected textures) are the fields of the small dataclasses
below.  Markers from :mod:`volrend.parameter_types` say what a tuple or number means
(a color, a position, a length).  Any wrong key or value is one
:class:`~volrend.errors.SceneError` naming the file and the key path, e.g.
``scene.toml: meshes[2].color: expected a color name, "#rrggbb", a gray level or 3
numbers in [0, 1], got "blu" (did you mean "blue"?)``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import inspect
import json
import math
import types
import typing
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated

import numpy as np

from .camera import orbit_camera
from .errors import SceneError, VolrendError
from .parameter_types import (COORDINATE_LIMIT, DATA_LIMIT, WIDTH_LEAST, Color, ColorValue, Direction, FileName,
                              Fraction, Length, Numbers, Position)
from .scene import ClipPlane, Light, PolygonRendering, ProjectedTexture, RegionOfInterest, Sampling, Scene, Shading

MAX_FILE_BYTES = 1 << 20
"""Largest scene file read (1 MiB; the examples are under 2 KB)."""
MAX_TEXTURE_PIXELS = 4096 * 4096
"""Largest texture image (pixels) a scene file may name."""
MAX_TRIANGLES = 2_000_000
"""Most triangles one mesh of a scene file may have."""
MESH_FILE_SUFFIXES = (".vtp", ".vtk", ".stl", ".ply", ".obj")
"""Mesh files a scene file may name (polydata VTK reads)."""
PRESET_FILE_SUFFIXES = (".toml", ".json", ".vp")

Resolution = Annotated[int, Numbers(low=3, high=512, integer=True)]
"""Segments around a sphere or cylinder."""
GridResolution = Annotated[int, Numbers(low=1, high=256, integer=True)]
"""Quads along each side of a plane."""


# --------------------------------------------------------------------------- the keys a scene file adds
@dataclass(frozen=True, kw_only=True)
class SceneFileKeys:
    """The top-level keys of a scene file that are not :class:`~volrend.scene.Scene` fields.

    Parameters
    ----------
    volume : str
        The volume file or DICOM folder, relative to the scene file.
    preset : str or None
        A preset name, or a preset file (.toml, .json, .vp) relative to the scene file.
        Default: the preset for the volume's modality.
    relative_to_center : bool
        Mesh, light-texture and ROI positions are offsets from the volume's centre.
    level, width : float or None
        Window (data units) the preset's classification is moved to.
    camera : table
        Keyword parameters of :func:`~volrend.camera.orbit_camera`.
    lights : array of tables
        :class:`~volrend.scene.Light` fields; replace the preset's lights.
    meshes : array of tables
        One of :class:`SphereKeys`, :class:`CylinderKeys`, :class:`PlaneKeys`,
        :class:`BoxKeys`, :class:`FileMeshKeys`, chosen by ``shape``.
    """

    volume: Annotated[str, FileName()]
    preset: str | None = None
    relative_to_center: bool = False
    level: Annotated[float, Numbers(low=-DATA_LIMIT, high=DATA_LIMIT)] | None = None
    width: Annotated[float, Numbers(low=WIDTH_LEAST, high=DATA_LIMIT)] | None = None
    camera: dict | None = None
    lights: list | None = None
    meshes: list | None = None


SCENE_KEYS = {"size": "image_size", "background": "background", "blend": "blend", "slab": "slab",
              "attenuation": "attenuation",
              "sampling": "sampling", "polygons": "polygon_rendering", "shading": "shading", "roi": "roi",
              "clip": "clip"}
"""Top-level keys that are :class:`~volrend.scene.Scene` fields (key → field name)."""


@dataclass(frozen=True, kw_only=True)
class MeshKeys:
    """Keys every ``[[meshes]]`` table takes: ``shape``, ``color``, ``opacity``, ``name``."""

    shape: str
    color: Color = (1.0, 1.0, 1.0)
    opacity: Fraction = 1.0
    name: str | None = None


@dataclass(frozen=True, kw_only=True)
class SphereKeys(MeshKeys):
    """``shape = "sphere"``: a UV sphere (world units)."""

    center: Position
    radius: Length
    resolution: Resolution = 32


@dataclass(frozen=True, kw_only=True)
class CylinderKeys(MeshKeys):
    """``shape = "cylinder"``: from ``start`` to ``end`` (world points), e.g. a treatment beam."""

    start: Position
    end: Position
    radius: Length
    resolution: Resolution = 32
    capped: bool = True


@dataclass(frozen=True, kw_only=True)
class PlaneKeys(MeshKeys):
    """``shape = "plane"``: a square (``size``) or rectangle (``[w, h]``) facing ``normal``.

    ``texture`` is ``"checker"``, ``"grid"`` or an image file relative to the scene file.
    """

    center: Position
    normal: Direction = (0.0, 0.0, 1.0)
    size: Annotated[tuple, Numbers(2, positive=True, high=COORDINATE_LIMIT, scalar_too=True)]
    resolution: GridResolution = 1
    texture: str | None = None
    repeat: Annotated[float, Numbers(positive=True, high=1000.0)] = 1.0


@dataclass(frozen=True, kw_only=True)
class BoxKeys(MeshKeys):
    """``shape = "box"``: axis-aligned, between the world corners ``min`` and ``max``."""

    min: Position
    max: Position


@dataclass(frozen=True, kw_only=True)
class FileMeshKeys(MeshKeys):
    """``shape = "file"``: a polydata file (``MESH_FILE_SUFFIXES``), scaled then translated."""

    path: Annotated[str, FileName()]
    translate: Position = (0.0, 0.0, 0.0)
    scale: Annotated[float, Numbers(positive=True, high=COORDINATE_LIMIT)] = 1.0


MESH_SHAPES = {"sphere": SphereKeys, "cylinder": CylinderKeys, "plane": PlaneKeys, "box": BoxKeys,
               "file": FileMeshKeys}
MESH_TEXTURES = ("checker", "grid")


@dataclass(frozen=True, kw_only=True)
class TextureKeys:
    """A light's projected texture table (thesis fig. 5.9): a filtered grid, or an image file.

    Parameters
    ----------
    kind : str
        ``"grid"`` or ``"image"`` (with ``image = PATH``).
    cells, line_width, background, line : grid settings (see :func:`volrend.polygons.grid_texture`)
    size : float
        World units one copy of the image covers.
    """

    kind: str = "grid"
    cells: Annotated[int, Numbers(low=1, high=64, integer=True)] = 8
    size: Length = 20.0
    line_width: Annotated[float, Numbers(positive=True, high=1.0)] = 0.12
    background: Fraction = 1.0
    line: Fraction = 0.25
    image: Annotated[str, FileName()] | None = None


@dataclass
class SceneFile:
    """A loaded scene file: the volume, the scene, and where it came from."""

    path: Path
    volume: object
    scene: object
    preset: object


# --------------------------------------------------------------------------- key checking
def _shown(value) -> str:
    """A value as an error message quotes it (JSON-like, at most 60 characters)."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError, RecursionError):
        text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _close(word, choices) -> str:
    """`` (did you mean "x"?)`` for the choice nearest ``word``, or nothing."""
    if not isinstance(word, str):
        return ""
    match = difflib.get_close_matches(word.lower(), list(choices), n=1, cutoff=0.6)
    return f" (did you mean {json.dumps(match[0])}?)" if match else ""


def dataclass_keys(cls, exclude=()) -> dict:
    """The keys a table building dataclass ``cls`` takes: ``{name: (type hint, required)}``.

    Its init fields with their annotated types (less ``exclude`` and the internal ``digest``).
    """
    hints = typing.get_type_hints(cls, include_extras=True)
    return {f.name: (hints[f.name], f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
            for f in dataclasses.fields(cls) if f.init and f.name != "digest" and f.name not in exclude}


def parameter_keys(function, exclude=()) -> dict:
    """The keys a table of ``function``'s keyword parameters takes: ``{name: (type hint, required)}``."""
    hints = typing.get_type_hints(function, include_extras=True)
    return {name: (hints[name], p.default is inspect.Parameter.empty)
            for name, p in inspect.signature(function).parameters.items() if name not in exclude}


class _Checker:
    """Checks one scene file's values against type hints; every failure names the file and key path."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, where: str, message: str):
        raise SceneError(f"{self.path}: {where}: {message}")

    def table(self, spec, keys: dict, where: str, later=()) -> dict:
        """Check table ``spec`` against ``keys`` (from :func:`dataclass_keys`); return its converted values.

        Keys in ``later`` are only checked for being known; their values are returned as they are,
        for the caller to check (tables that need more than their own keys).
        """
        if not isinstance(spec, dict):
            self.fail(where, f"expected a table, got {_shown(spec)}")
        for key in spec:
            if key not in keys:
                self.fail(f"{where}.{key}" if where else key,
                          f"unknown key{_close(key, keys)}; valid keys: {', '.join(sorted(keys))}")
        for key, (_, required) in keys.items():
            if required and key not in spec:
                self.fail(where or "the top level", f"needs the key {key!r}")
        return {key: spec[key] if key in later else self.value(spec[key], keys[key][0],
                                                                f"{where}.{key}" if where else key)
                for key in spec}

    def value(self, value, hint, where: str):
        """``value`` checked against type ``hint`` and converted (lists of numbers become tuples)."""
        origin = typing.get_origin(hint)
        if origin is Annotated:
            base, marker = typing.get_args(hint)[:2]
            if isinstance(marker, Numbers):
                return self.numbers(value, marker, where)
            if isinstance(marker, ColorValue):
                return self.color(value, where)
            if isinstance(marker, FileName):
                if not isinstance(value, str) or not value.strip() or "\x00" in value:
                    self.fail(where, f"expected a file path (a string), got {_shown(value)}")
                return value
            return self.value(value, base, where)
        if origin in (typing.Union, types.UnionType):
            options = [a for a in typing.get_args(hint) if a is not type(None)]
            if value is None and len(options) < len(typing.get_args(hint)):
                return None
            if len(options) == 1:
                return self.value(value, options[0], where)
        if hint is bool:
            if not isinstance(value, bool):
                self.fail(where, f"expected true or false, got {_shown(value)}")
            return value
        if hint is int:
            return self.numbers(value, Numbers(integer=True), where)
        if hint is float:
            return self.numbers(value, Numbers(), where)
        if hint is str:
            if not isinstance(value, str):
                self.fail(where, f"expected a string, got {_shown(value)}")
            return value
        if hint is dict:
            if not isinstance(value, dict):
                self.fail(where, f"expected a table, got {_shown(value)}")
            return value
        if hint is list:
            if not isinstance(value, list):
                self.fail(where, f"expected an array of tables ([[{where}]]), got {_shown(value)}")
            return value
        if hint is ProjectedTexture:
            return self.projected_texture(value, where)
        if dataclasses.is_dataclass(hint):
            return self.build(hint, self.table(value, dataclass_keys(hint), where), where)
        raise TypeError(f"scene file key {where}: no check for type {hint!r}")  # a bug: a field type left unhandled

    def numbers(self, value, spec: Numbers, where: str):
        """One number, or a tuple of ``spec.count`` numbers, checked against ``spec``."""
        expected = f"expected {spec.describe()}, got {_shown(value)}"
        if spec.count is None:
            return self.number(value, spec, where, expected)
        if spec.scalar_too and _is_number(value):
            return (self.number(value, spec, where, expected),) * spec.count
        if not isinstance(value, list) or len(value) != spec.count:
            self.fail(where, expected)
        numbers = tuple(self.number(v, spec, where, expected) for v in value)
        if spec.nonzero and not any(numbers):
            self.fail(where, expected)
        return numbers

    def number(self, value, spec: Numbers, where: str, expected: str):
        if not _is_number(value) or (spec.integer and not isinstance(value, int)):
            self.fail(where, expected)
        try:
            number = float(value)
        except OverflowError:  # a TOML integer beyond any float
            self.fail(where, expected)
        if not math.isfinite(number) or (spec.positive and not number > 0) \
                or (spec.low is not None and number < spec.low) or (spec.high is not None and number > spec.high):
            self.fail(where, expected)
        if spec.integer and abs(value) > 2**53:
            self.fail(where, expected)
        return int(value) if spec.integer else number

    def color(self, value, where: str) -> tuple:
        """A color name (Pillow's), ``#rrggbb``, a gray level or 3 numbers, as (r, g, b) in [0, 1]."""
        from PIL import ImageColor

        expected = f'expected a color name, "#rrggbb", a gray level or 3 numbers in [0, 1], got {_shown(value)}'
        if isinstance(value, str):
            try:
                rgb = ImageColor.getrgb(value)
            except ValueError:
                self.fail(where, expected + _close(value, ImageColor.colormap))
            return tuple(c / 255.0 for c in rgb[:3])
        component = Numbers(low=0.0, high=1.0)
        if _is_number(value):
            return (self.number(value, component, where, expected),) * 3
        if not isinstance(value, list) or len(value) != 3:
            self.fail(where, expected)
        return tuple(self.number(v, component, where, expected) for v in value)

    def build(self, cls, values: dict, where: str):
        """``cls(**values)``, its own validation failures named by ``where``."""
        try:
            return cls(**values)
        except SceneError as exc:
            self.fail(where or "the scene", str(exc))

    def file(self, name: str, where: str, what: str) -> Path:
        """The regular file ``name`` (relative to the scene file), or an error naming ``where``."""
        file = self.path.parent / name
        if not file.exists():
            self.fail(where, f"{what} {file} not found")
        if not file.is_file():
            self.fail(where, f"{what} {file} is not a regular file")
        return file

    def image(self, name: str, where: str) -> np.ndarray:
        """An image file as (h, w, 3) float32 in [0, 1]; not an image, or too big, is an error."""
        import warnings

        from PIL import Image

        file = self.file(name, where, "image")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", Image.DecompressionBombWarning)
                with Image.open(file) as image:
                    width, height = image.size
                    if width * height > MAX_TEXTURE_PIXELS:
                        self.fail(where, f"image {file} is {width}x{height} pixels; at most {MAX_TEXTURE_PIXELS:,} "
                                         "pixels are allowed")
                    rgb = np.asarray(image.convert("RGB"), dtype=np.float32) / 255.0
        except SceneError:
            raise
        except Exception as exc:  # Pillow's decoders raise many types on a corrupt or foreign file
            self.fail(where, f"{file} is not an image Pillow can read ({type(exc).__name__}: {exc})")
        return rgb

    def projected_texture(self, spec, where: str) -> ProjectedTexture:
        """A light's ``texture`` table (:class:`TextureKeys`) as a :class:`~volrend.scene.ProjectedTexture`."""
        from . import polygons

        keys = self.table(spec, dataclass_keys(TextureKeys), where)
        t = TextureKeys(**keys)
        if t.kind == "grid":
            image = polygons.grid_texture(256, cells=t.cells, line_width=t.line_width, background=t.background,
                                          line=t.line)
        elif t.kind == "image":
            if t.image is None:
                self.fail(where, "kind 'image' needs image = PATH")
            image = self.image(t.image, f"{where}.image")
        else:
            self.fail(f"{where}.kind",
                      f"expected \"grid\" or \"image\", got {_shown(t.kind)}{_close(t.kind, ('grid', 'image'))}")
        return self.build(ProjectedTexture, {"image": image, "size": t.size}, where)

    def mesh(self, spec, index: int, offset: np.ndarray):
        """``meshes[index]`` as a :class:`~volrend.scene.Mesh` (positions moved by ``offset``)."""
        from . import polygons

        where = f"meshes[{index}]"
        if not isinstance(spec, dict):
            self.fail(where, f"expected a table, got {_shown(spec)}")
        shape = spec.get("shape")
        if not isinstance(shape, str) or shape not in MESH_SHAPES:
            self.fail(f"{where}.shape", f"expected one of {', '.join(MESH_SHAPES)}, got {_shown(shape)}"
                                        f"{_close(shape, MESH_SHAPES)}")
        k = MESH_SHAPES[shape](**self.table(spec, dataclass_keys(MESH_SHAPES[shape]), where))
        common = {"color": k.color, "opacity": k.opacity, "name": k.name if k.name is not None else f"{shape}{index}"}
        at = lambda point: np.asarray(point, dtype=np.float64) + offset  # noqa: E731
        try:
            if shape == "sphere":
                mesh = polygons.sphere(at(k.center), k.radius, resolution=k.resolution, **common)
            elif shape == "cylinder":
                mesh = polygons.cylinder(at(k.start), at(k.end), k.radius, resolution=k.resolution, capped=k.capped,
                                         **common)
            elif shape == "plane":
                texture = None
                if k.texture == "checker":
                    texture = polygons.checker_texture(64, cells=8)
                elif k.texture == "grid":
                    texture = polygons.grid_texture(128, cells=8)
                elif k.texture is not None:
                    texture = self.image(k.texture, f"{where}.texture")
                mesh = polygons.plane(at(k.center), k.normal, k.size, texture=texture, repeat=k.repeat,
                                      resolution=k.resolution, **common)
            elif shape == "box":
                mesh = polygons.box(at(k.min), at(k.max), **common)
            else:
                file = self.file(k.path, f"{where}.path", "mesh file")
                if file.suffix.lower() not in MESH_FILE_SUFFIXES:
                    self.fail(f"{where}.path", f"mesh file {file}: expected one of {', '.join(MESH_FILE_SUFFIXES)}")
                with _quiet_vtk():
                    mesh = polygons.read_mesh(file, color=k.color, opacity=k.opacity, name=common["name"])
                if mesh.n_triangles > MAX_TRIANGLES:
                    self.fail(f"{where}.path", f"mesh file {file} has {mesh.n_triangles:,} triangles; at most "
                                               f"{MAX_TRIANGLES:,} are allowed")
                vertices = mesh.vertices * k.scale + np.asarray(k.translate) + offset
                mesh = replace(mesh, vertices=vertices, digest="")
        except SceneError as exc:
            if str(exc).startswith(f"{self.path}: "):
                raise
            self.fail(where, str(exc))
        if _area(mesh) <= 0.0:
            self.fail(where, f"degenerate {shape}: its triangles have no area")
        return mesh


@contextlib.contextmanager
def _quiet_vtk():
    """While reading a mesh file, VTK's and PyVista's complaints about a foreign or corrupt file
    (VTK's output window, PyVista's log records and warnings) stay off stderr: what failed is
    reported as one error line by the caller."""
    import logging
    import warnings

    from vtkmodules.vtkCommonCore import vtkLogger, vtkObject, vtkOutputWindow, vtkStringOutputWindow

    previous = vtkOutputWindow.GetInstance()
    display = vtkObject.GetGlobalWarningDisplay()
    verbosity = vtkLogger.GetCurrentVerbosityCutoff()  # the stderr sink's, when it is the only one
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)
    vtkOutputWindow.SetInstance(vtkStringOutputWindow())
    vtkObject.GlobalWarningDisplayOff()
    logging.disable(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logging.disable(logging.NOTSET)
        vtkLogger.SetStderrVerbosity(verbosity)
        vtkObject.SetGlobalWarningDisplay(display)
        vtkOutputWindow.SetInstance(previous)


def _area(mesh) -> float:
    """Total triangle area of ``mesh`` (world units squared)."""
    v = mesh.vertices[mesh.triangles]
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1).sum()
    return float(area) if np.isfinite(area) else 0.0


def _read(path: Path) -> dict:
    kind = "JSON" if path.suffix.lower() == ".json" else "TOML"
    if not path.exists():
        raise SceneError(f"scene file {path} not found")
    if not path.is_file():
        raise SceneError(f"scene file {path} is not a regular file")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise SceneError(f"scene file {path} is {path.stat().st_size:,} bytes; at most {MAX_FILE_BYTES:,} are read")
    text = path.read_bytes()[:MAX_FILE_BYTES + 1]
    try:
        if kind == "JSON":
            doc = json.loads(text)
        else:
            import tomllib

            doc = tomllib.loads(text.decode("utf-8"))
    except RecursionError:
        raise SceneError(f"{path}: not valid {kind}: nested too deeply") from None
    except (ValueError, UnicodeDecodeError) as exc:  # tomllib.TOMLDecodeError and JSONDecodeError are ValueErrors
        raise SceneError(f"{path}: not valid {kind}: {exc}") from None
    if not isinstance(doc, dict):
        raise SceneError(f"{path}: the top level must be a table (a JSON object), got {_shown(doc)}")
    return doc


def scene_file_keys() -> dict:
    """Every top-level key of a scene file: ``{key: (type hint, required)}``."""
    scene = dataclass_keys(Scene)
    return {**dataclass_keys(SceneFileKeys), **{key: (scene[field][0], False) for key, field in SCENE_KEYS.items()}}


def load_scene_file(path, size=None) -> SceneFile:
    """Read a TOML or JSON scene file into a volume and a :class:`~volrend.scene.Scene`.

    Parameters
    ----------
    path : str or Path
    size : (width, height) or None
        Overrides the file's ``size`` (pixels).

    Returns
    -------
    SceneFile

    Raises
    ------
    SceneError
        Any unknown key, wrong type or invalid value, named with the file and its key
        path (``meshes[2].color``); unreadable volumes, presets, images or meshes.
    """
    from .registry import load_volume

    path = Path(path)
    check = _Checker(path)
    doc = _read(path)
    top = check.table(doc, scene_file_keys(), "", later=("sampling", "polygons", "shading", "roi", "clip"))
    try:
        volume, _ = load_volume(path.parent / top["volume"])
    except VolrendError as exc:
        check.fail("volume", str(exc))
    try:
        preset = _scene_preset(top.get("preset"), path, volume)
    except VolrendError as exc:
        check.fail("preset", str(exc))
    try:
        classification = preset.classification_for(top.get("level"), top.get("width"))
    except VolrendError as exc:
        check.fail("level" if "level" in top else "width", str(exc))
    offset = np.asarray(volume.center, dtype=np.float64) if top.get("relative_to_center", False) else np.zeros(3)

    camera_keys = check.table(top.get("camera") or {}, parameter_keys(orbit_camera, exclude=("volume",)), "camera")
    try:
        camera = orbit_camera(volume, **camera_keys)
    except SceneError as exc:
        check.fail("camera", str(exc))

    sampling = check.value(doc.get("sampling", {}), Sampling, "sampling")
    polygon_rendering = check.value(doc.get("polygons", {}), PolygonRendering, "polygons")
    shading_keys = check.table(doc.get("shading", {}), dataclass_keys(Shading, exclude=("lights",)), "shading")
    try:
        shading = replace(preset.shading, **shading_keys)
    except SceneError as exc:
        check.fail("shading", str(exc))
    if top.get("lights") is not None:
        lights = tuple(check.value(spec, Light, f"lights[{i}]") for i, spec in enumerate(top["lights"]))
        shading = replace(shading, lights=lights)

    roi = None
    if doc.get("roi") is not None:
        keys = check.table(doc["roi"], dataclass_keys(RegionOfInterest), "roi")
        keys["box_min"] = tuple(np.add(keys["box_min"], offset))
        keys["box_max"] = tuple(np.add(keys["box_max"], offset))
        roi = check.build(RegionOfInterest, keys, "roi")

    clip = None
    if doc.get("clip") is not None:
        keys = check.table(doc["clip"], dataclass_keys(ClipPlane), "clip")
        keys["point"] = tuple(np.add(keys["point"], offset))
        clip = check.build(ClipPlane, keys, "clip")

    meshes = tuple(check.mesh(spec, i, offset) for i, spec in enumerate(top.get("meshes") or ()))
    image_size = top.get("size", (512, 512)) if size is None else tuple(size)
    scene = check.build(Scene, {"classification": classification, "camera": camera, "shading": shading,
                                "image_size": image_size, "sampling": sampling,
                                "background": top.get("background", (0.0, 0.0, 0.0)), "roi": roi,
                                "polygons": meshes, "polygon_rendering": polygon_rendering,
                                "blend": top.get("blend", preset.blend), "slab": top.get("slab"), "clip": clip,
                                "attenuation": top.get("attenuation", 0.05)}, "")
    return SceneFile(path, volume, scene, preset)


def _scene_preset(value, path: Path, volume):
    """The scene file's ``preset``: a registered name, or a preset file relative to the scene file.

    Without the key, the default preset for the volume's modality (``ct-skin-bone`` when
    the volume states none).
    """
    from .preset_files import load_preset_file
    from .registry import default_preset_for, get_preset

    if value is None:
        return default_preset_for(volume.modality) or get_preset("ct-skin-bone")
    if value.lower().endswith(PRESET_FILE_SUFFIXES):
        preset_file = path.parent / value
        if not preset_file.is_file():
            raise SceneError(f"preset file {preset_file} not found (or not a regular file)")
        return load_preset_file(preset_file)
    return get_preset(value)
