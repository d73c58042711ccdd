"""Shared fixtures: small synthetic phantoms and the bundled CT head."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings


os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

REPO = Path(__file__).resolve().parents[1]
SAMPLE_CT = REPO / "sample_data" / "ct_head.vti"

settings.register_profile("ci", max_examples=25, deadline=None)
settings.load_profile("ci")

# The files that take longest on a fresh checkout (an empty numba cache: their first
# compiles, Dask clusters, Orthanc), longest first.  `make test` hands whole files to two
# workers in collection order (pytest-xdist's loadfile), so these go first and the short
# files fill in behind them, instead of one worker finishing a long file alone at the end.
LONGEST_FIRST = ("test_batch_cluster.py", "test_hard_cases.py", "test_postclass.py", "test_pacs_batch.py",
                 "test_packaging.py", "test_cli_startup.py", "test_skewed.py", "test_viewer.py", "test_projection.py",
                 "test_scenefile.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order


@pytest.fixture(scope="session")
def ct_volume():
    from volrend.registry import load_volume

    vol, _ = load_volume(SAMPLE_CT)
    return vol


def run_vtk_script(script: str, *args) -> list:
    """Run a comparison script against VTK in a subprocess (VTK's EGL window: a missing GL
    library kills the process rather than raising) and return the JSON list it prints last."""
    import json
    import subprocess
    import sys

    env = dict(os.environ, VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow")
    proc = subprocess.run([sys.executable, "-c", script, *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])
