"""Exception types for user errors.

Each kind of user error has its own type; all subclass :class:`ValueError` so that
callers who do not care about the kind can catch one thing. Messages say what was
wrong and where (which parameter, which file).
"""


class VolrendError(ValueError):
    """Base class of every user error raised by volrend."""


class VolumeError(VolrendError):
    """The volume array or its geometry is invalid."""


class SceneError(VolrendError):
    """A scene parameter (classification, shading, camera, sampling, ROI) is invalid."""


class ReaderError(VolrendError):
    """A file could not be read as a volume."""


class PresetError(VolrendError):
    """A preset name is unknown or a preset is malformed."""
