"""The oblique clip plane: opacities removed behind a plane, and the cut capped as if the
removed half held air (the plane's analogue of the region of interest's cap, thesis
§2.4, fig. 2.14)."""

import numba as nb
import numpy as np

from . import check, threads
from .roi import ROI_ITEM, axis_neighbours, region_weight
from .voxel import table2d, table_rows
from .work import first_item, next_item


@nb.njit(cache=True, inline="always")
def _plane_distance(i, j, k, i2w, point, normal):
    """Signed distance ``(x - point) · normal`` of voxel (i, j, k)'s world point."""
    x = i2w[0, 0] * i + i2w[0, 1] * j + i2w[0, 2] * k + i2w[0, 3]
    y = i2w[1, 0] * i + i2w[1, 1] * j + i2w[1, 2] * k + i2w[1, 3]
    z = i2w[2, 0] * i + i2w[2, 1] * j + i2w[2, 2] * k + i2w[2, 3]
    return (x - point[0]) * normal[0] + (y - point[1]) * normal[1] + (z - point[2]) * normal[2]


@nb.njit(cache=True, nogil=True)
def _clip_scale(alpha, i2w, point, normal, width, zone_reach, out, zone, ctl):
    """Work items of :func:`clip_scale_kernel` (see :mod:`.work`)."""
    nz, ny, nx = alpha.shape
    i0_, i1_ = first_item(ctl, nz)
    while i0_ < i1_:
        for ku in range(i0_, i1_):
            k = np.int64(ku)
            for j in range(ny):
                for i in range(nx):
                    sd = _plane_distance(i, j, k, i2w, point, normal)
                    # the removed side is the "inside" of the half space sd < 0
                    out[k, j, i] = alpha[k, j, i] * (1.0 - region_weight(sd, width))
                    zone[k, j, i] = 1 if abs(sd) <= zone_reach else 0
        i0_, i1_ = next_item(ctl, nz)


def clip_scale_kernel(alpha, i2w, point, normal, width, zone_reach, out, zone):
    """Remove the opacity behind a plane: ``α (1 - w)``, ``w`` the smoothstep weight of
    the signed distance ``(x - point) · normal`` across ``width`` (world units), 1 on
    the removed side (§2.4's transition, for a half space), and mark the zone.

    alpha: (nz, ny, nx) float32 (a view of a padded volume is fine); i2w: (3, 4)
    index → world; point, normal: (3,) float64 world (normal of unit length, toward
    the kept side); zone_reach: distance from the plane (world units) within which a
    voxel counts as zone; out: (nz, ny, nx) float32 view to write; zone: (nz, ny, nx)
    uint8 out.
    """
    check.array("alpha", alpha, np.float32, 3, contiguous=False)
    _check_plane(i2w, point, normal)
    check.array("out", out, np.float32, alpha.shape, contiguous=False)
    check.array("zone", zone, np.uint8, alpha.shape, contiguous=False)
    threads.run(_clip_scale, (alpha, i2w, point, normal, float(width), float(zone_reach), out, zone), block=1)


@nb.njit(cache=True, inline="always")
def _blended(data, k, j, i, i2w, point, normal, width, f_air):
    r = region_weight(_plane_distance(i, j, k, i2w, point, normal), width)
    return (1.0 - r) * np.float64(data[k, j, i]) + r * f_air


@nb.njit(cache=True, inline="always")
def _blend_diff(data, k, j, i, axis, n, i2w, point, normal, width, f_air, fc):
    """Derivative of the blended data along one index axis (per voxel): two blended
    lookups, at the neighbours :func:`axis_neighbours` names."""
    if n == 1:
        return 0.0
    kl, jl, il, kh, jh, ih, lo, c, hi = axis_neighbours(k, j, i, axis, n)
    f_lo = _blended(data, kl, jl, il, i2w, point, normal, width, f_air) if lo != c else fc
    f_hi = _blended(data, kh, jh, ih, i2w, point, normal, width, f_air) if hi != c else fc
    return (f_hi - f_lo) / (hi - lo)


@nb.njit(cache=True, nogil=True)
def _clip_cap(data, zone, i2w, point, normal, width, f_air, sx, sy, sz, ref,
              lut, v0, v_scale, g_scale, clut, c0, c_scale, out_alpha, normals, base, ctl):
    """Work items of :func:`clip_cap_kernel` (see :mod:`.work`)."""
    nz, ny, nx = data.shape
    i0_, i1_ = first_item(ctl, zone.shape[0])
    while i0_ < i1_:
        for q in range(i0_, i1_):
            flat = zone[q]
            k = flat // (ny * nx)
            rem = flat - k * (ny * nx)
            j = rem // nx
            i = rem - j * nx
            fc = _blended(data, k, j, i, i2w, point, normal, width, f_air)
            gx = _blend_diff(data, k, j, i, 2, nx, i2w, point, normal, width, f_air, fc) / sx
            gy = _blend_diff(data, k, j, i, 1, ny, i2w, point, normal, width, f_air, fc) / sy
            gz = _blend_diff(data, k, j, i, 0, nz, i2w, point, normal, width, f_air, fc) / sz
            gm = np.sqrt(gx * gx + gy * gy + gz * gz)
            out_alpha[k, j, i] = table2d(lut, (fc - v0) * v_scale, gm * ref * g_scale)
            if gm > 0.0:
                normals[q, 0] = gx / gm
                normals[q, 1] = gy / gm
                normals[q, 2] = gz / gm
            else:
                normals[q, 0] = 0.0
                normals[q, 1] = 0.0
                normals[q, 2] = 0.0
            table_rows(clut, (fc - c0) * c_scale, q, base)
        i0_, i1_ = next_item(ctl, zone.shape[0])


def clip_cap_kernel(data, zone, i2w, point, normal, width, f_air, sx, sy, sz, ref,
                    lut, v0, v_scale, g_scale, clut, c0, c_scale, out_alpha, normals, base):
    """Classify and prepare for shading the zone voxels as if the removed half held air.

    The data are blended toward ``f_air`` by the removed weight ``w`` of
    :func:`clip_scale_kernel`: ``f' = (1 - w) f + w f_air``; each zone voxel's
    gradient of ``f'`` (central differences, one-sided on the border, divided by
    spacing), its opacity from the 2-D table at ``(f', |∇f'| ref)`` and its tissue
    color from ``clut`` at ``f'`` are what shading and compositing then use there
    (fig. 2.14's cap, along the plane).

    data: (nz, ny, nx) float32; zone: (m,) int64 flat indices; lut, v0, v_scale,
    g_scale: the opacity table; clut, c0, c_scale: the color table (nv, nc);
    out_alpha: (nz, ny, nx) float32 view to write; normals: (m, 3) float32 out;
    base: (m, nc) float32 out.
    """
    check.array("data", data, np.float32, 3, contiguous=False)
    m = check.array("zone", zone, np.int64, 1, contiguous=False)
    _check_plane(i2w, point, normal)
    check.array("lut", lut, (np.float32, np.float64), 2, contiguous=False)
    check.array("clut", clut, (np.float32, np.float64), 2, contiguous=False)
    check.array("out_alpha", out_alpha, np.float32, data.shape, contiguous=False)
    check.array("normals", normals, np.float32, (m, 3), contiguous=False)
    check.array("base", base, np.float32, (m, clut.shape[1]), contiguous=False)
    if m and (zone.min() < 0 or zone.max() >= data.size):
        raise ValueError(f"zone: flat indices must lie in [0, {data.size})")
    threads.run(_clip_cap, (data, zone, i2w, point, normal, float(width), float(f_air), float(sx), float(sy),
                            float(sz), float(ref), lut, v0, v_scale, g_scale, clut, c0, c_scale, out_alpha, normals,
                            base), block=ROI_ITEM, direct=m <= ROI_ITEM)


def _check_plane(i2w, point, normal):
    check.array("i2w", i2w, np.float64, (3, 4), contiguous=False)
    check.array("point", point, np.float64, (3,), contiguous=False)
    check.array("normal", normal, np.float64, (3,), contiguous=False)
