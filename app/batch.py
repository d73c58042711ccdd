"""``volrend batch JOBS``: render thousands of jobs on Dask, resumably.

JOBS is a TOML, JSON or CSV jobs file (see :mod:`volrend_app.batch_jobs`), or folders
and ``--glob`` patterns of DICOM series (one job per series), or a QIDO-RS query of a
DICOMweb archive (``--dicomweb URL --modality CT --date ...``: one job per series found,
retrieved with WADO-RS by the worker that renders it).  A job's views can be stored with
STOW-RS (``--send URL``, or ``--send-back`` to the archive of the query) as Secondary
Capture instances in a new series of the source study.  Every job is validated
before anything runs.  Without ``--scheduler`` a ``LocalCluster`` of worker processes
sized to the machine runs the jobs (workers x numba threads = the cores); with
``--scheduler ADDRESS`` they go to an existing Dask cluster.

A task is one job's input and a range of its frames: the worker loads the volume once
(and keeps it, with the renderer's cached stages, for the next task on the same
input) and renders the frames, writing each output atomically.  The numba kernels are
compiled once per machine, by one worker, before the jobs fan out.  The manifest in
the output folder (:mod:`volrend_app.batch_manifest`) makes a rerun skip finished
jobs; a failing job is recorded and the others go on; Dask reruns the tasks of a
worker that dies; Ctrl-C stops the batch and leaves no partial file.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import sys
import time
import warnings
from pathlib import Path

from volrend.errors import VolrendError

from .batch_jobs import JobFileError, jobs_from_query, jobs_from_tree, load_jobs, resolve_preset
from .batch_manifest import MANIFEST_NAME, Manifest, file_sha256, param_hash, write_results

WORKER_MEMORY_BYTES = 4 << 30  # what one worker may hold: a large CT, its gradients and opacities
JOB_FILE_SUFFIXES = (".toml", ".json", ".csv")
QUERY_OPTIONS = ("modality", "date", "patient_id", "patient_name", "study", "series_description", "limit")
"""The ``volrend batch`` options of a QIDO-RS query (as ``volrend pacs find``'s)."""


class BatchError(VolrendError):
    """A ``volrend batch`` option is invalid or the cluster cannot be reached."""


# --------------------------------------------------------------------------- command line
def _cli_defaults(args) -> dict:
    out = {}
    for key in ("preset", "preset_file", "level", "width", "frames", "views", "elevation", "size", "output", "step",
                "epsilon", "method", "fps", "blend", "slab", "send"):
        v = getattr(args, key, None)
        if v is not None:
            out[key] = str(Path(v).absolute()) if key == "preset_file" else v
    return out


def wants_query(args) -> bool:
    """True when the command line asks for a DICOMweb query as the job source."""
    return bool(getattr(args, "dicomweb", None) or any(getattr(args, k, None) for k in QUERY_OPTIONS))


def jobs_from_pacs(args, defaults: dict, say=None) -> list:
    """The jobs of a QIDO-RS query: one per series found, minus volrend's own rendered views.

    Everything that can be checked before work starts is: the query's values, the
    archive answers it, the ``--send`` archive answers, and at least one series matches.

    Raises
    ------
    BatchError, PacsError
        One line each: a missing URL or send target, a bad value, an unreachable server
        or an HTTP error, no matching series.
    """
    from .dicomweb import ENV_URL, check_reachable, check_url, find_series

    url = getattr(args, "dicomweb", None) or os.environ.get(ENV_URL)
    if not url:
        given = [f"--{k.replace('_', '-')}" for k in QUERY_OPTIONS if getattr(args, k, None)]
        raise BatchError(f"the query ({', '.join(given)}) needs --dicomweb URL (or ${ENV_URL})")
    base = check_url(url, "--dicomweb")
    if args.send and args.send_back:
        raise BatchError("give --send URL or --send-back (to the archive of the query), not both")
    if not (args.send or args.send_back or args.output):
        raise BatchError("a DICOMweb batch needs --send URL or --send-back to store the views, "
                         "or --output PATTERN to keep them here")
    records = find_series(base, modality=args.modality, date=args.date, patient_id=args.patient_id,
                          patient_name=args.patient_name, study=args.study, limit=args.limit,
                          series_description=args.series_description)
    if args.send and check_url(args.send, "--send") != base:
        check_reachable(args.send, "--send")
    from .dicom_output import MANUFACTURER

    own = [r for r in records if r.manufacturer == MANUFACTURER]  # volrend's own views (Secondary Capture)
    records = [r for r in records if r.manufacturer != MANUFACTURER]
    if not records:
        query = ", ".join(f"--{k.replace('_', '-')} {getattr(args, k)}" for k in QUERY_OPTIONS
                          if getattr(args, k, None)) or "no filters"
        left = f" ({len(own)} series of volrend's own views left out)" if own else ""
        raise BatchError(f"{base}: no series match the query ({query}){left}")
    if say is not None:
        studies = len({r.study_uid for r in records})
        say(f"volrend batch: {len(records)} series in {studies} stud{'y' if studies == 1 else 'ies'} found at {base}"
            + (f"; {len(own)} series of volrend's own views left out" if own else ""))
    return jobs_from_query(records, defaults, send_back=bool(args.send_back))


def collect_jobs(args, say=None) -> list:
    """The validated jobs named on the command line (a jobs file, folders and globs, or a query)."""
    defaults = _cli_defaults(args)
    if wants_query(args):
        if args.jobs or args.glob:
            raise BatchError("give either JOBS/--glob or a DICOMweb query (--dicomweb URL --modality ...), not both")
        return jobs_from_pacs(args, defaults, say)
    if getattr(args, "send_back", False):
        raise BatchError("--send-back stores the views in the archive they came from: it needs a DICOMweb query "
                         "(--dicomweb URL ...); give --send URL for other inputs")
    files = [j for j in args.jobs if Path(j).suffix.lower() in JOB_FILE_SUFFIXES and not Path(j).is_dir()]
    trees = [j for j in args.jobs if j not in files]
    if not args.jobs and not args.glob:
        raise BatchError("batch needs JOBS: a jobs file (.toml, .json, .csv), DICOM folders, or --glob PATTERN")
    if files and (trees or args.glob):
        raise BatchError("give either a jobs file or folders/--glob patterns, not both")
    if len(files) > 1:
        raise BatchError(f"give one jobs file, got {len(files)}: {', '.join(files)}")
    for t in trees:
        if not Path(t).exists():
            raise BatchError(f"{t}: no such jobs file or folder")
    if files:
        return load_jobs(files[0], defaults)
    return jobs_from_tree(trees + list(args.glob), defaults)


# --------------------------------------------------------------------------- the worker side
_LOADED = {}  # one entry: (input, reader, options) -> (Volume, Renderer, warnings)


def _set_threads(threads) -> int:
    """Give this thread's numba kernels ``threads`` threads (a number, or worker address -> number)."""
    import numba

    if isinstance(threads, dict):
        try:
            from distributed import get_worker

            threads = threads.get(get_worker().address)
        except ValueError:  # not on a worker
            threads = None
    n = int(threads) if threads else numba.config.NUMBA_NUM_THREADS
    n = max(1, min(n, numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n


def _load(job):
    from volrend.registry import load_volume
    from volrend import Renderer

    key = (job.input, job.reader, tuple(sorted((k, str(v)) for k, v in job.reader_options.items())))
    if key not in _LOADED:
        _LOADED.clear()  # one volume per worker at a time
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            if job.remote:  # WADO-RS, here on the worker: the client only ran the query
                from .dicomweb import load_url

                volume = load_url(job.input, strict=bool(job.reader_options.get("strict", False)))
            else:
                volume, _ = load_volume(job.input, reader=job.reader, **job.reader_options)
        _LOADED[key] = (volume, Renderer(volume), [str(w.message) for w in caught])
    return _LOADED[key]


def render_task(job, frames, out_dir, threads=None, series_uid=None) -> dict:
    """Render frames ``frames`` of ``job``, write them and send them (runs on a Dask worker).

    Parameters
    ----------
    job : volrend_app.batch_jobs.Job
    frames : sequence of int
        Indices into ``job.views``; an animated job gets all of them.
    out_dir : str
        The batch's output folder (absolute).
    threads : int or dict, optional
        numba threads for this task, or a map worker address -> threads.
    series_uid : str, optional
        Series Instance UID of the job's Secondary Capture views (a ``.dcm`` output or
        ``job.send``); every task of the job passes the same one.  Default: a new UID.

    Returns
    -------
    dict
        ``status`` (``done`` or ``failed``), ``error``, ``frames``, ``samples``,
        ``rays``, ``render_s`` (seconds rendering), ``load_s`` (seconds reading the
        input, 0 when the worker had it), ``start``/``end`` (epoch seconds),
        ``outputs`` (``path``, ``size``, ``sha256`` of each file written),
        ``sent`` (``series``, ``instances``, ``url``; empty when nothing was sent),
        ``warnings`` (reader warnings), ``worker`` (address or ``local``), ``threads``.
    """
    from volrend.camera import orbit_camera
    from volrend.output import write_animation, write_image
    from volrend.scene import Sampling, Scene

    start = time.time()
    result = {"status": "failed", "error": "", "frames": 0, "samples": 0, "rays": 0, "render_s": 0.0,
              "load_s": 0.0, "start": start, "end": start, "outputs": [], "sent": {}, "warnings": [],
              "worker": _worker_name(), "frame_indices": list(frames)}
    try:
        result["threads"] = _set_threads(threads)
        t = time.perf_counter()
        had = bool(_LOADED) and next(iter(_LOADED))[0] == job.input
        volume, renderer, reader_warnings = _load(job)
        result["load_s"] = 0.0 if had else time.perf_counter() - t
        from volrend_app.inputs import check_samples_per_ray

        check_samples_per_ray(volume, job.step, option="step")  # a step of 1e-9 fails the job, not the worker
        result["warnings"] = reader_warnings
        preset = resolve_preset(job)
        classification = preset.classification_for(job.level, job.width)
        sampling = Sampling(step=job.step, epsilon=job.epsilon, method=job.method)
        paths = job.output_paths(out_dir)
        images, cameras = [], []
        dicom_files = job.output is not None and not job.animated and Path(job.output).suffix.lower() == ".dcm"
        for i in frames:
            azimuth, elevation = job.views[i]
            camera = orbit_camera(volume, azimuth=azimuth, elevation=elevation, zoom=job.zoom,
                                  perspective=job.perspective, view_angle=job.view_angle)
            scene = Scene(classification, camera, shading=preset.shading, image_size=job.size, sampling=sampling,
                          background=job.background, blend=job.blend or preset.blend, slab=job.slab)
            t = time.perf_counter()
            img = renderer.render(scene)
            result["render_s"] += time.perf_counter() - t
            result["samples"] += int(img.stats["samples"])
            result["rays"] += int(img.stats["rays"])
            result["frames"] += 1
            pixels = img.to_uint8()
            if job.animated or job.dicom:
                images.append(pixels)
                cameras.append(camera)
            if not (job.animated or dicom_files or job.output is None):  # a still image per frame
                paths[i].parent.mkdir(parents=True, exist_ok=True)
                write_image(paths[i], pixels)
                result["outputs"].append(_output_record(paths[i]))
        if job.animated:
            paths[0].parent.mkdir(parents=True, exist_ok=True)
            write_animation(paths[0], images, fps=job.fps)
            result["outputs"].append(_output_record(paths[0]))
        if job.dicom:
            _dicom_views(job, list(frames), images, cameras, volume, preset, classification, series_uid,
                         [paths[i] for i in frames] if dicom_files else None, result)
        result["status"] = "done"
    except VolrendError as exc:
        result["error"] = str(exc)
    except Exception as exc:  # a failing input fails its job only; the error is recorded
        result["error"] = f"{type(exc).__name__}: {exc}"
    result["end"] = time.time()
    return result


def _dicom_views(job, frames, pixels, cameras, volume, preset, classification, series_uid, paths, result) -> None:
    """Make the frames Secondary Capture instances of one series; write them to ``paths``
    (when given) and store them at ``job.send`` (when set), recording both in ``result``.

    SOP Instance UIDs derive from the series UID and the view index, so a task that Dask
    runs again (a worker died after the send) stores the same instances, not a copy.
    """
    from pydicom.uid import generate_uid

    from .dicom_output import RenderedView, secondary_captures, write_secondary_captures

    series_uid = series_uid or generate_uid()
    source = volume.source
    if source is None:  # not DICOM: a new study without patient data, the same for every task of the job
        source = {"StudyInstanceUID": generate_uid(entropy_srcs=[series_uid, "study"])}
        result["warnings"].append(f"{job.input} is not DICOM: the views go into a new study without patient data")
    blend = job.blend or preset.blend or "composite"
    window = tuple(float(v) for v in classification.window)
    views = [RenderedView(preset.name, window, blend, float(job.views[i][0]), float(job.views[i][1]), camera,
                          volume.units) for i, camera in zip(frames, cameras)]
    datasets = secondary_captures(pixels, views, source, series_uid=series_uid, first_instance=frames[0] + 1,
                                  total=job.frames, instance_uids=[generate_uid(entropy_srcs=[series_uid, str(i)])
                                                                   for i in frames])
    for path, ds in zip(paths or [], datasets):
        path.parent.mkdir(parents=True, exist_ok=True)
        write_secondary_captures(path, [ds])
        result["outputs"].append(_output_record(path))
    if job.send:
        from .dicomweb import store

        store(job.send, datasets)
        result["sent"] = {"series": series_uid, "instances": len(datasets), "url": job.send}


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return "local"


def _output_record(path: Path) -> dict:
    return {"path": str(path), "size": path.stat().st_size, "sha256": file_sha256(path)}


def warm_specs(jobs) -> list:
    """One entry per distinct way of rendering among ``jobs`` (what the kernels specialise on)."""
    seen, out = set(), []
    for job in jobs:
        key = (job.preset, job.preset_file, job.level, job.width, job.step, job.epsilon, job.method,
               job.perspective, job.blend)
        if key not in seen:
            seen.add(key)
            out.append(job)
    return out


def warm_task(jobs, threads=None) -> dict:
    """Render one tiny frame per job spec on a small synthetic volume, so numba compiles
    (and caches on this machine's disk) the kernels the real jobs will use.

    Parameters
    ----------
    jobs : list of Job
        One per distinct render spec (see :func:`warm_specs`).
    threads : int or dict, optional

    Returns
    -------
    dict
        ``seconds`` spent, ``specs`` warmed, ``worker``.
    """
    import numpy as np

    from volrend.camera import orbit_camera
    from volrend import Renderer
    from volrend.scene import Sampling, Scene
    from volrend.volume import Volume

    t = time.perf_counter()
    _set_threads(threads)
    for job in jobs:
        preset = resolve_preset(job)
        classification = preset.classification_for(job.level, job.width)
        level, width = classification.window  # a ramp across the window meets every tissue the preset has
        lo, hi = level - width, level + width
        n = 12
        zz, yy, xx = np.meshgrid(*[np.linspace(-1.0, 1.0, n)] * 3, indexing="ij")
        ramp = np.clip(1.0 - np.sqrt(xx ** 2 + yy ** 2 + zz ** 2), 0.0, 1.0)
        volume = Volume((lo + (hi - lo) * ramp).astype(np.float32), spacing=(1.0, 1.0, 1.0))
        camera = orbit_camera(volume, azimuth=30.0, elevation=10.0, perspective=job.perspective)
        Renderer(volume).render(Scene(classification, camera, shading=preset.shading, image_size=(8, 8),
                                      sampling=Sampling(step=job.step, epsilon=job.epsilon, method=job.method),
                                      blend=job.blend or preset.blend))
    return {"seconds": time.perf_counter() - t, "specs": len(jobs), "worker": _worker_name()}


# --------------------------------------------------------------------------- planning
def plan_tasks(jobs, workers: int, frames_per_task: int | None = None) -> list:
    """Split jobs into tasks: ``(job, frame indices)``.

    Whole jobs while there are at least twice as many jobs as workers (a worker then
    loads each volume once); otherwise still-image jobs are split into frame ranges so
    every worker has work.  Animations are never split (one file of all frames), nor
    jobs that send their views (one STOW-RS request stores the whole series).
    """
    if frames_per_task is None:
        if len(jobs) >= 2 * workers:
            frames_per_task = max(job.frames for job in jobs) if jobs else 1
        else:
            total = sum(job.frames for job in jobs)
            frames_per_task = max(1, math.ceil(total / (2 * workers)))
    tasks = []
    for job in jobs:
        if job.animated or job.send:
            tasks.append((job, list(range(job.frames))))
            continue
        for a in range(0, job.frames, frames_per_task):
            tasks.append((job, list(range(a, min(job.frames, a + frames_per_task)))))
    return tasks


def local_cluster_size(cores: int | None = None, memory: int | None = None, tasks: int | None = None,
                       workers: int | None = None, threads: int | None = None,
                       per_worker: int = WORKER_MEMORY_BYTES) -> tuple:
    """``(workers, numba threads per worker)`` for a local cluster: workers x threads <= cores.

    Parameters
    ----------
    cores : int, optional
        CPU cores this process may use (default: its affinity mask).
    memory : int, optional
        Bytes of memory (default: the machine's total); one worker per ``per_worker`` bytes at most.
    tasks : int, optional
        No more workers than tasks.
    workers, threads : int, optional
        Requested values (``--workers``, ``--threads-per-worker``).
    """
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if memory is None:
        import psutil

        memory = psutil.virtual_memory().total
    if workers is None:
        workers = max(1, min(cores if threads is None else max(1, cores // threads),
                             max(1, int(memory // per_worker)), tasks or cores))
    if threads is None:
        threads = max(1, cores // workers)
    return workers, threads


def threads_by_worker(info: dict, cpus: dict, requested: int | None = None) -> dict:
    """numba threads for each worker of a cluster: its machine's cores / the Dask threads on that machine.

    Parameters
    ----------
    info : dict
        ``Client.scheduler_info()``.
    cpus : dict
        Worker address -> cores it may use (``Client.run`` of a core count).
    requested : int, optional
        ``--threads-per-worker``: the same number for every worker.
    """
    workers = info.get("workers", {})
    per_host = {}
    for addr, w in workers.items():
        per_host[w.get("host")] = per_host.get(w.get("host"), 0) + int(w.get("nthreads", 1))
    out = {}
    for addr, w in workers.items():
        if requested:
            out[addr] = requested
        else:
            out[addr] = max(1, int(cpus.get(addr, 1)) // max(1, per_host[w.get("host")]))
    return out


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


# --------------------------------------------------------------------------- the run
def _temp_pattern(path: Path):
    # volrend.output.atomic_path writes to mkstemp(prefix=".<stem>.", suffix=<suffix>) beside the output
    return re.compile(rf"^\.{re.escape(path.stem)}\.[A-Za-z0-9_]+{re.escape(path.suffix)}$")


def remove_temp_files(paths) -> list:
    """Delete the temporary files that interrupted atomic writes of ``paths`` left behind."""
    removed = []
    by_folder = {}
    for p in paths:
        by_folder.setdefault(p.parent, []).append(_temp_pattern(p))
    for folder, patterns in by_folder.items():
        if not folder.is_dir():
            continue
        for entry in os.scandir(folder):
            if entry.name.startswith(".") and any(rx.match(entry.name) for rx in patterns):
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(entry.path)
                    removed.append(Path(entry.path))
    return removed


class _JobState:
    def __init__(self, job, phash, ntasks):
        self.job, self.phash, self.pending = job, phash, ntasks
        self.results = []
        self.series_uid = series_uid_for(job)

    def sent(self) -> dict:
        """What the job's tasks stored: ``series``, ``instances``, ``url`` (empty when nothing)."""
        sent = [r["sent"] for r in self.results if r.get("sent")]
        if not sent:
            return {}
        return {"series": sent[0]["series"], "instances": sum(x["instances"] for x in sent), "url": sent[0]["url"]}

    def row(self, status=None, error=None) -> dict:
        rs = self.results
        failed = [r for r in rs if r["status"] != "done"]
        st = status or ("failed" if failed else "done")
        starts = [r["start"] for r in rs]
        ends = [r["end"] for r in rs]
        return {"job": self.job.name, "status": st,
                "error": error if error is not None else "; ".join(sorted({r["error"] for r in failed if r["error"]})),
                "wall_s": round(max(ends) - min(starts), 4) if rs else 0.0,
                "render_s": round(sum(r["render_s"] for r in rs), 4),
                "frames": sum(r["frames"] for r in rs), "samples": sum(r["samples"] for r in rs),
                "rays": sum(r["rays"] for r in rs), "load_s": round(sum(r.get("load_s", 0.0) for r in rs), 4),
                "workers": sorted({r["worker"] for r in rs if r.get("worker")}),
                "input": self.job.input, "where": self.job.where,
                "outputs": sorted(o["path"] for r in rs for o in r["outputs"]),
                "sent_series": self.sent().get("series", ""), "sent_instances": self.sent().get("instances", 0)}


def series_uid_for(job):
    """The Series Instance UID of a job's Secondary Capture views, or None for a job without them.

    Derived from the parameter hash (:func:`volrend_app.batch_manifest.param_hash`: the
    source series, the render settings, where the views are sent) of the job without
    its local output pattern: a job run again with the same parameters (``--force``, a
    lost manifest, a retried task) makes the same series and instances, which an
    archive keeps once, instead of a second copy of the views.
    """
    if not job.dicom:
        return None
    import dataclasses

    from pydicom.uid import generate_uid

    # Where the views are kept locally is no part of what the series is: hash the job without it.
    local = dataclasses.replace(job, output=None, fps=12.0)
    return generate_uid(entropy_srcs=["volrend batch series", param_hash(local, resolve_preset(job))])


def run(args) -> int:
    """``volrend batch``: validate, skip what the manifest has, render the rest on Dask.

    Returns the exit status: 0 when every job is done (or skipped), 1 when some failed,
    2 for invalid jobs or options (nothing runs), 130 on Ctrl-C.
    """
    def say(msg):
        print(msg, file=sys.stderr)

    if args.scheduler and args.workers:
        raise BatchError("--workers sizes a local cluster; with --scheduler the cluster has its own workers")
    try:
        jobs = collect_jobs(args, say)
    except JobFileError as exc:
        for line in exc.lines():
            print(f"volrend: error: {line}", file=sys.stderr)
        n = len(exc.problems)
        if not (n == 1 and exc.problems[0][0] in list(args.jobs) + list(args.glob)):  # not just "file not found"
            print(f"volrend: error: {n} bad job{'s' if n != 1 else ''}; nothing was run", file=sys.stderr)
        return 2
    out_dir = Path(args.out).absolute()
    if out_dir.exists() and not out_dir.is_dir():
        raise BatchError(f"--out {args.out}: not a folder")
    if args.check:
        for job in jobs:
            print(f"{job.name}\t{job.frames} frame(s)\t{job.input}\t{job.where}")
        print(f"{len(jobs)} job(s) valid", file=sys.stderr)
        return 0
    results_path = Path(args.results).absolute() if args.results else out_dir / "results.csv"
    if args.results and (results_path.suffix.lower() != ".csv" or not results_path.parent.is_dir()):
        raise BatchError(f"--results {args.results}: must be a .csv file in an existing folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    manifest = Manifest(out_dir / MANIFEST_NAME)
    presets, states, rows, todo = {}, {}, {}, []
    for job in jobs:
        key = (job.preset, job.preset_file)
        if key not in presets:
            presets[key] = resolve_preset(job)
        phash = param_hash(job, presets[key])
        if not args.force and manifest.is_done(job.name, phash):
            rec = manifest.records[job.name]
            sent = rec.get("sent") or {}
            rows[job.name] = {**{k: rec.get(k) for k in ("wall_s", "render_s", "frames", "samples", "rays")},
                              "job": job.name, "status": "skipped", "error": "", "input": job.input,
                              "where": job.where, "outputs": [o["path"] for o in rec["outputs"]],
                              "sent_series": sent.get("series", ""), "sent_instances": sent.get("instances", 0)}
        else:
            todo.append((job, phash))

    skipped = len(jobs) - len(todo)
    if skipped:
        say(f"volrend batch: {skipped} of {len(jobs)} job(s) done already (manifest {manifest.path}); "
            f"{'--force redoes them' if todo else 'nothing to do (--force redoes them)'}")
    all_outputs = [p for job, _ in todo for p in job.output_paths(out_dir)]
    remove_temp_files(all_outputs)  # left by a run that was killed outright
    if not todo:
        write_results(results_path, [rows[j.name] for j in jobs])
        manifest.close()
        return 0
    interrupted, started = False, False
    try:
        with _cluster(args, len(todo), say) as (client, threads):
            started = True
            nworkers = len(client.scheduler_info().get("workers", {})) or 1
            tasks = plan_tasks([j for j, _ in todo], nworkers, args.frames_per_task)
            for job, phash in todo:
                states[job.name] = _JobState(job, phash, sum(1 for t in tasks if t[0] is job))
            _warm(client, [j for j, _ in todo], threads, say)
            _run_tasks(client, tasks, states, rows, manifest, threads, str(out_dir), args.quiet)
    except KeyboardInterrupt:
        interrupted = True
    except BaseException as exc:
        if not started:  # the cluster did not come up (a bad address, say): nothing ran, nothing to record
            raise
        stopped_by = f"the batch stopped: {type(exc).__name__}: {exc}"
        _finish(todo, states, rows, jobs, results_path, manifest, all_outputs, stopped_by)
        raise
    _finish(todo, states, rows, jobs, results_path, manifest, all_outputs, "interrupted")
    if interrupted:
        raise KeyboardInterrupt
    failed = [r for r in rows.values() if r["status"] == "failed"]
    done = sum(1 for r in rows.values() if r["status"] == "done")
    sent = [r for r in rows.values() if r["status"] == "done" and r.get("sent_instances")]
    sent_text = (f" ({sum(r['sent_instances'] for r in sent)} instances sent in {len(sent)} series)"
                 if sent else "")
    say(f"volrend batch: {done} done{sent_text}, {skipped} skipped, {len(failed)} failed; results {results_path}")
    for r in failed:
        print(f"volrend: job {r['job']} failed: {r['error']}", file=sys.stderr)
    return 1 if failed else 0


def _finish(todo, states, rows, jobs, results_path, manifest, all_outputs, why) -> None:
    """Remove stray temporary files; write the results (unfinished jobs ``cancelled``) and the manifest."""
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not stop the clean-up
    try:
        remove_temp_files(all_outputs)
        for job, _ in todo:
            if job.name not in rows:
                st = states.get(job.name)
                rows[job.name] = (st.row(status="cancelled", error=why) if st else
                                  {"job": job.name, "status": "cancelled", "error": why,
                                   "input": job.input, "where": job.where, "outputs": []})
        write_results(results_path, [rows[j.name] for j in jobs])
        manifest.close()
    finally:
        signal.signal(signal.SIGINT, old)


@contextlib.contextmanager
def _cluster(args, ntasks, say):
    """Yield ``(Client, numba threads)``: a LocalCluster's or an existing scheduler's."""
    import logging

    from distributed import Client, LocalCluster

    if args.scheduler:
        try:
            client = Client(args.scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise BatchError(f"--scheduler {args.scheduler}: cannot connect ({exc})") from None
        try:
            try:
                client.wait_for_workers(1, timeout=60)
            except TimeoutError:
                raise BatchError(f"--scheduler {args.scheduler}: no workers joined within 60 s") from None
            info = client.scheduler_info()
            cpus = client.run(_cores)
            threads = threads_by_worker(info, cpus, args.threads_per_worker)
            say(f"volrend batch: scheduler {args.scheduler}, {len(info['workers'])} worker(s); "
                f"dashboard {client.dashboard_link}")
            yield client, threads
        finally:
            client.close()
        return
    per_worker = int(float(getattr(args, "memory_per_worker", None) or WORKER_MEMORY_BYTES / 2 ** 30) * 2 ** 30)
    workers, threads = local_cluster_size(tasks=ntasks, workers=args.workers, threads=args.threads_per_worker,
                                          per_worker=per_worker)
    # The worker processes start with Ctrl-C ignored (a child keeps an ignored SIGINT across exec and
    # Python leaves it ignored): a terminal's Ctrl-C reaches the whole process group, and it is this
    # process that stops them, in order.  Their logs are silenced below CRITICAL: a job's errors are
    # in the results, and a closing cluster's connection errors are noise.
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "port in use, using another" is expected
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=args.dashboard_address, silence_logs=logging.CRITICAL,
                                   env={"NUMBA_NUM_THREADS": str(threads), "OMP_NUM_THREADS": "1"})
    finally:
        signal.signal(signal.SIGINT, old)
    try:
        client = Client(cluster)
        try:
            say(f"volrend batch: local cluster, {workers} worker(s) x {threads} numba thread(s); "
                f"dashboard {client.dashboard_link}")
            yield client, threads
        finally:
            client.close()
    finally:
        cluster.close()


def _warm(client, jobs, threads, say) -> dict:
    """Compile the kernels on one worker per machine, then load them on every other worker.

    numba writes what the first worker compiles to its on-disk cache; the other workers
    of that machine then only load it (in parallel, a second or two), so no two workers
    compile the same kernels and no job's first frame pays for compiling.  Returns the
    seconds of each step.
    """
    specs = warm_specs(jobs)
    workers = client.scheduler_info().get("workers", {})
    first = {}
    for addr, w in workers.items():
        first.setdefault(w.get("host"), addr)
    times = {}
    for step, addrs in (("compile", list(first.values())),
                        ("load", [a for a in workers if a not in first.values()])):
        if not addrs:
            continue
        t = time.perf_counter()
        futures = [client.submit(warm_task, specs, threads, workers=[addr], allow_other_workers=True, pure=False)
                   for addr in addrs]
        try:
            client.gather(futures)
        except Exception as exc:  # a spec that cannot render a tiny phantom fails in its jobs, with the reason
            say(f"volrend batch: warming the kernels failed ({type(exc).__name__}: {exc}); the jobs will compile them")
            return times
        times[step] = time.perf_counter() - t
    say(f"volrend batch: kernels ready on {len(first)} machine(s), {len(workers)} worker(s) in "
        f"{sum(times.values()):.1f} s ({len(specs)} render spec(s))")
    return times


def _run_tasks(client, tasks, states, rows, manifest, threads, out_dir, quiet) -> None:
    from distributed import as_completed
    from tqdm import tqdm

    futures = {}
    for job, frames in tasks:
        fut = client.submit(render_task, job, frames, out_dir, threads, states[job.name].series_uid, pure=False,
                            key=f"render-{job.name}-{frames[0]}-{frames[-1]}-{os.getpid()}-{time.time_ns()}")
        futures[fut] = (job, frames)
    bar = tqdm(total=sum(len(f) for _, f in tasks), desc="batch", unit="frame", file=sys.stderr, disable=quiet)
    try:
        for fut in as_completed(list(futures)):
            job, frames = futures.pop(fut)
            try:
                res = fut.result()
            except Exception as exc:  # e.g. KilledWorker: the task killed every worker that tried it
                now = time.time()
                res = {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "frames": 0, "samples": 0,
                       "rays": 0, "render_s": 0.0, "start": now, "end": now, "outputs": [], "sent": {}}
            bar.update(len(frames))
            st = states[job.name]
            st.results.append(res)
            st.pending -= 1
            if st.pending == 0:
                row = st.row()
                rows[job.name] = row
                manifest.record({"job": job.name, "params": st.phash, "status": row["status"], "error": row["error"],
                                 "outputs": sorted((o for r in st.results for o in r["outputs"]),
                                                   key=lambda o: o["path"]),
                                 "sent": st.sent(),
                                 "wall_s": row["wall_s"], "render_s": row["render_s"], "frames": row["frames"],
                                 "samples": row["samples"], "rays": row["rays"], "finished": time.time()})
    except BaseException:
        client.cancel(list(futures))
        raise
    finally:
        bar.close()
