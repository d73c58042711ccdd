"""Two core versions' frames, side by side in interleaved blocks: ``python bench/interleave.py``.

Single timings on a shared machine move by 5-10 ms, more than the few per cent that
"nothing slower" is about.  This script keeps one warm process per version (the working
tree, and a git revision: by default the last commit before the stage-graph redesign)
and asks each in turn for a block of turntable frames, swapping the order every block.
It reports the median over blocks of the paired ratio of the block medians (new / base)
with its interquartile range: a version that is 3 % slower shows as 1.03 however the
machine's speed drifts during the run.

Each version runs from a copy of its packages with a numba cache of its own under
``--work`` (kept between runs: the first run compiles both).  Scenes: the CT head at
512², the ct-bone or ct-skin-bone preset, hierarchical enumeration (``--method brute``
for brute force), 12 views at 30° steps, elevation 10°.

Example::

    python bench/interleave.py --scene bone --blocks 40
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BASE = "af345f0"  # the core before the stage-graph redesign (issue 14)
# the repository's folders and the packages they install as (pyproject.toml's package-dir)
PACKAGES = {"volrend": "volrend", "app": "volrend_app", "plugins": "volrend_plugins",
            "sample_data": "volrend_sample_data"}

SERVER = r"""
import json, sys, time
try:
    from volrend import Renderer
except ImportError:  # the core before the redesign
    from volrend.render import Renderer
from volrend import data
from volrend.camera import orbit_camera
from volrend.scene import Sampling, Scene
from volrend_plugins.presets import CT_BONE, CT_SKIN_BONE
preset = {"bone": CT_BONE, "skin": CT_SKIN_BONE}[sys.argv[1]]
method = sys.argv[2]
volume = data.load_ct_head()
renderer = Renderer(volume)
cameras = [orbit_camera(volume, azimuth=30.0 * i, elevation=10.0) for i in range(12)]
def scene(camera):
    return Scene(preset.classification, camera, shading=preset.shading, image_size=(512, 512),
                 sampling=Sampling(method=method))
renderer.render(scene(cameras[0])); renderer.render(scene(cameras[1]))
print("ready", flush=True)
for line in sys.stdin:
    times = []
    for i in range(int(line)):
        start = time.perf_counter()
        renderer.render(scene(cameras[i % 12]))
        times.append(1e3 * (time.perf_counter() - start))
    print(json.dumps(times), flush=True)
"""


def export_tree(source: Path | None, revision: str | None, target: Path) -> None:
    """Copy the packages of the working tree (``source``) or of a git ``revision`` into
    ``target`` under their installed names."""
    if target.exists():
        shutil.rmtree(target)
    target.mkdir(parents=True)
    if revision is None:
        for folder, package in PACKAGES.items():
            shutil.copytree(source / folder, target / package, ignore=shutil.ignore_patterns("__pycache__"))
        return
    with tempfile.TemporaryDirectory() as scratch:
        archive = Path(scratch) / "tree.tar"
        subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(archive), revision, *PACKAGES], check=True)
        with tarfile.open(archive) as tar:
            tar.extractall(scratch, filter="data")
        for folder, package in PACKAGES.items():
            if (Path(scratch) / folder).is_dir():
                shutil.copytree(Path(scratch) / folder, target / package)


def start(packages: Path, cache: Path, scene: str, method: str, threads: int) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(packages), NUMBA_CACHE_DIR=str(cache), NUMBA_NUM_THREADS=str(threads),
               VOLREND_SAMPLE_DATA=str(ROOT / "sample_data"))  # where the core before the redesign looks
    process = subprocess.Popen([sys.executable, "-c", SERVER, scene, method], env=env, cwd=str(cache.parent),
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    if process.stdout.readline().strip() != "ready":
        raise SystemExit(f"interleave: the server for {packages} did not start")
    return process


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--base", default=BASE, help=f"git revision to compare against (default {BASE})")
    p.add_argument("--scene", choices=("bone", "skin"), default="bone")
    p.add_argument("--method", choices=("pyramid", "brute"), default="pyramid")
    p.add_argument("--blocks", type=int, default=40)
    p.add_argument("--frames", type=int, default=12, help="frames per block")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--work", default=os.path.join(tempfile.gettempdir(), "volrend-interleave"))
    args = p.parse_args(argv)
    work = Path(args.work)
    versions = {"base": (None, args.base), "new": (ROOT, None)}
    servers = {}
    for name, (source, revision) in versions.items():
        export_tree(source, revision, work / name / "pkgs")
        (work / name / "cache").mkdir(parents=True, exist_ok=True)
        servers[name] = start(work / name / "pkgs", work / name / "cache", args.scene, args.method, args.threads)
    medians = {name: [] for name in servers}
    try:
        for block in range(args.blocks):
            order = ("base", "new") if block % 2 == 0 else ("new", "base")
            for name in order:
                servers[name].stdin.write(f"{args.frames}\n")
                servers[name].stdin.flush()
                medians[name].append(float(np.median(json.loads(servers[name].stdout.readline()))))
    finally:
        for server in servers.values():
            server.stdin.close()
            server.wait()
    ratio = np.array(medians["new"]) / np.array(medians["base"])
    print(f"{args.scene} ({args.method}), {args.blocks} blocks of {args.frames} frames, {args.threads} threads: "
          f"base {args.base} {np.median(medians['base']):.2f} ms, new {np.median(medians['new']):.2f} ms; "
          f"new / base paired median {np.median(ratio):.3f} "
          f"(IQR {np.percentile(ratio, 25):.3f}-{np.percentile(ratio, 75):.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
