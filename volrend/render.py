"""The renderer: a planner over cached stages, and the ray-casting front end.

Stages (thesis §2.4)::

    supersample ─► gradient ─► opacity_lut ─► opacity ─► opacity_blur ─► roi ─► pyramid ─► ray_bounds ─┐
                       │                                     └─► visible_voxels ─► surface ─► color ─┴─► rays

``supersample`` (finer slices, ``Sampling.supersample_z``) and ``opacity_blur``
(``Sampling.opacity_blur``) are the image-quality pre-stages of §2.5, skipped by
default; ``roi`` scales opacities in a box (skipped without one); ``color`` depends on
the camera only through specular highlights and head lights
(``Shading.view_dependent``).  ``specular`` and ``depth_cue`` are reported too:
the first is part of ``color``, the second is applied per sample by the ray caster.

Each stage is keyed by exactly the parameters it depends on.  A stage whose key did
not change is reused; one the scene does not call for is skipped and not allocated.
``Image.stats["stages"]`` records, per stage, ``"computed"``, ``"reused"`` or
``"skipped"``; ``Renderer.counters`` counts computations over the renderer's life.
"""

from __future__ import annotations

import functools
import sys
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from . import classify
from ._kernels.pyramid import (boundary_cells_kernel, coarsen_kernel, level0_kernel, level0_rows_kernel,
                               project_cells_kernel, rasterize_bounds_kernel, to_bricks_kernel)
from ._kernels.raycast import cast_rays_kernel
from ._kernels.support import (column_sums_kernel, compact_kernel, copy_rows_kernel, gather_surface_kernel,
                               lut2d_lookup_padded_kernel, support_mask_separable_kernel,
                               volume_normal_codes_kernel)
from ._kernels.roi import cap_zone_kernel, roi_scale_kernel, roi_scale_list_kernel
from ._kernels.voxel import (gradient_kernel, gradient_magnitude_kernel, lighting_table_kernel,
                             normal_codes_kernel, shade_kernel, shade_shadow_kernel, shade_table_kernel,
                             shade_table_one_color_kernel, shade_table_shadow_kernel, support_mask_kernel,
                             surface_attributes_kernel)
from .errors import SceneError
from .scene import Scene
from .volume import Volume

BLOCK = 32  # rays per work item of the ray kernels, at the least (sparse batches) ...
WORK_ITEM = 2048  # ... and at most: 32 of the 8x8 tiles, a quarter of a 512-pixel tile row


def work_block(n: int) -> int:
    """Rays per work item for a batch of ``n`` rays: about ``n / 64`` items (enough for the
    threads to even out), between :data:`BLOCK` and :data:`WORK_ITEM` rays each.  CT head
    bone 512², rays side by side: items of 2048 rays gained most (512, 1024 or 4096: 3-10%
    less, within the noise of each other)."""
    return int(min(WORK_ITEM, max(BLOCK, n // 64)))


# Prefetch distance along a ray, in reference voxels, for sparse batches of rays (fewer
# than a quarter of the pixels: the adaptive sampler's).  Measured on the CT head, skin over
# bone, 512²: the first progressive frame's rays 9.5 → 6.7 ms; 6-12 are within noise of
# each other.  Dense batches (full frames, tile-ordered) find their neighbours' cache lines
# and the hints only cost (rays, side by side: bone 15.1 → 15.4 ms, skin 37.9 → 38.5 ms,
# density map 32.1 → 35.1 ms), so they go without.
PREFETCH_VOXELS = 8.0
NORMAL_TABLE_RES = 256  # octahedral normal map: 65,536 directions, about 0.4° apart
BOUNDS_LEVEL = 2  # pyramid level whose occupied cells bound each ray (4x4x4-voxel cells)
BOUNDS_MAX_CELLS = 40_000  # ... or a coarser one when that level has more boundary cells


@dataclass
class Image:
    """A rendered frame.

    Attributes
    ----------
    rgba : (height, width, 4) float32
        Color composited over the background (channels 0-2, in [0, 1]) and the
        accumulated volume opacity (channel 3).  Row 0 is the top of the image.
    depth : (height, width) float32
        Perpendicular distance from the camera plane (world units) of each ray's first
        sample with α > 0; ``inf`` where the ray met nothing.
    counts : (height, width, 3) int32
        Per ray: samples drawn, samples with α > 0, pyramid cells visited.
    stats : dict
        ``stages`` (stage name → computed / reused / skipped), ``rays``, ``samples``,
        ``samples_nonzero``, ``cells``, and times in milliseconds.
    """

    rgba: np.ndarray
    depth: np.ndarray
    counts: np.ndarray
    stats: dict = field(default_factory=dict)

    def to_uint8(self) -> np.ndarray:
        """RGB as (height, width, 3) uint8, rounded."""
        return np.clip(np.rint(self.rgba[..., :3] * 255.0), 0, 255).astype(np.uint8)


def tile_order(width: int, height: int, tile: int = 8) -> np.ndarray:
    """Flat pixel indices of a ``width`` x ``height`` image in tile-major order, (w*h,) int64."""
    ys, xs = np.mgrid[0:height, 0:width]
    key = ((ys // tile) * ((width + tile - 1) // tile) + xs // tile) * tile * tile + (ys % tile) * tile + xs % tile
    flat = (ys * width + xs).ravel()
    return np.ascontiguousarray(flat[np.argsort(key.ravel(), kind="stable")], dtype=np.int64)



class ImageBuffers:
    """A pool of whole-image output buffers ``(rgba, depth, counts)`` for frames.

    A frame's arrays are views of one set; once no view of a set is left (numpy
    views keep their base array alive, so its reference count tells), the pool hands
    the set out again.  Reusing the pages saves faulting in fresh memory, about 8 MB
    for a 512² frame, on every frame.  The pool follows every set it handed out (they
    are alive anyway while frames use them) but keeps at most ``spare`` free ones.

    Parameters
    ----------
    spare : int
        Free sets kept for reuse; more are released.

    Attributes
    ----------
    allocated : int
        Sets created so far (the others were reused).
    """

    def __init__(self, spare: int = 2):
        self.spare = int(spare)
        self._sets = []
        self.allocated = 0  # sets created so far

    @staticmethod
    def _free(bufs) -> bool:
        # free when only the pool's tuple, ``a`` and getrefcount's argument refer to it
        return all(sys.getrefcount(a) <= 3 for a in bufs)

    def take(self, n: int) -> tuple:
        """A set for ``n`` pixels that nothing else refers to, or a new one.

        Returns
        -------
        rgba : (n, 4) float32, depth : (n,) float32, counts : (n, 3) int32
            Contents undefined.
        """
        found = None
        for i, bufs in enumerate(self._sets):
            if bufs[0].shape[0] == n and self._free(bufs):
                found = self._sets.pop(i)
                break
        new = None
        if found is None:
            found = new = (np.empty((n, 4), dtype=np.float32), np.empty(n, dtype=np.float32),
                           np.empty((n, 3), dtype=np.int32))
        free = [i for i, bufs in enumerate(self._sets) if self._free(bufs)]
        for i in reversed(free[:max(0, len(free) - self.spare)]):  # release the oldest free sets
            del self._sets[i]
        self._sets.append(found)
        self.allocated += found is new
        return found[0], found[1], found[2]  # a tuple of the caller's: holding it counts as a use


class Renderer:
    """Renders scenes of one volume, reusing every stage a parameter change leaves valid.

    Parameters
    ----------
    volume : Volume
    lut_bins : (int, int)
        Resolution of the opacity table over (value, gradient magnitude).

    Notes
    -----
    A renderer holds one set of stage buffers, reused from scene to scene: the dict
    :meth:`prepare` returns is valid until the next ``prepare`` or ``render`` for a
    different scene.  Render interleaved scenes (two views at once) with one renderer
    each.

    Examples
    --------
    >>> r = Renderer(volume)                       # doctest: +SKIP
    >>> img = r.render(scene)                      # doctest: +SKIP
    >>> img.stats["stages"]["gradient"]            # doctest: +SKIP
    'computed'
    """

    def __init__(self, volume: Volume, lut_bins=(4096, 512)):
        if not isinstance(volume, Volume):
            raise TypeError(f"Renderer needs a Volume, got {type(volume).__name__}")
        self.source = volume  # the volume as given
        self.volume = volume  # the volume the stages work on: the source, or its supersampled copy
        self.lut_bins = tuple(int(b) for b in lut_bins)
        self._keys: dict = {}
        self._vals: dict = {}
        self.counters: Counter = Counter()
        self._order_cache: dict = {}
        self.reference_spacing = min(volume.spacing)
        self.buffers = ImageBuffers()  # output buffers of full frames and adaptive samplers
        self._kernel_args = None  # (scene, prepared, the kernel's arguments) of the last cast

    # ------------------------------------------------------------------ stage machinery
    def _stage(self, name, key, compute, report):
        if name in self._keys and self._keys[name] == key:
            report[name] = "reused"
            return self._vals[name]
        t = time.perf_counter()
        value = compute()
        self._keys[name] = key
        self._vals[name] = value
        self.counters[name] += 1
        report[name] = "computed"
        report.setdefault("_times", {})[name] = 1e3 * (time.perf_counter() - t)
        return value

    def _reusable(self, name, shape, dtype, part=None):
        """The stale array of stage ``name`` to overwrite (its key just changed), or a new one.

        Reusing a stage's buffer avoids faulting in fresh pages on every parameter
        change (a window drag rebuilds the opacities each event); the renderer's buffers
        are only valid until the next ``prepare`` for a different scene anyway.
        ``part`` picks an element when the stage's value is a tuple.
        """
        old = self._vals.get(name)
        if old is not None and part is not None:
            old = old[part] if isinstance(old, tuple) and len(old) > part else None
        if shape is None:
            return old
        if isinstance(old, np.ndarray) and old.shape == shape and old.dtype == dtype:
            return old
        return np.empty(shape, dtype=dtype)

    def _grow(self, name, n, dtype, columns=None):
        """A view of ``n`` rows of a persistent buffer that only ever grows.

        Per-voxel lists change length with every window move; carving them out of one
        buffer per list spares the page faults of a fresh allocation each time.  The
        view is overwritten the next time the same list is built.
        """
        key = "_grow_" + name
        buf = self._vals.get(key)
        shape_tail = () if columns is None else (columns,)
        if buf is None or buf.shape[0] < n or buf.dtype != dtype or buf.shape[1:] != shape_tail:
            buf = np.empty((max(n, int(1.25 * n)),) + shape_tail, dtype=dtype)
            self._vals[key] = buf
        return buf[:n]

    def _scratch(self, shape):
        buf = self._vals.get("_scratch_u8")
        if buf is None or buf.shape != shape:
            buf = np.empty(shape, dtype=np.uint8)
            self._vals["_scratch_u8"] = buf
        return buf

    def invalidate(self, name=None):
        """Forget one cached stage (or all when ``name`` is None)."""
        if name is None:
            self._keys.clear()
            self._vals.clear()
        else:
            self._keys.pop(name, None)
            self._vals.pop(name, None)

    # ------------------------------------------------------------------ stages
    def _gradient(self, report):
        vol = self.volume

        def compute():
            sx, sy, sz = vol.spacing
            grad = np.empty(vol.shape + (3,), dtype=np.float32)
            gradient_kernel(vol.data, sx, sy, sz, grad)  # §2.2.1
            gmag = np.empty(vol.shape, dtype=np.float32)
            gradient_magnitude_kernel(grad, self.reference_spacing, gmag)
            g_max = float(gmag.max())
            sample = gmag.ravel()[:: max(1, gmag.size // 2_000_000)]
            g_auto = float(np.percentile(sample, 99.5))
            if not g_auto > 0:
                g_auto = g_max if g_max > 0 else 1.0
            return grad, gmag, g_max, g_auto

        return self._stage("gradient", vol.uid, compute, report)

    def _color_buffer(self, nc):
        """The shaded color volume, padded: (nz + 2, ny + 2, nx + 2, nc) float32, reused."""
        cur = self._vals.get("_color")
        if cur is None or cur.shape[-1] != nc or cur.shape[:3] != tuple(n + 2 for n in self.volume.shape):
            cur = np.zeros(tuple(n + 2 for n in self.volume.shape) + (nc,), dtype=np.float32)
            self._vals["_color"] = cur
            self.invalidate("color")
        return cur

    def prepare(self, scene: Scene, report=None):
        """Run every stage before ray casting; returns the kernel inputs.

        Returns a dict with ``alpha``, ``color``, ``pyramid`` (tuple of flat, dims, offsets) and
        ``report`` (stage name → status).
        """
        if not isinstance(scene, Scene):
            raise SceneError(f"render needs a Scene, got {type(scene).__name__}")
        report = {} if report is None else report
        cls = scene.classification
        smp = scene.sampling
        if smp.supersample_z > 1:  # thesis §2.5, fig. 2.12: finer slices before classification
            from .resample import supersample_z
            self.volume = self._stage("supersample", (self.source.uid, smp.supersample_z, smp.supersample_method),
                                      lambda: supersample_z(self.source, smp.supersample_z,
                                                            smp.supersample_method), report)
        else:
            report["supersample"] = "skipped"
            self.volume = self.source
        vol = self.volume
        grad, gmag, g_max, g_auto = self._gradient(report)
        # the source's range, whatever the stages work on (cubic supersampling can overshoot it)
        vrange = self.source.value_range if "_vrange" not in self._vals else self._vals["_vrange"]
        self._vals["_vrange"] = vrange
        okey = (vol.uid, classify.opacity_key(cls))
        lut = self._stage("opacity_lut", okey, lambda: classify.build_opacity_lut(
            cls, vrange, g_max, g_auto, self.lut_bins), report)
        # scan-converted polygons are matted into the color volume: it needs their RGB
        gray = classify.is_gray(cls, scene.shading) and not (scene.polygons and scene.polygon_rendering.method == "scan")
        nc = 1 if gray else 3
        color = self._color_buffer(nc)

        def compute_opacity():
            table, v0, vs, gs = lut
            padded = self._reusable("opacity", tuple(n + 2 for n in vol.shape), np.float32)
            if table.shape[0] >= 2 and table.shape[1] >= 2:
                lut2d_lookup_padded_kernel(vol.data, gmag, table, v0, vs, gs, padded)
            else:
                classify.lookup_opacity(vol.data, gmag, table, v0, vs, gs, out=padded[1:-1, 1:-1, 1:-1])
            pad_edges(padded)
            return padded

        alpha_padded = self._stage("opacity", okey, compute_opacity, report)
        if smp.opacity_blur > 0:  # thesis §2.5: blur opacities (never colors)
            from .resample import gaussian_blur

            def compute_blur():
                out = np.empty_like(alpha_padded)
                gaussian_blur(alpha_padded[1:-1, 1:-1, 1:-1], smp.opacity_blur, out=out[1:-1, 1:-1, 1:-1])
                pad_edges(out)
                return out

            okey = (okey, ("blur", smp.opacity_blur))  # every stage after this one sees the blurred opacities
            alpha_padded = self._stage("opacity_blur", okey, compute_blur, report)
        else:
            report["opacity_blur"] = "skipped"
        alpha = alpha_padded[1:-1, 1:-1, 1:-1]
        visible = self._stage("visible_voxels", okey, lambda: support_voxels(
            alpha, self._reusable("visible_voxels", None, None, part=2), self._scratch(alpha.shape),
            lambda name, m: self._grow(name, m, np.int64)), report)

        roi = scene.roi
        if roi is not None:
            rkey = (okey, roi, nc)
            alpha_render, cap = self._stage("roi", rkey, lambda: self._roi(roi, alpha, visible, lut, cls, vrange, gray,
                                                                          scene.shading.quantized_normals), report)
            pkey = rkey
        else:
            report["roi"] = "skipped"
            alpha_render, cap, pkey, rkey = alpha_padded, None, okey, None

        # polygons (ch. 5): a BVH for the hybrid ray tracer, or scan conversion and matting
        polys, prend = scene.polygons, scene.polygon_rendering
        alpha_volume = alpha_render  # the volume's own opacity (after the ROI), for the color matte
        grid = geometry = gkey = None
        if polys:
            from . import polygons as _polygons

            if prend.method == "scan":
                gkey = (vol.uid, polys, "scan", prend.filter_width)
                grid = self._stage("polygons", gkey, lambda: _polygons.scan_convert(
                    vol, polys, prend.filter_width, self.reference_spacing), report)  # §5.2.2
                pkey = (pkey, gkey)  # pyramid and light buffers see the composite opacities
                alpha_render = self._stage("matte", pkey, lambda: _polygons.composite_opacity(alpha_volume, grid),
                                           report)
            else:
                gkey = (vol.uid, polys, "hybrid")
                geometry = self._stage("polygons", gkey, lambda: _polygons.build_geometry(vol, polys), report)
                report["matte"] = "skipped"
        else:
            report["polygons"] = "skipped"
            report["matte"] = "skipped"

        w, h = scene.image_size
        # Both methods build the pyramid (once per set of opacities).  Brute force draws
        # every sample but reads one byte of level 0 (eq. 3.1a: the sample's 8 voxels all
        # transparent) before the 8 opacities: the same α, found cheaper.
        pyramid = self._stage("pyramid", pkey, lambda: build_pyramid(alpha_render[1:-1, 1:-1, 1:-1],
                                                                     reuse=self._vals.get("pyramid")), report)
        if scene.sampling.method == "pyramid":
            bkey = (pkey, scene.camera, scene.image_size)
            bounds = self._stage("ray_bounds", bkey, lambda: self._ray_bounds(pyramid, pkey, scene.camera, w, h),
                                 report)
        else:
            report["ray_bounds"] = "skipped"
            bounds = _NO_BOUNDS

        sh = scene.shading
        quantized = sh.quantized_normals
        light_dirs = np.array([l.world_direction(scene.camera) for l in sh.lights], dtype=np.float64).reshape(-1, 3)
        fwd, _, _ = scene.camera.basis()
        view = -fwd
        halfways = light_dirs + view[None, :]
        norms = np.linalg.norm(halfways, axis=1, keepdims=True)
        halfways = np.where(norms > 0, halfways / np.where(norms > 0, norms, 1), 0.0)
        view_key = None
        if sh.lights and sh.specular > 0:
            view_key = tuple(np.round(halfways, 12).ravel())
        light_key = tuple(np.round(light_dirs, 12).ravel())
        # light-strength buffers (§5.3.1): keyed by the opacities and the lights, not the camera
        buffered = [s for s, l in enumerate(sh.lights) if l.light_buffer]
        lbkey = None
        strengths = None
        if buffered:
            lbkey = (pkey, tuple((s, tuple(np.round(light_dirs[s], 12)), sh.lights[s].shadows, sh.lights[s].shadow_bias,
                                  sh.lights[s].texture) for s in buffered))
            strengths = self._stage("light_buffer", lbkey, lambda: self._light_buffers(
                scene, light_dirs, buffered, alpha_render, visible, cap, grid), report)
        else:
            report["light_buffer"] = "skipped"
        ckey = (okey, rkey if cap is not None else None, nc, classify.color_key(cls), quantized, sh.ambient, sh.diffuse, sh.specular, sh.specular_power,
                sh.ambient_color, tuple(l.color for l in sh.lights), light_key, view_key, lbkey,
                (pkey, prend.matte) if grid is not None else None)

        def compute_surface():
            clut, v0, vs = classify.build_color_lut(cls, vrange, self.lut_bins[0], gray=gray)
            base = self._grow("surface_base", visible[0].size, np.float32, nc)
            normals = codes = None
            if quantized:
                # normal codes are data-only: one pass per volume, then a gather per window
                codes_all = self._stage("normal_codes", vol.uid, lambda: self._normal_codes(grad), report)
                codes = self._grow("surface_codes", visible[0].size, np.uint32)
                gather_surface_kernel(vol.data, codes_all, visible[0], clut, v0, vs, codes, base)
            else:
                normals = np.empty((visible[0].size, 3), dtype=np.float32)
                surface_attributes_kernel(vol.data, grad, visible[0], clut, v0, vs, normals, base)
            # padding cells whose source voxel is shaded: copied after each shading pass
            dst, src, plain = border_pairs(vol.shape)
            keep = visible[2].reshape(-1)[plain] != 0
            # one tissue color throughout (ct-bone): shading needs no per-voxel color
            uniform = clut[:1].copy() if nc == 3 and np.all(clut == clut[0]) else None
            return normals, base, codes, (dst[keep], src[keep]), uniform

        normals, base, codes, border, uniform = self._stage("surface", (okey, nc, classify.color_key(cls), quantized),
                                                            compute_surface, report)

        def compute_color():
            lcol = np.array([l.color for l in sh.lights], dtype=np.float64).reshape(-1, 3)
            n = sh.specular_power
            n_int = int(n) if float(n).is_integer() and n <= 1024 else 0
            tables = self._lighting_tables(sh, light_dirs, lcol, halfways, n, n_int, nc, strengths) if quantized else None
            beta = strengths["visible"] if strengths is not None else None
            self._shade_voxels(sh, light_dirs, lcol, halfways, n, n_int, normals, base, codes, visible[1], beta,
                               tables, color, uniform)  # eq. 2.1 (eq. 5.5 with light buffers), per voxel or normal
            if cap is not None:
                idx, idx_padded, cnormals, cbase, ccodes = cap
                self._shade_voxels(sh, light_dirs, lcol, halfways, n, n_int, cnormals, cbase, ccodes, idx_padded,
                                   strengths["cap"] if strengths is not None else None, tables, color)
                pad_edges(color)
            else:
                copy_rows_kernel(color.reshape(-1, nc), border[0], border[1])  # the padding, where it can be read
            if grid is not None and grid.idx.size:
                from . import polygons as _polygons

                # shade the scan-converted polygons, then matte them with the volume (§5.2.2)
                m = grid.idx.size
                pcolor = np.empty((m, 1, 1, nc), dtype=np.float32)
                gcodes = None
                if quantized:
                    gcodes = np.empty(m, dtype=np.uint32)
                    normal_codes_kernel(grid.normals, NORMAL_TABLE_RES, gcodes)
                self._shade_voxels(sh, light_dirs, lcol, halfways, n, n_int, grid.normals, grid.base[:, :nc],
                                   gcodes, np.arange(m, dtype=np.int64),
                                   strengths["polygons"] if strengths is not None else None, tables, pcolor)
                in_volume = np.zeros(int(np.prod(vol.shape)), dtype=np.uint8)
                in_volume[visible[0]] = 1
                _polygons.matte_colors(alpha_volume, grid, in_volume[grid.idx], pcolor.reshape(m, nc),
                                       prend.matte == "over", color)
            return color

        self._stage("color", ckey, compute_color, report)
        # effects folded into other stages, listed so that stats show what a scene called for
        report["specular"] = report["color"] if (sh.lights and sh.specular > 0) else "skipped"
        report["depth_cue"] = "computed" if tuple(sh.depth_cue) != (1.0, 0.0) else "skipped"  # per sample, eq. 2.1
        prepared = {"alpha": alpha_render, "color": color, "pyramid": pyramid, "bounds": bounds, "report": report,
                    "volume": vol, "geometry": geometry}
        if geometry is not None:
            from . import polygons as _polygons

            prepared["polygon_shading"] = _polygons.polygon_shading(scene, light_dirs, halfways)
            prepared["light_strength"] = self._polygon_strengths(strengths, len(sh.lights))
        return prepared

    # ------------------------------------------------------------------ shadows (§5.3.1)
    def _light_buffers(self, scene, light_dirs, buffered, alpha_render, visible, cap, grid):
        """Light-strength buffers of the listed lights and β at every voxel that is shaded.

        Returns a dict: ``buffers`` (B, nz, ny, nx) float32 (eq. 5.4), ``index`` (S,) int64
        buffer of each light (-1: none), ``shift`` (S, 3) bias offsets (index units), and
        ``visible`` / ``cap`` / ``polygons``: (m, S) float32 strengths (1 for lights without
        a buffer) at the volume's shaded voxels, the ROI cap zone and the scan-converted
        polygon voxels.
        """
        from . import shadows

        vol = self.volume
        lights = scene.shading.lights
        S = len(lights)
        alpha = alpha_render[1:-1, 1:-1, 1:-1]
        buffers = np.empty((len(buffered),) + vol.shape, dtype=np.float32)
        index = np.full(S, -1, dtype=np.int64)
        shift = np.zeros((S, 3), dtype=np.float64)
        for b, s in enumerate(buffered):
            light = lights[s]
            buffers[b] = shadows.light_buffer(vol, alpha, light_dirs[s], self.reference_spacing,
                                              attenuate=light.shadows, texture=light.texture)  # eq. 5.4
            index[s] = b
            shift[s] = shadows.bias_shift(vol, light_dirs[s], light.shadow_bias, self.reference_spacing)

        def at(voxels):
            out = np.ones((voxels.shape[0], S), dtype=np.float32)
            for b, s in enumerate(buffered):
                out[:, s] = shadows.strengths_at(buffers[b], voxels, shift[s])
            return out

        return {"buffers": buffers, "index": index, "shift": shift, "visible": at(visible[0]),
                "cap": at(cap[0]) if cap is not None else None,
                "polygons": at(grid.idx) if grid is not None else None}

    @staticmethod
    def _polygon_strengths(strengths, n_lights):
        """(buffers, index, shift) for the hybrid kernel's polygon shading."""
        if strengths is None:
            return (np.ones((1, 1, 1, 1), dtype=np.float32), np.full(n_lights, -1, dtype=np.int64),
                    np.zeros((n_lights, 3)))
        return strengths["buffers"], strengths["index"], strengths["shift"]

    @staticmethod
    def _lighting_tables(sh, light_dirs, lcol, halfways, n, n_int, nc, strengths):
        """Octahedral lighting tables: summed over lights, or one per light with light buffers."""
        rows = NORMAL_TABLE_RES ** 2 + 1
        if strengths is None and nc == 3 and len(lcol) and np.all(lcol == lcol[0]):
            # one light color: a (d, s) pair per normal, scaled by the color per voxel
            # (shade_table_one_color_kernel: the table stays in cache)
            table_d = np.empty((rows, 1), dtype=np.float32)
            table_s = np.empty_like(table_d)
            lighting_table_kernel(NORMAL_TABLE_RES, light_dirs, np.ones_like(lcol), halfways, sh.diffuse,
                                  sh.specular, n, n_int, table_d, table_s)
            return (np.ascontiguousarray(np.concatenate([table_d, table_s], axis=1)), lcol[0].copy())
        if strengths is None:
            table_d = np.empty((rows, nc), dtype=np.float32)
            table_s = np.empty_like(table_d)
            lighting_table_kernel(NORMAL_TABLE_RES, light_dirs, lcol, halfways, sh.diffuse, sh.specular,
                                  n, n_int, table_d, table_s)  # eq. 2.1, per normal direction
            return table_d, table_s
        S = light_dirs.shape[0]
        table_d = np.empty((S, rows, nc), dtype=np.float32)
        table_s = np.empty_like(table_d)
        for s in range(S):  # eq. 5.3: each light's term separately
            lighting_table_kernel(NORMAL_TABLE_RES, light_dirs[s:s + 1], lcol[s:s + 1], halfways[s:s + 1],
                                  sh.diffuse, sh.specular, n, n_int, table_d[s], table_s[s])
        return table_d, table_s

    @staticmethod
    def _normal_codes(grad):
        codes = np.empty(grad.shape[:3], dtype=np.uint32)
        volume_normal_codes_kernel(grad, NORMAL_TABLE_RES, codes)
        return codes

    @staticmethod
    def _shade_voxels(sh, light_dirs, lcol, halfways, n, n_int, normals, base, codes, idx_padded, beta, tables, out,
                      uniform=None):
        """Shade listed voxels into ``out`` (eq. 2.1; eq. 5.5 when ``beta`` is given).

        ``uniform``: (1, 3) float32, the one tissue color of every listed voxel (``base``
        then holds that color in every row), or None.
        """
        nc = base.shape[1]
        if tables is not None:
            ambient = sh.ambient * np.asarray(sh.ambient_color[:nc], dtype=np.float64)
            if beta is None and tables[0].shape[1] == 2 and nc == 3:  # one light color: (d, s) rows
                shade_table_one_color_kernel(codes, base if uniform is None else uniform, idx_padded, ambient,
                                             tables[1], tables[0], out)
            elif beta is None:
                shade_table_kernel(codes, base, idx_padded, ambient, tables[0], tables[1], out)
            else:
                shade_table_shadow_kernel(codes, base, idx_padded, ambient, tables[0], tables[1], beta, out)
        elif beta is None:
            shade_kernel(normals, base, idx_padded, light_dirs, lcol, halfways,
                         np.asarray(sh.ambient_color, dtype=np.float64), sh.ambient, sh.diffuse,
                         sh.specular, n, n_int, out)
        else:
            shade_shadow_kernel(normals, base, idx_padded, light_dirs, lcol, halfways,
                                np.asarray(sh.ambient_color, dtype=np.float64), sh.ambient, sh.diffuse,
                                sh.specular, n, n_int, beta, out)

    def _roi(self, roi, alpha, visible, lut, cls, vrange, gray, quantized):
        """Opacities scaled by the region of interest, and the cap-off zone (§2.4)."""
        vol = self.volume
        i2w = np.ascontiguousarray(vol.index_to_world_matrix()[:3])
        width = roi.transition * self.reference_spacing
        reach = 0.5 * width + 1.5 * max(vol.spacing)
        bmin, bmax = np.asarray(roi.box_min), np.asarray(roi.box_max)
        if roi.cap:
            padded = np.empty(tuple(n + 2 for n in vol.shape), dtype=np.float32)
            zone = np.empty(vol.shape, dtype=np.uint8)
            roi_scale_kernel(alpha, i2w, bmin, bmax, width, roi.scale, roi.inside, reach,
                             padded[1:-1, 1:-1, 1:-1], zone)
        else:
            # only voxels that can have α > 0 need scaling (α = 0 stays 0)
            padded = np.empty(tuple(n + 2 for n in vol.shape), dtype=np.float32)
            padded.fill(0.0)  # touch every page now, not in the pyramid pass
            roi_scale_list_kernel(alpha, visible[0], visible[1], i2w, bmin, bmax, width, roi.scale, roi.inside,
                                  padded.reshape(-1))
        cap = None
        if roi.cap:
            # the zone and one voxel around it: every voxel whose color a capped sample reads
            grown = np.empty(vol.shape, dtype=np.uint8)
            support_mask_kernel(zone.astype(np.float32), grown)
            idx = np.flatnonzero(grown).astype(np.int64)
            table, v0, vs, gs = lut
            clut, c0, cs = classify.build_color_lut(cls, vrange, self.lut_bins[0], gray=gray)
            normals = np.empty((idx.size, 3), dtype=np.float32)
            base = np.empty((idx.size, clut.shape[1]), dtype=np.float32)
            sx, sy, sz = vol.spacing
            cap_zone_kernel(vol.data, idx, i2w, bmin, bmax, width, roi.scale, roi.inside, vrange[0], sx, sy, sz,
                            self.reference_spacing, table, v0, vs, gs, clut, c0, cs,
                            padded[1:-1, 1:-1, 1:-1], normals, base)
            k, j, i = np.unravel_index(idx, vol.shape)
            idx_padded = ((k + 1) * (vol.shape[1] + 2) + j + 1) * (vol.shape[2] + 2) + i + 1
            codes = None
            if quantized:
                codes = np.empty(idx.size, dtype=np.uint32)
                normal_codes_kernel(normals, NORMAL_TABLE_RES, codes)
            cap = (idx, idx_padded, normals, base, codes)
        pad_edges(padded)
        return padded, cap

    def _ray_bounds(self, pyramid, pkey, camera, width, height):
        """Per-pixel depth range of the occupied cells of a coarse pyramid level."""
        cached = self._vals.get("_bound_cells")
        if cached is None or cached[0] != pkey:  # the cells change with the opacities only, not per view
            # only the occupied cells with an empty face neighbour can hold a ray's first
            # or last point in the occupied region (see boundary_cells_kernel): safe bounds,
            # no looser, from fewer cells (CT bone: 18.8 k -> 11.9 k, bounds 1.9 -> 1.2 ms)
            levels = pyramid[3]
            m = min(BOUNDS_LEVEL, len(levels) - 1)
            while True:
                edge = np.empty_like(levels[m])
                boundary_cells_kernel(levels[m], edge)
                cells = np.argwhere(edge).astype(np.int64)
                if m + 1 >= len(levels) or cells.shape[0] <= BOUNDS_MAX_CELLS:
                    break
                m += 1
            cached = [pkey, m, cells, None]
            self._vals["_bound_cells"] = cached
        m, cells = cached[1], cached[2]
        # ... provided the ray meets the occupied region coming from outside it.  A ray
        # that starts inside (its image-plane origin or the eye within the volume box) can
        # have its first point in an interior cell: then every occupied cell is projected
        box_depth = self._box_depths(camera)
        if box_depth.min() <= 1e-6 * (float(np.abs(box_depth).max()) + 1.0):
            if cached[3] is None:
                cached[3] = np.argwhere(pyramid[3][m]).astype(np.int64)
            cells = cached[3]
        # the previous view's bounds are stale once the key changed: overwrite them in place
        old = self._vals.get("ray_bounds")
        if old is not None and old[0].shape == (width * height,):
            dmin, dmax = old
        else:
            dmin = np.empty(width * height, dtype=np.float32)
            dmax = np.empty(width * height, dtype=np.float32)
        nz, ny, nx = self.volume.shape
        i2w = self.volume.index_to_world_matrix()
        i2w_padded = i2w.copy()
        i2w_padded[:3, 3] -= i2w[:3, :3] @ np.ones(3)  # padded index p' = p + 1
        rects = np.empty((cells.shape[0], 4), dtype=np.int64)
        depths = np.zeros((cells.shape[0], 2), dtype=np.float64)  # cells skipped keep 0: slack stays finite
        project_cells_kernel(cells, float(1 << m), np.array([nx + 0.5, ny + 0.5, nz + 0.5]),
                             np.ascontiguousarray(i2w_padded[:3]), camera.ray_parameters(width, height),
                             width, height, rects, depths)
        # float32 storage: widen by a relative hair so rounding never cuts a sample
        slack = 1e-5 * (float(np.abs(depths).max(initial=0.0)) + 1.0)
        rasterize_bounds_kernel(rects, depths, width, height, max(1, min(height, 32)), slack, dmin, dmax)
        return dmin, dmax

    # ------------------------------------------------------------------ rays
    def pixel_order(self, width, height):
        """All pixels of an image in the kernel's preferred order: 8x8 tiles, row by row.

        Neighbouring rays share cache lines, and so do neighbouring work items, which
        the kernel's threads take from a shared counter and so work on side by side.  (An
        earlier static split of the frame between the threads needed the runs of tiles
        dealt out strided so that no thread got only the costly middle of a head; the
        counter evens the threads out instead, and keeps the neighbours together.)
        """
        key = (width, height)
        if key not in self._order_cache:
            self._order_cache = {key: tile_order(width, height)}
        return self._order_cache[key]

    def cast(self, scene: Scene, pixels: np.ndarray, prepared=None):
        """Cast the rays of the given flat pixel indices.

        Parameters
        ----------
        scene : Scene
        pixels : (n,) int64
            Flat indices ``y * width + x``.

        Returns
        -------
        rgba : (n, 4) float32, depth : (n,) float32, counts : (n, 3) int32
        """
        prepared = prepared or self.prepare(scene)
        w, h = scene.image_size
        pixels = np.ascontiguousarray(pixels, dtype=np.int64)
        if pixels.size and (pixels.min() < 0 or pixels.max() >= w * h):
            raise SceneError(f"pixel indices must lie in [0, {w * h}) for a {w}x{h} image")
        if prepared.get("geometry") is not None:  # polygons in the scene: the hybrid ray tracer (§5.2.1)
            return self._cast_hybrid(scene, pixels, prepared)
        n = pixels.shape[0]
        rgba = np.empty((n, 4), dtype=np.float32)
        depth = np.empty(n, dtype=np.float32)
        counts = np.empty((n, 3), dtype=np.int32)
        self._run_kernel(scene, prepared, pixels, rgba, depth, counts, False)
        return rgba, depth, counts

    def cast_into(self, scene: Scene, pixels: np.ndarray, rgba: np.ndarray, depth: np.ndarray,
                  counts: np.ndarray, prepared=None) -> None:
        """Cast the rays of the given flat pixel indices into whole-image buffers.

        As :meth:`cast`, but ray ``pixels[i]``'s results are written at row
        ``pixels[i]`` of the outputs (by the kernel itself: no gather or scatter pass),
        which is what full frames and the adaptive sampler want.

        Parameters
        ----------
        scene : Scene
        pixels : (n,) int64
            Flat indices ``y * width + x``, each at most once.
        rgba : (width * height, 4) float32
        depth : (width * height,) float32
        counts : (width * height, 3) int32
            Written at the rows of ``pixels`` only.
        prepared : dict, optional
            ``self.prepare(scene)`` if already run.
        """
        prepared = prepared or self.prepare(scene)
        w, h = scene.image_size
        pixels = np.ascontiguousarray(pixels, dtype=np.int64)
        for name, arr, shape, dtype in (("rgba", rgba, (w * h, 4), np.float32), ("depth", depth, (w * h,), np.float32),
                                        ("counts", counts, (w * h, 3), np.int32)):
            if arr.shape != shape or arr.dtype != dtype or not arr.flags.c_contiguous or not arr.flags.writeable:
                raise SceneError(f"cast_into: {name} must be a writeable C-contiguous {np.dtype(dtype).name} array "
                                 f"of shape {shape}, got {arr.dtype.name} {arr.shape}")
        if pixels.size and (pixels.min() < 0 or pixels.max() >= w * h):
            raise SceneError(f"pixel indices must lie in [0, {w * h}) for a {w}x{h} image")
        if prepared.get("geometry") is not None:  # the hybrid tracer returns per-ray arrays
            r_, d_, c_ = self._cast_hybrid(scene, pixels, prepared)
            rgba[pixels] = r_
            depth[pixels] = d_
            counts[pixels] = c_
            return
        # a sparse batch (adaptive sampling) stays in its image order: the kernel's threads
        # take its work items in turn (CT head 512², the first adaptive frame's rays: 4.6
        # ms with the items dealt out strided as a static split needed, 4.1 ms without)
        self._run_kernel(scene, prepared, pixels, rgba, depth, counts, True)

    def _cast_hybrid(self, scene, pixels, prepared):
        from .polygons import cast_hybrid

        w = scene.image_size[0]
        py, px = np.divmod(pixels, w)
        xy = np.stack([px + 0.5, py + 0.5], axis=1).astype(np.float64)
        rgba, depth, counts4, _, _ = cast_hybrid(self, scene, prepared, xy, pixels)
        return rgba, depth, np.ascontiguousarray(counts4[:, :3])

    def _run_kernel(self, scene, prepared, pixels, rgba, depth, counts, scatter):
        cached = self._kernel_args
        if cached is not None and cached[0] is scene and cached[1] is prepared:
            args = cached[2]  # the batches of one adaptive frame: set up once
        else:
            w, h = scene.image_size
            flat, dims, offs = prepared["pyramid"][:3]
            bmin, bmax = prepared["bounds"]
            smp = scene.sampling
            w2i = np.ascontiguousarray(prepared.get("volume", self.volume).world_to_index_matrix()[:3],
                                       dtype=np.float64)
            args = (prepared["alpha"], prepared["color"], flat, dims, offs, smp.method == "pyramid",
                    prepared["pyramid"][3][0], bmin, bmax,
                    scene.camera.ray_parameters(w, h), w2i, w, h,
                    smp.step * self.reference_spacing, smp.step, smp.epsilon,
                    np.asarray(scene.background, dtype=np.float64), self.depth_cue_parameters(scene),
                    smp.interpolation == "nearest", _PRECISION_PROTO[smp.precision],
                    # brute-force rays draw every sample: the hardware prefetcher follows
                    # them, and the explicit hints only cost (104 → 110 ms)
                    0.0 if smp.method == "brute" else PREFETCH_VOXELS * self.reference_spacing)
            self._kernel_args = (scene, prepared, args)
        (alpha, color, flat, dims, offs, use_pyr, mask0, bmin, bmax, cam, w2i, w, h, step_world, step, eps, bg, cue,
         nearest, proto, lead) = args
        if 4 * pixels.shape[0] >= w * h:
            lead = 0.0  # a dense batch: no prefetch hints (see PREFETCH_VOXELS)
        cast_rays_kernel(alpha, color, flat, dims, offs, use_pyr, mask0, bmin, bmax, cam, w2i, w, h, pixels,
                         step_world, step, eps, bg, cue, rgba, depth, counts, work_block(pixels.shape[0]), nearest,
                         proto, scatter, lead)

    def depth_cue_parameters(self, scene: Scene) -> np.ndarray:
        """(k1, k2, nearest, farthest perpendicular distance of the volume box), (4,)."""
        k1, k2 = scene.shading.depth_cue
        d = self._box_depths(scene.camera)
        return np.array([k1, k2, d.min(), d.max()], dtype=np.float64)

    def _box_depths(self, camera):
        """Perpendicular depths of the volume box's 8 corners from the camera plane, (8,)."""
        fwd, _, _ = camera.basis()
        return (self.volume.bounds_corners() - np.asarray(camera.position)) @ fwd

    def render(self, scene: Scene) -> Image:
        """Render one full frame.

        Parameters
        ----------
        scene : Scene

        Returns
        -------
        Image
        """
        t_start = time.perf_counter()
        report = {}
        prepared = self.prepare(scene, report)
        t_prep = time.perf_counter()
        if prepared.get("geometry") is not None:  # hybrid ray tracer with edge supersampling (§5.2.1)
            from .polygons import render_hybrid

            report["adaptive"] = "skipped"
            return render_hybrid(self, scene, prepared, report, t_start, t_prep)
        w, h = scene.image_size
        order = self.pixel_order(w, h)
        rgba, depth, counts = self.buffers.take(w * h)
        self.cast_into(scene, order, rgba, depth, counts, prepared)
        report["rays"] = "computed"
        report["adaptive"] = "skipped"  # every pixel ray-cast (ch. 4 sampling: volrend.adaptive)
        t_end = time.perf_counter()
        return Image(rgba.reshape(h, w, 4), depth.reshape(h, w), counts.reshape(h, w, 3),
                     _stats(report, counts, t_start, t_prep, t_end))


def _stats(report, counts, t_start, t_prep, t_end):
    times = report.pop("_times", {})
    tot = np.zeros(3, dtype=np.int64)
    column_sums_kernel(np.ascontiguousarray(counts.reshape(-1, 3)), tot)
    return {
        "stages": dict(report),
        "stage_ms": times,
        "rays": int(counts.shape[0]),
        "samples": int(tot[0]),
        "samples_nonzero": int(tot[1]),
        "cells": int(tot[2]),
        "prepare_ms": 1e3 * (t_prep - t_start),
        "rays_ms": 1e3 * (t_end - t_prep),
        "total_ms": 1e3 * (t_end - t_start),
    }


_NO_BOUNDS = (np.zeros(0, dtype=np.float32), np.zeros(0, dtype=np.float32))
# the kernel's arithmetic precision is selected by the dtype of this one-element array
_PRECISION_PROTO = {"float32": np.zeros(1, np.float32), "float64": np.zeros(1, np.float64)}


def support_voxels(alpha: np.ndarray, mask=None, tmp=None, alloc=None):
    """The voxels whose color can be read: α > 0 or a neighbour's is.

    alpha: (nz, ny, nx) float32 view.  Returns the voxels' flat indices in the
    volume and in the one-voxel-padded volume ((m,) int64 each, increasing), and the
    (nz, ny, nx) uint8 mask.  Only these are shaded (the thesis shades non-empty
    voxels only, §2.3; their neighbours are needed too, since trilinear
    interpolation reads all 8 corners of a cell).  ``mask`` and ``tmp`` are optional
    (nz, ny, nx) uint8 buffers to reuse; ``alloc(name, n)`` may supply the int64 index
    arrays.
    """
    if mask is None or mask.shape != alpha.shape:
        mask = np.empty(alpha.shape, dtype=np.uint8)
    if tmp is None or tmp.shape != alpha.shape:
        tmp = np.empty(alpha.shape, dtype=np.uint8)
    support_mask_separable_kernel(alpha, tmp, mask)
    per_slice = mask.reshape(mask.shape[0], -1).sum(axis=1, dtype=np.int64)
    counts = np.concatenate([[0], np.cumsum(per_slice)]).astype(np.int64)
    n = int(counts[-1])
    alloc = alloc or (lambda name, m: np.empty(m, dtype=np.int64))
    flat = alloc("support_flat", n)
    padded = alloc("support_padded", n)
    compact_kernel(mask, counts, flat, padded)
    return flat, padded, mask


@functools.lru_cache(maxsize=4)
def border_pairs(shape):
    """(dst, src, src_plain) flat indices of the padded border of a (nz, ny, nx) volume.

    ``padded.flat[dst] = padded.flat[src]`` does what :func:`pad_edges` does; ``src`` is
    always an interior (real) voxel, whose index in the unpadded volume is
    ``src_plain``, so callers can keep only the pairs they need.  Cached per shape.
    """
    nz, ny, nx = shape
    kk, jj, ii = np.meshgrid(np.arange(nz + 2), np.arange(ny + 2), np.arange(nx + 2), indexing="ij")
    border = (kk == 0) | (kk == nz + 1) | (jj == 0) | (jj == ny + 1) | (ii == 0) | (ii == nx + 1)
    k, j, i = kk[border], jj[border], ii[border]
    sk, sj, si = np.clip(k, 1, nz), np.clip(j, 1, ny), np.clip(i, 1, nx)
    dst = (k * (ny + 2) + j) * (nx + 2) + i
    src = (sk * (ny + 2) + sj) * (nx + 2) + si
    plain = ((sk - 1) * ny + sj - 1) * nx + si - 1
    out = dst.astype(np.int64), src.astype(np.int64), plain.astype(np.int64)
    for a in out:
        a.setflags(write=False)
    return out


def pad_edges(padded: np.ndarray) -> None:
    """Fill the one-voxel border of a padded volume with copies of its edge voxels.

    padded: (nz + 2, ny + 2, nx + 2[, nc]); modified in place.  The ray caster's
    trilinear fetches then clamp to the edge without any per-sample test.
    """
    padded[:, :, 0] = padded[:, :, 1]
    padded[:, :, -1] = padded[:, :, -2]
    padded[:, 0] = padded[:, 1]
    padded[:, -1] = padded[:, -2]
    padded[0] = padded[1]
    padded[-1] = padded[-2]


def build_pyramid(alpha: np.ndarray, reuse=None):
    """The complete pyramid of binary volumes over an opacity volume (eqs. 3.1a–b).

    Parameters
    ----------
    alpha : (nz, ny, nx) float32
    reuse : tuple, optional
        An outdated pyramid of the same volume whose buffers may be overwritten.

    Returns
    -------
    flat : (total,) uint8
        Levels one after another, coarsest (a single cell) last; each level stored as
        4x4x4 bricks of cells, 64 bytes each (cache-line sized).
    bricks : (L, 3) int64
        Bricks (z, y, x) per level.
    offsets : (L,) int64
        Start of each level in ``flat``.
    levels : list of (Dz, Dy, Dx) uint8
        The same levels unbricked (for the ray-bounds projection).

    Level 0 has (nz + 1, ny + 1, nx + 1) cells (:func:`pyramid_levels` unpacks them);
    cell c spans index coordinates [c - 1, c], clamped to the volume like the ray
    caster's interpolation, so sizes need not be 2^M + 1.
    """
    old_levels = list(reuse[3]) if reuse is not None and len(reuse) > 3 else []

    def buffer(shape):  # an outdated pyramid's level of the same shape, else a new one
        if old_levels and old_levels[0].shape == shape:
            return old_levels.pop(0)
        old_levels.clear()
        return np.empty(shape, dtype=np.uint8)

    levels = []
    lvl = buffer((alpha.shape[0] + 1, alpha.shape[1] + 1, alpha.shape[2] + 1))
    rows = np.empty((alpha.shape[0], alpha.shape[1], alpha.shape[2] + 1), dtype=np.uint8)
    level0_rows_kernel(alpha, rows)
    level0_kernel(rows, lvl)  # eq. 3.1a
    levels.append(lvl)
    while max(lvl.shape) > 1:
        nxt = buffer(tuple((s + 1) // 2 for s in lvl.shape))
        coarsen_kernel(lvl, nxt)  # eq. 3.1b
        levels.append(nxt)
        lvl = nxt
    bricks = np.array([[(d + 3) // 4 for d in l.shape] for l in levels], dtype=np.int64)
    sizes = bricks.prod(axis=1) * 64
    offs = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    if reuse is not None and reuse[0].size == int(sizes.sum()) and np.array_equal(reuse[1], bricks):
        flat = reuse[0]  # brick padding cells were zeroed when it was made and are never written
    else:
        flat = np.zeros(int(sizes.sum()), dtype=np.uint8)
    for m, l in enumerate(levels):
        to_bricks_kernel(l, bricks[m, 1], bricks[m, 2], flat[offs[m]:offs[m] + sizes[m]])
    return flat, bricks, offs, levels


def pyramid_levels(pyramid, shape):
    """Unpack :func:`build_pyramid`'s output into a list of (Dz, Dy, Dx) uint8 levels.

    ``shape`` is the opacity volume's (nz, ny, nx).
    """
    flat, bricks, offs = pyramid[:3]
    dims = [tuple(s + 1 for s in shape)]
    while max(dims[-1]) > 1:
        dims.append(tuple((s + 1) // 2 for s in dims[-1]))
    out = []
    for m, d in enumerate(dims):
        bz, by, bx = bricks[m]
        block = flat[offs[m]:offs[m] + bz * by * bx * 64].reshape(bz, by, bx, 4, 4, 4)
        full = block.transpose(0, 3, 1, 4, 2, 5).reshape(4 * bz, 4 * by, 4 * bx)
        out.append(full[:d[0], :d[1], :d[2]])
    return out
