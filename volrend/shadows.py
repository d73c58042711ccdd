"""Shadows through volumes and projected textures (thesis §5.3.1–5.3.2, eqs. 5.3–5.5).

For each light that casts shadows (``Light.shadows``) or projects a texture
(``Light.texture``), :func:`light_buffer` computes a 3-D light-strength buffer β on
the voxel grid (eq. 5.4).  :func:`strengths_at` resamples it trilinearly at the voxels
that are shaded, shifted ``shadow_bias`` voxels toward the light (the buffer moves
away from the light, so surfaces do not shadow themselves).  The shading kernels then
weight each light's diffuse and specular term by β (eqs. 5.3 and 5.5)::

    Ct(i) = 1 / (k1 + k2 d(i)) [ Ca ka + Σ_s Cs(i) βs(i) ]

The buffer depends on the opacities (after the region of interest and the
scan-converted polygons) and the light, never on the camera (unless the light
follows the camera); the renderer keys it accordingly.
"""

from __future__ import annotations

import numpy as np

from ._kernels.lightbuffer import light_rays_kernel, sample_buffer_kernel


def _plane_axes(direction):
    """Two unit vectors spanning the plane perpendicular to ``direction``."""
    d = np.asarray(direction, dtype=np.float64)
    ref = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(ref, d)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    return e1, e2


def light_buffer(volume, alpha, direction, reference_spacing, attenuate=True, texture=None) -> np.ndarray:
    """The light-strength buffer of one parallel light (eq. 5.4).

    Parameters
    ----------
    volume : Volume
        Geometry of the grid.
    alpha : (nz, ny, nx) float32
        Opacity per reference voxel (any layout; e.g. the padded opacity's interior).
    direction : (3,) float
        World unit vector toward the light.
    reference_spacing : float
        World units per reference voxel (opacities are per reference voxel).
    attenuate : bool
        Shadows: attenuate by the opacities.  False gives the initial strengths only.
    texture : ProjectedTexture or None
        Initial strengths projected from the light (§5.3.2); None starts every ray at 1.

    Returns
    -------
    (nz, ny, nx) float32
        β in [0, 1] at every voxel: the light left after passing it.
    """
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    i2w = volume.index_to_world_matrix()
    w2i = np.linalg.inv(i2w)
    l_idx = w2i[:3, :3] @ d  # index units (x, y, z) per world unit toward the light
    l_arr = l_idx[::-1]  # array axes (z, y, x)
    a = int(np.argmax(np.abs(l_arr)))
    perm = [a] + [ax for ax in range(3) if ax != a]
    flip = l_arr[a] > 0  # the light is on the high side: sweep from the last slice
    view = np.transpose(np.asarray(alpha), perm)
    if flip:
        view = view[::-1]
    sweep = np.ascontiguousarray(view, dtype=np.float32)
    lp = l_arr[perm].copy()
    if flip:
        lp[0] = -lp[0]
    back = lp / abs(lp[0])  # one slice toward the light: (-1, back_r, back_c)
    path_exp = 1.0 / (abs(lp[0]) * reference_spacing)  # eq. 5.1: reference voxels per slice
    n0 = sweep.shape[0]
    # (s, r, c, 1) -> array index (z, y, x) -> voxel index (x, y, z) -> world
    to_arr = np.zeros((4, 4))
    to_arr[perm[0], 0] = -1.0 if flip else 1.0
    to_arr[perm[0], 3] = (n0 - 1.0) if flip else 0.0
    to_arr[perm[1], 1] = 1.0
    to_arr[perm[2], 2] = 1.0
    to_arr[3, 3] = 1.0
    to_xyz = to_arr[[2, 1, 0, 3]]
    to_world = i2w @ to_xyz
    if texture is None:
        tex = np.ones((1, 1), dtype=np.float32)
        tmap = np.zeros((2, 4))
    else:
        tex = np.ascontiguousarray(texture.image, dtype=np.float32)
        e1, e2 = _plane_axes(d)
        c = volume.center
        tmap = np.zeros((2, 4))
        for row, e in enumerate((e1, e2)):
            lin = e @ to_world[:3] / texture.size  # (4,) over (s, r, c, 1)
            tmap[row] = lin
            tmap[row, 3] = (e @ (to_world[:3, 3] - c)) / texture.size + 0.5
    out = np.empty_like(sweep)
    # the sheared ray grid: ray (a, b) is at (r_first + a - s back_r, c_first + b - s back_c)
    # in slice s; it must cover every voxel of every slice
    n1, n2 = sweep.shape[1:]
    span_r = (n0 - 1) * back[1]
    span_c = (n0 - 1) * back[2]
    r_first = min(0.0, span_r) - 1.0  # ray a meets voxel row r of slice s at a = r + s back_r - r_first
    c_first = min(0.0, span_c) - 1.0
    na = int(np.ceil(n1 + abs(span_r))) + 3
    nb = int(np.ceil(n2 + abs(span_c))) + 3
    rays = np.empty((n0, na, nb), dtype=np.float32) if attenuate else np.empty((1, 1, 1), dtype=np.float32)
    if attenuate:
        light_rays_kernel(sweep, float(back[1]), float(back[2]), r_first, c_first, float(path_exp), True, tex, tmap,
                          rays, out)
    else:
        light_rays_kernel(sweep, 0.0, 0.0, 0.0, 0.0, float(path_exp), False, tex, tmap, rays, out)
    if flip:
        out = out[::-1]
    return np.ascontiguousarray(np.transpose(out, np.argsort(perm)))


def bias_shift(volume, direction, bias, reference_spacing) -> np.ndarray:
    """Index offset (x, y, z) of ``bias`` reference voxels toward the light, (3,) float64."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    w2i = volume.world_to_index_matrix()
    return np.ascontiguousarray(w2i[:3, :3] @ (d * bias * reference_spacing))


def strengths_at(buffer, voxels, shift) -> np.ndarray:
    """β resampled trilinearly at voxels (flat indices into the unpadded grid), shifted; (m,) float32."""
    out = np.empty(np.asarray(voxels).shape[0], dtype=np.float32)
    if out.size:
        sample_buffer_kernel(buffer, np.ascontiguousarray(voxels, dtype=np.int64),
                             np.ascontiguousarray(shift, dtype=np.float64), out)
    return out
