"""Region-of-interest opacity scaling and cap-off shading (thesis §2.4, figs. 2.13-2.14)."""

import numba as nb
import numpy as np

from . import check, threads
from .work import first_item, next_item
from .voxel import table2d, table_rows

ROI_ITEM = 4096  # voxels of a list per work item


@nb.njit(cache=True, inline="always")
def _box_distance(x, y, z, bmin, bmax):
    """Signed distance from (x, y, z) to an axis-aligned box: negative inside."""
    qx = max(bmin[0] - x, x - bmax[0])
    qy = max(bmin[1] - y, y - bmax[1])
    qz = max(bmin[2] - z, z - bmax[2])
    outside = np.sqrt(max(qx, 0.0) ** 2 + max(qy, 0.0) ** 2 + max(qz, 0.0) ** 2)
    inside = min(max(qx, max(qy, qz)), 0.0)
    return outside + inside


@nb.njit(cache=True, inline="always")
def region_weight(sd, width):
    """Weight of the selected side: 1 inside, 0 outside, smoothstep across ``width``."""
    if width <= 0.0:
        return 1.0 if sd <= 0.0 else 0.0
    t = 0.5 - sd / width
    if t <= 0.0:
        return 0.0
    if t >= 1.0:
        return 1.0
    return t * t * (3.0 - 2.0 * t)


@nb.njit(cache=True, inline="always")
def side_weight(i, j, k, i2w, bmin, bmax, width, inside):
    """Weight of the selected side of the box at voxel (i, j, k): 1 well inside it."""
    x = i2w[0, 0] * i + i2w[0, 1] * j + i2w[0, 2] * k + i2w[0, 3]
    y = i2w[1, 0] * i + i2w[1, 1] * j + i2w[1, 2] * k + i2w[1, 3]
    z = i2w[2, 0] * i + i2w[2, 1] * j + i2w[2, 2] * k + i2w[2, 3]
    sd = _box_distance(x, y, z, bmin, bmax)
    w = region_weight(sd, width)
    return (w if inside else 1.0 - w), sd


@nb.njit(cache=True, inline="always")
def _unflatten(flat, ny, nx):
    k = flat // (ny * nx)
    rem = flat - k * (ny * nx)
    j = rem // nx
    return k, j, rem - j * nx


@nb.njit(cache=True, nogil=True)
def _roi_scale(alpha, i2w, bmin, bmax, width, scale, inside, zone_reach, out, zone, ctl):
    """Work items of :func:`roi_scale_kernel` (see :mod:`.work`)."""
    nz, ny, nx = alpha.shape
    i0_, i1_ = first_item(ctl, nz)
    while i0_ < i1_:
        for ku in range(i0_, i1_):
            k = np.int64(ku)
            for j in range(ny):
                for i in range(nx):
                    w, sd = side_weight(i, j, k, i2w, bmin, bmax, width, inside)
                    a = alpha[k, j, i] * (1.0 + (scale - 1.0) * w)
                    if a > 1.0:
                        a = 1.0
                    out[k, j, i] = a
                    zone[k, j, i] = 1 if abs(sd) <= zone_reach else 0
        i0_, i1_ = next_item(ctl, nz)


def roi_scale_kernel(alpha, i2w, bmin, bmax, width, scale, inside, zone_reach, out, zone):
    """Scale opacities by ``1 + (scale - 1) w`` (§2.4) and mark the transition zone.

    alpha: (nz, ny, nx) float32 base opacity; i2w: (3, 4) index → world; bmin, bmax:
    (3,) world box; width: transition width (world units); inside: scale inside (True)
    or outside the box; zone_reach: distance from the box surface (world units) within
    which a voxel counts as zone; out: (nz, ny, nx) float32 (a view of a padded
    volume is fine); zone: (nz, ny, nx) uint8 out.
    """
    check.array("alpha", alpha, np.float32, 3, contiguous=False)
    _check_box(i2w, bmin, bmax)
    check.array("out", out, np.float32, alpha.shape, contiguous=False)
    check.array("zone", zone, np.uint8, alpha.shape, contiguous=False)
    threads.run(_roi_scale, (alpha, i2w, bmin, bmax, width, scale, inside, zone_reach, out, zone), block=1)


@nb.njit(cache=True, nogil=True)
def _cap_zone(data, zone, i2w, bmin, bmax, width, scale, inside, f_air, divisors, normal, axis_aligned, ref,
                    lut, v0, v_scale, g_scale, clut, c0, c_scale, out_alpha, normals, base, ctl):
    """Work items of :func:`cap_zone_kernel` (see :mod:`.work`)."""
    nz, ny, nx = data.shape
    i0_, i1_ = first_item(ctl, zone.shape[0])
    while i0_ < i1_:
        for q in range(i0_, i1_):
            k, j, i = _unflatten(zone[q], ny, nx)
            fc = _blended(data, k, j, i, i2w, bmin, bmax, width, scale, inside, f_air)
            di = _blend_diff(data, k, j, i, 2, nx, i2w, bmin, bmax, width, scale, inside, f_air, fc)
            dj = _blend_diff(data, k, j, i, 1, ny, i2w, bmin, bmax, width, scale, inside, f_air, fc)
            dk = _blend_diff(data, k, j, i, 0, nz, i2w, bmin, bmax, width, scale, inside, f_air, fc)
            if axis_aligned:
                gx = di / divisors[0]
                gy = dj / divisors[1]
                gz = dk / divisors[2]
            else:  # ∇f = A^-T ∇_index f (a skewed grid)
                gx = normal[0, 0] * di + normal[0, 1] * dj + normal[0, 2] * dk
                gy = normal[1, 0] * di + normal[1, 1] * dj + normal[1, 2] * dk
                gz = normal[2, 0] * di + normal[2, 1] * dj + normal[2, 2] * dk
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


def cap_zone_kernel(data, zone, i2w, bmin, bmax, width, scale, inside, f_air, ref,
                    lut, v0, v_scale, g_scale, clut, c0, c_scale, out_alpha, normals, base):
    """Classify and prepare for shading the zone voxels as if the removed region held air.

    The data are blended toward ``f_air`` by the removed fraction
    ``r = (1 - scale) w``: ``f' = (1 - r) f + r f_air``; each zone voxel's gradient of
    ``f'`` (index-space central differences, one-sided on the border, mapped to world
    through the inverse transpose of ``i2w``'s linear part: divided by spacing on an
    axis-aligned grid), its
    opacity from the 2-D table at ``(f', |∇f'| ref)`` and its tissue color from ``clut``
    at ``f'`` are what shading and compositing then use there (fig. 2.14).

    data: (nz, ny, nx) float32; zone: (m,) int64 flat indices; lut, v0, v_scale,
    g_scale: the opacity table; clut, c0, c_scale: the color table (nv, nc);
    out_alpha: (nz, ny, nx) float32 view to write; normals: (m, 3) float32 out;
    base: (m, nc) float32 out.
    """
    check.array("data", data, np.float32, 3, contiguous=False)
    m = check.array("zone", zone, np.int64, 1, contiguous=False)
    _check_box(i2w, bmin, bmax)
    check.array("lut", lut, (np.float32, np.float64), 2, contiguous=False)
    check.array("clut", clut, (np.float32, np.float64), 2, contiguous=False)
    check.array("out_alpha", out_alpha, np.float32, data.shape, contiguous=False)
    check.array("normals", normals, np.float32, (m, 3), contiguous=False)
    check.array("base", base, np.float32, (m, clut.shape[1]), contiguous=False)
    if m and (zone.min() < 0 or zone.max() >= data.size):
        raise ValueError(f"zone: flat indices must lie in [0, {data.size})")
    linear = np.ascontiguousarray(i2w[:, :3])
    divisors = np.ascontiguousarray(np.diag(linear))
    axis_aligned = bool(np.count_nonzero(linear - np.diag(divisors)) == 0)
    normal = np.ascontiguousarray(np.linalg.inv(linear).T)
    threads.run(_cap_zone, (data, zone, i2w, bmin, bmax, width, scale, inside, f_air, divisors, normal, axis_aligned,
                            ref, lut, v0, v_scale, g_scale, clut, c0, c_scale, out_alpha, normals, base),
                block=ROI_ITEM, direct=m <= ROI_ITEM)


@nb.njit(cache=True, inline="always")
def axis_neighbours(k, j, i, axis, n):
    """The voxels a central difference along ``axis`` (0: k, 1: j, 2: i; ``n`` voxels on
    it) reads, one-sided on the border: (k, j, i) low, (k, j, i) high, and the low, own
    and high coordinates on the axis.

    One pair of lookups after it, rather than a pair in each of three branches: the cap
    kernels inline the derivative three times, and the six copies of each lookup had
    made them take 6-11 s to compile on an empty cache (now 2.6-4.3 s, the same code
    per voxel)."""
    c = (k, j, i)[axis]
    lo = c - 1 if c > 0 else c
    hi = c + 1 if c < n - 1 else c
    kl, jl, il, kh, jh, ih = k, j, i, k, j, i
    if axis == 0:
        kl, kh = lo, hi
    elif axis == 1:
        jl, jh = lo, hi
    else:
        il, ih = lo, hi
    return kl, jl, il, kh, jh, ih, lo, c, hi


@nb.njit(cache=True, inline="always")
def _blended(data, k, j, i, i2w, bmin, bmax, width, scale, inside, f_air):
    w, _ = side_weight(i, j, k, i2w, bmin, bmax, width, inside)
    r = (1.0 - scale) * w
    if r < 0.0:
        r = 0.0
    return (1.0 - r) * np.float64(data[k, j, i]) + r * f_air


@nb.njit(cache=True, inline="always")
def _blend_diff(data, k, j, i, axis, n, i2w, bmin, bmax, width, scale, inside, f_air, fc):
    """Derivative of the blended data along one index axis (per voxel): two blended
    lookups, at the neighbours :func:`axis_neighbours` names."""
    if n == 1:
        return 0.0
    kl, jl, il, kh, jh, ih, lo, c, hi = axis_neighbours(k, j, i, axis, n)
    f_lo = _blended(data, kl, jl, il, i2w, bmin, bmax, width, scale, inside, f_air) if lo != c else fc
    f_hi = _blended(data, kh, jh, ih, i2w, bmin, bmax, width, scale, inside, f_air) if hi != c else fc
    return (f_hi - f_lo) / (hi - lo)


@nb.njit(cache=True, nogil=True)
def _roi_scale_list(alpha, voxels, voxels_padded, i2w, bmin, bmax, width, scale, inside, out, ctl):
    """Work items of :func:`roi_scale_list_kernel` (see :mod:`.work`)."""
    nz, ny, nx = alpha.shape
    i0_, i1_ = first_item(ctl, voxels.shape[0])
    while i0_ < i1_:
        for q in range(i0_, i1_):
            k, j, i = _unflatten(voxels[q], ny, nx)
            w, _ = side_weight(i, j, k, i2w, bmin, bmax, width, inside)
            a = alpha[k, j, i] * (1.0 + (scale - 1.0) * w)
            if a > 1.0:
                a = 1.0
            out[voxels_padded[q]] = a
        i0_, i1_ = next_item(ctl, voxels.shape[0])


def roi_scale_list_kernel(alpha, voxels, voxels_padded, i2w, bmin, bmax, width, scale, inside, out):
    """:func:`roi_scale_kernel` over a list of voxels (those that can have α > 0).

    alpha: (nz, ny, nx) float32; voxels, voxels_padded: (m,) int64 flat indices in the
    volume and in the one-voxel-padded output; out: padded volume, flattened (the
    caller zero-fills it, since α = 0 stays 0 whatever the scale).
    """
    check.array("alpha", alpha, np.float32, 3, contiguous=False)
    m = check.array("voxels", voxels, np.int64, 1, contiguous=False)
    check.array("voxels_padded", voxels_padded, np.int64, (m,), contiguous=False)
    _check_box(i2w, bmin, bmax)
    check.array("out", out, np.float32, 1, contiguous=False)
    threads.run(_roi_scale_list, (alpha, voxels, voxels_padded, i2w, bmin, bmax, width, scale, inside, out), block=ROI_ITEM,
                direct=m <= ROI_ITEM)


def _check_box(i2w, bmin, bmax):
    check.array("i2w", i2w, np.float64, (3, 4), contiguous=False)
    check.array("bmin", bmin, np.float64, (3,), contiguous=False)
    check.array("bmax", bmax, np.float64, (3,), contiguous=False)
