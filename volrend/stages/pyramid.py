"""Hierarchical enumeration's data (thesis §3.2.1): the complete pyramid of binary
volumes over the opacities (eqs. 3.1a–b), its boundary cells, and per pixel the depth
range of the occupied cells a ray can meet."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels.pyramid import (boundary_cells_kernel, coarsen_kernel, level0_kernel, level0_rows_kernel,
                                project_cells_kernel, rasterize_bounds_kernel, to_bricks_kernel)
from ..planner import Stage
from .polygons import render_opacity
from .volume import working_volume

BOUNDS_LEVEL = 2  # pyramid level whose occupied cells bound each ray (4x4x4-voxel cells)
BOUNDS_MAX_CELLS = 40_000  # ... or a coarser one when that level has more boundary cells


@dataclass(frozen=True, eq=False)
class Pyramid:
    """The complete pyramid of binary volumes over an opacity volume (eqs. 3.1a–b).

    Attributes
    ----------
    flat : (total,) uint8
        Levels one after another, coarsest (a single cell) last; each level stored as
        4x4x4 bricks of cells, 64 bytes each (cache-line sized).
    bricks : (L, 3) int64
        Bricks (z, y, x) per level.
    offsets : (L,) int64
        Start of each level in ``flat``.
    levels : tuple of (Dz, Dy, Dx) uint8
        The same levels unbricked (level 0 for brute force's per-sample test and the
        walks; the coarse ones for the ray bounds).

    Level 0 has (nz + 1, ny + 1, nx + 1) cells; cell c spans index coordinates
    [c - 1, c], clamped to the volume like the ray caster's interpolation, so sizes
    need not be 2^M + 1.
    """

    flat: np.ndarray
    bricks: np.ndarray
    offsets: np.ndarray
    levels: tuple


def build_pyramid(alpha: np.ndarray, reuse: Pyramid | None = None) -> Pyramid:
    """The pyramid of an opacity volume (eqs. 3.1a–b).

    Parameters
    ----------
    alpha : (nz, ny, nx) float32
    reuse : Pyramid, optional
        An outdated pyramid of the same volume whose buffers may be overwritten.

    Returns
    -------
    Pyramid
    """
    old_levels = list(reuse.levels) if reuse is not None else []

    def buffer(shape):  # an outdated pyramid's level of the same shape, else a new one
        if old_levels and old_levels[0].shape == shape:
            return old_levels.pop(0)
        old_levels.clear()
        return np.empty(shape, dtype=np.uint8)

    levels = []
    lvl = buffer((alpha.shape[0] + 1, alpha.shape[1] + 1, alpha.shape[2] + 1))
    rows = np.empty((alpha.shape[0], alpha.shape[1], alpha.shape[2] + 1), dtype=np.uint8)
    level0_rows_kernel(alpha, rows)
    level0_kernel(rows, lvl)  # eq. 3.1a
    levels.append(lvl)
    while max(lvl.shape) > 1:
        nxt = buffer(tuple((s + 1) // 2 for s in lvl.shape))
        coarsen_kernel(lvl, nxt)  # eq. 3.1b
        levels.append(nxt)
        lvl = nxt
    bricks = np.array([[(d + 3) // 4 for d in l.shape] for l in levels], dtype=np.int64)
    sizes = bricks.prod(axis=1) * 64
    offs = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    if reuse is not None and reuse.flat.size == int(sizes.sum()) and np.array_equal(reuse.bricks, bricks):
        flat = reuse.flat  # brick padding cells were zeroed when it was made and are never written
    else:
        flat = np.zeros(int(sizes.sum()), dtype=np.uint8)
    for m, l in enumerate(levels):
        to_bricks_kernel(l, bricks[m, 1], bricks[m, 2], flat[offs[m]:offs[m] + sizes[m]])
    return Pyramid(flat, bricks, offs, tuple(levels))


def pyramid_levels(pyramid: Pyramid, shape) -> list:
    """Unpack a pyramid's bricked levels into a list of (Dz, Dy, Dx) uint8 arrays.

    ``shape`` is the opacity volume's (nz, ny, nx).
    """
    dims = [tuple(s + 1 for s in shape)]
    while max(dims[-1]) > 1:
        dims.append(tuple((s + 1) // 2 for s in dims[-1]))
    out = []
    for m, d in enumerate(dims):
        bz, by, bx = pyramid.bricks[m]
        block = pyramid.flat[pyramid.offsets[m]:pyramid.offsets[m] + bz * by * bx * 64].reshape(bz, by, bx, 4, 4, 4)
        full = block.transpose(0, 3, 1, 4, 2, 5).reshape(4 * bz, 4 * by, 4 * bx)
        out.append(full[:d[0], :d[1], :d[2]])
    return out


def _pyramid(context):
    # Both methods build the pyramid (once per set of opacities).  Brute force draws
    # every sample but reads one byte of level 0 (eq. 3.1a: the sample's 8 voxels all
    # transparent) before the 8 opacities: the same α, found cheaper.
    return build_pyramid(render_opacity(context)[1:-1, 1:-1, 1:-1], reuse=context.previous)


@dataclass(eq=False)
class BoundCells:
    """The pyramid cells that bound the rays: level ``level``'s occupied cells with an
    empty face neighbour, (k, 3) int64 ``(z, y, x)``; ``all_occupied`` (every occupied
    cell of the level, for rays that start inside the volume) is found on first use."""

    level: int
    cells: np.ndarray
    all_occupied: np.ndarray | None = None


def _bound_cells(context):
    # only the occupied cells with an empty face neighbour can hold a ray's first or
    # last point in the occupied region (see boundary_cells_kernel): safe bounds, no
    # looser, from fewer cells (CT bone: 18.8 k -> 11.9 k, bounds 1.9 -> 1.2 ms)
    levels = context["pyramid"].levels
    m = min(BOUNDS_LEVEL, len(levels) - 1)
    while True:
        edge = np.empty_like(levels[m])
        boundary_cells_kernel(levels[m], edge)
        cells = np.argwhere(edge).astype(np.int64)
        if m + 1 >= len(levels) or cells.shape[0] <= BOUNDS_MAX_CELLS:
            break
        m += 1
    return BoundCells(m, cells)


def box_depths(volume, camera) -> np.ndarray:
    """Perpendicular depths of the volume box's 8 corners from the camera plane, (8,)."""
    fwd, _, _ = camera.basis()
    return (volume.bounds_corners() - np.asarray(camera.position)) @ fwd


@dataclass(frozen=True, eq=False)
class RayBounds:
    """Per pixel, the perpendicular depth range of the occupied cells the ray meets:
    ``near`` and ``far``, (height * width,) float32 each (``inf``/``-inf`` where none)."""

    near: np.ndarray
    far: np.ndarray

    def __iter__(self):
        return iter((self.near, self.far))


NO_BOUNDS = RayBounds(np.zeros(0, dtype=np.float32), np.zeros(0, dtype=np.float32))


@dataclass(frozen=True, eq=False)
class SlabRange:
    """The thin slab's perpendicular depth range from the camera plane, world units:
    ``near`` and ``far``, centred on the focal point's depth."""

    near: float
    far: float

    def as_array(self) -> np.ndarray:
        return np.array([self.near, self.far], dtype=np.float64)


def slab_range(camera, thickness: float) -> SlabRange:
    """The depth range of a slab ``thickness`` world units thick, perpendicular to the view
    and centred on ``camera``'s focal point."""
    fwd, _, _ = camera.basis()
    centre = float((np.asarray(camera.focal_point) - np.asarray(camera.position)) @ fwd)
    return SlabRange(centre - 0.5 * thickness, centre + 0.5 * thickness)


def _slab(context):
    return slab_range(context.scene.camera, context.scene.slab)


def plane_depths(clip, camera, width: int, height: int) -> tuple:
    """Per pixel, where the ray meets the clip plane, as perpendicular depths from the
    camera plane (world units), and which side of that depth is kept.

    Rays as the ray caster casts them (through pixel centres, ``camera.ray_parameters``).

    Returns
    -------
    near, far : (height * width,) float64
        The kept depth range of each ray: ``[plane, inf)`` for rays entering the kept
        half, ``(-inf, plane]`` for rays leaving it, everything or nothing (``far =
        -inf``) for rays parallel to the plane.
    """
    fwd, right, up = camera.basis()
    hw, hh = camera.half_extents(width, height)
    u = ((np.arange(width) + 0.5) / width) * 2.0 - 1.0
    v = 1.0 - ((np.arange(height) + 0.5) / height) * 2.0
    offsets = (v[:, None, None] * hh * up + u[None, :, None] * hw * right).reshape(-1, 3)
    position = np.asarray(camera.position, dtype=np.float64)
    if camera.parallel_projection:
        origins = position + offsets
        directions = np.broadcast_to(fwd, origins.shape)
    else:
        origins = np.broadcast_to(position, offsets.shape)
        directions = fwd + offsets
        directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    normal = np.asarray(clip.normal)
    facing = directions @ normal  # > 0: the ray enters the kept half at the plane
    ahead = clip.signed_distance(origins)  # the origin's side
    cosines = directions @ fwd
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = -ahead / facing * cosines
    near = np.full(depth.shape, -np.inf)
    far = np.full(depth.shape, np.inf)
    entering, leaving = facing > 0, facing < 0
    near[entering] = depth[entering]
    far[leaving] = depth[leaving]
    parallel_removed = (facing == 0) & (ahead < 0)
    far[parallel_removed] = -np.inf
    return near, far


def _ray_bounds(context):
    scene = context.scene
    camera = scene.camera
    width, height = scene.image_size
    volume = working_volume(context)
    bound = context["bound_cells"]
    m, cells = bound.level, bound.cells
    # ... provided the ray meets the occupied region coming from outside it.  A ray
    # that starts inside (its image-plane origin or the eye within the volume box) can
    # have its first point in an interior cell: then every occupied cell is projected
    depth = box_depths(volume, camera)
    if depth.min() <= 1e-6 * (float(np.abs(depth).max()) + 1.0):
        if bound.all_occupied is None:
            bound.all_occupied = np.argwhere(context["pyramid"].levels[m]).astype(np.int64)
        cells = bound.all_occupied
    # the previous view's bounds are stale once the key changed: overwrite them in place
    old = context.previous
    if old is not None and old.near.shape == (width * height,):
        dmin, dmax = old.near, old.far
    else:
        dmin = np.empty(width * height, dtype=np.float32)
        dmax = np.empty(width * height, dtype=np.float32)
    nz, ny, nx = volume.shape
    i2w = volume.index_to_world_matrix()
    i2w_padded = i2w.copy()
    i2w_padded[:3, 3] -= i2w[:3, :3] @ np.ones(3)  # padded index p' = p + 1
    rects = np.empty((cells.shape[0], 4), dtype=np.int64)
    depths = np.zeros((cells.shape[0], 2), dtype=np.float64)  # cells skipped keep 0: slack stays finite
    project_cells_kernel(cells, float(1 << m), np.array([nx + 0.5, ny + 0.5, nz + 0.5]),
                         np.ascontiguousarray(i2w_padded[:3]), camera.ray_parameters(width, height),
                         width, height, rects, depths)
    # float32 storage: widen by a relative hair so rounding never cuts a sample
    slack = 1e-5 * (float(np.abs(depths).max(initial=0.0)) + 1.0)
    rasterize_bounds_kernel(rects, depths, width, height, max(1, min(height, 32)), slack, dmin, dmax)
    slab = context.inputs.get("slab")
    if slab is not None:  # a thin slab: rays start and stop at its faces
        np.maximum(dmin, np.float32(slab.near), out=dmin)
        np.minimum(dmax, np.float32(slab.far), out=dmax)
        dmin[dmin > dmax] = np.inf  # no sample of this pixel lies in the slab
    if scene.clip is not None:  # a clip plane: rays start (or stop) where they meet it
        near, far = plane_depths(scene.clip, camera, width, height)
        np.maximum(dmin, (near - slack).astype(np.float32), out=dmin)
        np.minimum(dmax, (far + slack).astype(np.float32), out=dmax)
        dmin[dmin > dmax] = np.inf  # the whole ray lies behind the plane
    return RayBounds(dmin, dmax)


def _uses_pyramid(scene) -> bool:
    return scene.sampling.method == "pyramid"


STAGES = (
    Stage("pyramid", _pyramid, inputs=("opacity", "opacity_blur", "roi", "clip", "matte"),
          description="the pyramid of binary volumes (eqs. 3.1a–b)"),
    Stage("bound_cells", _bound_cells, inputs=("pyramid",), when=_uses_pyramid,
          description="occupied coarse cells on the occupied region's boundary"),
    Stage("slab", _slab, fields=("slab", "camera"), when=lambda scene: scene.slab is not None,
          description="the thin slab's depth range, centred on the focal point"),
    Stage("ray_bounds", _ray_bounds, fields=("camera", "image_size", "clip"),
          inputs=("supersample", "bound_cells", "pyramid", "slab"),
          when=_uses_pyramid, description="per-pixel depth range of the occupied cells (§3.2.1), within the slab"),
)
