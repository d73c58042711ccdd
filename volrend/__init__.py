"""volrend: volume rendering of CT, MR and electron-density data after Levoy (1989).

The user-facing names live here::

    import volrend
    vol = volrend.data.load_ct_head()
    preset = volrend.get_preset("ct-skin-bone")
    scene = volrend.Scene(preset.classification_for(level=0, width=1400), volrend.orbit_camera(vol, azimuth=30),
                          shading=preset.shading)
    img = volrend.Renderer(vol).render(scene)       # img.rgba, img.depth, img.counts, img.stats

Importing the package is cheap: the names are loaded on first use (numba, the
kernels and VTK are not imported until something renders or reads a file).
"""

from __future__ import annotations

import importlib

__version__ = "0.2.0"

_EXPORTS = {
    "Renderer": "volrend.renderer", "PreparedFrame": "volrend.renderer",
    "Image": "volrend.image", "RenderStats": "volrend.image",
    "Volume": "volrend.volume",
    "Scene": "volrend.scene", "Sampling": "volrend.scene", "Shading": "volrend.scene", "Light": "volrend.scene",
    "RegionBoundaries": "volrend.scene", "Tissue": "volrend.scene", "IsovalueContours": "volrend.scene",
    "Isosurface": "volrend.scene", "RegionOfInterest": "volrend.scene", "ClipPlane": "volrend.scene", "Mesh": "volrend.scene",
    "PolygonRendering": "volrend.scene", "ProjectedTexture": "volrend.scene",
    "Camera": "volrend.camera", "orbit_camera": "volrend.camera",
    "AdaptiveSampler": "volrend.adaptive", "RefinementStep": "volrend.adaptive", "progressive": "volrend.adaptive",
    "render_adaptive": "volrend.adaptive", "default_schedule": "volrend.adaptive",
    "load_volume": "volrend.registry", "get_preset": "volrend.registry", "available_presets": "volrend.registry",
    "available_readers": "volrend.registry", "Preset": "volrend.registry",
    "load_scene_file": "volrend.scenefile",
    "VolrendError": "volrend.errors", "VolumeError": "volrend.errors", "SceneError": "volrend.errors",
    "ReaderError": "volrend.errors", "PresetError": "volrend.errors",
}
_MODULES = ("data", "polygons", "output")

__all__ = sorted(_EXPORTS) + list(_MODULES) + ["__version__"]


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
    elif name in _MODULES:
        value = importlib.import_module(f"volrend.{name}")
    else:
        raise AttributeError(f"module 'volrend' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return __all__
