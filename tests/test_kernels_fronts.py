"""The fronts of the per-voxel, pyramid and support kernels: checks, and results that
do not depend on how the work is shared."""

import numba
import numpy as np
import pytest

from volrend._kernels import pyramid as pk
from volrend._kernels import support as sk
from volrend._kernels import voxel as vk


def _volume(shape=(9, 11, 13), seed=0):
    rng = np.random.default_rng(seed)
    return np.where(rng.random(shape) > 0.9, rng.random(shape), 0.0).astype(np.float32)


def test_gradient_is_central_differences_and_rejects_float64():
    z, y, x = np.meshgrid(np.arange(5.0), np.arange(6.0), np.arange(7.0), indexing="ij")
    data = (2 * x + 3 * y - z).astype(np.float32)
    out = np.empty(data.shape + (3,), np.float32)
    vk.gradient_kernel(data, 0.5, 1.0, 2.0, out)
    np.testing.assert_allclose(out[..., 0], 4.0)
    np.testing.assert_allclose(out[..., 1], 3.0)
    np.testing.assert_allclose(out[..., 2], -0.5)
    with pytest.raises(TypeError, match="data: dtype float64, expected float32"):
        vk.gradient_kernel(data.astype(np.float64), 1.0, 1.0, 1.0, out)
    with pytest.raises(ValueError, match=r"out: shape \(5, 6, 7, 2\)"):
        vk.gradient_kernel(data, 1.0, 1.0, 1.0, out[..., :2])


def test_separable_support_equals_the_26_neighbourhood_test():
    a = _volume()
    ref = np.empty(a.shape, np.uint8)
    vk.support_mask_kernel(a, ref)
    out = np.empty(a.shape, np.uint8)
    sk.support_mask_separable_kernel(a, np.empty(a.shape, np.uint8), out)
    np.testing.assert_array_equal(out, ref)
    # by hand: a voxel is set iff some voxel within one step per axis has α > 0
    pad = np.pad(a > 0, 1)
    want = np.zeros(a.shape, bool)
    for dz in range(3):
        for dy in range(3):
            for dx in range(3):
                want |= pad[dz:dz + a.shape[0], dy:dy + a.shape[1], dx:dx + a.shape[2]]
    np.testing.assert_array_equal(out, want)
    with pytest.raises(ValueError, match="tmp: shape"):
        sk.support_mask_separable_kernel(a, np.empty((1, 1, 1), np.uint8), out)


def test_compact_lists_the_set_voxels_in_order():
    a = _volume(seed=1)
    mask = (a > 0).astype(np.uint8)
    per = mask.reshape(mask.shape[0], -1).sum(axis=1)
    counts = np.concatenate([[0], np.cumsum(per)]).astype(np.int64)
    flat = np.empty(counts[-1], np.int64)
    padded = np.empty(counts[-1], np.int64)
    sk.compact_kernel(mask, counts, flat, padded)
    np.testing.assert_array_equal(flat, np.flatnonzero(mask))
    k, j, i = np.unravel_index(flat, mask.shape)
    np.testing.assert_array_equal(padded, np.ravel_multi_index((k + 1, j + 1, i + 1),
                                                                tuple(s + 2 for s in mask.shape)))
    with pytest.raises(ValueError, match="flat: shape"):
        sk.compact_kernel(mask, counts, flat[:-1], padded)


@pytest.mark.parametrize("n", [0, 5, 70000, 300001])
@pytest.mark.parametrize("k", [1, 3, 4])
def test_column_sums(n, k):
    rng = np.random.default_rng(n + k)
    counts = rng.integers(-1000, 1000, (n, k)).astype(np.int32)
    out = np.empty(k, np.int64)
    sk.column_sums_kernel(counts, out)
    np.testing.assert_array_equal(out, counts.sum(axis=0, dtype=np.int64))


def test_column_sums_rejects_a_wrong_output():
    with pytest.raises(TypeError, match="out: dtype int32, expected int64"):
        sk.column_sums_kernel(np.zeros((4, 3), np.int32), np.zeros(3, np.int32))


def test_pyramid_levels_and_bricks_whatever_the_threads():
    a = _volume((21, 17, 30), seed=2)
    nz, ny, nx = a.shape

    def build():
        rows = np.empty((nz, ny, nx + 1), np.uint8)
        lvl = np.empty((nz + 1, ny + 1, nx + 1), np.uint8)
        pk.level0_rows_kernel(a, rows)
        pk.level0_kernel(rows, lvl)
        nxt = np.empty(tuple((s + 1) // 2 for s in lvl.shape), np.uint8)
        pk.coarsen_kernel(lvl, nxt)
        b = [(d + 3) // 4 for d in lvl.shape]
        flat = np.zeros(b[0] * b[1] * b[2] * 64, np.uint8)
        pk.to_bricks_kernel(lvl, b[1], b[2], flat)
        edge = np.empty_like(nxt)
        pk.boundary_cells_kernel(nxt, edge)
        return lvl, nxt, flat, edge

    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        ref = build()
        numba.set_num_threads(old)
        got = build()
    finally:
        numba.set_num_threads(old)
    for x, y in zip(ref, got):
        np.testing.assert_array_equal(x, y)
    lvl, nxt = ref[0], ref[1]
    # eq. 3.1a by hand: cell c is occupied iff a voxel among c - 1, c (clamped) per axis has α > 0
    occ = np.pad(a > 0, 1, mode="edge")
    want = np.zeros(lvl.shape, bool)
    for dz in range(2):
        for dy in range(2):
            for dx in range(2):
                want |= occ[dz:dz + nz + 1, dy:dy + ny + 1, dx:dx + nx + 1]
    np.testing.assert_array_equal(lvl.astype(bool), want)
    # eq. 3.1b: a parent is occupied iff one of its children is
    p = np.pad(lvl, [(0, s % 2) for s in lvl.shape])
    np.testing.assert_array_equal(nxt.astype(bool), p.reshape(nxt.shape[0], 2, nxt.shape[1], 2, nxt.shape[2], 2)
                                  .any(axis=(1, 3, 5)))
    with pytest.raises(ValueError, match="out: shape"):
        b = [(d + 3) // 4 for d in lvl.shape]
        pk.to_bricks_kernel(lvl, b[1], b[2], np.zeros(10, np.uint8))
    with pytest.raises(ValueError, match="bricks_y, bricks_x"):
        pk.to_bricks_kernel(lvl, 1, 1, np.zeros(10, np.uint8))


def test_table_shading_rejects_mismatched_lists():
    m = 10
    codes = np.zeros(m, np.uint32)
    out = np.zeros((3, 3, 3, 3), np.float32)
    with pytest.raises(ValueError, match="base: shape"):
        vk.shade_table_one_color_kernel(codes, np.zeros((m, 2), np.float32), np.zeros(m, np.int64),
                                        np.zeros(3), np.ones(3), np.zeros((5, 2), np.float32), out)
    with pytest.raises(ValueError, match="voxels_padded: shape"):
        vk.shade_table_kernel(codes, np.zeros((m, 3), np.float32), np.zeros(m - 1, np.int64), np.zeros(3),
                              np.zeros((5, 3), np.float32), np.zeros((5, 3), np.float32), out)


def test_block_skipping_lookup_equals_the_plain_lookup_across_windows():
    # the blocks a table leaves transparent are skipped (and zeroed once when they held
    # opacities): every window gives the plain lookup's opacities bit for bit
    from volrend._kernels.blocks import BLOCK, block_ranges_kernel, lut2d_lookup_blocks_kernel
    from volrend._kernels.support import lut2d_lookup_padded_kernel

    rng = np.random.default_rng(3)
    data = rng.normal(0.0, 1.0, (6, 5, 21)).astype(np.float32)
    data[:, :, :9] = -5.0  # whole blocks of "air"
    gmag = rng.random(data.shape).astype(np.float32)
    ranges = np.empty((6, 5, -(-21 // BLOCK), 2), np.float32)
    block_ranges_kernel(data, ranges)
    assert ranges[0, 0, 0, 0] == ranges[0, 0, 0, 1] == -5.0 and ranges[2, 3, 2, 1] == data[2, 3, 16:].max()
    out = np.empty((8, 7, 23), np.float32)
    written = np.ones(ranges.shape[:3], np.uint8)
    for start in (-6.0, 0.5, 2.0, -6.0, 1.0):  # opacity from `start` up: air in, out, in
        lut = np.zeros((64, 4), np.float32)
        lut[int((start + 6.0) * 4):] = 0.7
        lut2d_lookup_blocks_kernel(data, gmag, lut, -6.0, 4.0, 3.0, ranges, written, out)
        ref = np.zeros_like(out)
        lut2d_lookup_padded_kernel(data, gmag, lut, -6.0, 4.0, 3.0, ref)
        np.testing.assert_array_equal(out[1:-1, 1:-1, 1:-1], ref[1:-1, 1:-1, 1:-1])
    assert written[:, :, 0].max() == 0  # the last table leaves the air blocks transparent: skipped
