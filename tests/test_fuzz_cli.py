"""Fuzzing the command line in-process: hostile scene files and argument vectors.

Each case runs ``volrend_app.cli.main(argv)`` in this process and must end in exit 0
(a render) or 2 (a user error: exactly one ``volrend: error: ...`` line), never a
traceback, with nothing half-written left in its output folder (no hidden temporary,
and no output at all after an error).  Cases start from a valid scene file or argument
vector and mutate it: values replaced by wrong types and extreme numbers, keys dropped
or added, TOML text corrupted, options given absurd values.  Valid mutations render an
8x8 image of a 12³ ball, so the whole file takes about half a minute once numba's cache
is warm.  The counts of each run are printed (``tried``, ``clean errors``, ``renders``).
A longer random campaign: ``VOLREND_FUZZ_EXAMPLES=1000 python -m pytest tests/test_fuzz_cli.py``.
"""

from __future__ import annotations

import collections
import copy
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from phantoms import sphere_phantom
from volrend_app.cli import main

BASE_SCENE = {
    "volume": "ball.npz", "preset": "ct-bone", "size": [8, 8], "relative_to_center": True, "background": "navy",
    "camera": {"azimuth": 20.0, "zoom": 1.2},
    "sampling": {"step": 1.0, "epsilon": 0.05},
    "polygons": {"method": "hybrid", "supersample": 2},
    "shading": {"specular": 0.3, "depth_cue": [1.0, 0.5]},
    "lights": [{"direction": [0, 0, 1], "follow_camera": False, "texture": {"kind": "grid", "cells": 4, "size": 8.0}}],
    "roi": {"box_min": [-3, -3, -3], "box_max": [3, 3, 3], "scale": 0.2},
    "meshes": [{"shape": "sphere", "center": [0, 0, 0], "radius": 3.0, "color": "orange", "resolution": 8},
               {"shape": "cylinder", "start": [-5, 0, 0], "end": [5, 0, 0], "radius": 1.0, "resolution": 6},
               {"shape": "plane", "center": [0, 4, 0], "normal": [0, 1, 0], "size": 6.0, "texture": "checker"},
               {"shape": "box", "min": [-1, -1, -1], "max": [1, 1, 1]}],
}
BASE_TOML = """volume = "ball.npz"
size = [8, 8]
relative_to_center = true
[camera]
elevation = 10.0
[[lights]]
direction = [0.0, 0.0, 1.0]
[[meshes]]
shape = "sphere"
center = [0.0, 0.0, 0.0]
radius = 3.0
color = [0.6, 0.2, 0.8]
"""

# values that are wrong or extreme but never valid and slow (no size or resolution that renders for minutes)
NUMBERS = [0, -1, 1, 2, 3, 7, 2**31, 2**63, 10**400, 0.0, -0.0, 0.5, 1.0, 1e-9, -1e-300, 1e308, float("nan"),
           float("inf"), float("-inf"), True, False]
STRINGS = ["", "x", "blu", "#12345", "#ff0000", "ball.npz", "nope.vti", ".", "notes.png", "/dev/null", "hybrid",
           "sphere", "mip", "ct-bone", "{}", "%d", "\u00e9\u00e8", "a" * 300]
VALUES = st.recursive(
    st.sampled_from(NUMBERS) | st.sampled_from(STRINGS) | st.none() | st.integers() | st.floats() | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(["a", "shape", "radius", "x"]), inner,
                                                                max_size=3),
    max_leaves=8)


def _paths(doc, prefix=()):
    """Every key path into ``doc`` (dict keys and list indices)."""
    found = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for key, value in items:
        found.append(prefix + (key,))
        found.extend(_paths(value, prefix + (key,)))
    return found


def _mutate(doc, data):
    """One to three mutations of ``doc``: replace a value, drop a key, add a key, swap in a number list,
    or scale a number."""
    doc = copy.deepcopy(doc)
    for _ in range(data.draw(st.integers(1, 3))):
        paths = _paths(doc)
        if not paths:
            break
        path = data.draw(st.sampled_from(paths))
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        op = data.draw(st.sampled_from(["replace", "replace", "drop", "add", "vector", "scale", "scale"]))
        value = parent[path[-1]]
        if op == "scale" and isinstance(value, (int, float)) and not isinstance(value, bool):
            # extreme but often valid: the same key, its number scaled (a radius of 3000, a zoom of 0.0012)
            parent[path[-1]] = type(value)(value * data.draw(st.sampled_from([0, -1, 0.001, 0.5, 10, 1000])))
        elif op == "replace":
            parent[path[-1]] = data.draw(VALUES)
        elif op == "drop":
            del parent[path[-1]]
        elif op == "add" and isinstance(parent, dict):
            parent[data.draw(st.sampled_from(["colour", "radius", "lights", "zom", "extra", "shape"]))] = \
                data.draw(VALUES)
        elif op == "vector":
            parent[path[-1]] = data.draw(st.lists(st.sampled_from(NUMBERS), min_size=0, max_size=4))
    return doc


OUTPUTS = ["x.png", "x.gif", "x.mp4", "t{}.png", "t%03d.png", "t{x}.png", "100%.png", "x", "x.xyz", "taken.png",
           "nodir/x.png", "x.jpg"]
HOSTILE = ["0", "-1", "1e-9", "1e9", "nan", "inf", "-inf", "1e308", "abc", "", "1,2", "0x10", "3", "0.5", "2"]
OPTIONS = {  # option → values (valid small ones and hostile ones; none that renders for long)
    "--size": ["8x8", "4x6", "0x0", "1e9x2", "-1x5", "8x8x8", "", "nan", "16000x16000", "x"],
    "--step": HOSTILE + ["0.01"], "--epsilon": HOSTILE, "--zoom": HOSTILE, "--azimuth": HOSTILE + ["1e7"],
    "--elevation": HOSTILE, "--view-angle": HOSTILE + ["170", "171"], "--fps": HOSTILE + ["150", "0.05"],
    "--frames": ["0", "-1", "1", "2", "3", "100001", "1e9", "x", "2.5"], "--supersample-z": HOSTILE + ["8", "9"],
    "--opacity-blur": HOSTILE + ["4", "5"], "--level": HOSTILE + ["1e31"], "--width": HOSTILE + ["1e-300"],
    "--slab": HOSTILE, "--blend": ["mip", "minip", "average", "composite", "max", ""],
    "--method": ["brute", "pyramid", "fast"], "--background": ["white", "#00ff00", "0.5", "1,0,0", "2", "zz", ""],
    "--preset": ["ct-bone", "ct-mip", "nope", ""], "--adaptive": ["4,2,0.05", "16,4", "4,16,0.03", "0,0,0", "a,b,c"],
    "--frame": ["0", "1", "-1", "x"], "--interpolation": ["nearest", "cubic"], "--precision": ["float64", "half"],
    "--cost-image": ["c.png", "nodir/c.png", "."], "--stats-json": ["s.json", ".", "nodir/s.json"],
    "--ray-mask": ["m.png", "m{x}.png"], "--progressive": None, "--perspective": None, "--quiet": None,
}

COUNTS = collections.Counter()


@pytest.fixture(scope="module")
def ball_folder(tmp_path_factory):
    """A folder holding the 12³ ball and a text file posing as an image, copied for each case."""
    folder = tmp_path_factory.mktemp("fuzz-inputs")
    np.savez(folder / "ball.npz", data=sphere_phantom(12, value=500.0).data, spacing=np.array([1.0, 1.0, 1.0]),
             units="HU", modality="CT")
    (folder / "notes.png").write_text("not an image")
    return folder


def _run(argv, folder: Path, capsys, kind: str):
    """Run one case and check the contract; count it."""
    before = {p.name for p in folder.iterdir()}
    try:
        status = main(argv)
    except SystemExit as exc:  # the parser's own errors
        status = exc.code
    err = capsys.readouterr().err
    COUNTS[f"{kind} tried"] += 1
    assert status in (0, 2), (argv, status, err)
    assert "Traceback" not in err, (argv, err)
    new = sorted(p.name for p in folder.iterdir() if p.name not in before)
    assert not [n for n in new if n.startswith(".")], (argv, new)  # no temporary left behind
    if status == 2:
        lines = [line for line in err.splitlines() if not line.startswith("volrend: warning: ")]
        assert len(lines) == 1 and lines[0].startswith("volrend: error: "), (argv, err)
        assert new == [], (argv, new)
        COUNTS[f"{kind} clean errors"] += 1
    else:
        assert new, (argv, "exit 0 but no output")
        COUNTS[f"{kind} renders"] += 1


def _case_folder(ball_folder) -> Path:
    folder = Path(tempfile.mkdtemp(prefix="case-", dir=ball_folder.parent))
    for name in ("ball.npz", "notes.png"):
        shutil.copy(ball_folder / name, folder / name)
    (folder / "taken.png").mkdir()
    return folder


EXAMPLES = int(os.environ.get("VOLREND_FUZZ_EXAMPLES", "0")) or 70
"""Cases per fuzz test: 70 fixed ones (derandomized, the same every run), or ``VOLREND_FUZZ_EXAMPLES`` random ones."""
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize="VOLREND_FUZZ_EXAMPLES" not in os.environ,
                database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.data_too_large])


@FUZZ
@given(data=st.data())
def test_fuzzed_scene_files_end_in_a_render_or_one_error_line(ball_folder, capsys, data):
    folder = _case_folder(ball_folder)
    try:
        if data.draw(st.integers(0, 4)) == 0:  # corrupt TOML text: a few characters replaced, inserted or cut
            text = BASE_TOML
            for _ in range(data.draw(st.integers(1, 3))):
                i = data.draw(st.integers(0, len(text)))
                text = text[:i] + data.draw(st.text(max_size=3)) + text[i + data.draw(st.integers(0, 3)):]
            scene = folder / "s.toml"
            scene.write_text(text, encoding="utf-8", errors="surrogatepass")
        else:
            scene = folder / "s.json"
            scene.write_text(json.dumps(_mutate(BASE_SCENE, data)))
        _run(["render", "--scene", str(scene), "-o", str(folder / "x.png"), "--quiet"], folder, capsys, "scene")
    finally:
        shutil.rmtree(folder)


@FUZZ
@given(data=st.data())
def test_fuzzed_command_lines_end_in_a_render_or_one_error_line(ball_folder, capsys, data):
    folder = _case_folder(ball_folder)
    try:
        argv = ["render", str(folder / "ball.npz"), "-o", str(folder / data.draw(st.sampled_from(OUTPUTS))),
                "--size", "8x8", "--quiet"]
        for option in data.draw(st.lists(st.sampled_from(sorted(OPTIONS)), min_size=1, max_size=4, unique=True)):
            values = OPTIONS[option]
            argv += [option] if values is None else [option, data.draw(st.sampled_from(values))]
        argv = [a.replace("{folder}", str(folder)) if a else a for a in argv]
        # side outputs are relative names: anchor them in the case's folder
        argv = [str(folder / a) if prev in ("--cost-image", "--stats-json", "--ray-mask") else a
                for prev, a in zip([""] + argv, argv)]
        _run(argv, folder, capsys, "argv")
    finally:
        shutil.rmtree(folder)


def test_fuzz_counts(capsys):
    """Print what the two fuzz tests above tried (run after them, in file order)."""
    with capsys.disabled():
        print("\nfuzz:", ", ".join(f"{k} {v}" for k, v in sorted(COUNTS.items())))
    assert COUNTS["scene tried"] == 0 or COUNTS["scene renders"] > 0  # the mutations still let some render
