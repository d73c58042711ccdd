"""Region-of-interest opacity scaling (§2.4, figures 2.13-2.14)."""

import numpy as np
import pytest

from volrend._kernels.roi import region_weight
from volrend.camera import Camera, orbit_camera
from volrend.errors import SceneError
from volrend import Renderer
from volrend.scene import (RegionBoundaries, RegionOfInterest, Sampling, Scene, Shading, Tissue)
from volrend.volume import Volume


def _two_balls():
    n = 40
    zz, yy, xx = np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij")
    a = np.sqrt((xx - 11) ** 2 + (yy - 20) ** 2 + (zz - 20) ** 2)
    b = np.sqrt((xx - 29) ** 2 + (yy - 20) ** 2 + (zz - 20) ** 2)
    data = 100.0 / (1 + np.exp((a - 6) * 4)) + 100.0 / (1 + np.exp((b - 6) * 4))
    return data.astype(np.float32)


CLS = RegionBoundaries((Tissue(0, 0.0), Tissue(50, 0.8, (1, 0.6, 0.4)), Tissue(100, 1.0, 1.0)), gradient_scale=20.0)


def _scene(vol, roi=None, az=0.0):
    cam = orbit_camera(vol, azimuth=az, view_direction=(0, 1, 0), view_up=(0, 0, 1))
    return Scene(CLS, cam, image_size=(48, 48), roi=roi, sampling=Sampling(epsilon=0.0))


def test_box_scaled_to_zero_equals_volume_with_those_voxels_removed():
    data = _two_balls()
    vol = Volume(data)
    # a box around ball A (x 11 ± 6), its 2-voxel transition zone well clear of ball B
    roi = RegionOfInterest(box_min=(0, 8, 8), box_max=(19, 32, 32), scale=0.0, transition=2.0)
    img = Renderer(vol).render(_scene(vol, roi))
    removed = data.copy()
    removed[:, :, :20] = 0.0
    ref = Renderer(Volume(removed)).render(_scene(Volume(removed)))
    # equal up to the transition zone: there ball B's far tail (values below 1e-5 of
    # its peak) is scaled by the smooth weight rather than cut, which moves no pixel
    # by more than 1e-4
    np.testing.assert_allclose(img.rgba, ref.rgba, atol=1e-4)
    full = Renderer(vol).render(_scene(vol))
    assert np.abs(full.rgba - img.rgba).max() > 0.3  # ball A really was there


def test_scale_outside_keeps_only_the_box():
    data = _two_balls()
    vol = Volume(data)
    roi = RegionOfInterest(box_min=(0, 8, 8), box_max=(19, 32, 32), scale=0.0, inside=False, transition=2.0)
    img = Renderer(vol).render(_scene(vol, roi))
    only_a = data.copy()
    only_a[:, :, 20:] = 0.0
    ref = Renderer(Volume(only_a)).render(_scene(Volume(only_a)))
    np.testing.assert_allclose(img.rgba, ref.rgba, atol=1e-4)


def test_transition_is_monotone_and_spans_its_width():
    sd = np.linspace(-5, 5, 201)
    w = np.array([region_weight(v, 4.0) for v in sd])
    assert np.all(np.diff(w) <= 0)
    assert w[0] == 1.0 and w[-1] == 0.0
    assert region_weight(-2.0, 4.0) == 1.0 and region_weight(2.0, 4.0) == 0.0
    assert 0 < region_weight(1.0, 4.0) < 0.5 < region_weight(-1.0, 4.0) < 1
    assert region_weight(0.0, 0.0) == 1.0 and region_weight(1e-9, 0.0) == 0.0


def test_opacity_along_a_line_through_the_face_is_monotone():
    vol = Volume(np.full((8, 8, 30), 5.0, np.float32))
    from volrend.scene import Isosurface, IsovalueContours
    cls = IsovalueContours((Isosurface(5.0, 0.6, 1.0),))
    r = Renderer(vol)
    roi = RegionOfInterest(box_min=(-10, -10, -10), box_max=(14.5, 19, 19), scale=0.1, transition=5.0)
    prep = r.prepare(Scene(cls, orbit_camera(vol), roi=roi))
    line = prep.inputs.alpha[4, 4, 1:-1]
    assert np.all(np.diff(line) >= -1e-7)
    assert line[0] == pytest.approx(0.06) and line[-1] == pytest.approx(0.6)
    assert np.count_nonzero((line > 0.061) & (line < 0.599)) >= 3  # several voxels of transition


def test_box_move_recomputes_only_roi_pyramid_and_bounds():
    vol = Volume(_two_balls())
    r = Renderer(vol)
    roi = RegionOfInterest(box_min=(0, 8, 8), box_max=(19, 32, 32))
    shading = Shading(specular=0.0, lights=())
    r.render(_scene(vol, roi).replace(shading=shading))
    st = r.render(_scene(vol, roi.moved((3, 0, 0))).replace(shading=shading)).stats["stages"]
    assert st["roi"] == st["pyramid"] == st["ray_bounds"] == "computed"
    for name in ("gradient", "opacity_lut", "opacity", "visible_voxels", "surface", "color"):
        assert st[name] == "reused", name
    assert r.render(_scene(vol)).stats["stages"]["roi"] == "skipped"


def test_cap_off_shows_a_surface_where_the_cut_enters_solid_tissue():
    # a solid block: eq. 2.4 makes its interior transparent (no gradient), so a plain
    # cut shows nothing on the cut face; capping shades the face as a tissue/air boundary
    data = np.zeros((30, 30, 30), np.float32)
    data[5:25, 5:25, 5:25] = 100.0
    vol = Volume(data)
    cls = RegionBoundaries((Tissue(0, 0.0), Tissue(100, 1.0)), gradient_scale=20.0)
    cam = Camera(position=(14.5, 14.5, -50), focal_point=(14.5, 14.5, 14.5), view_up=(0, 1, 0), parallel_scale=16)
    roi_plain = RegionOfInterest(box_min=(-5, -5, -5), box_max=(35, 35, 12.0), scale=0.0, transition=2.0)
    roi_cap = RegionOfInterest(box_min=(-5, -5, -5), box_max=(35, 35, 12.0), scale=0.0, transition=2.0, cap=True)
    r = Renderer(vol)
    sc = Scene(cls, cam, image_size=(32, 32), sampling=Sampling(epsilon=0.0, step=0.5))
    plain = r.render(sc.replace(roi=roi_plain))
    capped = r.render(sc.replace(roi=roi_cap))
    centre = (slice(12, 20), slice(12, 20))
    # without the cap the ray passes the cut into the hollow interior and only meets the
    # far wall (z = 25); with it the ray stops at the cut (z near 12)
    assert capped.rgba[centre + (3,)].min() > 0.9
    assert np.median(capped.depth[centre]) < np.median(plain.depth[centre]) - 8


@pytest.mark.parametrize("kwargs, message", [
    ({"box_min": (0, 0, 0), "box_max": (1, 0, 1)}, "must exceed"),
    ({"box_min": (0, 0), "box_max": (1, 1, 1)}, "3 finite"),
    ({"box_min": (0, 0, 0), "box_max": (1, 1, 1), "scale": -1}, "scale must be >= 0"),
    ({"box_min": (0, 0, 0), "box_max": (1, 1, 1), "transition": -1}, "transition"),
])
def test_bad_regions(kwargs, message):
    with pytest.raises(SceneError, match=message):
        RegionOfInterest(**kwargs)
