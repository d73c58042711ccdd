"""Shading stages (eq. 2.1; eq. 5.5 with light buffers): the lights' world directions,
light-strength buffers (§5.3.1), the surface attributes of the visible voxels, and the
shaded, padded color volume the rays composite.

The color volume depends on the camera only through specular highlights and head
lights: the ``lighting`` stage is keyed by the directions' values, so a camera move
with fixed lights and no specular leaves the colors alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels.support import copy_rows_kernel, gather_surface_kernel, volume_normal_codes_kernel
from .._kernels.voxel import (lighting_table_kernel, normal_codes_kernel, shade_kernel, shade_shadow_kernel,
                              shade_table_kernel, shade_table_one_color_kernel, shade_table_shadow_kernel,
                              surface_attributes_kernel)
from ..padding import border_pairs, pad_edges, padded_shape
from ..planner import Stage
from .classification import grown
from .volume import working_volume

NORMAL_TABLE_RES = 256  # octahedral normal map: 65,536 directions, about 0.4° apart


class ValueKeyed:
    """Equality and hashing by the ``key`` attribute: the result of a ``keyed_by_value``
    stage, whose dependents key on what it holds rather than on what it was computed from."""

    def __eq__(self, other):
        return type(other) is type(self) and other.key == self.key

    def __hash__(self):
        return hash(self.key)


@dataclass(frozen=True, eq=False)
class LightDirections(ValueKeyed):
    """World directions toward each light and the halfway vectors (eq. 2.1).

    Attributes
    ----------
    directions, halfways : (S, 3) float64
    key : tuple
        The values the colors depend on: directions, and halfways only with specular
        highlights (rounded to 1e-12).  Equality and hashing go by it.
    """

    directions: np.ndarray
    halfways: np.ndarray
    key: tuple


def _lighting(context):
    scene = context.scene
    sh = scene.shading
    dirs = np.array([l.world_direction(scene.camera) for l in sh.lights], dtype=np.float64).reshape(-1, 3)
    fwd, _, _ = scene.camera.basis()
    halfways = dirs + (-fwd)[None, :]
    norms = np.linalg.norm(halfways, axis=1, keepdims=True)
    halfways = np.where(norms > 0, halfways / np.where(norms > 0, norms, 1), 0.0)
    view_key = tuple(np.round(halfways, 12).ravel()) if sh.lights and sh.specular > 0 else None
    return LightDirections(dirs, halfways, (tuple(np.round(dirs, 12).ravel()), view_key))


@dataclass(frozen=True, eq=False)
class ShadowLights(ValueKeyed):
    """The lights that need a light-strength buffer (shadows or a projected texture).

    Attributes
    ----------
    indices : tuple of int
        Their positions in ``Shading.lights``.
    directions : (B, 3) float64
        Their world directions.
    key : tuple
        (index, rounded direction, shadows, bias, texture) per such light; equality
        and hashing go by it, so another light's move leaves the buffers alone.
    """

    indices: tuple
    directions: np.ndarray
    key: tuple


def _shadow_lights(context):
    scene = context.scene
    lights = scene.shading.lights
    indices = tuple(s for s, l in enumerate(lights) if l.light_buffer)
    dirs = np.array([lights[s].world_direction(scene.camera) for s in indices], dtype=np.float64).reshape(-1, 3)
    key = tuple((s, tuple(np.round(d, 12)), lights[s].shadows, lights[s].shadow_bias, lights[s].texture)
                for s, d in zip(indices, dirs))
    return ShadowLights(indices, dirs, key)


@dataclass(frozen=True, eq=False)
class LightStrengths:
    """Light-strength buffers (eq. 5.4) and β where shading needs it.

    Attributes
    ----------
    buffers : (B, nz, ny, nx) float32
        One per buffered light.
    index : (S,) int64
        Buffer of each light, -1 for none.
    shift : (S, 3) float64
        Shadow-bias offsets, index units.
    visible, cap, polygons : (m, S) float32 or None
        Strengths (1 for lights without a buffer) at the visible voxels, the ROI cap
        zone and the scan-converted polygon voxels.
    """

    buffers: np.ndarray
    index: np.ndarray
    shift: np.ndarray
    visible: np.ndarray
    cap: np.ndarray | None
    polygons: np.ndarray | None


def scan_grid(context):
    """The scan-converted polygons (§5.2.2), or None."""
    matte = context.inputs.get("matte")
    return None if matte is None else matte.grid


def _light_buffer(context):
    from .. import shadows
    from .polygons import render_opacity

    scene = context.scene
    volume = working_volume(context)
    reference = context.settings["reference_spacing"]
    lights = scene.shading.lights
    shadow_lights = context["shadow_lights"]
    count = len(lights)
    alpha = render_opacity(context)[1:-1, 1:-1, 1:-1]
    buffers = np.empty((len(shadow_lights.indices),) + volume.shape, dtype=np.float32)
    index = np.full(count, -1, dtype=np.int64)
    shift = np.zeros((count, 3), dtype=np.float64)
    for b, (s, direction) in enumerate(zip(shadow_lights.indices, shadow_lights.directions)):
        light = lights[s]
        buffers[b] = shadows.light_buffer(volume, alpha, direction, reference, attenuate=light.shadows,
                                          texture=light.texture)  # eq. 5.4
        index[s] = b
        shift[s] = shadows.bias_shift(volume, direction, light.shadow_bias, reference)

    def at(voxels):
        out = np.ones((voxels.shape[0], count), dtype=np.float32)
        for b, s in enumerate(shadow_lights.indices):
            out[:, s] = shadows.strengths_at(buffers[b], voxels, shift[s])
        return out

    cap = context.inputs.get("roi_cap")
    grid = scan_grid(context)
    return LightStrengths(buffers, index, shift, at(context["visible_voxels"].flat),
                          at(cap.flat) if cap is not None else None, at(grid.idx) if grid is not None else None)


def _normal_codes(context):
    grad = context["gradient"].vectors
    codes = np.empty(grad.shape[:3], dtype=np.uint32)
    volume_normal_codes_kernel(grad, NORMAL_TABLE_RES, codes)
    return codes


@dataclass(frozen=True, eq=False)
class SurfaceAttributes:
    """What shading needs at each visible voxel.

    Attributes
    ----------
    normals : (m, 3) float32 or None
        Unit gradient directions (exact normals only).
    base : (m, nc) float32
        Base (tissue) colors.
    codes : (m,) uint32 or None
        Octahedral normal codes (quantized normals only).
    border : (dst, src) int64 arrays
        Padding cells whose source voxel is shaded, copied after each shading pass.
    uniform : (1, 3) float32 or None
        The one tissue color of every voxel when there is only one (ct-bone).
    """

    normals: np.ndarray | None
    base: np.ndarray
    codes: np.ndarray | None
    border: tuple
    uniform: np.ndarray | None


def _surface(context):
    volume = working_volume(context)
    visible = context["visible_voxels"]
    colors = context["color_table"]
    clut = colors.table
    nc = clut.shape[1]
    ws = context.workspace
    base = grown(ws, "base", visible.flat.size, np.float32, nc)
    normals = codes = None
    if context.scene.shading.quantized_normals:
        # normal codes are data-only: one pass per volume, then a gather per window
        codes = grown(ws, "codes", visible.flat.size, np.uint32)
        gather_surface_kernel(volume.data, context["normal_codes"], visible.flat, clut, colors.value_origin,
                              colors.value_scale, codes, base)
    else:
        normals = np.empty((visible.flat.size, 3), dtype=np.float32)
        surface_attributes_kernel(volume.data, context["gradient"].vectors, visible.flat, clut, colors.value_origin,
                                  colors.value_scale, normals, base)
    dst, src, plain = border_pairs(volume.shape)
    keep = visible.mask.reshape(-1)[plain] != 0
    # one tissue color throughout (ct-bone): shading needs no per-voxel color
    uniform = clut[:1].copy() if nc == 3 and np.all(clut == clut[0]) else None
    return SurfaceAttributes(normals, base, codes, (dst[keep], src[keep]), uniform)


def lighting_tables(shading, light_dirs, light_colors, halfways, nc, strengths):
    """Octahedral lighting tables (eq. 2.1 per normal direction): summed over lights, or
    one per light when light buffers weigh each light separately (eq. 5.3)."""
    n = shading.specular_power
    n_int = int(n) if float(n).is_integer() and n <= 1024 else 0
    rows = NORMAL_TABLE_RES ** 2 + 1
    if strengths is None and nc == 3 and len(light_colors) and np.all(light_colors == light_colors[0]):
        # one light color: a (d, s) pair per normal, scaled by the color per voxel
        # (shade_table_one_color_kernel: the table stays in cache)
        table_d = np.empty((rows, 1), dtype=np.float32)
        table_s = np.empty_like(table_d)
        lighting_table_kernel(NORMAL_TABLE_RES, light_dirs, np.ones_like(light_colors), halfways, shading.diffuse,
                              shading.specular, n, n_int, table_d, table_s)
        return (np.ascontiguousarray(np.concatenate([table_d, table_s], axis=1)), light_colors[0].copy())
    if strengths is None:
        table_d = np.empty((rows, nc), dtype=np.float32)
        table_s = np.empty_like(table_d)
        lighting_table_kernel(NORMAL_TABLE_RES, light_dirs, light_colors, halfways, shading.diffuse, shading.specular,
                              n, n_int, table_d, table_s)
        return table_d, table_s
    count = light_dirs.shape[0]
    table_d = np.empty((count, rows, nc), dtype=np.float32)
    table_s = np.empty_like(table_d)
    for s in range(count):  # eq. 5.3: each light's term separately
        lighting_table_kernel(NORMAL_TABLE_RES, light_dirs[s:s + 1], light_colors[s:s + 1], halfways[s:s + 1],
                              shading.diffuse, shading.specular, n, n_int, table_d[s], table_s[s])
    return table_d, table_s


def shade_voxels(shading, light_dirs, light_colors, halfways, normals, base, codes, idx_padded, beta, tables, out,
                 uniform=None):
    """Shade listed voxels into ``out`` (eq. 2.1; eq. 5.5 when ``beta`` is given).

    Parameters
    ----------
    normals : (m, 3) float32 or None
        Exact normals (``tables`` None), else ``codes`` (m,) uint32 index ``tables``.
    base : (m, nc) float32
    idx_padded : (m,) int64
        Rows of ``out`` (flat, padded volume).
    beta : (m, S) float32 or None
        Light strengths.
    out : (..., nc) float32
    uniform : (1, 3) float32 or None
        The one tissue color of every listed voxel (``base`` then holds that color in
        every row).
    """
    n = shading.specular_power
    n_int = int(n) if float(n).is_integer() and n <= 1024 else 0
    nc = base.shape[1]
    if tables is not None:
        ambient = shading.ambient * np.asarray(shading.ambient_color[:nc], dtype=np.float64)
        if beta is None and tables[0].shape[1] == 2 and nc == 3:  # one light color: (d, s) rows
            shade_table_one_color_kernel(codes, base if uniform is None else uniform, idx_padded, ambient,
                                         tables[1], tables[0], out)
        elif beta is None:
            shade_table_kernel(codes, base, idx_padded, ambient, tables[0], tables[1], out)
        else:
            shade_table_shadow_kernel(codes, base, idx_padded, ambient, tables[0], tables[1], beta, out)
    elif beta is None:
        shade_kernel(normals, base, idx_padded, light_dirs, light_colors, halfways,
                     np.asarray(shading.ambient_color, dtype=np.float64), shading.ambient, shading.diffuse,
                     shading.specular, n, n_int, out)
    else:
        shade_shadow_kernel(normals, base, idx_padded, light_dirs, light_colors, halfways,
                            np.asarray(shading.ambient_color, dtype=np.float64), shading.ambient, shading.diffuse,
                            shading.specular, n, n_int, beta, out)


def _color(context):
    from .. import polygons as polygon_module

    scene = context.scene
    sh = scene.shading
    volume = working_volume(context)
    nc = context["channels"]
    shape = padded_shape(volume.shape) + (nc,)
    color = context.workspace.get("color")
    if color is None or color.shape != shape:
        color = context.workspace["color"] = np.zeros(shape, dtype=np.float32)
    surface = context["surface"]
    lighting = context["lighting"]
    strengths = context.inputs.get("light_buffer")
    cap = context.inputs.get("roi_cap")
    clip_cap = context.inputs.get("clip_cap")
    light_dirs, halfways = lighting.directions, lighting.halfways
    light_colors = np.array(sh.light_colors, dtype=np.float64).reshape(-1, 3)
    tables = lighting_tables(sh, light_dirs, light_colors, halfways, nc, strengths) if sh.quantized_normals else None
    shade_voxels(sh, light_dirs, light_colors, halfways, surface.normals, surface.base, surface.codes,
                 context["visible_voxels"].padded, strengths.visible if strengths is not None else None, tables,
                 color, surface.uniform)  # eq. 2.1 (eq. 5.5 with light buffers), per voxel or normal
    if cap is not None:
        shade_voxels(sh, light_dirs, light_colors, halfways, cap.normals, cap.base, cap.codes, cap.padded,
                     strengths.cap if strengths is not None else None, tables, color)
    if clip_cap is not None:  # the clip plane's cap (unshadowed: light strength 1)
        beta = None if strengths is None else np.ones((clip_cap.flat.size, strengths.visible.shape[1]), np.float32)
        shade_voxels(sh, light_dirs, light_colors, halfways, clip_cap.normals, clip_cap.base, clip_cap.codes,
                     clip_cap.padded, beta, tables, color)
    if cap is not None or clip_cap is not None:
        pad_edges(color)
    else:
        copy_rows_kernel(color.reshape(-1, nc), surface.border[0], surface.border[1])  # the padding, where read
    matte = context.inputs.get("matte")
    grid = scan_grid(context)
    if grid is not None and grid.idx.size:
        # shade the scan-converted polygons, then matte them with the volume (§5.2.2)
        m = grid.idx.size
        pcolor = np.empty((m, 1, 1, nc), dtype=np.float32)
        gcodes = None
        if sh.quantized_normals:
            gcodes = np.empty(m, dtype=np.uint32)
            normal_codes_kernel(grid.normals, NORMAL_TABLE_RES, gcodes)
        shade_voxels(sh, light_dirs, light_colors, halfways, grid.normals, grid.base[:, :nc], gcodes,
                     np.arange(m, dtype=np.int64), strengths.polygons if strengths is not None else None, tables,
                     pcolor)
        in_volume = np.zeros(int(np.prod(volume.shape)), dtype=np.uint8)
        in_volume[context["visible_voxels"].flat] = 1
        polygon_module.matte_colors(matte.volume_alpha, grid, in_volume[grid.idx], pcolor.reshape(m, nc),
                                    scene.polygon_rendering.matte == "over", color)
    return color


@dataclass(frozen=True, eq=False)
class DepthCue:
    """Eq. 2.1's depth cue for the ray caster: (k1, k2, nearest, farthest perpendicular
    distance of the volume box), (4,) float64."""

    parameters: np.ndarray


NO_DEPTH_CUE = DepthCue(np.array([1.0, 0.0, 0.0, 1.0], dtype=np.float64))


def _depth_cue(context):
    from .pyramid import box_depths

    k1, k2 = context.scene.shading.depth_cue
    d = box_depths(working_volume(context), context.scene.camera)
    return DepthCue(np.array([k1, k2, d.min(), d.max()], dtype=np.float64))


def _specular(context):
    return context["lighting"].halfways


def _has_specular(scene) -> bool:
    return bool(scene.shading.lights) and scene.shading.specular > 0


STAGES = (
    Stage("lighting", _lighting, fields=("shading.lights", "shading.specular", "camera"), keyed_by_value=True,
          description="lights' world directions and halfway vectors"),
    Stage("shadow_lights", _shadow_lights, fields=("shading.lights", "camera"), keyed_by_value=True,
          when=lambda scene: any(l.light_buffer for l in scene.shading.lights),
          description="the lights with light-strength buffers"),
    Stage("light_buffer", _light_buffer,
          inputs=("supersample", "shadow_lights", "opacity", "opacity_blur", "roi", "clip", "matte",
                  "visible_voxels", "roi_cap"),
          when=lambda scene: any(l.light_buffer for l in scene.shading.lights),
          description="light-strength buffers (§5.3.1, eq. 5.4)"),
    Stage("normal_codes", _normal_codes, inputs=("gradient",), when=lambda scene: scene.shading.quantized_normals,
          description="octahedral normal code per voxel (data only)"),
    Stage("surface", _surface, fields=("shading.quantized_normals",),
          inputs=("supersample", "gradient", "visible_voxels", "color_table", "normal_codes"),
          description="normals and base colors of the visible voxels"),
    Stage("color", _color,
          fields=("shading.ambient", "shading.diffuse", "shading.specular", "shading.specular_power",
                  "shading.ambient_color", "shading.light_colors", "shading.quantized_normals",
                  "polygon_rendering.matte"),
          inputs=("supersample", "channels", "surface", "visible_voxels", "lighting", "light_buffer", "roi_cap",
                  "clip_cap", "matte"),
          description="shaded colors, padded (eq. 2.1)"),
    Stage("specular", _specular, fields=("shading.specular",), inputs=("color", "lighting"), when=_has_specular,
          description="highlights: part of color, listed to show when they follow the camera"),
    Stage("depth_cue", _depth_cue, fields=("shading.depth_cue", "camera"), inputs=("supersample",),
          when=lambda scene: tuple(scene.shading.depth_cue) != (1.0, 0.0),
          description="eq. 2.1's depth cue, applied per sample by the ray caster"),
)
