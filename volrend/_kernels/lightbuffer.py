"""The 3-D light-strength buffer of a light source (thesis §5.3.1, eq. 5.4).

Parallel illumination rays leave the light; along each ``β_out = β_in (1 - α)``
(eq. 5.4).  Instead of tracing every ray, the buffer is swept slice by slice along the
light's dominant axis: a voxel's incoming strength is the previous slice's strength
resampled bilinearly at the point one slice back toward the light, which is where its
illumination ray crossed that slice.  Rays that enter through a side face of the
volume start with their initial strength: 1, or a projected texture (§5.3.2).

The caller permutes (and flips) the axes so that the light sits on the side of slice
0 and the sweep runs over increasing slice index; each slice is parallel over rows.
"""

import math

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def _initial(tex, tmap, s, r, c):
    """Initial light strength β(u_s) where the ray through (s, r, c) starts (§5.3.2).

    tex: (h, w) float32 repeated over the light's plane; tmap: (2, 4) maps (s, r, c, 1)
    to texture coordinates (u, v) in units of one image.
    """
    th, tw = tex.shape
    if th == 1 and tw == 1:
        return np.float64(tex[0, 0])
    u = tmap[0, 0] * s + tmap[0, 1] * r + tmap[0, 2] * c + tmap[0, 3]
    v = tmap[1, 0] * s + tmap[1, 1] * r + tmap[1, 2] * c + tmap[1, 3]
    fx = (u - math.floor(u)) * tw - 0.5
    fy = (1.0 - (v - math.floor(v))) * th - 0.5
    x0 = int(math.floor(fx))
    y0 = int(math.floor(fy))
    wx = fx - x0
    wy = fy - y0
    x0 %= tw
    y0 %= th
    x1 = (x0 + 1) % tw
    y1 = (y0 + 1) % th
    return ((tex[y0, x0] * (1 - wx) + tex[y0, x1] * wx) * (1 - wy)
            + (tex[y1, x0] * (1 - wx) + tex[y1, x1] * wx) * wy)


@nb.njit(parallel=True, cache=True)
def light_sweep_kernel(alpha, back_r, back_c, path_exp, attenuate, tex, tmap, out):
    """Light strengths on the voxel grid, swept from the light's side (eq. 5.4).

    Parameters
    ----------
    alpha : (n0, n1, n2) float32
        Opacity per reference voxel, axes permuted so the light lies before slice 0.
    back_r, back_c : float
        Offset (rows, columns) of the point one slice back toward the light.
    path_exp : float
        Length of the illumination ray between slices in reference voxels: the
        opacity correction exponent (eq. 5.1).
    attenuate : bool
        Apply eq. 5.4 (shadows); False keeps the initial strengths (a projected texture
        without shadows).
    tex : (h, w) float32, tmap : (2, 4) float64
        Initial strengths (see ``_initial``); a (1, 1) texture is a constant.
    out : (n0, n1, n2) float32
        β after each voxel's own attenuation.
    """
    n0, n1, n2 = alpha.shape
    for s in range(n0):
        for r in nb.prange(n1):
            qr = r + back_r
            for c in range(n2):
                if not attenuate:
                    out[s, r, c] = _initial(tex, tmap, s, r, c)
                    continue
                qc = c + back_c
                if s == 0 or qr < 0.0 or qr > n1 - 1.0 or qc < 0.0 or qc > n2 - 1.0:
                    b_in = _initial(tex, tmap, s - 1.0, qr, qc)
                else:
                    r0 = min(int(qr), n1 - 2) if n1 > 1 else 0
                    c0 = min(int(qc), n2 - 2) if n2 > 1 else 0
                    r1 = min(r0 + 1, n1 - 1)
                    c1 = min(c0 + 1, n2 - 1)
                    fr = qr - r0
                    fc = qc - c0
                    b_in = ((out[s - 1, r0, c0] * (1 - fc) + out[s - 1, r0, c1] * fc) * (1 - fr)
                            + (out[s - 1, r1, c0] * (1 - fc) + out[s - 1, r1, c1] * fc) * fr)
                a = np.float64(alpha[s, r, c])
                if a >= 1.0:
                    out[s, r, c] = 0.0
                elif a > 0.0:
                    out[s, r, c] = b_in * math.exp(path_exp * math.log1p(-a))  # eq. 5.4 with eq. 5.1
                else:
                    out[s, r, c] = b_in


@nb.njit(parallel=True, cache=True)
def sample_buffer_kernel(buf, voxels, shift, out):
    """Trilinear light strength at listed voxels, read ``shift`` index units away (the bias).

    buf: (nz, ny, nx) float32; voxels: (m,) int64 flat indices into it; shift: (3,)
    float64 (x, y, z) index offset toward the light; out: (m,) float32.  Positions
    outside the grid are clamped to it.
    """
    nz, ny, nx = buf.shape
    for q in nb.prange(voxels.shape[0]):
        f = voxels[q]
        k = f // (ny * nx)
        rem = f - k * ny * nx
        j = rem // nx
        i = rem - j * nx
        x = min(max(i + shift[0], 0.0), nx - 1.0)
        y = min(max(j + shift[1], 0.0), ny - 1.0)
        z = min(max(k + shift[2], 0.0), nz - 1.0)
        i0 = min(int(x), nx - 2) if nx > 1 else 0
        j0 = min(int(y), ny - 2) if ny > 1 else 0
        k0 = min(int(z), nz - 2) if nz > 1 else 0
        i1 = min(i0 + 1, nx - 1)
        j1 = min(j0 + 1, ny - 1)
        k1 = min(k0 + 1, nz - 1)
        fx = x - i0
        fy = y - j0
        fz = z - k0
        c00 = buf[k0, j0, i0] * (1 - fx) + buf[k0, j0, i1] * fx
        c10 = buf[k0, j1, i0] * (1 - fx) + buf[k0, j1, i1] * fx
        c01 = buf[k1, j0, i0] * (1 - fx) + buf[k1, j0, i1] * fx
        c11 = buf[k1, j1, i0] * (1 - fx) + buf[k1, j1, i1] * fx
        c0 = c00 * (1 - fy) + c10 * fy
        c1 = c01 * (1 - fy) + c11 * fy
        out[q] = c0 * (1 - fz) + c1 * fz
