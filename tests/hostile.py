"""Builders of tiny valid volume files, and a driver that runs many CLI cases in one subprocess.

The hostile-input tests (``test_readers_hostile.py``) start from these files and break
them: a header that promises more than the data, compressed data that expands too far,
a garbage value.  Each builder writes into ``folder`` and returns the path.
"""

from __future__ import annotations

import gzip
import json
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np

CUBE = np.arange(2 * 3 * 4, dtype=np.int16).reshape(2, 3, 4) * 7  # (z, y, x): 4 x 3 x 2 voxels


def metaimage(folder, name="v.mha", data=CUBE, header_extra="", dims=None, payload=None, compressed=False):
    """A MetaImage with the data after the header; ``payload`` replaces the data bytes, ``dims`` the DimSize."""
    raw = np.ascontiguousarray(data, dtype="<i2").tobytes()
    body = payload if payload is not None else (zlib.compress(raw) if compressed else raw)
    nz, ny, nx = data.shape
    dims = dims or f"{nx} {ny} {nz}"
    size = f"CompressedDataSize = {len(body)}\n" if compressed else ""
    head = ("ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\n"
            f"CompressedData = {compressed}\n{size}ElementSpacing = 1 1 1\nOffset = 0 0 0\nDimSize = {dims}\n"
            f"{header_extra}ElementType = MET_SHORT\nElementDataFile = LOCAL\n")
    path = Path(folder) / name
    path.write_bytes(head.encode() + body)
    return path


def nrrd(folder, name="v.nrrd", data=CUBE, encoding="raw", sizes=None, payload=None, extra=""):
    """An attached NRRD (``encoding`` raw, gzip or bzip2); ``payload`` replaces the encoded data."""
    import bz2

    raw = np.ascontiguousarray(data, dtype="<i2").tobytes()
    encoded = {"raw": raw, "gzip": gzip.compress(raw), "bzip2": bz2.compress(raw)}[encoding]
    nz, ny, nx = data.shape
    sizes = sizes or f"{nx} {ny} {nz}"
    head = (f"NRRD0004\ntype: short\ndimension: 3\nsizes: {sizes}\nendian: little\nencoding: {encoding}\n"
            f"spacings: 1 1 1\n{extra}\n")
    path = Path(folder) / name
    path.write_bytes(head.encode() + (payload if payload is not None else encoded))
    return path


def nifti(folder, name="v.nii", data=CUBE, **fields):
    """A NIfTI-1 single file (``.nii`` or ``.nii.gz``) written by nibabel, header fields set from ``fields``."""
    import nibabel

    img = nibabel.Nifti1Image(np.ascontiguousarray(np.transpose(data, (2, 1, 0))), np.eye(4))
    for key, value in fields.items():
        img.header[key] = value
    path = Path(folder) / name
    nibabel.save(img, str(path))
    return path


def nifti_patch(path, offset: int, fmt: str, *values):
    """Overwrite header bytes of an uncompressed NIfTI file (``struct`` format, little-endian)."""
    raw = bytearray(Path(path).read_bytes())
    struct.pack_into("<" + fmt, raw, offset, *values)
    Path(path).write_bytes(bytes(raw))
    return path


def vti(folder, name="v.vti", data=CUBE, compressor="zlib", inline=False):
    """A VTK XML ImageData written by VTK itself (appended raw data, or with ``inline``
    base64 inside each DataArray; ``compressor`` zlib or none)."""
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkIOXML import vtkXMLImageDataWriter

    image = vtkImageData()
    nz, ny, nx = data.shape
    image.SetDimensions(nx, ny, nz)
    scalars = numpy_to_vtk(np.ascontiguousarray(data).ravel(), deep=True)
    scalars.SetName("v")
    image.GetPointData().SetScalars(scalars)
    writer = vtkXMLImageDataWriter()
    path = Path(folder) / name
    writer.SetFileName(str(path))
    writer.SetInputData(image)
    if inline:
        writer.SetDataModeToBinary()
    else:
        writer.SetDataModeToAppended()
        writer.EncodeAppendedDataOff()
    if compressor == "zlib":
        writer.SetCompressorTypeToZLib()
    else:
        writer.SetCompressorTypeToNone()
    writer.Write()
    return path


DRIVER = r"""
import contextlib, io, json, os, sys, traceback, warnings
warnings.simplefilter("ignore")
from volrend_app.cli import main
for n, argv in enumerate(json.loads(sys.stdin.read())):
    os.write(2, f"-- case {n}\n".encode())  # what native code prints to fd 2 follows its case
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            rc = main(argv)
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 2
    except BaseException:
        rc, err = "traceback", io.StringIO(err.getvalue() + traceback.format_exc())
    print(json.dumps({"argv": argv, "rc": rc, "err": err.getvalue()}), flush=True)
"""


def run_cli_cases(cases, timeout=240, env=None):
    """Run each ``volrend`` argument list of ``cases`` through the CLI in one subprocess.

    Returns
    -------
    list of dict
        ``{"argv", "rc", "err"}`` per case (``rc`` ``"traceback"`` for an uncaught exception).

    Raises
    ------
    AssertionError
        The subprocess died (a signal: a native crash) or hung past ``timeout`` seconds.
    """
    proc = subprocess.run([sys.executable, "-c", DRIVER], input=json.dumps([list(map(str, c)) for c in cases]),
                          capture_output=True, text=True, timeout=timeout, env=env)
    results = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    assert proc.returncode == 0, (f"the CLI process died with status {proc.returncode} after {len(results)} of "
                                  f"{len(cases)} cases; next: {cases[len(results)] if len(results) < len(cases) else ''}"
                                  f"\n{proc.stderr[-2000:]}")
    return results


def clean_error(result) -> str:
    """The one ``volrend: error:`` line of a case that must fail cleanly (exit 2)."""
    lines = [line for line in result["err"].strip().splitlines() if line.strip()]
    assert result["rc"] == 2 and len(lines) == 1 and lines[0].startswith("volrend: error: "), result
    return lines[0]
