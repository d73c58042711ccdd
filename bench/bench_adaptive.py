"""Adaptive image sampling and progressive refinement (thesis ch. 4): tables 4.1-4.3.

Run from the repository root::

    .venv/bin/python bench/bench_adaptive.py            # tables of the default schedules
    .venv/bin/python bench/bench_adaptive.py --sweep    # the one-shot parameter sweep used
                                                        # to choose the default schedules
    .venv/bin/python bench/bench_adaptive.py --json out.json

For each volume and image size, the progressive schedule is run ``--repeats`` times,
interleaved with full (ch. 3 accelerated: pyramid + adaptive termination) renders of
the same scene; times are medians over the repeats, so the ratio of the first frame to
the full frame is measured side by side.  The per-voxel stages are computed once
before timing (the scene does not change), so the times are ray casting plus the
adaptive bookkeeping.  Errors are against the full render, over r, g, b in [0, 1]:
RMSE (full scale = 1) and the share of pixels where some channel is off by more than
1/255.  Prints Markdown.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from volrend.adaptive import AdaptiveSampler, as_schedule, default_schedule, image_error, progressive  # noqa: E402
from volrend.camera import orbit_camera  # noqa: E402
from volrend import Renderer  # noqa: E402
from volrend.scene import Isosurface, IsovalueContours, Scene  # noqa: E402

THESIS_41 = ((16, 2, 32 / 255), (8, 1, 32 / 255), (4, 1, 16 / 255), (1, 1, 0.0))


# --------------------------------------------------------------------------- data
def load_ct():
    from volrend.registry import get_preset, load_volume

    vol, _ = load_volume(ROOT / "sample_data" / "ct_head.vti")
    p = get_preset("ct-skin-bone")
    return "CT head (ct-skin-bone)", vol, p.classification, p.shading, dict(azimuth=30.0, elevation=10.0)


def load_density():
    """The 1jzv electron-density map with nested isovalue contours (thesis fig. 2.8 style)."""
    path = ROOT / "sample_data" / "1jzv.ccp4.gz"
    if not path.exists():
        path = ROOT.parent / "shared" / "data" / "1jzv.ccp4.gz"
    try:
        from volrend.registry import load_volume

        vol, _ = load_volume(path)
    except Exception:  # reader plugin not installed: read it with mrcfile directly
        import mrcfile

        from volrend.volume import Volume

        with mrcfile.open(path, permissive=True) as m:
            h = m.header
            # array axes (section, row, column) carry world axes maps, mapr, mapc (1=x, 2=y, 3=z)
            world = [int(h.maps) - 1, int(h.mapr) - 1, int(h.mapc) - 1]
            order = [world.index(a) for a in (2, 1, 0)]  # array axes for (z, y, x)
            data = np.transpose(np.asarray(m.data, dtype=np.float32), order)
            vs = m.voxel_size
            vol = Volume(data, spacing=(float(vs.x), float(vs.y), float(vs.z)), modality="EM")
    from volrend.scene import Shading

    try:
        from volrend.registry import get_preset

        p = get_preset("em-contours")
        cls, shading = p.classification, p.shading
        label = "1jzv density map (em-contours)"
    except Exception:
        sigma = float(vol.data.std())
        cls = IsovalueContours(surfaces=(Isosurface(1.5 * sigma, 0.3, 1.0, (0.4, 0.6, 1.0)),
                                         Isosurface(2.5 * sigma, 1.0, 1.0, (1.0, 0.5, 0.3))))
        shading = Shading()
        label = "1jzv density map (1.5σ, 2.5σ contours)"
    return label, vol, cls, shading, dict(azimuth=20.0, elevation=15.0)


def make_scene(vol, cls, shading, view, size):
    return Scene(cls, orbit_camera(vol, **view), shading=shading, image_size=(size, size))


# --------------------------------------------------------------------------- measurement
def median(xs):
    return float(np.median(np.asarray(xs, dtype=np.float64)))


def time_full(r, scene):
    t = time.perf_counter()
    img = r.render(scene)
    return 1e3 * (time.perf_counter() - t), img


def run_schedule(r, scene, schedule, repeats):
    """Per-frame statistics of the schedule, with the full-frame time side by side.

    Each repetition renders the full frame and then runs the whole schedule; times are
    medians over the repetitions, and each frame's share of the full-frame time is the
    median of the per-repetition ratios (elapsed / full frame of the same repetition).
    ``best`` ratios use the fastest run of each (the least disturbed by other load).
    """
    full_ms, frames_ms = [], []
    ref = r.render(scene)          # warm every stage and kernel
    list(progressive(r, scene, schedule))
    frames = None
    for _ in range(repeats):
        ms, ref = time_full(r, scene)
        full_ms.append(ms)
        frames = list(progressive(r, scene, schedule))
        frames_ms.append([(f.stats["incremental_ms"], f.stats["elapsed_ms"], f.stats["rays_ms"]) for f in frames])
    arr = np.asarray(frames_ms)    # (repeats, frames, 3)
    full = np.asarray(full_ms)
    rows = []
    for i, f in enumerate(frames):
        s = f.stats
        e = image_error(f.rgba, ref.rgba)
        rows.append({
            "frame": i, "wmax": s["wmax"], "wmin": s["wmin"], "eps": s["eps"],
            "rays": s["rays_total"], "added": s["rays_added"], "percent": s["percent_rays"],
            "incremental_ms": median(arr[:, i, 0]), "total_ms": median(arr[:, i, 1]),
            "rays_ms": median(arr[:, i, 2]),
            "ratio": median(arr[:, i, 1] / full), "best_ratio": float(arr[:, i, 1].min() / full.min()),
            "rmse": e["rmse"], "off_fraction": e["off_fraction"], "max_abs": e["max_abs"],
            "exact": bool(np.array_equal(f.rgba, ref.rgba)),
        })
    return {"full_ms": median(full_ms), "full_ms_all": full_ms, "frames": rows,
            "pixels": scene.image_size[0] * scene.image_size[1]}


def one_shot(r, scene, ref, step, repeats):
    ts = []
    img = None
    for _ in range(repeats):
        t = time.perf_counter()
        img = AdaptiveSampler(r, scene).frame(*step, copy=False)
        ts.append(1e3 * (time.perf_counter() - t))
    e = image_error(img.rgba, ref.rgba)
    return {"step": list(step), "ms": median(ts), "percent": img.stats["percent_rays"], "rmse": e["rmse"],
            "off_fraction": e["off_fraction"]}


# --------------------------------------------------------------------------- output
def eps255(eps):
    return "–" if eps == 0 else f"{eps * 255:.0f} ({eps:.3f})"


def table(title, res):
    lines = [f"**{title}** — full frame {res['full_ms']:.1f} ms ({res['pixels']} rays)", "",
             "| frame | rays | additional rays | % of total | total ms | incremental ms | % of full-frame time "
             "(fastest runs) | ωmax | ωmin | ε /255 (full scale) | RMSE, % of full scale | pixels off > 1/255 |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for f in res["frames"]:
        lines.append(
            f"| {f['frame'] + 1} | {f['rays']} | {f['added']} | {f['percent']:.1f} | {f['total_ms']:.1f} | "
            f"{f['incremental_ms']:.1f} | {100 * f['ratio']:.0f} ({100 * f['best_ratio']:.0f}) | {f['wmax']} | "
            f"{f['wmin']} | {eps255(f['eps'])} | {100 * f['rmse']:.2f} | {100 * f['off_fraction']:.1f} % |")
    last = res["frames"][-1]
    lines.append("")
    lines.append(f"Last frame identical to the full render (rgba, bit for bit): {'yes' if last['exact'] else 'NO'}.")
    return "\n".join(lines)


def sweep(cases, repeats):
    out = []
    grid = [(wmax, wmin, eps) for wmax in (8, 16, 32) for wmin in (1, 2, 4, 8) for eps in (0.03, 0.06, 0.1, 0.15)
            if wmin <= wmax]
    for label, vol, cls, shading, view, size in cases:
        r = Renderer(vol)
        scene = make_scene(vol, cls, shading, view, size)
        ref = r.render(scene)
        fulls = [time_full(r, scene)[0] for _ in range(repeats)]
        for step in grid:
            one_shot(r, scene, ref, step, 1)  # warm
            row = one_shot(r, scene, ref, step, repeats)
            fulls.append(time_full(r, scene)[0])
            row.update(case=f"{label} {size}²", size=size)
            out.append(row)
        full = median(fulls)
        for row in out:
            if row["case"] == f"{label} {size}²":
                row["full_ms"] = full
                row["ratio"] = row["ms"] / full
    return out


def sweep_table(rows):
    lines = ["| case | ωmax | ωmin | ε (full scale) | % rays | ms | % of full-frame time | RMSE % | off > 1/255 |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        w, m, e = r["step"]
        lines.append(f"| {r['case']} | {w} | {m} | {e:.2f} | {r['percent']:.1f} | {r['ms']:.1f} | "
                     f"{100 * r['ratio']:.0f} | {100 * r['rmse']:.2f} | {100 * r['off_fraction']:.1f} % |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sweep", action="store_true", help="one-shot parameter sweep (how the defaults were chosen)")
    ap.add_argument("--json", help="also write the raw results as JSON")
    ap.add_argument("--quick", action="store_true", help="CT head 512² only, 3 repeats")
    args = ap.parse_args(argv)
    repeats = 3 if args.quick else args.repeats

    import numba

    print(f"<!-- bench_adaptive.py on {platform.machine()}, {os.cpu_count()} CPUs, "
          f"numba {numba.__version__} with {numba.get_num_threads()} threads; medians of {repeats} -->\n")
    ct = load_ct()
    dens = None if args.quick else load_density()
    results = {}
    if args.sweep:
        cases = [ct + (512,), ct + (256,)] + ([] if dens is None else [dens + (256,), dens + (512,)])
        rows = sweep(cases, repeats)
        results["sweep"] = rows
        print(sweep_table(rows))
    else:
        runs = [(ct, 512, None), (ct, 256, None)]
        if dens is not None:
            runs += [(dens, 256, None), (dens, 256, THESIS_41), (dens, 512, None)]
        for (label, vol, cls, shading, view), size, sched in runs:
            r = Renderer(vol)
            scene = make_scene(vol, cls, shading, view, size)
            schedule = as_schedule(sched) if sched is not None else default_schedule(size, size)
            name = f"{label}, {size}×{size}, " + ("thesis table 4.1 schedule" if sched else "default schedule")
            res = run_schedule(r, scene, schedule, repeats)
            results[name] = res
            print(table(name, res))
            print()
        # the interactive frame: one shot at 512² on the CT head, as a viewer does it (one
        # sampler, reset per event), with the view unchanged and after camera moves
        label, vol, cls, shading, view = ct
        r = Renderer(vol)
        scene = make_scene(vol, cls, shading, view, 512)
        ref = r.render(scene)
        step = default_schedule(512, 512)[0]
        sampler = AdaptiveSampler(r, scene)
        same, full, moved, moved_full = [], [], [], []
        img = None
        for i in range(repeats + 1):
            full.append(time_full(r, scene)[0])
            t = time.perf_counter()
            img = sampler.reset(scene).frame(step, copy=False)
            same.append(1e3 * (time.perf_counter() - t))
        err = image_error(img.rgba, ref.rgba)
        pct = img.stats["percent_rays"]
        for i in range(repeats):
            sc2 = make_scene(vol, cls, shading, dict(view, azimuth=view["azimuth"] + 5.0 * (i + 1)), 512)
            t = time.perf_counter()
            sampler.reset(sc2).frame(step, copy=False)
            moved.append(1e3 * (time.perf_counter() - t))
            sc3 = make_scene(vol, cls, shading, dict(view, azimuth=view["azimuth"] - 5.0 * (i + 1)), 512)
            moved_full.append(time_full(r, sc3)[0])
        same, full = same[1:], full[1:]
        results["one_shot"] = {"step": step.as_tuple(), "same_view_ms": median(same), "full_ms": median(full),
                               "new_view_ms": median(moved), "new_view_full_ms": median(moved_full),
                               "rmse": err["rmse"], "percent": pct}
        print(f"One-shot frame {step.as_tuple()} at 512² on the CT head (one sampler, reset per frame): "
              f"{median(same):.1f} ms with the view unchanged, {100 * median(same) / median(full):.0f}% of a full "
              f"frame ({median(full):.1f} ms); RMSE {100 * err['rmse']:.2f} %, {pct:.1f} % of rays.  After a camera "
              f"move: {median(moved):.1f} ms (full frame {median(moved_full):.1f} ms); both include the per-voxel "
              f"stages the move invalidates (the head light follows the camera, so voxels are re-shaded).")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
