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


def test_an_unwritable_output_names_the_output_not_its_temporary(npz, capsys):
    # /proc/self takes no new files, even for root: the temporary beside the output cannot be made
    assert main(["render", str(npz), "-o", "/proc/self/volrend-test.png", "--size", "8x8", "--quiet"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert line.startswith("volrend: error: /proc/self/volrend-test.png: ") and "/." not in line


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
    # the same job once without the limit, so that numba's cache (bigger than the limit) is warm
    warm = subprocess.run(CLI + ["render", str(npz), "-o", str(tmp_path / "warm.png"), "--size", "48x48", "--quiet"],
                          capture_output=True, text=True, timeout=600)
    assert warm.returncode == 0, warm.stderr[-2000:]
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


def test_a_turntable_that_fails_on_one_frame_leaves_none_of_its_frames(tmp_path, npz, capsys):
    (tmp_path / "turn_002.png").mkdir()  # the third frame's name is taken by a folder
    assert main(["render", str(npz), "-o", str(tmp_path / "turn.png"), "--frames", "4", "--size", "8x8",
                 "--quiet"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert line == f"volrend: error: {tmp_path / 'turn_002.png'}: Is a directory"
    assert leftovers(tmp_path, {"ball.npz", "turn_002.png"}) == []  # frames 0 and 1 were removed again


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
