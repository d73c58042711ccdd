"""Bounds on what a file can make a reader allocate or read.

A header is a promise about the data that follows it; these helpers check the promise
before anything is allocated, decompressed or handed to VTK:

* **the memory budget** (:func:`memory_budget`): the memory the machine has available
  now (``MemAvailable`` of ``/proc/meminfo``), or the ``VOLREND_MEMORY_LIMIT``
  environment variable (bytes, or with a ``K``/``M``/``G``/``T`` suffix);
  :func:`require_memory` refuses a header whose data would not fit in it;
* **what the file can hold** (:func:`require_file_holds`): uncompressed data cannot be
  longer than the bytes after the header, and deflate (zlib, gzip, zip) cannot expand
  data more than 1032 times, so a 100-byte file cannot hold a gigabyte;
* **bounded decompression** (:func:`inflate`): a compressed stream is decompressed in
  chunks and stops one byte past what the header promises, so a small file that
  expands to gigabytes (a compression bomb) is refused after reading a little more
  than the promised size;
* **regular files only** (:func:`require_regular_file`): a FIFO, a device (or a link
  to one, such as ``/dev/zero``), a socket or a folder given where a file is expected
  is refused, never read forever.

Every error is a :class:`~volrend.errors.ReaderError` naming the file, the header key
and the numbers.
"""

from __future__ import annotations

import bz2
import os
import re
import zlib
from pathlib import Path

from volrend.errors import ReaderError
from volrend.registry import non_regular_kind

MEMORY_ENV = "VOLREND_MEMORY_LIMIT"
"""Environment variable overriding the memory budget (``2G``, ``512M``, ``1000000``)."""

DEFLATE_MAX_RATIO = 1032
"""Deflate's largest expansion: one compressed byte gives at most 1032 bytes of output."""

LZ4_MAX_RATIO = 255
"""LZ4's largest expansion (a 255-byte run per length byte)."""

CHUNK_BYTES = 1 << 20
"""Compressed bytes read per step by :func:`inflate`."""

_SUFFIXES = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}


def memory_budget() -> int | None:
    """The largest data, in bytes, a reader may allocate.

    Returns
    -------
    int or None
        ``VOLREND_MEMORY_LIMIT`` when set, else the memory available now; None when
        neither is known (no check).

    Raises
    ------
    ReaderError
        ``VOLREND_MEMORY_LIMIT`` is not a size.
    """
    text = os.environ.get(MEMORY_ENV, "").strip()
    if text:
        match = re.fullmatch(r"(\d+(?:\.\d*)?(?:[eE]\d+)?)\s*([KMGT]?)I?B?", text.upper())
        if not match:
            raise ReaderError(f"{MEMORY_ENV}={text!r} is not a size in bytes (e.g. 2G, 512M, 1000000)")
        return int(float(match.group(1)) * _SUFFIXES[match.group(2)])
    try:
        with open("/proc/meminfo", "rb") as fh:
            for line in fh:
                if line.startswith(b"MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def human_bytes(n: int) -> str:
    """``n`` bytes as a short text (``1.5 GiB``)."""
    value = float(n)
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if value < 1024 or unit == "PiB":
            return f"{int(value)} bytes" if unit == "bytes" else f"{value:.1f} {unit}"
        value /= 1024
    return f"{n} bytes"


def voxel_count(path, key: str, sizes) -> int:
    """The product of a header's ``sizes`` (Python integers: no overflow).

    Parameters
    ----------
    path : Path
        The file, for the message.
    key : str
        The header key that gave the sizes (``DimSize``, ``dim``, ``sizes``).
    sizes : sequence of int-like
        Sample counts along each axis.

    Raises
    ------
    ReaderError
        A size that is not a whole number of at least 1.
    """
    count = 1
    for s in sizes:
        try:
            n = int(s)
        except (TypeError, ValueError, OverflowError):
            raise ReaderError(f"{path}: {key} {list(sizes)} holds a size that is not a whole number") from None
        if n != s or n < 1:
            raise ReaderError(f"{path}: {key} {list(sizes)} holds a size below 1 or not whole")
        count *= n
    return count


def require_memory(path, what: str, nbytes: int):
    """Refuse ``nbytes`` of data that would not fit in :func:`memory_budget`.

    Parameters
    ----------
    path : Path
    what : str
        What needs the memory, with the header key and numbers (``"DimSize 512 512 400 of
        MET_SHORT"``).
    nbytes : int
        Bytes the reader would allocate.
    """
    budget = memory_budget()
    if budget is not None and nbytes > budget:
        source = f"{MEMORY_ENV}" if os.environ.get(MEMORY_ENV, "").strip() else "the memory available now"
        raise ReaderError(f"{path}: {what} need {human_bytes(nbytes)} ({nbytes} bytes), more than the memory budget "
                          f"of {human_bytes(budget)} ({source}; set {MEMORY_ENV} to change it)")


def require_file_holds(path, what: str, nbytes: int, holds: int, codec: str = ""):
    """Refuse a header that promises more data than the file can hold.

    Parameters
    ----------
    path : Path
    what : str
        The promise, with the header key and numbers.
    nbytes : int
        Bytes of data the header promises (uncompressed).
    holds : int
        Bytes the file has for the data (after the header; compressed when ``codec``).
    codec : str
        ``""`` (uncompressed: ``nbytes <= holds``), ``"zlib"``/``"gzip"``/``"zip"``
        (deflate: ``nbytes <= 1032 * holds``), ``"lz4"`` (255 times); other codecs
        (bzip2, LZMA) have no useful bound and are checked by :func:`inflate` instead.
    """
    ratio = {"": 1, "zlib": DEFLATE_MAX_RATIO, "gzip": DEFLATE_MAX_RATIO, "zip": DEFLATE_MAX_RATIO,
             "lz4": LZ4_MAX_RATIO}.get(codec)
    if ratio is None or nbytes <= ratio * max(holds, 0):
        return
    if ratio == 1:
        raise ReaderError(f"{path}: {what} need {nbytes} bytes of data, but the file holds only {max(holds, 0)} "
                          "(truncated, or the header is wrong)")
    raise ReaderError(f"{path}: {what} need {nbytes} bytes of data, but the file holds {max(holds, 0)} {codec} "
                      f"bytes, which cannot expand to more than {ratio * max(holds, 0)} (truncated, or the header "
                      "is wrong)")


def require_regular_file(path, what: str = "file"):
    """Refuse a FIFO, device, socket or folder (following links) where a file is read.

    Parameters
    ----------
    path : Path
    what : str
        What the file is, for the message (``"data file"``).
    """
    kind = non_regular_kind(path)
    if kind is not None:
        raise ReaderError(f"{path}: the {what} is {kind}, not a regular file; volrend reads regular files only")


def _decompressor(codec: str):
    if codec == "gzip":
        return zlib.decompressobj(wbits=31)
    if codec == "zlib":
        return zlib.decompressobj()
    if codec == "bzip2":
        return bz2.BZ2Decompressor()
    raise ValueError(f"unknown codec {codec!r}")


def inflate(fh, codec: str, expected: int, path, what: str, keep: bool = True, compressed_limit: int | None = None):
    """Decompress a stream that must give exactly ``expected`` bytes, reading no more than that plus one.

    Parameters
    ----------
    fh : binary file object
        Positioned at the first compressed byte.
    codec : str
        ``"gzip"`` (several members allowed), ``"zlib"`` or ``"bzip2"``.
    expected : int
        Bytes the header promises.
    path : Path
    what : str
        The promise, with the header key and numbers, for the messages.
    keep : bool
        Return the bytes (True) or only check the stream and return None (False; the
        memory held stays one chunk).
    compressed_limit : int, optional
        Read at most this many compressed bytes (a header's ``CompressedDataSize``).

    Returns
    -------
    bytes or None

    Raises
    ------
    ReaderError
        Corrupt compressed data, a stream that ends before ``expected`` bytes, or one
        that goes on past them (a compression bomb, or a wrong header).
    """
    out = bytearray() if keep else None
    total = 0
    limit = expected + 1
    left = compressed_limit
    d = _decompressor(codec)
    pending = b""
    try:
        while total < limit:
            if not pending:
                if codec == "bzip2" and not d.needs_input and not d.eof:
                    piece = d.decompress(b"", limit - total)
                    total += len(piece)
                    if keep:
                        out += piece
                    continue
                size = CHUNK_BYTES if left is None else min(CHUNK_BYTES, left)
                pending = fh.read(size) if size > 0 else b""
                if left is not None:
                    left -= len(pending)
                if not pending:
                    break
            piece = d.decompress(pending, limit - total)
            pending = d.unconsumed_tail if codec != "bzip2" else b""
            total += len(piece)
            if keep:
                out += piece
            if d.eof:
                rest = d.unused_data + pending
                pending = b""
                if codec == "gzip" and rest.strip(b"\0"):
                    d = _decompressor(codec)  # the next gzip member
                    pending = rest
                elif codec == "bzip2" and rest:
                    d = _decompressor(codec)
                    pending = rest
                else:
                    break
    except (zlib.error, OSError, EOFError, ValueError) as exc:
        raise ReaderError(f"{path}: {what}: the {codec} data is corrupt ({exc})") from None
    if total > expected:
        raise ReaderError(f"{path}: {what}: the {codec} data expands to more than the {expected} bytes they need "
                          "(stopped there: a compression bomb, or wrong sizes)")
    if total < expected:
        ended = "" if d.eof else " and the compressed stream is cut short"
        raise ReaderError(f"{path}: {what}: the {codec} data holds only {total} of the {expected} bytes they "
                          f"need{ended} (truncated, or wrong sizes)")
    return bytes(out) if keep else None


def read_prefix(path, nbytes: int, codec: str = "") -> bytes:
    """The first ``nbytes`` (or fewer, at the end) of a regular file, decompressed when ``codec`` is
    ``"gzip"`` or ``"bzip2"``; never more than ``nbytes`` are decompressed."""
    import gzip

    require_regular_file(path)
    opener = {"": open, "gzip": gzip.open, "bzip2": bz2.open}[codec]
    try:
        with opener(path, "rb") as fh:
            return fh.read(nbytes)
    except (zlib.error, OSError, EOFError, ValueError) as exc:
        if codec and not getattr(exc, "errno", None):
            raise ReaderError(f"{path}: the {codec} data is corrupt ({exc})") from None
        raise ReaderError(f"{path}: cannot be read ({getattr(exc, 'strerror', None) or exc})") from None


def file_size(path) -> int:
    """The size of ``path`` in bytes (a ReaderError naming it when it cannot be read)."""
    try:
        return os.stat(path).st_size
    except OSError as exc:
        raise ReaderError(f"{path}: cannot be read ({exc.strerror or exc})") from None


def inside_folder(data: Path, header: Path) -> bool:
    """True when ``data`` (links resolved) lies in the folder of ``header`` or below it."""
    return Path(data).resolve().is_relative_to(Path(header).parent.resolve())
