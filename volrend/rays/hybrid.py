"""The hybrid ray family (thesis §5.2.1): rays through the volume and the scene's
ray-traced polygons at once, with adaptive supersampling of visible polygon edges."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .._kernels.hybrid import cast_hybrid_kernel
from ..polygons import Geometry
from .family import RayFamily
from .composite import CompositeInputs, composite_inputs, work_block


@dataclass(frozen=True, eq=False)
class HybridInputs:
    """The composite inputs plus the polygons and their shading (eq. 2.1).

    Attributes
    ----------
    volume : CompositeInputs
    geometry : Geometry
        Triangles in padded index space and their BVH.
    polygon_shading : tuple
        Light directions (S, 3), light colors (S, 3), halfways (S, 3), ``ka Ca`` (3,),
        kd, ks, n.
    light_strength : tuple
        Light buffers (B, nz, ny, nx), buffer index per light (S,), bias shifts (S, 3).
    """

    volume: CompositeInputs
    geometry: Geometry
    polygon_shading: tuple
    light_strength: tuple


def polygon_shading(scene, light_dirs, halfways) -> tuple:
    """Shading inputs of the hybrid kernel's polygon color (eq. 2.1): lights, ``ka Ca``, kd, ks, n."""
    sh = scene.shading
    lcol = np.array(sh.light_colors, dtype=np.float64).reshape(-1, 3)
    amb = sh.ambient * np.asarray(sh.ambient_color, dtype=np.float64)
    return (np.ascontiguousarray(light_dirs, dtype=np.float64).reshape(-1, 3), lcol,
            np.ascontiguousarray(halfways, dtype=np.float64).reshape(-1, 3), amb, sh.diffuse, sh.specular,
            sh.specular_power)


def _polygon_strengths(strengths, n_lights) -> tuple:
    if strengths is None:
        return (np.ones((1, 1, 1, 1), dtype=np.float32), np.full(n_lights, -1, dtype=np.int64),
                np.zeros((n_lights, 3)))
    return strengths.buffers, strengths.index, strengths.shift


def cast_hybrid(inputs: HybridInputs, rays_xy, ray_pixel):
    """Cast rays through the volume and the scene's polygons (§5.2.1).

    Parameters
    ----------
    inputs : HybridInputs
    rays_xy : (n, 2) float64
        Image-plane positions in pixels (pixel centres at ``+0.5``).
    ray_pixel : (n,) int64
        Pixel of each ray (for the per-pixel ray bounds).

    Returns
    -------
    rgba : (n, 4) float32, depth : (n,) float32, counts : (n, 4) int32 (samples,
    samples with α > 0, cells, polygon hits), cg : (n, 3) float32, ca : (n, 3) float32
    """
    v = inputs.volume
    geo = inputs.geometry
    rays_xy = np.ascontiguousarray(rays_xy, dtype=np.float64).reshape(-1, 2)
    ray_pixel = np.ascontiguousarray(ray_pixel, dtype=np.int64)
    n = rays_xy.shape[0]
    rgba = np.empty((n, 4), dtype=np.float32)
    depth = np.empty(n, dtype=np.float32)
    counts = np.empty((n, 4), dtype=np.int32)
    cg = np.empty((n, 3), dtype=np.float32)
    ca = np.empty((n, 3), dtype=np.float32)
    p = v.pyramid
    ld, lc, hw, amb, kd, ks, nsp = inputs.polygon_shading
    lb, lb_index, lb_shift = inputs.light_strength
    cast_hybrid_kernel(v.alpha, v.color, p.flat, p.bricks, p.offsets, v.use_pyramid, p.levels[0], v.bounds.near,
                       v.bounds.far, v.camera, v.world_to_index, v.width, v.height, rays_xy, ray_pixel,
                       v.step_world, v.step, v.epsilon, v.background, v.depth_cue,
                       geo.tri_v, geo.tri_n, geo.tri_col, geo.tri_alpha, geo.tri_mesh, geo.tri_uv, geo.tri_tex,
                       geo.tex_flat, geo.tex_offs, geo.tex_dims, *geo.bvh,
                       ld, lc, hw, amb, kd, ks, nsp, lb, lb_index, lb_shift,
                       rgba, depth, counts, cg, ca, work_block(n))
    return rgba, depth, counts, cg, ca


def neighbourhood_range(img):
    """Max over channels of (max - min) over each pixel's 3x3 neighbourhood; (h, w) float32.

    img: (h, w, c).  Borders use the pixels that exist.
    """
    h, w, _ = img.shape
    pad_hi = np.pad(img, ((1, 1), (1, 1), (0, 0)), mode="edge")
    hi = np.full(img.shape, -np.inf, dtype=np.float32)
    lo = np.full(img.shape, np.inf, dtype=np.float32)
    for dy in range(3):
        for dx in range(3):
            win = pad_hi[dy:dy + h, dx:dx + w]
            np.maximum(hi, win, out=hi)
            np.minimum(lo, win, out=lo)
    return (hi - lo).max(axis=2)


class HybridFamily(RayFamily):
    """Ray-traced polygons inside the volume (§5.2.1)."""

    name = "hybrid"
    stages = ("color", "pyramid", "ray_bounds", "depth_cue", "specular", "polygons", "lighting", "light_buffer")

    def applies(self, scene) -> bool:
        return bool(scene.polygons) and scene.polygon_rendering.method == "hybrid"

    def inputs(self, renderer, scene, plan) -> HybridInputs:
        volume = composite_inputs(renderer, scene, plan)
        if plan["depth_cue"] is None:  # the kernel reads the box depths only with a cue; keep them real
            from ..stages.pyramid import box_depths

            d = box_depths(renderer.volume_for(plan), scene.camera)
            volume = replace(volume, depth_cue=np.array([1.0, 0.0, d.min(), d.max()], dtype=np.float64))
        lighting = plan["lighting"]
        return HybridInputs(volume, plan["polygons"], polygon_shading(scene, lighting.directions, lighting.halfways),
                            _polygon_strengths(plan["light_buffer"], len(scene.shading.lights)))

    def cast_into(self, renderer, scene, inputs: HybridInputs, pixels, rgba, depth, counts, scatter) -> None:
        w = inputs.volume.width
        py, px = np.divmod(pixels, w)
        xy = np.stack([px + 0.5, py + 0.5], axis=1).astype(np.float64)
        r_, d_, c_, _, _ = cast_hybrid(inputs, xy, pixels)
        rows = pixels if scatter else np.arange(pixels.shape[0])
        rgba[rows] = r_
        depth[rows] = d_
        counts[rows] = c_[:, :3]

    def render(self, renderer, scene, prepared):
        """A full frame with adaptive supersampling (§5.2.1).

        One ray per pixel first; then every pixel where the ranges of both ``Cg`` and
        ``Ca`` over its 3x3 neighbourhood exceed ``supersample_epsilon`` (a polygon edge
        that is visible through the volume; textures are left out of both, §5.3.2) gets
        ``supersample² - 1`` more rays on a regular sub-pixel grid, and the pixel is their
        mean.  The extra stats: ``supersampled_pixels``, ``supersample_rays``,
        ``polygon_hits``, ``bvh_nodes``, ``triangles`` and ``supersampled`` ((h, w) bool).
        """
        inputs = prepared.inputs
        w, h = scene.image_size
        order = renderer.pixel_order(w, h)
        py, px = np.divmod(order, w)
        xy = np.stack([px + 0.5, py + 0.5], axis=1).astype(np.float64)
        rgba_f, depth_f, counts_f, cg_f, ca_f = cast_hybrid(inputs, xy, order)
        rgba = np.empty((w * h, 4), dtype=np.float32)
        depth = np.empty(w * h, dtype=np.float32)
        counts = np.empty((w * h, 4), dtype=np.int32)
        cg = np.empty((w * h, 3), dtype=np.float32)
        ca = np.empty((w * h, 3), dtype=np.float32)
        rgba[order] = rgba_f
        depth[order] = depth_f
        counts[order] = counts_f
        cg[order] = cg_f
        ca[order] = ca_f
        pr = scene.polygon_rendering
        ss = pr.supersample
        mask = np.zeros(h * w, dtype=bool)
        n_extra = 0
        if ss > 1:
            eps = pr.supersample_epsilon
            rg = neighbourhood_range(cg.reshape(h, w, 3))
            ra = neighbourhood_range(ca.reshape(h, w, 3))
            mask = ((rg > eps) & (ra > eps)).ravel()  # supersample only where geometry is visible
            pix = np.flatnonzero(mask).astype(np.int64)
            if pix.size:
                sub = (np.arange(ss) + 0.5) / ss
                oy, ox = np.meshgrid(sub, sub, indexing="ij")
                offs = np.stack([ox.ravel(), oy.ravel()], axis=1)
                centre = np.all(np.abs(offs - 0.5) < 1e-12, axis=1)
                offs = offs[~centre]  # the pixel centre was cast in the first pass
                spy, spx = np.divmod(pix, w)
                sxy = (np.stack([spx, spy], axis=1)[:, None, :] + offs[None, :, :]).reshape(-1, 2)
                spix = np.repeat(pix, offs.shape[0])
                s_rgba, _, s_counts, _, _ = cast_hybrid(inputs, sxy, spix)
                n_extra = int(sxy.shape[0])
                k = offs.shape[0]
                total = s_rgba.reshape(pix.size, k, 4).sum(axis=1, dtype=np.float64)
                if k + 1 == ss * ss:
                    total += rgba[pix]
                rgba[pix] = (total / (ss * ss if k + 1 == ss * ss else k)).astype(np.float32)
                np.add.at(counts, pix, s_counts.reshape(pix.size, k, 4).sum(axis=1).astype(np.int32))
        geo = inputs.geometry
        extra = {"supersampled_pixels": int(mask.sum()), "supersample_rays": n_extra,
                 "polygon_hits": int(counts[:, 3].sum(dtype=np.int64)), "triangles": geo.n_triangles,
                 "bvh_nodes": geo.bvh_nodes, "supersampled": mask.reshape(h, w)}
        return rgba, depth, np.ascontiguousarray(counts[:, :3]), w * h + n_extra, extra
