"""The bundled sample volumes (``sample_data/`` in the repository).

Every loader goes through :func:`volrend.registry.load_volume`, i.e. through the reader
plugins registered as entry points; this module imports no plugin.  The folder is found
next to the installed ``volrend`` package (the repository is installed editable), or
where the ``VOLREND_SAMPLE_DATA`` environment variable points.

========================  =================================================================
``load_ct_head()``        head CT, 256 x 256 x 108, 0.957 x 0.957 x 1.5 mm, HU (VTI)
``load_ct_head_dicom()``  the same CT as a 108-file RLE Lossless DICOM series
``load_mr_head()``        MR head, 128 x 128 x 84, 8-bit magnitude, spacing taken as 1 mm
``load_electron_density()``  1jzv CCP4 electron-density map, 76 x 96 x 70, ~0.55 Å
========================  =================================================================

Sources and licences: ``sample_data/README.md``.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from .errors import ReaderError

MR_HEAD_DIMS = (128, 128, 84)
MR_HEAD_SPACING = (1.0, 1.0, 1.0)


def sample_data_dir() -> Path:
    """The folder holding the sample data.

    Returns
    -------
    Path
        ``$VOLREND_SAMPLE_DATA`` if set, else ``sample_data/`` beside the ``volrend``
        package folder.

    Raises
    ------
    ReaderError
        If the folder does not exist (e.g. a non-editable install without the data).
    """
    env = os.environ.get("VOLREND_SAMPLE_DATA")
    folder = Path(env) if env else Path(__file__).resolve().parent.parent / "sample_data"
    if not folder.is_dir():
        raise ReaderError(f"sample data folder {folder} not found; set VOLREND_SAMPLE_DATA to the repository's "
                          "sample_data/ folder")
    return folder


def sample_path(name: str) -> Path:
    """Path of the sample file or folder ``name`` (e.g. ``"ct_head.vti"``); must exist."""
    path = sample_data_dir() / name
    if not path.exists():
        raise ReaderError(f"sample data {path} not found")
    return path


def _load(name: str, **options):
    from .registry import load_volume

    volume, _ = load_volume(sample_path(name), **options)
    return volume


def load_ct_head():
    """The head CT ("ProMED CT 0051") from ``ct_head.vti``.

    Returns
    -------
    Volume
        shape (108, 256, 256) (z, y, x); spacing (0.957, 0.957, 1.5) mm; direction
        diag(-1, -1, 1) (patient LPS); values in HU, -1024..2986; modality CT.
    """
    return _load("ct_head.vti")


def load_ct_head_dicom(strict: bool = True):
    """The same head CT read from its DICOM series ``ct_head_dicom/`` (RLE Lossless).

    Parameters
    ----------
    strict : bool
        Passed to the DICOM reader (the series is regular, so strict reading succeeds).

    Returns
    -------
    Volume
        Same values and geometry as :func:`load_ct_head`, plus the series description
        and the default window (level 40, width 400 HU).
    """
    return _load("ct_head_dicom", strict=strict)


def load_mr_head():
    """The MR head (UNC MRbrain, downsampled), from ``mr_head_128x128x84_u8.raw.gz``.

    Returns
    -------
    Volume
        shape (84, 128, 128) (z, y, x); values 0..255 (8-bit magnitude, no physical
        unit); spacing (1, 1, 1) mm: the source does not state it and says it is about
        isotropic; modality MR.
    """
    vol = _load("mr_head_128x128x84_u8.raw.gz", dims=MR_HEAD_DIMS, dtype="uint8", spacing=MR_HEAD_SPACING)
    return dataclasses.replace(vol, modality="MR", description="MR head (UNC MRbrain, downsampled), 8-bit")


def load_electron_density():
    """The 1jzv X-ray electron-density map ("Map from fft"), from ``1jzv.ccp4.gz``.

    Returns
    -------
    Volume
        shape (70, 96, 76) (z, y, x) after honouring MAPC/MAPR/MAPS; spacing about
        (0.545, 0.545, 0.560) Å; origin from NSTART; units e/Å^3 (the map's own
        scale: mean ~0, rms ~0.40); modality EM.
    """
    return _load("1jzv.ccp4.gz")
