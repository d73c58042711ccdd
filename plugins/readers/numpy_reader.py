"""Reader for NumPy ``.npy`` and ``.npz`` volumes.

A ``.npy`` holds the (z, y, x) array only (unit spacing).  A ``.npz`` holds ``data``
(or a single array) plus optional ``spacing`` (x, y, z), ``origin``, ``direction``
(3x3), ``units`` and ``modality``.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from volrend.errors import ReaderError, VolumeError
from volrend.registry import ReaderSpec
from volrend.volume import Volume

_GEOMETRY_KEYS = ("spacing", "origin", "direction", "units", "modality", "default_window")


def load_numpy(path: Path) -> Volume:
    """Read a ``.npy`` or ``.npz`` file into a Volume (see module docstring)."""
    try:
        loaded = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ReaderError(f"{path}: not a readable NumPy file ({exc})") from exc
    kwargs = {"name": path.name}
    if isinstance(loaded, np.ndarray):
        data = loaded
    else:
        with loaded:
            keys = list(loaded.keys())
            arrays = [k for k in keys if k not in _GEOMETRY_KEYS]
            if "data" in keys:
                data = loaded["data"]
            elif len(arrays) == 1:
                data = loaded[arrays[0]]
            else:
                raise ReaderError(f"{path}: .npz must hold an array named 'data' (found {', '.join(keys) or 'nothing'})")
            for key in _GEOMETRY_KEYS:
                if key in keys:
                    value = loaded[key]
                    kwargs[key] = str(value) if value.dtype.kind in "US" else value
    try:
        return Volume(data, **kwargs)
    except VolumeError as exc:
        raise ReaderError(f"{path}: {exc}") from exc


READER = ReaderSpec(name="numpy", load=load_numpy, patterns=("*.npy", "*.npz"),
                    description="NumPy array (.npy) or archive with geometry (.npz)")
