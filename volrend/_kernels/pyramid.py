"""The pyramid of binary volumes (§3.2.1, eqs. 3.1a-b) and the per-pixel ray bounds.

Each public ``*_kernel`` function checks its arguments (one-line ``TypeError`` /
``ValueError`` naming the argument), then runs a private serial ``nogil`` kernel on the
thread team (:mod:`.threads`), whose threads take rows of cells, slices or runs of
cells as work items (see :mod:`.work`).
"""

import numba as nb
import numpy as np

from . import check, threads
from .work import first_item, next_item

# Work items: rows of cells (z, y) per item, cells of a list per item; levels of at most
# SMALL cells are done in the calling thread (starting the threads would cost more).
ROW_ITEM = 64
CELL_ITEM = 1024
SMALL = 32768


@nb.njit(cache=True, nogil=True)
def _level0_rows(alpha, rows, ctl):
    """Work items of :func:`level0_rows_kernel` (see :mod:`.work`)."""
    nz, ny, nx = alpha.shape
    i0_, i1_ = first_item(ctl, nz * ny)
    while i0_ < i1_:
        for row in range(i0_, i1_):
            z = np.int64(row) // ny
            y = np.int64(row) - z * ny
            prev = alpha[z, y, 0] > 0
            rows[z, y, 0] = prev
            for x in range(1, nx):
                cur = alpha[z, y, x] > 0
                rows[z, y, x] = prev | cur
                prev = cur
            rows[z, y, nx] = prev
        i0_, i1_ = next_item(ctl, nz * ny)


def level0_rows_kernel(alpha, rows):
    """First pass of level 0 (eq. 3.1a), along x: ``rows[z, y, c]`` is 1 if voxel c - 1 or
    c of row (z, y) has α > 0 (clamped to the row).

    alpha: (nz, ny, nx) view of the opacity; rows: (nz, ny, nx + 1) uint8.
    """
    check.array("alpha", alpha, np.float32, 3, contiguous=False)
    nz, ny, nx = alpha.shape
    check.array("rows", rows, np.uint8, (nz, ny, nx + 1), contiguous=False)
    threads.run(_level0_rows, (alpha, rows), block=ROW_ITEM, direct=alpha.size <= SMALL)


@nb.njit(cache=True, nogil=True)
def _level0(rows, out, ctl):
    """Work items of :func:`level0_kernel` (see :mod:`.work`)."""
    nz, ny, ncx = rows.shape
    i0_, i1_ = first_item(ctl, (nz + 1) * (ny + 1))
    while i0_ < i1_:
        for row in range(i0_, i1_):
            cz = np.int64(row) // (ny + 1)
            cy = np.int64(row) - cz * (ny + 1)
            z0 = cz - 1 if cz > 0 else 0
            z1 = cz if cz < nz else nz - 1
            y0 = cy - 1 if cy > 0 else 0
            y1 = cy if cy < ny else ny - 1
            for x in range(ncx):
                out[cz, cy, x] = rows[z0, y0, x] | rows[z0, y1, x] | rows[z1, y0, x] | rows[z1, y1, x]
        i0_, i1_ = next_item(ctl, (nz + 1) * (ny + 1))


def level0_kernel(rows, out):
    """Level 0: cell (c_z, c_y, c_x) is 1 if any of its 8 corner voxels has α > 0 (eq. 3.1a).

    rows: (nz, ny, nx + 1) uint8 from :func:`level0_rows_kernel`; out: (nz + 1, ny + 1,
    nx + 1) uint8.  Cell c spans index coordinates [c - 1, c] on each axis; corners are
    clamped to the volume, which matches the ray caster's clamped trilinear
    interpolation.  A cell row is the OR of four of the x pass's rows (one byte a cell
    in runs the compiler vectorises): with the x pass, 9.8 -> 3.9 ms for the CT head
    against testing the 8 corners of every cell.
    """
    check.array("rows", rows, np.uint8, 3, contiguous=False)
    nz, ny, ncx = rows.shape
    check.array("out", out, np.uint8, (nz + 1, ny + 1, ncx), contiguous=False)
    threads.run(_level0, (rows, out), block=ROW_ITEM, direct=out.size <= SMALL)


@nb.njit(cache=True, nogil=True)
def _coarsen(child, out, ctl):
    """Work items of :func:`coarsen_kernel` (see :mod:`.work`)."""
    cz_n, cy_n, cx_n = child.shape
    oz, oy, ox = out.shape
    i0_, i1_ = first_item(ctl, oz)
    while i0_ < i1_:
        for z in range(i0_, i1_):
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
        i0_, i1_ = next_item(ctl, oz)


def coarsen_kernel(child, out):
    """Level m: cell is 1 if any of its (up to) 8 children at level m - 1 is (eq. 3.1b)."""
    check.array("child", child, np.uint8, 3, contiguous=False)
    check.array("out", out, np.uint8, tuple((c + 1) // 2 for c in child.shape), contiguous=False)
    threads.run(_coarsen, (child, out), block=1, direct=child.size <= SMALL)


@nb.njit(cache=True, nogil=True)
def _project_cells(cells, size, nbox, i2w, cam, width, height, rects, depths, ctl):
    """Work items of :func:`project_cells_kernel` (see :mod:`.work`)."""
    persp = cam[14] > 0.5
    hw = cam[12]
    hh = cam[13]
    i0_, i1_ = first_item(ctl, cells.shape[0])
    while i0_ < i1_:
        for q in range(i0_, i1_):
            cz = cells[q, 0]
            cy = cells[q, 1]
            cx = cells[q, 2]
            lo_x = max(cx * size, 0.5)
            hi_x = min((cx + 1) * size, nbox[0])
            lo_y = max(cy * size, 0.5)
            hi_y = min((cy + 1) * size, nbox[1])
            lo_z = max(cz * size, 0.5)
            hi_z = min((cz + 1) * size, nbox[2])
            rects[q, 0] = 1
            rects[q, 1] = 0
            rects[q, 2] = 1
            rects[q, 3] = 0
            if lo_x > hi_x or lo_y > hi_y or lo_z > hi_z:
                continue
            umin = np.inf
            umax = -np.inf
            vmin = np.inf
            vmax = -np.inf
            near = np.inf
            far = -np.inf
            behind = False
            for corner in range(8):
                px_ = hi_x if corner & 1 else lo_x
                py_ = hi_y if corner & 2 else lo_y
                pz_ = hi_z if corner & 4 else lo_z
                wx = i2w[0, 0] * px_ + i2w[0, 1] * py_ + i2w[0, 2] * pz_ + i2w[0, 3] - cam[0]
                wy = i2w[1, 0] * px_ + i2w[1, 1] * py_ + i2w[1, 2] * pz_ + i2w[1, 3] - cam[1]
                wz = i2w[2, 0] * px_ + i2w[2, 1] * py_ + i2w[2, 2] * pz_ + i2w[2, 3] - cam[2]
                d = wx * cam[3] + wy * cam[4] + wz * cam[5]
                xr = wx * cam[6] + wy * cam[7] + wz * cam[8]
                yu = wx * cam[9] + wy * cam[10] + wz * cam[11]
                near = min(near, d)
                far = max(far, d)
                if persp:
                    if d <= 1e-9:
                        behind = True
                        continue
                    xr /= d
                    yu /= d
                u = xr / hw
                v = yu / hh
                umin = min(umin, u)
                umax = max(umax, u)
                vmin = min(vmin, v)
                vmax = max(vmax, v)
            if far < 0.0:
                continue
            depths[q, 0] = near
            depths[q, 1] = far
            if behind:
                # the cell straddles the eye plane: it may cover any pixel
                rects[q, 0] = 0
                rects[q, 1] = width - 1
                rects[q, 2] = 0
                rects[q, 3] = height - 1
                continue
            # pixel centre px has u = (px + 0.5) / width * 2 - 1; v grows upward.  The pixels
            # whose centres fall in [umin, umax] are ceil(...) .. floor(...), here widened by
            # 1e-3 of a pixel against rounding (the projection's error is ~1e-12 pixel)
            rects[q, 0] = max(int(np.ceil((umin + 1.0) * 0.5 * width - 0.5 - 1e-3)), 0)
            rects[q, 1] = min(int(np.floor((umax + 1.0) * 0.5 * width - 0.5 + 1e-3)), width - 1)
            rects[q, 2] = max(int(np.ceil((1.0 - vmax) * 0.5 * height - 0.5 - 1e-3)), 0)
            rects[q, 3] = min(int(np.floor((1.0 - vmin) * 0.5 * height - 0.5 + 1e-3)), height - 1)
        i0_, i1_ = next_item(ctl, cells.shape[0])


def project_cells_kernel(cells, size, nbox, i2w, cam, width, height, rects, depths):
    """Screen rectangle and depth range of each occupied cell of one pyramid level.

    cells: (m, 3) int64 (cz, cy, cx); each cell's box (padded index coordinates
    [c·size, (c+1)·size], clipped to the volume [0.5, n + 0.5]) is projected with the
    ray caster's camera ``cam`` (15,); nbox: (3,) the box's upper corner (n + 0.5) in
    x, y, z; i2w: (3, 4) padded index → world.  rects: (m, 4) int64 out, the pixel
    rectangle x0, x1, y0, y1 (inclusive: the pixels whose centres the box covers; x0 > x1 when the cell
    is behind the camera or empty); depths: (m, 2) float64 out, nearest and farthest
    perpendicular depth of the box.
    """
    m = check.array("cells", cells, np.int64, (None, 3), contiguous=False)
    check.array("nbox", nbox, np.float64, (3,), contiguous=False)
    check.array("i2w", i2w, np.float64, (3, 4), contiguous=False)
    check.array("cam", cam, np.float64, (15,), contiguous=False)
    check.array("rects", rects, np.int64, (m, 4), contiguous=False)
    check.array("depths", depths, np.float64, (m, 2), contiguous=False)
    threads.run(_project_cells, (cells, float(size), nbox, i2w, cam, width, height, rects, depths), block=CELL_ITEM,
                direct=m <= CELL_ITEM, per_frame=True)


@nb.njit(cache=True, nogil=True)
def _boundary_cells(level, out, ctl):
    """Work items of :func:`boundary_cells_kernel` (see :mod:`.work`)."""
    dz, dy, dx = level.shape
    i0_, i1_ = first_item(ctl, dz * dy)  # one (z, y) row of cells per work item
    while i0_ < i1_:
        for row in range(i0_, i1_):
            z = np.int64(row) // dy
            y = np.int64(row) - z * dy
            edge_zy = z == 0 or z == dz - 1 or y == 0 or y == dy - 1
            for x in range(dx):
                out[z, y, x] = level[z, y, x] != 0 and (
                    edge_zy or x == 0 or x == dx - 1
                    or level[z - 1, y, x] == 0 or level[z + 1, y, x] == 0
                    or level[z, y - 1, x] == 0 or level[z, y + 1, x] == 0
                    or level[z, y, x - 1] == 0 or level[z, y, x + 1] == 0)
        i0_, i1_ = next_item(ctl, dz * dy)


def boundary_cells_kernel(level, out):
    """Mark the occupied cells of one pyramid level that have an empty face neighbour.

    level: (Dz, Dy, Dx) uint8, 1 = occupied; out: same shape uint8, 1 where the cell is
    occupied and at least one of its 6 face neighbours is empty or outside the grid.

    Only these cells can hold the first or the last point where a ray meets the union
    of occupied cells: just before that first point the ray is in an empty cell (or
    outside the grid) that shares the point with every occupied cell holding it, and
    stepping face by face through the (at most 2x2x2) cells around the point from an
    occupied one to that empty one crosses a face between an occupied and an empty
    cell.  So the ray bounds built from the boundary cells alone are as safe as those
    built from all occupied cells, from fewer cells (CT head bone, level 2: 11.9 k of
    18.8 k), and at least as tight: an interior cell's rectangle can only overreach.
    """
    check.array("level", level, np.uint8, 3, contiguous=False)
    check.array("out", out, np.uint8, level.shape, contiguous=False)
    threads.run(_boundary_cells, (level, out), block=ROW_ITEM, direct=level.size <= SMALL)


@nb.njit(cache=True, inline="always")
def _bands_of(rects, q, rows):
    """The bands [b0, b1) of ``rows`` image rows each that rectangle ``q`` overlaps
    (none for an empty rectangle)."""
    if rects[q, 0] > rects[q, 1] or rects[q, 2] > rects[q, 3]:
        return 0, 0
    return rects[q, 2] // rows, rects[q, 3] // rows + 1


@nb.njit(cache=True, nogil=True)
def _band_lists(rects, rows, bands):
    """The rectangles of each band: ``items[start[b]:start[b + 1]]`` are those of band b."""
    m = rects.shape[0]
    start = np.zeros(bands + 1, dtype=np.int64)
    for q in range(m):  # count the rectangles of each band
        b0, b1 = _bands_of(rects, q, rows)
        for b in range(b0, b1):
            start[b + 1] += 1
    for b in range(bands):
        start[b + 1] += start[b]
    fill = start[:bands].copy()
    items = np.empty(start[bands], dtype=np.int64)
    for q in range(m):  # then list them
        b0, b1 = _bands_of(rects, q, rows)
        for b in range(b0, b1):
            items[fill[b]] = q
            fill[b] += 1
    return start, items


@nb.njit(cache=True, nogil=True)
def _rasterize_bands(rects, depths, width, height, rows, bands, slack, dmin, dmax, start, items, ctl):
    """Work items of :func:`rasterize_bounds_kernel`: one band each (see :mod:`.work`)."""
    inf = np.float32(np.inf)
    i0, i1 = first_item(ctl, bands)
    while i0 < i1:
        for b in range(i0, i1):
            r0 = b * rows
            r1 = min(height - 1, r0 + rows - 1)
            for i in range(r0 * width, (r1 + 1) * width):
                dmin[i] = inf
                dmax[i] = -inf
            for j in range(start[b], start[b + 1]):
                q = items[j]
                x0 = rects[q, 0]
                x1 = rects[q, 1]
                y0 = max(rects[q, 2], r0)
                y1 = min(rects[q, 3], r1)
                near = np.float32(depths[q, 0] - slack)
                far = np.float32(depths[q, 1] + slack)
                for py in range(y0, y1 + 1):
                    row = py * width
                    for px in range(row + x0, row + x1 + 1):
                        dmin[px] = min(dmin[px], near)
                        dmax[px] = max(dmax[px], far)
        i0, i1 = next_item(ctl, bands)


def rasterize_bounds_kernel(rects, depths, width, height, bands, slack, dmin, dmax):
    """Per-pixel depth range of the occupied cells (the ray bounds), band by band.

    Every pixel centre inside a cell's rectangle gets the cell's nearest and farthest
    depth; rays may start at ``dmin`` and stop at ``dmax`` (divided by the cosine of
    their angle with the view axis) without missing a sample with α > 0.  The
    rectangles are first dealt into ``bands`` horizontal bands of rows (a rectangle
    goes to each band it overlaps); then each band, a work item of the thread team, fills its rows with
    ``inf`` / ``-inf`` and takes the min / max over its own rectangles, so no two
    threads write one pixel and no band reads rectangles outside it.
    rects: (m, 4) int64, depths: (m, 2) float64 from :func:`project_cells_kernel`;
    slack: depth margin subtracted from the nearest and added to the farthest depth
    (float32 rounding); dmin, dmax: (height * width,) float32, written whole.
    """
    m = check.array("rects", rects, np.int64, (None, 4), contiguous=False)
    check.array("depths", depths, np.float64, (m, 2), contiguous=False)
    width, height = check.size(width, height)
    bands = int(bands)
    if not 1 <= bands <= height:
        raise ValueError(f"bands: {bands}, expected 1 .. height = {height}")
    check.array("dmin", dmin, np.float32, (width * height,), contiguous=False)
    check.array("dmax", dmax, np.float32, (width * height,), contiguous=False)
    rows = (height + bands - 1) // bands
    if m and (rects[:, 0].min() < 0 or rects[:, 1].max() >= width or rects[:, 2].min() < 0
              or rects[:, 3].max() >= height):
        ok = (rects[:, 0] > rects[:, 1]) | (rects[:, 2] > rects[:, 3]) | (
            (rects[:, 0] >= 0) & (rects[:, 1] < width) & (rects[:, 2] >= 0) & (rects[:, 3] < height))
        if not ok.all():
            raise ValueError("rects: a rectangle reaches outside the image")
    start, items = _band_lists(rects, rows, bands)
    threads.run(_rasterize_bands, (rects, depths, width, height, rows, bands, float(slack), dmin, dmax, start, items),
                block=1, per_frame=True)


@nb.njit(cache=True, nogil=True)
def _to_bricks(level, bricks_y, bricks_x, out, ctl):
    """Work items of :func:`to_bricks_kernel` (see :mod:`.work`)."""
    dz, dy, dx = level.shape
    i0_, i1_ = first_item(ctl, (dz + 3) >> 2)
    while i0_ < i1_:
        for bz in range(i0_, i1_):
            for by in range(bricks_y):
                for bx in range(bricks_x):
                    base = ((bz * bricks_y + by) * bricks_x + bx) << 6
                    for iz in range(4):
                        z = (bz << 2) + iz
                        if z >= dz:
                            break
                        for iy in range(4):
                            y = (by << 2) + iy
                            if y >= dy:
                                break
                            for ix in range(4):
                                x = (bx << 2) + ix
                                if x >= dx:
                                    break
                                out[base | (iz << 4) | (iy << 2) | ix] = level[z, y, x]
        i0_, i1_ = next_item(ctl, (dz + 3) >> 2)


def to_bricks_kernel(level, bricks_y, bricks_x, out):
    """Store a (Dz, Dy, Dx) level as 4x4x4 bricks in ``out`` (zero-filled by the caller).

    out: (Bz * By * Bx * 64,) uint8; the cell (z, y, x) goes to brick
    ((z >> 2) * By + (y >> 2)) * Bx + (x >> 2), offset ((z & 3) << 4) | ((y & 3) << 2) | (x & 3).
    Brick by brick, so that each 64-byte brick is written whole at once (CT head level 0:
    4.4 -> 1.8 ms against scattering the cells of each slice over a quarter of every brick).
    """
    check.array("level", level, np.uint8, 3, contiguous=False)
    dz, dy, dx = level.shape
    by, bx = int(bricks_y), int(bricks_x)
    if by < (dy + 3) >> 2 or bx < (dx + 3) >> 2:
        raise ValueError(f"bricks_y, bricks_x: {by}, {bx} bricks do not hold a level of shape {level.shape}")
    check.array("out", out, np.uint8, (((dz + 3) >> 2) * by * bx * 64,))
    threads.run(_to_bricks, (level, by, bx, out), block=1, direct=level.size <= SMALL)


