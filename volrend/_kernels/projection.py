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
"""

import math

import numba as nb
import numpy as np

from . import threads
from .raycast import _trilinear, camera_ray, ray_interval, ray_inverse
from .work import first_item, next_item

MAXIMUM = 0
MINIMUM = 1
AVERAGE = 2


@nb.njit(cache=True, inline="always")
def _value(vf, ix, iy, iz, wx, wy, wz, sy_, sz_, nearest):
    """The data value at a sample: trilinear in its voxel cell, or the nearest voxel."""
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
    return _trilinear(vf, i000, i000 + sy_, i000 + sz_, i000 + sz_ + sy_, one, wx, wy, wz, np.float32(0.0))


@nb.njit(cache=True, inline="always")
def _cell_exit_index(ox, oy, oz, dx, dy, dz, inv_dx, inv_dy, inv_dz, cx, cy, cz, size, inv_step, k):
    """The first lattice index past the exit of the cell (cx, cy, cz) of ``size`` voxels
    (padded index coordinates: cell c spans [c size, (c + 1) size])."""
    te = np.inf
    if dx > 0.0:
        te = min(te, ((cx + 1) * size - ox) * inv_dx)
    elif dx < 0.0:
        te = min(te, (cx * size - ox) * inv_dx)
    if dy > 0.0:
        te = min(te, ((cy + 1) * size - oy) * inv_dy)
    elif dy < 0.0:
        te = min(te, (cy * size - oy) * inv_dy)
    if dz > 0.0:
        te = min(te, ((cz + 1) * size - oz) * inv_dz)
    elif dz < 0.0:
        te = min(te, (cz * size - oz) * inv_dz)
    kn = int(math.ceil(te * inv_step))
    if kn <= k:
        kn = k + 1
    return kn


@nb.njit(cache=True, inline="always")
def _skippable(ranges, cx, cy, cz, mode, best):
    """True when no sample in the cell can change the projection (its maximum is at
    most the ray's maximum; for MinIP its minimum at least the ray's minimum)."""
    if mode == MAXIMUM:
        return ranges[cz, cy, cx, 1] <= best
    return ranges[cz, cy, cx, 0] >= best


@nb.njit(cache=True, fastmath={"contract", "arcp", "nsz", "reassoc"}, error_model="numpy", nogil=True, _nrt=False)
def project_rays_kernel(values, vf, ranges, coarse, shift, use_ranges, mode, nearest, cam, w2i, width, height, pixels,
                        step, slab, floor, out_value, out_depth, out_counts, scatter, ctl):
    """Project the data value along the rays of ``pixels``.

    A serial ``nogil`` kernel: the thread team runs it on several threads, each taking
    rays in work items from the shared control array ``ctl`` (see :mod:`.work`).

    Parameters (arrays and scalars only)
    ----------
    values : (nz + 2, ny + 2, nx + 2) float32
        Data values padded by one voxel of edge copies.
    vf : (values.size,) float32
        ``values.reshape(-1)`` (no array is made inside the kernel).
    ranges : (Cz, Cy, Cx, 2) float32
        Per cell of ``2**shift`` voxels (padded index coordinates: cell c spans
        [c 2**shift, (c + 1) 2**shift]) the minimum and maximum of every value a sample
        in it can interpolate.
    coarse : (Dz, Dy, Dx, 2) float32
        The same for cells of ``2**(shift + 2)`` voxels, tested first: a ray crosses
        empty or dim regions a coarse cell at a time.
    shift : int
        log2 of the (fine) cell size.
    use_ranges : bool
        Skip cells that cannot change the projection (MIP, MinIP); False draws every
        sample (brute force).
    mode : int
        :data:`MAXIMUM`, :data:`MINIMUM` or :data:`AVERAGE`.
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
        the ray's minimum starts here (values at or above it never count).  Average:
        ignored.
    out_value : (n,) float32, or (height * width,) with ``scatter``
        The projected value: ``floor`` where the ray has samples but none counted, NaN
        where it has none (it misses the volume or the slab).
    out_depth : (n,) float32, or (height * width,)
        Perpendicular depth of the chosen sample (MIP, MinIP; the first sample for the
        average); inf where none.
    out_counts : (n, 3) int32, or (height * width, 3)
        Samples drawn, samples that changed the projection, cells visited.
    scatter : bool
        Write ray r's results at row ``pixels[r]`` instead of row r.
    ctl : (8,) int64
        The thread team's control array (work items, cancel flag, progress).
    """
    nz = values.shape[0] - 2
    ny = values.shape[1] - 2
    nx = values.shape[2] - 2
    sy_ = np.uint64(values.shape[2])
    sz_ = np.uint64(values.shape[1] * values.shape[2])
    size = 1 << shift
    coarse_shift = shift + 2
    coarse_size = 1 << coarse_shift
    inv_step = 1.0 / step
    npix = pixels.shape[0]
    i0, i1 = first_item(ctl, npix)
    while i0 < i1:
        for r in range(i0, i1):
            pix = pixels[r]
            o = pix if scatter else r
            py = pix // width
            px = pix - py * width
            ox, oy, oz, dx, dy, dz, cosf = camera_ray(cam, w2i, ((px + 0.5) / width) * 2.0 - 1.0,
                                                      1.0 - ((py + 0.5) / height) * 2.0)
            inv_dx, inv_dy, inv_dz = ray_inverse(dx, dy, dz)
            t0, t1 = ray_interval(ox, oy, oz, dx, dy, dz, cosf, nx, ny, nz, False, out_depth, out_depth, pix)
            if slab[0] / cosf > t0:
                t0 = slab[0] / cosf
            if slab[1] / cosf < t1:
                t1 = slab[1] / cosf
            best = np.float32(floor)
            total = 0.0
            depth = np.inf
            drawn = 0
            changed = 0
            cells = 0
            if t1 >= t0:
                k = int(math.ceil(t0 * inv_step))
                klast = int(math.floor(t1 * inv_step))
                while k <= klast:
                    t = k * step
                    sx = ox + t * dx
                    sy = oy + t * dy
                    sz = oz + t * dz
                    ix = int(sx)
                    iy = int(sy)
                    iz = int(sz)
                    if use_ranges:
                        cx = ix >> coarse_shift
                        cy = iy >> coarse_shift
                        cz = iz >> coarse_shift
                        cells += 1
                        if _skippable(coarse, cx, cy, cz, mode, best):  # no sample in it can change the projection
                            k = _cell_exit_index(ox, oy, oz, dx, dy, dz, inv_dx, inv_dy, inv_dz, cx, cy, cz,
                                                 coarse_size, inv_step, k)
                            continue
                        cx = ix >> shift
                        cy = iy >> shift
                        cz = iz >> shift
                        cells += 1
                        if _skippable(ranges, cx, cy, cz, mode, best):
                            k = _cell_exit_index(ox, oy, oz, dx, dy, dz, inv_dx, inv_dy, inv_dz, cx, cy, cz,
                                                 size, inv_step, k)
                            continue
                    v = _value(vf, ix, iy, iz, np.float32(sx - ix), np.float32(sy - iy), np.float32(sz - iz),
                               sy_, sz_, nearest)
                    drawn += 1
                    if mode == MAXIMUM:
                        if v > best:
                            best = v
                            depth = t * cosf
                            changed += 1
                    elif mode == MINIMUM:
                        if v < best:
                            best = v
                            depth = t * cosf
                            changed += 1
                    else:
                        total += v
                        changed += 1
                        if depth == np.inf:
                            depth = t * cosf
                    k += 1
            if mode == AVERAGE:
                out_value[o] = total / drawn if drawn > 0 else np.nan
            elif changed > 0:
                out_value[o] = best
            else:  # the ray crossed the volume (or slab) with every value past the floor: the floor
                out_value[o] = best if t1 >= t0 and math.ceil(t0 * inv_step) <= math.floor(t1 * inv_step) \
                    else np.nan
            out_depth[o] = depth
            out_counts[o, 0] = drawn
            out_counts[o, 1] = changed
            out_counts[o, 2] = cells
        i0, i1 = next_item(ctl, npix)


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


def project_rays(values, ranges, coarse, shift, use_ranges, mode, nearest, cam, w2i, width, height, pixels, step,
                 slab, floor, out_value, out_depth, out_counts, block, scatter):
    """Validate the inputs of :func:`project_rays_kernel` and run it on the thread team
    (the same parameters, less the flat view and the control array, plus ``block``: rays
    per work item)."""
    _check(values, "values", np.float32, 3)
    for name, r, s in (("ranges", ranges, shift), ("coarse", coarse, shift + 2)):
        _check(r, name, np.float32, 4)
        cells = tuple(-(-n // (1 << s)) for n in values.shape) + (2,)
        if r.shape != cells:
            raise ValueError(f"{name} must be {cells} for cells of {1 << s} voxels, got {r.shape}")
    _check(pixels, "pixels", np.int64, 1)
    n = width * height if scatter else pixels.shape[0]
    _check(out_value, "out_value", np.float32, 1, (n,))
    _check(out_depth, "out_depth", np.float32, 1, (n,))
    _check(out_counts, "out_counts", np.int32, 2, (n, 3))
    if mode not in (MAXIMUM, MINIMUM, AVERAGE):
        raise ValueError(f"mode must be MAXIMUM, MINIMUM or AVERAGE, got {mode!r}")
    if not step > 0:
        raise ValueError(f"step must be positive, got {step!r}")
    args = (values, values.reshape(-1), ranges, coarse, int(shift), bool(use_ranges and mode != AVERAGE), int(mode),
            bool(nearest), np.ascontiguousarray(cam, dtype=np.float64), np.ascontiguousarray(w2i, dtype=np.float64),
            int(width), int(height), pixels, float(step), np.ascontiguousarray(slab, dtype=np.float64), float(floor),
            out_value, out_depth, out_counts, bool(scatter))
    threads.run(project_rays_kernel, args, block=int(block))


def value_ranges(values, shift):
    """Per-cell (min, max) of a padded value volume for cells of ``2**shift`` and
    ``2**(shift + 2)`` voxels: two (C., C., C., 2) float32 arrays (see
    :func:`value_ranges_kernel`)."""
    _check(values, "values", np.float32, 3)
    size = 1 << int(shift)
    fine = np.empty(tuple(-(-s // size) for s in values.shape) + (2,), dtype=np.float32)
    threads.run(value_ranges_kernel, (values, int(shift), fine))
    half = np.empty(tuple(-(-s // 2) for s in fine.shape[:3]) + (2,), dtype=np.float32)
    threads.run(coarsen_ranges_kernel, (fine, half), direct=True)
    coarse = np.empty(tuple(-(-s // 2) for s in half.shape[:3]) + (2,), dtype=np.float32)
    threads.run(coarsen_ranges_kernel, (half, coarse), direct=True)
    expected = tuple(-(-s // (4 * size)) for s in values.shape)
    return fine, np.ascontiguousarray(coarse[:expected[0], :expected[1], :expected[2]])


def _check(arr, name, dtype, ndim, shape=None):
    if not isinstance(arr, np.ndarray) or arr.dtype != dtype or arr.ndim != ndim or not arr.flags.c_contiguous:
        got = f"{arr.dtype} {arr.shape}" if isinstance(arr, np.ndarray) else type(arr).__name__
        raise ValueError(f"{name} must be a C-contiguous {ndim}-D {np.dtype(dtype).name} array, got {got}")
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
