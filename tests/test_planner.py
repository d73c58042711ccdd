"""The planner (DESIGN.md, thesis §2.4): after each parameter change, exactly the stages
whose inputs changed are recomputed, the others reused, and those the scene does not
call for skipped; ``Image.stats["stages"]`` says which, and ``Renderer.counters`` agrees.

Each row of ``CHANGES`` is (name, base scene options, change, stages that must be
recomputed); every other stage that ran for the base scene must be reused, and every
stage the base scene skipped stays skipped unless the row lists it.  ``lighting`` and
``shadow_lights`` are the cheap per-frame stages that turn the camera and the lights
into world directions: they recompute when those change, and their dependents
(colors, light buffers) only when the directions' values do.
"""

import numpy as np
import pytest

from volrend import polygons
from volrend.adaptive import render_adaptive
from volrend.camera import orbit_camera
from volrend import Renderer
from volrend.scene import (Light, PolygonRendering, RegionBoundaries, RegionOfInterest, Sampling, Scene,
                           Shading, Tissue)

from phantoms import sphere_phantom

VOL = sphere_phantom(20)
CLS = RegionBoundaries((Tissue(0, 0.0, 0.8), Tissue(50, 0.7, (1.0, 0.6, 0.3)), Tissue(100, 0.9, 1.0)),
                       gradient_scale=20.0)
CAM = orbit_camera(VOL, azimuth=20, elevation=10)
WORLD_LIGHT = Light(direction=(0.3, -0.5, 0.8), follow_camera=False)
MATTE = Shading(specular=0.0, lights=(WORLD_LIGHT,))          # no specular, fixed light: camera-independent colors
GLOSSY = Shading(specular=0.4, lights=(WORLD_LIGHT,))         # specular: colors follow the camera
SHADOWED = Shading(specular=0.0, lights=(Light(direction=(0.3, -0.5, 0.8), follow_camera=False, shadows=True),))
ROI = RegionOfInterest(box_min=(-1, -1, -1), box_max=(8, 8, 20), scale=0.0)
PLANE = polygons.plane(center=tuple(VOL.center), normal=(0, 0, 1), size=12.0, color=(0.2, 0.4, 1.0), opacity=0.8)

DATA_STAGES = {"gradient", "normal_codes", "opacity_lut", "opacity", "visible_voxels", "surface"}
# a window move recomputes everything after the gradient and before the rays' per-view stages
WINDOW_STAGES = {"opacity_lut", "opacity", "visible_voxels", "channels", "color_table", "surface", "color", "pyramid",
                 "bound_cells", "ray_bounds"}


def _scene(**kw):
    base = dict(classification=CLS, camera=CAM, shading=MATTE, image_size=(24, 20))
    base.update(kw)
    return Scene(**base)


def _camera_move(s):
    return s.replace(camera=s.camera.azimuth(25))


def _light_move(s):
    l = s.shading.lights[0]
    moved = Light(direction=(-0.6, 0.2, 0.7), color=l.color, follow_camera=False, shadows=l.shadows)
    return s.replace(shading=Shading(specular=s.shading.specular, lights=(moved,)))


CHANGES = [
    # name, base options, change, recomputed
    ("camera, no specular", {}, _camera_move, {"ray_bounds", "lighting"}),
    ("camera, specular", {"shading": GLOSSY}, _camera_move, {"ray_bounds", "lighting", "color", "specular"}),
    ("window level", {}, lambda s: s.replace(classification=CLS.with_window(60.0, 100.0)), WINDOW_STAGES),
    ("window width", {}, lambda s: s.replace(classification=CLS.with_window(CLS.window[0], 60.0)), WINDOW_STAGES),
    ("light direction, no shadows", {}, _light_move, {"lighting", "color"}),
    ("light direction, shadows", {"shading": SHADOWED}, _light_move,
     {"lighting", "shadow_lights", "light_buffer", "color"}),
    ("camera, shadows", {"shading": SHADOWED}, _camera_move, {"ray_bounds", "lighting", "shadow_lights"}),
    ("ROI move", {"roi": ROI}, lambda s: s.replace(roi=ROI.moved((2.0, 0.0, 0.0))), {"roi", "pyramid", "bound_cells", "ray_bounds"}),
    ("ROI added", {}, lambda s: s.replace(roi=ROI), {"roi", "pyramid", "bound_cells", "ray_bounds"}),
    ("image size", {}, lambda s: s.replace(image_size=(32, 28)), {"ray_bounds"}),
    ("depth cue on", {}, lambda s: s.replace(shading=Shading(specular=0.0, lights=(WORLD_LIGHT,), depth_cue=(1, 1))),
     {"depth_cue"}),
    ("specular on", {}, lambda s: s.replace(shading=GLOSSY), {"lighting", "color", "specular"}),
    ("specular off", {"shading": GLOSSY}, lambda s: s.replace(shading=MATTE), {"lighting", "color"}),
    ("opacity blur on", {}, lambda s: s.replace(sampling=Sampling(opacity_blur=0.8)),
     {"opacity_blur", "visible_voxels", "surface", "color", "pyramid", "bound_cells", "ray_bounds"}),
    ("supersample z on", {}, lambda s: s.replace(sampling=Sampling(supersample_z=2)),
     {"supersample", "gradient", "normal_codes", "value_blocks", "opacity_lut", "opacity", "visible_voxels", "surface", "color",
      "pyramid", "bound_cells", "ray_bounds"}),
    ("epsilon", {}, lambda s: s.replace(sampling=Sampling(epsilon=0.0)), set()),
    ("interpolation, precision", {}, lambda s: s.replace(sampling=Sampling(interpolation="nearest",
                                                                           precision="float64")), set()),
    ("brute force", {}, lambda s: s.replace(sampling=Sampling(method="brute")), set()),
    ("polygon move", {"polygons": (PLANE,), "polygon_rendering": PolygonRendering(method="scan")},
     lambda s: s.replace(polygons=(polygons.plane(center=tuple(VOL.center + [0, 0, 3.0]), normal=(0, 0, 1), size=12.0,
                                                  color=(0.2, 0.4, 1.0), opacity=0.8),)),
     {"polygons", "channels", "matte", "pyramid", "bound_cells", "ray_bounds", "color"}),  # scan-converted colors go "over" the volume's (§5.2.2)
    ("camera, polygons", {"polygons": (PLANE,), "polygon_rendering": PolygonRendering(method="scan")},
     _camera_move, {"ray_bounds", "lighting"}),
]


@pytest.mark.parametrize("name, base_kw, change, recomputed", CHANGES, ids=[c[0] for c in CHANGES])
def test_parameter_change_recomputes_exactly_what_it_invalidates(name, base_kw, change, recomputed):
    r = Renderer(VOL)
    base = _scene(**base_kw)
    first = r.render(base).stats["stages"]
    assert all(first[s] == "computed" for s in DATA_STAGES)
    before = r.counters.copy()
    after = r.render(change(base)).stats["stages"]
    for stage, status in after.items():
        if stage in ("rays", "adaptive"):
            continue
        if stage in recomputed:
            assert status == "computed", f"{name}: {stage} should be recomputed, got {status}"
        elif first.get(stage) == "skipped" or status == "skipped":
            # a stage the base scene did not call for stays out, unless the change calls for it
            assert status == "skipped" or stage in recomputed, f"{name}: {stage} {first.get(stage)} -> {status}"
        else:
            assert status == "reused", f"{name}: {stage} should be reused, got {status}"
    diff = {k for k in r.counters if r.counters[k] != before[k]}
    assert diff == set(recomputed), name


def test_the_same_scene_twice_reuses_everything():
    r = Renderer(VOL)
    s = _scene(shading=GLOSSY, roi=ROI)
    r.render(s)
    st = r.render(s).stats["stages"]
    assert {k for k, v in st.items() if v == "computed"} == {"rays"}


def test_stages_a_scene_does_not_call_for_are_skipped_and_not_allocated():
    r = Renderer(VOL)
    st = r.render(_scene(sampling=Sampling(method="brute"))).stats["stages"]
    skipped = {k for k, v in st.items() if v == "skipped"}
    assert {"supersample", "opacity_blur", "roi", "ray_bounds", "light_buffer", "polygons", "matte",
            "specular", "depth_cue", "adaptive"} <= skipped
    # nothing was computed or held for them
    assert not any(r.holds(s) for s in ("supersample", "opacity_blur", "roi", "ray_bounds", "light_buffer",
                                        "polygons", "matte"))
    assert r.counters["roi"] == r.counters["light_buffer"] == 0
    # brute force reads level 0 of the pyramid (its per-sample zero test), so it is built
    assert st["pyramid"] == "computed" and r.counters["pyramid"] == 1


def test_switching_a_stage_back_off_skips_it_again():
    r = Renderer(VOL)
    r.render(_scene(roi=ROI, sampling=Sampling(opacity_blur=0.5)))
    st = r.render(_scene()).stats["stages"]
    assert st["roi"] == "skipped" and st["opacity_blur"] == "skipped"
    assert st["opacity"] == "reused" and st["gradient"] == "reused"


def test_adaptive_sampling_reuses_the_full_frame_stages():
    # ch. 4 frames need only the rays they cast: after a full frame every stage is reused
    r = Renderer(VOL)
    s = _scene(image_size=(33, 33))
    full = r.render(s)
    assert full.stats["stages"]["adaptive"] == "skipped"  # every pixel ray-cast
    img = render_adaptive(r, s, 8, 2, 0.05)
    assert all(v in ("reused", "skipped") for k, v in img.stats["stages"].items() if k != "rays")
    assert img.stats["percent_rays"] < 100.0
    np.testing.assert_array_equal(img.rgba[img.ray_mask], full.rgba[img.ray_mask])
