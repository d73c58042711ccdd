"""The composite ray family: its front's checks and the agreement of its specialisations."""

import numba
import numpy as np
import pytest

from volrend._kernels import pyramid as pk
from volrend._kernels.raycast import cast_rays_kernel, composite_kernel

W, H = 23, 19


def _pyramid(alpha):
    """The bricked pyramid of an unpadded opacity volume, with the kernels' own passes."""
    nz, ny, nx = alpha.shape
    rows = np.empty((nz, ny, nx + 1), np.uint8)
    lvl = np.empty((nz + 1, ny + 1, nx + 1), np.uint8)
    pk.level0_rows_kernel(alpha, rows)
    pk.level0_kernel(rows, lvl)
    levels = [lvl]
    while max(lvl.shape) > 1:
        nxt = np.empty(tuple((s + 1) // 2 for s in lvl.shape), np.uint8)
        pk.coarsen_kernel(lvl, nxt)
        levels.append(nxt)
        lvl = nxt
    bricks = np.array([[(d + 3) // 4 for d in l.shape] for l in levels], np.int64)
    sizes = bricks.prod(axis=1) * 64
    offs = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    flat = np.zeros(int(sizes.sum()), np.uint8)
    for m, l in enumerate(levels):
        pk.to_bricks_kernel(l, int(bricks[m, 1]), int(bricks[m, 2]), flat[offs[m]:offs[m] + sizes[m]])
    return flat, bricks, offs, levels[0]


def _args(seed=0, nc=3, shape=(14, 12, 16), cue=(1.0, 0.0, 0.0, 1.0)):
    """The 27 arguments of ``cast_rays_kernel`` for a sparse random volume seen from an
    oblique orthographic camera (outputs fresh, all pixels, no ray bounds)."""
    rng = np.random.default_rng(seed)
    a = rng.random(shape, dtype=np.float32)
    a = np.where(a > 0.8, a, 0.0).astype(np.float32)  # sparse: empty cells to skip
    alpha = np.pad(a, 1, mode="edge")
    color = np.ascontiguousarray(rng.random(alpha.shape + (nc,), dtype=np.float32))
    flat, dims, offs, mask0 = _pyramid(a)
    nz, ny, nx = shape
    centre = np.array([nx, ny, nz], float) / 2
    fwd = np.array([0.3, -0.2, 1.0]); fwd /= np.linalg.norm(fwd)
    right = np.cross([0.0, 1.0, 0.0], fwd); right /= np.linalg.norm(right)
    up = np.cross(fwd, right)
    eye = centre - 30.0 * fwd
    cam = np.concatenate([eye, fwd, right, up, [10.0, 10.0 * H / W, 0.0]])
    w2i = np.hstack([np.eye(3), np.zeros((3, 1))])
    n = W * H
    pixels = np.arange(n, dtype=np.int64)
    empty = np.empty(0, np.float32)
    return [alpha, color, flat, dims, offs, True, mask0, empty, empty, cam, w2i, W, H, pixels,
            0.5, 0.5, 0.0, np.array([0.1, 0.2, 0.3]), np.array(cue, float),
            np.full((n, 4), np.nan, np.float32), np.full(n, np.nan, np.float32), np.full((n, 3), -1, np.int32),
            32, False, np.zeros(1, np.float32), False, 0.0]


def _cast(a, **kw):
    a = list(a)
    names = {"use_pyr": 5, "eps": 16, "block": 22, "nearest": 23, "fp": 24}
    for k, v in kw.items():
        a[names[k]] = v
    n = a[13].shape[0]
    a[19] = np.full((n, 4), np.nan, np.float32)
    a[20] = np.full(n, np.nan, np.float32)
    a[21] = np.full((n, 3), -1, np.int32)
    cast_rays_kernel(*a)
    return a[19], a[20], a[21]


@pytest.mark.parametrize("nearest, nc, fp", [(False, 3, np.float32), (True, 1, np.float32),
                                             (False, 1, np.float64), (True, 3, np.float64)])
def test_enumeration_equals_brute_force_at_eps_0(nearest, nc, fp):
    a = _args(seed=nc, nc=nc)
    proto = np.zeros(1, fp)
    rb, db, cb = _cast(a, use_pyr=False, nearest=nearest, fp=proto)
    rp, dp, cp = _cast(a, use_pyr=True, nearest=nearest, fp=proto)
    np.testing.assert_array_equal(rp, rb)
    np.testing.assert_array_equal(dp, db)
    np.testing.assert_array_equal(cp[:, 1], cb[:, 1])  # the same samples with α > 0
    assert (cp[:, 0] <= cb[:, 0]).all() and cp[:, 0].sum() < cb[:, 0].sum()  # fewer drawn
    assert np.isfinite(rb).all() and rb[:, 3].max() > 0.3


@pytest.mark.parametrize("use_pyr", [False, True])
def test_every_item_size_and_thread_count_gives_the_same_image(use_pyr):
    a = _args(seed=5)
    ref = _cast(a, use_pyr=use_pyr, block=W * H)
    old = numba.get_num_threads()
    try:
        for nt in sorted({1, 2, old}):
            numba.set_num_threads(nt)
            for block in (1, 7, 64, 5000):
                out = _cast(a, use_pyr=use_pyr, block=block)
                for x, y in zip(out, ref):
                    np.testing.assert_array_equal(x, y)
    finally:
        numba.set_num_threads(old)


def test_gray_is_rgb_with_three_equal_channels():
    a = _args(seed=2, nc=1)
    gray = _cast(a, eps=0.05)
    b = list(a)
    b[1] = np.ascontiguousarray(np.repeat(a[1], 3, axis=3))
    rgb = _cast(b, eps=0.05)
    np.testing.assert_array_equal(rgb[0], gray[0])
    np.testing.assert_array_equal(rgb[2], gray[2])


def test_depth_cue_darkens_with_distance_and_off_is_the_plain_image():
    plain = _cast(_args(seed=3))
    off = _cast(_args(seed=3, cue=(1.0, 0.0, 5.0, 40.0)))  # k1 = 1, k2 = 0: no cue
    np.testing.assert_array_equal(off[0], plain[0])
    cued = _cast(_args(seed=3, cue=(1.0, 1.0, 5.0, 40.0)))
    hit = plain[0][:, 3] > 0
    assert (cued[0][hit, :3] <= plain[0][hit, :3] + 0.35).all()
    assert cued[0][hit, 0].sum() != plain[0][hit, 0].sum()
    np.testing.assert_array_equal(cued[0][:, 3], plain[0][:, 3])  # the cue weights colors, not opacity


def test_specialisations_are_built_once_per_choice():
    k1 = composite_kernel(True)
    assert composite_kernel(True) is k1
    assert composite_kernel(False) is not k1 and composite_kernel(True, True) is not k1


def test_scatter_writes_whole_image_rows():
    a = _args(seed=4)
    full = _cast(a)
    sub = np.array([5, 0, W * H - 1, 77], np.int64)
    b = list(a)
    b[13] = sub
    b[25] = True
    n = W * H
    rgba = np.full((n, 4), -1.0, np.float32)
    b[19], b[20], b[21] = rgba, np.full(n, -1.0, np.float32), np.full((n, 3), -1, np.int32)
    cast_rays_kernel(*b)
    np.testing.assert_array_equal(rgba[sub], full[0][sub])
    assert (np.delete(rgba, sub, axis=0) == -1.0).all()


BAD = [
    (0, lambda a: a.astype(np.float64), TypeError, "alpha: dtype float64"),
    (0, lambda a: a[:, :, ::-1], ValueError, "alpha: not C-contiguous"),
    (0, lambda a: a[0], ValueError, "alpha: 2-D"),
    (1, lambda c: c[..., :2].copy(), ValueError, "color: shape"),
    (1, lambda c: c[:-1].copy(), ValueError, "color: shape"),
    (2, lambda p: p.astype(np.int8), TypeError, "pyr: dtype int8"),
    (3, lambda d: d[:, :2].copy(), ValueError, "pdims: shape"),
    (6, lambda m: m[:-1].copy(), ValueError, "mask0: shape"),
    (7, lambda b: np.zeros(5, np.float32), ValueError, "bounds_max: shape"),
    (9, lambda c: c[:14], ValueError, "cam: shape"),
    (10, lambda w: w.astype(np.float32), TypeError, "w2i: dtype float32"),
    (13, lambda p: p.astype(np.int32), TypeError, "pixels: dtype int32"),
    (13, lambda p: [0, 1], TypeError, "pixels: expected a NumPy array"),
    (19, lambda o: o[:-1].copy(), ValueError, "out_rgba: shape"),
    (20, lambda o: o.astype(np.float64), TypeError, "out_depth: dtype float64"),
    (21, lambda o: o.astype(np.int64), TypeError, "out_counts: dtype int64"),
    (24, lambda f: np.zeros(1, np.float16), TypeError, "fp: dtype float16"),
]


@pytest.mark.parametrize("index, spoil, error, message", BAD)
def test_the_front_rejects_bad_arguments_naming_them(index, spoil, error, message):
    a = _args()
    a[index] = spoil(a[index])
    with pytest.raises(error) as info:
        cast_rays_kernel(*a)
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_scatter_rejects_pixels_outside_the_image():
    a = _args()
    a[13] = np.array([0, W * H], np.int64)
    a[25] = True
    with pytest.raises(ValueError, match="pixels"):
        cast_rays_kernel(*a)
