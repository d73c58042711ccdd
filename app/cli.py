"""The ``volrend`` command line: ``render``, ``info``, ``bench`` (and ``view``).

Thin: parse, build a Scene, call the core, write the result.  The parser lives in
:mod:`volrend_app.arguments` (standard library only, so ``--help`` is instant);
each handler imports the core when it runs.  :func:`main` turns every user error
(``VolrendError``, ``OSError`` with its file name, ``MemoryError``) into one line
``volrend: error: ...`` and exit status 2, a closed stdout (``volrend info ... | head``)
into a quiet exit, and Ctrl-C into ``volrend: interrupted`` and exit status 130;
outputs are written atomically, so none is left half-written.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from pathlib import Path

from volrend_app.arguments import EXIT_USAGE, build_parser

EXIT_INTERRUPTED = 130
"""Exit status after Ctrl-C (128 + SIGINT), as shells report it."""
EXIT_TERMINATED = 143
"""Exit status after SIGTERM (128 + 15)."""


class Terminated(BaseException):
    """Raised in the main thread on SIGTERM, so that outputs in progress are cleaned up as after Ctrl-C."""


def check_output(out: Path, animated: bool, frames=1) -> None:
    """Refuse, before any rendering, an output that cannot be written.

    ``frames`` numbered stills (more than one, not ``animated``) are checked one by one
    (:func:`check_numbered_outputs`); None: numbered, but how many is not known yet.

    Raises
    ------
    CLIError
        No extension, an unknown image type, MP4 without the video extra, a missing
        folder, or a path that is a folder.
    """
    from volrend.output import IMAGE_SUFFIXES
    from volrend_app.inputs import CLIError

    suffix = out.suffix.lower()
    if not suffix:
        raise CLIError(f"{out}: the output needs a file extension (.png, .gif, .mp4 ...)")
    if not animated and suffix not in IMAGE_SUFFIXES + (".dcm",):
        raise CLIError(f"{out}: unsupported image type {out.suffix!r}; use one of {', '.join(IMAGE_SUFFIXES)}"
                       " (or .gif, .mp4 with --frames)")
    if suffix == ".mp4":
        import importlib.util

        if importlib.util.find_spec("imageio") is None or importlib.util.find_spec("imageio_ffmpeg") is None:
            raise CLIError(f"{out}: MP4 output needs the video extra: pip install 'volrend[video]'")
    if animated or frames == 1:
        check_side_output(out, "-o/--output")
    elif frames is not None:
        check_numbered_outputs(out, frames, "-o/--output")


def check_side_output(path, option: str) -> None:
    """Refuse, before any rendering, an output path whose folder is missing or which is itself a folder."""
    from volrend_app.inputs import CLIError

    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.exists():
        raise CLIError(f"output folder {folder} does not exist")
    if not folder.is_dir():
        raise CLIError(f"{option} {path}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise CLIError(f"{option} {path}: the folder {folder} is not writable")
    if path.is_dir():
        raise CLIError(f"{option} {path} is a folder; give a file name")


def check_numbered_outputs(pattern, count: int, option: str) -> None:
    """Refuse, before rendering, ``count`` numbered outputs (a turntable's frames, refinement
    frames) that cannot all be written.

    Raises
    ------
    CLIError
        A ``{}`` or ``%`` field in ``pattern`` that does not number the files (``{x}``,
        ``%s%s``, ``100%``), a pattern that names fewer than ``count`` distinct files
        (``%%``), or a missing, unwritable or clashing folder or file for any of them.
    """
    from volrend.output import frame_paths
    from volrend_app.inputs import CLIError

    try:
        paths = frame_paths(pattern, count)
    except (KeyError, IndexError, ValueError, TypeError, AttributeError) as exc:
        raise CLIError(f"{option} {pattern}: a numbered output takes one field, {{}} (e.g. turn_{{:03d}}.png) or "
                       f"a printf field (turn_%03d.png); this name's field is not one ({type(exc).__name__}: "
                       f"{one_line(exc)})") from None
    distinct = len(set(paths))
    if distinct < count:
        raise CLIError(f"{option} {pattern}: names {distinct} distinct file{'s' if distinct > 1 else ''} for "
                       f"{count} frames; its field must hold the frame number")
    checked = set()
    for path in paths:
        if path.parent not in checked:
            checked.add(path.parent)
            check_side_output(path, option)
        elif path.is_dir():
            raise CLIError(f"{option} {path} is a folder; give a file name")


GIF_MOST_FPS = 100.0
"""A GIF's frame delay is in hundredths of a second: at most 100 frames a second."""
FRAME_MEMORY_FRACTION = 0.5
"""The frames a turntable keeps until its file is written (a GIF's palette indices, DICOM
instances) may take at most this share of the machine's memory; numbered images and
MP4s are written frame by frame and keep none."""


def check_frames(out: Path, frames: int, size, fps: float) -> None:
    """Refuse, before rendering, a frame rate a GIF cannot hold or frames that would not fit in memory."""
    from volrend_app.inputs import CLIError, physical_memory

    if out.suffix.lower() == ".gif" and fps > GIF_MOST_FPS:
        raise CLIError(f"--fps {fps:g}: a GIF's frame delay is in hundredths of a second, so at most "
                       f"{GIF_MOST_FPS:g} frames a second (or write .mp4)")
    suffix = out.suffix.lower()
    if suffix == ".mp4":
        from volrend.output import check_video_size

        check_video_size(out, *size)  # a VolrendError: one line and exit status 2, as a CLIError
    if suffix not in (".gif", ".dcm"):
        return  # written as they are rendered
    need = frames * size[0] * size[1] * (1 if suffix == ".gif" else 4)
    memory = physical_memory()
    if memory is not None and need > FRAME_MEMORY_FRACTION * memory:
        raise CLIError(f"--frames {frames} at --size {size[0]}x{size[1]} would hold {need / 2**30:.1f} GiB of frames "
                       f"in memory; this machine has {memory / 2**30:.1f} GiB: fewer frames or a smaller size")


def startup_record(watch, first_frame_unix_s: float) -> dict:
    """The ``startup`` record of ``--stats-json`` (read by ``volrend bench startup``).

    Parameters
    ----------
    watch : volrend_app.compiling.CompileWatch
        Listened to numba's compiles during the run.
    first_frame_unix_s : float
        ``time.time()`` when the first frame was done (seconds since the epoch, so that
        another process can subtract its own clock reading from it).

    Returns
    -------
    dict
        ``compile_ms`` (numba compiles, outermost ones summed), ``compiles`` (compiled
        specialisations), ``first_frame_unix_s``.
    """
    return {**watch.record(), "first_frame_unix_s": first_frame_unix_s}


def cmd_render(args) -> int:
    """Run ``volrend render``: one image, a turntable, a scene file or adaptive frames (see ``--help``)."""
    from volrend_app.compiling import CompileWatch

    from volrend_app import dicom_output

    dicom_output.check_render_args(args, Path(args.output))
    with CompileWatch(quiet=args.quiet) as watch:
        if args.scene:
            return render_scene_cli(args, watch)
        if args.frames_over == "time":
            return render_time_cli(args, watch)
        return render_volume_cli(args, watch)


def render_volume_cli(args, watch) -> int:
    """``render INPUT``: one view, or a turntable of ``--frames`` views (numbered images, .gif or .mp4)."""
    import numpy as np

    from volrend import Renderer
    from volrend.camera import orbit_camera
    from volrend.output import frame_paths, write_animation, write_image, write_json
    from volrend.scene import Sampling
    from volrend_app import dicom_output
    from volrend_app.inputs import CLIError, check_render_memory, check_samples_per_ray, load_input
    from volrend_app.progress import frame_progress

    if args.input is None and not (args.dicomweb or args.study):
        raise CLIError("render needs an INPUT volume (a file, a DICOM folder or a DICOMweb series URL) or --scene FILE")
    out = Path(args.output)
    animated = out.suffix.lower() in (".gif", ".mp4")
    adaptive = args.progressive or args.adaptive or args.ray_mask
    if adaptive and (args.frames != 1 or animated):
        raise CLIError("--progressive/--adaptive render one view to still images (no --frames, .gif or .mp4)")
    if animated and args.frames < 2:
        raise CLIError(f"{out}: .gif/.mp4 output needs --frames N with N >= 2")
    check_output(out, animated, None if args.progressive else args.frames)
    check_frames(out, args.frames, args.size, args.fps)
    for option in ("stats_json", "cost_image", "ray_mask"):
        if getattr(args, option):
            check_side_output(getattr(args, option), "--" + option.replace("_", "-"))
    if adaptive:
        check_adaptive_args(args, out)
    preset = resolve_cli_preset(args)  # a named preset or file fails before a long read
    volume, _ = load_input(args)
    check_samples_per_ray(volume, args.step)
    check_render_memory(volume, args.supersample_z)
    preset = preset or resolve_cli_preset(args, volume)
    classification = window_classification(args, preset)
    renderer = Renderer(volume)
    sampling = Sampling(step=args.step, epsilon=args.epsilon, method=args.method, interpolation=args.interpolation,
                        precision=args.precision, supersample_z=args.supersample_z, opacity_blur=args.opacity_blur)
    if adaptive:
        return render_adaptive_cli(args, out, volume, renderer, classification, preset, sampling, watch)
    stats = []
    angles = [args.azimuth + 360.0 * i / args.frames for i in range(args.frames)]

    def camera_at(azimuth):  # built as its frame is rendered: a long turntable starts at once
        return orbit_camera(volume, azimuth=azimuth, elevation=args.elevation, zoom=args.zoom,
                            perspective=args.perspective, view_angle=args.view_angle)

    rendered = {"last": None, "first_frame_at": None}

    def frames():
        # each frame is rendered when its writer asks for it: a turntable of numbered
        # images or an MP4 never holds more than one frame (a GIF its palette indices)
        iterator = enumerate(angles)
        if not args.quiet and args.frames > 1:
            from tqdm import tqdm

            iterator = tqdm(iterator, total=args.frames, desc="rendering", unit="frame", file=sys.stderr)
        try:
            for i, az in iterator:
                scene = make_scene(args, classification, camera_at(az), preset, sampling)
                t = time.perf_counter()
                with frame_progress(enabled=not args.quiet and args.frames == 1) as bar:
                    img = renderer.render(scene, progress=bar)
                ms = 1e3 * (time.perf_counter() - t)
                if rendered["first_frame_at"] is None:
                    rendered["first_frame_at"] = time.time()
                s = img.stats
                stats.append({"frame": i, "azimuth": az, "ms": ms, "rays": s["rays"], "samples": s["samples"],
                              "samples_nonzero": s["samples_nonzero"], "cells": s["cells"], "stages": s["stages"]})
                rendered["last"] = img
                yield img.to_uint8()
        finally:
            if hasattr(iterator, "close"):
                iterator.close()

    with naming(out):
        if dicom_output.is_dicom_output(out) or getattr(args, "send", None):
            # DICOM instances are built from every frame at once (one series)
            images = list(frames())
            dicom_written = dicom_output.render_outputs(args, out, images, volume, preset, classification,
                                                        [camera_at(az) for az in angles], angles)
            if dicom_written is not None:
                written = dicom_written
            elif animated:
                written = [write_animation(out, images, fps=args.fps)]
            elif args.frames == 1:
                written = [write_image(out, images[0])]
            else:
                written = write_all(write_image, zip(frame_paths(out, args.frames), images))
        elif animated:
            written = [write_animation(out, frames(), fps=args.fps)]
        elif args.frames == 1:
            written = [write_image(out, list(frames())[0])]
        else:
            # frames() first, so that zip runs it to its end (and closes its bar)
            paths = frame_paths(out, args.frames)
            written = write_all(write_image, ((path, frame) for frame, path in zip(frames(), paths)))
    last, first_frame_at = rendered["last"], rendered["first_frame_at"]
    scene = make_scene(args, classification, camera_at(angles[-1]), preset, sampling)
    if args.cost_image:
        with naming(args.cost_image):
            write_cost_images(args.cost_image, last)
    if args.stats_json:
        ms = [s["ms"] for s in stats]
        with naming(args.stats_json):
            write_json(args.stats_json, {
                "input": str(args.input or volume.name), "preset": preset.name, "size": list(args.size),
                "window": list(classification.window), "method": args.method, "step": args.step,
                "epsilon": args.epsilon, "blend": scene.blend, "slab": scene.slab,
                **({"attenuation": scene.attenuation} if scene.blend == "attenuated-mip" else {}),
                "clip": None if scene.clip is None else {"point": list(scene.clip.point),
                                                         "normal": list(scene.clip.normal)},
                "frames": stats,
                "summary": {"frames": len(stats), "median_ms": float(np.median(ms)), "total_ms": float(np.sum(ms)),
                            "rays": int(sum(s["rays"] for s in stats)), "samples": int(sum(s["samples"] for s in stats)),
                            "samples_nonzero": int(sum(s["samples_nonzero"] for s in stats)),
                            "cells": int(sum(s["cells"] for s in stats))},
                "startup": startup_record(watch, first_frame_at),
            })
    if not args.quiet:
        print(f"wrote {written[0]}" + (f" (+{len(written) - 1} more)" if len(written) > 1 else ""), file=sys.stderr)
    return 0


def make_scene(args, classification, camera, preset, sampling):
    """The Scene of one view from the command line: ``--blend`` (default the preset's),
    ``--slab`` and ``--clip`` beside the classification, camera and sampling, and the
    image-quality flags (``--classification``, ``--preintegrate``, ``--jitter``,
    ``--normal-smoothing``) in the sampling."""
    from dataclasses import replace

    from volrend.scene import ClipPlane, Scene

    blend = args.blend or preset.blend
    clip = None
    if getattr(args, "clip", None) is not None:
        if blend != "composite":
            from volrend_app.inputs import CLIError

            raise CLIError(f"--clip works with compositing only, not --blend {blend}")
        clip = ClipPlane(*args.clip)
    if getattr(args, "classification", "pre") == "pre" and (getattr(args, "preintegrate", False)
                                                             or getattr(args, "normal_smoothing", 0.0)):
        from volrend_app.inputs import CLIError

        raise CLIError("--preintegrate and --normal-smoothing need --classification post")
    if getattr(args, "classification", "pre") != "pre" or getattr(args, "jitter", False) \
            or getattr(args, "preintegrate", False) or getattr(args, "normal_smoothing", 0.0):
        sampling = replace(sampling, classification=args.classification, preintegrated=args.preintegrate,
                           jitter=args.jitter, jitter_seed=args.jitter_seed, normal_smoothing=args.normal_smoothing)
    return Scene(classification, camera, shading=preset.shading, image_size=args.size, sampling=sampling,
                 background=args.background, blend=blend, slab=args.slab, clip=clip,
                 attenuation=getattr(args, "attenuation", 0.05))


def window_classification(args, preset):
    """The preset's classification moved to ``--level``/``--width``; a window it cannot take names the options."""
    from volrend.errors import SceneError
    from volrend_app.inputs import CLIError

    try:
        return preset.classification_for(args.level, args.width)
    except SceneError as exc:
        given = " ".join(f"--{name} {getattr(args, name):g}" for name in ("level", "width")
                         if getattr(args, name) is not None)
        raise CLIError(f"{given}: preset {preset.name}'s classification cannot take this window: {exc}") from None


def resolve_cli_preset(args, volume=None):
    """The preset ``--preset``/``--preset-file`` name; without either, the volume's modality default.

    Before the volume is read (``volume`` None) only a named preset or file resolves
    (so a typo fails before a long read); otherwise None.  For a volume whose modality
    no preset states, the viewer's histogram preset.
    """
    from volrend.preset_files import resolve_preset
    from volrend_app.inputs import CLIError

    if args.preset is not None and args.preset_file is not None:
        raise CLIError("give either --preset NAME or --preset-file FILE, not both")
    if args.preset is not None or args.preset_file is not None:
        return resolve_preset(args.preset, args.preset_file)
    if volume is None:
        return None
    preset = resolve_preset(modality=volume.modality)
    if preset is None:
        from volrend_app.controller import histogram_preset

        preset = histogram_preset(volume)
    return preset


def render_time_cli(args, watch) -> int:
    """``render --frames-over time``: one image per frame of a 4-D input, at one view."""
    from volrend import Renderer
    from volrend.camera import orbit_camera
    from volrend.output import frame_paths, write_animation, write_image, write_json
    from volrend.scene import Sampling
    from volrend_app.inputs import CLIError, check_render_memory, check_samples_per_ray, load_input_series

    out = Path(args.output)
    animated = out.suffix.lower() in (".gif", ".mp4")
    check_output(out, animated, frames=None)
    if args.frames != 1:
        raise CLIError("--frames-over time renders every frame of the input; leave out --frames")
    if args.frame is not None:
        raise CLIError("--frames-over time renders every frame; --frame N picks one (give one of them)")
    if args.progressive or args.adaptive or args.ray_mask:
        raise CLIError("--frames-over time renders full frames (no --progressive, --adaptive or --ray-mask)")
    preset = resolve_cli_preset(args)
    series, _ = load_input_series(args)
    if len(series) < 2:
        raise CLIError(f"{args.input}: --frames-over time needs a 4-D input; this one has one frame")
    check_frames(out, len(series), args.size, args.fps)
    if not animated:
        check_numbered_outputs(out, len(series), "-o/--output")
    check_samples_per_ray(series.geometry, args.step)
    check_render_memory(series.geometry, args.supersample_z)
    preset = preset or resolve_cli_preset(args, series.geometry)
    classification = window_classification(args, preset)
    sampling = Sampling(step=args.step, epsilon=args.epsilon, method=args.method, interpolation=args.interpolation,
                        precision=args.precision, supersample_z=args.supersample_z, opacity_blur=args.opacity_blur)
    camera = orbit_camera(series.geometry, azimuth=args.azimuth, elevation=args.elevation, zoom=args.zoom,
                          perspective=args.perspective, view_angle=args.view_angle)
    scene = make_scene(args, classification, camera, preset, sampling)
    stats = []

    def frames():  # rendered as the writer asks for them (one frame in memory at a time)
        for k in range(len(series)):
            t = time.perf_counter()
            img = Renderer(series.frame(k)).render(scene)
            stats.append({"frame": k, "label": series.labels[k], "ms": 1e3 * (time.perf_counter() - t),
                          "rays": img.stats["rays"], "samples": img.stats["samples"]})
            yield img.to_uint8()

    with naming(out):
        if animated:
            write_animation(out, frames(), fps=args.fps)
            written = [out]
        else:
            paths = frame_paths(out, len(series))
            written = write_all(write_image, ((path, frame) for frame, path in zip(frames(), paths)))
    if args.stats_json:
        with naming(args.stats_json):
            write_json(args.stats_json, {"input": str(args.input), "preset": preset.name, "size": list(args.size),
                                         "frames_over": "time", "axis": series.axis, "unit": series.unit,
                                         "window": list(classification.window), "frames": stats})
    if not args.quiet:
        print(f"wrote {written[0]}" + (f" (+{len(written) - 1} more)" if len(written) > 1 else ""), file=sys.stderr)
    return 0


def render_scene_cli(args, watch) -> int:
    """``render --scene FILE``: a scene file with meshes, lights and camera (thesis ch. 5)."""
    from volrend.output import write_image, write_json
    from volrend import Renderer
    from volrend_app.inputs import CLIError, check_render_memory, check_samples_per_ray, load_scene_input
    from volrend_app.progress import frame_progress

    if args.input is not None:
        raise CLIError("give either an INPUT volume or --scene FILE, not both")
    out = Path(args.output)
    if out.suffix.lower() in (".gif", ".mp4"):
        raise CLIError(f"{out}: --scene renders one still image (.png, ...)")
    check_output(out, animated=False)
    if args.stats_json:
        check_side_output(args.stats_json, "--stats-json")
    sf = load_scene_input(args.scene)
    check_samples_per_ray(sf.volume, sf.scene.sampling.step, f"{args.scene}: sampling.step")
    check_render_memory(sf.volume, sf.scene.sampling.supersample_z, f"{args.scene}: sampling.supersample_z")
    t = time.perf_counter()
    with frame_progress(enabled=not args.quiet) as bar:
        img = Renderer(sf.volume).render(sf.scene, progress=bar)
    ms = 1e3 * (time.perf_counter() - t)
    first_frame_at = time.time()
    with naming(out):
        written = write_image(out, img.to_uint8())
    if args.stats_json:
        s = img.stats
        keep = ("rays", "samples", "samples_nonzero", "cells", "prepare_ms", "rays_ms", "total_ms", "stage_ms",
                "supersampled_pixels", "supersample_rays", "polygon_hits", "triangles", "bvh_nodes")
        record = {"scene": str(args.scene), "size": list(sf.scene.image_size), "ms": ms,
                  "polygon_method": sf.scene.polygon_rendering.method,
                  "meshes": [m.name for m in sf.scene.polygons], "stages": s["stages"],
                  **{k: s[k] for k in keep if k in s}, "startup": startup_record(watch, first_frame_at)}
        with naming(args.stats_json):
            write_json(args.stats_json, record)
    if not args.quiet:
        print(f"wrote {written}", file=sys.stderr)
    return 0


def check_adaptive_args(args, out: Path):
    """Check ``--progressive`` / ``--adaptive`` / ``--ray-mask`` before anything is read.

    Returns
    -------
    volrend.adaptive.RefinementStep or None
        The ``--adaptive`` step (None with ``--progressive``).
    """
    from volrend.adaptive import RefinementStep, default_schedule
    from volrend.errors import SceneError
    from volrend_app.inputs import CLIError

    if args.progressive and args.adaptive:
        raise CLIError("--progressive and --adaptive exclude each other")
    if not (args.progressive or args.adaptive):
        raise CLIError("--ray-mask needs --adaptive WMAX,WMIN,EPS or --progressive")
    if args.frames != 1 or out.suffix.lower() in (".gif", ".mp4"):
        raise CLIError("--progressive/--adaptive render one view to still images (no --frames, .gif or .mp4)")
    if args.adaptive:
        try:
            return RefinementStep(*args.adaptive)
        except SceneError as exc:
            text = ",".join(str(v) for v in args.adaptive)
            raise CLIError(f"--adaptive must be WMAX,WMIN,EPS (e.g. 16,4,0.03), got {text!r}: {exc}") from None
    count = len(default_schedule(*args.size))
    check_numbered_outputs(out, count, "-o/--output")
    if args.ray_mask:
        check_numbered_outputs(args.ray_mask, count, "--ray-mask")
    return None


def render_adaptive_cli(args, out, volume, renderer, classification, preset, sampling, watch) -> int:
    """``render --progressive`` / ``--adaptive`` / ``--ray-mask``: adaptive image sampling (ch. 4)."""
    from volrend.adaptive import AdaptiveSampler, default_schedule, ray_mask_image
    from volrend.camera import orbit_camera
    from volrend.output import frame_paths, write_image, write_json

    step = check_adaptive_args(args, out)
    camera = orbit_camera(volume, azimuth=args.azimuth, elevation=args.elevation, zoom=args.zoom,
                          perspective=args.perspective, view_angle=args.view_angle)
    scene = make_scene(args, classification, camera, preset, sampling)
    sampler = AdaptiveSampler(renderer, scene)
    if step is not None:
        images = [sampler.frame(step)]
        paths = [out]
        masks = [args.ray_mask] if args.ray_mask else []
    else:
        images = list(sampler.refine(default_schedule(*args.size)))
        paths = frame_paths(out, len(images))
        masks = frame_paths(args.ray_mask, len(images)) if args.ray_mask else []
    first_frame_at = time.time()
    with naming(out):
        written = write_all(write_image, ((p, img.to_uint8()) for p, img in zip(paths, images)))
    if masks:
        with naming(args.ray_mask):
            write_all(write_image, ((p, ray_mask_image(img)) for p, img in zip(masks, images)))
    if args.cost_image:
        with naming(args.cost_image):
            write_cost_images(args.cost_image, images[-1])
    if args.stats_json:
        keep = ("frame", "wmax", "wmin", "eps", "rays_added", "rays_total", "pixels", "percent_rays",
                "incremental_ms", "elapsed_ms", "rays_ms", "bookkeeping_ms", "levels", "leaves", "interpolated",
                "complete", "samples", "samples_nonzero", "cells")
        record = {
            "input": str(args.input), "preset": preset.name, "size": list(args.size),
            "window": list(classification.window), "method": args.method, "step": args.step,
            "epsilon": args.epsilon, "mode": "adaptive" if args.adaptive else "progressive",
            "progressive": [{k: img.stats[k] for k in keep} for img in images],
            "startup": startup_record(watch, first_frame_at),
        }
        with naming(args.stats_json):
            write_json(args.stats_json, record)
    if not args.quiet:
        print(f"wrote {written[0]}" + (f" (+{len(written) - 1} more)" if len(written) > 1 else ""), file=sys.stderr)
    return 0


def write_cost_images(base, img):
    """Per-ray cost images like thesis figures 3.7-3.9, each scaled to its own maximum.

    Parameters
    ----------
    base : str or Path
        ``PATH.png`` gives ``PATH_samples.png``, ``PATH_nonzero.png``, ``PATH_cells.png``.
    img : volrend.Image
        Its ``counts`` (h, w, 3): samples, samples with α > 0, pyramid cells per ray.

    Returns
    -------
    list of Path
        The three (h, w) uint8 gray images written.
    """
    import numpy as np

    from volrend.output import write_image

    base = Path(base)
    stem = base.with_suffix("") if base.suffix else base
    names = ("samples", "nonzero", "cells")

    def gray(c):
        chan = img.counts[..., c].astype(np.float64)
        top = chan.max()
        return np.zeros(chan.shape, np.uint8) if top == 0 else np.rint(chan / top * 255).astype(np.uint8)

    return write_all(write_image, ((Path(f"{stem}_{name}.png"), gray(c)) for c, name in enumerate(names)))


def write_all(write, items) -> list:
    """Write a set of files (a turntable's frames, refinement frames, cost images): all of them or none.

    Parameters
    ----------
    write : callable ``(path, pixels) -> Path``
        Writes one file atomically (e.g. :func:`volrend.output.write_image`).
    items : iterable of (path, pixels)
        Produced lazily, so an error or Ctrl-C can come while making the next one.

    Returns
    -------
    list of Path
        The files written.  If anything fails (or Ctrl-C) before the last is written,
        the ones already written by this call are removed and the error is raised again.
    """
    written = []
    try:
        for path, pixels in items:
            written.append(write(path, pixels))
    except BaseException:
        for path in written:
            Path(path).unlink(missing_ok=True)
        raise
    return written


def cmd_bench(args) -> int:
    """Run ``volrend bench vtk | accuracy | interactive | startup``."""
    if args.which == "startup":
        from volrend_app import bench_startup

        return bench_startup.main(args)
    if args.which == "accuracy":
        from volrend_app import bench_accuracy

        if args.views is None:
            args.views = 3
        return bench_accuracy.main(args)
    from volrend_app import bench

    if args.views is None:
        args.views = 12
    if args.which == "interactive":
        return bench.main_interactive(args)
    if args.blend:  # the intensity projections against VTK's blend modes
        from volrend_app import bench_projection

        return bench_projection.main(args)
    return bench.main_vtk(args)


def cmd_info(args) -> int:
    """Run ``volrend info``."""
    from volrend_app import info

    return info.run(args)


def cmd_view(args) -> int:
    """Run ``volrend view`` (with the compile notice: the viewer renders too)."""
    from volrend_app import viewer
    from volrend_app.compiling import CompileWatch

    with CompileWatch():
        return viewer.run(args)


def cmd_pacs(args) -> int:
    """Run ``volrend pacs find``."""
    from volrend_app import dicomweb

    return dicomweb.run(args)


def cmd_batch(args) -> int:
    """Run ``volrend batch`` (Dask)."""
    from volrend_app import batch

    return batch.run(args)


HANDLERS = {"render": cmd_render, "bench": cmd_bench, "info": cmd_info, "view": cmd_view, "pacs": cmd_pacs,
            "batch": cmd_batch}


def one_line(text: str) -> str:
    """``text`` on one line: its lines joined by ``; ``, blank ones dropped."""
    return "; ".join(line.strip() for line in str(text).splitlines() if line.strip())


def describe_os_error(exc: OSError) -> str:
    """``FILE: reason`` for an OSError, as one line.

    For a two-file call (``os.replace(temporary, output)``) FILE is the second, the
    file the user named.
    """
    reason = one_line(exc.strerror or exc) or type(exc).__name__
    name = exc.filename2 if exc.filename2 is not None else exc.filename
    return f"{name}: {reason}" if name is not None else reason


@contextlib.contextmanager
def naming(path):
    """Name the output ``path`` in an OSError raised inside this block that names no file, or only a temporary.

    Writers (PIL, imageio) report e.g. a full disk without the file's name, and
    :func:`volrend.output.atomic_path` writes to a hidden temporary beside the output
    (``.x.k2j4.png``); the one-line error should name the output the user asked for.
    """
    path = Path(path)
    try:
        yield
    except OSError as exc:
        if isinstance(exc, BrokenPipeError):
            raise
        name = exc.filename2 if exc.filename2 is not None else exc.filename
        if name is not None and not is_temporary_beside(name, path):
            raise
        raise type(exc)(exc.errno, exc.strerror or one_line(exc) or type(exc).__name__, str(path)) from exc


def is_temporary_beside(name, path: Path) -> bool:
    """Whether file ``name`` is one of :func:`volrend.output.atomic_path`'s temporaries for output ``path``."""
    if isinstance(name, int):  # a file descriptor
        return False
    name = Path(os.fsdecode(name))
    return name.parent == path.parent and name.name.startswith(".") and name.name[1:].startswith(path.stem)


def stdout_is_broken() -> bool:
    """Whether stdout is a pipe whose reader has gone (``volrend info ... | head -1``)."""
    import select

    try:
        fd = sys.stdout.fileno()
    except (AttributeError, ValueError, OSError):
        return False
    try:
        poller = select.poll()
        poller.register(fd, select.POLLOUT)
        events = poller.poll(0)
    except (OSError, ValueError):
        return False
    broken = any(ev & select.POLLERR for _, ev in events)
    if broken:  # nothing more can reach the reader: send what is left to /dev/null so exit is quiet
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, fd)
        os.close(devnull)
    return broken


def main(argv=None) -> int:
    """Entry point of the ``volrend`` console script.

    Parameters
    ----------
    argv : list of str, optional
        The arguments after ``volrend`` (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success; 2 after a user error (one ``volrend: error: ...`` line on
        stderr); 130 after Ctrl-C, 143 after SIGTERM (outputs in progress removed).
        A closed stdout ends the command quietly with 0.
        Only a bug ends in a traceback.
    """
    args = build_parser().parse_args(argv)
    with terminate_as_exception():
        return run_handler(args)


@contextlib.contextmanager
def terminate_as_exception():
    """While active (main thread only), SIGTERM raises :class:`Terminated`; the previous handler is restored after."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_sigterm(signum, frame):
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_handler(args) -> int:
    """Run the subcommand's handler and turn what it raises into one line and an exit status (see :func:`main`)."""
    from volrend.errors import VolrendError

    try:
        status = HANDLERS[args.command](args)
        sys.stdout.flush()  # a reader that went away shows here, not as a warning at exit
        return status
    except VolrendError as exc:
        print(f"volrend: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError as exc:
        if stdout_is_broken():
            return 0
        print(f"volrend: error: {describe_os_error(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"volrend: error: {describe_os_error(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except MemoryError as exc:
        detail = one_line(exc)
        print(f"volrend: error: out of memory{': ' + detail if detail else ''}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("volrend: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Terminated:
        print("volrend: terminated", file=sys.stderr)
        return EXIT_TERMINATED


if __name__ == "__main__":
    sys.exit(main())
