"""Write DICOM series from arrays: the bundled sample series and the reader's tests.

A test helper (``tests/``), not part of the installed readers: ``sample_data/make_samples.py``
and the DICOM tests import it.

Two writers:

:func:`write_series`
    One single-frame CT or MR Image Storage file per slice, with the geometry tags
    (Image Position/Orientation Patient, Pixel Spacing) that place every slice in
    patient space, optional Rescale Slope/Intercept and Window Center/Width, and
    optionally RLE Lossless compression (pydicom's own numpy encoder).
:func:`write_enhanced`
    One Enhanced CT/MR multi-frame file whose per-frame functional groups carry each
    frame's position.

Stored values are written as given (unsigned 16-bit when all are >= 0, else signed);
the caller chooses slope and intercept.  UIDs are derived deterministically from
``uid_seed`` so that a regenerated series is byte-identical.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

_SOP_CLASS = {"CT": "1.2.840.10008.5.1.4.1.1.2", "MR": "1.2.840.10008.5.1.4.1.1.4"}
_ENHANCED_SOP_CLASS = {"CT": "1.2.840.10008.5.1.4.1.1.2.1", "MR": "1.2.840.10008.5.1.4.1.1.4.1"}


def _ds_str(value: float) -> str:
    """A Decimal String (at most 16 characters) for ``value``."""
    text = repr(float(value))
    if text.endswith(".0"):
        text = text[:-2]
    if len(text) > 16:
        text = f"{float(value):.10g}"
    return text


def _uid(seed: str, *parts) -> str:
    from pydicom.uid import generate_uid

    return generate_uid(entropy_srcs=[seed, *map(str, parts)])


def _stored(data: np.ndarray) -> tuple[np.ndarray, int]:
    data = np.asarray(data)
    if data.dtype.kind not in "iu":
        raise TypeError(f"stored pixel values must be integers, got dtype {data.dtype}")
    if data.min() >= 0 and data.max() < 2 ** 16:
        return data.astype(np.uint16), 0
    if data.min() >= -(2 ** 15) and data.max() < 2 ** 15:
        return data.astype(np.int16), 1
    raise ValueError("stored pixel values must fit in 16 bits")


def _base_dataset(sop_class: str, sop_uid: str, transfer_syntax: str, modality: str, study_uid: str,
                  series_uid: str, frame_of_reference: str, series_description: str, series_number: int):
    from pydicom.dataset import Dataset, FileMetaDataset

    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = sop_class
    meta.MediaStorageSOPInstanceUID = sop_uid
    meta.TransferSyntaxUID = transfer_syntax
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = sop_class
    ds.SOPInstanceUID = sop_uid
    ds.Modality = modality
    ds.PatientName = "Anonymous^Sample"
    ds.PatientID = "VOLREND-SAMPLE"
    ds.StudyInstanceUID = study_uid
    ds.SeriesInstanceUID = series_uid
    ds.FrameOfReferenceUID = frame_of_reference
    ds.SeriesNumber = series_number
    if series_description:
        ds.SeriesDescription = series_description
    return ds


def _set_pixels(ds, stored: np.ndarray, pixel_rep: int, bits_stored: int, photometric: str, rle: bool,
                frames: int | None):
    from pydicom.uid import RLELossless

    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = photometric
    ds.Rows, ds.Columns = int(stored.shape[-2]), int(stored.shape[-1])
    ds.BitsAllocated = 16
    ds.BitsStored = bits_stored
    ds.HighBit = bits_stored - 1
    ds.PixelRepresentation = pixel_rep
    if frames is not None:
        ds.NumberOfFrames = frames
    if rle:
        ds.compress(RLELossless, stored, encoding_plugin="pydicom")
    else:
        ds.PixelData = np.ascontiguousarray(stored).astype(stored.dtype.newbyteorder("<")).tobytes()


def write_series(folder, data, *, pixel_spacing=(1.0, 1.0), positions=None, slice_spacing=1.0,
                 orientation=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0), origin=(0.0, 0.0, 0.0), modality="CT",
                 slope=1.0, intercept=0.0, window=None, series_description="", photometric="MONOCHROME2",
                 bits_stored=None, rle=False, filenames=None, instance_numbers=None, uid_seed="volrend",
                 series_number=1, slice_thickness=None):
    """Write a stack of slices as a single-frame DICOM series.

    Parameters
    ----------
    folder : str or Path
        Created if missing.
    data : array_like of int, shape (nz, rows, columns)
        Stored pixel values, slice by slice (``data[k, r, c]``).
    pixel_spacing : (row spacing, column spacing), mm
        DICOM Pixel Spacing: distance between rows, then between columns.
    positions : array_like, shape (nz, 3), optional
        Image Position (Patient) of each slice, mm.  Default: ``origin + k *
        slice_spacing * normal`` with ``normal = row x column``.
    slice_spacing : float
        Distance between slices along the normal (mm) when ``positions`` is omitted.
    orientation : 6 floats
        Image Orientation (Patient): row direction then column direction (LPS).
    origin : 3 floats
        Position of the first slice when ``positions`` is omitted.
    modality : {"CT", "MR"}
    slope, intercept : float
        Rescale Slope and Intercept written into each file.
    window : (center, width), optional
        Window Center/Width.
    series_description : str
    photometric : {"MONOCHROME2", "MONOCHROME1"}
    bits_stored : int, optional
        Default 16 (12 when every stored value fits in 12 unsigned bits).
    rle : bool
        Compress with RLE Lossless.
    filenames : sequence of str, optional
        File names, one per slice (default ``IM0000.dcm`` ...).
    instance_numbers : sequence of int, optional
        Instance Number per slice (default 1..nz).
    uid_seed : str
        Seed for the deterministic Study/Series/SOP Instance UIDs.
    series_number : int
    slice_thickness : float, optional
        Slice Thickness tag (informational; readers must not use it for spacing).

    Returns
    -------
    list of Path
        The files written, in slice order.
    """
    from pydicom.uid import ExplicitVRLittleEndian, RLELossless

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    stored, pixel_rep = _stored(data)
    if stored.ndim != 3:
        raise ValueError(f"data must be (nz, rows, columns), got shape {stored.shape}")
    nz = stored.shape[0]
    iop = np.asarray(orientation, dtype=np.float64)
    normal = np.cross(iop[:3], iop[3:])
    if positions is None:
        positions = np.asarray(origin, dtype=np.float64) + np.outer(np.arange(nz) * slice_spacing, normal)
    positions = np.asarray(positions, dtype=np.float64)
    if bits_stored is None:
        bits_stored = 12 if pixel_rep == 0 and stored.max() < 4096 else 16
    filenames = list(filenames) if filenames is not None else [f"IM{k:04d}.dcm" for k in range(nz)]
    instance_numbers = list(instance_numbers) if instance_numbers is not None else list(range(1, nz + 1))
    study_uid = _uid(uid_seed, "study")
    series_uid = _uid(uid_seed, "series", series_number)
    frame_of_reference = _uid(uid_seed, "frame-of-reference")
    sop_class = _SOP_CLASS[modality]
    paths = []
    for k in range(nz):
        ds = _base_dataset(sop_class, _uid(uid_seed, "sop", series_number, k),
                           RLELossless if rle else ExplicitVRLittleEndian, modality, study_uid, series_uid,
                           frame_of_reference, series_description, series_number)
        ds.InstanceNumber = int(instance_numbers[k])
        ds.ImagePositionPatient = [_ds_str(v) for v in positions[k]]
        ds.ImageOrientationPatient = [_ds_str(v) for v in iop]
        ds.PixelSpacing = [_ds_str(v) for v in pixel_spacing]
        if slice_thickness is not None:
            ds.SliceThickness = _ds_str(slice_thickness)
        ds.RescaleSlope = _ds_str(slope)
        ds.RescaleIntercept = _ds_str(intercept)
        if modality == "CT":
            ds.RescaleType = "HU"
        if window is not None:
            ds.WindowCenter = _ds_str(window[0])
            ds.WindowWidth = _ds_str(window[1])
        _set_pixels(ds, stored[k], pixel_rep, bits_stored, photometric, rle, None)
        path = folder / filenames[k]
        ds.save_as(path, enforce_file_format=True)
        paths.append(path)
    return paths


def write_enhanced(path, data, *, pixel_spacing=(1.0, 1.0), positions=None, slice_spacing=1.0,
                   orientation=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0), origin=(0.0, 0.0, 0.0), modality="MR",
                   slope=1.0, intercept=0.0, window=None, series_description="", rle=False,
                   uid_seed="volrend-enhanced", frame_order=None):
    """Write a stack of slices as one Enhanced CT/MR multi-frame file.

    Geometry lives in the functional groups: Pixel Measures, Plane Orientation and
    Pixel Value Transformation (and Frame VOI LUT when ``window`` is given) in the
    shared group, Plane Position per frame.

    Parameters
    ----------
    path : str or Path
    data : array_like of int, shape (nframes, rows, columns)
        Stored values of each frame, in slice order.
    frame_order : sequence of int, optional
        Permutation of the slices as frames are stored in the file (default as given);
        positions follow their slices.
    Other parameters
        As :func:`write_series`.

    Returns
    -------
    Path
    """
    from pydicom.dataset import Dataset
    from pydicom.sequence import Sequence
    from pydicom.uid import ExplicitVRLittleEndian, RLELossless

    path = Path(path)
    stored, pixel_rep = _stored(data)
    n = stored.shape[0]
    iop = np.asarray(orientation, dtype=np.float64)
    normal = np.cross(iop[:3], iop[3:])
    if positions is None:
        positions = np.asarray(origin, dtype=np.float64) + np.outer(np.arange(n) * slice_spacing, normal)
    positions = np.asarray(positions, dtype=np.float64)
    order = list(frame_order) if frame_order is not None else list(range(n))
    ds = _base_dataset(_ENHANCED_SOP_CLASS[modality], _uid(uid_seed, "sop"),
                       RLELossless if rle else ExplicitVRLittleEndian, modality, _uid(uid_seed, "study"),
                       _uid(uid_seed, "series"), _uid(uid_seed, "for"), series_description, 1)
    ds.InstanceNumber = 1
    shared = Dataset()
    measures = Dataset()
    measures.PixelSpacing = [_ds_str(v) for v in pixel_spacing]
    measures.SliceThickness = _ds_str(slice_spacing)
    shared.PixelMeasuresSequence = Sequence([measures])
    plane = Dataset()
    plane.ImageOrientationPatient = [_ds_str(v) for v in iop]
    shared.PlaneOrientationSequence = Sequence([plane])
    transform = Dataset()
    transform.RescaleSlope = _ds_str(slope)
    transform.RescaleIntercept = _ds_str(intercept)
    transform.RescaleType = "HU" if modality == "CT" else "US"
    shared.PixelValueTransformationSequence = Sequence([transform])
    if window is not None:
        voi = Dataset()
        voi.WindowCenter = _ds_str(window[0])
        voi.WindowWidth = _ds_str(window[1])
        shared.FrameVOILUTSequence = Sequence([voi])
    ds.SharedFunctionalGroupsSequence = Sequence([shared])
    per_frame = []
    for k in order:
        item = Dataset()
        pos = Dataset()
        pos.ImagePositionPatient = [_ds_str(v) for v in positions[k]]
        item.PlanePositionSequence = Sequence([pos])
        per_frame.append(item)
    ds.PerFrameFunctionalGroupsSequence = Sequence(per_frame)
    _set_pixels(ds, stored[order], pixel_rep, 16, "MONOCHROME2", rle, n)
    ds.save_as(path, enforce_file_format=True)
    return path
