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
    """

    name: str
    load: Callable
    patterns: tuple = ()
    sniff: Callable | None = None
    options: tuple = ()
    description: str = ""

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
        The modality it is meant for (``CT``, ``MR``, ``EM``), informational.
    blend : str
        The blend mode it is meant for (``"composite"``, or a projection: ``"mip"``,
        ``"minip"``, ``"average"``; see :class:`volrend.scene.Scene`).
    """

    name: str
    classification: object
    shading: Shading = field(default_factory=Shading)
    description: str = ""
    modality: str = ""
    blend: str = "composite"

    def __post_init__(self):
        if not isinstance(self.classification, (RegionBoundaries, IsovalueContours)):
            raise PresetError(f"preset {self.name!r}: classification must be RegionBoundaries or IsovalueContours")
        if self.blend not in BLEND_MODES:
            raise PresetError(f"preset {self.name!r}: unknown blend mode {self.blend!r}; valid: {', '.join(BLEND_MODES)}")

    def classification_for(self, level: float | None = None, width: float | None = None):
        """The classification, moved to ``(level, width)`` where either is given."""
        l0, w0 = self.classification.window
        if level is None and width is None:
            return self.classification
        return self.classification.with_window(l0 if level is None else level, w0 if width is None else width)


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


def load_volume(path, reader: str | None = None, **options):
    """Read a volume with the matching reader plugin.

    Parameters
    ----------
    path : str or Path
        File or folder.
    reader : str, optional
        Force a reader by name.
    **options
        Reader options (``series``, ``strict``, ``dims``, ``dtype``, ``spacing`` ...); an
        option the chosen reader does not take is an error.

    Returns
    -------
    (Volume, ReaderSpec)
    """
    path = Path(path)
    if not path.exists():
        raise ReaderError(f"{path}: no such file or folder")
    if not os.access(path, os.R_OK):
        raise ReaderError(f"{path}: not readable")
    spec = find_reader(path, reader)
    options = {k: v for k, v in options.items() if v is not None}
    bad = sorted(set(options) - set(spec.options))
    if bad:
        raise ReaderError(f"reader {spec.name!r} does not take option(s) {', '.join(bad)}; it takes: {', '.join(spec.options) or 'none'}")
    return spec.load(path, **options), spec
