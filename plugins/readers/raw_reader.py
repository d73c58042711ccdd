"""Reader for headerless raw volumes (``.raw``, ``.raw.gz``), described by options.

The file holds ``X * Y * Z`` samples, x fastest, then y, then z (the order of a C
array indexed ``[z, y, x]``), with no header.  The options say how to read it:

``dims``
    ``(X, Y, Z)`` sample counts (CLI ``--dims X,Y,Z``); required.
``dtype``
    A NumPy dtype string, with byte order where it matters (``uint8``, ``int16``,
    ``<i2``, ``>u2``, ``float32``); required.  Without a byte-order prefix the
    machine's order is used, as NumPy does.
``spacing``
    ``(x, y, z)`` voxel size (CLI ``--spacing``); default ``(1, 1, 1)``.

A ``.gz`` file is decompressed on the fly, bounded: decompression stops one byte past
what the dims and dtype need.  The (uncompressed) size must match the dims and dtype
exactly, and fit in the memory budget; a mismatch is an error that says both sizes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from volrend.errors import ReaderError, VolumeError
from volrend.registry import ReaderSpec
from volrend.volume import Volume

from .limits import file_size, inflate, require_file_holds, require_memory, require_regular_file


def load_raw(path: Path, dims=None, dtype=None, spacing=None) -> Volume:
    """Read a raw volume.

    Parameters
    ----------
    path : Path
        ``.raw`` or gzip-compressed ``.raw.gz``.
    dims : 3 ints
        Number of samples along x, y, z.
    dtype : str
        NumPy dtype of the samples (``"<i2"``, ``"uint8"``, ``"float32"`` ...).
    spacing : 3 floats, optional
        Voxel size along x, y, z; default 1.

    Returns
    -------
    Volume
        ``data`` shape (Z, Y, X); identity direction, zero origin, no units.

    Raises
    ------
    ReaderError
        Missing ``dims``/``dtype``, an unknown dtype, or a file size that does not
        match them.
    """
    path = Path(path)
    if dims is None or dtype is None:
        missing = " and ".join(n for n, v in (("--dims X,Y,Z", dims), ("--dtype", dtype)) if v is None)
        raise ReaderError(f"{path}: a raw file has no header; give {missing} (and --spacing X,Y,Z)")
    try:
        dims = tuple(int(v) for v in dims)
    except (TypeError, ValueError):
        raise ReaderError(f"{path}: dims must be three integers X, Y, Z, got {dims!r}") from None
    if len(dims) != 3 or any(v < 1 for v in dims):
        raise ReaderError(f"{path}: dims must be three positive integers X, Y, Z, got {dims!r}")
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise ReaderError(f"{path}: unknown dtype {dtype!r} (use e.g. uint8, int16, <i2, >u2, float32)") from None
    if dt.kind not in "iuf" or dt.itemsize > 8:
        raise ReaderError(f"{path}: dtype {dtype!r} is not an integer or float type")
    if spacing is None:
        spacing = (1.0, 1.0, 1.0)
    nx, ny, nz = dims
    expected = nx * ny * nz * dt.itemsize
    what = f"dims {nx}x{ny}x{nz} of {dt.name} ({dt.itemsize} bytes)"
    require_regular_file(path)
    gz = path.name.lower().endswith(".gz")
    size = file_size(path)
    if not gz and size != expected:
        raise ReaderError(f"{path}: holds {size} bytes, but {what} need {expected}")
    require_file_holds(path, what, expected, size, codec="gzip" if gz else "")
    require_memory(path, what, expected)
    try:
        with open(path, "rb") as fh:
            buf = inflate(fh, "gzip", expected, path, what) if gz else fh.read()
    except OSError as exc:
        raise ReaderError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    if len(buf) != expected:  # the file changed while it was read
        raise ReaderError(f"{path}: holds {len(buf)} bytes, but {what} need {expected}")
    data = np.frombuffer(buf, dtype=dt).reshape(nz, ny, nx)
    try:
        return Volume(data, spacing=tuple(spacing), name=path.name)
    except VolumeError as exc:
        raise ReaderError(f"{path}: {exc}") from exc


READER = ReaderSpec(
    name="raw",
    load=load_raw,
    patterns=("*.raw", "*.raw.gz"),
    options=("dims", "dtype", "spacing"),
    description="headerless raw samples, x fastest (needs --dims X,Y,Z --dtype; --spacing optional)",
)
