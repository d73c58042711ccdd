"""Intensity projections against VTK's CPU ray caster: ``volrend bench vtk --blend mip``.

For each blend mode, a turntable of views at one image size is rendered by volrend
(cell skipping, and brute force) and by ``vtkFixedPointVolumeRayCastMapper`` with the
matching blend mode, the same camera, sample distance and trilinear interpolation, the
methods taking turns view by view over several passes so that the machine's drifts fall
on all alike.  Reported: the median milliseconds per frame, the ratios, and how far the
windowed gray images agree (mean and 99th-percentile absolute difference, full scale 1,
over the pixels either renders).
"""

from __future__ import annotations

import sys
import time

import numpy as np

BLENDS = ("mip", "minip", "average")
VTK_BLENDS = ("mip", "minip")  # the fixed-point mapper's blend modes (average: volrend's times only)
WINDOWS = {"mip": (900.0, 2200.0), "minip": (-500.0, 1500.0), "average": (-600.0, 900.0)}


def image_agreement(ours_gray: np.ndarray, vtk_gray: np.ndarray) -> dict:
    """Mean and 99th percentile of |ours - VTK| over the pixels either shows (gray > 0)."""
    shown = (ours_gray > 0) | (vtk_gray > 0)
    diff = np.abs(ours_gray - vtk_gray)[shown]
    if diff.size == 0:
        return {"mean": 0.0, "p99": 0.0, "pixels": 0}
    return {"mean": float(diff.mean()), "p99": float(np.percentile(diff, 99)), "pixels": int(diff.size)}


def compare(volume, blend, size=(512, 512), views=12, passes=3, threads=2):
    """Render a ``views``-view turntable of ``blend`` with volrend and VTK, in turns.

    Returns
    -------
    dict
        ``volrend_ms``, ``volrend_brute_ms``, ``vtk_ms`` (medians per frame), ``ratio``
        (VTK / volrend), ``ratio_brute``, ``agreement`` (of the first view), samples;
        for the average (no VTK mode), ``vtk_ms``, the ratios and ``agreement`` are None.
    """
    from volrend import Renderer, Sampling, Scene, orbit_camera
    from volrend.scene import RegionBoundaries, Tissue
    from volrend_app.vtkref import FixedPointReference

    level, width = WINDOWS[blend]
    cls = RegionBoundaries((Tissue(level - width / 2, 0.0, 1.0), Tissue(level + width / 2, 1.0, 1.0)),
                           window=(level, width))
    cams = [orbit_camera(volume, azimuth=360.0 * i / views, elevation=10.0) for i in range(views)]
    fast = Renderer(volume)
    brute = Renderer(volume)
    ref = None
    if blend in VTK_BLENDS:  # VTK's fixed-point mapper has no average mode
        ref = FixedPointReference(volume, size, min(volume.spacing), threads=threads)
        ref.set_projection(blend, (level, width))

    def scene(cam, method):
        return Scene(cls, cam, image_size=size, blend=blend, sampling=Sampling(method=method))

    fast.render(scene(cams[0], "pyramid"))  # compile and build the stages outside the timings
    brute.render(scene(cams[0], "brute"))
    if ref is not None:
        ref.render(cams[0])
    times = {"volrend": [], "brute": [], "vtk": []}
    samples = {"volrend": [], "brute": []}
    agreement = None
    for _ in range(passes):
        for cam in cams:
            t = time.perf_counter()
            img = fast.render(scene(cam, "pyramid"))
            times["volrend"].append(1e3 * (time.perf_counter() - t))
            samples["volrend"].append(img.stats.samples)
            t = time.perf_counter()
            bimg = brute.render(scene(cam, "brute"))
            times["brute"].append(1e3 * (time.perf_counter() - t))
            samples["brute"].append(bimg.stats.samples)
            if ref is None:
                continue
            vtk_rgba, ms = ref.render(cam)
            times["vtk"].append(ms)
            if agreement is None:
                agreement = image_agreement(img.rgba[..., 0], vtk_rgba[..., 0].astype(np.float64) / 255.0)
    med = {k: float(np.median(v)) if v else None for k, v in times.items()}
    return {"blend": blend, "size": list(size), "views": views, "passes": passes, "window": [level, width],
            "volrend_ms": med["volrend"], "volrend_brute_ms": med["brute"], "vtk_ms": med["vtk"],
            "ratio": med["vtk"] / med["volrend"] if ref is not None else None,
            "ratio_brute": med["vtk"] / med["brute"] if ref is not None else None,
            "samples_per_frame": float(np.median(samples["volrend"])),
            "brute_samples_per_frame": float(np.median(samples["brute"])), "agreement": agreement}


def main(args) -> int:
    """``volrend bench vtk --blend MODE[,MODE]``: the table, and ``--output`` JSON."""
    from volrend import data
    from volrend.registry import load_volume

    volume = data.load_ct_head() if args.input is None else load_volume(args.input)[0]
    blends = BLENDS if args.blend in (None, "all") else tuple(b.strip() for b in args.blend.split(","))
    results = []
    print(f"{'blend':8s} {'volrend ms':>11s} {'brute ms':>9s} {'VTK ms':>8s} {'VTK/volrend':>12s} "
          f"{'VTK/brute':>10s} {'mean |d|':>9s} {'p99 |d|':>8s}", file=sys.stderr)
    for blend in blends:
        res = compare(volume, blend, size=tuple(args.size), views=args.views, passes=args.passes)
        results.append(res)
        a = res["agreement"]
        if res["vtk_ms"] is None:
            print(f"{blend:8s} {res['volrend_ms']:11.1f} {res['volrend_brute_ms']:9.1f} {'n/a':>8s} {'n/a':>12s} "
                  f"{'n/a':>10s} {'n/a':>9s} {'n/a':>8s}   (VTK's fixed-point mapper has no average mode)",
                  file=sys.stderr)
            continue
        print(f"{blend:8s} {res['volrend_ms']:11.1f} {res['volrend_brute_ms']:9.1f} {res['vtk_ms']:8.1f} "
              f"{res['ratio']:11.2f}x {res['ratio_brute']:9.2f}x {a['mean']:9.4f} {a['p99']:8.4f}", file=sys.stderr)
    if args.output:
        from volrend.output import write_json

        write_json(args.output, {"projections": results})
    return 0


if __name__ == "__main__":  # pragma: no cover - a developer's shortcut
    import argparse

    p = argparse.ArgumentParser()
    p.add_argument("--blend", default="all")
    p.add_argument("--input", default=None)
    p.add_argument("--size", type=lambda t: tuple(int(v) for v in t.split("x")), default=(512, 512))
    p.add_argument("--views", type=int, default=12)
    p.add_argument("--passes", type=int, default=3)
    p.add_argument("--output", default=None)
    sys.exit(main(p.parse_args()))
