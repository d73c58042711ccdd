"""Polygons inside volumes (thesis ch. 5): meshes, the hybrid ray tracer, 3-D scan conversion.

Meshes
    :func:`mesh_from_polydata` (PyVista / VTK polydata), :func:`read_mesh` (any file VTK
    reads: .vtk, .vtp, .stl, .ply, .obj), and the simple shapes :func:`sphere`,
    :func:`cylinder` (a treatment beam), :func:`plane` (a backdrop, with texture
    coordinates) and :func:`box`.  All return a :class:`volrend.scene.Mesh` in world
    coordinates.

Hybrid ray tracer (§5.2.1)
    :func:`build_geometry` flattens the scene's triangles into a bounding-volume
    hierarchy in the ray caster's index space; the hybrid ray family
    (:mod:`volrend.rays.hybrid`) casts rays through it and the volume.

3-D scan conversion (§5.2.2)
    :func:`scan_convert` filters the polygons with a 3-D Bartlett window onto the voxel
    grid; :func:`composite_opacity` and :func:`matte_colors` combine them with the
    volume by the over operator; the renderer then casts ordinary rays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import SceneError
from .padding import pad_edges
from .scene import Mesh

_LEAF = 4  # triangles per BVH leaf


# --------------------------------------------------------------------------- meshes
def mesh_from_polydata(polydata, color=(1.0, 1.0, 1.0), opacity=1.0, texture=None, name="") -> Mesh:
    """A :class:`Mesh` from PyVista or VTK polydata (triangulated here).

    Parameters
    ----------
    polydata : pyvista.PolyData or vtkPolyData
        Points in world units.  Texture coordinates are taken from the active ones.
    color : gray or (r, g, b)
    opacity : float
    texture : (h, w[, 3]) array in [0, 1] or None
        Needs texture coordinates on the polydata.
    name : str

    Returns
    -------
    Mesh
    """
    import pyvista as pv

    poly = pv.wrap(polydata)
    if not isinstance(poly, pv.PolyData):
        poly = poly.extract_surface()
    tri = poly.triangulate()
    if tri.n_cells == 0:
        raise SceneError(f"mesh {name or ''} has no polygons".replace("  ", " "))
    faces = tri.regular_faces if tri.is_all_triangles else None
    if faces is None:
        raise SceneError(f"mesh {name!r}: could not triangulate its cells")
    uv = tri.active_texture_coordinates
    uv = None if uv is None else np.asarray(uv, dtype=np.float64)
    if texture is not None and uv is None:
        raise SceneError(f"mesh {name!r}: a texture needs texture coordinates on the polydata")
    return Mesh(np.asarray(tri.points, dtype=np.float64), np.asarray(faces, dtype=np.int64), color=color,
                opacity=opacity, uv=uv if texture is not None else None, texture=texture, name=name)


def read_mesh(path, color=(1.0, 1.0, 1.0), opacity=1.0, texture=None, name=None) -> Mesh:
    """Read any polydata file VTK reads (.vtk, .vtp, .stl, .ply, .obj, ...) as a Mesh.

    Raises
    ------
    SceneError
        If the file does not exist or VTK cannot read it as a surface.
    """
    import pyvista as pv
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise SceneError(f"mesh file {path} not found")
    try:
        data = pv.read(str(path))
    except Exception as exc:  # VTK readers raise a variety of types
        raise SceneError(f"mesh file {path}: VTK cannot read it ({exc})") from None
    if isinstance(data, pv.MultiBlock):
        data = data.combine().extract_surface()
    if data.n_points == 0:
        raise SceneError(f"mesh file {path} holds no points")
    return mesh_from_polydata(data, color=color, opacity=opacity, texture=texture, name=name or path.stem)


def sphere(center, radius, color=(1.0, 1.0, 1.0), opacity=1.0, resolution=32, name="sphere") -> Mesh:
    """A UV sphere of ``radius`` (world units) about ``center``."""
    import pyvista as pv

    if not radius > 0:
        raise SceneError(f"sphere radius must be positive, got {radius!r}")
    return mesh_from_polydata(pv.Sphere(radius=float(radius), center=tuple(center), theta_resolution=int(resolution),
                                        phi_resolution=int(resolution)), color, opacity, name=name)


def cylinder(start, end, radius, color=(1.0, 1.0, 1.0), opacity=1.0, resolution=32, capped=True,
             name="cylinder") -> Mesh:
    """A cylinder (e.g. a treatment beam) from ``start`` to ``end`` (world points).

    The side is cut along the axis into segments about as long as the sides of its
    ``resolution``-gon, so its triangles are well shaped (scan conversion then costs
    what its area does).
    """
    start = np.asarray(start, dtype=np.float64)
    end = np.asarray(end, dtype=np.float64)
    axis = end - start
    height = float(np.linalg.norm(axis))
    if not height > 0:
        raise SceneError("cylinder start and end coincide")
    if not radius > 0:
        raise SceneError(f"cylinder radius must be positive, got {radius!r}")
    res = max(3, int(resolution))
    a = axis / height
    ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(a, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    ang = 2 * np.pi * np.arange(res) / res
    ring = float(radius) * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)  # (res, 3)
    side = 2 * np.pi * float(radius) / res
    nseg = max(1, int(np.ceil(height / side)))
    ts = np.linspace(0.0, 1.0, nseg + 1)
    verts = (start[None, None, :] + ts[:, None, None] * axis[None, None, :] + ring[None, :, :]).reshape(-1, 3)
    k, j = np.meshgrid(np.arange(nseg), np.arange(res), indexing="ij")
    v00 = k * res + j
    v01 = k * res + (j + 1) % res
    v10 = v00 + res
    v11 = v01 + res
    tris = [np.stack([v00, v01, v11], -1).reshape(-1, 3), np.stack([v00, v11, v10], -1).reshape(-1, 3)]
    if capped:
        for end_i, centre in ((0, start), (nseg, end)):
            c = verts.shape[0]
            verts = np.vstack([verts, centre[None, :]])
            base = end_i * res
            tris.append(np.stack([np.full(res, c), base + np.arange(res), base + (np.arange(res) + 1) % res], -1))
    return Mesh(verts, np.concatenate(tris).astype(np.int64), color=color, opacity=opacity, name=name)


def plane(center, normal, size, color=(1.0, 1.0, 1.0), opacity=1.0, texture=None, repeat=1.0, resolution=1,
          name="plane") -> Mesh:
    """A square (or ``size=(w, h)`` rectangle) centred on ``center`` facing ``normal``.

    Texture coordinates run over [0, repeat] across the plane.
    """
    import pyvista as pv

    sx, sy = (float(size), float(size)) if np.isscalar(size) else (float(size[0]), float(size[1]))
    if not (sx > 0 and sy > 0):
        raise SceneError(f"plane size must be positive, got {size!r}")
    p = pv.Plane(center=tuple(center), direction=tuple(normal), i_size=sx, j_size=sy,
                 i_resolution=int(resolution), j_resolution=int(resolution))
    if texture is not None:
        p.active_texture_coordinates = np.asarray(p.active_texture_coordinates) * float(repeat)
    return mesh_from_polydata(p, color, opacity, texture=texture, name=name)


def box(bounds_min, bounds_max, color=(1.0, 1.0, 1.0), opacity=1.0, name="box") -> Mesh:
    """An axis-aligned box between two world corners."""
    import pyvista as pv

    lo = np.asarray(bounds_min, dtype=np.float64)
    hi = np.asarray(bounds_max, dtype=np.float64)
    if np.any(hi <= lo):
        raise SceneError(f"box bounds_max must exceed bounds_min, got {lo.tolist()} and {hi.tolist()}")
    return mesh_from_polydata(pv.Box(bounds=(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])), color, opacity, name=name)


def grid_texture(size=256, cells=8, line_width=0.12, background=1.0, line=0.25, blur=1.5) -> np.ndarray:
    """A filtered rectangular grid, as the projected texture of thesis figure 5.9.

    Returns
    -------
    (size, size) float32 in [0, 1]
        ``background`` with lines of value ``line`` every ``size / cells`` pixels,
        ``line_width`` of a cell wide, smoothed by a Gaussian of ``blur`` pixels
        (filtered, so it can be resampled without aliasing).
    """
    x = (np.arange(size) + 0.5) / size * cells
    d = np.abs(x - np.round(x))
    on = (d < 0.5 * line_width).astype(np.float64)
    img = np.maximum(on[None, :], on[:, None])
    if blur > 0:
        r = int(math.ceil(3 * blur))
        k = np.exp(-0.5 * (np.arange(-r, r + 1) / blur) ** 2)
        k /= k.sum()
        pad = np.pad(img, r, mode="wrap")
        pad = np.apply_along_axis(lambda v: np.convolve(v, k, mode="valid"), 0, pad)
        img = np.apply_along_axis(lambda v: np.convolve(v, k, mode="valid"), 1, pad)
    return (background + (line - background) * img).astype(np.float32)


def checker_texture(size=64, cells=8, dark=(0.25, 0.25, 0.3), light=(1.0, 1.0, 1.0)) -> np.ndarray:
    """An RGB checkerboard (size, size, 3) float32 for textured polygons."""
    c = (np.arange(size) * cells // size)
    mask = ((c[:, None] + c[None, :]) % 2).astype(bool)
    img = np.where(mask[..., None], np.asarray(light, np.float32), np.asarray(dark, np.float32))
    return img.astype(np.float32)


# --------------------------------------------------------------------------- flattened triangles
def triangle_arrays(meshes):
    """Concatenate meshes: world vertices (T, 3, 3), normals, colors, opacities, mesh ids, uv, textures.

    Returns a dict of arrays (see :func:`build_geometry`); degenerate (zero-area)
    triangles are dropped.
    """
    verts, cols, alphas, mids, uvs, texi = [], [], [], [], [], []
    textures = []
    for m_i, mesh in enumerate(meshes):
        v = mesh.vertices[mesh.triangles]
        verts.append(v)
        nt = v.shape[0]
        cols.append(np.tile(np.asarray(mesh.color), (nt, 1)))
        alphas.append(np.full(nt, mesh.opacity))
        mids.append(np.full(nt, m_i, dtype=np.int64))
        if mesh.texture is not None:
            uvs.append(mesh.uv[mesh.triangles])
            texi.append(np.full(nt, len(textures), dtype=np.int64))
            textures.append(mesh.texture)
        else:
            uvs.append(np.zeros((nt, 3, 2)))
            texi.append(np.full(nt, -1, dtype=np.int64))
    v = np.concatenate(verts)
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    keep = area2 > 1e-12 * max(1.0, float(np.abs(v).max()) ** 2)
    n = n[keep] / area2[keep, None]
    return {"v": v[keep], "n": n, "color": np.concatenate(cols)[keep], "alpha": np.concatenate(alphas)[keep],
            "mesh": np.concatenate(mids)[keep], "uv": np.concatenate(uvs)[keep], "tex": np.concatenate(texi)[keep],
            "area": 0.5 * area2[keep], "textures": textures}


def build_bvh(tri_v):
    """A bounding-volume hierarchy over triangles (median split on the longest axis).

    Parameters
    ----------
    tri_v : (T, 3, 3) float64

    Returns
    -------
    order : (T,) int64
        Triangle order: leaf ``n`` holds ``order[first[n] : first[n] + count[n]]``.
    bmin, bmax : (N, 3) float64
        Node boxes (slightly enlarged, so flat boxes of axis-aligned polygons are hit).
    left, right : (N,) int64
        Children (-1 for leaves); node 0 is the root.
    first, count : (N,) int64
    """
    T = tri_v.shape[0]
    lo_t = tri_v.min(axis=1)
    hi_t = tri_v.max(axis=1)
    cen = 0.5 * (lo_t + hi_t)
    order = np.arange(T, dtype=np.int64)
    bmin, bmax, left, right, first, count = [], [], [], [], [], []

    def new_node(start, end):
        idx = order[start:end]
        lo = lo_t[idx].min(axis=0)
        hi = hi_t[idx].max(axis=0)
        pad = 1e-7 * (hi - lo).max() + 1e-9
        bmin.append(lo - pad)
        bmax.append(hi + pad)
        left.append(-1)
        right.append(-1)
        first.append(start)
        count.append(end - start)
        return len(bmin) - 1

    stack = [(new_node(0, T), 0, T)]
    while stack:
        node, start, end = stack.pop()
        if end - start <= _LEAF:
            continue
        idx = order[start:end]
        c = cen[idx]
        axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
        mid = (end - start) // 2
        part = np.argpartition(c[:, axis], mid)
        order[start:end] = idx[part]
        l = new_node(start, start + mid)
        r = new_node(start + mid, end)
        left[node] = l
        right[node] = r
        count[node] = 0
        stack.append((l, start, start + mid))
        stack.append((r, start + mid, end))
    return (order, np.array(bmin), np.array(bmax), np.array(left, dtype=np.int64), np.array(right, dtype=np.int64),
            np.array(first, dtype=np.int64), np.array(count, dtype=np.int64))


@dataclass
class Geometry:
    """The scene's triangles ready for the hybrid kernel (padded index space, BVH order)."""

    tri_v: np.ndarray
    tri_n: np.ndarray
    tri_col: np.ndarray
    tri_alpha: np.ndarray
    tri_mesh: np.ndarray
    tri_uv: np.ndarray
    tri_tex: np.ndarray
    tex_flat: np.ndarray
    tex_offs: np.ndarray
    tex_dims: np.ndarray
    bvh: tuple  # bmin, bmax, left, right, first, count
    n_triangles: int

    @property
    def bvh_nodes(self) -> int:
        return int(self.bvh[0].shape[0])


def build_geometry(volume, meshes) -> Geometry:
    """Flatten meshes for :func:`cast_hybrid`: triangles in padded index space plus a BVH.

    Ray parameters are preserved by the affine world → index map, so distances found
    in index space are the ray caster's ``t``.
    """
    arrs = triangle_arrays(meshes)
    w2i = volume.world_to_index_matrix()
    v_idx = arrs["v"] @ w2i[:3, :3].T + w2i[:3, 3] + 1.0  # padded index p' = p + 1
    order, bmin, bmax, left, right, first, count = build_bvh(v_idx)
    texs = arrs["textures"]
    if texs:
        tex_flat = np.concatenate([t.astype(np.float32).ravel() for t in texs])
        sizes = np.array([t.size for t in texs], dtype=np.int64)
        tex_offs = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        tex_dims = np.array([t.shape[:2] for t in texs], dtype=np.int64)
    else:
        tex_flat = np.zeros(3, dtype=np.float32)
        tex_offs = np.zeros(1, dtype=np.int64)
        tex_dims = np.ones((1, 2), dtype=np.int64)
    c = np.ascontiguousarray
    return Geometry(c(v_idx[order]), c(arrs["n"][order]), c(arrs["color"][order]), c(arrs["alpha"][order]),
                    c(arrs["mesh"][order]), c(arrs["uv"][order]), c(arrs["tex"][order]), tex_flat, tex_offs, tex_dims,
                    (bmin, bmax, left, right, first, count), int(order.size))


# --------------------------------------------------------------------------- 3-D scan conversion
@dataclass
class ScanGrid:
    """Scan-converted polygons on the voxel grid (compact: only voxels they reach).

    Attributes
    ----------
    idx : (m,) int64
        Flat indices of the reached voxels in the (nz, ny, nx) volume.
    idx_padded : (m,) int64
        The same in the one-voxel-padded volume.
    alpha : (m,) float32
        Polygon opacity per reference voxel, ``αg``.
    base : (m, 3) float32
        Polygon base color (opacity-weighted mean of the polygons reaching the voxel).
    normals : (m, 3) float32
        Dominant polygon normal (unit; zero where no polygon reaches).
    points : int
        Points splatted (the cost, proportional to polygon area).
    """

    idx: np.ndarray
    idx_padded: np.ndarray
    alpha: np.ndarray
    base: np.ndarray
    normals: np.ndarray
    points: int


def _surface_points(v_world, v_idx, spacing_world):
    """Points spread evenly over each triangle: centroids of a regular subdivision.

    A triangle gets ``n²`` points, ``n`` = its longest edge / ``spacing_world``: the cost
    is proportional to area for well-shaped triangles (long thin ones cost more, which
    is why :func:`cylinder` subdivides its sides).  v_world, v_idx: (T, 3, 3) world and
    (unpadded) index vertices.  Returns points in index space (P, 3), the world area
    each stands for (P,), and their triangle (P,).
    """
    src = np.arange(v_world.shape[0])
    e = np.stack([v_world[:, 1] - v_world[:, 0], v_world[:, 2] - v_world[:, 1], v_world[:, 0] - v_world[:, 2]], 1)
    longest = np.linalg.norm(e, axis=2).max(axis=1)
    nsub = np.maximum(1, np.ceil(longest / spacing_world)).astype(np.int64)
    area = 0.5 * np.linalg.norm(np.cross(v_world[:, 1] - v_world[:, 0], v_world[:, 2] - v_world[:, 0]), axis=1)
    pts, areas, tris = [], [], []
    for n in np.unique(nsub):
        sel = np.flatnonzero(nsub == n)
        i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        up = (i + j) <= n - 1
        dn = (i + j) <= n - 2
        b1 = np.concatenate([(i[up] + 1 / 3) / n, (i[dn] + 2 / 3) / n])
        b2 = np.concatenate([(j[up] + 1 / 3) / n, (j[dn] + 2 / 3) / n])
        v = v_idx[sel]
        p = (v[:, None, 0] + b1[None, :, None] * (v[:, None, 1] - v[:, None, 0])
             + b2[None, :, None] * (v[:, None, 2] - v[:, None, 0]))
        pts.append(p.reshape(-1, 3))
        areas.append(np.repeat(area[sel] / (n * n), b1.size))
        tris.append(np.repeat(src[sel], b1.size))
    return np.concatenate(pts), np.concatenate(areas), np.concatenate(tris)


def scan_convert(volume, meshes, filter_width, reference_spacing) -> ScanGrid:
    """3-D scan conversion of polygons onto the voxel grid (§5.2.2).

    Each polygon of opacity αp becomes an optical density ``τ = -ln(1 - αp)`` spread
    over the sheet and filtered with a 3-D Bartlett window ``filter_width`` reference
    voxels wide (integral 1), sampled at every voxel; the voxel opacity per reference
    voxel is ``1 - exp(-σ ref)``.  An opaque polygon (αp = 1) uses αp = 0.999.

    Parameters
    ----------
    volume : Volume
    meshes : sequence of Mesh
    filter_width : float
        Full width of the window, reference voxels.
    reference_spacing : float
        World units per reference voxel.

    Returns
    -------
    ScanGrid
    """
    from ._kernels.scanconvert import finish_kernel, reach_mask_kernel, splat_kernel

    arrs = triangle_arrays(meshes)
    nz, ny, nx = volume.shape
    w2i = volume.world_to_index_matrix()
    v_idx = arrs["v"] @ w2i[:3, :3].T + w2i[:3, 3]
    half = 0.5 * filter_width * reference_spacing  # world units
    spacing = np.asarray(volume.spacing, dtype=np.float64)
    linear = np.ascontiguousarray(volume.index_to_world_matrix()[:3, :3])
    if volume.skewed:  # the index box that holds the world box [-half, half]^3, and a voxel and a half
        half_wide = half * np.abs(w2i[:3, :3]).sum(axis=1) + 1.5
    else:  # index units: one voxel and a half beyond the window
        half_wide = half / spacing + 1.5
    pts, areas, tris = _surface_points(arrs["v"], v_idx, 0.5 * min(reference_spacing, half))
    tau = -np.log1p(-np.minimum(arrs["alpha"], 0.999))
    weight = areas * tau[tris]
    inside = np.all((pts > -half_wide - 1) & (pts < np.array([nx, ny, nz]) + half_wide), axis=1) & (weight > 0)
    pts, weight, tris = pts[inside], weight[inside], tris[inside]
    order = np.argsort(pts[:, 2], kind="stable")
    pts = np.ascontiguousarray(pts[order])
    weight = np.ascontiguousarray(weight[order])
    tris = np.ascontiguousarray(tris[order].astype(np.int64))
    ks = np.arange(nz, dtype=np.float64)
    start = np.searchsorted(pts[:, 2], ks - half_wide[2], side="left").astype(np.int64)
    end = np.searchsorted(pts[:, 2], ks + half_wide[2], side="right").astype(np.int64)
    mask = np.zeros((nz, ny, nx), dtype=np.uint8)
    if pts.shape[0]:
        reach_mask_kernel(pts, start, end, np.ascontiguousarray(half_wide), mask)
    idx = np.flatnonzero(mask).astype(np.int64)
    m = idx.size
    index_map = np.full(nz * ny * nx, -1, dtype=np.int64)
    index_map[idx] = np.arange(m)
    sigma = np.zeros(m)
    csum = np.zeros((m, 3))
    tensor = np.zeros((m, 6))
    wsum = np.zeros(m)
    if m:
        splat_kernel(pts, weight, tris, np.ascontiguousarray(arrs["color"]), np.ascontiguousarray(arrs["n"]),
                     start, end, half, np.ascontiguousarray(half_wide), spacing, linear, volume.skewed,
                     index_map.reshape(nz, ny, nx), sigma, csum, tensor, wsum)
    alpha = np.empty(m, dtype=np.float32)
    base = np.empty((m, 3), dtype=np.float32)
    normals = np.empty((m, 3), dtype=np.float32)
    finish_kernel(sigma, csum, tensor, wsum, reference_spacing, alpha, base, normals)
    k, j, i = np.unravel_index(idx, (nz, ny, nx))
    idx_padded = ((k + 1) * (ny + 2) + j + 1) * (nx + 2) + i + 1
    return ScanGrid(idx, idx_padded.astype(np.int64), alpha, base, normals, int(pts.shape[0]))


def composite_opacity(alpha_padded, grid: ScanGrid) -> np.ndarray:
    """Volume opacity matted with the scan-converted polygons: ``αc = αg + αv (1 - αg)``.

    alpha_padded: (nz + 2, ny + 2, nx + 2) float32 (not modified); returns a new
    padded array with its border filled.
    """
    from ._kernels.scanconvert import matte_opacity_kernel

    out = alpha_padded.copy()
    if grid.idx.size:
        matte_opacity_kernel(alpha_padded, grid.idx_padded, grid.alpha, out)
        pad_edges(out)
    return out


def matte_colors(alpha_volume_padded, grid: ScanGrid, in_volume, polygon_colors, over, color):
    """Matte shaded polygon colors over (or under) the shaded volume colors, in place.

    alpha_volume_padded: the volume's own opacity (after the region of interest);
    in_volume: (m,) uint8, the voxel was shaded as part of the volume; polygon_colors:
    (m, nc) float32; color: padded (nz + 2, ny + 2, nx + 2, nc) float32.
    """
    from ._kernels.scanconvert import matte_color_kernel

    if grid.idx.size:
        matte_color_kernel(alpha_volume_padded, grid.idx_padded, in_volume, grid.alpha, polygon_colors, bool(over),
                           color)
        pad_edges(color)
