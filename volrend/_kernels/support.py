"""The support of the opacity volume: the voxels whose color the ray caster can read."""

import numba as nb
import numpy as np


@nb.njit(parallel=True, cache=True)
def support_mask_separable_kernel(alpha, tmp, out):
    """``out`` = 1 where a voxel or one of its 26 neighbours has α > 0.

    The 3x3x3 dilation of ``α > 0`` done as three 3-tap passes (x, then y, then z).
    alpha: (nz, ny, nx) float32 (any layout); tmp, out: (nz, ny, nx) uint8.
    """
    nz, ny, nx = alpha.shape
    for ku in nb.prange(nz):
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
    for ku in nb.prange(nz):
        k = np.int64(ku)
        for j in range(ny):
            for i in range(nx):
                v = tmp[k, j, i]
                if k > 0:
                    v |= tmp[k - 1, j, i]
                if k + 1 < nz:
                    v |= tmp[k + 1, j, i]
                out[k, j, i] = v


@nb.njit(parallel=True, cache=True)
def compact_kernel(mask, counts, flat, padded):
    """Flat indices (plain and one-voxel padded) of the set voxels, slice by slice.

    mask: (nz, ny, nx) uint8; counts: (nz + 1,) int64 running totals of set voxels per
    slice (counts[k] = voxels before slice k); flat, padded: (counts[nz],) int64 out.
    """
    nz, ny, nx = mask.shape
    for ku in nb.prange(nz):
        k = np.int64(ku)
        pos = counts[k]
        for j in range(ny):
            for i in range(nx):
                if mask[k, j, i]:
                    flat[pos] = (k * ny + j) * nx + i
                    padded[pos] = ((k + 1) * (ny + 2) + j + 1) * (nx + 2) + i + 1
                    pos += 1
