"""Accuracy versus time: what each fidelity knob buys and what it costs (issue 8).

``volrend bench accuracy`` renders the bundled CT head (``ct-bone``) and the 1jzv
electron-density map (``em-contours``) and sweeps, one knob at a time away from the
defaults, every setting that trades accuracy for time:

* sample step along the ray: 2, 1, 0.5, 0.25 reference voxels (eq. 5.1 corrects opacity),
* interpolation: nearest voxel, trilinear (ch. 2),
* adaptive termination ε: 0.2, 0.1, 0.05, 0.01, 0 (§3.2.2),
* adaptive image sampling: the one-shot frames of the default schedule (ch. 4),
* supersampling the data along the slice axis: ×2 linear, ×2 and ×4 cubic B-spline (§2.5),
* opacity blur: Gaussian σ = 0.5 and 1 voxel (§2.5),
* arithmetic of interpolation and compositing: float32, float64.

Each setting's frame time is the median over ``repeats`` passes of a few views of the
wall-clock time of :meth:`Renderer.render` (or :func:`render_adaptive`) at a new view,
with the per-volume stages already cached (an interactive frame: ray bounds, the
view-dependent shading table and the rays); the one-off cost of the stages the
setting adds (supersampling, blur) is reported apart.  Errors are against a reference
rendered with every knob at its most accurate: step 1/8, ε = 0, every pixel ray-cast,
float64, trilinear, data as given.  RMSE and maximum error are over r, g, b in units of
full scale (1 = 255 gray levels); "off" is the share of pixels where some channel differs
by more than 1/255.  The Pareto frontier (time, RMSE) is computed over all settings.
"""

from __future__ import annotations

import platform
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SECTION = "## Accuracy versus time (issue 8)"


@dataclass(frozen=True)
class Setting:
    """One point of the sweep: a knob, its value, and the Sampling / adaptive step it means."""

    knob: str
    label: str
    sampling: dict
    adaptive: tuple | None = None  # (wmax, wmin, eps) one-shot frame (ch. 4)
    default: bool = False


def settings(width: int, height: int) -> list:
    """The sweep, one knob at a time away from the defaults (the first entry)."""
    from volrend.adaptive import default_schedule

    out = [Setting("default", "default (step 1, ε 0.05, trilinear, float32)", {}, default=True)]
    for st in (2.0, 0.5, 0.25):
        out.append(Setting("step", f"step {st:g}", {"step": st}))
    out.append(Setting("interpolation", "nearest", {"interpolation": "nearest"}))
    for eps in (0.2, 0.1, 0.01, 0.0):
        out.append(Setting("epsilon", f"ε {eps:g}", {"epsilon": eps}))
    for s in default_schedule(width, height)[:-1]:
        out.append(Setting("adaptive", f"adaptive {s.wmax},{s.wmin},{s.eps:g}", {}, adaptive=(s.wmax, s.wmin, s.eps)))
    out.append(Setting("supersample", "z ×2 linear", {"supersample_z": 2, "supersample_method": "linear"}))
    out.append(Setting("supersample", "z ×2 cubic", {"supersample_z": 2}))
    out.append(Setting("supersample", "z ×4 cubic", {"supersample_z": 4}))
    for sigma in (0.5, 1.0):
        out.append(Setting("blur", f"blur σ {sigma:g}", {"opacity_blur": sigma}))
    out.append(Setting("precision", "float64", {"precision": "float64"}))
    # issue 20: classify after interpolating (its 'error' here is its difference from a
    # pre-classified reference; against ground truth see run_ground_truth)
    out.append(Setting("classification", "post", {"classification": "post"}))
    out.append(Setting("classification", "post + pre-integration", {"classification": "post", "preintegrated": True}))
    out.append(Setting("classification", "post + normals σ 1.5", {"classification": "post", "normal_smoothing": 1.5}))
    return out


REFERENCE = {"step": 0.125, "epsilon": 0.0, "precision": "float64", "interpolation": "trilinear"}


TIME_TOLERANCE = 0.05  # timings on the shared 2-core machine scatter by about ±5 %
ERROR_TOLERANCE = 1e-3  # RMSEs within 0.1 % of each other are the same image quality


def dominates(a, b, tol=TIME_TOLERANCE, err_tol=ERROR_TOLERANCE) -> bool:
    """True when point ``a = (time, error)`` beats ``b = (time, error)``.

    ``a`` must have no more error than ``b`` (within the relative ``err_tol``: float32
    and float64 rounding differ in the fifth digit of an RMSE) and be faster by more than
    the timing noise ``tol`` (relative).  Times within the noise count as equal, so the
    frontier does not hinge on jitter.
    """
    (ta, ea), (tb, eb) = a, b
    return ea <= eb * (1.0 + err_tol) and ta * (1.0 + tol) < tb


def pareto(points, tol=TIME_TOLERANCE) -> list:
    """Indices of the points of ``[(time, error), ...]`` no other point dominates (:func:`dominates`)."""
    return [i for i, p in enumerate(points)
            if not any(dominates(q, p, tol) for j, q in enumerate(points) if j != i)]


def _render(renderer, scene, setting):
    from volrend.adaptive import render_adaptive

    if setting.adaptive is not None:
        return render_adaptive(renderer, scene, *setting.adaptive)
    return renderer.render(scene)


def run_dataset(name, volume, preset, size, views, repeats, threads, log=sys.stderr):
    """Sweep every setting on one volume; returns a dict with the rows and the reference time."""
    import numba

    from volrend.adaptive import image_error
    from volrend.camera import orbit_camera
    from volrend import Renderer
    from volrend.scene import Sampling, Scene

    cams = [orbit_camera(volume, azimuth=30.0 + 360.0 * i / views, elevation=10.0) for i in range(views)]
    base = Scene(preset.classification, cams[0], shading=preset.shading, image_size=size)
    # the reference: all threads, it is not timed against anything
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    ref_renderer = Renderer(volume)
    t = time.perf_counter()
    reference = [ref_renderer.render(base.replace(camera=c, sampling=Sampling(**REFERENCE))).rgba for c in cams]
    ref_ms = 1e3 * (time.perf_counter() - t) / views
    del ref_renderer
    numba.set_num_threads(threads)
    rows = []
    for setting in settings(*size):
        renderer = Renderer(volume)
        sampling = Sampling(**setting.sampling)
        scenes = [base.replace(camera=c, sampling=sampling) for c in cams]
        t = time.perf_counter()
        renderer.prepare(scenes[0])  # the per-volume stages (compiles on a first run too)
        prep_ms = 1e3 * (time.perf_counter() - t)
        _render(renderer, scenes[-1], setting)  # warm: compile this kernel specialisation
        frame_ms, images = [], [None] * views
        for rep in range(repeats):
            for v, sc in enumerate(scenes):
                t = time.perf_counter()
                img = _render(renderer, sc, setting)
                frame_ms.append(1e3 * (time.perf_counter() - t))
                if rep == 0:
                    images[v] = img.rgba.copy()
        # second prepare timing without compilation: a fresh renderer, same stages
        fresh = Renderer(volume)
        t = time.perf_counter()
        fresh.prepare(scenes[0])
        prep_ms = 1e3 * (time.perf_counter() - t)
        del fresh
        err = image_error(np.concatenate(images, axis=0), np.concatenate(reference, axis=0))
        row = {"knob": setting.knob, "label": setting.label, "default": setting.default,
               "ms": statistics.median(frame_ms), "ms_min": min(frame_ms), "prep_ms": prep_ms,
               "rmse": err["rmse"], "max": err["max_abs"], "off": err["off_fraction"]}
        rows.append(row)
        print(f"{name}: {setting.label:42s} {row['ms']:8.1f} ms  rmse {100 * row['rmse']:.3f}%  "
              f"max {row['max']:.3f}  off {100 * row['off']:.2f}%", file=log)
    front = pareto([(r["ms"], r["rmse"]) for r in rows])
    for i, r in enumerate(rows):
        r["frontier"] = i in front
    return {"name": name, "volume": "x".join(map(str, volume.dims)), "preset": preset.name,
            "reference_ms": ref_ms, "rows": rows, "frontier": front}


def _fmt_err(v):
    return "0" if v == 0 else (f"{100 * v:.3f}" if v < 0.01 else f"{100 * v:.2f}")


def table(result) -> str:
    """Markdown table of one dataset's sweep."""
    lines = [f"**{result['name']}** ({result['volume']}, `{result['preset']}`) — reference "
             f"{result['reference_ms']:.0f} ms per frame (all threads)", "",
             "| knob | setting | ms per frame | one-off stage ms | RMSE, % of full scale | max error, % | "
             "pixels off > 1/255 | on the frontier |",
             "|---|---|---:|---:|---:|---:|---:|:---:|"]
    for r in sorted(result["rows"], key=lambda r: r["ms"]):
        name = f"**{r['label']}**" if r["default"] else r["label"]
        lines.append(f"| {r['knob']} | {name} | {r['ms']:.1f} | {r['prep_ms']:.0f} | {_fmt_err(r['rmse'])} | "
                     f"{100 * r['max']:.1f} | {100 * r['off']:.2f} % | {'●' if r['frontier'] else ''} |")
    return "\n".join(lines)


def default_place(result) -> str:
    """One sentence on where the default sits: its neighbours on the frontier."""
    rows = result["rows"]
    front = sorted(result["frontier"], key=lambda i: rows[i]["ms"])
    d = next(i for i, r in enumerate(rows) if r["default"])
    dr = rows[d]
    if d not in front:
        dom = [r["label"] for r in rows if r is not dr and dominates((r["ms"], r["rmse"]), (dr["ms"], dr["rmse"]))]
        return (f"{result['name']}: the default is NOT on the frontier (dominated by {', '.join(dom)}).")
    k = front.index(d)
    parts = [f"{result['name']}: the default is on the frontier, point {k + 1} of {len(front)} from the fastest"]
    # neighbours by what they trade: the fastest point that is more accurate, the most
    # accurate point that is faster (a frontier point slower *and* less accurate than the
    # default within the timing tolerance is neither)
    faster = [i for i in front if i != d and rows[i]["ms"] < dr["ms"]]
    better = [i for i in front if i != d and rows[i]["rmse"] < dr["rmse"]]
    if faster:
        f = rows[min(faster, key=lambda i: rows[i]["rmse"])]
        parts.append(f"the most accurate faster point, {f['label']}, saves {100 * (1 - f['ms'] / dr['ms']):.0f} % of "
                     f"the time for {f['rmse'] / max(dr['rmse'], 1e-12):.1f}× the RMSE")
    if better:
        f = rows[min(better, key=lambda i: rows[i]["ms"])]
        parts.append(f"the fastest more accurate point, {f['label']}, costs {f['ms'] / dr['ms']:.1f}× the time for "
                     f"{100 * (1 - f['rmse'] / max(dr['rmse'], 1e-12)):.0f} % less RMSE")
    return "; ".join(parts) + "."


MARKERS = {"default": ("*", "black"), "step": ("o", "tab:blue"), "interpolation": ("s", "tab:orange"),
           "epsilon": ("^", "tab:green"), "adaptive": ("D", "tab:red"), "supersample": ("v", "tab:purple"),
           "blur": ("P", "tab:brown"), "precision": ("X", "tab:gray"), "classification": ("h", "tab:olive")}


def plot(results, path) -> Path:
    """Error against time, one panel per dataset, one marker per knob, the frontier as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(6.2 * len(results), 4.8), squeeze=False)
    for ax, res in zip(axes[0], results):
        rows = res["rows"]
        floor = min([r["rmse"] for r in rows if r["rmse"] > 0], default=1e-6) / 3
        seen = set()
        for r in rows:
            m, c = MARKERS[r["knob"]]
            ax.scatter(r["ms"], max(r["rmse"], floor) * 100, marker=m, color=c, s=160 if r["default"] else 46,
                       zorder=3, edgecolors="black" if r["default"] else "none",
                       label=r["knob"] if r["knob"] not in seen else None)
            seen.add(r["knob"])
            ax.annotate(r["label"].split(" (")[0], (r["ms"], max(r["rmse"], floor) * 100), fontsize=6.5,
                        xytext=(4, 3), textcoords="offset points")
        front = sorted(res["frontier"], key=lambda i: rows[i]["ms"])
        envelope = np.minimum.accumulate([max(rows[i]["rmse"], floor) * 100 for i in front])
        ax.step([rows[i]["ms"] for i in front], envelope, where="post",
                color="black", lw=0.8, ls="--", zorder=2, label="Pareto frontier")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("ms per frame (new view, 1 thread)")
        ax.set_ylabel("RMSE vs reference, % of full scale")
        ax.set_title(f"{res['name']} ({res['volume']}, {res['preset']})", fontsize=10)
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.legend(fontsize=7, loc="lower left")
    fig.suptitle("Accuracy versus time: each knob swept away from the default (★)", fontsize=11)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def markdown(results, args_line, size, views, repeats, threads, plot_path) -> str:
    """The RESULTS.md section: how it was measured, the tables, the default's place."""
    intro = (f"`{args_line}` — {size[0]}×{size[1]} images, {views} views (azimuth 30° + k·{360 // views}°, "
             f"elevation 10°), {repeats} passes, medians; {threads} thread(s) for the timed frames on "
             f"{platform.processor() or platform.machine()} (2 cores shared with other work: ±10 % noise). "
             "Each knob is moved alone away from the defaults. The time is that of a frame at a new view with the "
             "per-volume stages cached (ray bounds, the view-dependent shading table, the rays; for adaptive "
             "sampling the rays it casts and the interpolation); 'one-off stage ms' is the time of all the stages "
             "a first frame of that setting runs (supersampling and blurring add to it). The reference renders every "
             "knob at its most accurate: step 1/8, ε = 0, every pixel ray-cast, float64 arithmetic, trilinear, "
             "the data as given. Supersampling and blurring change the data the rays see, and post-classification "
             "classifies the interpolated data instead of interpolating classified voxels, so their 'error' is how much "
             "they change the image, not a loss of accuracy against a truth we have (for that see the ground-truth "
             "section below); they are in the plot for their cost. The frontier (●) is the set of settings that no other setting beats: no more RMSE (within 0.1 %) and faster "
             f"by more than the {100 * TIME_TOLERANCE:.0f} % timing noise (times closer than that count as equal).")
    parts = [SECTION, "", intro, "", f"![accuracy versus time]({Path(plot_path).name})", ""]
    for res in results:
        parts += [table(res), ""]
    parts += ["Where the default sits:", ""]
    parts += [f"* {default_place(res)}" for res in results]
    return "\n".join(parts) + "\n"


def replace_section(path: Path, text: str, section: str = SECTION) -> None:
    """Put ``text`` in place of the ``section`` of ``path`` (appended when absent), leaving the rest alone."""
    path = Path(path)
    old = path.read_text() if path.exists() else ""
    start = old.find(section)
    if start < 0:
        new = old.rstrip("\n") + ("\n\n" if old else "") + text
    else:
        nxt = old.find("\n## ", start + len(section))
        tail = "" if nxt < 0 else old[nxt + 1:]
        new = old[:start] + text + ("\n" + tail if tail else "")
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(new)
    tmp.replace(path)


def main(args) -> int:
    """``volrend bench accuracy``."""
    from volrend import data
    from volrend.registry import get_preset

    size = tuple(args.size)
    views = int(args.views)
    repeats = int(getattr(args, "repeats", 5))
    threads = int(getattr(args, "threads", 1))
    if views < 1 or repeats < 1 or threads < 1:
        from volrend_app.inputs import CLIError

        raise CLIError("--views, --repeats and --threads must be at least 1")
    cases = [("CT head", data.load_ct_head() if args.input is None else None, "ct-bone"),
             ("1jzv density map", data.load_electron_density(), "em-contours")]
    if args.input is not None:
        from volrend.registry import load_volume

        cases[0] = ("input volume", load_volume(args.input)[0], "ct-bone")
    results = [run_dataset(name, vol, get_preset(preset), size, views, repeats, threads)
               for name, vol, preset in cases]
    plot_path = Path(getattr(args, "plot", None) or "bench/accuracy.png")
    plot(results, plot_path)
    line = (f"volrend bench accuracy --size {size[0]}x{size[1]} --views {views} --repeats {repeats} "
            f"--threads {threads}")
    text = markdown(results, line, size, views, repeats, threads, plot_path)
    truth_rows = run_ground_truth((128, 128), repeats, threads)
    real_rows = run_real_data(size, views, min(repeats, 3), threads)
    truth_text = (ground_truth_markdown(truth_rows, (128, 128), repeats, threads)
                  + real_data_markdown(real_rows, size, views, min(repeats, 3), threads))
    print(text)
    print(truth_text)
    if getattr(args, "results", None):
        replace_section(Path(args.results), text)
        replace_section(Path(args.results), truth_text, GROUND_TRUTH_SECTION)
    if args.output:
        from volrend.output import write_json

        write_json(Path(args.output), {"size": list(size), "views": views, "repeats": repeats, "threads": threads,
                                       "results": results, "ground_truth": truth_rows, "real_data": real_rows,
                                       "markdown": text + "\n" + truth_text})
    ok = all(next(r for r in res["rows"] if r["default"])["frontier"] for res in results)
    print("defaults on the frontier: " + ("yes" if ok else "NO"), file=sys.stderr)
    return 0


# ------------------------------------------------------------------ ground truth (issue 20)

GROUND_TRUTH_SECTION = "## Accuracy against ground truth (issue 20)"
GROUND_TRUTH_SPACINGS = ((1.0, 1.0, 1.5), (1.0, 1.0, 3.0))


def ground_truth_settings(slice_spacing=1.5) -> list:
    """The image-quality knobs measured against the analytic images: (label, Sampling
    kwargs); the normals' smoothing is one slice spacing."""
    return [("pre (default)", {}),
            ("post", {"classification": "post"}),
            ("post + pre-integration", {"classification": "post", "preintegrated": True}),
            ("post + jitter", {"classification": "post", "jitter": True}),
            ("pre + jitter", {"jitter": True}),
            ("post, step 2", {"classification": "post", "step": 2.0}),
            ("post, step 2 + jitter", {"classification": "post", "step": 2.0, "jitter": True}),
            ("post, step 2 + pre-integration", {"classification": "post", "step": 2.0, "preintegrated": True}),
            ("post + normals σ = slice", {"classification": "post", "normal_smoothing": float(slice_spacing)}),
            ("post + z ×2 cubic", {"classification": "post", "supersample_z": 2}),
            ("pre, z ×3 cubic", {"supersample_z": 3}),
            ("pre, step 1/8, ε 0 (today's reference)", {"step": 0.125, "epsilon": 0.0})]


def run_ground_truth(size=(128, 128), repeats=5, threads=1, names=None, log=sys.stderr) -> list:
    """Each phantom on each anisotropic grid: every setting's error against the analytic
    image (RMSE, maximum, terracing; full scale = 1) and its frame time (median of
    ``repeats`` frames at a new view with the per-volume stages cached, one thread)."""
    import numba

    from volrend import Renderer
    from volrend.scene import Sampling
    from volrend_app import ground_truth as gt

    numba.set_num_threads(threads)
    rows = []
    for name, phantom in gt.phantoms().items():
        if names and name not in names:
            continue
        for spacing in GROUND_TRUTH_SPACINGS:
            scanned = phantom.scanned(spacing)
            volume = scanned.volume(spacing)
            cams = [gt.side_camera(scanned, azimuth=a, size=size) for a in (30.0, 75.0)]
            truths = [gt.analytic_image(scanned, volume, c, size=size) for c in cams]
            frequency = gt.terrace_frequency(volume, cams[0], size[1])
            setups = []
            for label, kwargs in ground_truth_settings(spacing[2]):
                renderer = Renderer(volume)
                scenes = [gt.isosurface_scene(scanned, c, size=size, sampling=Sampling(**kwargs)) for c in cams]
                images = [renderer.render(s).rgba[..., 0] for s in scenes]  # compiles and caches the stages
                setups.append((label, renderer, scenes, images, [], []))
            # side by side: each pass renders every setting once, so load on the shared
            # machine falls on all alike; CPU time (all threads) is the less noisy clock
            for rep in range(repeats):
                for label, renderer, scenes, images, wall, cpu in setups:
                    for s in scenes:
                        t, c = time.perf_counter(), time.process_time()
                        renderer.render(s)
                        cpu.append(1e3 * (time.process_time() - c))
                        wall.append(1e3 * (time.perf_counter() - t))
            base_cpu = None
            for label, renderer, scenes, images, wall, cpu in setups:
                errs = [gt.image_errors(i, tr, frequency) for i, tr in zip(images, truths)]
                cpu_ms = statistics.median(cpu)
                base_cpu = cpu_ms if base_cpu is None else base_cpu
                row = {"phantom": name, "spacing": "×".join(f"{s:g}" for s in spacing), "label": label,
                       "ms": statistics.median(wall), "cpu_ms": cpu_ms, "time_ratio": cpu_ms / base_cpu,
                       "rmse": float(np.mean([e["rmse"] for e in errs])),
                       "max": float(np.max([e["max"] for e in errs])),
                       "terrace": float(np.mean([e["terrace"] for e in errs]))}
                rows.append(row)
                print(f"{name} {row['spacing']}: {label:42s} {cpu_ms:7.1f} ms CPU ({row['time_ratio']:.2f}×)  rmse "
                      f"{100 * row['rmse']:.2f}%  terrace {100 * row['terrace']:.2f}%  max {100 * row['max']:.0f}%",
                      file=log)
    return rows


def ground_truth_markdown(rows, size, repeats, threads) -> str:
    """The RESULTS.md section for :func:`run_ground_truth`."""
    intro = (f"Analytic phantoms (`volrend_app.ground_truth`: sphere, torus, 3 mm shell, slanted 6 mm plate, a skull "
             f"of nested ellipsoidal shells under soft tissue; values 0-1000, edges blurred by a scanner profile at "
             f"least half a voxel wide per axis) sampled on 1×1×1.5 and 1×1×3 mm grids, rendered at {size[0]}×{size[1]} "
             f"(0.5 mm pixels), two views (azimuth 30° and 75°, elevation 0: the slices project onto image rows), "
             f"against the exact image of the continuous object (first isovalue crossing by bisection, exact normal, "
             f"the same lighting). The scene is an opaque white solid above the isovalue (ramp over 1 % below it), "
             f"so as step and grid refine volrend converges to the analytic image. Errors in % of full scale: RMSE, "
             f"maximum, and the terracing measure (RMS of the error in a ±20 % band around the slice frequency and "
             f"its harmonics, per image column). Times: CPU ms per frame (all threads; {threads} thread(s)), median "
             f"of {repeats} passes over the settings side by side, the per-volume stages cached; '× pre' is that "
             f"time over the default's on the same phantom and grid.")
    lines = [GROUND_TRUTH_SECTION, "", intro, "",
             "| phantom | grid mm | setting | CPU ms per frame | × pre | RMSE % | terracing % | max % |",
             "|---|---|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['phantom']} | {r['spacing']} | {r['label']} | {r['cpu_ms']:.1f} | {r['time_ratio']:.2f} | "
                     f"{100 * r['rmse']:.2f} | {100 * r['terrace']:.2f} | {100 * r['max']:.0f} |")
    by = {}
    for r in rows:
        by.setdefault(r["label"], []).append(r)
    pre = by[ground_truth_settings()[0][0]]
    lines += ["", "Over all phantoms and grids (geometric means against the default):", ""]
    for label, rs in by.items():
        ratio = float(np.exp(np.mean([np.log(max(r["rmse"], 1e-9) / max(p["rmse"], 1e-9)) for r, p in zip(rs, pre)])))
        tratio = float(np.exp(np.mean([np.log(r["time_ratio"]) for r in rs])))
        terr = float(np.exp(np.mean([np.log(max(r["terrace"], 1e-9) / max(p["terrace"], 1e-9))
                                     for r, p in zip(rs, pre)])))
        lines.append(f"* {label}: RMSE {ratio:.2f}×, terracing {terr:.2f}×, time {tratio:.2f}× the default's")
    return "\n".join(lines) + "\n"


REAL_DATA_CASES = (("CT head", "ct-head", "ct-bone"), ("CT head", "ct-head", "ct-skin-bone"),
                   ("1jzv density map", "electron-density", "em-contours"))
REAL_DATA_SETTINGS = (("pre (default)", {}), ("post", {"classification": "post"}),
                      ("post + pre-integration", {"classification": "post", "preintegrated": True}),
                      ("post + jitter", {"classification": "post", "jitter": True}),
                      ("post + normals σ 1.5", {"classification": "post", "normal_smoothing": 1.5}))


def run_real_data(size=(512, 512), views=3, repeats=3, threads=1, log=sys.stderr) -> list:
    """The post-classification settings on the bundled CT and density map (no ground
    truth): CPU ms per frame side by side, and the RMSE against a step-1/8, ε-0 reference
    of the same classification order and of pre-classification."""
    import numba

    from volrend import Renderer, data
    from volrend.adaptive import image_error
    from volrend.camera import orbit_camera
    from volrend.registry import get_preset
    from volrend.scene import Sampling, Scene

    rows = []
    for name, sample, preset_name in REAL_DATA_CASES:
        volume = {"ct-head": data.load_ct_head, "electron-density": data.load_electron_density}[sample]()
        preset = get_preset(preset_name)
        cams = [orbit_camera(volume, azimuth=30.0 + 360.0 * i / views, elevation=10.0) for i in range(views)]
        base = Scene(preset.classification, cams[0], shading=preset.shading, image_size=size)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        refs = {}
        for order in ("pre", "post"):
            renderer = Renderer(volume)
            refs[order] = [renderer.render(base.replace(camera=c, sampling=Sampling(
                step=0.125, epsilon=0.0, classification=order))).rgba for c in cams]
        numba.set_num_threads(threads)
        setups = []
        for label, kwargs in REAL_DATA_SETTINGS:
            renderer = Renderer(volume)
            scenes = [base.replace(camera=c, sampling=Sampling(**kwargs)) for c in cams]
            images = [renderer.render(s).rgba.copy() for s in scenes]
            setups.append((label, kwargs, renderer, scenes, images, []))
        for _ in range(repeats):
            for label, kwargs, renderer, scenes, images, cpu in setups:
                for s in scenes:
                    c = time.process_time()
                    renderer.render(s)
                    cpu.append(1e3 * (time.process_time() - c))
        base_ms = statistics.median(setups[0][5])
        for label, kwargs, renderer, scenes, images, cpu in setups:
            own = refs["post" if kwargs.get("classification") == "post" else "pre"]
            ms = statistics.median(cpu)
            row = {"case": f"{name} {preset_name}", "label": label, "cpu_ms": ms, "ratio": ms / base_ms,
                   "rmse_own": image_error(np.concatenate(images), np.concatenate(own))["rmse"],
                   "rmse_pre": image_error(np.concatenate(images), np.concatenate(refs["pre"]))["rmse"]}
            rows.append(row)
            print(f"{row['case']}: {label:28s} {ms:7.1f} ms CPU ({row['ratio']:.2f}×)  rmse own "
                  f"{100 * row['rmse_own']:.2f}%  vs pre {100 * row['rmse_pre']:.2f}%", file=log)
    return rows


def real_data_markdown(rows, size, views, repeats, threads) -> str:
    """The real-data part of the ground-truth section."""
    lines = ["", f"Real data, where there is no ground truth: the same settings at {size[0]}×{size[1]}, {views} views "
             f"(azimuth 30° + k·{360 // views}°, elevation 10°), {repeats} passes side by side, CPU ms per frame with "
             f"{threads} thread(s), per-volume stages cached. 'RMSE vs own reference' is against the same "
             "classification order at step 1/8, ε 0 (the sampling error of the path); 'vs pre reference' against "
             "pre-classification at step 1/8 (how much the picture changes, not an error).", "",
             "| data, preset | setting | CPU ms per frame | × pre | RMSE vs own reference % | vs pre reference % |",
             "|---|---|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['label']} | {r['cpu_ms']:.1f} | {r['ratio']:.2f} | "
                     f"{100 * r['rmse_own']:.2f} | {100 * r['rmse_pre']:.2f} |")
    lines += ["", "The bundled CT at the default step, pre / post / post + pre-integration / post + jitter / post + "
              "normals smoothed over 1.5 mm (`python bench/make_quality_figure.py`): the vertex's contour rings go with "
              "the smoothed normals; post-classification alone keeps them (they come from the normals, central "
              "differences across 1.5 mm slices, not from the classification order).", "",
              "![CT quality](quality.png)", ""]
    return "\n".join(lines)
