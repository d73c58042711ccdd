"""Per-block value ranges, and the opacity lookup that skips the blocks no window can
make visible.

A block is a run of :data:`BLOCK` voxels along x in one row (z, y).  Its value range
is data-only (computed once per volume); for an opacity table, a block whose whole
value range falls in table rows that are zero at every gradient magnitude has zero
opacity throughout, exactly, so a window change classifies only the other blocks
(and zeroes the skipped ones that were written before).
"""

import numba as nb
import numpy as np

from . import check, threads
from .work import first_item, next_item

BLOCK = 8  # voxels per block along x


@nb.njit(cache=True, nogil=True)
def _block_ranges(data, out, ctl):
    """Work items of :func:`block_ranges_kernel` (see :mod:`.work`)."""
    nz, ny, nx = data.shape
    nb_ = out.shape[2]
    i0_, i1_ = first_item(ctl, nz)
    while i0_ < i1_:
        for ku in range(i0_, i1_):
            k = np.int64(ku)
            for j in range(ny):
                for b in range(nb_):
                    lo = data[k, j, b * BLOCK]
                    hi = lo
                    for i in range(b * BLOCK + 1, min(b * BLOCK + BLOCK, nx)):
                        v = data[k, j, i]
                        if v < lo:
                            lo = v
                        if v > hi:
                            hi = v
                    out[k, j, b, 0] = lo
                    out[k, j, b, 1] = hi
        i0_, i1_ = next_item(ctl, nz)


def block_ranges_kernel(data, out):
    """The minimum and maximum value of each run of :data:`BLOCK` voxels along x.

    data: (nz, ny, nx) float32; out: (nz, ny, ceil(nx / BLOCK), 2) float32, written
    (minimum, maximum) per block.
    """
    check.array("data", data, np.float32, 3, contiguous=False)
    nz, ny, nx = data.shape
    check.array("out", out, np.float32, (nz, ny, -(-nx // BLOCK), 2))
    threads.run(_block_ranges, (data, out), block=1)


@nb.njit(cache=True, nogil=True, fastmath={"contract", "arcp", "nsz", "reassoc"})
def _lookup_blocks(data, gmag, lut, v0, v_scale, g_scale, ranges, rows_prefix, written, out, ctl):
    """Work items of :func:`lut2d_lookup_blocks_kernel` (see :mod:`.work`)."""
    nz, ny, nx = data.shape
    nv, ng = lut.shape
    nb_ = ranges.shape[2]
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
                for b in range(nb_):
                    # the table rows the block's values can interpolate (the same float32
                    # arithmetic as per voxel, monotonic in the value)
                    a_lo = min(max((ranges[k, j, b, 0] - v0f) * vsf, zero), amax)
                    a_hi = min(max((ranges[k, j, b, 1] - v0f) * vsf, zero), amax)
                    r_lo = min(int(a_lo), nv - 2)
                    r_hi = min(int(a_hi), nv - 2) + 1
                    e = min(b * BLOCK + BLOCK, nx)
                    if rows_prefix[r_hi + 1] == rows_prefix[r_lo]:
                        # every row it reads is zero: α = 0 throughout, exactly
                        if written[k, j, b]:
                            for i in range(b * BLOCK, e):
                                of[dst + i] = zero
                            written[k, j, b] = 0
                        continue
                    written[k, j, b] = 1
                    for i in range(b * BLOCK, e):
                        a = (df[src + i] - v0f) * vsf
                        g = gf[src + i] * gsf
                        a = min(max(a, zero), amax)
                        g = min(max(g, zero), bmax)
                        ia = min(int(a), nv - 2)
                        ib = min(int(g), ng - 2)
                        fa = a - np.float32(ia)
                        fb = g - np.float32(ib)
                        p = ia * ng + ib
                        lo = lf[p] + fb * (lf[p + 1] - lf[p])
                        hi = lf[p + ng] + fb * (lf[p + ng + 1] - lf[p + ng])
                        v = lo + fa * (hi - lo)
                        of[dst + i] = min(max(v, zero), one)
        i0_, i1_ = next_item(ctl, nz)


def lut2d_lookup_blocks_kernel(data, gmag, lut, v0, v_scale, g_scale, ranges, written, out):
    """Bilinear lookup of the (value, gradient magnitude) opacity table (eqs. 2.2–2.4)
    into the interior of a padded ``out``, skipping the blocks it leaves transparent.

    The result equals ``support.lut2d_lookup_padded_kernel``'s bit for bit.

    data, gmag: (nz, ny, nx) float32 C-contiguous; lut: (nv, ng) float32, nv, ng >= 2;
    ranges: :func:`block_ranges_kernel`'s (nz, ny, nb, 2); written: (nz, ny, nb) uint8,
    in and out: 1 where ``out`` may hold non-zero opacities of the block (all 1 for a
    fresh ``out``), updated; out: (nz + 2, ny + 2, nx + 2) float32 C-contiguous.
    """
    check.array("data", data, np.float32, 3)
    nz, ny, nx = data.shape
    check.array("gmag", gmag, np.float32, data.shape)
    check.array("lut", lut, np.float32, 2)
    if min(lut.shape) < 2:
        raise ValueError(f"lut: shape {lut.shape}, expected at least 2 x 2")
    nblocks = -(-nx // BLOCK)
    check.array("ranges", ranges, np.float32, (nz, ny, nblocks, 2))
    check.array("written", written, np.uint8, (nz, ny, nblocks))
    check.array("out", out, np.float32, (nz + 2, ny + 2, nx + 2))
    nonzero_rows = (lut > 0).any(axis=1)
    rows_prefix = np.concatenate([[0], np.cumsum(nonzero_rows)]).astype(np.int64)
    threads.run(_lookup_blocks, (data, gmag, lut, v0, v_scale, g_scale, ranges, rows_prefix, written, out),
                block=1)
