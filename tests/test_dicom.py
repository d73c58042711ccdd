"""DICOM reader: pydicom's own test files and series written here, geometry and values."""

from __future__ import annotations

import os
import random
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

pydicom = pytest.importorskip("pydicom")
from pydicom.data import get_testdata_file  # noqa: E402

from volrend.errors import ReaderError  # noqa: E402
from volrend.registry import find_reader, load_volume  # noqa: E402
from volrend_plugins.readers.dicom import DicomWarning, load_dicom  # noqa: E402
from dicom_writer import write_enhanced, write_series  # noqa: E402

TESTDATA = Path(get_testdata_file("CT_small.dcm")).parent
DICOMDIRTESTS = TESTDATA / "dicomdirtests"
CT5N = DICOMDIRTESTS / "98892001" / "CT5N"


def _stack(nz=5, rows=6, cols=7, seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 3000, size=(nz, rows, cols)).astype(np.uint16)


def _world(vol, ijk):
    return (vol.index_to_world_matrix() @ np.r_[np.asarray(ijk, float), 1.0])[:3]


# --------------------------------------------------------------------------- pydicom's files
def test_pydicom_ct_series_sorted_by_position_not_instance_number():
    # Instance Numbers 6..10 run from z = +8.76 down to z = -1.24: position order is reversed.
    vol = load_dicom(CT5N)
    assert vol.dims == (16, 16, 5)
    np.testing.assert_allclose(vol.spacing, (0.488281, 0.488281, 2.5), atol=1e-6)
    np.testing.assert_allclose(vol.origin, (-72.199997, -143.0, -1.2375), atol=1e-6)
    np.testing.assert_allclose(vol.direction, np.eye(3), atol=1e-9)
    assert vol.units == "HU" and vol.modality == "CT"
    assert vol.default_window == (40.0, 400.0)
    assert vol.description == "SmartScore - Gated 0.5 sec"
    by_z = sorted((float(pydicom.dcmread(f).ImagePositionPatient[2]), f) for f in CT5N.iterdir())
    for k, (_, f) in enumerate(by_z):
        ds = pydicom.dcmread(f)
        expected = ds.pixel_array * float(ds.RescaleSlope) + float(ds.RescaleIntercept)
        np.testing.assert_array_equal(vol.data[k], expected.astype(np.float32))


def test_pydicom_mr_single_file_and_rle_and_uncompressed_agree():
    plain = load_dicom(get_testdata_file("MR_small.dcm"))
    rle = load_dicom(get_testdata_file("MR_small_RLE.dcm"))
    assert plain.dims == (64, 64, 1)
    np.testing.assert_array_equal(plain.data, rle.data)
    np.testing.assert_allclose(plain.spacing[:2], (0.3125, 0.3125))
    assert plain.modality == "MR" and plain.units == ""
    ds = pydicom.dcmread(get_testdata_file("MR_small.dcm"))
    np.testing.assert_array_equal(plain.data[0], ds.pixel_array.astype(np.float32))
    iop = np.array(ds.ImageOrientationPatient, float)
    np.testing.assert_allclose(plain.direction[:, 0], iop[:3] / np.linalg.norm(iop[:3]), atol=1e-6)
    np.testing.assert_allclose(plain.origin, np.array(ds.ImagePositionPatient, float))


def test_rt_dose_multiframe_rle_grid_frame_offsets():
    # 15-frame RT Dose (RLE, numpy-only decoder) placed by Grid Frame Offset Vector.
    ref = load_dicom(get_testdata_file("rtdose.dcm"))
    rle = load_dicom(get_testdata_file("rtdose_rle.dcm"))
    assert ref.dims == (10, 10, 15)
    np.testing.assert_allclose(ref.spacing, (10.0, 10.0, 5.0))
    np.testing.assert_array_equal(ref.data, rle.data)
    ds = pydicom.dcmread(get_testdata_file("rtdose.dcm"))
    np.testing.assert_allclose(ref.data, (ds.pixel_array * float(ds.DoseGridScaling)).astype(np.float32))


@pytest.mark.parametrize("name,module", [
    ("MR_small_jpeg_ls_lossless.dcm", "libjpeg"),
    ("MR_small_jp2klossless.dcm", "openjpeg"),
])
def test_compressed_variants_match_uncompressed(name, module):
    pytest.importorskip(module, reason=f"optional decoder {module} (the 'jpeg' extra) is not installed")
    plain = load_dicom(get_testdata_file("MR_small.dcm"))
    other = load_dicom(get_testdata_file(name))
    np.testing.assert_array_equal(plain.data, other.data)


def test_missing_decoder_names_the_extra(monkeypatch):
    import pydicom.pixels as pixels
    from pydicom.uid import JPEGLSLossless

    path = get_testdata_file("MR_small_jpeg_ls_lossless.dcm")
    if pixels.get_decoder(JPEGLSLossless).is_available:
        # The decoder is installed here: hide it to get the message a user without it sees.
        class _Missing:
            is_available = False

        original = pixels.get_decoder
        monkeypatch.setattr(pixels, "get_decoder", lambda ts: _Missing() if ts == JPEGLSLossless else original(ts))
    with pytest.raises(ReaderError) as err:
        load_dicom(path)
    msg = str(err.value)
    assert "MR_small_jpeg_ls_lossless.dcm: pixel data is compressed as JPEG-LS Lossless" in msg
    assert "pip install 'volrend[jpeg]'" in msg


def test_truncated_pydicom_file_is_an_error_naming_it():
    with pytest.raises(ReaderError, match=r"MR_truncated\.dcm: corrupt or truncated pixel data"):
        load_dicom(get_testdata_file("MR_truncated.dcm"))


def test_file_without_pixel_data_is_an_error_naming_it(tmp_path):
    shutil.copy(get_testdata_file("rtplan.dcm"), tmp_path / "plan.dcm")
    with pytest.raises(ReaderError, match=r"plan\.dcm: DICOM file has no pixel data \(RT Plan Storage\)"):
        load_dicom(tmp_path)


def test_localizer_with_varying_orientation_is_refused():
    with pytest.raises(ReaderError, match="Image Orientation \\(Patient\\) varies between slices"):
        load_dicom(DICOMDIRTESTS / "98892003" / "MR700")


def test_dicomdir_lists_series_then_loads_the_chosen_one():
    with pytest.raises(ReaderError) as err:
        load_dicom(DICOMDIRTESTS / "DICOMDIR")
    msg = str(err.value)
    assert "holds 13 DICOM series" in msg and "--series" in msg
    uid = pydicom.dcmread(next(CT5N.iterdir())).SeriesInstanceUID
    assert f"{uid} ('SmartScore - Gated 0.5 sec', 5 slices)" in msg
    vol = load_dicom(DICOMDIRTESTS / "DICOMDIR", series=uid)
    np.testing.assert_array_equal(vol.data, load_dicom(CT5N).data)


def test_registry_picks_dicom_for_folder_and_dicomdir():
    assert find_reader(CT5N).name == "dicom"
    assert find_reader(DICOMDIRTESTS / "DICOMDIR").name == "dicom"
    assert find_reader(get_testdata_file("CT_small.dcm")).name == "dicom"


# --------------------------------------------------------------------------- series written here
def test_shuffled_file_names_and_reversed_positions(tmp_path):
    data = _stack(6)
    names = [f"img{n}.dcm" for n in random.Random(3).sample(range(100), 6)]
    # Slices written top-down, Instance Numbers ascending with the file list (misleading).
    positions = [(5.0, -3.0, 40.0 - 2.0 * k) for k in range(6)]
    write_series(tmp_path, data, pixel_spacing=(0.7, 0.6), positions=positions, filenames=names,
                 intercept=-1000.0, window=(50, 350))
    vol = load_dicom(tmp_path)
    assert vol.dims == (7, 6, 6)
    np.testing.assert_allclose(vol.spacing, (0.6, 0.7, 2.0))
    np.testing.assert_allclose(vol.origin, (5.0, -3.0, 30.0))
    np.testing.assert_array_equal(vol.data, (data[::-1].astype(np.float64) - 1000.0).astype(np.float32))
    assert vol.default_window == (50.0, 350.0)


def test_oblique_orientation_keeps_geometry(tmp_path):
    a = np.radians(30.0)
    row = np.array([np.cos(a), np.sin(a), 0.0])
    col = np.array([0.0, 0.0, -1.0])  # coronal-ish oblique, column runs toward the feet
    normal = np.cross(row, col)
    data = _stack(4)
    origin = np.array([-10.0, 20.0, 30.0])
    positions = [origin + 1.25 * k * normal for k in range(4)]
    order = [2, 0, 3, 1]
    write_series(tmp_path, data[order], positions=[positions[k] for k in order], pixel_spacing=(0.5, 0.4),
                 orientation=(*row, *col))
    vol = load_dicom(tmp_path)
    np.testing.assert_allclose(vol.direction, np.column_stack([row, col, normal]), atol=1e-6)
    np.testing.assert_allclose(vol.spacing, (0.4, 0.5, 1.25), atol=1e-6)
    np.testing.assert_allclose(vol.origin, origin, atol=1e-6)
    np.testing.assert_array_equal(vol.data, data.astype(np.float32))
    # Pixel (column 3, row 2) of slice 1 sits where DICOM says it does.
    np.testing.assert_allclose(_world(vol, (3, 2, 1)), positions[1] + 3 * 0.4 * row + 2 * 0.5 * col, atol=1e-5)


def test_gantry_tilt_kept_as_a_skewed_grid_without_resampling(tmp_path):
    # Axial slices, table moving along z, but slices stacked with a shift of one row per slice
    # along the column direction: tilt = atan(0.5 mm / 2 mm) = 14.04 degrees.
    rows, cols, nz = 8, 5, 4
    base = np.zeros((rows, cols), np.int32)
    base[2, :] = 1000
    data = np.stack([base] * nz).astype(np.uint16)
    positions = [(0.0, 0.5 * k, 2.0 * k) for k in range(nz)]
    write_series(tmp_path, data, positions=positions, pixel_spacing=(0.5, 0.5))
    for strict in (False, True):  # nothing is resampled, so strict mode accepts it too
        with warnings.catch_warnings():
            warnings.simplefilter("error", DicomWarning)
            vol = load_dicom(tmp_path, strict=strict)
        assert vol.skewed
        np.testing.assert_array_equal(vol.data, data.astype(np.float32))  # the pixels as stored
        # every voxel sits where its slice's Image Position (Patient) puts it
        for k in range(nz):
            np.testing.assert_allclose(_world(vol, (3, 2, k)), np.array(positions[k]) + (1.5, 1.0, 0.0), atol=1e-9)
        assert vol.axis_angles[1] == pytest.approx(90.0) and vol.axis_angles[0] == pytest.approx(90 - 14.036, abs=1e-3)


def test_missing_slice_warns_with_gap_and_resamples(tmp_path):
    data = (np.arange(6)[:, None, None] * 100 + np.zeros((6, 3, 4))).astype(np.uint16)
    keep = [0, 1, 3, 4, 5]  # slice 2 (z = 5 mm) is missing
    write_series(tmp_path, data[keep], positions=[(0.0, 0.0, 2.5 * k) for k in keep],
                 filenames=[f"s{k}.dcm" for k in keep])
    with pytest.warns(DicomWarning) as rec:
        vol = load_dicom(tmp_path)
    msg = str(rec[0].message)
    assert "5.000 mm between s1.dcm (at 2.500 mm) and s3.dcm (at 7.500 mm), expected 2.500 mm" in msg
    assert "about 1 slice(s) missing" in msg and "resampled onto 6 slices 2.500 mm apart" in msg
    assert vol.dims == (4, 3, 6)
    assert vol.spacing[2] == pytest.approx(2.5)
    np.testing.assert_allclose(vol.data[:, 0, 0], [0, 100, 200, 300, 400, 500])  # linear fill of the gap
    with pytest.raises(ReaderError, match="missing or unevenly spaced slices: 5.000 mm between s1.dcm.*strict"):
        load_dicom(tmp_path, strict=True)
    with pytest.raises(ReaderError, match="strict"):
        load_volume(tmp_path, strict=True)


def test_two_series_in_one_folder_and_series_option(tmp_path):
    write_series(tmp_path, _stack(3, seed=1), series_description="first", uid_seed="a",
                 filenames=[f"a{k}.dcm" for k in range(3)])
    write_series(tmp_path, _stack(5, seed=2), series_description="second", uid_seed="b", series_number=2,
                 filenames=[f"b{k}.dcm" for k in range(5)])
    uids = {pydicom.dcmread(tmp_path / f).SeriesDescription: pydicom.dcmread(tmp_path / f).SeriesInstanceUID
            for f in ("a0.dcm", "b0.dcm")}
    with pytest.raises(ReaderError) as err:
        load_dicom(tmp_path)
    msg = str(err.value)
    assert "holds 2 DICOM series" in msg
    assert f"{uids['first']} ('first', 3 slices)" in msg and f"{uids['second']} ('second', 5 slices)" in msg
    vol = load_dicom(tmp_path, series=uids["second"])
    assert vol.dims[2] == 5 and vol.description == "second"
    np.testing.assert_array_equal(vol.data, _stack(5, seed=2).astype(np.float32))
    with pytest.raises(ReaderError, match="no series with Series Instance UID 1.2.3"):
        load_dicom(tmp_path, series="1.2.3")


def test_stray_text_file_skipped_with_warning(tmp_path):
    write_series(tmp_path, _stack(3))
    (tmp_path / "notes.txt").write_text("scanned on tuesday\n")
    with pytest.warns(DicomWarning, match=r"notes\.txt: not a DICOM file, skipped"):
        vol = load_dicom(tmp_path)
    assert vol.dims == (7, 6, 3)


def test_truncated_file_in_series_is_an_error_naming_it(tmp_path):
    paths = write_series(tmp_path, _stack(4))
    raw = paths[2].read_bytes()
    paths[2].write_bytes(raw[: len(raw) - 40])
    with pytest.raises(ReaderError, match=r"IM0002\.dcm: corrupt or truncated"):
        load_dicom(tmp_path)
    paths[2].write_bytes(raw[:300])  # cut inside the header
    with pytest.raises(ReaderError, match=r"IM0002\.dcm: DICOM file is truncated or corrupt"):
        load_dicom(tmp_path)


def test_list_of_files(tmp_path):
    paths = write_series(tmp_path, _stack(4), slice_spacing=3.0)
    vol = load_dicom([paths[3], paths[1], paths[0], paths[2]])
    assert vol.spacing[2] == pytest.approx(3.0)
    np.testing.assert_array_equal(vol.data, _stack(4).astype(np.float32))


def test_spacing_from_positions_not_slice_thickness(tmp_path):
    write_series(tmp_path, _stack(3), slice_spacing=1.5, slice_thickness=5.0)
    assert load_dicom(tmp_path).spacing[2] == pytest.approx(1.5)


def test_monochrome1_inverted_and_window_follows(tmp_path):
    data = np.array([[[0, 100], [4000, 4095]]] * 2, np.uint16)
    write_series(tmp_path, data, photometric="MONOCHROME1", bits_stored=12, window=(1000, 500))
    vol = load_dicom(tmp_path)
    np.testing.assert_array_equal(vol.data[0], [[4095, 3995], [95, 0]])
    assert vol.default_window == (3095.0, 500.0)


def test_rle_series_matches_uncompressed(tmp_path):
    data = _stack(3)
    write_series(tmp_path / "plain", data, intercept=-1024)
    write_series(tmp_path / "rle", data, intercept=-1024, rle=True)
    assert pydicom.dcmread(tmp_path / "rle" / "IM0000.dcm").file_meta.TransferSyntaxUID.name == "RLE Lossless"
    np.testing.assert_array_equal(load_dicom(tmp_path / "plain").data, load_dicom(tmp_path / "rle").data)


def test_enhanced_multiframe_per_frame_groups(tmp_path):
    data = _stack(5, seed=7)
    a = np.radians(20.0)
    row, col = np.array([1.0, 0.0, 0.0]), np.array([0.0, np.cos(a), np.sin(a)])
    normal = np.cross(row, col)
    positions = [np.array([1.0, 2.0, 3.0]) + 0.8 * k * normal for k in range(5)]
    path = write_enhanced(tmp_path / "enh.dcm", data, positions=positions, orientation=(*row, *col),
                          pixel_spacing=(0.9, 0.7), slope=2.0, intercept=-5.0, window=(100, 80),
                          frame_order=[4, 1, 3, 0, 2], rle=True, series_description="enhanced")
    vol = load_dicom(path)
    assert vol.dims == (7, 6, 5)
    np.testing.assert_allclose(vol.spacing, (0.7, 0.9, 0.8), atol=1e-6)
    np.testing.assert_allclose(vol.direction, np.column_stack([row, col, normal]), atol=1e-6)
    np.testing.assert_allclose(vol.origin, positions[0], atol=1e-6)
    np.testing.assert_array_equal(vol.data, (data * 2.0 - 5.0).astype(np.float32))
    assert vol.default_window == (100.0, 80.0) and vol.description == "enhanced"


def test_duplicate_positions_refused(tmp_path):
    write_series(tmp_path, _stack(3), positions=[(0, 0, 0), (0, 0, 1), (0, 0, 1)])
    with pytest.raises(ReaderError, match="lie at the same position along the slice normal"):
        load_dicom(tmp_path)


def test_no_images_at_all(tmp_path):
    (tmp_path / "a.txt").write_text("x")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DicomWarning)
        with pytest.raises(ReaderError, match="no DICOM images found"):
            load_dicom(tmp_path)


# --------------------------------------------------------------------------- the bundled CT
SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"


def test_bundled_ct_dicom_equals_vti():
    dcm = load_dicom(SAMPLE / "ct_head_dicom", strict=True)
    vti, _ = load_volume(SAMPLE / "ct_head.vti")
    np.testing.assert_array_equal(dcm.data, vti.data)
    assert dcm.spacing == vti.spacing and dcm.origin == vti.origin
    np.testing.assert_array_equal(dcm.direction, vti.direction)
    assert dcm.units == vti.units == "HU" and dcm.modality == "CT"
    assert pydicom.dcmread(SAMPLE / "ct_head_dicom" / "CT000.dcm").file_meta.TransferSyntaxUID.name == "RLE Lossless"
    assert len(os.listdir(SAMPLE / "ct_head_dicom")) == 108


def test_unknown_transfer_syntax_is_an_error_naming_the_file(tmp_path):
    ds = pydicom.dcmread(get_testdata_file("MR_small.dcm"))
    ds.file_meta.TransferSyntaxUID = pydicom.uid.UID("1.2.3.4.5.6.7")  # no decoder knows it
    path = tmp_path / "odd.dcm"
    ds.save_as(path, enforce_file_format=True)
    with pytest.raises(ReaderError, match=r"odd\.dcm: transfer syntax 1\.2\.3\.4\.5\.6\.7 .*is not supported"):
        load_dicom(path)


def test_decoder_plugin_failing_at_decode_names_the_extra(monkeypatch):
    # pydicom can report a decoder available and still fail when its plugin is missing
    def broken(self):
        raise RuntimeError("Unable to decompress: the plugin is missing dependencies")

    monkeypatch.setattr(pydicom.dataset.Dataset, "pixel_array", property(broken))
    with pytest.raises(ReaderError, match=r"MR_small\.dcm: no decoder for .*pip install 'volrend\[jpeg\]'"):
        load_dicom(get_testdata_file("MR_small.dcm"))
