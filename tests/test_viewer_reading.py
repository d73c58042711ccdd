"""The viewer's reading layout in a real X window (Xvfb): panel, slices, crosshair, keys, clicks."""

import json
import sys
import textwrap

import numpy as np
import pytest
from PIL import Image

from conftest import SAMPLE_CT
from xserver import needs_xvfb, run_in_window

READING = textwrap.dedent("""
    import json, sys
    import numpy as np
    from volrend.registry import load_volume
    from volrend_app.controller import ViewerController
    from volrend_app.viewer import Viewer
    from volrend_app.viewer_layout import viewport_pixels

    vol, _ = load_volume(sys.argv[1])
    out = sys.argv[2]
    c = ViewerController(vol, preset="ct-skin-bone", size=(480, 360))
    v = Viewer(c)
    v.plotter.show(interactive_update=True, auto_close=False)  # the window, without the event loop
    iren = v.plotter.iren.interactor

    def key(sym):  # as X delivers a key: the press, then its character
        iren.SetKeySym(sym)
        iren.SetKeyCode(sym)
        iren.InvokeEvent("KeyPressEvent")
        iren.InvokeEvent("CharEvent")

    def click(x, y):
        for event in ("LeftButtonPressEvent", "LeftButtonReleaseEvent"):
            iren.SetEventInformation(int(x), int(y), 0, 0)
            iren.InvokeEvent(event)

    v.box_widget.Off()  # the region-of-interest box out of the way of the clicks
    key("l"); key("t")  # the slices, then the panel
    v.refine_all()
    size = tuple(v.plotter.ren_win.GetSize())
    ports = {name: viewport_pixels(port, size) for name, port in v.layout.ports.items()}
    centre = v.layout.slices.point.copy()
    x, y, w, h = ports["3d"]
    click(x + w // 2, y + h // 2)  # a click in 3-D: the crosshair to the head's surface
    picked = v.layout.slices.point.copy()
    low = np.floor(v.layout.slices.index()).astype(int)
    picked_value = float(vol.data[low[2]:low[2] + 2, low[1]:low[1] + 2, low[0]:low[0] + 2].max())  # its cell
    x, y, w, h = ports["axial"]
    click(x + w // 2 + 20, y + h // 2)  # a click in the axial slice, right of its middle
    clicked = v.layout.slices.point.copy()
    v.refine_all()
    v.render()
    v.save_screenshot(out + "/reading.png")
    panel_ms = v.layout.panel.last_update_ms
    image_size = list(c.size)
    v.on_window_drag(0, 0)
    c.set_window(level=1500.0)  # a knob: slices and panel follow
    v._dirty = True
    v.refine_all()
    v.render()
    v.save_screenshot(out + "/window.png")
    x, y, w, h = ports["panel"]
    click(x + w // 4, y + h // 2)  # a click in the panel: the level to the value a quarter across
    panel_level, slider_level = c.level, v.level_slider.GetRepresentation().GetValue()
    key("l")  # back to 3-D only (the panel stays)
    v.refine_all()
    v.render()
    v.save_screenshot(out + "/plain.png")
    print(json.dumps({"ports": ports, "size": list(size), "centre": centre.tolist(), "picked": picked.tolist(),
                      "picked_value": picked_value, "clicked": clicked.tolist(), "panel_ms": panel_ms,
                      "panel_level": panel_level, "slider_level": slider_level,
                      "image_size": image_size, "layout_3d": list(v.layout.ports["3d"])}))
    v.plotter.close()
""")


def _crop(img, port):
    x, y, w, h = port
    rows = img.shape[0]
    return img[rows - y - h: rows - y, x: x + w].astype(int)


def _near(region, color, tolerance=40):
    return (np.abs(region - np.array(color)).max(axis=2) < tolerance).sum()


@needs_xvfb
@pytest.mark.gl
def test_reading_layout_in_a_real_window(tmp_path):
    env = {"VTK_DEFAULT_OPENGL_WINDOW": "vtkXOpenGLRenderWindow"}
    proc = run_in_window([sys.executable, "-c", READING, str(SAMPLE_CT), str(tmp_path)], env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    ports = res["ports"]
    assert set(ports) == {"3d", "panel", "axial", "coronal", "sagittal"}
    assert res["image_size"] == ports["3d"][2:]  # volrend renders exactly the 3-D view's pixels
    shot = np.asarray(Image.open(tmp_path / "reading.png"))[..., :3]
    assert shot.shape[:2] == (res["size"][1], res["size"][0])
    slices = {name: _crop(shot, ports[name]) for name in ("axial", "coronal", "sagittal")}
    for name, region in slices.items():
        lit = (region.max(axis=2) > 40).mean()
        assert 0.15 < lit < 0.9, (name, lit)  # the head's section, on black
        # the crosshair: the other two planes' lines in their colours
        others = {"axial": (255, 89, 89), "coronal": (102, 230, 102), "sagittal": (255, 217, 77)}
        for other, color in others.items():
            if other != name:
                assert _near(region, color) > 40, (name, other)
    # three different sections (the coronal and sagittal are about the same size: compare their pixels)
    c, s = slices["coronal"], slices["sagittal"]
    assert np.abs(c - s).mean() > 15
    panel = _crop(shot, ports["panel"])
    assert (panel.max(axis=2) > 30).mean() > 0.3  # histogram, ramps, colour strip
    assert _near(panel, (255, 255, 255), 10) > 50  # the white opacity curve
    view = _crop(shot, ports["3d"])
    assert (view.max(axis=2) > 60).mean() > 0.2
    # a click in 3-D put the crosshair on the head's near surface (its cell holds skin: above the ramp's -700 HU)
    assert res["picked"] != res["centre"] and res["picked_value"] > -700
    # a click in the axial slice moved it within the plane: same height, patient's left of the pick
    assert res["clicked"][2] == pytest.approx(res["picked"][2]) and res["clicked"][0] > res["picked"][0] + 5
    # the knob: level 1500 HU darkens the slices (soft tissue goes black) and moves the panel's ramps
    after = np.asarray(Image.open(tmp_path / "window.png"))[..., :3]
    for name in ("axial", "coronal", "sagittal"):
        assert _crop(after, ports[name]).mean() < 0.7 * slices[name].mean(), name
    assert np.abs(_crop(after, ports["panel"]) - panel).mean() > 3
    # a click a quarter across the panel (-1024 .. 2986 HU) set the level to the value there
    assert res["panel_level"] == pytest.approx(-1024 + 0.25 * 4010, abs=4010 / ports["panel"][2])
    assert res["slider_level"] == pytest.approx(res["panel_level"])
    # l again: 3-D only beside the panel
    plain = np.asarray(Image.open(tmp_path / "plain.png"))[..., :3]
    assert res["layout_3d"][0] == 0.0
    assert np.abs(_crop(plain, ports["axial"]) - slices["axial"]).mean() > 10
