"""A camera model compatible with VTK's ``vtkCamera``.

Position, focal point and view-up as in VTK; orthographic projection with a parallel
scale (half the image height in world units) or perspective projection with a vertical
view angle in degrees.  Orbit helpers follow VTK's ``Azimuth`` / ``Elevation`` / ``Zoom``
semantics (with the view-up re-orthogonalised after an elevation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Annotated

import numpy as np

from .errors import SceneError
from .parameter_types import Angle, Direction, Numbers

Zoom = Annotated[float, Numbers(low=1e-3, high=1e3)]
"""A camera magnification (> 1 is closer)."""
ViewAngle = Annotated[float, Numbers(positive=True, high=170.0)]
"""A perspective camera's vertical view angle, degrees."""


def _vec3(value, name):
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise SceneError(f"camera {name} must be 3 finite numbers, got {value!r}")
    return tuple(float(v) for v in arr)


def _rotate(vec, axis, degrees):
    """Rotate ``vec`` about the unit ``axis`` by ``degrees`` (Rodrigues)."""
    a = math.radians(degrees)
    axis = axis / np.linalg.norm(axis)
    return (vec * math.cos(a) + np.cross(axis, vec) * math.sin(a)
            + axis * np.dot(axis, vec) * (1.0 - math.cos(a)))


@dataclass(frozen=True)
class Camera:
    """A pinhole or orthographic camera in world coordinates.

    Parameters
    ----------
    position : 3 floats
        Eye position (world units).
    focal_point : 3 floats
        Point looked at.
    view_up : 3 floats
        Up direction; made orthogonal to the view direction.
    parallel_projection : bool
        Orthographic (True) or perspective (False).
    parallel_scale : float
        Half the image height in world units (orthographic).
    view_angle : float
        Full vertical view angle in degrees (perspective), in (0, 180).
    """

    position: tuple = (0.0, 0.0, 1.0)
    focal_point: tuple = (0.0, 0.0, 0.0)
    view_up: tuple = (0.0, 1.0, 0.0)
    parallel_projection: bool = True
    parallel_scale: float = 1.0
    view_angle: float = 30.0

    def __post_init__(self):
        pos = _vec3(self.position, "position")
        foc = _vec3(self.focal_point, "focal_point")
        up = _vec3(self.view_up, "view_up")
        fwd = np.subtract(foc, pos)
        if np.linalg.norm(fwd) == 0:
            raise SceneError("camera position and focal_point coincide: no view direction")
        fwd = fwd / np.linalg.norm(fwd)
        upv = np.asarray(up)
        if np.linalg.norm(upv) == 0 or np.linalg.norm(np.cross(fwd, upv)) < 1e-9 * np.linalg.norm(upv):
            raise SceneError(f"camera view_up {up} is zero or parallel to the view direction")
        if not (self.parallel_scale > 0 and math.isfinite(self.parallel_scale)):
            raise SceneError(f"camera parallel_scale must be positive, got {self.parallel_scale}")
        if not (0 < self.view_angle < 180):
            raise SceneError(f"camera view_angle must be in (0, 180) degrees, got {self.view_angle}")
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "focal_point", foc)
        object.__setattr__(self, "view_up", up)
        object.__setattr__(self, "parallel_scale", float(self.parallel_scale))
        object.__setattr__(self, "view_angle", float(self.view_angle))
        object.__setattr__(self, "parallel_projection", bool(self.parallel_projection))

    # ---------------------------------------------------------------- frame
    def basis(self):
        """Unit vectors ``(forward, right, up)`` of the camera frame, each shape (3,)."""
        # plain float arithmetic: np.cross on 3-vectors cost 0.5 ms a frame (5 calls)
        fx, fy, fz = (float(f) - float(p) for f, p in zip(self.focal_point, self.position))
        n = math.sqrt(fx * fx + fy * fy + fz * fz)
        fx, fy, fz = fx / n, fy / n, fz / n
        ux, uy, uz = (float(u) for u in self.view_up)
        rx, ry, rz = fy * uz - fz * uy, fz * ux - fx * uz, fx * uy - fy * ux
        n = math.sqrt(rx * rx + ry * ry + rz * rz)
        rx, ry, rz = rx / n, ry / n, rz / n
        return (np.array([fx, fy, fz]), np.array([rx, ry, rz]),
                np.array([ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx]))

    @property
    def distance(self) -> float:
        """Distance from position to focal point (world units)."""
        return float(np.linalg.norm(np.subtract(self.focal_point, self.position)))

    def half_extents(self, width: int, height: int):
        """Half width and half height of the image plane.

        World units for an orthographic camera; tangents of the half angles (at unit
        distance) for a perspective one.
        """
        aspect = width / height
        if self.parallel_projection:
            hh = self.parallel_scale
        else:
            hh = math.tan(math.radians(self.view_angle) / 2.0)
        return hh * aspect, hh

    def ray_parameters(self, width: int, height: int) -> np.ndarray:
        """Packed camera for the kernel: pos, forward, right, up, half w, half h, persp; (15,)."""
        fwd, right, up = self.basis()
        hw, hh = self.half_extents(width, height)
        return np.concatenate([self.position, fwd, right, up,
                               [hw, hh, 0.0 if self.parallel_projection else 1.0]]).astype(np.float64)

    # ---------------------------------------------------------------- moves
    def azimuth(self, degrees: float) -> "Camera":
        """Rotate the position about the view-up through the focal point (VTK ``Azimuth``)."""
        foc = np.asarray(self.focal_point)
        _, _, up = self.basis()
        pos = foc + _rotate(np.asarray(self.position) - foc, np.asarray(self.view_up), degrees)
        return replace(self, position=tuple(pos))

    def elevation(self, degrees: float) -> "Camera":
        """Rotate the position about the right axis through the focal point (VTK
        ``Elevation`` followed by ``OrthogonalizeViewUp``)."""
        foc = np.asarray(self.focal_point)
        fwd, right, up = self.basis()
        rel = _rotate(np.asarray(self.position) - foc, right, -degrees)
        new_up = _rotate(up, right, -degrees)
        return replace(self, position=tuple(foc + rel), view_up=tuple(new_up))

    def zoom(self, factor: float) -> "Camera":
        """Magnify by ``factor`` (VTK ``Zoom``): smaller parallel scale or view angle."""
        if not factor > 0:
            raise SceneError(f"zoom factor must be positive, got {factor}")
        if self.parallel_projection:
            return replace(self, parallel_scale=self.parallel_scale / factor)
        half = math.atan(math.tan(math.radians(self.view_angle) / 2.0) / factor)
        return replace(self, view_angle=math.degrees(2.0 * half))

    # ---------------------------------------------------------------- VTK
    @classmethod
    def from_vtk(cls, vtk_camera) -> "Camera":
        """Build from a ``vtkCamera``."""
        return cls(position=vtk_camera.GetPosition(), focal_point=vtk_camera.GetFocalPoint(),
                   view_up=vtk_camera.GetViewUp(),
                   parallel_projection=bool(vtk_camera.GetParallelProjection()),
                   parallel_scale=vtk_camera.GetParallelScale(), view_angle=vtk_camera.GetViewAngle())

    def to_vtk(self, vtk_camera) -> None:
        """Copy this camera into a ``vtkCamera``."""
        vtk_camera.SetPosition(*self.position)
        vtk_camera.SetFocalPoint(*self.focal_point)
        vtk_camera.SetViewUp(*self.view_up)
        vtk_camera.SetParallelProjection(self.parallel_projection)
        vtk_camera.SetParallelScale(self.parallel_scale)
        vtk_camera.SetViewAngle(self.view_angle)


def orbit_camera(volume, azimuth: Angle = 0.0, elevation: Angle = 0.0, zoom: Zoom = 1.0,
                 perspective: bool = False, view_angle: ViewAngle = 30.0,
                 view_direction: Direction = (0.0, 1.0, 0.0), view_up: Direction = (0.0, 0.0, 1.0)) -> Camera:
    """A camera framing the whole volume, then orbited.

    Parameters
    ----------
    volume : Volume
        The volume to frame (its cell box's bounding sphere fills the image height).
    azimuth, elevation : float
        Degrees of orbit about the view-up and the right axis, through the centre.
    zoom : float
        Magnification (> 1 is closer).
    perspective : bool
        Perspective instead of orthographic projection.
    view_angle : float
        Vertical view angle of the perspective camera, degrees.
    view_direction : 3 floats
        World direction the camera looks along before orbiting.  The default looks
        along +y, i.e. from the patient's anterior side for LPS data.
    view_up : 3 floats
        World up before orbiting (default +z, superior for LPS data).

    Returns
    -------
    Camera
    """
    center = volume.center
    radius = 0.5 * volume.diagonal
    vd = np.asarray(view_direction, dtype=np.float64)
    vd = vd / np.linalg.norm(vd)
    distance = radius / math.sin(math.radians(view_angle) / 2.0) if perspective else 3.0 * radius
    cam = Camera(position=tuple(center - distance * vd), focal_point=tuple(center), view_up=view_up,
                 parallel_projection=not perspective, parallel_scale=radius, view_angle=view_angle)
    if azimuth:
        cam = cam.azimuth(azimuth)
    if elevation:
        cam = cam.elevation(elevation)
    if zoom != 1.0:
        cam = cam.zoom(zoom)
    return cam
