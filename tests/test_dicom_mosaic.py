"""Siemens mosaics (nibabel's test DICOMs) and 4-D series, against hand-computed geometry and dcm2niix."""

from __future__ import annotations

import gzip
import shutil
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest

pydicom = pytest.importorskip("pydicom")
nibabel = pytest.importorskip("nibabel")

from volrend.errors import ReaderError  # noqa: E402
from volrend.registry import load_series, load_volume  # noqa: E402
from volrend.series import VolumeSeries  # noqa: E402
from volrend_plugins.readers.dicom import load_dicom, series_summary, _read_instances  # noqa: E402
from volrend_plugins.readers.dicom_series import unmosaic  # noqa: E402
from dicom_writer import write_series  # noqa: E402

NICOM_DATA = Path(nibabel.__file__).parent / "nicom" / "tests" / "data"
# siemens_dwi_{0,1000}.dcm.gz: one CBU DTI acquisition, b = 0 and b = 1000, 896 x 896 mosaics of
# 48 tiles (pixel values zeroed by nibabel, geometry intact); 0.dcm is the same header cropped to 256 x 256.
DWI = {0: "siemens_dwi_0.dcm.gz", 1000: "siemens_dwi_1000.dcm.gz"}


def _unpack(name: str, dest: Path) -> Path:
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_bytes(gzip.decompress((NICOM_DATA / name).read_bytes()))
    return dest


@pytest.fixture
def dwi_folder(tmp_path):
    for b, name in DWI.items():
        _unpack(name, tmp_path / "dwi" / f"b{b}.dcm")
    return tmp_path / "dwi"


def _patterned(src: Path, dest: Path) -> np.ndarray:
    """A copy of mosaic ``src`` whose tile k pixel (r, c) holds 64 k + 8 (r % 8) + c % 8 (12 bits stored)."""
    ds = pydicom.dcmread(src)
    rows, cols = int(ds.Rows), int(ds.Columns)
    r, c = np.mgrid[0:rows, 0:cols]
    grid = 7
    tile = (r // (rows // grid)) * grid + c // (cols // grid)
    image = (tile * 64 + (r % 8) * 8 + c % 8).astype(np.uint16)
    ds.PixelData = image.tobytes()
    ds.save_as(dest)
    return image


# --------------------------------------------------------------------------- geometry by hand
def test_mosaic_unmosaiced_with_hand_computed_geometry(tmp_path):
    path = _unpack(DWI[1000], tmp_path / "b1000.dcm")
    vol, spec = load_volume(path)
    assert spec.name == "dicom"
    assert vol.dims == (128, 128, 48) and vol.modality == "MR"
    np.testing.assert_allclose(vol.spacing, (1.796875, 1.796875, 3.0), rtol=0, atol=1e-12)
    # IPP of the whole mosaic + half the unused 768 pixels along row and column directions
    ipp = np.array([-805.0, -825.019119, -75.097641])
    row, col = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.999986, -0.005236])
    col = col / np.linalg.norm(col)
    expected = ipp + row * 1.796875 * 384 + col * 1.796875 * 384
    np.testing.assert_allclose(vol.origin, expected, atol=1e-6)
    np.testing.assert_allclose(vol.origin, (-115.0, -135.02858, -78.71048), atol=1e-4)
    # the CSA SliceNormalVector (0, 0.00523632, 0.99998629) agrees with row x column: slices ascend
    np.testing.assert_allclose(vol.direction[:, 2], (0.0, 0.00523632, 0.99998629), atol=1e-6)
    assert np.linalg.det(vol.direction) > 0


def test_unmosaic_tile_order_and_pixels(tmp_path):
    src = _unpack(DWI[1000], tmp_path / "src.dcm")
    image = _patterned(src, tmp_path / "pattern.dcm")
    vol, _ = load_volume(tmp_path / "pattern.dcm")
    assert vol.data.shape == (48, 128, 128)
    for k in (0, 1, 6, 7, 30, 47):  # tile k: block row k // 7, block column k % 7
        br, bc = divmod(k, 7)
        np.testing.assert_array_equal(vol.data[k], image[br * 128:(br + 1) * 128, bc * 128:(bc + 1) * 128])
    assert vol.data[47].min() == 47 * 64  # tile 48 (unused grid cell) is not a slice
    tiles = unmosaic(np.arange(36).reshape(6, 6), 7, 3)
    np.testing.assert_array_equal(tiles[4], [[14, 15], [20, 21]])


def test_dwi_pair_is_a_b_value_series(dwi_folder):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a complete series warns about nothing
        series, _ = load_series(dwi_folder)
    assert isinstance(series, VolumeSeries) and len(series) == 2
    assert series.axis == "b-value" and series.labels == (0.0, 1000.0) and series.unit == "s/mm²"
    rec = series.describe()
    assert rec[1]["b_value"] == 1000.0
    np.testing.assert_allclose(rec[1]["gradient"], (0.99997449, 0.00505012, -0.00505012), atol=1e-4)
    assert "7x7 tiles of 128x128, 48 slices" in rec[0]["mosaic"]
    assert series.frame(1).dims == (128, 128, 48)
    vol, _ = load_volume(dwi_folder, frame=1)
    np.testing.assert_allclose(vol.origin, series.frame(0).origin)
    with pytest.raises(ReaderError, match=r"frame 2 is out of range: this series has 2 frames \(0\.\.1\)"):
        load_volume(dwi_folder, frame=2)


def test_series_listing_counts_mosaic_slices(dwi_folder):
    instances = _read_instances(sorted(dwi_folder.iterdir()), str(dwi_folder))
    [(uid, desc, n)] = series_summary(instances)
    assert desc == "CBU_DTI_64D_1A" and n == 96  # two mosaics of 48 slices, not 2 slices


def test_cropped_mosaic_refused_naming_file(tmp_path):
    shutil.copy(NICOM_DATA / "0.dcm", tmp_path / "0.dcm")
    with pytest.raises(ReaderError, match=r"0\.dcm: mosaic of 256 x 256 pixels does not split into the 7 x 7"):
        load_volume(tmp_path / "0.dcm")


# --------------------------------------------------------------------------- against dcm2niix
@pytest.mark.skipif(shutil.which("dcm2niix") is None, reason="dcm2niix not installed (Debian package dcm2niix)")
def test_geometry_and_pixels_match_dcm2niix(tmp_path):
    src = _unpack(DWI[1000], tmp_path / "src.dcm")
    (tmp_path / "in").mkdir()
    _patterned(src, tmp_path / "in" / "pattern.dcm")
    out = tmp_path / "nii"
    out.mkdir()
    subprocess.run(["dcm2niix", "-z", "n", "-f", "conv", "-o", str(out), str(tmp_path / "in")], check=True,
                   capture_output=True)
    img = nibabel.load(out / "conv.nii")
    ref = np.asarray(img.dataobj)
    vol, _ = load_volume(tmp_path / "in" / "pattern.dcm")
    assert ref.shape == vol.dims
    # dcm2niix writes RAS; our index -> dcm2niix index must be a signed permutation (+ integer shift)
    to_lps = np.diag([-1.0, -1.0, 1.0, 1.0])
    mapping = np.linalg.inv(to_lps @ img.affine) @ vol.index_to_world_matrix()
    rounded = np.round(mapping)
    # tolerance: 1e-3 voxel (dcm2niix stores its affine in float32: ~1e-5 mm at 100 mm)
    np.testing.assert_allclose(mapping, rounded, atol=1e-3)
    assert sorted(np.abs(rounded[:3, :3]).sum(axis=0)) == [1, 1, 1]
    nx, ny, nz = vol.dims
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    ijk = np.stack([i.ravel(), j.ravel(), k.ravel(), np.ones(i.size)])
    t = (rounded @ ijk).astype(int)
    np.testing.assert_array_equal(vol.data[k.ravel(), j.ravel(), i.ravel()], ref[t[0], t[1], t[2]])


# --------------------------------------------------------------------------- 4-D series of single-frame files
def _with_tags(paths, **tags):
    for p in paths:
        ds = pydicom.dcmread(p)
        for k, v in tags.items():
            setattr(ds, k, v)
        ds.save_as(p)


def test_multi_echo_folder_is_a_series_in_echo_order(tmp_path):
    rng = np.random.default_rng(3)
    echoes = {30.0: rng.integers(0, 900, (4, 5, 6)), 10.0: rng.integers(0, 900, (4, 5, 6))}
    for n, (te, data) in enumerate(echoes.items()):
        files = write_series(tmp_path, data.astype(np.uint16), modality="MR", slice_spacing=2.0,
                             filenames=[f"e{n}_{k}.dcm" for k in range(4)][::-1], instance_numbers=[10 * n + k for k in range(4)])
        _with_tags(files, EchoTime=str(te))
    series, _ = load_series(tmp_path)
    assert series.axis == "echo time" and series.labels == (10.0, 30.0) and series.unit == "ms"
    np.testing.assert_array_equal(series.frame(0).data, echoes[10.0].astype(np.float32))
    np.testing.assert_array_equal(series.frame(1).data, echoes[30.0].astype(np.float32))
    assert series.frame(1).spacing == (1.0, 1.0, 2.0)
    with pytest.warns(UserWarning, match=r"holds 2 frames along echo time; showing frame 0 \(echo time 10 ms\)"):
        vol, _ = load_volume(tmp_path)
    np.testing.assert_array_equal(vol.data, echoes[10.0].astype(np.float32))


def test_frames_told_apart_by_instance_number_when_nothing_else(tmp_path):
    a, b = np.full((3, 4, 4), 5, np.uint16), np.full((3, 4, 4), 9, np.uint16)
    write_series(tmp_path, a, filenames=[f"a{k}.dcm" for k in range(3)], instance_numbers=[4, 5, 6])
    write_series(tmp_path, b, filenames=[f"b{k}.dcm" for k in range(3)], instance_numbers=[1, 2, 3])
    series, _ = load_series(tmp_path)
    assert series.axis == "index" and len(series) == 2
    assert series.frame(0).data.max() == 9 and series.frame(1).data.max() == 5


def test_unequal_repeats_still_refused(tmp_path):
    write_series(tmp_path, np.zeros((3, 4, 4), np.uint16), positions=[(0, 0, 0), (0, 0, 1), (0, 0, 1)])
    with pytest.raises(ReaderError, match="lie at the same position along the slice normal"):
        load_dicom(tmp_path)


def test_descending_slice_normal_keeps_storage_order_with_a_reversed_axis(tmp_path, monkeypatch):
    from nibabel.nicom import csareader

    path = _unpack(DWI[1000], tmp_path / "b1000.dcm")
    up, _ = load_volume(path)
    original = csareader.get_slice_normal
    monkeypatch.setattr(csareader, "get_slice_normal", lambda hdr: -np.asarray(original(hdr)))
    down, _ = load_volume(path)
    np.testing.assert_allclose(down.origin, up.origin, atol=1e-9)  # tile 0 is still at the corrected IPP
    np.testing.assert_allclose(down.direction[:, :2], up.direction[:, :2], atol=1e-12)
    np.testing.assert_allclose(down.direction[:, 2], -up.direction[:, 2], atol=1e-12)
    assert np.linalg.det(down.direction) < 0
    # slice 47 lies 47 * 3 mm below slice 0 along row x column
    top = down.index_to_world_matrix() @ np.array([0.0, 0.0, 47.0, 1.0])
    np.testing.assert_allclose(top[:3], np.asarray(up.origin) - 141.0 * up.direction[:, 2], atol=1e-9)
    monkeypatch.setattr(csareader, "get_slice_normal", lambda hdr: np.array([1.0, 0.0, 0.0]))
    with pytest.raises(ReaderError, match=r"b1000\.dcm: the CSA SliceNormalVector \[1\.0, 0\.0, 0\.0\] is not "
                                          r"perpendicular to the image plane"):
        load_volume(path)
