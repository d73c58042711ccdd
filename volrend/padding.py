"""Volumes padded by one voxel on every side, as the ray casters read them.

The padding holds copies of the edge voxels, so trilinear fetches clamp to the edge
without any per-sample test (voxels are cells: the volume spans index −0.5 … n − 0.5).
"""

from __future__ import annotations

import functools

import numpy as np


def padded_shape(shape) -> tuple:
    """``(nz + 2, ny + 2, nx + 2)`` for a volume of shape ``(nz, ny, nx)``."""
    return tuple(n + 2 for n in shape)


def pad_edges(padded: np.ndarray) -> None:
    """Fill the one-voxel border of a padded volume with copies of its edge voxels.

    padded: (nz + 2, ny + 2, nx + 2[, nc]); modified in place.
    """
    padded[:, :, 0] = padded[:, :, 1]
    padded[:, :, -1] = padded[:, :, -2]
    padded[:, 0] = padded[:, 1]
    padded[:, -1] = padded[:, -2]
    padded[0] = padded[1]
    padded[-1] = padded[-2]


@functools.lru_cache(maxsize=4)
def border_pairs(shape):
    """(dst, src, src_plain) flat indices of the padded border of a (nz, ny, nx) volume.

    ``padded.flat[dst] = padded.flat[src]`` does what :func:`pad_edges` does; ``src`` is
    always an interior (real) voxel, whose index in the unpadded volume is
    ``src_plain``, so callers can keep only the pairs they need.  Cached per shape;
    the arrays are read-only.
    """
    nz, ny, nx = shape
    Z, Y, X = nz + 2, ny + 2, nx + 2
    parts = []  # the six faces, each border cell once (no full-volume grids: the CT's is 7 M cells)
    j, i = (a.ravel() for a in np.mgrid[0:Y, 0:X])
    parts += [(np.full(j.size, k), j, i) for k in (0, Z - 1)]
    k, i = (a.ravel() for a in np.mgrid[1:Z - 1, 0:X])
    parts += [(k, np.full(k.size, j), i) for j in (0, Y - 1)]
    k, j = (a.ravel() for a in np.mgrid[1:Z - 1, 1:Y - 1])
    parts += [(k, j, np.full(k.size, i)) for i in (0, X - 1)]
    k, j, i = (np.concatenate([p[n] for p in parts]).astype(np.int64) for n in range(3))
    sk, sj, si = np.clip(k, 1, nz), np.clip(j, 1, ny), np.clip(i, 1, nx)
    dst = (k * Y + j) * X + i
    order = np.argsort(dst, kind="stable")  # increasing padded index, as a scan of the volume gives
    k, j, i, sk, sj, si, dst = (a[order] for a in (k, j, i, sk, sj, si, dst))
    src = (sk * Y + sj) * X + si
    plain = ((sk - 1) * ny + sj - 1) * nx + si - 1
    out = dst.astype(np.int64), src.astype(np.int64), plain.astype(np.int64)
    for a in out:
        a.setflags(write=False)
    return out
