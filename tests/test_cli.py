"""The batch command line, run in-process as a user would call it."""

import json

import numpy as np
import pytest
from PIL import Image

from volrend_app.cli import main

from conftest import SAMPLE_CT
from phantoms import sphere_phantom


@pytest.fixture
def npz(tmp_path):
    data = sphere_phantom(20, value=500.0).data.copy()
    data[2:6, 3:8, 12:17] = 800.0  # a block off the axis, so turntable frames differ
    path = tmp_path / "ball.npz"
    np.savez(path, data=data, spacing=np.array([1.0, 1.0, 2.0]), units="HU", modality="CT")
    return path


def test_render_sample_ct_with_stats(tmp_path):
    out = tmp_path / "head.png"
    stats = tmp_path / "stats.json"
    rc = main(["render", str(SAMPLE_CT), "-o", str(out), "--size", "64x48", "--preset", "ct-bone",
               "--azimuth", "30", "--stats-json", str(stats), "--quiet"])
    assert rc == 0
    img = np.asarray(Image.open(out))
    assert img.shape == (48, 64, 3)
    assert img.max() > 100 and img[0, 0].max() == 0  # bone visible, black background corner
    s = json.loads(stats.read_text())
    frame = s["frames"][0]
    assert frame["rays"] == 64 * 48 and frame["samples"] > 0 and frame["ms"] > 0
    assert s["summary"]["frames"] == 1 and s["preset"] == "ct-bone"


def test_window_knobs_change_the_image(tmp_path, npz):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    assert main(["render", str(npz), "-o", str(a), "--size", "32x32", "--preset", "ct-bone", "--quiet"]) == 0
    assert main(["render", str(npz), "-o", str(b), "--size", "32x32", "--preset", "ct-bone", "--level", "900",
                 "--quiet"]) == 0
    assert not np.array_equal(np.asarray(Image.open(a)), np.asarray(Image.open(b)))


def test_turntable_numbered_pngs_and_gif(tmp_path, npz):
    out = tmp_path / "turn.png"
    assert main(["render", str(npz), "-o", str(out), "--size", "24x24", "--frames", "3", "--quiet"]) == 0
    names = sorted(p.name for p in tmp_path.glob("turn_*.png"))
    assert names == ["turn_000.png", "turn_001.png", "turn_002.png"]
    gif = tmp_path / "turn.gif"
    assert main(["render", str(npz), "-o", str(gif), "--size", "24x24", "--frames", "4", "--quiet",
                 "--perspective", "--background", "white"]) == 0
    with Image.open(gif) as im:
        assert im.n_frames == 4


def test_mp4_output_keeps_the_size_asked_for_and_quiet_is_quiet(tmp_path, npz, capfd):
    pytest.importorskip("imageio_ffmpeg", reason="MP4 needs the video extra (imageio-ffmpeg)")
    import imageio.v2 as imageio

    out = tmp_path / "turn.mp4"
    # 50 is even but no multiple of 16: imageio's default blocks would stretch it to 64x64
    assert main(["render", str(npz), "-o", str(out), "--size", "50x34", "--frames", "3", "--quiet"]) == 0
    assert capfd.readouterr().err == ""  # no resizing warning from the encoder either
    reader = imageio.get_reader(out)
    try:
        assert reader.count_frames() == 3
        assert reader.get_data(0).shape[:2] == (34, 50)
    finally:
        reader.close()


def test_an_odd_mp4_size_is_refused_before_rendering(tmp_path, npz, capsys):
    out = tmp_path / "turn.mp4"
    assert main(["render", str(npz), "-o", str(out), "--size", "51x50", "--frames", "3", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"volrend: error: {out}: MP4 video needs an even width and height, got 51x50 (e.g. --size 52x50)"
    assert list(tmp_path.iterdir()) == [npz]


def test_write_animation_refuses_odd_mp4_frames_and_leaves_no_file(tmp_path):
    pytest.importorskip("imageio_ffmpeg", reason="MP4 needs the video extra (imageio-ffmpeg)")
    from volrend.errors import VolrendError
    from volrend.output import write_animation

    frames = (np.zeros((21, 30, 4), np.uint8) for _ in range(3))
    with pytest.raises(VolrendError, match="got 30x21"):
        write_animation(tmp_path / "x.mp4", frames)
    assert list(tmp_path.iterdir()) == []


def test_cost_images(tmp_path, npz):
    out = tmp_path / "x.png"
    assert main(["render", str(npz), "-o", str(out), "--size", "24x24", "--quiet",
                 "--cost-image", str(tmp_path / "cost.png")]) == 0
    for name in ("samples", "nonzero", "cells"):
        arr = np.asarray(Image.open(tmp_path / f"cost_{name}.png"))
        assert arr.shape == (24, 24) and arr.max() == 255


@pytest.mark.parametrize("args, message", [
    (["render", "missing.vti", "-o", "{tmp}/x.png"], "no such file"),
    (["render", "{npz}", "-o", "{tmp}/x.png", "--preset", "nope"], "unknown preset 'nope'; valid:"),
    (["render", "{npz}", "-o", "{tmp}/nodir/x.png"], "does not exist"),
    (["render", "{npz}", "-o", "{tmp}/x.gif"], "needs --frames"),
    (["render", "{npz}", "-o", "{tmp}/x.xyz"], "unsupported image type"),
    (["render", "{tmp}/bad.npy", "-o", "{tmp}/x.png"], "not a readable NumPy file"),
])
def test_user_errors_exit_2_with_one_line(tmp_path, npz, capsys, args, message):
    (tmp_path / "bad.npy").write_bytes(b"not numpy at all")
    args = [a.format(tmp=tmp_path, npz=npz) for a in args]
    assert main(args + ["--quiet", "--size", "16x16"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("volrend: error:") and message in err and "\n" not in err
    assert not list(tmp_path.glob("x.*")) and not list(tmp_path.glob(".x.*"))


@pytest.mark.parametrize("flag, message", [
    (["--size", "12"], "--size must be WIDTHxHEIGHT"), (["--size", "0x5"], "between 1x1 and 16384x16384"),
    (["--size", "16000x16000"], "at most 64,000,000"), (["--zoom", "-1"], "--zoom must be a number in [0.001, 1000]"),
    (["--background", "zz"], "--background must be"), (["--azimuth", "inf"], "--azimuth must be a number in"),
    (["--elevation", "1e300"], "[-1e+06, 1e+06]"), (["--level", "nan"], "--level must be"),
    (["--width", "1e300"], "--width must be a number in [1e-20, 1e+30]"),
    (["--adaptive", "16,4"], "--adaptive must be"),
    (["--epsilon", "1.5"], "--epsilon must be a number in [0, 1)"), (["--epsilon", "nan"], "--epsilon"),
    (["--frames", "0"], "--frames must be a whole number from 1 to 100000"),
    (["--frames", "9" * 40], "from 1 to 100000"), (["--fps", "1e9"], "--fps must be a number in [0.1, 240]"),
    (["--fps", "0"], "[0.1, 240]"), (["--supersample-z", "9"], "from 1 to 8"),
    (["--opacity-blur", "nan"], "--opacity-blur must be a number in [0, 4]"), (["--step", "inf"], "--step must be"),
    (["--step", "5000"], "--step must be at most 1000"), (["--view-angle", "180"], "at most 170"),
    (["--slab", "-1"], "--slab must be positive"), (["--frame", "-1"], "--frame must be 0 or more"),
])
def test_absurd_option_values_are_refused_by_the_parser_with_one_line(npz, tmp_path, capsys, flag, message):
    with pytest.raises(SystemExit) as exc:
        main(["render", str(npz), "-o", str(tmp_path / "x.png")] + flag)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("volrend: error: ") and message in err and err.count("\n") == 1, err


def test_failed_write_leaves_nothing_behind(tmp_path, npz, monkeypatch, capsys):
    import PIL.Image

    def broken_save(self, fp, *a, **k):
        with open(fp, "wb") as fh:
            fh.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(PIL.Image.Image, "save", broken_save)
    assert main(["render", str(npz), "-o", str(tmp_path / "x.png"), "--size", "8x8", "--quiet"]) == 2
    assert capsys.readouterr().err == f"volrend: error: {tmp_path / 'x.png'}: disk full\n"
    assert list(tmp_path.iterdir()) == [npz]


def test_outputs_get_the_usual_file_mode(tmp_path, npz):
    import os
    out = tmp_path / "m.png"
    old = os.umask(0o022)
    try:
        assert main(["render", str(npz), "-o", str(out), "--size", "8x8", "--quiet"]) == 0
    finally:
        os.umask(old)
    assert (out.stat().st_mode & 0o777) == 0o644


def test_render_with_a_clip_plane(tmp_path, npz):
    # the ball of the npz fixture, cut through its centre: the half toward the camera
    # (the default view looks along +y) removed
    full, cut = tmp_path / "full.png", tmp_path / "cut.png"
    stats = tmp_path / "cut.json"
    assert main(["render", str(npz), "-o", str(full), "--size", "48x48", "--quiet"]) == 0
    from volrend.registry import load_volume

    centre = load_volume(str(npz))[0].center
    clip = ",".join(f"{v:g}" for v in (*centre, 0.0, 1.0, 0.0))
    assert main(["render", str(npz), "-o", str(cut), "--size", "48x48", f"--clip={clip}", "--stats-json",
                 str(stats), "--quiet"]) == 0
    record = json.loads(stats.read_text())["clip"]
    assert record["normal"] == [0.0, 1.0, 0.0] and record["point"] == pytest.approx(list(centre))
    a, b = (np.asarray(Image.open(p), dtype=int) for p in (full, cut))
    assert np.abs(a - b).mean() > 2  # the cut face is not the ball's front
    assert (b[20:28, 20:28, :3].max(axis=2) > 30).mean() > 0.9  # ... and the ball is still there, lit (tests/test_clip.py checks the cap itself)


@pytest.mark.parametrize("value, azimuth", [("-1e6", -1e6), ("-2.5E-3", -2.5e-3), ("-30", -30.0), ("-.5", -0.5)])
def test_negative_numbers_with_exponents_are_values_not_options(value, azimuth):
    from volrend_app.arguments import build_parser

    args = build_parser().parse_args(["render", "x.vti", "-o", "x.png", "--azimuth", value, "--level", "-1e3"])
    assert args.azimuth == azimuth and args.level == -1000.0
