"""The 3-D light-strength buffer of a light source (thesis §5.3.1, eq. 5.4).

Parallel illumination rays leave the light; along each ``β_out = β_in (1 - α)``
(eq. 5.4).  The rays step one slice at a time along the light's dominant axis, on a
grid sheared with the light (one ray per voxel column of the sheared grid), so a
ray's strength is never resampled on its way: opacities are resampled where it
crosses each slice, and the strengths once more at the voxels.  (Resampling the
previous slice's strengths at every slice instead would blur the shadows more with
every slice, a binomial blur of about sqrt(slices)/2 voxels.)  Rays that enter
through a side face start with their initial strength: 1, or a projected texture
(§5.3.2).

The caller permutes (and flips) the axes so that the light sits on the side of slice
0; the rays are shared by the threads (rows of rays, then rows of voxels, as work items).
"""

import math

import numba as nb
import numpy as np

from . import check, threads
from .work import first_item, next_item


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


@nb.njit(cache=True, inline="always")
def _bilinear0(img, s, r, c):
    """Bilinear value of slice s of img at (r, c); 0 outside the slice."""
    n1 = img.shape[1]
    n2 = img.shape[2]
    if r < 0.0 or c < 0.0 or r > n1 - 1.0 or c > n2 - 1.0:
        return 0.0
    r0 = min(int(r), n1 - 2) if n1 > 1 else 0
    c0 = min(int(c), n2 - 2) if n2 > 1 else 0
    r1 = min(r0 + 1, n1 - 1)
    c1 = min(c0 + 1, n2 - 1)
    fr = r - r0
    fc = c - c0
    return ((img[s, r0, c0] * (1 - fc) + img[s, r0, c1] * fc) * (1 - fr)
            + (img[s, r1, c0] * (1 - fc) + img[s, r1, c1] * fc) * fr)


@nb.njit(cache=True, nogil=True)
def _trace_light_rays(alpha, back_r, back_c, r_first, c_first, path_exp, tex, tmap, rays, ctl):
    """First pass of :func:`light_rays_kernel`: the rays of rows ``a`` of the sheared grid."""
    n0 = alpha.shape[0]
    na = rays.shape[1]
    nb_ = rays.shape[2]
    i0, i1 = first_item(ctl, na)
    while i0 < i1:
        for a in range(i0, i1):
            for b in range(nb_):
                r = r_first + a
                c = c_first + b
                beta = _initial(tex, tmap, -1.0, r + back_r, c + back_c)
                for s in range(n0):
                    al = _bilinear0(alpha, s, r - s * back_r, c - s * back_c)
                    if al >= 1.0:
                        beta = 0.0
                    elif al > 0.0:
                        beta *= math.exp(path_exp * math.log1p(-al))  # eq. 5.4 with eq. 5.1
                    rays[s, a, b] = beta
        i0, i1 = next_item(ctl, na)


@nb.njit(cache=True, nogil=True)
def _resample_light_rays(back_r, back_c, r_first, c_first, attenuate, tex, tmap, rays, out, ctl):
    """Second pass of :func:`light_rays_kernel`: β at the voxels of rows (s, r)."""
    n0, n1, n2 = out.shape
    na = rays.shape[1] if attenuate else 0
    nb_ = rays.shape[2]
    i0, i1 = first_item(ctl, n0 * n1)
    while i0 < i1:
        for row in range(i0, i1):
            s = row // n1
            r = row - s * n1
            for c in range(n2):
                if not attenuate:
                    out[s, r, c] = _initial(tex, tmap, s, r, c)
                    continue
                # this voxel's ray, in the sheared grid
                fa = r + s * back_r - r_first
                fb = c + s * back_c - c_first
                a0 = min(max(int(math.floor(fa)), 0), na - 2) if na > 1 else 0
                b0 = min(max(int(math.floor(fb)), 0), nb_ - 2) if nb_ > 1 else 0
                a1 = min(a0 + 1, na - 1)
                b1 = min(b0 + 1, nb_ - 1)
                wa = min(max(fa - a0, 0.0), 1.0)
                wb = min(max(fb - b0, 0.0), 1.0)
                out[s, r, c] = ((rays[s, a0, b0] * (1 - wb) + rays[s, a0, b1] * wb) * (1 - wa)
                                + (rays[s, a1, b0] * (1 - wb) + rays[s, a1, b1] * wb) * wa)
        i0, i1 = next_item(ctl, n0 * n1)


def light_rays_kernel(alpha, back_r, back_c, r_first, c_first, path_exp, attenuate, tex, tmap, rays, out):
    """Light strengths on the voxel grid from parallel illumination rays (eq. 5.4).

    One ray per point of a grid sheared along the light: ray (a, b) crosses slice s at
    ``(r, c) = (r_first + a - s back_r, c_first + b - s back_c)``, so it moves one
    slice away from the light per step and its strength is never resampled on the
    way (no blur accumulates over distance).  Opacities are resampled bilinearly at
    each crossing; the strengths are resampled once more, bilinearly, at each voxel.

    Parameters
    ----------
    alpha : (n0, n1, n2) float32
        Opacity per reference voxel, axes permuted so the light lies before slice 0.
    back_r, back_c : float
        Offset (rows, columns) of the point one slice back toward the light.
    r_first, c_first : float
        Row and column of ray (0, 0) in slice 0.
    path_exp : float
        Length of the illumination ray between slices in reference voxels: the
        opacity correction exponent (eq. 5.1).
    attenuate : bool
        Apply eq. 5.4 (shadows); False keeps the initial strengths (a projected texture
        without shadows).
    tex : (h, w) float32, tmap : (2, 4) float64
        Initial strengths (see ``_initial``); a (1, 1) texture is a constant.
    rays : (n0, na, nb) float32
        Work space: each ray's strength after each slice (unused without ``attenuate``).
    out : (n0, n1, n2) float32
        β at every voxel: the light left after passing it.
    """
    check.array("alpha", alpha, np.float32, 3, contiguous=False)
    check.array("tex", tex, np.float32, 2, contiguous=False)
    check.array("tmap", tmap, np.float64, (2, 4), contiguous=False)
    check.array("rays", rays, np.float32, 3, contiguous=False)
    check.array("out", out, np.float32, alpha.shape, contiguous=False)
    attenuate = bool(attenuate)
    if attenuate and rays.shape[0] != alpha.shape[0]:
        raise ValueError(f"rays: shape {rays.shape}, expected {alpha.shape[0]} slices")
    back_r, back_c, r_first, c_first, path_exp = (float(v) for v in (back_r, back_c, r_first, c_first, path_exp))
    if attenuate:
        threads.run(_trace_light_rays, (alpha, back_r, back_c, r_first, c_first, path_exp, tex, tmap, rays), block=1)
    threads.run(_resample_light_rays, (back_r, back_c, r_first, c_first, attenuate, tex, tmap, rays, out),
                block=max(1, 16384 // max(out.shape[2], 1)))


@nb.njit(cache=True, nogil=True)
def _sample_buffer(buf, voxels, shift, out, ctl):
    """Work items of :func:`sample_buffer_kernel` (see :mod:`.work`)."""
    nz, ny, nx = buf.shape
    i0_, i1_ = first_item(ctl, voxels.shape[0])
    while i0_ < i1_:
        for q in range(i0_, i1_):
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
        i0_, i1_ = next_item(ctl, voxels.shape[0])


def sample_buffer_kernel(buf, voxels, shift, out):
    """Trilinear light strength at listed voxels, read ``shift`` index units away (the bias).

    buf: (nz, ny, nx) float32; voxels: (m,) int64 flat indices into it; shift: (3,)
    float64 (x, y, z) index offset toward the light; out: (m,) float32.  Positions
    outside the grid are clamped to it.
    """
    check.array("buf", buf, np.float32, 3, contiguous=False)
    m = check.array("voxels", voxels, np.int64, 1, contiguous=False)
    check.array("shift", shift, np.float64, (3,), contiguous=False)
    check.array("out", out, np.float32, (m,), contiguous=False)
    if m and (voxels.min() < 0 or voxels.max() >= buf.size):
        raise ValueError(f"voxels: flat indices must lie in [0, {buf.size})")
    threads.run(_sample_buffer, (buf, voxels, shift, out), block=4096, direct=m <= 4096)


