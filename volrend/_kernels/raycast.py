"""The ray-casting kernel: brute force (ch. 2) and hierarchical enumeration (§3.2.1).

One kernel serves both paths so that they draw samples on exactly the same lattice:
sample ``k`` of a ray lies at distance ``t = k * step`` from the camera plane
(orthographic) or the eye (perspective).  The hierarchical path skips empty pyramid
cells but never moves a sample, so with ``eps = 0`` its image equals the brute-force
image.  Rays are given as a list of flat pixel indices, so callers (the adaptive
image sampler of ch. 4) can cast any subset in one call.
"""

import math

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def _clampi(v, lo, hi):
    if v < lo:
        return lo
    if v > hi:
        return hi
    return v


@nb.njit(cache=True, inline="always")
def _slab(o, d, lo, hi, t0, t1):
    """Intersect [t0, t1] with the parameter interval where lo <= o + t d <= hi."""
    if d == 0.0:
        if o < lo or o > hi:
            return 1.0, 0.0
        return t0, t1
    ta = (lo - o) / d
    tb = (hi - o) / d
    if ta > tb:
        ta, tb = tb, ta
    if ta > t0:
        t0 = ta
    if tb < t1:
        t1 = tb
    return t0, t1


@nb.njit(cache=True, inline="always")
def _cell_exit(o, d, lo, hi):
    if d > 0.0:
        return (hi - o) / d
    if d < 0.0:
        return (lo - o) / d
    return np.inf


@nb.njit(parallel=True, cache=True)
def cast_rays_kernel(vol, pyr, pdims, poffs, use_pyr,
                     cam, w2i, width, height, pixels,
                     step, step_exp, eps, bg, cue,
                     out_rgba, out_depth, out_counts, block):
    """Cast the rays of ``pixels`` and composite them front to back (eq. 2.11).

    Parameters (arrays and scalars only)
    ----------
    vol : (nz, ny, nx, 1 + nc) float32
        Packed opacity (channel 0) and shaded color (channels 1..nc), nc = 1 or 3.
    pyr : (total,) uint8
        All pyramid levels, flattened one after the other (eqs. 3.1a-b).
    pdims : (L, 3) int64
        Cell counts (z, y, x) of each level; level 0 has n + 1 cells per axis.
    poffs : (L,) int64
        Offset of each level in ``pyr``.
    use_pyr : bool
        Hierarchical enumeration on (True) or brute force (False).
    cam : (15,) float64
        Eye/plane position (3), forward (3), right (3), up (3), half width, half height
        (world units at unit distance for perspective), perspective flag.
    w2i : (3, 4) float64
        World to continuous index (i, j, k) transform.
    width, height : int
        Image size in pixels.
    pixels : (npix,) int64
        Flat pixel indices ``y * width + x`` (row 0 at the top) to cast.
    step : float
        Sample spacing along the ray in world units.
    step_exp : float
        Step in units of the reference voxel: opacity correction exponent (eq. 5.1).
    eps : float
        Adaptive termination: stop once accumulated α >= 1 - eps (§3.2.2).
    bg : (3,) float64
        Opaque background color.
    cue : (4,) float64
        Depth cue k1, k2, nearest and farthest perpendicular distance (eq. 2.1).
    out_rgba : (npix, 4) float32
        Composited color over the background, and the accumulated volume opacity.
    out_depth : (npix,) float32
        Perpendicular distance from the camera plane of the first sample with α > 0,
        ``inf`` where there is none.
    out_counts : (npix, 3) int32
        Samples drawn, samples with α > 0, pyramid cells visited.
    block : int
        Rays per parallel work item.
    """
    nz, ny, nx, nch = vol.shape
    nc = nch - 1
    nlev = pdims.shape[0]
    npix = pixels.shape[0]
    nblocks = (npix + block - 1) // block
    persp = cam[14] > 0.5
    k1c = cue[0]
    k2c = cue[1]
    dnear = cue[2]
    drange = cue[3] - cue[2]
    if drange <= 0.0:
        drange = 1.0
    use_cue = k2c != 0.0 or k1c != 1.0
    hi_x = nx - 0.5
    hi_y = ny - 0.5
    hi_z = nz - 0.5
    term = 1.0 - eps
    for b in nb.prange(nblocks):
        col = np.zeros(3)
        for r in range(b * block, min(npix, (b + 1) * block)):
            pix = pixels[r]
            py = pix // width
            px = pix - py * width
            u = ((px + 0.5) / width) * 2.0 - 1.0
            v = 1.0 - ((py + 0.5) / height) * 2.0
            if persp:
                ow0 = cam[0]
                ow1 = cam[1]
                ow2 = cam[2]
                dw0 = cam[3] + u * cam[12] * cam[6] + v * cam[13] * cam[9]
                dw1 = cam[4] + u * cam[12] * cam[7] + v * cam[13] * cam[10]
                dw2 = cam[5] + u * cam[12] * cam[8] + v * cam[13] * cam[11]
                dn = math.sqrt(dw0 * dw0 + dw1 * dw1 + dw2 * dw2)
                dw0 /= dn
                dw1 /= dn
                dw2 /= dn
            else:
                ow0 = cam[0] + u * cam[12] * cam[6] + v * cam[13] * cam[9]
                ow1 = cam[1] + u * cam[12] * cam[7] + v * cam[13] * cam[10]
                ow2 = cam[2] + u * cam[12] * cam[8] + v * cam[13] * cam[11]
                dw0 = cam[3]
                dw1 = cam[4]
                dw2 = cam[5]
            cosf = dw0 * cam[3] + dw1 * cam[4] + dw2 * cam[5]
            ox = w2i[0, 0] * ow0 + w2i[0, 1] * ow1 + w2i[0, 2] * ow2 + w2i[0, 3]
            oy = w2i[1, 0] * ow0 + w2i[1, 1] * ow1 + w2i[1, 2] * ow2 + w2i[1, 3]
            oz = w2i[2, 0] * ow0 + w2i[2, 1] * ow1 + w2i[2, 2] * ow2 + w2i[2, 3]
            dx = w2i[0, 0] * dw0 + w2i[0, 1] * dw1 + w2i[0, 2] * dw2
            dy = w2i[1, 0] * dw0 + w2i[1, 1] * dw1 + w2i[1, 2] * dw2
            dz = w2i[2, 0] * dw0 + w2i[2, 1] * dw1 + w2i[2, 2] * dw2
            t0 = 0.0
            t1 = np.inf
            t0, t1 = _slab(ox, dx, -0.5, hi_x, t0, t1)
            t0, t1 = _slab(oy, dy, -0.5, hi_y, t0, t1)
            t0, t1 = _slab(oz, dz, -0.5, hi_z, t0, t1)
            col[0] = 0.0
            col[1] = 0.0
            col[2] = 0.0
            acc = 0.0
            depth = np.inf
            n_drawn = 0
            n_nonzero = 0
            n_cells = 0
            if t1 >= t0:
                k = int(math.ceil(t0 / step))
                klast = int(math.floor(t1 / step))
                m = 0
                while k <= klast:
                    t = k * step
                    sx = ox + t * dx
                    sy = oy + t * dy
                    sz = oz + t * dz
                    fx0 = math.floor(sx)
                    fy0 = math.floor(sy)
                    fz0 = math.floor(sz)
                    ix = int(fx0)
                    iy = int(fy0)
                    iz = int(fz0)
                    if use_pyr:
                        c0x = _clampi(ix + 1, 0, nx)
                        c0y = _clampi(iy + 1, 0, ny)
                        c0z = _clampi(iz + 1, 0, nz)
                        cx = c0x >> m
                        cy = c0y >> m
                        cz = c0z >> m
                        occ = pyr[poffs[m] + (cz * pdims[m, 1] + cy) * pdims[m, 2] + cx]
                        n_cells += 1
                        while occ != 0 and m > 0:
                            m -= 1
                            cx = c0x >> m
                            cy = c0y >> m
                            cz = c0z >> m
                            occ = pyr[poffs[m] + (cz * pdims[m, 1] + cy) * pdims[m, 2] + cx]
                            n_cells += 1
                        if occ == 0:
                            while m + 1 < nlev:
                                px2 = cx >> 1
                                py2 = cy >> 1
                                pz2 = cz >> 1
                                n_cells += 1
                                if pyr[poffs[m + 1] + (pz2 * pdims[m + 1, 1] + py2) * pdims[m + 1, 2] + px2] != 0:
                                    break
                                m += 1
                                cx = px2
                                cy = py2
                                cz = pz2
                            size = 1 << m
                            te = _cell_exit(ox, dx, cx * size - 1.0, (cx + 1) * size - 1.0)
                            ty = _cell_exit(oy, dy, cy * size - 1.0, (cy + 1) * size - 1.0)
                            if ty < te:
                                te = ty
                            tz = _cell_exit(oz, dz, cz * size - 1.0, (cz + 1) * size - 1.0)
                            if tz < te:
                                te = tz
                            kn = int(math.ceil(te / step))
                            if kn <= k:
                                kn = k + 1
                            k = kn
                            continue
                    n_drawn += 1
                    wx = sx - fx0
                    wy = sy - fy0
                    wz = sz - fz0
                    x0 = _clampi(ix, 0, nx - 1)
                    x1 = _clampi(ix + 1, 0, nx - 1)
                    y0 = _clampi(iy, 0, ny - 1)
                    y1 = _clampi(iy + 1, 0, ny - 1)
                    z0 = _clampi(iz, 0, nz - 1)
                    z1 = _clampi(iz + 1, 0, nz - 1)
                    w000 = (1.0 - wx) * (1.0 - wy) * (1.0 - wz)
                    w100 = wx * (1.0 - wy) * (1.0 - wz)
                    w010 = (1.0 - wx) * wy * (1.0 - wz)
                    w110 = wx * wy * (1.0 - wz)
                    w001 = (1.0 - wx) * (1.0 - wy) * wz
                    w101 = wx * (1.0 - wy) * wz
                    w011 = (1.0 - wx) * wy * wz
                    w111 = wx * wy * wz
                    a = (w000 * vol[z0, y0, x0, 0] + w100 * vol[z0, y0, x1, 0]
                         + w010 * vol[z0, y1, x0, 0] + w110 * vol[z0, y1, x1, 0]
                         + w001 * vol[z1, y0, x0, 0] + w101 * vol[z1, y0, x1, 0]
                         + w011 * vol[z1, y1, x0, 0] + w111 * vol[z1, y1, x1, 0])
                    if a > 0.0:
                        n_nonzero += 1
                        if depth == np.inf:
                            depth = t * cosf
                        if a >= 1.0:
                            a = 1.0
                        elif step_exp != 1.0:
                            a = -math.expm1(step_exp * math.log1p(-a))  # eq. 5.1
                        wgt = a * (1.0 - acc)
                        if use_cue:
                            wgt /= k1c + k2c * ((t * cosf - dnear) / drange)  # eq. 2.1 depth cue
                        for c in range(nc):
                            cc = (w000 * vol[z0, y0, x0, 1 + c] + w100 * vol[z0, y0, x1, 1 + c]
                                  + w010 * vol[z0, y1, x0, 1 + c] + w110 * vol[z0, y1, x1, 1 + c]
                                  + w001 * vol[z1, y0, x0, 1 + c] + w101 * vol[z1, y0, x1, 1 + c]
                                  + w011 * vol[z1, y1, x0, 1 + c] + w111 * vol[z1, y1, x1, 1 + c])
                            col[c] += cc * wgt  # eq. 2.11
                        acc += a * (1.0 - acc)  # eq. 2.11
                        if acc >= term:
                            break
                    k += 1
            if nc == 1:
                col[1] = col[0]
                col[2] = col[0]
            rem = 1.0 - acc
            for c in range(3):
                val = col[c] + rem * bg[c]
                if val > 1.0:
                    val = 1.0
                if val < 0.0:
                    val = 0.0
                out_rgba[r, c] = val
            out_rgba[r, 3] = acc
            out_depth[r] = depth
            out_counts[r, 0] = n_drawn
            out_counts[r, 1] = n_nonzero
            out_counts[r, 2] = n_cells
