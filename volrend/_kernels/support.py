"""The support of the opacity volume: the voxels whose color the ray caster can read."""

import numba as nb
import numpy as np

from . import check, threads
from .voxel import VOXEL_ITEM, _octa_encode, table_rows
from .work import first_item, next_item


@nb.njit(cache=True, nogil=True)
def _support_xy(alpha, tmp, out, ctl):
    """First two passes (x into ``out``, then y into ``tmp``), one z slice per item."""
    nz, ny, nx = alpha.shape
    i0, i1 = first_item(ctl, nz)
    while i0 < i1:
        for ku in range(i0, i1):
            k = np.int64(ku)
            for j in range(ny):
                prev = 0
                cur = 1 if alpha[k, j, 0] > 0.0 else 0
                for i in range(nx):
                    nxt = 1 if (i + 1 < nx and alpha[k, j, i + 1] > 0.0) else 0
                    out[k, j, i] = prev | cur | nxt
                    prev = cur
                    cur = nxt
            for j in range(ny):
                for i in range(nx):
                    v = out[k, j, i]
                    if j > 0:
                        v |= out[k, j - 1, i]
                    if j + 1 < ny:
                        v |= out[k, j + 1, i]
                    tmp[k, j, i] = v
        i0, i1 = next_item(ctl, nz)


@nb.njit(cache=True, nogil=True)
def _support_z(tmp, out, ctl):
    """The z pass (``tmp`` into ``out``), one z slice per item."""
    nz, ny, nx = tmp.shape
    i0, i1 = first_item(ctl, nz)
    while i0 < i1:
        for ku in range(i0, i1):
            k = np.int64(ku)
            for j in range(ny):
                for i in range(nx):
                    v = tmp[k, j, i]
                    if k > 0:
                        v |= tmp[k - 1, j, i]
                    if k + 1 < nz:
                        v |= tmp[k + 1, j, i]
                    out[k, j, i] = v
        i0, i1 = next_item(ctl, nz)


def support_mask_separable_kernel(alpha, tmp, out):
    """``out`` = 1 where a voxel or one of its 26 neighbours has α > 0.

    The 3x3x3 dilation of ``α > 0`` done as three 3-tap passes (x, then y, then z: the
    z pass runs once the other two are done everywhere).
    alpha: (nz, ny, nx) float32 (any layout); tmp, out: (nz, ny, nx) uint8.
    """
    check.array("alpha", alpha, np.float32, 3, contiguous=False)
    check.array("tmp", tmp, np.uint8, alpha.shape, contiguous=False)
    check.array("out", out, np.uint8, alpha.shape, contiguous=False)
    threads.run(_support_xy, (alpha, tmp, out), block=1)
    threads.run(_support_z, (tmp, out), block=1)


@nb.njit(cache=True, nogil=True)
def _compact(mask, counts, flat, padded, ctl):
    """Work items of :func:`compact_kernel` (see :mod:`.work`)."""
    nz, ny, nx = mask.shape
    i0_, i1_ = first_item(ctl, nz)
    while i0_ < i1_:
        for ku in range(i0_, i1_):
            k = np.int64(ku)
            pos = counts[k]
            for j in range(ny):
                for i in range(nx):
                    if mask[k, j, i]:
                        flat[pos] = (k * ny + j) * nx + i
                        padded[pos] = ((k + 1) * (ny + 2) + j + 1) * (nx + 2) + i + 1
                        pos += 1
        i0_, i1_ = next_item(ctl, nz)


def compact_kernel(mask, counts, flat, padded):
    """Flat indices (plain and one-voxel padded) of the set voxels, slice by slice.

    mask: (nz, ny, nx) uint8; counts: (nz + 1,) int64 running totals of set voxels per
    slice (counts[k] = voxels before slice k); flat, padded: (counts[nz],) int64 out.
    """
    check.array("mask", mask, np.uint8, 3, contiguous=False)
    check.array("counts", counts, np.int64, (mask.shape[0] + 1,), contiguous=False)
    n = int(counts[-1])
    check.array("flat", flat, np.int64, (n,), contiguous=False)
    check.array("padded", padded, np.int64, (n,), contiguous=False)
    threads.run(_compact, (mask, counts, flat, padded), block=1)


@nb.njit(cache=True, nogil=True)
def _volume_normal_codes(grad, res, out, ctl):
    """Work items of :func:`volume_normal_codes_kernel` (see :mod:`.work`)."""
    nz, ny, nx, _ = grad.shape
    i0_, i1_ = first_item(ctl, nz)
    while i0_ < i1_:
        for ku in range(i0_, i1_):
            k = np.int64(ku)
            for j in range(ny):
                for i in range(nx):
                    x = np.float64(grad[k, j, i, 0])
                    y = np.float64(grad[k, j, i, 1])
                    z = np.float64(grad[k, j, i, 2])
                    if x == 0.0 and y == 0.0 and z == 0.0:
                        out[k, j, i] = res * res
                    else:
                        out[k, j, i] = _octa_encode(x, y, z, res)
        i0_, i1_ = next_item(ctl, nz)


def volume_normal_codes_kernel(grad, res, out):
    """Octahedral normal code of every voxel's gradient direction (data-only).

    grad: (nz, ny, nx, 3) float32; out: (nz, ny, nx) uint32; zero gradients get the
    extra code ``res * res`` (ambient only, §2.2.1).
    """
    check.array("grad", grad, np.float32, 4, contiguous=False)
    check.array("out", out, np.uint32, grad.shape[:3], contiguous=False)
    threads.run(_volume_normal_codes, (grad, res, out), block=1)


@nb.njit(cache=True, nogil=True)
def _gather_surface(data, codes_all, voxels, color_lut, v0, v_scale, codes, base, ctl):
    """Work items of :func:`gather_surface_kernel` (see :mod:`.work`)."""
    df = data.reshape(-1)
    cf = codes_all.reshape(-1)
    i0_, i1_ = first_item(ctl, voxels.shape[0])
    while i0_ < i1_:
        for q in range(i0_, i1_):
            flat = voxels[q]
            codes[q] = cf[flat]
            table_rows(color_lut, (np.float64(df[flat]) - v0) * v_scale, q, base)
        i0_, i1_ = next_item(ctl, voxels.shape[0])


def gather_surface_kernel(data, codes_all, voxels, color_lut, v0, v_scale, codes, base):
    """Tissue colors by value and normal codes of the listed voxels.

    data: (nz, ny, nx) float32; codes_all: (nz, ny, nx) uint32; voxels: (m,) int64;
    color_lut: (nv, nc), row ``(f - v0) * v_scale``; codes: (m,) uint32 out;
    base: (m, nc) float32 out.
    """
    check.array("data", data, np.float32, 3)
    check.array("codes_all", codes_all, np.uint32, data.shape)
    m = check.array("voxels", voxels, np.int64, 1, contiguous=False)
    check.array("color_lut", color_lut, (np.float32, np.float64), 2, contiguous=False)
    check.array("codes", codes, np.uint32, (m,), contiguous=False)
    check.array("base", base, np.float32, (m, color_lut.shape[1]), contiguous=False)
    threads.run(_gather_surface, (data, codes_all, voxels, color_lut, v0, v_scale, codes, base), block=VOXEL_ITEM,
                direct=m <= VOXEL_ITEM)


@nb.njit(cache=True, nogil=True, fastmath={"contract", "arcp", "nsz", "reassoc"})
def _lut2d_lookup_padded(data, gmag, lut, v0, v_scale, g_scale, out, ctl):
    """Work items of :func:`lut2d_lookup_padded_kernel` (see :mod:`.work`)."""
    nz, ny, nx = data.shape
    nv, ng = lut.shape
    amax = np.float32(nv - 1)
    bmax = np.float32(ng - 1)
    v0f = np.float32(v0)
    vsf = np.float32(v_scale)
    gsf = np.float32(g_scale)
    one = np.float32(1.0)
    zero = np.float32(0.0)
    df = data.reshape(-1)
    gf = gmag.reshape(-1)
    lf = lut.reshape(-1)
    of = out.reshape(-1)
    i0_, i1_ = first_item(ctl, nz)
    while i0_ < i1_:
        for ku in range(i0_, i1_):
            k = np.int64(ku)
            for j in range(ny):
                src = (k * ny + j) * nx
                dst = ((k + 1) * (ny + 2) + j + 1) * (nx + 2) + 1
                for i in range(nx):
                    a = (df[src + i] - v0f) * vsf
                    b = gf[src + i] * gsf
                    a = min(max(a, zero), amax)
                    b = min(max(b, zero), bmax)
                    ia = min(int(a), nv - 2)
                    ib = min(int(b), ng - 2)
                    fa = a - np.float32(ia)
                    fb = b - np.float32(ib)
                    p = ia * ng + ib
                    lo = lf[p] + fb * (lf[p + 1] - lf[p])
                    hi = lf[p + ng] + fb * (lf[p + ng + 1] - lf[p + ng])
                    v = lo + fa * (hi - lo)
                    of[dst + i] = min(max(v, zero), one)
        i0_, i1_ = next_item(ctl, nz)


def lut2d_lookup_padded_kernel(data, gmag, lut, v0, v_scale, g_scale, out):
    """Bilinear lookup of the (value, gradient magnitude) opacity table, eqs. 2.2–2.4.

    Same as ``voxel.lut2d_lookup_kernel`` but writes the interior of a one-voxel
    padded, C-contiguous ``out`` (nz + 2, ny + 2, nx + 2) directly, in float32.
    data, gmag: (nz, ny, nx) float32 C-contiguous; lut: (nv, ng) float32 with
    nv, ng >= 2.
    """
    check.array("data", data, np.float32, 3)
    nz, ny, nx = data.shape
    check.array("gmag", gmag, np.float32, data.shape)
    check.array("lut", lut, np.float32, 2)
    if min(lut.shape) < 2:
        raise ValueError(f"lut: shape {lut.shape}, expected at least 2 x 2")
    check.array("out", out, np.float32, (nz + 2, ny + 2, nx + 2))
    threads.run(_lut2d_lookup_padded, (data, gmag, lut, v0, v_scale, g_scale, out), block=1)


@nb.njit(cache=True, nogil=True)
def _column_sums(counts, part, ctl):
    """Work items of :func:`column_sums_kernel`: chunk ``ch`` of the rows into ``part[ch]``."""
    n = counts.shape[0]
    k = counts.shape[1]
    nchunk = part.shape[0]
    c0, c1 = first_item(ctl, nchunk)
    while c0 < c1:
        for ch in range(c0, c1):
            i0 = ch * n // nchunk
            i1 = (ch + 1) * n // nchunk
            if k == 3:
                # the ray counters: sums in registers, not through ``part`` (0.32 -> 0.15 ms for 512²)
                s0 = 0
                s1 = 0
                s2 = 0
                for i in range(i0, i1):
                    s0 += counts[i, 0]
                    s1 += counts[i, 1]
                    s2 += counts[i, 2]
                part[ch, 0] = s0
                part[ch, 1] = s1
                part[ch, 2] = s2
                continue
            for i in range(i0, i1):
                for j in range(k):
                    part[ch, j] += counts[i, j]
        c0, c1 = next_item(ctl, nchunk)


def column_sums_kernel(counts, out):
    """Column sums of an (n, k) int32 array into ``out`` (k,) int64.

    NumPy's ``counts.sum(axis=0)`` over a narrow array walks it column by column with
    strided loads (about 3.4 ms for a 512² frame's (262144, 3) ray counters); this is one
    pass over the rows, 64 chunks shared by the threads.
    """
    check.array("counts", counts, np.int32, 2, contiguous=False)
    check.array("out", out, np.int64, (counts.shape[1],), contiguous=False)
    part = np.zeros((64, counts.shape[1]), dtype=np.int64)
    threads.run(_column_sums, (counts, part), block=1, direct=counts.shape[0] <= 65536, per_frame=True)
    out[:] = part.sum(axis=0)


@nb.njit(cache=True)
def copy_rows_kernel(flat, dst, src):
    """``flat[dst[i]] = flat[src[i]]`` row by row (the padding copies of shaded voxels).

    flat: (n, k) float32; dst, src: (m,) int64, no row both a source and a destination.
    NumPy's fancy assignment took 0.19 ms for the 7.7 k padding rows of the CT head's bone
    voxels, each frame.
    """
    k = flat.shape[1]
    for i in range(dst.shape[0]):
        d = dst[i]
        s = src[i]
        for j in range(k):
            flat[d, j] = flat[s, j]
