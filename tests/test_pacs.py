"""PACS in, PACS out against a real Orthanc (Debian's orthanc + orthanc-dicomweb on loopback).

find (QIDO-RS) → render from the archive (WADO-RS) → send the views back (STOW-RS) →
find again, checking that the sent instances come back with the source study, the
modality, their UIDs and their pixel data; and the server errors as one line, exit 2.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pydicom
import pytest
from PIL import Image as PILImage

from volrend_app.cli import main
from volrend_app.dicom_output import SC_IMAGE_STORAGE

import orthanc as orthanc_helper

REPO = Path(__file__).resolve().parents[1]
CT_DICOM = REPO / "sample_data" / "ct_head_dicom"
DATED_STUDY = "1.2.826.0.1.3680043.8.498.1000000000000000000000000000001"
DATED_SERIES = "1.2.826.0.1.3680043.8.498.1000000000000000000000000000002"
RENDER = ["--size", "48x40", "--preset", "ct-bone", "--elevation", "10", "--quiet"]


@pytest.fixture(scope="module")
def pacs(tmp_path_factory):
    """A running Orthanc holding the bundled CT series and a small dated study."""
    if orthanc_helper.orthanc_binary() is None or orthanc_helper.dicomweb_plugin() is None:
        pytest.fail("Orthanc and its DicomWeb plugin are not installed: run make setup (its Debian packages "
                    "orthanc and orthanc-dicomweb)")
    work = tmp_path_factory.mktemp("orthanc")
    server = orthanc_helper.Orthanc(work).start()
    try:
        files = sorted(CT_DICOM.glob("*.dcm"))
        for f in files:
            server.upload(f)
        # A second study of three slices with a Study Date, for the date search.
        for n, f in enumerate(files[:3]):
            ds = pydicom.dcmread(f)
            ds.StudyInstanceUID, ds.SeriesInstanceUID = DATED_STUDY, DATED_SERIES
            ds.SOPInstanceUID = ds.file_meta.MediaStorageSOPInstanceUID = f"{DATED_SERIES}.{n + 1}"
            ds.StudyDate, ds.PatientID = "20250115", "DATED-PATIENT"
            path = work / f"dated_{n}.dcm"
            ds.save_as(path)
            server.upload(path)
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def sample(pacs):
    ds = pydicom.dcmread(sorted(CT_DICOM.glob("*.dcm"))[0], stop_before_pixels=True)
    return {"study": ds.StudyInstanceUID, "series": ds.SeriesInstanceUID, "patient": ds.PatientID}


def _find(capsys, url, *args) -> list:
    assert main(["pacs", "find", "--url", url, "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("volrend: error: "), err
    return err[0]


def test_orthanc_runs_on_loopback_without_remote_access(pacs):
    system = pacs.get_json("/system")
    assert system["HttpPort"] == pacs.http_port and system["DicomPort"] == pacs.dicom_port
    assert "dicom-web" in json.dumps(pacs.get_json("/plugins/dicom-web"))
    assert len(pacs.get_json("/instances")) == 108 + 3


def test_find_lists_studies_and_series(pacs, sample, capsys):
    records = _find(capsys, pacs.dicomweb, "--modality", "CT")
    by_series = {r["series_uid"]: r for r in records}
    assert set(by_series) == {sample["series"], DATED_SERIES}
    ct = by_series[sample["series"]]
    assert ct["study_uid"] == sample["study"] and ct["modality"] == "CT" and ct["instances"] == 108
    assert ct["patient_id"] == sample["patient"]
    assert ct["url"] == f"{pacs.dicomweb}/studies/{sample['study']}/series/{sample['series']}"
    dated = _find(capsys, pacs.dicomweb, "--modality", "CT", "--date", "20250101-20250131")
    assert [(r["study_uid"], r["instances"], r["study_date"]) for r in dated] == [(DATED_STUDY, 3, "20250115")]
    assert _find(capsys, pacs.dicomweb, "--date", "20240101-20241231") == []
    assert _find(capsys, pacs.dicomweb, "--modality", "MR") == []
    assert [r["series_uid"] for r in _find(capsys, pacs.dicomweb, "--patient-id", "DATED-PATIENT")] == [DATED_SERIES]
    # the text form names each series' URL, ready for volrend render
    assert main(["pacs", "find", "--url", pacs.dicomweb, "--study", sample["study"]]) == 0
    text = capsys.readouterr().out
    assert f"study {sample['study']}" in text and ct["url"] in text and "108 instances" in text


def test_info_from_dicomweb_equals_the_folder(pacs, sample, capsys):
    assert main(["info", str(CT_DICOM), "--json"]) == 0
    folder = json.loads(capsys.readouterr().out)
    url = f"{pacs.dicomweb}/studies/{sample['study']}/series/{sample['series']}"
    assert main(["info", url, "--json"]) == 0  # the URL form
    web = json.loads(capsys.readouterr().out)
    assert main(["info", "--dicomweb", pacs.dicomweb, "--study", sample["study"], "--series", sample["series"],
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == web
    assert web["reader"] == "dicomweb" and web["name"] == url
    for key in ("dims", "spacing", "origin", "direction", "range", "units", "modality", "window", "description"):
        assert web[key] == folder[key], key


def test_a_found_series_url_loads_as_the_folder_volume(pacs, sample):
    from volrend_app.dicomweb import find_series, load_url
    from volrend_plugins.readers.dicom import load_dicom

    (record,) = find_series(pacs.dicomweb, modality="CT", patient_id=sample["patient"])
    web, folder = load_url(record.url), load_dicom(CT_DICOM)
    assert np.array_equal(web.data, folder.data) and web.origin == folder.origin
    assert web.source["StudyInstanceUID"] == sample["study"] and web.source["SeriesInstanceUID"] == sample["series"]


def test_find_render_send_find_again(pacs, sample, capsys, tmp_path):
    before = {r["series_uid"] for r in _find(capsys, pacs.dicomweb, "--study", sample["study"])}
    assert before == {sample["series"]}
    out = tmp_path / "views.dcm"
    assert main(["render", "--dicomweb", pacs.dicomweb, "--study", sample["study"], "--series", sample["series"],
                 "--frames", "2", "-o", str(out), "--send", pacs.dicomweb, *RENDER]) == 0
    local = [pydicom.dcmread(tmp_path / f"views_{i:03d}.dcm") for i in range(2)]
    series_uid = local[0].SeriesInstanceUID
    # the same views rendered to PNG from the folder: the DICOM pixels are the rendered pixels
    assert main(["render", str(CT_DICOM), "--frames", "2", "-o", str(tmp_path / "png.png"), *RENDER]) == 0
    for i, ds in enumerate(local):
        png = np.asarray(PILImage.open(tmp_path / f"png_{i:03d}.png").convert("RGB"))
        assert np.array_equal(ds.pixel_array, png)
        assert png.std() > 5  # the head is in the picture
    after = _find(capsys, pacs.dicomweb, "--study", sample["study"])
    new = [r for r in after if r["series_uid"] not in before]
    assert len(new) == 1 and new[0]["series_uid"] == series_uid
    assert new[0]["modality"] == "CT" and new[0]["instances"] == 2 and "ct-bone" in new[0]["series_description"]
    assert new[0]["study_uid"] == sample["study"] and new[0]["patient_id"] == sample["patient"]

    from dicomweb_client.api import DICOMwebClient

    back = DICOMwebClient(pacs.dicomweb).retrieve_series(sample["study"], series_uid)
    back = {ds.SOPInstanceUID: ds for ds in back}
    assert set(back) == {ds.SOPInstanceUID for ds in local}
    for ds in local:
        got = back[ds.SOPInstanceUID]
        assert got.SOPClassUID == SC_IMAGE_STORAGE and got.Modality == "CT"
        assert got.StudyInstanceUID == sample["study"] and got.SeriesInstanceUID == series_uid
        assert got.InstanceNumber == ds.InstanceNumber
        assert got.DerivationDescription == ds.DerivationDescription
        assert np.array_equal(got.pixel_array, ds.pixel_array)

    # the views' own series is not a volume: one line, exit 2, nothing written
    again = tmp_path / "again.png"
    assert main(["render", f"{pacs.dicomweb}/studies/{sample['study']}/series/{series_uid}", "-o", str(again),
                 *RENDER]) == 2
    line = _one_error_line(capsys)
    assert "not a volume" in line and "Secondary Capture Image Storage" in line and series_uid in line
    assert not again.exists()


def test_server_errors_are_one_line(pacs, sample, capsys, tmp_path):
    out = tmp_path / "view.dcm"
    missing = "1.2.826.0.1.3680043.8.498.99"
    assert main(["render", "--dicomweb", pacs.dicomweb, "--study", sample["study"], "--series", missing,
                 "-o", str(out), *RENDER]) == 2
    line = _one_error_line(capsys)
    assert "not found (HTTP 404)" in line and missing in line
    assert main(["pacs", "find", "--url", f"{pacs.url}/no-such-root"]) == 2
    assert "not found (HTTP 404)" in _one_error_line(capsys)
    assert list(tmp_path.iterdir()) == []
    # a send that the server refuses: the error says so, and that the files were written whole
    assert main(["render", str(CT_DICOM), "-o", str(out), "--send", f"{pacs.url}/no-such-root", *RENDER]) == 2
    line = _one_error_line(capsys)
    assert "HTTP 404" in line and "storing 1 instances (STOW-RS)" in line and f"written to {out}" in line
    assert pydicom.dcmread(out).SOPClassUID == SC_IMAGE_STORAGE
    assert [p.name for p in tmp_path.iterdir()] == ["view.dcm"]


def test_send_with_an_image_output_writes_the_image_and_stores_the_views(pacs, sample, capsys, tmp_path):
    out = tmp_path / "view.png"
    before = {r["series_uid"] for r in _find(capsys, pacs.dicomweb, "--study", sample["study"])}
    assert main(["render", str(CT_DICOM), "-o", str(out), "--azimuth", "30", "--send", pacs.dicomweb,
                 "--size", "48x40", "--preset", "ct-bone", "--elevation", "10"]) == 0
    assert "sent 1 instance of series" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["view.png"]
    (new,) = [r for r in _find(capsys, pacs.dicomweb, "--study", sample["study"]) if r["series_uid"] not in before]
    (got,) = __import__("dicomweb_client.api", fromlist=["DICOMwebClient"]).DICOMwebClient(
        pacs.dicomweb).retrieve_series(sample["study"], new["series_uid"])
    assert np.array_equal(got.pixel_array, np.asarray(PILImage.open(out).convert("RGB")))
    assert "azimuth 30 elevation 10" in got.DerivationDescription
    rows, columns = got.PatientOrientation  # 30 degrees off the front: rows run left and 0.5 towards A or P
    assert rows[0] == "L" and len(rows) == 2 and rows[1] in "AP" and columns == "F"
