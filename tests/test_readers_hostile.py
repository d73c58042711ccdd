"""Hostile input to the readers: every header size checked, bounded decompression, no FIFO or device
read, headers vetted before VTK, no silently wrong data, and a fuzz of headers through the CLI.

Each hostile file is a tiny valid file (``hostile.py``) broken one way; a header that claims
10^15 voxels is a few bytes.  What could crash the process (VTK) or hang it (a FIFO) runs in
a subprocess with a timeout (``hostile.run_cli_cases``: many cases, one process).
"""

from __future__ import annotations

import base64
import bz2
import gzip
import io
import os
import random
import struct
import subprocess
import sys
import tracemalloc
import zipfile
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from volrend.errors import ReaderError
from volrend.registry import load_volume
from volrend_plugins.readers import limits
from volrend_plugins.readers.dicom import DicomWarning
from dicom_writer import write_enhanced, write_series  # noqa: E402

import hostile
from hostile import CUBE, clean_error, run_cli_cases

HUGE = "100000 100000 100000"  # 10^15 voxels


def _npy_header(shape, descr="<i2") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def _mrc(folder, name="v.mrc"):
    import mrcfile

    path = folder / name
    with mrcfile.new(path) as mrc:
        mrc.set_data(CUBE.astype(np.float32))
    return path


def _dicom_series(folder, slope=1.0, intercept=0.0):
    write_series(folder, CUBE.astype(np.uint16), slope=slope, intercept=intercept, modality="CT")
    return folder


def _replace_bytes(path, old: bytes, new: bytes):
    raw = path.read_bytes()
    assert raw.count(old) >= 1, old
    path.write_bytes(raw.replace(old, new))
    return path


# --------------------------------------------------------------------------- 1. sizes
def _huge_cases(tmp_path):
    """(path, options, message) where a header claims far more than the file holds."""
    import pydicom

    vti = hostile.vti(tmp_path, "huge.vti")
    _replace_bytes(vti, b'Extent="0 3 0 2 0 1"', b'Extent="0 99999 0 99999 0 99999"')
    nii = hostile.nifti_patch(hostile.nifti(tmp_path, "huge.nii"), 40, "8h", 3, 30000, 30000, 30000, 1, 1, 1, 1)
    npy = tmp_path / "huge.npy"
    npy.write_bytes(_npy_header((10**5, 10**5, 10**5)) + bytes(64))
    npz = tmp_path / "huge.npz"
    with zipfile.ZipFile(npz, "w") as archive:
        archive.writestr("data.npy", _npy_header((10**5, 10**5, 10**5)) + bytes(64))
    mrc = hostile.nifti_patch(_mrc(tmp_path, "huge.mrc"), 0, "3i", 100000, 100000, 100000)
    raw = tmp_path / "huge.raw"
    raw.write_bytes(bytes(48))
    rawgz = tmp_path / "huge.raw.gz"
    rawgz.write_bytes(gzip.compress(bytes(48)))
    enhanced = tmp_path / "frames.dcm"
    write_enhanced(enhanced, CUBE.astype(np.uint16))
    ds = pydicom.dcmread(enhanced)
    ds.NumberOfFrames = 1000000000
    ds.save_as(enhanced)
    rows = _dicom_series(tmp_path / "rows")
    first = sorted(rows.iterdir())[0]
    ds = pydicom.dcmread(first)
    ds.Rows = 4000
    ds.save_as(first)
    return [
        (hostile.metaimage(tmp_path, "huge.mha", dims=HUGE), {}, r"huge\.mha: DimSize 100000 100000 100000 of MET_SHORT need"),
        (hostile.metaimage(tmp_path, "short.mha", payload=bytes(10)), {},
         r"short\.mha: DimSize 4 3 2 of MET_SHORT need 48 bytes of data, but the file holds only 10"),
        (vti, {}, r"huge\.vti: WholeExtent 0 99999 0 99999 0 99999 \(100000 x 100000 x 100000 points\) need"),
        (nii, {}, r"huge\.nii: NIfTI dim \[30000, 30000, 30000\] of 16-bit datatype 4 need"),
        (hostile.nrrd(tmp_path, "huge.nrrd", sizes=HUGE), {},
         r"huge\.nrrd: NRRD sizes \[100000, 100000, 100000\] of type 'short' need"),
        (npy, {}, r"huge\.npy: shape \[100000, 100000, 100000\] of int16 need 2000000000000000 bytes of data, but the "
                  r"file holds only 64"),
        (npz, {}, r"huge\.npz \(array 'data'\): shape \[100000, 100000, 100000\] of int16 need"),
        (mrc, {}, r"huge\.mrc: NX NY NZ 100000 100000 100000 of MODE 2 \(4 bytes\) after the 1024-byte header need "
                  r"4000000000000000 bytes of data, but the file holds only 96"),
        (raw, {"dims": (10**5,) * 3, "dtype": "int16"},
         r"huge\.raw: holds 48 bytes, but dims 100000x100000x100000 of int16 \(2 bytes\) need 2000000000000000"),
        (rawgz, {"dims": (10**5,) * 3, "dtype": "int16"},
         r"huge\.raw\.gz: dims 100000x100000x100000 of int16 \(2 bytes\) need 2000000000000000 bytes of data, but the "
         r"file holds \d+ gzip bytes, which cannot expand to more than"),
        (enhanced, {}, r"frames\.dcm: Rows 3 x Columns 4 x Number of Frames 1000000000 x 1 sample\(s\) of 16 bits "
                       r"need 24000000000 bytes, but the Pixel Data holds only 48"),
        (rows, {}, r"IM0000\.dcm: Rows 4000 x Columns 4 x Number of Frames 1 .* need 32000 bytes, but the Pixel Data "
                   r"holds only 24"),
    ]


def test_every_header_size_is_checked_against_the_file_before_allocating(tmp_path):
    for path, options, message in _huge_cases(tmp_path):
        with pytest.raises(ReaderError, match=message):
            load_volume(path, **options)


def _honest_files(tmp_path):
    """One small valid file per reader (48 to 400 bytes of voxels)."""
    nrrd_gz = hostile.nrrd(tmp_path, "z.nrrd", encoding="gzip")
    rawgz = tmp_path / "v.raw.gz"
    rawgz.write_bytes(gzip.compress(CUBE.astype("<i2").tobytes()))
    npz = tmp_path / "v.npz"
    np.savez_compressed(npz, data=CUBE)
    return [(hostile.metaimage(tmp_path), {}), (hostile.metaimage(tmp_path, "z.mha", compressed=True), {}),
            (hostile.vti(tmp_path), {}), (hostile.nifti(tmp_path), {}),
            (hostile.nifti(tmp_path, "v.nii.gz"), {}), (hostile.nrrd(tmp_path), {}), (nrrd_gz, {}),
            (rawgz, {"dims": (4, 3, 2), "dtype": "<i2"}), (npz, {}), (_mrc(tmp_path), {}),
            (_dicom_series(tmp_path / "dicom"), {})]


def test_the_memory_budget_refuses_what_the_file_honestly_holds(tmp_path, monkeypatch):
    files = _honest_files(tmp_path)
    for path, options in files:  # every one loads, with the same values
        vol, _ = load_volume(path, **options)
        assert vol.dims == (4, 3, 2) and np.array_equal(np.asarray(vol.data, dtype=np.float64), CUBE), path
    monkeypatch.setenv(limits.MEMORY_ENV, "40")  # below the 48 bytes of the smallest
    for path, options in files:
        with pytest.raises(ReaderError, match=rf"{path.name}.* more than the memory budget of 40 bytes "
                                              rf"\({limits.MEMORY_ENV}; set"):
            load_volume(path, **options)
    monkeypatch.setenv(limits.MEMORY_ENV, "lots")
    with pytest.raises(ReaderError, match=r"VOLREND_MEMORY_LIMIT='lots' is not a size"):
        load_volume(files[0][0])


def test_memory_budget_reads_sizes_and_the_machine(monkeypatch):
    monkeypatch.delenv(limits.MEMORY_ENV, raising=False)
    assert 1 << 20 < limits.memory_budget() < 1 << 50  # MemAvailable of this machine
    for text, value in (("2G", 2 << 30), ("512M", 512 << 20), ("1000", 1000), ("1.5K", 1536), ("3GiB", 3 << 30)):
        monkeypatch.setenv(limits.MEMORY_ENV, text)
        assert limits.memory_budget() == value, text


# --------------------------------------------------------------------------- 2. compression bombs
ZEROS = bytes(1 << 20)  # 1 MiB of zeros deflates to about 1 KiB


def _bomb_cases(tmp_path):
    rawgz = tmp_path / "bomb.raw.gz"
    rawgz.write_bytes(gzip.compress(ZEROS))
    return [
        (hostile.metaimage(tmp_path, "bomb.mha", compressed=True, payload=zlib.compress(ZEROS)), {},
         r"bomb\.mha: DimSize 4 3 2 of MET_SHORT: the zlib data expands to more than the 48 bytes they need"),
        (hostile.nrrd(tmp_path, "bomb.nrrd", encoding="gzip", payload=gzip.compress(ZEROS)), {},
         r"bomb\.nrrd: NRRD sizes \[4, 3, 2\] of type 'short': the gzip data expands to more than the 48 bytes"),
        (hostile.nrrd(tmp_path, "bomb2.nrrd", encoding="bzip2", payload=bz2.compress(ZEROS)), {},
         r"bomb2\.nrrd: NRRD sizes \[4, 3, 2\] of type 'short': the bzip2 data expands to more than the 48 bytes"),
        (rawgz, {"dims": (4, 3, 2), "dtype": "<i2"},
         r"bomb\.raw\.gz: dims 4x3x2 of int16 \(2 bytes\): the gzip data expands to more than the 48 bytes"),
    ]


def test_compressed_data_past_what_the_header_promises_is_refused(tmp_path):
    for path, options, message in _bomb_cases(tmp_path):
        with pytest.raises(ReaderError, match=message):
            load_volume(path, **options)


def test_gzip_nifti_is_decompressed_no_further_than_its_header_promises(tmp_path):
    # vtkNIFTIImageReader reads the promised 400 bytes and stops: 64 MiB of zeros behind them never expand
    nii = hostile.nifti(tmp_path, "plain.nii")
    bomb = tmp_path / "bomb.nii.gz"
    bomb.write_bytes(gzip.compress(nii.read_bytes() + bytes(64 << 20), 1))
    assert bomb.stat().st_size < 1 << 20
    assert np.array_equal(load_volume(bomb)[0].data, CUBE)
    cut = tmp_path / "cut.nii.gz"
    cut.write_bytes(gzip.compress(nii.read_bytes()[:-10]))
    with pytest.raises(ReaderError, match=r"cut\.nii\.gz: vtkNIFTIImageReader failed: NIFTI file is truncated"):
        load_volume(cut)


def test_npz_member_beyond_the_budget_is_refused_before_it_is_inflated(tmp_path, monkeypatch):
    npz = tmp_path / "bomb.npz"
    np.savez_compressed(npz, data=np.zeros((64, 256, 256), np.int16))  # 8 MiB of zeros in about 8 KiB
    assert npz.stat().st_size < 64 << 10
    monkeypatch.setenv(limits.MEMORY_ENV, "1M")
    tracemalloc.start()
    try:
        with pytest.raises(ReaderError, match=r"bomb\.npz: its arrays need 8\.0 MiB .* memory budget of 1\.0 MiB"):
            load_volume(npz)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20


@pytest.mark.parametrize("codec", ["gzip", "zlib", "bzip2"])
def test_inflate_stops_one_byte_past_the_promise(codec):
    bomb = {"gzip": gzip.compress, "zlib": zlib.compress, "bzip2": bz2.compress}[codec](bytes(64 << 20))
    tracemalloc.start()
    try:
        with pytest.raises(ReaderError, match=rf"x: 1000 values: the {codec} data expands to more than the 1000"):
            limits.inflate(io.BytesIO(bomb), codec, 1000, "x", "1000 values")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 << 20  # 64 MiB of output were never held
    payload = os.urandom(3000)
    stream = {"gzip": gzip.compress, "zlib": zlib.compress, "bzip2": bz2.compress}[codec](payload)
    assert limits.inflate(io.BytesIO(stream), codec, 3000, "x", "y") == payload
    with pytest.raises(ReaderError, match=rf"holds only 3000 of the 3001 bytes"):
        limits.inflate(io.BytesIO(stream), codec, 3001, "x", "y")
    with pytest.raises(ReaderError, match=rf"the {codec} data is corrupt|cut short"):
        limits.inflate(io.BytesIO(stream[:20] + bytes(64) + stream[84:]), codec, 3000, "x", "y")


def test_multi_member_gzip_is_read_whole():
    parts = [os.urandom(100), os.urandom(50)]
    stream = gzip.compress(parts[0]) + gzip.compress(parts[1])
    assert limits.inflate(io.BytesIO(stream), "gzip", 150, "x", "y") == b"".join(parts)


# --------------------------------------------------------------------------- 3. non-regular files
def test_fifos_devices_and_folders_are_skipped_or_refused_never_read(tmp_path):
    folder = _dicom_series(tmp_path / "series")
    os.mkfifo(folder / "fifo.dcm")
    os.symlink("/dev/zero", folder / "zero.dcm")
    os.mkfifo(tmp_path / "fifo.mha")
    os.mkfifo(tmp_path / "pipe")
    os.symlink("/dev/zero", tmp_path / "x.dcm")
    os.symlink("/dev/zero", tmp_path / "zero.raw")
    (tmp_path / "folder.mha").mkdir()
    os.mkfifo(tmp_path / "data.raw")
    hostile.metaimage(tmp_path, "external.mhd").write_text(
        "NDims = 3\nDimSize = 4 3 2\nElementType = MET_SHORT\nElementDataFile = data.raw\n")
    zero_header = tmp_path / "zero.mhd"
    zero_header.write_text("NDims = 3\nDimSize = 4 3 2\nElementType = MET_SHORT\nElementDataFile = zero.raw\n")
    nhdr = tmp_path / "fifo.nhdr"
    nhdr.write_text("NRRD0004\ntype: short\ndimension: 3\nsizes: 4 3 2\nencoding: raw\nendian: little\n"
                    "data file: data.raw\n")
    cases = [["info", folder], ["info", tmp_path / "fifo.mha"], ["info", tmp_path / "pipe"],
             ["info", tmp_path / "x.dcm"], ["info", tmp_path / "folder.mha"],
             ["info", tmp_path / "external.mhd"], ["info", zero_header], ["info", nhdr],
             ["info", tmp_path / "zero.raw", "--dims", "4,3,2", "--dtype", "int16"],
             ["info", "--reader", "dicom", tmp_path / "x.dcm"]]
    results = run_cli_cases(cases, timeout=180)  # a read of a FIFO or /dev/zero would hang: the timeout fails it
    first = results[0]
    assert first["rc"] == 0, first
    warnings_ = [line for line in first["err"].splitlines() if line.startswith("volrend: warning:")]
    assert any("fifo.dcm: is a FIFO (named pipe), not a regular file; skipped" in w for w in warnings_), first
    assert any("zero.dcm: is a character device, not a regular file; skipped" in w for w in warnings_), first
    expected = ["fifo.mha: is a FIFO (named pipe), not a regular file or a folder",
                "pipe: is a FIFO (named pipe), not a regular file or a folder",
                "x.dcm: is a character device, not a regular file or a folder",
                "folder.mha: is a folder, but the 'vtk' reader reads a single file",
                "data.raw: the ElementDataFile is a FIFO (named pipe), not a regular file",
                "zero.raw: the ElementDataFile is a character device, not a regular file",
                "data.raw: the NRRD data file is a FIFO (named pipe), not a regular file",
                "zero.raw: is a character device, not a regular file or a folder",
                "x.dcm: is a character device, not a regular file or a folder"]
    for result, text in zip(results[1:], expected):
        assert text in clean_error(result), (text, result)


def test_dicom_file_list_refuses_a_device(tmp_path):
    from volrend_plugins.readers.dicom import load_dicom

    folder = _dicom_series(tmp_path / "s")
    os.symlink("/dev/zero", tmp_path / "zero.dcm")
    with pytest.raises(ReaderError, match=r"zero\.dcm: the DICOM file is a character device"):
        load_dicom([*sorted(folder.iterdir()), tmp_path / "zero.dcm"])
    with pytest.warns(DicomWarning, match=r"dangling\.dcm: is missing, not a regular file; skipped"):
        os.symlink(tmp_path / "nowhere", folder / "dangling.dcm")
        assert load_dicom(folder).dims == (4, 3, 2)


# --------------------------------------------------------------------------- 4. headers vetted before VTK
def _cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "volrend_app.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout)


def test_headers_that_crash_vtk_end_in_one_line_and_exit_2(tmp_path):
    # each of these once killed the process inside VTK (segfault in CanReadFile, std::bad_alloc)
    (tmp_path / "nonl.mha").write_bytes(b"A" * 10240)
    hostile.metaimage(tmp_path, "alloc.mha", dims=HUGE)
    vti = hostile.vti(tmp_path, "cut.vti")
    (tmp_path / "cut.vti").write_bytes(vti.read_bytes()[: vti.stat().st_size * 2 // 3])
    offset = hostile.vti(tmp_path, "offset.vti")
    _replace_bytes(offset, b'offset="0"', b'offset="1e308"')  # VTK segfaults on it
    blocks = hostile.vti(tmp_path, "blocks.vti")
    raw = bytearray(blocks.read_bytes())
    at = raw.index(b"_", raw.index(b"<AppendedData")) + 1
    raw[at:at + 4] = b"\xf0\xff\xff\xff"  # 2^32 - 16 compressed blocks: VTK aborts in std::bad_alloc
    blocks.write_bytes(bytes(raw))
    expected = {"nonl.mha": "nonl.mha: header line 1 is longer than 4096 characters (not a MetaImage header)",
                "offset.vti": "offset.vti: DataArray 'v' offset '1e308' is not a whole number",
                "blocks.vti": "blocks.vti: DataArray 'v': the compressed block header says 4294967280 blocks, more "
                              "than the",
                "alloc.mha": "alloc.mha: DimSize 100000 100000 100000 of MET_SHORT need",
                "cut.vti": "cut.vti: vtkXMLImageDataReader failed:"}
    for name, text in expected.items():
        proc = _cli("info", tmp_path / name)
        assert proc.returncode == 2, (name, proc.returncode, proc.stderr[-1000:])
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("volrend: error: ") and text in lines[0], (name, proc.stderr)


def _vetting_cases(tmp_path):
    good = hostile.vti(tmp_path, "good.vti", compressor="none").read_bytes()

    def vti(name, old, new):
        path = tmp_path / name
        assert old in good, old
        path.write_bytes(good.replace(old, new, 1))
        return path

    garbage = tmp_path / "garbage.vti"
    garbage.write_bytes(b"<VTKFile type=\"ImageData\"><ImageData WholeExtent=\"0 3 0 2 0 1\">" + os.urandom(200))
    return [
        (vti("type.vti", b'type="ImageData"', b'type="PolyData"'), r"VTKFile type 'PolyData' is not ImageData"),
        (vti("extent.vti", b'WholeExtent="0 3 0 2 0 1"', b'WholeExtent="0 3 0 x 0 1"'),
         r"WholeExtent '0 3 0 x 0 1' is not six whole numbers"),
        (vti("backwards.vti", b'WholeExtent="0 3 0 2 0 1"', b'WholeExtent="0 3 2 0 0 1"'),
         r"WholeExtent '0 3 2 0 0 1' must be six whole numbers"),
        (vti("spacing.vti", b'Spacing="1 1 1"', b'Spacing="1 0 1"'), r"Spacing '1 0 1' must be positive numbers"),
        (vti("dtype.vti", b'type="Int16"', b'type="Int17"'), r"DataArray 'v' type 'Int17' is not a VTK number type"),
        (vti("compressor.vti", b'byte_order="LittleEndian"', b'byte_order="LittleEndian" compressor="vtkZip"'),
         r"compressor 'vtkZip' is not one of"),
        (tmp_path / "good.vti", None),  # the control: it loads
        (garbage, r"garbage\.vti: "),
        (hostile.metaimage(tmp_path, "dims.mha", dims="4 3"), r"DimSize '4 3' must have NDims = 3 sizes"),
        (hostile.metaimage(tmp_path, "neg.mha", dims="4 -3 2"), r"DimSize is -3; it must be at least 1"),
        (hostile.metaimage(tmp_path, "twice.mha", header_extra=f"DimSize = {HUGE}\n"),
         r"twice\.mha: the MetaImage header gives DimSize twice"),
        (_replace_bytes(hostile.metaimage(tmp_path, "spacing.mha"), b"ElementSpacing = 1 1 1", b"ElementSpacing = 1 nan 1"),
         r"ElementSpacing '1 nan 1' must be positive numbers"),
        (hostile.metaimage(tmp_path, "channels.mha", header_extra="ElementNumberOfChannels = 3\n"),
         r"ElementNumberOfChannels is 3; volrend renders scalar volumes"),
        (_replace_bytes(hostile.metaimage(tmp_path, "nosize.mha", compressed=True), b"CompressedDataSize = 56\n", b""),
         r"CompressedData = True with the data in the header's file \(ElementDataFile = LOCAL\) needs "
         r"CompressedDataSize"),
        (vti("past.vti", b'offset="0"', b'offset="4000"'), r"DataArray 'v' offset 4000 lies past the end of the file"),
        (vti("count.vti", b"_0\x00\x00\x00", b"_\xe8\x03\x00\x00"),  # VTK reads it: 24 points of whatever
         r"DataArray 'v': the appended block says 1000 bytes; the array needs 48 and the file has 78 left"),
        (vti("underscore.vti", b"   _0\x00", b"   X0\x00"), r"the <AppendedData> section does not start with '_'"),
    ]


def test_malformed_headers_are_refused_naming_the_key(tmp_path):
    for path, message in _vetting_cases(tmp_path):
        if message is None:
            assert load_volume(path)[0].dims == (4, 3, 2)
        else:
            with pytest.raises(ReaderError, match=message):
                load_volume(path)
    (tmp_path / "list.mhd").write_text("NDims = 3\nDimSize = 4 3 2\nElementType = MET_SHORT\n"
                                       "ElementDataFile = slice%03d.raw 0 1 1\n")
    with pytest.raises(ReaderError, match=r"ElementDataFile 'slice%03d.raw 0 1 1' names several files"):
        load_volume(tmp_path / "list.mhd")
    outside = tmp_path / "sub"
    outside.mkdir()
    (tmp_path / "secret.raw").write_bytes(bytes(48))
    (outside / "up.mhd").write_text("NDims = 3\nDimSize = 4 3 2\nElementType = MET_SHORT\n"
                                    "ElementDataFile = ../secret.raw\n")
    with pytest.raises(ReaderError, match=r"ElementDataFile '\.\./secret\.raw' lies outside the header's folder"):
        load_volume(outside / "up.mhd")
    assert load_volume(outside / "up.mhd", allow_outside_data=True)[0].dims == (4, 3, 2)


def _inline_header_case(folder, name, compressor, values):
    """An inline-base64 VTI whose first array's block header is replaced by ``values``."""
    path = hostile.vti(folder, name, compressor=compressor, inline=True)
    data = path.read_bytes()
    tag = data.index(b'format="binary"')
    start = data.index(b">", tag) + 1
    start += len(data[start:]) - len(data[start:].lstrip())
    count = 4 if compressor == "zlib" else 1  # (blocks, block size, last size, one compressed size) or (bytes)
    chars = 4 * -(-4 * count // 3)
    header = base64.b64decode(data[start:start + chars])
    new = base64.b64encode(struct.pack(f"<{len(values)}I", *values) + header[4 * len(values):])
    assert len(new) == chars
    path.write_bytes(data[:start] + new + data[start + chars:])
    return path


def test_inline_base64_block_headers_are_vetted_before_vtk_reads_them(tmp_path):
    # unchecked, VTK aborted on the block count (std::bad_alloc) and died of SIGFPE on a block size of 0
    good = hostile.vti(tmp_path, "good.vti", inline=True)
    plain = hostile.vti(tmp_path, "plain.vti", compressor="none", inline=True)
    cases = [
        (_inline_header_case(tmp_path, "blocks.vti", "zlib", (0xFFFFFFF0,)),
         "the compressed block header says 4294967280 blocks, more than the"),
        (_inline_header_case(tmp_path, "size0.vti", "zlib", (1, 0)), "compressed block size 0 (last 48) is not a block"),
        (_inline_header_case(tmp_path, "total.vti", "zlib", (3,)), "the compressed blocks hold"),
        (_inline_header_case(tmp_path, "bytes.vti", "none", (0x7FFFFFF0,)),
         "the inline block says 2147483632 bytes; the array needs 48"),
    ]
    results = hostile.run_cli_cases([["info", good], ["info", plain]] + [["info", path] for path, _ in cases])
    assert results[0]["rc"] == 0 and results[1]["rc"] == 0, results[:2]
    for (path, message), result in zip(cases, results[2:]):
        line = hostile.clean_error(result)
        assert line.startswith(f"volrend: error: {path}: DataArray 'v': ") and message in line, line


# --------------------------------------------------------------------------- 5. silently wrong data
def test_corrupt_or_unparseable_data_is_an_error_not_a_wrong_image(tmp_path):
    raw = CUBE.astype("<i2").tobytes()
    vti = hostile.vti(tmp_path, "bad.vti")
    data = bytearray(vti.read_bytes())
    start = data.index(b"\n  <AppendedData")
    underscore = data.index(b"_", start) + 1
    data[underscore + 24: underscore + 40] = bytes(16)  # the zlib stream of the first block
    vti.write_bytes(bytes(data))
    nii_gz = tmp_path / "bad.nii.gz"
    stream = bytearray(gzip.compress(hostile.nifti(tmp_path, "plain.nii").read_bytes()))
    stream[40:60] = bytes(20)
    nii_gz.write_bytes(bytes(stream))
    nrrd = hostile.nrrd(tmp_path, "bad.nrrd", encoding="gzip", payload=gzip.compress(raw)[:12] + bytes(20))
    slope = _dicom_series(tmp_path / "slope", slope=7.3125)
    for f in slope.iterdir():
        _replace_bytes(f, b"7.3125", b"abcdef")
    inter = _dicom_series(tmp_path / "inter", intercept=-7.3125)
    for f in inter.iterdir():
        _replace_bytes(f, b"-7.3125", b"1e9999 ")
    inf_slope = hostile.nifti_patch(hostile.nifti(tmp_path, "inf.nii"), 112, "f", float("inf"))
    cases = [
        (hostile.metaimage(tmp_path, "short.mha", payload=raw[:-2]), r"need 48 bytes of data, but the file holds "
                                                                      r"only 46"),
        (hostile.metaimage(tmp_path, "garbage.mha", compressed=True, payload=os.urandom(40)),
         r"garbage\.mha: DimSize 4 3 2 of MET_SHORT: the zlib data is corrupt"),
        (hostile.metaimage(tmp_path, "cut.mha", compressed=True, payload=zlib.compress(raw)[:-8]),
         r"cut\.mha: .*the zlib data holds only \d+ of the 48 bytes they need"),
        (vti, r"bad\.vti: vtkXMLImageDataReader failed: "),
        (nii_gz, r"bad\.nii\.gz: .*(the gzip data is corrupt|vtkNIFTIImageReader failed)"),
        (nrrd, r"bad\.nrrd: NRRD sizes \[4, 3, 2\] of type 'short': the gzip data"),
        (slope, r"IM0000\.dcm: RescaleSlope \(0028,1053\) abcdef is not a number"),
        (inter, r"IM0000\.dcm: RescaleIntercept \(0028,1052\) .* is not a number"),
        (inf_slope, r"inf\.nii: NIfTI scl_slope is inf; the stored values cannot be scaled"),
    ]
    for path, message in cases:
        with pytest.raises(ReaderError, match=message):
            load_volume(path)


def test_nifti_nan_slope_means_unscaled_and_a_set_slope_scales(tmp_path):
    unset = load_volume(hostile.nifti(tmp_path, "nan.nii"))[0]  # nibabel writes scl_slope = NaN
    assert np.array_equal(unset.data, CUBE)
    scaled = load_volume(hostile.nifti(tmp_path, "scaled.nii", scl_slope=2.0, scl_inter=-3.0))[0]
    assert np.allclose(scaled.data, CUBE * 2.0 - 3.0)


def test_dicom_frames_count_must_be_a_whole_number(tmp_path):
    import pydicom

    path = tmp_path / "e.dcm"
    write_enhanced(path, CUBE.astype(np.uint16))
    assert load_volume(path)[0].dims == (4, 3, 2)
    for value, message in (("0", r"Number of Frames \(0028,0008\) is 0; it must be at least 1"),
                           ("-5", r"is -5; it must be at least 1"), ("two", r"'two' is not a whole number")):
        ds = pydicom.dcmread(path)
        ds["NumberOfFrames"].value = "2"
        ds.save_as(path)
        _replace_bytes(path, b"\x28\x00\x08\x00IS\x02\x002 ", b"\x28\x00\x08\x00IS" + struct_len(value) +
                       value.encode().ljust(len(value) + len(value) % 2))
        with pytest.raises(ReaderError, match=message):
            load_volume(path)


def struct_len(value: str) -> bytes:
    return (len(value) + len(value) % 2).to_bytes(2, "little")


# --------------------------------------------------------------------------- 6. fuzz of headers
def _seeds(folder):
    """The tiny valid files the fuzz mutates: (name, bytes)."""
    return {"mha": hostile.metaimage(folder, "seed.mha").read_bytes(),
            "zmha": hostile.metaimage(folder, "seedz.mha", compressed=True).read_bytes(),
            "nrrd": hostile.nrrd(folder, "seed.nrrd").read_bytes(),
            "gnrrd": hostile.nrrd(folder, "seedg.nrrd", encoding="gzip").read_bytes(),
            "nii": hostile.nifti(folder, "seed.nii").read_bytes(),
            "vti": hostile.vti(folder, "seed.vti").read_bytes(),
            "ivti": hostile.vti(folder, "seedi.vti", inline=True).read_bytes(),
            "npy": _saved(np.save, folder / "seed.npy", CUBE), "npz": _saved(np.savez_compressed, folder / "seed.npz",
                                                                             data=CUBE),
            "mrc": _mrc(folder, "seed.mrc").read_bytes(),
            "dcm": _saved(write_enhanced, folder / "seed.dcm", CUBE.astype(np.uint16))}


def _saved(write, path, *args, **kwargs) -> bytes:
    write(path, *args, **kwargs)
    return path.read_bytes()


SUFFIX = {"mha": ".mha", "zmha": ".mha", "nrrd": ".nrrd", "gnrrd": ".nrrd", "nii": ".nii", "vti": ".vti",
          "ivti": ".vti", "npy": ".npy", "npz": ".npz", "mrc": ".mrc", "dcm": ".dcm"}
BINARY = ("npy", "npz", "mrc", "dcm")  # mutated by cuts, flips and insertions only
TOKENS = ["", "0", "-1", "1e308", "nan", "inf", "abc", "99999999999999999999", "4 3", "4 3 2 1", "\x00", "A" * 9000,
          "MET_FLOAT", "MET_NONE", "True", "2 2 2", "1 1", "-0", "0x10", "3.5", "gzip", "bzip2", "LIST", "/dev/zero",
          "../x.raw", "%d.raw", "65535 65535 65535"]


def mutation(rnd):
    """One random mutation ``(kind, op, where, token, noise)`` drawn from ``rnd``."""
    return (rnd.choice(sorted(SUFFIX)), rnd.choice(["value", "value", "truncate", "flip", "insert", "delete-line"]),
            rnd.randrange(10**6), rnd.choice(TOKENS), bytes(rnd.randrange(256) for _ in range(rnd.randint(1, 8))))


def mutate(seed: bytes, kind: str, op: str, where: int, token: str, noise: bytes) -> bytes:
    """One mutation of a seed file: a header value replaced by a token, the file cut, bytes flipped or
    inserted, a header line dropped, or (NIfTI) a binary header field overwritten."""
    header_end = {"vti": seed.find(b"<AppendedData"), "ivti": len(seed), "nii": 348}.get(
        kind, seed.find(b"\n\n") + 1 or None)  # an inline VTI is XML throughout
    if kind in ("mha", "zmha"):
        header_end = seed.find(b"ElementDataFile = LOCAL\n") + 24
    if kind in BINARY:
        header_end = min(len(seed), 1024)
        op = op if op in ("truncate", "flip", "insert") else "flip"
    if op == "truncate":
        return seed[: where % len(seed)]
    if op == "flip":
        at = where % len(seed)
        return seed[:at] + bytes(b ^ 0xFF for b in seed[at:at + len(noise)]) + seed[at + len(noise):]
    if op == "insert":
        at = where % header_end
        return seed[:at] + noise + seed[at:]
    if kind == "nii":
        at = [0, 40, 42, 44, 46, 70, 72, 108, 112, 116, 344][where % 11]
        return seed[:at] + (noise * 4)[:4] + seed[at + 4:]
    head, body = seed[:header_end], seed[header_end:]
    if kind in ("vti", "ivti"):
        values = [m for m in __import__("re").finditer(rb'="([^"]*)"', head)]
        m = values[where % len(values)]
        return head[: m.start(1)] + token.encode("latin-1") + head[m.end(1):] + body
    lines = head.split(b"\n")
    index = 1 + where % max(len(lines) - 2, 1)
    if op == "delete-line":
        del lines[index]
    else:
        sep = b"=" if kind in ("mha", "zmha") else b":"
        key = lines[index].split(sep)[0]
        lines[index] = key + sep + b" " + token.encode("latin-1")
    return b"\n".join(lines) + body


FUZZ_CASES = int(os.environ.get("VOLREND_FUZZ_CASES", "200"))


FUZZ_RUNS = int(os.environ.get("VOLREND_FUZZ_RUNS", "1"))


@settings(max_examples=FUZZ_RUNS, deadline=None, database=None, suppress_health_check=list(HealthCheck),
          phases=[Phase.explicit, Phase.generate])
@given(seed=st.integers(0, 2**32 - 1))  # the first run is seed 0; VOLREND_FUZZ_RUNS=N explores N seeds
def test_fuzzed_headers_end_as_a_load_or_one_error_line(tmp_path_factory, seed):
    """FUZZ_CASES mutated files (VOLREND_FUZZ_CASES, default 200) through ``volrend info``, one subprocess."""
    rnd = random.Random(seed)
    folder = tmp_path_factory.mktemp("fuzz")
    seeds = _seeds(folder)
    cases, mutations = [], []
    for n in range(FUZZ_CASES):
        kind, op, where, token, noise = mutations_ = mutation(rnd)
        path = folder / f"case{n:04d}{SUFFIX[kind]}"
        path.write_bytes(mutate(seeds[kind], kind, op, where, token, noise))
        cases.append(["info", path])
        mutations.append(mutations_)
    results = run_cli_cases(cases, timeout=600)  # a crash or a hang fails here, naming the case
    counts = {"tried": len(results), "loads": 0, "clean errors": 0}
    for result, how in zip(results, mutations):
        assert result["rc"] in (0, 2), (seed, how, result)
        if result["rc"] == 0:
            counts["loads"] += 1
        else:
            clean_error({**result, "seed": seed, "mutation": how,
                         "err": "\n".join(line for line in result["err"].splitlines()
                                          if not line.startswith("volrend: warning:"))})
            counts["clean errors"] += 1
    print(f"fuzz (seed {seed}): {counts}")
    assert counts["tried"] == FUZZ_CASES and counts["clean errors"] > 0 and counts["loads"] > 0
