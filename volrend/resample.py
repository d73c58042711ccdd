"""Image-quality pre-stages of thesis §2.5: supersampling the data along the slice
axis, and blurring the opacity volume.

* :func:`supersample_z` resamples a volume to ``factor`` times as many slices along
  its z (slice) axis before classification, by an interpolating cubic B-spline (the
  thesis' fig. 2.12 interpolates CT slices with a cubic B-spline along the coarse axis)
  or linearly.  The original slices are kept exactly; the new ones lie between them.
* :func:`gaussian_blur` smooths an opacity volume with a small separable 3-D Gaussian
  (opacities only, never colors: §2.5 blurs opacities to soften over-sharp
  silhouettes).

Both are plain NumPy: they run once per volume (or per classification), not per frame.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .errors import SceneError
from .volume import Volume

_POLE = math.sqrt(3.0) - 2.0  # pole of the cubic B-spline's inverse filter


def bspline_coefficients(values: np.ndarray, axis: int = 0) -> np.ndarray:
    """Interpolating cubic B-spline coefficients along one axis, mirror boundaries.

    Parameters
    ----------
    values : ndarray, float
        Samples on a unit lattice along ``axis`` (length >= 2).
    axis : int

    Returns
    -------
    ndarray, float64, same shape
        Coefficients ``c`` with ``sum_i c[i] beta3(k - i) = values[k]`` at every sample
        (Unser's recursive prefilter: one causal and one anticausal pass).
    """
    c = np.moveaxis(np.asarray(values, dtype=np.float64), axis, 0) * 6.0  # gain (1 - z)(1 - 1/z)
    n = c.shape[0]
    if n < 2:
        raise SceneError(f"a cubic B-spline needs at least 2 samples along the axis, got {n}")
    z = _POLE
    horizon = min(n, int(math.ceil(math.log(1e-12) / math.log(abs(z)))))
    c = c.copy()
    if horizon < n:  # mirror-symmetric causal start, truncated where z^k < 1e-12
        c[0] = np.tensordot(z ** np.arange(horizon), c[:horizon], axes=(0, 0))
    else:  # exact sum over the mirrored signal
        k = np.arange(n)
        w = z ** k + np.where((k > 0) & (k < n - 1), z ** (2 * n - 2 - k), 0.0)
        c[0] = np.tensordot(w, c, axes=(0, 0)) / (1.0 - z ** (2 * n - 2))
    for k in range(1, n):
        c[k] += z * c[k - 1]
    c[n - 1] = (z / (z * z - 1.0)) * (c[n - 1] + z * c[n - 2])
    for k in range(n - 2, -1, -1):
        c[k] = z * (c[k + 1] - c[k])
    return np.moveaxis(c, 0, axis)


def _bspline3(t: np.ndarray) -> np.ndarray:
    """The cubic B-spline basis function beta3 at offsets ``t``."""
    a = np.abs(t)
    return np.where(a < 1.0, 2.0 / 3.0 - a * a + 0.5 * a ** 3,
                    np.where(a < 2.0, (2.0 - a) ** 3 / 6.0, 0.0))


def _mirror(i: np.ndarray, n: int) -> np.ndarray:
    """Mirror-symmetric (whole-sample) extension of indices into [0, n)."""
    period = 2 * (n - 1)
    i = np.abs(i) % period
    return np.where(i >= n, period - i, i)


def resample_axis0(data: np.ndarray, positions: np.ndarray, method: str = "cubic") -> np.ndarray:
    """Values of ``data`` at fractional indices ``positions`` along axis 0.

    Parameters
    ----------
    data : (n, ...) array
    positions : (m,) float
        Fractional indices in [0, n - 1].
    method : ``"cubic"`` (interpolating cubic B-spline) or ``"linear"``

    Returns
    -------
    (m, ...) float32
    """
    data = np.asarray(data)
    n = data.shape[0]
    positions = np.asarray(positions, dtype=np.float64)
    out = np.empty((positions.size,) + data.shape[1:], dtype=np.float32)
    if n == 1:
        out[...] = data[0]
        return out
    if method == "linear":
        i0 = np.clip(np.floor(positions).astype(np.int64), 0, n - 2)
        w = positions - i0
        for m in range(positions.size):
            out[m] = (1.0 - w[m]) * data[i0[m]].astype(np.float64) + w[m] * data[i0[m] + 1]
        return out
    if method != "cubic":
        raise SceneError(f"unknown supersample method {method!r}; valid: cubic, linear")
    coef = bspline_coefficients(data, axis=0)
    for m, x in enumerate(positions):
        base = int(math.floor(x))
        taps = np.arange(base - 1, base + 3)
        weights = _bspline3(x - taps)
        idx = _mirror(taps, n)
        out[m] = np.tensordot(weights, coef[idx], axes=(0, 0))
    return out


def supersample_z(volume: Volume, factor: int, method: str = "cubic") -> Volume:
    """The volume with ``factor`` times finer slices along z (array axis 0).

    Parameters
    ----------
    volume : Volume
        (nz, ny, nx), z spacing ``sz``.
    factor : int
        >= 1; 1 returns ``volume`` itself.
    method : ``"cubic"`` or ``"linear"``

    Returns
    -------
    Volume
        ``((nz - 1) * factor + 1, ny, nx)`` with z spacing ``sz / factor``, same origin
        and direction: slice ``k * factor`` of the result is slice ``k`` of the input,
        so the data's world extent (between the first and last slice centres) is kept.
        Cubic interpolation may overshoot the input's value range slightly near steep
        edges; the renderer classifies with the input's range.
    """
    factor = int(factor)
    if factor < 1:
        raise SceneError(f"supersample factor must be >= 1, got {factor}")
    nz = volume.shape[0]
    if factor == 1 or nz == 1:
        return volume
    positions = np.arange((nz - 1) * factor + 1) / factor
    data = resample_axis0(volume.data, positions, method)
    sx, sy, sz = volume.spacing
    return dataclasses.replace(volume, data=data, spacing=(sx, sy, sz / factor),
                               name=f"{volume.name} z x{factor} ({method})".strip())


def gaussian_kernel(sigma: float) -> np.ndarray:
    """Normalised 1-D Gaussian taps, radius ``ceil(2.5 sigma)`` (at least 1); (2r + 1,) float64."""
    radius = max(1, int(math.ceil(2.5 * sigma)))
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    w = np.exp(-0.5 * (x / sigma) ** 2)
    return w / w.sum()


def gaussian_blur(alpha: np.ndarray, sigma: float, out: np.ndarray | None = None) -> np.ndarray:
    """Separable 3-D Gaussian blur of an opacity volume, edge values extended.

    Parameters
    ----------
    alpha : (nz, ny, nx) float32
        Opacities in [0, 1].
    sigma : float
        Standard deviation in voxels along every axis (> 0).
    out : (nz, ny, nx) float32, optional
        Written in place (may be a view, e.g. the inside of a padded volume).

    Returns
    -------
    (nz, ny, nx) float32 in [0, 1]
        Taps sum to 1, so a constant volume is unchanged and the result stays in [0, 1].
    """
    if not sigma > 0:
        raise SceneError(f"opacity blur sigma must be positive, got {sigma!r}")
    w = gaussian_kernel(sigma)
    r = (w.size - 1) // 2
    cur = np.asarray(alpha, dtype=np.float32)
    for axis in range(3):
        pad = [(0, 0)] * 3
        pad[axis] = (r, r)
        src = np.pad(cur, pad, mode="edge")
        n = cur.shape[axis]
        acc = np.zeros(cur.shape, dtype=np.float32)
        for t, wt in enumerate(w):
            sl = [slice(None)] * 3
            sl[axis] = slice(t, t + n)
            acc += np.float32(wt) * src[tuple(sl)]
        cur = acc
    np.clip(cur, 0.0, 1.0, out=cur)
    if out is None:
        return cur
    out[...] = cur
    return out


def downsampled(volume: Volume, factor: int = 2) -> Volume:
    """The volume averaged over blocks of ``factor``³ voxels: a coarse stand-in for
    previews (a viewer's frames while a knob is dragged).

    Parameters
    ----------
    volume : Volume
        (nz, ny, nx), spacing ``(sx, sy, sz)``.
    factor : int
        >= 1; 1 returns ``volume`` itself.  Axes shorter than ``factor`` are kept.

    Returns
    -------
    Volume
        ``ceil(n / factor)`` voxels per axis (the last block averages the voxels it
        has), spacing ``factor`` times the input's, and the origin moved to the first
        block's centre, so the coarse voxels cover the same world box (the cell box of
        the input, up to the incomplete last block), same direction.
    """
    factor = int(factor)
    if factor < 1:
        raise SceneError(f"downsample factor must be >= 1, got {factor}")
    if factor == 1:
        return volume
    data = np.asarray(volume.data, dtype=np.float32)
    steps = [factor if n >= factor else 1 for n in data.shape]  # (z, y, x)
    padded_shape = [-(-n // f) * f for n, f in zip(data.shape, steps)]
    if list(data.shape) != padded_shape:  # repeat the edge: the last block averages what it has
        data = np.pad(data, [(0, p - n) for p, n in zip(padded_shape, data.shape)], mode="edge")
    blocks = data.reshape(padded_shape[0] // steps[0], steps[0], padded_shape[1] // steps[1], steps[1],
                          padded_shape[2] // steps[2], steps[2])
    coarse = blocks.mean(axis=(1, 3, 5), dtype=np.float32)
    fx, fy, fz = steps[2], steps[1], steps[0]
    shift = np.asarray(volume.direction) @ (np.asarray(volume.spacing) * (0.5 * (np.array([fx, fy, fz]) - 1)))
    sx, sy, sz = volume.spacing
    return dataclasses.replace(volume, data=coarse, spacing=(sx * fx, sy * fy, sz * fz),
                               origin=tuple(np.asarray(volume.origin) + shift),
                               name=f"{volume.name} /{factor}".strip())
