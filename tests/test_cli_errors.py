"""The top-level handler: user errors as one line with exit 2, a closed stdout, Ctrl-C.

In-process where the error can be made for real in this process; in a subprocess
where it needs one (a pipe whose reader is gone, an address-space limit, SIGINT).
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from volrend_app.cli import main

from conftest import SAMPLE_CT
from phantoms import sphere_phantom

CLI = [sys.executable, "-m", "volrend_app.cli"]


@pytest.fixture
def npz(tmp_path):
    path = tmp_path / "ball.npz"
    np.savez(path, data=sphere_phantom(16, value=500.0).data, spacing=np.array([1.0, 1.0, 1.0]), units="HU",
             modality="CT")
    return path


def leftovers(folder, keep):
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("volrend: error: ") and "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("command", [["info", "--json", str(SAMPLE_CT)], ["info", str(SAMPLE_CT)]])
def test_a_closed_stdout_ends_quietly(command):
    # the reader is gone before volrend writes anything: its first write meets EPIPE
    proc = subprocess.Popen(CLI + command, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 0
    assert err == ""


def test_info_piped_into_head_prints_its_first_line_only():
    proc = subprocess.run(f"{' '.join(CLI)} info --json {SAMPLE_CT} | head -1", shell=True, capture_output=True,
                          text=True, timeout=120)
    assert proc.stdout == "{\n" and proc.stderr == ""


def test_an_unwritable_output_folder_is_refused_before_rendering(npz, capsys):
    # /proc/self takes no new files, even for root
    assert main(["render", str(npz), "-o", "/proc/self/volrend-test.png", "--size", "8x8", "--quiet"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert line == "volrend: error: -o/--output /proc/self/volrend-test.png: the folder /proc/self is not writable"


def test_a_write_error_names_the_output_not_its_temporary(npz, tmp_path, capsys, monkeypatch):
    # the folder passes the checks, then the temporary beside the output cannot be made
    import tempfile

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied", str(tmp_path / ".x.k2j4.png"))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    assert main(["render", str(npz), "-o", str(tmp_path / "x.png"), "--size", "8x8", "--quiet"]) == 2
    assert one_error_line(capsys.readouterr().err) == f"volrend: error: {tmp_path / 'x.png'}: Permission denied"


def test_a_side_output_that_is_a_folder_is_refused_before_rendering(npz, tmp_path, capsys):
    (tmp_path / "stats").mkdir()
    assert main(["render", str(npz), "-o", str(tmp_path / "x.png"), "--stats-json", str(tmp_path / "stats"),
                 "--size", "8x8", "--quiet"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "--stats-json" in line and "is a folder" in line
    assert leftovers(tmp_path, {"ball.npz", "stats"}) == []  # not even the image: refused before rendering


@pytest.mark.parametrize("output, message", [
    ("x.xyz", "unsupported image type '.xyz'"),
    ("x", "needs a file extension"),
    ("ball.npz/x.png", "is not a folder"),
])
def test_outputs_that_cannot_be_written_are_refused_before_loading(tmp_path, npz, capsys, output, message):
    assert main(["render", str(npz), "-o", str(tmp_path / output), "--quiet"]) == 2
    assert message in one_error_line(capsys.readouterr().err)
    assert leftovers(tmp_path, {"ball.npz"}) == []


def test_a_write_error_without_a_file_name_gets_the_outputs_name(tmp_path, npz):
    # a file-size limit: PIL's write fails with EFBIG, which names no file
    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (100, 100))

    out = tmp_path / "x.png"
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    # the same job once without the limit (in this process), so that numba's cache (bigger than the limit) is warm
    assert main(["render", str(npz), "-o", str(tmp_path / "warm.png"), "--size", "48x48", "--quiet"]) == 0
    (tmp_path / "warm.png").unlink()
    proc = subprocess.run(CLI + ["render", str(npz), "-o", str(out), "--size", "48x48", "--quiet"],
                          capture_output=True, text=True, timeout=600, preexec_fn=limit, env=env)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert one_error_line(proc.stderr) == f"volrend: error: {out}: File too large"
    assert leftovers(tmp_path, {"ball.npz"}) == []


def test_out_of_memory_is_one_line(tmp_path, npz):
    # an 8000x8000 frame needs several GiB; an address-space limit of 1.8 GiB makes numpy refuse early
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (1800 * 2**20, 1800 * 2**20))

    proc = subprocess.run(CLI + ["render", str(npz), "-o", str(tmp_path / "big.png"), "--size", "8000x8000",
                                 "--quiet"], capture_output=True, text=True, timeout=600, preexec_fn=limit)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert one_error_line(proc.stderr).startswith("volrend: error: out of memory")
    assert leftovers(tmp_path, {"ball.npz"}) == []


def test_ctrl_c_prints_interrupted_exits_130_and_leaves_no_output(tmp_path, npz):
    out = tmp_path / "turn.png"

    def default_sigint():  # a suite started in the background (`pytest &`) passes SIGINT on as ignored
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    proc = subprocess.Popen(CLI + ["render", str(npz), "-o", str(out), "--size", "16x16", "--frames", "100000",
                                   "--stats-json", str(tmp_path / "stats.json")],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, preexec_fn=default_sigint)
    seen = b""
    deadline = time.monotonic() + 600
    while b"frame" not in seen and time.monotonic() < deadline:  # the turntable's bar: frames are rendering
        chunk = os.read(proc.stderr.fileno(), 4096)
        if not chunk:
            break
        seen += chunk
    assert b"frame" in seen, seen.decode(errors="replace")
    proc.send_signal(signal.SIGINT)
    err = (seen + proc.stderr.read()).decode(errors="replace")
    assert proc.wait(timeout=60) == 130
    assert err.rstrip().endswith("volrend: interrupted") and "Traceback" not in err
    assert leftovers(tmp_path, {"ball.npz"}) == []


def test_an_inconsistent_adaptive_step_is_one_line(tmp_path, npz, capsys):
    assert main(["render", str(npz), "-o", str(tmp_path / "x.png"), "--adaptive", "4,16,0.03", "--quiet"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert line.startswith("volrend: error: --adaptive must be WMAX,WMIN,EPS") and "'4,16,0.03'" in line
    assert leftovers(tmp_path, {"ball.npz"}) == []


def test_a_turntable_that_fails_on_one_frame_leaves_none_of_its_frames(tmp_path, npz, capsys, monkeypatch):
    import volrend.output

    write_image = volrend.output.write_image

    def disk_full_at_the_third(path, pixels):  # the disk fills up while the third frame is written
        if Path(path).name == "turn_002.png":
            raise OSError(28, "No space left on device", str(path))
        return write_image(path, pixels)

    monkeypatch.setattr(volrend.output, "write_image", disk_full_at_the_third)
    assert main(["render", str(npz), "-o", str(tmp_path / "turn.png"), "--frames", "4", "--size", "8x8",
                 "--quiet"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert line == f"volrend: error: {tmp_path / 'turn_002.png'}: No space left on device"
    assert leftovers(tmp_path, {"ball.npz"}) == []  # frames 0 and 1 were removed again


def test_a_frame_name_taken_by_a_folder_is_refused_before_rendering(tmp_path, npz, capsys):
    (tmp_path / "turn_002.png").mkdir()  # the third frame's name is taken by a folder
    assert main(["render", str(npz), "-o", str(tmp_path / "turn.png"), "--frames", "4", "--size", "8x8",
                 "--quiet"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert line == f"volrend: error: -o/--output {tmp_path / 'turn_002.png'} is a folder; give a file name"
    assert leftovers(tmp_path, {"ball.npz", "turn_002.png"}) == []


def test_sigterm_exits_143_with_one_line_and_leaves_nothing(tmp_path, npz):
    out = tmp_path / "turn.gif"
    proc = subprocess.Popen(CLI + ["render", str(npz), "-o", str(out), "--size", "16x16", "--frames", "100000"],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    seen = b""
    while b"frame" not in seen:
        chunk = os.read(proc.stderr.fileno(), 4096)
        if not chunk:
            break
        seen += chunk
    proc.terminate()
    err = (seen + proc.stderr.read()).decode(errors="replace")
    assert proc.wait(timeout=60) == 143
    assert err.rstrip().endswith("volrend: terminated") and "Traceback" not in err
    assert leftovers(tmp_path, {"ball.npz"}) == []


def test_a_step_that_would_take_too_many_samples_per_ray_is_refused_before_rendering(npz, tmp_path, capsys):
    from volrend_app.inputs import MAX_SAMPLES_PER_RAY

    assert main(["render", str(npz), "-o", str(tmp_path / "x.png"), "--step", "1e-9", "--quiet"]) == 2
    line = one_error_line(capsys.readouterr().err)
    # the 16³ ball is 16·√3 ≈ 27.7 voxels corner to corner: 2.8e10 samples at 1e-9; 27.7 / 20,000 = 0.00139
    assert "--step 1e-09 would take 27,712,812,921 samples per ray" in line
    assert f"the limit is {MAX_SAMPLES_PER_RAY:,} samples per ray, which a step of 0.00139 reaches" in line
    assert leftovers(tmp_path, {"ball.npz"}) == []
    # the step it names keeps to the limit, a hair less does not
    from volrend_app.inputs import check_samples_per_ray
    from volrend.registry import load_volume

    volume, _ = load_volume(npz)
    check_samples_per_ray(volume, 0.00139)
    with pytest.raises(Exception, match="would take"):
        check_samples_per_ray(volume, 0.00138)


def test_a_scene_files_step_is_bounded_too(npz, tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text('volume = "ball.npz"\nsize = [8, 8]\n[sampling]\nstep = 1e-7\n')
    assert main(["render", "--scene", str(scene), "-o", str(tmp_path / "x.png"), "--quiet"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert line.startswith(f"volrend: error: {scene}: sampling.step 1e-07 would take")


@pytest.mark.parametrize("pattern, frames, message", [
    ("turn{x}.png", 3, "a numbered output takes one field"),
    ("turn{}{}.png", 3, "IndexError"),
    ("turn%s%s.png", 3, "TypeError"),
    ("100%.png", 3, "ValueError"),
    ("turn%%.png", 3, "TypeError"),
    ("turn{0:.0}.png", 3, "ValueError"),
    ("turn{:01d}.png", 12, None),  # fine: 0 ... 11
    ("turn{}/x.png", 2, "output folder "),
])
def test_frame_patterns_that_do_not_number_the_frames_are_refused(npz, tmp_path, capsys, pattern, frames, message):
    argv = ["render", str(npz), "-o", str(tmp_path / pattern), "--frames", str(frames), "--size", "8x8", "--quiet"]
    if message is None:
        assert main(argv) == 0
        assert len(leftovers(tmp_path, {"ball.npz"})) == frames
        return
    assert main(argv) == 2
    assert message in one_error_line(capsys.readouterr().err)
    assert leftovers(tmp_path, {"ball.npz"}) == []


def test_a_pattern_naming_one_file_for_every_frame_is_refused(npz, tmp_path, capsys):
    # {0!s:.0} formats every frame number as "": three frames, one file name
    assert main(["render", str(npz), "-o", str(tmp_path / "turn{0!s:.0}.png"), "--frames", "3", "--quiet"]) == 2
    assert "names 1 distinct file for 3 frames" in one_error_line(capsys.readouterr().err)
    assert leftovers(tmp_path, {"ball.npz"}) == []


def test_progressive_frames_and_ray_masks_are_checked_before_rendering(npz, tmp_path, capsys):
    assert main(["render", str(npz), "-o", str(tmp_path / "p.png"), "--progressive", "--ray-mask",
                 str(tmp_path / "m{x}.png"), "--size", "8x8", "--quiet"]) == 2
    assert "--ray-mask" in one_error_line(capsys.readouterr().err)
    assert leftovers(tmp_path, {"ball.npz"}) == []


def test_a_gif_frame_rate_beyond_its_hundredths_of_a_second_is_refused(npz, tmp_path, capsys):
    assert main(["render", str(npz), "-o", str(tmp_path / "t.gif"), "--frames", "2", "--fps", "150", "--quiet"]) == 2
    assert "at most 100 frames a second" in one_error_line(capsys.readouterr().err)
    assert leftovers(tmp_path, {"ball.npz"}) == []


def test_a_turntable_that_cannot_fit_in_memory_is_refused_before_loading(tmp_path, capsys):
    # the input does not even exist: the frames' memory is checked first
    assert main(["render", str(tmp_path / "none.npz"), "-o", str(tmp_path / "t.gif"), "--frames", "100000",
                 "--size", "8000x8000", "--quiet"]) == 2
    assert "GiB of frames in memory" in one_error_line(capsys.readouterr().err)


def test_an_output_that_is_a_folder_is_refused(npz, tmp_path, capsys):
    (tmp_path / "x.png").mkdir()
    assert main(["render", str(npz), "-o", str(tmp_path / "x.png"), "--quiet"]) == 2
    assert one_error_line(capsys.readouterr().err).endswith("x.png is a folder; give a file name")


def test_a_window_the_classification_cannot_take_names_the_options(npz, tmp_path, capsys):
    # at level 1e30 a width of 1 is below float64's resolution: the tissues would coincide
    assert main(["render", str(npz), "-o", str(tmp_path / "x.png"), "--level", "1e30", "--width", "1",
                 "--quiet"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert line.startswith("volrend: error: --level 1e+30 --width 1: preset ct-skin-bone's classification cannot")
    assert leftovers(tmp_path, {"ball.npz"}) == []


def test_a_supersampled_volume_beyond_the_machines_memory_is_refused_before_rendering(npz, tmp_path, capsys,
                                                                                       monkeypatch):
    from volrend_app import inputs

    # a machine of 2 MiB: the 16³ ball (4,096 voxels) needs 266 KB as it is, 2.1 MB supersampled 8 times
    monkeypatch.setattr(inputs, "physical_memory", lambda: 2 * 2**20)
    assert main(["render", str(npz), "-o", str(tmp_path / "x.png"), "--supersample-z", "8", "--size", "8x8",
                 "--quiet"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert line == ("volrend: error: --supersample-z 8: 32,768 voxels to render need about 2.03 MiB; this machine has "
                    "2 MiB (a smaller factor, or a cropped volume)")
    assert leftovers(tmp_path, {"ball.npz"}) == []
    assert main(["render", str(npz), "-o", str(tmp_path / "x.png"), "--supersample-z", "7", "--size", "8x8",
                 "--quiet"]) == 0


@pytest.mark.parametrize("clip, message", [
    ("1,2,3", "six numbers"), ("0,0,0,0,0,0", "normal must not be zero"), ("0,0,0,0,0,nan", "six numbers")])
def test_a_bad_clip_plane_is_one_line(npz, tmp_path, capsys, clip, message):
    with pytest.raises(SystemExit) as exit_:  # argparse's own exit, status 2
        main(["render", str(npz), "-o", str(tmp_path / "x.png"), f"--clip={clip}", "--quiet"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("volrend: error: argument --clip: ") and message in err and "Traceback" not in err
    assert not (tmp_path / "x.png").exists()


def test_a_clip_plane_with_a_projection_is_one_line(npz, tmp_path, capsys):
    assert main(["render", str(npz), "-o", str(tmp_path / "x.png"), "--clip=0,0,0,0,0,1", "--blend", "mip",
                 "--quiet"]) == 2
    assert "--clip works with compositing only" in capsys.readouterr().err


def test_a_turntable_writes_each_frame_as_it_is_rendered(npz, tmp_path, monkeypatch):
    # numbered images and MP4s keep no frames: the first file is written after the first
    # render, not after the last (issue 19: a turntable must not hold every frame)
    from volrend import renderer as renderer_module
    from volrend import output

    events = []
    render = renderer_module.Renderer.render
    monkeypatch.setattr(renderer_module.Renderer, "render",
                        lambda self, *a, **k: (events.append("render"), render(self, *a, **k))[1])
    write_image = output.write_image
    monkeypatch.setattr(output, "write_image", lambda *a, **k: (events.append("write"), write_image(*a, **k))[1])
    assert main(["render", str(npz), "-o", str(tmp_path / "turn_{:02d}.png"), "--frames", "4", "--size", "8x8",
                 "--quiet"]) == 0
    assert events == ["render", "write"] * 4
    assert sorted(p.name for p in tmp_path.glob("turn_*.png")) == [f"turn_{i:02d}.png" for i in range(4)]


def test_only_turntables_kept_in_memory_are_checked_against_it(npz, tmp_path, capsys, monkeypatch):
    from volrend_app import inputs

    # 0.6 MB of memory: 3 frames of 256² are 0.79 MB as RGBA, 0.2 MB as GIF palette indices
    monkeypatch.setattr(inputs, "physical_memory", lambda: 600_000)
    args = ["--frames", "3", "--size", "256x256", "--quiet"]
    assert main(["render", str(npz), "-o", str(tmp_path / "t_{}.png")] + args) == 0
    assert main(["render", str(npz), "-o", str(tmp_path / "t.gif")] + args) == 0
    assert main(["render", str(npz), "-o", str(tmp_path / "t.dcm")] + args) == 2
    assert "frames in memory" in capsys.readouterr().err
