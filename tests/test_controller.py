"""The viewer's controller: what each interaction recomputes (no window needed)."""

import numpy as np
import pytest

from volrend.camera import orbit_camera
from volrend.scene import Light, Shading
from volrend.volume import Volume
from volrend_app.controller import ViewerController, default_preset, histogram_preset

from phantoms import sphere_phantom


@pytest.fixture
def ctl():
    data = sphere_phantom(24, value=600.0).data.copy()
    data[3:8, 3:8, 14:20] = 1200.0
    vol = Volume(data, modality="CT", units="HU")
    c = ViewerController(vol, preset="ct-bone", size=(48, 40), preview=False)  # the exact path's stages
    # world-fixed light, no specular: colors do not depend on the camera
    c.shading = Shading(specular=0.0, lights=(Light(direction=(0, -1, 1), follow_camera=False),))
    c.interactive_frame()
    return c


def _stages(c):
    return c.last_stats["stages"]


def test_knob_change_recomputes_the_table_and_nothing_upstream(ctl):
    ctl.set_window(level=ctl.level + 50)
    ctl.interactive_frame()
    st = _stages(ctl)
    assert st["gradient"] == "reused"
    assert st["opacity_lut"] == "computed" and st["opacity"] == "computed"
    assert ctl.renderer.counters["gradient"] == 1


def test_box_move_recomputes_opacities_and_pyramid_only(ctl):
    ctl.set_roi_box((-1, -1, -1), (12, 12, 12))
    ctl.interactive_frame()
    ctl.set_roi_box((2, -1, -1), (15, 12, 12))
    ctl.interactive_frame()
    st = _stages(ctl)
    assert st["roi"] == "computed" and st["pyramid"] == "computed"
    for name in ("gradient", "opacity_lut", "opacity", "visible_voxels", "surface", "color"):
        assert st[name] == "reused", name


def test_camera_move_without_specular_recomputes_rays_only(ctl):
    ctl.set_camera(ctl.camera.azimuth(25))
    ctl.interactive_frame()
    st = _stages(ctl)
    for name in ("gradient", "opacity_lut", "opacity", "visible_voxels", "surface", "color", "pyramid"):
        assert st[name] == "reused", name
    assert st["ray_bounds"] == "computed"  # the per-ray entry bounds belong to the rays


def test_interaction_during_refinement_stops_it(ctl):
    assert ctl.refining
    first = ctl.refine_step()
    assert first is not None and ctl.refining
    ctl.set_window(width=ctl.width * 1.5)  # the user moves a knob mid-refinement
    assert not ctl.refining
    assert ctl.refine_step() is None
    ctl.interactive_frame()
    assert ctl.refining
    assert ctl.refine_step(cancel=lambda: True) is None  # cancelled inside a frame


def test_a_window_drag_previews_coarse_then_refines_to_the_full_render():
    data = sphere_phantom(24, value=600.0).data.copy()
    data[3:8, 3:8, 14:20] = 1200.0
    c = ViewerController(Volume(data, modality="CT", units="HU"), preset="ct-bone", size=(48, 40))
    c.interactive_frame()
    c.refine_all()
    full_counts = dict(c.renderer.counters)
    c.drag_window(3, 4)
    preview = c.interactive_frame()
    assert c.last_stats["stage"] == "preview" and c.refining
    assert c.renderer.counters == full_counts  # the full volume's stages waited
    assert c._preview_renderer.volume.shape == (12, 12, 12)
    assert c.refine_step() is None and c.refining  # a pause shorter than REFINE_DELAY_S: not yet
    first = c.refine_step(wait=False)  # the full volume's interactive frame comes first
    assert c.renderer.counters["opacity"] == full_counts["opacity"] + 1
    assert first is not None and not np.array_equal(first.rgba, preview.rgba)
    final = c.refine_all()
    assert c.last_stats["stage"] == "done" and not c.refining
    np.testing.assert_array_equal(final.rgba, c.renderer.render(c.scene()).rgba)
    # a rotation reuses the full volume's stages: no preview
    c.set_camera(c.camera.azimuth(10))
    c.interactive_frame()
    assert c.last_stats["stage"] == "interactive"


def test_refinement_ends_with_the_full_render(ctl):
    final = ctl.refine_all()
    assert ctl.last_stats["stage"] == "done" and not ctl.refining
    full = ctl.renderer.render(ctl.scene())
    np.testing.assert_array_equal(final.rgba, full.rgba)


def test_window_drag_follows_vtk_image_style(ctl):
    # vtkInteractorStyleImage / PACS: horizontal = width (right widens), vertical = level
    # (up, VTK display y, raises it)
    l0, w0 = ctl.level, ctl.width
    ctl.drag_window(10, 0)
    assert ctl.width > w0 and ctl.level == l0
    w1 = ctl.width
    ctl.drag_window(0, 10)
    assert ctl.level > l0 and ctl.width == w1
    ctl.drag_window(-10, -10)
    assert ctl.width < w1
    ctl.drag_window(-1e6, 0)
    assert ctl.width > 0


def test_window_drag_sensitivity_scales_with_the_window_and_the_image():
    vol = Volume(sphere_phantom(16, value=1000.0).data, modality="CT", units="HU")
    c = ViewerController(vol, preset="ct-bone", size=(200, 100))
    c.set_window(level=300, width=400)
    # a drag across the whole image changes a knob by about the current width
    c.drag_window(200, 0)
    assert c.width == pytest.approx(800.0)
    c.set_window(width=400)
    c.drag_window(0, 100)  # the full height moves the level by the width too
    assert c.level == pytest.approx(700.0)
    # a hundred pixels is no longer 800 HU: the gain is a fraction of the window per pixel
    gain_x, gain_y = c.drag_gain()
    assert gain_x == pytest.approx(2.0) and gain_y == pytest.approx(4.0)
    # a very narrow window still moves: the floor is 1 % of the data range per image
    lo, hi = vol.value_range
    c.set_window(width=0.01)
    assert c.drag_gain()[0] == pytest.approx(0.01 * (hi - lo) / 200)


def test_sliders_follow_every_window_change(ctl):
    seen = []
    ctl.add_window_listener(lambda level, width: seen.append((level, width)))
    ctl.set_window(level=123.0)
    assert seen[-1] == (123.0, ctl.width)
    ctl.drag_window(5, 5)
    assert seen[-1] == (ctl.level, ctl.width)
    ctl.next_preset()  # the preset's own window: the sliders must show it at once
    assert seen[-1] == tuple(float(v) for v in ctl.preset.classification.window) == (ctl.level, ctl.width)
    assert len(seen) == 3


def test_reset_view_frames_the_volume_centred(ctl):
    home = ctl.camera
    ctl.set_camera(ctl.camera.azimuth(70).elevation(20).zoom(2.5))
    ctl.toggle_projection()
    ctl.reset_view()
    np.testing.assert_allclose(ctl.camera.focal_point, ctl.volume.center)
    assert ctl.camera == orbit_camera(ctl.volume, perspective=True)  # the projection is kept
    ctl.toggle_projection()
    ctl.reset_view()
    assert ctl.camera == home


def test_clip_plane_state_makes_the_scene(ctl):
    assert ctl.scene().clip is None
    ctl.set_clip((1.0, 2.0, 3.0), (0.0, 0.0, 2.0))
    clip = ctl.scene().clip
    assert clip.point == (1.0, 2.0, 3.0) and clip.normal == (0.0, 0.0, 1.0) and clip.cap
    assert "clip" in ctl.status_line()
    ctl.cycle_blend()  # MIP: the plane waits, the status says why
    assert ctl.scene().clip is None and "clip (composite only)" in ctl.status_line()
    ctl.cycle_blend(), ctl.cycle_blend(), ctl.cycle_blend(), ctl.cycle_blend()  # back to composite
    ctl.enable_clip(False)
    assert ctl.scene().clip is None
    ctl.enable_clip(True)
    assert ctl.scene().clip.point == (1.0, 2.0, 3.0)


def test_light_and_roi_toggles(ctl):
    ctl.set_light_direction((1, 0, 0))
    np.testing.assert_allclose(ctl.light_direction(), [1, 0, 0])
    ctl.set_roi_box((0, 0, 0), (5, 5, 5))
    assert ctl.scene().roi.inside and ctl.scene().roi.scale == 0.0
    ctl.toggle_roi_inside()
    ctl.set_roi_scale(0.5)
    roi = ctl.scene().roi
    assert not roi.inside and roi.scale == 0.5
    ctl.enable_roi(False)
    assert ctl.scene().roi is None
    shown = {True: "| ortho", False: "| persp"}  # what the status line says for parallel and perspective
    for _ in range(2):  # there and back: the line follows the camera each time
        proj = ctl.camera.parallel_projection
        assert shown[proj] in ctl.status_line() and shown[not proj] not in ctl.status_line()
        ctl.toggle_projection()
        assert ctl.camera.parallel_projection != proj
        assert shown[not proj] in ctl.status_line() and shown[proj] not in ctl.status_line()


def test_defaults_from_dicom_window_and_modality():
    vol = Volume(np.zeros((4, 4, 4)), modality="CT", default_window=(40, 400))
    c = ViewerController(vol, size=(8, 8))
    assert (c.level, c.width) == (40.0, 400.0)
    assert c.preset.name == "ct-skin-bone"
    assert default_preset(Volume(np.zeros((3, 3, 3)), modality="EM")).name == "em-contours"


def test_histogram_preset_for_unknown_data():
    rng = np.random.default_rng(0)
    vol = Volume(rng.gamma(2.0, 10.0, (16, 16, 16)))
    p = default_preset(vol)
    assert p.name == "histogram"
    values = [t.value for t in p.classification.tissues]
    assert values == sorted(values) and vol.value_range[0] <= values[0] < values[-1] <= vol.value_range[1]
    assert histogram_preset(Volume(np.full((3, 3, 3), 5.0))).classification.window[1] > 0


def test_orientation_labels_follow_the_camera(ctl):
    # default view: from the patient's front (camera on -y looking +y, up +z)
    labels = ctl.orientation_labels()
    assert labels == {"right": "L", "left": "R", "top": "S", "bottom": "I"}
    ctl.set_camera(ctl.camera.azimuth(90))
    labels = ctl.orientation_labels()
    assert {labels["left"], labels["right"]} == {"A", "P"} and labels["top"] == "S"
    ctl.set_camera(ctl.camera.azimuth(-45))
    assert len(ctl.orientation_labels()["right"]) == 2  # an oblique view: two letters
    em = ViewerController(Volume(np.zeros((4, 4, 4)), modality="EM"), size=(8, 8))
    assert em.orientation_labels() is None


def test_view_without_a_display_is_a_clear_error(monkeypatch, capsys):
    from conftest import SAMPLE_CT
    from volrend_app.cli import main

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(SAMPLE_CT)]) == 2
    assert "needs a display" in capsys.readouterr().err
    assert main(["view", str(SAMPLE_CT), "--offscreen"]) == 2
    assert "--offscreen needs --screenshot" in capsys.readouterr().err


def test_m_cycles_the_blend_modes_and_the_status_line_names_them():
    from volrend.registry import get_preset

    from phantoms import sphere_phantom
    from volrend_app.controller import ViewerController

    c = ViewerController(sphere_phantom(16, value=600.0), preset=get_preset("ct-bone"), size=(24, 20))
    seen = []
    for _ in range(5):
        c.interactive_frame()
        seen.append((c.blend, c.last_image.stats.ray_family, c.status_line()))
        c.cycle_blend()
    assert [b for b, _, _ in seen] == ["composite", "mip", "minip", "average", "attenuated-mip"]
    assert [f for _, f, _ in seen] == ["composite", "projection", "projection", "projection", "projection"]
    assert "MIP" in seen[1][2] and "MINIP" in seen[2][2] and "AVG" in seen[3][2] and "MIP" not in seen[0][2]
    assert "attenuated MIP" in seen[4][2]
    assert c.blend == "composite"
