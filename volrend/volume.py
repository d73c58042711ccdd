"""The validated volume: a float32 array with its geometry.

Index convention: the array is indexed ``data[k, j, i]`` (z, y, x) and voxel
``(i, j, k)`` sits at world position::

    x_world = origin + A @ (i, j, k),   A = direction @ diag(spacing)

so ``spacing``, ``origin`` and the columns of ``direction`` are all given in
(x, y, z) order.  ``A`` (the linear part of the index → world affine) may be any
non-singular matrix: on an orthogonal grid ``direction`` is orthonormal; on a skewed
grid (a crystallographic cell with angles other than 90°, a sheared NIfTI affine, a
gantry-tilted CT) its columns are the unit directions of the i, j, k axes, not at right
angles, and ``spacing`` their lengths.  ``Volume(data, affine=M)`` builds either from a
4x4 (or 3x4) index → world matrix.  Voxels are treated as cells: the volume occupies index
coordinates ``[-0.5, n - 0.5]`` along each axis, and values are clamped to the
nearest voxel within the outer half voxel.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import InitVar, dataclass, field

import numpy as np

from .errors import VolumeError

_ids = itertools.count(1)

# |direction^T direction - I| up to this is an orthogonal grid (the tolerance readers'
# direction cosines have always been held to); beyond it the grid is skewed
ORTHOGONAL_TOLERANCE = 1e-4
# |det(direction)| (unit columns: the volume of the parallelepiped they span) below this
# is a degenerate grid: its axes are within about 0.06 degrees of lying in one plane
SINGULAR_DETERMINANT = 1e-3


class SourceAttributes(Mapping):
    """A read-only mapping (DICOM keyword → value) that pickles, unlike ``MappingProxyType``.

    ``Volume.source`` is one, so a volume with its source study still travels to worker
    processes.
    """

    __slots__ = ("_items",)

    def __init__(self, items=()):
        object.__setattr__(self, "_items", dict(items))

    def __getitem__(self, key):
        return self._items[key]

    def __iter__(self):
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __setattr__(self, name, value):
        raise AttributeError("source attributes are read-only")

    def __reduce__(self):
        return (SourceAttributes, (self._items,))

    def __repr__(self) -> str:
        return f"SourceAttributes({self._items!r})"


def _checked_direction(value) -> np.ndarray:
    """The direction matrix validated: finite, 3x3, unit columns, non-singular."""
    direction = np.asarray(value, dtype=np.float64)
    if direction.shape != (3, 3) or not np.all(np.isfinite(direction)):
        raise VolumeError(f"direction must be a finite 3x3 matrix, got shape {direction.shape}")
    lengths = np.linalg.norm(direction, axis=0)
    if not np.allclose(lengths, 1.0, atol=ORTHOGONAL_TOLERANCE):
        raise VolumeError(f"direction's columns must be unit vectors (orthonormal for an orthogonal grid), got lengths "
                          f"{np.round(lengths, 6).tolist()}; give a skewed grid as Volume(data, affine=...)")
    determinant = float(np.linalg.det(direction))
    if not abs(determinant) >= SINGULAR_DETERMINANT:
        raise VolumeError(f"direction is singular (determinant {determinant:.3g}): the i, j, k axes must not lie "
                          f"in one plane")
    return direction


def _split_affine(affine, spacing, origin, direction):
    """(spacing, origin, direction) of an index → world matrix, checked."""
    m = np.asarray(affine, dtype=np.float64)
    if m.shape not in ((4, 4), (3, 4)):
        raise VolumeError(f"affine must be a 4x4 (or 3x4) index -> world matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise VolumeError(f"affine must be finite, got {m.tolist()}")
    if m.shape == (4, 4) and not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
        raise VolumeError(f"affine's last row must be (0, 0, 0, 1), got {m[3].tolist()}")
    defaults = (tuple(spacing) == (1.0, 1.0, 1.0) and tuple(origin) == (0.0, 0.0, 0.0)
                and np.array_equal(np.asarray(direction, dtype=np.float64), np.eye(3)))
    if not defaults:
        raise VolumeError("give the geometry either as affine or as spacing/origin/direction, not both")
    linear = m[:3, :3]
    lengths = np.linalg.norm(linear, axis=0)
    scale = float(np.abs(linear).max())
    determinant = float(np.linalg.det(linear))
    if not (scale > 0 and np.all(lengths > 0)
            and abs(determinant) >= SINGULAR_DETERMINANT * float(np.prod(lengths))):
        raise VolumeError(f"affine is singular (its 3x3 part has determinant {determinant:.3g}): the i, j, k axes "
                          f"must span 3-D space")
    return lengths, m[:3, 3].copy(), _checked_direction(linear / lengths)


def _as_vector3(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,):
        raise VolumeError(f"{name} must have 3 components (x, y, z), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise VolumeError(f"{name} must be finite, got {arr.tolist()}")
    return arr


@dataclass(frozen=True, eq=False)
class Volume:
    """A scalar volume with its geometry.

    Parameters
    ----------
    data : array_like, shape (nz, ny, nx)
        Scalar samples; converted to a C-contiguous float32 array.  Integer and
        float64 input are accepted; non-finite values are an error.
    spacing : sequence of 3 floats, optional
        Voxel size along x, y, z in world units (mm for medical data, Å for
        electron density).  Must be positive.  Default ``(1, 1, 1)``.
    origin : sequence of 3 floats, optional
        World position of voxel (0, 0, 0).  Default ``(0, 0, 0)``.
    direction : array_like, shape (3, 3), optional
        Matrix whose columns are the unit world directions of the i, j, k axes
        (patient LPS for DICOM): orthonormal for an orthogonal grid, non-singular with
        unit columns for a skewed one.  Default identity.
    units : str, optional
        Units of the values (``"HU"``, ``"e/Å^3"``, ``""``).
    modality : str, optional
        ``"CT"``, ``"MR"``, ``"EM"`` (electron density), or ``""``.
    default_window : tuple (level, width) or None
        A two-knob window suggested by the source file (DICOM Window Center/Width).
    name : str
        A label for messages and ``volrend info``.
    description : str, optional
        What the source says the data is (DICOM Series Description, a map's label).
    source : Mapping or None, optional
        Attributes of the source study that derived outputs need, keyed by DICOM keyword
        (``PatientName``, ``PatientID``, ``StudyInstanceUID``, ``SeriesInstanceUID``,
        ``FrameOfReferenceUID``, ...; string values), as the DICOM reader captured them.
        Stored as a read-only mapping; None when the input was not DICOM.
    affine : array_like, shape (4, 4) or (3, 4), optional
        The index → world matrix (homogeneous (i, j, k, 1) → (x, y, z, 1)), for any
        grid, skewed included: its 3x3 linear part must be finite and non-singular.
        ``spacing``, ``direction`` and ``origin`` are then derived from it (column
        lengths, unit columns, translation) and must be left at their defaults.  A
        construction argument only: read the geometry back with
        :meth:`index_to_world_matrix`.

    Raises
    ------
    VolumeError
        If the array is empty, not 3-D, holds non-finite values, or the geometry is
        invalid (a singular or non-finite affine among them).
    """

    data: np.ndarray
    spacing: tuple = (1.0, 1.0, 1.0)
    origin: tuple = (0.0, 0.0, 0.0)
    direction: np.ndarray = field(default_factory=lambda: np.eye(3))
    units: str = ""
    modality: str = ""
    default_window: tuple | None = None
    name: str = ""
    uid: int = field(default=0, compare=False)
    description: str = ""
    source: Mapping | None = field(default=None, compare=False)
    affine: InitVar[np.ndarray | None] = None

    def __post_init__(self, affine):
        raw = np.asarray(self.data)
        if raw.ndim != 3:
            raise VolumeError(f"volume data must be 3-D (z, y, x), got {raw.ndim}-D with shape {raw.shape}")
        if raw.size == 0:
            raise VolumeError(f"volume data is empty (shape {raw.shape})")
        if raw.dtype.kind not in "biuf":
            raise VolumeError(f"volume data must be numeric, got dtype {raw.dtype}")
        if raw.dtype.kind == "f" and not np.all(np.isfinite(raw)):
            bad = np.argwhere(~np.isfinite(raw))[0]
            raise VolumeError(
                f"volume data holds non-finite values (NaN or Inf), first at index (z, y, x) = {tuple(int(v) for v in bad)}"
            )
        if raw.dtype.kind == "f" and raw.dtype.itemsize > 4:
            big = np.abs(raw).max()
            if big > np.finfo(np.float32).max:
                raise VolumeError(f"volume values up to {big:g} do not fit in float32")
        data = np.ascontiguousarray(raw, dtype=np.float32)
        data.setflags(write=False)
        if affine is not None:
            spacing, origin, direction = _split_affine(affine, self.spacing, self.origin, self.direction)
        else:
            spacing = _as_vector3(self.spacing, "spacing")
            if np.any(spacing <= 0):
                raise VolumeError(f"spacing must be positive along x, y, z, got {spacing.tolist()}")
            origin = _as_vector3(self.origin, "origin")
            direction = _checked_direction(self.direction)
        if self.default_window is not None:
            lw = tuple(float(v) for v in self.default_window)
            if len(lw) != 2 or not lw[1] > 0:
                raise VolumeError(f"default_window must be (level, width) with width > 0, got {self.default_window}")
            object.__setattr__(self, "default_window", lw)
        direction = direction.copy()
        direction.setflags(write=False)
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "spacing", tuple(float(v) for v in spacing))
        object.__setattr__(self, "origin", tuple(float(v) for v in origin))
        object.__setattr__(self, "direction", direction)
        object.__setattr__(self, "uid", next(_ids))
        if self.source is not None:
            if not isinstance(self.source, Mapping):
                raise VolumeError(f"source must be a mapping of DICOM keywords to values, got {type(self.source).__name__}")
            object.__setattr__(self, "source", SourceAttributes(self.source))

    # ------------------------------------------------------------------ geometry
    @property
    def shape(self) -> tuple:
        """Array shape ``(nz, ny, nx)``."""
        return self.data.shape

    @property
    def dims(self) -> tuple:
        """Dimensions in (x, y, z) order."""
        nz, ny, nx = self.data.shape
        return (nx, ny, nz)

    @property
    def value_range(self) -> tuple:
        """``(min, max)`` of the data."""
        return (float(self.data.min()), float(self.data.max()))

    @property
    def skewed(self) -> bool:
        """True when the i, j, k axes are not at right angles in world space (the
        direction's columns are not orthonormal, to ``ORTHOGONAL_TOLERANCE``)."""
        gram = self.direction.T @ self.direction
        return bool(np.abs(gram - np.eye(3)).max() > ORTHOGONAL_TOLERANCE)

    @property
    def axis_angles(self) -> tuple:
        """Angles in degrees between the index axes' world directions: (between j and
        k, between i and k, between i and j), the crystallographic (alpha, beta, gamma);
        90 each on an orthogonal grid."""
        d = self.direction
        pairs = ((1, 2), (0, 2), (0, 1))
        return tuple(float(np.degrees(np.arccos(np.clip(d[:, a] @ d[:, b], -1.0, 1.0)))) for a, b in pairs)

    def index_to_world_matrix(self) -> np.ndarray:
        """4x4 matrix mapping homogeneous (i, j, k, 1) to world (x, y, z, 1) (a new array).

        Its linear part is ``direction @ diag(spacing)``: any non-singular matrix (a
        skewed grid's included); shading maps gradients to world through its inverse
        transpose."""
        m = self.__dict__.get("_index_to_world")
        if m is None:  # the geometry is frozen: computed once (a frozen dataclass may cache in __dict__)
            m = np.eye(4)
            m[:3, :3] = self.direction @ np.diag(self.spacing)
            m[:3, 3] = self.origin
            self.__dict__["_index_to_world"] = m
        return m.copy()

    def world_to_index_matrix(self) -> np.ndarray:
        """4x4 matrix mapping world (x, y, z, 1) to continuous index (i, j, k, 1) (a new array)."""
        m = self.__dict__.get("_world_to_index")
        if m is None:
            m = self.__dict__["_world_to_index"] = np.linalg.inv(self.index_to_world_matrix())
        return m.copy()

    def bounds_corners(self) -> np.ndarray:
        """The 8 world-space corners of the volume's cell box, shape (8, 3)."""
        n = np.array(self.dims, dtype=np.float64)
        lo, hi = -0.5 * np.ones(3), n - 0.5
        corners = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
        m = self.index_to_world_matrix()
        return corners @ m[:3, :3].T + m[:3, 3]

    @property
    def center(self) -> np.ndarray:
        """World position of the volume's centre, shape (3,)."""
        return self.bounds_corners().mean(axis=0)

    @property
    def diagonal(self) -> float:
        """Length of the cell box's diagonal in world units."""
        c = self.bounds_corners()
        return float(np.linalg.norm(c[7] - c[0]))

    def __repr__(self) -> str:
        skew = f", skewed (axis angles {tuple(round(a, 4) for a in self.axis_angles)})" if self.skewed else ""
        return (
            f"Volume(dims={self.dims}, spacing={self.spacing}{skew}, range={self.value_range}, "
            f"units={self.units!r}, modality={self.modality!r})"
        )
