"""The hybrid ray tracer: rays through polygons and volume together (thesis §5.2.1).

Same lattice as :mod:`volrend._kernels.raycast`: sample ``k`` of a ray lies at
``t = k * step`` and stands for the slab ``[t - step/2, t + step/2)``.  Each ray first
collects its intersections with the triangles (a bounding-volume hierarchy keeps the
cost logarithmic in the triangle count), sorted by ``t``.  Marching the volume, every
polygon in front of a slab is composited before it; a polygon inside a slab splits it
into parts of thickness ``tF`` and ``tB`` (eq. 5.2), composited in depth order: volume
front part, polygon, volume back part (several polygons in one slab split it into
several parts).  Polygons behind the last sample are composited after the volume.

Besides the color, each ray keeps the two colors of §5.2.1 that drive adaptive
supersampling: ``Cg`` (polygons only: volume opacity taken as 0) and ``Ca`` (polygons
attenuated by the volume: volume color taken as 0), both without texture (§5.3.2).
Adaptive termination (§3.2.2) is applied to each separately (§5.4): the volume stops
when the full opacity reaches ``1 - eps``; ``Cg`` keeps collecting polygons until its
own opacity does.

With no triangles the kernel computes exactly what ``cast_rays_kernel`` does.
"""

import math

import numba as nb
import numpy as np

from . import check, threads
from .raycast import (_check_view, _check_volume, camera_ray, depth_cue_terms, next_sample, ray_interval, ray_inverse,
                      sample_or_skip)
from .work import first_item, next_item

MAX_HITS = 64  # ray-polygon intersections kept per ray (the nearest)
_FAST = {"contract", "arcp", "nsz", "reassoc"}


@nb.njit(cache=True, inline="always")
def _box_entry(ox, oy, oz, ix_, iy_, iz_, bmin, bmax, node, tmax):
    """Entry distance of the ray into node's box, or inf if it misses within [0, tmax]."""
    t0 = 0.0
    t1 = tmax
    ta = (bmin[node, 0] - ox) * ix_
    tb = (bmax[node, 0] - ox) * ix_
    if ta > tb:
        ta, tb = tb, ta
    t0 = max(t0, ta)
    t1 = min(t1, tb)
    ta = (bmin[node, 1] - oy) * iy_
    tb = (bmax[node, 1] - oy) * iy_
    if ta > tb:
        ta, tb = tb, ta
    t0 = max(t0, ta)
    t1 = min(t1, tb)
    ta = (bmin[node, 2] - oz) * iz_
    tb = (bmax[node, 2] - oz) * iz_
    if ta > tb:
        ta, tb = tb, ta
    t0 = max(t0, ta)
    t1 = min(t1, tb)
    if t1 >= t0:
        return t0
    return np.inf


@nb.njit(cache=True)
def _collect_hits(ox, oy, oz, dx, dy, dz, tri_v, tri_mesh, bmin, bmax, left, right, first, count,
                  stack, ht, htri, hu, hv):
    """All triangle hits of a ray with t >= 0, nearest first; returns (count, boxes tested).

    tri_v: (T, 3, 3) vertices in the ray's space; BVH arrays: node boxes (N, 3), children
    (-1 for leaves), leaf triangle ranges.  ht, htri, hu, hv: (MAX_HITS,) outputs.
    Hits of the same mesh at the same distance (a ray through an edge shared by two
    triangles) are kept once.
    """
    big = 1e30
    ix_ = 1.0 / dx if dx != 0.0 else big
    iy_ = 1.0 / dy if dy != 0.0 else big
    iz_ = 1.0 / dz if dz != 0.0 else big
    nh = 0
    tests = 0
    if left.shape[0] == 0:
        return 0, 0
    sp = 0
    stack[sp] = 0
    sp += 1
    while sp > 0:
        sp -= 1
        node = stack[sp]
        tests += 1
        if _box_entry(ox, oy, oz, ix_, iy_, iz_, bmin, bmax, node, np.inf) == np.inf:
            continue
        if left[node] >= 0:
            if sp + 2 <= stack.shape[0]:
                stack[sp] = left[node]
                stack[sp + 1] = right[node]
                sp += 2
            continue
        for tri in range(first[node], first[node] + count[node]):
            # Möller-Trumbore, two-sided
            e1x = tri_v[tri, 1, 0] - tri_v[tri, 0, 0]
            e1y = tri_v[tri, 1, 1] - tri_v[tri, 0, 1]
            e1z = tri_v[tri, 1, 2] - tri_v[tri, 0, 2]
            e2x = tri_v[tri, 2, 0] - tri_v[tri, 0, 0]
            e2y = tri_v[tri, 2, 1] - tri_v[tri, 0, 1]
            e2z = tri_v[tri, 2, 2] - tri_v[tri, 0, 2]
            px_ = dy * e2z - dz * e2y
            py_ = dz * e2x - dx * e2z
            pz_ = dx * e2y - dy * e2x
            det = e1x * px_ + e1y * py_ + e1z * pz_
            if abs(det) < 1e-300:
                continue
            inv = 1.0 / det
            sx = ox - tri_v[tri, 0, 0]
            sy = oy - tri_v[tri, 0, 1]
            sz = oz - tri_v[tri, 0, 2]
            u = (sx * px_ + sy * py_ + sz * pz_) * inv
            if u < 0.0 or u > 1.0:
                continue
            qx = sy * e1z - sz * e1y
            qy = sz * e1x - sx * e1z
            qz = sx * e1y - sy * e1x
            v = (dx * qx + dy * qy + dz * qz) * inv
            if v < 0.0 or u + v > 1.0:
                continue
            t = (e2x * qx + e2y * qy + e2z * qz) * inv
            if t < 0.0:
                continue
            dup = False
            tol = 1e-9 * (1.0 + abs(t))
            for q in range(nh):
                if abs(ht[q] - t) <= tol and tri_mesh[htri[q]] == tri_mesh[tri]:
                    dup = True
                    break
            if dup:
                continue
            if nh == ht.shape[0]:
                if t >= ht[nh - 1]:
                    continue
                nh -= 1
            pos = nh
            while pos > 0 and ht[pos - 1] > t:
                ht[pos] = ht[pos - 1]
                htri[pos] = htri[pos - 1]
                hu[pos] = hu[pos - 1]
                hv[pos] = hv[pos - 1]
                pos -= 1
            ht[pos] = t
            htri[pos] = tri
            hu[pos] = u
            hv[pos] = v
            nh += 1
    return nh, tests


@nb.njit(cache=True, inline="always")
def _buffer_at(lb, b, x, y, z):
    """Trilinear light strength of buffer b at unpadded index (x, y, z), clamped to the grid."""
    nz = lb.shape[1]
    ny = lb.shape[2]
    nx = lb.shape[3]
    x = min(max(x, 0.0), nx - 1.0)
    y = min(max(y, 0.0), ny - 1.0)
    z = min(max(z, 0.0), nz - 1.0)
    i0 = min(int(x), nx - 2) if nx > 1 else 0
    j0 = min(int(y), ny - 2) if ny > 1 else 0
    k0 = min(int(z), nz - 2) if nz > 1 else 0
    i1 = min(i0 + 1, nx - 1)
    j1 = min(j0 + 1, ny - 1)
    k1 = min(k0 + 1, nz - 1)
    fx = x - i0
    fy = y - j0
    fz = z - k0
    c00 = lb[b, k0, j0, i0] * (1 - fx) + lb[b, k0, j0, i1] * fx
    c10 = lb[b, k0, j1, i0] * (1 - fx) + lb[b, k0, j1, i1] * fx
    c01 = lb[b, k1, j0, i0] * (1 - fx) + lb[b, k1, j0, i1] * fx
    c11 = lb[b, k1, j1, i0] * (1 - fx) + lb[b, k1, j1, i1] * fx
    c0 = c00 * (1 - fy) + c10 * fy
    c1 = c01 * (1 - fy) + c11 * fy
    return c0 * (1 - fz) + c1 * fz


@nb.njit(cache=True, inline="always")
def _composite_polygon(pc, ap, cuef, hit_depth, term, col, ca, cg, acc, accg, depth):
    """Composite one polygon hit over the ray so far (eq. 2.11) into the three colors.

    ``col`` is the picture, ``ca`` the polygons attenuated by the volume and ``cg`` the
    polygons alone (§5.2.1; ``cg`` stops at its own termination, §5.4).  pc: (6,) the
    hit's color with and without texture; ap: its opacity; cuef: depth-cue factor;
    hit_depth: its perpendicular depth.  Returns the updated (acc, accg, depth).
    """
    if ap > 0.0 and depth == np.inf:
        depth = hit_depth
    wgt = ap * (1.0 - acc) * cuef
    for c in range(3):
        col[c] += pc[c] * wgt
        ca[c] += pc[3 + c] * wgt
    acc += ap * (1.0 - acc)
    if accg < term:
        wg = ap * (1.0 - accg) * cuef
        for c in range(3):
            cg[c] += pc[3 + c] * wg
        accg += ap * (1.0 - accg)
    return acc, accg, depth


@nb.njit(cache=True)
def _poly_color(tri, bu, bv, px, py, pz, tri_n, tri_col, tri_uv, tri_tex, tex_flat, tex_offs, tex_dims,
                light_dirs, light_colors, halfways, amb, kd, ks, n_spec, lb, lb_index, lb_shift, out):
    """Phong color of a polygon hit (eq. 2.1 with eq. 5.5's light strengths).

    Flat (per-triangle) normal, two-sided like the volume's shading.  out[0:3] the
    color with texture, out[3:6] without (for the supersampling decision, §5.3.2).
    (px, py, pz): hit point in padded index space, for the light-strength buffers.
    """
    nxn = tri_n[tri, 0]
    nyn = tri_n[tri, 1]
    nzn = tri_n[tri, 2]
    tr = 1.0
    tg = 1.0
    tb = 1.0
    m = tri_tex[tri]
    if m >= 0:
        w0 = 1.0 - bu - bv
        u = w0 * tri_uv[tri, 0, 0] + bu * tri_uv[tri, 1, 0] + bv * tri_uv[tri, 2, 0]
        v = w0 * tri_uv[tri, 0, 1] + bu * tri_uv[tri, 1, 1] + bv * tri_uv[tri, 2, 1]
        u -= math.floor(u)
        v -= math.floor(v)
        th = tex_dims[m, 0]
        tw = tex_dims[m, 1]
        fy = (1.0 - v) * th - 0.5
        fx = u * tw - 0.5
        y0 = int(math.floor(fy))
        x0 = int(math.floor(fx))
        wy = fy - y0
        wx = fx - x0
        y0 %= th
        x0 %= tw
        y1 = (y0 + 1) % th
        x1 = (x0 + 1) % tw
        base = tex_offs[m]
        for c in range(3):
            a00 = tex_flat[base + (y0 * tw + x0) * 3 + c]
            a01 = tex_flat[base + (y0 * tw + x1) * 3 + c]
            a10 = tex_flat[base + (y1 * tw + x0) * 3 + c]
            a11 = tex_flat[base + (y1 * tw + x1) * 3 + c]
            val = (a00 * (1 - wx) + a01 * wx) * (1 - wy) + (a10 * (1 - wx) + a11 * wx) * wy
            if c == 0:
                tr = val
            elif c == 1:
                tg = val
            else:
                tb = val
    dsum0 = 0.0
    dsum1 = 0.0
    dsum2 = 0.0
    ssum0 = 0.0
    ssum1 = 0.0
    ssum2 = 0.0
    for s in range(light_dirs.shape[0]):
        beta = 1.0
        b = lb_index[s]
        if b >= 0:
            beta = _buffer_at(lb, b, px - 1.0 + lb_shift[s, 0], py - 1.0 + lb_shift[s, 1], pz - 1.0 + lb_shift[s, 2])
        ndl = abs(nxn * light_dirs[s, 0] + nyn * light_dirs[s, 1] + nzn * light_dirs[s, 2])
        dsum0 += light_colors[s, 0] * kd * ndl * beta
        dsum1 += light_colors[s, 1] * kd * ndl * beta
        dsum2 += light_colors[s, 2] * kd * ndl * beta
        if ks > 0.0:
            ndh = abs(nxn * halfways[s, 0] + nyn * halfways[s, 1] + nzn * halfways[s, 2])
            sp = ks * ndh ** n_spec * beta
            ssum0 += light_colors[s, 0] * sp
            ssum1 += light_colors[s, 1] * sp
            ssum2 += light_colors[s, 2] * sp
    c0 = tri_col[tri, 0]
    c1 = tri_col[tri, 1]
    c2 = tri_col[tri, 2]
    out[3] = min(1.0, c0 * (amb[0] + dsum0) + ssum0)
    out[4] = min(1.0, c1 * (amb[1] + dsum1) + ssum1)
    out[5] = min(1.0, c2 * (amb[2] + dsum2) + ssum2)
    out[0] = min(1.0, c0 * tr * (amb[0] + dsum0) + ssum0)
    out[1] = min(1.0, c1 * tg * (amb[1] + dsum1) + ssum1)
    out[2] = min(1.0, c2 * tb * (amb[2] + dsum2) + ssum2)


@nb.njit(cache=True, fastmath=_FAST, nogil=True)
def _cast_hybrid(alpha, color, pyr, pdims, poffs, use_pyr, mask0, bounds_min, bounds_max,
                       cam, w2i, width, height, rays_xy, ray_pixel,
                       step, step_exp, eps, bg, cue,
                       tri_v, tri_n, tri_col, tri_alpha, tri_mesh, tri_uv, tri_tex, tex_flat, tex_offs, tex_dims,
                       bvh_min, bvh_max, bvh_left, bvh_right, bvh_first, bvh_count,
                       light_dirs, light_colors, halfways, amb, kd, ks, n_spec, lb, lb_index, lb_shift,
                       out_rgba, out_depth, out_counts, out_cg, out_ca, ctl):
    """Work items of :func:`cast_hybrid_kernel`: runs of rays (see :mod:`.work`)."""
    nz = alpha.shape[0] - 2
    ny = alpha.shape[1] - 2
    nx = alpha.shape[2] - 2
    nc = color.shape[3]
    sy_ = np.uint64(alpha.shape[2])
    sz_ = np.uint64(alpha.shape[1] * alpha.shape[2])
    one = np.uint64(1)
    ncu = np.uint64(color.shape[3])
    af = alpha.reshape(-1)
    cf = color.reshape(-1)
    nlev = pdims.shape[0]
    npix = rays_xy.shape[0]
    k1c, k2c, dnear, drange, use_cue = depth_cue_terms(cue)
    term = 1.0 - eps
    inv_step = 1.0 / step
    half = 0.5 * step
    use_bounds = use_pyr and bounds_min.shape[0] == width * height
    mfine = min(2, nlev - 1)  # the finest pyramid level consulted, as in cast_rays_kernel
    walk = use_pyr and mask0.shape[0] > 0  # level-0 walks, as in cast_rays_kernel
    m0f = mask0.reshape(-1)
    m0y = mask0.shape[1]
    m0x = mask0.shape[2]
    col = np.zeros(3)
    cg = np.zeros(3)
    ca = np.zeros(3)
    pc = np.zeros(6)
    ht = np.empty(MAX_HITS)
    htri = np.empty(MAX_HITS, dtype=np.int64)
    hu = np.empty(MAX_HITS)
    hv = np.empty(MAX_HITS)
    stack = np.empty(128, dtype=np.int64)
    i0, i1 = first_item(ctl, npix)
    while i0 < i1:
        for r in range(i0, i1):
            pix = ray_pixel[r]
            ox, oy, oz, dx, dy, dz, cosf = camera_ray(cam, w2i, (rays_xy[r, 0] / width) * 2.0 - 1.0,
                                                      1.0 - (rays_xy[r, 1] / height) * 2.0)
            inv_dx, inv_dy, inv_dz = ray_inverse(dx, dy, dz)
            nh, _ = _collect_hits(ox, oy, oz, dx, dy, dz, tri_v, tri_mesh, bvh_min, bvh_max, bvh_left, bvh_right,
                                  bvh_first, bvh_count, stack, ht, htri, hu, hv)
            t0, t1 = ray_interval(ox, oy, oz, dx, dy, dz, cosf, nx, ny, nz, use_bounds, bounds_min, bounds_max, pix)
            for c in range(3):
                col[c] = 0.0
                cg[c] = 0.0
                ca[c] = 0.0
            acc = 0.0
            accg = 0.0
            depth = np.inf
            n_drawn = 0
            n_nonzero = 0
            n_cells = 0
            n_hits = 0
            ih = 0
            if t1 >= t0:
                k = int(math.ceil(t0 / step))
                klast = int(math.floor(t1 / step))
                m = 0
                while k <= klast:
                    t = k * step
                    slab_lo = t - half
                    # polygons wholly in front of this sample's slab
                    while ih < nh and ht[ih] < slab_lo and acc < term:
                        th = ht[ih]
                        tri = htri[ih]
                        _poly_color(tri, hu[ih], hv[ih], ox + th * dx, oy + th * dy, oz + th * dz, tri_n, tri_col,
                                    tri_uv, tri_tex, tex_flat, tex_offs, tex_dims, light_dirs, light_colors,
                                    halfways, amb, kd, ks, n_spec, lb, lb_index, lb_shift, pc)
                        cuef = 1.0 / (k1c + k2c * ((th * cosf - dnear) / drange)) if use_cue else 1.0
                        acc, accg, depth = _composite_polygon(pc, tri_alpha[tri], cuef, th * cosf, term,
                                                              col, ca, cg, acc, accg, depth)
                        n_hits += 1
                        ih += 1
                    if acc >= term:
                        break
                    sx, sy, sz, ix, iy, iz, kn, m, visited = sample_or_skip(
                        pyr, pdims, poffs, nlev, mfine, use_pyr, m, k, t, ox, oy, oz, dx, dy, dz,
                        inv_dx, inv_dy, inv_dz, inv_step, walk, m0f, m0y, m0x, step, klast)
                    n_cells += visited
                    if kn != k:
                        k = kn
                        continue
                    n_drawn += 1
                    wx = np.float32(sx - ix)
                    wy = np.float32(sy - iy)
                    wz = np.float32(sz - iz)
                    i000 = np.uint64((iz * (ny + 2) + iy) * (nx + 2) + ix)
                    i010 = i000 + sy_
                    i001 = i000 + sz_
                    i011 = i001 + sy_
                    a00 = af[i000] + wx * (af[i000 + one] - af[i000])
                    a10 = af[i010] + wx * (af[i010 + one] - af[i010])
                    a01 = af[i001] + wx * (af[i001 + one] - af[i001])
                    a11 = af[i011] + wx * (af[i011 + one] - af[i011])
                    a0 = a00 + wy * (a10 - a00)
                    a1 = a01 + wy * (a11 - a01)
                    a = a0 + wz * (a1 - a0)
                    slab_hi = t + half
                    has_poly = ih < nh and ht[ih] < slab_hi
                    vr = 0.0
                    vg = 0.0
                    vb = 0.0
                    if a > 0.0:
                        n_nonzero += 1
                        if depth == np.inf:
                            depth = t * cosf
                        for c in range(nc):
                            cu = np.uint64(c)
                            j000 = i000 * ncu + cu
                            j010 = i010 * ncu + cu
                            j001 = i001 * ncu + cu
                            j011 = i011 * ncu + cu
                            c00 = cf[j000] + wx * (cf[j000 + ncu] - cf[j000])
                            c10 = cf[j010] + wx * (cf[j010 + ncu] - cf[j010])
                            c01 = cf[j001] + wx * (cf[j001 + ncu] - cf[j001])
                            c11 = cf[j011] + wx * (cf[j011 + ncu] - cf[j011])
                            c0 = c00 + wy * (c10 - c00)
                            c1 = c01 + wy * (c11 - c01)
                            cval = c0 + wz * (c1 - c0)
                            if c == 0:
                                vr = cval
                            elif c == 1:
                                vg = cval
                            else:
                                vb = cval
                        if nc == 1:
                            vg = vr
                            vb = vr
                    cuev = 1.0
                    if use_cue:
                        cuev = 1.0 / (k1c + k2c * ((t * cosf - dnear) / drange))  # eq. 2.1 depth cue
                    if not has_poly:
                        if a > 0.0:
                            if a >= 1.0:
                                a = 1.0
                            elif step_exp != 1.0:
                                a = -math.expm1(step_exp * math.log1p(-a))  # eq. 5.1
                            wgt = a * (1.0 - acc) * cuev
                            col[0] += vr * wgt  # eq. 2.11
                            col[1] += vg * wgt
                            col[2] += vb * wgt
                            acc += a * (1.0 - acc)
                            if acc >= term:
                                break
                        # after a sample of α = 0, a level-0 walk, as in the volume tracer
                        k, tested = next_sample(m0f, m0y, m0x, walk, not a > 0.0, ox, oy, oz, dx, dy, dz, step, k,
                                                klast)
                        n_cells += tested
                        continue
                    # the slab holds polygons: split it at each (eq. 5.2)
                    if a >= 1.0:
                        la = -np.inf
                    else:
                        la = math.log1p(-a) * step_exp if a > 0.0 else 0.0
                    lo = slab_lo
                    while True:
                        if ih < nh and ht[ih] < slab_hi:
                            hi_ = ht[ih]
                        else:
                            hi_ = slab_hi
                        frac = (hi_ - lo) * inv_step  # tF / (tF + tB) for the first part
                        if a > 0.0 and frac > 0.0:
                            if la == -np.inf:
                                ap_ = 1.0
                            else:
                                ap_ = -math.expm1(frac * la)  # αF = 1 - (1 - αv)^(tF / (tF + tB))
                            if ap_ > 0.0:
                                wgt = ap_ * (1.0 - acc) * cuev
                                col[0] += vr * wgt
                                col[1] += vg * wgt
                                col[2] += vb * wgt
                                acc += ap_ * (1.0 - acc)
                        if acc >= term or hi_ == slab_hi:
                            break
                        th = ht[ih]
                        tri = htri[ih]
                        _poly_color(tri, hu[ih], hv[ih], ox + th * dx, oy + th * dy, oz + th * dz, tri_n, tri_col,
                                    tri_uv, tri_tex, tex_flat, tex_offs, tex_dims, light_dirs, light_colors,
                                    halfways, amb, kd, ks, n_spec, lb, lb_index, lb_shift, pc)
                        cuef = 1.0 / (k1c + k2c * ((th * cosf - dnear) / drange)) if use_cue else 1.0
                        acc, accg, depth = _composite_polygon(pc, tri_alpha[tri], cuef, th * cosf, term,
                                                              col, ca, cg, acc, accg, depth)
                        n_hits += 1
                        ih += 1
                        lo = th
                    if acc >= term:
                        break
                    k, tested = next_sample(m0f, m0y, m0x, walk, not a > 0.0, ox, oy, oz, dx, dy, dz, step, k,
                                            klast)
                    n_cells += tested
            # polygons behind the volume (or all of them if the ray missed it)
            while ih < nh and (acc < term or accg < term):
                th = ht[ih]
                tri = htri[ih]
                _poly_color(tri, hu[ih], hv[ih], ox + th * dx, oy + th * dy, oz + th * dz, tri_n, tri_col,
                            tri_uv, tri_tex, tex_flat, tex_offs, tex_dims, light_dirs, light_colors,
                            halfways, amb, kd, ks, n_spec, lb, lb_index, lb_shift, pc)
                ap = tri_alpha[tri]
                cuef = 1.0
                if use_cue:
                    cuef = 1.0 / (k1c + k2c * ((th * cosf - dnear) / drange))
                if acc < term:
                    if ap > 0.0 and depth == np.inf:
                        depth = th * cosf
                    wgt = ap * (1.0 - acc) * cuef
                    for c in range(3):
                        col[c] += pc[c] * wgt
                        ca[c] += pc[3 + c] * wgt
                    acc += ap * (1.0 - acc)
                    n_hits += 1
                if accg < term:
                    wg = ap * (1.0 - accg) * cuef
                    for c in range(3):
                        cg[c] += pc[3 + c] * wg
                    accg += ap * (1.0 - accg)
                ih += 1
            rem = 1.0 - acc
            for c in range(3):
                val = col[c] + rem * bg[c]
                if val > 1.0:
                    val = 1.0
                if val < 0.0:
                    val = 0.0
                out_rgba[r, c] = val
                out_cg[r, c] = cg[c]
                out_ca[r, c] = ca[c]
            out_rgba[r, 3] = acc
            out_depth[r] = depth
            out_counts[r, 0] = n_drawn
            out_counts[r, 1] = n_nonzero
            out_counts[r, 2] = n_cells
            out_counts[r, 3] = n_hits
        i0, i1 = next_item(ctl, npix)


def cast_hybrid_kernel(alpha, color, pyr, pdims, poffs, use_pyr, mask0, bounds_min, bounds_max,
                       cam, w2i, width, height, rays_xy, ray_pixel,
                       step, step_exp, eps, bg, cue,
                       tri_v, tri_n, tri_col, tri_alpha, tri_mesh, tri_uv, tri_tex, tex_flat, tex_offs, tex_dims,
                       bvh_min, bvh_max, bvh_left, bvh_right, bvh_first, bvh_count,
                       light_dirs, light_colors, halfways, amb, kd, ks, n_spec, lb, lb_index, lb_shift,
                       out_rgba, out_depth, out_counts, out_cg, out_ca, block):
    """Cast rays through volume and polygons and composite them front to back (§5.2.1).

    Parameters (arrays and scalars only)
    ----------
    alpha, color, pyr, pdims, poffs, use_pyr, mask0, bounds_min, bounds_max, cam, w2i, width, height,
    step, step_exp, eps, bg, cue
        As in ``cast_rays_kernel`` (hierarchical enumeration walks level 0 past samples of
        α = 0 as there, so that without polygons both draw the same samples).
    rays_xy : (n, 2) float64
        Image-plane position of each ray in pixels (x right, y down; the centre of
        pixel (px, py) is (px + 0.5, py + 0.5)).
    ray_pixel : (n,) int64
        The pixel each ray belongs to (for the per-pixel ray bounds).
    tri_v : (T, 3, 3) float64
        Triangle vertices in padded index space (the kernel's ray space: index + 1).
    tri_n : (T, 3) float64
        Unit world normals.
    tri_col : (T, 3) float64, tri_alpha : (T,) float64
        Base color and opacity αp of each triangle.
    tri_mesh : (T,) int64
        Mesh of each triangle (hits of one mesh at one distance are merged).
    tri_uv : (T, 3, 2) float64, tri_tex : (T,) int64
        Texture coordinates per corner and texture number (-1: untextured).
    tex_flat : (total,) float32, tex_offs : (M,) int64, tex_dims : (M, 2) int64
        RGB texture images one after another (row 0 at v = 1), start offsets, (h, w).
    bvh_min, bvh_max : (N, 3) float64
        Node boxes in padded index space; node 0 is the root.
    bvh_left, bvh_right : (N,) int64
        Children, -1 for a leaf.
    bvh_first, bvh_count : (N,) int64
        A leaf's triangles: ``first .. first + count - 1``.
    light_dirs, light_colors, halfways : (S, 3) float64; amb : (3,) ``ka Ca``; kd, ks,
    n_spec : polygon shading (eq. 2.1).
    lb : (B, nz, ny, nx) float32
        Light-strength buffers (§5.3.1); lb_index : (S,) int64 buffer of each light
        (-1: unshadowed); lb_shift : (S, 3) float64 bias shift in index units.
    out_rgba : (n, 4) float32; out_depth : (n,) float32
        As ``cast_rays_kernel`` (the depth also counts polygon hits).
    out_counts : (n, 4) int32
        Samples drawn, samples with α > 0, pyramid cells visited, polygon hits composited.
    out_cg, out_ca : (n, 3) float32
        ``Cg`` and ``Ca`` of §5.2.1 (opacity-weighted, no background).
    block : int
        Rays per work item, taken by the threads from a shared counter as in
        ``cast_rays_kernel``.
    """
    nz, ny, nx = _check_volume(alpha, color, pyr, pdims, poffs, mask0)
    n = check.array("rays_xy", rays_xy, np.float64, (None, 2), contiguous=False)
    check.array("ray_pixel", ray_pixel, np.int64, (n,), contiguous=False)
    width, height = check.size(width, height)
    check.array("bounds_min", bounds_min, np.float32, 1, contiguous=False)
    check.array("bounds_max", bounds_max, np.float32, (bounds_min.shape[0],), contiguous=False)
    if bounds_min.shape[0] not in (0, width * height):
        raise ValueError(f"bounds_min: {bounds_min.shape[0]} entries, expected 0 or width * height = {width * height}")
    if n and bounds_min.shape[0] and (ray_pixel.min() < 0 or ray_pixel.max() >= width * height):
        raise ValueError(f"ray_pixel: pixels must lie in [0, width * height = {width * height})")
    _check_view(cam, w2i, bg, cue)
    check.array("out_rgba", out_rgba, np.float32, (n, 4), contiguous=False)
    check.array("out_depth", out_depth, np.float32, (n,), contiguous=False)
    check.array("out_counts", out_counts, np.int32, (n, 4), contiguous=False)
    check.array("out_cg", out_cg, np.float32, (n, 3), contiguous=False)
    check.array("out_ca", out_ca, np.float32, (n, 3), contiguous=False)
    if n == 0:
        return
    threads.run(_cast_hybrid, (alpha, color, pyr, pdims, poffs, use_pyr, mask0, bounds_min, bounds_max,
                         cam, w2i, width, height, rays_xy, ray_pixel,
                         step, step_exp, eps, bg, cue,
                         tri_v, tri_n, tri_col, tri_alpha, tri_mesh, tri_uv, tri_tex, tex_flat, tex_offs, tex_dims,
                         bvh_min, bvh_max, bvh_left, bvh_right, bvh_first, bvh_count,
                         light_dirs, light_colors, halfways, amb, kd, ks, n_spec, lb, lb_index, lb_shift,
                         out_rgba, out_depth, out_counts, out_cg, out_ca), block=max(int(block), 1), per_frame=True)
