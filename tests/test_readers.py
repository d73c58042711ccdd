"""Non-DICOM readers: NIfTI, NRRD, MetaImage, VTI, CCP4/MRC, .npy/.npz, raw; volrend.data."""

from __future__ import annotations

import gzip
import struct
from pathlib import Path

import numpy as np
import pytest

from volrend import data as sample
from volrend.errors import ReaderError
from volrend.registry import load_volume
from volrend.volume import Volume

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
LPS_FROM_RAS = np.diag([-1.0, -1.0, 1.0])

# Every voxel holds a distinct value, so a voxel can be found again after any reordering.
CUBE = np.arange(4 * 5 * 6, dtype=np.int16).reshape(4, 5, 6)  # (z, y, x): nx=6, ny=5, nz=4
PROBES = [(0, 0, 0), (5, 0, 0), (0, 4, 0), (0, 0, 3), (5, 4, 3), (2, 3, 1)]


def _world_of_file_voxel(vol: Volume, ijk) -> np.ndarray:
    """World position the volume gives the voxel stored at file index ``ijk``."""
    value = CUBE[ijk[2], ijk[1], ijk[0]]
    k, j, i = np.argwhere(vol.data == value)[0]
    return (vol.index_to_world_matrix() @ np.array([i, j, k, 1.0]))[:3]


def _assert_geometry(vol, truth):
    for ijk in PROBES:
        np.testing.assert_allclose(_world_of_file_voxel(vol, ijk), truth(np.array(ijk, float)), atol=1e-4)


# --------------------------------------------------------------------------- NIfTI
def _quaternion_matrix(b, c, d):
    a = np.sqrt(max(0.0, 1 - (b * b + c * c + d * d)))
    return np.array([[a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
                     [2 * (b * c + a * d), a * a + c * c - b * b - d * d, 2 * (c * d - a * b)],
                     [2 * (b * d - a * c), 2 * (c * d + a * b), a * a + d * d - c * c - b * b]])


def _write_nifti(path, pixdim, qform=None, sform=None, slope=0.0, inter=0.0):
    """A NIfTI-1 single file written byte by byte from the standard's header layout."""
    nz, ny, nx = CUBE.shape
    h = bytearray(352)
    struct.pack_into("<i", h, 0, 348)
    struct.pack_into("<8h", h, 40, 3, nx, ny, nz, 1, 1, 1, 1)
    struct.pack_into("<hh", h, 70, 4, 16)  # DT_INT16
    qfac = 1.0 if qform is None else qform[0]
    struct.pack_into("<8f", h, 76, qfac, *pixdim, 0, 0, 0, 0)
    struct.pack_into("<f", h, 108, 352.0)
    struct.pack_into("<ff", h, 112, slope, inter)
    struct.pack_into("<B", h, 123, 2)  # mm
    if qform is not None:
        struct.pack_into("<h", h, 252, 1)
        struct.pack_into("<6f", h, 256, *qform[1:])
    if sform is not None:
        struct.pack_into("<h", h, 254, 2)
        struct.pack_into("<12f", h, 280, *np.asarray(sform, float)[:3].ravel())
    h[344:348] = b"n+1\0"
    payload = bytes(h) + CUBE.astype("<i2").tobytes()
    if str(path).endswith(".gz"):
        payload = gzip.compress(payload)
    Path(path).write_bytes(payload)


PIXDIM = (0.8, 0.9, 2.0)


@pytest.mark.parametrize("qform", [
    (1.0, 0.0, 0.0, 1.0, 5.0, 6.0, 7.0),  # 180° about z
    (-1.0, 0.1, -0.2, 0.3, 10.0, -20.0, 30.0),  # oblique, left-handed (qfac = -1)
])
def test_nifti_qform_maps_voxels_to_lps(tmp_path, qform):
    path = tmp_path / "q.nii.gz"
    _write_nifti(path, PIXDIM, qform=qform)
    vol, spec = load_volume(path)
    assert spec.name == "vtk"
    qfac, b, c, d, *offset = qform
    rot = _quaternion_matrix(b, c, d)
    scale = np.array(PIXDIM) * np.array([1.0, 1.0, qfac])
    _assert_geometry(vol, lambda ijk: LPS_FROM_RAS @ (rot @ (scale * ijk) + np.array(offset)))
    np.testing.assert_allclose(sorted(vol.spacing), sorted(PIXDIM), rtol=1e-6)


def test_nifti_sform_wins_and_scaling_applied(tmp_path):
    sform = np.array([[0.0, -0.9, 0.0, 1.0], [0.8, 0.0, 0.0, 2.0], [0.0, 0.0, -2.0, 3.0]])  # improper
    path = tmp_path / "s.nii"
    _write_nifti(path, PIXDIM, qform=(1.0, 0.0, 0.0, 0.0, 99.0, 99.0, 99.0), sform=sform)
    vol, _ = load_volume(path)
    _assert_geometry(vol, lambda ijk: LPS_FROM_RAS @ (sform @ np.r_[ijk, 1.0]))
    path2 = tmp_path / "scaled.nii"
    _write_nifti(path2, PIXDIM, sform=sform, slope=2.0, inter=-10.0)
    vol2, _ = load_volume(path2)
    np.testing.assert_allclose(np.sort(vol2.data.ravel()), np.sort(CUBE.ravel() * 2.0 - 10.0))


# --------------------------------------------------------------------------- MetaImage, NRRD, VTI
def test_metaimage_transform_matrix_itk_convention(tmp_path):
    header = ("ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\n"
              "TransformMatrix = 0 1 0 -1 0 0 0 0 1\nOffset = 10 20 30\nElementSpacing = 0.8 0.9 2\n"
              "DimSize = 6 5 4\nElementType = MET_SHORT\nElementDataFile = LOCAL\n")
    path = tmp_path / "a.mha"
    path.write_bytes(header.encode() + CUBE.astype("<i2").tobytes())
    vol, _ = load_volume(path)
    # Row n of TransformMatrix is the direction of index axis n (ITK).
    axes = np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]], float).T
    _assert_geometry(vol, lambda ijk: np.array([10, 20, 30.0]) + axes @ (np.array([0.8, 0.9, 2.0]) * ijk))


@pytest.mark.parametrize("space,flip", [("left-posterior-superior", (1, 1, 1)), ("RAS", (-1, -1, 1))])
@pytest.mark.parametrize("encoding", ["raw", "gzip"])
def test_nrrd_space_directions(tmp_path, space, flip, encoding):
    payload = CUBE.astype("<i2").tobytes()
    if encoding == "gzip":
        payload = gzip.compress(payload)
    header = (f"NRRD0004\ntype: short\ndimension: 3\nspace: {space}\nsizes: 6 5 4\n"
              "space directions: (0,0.8,0) (-0.9,0,0) (0,0,2)\nkinds: domain domain domain\n"
              f"endian: little\nencoding: {encoding}\nspace origin: (10,20,30)\n\n")
    path = tmp_path / "a.nrrd"
    path.write_bytes(header.encode() + payload)
    vol, _ = load_volume(path)
    lin = np.diag(flip) @ np.column_stack([(0, 0.8, 0), (-0.9, 0, 0), (0, 0, 2)])
    _assert_geometry(vol, lambda ijk: np.diag(flip) @ np.array([10, 20, 30.0]) + lin @ ijk)


def test_nrrd_detached_header_and_errors(tmp_path):
    (tmp_path / "a.raw").write_bytes(CUBE.astype(">i2").tobytes())
    (tmp_path / "a.nhdr").write_text("NRRD0004\ntype: short\ndimension: 3\nsizes: 6 5 4\nspacings: 1 2 3\n"
                                     "endian: big\nencoding: raw\ndata file: a.raw\n\n")
    vol, _ = load_volume(tmp_path / "a.nhdr")
    np.testing.assert_array_equal(vol.data, CUBE)
    assert vol.spacing == (1.0, 2.0, 3.0)
    (tmp_path / "b.nrrd").write_bytes(b"NRRD0004\ntype: short\ndimension: 3\nsizes: 6 5 4\nendian: little\n"
                                      b"encoding: raw\n\n" + b"\0" * 10)
    with pytest.raises(ReaderError, match=r"b\.nrrd: NRRD data does not hold the 120 values sizes \[6, 5, 4\]"):
        load_volume(tmp_path / "b.nrrd")


def test_vti_keeps_geometry_and_field_data():
    vol = sample.load_ct_head()
    assert vol.dims == (256, 256, 108) and vol.spacing == (0.957, 0.957, 1.5)
    np.testing.assert_array_equal(vol.direction, np.diag([-1.0, -1.0, 1.0]))
    assert vol.units == "HU" and vol.modality == "CT" and vol.value_range == (-1024.0, 2986.0)


# --------------------------------------------------------------------------- CCP4/MRC
def _write_mrc(path, data_file_order, mapcrs, nstart, cell, sampling, origin=(0.0, 0.0, 0.0)):
    import mrcfile

    with mrcfile.new(path, overwrite=True) as mrc:
        mrc.set_data(data_file_order.astype(np.float32))
        h = mrc.header
        h.mapc, h.mapr, h.maps = mapcrs
        h.nxstart, h.nystart, h.nzstart = nstart
        h.mx, h.my, h.mz = sampling
        h.cella = cell
        h.origin = origin


def test_mrc_axis_order_nstart_and_cell(tmp_path):
    # World X has 6 samples, Y 5, Z 4.  The file stores columns along Y, rows along Z,
    # sections along X (MAPC=2, MAPR=3, MAPS=1): array (sections, rows, columns) = (X, Z, Y).
    world = CUBE.astype(np.float32)  # (z, y, x)
    file_order = np.transpose(world, (2, 0, 1))  # (x, z, y)
    path = tmp_path / "m.map"
    # nstart in column/row/section order: Y starts at -2, Z at 7, X at 3.
    _write_mrc(path, file_order, (2, 3, 1), (-2, 7, 3), cell=(12.0, 10.0, 6.0), sampling=(24, 20, 12))
    vol, spec = load_volume(path)
    assert spec.name == "mrc"
    np.testing.assert_array_equal(vol.data, world)
    assert vol.dims == (6, 5, 4)
    np.testing.assert_allclose(vol.spacing, (0.5, 0.5, 0.5))
    np.testing.assert_allclose(vol.origin, (3 * 0.5, -2 * 0.5, 7 * 0.5))
    assert vol.units == "e/Å^3" and vol.modality == "EM"


def test_mrc_header_origin_used_when_set(tmp_path):
    path = tmp_path / "em.mrc"
    _write_mrc(path, CUBE.astype(np.float32), (1, 2, 3), (0, 0, 0), cell=(6.0, 5.0, 8.0), sampling=(6, 5, 4),
               origin=(100.0, 200.0, 300.0))
    vol, _ = load_volume(path)
    np.testing.assert_allclose(vol.spacing, (1.0, 1.0, 2.0))
    np.testing.assert_allclose(vol.origin, (100.0, 200.0, 300.0))
    np.testing.assert_array_equal(vol.data, CUBE)


def test_mrc_bad_axes_and_oblique_cell(tmp_path):
    import mrcfile

    path = tmp_path / "bad.mrc"
    _write_mrc(path, CUBE.astype(np.float32), (1, 1, 3), (0, 0, 0), cell=(6.0, 5.0, 4.0), sampling=(6, 5, 4))
    with pytest.raises(ReaderError, match=r"bad\.mrc: MAPC/MAPR/MAPS = \(1, 1, 3\) is not a permutation"):
        load_volume(path)
    _write_mrc(path, CUBE.astype(np.float32), (1, 2, 3), (0, 0, 0), cell=(6.0, 5.0, 4.0), sampling=(6, 5, 4))
    with mrcfile.open(path, mode="r+") as mrc:
        mrc.header.cellb = (30.0, 30.0, 150.0)  # three axes that cannot close a cell
    with pytest.raises(ReaderError, match=r"bad\.mrc: cell angles \[30\.0, 30\.0, 150\.0\] degrees do not form a cell"):
        load_volume(path)


def test_bundled_electron_density_map():
    vol = sample.load_electron_density()
    assert vol.dims == (76, 96, 70)  # MAPC=2, MAPR=1: the file's 96 columns run along Y
    np.testing.assert_allclose(vol.spacing, (45.8 / 84, 45.8 / 84, 89.65 / 160), rtol=1e-6)
    np.testing.assert_allclose(vol.origin, (-23 * 45.8 / 84, -4 * 45.8 / 84, 102 * 89.65 / 160), rtol=1e-6)
    assert vol.description == "Map from fft" and vol.modality == "EM"
    import mrcfile

    with mrcfile.open(sample.sample_path("1jzv.ccp4.gz")) as mrc:
        np.testing.assert_array_equal(vol.data, np.transpose(mrc.data, (0, 2, 1)))


# --------------------------------------------------------------------------- raw, numpy
def test_raw_and_raw_gz(tmp_path):
    (tmp_path / "v.raw").write_bytes(CUBE.astype(">i2").tobytes())
    vol, spec = load_volume(tmp_path / "v.raw", dims=(6, 5, 4), dtype=">i2", spacing=(1.0, 2.0, 3.0))
    assert spec.name == "raw" and vol.spacing == (1.0, 2.0, 3.0)
    np.testing.assert_array_equal(vol.data, CUBE)
    (tmp_path / "v.raw.gz").write_bytes(gzip.compress(CUBE.astype("<i2").tobytes()))
    vol2, _ = load_volume(tmp_path / "v.raw.gz", dims=(6, 5, 4), dtype="<i2")
    np.testing.assert_array_equal(vol2.data, CUBE)
    with pytest.raises(ReaderError, match=r"v\.raw\.gz: a raw file has no header; give --dims X,Y,Z and --dtype"):
        load_volume(tmp_path / "v.raw.gz")
    with pytest.raises(ReaderError, match=r"holds 240 bytes \(uncompressed\), but dims 6x5x5 of int16 \(2 bytes\) "
                                          r"need 300"):
        load_volume(tmp_path / "v.raw.gz", dims=(6, 5, 5), dtype="<i2")
    with pytest.raises(ReaderError, match="unknown dtype 'int17'"):
        load_volume(tmp_path / "v.raw", dims=(6, 5, 4), dtype="int17")


def test_numpy_npy_and_npz(tmp_path):
    np.save(tmp_path / "a.npy", CUBE)
    vol, spec = load_volume(tmp_path / "a.npy")
    assert spec.name == "numpy"
    np.testing.assert_array_equal(vol.data, CUBE)
    np.savez(tmp_path / "b.npz", data=CUBE, spacing=np.array([0.5, 0.6, 0.7]), origin=np.array([1.0, 2.0, 3.0]),
             units="HU", modality="CT")
    vol2, _ = load_volume(tmp_path / "b.npz")
    assert vol2.spacing == (0.5, 0.6, 0.7) and vol2.origin == (1.0, 2.0, 3.0)
    assert vol2.units == "HU" and vol2.modality == "CT"
    (tmp_path / "c.npy").write_bytes(b"garbage")
    with pytest.raises(ReaderError, match=r"c\.npy: not a readable NumPy file"):
        load_volume(tmp_path / "c.npy")


@pytest.mark.skipif(not (SHARED / "mrbrain_small_128x128x84_u8.raw.gz").exists(),
                    reason="the project's shared/data folder is not beside the repository")
def test_bundled_mr_matches_shared_source():
    vol = sample.load_mr_head()
    src = np.frombuffer(gzip.open(SHARED / "mrbrain_small_128x128x84_u8.raw.gz").read(), np.uint8)
    np.testing.assert_array_equal(vol.data, src.reshape(84, 128, 128))
    assert vol.modality == "MR" and vol.dims == (128, 128, 84)


def test_sample_data_dir_override(tmp_path, monkeypatch):
    monkeypatch.setenv("VOLREND_SAMPLE_DATA", str(tmp_path / "nowhere"))
    with pytest.raises(ReaderError, match=r"sample data folder .*nowhere \(VOLREND_SAMPLE_DATA\) not found"):
        sample.load_ct_head()
    monkeypatch.delenv("VOLREND_SAMPLE_DATA")
    assert (sample.sample_data_dir() / "ct_head.vti").is_file()  # the installed volrend_sample_data package
    assert sample.sample_path("ct-head") == sample.sample_data_dir() / "ct_head.vti"
    with pytest.raises(ReaderError, match="samples: ct-head, ct-head-dicom, mr-head, electron-density"):
        sample.sample_path("nothing.vti")
