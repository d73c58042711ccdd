"""The layers of DESIGN.md hold: import-linter's contracts in pyproject.toml (the core
never imports the app or the plugins, the core's layers, no import cycles in a package)."""

import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_import_contracts_are_kept():
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")
    assert exe, "import-linter is part of the test extra"
    out = subprocess.run([exe, "--no-cache"], cwd=REPO, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "0 broken" in out.stdout


def test_a_stage_reads_only_stages_declared_before_it():
    from volrend.planner import Stage, StageGraph
    from volrend.stages import default_graph

    graph = default_graph()
    names = graph.names
    for stage in graph:
        assert all(names.index(i) < names.index(stage.name) for i in stage.inputs)
    try:
        StageGraph([Stage("b", lambda c: 0, inputs=("a",)), Stage("a", lambda c: 0)])
    except ValueError as exc:
        assert "must be registered before it" in str(exc)
    else:
        raise AssertionError("a stage reading a later stage must be refused")


def test_a_new_ray_family_needs_no_change_to_the_planner_or_the_renderer():
    """Register a family that reads only the pyramid (it marks the pixels whose ray meets
    an occupied level-0 cell): the planner computes what it reads, skips the rest
    (no gradient-free shortcut was written for it), and the renderer uses it."""
    import dataclasses

    import numpy as np

    from phantoms import sphere_phantom
    from volrend import Renderer, Scene, orbit_camera, rays
    from volrend.scene import RegionBoundaries, Tissue

    @dataclasses.dataclass(frozen=True)
    class OccupancyScene(Scene):
        pass

    class Occupancy(rays.RayFamily):
        name = "occupancy"
        stages = ("pyramid",)

        def applies(self, scene):
            return isinstance(scene, OccupancyScene)

        def inputs(self, renderer, scene, plan):
            return plan["pyramid"]

        def cast_into(self, renderer, scene, pyramid, pixels, rgba, depth, counts, scatter):
            occupied = float(pyramid.levels[-1].any())
            rows = pixels if scatter else np.arange(pixels.shape[0])
            rgba[rows] = occupied
            depth[rows] = np.inf
            counts[rows] = 0

    vol = sphere_phantom(16)
    cls = RegionBoundaries((Tissue(0, 0.0), Tissue(100, 1.0)), gradient_scale=30.0)
    scene = OccupancyScene(cls, orbit_camera(vol), image_size=(8, 6))
    rays.register(Occupancy())
    try:
        img = Renderer(vol).render(scene)
    finally:
        rays.unregister("occupancy")
    assert img.stats.ray_family == "occupancy"
    assert np.all(img.rgba == 1.0)
    st = img.stats.stages
    assert st["pyramid"] == "computed" and st["opacity"] == "computed" and st["gradient"] == "computed"
    # what the family does not read is neither computed nor held
    assert all(st[s] == "skipped" for s in ("color", "surface", "normal_codes", "ray_bounds", "lighting"))
    assert Renderer(vol).render(Scene(cls, orbit_camera(vol), image_size=(8, 6))).stats.ray_family == "composite"
