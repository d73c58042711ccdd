"""Benchmarks: volrend's ch. 2 and ch. 3 paths against VTK's CPU ray caster.

``volrend bench vtk`` renders turntables of the bundled head CT (bone; skin over
bone) and the electron-density map at three resolutions with

* brute force (ch. 2: every sample, no termination),
* hierarchical enumeration (§3.2.1, ε = 0),
* enumeration + adaptive termination (§3.2.2, ε = 0.05),
* ``vtkFixedPointVolumeRayCastMapper`` (2 threads, same image size, sample distance,
  linear interpolation, shading on, and volrend's own opacity volume as its input so
  that both cast through exactly the same opacities),

all in one process, side by side, and prints tables in the form of thesis tables
3.1–3.2 (samples drawn, samples with α > 0, median ms per frame, speed-ups).
"""

from __future__ import annotations

import json
import platform
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

METHODS = (("brute", "brute", 0.0), ("enumeration", "pyramid", 0.0), ("enum+term", "pyramid", 0.05))


def turntable(volume, views, elevation=0.0, zoom=1.0):
    """``views`` orbit cameras evenly spaced in azimuth around the volume."""
    from volrend.camera import orbit_camera

    return [orbit_camera(volume, azimuth=360.0 * i / views, elevation=elevation, zoom=zoom) for i in range(views)]


def resample(volume, factor):
    """The volume resampled by ``factor`` along each axis (trilinear, VTK)."""
    import vtk
    from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy

    from volrend.volume import Volume

    img = vtk.vtkImageData()
    nz, ny, nx = volume.shape
    img.SetDimensions(nx, ny, nz)
    img.SetSpacing(*volume.spacing)
    img.GetPointData().SetScalars(numpy_to_vtk(volume.data.ravel(), deep=True))
    rs = vtk.vtkImageResample()
    rs.SetInputData(img)
    rs.SetInterpolationModeToLinear()
    for axis in range(3):
        rs.SetAxisMagnificationFactor(axis, factor)
    rs.Update()
    out = rs.GetOutput()
    dx, dy, dz = out.GetDimensions()
    data = vtk_to_numpy(out.GetPointData().GetScalars()).reshape(dz, dy, dx)
    return Volume(data.copy(), spacing=out.GetSpacing(), origin=volume.origin, direction=volume.direction,
                  units=volume.units, modality=volume.modality, name=f"{volume.name} x{factor:g}")


def run_case(volume, classification, shading, size, views, with_vtk=True, threads=2, passes=3):
    """Median ms per frame and counters of each method on one turntable.

    The methods take turns turntable by turntable (brute force, enumeration,
    enumeration + termination, VTK, then again), ``passes`` times, so that the
    machine's drifts (a shared 2-core machine moves by up to 30%) fall on all of them
    alike, while each renders its views back to back as a user's turntable would (taking
    turns view by view instead leaves every frame's caches to another renderer).  Each
    volrend method has its own ``Renderer``, so each frame pays its own per-view shading
    and ray bounds.

    Returns a dict: method name → {ms, rays_ms, samples, samples_nonzero, cells}
    (medians over the frames), plus ``vtk`` → {ms} when ``with_vtk``.
    """
    from volrend import Renderer
    from volrend.scene import Sampling, Scene

    cams = turntable(volume, views)
    renderers = {}
    for name, method, eps in METHODS:
        renderer = Renderer(volume)
        scene0 = Scene(classification, cams[0], shading=shading, image_size=size,
                       sampling=Sampling(step=1.0, epsilon=eps, method=method))
        renderer.render(scene0)  # compile and build the data-only stages outside the timings
        renderers[name] = renderer
    ref = None
    if with_vtk:
        from volrend_app.vtkref import FixedPointReference

        r0 = renderers[METHODS[0][0]]
        alpha = r0.prepare(Scene(classification, cams[0], shading=shading,
                                 image_size=size)).inputs.alpha[1:-1, 1:-1, 1:-1]
        ref = FixedPointReference(volume, size, r0.reference_spacing, scalars=alpha, threads=threads)
        ref.set_opacity_identity(r0.reference_spacing)
        ref.set_shading(shading)
        ref.render(cams[0])  # first render builds VTK's gradient/normal tables
    frames = {name: {"ms": [], "rays_ms": [], "samples": [], "samples_nonzero": [], "cells": []}
              for name, _, _ in METHODS}
    vtk_ms = []
    for _ in range(passes):
        for name, method, eps in METHODS:
            f = frames[name]
            for cam in cams:
                scene = Scene(classification, cam, shading=shading, image_size=size,
                              sampling=Sampling(step=1.0, epsilon=eps, method=method))
                t = time.perf_counter()
                img = renderers[name].render(scene)
                f["ms"].append(1e3 * (time.perf_counter() - t))
                for key in ("rays_ms", "samples", "samples_nonzero", "cells"):
                    f[key].append(img.stats[key])
        if ref is not None:
            vtk_ms.extend(ref.render(cam)[1] for cam in cams)
    rows = {}
    for name, f in frames.items():
        rows[name] = {"ms": statistics.median(f["ms"]), "rays_ms": statistics.median(f["rays_ms"]),
                      "samples": int(statistics.median(f["samples"])),
                      "samples_nonzero": int(statistics.median(f["samples_nonzero"])),
                      "cells": int(statistics.median(f["cells"]))}
    if ref is not None:
        rows["vtk"] = {"ms": statistics.median(vtk_ms)}
    return rows


def _table(title, cases):
    lines = [f"### {title}", "",
             "| case | samples (brute) | samples α>0 | brute ms | enum ms | enum+term ms | VTK ms | "
             "brute/enum | brute/enum+term | VTK / enum+term | VTK / brute |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for label, rows in cases:
        b, e, t = rows["brute"]["ms"], rows["enumeration"]["ms"], rows["enum+term"]["ms"]
        v = rows.get("vtk", {}).get("ms")
        lines.append(
            f"| {label} | {rows['brute']['samples']:,} | {rows['brute']['samples_nonzero']:,} | {b:.0f} | {e:.0f} | "
            f"{t:.0f} | {'' if v is None else f'{v:.0f}'} | {b / e:.1f} | {b / t:.1f} | "
            f"{'' if v is None else f'{v / t:.1f}'} | {'' if v is None else f'{v / b:.2f}'} |")
    return "\n".join(lines)


def main_vtk(args) -> int:
    """``volrend bench vtk``: the ch. 3 tables and the VTK comparison."""
    from volrend import data
    from volrend.registry import get_preset

    size = tuple(args.size)
    views = int(args.views)
    ct = data.load_ct_head() if args.input is None else None
    if ct is None:
        from volrend.registry import load_volume

        ct, _ = load_volume(args.input)
    results = {"machine": platform.processor() or platform.machine(), "size": list(size), "views": views,
               "cases": {}}
    cases_ct = []
    for preset_name in ("ct-bone", "ct-skin-bone"):
        p = get_preset(preset_name)
        rows = run_case(ct, p.classification, p.shading, size, views, passes=args.passes)
        label = f"CT head {'x'.join(map(str, ct.dims))}, {preset_name}, {size[0]}x{size[1]}"
        cases_ct.append((label, rows))
        results["cases"][label] = rows
        print(label, json.dumps(rows), file=sys.stderr)
    # how cost grows: image side doubled, volume side doubled (bone)
    p = get_preset("ct-bone")
    half = resample(ct, 0.5)
    scaling = []
    for label, vol, sz in [(f"CT x0.5 ({'x'.join(map(str, half.dims))}), {size[0] // 2}²", half, (size[0] // 2, size[1] // 2)),
                           (f"CT x0.5, {size[0]}²", half, size),
                           (f"CT x1, {size[0] // 2}²", ct, (size[0] // 2, size[1] // 2))]:
        rows = run_case(vol, p.classification, p.shading, sz, views, passes=args.passes)
        scaling.append((label, rows))
        results["cases"][label] = rows
        print(label, json.dumps(rows), file=sys.stderr)
    scaling.append((cases_ct[0][0], cases_ct[0][1]))
    em = data.load_electron_density()
    pe = get_preset("em-contours")
    cases_em = []
    for factor in (1.0, 2.0, 3.0):
        vol = em if factor == 1.0 else resample(em, factor)
        rows = run_case(vol, pe.classification, pe.shading, size, views, passes=args.passes)
        label = f"EM map {'x'.join(map(str, vol.dims))} (x{factor:g}), {size[0]}x{size[1]}"
        cases_em.append((label, rows))
        results["cases"][label] = rows
        print(label, json.dumps(rows), file=sys.stderr)
    text = "\n\n".join([
        _table("CT head, 12-view turntable", cases_ct),
        _table("How cost grows (CT bone): image side and volume side doubled", scaling),
        _table("Electron-density map at three resolutions", cases_em),
    ])
    print(text)
    results["markdown"] = text
    if args.output:
        from volrend.output import write_json

        write_json(Path(args.output), results)
    return 0


def main_interactive(args) -> int:
    """``volrend bench interactive``: the viewer's cheap frames (thesis ch. 6).

    Drives :class:`ViewerController` as a user would — a rotation drag (2° per
    event), a window-knob drag (with the coarse preview volume, and without it: the
    exact full-volume path), a region-of-interest box drag and a light drag — and
    reports the median and 90th-percentile wall time of the interactive frame each
    event produces (the first step of the adaptive schedule, ch. 4), plus the first
    refinement frame after a window drag (the full volume's stages) and the time of
    the full refinement when the mouse stops.
    """
    from volrend import data
    from volrend_app.controller import ViewerController

    size = tuple(args.size)
    if args.input is None:
        vol = data.load_ct_head()
    else:
        from volrend.registry import load_volume

        vol, _ = load_volume(args.input)
    c = ViewerController(vol, size=size)
    exact = ViewerController(vol, size=size, preview=False)
    for ctl in (c, exact):
        ctl.interactive_frame()  # compile and build the data-only stages first
        ctl.refine_all()
    c.drag_window(1.0, 1.0)
    c.interactive_frame()  # ... and the preview volume's
    c.refine_all()
    events = int(args.views) * 2
    centre = vol.center
    half = 0.2 * vol.diagonal
    results = {}

    def timed(name, action, ctl=c):
        ms, cpu = [], []
        for i in range(events):
            action(ctl, i)
            t, t_cpu = time.perf_counter(), time.process_time()
            ctl.interactive_frame()
            ms.append(1e3 * (time.perf_counter() - t))
            cpu.append(1e3 * (time.process_time() - t_cpu))
        ms.sort()
        results[name] = {"median_ms": statistics.median(ms), "p90_ms": ms[int(0.9 * (len(ms) - 1))],
                         "cpu_ms": statistics.median(cpu), "events": len(ms)}

    def window(ctl, i):
        ctl.drag_window(4.0, -2.0 if i % 2 else 2.0)

    timed("rotate (2°/event)", lambda ctl, i: ctl.set_camera(ctl.camera.azimuth(2.0)))
    timed("window drag (preview)", window)
    timed("window drag (full volume, exact)", window, exact)
    timed("ROI box drag (preview)", lambda ctl, i: ctl.set_roi_box(centre - half + [2.0 * i, 0, 0],
                                                                   centre + half + [2.0 * i, 0, 0]))
    timed("light drag", lambda ctl, i: ctl.set_light_direction((np.cos(0.05 * i), -1.0, np.sin(0.05 * i))))
    c.drag_window(4.0, 2.0)
    c.interactive_frame()
    t, t_cpu = time.perf_counter(), time.process_time()
    c.refine_step(wait=False)
    results["first refinement after a window drag (full volume)"] = {
        "median_ms": 1e3 * (time.perf_counter() - t), "p90_ms": float("nan"),
        "cpu_ms": 1e3 * (time.process_time() - t_cpu), "events": 1}
    t, t_cpu = time.perf_counter(), time.process_time()
    c.refine_all()
    results["refine to full (after the last event)"] = {"median_ms": 1e3 * (time.perf_counter() - t),
                                                        "p90_ms": float("nan"),
                                                        "cpu_ms": 1e3 * (time.process_time() - t_cpu), "events": 1}
    lines = [f"### Interactive frames, {vol.name or 'volume'} {size[0]}x{size[1]}, preset {c.preset.name}", "",
             "| event | frames | median ms | 90th pct ms | CPU ms (all threads) |", "|---|---:|---:|---:|---:|"]
    for name, r in results.items():
        p90 = "" if r["p90_ms"] != r["p90_ms"] else f"{r['p90_ms']:.0f}"
        lines.append(f"| {name} | {r['events']} | {r['median_ms']:.0f} | {p90} | {r['cpu_ms']:.0f} |")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines += ["", f"load average {load:.1f} on {os.cpu_count()} cores while measured"]
    text = "\n".join(lines)
    print(text)
    if args.output:
        from volrend.output import write_json

        write_json(Path(args.output), {"size": list(size), "results": results, "markdown": text})
    return 0
