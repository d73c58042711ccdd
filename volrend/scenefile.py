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
    color = [0.6, 0.2, 0.8]
    opacity = 0.7

Every table accepts only its documented keys — the fields of the dataclass it builds
(``[sampling]``: :class:`~volrend.scene.Sampling`, ``[shading]``, ``[[lights]]``,
``[roi]``, ``[clip]``: :class:`~volrend.scene.ClipPlane`, ``[polygons]``) or the parameters of :func:`~volrend.camera.orbit_camera` for
``[camera]`` — and an unknown key is a :class:`~volrend.errors.SceneError` naming the
key, the table and the file.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .camera import orbit_camera
from .errors import SceneError
from .scene import ClipPlane, Light, PolygonRendering, RegionOfInterest, Sampling, Scene, Shading

def _field_names(cls, exclude=()) -> frozenset:
    """The keys a table for dataclass ``cls`` accepts: its fields (less ``exclude`` and
    internal ones), so the file format follows the dataclasses."""
    return frozenset(f.name for f in dataclasses.fields(cls) if f.name not in exclude and f.name != "digest")


def _parameter_names(function, exclude=()) -> frozenset:
    """The keyword parameters of ``function`` (less ``exclude``)."""
    return frozenset(p for p in inspect.signature(function).parameters if p not in exclude)


TOP = {"volume", "preset", "size", "background", "relative_to_center", "level", "width", "camera", "sampling",
       "polygons", "lights", "shading", "roi", "meshes", "blend", "slab",
       "clip"}
CAMERA = _parameter_names(orbit_camera, exclude=("volume",))
SAMPLING = _field_names(Sampling)
POLYGONS = _field_names(PolygonRendering)
LIGHT = _field_names(Light)
TEXTURE = {"kind", "cells", "size", "line_width", "background", "line", "image"}
SHADING = _field_names(Shading, exclude=("lights",))  # lights have tables of their own ([[lights]])
ROI = _field_names(RegionOfInterest)
CLIP = _field_names(ClipPlane)
MESH_COMMON = {"shape", "color", "opacity", "name"}
MESH = {"sphere": {"center", "radius", "resolution"},
        "cylinder": {"start", "end", "radius", "resolution", "capped"},
        "plane": {"center", "normal", "size", "resolution", "texture", "repeat"},
        "box": {"min", "max"},
        "file": {"path", "translate", "scale"}}
MESH_TEXTURES = ("checker", "grid")


@dataclass
class SceneFile:
    """A loaded scene file: the volume, the scene, and where it came from."""

    path: Path
    volume: object
    scene: object
    preset: object


def _check(table, allowed, where, path):
    if not isinstance(table, dict):
        raise SceneError(f"{path}: {where} must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise SceneError(f"{path}: unknown key {unknown[0]!r} in {where}; valid: {', '.join(sorted(allowed))}")


def _vec(value, name, where, path, n=3):
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise SceneError(f"{path}: {where} {name} must be {n} numbers, got {value!r}")
    return arr


def _read(path: Path) -> dict:
    if not path.is_file():
        raise SceneError(f"scene file {path} not found")
    text = path.read_bytes()
    try:
        if path.suffix.lower() == ".json":
            return json.loads(text)
        import tomllib

        return tomllib.loads(text.decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:  # tomllib.TOMLDecodeError and JSONDecodeError are ValueErrors
        raise SceneError(f"{path}: not valid {'JSON' if path.suffix.lower() == '.json' else 'TOML'}: {exc}") from None


def _texture(spec, where, path):
    from . import polygons as P
    from .scene import ProjectedTexture

    _check(spec, TEXTURE, where, path)
    kind = spec.get("kind", "grid")
    if kind == "grid":
        img = P.grid_texture(256, cells=int(spec.get("cells", 8)), line_width=float(spec.get("line_width", 0.12)),
                             background=float(spec.get("background", 1.0)), line=float(spec.get("line", 0.25)))
    elif kind == "image":
        if "image" not in spec:
            raise SceneError(f"{path}: {where} of kind 'image' needs image = PATH")
        img = _load_image(path.parent / spec["image"], where, path)
    else:
        raise SceneError(f"{path}: {where} kind must be 'grid' or 'image', got {kind!r}")
    return ProjectedTexture(img, size=float(spec.get("size", 20.0)))


def _load_image(file, where, path):
    from PIL import Image

    if not Path(file).is_file():
        raise SceneError(f"{path}: {where} image {file} not found")
    return np.asarray(Image.open(file).convert("RGB"), dtype=np.float32) / 255.0


def _mesh(spec, index, offset, path):
    from . import polygons as P

    where = f"meshes[{index}]"
    shape = spec.get("shape") if isinstance(spec, dict) else None
    if shape not in MESH:
        raise SceneError(f"{path}: {where} shape must be one of {', '.join(MESH)}, got {shape!r}")
    _check(spec, MESH_COMMON | MESH[shape], f"{where} ({shape})", path)
    common = {"color": spec.get("color", (1.0, 1.0, 1.0)), "opacity": float(spec.get("opacity", 1.0)),
              "name": str(spec.get("name", f"{shape}{index}"))}
    pt = lambda key: _vec(spec[key], key, where, path) + offset  # noqa: E731
    try:
        if shape == "sphere":
            return P.sphere(pt("center"), float(spec["radius"]), resolution=int(spec.get("resolution", 32)), **common)
        if shape == "cylinder":
            return P.cylinder(pt("start"), pt("end"), float(spec["radius"]), resolution=int(spec.get("resolution", 32)),
                              capped=bool(spec.get("capped", True)), **common)
        if shape == "plane":
            tex = None
            if "texture" in spec:
                if spec["texture"] not in MESH_TEXTURES:
                    tex = _load_image(path.parent / spec["texture"], where, path)
                elif spec["texture"] == "checker":
                    tex = P.checker_texture(64, cells=8)
                else:
                    tex = P.grid_texture(128, cells=8)
            size = spec["size"]
            return P.plane(pt("center"), _vec(spec.get("normal", (0, 0, 1)), "normal", where, path), size,
                           texture=tex, repeat=float(spec.get("repeat", 1.0)),
                           resolution=int(spec.get("resolution", 1)), **common)
        if shape == "box":
            return P.box(pt("min"), pt("max"), **common)
        mesh = P.read_mesh(path.parent / spec["path"], color=common["color"], opacity=common["opacity"],
                           name=common["name"])
        verts = mesh.vertices * float(spec.get("scale", 1.0))
        verts = verts + (_vec(spec["translate"], "translate", where, path) if "translate" in spec else 0.0) + offset
        return replace(mesh, vertices=verts, digest="")
    except KeyError as exc:
        raise SceneError(f"{path}: {where} ({shape}) needs {exc.args[0]!r}") from None


def load_scene_file(path, size=None) -> SceneFile:
    """Read a TOML or JSON scene file into a volume and a :class:`~volrend.scene.Scene`.

    Parameters
    ----------
    path : str or Path
    size : (width, height) or None
        Overrides the file's ``size``.

    Returns
    -------
    SceneFile

    Raises
    ------
    SceneError
        Unknown keys (named with their table and the file), missing or invalid values,
        unreadable volumes or meshes.
    """
    from .registry import load_volume

    path = Path(path)
    doc = _read(path)
    _check(doc, TOP, "the top level", path)
    if "volume" not in doc:
        raise SceneError(f"{path}: needs volume = PATH (relative to the scene file)")
    vpath = path.parent / doc["volume"]
    volume, _ = load_volume(vpath)
    preset = _scene_preset(doc.get("preset"), path, volume)
    classification = preset.classification_for(doc.get("level"), doc.get("width"))
    offset = volume.center if doc.get("relative_to_center", False) else np.zeros(3)

    cam_spec = doc.get("camera", {})
    _check(cam_spec, CAMERA, "[camera]", path)
    cam_kw = {k: cam_spec[k] for k in ("azimuth", "elevation", "zoom", "perspective", "view_angle") if k in cam_spec}
    for k in ("view_direction", "view_up"):
        if k in cam_spec:
            cam_kw[k] = tuple(_vec(cam_spec[k], k, "[camera]", path))
    camera = orbit_camera(volume, **cam_kw)

    smp = doc.get("sampling", {})
    _check(smp, SAMPLING, "[sampling]", path)
    sampling = Sampling(**smp)
    pol = doc.get("polygons", {})
    _check(pol, POLYGONS, "[polygons]", path)
    prend = PolygonRendering(**pol)

    sh_spec = doc.get("shading", {})
    _check(sh_spec, SHADING, "[shading]", path)
    shading = replace(preset.shading, **{k: (tuple(v) if isinstance(v, list) else v) for k, v in sh_spec.items()})
    lights_spec = doc.get("lights")
    if lights_spec is not None:
        if not isinstance(lights_spec, list):
            raise SceneError(f"{path}: lights must be an array of tables ([[lights]])")
        lights = []
        for i, ls in enumerate(lights_spec):
            _check(ls, LIGHT, f"lights[{i}]", path)
            kw = {k: v for k, v in ls.items() if k != "texture"}
            if "texture" in ls:
                kw["texture"] = _texture(ls["texture"], f"lights[{i}].texture", path)
            lights.append(Light(**kw))
        shading = replace(shading, lights=tuple(lights))

    roi = None
    if "roi" in doc:
        _check(doc["roi"], ROI, "[roi]", path)
        r = dict(doc["roi"])
        for k in ("box_min", "box_max"):
            if k not in r:
                raise SceneError(f"{path}: [roi] needs {k}")
            r[k] = tuple(_vec(r[k], k, "[roi]", path) + offset)
        roi = RegionOfInterest(**r)

    clip = None
    if "clip" in doc:
        _check(doc["clip"], CLIP, "[clip]", path)
        c = dict(doc["clip"])
        for k in ("point", "normal"):
            if k not in c:
                raise SceneError(f"{path}: [clip] needs {k}")
            c[k] = tuple(_vec(c[k], k, "[clip]", path))
        c["point"] = tuple(np.asarray(c["point"]) + offset)
        clip = ClipPlane(**c)

    meshes_spec = doc.get("meshes", [])
    if not isinstance(meshes_spec, list):
        raise SceneError(f"{path}: meshes must be an array of tables ([[meshes]])")
    meshes = tuple(_mesh(m, i, offset, path) for i, m in enumerate(meshes_spec))
    image_size = tuple(size) if size is not None else tuple(doc.get("size", (512, 512)))
    scene = Scene(classification, camera, shading=shading, image_size=image_size, sampling=sampling,
                  background=doc.get("background", (0.0, 0.0, 0.0)), roi=roi, polygons=meshes,
                  polygon_rendering=prend, blend=doc.get("blend", preset.blend), slab=doc.get("slab"), clip=clip)
    return SceneFile(path, volume, scene, preset)


PRESET_FILE_SUFFIXES = (".toml", ".json", ".vp")


def _scene_preset(value, path: Path, volume):
    """The scene file's ``preset``: a registered name, or a preset file relative to the scene file.

    Without the key, the default preset for the volume's modality (``ct-skin-bone`` when
    the volume states none).
    """
    from .registry import default_preset_for, get_preset
    from .preset_files import load_preset_file

    if value is None:
        return default_preset_for(volume.modality) or get_preset("ct-skin-bone")
    if not isinstance(value, str):
        raise SceneError(f"{path}: preset must be a preset name or a preset file path, got {value!r}")
    if value.lower().endswith(PRESET_FILE_SUFFIXES):
        return load_preset_file(path.parent / value)
    return get_preset(value)
