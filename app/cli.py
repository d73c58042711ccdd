"""The ``volrend`` command line: ``render``, ``info``, ``bench`` (and ``view``).

Thin: parse, build a Scene, call the core, write the result.  User errors print one
line ``volrend: error: ...`` and exit with status 2; outputs are written atomically.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from volrend.errors import VolrendError

EXIT_USAGE = 2


class CLIError(VolrendError):
    """A command-line argument is invalid."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(EXIT_USAGE, f"volrend: error: {message}\n")


def _size(text: str):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must be WIDTHxHEIGHT (e.g. 512x512), got {text!r}") from None
    if w < 1 or h < 1 or w > 16384 or h > 16384:
        raise argparse.ArgumentTypeError(f"--size must be between 1x1 and 16384x16384, got {text!r}")
    return (w, h)


def _color(text: str):
    named = {"black": (0.0, 0.0, 0.0), "white": (1.0, 1.0, 1.0), "gray": (0.5, 0.5, 0.5), "grey": (0.5, 0.5, 0.5)}
    if text.lower() in named:
        return named[text.lower()]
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
        raise argparse.ArgumentTypeError(f"--background must be a name (black, white, gray), #rrggbb, or r,g,b in [0, 1]; got {text!r}")
    return vals


def _positive(name, kind=float):
    """An argparse type: a positive ``float`` (finite) or a whole number of at least 1."""
    def parse(text):
        try:
            v = kind(text)
        except ValueError:
            what = "a number" if kind is float else "a whole number"
            raise argparse.ArgumentTypeError(f"{name} must be {what}, got {text!r}") from None
        if kind is float and (not v > 0 or not np.isfinite(v)):
            raise argparse.ArgumentTypeError(f"{name} must be positive, got {text!r}")
        if kind is int and v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be at least 1, got {text!r}")
        return v
    return parse


def _adaptive_step(text: str):
    from volrend.adaptive import RefinementStep

    try:
        wmax, wmin, eps = text.split(",")
        return RefinementStep(int(wmax), int(wmin), float(eps))
    except ValueError as exc:  # SceneError is a ValueError
        detail = f": {exc}" if isinstance(exc, VolrendError) else ""
        raise argparse.ArgumentTypeError(f"--adaptive must be WMAX,WMIN,EPS (e.g. 16,4,0.03), got {text!r}{detail}") from None


def _add_input_options(p, optional=False):
    if optional:  # render: the volume may come from --scene instead
        p.add_argument("input", nargs="?", default=None, help="volume file or DICOM folder (not with --scene)")
    else:
        p.add_argument("input", help="volume file or DICOM folder")
    p.add_argument("--reader", help="force a reader plugin by name")
    p.add_argument("--series", help="DICOM Series Instance UID to load when a folder holds several")
    p.add_argument("--strict", action="store_true", default=None,
                   help="DICOM: refuse missing or unevenly spaced slices instead of resampling")
    p.add_argument("--dims", help="raw input: dimensions X,Y,Z")
    p.add_argument("--dtype", help="raw input: numpy dtype (e.g. int16, <u2, float32)")
    p.add_argument("--spacing", help="raw input: voxel spacing X,Y,Z")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="volrend", description="Levoy-style volume ray casting of CT, MR and electron-density data.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("render", help="render a volume to an image, a turntable or an animation")
    _add_input_options(r, optional=True)
    r.add_argument("--scene", metavar="FILE",
                   help="render a scene file (TOML or JSON: volume, preset, camera, lights, meshes, ROI; thesis ch. 5) "
                        "instead of INPUT; --stats-json applies"),
    r.add_argument("-o", "--output", required=True, help="output image (.png, ...); with --frames also .gif or .mp4")
    r.add_argument("--preset", default="ct-skin-bone", help="classification and shading preset (default ct-skin-bone)")
    r.add_argument("--level", type=float, help="window level (data units, e.g. HU): moves the tissue ramps")
    r.add_argument("--width", type=_positive("--width"), help="window width (data units): widens the ramps")
    r.add_argument("--azimuth", type=float, default=0.0, help="degrees about the up axis")
    r.add_argument("--elevation", type=float, default=0.0, help="degrees up")
    r.add_argument("--zoom", type=_positive("--zoom"), default=1.0, help="magnification")
    r.add_argument("--size", type=_size, default=(512, 512), help="image WIDTHxHEIGHT (default 512x512)")
    r.add_argument("--perspective", action="store_true", help="perspective instead of orthographic projection")
    r.add_argument("--view-angle", type=_positive("--view-angle"), default=30.0,
                   help="perspective vertical view angle, degrees")
    r.add_argument("--step", type=_positive("--step"), default=1.0,
                   help="sample spacing along rays, in voxels of the finest spacing (default 1)")
    r.add_argument("--epsilon", type=float, default=0.05,
                   help="adaptive ray termination: stop at opacity 1 - epsilon (default 0.05; 0 disables)")
    r.add_argument("--method", choices=("pyramid", "brute"), default="pyramid",
                   help="hierarchical enumeration (default) or brute force")
    r.add_argument("--interpolation", choices=("trilinear", "nearest"), default="trilinear",
                   help="resampling at each ray sample (default trilinear)")
    r.add_argument("--precision", choices=("float32", "float64"), default="float32",
                   help="arithmetic of interpolation and compositing (default float32)")
    r.add_argument("--supersample-z", type=int, default=1, metavar="N",
                   help="resample the data to N times as many slices before classification (default 1: off)")
    r.add_argument("--opacity-blur", type=float, default=0.0, metavar="SIGMA",
                   help="Gaussian blur of the opacities, standard deviation in voxels (default 0: off)")
    r.add_argument("--background", type=_color, default=(0.0, 0.0, 0.0), help="background color (default black)")
    r.add_argument("--frames", type=int, default=1, help="render a turntable of N views about the up axis")
    r.add_argument("--fps", type=_positive("--fps"), default=12.0, help="frame rate of .gif/.mp4 output")
    r.add_argument("--stats-json", help="write per-frame timings and counters as JSON")
    r.add_argument("--cost-image", help="write per-ray cost images (samples, samples with α>0, pyramid cells) "
                                        "as PATH_samples.png, PATH_nonzero.png, PATH_cells.png")
    r.add_argument("--progressive", action="store_true",
                   help="progressive refinement (thesis ch. 4): write each frame of the default schedule as "
                        "numbered images next to -o (out_000.png ...); the last is the full render")
    r.add_argument("--adaptive", type=_adaptive_step, metavar="WMAX,WMIN,EPS",
                   help="one adaptively sampled frame (thesis ch. 4): squares WMAX pixels wide, split down to "
                        "WMIN while a color channel varies by more than EPS (full scale, 0-1) over the corners")
    r.add_argument("--ray-mask", metavar="PATH",
                   help="with --adaptive or --progressive: write where rays were cast (F flags, white) as an "
                        "image (thesis fig. 4.4); numbered per frame with --progressive")
    r.add_argument("--quiet", action="store_true", help="no progress bar")

    b = sub.add_parser("bench", help="benchmarks (see bench/RESULTS.md)")
    b.add_argument("which", nargs="?", default="vtk", choices=("vtk", "accuracy", "interactive"),
                   help="which benchmark: vtk (ch. 2-3 paths against VTK), accuracy (fidelity knobs: "
                        "error against time) or interactive (the viewer's frames per event)")
    b.add_argument("--input", default=None, help="volume (default: the bundled CT head)")
    b.add_argument("--size", type=_size, default=(512, 512))
    b.add_argument("--views", type=_positive("--views", int), default=None,
                   help="views per case (default: vtk 12, accuracy 3)")
    b.add_argument("--output", default=None, help="write the results as JSON")
    b.add_argument("--repeats", type=_positive("--repeats", int), default=5,
                   help="accuracy: timed passes over the views (default 5)")
    b.add_argument("--passes", type=_positive("--passes", int), default=3,
                   help="vtk: passes over each turntable, the methods taking turns (default 3)")
    b.add_argument("--threads", type=_positive("--threads", int), default=1,
                   help="accuracy: threads for the timed frames (default 1)")
    b.add_argument("--plot", default="bench/accuracy.png", help="accuracy: where to write the plot")
    b.add_argument("--results", default=None,
                   help="accuracy: a markdown file whose 'Accuracy versus time' section is replaced by the tables")

    from volrend_app import info as info_cmd
    from volrend_app import viewer as viewer_cmd

    info_cmd.add_parser(sub)
    viewer_cmd.add_parser(sub)
    from volrend_app import batch as batch_cmd

    batch_cmd.add_parser(sub)
    return parser


def _input_options(args) -> dict:
    opts = {}
    for name in ("series", "strict"):
        if getattr(args, name, None) is not None:
            opts[name] = getattr(args, name)
    if getattr(args, "dims", None):
        opts["dims"] = _triple(args.dims, "--dims", int)
    if getattr(args, "dtype", None):
        opts["dtype"] = args.dtype
    if getattr(args, "spacing", None):
        opts["spacing"] = _triple(args.spacing, "--spacing", float)
    return opts


def _triple(text, name, kind):
    try:
        vals = tuple(kind(v) for v in text.replace("x", ",").split(","))
    except ValueError:
        raise CLIError(f"{name} must be three numbers X,Y,Z, got {text!r}") from None
    if len(vals) != 3 or any(v <= 0 for v in vals):
        raise CLIError(f"{name} must be three positive numbers X,Y,Z, got {text!r}")
    return vals


def load_input(args):
    """Read the input volume named on the command line; returns (Volume, ReaderSpec).

    Reader warnings (skipped files, resampled slices) are printed to stderr as
    ``volrend: warning: ...`` lines.
    """
    import warnings

    from volrend.registry import load_volume

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        loaded = load_volume(args.input, reader=args.reader, **_input_options(args))
    for w in caught:
        print(f"volrend: warning: {w.message}", file=sys.stderr)
    return loaded


def cmd_render(args) -> int:
    from volrend.camera import orbit_camera
    from volrend.output import frame_paths, write_animation, write_image, write_json
    from volrend.registry import get_preset
    from volrend.render import Renderer
    from volrend.scene import Sampling, Scene

    if args.scene:
        return render_scene_cli(args)
    if args.input is None:
        raise CLIError("render needs an INPUT volume or --scene FILE")
    if args.frames < 1:
        raise CLIError(f"--frames must be at least 1, got {args.frames}")
    if not 0.0 <= args.epsilon < 1.0:
        raise CLIError(f"--epsilon must be in [0, 1), got {args.epsilon}")
    out = Path(args.output)
    animated = out.suffix.lower() in (".gif", ".mp4")
    if animated and args.frames < 2:
        raise CLIError(f"{out}: .gif/.mp4 output needs --frames N with N >= 2")
    if not out.suffix:
        raise CLIError(f"{out}: the output needs a file extension (.png, .gif, .mp4 ...)")
    if not out.parent.exists() and str(out.parent):
        raise CLIError(f"output folder {out.parent} does not exist")
    preset = get_preset(args.preset)
    volume, _ = load_input(args)
    level, width = args.level, args.width
    classification = preset.classification_for(level, width)
    renderer = Renderer(volume)
    sampling = Sampling(step=args.step, epsilon=args.epsilon, method=args.method, interpolation=args.interpolation,
                        precision=args.precision, supersample_z=args.supersample_z, opacity_blur=args.opacity_blur)
    if args.progressive or args.adaptive or args.ray_mask:
        return render_adaptive_cli(args, out, volume, renderer, classification, preset, sampling)
    frames, stats = [], []
    angles = [args.azimuth + 360.0 * i / args.frames for i in range(args.frames)]
    iterator = angles
    if not args.quiet and args.frames > 1:
        from tqdm import tqdm

        iterator = tqdm(angles, desc="rendering", unit="frame", file=sys.stderr)
    last = None
    for i, az in enumerate(iterator):
        camera = orbit_camera(volume, azimuth=az, elevation=args.elevation, zoom=args.zoom,
                              perspective=args.perspective, view_angle=args.view_angle)
        scene = Scene(classification, camera, shading=preset.shading, image_size=args.size,
                      sampling=sampling, background=args.background)
        t = time.perf_counter()
        img = renderer.render(scene)
        ms = 1e3 * (time.perf_counter() - t)
        frames.append(img.to_uint8())
        s = img.stats
        stats.append({"frame": i, "azimuth": az, "ms": ms, "rays": s["rays"], "samples": s["samples"],
                      "samples_nonzero": s["samples_nonzero"], "cells": s["cells"], "stages": s["stages"]})
        last = img
    if animated:
        write_animation(out, frames, fps=args.fps)
        written = [out]
    elif args.frames == 1:
        written = [write_image(out, frames[0])]
    else:
        written = [write_image(p, f) for p, f in zip(frame_paths(out, args.frames), frames)]
    if args.cost_image:
        write_cost_images(args.cost_image, last)
    if args.stats_json:
        ms = [s["ms"] for s in stats]
        write_json(args.stats_json, {
            "input": str(args.input), "preset": preset.name, "size": list(args.size),
            "window": list(classification.window), "method": args.method, "step": args.step,
            "epsilon": args.epsilon,
            "frames": stats,
            "summary": {"frames": len(stats), "median_ms": float(np.median(ms)), "total_ms": float(np.sum(ms)),
                        "rays": int(sum(s["rays"] for s in stats)), "samples": int(sum(s["samples"] for s in stats)),
                        "samples_nonzero": int(sum(s["samples_nonzero"] for s in stats)),
                        "cells": int(sum(s["cells"] for s in stats))},
        })
    if not args.quiet:
        print(f"wrote {written[0]}" + (f" (+{len(written) - 1} more)" if len(written) > 1 else ""), file=sys.stderr)
    return 0


def render_scene_cli(args) -> int:
    """``render --scene FILE``: a scene file with meshes, lights and camera (thesis ch. 5)."""
    from volrend.output import write_image, write_json
    from volrend.render import Renderer
    from volrend.scenefile import load_scene_file

    if args.input is not None:
        raise CLIError("give either an INPUT volume or --scene FILE, not both")
    out = Path(args.output)
    if not out.suffix or out.suffix.lower() in (".gif", ".mp4"):
        raise CLIError(f"{out}: --scene renders one still image (.png, ...)")
    if not out.parent.exists() and str(out.parent):
        raise CLIError(f"output folder {out.parent} does not exist")
    sf = load_scene_file(args.scene)
    t = time.perf_counter()
    img = Renderer(sf.volume).render(sf.scene)
    ms = 1e3 * (time.perf_counter() - t)
    written = write_image(out, img.to_uint8())
    if args.stats_json:
        s = img.stats
        keep = ("rays", "samples", "samples_nonzero", "cells", "prepare_ms", "rays_ms", "total_ms", "stage_ms",
                "supersampled_pixels", "supersample_rays", "polygon_hits", "triangles", "bvh_nodes")
        write_json(args.stats_json, {"scene": str(args.scene), "size": list(sf.scene.image_size), "ms": ms,
                                     "polygon_method": sf.scene.polygon_rendering.method,
                                     "meshes": [m.name for m in sf.scene.polygons], "stages": s["stages"],
                                     **{k: s[k] for k in keep if k in s}})
    if not args.quiet:
        print(f"wrote {written}", file=sys.stderr)
    return 0


def render_adaptive_cli(args, out, volume, renderer, classification, preset, sampling) -> int:
    """``render --progressive`` / ``--adaptive`` / ``--ray-mask``: adaptive image sampling (ch. 4)."""
    from volrend.adaptive import AdaptiveSampler, default_schedule, ray_mask_image
    from volrend.camera import orbit_camera
    from volrend.output import frame_paths, write_image, write_json
    from volrend.scene import Scene

    if args.progressive and args.adaptive:
        raise CLIError("--progressive and --adaptive exclude each other")
    if not (args.progressive or args.adaptive):
        raise CLIError("--ray-mask needs --adaptive WMAX,WMIN,EPS or --progressive")
    if args.frames != 1 or out.suffix.lower() in (".gif", ".mp4"):
        raise CLIError("--progressive/--adaptive render one view to still images (no --frames, .gif or .mp4)")
    camera = orbit_camera(volume, azimuth=args.azimuth, elevation=args.elevation, zoom=args.zoom,
                          perspective=args.perspective, view_angle=args.view_angle)
    scene = Scene(classification, camera, shading=preset.shading, image_size=args.size,
                  sampling=sampling, background=args.background)
    sampler = AdaptiveSampler(renderer, scene)
    if args.adaptive:
        images = [sampler.frame(args.adaptive)]
        paths = [out]
        masks = [args.ray_mask] if args.ray_mask else []
    else:
        images = list(sampler.refine(default_schedule(*args.size)))
        paths = frame_paths(out, len(images))
        masks = frame_paths(args.ray_mask, len(images)) if args.ray_mask else []
    written = [write_image(p, img.to_uint8()) for p, img in zip(paths, images)]
    for p, img in zip(masks, images):
        write_image(p, ray_mask_image(img))
    if args.cost_image:
        write_cost_images(args.cost_image, images[-1])
    if args.stats_json:
        keep = ("frame", "wmax", "wmin", "eps", "rays_added", "rays_total", "pixels", "percent_rays",
                "incremental_ms", "elapsed_ms", "rays_ms", "bookkeeping_ms", "levels", "leaves", "interpolated",
                "complete", "samples", "samples_nonzero", "cells")
        write_json(args.stats_json, {
            "input": str(args.input), "preset": preset.name, "size": list(args.size),
            "window": list(classification.window), "method": args.method, "step": args.step,
            "epsilon": args.epsilon, "mode": "adaptive" if args.adaptive else "progressive",
            "progressive": [{k: img.stats[k] for k in keep} for img in images],
        })
    if not args.quiet:
        print(f"wrote {written[0]}" + (f" (+{len(written) - 1} more)" if len(written) > 1 else ""), file=sys.stderr)
    return 0


def write_cost_images(base, img):
    """Per-ray cost images like thesis figures 3.7-3.9, each scaled to its own maximum."""
    from volrend.output import write_image

    base = Path(base)
    stem = base.with_suffix("") if base.suffix else base
    names = ("samples", "nonzero", "cells")
    paths = []
    for c, name in enumerate(names):
        chan = img.counts[..., c].astype(np.float64)
        top = chan.max()
        gray = np.zeros(chan.shape, np.uint8) if top == 0 else np.rint(chan / top * 255).astype(np.uint8)
        paths.append(write_image(Path(f"{stem}_{name}.png"), gray))
    return paths


def cmd_bench(args) -> int:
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
    return bench.main_vtk(args)


def main(argv=None) -> int:
    """Entry point of the ``volrend`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handlers = {"render": cmd_render, "bench": cmd_bench}
    from volrend_app import info as info_cmd

    handlers["info"] = info_cmd.run
    from volrend_app import viewer as viewer_cmd

    handlers["view"] = viewer_cmd.run
    from volrend_app import batch as batch_cmd

    handlers["batch"] = batch_cmd.run
    try:
        return handlers[args.command](args)
    except VolrendError as exc:
        print(f"volrend: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("volrend: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
