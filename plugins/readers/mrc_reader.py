"""Reader for CCP4/MRC maps (electron density, cryo-EM), through ``mrcfile``.

The header's axis order and cell are honoured:

* ``MAPC``, ``MAPR``, ``MAPS`` say which world axis (1 = X, 2 = Y, 3 = Z) the file's
  columns, rows and sections run along; the array is transposed to volrend's
  (z, y, x) order.
* The voxel size along X, Y, Z is ``cell length / sampling`` (``CELLA / MX, MY, MZ``),
  in Å.
* The origin is the header's ``ORIGIN`` (MRC2014, Å) when it is non-zero, else
  ``NSTART * voxel size`` with the column/row/section starts ``NCSTART, NRSTART,
  NSSTART`` mapped to X, Y, Z through ``MAPC/MAPR/MAPS``.
* A non-orthogonal cell (``ALPHA, BETA, GAMMA`` not all 90°: monoclinic, triclinic)
  gives a skewed grid: the index → world affine's columns are the cell's a, b, c
  vectors divided by ``MX, MY, MZ``, in the standard crystallographic orthogonalisation
  (a along X, b in the XY plane, c completing the right-handed cell; as ChimeraX and
  the PDB place them), and the origin is ``NSTART`` through that affine.

Gzip-compressed maps (``.map.gz``, ``.ccp4.gz``, ``.mrc.gz``) are read directly.
Values keep the map's own scale; units are reported as ``e/Å^3`` (CCP4 maps carry no
unit field; FFT maps are often on an arbitrary, σ-like scale) and modality ``EM``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from volrend.errors import ReaderError, VolumeError
from volrend.registry import ReaderSpec
from volrend.volume import Volume

UNITS = "e/Å^3"


def sniff(path) -> bool:
    """True when bytes 208-211 hold the ``MAP `` marker of an uncompressed CCP4/MRC file."""
    path = Path(path)
    if not path.is_file():
        return False
    with open(path, "rb") as fh:
        head = fh.read(212)
    return len(head) == 212 and head[208:211] == b"MAP"


def load_mrc(path: Path) -> Volume:
    """Read a CCP4/MRC map into a Volume (see module docstring).

    Parameters
    ----------
    path : Path
        ``.map``, ``.ccp4``, ``.mrc`` (optionally ``.gz``/``.bz2``).

    Returns
    -------
    Volume
        ``data`` shape (nz, ny, nx) in cell axis order (X, Y, Z = a, b, c); geometry in
        Å (identity direction for an orthogonal cell, the cell's affine for another);
        units ``e/Å^3``; modality ``EM``; the map's first label as ``description``.

    Raises
    ------
    ReaderError
        Unreadable file, a bad axis permutation, cell angles that form no cell, a
        complex or non-3-D map.
    """
    import mrcfile

    path = Path(path)
    try:
        with mrcfile.open(path, mode="r", permissive=True) as mrc:
            if mrc.data is None:
                raise ReaderError(f"{path}: CCP4/MRC header could not be read (not a map, or truncated)")
            header = mrc.header
            data = np.asarray(mrc.data)
            labels = [lab.decode("ascii", "replace").strip() if isinstance(lab, bytes) else str(lab).strip()
                      for lab in header.label[: int(header.nlabl)]]
    except ReaderError:
        raise
    except (OSError, ValueError, EOFError) as exc:
        raise ReaderError(f"{path}: not a readable CCP4/MRC map ({exc})") from exc
    if data.dtype.kind == "c":
        raise ReaderError(f"{path}: complex-valued map (mode {int(header.mode)}); volrend renders real scalar maps")
    if data.ndim != 3:
        raise ReaderError(f"{path}: the map is {data.ndim}-D (shape {data.shape}); a 3-D volume is required")
    axes = (int(header.mapc), int(header.mapr), int(header.maps))  # world axis of columns, rows, sections
    if sorted(axes) != [1, 2, 3]:
        raise ReaderError(f"{path}: MAPC/MAPR/MAPS = {axes} is not a permutation of 1, 2, 3")
    angles = np.array([float(header.cellb.alpha), float(header.cellb.beta), float(header.cellb.gamma)])
    orthogonal = np.allclose(angles, 90.0, atol=1e-3) or np.allclose(angles, 0.0)
    # mrcfile's data is (sections, rows, columns); data axis a runs along world axis world_of[a].
    world_of = {0: axes[2], 1: axes[1], 2: axes[0]}
    axis_for = {w: a for a, w in world_of.items()}
    volume_data = np.transpose(data, (axis_for[3], axis_for[2], axis_for[1]))
    n_file = (int(header.nx), int(header.ny), int(header.nz))  # columns, rows, sections
    n_world = np.zeros(3)
    start_world = np.zeros(3)
    starts = (int(header.nxstart), int(header.nystart), int(header.nzstart))
    for file_axis, world in enumerate(axes):
        n_world[world - 1] = n_file[file_axis]
        start_world[world - 1] = starts[file_axis]
    cell = np.array([float(header.cella.x), float(header.cella.y), float(header.cella.z)])
    sampling = np.array([int(header.mx), int(header.my), int(header.mz)], dtype=np.float64)
    if np.all(cell > 0) and np.all(sampling > 0):
        spacing = cell / sampling
    else:
        spacing = np.ones(3)
    header_origin = np.array([float(header.origin.x), float(header.origin.y), float(header.origin.z)])
    if orthogonal:
        origin = header_origin if np.any(header_origin != 0) else start_world * spacing
        geometry = {"spacing": tuple(spacing), "origin": tuple(origin)}
    else:
        if not (np.all(cell > 0) and np.all(sampling > 0)):
            raise ReaderError(f"{path}: a non-orthogonal cell (angles {angles.tolist()} degrees) needs positive cell "
                              f"lengths and sampling, got CELLA {cell.tolist()}, MX/MY/MZ {sampling.tolist()}")
        try:
            vectors = cell_vectors(cell, angles)
        except ReaderError as exc:
            raise ReaderError(f"{path}: {exc}") from exc
        affine = np.eye(4)
        affine[:3, :3] = vectors / sampling  # column X: a / MX, ...
        affine[:3, 3] = header_origin if np.any(header_origin != 0) else affine[:3, :3] @ start_world
        geometry = {"affine": affine}
    try:
        return Volume(np.ascontiguousarray(volume_data), units=UNITS, modality="EM", name=path.name,
                      description=labels[0] if labels else "", **geometry)
    except VolumeError as exc:
        raise ReaderError(f"{path}: {exc}") from exc


def cell_vectors(lengths, angles) -> np.ndarray:
    """The unit cell's a, b, c vectors as the columns of a 3x3 matrix, Å.

    Parameters
    ----------
    lengths : (3,) float
        a, b, c (Å).
    angles : (3,) float
        alpha (between b and c), beta (between a and c), gamma (between a and b), degrees.

    Returns
    -------
    (3, 3) float64
        The standard orthogonalisation: a along X, b in the XY plane, c with a positive
        Z component.

    Raises
    ------
    ReaderError
        If the angles cannot form a cell (the c vector would have no real Z component).
    """
    a, b, c = (float(v) for v in lengths)
    cos_a, cos_b, cos_g = np.cos(np.radians(np.asarray(angles, dtype=np.float64)))
    sin_g = float(np.sin(np.radians(float(angles[2]))))
    cy = (cos_a - cos_b * cos_g) / sin_g if sin_g > 0 else np.nan
    cz2 = 1.0 - cos_b * cos_b - cy * cy
    if not cz2 > 1e-9:
        raise ReaderError(f"cell angles {np.asarray(angles, dtype=float).tolist()} degrees do not form a cell")
    return np.array([[a, b * cos_g, c * cos_b],
                     [0.0, b * sin_g, c * cy],
                     [0.0, 0.0, c * np.sqrt(cz2)]])


READER = ReaderSpec(
    name="mrc",
    load=load_mrc,
    patterns=("*.mrc", "*.map", "*.ccp4", "*.mrc.gz", "*.map.gz", "*.ccp4.gz", "*.mrc.bz2", "*.map.bz2",
              "*.ccp4.bz2"),
    sniff=sniff,
    description="CCP4/MRC electron-density or cryo-EM map (mrcfile), axis order and cell (skewed too) honoured",
)
