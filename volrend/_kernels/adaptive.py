"""Kernels of adaptive image sampling (thesis ch. 4, §4.2–4.3).

Squares are rows ``(x0, x1, y0, y1)`` of an (n, 4) int64 array: inclusive pixel
coordinates of the four corners ``(x0, y0), (x1, y0), (x0, y1), (x1, y1)``.  Images are
flat: pixel ``(x, y)`` is row ``y * width + x``.  The flag array ``cast`` is the thesis'
F flag (1: the pixel was ray-cast, 0: not); ``interp`` is the G flag (1: the pixel was
filled by interpolation in the current frame).

Kernels take arrays and scalars only; the validating front end is ``volrend.adaptive``.
"""

import numba as nb
import numpy as np

from . import check, threads
from .work import first_item, next_item


@nb.njit(cache=True)
def lattice_squares_kernel(xs, ys, out):
    """The initial squares spanned by consecutive lattice columns ``xs`` and rows ``ys``.

    xs : (nx,) int64, ys : (ny,) int64
        Increasing corner coordinates.  A single coordinate gives degenerate squares of
        zero extent along that axis (an image one pixel wide or high).
    out : (max(nx-1, 1) * max(ny-1, 1), 4) int64
        Squares in row-major order of the lattice.
    """
    nsx = max(xs.shape[0] - 1, 1)
    nsy = max(ys.shape[0] - 1, 1)
    n = 0
    for j in range(nsy):
        y0 = ys[j]
        y1 = ys[j + 1] if ys.shape[0] > 1 else ys[0]
        for i in range(nsx):
            x0 = xs[i]
            x1 = xs[i + 1] if xs.shape[0] > 1 else xs[0]
            out[n, 0] = x0
            out[n, 1] = x1
            out[n, 2] = y0
            out[n, 3] = y1
            n += 1
    return n


@nb.njit(cache=True)
def corners_to_cast_kernel(squares, width, cast, out):
    """Queue every corner of ``squares`` not yet ray-cast, each once.

    Sets ``cast[p] = 1`` for each queued pixel ``p`` (the caller casts them at once), so a
    corner shared by several squares, or cast in an earlier frame, is never queued again.

    squares : (n, 4) int64
    width : int
    cast : (w * h,) uint8
        F flags, updated in place.
    out : (4 * n,) int64
        Receives the queued flat pixel indices, in the squares' order.

    Returns
    -------
    int : the number of pixels queued (``out[:count]``).
    """
    cnt = 0
    for s in range(squares.shape[0]):
        x0 = squares[s, 0]
        x1 = squares[s, 1]
        y0 = squares[s, 2]
        y1 = squares[s, 3]
        for c in range(4):
            x = x0 if (c & 1) == 0 else x1
            y = y0 if (c & 2) == 0 else y1
            p = y * width + x
            if cast[p] == 0:
                cast[p] = 1
                out[cnt] = p
                cnt += 1
    return cnt


@nb.njit(cache=True)
def split_kernel(squares, rgba, width, wmin, eps, children, leaves):
    """Decide which squares to subdivide (§4.2) and emit their children or keep them.

    A square is split when it is larger than ``wmin`` (its larger extent ``max(x1 - x0,
    y1 - y0)`` exceeds ``wmin``) and the range of some color channel (r, g or b) over its
    four corners exceeds ``eps``.  It is split at the integer midpoints ``(x0 + x1) // 2``
    and ``(y0 + y1) // 2``, along each axis whose extent is at least 2 (four children, or
    two along one axis).  A square that is not split becomes a leaf to be filled by
    interpolation, unless it has no pixel besides its corners.

    squares : (n, 4) int64
        Every corner must be ray-cast (its color is in ``rgba``).
    rgba : (w * h, 4) float32
    width, wmin : int
    eps : float
        Color range threshold, in units of full scale (colors lie in [0, 1]).
    children : (4 * n, 4) int64
    leaves : (n, 4) int64

    Returns
    -------
    (int, int) : the number of children and of leaves written.
    """
    nch = 0
    nleaf = 0
    for s in range(squares.shape[0]):
        x0 = squares[s, 0]
        x1 = squares[s, 1]
        y0 = squares[s, 2]
        y1 = squares[s, 3]
        ex = x1 - x0
        ey = y1 - y0
        size = ex if ex > ey else ey
        if size <= 1:
            continue  # every pixel is a corner: nothing to split or fill
        split = False
        if size > wmin:
            p00 = y0 * width + x0
            p10 = y0 * width + x1
            p01 = y1 * width + x0
            p11 = y1 * width + x1
            for c in range(3):
                a = rgba[p00, c]
                lo = a
                hi = a
                a = rgba[p10, c]
                lo = min(lo, a)
                hi = max(hi, a)
                a = rgba[p01, c]
                lo = min(lo, a)
                hi = max(hi, a)
                a = rgba[p11, c]
                lo = min(lo, a)
                hi = max(hi, a)
                if hi - lo > eps:
                    split = True
                    break
        if not split:
            leaves[nleaf, 0] = x0
            leaves[nleaf, 1] = x1
            leaves[nleaf, 2] = y0
            leaves[nleaf, 3] = y1
            nleaf += 1
            continue
        mx = (x0 + x1) // 2
        my = (y0 + y1) // 2
        sx = ex >= 2
        sy = ey >= 2
        for cy in range(2 if sy else 1):
            ya = y0 if (not sy or cy == 0) else my
            yb = y1 if (not sy or cy == 1) else my
            for cx in range(2 if sx else 1):
                xa = x0 if (not sx or cx == 0) else mx
                xb = x1 if (not sx or cx == 1) else mx
                children[nch, 0] = xa
                children[nch, 1] = xb
                children[nch, 2] = ya
                children[nch, 3] = yb
                nch += 1
    return nch, nleaf


@nb.njit(cache=True, inline="always")
def _lerp_into(rgba, dst, pa, pb, t):
    for c in range(4):
        a = np.float64(rgba[pa, c])
        rgba[dst, c] = a + (np.float64(rgba[pb, c]) - a) * t


@nb.njit(cache=True, inline="always")
def _row_ends(rgba, p00, p10, p01, p11, c, ty, ex):
    """Left value and per-pixel slope of channel ``c`` along an interior row."""
    v00 = np.float64(rgba[p00, c])
    v10 = np.float64(rgba[p10, c])
    left = v00 + (np.float64(rgba[p01, c]) - v00) * ty
    right = v10 + (np.float64(rgba[p11, c]) - v10) * ty
    return left, (right - left) / ex


@nb.njit(cache=True)
def _fill_edge(rgba, cast, interp, start, stride, n, stack):
    """Recursive linear interpolation along one edge of ``n + 1`` pixels.

    Pixel ``i`` of the edge is flat index ``start + i * stride``; both ends are ray-cast.
    The value of each pixel depends only on the edge's ends and its ray-cast pixels, so
    two squares sharing (part of) an edge compute identical values for it.
    """
    top = 0
    stack[0, 0] = 0
    stack[0, 1] = n
    top = 1
    while top > 0:
        top -= 1
        a = stack[top, 0]
        b = stack[top, 1]
        if b - a < 2:
            continue
        m = (a + b) // 2
        q = start + m * stride
        if cast[q] == 0:
            _lerp_into(rgba, q, start + a * stride, start + b * stride, (m - a) / (b - a))
            interp[q] = 1
        stack[top, 0] = a
        stack[top, 1] = m
        stack[top + 1, 0] = m
        stack[top + 1, 1] = b
        top += 2


@nb.njit(cache=True)
def _fill_interior_recursive(rgba, cast, interp, width, x0, x1, y0, y1, stack):
    """Recursive bilinear fill (§4.3) of the pixels strictly inside a square whose
    border is already final; ray-cast pixels inside serve as corners of sub-squares."""
    stack[0, 0] = x0
    stack[0, 1] = x1
    stack[0, 2] = y0
    stack[0, 3] = y1
    top = 1
    while top > 0:
        top -= 1
        a0 = stack[top, 0]
        a1 = stack[top, 1]
        b0 = stack[top, 2]
        b1 = stack[top, 3]
        ex = a1 - a0
        ey = b1 - b0
        sx = ex >= 2
        sy = ey >= 2
        if not sx and not sy:
            continue
        tx = 0.0
        ty = 0.0
        mx = (a0 + a1) // 2 if sx else a0
        my = (b0 + b1) // 2 if sy else b0
        p00 = b0 * width + a0
        p10 = b0 * width + a1
        p01 = b1 * width + a0
        p11 = b1 * width + a1
        if sx:
            tx = (mx - a0) / ex
            if b0 > y0:  # top edge, unless it is the square's own border
                q = b0 * width + mx
                if cast[q] == 0:
                    _lerp_into(rgba, q, p00, p10, tx)
                    interp[q] = 1
            if b1 < y1 and ey > 0:
                q = b1 * width + mx
                if cast[q] == 0:
                    _lerp_into(rgba, q, p01, p11, tx)
                    interp[q] = 1
        if sy:
            ty = (my - b0) / ey
            if a0 > x0:
                q = my * width + a0
                if cast[q] == 0:
                    _lerp_into(rgba, q, p00, p01, ty)
                    interp[q] = 1
            if a1 < x1 and ex > 0:
                q = my * width + a1
                if cast[q] == 0:
                    _lerp_into(rgba, q, p10, p11, ty)
                    interp[q] = 1
        if sx and sy:
            q = my * width + mx  # centre: bilinear from the four corners
            if cast[q] == 0:
                for c in range(4):
                    v00 = np.float64(rgba[p00, c])
                    v01 = np.float64(rgba[p01, c])
                    top_v = v00 + (np.float64(rgba[p10, c]) - v00) * tx
                    bot_v = v01 + (np.float64(rgba[p11, c]) - v01) * tx
                    rgba[q, c] = top_v + (bot_v - top_v) * ty
                interp[q] = 1
        for cy in range(2 if sy else 1):
            ya = b0 if (not sy or cy == 0) else my
            yb = b1 if (not sy or cy == 1) else my
            for cx in range(2 if sx else 1):
                xa = a0 if (not sx or cx == 0) else mx
                xb = a1 if (not sx or cx == 1) else mx
                stack[top, 0] = xa
                stack[top, 1] = xb
                stack[top, 2] = ya
                stack[top, 3] = yb
                top += 1


@nb.njit(cache=True)
def _balanced_chunks(leaves, nchunk):
    """Bounds of at most ``nchunk`` runs of consecutive leaves with about equal areas.

    The leaves come level by level (large squares first), so equal counts would give one
    thread all the big squares; consecutive leaves lie near each other, so runs keep the
    threads apart in the image (they share the pixels of common edges).  (k + 1,) int64.
    """
    n = leaves.shape[0]
    cum = np.empty(n + 1, dtype=np.float64)
    cum[0] = 0.0
    for s in range(n):
        cum[s + 1] = cum[s] + (leaves[s, 1] - leaves[s, 0] + 1) * (leaves[s, 3] - leaves[s, 2] + 1)
    k = max(1, min(n, nchunk))
    starts = np.empty(k + 1, dtype=np.int64)
    for ch in range(k + 1):
        starts[ch] = np.searchsorted(cum[:n], cum[n] * ch / k) if ch < k else n
    return starts


@nb.njit(cache=True, nogil=True)
def _fill_edges(leaves, width, cast, interp, rgba, starts, ctl):
    """First pass of :func:`fill_kernel`: the edges of the leaves of chunk ``ch``."""
    nchunk = starts.shape[0] - 1
    stack = np.empty((128, 2), dtype=np.int64)
    c0, c1 = first_item(ctl, nchunk)
    while c0 < c1:
        for ch in range(c0, c1):
            for s in range(starts[ch], starts[ch + 1]):
                x0 = leaves[s, 0]
                x1 = leaves[s, 1]
                y0 = leaves[s, 2]
                y1 = leaves[s, 3]
                _fill_edge(rgba, cast, interp, y0 * width + x0, 1, x1 - x0, stack)          # top
                if y1 > y0:
                    _fill_edge(rgba, cast, interp, y1 * width + x0, 1, x1 - x0, stack)      # bottom
                _fill_edge(rgba, cast, interp, y0 * width + x0, width, y1 - y0, stack)      # left
                if x1 > x0:
                    _fill_edge(rgba, cast, interp, y0 * width + x1, width, y1 - y0, stack)  # right
        c0, c1 = next_item(ctl, nchunk)


@nb.njit(cache=True, nogil=True)
def _fill_interiors(leaves, width, cast, interp, rgba, starts, ctl):
    """Second pass of :func:`fill_kernel`: the pixels inside the leaves of chunk ``ch``."""
    nchunk = starts.shape[0] - 1
    stack = np.empty((128, 4), dtype=np.int64)
    c0, c1 = first_item(ctl, nchunk)
    while c0 < c1:
        for ch in range(c0, c1):
            for s in range(starts[ch], starts[ch + 1]):
                x0 = leaves[s, 0]
                x1 = leaves[s, 1]
                y0 = leaves[s, 2]
                y1 = leaves[s, 3]
                if x1 - x0 < 2 or y1 - y0 < 2:
                    continue  # no interior pixel
                inner_cast = False
                for y in range(y0 + 1, y1):
                    row = y * width
                    for x in range(x0 + 1, x1):
                        if cast[row + x] != 0:
                            inner_cast = True
                            break
                    if inner_cast:
                        break
                if inner_cast:
                    _fill_interior_recursive(rgba, cast, interp, width, x0, x1, y0, y1, stack)
                    continue
                p00 = y0 * width + x0
                p10 = y0 * width + x1
                p01 = y1 * width + x0
                p11 = y1 * width + x1
                ex = np.float64(x1 - x0)
                ey = np.float64(y1 - y0)
                for y in range(y0 + 1, y1):
                    ty = (y - y0) / ey
                    row = y * width
                    l0, d0 = _row_ends(rgba, p00, p10, p01, p11, 0, ty, ex)
                    l1, d1 = _row_ends(rgba, p00, p10, p01, p11, 1, ty, ex)
                    l2, d2 = _row_ends(rgba, p00, p10, p01, p11, 2, ty, ex)
                    l3, d3 = _row_ends(rgba, p00, p10, p01, p11, 3, ty, ex)
                    for x in range(x0 + 1, x1):
                        k = np.float64(x - x0)
                        q = row + x
                        rgba[q, 0] = l0 + d0 * k
                        rgba[q, 1] = l1 + d1 * k
                        rgba[q, 2] = l2 + d2 * k
                        rgba[q, 3] = l3 + d3 * k
                        interp[q] = 1
        c0, c1 = next_item(ctl, nchunk)


def fill_kernel(leaves, width, cast, interp, rgba):
    """Fill every pixel of the leaf squares that was not ray-cast (§4.3).

    Recursive linear interpolation along the edges (at their integer midpoints) and
    bilinear interpolation at the centre of each square, then the same for its four
    sub-squares, down to squares whose pixels are all corners.  A pixel that was
    ray-cast is never overwritten, and its value serves as the corner of the
    sub-squares it bounds.

    Two passes over the leaves, each shared by the threads (runs of leaves as work items): first the edges (1-D recursion; a
    pixel shared by two leaves gets the same value from both, since it depends only on
    the shared edge), then the pixels strictly inside each leaf, which belong to it
    alone.  Inside a leaf holding no ray-cast pixel but its corners, the recursion
    reduces to bilinear interpolation of the corners, which is computed directly row by
    row.  All four channels of ``rgba`` are interpolated.

    leaves : (n, 4) int64
        Squares ``(x0, x1, y0, y1)`` whose four corners are ray-cast.
    width : int
    cast : (w * h,) uint8
        F flags (read only).
    interp : (w * h,) uint8
        G flags: set to 1 for each interpolated pixel.
    rgba : (w * h, 4) float32
        Cast values in; interpolated values written in place.
    """
    n = check.array("leaves", leaves, np.int64, (None, 4), contiguous=False)
    npx = check.array("cast", cast, np.uint8, 1, contiguous=False)
    check.array("interp", interp, np.uint8, (npx,), contiguous=False)
    check.array("rgba", rgba, np.float32, (npx, 4), contiguous=False)
    if n == 0:
        return
    if leaves.min() < 0 or (leaves[:, 3].max() + 1) * width > npx or leaves[:, 1].max() >= width:
        raise ValueError(f"leaves: a square reaches outside the {width}-pixel-wide image of {npx} pixels")
    starts = _balanced_chunks(leaves, 64)
    threads.run(_fill_edges, (leaves, width, cast, interp, rgba, starts), block=1, per_frame=True)
    threads.run(_fill_interiors, (leaves, width, cast, interp, rgba, starts), block=1, per_frame=True)


@nb.njit(cache=True, nogil=True)
def _clear_frame(cast, depth, counts, ctl):
    """Work items of :func:`clear_frame_kernel` (see :mod:`.work`)."""
    n = cast.shape[0]
    nchunk = 16
    i0_, i1_ = first_item(ctl, nchunk)
    while i0_ < i1_:
        for ch in range(i0_, i1_):
            for q in range(ch * n // nchunk, (ch + 1) * n // nchunk):
                cast[q] = 0
                depth[q] = np.nan
                counts[q, 0] = 0
                counts[q, 1] = 0
                counts[q, 2] = 0
        i0_, i1_ = next_item(ctl, nchunk)


def clear_frame_kernel(cast, depth, counts):
    """Start a scene: no pixel ray-cast, no depth (NaN), no ray counters (0).

    One pass shared by the threads instead of three NumPy fills (the first frame's latency counts).
    cast: (n,) uint8, depth: (n,) float32, counts: (n, 3) int32.
    """
    n = check.array("cast", cast, np.uint8, 1, contiguous=False)
    check.array("depth", depth, np.float32, (n,), contiguous=False)
    check.array("counts", counts, np.int32, (n, 3), contiguous=False)
    threads.run(_clear_frame, (cast, depth, counts), block=1, direct=n <= 65536, per_frame=True)


