"""Ground truth for image quality (issue 20): analytic phantoms and their exact images.

A :class:`Phantom` is a continuous scalar field ``f(x)`` of world position x (mm), a sum
of smooth layers (an edge or a band of a signed distance to a sphere, an ellipsoid, a
torus or a plane, optionally clipped by a second edge), with its exact gradient.
:meth:`Phantom.volume` samples it on a grid (anisotropic ones such as 1 x 1 x 1.5 and
1 x 1 x 3 mm, the slice spacings of CT) and :func:`analytic_image` renders the
continuous object itself at a camera: per pixel it finds the exact first crossing of the
isovalue along the ray (a march in float64, then bisection), and shades it with the exact
normal ``∇f / |∇f|`` by the thesis's lighting model (eq. 2.1, two-sided, no depth cue).

The comparison with volrend is this: the scene classifies with one opaque isosurface
(:func:`isosurface_scene`: eq. 2.2 with opacity 1 and a thin transition, a white
surface), so that as the grid and the step refine, volrend's ray becomes opaque at the
isosurface and its pixel converges to the shaded colour at the first crossing, over no
background.  What remains is reconstruction error (the sampled data, the interpolation,
the classification order, the gradient estimate) and sampling error (the step, early
termination): :func:`image_errors` gives its RMSE, maximum and a terracing measure (the
error's RMS amplitude in a band around the slice frequency along the image's vertical
axis, onto which the z slices project at elevation 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# ----------------------------------------------------------------------------- profiles


def _step(u):
    """The smooth unit step ``(1 + tanh u) / 2`` and its derivative."""
    th = np.tanh(u)
    return 0.5 * (1.0 + th), 0.5 * (1.0 - th * th)


# ---------------------------------------------------------------------- signed distances


@dataclass(frozen=True)
class Sphere:
    """Signed distance to a sphere (negative inside), mm."""

    center: tuple
    radius: float

    def distance(self, p):
        q = p - np.asarray(self.center)
        r = np.sqrt(np.einsum("ij,ij->i", q, q))
        safe = np.where(r > 0, r, 1.0)
        return r - self.radius, q / safe[:, None]


@dataclass(frozen=True)
class Ellipsoid:
    """``min(radii) (|q| - 1)`` with ``q = (p - c) / radii``: zero exactly on the
    ellipsoid, negative inside (a distance near the surface, not far from it)."""

    center: tuple
    radii: tuple

    def distance(self, p):
        radii = np.asarray(self.radii, dtype=np.float64)
        q = (p - np.asarray(self.center)) / radii
        r = np.sqrt(np.einsum("ij,ij->i", q, q))
        safe = np.where(r > 0, r, 1.0)
        scale = radii.min()
        return scale * (r - 1.0), scale * q / (safe[:, None] * radii)


@dataclass(frozen=True)
class Torus:
    """Signed distance to a torus of major radius ``major`` and tube radius ``minor``
    about the unit ``axis`` through ``center``."""

    center: tuple
    axis: tuple
    major: float
    minor: float

    def distance(self, p):
        a = np.asarray(self.axis, dtype=np.float64)
        a = a / np.linalg.norm(a)
        q = p - np.asarray(self.center)
        h = q @ a
        radial = q - h[:, None] * a
        rho = np.sqrt(np.einsum("ij,ij->i", radial, radial))
        rho_safe = np.where(rho > 0, rho, 1.0)
        u = rho - self.major
        tube = np.sqrt(u * u + h * h)
        tube_safe = np.where(tube > 0, tube, 1.0)
        grad = (u / tube_safe)[:, None] * (radial / rho_safe[:, None]) + (h / tube_safe)[:, None] * a
        return tube - self.minor, grad


@dataclass(frozen=True)
class Plane:
    """Signed distance to the plane through ``center`` with unit ``normal``."""

    center: tuple
    normal: tuple

    def distance(self, p):
        n = np.asarray(self.normal, dtype=np.float64)
        n = n / np.linalg.norm(n)
        return (p - np.asarray(self.center)) @ n, np.broadcast_to(n, p.shape)


@dataclass(frozen=True)
class Cylinder:
    """Signed distance to an infinite cylinder of ``radius`` about the unit ``axis``."""

    center: tuple
    axis: tuple
    radius: float

    def distance(self, p):
        a = np.asarray(self.axis, dtype=np.float64)
        a = a / np.linalg.norm(a)
        q = p - np.asarray(self.center)
        radial = q - (q @ a)[:, None] * a
        rho = np.sqrt(np.einsum("ij,ij->i", radial, radial))
        safe = np.where(rho > 0, rho, 1.0)
        return rho - self.radius, radial / safe[:, None]


# ------------------------------------------------------------------------------ layers


@dataclass(frozen=True)
class Layer:
    """One term of a phantom: ``amplitude * profile(d(x)) * clip(x)``.

    Parameters
    ----------
    shape : Sphere, Ellipsoid, Torus, Plane or Cylinder
        Gives the signed distance d (mm, negative inside).
    amplitude : float
        Value inside (data units).
    width : float
        Edge width w (mm): the profile rises as ``(1 + tanh(-d / w)) / 2``.
    thickness : float or None
        None: an edge (the solid inside d < 0); else a band ``|d| < thickness / 2``
        (a thin shell or a plate), ``step((d + t/2) / w) - step((d - t/2) / w)``.
    clip : shape or None
        A second signed distance whose inside (an edge of the same width) multiplies
        the layer: a plate cut to a disc.
    """

    shape: object
    amplitude: float
    width: float = 1.0
    thickness: float | None = None
    clip: object = None

    def evaluate(self, p, widths=None):
        """Values (n,) at points (n, 3); ``widths`` (wx, wy, wz) mm override the edge
        width per axis (a scanner's point-spread function: the effective width across
        the surface is ``sqrt(Σ (w_a n_a)²)`` for its unit normal n)."""
        d, grad_d = self.shape.distance(p)
        w = self._width(grad_d, widths)
        if self.thickness is None:
            value = _step(-d / w)[0]
        else:
            half = 0.5 * self.thickness
            value = _step((d + half) / w)[0] - _step((d - half) / w)[0]
        if self.clip is not None:
            c, grad_c = self.clip.distance(p)
            value = value * _step(-c / self._width(grad_c, widths))[0]
        return self.amplitude * value

    def _width(self, grad, widths):
        if widths is None:
            return self.width
        w = np.maximum(np.asarray(widths, dtype=np.float64), self.width)
        n = np.sqrt(np.einsum("ij,ij->i", grad, grad))
        unit = grad / np.where(n > 0, n, 1.0)[:, None]
        return np.sqrt(np.einsum("ij,j->i", unit * unit, w * w))


@dataclass(frozen=True)
class Phantom:
    """A continuous scalar field: the sum of its layers, in a cube of half size
    ``extent`` mm about the origin, with the isovalue its surface is drawn at
    (``widths``: per-axis edge widths of a scan, see :meth:`scanned`)."""

    name: str
    layers: tuple
    isovalue: float
    extent: float = 32.0
    widths: tuple | None = None

    def value(self, points):
        """Values (n,) at world points (n, 3), float64."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        value = np.zeros(p.shape[0])
        for layer in self.layers:
            value += layer.evaluate(p, self.widths)
        return value

    def gradient(self, points, h=1e-4):
        """Gradients (n, 3) per mm at world points (n, 3): central differences of the
        float64 field with a 1e-4 mm step (relative error about 1e-8 on these smooth
        fields, far below anything an image can show)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        grad = np.empty_like(p)
        for axis in range(3):
            e = np.zeros(3)
            e[axis] = h
            grad[:, axis] = (self.value(p + e) - self.value(p - e)) / (2.0 * h)
        return grad

    def scanned(self, spacing):
        """The phantom as a scanner with this voxel spacing sees it: each edge at least
        half a voxel wide along each axis (a slice profile about as wide as the slice
        spacing), so the samples do not alias it.  An edge's half-amplitude surface,
        the isosurface of the edge phantoms, does not move."""
        from dataclasses import replace

        return replace(self, widths=tuple(0.5 * float(s) for s in spacing))

    def volume(self, spacing=(1.0, 1.0, 1.5)):
        """The field sampled at the voxel centres of a grid covering the cube.

        Parameters
        ----------
        spacing : (sx, sy, sz) mm
            Voxel size; the grid has ``floor(2 extent / s) + 1`` voxels per axis, from
            ``-extent`` (voxel 0 at the cube's corner).

        Returns
        -------
        volrend.Volume
            float32 (nz, ny, nx).
        """
        from volrend.volume import Volume

        counts = [int(math.floor(2.0 * self.extent / s + 1e-9)) + 1 for s in spacing]
        axes = [-self.extent + s * np.arange(n) for s, n in zip(spacing, counts)]
        zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
        pts = np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1)
        data = self.value(pts).reshape(zz.shape).astype(np.float32)
        return Volume(data, spacing=tuple(float(s) for s in spacing), origin=(-self.extent,) * 3,
                      name=f"{self.name} phantom", units="")


def phantoms() -> dict:
    """The analytic phantoms by name: sphere, torus, thin shell, slanted plate, skull.

    Values run from 0 to 1000 (bone-like) in a 64 mm cube; edges are about 2 mm wide
    (10 %-90 %: 2.2 w with w = 1 mm), like a CT's partial-volume blur.
    """
    o = (0.0, 0.0, 0.0)
    tilt = (0.0, math.sin(math.radians(35.0)), math.cos(math.radians(35.0)))
    return {
        "sphere": Phantom("sphere", (Layer(Sphere(o, 22.0), 1000.0),), 500.0),
        "torus": Phantom("torus", (Layer(Torus(o, (0.0, -0.5, 1.0), 16.0, 8.0), 1000.0),), 500.0),
        "shell": Phantom("shell", (Layer(Sphere(o, 22.0), 1000.0, thickness=3.0),), 500.0),
        "plate": Phantom("plate", (Layer(Plane(o, tilt), 1000.0, thickness=6.0, clip=Cylinder(o, tilt, 24.0)),),
                         500.0),
        # a head: soft tissue (300) to the skin, a 4 mm skull (+700) under 3 mm of it;
        # the isosurface at 650 is the skull's outer surface (the thesis's bone)
        "skull": Phantom("skull", (Layer(Ellipsoid(o, (25.0, 29.0, 27.0)), 300.0),
                                   Layer(Ellipsoid(o, (20.0, 24.0, 22.0)), 700.0, thickness=4.0)), 650.0),
    }


# ------------------------------------------------------------------------ the renderings


RAMP = 0.01  # the opacity ramp below the isovalue, as a share of the phantom's largest value


def isosurface_scene(phantom, camera, size=(128, 128), sampling=None, shading=None):
    """The volrend scene whose image converges to :func:`analytic_image`: a white solid,
    opaque (opacity 1 per unit step) at and above the phantom's isovalue, reached by a
    ramp from 0 over the 1 % of the value range below it; the default lighting, no depth
    cue, a black background.  (Eq. 2.2's isovalue contour with opacity 1 is not opaque:
    its opacity is 1 only at the isovalue itself, so a ray keeps some of the background
    and the surfaces behind it.)"""
    from volrend.scene import Sampling, Scene, Shading
    from volrend.transfer_function import TransferFunction

    top = sum(layer.amplitude for layer in phantom.layers)
    iso = phantom.isovalue
    classification = TransferFunction(((iso - RAMP * top, 0.0), (iso, 1.0)),
                                      ((iso - RAMP * top, (1.0, 1.0, 1.0)), (iso, (1.0, 1.0, 1.0))))
    return Scene(classification, camera, shading=shading or Shading(), image_size=tuple(size),
                 sampling=sampling or Sampling(), background=(0.0, 0.0, 0.0))


def side_camera(phantom, azimuth=30.0, pixel_mm=None, size=(128, 128)):
    """An orthographic camera at elevation 0 (z slices project onto image rows) framing
    the phantom's cube (``pixel_mm`` sets the pixel size instead)."""
    from volrend.camera import Camera

    half = phantom.extent if pixel_mm is None else 0.5 * pixel_mm * size[1]
    cam = Camera(position=(0.0, -4.0 * phantom.extent, 0.0), focal_point=(0.0, 0.0, 0.0), view_up=(0.0, 0.0, 1.0),
                 parallel_projection=True, parallel_scale=half)
    return cam.azimuth(azimuth) if azimuth else cam


def pixel_rays(camera, width, height):
    """World origins (n, 3) and unit directions (n, 3) of the pixel-centre rays, row 0 at
    the top, as volrend's kernels cast them (``Camera.ray_parameters``)."""
    cam = camera.ray_parameters(width, height)
    pos, fwd, right, up = cam[0:3], cam[3:6], cam[6:9], cam[9:12]
    hw, hh = cam[12], cam[13]
    px, py = np.meshgrid(np.arange(width), np.arange(height))
    u = (((px + 0.5) / width) * 2.0 - 1.0).ravel()[:, None]
    v = (1.0 - ((py + 0.5) / height) * 2.0).ravel()[:, None]
    if cam[14] > 0.5:
        d = fwd + u * hw * right + v * hh * up
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(pos, d.shape).copy()
    else:
        o = pos + u * hw * right + v * hh * up
        d = np.broadcast_to(fwd, o.shape).copy()
    return o, d


def _box_interval(volume, o, d):
    """Each ray's parameter interval in the volume's cell box (index -0.5 ... n - 0.5)."""
    m = volume.world_to_index_matrix()
    oi = o @ m[:3, :3].T + m[:3, 3]
    di = d @ m[:3, :3].T
    nx, ny, nz = volume.dims if hasattr(volume, "dims") else volume.shape[::-1]
    hi = np.array([nx, ny, nz], dtype=np.float64) - 0.5
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (-0.5 - oi) / di
        tb = (hi - oi) / di
    lo_t = np.where(di != 0, np.minimum(ta, tb), np.where((oi >= -0.5) & (oi <= hi), -np.inf, np.inf))
    hi_t = np.where(di != 0, np.maximum(ta, tb), np.where((oi >= -0.5) & (oi <= hi), np.inf, -np.inf))
    return np.maximum(lo_t.max(axis=1), 0.0), hi_t.min(axis=1)


def shade(normals, camera, shading, base=1.0):
    """Eq. 2.1 (no depth cue) for unit world normals (n, 3): gray (n,) in [0, 1], with
    the renderer's conventions (two-sided |N·L|, halfway vectors toward the viewer,
    clamped to 1; the ambient and light colours' first channel, a white surface)."""
    fwd, _, _ = camera.basis()
    val = np.full(normals.shape[0], shading.ambient * shading.ambient_color[0] * base)
    for light in shading.lights:
        ldir = np.asarray(light.world_direction(camera), dtype=np.float64)
        half = ldir - fwd
        nrm = np.linalg.norm(half)
        half = half / nrm if nrm > 0 else np.zeros(3)
        term = shading.diffuse * base * np.abs(normals @ ldir)
        if shading.specular > 0:
            term = term + shading.specular * np.abs(normals @ half) ** shading.specular_power
        val = val + light.color[0] * term
    return np.minimum(val, 1.0)


def analytic_image(phantom, volume, camera, size=(128, 128), shading=None, march_mm=0.2):
    """The exact image of the continuous phantom: gray (height, width) float64 in [0, 1].

    Per pixel, the ray (the renderer's pixel-centre ray, restricted to ``volume``'s cell
    box, which the renderer sees) is marched in steps of ``march_mm`` to the first
    sample at or above the isovalue, the crossing is refined by 50 bisections, and the
    point is shaded with the exact normal (:func:`shade`).  Rays with no crossing keep
    the black background.  Vectorised over pixels in float64; about a second at 128².
    """
    from volrend.scene import Shading

    shading = shading or Shading()
    width, height = size
    o, d = pixel_rays(camera, width, height)
    t0, t1 = _box_interval(volume, o, d)
    n = o.shape[0]
    hit_lo = np.full(n, np.nan)
    hit_hi = np.full(n, np.nan)
    live = np.flatnonzero(t1 > t0)
    iso = phantom.isovalue
    # the march: chunks of steps over the rays still without a crossing
    chunk = 16
    offset = 0
    prev_t = t0.copy()
    while live.size:
        ks = offset + np.arange(chunk)
        ts = t0[live, None] + march_mm * ks[None, :]
        inside = ts <= t1[live, None]
        pts = o[live, None, :] + ts[..., None] * d[live, None, :]
        vals = phantom.value(pts.reshape(-1, 3)).reshape(ts.shape)
        above = (vals >= iso) & inside
        first = np.argmax(above, axis=1)
        found = above[np.arange(live.size), first]
        rows = live[found]
        k = first[found]
        hit_hi[rows] = ts[found, k]
        hit_lo[rows] = np.where(k > 0, ts[found, np.maximum(k - 1, 0)], prev_t[rows])
        # a first sample already above the isovalue (the box cuts the object) stays at t0
        hit_lo[rows] = np.where((k == 0) & (offset == 0), hit_hi[rows], hit_lo[rows])
        prev_t[live] = ts[:, -1]
        done = found | ~inside[:, -1]
        live = live[~done]
        offset += chunk
    rows = np.flatnonzero(np.isfinite(hit_hi))
    lo, hi = hit_lo[rows], hit_hi[rows]
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        above = phantom.value(o[rows] + mid[:, None] * d[rows]) >= iso
        hi = np.where(above, mid, hi)
        lo = np.where(above, lo, mid)
    grad = phantom.gradient(o[rows] + hi[:, None] * d[rows])
    gn = np.linalg.norm(grad, axis=1, keepdims=True)
    normals = np.where(gn > 0, grad / np.where(gn > 0, gn, 1.0), 0.0)
    image = np.zeros(n)
    image[rows] = shade(normals, camera, shading)
    return image.reshape(height, width)


# ------------------------------------------------------------------------------- errors


def terrace_frequency(volume, camera, height) -> float:
    """The slice frequency on the image, cycles per pixel along the vertical axis: the
    z spacing seen through the camera's up axis (orthographic cameras)."""
    _, _, up = camera.basis()
    pixel_mm = 2.0 * camera.parallel_scale / height
    dz = volume.spacing[2] * abs(float(volume.direction[:, 2] @ up))
    return pixel_mm / dz if dz > 0 else 0.0


def image_errors(image, truth, frequency=None, band=0.2) -> dict:
    """Errors of a gray image against the truth, in units of full scale.

    Parameters
    ----------
    image, truth : (h, w) float arrays (volrend's gray: ``rgba[..., 0]``)
    frequency : float or None
        The slice frequency on the image, cycles per pixel along axis 0
        (:func:`terrace_frequency`); None: no terracing measure.
    band : float
        Relative half width of the band around it (and its harmonics below Nyquist).

    Returns
    -------
    dict
        ``rmse``, ``max``, and ``terrace``: the RMS amplitude of the error's component
        in the band, from a 1-D FFT of each image column (Parseval: the band's share of
        the mean square error, so ``terrace <= rmse``).
    """
    err = np.asarray(image, dtype=np.float64) - np.asarray(truth, dtype=np.float64)
    out = {"rmse": float(np.sqrt(np.mean(err * err))), "max": float(np.abs(err).max())}
    if frequency:
        h = err.shape[0]
        spectrum = np.fft.rfft(err, axis=0)
        f = np.fft.rfftfreq(h)
        sel = np.zeros(f.shape, dtype=bool)
        harmonic = 1
        while harmonic * frequency * (1 - band) < 0.5:
            c = harmonic * frequency
            sel |= (f >= c * (1 - band)) & (f <= c * (1 + band))
            harmonic += 1
        weight = np.where((f > 0) & (f < 0.5), 2.0, 1.0)  # the negative frequencies' half
        power = (np.abs(spectrum) ** 2 * weight[:, None])[sel].sum() / (h * h * err.shape[1])
        out["terrace"] = float(np.sqrt(power))
    return out
