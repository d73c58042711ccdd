"""The bundled sample volumes (``sample_data/`` in the repository).

Every loader goes through :func:`volrend.registry.load_volume`, i.e. through the reader
plugins registered as entry points; this module imports no plugin.  The files are
installed with volrend as the data-only package ``volrend_sample_data`` (the
repository's ``sample_data/`` folder), found with :mod:`importlib.resources`, so they
are there after a plain ``pip install`` as well as in an editable checkout; the
``VOLREND_SAMPLE_DATA`` environment variable points elsewhere.

From a shell, ``python -m volrend.data NAME`` prints a sample's path (``ct_head.vti``,
``ct-head``, ``ct-head-dicom``, ``electron-density`` ...), so that::

    volrend render "$(python -m volrend.data ct-head)" -o head.png

renders the bundled CT wherever volrend is installed; ``python -m volrend.data`` alone
lists them.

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


#: Short names of the samples (``python -m volrend.data ct-head``) and their files.
SAMPLES = {
    "ct-head": "ct_head.vti",
    "ct-head-dicom": "ct_head_dicom",
    "mr-head": "mr_head_128x128x84_u8.raw.gz",
    "electron-density": "1jzv.ccp4.gz",
}


def _installed_folder() -> Path | None:
    """The folder of the installed ``volrend_sample_data`` package, or None."""
    from importlib import resources

    try:
        root = resources.files("volrend_sample_data")
    except ModuleNotFoundError:
        return None
    try:
        folder = Path(str(root))
    except TypeError:
        return None
    return folder if (folder / "ct_head.vti").is_file() else None


def sample_data_dir() -> Path:
    """The folder holding the sample data.

    Returns
    -------
    Path
        ``$VOLREND_SAMPLE_DATA`` if set, else the installed ``volrend_sample_data``
        package's folder (the repository's ``sample_data/`` in an editable install).

    Raises
    ------
    ReaderError
        If the folder does not exist (an install without the data, or a wrong
        ``VOLREND_SAMPLE_DATA``).
    """
    env = os.environ.get("VOLREND_SAMPLE_DATA")
    if env:
        folder = Path(env)
        if not folder.is_dir():
            raise ReaderError(f"sample data folder {folder} (VOLREND_SAMPLE_DATA) not found; point it at a folder "
                              "holding ct_head.vti ..., or unset it to use the installed samples")
        return folder
    folder = _installed_folder()
    if folder is None:
        raise ReaderError("the sample data package volrend_sample_data is not installed with this volrend; "
                          "reinstall volrend (pip install volrend) or set VOLREND_SAMPLE_DATA to a sample_data/ folder")
    return folder


def sample_path(name: str) -> Path:
    """Path of the sample file or folder ``name`` (``"ct_head.vti"``, or a short name of :data:`SAMPLES`).

    Raises
    ------
    ReaderError
        If it does not exist (the message lists the short names).
    """
    path = sample_data_dir() / SAMPLES.get(name, name)
    if not path.exists():
        raise ReaderError(f"sample data {path} not found; samples: {', '.join(SAMPLES)}")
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


def main(argv=None) -> int:
    """``python -m volrend.data [NAME]``: print a sample's path, or list them all."""
    import sys

    args = sys.argv[1:] if argv is None else list(argv)
    try:
        if not args:
            for short, file in SAMPLES.items():
                print(f"{short:18s} {sample_data_dir() / file}")
            return 0
        if len(args) != 1:
            print("usage: python -m volrend.data [NAME]", file=sys.stderr)
            return 2
        print(sample_path(args[0]))
    except ReaderError as exc:
        print(f"volrend: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
