"""Transfer functions of one's own: the dataclass, preset files, Slicer .vp, ParaView JSON, modality defaults."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from conftest import REPO
from phantoms import sphere_phantom
from volrend import classify
from volrend.camera import orbit_camera
from volrend.errors import PresetError, SceneError
from volrend.preset_files import load_preset_file, resolve_preset
from volrend.registry import Preset, default_preset_for, get_preset, presets_for_modality
from volrend import Renderer
from volrend.scene import RegionBoundaries, Sampling, Scene, Shading, Tissue
from volrend.transfer_function import TransferFunction
from volrend.volume import Volume
from volrend_app.cli import main
from volrend_app.controller import ViewerController

PRESETS = REPO / "sample_data" / "presets"

TF = TransferFunction(opacity_points=[(0.0, 0.0), (100.0, 0.5), (200.0, 1.0)],
                      color_points=[(0.0, (1.0, 0.0, 0.0)), (200.0, (0.0, 0.0, 1.0))],
                      gradient_opacity_points=[(0.0, 0.25), (10.0, 1.0)])


# --------------------------------------------------------------------------- the dataclass
def test_opacity_exact_at_control_points_linear_between_clamped_outside():
    alpha = TF.opacity_function(None)
    g_full = 50.0  # past the last gradient point: factor 1
    np.testing.assert_array_equal(alpha(np.array([0.0, 100.0, 200.0]), g_full), [0.0, 0.5, 1.0])
    np.testing.assert_allclose(alpha(np.array([50.0, 150.0]), g_full), [0.25, 0.75], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(alpha(np.array([-1e6, 1e6]), g_full), [0.0, 1.0])  # held at the end values
    np.testing.assert_allclose(alpha(100.0, np.array([0.0, 5.0, 10.0])), [0.125, 0.3125, 0.5], atol=1e-15)
    out = alpha(np.zeros((3, 1)), np.zeros((1, 4)))
    assert out.shape == (3, 4) and out.dtype == np.float64


@given(st.lists(st.floats(-1e4, 1e4), min_size=1, max_size=20), st.floats(0, 1e3))
def test_opacity_stays_in_unit_interval(values, g):
    a = TF.opacity_function(None)(np.array(values), g)
    assert np.all((a >= 0) & (a <= 1)) and not np.any(np.isnan(a))


def test_colors_window_and_keys():
    np.testing.assert_array_equal(TF.base_colors([0.0, 100.0, 200.0]),
                                  [[1.0, 0.0, 0.0], [0.5, 0.0, 0.5], [0.0, 0.0, 1.0]])
    assert TF.base_colors(np.zeros(7)).shape == (7, 3)
    assert TF.window == (100.0, 200.0)  # centre and span of the opacity points
    moved = TF.with_window(300.0, 400.0)  # v -> 300 + (v - 100) * 2
    assert [v for v, _ in moved.opacity_points] == [100.0, 300.0, 500.0]
    assert [v for v, _ in moved.color_points] == [100.0, 500.0]
    assert moved.gradient_opacity_points == TF.gradient_opacity_points and moved.window == (300.0, 400.0)
    assert hash(TF.opacity_parameters) == hash(TransferFunction(TF.opacity_points, TF.color_points,
                                                                TF.gradient_opacity_points).opacity_parameters)
    recolored = TransferFunction(TF.opacity_points, [(0.0, (0.2, 0.2, 0.2)), (200.0, (1.0, 1.0, 1.0))],
                                 TF.gradient_opacity_points)
    assert recolored.opacity_parameters == TF.opacity_parameters
    assert recolored.color_parameters != TF.color_parameters
    assert recolored.opacity_parameters == TF.opacity_parameters


def test_invalid_points_are_refused():
    with pytest.raises(SceneError, match="opacity points: control point values must be strictly increasing"):
        TransferFunction([(1.0, 0.0), (1.0, 1.0)], [(0.0, (1, 1, 1))])
    with pytest.raises(SceneError, match=r"color points: colors must be in \[0, 1\]"):
        TransferFunction([(0.0, 0.0)], [(0.0, (2.0, 0.0, 0.0))])
    with pytest.raises(SceneError, match="opacity points needs at least one control point"):
        TransferFunction([], [(0.0, (1, 1, 1))])


def test_tables_the_renderer_builds():
    lut, v0, vs, gs = classify.build_opacity_lut(TF, (0.0, 200.0), 20.0, 1.0, bins=(201, 21))
    assert (v0, vs, gs) == (0.0, 1.0, 1.0)
    assert lut[100, 10] == np.float32(0.5) and lut[200, 20] == 1.0 and lut[100, 0] == np.float32(0.125)
    clut, c0, cs = classify.build_color_lut(TF, (0.0, 200.0), bins=201)
    np.testing.assert_allclose(clut[100], (0.5, 0.0, 0.5), atol=1e-7)
    assert classify.is_gray(TF, Shading()) is False


def test_renders_like_the_same_region_boundaries():
    """eq. 2.4 with a gradient scale above every gradient is ramp(f) * g / scale: one TF can say the same."""
    vol = sphere_phantom(20, value=100.0)
    scale = 60.0  # the ball's steepest gradient is about 53 per voxel
    rb = RegionBoundaries((Tissue(10.0, 0.0, (0.9, 0.6, 0.5)), Tissue(60.0, 0.8, (1.0, 1.0, 1.0)),
                           Tissue(100.0, 0.8, (1.0, 1.0, 1.0))), gradient_scale=scale)
    tf = TransferFunction([(10.0, 0.0), (60.0, 0.8), (100.0, 0.8)],
                          [(10.0, (0.9, 0.6, 0.5)), (60.0, (1.0, 1.0, 1.0)), (100.0, (1.0, 1.0, 1.0))],
                          [(0.0, 0.0), (scale, 1.0)])
    renderer = Renderer(vol)
    cam = orbit_camera(vol, azimuth=20.0, elevation=10.0)
    kw = dict(image_size=(24, 24), sampling=Sampling(epsilon=0.0))
    a = renderer.render(Scene(rb, cam, **kw)).rgba
    b = renderer.render(Scene(tf, cam, **kw)).rgba
    assert a[..., 3].max() > 0.2  # the ball is there
    np.testing.assert_allclose(b, a, atol=2e-3)  # the two tables sample the same function on the same grid


# --------------------------------------------------------------------------- files
def test_toml_preset_file_exact(tmp_path):
    p = load_preset_file(PRESETS / "ct-vessels.toml")
    assert p.name == "ct-vessels" and p.modality == "CT" and p.classification.window == (400.0, 1000.0)
    alpha = p.classification.opacity_function(None)
    np.testing.assert_allclose(alpha(np.array([150.0, 300.0, 700.0]), 60.0), [0.0, 0.35, 0.8], atol=1e-15)
    np.testing.assert_allclose(alpha(300.0, 0.0), 0.35 * 0.3, atol=1e-15)
    assert p.shading.specular_power == 24.0 and p.shading.ambient == 0.2
    doc = {"name": "j", "modality": "density", "opacity": [[0, 0], [1, 1]], "color": [[0, [0, 0, 0]], [1, [1, 1, 1]]]}
    (tmp_path / "j.json").write_text(json.dumps(doc))
    j = load_preset_file(tmp_path / "j.json")
    assert j.modality == "EM" and j.classification.base_colors([0.5])[0].tolist() == [0.5, 0.5, 0.5]


@pytest.mark.parametrize("text,message", [
    ('opacity = [[0, 0]]\ncolor = [[0, [1, 1, 1]]]\nopacty = 1\n', r"bad\.toml: unknown preset key\(s\) opacty"),
    ('color = [[0, [1, 1, 1]]]\n', r"bad\.toml: needs opacity = \[\[value, \.\.\.\], \.\.\.\] control points"),
    ('opacity = [[0, 0], [0, 1]]\ncolor = [[0, [1, 1, 1]]]\n', r"bad\.toml: opacity points: control point values"),
    ('opacity = [[0, 0]]\ncolor = [[0, [1, 1, 1]]]\nmodality = "x ray"\n', r"modality 'x ray' is not a modality name"),
    ('opacity = [[0, 0]\n', r"bad\.toml: not valid TOML"),
])
def test_preset_file_errors_are_one_line_naming_the_file(tmp_path, text, message):
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(PresetError, match=message) as info:
        load_preset_file(tmp_path / "bad.toml")
    assert "\n" not in str(info.value)


def test_slicer_vp_import_exact(tmp_path):
    p = load_preset_file(PRESETS / "ct-bone-example.vp")
    tf = p.classification
    assert tf.opacity_points == ((-1000.0, 0.0), (150.0, 0.0), (400.0, 0.6), (3000.0, 0.8))
    assert tf.gradient_opacity_points == ((0.0, 1.0), (255.0, 1.0))
    np.testing.assert_allclose(tf.opacity_function(None)(np.array([275.0, 1700.0]), 3.0), [0.3, 0.7], atol=1e-15)
    np.testing.assert_allclose(tf.base_colors([150.0])[0], (0.8, 0.5, 0.35))
    assert (p.shading.ambient, p.shading.diffuse, p.shading.specular, p.shading.specular_power) == (0.1, 0.9, 0.2, 10.0)
    (tmp_path / "short.vp").write_text("1\n1\n0.1\n0.9\n0.2\n10\n6 0 0 1 1\n2 0 1\n4 0 1 1 1\n")
    with pytest.raises(PresetError, match=r"short\.vp: line 7 says 6 numbers follow, but 4 do"):
        load_preset_file(tmp_path / "short.vp")
    (tmp_path / "few.vp").write_text("1\n1\n")
    with pytest.raises(PresetError, match=r"few\.vp: a 3D Slicer \.vp file has 9 lines"):
        load_preset_file(tmp_path / "few.vp")


def test_paraview_json_import_exact(tmp_path):
    p = load_preset_file(PRESETS / "density-paraview.json")
    tf = p.classification
    assert p.name == "density-blue-red"
    np.testing.assert_allclose(tf.base_colors([0.5, 1.5, 3.0]), [[0.2, 0.3, 1.0], [0.3, 0.9, 0.4], [1.0, 0.25, 0.2]])
    np.testing.assert_allclose(tf.opacity_function(None)(np.array([0.5, 1.0, 2.0, 3.0]), 0.0),
                               [0.0, 0.05, 0.05 + 0.85 / 2, 0.9], atol=1e-12)
    (tmp_path / "map.json").write_text(json.dumps({"Name": "ramp", "RGBPoints": [0, 0, 0, 0, 10, 1, 1, 1]}))
    ramp = load_preset_file(tmp_path / "map.json").classification  # no Points: 0 -> 1 over the color range
    np.testing.assert_allclose(ramp.opacity_function(None)(np.array([0.0, 2.5, 10.0]), 0.0), [0.0, 0.25, 1.0])
    (tmp_path / "none.json").write_text(json.dumps([{"Name": "x"}]))
    with pytest.raises(PresetError, match=r"none\.json: no ParaView color map \(an object with RGBPoints\)"):
        load_preset_file(tmp_path / "none.json")


# --------------------------------------------------------------------------- modality
def test_presets_carry_modality_and_defaults_follow_it():
    assert {n: get_preset(n).modality for n in ("ct-bone", "ct-skin-bone", "mr-head", "em-contours")} == \
        {"ct-bone": "CT", "ct-skin-bone": "CT", "mr-head": "MR", "em-contours": "EM"}
    assert default_preset_for("CT").name == "ct-skin-bone"
    assert default_preset_for("mr").name == "mr-head"
    assert default_preset_for("density").name == "em-contours"
    assert default_preset_for("") is None and default_preset_for("US") is None
    assert presets_for_modality("CT") == ["ct-bone", "ct-mip", "ct-skin-bone"]
    assert presets_for_modality("CT", "composite") == ["ct-bone", "ct-skin-bone"]
    assert presets_for_modality("EM") == ["em-contours"]
    assert resolve_preset(modality="EM").name == "em-contours"
    with pytest.raises(PresetError, match="not both"):
        resolve_preset("ct-bone", PRESETS / "ct-vessels.toml")
    with pytest.raises(PresetError, match="modality 'C/T' is not a modality name such as CT, MR, EM"):
        Preset("x", TF, modality="C/T")
    assert Preset("pet", TF, modality="pt").fits("PT") and not Preset("pet", TF, modality="PT").fits("CT")
    assert Preset("any", TF).fits("CT") and get_preset("ct-bone").fits("")


def test_viewer_n_cycles_only_the_presets_that_fit():
    ct = ViewerController(Volume(np.zeros((4, 4, 4)), modality="CT"), size=(8, 8))
    assert ct.preset.name == "ct-skin-bone" and ct.preset_names() == ["ct-bone", "ct-skin-bone"]
    assert [ct.next_preset() for _ in range(3)] == ["ct-bone", "ct-skin-bone", "ct-bone"]
    em = ViewerController(Volume(np.zeros((4, 4, 4)), modality="EM"), size=(8, 8))
    assert em.next_preset() == "em-contours" and em.preset_names() == ["em-contours"]
    own = ViewerController(Volume(np.zeros((4, 4, 4)), modality="CT"), size=(8, 8),
                           preset=load_preset_file(PRESETS / "ct-vessels.toml"))
    assert own.preset_names() == ["ct-bone", "ct-skin-bone", "ct-vessels"]
    assert own.next_preset() == "ct-bone" and own.next_preset() == "ct-skin-bone" and own.next_preset() == "ct-vessels"
    assert own.level == 400.0  # the file's window came back with it


# --------------------------------------------------------------------------- command line and scene files
def test_render_picks_the_modality_default_and_takes_preset_files(tmp_path):
    vol = tmp_path / "d.npz"
    np.savez(vol, data=sphere_phantom(12, value=4.0).data, modality="EM")
    stats = tmp_path / "s.json"
    assert main(["render", str(vol), "-o", str(tmp_path / "a.png"), "--size", "16x16", "--quiet",
                 "--stats-json", str(stats)]) == 0
    assert json.loads(stats.read_text())["preset"] == "em-contours"
    assert main(["render", str(vol), "-o", str(tmp_path / "b.png"), "--size", "16x16", "--quiet",
                 "--preset-file", str(PRESETS / "density-paraview.json"), "--stats-json", str(stats)]) == 0
    s = json.loads(stats.read_text())
    assert s["preset"] == "density-blue-red" and s["window"] == [1.75, 2.5]


def test_preset_file_refusals_exit_2_with_one_line(tmp_path, capsys):
    vol = tmp_path / "d.npz"
    np.savez(vol, data=np.zeros((3, 3, 3)))
    assert main(["render", str(vol), "-o", str(tmp_path / "a.png"), "--preset-file", str(tmp_path / "no.toml")]) == 2
    assert capsys.readouterr().err == f"volrend: error: {tmp_path / 'no.toml'}: no such preset file\n"
    assert main(["render", str(vol), "-o", str(tmp_path / "a.png"), "--preset", "ct-bone",
                 "--preset-file", str(PRESETS / "ct-vessels.toml")]) == 2
    assert "not both" in capsys.readouterr().err
    assert not (tmp_path / "a.png").exists()


def test_scene_file_preset_may_name_a_file(tmp_path):
    from volrend.scenefile import load_scene_file

    np.savez(tmp_path / "v.npz", data=sphere_phantom(8, value=100.0).data, modality="CT")
    (tmp_path / "mine.toml").write_text((PRESETS / "ct-vessels.toml").read_text())
    (tmp_path / "s.toml").write_text('volume = "v.npz"\npreset = "mine.toml"\nsize = [8, 8]\n')
    sf = load_scene_file(tmp_path / "s.toml")
    assert sf.preset.name == "ct-vessels" and isinstance(sf.scene.classification, TransferFunction)
    (tmp_path / "d.toml").write_text('volume = "v.npz"\nsize = [8, 8]\n')
    assert load_scene_file(tmp_path / "d.toml").preset.name == "ct-skin-bone"
