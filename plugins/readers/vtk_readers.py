"""Readers for VTI, MetaImage, NRRD and NIfTI, keeping their geometry.

World coordinates are patient LPS (mm), as for DICOM.

* **VTI** (``vtkXMLImageDataReader``): spacing, origin, extent and direction as stored;
  field-data arrays ``units`` and ``modality`` are kept.
* **MetaImage** (``vtkMetaImageReader``): spacing and ``Offset``; the ``TransformMatrix``
  is taken in ITK's convention (its row *n* is the direction of index axis *n*; ITK
  writes most ``.mha`` files), read from the header here because VTK 9.7 takes the
  matrix transposed.
* **NRRD** (``.nrrd`` attached or ``.nhdr`` detached; raw or gzip encoding) is parsed
  here with NumPy: VTK 9.7's ``vtkNrrdReader`` reads the first axis of a 3-D scalar
  NRRD as vector components and ignores ``space directions``.  ``space directions``,
  ``space origin`` (or ``spacings``) and the ``space`` (RAS/LPS/...) are honoured.
* **NIfTI-1** (``vtkNIFTIImageReader``): the sform when ``sform_code > 0``, else the
  qform, else pixdim only, as the NIfTI standard orders them.  VTK reverses the slice
  order when the matrix is improper (qfac = -1) and returns matrices that map its data
  coordinates to RAS; they are converted to LPS here.  ``scl_slope``/``scl_inter`` are
  applied when set.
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


def _matrix4(mat) -> np.ndarray:
    return np.array([[mat.GetElement(r, c) for c in range(4)] for r in range(4)])


RAS_TO_LPS = np.diag([-1.0, -1.0, 1.0])


def _nifti_geometry(reader, vol: Volume):
    """(spacing, origin, direction) in LPS from the reader's sform/qform, or None."""
    sform, qform = reader.GetSFormMatrix(), reader.GetQFormMatrix()
    mat = sform if sform is not None else qform
    if mat is None:
        return None
    m = _matrix4(mat)
    # world_RAS = M @ (origin + D @ (spacing * ijk)) for VTK's data coordinates.
    lin = RAS_TO_LPS @ m[:3, :3] @ vol.direction @ np.diag(vol.spacing)
    spacing = np.linalg.norm(lin, axis=0)
    direction = lin / spacing
    origin = RAS_TO_LPS @ (m[:3, :3] @ np.asarray(vol.origin) + m[:3, 3])
    return spacing, origin, direction


def _header_fields(text: str, sep: str) -> dict:
    fields = {}
    for line in text.splitlines():
        if line.startswith("#") or sep not in line:
            continue
        key, _, value = line.partition(sep)
        fields[key.strip().lower()] = value.strip()
    return fields


def _metaimage_direction(path: Path):
    """ITK-convention direction (columns = index axes) from a MetaImage header, or None."""
    with open(path, "rb") as fh:
        head = fh.read(65536)
    text = head.split(b"ElementDataFile", 1)[0].decode("latin-1")
    fields = _header_fields(text, "=")
    for key in ("transformmatrix", "rotation", "orientation"):
        if key in fields:
            try:
                vals = np.array([float(v) for v in fields[key].split()])
            except ValueError:
                raise ReaderError(f"{path}: TransformMatrix {fields[key]!r} is not 9 numbers") from None
            if vals.size != 9:
                raise ReaderError(f"{path}: TransformMatrix must have 9 numbers for a 3-D image, got {vals.size}")
            return vals.reshape(3, 3).T
    return None


_NRRD_TYPES = {
    "signed char": "i1", "int8": "i1", "int8_t": "i1", "uchar": "u1", "unsigned char": "u1", "uint8": "u1",
    "uint8_t": "u1", "short": "i2", "short int": "i2", "signed short": "i2", "signed short int": "i2",
    "int16": "i2", "int16_t": "i2", "ushort": "u2", "unsigned short": "u2", "unsigned short int": "u2",
    "uint16": "u2", "uint16_t": "u2", "int": "i4", "signed int": "i4", "int32": "i4", "int32_t": "i4",
    "uint": "u4", "unsigned int": "u4", "uint32": "u4", "uint32_t": "u4", "float": "f4", "double": "f8",
    "longlong": "i8", "long long": "i8", "int64": "i8", "int64_t": "i8", "ulonglong": "u8",
    "unsigned long long": "u8", "uint64": "u8", "uint64_t": "u8",
}
_NRRD_SPACES = {  # sign flips that take the space's axes to LPS
    "left-posterior-superior": (1, 1, 1), "lps": (1, 1, 1), "right-anterior-superior": (-1, -1, 1),
    "ras": (-1, -1, 1), "left-anterior-superior": (1, -1, 1), "las": (1, -1, 1),
    "scanner-xyz": (1, 1, 1), "3d-right-handed": (1, 1, 1),
}


def _nrrd_vector(text: str, path: Path, what: str) -> np.ndarray:
    try:
        return np.array([float(v) for v in text.strip().strip("()").split(",")])
    except ValueError:
        raise ReaderError(f"{path}: NRRD {what} {text!r} is not a vector (x,y,z)") from None


def load_nrrd(path: Path) -> Volume:
    """Read a 3-D scalar NRRD (``.nrrd`` or detached ``.nhdr``), raw or gzip encoded.

    Returns
    -------
    Volume
        ``data`` shape (sizes[2], sizes[1], sizes[0]); geometry from ``space
        directions``/``space origin`` converted to LPS, else from ``spacings``.
    """
    import gzip
    import zlib

    raw = path.read_bytes()
    if not raw.startswith(b"NRRD"):
        raise ReaderError(f"{path}: not a NRRD file (no NRRD magic)")
    end = raw.find(b"\n\n")
    if end < 0:
        raise ReaderError(f"{path}: NRRD header has no blank line ending it")
    fields = _header_fields(raw[:end].decode("latin-1"), ":")
    payload = raw[end + 2:]
    try:
        dim = int(fields.get("dimension", "0"))
        sizes = [int(v) for v in fields["sizes"].split()]
        dtype = np.dtype(_NRRD_TYPES[fields["type"].lower()])
    except (KeyError, ValueError) as exc:
        raise ReaderError(f"{path}: NRRD header lacks or garbles dimension/sizes/type ({exc})") from None
    if dim != 3 or len(sizes) != 3:
        raise ReaderError(f"{path}: NRRD is {dim}-D with sizes {sizes}; a 3-D scalar volume is required")
    if dtype.itemsize > 1:
        dtype = dtype.newbyteorder(">" if fields.get("endian", "little").lower() == "big" else "<")
    if "data file" in fields or "datafile" in fields:
        name = fields.get("data file", fields.get("datafile"))
        data_path = (path.parent / name) if not Path(name).is_absolute() else Path(name)
        if not data_path.is_file():
            raise ReaderError(f"{path}: detached data file {data_path} not found")
        payload = data_path.read_bytes()
    encoding = fields.get("encoding", "raw").lower()
    try:
        if encoding in ("gzip", "gz"):
            payload = gzip.decompress(payload)
        elif encoding != "raw":
            raise ReaderError(f"{path}: NRRD encoding {encoding!r} is not supported (use raw or gzip)")
    except (OSError, EOFError, zlib.error) as exc:
        raise ReaderError(f"{path}: corrupt gzip data ({exc})") from exc
    n = sizes[0] * sizes[1] * sizes[2]
    skip = int(fields.get("byte skip", "0") or 0)
    if skip == -1:
        payload = payload[len(payload) - n * dtype.itemsize:]
    else:
        payload = payload[skip:]
    if len(payload) < n * dtype.itemsize:
        raise ReaderError(f"{path}: NRRD data holds {len(payload)} bytes, sizes {sizes} of {dtype.name} need "
                          f"{n * dtype.itemsize}")
    data = np.frombuffer(payload[:n * dtype.itemsize], dtype=dtype).reshape(sizes[2], sizes[1], sizes[0])
    spacing, origin, direction = np.ones(3), np.zeros(3), np.eye(3)
    if "space directions" in fields:
        space = fields.get("space", "left-posterior-superior").lower()
        if space not in _NRRD_SPACES:
            raise ReaderError(f"{path}: NRRD space {space!r} is not supported")
        flip = np.diag(_NRRD_SPACES[space]).astype(float)
        vecs = fields["space directions"].replace(") (", ")|(").replace(")(", ")|(").split("|")
        if len(vecs) != 3 or any(v.strip() == "none" for v in vecs):
            raise ReaderError(f"{path}: NRRD space directions must give three vectors for a scalar volume")
        lin = flip @ np.column_stack([_nrrd_vector(v, path, "space direction") for v in vecs])
        spacing = np.linalg.norm(lin, axis=0)
        if np.any(spacing == 0):
            raise ReaderError(f"{path}: NRRD space directions include a zero vector")
        direction = lin / spacing
        if "space origin" in fields:
            origin = flip @ _nrrd_vector(fields["space origin"], path, "space origin")
    elif "spacings" in fields:
        try:
            spacing = np.array([float(v) for v in fields["spacings"].split()])
        except ValueError:
            raise ReaderError(f"{path}: NRRD spacings {fields['spacings']!r} are not numbers") from None
    try:
        return Volume(data.astype(dtype.newbyteorder("=")), spacing=tuple(spacing), origin=tuple(origin),
                      direction=direction, name=path.name)
    except VolumeError as exc:
        raise ReaderError(f"{path}: {exc}") from exc


def load_vtk(path: Path) -> Volume:
    """Read ``.vti``, ``.mha``/``.mhd``, ``.nrrd``/``.nhdr`` or ``.nii``/``.nii.gz``."""
    import vtk

    name = path.name.lower()
    if name.endswith((".nrrd", ".nhdr")):
        return load_nrrd(path)
    if name.endswith(".vti"):
        reader = vtk.vtkXMLImageDataReader()
    elif name.endswith((".mha", ".mhd")):
        reader = vtk.vtkMetaImageReader()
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
        geom = _nifti_geometry(reader, vol)
        data = vol.data
        slope, inter = reader.GetRescaleSlope(), reader.GetRescaleIntercept()
        if slope not in (0.0, 1.0) or inter != 0.0:
            data = vol.data.astype(np.float64) * (slope if slope != 0.0 else 1.0) + inter
        spacing, origin, direction = geom if geom is not None else (vol.spacing, vol.origin, vol.direction)
        vol = Volume(data, spacing=tuple(spacing), origin=tuple(origin), direction=direction, name=path.name)
    elif name.endswith((".mha", ".mhd")):
        direction = _metaimage_direction(path)
        if direction is not None:
            try:
                vol = Volume(vol.data, spacing=vol.spacing, origin=vol.origin, direction=direction,
                             units=vol.units, modality=vol.modality, name=path.name)
            except VolumeError as exc:
                raise ReaderError(f"{path}: TransformMatrix: {exc}") from exc
    return vol


READER = ReaderSpec(name="vtk", load=load_vtk,
                    patterns=("*.vti", "*.mha", "*.mhd", "*.nrrd", "*.nhdr", "*.nii", "*.nii.gz"),
                    description="VTK readers: VTI, MetaImage, NRRD, NIfTI")
