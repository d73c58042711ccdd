"""Intensity projections along rays: maximum (MIP), minimum (MinIP) and average.

Rays sample the interpolated data value on the same lattice as the compositing ray
caster (sample ``k`` at ``t = k * step``), inside the volume box and, for a thin slab,
inside the slab's depth range.  MIP and MinIP skip, exactly, every cell of a value
range level whose maximum cannot raise the ray's current maximum (whose minimum cannot
lower its current minimum): a trilinear value lies between the minimum and the maximum
of its cell's eight voxels, so every skipped sample would have left the projection as
it is.  The ray's extreme starts at the window's floor (ceiling for MinIP), so cells
that lie wholly below the floor are skipped too and a ray whose samples all lie there
keeps the background.  Without skipping (``use_ranges`` False) the kernel draws every
sample: the brute-force projection, with the same result.

Sample positions are 32.32 fixed-point numbers (voxels of padded index space): a ray's
sample k lies at the position of its first sample in the box plus ``k - kfirst`` times
its step, both rounded to 2**-32 voxel (so within (k - kfirst + 1) 2**-33 voxel of the
floating-point ray: 10**-7 voxel after a thousand samples).  Integer sums are
exact, so every loop of every kernel reaches sample k at the same point bit for bit,
whether it steps there one sample at a time (three integer additions) or jumps; a
sample's voxel cell is the integer part (a shift) and its trilinear weights the fraction.

A ray walks the coarse cells it crosses front to back, as a 3-D DDA (Amanatides & Woo
1987) settled in integers: per axis the first sample on the next cell is found once by
division, and each boundary after it by Bresenham's remainder (:func:`_axis_start`,
:func:`_axis_advance`), so a span of samples holds exactly the samples whose positions
lie in its cell.  In a coarse cell that could change the projection, each sample looks
up the fine cell that holds its own voxel cell (one load, indexed by its position's
integer part shifted down) and is interpolated only if that cell could change the
projection.  A tie keeps the earlier sample, as brute force's single pass does, so the
depth is brute force's too.  The trilinear lerps are fused multiply-adds written out
(:func:`.raycast.fused_multiply_add`), and the kernels are compiled without LLVM's
contraction and reassociation, so brute force and cell skipping compute each sample bit
for bit alike wherever the optimiser places it.

Each ray first draws the three samples beside the lattice index at which the ray before
it in the same work item (its neighbour in the image row) found its extreme: rays side
by side see nearly the same values, so the ray's extreme starts close to its final value
and far more cells are skipped.  Those samples are real samples of this ray, so the
result is still exact, and the walk does not draw them again.  Once the ray holds the
volume's own extreme (the least minimum, for MinIP, of every coarse cell: often the
scanner's floor value), no cell past the chosen sample can count, and the walk ends.

Each blend mode is a kernel of its own (:func:`projection_kernel`), compiled on first
use.  Rays outside each image row's span of the volume box's outline
(:func:`footprint_rows`) are written as misses without a look: most of a frame's rays
miss the head's box, and a miss's set-up cost as much as a short ray.  The kernel writes
each ray's gray through the window as well.
"""

import functools
import math

import numba as nb
import numpy as np

from . import threads
from .raycast import column_row_ray, fused_multiply_add, ray_inverse
from .work import first_item, next_item

MAXIMUM = 0
MINIMUM = 1
AVERAGE = 2
ATTENUATED = 3  # attenuated MIP (napari's): each sample's windowed value, dimmed by what lies in front


@nb.njit(cache=True, inline="always")
def _value(vf, ix, iy, iz, wx, wy, wz, sy_, sz_, nearest):
    """The data value at a sample: trilinear in its voxel cell (seven lerps, each one
    fused multiply-add), or the nearest voxel."""
    one = np.uint64(1)
    i000 = np.uint64(iz) * sz_ + np.uint64(iy) * sy_ + np.uint64(ix)
    if nearest:
        if wx >= 0.5:
            i000 += one
        if wy >= 0.5:
            i000 += sy_
        if wz >= 0.5:
            i000 += sz_
        return vf[i000]
    i010 = i000 + sy_
    i001 = i000 + sz_
    i011 = i001 + sy_
    a = vf[i000]
    c00 = fused_multiply_add(wx, vf[i000 + one] - a, a)
    a = vf[i010]
    c10 = fused_multiply_add(wx, vf[i010 + one] - a, a)
    a = vf[i001]
    c01 = fused_multiply_add(wx, vf[i001 + one] - a, a)
    a = vf[i011]
    c11 = fused_multiply_add(wx, vf[i011 + one] - a, a)
    c0 = fused_multiply_add(wy, c10 - c00, c00)
    c1 = fused_multiply_add(wy, c11 - c01, c01)
    return fused_multiply_add(wz, c1 - c0, c0)


@nb.njit(cache=True, inline="always")
def _gray_pixel(rgba, o, v, low, width, background):
    """Row ``o`` of ``rgba``: the projected value ``v`` (float32) through the window
    (``low`` its floor, ``width`` its width, float32) as opaque gray, or the background
    (alpha 0) where ``v`` is NaN (the ray saw no sample)."""
    zero = np.float32(0.0)
    one = np.float32(1.0)
    if np.isfinite(v):
        g = (v - low) / width
        g = min(max(g, zero), one)
        rgba[o, 0] = g
        rgba[o, 1] = g
        rgba[o, 2] = g
        rgba[o, 3] = one
    else:
        rgba[o, 0] = np.float32(background[0])
        rgba[o, 1] = np.float32(background[1])
        rgba[o, 2] = np.float32(background[2])
        rgba[o, 3] = zero


@nb.njit(cache=True, inline="always")
def _write_ray(o, value, depth, drawn, changed, cells, out_value, out_depth, out_counts, gray, rgba, low, width,
               background):
    """Row ``o`` of the outputs: the projected value, depth and counts, and with ``gray``
    the value's gray (:func:`_gray_pixel`)."""
    out_value[o] = value
    out_depth[o] = depth
    out_counts[o, 0] = drawn
    out_counts[o, 1] = changed
    out_counts[o, 2] = cells
    if gray:
        _gray_pixel(rgba, o, out_value[o], low, width, background)


@nb.njit(cache=True, inline="always")
def _skippable(bounds, cx, cy, cz, mode, best, start, chosen):
    """True when no sample in the cell can change the projection: its maximum (in
    ``bounds``) is below the ray's maximum (for MinIP its minimum above the ray's
    minimum), or equal to it with the cell starting past the chosen sample (a tie there
    would not be the first sample with that value).  ``chosen`` < 0: nothing counted
    yet, ``best`` is the floor, and values at the floor never count."""
    return _bound_skips(bounds[cz, cy, cx], mode, best, start, chosen)


@nb.njit(cache=True, inline="always")
def _bound_skips(bound, mode, best, start, chosen):
    """True when a cell of this bound, starting at lattice index ``start``, holds no
    sample that can change the projection (see :func:`_skippable`)."""
    if bound == best:
        return chosen < 0 or start > chosen
    return bound < best if mode == MAXIMUM else bound > best


@nb.njit(cache=True, inline="always")
def _better(v, k, best, chosen, mode):
    """True when sample k of value v becomes the projection: a new extreme, or the
    extreme again at an earlier sample than the chosen one (the seed's samples are drawn
    before those in front of them, and brute force keeps the first sample of the
    extreme)."""
    if v == best:
        return chosen >= 0 and k < chosen
    return v > best if mode == MAXIMUM else v < best


FRACTION_BITS = 32  # sample positions: 32.32 fixed point, in voxels of padded index space
_FRACTION_MASK = (1 << FRACTION_BITS) - 1
_FRACTION_UNIT = float(1 << FRACTION_BITS)


@nb.njit(cache=True, inline="always")
def _fixed(x):
    """A coordinate or a step (voxels) as a 32.32 fixed-point int64, rounded to nearest."""
    return np.int64(round(x * _FRACTION_UNIT))


@nb.njit(cache=True, inline="always")
def _value_at(vf, px, py, pz, sy_, sz_, nearest):
    """The data value at the fixed-point position (px, py, pz): its voxel cell is the
    integer part, its weights the fraction (in float32, exact powers of two apart)."""
    scale = np.float32(1.0 / _FRACTION_UNIT)
    return _value(vf, px >> FRACTION_BITS, py >> FRACTION_BITS, pz >> FRACTION_BITS,
                  np.float32(px & _FRACTION_MASK) * scale, np.float32(py & _FRACTION_MASK) * scale,
                  np.float32(pz & _FRACTION_MASK) * scale, sy_, sz_, nearest)


@nb.njit(cache=True, inline="always")
def _position(pxf, pyf, pzf, dxf, dyf, dzf, steps):
    """The fixed-point position ``steps`` samples past (pxf, pyf, pzf), for steps
    (dxf, dyf, dzf): exact integer sums, the same point however a loop gets there."""
    return pxf + steps * dxf, pyf + steps * dyf, pzf + steps * dzf


@nb.njit(cache=True, inline="always")
def _fine_bound(rf, px, py, pz, shift, cells_y, cells_x):
    """The bound of the fine cell (of ``2**shift`` voxels) that holds the voxel cell of the
    fixed-point position (px, py, pz): its integer part shifted down, so exact for every
    sample in it; ``rf`` is the flat (Cz, Cy, Cx) plane of bounds."""
    s = FRACTION_BITS + shift
    return rf[np.uint64(((pz >> s) * cells_y + (py >> s)) * cells_x + (px >> s))]


@nb.njit(cache=True, inline="always")
def _box_interval(o, d, inv, hi, t0, t1):
    """Intersect [t0, t1] with the parameters where ``0.5 <= o + t d <= hi`` (one axis
    of the volume box in padded index space), multiplying by ``inv = 1 / d``: a ray
    costs no division here, and most of a frame's rays miss the box."""
    if d == 0.0:
        if o < 0.5 or o > hi:
            return 1.0, 0.0
        return t0, t1
    ta = (0.5 - o) * inv
    tb = (hi - o) * inv
    if ta > tb:
        ta, tb = tb, ta
    return max(t0, ta), min(t1, tb)


@nb.njit(cache=True)
def _axis_start(p0, d, s, base):
    """One axis of the walk over cells of ``2**(s - FRACTION_BITS)`` voxels, from sample
    ``base`` at fixed-point position ``p0`` (sample j at ``p0 + (j - base) d``): (cell,
    next, rest, size, whole, part, direction).  ``cell`` holds sample ``base`` (its
    position shifted down: exact); ``next`` is the first sample on another cell, and
    ``rest`` its remainder, from which each later boundary follows in integers
    (:func:`_axis_advance`, as in Bresenham's line): with ``Y = m size + rest`` the
    distance from p0 to the boundary (less one, going up), ``next = base + m + 1``, and
    each boundary adds ``2**s = whole size + part`` to Y."""
    c = p0 >> s
    if d == 0:
        return c, np.int64(1) << 62, np.int64(0), np.int64(1), np.int64(0), np.int64(0), 0
    size = abs(d)
    if d > 0:
        y = ((c + 1) << s) - p0 - 1  # sample j is on the next cell once p0 + (j - base) d >= (c + 1) 2**s
    else:
        y = p0 - (c << s)  # and, going down, once p0 + (j - base) d < c 2**s
    inverse = 1.0 / size
    m = _quotient(y, size, inverse)
    whole = _quotient(np.int64(1) << s, size, inverse)
    return c, base + m + 1, y - m * size, size, whole, (np.int64(1) << s) - whole * size, 1 if d > 0 else -1


@nb.njit(cache=True)
def _quotient(y, size, inverse):
    """``y // size`` for ``y >= 0``, ``size > 0`` (int64), from the floating-point estimate
    ``y * inverse`` (``inverse = 1 / size``) settled exactly in integers: cheaper than
    a 64-bit integer division, of which a ray's walk would need six."""
    m = np.int64(y * inverse)
    while m * size > y:
        m -= 1
    while (m + 1) * size <= y:
        m += 1
    return m


@nb.njit(cache=True, inline="always")
def _axis_advance(c, j, rest, size, whole, part, direction, k):
    """Move one axis of the walk on to sample ``k`` (see :func:`_axis_start`): while its
    next boundary is at or before sample k, step into the next cell and find the boundary
    after, exactly."""
    while j <= k:
        c += direction
        j += whole
        rest += part
        if rest >= size:
            rest -= size
            j += 1
    return c, j, rest

@nb.njit(cache=True, inline="always")
def _extreme_samples(vf, mode, nearest, oxf, oyf, ozf, dxf, dyf, dzf, base, ka, kb, sy_, sz_, best, chosen, drawn,
                     changed):
    """MIP/MinIP over the samples ``ka <= k < kb``, every one drawn, front to back
    (sample k at ``(oxf, oyf, ozf) + (k - base) (dxf, dyf, dzf)``, fixed point)."""
    px, py, pz = _position(oxf, oyf, ozf, dxf, dyf, dzf, ka - base)
    for j in range(ka, kb):
        v = _value_at(vf, px, py, pz, sy_, sz_, nearest)
        drawn += 1
        if _better(v, j, best, chosen, mode):
            best = v
            chosen = j
            changed += 1
        px, py, pz = _position(px, py, pz, dxf, dyf, dzf, 1)
    return best, chosen, drawn, changed


@nb.njit(cache=True, inline="always")
def _extreme_span(vf, rf, cells_y, cells_x, shift, mode, nearest, oxf, oyf, ozf, dxf, dyf, dzf, base, ka, kb, extreme,
                  sy_, sz_, best, chosen, drawn, changed):
    """MIP/MinIP over the samples ``ka <= k < kb`` (of one coarse cell), front to back
    (positions as for :func:`_extreme_samples`).  A sample whose fine cell
    (:func:`_fine_bound`) cannot change the projection is passed over with one load, the
    others are interpolated."""
    px, py, pz = _position(oxf, oyf, ozf, dxf, dyf, dzf, ka - base)
    for k in range(ka, kb):
        if not _bound_skips(_fine_bound(rf, px, py, pz, shift, cells_y, cells_x), mode, best, k, chosen):
            v = _value_at(vf, px, py, pz, sy_, sz_, nearest)
            drawn += 1
            if _better(v, k, best, chosen, mode):
                best = v
                chosen = k
                changed += 1
                if best == extreme:
                    break  # no later sample can count
        px, py, pz = _position(px, py, pz, dxf, dyf, dzf, 1)
    return best, chosen, drawn, changed


@nb.njit(cache=True, inline="always")
def _attenuated_samples(vf, rf, cells_y, cells_x, shift, test, nearest, oxf, oyf, ozf, dxf, dyf, dzf, base, ka, kb, sy_,
                        sz_, floor, window_width, attenuation, best, chosen, dim, total, drawn, changed):
    """The attenuated MIP over the samples ``ka <= k < kb``, front to back: each sample's
    windowed gray v (clamped to [0, 1]) dimmed by ``dim = exp(-attenuation S)``, S the
    grays in front of it; returns the state and whether the ray is done (``dim`` no
    greater than the maximum: no later sample can exceed it).  With ``test`` a sample
    whose fine cell (:func:`_fine_bound`, maxima in ``rf``) lies at or below the window's
    floor is passed over: its gray is 0, which neither counts nor dims."""
    px, py, pz = _position(oxf, oyf, ozf, dxf, dyf, dzf, ka - base - 1)
    for k in range(ka, kb):
        px, py, pz = _position(px, py, pz, dxf, dyf, dzf, 1)
        if test and _fine_bound(rf, px, py, pz, shift, cells_y, cells_x) <= floor:
            continue
        v = (_value_at(vf, px, py, pz, sy_, sz_, nearest) - floor) / window_width
        drawn += 1
        if v <= 0.0:
            continue  # gray 0: it neither counts nor dims what lies behind
        if v > 1.0:
            v = 1.0
        a = np.float32(v * dim)
        if a > best:  # strictly: the first sample of the maximum is kept
            best = a
            chosen = k
            changed += 1
        total += v
        dim = np.exp(np.float32(-attenuation * total))  # expf: cheaper, and a gray level needs no more
        if dim <= best:
            return best, chosen, dim, total, drawn, changed, True
    return best, chosen, dim, total, drawn, changed, False


@nb.njit(cache=True, inline="always")
def _attenuated_ray(vf, rf, cells_y, cells_x, coarse, shift, coarse_shift, use_ranges, nearest, oxf, oyf, ozf, dxf,
                    dyf, dzf, kfirst, kend, sy_, sz_, floor, window_width, attenuation):
    """The attenuated MIP of one ray's samples ``kfirst <= k < kend``: (best, chosen,
    drawn, changed, cells).  With ``use_ranges`` the coarse cells are walked front to back
    (:func:`_axis_start`, :func:`_axis_advance`) and one whose maximum is at or below the
    window's floor is passed over, as is, in the others, each sample whose fine cell is
    (:func:`_attenuated_samples`): their samples all have gray 0, which neither counts nor
    dims (exact).  Every other sample is drawn, in order."""
    best = np.float32(0.0)
    chosen = -1
    dim = 1.0
    total = 0.0
    drawn = 0
    changed = 0
    cells = 0
    if not use_ranges:
        best, chosen, dim, total, drawn, changed, done = _attenuated_samples(
            vf, rf, cells_y, cells_x, shift, False, nearest, oxf, oyf, ozf, dxf, dyf, dzf, kfirst, kfirst, kend, sy_,
            sz_, floor, window_width, attenuation, best, chosen, dim, total, drawn, changed)
        return best, chosen, drawn, changed, cells
    s = FRACTION_BITS + coarse_shift
    cx, next_x, rest_x, size_x, whole_x, part_x, dir_x = _axis_start(oxf, dxf, s, kfirst)
    cy, next_y, rest_y, size_y, whole_y, part_y, dir_y = _axis_start(oyf, dyf, s, kfirst)
    cz, next_z, rest_z, size_z, whole_z, part_z, dir_z = _axis_start(ozf, dzf, s, kfirst)
    done = False
    k = kfirst
    while k < kend and not done:
        kn = min(next_x, next_y, next_z, kend)
        cells += 1
        if coarse[cz, cy, cx] > floor:
            best, chosen, dim, total, drawn, changed, done = _attenuated_samples(
                vf, rf, cells_y, cells_x, shift, True, nearest, oxf, oyf, ozf, dxf, dyf, dzf, kfirst, k, kn, sy_, sz_,
                floor, window_width, attenuation, best, chosen, dim, total, drawn, changed)
            cells += kn - k
        k = kn
        cx, next_x, rest_x = _axis_advance(cx, next_x, rest_x, size_x, whole_x, part_x, dir_x, k)
        cy, next_y, rest_y = _axis_advance(cy, next_y, rest_y, size_y, whole_y, part_y, dir_y, k)
        cz, next_z, rest_z = _axis_advance(cz, next_z, rest_z, size_z, whole_z, part_z, dir_z, k)
    return best, chosen, drawn, changed, cells


# no nnan/ninf: the kernel compares with inf and NaN; no contract/reassoc: LLVM would
# fuse or reorder a sample's arithmetic differently in different loops
_FAST = {"arcp", "nsz"}


@functools.lru_cache(maxsize=None)
def projection_kernel(mode, shift, coarse_shift):
    """The compiled projection kernel for one blend mode (and fine-cell size).

    ``mode`` (:data:`MAXIMUM`, :data:`MINIMUM`, :data:`AVERAGE` or :data:`ATTENUATED`)
    and ``shift`` are constants of the closure, so each mode is a kernel of its own,
    compiled (or loaded from numba's cache) on first use only, with the branches of the
    others pruned from its sample loops: a first MIP compiles in about 5 s where the
    kernel of all four modes took 19 s.  Nearest or trilinear values (``nearest``) stay
    a run-time argument: made constant too, they ran no faster and doubled the kernels
    to compile.  Brute force and cell skipping (``use_ranges``) stay run-time choices
    inside one kernel as well.

    The compiled kernel is serial and ``nogil``: the thread team runs it on several
    threads, each taking rays in work items from the shared control array ``ctl`` (see
    :mod:`.work`).  It is called as ``kernel(values, vf, ranges, coarse, use_ranges,
    nearest, cam, w2i, width, height, pixels, step, slab, floor, extreme, out_value,
    out_depth, out_counts, scatter, window_width, attenuation, row_spans, rgba, gray_low,
    gray_width, background, ctl)``.

    Parameters (arrays and scalars only)
    ----------
    values : (nz + 2, ny + 2, nx + 2) float32
        Data values padded by one voxel of edge copies.
    vf : (values.size,) float32
        ``values.reshape(-1)`` (no array is made inside the kernel).
    ranges : (Cz, Cy, Cx) float32
        Per cell of ``2**shift`` voxels (padded index coordinates: cell c spans
        [c 2**shift, (c + 1) 2**shift]) the maximum (MIP and the attenuated MIP; for
        MinIP the minimum) of every value a sample in it can interpolate.
    coarse : (Dz, Dy, Dx) float32
        The same for cells of ``2**coarse_shift`` voxels, tested first: a ray crosses
        empty or dim regions a coarse cell at a time.
    shift, coarse_shift : int
        log2 of the fine and of the coarse cell size (0 <= shift < coarse_shift).
    use_ranges : bool
        Skip cells that cannot change the projection (MIP, MinIP; for the attenuated
        MIP the cells at or below the window's floor); False draws every sample (brute
        force).
    mode : int
        :data:`MAXIMUM`, :data:`MINIMUM`, :data:`AVERAGE` or :data:`ATTENUATED`: the
        attenuated MIP, the greatest ``v_k exp(-attenuation S_k)`` over the samples, where
        ``v_k`` is sample k's value through the window, clamped to [0, 1] (``(value -
        floor) / window_width``), and ``S_k`` the sum of ``v_j`` over the samples in front
        of it; drawn front to back until ``exp(-attenuation S_k)`` is no greater than
        the maximum so far (no later sample can then exceed it: exact), passing over the
        cells at or below the window's floor with ``use_ranges``.
    nearest : bool
        Nearest-voxel values instead of trilinear.
    cam : (15,) float64
        As for the compositing kernel.
    w2i : (3, 4) float64
        World to continuous index.
    width, height : int
    pixels : (n,) int64
        Flat pixel indices.
    step : float
        Sample spacing along the ray, world units.
    slab : (2,) float64
        Perpendicular depth range (world units from the camera plane) samples must lie in;
        (-inf, inf) for none.
    floor : float
        MIP: the ray's maximum starts here (values at or below it never count); MinIP:
        the ray's minimum starts here (values at or above it never count); attenuated
        MIP: the window's floor (values at or below it count 0).  Average: ignored.
    extreme : float32
        The volume's extreme: MIP, the greatest maximum of ``coarse``; MinIP, its least
        minimum.  A ray that holds it stops looking past its chosen sample.
    out_value : (n,) float32, or (height * width,) with ``scatter``
        The projected value: ``floor`` where the ray has samples but none counted (the
        attenuated MIP: its gray, 0 there), NaN where it has none (it misses the volume
        or the slab).
    out_depth : (n,) float32, or (height * width,)
        Perpendicular depth of the chosen sample (MIP, MinIP; the first sample for the
        average); inf where none.
    out_counts : (n, 3) int32, or (height * width, 3)
        Samples drawn, samples that changed the projection, cells visited (with cell
        skipping: the coarse cells crossed, plus one fine cell per sample of those coarse
        cells that could change the projection).
    scatter : bool
        Write ray r's results at row ``pixels[r]`` instead of row r.
    window_width : float
        Attenuated MIP: the window's width, data units (else ignored).
    attenuation : float
        Attenuated MIP: the attenuation per sample of full windowed value (>= 0; 0 gives
        the MIP of the windowed values).
    row_spans : (height, 2) int64
        Per image row, the first and last column whose ray can meet the volume box
        (conservative); a ray outside them is a miss (NaN, inf, no counts) at once.
    rgba : (n, 4) float32, or (height * width, 4) with ``scatter``; or (0, 4)
        Each ray's value through the window as opaque gray, the background where it
        saw no sample; (0, 4): values only.
    gray_low, gray_width : float
        The window's floor and width, data units (the attenuated MIP: 0.0 and 1.0, its
        value being a gray already).
    background : (3,) float64
        The color of rays that saw no sample.
    ctl : (8,) int64
        The thread team's control array (work items, cancel flag, progress).

    Returns
    -------
    numba dispatcher
        The kernel; ``mode``, ``shift`` and ``coarse_shift`` are its constants.
    """
    mode = int(mode)
    shift = int(shift)
    coarse_shift = int(coarse_shift)
    if not 0 <= shift < coarse_shift:
        raise ValueError(f"need 0 <= shift < coarse_shift, got {shift} and {coarse_shift}")
    if mode not in (MAXIMUM, MINIMUM, AVERAGE, ATTENUATED):
        raise ValueError(f"mode must be MAXIMUM, MINIMUM, AVERAGE or ATTENUATED, got {mode!r}")

    # the average skips nothing, so its sum may be reordered (LLVM then vectorises it)
    fastmath = _FAST | {"reassoc"} if mode == AVERAGE else _FAST

    @nb.njit(cache=True, fastmath=fastmath, error_model="numpy", nogil=True, _nrt=False)
    def _project(values, vf, ranges, coarse, use_ranges, nearest, cam, w2i, width, height, pixels, step, slab, floor,
                 extreme, out_value, out_depth, out_counts, scatter, window_width, attenuation, row_spans, rgba,
                 gray_low, gray_width, background, ctl):
        nz = values.shape[0] - 2
        ny = values.shape[1] - 2
        nx = values.shape[2] - 2
        sy_ = np.uint64(values.shape[2])
        sz_ = np.uint64(values.shape[1] * values.shape[2])
        inv_step = 1.0 / step
        npix = pixels.shape[0]
        gray = rgba.shape[0] > 0
        low32 = np.float32(gray_low)
        width32 = np.float32(gray_width)
        near_slab = slab[0] > -np.inf
        far_slab = slab[1] < np.inf
        rf = ranges.reshape(-1)
        cells_y = ranges.shape[1]
        cells_x = ranges.shape[2]
        width64 = np.int64(width)
        inverse_width = 1.0 / width
        coarse_bits = FRACTION_BITS + coarse_shift  # a fixed-point position's coarse cell: shifted down
        i0, i1 = first_item(ctl, npix)
        while i0 < i1:
            seed = -1  # the previous ray's chosen sample in this work item
            for r in range(i0, i1):
                pix = pixels[r]
                o = pix if scatter else r
                row = _quotient(pix, width64, inverse_width)
                column = pix - row * width
                if column < row_spans[row, 0] or column > row_spans[row, 1]:  # outside the box's footprint
                    _write_ray(o, np.float32(np.nan), np.inf, 0, 0, 0, out_value, out_depth, out_counts, gray, rgba,
                               low32, width32, background)
                    seed = -1
                    continue
                ox, oy, oz, dx, dy, dz, cosf = column_row_ray(cam, w2i, column, row, width, height)
                inv_dx, inv_dy, inv_dz = ray_inverse(dx, dy, dz)
                t0, t1 = _box_interval(ox, dx, inv_dx, nx + 0.5, 0.0, np.inf)
                t0, t1 = _box_interval(oy, dy, inv_dy, ny + 0.5, t0, t1)
                t0, t1 = _box_interval(oz, dz, inv_dz, nz + 0.5, t0, t1)
                if near_slab and slab[0] / cosf > t0:
                    t0 = slab[0] / cosf
                if far_slab and slab[1] / cosf < t1:
                    t1 = slab[1] / cosf
                best = np.float32(floor)
                total = 0.0
                depth = np.inf
                drawn = 0
                changed = 0
                cells = 0
                chosen = -1  # the lattice index of the chosen sample (MIP, MinIP)
                has_samples = False
                if t1 >= t0:
                    kfirst = int(math.ceil(t0 * inv_step))
                    kend = int(math.floor(t1 * inv_step)) + 1
                    has_samples = kend > kfirst
                    # sample k at (ox, oy, oz) + k step (dx, dy, dz), in 32.32 fixed point: exact
                    # integer sums, so every loop puts sample k at the same point, bit for bit
                    t_first = kfirst * step
                    oxf = _fixed(ox + t_first * dx)  # the position of sample kfirst
                    oyf = _fixed(oy + t_first * dy)
                    ozf = _fixed(oz + t_first * dz)
                    dxf = _fixed(dx * step)
                    dyf = _fixed(dy * step)
                    dzf = _fixed(dz * step)
                    if mode == ATTENUATED:
                        best, chosen, drawn, changed, cells = _attenuated_ray(
                            vf, rf, cells_y, cells_x, coarse, shift, coarse_shift, use_ranges, nearest, oxf, oyf, ozf,
                            dxf, dyf, dzf, kfirst, kend, sy_, sz_, floor, window_width, attenuation)
                    elif mode == AVERAGE:
                        px, py, pz = oxf, oyf, ozf
                        for k in range(kfirst, kend):
                            total += _value_at(vf, px, py, pz, sy_, sz_, nearest)
                            px, py, pz = _position(px, py, pz, dxf, dyf, dzf, 1)
                        drawn = max(kend - kfirst, 0)
                        changed = drawn
                        if drawn > 0:
                            depth = kfirst * step * cosf
                    elif use_ranges:
                        # the seed: the samples of this ray beside the previous ray's chosen
                        # one (rays side by side see nearly the same values), so the extreme
                        # starts close to its final value; they are not drawn again
                        pa = 0
                        pb = 0
                        if seed >= 0:
                            pa = max(seed - 1, kfirst)
                            pb = max(min(seed + 2, kend), pa)
                            best, chosen, drawn, changed = _extreme_samples(
                                vf, mode, nearest, oxf, oyf, ozf, dxf, dyf, dzf, kfirst, pa, pb, sy_, sz_, best, chosen,
                                drawn, changed)
                        # the coarse cells front to back, each a span of samples settled in
                        # integers (_axis_start, _axis_advance); in each that could change the
                        # projection every sample tests its fine cell (around the seed's samples,
                        # which are not drawn again)
                        cx, next_x, rest_x, size_x, whole_x, part_x, dir_x = _axis_start(oxf, dxf, coarse_bits, kfirst)
                        cy, next_y, rest_y, size_y, whole_y, part_y, dir_y = _axis_start(oyf, dyf, coarse_bits, kfirst)
                        cz, next_z, rest_z, size_z, whole_z, part_z, dir_z = _axis_start(ozf, dzf, coarse_bits, kfirst)
                        k = kfirst
                        while k < kend:
                            if best == extreme and k > chosen >= 0:
                                break  # the volume's extreme reached: no cell further on can count
                            kn = min(next_x, next_y, next_z, kend)
                            cells += 1
                            if not _skippable(coarse, cx, cy, cz, mode, best, k, chosen):
                                best, chosen, drawn, changed = _extreme_span(
                                    vf, rf, cells_y, cells_x, shift, mode, nearest, oxf, oyf, ozf, dxf, dyf, dzf,
                                    kfirst, k, min(kn, pa), extreme, sy_, sz_, best, chosen, drawn, changed)
                                best, chosen, drawn, changed = _extreme_span(
                                    vf, rf, cells_y, cells_x, shift, mode, nearest, oxf, oyf, ozf, dxf, dyf, dzf,
                                    kfirst, max(k, pb), kn, extreme, sy_, sz_, best, chosen, drawn, changed)
                                cells += kn - k
                            k = kn
                            cx, next_x, rest_x = _axis_advance(cx, next_x, rest_x, size_x, whole_x, part_x, dir_x, k)
                            cy, next_y, rest_y = _axis_advance(cy, next_y, rest_y, size_y, whole_y, part_y, dir_y, k)
                            cz, next_z, rest_z = _axis_advance(cz, next_z, rest_z, size_z, whole_z, part_z, dir_z, k)
                    else:
                        best, chosen, drawn, changed = _extreme_samples(
                            vf, mode, nearest, oxf, oyf, ozf, dxf, dyf, dzf, kfirst, kfirst, kend, sy_, sz_, best,
                            chosen, drawn, changed)
                    if chosen >= 0:
                        depth = chosen * step * cosf
                seed = chosen
                if mode == AVERAGE:
                    value = total / drawn if drawn > 0 else np.nan
                elif changed > 0:
                    value = best
                else:  # every value past the floor (the attenuated MIP: every cell at the floor, none drawn):
                    # the floor (gray 0) where the ray has samples in the volume (or slab)
                    value = best if has_samples else np.nan
                _write_ray(o, value, depth, drawn, changed, cells, out_value, out_depth, out_counts, gray, rgba, low32,
                           width32, background)
            i0, i1 = next_item(ctl, npix)

    return _project


@nb.njit(cache=True, nogil=True, _nrt=False)
def coarsen_ranges_kernel(fine, out, ctl):
    """Ranges of cells twice as large: (min, max) over each 2x2x2 block of ``fine``
    (cells past the end count as absent).  A coarse cell covers its children and their
    one-voxel overlap, so the result bounds every sample in it."""
    fz, fy, fx = fine.shape[0], fine.shape[1], fine.shape[2]
    z0, z1 = first_item(ctl, out.shape[0])
    while z0 < z1:
        for cz in range(z0, z1):
            for cy in range(out.shape[1]):
                for cx in range(out.shape[2]):
                    lo = np.inf
                    hi = -np.inf
                    for z in range(2 * cz, min(fz, 2 * cz + 2)):
                        for y in range(2 * cy, min(fy, 2 * cy + 2)):
                            for x in range(2 * cx, min(fx, 2 * cx + 2)):
                                if fine[z, y, x, 0] < lo:
                                    lo = fine[z, y, x, 0]
                                if fine[z, y, x, 1] > hi:
                                    hi = fine[z, y, x, 1]
                    out[cz, cy, cx, 0] = lo
                    out[cz, cy, cx, 1] = hi
        z0, z1 = next_item(ctl, out.shape[0])


@nb.njit(cache=True, nogil=True, _nrt=False)
def value_ranges_kernel(values, shift, out, ctl):
    """Per cell of ``2**shift`` voxels, the minimum and maximum over the padded voxels a
    sample in the cell interpolates from.

    values : (nz + 2, ny + 2, nx + 2) float32, padded; out : (Cz, Cy, Cx, 2) float32 with
    C = ceil((n + 2) / 2**shift).  Cell c covers padded voxels [c 2**shift, (c + 1)
    2**shift] (one more than its own, for the trilinear cell's far corners).
    """
    pz, py, px = values.shape
    size = 1 << shift
    cz_n, cy_n, cx_n = out.shape[0], out.shape[1], out.shape[2]
    z0, z1 = first_item(ctl, cz_n)
    while z0 < z1:
        for cz in range(z0, z1):
            for cy in range(cy_n):
                for cx in range(cx_n):
                    lo = np.inf
                    hi = -np.inf
                    for z in range(cz * size, min(pz, (cz + 1) * size + 1)):
                        for y in range(cy * size, min(py, (cy + 1) * size + 1)):
                            for x in range(cx * size, min(px, (cx + 1) * size + 1)):
                                v = values[z, y, x]
                                if v < lo:
                                    lo = v
                                if v > hi:
                                    hi = v
                    out[cz, cy, cx, 0] = lo
                    out[cz, cy, cx, 1] = hi
        z0, z1 = next_item(ctl, cz_n)


# the 12 edges of a box, as pairs of its corners (corner bits: x 1, y 2, z 4)
BOX_EDGES = np.array([(a, a | bit) for bit in (1, 2, 4) for a in range(8) if not a & bit], dtype=np.int64)


@nb.njit(cache=True, nogil=True, _nrt=False)
def footprint_rows_kernel(x, y, edges, margin, width, spans):
    """Per image row, the columns the edges (x, y) -> (x, y) reach within ``margin`` rows
    of the row's centre, widened by ``margin`` columns (see :func:`footprint_rows`)."""
    for row in range(spans.shape[0]):
        band_lo = row + 0.5 - margin
        band_hi = row + 0.5 + margin
        left = np.inf
        right = -np.inf
        for e in range(edges.shape[0]):
            xa = x[edges[e, 0]]
            ya = y[edges[e, 0]]
            xb = x[edges[e, 1]]
            yb = y[edges[e, 1]]
            if ya > yb:
                xa, ya, xb, yb = xb, yb, xa, ya
            y0 = max(ya, band_lo)
            y1 = min(yb, band_hi)
            if y0 > y1:
                continue
            if yb > ya:  # the edge clipped to the band
                slope = (xb - xa) / (yb - ya)
                x0 = xa + slope * (y0 - ya)
                x1 = xa + slope * (y1 - ya)
            else:  # level with the row: all of it
                x0 = xa
                x1 = xb
            left = min(left, x0, x1)
            right = max(right, x0, x1)
        if left <= right:
            spans[row, 0] = max(0, int(math.floor(left - 0.5 - margin)))
            spans[row, 1] = min(width - 1, int(math.ceil(right - 0.5 + margin)))
        else:
            spans[row, 0] = width
            spans[row, 1] = -1


def every_column(width, height):
    """Row spans (see :func:`footprint_rows`) that hold every column of every row."""
    spans = np.empty((int(height), 2), dtype=np.int64)
    spans[:, 0] = 0
    spans[:, 1] = int(width) - 1
    return spans


def footprint_rows(x, y, width, height, margin):
    """The columns of each image row within a projected box's outline.

    Parameters
    ----------
    x, y : (8,) float64
        The box's corners on the image, in pixels (pixel (c, r) has its centre at
        (c + 0.5, r + 0.5)); corner bits as :data:`BOX_EDGES`.
    width, height : int
        Image size, pixels.
    margin : float
        Pixels added on every side (>= 0).

    Returns
    -------
    (height, 2) int64
        First and last column of each row (inclusive), first > last where none: the
        projected box is the convex hull of its corners, and the hull's extent across
        a band of rows is reached on its edges, all of which are box edges.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    if x.shape != (8,) or y.shape != (8,) or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError(f"x and y must be 8 finite corner positions, got shapes {x.shape} and {y.shape}")
    if not margin >= 0:
        raise ValueError(f"margin must be >= 0, got {margin!r}")
    spans = np.empty((int(height), 2), dtype=np.int64)
    footprint_rows_kernel(x, y, BOX_EDGES, float(margin), int(width), spans)
    return spans


def project_rays(values, ranges, coarse, shift, coarse_shift, use_ranges, mode, nearest, cam, w2i, width, height,
                 pixels, step, slab, floor, out_value, out_depth, out_counts, block, scatter, window_width=1.0,
                 attenuation=0.0, row_spans=None, rgba=None, window=None, background=(0.0, 0.0, 0.0)):
    """Validate the inputs of :func:`projection_kernel`'s kernel and run it on the thread
    team: the same parameters, less the flat view ``vf``, ``extreme`` and the control
    array, plus ``block`` (rays per work item).  ``ranges`` and ``coarse`` here are
    (2, C., C., C.): the minima, then the maxima, as :func:`planar_ranges` gives them
    (the kernel gets the plane its mode tests).  ``row_spans`` None casts every pixel's
    ray; ``rgba`` None writes the values only, else their gray through ``window`` =
    (level, width) too: ``(v - level + width / 2) / width`` clipped to [0, 1], in
    float32, opaque, and ``background`` with alpha 0 where a ray saw no sample."""
    _check(values, "values", np.float32, 3)
    if not 0 <= int(shift) < int(coarse_shift):
        raise ValueError(f"need 0 <= shift < coarse_shift, got {shift!r} and {coarse_shift!r}")
    for name, r, s in (("ranges", ranges, shift), ("coarse", coarse, coarse_shift)):
        _check(r, name, np.float32, 4)
        cells = (2,) + tuple(-(-n // (1 << s)) for n in values.shape)
        if r.shape != cells:
            raise ValueError(f"{name} must be {cells} (minima, maxima) for cells of {1 << s} voxels, got {r.shape}")
    _check(pixels, "pixels", np.int64, 1)
    if row_spans is None:
        row_spans = every_column(width, height)
    _check(row_spans, "row_spans", np.int64, 2, (height, 2))
    if rgba is None:
        rgba = np.empty((0, 4), dtype=np.float32)
        window = (0.5, 1.0)
    else:
        _check(rgba, "rgba", np.float32, 2, (width * height if scatter else pixels.shape[0], 4))
    level, gray_width = (float(w) for w in window)
    if not gray_width > 0:
        raise ValueError(f"window width must be positive, got {gray_width!r}")
    back = np.ascontiguousarray(background, dtype=np.float64)
    if back.shape != (3,):
        raise ValueError(f"background must be 3 numbers, got shape {back.shape}")
    n = width * height if scatter else pixels.shape[0]
    _check(out_value, "out_value", np.float32, 1, (n,))
    _check(out_depth, "out_depth", np.float32, 1, (n,))
    _check(out_counts, "out_counts", np.int32, 2, (n, 3))
    if mode not in (MAXIMUM, MINIMUM, AVERAGE, ATTENUATED):
        raise ValueError(f"mode must be MAXIMUM, MINIMUM, AVERAGE or ATTENUATED, got {mode!r}")
    if mode == ATTENUATED and not (window_width > 0 and math.isfinite(window_width)):
        raise ValueError(f"window_width must be positive, got {window_width!r}")
    if mode == ATTENUATED and not (attenuation >= 0 and math.isfinite(attenuation)):
        raise ValueError(f"attenuation must be finite and >= 0, got {attenuation!r}")
    if not step > 0:
        raise ValueError(f"step must be positive, got {step!r}")
    w2i = np.ascontiguousarray(w2i, dtype=np.float64)
    if not step * np.abs(w2i[:, :3]).sum() < 2.0 ** 24:  # a bound on the voxels a step crosses
        raise ValueError(f"step {step!r} crosses up to {step * np.abs(w2i[:, :3]).sum():.3g} voxels: the "
                         f"projections' fixed-point positions take steps of fewer than 2**24 voxels")
    side = 0 if mode == MINIMUM else 1  # the bounds a skip tests: minima for MinIP, else maxima
    args = (values, values.reshape(-1), ranges[side], coarse[side], bool(use_ranges and mode != AVERAGE),
            bool(nearest),
            np.ascontiguousarray(cam, dtype=np.float64), w2i,
            int(width), int(height), pixels, float(step), np.ascontiguousarray(slab, dtype=np.float64), float(floor),
            np.float32(coarse[1].max() if mode == MAXIMUM else coarse[0].min()),
            out_value, out_depth, out_counts, bool(scatter), float(window_width), float(attenuation), row_spans, rgba,
            level - 0.5 * gray_width, gray_width, back)
    kernel = projection_kernel(mode, shift, coarse_shift)
    threads.run(kernel, args, block=int(block), per_frame=True)


def value_ranges(values, shift, coarse_shift):
    """Per-cell (min, max) of a padded value volume for cells of ``2**shift`` and
    ``2**coarse_shift`` voxels: two (C., C., C., 2) float32 arrays (see
    :func:`value_ranges_kernel`; each coarser level halves the one before)."""
    _check(values, "values", np.float32, 3)
    shift = int(shift)
    coarse_shift = int(coarse_shift)
    if not 0 <= shift < coarse_shift:
        raise ValueError(f"need 0 <= shift < coarse_shift, got {shift} and {coarse_shift}")
    size = 1 << shift
    fine = np.empty(tuple(-(-s // size) for s in values.shape) + (2,), dtype=np.float32)
    threads.run(value_ranges_kernel, (values, shift, fine))
    level = fine
    for _ in range(coarse_shift - shift):
        half = np.empty(tuple(-(-s // 2) for s in level.shape[:3]) + (2,), dtype=np.float32)
        threads.run(coarsen_ranges_kernel, (level, half), direct=half.size < 65536)
        level = half
    expected = tuple(-(-s // (1 << coarse_shift)) for s in values.shape)
    return fine, np.ascontiguousarray(level[:expected[0], :expected[1], :expected[2]])


def planar_ranges(ranges):
    """(C., C., C., 2) (min, max) cell ranges as (2, C., C., C.): the minima, then the
    maxima, each plane contiguous, so that a skip test's load brings in its neighbours'
    bounds of the same kind (MinIP 5 %, MIP 8 % faster than with the interleaved pairs)."""
    _check(ranges, "ranges", np.float32, 4)
    return np.ascontiguousarray(np.moveaxis(ranges, -1, 0))


def _check(arr, name, dtype, ndim, shape=None):
    if not isinstance(arr, np.ndarray) or arr.dtype != dtype or arr.ndim != ndim or not arr.flags.c_contiguous:
        got = f"{arr.dtype} {arr.shape}" if isinstance(arr, np.ndarray) else type(arr).__name__
        raise ValueError(f"{name} must be a C-contiguous {ndim}-D {np.dtype(dtype).name} array, got {got}")
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
