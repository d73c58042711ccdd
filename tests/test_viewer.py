"""The PyVista viewer, end to end (in subprocesses: VTK needs an OpenGL window)."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from PIL import Image

from conftest import SAMPLE_CT
from xserver import needs_xvfb, run_in_window

OFFSCREEN = textwrap.dedent("""
    import json, sys
    import numpy as np
    from volrend import data
    from volrend.registry import load_volume
    from volrend_app.controller import ViewerController
    from volrend_app.viewer import Viewer

    vol, _ = load_volume(sys.argv[1])
    c = ViewerController(vol, preset="ct-skin-bone", size=(160, 128))
    v = Viewer(c, off_screen=True)
    v.refine_all()
    before = c.renderer.counters.copy()
    # a window drag (Ctrl + mouse), a box move and a light move, through the callbacks
    v.on_window_drag(40, -25)
    centre = vol.center
    v.on_box([centre[0] - 40, centre[0] + 40, centre[1] - 200, centre[1], centre[2] - 30, centre[2] + 60])
    v.on_light(centre + np.array([80.0, -60.0, 40.0]))
    v.refine_all()
    # hide the overlays, then compare the window with the batch renderer's image
    for w in (v.box_widget, v.light_widget, v.level_slider, v.width_slider):
        w.Off()
    v.outline.SetVisibility(False)
    for actor in list(v.plotter.renderer.actors.values()):
        actor.SetVisibility(False)
    v.plotter.renderer.hide_axes()
    v.render()
    shot = v.plotter.screenshot(return_img=True)
    batch = c.renderer.render(c.scene()).to_uint8()
    diff = np.abs(shot[..., :3].astype(int) - batch.astype(int))
    print(json.dumps({
        "shape": list(shot.shape), "max_diff": int(diff.max()), "mean_diff": float(diff.mean()),
        "level": c.level, "width": c.width, "roi": c.scene().roi is not None,
        "light": list(c.light_direction()), "frames": v.frames_shown,
        "gradient_runs": c.renderer.counters["gradient"] - before["gradient"],
        "lit_pixels": int((batch.max(axis=2) > 30).sum()),
    }))
""")


def _run(args, env=None, timeout=600):
    env = dict(os.environ, **(env or {}))
    return subprocess.run(args, capture_output=True, text=True, env=env, timeout=timeout)


@pytest.mark.gl
def test_offscreen_viewer_matches_batch_renderer_after_interactions():
    proc = _run([sys.executable, "-c", OFFSCREEN, str(SAMPLE_CT)],
                env={"VTK_DEFAULT_OPENGL_WINDOW": "vtkEGLRenderWindow", "DISPLAY": ""})
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["shape"][:2] == [128, 160]
    assert res["roi"] and res["light"][0] > 0.5
    assert res["width"] > 1400 and res["level"] < 0  # the drag moved both knobs: right widens, down lowers
    assert res["gradient_runs"] == 0  # interactions never recompute gradients
    assert res["lit_pixels"] > 2000
    # the window shows the batch renderer's image pixel for pixel
    assert res["max_diff"] <= 1, res


@needs_xvfb
@pytest.mark.gl
def test_real_window_under_xvfb(tmp_path):
    out = tmp_path / "shot.png"
    env = {"VTK_DEFAULT_OPENGL_WINDOW": "vtkXOpenGLRenderWindow"}
    cmd = [sys.executable, "-m", "volrend_app.cli", "view",
           str(SAMPLE_CT), "--size", "256x256", "--screenshot", str(out)]
    proc = run_in_window(cmd, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    img = np.asarray(Image.open(out))[..., :3]
    assert img.shape[:2] == (256, 256)
    centre = img[64:192, 64:192]
    # the head (skin and bone, lit) covers most of the centre of the window
    assert (centre.max(axis=2) > 60).mean() > 0.5


XVFB_CLIP = textwrap.dedent("""
    import json, sys
    import numpy as np
    from volrend.registry import load_volume
    from volrend_app.controller import ViewerController
    from volrend_app.viewer import Viewer

    vol, _ = load_volume(sys.argv[1])
    c = ViewerController(vol, preset="ct-bone", size=(240, 200))
    v = Viewer(c, title="ct_head.vti")
    v.plotter.show(interactive_update=True, auto_close=False)
    iren = v.plotter.iren.interactor

    def key(sym):
        iren.SetKeySym(sym)
        iren.SetKeyCode(sym)
        iren.InvokeEvent("KeyPressEvent")
        iren.InvokeEvent("CharEvent")

    def shot(name):
        v.refine_all()
        v.render()
        v.save_screenshot(sys.argv[2] + f"/{name}.png")
        return np.asarray(v.plotter.screenshot(return_img=True))[..., :3].astype(int)

    out = {"title": v.plotter.ren_win.GetWindowName()}
    plain = shot("plain")
    key("p")  # the clip plane and its widget
    clip_before_drag = (c.clip_point, c.clip_normal)
    out["clip_on"] = c.scene().clip is not None
    clipped = shot("clipped")
    batch_plain = c.renderer.render(c.scene().replace(clip=None)).to_uint8().astype(int)
    batch_clipped = c.renderer.render(c.scene()).to_uint8().astype(int)
    centre = (slice(60, 140), slice(70, 170))
    out["to_clipped"] = float(np.abs(clipped[centre] - batch_clipped[centre]).mean())
    out["to_plain"] = float(np.abs(clipped[centre] - batch_plain[centre]).mean())
    out["plain_to_plain"] = float(np.abs(plain[centre] - batch_plain[centre]).mean())
    magenta = lambda img: int(((img[..., 0] > 150) & (img[..., 1] < 90) & (img[..., 2] > 150)).sum())
    cyan = lambda img: int(((img[..., 0] < 90) & (img[..., 1] > 150) & (img[..., 2] > 150)).sum())
    out["magenta"] = [magenta(plain), magenta(clipped)]
    out["cyan"] = cyan(clipped)  # the ROI is off: no box
    # Ctrl + drag with real mouse events: right widens, up raises the level, also when
    # the drag starts on the plane widget's handle (the widgets stand aside)
    l0, w0 = c.level, c.width
    iren.SetEventInformation(120, 100, 1, 0, chr(0), 0)
    iren.InvokeEvent("LeftButtonPressEvent")
    iren.SetEventInformation(170, 100, 1, 0, chr(0), 0)
    iren.InvokeEvent("MouseMoveEvent")
    out["drag_x"] = [c.width - w0, c.level - l0]
    l1, w1 = c.level, c.width
    iren.SetEventInformation(170, 140, 1, 0, chr(0), 0)
    iren.InvokeEvent("MouseMoveEvent")
    iren.InvokeEvent("LeftButtonReleaseEvent")
    out["drag_y"] = [c.width - w1, c.level - l1]
    rep = v.width_slider.GetRepresentation()
    out["sliders"] = [v.level_slider.GetRepresentation().GetValue() - c.level, rep.GetValue() - c.width]
    clip_after_drag = (c.clip_point, c.clip_normal)
    out["plane_kept"] = clip_after_drag == clip_before_drag
    # k: the volume image alone, refined, no widgets
    import glob, pathlib
    from PIL import Image
    v.screenshot_dir = pathlib.Path(sys.argv[2])
    key("k")
    saved = glob.glob(sys.argv[2] + "/volrend_*.png")
    out["saved"] = len(saved)
    now = c.renderer.render(c.scene()).to_uint8().astype(int)
    out["saved_diff"] = int(np.abs(np.asarray(Image.open(saved[0]))[..., :3].astype(int) - now).max())
    # r: the controller's reset, centred on the volume
    v.plotter.camera.Azimuth(40)
    v.plotter.camera.SetFocalPoint(*(np.asarray(vol.center) + 30.0))
    key("r")
    out["reset"] = float(np.abs(np.asarray(v.plotter.camera.GetFocalPoint()) - vol.center).max())
    out["reset_controller"] = float(np.abs(np.asarray(c.camera.focal_point) - vol.center).max())
    # a resize: the texts scale with the window at once, the sliders stay at their
    # normalized place (gray bars there)
    font_before = v.texts["status"].GetTextProperty().GetFontSize()
    v.plotter.ren_win.SetSize(360, 300)
    v.render()
    out["fonts"] = [font_before, v.texts["status"].GetTextProperty().GetFontSize()]
    img = np.asarray(v.plotter.screenshot(return_img=True))[..., :3].astype(int)
    h, w = img.shape[:2]
    from volrend_app.viewer import LEVEL_SLIDER

    row = int((1 - LEVEL_SLIDER[0][1]) * h)
    band = img[row - 2:row + 3, int(0.70 * w):int(0.93 * w)]
    gray = (np.abs(band - band.mean(axis=2, keepdims=True)).max(axis=2) < 12) & (band.mean(axis=2) > 120)
    out["resized"] = [w, h, float(gray.mean()), list(c.size)]
    v.plotter.close()
    print(json.dumps(out))
""")


@needs_xvfb
@pytest.mark.gl
def test_real_window_clip_plane_keys_and_window_drag_under_xvfb(tmp_path):
    env = {"VTK_DEFAULT_OPENGL_WINDOW": "vtkXOpenGLRenderWindow"}
    cmd = [sys.executable, "-c", XVFB_CLIP, str(SAMPLE_CT), str(tmp_path)]
    proc = run_in_window(cmd, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["title"] == "volrend — ct_head.vti"
    assert res["clip_on"]
    # the window shows the clipped volume: close to the batch render of the clipped scene,
    # far from the unclipped one (which the window matched before p)
    assert res["to_clipped"] < 3 and res["plain_to_plain"] < 3, res
    assert res["to_plain"] > 4 * max(res["to_clipped"], 1.0), res
    assert res["magenta"][0] == 0 and res["magenta"][1] > 8, res  # the plane widget's handle, only with p
    assert res["cyan"] == 0, res
    assert res["drag_x"][0] > 0 and res["drag_x"][1] == 0, res
    assert res["drag_y"][1] > 0 and res["drag_y"][0] == 0, res
    assert res["sliders"] == [0.0, 0.0] and res["plane_kept"], res
    assert res["reset"] < 1e-6 and res["reset_controller"] < 1e-6, res
    assert res["saved"] == 1 and res["saved_diff"] == 0, res  # k: the clipped volume image, no widgets
    assert "volrend: saved " in proc.stdout
    w, h, slider_gray, size = res["resized"]
    assert (w, h) == (360, 300) and size == [360, 300] and slider_gray > 0.5, res
    assert res["fonts"][1] > res["fonts"][0], res  # 200 -> 300 pixels high: larger text
    for name in ("plain", "clipped"):
        assert Image.open(tmp_path / f"{name}.png").size == (240, 200)
