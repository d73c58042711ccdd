"""Header checks in Python before a VTK reader sees a file.

VTK's readers trust their headers: a newline-free ``.mha`` of 10 KB crashes
``vtkMetaImageReader::CanReadFile``, a ``DimSize`` of 10^15 voxels aborts with
``std::bad_alloc``, a short MetaImage is silently padded with whatever memory held.
Each function here reads the header itself (bounded: a fixed number of bytes, lines of
bounded length), checks that the required keys are present with sane values, that the
data the header promises fits in the file (:func:`~.limits.require_file_holds`) and in
memory (:func:`~.limits.require_memory`), and checks compressed data by a bounded
decompression (:func:`~.limits.inflate`); only then may VTK read the file.

* :func:`vet_metaimage` — ``.mha`` / ``.mhd`` (MetaIO ``Key = Value`` lines).
* :func:`vet_vti` — VTK XML ImageData (the XML before the appended data).
* :func:`vet_nifti` — NIfTI-1 and NIfTI-2, plain or gzip-compressed.

Each returns a small description of what it found (the voxel count, the data type) or
raises a :class:`~volrend.errors.ReaderError` naming the file, the key and the values.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass
from pathlib import Path

from volrend.errors import ReaderError

from .limits import (file_size, inflate, inside_folder, read_prefix, require_file_holds, require_memory,
                     require_regular_file, voxel_count)

HEADER_BYTES = 65536
"""The most header bytes read (MetaImage, the XML part of a VTI)."""

MAX_LINE = 4096
"""The longest header line accepted (VTK's MetaIO crashes on a newline-free 8 KB file)."""


@dataclass(frozen=True)
class Vetted:
    """What a header promises, once checked.

    Attributes
    ----------
    voxels : int
        Samples per component.
    components : int
    itemsize : int
        Bytes per stored sample.
    """

    voxels: int
    components: int
    itemsize: int

    @property
    def nbytes(self) -> int:
        """Bytes of the decoded data."""
        return self.voxels * self.components * self.itemsize


# --------------------------------------------------------------------------- MetaImage
METAIMAGE_TYPES = {
    "MET_CHAR": 1, "MET_UCHAR": 1, "MET_SHORT": 2, "MET_USHORT": 2, "MET_INT": 4, "MET_UINT": 4,
    "MET_LONG": 4, "MET_ULONG": 4, "MET_LONG_LONG": 8, "MET_ULONG_LONG": 8, "MET_FLOAT": 4, "MET_DOUBLE": 8,
}
_BOOLEAN_KEYS = ("binarydata", "binarydatabyteordermsb", "elementbyteordermsb", "compresseddata")
_NUMBER_KEYS = {"elementspacing": "positive", "elementsize": "positive", "offset": "finite", "origin": "finite",
                "position": "finite", "centerofrotation": "finite", "transformmatrix": "finite",
                "rotation": "finite", "orientation": "finite"}


_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _header_lines(path: Path, head: bytes, end_key: bytes):
    """``(key, value, end offset)`` of each line up to and including the one starting with ``end_key``."""
    out = []
    start = 0
    while True:
        newline = head.find(b"\n", start)
        if newline < 0:
            if len(head) - start > MAX_LINE:
                raise ReaderError(f"{path}: header line {len(out) + 1} is longer than {MAX_LINE} characters "
                                  "(not a MetaImage header)")
            raise ReaderError(f"{path}: no {end_key.decode()} line in the first {HEADER_BYTES} bytes "
                              "(not a MetaImage header, or a truncated one)")
        line = head[start:newline]
        if len(line) > MAX_LINE:
            raise ReaderError(f"{path}: header line {len(out) + 1} is longer than {MAX_LINE} characters "
                              "(not a MetaImage header)")
        start = newline + 1
        text = line.decode("latin-1").strip(" \t\r")
        if not text:
            continue
        key, equals, value = text.partition("=")
        if not equals or not _KEY.fullmatch(key.strip(" \t")):
            raise ReaderError(f"{path}: header line {len(out) + 1} {text[:60]!r} is not 'Key = Value' "
                              "(not a MetaImage header)")
        out.append((key.strip(" \t"), value.strip(" \t"), start))
        if key.strip(" \t").lower() == end_key.decode().lower():
            return out


def _numbers(path, key: str, value: str, count: int, rule: str):
    try:
        vals = [float(v) for v in value.split()]
    except ValueError:
        raise ReaderError(f"{path}: {key} {value[:80]!r} is not {count} numbers") from None
    if len(vals) != count:
        raise ReaderError(f"{path}: {key} {value[:80]!r} must have {count} numbers, it has {len(vals)}")
    if not all(math.isfinite(v) for v in vals) or (rule == "positive" and not all(v > 0 for v in vals)):
        raise ReaderError(f"{path}: {key} {value[:80]!r} must be {'positive' if rule == 'positive' else 'finite'} "
                          "numbers")
    return vals


def _whole(path, key: str, value: str, low: int) -> int:
    try:
        n = int(value)
    except ValueError:
        raise ReaderError(f"{path}: {key} {value[:80]!r} is not a whole number") from None
    if n < low:
        raise ReaderError(f"{path}: {key} is {n}; it must be at least {low}")
    return n


def vet_metaimage(path: Path, allow_outside_data: bool = False) -> Vetted:
    """Check a MetaImage header and its data before ``vtkMetaImageReader`` reads it.

    Parameters
    ----------
    path : Path
        ``.mha`` (data after the header, ``ElementDataFile = LOCAL``) or ``.mhd``
        (data in the file ``ElementDataFile`` names, beside the header).
    allow_outside_data : bool
        Let ``ElementDataFile`` name a file outside the header's folder.

    Returns
    -------
    Vetted

    Raises
    ------
    ReaderError
        A header that is not ``Key = Value`` lines ending with ``ElementDataFile``; a
        missing or bad ``NDims``, ``DimSize``, ``ElementType``,
        ``ElementNumberOfChannels``, ``ElementSpacing``, ``Offset``, ``TransformMatrix``,
        ``HeaderSize``, ``CompressedDataSize`` or boolean key; a data file that is several
        files, outside the folder, missing or not a regular file; data shorter than
        ``DimSize`` needs, or compressed data that is corrupt or decompresses to another
        size; data beyond the memory budget.
    """
    head = read_prefix(path, HEADER_BYTES)
    lines = _header_lines(path, head, b"ElementDataFile")
    fields = {k.lower(): (k, v) for k, v, _ in lines}
    if len(fields) != len(lines):
        seen = [k.lower() for k, _, _ in lines]
        twice = next(k for k, _, _ in lines if seen.count(k.lower()) > 1)
        raise ReaderError(f"{path}: the MetaImage header gives {twice} twice")
    header_end = lines[-1][2]
    for key in ("ndims", "dimsize", "elementtype"):
        if key not in fields:
            name = {"ndims": "NDims", "dimsize": "DimSize", "elementtype": "ElementType"}[key]
            raise ReaderError(f"{path}: the MetaImage header has no {name}")
    ndims = _whole(path, "NDims", fields["ndims"][1], 1)
    if ndims not in (2, 3):
        raise ReaderError(f"{path}: NDims is {ndims}; volrend reads 2-D and 3-D images")
    dims = [_whole(path, "DimSize", v, 1) for v in fields["dimsize"][1].split()]
    if len(dims) != ndims:
        raise ReaderError(f"{path}: DimSize {fields['dimsize'][1]!r} must have NDims = {ndims} sizes")
    element = fields["elementtype"][1].upper()
    if element not in METAIMAGE_TYPES:
        raise ReaderError(f"{path}: ElementType {fields['elementtype'][1][:40]!r} is not one of "
                          f"{', '.join(METAIMAGE_TYPES)}")
    channels = _whole(path, "ElementNumberOfChannels", fields["elementnumberofchannels"][1], 1) \
        if "elementnumberofchannels" in fields else 1
    if channels != 1:
        raise ReaderError(f"{path}: ElementNumberOfChannels is {channels}; volrend renders scalar volumes")
    for key, rule in _NUMBER_KEYS.items():
        if key in fields:
            count = ndims * ndims if key in ("transformmatrix", "rotation", "orientation") else ndims
            _numbers(path, fields[key][0], fields[key][1], count, rule)
    flags = {}
    for key in _BOOLEAN_KEYS:
        if key in fields:
            value = fields[key][1].lower()
            if value not in ("true", "false", "1", "0"):
                raise ReaderError(f"{path}: {fields[key][0]} {fields[key][1][:40]!r} must be True or False")
            flags[key] = value in ("true", "1")
    vetted = Vetted(voxel_count(path, "DimSize", dims), channels, METAIMAGE_TYPES[element])
    what = f"DimSize {' '.join(map(str, dims))} of {element}"
    require_memory(path, what, vetted.nbytes)
    data_name = fields["elementdatafile"][1]
    if data_name.upper() == "LOCAL":
        data_path, offset = path, header_end
    else:
        if data_name.upper().startswith("LIST") or "%" in data_name or not data_name:
            raise ReaderError(f"{path}: ElementDataFile {data_name[:80]!r} names several files (LIST or a %d "
                              "pattern); join the slices into one data file")
        data_path = Path(data_name) if Path(data_name).is_absolute() else path.parent / data_name
        if not data_path.exists():
            raise ReaderError(f"{path}: ElementDataFile {data_path} not found")
        require_regular_file(data_path, "ElementDataFile")
        if not allow_outside_data and not inside_folder(data_path, path):
            raise ReaderError(f"{path}: ElementDataFile {data_name[:80]!r} lies outside the header's folder; move it "
                              "beside the header, or allow it with --allow-outside-data (option allow_outside_data)")
        offset = 0
    size = file_size(data_path)
    if "headersize" in fields:
        skip = int(_numbers(path, "HeaderSize", fields["headersize"][1], 1, "finite")[0])
        if skip < -1:
            raise ReaderError(f"{path}: HeaderSize is {skip}; it must be -1 (data at the end) or at least 0")
        if not flags.get("compresseddata"):
            offset = max(size - vetted.nbytes, 0) if skip == -1 else offset + skip
    holds = size - offset
    if not flags.get("binarydata", True):  # ASCII values: at least one character each
        require_file_holds(data_path, f"{what} as text", vetted.voxels, holds)
        return vetted
    if not flags.get("compresseddata"):
        require_file_holds(data_path, what, vetted.nbytes, holds)
        return vetted
    limit = None
    if "compresseddatasize" not in fields and data_path == path:
        raise ReaderError(f"{path}: CompressedData = True with the data in the header's file (ElementDataFile = LOCAL) "
                          "needs CompressedDataSize; without it VTK's MetaImage reader fails and returns zeros")
    if "compresseddatasize" in fields:
        limit = _whole(path, "CompressedDataSize", fields["compresseddatasize"][1], 1)
        if limit > holds:
            raise ReaderError(f"{path}: CompressedDataSize is {limit}, but the file holds only {holds} bytes of data "
                              "(truncated, or the header is wrong)")
    require_file_holds(data_path, what, vetted.nbytes, holds if limit is None else limit, codec="zlib")
    with open(data_path, "rb") as fh:
        fh.seek(offset)
        inflate(fh, "zlib", vetted.nbytes, data_path, what, keep=False, compressed_limit=limit)
    return vetted


# --------------------------------------------------------------------------- VTI
VTK_TYPES = {"Int8": 1, "UInt8": 1, "Int16": 2, "UInt16": 2, "Int32": 4, "UInt32": 4, "Int64": 8, "UInt64": 8,
             "Float32": 4, "Float64": 8, "Char": 1, "UChar": 1, "Short": 2, "UShort": 2, "Int": 4, "UInt": 4,
             "Long": 8, "ULong": 8, "Float": 4, "Double": 8}
_COMPRESSORS = {"vtkZLibDataCompressor": "zlib", "vtkLZ4DataCompressor": "lz4", "vtkLZMADataCompressor": "lzma"}
_ATTRIBUTE = re.compile(rb'([A-Za-z_][\w.-]*)\s*=\s*"([^"]*)"')


def _tag(head: bytes, name: bytes):
    """The attributes of the first ``<name ...>`` tag in ``head``, or None."""
    match = re.search(rb"<" + name + rb"\b([^<>]*)>", head)
    if match is None:
        return None
    return {k.decode("latin-1"): v.decode("latin-1") for k, v in _ATTRIBUTE.findall(match.group(1))}


def vet_vti(path: Path) -> Vetted:
    """Check a VTK XML ImageData header before ``vtkXMLImageDataReader`` reads it.

    The XML up to ``<AppendedData`` (or the first 64 KB) is read: the root must be a
    ``VTKFile`` of type ``ImageData`` with a known byte order, header type and
    compressor; ``WholeExtent`` six whole numbers with each upper bound at least the
    lower; ``Spacing`` three positive and ``Origin`` three finite numbers; each point
    ``DataArray`` a known type.  The arrays' bytes must fit in memory and, uncompressed
    or deflated, in the file.

    Parameters
    ----------
    path : Path

    Returns
    -------
    Vetted
        The voxel count of ``WholeExtent``, the components and item size of the largest
        point array.

    Raises
    ------
    ReaderError
        As listed, naming the attribute and its value.
    """
    full = read_prefix(path, HEADER_BYTES)
    cut = full.find(b"<AppendedData")
    head = full[:cut] if cut >= 0 else full
    root = _tag(head, b"VTKFile")
    if root is None:
        raise ReaderError(f"{path}: no <VTKFile> element in the first {HEADER_BYTES} bytes (not a VTK XML file)")
    if root.get("type") != "ImageData":
        raise ReaderError(f"{path}: VTKFile type {root.get('type')!r} is not ImageData")
    if root.get("byte_order", "LittleEndian") not in ("LittleEndian", "BigEndian"):
        raise ReaderError(f"{path}: VTKFile byte_order {root.get('byte_order')!r} is not LittleEndian or BigEndian")
    if root.get("header_type", "UInt32") not in ("UInt32", "UInt64"):
        raise ReaderError(f"{path}: VTKFile header_type {root.get('header_type')!r} is not UInt32 or UInt64")
    compressor = root.get("compressor")
    if compressor is not None and compressor not in _COMPRESSORS:
        raise ReaderError(f"{path}: VTKFile compressor {compressor!r} is not one of {', '.join(_COMPRESSORS)}")
    image = _tag(head, b"ImageData")
    if image is None or "WholeExtent" not in image:
        raise ReaderError(f"{path}: no <ImageData WholeExtent=...> element (truncated, or not an image)")
    try:
        extent = [int(v) for v in image["WholeExtent"].split()]
    except ValueError:
        raise ReaderError(f"{path}: WholeExtent {image['WholeExtent'][:80]!r} is not six whole numbers") from None
    if len(extent) != 6 or any(extent[2 * a + 1] < extent[2 * a] for a in range(3)):
        raise ReaderError(f"{path}: WholeExtent {image['WholeExtent'][:80]!r} must be six whole numbers "
                          "x0 x1 y0 y1 z0 z1 with x1 >= x0, y1 >= y0, z1 >= z0")
    for key, count, rule in (("Spacing", 3, "positive"), ("Origin", 3, "finite"), ("Direction", 9, "finite")):
        if key in image:
            _numbers(path, key, image[key], count, rule)
    dims = [extent[2 * a + 1] - extent[2 * a] + 1 for a in range(3)]
    voxels = voxel_count(path, "WholeExtent", dims)
    point_data = head.split(b"<PointData", 1)[1].split(b"</PointData>", 1)[0] if b"<PointData" in head else b""
    arrays = [{k.decode("latin-1"): v.decode("latin-1") for k, v in _ATTRIBUTE.findall(m)}
              for m in re.findall(rb"<DataArray\b([^<>]*)>", point_data)]
    total, largest = 0, Vetted(voxels, 1, 1)
    for array in arrays:
        kind = array.get("type")
        if kind not in VTK_TYPES:
            raise ReaderError(f"{path}: DataArray {array.get('Name', '')!r} type {kind!r} is not a VTK number type")
        components = _whole(path, f"DataArray {array.get('Name', '')!r} NumberOfComponents",
                            array.get("NumberOfComponents", "1"), 1)
        vetted = Vetted(voxels, components, VTK_TYPES[kind])
        total += vetted.nbytes
        if vetted.nbytes >= largest.nbytes:
            largest = vetted
    size = file_size(path)
    appended, inline = [], []
    for match in re.finditer(rb"<(DataArray|Array)\b([^<>]*)>", head):
        tag, attributes = match.group(1), match.group(2)
        array = {k.decode("latin-1"): v.decode("latin-1") for k, v in _ATTRIBUTE.findall(attributes)}
        label = f"{tag.decode()} {array.get('Name', '')!r}"
        if array.get("format", "ascii") not in ("ascii", "binary", "appended"):
            raise ReaderError(f"{path}: {label} format {array.get('format')!r} is not ascii, binary or appended")
        if "offset" in array and not 0 <= _whole(path, f"{label} offset", array["offset"], 0) < size:
            raise ReaderError(f"{path}: {label} offset {array['offset']} lies past the end of the file ({size} bytes)")
        if "NumberOfTuples" in array:
            _whole(path, f"{label} NumberOfTuples", array["NumberOfTuples"], 0)
        expected = None
        if tag == b"DataArray" and array in arrays:
            expected = voxels * int(array.get("NumberOfComponents", "1")) * VTK_TYPES[array["type"]]
        if array.get("format") == "appended" and "offset" in array:
            appended.append((label, int(array["offset"]), expected))
        elif array.get("format") == "binary" and not attributes.rstrip().endswith(b"/"):
            inline.append((label, match.end(), expected))
    what = f"WholeExtent {image['WholeExtent']} ({' x '.join(map(str, dims))} points)"
    require_memory(path, what, total)
    codec = "" if compressor is None else _COMPRESSORS[compressor]
    if codec != "lzma":
        require_file_holds(path, what, total, size, codec=codec)
    if appended:
        _vet_appended_blocks(path, full, cut, root, appended, size)
    if inline:
        _vet_inline_blocks(path, head, root, inline, size)
    return largest


def _vet_appended_blocks(path: Path, full: bytes, cut: int, root: dict, arrays: list, size: int):
    """Check the binary header VTK reads before each appended array: the byte count (uncompressed), or the
    block count, block sizes and compressed sizes (compressed), against the file and the array's extent.

    A flipped block count once made VTK allocate 2^32 block sizes and abort (``std::bad_alloc``).
    """
    if cut < 0:
        raise ReaderError(f"{path}: arrays are stored appended, but there is no <AppendedData> section in the first "
                          f"{HEADER_BYTES} bytes (truncated)")
    section = _tag(full[cut:], b"AppendedData") or {}
    encoding = section.get("encoding", "raw")
    if encoding not in ("raw", "base64"):
        raise ReaderError(f"{path}: AppendedData encoding {encoding!r} is not raw or base64")
    close = full.find(b">", cut)
    marker = full.find(b"_", close)
    if close < 0 or marker < 0 or full[close + 1:marker].strip():
        raise ReaderError(f"{path}: the <AppendedData> section does not start with '_' (truncated or corrupt)")
    start = marker + 1
    with open(path, "rb") as fh:
        for label, offset, expected in arrays:
            _check_block_header(path, fh, root, label, start + offset, expected, size, encoding, "appended")


def _vet_inline_blocks(path: Path, head: bytes, root: dict, arrays: list, size: int):
    """The same check for the arrays stored inline as base64 (``format="binary"``): each
    one's text starts with the header VTK decodes first.  Unchecked, a corrupt block count
    made VTK abort (``std::bad_alloc``) and a block size of 0 divide by zero (SIGFPE)."""
    with open(path, "rb") as fh:
        for label, end_of_tag, expected in arrays:
            at = end_of_tag + len(head[end_of_tag:]) - len(head[end_of_tag:].lstrip())
            _check_block_header(path, fh, root, label, at, expected, size, "base64", "inline")


def _check_block_header(path, fh, root, label, at, expected, size, encoding, where):
    """Check one binary array's header at file offset ``at`` (raw bytes, or base64 text)
    against the bytes left in the file and the ``expected`` byte count (None: unknown);
    ``where`` ("appended" or "inline") names the block in the messages."""
    import base64

    width = 8 if root.get("header_type") == "UInt64" else 4
    order = ">" if root.get("byte_order") == "BigEndian" else "<"
    kind = "Q" if width == 8 else "I"
    compressed = root.get("compressor") is not None

    def numbers(count: int):
        """``count`` header integers of the array."""
        fh.seek(at)
        if encoding == "raw":
            raw = fh.read(count * width)
        else:
            text = fh.read(4 * -(-count * width // 3))
            try:
                raw = base64.b64decode(text, validate=True)[: count * width]
            except ValueError:
                raise ReaderError(f"{path}: {label}: the base64 block header is corrupt") from None
        if len(raw) < count * width:
            raise ReaderError(f"{path}: {label}: the block header is cut short by the end of the file (truncated)")
        return struct.unpack(f"{order}{count}{kind}", raw)

    left = int((size - at) * (1.0 if encoding == "raw" else 0.75))  # base64: three bytes in four characters
    if not compressed:
        (nbytes,) = numbers(1)
        if nbytes > left - width or (expected is not None and nbytes != expected):
            raise ReaderError(f"{path}: {label}: the {where} block says {nbytes} bytes; the array needs "
                              f"{expected if expected is not None else 'at most'} and the file has "
                              f"{max(left - width, 0)} left (truncated or corrupt)")
        return
    blocks, block_size, last_size = numbers(3)
    if (3 + blocks) * width > left:
        raise ReaderError(f"{path}: {label}: the compressed block header says {blocks} blocks, more than the "
                          f"{left} bytes left in the file can describe (truncated or corrupt)")
    if blocks == 0:
        total = 0
    elif block_size == 0 or last_size > block_size:
        raise ReaderError(f"{path}: {label}: compressed block size {block_size} (last {last_size}) is not "
                          "a block size (corrupt)")
    else:
        total = (blocks - 1) * block_size + (last_size or block_size)
    if expected is not None and total != expected:
        raise ReaderError(f"{path}: {label}: the compressed blocks hold {total} bytes, but the extent needs "
                          f"{expected} (corrupt, or the extent is wrong)")
    if encoding == "raw":
        sizes = numbers(3 + blocks)[3:]
        if sum(sizes) > left - (3 + blocks) * width:
            raise ReaderError(f"{path}: {label}: the compressed blocks need {sum(sizes)} bytes, but the file "
                              f"has {left - (3 + blocks) * width} left (truncated)")


# --------------------------------------------------------------------------- NIfTI
NIFTI_TYPES = {2: 8, 4: 16, 8: 32, 16: 32, 64: 64, 256: 8, 512: 16, 768: 32, 1024: 64, 1280: 64}
"""NIfTI datatype code → bits per voxel (scalar types; RGB and complex are refused)."""
_NIFTI1 = dict(size=348, dim=(40, "8h"), datatype=(70, "h"), bitpix=(72, "h"), offset=(108, "f"),
               slope=(112, "f"), inter=(116, "f"), magic=(344, 4))
_NIFTI2 = dict(size=540, dim=(16, "8q"), datatype=(12, "h"), bitpix=(14, "h"), offset=(168, "q"),
               slope=(176, "d"), inter=(184, "d"), magic=(4, 8))


def vet_nifti(path: Path) -> Vetted:
    """Check a NIfTI-1/NIfTI-2 header and its data before ``vtkNIFTIImageReader`` reads it.

    Parameters
    ----------
    path : Path
        ``.nii`` or ``.nii.gz``.

    Returns
    -------
    Vetted

    Raises
    ------
    ReaderError
        ``sizeof_hdr`` not 348 or 540; a magic other than ``n+1``/``n+2``; ``dim[0]`` not
        in 1..7 or a ``dim`` below 1; an unknown ``datatype`` or a ``bitpix`` that does not
        match it; a ``vox_offset`` inside the header; an infinite ``scl_slope`` or
        ``scl_inter``; data beyond the file (uncompressed), beyond what deflate can
        expand the compressed bytes to (gzip), or beyond the memory budget.
    """
    codec = "gzip" if path.name.lower().endswith(".gz") else ""
    head = read_prefix(path, 548, codec)
    if len(head) < 348:
        raise ReaderError(f"{path}: {len(head)} bytes, shorter than a NIfTI header (348 bytes)")
    for order in ("<", ">"):
        size = struct.unpack(order + "i", head[:4])[0]
        if size in (348, 540):
            break
    else:
        raise ReaderError(f"{path}: sizeof_hdr is {struct.unpack('<i', head[:4])[0]}, not 348 (NIfTI-1) or 540 "
                          "(NIfTI-2): not a NIfTI file")
    layout = _NIFTI1 if size == 348 else _NIFTI2
    if len(head) < layout["size"]:
        raise ReaderError(f"{path}: {len(head)} bytes, shorter than its NIfTI header ({layout['size']} bytes)")

    def field(name):
        at, fmt = layout[name]
        return struct.unpack_from(order + fmt, head, at)

    at, length = layout["magic"]
    magic = head[at:at + length]
    if not magic.startswith((b"n+1\0", b"n+2\0")):
        raise ReaderError(f"{path}: NIfTI magic {magic!r} is not 'n+1' or 'n+2' (a single-file .nii); a .hdr/.img "
                          "pair is not read")
    dim = field("dim")
    if not 1 <= dim[0] <= 7:
        raise ReaderError(f"{path}: NIfTI dim[0] is {dim[0]}; it must be 1 to 7")
    sizes = list(dim[1:dim[0] + 1])
    if any(s < 1 for s in sizes):
        raise ReaderError(f"{path}: NIfTI dim {sizes} holds a size below 1")
    datatype, bitpix = field("datatype")[0], field("bitpix")[0]
    if datatype not in NIFTI_TYPES:
        raise ReaderError(f"{path}: NIfTI datatype {datatype} is not a scalar type volrend reads "
                          f"({', '.join(map(str, NIFTI_TYPES))})")
    if bitpix != NIFTI_TYPES[datatype]:
        raise ReaderError(f"{path}: NIfTI bitpix {bitpix} does not match datatype {datatype} "
                          f"({NIFTI_TYPES[datatype]} bits)")
    offset = field("offset")[0]
    if not math.isfinite(offset) or offset < layout["size"] or offset != int(offset):
        raise ReaderError(f"{path}: NIfTI vox_offset {offset} must be a whole number of at least {layout['size']}")
    for key, name in (("slope", "scl_slope"), ("inter", "scl_inter")):
        value = field(key)[0]
        if math.isinf(value):
            raise ReaderError(f"{path}: NIfTI {name} is {value}; the stored values cannot be scaled")
    vetted = Vetted(voxel_count(path, "NIfTI dim", sizes), 1, bitpix // 8)
    what = f"NIfTI dim {sizes} of {bitpix}-bit datatype {datatype}"
    require_memory(path, what, vetted.nbytes)
    expected = int(offset) + vetted.nbytes
    if not codec:
        require_file_holds(path, what, expected, file_size(path))
        return vetted
    # vtkNIFTIImageReader decompresses exactly the promised bytes (gzread) and reports a short or corrupt
    # stream itself, so a second decompression here would only add time; what can be checked cheaply is
    # whether the compressed bytes can hold the promise at all.
    require_file_holds(path, what, expected, file_size(path), codec="gzip")
    return vetted

