"""``volrend info`` in-process, and the bundled CT DICOM series against the CT's raw data."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from volrend_app.cli import main
from dicom_writer import write_series

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_data"
CT_RAW = REPO.parent / "shared" / "data" / "cranium_ct_256x256x108_int16le.raw.gz"
RAW_ARGS = ["--dims", "256,256,108", "--dtype", "<i2", "--spacing", "0.957,0.957,1.5"]
needs_raw = pytest.mark.skipif(not CT_RAW.exists(), reason="the project's shared/data folder is not beside the repo")


def _info(capsys, *args):
    rc = main(["info", *map(str, args), "--json"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    return json.loads(out.out)


def test_info_json_keys_for_dicom(capsys):
    rec = _info(capsys, SAMPLE / "ct_head_dicom")
    assert {"reader", "dims", "spacing", "origin", "direction", "range", "units", "modality", "window"} <= set(rec)
    assert rec["reader"] == "dicom"
    assert rec["dims"] == [256, 256, 108]
    assert rec["spacing"] == [0.957, 0.957, 1.5]
    assert rec["origin"] == [0.0, 0.0, 0.0]
    assert rec["direction"] == [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]
    assert rec["range"] == [-1024.0, 2986.0]
    assert rec["units"] == "HU" and rec["modality"] == "CT"
    assert rec["window"] == [40.0, 400.0]
    assert rec["description"] == "Head CT (ProMED CT 0051), volrend sample"


def test_dicom_series_and_vti_agree_through_info(capsys):
    dcm = _info(capsys, SAMPLE / "ct_head_dicom")
    vti = _info(capsys, SAMPLE / "ct_head.vti")
    for key in ("dims", "spacing", "origin", "direction", "range", "units", "modality"):
        assert dcm[key] == vti[key], key
    assert vti["reader"] == "vtk" and vti["window"] is None


@needs_raw
def test_dicom_series_and_original_raw_agree(capsys):
    dcm = _info(capsys, SAMPLE / "ct_head_dicom")
    raw = _info(capsys, CT_RAW, *RAW_ARGS)
    assert raw["reader"] == "raw"
    for key in ("dims", "spacing", "range"):
        assert dcm[key] == raw[key], key
    # The raw file has no orientation; the series carries the VTI's (LPS) one.
    assert raw["direction"] == [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


@needs_raw
def test_dicom_series_and_raw_render_the_same():
    from volrend.camera import orbit_camera
    from volrend.registry import get_preset, load_volume
    from volrend import Renderer
    from volrend.scene import Scene
    from volrend.volume import Volume

    dcm, _ = load_volume(SAMPLE / "ct_head_dicom", strict=True)
    raw, _ = load_volume(CT_RAW, dims=(256, 256, 108), dtype="<i2", spacing=(0.957, 0.957, 1.5))
    np.testing.assert_array_equal(dcm.data, raw.data)
    src = np.frombuffer(gzip.open(CT_RAW).read(), "<i2").reshape(108, 256, 256)
    np.testing.assert_array_equal(dcm.data, src.astype(np.float32))
    # Give the raw volume the geometry the series was written with, then render both.
    placed = Volume(raw.data, spacing=raw.spacing, origin=(0, 0, 0), direction=np.diag([-1.0, -1.0, 1.0]))
    preset = get_preset("ct-bone")
    images = []
    for vol in (dcm, placed):
        scene = Scene(preset.classification, orbit_camera(vol, azimuth=30, elevation=15), shading=preset.shading,
                      image_size=(64, 64))
        images.append(Renderer(vol).render(scene).rgba)
    assert images[0].max() > 0.1  # something was drawn
    np.testing.assert_allclose(images[0], images[1], atol=1e-6, rtol=0)


def test_several_series_error_lists_uids_descriptions_counts(tmp_path, capsys):
    rng = np.random.default_rng(0)
    write_series(tmp_path, rng.integers(0, 100, (3, 4, 4)), series_description="axial", uid_seed="one",
                 filenames=["a0.dcm", "a1.dcm", "a2.dcm"])
    write_series(tmp_path, rng.integers(0, 100, (2, 4, 4)), series_description="scout", uid_seed="two",
                 series_number=2, filenames=["b0.dcm", "b1.dcm"])
    import pydicom

    uid_a = pydicom.dcmread(tmp_path / "a0.dcm").SeriesInstanceUID
    uid_b = pydicom.dcmread(tmp_path / "b0.dcm").SeriesInstanceUID
    rc = main(["info", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("volrend: error: ") and err.count("\n") == 1
    assert "holds 2 DICOM series; choose one with --series UID" in err
    assert f"{uid_a} ('axial', 3 slices)" in err and f"{uid_b} ('scout', 2 slices)" in err
    rec = _info(capsys, tmp_path, "--series", uid_b)
    assert rec["dims"] == [4, 4, 2] and rec["description"] == "scout"
    rc = main(["info", str(tmp_path), "--series", "9.9.9"])
    assert rc == 2 and "no series with Series Instance UID 9.9.9" in capsys.readouterr().err


def test_missing_slice_warns_on_stderr_or_fails_strict(tmp_path, capsys):
    data = np.zeros((4, 3, 3), np.uint16)
    write_series(tmp_path, data, positions=[(0, 0, 0), (0, 0, 1), (0, 0, 3), (0, 0, 4)])
    rec = _info(capsys, tmp_path)
    assert rec["dims"] == [3, 3, 5]
    rc = main(["info", str(tmp_path), "--json"])
    err = capsys.readouterr().err
    assert rc == 0 and err.startswith("volrend: warning: ") and "about 1 slice(s) missing" in err
    rc = main(["info", str(tmp_path), "--strict"])
    err = capsys.readouterr().err
    assert rc == 2 and "strict mode refuses to resample" in err


def test_bad_inputs_exit_2(tmp_path, capsys):
    raw = tmp_path / "x.raw"
    raw.write_bytes(b"\0" * 10)
    assert main(["info", str(raw)]) == 2
    assert "give --dims X,Y,Z and --dtype" in capsys.readouterr().err
    assert main(["info", str(raw), "--dims", "2,2,2", "--dtype", "uint8"]) == 2
    assert "holds 10 bytes, but dims 2x2x2 of uint8 (1 bytes) need 8" in capsys.readouterr().err
    assert main(["info", str(SAMPLE / "ct_head.vti"), "--dims", "2,2,2"]) == 2
    assert "reader 'vtk' does not take option(s) dims" in capsys.readouterr().err
    assert main(["info", str(tmp_path / "missing.nii")]) == 2
    assert "no such file or folder" in capsys.readouterr().err


def test_text_output_for_electron_density(capsys):
    assert main(["info", str(SAMPLE / "1jzv.ccp4.gz")]) == 0
    out = capsys.readouterr().out
    assert "reader:      mrc" in out and "description: Map from fft" in out
    assert "dims:        76 x 96 x 70 (x, y, z)" in out
    assert "spacing:     (0.545238, 0.545238, 0.560313) Å" in out
    assert "units:       e/Å^3" in out and "window:      -" in out


def test_mr_sample_through_cli(capsys):
    rec = _info(capsys, SAMPLE / "mr_head_128x128x84_u8.raw.gz", "--dims", "128,128,84", "--dtype", "uint8")
    assert rec["dims"] == [128, 128, 84] and rec["range"] == [0.0, 202.0] and rec["reader"] == "raw"
