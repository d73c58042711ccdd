"""Plugin registry: readers and presets discovered through Python entry points.

Two entry-point groups:

``volrend.readers``
    Each entry point names a :class:`ReaderSpec`.
``volrend.presets``
    Each entry point names a :class:`Preset`.

The built-in readers and presets (the ``volrend_plugins`` distribution folder) register
through the same groups as any third-party package; this module never imports them.
"""

from __future__ import annotations

import fnmatch
import os
import re
import stat
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Callable

from .errors import PresetError, ReaderError
from .scene import BLEND_MODES, IsovalueContours, RegionBoundaries, Shading

READER_GROUP = "volrend.readers"
PRESET_GROUP = "volrend.presets"


@dataclass(frozen=True)
class ReaderSpec:
    """A volume reader.

    Parameters
    ----------
    name : str
        Short name users pass as ``--reader``.
    load : callable(path: Path, **options) -> Volume
        Reads the file (or folder) and returns a validated ``Volume``; raises
        ``ReaderError`` naming the file on failure.
    patterns : tuple of str
        Case-insensitive glob patterns on the file name (``"*.npy"``).
    sniff : callable(path: Path) -> bool, optional
        Content test, tried when no pattern matches (e.g. DICOM's ``DICM`` magic, or a
        folder of DICOM files).
    options : tuple of str
        Names of the keyword options ``load`` accepts (``series``, ``dims`` ...).
    description : str
    folders : bool
        The reader reads folders (DICOM); for the others a folder is refused before
        ``load`` is called.
    """

    name: str
    load: Callable
    patterns: tuple = ()
    sniff: Callable | None = None
    options: tuple = ()
    description: str = ""
    folders: bool = False

    def matches(self, path: Path) -> bool:
        """True when the file name matches one of ``patterns``."""
        name = path.name.lower()
        return any(fnmatch.fnmatch(name, p.lower()) for p in self.patterns)


@dataclass(frozen=True)
class Preset:
    """A named classification (with its default window) and shading.

    Parameters
    ----------
    name : str
    classification : RegionBoundaries or IsovalueContours
        Authored for its ``window``; the CLI's ``--level/--width`` move it.
    shading : Shading
    description : str
    modality : str
        The modality it is meant for: ``CT``, ``MR``, ``EM`` (electron density; ``density``
        is accepted for it), another DICOM modality (``PT``, ``US`` ...), or ``""`` for any.  ``volrend render`` without ``--preset``
        and the viewer's ``n`` key only offer presets whose modality fits the volume.
    default : bool
        The preset to use for its modality when none is named (one per modality).
    blend : str
        The blend mode it is meant for (``"composite"``, or a projection: ``"mip"``,
        ``"minip"``, ``"average"``; see :class:`volrend.scene.Scene`).
    """

    name: str
    classification: object
    shading: Shading = field(default_factory=Shading)
    description: str = ""
    modality: str = ""
    default: bool = False
    blend: str = "composite"

    def __post_init__(self):
        from .transfer_function import TransferFunction

        if not isinstance(self.classification, (RegionBoundaries, IsovalueContours, TransferFunction)):
            raise PresetError(f"preset {self.name!r}: classification must be RegionBoundaries, IsovalueContours "
                              "or TransferFunction")
        modality = normalize_modality(self.modality)
        if modality and not re.fullmatch(r"[A-Z][A-Z0-9]{0,15}", modality):
            raise PresetError(f"preset {self.name!r}: modality {self.modality!r} is not a modality name such as "
                              f"{', '.join(PRESET_MODALITIES[:-1])} (or empty for any)")
        object.__setattr__(self, "modality", modality)
        if self.blend not in BLEND_MODES:
            raise PresetError(f"preset {self.name!r}: unknown blend mode {self.blend!r}; "
                              f"valid: {', '.join(BLEND_MODES)}")

    def fits(self, modality: str) -> bool:
        """True when this preset suits a volume of ``modality`` (an empty modality on either side fits all)."""
        m = normalize_modality(modality)
        return not self.modality or not m or self.modality == m

    def classification_for(self, level: float | None = None, width: float | None = None):
        """The classification, moved to ``(level, width)`` where either is given."""
        l0, w0 = self.classification.window
        if level is None and width is None:
            return self.classification
        return self.classification.with_window(l0 if level is None else level, w0 if width is None else width)


PRESET_MODALITIES = ("CT", "MR", "EM", "")  # the built-in presets' modalities ("" fits any volume)
_MODALITY_ALIASES = {"DENSITY": "EM", "XRAY-DENSITY": "EM", "ED": "EM", "MRI": "MR"}


def normalize_modality(modality: str) -> str:
    """Upper case, with aliases (``density`` → ``EM``, ``MRI`` → ``MR``) resolved."""
    m = str(modality or "").strip().upper()
    return _MODALITY_ALIASES.get(m, m)


def presets_for_modality(modality: str, blend: str | None = None) -> list:
    """Names of the registered presets that fit ``modality``, sorted (all for an empty
    modality); only those meant for ``blend`` when it is given."""
    return sorted(name for name, p in available_presets().items()
                  if p.fits(modality) and (blend is None or p.blend == blend))


def default_preset_for(modality: str):
    """The preset to use for a volume of ``modality`` when none is named, or None.

    The preset of that modality marked ``default``, else the first (by name) of that
    modality; None when no preset states the modality (e.g. a volume without one).
    """
    m = normalize_modality(modality)
    if not m:
        return None
    same = [p for _, p in sorted(available_presets().items()) if p.modality == m]
    marked = [p for p in same if p.default]
    return (marked or same or [None])[0]


def _load_group(group: str, kind: type) -> dict:
    found = {}
    for ep in metadata.entry_points(group=group):
        try:
            obj = ep.load()
        except Exception as exc:  # a broken third-party plugin must not break the others
            raise ReaderError(f"plugin entry point {ep.name!r} in {group} failed to load: {exc}") from exc
        if not isinstance(obj, kind):
            raise ReaderError(f"plugin entry point {ep.name!r} in {group} is a {type(obj).__name__}, not a {kind.__name__}")
        found[obj.name] = obj
    return found


def available_readers() -> dict:
    """All registered readers, name → ReaderSpec."""
    return _load_group(READER_GROUP, ReaderSpec)


def available_presets() -> dict:
    """All registered presets, name → Preset."""
    return _load_group(PRESET_GROUP, Preset)


def get_preset(name: str) -> Preset:
    """The preset called ``name``; unknown names list the valid ones."""
    presets = available_presets()
    if name not in presets:
        raise PresetError(f"unknown preset {name!r}; valid: {', '.join(sorted(presets)) or '(none installed)'}")
    return presets[name]


_NON_REGULAR = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def non_regular_kind(path) -> str | None:
    """What ``path`` is when it is not a regular file (links followed), or None for a regular file.

    Returns
    -------
    str or None
        ``"a folder"``, ``"a FIFO (named pipe)"``, ``"a character device"`` (``/dev/zero``
        or a link to it), ``"a block device"``, ``"a socket"``, ``"missing"`` (also a
        dangling link), ``"not a regular file"``; None for a regular file.  Only the
        file's status is read, never its content, so a FIFO cannot block.
    """
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return "missing"
    if stat.S_ISREG(mode):
        return None
    for test, kind in _NON_REGULAR:
        if test(mode):
            return kind
    return "not a regular file"


def find_reader(path, reader: str | None = None) -> ReaderSpec:
    """The reader for ``path``: by name, else by pattern, else by sniffing."""
    readers = available_readers()
    if reader is not None:
        if reader not in readers:
            raise ReaderError(f"unknown reader {reader!r}; valid: {', '.join(sorted(readers))}")
        return readers[reader]
    path = Path(path)
    for spec in readers.values():
        if spec.matches(path):
            return spec
    for spec in readers.values():
        if spec.sniff is not None:
            try:
                if spec.sniff(path):
                    return spec
            except OSError:
                continue
    patterns = sorted({p for s in readers.values() for p in s.patterns})
    raise ReaderError(f"{path}: no reader recognises this file; known patterns: {', '.join(patterns)}")


def load_volume(path, reader: str | None = None, frame: int | None = None, **options):
    """Read a volume with the matching reader plugin.

    Parameters
    ----------
    path : str or Path
        File or folder.
    reader : str, optional
        Force a reader by name.
    frame : int, optional
        Which frame of a 4-D series (0-based) to return.  Without it a series of several
        frames gives frame 0 with a :class:`SeriesWarning`; a plain volume is frame 0.
    **options
        Reader options (``series``, ``strict``, ``dims``, ``dtype``, ``spacing`` ...); an
        option the chosen reader does not take is an error.

    Returns
    -------
    (Volume, ReaderSpec)

    Raises
    ------
    ReaderError
        Missing or unreadable input, unknown options, a frame out of range (naming the file).
    """
    import warnings

    from .errors import VolumeError

    series, spec = load_series(path, reader, **options)
    if frame is None and len(series) > 1:
        warnings.warn(f"{path}: holds {len(series)} frames along {series.axis}; showing frame 0 "
                      f"({series.label_text(0)}); choose one with --frame N (option frame)", SeriesWarning, stacklevel=2)
    try:
        return series.frame(0 if frame is None else frame), spec
    except VolumeError as exc:
        raise ReaderError(f"{path}: {exc}; choose --frame 0..{len(series) - 1}") from None


class SeriesWarning(UserWarning):
    """An input held several frames and one was picked for the caller."""


def load_series(path, reader: str | None = None, **options):
    """Read a file or folder as a series of frames (a plain volume is a one-frame series).

    Parameters
    ----------
    path, reader, **options
        As :func:`load_volume`.

    Returns
    -------
    (VolumeSeries, ReaderSpec)
    """
    from .series import as_series

    loaded, spec = _load_raw(path, reader, **options)
    return as_series(loaded, name=Path(path).name), spec


def _load_raw(path, reader: str | None = None, **options):
    """The reader's own result (Volume or VolumeSeries) and its spec."""
    path = Path(path)
    if not path.exists():
        raise ReaderError(f"{path}: no such file or folder")
    if not os.access(path, os.R_OK):
        raise ReaderError(f"{path}: not readable")
    kind = non_regular_kind(path)
    if kind is not None and kind != "a folder":  # before sniffing: reading a FIFO or /dev/zero never ends
        raise ReaderError(f"{path}: is {kind}, not a regular file or a folder; volrend reads regular files only")
    spec = find_reader(path, reader)
    if kind == "a folder" and not spec.folders:
        raise ReaderError(f"{path}: is a folder, but the {spec.name!r} reader reads a single file")
    options = {k: v for k, v in options.items() if v is not None}
    bad = sorted(set(options) - set(spec.options))
    if bad:
        raise ReaderError(f"reader {spec.name!r} does not take option(s) {', '.join(bad)}; it takes: {', '.join(spec.options) or 'none'}")
    return spec.load(path, **options), spec
