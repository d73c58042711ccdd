"""Jobs of ``volrend batch``: reading and validating job files and DICOM folder trees.

A job names one input volume and how to render it: a preset (a registered name or a
preset file), an optional window, the views (a turntable of ``frames`` or explicit
``views``), the image size, the sampling, and an output path pattern.  Jobs come from

* a **TOML** file: an optional ``[defaults]`` table and one ``[[job]]`` table per job;
* a **JSON** file: ``{"defaults": {...}, "jobs": [{...}, ...]}`` or a bare list of jobs;
* a **CSV** file: a header row of keys, one job per line (empty cells take the defaults);
* a **folder tree** (or ``--glob`` patterns): one job per DICOM series found in it, and
  one per other volume file a glob matches, rendered with the command line's options;
* a **QIDO-RS query** of a DICOMweb archive (:func:`jobs_from_query`): one job per
  series found, its input the series URL, retrieved (WADO-RS) by the worker.

Keys (each job, or ``[defaults]``):

``name``          unique job name (default: the input's file stem)
``input``         volume file or DICOM folder, relative to the jobs file, or a DICOMweb
                  series URL ``BASE/studies/UID/series/UID``
``reader``, ``series``, ``strict``, ``dims``, ``dtype``, ``spacing``   reader options
``preset``        registered preset name (default ``ct-skin-bone``)
``preset_file``   a TOML/JSON preset file (see :func:`load_preset_file`), instead of ``preset``
``level``, ``width``  window in data units (moves and widens the preset's ramps)
``frames``        turntable: this many views about the up axis, from ``azimuth`` on (default 1)
``views``         explicit (azimuth, elevation) pairs in degrees (CSV: ``0:0;90:10``)
``azimuth``, ``elevation``, ``zoom``, ``perspective``, ``view_angle``   camera
``size``          [width, height] in pixels (CSV: ``256x256``; default 512x512)
``step``, ``epsilon``, ``method``   sampling (see :class:`volrend.scene.Sampling`)
``background``    gray or [r, g, b] in [0, 1]
``output``        path pattern relative to ``--out``, with ``{name}``, ``{frame}``,
                  ``{azimuth}``, ``{elevation}`` fields (default ``{name}/frame_{frame:03d}.png``);
                  ``.gif``/``.mp4`` write one animation of all the job's frames;
                  ``.dcm`` one Secondary Capture instance per frame, the job's views
                  one new series of the source study
``fps``           frame rate of an animation (default 12)
``send``          DICOMweb base URL: store the job's views there with STOW-RS, as
                  Secondary Capture instances in a new series of the source study

Every job is validated before anything renders; :class:`JobFileError` lists every bad
job with its place (CSV line, TOML ``[[job]]`` index and line, JSON index) and reason.
"""

from __future__ import annotations

import csv
import glob as globmod
import hashlib
import json
import math
import os
import re
import string
from dataclasses import asdict, dataclass, field
from pathlib import Path

from volrend.errors import VolrendError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
ANIMATION_SUFFIXES = (".gif", ".mp4")
DICOM_SUFFIXES = (".dcm",)
DEFAULT_OUTPUT = "{name}/frame_{frame:03d}.png"
DEFAULT_PRESET = "ct-skin-bone"
OUTPUT_FIELDS = ("name", "frame", "azimuth", "elevation")
METHODS = ("pyramid", "brute")


class JobFileError(VolrendError):
    """One or more jobs are invalid; ``problems`` lists ``(place, reason)`` pairs."""

    def __init__(self, problems):
        self.problems = list(problems)
        super().__init__("; ".join(f"{where}: {why}" for where, why in self.problems))

    def lines(self) -> list:
        """One ``place: reason`` line per bad job."""
        return [f"{where}: {why}" for where, why in self.problems]


# --------------------------------------------------------------------------- field parsers
# Each takes the raw value (a TOML/JSON value or a CSV string) and returns the
# normalised value, or raises ValueError with the reason.

def _number(name, positive=False, lo=None, hi=None, whole=False):
    def parse(v):
        if isinstance(v, bool):
            raise ValueError(f"{name} must be a number, got {v!r}")
        try:
            x = float(v) if not whole else int(str(v).strip()) if isinstance(v, str) else v
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be {'a whole number' if whole else 'a number'}, got {v!r}") from None
        if whole and (not isinstance(x, int) or isinstance(x, bool)):
            if isinstance(x, float) and x.is_integer():
                x = int(x)
            else:
                raise ValueError(f"{name} must be a whole number, got {v!r}")
        if not math.isfinite(x):
            raise ValueError(f"{name} must be finite, got {v!r}")
        if positive and not x > 0:
            raise ValueError(f"{name} must be positive, got {v!r}")
        if lo is not None and x < lo:
            raise ValueError(f"{name} must be at least {lo}, got {v!r}")
        if hi is not None and x > hi:
            raise ValueError(f"{name} must be at most {hi}, got {v!r}")
        return x
    return parse


def _text(name):
    def parse(v):
        if not isinstance(v, str) or not v.strip():
            raise ValueError(f"{name} must be a non-empty string, got {v!r}")
        return v.strip()
    return parse


def _bool(name):
    def parse(v):
        if isinstance(v, bool):
            return v
        if isinstance(v, str) and v.strip().lower() in ("true", "yes", "1", "false", "no", "0"):
            return v.strip().lower() in ("true", "yes", "1")
        raise ValueError(f"{name} must be true or false, got {v!r}")
    return parse


def _size(v):
    if isinstance(v, str):
        parts = v.lower().replace(",", "x").split("x")
    elif isinstance(v, (list, tuple)):
        parts = list(v)
    else:
        parts = []
    try:
        w, h = (_number("size", whole=True)(p) for p in parts)
    except ValueError:
        raise ValueError(f"size must be WIDTHxHEIGHT or [width, height], got {v!r}") from None
    if not (1 <= w <= 16384 and 1 <= h <= 16384):
        raise ValueError(f"size must be between 1x1 and 16384x16384, got {v!r}")
    return (w, h)


def _triple(name, kind):
    def parse(v):
        parts = v.replace("x", ",").split(",") if isinstance(v, str) else list(v) if isinstance(v, (list, tuple)) else []
        try:
            vals = tuple(kind(p) for p in parts)
        except (TypeError, ValueError):
            vals = ()
        if len(vals) != 3 or any(x <= 0 for x in vals):
            raise ValueError(f"{name} must be three positive numbers X,Y,Z, got {v!r}")
        return vals
    return parse


def _views(v):
    if isinstance(v, str):
        items = [p.split(":") for p in v.replace(" ", "").split(";") if p]
    elif isinstance(v, (list, tuple)):
        items = [list(p) if isinstance(p, (list, tuple)) else [p] for p in v]
    else:
        items = []
    out = []
    for item in items:
        if len(item) != 2:
            raise ValueError(f"views must be (azimuth, elevation) pairs, e.g. [[0, 0], [90, 10]] (CSV 0:0;90:10), got {v!r}")
        out.append(tuple(_number("view angle")(a) for a in item))
    if not out:
        raise ValueError(f"views must list at least one (azimuth, elevation) pair, got {v!r}")
    return tuple(out)


def _background(v):
    named = {"black": 0.0, "white": 1.0, "gray": 0.5, "grey": 0.5}
    if isinstance(v, str) and v.strip().lower() in named:
        return (named[v.strip().lower()],) * 3
    if isinstance(v, str):
        v = [p for p in v.split(",") if p]
    vals = list(v) if isinstance(v, (list, tuple)) else [v]
    try:
        vals = [_number("background", lo=0.0, hi=1.0)(x) for x in vals]
    except ValueError:
        vals = []
    if len(vals) == 1:
        vals = vals * 3
    if len(vals) != 3:
        raise ValueError(f"background must be black/white/gray, one gray level or [r, g, b] in [0, 1], got {v!r}")
    return tuple(vals)


def _method(v):
    if v not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {v!r}")
    return v


BLENDS = ("composite", "mip", "minip", "average", "attenuated-mip")


def _blend(v):
    if v not in BLENDS:
        raise ValueError(f"blend must be one of {', '.join(BLENDS)}, got {v!r}")
    return v


def _send(v):
    from volrend_app.dicomweb import PacsError, check_url

    try:
        return check_url(v, "send")
    except PacsError as exc:
        raise ValueError(str(exc)) from None


def _epsilon(v):
    x = _number("epsilon", lo=0.0)(v)
    if not x < 1.0:
        raise ValueError(f"epsilon must be in [0, 1), got {v!r}")
    return x


FIELDS = {
    "name": _text("name"),
    "input": _text("input"),
    "reader": _text("reader"),
    "series": _text("series"),
    "strict": _bool("strict"),
    "dims": _triple("dims", int),
    "dtype": _text("dtype"),
    "spacing": _triple("spacing", float),
    "preset": _text("preset"),
    "preset_file": _text("preset_file"),
    "level": _number("level"),
    "width": _number("width", positive=True),
    "frames": _number("frames", whole=True, lo=1, hi=100_000),
    "views": _views,
    "azimuth": _number("azimuth"),
    "elevation": _number("elevation"),
    "zoom": _number("zoom", positive=True),
    "perspective": _bool("perspective"),
    "view_angle": _number("view_angle", positive=True, hi=179.0),
    "size": _size,
    "step": _number("step", positive=True),
    "epsilon": _epsilon,
    "method": _method,
    "blend": _blend,
    "slab": _number("slab", positive=True),
    "background": _background,
    "output": _text("output"),
    "fps": _number("fps", positive=True),
    "send": _send,
}
READER_OPTIONS = ("series", "strict", "dims", "dtype", "spacing")


# --------------------------------------------------------------------------- the job
@dataclass(frozen=True)
class Job:
    """One validated job: an input and how to render it.

    Attributes
    ----------
    name : str
        Unique within the batch; the manifest's key.
    where : str
        Where it was defined (``jobs.csv:4``, ``jobs.toml:12 job[2]``, ``tree/a/b``).
    input : str
        Absolute path of the volume file or DICOM folder.
    reader : str or None
    reader_options : dict
        ``series``, ``strict``, ``dims``, ``dtype``, ``spacing`` where given.
    preset : str or None
        Registered preset name (``None`` when ``preset_file`` is given).
    preset_file : str or None
        Absolute path of a preset file.
    level, width : float or None
        Window in data units.
    views : tuple of (azimuth, elevation)
        Degrees; one frame per view.
    zoom, perspective, view_angle
        Camera (see :func:`volrend.camera.orbit_camera`).
    size : (width, height)
        Pixels.
    step, epsilon, method
        Sampling.
    background : (r, g, b)
    output : str or None
        Output path pattern, relative to the batch's output folder unless absolute;
        None: nothing is written locally (a job that only sends its views).
    fps : float
    send : str or None
        DICOMweb base URL the views are stored at (STOW-RS), or None.
    source_instances : int or None
        For a DICOMweb input: the series' instance count the query reported (part of
        the parameter hash, so a series that has grown since is rendered again).
    """

    name: str
    where: str
    input: str
    reader: str | None = None
    reader_options: dict = field(default_factory=dict)
    preset: str | None = DEFAULT_PRESET
    preset_file: str | None = None
    level: float | None = None
    width: float | None = None
    views: tuple = ((0.0, 0.0),)
    zoom: float = 1.0
    perspective: bool = False
    view_angle: float = 30.0
    size: tuple = (512, 512)
    step: float = 1.0
    epsilon: float = 0.05
    method: str = "pyramid"
    background: tuple = (0.0, 0.0, 0.0)
    output: str = DEFAULT_OUTPUT
    fps: float = 12.0
    blend: str | None = None
    slab: float | None = None
    send: str | None = None
    source_instances: int | None = None

    @property
    def frames(self) -> int:
        """Number of frames (views) the job renders."""
        return len(self.views)

    @property
    def animated(self) -> bool:
        """True when the output is one ``.gif``/``.mp4`` of all frames."""
        return self.output is not None and Path(self.output).suffix.lower() in ANIMATION_SUFFIXES

    @property
    def dicom(self) -> bool:
        """True when the job makes Secondary Capture instances (a ``.dcm`` output or ``send``)."""
        return self.send is not None or (self.output is not None and Path(self.output).suffix.lower() in DICOM_SUFFIXES)

    @property
    def remote(self) -> bool:
        """True when the input is a DICOMweb series URL (retrieved by the worker)."""
        from volrend_app.dicomweb import parse_series_url

        return parse_series_url(self.input) is not None

    def output_paths(self, out_dir) -> list:
        """The files the job writes, as absolute Paths: one per frame, or one animation."""
        base = Path(out_dir)
        if self.output is None:
            return []
        if self.animated:
            names = [_fill(self.output, self.name, 0, *self.views[0])]
        else:
            names = [_fill(self.output, self.name, i, az, el) for i, (az, el) in enumerate(self.views)]
        return [Path(os.path.abspath(base / n)) for n in names]

    def spec(self) -> dict:
        """Everything that determines the job's pictures (all fields but ``name`` and ``where``)."""
        d = asdict(self)
        del d["name"], d["where"]
        return d


def _fill(pattern, name, frame, azimuth, elevation) -> str:
    return pattern.format(name=name, frame=frame, azimuth=azimuth, elevation=elevation)


def _check_output(pattern, frames) -> None:
    fields = ", ".join("{" + f + "}" for f in OUTPUT_FIELDS)
    try:
        used = {f for _, f, _, _ in string.Formatter().parse(pattern) if f is not None}
    except ValueError as exc:
        raise ValueError(f"output pattern {pattern!r} is not valid ({exc}); fields: {fields}") from None
    bad = sorted(f for f in used if f.split(".")[0].split("[")[0] not in OUTPUT_FIELDS)
    if bad:
        raise ValueError(f"output pattern {pattern!r} has unknown field {{{bad[0]}}}; valid: {fields}")
    try:
        _fill(pattern, "x", 0, 0.0, 0.0)
    except (ValueError, KeyError, IndexError, AttributeError, TypeError) as exc:
        raise ValueError(f"output pattern {pattern!r} is not valid ({exc}); fields: {fields}") from None
    suffix = Path(pattern).suffix.lower()
    if suffix in ANIMATION_SUFFIXES:
        if frames < 2:
            raise ValueError(f"output {pattern!r}: a {suffix} animation needs at least 2 frames")
        return
    if suffix not in IMAGE_SUFFIXES + DICOM_SUFFIXES:
        raise ValueError(f"output {pattern!r} must end in one of "
                         f"{', '.join(IMAGE_SUFFIXES + DICOM_SUFFIXES + ANIMATION_SUFFIXES)}")
    if frames > 1 and "frame" not in used:
        raise ValueError(f"output {pattern!r} names one file for {frames} frames; put {{frame}} in it "
                         f"(e.g. {{name}}_{{frame:03d}}.png) or write a .gif/.mp4")


def _default_name(input_text: str) -> str:
    p = Path(input_text.rstrip("/\\"))
    name = p.name
    for suffix in (".gz", ".bz2", ".xz"):
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
    return Path(name).stem or name or "job"


def build_job(raw: dict, defaults: dict, where: str, base_dir: Path, default_output: str | None = DEFAULT_OUTPUT) -> Job:
    """Validate one job's keys (over ``defaults``) and resolve its paths.

    Parameters
    ----------
    raw : dict
        The job's own keys (TOML/JSON values or CSV strings; empty strings are unset).
    defaults : dict
        Keys applying to every job (already validated values or raw ones).
    where : str
        Place of the job in its file, for error messages.
    base_dir : Path
        Folder that relative ``input`` and ``preset_file`` paths are relative to.
    default_output : str or None
        The output pattern of a job that names none; None: such a job writes nothing
        locally and must ``send`` its views.

    Returns
    -------
    Job

    Raises
    ------
    ValueError
        The first problem found, as a reason without the place.
    """
    values = {}
    for layer, source in (("defaults", defaults), ("job", raw)):
        given = {k: v for k, v in source.items()
                 if not (v is None or (isinstance(v, str) and v.strip() == ""))}
        for key in given:
            if key not in FIELDS:
                raise ValueError(f"unknown key {key!r}; valid: {', '.join(FIELDS)}")
        for a, b, what in (("preset", "preset_file", "preset (a registered name) or preset_file"),
                           ("frames", "views", "frames (a turntable) or views (explicit angles)")):
            if a in given and b in given:
                raise ValueError(f"give {what}, not both" + (" (in the defaults)" if layer == "defaults" else ""))
            for x, y in ((a, b), (b, a)):
                if x in given:
                    values.pop(y, None)  # a job's choice replaces the defaults' alternative
        for key, value in given.items():
            values[key] = FIELDS[key](value)
    if "input" not in values:
        raise ValueError("no input: every job needs input = a volume file or DICOM folder")
    from volrend_app.dicomweb import parse_series_url

    remote = parse_series_url(values["input"]) is not None
    if remote:
        inp = values["input"].rstrip("/")
    else:
        inp = Path(values["input"]).expanduser()
        inp = Path(os.path.abspath(inp if inp.is_absolute() else base_dir / inp))
        if not inp.exists():
            raise ValueError(f"input {values['input']!r} does not exist ({inp})")
    preset, preset_file = values.get("preset", DEFAULT_PRESET), None
    if "preset_file" in values:
        pf = Path(values["preset_file"]).expanduser()
        pf = Path(os.path.abspath(pf if pf.is_absolute() else base_dir / pf))
        load_preset_file(pf)  # raises with the reason
        preset, preset_file = None, str(pf)
    else:
        from volrend.registry import get_preset

        try:
            get_preset(preset)
        except VolrendError as exc:
            raise ValueError(str(exc)) from None
    az0, el = values.get("azimuth", 0.0), values.get("elevation", 0.0)
    if "views" in values:
        views = values["views"]
    else:
        n = values.get("frames", 1)
        views = tuple((az0 + 360.0 * i / n, el) for i in range(n))
    output = values.get("output", default_output)
    if output is None and "send" not in values:
        raise ValueError("nothing to write: give send (a DICOMweb URL to store the views at) or output (a pattern)")
    if output is not None:
        _check_output(output, len(views))
        if Path(output).suffix.lower() == ".mp4":
            from volrend.output import check_video_size

            try:
                check_video_size(output, *values.get("size", (512, 512)))
            except VolrendError as exc:
                raise ValueError(str(exc)) from None
        if "send" in values and Path(output).suffix.lower() in ANIMATION_SUFFIXES:
            raise ValueError(f"send stores DICOM views, one instance per view; output {output!r} is an animation "
                             "(write .dcm or stills)")
    if remote:
        bad = sorted(k for k in READER_OPTIONS if k in values and k != "strict")
        if "reader" in values or bad:
            raise ValueError(f"a DICOMweb series URL is read by the DICOMweb retrieval, which takes only strict, "
                             f"not {', '.join((['reader'] if 'reader' in values else []) + bad)}")
    else:
        from volrend.registry import find_reader

        try:
            spec = find_reader(inp, values.get("reader"))  # by name, file pattern or content: no volume is read
        except VolrendError as exc:
            raise ValueError(str(exc)) from None
        bad = sorted(k for k in READER_OPTIONS if k in values and k not in spec.options)
        if bad:
            raise ValueError(f"reader {spec.name!r} does not take {', '.join(bad)}; it takes: "
                             f"{', '.join(spec.options) or 'none'}")
    return Job(
        name=values.get("name") or (parse_series_url(inp)[2] if remote else _default_name(values["input"])),
        where=where, input=str(inp),
        reader=values.get("reader"), reader_options={k: values[k] for k in READER_OPTIONS if k in values},
        preset=preset, preset_file=preset_file, level=values.get("level"), width=values.get("width"),
        views=views, zoom=values.get("zoom", 1.0), perspective=values.get("perspective", False),
        view_angle=values.get("view_angle", 30.0), size=values.get("size", (512, 512)),
        step=values.get("step", 1.0), epsilon=values.get("epsilon", 0.05), method=values.get("method", "pyramid"),
        background=values.get("background", (0.0, 0.0, 0.0)), output=output, fps=values.get("fps", 12.0),
        blend=values.get("blend"), slab=values.get("slab"), send=values.get("send"))


# --------------------------------------------------------------------------- preset files
def load_preset_file(path):
    """Read a preset file (volrend TOML/JSON, 3D Slicer ``.vp``, ParaView JSON) into a
    :class:`volrend.registry.Preset`, as ``--preset-file`` does
    (:func:`volrend.preset_files.load_preset_file`).

    Raises
    ------
    ValueError
        The file is missing, unparsable, or a key or value is invalid (the reason names it).
    """
    from volrend.preset_files import load_preset_file as load

    return load(path)


def resolve_preset(job: Job):
    """The job's Preset: the registered one, or read from its preset file."""
    if job.preset_file is not None:
        return load_preset_file(job.preset_file)
    from volrend.registry import get_preset

    return get_preset(job.preset)


# --------------------------------------------------------------------------- job files
def _toml_job_lines(text: str) -> list:
    """Line numbers (1-based) of each ``[[job]]`` header, in order."""
    return [n for n, line in enumerate(text.splitlines(), 1) if re.match(r"\s*\[\[\s*job\s*\]\]", line)]


def load_jobs(path, defaults=None) -> list:
    """Read and validate every job of a TOML, JSON or CSV jobs file.

    Parameters
    ----------
    path : str or Path
        The jobs file; relative inputs are relative to its folder.
    defaults : dict, optional
        Keys applying to every job below the file's own defaults (from the command line).

    Returns
    -------
    list of Job

    Raises
    ------
    JobFileError
        Listing every bad job (place and reason), or the file itself when it cannot be read.
    """
    path = Path(path)
    defaults = dict(defaults or {})
    if not path.is_file():
        raise JobFileError([(str(path), "jobs file not found")])
    suffix = path.suffix.lower()
    base = path.parent.absolute()
    entries = []  # (where, raw dict)
    file_defaults = {}
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise JobFileError([(str(path), f"cannot read: {exc}")]) from None
    if suffix == ".toml":
        import tomllib

        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise JobFileError([(str(path), f"not valid TOML: {exc}")]) from None
        unknown = sorted(set(doc) - {"defaults", "job"})
        if unknown:
            raise JobFileError([(str(path), f"unknown top-level key {unknown[0]!r}; use [defaults] and [[job]] tables")])
        file_defaults = doc.get("defaults", {})
        jobs = doc.get("job", [])
        if not isinstance(jobs, list) or not all(isinstance(j, dict) for j in jobs):
            raise JobFileError([(str(path), "job must be an array of tables: [[job]]")])
        lines = _toml_job_lines(text)
        for i, job in enumerate(jobs):
            line = f":{lines[i]}" if i < len(lines) else ""
            entries.append((f"{path}{line}: job[{i}]", job))
    elif suffix == ".json":
        try:
            doc = json.loads(text)
        except ValueError as exc:
            raise JobFileError([(str(path), f"not valid JSON: {exc}")]) from None
        if isinstance(doc, dict):
            unknown = sorted(set(doc) - {"defaults", "jobs"})
            if unknown:
                raise JobFileError([(str(path), f"unknown top-level key {unknown[0]!r}; use \"defaults\" and \"jobs\"")])
            file_defaults, jobs = doc.get("defaults", {}), doc.get("jobs", [])
        else:
            jobs = doc
        if not isinstance(jobs, list):
            raise JobFileError([(str(path), "jobs must be a list of objects")])
        for i, job in enumerate(jobs):
            entries.append((f"{path}: jobs[{i}]", job))
    elif suffix == ".csv":
        rows = csv.reader(text.splitlines())
        try:
            header = [h.strip() for h in next(rows)]
        except StopIteration:
            raise JobFileError([(str(path), "empty CSV file: the first line must name the columns")]) from None
        bad = [h for h in header if h not in FIELDS]
        if bad:
            raise JobFileError([(f"{path}:1", f"unknown column {bad[0]!r}; valid: {', '.join(FIELDS)}")])
        for row in rows:
            if not any(c.strip() for c in row):
                continue
            where = f"{path}:{rows.line_num}"
            if len(row) != len(header):
                entries.append((where, ValueError(f"{len(row)} cells for {len(header)} columns")))
            else:
                entries.append((where, dict(zip(header, row))))
    else:
        raise JobFileError([(str(path), f"jobs file must be .toml, .json or .csv, not {suffix or 'no suffix'!r}")])
    if not isinstance(file_defaults, dict):
        raise JobFileError([(str(path), "defaults must be a table")])
    if not entries:
        raise JobFileError([(str(path), "no jobs in the file")])
    try:
        merged_defaults = _merge_defaults(defaults, file_defaults)
    except ValueError as exc:
        raise JobFileError([(f"{path}: defaults", str(exc))]) from None
    return _build_all(entries, merged_defaults, base)


def _merge_defaults(cli: dict, file_defaults: dict) -> dict:
    for key in file_defaults:
        if key not in FIELDS:
            raise ValueError(f"unknown key {key!r}; valid: {', '.join(FIELDS)}")
    return {**cli, **file_defaults}


def _build_all(entries, defaults, base, default_output=DEFAULT_OUTPUT) -> list:
    jobs, problems = [], []
    for where, raw in entries:
        if isinstance(raw, Exception):
            problems.append((where, str(raw)))
            continue
        if not isinstance(raw, dict):
            problems.append((where, f"a job must be a table/object of keys, got {type(raw).__name__}"))
            continue
        try:
            jobs.append(build_job(raw, defaults, where, base, default_output))
        except ValueError as exc:
            label = raw.get("name") or raw.get("input")
            problems.append((where + (f" ({label})" if isinstance(label, str) and label else ""), str(exc)))
    problems.extend(_clashes(jobs))
    if problems:
        raise JobFileError(problems)
    return jobs


def _clashes(jobs) -> list:
    """Jobs sharing a name or an output file."""
    problems, names, outputs = [], {}, {}
    for job in jobs:
        if job.name in names:
            problems.append((job.where, f"name {job.name!r} is also the name of the job at {names[job.name]}; "
                                        "names must be unique (set name = ...)"))
        else:
            names[job.name] = job.where
        for p in job.output_paths("."):
            if p in outputs and outputs[p] != job.where:
                problems.append((job.where, f"output {p} is also written by the job at {outputs[p]}"))
                break
            outputs[p] = job.where
    return problems


# --------------------------------------------------------------------------- DICOM trees and globs
def scan_dicom_tree(folder) -> list:
    """Every DICOM series under ``folder``, from file headers (no pixel data read).

    Parameters
    ----------
    folder : str or Path

    Returns
    -------
    list of dict
        One per series, sorted by folder: ``folder`` (the deepest folder holding all its
        files, a Path), ``series`` (Series Instance UID), ``number`` (Series Number or
        None), ``description``, ``files`` (count), ``shared`` (True when other series
        share that folder).
    """
    import pydicom
    from pydicom.errors import InvalidDicomError

    tags = ["SeriesInstanceUID", "SeriesNumber", "SeriesDescription", "Modality"]
    found = {}
    for root, dirs, files in os.walk(folder):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for name in sorted(files):
            if name.startswith(".") or name.upper() == "DICOMDIR":
                continue
            p = Path(root) / name
            try:
                ds = pydicom.dcmread(p, stop_before_pixels=True, specific_tags=tags)
            except (InvalidDicomError, OSError, ValueError, EOFError, TypeError, AttributeError):
                continue
            uid = str(getattr(ds, "SeriesInstanceUID", "") or "")
            if not uid:
                continue
            number = getattr(ds, "SeriesNumber", None)
            try:
                number = int(number) if number not in (None, "") else None
            except (TypeError, ValueError):
                number = None
            entry = found.setdefault(uid, {"dirs": set(), "files": 0, "number": number,
                                           "description": str(getattr(ds, "SeriesDescription", "") or "")})
            entry["dirs"].add(Path(root))
            entry["files"] += 1
    series = []
    for uid, e in found.items():
        common = Path(os.path.commonpath([str(d) for d in e["dirs"]]))
        series.append({"folder": common, "series": uid, "number": e["number"], "description": e["description"],
                       "files": e["files"]})
    for s in series:
        s["shared"] = sum(1 for t in series if t["folder"] == s["folder"] or
                          Path(t["folder"]).is_relative_to(s["folder"])) > 1
    return sorted(series, key=lambda s: (str(s["folder"]), s["number"] if s["number"] is not None else -1, s["series"]))


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "series"


def jobs_from_tree(sources, defaults=None) -> list:
    """One job per DICOM series (and per other volume file) found in folders or globs.

    Parameters
    ----------
    sources : sequence of str
        Folders (walked recursively) and glob patterns (``**`` recurses); a folder a
        pattern matches is walked too, and a matched file that is not DICOM becomes one
        job of its own (any format a reader plugin takes).
    defaults : dict, optional
        The render keys (from the command line) given to every job.

    Returns
    -------
    list of Job
        Named after the series' folder relative to the common root (``patient1_ct``),
        with ``_s<series number>`` added where several series share a folder.

    Raises
    ------
    JobFileError
        Nothing found, or a job is invalid.
    """
    defaults = dict(defaults or {})
    folders, files = [], []
    for src in sources:
        matches = [Path(src)] if Path(src).exists() else [Path(m) for m in sorted(globmod.glob(src, recursive=True))]
        if not matches:
            raise JobFileError([(src, "no file or folder matches")])
        for m in matches:
            (folders if m.is_dir() else files).append(m.absolute())
    entries = []
    series = []
    seen = set()
    for folder in folders:
        for s in scan_dicom_tree(folder):
            if s["series"] not in seen:
                seen.add(s["series"])
                series.append(s)
    volume_files = []
    for f in files:
        if _is_dicom(f):
            if f.parent not in folders:
                folders.append(f.parent)
                for s in scan_dicom_tree(f.parent):
                    if s["series"] not in seen:
                        seen.add(s["series"])
                        series.append(s)
        else:
            volume_files.append(f)
    if not series and not volume_files:
        raise JobFileError([(", ".join(map(str, sources)), "no DICOM series or volume files found")])
    roots = [s["folder"] for s in series] + [f.parent for f in volume_files]
    root = Path(os.path.commonpath([str(r) for r in roots])) if roots else Path(".")
    for s in series:
        rel = s["folder"].relative_to(root) if s["folder"] != root else Path(s["folder"].name)
        name = _safe("_".join(rel.parts) or s["folder"].name)
        if s["shared"]:
            name += f"_s{s['number']}" if s["number"] is not None else "_" + hashlib.sha1(s["series"].encode()).hexdigest()[:8]
        raw = {"name": name, "input": str(s["folder"]), "series": s["series"]}
        entries.append((f"{s['folder']} series {s['number'] if s['number'] is not None else s['series']}", raw))
    for f in volume_files:
        rel = f.relative_to(root)
        name = _safe("_".join(rel.parent.parts + (_default_name(f.name),)))
        entries.append((str(f), {"name": name, "input": str(f)}))
    return _build_all(entries, defaults, Path.cwd())


def _is_dicom(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            head = fh.read(132)
    except OSError:
        return False
    if head[128:132] == b"DICM":
        return True
    return path.suffix.lower() in (".dcm", ".dicom", ".ima")


# --------------------------------------------------------------------------- a QIDO-RS query
def jobs_from_query(records, defaults=None, send_back: bool = False) -> list:
    """One job per series a QIDO-RS query found (:func:`volrend_app.dicomweb.find_series`).

    Parameters
    ----------
    records : sequence of volrend_app.dicomweb.SeriesRecord
        The series to render; each job's input is the record's series URL, which the
        worker retrieves (WADO-RS).
    defaults : dict, optional
        The render keys (from the command line) given to every job; ``send`` stores the
        views at that DICOMweb URL, ``output`` keeps them locally too.  Without
        ``output`` a job writes nothing locally.
    send_back : bool
        Store each job's views at the archive its series came from.

    Returns
    -------
    list of Job
        Named after the Series Instance UID (stable across runs: the manifest's key),
        with the instance count the query reported in ``source_instances``.

    Raises
    ------
    JobFileError
        A job is invalid (the reasons, per series).
    """
    import dataclasses

    defaults = dict(defaults or {})
    entries = []
    for r in records:
        raw = {"name": r.series_uid, "input": r.url}
        if send_back:
            raw["send"] = r.base
        number = f" series #{r.series_number}" if r.series_number else ""
        entries.append((f"{r.base} study {r.study_uid}{number}", raw))  # the series UID: the name, added to errors
    jobs = _build_all(entries, defaults, Path.cwd(), default_output=None)
    counts = {r.series_uid: r.instances for r in records}
    return [dataclasses.replace(job, source_instances=counts.get(job.name)) for job in jobs]
