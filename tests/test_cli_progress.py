"""The delayed progress bar of one long frame (app/progress.py), drawn by the real tqdm."""

from __future__ import annotations

import io
import re
import time

from volrend_app.progress import DelayedBar, frame_progress


def test_nothing_is_drawn_before_the_delay():
    stream = io.StringIO()
    bar = DelayedBar(delay=60.0, stream=stream)
    for done in range(0, 101, 10):
        bar(done, 100)
    bar.close()
    assert not bar.shown and stream.getvalue() == ""


def test_after_the_delay_the_bar_shows_progress_and_is_cleared_at_the_end():
    stream = io.StringIO()
    bar = DelayedBar(delay=0.05, desc="rendering", stream=stream)
    bar(1, 40)  # too early: nothing yet
    assert stream.getvalue() == "" and not bar.shown
    time.sleep(0.1)
    bar(10, 40)
    assert bar.shown and "rendering" in stream.getvalue() and "10/40" in stream.getvalue()
    time.sleep(0.15)  # tqdm redraws at most every 0.1 s
    bar(30, 50)  # the kernels may learn the total late
    assert "30/50" in stream.getvalue()
    bar.close()
    text = stream.getvalue()
    tail = text[text.rindex("30/50"):]
    assert tail.endswith("\r") and tail.count("\r") >= 1  # leave=False: the line is wiped
    before = len(text)
    bar(50, 50)  # after close: ignored
    assert len(stream.getvalue()) == before


def test_a_frames_next_kernel_run_starts_the_count_again_without_a_negative_rate():
    # a projection frame runs the rays (128 items), then the gray mapping (16): the bar
    # counts the second run from 0, never backwards (tqdm then printed "-369.33it/s")
    stream = io.StringIO()
    bar = DelayedBar(delay=0.0, stream=stream)
    for done in (10, 64, 128):
        bar(done, 128)
        time.sleep(0.11)
    bar(4, 16)
    time.sleep(0.11)
    bar(16, 16)
    bar.close()
    text = stream.getvalue()
    assert "128/128" in text and "16/16" in text
    rates = [float(r) for r in re.findall(r"(-?[0-9.]+)it/s", text)]
    assert rates and min(rates) >= 0.0


def test_frame_progress_is_off_when_disabled_and_renders_either_way(ct_volume):
    from volrend.camera import orbit_camera
    from volrend.registry import get_preset
    from volrend import Renderer
    from volrend.scene import Sampling, Scene

    with frame_progress(enabled=False) as bar:
        assert bar is None
    preset = get_preset("ct-bone")
    scene = Scene(preset.classification_for(None, None), orbit_camera(ct_volume, azimuth=30), shading=preset.shading,
                  image_size=(96, 96), sampling=Sampling(method="brute", epsilon=0.0))
    stream = io.StringIO()
    with frame_progress(delay=0.0, stream=stream) as bar:
        img = Renderer(ct_volume).render(scene, progress=bar)
    assert img.rgba.shape == (96, 96, 4)
    # the kernels reported while they ran; the bar was drawn, then wiped
    assert bar is not None and bar.shown and stream.getvalue().endswith("\r")
