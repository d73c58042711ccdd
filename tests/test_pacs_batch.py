"""volrend batch from a PACS query and back, against a real Orthanc and a real Dask LocalCluster.

The archive holds the bundled CT series (dated 2024), a one-image series in the same
study (not a volume) and a second study dated 2023.  ``volrend batch --dicomweb URL
--modality CT --study-date 2024...`` must render only the 2024 study's series, each on a
worker that retrieves it (WADO-RS), and store every job's views (STOW-RS) as a new
Secondary Capture series of the source study; the one-image series fails alone; a rerun
sends nothing; ``--force`` makes the same instances again, not a second series.
"""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pydicom
import pytest

from volrend_app.dicom_output import MANUFACTURER, SC_IMAGE_STORAGE

import orthanc as orthanc_helper

REPO = Path(__file__).resolve().parents[1]
CT_DICOM = REPO / "sample_data" / "ct_head_dicom"
VOLREND = str(Path(sys.executable).parent / "volrend")
ROOT = "1.2.826.0.1.3680043.8.498.2100"
SCOUT_SERIES = f"{ROOT}.1.1"
OLD_STUDY, OLD_SERIES = f"{ROOT}.2", f"{ROOT}.2.1"
QUERY = ["--modality", "CT", "--study-date", "20240101-20241231"]
RENDER = ["--preset", "ct-bone", "--frames", "2", "--size", "64x64", "--elevation", "10"]


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """Orthanc holding the CT series (Study Date 20240612), a one-image series beside it, and a 2023 study."""
    if orthanc_helper.orthanc_binary() is None or orthanc_helper.dicomweb_plugin() is None:
        pytest.fail("Orthanc and its DicomWeb plugin are not installed: run make setup (its Debian packages "
                    "orthanc and orthanc-dicomweb)")
    work = tmp_path_factory.mktemp("orthanc_batch")
    server = orthanc_helper.Orthanc(work).start()
    try:
        files = sorted(CT_DICOM.glob("*.dcm"))
        for n, f in enumerate(files):
            ds = pydicom.dcmread(f)
            ds.StudyDate = "20240612"
            ds.save_as(work / "ct.dcm")
            server.upload(work / "ct.dcm")
            if n == 50:  # one slice as a series of its own: a 2-D image, not a volume
                ds.SeriesInstanceUID, ds.SeriesNumber, ds.SeriesDescription = SCOUT_SERIES, 9, "one image"
                ds.SOPInstanceUID = ds.file_meta.MediaStorageSOPInstanceUID = f"{SCOUT_SERIES}.1"
                ds.save_as(work / "scout.dcm")
                server.upload(work / "scout.dcm")
            if n < 3:  # a study outside the date range
                ds.StudyInstanceUID, ds.SeriesInstanceUID, ds.StudyDate = OLD_STUDY, OLD_SERIES, "20230301"
                ds.SOPInstanceUID = ds.file_meta.MediaStorageSOPInstanceUID = f"{OLD_SERIES}.{n + 1}"
                ds.save_as(work / "old.dcm")
                server.upload(work / "old.dcm")
        first = pydicom.dcmread(files[0], stop_before_pixels=True)
        server.source = {"study": first.StudyInstanceUID, "series": first.SeriesInstanceUID,
                         "patient": first.PatientID, "name": str(first.PatientName)}
        yield server
    finally:
        server.stop()


def _batch(*args, timeout=300):
    return subprocess.run([VOLREND, "batch", *map(str, args), "--dashboard-address", "127.0.0.1:0", "--quiet"],
                          capture_output=True, text=True, timeout=timeout)


def _results(out: Path) -> dict:
    with open(out / "results.csv", newline="") as fh:
        return {row["job"]: row for row in csv.DictReader(fh)}


def _series(archive, study: str) -> dict:
    """Series UID -> (its QIDO-RS record as JSON, SOP Instance UIDs), straight from Orthanc's REST API."""
    out = {}
    for s in archive.get_json("/series?expand"):
        tags = s["MainDicomTags"]
        parent = archive.get_json(f"/studies/{s['ParentStudy']}")["MainDicomTags"]
        if parent["StudyInstanceUID"] == study:
            uids = {archive.get_json(f"/instances/{i}")["MainDicomTags"]["SOPInstanceUID"] for i in s["Instances"]}
            out[tags["SeriesInstanceUID"]] = (tags, uids)
    return out


def test_a_query_renders_every_series_on_the_cluster_and_sends_the_views_back(archive, tmp_path):
    from dicomweb_client.api import DICOMwebClient

    src = archive.source
    out = tmp_path / "out"
    args = ["--dicomweb", archive.dicomweb, *QUERY, *RENDER, "--send-back", "--out", out, "--workers", "2"]
    before = set(_series(archive, src["study"]))
    r = _batch(*args, "--output", "{name}/view_{frame:03d}.dcm")
    assert r.returncode == 1, r.stderr  # the one-image series failed, and only it
    assert "2 series in 1 study found" in r.stderr and "Traceback" not in r.stderr
    rows = _results(out)
    assert set(rows) == {src["series"], SCOUT_SERIES}  # the 2023 study is outside the query
    ct, scout = rows[src["series"]], rows[SCOUT_SERIES]
    assert scout["status"] == "failed" and scout["sent_series"] == "" and "\n" not in scout["error"]
    assert "not a volume" in scout["error"] and "a single 2-D image" in scout["error"]
    assert ct["status"] == "done" and ct["frames"] == "2" and ct["sent_instances"] == "2", ct
    assert ct["workers"].startswith("tcp://127.0.0.1:")  # rendered (and retrieved) on a worker process

    # the archive now has one more series in the source study: the two views, Secondary Capture
    series = _series(archive, src["study"])
    assert set(series) - before == {ct["sent_series"]}
    tags, sop_uids = series[ct["sent_series"]]
    assert tags["Manufacturer"] == MANUFACTURER and tags["Modality"] == "CT" and len(sop_uids) == 2
    assert "ct-bone" in tags["SeriesDescription"] and "2 views" in tags["SeriesDescription"]
    assert set(_series(archive, OLD_STUDY)) == {OLD_SERIES}
    local = [pydicom.dcmread(out / src["series"] / f"view_{i:03d}.dcm") for i in range(2)]
    back = {ds.SOPInstanceUID: ds for ds in DICOMwebClient(archive.dicomweb).retrieve_series(
        src["study"], ct["sent_series"])}
    assert set(back) == sop_uids == {ds.SOPInstanceUID for ds in local}
    for i, ds in enumerate(local):
        got = back[ds.SOPInstanceUID]
        assert got.SOPClassUID == SC_IMAGE_STORAGE and got.Modality == "CT" and got.InstanceNumber == i + 1
        assert got.StudyInstanceUID == src["study"] and got.PatientID == src["patient"]
        assert got.SeriesInstanceUID == ct["sent_series"]
        assert f"of CT series {src['series']}" in got.DerivationDescription
        assert f"view {i + 1} of 2" in got.DerivationDescription
        pixels = got.pixel_array
        assert pixels.shape == (64, 64, 3) and pixels.std() > 5  # the head is in the picture
        assert np.array_equal(pixels, ds.pixel_array)
    assert not np.array_equal(local[0].pixel_array, local[1].pixel_array)  # two views, two pictures

    # a rerun sends nothing: the job is in the manifest, and the views' own series is not a job
    instances = len(archive.get_json("/instances"))
    r = _batch(*args, "--output", "{name}/view_{frame:03d}.dcm")
    assert r.returncode == 1, r.stderr
    assert "1 series of volrend's own views left out" in r.stderr
    rows = _results(out)
    assert rows[src["series"]]["status"] == "skipped" and rows[src["series"]]["sent_series"] == ct["sent_series"]
    assert rows[SCOUT_SERIES]["status"] == "failed" and len(rows) == 2
    assert len(archive.get_json("/instances")) == instances

    # --force renders and sends again, without local files: the same series and instances, no copy
    r = _batch("--dicomweb", archive.dicomweb, *QUERY, *RENDER, "--send-back", "--out", tmp_path / "forced",
               "--workers", "1", "--force", "--study", src["study"], "--series-description", "Head CT*")
    assert r.returncode == 0, r.stderr
    rows = _results(tmp_path / "forced")
    assert list(rows) == [src["series"]] and rows[src["series"]]["outputs"] == ""
    assert rows[src["series"]]["sent_series"] == ct["sent_series"]
    assert len(archive.get_json("/instances")) == instances
    assert _series(archive, src["study"])[ct["sent_series"]][1] == sop_uids


def test_query_errors_are_one_line_before_any_work(archive, tmp_path):
    out = tmp_path / "out"
    cases = [
        (["--dicomweb", archive.dicomweb, "--modality", "MR", "--send-back"], "no series match the query (--modality MR)"),
        (["--dicomweb", archive.dicomweb, "--study-date", "2024", "--send-back"], "--date must be YYYYMMDD"),
        (["--dicomweb", f"{archive.url}/no-such-root", "--modality", "CT", "--send-back"], "not found (HTTP 404)"),
        (["--dicomweb", archive.dicomweb, *QUERY, "--send", f"{archive.url}/no-such-root"], "checking the archive"),
        (["--dicomweb", f"http://127.0.0.1:{orthanc_helper.free_port()}/dicom-web", *QUERY, "--send-back"],
         "cannot reach the DICOMweb server"),
        (["--dicomweb", archive.dicomweb, *QUERY], "needs --send URL or --send-back"),
        ([str(CT_DICOM), "--send-back"], "--send-back stores the views in the archive they came from"),
    ]
    for args, expected in cases:
        r = _batch(*args, *RENDER, "--out", out)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("volrend: error: "), (args, r.stderr)
        assert expected in lines[0], (expected, lines[0])
    assert not out.exists()  # nothing was started or written


def test_check_lists_the_query_jobs(archive, capsys):
    from volrend_app.cli import main

    assert main(["batch", "--dicomweb", archive.dicomweb, *QUERY, *RENDER, "--send-back", "--check"]) == 0
    listed = [line.split("\t") for line in capsys.readouterr().out.splitlines()]
    src = archive.source
    assert [(name, frames) for name, frames, *_ in listed] == [(src["series"], "2 frame(s)"),
                                                              (SCOUT_SERIES, "2 frame(s)")]
    assert listed[0][2] == f"{archive.dicomweb}/studies/{src['study']}/series/{src['series']}"


def test_names_and_descriptions_match_with_wildcards_whatever_the_url_encoding(archive):
    from volrend_app.dicomweb import find_series

    src = archive.source
    assert "^" in src["name"]  # sent as %5E, which Orthanc 1.10 does not match: volrend matches it
    exact = {r.series_uid for r in find_series(archive.dicomweb, patient_name=src["name"])}
    assert {src["series"], SCOUT_SERIES, OLD_SERIES} <= exact
    assert {r.series_uid for r in find_series(archive.dicomweb, patient_name=src["name"][:4].lower() + "*")} == exact
    assert find_series(archive.dicomweb, patient_name="Nobody^*") == []
    assert find_series(archive.dicomweb, patient_id=src["patient"] + "X") == []
    found = find_series(archive.dicomweb, study=src["study"], series_description="one ima?e")
    assert [r.series_uid for r in found] == [SCOUT_SERIES]
    assert [r.series_uid for r in find_series(archive.dicomweb, patient_name=src["name"], limit=1,
                                              date="-20231231")] == [OLD_SERIES]


def test_a_series_gone_from_the_archive_fails_its_task_with_the_404(archive, tmp_path):
    from volrend_app import batch
    from volrend_app.batch_jobs import jobs_from_query

    gone = f"{ROOT}.99"  # listed by a query, deleted before its worker retrieves it
    (job,) = jobs_from_query([_record(gone, study=archive.source["study"], base=archive.dicomweb)],
                             {"frames": 1, "size": (16, 16), "preset": "ct-bone"}, send_back=True)
    instances = len(archive.get_json("/instances"))
    res = batch.render_task(job, [0], str(tmp_path), threads=1, series_uid=batch.series_uid_for(job))
    assert res["status"] == "failed" and res["sent"] == {} and res["outputs"] == []
    assert "not found (HTTP 404) while retrieving the series (WADO-RS)" in res["error"] and gone in res["error"]
    assert len(archive.get_json("/instances")) == instances and list(tmp_path.iterdir()) == []


def test_a_dicom_folder_job_sends_its_views_into_the_folder_study(archive, tmp_path):
    from volrend_app import batch
    from volrend_app.batch_jobs import jobs_from_tree

    (job,) = jobs_from_tree([str(CT_DICOM)], {"views": "30:10", "size": (24, 20), "preset": "ct-bone",
                                              "send": archive.dicomweb})
    uid = batch.series_uid_for(job)
    res = batch.render_task(job, [0], str(tmp_path), threads=1, series_uid=uid)
    assert res["status"] == "done" and res["sent"] == {"series": uid, "instances": 1, "url": archive.dicomweb}
    tags, sop_uids = _series(archive, archive.source["study"])[uid]
    assert tags["Manufacturer"] == MANUFACTURER and len(sop_uids) == 1
    from dicomweb_client.api import DICOMwebClient
    from PIL import Image

    (sent,) = DICOMwebClient(archive.dicomweb).retrieve_series(archive.source["study"], uid)
    (png,) = [o["path"] for o in res["outputs"]]  # a folder job keeps its default PNG output as well
    assert np.array_equal(sent.pixel_array, np.asarray(Image.open(png).convert("RGB")))
    assert "azimuth 30 elevation 10" in sent.DerivationDescription


# --------------------------------------------------------------------------- without a server
def _record(series: str, study: str = "1.2.3", base: str = "http://pacs.example:8042/dicom-web", **kw):
    from volrend_app.dicomweb import SeriesRecord, series_url

    fields = dict(study_uid=study, series_uid=series, modality="CT", series_number="1", series_description="",
                  instances=120, study_date="20240612", study_description="", patient_name="", patient_id="",
                  url=series_url(base, study, series))
    return SeriesRecord(**{**fields, **kw})


def test_query_jobs_take_the_series_url_and_are_validated_before_anything_runs():
    from volrend_app import batch
    from volrend_app.batch_jobs import JobFileError, jobs_from_query

    records = [_record("1.2.3.4"), _record("1.2.3.5", instances=3)]
    jobs = jobs_from_query(records, {"frames": 3, "size": (32, 32), "preset": "ct-bone"}, send_back=True)
    assert [(j.name, j.input, j.send, j.source_instances, j.output) for j in jobs] == [
        ("1.2.3.4", records[0].url, "http://pacs.example:8042/dicom-web", 120, None),
        ("1.2.3.5", records[1].url, "http://pacs.example:8042/dicom-web", 3, None)]
    assert all(j.remote and j.dicom and j.output_paths("/out") == [] for j in jobs)
    # a job that sends its views is one task (one STOW-RS request), even with idle workers
    assert [len(frames) for _, frames in batch.plan_tasks(jobs[:1], workers=4)] == [3]
    # UIDs: one series per job, the same on every run of the same job, another for other settings
    assert batch.series_uid_for(jobs[0]) == batch.series_uid_for(jobs_from_query(
        records[:1], {"frames": 3, "size": (32, 32), "preset": "ct-bone", "output": "{name}/v{frame}.dcm"},
        send_back=True)[0])
    others = [jobs[1], jobs_from_query(records[:1], {"frames": 3, "size": (32, 32), "preset": "ct-skin-bone"},
                                       send_back=True)[0],
              jobs_from_query([_record("1.2.3.4", instances=121)], {"frames": 3, "size": (32, 32),
                                                                    "preset": "ct-bone"}, send_back=True)[0]]
    assert len({batch.series_uid_for(j) for j in [jobs[0], *others]}) == 4
    for defaults, reason in (({"frames": 2}, "nothing to write: give send"),
                             ({"frames": 2, "send": "http://x/dicom-web", "output": "{name}.gif"}, "is an animation"),
                             ({"frames": 2, "send": "http://x/dicom-web", "reader": "dicom"}, "takes only strict"),
                             ({"frames": 2, "send": "ftp://x"}, "must be a DICOMweb base URL"),
                             ({"frames": 2, "send": "http://x/dicom-web", "preset": "no-such"}, "unknown preset")):
        with pytest.raises(JobFileError) as info:
            jobs_from_query(records, defaults)
        assert len(info.value.problems) == 2 and all(reason in why for _, why in info.value.problems), info.value
        assert info.value.problems[0][0] == "http://pacs.example:8042/dicom-web study 1.2.3 series #1 (1.2.3.4)"


def test_dcm_outputs_of_a_split_job_make_one_series_and_rerun_to_the_same_instances(tmp_path):
    from phantoms import sphere_phantom

    from volrend_app import batch
    from volrend_app.batch_jobs import load_jobs

    np.save(tmp_path / "ball.npy", sphere_phantom(16, value=1000.0).data)
    (tmp_path / "jobs.toml").write_text('[[job]]\nname = "ball"\ninput = "ball.npy"\npreset = "ct-bone"\n'
                                        'frames = 3\nsize = [24, 20]\noutput = "{name}/v{frame:02d}.dcm"\n')
    (job,) = load_jobs(tmp_path / "jobs.toml")
    uid = batch.series_uid_for(job)
    first = batch.render_task(job, [0, 1], str(tmp_path / "out"), threads=1, series_uid=uid)
    second = batch.render_task(job, [2], str(tmp_path / "out"), threads=1, series_uid=uid)
    assert first["status"] == second["status"] == "done", (first["error"], second["error"])
    assert "not DICOM" in first["warnings"][-1] and first["sent"] == {}
    views = [pydicom.dcmread(tmp_path / "out" / "ball" / f"v{i:02d}.dcm") for i in range(3)]
    assert {ds.SeriesInstanceUID for ds in views} == {uid} and len({ds.StudyInstanceUID for ds in views}) == 1
    assert [ds.InstanceNumber for ds in views] == [1, 2, 3] and len({ds.SOPInstanceUID for ds in views}) == 3
    assert [ds.pixel_array.shape for ds in views] == [(20, 24, 3)] * 3 and views[0].pixel_array.std() > 5
    assert "view 3 of 3" in views[2].DerivationDescription
    again = batch.render_task(job, [1], str(tmp_path / "again"), threads=1, series_uid=uid)  # a task run again
    assert pydicom.dcmread(again["outputs"][0]["path"]).SOPInstanceUID == views[1].SOPInstanceUID
