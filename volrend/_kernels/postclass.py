"""Post-classification ray casting: interpolate, then classify and shade at each sample.

The thesis classifies and shades voxels, then interpolates colour and opacity along the
ray (pre-classification, :mod:`.raycast`).  Here each sample interpolates the data value
and the gradient trilinearly, looks its opacity up in the (value, gradient magnitude)
table of eqs. 2.2-2.4, corrects it for the step (eq. 5.1), takes its base colour from the
colour table by value and shades it by eq. 2.1 with the interpolated gradient's
direction (two-sided, as the voxel shader), then composites front to back (eq. 2.11).

With ``preintegrated`` the ray composites *segments* between consecutive samples instead
(Engel, Kraus & Ertl 2001): the opacity and the opacity-weighted base colour of a segment
whose value runs linearly from ``sf`` to ``sb`` come from a table over (gradient
magnitude, sf, sb) built for the step (:func:`preintegration_table`), so a thin shell the
samples step over still shows; the segment is shaded with the mean of its two ends'
gradients (eq. 2.1 is affine in the base colour: ``K D + α S``).

Empty space is skipped exactly with the per-cell value ranges of the projection stages
(cells of 4 and 16 voxels): a cell whose value range covers only table rows of zero
opacity (at any gradient magnitude) holds only samples of opacity 0.  Rays start and
stop at the depth range of the occupied cells that project onto their pixel (ray
bounds, as for hierarchical enumeration), and inside occupied cells a byte per voxel
cell (its eight values read only transparent rows) passes point samples over without
interpolating.  The point-sample
path tests each sample's cell; the segment path walks the cells from one sample to the
next (each exit to the next cell), so a segment is skipped only when every cell it
crosses is empty.  Without ranges (``use_ranges`` False) every sample is drawn: the
brute-force path, with the same image.

Jittered ray starts: with ``jitter_seed >= 0`` ray ``pix``'s lattice is shifted by a
fraction ``h(pix, seed)`` in [0, 1) of the step (a fixed integer hash, so an image is
reproducible and a pixel's offset does not depend on which other rays are cast).
"""

import functools
import math

import numba as nb
import numpy as np

from . import check, threads
from .raycast import _cell_exit as axis_exit
from .raycast import _trilinear, depth_cue_terms, jitter_fraction, pixel_ray, ray_interval, ray_inverse
from .voxel import table_cell
from .work import first_item, next_item

_FAST = {"contract", "arcp", "nsz", "reassoc"}  # no nnan/ninf: the kernel compares with inf


@nb.njit(cache=True, inline="always")
def _cell_exit(ox, oy, oz, dx, dy, dz, inv_dx, inv_dy, inv_dz, cx, cy, cz, size):
    """Ray parameter where the ray leaves cell (cx, cy, cz) of ``size`` voxels: the
    nearest of the three axes' exits (:func:`.raycast._cell_exit`)."""
    return min(axis_exit(ox, dx, inv_dx, cx * size, (cx + 1) * size),
               axis_exit(oy, dy, inv_dy, cy * size, (cy + 1) * size),
               axis_exit(oz, dz, inv_dz, cz * size, (cz + 1) * size))


@nb.njit(cache=True, inline="always")
def _rows_empty(ranges, cx, cy, cz, occupied, origin, scale, nbins):
    """True when every table row a value of the cell's range can read has opacity 0
    (``occupied[i]`` counts the occupied rows below row i)."""
    a = (np.float64(ranges[cz, cy, cx, 0]) - origin) * scale
    b = (np.float64(ranges[cz, cy, cx, 1]) - origin) * scale
    lo, _, _ = table_cell(a, nbins)
    hi, _, _ = table_cell(b, nbins)
    return occupied[min(hi + 2, nbins)] - occupied[lo] == 0


@nb.njit(cache=True, inline="always")
def _empty_until(ranges, coarse, shift, occupied, origin, scale, nbins, ox, oy, oz, dx, dy, dz,
                 inv_dx, inv_dy, inv_dz, tc, t, nudge):
    """Walk the cells from parameter ``tc``: returns ``(t_free, cells, t_exit)`` with
    ``t_free`` the end of the run of empty cells starting at ``tc`` if it passes ``t``
    (> t), else the position inside the first occupied cell (<= t: draw), whose exit is
    then ``t_exit`` (until there, samples need no test)."""
    cells = 0
    size = 1 << shift
    coarse_size = size << 2
    while True:
        px = ox + tc * dx
        py = oy + tc * dy
        pz = oz + tc * dz
        ix = int(px)
        iy = int(py)
        iz = int(pz)
        cx = ix >> (shift + 2)
        cy = iy >> (shift + 2)
        cz = iz >> (shift + 2)
        cells += 1
        if cx < 0 or cy < 0 or cz < 0 or cx >= coarse.shape[2] or cy >= coarse.shape[1] or cz >= coarse.shape[0]:
            return tc, cells, tc  # outside the ranges (cannot happen inside the box): draw
        if _rows_empty(coarse, cx, cy, cz, occupied, origin, scale, nbins):
            te = _cell_exit(ox, oy, oz, dx, dy, dz, inv_dx, inv_dy, inv_dz, cx, cy, cz, coarse_size)
        else:
            cx = ix >> shift
            cy = iy >> shift
            cz = iz >> shift
            cells += 1
            te = _cell_exit(ox, oy, oz, dx, dy, dz, inv_dx, inv_dy, inv_dz, cx, cy, cz, size)
            if not _rows_empty(ranges, cx, cy, cz, occupied, origin, scale, nbins):
                return tc, cells, te
            te = _cell_exit(ox, oy, oz, dx, dy, dz, inv_dx, inv_dy, inv_dz, cx, cy, cz, size)
        if te < tc:
            te = tc
        tc = te + nudge
        if tc > t:
            return tc, cells, tc


@nb.njit(cache=True, inline="always")
def _corners(ox, oy, oz, dx, dy, dz, t, sy_, sz_):
    """The flat offsets (channel 0) of the sample's cell corners in the packed (value,
    gradient) array and the trilinear weights."""
    sx = ox + t * dx
    sy = oy + t * dy
    sz = oz + t * dz
    ix = int(sx)
    iy = int(sy)
    iz = int(sz)
    four = np.uint64(4)
    i000 = np.uint64(iz) * sz_ + np.uint64(iy) * sy_ + np.uint64(ix)
    return (i000 * four, (i000 + sy_) * four, (i000 + sz_) * four, (i000 + sz_ + sy_) * four,
            np.float32(sx - ix), np.float32(sy - iy), np.float32(sz - iz))


@nb.njit(cache=True, inline="always")
def _value_at(pf, j000, j010, j001, j011, wx, wy, wz):
    """The interpolated value in the cell of :func:`_corners`."""
    return _trilinear(pf, j000, j010, j001, j011, np.uint64(4), wx, wy, wz, np.float32(0.0))


@nb.njit(cache=True, inline="always")
def _sample(pf, ox, oy, oz, dx, dy, dz, t, sy_, sz_, w2i, reference):
    """Value, world gradient (per world unit) and |∇f| per reference voxel at ``t``:
    trilinear in the packed (value, d/di, d/dj, d/dk) array's cell."""
    j000, j010, j001, j011, wx, wy, wz = _corners(ox, oy, oz, dx, dy, dz, t, sy_, sz_)
    v = _value_at(pf, j000, j010, j001, j011, wx, wy, wz)
    gx, gy, gz, gm = _gradient_at(pf, j000, j010, j001, j011, wx, wy, wz, w2i, reference)
    return v, gx, gy, gz, gm


@nb.njit(cache=True, inline="always")
def _gradient_at(pf, j000, j010, j001, j011, wx, wy, wz, w2i, reference):
    """World gradient (per world unit) and |∇f| per reference voxel in the cell of
    :func:`_corners`."""
    one = np.uint64(1)
    two = np.uint64(2)
    three = np.uint64(3)
    four = np.uint64(4)
    zero = np.float32(0.0)
    gi = _trilinear(pf, j000 + one, j010 + one, j001 + one, j011 + one, four, wx, wy, wz, zero)
    gj = _trilinear(pf, j000 + two, j010 + two, j001 + two, j011 + two, four, wx, wy, wz, zero)
    gk = _trilinear(pf, j000 + three, j010 + three, j001 + three, j011 + three, four, wx, wy, wz, zero)
    # the chain rule through the world -> index map: ∇_x f = W^T ∇_index f
    gx = w2i[0, 0] * gi + w2i[1, 0] * gj + w2i[2, 0] * gk
    gy = w2i[0, 1] * gi + w2i[1, 1] * gj + w2i[2, 1] * gk
    gz = w2i[0, 2] * gi + w2i[1, 2] * gj + w2i[2, 2] * gk
    gm = math.sqrt(gx * gx + gy * gy + gz * gz)
    return gx, gy, gz, gm * reference


@nb.njit(cache=True, inline="always")
def _light_terms(gx, gy, gz, lights, shading, nc):
    """Eq. 2.1 for the (unnormalised) gradient, per channel c < nc: the factor D_c of the
    base colour and the specular term S_c, ``C_c = b_c D_c + S_c`` with ``D = ka Ca + Σ
    Cs kd |N·L|`` and ``S = Σ Cs ks |N·H|^n`` (two-sided).  lights: (S, 9) rows of
    direction, halfway, colour; shading as :func:`post_rays`.  A zero gradient has no
    normal and gets the ambient term only (§2.2.1)."""
    ka = shading[0]
    kd = shading[1]
    ks = shading[2]
    n_int = int(shading[4])
    d0 = ka * shading[5]
    d1 = ka * shading[6]
    d2 = ka * shading[7]
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    gm = math.sqrt(gx * gx + gy * gy + gz * gz)
    if gm > 0.0:
        inv = 1.0 / gm
        nx_ = gx * inv
        ny_ = gy * inv
        nz_ = gz * inv
        for q in range(lights.shape[0]):
            diffuse = kd * abs(nx_ * lights[q, 0] + ny_ * lights[q, 1] + nz_ * lights[q, 2])
            specular = 0.0
            if ks > 0.0:
                ndh = abs(nx_ * lights[q, 3] + ny_ * lights[q, 4] + nz_ * lights[q, 5])
                specular = ks * (ndh ** n_int if n_int > 0 else ndh ** shading[3])
            d0 += lights[q, 6] * diffuse
            s0 += lights[q, 6] * specular
            if nc > 1:
                d1 += lights[q, 7] * diffuse
                s1 += lights[q, 7] * specular
                d2 += lights[q, 8] * diffuse
                s2 += lights[q, 8] * specular
    return d0, d1, d2, s0, s1, s2


@nb.njit(cache=True, inline="always")
def _opacity_at(of, nv, ng, a, b):
    """Bilinear value of the flat (nv, ng) opacity table at (a, b), clamped to [0, 1] (as
    ``voxel.table2d``, with unsigned flat indices: no wraparound tests)."""
    if a <= 0.0:
        a = 0.0
    if a >= nv - 1:
        a = nv - 1.0
    if b <= 0.0:
        b = 0.0
    if b >= ng - 1:
        b = ng - 1.0
    ia = min(int(a), nv - 2)
    ib = min(int(b), ng - 2)
    fa = a - ia
    fb = b - ib
    p = np.uint64(ia * ng + ib)
    one = np.uint64(1)
    row = np.uint64(ng)
    v = ((of[p] * (1.0 - fb) + of[p + one] * fb) * (1.0 - fa)
         + (of[p + row] * (1.0 - fb) + of[p + row + one] * fb) * fa)
    return min(max(v, 0.0), 1.0)


@nb.njit(cache=True, inline="always")
def _preint_at(preint, ig, ig1, fg, ia, ia1, fa, ib, ib1, fb, ch):
    """Channel ``ch`` of the pre-integration table, trilinear in (column, front, back)."""
    e = ((preint[ig, ia, ib, ch] * (1 - fb) + preint[ig, ia, ib1, ch] * fb) * (1 - fa)
         + (preint[ig, ia1, ib, ch] * (1 - fb) + preint[ig, ia1, ib1, ch] * fb) * fa)
    e1 = ((preint[ig1, ia, ib, ch] * (1 - fb) + preint[ig1, ia, ib1, ch] * fb) * (1 - fa)
          + (preint[ig1, ia1, ib, ch] * (1 - fb) + preint[ig1, ia1, ib1, ch] * fb) * fa)
    return e + fg * (e1 - e)


@functools.lru_cache(maxsize=None)
def post_kernel(preintegrated):
    """The compiled post-classification ray kernel with or without pre-integration.

    The flag is a constant of the closure, so numba prunes the other branch: a scene
    compiles (or loads from numba's cache) only the kernel it uses.
    """
    preintegrated = bool(preintegrated)

    @nb.njit(cache=True, fastmath=_FAST, error_model="numpy", nogil=True, _nrt=False)
    def _post_rays(samples, ranges, coarse, shift, use_ranges, mask, occupied, occ_origin, occ_scale,
                   opacity, v0, v_scale, g_scale, colors, c0, c_scale, lights, shading, preint, p0, p_scale,
                   pg_scale, cam, w2i, reference, width, height, pixels, step, step_exp, eps, bg,
                   cue, jitter_seed, bounds_min, bounds_max, out_rgba, out_depth, out_counts, scatter, pf, of, ctl):
        """Cast post-classified rays (see the module docstring); arguments as
        :func:`post_rays` plus the flat views ``pf`` of ``samples`` and ``of`` of
        ``opacity``, and the control array (less ``preintegrated``: the closure's
        constant)."""
        nz = samples.shape[0] - 2
        ny = samples.shape[1] - 2
        nx = samples.shape[2] - 2
        sy_ = np.uint64(samples.shape[2])
        sz_ = np.uint64(samples.shape[1] * samples.shape[2])
        nc = colors.shape[1]
        nv = opacity.shape[0]
        ng = opacity.shape[1]
        nbins = occupied.shape[0] - 1
        k1c, k2c, dnear, drange, use_cue = depth_cue_terms(cue)
        term = 1.0 - eps
        inv_step = 1.0 / step
        nudge = 1e-6 * step
        use_bounds = use_ranges and bounds_min.shape[0] == width * height
        use_mask = use_ranges and mask.shape[0] == nz + 1
        npix = pixels.shape[0]
        i0, i1 = first_item(ctl, npix)
        while i0 < i1:
            for r in range(i0, i1):
                pix = pixels[r]
                o = pix if scatter else r
                ox, oy, oz, dx, dy, dz, cosf = pixel_ray(cam, w2i, pix, width, height)
                inv_dx, inv_dy, inv_dz = ray_inverse(dx, dy, dz)
                t0, t1 = ray_interval(ox, oy, oz, dx, dy, dz, cosf, nx, ny, nz, False, out_depth, out_depth, pix)
                shift_t = 0.0
                if jitter_seed >= 0:
                    shift_t = jitter_fraction(pix, jitter_seed) * step  # sample k at t = shift_t + k step
                # the samples (segments) of the box; with bounds, those near the occupied cells
                kbox0 = int(math.ceil((t0 - shift_t) * inv_step))
                kbox1 = int(math.floor((t1 - shift_t) * inv_step))
                if use_bounds:
                    if bounds_min[pix] == np.inf:
                        t1 = -np.inf  # no occupied cell projects onto this pixel
                    else:
                        t0 = max(t0, bounds_min[pix] / cosf)
                        t1 = min(t1, bounds_max[pix] / cosf)
                col0 = 0.0
                col1 = 0.0
                col2 = 0.0
                acc = 0.0
                depth = np.inf
                drawn = 0
                nonzero = 0
                cells = 0
                if t1 >= t0:
                    kfirst = int(math.ceil((t0 - shift_t) * inv_step))
                    klast = int(math.floor((t1 - shift_t) * inv_step))
                    if preintegrated and use_bounds:
                        # the segments that cross into and out of the bounds: one sample more each side
                        kfirst = max(kfirst - 1, kbox0)
                        klast = min(klast + 1, kbox1)
                    k = kfirst
                    have_front = False
                    vf_ = 0.0
                    gxf = 0.0
                    gyf = 0.0
                    gzf = 0.0
                    gmf = 0.0
                    tc = shift_t + k * step
                    occupied_until = -np.inf  # samples before it lie in an occupied cell already tested
                    while k <= klast:
                        t = shift_t + k * step
                        if use_ranges and t >= occupied_until:
                            if not preintegrated:
                                tc = t  # a point sample: its own cell
                            tf, visited, occupied_until = _empty_until(ranges, coarse, shift, occupied, occ_origin,
                                                                       occ_scale, nbins, ox, oy, oz, dx, dy, dz, inv_dx,
                                                                       inv_dy, inv_dz, tc, t, nudge)
                            cells += visited
                            if tf > t:  # empty up to past this sample: jump to the first sample after tf
                                kn = int(math.ceil((tf - shift_t) * inv_step))
                                if kn <= k:
                                    kn = k + 1
                                k = kn
                                tc = tf
                                have_front = False
                                continue
                            if preintegrated and not have_front and k > kfirst:
                                # the segment into this sample starts in empty space: its front value
                                vf_, gxf, gyf, gzf, gmf = _sample(pf, ox, oy, oz, dx, dy, dz, shift_t + (k - 1) * step,
                                                                  sy_, sz_, w2i, reference)
                                have_front = True
                        if preintegrated:
                            v, gx, gy, gz, gm = _sample(pf, ox, oy, oz, dx, dy, dz, t, sy_, sz_, w2i, reference)
                        else:
                            if use_mask and mask[int(oz + t * dz), int(oy + t * dy), int(ox + t * dx)] == 0:
                                # all 8 corners' values read only transparent rows: opacity 0 exactly
                                cells += 1
                                k += 1
                                continue
                            j000, j010, j001, j011, wx, wy, wz = _corners(ox, oy, oz, dx, dy, dz, t, sy_, sz_)
                            v = _value_at(pf, j000, j010, j001, j011, wx, wy, wz)
                            # a value whose table rows are all transparent needs no gradient
                            iq, _, _ = table_cell((v - occ_origin) * occ_scale, nbins)
                            if occupied[iq + 2] - occupied[iq] == 0:
                                drawn += 1
                                k += 1
                                continue
                            gx, gy, gz, gm = _gradient_at(pf, j000, j010, j001, j011, wx, wy, wz, w2i, reference)
                        drawn += 1
                        a = 0.0
                        if preintegrated:
                            if have_front:
                                # eq. 2.11 over the segment (front, this sample], pre-integrated
                                gmean = 0.5 * (gmf + gm)
                                ig, ig1, fg = table_cell(gmean * pg_scale, preint.shape[0])
                                ia, ia1, fa = table_cell((vf_ - p0) * p_scale, preint.shape[1])
                                ib, ib1, fb = table_cell((v - p0) * p_scale, preint.shape[2])
                                ex = 0.5 * (gxf + gx)
                                ey = 0.5 * (gyf + gy)
                                ez = 0.5 * (gzf + gz)
                                a = min(max(_preint_at(preint, ig, ig1, fg, ia, ia1, fa, ib, ib1, fb, 0), 0.0), 1.0)
                                if a > 0.0:
                                    wgt = 1.0 - acc
                                    if use_cue:
                                        wgt = wgt / (k1c + k2c * ((t * cosf - dnear) / drange))  # eq. 2.1 depth cue
                                    d0, d1, d2, s0, s1, s2 = _light_terms(ex, ey, ez, lights, shading, nc)
                                    # eq. 2.1 is affine in the base colour: K D + α S for the segment
                                    k0 = _preint_at(preint, ig, ig1, fg, ia, ia1, fa, ib, ib1, fb, 1)
                                    col0 += min(k0 * d0 + a * s0, a) * wgt
                                    if nc > 1:
                                        k1 = _preint_at(preint, ig, ig1, fg, ia, ia1, fa, ib, ib1, fb, 2)
                                        k2 = _preint_at(preint, ig, ig1, fg, ia, ia1, fa, ib, ib1, fb, 3)
                                        col1 += min(k1 * d1 + a * s1, a) * wgt
                                        col2 += min(k2 * d2 + a * s2, a) * wgt
                            vf_ = v
                            gxf = gx
                            gyf = gy
                            gzf = gz
                            gmf = gm
                            have_front = True
                            tc = t
                        else:
                            a = _opacity_at(of, nv, ng, (v - v0) * v_scale, gm * g_scale)  # eqs. 2.2-2.4
                            if a > 0.0:
                                if a < 1.0 and step_exp != 1.0:
                                    a = -math.expm1(step_exp * math.log1p(-a))  # eq. 5.1
                                wgt = a * (1.0 - acc)
                                if use_cue:
                                    wgt = wgt / (k1c + k2c * ((t * cosf - dnear) / drange))  # eq. 2.1 depth cue
                                ir, ir1, fr = table_cell((v - c0) * c_scale, colors.shape[0])
                                d0, d1, d2, s0, s1, s2 = _light_terms(gx, gy, gz, lights, shading, nc)
                                base = colors[ir, 0] * (1.0 - fr) + colors[ir1, 0] * fr
                                col0 += min(base * d0 + s0, 1.0) * wgt  # eqs. 2.1, 2.11
                                if nc > 1:
                                    base = colors[ir, 1] * (1.0 - fr) + colors[ir1, 1] * fr
                                    col1 += min(base * d1 + s1, 1.0) * wgt
                                    base = colors[ir, 2] * (1.0 - fr) + colors[ir1, 2] * fr
                                    col2 += min(base * d2 + s2, 1.0) * wgt
                        if a > 0.0:
                            nonzero += 1
                            if depth == np.inf:
                                depth = t * cosf
                            acc += a * (1.0 - acc)  # eq. 2.11
                            if acc >= term:
                                break
                        k += 1
                if nc == 1:
                    col1 = col0
                    col2 = col0
                rem = 1.0 - acc
                out_rgba[o, 0] = min(max(col0 + rem * bg[0], 0.0), 1.0)
                out_rgba[o, 1] = min(max(col1 + rem * bg[1], 0.0), 1.0)
                out_rgba[o, 2] = min(max(col2 + rem * bg[2], 0.0), 1.0)
                out_rgba[o, 3] = acc
                out_depth[o] = depth
                out_counts[o, 0] = drawn
                out_counts[o, 1] = nonzero
                out_counts[o, 2] = cells
            i0, i1 = next_item(ctl, npix)

    return _post_rays


def post_rays(samples, ranges, coarse, shift, use_ranges, mask, occupied, occ_origin, occ_scale, opacity, v0,
              v_scale, g_scale, colors, c0, c_scale, lights, shading, preint, p0, p_scale, pg_scale, preintegrated,
              cam, w2i, reference, width, height, pixels, step, step_exp, eps, bg, cue, jitter_seed, bounds_min,
              bounds_max, out_rgba, out_depth, out_counts, block, scatter):
    """Validate the inputs of the ray kernel of :func:`post_kernel` and run it on the thread team.

    Parameters
    ----------
    samples : (nz + 2, ny + 2, nx + 2, 4) float32
        Per voxel, padded by one voxel of edge copies: the data value and its gradient
        per index step (d/di, d/dj, d/dk), packed so a sample's corners share cache lines.
    ranges, coarse : (C., C., C., 2) float32
        Per-cell value ranges (cells of ``2**shift`` and ``2**(shift + 2)`` voxels).
    shift : int
    use_ranges : bool
        Skip empty cells (exact); False draws every sample (brute force).
    mask : (nz + 1, ny + 1, nx + 1) uint8, or (0, 0, 0)
        Per voxel cell (padded index coordinates: cell c spans [c, c + 1]), 0 where its
        eight values read only transparent table rows; point samples in such a cell are
        passed over without interpolating (one byte, as hierarchical enumeration's
        level 0).  Used with ``use_ranges`` and without pre-integration.
    occupied : (nbins + 1,) int64
        Running count of occupied rows of the table whose rows the cell test reads
        (the opacity table, or the pre-integration table's value bins), row
        ``(f - occ_origin) * occ_scale``.
    opacity : (nv, ng) float32
        Opacity per unit reference step over (value, |∇f|), row ``(f - v0) * v_scale``,
        column ``|∇f| * g_scale`` (eqs. 2.2-2.4).
    colors : (nvc, nc) float32
        Base colour by value, row ``(f - c0) * c_scale``; nc = 1 or 3.
    lights : (S, 9) float64
        Per light: world direction toward it (3), halfway vector (3), colour (3).
    shading : (8,) float64
        ka, kd, ks, specular exponent n, n as a whole number (0 if it is not), the
        ambient colour (3).
    preint : (G, B, B, 1 + nc) float32
        Pre-integrated opacity and opacity-weighted base colour over (|∇f| column, front
        value bin, back value bin) for this step (:func:`preintegration_table`).
    p0, p_scale, pg_scale : float
        Its axes: bin ``(f - p0) * p_scale``, column ``|∇f| * pg_scale``.
    preintegrated : bool
    cam : (15,) float64
    w2i : (3, 4) float64
        World to continuous index.
    reference : float
        World units per reference voxel (|∇f| per reference voxel for the table).
    width, height : int
    pixels : (n,) int64
    step : float
        Sample spacing along the ray, world units.
    step_exp : float
        The same in reference voxels (eq. 5.1).
    eps : float
        Termination at opacity ``1 - eps`` (§3.2.2).
    bg : (3,) float64
    cue : (4,) float64
        Depth cue k1, k2, nearest and farthest depth.
    jitter_seed : int
        >= 0: jittered ray starts with this seed; -1: none.
    bounds_min, bounds_max : (height * width,) float32
        Per-pixel perpendicular depth range of the occupied cells (inf/-inf where none),
        used with ``use_ranges``; empty arrays: none.
    out_rgba : (n, 4) float32, or (height * width, 4) with ``scatter``
    out_depth : (n,) float32
        Depth of the first sample (segment) with opacity > 0, inf where none.
    out_counts : (n, 3) int32
        Samples drawn, samples with opacity > 0, cells visited.
    block : int
        Rays per work item.
    scatter : bool
    """
    check.array("samples", samples, np.float32, 4)
    if samples.shape[3] != 4 or min(samples.shape[:3]) < 3:
        raise ValueError(f"samples: shape {samples.shape}, expected a padded (nz + 2, ny + 2, nx + 2, 4) volume")
    for name, r, s in (("ranges", ranges, shift), ("coarse", coarse, shift + 2)):
        check.array(name, r, np.float32, 4)
        cells = tuple(-(-n // (1 << s)) for n in samples.shape[:3]) + (2,)
        if r.shape != cells:
            raise ValueError(f"{name} must be {cells} for cells of {1 << s} voxels, got {r.shape}")
    check.array("mask", mask, np.uint8, 3)
    if mask.size and mask.shape != tuple(n - 1 for n in samples.shape[:3]):
        raise ValueError(f"mask: shape {mask.shape}, expected {tuple(n - 1 for n in samples.shape[:3])} or empty")
    check.array("occupied", occupied, np.int64, 1)
    check.array("opacity", opacity, np.float32, 2)
    if min(opacity.shape) < 2:
        raise ValueError(f"opacity: shape {opacity.shape}, expected at least 2 x 2")
    check.array("colors", colors, np.float32, 2)
    if colors.shape[1] not in (1, 3):
        raise ValueError(f"colors: shape {colors.shape}, expected (n, 1 or 3)")
    check.array("lights", lights, np.float64, 2)
    if lights.shape[1] != 9:
        raise ValueError(f"lights: shape {lights.shape}, expected (S, 9)")
    check.array("shading", shading, np.float64, (8,))
    check.array("preint", preint, np.float32, 4)
    if preintegrated and preint.shape[3] != colors.shape[1] + 1:
        raise ValueError(f"preint: shape {preint.shape}, expected (G, B, B, {colors.shape[1] + 1})")
    check.array("cam", cam, np.float64, (15,))
    check.array("w2i", w2i, np.float64, (3, 4))
    npix = check.array("pixels", pixels, np.int64, 1)
    check.array("bounds_min", bounds_min, np.float32, 1, contiguous=False)
    check.array("bounds_max", bounds_max, np.float32, (bounds_min.shape[0],), contiguous=False)
    if bounds_min.shape[0] not in (0, width * height):
        raise ValueError(f"bounds_min: {bounds_min.shape[0]} entries, expected 0 or width * height = {width * height}")
    rows = width * height if scatter else npix
    check.array("out_rgba", out_rgba, np.float32, (rows, 4))
    check.array("out_depth", out_depth, np.float32, (rows,))
    check.array("out_counts", out_counts, np.int32, (rows, 3))
    if not step > 0:
        raise ValueError(f"step must be positive, got {step!r}")
    if npix == 0:
        return
    args = (samples, ranges, coarse, int(shift), bool(use_ranges), mask, occupied, float(occ_origin),
            float(occ_scale), opacity, float(v0), float(v_scale), float(g_scale), colors, float(c0), float(c_scale),
            lights, shading, preint, float(p0), float(p_scale), float(pg_scale),
            np.ascontiguousarray(cam, dtype=np.float64), np.ascontiguousarray(w2i, dtype=np.float64), float(reference),
            int(width), int(height), pixels, float(step), float(step_exp), float(eps),
            np.ascontiguousarray(bg, dtype=np.float64), np.ascontiguousarray(cue, dtype=np.float64), int(jitter_seed),
            bounds_min, bounds_max, out_rgba, out_depth, out_counts, bool(scatter), samples.reshape(-1),
            opacity.reshape(-1))
    threads.run(post_kernel(bool(preintegrated)), args, block=max(int(block), 1), per_frame=True)


def occupied_rows(table_rows_nonzero: np.ndarray) -> np.ndarray:
    """Running count (n + 1,) int64 of the rows flagged nonzero: entry i counts rows < i."""
    flags = np.asarray(table_rows_nonzero, dtype=bool)
    return np.concatenate([[0], np.cumsum(flags, dtype=np.int64)])


def preintegration_table(opacity, v0, v_scale, g_scale, colors, c0, c_scale, step, bins=256, columns=32):
    """The pre-integrated transfer function for one step (Engel, Kraus & Ertl 2001).

    For a segment of ``step`` reference voxels whose value runs linearly from ``sf`` to
    ``sb`` at gradient magnitude g, with extinction ``τ(f, g) = -ln(1 - α(f, g))`` per
    reference voxel (α from the opacity table, eqs. 2.2-2.4, per unit step) linear between
    value bins:

        α(sf, sb) = 1 - exp(-step · (T(sb) - T(sf)) / (sb - sf))      T = ∫ τ df
        K(sf, sb) = α · (B(sb) - B(sf)) / (T(sb) - T(sf))             B = ∫ τ b df

    (the base colour b weighted by extinction along the segment; the segment's
    self-attenuation is not resolved), and at ``sf = sb`` the point values
    ``1 - exp(-step τ)`` and ``α b``.

    Parameters
    ----------
    opacity : (nv, ng) float32
    v0, v_scale, g_scale : float
        The opacity table's axes (row ``(f - v0) v_scale``, column ``g g_scale``).
    colors : (nvc, nc) float32
    c0, c_scale : float
        The colour table's axis.
    step : float
        Segment length in reference voxels.
    bins, columns : int
        Value bins over the opacity table's value range; gradient columns over its
        gradient range.

    Returns
    -------
    table : (columns, bins, bins, 1 + nc) float32
        Opacity, then the opacity-weighted base colour channels.
    p0, p_scale, pg_scale : float
        Its axes: bin ``(f - p0) p_scale``, column ``g pg_scale``.
    occupied : (bins + 1,) int64
        Running count of the value bins with τ > 0 at some gradient (for the kernel's
        empty-cell test).
    """
    nv, ng = opacity.shape
    v_hi = v0 + (nv - 1) / v_scale
    g_hi = (ng - 1) / g_scale if g_scale > 0 else 0.0
    fv = np.linspace(v0, v_hi, bins)
    gv = np.linspace(0.0, g_hi, columns)
    # the opacity table sampled bilinearly at (bin value, column gradient)
    a = np.clip((fv - v0) * v_scale, 0, nv - 1)
    b = np.clip(gv * g_scale, 0, ng - 1)
    ia = np.minimum(a.astype(np.int64), nv - 2)
    ib = np.minimum(b.astype(np.int64), ng - 2)
    fa = (a - ia)[None, :]
    fb = (b - ib)[:, None]
    op = opacity.astype(np.float64)
    alpha = ((op[ia, :][:, ib].T * (1 - fb) + op[ia, :][:, ib + 1].T * fb) * (1 - fa)
             + (op[ia + 1, :][:, ib].T * (1 - fb) + op[ia + 1, :][:, ib + 1].T * fb) * fa)  # (columns, bins)
    tau = -np.log1p(-np.clip(alpha, 0.0, 1.0 - 1e-6))
    ca = np.clip((fv - c0) * c_scale, 0, colors.shape[0] - 1)
    ic = np.minimum(ca.astype(np.int64), max(colors.shape[0] - 2, 0))
    fc = (ca - ic)[:, None]
    col = colors[ic].astype(np.float64) * (1 - fc) + colors[np.minimum(ic + 1, colors.shape[0] - 1)] * fc  # (bins, nc)
    nc = colors.shape[1]

    def integral(x):  # trapezoid running integral over bins, along the last axis
        out = np.zeros(x.shape)
        out[..., 1:] = np.cumsum(0.5 * (x[..., 1:] + x[..., :-1]), axis=-1)
        return out

    T = integral(tau)  # (columns, bins)
    i = np.arange(bins)
    span = (i[None, :] - i[:, None]).astype(np.float64)  # (front, back)
    same = span == 0
    safe = np.where(same, 1.0, span)
    dT = T[:, None, :] - T[:, :, None]  # (columns, front, back)
    mean_tau = np.where(same[None], tau[:, :, None], dT / safe[None])
    table = np.empty((columns, bins, bins, 1 + nc), dtype=np.float32)
    seg_alpha = -np.expm1(-step * np.maximum(mean_tau, 0.0))
    table[..., 0] = seg_alpha
    for c in range(nc):
        B = integral(tau * col[None, :, c])
        dB = B[:, None, :] - B[:, :, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(np.abs(dT) > 1e-12, dB / np.where(np.abs(dT) > 1e-12, dT, 1.0),
                             0.5 * (col[:, c][:, None] + col[:, c][None, :])[None])
        ratio = np.where(same[None], col[:, c][None, :, None], ratio)
        table[..., 1 + c] = seg_alpha * np.clip(ratio, 0.0, None)
    p_scale = (bins - 1) / (v_hi - v0) if v_hi > v0 else 1.0
    pg_scale = (columns - 1) / g_hi if g_hi > 0 else 0.0
    return table, float(v0), float(p_scale), float(pg_scale), occupied_rows((tau > 0).any(axis=0))


@nb.njit(cache=True, nogil=True, _nrt=False)
def _cell_mask(samples, occupied, origin, scale, out, ctl):
    """Work items of :func:`cell_mask` (one z slab of cells each)."""
    nbins = occupied.shape[0] - 1
    nz, ny, nx = out.shape
    z0, z1 = first_item(ctl, nz)
    while z0 < z1:
        for z in range(z0, z1):
            for y in range(ny):
                for x in range(nx):
                    lo = np.inf
                    hi = -np.inf
                    for dz in range(2):
                        for dy in range(2):
                            for dx in range(2):
                                v = samples[z + dz, y + dy, x + dx, 0]
                                lo = min(lo, v)
                                hi = max(hi, v)
                    a, _, _ = table_cell((np.float64(lo) - origin) * scale, nbins)
                    b, _, _ = table_cell((np.float64(hi) - origin) * scale, nbins)
                    out[z, y, x] = 1 if occupied[min(b + 2, nbins)] - occupied[a] > 0 else 0
        z0, z1 = next_item(ctl, nz)


def cell_mask(samples, occupied, origin, scale, out):
    """Mark the voxel cells whose eight values can read an occupied table row.

    samples: (nz + 2, ny + 2, nx + 2, 4) float32 (value in channel 0); occupied:
    (nbins + 1,) int64 running count, row ``(f - origin) * scale``; out: (nz + 1, ny + 1,
    nx + 1) uint8, cell c between padded voxels c and c + 1 per axis.
    """
    check.array("samples", samples, np.float32, 4)
    check.array("occupied", occupied, np.int64, 1)
    check.array("out", out, np.uint8, tuple(n - 1 for n in samples.shape[:3]))
    threads.run(_cell_mask, (samples, occupied, float(origin), float(scale), out), block=1)
