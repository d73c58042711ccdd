"""NRRD through pynrrd: every encoding, detached data confined to the header's folder, 4-D lists."""

from __future__ import annotations

import bz2
import gzip

import numpy as np
import pytest

from volrend.errors import ReaderError
from volrend.registry import load_series, load_volume

CUBE = np.arange(4 * 5 * 6, dtype=np.int16).reshape(4, 5, 6) - 50  # (z, y, x): sizes 6 5 4, negative values too
HEADER = ("NRRD0004\ntype: short\ndimension: 3\nsizes: 6 5 4\nspace: right-anterior-superior\n"
          "space directions: (0.5,0,0) (0,0.75,0) (0,0,2.5)\nspace origin: (1,2,3)\nkinds: domain domain domain\n"
          "endian: {endian}\nencoding: {encoding}\n")


def _payload(encoding, endian="little"):
    raw = CUBE.astype("<i2" if endian == "little" else ">i2").tobytes()
    if encoding == "gzip":
        return gzip.compress(raw)
    if encoding == "bzip2":
        return bz2.compress(raw)
    if encoding == "ascii":
        return (" ".join(str(v) for v in CUBE.ravel()) + "\n").encode()
    return raw


@pytest.mark.parametrize("encoding", ["raw", "gzip", "bzip2", "ascii"])
@pytest.mark.parametrize("endian", ["little", "big"])
def test_every_encoding_reads_values_and_geometry(tmp_path, encoding, endian):
    path = tmp_path / "a.nrrd"
    path.write_bytes(HEADER.format(endian=endian, encoding=encoding).encode() + b"\n" + _payload(encoding, endian))
    vol, spec = load_volume(path)
    assert spec.name == "vtk"
    np.testing.assert_array_equal(vol.data, CUBE.astype(np.float32))
    assert vol.spacing == (0.5, 0.75, 2.5)
    np.testing.assert_allclose(vol.origin, (-1.0, -2.0, 3.0))  # RAS -> LPS
    np.testing.assert_allclose(vol.direction, np.diag([-1.0, -1.0, 1.0]))


@pytest.mark.parametrize("encoding", ["raw", "gzip", "bzip2"])
def test_detached_data_file_in_the_same_folder(tmp_path, encoding):
    (tmp_path / "vol.dat").write_bytes(_payload(encoding))
    (tmp_path / "vol.nhdr").write_text(HEADER.format(endian="little", encoding=encoding) + "data file: vol.dat\n\n")
    vol, _ = load_volume(tmp_path / "vol.nhdr")
    np.testing.assert_array_equal(vol.data, CUBE.astype(np.float32))


def test_detached_data_file_may_not_escape_the_folder(tmp_path):
    (tmp_path / "secret.dat").write_bytes(_payload("raw"))
    inner = tmp_path / "headers"
    inner.mkdir()
    (inner / "vol.nhdr").write_text(HEADER.format(endian="little", encoding="raw") + "data file: ../secret.dat\n\n")
    with pytest.raises(ReaderError, match=r"vol\.nhdr: detached data file '\.\./secret\.dat' lies outside the "
                                          r"header's folder .*--allow-outside-data"):
        load_volume(inner / "vol.nhdr")
    (inner / "abs.nhdr").write_text(HEADER.format(endian="little", encoding="raw")
                                    + f"data file: {tmp_path / 'secret.dat'}\n\n")
    with pytest.raises(ReaderError, match="lies outside the header's folder"):
        load_volume(inner / "abs.nhdr")
    vol, _ = load_volume(inner / "vol.nhdr", allow_outside_data=True)
    np.testing.assert_array_equal(vol.data, CUBE.astype(np.float32))
    (inner / "list.nhdr").write_text(HEADER.format(endian="little", encoding="raw") + "data file: LIST\na.raw\n\n")
    with pytest.raises(ReaderError, match=r"list\.nhdr: NRRD data file 'LIST' names several files"):
        load_volume(inner / "list.nhdr")


def test_four_d_list_is_a_series_and_vectors_are_refused(tmp_path):
    frames = np.stack([CUBE, CUBE * 2, CUBE + 7], axis=-1)  # (z, y, x, frame): the list axis varies fastest
    head = ("NRRD0004\ntype: short\ndimension: 4\nsizes: 3 6 5 4\nspace: left-posterior-superior\n"
            "space directions: none (1,0,0) (0,1,0) (0,0,2)\nkinds: list domain domain domain\nendian: little\n"
            "encoding: raw\n\n")
    (tmp_path / "f.nrrd").write_bytes(head.encode() + frames.astype("<i2").tobytes())
    series, _ = load_series(tmp_path / "f.nrrd")
    assert len(series) == 3 and series.labels == (0, 1, 2)
    np.testing.assert_array_equal(series.frame(1).data, (CUBE * 2).astype(np.float32))
    assert series.frame(2).spacing == (1.0, 1.0, 2.0)
    vol, _ = load_volume(tmp_path / "f.nrrd", frame=2)
    np.testing.assert_array_equal(vol.data, (CUBE + 7).astype(np.float32))
    (tmp_path / "v.nrrd").write_bytes(head.replace("kinds: list", "kinds: vector").encode()
                                      + frames.astype("<i2").tobytes())
    with pytest.raises(ReaderError, match=r"v\.nrrd: NRRD holds vector data \(3 components per voxel\)"):
        load_volume(tmp_path / "v.nrrd")


def test_header_errors_name_the_file(tmp_path):
    (tmp_path / "bad.nrrd").write_bytes(b"NRRD0004\ntype: short\ndimension: 3\nsizes: 6 5\nencoding: raw\n\n")
    with pytest.raises(ReaderError, match=r"bad\.nrrd: NRRD header says dimension 3 but gives 2 sizes"):
        load_volume(tmp_path / "bad.nrrd")
    (tmp_path / "two.nrrd").write_bytes(b"NRRD0004\ntype: short\ndimension: 2\nsizes: 6 5\nendian: little\n"
                                        b"encoding: raw\n\n" + b"\0" * 60)
    with pytest.raises(ReaderError, match=r"two\.nrrd: NRRD is 2-D with sizes \[6, 5\]"):
        load_volume(tmp_path / "two.nrrd")
