"""Rendered views as DICOM: Secondary Capture instances in a new series of the source study.

``volrend render ... -o view.dcm`` writes each rendered image as a Secondary Capture
Image Storage instance built with highdicom; a turntable (``--frames N -o views.dcm``)
becomes a *series of single-frame instances* ``views_000.dcm``, ``views_001.dcm`` ...
(one per view, Instance Number 1..N), not one multi-frame instance, because:

* Secondary Capture Image Storage (1.2.840.10008.5.1.4.1.1.7) is the one class every
  archive stores and every reading station shows; the multi-frame true-colour class is
  not universally supported, and some archives refuse it on STOW;
* each view carries its own view angles (Derivation Description, Image Comments) and
  patient orientation in its own header, so a reading station can page through the
  turntable as a stack or show one view alone.

The new series joins the source study: patient and study modules are copied from
``Volume.source`` (the DICOM reader's capture of the source series), Modality is the
source's (so the views hang with the CT or MR they came from), Conversion Type is WSD
(workstation), and the series and instance UIDs are new.  The source's Frame of
Reference UID is not copied: the Secondary Capture IOD has no Frame of Reference module
(a rendered view has no patient coordinates per pixel; dciodvfy flags it), so the
Derivation Description names the source series instead.  The Series Description and
the Derivation Description name what was rendered: preset, window, blend mode, view.
An input that is not DICOM gives a new study without patient data (and a warning).
"""

from __future__ import annotations

import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from volrend.errors import VolrendError

SC_IMAGE_STORAGE = "1.2.840.10008.5.1.4.1.1.7"
MANUFACTURER = "volrend"
SUFFIXES = (".dcm", ".dicom")
PATIENT_STUDY_KEYWORDS = ("PatientName", "PatientID", "IssuerOfPatientID", "PatientBirthDate", "PatientSex",
                          "StudyDate", "StudyTime", "StudyID", "AccessionNumber", "ReferringPhysicianName",
                          "StudyDescription")
"""What is copied from ``Volume.source`` besides the Study Instance UID (patient and study modules)."""
DERIVATION_CODES = {"mip": "MaximumIntensityProjection", "minip": "MinimumIntensityProjection"}
"""Blend mode → DCM code name (CID 7203) of the Derivation Code; others are "Volume rendering"."""


class DicomOutputError(VolrendError):
    """The rendered views cannot be written as DICOM."""


@dataclass(frozen=True)
class RenderedView:
    """What one rendered image shows, for its DICOM header.

    Parameters
    ----------
    preset : str
        Classification and shading preset name (``ct-skin-bone``).
    window : (float, float)
        Window level and width the preset was moved to, in the volume's units (HU).
    blend : str
        Blend mode (``composite``; ``mip`` etc. where the renderer has them).
    azimuth, elevation : float
        View angles in degrees about the up axis and the right axis.
    camera : volrend.camera.Camera
        The camera, for the Patient Orientation of rows and columns.
    units : str
        The volume's value units, printed with the window.
    """

    preset: str
    window: tuple
    blend: str
    azimuth: float
    elevation: float
    camera: object
    units: str = ""


def is_dicom_output(path) -> bool:
    """True when ``path`` names a DICOM output (``.dcm`` or ``.dicom``)."""
    return Path(path).suffix.lower() in SUFFIXES


# ------------------------------------------------------------------ orientation
_LETTERS = (("L", "R"), ("P", "A"), ("H", "F"))  # +x, -x; +y, -y; +z, -z in LPS


def orientation_letters(vector) -> str:
    """DICOM patient-orientation letters of an LPS direction, strongest component first.

    Parameters
    ----------
    vector : 3 floats
        A direction in patient coordinates (LPS).

    Returns
    -------
    str
        E.g. ``"L"`` for +x, ``"FP"`` for mostly feet with some posterior; components
        under 0.25 of the length are left out.
    """
    v = np.asarray(vector, dtype=np.float64)
    v = v / np.linalg.norm(v)
    order = np.argsort(-np.abs(v), kind="stable")
    letters = [(_LETTERS[a][0] if v[a] > 0 else _LETTERS[a][1]) for a in order if abs(v[a]) >= 0.25]
    return "".join(letters)


def patient_orientation(camera) -> tuple:
    """Patient Orientation (0020,0020) of a rendered image: (along a row, down a column).

    Image row 0 is the top of the picture; columns run along the camera's right vector
    and rows down its up vector.
    """
    _, right, up = camera.basis()
    return (orientation_letters(right), orientation_letters(-up))


# ------------------------------------------------------------------ descriptions
def _number(v: float) -> str:
    return f"{float(v):.6g}"


def series_description(views, source, total: int | None = None) -> str:
    """Series Description (LO, at most 64 characters) naming what the series shows."""
    v = views[0]
    total = len(views) if total is None else total
    level, width = v.window
    text = f"VR {v.preset} {v.blend} W{_number(width)}/L{_number(level)}"
    text += f" {total} views" if total > 1 else f" az{_number(v.azimuth)} el{_number(v.elevation)}"
    return text[:64]


def derivation_description(view, source, total: int, index: int) -> str:
    """Derivation Description (ST) of one view: source series, preset, window, blend, view."""
    level, width = view.window
    units = f" {view.units}" if view.units else ""
    src = ""
    if source:
        desc = source.get("SeriesDescription", "")
        src = f" of {source.get('Modality', '')} series {source.get('SeriesInstanceUID', '?')}" + (
            f" ({desc})" if desc else "")
    projection = "orthographic" if view.camera.parallel_projection else f"perspective {view.camera.view_angle:g} deg"
    text = (f"Volume rendering (volrend, Levoy ray casting){src}: preset {view.preset}, window level "
            f"{_number(level)} width {_number(width)}{units}, blend mode {view.blend}, view {index + 1} of {total} "
            f"azimuth {_number(view.azimuth)} elevation {_number(view.elevation)} degrees, {projection}")
    return text[:1024]


# ------------------------------------------------------------------ datasets
def secondary_captures(frames, views, source=None, *, series_uid: str | None = None,
                       series_number: int | None = None, first_instance: int = 1, total: int | None = None,
                       instance_uids=None) -> list:
    """Secondary Capture datasets for rendered frames, one instance per frame.

    Parameters
    ----------
    frames : sequence of ndarray, each (height, width, 3) uint8
        The rendered RGB images, row 0 at the top.
    views : sequence of RenderedView
        One per frame: what it shows.
    source : Mapping or None
        ``Volume.source`` of the rendered volume (patient, study and series
        attributes by DICOM keyword).  None: a new study without patient data.
    series_uid : str, optional
        Series Instance UID of the new series (default: a new UID).
    series_number : int, optional
        Series Number (default: the source's plus 1000, or 1000).
    first_instance : int
        Instance Number of the first frame (a batch task rendering views 13..24 of a
        turntable passes 13 and the turntable's ``series_uid``).
    total : int, optional
        Views in the whole series, for the descriptions (default: ``len(frames)``).
    instance_uids : sequence of str, optional
        SOP Instance UIDs, one per frame (default: new UIDs).  A batch job derives them
        from its series UID and view index, so a task that is run again stores the same
        instances rather than a second copy.

    Returns
    -------
    list of highdicom.sc.SCImage
        pydicom datasets (Explicit VR Little Endian, RGB, 8 bits), Instance Number 1..N,
        all in one new series of the source study.

    Raises
    ------
    DicomOutputError
        Frames that are not (h, w, 3) uint8, or a count that differs from ``views``.
    """
    import highdicom as hd
    from pydicom.sr.codedict import codes
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    frames = list(frames)
    views = list(views)
    if not frames or len(frames) != len(views):
        raise DicomOutputError(f"need one view description per frame, got {len(frames)} frames and {len(views)} views")
    src = dict(source or {})
    study_uid = src.get("StudyInstanceUID") or generate_uid()
    series_uid = series_uid or generate_uid()
    if series_number is None:
        try:
            series_number = int(float(src.get("SeriesNumber", 0))) + 1000
        except ValueError:
            series_number = 1000
    total = len(frames) if total is None else int(total)
    description = series_description(views, src, total)
    if instance_uids is None:
        instance_uids = [generate_uid() for _ in frames]
    instance_uids = list(instance_uids)
    if len(instance_uids) != len(frames):
        raise DicomOutputError(f"need one SOP Instance UID per frame, got {len(instance_uids)} for {len(frames)} frames")
    out = []
    for i, (pixels, view) in enumerate(zip(frames, views)):
        pixels = np.asarray(pixels)
        if pixels.ndim != 3 or pixels.shape[2] != 3 or pixels.dtype != np.uint8:
            raise DicomOutputError(f"frame {i}: expected (height, width, 3) uint8, got {pixels.shape} {pixels.dtype}")
        orientation = patient_orientation(view.camera)
        sc = hd.sc.SCImage(
            pixel_array=np.ascontiguousarray(pixels), photometric_interpretation="RGB", bits_allocated=8,
            # highdicom takes one letter per direction; oblique views get all their letters below
            coordinate_system="PATIENT", patient_orientation=tuple(o[0] for o in orientation),
            study_instance_uid=study_uid, series_instance_uid=series_uid, series_number=series_number,
            sop_instance_uid=instance_uids[i], instance_number=first_instance + i, manufacturer=MANUFACTURER,
            series_description=description, manufacturer_model_name="volrend ray caster",
            transfer_syntax_uid=ExplicitVRLittleEndian,
        )
        # The patient and study modules verbatim from the source (highdicom would refuse, say, a
        # Patient's Sex of "U" that an archive holds; the copy must not be stricter than the source).
        if src.get("SpecificCharacterSet"):
            sc.SpecificCharacterSet = src["SpecificCharacterSet"].split("\\")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pydicom's warnings about the source's own odd values
            for keyword in PATIENT_STUDY_KEYWORDS:
                if src.get(keyword):
                    setattr(sc, keyword, src[keyword])
        if src.get("Modality"):
            sc.Modality = src["Modality"]
        sc.PatientOrientation = list(orientation)
        # Laterality is Type 2C (paired body parts): the source's, else empty (not known for a rendering).
        sc.Laterality = src.get("Laterality", "")
        sc.ConversionType = "WSD"
        sc.BurnedInAnnotation = "NO"
        sc.DerivationDescription = derivation_description(view, src, total, first_instance - 1 + i)
        code = getattr(codes.DCM, DERIVATION_CODES.get(view.blend, "VolumeRendering"))
        item = hd.sr.CodedConcept(code.value, code.scheme_designator, code.meaning)
        sc.DerivationCodeSequence = [item]
        sc.ImageComments = (f"{view.preset} {view.blend} azimuth {_number(view.azimuth)} "
                            f"elevation {_number(view.elevation)}")
        out.append(sc)
    return out


def output_paths(path, count: int) -> list:
    """Where :func:`write_secondary_captures` puts ``count`` instances: ``path`` or numbered names."""
    from volrend.output import frame_paths

    return [Path(path)] if count == 1 else frame_paths(path, count)


def write_secondary_captures(path, datasets) -> list:
    """Write datasets as DICOM files, each atomically (temporary name, then rename).

    Parameters
    ----------
    path : str or Path
        ``view.dcm``; with several datasets the name is numbered (``view_000.dcm`` ...,
        or a ``{}`` / ``%03d`` pattern filled in).
    datasets : sequence of pydicom.Dataset

    Returns
    -------
    list of Path
        The files written, in instance order.
    """
    from volrend.output import atomic_path

    paths = output_paths(path, len(datasets))
    for p, ds in zip(paths, datasets):
        with atomic_path(p) as tmp:
            ds.save_as(tmp, enforce_file_format=True)
    return paths


# ------------------------------------------------------------------ CLI glue
def check_render_args(args, out: Path):
    """Refuse, before anything is read or rendered, DICOM output or ``--send`` where they cannot apply."""
    if getattr(args, "scene", None) and (getattr(args, "dicomweb", None) or getattr(args, "study", None)):
        raise DicomOutputError("--scene names its own volume; --dicomweb/--study do not apply to it")
    send = getattr(args, "send", None)
    if send:
        from volrend_app.dicomweb import check_url

        check_url(send, "--send")
    if not (is_dicom_output(out) or send):
        return
    what = f"{out}: DICOM output" if is_dicom_output(out) else "--send"
    if getattr(args, "scene", None):
        raise DicomOutputError(f"{what} is for rendered views of a volume, not --scene")
    if getattr(args, "progressive", False) or getattr(args, "adaptive", None) or getattr(args, "ray_mask", None):
        raise DicomOutputError(f"{what} is for full renders, not --progressive/--adaptive/--ray-mask")
    if out.suffix.lower() in (".gif", ".mp4"):
        raise DicomOutputError(f"{out}: --send stores DICOM views; write them as .dcm or stills, not an animation")


def render_outputs(args, out: Path, frames, volume, preset, classification, cameras, angles):
    """The DICOM part of ``volrend render``'s output, after the frames are rendered.

    Returns the DICOM files written for ``-o *.dcm``; None when ``-o`` is not DICOM (the
    caller writes its images), after storing the views when ``--send`` asks for it.
    """
    if not (is_dicom_output(out) or getattr(args, "send", None)):
        return None
    views = views_for(args, preset, classification, cameras, angles, volume.units)
    written = write_and_send(args, out, frames, volume, views)
    return written if is_dicom_output(out) else None


def views_for(args, preset, classification, cameras, angles, units="") -> list:
    """One :class:`RenderedView` per rendered frame of ``volrend render``."""
    blend = str(getattr(args, "blend", None) or "composite")
    window = tuple(float(v) for v in classification.window)
    return [RenderedView(preset.name, window, blend, float(az), float(args.elevation), cam, units)
            for az, cam in zip(angles, cameras)]


def write_and_send(args, out: Path, frames, volume, views) -> list:
    """``render -o *.dcm`` and/or ``--send URL``: build the instances, write and store them.

    Returns the files written (empty when ``-o`` is not DICOM).  The files are written
    before the STOW-RS request, so a failed send leaves complete files behind and says so.
    """
    if volume.source is None:
        print(f"volrend: warning: {volume.name or 'the input'} is not DICOM: the views go into a new study "
              "without patient data", file=sys.stderr)
    datasets = secondary_captures(frames, views, volume.source)
    written = write_secondary_captures(out, datasets) if is_dicom_output(out) else []
    if getattr(args, "send", None):
        from volrend_app.dicomweb import store

        try:
            store(args.send, datasets)
        except VolrendError as exc:
            if written:
                raise type(exc)(f"{exc} (the views were written to {written[0]}"
                                f"{f' and {len(written) - 1} more' if len(written) > 1 else ''})") from exc
            raise
        if not getattr(args, "quiet", False):
            print(f"sent {len(datasets)} instance{'s' if len(datasets) != 1 else ''} of series "
                  f"{datasets[0].SeriesInstanceUID} to {args.send}", file=sys.stderr)
    return written
