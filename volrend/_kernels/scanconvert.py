"""3-D scan conversion of polygons onto the voxel grid (thesis §5.2.2).

Each polygon is represented by points spread evenly over its area (the caller makes
them); each point carries ``τ dA`` (the polygon's optical depth times the area it
stands for).  Convolving the polygon sheet with a 3-D Bartlett (tent) window ``K``
that integrates to 1 gives an optical density per voxel,

    σ(i) = Σ_points τ dA K(x_i - y),

whose integral across the sheet is ``τ = -ln(1 - αp)``: a ray crossing the sheet
perpendicularly keeps ``e^-τ = 1 - αp`` of its light (slanted rays see a thicker
slab, like a real sheet of gel).  Cost is proportional to polygon area.

The voxels are processed slice by slice (parallel over z slices), each slice reading
only the points within reach, so no two threads write the same voxel.
"""

import math

import numba as nb
import numpy as np

from . import check, threads
from .work import first_item, next_item


@nb.njit(cache=True, inline="always")
def _tent(d, h):
    """Bartlett window of half width h at offset d (peak 1)."""
    a = abs(d) / h
    return 1.0 - a if a < 1.0 else 0.0


@nb.njit(cache=True, nogil=True)
def _reach_mask(pts, slice_start, slice_end, reach, out, ctl):
    """Work items of :func:`reach_mask_kernel` (see :mod:`.work`)."""
    nz, ny, nx = out.shape
    i0_, i1_ = first_item(ctl, nz)
    while i0_ < i1_:
        for k in range(i0_, i1_):
            for p in range(slice_start[k], slice_end[k]):
                x = pts[p, 0]
                y = pts[p, 1]
                if abs(pts[p, 2] - k) >= reach[2]:
                    continue
                i0 = max(0, int(math.ceil(x - reach[0])))
                i1 = min(nx - 1, int(math.floor(x + reach[0])))
                j0 = max(0, int(math.ceil(y - reach[1])))
                j1 = min(ny - 1, int(math.floor(y + reach[1])))
                for j in range(j0, j1 + 1):
                    for i in range(i0, i1 + 1):
                        out[k, j, i] = 1
        i0_, i1_ = next_item(ctl, nz)


def reach_mask_kernel(pts, slice_start, slice_end, reach, out):
    """Mark the voxels within ``reach`` (index units per axis, (3,) x, y, z) of any point.

    pts: (P, 3) float64 (x, y, z) unpadded index coordinates, sorted by z;
    slice_start, slice_end: (nz,) int64 point range that can reach each slice;
    out: (nz, ny, nx) uint8, set to 1 where reached (not cleared first).
    """
    check.array("pts", pts, np.float64, (None, 3), contiguous=False)
    nz = check.array("out", out, np.uint8, 3, contiguous=False)
    check.array("slice_start", slice_start, np.int64, (nz,), contiguous=False)
    check.array("slice_end", slice_end, np.int64, (nz,), contiguous=False)
    check.array("reach", reach, np.float64, (3,), contiguous=False)
    threads.run(_reach_mask, (pts, slice_start, slice_end, reach, out), block=1)


@nb.njit(cache=True, nogil=True)
def _splat(pts, weight, ptri, tri_col, tri_n, slice_start, slice_end, half, half_wide, spacing, linear, skewed,
                 index_map, sigma, csum, tensor, wsum, ctl):
    """Work items of :func:`splat_kernel` (see :mod:`.work`)."""
    nz, ny, nx = index_map.shape
    norm = 1.0 / (half * half * half)  # the tent of half width h integrates to h per axis
    i0_, i1_ = first_item(ctl, nz)
    while i0_ < i1_:
        for k in range(i0_, i1_):
            for p in range(slice_start[k], slice_end[k]):
                if abs(k - pts[p, 2]) >= half_wide[2]:
                    continue
                wz = _tent((k - pts[p, 2]) * spacing[2], half)
                wzc = _tent(k - pts[p, 2], half_wide[2])
                x = pts[p, 0]
                y = pts[p, 1]
                i0 = max(0, int(math.ceil(x - half_wide[0])))
                i1 = min(nx - 1, int(math.floor(x + half_wide[0])))
                j0 = max(0, int(math.ceil(y - half_wide[1])))
                j1 = min(ny - 1, int(math.floor(y + half_wide[1])))
                tri = ptri[p]
                w = weight[p]
                n0 = tri_n[tri, 0]
                n1 = tri_n[tri, 1]
                n2 = tri_n[tri, 2]
                for j in range(j0, j1 + 1):
                    wy = _tent((j - y) * spacing[1], half)
                    wyc = _tent(j - y, half_wide[1])
                    for i in range(i0, i1 + 1):
                        q = index_map[k, j, i]
                        if q < 0:
                            continue
                        if not skewed:  # the window along the grid's axes
                            wx = _tent((i - x) * spacing[0], half)
                            wyw = wy
                            wzw = wz
                        else:  # a skewed grid: the window along the world axes of the offset
                            di = i - x
                            dj = j - y
                            dk = k - pts[p, 2]
                            wx = _tent(linear[0, 0] * di + linear[0, 1] * dj + linear[0, 2] * dk, half)
                            wyw = _tent(linear[1, 0] * di + linear[1, 1] * dj + linear[1, 2] * dk, half)
                            wzw = _tent(linear[2, 0] * di + linear[2, 1] * dj + linear[2, 2] * dk, half)
                        wxc = _tent(i - x, half_wide[0])
                        sigma[q] += w * norm * wx * wyw * wzw  # σ = τ ∫ K dA, Bartlett window
                        wc = w * wxc * wyc * wzc
                        if wc > 0.0:
                            wsum[q] += wc
                            csum[q, 0] += wc * tri_col[tri, 0]
                            csum[q, 1] += wc * tri_col[tri, 1]
                            csum[q, 2] += wc * tri_col[tri, 2]
                            tensor[q, 0] += wc * n0 * n0
                            tensor[q, 1] += wc * n1 * n1
                            tensor[q, 2] += wc * n2 * n2
                            tensor[q, 3] += wc * n0 * n1
                            tensor[q, 4] += wc * n0 * n2
                            tensor[q, 5] += wc * n1 * n2
        i0_, i1_ = next_item(ctl, nz)


def splat_kernel(pts, weight, ptri, tri_col, tri_n, slice_start, slice_end, half, half_wide, spacing, linear,
                 skewed, index_map, sigma, csum, tensor, wsum):
    """Accumulate optical density, colors and normal tensors of the points per voxel.

    Parameters
    ----------
    pts : (P, 3) float64
        Points on the polygons, unpadded index coordinates (x, y, z), sorted by z.
    weight : (P,) float64
        ``τ dA`` of each point (world area units).
    ptri : (P,) int64
        Triangle of each point; tri_col : (T, 3) base colors; tri_n : (T, 3) unit normals.
    slice_start, slice_end : (nz,) int64
        Point range that can reach each z slice (with the wide window).
    half : float
        Half width of the Bartlett window, world units.
    half_wide : (3,) float64
        Half width (index units per axis) of the wider window used for colors and
        normals, so that every voxel a ray can read next to the sheet has them.
    spacing : (3,) float64
        Voxel spacing x, y, z (world units): on an orthogonal grid the window runs
        along the grid's axes, the index offset along each times its spacing.
    linear : (3, 3) float64
        The grid's index → world linear part, used when ``skewed``: the window is then
        evaluated at each voxel's world offset from the point (along the world axes).
    skewed : bool
        The grid's axes are not at right angles.
    index_map : (nz, ny, nx) int64
        Compact index of each voxel (-1 outside the reached set).
    sigma : (m,) float64
        Optical density per world unit (accumulated).
    csum : (m, 3), tensor : (m, 6), wsum : (m,) float64
        Weighted color sums, weighted normal outer products (xx, yy, zz, xy, xz, yz),
        and weights (accumulated).
    """
    npts = check.array("pts", pts, np.float64, (None, 3), contiguous=False)
    check.array("weight", weight, np.float64, (npts,), contiguous=False)
    check.array("ptri", ptri, np.int64, (npts,), contiguous=False)
    nz = check.array("index_map", index_map, np.int64, 3, contiguous=False)
    check.array("slice_start", slice_start, np.int64, (nz,), contiguous=False)
    check.array("slice_end", slice_end, np.int64, (nz,), contiguous=False)
    m = check.array("sigma", sigma, np.float64, 1, contiguous=False)
    check.array("csum", csum, np.float64, (m, 3), contiguous=False)
    check.array("tensor", tensor, np.float64, (m, 6), contiguous=False)
    check.array("wsum", wsum, np.float64, (m,), contiguous=False)
    check.array("spacing", spacing, np.float64, (3,), contiguous=False)
    check.array("linear", linear, np.float64, (3, 3), contiguous=False)
    threads.run(_splat, (pts, weight, ptri, tri_col, tri_n, slice_start, slice_end, half, half_wide, spacing, linear,
                         bool(skewed), index_map, sigma, csum, tensor, wsum), block=1)


@nb.njit(cache=True, nogil=True)
def _finish(sigma, csum, tensor, wsum, ref_spacing, alpha, base, normals, ctl):
    """Work items of :func:`finish_kernel` (see :mod:`.work`)."""
    i0_, i1_ = first_item(ctl, sigma.shape[0])
    while i0_ < i1_:
        for q in range(i0_, i1_):
            alpha[q] = 1.0 - math.exp(-sigma[q] * ref_spacing)
            w = wsum[q]
            if w > 0.0:
                for c in range(3):
                    base[q, c] = csum[q, c] / w
                a = tensor[q, 0]
                b = tensor[q, 1]
                c_ = tensor[q, 2]
                d = tensor[q, 3]
                e = tensor[q, 4]
                f = tensor[q, 5]
                # start from the tensor's largest diagonal column
                if a >= b and a >= c_:
                    x, y, z = a, d, e
                elif b >= c_:
                    x, y, z = d, b, f
                else:
                    x, y, z = e, f, c_
                for _ in range(12):
                    nx_ = a * x + d * y + e * z
                    ny_ = d * x + b * y + f * z
                    nz_ = e * x + f * y + c_ * z
                    s = math.sqrt(nx_ * nx_ + ny_ * ny_ + nz_ * nz_)
                    if s == 0.0:
                        break
                    x = nx_ / s
                    y = ny_ / s
                    z = nz_ / s
                s = math.sqrt(x * x + y * y + z * z)
                if s > 0.0:
                    normals[q, 0] = x / s
                    normals[q, 1] = y / s
                    normals[q, 2] = z / s
                else:
                    normals[q, 0] = 0.0
                    normals[q, 1] = 0.0
                    normals[q, 2] = 0.0
            else:
                for c in range(3):
                    base[q, c] = 0.0
                    normals[q, c] = 0.0
        i0_, i1_ = next_item(ctl, sigma.shape[0])


def finish_kernel(sigma, csum, tensor, wsum, ref_spacing, alpha, base, normals):
    """Per reached voxel: opacity per reference voxel, mean color, dominant normal.

    ``α = 1 - exp(-σ · ref_spacing)``; the normal is the principal eigenvector of the
    weighted normal tensor (the sign of a polygon's normal does not matter: lighting
    is two-sided), found by power iteration.  alpha: (m,) float32; base, normals:
    (m, 3) float32.
    """
    m = check.array("sigma", sigma, np.float64, 1, contiguous=False)
    check.array("csum", csum, np.float64, (m, 3), contiguous=False)
    check.array("tensor", tensor, np.float64, (m, 6), contiguous=False)
    check.array("wsum", wsum, np.float64, (m,), contiguous=False)
    check.array("alpha", alpha, np.float32, (m,), contiguous=False)
    check.array("base", base, np.float32, (m, 3), contiguous=False)
    check.array("normals", normals, np.float32, (m, 3), contiguous=False)
    threads.run(_finish, (sigma, csum, tensor, wsum, ref_spacing, alpha, base, normals), block=4096,
                direct=m <= 4096)


@nb.njit(cache=True, nogil=True)
def _matte_opacity(alpha_padded, idx_padded, alpha_g, out, ctl):
    """Work items of :func:`matte_opacity_kernel` (see :mod:`.work`)."""
    af = alpha_padded.reshape(-1)
    of = out.reshape(-1)
    i0_, i1_ = first_item(ctl, idx_padded.shape[0])
    while i0_ < i1_:
        for q in range(i0_, i1_):
            p = idx_padded[q]
            av = af[p]
            ag = alpha_g[q]
            of[p] = ag + av * (1.0 - ag)
        i0_, i1_ = next_item(ctl, idx_padded.shape[0])


def matte_opacity_kernel(alpha_padded, idx_padded, alpha_g, out):
    """Composite opacity ``αc = αg + αv (1 - αg)`` at the polygon voxels (volume matting).

    The same for "over" and "under" (the over operator's opacity is symmetric).
    alpha_padded, out: (nz + 2, ny + 2, nx + 2) float32 (out starts as a copy of
    alpha_padded); idx_padded: (m,) int64; alpha_g: (m,) float32.
    """
    check.array("alpha_padded", alpha_padded, np.float32, 3)
    m = check.array("idx_padded", idx_padded, np.int64, 1, contiguous=False)
    check.array("alpha_g", alpha_g, np.float32, (m,), contiguous=False)
    check.array("out", out, np.float32, alpha_padded.shape)
    threads.run(_matte_opacity, (alpha_padded, idx_padded, alpha_g, out), block=4096, direct=m <= 4096)


@nb.njit(cache=True, nogil=True)
def _matte_color(alpha_padded, idx_padded, in_volume, alpha_g, color_g, over, color, ctl):
    """Work items of :func:`matte_color_kernel` (see :mod:`.work`)."""
    af = alpha_padded.reshape(-1)
    nc = color.shape[3]
    cf = color.reshape(-1)
    i0_, i1_ = first_item(ctl, idx_padded.shape[0])
    while i0_ < i1_:
        for q in range(i0_, i1_):
            p = idx_padded[q]
            av = np.float64(af[p]) if in_volume[q] else 0.0
            ag = np.float64(alpha_g[q])
            ac = ag + av * (1.0 - ag)
            for c in range(nc):
                cg = color_g[q, c]
                if ac <= 0.0:
                    if not in_volume[q]:
                        cf[p * nc + c] = cg  # read only next to the sheet: its color
                    continue  # next to the volume's surfaces: keep the volume's color
                cv = cf[p * nc + c] if in_volume[q] else 0.0
                if over:
                    val = (ag * cg + (1.0 - ag) * av * cv) / ac
                else:
                    val = (av * cv + (1.0 - av) * ag * cg) / ac
                cf[p * nc + c] = min(1.0, val)
        i0_, i1_ = next_item(ctl, idx_padded.shape[0])


def matte_color_kernel(alpha_padded, idx_padded, in_volume, alpha_g, color_g, over, color):
    """Composite color at the polygon voxels (Porter-Duff over, thesis §5.2.2).

    over: ``Ĉc = αg Cg + (1 - αg) αv Cv``; under: ``Ĉc = αv Cv + (1 - αv) αg Cg``;
    ``Cc = Ĉc / αc``.  Where ``αc = 0`` (a voxel that trilinear interpolation reads
    next to a surface) the volume's color is kept if the volume shaded it, else the
    polygon's: the ray caster interpolates colors and opacities separately, so such a
    voxel must carry the color of the surface it borders.  Voxels outside the volume's
    shaded set (``in_volume[q] == 0``) take the polygon color.

    alpha_padded: (nz + 2, ny + 2, nx + 2) float32, the volume's opacity (after the
    region of interest); color: padded (..., nc) float32, updated in place;
    color_g: (m, nc) float32 shaded polygon colors.
    """
    check.array("alpha_padded", alpha_padded, np.float32, 3)
    m = check.array("idx_padded", idx_padded, np.int64, 1, contiguous=False)
    check.array("in_volume", in_volume, (np.uint8, np.bool_), (m,), contiguous=False)
    check.array("alpha_g", alpha_g, np.float32, (m,), contiguous=False)
    check.array("color", color, np.float32, alpha_padded.shape + (None,))
    check.array("color_g", color_g, np.float32, (m, color.shape[3]), contiguous=False)
    threads.run(_matte_color, (alpha_padded, idx_padded, in_volume, alpha_g, color_g, bool(over), color), block=4096,
                direct=m <= 4096)


