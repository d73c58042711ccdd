"""Every argument of the ``volrend`` command line, and nothing else.

This module imports only the standard library, so that building the parser (and
therefore ``volrend --help`` and every ``volrend <command> --help``) never loads the
core, numpy, numba, VTK or PyVista.  The handlers in :mod:`volrend_app.cli`,
:mod:`volrend_app.info` and :mod:`volrend_app.viewer` import what they need when they run.

Argument types check syntax and ranges only; anything that needs the core (a
preset name, a refinement step's consistency) is checked by the handler, which turns a
failure into the same one-line ``volrend: error: ...`` and exit status 2.
"""

from __future__ import annotations

import argparse
import math
import re

EXIT_USAGE = 2
"""Exit status of every user error (a bad argument, an unreadable file)."""

DICOMWEB_URL_ENV = "VOLREND_DICOMWEB"
"""The environment variable holding the default DICOMweb base URL."""

BLEND_MODES = ("composite", "mip", "minip", "average", "attenuated-mip")
"""``--blend`` choices (the core's ``volrend.scene.BLEND_MODES``; a test checks they agree)."""

NAMED_COLORS = {"black": (0.0, 0.0, 0.0), "white": (1.0, 1.0, 1.0), "gray": (0.5, 0.5, 0.5),
                "grey": (0.5, 0.5, 0.5)}


# what reads as a negative number rather than an option: argparse's own pattern (-5, -.5,
# -1.5) misses exponents, so ``--azimuth -1e6`` was "expected one argument"
NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


class Parser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` whose errors are one line, exit status 2, and
    which reads ``-1e6`` and ``-2.5E-3`` as numbers (argparse's own test misses exponents)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message):
        self.exit(EXIT_USAGE, f"volrend: error: {message}\n")


def size(text: str) -> tuple[int, int]:
    """Parse ``WIDTHxHEIGHT`` (e.g. ``512x512``) into ``(width, height)`` pixels, each in 1 … 16384."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must be WIDTHxHEIGHT (e.g. 512x512), got {text!r}") from None
    if w < 1 or h < 1 or w > 16384 or h > 16384:
        raise argparse.ArgumentTypeError(f"--size must be between 1x1 and 16384x16384, got {text!r}")
    if w * h > MAX_PIXELS:
        raise argparse.ArgumentTypeError(f"--size {text} is {w * h:,} pixels; at most {MAX_PIXELS:,} are allowed")
    return (w, h)


def color(text: str) -> tuple[float, float, float]:
    """Parse a color: a name (black, white, gray), ``#rrggbb``, ``r,g,b`` or one gray value, in [0, 1].

    Returns
    -------
    tuple of 3 float
        Red, green, blue in [0, 1].
    """
    if text.lower() in NAMED_COLORS:
        return NAMED_COLORS[text.lower()]
    t = text.lstrip("#")
    if len(t) == 6 and all(c in "0123456789abcdefABCDEF" for c in t):
        return tuple(int(t[i:i + 2], 16) / 255.0 for i in (0, 2, 4))
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) == 1:
        vals = vals * 3
    if len(vals) != 3 or not all(0.0 <= v <= 1.0 for v in vals):
        raise argparse.ArgumentTypeError(
            f"--background must be a name (black, white, gray), #rrggbb, or r,g,b in [0, 1]; got {text!r}")
    return vals


MAX_PIXELS = 64_000_000
"""Most pixels in one image (the core's ``Scene.image_size`` limit)."""
MAX_FRAMES = 100_000
"""Most frames of a turntable (``--frames``)."""
ANGLE_LIMIT = 1e6
"""Largest magnitude of an angle in degrees (``--azimuth``, ``--elevation``)."""
DATA_LIMIT = 1e30
"""Largest magnitude of a data value (``--level``, ``--width``; float32 data stop near 3.4e38)."""
WIDTH_LEAST = 1e-20
"""Narrowest window width (data units): narrower ones overflow the gray ramp ``(value - floor) / width``."""
LENGTH_LIMIT = 1e6
"""Largest length in world units (``--slab``; mm: a kilometre)."""


def positive(name: str, kind=float, most=None):
    """An argparse type for option ``name``: a finite positive ``float``, or (``kind=int``) a whole number ≥ 1;
    at most ``most`` when given."""
    def parse(text):
        try:
            v = kind(text)
        except ValueError:
            what = "a number" if kind is float else "a whole number"
            raise argparse.ArgumentTypeError(f"{name} must be {what}, got {text!r}") from None
        if kind is float and (not v > 0 or not math.isfinite(v)):
            raise argparse.ArgumentTypeError(f"{name} must be positive, got {text!r}")
        if kind is int and v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be at least 1, got {text!r}")
        if most is not None and v > most:
            raise argparse.ArgumentTypeError(f"{name} must be at most {most:g}, got {text!r}")
        return v
    return parse


def bounded(name: str, low, high, kind=float, high_open=False):
    """An argparse type for option ``name``: a number (``kind=int``: a whole number) in ``[low, high]``
    (``[low, high)`` with ``high_open``); no inf, no nan."""
    def parse(text):
        try:
            v = kind(text)
        except ValueError:
            what = "a number" if kind is float else "a whole number"
            raise argparse.ArgumentTypeError(f"{name} must be {what}, got {text!r}") from None
        above = v >= high if high_open else v > high
        if (kind is float and not math.isfinite(v)) or v < low or above:
            span = f"[{low:g}, {high:g}{')' if high_open else ']'}" if kind is float else f"from {low} to {high}"
            what = "a number in" if kind is float else "a whole number"
            raise argparse.ArgumentTypeError(f"{name} must be {what} {span}, got {text!r}")
        return v
    return parse


def nonnegative_int(name: str):
    """An argparse type for option ``name``: a whole number ≥ 0."""
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a whole number, got {text!r}") from None
        if v < 0:
            raise argparse.ArgumentTypeError(f"{name} must be 0 or more, got {text!r}")
        return v
    return parse


def clip_plane(text: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Parse ``--clip PX,PY,PZ,NX,NY,NZ``: a point on the plane and its normal (toward the
    kept half), world coordinates (mm).

    Returns
    -------
    point, normal : tuple of 3 float each
    """
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(
            f"--clip must be six numbers PX,PY,PZ,NX,NY,NZ (a point and a normal, mm), got {text!r}")
    if not any(values[3:]):
        raise argparse.ArgumentTypeError(f"--clip normal must not be zero, got {text!r}")
    return values[:3], values[3:]


def adaptive_step(text: str) -> tuple[int, int, float]:
    """Parse ``WMAX,WMIN,EPS`` (e.g. ``16,4,0.03``) into ``(wmax, wmin, eps)``.

    Only the syntax is checked here; :class:`volrend.adaptive.RefinementStep` checks
    the values when the handler builds it.
    """
    try:
        wmax, wmin, eps = text.split(",")
        return (int(wmax), int(wmin), float(eps))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--adaptive must be WMAX,WMIN,EPS (e.g. 16,4,0.03), got {text!r}") from None


def add_input_options(p: argparse.ArgumentParser, optional: bool = False) -> None:
    """Add INPUT and the reader options (``--reader --series --strict --dims --dtype --spacing``) to ``p``.

    With ``optional`` INPUT may be left out (``render --scene`` takes the volume from the scene file).
    :func:`volrend_app.inputs.reader_options` turns the parsed values into reader keywords.
    """
    if optional:
        p.add_argument("input", nargs="?", default=None,
                       help="volume file, DICOM folder or DICOMweb series URL (not with --scene or --dicomweb)")
    else:
        p.add_argument("input", help="volume file or DICOM folder")
    p.add_argument("--reader", help="force a reader plugin by name")
    p.add_argument("--series", help="DICOM Series Instance UID to load when a folder holds several "
                                    "(with --dicomweb: the series to retrieve)")
    p.add_argument("--strict", action="store_true", default=None,
                   help="DICOM: refuse missing or unevenly spaced slices instead of resampling")
    p.add_argument("--dims", help="raw input: dimensions X,Y,Z")
    p.add_argument("--dtype", help="raw input: numpy dtype (e.g. int16, <u2, float32)")
    p.add_argument("--spacing", help="raw input: voxel spacing X,Y,Z")
    p.add_argument("--allow-outside-data", action="store_true", default=None,
                   help="NRRD, MetaImage: let a detached header's data file lie outside the header's folder")
    p.add_argument("--frame", type=nonnegative_int("--frame"), default=None, metavar="N",
                   help="4-D input (echoes, b-values, time points, phases): which frame, from 0 (default 0)")
    if optional:
        add_dicomweb_options(p)


def add_dicomweb_options(p: argparse.ArgumentParser) -> None:
    """Add ``--dicomweb URL --study UID`` (``--series`` is the DICOM reader's) to ``p``."""
    p.add_argument("--dicomweb", metavar="URL",
                   help="read the series from this DICOMweb base URL (WADO-RS) instead of INPUT; with --study and "
                        "--series (or give INPUT as URL/studies/UID/series/UID); "
                        f"default ${DICOMWEB_URL_ENV} when --study is given")
    p.add_argument("--study", metavar="UID", help="with --dicomweb: the Study Instance UID")


def add_render_parser(sub) -> argparse.ArgumentParser:
    """Add ``render`` to the subparsers ``sub``."""
    r = sub.add_parser("render", help="render a volume to an image, a turntable or an animation")
    add_input_options(r, optional=True)
    r.add_argument("--scene", metavar="FILE",
                   help="render a scene file (TOML or JSON: volume, preset, camera, lights, meshes, ROI; thesis ch. 5) "
                        "instead of INPUT; --stats-json applies")
    r.add_argument("-o", "--output", required=True, help="output image (.png, ...); with --frames also .gif or .mp4; "
                                                         ".dcm: DICOM Secondary Capture, one instance per view")
    r.add_argument("--send", metavar="URL",
                   help="store the rendered views as DICOM Secondary Capture in a new series of the source study "
                        "with STOW-RS at this DICOMweb base URL (e.g. http://pacs:8042/dicom-web); -o may then be "
                        ".dcm (also written) or an image")
    r.add_argument("--preset", default=None,
                   help="classification and shading preset (default: the one for the volume's modality: "
                        "ct-skin-bone for CT, mr-head for MR, em-contours for density maps)")
    r.add_argument("--preset-file", metavar="FILE",
                   help="a transfer function of one's own: volrend preset TOML/JSON, ParaView color-map JSON "
                        "or 3D Slicer .vp (instead of --preset)")
    r.add_argument("--blend", choices=BLEND_MODES, default=None,
                   help="composite (shaded surfaces, the thesis), or an intensity projection of the data value: "
                        "mip (maximum), minip (minimum), average, attenuated-mip (napari's: a bright structure "
                        "in front dims those behind); default: the preset's (ct-mip and mr-mip: mip)")
    r.add_argument("--attenuation", type=bounded("--attenuation", 0.0, 1e6), default=0.05, metavar="PER_VOXEL",
                   help="attenuated-mip: dimming per reference voxel of full windowed value (default 0.05; "
                        "0: the MIP of the windowed values)")
    r.add_argument("--slab", type=positive("--slab", most=LENGTH_LIMIT), default=None, metavar="MM",
                   help="only the samples in a slab this thick (world units, mm), centred on the focal point and "
                        "perpendicular to the view: a thin-slab MIP, or a slab of the composite")
    r.add_argument("--clip", type=clip_plane, default=None, metavar="PX,PY,PZ,NX,NY,NZ",
                   help="an oblique clip plane through point P (world mm) with normal N toward the half kept; "
                        "the cut is capped (compositing only)")
    r.add_argument("--frames-over", choices=("angle", "time"), default="angle",
                   help="what a multi-frame output steps through: the turntable angle (default) or the frames "
                        "of a 4-D input (time points, echoes, b-values, phases) at a fixed view")
    r.add_argument("--level", type=bounded("--level", -DATA_LIMIT, DATA_LIMIT),
                   help="window level (data units, e.g. HU): moves the tissue ramps")
    r.add_argument("--width", type=bounded("--width", WIDTH_LEAST, DATA_LIMIT),
                   help="window width (data units): widens the ramps")
    r.add_argument("--azimuth", type=bounded("--azimuth", -ANGLE_LIMIT, ANGLE_LIMIT), default=0.0,
                   help="degrees about the up axis")
    r.add_argument("--elevation", type=bounded("--elevation", -ANGLE_LIMIT, ANGLE_LIMIT), default=0.0,
                   help="degrees up")
    r.add_argument("--zoom", type=bounded("--zoom", 1e-3, 1e3), default=1.0, help="magnification")
    r.add_argument("--size", type=size, default=(512, 512), help="image WIDTHxHEIGHT (default 512x512)")
    r.add_argument("--perspective", action="store_true", help="perspective instead of orthographic projection")
    r.add_argument("--view-angle", type=positive("--view-angle", most=170.0), default=30.0,
                   help="perspective vertical view angle, degrees")
    r.add_argument("--step", type=positive("--step", most=1000.0), default=1.0,
                   help="sample spacing along rays, in voxels of the finest spacing (default 1)")
    r.add_argument("--epsilon", type=bounded("--epsilon", 0.0, 1.0, high_open=True), default=0.05,
                   help="adaptive ray termination: stop at opacity 1 - epsilon (default 0.05; 0 disables)")
    r.add_argument("--method", choices=("pyramid", "brute"), default="pyramid",
                   help="hierarchical enumeration (default) or brute force")
    r.add_argument("--interpolation", choices=("trilinear", "nearest"), default="trilinear",
                   help="resampling at each ray sample (default trilinear)")
    r.add_argument("--precision", choices=("float32", "float64"), default="float32",
                   help="arithmetic of interpolation and compositing (default float32)")
    r.add_argument("--supersample-z", type=bounded("--supersample-z", 1, 8, int), default=1, metavar="N",
                   help="resample the data to N times as many slices before classification (default 1: off)")
    r.add_argument("--opacity-blur", type=bounded("--opacity-blur", 0.0, 4.0), default=0.0, metavar="SIGMA",
                   help="Gaussian blur of the opacities, standard deviation in voxels (default 0: off)")
    r.add_argument("--classification", choices=("pre", "post"), default="pre",
                   help="pre: classify and shade voxels, then interpolate (the thesis, default); post: interpolate "
                        "value and gradient at each sample, then classify and shade (no terraces on thick slices)")
    r.add_argument("--preintegrate", action="store_true",
                   help="with --classification post: pre-integrated transfer function over each step (thin "
                        "surfaces stay at coarse steps)")
    r.add_argument("--jitter", action="store_true",
                   help="shift each ray's samples by a fixed per-pixel fraction of the step (wood-grain becomes "
                        "fine noise; reproducible; either classification)")
    r.add_argument("--jitter-seed", type=int, default=0, metavar="N", help="seed of --jitter's offsets (default 0)")
    r.add_argument("--normal-smoothing", type=float, default=0.0, metavar="MM",
                   help="with --classification post: smooth the shading normals' directions by a Gaussian of MM "
                        "world units (about the slice spacing removes thick slices' contour rings; default 0: off)")
    r.add_argument("--background", type=color, default=(0.0, 0.0, 0.0), help="background color (default black)")
    r.add_argument("--frames", type=bounded("--frames", 1, MAX_FRAMES, int), default=1,
                   help="render a turntable of N views about the up axis")
    r.add_argument("--fps", type=bounded("--fps", 0.1, 240.0), default=12.0, help="frame rate of .gif/.mp4 output")
    r.add_argument("--stats-json", help="write per-frame timings and counters as JSON (with a 'startup' record: "
                                        "numba compile time and when the first frame was done)")
    r.add_argument("--cost-image", help="write per-ray cost images (samples, samples with α>0, pyramid cells) "
                                        "as PATH_samples.png, PATH_nonzero.png, PATH_cells.png")
    r.add_argument("--progressive", action="store_true",
                   help="progressive refinement (thesis ch. 4): write each frame of the default schedule as "
                        "numbered images next to -o (out_000.png ...); the last is the full render")
    r.add_argument("--adaptive", type=adaptive_step, metavar="WMAX,WMIN,EPS",
                   help="one adaptively sampled frame (thesis ch. 4): squares WMAX pixels wide, split down to "
                        "WMIN while a color channel varies by more than EPS (full scale, 0-1) over the corners")
    r.add_argument("--ray-mask", metavar="PATH",
                   help="with --adaptive or --progressive: write where rays were cast (F flags, white) as an "
                        "image (thesis fig. 4.4); numbered per frame with --progressive")
    r.add_argument("--quiet", action="store_true",
                   help="no progress bars, no notice while kernels compile, no 'wrote ...' line")
    return r


BENCHMARKS = ("vtk", "accuracy", "interactive", "startup")


def add_bench_parser(sub) -> argparse.ArgumentParser:
    """Add ``bench`` to the subparsers ``sub``."""
    b = sub.add_parser("bench", help="benchmarks (see bench/RESULTS.md)")
    b.add_argument("which", nargs="?", default="vtk", choices=BENCHMARKS,
                   help="which benchmark: vtk (ch. 2-3 paths against VTK), accuracy (fidelity knobs: "
                        "error against time), interactive (the viewer's frames per event) or startup "
                        "(--help, and the README's main job with a cold and a warm numba cache, each in a "
                        "fresh process)")
    b.add_argument("--input", default=None, help="volume (default: the bundled CT head)")
    b.add_argument("--size", type=size, default=(512, 512))
    b.add_argument("--views", type=positive("--views", int, most=3600), default=None,
                   help="views per case (default: vtk 12, accuracy 3)")
    b.add_argument("--output", default=None, help="write the results as JSON")
    b.add_argument("--repeats", type=positive("--repeats", int, most=1000), default=5,
                   help="accuracy: timed passes over the views (default 5)")
    b.add_argument("--passes", type=positive("--passes", int, most=1000), default=3,
                   help="vtk: passes over each turntable, the methods taking turns (default 3)")
    b.add_argument("--threads", type=positive("--threads", int, most=1024), default=1,
                   help="accuracy: threads for the timed frames (default 1)")
    b.add_argument("--plot", default="bench/accuracy.png", help="accuracy: where to write the plot")
    b.add_argument("--results", default=None,
                   help="accuracy: a markdown file whose 'Accuracy versus time' section is replaced by the tables")
    b.add_argument("--blend", default=None, metavar="MODE[,MODE]",
                   help="vtk: intensity projections (mip, minip, or all) against VTK's blend modes instead of "
                        "the compositing cases")
    b.add_argument("--cold", type=positive("--cold", int, most=1000), default=3,
                   help="startup: runs of the main job with an empty numba cache (default 3)")
    b.add_argument("--warm", type=positive("--warm", int, most=1000), default=5,
                   help="startup: runs of the main job with a warm numba cache, and of --help (default 5)")
    return b


def add_info_parser(sub) -> argparse.ArgumentParser:
    """Add ``info`` to the subparsers ``sub``."""
    p = sub.add_parser("info", help="show what was read: reader, geometry, values, window")
    add_input_options(p, optional=True)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    return p


def add_view_parser(sub) -> argparse.ArgumentParser:
    """Add ``view`` to the subparsers ``sub``."""
    p = sub.add_parser("view", help="interactive viewer: rotate, two-knob window, region of interest, light")
    add_input_options(p)
    p.add_argument("--preset", default=None, help="preset (default: by modality, else from the histogram)")
    p.add_argument("--preset-file", metavar="FILE", help="a transfer function of one's own (see render --help)")
    p.add_argument("--level", type=bounded("--level", -DATA_LIMIT, DATA_LIMIT),
                   help="initial window level (data units)")
    p.add_argument("--width", type=bounded("--width", WIDTH_LEAST, DATA_LIMIT),
                   help="initial window width (data units)")
    p.add_argument("--size", type=size, default=(512, 512), help="window WIDTHxHEIGHT (default 512x512)")
    p.add_argument("--clip", type=clip_plane, default=None, metavar="PX,PY,PZ,NX,NY,NZ",
                   help="open with the clip plane on, through P (world mm) with normal N toward the half kept "
                        "(p toggles it)")
    p.add_argument("--screenshot", help="save a screenshot once the picture is fully refined, then exit")
    p.add_argument("--offscreen", action="store_true", help="render without a window (with --screenshot)")
    return p


def add_pacs_parser(sub) -> argparse.ArgumentParser:
    """Add ``pacs find`` (a QIDO-RS search of a DICOMweb archive) to the subparsers ``sub``."""
    import os

    p = sub.add_parser("pacs", help="search a DICOMweb archive (QIDO-RS)")
    psub = p.add_subparsers(dest="pacs_command", metavar="find", required=True, parser_class=Parser)
    f = psub.add_parser("find", help="list the studies and series that match")
    f.add_argument("--url", default=os.environ.get(DICOMWEB_URL_ENV),
                   help=f"DICOMweb base URL, e.g. http://pacs:8042/dicom-web (default ${DICOMWEB_URL_ENV})")
    f.add_argument("--modality", help="series modality, e.g. CT or MR")
    f.add_argument("--date", help="study date YYYYMMDD or range YYYYMMDD-YYYYMMDD")
    f.add_argument("--patient-id", help="Patient ID")
    f.add_argument("--patient-name", help="Patient's Name (QIDO wildcards * and ?)")
    f.add_argument("--study", metavar="UID", help="one Study Instance UID")
    f.add_argument("--limit", type=positive("--limit", int, most=100_000), help="at most this many studies")
    f.add_argument("--json", action="store_true", help="one JSON list of series records")
    return p


def add_batch_parser(sub) -> argparse.ArgumentParser:
    """Add ``batch`` (many jobs on Dask, resumably: :mod:`volrend_app.batch`) to the subparsers ``sub``."""
    p = sub.add_parser("batch", help="render many jobs (a jobs file, DICOM folder trees or a PACS query) on Dask, "
                                     "resumably",
                       description="Render every job of a TOML/JSON/CSV jobs file, every DICOM series under "
                                   "folders or --glob patterns, or every series a DICOMweb query finds, on a local "
                                   "Dask cluster or --scheduler ADDRESS, and send the views to a DICOMweb archive "
                                   "(--send, --send-back). Finished jobs are recorded in a manifest in --out and "
                                   "skipped by a rerun.")
    p.add_argument("jobs", nargs="*", metavar="JOBS",
                   help="a jobs file (.toml, .json, .csv), or folders searched for DICOM series")
    p.add_argument("--glob", action="append", default=[], metavar="PATTERN",
                   help="files or folders to render, one job per DICOM series or volume file (** recurses); repeatable")
    p.add_argument("--out", default=".", metavar="DIR",
                   help="output folder: output patterns are relative to it; holds the manifest and results (default .)")
    p.add_argument("--force", action="store_true", help="redo jobs the manifest records as done")
    p.add_argument("--check", action="store_true", help="validate the jobs, list them and exit")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="submit to this Dask scheduler (tcp://host:port) instead of starting a local cluster")
    p.add_argument("--workers", type=positive("--workers", int, most=1024), metavar="N",
                   help="local cluster: worker processes (default: the cores, at most one per --memory-per-worker)")
    p.add_argument("--memory-per-worker", type=positive("--memory-per-worker", most=65536.0),
                   default=4.0, metavar="GIB",
                   help="local cluster: memory one worker may need, which caps the workers (default 4 GiB, about "
                        "60 million voxels at 65 bytes each; a 512x512x600 CT angiogram needs about 11)")
    p.add_argument("--threads-per-worker", type=positive("--threads-per-worker", int, most=1024), metavar="N",
                   help="numba threads in each worker (default: the cores of its machine / its workers)")
    p.add_argument("--frames-per-task", type=positive("--frames-per-task", int, most=MAX_FRAMES), metavar="N",
                   help="split a job's frames into tasks of N frames (default: whole jobs, split only when there "
                        "are fewer jobs than twice the workers); animations are never split")
    p.add_argument("--dashboard-address", default="127.0.0.1:8787", metavar="HOST:PORT",
                   help="local cluster: where the Dask dashboard listens (default 127.0.0.1:8787, "
                        "another free port if taken)")
    p.add_argument("--results", metavar="PATH.csv",
                   help="per-job results table (default OUT/results.csv, and .json beside it)")
    p.add_argument("--quiet", action="store_true", help="no progress bar (the cluster and summary lines stay)")
    q = p.add_argument_group("DICOMweb query", "instead of JOBS: one job per series that a QIDO-RS search finds "
                                               "(as volrend pacs find), retrieved with WADO-RS by the worker; "
                                               "volrend's own rendered views are left out")
    q.add_argument("--dicomweb", metavar="URL",
                   help=f"the archive's DICOMweb base URL, e.g. http://pacs:8042/dicom-web (default "
                        f"${DICOMWEB_URL_ENV} when a query option is given)")
    q.add_argument("--modality", help="series modality, e.g. CT or MR")
    q.add_argument("--date", "--study-date", dest="date", metavar="DATE",
                   help="study date YYYYMMDD or range YYYYMMDD-YYYYMMDD (either end may be left out)")
    q.add_argument("--patient-id", help="Patient ID")
    q.add_argument("--patient-name", help="Patient's Name (QIDO wildcards * and ?)")
    q.add_argument("--study", metavar="UID", help="one Study Instance UID")
    q.add_argument("--series-description", metavar="TEXT",
                   help="Series Description (wildcards * and ?, e.g. '*ANGIO*'; case-sensitive, as DICOM matches)")
    q.add_argument("--limit", type=positive("--limit", int, most=100_000), help="at most this many studies")
    o = p.add_argument_group("sending the views", "each job's views become Secondary Capture instances in a new "
                                                  "series of the source study, stored with STOW-RS")
    o.add_argument("--send", metavar="URL", help="store them at this DICOMweb base URL (any job source)")
    o.add_argument("--send-back", action="store_true",
                   help="with a DICOMweb query: store them in the archive each series came from")
    d = p.add_argument_group("render defaults", "apply to every job that does not set them (job files' "
                                                "[defaults] and jobs' own keys take precedence)")
    d.add_argument("--preset", help="preset name (default ct-skin-bone)")
    d.add_argument("--preset-file", help="preset file (TOML/JSON) instead of --preset")
    d.add_argument("--level", type=bounded("--level", -DATA_LIMIT, DATA_LIMIT), help="window level (data units)")
    d.add_argument("--width", type=bounded("--width", WIDTH_LEAST, DATA_LIMIT), help="window width (data units)")
    d.add_argument("--frames", type=bounded("--frames", 1, MAX_FRAMES, int), help="turntable of N views (default 1)")
    d.add_argument("--views", metavar="AZ:EL;AZ:EL",
                   help="explicit views, (azimuth, elevation) pairs in degrees, e.g. '0:0;90:10' (instead of --frames)")
    d.add_argument("--elevation", type=bounded("--elevation", -ANGLE_LIMIT, ANGLE_LIMIT), help="degrees up")
    d.add_argument("--size", type=size, help="WIDTHxHEIGHT (default 512x512)")
    d.add_argument("--output", help="output path pattern under --out (default {name}/frame_{frame:03d}.png; "
                                    ".dcm: Secondary Capture; with a DICOMweb query: none, the views are only sent)")
    d.add_argument("--step", type=positive("--step", most=1000.0), help="sample spacing in voxels (default 1)")
    d.add_argument("--epsilon", type=bounded("--epsilon", 0.0, 1.0, high_open=True),
                   help="adaptive ray termination (default 0.05)")
    d.add_argument("--method", choices=("pyramid", "brute"), help="ray enumeration (default pyramid)")
    d.add_argument("--blend", choices=BLEND_MODES, help="composite or an intensity projection (default: the preset's)")
    d.add_argument("--slab", type=positive("--slab", most=LENGTH_LIMIT), metavar="MM",
                   help="thin slab thickness, mm (default: none)")
    d.add_argument("--fps", type=bounded("--fps", 0.1, 240.0), help="animation frame rate (default 12)")
    return p


def build_parser() -> Parser:
    """The ``volrend`` parser with its subcommands: ``render``, ``bench``, ``info``, ``view``, ``pacs``."""
    parser = Parser(prog="volrend", description="Levoy-style volume ray casting of CT, MR and electron-density data.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    add_render_parser(sub)
    add_bench_parser(sub)
    add_info_parser(sub)
    add_view_parser(sub)
    add_pacs_parser(sub)
    add_batch_parser(sub)
    return parser


SUBCOMMANDS = ("render", "bench", "info", "view", "pacs", "batch")
