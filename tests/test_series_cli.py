"""4-D inputs on the command line: info lists the frames, --frame picks one, --frames-over time animates them."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

pydicom = pytest.importorskip("pydicom")

from volrend.errors import VolumeError  # noqa: E402
from volrend.series import VolumeSeries, as_series  # noqa: E402
from volrend.volume import Volume  # noqa: E402
from volrend_app.cli import main  # noqa: E402
from dicom_writer import write_series  # noqa: E402


def _ball(n, value):
    zz, yy, xx = np.meshgrid(*[np.linspace(-1, 1, n)] * 3, indexing="ij")
    return (value * (np.sqrt(xx ** 2 + yy ** 2 + zz ** 2) < 0.6)).astype(np.uint16)


@pytest.fixture
def phases(tmp_path):
    """Three cardiac phases (trigger times 0, 300, 600 ms) of a growing ball, MR, written out of order."""
    folder = tmp_path / "cine"
    for n, (trigger, value) in enumerate([(600.0, 900), (0.0, 300), (300.0, 600)]):
        files = write_series(folder, _ball(10, value), modality="MR", filenames=[f"p{n}_{k}.dcm" for k in range(10)],
                             instance_numbers=[100 * n + k for k in range(10)])
        for f in files:
            ds = pydicom.dcmread(f)
            ds.TriggerTime = str(trigger)
            ds.save_as(f)
    return folder


def test_info_json_lists_the_frames(phases, capsys):
    assert main(["info", str(phases), "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    frames = rec["frames"]
    assert frames["count"] == 3 and frames["axis"] == "trigger time" and frames["unit"] == "ms"
    assert [f["label"] for f in frames["list"]] == [0.0, 300.0, 600.0]
    assert [f["range"] for f in frames["list"]] == [[0.0, 300.0], [0.0, 600.0], [0.0, 900.0]]
    assert frames["shown"] == 0 and rec["range"] == [0.0, 300.0] and rec["dims"] == [10, 10, 10]
    assert rec["presets"] == {"default": "mr-head", "fitting": ["mr-head", "mr-mip"]}
    assert main(["info", str(phases), "--frame", "2"]) == 0
    text = capsys.readouterr().out
    assert "frames:      3 along trigger time (0: 0 ms, 1: 300 ms, 2: 600 ms); showing 2" in text
    assert "range:       0 .. 900" in text


def test_frame_out_of_range_is_one_line(phases, tmp_path, capsys):
    assert main(["render", str(phases), "-o", str(tmp_path / "x.png"), "--frame", "3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "frame 3 is out of range: this series has 3 frames (0..2)" in err
    assert "choose --frame 0..2" in err and not (tmp_path / "x.png").exists()


def test_render_frame_and_frames_over_time(phases, tmp_path, capsys):
    preset = tmp_path / "ramp.toml"  # opacity grows with the value: each phase's ball looks different
    preset.write_text('opacity = [[0.0, 0.0], [1000.0, 0.4]]\ncolor = [[0.0, [1.0, 1.0, 1.0]], [1000.0, [1.0, 1.0, 1.0]]]\n'
                      '[shading]\nenabled = false\n')
    common = ["--size", "20x20", "--preset-file", str(preset), "--quiet"]
    assert main(["render", str(phases), "-o", str(tmp_path / "f0.png"), "--frame", "0", *common]) == 0
    assert main(["render", str(phases), "-o", str(tmp_path / "f2.png"), "--frame", "2", *common]) == 0
    a = np.asarray(Image.open(tmp_path / "f0.png"), dtype=float)
    b = np.asarray(Image.open(tmp_path / "f2.png"), dtype=float)
    assert np.abs(a - b).max() > 20  # a different frame is a different picture
    stats = tmp_path / "t.json"
    assert main(["render", str(phases), "-o", str(tmp_path / "t.gif"), "--frames-over", "time",
                 "--stats-json", str(stats), *common]) == 0
    gif = Image.open(tmp_path / "t.gif")
    assert gif.n_frames == 3
    s = json.loads(stats.read_text())
    assert s["axis"] == "trigger time" and [f["label"] for f in s["frames"]] == [0.0, 300.0, 600.0]
    gif.seek(2)
    last = np.asarray(gif.convert("RGB"), dtype=float)
    assert np.abs(last - b).max() <= 16  # the GIF's last frame is frame 2 (palette quantisation aside)
    assert main(["render", str(phases), "-o", str(tmp_path / "u.gif"), "--frames-over", "time", "--frame", "1"]) == 2
    assert "--frame N picks one" in capsys.readouterr().err


def test_frames_over_time_needs_a_4d_input(tmp_path, capsys):
    np.save(tmp_path / "v.npy", np.zeros((4, 4, 4), np.float32))
    assert main(["render", str(tmp_path / "v.npy"), "-o", str(tmp_path / "a.gif"), "--frames-over", "time"]) == 2
    assert "needs a 4-D input; this one has one frame" in capsys.readouterr().err


def test_series_type_checks():
    v = Volume(np.zeros((2, 3, 4)))
    s = as_series(v)
    assert len(s) == 1 and s.frame(-1) is v
    with pytest.raises(VolumeError, match="not on the grid of frame 0"):
        VolumeSeries((v, Volume(np.zeros((2, 3, 4)), spacing=(1, 1, 2))), (0, 1))
    with pytest.raises(VolumeError, match="needs 2 labels, got 1"):
        VolumeSeries((v, v), (0,))
    with pytest.raises(VolumeError, match="unknown series axis 'phase'"):
        VolumeSeries((v,), (0,), axis="phase")


def test_controller_steps_through_the_frames(phases):
    from volrend.registry import load_series
    from volrend_app.controller import ViewerController

    series, _ = load_series(phases)
    c = ViewerController(series.frame(0), size=(16, 16), series=series)
    assert c.frame_index == 0
    a = c.renderer.render(c.scene()).rgba
    c.set_window(450.0, 800.0)
    c.set_frame(2)
    assert c.volume is series.frame(2) and c.frame_index == 2 and (c.level, c.width) == (450.0, 800.0)
    assert c.status_line().endswith("frame 2: trigger time 600 ms")
    assert c.renderer.volume is series.frame(2)
    with pytest.raises(VolumeError, match="frame 3 is out of range"):
        c.set_frame(3)
    alone = ViewerController(series.frame(1), size=(8, 8))
    with pytest.raises(VolumeError, match="not part of a 4-D series"):
        alone.set_frame(0)
    assert a.shape == (16, 16, 4)


VIEWER_SERIES = """
import json, sys
from volrend.registry import load_series
from volrend_app.controller import ViewerController
from volrend_app.viewer import Viewer

series, _ = load_series(sys.argv[1])
c = ViewerController(series.frame(0), size=(48, 40), series=series)
v = Viewer(c, off_screen=True)
shown = [c.volume is series.frame(0)]
v.on_frame(1.6)  # the slider's value rounds to the nearest frame
shown.append(c.volume is series.frame(2))
print(json.dumps({"slider": v.frame_slider is not None, "shown": shown, "frame": c.frame_index}))
"""


def test_viewer_time_slider_offscreen(phases):
    import os
    import subprocess
    import sys

    env = dict(os.environ, VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow", DISPLAY="")
    proc = subprocess.run([sys.executable, "-c", VIEWER_SERIES, str(phases)], capture_output=True, text=True,
                          env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res == {"slider": True, "shown": [True, True], "frame": 2}
