"""Per-voxel kernels: gradient (§2.2.1), opacity lookup (eqs. 2.2–2.4), shading (eq. 2.1).

Kernels take arrays and scalars only; the validating wrappers live in
``volrend.classify`` and ``volrend.shade``.  Every loop runs in parallel over z slices.
"""

import numba as nb
import numpy as np


@nb.njit(parallel=True, cache=True, fastmath=False)
def gradient_kernel(data, sx, sy, sz, out):
    """Central differences divided by spacing; one-sided on the border (§2.2.1).

    data: (nz, ny, nx) float32; out: (nz, ny, nx, 3) float32 as (gx, gy, gz) per world unit.
    An axis of length 1 has zero derivative.
    """
    nz, ny, nx = data.shape
    for k in nb.prange(nz):
        for j in range(ny):
            for i in range(nx):
                # x
                if nx == 1:
                    gx = 0.0
                elif i == 0:
                    gx = (data[k, j, 1] - data[k, j, 0]) / sx
                elif i == nx - 1:
                    gx = (data[k, j, nx - 1] - data[k, j, nx - 2]) / sx
                else:
                    gx = 0.5 * (data[k, j, i + 1] - data[k, j, i - 1]) / sx
                if ny == 1:
                    gy = 0.0
                elif j == 0:
                    gy = (data[k, 1, i] - data[k, 0, i]) / sy
                elif j == ny - 1:
                    gy = (data[k, ny - 1, i] - data[k, ny - 2, i]) / sy
                else:
                    gy = 0.5 * (data[k, j + 1, i] - data[k, j - 1, i]) / sy
                if nz == 1:
                    gz = 0.0
                elif k == 0:
                    gz = (data[1, j, i] - data[0, j, i]) / sz
                elif k == nz - 1:
                    gz = (data[nz - 1, j, i] - data[nz - 2, j, i]) / sz
                else:
                    gz = 0.5 * (data[k + 1, j, i] - data[k - 1, j, i]) / sz
                out[k, j, i, 0] = gx
                out[k, j, i, 1] = gy
                out[k, j, i, 2] = gz


@nb.njit(parallel=True, cache=True)
def gradient_magnitude_kernel(grad, scale, out):
    """|∇f| times ``scale`` (world units per reference voxel) per voxel."""
    nz, ny, nx, _ = grad.shape
    for k in nb.prange(nz):
        for j in range(ny):
            for i in range(nx):
                gx = np.float64(grad[k, j, i, 0])
                gy = np.float64(grad[k, j, i, 1])
                gz = np.float64(grad[k, j, i, 2])
                out[k, j, i] = np.sqrt(gx * gx + gy * gy + gz * gz) * scale


@nb.njit(parallel=True, cache=True)
def lut2d_lookup_kernel(data, gmag, lut, v0, v_scale, g_scale, out):
    """Bilinear lookup of a 2-D table over (value, gradient magnitude).

    lut: (nv, ng) float32 sampled at value v0 + a / v_scale and gradient b / g_scale.
    Outside the table the nearest entry is used.  out: (nz, ny, nx) float32.
    """
    nz, ny, nx = data.shape
    nv, ng = lut.shape
    for k in nb.prange(nz):
        for j in range(ny):
            for i in range(nx):
                a = (np.float64(data[k, j, i]) - v0) * v_scale
                b = np.float64(gmag[k, j, i]) * g_scale
                if a <= 0.0:
                    a = 0.0
                if a >= nv - 1:
                    a = nv - 1.0
                if b <= 0.0:
                    b = 0.0
                if b >= ng - 1:
                    b = ng - 1.0
                ia = min(int(a), nv - 2) if nv > 1 else 0
                ib = min(int(b), ng - 2) if ng > 1 else 0
                fa = a - ia
                fb = b - ib
                ia1 = min(ia + 1, nv - 1)
                ib1 = min(ib + 1, ng - 1)
                v = (lut[ia, ib] * (1.0 - fa) * (1.0 - fb) + lut[ia1, ib] * fa * (1.0 - fb)
                     + lut[ia, ib1] * (1.0 - fa) * fb + lut[ia1, ib1] * fa * fb)
                if v < 0.0:
                    v = 0.0
                if v > 1.0:
                    v = 1.0
                out[k, j, i] = v


@nb.njit(parallel=True, cache=True)
def shade_kernel(data, grad, voxels, voxels_padded, color_lut, v0, v_scale,
                 light_dirs, light_colors, halfways, ambient_color,
                 ka, kd, ks, n_spec, n_int, out):
    """Phong shading of the listed voxels (eq. 2.1 without the depth cue).

    Two-sided lighting: |N·L| and |N·H|, since the sign of a scalar field's gradient is
    arbitrary.  Voxels with zero gradient get the ambient term only.  Colors are
    clamped to [0, 1].

    data: (nz, ny, nx) float32; grad: (nz, ny, nx, 3) float32;
    voxels: (m,) int64 flat indices into data of the voxels to shade (those the ray
    caster can read, §2.3); voxels_padded: (m,) int64 the same voxels' flat indices in
    the padded volume;
    color_lut: (nv, nc) tissue color by value; light_dirs, light_colors, halfways: (S, 3);
    ambient_color: (3,); out: (nz + 2, ny + 2, nx + 2, nc) float32, padded by one voxel.
    For nc = 1 only the first channel of the light and ambient colors is used.
    n_int: the specular exponent when it is a whole number (faster), else 0.
    """
    nv, nc = color_lut.shape
    ns = light_dirs.shape[0]
    m = voxels.shape[0]
    df = data.reshape(-1)
    gf = grad.reshape(-1)
    of = out.reshape(-1)
    for q in nb.prange(m):
        flat = voxels[q]
        dst = voxels_padded[q] * nc
        a = (np.float64(df[flat]) - v0) * v_scale
        if a <= 0.0:
            a = 0.0
        if a >= nv - 1:
            a = nv - 1.0
        ia = min(int(a), nv - 2) if nv > 1 else 0
        fa = a - ia
        ia1 = min(ia + 1, nv - 1)
        gx = np.float64(gf[3 * flat])
        gy = np.float64(gf[3 * flat + 1])
        gz = np.float64(gf[3 * flat + 2])
        gm = np.sqrt(gx * gx + gy * gy + gz * gz)
        for c in range(nc):
            base = color_lut[ia, c] * (1.0 - fa) + color_lut[ia1, c] * fa
            val = ka * ambient_color[c] * base
            if gm > 0.0:
                nx_ = gx / gm
                ny_ = gy / gm
                nz_ = gz / gm
                for s in range(ns):
                    ndl = abs(nx_ * light_dirs[s, 0] + ny_ * light_dirs[s, 1] + nz_ * light_dirs[s, 2])
                    term = kd * base * ndl
                    if ks > 0.0:
                        ndh = abs(nx_ * halfways[s, 0] + ny_ * halfways[s, 1] + nz_ * halfways[s, 2])
                        if n_int > 0:
                            term += ks * ndh ** n_int  # integer power: repeated multiplication
                        else:
                            term += ks * ndh ** n_spec
                    val += light_colors[s, c] * term
            if val > 1.0:
                val = 1.0
            of[dst + c] = val


@nb.njit(parallel=True, cache=True)
def support_mask_kernel(alpha, out):
    """Voxels within one voxel (26-neighbourhood) of a voxel with α > 0.

    These are exactly the corners of the cells in which a sample can have α > 0, so
    they are the only voxels whose color the ray caster ever reads with a non-zero
    weight.  alpha: (nz, ny, nx) float32 (any layout); out: (nz, ny, nx) uint8.
    """
    nz, ny, nx = alpha.shape
    for ku in nb.prange(nz):
        k = np.int64(ku)
        for j in range(ny):
            for i in range(nx):
                v = 0
                for dk in range(-1, 2):
                    kk = k + dk
                    if kk < 0 or kk >= nz:
                        continue
                    for dj in range(-1, 2):
                        jj = j + dj
                        if jj < 0 or jj >= ny:
                            continue
                        for di in range(-1, 2):
                            ii = i + di
                            if ii >= 0 and ii < nx and alpha[kk, jj, ii] > 0.0:
                                v = 1
                                break
                        if v:
                            break
                    if v:
                        break
                out[k, j, i] = v
