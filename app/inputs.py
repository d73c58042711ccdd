"""What the front ends share once the arguments are parsed: the input volume and the CLI's error type.

:func:`load_input` reads the volume named by INPUT and the reader options of
:func:`volrend_app.arguments.add_input_options`, printing reader warnings (skipped
files, resampled slices) as ``volrend: warning: ...`` lines; ``render``, ``info``
and ``view`` all load through it.
"""

from __future__ import annotations

import math
import sys

from volrend.errors import VolrendError


class CLIError(VolrendError):
    """A command-line argument is invalid (reported as one ``volrend: error: ...`` line, exit status 2)."""


def triple(text: str, name: str, kind=float) -> tuple:
    """Parse ``X,Y,Z`` (or ``XxYxZ``) for option ``name`` into three positive numbers of type ``kind``.

    Raises
    ------
    CLIError
        Not three numbers, or one of them not positive.
    """
    try:
        vals = tuple(kind(v) for v in text.replace("x", ",").split(","))
    except ValueError:
        raise CLIError(f"{name} must be three numbers X,Y,Z, got {text!r}") from None
    if len(vals) != 3 or not all(v > 0 and math.isfinite(v) for v in vals):
        raise CLIError(f"{name} must be three positive numbers X,Y,Z, got {text!r}")
    return vals


MAX_SAMPLES_PER_RAY = 20_000
"""Most samples one ray may take across the volume (``--step``, a scene file's ``sampling.step``)."""


def check_samples_per_ray(volume, step: float, option: str = "--step") -> None:
    """Refuse, before rendering, a sample step so small that a ray would take more than
    :data:`MAX_SAMPLES_PER_RAY` samples across ``volume`` (``--step 1e-9`` would run for days).

    Parameters
    ----------
    volume : volrend.Volume
        Its diagonal over its finest spacing is the longest ray, in reference voxels.
    step : float
        Sample spacing in reference voxels (the finest spacing).
    option : str
        How the user gave the step, for the message.

    Raises
    ------
    CLIError
        Naming the step, the samples per ray it would take, the limit and the smallest
        step that keeps to it.
    """
    across = float(volume.diagonal) / min(volume.spacing)
    samples = across / step
    if samples > MAX_SAMPLES_PER_RAY:
        smallest = across / MAX_SAMPLES_PER_RAY
        unit = 10.0 ** (math.floor(math.log10(smallest)) - 2)
        smallest = math.ceil(smallest / unit) * unit  # rounded up to 3 digits, so it keeps to the limit
        raise CLIError(f"{option} {step:g} would take {samples:,.0f} samples per ray across this volume "
                       f"({across:,.0f} voxels corner to corner); the limit is {MAX_SAMPLES_PER_RAY:,} samples per "
                       f"ray, which a step of {smallest:.3g} reaches")


def reader_options(args) -> dict:
    """The reader keywords (``series``, ``strict``, ``dims``, ``dtype``, ``spacing``) given on the command line.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed by a parser with :func:`volrend_app.arguments.add_input_options`.

    Returns
    -------
    dict
        Only the options the user gave; ``dims`` (x, y, z) voxels as ints, ``spacing``
        (x, y, z) as floats in the reader's length unit (mm, or Å for density maps).
    """
    opts = {}
    for name in ("series", "strict", "allow_outside_data"):
        if getattr(args, name, None) is not None:
            opts[name] = getattr(args, name)
    if getattr(args, "dims", None):
        opts["dims"] = triple(args.dims, "--dims", int)
    if getattr(args, "dtype", None):
        opts["dtype"] = args.dtype
    if getattr(args, "spacing", None):
        opts["spacing"] = triple(args.spacing, "--spacing", float)
    return opts


def load_input(args):
    """Read the input volume named on the command line.

    Parameters
    ----------
    args : argparse.Namespace
        With ``input`` (a file or DICOM folder), ``reader`` (a plugin name or None) and
        the reader options of :func:`reader_options`.

    Returns
    -------
    (Volume, ReaderSpec)
        The volume (float32 (z, y, x) with its geometry) and the reader that made it.
        Reader warnings are printed to stderr as ``volrend: warning: ...`` lines.
    """
    import warnings

    from volrend.registry import load_volume
    from volrend_app import dicomweb

    if dicomweb.wants_dicomweb(args):
        return dicomweb.load_from_args(args)
    if args.input is None:
        raise CLIError("give an INPUT volume, or --dicomweb URL --study UID --series UID")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        loaded = load_volume(args.input, reader=args.reader, frame=getattr(args, "frame", None),
                             **reader_options(args))
    for w in caught:
        print(f"volrend: warning: {w.message}", file=sys.stderr)
    return loaded


def load_input_series(args):
    """Read a (possibly 4-D) input as a :class:`volrend.series.VolumeSeries`, checking
    ``--frame`` against it; reader warnings are printed as ``volrend: warning:`` lines.

    Returns
    -------
    (VolumeSeries, ReaderSpec)
    """
    import warnings

    from volrend.errors import ReaderError, VolumeError
    from volrend.registry import load_series

    if args.input is None:
        raise CLIError("give an INPUT volume")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        series, spec = load_series(args.input, reader=args.reader, **reader_options(args))
    for w in caught:
        print(f"volrend: warning: {w.message}", file=sys.stderr)
    try:
        series.frame(getattr(args, "frame", None) or 0)
    except VolumeError as exc:
        raise ReaderError(f"{args.input}: {exc}") from None
    return series, spec


RENDER_BYTES_PER_VOXEL = 65
"""What rendering needs per voxel of the (supersampled) volume: data, gradients, opacities, colours, pyramid
(the estimate ``volrend batch --memory-per-worker`` states)."""


def physical_memory() -> int | None:
    """This machine's memory in bytes, or None where the system does not say."""
    import os

    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_render_memory(volume, supersample_z: int, option: str = "--supersample-z") -> None:
    """Refuse, before rendering, a volume that supersampled ``supersample_z`` times along its slices
    would need more memory than this machine has (about :data:`RENDER_BYTES_PER_VOXEL` bytes a voxel).

    Raises
    ------
    CLIError
        Naming the voxels, the memory they would need and the machine's.
    """
    memory = physical_memory()
    voxels = math.prod(int(n) for n in volume.dims) * int(supersample_z)
    need = voxels * RENDER_BYTES_PER_VOXEL
    if memory is not None and need > memory:
        raise CLIError(f"{option} {supersample_z}: {voxels:,} voxels to render need about {_size(need)}; "
                       f"this machine has {_size(memory)} (a smaller factor, or a cropped volume)")


def _size(count: int) -> str:
    """A byte count in GiB or MiB, 3 significant digits."""
    return f"{count / 2**30:.3g} GiB" if count >= 2**30 else f"{count / 2**20:.3g} MiB"


def load_scene_input(path):
    """Read a scene file (:func:`volrend.scenefile.load_scene_file`) for ``render --scene``, printing
    the reader's warnings about its volume as ``volrend: warning: ...`` lines, as :func:`load_input` does.

    Returns
    -------
    volrend.scenefile.SceneFile
    """
    import warnings

    from volrend.scenefile import load_scene_file

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        loaded = load_scene_file(path)
    for w in caught:
        print(f"volrend: warning: {w.message}", file=sys.stderr)
    return loaded
