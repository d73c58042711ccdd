"""Siemens mosaics and 4-D DICOM series, for the DICOM reader (``dicom.load_dicom``).

**Mosaics.**  Siemens stores a whole EPI volume (fMRI, DWI) in one 2-D image: the
ImageType contains ``MOSAIC`` and the private CSA image header (read with nibabel's
``nibabel.nicom.csareader``, a maintained parser) gives ``NumberOfImagesInMosaic``
``n`` and ``SliceNormalVector``.  The tiles lie on a square grid of
``ceil(sqrt(n))`` tiles a side, left to right then top to bottom, each
``Rows / grid`` by ``Columns / grid`` pixels; tile *k* is slice *k*.  Image Position
(Patient) is that of the top-left pixel of the *whole* mosaic, so the first slice's
first pixel is shifted by half the unused width along the row direction and half the
unused height along the column direction::

    origin = IPP + row * dc * (Columns - tile_columns) / 2 + col * dr * (Rows - tile_rows) / 2

(``dr, dc`` = Pixel Spacing).  Slice *k* lies at ``origin + k * dz * normal`` with the
CSA ``SliceNormalVector`` as ``normal`` (so slices descending along ``row x column``
are kept in storage order with a reversed third axis) and ``dz`` the Spacing Between
Slices (else Slice Thickness).

**4-D series.**  Several frames at each slice position (DWI directions, echoes, time
points, cardiac phases; or several mosaics) are grouped into frames by the first of
these that tells them apart: b-value (with the gradient direction), echo time,
trigger time, temporal position, acquisition number, acquisition time; failing all,
the Instance Number order at each position.  Each frame is read like an ordinary
series and the result is a :class:`volrend.series.VolumeSeries`.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from volrend.errors import ReaderError, VolumeError
from volrend.series import VolumeSeries
from volrend.volume import Volume

from . import dicom as _d


# --------------------------------------------------------------------------- CSA header
def _csareader():
    with warnings.catch_warnings():  # nibabel.nicom warns that its DICOM *wrappers* are experimental
        warnings.simplefilter("ignore")
        from nibabel.nicom import csareader
    return csareader


def _csa_image_header(ds, label):
    """The CSA image header dict of a Siemens dataset, or None when it has none."""
    csa = _csareader()
    try:
        return csa.get_csa_header(ds, "image")
    except (csa.CSAError, ValueError, KeyError, IndexError, TypeError) as exc:
        raise ReaderError(f"{label}: the Siemens CSA image header cannot be read ({exc}); "
                          "the file may be damaged or anonymised too far") from None


def is_mosaic(ds) -> bool:
    """True for a Siemens mosaic: ImageType contains MOSAIC (the CSA header then has the tile count)."""
    image_type = ds.get("ImageType") or []
    if isinstance(image_type, str):
        image_type = image_type.split("\\")
    return any(str(v).strip().upper() == "MOSAIC" for v in image_type)


def mosaic_slice_count(ds) -> int | None:
    """``NumberOfImagesInMosaic`` of a mosaic (CSA header, else tag (0019,100A)); None otherwise."""
    if not is_mosaic(ds):
        return None
    try:
        hdr = _csareader().get_csa_header(ds, "image")
        n = _csareader().get_n_mosaic(hdr) if hdr else None
    except Exception:  # the series listing never fails on a damaged private header
        n = None
    if n is None and (0x0019, 0x100A) in ds:
        n = ds[0x0019, 0x100A].value
    try:
        return int(n) if n else None
    except (TypeError, ValueError):
        return None


def mosaic_geometry(ds, label: str) -> dict:
    """Tile layout and geometry of a mosaic from its headers.

    Returns
    -------
    dict
        ``slices`` n, ``grid`` tiles a side, ``tile`` (rows, columns), ``spacing``
        (column, row, slice) mm, ``origin`` (3,) LPS mm of slice 0's first pixel,
        ``direction`` 3x3 (columns: row direction, column direction, slice normal).

    Raises
    ------
    ReaderError
        No tile count, a tile grid that does not divide the image, missing or
        inconsistent orientation.
    """
    hdr = _csa_image_header(ds, label)
    csa = _csareader()
    n = csa.get_n_mosaic(hdr) if hdr else None
    if n is None and (0x0019, 0x100A) in ds:
        n = ds[0x0019, 0x100A].value
    if not n:
        raise ReaderError(f"{label}: a Siemens mosaic without NumberOfImagesInMosaic (CSA header or tag "
                          "(0019,100A)); the tiles cannot be separated")
    n = int(n)
    grid = int(math.ceil(math.sqrt(n)))
    rows, cols = int(ds.Rows), int(ds.Columns)
    if rows % grid or cols % grid:
        raise ReaderError(f"{label}: mosaic of {rows} x {cols} pixels does not split into the {grid} x {grid} tile "
                          f"grid of its {n} slices; the file is cropped or not a Siemens mosaic")
    tr, tc = rows // grid, cols // grid
    iop = _d._float_list(ds.get("ImageOrientationPatient"), 6)
    ipp = _d._float_list(ds.get("ImagePositionPatient"), 3)
    ps = _d._float_list(ds.get("PixelSpacing"), 2)
    if iop is None or ipp is None or ps is None:
        raise ReaderError(f"{label}: mosaic lacks Image Orientation/Position (Patient) or Pixel Spacing")
    row, col, cross = _d._orthonormal_axes(np.array(iop), label)
    normal = csa.get_slice_normal(hdr) if hdr else None
    if normal is None:
        normal = cross
    normal = np.asarray(normal, dtype=np.float64)
    if np.linalg.norm(normal) < 1e-6:
        raise ReaderError(f"{label}: the CSA SliceNormalVector is zero")
    normal = normal / np.linalg.norm(normal)
    if abs(abs(normal @ cross) - 1.0) > 1e-3:
        raise ReaderError(f"{label}: the CSA SliceNormalVector {normal.round(5).tolist()} is not perpendicular to "
                          f"the image plane (row x column = {cross.round(5).tolist()})")
    normal = np.sign(normal @ cross) * cross  # exactly perpendicular; sign from the CSA header
    dz = _d._first_number(ds.get("SpacingBetweenSlices")) or _d._first_number(ds.get("SliceThickness"))
    if not dz or dz <= 0:
        warnings.warn(f"{label}: mosaic states neither Spacing Between Slices nor Slice Thickness; assuming 1 mm",
                      _d.DicomWarning, stacklevel=3)
        dz = 1.0
    origin = np.array(ipp) + row * ps[1] * (cols - tc) / 2.0 + col * ps[0] * (rows - tr) / 2.0
    return {"slices": n, "grid": grid, "tile": (tr, tc), "spacing": (ps[1], ps[0], float(dz)),
            "origin": origin, "direction": np.column_stack([row, col, normal])}


def unmosaic(image: np.ndarray, slices: int, grid: int) -> np.ndarray:
    """Cut a mosaic image (rows, columns) into its tiles, shape (slices, rows/grid, columns/grid)."""
    rows, cols = image.shape
    tr, tc = rows // grid, cols // grid
    tiles = image.reshape(grid, tr, grid, tc).transpose(0, 2, 1, 3).reshape(grid * grid, tr, tc)
    return np.ascontiguousarray(tiles[:slices])


def _mosaic_volume(inst, name: str) -> Volume:
    label = str(inst.path)
    geo = mosaic_geometry(inst.ds, label)
    _d._check_decoders([inst])
    arr = _d._pixels(inst)
    if arr.shape[0] != 1:
        raise ReaderError(f"{label}: a mosaic with {arr.shape[0]} frames; one mosaic image per file is expected")
    frame = inst.frames[0]
    value = unmosaic(arr[0], geo["slices"], geo["grid"]).astype(np.float64) * frame.slope + frame.intercept
    ds = inst.ds
    try:
        return Volume(value, spacing=geo["spacing"], origin=tuple(geo["origin"]), direction=geo["direction"],
                      units=_d._units(ds, inst.modality), modality=inst.modality, default_window=frame.window,
                      name=name, description=inst.description)
    except VolumeError as exc:
        raise ReaderError(f"{label}: {exc}") from exc


# --------------------------------------------------------------------------- what tells frames apart
def _b_value(frame):
    ds = frame.instance.ds
    b = _d._first_number(_d._group_value(ds, frame.index, "MRDiffusionSequence", "DiffusionBValue"))
    g = None
    seq = _d._group_value(ds, frame.index, "MRDiffusionSequence", "DiffusionGradientDirectionSequence")
    if seq is not None and len(seq):
        g = _d._float_list(seq[0].get("DiffusionGradientOrientation"), 3)
    if b is None and str(ds.get("Manufacturer", "")).upper().startswith("SIEMENS"):
        hdr = _csa_image_header(ds, str(frame.instance.path))
        if hdr:
            csa = _csareader()
            b = csa.get_b_value(hdr)
            vec = csa.get_g_vector(hdr)
            g = None if vec is None else [float(v) for v in vec]
    if b is None:
        return None
    g = tuple(round(v, 4) for v in g) if g is not None else None
    detail = {"b_value": float(b)}
    if g is not None:
        detail["gradient"] = list(g)
    return (float(b), g), float(b), detail


def _number_key(sequence, attr, top, detail_name):
    def key(frame):
        ds = frame.instance.ds
        v = _d._first_number(_d._group_value(ds, frame.index, sequence, attr)) if sequence else None
        if v is None:
            v = _d._first_number(ds.get(top))
        if v is None:
            return None
        return v, v, {detail_name: v}
    return key


def _clock(text) -> float | None:
    """Seconds since midnight of a DICOM TM value ``HHMMSS.ffffff``."""
    t = str(text or "").strip()
    if len(t) < 2 or not t.replace(".", "").isdigit():
        return None
    hh, mm = int(t[:2]), int(t[2:4] or 0)
    ss = float(t[4:] or 0)
    return 3600 * hh + 60 * mm + ss


def _time_key(frame):
    ds = frame.instance.ds
    t = _clock(ds.get("AcquisitionTime")) if "AcquisitionTime" in ds else _clock(ds.get("ContentTime"))
    if t is None:
        return None
    return t, t, {}


_KEYS = (
    ("b-value", _b_value),
    ("echo time", _number_key("MREchoSequence", "EffectiveEchoTime", "EchoTime", "echo_time")),
    ("trigger time", _number_key("CardiacSynchronizationSequence", "NominalCardiacTriggerDelayTime", "TriggerTime",
                                 "trigger_time")),
    ("temporal position", _number_key("FrameContentSequence", "TemporalPositionIndex", "TemporalPositionIdentifier",
                                      "temporal_position")),
    ("acquisition", _number_key(None, None, "AcquisitionNumber", "acquisition")),
    ("time", _time_key),
)


def _positions(frames) -> np.ndarray | None:
    """Each frame's position along the common slice normal (mm), or None when not all are placed."""
    if any(f.position is None or f.orientation is None for f in frames):
        return None
    iop = frames[0].orientation
    if any(np.max(np.abs(f.orientation - iop)) > 1e-3 for f in frames):
        return None  # the ordinary reader explains varying orientation
    _, _, normal = _d._orthonormal_axes(iop, frames[0].label)
    return np.array([f.position @ normal for f in frames])


def _slots(d: np.ndarray, tol: float) -> np.ndarray:
    """Slice-position slot of each frame (positions within ``tol`` share a slot)."""
    order = np.argsort(d, kind="stable")
    slot = np.empty(len(d), dtype=int)
    current, last = -1, None
    for i in order:
        if last is None or d[i] - last > tol:
            current += 1
        slot[i] = current
        last = d[i]
    return slot


def _split(frames, slot):
    """Frame groups by the first key that tells the frames at each position apart, or None."""
    nslots = slot.max() + 1
    for axis, key_fn in _KEYS:
        keyed = [key_fn(f) for f in frames]
        if any(k is None for k in keyed):
            continue
        groups = {}
        for f, s, (key, label, detail) in zip(frames, slot, keyed):
            groups.setdefault(key, (label, detail, []))[2].append((s, f))
        if len(groups) < 2:
            continue
        ok = all(len(members) == nslots and len({s for s, _ in members}) == nslots
                 for _, _, members in groups.values())
        if ok:
            ordered = sorted(groups.items(), key=lambda kv: (kv[1][0], str(kv[0])))
            if axis == "time":
                t0 = ordered[0][1][0]
                ordered = [(k, (round(1e3 * (lab - t0), 3), det, m)) for k, (lab, det, m) in ordered]
            return axis, [(lab, det, [f for _, f in sorted(m, key=lambda sm: sm[0])]) for _, (lab, det, m) in ordered]
    # Instance Number order at each position, when every position has the same count of distinct numbers
    per_slot = {}
    for f, s in zip(frames, slot):
        inst_no = _d._first_number(f.instance.ds.get("InstanceNumber"))
        per_slot.setdefault(s, []).append((inst_no, f))
    counts = {len(v) for v in per_slot.values()}
    if len(counts) != 1 or any(n is None for v in per_slot.values() for n, _ in v) or \
            any(len({n for n, _ in v}) != len(v) for v in per_slot.values()):
        return None
    m = counts.pop()
    ranked = [sorted(per_slot[s], key=lambda nf: (nf[0], nf[1].index or 0)) for s in range(nslots)]
    return "index", [(k, {}, [ranked[s][k][1] for s in range(nslots)]) for k in range(m)]


def load_multi(chosen: list, frames: list, where: str, strict: bool, name: str):
    """A VolumeSeries (or one mosaic Volume) when ``chosen`` is a mosaic or 4-D series, else None.

    Parameters
    ----------
    chosen : list of dicom._Instance
        The instances of the one series being read (their ``frames`` filled in).
    frames : list of dicom._Frame
        All their 2-D frames.
    where : str
        The input, for messages.
    strict : bool
        As ``load_dicom``: refuse resampling.
    name : str
        Name for the volumes.

    Returns
    -------
    Volume, VolumeSeries or None
        None for an ordinary series (one frame per slice position), which the caller
        reads as before.

    Raises
    ------
    ReaderError
        Mixed mosaic and plain images; frames at one position that nothing tells apart
        (the message says what was tried); frames on different grids.
    """
    mosaics = [inst for inst in chosen if is_mosaic(inst.ds)]
    if mosaics:
        if len(mosaics) != len(chosen):
            raise ReaderError(f"{where}: the series mixes {len(mosaics)} Siemens mosaic image(s) with "
                              f"{len(chosen) - len(mosaics)} ordinary one(s); choose the files of one kind")
        return _mosaic_series(chosen, where, name)
    if len(frames) < 2:
        return None
    d = _positions(frames)
    if d is None:
        return None
    ps = frames[0].pixel_spacing or (1.0, 1.0)
    slot = _slots(d, 1e-3 * min(ps))
    if slot.max() + 1 == len(frames):
        return None  # one frame per position: an ordinary volume
    split = _split(frames, slot)
    if split is None:
        first_dup = np.flatnonzero(np.bincount(slot) > 1)[0]
        a, b = [f for f, s in zip(frames, slot) if s == first_dup][:2]
        raise ReaderError(f"{where}: {a.label} and {b.label} lie at the same position along the slice normal "
                          f"({d[frames.index(a)]:.3f} mm), and neither b-value, echo time, trigger time, temporal "
                          "position, acquisition number/time nor distinct Instance Numbers split the series into "
                          "frames with one slice per position; remove the duplicates or read the acquisitions "
                          "as separate series")
    axis, groups = split
    volumes, labels, details = [], [], []
    for label, detail, group_frames in groups:
        insts = list({id(f.instance): f.instance for f in group_frames}.values())
        volumes.append(_d._assemble_volume(insts, group_frames, where, strict, name))
        labels.append(label)
        details.append(detail)
    try:
        return VolumeSeries(tuple(volumes), tuple(labels), axis=axis, name=name, details=tuple(details))
    except VolumeError as exc:
        raise ReaderError(f"{where}: {exc}") from exc


def _mosaic_series(chosen: list, where: str, name: str):
    """Each mosaic file one frame; one file gives a Volume, several a VolumeSeries."""
    volumes = [_mosaic_volume(inst, name) for inst in chosen]
    geo = [mosaic_geometry(inst.ds, str(inst.path)) for inst in chosen]
    detail0 = {"mosaic": f"{geo[0]['grid']}x{geo[0]['grid']} tiles of {geo[0]['tile'][0]}x{geo[0]['tile'][1]}, "
                         f"{geo[0]['slices']} slices"}
    if len(chosen) == 1:
        return VolumeSeries((volumes[0],), (0,), axis="index", name=name, details=(detail0,))
    frames = [inst.frames[0] for inst in chosen]
    split = _split(frames, np.zeros(len(frames), dtype=int))
    if split is None:
        raise ReaderError(f"{where}: {len(chosen)} Siemens mosaics that neither b-value, echo time, trigger time, "
                          "temporal position, acquisition number/time nor Instance Number put in order")
    axis, groups = split
    by_id = {id(inst.frames[0]): v for inst, v in zip(chosen, volumes)}
    ordered = [(lab, det, by_id[id(fs[0])]) for lab, det, fs in groups]
    try:
        return VolumeSeries(tuple(v for _, _, v in ordered), tuple(lab for lab, _, _ in ordered), axis=axis,
                            name=name, details=tuple({**detail0, **det} for _, det, _ in ordered))
    except VolumeError as exc:
        raise ReaderError(f"{where}: mosaics on different grids ({exc}); choose the files of one acquisition") from exc
