"""The ray-casting kernel: brute force (ch. 2) and hierarchical enumeration (§3.2.1).

One kernel serves both paths so that they draw samples on exactly the same lattice:
sample ``k`` of a ray lies at distance ``t = k * step`` from the camera plane
(orthographic) or the eye (perspective).  The hierarchical path skips empty pyramid
cells but never moves a sample, so with ``eps = 0`` its image equals the brute-force
image.  Rays are given as a list of flat pixel indices, so callers (the adaptive
image sampler of ch. 4) can cast any subset in one call.

The family's front is :func:`cast_rays_kernel`: it checks every argument (a one-line
``TypeError``/``ValueError`` naming it), picks the compiled specialisation the scene
needs (:func:`composite_kernel`: gray or RGB, jittered or not; float32 or float64
by the dtype of ``fp``), compiling it on first use only, and runs it on the thread team
(:mod:`.threads`), whose threads take runs of rays from a shared counter.
"""

import functools
import math

import numba as nb
import numpy as np
from numba import types
from llvmlite import ir
from numba.extending import intrinsic

from . import check, threads
from .work import first_item, next_item


@intrinsic
def _like(typingctx, x, proto):
    """``x`` converted to the floating type of ``proto`` (float32 or float64), resolved
    at compile time: the kernel's arithmetic precision follows the type of its ``fp``
    argument, with no run-time test per sample.  The cast ``np.float32(x)`` /
    ``np.float64(x)`` would emit, written in place (an inlined overload would be
    copied and typed again at each of its call sites: slower to compile, same code)."""
    if not isinstance(x, (types.Float, types.Integer, types.Boolean)):
        return None
    target = types.float32 if proto == types.float32 else types.float64
    sig = target(x, proto)

    def codegen(context, builder, signature, args):
        return context.cast(builder, args[0], signature.args[0], signature.return_type)

    return sig, codegen


@intrinsic
def fused_multiply_add(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM ``llvm.fma``), for three floats of one type.

    Written out, the fused multiply-add does not depend on where LLVM's optimiser chose
    to contract a product and a sum: two kernels (or two loops of one kernel) that
    compute a sample this way get the same value bit for bit."""
    if not (isinstance(a, types.Float) and a == b and b == c):
        return None
    sig = a(a, b, c)

    def codegen(context, builder, signature, args):
        ty = context.get_value_type(signature.return_type)
        fn = builder.module.declare_intrinsic("llvm.fma", [ty], ir.FunctionType(ty, [ty, ty, ty]))
        return builder.call(fn, args)

    return sig, codegen


@intrinsic
def prefetch(typingctx, arr, idx):
    """Hint the CPU to fetch element ``idx`` of the 1-D array ``arr`` into cache
    (LLVM ``llvm.prefetch``: read, high locality; a hint only, it never faults)."""
    sig = types.void(arr, idx)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = builder.gep(ary.data, [args[1]])
        i8p = builder.bitcast(ptr, ir.IntType(8).as_pointer())
        fnty = ir.FunctionType(ir.VoidType(), [i8p.type, ir.IntType(32), ir.IntType(32), ir.IntType(32)])
        fn = builder.module.declare_intrinsic("llvm.prefetch", [i8p.type], fnty)
        i32 = ir.IntType(32)
        builder.call(fn, [i8p, ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return sig, codegen


@nb.njit(cache=True, inline="always")
def _brick_index(cz, cy, cx, bricks_y, bricks_x):
    """Offset of cell (cz, cy, cx) in a level stored as 4x4x4 bricks (64 bytes each).

    A brick is one cache line, so a ray moving along any axis finds its next cells
    in the line it already has.
    """
    return ((((cz >> 2) * bricks_y + (cy >> 2)) * bricks_x + (cx >> 2)) << 6) | (((cz & 3) << 4) | ((cy & 3) << 2) | (cx & 3))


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
def _cell_exit(o, d, inv_d, lo, hi):
    if d > 0.0:
        return (hi - o) * inv_d
    if d < 0.0:
        return (lo - o) * inv_d
    return np.inf


@nb.njit(cache=True, inline="always")
def camera_ray(cam, w2i, u, v):
    """The ray through image-plane point (u, v) in [-1, 1]² (v up), in padded index space.

    cam: (15,) as for :func:`cast_rays_kernel`; w2i: (3, 4) world → index.  Returns
    origin (ox, oy, oz) and velocity (dx, dy, dz) per world unit in padded index
    coordinates (p' = p + 1: the volume box is [0.5, n + 0.5]), and the cosine of the
    ray with the view axis (1 for orthographic rays).
    """
    if cam[14] > 0.5:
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
    ox = w2i[0, 0] * ow0 + w2i[0, 1] * ow1 + w2i[0, 2] * ow2 + w2i[0, 3] + 1.0
    oy = w2i[1, 0] * ow0 + w2i[1, 1] * ow1 + w2i[1, 2] * ow2 + w2i[1, 3] + 1.0
    oz = w2i[2, 0] * ow0 + w2i[2, 1] * ow1 + w2i[2, 2] * ow2 + w2i[2, 3] + 1.0
    dx = w2i[0, 0] * dw0 + w2i[0, 1] * dw1 + w2i[0, 2] * dw2
    dy = w2i[1, 0] * dw0 + w2i[1, 1] * dw1 + w2i[1, 2] * dw2
    dz = w2i[2, 0] * dw0 + w2i[2, 1] * dw1 + w2i[2, 2] * dw2
    return ox, oy, oz, dx, dy, dz, cosf


@nb.njit(cache=True, inline="always")
def pixel_ray(cam, w2i, pix, width, height):
    """:func:`camera_ray` through the centre of flat pixel ``pix`` of a ``width`` ×
    ``height`` image (row 0 at the top)."""
    py = pix // width
    return column_row_ray(cam, w2i, pix - py * width, py, width, height)


@nb.njit(cache=True, inline="always")
def column_row_ray(cam, w2i, column, row, width, height):
    """:func:`pixel_ray` for the pixel in ``column`` and ``row`` (a kernel that knows them
    saves the division)."""
    return camera_ray(cam, w2i, ((column + 0.5) / width) * 2.0 - 1.0, 1.0 - ((row + 0.5) / height) * 2.0)


@nb.njit(cache=True, inline="always")
def depth_cue_terms(cue):
    """The depth cue's terms from ``cue`` = (k1, k2, near, far) (eq. 2.1: the cue is
    ``1 / (k1 + k2 (d - near) / (far - near))``): k1, k2, near, the depth range (1 where
    far <= near) and whether the cue is on."""
    k1c = cue[0]
    k2c = cue[1]
    drange = cue[3] - cue[2]
    if drange <= 0.0:
        drange = 1.0
    return k1c, k2c, cue[2], drange, k2c != 0.0 or k1c != 1.0


@nb.njit(cache=True, inline="always")
def sample_point(ox, oy, oz, dx, dy, dz, t):
    """The sample at parameter ``t`` and its voxel cell: (sx, sy, sz, ix, iy, iz).  Inside
    the box [0.5, n + 0.5] int() is floor; rounding just outside a face still lands in the
    one-voxel padding, so no clamp is needed."""
    sx = ox + t * dx
    sy = oy + t * dy
    sz = oz + t * dz
    return sx, sy, sz, int(sx), int(sy), int(sz)


@nb.njit(cache=True, inline="always")
def ray_inverse(dx, dy, dz):
    """1 / d per axis, 0 where the ray does not move along it (for cell exits)."""
    return (1.0 / dx if dx != 0.0 else 0.0, 1.0 / dy if dy != 0.0 else 0.0, 1.0 / dz if dz != 0.0 else 0.0)


@nb.njit(cache=True, inline="always")
def ray_interval(ox, oy, oz, dx, dy, dz, cosf, nx, ny, nz, use_bounds, bounds_min, bounds_max, pix):
    """The ray's parameter interval [t0, t1] inside the volume box [0.5, n + 0.5] (padded
    index space), narrowed to pixel ``pix``'s depth range of occupied cells when
    ``use_bounds`` (the empty space before the first and after the last is skipped).
    Empty when t1 < t0."""
    t0 = 0.0
    t1 = np.inf
    t0, t1 = _slab(ox, dx, 0.5, nx + 0.5, t0, t1)
    t0, t1 = _slab(oy, dy, 0.5, ny + 0.5, t0, t1)
    t0, t1 = _slab(oz, dz, 0.5, nz + 0.5, t0, t1)
    if use_bounds:
        tb0 = bounds_min[pix] / cosf
        tb1 = bounds_max[pix] / cosf
        if tb0 > t0:
            t0 = tb0
        if tb1 < t1:
            t1 = tb1
    return t0, t1


@nb.njit(cache=True, inline="always")
def pyramid_skip(pyr, pdims, poffs, nlev, mfine, m, ix, iy, iz, ox, oy, oz, dx, dy, dz,
                 inv_dx, inv_dy, inv_dz, inv_step, k, short):
    """One step of hierarchical enumeration (§3.2.1) for the sample ``k`` in voxel cell
    (ix, iy, iz) (padded coordinates: level-0 cell c spans [c, c + 1]).

    Starting from level ``m`` (the ray's current level, at least ``mfine``), descend
    while the cell is occupied, else climb while the parent is empty.  Returns
    ``(k_next, m, cells_visited)``: ``k_next == k`` when the sample's cell is occupied
    (draw it), else the first lattice index past the exit of the largest empty cell
    holding the sample.  With ``short``, an empty level-``mfine`` cell whose parent is
    occupied returns ``k_next == -1`` instead, without the exit: the caller walks level
    0 from there (see :func:`sample_or_skip`).  Shared by the volume and hybrid ray casters so
    both walk the pyramid identically.
    """
    visited = 0
    if m < mfine:
        m = mfine
    cx = ix >> m
    cy = iy >> m
    cz = iz >> m
    occ = pyr[poffs[m] + _brick_index(cz, cy, cx, pdims[m, 1], pdims[m, 2])]
    visited += 1
    while occ != 0 and m > mfine:
        m -= 1
        cx = ix >> m
        cy = iy >> m
        cz = iz >> m
        occ = pyr[poffs[m] + _brick_index(cz, cy, cx, pdims[m, 1], pdims[m, 2])]
        visited += 1
    if occ != 0:
        return k, m, visited
    while m + 1 < nlev:
        px2 = cx >> 1
        py2 = cy >> 1
        pz2 = cz >> 1
        visited += 1
        if pyr[poffs[m + 1] + _brick_index(pz2, py2, px2, pdims[m + 1, 1], pdims[m + 1, 2])] != 0:
            break
        m += 1
        cx = px2
        cy = py2
        cz = pz2
    if short and m == mfine:
        return -1, m, visited
    size = 1 << m
    te = _cell_exit(ox, dx, inv_dx, cx * size, (cx + 1) * size)
    ty = _cell_exit(oy, dy, inv_dy, cy * size, (cy + 1) * size)
    if ty < te:
        te = ty
    tz = _cell_exit(oz, dz, inv_dz, cz * size, (cz + 1) * size)
    if tz < te:
        te = tz
    kn = int(math.ceil(te * inv_step))
    if kn <= k:
        kn = k + 1
    return kn, m, visited


# Hierarchical enumeration walks level 0 for at most this many samples where a skip
# would leave only an empty 4x4x4 cell whose parent is occupied, and after a sample
# with α = 0 (a byte test costs about 9 cycles, a cell exit and the next descent
# several times that).  512² turntables, rays side by side: CT bone 17.2 -> 15.0 ms,
# the density map -27%, CT skin over bone within 4%; 64 samples or the walk one level
# higher gained nothing more, 4 to 16 less.
WALK_SAMPLES = 32


@nb.njit(cache=True, inline="always")
def level0_walk(m0f, m0y, m0x, ox, oy, oz, dx, dy, dz, step, k, kend):
    """The first sample index in [k, kend) whose level-0 cell is occupied, else ``kend``.

    One byte of the unbricked level 0 per sample (eq. 3.1a: a cell is 0 only if all 8
    of its voxels have α = 0, so a sample there has α = 0 exactly and may be passed
    over without changing the image).  m0f: flat (nz + 1, ny + 1, nx + 1) uint8 level
    0, m0y = ny + 1, m0x = nx + 1.  Brute force walks this way through transparent
    space, counting every sample as drawn; hierarchical enumeration walks short
    stretches (:data:`WALK_SAMPLES`) where a cell exit would cost more.
    """
    while k < kend:
        t = k * step
        jx = int(ox + t * dx)
        jy = int(oy + t * dy)
        jz = int(oz + t * dz)
        if m0f[np.uint64((jz * m0y + jy) * m0x + jx)] != 0:
            break
        k += 1
    return k


@nb.njit(cache=True, inline="always")
def next_sample(m0f, m0y, m0x, walk, transparent, ox, oy, oz, dx, dy, dz, step, k, klast):
    """The sample to visit after sample ``k`` and the level-0 cells tested on the way:
    ``k + 1``, or, with ``walk`` and a ``transparent`` sample k, the end of a short
    level-0 walk from ``k + 1`` (at most :data:`WALK_SAMPLES` on, or ``klast + 1``).
    Shared by the volume and hybrid ray casters."""
    if walk and transparent:
        kn = level0_walk(m0f, m0y, m0x, ox, oy, oz, dx, dy, dz, step, k + 1, min(klast + 1, k + WALK_SAMPLES))
        return kn, kn - k - 1
    return k + 1, 0


@nb.njit(cache=True, inline="always")
def sample_or_skip(pyr, pdims, poffs, nlev, mfine, use_pyr, m, k, t, ox, oy, oz, dx, dy, dz, inv_dx, inv_dy, inv_dz,
                   inv_step, walk, m0f, m0y, m0x, step, klast):
    """Sample ``k`` (at ``t``) and its cell, and with ``use_pyr`` the pyramid's verdict on it
    (:func:`pyramid_skip`): (sx, sy, sz, ix, iy, iz, k_next, m, cells visited); ``k_next ==
    k`` means draw the sample.  With ``walk``, an empty 4x4x4 cell in an occupied parent
    is passed by a level-0 walk (:func:`next_sample`) instead of its exit.  Shared by the
    volume and hybrid ray casters."""
    sx, sy, sz, ix, iy, iz = sample_point(ox, oy, oz, dx, dy, dz, t)
    kn = k
    visited = 0
    if use_pyr:
        kn, m, visited = pyramid_skip(pyr, pdims, poffs, nlev, mfine, m, ix, iy, iz, ox, oy, oz,
                                      dx, dy, dz, inv_dx, inv_dy, inv_dz, inv_step, k, walk)
        if kn == -1:
            kn, tested = next_sample(m0f, m0y, m0x, True, True, ox, oy, oz, dx, dy, dz, step, k, klast)
            visited += tested
    return sx, sy, sz, ix, iy, iz, kn, m, visited


@nb.njit(cache=True, inline="always")
def _trilinear(f, j000, j010, j001, j011, stride, wx, wy, wz, proto):
    """Trilinear interpolation of the flat array ``f`` in the cell whose corners (x, x + 1)
    are at ``j000 (+ stride)``, ``j010``, ``j001``, ``j011`` (7 lerps), in the precision of ``proto``."""
    c00 = _like(f[j000], proto) + wx * (_like(f[j000 + stride], proto) - _like(f[j000], proto))
    c10 = _like(f[j010], proto) + wx * (_like(f[j010 + stride], proto) - _like(f[j010], proto))
    c01 = _like(f[j001], proto) + wx * (_like(f[j001 + stride], proto) - _like(f[j001], proto))
    c11 = _like(f[j011], proto) + wx * (_like(f[j011 + stride], proto) - _like(f[j011], proto))
    c0 = c00 + wy * (c10 - c00)
    c1 = c01 + wy * (c11 - c01)
    return c0 + wz * (c1 - c0)


@nb.njit(cache=True, inline="always")
def _over_background(col, rem, bg):
    """A composited channel over the opaque background (the ``1 - α`` left), clamped to [0, 1]."""
    val = np.float64(col) + rem * bg
    if val > 1.0:
        val = 1.0
    if val < 0.0:
        val = 0.0
    return val


_NO_RAY = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)


@nb.njit(cache=True, inline="always")
def _ray_state(k, proto):
    """A ray's march before its first sample ``k``: (k, level, r, g, b, α, depth, samples
    drawn, samples with α > 0, cells visited).  Written out as it is, it gives the
    background (which a Scene keeps in [0, 1]), no depth and no samples."""
    zero = _like(0.0, proto)
    return k, 0, zero, zero, zero, zero, np.inf, 0, 0, 0


@nb.njit(cache=True, inline="always")
def jitter_fraction(pix, seed):
    """A fixed pseudo-random number in [0, 1) for pixel ``pix`` and ``seed`` (splitmix64):
    jittered ray starts, reproducible, independent of which other rays are cast."""
    z = np.uint64(pix) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(seed) * np.uint64(0xD1B54A32D192ED03)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return np.float64(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@nb.njit(cache=True, inline="always")
def _ray_begin(cam, w2i, bounds_min, bounds_max, bg, out_rgba, out_depth, out_counts, pixels, G, r, rgb, jitter):
    """Set up ray ``r`` of ``pixels``: its output row, its constants (R), its first
    sample and whether it has samples to march, and its jitter shift.  A ray with none
    is written out here (background, no samples).  G: the scalars (width, height, nx,
    ny, nz, step, use_bounds, scatter, nc, zero).  ``jitter`` >= 0: the ray's origin
    moves back along it by a fixed fraction of the step (:func:`jitter_fraction`), so
    its samples lie that much nearer (the returned shift, world units); -1: none.
    Arrays are passed one by one: numba 0.68 loses writes through arrays held in a
    tuple inside a parallel loop."""
    width, height, nx, ny, nz, step, use_bounds, scatter, nc, zero = G
    pix = pixels[r]
    o = pix if scatter else r
    if use_bounds and bounds_min[pix] == np.inf:
        # no occupied cell projects onto this pixel: background, no ray
        _ray_end(out_rgba, out_depth, out_counts, bg, rgb, o, _ray_state(0, zero))
        return o, _NO_RAY, 0, False, 0.0
    ox, oy, oz, dx, dy, dz, cosf = pixel_ray(cam, w2i, pix, width, height)
    shift = 0.0
    if jitter >= 0:
        shift = jitter_fraction(pix, jitter) * step
        ox -= shift * dx
        oy -= shift * dy
        oz -= shift * dz
    inv_dx, inv_dy, inv_dz = ray_inverse(dx, dy, dz)
    t0, t1 = ray_interval(ox, oy, oz, dx, dy, dz, cosf, nx, ny, nz, use_bounds and jitter < 0, bounds_min, bounds_max,
                          pix)
    if use_bounds and jitter >= 0:  # the bounds in the shifted ray's parameter
        t0 = max(t0, bounds_min[pix] / cosf + shift)
        t1 = min(t1, bounds_max[pix] / cosf + shift)
    k = 0
    klast = -1
    if t1 >= t0:
        k = int(math.ceil(t0 / step))
        klast = int(math.floor(t1 / step))
    R = (ox, oy, oz, dx, dy, dz, inv_dx, inv_dy, inv_dz, cosf, klast)
    if k > klast:
        _ray_end(out_rgba, out_depth, out_counts, bg, rgb, o, _ray_state(k, zero))
        return o, R, k, False, shift
    return o, R, k, True, shift


@nb.njit(cache=True, inline="always")
def _ray_end(out_rgba, out_depth, out_counts, bg, rgb, o, S):
    """Write a finished ray: its color over the background (eq. 2.11), α, depth, counts.
    ``rgb``: three color channels, else one (gray)."""
    k, m, col0, col1, col2, acc, depth, n_drawn, n_nonzero, n_cells = S
    if not rgb:
        col1 = col0
        col2 = col0
    rem = 1.0 - np.float64(acc)
    out_rgba[o, 0] = _over_background(col0, rem, bg[0])
    out_rgba[o, 1] = _over_background(col1, rem, bg[1])
    out_rgba[o, 2] = _over_background(col2, rem, bg[2])
    out_rgba[o, 3] = acc
    out_depth[o] = depth
    out_counts[o, 0] = n_drawn
    out_counts[o, 1] = n_nonzero
    out_counts[o, 2] = n_cells


@nb.njit(cache=True, inline="always")
def _march(af, cf, pyr, pdims, poffs, m0f, Q, R, S, use_pyr, nearest, rgb, use_cue):
    """One step of a ray's march: a pyramid skip (§3.2.1), or one sample drawn and
    composited front to back (eq. 2.11), then with ``walk`` a short level-0 walk past
    samples of α = 0 (:func:`level0_walk`).  Returns the new state and whether the ray is
    done (past its last sample, or terminated, §3.2.2).  The flags ``use_pyr``,
    ``nearest``, ``rgb`` and ``use_cue`` are arguments of their own (not in Q), so that
    a kernel built with them constant compiles only their live branches."""
    (nlev, mfine, use_mask, lead, nx, ny, nz, sy_, sz_, ncu,
     step, inv_step, step_exp, term, k1c, k2c, dnear, drange, proto, walk, m0y, m0x) = Q
    ox, oy, oz, dx, dy, dz, inv_dx, inv_dy, inv_dz, cosf, klast = R
    k, m, col0, col1, col2, acc, depth, n_drawn, n_nonzero, n_cells = S
    zero = _like(0.0, proto)
    unit = _like(1.0, proto)
    half = _like(0.5, proto)
    one = np.uint64(1)
    t = k * step
    sx, sy, sz, ix, iy, iz, kn, m, visited = sample_or_skip(pyr, pdims, poffs, nlev, mfine, use_pyr, m, k, t, ox, oy,
                                                            oz, dx, dy, dz, inv_dx, inv_dy, inv_dz, inv_step, walk,
                                                            m0f, m0y, m0x, step, klast)
    n_cells += visited
    if kn != k:
        return (kn, m, col0, col1, col2, acc, depth, n_drawn, n_nonzero, n_cells), kn > klast
    n_drawn += 1
    if lead > 0.0:
        tp = t + lead
        jx = int(ox + tp * dx)
        jy = int(oy + tp * dy)
        jz = int(oz + tp * dz)
        if 0 <= jx <= nx and 0 <= jy <= ny and 0 <= jz <= nz:
            p000 = np.uint64((jz * (ny + 2) + jy) * (nx + 2) + jx)
            p010 = p000 + sy_
            p001 = p000 + sz_
            p011 = p001 + sy_
            prefetch(af, p000)
            prefetch(af, p010)
            prefetch(af, p001)
            prefetch(af, p011)
            prefetch(cf, p000 * ncu)
            prefetch(cf, p010 * ncu)
            prefetch(cf, p001 * ncu)
            prefetch(cf, p011 * ncu)
    wx = _like(sx - ix, proto)
    wy = _like(sy - iy, proto)
    wz = _like(sz - iz, proto)
    i000 = np.uint64((iz * (ny + 2) + iy) * (nx + 2) + ix)
    i010 = i000 + sy_
    i001 = i000 + sz_
    i011 = i001 + sy_
    if nearest:
        # the nearest of the cell's 8 corners: one opacity fetch
        i000 = i000 + (one if wx >= half else np.uint64(0))
        i000 = i000 + (sy_ if wy >= half else np.uint64(0))
        i000 = i000 + (sz_ if wz >= half else np.uint64(0))
        a = _like(af[i000], proto)
    elif not use_mask and (af[i000] + af[i000 + one] + af[i010] + af[i010 + one] + af[i001] + af[i001 + one]
                           + af[i011] + af[i011 + one]) == 0.0:
        # all eight corners transparent (α >= 0, so the sum is 0 only then), decided
        # without the lerps.  With the level-0 test brute force gets here only for
        # occupied cells and skips this (skin over bone 115 -> 106 ms)
        a = zero
    else:
        a = _trilinear(af, i000, i010, i001, i011, one, wx, wy, wz, proto)  # trilinear opacity
    if a > zero:
        n_nonzero += 1
        if depth == np.inf:
            depth = t * cosf
        if a >= unit:
            a = unit
        elif step_exp != 1.0:
            a = _like(-math.expm1(step_exp * math.log1p(-a)), proto)  # eq. 5.1
        wgt = a * (unit - acc)
        if use_cue:
            wgt = _like(wgt / (k1c + k2c * ((t * cosf - dnear) / drange)), proto)  # eq. 2.1 depth cue
        j000 = i000 * ncu
        if nearest:
            col0 += _like(cf[j000], proto) * wgt  # eq. 2.11
            if rgb:
                col1 += _like(cf[j000 + one], proto) * wgt
                col2 += _like(cf[j000 + one + one], proto) * wgt
        else:
            j010 = i010 * ncu
            j001 = i001 * ncu
            j011 = i011 * ncu
            col0 += _trilinear(cf, j000, j010, j001, j011, ncu, wx, wy, wz, proto) * wgt  # eq. 2.11
            if rgb:
                col1 += _trilinear(cf, j000 + one, j010 + one, j001 + one, j011 + one, ncu,
                                   wx, wy, wz, proto) * wgt
                col2 += _trilinear(cf, j000 + one + one, j010 + one + one, j001 + one + one,
                                   j011 + one + one, ncu, wx, wy, wz, proto) * wgt
        acc += a * (unit - acc)  # eq. 2.11
        if acc >= term:
            return (k, m, col0, col1, col2, acc, depth, n_drawn, n_nonzero, n_cells), True
    # after a sample of α = 0 (its voxel cell almost surely empty) walk past the next empty ones
    k, tested = next_sample(m0f, m0y, m0x, walk, not a > zero, ox, oy, oz, dx, dy, dz, step, k, klast)
    n_cells += tested
    return (k, m, col0, col1, col2, acc, depth, n_drawn, n_nonzero, n_cells), k > klast


_FAST = {"contract", "arcp", "nsz", "reassoc"}  # no nnan/ninf: the kernel compares with inf


@functools.lru_cache(maxsize=None)
def composite_kernel(rgb, jittered=False):
    """The compiled composite ray kernel for one combination of the scene's choices.

    Gray or RGB colors, and jittered ray starts or none, are kernels of their own,
    compiled (or loaded from numba's cache) on first use only: the flags are constants of
    the closure, so numba prunes the branches of the others, also inside the inlined
    helpers.  The precision follows the dtype of ``fp`` (one compile per dtype).
    Nearest or trilinear resampling is a run-time argument (``nearest``): with it
    constant too, LLVM laid out the trilinear march of the gray kernel worse, and the
    CT bone rays took 5 % longer on two threads and 8-13 % on one than the old
    ``parallel=True`` kernel's, which had it at run time as well (bench/RESULTS.md,
    "nearest at run time"); its branch is a few instructions.  Brute force and
    hierarchical enumeration (``use_pyr``) and the depth cue stay run-time choices
    inside one kernel as well: made constant, they saved no compile time
    (CT skin over bone, CPU seconds of the compile: 9.5 with ``use_pyr`` constant, 9.8
    without, and 8.3 more for the brute-force kernel), and moved LLVM's fused
    multiply-adds, so the images changed in the last bit (a 1-ulp difference in 19% of
    the pixels).  The kernel is serial and ``nogil``, without NRT (no array is made inside:
    the flat views come in as arguments), and takes its rays from the shared work
    counter ``ctl`` (see :mod:`.work`), so the thread team runs it on several threads.
    Arguments as :func:`cast_rays_kernel` (less ``block`` and ``nearest``),
    then the flat views ``af = alpha.reshape(-1)``, ``cf = color.reshape(-1)``,
    ``m0f = mask0.reshape(-1)``, ``nearest`` and ``ctl``.
    """
    rgb = bool(rgb)
    jittered = bool(jittered)

    @nb.njit(cache=True, fastmath=_FAST, error_model="numpy", nogil=True, _nrt=False)
    def _composite(alpha, color, pyr, pdims, poffs, use_pyr, mask0, bounds_min, bounds_max, cam, w2i, width, height, pixels,
                   step, step_exp, eps, bg, cue, out_rgba, out_depth, out_counts, fp, scatter, lead, jitter, af, cf,
                   m0f, nearest, ctl):
        nz = alpha.shape[0] - 2
        ny = alpha.shape[1] - 2
        nx = alpha.shape[2] - 2
        # unsigned flat indices: numba then skips its negative-index wraparound test per load
        sy_ = np.uint64(alpha.shape[2])
        sz_ = np.uint64(alpha.shape[1] * alpha.shape[2])
        ncu = np.uint64(color.shape[3])
        nlev = pdims.shape[0]
        npix = pixels.shape[0]
        k1c, k2c, dnear, drange, use_cue = depth_cue_terms(cue)
        proto = fp[0]
        zero = _like(0.0, proto)
        term = _like(1.0 - eps, proto)
        inv_step = 1.0 / step
        use_bounds = use_pyr and bounds_min.shape[0] == width * height
        # The finest level consulted.  Inside an occupied 4x4x4-voxel cell (level 2) a
        # sample costs about what a finer lookup does, and an empty finer cell samples to
        # exactly 0, so descending further saves nothing (measured on the CT head: level
        # 0 48 ms, level 1 42 ms, level 2 39 ms per 512² frame on one core).
        mfine = min(2, nlev - 1)
        use_mask = (not use_pyr) and mask0.shape[0] > 0
        walk = use_pyr and mask0.shape[0] > 0
        m0y = mask0.shape[1]
        m0x = mask0.shape[2]
        Q = (nlev, mfine, use_mask, lead, nx, ny, nz, sy_, sz_, ncu,
             step, inv_step, step_exp, term, k1c, k2c, dnear, drange, proto, walk, m0y, m0x)
        G = (width, height, nx, ny, nz, step, use_bounds, scatter, 0, zero)
        # Each thread takes the next work item from a shared counter when it is done with
        # one, so a thread that runs slower (a shared core) takes fewer, and the items can
        # follow the image's tile order: neighbouring items, worked on at the same time by
        # the two threads, share cache lines (CT head 512², rays side by side against a
        # static split of strided runs: bone -13 to -20%, skin over bone -3 to -10%, density
        # map -4 to -17%, brute force -14%; a static split of the plain tile order is 14%
        # slower, the middle of a head falling to one thread).
        seed = jitter if jittered else -1  # a constant -1 without jitter: its code is pruned
        i0, i1 = first_item(ctl, npix)
        while i0 < i1:
            for r in range(i0, i1):
                o, R, k0, live, shift = _ray_begin(cam, w2i, bounds_min, bounds_max, bg, out_rgba, out_depth,
                                                   out_counts, pixels, G, r, rgb, seed)
                if not live:
                    continue
                S = _ray_state(k0, proto)
                klast = R[10]
                while True:
                    if use_mask:
                        # brute force through transparent cells: every sample is drawn and
                        # counted, and one byte of level 0 says its α is 0.  A tight loop of
                        # its own (position, byte, next) costs about 9 cycles a sample, half
                        # of what the test costs inside the general loop.
                        k, m, col0, col1, col2, acc, depth, n_drawn, n_nonzero, n_cells = S
                        kn = level0_walk(m0f, m0y, m0x, R[0], R[1], R[2], R[3], R[4], R[5], step, k, klast + 1)
                        S = (kn, m, col0, col1, col2, acc, depth, n_drawn + kn - k, n_nonzero, n_cells)
                        if kn > klast:
                            break
                    S, done = _march(af, cf, pyr, pdims, poffs, m0f, Q, R, S, use_pyr, nearest, rgb, use_cue)
                    if done:
                        break
                _ray_end(out_rgba, out_depth, out_counts, bg, rgb, o, S)
                if jittered and shift != 0.0 and out_depth[o] != np.inf:
                    out_depth[o] -= shift * R[9]  # the depth from the camera plane, not the moved origin
            i0, i1 = next_item(ctl, npix)

    return _composite


def cast_rays_kernel(alpha, color, pyr, pdims, poffs, use_pyr, mask0, bounds_min, bounds_max,
                     cam, w2i, width, height, pixels,
                     step, step_exp, eps, bg, cue,
                     out_rgba, out_depth, out_counts, block, nearest, fp, scatter=False, lead=0.0, jitter=-1):
    """Cast the rays of ``pixels`` and composite them front to back (eq. 2.11).

    Parameters (arrays and scalars only)
    ----------
    alpha : (nz + 2, ny + 2, nx + 2) float32
        Opacity per voxel, padded by one voxel on every side with copies of the edge
        voxels (so trilinear fetches need no clamping).
    color : (nz + 2, ny + 2, nx + 2, nc) float32
        Shaded color per voxel, padded likewise; nc = 1 (gray) or 3 (RGB).  Read only
        where α > 0.
    pyr : (total,) uint8
        All pyramid levels one after the other (eqs. 3.1a-b), each stored as 4x4x4
        bricks of cells (see ``_brick_index``).
    pdims : (L, 3) int64
        Bricks (z, y, x) of each level; level 0 has n + 1 cells per axis.
    poffs : (L,) int64
        Offset of each level in ``pyr``.
    use_pyr : bool
        Hierarchical enumeration on (True) or brute force (False).
    mask0 : (nz + 1, ny + 1, nx + 1) uint8, or (0, 0, 0)
        Level 0 of the pyramid unbricked (cell c: any of voxels c - 1, c on each axis has
        α > 0, eq. 3.1a).  Brute force still draws every sample, but decides a sample in
        a cell marked 0 (α = 0 there, exactly) from this one byte instead of eight
        opacities (CT head bone 512²: 82 -> 53 ms of rays).  Hierarchical enumeration
        walks it past samples of α = 0 for up to ``WALK_SAMPLES`` samples at a time
        (see :func:`level0_walk`).  Empty: no such test, no walks.
    bounds_min, bounds_max : (height * width,) float32
        Per-pixel perpendicular depth range of the occupied coarse cells (from
        ``rasterize_bounds_kernel``), used with ``use_pyr`` only; ``inf``/``-inf`` where a
        pixel sees no occupied cell.  Empty arrays: no bounds.
    cam : (15,) float64
        Eye/plane position (3), forward (3), right (3), up (3), half width, half height
        (world units, or tangents at unit distance for perspective), perspective flag.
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
    out_rgba : (npix, 4) float32, or (height * width, 4) with ``scatter``
        Composited color over the background, and the accumulated volume opacity.
    out_depth : (npix,) float32, or (height * width,) with ``scatter``
        Perpendicular distance from the camera plane of the first sample with α > 0,
        ``inf`` where there is none.
    out_counts : (npix, 3) int32, or (height * width, 3) with ``scatter``
        Samples drawn, samples with α > 0, pyramid cells visited (with the level-0
        cells that enumeration's walks test; brute force counts none).
    block : int
        Rays per work item.  The threads take the items one after the other from a
        shared counter, so an item should be a run of neighbouring rays (``Renderer``
        passes ``pixels`` in tile order and :func:`volrend.rays.composite.work_block` rays an item).
    nearest : bool
        Nearest-voxel resampling (one fetch per sample) instead of trilinear.  The
        nearest voxel is a corner of the sample's level-0 pyramid cell, so skipping
        empty cells stays exact.
    fp : (1,) float32 or float64
        Its dtype selects the precision of the interpolation and of the compositing
        sums (compiled separately for each dtype); its value is ignored.
    scatter : bool
        Write ray ``r``'s results at row ``pixels[r]`` of whole-image outputs (so a
        caller needs no scatter pass afterwards) instead of at row ``r``.
    lead : float
        Prefetch distance, world units: at each sample drawn, the cache lines of the
        opacities and colors at ``lead`` further along the ray are requested, so that
        the ray finds them in cache (0 disables).  The kernel is bound by memory
        latency where rays are incoherent (the sparse batches of ch. 4).
    jitter : int
        >= 0: jittered ray starts with this seed (each ray's samples move nearer by a
        fixed per-pixel fraction of the step, :func:`jitter_fraction`; the depth cue
        sees the moved samples, the depth output does not); -1 (default): none.

    Raises
    ------
    TypeError, ValueError
        An argument of the wrong dtype, shape or layout (the message names it).
    """
    nz, ny, nx = _check_volume(alpha, color, pyr, pdims, poffs, mask0)
    npix = check.array("pixels", pixels, np.int64, 1)
    check.array("bounds_min", bounds_min, np.float32, 1, contiguous=False)
    check.array("bounds_max", bounds_max, np.float32, (bounds_min.shape[0],), contiguous=False)
    if bounds_min.shape[0] not in (0, width * height):
        raise ValueError(f"bounds_min: {bounds_min.shape[0]} entries, expected 0 or width * height = {width * height}")
    _check_view(cam, w2i, bg, cue)
    width, height = check.size(width, height)
    check.proto("fp", fp)
    rows = width * height if scatter else npix
    if scatter and npix and (pixels.min() < 0 or pixels.max() >= rows):
        raise ValueError(f"pixels: indices must lie in [0, width * height = {rows}) with scatter")
    check.array("out_rgba", out_rgba, np.float32, (rows, 4))
    check.array("out_depth", out_depth, np.float32, (rows,))
    check.array("out_counts", out_counts, np.int32, (rows, 3))
    if npix == 0:
        return
    kernel = composite_kernel(color.shape[3] == 3, int(jitter) >= 0)
    threads.run(kernel, (alpha, color, pyr, pdims, poffs, bool(use_pyr), mask0, bounds_min, bounds_max, cam, w2i, width, height,
                         pixels, float(step), float(step_exp), float(eps), bg, cue, out_rgba, out_depth, out_counts,
                         fp, bool(scatter), float(lead), int(jitter), alpha.reshape(-1), color.reshape(-1),
                         mask0.reshape(-1), bool(nearest)),
                block=max(int(block), 1), per_frame=True)


def _check_volume(alpha, color, pyr, pdims, poffs, mask0):
    """Check the volume arguments of the ray kernels; return (nz, ny, nx)."""
    check.array("alpha", alpha, np.float32, 3)
    nz, ny, nx = (s - 2 for s in alpha.shape)
    if min(nz, ny, nx) < 1:
        raise ValueError(f"alpha: shape {alpha.shape}, expected a padded (nz + 2, ny + 2, nx + 2) volume, n >= 1")
    check.array("color", color, np.float32, 4)
    if color.shape[:3] != alpha.shape or color.shape[3] not in (1, 3):
        raise ValueError(f"color: shape {color.shape}, expected {alpha.shape + ('1 or 3',)}")
    check.array("pyr", pyr, np.uint8, 1)
    nlev = check.array("pdims", pdims, np.int64, 2)
    if pdims.shape[1] != 3 or nlev < 1:
        raise ValueError(f"pdims: shape {pdims.shape}, expected (levels >= 1, 3)")
    check.array("poffs", poffs, np.int64, (nlev,))
    check.array("mask0", mask0, np.uint8, 3)
    if mask0.size and mask0.shape != (nz + 1, ny + 1, nx + 1):
        raise ValueError(f"mask0: shape {mask0.shape}, expected {(nz + 1, ny + 1, nx + 1)} or empty")
    return nz, ny, nx


def _check_view(cam, w2i, bg, cue):
    check.array("cam", cam, np.float64, (15,), contiguous=False)
    check.array("w2i", w2i, np.float64, (3, 4), contiguous=False)
    check.array("bg", bg, np.float64, (3,), contiguous=False)
    check.array("cue", cue, np.float64, (4,), contiguous=False)
