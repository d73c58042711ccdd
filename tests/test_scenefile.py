"""Scene files (TOML/JSON) and ``volrend render --scene`` (thesis ch. 5 demos)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO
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
radius = 30.0
color = [0.6, 0.2, 0.8]
opacity = 0.7
[[meshes]]
shape = "cylinder"
start = [-100.0, 0.0, 0.0]
end = [100.0, 0.0, 0.0]
radius = 6.0
[[meshes]]
shape = "plane"
center = [0.0, 40.0, 0.0]
normal = [0.0, 1.0, 0.0]
size = 80.0
texture = "checker"
"""


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _small(tmp_path, method="hybrid", shadows="false"):
    vol = (REPO / "sample_data" / "ct_head.vti").as_posix()
    return _write(tmp_path, SMALL.format(vol=vol, method=method, shadows=shadows))


def test_scene_file_builds_meshes_lights_and_camera(tmp_path):
    sf = load_scene_file(_small(tmp_path, "scan", "true"))
    sc = sf.scene
    assert [m.name for m in sc.polygons] == ["sphere0", "cylinder1", "plane2"]
    assert sc.polygon_rendering.method == "scan" and sc.shading.lights[0].shadows
    assert sc.polygons[2].texture is not None
    np.testing.assert_allclose(sc.polygons[0].vertices.mean(axis=0), sf.volume.center, atol=1.0)
    assert sc.image_size == (32, 32)


@pytest.mark.parametrize("bad,match", [
    ('[camera]\nazimuth = 1.0\nroll = 3.0\n', "unknown key 'roll' in \\[camera\\]"),
    ('[[meshes]]\nshape = "sphere"\ncenter = [0, 0, 0]\nradius = 1.0\nwobble = 2\n', "unknown key 'wobble' in meshes\\[0\\]"),
    ('[[meshes]]\nshape = "torus"\n', "shape must be one of"),
    ('[[meshes]]\nshape = "sphere"\ncenter = [0, 0, 0]\n', "needs 'radius'"),
    ('colour = 1\n', "unknown key 'colour' in the top level"),
])
def test_scene_file_errors_name_key_and_file(tmp_path, bad, match):
    vol = (REPO / "sample_data" / "ct_head.vti").as_posix()
    p = _write(tmp_path, f'volume = "{vol}"\n' + bad)
    with pytest.raises(SceneError, match=match) as err:
        load_scene_file(p)
    assert str(p) in str(err.value)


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


def test_cli_render_scene(tmp_path):
    out = tmp_path / "out.png"
    stats = tmp_path / "stats.json"
    cmd = [sys.executable, "-m", "volrend_app.cli", "render", "--scene", str(_small(tmp_path)), "-o", str(out),
           "--stats-json", str(stats), "--quiet"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert out.stat().st_size > 0
    s = json.loads(stats.read_text())
    assert s["stages"]["polygons"] == "computed" and s["stages"]["light_buffer"] == "skipped"
    assert s["polygon_hits"] > 0
    bad = subprocess.run([sys.executable, "-m", "volrend_app.cli", "render", "--scene", str(tmp_path / "no.toml"),
                          "-o", str(tmp_path / "x.png")], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and bad.stderr.startswith("volrend: error:") and "not found" in bad.stderr
    assert not (tmp_path / "x.png").exists()


def test_scene_file_clip_table_is_the_clip_plane(tmp_path):
    vol = (REPO / "sample_data" / "ct_head.vti").as_posix()
    text = (f'volume = "{vol}"\nrelative_to_center = true\n'
            '[clip]\npoint = [0.0, 10.0, 0.0]\nnormal = [0.0, 2.0, 0.0]\ncap = false\n')
    sf = load_scene_file(_write(tmp_path, text))
    clip = sf.scene.clip
    np.testing.assert_allclose(clip.point, sf.volume.center + [0.0, 10.0, 0.0])  # an offset from the centre
    assert clip.normal == (0.0, 1.0, 0.0) and not clip.cap
    with pytest.raises(SceneError, match=r"unknown key .tilt. in \[clip\]; valid: cap, normal, point, transition"):
        load_scene_file(_write(tmp_path, text + "tilt = 3\n"))
    with pytest.raises(SceneError, match=r"\[clip\] needs normal"):
        load_scene_file(_write(tmp_path, f'volume = "{vol}"\n[clip]\npoint = [0.0, 0.0, 0.0]\n'))
