"""Chapter 5 timings in the form of the thesis' §5.6 comparison: hybrid ray tracer vs 3-D scan conversion.

The figure 5.11 scene (``sample_data/scenes/ct_treatment.toml``: CT head, tumour sphere,
treatment beam, region of interest) at 512x512, rendered by both methods, without and
with shadows (a light-strength buffer for one light) and textures (a projected grid
through that light; a checkerboard-textured backdrop plane for the hybrid ray tracer).
For each variant: the preprocessing a new scene costs (fresh renderer: shading and
classification, polygons, pyramid, light buffer), the frame time, and the frame time
after a camera move (every per-voxel stage reused).  Medians of ``--repeats`` runs.

    .venv/bin/python bench/bench_ch5.py [--repeats 3] [--size 512]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from volrend import polygons as P
from volrend.camera import orbit_camera
from volrend import Renderer
from volrend.scene import Light, ProjectedTexture
from volrend.scenefile import load_scene_file

REPO = Path(__file__).resolve().parents[1]
PRE = ("gradient", "opacity_lut", "opacity", "visible_voxels", "roi", "surface", "color")


def variants(sf):
    base = sf.scene
    key = Light(direction=(-0.5, -0.6, 1.0), color=0.9, follow_camera=False)
    fill = Light(direction=(0.3, 0.2, 1.0), color=0.35, follow_camera=True)
    grid = ProjectedTexture(P.grid_texture(256, cells=8), size=200.0)
    c = sf.volume.center
    backdrop = P.plane(c + np.array([0.0, 60.0, 0.0]), (0, 1, 0), 200.0, color=(0.9, 0.9, 0.9),
                       texture=P.checker_texture(64, cells=8), repeat=6.0, name="backdrop")
    plain = base.shading
    out = [("volume only", replace(base, polygons=()))]
    for method in ("hybrid", "scan"):
        pr = replace(base.polygon_rendering, method=method)
        sc = replace(base, polygon_rendering=pr)
        out.append((f"{method}", replace(sc, shading=replace(plain, lights=(key, fill)))))
        out.append((f"{method} + shadows", replace(sc, shading=replace(plain, lights=(replace(key, shadows=True), fill)))))
        tex_light = replace(key, shadows=True, texture=grid)
        tex_scene = replace(sc, shading=replace(plain, lights=(tex_light, fill)))
        if method == "hybrid":
            tex_scene = replace(tex_scene, polygons=base.polygons + (backdrop,))
        out.append((f"{method} + shadows + textures", tex_scene))
    return out


def run(scene, volume, repeats):
    pre, frame, moved, stats = [], [], [], None
    for _ in range(repeats):
        r = Renderer(volume)
        img = r.render(scene)
        stats = img.stats
        pre.append(stats["prepare_ms"])
        frame.append(stats["rays_ms"])
        t = time.perf_counter()
        img2 = r.render(replace(scene, camera=orbit_camera(volume, azimuth=55, elevation=15)))
        moved.append(1e3 * (time.perf_counter() - t))
        assert img2.stats["stages"].get("light_buffer") in ("reused", "skipped")
    st = stats["stage_ms"]
    return {
        "prepare": float(np.median(pre)), "frame": float(np.median(frame)), "moved": float(np.median(moved)),
        "shade_classify": sum(st.get(k, 0.0) for k in PRE), "polygons": st.get("polygons", 0.0) + st.get("matte", 0.0),
        "pyramid": st.get("pyramid", 0.0) + st.get("ray_bounds", 0.0), "light_buffer": st.get("light_buffer", 0.0),
        "rays": stats["rays"], "pixels": scene.image_size[0] * scene.image_size[1],
        "supersampled": stats.get("supersampled_pixels", 0), "triangles": sum(m.n_triangles for m in scene.polygons),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--size", type=int, default=512)
    args = ap.parse_args(argv)
    sf = load_scene_file(REPO / "sample_data" / "scenes" / "ct_treatment.toml", size=(args.size, args.size))
    # warm the compiled kernels once (numba caches them on disk, but the first call loads them)
    for _, sc in variants(sf):
        Renderer(sf.volume).render(replace(sc, image_size=(32, 32)))
    print("| variant | triangles | preprocessing ms (shade+classify / polygons / pyramid / light buffer) "
          "| frame ms | frame after camera move ms | rays per pixel | supersampled pixels |")
    print("|---|---:|---|---:|---:|---:|---:|")
    for name, sc in variants(sf):
        res = run(sc, sf.volume, args.repeats)
        print(f"| {name} | {res['triangles']} | {res['prepare']:.0f} ({res['shade_classify']:.0f} / {res['polygons']:.0f} / "
              f"{res['pyramid']:.0f} / {res['light_buffer']:.0f}) | {res['frame']:.0f} | {res['moved']:.0f} | "
              f"{res['rays'] / res['pixels']:.3f} | {res['supersampled']} |", flush=True)


if __name__ == "__main__":
    main()
