"""Synthetic test volumes."""

import numpy as np

from volrend.volume import Volume


def sphere_phantom(n=24, radius=0.35, spacing=(1.0, 1.0, 1.0), value=100.0, shape=None):
    """A ball of ``value`` in zeros, smoothed over about one voxel; (nz, ny, nx)."""
    shape = shape or (n, n, n)
    zz, yy, xx = np.meshgrid(*[np.linspace(-0.5, 0.5, s) for s in shape], indexing="ij")
    r = np.sqrt(xx ** 2 + yy ** 2 + zz ** 2)
    data = value / (1.0 + np.exp((r - radius) * 40.0))
    return Volume(data.astype(np.float32), spacing=spacing)
