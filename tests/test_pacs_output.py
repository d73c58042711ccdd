"""Rendered views as DICOM Secondary Capture, the Volume's source attributes, in-memory DICOM,
and the PACS command-line errors that need no server (tests/test_pacs.py has the real Orthanc)."""

from __future__ import annotations

import random
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pydicom
import pytest

from volrend.camera import orbit_camera
from volrend.errors import ReaderError, VolumeError
from volrend.volume import Volume
from volrend_app.cli import main
from volrend_app.dicom_output import (SC_IMAGE_STORAGE, DicomOutputError, RenderedView, orientation_letters,
                                      patient_orientation, secondary_captures, write_secondary_captures)
from volrend_plugins.readers.dicom import load_dicom, load_dicom_datasets

from orthanc import free_port

REPO = Path(__file__).resolve().parents[1]
CT_DICOM = REPO / "sample_data" / "ct_head_dicom"


@pytest.fixture(scope="module")
def ct_dicom_volume():
    return load_dicom(CT_DICOM)


@pytest.fixture(scope="module")
def ct_datasets():
    return [pydicom.dcmread(p) for p in sorted(CT_DICOM.glob("*.dcm"))]


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("volrend: error: "), err
    return err[0]


# ------------------------------------------------------------------ Volume.source
def test_dicom_reader_captures_the_source_study_read_only(ct_dicom_volume, ct_datasets):
    src = ct_dicom_volume.source
    first = ct_datasets[0]
    assert src["StudyInstanceUID"] == first.StudyInstanceUID
    assert src["SeriesInstanceUID"] == first.SeriesInstanceUID
    assert src["FrameOfReferenceUID"] == first.FrameOfReferenceUID
    assert src["PatientID"] == first.PatientID and src["PatientName"] == str(first.PatientName)
    assert src["Modality"] == "CT"
    with pytest.raises(TypeError):
        src["PatientID"] = "someone else"
    import pickle

    again = pickle.loads(pickle.dumps(ct_dicom_volume))  # worker processes get volumes with their source
    assert dict(again.source) == dict(src) and np.array_equal(again.data, ct_dicom_volume.data)


def test_volume_source_must_be_a_mapping():
    with pytest.raises(VolumeError, match="source"):
        Volume(np.zeros((2, 2, 2)), source=["StudyInstanceUID"])
    assert Volume(np.zeros((2, 2, 2))).source is None


def test_in_memory_datasets_give_the_folder_volume(ct_dicom_volume, ct_datasets):
    shuffled = list(ct_datasets)
    random.Random(3).shuffle(shuffled)  # slices are placed by position, not by order given
    vol = load_dicom_datasets(shuffled, where="memory")
    assert np.array_equal(vol.data, ct_dicom_volume.data)
    assert vol.spacing == ct_dicom_volume.spacing and vol.origin == ct_dicom_volume.origin
    assert np.array_equal(vol.direction, ct_dicom_volume.direction)
    assert vol.default_window == ct_dicom_volume.default_window and vol.units == "HU"
    assert dict(vol.source) == dict(ct_dicom_volume.source)
    assert vol.name == "memory"


def test_in_memory_datasets_errors(ct_datasets):
    with pytest.raises(ReaderError, match="memory: no DICOM instances"):
        load_dicom_datasets([], where="memory")
    header = pydicom.dcmread(sorted(CT_DICOM.glob("*.dcm"))[0], stop_before_pixels=True)
    with pytest.raises(ReaderError, match="has no pixel data"):
        load_dicom_datasets([header], where="memory")
    other = pydicom.dcmread(sorted(CT_DICOM.glob("*.dcm"))[1])
    other.SeriesInstanceUID = "1.2.3.4"
    with pytest.raises(ReaderError, match="2 DICOM series"):
        load_dicom_datasets([ct_datasets[0], ct_datasets[2], other], where="memory")


# ------------------------------------------------------------------ orientation
@pytest.mark.parametrize("vector, letters", [((1, 0, 0), "L"), ((-1, 0, 0), "R"), ((0, -1, 0), "A"),
                                             ((0, 0, 1), "H"), ((0, 0.3, -1), "FP"), ((0.1, 0, -1), "F")])
def test_orientation_letters(vector, letters):
    assert orientation_letters(vector) == letters


def test_patient_orientation_of_front_and_side_views(ct_dicom_volume):
    # The default camera looks along +y (from the anterior side) with +z (head) up: the
    # patient's left is on the right of the picture, the feet at the bottom.
    assert patient_orientation(orbit_camera(ct_dicom_volume)) == ("L", "F")
    assert patient_orientation(orbit_camera(ct_dicom_volume, azimuth=180)) == ("R", "F")
    assert patient_orientation(orbit_camera(ct_dicom_volume, azimuth=90))[1] == "F"


# ------------------------------------------------------------------ Secondary Capture
def _views(volume, azimuths):
    return [RenderedView("ct-bone", (375.0, 450.0), "composite", float(az), 10.0,
                         orbit_camera(volume, azimuth=az, elevation=10.0), "HU") for az in azimuths]


def test_turntable_is_a_valid_sc_series_in_the_source_study(tmp_path, ct_dicom_volume, ct_datasets):
    import highdicom as hd

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (40, 56, 3), dtype=np.uint8) for _ in range(3)]  # h != w: no transposition
    datasets = secondary_captures(frames, _views(ct_dicom_volume, [0, 120, 240]), ct_dicom_volume.source)
    paths = write_secondary_captures(tmp_path / "views.dcm", datasets)
    assert [p.name for p in paths] == ["views_000.dcm", "views_001.dcm", "views_002.dcm"]
    source = ct_datasets[0]
    read = [pydicom.dcmread(p) for p in paths]
    assert len({ds.SeriesInstanceUID for ds in read}) == 1
    assert read[0].SeriesInstanceUID != source.SeriesInstanceUID
    assert len({ds.SOPInstanceUID for ds in read}) == 3
    assert source.SOPInstanceUID not in {ds.SOPInstanceUID for ds in read}
    for i, (ds, frame) in enumerate(zip(read, frames)):
        assert ds.SOPClassUID == SC_IMAGE_STORAGE and ds.file_meta.MediaStorageSOPClassUID == SC_IMAGE_STORAGE
        assert ds.StudyInstanceUID == source.StudyInstanceUID
        assert ds.PatientID == source.PatientID and str(ds.PatientName) == str(source.PatientName)
        assert ds.Modality == "CT" and ds.ConversionType == "WSD"
        assert ds.InstanceNumber == i + 1
        assert (ds.Rows, ds.Columns, ds.SamplesPerPixel, ds.PhotometricInterpretation) == (40, 56, 3, "RGB")
        assert np.array_equal(ds.pixel_array, frame)
        assert np.array_equal(hd.imread(paths[i]).get_frame(1), frame)
        assert "ct-bone" in ds.SeriesDescription and "composite" in ds.SeriesDescription
        assert "3 views" in ds.SeriesDescription and len(ds.SeriesDescription) <= 64
        assert f"azimuth {[0, 120, 240][i]} elevation 10" in ds.DerivationDescription
        assert "level 375 width 450 HU" in ds.DerivationDescription
        assert source.SeriesInstanceUID in ds.DerivationDescription
        assert ds.DerivationCodeSequence[0].CodeValue == "113074"  # DCM: Volume rendering
        assert list(ds.ImageType) == ["DERIVED", "SECONDARY", "OTHER"]
    assert list(read[0].PatientOrientation) == ["L", "F"]


def test_a_turntable_built_in_parts_is_one_series(ct_dicom_volume):
    frames = [np.full((8, 8, 3), v, np.uint8) for v in (10, 20, 30, 40)]
    views = _views(ct_dicom_volume, [0, 90, 180, 270])
    first = secondary_captures(frames[:2], views[:2], ct_dicom_volume.source, total=4)
    uid = first[0].SeriesInstanceUID
    second = secondary_captures(frames[2:], views[2:], ct_dicom_volume.source, series_uid=uid, first_instance=3,
                                total=4)
    both = first + second
    assert [ds.InstanceNumber for ds in both] == [1, 2, 3, 4]
    assert {ds.SeriesInstanceUID for ds in both} == {uid} and len({ds.SOPInstanceUID for ds in both}) == 4
    assert all("4 views" in ds.SeriesDescription for ds in both)
    assert "view 3 of 4 azimuth 180" in second[0].DerivationDescription


@pytest.mark.skipif(shutil.which("dciodvfy") is None, reason="dciodvfy (Debian dicom3tools) is not installed")
def test_dciodvfy_finds_no_error(tmp_path, ct_dicom_volume):
    frames = [np.full((16, 24, 3), 200, np.uint8)]
    (path,) = write_secondary_captures(tmp_path / "view.dcm",
                                       secondary_captures(frames, _views(ct_dicom_volume, [30]),
                                                          ct_dicom_volume.source))
    report = subprocess.run(["dciodvfy", str(path)], capture_output=True, text=True, timeout=60)
    text = report.stdout + report.stderr
    assert "SCImage" in text  # it recognised the IOD
    errors = [line for line in text.splitlines() if line.startswith("Error")]
    assert errors == []


def test_without_a_dicom_source_the_views_make_a_new_study(ct_dicom_volume):
    frames = [np.zeros((8, 8, 3), np.uint8)] * 2
    a = secondary_captures(frames, _views(ct_dicom_volume, [0, 180]), None)
    b = secondary_captures(frames[:1], _views(ct_dicom_volume, [0]), None)
    assert a[0].StudyInstanceUID == a[1].StudyInstanceUID != b[0].StudyInstanceUID
    assert not a[0].PatientID and "PatientID" in a[0] and a[0].Modality == "OT"


def test_the_source_is_copied_verbatim_even_where_highdicom_is_stricter(ct_dicom_volume):
    source = dict(ct_dicom_volume.source, PatientSex="U", StudyDate="20250115", AccessionNumber="A-17",
                  StudyDescription="CT HEAD")
    (ds,) = secondary_captures([np.zeros((8, 8, 3), np.uint8)], _views(ct_dicom_volume, [0]), source)
    assert (ds.PatientSex, ds.StudyDate, ds.AccessionNumber, ds.StudyDescription) == ("U", "20250115", "A-17",
                                                                                      "CT HEAD")
    mip = RenderedView("ct-mip", (300.0, 600.0), "mip", 0.0, 0.0, orbit_camera(ct_dicom_volume))
    (ds,) = secondary_captures([np.zeros((8, 8, 3), np.uint8)], [mip], source)
    assert ds.DerivationCodeSequence[0].CodeValue == "113078"  # Maximum intensity projection
    assert "blend mode mip" in ds.DerivationDescription


def test_bad_frames_are_refused(ct_dicom_volume, tmp_path):
    with pytest.raises(DicomOutputError, match="uint8"):
        secondary_captures([np.zeros((8, 8, 3), np.float32)], _views(ct_dicom_volume, [0]), None)
    with pytest.raises(DicomOutputError, match="one view description per frame"):
        secondary_captures([np.zeros((8, 8, 3), np.uint8)] * 2, _views(ct_dicom_volume, [0]), None)


# ------------------------------------------------------------------ CLI errors without a server
def _dead_url() -> str:
    return f"http://127.0.0.1:{free_port()}/dicom-web"


@pytest.mark.parametrize("argv, message", [
    (["pacs", "find"], "needs --url"),
    (["pacs", "find", "--url", "ftp://pacs/dicom-web"], "--url must be a DICOMweb base URL"),
    (["pacs", "find", "--url", "http://127.0.0.1:9/dicom-web", "--date", "2025-13"], "--date must be"),
    (["pacs", "find", "--url", "http://127.0.0.1:9/dicom-web", "--date", "20251340"], "not a calendar date"),
    (["info", "--dicomweb", "http://127.0.0.1:9/dicom-web", "--study", "1.2"], "--study UID and --series UID"),
    (["info", "--study", "1.2", "--series", "1.3"], "--study needs --dicomweb URL"),
    (["info", "--dicomweb", "http://127.0.0.1:9/x", "--study", "1.2", "--series", "abc"], "--series must be a DICOM UID"),
    (["info"], "give an INPUT volume"),
    (["info", "x.vti", "--dicomweb", "http://127.0.0.1:9/x", "--study", "1.2", "--series", "1.3"], "give either INPUT"),
    (["info", "http://127.0.0.1:9/x/studies/1.2/series/1.3", "--series", "1.4"], "differs from the series in the URL"),
    (["render", "--scene", "s.toml", "--dicomweb", "http://127.0.0.1:9/x", "-o", "a.png"], "--scene names its own"),
])
def test_pacs_user_errors_exit_2_with_one_line(argv, message, capsys, monkeypatch):
    monkeypatch.delenv("VOLREND_DICOMWEB", raising=False)
    assert main(argv) == 2
    assert message in _one_error_line(capsys)


def test_load_url_needs_a_series_url():
    from volrend_app.dicomweb import PacsError, load_url, parse_series_url

    assert parse_series_url("http://h:8042/dicom-web/studies/1.2/series/1.2.3/") == ("http://h:8042/dicom-web", "1.2",
                                                                                   "1.2.3")
    assert parse_series_url("http://h/dicom-web/studies/1.2") is None
    with pytest.raises(PacsError, match="not a DICOMweb series URL"):
        load_url("sample_data/ct_head_dicom")


def test_unreachable_server_is_one_line(capsys, tmp_path):
    url = _dead_url()
    assert main(["pacs", "find", "--url", url, "--modality", "CT"]) == 2
    assert f"{url}: cannot reach the DICOMweb server" in _one_error_line(capsys)
    out = tmp_path / "view.dcm"
    assert main(["render", "--dicomweb", url, "--study", "1.2.3", "--series", "1.2.4", "-o", str(out),
                 "--quiet"]) == 2
    assert "cannot reach the DICOMweb server while retrieving the series" in _one_error_line(capsys)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("extra, message", [
    (["--send", "pacs:8042"], "--send must be a DICOMweb base URL"),
    (["--send", "http://127.0.0.1:9/dicom-web", "--frames", "2", "-o", "turn.gif"], "not an animation"),
    (["--send", "http://127.0.0.1:9/dicom-web", "--progressive"], "not --progressive"),
])
def test_send_option_errors_before_reading(extra, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = ["render", str(CT_DICOM), "--quiet"] + extra
    if "-o" not in extra:
        argv += ["-o", "view.dcm"]
    assert main(argv) == 2
    assert message in _one_error_line(capsys)
    assert list(tmp_path.iterdir()) == []
