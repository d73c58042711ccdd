"""DICOM reader (pydicom): a folder, a list of files, a DICOMDIR, or one file.

What it does, in order, so that nothing is half-loaded:

1. **Collect** the files: a folder is walked recursively (hidden names skipped); a
   DICOMDIR contributes the files its IMAGE records reference.  Files without the
   ``DICM`` marker that pydicom cannot read as an image are skipped with a
   :class:`DicomWarning`; DICOMDIR files met in a folder are passed over.  A file that
   is DICOM but corrupt, or that has no Pixel Data, is a :class:`ReaderError` naming it.
2. **Group** the headers by Series Instance UID.  With several series the ``series``
   option picks one; without it the error lists every UID with its description and
   slice count.
3. **Place** every frame (single-frame files, or the frames of an Enhanced multi-frame
   file through its per-frame and shared functional groups, or an RT Dose / NM style
   Grid Frame Offset Vector) from Image Position/Orientation (Patient).  Frames are
   sorted by their position along the slice normal ``n = row x column`` — never by file
   name or Instance Number — and the slice spacing comes from those positions, never
   from Slice Thickness.  The direction matrix has the columns (row, column, normal),
   so oblique series keep their orientation.  A gantry-tilted series (slices stacked
   along a line that is not the normal) keeps that sheared grid: the third column is the
   unit direction of the slice-to-slice step, no resampling (a skewed Volume).
4. **Check the spacing**: missing or unevenly spaced slices give a warning that names
   each gap and are resampled (linear interpolation along the normal) onto a regular
   grid; with ``strict=True`` they are a ReaderError instead.
5. **Decode** the pixels: every file's decoder is checked before any is decoded
   (compressed JPEG, JPEG 2000 and JPEG-LS need the ``jpeg`` extra; RLE is decoded by
   pydicom with numpy alone), then Rescale Slope/Intercept are applied per frame
   (CT in Hounsfield units) and MONOCHROME1 is inverted so that larger values are
   brighter.  Window Center/Width become the volume's default window.

World coordinates are DICOM patient coordinates (LPS, mm).
"""

from __future__ import annotations

import os
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from volrend.errors import ReaderError, VolumeError
from volrend.registry import ReaderSpec, non_regular_kind
from volrend.volume import Volume

from .limits import file_size, human_bytes, require_memory, require_regular_file

DICOMDIR_SOP_CLASS = "1.2.840.10008.1.3.10"
JPEG_EXTRA_HINT = "install the optional decoders with: pip install 'volrend[jpeg]' (pylibjpeg, pylibjpeg-libjpeg, pylibjpeg-openjpeg)"
_NO_SERIES = "(no Series Instance UID)"


class DicomWarning(UserWarning):
    """Something in a DICOM input was skipped, repaired or resampled."""


# --------------------------------------------------------------------------- sniffing
def is_dicom_file(path) -> bool:
    """True when ``path`` is a regular file with the ``DICM`` marker at byte 128."""
    if non_regular_kind(path) is not None:  # a FIFO would block, /dev/zero never ends
        return False
    try:
        with open(path, "rb") as fh:
            head = fh.read(132)
    except (OSError, IsADirectoryError):
        return False
    return len(head) == 132 and head[128:132] == b"DICM"


def sniff(path) -> bool:
    """True for a DICOM file, a DICOMDIR, or a folder holding DICOM files.

    A folder is recognised from the first 64 files of its walk.
    """
    path = Path(path)
    if path.is_dir():
        for n, f in enumerate(_walk(path)):
            if n >= 64:
                break
            if is_dicom_file(f):
                return True
        return False
    return path.name.upper() == "DICOMDIR" or is_dicom_file(path)


def _walk(folder: Path):
    """The regular files under ``folder`` (hidden names skipped); a FIFO, device, socket or dangling
    link is skipped with a :class:`DicomWarning` (reading one would block or never end)."""
    for root, dirs, files in os.walk(folder):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for name in sorted(files):
            if not name.startswith("."):
                path = Path(root) / name
                kind = non_regular_kind(path)
                if kind is None:
                    yield path
                elif kind != "a folder":  # a link to a folder: os.walk does not descend links
                    warnings.warn(f"{path}: is {kind}, not a regular file; skipped", DicomWarning, stacklevel=3)


# --------------------------------------------------------------------------- headers
@dataclass
class _Frame:
    """One 2-D image: a single-frame file or one frame of a multi-frame file."""

    instance: "_Instance"
    index: int | None  # frame number in a multi-frame file, None for a single-frame file
    position: np.ndarray | None
    orientation: np.ndarray | None
    pixel_spacing: tuple | None
    slope: float = 1.0
    intercept: float = 0.0
    window: tuple | None = None

    @property
    def label(self) -> str:
        return str(self.instance.path) + ("" if self.index is None else f" (frame {self.index + 1})")


@dataclass
class _Instance:
    path: Path
    ds: object
    series_uid: str
    description: str
    modality: str
    frames: list = field(default_factory=list)


_PIXEL_KEYWORDS = ("PixelData", "FloatPixelData", "DoubleFloatPixelData")


def _decode_elements(ds):
    """Decode every element of ``ds`` (and of its sequences) but the pixel data, so that a corrupt element
    (an unknown VR, a value cut short) is an error naming this file now rather than a traceback later."""
    from pydicom.datadict import tag_for_keyword

    pixel_tags = {tag_for_keyword(k) for k in _PIXEL_KEYWORDS}
    for tag in list(ds.keys()):
        if tag in pixel_tags:
            continue
        elem = ds[tag]
        if elem.VR == "SQ":
            for item in elem.value:
                _decode_elements(item)


def _read_header(path: Path):
    """The deferred-pixel dataset of ``path``; None for a non-DICOM or DICOMDIR file."""
    import pydicom
    from pydicom.errors import BytesLengthException, InvalidDicomError

    if not is_dicom_file(path):
        # Old files without the preamble: accept only what reads as an image header.
        try:
            ds = pydicom.dcmread(path, force=True, stop_before_pixels=True)
            ok = "SOPClassUID" in ds and "Rows" in ds and "Columns" in ds
        except Exception:
            ok = False
        if not ok:
            warnings.warn(f"{path}: not a DICOM file, skipped", DicomWarning, stacklevel=4)
            return None
    try:
        ds = pydicom.dcmread(path, defer_size="4 KB", force=not is_dicom_file(path))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pydicom's "invalid value for VR" notes; a value volrend uses is checked
            _decode_elements(ds)
    except ReaderError:
        raise
    # what pydicom raises on a corrupt file; NotImplementedError is its answer to an
    # element or encoding it has no decoder for (the file is refused, not a gap in volrend)
    except (InvalidDicomError, BytesLengthException, EOFError, OSError, ValueError, KeyError, TypeError,
            OverflowError, IndexError, struct.error, NotImplementedError, UnicodeError) as exc:
        raise ReaderError(f"{path}: corrupt or truncated DICOM file ({type(exc).__name__}: {exc})") from None
    meta_class = str(getattr(getattr(ds, "file_meta", None), "MediaStorageSOPClassUID", "") or "")
    if meta_class == DICOMDIR_SOP_CLASS or "DirectoryRecordSequence" in ds:
        return None
    return ds


def _float_list(value, n=None):
    if value is None:
        return None
    try:
        vals = [float(v) for v in (value if isinstance(value, (list, tuple)) or hasattr(value, "__iter__")
                                  and not isinstance(value, (str, bytes)) else [value])]
    except (TypeError, ValueError):
        return None
    if n is not None and len(vals) != n:
        return None
    return vals


def _first_number(value):
    vals = _float_list(value)
    return vals[0] if vals else None


def _group_value(ds, frame: int | None, sequence: str, attr: str):
    """``attr`` from the per-frame, then the shared functional group, then the top level."""
    groups = []
    if frame is not None and "PerFrameFunctionalGroupsSequence" in ds:
        pf = ds.PerFrameFunctionalGroupsSequence
        if frame < len(pf):
            groups.append(pf[frame])
    if "SharedFunctionalGroupsSequence" in ds and len(ds.SharedFunctionalGroupsSequence):
        groups.append(ds.SharedFunctionalGroupsSequence[0])
    for g in groups:
        seq = g.get(sequence)
        if seq is not None and len(seq) and attr in seq[0]:
            return seq[0].get(attr)
    return ds.get(attr)


def _window_of(center, width):
    c, w = _first_number(center), _first_number(width)
    if c is None or w is None or not w > 0:
        return None
    return (c, w)


_RESCALE_TAGS = {"RescaleSlope": "(0028,1053)", "RescaleIntercept": "(0028,1052)", "DoseGridScaling": "(3004,000E)"}


def _rescale_number(ds, frame: int | None, keyword: str, label) -> float | None:
    """Rescale Slope/Intercept (or Dose Grid Scaling) of ``frame`` as a finite number; None when absent.

    Raises
    ------
    ReaderError
        A value that is present but not a finite number (never silently 1 or 0), naming the tag.
    """
    try:
        if keyword == "DoseGridScaling":
            value = ds.get(keyword)
        else:
            value = _group_value(ds, frame, "PixelValueTransformationSequence", keyword)
    except (TypeError, ValueError, OverflowError) as exc:
        value = exc
    if value is None or (isinstance(value, (str, bytes)) and not value.strip()):
        return None
    number = value if isinstance(value, Exception) else _first_number(value)
    if number is None or isinstance(number, Exception) or not np.isfinite(number):
        shown = str(value).splitlines()[0][:80] if not isinstance(value, Exception) else "(unparseable)"
        where = "" if frame is None or "PerFrameFunctionalGroupsSequence" not in ds else f" (frame {frame + 1})"
        raise ReaderError(f"{label}{where}: {keyword} {_RESCALE_TAGS[keyword]} {shown} is not a number; the "
                          "stored values cannot be converted to the modality's units")
    return number


def _frames_of(inst: _Instance) -> list:
    ds = inst.ds
    nframes = number_of_frames(ds, inst.path)
    enhanced = "PerFrameFunctionalGroupsSequence" in ds or "SharedFunctionalGroupsSequence" in ds
    frames = []
    if enhanced:
        for f in range(nframes):
            pos = _float_list(_group_value(ds, f, "PlanePositionSequence", "ImagePositionPatient"), 3)
            iop = _float_list(_group_value(ds, f, "PlaneOrientationSequence", "ImageOrientationPatient"), 6)
            ps = _float_list(_group_value(ds, f, "PixelMeasuresSequence", "PixelSpacing"), 2)
            slope = _rescale_number(ds, f, "RescaleSlope", inst.path)
            intercept = _rescale_number(ds, f, "RescaleIntercept", inst.path)
            window = _window_of(_group_value(ds, f, "FrameVOILUTSequence", "WindowCenter"),
                                _group_value(ds, f, "FrameVOILUTSequence", "WindowWidth"))
            frames.append(_Frame(inst, f, None if pos is None else np.array(pos),
                                 None if iop is None else np.array(iop), None if ps is None else tuple(ps),
                                 1.0 if slope is None else slope, 0.0 if intercept is None else intercept, window))
        return frames
    pos = _float_list(ds.get("ImagePositionPatient"), 3)
    iop = _float_list(ds.get("ImageOrientationPatient"), 6)
    ps = _float_list(ds.get("PixelSpacing"), 2) or _float_list(ds.get("ImagerPixelSpacing"), 2)
    slope = _rescale_number(ds, None, "RescaleSlope", inst.path)
    if slope is None and "DoseGridScaling" in ds:
        slope = _rescale_number(ds, None, "DoseGridScaling", inst.path)
    intercept = _rescale_number(ds, None, "RescaleIntercept", inst.path)
    window = _window_of(ds.get("WindowCenter"), ds.get("WindowWidth"))
    common = dict(pixel_spacing=None if ps is None else tuple(ps), slope=1.0 if slope is None else slope,
                  intercept=0.0 if intercept is None else intercept, window=window)
    if nframes == 1:
        return [_Frame(inst, None, None if pos is None else np.array(pos), None if iop is None else np.array(iop),
                       **common)]
    offsets = _float_list(ds.get("GridFrameOffsetVector"))
    if pos is None or iop is None or offsets is None or len(offsets) != nframes:
        raise ReaderError(f"{inst.path}: multi-frame image with {nframes} frames has neither per-frame functional "
                          "groups nor a Grid Frame Offset Vector, so its frames cannot be placed in space")
    iop_a = np.array(iop)
    normal = np.cross(iop_a[:3], iop_a[3:])
    return [_Frame(inst, f, np.array(pos) + offsets[f] * normal, iop_a, **common) for f in range(nframes)]


def _dicomdir_files(path: Path) -> list:
    import pydicom

    try:
        ds = pydicom.dcmread(path)
    except Exception as exc:
        raise ReaderError(f"{path}: corrupt DICOMDIR ({exc})") from exc
    if "DirectoryRecordSequence" not in ds:
        raise ReaderError(f"{path}: not a DICOMDIR (no Directory Record Sequence)")
    files = []
    for rec in ds.DirectoryRecordSequence:
        if str(rec.get("DirectoryRecordType", "")).upper() not in ("IMAGE", "RT DOSE") or "ReferencedFileID" not in rec:
            continue
        ref = rec.ReferencedFileID
        parts = [ref] if isinstance(ref, str) else list(ref)
        f = path.parent.joinpath(*parts)
        if not f.is_file():
            raise ReaderError(f"{path}: DICOMDIR references {f}, which does not exist")
        files.append(f)
    if not files:
        raise ReaderError(f"{path}: the DICOMDIR references no images")
    return files


def _collect(source) -> tuple[list, str]:
    if isinstance(source, (list, tuple)):
        files = []
        for item in source:
            p = Path(item)
            if not p.exists():
                raise ReaderError(f"{p}: no such file or folder")
            if not p.is_dir():
                require_regular_file(p, "DICOM file")
            files.extend(_walk(p) if p.is_dir() else [p])
        return files, f"{len(source)} given paths"
    path = Path(source)
    if path.is_dir():
        return list(_walk(path)), str(path)
    require_regular_file(path, "DICOM file")
    if path.name.upper() == "DICOMDIR" or _is_dicomdir(path):
        return _dicomdir_files(path), str(path)
    return [path], str(path)


def _is_dicomdir(path: Path) -> bool:
    if not is_dicom_file(path):
        return False
    import pydicom

    try:
        meta = pydicom.filereader.read_file_meta_info(path)
    except Exception:
        return False
    return str(meta.get("MediaStorageSOPClassUID", "")) == DICOMDIR_SOP_CLASS


def _read_instances(files: list, where: str) -> list:
    instances = []
    for f in files:
        ds = _read_header(f)
        if ds is None:
            continue
        if "PixelData" not in ds and "FloatPixelData" not in ds and "DoubleFloatPixelData" not in ds:
            sop = ds.get("SOPClassUID")
            if not sop:
                raise ReaderError(f"{f}: DICOM file is truncated or corrupt: no SOP Class UID and no pixel data")
            raise ReaderError(f"{f}: DICOM file has no pixel data ({getattr(sop, 'name', str(sop))})")
        _check_pixel_data_size(f, ds)
        uid = str(ds.get("SeriesInstanceUID", "") or _NO_SERIES)
        inst = _Instance(f, ds, uid, str(ds.get("SeriesDescription", "") or ""), str(ds.get("Modality", "") or ""))
        instances.append(inst)
    if not instances:
        raise ReaderError(f"{where}: no DICOM images found")
    return instances


def number_of_frames(ds, label) -> int:
    """Number of Frames (0028,0008) as a whole number of at least 1 (1 when absent).

    Raises
    ------
    ReaderError
        A value that is not a whole number of at least 1, naming the tag and ``label``.
    """
    elem = ds.get_item("NumberOfFrames") if "NumberOfFrames" in ds else None
    if elem is None or elem.value in (None, "", b""):
        return 1
    raw = elem.value
    text = raw.decode("latin-1") if isinstance(raw, bytes) else str(raw)
    try:
        n = int(text.strip().strip("\0"))
    except ValueError:
        raise ReaderError(f"{label}: Number of Frames (0028,0008) {text.strip()!r} is not a whole number") from None
    if n < 1:
        raise ReaderError(f"{label}: Number of Frames (0028,0008) is {n}; it must be at least 1")
    return n


def _image_shape(ds, label) -> tuple:
    """(frames, rows, columns, samples per pixel, bits allocated), each checked to be a positive number."""
    values = []
    for keyword, tag, default in (("Rows", "(0028,0010)", None), ("Columns", "(0028,0011)", None),
                                  ("SamplesPerPixel", "(0028,0002)", 1), ("BitsAllocated", "(0028,0100)", 16)):
        try:
            v = ds.get(keyword, default)
            v = default if v is None or v == "" else int(v)
        except (TypeError, ValueError):
            raise ReaderError(f"{label}: {keyword} {tag} is not a whole number") from None
        if v is None or v < 1:
            raise ReaderError(f"{label}: {keyword} {tag} is {v}; it must be at least 1")
        values.append(v)
    return (number_of_frames(ds, label), *values)


def _check_pixel_data_size(path: Path, ds):
    """Refuse Rows x Columns x Number of Frames that the Pixel Data, the file or the memory budget cannot hold."""
    frames, rows, cols, spp, bits = _image_shape(ds, path)
    need = (frames * rows * cols * spp * bits + 7) // 8
    what = f"Rows {rows} x Columns {cols} x Number of Frames {frames} x {spp} sample(s) of {bits} bits"
    keyword = next((k for k in ("PixelData", "FloatPixelData", "DoubleFloatPixelData") if k in ds), None)
    elem = ds.get_item(keyword, keep_deferred=True) if keyword else None
    length = getattr(elem, "length", None)
    if length is None and isinstance(getattr(elem, "value", None), bytes) and not elem.is_undefined_length:
        length = len(elem.value)  # an element pydicom has already converted
    encapsulated = length in (None, 0xFFFFFFFF) or bool(getattr(elem, "is_undefined_length", False))
    if not encapsulated and length < need:
        raise ReaderError(f"{path}: {what} need {need} bytes, but the Pixel Data holds only {length} "
                          "(truncated, or the header is wrong)")
    if encapsulated and frames > file_size(path) // 8:  # every compressed frame needs at least one 8-byte item
        raise ReaderError(f"{path}: Number of Frames (0028,0008) is {frames}, more than a {human_bytes(file_size(path))} "
                          "file of compressed frames can hold")
    require_memory(path, what, need)


def series_summary(instances) -> list:
    """``[(uid, description, number of slices), ...]`` in first-seen order."""
    out = {}
    from .dicom_series import mosaic_slice_count

    for inst in instances:
        n = mosaic_slice_count(inst.ds) or number_of_frames(inst.ds, inst.path)
        uid, desc, count = out.get(inst.series_uid, (inst.series_uid, inst.description, 0))
        out[inst.series_uid] = (uid, desc or inst.description, count + n)
    return list(out.values())


def _choose_series(instances: list, series: str | None, where: str) -> list:
    summary = series_summary(instances)
    listing = "; ".join(f"{uid} ({desc!r}, {n} slice{'s' if n != 1 else ''})" for uid, desc, n in summary)
    if series is not None:
        chosen = [i for i in instances if i.series_uid == series]
        if not chosen:
            raise ReaderError(f"{where}: no series with Series Instance UID {series}; available: {listing}")
        return chosen
    if len(summary) > 1:
        raise ReaderError(f"{where} holds {len(summary)} DICOM series; choose one with --series UID "
                          f"(option series): {listing}")
    return instances


# --------------------------------------------------------------------------- geometry
def _orthonormal_axes(iop: np.ndarray, label: str):
    row, col = np.asarray(iop[:3], float), np.asarray(iop[3:], float)
    if np.linalg.norm(row) < 1e-6 or np.linalg.norm(col) < 1e-6:
        raise ReaderError(f"{label}: Image Orientation (Patient) {np.asarray(iop).tolist()} has a zero direction")
    row = row / np.linalg.norm(row)
    col = col - (col @ row) * row
    if np.linalg.norm(col) < 1e-3:
        raise ReaderError(f"{label}: Image Orientation (Patient) {np.asarray(iop).tolist()} has parallel row and column directions")
    col = col / np.linalg.norm(col)
    return row, col, np.cross(row, col)


def _short(frame) -> str:
    return frame.instance.path.name + ("" if frame.index is None else f" frame {frame.index + 1}")


@dataclass
class _Geometry:
    order: list  # frames in slice order
    positions: np.ndarray  # (n, 3) corrected positions of the output grid slices
    d: np.ndarray  # position of each sorted frame along the normal
    spacing: tuple
    origin: np.ndarray
    direction: np.ndarray
    grid_d: np.ndarray  # positions along the normal of the output slices


def _geometry(frames: list, where: str, strict: bool) -> _Geometry:
    first = frames[0]
    shapes = {(int(f.instance.ds.Rows), int(f.instance.ds.Columns)) for f in frames}
    if len(shapes) > 1:
        raise ReaderError(f"{where}: slices differ in size (rows x columns: {sorted(shapes)})")
    ps = first.pixel_spacing
    for f in frames:
        if f.pixel_spacing is not None and ps is not None and not np.allclose(f.pixel_spacing, ps, rtol=1e-4, atol=1e-6):
            raise ReaderError(f"{f.label}: Pixel Spacing {list(f.pixel_spacing)} differs from {list(ps)} in {first.label}")
    if ps is None:
        warnings.warn(f"{first.label}: no Pixel Spacing; assuming 1 mm", DicomWarning, stacklevel=4)
        ps = (1.0, 1.0)
    if any(v <= 0 for v in ps):
        raise ReaderError(f"{first.label}: Pixel Spacing must be positive, got {list(ps)}")
    missing = [f for f in frames if f.position is None or f.orientation is None]
    if missing:
        if len(frames) > 1:
            raise ReaderError(f"{missing[0].label}: no Image Position/Orientation (Patient), so the {len(frames)} "
                              "slices cannot be ordered (volrend never orders by file name or Instance Number)")
        warnings.warn(f"{first.label}: no Image Position/Orientation (Patient); placed at the origin with the "
                      "identity direction", DicomWarning, stacklevel=4)
        ds = first.instance.ds
        dz = _first_number(ds.get("SpacingBetweenSlices")) or _first_number(ds.get("SliceThickness")) or 1.0
        return _Geometry([first], np.zeros((1, 3)), np.zeros(1), (ps[1], ps[0], abs(dz)),
                         np.zeros(3), np.eye(3), np.zeros(1))
    iop0 = first.orientation
    for f in frames:
        if np.max(np.abs(f.orientation - iop0)) > 1e-3:
            raise ReaderError(f"{where}: Image Orientation (Patient) varies between slices ({iop0.tolist()} in "
                              f"{first.label}, {f.orientation.tolist()} in {f.label}); not a volume "
                              "(a localizer or a mixed series?)")
    row, col, normal = _orthonormal_axes(iop0, first.label)
    pos = np.array([f.position for f in frames])
    d = pos @ normal
    order = np.argsort(d, kind="stable")
    frames = [frames[i] for i in order]
    pos, d = pos[order], d[order]
    n = len(frames)
    if n == 1:
        ds = first.instance.ds
        dz = _first_number(ds.get("SpacingBetweenSlices")) or _first_number(ds.get("SliceThickness")) or 1.0
        return _Geometry(frames, pos, d, (ps[1], ps[0], abs(dz)), pos[0],
                         np.column_stack([row, col, normal]), d)
    diffs = np.diff(d)
    dup = np.flatnonzero(diffs < 1e-3 * min(ps))
    if dup.size:
        a, b = frames[dup[0]], frames[dup[0] + 1]
        raise ReaderError(f"{where}: {a.label} and {b.label} lie at the same position along the slice normal "
                          f"({d[dup[0]]:.3f} mm); several acquisitions in one series are not a single volume")
    # In-plane offsets of each slice from the first (mm along row and column).
    rel = pos - pos[0]
    inplane = np.column_stack([rel @ row, rel @ col])
    slice_axis = normal  # world direction of one slice step, per mm along the normal
    if np.max(np.abs(inplane)) > 1e-3 * min(ps):
        t = d - d[0]
        slope_ = (inplane.T @ t) / (t @ t)
        if np.max(np.abs(inplane - np.outer(t, slope_))) > 0.05 * min(ps):
            raise ReaderError(f"{where}: slice positions do not lie on a line (largest in-plane offset "
                              f"{np.max(np.abs(inplane)):.3f} mm); cannot build a regular volume")
        # gantry tilt: the slices step along a line at an angle to their normal; the
        # volume keeps that sheared (skewed) grid, with no resampling
        slice_axis = normal + slope_[0] * row + slope_[1] * col
    median = float(np.median(diffs))
    tol = max(1e-3, 0.01 * median)
    uneven = np.flatnonzero(np.abs(diffs - median) > tol)
    if uneven.size:
        gaps = []
        for i in uneven[:5]:
            gap = diffs[i]
            note = (f", about {int(round(gap / median)) - 1} slice(s) missing" if gap > 1.5 * median else "")
            gaps.append(f"{gap:.3f} mm between {_short(frames[i])} (at {d[i]:.3f} mm) and {_short(frames[i + 1])} "
                        f"(at {d[i + 1]:.3f} mm), expected {median:.3f} mm{note}")
        more = f" (and {uneven.size - 5} more)" if uneven.size > 5 else ""
        detail = "; ".join(gaps) + more
        if strict:
            raise ReaderError(f"{where}: missing or unevenly spaced slices: {detail}; strict mode refuses to resample")
        span = d[-1] - d[0]
        m = int(round(span / median)) + 1
        grid_d = d[0] + np.linspace(0.0, span, m)
        warnings.warn(f"{where}: missing or unevenly spaced slices: {detail}; resampled onto {m} slices "
                      f"{span / (m - 1):.3f} mm apart by linear interpolation", DicomWarning, stacklevel=4)
        spacing_z = span / (m - 1)
    else:
        grid_d = d.copy()
        spacing_z = (d[-1] - d[0]) / (n - 1)
    origin = pos[0]
    stretch = float(np.linalg.norm(slice_axis))  # 1 / cos(tilt)
    return _Geometry(frames, pos, d, (ps[1], ps[0], float(spacing_z) * stretch), origin,
                     np.column_stack([row, col, slice_axis / stretch]), grid_d)


# --------------------------------------------------------------------------- pixels
def _check_decoders(instances: list):
    from pydicom.pixels import get_decoder

    for inst in instances:
        meta = getattr(inst.ds, "file_meta", None)
        ts = getattr(meta, "TransferSyntaxUID", None)
        if ts is None:
            continue
        try:
            decoder = get_decoder(ts)
        except NotImplementedError:
            raise ReaderError(f"{inst.path}: transfer syntax {ts} ({getattr(ts, 'name', ts)}) is not supported "
                              "for pixel data") from None
        if not decoder.is_available:
            raise ReaderError(f"{inst.path}: pixel data is compressed as {ts.name} and no decoder for it is "
                              f"installed; {JPEG_EXTRA_HINT}")


def _pixels(inst: _Instance) -> np.ndarray:
    """Stored values, shape (frames, rows, columns)."""
    ds = inst.ds
    spp = int(ds.get("SamplesPerPixel", 1) or 1)
    if spp != 1:
        raise ReaderError(f"{inst.path}: {spp} samples per pixel ({ds.get('PhotometricInterpretation')}); "
                          "volrend reads grayscale images only")
    try:
        arr = ds.pixel_array
    except (RuntimeError, NotImplementedError) as exc:
        if "missing dependencies" in str(exc) or "plugin" in str(exc).lower():
            raise ReaderError(f"{inst.path}: no decoder for {ds.file_meta.TransferSyntaxUID.name}; "
                              f"{JPEG_EXTRA_HINT}") from exc
        raise ReaderError(f"{inst.path}: pixel data cannot be decoded ({exc})") from exc
    except Exception as exc:
        raise ReaderError(f"{inst.path}: corrupt or truncated pixel data ({exc})") from exc
    arr = np.asarray(arr)
    rows, cols = int(ds.Rows), int(ds.Columns)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.shape[1:] != (rows, cols):
        raise ReaderError(f"{inst.path}: decoded pixel data has shape {arr.shape}, expected (frames, {rows}, {cols})")
    return arr


def _stored_range(ds) -> tuple:
    bits = int(ds.get("BitsStored", ds.get("BitsAllocated", 16)) or 16)
    if int(ds.get("PixelRepresentation", 0) or 0):
        return (-(2.0 ** (bits - 1)), 2.0 ** (bits - 1) - 1)
    return (0.0, 2.0 ** bits - 1)


def _units(ds, modality: str) -> str:
    rtype = str(ds.get("RescaleType", "") or "").strip()
    if modality == "CT":
        return "HU" if rtype in ("", "HU") else rtype
    if modality == "RTDOSE":
        return {"GY": "Gy", "RELATIVE": "relative"}.get(str(ds.get("DoseUnits", "")).upper(), str(ds.get("DoseUnits", "")))
    if modality == "PT" and "Units" in ds:
        return str(ds.Units)
    return "" if rtype in ("", "US") else rtype


def load_dicom(path, series: str | None = None, strict: bool = False) -> Volume:
    """Read a DICOM series into a Volume (see the module docstring for the rules).

    Parameters
    ----------
    path : str, Path, or sequence of them
        A folder (walked recursively), a DICOMDIR, one DICOM file (a multi-frame file
        is a whole volume), or a list of files and folders.
    series : str, optional
        Series Instance UID to load when the input holds several series.
    strict : bool
        Refuse (ReaderError) missing or unevenly spaced slices instead of resampling
        them with a warning (tilted slices are kept as a skewed grid either way).

    Returns
    -------
    Volume or VolumeSeries
        A series (``volrend.series.VolumeSeries``) when the input holds several frames
        per slice position (echoes, b-values, time points, phases) or several Siemens
        mosaics (see ``dicom_series``); otherwise a Volume:
        ``data`` shape (slices, rows, columns) in the stored units after Rescale
        Slope/Intercept (HU for CT); spacing (column spacing, row spacing, slice
        spacing) in mm; origin the position of the first slice's first pixel (LPS,
        mm); direction columns = (row direction, column direction, slice normal).

    Raises
    ------
    ReaderError
        Several series without ``series``; a corrupt file or one without pixel data
        (named); inconsistent geometry; a missing decoder (names the ``jpeg`` extra);
        uneven slices with ``strict``.
    """
    files, where = _collect(path)
    instances = _read_instances(files, where)
    chosen = _choose_series(instances, series, where)
    name = Path(path).name if not isinstance(path, (list, tuple)) else None
    return _volume_from_instances(chosen, where, strict, name)


def _volume_from_instances(chosen: list, where: str, strict: bool, name: str | None) -> Volume:
    """Place, decode and stack the instances of one series (``name`` None: the first file's folder);
    a Siemens mosaic or a 4-D series goes through :func:`dicom_series.load_multi`."""
    total = 0
    for inst in chosen:
        n, rows, cols, spp, _ = _image_shape(inst.ds, inst.path)
        total += n * rows * cols * spp * 8  # the float64 planes the stack is built from
    require_memory(where, f"{len(chosen)} DICOM instance(s) of the series, in 64-bit values,", total)
    frames = []
    for inst in chosen:
        inst.frames = _frames_of(inst)
        frames.extend(inst.frames)
    if name is None:
        name = chosen[0].path.parent.name
    from .dicom_series import load_multi  # Siemens mosaics and 4-D series (several frames per position)

    multi = load_multi(chosen, frames, where, bool(strict), name)
    if multi is not None:
        return multi
    return _assemble_volume(chosen, frames, where, bool(strict), name)


def _assemble_volume(chosen: list, frames: list, where: str, strict: bool, name: str) -> Volume:
    """One Volume from the frames of ``chosen`` instances: place, check, decode, stack."""
    modality = chosen[0].modality
    geom = _geometry(frames, where, bool(strict))
    _check_decoders(chosen)
    # Decode every file before assembling anything.
    decoded = {}
    for inst in {id(f.instance): f.instance for f in geom.order}.values():
        arr = _pixels(inst)
        expected = len(inst.frames)
        if arr.shape[0] != expected:
            raise ReaderError(f"{inst.path}: decoded {arr.shape[0]} frames, the header says {expected}")
        decoded[id(inst)] = arr
    planes = []
    windows = []
    for k, f in enumerate(geom.order):
        ds = f.instance.ds
        stored = decoded[id(f.instance)][0 if f.index is None else f.index].astype(np.float64)
        value = stored * f.slope + f.intercept
        window = f.window
        if str(ds.get("PhotometricInterpretation", "")).strip() == "MONOCHROME1":
            lo, hi = (np.array(_stored_range(ds)) * f.slope + f.intercept)
            value = (lo + hi) - value
            if window is not None:
                window = ((lo + hi) - window[0], window[1])
        if window is not None:
            windows.append(window)
        planes.append(value)
    stack = np.stack(planes)
    if len(geom.grid_d) != len(geom.d) or not np.array_equal(geom.grid_d, geom.d):
        idx = np.clip(np.searchsorted(geom.d, geom.grid_d, side="right") - 1, 0, len(geom.d) - 2)
        t = ((geom.grid_d - geom.d[idx]) / (geom.d[idx + 1] - geom.d[idx]))[:, None, None]
        stack = stack[idx] * (1 - t) + stack[idx + 1] * t
    first_ds = geom.order[0].instance.ds
    if name is None:
        name = geom.order[0].instance.path.parent.name
    try:
        return Volume(stack, spacing=geom.spacing, origin=tuple(geom.origin), direction=geom.direction,
                      units=_units(first_ds, modality), modality=modality,
                      default_window=windows[0] if windows else None, name=name,
                      description=chosen[0].description, source=source_attributes(first_ds))
    except VolumeError as exc:
        raise ReaderError(f"{where}: {exc}") from exc


# --------------------------------------------------------------------------- in memory
SOURCE_KEYWORDS = (
    "PatientName", "PatientID", "PatientBirthDate", "PatientSex", "IssuerOfPatientID",
    "StudyInstanceUID", "StudyDate", "StudyTime", "StudyID", "AccessionNumber", "ReferringPhysicianName",
    "StudyDescription", "SeriesInstanceUID", "SeriesNumber", "SeriesDescription", "Modality",
    "FrameOfReferenceUID", "SOPClassUID", "BodyPartExamined", "Laterality", "SpecificCharacterSet",
)
"""The attributes :func:`source_attributes` copies from a source series' first slice."""


def source_attributes(ds) -> dict:
    """The patient, study and series attributes of ``ds`` that a derived series needs.

    Parameters
    ----------
    ds : pydicom.Dataset
        An image of the source series (the first slice in slice order).

    Returns
    -------
    dict
        ``{keyword: str}`` for each of :data:`SOURCE_KEYWORDS` present and non-empty in
        ``ds`` (multi-valued attributes joined with ``\\``); the Volume stores it read-only
        as ``Volume.source``.
    """
    out = {}
    for keyword in SOURCE_KEYWORDS:
        value = ds.get(keyword)
        if value is None or value == "":
            continue
        if isinstance(value, (list, tuple)) or type(value).__name__ == "MultiValue":
            value = "\\".join(str(v) for v in value)
        out[keyword] = str(value)
    return out


def load_dicom_datasets(datasets, series: str | None = None, strict: bool = False, where: str = "datasets",
                        name: str = "") -> Volume:
    """Build a Volume from DICOM datasets in memory (what WADO-RS returns).

    The same rules as :func:`load_dicom` (grouping, slice placement, spacing checks,
    decoding, rescaling) apply; only the collection of files is skipped.

    Parameters
    ----------
    datasets : sequence of pydicom.Dataset
        Complete instances with pixel data (and ``file_meta.TransferSyntaxUID`` when
        the pixel data are compressed).
    series : str, optional
        Series Instance UID to use when the datasets hold several series.
    strict : bool
        Refuse missing or unevenly spaced slices instead of resampling them.
    where : str
        What the datasets are, for error messages (e.g. the DICOMweb series URL).
    name : str
        The Volume's name (default: ``where``).

    Returns
    -------
    Volume
        As from :func:`load_dicom`, with ``source`` holding the series' patient, study
        and series attributes (:func:`source_attributes`).

    Raises
    ------
    ReaderError
        No datasets; an instance without pixel data; several series without
        ``series``; geometry that does not make a volume (a single image without a
        position, Secondary Capture, colour images); a missing decoder.
    """
    instances = []
    for n, ds in enumerate(datasets):
        label = Path(str(ds.get("SOPInstanceUID", "") or f"instance {n + 1}"))
        if "PixelData" not in ds and "FloatPixelData" not in ds and "DoubleFloatPixelData" not in ds:
            raise ReaderError(f"{where}: instance {label} has no pixel data")
        uid = str(ds.get("SeriesInstanceUID", "") or _NO_SERIES)
        instances.append(_Instance(label, ds, uid, str(ds.get("SeriesDescription", "") or ""),
                                   str(ds.get("Modality", "") or "")))
    if not instances:
        raise ReaderError(f"{where}: no DICOM instances")
    chosen = _choose_series(instances, series, where)
    return _volume_from_instances(chosen, where, bool(strict), name or where)


READER = ReaderSpec(
    name="dicom",
    load=load_dicom,
    patterns=("*.dcm", "*.dicom", "DICOMDIR"),
    sniff=sniff,
    options=("series", "strict"),
    folders=True,
    description="DICOM series (folder, DICOMDIR or file; pydicom), sorted by slice position",
)
