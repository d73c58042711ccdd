"""Readers for the formats VTK reads natively: VTI, MetaImage, NRRD, NIfTI.

Geometry is kept: spacing, origin and (where the format has one) the direction
matrix.  NIfTI uses the qform/sform through ``vtkNIFTIImageReader``'s matrices;
MetaImage and NRRD orientations are honoured by their readers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from volrend.errors import ReaderError, VolumeError
from volrend.registry import ReaderSpec
from volrend.volume import Volume


def image_data_to_volume(image, name: str = "") -> Volume:
    """Convert a ``vtkImageData`` (active point scalars, one component) to a Volume."""
    from vtkmodules.util.numpy_support import vtk_to_numpy

    scalars = image.GetPointData().GetScalars()
    if scalars is None:
        raise VolumeError("image has no point scalars")
    if scalars.GetNumberOfComponents() != 1:
        raise VolumeError(f"image scalars have {scalars.GetNumberOfComponents()} components; volrend renders scalar volumes")
    nx, ny, nz = image.GetDimensions()
    data = vtk_to_numpy(scalars).reshape(nz, ny, nx)
    direction = np.array([[image.GetDirectionMatrix().GetElement(r, c) for c in range(3)] for r in range(3)])
    extent = image.GetExtent()
    ijk0 = np.array(extent[0::2], dtype=np.float64)
    spacing = np.array(image.GetSpacing())
    origin = np.array(image.GetOrigin()) + direction @ (spacing * ijk0)
    meta = {}
    fd = image.GetFieldData()
    for key in ("units", "modality"):
        arr = fd.GetAbstractArray(key) if fd is not None else None
        if arr is not None and arr.GetNumberOfValues() > 0:
            meta[key] = str(arr.GetValue(0))
    return Volume(data.copy(), spacing=tuple(spacing), origin=tuple(origin), direction=direction, name=name, **meta)


def _nifti_direction(reader):
    mat = reader.GetSFormMatrix() or reader.GetQFormMatrix()
    if mat is None:
        return None
    m = np.array([[mat.GetElement(r, c) for c in range(4)] for r in range(4)])
    return m


def load_vtk(path: Path) -> Volume:
    """Read ``.vti``, ``.mha``/``.mhd``, ``.nrrd``/``.nhdr`` or ``.nii``/``.nii.gz``."""
    import vtk

    name = path.name.lower()
    if name.endswith(".vti"):
        reader = vtk.vtkXMLImageDataReader()
    elif name.endswith((".mha", ".mhd")):
        reader = vtk.vtkMetaImageReader()
    elif name.endswith((".nrrd", ".nhdr")):
        reader = vtk.vtkNrrdReader()
    elif name.endswith((".nii", ".nii.gz")):
        reader = vtk.vtkNIFTIImageReader()
    else:
        raise ReaderError(f"{path}: not a VTK-readable image extension")
    if hasattr(reader, "CanReadFile") and not name.endswith(".vti") and not reader.CanReadFile(str(path)):
        raise ReaderError(f"{path}: {reader.GetClassName()} cannot read this file")
    reader.SetFileName(str(path))
    errors = vtk.vtkStringOutputWindow() if hasattr(vtk, "vtkStringOutputWindow") else None
    if errors is not None:
        previous = vtk.vtkOutputWindow.GetInstance()
        vtk.vtkOutputWindow.SetInstance(errors)
    try:
        reader.Update()
    finally:
        if errors is not None:
            vtk.vtkOutputWindow.SetInstance(previous)
    image = reader.GetOutput()
    if image is None or image.GetNumberOfPoints() == 0:
        detail = errors.GetOutput().strip().splitlines()[-1:] if errors is not None else []
        raise ReaderError(f"{path}: could not be read as an image{(' (' + detail[0] + ')') if detail else ''}")
    try:
        vol = image_data_to_volume(image, name=path.name)
    except VolumeError as exc:
        raise ReaderError(f"{path}: {exc}") from exc
    if name.endswith((".nii", ".nii.gz")):
        m = _nifti_direction(reader)
        if m is not None:
            # NIfTI matrices map (i, j, k) to RAS; volrend's world is LPS like DICOM.
            ras_to_lps = np.diag([-1.0, -1.0, 1.0])
            lin = ras_to_lps @ m[:3, :3]
            spacing = np.linalg.norm(lin, axis=0)
            direction = lin / spacing
            vol = Volume(vol.data, spacing=tuple(spacing), origin=tuple(ras_to_lps @ m[:3, 3]),
                         direction=direction, name=path.name)
    return vol


READER = ReaderSpec(name="vtk", load=load_vtk,
                    patterns=("*.vti", "*.mha", "*.mhd", "*.nrrd", "*.nhdr", "*.nii", "*.nii.gz"),
                    description="VTK readers: VTI, MetaImage, NRRD, NIfTI")
