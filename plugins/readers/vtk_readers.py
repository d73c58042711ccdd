"""Readers for VTI, MetaImage, NRRD and NIfTI, keeping their geometry.

World coordinates are patient LPS (mm), as for DICOM.

* **VTI** (``vtkXMLImageDataReader``): spacing, origin, extent and direction as stored;
  field-data arrays ``units`` and ``modality`` are kept.
* **MetaImage** (``vtkMetaImageReader``): the header is vetted first (``vetting.py``); a
  ``.mhd``'s ``ElementDataFile`` must lie in the header's folder unless
  ``allow_outside_data`` is given; spacing and ``Offset``; the ``TransformMatrix``
  is taken in ITK's convention (its row *n* is the direction of index axis *n*; ITK
  writes most ``.mha`` files), read from the header here because VTK 9.7 takes the
  matrix transposed.
* **NRRD** (``.nrrd`` attached or ``.nhdr`` detached; raw, gzip, bzip2 or ASCII
  encoding) is read with pynrrd (VTK 9.7's ``vtkNrrdReader`` reads the first axis of a
  3-D scalar NRRD as vector components and ignores ``space directions``).  ``space
  directions``, ``space origin`` (or ``spacings``) and the ``space`` (RAS/LPS/...) are
  honoured; a detached data file must lie in the header's folder unless
  ``allow_outside_data`` is given; a 4-D NRRD with a first ``list``/``time`` axis is a
  series of frames.
* **NIfTI-1** (``vtkNIFTIImageReader``): the sform when ``sform_code > 0``, else the
  qform, else pixdim only, as the NIfTI standard orders them.  VTK reverses the slice
  order when the matrix is improper (qfac = -1) and returns matrices that map its data
  coordinates to RAS; they are converted to LPS here.  ``scl_slope``/``scl_inter`` are
  applied when set.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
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


@contextlib.contextmanager
def _native_stderr():
    """Collect what native code writes to file descriptor 2 (MetaIO's ``std::cerr`` messages) into a list of
    lines, instead of the terminal."""
    import sys
    import tempfile

    lines = []
    try:
        saved = os.dup(2)
    except OSError:  # no stderr: nothing to collect
        yield lines
        return
    with tempfile.TemporaryFile() as sink:
        sys.stderr.flush()
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines.extend(line.strip() for line in sink.read(65536).decode("latin-1").splitlines() if line.strip())


def _update_checked(reader, path: Path):
    """Run ``reader.Update()`` and return its output, or raise the first error VTK reported.

    Errors are caught three ways, since VTK reports them in three places: an
    ``ErrorEvent`` observer on the reader (its own errors, which the observer also keeps
    off the terminal), the output window (errors of the objects it uses: compressors,
    parsers; replaced by a string window during the read, with VTK's logger kept off
    stderr), and the reader's error code.  MetaIO writes its failures to ``std::cerr``
    and carries on (a failed decompression leaves zeros): what it writes during the
    read is collected and is an error too.
    """
    from vtkmodules.util.misc import calldata_type
    from vtkmodules.vtkCommonCore import VTK_STRING, vtkCommand, vtkLogger, vtkOutputWindow, vtkStringOutputWindow

    messages = []

    @calldata_type(VTK_STRING)
    def on_error(caller, event, text=None):
        messages.append(str(text or "").strip())

    reader.AddObserver(vtkCommand.ErrorEvent, on_error)
    window = vtkStringOutputWindow()
    previous = vtkOutputWindow.GetInstance()
    vtkOutputWindow.SetInstance(window)
    verbosity = vtkLogger.GetCurrentVerbosityCutoff()
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)  # the parser's and executive's errors: reported below
    try:
        with _native_stderr() as native:
            reader.Update()
    finally:
        vtkLogger.SetStderrVerbosity(verbosity)
        vtkOutputWindow.SetInstance(previous)
    shown = [line.strip() for line in window.GetOutput().splitlines() if line.strip()]
    errors = [m for m in messages if m] + [line for line in shown if "ERROR" in line.upper()[:40]]
    if reader.GetClassName() == "vtkMetaImageReader":  # MetaIO prints its failures to stderr and goes on
        errors += native
    code = reader.GetErrorCode() if hasattr(reader, "GetErrorCode") else 0
    image = reader.GetOutput()
    if errors or code:
        from vtkmodules.vtkCommonMisc import vtkErrorCode

        detail = errors[0] if errors else vtkErrorCode.GetStringFromErrorCode(code)
        detail = re.sub(r"^.*?\(0x[0-9a-f]+\):\s*", "", " ".join(detail.split()))
        raise ReaderError(f"{path}: {reader.GetClassName()} failed: {detail[:300]}")
    if image is None or image.GetNumberOfPoints() == 0:
        raise ReaderError(f"{path}: could not be read as an image (no points)")
    return image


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


_NRRD_SPACES = {  # sign flips that take the space's axes to LPS
    "left-posterior-superior": (1, 1, 1), "right-anterior-superior": (-1, -1, 1),
    "left-anterior-superior": (1, -1, 1), "right-posterior-superior": (-1, 1, 1),
    "scanner-xyz": (1, 1, 1), "3d-right-handed": (1, 1, 1),
    "lps": (1, 1, 1), "ras": (-1, -1, 1), "las": (1, -1, 1), "rps": (-1, 1, 1),
}
_NRRD_SERIES_KINDS = {"list": "index", "time": "time", "point": "index", "vector": None, "covariant-vector": None}


def _nrrd_data_file_check(path: Path, header: dict, allow_outside_data: bool):
    """Refuse detached data that pynrrd cannot read or that leaves the header's folder."""
    name = header.get("data file", header.get("datafile"))
    if name is None:
        return
    text = str(name).strip()
    if text.upper().startswith("LIST") or "%" in text:
        raise ReaderError(f"{path}: NRRD data file {text!r} names several files (LIST or a %d pattern); join the "
                          "slices into one data file")
    data_path = Path(text) if Path(text).is_absolute() else path.parent / text
    folder = path.parent.resolve()
    resolved = data_path.resolve()
    if not allow_outside_data and not resolved.is_relative_to(folder):
        raise ReaderError(f"{path}: detached data file {text!r} lies outside the header's folder {folder}; move it "
                          "beside the header, or allow it with --allow-outside-data (option allow_outside_data)")
    if not resolved.exists():
        raise ReaderError(f"{path}: detached data file {data_path} not found")
    from .limits import require_regular_file

    require_regular_file(data_path, "NRRD data file")


_NRRD_TYPE_BYTES = ((r"float", 4), (r"double", 8), (r"(long\s*long|int64)", 8), (r"(char|int8)", 1),
                    (r"(short|int16)", 2), (r"int", 4))
_NRRD_ENCODINGS = {"raw": "", "gzip": "gzip", "gz": "gzip", "bzip2": "bzip2", "bz2": "bzip2", "ascii": "text",
                   "text": "text", "txt": "text", "hex": "hex"}


def _nrrd_payload(path: Path, header: dict, sizes: list, data_start: int) -> bytes | None:
    """The data bytes of a raw, gzip or bzip2 NRRD, exactly as many as ``sizes`` and ``type`` need (None for
    ASCII and hex, which pynrrd parses from the file).

    The bytes are checked against memory and what the data file holds before anything is
    read, and compressed data is decompressed bounded (pynrrd would decompress all of it,
    and read all of a raw file, before comparing the size).
    """
    from .limits import file_size, inflate, require_file_holds, require_memory, require_regular_file, voxel_count
    from .vetting import MAX_LINE

    kind = str(header.get("type", "")).strip().lower()
    itemsize = next((n for pattern, n in _NRRD_TYPE_BYTES if re.search(pattern, kind)), None)
    if itemsize is None:
        raise ReaderError(f"{path}: NRRD type {kind[:40]!r} is not a number type")
    encoding = str(header.get("encoding", "")).strip().lower()
    if encoding not in _NRRD_ENCODINGS:
        raise ReaderError(f"{path}: NRRD encoding {encoding[:40]!r} is not one of {', '.join(_NRRD_ENCODINGS)}")
    codec = _NRRD_ENCODINGS[encoding]
    need = voxel_count(path, "NRRD sizes", sizes) * itemsize
    what = f"NRRD sizes {sizes} of type {kind!r}"
    require_memory(path, what, need)
    name = header.get("data file", header.get("datafile"))
    data_path, start = (path, data_start) if name is None else (
        Path(str(name).strip()) if Path(str(name).strip()).is_absolute() else path.parent / str(name).strip(), 0)
    require_regular_file(data_path, "NRRD data file")
    try:
        line_skip = int(header.get("line skip", header.get("lineskip", 0)))
        byte_skip = int(header.get("byte skip", header.get("byteskip", 0)))
    except (TypeError, ValueError):
        raise ReaderError(f"{path}: NRRD line skip / byte skip are not whole numbers") from None
    if line_skip < 0 or byte_skip < -1:
        raise ReaderError(f"{path}: NRRD line skip {line_skip} must be at least 0, byte skip {byte_skip} at least -1")
    size = file_size(data_path)
    if codec == "text":
        require_file_holds(data_path, f"{what} as text", need // itemsize, size - start)
        return None
    if codec == "hex":
        require_file_holds(data_path, f"{what} as hex", 2 * need, size - start)
        return None
    if byte_skip == -1 and codec:
        raise ReaderError(f"{path}: NRRD byte skip -1 (data at the end) with {encoding} encoding is not supported")
    with open(data_path, "rb") as fh:
        fh.seek(start)
        for _ in range(line_skip):
            if not fh.readline(MAX_LINE).endswith(b"\n"):
                raise ReaderError(f"{path}: NRRD line skip {line_skip} passes the end of the data or a line longer "
                                  f"than {MAX_LINE} characters")
        if not codec:
            if byte_skip == -1:
                require_file_holds(data_path, what, need, size - fh.tell())
                fh.seek(size - need)
            else:
                require_file_holds(data_path, what, need + byte_skip, size - fh.tell())
                fh.seek(byte_skip, os.SEEK_CUR)
            return fh.read(need)
        require_file_holds(data_path, what, need + byte_skip, size - fh.tell(), codec=codec)
        return inflate(fh, codec, need + byte_skip, data_path, what)[byte_skip:]


def load_nrrd(path: Path, allow_outside_data: bool = False):
    """Read a NRRD (``.nrrd`` attached or ``.nhdr`` detached) with pynrrd: every encoding.

    Parameters
    ----------
    path : Path
    allow_outside_data : bool
        Let a detached header's ``data file`` point outside the header's folder (refused
        by default, so a header cannot make volrend read an arbitrary file).

    Returns
    -------
    Volume or VolumeSeries
        A 3-D scalar NRRD gives a Volume, ``data`` shape (sizes[2], sizes[1], sizes[0]);
        geometry from ``space directions``/``space origin`` converted to LPS, else from
        ``spacings``.  A 4-D NRRD whose first axis is non-spatial (kind ``list``,
        ``time``) gives a VolumeSeries of its frames.  Encodings raw, gzip, bzip2 and ASCII.

    Raises
    ------
    ReaderError
        Header errors, a data file outside the folder, vector data, short data; each
        naming the file.
    """
    import nrrd

    from .limits import file_size
    from .vetting import HEADER_BYTES, MAX_LINE

    try:
        with open(path, "rb") as fh:
            prefix = fh.read(HEADER_BYTES)
    except OSError as exc:
        raise ReaderError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if not prefix.startswith(b"NRRD000"):
        raise ReaderError(f"{path}: does not start with the NRRD magic 'NRRD000X' (not a NRRD file)")
    if b"\n\n" not in prefix and b"\r\n\r\n" not in prefix and file_size(path) > len(prefix):
        raise ReaderError(f"{path}: no end of the NRRD header (a blank line) in the first {HEADER_BYTES} bytes")
    head_bytes = prefix.split(b"\n\n", 1)[0]
    longest = max((len(line) for line in head_bytes.split(b"\n")), default=0)
    if longest > MAX_LINE:
        raise ReaderError(f"{path}: a NRRD header line is {longest} characters long, more than {MAX_LINE}")
    head = head_bytes.decode("latin-1")
    for key, value in _header_fields(head, ":").items():
        if key in ("data file", "datafile") and (value.upper().startswith("LIST") or "%" in value):
            raise ReaderError(f"{path}: NRRD data file {value!r} names several files (LIST or a %d pattern); join "
                              "the slices into one data file")
    try:
        with open(path, "rb") as fh:
            header = nrrd.read_header(fh)
            data_start = fh.tell()
    except (nrrd.NRRDError, OSError, ValueError, UnicodeDecodeError, TypeError, KeyError, IndexError) as exc:
        raise ReaderError(f"{path}: not a readable NRRD header ({exc})") from None
    try:
        sizes = [int(v) for v in np.atleast_1d(header.get("sizes", []))]
    except (TypeError, ValueError, OverflowError):
        raise ReaderError(f"{path}: NRRD sizes {header.get('sizes')!r} are not whole numbers") from None
    dim = int(header.get("dimension", len(sizes)))
    if len(sizes) != dim:
        raise ReaderError(f"{path}: NRRD header says dimension {dim} but gives {len(sizes)} sizes {sizes}")
    kinds = [str(k).lower() for k in header.get("kinds", ["domain"] * dim)]
    series_axis = None
    if dim == 4 and kinds and kinds[0] in _NRRD_SERIES_KINDS:
        series_axis = _NRRD_SERIES_KINDS[kinds[0]]
        if series_axis is None:
            raise ReaderError(f"{path}: NRRD holds {kinds[0]} data ({sizes[0]} components per voxel); volrend "
                              "renders scalar volumes (extract one component first)")
    elif dim != 3:
        raise ReaderError(f"{path}: NRRD is {dim}-D with sizes {sizes}; a 3-D scalar volume (or 4-D with a first "
                          "list/time axis) is required")
    _nrrd_data_file_check(path, header, allow_outside_data)
    payload = _nrrd_payload(path, header, sizes, data_start)
    try:
        if payload is None:
            data, header = nrrd.read(str(path), index_order="C")
        else:  # the bytes read above, parsed by pynrrd as raw data
            skips = ("data file", "datafile", "line skip", "lineskip", "byte skip", "byteskip")
            raw_header = {k: v for k, v in header.items() if k not in skips}
            raw_header["encoding"] = "raw"
            data = nrrd.read_data(raw_header, io.BytesIO(payload), index_order="C")
    except (nrrd.NRRDError, OSError, ValueError, EOFError, TypeError, KeyError) as exc:
        if "Size of the data does not equal" in str(exc):
            need = int(np.prod(sizes))
            raise ReaderError(f"{path}: NRRD data does not hold the {need} values sizes {sizes} of type "
                              f"{header.get('type')!r} need; the data is truncated or the header's sizes/type are "
                              "wrong") from None
        raise ReaderError(f"{path}: NRRD data cannot be read for sizes {sizes} ({exc})") from None
    spatial = slice(1, 4) if series_axis else slice(0, 3)
    spacing, origin, direction = np.ones(3), np.zeros(3), np.eye(3)
    if header.get("space directions") is not None:
        space = str(header.get("space", "left-posterior-superior")).lower()
        if space not in _NRRD_SPACES:
            raise ReaderError(f"{path}: NRRD space {space!r} is not supported; valid: {', '.join(_NRRD_SPACES)}")
        flip = np.diag(_NRRD_SPACES[space]).astype(float)
        vecs = np.asarray(header["space directions"], dtype=np.float64)[spatial]
        if vecs.shape != (3, 3) or not np.all(np.isfinite(vecs)):
            raise ReaderError(f"{path}: NRRD space directions must give three vectors for the spatial axes")
        lin = flip @ vecs.T
        spacing = np.linalg.norm(lin, axis=0)
        if np.any(spacing == 0):
            raise ReaderError(f"{path}: NRRD space directions include a zero vector")
        direction = lin / spacing
        if header.get("space origin") is not None:
            origin = flip @ np.asarray(header["space origin"], dtype=np.float64)
    elif header.get("spacings") is not None:
        sp = np.asarray(header["spacings"], dtype=np.float64)[spatial]
        if not np.all(np.isfinite(sp)):
            raise ReaderError(f"{path}: NRRD spacings {header['spacings']!r} are not numbers")
        spacing = sp
    data = np.asarray(data)
    if data.dtype.byteorder not in ("=", "|"):
        data = data.astype(data.dtype.newbyteorder("="))
    try:
        if series_axis is None:
            return Volume(data, spacing=tuple(spacing), origin=tuple(origin), direction=direction, name=path.name)
        from volrend.series import VolumeSeries

        frames = tuple(Volume(data[..., f], spacing=tuple(spacing), origin=tuple(origin), direction=direction,
                              name=path.name) for f in range(data.shape[-1]))
        return VolumeSeries(frames, tuple(range(len(frames))), axis=series_axis, name=path.name)
    except VolumeError as exc:
        raise ReaderError(f"{path}: {exc}") from exc


def load_vtk(path: Path, allow_outside_data: bool = False) -> Volume:
    """Read ``.vti``, ``.mha``/``.mhd``, ``.nrrd``/``.nhdr`` or ``.nii``/``.nii.gz``.

    The header is checked in Python first (:mod:`.vetting`: keys, values, sizes against
    the file and the memory budget, compressed data by a bounded decompression), and
    any error VTK reports while reading is an error, even when an image comes back.

    Parameters
    ----------
    path : Path
    allow_outside_data : bool
        Let a detached NRRD ``data file`` or a MetaImage ``ElementDataFile`` lie
        outside the header's folder (see :func:`load_nrrd`).

    Returns
    -------
    Volume or VolumeSeries

    Raises
    ------
    ReaderError
        Naming the file and the header key, or quoting VTK's error.
    """
    from .limits import require_regular_file
    from .vetting import vet_metaimage, vet_nifti, vet_vti

    name = path.name.lower()
    require_regular_file(path)
    if name.endswith((".nrrd", ".nhdr")):
        return load_nrrd(path, allow_outside_data=bool(allow_outside_data))
    if name.endswith(".vti"):
        from vtkmodules.vtkIOXML import vtkXMLImageDataReader

        vet_vti(path)
        reader = vtkXMLImageDataReader()
    elif name.endswith((".mha", ".mhd")):
        from vtkmodules.vtkIOImage import vtkMetaImageReader

        vet_metaimage(path, allow_outside_data=bool(allow_outside_data))
        reader = vtkMetaImageReader()
    elif name.endswith((".nii", ".nii.gz")):
        from vtkmodules.vtkIOImage import vtkNIFTIImageReader

        vet_nifti(path)
        reader = vtkNIFTIImageReader()
    else:
        raise ReaderError(f"{path}: not a VTK-readable image extension")
    if hasattr(reader, "CanReadFile") and not name.endswith(".vti") and not reader.CanReadFile(str(path)):
        raise ReaderError(f"{path}: {reader.GetClassName()} cannot read this file")
    reader.SetFileName(str(path))
    image = _update_checked(reader, path)
    try:
        vol = image_data_to_volume(image, name=path.name)
    except VolumeError as exc:
        raise ReaderError(f"{path}: {exc}") from exc
    if name.endswith((".nii", ".nii.gz")):
        geom = _nifti_geometry(reader, vol)
        data = vol.data
        slope, inter = reader.GetRescaleSlope(), reader.GetRescaleIntercept()
        if not np.isfinite(slope):  # NaN: unset (nibabel writes it); infinities were refused by vet_nifti
            slope = 1.0
        if not np.isfinite(inter):
            inter = 0.0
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
                    options=("allow_outside_data",),
                    description="VTK readers: VTI, MetaImage, NIfTI; NRRD through pynrrd")
