"""Scene files (TOML/JSON) and ``volrend render --scene`` (thesis ch. 5 demos)."""

import json

import numpy as np
import pytest

from conftest import REPO
from phantoms import sphere_phantom
from volrend.errors import SceneError
from volrend.scenefile import load_scene_file

SMALL = """
volume = "{vol}"
preset = "ct-bone"
size = [32, 32]
relative_to_center = true
[camera]
azimuth = 20.0
[polygons]
method = "{method}"
[[lights]]
direction = [0.0, 0.0, 1.0]
follow_camera = false
shadows = {shadows}
[[meshes]]
shape = "sphere"
center = [0.0, 0.0, 0.0]
radius = 5.0
color = [0.6, 0.2, 0.8]
opacity = 0.7
[[meshes]]
shape = "cylinder"
start = [-20.0, 0.0, 0.0]
end = [20.0, 0.0, 0.0]
radius = 1.5
[[meshes]]
shape = "plane"
center = [0.0, 6.0, 0.0]
normal = [0.0, 1.0, 0.0]
size = 12.0
texture = "checker"
"""


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _small(tmp_path, method="hybrid", shadows="false"):
    """SMALL about a 16³ ball (npz) written beside it."""
    np.savez(tmp_path / "ball.npz", data=sphere_phantom(16, value=500.0).data, spacing=np.array([1.0, 1.0, 1.0]),
             units="HU", modality="CT")
    return _write(tmp_path, SMALL.format(vol="ball.npz", method=method, shadows=shadows))


def test_scene_file_builds_meshes_lights_and_camera(tmp_path):
    sf = load_scene_file(_small(tmp_path, "scan", "true"))
    sc = sf.scene
    assert [m.name for m in sc.polygons] == ["sphere0", "cylinder1", "plane2"]
    assert sc.polygon_rendering.method == "scan" and sc.shading.lights[0].shadows
    assert sc.polygons[2].texture is not None
    np.testing.assert_allclose(sc.polygons[0].vertices.mean(axis=0), sf.volume.center, atol=1.0)
    assert sc.image_size == (32, 32)


@pytest.fixture(scope="module")
def ball(tmp_path_factory):
    """A 16³ CT-like ball (npz) in a folder of its own, with a text file that is no image."""
    folder = tmp_path_factory.mktemp("ball")
    np.savez(folder / "ball.npz", data=sphere_phantom(16, value=500.0).data, spacing=np.array([1.0, 1.0, 1.0]),
             units="HU", modality="CT")
    (folder / "notes.png").write_text("not an image")
    return folder


SPHERE = '[[meshes]]\nshape = "sphere"\ncenter = [0, 0, 0]\nradius = 4.0\n'
LIGHT = '[[lights]]\ndirection = [0, 0, 1]\n'
BAD = [  # (scene file text after `volume = ...`, the key path, what the message says)
    ('[camera]\nazimuth = 1.0\nroll = 3.0\n', "camera.roll", "unknown key; valid keys: azimuth, elevation"),
    ('[camera]\nzom = 2.0\n', "camera.zom", 'unknown key (did you mean "zoom"?)'),
    ('backgrund = "white"\n', "backgrund", 'unknown key (did you mean "background"?)'),
    (SPHERE + 'wobble = 2\n', "meshes[0].wobble", "unknown key"),
    ('[[meshes]]\nshape = "torus"\n', "meshes[0].shape",
     'expected one of sphere, cylinder, plane, box, file, got "torus"'),
    ('[[meshes]]\nshape = "sphere"\ncenter = [0, 0, 0]\n', "meshes[0]", "needs the key 'radius'"),
    (SPHERE * 2 + SPHERE.replace("radius", 'color = "blu"\nradius'), "meshes[2].color",
     'expected a color name, "#rrggbb", a gray level or 3 numbers in [0, 1], got "blu" (did you mean "blue"?)'),
    (SPHERE.replace("radius", "color = [1, 0]\nradius"), "meshes[0].color", "got [1, 0]"),
    (SPHERE.replace("radius", "color = 1.5\nradius"), "meshes[0].color", "got 1.5"),
    (SPHERE.replace("4.0", '"big"'), "meshes[0].radius", 'expected a positive number at most 1e+06, got "big"'),
    (SPHERE.replace("4.0", "0.0"), "meshes[0].radius", "expected a positive number"),
    (SPHERE.replace("4.0", "inf"), "meshes[0].radius", "got Infinity"),
    (SPHERE + "resolution = 100000\n", "meshes[0].resolution", "expected a whole number in [3, 512], got 100000"),
    (SPHERE + "resolution = 16.0\n", "meshes[0].resolution", "expected a whole number in [3, 512], got 16.0"),
    (SPHERE.replace("[0, 0, 0]", "[[0, 0, 0]]"), "meshes[0].center", "expected 3 numbers in [-1e+06, 1e+06]"),
    (SPHERE.replace("[0, 0, 0]", "[0, 0, nan]"), "meshes[0].center", "got [0, 0, NaN]"),
    (SPHERE.replace("[0, 0, 0]", "[true, 0, 0]"), "meshes[0].center", "got [true, 0, 0]"),
    ('[[meshes]]\nshape = "box"\nmin = [0, 0, 0]\nmax = [1, 0, 1]\n', "meshes[0]", "box bounds_max must exceed"),
    ('[[meshes]]\nshape = "cylinder"\nstart = [1, 1, 1]\nend = [1, 1, 1]\nradius = 1.0\n', "meshes[0]",
     "cylinder start and end coincide"),
    ('[[meshes]]\nshape = "plane"\ncenter = [0, 0, 0]\nnormal = [0, 0, 0]\nsize = 4.0\n', "meshes[0].normal",
     "not all 0"),
    ('[[meshes]]\nshape = "plane"\ncenter = [0, 0, 0]\nsize = 4.0\ntexture = "notes.png"\n', "meshes[0].texture",
     "is not an image Pillow can read"),
    ('[[meshes]]\nshape = "file"\npath = 7\n', "meshes[0].path", "expected a file path (a string), got 7"),
    ('[[meshes]]\nshape = "file"\npath = "notes.png"\n', "meshes[0].path", "expected one of .vtp, .vtk"),
    ('meshes = 3\n', "meshes", "expected an array of tables"),
    ('size = [32.5, 32]\n', "size", "expected 2 whole numbers in [1, 16384], got [32.5, 32]"),
    ('size = [0, 32]\n', "size", "got [0, 32]"),
    ('size = "big"\n', "size", 'got "big"'),
    ('background = "mauve-ish"\n', "background", "expected a color name"),
    ('blend = 3\n', "blend", "expected a string, got 3"),
    ('slab = -2.0\n', "the scene", "slab must be a positive thickness"),
    ('relative_to_center = "yes"\n', "relative_to_center", 'expected true or false, got "yes"'),
    ('preset = 3\n', "preset", "expected a string, got 3"),
    ('width = -5.0\n', "width", "expected a number in [1e-20, 1e+30]"),
    ('level = 1e31\n', "level", "expected a number in [-1e+30, 1e+30]"),
    ('[sampling]\nstep = "fine"\n', "sampling.step", 'expected a number, got "fine"'),
    ('[sampling]\nstep = nan\n', "sampling.step", "got NaN"),
    ('[sampling]\nepsilon = 2\n', "sampling", "epsilon must be in [0, 1)"),
    ('[sampling]\nsupersample_z = 100000000000000000000000000000000000000000000000000\n', "sampling.supersample_z",
     "expected a whole number"),
    ('[sampling]\nsupersample_z = true\n', "sampling.supersample_z", "expected a whole number, got true"),
    ('[camera]\nzoom = true\n', "camera.zoom", "expected a number in [0.001, 1000], got true"),
    ('[camera]\nview_up = [0, 0, 0]\n', "camera.view_up", "not all 0"),
    ('[shading]\ndepth_cue = [1]\n', "shading.depth_cue", "expected 2 numbers, got [1]"),
    ('[shading]\nlights = []\n', "shading.lights", "unknown key"),
    ('[shading]\nspecular_power = 0.5\n', "shading", "specular_power must be >= 1"),
    ('[roi]\nbox_min = "a"\nbox_max = [1, 1, 1]\n', "roi.box_min", 'got "a"'),
    ('[roi]\nbox_min = [0, 0, 0]\n', "roi", "needs the key 'box_max'"),
    ('roi = 4\n', "roi", "expected a table, got 4"),
    (LIGHT.replace("[0, 0, 1]", "[[1, 2, 3]]"), "lights[0].direction", "got [[1, 2, 3]]"),
    (LIGHT + "follow_camera = 1\n", "lights[0].follow_camera", "expected true or false, got 1"),
    (LIGHT + "texture = { size = 0.0 }\n", "lights[0].texture.size", "expected a positive number"),
    (LIGHT + 'texture = { kind = "image", image = "notes.png" }\n', "lights[0].texture.image", "not an image"),
    (LIGHT + 'texture = { kind = "photo" }\n', "lights[0].texture.kind", 'expected "grid" or "image", got "photo"'),
    ('[polygons]\nsupersample = 2.5\n', "polygons.supersample", "expected a whole number, got 2.5"),
    ('x = ' + '[' * 2000 + ']' * 2000 + '\n', None, "nested too deeply"),
]


@pytest.mark.parametrize("bad, where, message", BAD)
def test_every_wrong_key_or_value_is_one_error_naming_the_file_and_key_path(ball, bad, where, message):
    path = ball / "s.toml"
    path.write_text('volume = "ball.npz"\n' + bad)
    with pytest.raises(SceneError) as err:
        load_scene_file(path)
    text = str(err.value)
    expected = f"{path}: {where}: " if where else f"{path}: "
    assert text.startswith(expected), text
    assert message in text and "\n" not in text, text


def test_the_volume_key_must_be_a_path_to_a_volume(ball):
    for doc, message in ([{"size": [8, 8]}, "the top level: needs the key 'volume'"],
                         [{"volume": 5}, "volume: expected a file path (a string), got 5"],
                         [{"volume": "nope.vti"}, "volume: "], [[1, 2], "the top level must be a table"]):
        path = ball / "v.json"
        path.write_text(json.dumps(doc))
        with pytest.raises(SceneError, match=f"^{path}: ") as err:
            load_scene_file(path)
        assert message in str(err.value)


def test_color_names_and_hex_colors_are_read_through_pillow(ball):
    path = ball / "c.toml"
    mesh = SPHERE.replace("radius", 'color = "#336699"\nradius')
    path.write_text('volume = "ball.npz"\nbackground = "orange"\n' + mesh + LIGHT + "color = 0.5\n")
    scene = load_scene_file(path).scene
    assert scene.background == pytest.approx((1.0, 165 / 255, 0.0))
    assert scene.polygons[0].color == pytest.approx((0x33 / 255, 0x66 / 255, 0x99 / 255))
    assert scene.shading.lights[0].color == (0.5, 0.5, 0.5)


def test_every_key_of_every_table_is_typed_by_its_dataclass():
    # a field added to a scene dataclass with a type the checker does not know fails here, not in a user's file
    import typing

    from volrend import scenefile

    keys = scenefile.scene_file_keys()
    tables = [scenefile.dataclass_keys(c) for c in (scenefile.Sampling, scenefile.PolygonRendering,
                                                     scenefile.RegionOfInterest, scenefile.Light,
                                                     scenefile.TextureKeys, *scenefile.MESH_SHAPES.values())]
    tables.append(scenefile.dataclass_keys(scenefile.Shading, exclude=("lights",)))
    tables.append(scenefile.parameter_keys(scenefile.orbit_camera, exclude=("volume",)))
    assert {"volume", "size", "sampling", "meshes", "lights", "camera"} <= set(keys)
    assert "digest" not in scenefile.dataclass_keys(scenefile.Light)
    for table in tables:
        for name, (hint, _) in table.items():
            assert hint is not object and hint is not tuple, (name, hint)  # a bare tuple says nothing: annotate it
            assert typing.get_origin(hint) is not None or hint in (bool, int, float, str, scenefile.ProjectedTexture), \
                (name, hint)


def test_json_scene_and_mesh_file(tmp_path):
    import pyvista as pv

    pv.Sphere(radius=20.0).save(tmp_path / "ball.vtp")
    vol = (REPO / "sample_data" / "ct_head.vti").as_posix()
    doc = {"volume": vol, "size": [16, 16], "relative_to_center": True,
           "meshes": [{"shape": "file", "path": "ball.vtp", "color": [1, 0, 0]}]}
    p = _write(tmp_path, json.dumps(doc), "s.json")
    sf = load_scene_file(p)
    assert sf.scene.polygons[0].n_triangles > 100
    with pytest.raises(SceneError, match="not found"):
        load_scene_file(_write(tmp_path, json.dumps({**doc, "meshes": [{"shape": "file", "path": "nope.stl"}]}),
                               "t.json"))


def test_cli_render_scene(tmp_path, capsys):
    from volrend_app.cli import main

    out = tmp_path / "out.png"
    stats = tmp_path / "stats.json"
    assert main(["render", "--scene", str(_small(tmp_path)), "-o", str(out), "--stats-json", str(stats),
                 "--quiet"]) == 0
    assert out.stat().st_size > 0
    s = json.loads(stats.read_text())
    assert s["stages"]["polygons"] == "computed" and s["stages"]["light_buffer"] == "skipped"
    assert s["polygon_hits"] > 0
    capsys.readouterr()
    assert main(["render", "--scene", str(tmp_path / "no.toml"), "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("volrend: error:") and "not found" in err and err.count("\n") == 1
    assert not (tmp_path / "x.png").exists()


def test_scene_file_clip_table_is_the_clip_plane(tmp_path):
    vol = (REPO / "sample_data" / "ct_head.vti").as_posix()
    text = (f'volume = "{vol}"\nrelative_to_center = true\n'
            '[clip]\npoint = [0.0, 10.0, 0.0]\nnormal = [0.0, 2.0, 0.0]\ncap = false\n')
    sf = load_scene_file(_write(tmp_path, text))
    clip = sf.scene.clip
    np.testing.assert_allclose(clip.point, sf.volume.center + [0.0, 10.0, 0.0])  # an offset from the centre
    assert clip.normal == (0.0, 1.0, 0.0) and not clip.cap
    with pytest.raises(SceneError, match=r"clip\.tilt: unknown key; valid keys: cap, normal, point, transition"):
        load_scene_file(_write(tmp_path, text + "tilt = 3\n"))
    with pytest.raises(SceneError, match=r"clip: needs the key 'normal'"):
        load_scene_file(_write(tmp_path, f'volume = "{vol}"\n[clip]\npoint = [0.0, 0.0, 0.0]\n'))
