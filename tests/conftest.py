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
