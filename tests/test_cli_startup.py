"""The command line starts without the heavy libraries, and says when numba compiles.

``--help`` runs in fresh interpreters under ``-X importtime`` (which lists every
module imported), so the tests assert what was loaded, not how long it took.
The compile notice is checked with numba's real on-disk cache: once on a tiny kernel
of its own (seconds), and once end to end on the README's main job (slow).
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from volrend_app.compiling import NOTICE, CompileWatch

APP = Path(__file__).resolve().parents[1] / "app"
HEAVY = ("numpy", "numba", "vtk", "vtkmodules", "pyvista", "PIL", "volrend", "volrend_plugins", "llvmlite")


def imported_modules(argv):
    """Run ``python -X importtime -m volrend_app.cli *argv``; return (process, names of the modules it imported)."""
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "volrend_app.cli", *argv],
                          capture_output=True, text=True, timeout=120)
    names = {line.rsplit("|", 1)[1].strip() for line in proc.stderr.splitlines()
             if line.startswith("import time:") and "|" in line}
    return proc, names


@pytest.mark.parametrize("argv", [["--help"], ["render", "--help"], ["bench", "--help"], ["info", "--help"],
                                  ["view", "--help"]])
def test_help_imports_no_core_and_no_heavy_library(argv):
    proc, names = imported_modules(argv)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.startswith("usage: volrend")
    assert "volrend_app.arguments" in names  # the listing works: the parser's module is in it
    heavy = sorted(n for n in names if n.split(".")[0] in HEAVY)
    assert heavy == []


def test_a_bad_option_is_refused_before_any_heavy_import():
    proc, names = imported_modules(["render", "x.vti", "-o", "x.png", "--size", "12"])
    assert proc.returncode == 2
    assert proc.stderr.splitlines()[-1].startswith("volrend: error: argument --size")
    assert not [n for n in names if n.split(".")[0] in HEAVY]


def test_the_argument_module_imports_only_the_standard_library():
    tree = ast.parse((APP / "arguments.py").read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add((node.module or "").split(".")[0])
    imported.discard("__future__")
    assert imported and imported <= set(sys.stdlib_module_names), imported - set(sys.stdlib_module_names)


def test_no_app_module_imports_another_modules_private_names():
    offences = []
    for path in sorted(APP.glob("*.py")):
        tree = ast.parse(path.read_text())
        modules = set()  # names bound to volrend_app modules: `from volrend_app import cli`
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("volrend_app"):
                for alias in node.names:
                    if alias.name.startswith("_"):
                        offences.append(f"{path.name}: from {node.module} import {alias.name}")
                    if node.module == "volrend_app":
                        modules.add(alias.asname or alias.name)
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.startswith("volrend_app.") and alias.asname:
                        modules.add(alias.asname)
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in modules
                    and node.attr.startswith("_")):
                offences.append(f"{path.name}: {node.value.id}.{node.attr}")
    assert offences == []


KERNEL = textwrap.dedent("""
    import numba

    @numba.njit(cache=True)
    def add_one(x):
        return x + 1
""")

WATCHED = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, sys.argv[1])
    from volrend_app.compiling import CompileWatch
    with CompileWatch(quiet=sys.argv[2] == "quiet") as watch:
        import tinykernel
        assert tinykernel.add_one(41) == 42
    print(json.dumps(watch.record()))
""")


def _watched_run(tmp_path, cache, quiet=False):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    proc = subprocess.run([sys.executable, "-c", WATCHED, str(tmp_path), "quiet" if quiet else "loud"],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout), proc.stderr


def test_compile_notice_once_on_an_empty_cache_and_never_on_a_warm_one(tmp_path):
    (tmp_path / "tinykernel.py").write_text(KERNEL)
    cache = tmp_path / "cache"
    cache.mkdir()
    cold, err = _watched_run(tmp_path, cache)
    assert err.count(NOTICE) == 1 and cold["compiles"] >= 1 and cold["compile_ms"] > 0
    assert any(cache.rglob("*.nbi"))  # numba did write its cache
    warm, err = _watched_run(tmp_path, cache)
    assert NOTICE not in err and warm == {"compile_ms": 0.0, "compiles": 0}
    cache2 = tmp_path / "cache2"
    cache2.mkdir()
    quiet, err = _watched_run(tmp_path, cache2, quiet=True)
    assert NOTICE not in err and quiet["compiles"] >= 1  # --quiet: counted, not printed


def test_compile_watch_counts_nested_compiles_once_in_time(capsys):
    import numba

    @numba.njit
    def inner(x):
        return x * 2

    @numba.njit
    def outer(x):
        return inner(x) + 1

    with CompileWatch() as watch:
        assert outer(3) == 7
    assert watch.count == 2  # outer, and inner compiled while typing outer
    assert capsys.readouterr().err == NOTICE + "\n"
    with CompileWatch() as again:
        assert outer(4) == 9  # already compiled in this process: no event
    assert again.count == 0 and again.seconds == 0.0


@pytest.mark.slow
def test_bench_startup_main_job_cold_compiles_with_notice_warm_does_not(tmp_path):
    out = tmp_path / "startup.json"
    proc = subprocess.run([sys.executable, "-m", "volrend_app.cli", "bench", "startup", "--cold", "1", "--warm", "1",
                           "--size", "64x64", "--output", str(out)], capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(out.read_text())
    (cold,), (warm,), (help_run,) = result["runs"]["cold"], result["runs"]["warm"], result["runs"]["help"]
    assert cold["notice"] and cold["compiles"] > 0 and cold["compile_s"] > 0
    assert 0 < cold["compile_s"] < cold["first_frame_s"] < cold["wall_s"]
    assert not warm["notice"] and warm["compiles"] == 0 and warm["compile_s"] == 0
    assert 0 < warm["first_frame_s"] < warm["wall_s"]
    assert 0 < help_run["wall_s"] < warm["wall_s"]
    assert "main job, empty numba cache" in proc.stdout
