"""The pyramid of binary volumes (§3.2.1, eqs. 3.1a-b)."""

import numba as nb
import numpy as np


@nb.njit(parallel=True, cache=True)
def level0_kernel(alpha, out):
    """Level 0: cell (c_z, c_y, c_x) is 1 if any of its 8 corner voxels has α > 0 (eq. 3.1a).

    alpha: (nz, ny, nx) view of the opacity; out: (nz + 1, ny + 1, nx + 1) uint8.  Cell c
    spans index coordinates [c - 1, c] on each axis; corners are clamped to the volume,
    which matches the ray caster's clamped trilinear interpolation.
    """
    nz, ny, nx = alpha.shape
    for czu in nb.prange(nz + 1):
        cz = np.int64(czu)
        z0 = cz - 1 if cz > 0 else 0
        z1 = cz if cz < nz else nz - 1
        for cy in range(ny + 1):
            y0 = cy - 1 if cy > 0 else 0
            y1 = cy if cy < ny else ny - 1
            for cx in range(nx + 1):
                x0 = cx - 1 if cx > 0 else 0
                x1 = cx if cx < nx else nx - 1
                v = 0
                if (alpha[z0, y0, x0] > 0 or alpha[z0, y0, x1] > 0 or alpha[z0, y1, x0] > 0
                        or alpha[z0, y1, x1] > 0 or alpha[z1, y0, x0] > 0 or alpha[z1, y0, x1] > 0
                        or alpha[z1, y1, x0] > 0 or alpha[z1, y1, x1] > 0):
                    v = 1
                out[cz, cy, cx] = v


@nb.njit(parallel=True, cache=True)
def coarsen_kernel(child, out):
    """Level m: cell is 1 if any of its (up to) 8 children at level m - 1 is (eq. 3.1b)."""
    cz_n, cy_n, cx_n = child.shape
    oz, oy, ox = out.shape
    for z in nb.prange(oz):
        for y in range(oy):
            for x in range(ox):
                v = 0
                for dz in range(2):
                    zz = 2 * z + dz
                    if zz >= cz_n:
                        continue
                    for dy in range(2):
                        yy = 2 * y + dy
                        if yy >= cy_n:
                            continue
                        for dx in range(2):
                            xx = 2 * x + dx
                            if xx < cx_n and child[zz, yy, xx] != 0:
                                v = 1
                out[z, y, x] = v
