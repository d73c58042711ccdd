"""Reader for NumPy ``.npy`` and ``.npz`` volumes.

A ``.npy`` holds the (z, y, x) array only (unit spacing).  A ``.npz`` holds ``data``
(or a single array) plus optional ``spacing`` (x, y, z), ``origin``, ``direction``
(3x3), ``units`` and ``modality``.

Before NumPy allocates anything, each array's header (shape and dtype) is read and
checked against the bytes the file (or the zip member) holds and against the memory
budget (:mod:`.limits`); a ``.npz`` member's declared size is checked against what
deflate can expand its compressed bytes to, and ``zipfile`` stops at that size.
"""

from __future__ import annotations

import struct
import tokenize
import zipfile
import zlib
from pathlib import Path

import numpy as np

from volrend.errors import ReaderError, VolumeError
from volrend.registry import ReaderSpec
from volrend.volume import Volume

from .limits import file_size, require_file_holds, require_memory, require_regular_file, voxel_count

_GEOMETRY_KEYS = ("spacing", "origin", "direction", "units", "modality", "default_window")
_GEOMETRY_BYTES = 1 << 16  # a geometry array (spacing, direction, ...) is a few numbers
_FILE_ERRORS = (OSError, ValueError, EOFError, SyntaxError, TypeError, KeyError, IndexError, zipfile.BadZipFile,
                zlib.error, NotImplementedError, tokenize.TokenError, struct.error, UnicodeError)
"""What NumPy's and zipfile's parsers raise on a corrupt file (a bad header, a bad zip member, bad deflate;
``NotImplementedError`` is zipfile's answer to a compression method it has no decoder for)."""


def _array_header(fh, label):
    """``(shape, dtype, header bytes)`` of the ``.npy`` stream ``fh``, read without reading the data."""
    from numpy.lib import format as npy_format

    try:
        version = npy_format.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = npy_format.read_array_header_1_0(fh)
        else:
            shape, _, dtype = npy_format.read_array_header_2_0(fh)
    except _FILE_ERRORS as exc:
        raise ReaderError(f"{label}: not a readable NumPy file (its array header: {exc})") from None
    if dtype.hasobject:
        raise ReaderError(f"{label}: the array holds Python objects (dtype {dtype}); volrend reads numbers only")
    return tuple(shape), dtype, fh.tell()


def _check_npy(path: Path):
    """Refuse a ``.npy`` whose header promises more than the file holds or memory allows."""
    with open(path, "rb") as fh:
        shape, dtype, header = _array_header(fh, path)
    what = f"shape {list(shape)} of {dtype}"
    need = voxel_count(path, "shape", shape or (1,)) * dtype.itemsize
    require_file_holds(path, what, need, file_size(path) - header)
    require_memory(path, what, need)


def _check_npz(path: Path):
    """Refuse a ``.npz`` member whose header promises more than the member holds, deflate can give, or memory
    allows (the members volrend reads: ``data`` or the single array, and the geometry keys)."""
    try:
        archive = zipfile.ZipFile(path)
    except _FILE_ERRORS as exc:
        raise ReaderError(f"{path}: not a readable NumPy file ({exc})") from None
    with archive:
        members = {info.filename[:-4]: info for info in archive.infolist() if info.filename.endswith(".npy")}
        total = 0
        for key, info in members.items():
            label = f"{path} (array {key!r})"
            codec = "zip" if info.compress_type == zipfile.ZIP_DEFLATED else (
                "" if info.compress_type == zipfile.ZIP_STORED else "other")
            what = f"its declared size of {info.file_size} bytes"
            require_file_holds(label, what, info.file_size, info.compress_size, codec=codec)
            if key in _GEOMETRY_KEYS and info.file_size > _GEOMETRY_BYTES:
                raise ReaderError(f"{label}: {info.file_size} bytes, too large for a geometry array")
            try:
                with archive.open(info) as fh:
                    shape, dtype, header = _array_header(fh, label)
            except ReaderError:
                raise
            except _FILE_ERRORS as exc:
                raise ReaderError(f"{label}: cannot be read ({exc})") from None
            need = voxel_count(label, "shape", shape or (1,)) * dtype.itemsize
            what = f"shape {list(shape)} of {dtype}"
            require_file_holds(label, what, need, info.file_size - header)
            total += need
        require_memory(path, "its arrays", total)


def load_numpy(path: Path) -> Volume:
    """Read a ``.npy`` or ``.npz`` file into a Volume (see module docstring).

    Parameters
    ----------
    path : Path

    Returns
    -------
    Volume
        ``data`` the stored (z, y, x) array.

    Raises
    ------
    ReaderError
        Not a NumPy file; a shape the file or memory cannot hold; object arrays; a
        ``.npz`` without ``data``; invalid geometry.
    """
    require_regular_file(path)
    try:
        with open(path, "rb") as fh:
            is_zip = fh.read(4) == b"PK\x03\x04"
    except OSError as exc:
        raise ReaderError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if is_zip:
        _check_npz(path)
    else:
        _check_npy(path)
    try:
        loaded = np.load(path, allow_pickle=False)
    except _FILE_ERRORS as exc:
        raise ReaderError(f"{path}: not a readable NumPy file ({exc})") from exc
    kwargs = {"name": path.name}
    if isinstance(loaded, np.ndarray):
        data = loaded
    else:
        with loaded:
            keys = list(loaded.keys())
            arrays = [k for k in keys if k not in _GEOMETRY_KEYS]
            try:
                data = loaded["data"] if "data" in keys else loaded[arrays[0]] if len(arrays) == 1 else None
            except _FILE_ERRORS as exc:
                raise ReaderError(f"{path}: array {'data' if 'data' in keys else arrays[0]!r} cannot be read "
                                  f"({exc})") from None
            if data is None:
                raise ReaderError(f"{path}: .npz must hold an array named 'data' (found {', '.join(keys) or 'nothing'})")
            for key in _GEOMETRY_KEYS:
                if key in keys:
                    try:
                        value = loaded[key]
                    except _FILE_ERRORS as exc:
                        raise ReaderError(f"{path}: array {key!r} cannot be read ({exc})") from None
                    kwargs[key] = str(value) if value.dtype.kind in "US" else value
    try:
        return Volume(data, **kwargs)
    except VolumeError as exc:
        raise ReaderError(f"{path}: {exc}") from exc


READER = ReaderSpec(name="numpy", load=load_numpy, patterns=("*.npy", "*.npz"),
                    description="NumPy array (.npy) or archive with geometry (.npz)")
