"""Per-voxel kernels: gradient (§2.2.1), opacity lookup (eqs. 2.2–2.4), shading (eq. 2.1).

Each public ``*_kernel`` function is a front: it checks its arguments' dtypes, shapes
and layout (one-line ``TypeError``/``ValueError`` naming the argument), then runs a
private serial ``nogil`` kernel on the thread team (:mod:`.threads`), whose threads
take z slices or runs of listed voxels as work items (see :mod:`.work`).
"""

import numba as nb
import numpy as np

from . import check, threads
from .work import first_item, next_item

# Voxels per work item of the per-voxel kernels that are not table lookups
VOXEL_ITEM = 4096

# Voxels per work item of the table shading kernels, taken by the threads in turn (see
# .work): CT head 512², shading side by side against a static split, bone voxels 2.24 ->
# 2.04 ms, skin over bone 6.77 -> 6.44 ms (items of 4096 or 65536: less gain)
SHADE_ITEM = 16384


# Largest finite float32: gradients and magnitudes are stored clamped to it
FLOAT32_MAX = float(np.finfo(np.float32).max)


@nb.njit(cache=True, inline="always")
def _difference(a, b, guarded):
    """``a - b`` of two float32 samples as float64.  Taken in float32 (the arithmetic
    every volrend version has used, so images stay bit for bit); ``guarded`` (a
    compile-time constant of each kernel) takes it again in float64 where float32
    overflows, so two values near ±FLT_MAX give their finite difference, never inf."""
    d = np.float64(a - b)
    if guarded and abs(d) == np.inf:
        d = np.float64(a) - np.float64(b)
    return d


@nb.njit(cache=True, inline="always")
def _index_differences(data, k, j, i, guarded):
    """(df/di, df/dj, df/dk) at voxel (k, j, i), float64: central differences, one-sided
    at the border, 0 along an axis of length 1 (§2.2.1)."""
    nz, ny, nx = data.shape
    if nx == 1:
        di = 0.0
    elif i == 0:
        di = _difference(data[k, j, 1], data[k, j, 0], guarded)
    elif i == nx - 1:
        di = _difference(data[k, j, nx - 1], data[k, j, nx - 2], guarded)
    else:
        di = 0.5 * _difference(data[k, j, i + 1], data[k, j, i - 1], guarded)
    if ny == 1:
        dj = 0.0
    elif j == 0:
        dj = _difference(data[k, 1, i], data[k, 0, i], guarded)
    elif j == ny - 1:
        dj = _difference(data[k, ny - 1, i], data[k, ny - 2, i], guarded)
    else:
        dj = 0.5 * _difference(data[k, j + 1, i], data[k, j - 1, i], guarded)
    if nz == 1:
        dk = 0.0
    elif k == 0:
        dk = _difference(data[1, j, i], data[0, j, i], guarded)
    elif k == nz - 1:
        dk = _difference(data[nz - 1, j, i], data[nz - 2, j, i], guarded)
    else:
        dk = 0.5 * _difference(data[k + 1, j, i], data[k - 1, j, i], guarded)
    return di, dj, dk


@nb.njit(cache=True, inline="always")
def _store(out, k, j, i, gx, gy, gz, guarded):
    """Store a float64 gradient as float32; ``guarded``: scaled down as a whole (its
    direction kept) where a component would overflow float32."""
    if guarded:
        big = max(abs(gx), max(abs(gy), abs(gz)))
        if big > FLOAT32_MAX:
            f = FLOAT32_MAX / big
            gx = min(max(gx * f, -FLOAT32_MAX), FLOAT32_MAX)
            gy = min(max(gy * f, -FLOAT32_MAX), FLOAT32_MAX)
            gz = min(max(gz * f, -FLOAT32_MAX), FLOAT32_MAX)
    out[k, j, i, 0] = gx
    out[k, j, i, 1] = gy
    out[k, j, i, 2] = gz


@nb.njit(cache=True, inline="always")
def _axis_gradient_items(data, divisors, out, ctl, guarded):
    nz = data.shape[0]
    i0_, i1_ = first_item(ctl, nz)
    while i0_ < i1_:
        for k in range(i0_, i1_):
            for j in range(data.shape[1]):
                for i in range(data.shape[2]):
                    di, dj, dk = _index_differences(data, k, j, i, guarded)
                    _store(out, k, j, i, di / divisors[0], dj / divisors[1], dk / divisors[2], guarded)
        i0_, i1_ = next_item(ctl, nz)


@nb.njit(cache=True, inline="always")
def _sheared_gradient_items(data, normal, out, ctl, guarded):
    nz = data.shape[0]
    i0_, i1_ = first_item(ctl, nz)
    while i0_ < i1_:
        for k in range(i0_, i1_):
            for j in range(data.shape[1]):
                for i in range(data.shape[2]):
                    di, dj, dk = _index_differences(data, k, j, i, guarded)
                    # ∇f = A^-T ∇_index f: normals through the inverse transpose
                    _store(out, k, j, i,
                           normal[0, 0] * di + normal[0, 1] * dj + normal[0, 2] * dk,
                           normal[1, 0] * di + normal[1, 1] * dj + normal[1, 2] * dk,
                           normal[2, 0] * di + normal[2, 1] * dj + normal[2, 2] * dk, guarded)
        i0_, i1_ = next_item(ctl, nz)


# Work items of the gradient fronts (see .work): axis-aligned or sheared, and guarded
# against float32 overflow only where the data's size makes it possible (the guards
# cost about 1.8x on the CT head)
@nb.njit(cache=True, nogil=True, fastmath=False)
def _axis_gradient(data, divisors, out, ctl):
    _axis_gradient_items(data, divisors, out, ctl, False)


@nb.njit(cache=True, nogil=True, fastmath=False)
def _axis_gradient_guarded(data, divisors, out, ctl):
    _axis_gradient_items(data, divisors, out, ctl, True)


@nb.njit(cache=True, nogil=True, fastmath=False)
def _sheared_gradient(data, normal, out, ctl):
    _sheared_gradient_items(data, normal, out, ctl, False)


@nb.njit(cache=True, nogil=True, fastmath=False)
def _sheared_gradient_guarded(data, normal, out, ctl):
    _sheared_gradient_items(data, normal, out, ctl, True)


def _overflow_possible(data, row_bounds) -> bool:
    """Whether a float32 difference or a gradient component can pass half the largest
    float32: differences are at most 2 max|f|, and component r at most that times
    ``row_bounds[r]`` (the sum of |M[r, :]| of the index → world map of differences)."""
    if data.size == 0:
        return False
    biggest = 2.0 * max(abs(float(data.max())), abs(float(data.min())))
    return not (biggest <= 0.5 * FLOAT32_MAX and biggest * float(np.max(row_bounds)) <= 0.5 * FLOAT32_MAX)


def gradient_kernel(data, sx, sy, sz, out):
    """Central differences divided by spacing; one-sided at the border (§2.2.1).

    Parameters
    ----------
    data : (nz, ny, nx) float32
    sx, sy, sz : float
        World length of one index step along i, j, k (signed: an axis that runs
        against its world axis has a negative one); the grid's axes are the world axes.
    out : (nz, ny, nx, 3) float32
        (gx, gy, gz) per world unit, float64 arithmetic.  Where the data's size makes
        float32 overflow possible (values near ±FLT_MAX), a difference that overflows
        is taken in float64 and a gradient beyond float32 is stored scaled down to the
        largest float32 (direction kept): never inf.  An axis of length 1 has zero
        derivative.
    """
    check.array("data", data, np.float32, 3, contiguous=False)
    check.array("out", out, np.float32, data.shape + (3,), contiguous=False)
    divisors = np.array([sx, sy, sz], dtype=np.float64)
    if not (np.all(np.isfinite(divisors)) and np.all(divisors != 0)):
        raise ValueError(f"sx, sy, sz: must be finite and non-zero, got {divisors.tolist()}")
    kernel = _axis_gradient_guarded if _overflow_possible(data, 1.0 / np.abs(divisors)) else _axis_gradient
    threads.run(kernel, (data, divisors, out), block=1)


def sheared_gradient_kernel(data, linear, out):
    """The world gradient on any grid: index-space central differences (one-sided at
    the border, §2.2.1) mapped through the inverse transpose of the index → world linear
    part, ``∇f = A^-T ∇_index f``.

    Parameters
    ----------
    data : (nz, ny, nx) float32
    linear : (3, 3) float64
        ``A``, the index → world linear part (columns: world steps of i, j, k);
        non-singular.  A diagonal ``A`` takes :func:`gradient_kernel` (divided by the
        diagonal), so an axis-aligned grid gets exactly its gradient.
    out : (nz, ny, nx, 3) float32
        (gx, gy, gz) per world unit, float64 arithmetic, guarded against float32
        overflow as in :func:`gradient_kernel`.
    """
    check.array("data", data, np.float32, 3, contiguous=False)
    check.array("linear", linear, np.float64, (3, 3), contiguous=False)
    check.array("out", out, np.float32, data.shape + (3,), contiguous=False)
    if not np.all(np.isfinite(linear)) or not abs(np.linalg.det(linear)) > 0:
        raise ValueError("linear: must be a finite, non-singular 3x3 matrix")
    diagonal = np.diag(linear)
    if np.count_nonzero(linear - np.diag(diagonal)) == 0:
        gradient_kernel(data, *(float(v) for v in diagonal), out)
        return
    normal = np.ascontiguousarray(np.linalg.inv(linear).T)
    kernel = _sheared_gradient_guarded if _overflow_possible(data, np.abs(normal).sum(axis=1)) else _sheared_gradient
    threads.run(kernel, (data, normal, out), block=1)


@nb.njit(cache=True, nogil=True)
def _gradient_magnitude(grad, scale, out, ctl):
    """Work items of :func:`gradient_magnitude_kernel` (see :mod:`.work`)."""
    nz, ny, nx, _ = grad.shape
    i0_, i1_ = first_item(ctl, nz)
    while i0_ < i1_:
        for k in range(i0_, i1_):
            for j in range(ny):
                for i in range(nx):
                    gx = np.float64(grad[k, j, i, 0])
                    gy = np.float64(grad[k, j, i, 1])
                    gz = np.float64(grad[k, j, i, 2])
                    out[k, j, i] = min(np.sqrt(gx * gx + gy * gy + gz * gz) * scale, FLOAT32_MAX)
        i0_, i1_ = next_item(ctl, nz)


def gradient_magnitude_kernel(grad, scale, out):
    """|∇f| times ``scale`` (world units per reference voxel) per voxel, in float64,
    stored clamped to the largest float32 (never inf)."""
    check.array("grad", grad, np.float32, 4, contiguous=False)
    check.array("out", out, (np.float32, np.float64), grad.shape[:3], contiguous=False)
    threads.run(_gradient_magnitude, (grad, scale, out), block=1)


@nb.njit(cache=True, inline="always")
def table_cell(coord, n):
    """Clamp a table coordinate to [0, n - 1]; return lower index, upper index, fraction."""
    if not coord > 0.0:  # NaN too: it never reaches an integer index
        coord = 0.0
    if coord >= n - 1:
        coord = n - 1.0
    i = min(int(coord), n - 2) if n > 1 else 0
    return i, min(i + 1, n - 1), coord - i


@nb.njit(cache=True, inline="always")
def table2d(lut, a, b):
    """Bilinear value of the (nv, ng) table ``lut`` at coordinates (a, b), clamped to [0, 1]."""
    ia, ia1, fa = table_cell(a, lut.shape[0])
    ib, ib1, fb = table_cell(b, lut.shape[1])
    v = (lut[ia, ib] * (1.0 - fa) * (1.0 - fb) + lut[ia1, ib] * fa * (1.0 - fb)
         + lut[ia, ib1] * (1.0 - fa) * fb + lut[ia1, ib1] * fa * fb)
    return min(max(v, 0.0), 1.0)


@nb.njit(cache=True, inline="always")
def table_rows(lut, coord, out_row, out):
    """``out[out_row, :]`` = the (nv, nc) table ``lut`` interpolated at row ``coord``."""
    i, i1, f = table_cell(coord, lut.shape[0])
    for c in range(lut.shape[1]):
        out[out_row, c] = lut[i, c] * (1.0 - f) + lut[i1, c] * f


@nb.njit(cache=True, nogil=True)
def _lut2d_lookup(data, gmag, lut, v0, v_scale, g_scale, out, ctl):
    """Work items of :func:`lut2d_lookup_kernel` (see :mod:`.work`)."""
    nz, ny, nx = data.shape
    i0_, i1_ = first_item(ctl, nz)
    while i0_ < i1_:
        for k in range(i0_, i1_):
            for j in range(ny):
                for i in range(nx):
                    v = table2d(lut, (np.float64(data[k, j, i]) - v0) * v_scale, np.float64(gmag[k, j, i]) * g_scale)
                    out[k, j, i] = v
        i0_, i1_ = next_item(ctl, nz)


def lut2d_lookup_kernel(data, gmag, lut, v0, v_scale, g_scale, out):
    """Bilinear lookup of a 2-D table over (value, gradient magnitude).

    lut: (nv, ng) float32 sampled at value v0 + a / v_scale and gradient b / g_scale.
    Outside the table the nearest entry is used.  out: (nz, ny, nx) float32.
    """
    check.array("data", data, np.float32, 3, contiguous=False)
    check.array("gmag", gmag, np.float32, data.shape, contiguous=False)
    check.array("lut", lut, (np.float32, np.float64), 2, contiguous=False)
    check.array("out", out, np.float32, data.shape, contiguous=False)
    threads.run(_lut2d_lookup, (data, gmag, lut, v0, v_scale, g_scale, out), block=1)


@nb.njit(cache=True, nogil=True)
def _surface_attributes(data, grad, voxels, color_lut, v0, v_scale, normals, base, ctl):
    """Work items of :func:`surface_attributes_kernel` (see :mod:`.work`)."""
    df = data.reshape(-1)
    gf = grad.reshape(-1)
    i0_, i1_ = first_item(ctl, voxels.shape[0])
    while i0_ < i1_:
        for q in range(i0_, i1_):
            flat = voxels[q]
            table_rows(color_lut, (np.float64(df[flat]) - v0) * v_scale, q, base)
            gx = np.float64(gf[3 * flat])
            gy = np.float64(gf[3 * flat + 1])
            gz = np.float64(gf[3 * flat + 2])
            gm = np.sqrt(gx * gx + gy * gy + gz * gz)
            if gm > 0.0:
                normals[q, 0] = gx / gm
                normals[q, 1] = gy / gm
                normals[q, 2] = gz / gm
            else:
                normals[q, 0] = 0.0
                normals[q, 1] = 0.0
                normals[q, 2] = 0.0
        i0_, i1_ = next_item(ctl, voxels.shape[0])


def surface_attributes_kernel(data, grad, voxels, color_lut, v0, v_scale, normals, base):
    """Unit normals and tissue colors of the listed voxels (camera-independent).

    data: (nz, ny, nx) float32; grad: (nz, ny, nx, 3) float32; voxels: (m,) int64 flat
    indices; color_lut: (nv, nc) base color by value, table row ``(f - v0) * v_scale``;
    normals: (m, 3) float32 out, ``∇f / |∇f|`` or 0 where the gradient is 0 (§2.2.1);
    base: (m, nc) float32 out.
    """
    check.array("data", data, np.float32, 3)
    check.array("grad", grad, np.float32, data.shape + (3,))
    m = check.array("voxels", voxels, np.int64, 1, contiguous=False)
    check.array("color_lut", color_lut, (np.float32, np.float64), 2, contiguous=False)
    check.array("normals", normals, np.float32, (m, 3), contiguous=False)
    check.array("base", base, np.float32, (m, color_lut.shape[1]), contiguous=False)
    threads.run(_surface_attributes, (data, grad, voxels, color_lut, v0, v_scale, normals, base), block=VOXEL_ITEM,
                direct=m <= VOXEL_ITEM)


@nb.njit(cache=True, nogil=True, fastmath={"contract", "arcp", "nsz", "reassoc"})
def _shade(normals, base, voxels_padded, light_dirs, light_colors, halfways, ambient_color,
                 ka, kd, ks, n_spec, n_int, out, ctl):
    """Work items of :func:`shade_kernel` (see :mod:`.work`)."""
    m, nc = base.shape
    ns = light_dirs.shape[0]
    of = out.reshape(-1)
    i0_, i1_ = first_item(ctl, m)
    while i0_ < i1_:
        for q in range(i0_, i1_):
            dst = voxels_padded[q] * nc
            nx_ = np.float64(normals[q, 0])
            ny_ = np.float64(normals[q, 1])
            nz_ = np.float64(normals[q, 2])
            for c in range(nc):
                b = np.float64(base[q, c])
                val = ka * ambient_color[c] * b
                for s in range(ns):
                    ndl = abs(nx_ * light_dirs[s, 0] + ny_ * light_dirs[s, 1] + nz_ * light_dirs[s, 2])
                    term = kd * b * ndl
                    if ks > 0.0:
                        ndh = abs(nx_ * halfways[s, 0] + ny_ * halfways[s, 1] + nz_ * halfways[s, 2])
                        if n_int > 0:
                            term += ks * ndh ** n_int
                        else:
                            term += ks * ndh ** n_spec
                    val += light_colors[s, c] * term
                if val > 1.0:
                    val = 1.0
                of[dst + c] = val
        i0_, i1_ = next_item(ctl, m)


def shade_kernel(normals, base, voxels_padded, light_dirs, light_colors, halfways, ambient_color,
                 ka, kd, ks, n_spec, n_int, out):
    """Phong shading of the listed voxels (eq. 2.1 without the depth cue).

    ``C = ka Ca Cobj + Σ_s Cs (kd Cobj |N·Ls| + ks |N·Hs|^n)``, clamped to [0, 1].
    Two-sided lighting (|N·L|, |N·H|): the sign of a scalar field's gradient is
    arbitrary.  A zero normal (zero gradient) gives the ambient term only.

    normals: (m, 3) float32; base: (m, nc) float32 tissue colors; voxels_padded: (m,)
    int64 flat indices into the padded color volume; light_dirs, light_colors,
    halfways: (S, 3); ambient_color: (3,); n_int: the specular exponent when it is a
    whole number (repeated multiplication, faster), else 0;
    out: (nz + 2, ny + 2, nx + 2, nc) float32.  For nc = 1 only the first channel of
    the light and ambient colors is used.
    """
    m = check.array("normals", normals, np.float32, 2, contiguous=False)
    check.array("base", base, np.float32, (m, None), contiguous=False)
    check.array("voxels_padded", voxels_padded, np.int64, (m,), contiguous=False)
    _check_lights(light_dirs, light_colors, halfways)
    check.array("out", out, np.float32, 4)
    threads.run(_shade, (normals, base, voxels_padded, light_dirs, light_colors, halfways, ambient_color,
                       ka, kd, ks, n_spec, n_int, out), block=VOXEL_ITEM, direct=m <= VOXEL_ITEM,
                per_frame=True)


@nb.njit(cache=True, nogil=True)
def _support_mask(alpha, out, ctl):
    """Work items of :func:`support_mask_kernel` (see :mod:`.work`)."""
    nz, ny, nx = alpha.shape
    i0_, i1_ = first_item(ctl, nz)
    while i0_ < i1_:
        for ku in range(i0_, i1_):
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
        i0_, i1_ = next_item(ctl, nz)


def support_mask_kernel(alpha, out):
    """Voxels within one voxel (26-neighbourhood) of a voxel with α > 0.

    These are exactly the corners of the cells in which a sample can have α > 0, so
    they are the only voxels whose color the ray caster ever reads with a non-zero
    weight.  alpha: (nz, ny, nx) float32 (any layout); out: (nz, ny, nx) uint8.
    """
    check.array("alpha", alpha, np.float32, 3, contiguous=False)
    check.array("out", out, np.uint8, alpha.shape, contiguous=False)
    threads.run(_support_mask, (alpha, out), block=1)


@nb.njit(cache=True, inline="always")
def _octa_encode(nx_, ny_, nz_, res):
    """Octahedral map cell of a unit normal: an index in [0, res*res)."""
    s = abs(nx_) + abs(ny_) + abs(nz_)
    x = nx_ / s
    y = ny_ / s
    if nz_ < 0.0:
        ox = (1.0 - abs(y)) * (1.0 if x >= 0.0 else -1.0)
        oy = (1.0 - abs(x)) * (1.0 if y >= 0.0 else -1.0)
        x = ox
        y = oy
    iu = int((x + 1.0) * 0.5 * (res - 1) + 0.5)
    iv = int((y + 1.0) * 0.5 * (res - 1) + 0.5)
    return iv * res + iu


@nb.njit(cache=True, nogil=True)
def _normal_codes(normals, res, out, ctl):
    """Work items of :func:`normal_codes_kernel` (see :mod:`.work`)."""
    i0_, i1_ = first_item(ctl, normals.shape[0])
    while i0_ < i1_:
        for q in range(i0_, i1_):
            x = np.float64(normals[q, 0])
            y = np.float64(normals[q, 1])
            z = np.float64(normals[q, 2])
            if x == 0.0 and y == 0.0 and z == 0.0:
                out[q] = res * res
            else:
                out[q] = _octa_encode(x, y, z, res)
        i0_, i1_ = next_item(ctl, normals.shape[0])


def normal_codes_kernel(normals, res, out):
    """Octahedral codes of unit normals; zero normals get the extra code res*res.

    normals: (m, 3) float32; out: (m,) uint32.
    """
    m = check.array("normals", normals, np.float32, 2, contiguous=False)
    check.array("out", out, np.uint32, (m,), contiguous=False)
    threads.run(_normal_codes, (normals, res, out), block=SHADE_ITEM, direct=m <= SHADE_ITEM)


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _lighting_table(res, light_dirs, light_colors, halfways, kd, ks, n_spec, n_int, diffuse, specular, ctl):
    """Work items of :func:`lighting_table_kernel`: rows ``iv`` of the map (see :mod:`.work`)."""
    nc = diffuse.shape[1]
    ns = light_dirs.shape[0]
    df = diffuse.reshape(-1)
    sf = specular.reshape(-1)
    x = np.empty(res)
    y = np.empty(res)
    z = np.empty(res)
    dl = np.empty((ns, res))  # kd |N·Ls| per light
    sp = np.zeros((ns, res))  # ks |N·Hs|^n per light
    h = np.empty(res)
    i0, i1 = first_item(ctl, res)
    while i0 < i1:
        for iv in range(i0, i1):
            yv = 2.0 * iv / (res - 1) - 1.0
            for iu in range(res):
                xu = 2.0 * iu / (res - 1) - 1.0
                zu = 1.0 - abs(xu) - abs(yv)
                xf = (1.0 - abs(yv)) * (1.0 if xu >= 0.0 else -1.0)
                yf = (1.0 - abs(xu)) * (1.0 if yv >= 0.0 else -1.0)
                xx = xf if zu < 0.0 else xu
                yy = yf if zu < 0.0 else yv
                norm = np.sqrt(xx * xx + yy * yy + zu * zu)
                x[iu] = xx / norm
                y[iu] = yy / norm
                z[iu] = zu / norm
            for s in range(ns):
                l0 = light_dirs[s, 0]
                l1 = light_dirs[s, 1]
                l2 = light_dirs[s, 2]
                for iu in range(res):
                    dl[s, iu] = kd * abs(x[iu] * l0 + y[iu] * l1 + z[iu] * l2)
                if ks > 0.0:
                    h0 = halfways[s, 0]
                    h1 = halfways[s, 1]
                    h2 = halfways[s, 2]
                    for iu in range(res):
                        h[iu] = abs(x[iu] * h0 + y[iu] * h1 + z[iu] * h2)
                    if n_int > 0:
                        for iu in range(res):
                            sp[s, iu] = ks
                        e = n_int
                        while True:  # ks |N·H|^n, squaring the whole row at each step
                            if e & 1:
                                for iu in range(res):
                                    sp[s, iu] *= h[iu]
                            e >>= 1
                            if e == 0:
                                break
                            for iu in range(res):
                                h[iu] *= h[iu]
                    else:
                        for iu in range(res):
                            sp[s, iu] = ks * h[iu] ** n_spec
            base = iv * res
            for c in range(nc):
                for iu in range(res):
                    dd = 0.0
                    ss = 0.0
                    for s in range(ns):
                        dd += light_colors[s, c] * dl[s, iu]
                        ss += light_colors[s, c] * sp[s, iu]
                    df[(base + iu) * nc + c] = dd
                    sf[(base + iu) * nc + c] = ss
        i0, i1 = next_item(ctl, res)


def lighting_table_kernel(res, light_dirs, light_colors, halfways, kd, ks, n_spec, n_int, diffuse, specular):
    """Diffuse and specular light per octahedral normal cell (eq. 2.1's sums).

    ``diffuse[c, ch] = Σ_s Cs kd |N·Ls|`` and ``specular[c, ch] = Σ_s Cs ks |N·Hs|^n``
    at the centre normal of each cell c; the extra last row (zero normal) is 0.
    diffuse, specular: (res*res + 1, nc) float32.

    A row of ``res`` normals at a time, each step one branch-free loop over the row
    that LLVM vectorises; an integer power ``n_int`` by repeated squaring of the row.
    Bit for bit the sums of a normal-by-normal loop, faster (one light, 65,537 rows:
    0.48 -> 0.21 ms for one channel, 0.65 -> 0.41 ms for three).
    """
    _check_lights(light_dirs, light_colors, halfways)
    check.array("diffuse", diffuse, np.float32, (res * res + 1, None))
    check.array("specular", specular, np.float32, diffuse.shape)
    if light_colors.shape[1] < diffuse.shape[1]:
        raise ValueError(f"light_colors: {light_colors.shape[1]} channels, diffuse has {diffuse.shape[1]}")
    threads.run(_lighting_table, (res, light_dirs, light_colors, halfways, kd, ks, n_spec, n_int, diffuse, specular),
                block=max(1, res // 16), per_frame=True)
    diffuse[res * res] = 0.0
    specular[res * res] = 0.0


@nb.njit(cache=True, inline="always")
def _rgb32(v):
    """The first three entries of ``v`` as float32 scalars."""
    return np.float32(v[0]), np.float32(v[1]), np.float32(v[2])


@nb.njit(cache=True, inline="always")
def _put_rgb(flat, d, r, g, b):
    """Store one RGB color at flat offset ``d`` (uint64) and the two after it."""
    one = np.uint64(1)
    flat[d] = r
    flat[d + one] = g
    flat[d + one + one] = b


@nb.njit(cache=True, nogil=True)
def _shade_table(codes, base, voxels_padded, ambient, diffuse, specular, out, ctl):
    """Work items of :func:`shade_table_kernel` (see :mod:`.work`)."""
    m, nc = base.shape
    of = out.reshape(-1)
    if nc == 3:
        # RGB unrolled on flat unsigned indices, float32 throughout (3.5 -> 2.2 ms for the
        # 0.86 M bone voxels of the CT head, 13.3 -> 9.0 ms for skin over bone)
        bf = base.reshape(-1)
        df = diffuse.reshape(-1)
        sf = specular.reshape(-1)
        a0, a1, a2 = _rgb32(ambient)
        top = np.float32(1.0)
        three = np.uint64(3)
        u1 = np.uint64(1)
        u2 = np.uint64(2)
        i0, i1 = first_item(ctl, m)
        while i0 < i1:
            for qq in range(i0, i1):
                q = np.uint64(qq)
                t = np.uint64(codes[q]) * three
                b = q * three
                _put_rgb(of, np.uint64(voxels_padded[q]) * three,
                         min(bf[b] * (a0 + df[t]) + sf[t], top),
                         min(bf[b + u1] * (a1 + df[t + u1]) + sf[t + u1], top),
                         min(bf[b + u2] * (a2 + df[t + u2]) + sf[t + u2], top))
            i0, i1 = next_item(ctl, m)
        return
    i0, i1 = first_item(ctl, m)
    while i0 < i1:
        for q in range(i0, i1):
            code = codes[q]
            dst = voxels_padded[q] * nc
            for c in range(nc):
                val = base[q, c] * (ambient[c] + diffuse[code, c]) + specular[code, c]
                if val > 1.0:
                    val = 1.0
                of[dst + c] = val
        i0, i1 = next_item(ctl, m)


def shade_table_kernel(codes, base, voxels_padded, ambient, diffuse, specular, out):
    """Eq. 2.1 per voxel from the lighting table: ``C = Cobj (ka Ca + D[N]) + S[N]``.

    codes: (m,) uint32 octahedral normal codes; base: (m, nc) float32 tissue colors;
    voxels_padded: (m,) int64; ambient: (nc,) float64 ``ka Ca``; diffuse, specular:
    (res*res + 1, nc) float32; out: padded (nz + 2, ny + 2, nx + 2, nc) float32.
    """
    m = check.array("codes", codes, np.uint32, 1)
    check.array("base", base, np.float32, (m, None))
    check.array("voxels_padded", voxels_padded, np.int64, (m,))
    check.array("ambient", ambient, np.float64, (base.shape[1],), contiguous=False)
    check.array("diffuse", diffuse, np.float32, (None, base.shape[1]))
    check.array("specular", specular, np.float32, diffuse.shape)
    check.array("out", out, np.float32, 4)
    if out.shape[3] != base.shape[1]:
        raise ValueError(f"out: {out.shape[3]} color channels, base has {base.shape[1]}")
    threads.run(_shade_table, (codes, base, voxels_padded, ambient, diffuse, specular, out), block=SHADE_ITEM,
                direct=m <= SHADE_ITEM, per_frame=True)


@nb.njit(cache=True, nogil=True)
def _shade_table_one_color(codes, base, voxels_padded, ambient, light_color, table, out, ctl):
    """Work items of :func:`shade_table_one_color_kernel` (see :mod:`.work`)."""
    m = codes.shape[0]
    bstep = np.uint64(3 if base.shape[0] == m else 0)
    of = out.reshape(-1)
    bf = base.reshape(-1)
    tf = table.reshape(-1)
    a0, a1, a2 = _rgb32(ambient)
    l0, l1, l2 = _rgb32(light_color)
    top = np.float32(1.0)
    i0, i1 = first_item(ctl, m)
    while i0 < i1:
        for qq in range(i0, i1):
            q = np.uint64(qq)
            row = np.uint64(codes[q]) << np.uint64(1)  # the (d, s) pair of the voxel's normal
            dd = tf[row]
            ss = tf[row | np.uint64(1)]
            b = q * bstep
            _put_rgb(of, np.uint64(voxels_padded[q]) * np.uint64(3),
                     min(bf[b] * (a0 + l0 * dd) + l0 * ss, top),
                     min(bf[b + np.uint64(1)] * (a1 + l1 * dd) + l1 * ss, top),
                     min(bf[b + np.uint64(2)] * (a2 + l2 * dd) + l2 * ss, top))
        i0, i1 = next_item(ctl, m)


def shade_table_one_color_kernel(codes, base, voxels_padded, ambient, light_color, table, out):
    """Eq. 2.1 per voxel when every light has one color ``Cl``: ``C = Cobj (ka Ca + Cl d[N]) + Cl s[N]``.

    With one light color the diffuse and specular sums of a normal are that color times
    two scalars, so the lighting table shrinks to a (d, s) pair per normal (8 bytes a
    row, 0.5 MB for the 65,537 normals) that stays in L2 cache, where the per-channel
    tables (1.5 MB, two rows of 12 bytes in two arrays) did not: the random row fetches
    were half the time of shading (CT head bone voxels, in frame: 3.2 -> 2.65 ms).  With white
    lights (the presets) the colors are bit for bit those of :func:`shade_table_kernel`.

    codes: (m,) uint32; base: (m, 3) float32, or (1, 3) when every voxel has that one
    tissue color (ct-bone: then no per-voxel color is read, 12 of the 36 bytes a voxel
    moves: CT head bone color stage 3.6 -> 3.0 ms, bit for bit); voxels_padded: (m,)
    int64; ambient: (3,) float64 ``ka Ca``; light_color: (3,) float64 ``Cl``; table:
    (res*res + 1, 2) float32 rows (d, s) from :func:`lighting_table_kernel` run with
    white light; out: padded (nz + 2, ny + 2, nx + 2, 3) float32.
    """
    m = check.array("codes", codes, np.uint32, 1)
    check.array("base", base, np.float32, 2)
    if base.shape not in ((m, 3), (1, 3)):
        raise ValueError(f"base: shape {base.shape}, expected ({m}, 3) or (1, 3)")
    check.array("voxels_padded", voxels_padded, np.int64, (m,))
    check.array("ambient", ambient, np.float64, (3,))
    check.array("light_color", light_color, np.float64, (3,))
    check.array("table", table, np.float32, (None, 2))
    check.array("out", out, np.float32, 4)
    threads.run(_shade_table_one_color, (codes, base, voxels_padded, ambient, light_color, table, out), block=SHADE_ITEM,
                direct=m <= SHADE_ITEM, per_frame=True)


@nb.njit(cache=True, nogil=True, fastmath={"contract", "arcp", "nsz", "reassoc"})
def _shade_shadow(normals, base, voxels_padded, light_dirs, light_colors, halfways, ambient_color,
                        ka, kd, ks, n_spec, n_int, beta, out, ctl):
    """Work items of :func:`shade_shadow_kernel` (see :mod:`.work`)."""
    m, nc = base.shape
    ns = light_dirs.shape[0]
    of = out.reshape(-1)
    i0_, i1_ = first_item(ctl, m)
    while i0_ < i1_:
        for q in range(i0_, i1_):
            dst = voxels_padded[q] * nc
            nx_ = np.float64(normals[q, 0])
            ny_ = np.float64(normals[q, 1])
            nz_ = np.float64(normals[q, 2])
            for c in range(nc):
                b = np.float64(base[q, c])
                val = ka * ambient_color[c] * b
                for s in range(ns):
                    ndl = abs(nx_ * light_dirs[s, 0] + ny_ * light_dirs[s, 1] + nz_ * light_dirs[s, 2])
                    term = kd * b * ndl
                    if ks > 0.0:
                        ndh = abs(nx_ * halfways[s, 0] + ny_ * halfways[s, 1] + nz_ * halfways[s, 2])
                        if n_int > 0:
                            term += ks * ndh ** n_int
                        else:
                            term += ks * ndh ** n_spec
                    val += light_colors[s, c] * term * beta[q, s]  # eq. 5.5
                if val > 1.0:
                    val = 1.0
                of[dst + c] = val
        i0_, i1_ = next_item(ctl, m)


def shade_shadow_kernel(normals, base, voxels_padded, light_dirs, light_colors, halfways, ambient_color,
                        ka, kd, ks, n_spec, n_int, beta, out):
    """Phong shading with light strengths (eqs. 5.3 and 5.5, without the depth cue).

    ``C = ka Ca Cobj + Σ_s βs Cs (kd Cobj |N·Ls| + ks |N·Hs|^n)``, clamped to [0, 1]:
    :func:`shade_kernel` with each light's term (eq. 5.3) weighted by the strength of
    that light at the voxel.  beta: (m, S) float32, 1 for lights without a buffer;
    other parameters as :func:`shade_kernel`.
    """
    m = check.array("normals", normals, np.float32, 2, contiguous=False)
    check.array("base", base, np.float32, (m, None), contiguous=False)
    check.array("voxels_padded", voxels_padded, np.int64, (m,), contiguous=False)
    _check_lights(light_dirs, light_colors, halfways)
    check.array("beta", beta, np.float32, (m, light_dirs.shape[0]), contiguous=False)
    check.array("out", out, np.float32, 4)
    threads.run(_shade_shadow, (normals, base, voxels_padded, light_dirs, light_colors, halfways, ambient_color,
                       ka, kd, ks, n_spec, n_int, beta, out), block=VOXEL_ITEM, direct=m <= VOXEL_ITEM)


@nb.njit(cache=True, nogil=True)
def _shade_table_shadow(codes, base, voxels_padded, ambient, diffuse, specular, beta, out, ctl):
    """Work items of :func:`shade_table_shadow_kernel` (see :mod:`.work`)."""
    m, nc = base.shape
    ns = diffuse.shape[0]
    of = out.reshape(-1)
    i0_, i1_ = first_item(ctl, m)
    while i0_ < i1_:
        for q in range(i0_, i1_):
            code = codes[q]
            dst = voxels_padded[q] * nc
            for c in range(nc):
                d = ambient[c]
                sp = 0.0
                for s in range(ns):
                    bs = beta[q, s]
                    d += bs * diffuse[s, code, c]
                    sp += bs * specular[s, code, c]
                val = base[q, c] * d + sp
                if val > 1.0:
                    val = 1.0
                of[dst + c] = val
        i0_, i1_ = next_item(ctl, m)


def shade_table_shadow_kernel(codes, base, voxels_padded, ambient, diffuse, specular, beta, out):
    """Eq. 5.5 per voxel from per-light lighting tables.

    ``C = Cobj (ka Ca + Σ_s βs D_s[N]) + Σ_s βs S_s[N]``.  diffuse, specular:
    (S, res*res + 1, nc) float32, one :func:`lighting_table_kernel` table per light;
    beta: (m, S) float32; other parameters as :func:`shade_table_kernel`.
    """
    m = check.array("codes", codes, np.uint32, 1, contiguous=False)
    check.array("base", base, np.float32, (m, None), contiguous=False)
    check.array("voxels_padded", voxels_padded, np.int64, (m,), contiguous=False)
    check.array("diffuse", diffuse, np.float32, 3, contiguous=False)
    check.array("specular", specular, np.float32, diffuse.shape, contiguous=False)
    check.array("beta", beta, np.float32, (m, diffuse.shape[0]), contiguous=False)
    check.array("out", out, np.float32, 4)
    threads.run(_shade_table_shadow, (codes, base, voxels_padded, ambient, diffuse, specular, beta, out), block=VOXEL_ITEM,
                direct=m <= VOXEL_ITEM)


def _check_lights(light_dirs, light_colors, halfways):
    ns = check.array("light_dirs", light_dirs, np.float64, (None, 3), contiguous=False)
    check.array("light_colors", light_colors, np.float64, (ns, 3), contiguous=False)
    check.array("halfways", halfways, np.float64, (ns, 3), contiguous=False)
